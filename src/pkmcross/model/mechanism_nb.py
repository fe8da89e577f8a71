"""Compiled twins of the declared robots (numba), dispatched on a mechanism id.

The kernels are the ones :mod:`pkmcross.model.derive_nb` generates from each declaration of
:data:`pkmcross.model.robots.declared.ALL` (the same symbolic terms as the numpy and C
paths), routed by its generated dispatch (:func:`~pkmcross.model.derive_nb.dispatch_module`):
a robot declared and listed there has compiled kernels with no code written for it here.

``spec(mechanism)`` gives ``(mid, params)`` — an integer id and the flat parameter vector of
:func:`~pkmcross.model.derive_nb.params` — for a mechanism of a declared robot, None for the
others (which run on the numpy path); every other function here takes ``(mid, p, ...)``:

* ``closures(mid, p, x, qa, qd, h, ha)``, ``kin(...)``, ``dyn(...)``, ``friction(...)``,
  ``type2_indicator(mid, p, x, qa)``, ``lpjts_indicator(mid, p, x, qa, qd)``;
* ``igm(mid, p, x, wm, qa)``, ``passive_default(mid, p, x, qa, qd)``,
  ``passive_nearest(mid, p, x, qa, prev, qd)`` (False when there is no solution) and
  ``dgm_consistent(mid, p, qa, prev, x, q_used)`` (0 as measured, 1 projected, 2 failed);
  angles in (−π, π] (joint trajectories are unwrapped by their callers);
* :func:`kin_new`, :func:`dyn_new`: kin, dyn into fresh arrays.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.kernel_cache import ensure_generated
from pkmcross.core.linalg_nb import kernel
from pkmcross.model.declared import DeclaredMechanism
from pkmcross.model.derive_nb import dispatch_module
from pkmcross.model.derive_nb import params as _params
from pkmcross.model.robots.declared import ALL

__all__ = ["spec", "MIDS", "kin", "dyn", "kin_new", "dyn_new", "igm", "passive_default",
           "passive_nearest", "dgm_consistent", "type2_indicator", "lpjts_indicator",
           "closures", "friction"]

_D, MIDS = dispatch_module(ALL)
#: MIDS: declared robot name → its mechanism id
# the callers' cached kernels were compiled against one set of generated modules: another
# set (a declaration edited, the generator changed) drops them before any is loaded
ensure_generated(_D.__name__)

closures = _D.closures
kin = _D.kin
dyn = _D.dyn
friction = _D.friction
igm = _D.igm
passive_default = _D.passive_default
passive_nearest = _D.passive_nearest
dgm_consistent = _D.dgm_consistent
type2_indicator = _D.type2_indicator
lpjts_indicator = _D.lpjts_indicator


def _declaration(mechanism):
    """The registered declaration a mechanism computes exactly, else None: a
    DeclaredMechanism of it, or a hand-written model whose own class (not a subclass that
    may override its terms) names it."""
    cls = type(mechanism)
    if cls is DeclaredMechanism:
        robot = mechanism.robot
    elif "declaration" in cls.__dict__:
        robot = cls.__dict__["declaration"]
    else:
        return None
    return robot if ALL.get(getattr(robot, "name", None)) is robot else None


def spec(mechanism):
    """``(mid, params)`` of a mechanism with kernels, else None."""
    robot = _declaration(mechanism)
    if robot is None:
        return None
    return MIDS[robot.name], _params(mechanism)


@kernel
def kin_new(mid, p, x, qa, qd, xd, qad, qdd):
    """:func:`kin` into fresh arrays: (A, B, Jx, Ja, Jd, b, d), sized from qa and qd."""
    n = qa.shape[0]
    nd = qd.shape[0]
    A = np.empty((n, n))
    B = np.empty((n, n))
    Jx = np.empty((nd, n))
    Ja = np.empty((nd, n))
    Jd = np.empty((nd, nd))
    b = np.empty(n)
    d = np.empty(nd)
    kin(mid, p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d)
    return A, B, Jx, Ja, Jd, b, d


@kernel
def dyn_new(mid, p, x, qa, qd, xd, qad, qdd, v_c):
    """:func:`dyn` into fresh arrays: (Ma, ca, Md, cd, Mx, cx), sized from qa and qd."""
    n = qa.shape[0]
    nd = qd.shape[0]
    Ma = np.empty((n, n + nd))
    ca = np.empty(n)
    Md = np.empty((nd, n + nd))
    cd = np.empty(nd)
    Mx = np.empty((n, n))
    cx = np.empty(n)
    dyn(mid, p, x, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx)
    return Ma, ca, Md, cd, Mx, cx
