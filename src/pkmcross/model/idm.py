"""Inverse dynamic models in joint space, valid in and out of singularities.

Pure array functions of the kinematic and dynamic terms of a state (``Kinematics``,
``Dynamics``); no state, no I/O. Each returns ``(M, h)`` with ``τ = M q̈a + h``
(eq. 53), so that the computed-torque law is ``τ = M u + h`` (eq. 54).

Corrections to the printed equations (DESIGN.md, re-derived from eqs. 6–8 and 12):
the λ2 term of eq. (6) is ``J_aᵀ λ2``; eq. (41) blends ``σ_p J_d⁻¹J_da + (1−σ_p) J_d,e⁺ J_da,e``;
"J_T2ᵀ +" in (44)–(45) and "J_pᵀ +" in (47)–(48) are the pseudo-inverses applied to the
whole bracket; the J_d⁻ᵀ terms of (44)/(45) act on ``M_d J_σ`` and ``M_d n_σ + c_d``.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.model.mechanism import Dynamics, Kinematics, kernel_direction, platform_dynamics

__all__ = [
    "sigma_blend",
    "inv_cond_sv",
    "weighted_terms",
    "solve_B",
    "platform_acceleration_map",
    "passive_acceleration_map",
    "joint_space_type2",
    "joint_space_lpjts",
    "joint_space_lpjts_lambda",
    "joint_space_classical",
    "torque_type2",
    "torque_classical",
]


def sigma_blend(inv_kappa: float, eps: float) -> float:
    """Transition function of eqs. (39), (42), (52) as a function of 1/κ.

    1 if 1/κ > 2ε; (1 − κε)/(κε) = 1/(κε) − 1 if ε ≤ 1/κ ≤ 2ε; 0 if 1/κ < ε.
    Continuous, monotone, 1 far from the singularity and 0 near it.

    >>> sigma_blend(0.5, 0.1), round(sigma_blend(0.15, 0.1), 12), sigma_blend(0.05, 0.1)
    (1.0, 0.5, 0.0)
    """
    if inv_kappa >= 2 * eps:
        return 1.0
    if inv_kappa <= eps:
        return 0.0
    return float(inv_kappa / eps - 1.0)


def inv_cond_sv(e: np.ndarray) -> float:
    """1/κ from singular values sorted in decreasing order (0 when e_max = 0)."""
    return float(e[-1] / e[0]) if e[0] > 0 else 0.0


def weighted_terms(kin: Kinematics, dyn: Dynamics, W: np.ndarray):
    """Kinematic and dynamic terms in weighted platform coordinates x̂ = W x (W diagonal,
    metres per unit; :attr:`~pkmcross.model.Mechanism.x_weights`).

    ẋ = W⁻¹ x̂̇ gives Â = A W⁻¹, Ĵx = Jx W⁻¹, M̂x = W⁻¹ Mx W⁻¹, ĉx = W⁻¹ cx; b, d and every
    joint-space term are unchanged, and so is the joint torque any model of this module
    computes from them — only 1/κ(A) and the kernel directions, which the blends and
    projections use, depend on W.
    """
    Wi = 1.0 / np.asarray(W, float)
    return (Kinematics(A=kin.A * Wi, B=kin.B, Jx=kin.Jx * Wi, Ja=kin.Ja, Jd=kin.Jd, b=kin.b,
                       d=kin.d),
            Dynamics(Ma=dyn.Ma, ca=dyn.ca, Md=dyn.Md, cd=dyn.cd, Mx=dyn.Mx * np.outer(Wi, Wi),
                     cx=dyn.cx * Wi))


def solve_B(B: np.ndarray, rhs: np.ndarray, rcond: float = 1e-12) -> np.ndarray:
    """B⁻¹ rhs; at an exact type 1 singularity (B singular) the inverse with singular
    values floored at ``rcond``·e_max, so the result stays finite."""
    try:
        return np.linalg.solve(B, rhs)
    except np.linalg.LinAlgError:
        return _floored_inverse(B, rcond) @ rhs


def _pinv_from_svd(U, e, Vt, rcond):
    cut = rcond * e[0]
    inv = np.where(e > cut, 1.0 / np.where(e > cut, e, 1.0), 0.0)
    return (Vt.T * inv) @ U.T


def _row_weight(rows: np.ndarray, extra: np.ndarray, row_scale: str) -> float:
    """Weight of the criterion row appended to ``rows`` (eqs. 35, 40).

    ``"paper"``: 1, as printed — the row carries the units of an inertia and, in a
    least-squares solve, counts for as much as its magnitude says. ``"matched"``: the row
    is rescaled to the 2-norm of ``rows`` so it weighs as much as the kinematic equations."""
    if row_scale == "paper":
        return 1.0
    if row_scale == "matched":
        ne = np.linalg.norm(extra)
        return float(np.linalg.norm(rows, 2) / ne) if ne > 0 else 1.0
    raise InputError(f"row_scale must be 'paper' or 'matched', got {row_scale!r}")


def platform_acceleration_map(kin: Kinematics, dyn: Dynamics, n_dof: int, sigma: float,
                              row_scale: str = "paper", x_s=None):
    """(Φ, φ) with ẍ = −Φ q̈a − φ, the blend of eq. (38).

    Φ = σ A⁻¹B + (1−σ) A_e⁺B_e, φ = σ A⁻¹b + (1−σ) A_e⁺b_e, where (eq. 35)
    A_e = [A; ẋ_sᵀM_ax], B_e = [B; ẋ_sᵀN_ax], b_e = [b; ẋ_sᵀc_ax] (eq. 33 generalised:
    N_ax = 0 for massless legs, the paper's case). A⁻¹ is not formed when σ = 0, nor
    A_e⁺ when σ = 1. ``x_s``: ẋ_s when the caller already has A's SVD.
    """
    Phi = np.zeros((n_dof, n_dof))
    phi = np.zeros(n_dof)
    if sigma > 0.0:
        Phi += sigma * np.linalg.solve(kin.A, kin.B)
        phi += sigma * np.linalg.solve(kin.A, kin.b)
    if sigma < 1.0:
        M_ax, N_ax, c_ax = platform_dynamics(kin, dyn, n_dof)
        k = kernel_direction(kin.A) if x_s is None else x_s
        w = _row_weight(kin.A, k @ M_ax, row_scale)
        Ae = np.vstack([kin.A, w * (k @ M_ax)])
        Be = np.vstack([kin.B, w * (k @ N_ax)])
        be = np.concatenate([kin.b, [w * (k @ c_ax)]])
        Ae_pinv = np.linalg.pinv(Ae)
        Phi += (1.0 - sigma) * Ae_pinv @ Be
        phi += (1.0 - sigma) * Ae_pinv @ be
    return Phi, phi


def passive_acceleration_map(kin: Kinematics, dyn: Dynamics, n_dof: int, sigma_p: float,
                             row_scale: str = "paper"):
    """(Ψ, ψ) with q̈d = −Ψ q̈a − ψ, the blend of eq. (41) (A invertible).

    Ψ = σ_p J_d⁻¹J_da + (1−σ_p) J_d,e⁺ J_da,e, ψ = σ_p J_d⁻¹n + (1−σ_p) J_d,e⁺ n_e with
    eq. (40): J_d,e = [J_d; q̇_dsᵀ M_de], J_da,e = [J_da; 0], n_e = [n; q̇_dsᵀ c_de],
    M_de = M_d [−J_da⁻¹ J_d; I], c_de = c_d + M_d [−J_da⁻¹ n; 0]. Needs J_da square and
    invertible (n_d = n_dof). J_d⁻¹ is not formed when σ_p = 0.
    """
    Jda = kin.Jx @ np.linalg.solve(kin.A, kin.B) + kin.Ja
    n = kin.Jx @ np.linalg.solve(kin.A, kin.b) - kin.d
    n_d = kin.Jd.shape[0]
    Psi = np.zeros((n_d, n_dof))
    psi = np.zeros(n_d)
    if sigma_p > 0.0:
        Psi += sigma_p * np.linalg.solve(kin.Jd, Jda)
        psi += sigma_p * np.linalg.solve(kin.Jd, n)
    if sigma_p < 1.0:
        if n_d != n_dof:
            raise InputError(f"eq. (40) needs n_d = n_dof, got n_d={n_d}, n_dof={n_dof}")
        q_ds = kernel_direction(kin.Jd)
        M_de = dyn.Md @ np.vstack([-np.linalg.solve(Jda, kin.Jd), np.eye(n_d)])
        c_de = dyn.cd + dyn.Md @ np.concatenate([-np.linalg.solve(Jda, n), np.zeros(n_d)])
        w = _row_weight(kin.Jd, q_ds @ M_de, row_scale)
        Jde = np.vstack([kin.Jd, w * (q_ds @ M_de)])
        Jdae = np.vstack([Jda, np.zeros((1, n_dof))])
        ne = np.concatenate([n, [w * (q_ds @ c_de)]])
        Jde_pinv = np.linalg.pinv(Jde)
        Psi += (1.0 - sigma_p) * Jde_pinv @ Jdae
        psi += (1.0 - sigma_p) * Jde_pinv @ ne
    return Psi, psi


def joint_space_type2(kin: Kinematics, dyn: Dynamics, n_dof: int, sigma: float,
                      sigma_s: float, rcond: float = 1e-13, row_scale: str = "paper",
                      svd_A=None):
    """(M_T2, h_T2) of eqs. (43)–(45) with the wrench projection of eqs. (49)–(52).

    q̈ = J_σ q̈a + n_σ with J_σ = [I; −J_d⁻¹(J_x Φ + J_a)], n_σ = [0; −J_d⁻¹(J_x φ − d)],
    ẍ = −Φ q̈a − φ (eq. 38). Then w_T2 = W q̈a + w0 (eq. 17) with

        W  = J_T2ᵀ M_a J_σ + M_x Φ − K M_d J_σ
        w0 = J_T2ᵀ (M_a n_σ + c_a) + M_x φ − c_x − K (M_d n_σ + c_d)

    where J_T2 = B⁻¹A and K = (J_xᵀ + J_T2ᵀ J_aᵀ) J_d⁻ᵀ. The projection replaces w_T2 by
    P w_T2 with P = I − (1 − σ_s) v_n v_nᵀ, v_n the last right singular vector of A
    (eq. 51: the last component of Vᵀw_T2 multiplied by σ_s). Finally (eq. 18)
    M = (J_T2ᵀ)⁺ P W, h = (J_T2ᵀ)⁺ P w0.

    ``svd_A``: (U, e, Vt) of A when the caller already computed it (the step does).
    Returns ``(M, h, info)`` with info = dict(JT2t_pinv, P, w_T2 parts) for diagnostics.
    """
    _, _, VtA = np.linalg.svd(kin.A) if svd_A is None else svd_A
    vn = VtA[-1]
    Phi, phi = platform_acceleration_map(kin, dyn, n_dof, sigma, row_scale, x_s=vn)
    n_d = kin.Jd.shape[0]
    Jd_inv_Jx = np.linalg.solve(kin.Jd, kin.Jx)
    Jsig = np.vstack([np.eye(n_dof), -(Jd_inv_Jx @ Phi + np.linalg.solve(kin.Jd, kin.Ja))])
    nsig = np.concatenate([np.zeros(n_dof), -(Jd_inv_Jx @ phi - np.linalg.solve(kin.Jd, kin.d))])
    JT2 = solve_B(kin.B, kin.A)
    JT2t = JT2.T
    K = (kin.Jx.T + JT2t @ kin.Ja.T) @ np.linalg.inv(kin.Jd).T if n_d else np.zeros((n_dof, 0))
    W = JT2t @ dyn.Ma @ Jsig + dyn.Mx @ Phi - K @ dyn.Md @ Jsig
    w0 = JT2t @ (dyn.Ma @ nsig + dyn.ca) + dyn.Mx @ phi - dyn.cx - K @ (dyn.Md @ nsig + dyn.cd)
    P = np.eye(n_dof) - (1.0 - sigma_s) * np.outer(vn, vn)
    U, e, Vt = np.linalg.svd(JT2t)
    pinv = _pinv_from_svd(U, e, Vt, rcond)
    return pinv @ P @ W, pinv @ P @ w0, {"JT2t": JT2t, "JT2t_pinv": pinv, "P": P, "W": W,
                                         "w0": w0, "vn": vn}


def joint_space_lpjts(kin: Kinematics, dyn: Dynamics, n_dof: int, sigma_p: float,
                      sigma_sp: float, rcond: float = 1e-13, row_scale: str = "paper"):
    """(M_p, h_p) of eqs. (46)–(48), with the LPJTS counterpart of the projection.

    q̈ = J_σp q̈a + n_σp, J_σp = [I; −Ψ], n_σp = [0; −ψ] (eq. 41); ẍ = −A⁻¹(B q̈a + b).
    w_p = W_p q̈a + w_p0 (eq. 23) with J_p = J_da⁻¹ J_d and

        W_p  = −M_d J_σp + J_pᵀ (M_a J_σp + Bᵀ A⁻ᵀ M_x A⁻¹ B)
        w_p0 = −M_d n_σp − c_d + J_pᵀ (M_a n_σp + c_a + Bᵀ A⁻ᵀ (M_x A⁻¹ b − c_x))

    Projection: P_p = I − (1 − σ_sp) q̇_ds q̇_dsᵀ (q̇_ds ∈ ker J_d, the last right singular
    vector of J_d, as Vᵀ in eq. 51 for J_pᵀ = J_dᵀ J_da⁻ᵀ). Then (eq. 24)
    M = (J_pᵀ)⁺ P_p W_p, h = (J_pᵀ)⁺ P_p w_p0.
    """
    Psi, psi = passive_acceleration_map(kin, dyn, n_dof, sigma_p, row_scale)
    n_d = kin.Jd.shape[0]
    Jsp = np.vstack([np.eye(n_dof), -Psi])
    nsp = np.concatenate([np.zeros(n_dof), -psi])
    Jda = kin.Jx @ np.linalg.solve(kin.A, kin.B) + kin.Ja
    Jp = np.linalg.solve(Jda, kin.Jd)
    Jpt = Jp.T
    AinvB = np.linalg.solve(kin.A, kin.B)
    Ainvb = np.linalg.solve(kin.A, kin.b)
    BtAinvT = AinvB.T                                     # Bᵀ A⁻ᵀ = (A⁻¹B)ᵀ
    Wp = -dyn.Md @ Jsp + Jpt @ (dyn.Ma @ Jsp + BtAinvT @ dyn.Mx @ AinvB)
    wp0 = (-dyn.Md @ nsp - dyn.cd
           + Jpt @ (dyn.Ma @ nsp + dyn.ca + BtAinvT @ (dyn.Mx @ Ainvb - dyn.cx)))
    _, _, VtJ = np.linalg.svd(kin.Jd)
    vn = VtJ[-1]
    P = np.eye(n_d) - (1.0 - sigma_sp) * np.outer(vn, vn)
    U, e, Vt = np.linalg.svd(Jpt)
    pinv = _pinv_from_svd(U, e, Vt, rcond)
    return pinv @ P @ Wp, pinv @ P @ wp0, {"Jpt": Jpt, "Jpt_pinv": pinv, "P": P}


def joint_space_lpjts_lambda(kin: Kinematics, dyn: Dynamics, n_dof: int, sigma_p: float,
                             sigma_sp: float, rcond: float = 1e-13, row_scale: str = "paper"):
    """(M, h) of the LPJTS model in the form of eqs. (20)–(21), projection on τ_d.

    τ = τ_a − Bᵀ A⁻ᵀ w_x − J_daᵀ λ2,  λ2 = (J_dᵀ)⁺ P_d τ_d,  P_d = I − (1 − σ_sp) q̇_ds q̇_dsᵀ,

    with q̈ from eq. (41). Same solution set as eq. (24) where the criterion holds, but a
    different choice of the overconstraint at the singularity: eq. (24) takes the τ of least
    norm (the actuators may push against the stretched leg), this form the λ2 of least
    norm (no internal force along the leg). Its projection only rescales the passive effort
    along ker J_d — the criterion residual — instead of the weak direction of J_pᵀ, which
    also carries actuator torque; near an LPJTS singularity that keeps the model error of
    the σ_sp zone as small as the residual itself.
    """
    Psi, psi = passive_acceleration_map(kin, dyn, n_dof, sigma_p, row_scale)
    n_d = kin.Jd.shape[0]
    Jsp = np.vstack([np.eye(n_dof), -Psi])
    nsp = np.concatenate([np.zeros(n_dof), -psi])
    AinvB = np.linalg.solve(kin.A, kin.B)
    Ainvb = np.linalg.solve(kin.A, kin.b)
    Jda = kin.Jx @ AinvB + kin.Ja
    U, e, Vt = np.linalg.svd(kin.Jd.T)
    G = _pinv_from_svd(U, e, Vt, rcond)                   # (J_dᵀ)⁺
    _, _, VtJ = np.linalg.svd(kin.Jd)
    vn = VtJ[-1]
    P = np.eye(n_d) - (1.0 - sigma_sp) * np.outer(vn, vn)
    K = Jda.T @ G @ P
    BtAinvT = AinvB.T
    M = dyn.Ma @ Jsp + BtAinvT @ dyn.Mx @ AinvB - K @ dyn.Md @ Jsp
    h = (dyn.Ma @ nsp + dyn.ca + BtAinvT @ (dyn.Mx @ Ainvb - dyn.cx)
         - K @ (dyn.Md @ nsp + dyn.cd))
    return M, h, {"P": P}


def _floored_inverse(M, rcond):
    """M⁻¹ with singular values floored at rcond·e_max: huge but finite at a singularity."""
    U, e, Vt = np.linalg.svd(M)
    e = np.maximum(e, rcond * e[0]) if e[0] > 0 else np.full_like(e, rcond)
    return (Vt.T / e) @ U.T


def joint_space_classical(kin: Kinematics, dyn: Dynamics, n_dof: int, rcond: float = 1e-12):
    """(M, h) of the classical model, eq. (12), with eqs. (29)–(30): the baseline that
    degenerates at type 2 (A) and LPJTS (J_d) singularities.

    τ = τ_a − J_aᵀ J_d⁻ᵀ τ_d − Bᵀ A⁻ᵀ (w_x + J_xᵀ J_d⁻ᵀ τ_d). A⁻¹ and J_d⁻¹ are computed with
    singular values floored at ``rcond``·e_max, so the torque is huge but finite on a
    singularity — which is what this baseline is there to show.
    """
    Ainv = _floored_inverse(kin.A, rcond)
    Jdinv = _floored_inverse(kin.Jd, rcond) if kin.Jd.size else kin.Jd
    Phi, phi = Ainv @ kin.B, Ainv @ kin.b                      # eq. (29)
    Jda = kin.Jx @ Phi + kin.Ja
    n = kin.Jx @ phi - kin.d
    J = np.vstack([np.eye(n_dof), -Jdinv @ Jda])                # eq. (30)
    nv = np.concatenate([np.zeros(n_dof), -Jdinv @ n])
    Ma_J, Md_J = dyn.Ma @ J, dyn.Md @ J
    # τ_a = Ma_J q̈a + ..., τ_d = Md_J q̈a + ..., w_x = −Mx Φ q̈a + ...
    G = Jdinv.T                                                 # J_d⁻ᵀ
    BtAt = (Ainv @ kin.B).T                                     # Bᵀ A⁻ᵀ
    M = Ma_J - kin.Ja.T @ G @ Md_J - BtAt @ (-dyn.Mx @ Phi + kin.Jx.T @ G @ Md_J)
    tau_a0 = dyn.Ma @ nv + dyn.ca
    tau_d0 = dyn.Md @ nv + dyn.cd
    w_x0 = -dyn.Mx @ phi + dyn.cx
    h = tau_a0 - kin.Ja.T @ G @ tau_d0 - BtAt @ (w_x0 + kin.Jx.T @ G @ tau_d0)
    return M, h


def torque_type2(kin: Kinematics, dyn: Dynamics, n_dof: int, qa_ddot, x_ddot, qd_ddot,
                 v=None, rcond: float = 1e-13):
    """Eq. (18)/(19) from given accelerations: τ = (J_T2ᵀ)⁺ w_T2 + (I − (J_T2ᵀ)⁺J_T2ᵀ) v.

    w_T2 = J_T2ᵀ τ_a − w_x − (J_xᵀ + J_T2ᵀ J_aᵀ) J_d⁻ᵀ τ_d (eq. 17, corrected).
    """
    qdd = np.concatenate([qa_ddot, qd_ddot])
    tau_a = dyn.Ma @ qdd + dyn.ca
    tau_d = dyn.Md @ qdd + dyn.cd
    w_x = dyn.Mx @ x_ddot + dyn.cx
    JT2t = solve_B(kin.B, kin.A).T
    w = JT2t @ tau_a - w_x - (kin.Jx.T + JT2t @ kin.Ja.T) @ np.linalg.solve(kin.Jd.T, tau_d)
    U, e, Vt = np.linalg.svd(JT2t)
    pinv = _pinv_from_svd(U, e, Vt, rcond)
    tau = pinv @ w
    if v is not None:
        tau = tau + (np.eye(n_dof) - pinv @ JT2t) @ np.asarray(v, float)
    return tau


def torque_classical(kin: Kinematics, dyn: Dynamics, qa_ddot, x_ddot, qd_ddot):
    """Eq. (12) from given accelerations (A and J_d invertible)."""
    qdd = np.concatenate([qa_ddot, qd_ddot])
    tau_a = dyn.Ma @ qdd + dyn.ca
    tau_d = dyn.Md @ qdd + dyn.cd
    w_x = dyn.Mx @ x_ddot + dyn.cx
    lam2 = np.linalg.solve(kin.Jd.T, tau_d)
    w_d = w_x + kin.Jx.T @ lam2
    return tau_a - kin.Ja.T @ lam2 - kin.B.T @ np.linalg.solve(kin.A.T, w_d)
