"""Which backend a controller runs on: ``"numpy"`` (the readable oracle) or the compiled
step, which is the C library's (:class:`~pkmcross.deploy.backend.CStep`, compiled with the
system C compiler at first use). ``"compiled"`` and ``"c"`` name the same implementation:
the numba controller kernels it replaced were retired once the C step, called from the
compiled loop, cost no more than they did (docs/deploy.md, ``benchmarks/bench_cloop.py``).
"""

from __future__ import annotations

import warnings

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.deploy.build import CompilerMissing, find_compiler
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.declaration import Robot
from pkmcross.reference import crossing_nb as RK

__all__ = ["choose_backend", "kernels_available", "BACKENDS", "ReferenceSampler"]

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


class ReferenceSampler:
    """A crossing reference's sample at one time, by its compiled piecewise polynomial
    (:func:`pkmcross.reference.crossing_nb.sample_rows`, as ``CrossingTrajectory.tabulate``
    samples it), in the C library's row layout (deploy.file.table_rows: qa, q̇a, q̈a, x, ẋ,
    ẍ = 0, qd, q̇d, q̈d = 0): what the C step is passed off the control grid, a few µs
    instead of ``reference.sample`` in Python. :meth:`row` is None for a time it cannot
    sample (the caller then samples in Python); :func:`make` is None for a reference that
    has no compiled sampling (another kind, or a mechanism without kernels)."""

    def __init__(self, reference, breaks, coefs, rest, mid, p):
        m = reference.mechanism
        self.ref, self.n, self.nd = reference, m.n_dof, m.n_d
        self._args = (mid, p, self.n, self.nd,
                      np.asarray(getattr(reference, "working_mode", np.ones(self.n)), float),
                      breaks, coefs, rest)
        self._t = np.zeros(1)
        self._out = np.zeros((1, RK.sample_size(self.n, self.nd)))
        self._qdd = np.zeros((1, self.nd))
        self._unwrap = reference.joint_unwrap_guide() is not None
        self._row = np.zeros(6 * self.n + 3 * self.nd)

    @classmethod
    def make(cls, reference):
        """The sampler of ``reference``, or None when it has no compiled sampling."""
        pp = getattr(reference, "piecewise_polynomial", None)
        m = getattr(reference, "mechanism", None)
        sp = mk.spec(m) if m is not None else None
        if pp is None or sp is None:
            return None
        br, co, rest = (np.ascontiguousarray(a, dtype=float) for a in pp())
        return cls(reference, br, co, rest, sp[0], sp[1])

    def row(self, t):
        """The row (6n + 3nd,) at t, or None."""
        if not np.isfinite(t):
            return None
        self._t[0] = t
        if RK.sample_rows(*self._args, self._t, self._out, self._qdd) >= 0:
            return None
        n, nd, o, r = self.n, self.nd, self._out[0], self._row
        if self._unwrap:                     # the IGM's joints onto the continuous branch
            o[2 * n:3 * n] = self.ref.unwrap_joints(self._t, o[None, 2 * n:3 * n])[0]
        r[0:n], r[n:2 * n], r[2 * n:3 * n] = o[2 * n:3 * n], o[3 * n:4 * n], o[4 * n:5 * n]
        r[3 * n:4 * n], r[4 * n:5 * n] = o[0:n], o[n:2 * n]
        r[6 * n:6 * n + nd], r[6 * n + nd:6 * n + 2 * nd] = o[5 * n:5 * n + nd], o[5 * n + nd:]
        return r
