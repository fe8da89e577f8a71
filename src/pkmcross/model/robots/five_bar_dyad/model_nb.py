"""Compiled twin of :class:`~pkmcross.model.FiveBarDyad`: the five-bar part from
:mod:`.five_bar`, the dyad closure, Jacobian, inertia and Coriolis terms.

Parameter vector: the five-bar's 23 values, then C (2), l31, l32, m31, m32, I31, I32,
leg_mode_default — 32 values, SI.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel
from pkmcross.model.robots.five_bar import model_nb as fb

__all__ = ["params", "N_PARAMS"]

N_PARAMS = fb.N_PARAMS + 9
_C = fb.N_PARAMS


def params(mech) -> np.ndarray:
    return np.concatenate([fb.params(mech.five_bar),
                           np.array([*mech.C, mech.l31, mech.l32, mech.m31, mech.m32, mech.I31,
                                     mech.I32, mech.leg_mode_default], dtype=float)])


@kernel
def kin(p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d):
    """(FiveBarDyad.kinematics) A, B, b of the five-bar; Jx = I, Ja = 0,
    Jd = [l31 u⊥(q31) + l32 u⊥(θ), l32 u⊥(θ)], d = l31 u(q31) q̇31² + l32 u(θ) θ̇²."""
    l31, l32 = p[_C + 2], p[_C + 3]
    fb.kin_ab(p, x, qa, xd, qad, A, B, b)
    th = qd[0] + qd[1]
    w1 = qdd[0]
    wt = qdd[0] + qdd[1]
    s1, c1 = math.sin(qd[0]), math.cos(qd[0])
    st, ct = math.sin(th), math.cos(th)
    Jx[0, 0], Jx[0, 1], Jx[1, 0], Jx[1, 1] = 1.0, 0.0, 0.0, 1.0
    Ja[0, 0], Ja[0, 1], Ja[1, 0], Ja[1, 1] = 0.0, 0.0, 0.0, 0.0
    Jd[0, 0] = -l31 * s1 - l32 * st
    Jd[1, 0] = l31 * c1 + l32 * ct
    Jd[0, 1] = -l32 * st
    Jd[1, 1] = l32 * ct
    d[0] = l31 * c1 * w1 * w1 + l32 * ct * wt * wt
    d[1] = l31 * s1 * w1 * w1 + l32 * st * wt * wt


@kernel
def dyn(p, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx):
    """(FiveBarDyad.dynamics) Ma = [Z 0], ca friction, Md = [0 M_dyad], cd Coriolis,
    Mx = m3 I, cx = 0."""
    l31, l32, m1, m2, I1, I2 = p[_C + 2], p[_C + 3], p[_C + 4], p[_C + 5], p[_C + 6], p[_C + 7]
    for i in range(2):
        for j in range(4):
            Ma[i, j] = 0.0
            Md[i, j] = 0.0
        Mx[i, 0] = 0.0
        Mx[i, 1] = 0.0
        Mx[i, i] = p[10]
        cx[i] = 0.0
    Ma[0, 0] = p[8]
    Ma[1, 1] = p[9]
    fb.friction(p, qad, v_c, ca)
    c1, c2 = l31 / 2, l32 / 2
    cq = math.cos(qd[1])
    M11 = I1 + m1 * c1 * c1 + I2 + m2 * (l31 * l31 + c2 * c2 + 2 * l31 * c2 * cq)
    M12 = I2 + m2 * (c2 * c2 + l31 * c2 * cq)
    M22 = I2 + m2 * c2 * c2
    Md[0, 2], Md[0, 3], Md[1, 2], Md[1, 3] = M11, M12, M12, M22
    hh = m2 * l31 * c2 * math.sin(qd[1])
    w1, w2 = qdd[0], qdd[1]
    cd[0] = -hh * (2 * w1 * w2 + w2 * w2)
    cd[1] = hh * w1 * w1


@kernel
def dyad_joints(p, x, lam, qd):
    """(FiveBarDyad.dyad_joints) q31, q32 reaching x in elbow mode lam; False when x is
    out of the dyad's reach."""
    Cx, Cy, l31, l32 = p[_C], p[_C + 1], p[_C + 2], p[_C + 3]
    vx, vy = x[0] - Cx, x[1] - Cy
    r = math.hypot(vx, vy)
    L = l31 + l32
    if r > L * (1 + 1e-9) or r < abs(l31 - l32) * (1 - 1e-9):
        return False
    c = (r * r - l31 * l31 - l32 * l32) / (2 * l31 * l32)
    c = min(1.0, max(-1.0, c))
    q32 = lam * math.acos(c)
    qd[0] = math.atan2(vy, vx) - math.atan2(l32 * math.sin(q32), l31 + l32 * math.cos(q32))
    qd[1] = q32
    return True


@kernel
def passive_nearest(p, x, qa, prev, qd):
    """(Mechanism.passive_nearest) the dyad branch nearest ``prev`` modulo 2π."""
    Cx, Cy, l31, l32 = p[_C], p[_C + 1], p[_C + 2], p[_C + 3]
    vx, vy = x[0] - Cx, x[1] - Cy
    r = math.hypot(vx, vy)
    if r > (l31 + l32) * (1 + 1e-9) or r < abs(l31 - l32) * (1 - 1e-9):
        return False
    c = min(1.0, max(-1.0, (r * r - l31 * l31 - l32 * l32) / (2 * l31 * l32)))
    phi = math.atan2(vy, vx)
    best = 1e300
    for lam in (1.0, -1.0):
        q32 = lam * math.acos(c)
        q31 = phi - math.atan2(l32 * math.sin(q32), l31 + l32 * math.cos(q32))
        e0 = math.atan2(math.sin(q31 - prev[0]), math.cos(q31 - prev[0]))
        e1 = math.atan2(math.sin(q32 - prev[1]), math.cos(q32 - prev[1]))
        dd = e0 * e0 + e1 * e1
        if dd < best:        # ties keep the +1 branch, as the numpy path does
            best = dd
            qd[0] = q31
            qd[1] = q32
    return True


@kernel
def lpjts_indicator(p, qd):
    """sin q32 (FiveBarDyad.lpjts_indicator)."""
    return math.sin(qd[1])


@kernel
def closures(p, x, qa, qd, h, ha):
    """Five-bar leg residuals and x − dyad tip (FiveBarDyad.closures)."""
    fb.leg_residuals(p, x, qa, h)
    Cx, Cy, l31, l32 = p[_C], p[_C + 1], p[_C + 2], p[_C + 3]
    th = qd[0] + qd[1]
    ha[0] = x[0] - (Cx + l31 * math.cos(qd[0]) + l32 * math.cos(th))
    ha[1] = x[1] - (Cy + l31 * math.sin(qd[0]) + l32 * math.sin(th))
