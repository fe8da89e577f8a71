"""The pkmcross documentation's own Sphinx extension.

* ``builder-inited``: fails the build, naming them, if a public name has no docstring
  (:func:`pkmcross_api.undocumented`; ``tests/test_docs.py`` runs the same check), then
  writes the API reference pages (``reference/api/*.rst``, one per public module of
  :data:`pkmcross_api.PUBLIC_MODULES`, every name of its ``__all__`` documented once, in
  the module that defines it).
* ``autodoc-process-docstring``: ``|x|`` escaped and ``name : text`` lists made bullets
  (:func:`pkmcross_api.escape_bars`, :func:`pkmcross_api.name_lists`).
* ``.. pkmcross-cli::`` renders every command of ``pkmcross.cli.build_parser()`` — usage,
  description and one row per option — so a command added to the parser appears by itself.
* ``.. campaign-schema:: CASE`` and ``.. campaign-meta::`` render the campaign TOML keys of
  ``pkmcross.experiments.campaigns.config``.
"""

from __future__ import annotations

from docutils import nodes
from docutils.parsers.rst import Directive, directives
from docutils.statemachine import StringList
from sphinx.errors import ExtensionError
from sphinx.util import logging

from pkmcross_api import cli_sections, escape_bars, name_lists, undocumented, write_api_pages

logger = logging.getLogger(__name__)


def _on_builder_inited(app):
    missing = undocumented()
    for name in missing:       # one line each; with -W (the documented build) the first fails it
        logger.warning("undocumented public name %s: give it a docstring (a #: comment for a "
                       "constant)", name, type="pkmcross", subtype="undocumented")
    if missing and not app.warningiserror:
        raise ExtensionError(f"{len(missing)} undocumented public names (listed above)")
    write_api_pages(app.srcdir)


class CliDirective(Directive):
    """``.. pkmcross-cli::`` — every command of ``pkmcross`` from its argparse parser."""

    has_content = False

    def _section(self, entry):
        title, summary, usage, description, rows, children = entry
        sec = nodes.section(ids=[nodes.make_id("cli " + title)])
        sec += nodes.title(text=title)
        if summary:
            sec += nodes.paragraph(text=summary)
        usage_block = nodes.literal_block(text=usage)
        usage_block["language"] = "text"          # no highlighting guessed from the words
        sec += usage_block
        for para in description.split("\n\n"):
            if para.strip():
                sec += nodes.paragraph(text=" ".join(para.split()))
        if rows:
            table = nodes.table(classes=["cli-options"])
            tg = nodes.tgroup(cols=4)
            table += tg
            for w in (28, 52, 12, 8):
                tg += nodes.colspec(colwidth=w)
            head = nodes.thead()
            tg += head
            hrow = nodes.row()
            for h in ("option", "what", "choices", "default"):
                e = nodes.entry()
                e += nodes.paragraph(text=h)
                hrow += e
            head += hrow
            body = nodes.tbody()
            tg += body
            for row in rows:
                r = nodes.row()
                for i, cell in enumerate(row):
                    e = nodes.entry()
                    p = nodes.paragraph()
                    p += nodes.literal(text=cell) if i in (0, 3) and cell else nodes.Text(cell)
                    e += p
                    r += e
                body += r
            sec += table
        for child in children:
            sec += self._section(child)
        return sec

    def run(self):
        from pkmcross.cli import build_parser
        return [self._section(e) for e in cli_sections(build_parser())]


def _toml(v) -> str:
    """A default as it is written in a campaign file."""
    if v is None:
        return '"none"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    return repr(v)


class CampaignSchemaDirective(Directive):
    """``.. campaign-schema:: CASE`` — the campaign file's factor keys for CASE."""

    required_arguments = 1

    def run(self):
        from pkmcross.experiments.campaigns.config import schema
        keys = schema(self.arguments[0]).values()
        lines = [".. list-table::", "   :header-rows: 1", "   :widths: 22 8 20 30 40", "",
                 "   * - key", "     - kind", "     - default", "     - allowed", "     - what"]
        for k in keys:
            default = _toml(k.default)
            lines += [f"   * - ``[{k.section}] {k.name}``", f"     - {k.kind}",
                      f"     - ``{default}``", f"     - {k.expected()}",
                      f"     - {k.doc or ''}"]
        node = nodes.container()
        self.state.nested_parse(StringList(lines, source="campaign-schema"), self.content_offset, node)
        return node.children


def _on_docstring(app, what, name, obj, options, lines):
    lines[:] = name_lists(escape_bars(lines))


class CampaignMetaDirective(Directive):
    """``.. campaign-meta::`` — the ``[campaign]`` table's keys (``META_KEYS``)."""

    def run(self):
        from pkmcross.experiments.campaigns.config import META_KEYS
        from pkmcross.experiments.cases import CASES
        lines = [".. list-table::", "   :header-rows: 1", "   :widths: 22 8 10 60", "",
                 "   * - key", "     - kind", "     - required", "     - allowed"]
        for name, (kind, required, expected) in META_KEYS.items():
            if expected is None:
                expected = "one of " + ", ".join(f"``{c}``" for c in CASES)
            lines += [f"   * - ``[campaign] {name}``", f"     - {kind}",
                      f"     - {'yes' if required else 'no'}", f"     - {expected}"]
        node = nodes.container()
        self.state.nested_parse(StringList(lines, source="campaign-meta"), self.content_offset, node)
        return node.children


def setup(app):
    app.connect("builder-inited", _on_builder_inited)
    app.connect("autodoc-process-docstring", _on_docstring)
    directives.register_directive("pkmcross-cli", CliDirective)
    directives.register_directive("campaign-schema", CampaignSchemaDirective)
    directives.register_directive("campaign-meta", CampaignMetaDirective)
    return {"parallel_read_safe": True, "parallel_write_safe": True, "version": "1"}
