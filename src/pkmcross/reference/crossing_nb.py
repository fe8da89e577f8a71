"""Compiled twin (numba) of the reference sampling of :mod:`pkmcross.reference.crossing`:
the piecewise polynomial x(t) and its joint-space image.

A *sample* ``des`` of the reference: x (n), ẋ (n), qa (n), q̇a (n), q̈a (n), qd (n_d),
q̇d (n_d) — :func:`sample_size`.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.linalg_nb import kernel, lu_factor, lu_solve, matvec
from pkmcross.model import mechanism_nb as mk


@kernel
def sample_size(n, nd):
    return 5 * n + 2 * nd


# ---- reference samples from a piecewise polynomial (CrossingTrajectory) -----------------
@kernel
def ppoly_eval(breaks, coefs, rest, t, x, v, a):
    """(CrossingTrajectory.cartesian) x, ẋ, ẍ of the piecewise quintic at t; at rest (zero
    velocity and acceleration, exact position) before the first break, after the last and
    exactly at the segment ends flagged in ``rest``."""
    P = coefs.shape[0]
    n = coefs.shape[2]
    if t <= breaks[0] or t >= breaks[P]:
        r = 0 if t <= breaks[0] else P
        for j in range(n):
            x[j] = rest[r, 1 + j]
            v[j] = 0.0
            a[j] = 0.0
        return
    lo = 0
    hi = P - 1
    while lo < hi:                     # last piece whose start is < t (numpy: side "left")
        mid = (lo + hi + 1) // 2
        if breaks[mid] < t:
            lo = mid
        else:
            hi = mid - 1
    if lo + 1 <= P and breaks[lo + 1] == t and rest[lo + 1, 0] != 0.0:
        for j in range(n):
            x[j] = rest[lo + 1, 1 + j]
            v[j] = 0.0
            a[j] = 0.0
        return
    pc = lo
    tau = t - breaks[pc]
    for j in range(n):
        c0, c1, c2, c3, c4, c5 = (coefs[pc, 0, j], coefs[pc, 1, j], coefs[pc, 2, j],
                                  coefs[pc, 3, j], coefs[pc, 4, j], coefs[pc, 5, j])
        x[j] = c0 + tau * (c1 + tau * (c2 + tau * (c3 + tau * (c4 + tau * c5))))
        v[j] = c1 + tau * (2 * c2 + tau * (3 * c3 + tau * (4 * c4 + tau * 5 * c5)))
        a[j] = 2 * c2 + tau * (6 * c3 + tau * (12 * c4 + tau * 20 * c5))


@kernel
def joint_sample(mid, p, n, nd, wm, x, v, a, des, qd_ddot):
    """(Reference._joint_rows, Reference.passive) the full reference sample at platform
    (x, ẋ, ẍ): IGM, passive joints, eqs. (1), (26) solved with B, q̇d from eq. (2).
    Returns False when x is not reachable."""
    q = np.empty(n)
    if not mk.igm(mid, p, x, wm, q):
        return False
    qd = np.empty(nd)
    if not mk.passive_default(mid, p, x, q, qd):
        return False
    zn = np.zeros(n)
    zd = np.zeros(nd)
    A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, p, x, q, qd, zn, zn, zd)
    LU = B.copy()
    piv = np.empty(n, np.int64)
    lu_factor(LU, piv)
    qdot = np.empty(n)
    matvec(A, v, qdot)
    lu_solve(LU, piv, qdot)
    for i in range(n):
        qdot[i] = -qdot[i]
    mk.kin(mid, p, x, q, qd, v, qdot, zd, A, B, Jx, Ja, Jd, b, d)
    qdd = np.empty(n)
    matvec(A, a, qdd)
    for i in range(n):
        qdd[i] += b[i]
    lu_solve(LU, piv, qdd)
    for i in range(n):
        des[i] = x[i]
        des[n + i] = v[i]
        des[2 * n + i] = q[i]
        des[3 * n + i] = qdot[i]
        des[4 * n + i] = -qdd[i]
    if nd > 0:
        r = np.empty(nd)
        for k in range(nd):
            acc = 0.0
            for j in range(n):
                acc += Jx[k, j] * v[j] - Ja[k, j] * qdot[j]
            r[k] = acc
        LUd = Jd.copy()
        pivd = np.empty(nd, np.int64)
        lu_factor(LUd, pivd)
        lu_solve(LUd, pivd, r)
        for k in range(nd):
            des[5 * n + k] = qd[k]
            des[5 * n + nd + k] = r[k]
        # q̈d from eq. (27) with d at the full rates
        mk.kin(mid, p, x, q, qd, v, qdot, r, A, B, Jx, Ja, Jd, b, d)
        for k in range(nd):
            acc = d[k]
            for j in range(n):
                acc += Jx[k, j] * a[j] + Ja[k, j] * qdd[j]     # qdd holds −q̈a here
            qd_ddot[k] = acc
        lu_solve(LUd, pivd, qd_ddot)
    return True


@kernel
def sample_rows(mid, p, n, nd, wm, breaks, coefs, rest, t, out, qd_ddot):
    """(Reference.tabulate) the reference samples at times t (N,) into out (N, sample) and
    q̈d into qd_ddot (N, n_d), from the piecewise polynomial; returns the index of the first
    unreachable sample or -1."""
    x = np.empty(n)
    v = np.empty(n)
    a = np.empty(n)
    for k in range(t.shape[0]):
        ppoly_eval(breaks, coefs, rest, t[k], x, v, a)
        if not joint_sample(mid, p, n, nd, wm, x, v, a, out[k], qd_ddot[k]):
            return k
    return -1
