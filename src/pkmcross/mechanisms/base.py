"""Mechanism interface in the paper's formulation (eqs. 1–11, 26–28, 33).

A mechanism has ``n_dof`` actuated joints ``qa``, ``n_d`` passive joints ``qd``
and ``n_dof`` platform coordinates ``x``, tied by the loop-closure equations
``h(x, qa) = 0`` and ``h_a(x, qa, qd) = 0``. Their time derivatives give

* eq. (1)  ``A ẋ + B q̇a = 0``
* eq. (2)  ``Jx ẋ − Ja q̇a − Jd q̇d = 0``
* eq. (26) ``A ẍ + B q̈a + b = 0``
* eq. (27) ``Jx ẍ − Ja q̈a − Jd q̈d + d = 0``

and the Lagrangian gives eqs. (9)–(11): ``τ_a = Ma q̈ + ca``, ``τ_d = Md q̈ + cd``,
``w_x = Mx ẍ + cx`` with ``q̈ = [q̈a; q̈d]``.

A concrete mechanism implements :meth:`Mechanism.kinematics` and
:meth:`Mechanism.dynamics` (plus its geometric models); everything else the
controller needs is derived here, with no mechanism special case, so a
mechanism with an LPJTS singularity uses the same code as the five-bar.

Math only: no I/O, no plotting. Arrays are SI (m, rad, kg, N, N·m).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

__all__ = [
    "State",
    "Kinematics",
    "Dynamics",
    "Mechanism",
    "check_finite",
    "kernel_direction",
    "cond2",
    "Jda",
    "n_vector",
    "platform_dynamics",
    "criterion_residual_type2",
    "criterion_residual_lpjts",
]


def check_finite(name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """Return ``value`` as a float array, raising ``ValueError`` if it holds NaN/Inf
    or (when ``shape`` is given) has another shape. The message names the value."""
    arr = np.asarray(value, dtype=float)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {arr.shape} ({value!r})")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


@dataclass(frozen=True)
class State:
    """A configuration and its velocities.

    Attributes
    ----------
    qa : (n_dof,) array, rad — actuated joints.
    qd : (n_d,) array, rad — passive joints with dynamics.
    x : (n_dof,) array, m — platform coordinates.
    qa_dot, qd_dot, x_dot : the matching velocities (rad/s, m/s).
    """

    qa: np.ndarray
    qd: np.ndarray
    x: np.ndarray
    qa_dot: np.ndarray
    qd_dot: np.ndarray
    x_dot: np.ndarray


@dataclass(frozen=True)
class Kinematics:
    """Kinematic matrices at a state: eqs. (1), (2), (26), (27).

    A (n_dof, n_dof), B (n_dof, n_dof), Jx (n_d, n_dof), Ja (n_d, n_dof),
    Jd (n_d, n_d), b (n_dof,), d (n_d,).
    """

    A: np.ndarray
    B: np.ndarray
    Jx: np.ndarray
    Ja: np.ndarray
    Jd: np.ndarray
    b: np.ndarray
    d: np.ndarray


@dataclass(frozen=True)
class Dynamics:
    """Lagrangian terms at a state: eqs. (9)–(11).

    Ma (n_dof, n_dof + n_d), ca (n_dof,) [N·m] — actuated-joint efforts τ_a = Ma q̈ + ca
    (actuator friction of eq. (58) is part of ca);
    Md (n_d, n_dof + n_d), cd (n_d,) — passive-joint efforts τ_d = Md q̈ + cd;
    Mx (n_dof, n_dof), cx (n_dof,) — platform wrench w_x = Mx ẍ + cx.
    """

    Ma: np.ndarray
    ca: np.ndarray
    Md: np.ndarray
    cd: np.ndarray
    Mx: np.ndarray
    cx: np.ndarray


def kernel_direction(M: np.ndarray) -> np.ndarray:
    """Unit right singular vector of the smallest singular value of ``M``.

    At a singularity of rank defect one this spans ``ker M``: ẋ_s for ``M = A``,
    q̇_ds for ``M = Jd`` (Table 1). The sign is fixed so that its largest
    component is positive (the kernel has no sign; this makes it reproducible).
    """
    _, _, Vt = np.linalg.svd(M)
    v = Vt[-1]
    return v if v[np.argmax(np.abs(v))] >= 0 else -v


def cond2(M: np.ndarray) -> float:
    """2-norm condition number κ(M) = e_max/e_min; ``inf`` when M is exactly singular."""
    s = np.linalg.svd(M, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def Jda(kin: Kinematics) -> np.ndarray:
    """``J_da = Jx A⁻¹ B + Ja`` (eqs. 21, 28): q̇d = −Jd⁻¹ J_da q̇a. Needs A invertible."""
    return kin.Jx @ np.linalg.solve(kin.A, kin.B) + kin.Ja


def n_vector(kin: Kinematics) -> np.ndarray:
    """``n = Jx A⁻¹ b − d`` of eq. (28). Needs A invertible."""
    return kin.Jx @ np.linalg.solve(kin.A, kin.b) - kin.d


def platform_dynamics(kin: Kinematics, dyn: Dynamics, n_dof: int):
    """Total platform wrench ``w_d = w_x + Jxᵀ Jd⁻ᵀ τ_d`` as an affine function, eq. (33).

    Returns ``(M_ax, N_ax, c_ax)`` with ``w_d = M_ax ẍ + N_ax q̈a + c_ax`` once the passive
    accelerations are eliminated with eq. (27) (Jd invertible, which holds at a type 2
    singularity that does not coincide with an LPJTS one).

    ``M_ax = Mx + Jxᵀ Jd⁻ᵀ Md_d Jd⁻¹ Jx`` is positive definite (Mx is), which is what the
    proof under eq. (37) uses. The paper writes eq. (33) without a q̈a term and puts a zero
    row in B_e (eq. 35); that is exact when the passive links carry no inertia coupled to
    the actuated joints (the paper's five-bar). With massive legs the coupling ``N_ax``
    is not zero and belongs in the last row of B_e; we keep it.
    """
    Jd_inv_Jx = np.linalg.solve(kin.Jd, kin.Jx)            # Jd⁻¹ Jx
    Jd_inv_Ja = np.linalg.solve(kin.Jd, kin.Ja)            # Jd⁻¹ Ja
    Jd_inv_d = np.linalg.solve(kin.Jd, kin.d)              # Jd⁻¹ d
    Md_a = dyn.Md[:, :n_dof]
    Md_d = dyn.Md[:, n_dof:]
    # q̈d = Jd⁻¹ (Jx ẍ − Ja q̈a + d), eq. (27)
    # τ_d = Md_a q̈a + Md_d q̈d + cd
    G = Jd_inv_Jx.T                                         # Jxᵀ Jd⁻ᵀ
    M_ax = dyn.Mx + G @ Md_d @ Jd_inv_Jx
    N_ax = G @ (Md_a - Md_d @ Jd_inv_Ja)
    c_ax = dyn.cx + G @ (Md_d @ Jd_inv_d + dyn.cd)
    return M_ax, N_ax, c_ax


def criterion_residual_type2(kin: Kinematics, dyn: Dynamics, n_dof: int, x_ddot) -> float:
    """Normalised residual of the type 2 criterion ẋ_sᵀ w_d = 0 (Table 1, eq. 32).

    ``|ẋ_sᵀ w_d| / |w_d|`` — the sine of the angle between the total platform wrench and
    the wrenches the legs can apply (Im Aᵀ = ker(A)^⊥, eq. 15). ẋ_s is the kernel
    direction of A at this state; q̈a follows from eq. (26) (B invertible). Zero where the
    criterion holds; 0 as well when w_d = 0.
    """
    x_ddot = np.asarray(x_ddot, dtype=float)
    qa_ddot = -np.linalg.solve(kin.B, kin.A @ x_ddot + kin.b)
    M_ax, N_ax, c_ax = platform_dynamics(kin, dyn, n_dof)
    w_d = M_ax @ x_ddot + N_ax @ qa_ddot + c_ax
    nw = np.linalg.norm(w_d)
    if nw == 0.0:
        return 0.0
    return float(abs(kernel_direction(kin.A) @ w_d) / nw)


def criterion_residual_lpjts(kin: Kinematics, dyn: Dynamics, qa_ddot, qd_ddot,
                             scale: float | None = None) -> float:
    """Normalised residual of the LPJTS criterion q̇_dsᵀ τ_d = 0 (Table 1).

    ``|q̇_dsᵀ τ_d| / scale`` with q̇_ds the kernel direction of Jd; ``scale`` defaults to
    |τ_d|. Where τ_d itself vanishes (a dyad passing its stretched configuration with zero
    acceleration does) pass a scale typical of the motion, e.g. max |τ_d| along the path.
    """
    qdd = np.concatenate([np.asarray(qa_ddot, float), np.asarray(qd_ddot, float)])
    tau_d = dyn.Md @ qdd + dyn.cd
    nt = np.linalg.norm(tau_d) if scale is None else float(scale)
    if nt == 0.0:
        return 0.0
    return float(abs(kernel_direction(kin.Jd) @ tau_d) / nt)


class Mechanism(abc.ABC):
    """A parallel mechanism described by the paper's quantities.

    Subclasses are frozen dataclasses of SI parameters; every method is a pure function of
    its explicit arguments. Working and assembly modes are tuples/ints of ±1 whose meaning
    each mechanism documents.
    """

    #: number of actuated joints = platform coordinates
    n_dof: int
    #: number of passive joints with dynamics
    n_d: int

    # ---- geometric models -------------------------------------------------------------
    @abc.abstractmethod
    def igm(self, x, working_mode) -> np.ndarray:
        """Inverse geometric model: actuated joints ``qa`` (n_dof,) for platform ``x``."""

    @abc.abstractmethod
    def dgm(self, qa, assembly_mode, previous=None, clip=False) -> np.ndarray:
        """Direct geometric model: platform ``x`` (n_dof,) for actuated joints ``qa``;
        ``assembly_mode=None`` picks the branch nearest ``previous``; ``clip`` returns the
        nearest singular configuration instead of raising when qa cannot be assembled."""

    @abc.abstractmethod
    def passive(self, x, qa) -> np.ndarray:
        """Passive joints ``qd`` (n_d,) closing the loops for ``(x, qa)``."""

    @abc.abstractmethod
    def working_mode(self, x, qa):
        """Working-mode signature of a configuration."""

    @abc.abstractmethod
    def assembly_mode(self, x, qa) -> int:
        """Assembly mode (+1/−1): the side of the type 2 locus the configuration is on."""

    @abc.abstractmethod
    def singularity_indicator(self, x, working_mode) -> np.ndarray:
        """Signed, continuous type 2 indicator of platform points ``x`` (..., n_dof)
        in a working mode: zero on the type 2 locus, its sign is the assembly mode."""

    # ---- first and second order models ------------------------------------------------
    @abc.abstractmethod
    def kinematics(self, s: State) -> Kinematics:
        """A, B, Jx, Ja, Jd, b, d at ``s`` (eqs. 1, 2, 26, 27)."""

    @abc.abstractmethod
    def dynamics(self, s: State) -> Dynamics:
        """Ma, ca, Md, cd, Mx, cx at ``s`` (eqs. 9–11)."""

    # ---- derived, generic ---------------------------------------------------------------
    def first_order(self, x, qa, qd):
        """(A, B, Jx, Ja, Jd) at a configuration (eqs. 1, 2). Default: from
        :meth:`kinematics` at zero velocity; mechanisms may provide a cheaper one."""
        z = np.zeros(self.n_dof)
        kin = self.kinematics(State(qa, qd, x, z, np.zeros(self.n_d), z))
        return kin.A, kin.B, kin.Jx, kin.Ja, kin.Jd

    def state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None) -> State:
        """Complete ``(x, qa, ẋ, q̇a)`` with the passive joints and velocities.

        ``qd`` from :meth:`passive` unless given; ``q̇d`` unless given from eq. (2) (by
        least squares where Jd is singular, i.e. the minimum-norm solution at an LPJTS
        singularity). When only ``q̇a`` is given, ``ẋ`` comes from eq. (1) solved with A (so
        not at a type 2 singularity); when only ``ẋ`` is given, ``q̇a = −B⁻¹ A ẋ``.
        """
        x = check_finite("x", x, (self.n_dof,))
        qa = check_finite("qa", qa, (self.n_dof,))
        qd = self.passive(x, qa) if qd is None else check_finite("qd", qd, (self.n_d,))
        if x_dot is None and qa_dot is None:
            zero = np.zeros(self.n_dof)
            return State(qa, qd, x, zero, np.zeros(self.n_d) if qd_dot is None else qd_dot, zero)
        A, B, Jx, Ja, Jd = self.first_order(x, qa, qd)
        if qa_dot is None:
            x_dot = check_finite("x_dot", x_dot, (self.n_dof,))
            qa_dot = -np.linalg.solve(B, A @ x_dot)
        elif x_dot is None:
            qa_dot = check_finite("qa_dot", qa_dot, (self.n_dof,))
            x_dot = -np.linalg.solve(A, B @ qa_dot)
        else:
            x_dot = check_finite("x_dot", x_dot, (self.n_dof,))
            qa_dot = check_finite("qa_dot", qa_dot, (self.n_dof,))
        if qd_dot is None:
            rhs = Jx @ x_dot - Ja @ qa_dot
            try:
                qd_dot = np.linalg.solve(Jd, rhs)
            except np.linalg.LinAlgError:
                qd_dot = np.linalg.lstsq(Jd, rhs, rcond=None)[0]
        return State(qa, qd, x, qa_dot, np.asarray(qd_dot, float), x_dot)

    def type1_margin(self, x, qa) -> float:
        """Dimensionless distance to a type 1 (serial) singularity, 0 on it.

        Default: 1/κ(B) at (x, qa); mechanisms with a sharper measure override it."""
        s0 = self.state(x, qa)
        e = np.linalg.svd(self.kinematics(s0).B, compute_uv=False)
        return float(e[-1] / e[0]) if e[0] > 0 else 0.0

    def passive_acceleration(self, kin: Kinematics, x_ddot, qa_ddot) -> np.ndarray:
        """q̈d from eq. (27) (least squares, exact when Jd is invertible)."""
        rhs = kin.Jx @ np.asarray(x_ddot, float) - kin.Ja @ np.asarray(qa_ddot, float) + kin.d
        return np.linalg.lstsq(kin.Jd, rhs, rcond=None)[0]

    def criterion_residual(self, s: State, x_ddot) -> float:
        """Normalised type 2 criterion residual at ``s`` for platform acceleration ``ẍ``
        (see :func:`criterion_residual_type2`)."""
        return criterion_residual_type2(self.kinematics(s), self.dynamics(s), self.n_dof, x_ddot)
