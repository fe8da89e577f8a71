"""Compiled twin (numba) of the numeric parts of :class:`~pkmcross.observer.observer.ModeObserver`:
the joint-space terms of one hypothesis (:func:`~pkmcross.observer.observer.hypothesis_terms`)
and the window fits behind the pairwise log-likelihood ratios
(:meth:`~pkmcross.observer.observer.ModeObserver.pairwise_llr`,
:func:`~pkmcross.observer.observer.window_fit`).

Same arithmetic as the numpy reference, organised for speed: the positions are integrated by
recursion instead of the integration matrices, the initial state of each joint is projected
out in closed form and the friction impulses through their normal equations, whose Gram
matrix is a sum of polynomials in the sample index (closed form) — the reference
orthonormalises them by QR. The per-record bookkeeping (the terms, continuity, merges, the
decision) is one kernel, :func:`step`, twin of the Python bookkeeping the numpy backend
runs (which stays the readable reference); with ``fit="recursive"`` it carries each chain's
running sums and fits the windows in closed form (:mod:`pkmcross.observer.recursive_nb`).
Between full DGM solves (``dgm_every``, solved in Python by the mechanism) the branches are
continued in one kernel, :func:`continue_branches`. Tests hold the paths together.
The entry kernels and those given their callers' scratch arrays take them
:func:`~pkmcross.core.linalg_nb.borrowed` (no reference counting inside the call chains).
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.model import idm_nb as CK
from pkmcross.core.linalg_nb import borrowed, kernel, lu_factor, lu_solve, lu_solve_mat, pinv_from_svd, svd
from pkmcross.model import mechanism_nb as mk
from pkmcross.observer import recursive_nb as RK

#: see :data:`pkmcross.observer.observer.GN_TOL` (kept equal by a test)
GN_TOL = 1e-2

__all__ = ["hypothesis_terms", "record_terms", "record_intervals", "fit_window", "pairwise_llr",
           "chain_fit", "step", "step_packed", "feed", "state_shapes", "continue_branches"]


@kernel
def _terms(mid, P, n, nd, x, qa, qd, qad, v_c, M0, h0, F0, Mk, hk, Fk):
    """Fill the outputs for one branch; False where the branch is singular for the rates."""
    zn = np.zeros(n)
    zd = np.zeros(nd)
    A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, P[0], x, qa, qd, zn, zn, zd)
    return _terms_of(mid, P, n, nd, x, qa, qd, qad, v_c, M0, h0, F0, Mk, hk, Fk, A, B, Jx, Ja,
                     Jd, b, d)


@kernel
def _terms_of(mid, P, n, nd, x, qa, qd, qad, v_c, M0, h0, F0, Mk, hk, Fk, A, B, Jx, Ja, Jd, b,
              d):
    """:func:`_terms` given the branch's kinematics (A, B, Jx, Ja, Jd, which do not depend on
    the rates; b, d are overwritten with the rates' terms, as the others with the same)."""
    P, x, qa, qd, qad = borrowed(P), borrowed(x), borrowed(qa), borrowed(qd), borrowed(qad)
    M0, h0, F0, Mk, hk = borrowed(M0), borrowed(h0), borrowed(F0), borrowed(Mk), borrowed(hk)
    Fk, A, B, Jx, Ja = borrowed(Fk), borrowed(A), borrowed(B), borrowed(Jx), borrowed(Ja)
    Jd, b, d = borrowed(Jd), borrowed(b), borrowed(d)
    nc = P.shape[0]
    # ẋ = −A⁻¹ B q̇a (Mechanism.state), q̇d from eq. (2)
    xd = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc -= B[i, j] * qad[j]
        xd[i] = acc
    LU = A.copy()
    piv = np.empty(n, np.int64)
    if not lu_factor(LU, piv):
        return False
    lu_solve(LU, piv, xd)
    qdd = np.zeros(nd)
    if nd > 0:
        rhs = np.empty(nd)
        for r in range(nd):
            acc = 0.0
            for j in range(n):
                acc += Jx[r, j] * xd[j] - Ja[r, j] * qad[j]
            rhs[r] = acc
        U = np.empty((nd, nd))
        s = np.empty(nd)
        V = np.empty((nd, nd))
        svd(Jd, U, s, V)
        if s[0] > 0 and s[nd - 1] / s[0] > 1e-12:
            LUd = Jd.copy()
            pivd = np.empty(nd, np.int64)
            lu_factor(LUd, pivd)
            for r in range(nd):
                qdd[r] = rhs[r]
            lu_solve(LUd, pivd, qdd)
        else:                                   # the minimum-norm rate (numpy's lstsq)
            pinv = np.empty((nd, nd))
            pinv_from_svd(U, s, V, 2.220446049250313e-16 * nd * s[0], pinv)
            for r in range(nd):
                acc = 0.0
                for c in range(nd):
                    acc += pinv[r, c] * rhs[c]
                qdd[r] = acc
    mk.kin(mid, P[0], x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d)
    Ma, ca, Md, cd, Mx, cx = mk.dyn_new(mid, P[0], x, qa, qd, xd, qad, qdd, v_c)
    M = np.empty((n, n))
    h = np.empty(n)
    F = np.empty(n)
    # the kinematics' part of eq. (12) once, the dynamics of each copy through it
    Phi = np.empty((n, n))
    phi = np.empty(n)
    Jdinv = np.empty((nd, nd))
    J = np.zeros((n + nd, n))
    nvv = np.zeros(n + nd)
    C = np.empty((n, nd))
    CK.classical_factors(n, nd, A, B, Jx, Ja, Jd, b, d, 1e-12, Phi, phi, Jdinv, J, nvv, C)
    for c in range(nc):
        if c:                          # the copies' dynamics into the same arrays
            mk.dyn(mid, P[c], x, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx)
        CK.classical_apply(n, nd, Phi, phi, J, nvv, C, Ma, ca, Md, cd, Mx, cx, M, h)
        mk.friction(mid, P[c], qad, v_c, F)
        if c == 0:
            for i in range(n):
                for j in range(n):
                    M0[i, j] = M[i, j]
                h0[i] = h[i] - F[i]
                F0[i] = F[i]
        else:
            for i in range(n):
                for j in range(n):
                    Mk[c - 1, i, j] = M[i, j] - M0[i, j]
                hk[c - 1, i] = h[i] - F[i] - h0[i]
                Fk[c - 1, i] = F[i] - F0[i]
    return True


def hypothesis_terms(mid, P, x, qa, qd, qad, v_c):
    """(M0, h0, F0, Mk, hk, Fk) of one branch (twin of
    :func:`pkmcross.observer.observer.hypothesis_terms`); raises ``ValueError`` where the
    branch is singular for the rates."""
    n = len(qa)
    nd = len(qd)
    p = P.shape[0] - 1
    M0, h0, F0 = np.empty((n, n)), np.empty(n), np.empty(n)
    Mk, hk, Fk = np.empty((p, n, n)), np.empty((p, n)), np.empty((p, n))
    ok = _terms(mid, P, n, nd, np.ascontiguousarray(x, dtype=float),
                np.ascontiguousarray(qa, dtype=float), np.ascontiguousarray(qd, dtype=float),
                np.ascontiguousarray(qad, dtype=float), float(v_c), M0, h0, F0, Mk, hk, Fk)
    if not ok:
        raise ValueError("the branch is singular for these rates (A cannot be inverted)")
    return M0, h0, F0, Mk, hk, Fk


@kernel
def _spread_of(W, A, B, Jx, Ja, Jd, lpjts, out):
    """(‖W A⁻¹B‖_F, ‖J_d⁻¹(J_x A⁻¹B + J_a)‖_F, 1/κ) of a branch from its kinematics (read
    only): how much a unit error of the joint readings moves its platform (weighted) and
    passive joints, and 1/κ of A in weighted coordinates (of J_d with ``lpjts``) — twin of
    :func:`pkmcross.observer.observer.branch_spread` and ``branch_inv_kappa``."""
    W, A, B, Jx, Ja = borrowed(W), borrowed(A), borrowed(B), borrowed(Jx), borrowed(Ja)
    Jd, out = borrowed(Jd), borrowed(out)
    n = A.shape[0]
    nd = Jd.shape[0]
    if lpjts:
        M = Jd.copy()
    else:
        M = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                M[i, j] = A[i, j] / W[j]
    m = M.shape[0]
    U = np.empty((m, m))
    sv = np.empty(m)
    V = np.empty((m, m))
    svd(M, U, sv, V)
    out[2] = sv[m - 1] / sv[0] if sv[0] > 0 else 0.0
    LU = A.copy()
    piv = np.empty(n, np.int64)
    if not lu_factor(LU, piv):
        out[0] = np.inf
        out[1] = np.inf
        return
    G = B.copy()
    lu_solve_mat(LU, piv, G)                      # A⁻¹ B
    acc = 0.0
    for i in range(n):
        for j in range(n):
            acc += (W[i] * G[i, j]) ** 2
    out[0] = math.sqrt(acc)
    out[1] = 0.0
    if nd > 0:
        Gd = np.empty((nd, n))
        for r in range(nd):
            for j in range(n):
                a = Ja[r, j]
                for i in range(n):
                    a += Jx[r, i] * G[i, j]
                Gd[r, j] = a
        LUd = Jd.copy()
        pivd = np.empty(nd, np.int64)
        if not lu_factor(LUd, pivd):
            out[1] = np.inf
            return
        lu_solve_mat(LUd, pivd, Gd)
        acc = 0.0
        for r in range(nd):
            for j in range(n):
                acc += Gd[r, j] ** 2
        out[1] = math.sqrt(acc)


@kernel
def record_terms(mid, P, X, QD, H, qa, qad, v_c, lpjts, W, M0, h0, F0, Mk, hk, Fk, ok, lab,
                 spread):
    """:func:`_terms` for the first H hypotheses (X (H, n), QD (H, n_d)) of one record,
    into that record's rows; ok[j] False where a branch is singular for the rates; lab[j]
    the mode label (sign of det A, or of det J_d with ``lpjts``; +1 on the locus); spread[j]
    the branch's sensitivity to the readings (:func:`_spread_of`)."""
    n = qa.shape[0]
    nd = QD.shape[1]
    zn = np.zeros(n)
    zd = np.zeros(nd)
    for j in range(H):
        # the branch's kinematics once, for its spread and its terms
        A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, P[0], X[j], qa, QD[j], zn, zn, zd)
        _spread_of(W, A, B, Jx, Ja, Jd, lpjts, spread[j])
        ind = (mk.lpjts_indicator(mid, P[0], X[j], qa, QD[j]) if lpjts
               else mk.type2_indicator(mid, P[0], X[j], qa))
        lab[j] = 1 if ind >= 0 else -1
        good = _terms_of(mid, P, n, nd, X[j], qa, QD[j], qad, v_c, M0[j], h0[j], F0[j], Mk[j],
                         hk[j], Fk[j], A, B, Jx, Ja, Jd, b, d)
        if good:
            for i in range(n):
                if not (math.isfinite(h0[j, i]) and math.isfinite(F0[j, i])):
                    good = False
                for c in range(n):
                    if not math.isfinite(M0[j, i, c]):
                        good = False
        ok[j] = good


@kernel
def record_intervals(s, ps, NH, LINK, M0, H0, F0, MK, HK, FK, TAU, AMB, AS, AE, DAS, DAE):
    """Accelerations at δ = 0 over the interval ending at record slot s, for every
    hypothesis linked to the previous slot ps, and their δ-sensitivities (cached: every
    window that contains the interval integrates them). The same arithmetic as
    :func:`_predict`'s at any δ, written out in both: a shared helper kernel was measured
    26 % slower per observer sample (478 vs 379 µs, benchmarks/bench_observer.py)."""
    n = TAU.shape[1]
    p = MK.shape[2]
    Mi_p = np.empty((n, n))
    Mi_c = np.empty((n, n))
    LUs = np.empty((n, n))
    pivs = np.empty(n, np.int64)
    rs = np.empty(n)
    re = np.empty(n)
    ts = np.empty(n)
    te = np.empty(n)
    for a in range(NH[s]):
        b = LINK[s, a]
        if b < 0:
            continue
        _inverse(M0[ps, b], Mi_p, LUs, pivs)
        _inverse(M0[s, a], Mi_c, LUs, pivs)
        for i in range(n):
            kp = 0.0 if AMB[s, i] else 1.0
            rs[i] = TAU[s, i] - H0[ps, b, i] - F0[ps, b, i] * kp
            re[i] = TAU[s, i] - H0[s, a, i] - F0[s, a, i] * kp
        for i in range(n):
            acc_s = 0.0
            acc_e = 0.0
            for j in range(n):
                acc_s += Mi_p[i, j] * rs[j]
                acc_e += Mi_c[i, j] * re[j]
            AS[s, a, i] = acc_s
            AE[s, a, i] = acc_e
        for k in range(p):
            for i in range(n):
                kp = 0.0 if AMB[s, i] else 1.0
                acc_s = HK[ps, b, k, i] + FK[ps, b, k, i] * kp
                acc_e = HK[s, a, k, i] + FK[s, a, k, i] * kp
                for j in range(n):
                    acc_s += MK[ps, b, k, i, j] * AS[s, a, j]
                    acc_e += MK[s, a, k, i, j] * AE[s, a, j]
                ts[i] = acc_s
                te[i] = acc_e
            for i in range(n):
                ds = 0.0
                de = 0.0
                for j in range(n):
                    ds -= Mi_p[i, j] * ts[j]
                    de -= Mi_c[i, j] * te[j]
                DAS[s, a, k, i] = ds
                DAE[s, a, k, i] = de


# ---- window fit -------------------------------------------------------------------------------

@kernel
def _inverse(M, out, LU, piv):
    """out = M⁻¹ (closed form for 2×2; LU with the caller's scratch otherwise)."""
    M, out, LU, piv = borrowed(M), borrowed(out), borrowed(LU), borrowed(piv)
    n = M.shape[0]
    if n == 2:
        det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
        out[0, 0] = M[1, 1] / det
        out[0, 1] = -M[0, 1] / det
        out[1, 0] = -M[1, 0] / det
        out[1, 1] = M[0, 0] / det
        return
    for i in range(n):
        for j in range(n):
            LU[i, j] = M[i, j]
            out[i, j] = 1.0 if i == j else 0.0
    lu_factor(LU, piv)
    lu_solve_mat(LU, piv, out)


@kernel
def _affine_project(v, L, n):
    """In place: remove from each joint's positions in v ((L+1)·n,, sample-major) their best
    affine fit in the sample index m."""
    v = borrowed(v)
    mbar = 0.5 * L
    s2 = 0.0
    for m in range(L + 1):
        s2 += (m - mbar) * (m - mbar)
    for j in range(n):
        mean = 0.0
        slope = 0.0
        for m in range(L + 1):
            x = v[m * n + j]
            mean += x
            slope += (m - mbar) * x
        mean /= L + 1
        slope /= s2
        for m in range(L + 1):
            v[m * n + j] -= mean + slope * (m - mbar)


@kernel
def _predict(delta, sl, hy, TAU, M0, H0, F0, MK, HK, FK, AMB, T, sens, pred, predJ, Minv, h, F):
    """Integrated positions pred ((L+1)·n,) of the accelerations at δ along the chain
    (ring slots ``sl``, hypotheses ``hy``, L+1 each), from rest at the origin, and their
    sensitivities predJ (p, (L+1)·n) when ``sens``. Minv, h, F: scratch. The interval l
    ends at record l+1: its torque and friction ambiguity are that record's."""
    delta, sl, hy, TAU = borrowed(delta), borrowed(sl), borrowed(hy), borrowed(TAU)
    M0, H0, F0, MK, HK = borrowed(M0), borrowed(H0), borrowed(F0), borrowed(MK), borrowed(HK)
    FK, AMB, pred, predJ = borrowed(FK), borrowed(AMB), borrowed(pred), borrowed(predJ)
    Minv, h, F = borrowed(Minv), borrowed(h), borrowed(F)
    L = sl.shape[0] - 1
    n = TAU.shape[1]
    p = MK.shape[2]
    M = np.empty((n, n))
    LUs = np.empty((n, n))
    pivs = np.empty(n, np.int64)
    for s in range(L + 1):
        a, b = sl[s], hy[s]
        for i in range(n):
            for j in range(n):
                acc = M0[a, b, i, j]
                for k in range(p):
                    acc += delta[k] * MK[a, b, k, i, j]
                M[i, j] = acc
            ah = H0[a, b, i]
            af = F0[a, b, i]
            for k in range(p):
                ah += delta[k] * HK[a, b, k, i]
                af += delta[k] * FK[a, b, k, i]
            h[s, i] = ah
            F[s, i] = af
        _inverse(M, Minv[s], LUs, pivs)
    vel = np.zeros(n)
    velJ = np.zeros((p, n))
    for i in range(n):
        pred[i] = 0.0
        for k in range(p):
            predJ[k, i] = 0.0
    a_s = np.empty(n)
    a_e = np.empty(n)
    rs = np.empty(n)
    re = np.empty(n)
    ts = np.empty(n)
    te = np.empty(n)
    T2 = T * T
    for l in range(L):
        o0 = l * n
        o1 = o0 + n
        e = sl[l + 1]
        for i in range(n):
            kp = 0.0 if AMB[e, i] else 1.0
            rs[i] = TAU[e, i] - h[l, i] - F[l, i] * kp
            re[i] = TAU[e, i] - h[l + 1, i] - F[l + 1, i] * kp
        for i in range(n):
            acc_s = 0.0
            acc_e = 0.0
            for j in range(n):
                acc_s += Minv[l, i, j] * rs[j]
                acc_e += Minv[l + 1, i, j] * re[j]
            a_s[i] = acc_s
            a_e[i] = acc_e
        for i in range(n):
            pred[o1 + i] = pred[o0 + i] + T * vel[i] + T2 * (a_s[i] / 3.0 + a_e[i] / 6.0)
            vel[i] += 0.5 * T * (a_s[i] + a_e[i])
        if sens:
            a0, b0, a1, b1 = sl[l], hy[l], sl[l + 1], hy[l + 1]
            for k in range(p):
                for i in range(n):
                    kp = 0.0 if AMB[e, i] else 1.0
                    acc_s = HK[a0, b0, k, i] + FK[a0, b0, k, i] * kp
                    acc_e = HK[a1, b1, k, i] + FK[a1, b1, k, i] * kp
                    for j in range(n):
                        acc_s += MK[a0, b0, k, i, j] * a_s[j]
                        acc_e += MK[a1, b1, k, i, j] * a_e[j]
                    ts[i] = acc_s
                    te[i] = acc_e
                for i in range(n):
                    ds = 0.0
                    de = 0.0
                    for j in range(n):
                        ds -= Minv[l, i, j] * ts[j]
                        de -= Minv[l + 1, i, j] * te[j]
                    predJ[k, o1 + i] = (predJ[k, o0 + i] + T * velJ[k, i]
                                        + T2 * (ds / 3.0 + de / 6.0))
                    velJ[k, i] += 0.5 * T * (ds + de)


@kernel
def _integrate(sl, hy, AS, AE, DAS, DAE, T, pred, predJ):
    """Positions (and sensitivities) of the cached interval accelerations of the chain
    (:func:`record_intervals`), from rest at the origin."""
    sl, hy, AS, AE, DAS = borrowed(sl), borrowed(hy), borrowed(AS), borrowed(AE), borrowed(DAS)
    DAE, pred, predJ = borrowed(DAE), borrowed(pred), borrowed(predJ)
    L = sl.shape[0] - 1
    n = AS.shape[2]
    p = DAS.shape[2]
    vel = np.zeros(n)
    velJ = np.zeros((p, n))
    T2 = T * T
    for i in range(n):
        pred[i] = 0.0
        for k in range(p):
            predJ[k, i] = 0.0
    for l in range(L):
        o0 = l * n
        o1 = o0 + n
        a, b = sl[l + 1], hy[l + 1]
        for i in range(n):
            pred[o1 + i] = pred[o0 + i] + T * vel[i] + T2 * (AS[a, b, i] / 3.0 + AE[a, b, i] / 6.0)
            vel[i] += 0.5 * T * (AS[a, b, i] + AE[a, b, i])
        for k in range(p):
            for i in range(n):
                ds, de = DAS[a, b, k, i], DAE[a, b, k, i]
                predJ[k, o1 + i] = (predJ[k, o0 + i] + T * velJ[k, i]
                                    + T2 * (ds / 3.0 + de / 6.0))
                velJ[k, i] += 0.5 * T * (ds + de)


@kernel
def _ramp_setup(sl, hy, M0, AMB, L, n):
    """The window's friction-impulse columns in closed form: column k is ρ_k(m) u_k, with
    ρ_k(m) = m − l_k − ½ from sample l_k + 1 on (0 before) and u_k the unit column c_k of
    M0⁻¹ at the interval's start record (a column's scale does not change the projection).
    Returns (K, l (K,), u (K, n), LU and pivots of C = R̃ᵀR̃ (K, K)), R̃ the columns with
    the affine part of each joint removed; C's entries are sums of polynomials in m, in
    closed form: O(K²) instead of Gram–Schmidt's O(K² L)."""
    sl, hy, M0, AMB = borrowed(sl), borrowed(hy), borrowed(M0), borrowed(AMB)
    K = 0
    for l in range(L):
        for c in range(n):
            if AMB[sl[l + 1], c]:
                K += 1
    lk = np.empty(max(K, 1), np.int64)
    u = np.empty((max(K, 1), n))
    Minv0 = np.empty((n, n))
    LUs = np.empty((n, n))
    pivs = np.empty(n, np.int64)
    kk = 0
    for l in range(L):
        got = False
        for c in range(n):
            if not AMB[sl[l + 1], c]:
                continue
            if not got:
                _inverse(M0[sl[l], hy[l]], Minv0, LUs, pivs)
                got = True
            nrm = 0.0
            for j in range(n):
                nrm += Minv0[j, c] * Minv0[j, c]
            nrm = math.sqrt(nrm)
            for j in range(n):
                u[kk, j] = Minv0[j, c] / nrm
            lk[kk] = l
            kk += 1
    # Σρ, Σ(m − m̄)ρ over the window m = 0 … L, then ⟨ρ_a, ρ_b⟩ less their affine parts
    mbar = 0.5 * L
    s2 = (L + 1) * (L + 2) * L / 12.0           # Σ (m − m̄)²
    sr = np.empty(max(K, 1))
    smr = np.empty(max(K, 1))
    for k in range(K):
        d = float(L - lk[k])
        l = float(lk[k])
        sr[k] = 0.5 * d * d
        sm = d * (d + 1) * (2 * d + 1) / 6.0 + (l - 0.5) * d * (d + 1) / 2.0 - 0.5 * l * d
        smr[k] = sm - mbar * sr[k]
    C = np.empty((max(K, 1), max(K, 1)))
    for a in range(K):
        for b in range(a, K):
            la, lb = lk[a], lk[b]
            lo, hi = (la, lb) if la <= lb else (lb, la)
            d = float(L - hi)
            dl = float(hi - lo)
            # Σ_{i=1}^{d} (i − ½)² + Δ Σ (i − ½)
            pr = (d * (d + 1) * (2 * d + 1) / 6.0 - d * (d + 1) / 2.0 + d / 4.0
                  + dl * 0.5 * d * d)
            pr -= sr[a] * sr[b] / (L + 1) + smr[a] * smr[b] / s2
            uu = 0.0
            for j in range(n):
                uu += u[a, j] * u[b, j]
            C[a, b] = pr * uu
            C[b, a] = C[a, b]
    piv = np.empty(max(K, 1), np.int64)
    if K:
        lu_factor(C, piv)
    return K, lk, u, C, piv


@kernel
def _ramp_dots(v, L, n, K, lk, u, S, SM, out):
    """out[k] = ⟨column k, v⟩ for an affine-projected v ((L+1)·n,): by the suffix sums
    S(a) = Σ_{m≥a} v_m and SM(a) = Σ_{m≥a} (m − a + ½) v_m = ½ v_a + SM(a+1) + S(a+1) (no
    large index multiplies v: no cancellation), O(L + K)."""
    v, lk, u, S, SM = borrowed(v), borrowed(lk), borrowed(u), borrowed(S), borrowed(SM)
    out = borrowed(out)
    for j in range(n):
        S[L + 1, j] = 0.0
        SM[L + 1, j] = 0.0
    for m in range(L, -1, -1):
        for j in range(n):
            x = v[m * n + j]
            SM[m, j] = 0.5 * x + SM[m + 1, j] + S[m + 1, j]
            S[m, j] = S[m + 1, j] + x
    for k in range(K):
        a = lk[k] + 1
        acc = 0.0
        for j in range(n):
            acc += u[k, j] * SM[a, j]
        out[k] = acc


#: passes of :func:`_project_ramps`: one holds the fits to the numpy reference's QR as
#: closely as the Gram–Schmidt it replaced did (LLRs within 3.4e-10 relative on the
#: recorded round trip); a second would remove what the rounding of the first left
RAMP_PASSES = 1


@kernel
def _project_ramps(v, L, n, K, lk, u, CLU, cpiv, S, SM, y, w):
    """In place: remove from an affine-projected v ((L+1)·n,) its least-squares fit by the K
    affine-projected impulse columns, v ← v − R̃ C⁻¹ R̃ᵀ v (``RAMP_PASSES`` times). R̃ y is
    applied by a recursion over the samples (each column rises by 1 per sample from ½ at
    l + 1), O(L + K²)."""
    v, lk, u, CLU, cpiv = borrowed(v), borrowed(lk), borrowed(u), borrowed(CLU), borrowed(cpiv)
    S, SM, y, w = borrowed(S), borrowed(SM), borrowed(y), borrowed(w)
    for _ in range(RAMP_PASSES):
        _ramp_dots(v, L, n, K, lk, u, S, SM, y)
        lu_solve(CLU, cpiv, y)
        # S, SM reused as scratch: S[0] the slope of the active columns, S[1] their sum,
        # SM[0] the columns starting at this sample
        for j in range(n):
            S[0, j] = 0.0
            S[1, j] = 0.0
        k = 0
        for m in range(L + 1):
            for j in range(n):
                SM[0, j] = 0.0
            while k < K and lk[k] == m - 1:
                for j in range(n):
                    SM[0, j] += y[k] * u[k, j]
                k += 1
            for j in range(n):
                S[1, j] += S[0, j] + 0.5 * SM[0, j]
                S[0, j] += SM[0, j]
                w[m * n + j] = S[1, j]
        _affine_project(w, L, n)
        for i in range(v.shape[0]):
            v[i] -= w[i]


@kernel
def _fit(sl, hy, Q, TAU, M0, H0, F0, MK, HK, FK, AMB, cached, AS, AE, DAS, DAE, T, sigma,
         s_prior, steps, delta0, est):
    """(cost, n_nuisance, max |δ|) of the chain (slots ``sl``, hypotheses ``hy``): see
    :func:`pkmcross.observer.observer.window_fit`; the Gauss–Newton steps start at
    ``delta0`` and the last δ goes to ``est``. With ``cached`` a pass at δ = 0 integrates
    the records' cached interval terms instead of recomputing them. The projection off the
    nuisance columns: the affine part of each joint in closed form, then the K friction
    impulses through their normal equations (:func:`_ramp_setup`, :func:`_project_ramps`):
    O(L + K²) a vector instead of Gram–Schmidt's O(K² L) and O(K L)."""
    sl, hy, Q, TAU, M0 = borrowed(sl), borrowed(hy), borrowed(Q), borrowed(TAU), borrowed(M0)
    H0, F0, MK, HK, FK = borrowed(H0), borrowed(F0), borrowed(MK), borrowed(HK), borrowed(FK)
    AMB, AS, AE, DAS, DAE = borrowed(AMB), borrowed(AS), borrowed(AE), borrowed(DAS), borrowed(DAE)
    est = borrowed(est)
    L = sl.shape[0] - 1
    n = TAU.shape[1]
    p = MK.shape[2]
    N = (L + 1) * n
    K, lk, u, CLU, cpiv = _ramp_setup(sl, hy, M0, AMB, L, n)
    if 2 * n + K >= N:
        # as many nuisance columns as data (a short window at rest, every interval
        # ambiguous): they explain any data, the residual is zero, δ stays at its prior mean
        for k in range(p):
            est[k] = 0.0
        return 0.0, 2 * n + K, 0.0
    Kc = max(K, 1)
    S = np.empty((L + 2, n))
    SM = np.empty((L + 2, n))
    yK = np.empty(Kc)
    w = np.empty(N)
    pred = np.empty(N)
    predJ = np.empty((p, N))
    Minv = np.empty((L + 1, n, n))
    hs = np.empty((L + 1, n))
    Fs = np.empty((L + 1, n))
    delta = np.empty(p)
    at_zero = True
    for k in range(p):
        delta[k] = delta0[k]
        if delta0[k] != 0.0:
            at_zero = False
    r = np.empty(N)
    A = np.empty((p, p))
    g = np.empty(p)
    LU = np.empty((p, p))
    piv = np.empty(p, np.int64)
    step = np.empty(p)
    isig2 = 1.0 / (sigma * sigma)
    is2 = 1.0 / (s_prior * s_prior)
    gn_tol = GN_TOL
    for it in range(steps):
        if it == 0 and cached and at_zero:
            _integrate(sl, hy, AS, AE, DAS, DAE, T, pred, predJ)
        else:
            # np.bool_: a literal would compile one specialization per value (numba)
            _predict(delta, sl, hy, TAU, M0, H0, F0, MK, HK, FK, AMB, T, np.bool_(True), pred,
                     predJ, Minv, hs, Fs)
        for m in range(L + 1):
            for j in range(n):
                r[m * n + j] = Q[sl[m], j] - pred[m * n + j]
        _affine_project(r, L, n)
        for k in range(p):
            _affine_project(predJ[k], L, n)
        if K:
            _project_ramps(r, L, n, K, lk, u, CLU, cpiv, S, SM, yK, w)
            for k in range(p):
                _project_ramps(predJ[k], L, n, K, lk, u, CLU, cpiv, S, SM, yK, w)
        for a in range(p):
            Ja = predJ[a]
            acc = 0.0
            for i in range(N):
                acc += Ja[i] * r[i]
            g[a] = acc * isig2 - delta[a] * is2
            for b in range(a, p):
                Jb = predJ[b]
                acc = 0.0
                for i in range(N):
                    acc += Ja[i] * Jb[i]
                A[a, b] = acc * isig2
                A[b, a] = A[a, b]
            A[a, a] += is2
        for a in range(p):
            for b in range(p):
                LU[a, b] = A[a, b]
            step[a] = g[a]
        lu_factor(LU, piv)
        lu_solve(LU, piv, step)
        big = 0.0
        for a in range(p):
            delta[a] += step[a]
            big = max(big, abs(step[a]))
        if big < gn_tol:
            break
    _predict(delta, sl, hy, TAU, M0, H0, F0, MK, HK, FK, AMB, T, np.bool_(False), pred, predJ,
             Minv, hs, Fs)
    for m in range(L + 1):
        for j in range(n):
            r[m * n + j] = Q[sl[m], j] - pred[m * n + j]
    _affine_project(r, L, n)
    if K:
        _project_ramps(r, L, n, K, lk, u, CLU, cpiv, S, SM, yK, w)
    cost = 0.0
    for i in range(N):
        cost += r[i] * r[i]
    cost *= isig2
    dmax = 0.0
    for a in range(p):
        cost += delta[a] * delta[a] * is2
        dmax = max(dmax, abs(delta[a]))
        est[a] = delta[a]
    return cost, 2 * n + K, dmax


@kernel
def _fit_arrays(q, tau, M0, h0, F0, Mk, hk, Fk, amb, T, sigma, s_prior, steps, delta0):
    L = tau.shape[0]
    n = tau.shape[1]
    p = Mk.shape[1]
    sl = np.arange(L + 1)
    hy = np.zeros(L + 1, np.int64)
    TAU = np.zeros((L + 1, n))
    AMB = np.zeros((L + 1, n), np.bool_)
    for l in range(L):
        TAU[l + 1] = tau[l]
        AMB[l + 1] = amb[l]
    M0r = M0.reshape((L + 1, 1, n, n))
    H0r = h0.reshape((L + 1, 1, n))
    F0r = F0.reshape((L + 1, 1, n))
    MKr = Mk.reshape((L + 1, 1, p, n, n))
    HKr = hk.reshape((L + 1, 1, p, n))
    FKr = Fk.reshape((L + 1, 1, p, n))
    z2 = np.zeros((1, 1, n))
    z3 = np.zeros((1, 1, p, n))
    return _fit(sl, hy, q, TAU, M0r, H0r, F0r, MKr, HKr, FKr, AMB, np.bool_(False), z2, z2, z3,
                z3, T, sigma, s_prior, steps, delta0, np.empty(p))


def fit_window(q, tau, M0, h0, F0, Mk, hk, Fk, amb, T, sigma, s_prior, steps=4,
               delta0=None):
    """(cost, n_nuisance) — twin of :func:`pkmcross.observer.observer.window_fit` on the
    same gathered arrays (no cache)."""
    c = np.ascontiguousarray
    p = np.shape(Mk)[1]
    d0 = np.zeros(p) if delta0 is None else c(delta0, dtype=float).reshape(p)
    cost, nn, _ = _fit_arrays(c(q, dtype=float), c(tau, dtype=float), c(M0, dtype=float),
                           c(h0, dtype=float), c(F0, dtype=float), c(Mk, dtype=float),
                           c(hk, dtype=float), c(Fk, dtype=float), c(amb, dtype=np.bool_),
                           float(T), float(sigma), float(s_prior), int(steps), d0)
    return float(cost), int(nn)


# ---- chains in the observer's ring buffer ------------------------------------------------------

@kernel
def _chain_lengths(rec, R, NH, LINK, AMB, window, max_amb, out):
    s = rec % R
    H = NH[s]
    n = AMB.shape[1]
    for a in range(H):
        j = a
        L = 0
        namb = 0
        rr = rec
        while L < window and rr > 0:
            ss = rr % R
            lk = LINK[ss, j]
            if lk < 0:
                break
            for c in range(n):
                if AMB[ss, c]:
                    namb += 1
            if namb > max_amb:
                break
            j = lk
            L += 1
            rr -= 1
        out[a] = L


@kernel
def _chain(rec, R, LINK, a, L, sl, hy):
    """Ring slots and hypothesis indices of hypothesis a's last L intervals, oldest first."""
    LINK, sl, hy = borrowed(LINK), borrowed(sl), borrowed(hy)
    j = a
    for step in range(L + 1):
        ss = (rec - step) % R
        sl[L - step] = ss
        hy[L - step] = j
        if step < L:
            j = LINK[ss, j]


@kernel
def _chain_cost(rec, R, LINK, Q, TAU, M0, H0, F0, MK, HK, FK, AMB, AS, AE, DAS, DAE, EST, a, L,
                T, sigma, s_prior, steps, cached):
    """The fit of hypothesis a of record ``rec`` over its last L intervals (L ≥ 1), started
    from the estimate of the record it is linked to; its δ goes to EST[rec mod R, a]."""
    sl = np.empty(L + 1, np.int64)
    hy = np.empty(L + 1, np.int64)
    _chain(rec, R, LINK, a, L, sl, hy)
    s = rec % R
    return _fit(sl, hy, Q, TAU, M0, H0, F0, MK, HK, FK, AMB, cached, AS, AE, DAS, DAE, T,
                sigma, s_prior, steps, EST[(rec - 1) % R, LINK[s, a]], EST[s, a])


@kernel
def _rcost(rec, R, LINK, Q, TAU, M0, H0, F0, MK, HK, FK, AMB, AS, AE, DAS, DAE, EST, hh, L, T,
           sigma, s_prior, steps, V, LIN, ACC, ORG, UI, relin_tol, lazy, resume):
    """:func:`recursive_nb.rfit` of hypothesis hh, a window the closed form cannot resolve
    (nearly at rest: the impulses' columns nearly collinear) fitted the exact way (its cached
    terms are not at δ = 0 here): (cost, n_nuisance, max |δ|, pending)."""
    s = rec % R
    cst, nn, dm, pend = RK.rfit(rec, R, LINK, AMB, Q, V, TAU, M0, H0, F0, MK, HK, FK, AS, AE,
                                DAS, DAE, LIN, ACC, ORG, UI, hh, L, T, sigma, s_prior, steps,
                                relin_tol, EST[s, hh], lazy, resume)
    if cst < 0.0:
        cst, nn, dm = _chain_cost(rec, R, LINK, Q, TAU, M0, H0, F0, MK, HK, FK, AMB, AS, AE,
                                  DAS, DAE, EST, hh, L, T, sigma, s_prior, steps,
                                  np.bool_(False))
        pend = False
    return cst, nn, dm, pend


@kernel
def _pairwise(rec, R, NH, LINK, Q, TAU, M0, H0, F0, MK, HK, FK, AMB, AS, AE, DAS, DAE, EST,
              window,
              min_window, max_amb, T, sigma, s_prior, steps, llr, Lab, fit, dmax, recursive, V,
              LIN, ACC, ORG, UI, relin_tol, lazy_llr):
    """The LLR, window, fit and δ of every pair of the newest record's hypotheses (see
    ``ModeObserver.pairwise_llr``). With recursive fits, each hypothesis is first fitted on
    its chain's linearisation; the pair's better fit is then relinearised as
    :func:`recursive_nb.rfit` does, and the worse one too unless it trails by an LLR of at
    least ``lazy_llr`` with the better one final (``ModeObserver(relinearize_llr=)``; inf:
    every fit relinearised where it needs it)."""
    s = rec % R
    H = NH[s]
    n = Q.shape[1]
    p = MK.shape[2]
    lens = np.empty(H, np.int64)
    _chain_lengths(rec, R, NH, LINK, AMB, window, max_amb, lens)
    # cache of (hypothesis, L) → cost: at most H distinct L per hypothesis; cP: the fit is
    # pending (not relinearised yet); last: the L whose fit EST[s, a] holds
    cL = np.full((H, H), -1, np.int64)
    cC = np.zeros((H, H))
    cN = np.zeros((H, H), np.int64)
    cD = np.zeros((H, H))
    cP = np.zeros((H, H), np.bool_)
    last = np.full(H, -1, np.int64)
    for a in range(H):
        for b in range(H):
            llr[a, b] = 0.0
            Lab[a, b] = 0
            fit[a, b] = np.inf
            dmax[a, b] = np.inf
    slot = np.empty(2, np.int64)
    for a in range(H):
        for b in range(a + 1, H):
            L = min(lens[a], lens[b])
            Lab[a, b] = L
            Lab[b, a] = L
            if L < min_window:
                continue
            for w in range(2):
                hh = a if w == 0 else b
                found = -1
                for c in range(H):
                    if cL[hh, c] == L:
                        found = c
                        break
                if found < 0:
                    for c in range(H):
                        if cL[hh, c] < 0:
                            found = c
                            break
                    if recursive:
                        cst, nn, dm, pend = _rcost(rec, R, LINK, Q, TAU, M0, H0, F0, MK, HK,
                                                   FK, AMB, AS, AE, DAS, DAE, EST, hh, L, T,
                                                   sigma, s_prior, steps, V, LIN, ACC, ORG,
                                                   UI, relin_tol, True, False)
                        last[hh] = L
                    else:
                        cst, nn, dm = _chain_cost(rec, R, LINK, Q, TAU, M0, H0, F0, MK, HK, FK,
                                                  AMB, AS, AE, DAS, DAE, EST, hh, L, T, sigma,
                                                  s_prior, steps, np.bool_(True))
                        pend = False
                    cL[hh, found] = L
                    cC[hh, found] = cst
                    cN[hh, found] = nn
                    cD[hh, found] = dm
                    cP[hh, found] = pend
                slot[w] = found
            # the better fit final, then the worse one unless it trails by far (the
            # better one cannot change sides then: it stays below the worse one)
            lo = 0 if cC[a, slot[0]] <= cC[b, slot[1]] else 1
            for w in (lo, 1 - lo):
                hh = a if w == 0 else b
                c = slot[w]
                if not cP[hh, c]:
                    continue
                if w != lo and not cP[a if lo == 0 else b, slot[lo]]:
                    ho = a if lo == 0 else b
                    dof = max(1, n * (L + 1) - max(cN[a, slot[0]], cN[b, slot[1]]) - p)
                    phi = max(1.0, cC[ho, slot[lo]] / dof)
                    if 0.5 * (cC[hh, c] - cC[ho, slot[lo]]) / phi >= lazy_llr:
                        continue
                cst, nn, dm, pend = _rcost(rec, R, LINK, Q, TAU, M0, H0, F0, MK, HK, FK,
                                           AMB, AS, AE, DAS, DAE, EST, hh, L, T, sigma,
                                           s_prior, steps, V, LIN, ACC, ORG, UI, relin_tol,
                                           False, last[hh] == L)
                last[hh] = L
                cC[hh, c] = cst
                cN[hh, c] = nn
                cD[hh, c] = dm
                cP[hh, c] = False
            ca, cb = cC[a, slot[0]], cC[b, slot[1]]
            dof = max(1, n * (L + 1) - max(cN[a, slot[0]], cN[b, slot[1]]) - p)
            phi = max(1.0, min(ca, cb) / dof)
            llr[a, b] = 0.5 * (cb - ca) / phi
            llr[b, a] = -llr[a, b]
            fit[a, b] = ca / dof
            fit[b, a] = cb / dof
            dmax[a, b] = cD[a, slot[0]]
            dmax[b, a] = cD[b, slot[1]]


def pairwise_llr(obs):
    """Twin of :meth:`ModeObserver.pairwise_llr` for an observer with the compiled backend."""
    s = obs._rec % obs._R
    H = int(obs.NH[s])
    llr = np.zeros((H, H))
    Lab = np.zeros((H, H), np.int64)
    fit = np.full((H, H), np.inf)
    dmax = np.full((H, H), np.inf)
    _pairwise(obs._rec, obs._R, obs.NH, obs.LINK, obs.Q, obs.TAU, obs.M0, obs.H0, obs.F0,
              obs.MK, obs.HK, obs.FK, obs.AMB, obs.AS, obs.AE, obs.DAS, obs.DAE, obs.EST,
              obs.window,
              obs.min_window, obs.max_amb, obs.T, obs.sigma, obs.s_prior, obs.steps, llr, Lab,
              fit, dmax, np.bool_(obs.fit == "recursive"), obs.V, obs.LIN, obs.ACC, obs.ORG,
              obs.UI, obs._prm[PRM_RELTOL], obs._prm[PRM_LAZY])
    return llr, Lab, fit, dmax


def chain_fit(obs, a, L):
    """(cost, n_nuisance) of hypothesis a of the newest record over its last L intervals."""
    c, nn, _ = _chain_cost(obs._rec, obs._R, obs.LINK, obs.Q, obs.TAU, obs.M0, obs.H0, obs.F0,
                           obs.MK, obs.HK, obs.FK, obs.AMB, obs.AS, obs.AE, obs.DAS, obs.DAE,
                           obs.EST, a, L, obs.T, obs.sigma, obs.s_prior, obs.steps,
                           np.bool_(obs.fit == "exact"))        # (the cache is at δ = 0)
    return float(c), int(nn)


# ---- the per-sample bookkeeping (continuity, merges, the decision) -------------------------------

#: layout of the compiled observer's integer state ``ist`` (see :func:`step`)
(IST_REC, IST_QUIET, IST_LAST, IST_LBEST, IST_LN, IST_LH, IST_LDEC, IST_LWIN, IST_LHELD,
 IST_K) = range(10)
IST_SIZE = 10
#: … of its float state ``fst``: the last full evaluation's LLR and posterior, the time of the
#: last sample fed (:func:`feed`)
FST_LLR, FST_POST, FST_T = range(3)
FST_SIZE = 3
#: … of its settings ``prm`` (floats) and ``iprm`` (integers)
(PRM_MD, PRM_MA, PRM_MNOISE, PRM_SIGMA, PRM_VAMB, PRM_VC, PRM_T, PRM_SPRIOR, PRM_THR,
 PRM_MAXDISP, PRM_MAXPE, PRM_RIK, PRM_SKIP, PRM_RELTOL, PRM_LAZY, PRM_RATE) = range(16)
(IPRM_MINWIN, IPRM_WINDOW, IPRM_MAXAMB, IPRM_STEPS, IPRM_CONFIRM, IPRM_REFIT, IPRM_LPJTS,
 IPRM_MID, IPRM_RECURSIVE, IPRM_D, IPRM_DGMEVERY) = range(11)
#: what :func:`step` returns in ``out`` (floats): the case, then the decision's fields, then
#: the kept number of hypotheses (:func:`feed`)
(OUT_CASE, OUT_BEST, OUT_DECIDED, OUT_HELD, OUT_LLR, OUT_POST, OUT_WINDOW, OUT_IK,
 OUT_H) = range(9)
OUT_SIZE = 9
#: what :func:`feed` returns: a reading that is not finite, one not 1/rate after the last,
#: too few samples for a velocity yet, a record made and decided, a record whose
#: hypotheses the caller must solve for (the full DGM) before :func:`step_packed`
FEED_BAD, FEED_SPACING, FEED_WAIT, FEED_DONE, FEED_DGM = -2, -1, 0, 1, 2
#: cases: no hypothesis / quiet (undecided, no branch), one hypothesis, a decision
CASE_NONE, CASE_ONE, CASE_QUIET, CASE_DECIDE = range(4)


@kernel
def _xdist(xa, xb, W, xang):
    """Mechanism.branch_distance: ‖W (xa − xb)‖, angle coordinates wrapped to (−π, π]."""
    xa, xb, W, xang = borrowed(xa), borrowed(xb), borrowed(W), borrowed(xang)
    acc = 0.0
    for i in range(xa.shape[0]):
        d = xa[i] - xb[i]
        if xang[i]:
            d = np.remainder(d + np.pi, 2 * np.pi) - np.pi
        d *= W[i]
        acc += d * d
    return math.sqrt(acc)


@kernel
def _qddist(a, b):
    b = borrowed(b)
    acc = 0.0
    for i in range(a.shape[0]):
        d = np.remainder(a[i] - b[i] + np.pi, 2 * np.pi) - np.pi
        acc += d * d
    return math.sqrt(acc)


@kernel
def _sgn(v):
    return 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)


@kernel
def _link(s, ps, r, NH, LINK, LAB, CERT, CONF, AMB, V, X, QD, SPREAD, EST, W, xang, prm, iprm,
          ist):
    """Twin of the bookkeeping of ``ModeObserver._add_record`` after the terms are stored:
    the friction ambiguity of the interval, the quiet count, and the continuity links (each
    hypothesis linked to the previous record's nearest, unless two coincide)."""
    n = V.shape[1]
    nd = QD.shape[2]
    H = NH[s]
    for a in range(LINK.shape[1]):
        LINK[s, a] = -1
        CERT[s, a] = False
        CONF[s, a] = 0
        for k in range(EST.shape[2]):
            EST[s, a, k] = 0.0
    prev = r - 1
    if prev >= 0:
        for i in range(n):
            vp = V[ps, i]
            v = V[s, i]
            AMB[s, i] = min(abs(vp), abs(v)) < prm[PRM_VAMB] or _sgn(vp) != _sgn(v)
    else:
        for i in range(n):
            AMB[s, i] = True
    if prev >= 0 and H < NH[ps]:
        ist[IST_QUIET] = iprm[IPRM_MINWIN]
    elif ist[IST_QUIET]:
        ist[IST_QUIET] -= 1
    if prev < 0 or H < 2:
        return False
    Hp = NH[ps]
    if Hp == 0:
        return False
    md = prm[PRM_MD]
    ma = prm[PRM_MA]
    dist = np.empty((H, Hp))
    for a in range(H):
        for b in range(Hp):
            d = _xdist(X[s, a], X[ps, b], W, xang) / md
            if nd:
                d += _qddist(QD[s, a], QD[ps, b]) / ma
            dist[a, b] = d
    fwd = np.empty(H, np.int64)
    back = np.empty(Hp, np.int64)
    for a in range(H):
        j = 0
        for b in range(1, Hp):
            if dist[a, b] < dist[a, j]:
                j = b
        fwd[a] = j
    for b in range(Hp):
        j = 0
        for a in range(1, H):
            if dist[a, b] < dist[j, b]:
                j = a
        back[b] = j
    merged = np.zeros(H, np.bool_)
    sig = prm[PRM_SIGMA]
    for a in range(H):
        for b in range(a + 1, H):
            c_now = _xdist(X[s, a], X[s, b], W, xang) / md
            if nd:
                c_now = max(c_now, _qddist(QD[s, a], QD[s, b]) / ma)
            c_prev = 0.0
            fa, fb = fwd[a], fwd[b]
            if fa != fb:
                c_prev = _xdist(X[ps, fa], X[ps, fb], W, xang) / md
                if nd:
                    c_prev = max(c_prev, _qddist(QD[ps, fa], QD[ps, fb]) / ma)
            spa = SPREAD[s, a, 0] * sig / md
            spb = SPREAD[s, b, 0] * sig / md
            if nd:
                spa = max(spa, SPREAD[s, a, 1] * sig / ma)
                spb = max(spb, SPREAD[s, b, 1] * sig / ma)
            noise = prm[PRM_MNOISE] * math.hypot(spa, spb)
            if min(c_now, c_prev) < 1.0 + noise + abs(c_now - c_prev):
                merged[a] = True
                merged[b] = True
    for a in range(H):
        b = fwd[a]
        lo = np.inf
        for c in range(Hp):
            if c != b and dist[a, c] < lo:
                lo = dist[a, c]
        clear = Hp == 1 or dist[a, b] < 0.5 * lo
        if not merged[a] and back[b] == a and clear and LAB[s, a] == LAB[ps, b]:
            LINK[s, a] = b
            CERT[s, a] = CERT[ps, b]
            CONF[s, a] = CONF[ps, b]
            for k in range(EST.shape[2]):
                EST[s, a, k] = EST[ps, b, k]
    return True


@kernel
def continue_branches(mid, P0, qa, Xp, QDp, Hp, W, xang, md, ma, X, QD):
    """Twin of ``ModeObserver._continue``: each of the previous record's Hp hypotheses
    (Xp, QDp) continued to the reading qa (``dgm_consistent``, ``passive_nearest``) into X,
    QD; False — solve for every branch instead — when one cannot be continued as measured
    or two come within twice the merge distance ``md`` in platform pose and, with passive
    joints, within twice the merge angle ``ma`` in them."""
    n = qa.shape[0]
    nd = QDp.shape[1]
    x = np.empty(n)
    qu = np.empty(n)
    qd = np.empty(nd)
    for j in range(Hp):
        if mk.dgm_consistent(mid, P0, qa, Xp[j], x, qu) != 0:
            return False
        for i in range(n):
            if abs(qu[i] - qa[i]) > 1e-12:
                return False
        if nd:
            if not mk.passive_nearest(mid, P0, x, qa, QDp[j], qd):
                return False
        else:
            for i in range(nd):
                qd[i] = QDp[j, i]
        for i in range(n):
            X[j, i] = x[i]
        for i in range(nd):
            QD[j, i] = qd[i]
    for a in range(Hp):
        for b in range(a + 1, Hp):
            if _xdist(X[a], X[b], W, xang) < 2.0 * md and (
                    nd == 0 or _qddist(QD[a], QD[b]) < 2.0 * ma):
                return False
    return True


@kernel
def _compact(s, H, ok, X, QD, M0, H0, F0, MK, HK, FK, LAB, SPREAD):
    """Move the regular hypotheses of slot s to the front (in order); return their count."""
    new = 0
    for old in range(H):
        if not ok[old]:
            continue
        if new != old:
            X[s, new] = X[s, old]
            QD[s, new] = QD[s, old]
            M0[s, new] = M0[s, old]
            H0[s, new] = H0[s, old]
            F0[s, new] = F0[s, old]
            MK[s, new] = MK[s, old]
            HK[s, new] = HK[s, old]
            FK[s, new] = FK[s, old]
            LAB[s, new] = LAB[s, old]
            SPREAD[s, new] = SPREAD[s, old]
        new += 1
    return new


#: the compiled observer's record state in three flat buffers (floats, integers, flags), in
#: this order: (name, shape in terms of R, H, n, nd, p, F). One call of :func:`step_packed`
#: passes 14 arguments instead of 38 — numba checks the type of every argument at each call
#: (≈ 0.2 µs an array here); ``ModeObserver.reset`` holds its arrays as views of them.
FLOAT_STATE = (("Q", "Rn"), ("V", "Rn"), ("TAU", "Rn"), ("X", "RHn"), ("QD", "RHd"),
               ("SPREAD", "RH3"), ("M0", "RHnn"), ("H0", "RHn"), ("F0", "RHn"),
               ("MK", "RHpnn"), ("HK", "RHpn"), ("FK", "RHpn"), ("AS", "RHn"), ("AE", "RHn"),
               ("DAS", "RHpn"), ("DAE", "RHpn"), ("EST", "RHp"), ("LIN", "RHp"),
               ("ACC", "RH2F"), ("UI", "RHnn"))
INT_STATE = (("NH", "R"), ("LINK", "RH"), ("LAB", "RH"), ("CONF", "RH"), ("ORG", "RH2"))
BOOL_STATE = (("CERT", "RH"), ("AMB", "Rn"), ("ok", "H"))


def state_shapes(R, H, n, nd, p, F):
    """{name: shape} of the packed state (see FLOAT_STATE)."""
    dims = {"R": R, "H": H, "n": n, "d": nd, "p": p, "F": F, "2": 2, "3": 3}
    return {name: tuple(dims[c] for c in code)
            for name, code in FLOAT_STATE + INT_STATE + BOOL_STATE}


@kernel
def step_packed(r, H, P, W, xang, fb, ib, bb, dims, prm, iprm, ist, fst, out):
    """:func:`step` on the packed state (fb floats, ib integers, bb flags; ``dims`` = R, H, n,
    nd, p, F): the views are cut here in the order of FLOAT_STATE, INT_STATE, BOOL_STATE.
    The arrays are the caller's for the whole call: taken :func:`borrowed`, so that the
    views and the calls through :func:`step` count no references."""
    P, W, xang, fb, ib, bb = borrowed(P), borrowed(W), borrowed(xang), borrowed(fb), \
        borrowed(ib), borrowed(bb)
    dims, prm, iprm = borrowed(dims), borrowed(prm), borrowed(iprm)
    ist, fst, out = borrowed(ist), borrowed(fst), borrowed(out)
    R, Hm, n, nd, p, F = dims[0], dims[1], dims[2], dims[3], dims[4], dims[5]
    o = 0
    Q = fb[o:o + R * n].reshape((R, n))
    o += R * n
    V = fb[o:o + R * n].reshape((R, n))
    o += R * n
    TAU = fb[o:o + R * n].reshape((R, n))
    o += R * n
    X = fb[o:o + R * Hm * n].reshape((R, Hm, n))
    o += R * Hm * n
    QD = fb[o:o + R * Hm * nd].reshape((R, Hm, nd))
    o += R * Hm * nd
    SPREAD = fb[o:o + R * Hm * 3].reshape((R, Hm, 3))
    o += R * Hm * 3
    M0 = fb[o:o + R * Hm * n * n].reshape((R, Hm, n, n))
    o += R * Hm * n * n
    H0 = fb[o:o + R * Hm * n].reshape((R, Hm, n))
    o += R * Hm * n
    F0 = fb[o:o + R * Hm * n].reshape((R, Hm, n))
    o += R * Hm * n
    MK = fb[o:o + R * Hm * p * n * n].reshape((R, Hm, p, n, n))
    o += R * Hm * p * n * n
    HK = fb[o:o + R * Hm * p * n].reshape((R, Hm, p, n))
    o += R * Hm * p * n
    FK = fb[o:o + R * Hm * p * n].reshape((R, Hm, p, n))
    o += R * Hm * p * n
    AS = fb[o:o + R * Hm * n].reshape((R, Hm, n))
    o += R * Hm * n
    AE = fb[o:o + R * Hm * n].reshape((R, Hm, n))
    o += R * Hm * n
    DAS = fb[o:o + R * Hm * p * n].reshape((R, Hm, p, n))
    o += R * Hm * p * n
    DAE = fb[o:o + R * Hm * p * n].reshape((R, Hm, p, n))
    o += R * Hm * p * n
    EST = fb[o:o + R * Hm * p].reshape((R, Hm, p))
    o += R * Hm * p
    LIN = fb[o:o + R * Hm * p].reshape((R, Hm, p))
    o += R * Hm * p
    ACC = fb[o:o + R * Hm * 2 * F].reshape((R, Hm, 2, F))
    o += R * Hm * 2 * F
    UI = fb[o:o + R * Hm * n * n].reshape((R, Hm, n, n))
    o = 0
    NH = ib[o:o + R]
    o += R
    LINK = ib[o:o + R * Hm].reshape((R, Hm))
    o += R * Hm
    LAB = ib[o:o + R * Hm].reshape((R, Hm))
    o += R * Hm
    CONF = ib[o:o + R * Hm].reshape((R, Hm))
    o += R * Hm
    ORG = ib[o:o + R * Hm * 2].reshape((R, Hm, 2))
    o = 0
    CERT = bb[o:o + R * Hm].reshape((R, Hm))
    o += R * Hm
    AMB = bb[o:o + R * n].reshape((R, n))
    o += R * n
    ok = bb[o:o + Hm]
    return step(r, H, P, W, xang, NH, LINK, LAB, CERT, CONF, AMB, Q, V, TAU, X, QD, SPREAD, M0,
                H0, F0, MK, HK, FK, AS, AE, DAS, DAE, EST, LIN, ACC, ORG, UI, ok, prm, iprm,
                ist, fst, out)


@kernel
def feed(t, qa, qa_dot, tau, hist, P, W, xang, fb, ib, bb, dims, prm, iprm, ist, fst, out):
    """One sample into the compiled observer, the whole of ``ModeObserver.update`` when the
    DGM can be continued (the same arithmetic, in the same order): the readings checked
    (nothing is changed when they are refused), stored in the ring ``hist`` ((2, B, n): the
    joints and the torques of the last B ≥ 2D + 1 samples), the record of the sample D back
    made — its joints, their central-difference rate over ±D samples, the torque over the
    interval ending there — and its hypotheses continued from the previous record's
    (:func:`continue_branches`, every record but each ``dgm_every``-th, unless the count is
    quiet or fewer than two branches were there), then :func:`step_packed`. Returns a
    ``FEED_*`` code; with ``FEED_DGM`` the record's slot holds its readings and the caller
    stores the hypotheses the full DGM gives there and calls :func:`step_packed`. The
    arrays are taken :func:`borrowed` (the caller's for the whole call)."""
    qa, qa_dot, tau, hist = borrowed(qa), borrowed(qa_dot), borrowed(tau), borrowed(hist)
    P, W, xang, fb, ib, bb = borrowed(P), borrowed(W), borrowed(xang), borrowed(fb), \
        borrowed(ib), borrowed(bb)
    dims, prm, iprm = borrowed(dims), borrowed(prm), borrowed(iprm)
    ist, fst, out = borrowed(ist), borrowed(fst), borrowed(out)
    n = qa.shape[0]
    if not math.isfinite(t):
        return FEED_BAD
    for j in range(n):
        if not (math.isfinite(qa[j]) and math.isfinite(qa_dot[j]) and math.isfinite(tau[j])):
            return FEED_BAD
    k = ist[IST_K]
    if k > 0 and abs((t - fst[FST_T]) * prm[PRM_RATE] - 1.0) > 1e-6:
        return FEED_SPACING
    B = hist.shape[1]
    for j in range(n):
        hist[0, k % B, j] = qa[j]
        hist[1, k % B, j] = tau[j]
    fst[FST_T] = t
    ist[IST_K] = k + 1
    D = iprm[IPRM_D]
    i = k - D
    if i < 0:
        return FEED_WAIT
    R, Hm, nd = dims[0], dims[1], dims[3]
    lo = max(0, i - D)
    hi = i + D
    prev = ist[IST_REC]
    r = prev + 1
    s = r % R
    o_v = R * n
    o_tau = 2 * R * n
    o_x = 3 * R * n
    o_qd = o_x + R * Hm * n
    dt = (hi - lo) * prm[PRM_T]
    for j in range(n):
        fb[s * n + j] = hist[0, i % B, j]
        fb[o_v + s * n + j] = (hist[0, hi % B, j] - hist[0, lo % B, j]) / dt
        fb[o_tau + s * n + j] = hist[1, i % B, j]
    dgm_every = iprm[IPRM_DGMEVERY]
    if dgm_every > 1 and prev >= 0 and r % dgm_every != 0 and ist[IST_QUIET] == 0:
        ps = prev % R
        Hp = ib[ps]                                 # NH[ps]
        if Hp >= 2:
            X = fb[o_x:o_qd].reshape((R, Hm, n))
            QD = fb[o_qd:o_qd + R * Hm * nd].reshape((R, Hm, nd))
            Q = fb[0:R * n].reshape((R, n))
            if continue_branches(iprm[IPRM_MID], P[0], Q[s], X[ps], QD[ps], Hp, W, xang,
                                 prm[PRM_MD], prm[PRM_MA], X[s], QD[s]):
                out[OUT_H] = step_packed(r, Hp, P, W, xang, fb, ib, bb, dims, prm, iprm, ist,
                                         fst, out)
                return FEED_DONE
    ist[IST_REC] = r                 # (step sets it too) the record the caller completes
    return FEED_DGM


@kernel
def step(r, H, P, W, xang, NH, LINK, LAB, CERT, CONF, AMB, Q, V, TAU, X, QD, SPREAD, M0, H0, F0,
         MK, HK, FK, AS, AE, DAS, DAE, EST, LIN, ACC, ORG, UI, ok, prm, iprm, ist, fst, out):
    """One record of the compiled observer, after its H hypotheses (X[s], QD[s]) and its
    joints, rates and torque (Q[s], V[s], TAU[s]) are stored at slot s = r mod R: their terms
    (:func:`record_terms`, the singular ones dropped), the bookkeeping of
    ``ModeObserver._add_record`` and the decision of ``ModeObserver._decide`` — the same
    rules, written out for speed (tests hold them to the Python path). The decision's fields
    go to ``out`` (see ``OUT_*``); the state to ``ist``/``fst``. Returns the kept H."""
    R = NH.shape[0]
    s = r % R
    ps = (r - 1) % R
    qa = Q[s]
    record_terms(iprm[IPRM_MID], P, X[s], QD[s], H, qa, V[s], prm[PRM_VC],
                 iprm[IPRM_LPJTS] != 0, W, M0[s], H0[s], F0[s], MK[s], HK[s], FK[s], ok, LAB[s],
                 SPREAD[s])
    H = _compact(s, H, ok, X, QD, M0, H0, F0, MK, HK, FK, LAB, SPREAD)
    NH[s] = H
    if iprm[IPRM_RECURSIVE]:
        RK.impulse_directions(M0[s], H, UI[s])
    ist[IST_REC] = r
    linked = _link(s, ps, r, NH, LINK, LAB, CERT, CONF, AMB, V, X, QD, SPREAD, EST, W, xang,
                   prm, iprm, ist)
    if iprm[IPRM_RECURSIVE]:
        # each interval linearised at its chain's estimate, then the chain's running sums
        for a in range(H):
            b = LINK[s, a]
            if b >= 0:
                RK.interval_at(s, a, ps, b, EST[s, a], M0, H0, F0, MK, HK, FK, TAU, AMB, AS,
                               AE, DAS, DAE, LIN)
            RK.accumulate(s, a, ps, b, r, iprm[IPRM_WINDOW], False, Q, V, AS, AE, DAS, DAE,
                          LIN, ACC, ORG, prm[PRM_T])
    elif linked:
        record_intervals(s, ps, NH, LINK, M0, H0, F0, MK, HK, FK, TAU, AMB, AS, AE, DAS, DAE)
    _decide(s, H, NH, LINK, LAB, CERT, CONF, AMB, Q, V, TAU, SPREAD, M0, H0, F0, MK, HK, FK, AS,
            AE, DAS, DAE, EST, LIN, ACC, ORG, UI, prm, iprm, ist, fst, out)
    return H


@kernel
def _decide(s, H, NH, LINK, LAB, CERT, CONF, AMB, Q, V, TAU, SPREAD, M0, H0, F0, MK, HK, FK, AS,
            AE, DAS, DAE, EST, LIN, ACC, ORG, UI, prm, iprm, ist, fst, out):
    """Twin of ``ModeObserver._decide`` (the state of its ``_last`` in ist/fst)."""
    for i in range(out.shape[0]):
        out[i] = 0.0
    out[OUT_BEST] = -1.0
    if H < 2:
        ist[IST_LAST] = 0
    if H == 0:
        out[OUT_CASE] = CASE_NONE
        out[OUT_IK] = 0.0
        return
    if H == 1:
        out[OUT_CASE] = CASE_ONE
        out[OUT_BEST] = 0.0
        out[OUT_POST] = 1.0
        out[OUT_IK] = 0.0 if ist[IST_QUIET] else SPREAD[s, 0, 2]
        return
    if ist[IST_QUIET]:
        for a in range(H):
            CERT[s, a] = False
        ist[IST_LAST] = 0
        out[OUT_CASE] = CASE_QUIET
        out[OUT_POST] = 1.0 / H
        out[OUT_IK] = 0.0
        return
    out[OUT_CASE] = CASE_DECIDE
    if (ist[IST_LAST] and fst[FST_LLR] >= prm[PRM_SKIP] and ist[IST_LN] < iprm[IPRM_REFIT]
            and H == ist[IST_LH]):
        unbroken = True
        for a in range(H):
            if LINK[s, a] < 0:
                unbroken = False
        if unbroken:
            cur = -1
            for a in range(H):
                if LINK[s, a] == ist[IST_LBEST]:
                    cur = a
                    break
            if cur >= 0:
                ist[IST_LBEST] = cur
                ist[IST_LN] += 1
                out[OUT_BEST] = cur
                out[OUT_DECIDED] = ist[IST_LDEC]
                out[OUT_HELD] = ist[IST_LHELD]
                out[OUT_LLR] = fst[FST_LLR]
                out[OUT_POST] = fst[FST_POST]
                out[OUT_WINDOW] = ist[IST_LWIN]
                out[OUT_IK] = SPREAD[s, cur, 2]
                return
    n = Q.shape[1]
    llr = np.zeros((H, H))
    Lab = np.zeros((H, H), np.int64)
    fit = np.full((H, H), np.inf)
    dmax = np.full((H, H), np.inf)
    _pairwise(ist[IST_REC], NH.shape[0], NH, LINK, Q, TAU, M0, H0, F0, MK, HK, FK, AMB, AS, AE,
              DAS, DAE, EST, iprm[IPRM_WINDOW], iprm[IPRM_MINWIN], iprm[IPRM_MAXAMB],
              prm[PRM_T], prm[PRM_SIGMA], prm[PRM_SPRIOR], iprm[IPRM_STEPS], llr, Lab, fit, dmax,
              iprm[IPRM_RECURSIVE] != 0, V, LIN, ACC, ORG, UI,
              prm[PRM_RELTOL], prm[PRM_LAZY])
    worst = np.empty(H)
    for a in range(H):
        w = np.inf
        for b in range(H):
            if b != a and llr[a, b] < w:
                w = llr[a, b]
        worst[a] = w
    best = 0
    for a in range(1, H):
        if worst[a] > worst[best]:
            best = a
    fmax = -np.inf
    dm = -np.inf
    for b in range(H):
        if b != best:
            fmax = max(fmax, fit[best, b])
            dm = max(dm, dmax[best, b])
    passing = (worst[best] >= prm[PRM_THR] and fmax <= prm[PRM_MAXDISP]
               and dm <= prm[PRM_MAXPE] and SPREAD[s, best, 2] >= prm[PRM_RIK])
    run = CONF[s, best] + 1 if passing else 0
    for a in range(H):
        CONF[s, a] = 0
    CONF[s, best] = run
    decided = run >= iprm[IPRM_CONFIRM]
    held = False
    if decided:
        for a in range(H):
            CERT[s, a] = False
        CERT[s, best] = True
    else:
        for a in range(H):
            if CERT[s, a]:
                against = -np.inf
                for b in range(H):
                    if b != a:
                        against = max(against, llr[b, a])
                if against >= prm[PRM_THR]:
                    CERT[s, a] = False
                else:
                    best = a
                    decided = True
                    held = True
    lb = worst[best]
    acc = 0.0
    window = np.iinfo(np.int64).max
    for b in range(H):
        if b != best:
            acc += math.exp(-min(llr[best, b], 700.0))
            window = min(window, Lab[best, b])
    post = 1.0 / (1.0 + acc)
    ist[IST_LAST] = 1
    ist[IST_LBEST] = best
    ist[IST_LN] = 0
    ist[IST_LH] = H
    ist[IST_LDEC] = 1 if decided else 0
    ist[IST_LWIN] = window
    ist[IST_LHELD] = 1 if held else 0
    fst[FST_LLR] = lb if decided and not held else 0.0
    fst[FST_POST] = post
    out[OUT_BEST] = best
    out[OUT_DECIDED] = 1.0 if decided else 0.0
    out[OUT_HELD] = 1.0 if held else 0.0
    out[OUT_LLR] = lb
    out[OUT_POST] = post
    out[OUT_WINDOW] = window
    out[OUT_IK] = SPREAD[s, best, 2]
