"""Compiled twin (numba) of :class:`pkmcross.control.estimators.DGMEstimator`."""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel, lu_factor, lu_solve, matvec, svd
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.idm_nb import _pinv, _pinv_rcond, inv_cond_sv, sigma_blend


@kernel
def est_size(n, nd):
    """DGM estimator state: estimates so far (0, 1, 2 = two or more), t, x (n), ẋ (n),
    qd (n_d), q̇d (n_d), then the estimate before: t_prev, x_prev (n)."""
    return 3 + 3 * n + 2 * nd


# ---- the DGM rule (estimators.dgm_platform / dgm_passive; constants DGM_* there) --------
_ITERS, _HALVINGS, _ROOT_TOL, _MIRROR_TOL, _PROJ_X, _FD = 60, 12, 1e-10, 1e-5, 1e2, 1e-7
_FD_HESS, _ACCEPT_TOL, _FOLD_RADIUS, _FLOOR = 1e-6, 1e-10, 1e-2, 64 * 2.220446049250313e-16


@kernel
def _res(mid, p, which, x, qa, qd, z, out):
    """Residual of the rule at z: h(z, qa) (which 0, z = x) or h_a(x, qa, z) (which 1)."""
    _res_s(mid, p, which, x, qa, qd, z, out, np.empty(x.shape[0]), np.empty(qd.shape[0]))


@kernel
def _res_s(mid, p, which, x, qa, qd, z, out, h, ha):
    """_res with the closures' scratch arrays h (n), ha (n_d) given (no allocation)."""
    n = x.shape[0]
    if which == 0:
        mk.closures(mid, p, z, qa, qd, h, ha)
        for i in range(n):
            out[i] = h[i]
    else:
        mk.closures(mid, p, x, qa, z, h, ha)
        for i in range(qd.shape[0]):
            out[i] = ha[i]


@kernel
def _fd_jac(mid, p, which, x, qa, qd, z, W, J):
    """(estimators._fd) ∂res/∂z by central differences, steps _FD / W."""
    k = z.shape[0]
    rp = np.empty(k)
    rm = np.empty(k)
    for j in range(k):
        d = _FD / W[j]
        zp = z.copy()
        zm = z.copy()
        zp[j] += d
        zm[j] -= d
        _res(mid, p, which, x, qa, qd, zp, rp)
        _res(mid, p, which, x, qa, qd, zm, rm)
        for i in range(k):
            J[i, j] = (rp[i] - rm[i]) / (2 * d)


@kernel
def _fd_fwd(mid, p, which, x, qa, qd, z, W, r, J, rp, zp, h, ha):
    """(estimators._fd with f0) ∂res/∂z by forward differences from r = res(z), steps _FD / W
    (rp, zp (k,), h, ha: scratch)."""
    k = z.shape[0]
    for j in range(k):
        zp[j] = z[j]
    for j in range(k):
        d = _FD / W[j]
        zp[j] = z[j] + d
        _res_s(mid, p, which, x, qa, qd, zp, rp, h, ha)
        zp[j] = z[j]
        for i in range(k):
            J[i, j] = (rp[i] - r[i]) / d


@kernel
def _on_closures(z, r, J, W):
    """(estimators._on_closures)."""
    return _on_closures_tol(z, r, J, W, _ROOT_TOL)


@kernel
def _on_closures_tol(z, r, J, W, tol):
    """(estimators._on_closures with tol)."""
    k = z.shape[0]
    size = 1e-3
    for i in range(k):
        size = max(size, abs(z[i] * W[i]))
    for i in range(k):
        g = 0.0
        for j in range(J.shape[1]):
            g += (J[i, j] / W[j]) ** 2
        if not abs(r[i]) <= tol * size * math.sqrt(g):
            return False
    return True


@kernel
def _dist2(z, ref, W):
    s = 0.0
    for i in range(z.shape[0]):
        s += ((z[i] - ref[i]) * W[i]) ** 2
    return s


@kernel
def _newton(mid, p, which, x, qa, qd, z, W):
    """(estimators._newton) Levenberg–Marquardt in place on z; True when on the closures.
    Its work arrays are allocated once per solve."""
    k = z.shape[0]
    r = np.empty(k)
    r1 = np.empty(k)
    J = np.empty((k, k))
    JtJ = np.empty((k, k))
    M = np.empty((k, k))
    g = np.empty(k)
    dzw = np.empty(k)
    piv = np.empty(k, np.int64)
    z1 = np.empty(k)
    rp = np.empty(k)
    zp = np.empty(k)
    h = np.empty(x.shape[0])
    ha = np.empty(qd.shape[0])
    mu = -1.0
    current = False                     # r and J are at z
    for _ in range(_ITERS):
        _res_s(mid, p, which, x, qa, qd, z, r, h, ha)
        _fd_fwd(mid, p, which, x, qa, qd, z, W, r, J, rp, zp, h, ha)
        current = True
        if _on_closures_tol(z, r, J, W, _FLOOR):
            break
        for i in range(k):
            acc = 0.0
            for l in range(k):
                acc += J[l, i] / W[i] * r[l]
            g[i] = acc
            for j in range(k):
                acc = 0.0
                for l in range(k):
                    acc += (J[l, i] / W[i]) * (J[l, j] / W[j])
                JtJ[i, j] = acc
        if mu < 0:
            dmax = 1e-300
            for i in range(k):
                dmax = max(dmax, JtJ[i, i])
            mu = 1e-3 * dmax
        r0 = 0.0
        for i in range(k):
            r0 += r[i] * r[i]
        r0 = math.sqrt(r0)
        dec = False
        for _ls in range(_HALVINGS):
            for i in range(k):
                for j in range(k):
                    M[i, j] = JtJ[i, j]
                M[i, i] += mu
                dzw[i] = g[i]
            if lu_factor(M, piv):
                lu_solve(M, piv, dzw)
            for i in range(k):
                z1[i] = z[i] - dzw[i] / W[i]
            _res_s(mid, p, which, x, qa, qd, z1, r1, h, ha)
            s1 = 0.0
            for i in range(k):
                s1 += r1[i] * r1[i]
            if math.sqrt(s1) < r0:
                mu /= 3.0
                dec = True
                break
            mu *= 4.0
        if not dec:
            break
        step = 0.0
        for i in range(k):
            step = max(step, abs(dzw[i]))
            z[i] = z1[i]
        current = False
        if step <= 1e-14:
            break
    for i in range(k):
        if not math.isfinite(z[i]):
            return False
    if not current:
        _res_s(mid, p, which, x, qa, qd, z, r, h, ha)
        _fd_fwd(mid, p, which, x, qa, qd, z, W, r, J, rp, zp, h, ha)
    return _on_closures(z, r, J, W)


@kernel
def _wrap_near(z, ref, mask):
    for i in range(z.shape[0]):
        if mask & (1 << i):
            z[i] -= 2 * math.pi * math.floor((z[i] - ref[i] + math.pi) / (2 * math.pi))


@kernel
def _fold_ic(mid, p, which, x, qa, qd, z, W):
    """(estimators._mirror_needed's matrix) 1/κ of the mechanism's A W⁻¹ at x = z (which 0)
    or of Jd at qd = z (which 1)."""
    n = qa.shape[0]
    zn = np.zeros(n)
    zd = np.zeros(qd.shape[0])
    if which == 0:
        A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, p, z, qa, qd, zn, zn, zd)
        M = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                M[i, j] = A[i, j] / W[j]
    else:
        A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, p, x, qa, z, zn, zn, zd)
        M = Jd.copy()
    k = M.shape[0]
    U = np.empty((k, k))
    s = np.empty(k)
    V = np.empty((k, k))
    svd(M, U, s, V)
    return inv_cond_sv(s)


@kernel
def _nearest_root(mid, p, which, x, qa, qd, pred, W, mask, z):
    """(estimators._nearest_root) into z; True when found."""
    k = pred.shape[0]
    for i in range(k):
        z[i] = pred[i]
    if not _newton(mid, p, which, x, qa, qd, z, W):
        return False
    _wrap_near(z, pred, mask)
    d1 = _dist2(z, pred, W)
    if d1 > _MIRROR_TOL * _MIRROR_TOL and (
            math.sqrt(d1) > _FOLD_RADIUS * _fold_ic(mid, p, which, x, qa, qd, z, W)):
        z2 = np.empty(k)
        for i in range(k):
            z2[i] = 2 * pred[i] - z[i]
        if _newton(mid, p, which, x, qa, qd, z2, W):
            _wrap_near(z2, pred, mask)
            if _dist2(z2, pred, W) < d1:
                for i in range(k):
                    z[i] = z2[i]
    return True


@kernel
def _jz(mid, p, z, S, Wt, qd, h, J):
    """h and J = ∂h/∂z at z = (S x, qa′) (J (n, 2n); x-steps _FD / Wt as _Closures.jac)."""
    n = S.shape[0]
    x = np.empty(n)
    q = np.empty(n)
    for i in range(n):
        x[i] = z[i] / S[i]
        q[i] = z[n + i]
    _res(mid, p, 0, x, q, qd, x, h)
    Jx = np.empty((n, n))
    Jq = np.empty((n, n))
    _fd_jac(mid, p, 0, x, q, qd, x, Wt, Jx)
    _fd_q(mid, p, x, q, qd, Jq)
    for i in range(n):
        for j in range(n):
            J[i, j] = Jx[i, j] / S[j]
            J[i, n + j] = Jq[i, j]
    return _on_closures(x, h, Jx, Wt)


@kernel
def _pinv_wide(J, out):
    """pinv(J) (2n, n) of J (n, 2n), rcond 1e-12, as (Jᵀ)⁺ transposed."""
    n, m2 = J.shape
    Jt = np.empty((m2, n))
    for i in range(n):
        for j in range(m2):
            Jt[j, i] = J[i, j]
    P = np.empty((n, m2))
    _pinv_rcond(Jt, 1e-12, P)
    for i in range(n):
        for j in range(m2):
            out[j, i] = P[i, j]


@kernel
def _normals(mid, p, z, S, nd, N):
    """(estimators._project.normals) [A W⁻¹ _PROJ_X, B] at z = (S x, qa′), exact."""
    n = S.shape[0]
    x = np.empty(n)
    q = np.empty(n)
    for i in range(n):
        x[i] = z[i] / S[i]
        q[i] = z[n + i]
    zn = np.zeros(n)
    zd = np.zeros(nd)
    A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, p, x, q, zd, zn, zn, zd)
    for i in range(n):
        for j in range(n):
            N[i, j] = A[i, j] / S[j]
            N[i, n + j] = B[i, j]


@kernel
def _project(mid, p, qa, qd, pred, W, x, q):
    """(estimators._project) the nearest point of the closures to (pred, qa): onto them by
    damped minimum-norm Gauss–Newton in (W x, qa′), then Newton on the KKT conditions in
    (W x / _PROJ_X, qa′); True when step 1 converged (x, q set)."""
    n = pred.shape[0]
    m2 = 2 * n
    S1 = W.copy()
    S = np.empty(n)
    for i in range(n):
        S[i] = W[i] / _PROJ_X
    z = np.empty(m2)
    for i in range(n):
        z[i] = S1[i] * pred[i]
        z[n + i] = qa[i]
    h = np.empty(n)
    h1 = np.empty(n)
    J = np.empty((n, m2))
    Pw = np.empty((m2, n))
    z1 = np.empty(m2)
    for _ in range(_ITERS):
        if _jz(mid, p, z, S1, W, qd, h, J):
            break
        _pinv_wide(J, Pw)
        dz = np.empty(m2)
        matvec(Pw, h, dz)
        r0 = 0.0
        for i in range(n):
            r0 += h[i] * h[i]
        r0 = math.sqrt(r0)
        lam = 1.0
        dec = False
        for _ls in range(_HALVINGS):
            for j in range(m2):
                z1[j] = z[j] - lam * dz[j]
            xx = np.empty(n)
            qq = np.empty(n)
            for i in range(n):
                xx[i] = z1[i] / S1[i]
                qq[i] = z1[n + i]
            _res(mid, p, 0, xx, qq, qd, xx, h1)
            r1 = 0.0
            for i in range(n):
                r1 += h1[i] * h1[i]
            if math.sqrt(r1) < r0:
                dec = True
                break
            lam *= 0.5
        if not dec:
            break
        for j in range(m2):
            z[j] = z1[j]
    for j in range(m2):
        if not math.isfinite(z[j]):
            return False
    if not _jz(mid, p, z, S1, W, qd, h, J):
        return False
    for i in range(n):
        x[i] = z[i] / S1[i]
        q[i] = z[n + i]
    # 2. Newton on the KKT conditions (z − z0) + Jᵀμ = 0, h = 0
    z0 = np.empty(m2)
    w = np.empty(m2)
    for i in range(n):
        z0[i] = S[i] * pred[i]
        z0[n + i] = qa[i]
        w[i] = S[i] * x[i]
        w[n + i] = q[i]
    nd = qd.shape[0]
    N = np.empty((n, m2))
    _normals(mid, p, w, S, nd, N)
    _pinv_wide(N, Pw)                                 # μ = −(Nᵀ)⁺ (w − z0) = −(N⁺)ᵀ (w − z0)
    mu = np.zeros(n)
    for i in range(n):
        acc = 0.0
        for j in range(m2):
            acc += Pw[j, i] * (w[j] - z0[j])
        mu[i] = -acc
    m3 = 3 * n
    Jp = np.empty((n, m2))
    Jm = np.empty((n, m2))
    step = 1e300
    for _ in range(_ITERS):
        _jz(mid, p, w, S, W, qd, h, J)
        _normals(mid, p, w, S, nd, N)
        K = np.zeros((m3, m3))
        for j in range(m2):
            wp = w.copy()
            wp[j] = w[j] + _FD_HESS
            _normals(mid, p, wp, S, nd, Jp)
            wp[j] = w[j] - _FD_HESS
            _normals(mid, p, wp, S, nd, Jm)
            for r in range(m2):
                acc = 0.0
                for i in range(n):
                    acc += (Jp[i, r] - Jm[i, r]) * mu[i]
                K[r, j] = acc / (2 * _FD_HESS) + (1.0 if r == j else 0.0)
        for i in range(n):
            for j in range(m2):
                K[m2 + i, j] = J[i, j]
                K[j, m2 + i] = N[i, j]
        rhs = np.empty(m3)
        for j in range(m2):
            acc = w[j] - z0[j]
            for i in range(n):
                acc += N[i, j] * mu[i]
            rhs[j] = -acc
        for i in range(n):
            rhs[m2 + i] = -h[i]
        LU = K.copy()
        piv = np.empty(m3, np.int64)
        d = rhs.copy()
        if lu_factor(LU, piv):
            lu_solve(LU, piv, d)
        else:
            Pk = np.empty((m3, m3))
            _pinv_rcond(K, 1e-12, Pk)
            matvec(Pk, rhs, d)
        fin = True
        for j in range(m3):
            if not math.isfinite(d[j]):
                fin = False
        if not fin:
            step = 1e300
            break
        wmax = 1.0
        dmax = 0.0
        for j in range(m2):
            w[j] += d[j]
            wmax = max(wmax, abs(w[j]))
            dmax = max(dmax, abs(d[j]))
        for i in range(n):
            mu[i] += d[m2 + i]
        last = step
        step = dmax / wmax
        if last <= _ACCEPT_TOL:                 # converged, and one more step
            step = last
            break
    if step <= _ACCEPT_TOL and _jz(mid, p, w, S, W, qd, h, J):
        for i in range(n):
            x[i] = w[i] / S[i]
            q[i] = w[n + i]
    return True


@kernel
def _fd_q(mid, p, x, qa, qd, Jq):
    """∂h/∂qa by central differences (steps _FD)."""
    n = x.shape[0]
    h = np.empty(n)
    ha = np.empty(qd.shape[0])
    hm = np.empty(n)
    for j in range(n):
        qp = qa.copy()
        qm = qa.copy()
        qp[j] += _FD
        qm[j] -= _FD
        mk.closures(mid, p, x, qp, qd, h, ha)
        mk.closures(mid, p, x, qm, qd, hm, ha)
        for i in range(n):
            Jq[i, j] = (h[i] - hm[i]) / (2 * _FD)


@kernel
def dgm_platform(mid, p, nd, qa, pred, W, x, q):
    """(estimators.dgm_platform) into x, q; returns the flag (0 or 1)."""
    n = pred.shape[0]
    qd0 = np.zeros(nd)
    mask = mk.x_angle_mask(mid)
    if _nearest_root(mid, p, 0, pred, qa, qd0, pred, W, mask, x):
        for i in range(n):
            q[i] = qa[i]
        return 0
    if _project(mid, p, qa, qd0, pred, W, x, q):
        _wrap_near(x, pred, mask)
        return 1
    for i in range(n):
        x[i] = pred[i]
        q[i] = qa[i]
    return 1


@kernel
def dgm_passive(mid, p, x, qa, pred_d, qd):
    """(estimators.dgm_passive) into qd; returns the flag (0 or 1)."""
    nd = pred_d.shape[0]
    if _nearest_root(mid, p, 1, x, qa, pred_d, pred_d, np.ones(nd), 0, qd):
        return 0
    for i in range(nd):
        qd[i] = pred_d[i]
    return 1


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
    flag = dgm_platform(mid, p, nd, qa_meas, pred, W, x, q)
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
        if dgm_passive(mid, p, x, q, prevd, qd):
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


