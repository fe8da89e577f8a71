"""Check the built site's internal links: every relative ``href``/``src`` of every page
points to a file of the build, and every ``#anchor`` to an ``id`` on the target page.

    python docs/check_links.py [docs/_build/html]

Exits 1 naming each broken link (page, link); external links (with a scheme) are not
followed — the build machine has no network.
"""

from __future__ import annotations

import sys
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit


class _Page(HTMLParser):
    def __init__(self):
        super().__init__()
        self.links, self.ids = [], set()

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if a.get("id"):
            self.ids.add(a["id"])
        if tag == "a" and a.get("name"):
            self.ids.add(a["name"])
        for key in ("href", "src"):
            if a.get(key) and not (tag == "link" and key == "href" and a.get("rel") == "search"):
                self.links.append(a[key])


def broken_links(root: Path) -> list:
    """``(page, link)`` of every internal link that points nowhere."""
    pages = {}
    for f in root.rglob("*.html"):
        p = _Page()
        p.feed(f.read_text(encoding="utf-8"))
        pages[f.resolve()] = p
    bad = []
    for f, p in pages.items():
        for link in p.links:
            parts = urlsplit(link)
            if parts.scheme or parts.netloc or link.startswith(("mailto:", "javascript:", "data:")):
                continue
            target = (f.parent / unquote(parts.path)).resolve() if parts.path else f
            if target.is_dir():
                target = target / "index.html"
            if not target.exists():
                bad.append((str(f.relative_to(root.resolve())), link))
            elif parts.fragment and target.suffix == ".html":
                ids = pages[target].ids if target in pages else set()
                if unquote(parts.fragment) not in ids:
                    bad.append((str(f.relative_to(root.resolve())), link))
    return bad


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0] if argv else Path(__file__).parent / "_build" / "html")
    if not (root / "index.html").exists():
        print(f"check_links: no built site at {root} (build it first)", file=sys.stderr)
        return 2
    bad = broken_links(root)
    for page, link in bad:
        print(f"{page}: broken link {link}", file=sys.stderr)
    n = sum(1 for _ in root.rglob("*.html"))
    print(f"check_links: {n} pages, {len(bad)} broken internal links")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
