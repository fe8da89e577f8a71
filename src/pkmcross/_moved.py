"""The modules that moved in the layered layout (issue 21), importable by their old names
for one release with a DeprecationWarning naming the new one.

An old name is an alias of the new module (the same object: ``pkmcross.trajectory is
pkmcross.reference``), so code written against the old paths keeps its behaviour; only
the warning is new. ``python -m pkmcross.warmup`` runs the moved module too."""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
import types
import warnings

#: old module (after "pkmcross.") -> new module
MOVED = {
    "checks": "core.checks",
    "signs": "core.signs",
    "_kernel_cache": "core.kernel_cache",
    "io": "core.io",
    "simulation.sensors": "core.sensors",
    "mechanisms": "model",
    "mechanisms.base": "model.mechanism",
    "mechanisms.kernels": "model.mechanism_nb",
    "mechanisms.kernels.linalg": "core.linalg_nb",
    "mechanisms.five_bar": "model.robots.five_bar.model",
    "mechanisms.five_bar_dyad": "model.robots.five_bar_dyad.model",
    "mechanisms.three_rpr": "model.robots.three_rpr.model",
    "control.idm": "model.idm",
    "workspace": "model.workspace",
    "trajectory": "reference",
    "trajectory.base": "reference.base",
    "trajectory.contact": "reference.contact",
    "trajectory.crossing": "reference.crossing",
    "trajectory.planner": "planning.planner",
    "trajectory.presets": "reference.presets",
    "control.observer": "observer.observer",
    "control.observer_kernels": "observer.observer_nb",
    "plants.kernels": "model.forward_nb",
    "simulation.kernels": "simulation.loop_nb",
    "simulation.batch": "experiments.batch",
    "cases": "experiments.cases",
    "campaigns": "experiments.campaigns",
    "campaigns.config": "experiments.campaigns.config",
    "campaigns.report": "experiments.campaigns.report",
    "campaigns.run": "experiments.campaigns.run",
    "campaigns.store": "experiments.campaigns.store",
    "campaigns.trial": "experiments.campaigns.trial",
    "observer_study": "experiments.observer_study",
    "observer_families": "experiments.observer_families",
    "warmup": "experiments.warmup",
    "plotting": "viz.plotting",
    "thresholds_plot": "viz.thresholds",
}
_PREFIX = "pkmcross."
#: old packages that became one module: their old name is a package-like view of the new
#: module (so that their old submodules still import), not the module itself
_PACKAGE_VIEWS = {"mechanisms.kernels"}


def new_name(old: str) -> str | None:
    """The new full name of an old full module name, None when it did not move."""
    if not old.startswith(_PREFIX):
        return None
    return _PREFIX + MOVED[old[len(_PREFIX):]] if old[len(_PREFIX):] in MOVED else None


class _Alias(importlib.abc.Loader):
    def __init__(self, old: str, new: str):
        self.old, self.new = old, new

    def create_module(self, spec):
        module = importlib.import_module(self.new)
        if self.old[len(_PREFIX):] in _PACKAGE_VIEWS:
            view = types.ModuleType(self.old, module.__doc__)
            view.__path__ = []
            view.__getattr__ = lambda name: getattr(module, name)
            self._saved = None
            return view
        self._saved = (module.__spec__, getattr(module, "__loader__", None),
                       getattr(module, "__file__", None), getattr(module, "__path__", None))
        return module

    def exec_module(self, module):
        if self._saved is None:                        # a package view (see _PACKAGE_VIEWS)
            return
        # the import system stamped the old spec on the module: give it its own back
        spec, loader, file, path = self._saved
        module.__spec__, module.__loader__ = spec, loader
        if file is not None:
            module.__file__ = file
        if path is not None:
            module.__path__ = path

    def get_code(self, fullname):                      # python -m pkmcross.warmup
        return importlib.util.find_spec(self.new).loader.get_code(self.new)


class _Finder(importlib.abc.MetaPathFinder):
    def find_spec(self, fullname, path=None, target=None):
        new = new_name(fullname)
        if new is None:
            return None
        warnings.warn(f"{fullname} moved to {new}; the old name works for one release",
                      DeprecationWarning, stacklevel=2)
        return importlib.util.spec_from_loader(fullname, _Alias(fullname, new))


def install():
    if not any(isinstance(f, _Finder) for f in sys.meta_path):
        sys.meta_path.insert(0, _Finder())
