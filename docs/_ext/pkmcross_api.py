"""What the documentation generates, without Sphinx (``tests/test_docs.py`` imports it in
the test environment, which has no Sphinx): the public API's list and its undocumented names,
the API pages' reST, the CLI reference's content from the parser, and the rewriting of
docstrings written for the source reader. ``pkmcross_docs`` is the Sphinx extension on top.
"""

from __future__ import annotations

import argparse
import copy
import functools
import importlib
import inspect
import os
import re

#: the modules of the API reference, in reading order; their ``__all__`` is the public API.
#: Not listed: the compiled twins (``*_nb``, held to the numpy path by the tests), the CLI
#: commands' modules (documented by their parsers), the declarations of the shipped robots.
PUBLIC_MODULES = (
    "pkmcross",
    "pkmcross.core.errors", "pkmcross.core.checks", "pkmcross.core.io", "pkmcross.core.grid",
    "pkmcross.core.sensors", "pkmcross.core.signs", "pkmcross.core.deprecation",
    "pkmcross.core.interrupt",
    "pkmcross.model", "pkmcross.model.mechanism", "pkmcross.model.idm", "pkmcross.model.forward",
    "pkmcross.model.workspace", "pkmcross.model.declaration", "pkmcross.model.declared",
    "pkmcross.model.derive", "pkmcross.model.derive_c", "pkmcross.model.derive_nb",
    "pkmcross.model.model_file",
    "pkmcross.model.robots.declared", "pkmcross.model.robots.five_bar.model",
    "pkmcross.model.robots.five_bar_dyad.model", "pkmcross.model.robots.three_rpr.model",
    "pkmcross.reference", "pkmcross.reference.base", "pkmcross.reference.crossing",
    "pkmcross.reference.contact", "pkmcross.reference.presets",
    "pkmcross.deploy", "pkmcross.deploy.config", "pkmcross.deploy.file",
    "pkmcross.deploy.build", "pkmcross.deploy.binding", "pkmcross.deploy.backend",
    "pkmcross.deploy.sources", "pkmcross.deploy.export",
    "pkmcross.control", "pkmcross.control.controllers", "pkmcross.control.estimators",
    "pkmcross.control.diagnostics", "pkmcross.control.lqr", "pkmcross.control.thresholds",
    "pkmcross.control.compiled", "pkmcross.control.crossing",
    "pkmcross.planning", "pkmcross.planning.planner", "pkmcross.planning.preset",
    "pkmcross.observer.observer",
    "pkmcross.plants", "pkmcross.plants.base", "pkmcross.plants.kkt",
    "pkmcross.plants.pinocchio_five_bar", "pkmcross.plants.pinocchio_five_bar_dyad",
    "pkmcross.plants.pinocchio_three_rpr", "pkmcross.plants.pinocchio_declared",
    "pkmcross.simulation", "pkmcross.simulation.loop", "pkmcross.simulation.result",
    "pkmcross.simulation.metrics", "pkmcross.simulation.record", "pkmcross.simulation.compiled",
    "pkmcross.robots", "pkmcross.robots.registry",
    "pkmcross.identification", "pkmcross.identification.params",
    "pkmcross.identification.recording", "pkmcross.identification.regressor",
    "pkmcross.identification.estimate", "pkmcross.identification.excitation",
    "pkmcross.identification.simulate",
    "pkmcross.experiments.cases", "pkmcross.experiments.batch",
    "pkmcross.experiments.campaigns", "pkmcross.experiments.campaigns.config",
    "pkmcross.experiments.campaigns.run", "pkmcross.experiments.campaigns.store",
    "pkmcross.experiments.campaigns.trial", "pkmcross.experiments.campaigns.report",
    "pkmcross.experiments.observer_study", "pkmcross.experiments.observer_families",
    "pkmcross.experiments.warmup",
    "pkmcross.viz.plotting", "pkmcross.viz.thresholds", "pkmcross.viz.observer_study",
    "pkmcross.cli",
)

#: API pages grouped by layer: (title, module prefix)
GROUPS = (
    ("Package", "pkmcross"), ("core", "pkmcross.core"), ("model", "pkmcross.model"),
    ("reference", "pkmcross.reference"), ("deploy", "pkmcross.deploy"),
    ("control", "pkmcross.control"),
    ("planning", "pkmcross.planning"), ("observer", "pkmcross.observer"),
    ("plants", "pkmcross.plants"), ("simulation", "pkmcross.simulation"),
    ("robots", "pkmcross.robots"), ("identification", "pkmcross.identification"),
    ("experiments", "pkmcross.experiments"),
    ("viz", "pkmcross.viz"), ("cli", "pkmcross.cli"),
)


@functools.lru_cache(maxsize=None)
def _source(modname: str) -> str:
    """A module's source text ("" without source)."""
    try:
        return inspect.getsource(importlib.import_module(modname))
    except (OSError, TypeError):
        return ""


_ASSIGN = re.compile(r"^([A-Za-z_]\w*)\s*(?::[^=]*)?=(?!=)")
_IMPORT = re.compile(r"^from\s+([\w.]+)\s+import\s+(\([^)]*\)|[^\n]*)", re.M)


@functools.lru_cache(maxsize=None)
def _attr_docs(modname: str) -> dict:
    """Documented module-level assignments: name → the ``#:`` comment lines above it (or
    after it on its line), as autodoc reads them."""
    lines = _source(modname).split("\n")
    docs = {}
    for i, line in enumerate(lines):
        m = _ASSIGN.match(line)
        if not m:
            continue
        above = []
        k = i - 1
        while k >= 0 and lines[k].startswith("#:"):
            above.insert(0, lines[k][2:].strip())
            k -= 1
        inline = line.split("#:", 1)[1].strip() if "#:" in line else ""
        text = " ".join(above) or inline
        if text:
            docs[m.group(1)] = text
    return docs


def _is_documentable(obj) -> bool:
    return inspect.isclass(obj) or inspect.isfunction(obj) or inspect.isbuiltin(obj) or (
        callable(obj) and hasattr(obj, "__wrapped__"))


def _own_members(cls):
    """Public methods and properties defined in ``cls`` itself: (name, object)."""
    for name, v in vars(cls).items():
        if name.startswith("_"):
            continue
        if isinstance(v, (staticmethod, classmethod)):
            v = v.__func__
        if inspect.isfunction(v) or isinstance(v, property):
            yield name, v


def _member_doc(cls, name) -> str:
    """The docstring of ``cls.name``, inherited from a base class's method if not its own."""
    for klass in cls.__mro__:
        v = vars(klass).get(name)
        if v is None:
            continue
        if isinstance(v, (staticmethod, classmethod)):
            v = v.__func__
        doc = (v.fget.__doc__ if isinstance(v, property) and v.fget else getattr(v, "__doc__", None))
        if doc and doc.strip():
            return doc
    return ""


def constant_home(modname: str, name: str, _seen=()) -> str:
    """The module whose source assigns the constant ``modname.name``: follows
    ``from X import name`` lines (the module itself when it assigns it, or when the source
    cannot be read)."""
    for m in _IMPORT.finditer(_source(modname)):
        for item in m.group(2).strip("()").replace("\n", " ").split(","):
            parts = item.split("#")[0].split()
            if not parts:
                continue
            orig, alias = parts[0], (parts[2] if len(parts) == 3 and parts[1] == "as" else parts[0])
            if alias == name and m.group(1) not in _seen:
                return constant_home(m.group(1), orig, _seen + (modname,))
    return modname


def canonical_modules(modules=PUBLIC_MODULES) -> dict:
    """``(module, name) -> module`` where the object is documented: the public module that
    defines it (a class's or function's ``__module__``, the module assigning a constant), else
    the first public module (in :data:`PUBLIC_MODULES` order) exporting it."""
    owner_of = {}          # identity of the object -> module
    keys = {}
    for modname in modules:
        mod = importlib.import_module(modname)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name)
            if _is_documentable(obj):
                ident = id(obj)
                home = getattr(obj, "__module__", None)
                if home in modules and getattr(importlib.import_module(home), name, None) is obj:
                    owner_of.setdefault(ident, home)
            elif inspect.ismodule(obj):
                ident = ("module", obj.__name__)
            else:
                home = constant_home(modname, name)
                ident = ("constant", home, name)
                if home in modules:
                    owner_of.setdefault(ident, home)
            owner_of.setdefault(ident, modname)
            keys[(modname, name)] = ident
    return {key: owner_of[ident] for key, ident in keys.items()}


def undocumented(modules=PUBLIC_MODULES) -> list:
    """Public names without documentation: ``"module.name"`` (or ``"module.Class.member"``).

    A module needs a docstring; every name of its ``__all__`` needs one, checked once, in the
    module that documents it (:func:`canonical_modules`): a class or function its own
    docstring, a class its public methods and properties theirs (a method may inherit its
    base class's), a constant a ``#:`` comment (or a string after it) where it is assigned.
    A module without ``__all__`` is reported too (its public names would be a guess).
    """
    missing = []
    canon = canonical_modules(modules)
    for modname in modules:
        mod = importlib.import_module(modname)
        if not (mod.__doc__ or "").strip():
            missing.append(modname)
        if not hasattr(mod, "__all__"):
            missing.append(f"{modname}.__all__")
            continue
        for name in mod.__all__:
            if canon[(modname, name)] != modname:
                continue                         # documented where it lives
            obj = getattr(mod, name)
            if _is_documentable(obj):
                if not (obj.__doc__ or "").strip():
                    missing.append(f"{modname}.{name}")
                if inspect.isclass(obj):
                    missing += [f"{modname}.{name}.{m}" for m, _ in _own_members(obj)
                                if not _member_doc(obj, m).strip()]
            elif not inspect.ismodule(obj):
                home = constant_home(modname, name)
                if not _attr_docs(home).get(name):
                    missing.append(f"{modname}.{name}")
    return missing


def _summary(obj) -> str:
    """The first paragraph of an object's docstring, on one line."""
    doc = inspect.getdoc(obj) or ""
    return " ".join(doc.strip().split("\n\n")[0].split())


def api_rst(modname: str, canon: dict) -> str:
    """The reST of one module's API page."""
    mod = importlib.import_module(modname)
    title = f"``{modname}``"
    out = [title, "=" * len(title), "", f".. automodule:: {modname}", "   :no-members:", ""]
    elsewhere = []
    for name in mod.__all__:
        obj = getattr(mod, name)
        home = canon[(modname, name)]
        if home != modname:
            elsewhere.append((name, home))
            continue
        if inspect.isclass(obj):
            out += [f".. autoclass:: {modname}.{name}", "   :members:", ""]
        elif _is_documentable(obj):
            out += [f".. autofunction:: {modname}.{name}", ""]
        elif inspect.ismodule(obj):
            out += [f"* :mod:`{name} <{obj.__name__}>`", ""]
        else:
            # a constant: its #: comment where it is assigned, its value when short
            doc = _attr_docs(constant_home(modname, name)).get(name, "")
            value = repr(obj)
            out += [f".. py:data:: {name}", f"   :module: {modname}"]
            if len(value) <= 70 and "\n" not in value:
                out += [f"   :value: {value}"]
            out += [""] + ["   " + line for line in escape_bars(doc.split("\n"))] + [""]
    if elsewhere:
        out += [".. rubric:: " + ("Exported here" if len(elsewhere) == len(mod.__all__)
                                  else "Also exported here"), ""]
        for name, home in elsewhere:
            obj = getattr(mod, name)
            role = "class" if inspect.isclass(obj) else ("func" if _is_documentable(obj) else "data")
            what = (_summary(obj) if _is_documentable(obj)
                    else _attr_docs(constant_home(modname, name)).get(name, ""))
            what = escape_bars([what])[0] if what else ""
            out.append(f"* :py:{role}:`{name} <{home}.{name}>` — {what + ' ' if what else ''}"
                       f"(:mod:`{home}`)")
        out.append("")
    return "\n".join(out)


def write_api_pages(srcdir: str, modules=PUBLIC_MODULES) -> list:
    """Write ``reference/api/index.rst`` and one page per module; returns the files written
    (a file is rewritten only when its text changes, so incremental builds stay incremental)."""
    outdir = os.path.join(srcdir, "reference", "api")
    os.makedirs(outdir, exist_ok=True)
    canon = canonical_modules(modules)
    pages = {}
    for modname in modules:
        pages[modname + ".rst"] = api_rst(modname, canon)
    index = ["API reference", "=============", "",
             "Generated from the docstrings of the public modules (each module's ``__all__``).",
             "Arrays are given with their shape and SI unit; angles are radians.", ""]
    for title, prefix in GROUPS:
        mods = ([prefix] if prefix == "pkmcross" else
                [m for m in modules if m == prefix or m.startswith(prefix + ".")])
        if not mods:
            continue
        index += [".. toctree::", f"   :caption: {title}", "   :maxdepth: 1", ""]
        index += [f"   {m}" for m in mods] + [""]
    pages["index.rst"] = "\n".join(index)
    written = []
    for fname, text in pages.items():
        path = os.path.join(outdir, fname)
        old = None
        if os.path.exists(path):
            with open(path, encoding="utf-8") as f:
                old = f.read()
        if old != text:
            with open(path, "w", encoding="utf-8") as f:
                f.write(text)
            written.append(path)
    return written


# --- the CLI reference -------------------------------------------------------------------

def _subcommands(parser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield name, sub, helps.get(name)


def _option_rows(parser):
    rows = []
    for a in parser._actions:
        if isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if a.help == argparse.SUPPRESS:
            continue
        if a.option_strings:
            metavar = ""
            if a.nargs != 0:
                fmt = argparse.HelpFormatter("x")
                shown = copy.copy(a)
                shown.choices = None            # the choices have their own column
                metavar = " " + fmt._format_args(shown, a.dest.upper())
            flag = ", ".join(a.option_strings) + metavar
        else:
            flag = a.metavar if isinstance(a.metavar, str) else a.dest
        help_text = (a.help or "")
        if "%(" in help_text:
            try:
                help_text = help_text % {**vars(a), "prog": parser.prog}
            except (KeyError, TypeError, ValueError):
                pass
        default = ""
        if a.option_strings and a.default not in (None, False, argparse.SUPPRESS) and a.nargs != 0:
            default = repr(a.default) if not isinstance(a.default, str) else a.default
        choices = ", ".join(map(str, a.choices)) if a.choices and not isinstance(a.choices, dict) else ""
        rows.append((flag, help_text, choices, default))
    return rows


def cli_sections(parser, name="pkmcross"):
    """Every command under ``parser`` as nested plain data: ``(title, summary, usage,
    description, option rows, children)`` — what ``.. pkmcross-cli::`` renders."""
    out = []
    for sub_name, sub, summary in _subcommands(parser):
        title = f"{name} {sub_name}"
        out.append((title, summary, sub.format_usage().strip(), (sub.description or "").strip(),
                    _option_rows(sub), cli_sections(sub, title)))
    return out


# --- docstrings written for the source reader -------------------------------------------

def in_literal_block(lines: list) -> list:
    """For each line, whether it lies in a reST literal block (the indented lines after a
    line ending in ``::``)."""
    out, literal_indent = [], None   # indentation of the paragraph that opened the block
    for line in lines:
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if literal_indent is not None and stripped and indent <= literal_indent:
            literal_indent = None
        out.append(literal_indent is not None)
        if literal_indent is None and stripped.endswith("::"):
            literal_indent = indent
    return out


def escape_bars(lines: list) -> list:
    """``|x|`` (an absolute value or norm in a docstring) escaped for reST, where ``|`` starts
    a substitution; inline literals, literal blocks (after ``::``), doctests and table/line
    block lines are left as they are."""
    out = []
    for line, literal in zip(lines, in_literal_block(lines)):
        stripped = line.lstrip()
        if literal or stripped.startswith((">>>", "...", "| ", "+")) or stripped == "|" \
                or "|" not in line:
            out.append(line)
        else:
            parts = line.split("``")
            for i in range(0, len(parts), 2):
                parts[i] = parts[i].replace("|", "\\|")
            out.append("``".join(parts))
    return out


_ITEM = re.compile(r"^(\s*)([A-Za-z_][\w.]*(?:, [A-Za-z_][\w.]*)*) : (.*)$")


def name_lists(lines: list) -> list:
    """``name : text`` lines outside numpydoc sections (the attribute lists of this package's
    dataclasses, continuation lines indented) as a bullet list: ``* **name** — text``.
    Literal blocks (after ``::``) are left as they are."""
    out = []
    item_indent = None               # indentation of the list being rewritten
    for line, literal in zip(lines, in_literal_block(lines)):
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        m = None if literal else _ITEM.match(line)
        if m and (item_indent is None or indent == item_indent):
            if item_indent is None and out and out[-1].strip():
                out.append("")
            item_indent = indent
            out.append(f"{m.group(1)}* **{m.group(2)}** — {m.group(3)}")
        elif not literal and item_indent is not None and stripped and indent > item_indent:
            out.append(" " * (item_indent + 2) + stripped)
        else:
            if item_indent is not None and stripped:
                out.append("")
            item_indent = None
            out.append(line)
    return out


