"""Compiled twins (numba) of the inverse dynamic models of :mod:`pkmcross.control.idm`, of
the DGM estimator and of one control step of each controller.

Every kernel mirrors the numpy function named in its docstring, operation for operation
where the numpy path allows it, with the small dense algebra of
:mod:`pkmcross.mechanisms.kernels.linalg`; tests hold each to the numpy path on random,
exactly singular and reference states.

Layouts (flat float arrays):

* a *sample* ``des`` of the reference: x (n), ẋ (n), qa (n), q̇a (n), q̈a (n), qd (n_d),
  q̇d (n_d) — :func:`sample_size`;
* the *diagnostics* ``dg``: σ, σ_s, σ_p, σ_sp, 1/κ(A), 1/κ(J_d), criterion residual,
  flags, branch code, then x_est (n), ẋ_est (n), u (n) — :func:`diag_size`;
* the controller configuration: integers ``I`` and floats ``F`` built by
  :mod:`pkmcross.control.compiled` (offsets named by the ``I_*``/``F_*`` constants).
"""

from __future__ import annotations

import math

import numpy as np

from ..mechanisms import kernels as mk
from ..mechanisms.kernels.linalg import (floored_inverse, kernel, lu_factor, lu_solve,
                                         lu_solve_mat, matmul, matvec, pinv_from_svd, svd)

# ---- diagnostics layout ------------------------------------------------------------------
D_SIGMA, D_SIGMA_S, D_SIGMA_P, D_SIGMA_SP, D_IKA, D_IKJ, D_CRIT, D_FLAGS, D_BRANCH = range(9)
D_VEC = 9
BR_HOLD, BR_TYPE2, BR_LPJTS, BR_CLASSICAL, BR_PD, BR_LQR = 0, 1, 2, 3, 4, 5
FL_HELD, FL_ESTIMATE, FL_LIMIT = 1, 2, 4

# ---- integer configuration I --------------------------------------------------------------
(I_KIND, I_MID, I_N, I_ND, I_EST, I_FORM, I_ROWSCALE, I_HAS_V, I_HAS_LIM, I_WEIGHTED,
 I_OFF_MP, I_NP, I_OFF_KP, I_OFF_KD, I_OFF_V, I_OFF_LIM, I_OFF_W, I_OFF_EST, I_SIZE) = range(19)
KIND_SINGULAR, KIND_CLASSICAL, KIND_PD, KIND_LQR = 0, 1, 2, 3
# ---- scalar floats at the start of F -------------------------------------------------------
F_EPS, F_EPS_S, F_EPS_P, F_EPS_SP, F_RCOND, F_RCOND_CLASSIC, F_EST_EPS, F_SCALARS = range(8)


@kernel
def sample_size(n, nd):
    return 5 * n + 2 * nd


@kernel
def diag_size(n):
    return D_VEC + 3 * n


@kernel
def lqr_width(n):
    """Columns of an LQR row: ū (n), K_c (n × 2n, row-major), z_c (2n), 1/κ(A) at t_k."""
    return 2 * n * n + 3 * n + 1


@kernel
def est_size(n, nd):
    """DGM estimator state: initialised flag, t, x (n), ẋ (n), qd (n_d), q̇d (n_d)."""
    return 2 + 2 * n + 2 * nd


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


# ---- estimator (estimators.DGMEstimator) ------------------------------------------------
@kernel
def dgm_estimate(mid, p, n, nd, W, eps, t, qa_meas, qad, des, est, x, q, qd, xd, qdd):
    """(DGMEstimator.estimate) platform and passive state from the encoders; ``est`` holds
    the previous estimate and is updated. Returns the estimator flag (0 or 1)."""
    if est[0] == 0.0:
        pred = des[0:n].copy()
        xd_prior = np.zeros(n)
    else:
        dt = t - est[1]
        pred = np.empty(n)
        for i in range(n):
            pred[i] = est[2 + i] + est[2 + n + i] * dt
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
    est[0] = 1.0
    est[1] = t
    for i in range(n):
        est[2 + i] = x[i]
        est[2 + n + i] = xd[i]
    for i in range(nd):
        est[2 + 2 * n + i] = qd[i]
        est[2 + 2 * n + nd + i] = qdd[i]
    return flag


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


@kernel
def control_step(I, F, t, qa, qad, des, tabrow, use_tab, tau, dg, mh_out):
    """One step of the configured controller at time t with readings qa, q̇a and the
    reference sample ``des``; ``tabrow`` holds the tabulated model terms of this sample
    when ``use_tab`` (desired estimator). Writes τ and the diagnostics; returns 0, 1 when
    the input is not finite (nothing computed: the caller holds or raises), 2 when τ is
    not finite. With a non-empty ``mh_out`` (:func:`tab_width` values) the singular
    controller also writes its model terms there (tabulation along a reference)."""
    n = I[I_N]
    nd = I[I_ND]
    if not math.isfinite(t):
        return 1
    for i in range(n):
        if not (math.isfinite(qa[i]) and math.isfinite(qad[i])):
            return 1
    for i in range(dg.shape[0]):
        dg[i] = 0.0
    dg[D_SIGMA] = dg[D_SIGMA_S] = dg[D_SIGMA_P] = dg[D_SIGMA_SP] = 1.0
    dg[D_IKA] = dg[D_IKJ] = 1.0
    kind = I[I_KIND]
    if kind == KIND_LQR:
        return lqr_step(I, F, n, qa, qad, des, tabrow, use_tab, tau, dg)
    mid = I[I_MID]
    p = F[I[I_OFF_MP]:I[I_OFF_MP] + I[I_NP]]
    Kp = F[I[I_OFF_KP]:I[I_OFF_KP] + n * n].reshape((n, n))
    Kd = F[I[I_OFF_KD]:I[I_OFF_KD] + n * n].reshape((n, n))
    W = F[I[I_OFF_W]:I[I_OFF_W] + n]
    # desired sample: x, ẋ, qa, q̇a, q̈a, qd, q̇d
    u = np.empty(n)
    e_q = np.empty(n)
    e_v = np.empty(n)
    for i in range(n):
        e_q[i] = des[2 * n + i] - qa[i]
        e_v[i] = des[3 * n + i] - qad[i]
    for i in range(n):
        acc = des[4 * n + i]
        for j in range(n):
            acc += Kd[i, j] * e_v[j] + Kp[i, j] * e_q[j]
        u[i] = acc
    if kind == KIND_PD:
        ca = np.empty(n)
        Ma = np.empty((n, n + nd))
        Md = np.empty((nd, n + nd))
        cd = np.empty(nd)
        Mx = np.empty((n, n))
        cx = np.empty(n)
        mk.dyn(mid, p, des[0:n], des[2 * n:3 * n], des[5 * n:5 * n + nd], des[n:2 * n],
               des[3 * n:4 * n], des[5 * n + nd:5 * n + 2 * nd], 0.0, Ma, ca, Md, cd, Mx, cx)
        for i in range(n):
            acc = ca[i]
            for j in range(n):
                acc += Kp[i, j] * e_q[j] + Kd[i, j] * e_v[j]
            tau[i] = acc
            dg[D_VEC + i] = des[i]
            dg[D_VEC + n + i] = des[n + i]
            dg[D_VEC + 2 * n + i] = 0.0
        dg[D_BRANCH] = BR_PD
    else:
        x = np.empty(n)
        q = np.empty(n)
        qd = np.empty(nd)
        xd = np.empty(n)
        qdd = np.empty(nd)
        if I[I_EST] == 1:
            est = F[I[I_OFF_EST]:I[I_OFF_EST] + est_size(n, nd)]
            if dgm_estimate(mid, p, n, nd, W, F[F_EST_EPS], t, qa, qad, des, est, x, q, qd, xd,
                            qdd):
                dg[D_FLAGS] = FL_ESTIMATE
        else:
            for i in range(n):
                x[i] = des[i]
                xd[i] = des[n + i]
                q[i] = des[2 * n + i]
            for i in range(nd):
                qd[i] = des[5 * n + i]
                qdd[i] = des[5 * n + nd + i]
        M = np.empty((n, n))
        h = np.empty(n)
        if kind == KIND_CLASSICAL:
            A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx = evaluate(
                mid, p, n, nd, W, I[I_WEIGHTED], x, q, qd, xd, qad if I[I_EST] == 1 else des[3 * n:4 * n],
                qdd, 0.0)
            big = joint_space_classical(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx,
                                        F[F_RCOND_CLASSIC], M, h)
            U = np.empty((n, n))
            s = np.empty(n)
            V = np.empty((n, n))
            svd(A, U, s, V)
            dg[D_IKA] = inv_cond_sv(s)
            if nd > 0:
                Ud = np.empty((nd, nd))
                sd = np.empty(nd)
                Vd = np.empty((nd, nd))
                svd(Jd, Ud, sd, Vd)
                dg[D_IKJ] = inv_cond_sv(sd)
            dg[D_BRANCH] = BR_CLASSICAL
            for i in range(n):
                acc = h[i]
                for j in range(n):
                    acc += M[i, j] * u[j]
                tau[i] = min(big, max(-big, acc))
        else:
            if use_tab:
                # row: M (n²), h (n), W (n²), w0 (n), vn (n), σ, σ_s, σ_p, σ_sp, 1/κA, 1/κJ, branch
                o = 0
                for i in range(n):
                    for j in range(n):
                        M[i, j] = tabrow[o]
                        o += 1
                for i in range(n):
                    h[i] = tabrow[o]
                    o += 1
                Wm = tabrow[o:o + n * n].reshape((n, n))
                o += n * n
                w0 = tabrow[o:o + n]
                o += n
                vn = tabrow[o:o + n]
                o += n
                for k in range(7):
                    dg[k if k < 6 else D_BRANCH] = tabrow[o + k]
            else:
                Wm = np.zeros((n, n))
                w0 = np.zeros(n)
                vn = np.zeros(n)
                qa_dot_model = qad if I[I_EST] == 1 else des[3 * n:4 * n]
                pinv, JTt = model_terms(mid, p, n, nd, W, I[I_WEIGHTED], I[I_FORM],
                                        I[I_ROWSCALE], F[F_EPS], F[F_EPS_S], F[F_EPS_P],
                                        F[F_EPS_SP], F[F_RCOND], x, q, qd, xd, qa_dot_model, qdd,
                                        M, h, Wm, w0, vn, dg)
                if I[I_HAS_V]:
                    add_overconstraint(n, pinv, JTt, F[I[I_OFF_V]:I[I_OFF_V] + n], h)
            for i in range(n):
                acc = h[i]
                for j in range(n):
                    acc += M[i, j] * u[j]
                tau[i] = acc
            if dg[D_BRANCH] == BR_TYPE2:
                dg[D_CRIT] = criterion_residual(n, Wm, w0, vn, u)
            if mh_out.shape[0] > 0:
                write_terms(n, M, h, Wm, w0, vn, dg, mh_out)
        for i in range(n):
            dg[D_VEC + i] = x[i]
            dg[D_VEC + n + i] = xd[i]
            dg[D_VEC + 2 * n + i] = u[i]
    for i in range(n):
        if not math.isfinite(tau[i]):
            return 2
    clip_torque(I, F, n, tau, dg)
    return 0


@kernel
def clip_torque(I, F, n, tau, dg):
    """Saturate τ at the torque limit (when configured), flagging it."""
    if I[I_HAS_LIM]:
        lim = F[I[I_OFF_LIM]:I[I_OFF_LIM] + n]
        clipped = False
        for i in range(n):
            if tau[i] > lim[i]:
                tau[i] = lim[i]
                clipped = True
            elif tau[i] < -lim[i]:
                tau[i] = -lim[i]
                clipped = True
        if clipped:
            dg[D_FLAGS] = dg[D_FLAGS] + FL_LIMIT


@kernel
def lqr_step(I, F, n, qa, qad, des, row, use_tab, tau, dg):
    """The LQR's online law with the ``desired`` estimator, τ = ū_k − K_c,k ((qa, q̇a) − z_c,k)
    (:meth:`pkmcross.control.lqr.SingularityLQR.actuated_law`), from the row of sample k
    (:func:`lqr_width`). Returns 2 without a row (the tables are on a fixed grid)."""
    if not use_tab:
        return 2
    r = 2 * n
    ko = n
    zo = n + n * r
    for i in range(n):
        acc = row[i]
        for j in range(n):
            acc -= row[ko + i * r + j] * (qa[j] - row[zo + j])
            acc -= row[ko + i * r + n + j] * (qad[j] - row[zo + n + j])
        tau[i] = acc
        dg[D_VEC + i] = des[i]
        dg[D_VEC + n + i] = des[n + i]
        dg[D_VEC + 2 * n + i] = acc - row[i]
    dg[D_IKA] = row[zo + r]
    dg[D_BRANCH] = BR_LQR
    for i in range(n):
        if not math.isfinite(tau[i]):
            return 2
    clip_torque(I, F, n, tau, dg)
    return 0


@kernel
def write_terms(n, M, h, Wm, w0, vn, dg, row):
    """A tabulated row: M (n²), h (n), W (n²), w0 (n), v_n (n), σ, σ_s, σ_p, σ_sp, 1/κA,
    1/κJ, branch — what :func:`control_step` reads back with ``use_tab``."""
    o = 0
    for i in range(n):
        for j in range(n):
            row[o] = M[i, j]
            o += 1
    for i in range(n):
        row[o] = h[i]
        o += 1
    for i in range(n):
        for j in range(n):
            row[o] = Wm[i, j]
            o += 1
    for i in range(n):
        row[o] = w0[i]
        o += 1
    for i in range(n):
        row[o] = vn[i]
        o += 1
    for k in range(6):
        row[o + k] = dg[k]
    row[o + 6] = dg[D_BRANCH]


@kernel
def tabulate_terms(I, F, t, full, w):
    """Fill the model-term columns (``full[:, w:]``, :func:`tab_width`) of the reference
    rows ``full[:, :w]`` at instants ``t``, with the controller at zero tracking error (its
    terms depend on time only with the ``desired`` estimator). Returns the index of the
    first row whose model is not finite, or -1."""
    n = I[I_N]
    tau = np.empty(n)
    dg = np.zeros(diag_size(n))
    empty = np.zeros(0)
    for k in range(full.shape[0]):
        des = full[k, :w]
        qa = des[2 * n:3 * n].copy()
        qad = des[3 * n:4 * n].copy()
        # np.bool_: a literal False would compile a second specialization of control_step
        # (numba types constants as literals): 19 s more of a first run (issue 20)
        if control_step(I, F, t[k], qa, qad, des, empty, np.bool_(False), tau, dg,
                        full[k, w:]) != 0:
            return k
    return -1


@kernel
def tab_width(n):
    """Columns of a tabulated row (see :func:`tabulate_terms`)."""
    return 2 * n * n + 3 * n + 7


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
