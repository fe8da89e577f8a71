"""Compiled twins of the mechanisms (numba), dispatched on a mechanism id.

``spec(mechanism)`` gives ``(mid, params)`` — an integer id and the flat parameter vector
— for the mechanisms that have kernels, None for the others; every other function here
takes ``(mid, p, ...)`` and dispatches to the mechanism's kernel module. Adding a mechanism
means adding its module and a branch in each function.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel
from pkmcross.model.robots.five_bar import model_nb as _fb
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.five_bar_dyad import model_nb as _dy
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.model.robots.three_rpr import model_nb as _tr
from pkmcross.model.robots.three_rpr.model import ThreeRPR

__all__ = ["spec", "MID_FIVE_BAR", "MID_FIVE_BAR_DYAD", "MID_THREE_RPR", "kin", "dyn", "igm", "passive_default",
           "passive_nearest", "dgm_consistent", "type2_indicator", "lpjts_indicator",
           "closures", "friction", "x_angle_mask"]

MID_FIVE_BAR = 0
MID_FIVE_BAR_DYAD = 1
MID_THREE_RPR = 2


def spec(mechanism):
    """``(mid, params)`` of a mechanism with kernels, else None."""
    if type(mechanism) is FiveBar:
        return MID_FIVE_BAR, _fb.params(mechanism)
    if type(mechanism) is FiveBarDyad:
        return MID_FIVE_BAR_DYAD, _dy.params(mechanism)
    if type(mechanism) is ThreeRPR:
        return MID_THREE_RPR, _tr.params(mechanism)
    return None


@kernel
def kin(mid, p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d):
    if mid == MID_FIVE_BAR:
        _fb.kin(p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d)
    elif mid == MID_FIVE_BAR_DYAD:
        _dy.kin(p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d)
    else:
        _tr.kin(p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d)


@kernel
def dyn(mid, p, x, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx):
    if mid == MID_FIVE_BAR:
        _fb.dyn(p, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx)
    elif mid == MID_FIVE_BAR_DYAD:
        _dy.dyn(p, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx)
    else:
        _tr.dyn(p, x, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx)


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


@kernel
def friction(mid, p, qad, v_c, out):
    if mid == MID_THREE_RPR:
        _tr.friction(p, qad, v_c, out)
    else:
        _fb.friction(p, qad, v_c, out)


@kernel
def igm(mid, p, x, wm, qa):
    """IGM into qa; False when x is unreachable."""
    if mid == MID_THREE_RPR:
        return _tr.igm(p, x, qa)
    return _fb.igm(p, x, wm, qa)


@kernel
def passive_default(mid, p, x, qa, qd):
    """The default passive branch (Mechanism.passive); False when there is none."""
    if mid == MID_FIVE_BAR:
        _fb.passive(p, x, qa, qd)
        return True
    if mid == MID_THREE_RPR:
        _tr.passive(p, x, qd)
        return True
    return _dy.dyad_joints(p, x, p[_dy._C + 8], qd)


@kernel
def passive_nearest(mid, p, x, qa, prev, qd):
    """The passive branch nearest ``prev`` (Mechanism.passive_nearest)."""
    if mid == MID_FIVE_BAR:
        _fb.passive(p, x, qa, qd)
        return True
    if mid == MID_THREE_RPR:
        _tr.passive(p, x, qd)
        return True
    return _dy.passive_nearest(p, x, qa, prev, qd)


@kernel
def dgm_consistent(mid, p, qa, prev, x, q_used):
    """See :meth:`Mechanism.dgm_consistent`: 0 as measured, 1 projected, 2 failed."""
    if mid == MID_THREE_RPR:
        return _tr.dgm_consistent(p, qa, prev, x, q_used)
    return _fb.dgm_consistent(p, qa, prev, x, q_used)


@kernel
def type2_indicator(mid, p, x, qa):
    if mid == MID_THREE_RPR:
        return _tr.type2_indicator(p, x)
    return _fb.type2_indicator(p, x, qa)


@kernel
def lpjts_indicator(mid, p, x, qa, qd):
    if mid == MID_FIVE_BAR_DYAD:
        return _dy.lpjts_indicator(p, qd)
    if mid == MID_THREE_RPR:
        return _tr.lpjts_indicator(p, x, qd)
    # the five-bar's Jd is diagonal: det/Π|rows| is the product of the entries' signs
    s = 1.0
    for i in range(2):
        l1 = p[4] if i == 0 else p[6]
        rx = x[0] - (p[2 * i] + l1 * math.cos(qa[i]))
        ry = x[1] - (p[2 * i + 1] + l1 * math.sin(qa[i]))
        th = qa[i] + qd[i]
        r_ut = rx * math.cos(th) + ry * math.sin(th)
        s *= 1.0 if r_ut > 0 else (-1.0 if r_ut < 0 else 0.0)
    return s


@kernel
def x_angle_mask(mid):
    """Bit i set when the platform coordinate x_i is an angle (rad: its declaration's unit),
    followed modulo 2π by the DGM estimator."""
    if mid == MID_THREE_RPR:
        return 4
    return 0


@kernel
def closures(mid, p, x, qa, qd, h, ha):
    if mid == MID_FIVE_BAR:
        _fb.closures(p, x, qa, qd, h, ha)
    elif mid == MID_FIVE_BAR_DYAD:
        _dy.closures(p, x, qa, qd, h, ha)
    else:
        _tr.closures(p, x, qa, qd, h, ha)


