"""The observer's window fits in recursive form (numba): O(1) in the window's length.

:func:`pkmcross.observer.observer.window_fit` fits one hypothesis over a window of L sample
intervals by Gauss–Newton on the relative parameter errors δ, recomputing the dynamics
M(δ)⁻¹(τ − h(δ)) at every sample of the window at every step: O(L·p·n²) a step, every
sample. Here the accelerations of each interval are linearised once, about a point δ̄ of
their own (the chain's estimate when the interval was recorded):

    a(δ) ≈ a(δ̄) + ∂a/∂δ (δ − δ̄),

which makes the predicted positions *linear* in δ, so the penalised least-squares fit of
:func:`~pkmcross.observer.observer.window_fit` (nuisance: each joint's initial position and
velocity, one impulse per ambiguous-friction interval; prior N(0, s²) on δ) has a closed
form: the Schur complement, onto the measured positions, of the Gram matrix of the window's
columns. Every entry of that matrix is a difference of running sums carried along the
hypothesis' chain of records — Σ y, Σ m y, Σ yᵀy, Σ X, Σ m X, Σ XᵀX, Σ Xᵀy, with y the
measured positions less the integrated intercepts and X the integrated sensitivities — or a
polynomial in the sample index in closed form (the affine and impulse columns). A fit costs
O((2n + K + p)³) for K friction impulses, whatever L.

The linearisation is kept exact to a tolerance ``relin_tol`` (the observer's
``relinearize_tol``, 2 × ``GN_TOL`` by default; ``GN_TOL`` is the Gauss–Newton path's own):
after a fit, when an interval of its window has its δ̄ more than ``relin_tol`` from the fitted
δ (in any component), the whole window is relinearised there and its running sums rebuilt,
and the fit is made again (at most ``steps`` fits, like the Gauss–Newton steps): a model error
of order ``relin_tol``², where the Gauss–Newton path stops after a step of at most
``GN_TOL``.
The observer's pairwise statistic (``observer_nb._pairwise``) leaves a pair's worse fit at its
first linearisation when it already trails the better, relinearised one by far
(``ModeObserver(relinearize_llr=)``): ``rfit``'s ``lazy`` and ``resume``.

Numerical care: the sums of each chain run from an origin at most two windows back (two
accumulators, restarted a window apart, so one always starts at or before any window), the
integration starts at the origin's measured position and rate (y stays of the size of the
prediction error, not of the joint motion), the affine columns are centred on the window
and the Gram matrix is scaled to a unit diagonal before its Cholesky factorisation.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import borrowed, kernel, lu_factor, lu_solve_mat

#: see :data:`pkmcross.observer.observer.GN_TOL` (kept equal by a test)
GN_TOL = 1e-2
#: a scaled Cholesky pivot below this is a column the others already span (dropped)
PIVOT_TOL = 1e-13
#: a closed-form fit whose (scaled) residual is below this times (1 + Σ|θ|)² — its rounding
#: is then more than about 1/1000 of it (eps ≈ 2.2e-16, times 1000) — is handed back (``rfit``
#: returns a negative cost) to be fitted the exact way
RESOLVE_TOL = 2.2e-13

__all__ = ["acc_size", "impulse_directions", "interval_at", "accumulate", "reaccumulate",
           "chain_slots", "relinearize", "rfit", "GN_TOL", "RESOLVE_TOL"]


@kernel
def acc_size(n, p):
    """Floats per accumulator: the integration state (P, V, XP, XV) and the running sums
    (SY, SMY, SYY, SX, SMX, SXX, SXY)."""
    return 2 * n + 2 * p * n + 2 * n + 1 + 2 * p * n + p * p + p


@kernel
def _offsets(n, p):
    o_pp = 0
    o_pv = o_pp + n
    o_xp = o_pv + n
    o_xv = o_xp + p * n
    o_sy = o_xv + p * n
    o_smy = o_sy + n
    o_syy = o_smy + n
    o_sx = o_syy + 1
    o_smx = o_sx + p * n
    o_sxx = o_smx + p * n
    o_sxy = o_sxx + p * p
    return o_pp, o_pv, o_xp, o_xv, o_sy, o_smy, o_syy, o_sx, o_smx, o_sxx, o_sxy


@kernel
def _inv_into(M, out, LU, piv):
    """out = M⁻¹ (LU, piv: scratch)."""
    M, out, LU, piv = borrowed(M), borrowed(out), borrowed(LU), borrowed(piv)
    n = M.shape[0]
    for i in range(n):
        for j in range(n):
            LU[i, j] = M[i, j]
    lu_factor(LU, piv)
    for i in range(n):
        for j in range(n):
            out[i, j] = 1.0 if i == j else 0.0
    lu_solve_mat(LU, piv, out)


@kernel
def impulse_directions(M0, H, UI):
    """UI[h][:, j] = the unit vector along column j of M0[h]⁻¹, for h < H: the direction a
    friction impulse at joint j moves the accelerations (the impulse columns of
    :func:`_solve`), once per record instead of at every fit of every window holding it."""
    n = M0.shape[1]
    Minv = np.empty((n, n))
    LU = np.empty((n, n))
    piv = np.empty(n, np.int64)
    for h in range(H):
        _inv_into(M0[h], Minv, LU, piv)
        for cj in range(n):
            nrm = 0.0
            for j in range(n):
                nrm += Minv[j, cj] * Minv[j, cj]
            nrm = math.sqrt(nrm)
            for j in range(n):
                UI[h, j, cj] = Minv[j, cj] / nrm


@kernel
def interval_at(s, a, ps, b, delta, M0, H0, F0, MK, HK, FK, TAU, AMB, AS, AE, DAS, DAE, LIN):
    """The accelerations at δ = ``delta`` over the interval ending at record slot s
    (hypothesis a, linked to hypothesis b of slot ps) and their δ-sensitivities, into
    AS, AE, DAS, DAE; ``delta`` goes to LIN[s, a] (the interval's linearisation point):
    :func:`relinearize` on that one interval."""
    sl = np.empty(2, np.int64)
    hy = np.empty(2, np.int64)
    sl[0], sl[1] = ps, s
    hy[0], hy[1] = b, a
    relinearize(sl, hy, 1, delta, M0, H0, F0, MK, HK, FK, TAU, AMB, AS, AE, DAS, DAE, LIN)


@kernel
def _carry(ACC, s, a, ps, b, c, m, Q, bs, be, DAS, DAE, T, n, p, y):
    """The accumulator c of hypothesis a at slot s from hypothesis b's at slot ps: the
    interval's intercepts bs, be (n,) and sensitivities DAS, DAE[s, a] (p, n) integrated,
    then the record's terms (index m from the origin, measured position Q[s]) added to the
    running sums (indices, not views: this runs over whole windows)."""
    ACC, Q, bs, be, DAS = borrowed(ACC), borrowed(Q), borrowed(bs), borrowed(be), borrowed(DAS)
    DAE, y = borrowed(DAE), borrowed(y)
    o_pp, o_pv, o_xp, o_xv, o_sy, o_smy, o_syy, o_sx, o_smx, o_sxx, o_sxy = _offsets(n, p)
    T2 = T * T
    yy = 0.0
    for i in range(n):
        pp = (ACC[ps, b, c, o_pp + i] + T * ACC[ps, b, c, o_pv + i]
              + T2 * (bs[i] / 3.0 + be[i] / 6.0))
        ACC[s, a, c, o_pp + i] = pp
        ACC[s, a, c, o_pv + i] = ACC[ps, b, c, o_pv + i] + 0.5 * T * (bs[i] + be[i])
        yi = Q[s, i] - pp
        y[i] = yi
        ACC[s, a, c, o_sy + i] = ACC[ps, b, c, o_sy + i] + yi
        ACC[s, a, c, o_smy + i] = ACC[ps, b, c, o_smy + i] + m * yi
        yy += yi * yi
    ACC[s, a, c, o_syy] = ACC[ps, b, c, o_syy] + yy
    for k in range(p):
        for i in range(n):
            e = k * n + i
            ds = DAS[s, a, k, i]
            de = DAE[s, a, k, i]
            x = (ACC[ps, b, c, o_xp + e] + T * ACC[ps, b, c, o_xv + e]
                 + T2 * (ds / 3.0 + de / 6.0))
            ACC[s, a, c, o_xp + e] = x
            ACC[s, a, c, o_xv + e] = ACC[ps, b, c, o_xv + e] + 0.5 * T * (ds + de)
            ACC[s, a, c, o_sx + e] = ACC[ps, b, c, o_sx + e] + x
            ACC[s, a, c, o_smx + e] = ACC[ps, b, c, o_smx + e] + m * x
    for k in range(p):
        xy = 0.0
        for i in range(n):
            xy += ACC[s, a, c, o_xp + k * n + i] * y[i]
        ACC[s, a, c, o_sxy + k] = ACC[ps, b, c, o_sxy + k] + xy
        for l in range(k, p):
            xx = 0.0
            for i in range(n):
                xx += ACC[s, a, c, o_xp + k * n + i] * ACC[s, a, c, o_xp + l * n + i]
            v = ACC[ps, b, c, o_sxx + k * p + l] + xx
            ACC[s, a, c, o_sxx + k * p + l] = v
            ACC[s, a, c, o_sxx + l * p + k] = v


@kernel
def _intercepts(AS, AE, DAS, DAE, LIN, s, a, n, p, bs, be):
    AS, AE, DAS, DAE, LIN = borrowed(AS), borrowed(AE), borrowed(DAS), borrowed(DAE), borrowed(LIN)
    bs, be = borrowed(bs), borrowed(be)
    for i in range(n):
        vs = AS[s, a, i]
        ve = AE[s, a, i]
        for k in range(p):
            vs -= DAS[s, a, k, i] * LIN[s, a, k]
            ve -= DAE[s, a, k, i] * LIN[s, a, k]
        bs[i] = vs
        be[i] = ve


@kernel
def _restart(acc, q, v, n):
    acc, q, v = borrowed(acc), borrowed(q), borrowed(v)
    for i in range(acc.shape[0]):
        acc[i] = 0.0
    for i in range(n):                  # integration from the measured state; y = 0 here
        acc[i] = q[i]
        acc[n + i] = v[i]


@kernel
def accumulate(s, a, ps, b, r, Wacc, keep_org, Q, V, AS, AE, DAS, DAE, LIN, ACC, ORG, T):
    """Carry the two accumulators of hypothesis a at record r (slot s) on from hypothesis b of
    slot ps (b < 0: a chain starts here), through the interval's linearised accelerations.

    Accumulator 0 starts with the chain, accumulator 1 a window (``Wacc`` records) later;
    each restarts two windows after its origin (so one of them starts at or before the
    start of any window of at most ``Wacc`` intervals ending here). At an origin the
    integration starts from the measured position and rate there. With ``keep_org`` the
    origins stored at s are kept (the sums are being rebuilt after a relinearisation)."""
    n = Q.shape[1]
    p = DAS.shape[2]
    y = np.empty(n)
    bs = np.empty(n)
    be = np.empty(n)
    done = False
    for c in range(2):
        if keep_org:
            org = ORG[s, a, c]
        else:
            if b < 0:
                org = r if c == 0 else -1
            else:
                org = ORG[ps, b, c]
                if org >= 0 and r - org >= 2 * Wacc:
                    org = r
                elif org < 0 and c == 1 and ORG[ps, b, 0] >= 0 and r - ORG[ps, b, 0] >= Wacc:
                    org = r
            ORG[s, a, c] = org
        if org < 0:
            continue
        if org == r:
            _restart(ACC[s, a, c], Q[s], V[s], n)
            continue
        if not done:
            _intercepts(AS, AE, DAS, DAE, LIN, s, a, n, p, bs, be)
            done = True
        _carry(ACC, s, a, ps, b, c, float(r - org), Q, bs, be, DAS, DAE, T, n, p, y)


@kernel
def reaccumulate(sl, hy, L, rec, Q, V, AS, AE, DAS, DAE, LIN, ACC, ORG, T):
    """:func:`accumulate` (origins kept) over records 1 … L of the window (slots sl,
    hypotheses hy), oldest first: the running sums rebuilt after a relinearisation."""
    sl, hy, Q, V, AS = borrowed(sl), borrowed(hy), borrowed(Q), borrowed(V), borrowed(AS)
    AE, DAS, DAE, LIN = borrowed(AE), borrowed(DAS), borrowed(DAE), borrowed(LIN)
    ACC, ORG = borrowed(ACC), borrowed(ORG)
    n = Q.shape[1]
    p = DAS.shape[2]
    y = np.empty(n)
    bs = np.empty(n)
    be = np.empty(n)
    for l in range(1, L + 1):
        s, a = sl[l], hy[l]
        ps, b = sl[l - 1], hy[l - 1]
        r = rec - L + l
        _intercepts(AS, AE, DAS, DAE, LIN, s, a, n, p, bs, be)
        for c in range(2):
            org = ORG[s, a, c]
            if org < 0:
                continue
            if org == r:
                _restart(ACC[s, a, c], Q[s], V[s], n)
                continue
            _carry(ACC, s, a, ps, b, c, float(r - org), Q, bs, be, DAS, DAE, T, n, p, y)


@kernel
def chain_slots(rec, R, LINK, a, L, sl, hy):
    """Ring slots and hypotheses of hypothesis a's last L + 1 records, oldest first, then
    (index L + 1) the record before them (-1 when the chain starts at the window)."""
    LINK, sl, hy = borrowed(LINK), borrowed(sl), borrowed(hy)
    j = a
    for st in range(L + 1):
        ss = (rec - st) % R
        sl[L - st] = ss
        hy[L - st] = j
        j = LINK[ss, j]
    sl[L + 1] = (rec - L - 1) % R
    hy[L + 1] = j


@kernel
def _pick(rec, R, ORG, s1, a, r0):
    """The accumulator whose origin is at or before r0 and latest (-1 if none)."""
    ORG = borrowed(ORG)
    best = -1
    for c in range(2):
        org = ORG[s1, a, c]
        if org >= 0 and org <= r0:
            if best < 0 or org > ORG[s1, a, best]:
                best = c
    return best


@kernel
def _solve(rec, L, sl, hy, c, AMB, UI, ACC, ORG, sigma, s_prior, est):
    """One closed-form fit of the chain (slots sl, hypotheses hy) with accumulator c:
    (cost, n_nuisance, max |δ|), δ into est. UI: each record's impulse directions
    (:func:`impulse_directions`)."""
    sl, hy, AMB, UI, ACC = borrowed(sl), borrowed(hy), borrowed(AMB), borrowed(UI), borrowed(ACC)
    ORG, est = borrowed(ORG), borrowed(est)
    n = AMB.shape[1]
    p = est.shape[0]
    o_pp, o_pv, o_xp, o_xv, o_sy, o_smy, o_syy, o_sx, o_smx, o_sxx, o_sxy = _offsets(n, p)
    s1 = sl[L]
    a1 = hy[L]
    org = ORG[s1, a1, c]
    r0 = rec - L
    m0 = float(r0 - org)
    m1 = float(rec - org)
    K = 0
    for l in range(L):
        for j in range(n):
            if AMB[sl[l + 1], j]:
                K += 1
    N = (L + 1) * n
    if 2 * n + K >= N:
        for k in range(p):
            est[k] = 0.0
        return 0.0, 2 * n + K, 0.0
    top = ACC[s1, a1, c]
    F = top.shape[0]
    w = np.empty(F)
    if r0 > org:                   # the window's sums: the chain's less those before it
        pre = ACC[sl[L + 1], hy[L + 1], c]
        for i in range(F):
            w[i] = top[i] - pre[i]
    else:
        for i in range(F):
            w[i] = top[i]
    mc = 0.5 * (m0 + m1)
    Lf = float(L)
    D = 2 * n + K + p + 1
    G = np.zeros((D, D))
    iy = D - 1
    ix = 2 * n + K
    # affine columns (1 and m − mc per joint)
    for j in range(n):
        G[2 * j, 2 * j] = Lf + 1.0
        G[2 * j + 1, 2 * j + 1] = (Lf + 1.0) * (Lf + 2.0) * Lf / 12.0
        G[2 * j, iy] = w[o_sy + j]
        G[2 * j + 1, iy] = w[o_smy + j] - mc * w[o_sy + j]
        for k in range(p):
            G[2 * j, ix + k] = w[o_sx + k * n + j]
            G[2 * j + 1, ix + k] = w[o_smx + k * n + j] - mc * w[o_sx + k * n + j]
    # the friction impulses: column ρ(m) u, ρ = m − ml − ½ after the interval's start ml
    ml = np.empty(max(K, 1))
    u = np.empty((max(K, 1), n))
    rs = np.empty(max(K, 1), np.int64)
    rh = np.empty(max(K, 1), np.int64)
    kk = 0
    for l in range(L):
        for cj in range(n):
            if not AMB[sl[l + 1], cj]:
                continue
            ui = UI[sl[l], hy[l]]
            for j in range(n):
                u[kk, j] = ui[j, cj]
            ml[kk] = m0 + l
            rs[kk] = sl[l]
            rh[kk] = hy[l]
            kk += 1
    for k in range(K):
        d = m1 - ml[k]
        s_r = 0.5 * d * d                                         # Σ (i − ½), i = 1 … d
        s_ir = d * (d + 1) * (2 * d + 1) / 6.0 - d * (d + 1) / 4.0  # Σ (i − ½) i
        s_mr = s_ir + (ml[k] - mc) * s_r                          # Σ (m − mc) ρ
        col = 2 * n + k
        for j in range(n):
            G[2 * j, col] = u[k, j] * s_r
            G[2 * j + 1, col] = u[k, j] * s_mr
        st = ACC[rs[k], rh[k], c]
        h = ml[k] + 0.5
        acc = 0.0
        for j in range(n):
            acc += u[k, j] * ((top[o_smy + j] - st[o_smy + j]) - h * (top[o_sy + j] - st[o_sy + j]))
        G[col, iy] = acc
        for q in range(p):
            acc = 0.0
            for j in range(n):
                e = q * n + j
                acc += u[k, j] * ((top[o_smx + e] - st[o_smx + e]) - h * (top[o_sx + e] - st[o_sx + e]))
            G[col, ix + q] = acc
        for k2 in range(k, K):
            lo = min(ml[k], ml[k2])
            hi = max(ml[k], ml[k2])
            dd = m1 - hi
            dl = hi - lo
            pr = (dd * (dd + 1) * (2 * dd + 1) / 6.0 - dd * (dd + 1) / 2.0 + dd / 4.0
                  + dl * 0.5 * dd * dd)
            uu = 0.0
            for j in range(n):
                uu += u[k, j] * u[k2, j]
            G[col, 2 * n + k2] = pr * uu
    # the sensitivities and the data
    ratio = (sigma / s_prior) ** 2
    for q in range(p):
        for q2 in range(q, p):
            G[ix + q, ix + q2] = w[o_sxx + q * p + q2]
        G[ix + q, ix + q] += ratio
        G[ix + q, iy] = w[o_sxy + q]
    G[iy, iy] = w[o_syy]
    for i in range(D):                       # symmetric
        for j in range(i + 1, D):
            G[j, i] = G[i, j]
    # unit diagonal, then Cholesky of the columns before y; y's Schur complement is the cost
    sc = np.empty(D)
    for i in range(D):
        sc[i] = 1.0 / math.sqrt(G[i, i]) if G[i, i] > 0.0 else 1.0
    for i in range(D):
        for j in range(D):
            G[i, j] *= sc[i] * sc[j]
    Lc = np.zeros((D, D))
    alive = np.ones(D, np.bool_)
    for j in range(D - 1):
        piv = G[j, j]
        for k in range(j):
            piv -= Lc[j, k] * Lc[j, k]
        if piv <= PIVOT_TOL:
            alive[j] = False
            continue
        dj = math.sqrt(piv)
        Lc[j, j] = dj
        for i in range(j + 1, D):
            v = G[i, j]
            for k in range(j):
                v -= Lc[i, k] * Lc[j, k]
            Lc[i, j] = v / dj
    res = G[iy, iy]
    for k in range(D - 1):
        res -= Lc[iy, k] * Lc[iy, k]
    res_s = res
    # the coefficients: Lᵀ θ = z (z = Lc[iy, :]), back substitution
    th = np.zeros(D - 1)
    for j in range(D - 2, -1, -1):
        if not alive[j]:
            continue
        v = Lc[iy, j]
        for i in range(j + 1, D - 1):
            v -= Lc[i, j] * th[i]
        th[j] = v / Lc[j, j]
    # the residual is a difference of numbers of order 1 (scaled); Cholesky is backward
    # stable, so its rounding is about eps (1 + Σ|θ|)² for the scaled coefficients θ: large
    # where nearly collinear columns take large opposite coefficients — a window nearly at
    # rest, an impulse in every interval. Unresolved to RESOLVE_TOL, it is not trusted.
    big = 1.0
    for j in range(D - 1):
        big += abs(th[j])
    if res_s <= RESOLVE_TOL * big * big:
        for q in range(p):
            est[q] = 0.0
        return -1.0, 2 * n + K, 0.0
    res = res_s / (sc[iy] * sc[iy])
    dmax = 0.0
    for q in range(p):
        # θ is in scaled units: δ = θ sc_δ / sc_y
        est[q] = th[ix + q] * sc[ix + q] / sc[iy]
        dmax = max(dmax, abs(est[q]))
    return res / (sigma * sigma), 2 * n + K, dmax


@kernel
def relinearize(sl, hy, L, delta, M0, H0, F0, MK, HK, FK, TAU, AMB, AS, AE, DAS, DAE, LIN):
    """Every interval of the window (slots sl, hypotheses hy, L + 1 records) linearised at
    ``delta`` (the arithmetic of ``observer_nb._predict`` with sensitivities), each record's
    M(δ)⁻¹, h(δ), F(δ) computed once for the two intervals it bounds; ``delta`` goes to
    LIN of every interval."""
    sl, hy, delta, M0, H0 = borrowed(sl), borrowed(hy), borrowed(delta), borrowed(M0), borrowed(H0)
    F0, MK, HK, FK, TAU = borrowed(F0), borrowed(MK), borrowed(HK), borrowed(FK), borrowed(TAU)
    AMB, AS, AE, DAS, DAE = borrowed(AMB), borrowed(AS), borrowed(AE), borrowed(DAS), borrowed(DAE)
    LIN = borrowed(LIN)
    n = TAU.shape[1]
    p = MK.shape[2]
    Minv = np.empty((L + 1, n, n))
    hh = np.empty((L + 1, n))
    ff = np.empty((L + 1, n))
    M = np.empty((n, n))
    LU = np.empty((n, n))
    piv = np.empty(n, np.int64)
    for r in range(L + 1):
        a, b = sl[r], hy[r]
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
            hh[r, i] = ah
            ff[r, i] = af
        _inv_into(M, Minv[r], LU, piv)
    rs = np.empty(n)
    re = np.empty(n)
    ts = np.empty(n)
    te = np.empty(n)
    for l in range(1, L + 1):
        s, a = sl[l], hy[l]
        ps, b = sl[l - 1], hy[l - 1]
        for i in range(n):
            kp = 0.0 if AMB[s, i] else 1.0
            rs[i] = TAU[s, i] - hh[l - 1, i] - ff[l - 1, i] * kp
            re[i] = TAU[s, i] - hh[l, i] - ff[l, i] * kp
        for i in range(n):
            acc_s = 0.0
            acc_e = 0.0
            for j in range(n):
                acc_s += Minv[l - 1, i, j] * rs[j]
                acc_e += Minv[l, i, j] * re[j]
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
                    ds -= Minv[l - 1, i, j] * ts[j]
                    de -= Minv[l, i, j] * te[j]
                DAS[s, a, k, i] = ds
                DAE[s, a, k, i] = de
            LIN[s, a, k] = delta[k]


@kernel
def _worst(L, sl, hy, LIN, est):
    """The window's largest distance (any component) from ``est`` to a linearisation point."""
    sl, hy, LIN, est = borrowed(sl), borrowed(hy), borrowed(LIN), borrowed(est)
    p = est.shape[0]
    worst = 0.0
    for l in range(1, L + 1):
        for k in range(p):
            worst = max(worst, abs(est[k] - LIN[sl[l], hy[l], k]))
    return worst


@kernel
def rfit(rec, R, LINK, AMB, Q, V, TAU, M0, H0, F0, MK, HK, FK, AS, AE, DAS, DAE, LIN, ACC, ORG,
         UI, a, L, T, sigma, s_prior, steps, relin_tol, est, lazy=False, resume=False):
    """The fit of hypothesis a of record ``rec`` over its last L intervals in closed form
    (see the module docstring): (cost, n_nuisance, max |δ|, pending), the fitted δ into
    ``est``; a negative cost where the closed form cannot resolve the residual
    (``RESOLVE_TOL``). When an interval of the window is linearised more than ``relin_tol``
    (the observer's ``relinearize_tol``) from the fitted δ, the whole window is relinearised there and the fit made
    again, at most ``steps`` fits in all. UI: the records' impulse directions
    (:func:`impulse_directions` of their M0).

    With ``lazy`` the first fit is returned as it is, ``pending`` True when it would have
    been relinearised; ``resume`` then carries such a fit on (relinearised at ``est``, which
    must still hold its δ) as if it had not stopped: the caller decides whether a fit that
    does not explain the data as well as another by far is worth its relinearisation
    (``observer_nb._pairwise``)."""
    sl = np.empty(L + 2, np.int64)
    hy = np.empty(L + 2, np.int64)
    chain_slots(rec, R, LINK, a, L, sl, hy)
    c = _pick(rec, R, ORG, sl[L], hy[L], rec - L)
    p = est.shape[0]
    if c < 0:       # cannot happen for L ≤ the window; a cost nobody decides on
        for k in range(p):
            est[k] = 0.0
        return np.inf, 0, np.inf, False
    cost, nn, dmax = 0.0, 0, 0.0
    if not resume:
        cost, nn, dmax = _solve(rec, L, sl, hy, c, AMB, UI, ACC, ORG, sigma, s_prior, est)
        # (not resolved: the caller fits it exactly)
        if cost < 0.0 or steps <= 1 or _worst(L, sl, hy, LIN, est) <= relin_tol:
            return cost, nn, dmax, False
        if lazy:
            return cost, nn, dmax, True
    for it in range(1, steps):
        relinearize(sl, hy, L, est, M0, H0, F0, MK, HK, FK, TAU, AMB, AS, AE, DAS, DAE, LIN)
        reaccumulate(sl, hy, L, rec, Q, V, AS, AE, DAS, DAE, LIN, ACC, ORG, T)
        cost, nn, dmax = _solve(rec, L, sl, hy, c, AMB, UI, ACC, ORG, sigma, s_prior, est)
        if cost < 0.0 or it == steps - 1 or _worst(L, sl, hy, LIN, est) <= relin_tol:
            break
    return cost, nn, dmax, False
