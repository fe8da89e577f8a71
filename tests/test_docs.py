"""The documentation cannot rot (issue 27): the guides' Python blocks run, every public name
has a docstring, the CLI reference follows the parser, every figure is made by the command
its page shows.

A page's ```` ```python ```` blocks run in order in one namespace, in a temporary directory.
A block preceded by ``<!-- docs-test: skip (reason) -->`` is shown only (the reason says
where it runs instead); code pulled in with ``{literalinclude}`` is a file the suite runs
elsewhere (``examples/``: tests/test_examples.py). The site itself is built, warnings as
errors, by ``.ci/run``.
"""

from __future__ import annotations

import argparse
import re
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(DOCS))

import make_figures  # noqa: E402
import pkmcross_api  # noqa: E402  (Sphinx-free: the test extra has no Sphinx)

SKIP = re.compile(r"<!--\s*docs-test:\s*skip\s*\((?P<reason>[^)]+)\)\s*-->\s*$")
FENCE = re.compile(r"^```python\s*$")
PAGES = sorted(p for p in DOCS.rglob("*.md")
               if "_build" not in p.parts and "api" not in p.relative_to(DOCS).parts)


def python_blocks(path: Path):
    """``(first line number, code, skip reason or None)`` of each ```python block."""
    lines = path.read_text(encoding="utf-8").split("\n")
    out, i = [], 0
    while i < len(lines):
        if FENCE.match(lines[i]):
            m = SKIP.match(lines[i - 1]) if i else None
            j = i + 1
            while not lines[j].startswith("```"):
                j += 1
            out.append((i + 2, "\n".join(lines[i + 1:j]), m.group("reason") if m else None))
            i = j
        i += 1
    return out


RUN_PAGES = [p for p in PAGES if any(r is None for _, _, r in python_blocks(p))]


def test_runner_finds_the_guides_code():
    """The runner sees the blocks (a fence spelled differently would silently run nothing)."""
    assert len(RUN_PAGES) >= 4, [str(p) for p in RUN_PAGES]
    assert any(p.name == "paper-experiment.md" for p in RUN_PAGES)
    text = "".join(p.read_text(encoding="utf-8") for p in PAGES)
    assert text.count("```python") == sum(len(python_blocks(p)) for p in PAGES)


@pytest.mark.parametrize("page", RUN_PAGES, ids=[str(p.relative_to(DOCS)) for p in RUN_PAGES])
def test_page_code_runs(page, tmp_path, monkeypatch, kernels):
    """Every unskipped ```python block of the page runs without error (their own asserts
    check what the page says the code shows)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("MPLBACKEND", "Agg")
    ns = {"__name__": f"docs_{page.stem}"}
    for line, code, reason in python_blocks(page):
        if reason is not None:
            continue
        try:
            exec(compile(code, f"{page.relative_to(ROOT)}:{line}", "exec"), ns)
        except Exception as e:  # name the block, not only the line inside it
            raise AssertionError(f"{page.relative_to(ROOT)}, block at line {line}: "
                                 f"{type(e).__name__}: {e}") from e


def test_every_public_name_is_documented():
    """The same check the Sphinx build fails on (docs/_ext/pkmcross_api.py)."""
    assert pkmcross_api.undocumented() == []


def _fake_module(name, doc, **attrs):
    mod = types.ModuleType(name, doc)
    for k, v in attrs.items():
        setattr(mod, k, v)
    mod.__all__ = list(attrs)
    sys.modules[name] = mod
    return mod


def test_undocumented_check_names_what_is_missing(monkeypatch):
    """A function, a method and a constant without documentation, and a module without a
    docstring, are each reported; documented ones are not."""
    def documented():
        """Has one."""

    def bare():
        pass

    class Thing:
        """A class."""

        def method(self):
            pass

        def fine(self):
            """Documented."""

    for name in ("_docs_fake_a", "_docs_fake_b"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    _fake_module("_docs_fake_a", "A module.", documented=documented, bare=bare, Thing=Thing,
                 LIMIT=3)
    _fake_module("_docs_fake_b", None, documented=documented)
    found = pkmcross_api.undocumented(("_docs_fake_a", "_docs_fake_b"))
    assert set(found) == {"_docs_fake_a.bare", "_docs_fake_a.Thing.method",
                          "_docs_fake_a.LIMIT", "_docs_fake_b"}
    sys.modules.pop("_docs_fake_a")
    sys.modules.pop("_docs_fake_b")


def test_constants_documented_where_assigned():
    """A re-exported constant is found in the module that assigns it, with its #: text."""
    home = pkmcross_api.constant_home("pkmcross.control", "FLAG_HELD")
    assert home == "pkmcross.control.diagnostics"
    assert "previous torque" in pkmcross_api._attr_docs(home)["FLAG_HELD"]


def test_cli_reference_follows_the_parser():
    """Every command and nested command of build_parser() has a section with all its
    options; a command added to the parser (as ``export``, ``identify`` were)
    appears without touching the docs."""
    from pkmcross.cli import build_parser

    parser = build_parser()

    def walk(entries):
        for title, _, _, _, rows, children in entries:
            yield title, rows
            yield from walk(children)

    def parser_commands(p, name="pkmcross"):
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub_name, sub in action.choices.items():
                    title = f"{name} {sub_name}"
                    flags = {s for a in sub._actions for s in a.option_strings
                             if not isinstance(a, argparse._HelpAction) and a.help != argparse.SUPPRESS}
                    yield title, flags
                    yield from parser_commands(sub, title)

    sections = {t: rows for t, rows in walk(pkmcross_api.cli_sections(parser))}
    expected = dict(parser_commands(parser))
    assert set(sections) == set(expected)
    assert "pkmcross campaign run" in sections
    for title, flags in expected.items():
        shown = {f.split()[0].rstrip(",") for row in sections[title] for f in row[0].split(", ")}
        assert flags <= shown, (title, flags - shown)

    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    new = sub.add_parser("frobnicate", help="a command added later", description="Frobs.")
    new.add_argument("--format", choices=("c", "json"), default="json", help="what to write")
    entry = next(e for e in pkmcross_api.cli_sections(parser) if e[0] == "pkmcross frobnicate")
    assert entry[1] == "a command added later"
    assert ("--format FORMAT", "what to write", "c, json", "json") in entry[4]


def test_docstring_bars_and_name_lists():
    """|x| in a docstring is escaped for reST except in literals; ``name : text`` lists
    become bullets with their continuation lines."""
    assert pkmcross_api.escape_bars(["peak |τ| here", "``a|b``", "| line block"]) == [
        "peak \\|τ\\| here", "``a|b``", "| line block"]
    assert pkmcross_api.escape_bars(["Example::", "", "    |x|", "after |y|"]) == [
        "Example::", "", "    |x|", "after \\|y\\|"]
    assert pkmcross_api.name_lists(["Text.", "qa : joints,", "    rad.", "x : pose."]) == [
        "Text.", "", "* **qa** — joints,", "  rad.", "* **x** — pose."]


def test_figures_are_made_by_the_commands_their_pages_show():
    """Every image a page shows is in docs/make_figures.py, listed with that page and a
    command written on it; every listed image exists."""
    shown = {}
    for page in PAGES:
        for img in re.findall(r"(?:!\[[^\]]*\]\(|```{figure} )(?:\.\./)*images/([^)\s]+)",
                              page.read_text(encoding="utf-8")):
            shown.setdefault(img, set()).add(str(page.relative_to(DOCS)))
    assert shown, "no figure found: the pattern is wrong"
    for img, pages in shown.items():
        assert img in make_figures.FIGURES, f"{img} (on {sorted(pages)}) has no command"
    for img, (page, command, _) in make_figures.FIGURES.items():
        assert (DOCS / "images" / img).exists(), img
        text = (DOCS / page).read_text(encoding="utf-8")
        for line in (command if isinstance(command, tuple) else (command,)):
            assert line in text, f"{page} does not show {line!r}, which makes {img}"
        if img in shown:
            assert page in shown[img], f"{img} is listed for {page}, shown on {shown[img]}"


def test_every_module_with_a_public_api_is_in_the_reference():
    """A module that declares ``__all__`` is in the API reference's PUBLIC_MODULES (so the
    undocumented-name check covers it), unless it is a compiled twin (``*_nb``), a CLI
    command's module (documented by its parser) or a shipped robot's declaration."""
    import ast
    src = ROOT / "src"
    missing = []
    for f in sorted((src / "pkmcross").rglob("*.py")):
        if "__pycache__" in f.parts:       # generated modules (rewritten while tests run)
            continue
        mod = f.relative_to(src).with_suffix("").as_posix().replace("/", ".")
        mod = mod[:-len(".__init__")] if mod.endswith(".__init__") else mod
        if (mod.endswith("_nb") or mod.endswith(".declaration")
                or (mod.startswith("pkmcross.cli.") and mod.count(".") == 2)):
            continue
        tree = ast.parse(f.read_text(encoding="utf-8"))
        names = {t.id for n in tree.body if isinstance(n, (ast.Assign, ast.AnnAssign))
                 for t in (n.targets if isinstance(n, ast.Assign) else [n.target])
                 if isinstance(t, ast.Name)}
        if "__all__" in names and mod not in pkmcross_api.PUBLIC_MODULES:
            missing.append(mod)
    assert not missing, f"public modules missing from docs/_ext/pkmcross_api.py: {missing}"
