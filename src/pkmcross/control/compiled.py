"""Which backend a controller runs on: ``"numpy"`` (the readable oracle) or the compiled
step, which is the C library's (:class:`~pkmcross.deploy.backend.CStep`, compiled with the
system C compiler at first use). ``"compiled"`` and ``"c"`` name the same implementation:
the numba controller kernels it replaced were retired once the C step, called from the
compiled loop, cost no more than they did (docs/deploy.md, ``benchmarks/bench_cloop.py``).
"""

from __future__ import annotations

import warnings

from pkmcross.core.errors import InputError
from pkmcross.deploy.build import CompilerMissing, find_compiler
from pkmcross.model.declaration import Robot

__all__ = ["choose_backend", "kernels_available", "BACKENDS"]

#: the values of a controller's ``backend`` argument (None: the compiled step where it can run)
BACKENDS = (None, "numpy", "compiled", "c")
_warned = []


def _declared(model) -> bool:
    """Whether the C library can hold ``model``: a registry robot's declaration is known."""
    return (isinstance(getattr(model, "robot", None), Robot)
            or isinstance(getattr(type(model), "declaration", None), Robot))


def kernels_available(ctrl) -> bool:
    """Whether ``ctrl`` can run the compiled (C) step: its law is one of the library's, its
    estimator a built-in one, its model a declared robot."""
    est = getattr(ctrl, "estimator", None)
    return (_declared(ctrl.model)
            and getattr(est, "name", None) in ("desired", "dgm")
            and type(est).__module__.startswith("pkmcross."))


def choose_backend(ctrl, backend, law_ok=True) -> str:
    """``"c"`` or ``"numpy"``: ``backend`` when the controller can run on it, the C step
    for None where it can (and a C compiler is there: without one, numpy, said once in a
    ``RuntimeWarning``), else numpy. ``law_ok``: whether the controller's law has a C step.

    Raises ``InputError`` for an unknown backend, or ``"compiled"``/``"c"`` for a controller
    the C library cannot hold (``CompilerMissing`` when no C compiler is found)."""
    if backend not in BACKENDS:
        raise InputError(f"backend must be 'numpy', 'compiled', 'c' or None ('compiled' and "
                         f"'c' both name the C library's step), got {backend!r}")
    avail = law_ok and kernels_available(ctrl)
    if backend in ("compiled", "c"):
        if not avail:
            raise InputError(f"backend={backend!r} (the C library's step) needs a robot of the "
                             f"registry (got a {type(ctrl.model).__name__}) and a built-in "
                             "estimator ('desired' or 'dgm'); use backend='numpy'")
        find_compiler()                    # CompilerMissing names what to install
        return "c"
    if backend == "numpy" or not avail:
        return "numpy"
    try:
        find_compiler()
    except CompilerMissing as e:
        if not _warned:
            _warned.append(True)
            warnings.warn(f"{e}; the controllers run on numpy (slower)", RuntimeWarning,
                          stacklevel=3)
        return "numpy"
    return "c"
