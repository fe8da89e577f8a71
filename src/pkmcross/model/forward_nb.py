"""Compiled twins (numba) of the KKT plants, with their RK4 integration and the quantities
a simulation reads from a plant state.

Plant kinds and their parameter vectors ``pp``:

* ``KIND_FIVE_BAR`` (0) — :class:`~pkmcross.plants.KKTFiveBar`, the massless-distal
  five-bar in (qa, x), written from the geometry (independent of the model code): A11 (2),
  A21 (2), l11, l12, l21, l22, zz11, zz21, m3, fs (2), foff (2), fv (2), v_c. State
  (qa, x, q̇a, ẋ).
* ``KIND_GENERIC`` (1) — :class:`~pkmcross.plants.KKTPlant` on a mechanism with kernels:
  mid, v_c, n, n_d, then the mechanism's parameters. State (qa, qd, x, q̇a, q̇d, ẋ).
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel, lu_factor, lu_solve
from pkmcross.model import mechanism_nb as mk

__all__ = ["KIND_FIVE_BAR", "KIND_GENERIC"]

KIND_FIVE_BAR = 0
KIND_GENERIC = 1


@kernel
def _sgn(w, v_c):
    if v_c > 0.0:
        return math.tanh(w / v_c)
    return 1.0 if w > 0 else (-1.0 if w < 0 else 0.0)


@kernel
def five_bar_derivative(pp, z, tau, dz):
    """(kkt.kkt_forward) ż of the KKT five-bar in (qa, x)."""
    K = np.zeros((6, 6))
    rhs = np.zeros(6)
    v_c = pp[17]
    for i in range(2):
        bx, by = pp[2 * i], pp[2 * i + 1]
        l1 = pp[4] if i == 0 else pp[6]
        c, s = math.cos(z[i]), math.sin(z[i])
        ex, ey = bx + l1 * c, by + l1 * s
        dex, dey = -l1 * s, l1 * c
        rx, ry = z[2] - ex, z[3] - ey
        drx, dry = z[6] - dex * z[4 + i], z[7] - dey * z[4 + i]
        # constraint row i: [Cq | Cx] in columns 4 + i of K (and its transpose)
        cq = -2.0 * (rx * dex + ry * dey)
        K[4 + i, i] = cq
        K[i, 4 + i] = cq
        K[4 + i, 2] = 2.0 * rx
        K[4 + i, 3] = 2.0 * ry
        K[2, 4 + i] = 2.0 * rx
        K[3, 4 + i] = 2.0 * ry
        gamma = 2.0 * (drx * drx + dry * dry) + 2.0 * z[4 + i] ** 2 * (rx * l1 * c + ry * l1 * s)
        rhs[4 + i] = -gamma
        w = z[4 + i]
        f = pp[11 + i] * _sgn(w, v_c) + pp[13 + i] + pp[15 + i] * w
        rhs[i] = tau[i] - f
    K[0, 0] = pp[8]
    K[1, 1] = pp[9]
    K[2, 2] = pp[10]
    K[3, 3] = pp[10]
    piv = np.empty(6, np.int64)
    lu_factor(K, piv)
    lu_solve(K, piv, rhs)
    for i in range(4):
        dz[i] = z[4 + i]
    for i in range(4):
        dz[4 + i] = rhs[i]


@kernel
def generic_derivative(pp, z, tau, dz):
    """(kkt.KKTPlant.accelerations) ż of the generic KKT plant in (qa, qd, x)."""
    mid = int(pp[0])
    v_c = pp[1]
    n = int(pp[2])
    nd = int(pp[3])
    p = pp[4:]
    m = 2 * n + nd
    qa = z[0:n]
    qd = z[n:n + nd]
    x = z[n + nd:m]
    wa = z[m:m + n]
    wd = z[m + n:m + n + nd]
    xd = z[m + n + nd:2 * m]
    A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, p, x, qa, qd, xd, wa, wd)
    Ma, ca, Md, cd, Mx, cx = mk.dyn_new(mid, p, x, qa, qd, xd, wa, wd, v_c)
    nc = n + nd
    S = m + nc
    K = np.zeros((S, S))
    rhs = np.zeros(S)
    for i in range(n + nd):
        for j in range(n + nd):
            K[i, j] = Ma[i, j] if i < n else Md[i - n, j]
    for i in range(n):
        for j in range(n):
            K[n + nd + i, n + nd + j] = Mx[i, j]
    for i in range(n):                       # rows B q̈a + A ẍ = −b
        for j in range(n):
            K[m + i, j] = B[i, j]
            K[m + i, n + nd + j] = A[i, j]
        rhs[m + i] = -b[i]
    for r in range(nd):                      # rows −Ja q̈a − Jd q̈d + Jx ẍ = −d
        for j in range(n):
            K[m + n + r, j] = -Ja[r, j]
            K[m + n + r, n + nd + j] = Jx[r, j]
        for j in range(nd):
            K[m + n + r, n + j] = -Jd[r, j]
        rhs[m + n + r] = -d[r]
    for i in range(nc):
        for j in range(m):
            K[j, m + i] = K[m + i, j]
    for i in range(n):
        rhs[i] = tau[i] - ca[i]
    for r in range(nd):
        rhs[n + r] = -cd[r]
    for i in range(n):
        rhs[n + nd + i] = -cx[i]
    piv = np.empty(S, np.int64)
    lu_factor(K, piv)
    lu_solve(K, piv, rhs)
    for i in range(m):
        dz[i] = z[m + i]
        dz[m + i] = rhs[i]


@kernel
def derivative(kind, pp, z, tau, dz):
    if kind == KIND_FIVE_BAR:
        five_bar_derivative(pp, z, tau, dz)
    else:
        generic_derivative(pp, z, tau, dz)


@kernel
def rk4(kind, pp, z, tau, duration, dt, out):
    """(Plant.step) RK4 over ``duration`` with ceil(duration/dt) equal sub-steps."""
    nsub = max(1, int(math.ceil(duration / dt - 1e-9)))
    h = duration / nsub
    S = z.shape[0]
    y = z.copy()
    k1 = np.empty(S)
    k2 = np.empty(S)
    k3 = np.empty(S)
    k4 = np.empty(S)
    tmp = np.empty(S)
    for _ in range(nsub):
        derivative(kind, pp, y, tau, k1)
        for i in range(S):
            tmp[i] = y[i] + 0.5 * h * k1[i]
        derivative(kind, pp, tmp, tau, k2)
        for i in range(S):
            tmp[i] = y[i] + 0.5 * h * k2[i]
        derivative(kind, pp, tmp, tau, k3)
        for i in range(S):
            tmp[i] = y[i] + h * k3[i]
        derivative(kind, pp, tmp, tau, k4)
        for i in range(S):
            y[i] = y[i] + (h / 6.0) * (k1[i] + 2 * k2[i] + 2 * k3[i] + k4[i])
    for i in range(S):
        out[i] = y[i]


@kernel
def read(kind, pp, z, lpjts, qa, qad, x, qd, drifts):
    """What a simulation reads from a state: joints, platform, passive joints (generic),
    the crossing indicator (det A, or det J_d when ``lpjts``) and the loop drifts."""
    if kind == KIND_FIVE_BAR:
        for i in range(2):
            qa[i] = z[i]
            qad[i] = z[4 + i]
            x[i] = z[2 + i]
        r = np.empty((2, 2))
        worst = 0.0
        for i in range(2):
            l1 = pp[4] if i == 0 else pp[6]
            l2 = pp[5] if i == 0 else pp[7]
            r[i, 0] = z[2] - (pp[2 * i] + l1 * math.cos(z[i]))
            r[i, 1] = z[3] - (pp[2 * i + 1] + l1 * math.sin(z[i]))
            worst = max(worst, abs(math.hypot(r[i, 0], r[i, 1]) - l2))
        drifts[0] = worst
        if lpjts:
            return 1.0
        return ((r[0, 0] * r[1, 1] - r[0, 1] * r[1, 0])
                / (math.hypot(r[0, 0], r[0, 1]) * math.hypot(r[1, 0], r[1, 1])))
    mid = int(pp[0])
    n = int(pp[2])
    nd = int(pp[3])
    p = pp[4:]
    m = 2 * n + nd
    for i in range(n):
        qa[i] = z[i]
        qad[i] = z[m + i]
        x[i] = z[n + nd + i]
    for i in range(nd):
        qd[i] = z[n + i]
    h = np.empty(n)
    ha = np.empty(nd)
    mk.closures(mid, p, x, qa, qd, h, ha)
    w1 = 0.0
    for i in range(n):
        w1 = max(w1, abs(h[i]))
    w2 = 0.0
    for i in range(nd):
        w2 = max(w2, abs(ha[i]))
    drifts[0] = w1
    drifts[1] = w2
    if lpjts:
        return mk.lpjts_indicator(mid, p, x, qa, qd)
    return mk.type2_indicator(mid, p, x, qa)


@kernel
def accelerations(kind, pp, z, tau, out):
    """The second half of ż (for tests against the other plants)."""
    dz = np.empty(z.shape[0])
    derivative(kind, pp, z, tau, dz)
    h = z.shape[0] // 2
    for i in range(h):
        out[i] = dz[h + i]
