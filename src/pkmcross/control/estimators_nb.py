"""Compiled twin (numba) of :class:`pkmcross.control.estimators.DGMEstimator`."""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel, lu_factor, lu_solve, matvec, svd
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.idm_nb import _pinv, inv_cond_sv, sigma_blend


@kernel
def est_size(n, nd):
    """DGM estimator state: estimates so far (0, 1, 2 = two or more), t, x (n), ẋ (n),
    qd (n_d), q̇d (n_d), then the estimate before: t_prev, x_prev (n)."""
    return 3 + 3 * n + 2 * nd


# ---- estimator (estimators.DGMEstimator) ------------------------------------------------
@kernel
def dgm_estimate(mid, p, n, nd, W, eps, t, qa_meas, qad, des, est, x, q, qd, xd, qdd):
    """(DGMEstimator.estimate) platform and passive state from the encoders; ``est`` holds
    the previous estimate and is updated. Returns the estimator flag (0 or 1)."""
    if est[0] == 0.0:
        pred = des[0:n].copy()
        xd_prior = np.zeros(n)
    else:
        # (DGMEstimator._prediction) x + ẋ Δt at the second call, then the line through
        # the last two estimates
        dt = t - est[1]
        o = 2 + 2 * n + 2 * nd                      # t_prev, x_prev
        two = est[0] >= 2.0 and est[1] > est[o]
        pred = np.empty(n)
        for i in range(n):
            v = ((est[2 + i] - est[o + 1 + i]) / (est[1] - est[o]) if two
                 else est[2 + n + i])
            pred[i] = est[2 + i] + v * dt
        xd_prior = est[2 + n:2 + 2 * n].copy()
    st = mk.dgm_consistent(mid, p, qa_meas, pred, x, q)
    flag = 0
    if st == 2:
        for i in range(n):
            x[i] = pred[i]
            q[i] = qa_meas[i]
        flag = 1
    elif st == 1:
        flag = 1
    # passive joints: branch nearest the prediction (the desired qd at the first call)
    prevd = np.empty(nd)
    if est[0] == 0.0:
        for i in range(nd):
            prevd[i] = des[5 * n + i]
    else:
        dt = t - est[1]
        for i in range(nd):
            prevd[i] = est[2 + 2 * n + i] + est[2 + 2 * n + nd + i] * dt
    if nd > 0:
        if not mk.passive_nearest(mid, p, x, q, prevd, qd):
            for i in range(nd):
                qd[i] = prevd[i]
            flag = 1
    zero_n = np.zeros(n)
    zero_d = np.zeros(nd)
    A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, p, x, q, qd, zero_n, zero_n, zero_d)
    Aw = A.copy()
    for i in range(n):
        for j in range(n):
            Aw[i, j] /= W[j]
    U = np.empty((n, n))
    s = np.empty(n)
    V = np.empty((n, n))
    svd(Aw, U, s, V)
    sig = sigma_blend(inv_cond_sv(s), eps)
    rhs = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc -= B[i, j] * qad[j]
        rhs[i] = acc
    for i in range(n):
        xd[i] = 0.0
    if sig > 0:
        LU = A.copy()
        piv = np.empty(n, np.int64)
        lu_factor(LU, piv)
        r = rhs.copy()
        lu_solve(LU, piv, r)
        for i in range(n):
            xd[i] += sig * r[i]
    if sig < 1:
        # kernel_direction of Aw (sign: largest component positive), back to plain units
        k = np.empty(n)
        big = 0
        for i in range(n):
            k[i] = V[i, n - 1]
            if abs(k[i]) > abs(k[big]):
                big = i
        sgn = 1.0 if k[big] >= 0 else -1.0
        nk = 0.0
        for i in range(n):
            k[i] = sgn * k[i] / W[i]
            nk += k[i] * k[i]
        nk = math.sqrt(nk)
        for i in range(n):
            k[i] /= nk
        Ae = np.empty((n + 1, n))
        be = np.empty(n + 1)
        for i in range(n):
            for j in range(n):
                Ae[i, j] = A[i, j]
            be[i] = rhs[i]
        kp = 0.0
        for j in range(n):
            Ae[n, j] = k[j]
            kp += k[j] * xd_prior[j]
        be[n] = kp
        Aep = np.empty((n, n + 1))
        _pinv(Ae, Aep)                      # lstsq of a full-column-rank system
        sol = np.empty(n)
        matvec(Aep, be, sol)
        for i in range(n):
            xd[i] += (1 - sig) * sol[i]
    finite = True
    for i in range(n):
        if not math.isfinite(xd[i]):
            finite = False
    if not finite:
        for i in range(n):
            xd[i] = xd_prior[i]
        flag = 1
    for i in range(nd):
        qdd[i] = 0.0
    if nd > 0:
        qdd_prior = np.zeros(nd)
        if est[0] != 0.0:
            for i in range(nd):
                qdd_prior[i] = est[2 + 2 * n + nd + i]
        mk.kin(mid, p, x, q, qd, zero_n, zero_n, zero_d, A, B, Jx, Ja, Jd, b, d)
        Ud = np.empty((nd, nd))
        sd = np.empty(nd)
        Vd = np.empty((nd, nd))
        svd(Jd, Ud, sd, Vd)
        sp = sigma_blend(inv_cond_sv(sd), eps)
        rd = np.empty(nd)
        for r in range(nd):
            acc = 0.0
            for j in range(n):
                acc += Jx[r, j] * xd[j] - Ja[r, j] * qad[j]
            rd[r] = acc
        if sp > 0:
            LUd = Jd.copy()
            pivd = np.empty(nd, np.int64)
            lu_factor(LUd, pivd)
            r2 = rd.copy()
            lu_solve(LUd, pivd, r2)
            for i in range(nd):
                qdd[i] += sp * r2[i]
        if sp < 1:
            kd = np.empty(nd)
            big = 0
            for i in range(nd):
                kd[i] = Vd[i, nd - 1]
                if abs(kd[i]) > abs(kd[big]):
                    big = i
            sgn = 1.0 if kd[big] >= 0 else -1.0
            Je = np.empty((nd + 1, nd))
            bd = np.empty(nd + 1)
            for r in range(nd):
                for j in range(nd):
                    Je[r, j] = Jd[r, j]
                bd[r] = rd[r]
            kp = 0.0
            for j in range(nd):
                Je[nd, j] = sgn * kd[j]
                kp += sgn * kd[j] * qdd_prior[j]
            bd[nd] = kp
            Jep = np.empty((nd, nd + 1))
            _pinv(Je, Jep)
            sol = np.empty(nd)
            matvec(Jep, bd, sol)
            for i in range(nd):
                qdd[i] += (1 - sp) * sol[i]
    o = 2 + 2 * n + 2 * nd
    if est[0] != 0.0:                               # the estimate before this one
        est[o] = est[1]
        for i in range(n):
            est[o + 1 + i] = est[2 + i]
    est[0] = 2.0 if est[0] != 0.0 else 1.0
    est[1] = t
    for i in range(n):
        est[2 + i] = x[i]
        est[2 + n + i] = xd[i]
    for i in range(nd):
        est[2 + 2 * n + i] = qd[i]
        est[2 + 2 * n + nd + i] = qdd[i]
    return flag


