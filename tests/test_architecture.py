"""The house (issue 21): layers that import only downward, no file cycles, and imports inside
functions only for the optional heavy dependencies.

Read from the source with ``ast`` (nothing is imported): every ``import`` and ``from ...
import`` of a pkmcross module, at the top of a file or inside a function, is an edge.

    core → model → reference → control → planning → observer → simulation → robots
         → identification → experiments → viz → cli, with plants (core and model only) under
         simulation, robots (the registry: core, model, reference and plants) under experiments,
         and deploy (the C library: core and model only) under control

A module may import its own layer and the layers it stands on; ``plants`` stands on core and
model only (the plants are the independent physics: they never see a controller)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = "pkmcross"

BELOW = {
    "core": set(),
    "model": {"core"},
    "reference": {"core", "model"},
    "deploy": {"core", "model"},
    "control": {"core", "model", "reference", "deploy"},
    "planning": {"core", "model", "reference", "control", "deploy"},
    "observer": {"core", "model", "reference", "control", "deploy", "planning"},
    "plants": {"core", "model"},
    "simulation": {"core", "model", "reference", "control", "deploy", "planning", "observer",
                   "plants"},
    "robots": {"core", "model", "reference", "control", "deploy", "planning", "plants"},
    # identification: the recording → model step (issue 24); its simulated recordings use
    # the registry's plants and the closed loop
    "identification": {"core", "model", "reference", "control", "deploy", "planning",
                       "observer", "plants", "simulation", "robots"},
    "experiments": {"core", "model", "reference", "control", "deploy", "planning", "observer",
                    "plants", "simulation", "robots", "identification"},
    "viz": {"core", "model", "reference", "control", "deploy", "planning", "observer", "plants",
            "simulation", "robots", "identification", "experiments"},
    "cli": {"core", "model", "reference", "control", "deploy", "planning", "observer", "plants",
            "simulation", "robots", "identification", "experiments", "viz"},
}
#: the package root re-exports the model and installs the old names' aliases
ROOT_MODULES = {"pkmcross", "pkmcross._moved"}
#: deprecated aliases of names that moved up (one release, each warns): (module, target)
DEPRECATED_ALIASES = {("pkmcross.simulation.result", "pkmcross.viz.plotting"),
                      ("pkmcross.reference", "pkmcross.planning"),
                      ("pkmcross.experiments.observer_study", "pkmcross.viz.observer_study")}
#: the modules that stand on an optional heavy dependency (Pinocchio, matplotlib): imported
#: on use, so that the library works, and starts, without them
HEAVY_MODULES = ("pkmcross.plants.pinocchio_", "pkmcross.viz.")


def _modules() -> dict[str, Path]:
    out = {}
    for f in sorted((SRC / PKG).rglob("*.py")):
        if "__pycache__" in f.parts:       # generated modules (rewritten while tests run)
            continue
        parts = list(f.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = f
    return out


MODULES = _modules()


def _layer(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in BELOW else None


def _imports(mod: str, path: Path):
    """(target module, line, inside a function, third-party top name) for every import."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    out = []

    def visit(node, in_func):
        for ch in ast.iter_child_nodes(node):
            f = in_func or isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(ch, ast.Import):
                for a in ch.names:
                    out.append((a.name, ch.lineno, in_func))
            elif isinstance(ch, ast.ImportFrom):
                if ch.level:
                    base = mod.split(".")
                    if not is_pkg:
                        base = base[:-1]
                    base = base[:len(base) - (ch.level - 1)]
                    name = ".".join(base + ([ch.module] if ch.module else []))
                else:
                    name = ch.module or ""
                for a in ch.names:
                    full = f"{name}.{a.name}"
                    out.append((full if full in MODULES else name, ch.lineno, in_func))
            visit(ch, f)
    visit(tree, False)
    return out


def _edges():
    edges = {}
    for mod, path in MODULES.items():
        edges[mod] = [(t, ln, fn) for t, ln, fn in _imports(mod, path)]
    return edges


#: the import edges, parsed on first use (not at collection: every xdist worker collects)
EDGES = None


def _all_edges():
    global EDGES
    if EDGES is None:
        EDGES = _edges()
    return EDGES


def test_every_import_goes_down_the_layers():
    bad = []
    for mod, imps in _all_edges().items():
        if mod in ROOT_MODULES:
            continue
        here = _layer(mod)
        assert here is not None, f"{mod} is in no layer (one of {sorted(BELOW)})"
        for t, ln, _ in imps:
            if not t.startswith(PKG + ".") or t in ROOT_MODULES:
                if t == PKG:
                    bad.append(f"{mod}:{ln} imports the package root")
                continue
            there = _layer(t)
            if (mod, t) in DEPRECATED_ALIASES:
                continue
            if there != here and there not in BELOW[here]:
                bad.append(f"{MODULES[mod].relative_to(SRC)}:{ln} ({here}) imports {t} ({there})")
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_no_file_cycles():
    graph = {m: {t for t, _, _ in imps if t in MODULES and t != m and t not in ROOT_MODULES
                 # a package's __init__ re-exporting its own modules is not a cycle
                 and not t.startswith(m + ".")}
             for m, imps in _all_edges().items()}
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def strong(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph[v]:
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            strong(v)
    assert not cycles, "file cycles: " + "; ".join(" ↔ ".join(c) for c in cycles)


def test_imports_inside_functions_only_for_heavy_dependencies():
    """The commands (cli) import the library on use, so that ``--help`` and a refused flag
    answer at once; everywhere else a pkmcross import inside a function is of a module on
    an optional heavy dependency (HEAVY_MODULES) or a deprecated alias only."""
    bad = []
    for mod, imps in _all_edges().items():
        if _layer(mod) == "cli":
            continue
        for t, ln, in_func in imps:
            if (in_func and t.startswith(PKG + ".") and not t.startswith(HEAVY_MODULES)
                    and (mod, t) not in DEPRECATED_ALIASES):
                bad.append(f"{MODULES[mod].relative_to(SRC)}:{ln} imports {t} in a function")
    assert not bad, f"{len(bad)} imports inside functions:\n" + "\n".join(bad)


@pytest.mark.parametrize("case", ["upward", "cycle"])
def test_the_checks_catch_what_they_name(case, monkeypatch):
    """The two checks fail on a planted upward import and a planted cycle."""
    edges = {m: list(v) for m, v in _all_edges().items()}
    if case == "upward":
        edges["pkmcross.core.checks"].append(("pkmcross.viz.plotting", 1, False))
        monkeypatch.setitem(globals(), "EDGES", edges)
        with pytest.raises(AssertionError, match="upward imports"):
            test_every_import_goes_down_the_layers()
    else:
        edges["pkmcross.core.checks"].append(("pkmcross.core.signs", 1, False))
        edges["pkmcross.core.signs"].append(("pkmcross.core.checks", 1, False))
        monkeypatch.setitem(globals(), "EDGES", edges)
        with pytest.raises(AssertionError, match="file cycles"):
            test_no_file_cycles()


@pytest.mark.parametrize("old", sorted(__import__("pkmcross._moved").__dict__["_moved"].MOVED))
def test_an_old_module_name_imports_the_new_module_with_a_warning(old, monkeypatch):
    """Every module that moved keeps its old name for one release: the same module object,
    and a DeprecationWarning that names where it went."""
    import importlib
    import sys

    from pkmcross import _moved
    old_full, new_full = f"pkmcross.{old}", f"pkmcross.{_moved.MOVED[old]}"
    import warnings
    new = importlib.import_module(new_full)
    if "." in old:                # its old parent package first (it warns on its own)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            importlib.import_module(old_full.rsplit(".", 1)[0])
    monkeypatch.delitem(sys.modules, old_full, raising=False)
    with pytest.warns(DeprecationWarning, match=new_full.replace(".", r"\.")):
        mod = importlib.import_module(old_full)
    if old in _moved._PACKAGE_VIEWS:                # an old package that became one module
        assert all(getattr(mod, n) is getattr(new, n) for n in dir(new) if not n.startswith("_"))
        return
    assert mod is new
    assert mod.__name__ == new_full                 # the module keeps its own identity


def test_the_names_that_moved_up_warn_and_still_work(tmp_path):
    import pkmcross.reference as reference
    from pkmcross.experiments import observer_study
    from pkmcross.planning import plan_crossing_auto
    from pkmcross.viz.observer_study import study_figure
    with pytest.warns(DeprecationWarning, match=r"pkmcross\.planning\.plan_crossing_auto"):
        assert reference.plan_crossing_auto is plan_crossing_auto
    with pytest.warns(DeprecationWarning, match=r"pkmcross\.viz\.observer_study"):
        assert observer_study.study_figure is study_figure
    with pytest.raises(AttributeError):
        reference.no_such_name
