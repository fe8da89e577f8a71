"""Compiled twin of :class:`~pkmcross.model.FiveBar` (and of the five-bar part of
:class:`~pkmcross.model.FiveBarDyad`): the same closures, Jacobians, dynamics and
geometric models, written as loops over flat arrays for numba.

Parameter vector ``p`` (see :func:`params`): A11 (2), A21 (2), l11, l12, l21, l22, zz11,
zz21, m3, fs (2), foff (2), fv (2), m12, m22, c12, c22, I12, I22 — 23 values, SI.
Every formula cites the numpy method it mirrors; tests hold the two together.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel

__all__ = ["params", "N_PARAMS"]

N_PARAMS = 23


def params(fb) -> np.ndarray:
    """Flat parameter vector of a FiveBar."""
    return np.array([*fb.A11, *fb.A21, fb.l11, fb.l12, fb.l21, fb.l22, fb.zz11, fb.zz21, fb.m3,
                     *fb.fs, *fb.foff, *fb.fv, fb.m12, fb.m22, fb.c12, fb.c22, fb.I12, fb.I22],
                    dtype=float)


@kernel
def elbows(p, qa, P):
    """Elbow points A_i2 into P (2, 2) (FiveBar.elbows)."""
    P[0, 0] = p[0] + p[4] * math.cos(qa[0])
    P[0, 1] = p[1] + p[4] * math.sin(qa[0])
    P[1, 0] = p[2] + p[6] * math.cos(qa[1])
    P[1, 1] = p[3] + p[6] * math.sin(qa[1])


@kernel
def kin_ab(p, x, qa, xd, qad, A, B, b):
    """A, B, b of eqs. (1), (26) (FiveBar.kinematics; independent of the passive joints)."""
    for i in range(2):
        l1 = p[4] if i == 0 else p[6]
        c, s = math.cos(qa[i]), math.sin(qa[i])
        rx = x[0] - (p[2 * i] + l1 * c)
        ry = x[1] - (p[2 * i + 1] + l1 * s)
        rdx = xd[0] + l1 * s * qad[i]
        rdy = xd[1] - l1 * c * qad[i]
        A[i, 0] = rx
        A[i, 1] = ry
        B[i, 0] = 0.0
        B[i, 1] = 0.0
        B[i, i] = -l1 * (-rx * s + ry * c)
        b[i] = rdx * rdx + rdy * rdy + l1 * qad[i] ** 2 * (rx * c + ry * s)


@kernel
def kin(p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d):
    """A, B, Jx, Ja, Jd, b, d (FiveBar.kinematics)."""
    kin_ab(p, x, qa, xd, qad, A, B, b)
    for i in range(2):
        l1 = p[4] if i == 0 else p[6]
        c, s = math.cos(qa[i]), math.sin(qa[i])
        rx = x[0] - (p[2 * i] + l1 * c)
        ry = x[1] - (p[2 * i + 1] + l1 * s)
        rdx = xd[0] + l1 * s * qad[i]
        rdy = xd[1] - l1 * c * qad[i]
        th = qa[i] + qd[i]
        thd = qad[i] + qdd[i]
        ct, st = math.cos(th), math.sin(th)
        r_ut = rx * ct + ry * st
        Jx[i, 0] = -st
        Jx[i, 1] = ct
        Ja[i, 0] = 0.0
        Ja[i, 1] = 0.0
        Ja[i, i] = l1 * (s * st + c * ct) + r_ut
        Jd[i, 0] = 0.0
        Jd[i, 1] = 0.0
        Jd[i, i] = r_ut
        d[i] = (l1 * qad[i] ** 2 * (-c * st + s * ct)
                - 2.0 * thd * (rdx * ct + rdy * st)
                - thd * thd * (-rx * st + ry * ct))


@kernel
def friction(p, qad, v_c, out):
    """fs·sign(q̇) (tanh(q̇/v_c) when v_c > 0) + f_off + fv·q̇ (FiveBar.friction)."""
    for i in range(2):
        w = qad[i]
        if v_c > 0.0:
            sh = math.tanh(w / v_c)
        else:
            sh = 1.0 if w > 0 else (-1.0 if w < 0 else 0.0)
        out[i] = p[11 + i] * sh + p[13 + i] + p[15 + i] * w


@kernel
def dyn(p, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx):
    """Ma, ca, Md, cd, Mx, cx (FiveBar.dynamics), friction regularised when v_c > 0."""
    for i in range(2):
        for j in range(4):
            Ma[i, j] = 0.0
            Md[i, j] = 0.0
        cd[i] = 0.0
        cx[i] = 0.0
        Mx[i, 0] = 0.0
        Mx[i, 1] = 0.0
        Mx[i, i] = p[10]
    Ma[0, 0] = p[8]
    Ma[1, 1] = p[9]
    friction(p, qad, v_c, ca)
    for i in range(2):
        m, c, inertia = p[17 + i], p[19 + i], p[21 + i]
        if m == 0.0 and inertia == 0.0:
            continue
        l1 = p[4] if i == 0 else p[6]
        cq, sq = math.cos(qd[i]), math.sin(qd[i])
        M11 = m * (l1 * l1 + c * c + 2 * l1 * c * cq) + inertia
        M12 = m * (c * c + l1 * c * cq) + inertia
        M22 = m * c * c + inertia
        hh = m * l1 * c * sq
        q1d, q2d = qad[i], qdd[i]
        Ma[i, i] += M11
        Ma[i, 2 + i] += M12
        Md[i, i] += M12
        Md[i, 2 + i] += M22
        ca[i] += -hh * (2 * q1d * q2d + q2d * q2d)
        cd[i] += hh * q1d * q1d


@kernel
def igm(p, x, wm, qa):
    """Closed-form IGM (FiveBar.igm_array); returns False where x is unreachable."""
    for i in range(2):
        vx = x[0] - p[2 * i]
        vy = x[1] - p[2 * i + 1]
        l1 = p[4] if i == 0 else p[6]
        l2 = p[5] if i == 0 else p[7]
        r = math.hypot(vx, vy)
        if r == 0.0:
            return False
        c = (l1 * l1 + r * r - l2 * l2) / (2 * l1 * r)
        if c > 1.0 or c < -1.0:
            return False
        qa[i] = math.atan2(vy, vx) + wm[i] * math.acos(c)
    return True


@kernel
def passive(p, x, qa, qd):
    """qd = θ_i − q_i1, θ_i the distal-link angles (FiveBar.passive)."""
    for i in range(2):
        l1 = p[4] if i == 0 else p[6]
        rx = x[0] - (p[2 * i] + l1 * math.cos(qa[i]))
        ry = x[1] - (p[2 * i + 1] + l1 * math.sin(qa[i]))
        qd[i] = math.atan2(ry, rx) - qa[i]


@kernel
def type2_indicator(p, x, qa):
    """(r_1 × r_2)/(l12 l22) (FiveBar.assembly_indicator)."""
    r1x = x[0] - (p[0] + p[4] * math.cos(qa[0]))
    r1y = x[1] - (p[1] + p[4] * math.sin(qa[0]))
    r2x = x[0] - (p[2] + p[6] * math.cos(qa[1]))
    r2y = x[1] - (p[3] + p[6] * math.sin(qa[1]))
    return (r1x * r2y - r1y * r2x) / (p[5] * p[7])


@kernel
def leg_residuals(p, x, qa, h):
    """|r_i| − l_i2 (the first half of FiveBar.closures)."""
    for i in range(2):
        l1 = p[4] if i == 0 else p[6]
        l2 = p[5] if i == 0 else p[7]
        h[i] = math.hypot(x[0] - (p[2 * i] + l1 * math.cos(qa[i])),
                          x[1] - (p[2 * i + 1] + l1 * math.sin(qa[i]))) - l2


@kernel
def closures(p, x, qa, qd, h, ha):
    """|r_i| − l_i2 and r_iᵀu⊥(θ_i) (FiveBar.closures)."""
    for i in range(2):
        l1 = p[4] if i == 0 else p[6]
        l2 = p[5] if i == 0 else p[7]
        rx = x[0] - (p[2 * i] + l1 * math.cos(qa[i]))
        ry = x[1] - (p[2 * i + 1] + l1 * math.sin(qa[i]))
        th = qa[i] + qd[i]
        h[i] = math.hypot(rx, ry) - l2
        ha[i] = -rx * math.sin(th) + ry * math.cos(th)


@kernel
def dgm_consistent(p, qa, prev, x, q_used):
    """(FiveBar.dgm_consistent) The DGM branch nearest ``prev``; when qa cannot be
    assembled, the type 2 point of the nearest assemblable qa (Newton to rounding) or,
    for coincident elbows, ``prev`` projected onto the distal circle. Writes x and q_used;
    returns 0 (qa used as is), 1 (projected) or 2 (no consistent configuration)."""
    l1, l2 = p[5], p[7]
    q_used[0] = qa[0]
    q_used[1] = qa[1]
    P0x = p[0] + p[4] * math.cos(qa[0])
    P0y = p[1] + p[4] * math.sin(qa[0])
    P1x = p[2] + p[6] * math.cos(qa[1])
    P1y = p[3] + p[6] * math.sin(qa[1])
    ex, ey = P1x - P0x, P1y - P0y
    dist = math.hypot(ex, ey)
    if dist < 1e-12:
        if abs(l1 - l2) > 1e-12:
            return 2
        vx, vy = prev[0] - P0x, prev[1] - P0y
        nv = math.hypot(vx, vy)
        if nv > 0:
            x[0] = P0x + l1 * vx / nv
            x[1] = P0y + l1 * vy / nv
        else:
            x[0] = P0x
            x[1] = P0y + l1
        return 0
    if abs(l1 - l2) <= dist <= l1 + l2:
        ux, uy = ex / dist, ey / dist
        a = (l1 * l1 - l2 * l2 + dist * dist) / (2 * dist)
        h2 = l1 * l1 - a * a
        if h2 >= 0:
            h = math.sqrt(h2)
            bx, by = P0x + a * ux, P0y + a * uy
            c1x, c1y = bx - h * uy, by + h * ux
            c2x, c2y = bx + h * uy, by - h * ux
            if math.hypot(c1x - prev[0], c1y - prev[1]) <= math.hypot(c2x - prev[0], c2y - prev[1]):
                x[0], x[1] = c1x, c1y
            else:
                x[0], x[1] = c2x, c2y
            return 0
    target = l1 + l2 if dist > l1 + l2 else abs(l1 - l2)
    q0, q1 = qa[0], qa[1]
    for _ in range(12):
        P0x = p[0] + p[4] * math.cos(q0)
        P0y = p[1] + p[4] * math.sin(q0)
        P1x = p[2] + p[6] * math.cos(q1)
        P1y = p[3] + p[6] * math.sin(q1)
        ex, ey = P1x - P0x, P1y - P0y
        dist = math.hypot(ex, ey)
        if dist < 1e-12:
            return 2
        ex /= dist
        ey /= dist
        if abs(dist - target) <= 1e-15 * target:
            break
        g0 = -(ex * (-p[4] * math.sin(q0)) + ey * (p[4] * math.cos(q0)))
        g1 = ex * (-p[6] * math.sin(q1)) + ey * (p[6] * math.cos(q1))
        gg = g0 * g0 + g1 * g1
        if gg < 1e-24:
            return 2
        q0 -= (dist - target) * g0 / gg
        q1 -= (dist - target) * g1 / gg
    P0x = p[0] + p[4] * math.cos(q0)
    P0y = p[1] + p[4] * math.sin(q0)
    P1x = p[2] + p[6] * math.cos(q1)
    P1y = p[3] + p[6] * math.sin(q1)
    ex, ey = P1x - P0x, P1y - P0y
    dist = math.hypot(ex, ey)
    a = (l1 * l1 - l2 * l2 + dist * dist) / (2 * dist)
    x[0] = P0x + a * ex / dist
    x[1] = P0y + a * ey / dist
    q_used[0] = q0
    q_used[1] = q1
    return 1
