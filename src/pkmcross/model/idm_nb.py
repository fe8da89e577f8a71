"""Compiled twin (numba) of :mod:`pkmcross.model.idm`: the degeneracy-free inverse dynamic
models (eqs. 12, 18, 24, 33, 35–52) and the model terms of one step, with the small dense
algebra of :mod:`pkmcross.core.linalg_nb`. Tests hold each kernel to the numpy path on
random, exactly singular and reference states.

The *diagnostics* ``dg`` layout: σ, σ_s, σ_p, σ_sp, 1/κ(A), 1/κ(J_d), criterion residual,
flags, branch code, then x_est (n), ẋ_est (n), u (n) — :func:`diag_size`.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import (floored_inverse, kernel, lu_factor, lu_solve, lu_solve_mat,
                                     matmul, matvec, pinv_from_svd, svd)
from pkmcross.model import mechanism_nb as mk

# ---- diagnostics layout ------------------------------------------------------------------
D_SIGMA, D_SIGMA_S, D_SIGMA_P, D_SIGMA_SP, D_IKA, D_IKJ, D_CRIT, D_FLAGS, D_BRANCH = range(9)
D_VEC = 9
BR_HOLD, BR_TYPE2, BR_LPJTS, BR_CLASSICAL, BR_PD, BR_LQR = 0, 1, 2, 3, 4, 5
FL_HELD, FL_ESTIMATE, FL_LIMIT = 1, 2, 4


@kernel
def diag_size(n):
    return D_VEC + 3 * n


# ---- helpers ------------------------------------------------------------------------------
@kernel
def sigma_blend(ik, eps):
    """(idm.sigma_blend) 1 above 2ε, 1/(κε) − 1 between, 0 below ε."""
    if ik >= 2 * eps:
        return 1.0
    if ik <= eps:
        return 0.0
    return ik / eps - 1.0


@kernel
def inv_cond_sv(s):
    return s[s.shape[0] - 1] / s[0] if s[0] > 0 else 0.0


@kernel
def solve_B(B, rhs_mat, rcond, out):
    """(idm.solve_B) B⁻¹ rhs_mat, with a floored inverse when B is exactly singular."""
    n = B.shape[0]
    LU = B.copy()
    piv = np.empty(n, np.int64)
    if lu_factor(LU, piv):
        for i in range(n):
            for j in range(rhs_mat.shape[1]):
                out[i, j] = rhs_mat[i, j]
        lu_solve_mat(LU, piv, out)
    else:
        U = np.empty((n, n))
        s = np.empty(n)
        V = np.empty((n, n))
        svd(B, U, s, V)
        Bi = np.empty((n, n))
        floored_inverse(U, s, V, rcond, Bi)
        matmul(Bi, rhs_mat, out)


@kernel
def _row_weight(s_rows0, extra, row_scale):
    """(idm._row_weight) 1 for "paper"; ‖rows‖₂/‖extra‖ for "matched"."""
    if row_scale == 0:
        return 1.0
    ne = 0.0
    for i in range(extra.shape[0]):
        ne += extra[i] * extra[i]
    ne = math.sqrt(ne)
    return s_rows0 / ne if ne > 0 else 1.0


@kernel
def _pinv(M, out):
    """numpy.linalg.pinv of M (m ≥ n): cut at max(m, n)·eps·s_max."""
    m, n = M.shape
    U = np.empty((m, n))
    s = np.empty(n)
    V = np.empty((n, n))
    svd(M, U, s, V)
    pinv_from_svd(U, s, V, max(m, n) * 2.220446049250313e-16 * s[0], out)


@kernel
def _pinv_rcond(M, rcond, out):
    """(idm._pinv_from_svd) pseudo-inverse keeping singular values > rcond·s_max."""
    m, n = M.shape
    U = np.empty((m, n))
    s = np.empty(n)
    V = np.empty((n, n))
    svd(M, U, s, V)
    pinv_from_svd(U, s, V, rcond * s[0], out)


@kernel
def evaluate(mid, p, n, nd, W, weighted, x, qa, qd, xd, qad, qdd, v_c):
    """(JointController._terms) the model's kinematics and dynamics at a state, in
    weighted platform coordinates (idm.weighted_terms) when ``weighted``."""
    A, B, Jx, Ja, Jd, b, d = mk.kin_new(mid, p, x, qa, qd, xd, qad, qdd)
    Ma, ca, Md, cd, Mx, cx = mk.dyn_new(mid, p, x, qa, qd, xd, qad, qdd, v_c)
    if weighted:
        for j in range(n):
            for i in range(n):
                A[i, j] /= W[j]
                Mx[i, j] /= W[i] * W[j]
            for i in range(nd):
                Jx[i, j] /= W[j]
            cx[j] /= W[j]
    return A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx


# ---- eq. (33) -----------------------------------------------------------------------------
@kernel
def platform_dynamics(n, nd, Jx, Ja, Jd, d, Md, cd, Mx, cx):
    """(mechanisms.base.platform_dynamics) M_ax, N_ax, c_ax of eq. (33), and the solves
    Jd⁻¹Jx, Jd⁻¹Ja, Jd⁻¹d they use."""
    DJx = Jx.copy()
    DJa = Ja.copy()
    Dd = d.copy()
    if nd > 0:
        LU = Jd.copy()
        piv = np.empty(nd, np.int64)
        lu_factor(LU, piv)
        lu_solve_mat(LU, piv, DJx)
        lu_solve_mat(LU, piv, DJa)
        lu_solve(LU, piv, Dd)
    M_ax = Mx.copy()
    N_ax = np.zeros((n, n))
    c_ax = cx.copy()
    for i in range(n):
        for j in range(n):
            acc_m = 0.0
            acc_n = 0.0
            for r in range(nd):           # G = (Jd⁻¹Jx)ᵀ: G[i, r] = DJx[r, i]
                mdd = 0.0                 # (Md_d Jd⁻¹Jx)[r, j]
                mdj = 0.0                 # (Md_a − Md_d Jd⁻¹Ja)[r, j]
                for k in range(nd):
                    mdd += Md[r, n + k] * DJx[k, j]
                    mdj -= Md[r, n + k] * DJa[k, j]
                mdj += Md[r, j]
                acc_m += DJx[r, i] * mdd
                acc_n += DJx[r, i] * mdj
            M_ax[i, j] += acc_m
            N_ax[i, j] = acc_n
        acc_c = 0.0
        for r in range(nd):
            t = cd[r]
            for k in range(nd):
                t += Md[r, n + k] * Dd[k]
            acc_c += DJx[r, i] * t
        c_ax[i] += acc_c
    return M_ax, N_ax, c_ax, DJx, DJa, Dd


# ---- eqs. (35)–(38) -----------------------------------------------------------------------
@kernel
def platform_acceleration_map(n, nd, A, B, b, Jx, Ja, Jd, d, Md, cd, Mx, cx, sigma,
                              row_scale, vn, sA0):
    """(idm.platform_acceleration_map) Φ, φ of eq. (38), with M_ax, N_ax, c_ax."""
    Phi = np.zeros((n, n))
    phi = np.zeros(n)
    M_ax, N_ax, c_ax, DJx, DJa, Dd = platform_dynamics(n, nd, Jx, Ja, Jd, d, Md, cd, Mx, cx)
    if sigma > 0.0:
        LU = A.copy()
        piv = np.empty(n, np.int64)
        lu_factor(LU, piv)
        AB = B.copy()
        lu_solve_mat(LU, piv, AB)
        Ab = b.copy()
        lu_solve(LU, piv, Ab)
        for i in range(n):
            phi[i] += sigma * Ab[i]
            for j in range(n):
                Phi[i, j] += sigma * AB[i, j]
    if sigma < 1.0:
        row = np.empty(n)
        rowN = np.empty(n)
        rowc = 0.0
        for j in range(n):
            a1 = 0.0
            a2 = 0.0
            for i in range(n):
                a1 += vn[i] * M_ax[i, j]
                a2 += vn[i] * N_ax[i, j]
            row[j] = a1
            rowN[j] = a2
            rowc += vn[j] * c_ax[j]
        w = _row_weight(sA0, row, row_scale)
        Ae = np.empty((n + 1, n))
        Be = np.empty((n + 1, n))
        be = np.empty(n + 1)
        for i in range(n):
            for j in range(n):
                Ae[i, j] = A[i, j]
                Be[i, j] = B[i, j]
            be[i] = b[i]
        for j in range(n):
            Ae[n, j] = w * row[j]
            Be[n, j] = w * rowN[j]
        be[n] = w * rowc
        Aep = np.empty((n, n + 1))
        _pinv(Ae, Aep)
        PB = np.empty((n, n))
        matmul(Aep, Be, PB)
        Pb = np.empty(n)
        matvec(Aep, be, Pb)
        for i in range(n):
            phi[i] += (1.0 - sigma) * Pb[i]
            for j in range(n):
                Phi[i, j] += (1.0 - sigma) * PB[i, j]
    return Phi, phi, DJx, DJa, Dd


# ---- eqs. (43)–(45), (49)–(52) ------------------------------------------------------------
@kernel
def joint_space_type2(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx, sigma, sigma_s,
                      rcond, row_scale, vn, sA0, M, h, Wm, w0):
    """(idm.joint_space_type2) M, h (and W, w0 of the unprojected wrench) of the type 2
    model. Returns (JT2t, pinv) for the overconstraint term."""
    Phi, phi, DJx, DJa, Dd = platform_acceleration_map(n, nd, A, B, b, Jx, Ja, Jd, d, Md, cd,
                                                       Mx, cx, sigma, row_scale, vn, sA0)
    # J_σ = [I; −(Jd⁻¹Jx Φ + Jd⁻¹Ja)], n_σ = [0; −(Jd⁻¹Jx φ − Jd⁻¹d)]
    Jsig = np.zeros((n + nd, n))
    nsig = np.zeros(n + nd)
    for i in range(n):
        Jsig[i, i] = 1.0
    for r in range(nd):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += DJx[r, k] * Phi[k, j]
            Jsig[n + r, j] = -(acc + DJa[r, j])
        acc = 0.0
        for k in range(n):
            acc += DJx[r, k] * phi[k]
        nsig[n + r] = -(acc - Dd[r])
    JT2 = np.empty((n, n))
    solve_B(B, A, 1e-12, JT2)
    JT2t = JT2.T.copy()
    # K = (Jxᵀ + JT2ᵀ Jaᵀ) Jd⁻ᵀ = [Jd⁻¹ (Jx + Ja JT2)]ᵀ
    K = np.zeros((n, nd))
    if nd > 0:
        T = Jx.copy()
        for r in range(nd):
            for j in range(n):
                acc = 0.0
                for k in range(n):
                    acc += Ja[r, k] * JT2[k, j]
                T[r, j] += acc
        LU = Jd.copy()
        piv = np.empty(nd, np.int64)
        lu_factor(LU, piv)
        lu_solve_mat(LU, piv, T)
        for i in range(n):
            for r in range(nd):
                K[i, r] = T[r, i]
    MaJ = np.empty((n, n))
    matmul(Ma, Jsig, MaJ)
    MdJ = np.empty((nd, n))
    matmul(Md, Jsig, MdJ)
    Man = np.empty(n)
    matvec(Ma, nsig, Man)
    Mdn = np.empty(nd)
    matvec(Md, nsig, Mdn)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += JT2t[i, k] * MaJ[k, j] + Mx[i, k] * Phi[k, j]
            for r in range(nd):
                acc -= K[i, r] * MdJ[r, j]
            Wm[i, j] = acc
        acc = 0.0
        for k in range(n):
            acc += JT2t[i, k] * (Man[k] + ca[k]) + Mx[i, k] * phi[k]
        acc -= cx[i]
        for r in range(nd):
            acc -= K[i, r] * (Mdn[r] + cd[r])
        w0[i] = acc
    # P = I − (1 − σ_s) v_n v_nᵀ; M = (J_T2ᵀ)⁺ P W, h = (J_T2ᵀ)⁺ P w0
    PW = np.empty((n, n))
    Pw = np.empty(n)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                pik = (1.0 if i == k else 0.0) - (1.0 - sigma_s) * vn[i] * vn[k]
                acc += pik * Wm[k, j]
            PW[i, j] = acc
        acc = 0.0
        for k in range(n):
            pik = (1.0 if i == k else 0.0) - (1.0 - sigma_s) * vn[i] * vn[k]
            acc += pik * w0[k]
        Pw[i] = acc
    pinv = np.empty((n, n))
    _pinv_rcond(JT2t, rcond, pinv)
    matmul(pinv, PW, M)
    matvec(pinv, Pw, h)
    return JT2t, pinv


# ---- eqs. (40)–(41) -----------------------------------------------------------------------
@kernel
def passive_acceleration_map(n, nd, A, B, b, Jx, Ja, Jd, d, Md, cd, sigma_p, row_scale,
                             vJ, sJ0):
    """(idm.passive_acceleration_map) Ψ, ψ of eq. (41), with A⁻¹B, A⁻¹b."""
    LU = A.copy()
    piv = np.empty(n, np.int64)
    lu_factor(LU, piv)
    AinvB = B.copy()
    lu_solve_mat(LU, piv, AinvB)
    Ainvb = b.copy()
    lu_solve(LU, piv, Ainvb)
    Jda = np.empty((nd, n))
    matmul(Jx, AinvB, Jda)
    nv = np.empty(nd)
    matvec(Jx, Ainvb, nv)
    for r in range(nd):
        nv[r] -= d[r]
        for j in range(n):
            Jda[r, j] += Ja[r, j]
    Psi = np.zeros((nd, n))
    psi = np.zeros(nd)
    if sigma_p > 0.0:
        LUd = Jd.copy()
        pivd = np.empty(nd, np.int64)
        lu_factor(LUd, pivd)
        T = Jda.copy()
        lu_solve_mat(LUd, pivd, T)
        t = nv.copy()
        lu_solve(LUd, pivd, t)
        for r in range(nd):
            psi[r] += sigma_p * t[r]
            for j in range(n):
                Psi[r, j] += sigma_p * T[r, j]
    if sigma_p < 1.0:
        # M_de = Md [−Jda⁻¹ Jd; I], c_de = cd + Md [−Jda⁻¹ n; 0]   (n_d = n_dof)
        LUa = Jda.copy()
        piva = np.empty(nd, np.int64)
        lu_factor(LUa, piva)
        X = Jd.copy()
        lu_solve_mat(LUa, piva, X)
        y = nv.copy()
        lu_solve(LUa, piva, y)
        M_de = np.empty((nd, nd))
        c_de = cd.copy()
        for r in range(nd):
            for j in range(nd):
                acc = Md[r, n + j]
                for k in range(n):
                    acc -= Md[r, k] * X[k, j]
                M_de[r, j] = acc
            acc = 0.0
            for k in range(n):
                acc -= Md[r, k] * y[k]
            c_de[r] += acc
        row = np.empty(nd)
        rowc = 0.0
        for j in range(nd):
            acc = 0.0
            for r in range(nd):
                acc += vJ[r] * M_de[r, j]
            row[j] = acc
            rowc += vJ[j] * c_de[j]
        w = _row_weight(sJ0, row, row_scale)
        Jde = np.empty((nd + 1, nd))
        Jdae = np.zeros((nd + 1, n))
        ne = np.empty(nd + 1)
        for r in range(nd):
            for j in range(nd):
                Jde[r, j] = Jd[r, j]
            for j in range(n):
                Jdae[r, j] = Jda[r, j]
            ne[r] = nv[r]
        for j in range(nd):
            Jde[nd, j] = w * row[j]
        ne[nd] = w * rowc
        Jp = np.empty((nd, nd + 1))
        _pinv(Jde, Jp)
        T2 = np.empty((nd, n))
        matmul(Jp, Jdae, T2)
        t2 = np.empty(nd)
        matvec(Jp, ne, t2)
        for r in range(nd):
            psi[r] += (1.0 - sigma_p) * t2[r]
            for j in range(n):
                Psi[r, j] += (1.0 - sigma_p) * T2[r, j]
    return Psi, psi, AinvB, Ainvb, Jda


@kernel
def _lpjts_common(n, nd, A, B, b, Jx, Ja, Jd, d, Md, cd, sigma_p, row_scale, vJ, sJ0):
    Psi, psi, AinvB, Ainvb, Jda = passive_acceleration_map(n, nd, A, B, b, Jx, Ja, Jd, d, Md,
                                                           cd, sigma_p, row_scale, vJ, sJ0)
    Jsp = np.zeros((n + nd, n))
    nsp = np.zeros(n + nd)
    for i in range(n):
        Jsp[i, i] = 1.0
    for r in range(nd):
        for j in range(n):
            Jsp[n + r, j] = -Psi[r, j]
        nsp[n + r] = -psi[r]
    return Jsp, nsp, AinvB, Ainvb, Jda


@kernel
def joint_space_lpjts_lambda(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx, sigma_p,
                             sigma_sp, rcond, row_scale, vJ, sJ0, M, h):
    """(idm.joint_space_lpjts_lambda) the eqs. (20)–(21) form with the projection on τ_d."""
    Jsp, nsp, AinvB, Ainvb, Jda = _lpjts_common(n, nd, A, B, b, Jx, Ja, Jd, d, Md, cd, sigma_p,
                                                row_scale, vJ, sJ0)
    JdT = Jd.T.copy()
    G = np.empty((nd, nd))
    _pinv_rcond(JdT, rcond, G)                      # (Jdᵀ)⁺
    GP = np.empty((nd, nd))
    for i in range(nd):
        for j in range(nd):
            acc = 0.0
            for k in range(nd):
                pkj = (1.0 if k == j else 0.0) - (1.0 - sigma_sp) * vJ[k] * vJ[j]
                acc += G[i, k] * pkj
            GP[i, j] = acc
    K = np.empty((n, nd))                           # Jdaᵀ G P
    for i in range(n):
        for j in range(nd):
            acc = 0.0
            for r in range(nd):
                acc += Jda[r, i] * GP[r, j]
            K[i, j] = acc
    MaJ = np.empty((n, n))
    matmul(Ma, Jsp, MaJ)
    MdJ = np.empty((nd, n))
    matmul(Md, Jsp, MdJ)
    MxAB = np.empty((n, n))
    matmul(Mx, AinvB, MxAB)
    Man = np.empty(n)
    matvec(Ma, nsp, Man)
    Mdn = np.empty(nd)
    matvec(Md, nsp, Mdn)
    Mxb = np.empty(n)
    matvec(Mx, Ainvb, Mxb)
    for i in range(n):
        for j in range(n):
            acc = MaJ[i, j]
            for k in range(n):
                acc += AinvB[k, i] * MxAB[k, j]
            for r in range(nd):
                acc -= K[i, r] * MdJ[r, j]
            M[i, j] = acc
        acc = Man[i] + ca[i]
        for k in range(n):
            acc += AinvB[k, i] * (Mxb[k] - cx[k])
        for r in range(nd):
            acc -= K[i, r] * (Mdn[r] + cd[r])
        h[i] = acc


@kernel
def joint_space_lpjts(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx, sigma_p, sigma_sp,
                      rcond, row_scale, vJ, sJ0, M, h):
    """(idm.joint_space_lpjts) the paper's eqs. (24), (46)–(48). Returns (Jpt, pinv)."""
    Jsp, nsp, AinvB, Ainvb, Jda = _lpjts_common(n, nd, A, B, b, Jx, Ja, Jd, d, Md, cd, sigma_p,
                                                row_scale, vJ, sJ0)
    LUa = Jda.copy()
    piva = np.empty(nd, np.int64)
    lu_factor(LUa, piva)
    Jp = Jd.copy()
    lu_solve_mat(LUa, piva, Jp)                     # Jda⁻¹ Jd
    Jpt = Jp.T.copy()
    MdJ = np.empty((nd, n))
    matmul(Md, Jsp, MdJ)
    MaJ = np.empty((n, n))
    matmul(Ma, Jsp, MaJ)
    MxAB = np.empty((n, n))
    matmul(Mx, AinvB, MxAB)
    inner = np.empty((n, n))                        # Ma Jsp + BᵀA⁻ᵀ Mx A⁻¹B
    for i in range(n):
        for j in range(n):
            acc = MaJ[i, j]
            for k in range(n):
                acc += AinvB[k, i] * MxAB[k, j]
            inner[i, j] = acc
    Man = np.empty(n)
    matvec(Ma, nsp, Man)
    Mdn = np.empty(nd)
    matvec(Md, nsp, Mdn)
    Mxb = np.empty(n)
    matvec(Mx, Ainvb, Mxb)
    inner0 = np.empty(n)
    for i in range(n):
        acc = Man[i] + ca[i]
        for k in range(n):
            acc += AinvB[k, i] * (Mxb[k] - cx[k])
        inner0[i] = acc
    Wp = np.empty((nd, n))
    wp0 = np.empty(nd)
    for r in range(nd):
        for j in range(n):
            acc = -MdJ[r, j]
            for k in range(n):
                acc += Jpt[r, k] * inner[k, j]
            Wp[r, j] = acc
        acc = -Mdn[r] - cd[r]
        for k in range(n):
            acc += Jpt[r, k] * inner0[k]
        wp0[r] = acc
    PW = np.empty((nd, n))
    Pw = np.empty(nd)
    for i in range(nd):
        for j in range(n):
            acc = 0.0
            for k in range(nd):
                pik = (1.0 if i == k else 0.0) - (1.0 - sigma_sp) * vJ[i] * vJ[k]
                acc += pik * Wp[k, j]
            PW[i, j] = acc
        acc = 0.0
        for k in range(nd):
            pik = (1.0 if i == k else 0.0) - (1.0 - sigma_sp) * vJ[i] * vJ[k]
            acc += pik * wp0[k]
        Pw[i] = acc
    pinv = np.empty((n, nd))
    _pinv_rcond(Jpt, rcond, pinv)
    matmul(pinv, PW, M)
    matvec(pinv, Pw, h)
    return Jpt, pinv


# ---- eq. (12) ---------------------------------------------------------------------------
@kernel
def joint_space_classical(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx, rcond, M, h):
    """(idm.joint_space_classical) the classical model with floored inverses of A, J_d."""
    U = np.empty((n, n))
    s = np.empty(n)
    V = np.empty((n, n))
    svd(A, U, s, V)
    Ainv = np.empty((n, n))
    floored_inverse(U, s, V, rcond, Ainv)
    Jdinv = np.empty((nd, nd))
    if nd > 0:
        Ud = np.empty((nd, nd))
        sd = np.empty(nd)
        Vd = np.empty((nd, nd))
        svd(Jd, Ud, sd, Vd)
        floored_inverse(Ud, sd, Vd, rcond, Jdinv)
    Phi = np.empty((n, n))
    matmul(Ainv, B, Phi)
    phi = np.empty(n)
    matvec(Ainv, b, phi)
    Jda = np.empty((nd, n))
    matmul(Jx, Phi, Jda)
    nv = np.empty(nd)
    matvec(Jx, phi, nv)
    for r in range(nd):
        nv[r] -= d[r]
        for j in range(n):
            Jda[r, j] += Ja[r, j]
    J = np.zeros((n + nd, n))
    nvv = np.zeros(n + nd)
    for i in range(n):
        J[i, i] = 1.0
    for r in range(nd):
        for j in range(n):
            acc = 0.0
            for k in range(nd):
                acc += Jdinv[r, k] * Jda[k, j]
            J[n + r, j] = -acc
        acc = 0.0
        for k in range(nd):
            acc += Jdinv[r, k] * nv[k]
        nvv[n + r] = -acc
    MaJ = np.empty((n, n))
    matmul(Ma, J, MaJ)
    MdJ = np.empty((nd, n))
    matmul(Md, J, MdJ)
    GMdJ = np.empty((nd, n))            # Jd⁻ᵀ Md J
    for r in range(nd):
        for j in range(n):
            acc = 0.0
            for k in range(nd):
                acc += Jdinv[k, r] * MdJ[k, j]
            GMdJ[r, j] = acc
    tau_a0 = np.empty(n)
    matvec(Ma, nvv, tau_a0)
    for i in range(n):
        tau_a0[i] += ca[i]
    tau_d0 = np.empty(nd)
    matvec(Md, nvv, tau_d0)
    for r in range(nd):
        tau_d0[r] += cd[r]
    Gtd = np.empty(nd)
    for r in range(nd):
        acc = 0.0
        for k in range(nd):
            acc += Jdinv[k, r] * tau_d0[k]
        Gtd[r] = acc
    # inner = −Mx Φ + Jxᵀ G Md J;  inner0 = w_x0 + Jxᵀ G τ_d0 with w_x0 = −Mx φ + cx
    inner = np.empty((n, n))
    inner0 = np.empty(n)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc -= Mx[i, k] * Phi[k, j]
            for r in range(nd):
                acc += Jx[r, i] * GMdJ[r, j]
            inner[i, j] = acc
        acc = cx[i]
        for k in range(n):
            acc -= Mx[i, k] * phi[k]
        for r in range(nd):
            acc += Jx[r, i] * Gtd[r]
        inner0[i] = acc
    big = 1.7976931348623157e308 / 1e10
    for i in range(n):
        for j in range(n):
            acc = MaJ[i, j]
            for r in range(nd):
                acc -= Ja[r, i] * GMdJ[r, j]
            for k in range(n):
                acc -= Phi[k, i] * inner[k, j]          # BᵀA⁻ᵀ = (A⁻¹B)ᵀ = Φᵀ
            M[i, j] = acc
        acc = tau_a0[i]
        for r in range(nd):
            acc -= Ja[r, i] * Gtd[r]
        for k in range(n):
            acc -= Phi[k, i] * inner0[k]
        h[i] = acc
    return big


# ---- one step ------------------------------------------------------------------------------
@kernel
def model_terms(mid, p, n, nd, W, weighted, form, row_scale, eps, eps_s, eps_p, eps_sp, rcond,
                x, qa, qd, xd, qad, qdd, M, h, Wm, w0, vn, dg):
    """(SingularityCTC.model_terms) M, h of the degeneracy-free model at a state, the
    wrench parts W, w0, v_n of the type 2 branch, and σ's, 1/κ's, branch into dg.
    Returns (pinv, JTt) of the branch for the overconstraint term."""
    A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx = evaluate(mid, p, n, nd, W, weighted, x, qa,
                                                             qd, xd, qad, qdd, 0.0)
    U = np.empty((n, n))
    sA = np.empty(n)
    VA = np.empty((n, n))
    svd(A, U, sA, VA)
    ikA = inv_cond_sv(sA)
    ikJ = 1.0
    vJ = np.zeros(nd)
    sJ0 = 0.0
    if nd > 0:
        Ud = np.empty((nd, nd))
        sd = np.empty(nd)
        Vd = np.empty((nd, nd))
        svd(Jd, Ud, sd, Vd)
        ikJ = inv_cond_sv(sd)
        sJ0 = sd[0]
        for i in range(nd):
            vJ[i] = Vd[i, nd - 1]
    for i in range(n):
        vn[i] = VA[i, n - 1]
    sig = sigma_blend(ikA, eps)
    sig_s = sigma_blend(ikA, eps_s)
    sig_p = sigma_blend(ikJ, eps_p)
    sig_sp = sigma_blend(ikJ, eps_sp)
    dg[D_SIGMA], dg[D_SIGMA_S], dg[D_SIGMA_P], dg[D_SIGMA_SP] = sig, sig_s, sig_p, sig_sp
    dg[D_IKA], dg[D_IKJ] = ikA, ikJ
    if sig_p < 1.0 and form == 0:
        joint_space_lpjts_lambda(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx, sig_p,
                                 sig_sp, rcond, row_scale, vJ, sJ0, M, h)
        dg[D_BRANCH] = BR_LPJTS
        eye = np.eye(n)
        return eye, eye
    if sig_p < 1.0:
        Jpt, pinv = joint_space_lpjts(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx,
                                      sig_p, sig_sp, rcond, row_scale, vJ, sJ0, M, h)
        dg[D_BRANCH] = BR_LPJTS
        return pinv, Jpt
    JT2t, pinv = joint_space_type2(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx, sig,
                                   sig_s, rcond, row_scale, vn, sA[0], M, h, Wm, w0)
    dg[D_BRANCH] = BR_TYPE2
    return pinv, JT2t


@kernel
def add_overconstraint(n, pinv, JTt, v, h):
    """h += (I − pinv·JTt) v (eqs. 19, 25)."""
    PJ = np.empty((n, n))
    matmul(pinv, JTt, PJ)
    for i in range(n):
        acc = v[i]
        for k in range(n):
            acc -= PJ[i, k] * v[k]
        h[i] += acc


@kernel
def criterion_residual(n, Wm, w0, vn, u):
    """|v_nᵀ w|/|w| with w = W u + w0 (SingularityCTC._torque)."""
    nw = 0.0
    vw = 0.0
    for i in range(n):
        wi = w0[i]
        for j in range(n):
            wi += Wm[i, j] * u[j]
        nw += wi * wi
        vw += vn[i] * wi
    nw = math.sqrt(nw)
    return abs(vw) / nw if nw > 0 else 0.0


