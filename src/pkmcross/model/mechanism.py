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

from pkmcross.core.errors import InputError

__all__ = [
    "EFFORT_UNITS",
    "State",
    "Kinematics",
    "Dynamics",
    "Mechanism",
    "check_finite",
    "kernel_direction",
    "cond2",
    "inv_cond",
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
        raise InputError(f"{name} must have shape {shape}, got shape {arr.shape} ({value!r})")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {value!r}")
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


def inv_cond(M: np.ndarray) -> float:
    """1/κ(M) = e_min/e_max in the 2-norm: 1 for a well-conditioned square matrix, 0 when
    it is exactly singular (or zero)."""
    s = np.linalg.svd(np.asarray(M, float), compute_uv=False)
    return float(s[-1] / s[0]) if s[0] > 0 else 0.0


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


def criterion_residual_type2(kin: Kinematics, dyn: Dynamics, n_dof: int, x_ddot,
                             weights=None) -> float:
    """Normalised residual of the type 2 criterion ẋ_sᵀ w_d = 0 (Table 1, eq. 32).

    ``|ẋ_sᵀ w_d| / |w_d|`` — the sine of the angle between the total platform wrench and
    the wrenches the legs can apply (Im Aᵀ = ker(A)^⊥, eq. 15). ẋ_s is the kernel
    direction of A at this state; q̈a follows from eq. (26) (B invertible). Zero where the
    criterion holds; 0 as well when w_d = 0. With ``weights`` W (Mechanism.x_weights) the
    angle is measured in the weighted coordinates W x (ŵ = W⁻¹ w_d, ẋ̂_s the kernel
    direction of A W⁻¹), so it does not depend on the unit of an angle.
    """
    x_ddot = np.asarray(x_ddot, dtype=float)
    W = np.ones(n_dof) if weights is None else np.asarray(weights, float)
    qa_ddot = -np.linalg.solve(kin.B, kin.A @ x_ddot + kin.b)
    M_ax, N_ax, c_ax = platform_dynamics(kin, dyn, n_dof)
    w_d = (M_ax @ x_ddot + N_ax @ qa_ddot + c_ax) / W
    nw = np.linalg.norm(w_d)
    if nw == 0.0:
        return 0.0
    return float(abs(kernel_direction(kin.A / W) @ w_d) / nw)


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


#: the unit of an actuator's effort for the unit of its joint coordinate: a revolute joint
#: (rad) is driven by a torque, N·m; a prismatic one (m) by a force, N
EFFORT_UNITS = {"rad": "N·m", "m": "N"}


class Mechanism(abc.ABC):
    """A parallel mechanism described by the paper's quantities.

    Subclasses are frozen dataclasses of SI parameters; every method is a pure function of
    its explicit arguments. Everything the rest of the package calls is declared here:
    controllers, estimators, references, simulation and plots use nothing else.

    Modes
    -----
    * A *working mode* is a label of the IGM branch (``igm(x, working_mode)``); each
      mechanism documents its labels and has a ``working_mode_default``.
    * An *assembly mode* is a branch of the DGM (``dgm_branches(qa)`` lists every real
      one). Branches are tracked by continuity (:meth:`dgm` with ``previous``); the side
      of the type 2 locus, ``sign(type2_indicator)`` (the sign of det A), is the crossing
      indicator, and :meth:`assembly_mode` returns it.
    * The passive joints may have branches of their own (:meth:`passive_branches`),
      e.g. the elbow of a passive dyad; their crossing indicator is
      :meth:`lpjts_indicator` (the sign of det J_d).
    """

    #: number of actuated joints = platform coordinates
    n_dof: int
    #: number of passive joints with dynamics
    n_d: int
    #: names and units of the platform coordinates x and of the actuated joints qa
    coordinate_names: tuple = ("x", "y")
    coordinate_units: tuple = ("m", "m")
    joint_names: tuple = ("q11", "q21")
    joint_units: tuple = ("rad", "rad")

    @property
    def effort_units(self) -> tuple:
        """(n_dof,) units of the actuator efforts τ, from :attr:`joint_units`
        (:data:`EFFORT_UNITS`): N·m for a revolute joint, N for a prismatic one."""
        try:
            return tuple(EFFORT_UNITS[u] for u in self.joint_units)
        except KeyError as e:
            raise ValueError(f"{type(self).__name__}.joint_units = {self.joint_units!r}: "
                             f"expected 'rad' or 'm' for each joint, got {e.args[0]!r}") from None

    @property
    def x_weights(self) -> np.ndarray:
        """(n_dof,) weights W of the platform coordinates, metres per unit (1 for a
        position, a characteristic length for an angle). Conditioning and kernel
        directions of A are taken in the weighted coordinates W x, so that 1/κ(A) does not
        depend on the unit of an angle. Default: ones."""
        return np.ones(self.n_dof)

    # ---- geometric models -------------------------------------------------------------
    @abc.abstractmethod
    def igm(self, x, working_mode) -> np.ndarray:
        """Inverse geometric model: actuated joints ``qa`` (n_dof,) for platform ``x``.
        Raises ``ValueError`` when x is not reachable in that working mode."""

    @abc.abstractmethod
    def dgm_branches(self, qa) -> np.ndarray:
        """Every real solution of the direct geometric model at ``qa``: (k, n_dof), k ≥ 0
        (k = 0 when qa cannot be assembled)."""

    def dgm(self, qa, assembly_mode=None, previous=None, clip: bool = False) -> np.ndarray:
        """Direct geometric model: platform ``x`` (n_dof,) for actuated joints ``qa``.

        ``assembly_mode``: a label as returned by :meth:`assembly_mode` (the branch on that
        side of the type 2 locus; the one nearest ``previous`` if several), or None to take
        the branch nearest ``previous`` (continuity). ``clip``: when qa cannot be
        assembled, return the nearest singular configuration instead of raising (a
        mechanism that can compute it overrides this; the default raises).
        """
        qa = check_finite("qa", qa, (self.n_dof,))
        branches = self.dgm_branches(qa)
        if len(branches) == 0:
            raise InputError(f"qa={qa.tolist()} cannot be assembled (no real DGM solution)")
        if assembly_mode is not None:
            keep = [b for b in branches if self.assembly_mode(b, qa) == assembly_mode]
            if not keep:
                raise InputError(f"no assembly mode {assembly_mode!r} at qa={qa.tolist()}")
            branches = np.asarray(keep)
            if previous is None:
                return branches[0]
        if previous is None:
            raise InputError("dgm needs an assembly_mode or a previous estimate")
        previous = check_finite("previous", previous, (self.n_dof,))
        return branches[int(np.argmin([self.branch_distance(b, previous) for b in branches]))]

    def dgm_consistent(self, qa, previous):
        """``(x, qa_used)``: the DGM branch nearest ``previous`` at qa, or, when qa cannot
        be assembled as measured, a configuration of the model close to the reading
        (``qa_used`` ≠ qa then). Estimators use this so that the model is always evaluated
        at a consistent configuration. Default: raise ``ValueError`` when there is no real
        solution (mechanisms that can project override this)."""
        qa = check_finite("qa", qa, (self.n_dof,))
        branches = self.dgm_branches(qa)
        if len(branches) == 0:
            raise InputError(f"qa={qa.tolist()} cannot be assembled (no real DGM solution)")
        previous = check_finite("previous", previous, (self.n_dof,))
        d = [self.branch_distance(b, previous) for b in branches]
        return branches[int(np.argmin(d))], qa

    def closures(self, x, qa, qd):
        """Distance-like loop-closure residuals ``(h (n_dof,), h_a (n_d,))``, m: zero on
        the manifold whose derivatives are eqs. (1)–(2)."""
        raise NotImplementedError(f"{type(self).__name__} does not provide its closures")

    #: names of the dynamic parameters :meth:`scaled` accepts, in the order the paper's
    #: identification lists them (repeated trials perturb them in this order)
    dynamic_parameter_names: tuple = ()

    def scaled(self, factors: dict):
        """A copy with dynamic parameters multiplied: ``factors`` maps names of
        :attr:`dynamic_parameter_names` to factors (e.g. 1 + δ)."""
        raise NotImplementedError(f"{type(self).__name__} does not list its dynamic parameters")

    #: names of the geometric values :meth:`shifted` accepts (lengths and base/platform
    #: joint coordinates, m): the values a calibration error perturbs
    geometry_parameter_names: tuple = ()

    def shifted(self, deltas: dict):
        """A copy with geometric values shifted: ``deltas`` maps names of
        :attr:`geometry_parameter_names` to additive errors, m (e.g. "A11x", "l12")."""
        raise NotImplementedError(f"{type(self).__name__} does not list its geometry")

    def friction(self, qa_dot, coulomb_velocity: float = 0.0) -> np.ndarray:
        """Actuator friction (part of c_a), with the Coulomb sign regularised as
        tanh(q̇/v_c) when ``coulomb_velocity`` > 0 (for plants). Default: none."""
        return np.zeros(self.n_dof)

    def branch_distance(self, x1, x2) -> float:
        """Distance between two platform poses used to follow DGM branches, in weighted
        coordinates (angles wrapped by mechanisms that have them)."""
        return float(np.linalg.norm((np.asarray(x1, float) - np.asarray(x2, float)) * self.x_weights))

    @abc.abstractmethod
    def passive(self, x, qa) -> np.ndarray:
        """Passive joints ``qd`` (n_d,) closing the loops for ``(x, qa)`` (the default
        branch when there are several)."""

    def passive_branches(self, x, qa) -> np.ndarray:
        """Every branch of the passive joints at (x, qa): (k, n_d). Default: the one
        :meth:`passive` returns."""
        return np.asarray([self.passive(x, qa)])

    def passive_nearest(self, x, qa, previous) -> np.ndarray:
        """The passive branch nearest ``previous`` (angles compared modulo 2π)."""
        prev = np.asarray(previous, float)
        cands = self.passive_branches(x, qa)
        d = [np.linalg.norm(np.angle(np.exp(1j * (c - prev)))) for c in cands]
        return cands[int(np.argmin(d))]

    @abc.abstractmethod
    def working_mode(self, x, qa):
        """Working-mode label of a configuration."""

    @property
    @abc.abstractmethod
    def working_mode_default(self):
        """The working mode presets and the CLI use."""

    def assembly_mode(self, x, qa) -> int:
        """Side of the type 2 locus: +1 or −1 (the sign of det A; +1 exactly on it)."""
        return 1 if self.type2_indicator(x, qa) >= 0 else -1

    def type2_indicator(self, x, qa) -> float:
        """Signed, normalised det A at (x, qa): det A / Π‖row‖ ∈ [−1, 1] (Hadamard), zero
        on the type 2 locus. Mechanisms may override with an equivalent closed form."""
        A = self.first_order(np.asarray(x, float), np.asarray(qa, float),
                             self.passive(x, qa))[0] / self.x_weights
        nr = np.prod(np.linalg.norm(A, axis=1))
        return float(np.linalg.det(A) / nr) if nr > 0 else 0.0

    def lpjts_indicator(self, x, qa, qd) -> float:
        """Signed, normalised det J_d (zero at an LPJTS singularity); 1 when n_d = 0."""
        if self.n_d == 0:
            return 1.0
        Jd = self.first_order(np.asarray(x, float), np.asarray(qa, float), np.asarray(qd, float))[4]
        nr = np.prod(np.linalg.norm(Jd, axis=1))
        return float(np.linalg.det(Jd) / nr) if nr > 0 else 0.0

    @abc.abstractmethod
    def singularity_indicator(self, x, working_mode) -> np.ndarray:
        """Vectorised type 2 indicator of platform points ``x`` (..., n_dof) in a working
        mode: zero on the type 2 locus, its sign is the assembly mode (NaN where
        unreachable)."""

    @abc.abstractmethod
    def in_workspace(self, x, margin: float = 0.0) -> np.ndarray:
        """Whether platform points ``x`` (..., n_dof) can be reached (bool array)."""

    @abc.abstractmethod
    def nearest_singular(self, p, working_mode):
        """Nearest type 2 configuration to platform point ``p``: ``(x_s, distance)``."""

    def link_polylines(self, x, qa, qd=None) -> list:
        """The links at a configuration as polylines in the plane, each (k, 2) m (for
        figures and animations; geometry only)."""
        raise NotImplementedError(f"{type(self).__name__} does not describe its links")

    def fixed_points(self) -> np.ndarray:
        """(k, 2) m: the base joints (drawn as the fixed frame)."""
        raise NotImplementedError(f"{type(self).__name__} does not list its base joints")

    def bounding_box(self, pad: float = 0.005):
        """(xmin, xmax, ymin, ymax) m of the reachable positions, for plots."""
        raise NotImplementedError(f"{type(self).__name__} does not provide a bounding box")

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
            return State(qa, qd, x, zero, np.zeros(self.n_d) if qd_dot is None
                         else check_finite("qd_dot", qd_dot, (self.n_d,)), zero)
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
            if self.n_d and inv_cond(Jd) > 1e-12:
                qd_dot = np.linalg.solve(Jd, rhs)
            else:       # at an LPJTS singularity: the minimum-norm rate
                qd_dot = np.linalg.lstsq(Jd, rhs, rcond=None)[0]
        else:
            qd_dot = check_finite("qd_dot", qd_dot, (self.n_d,))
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
        return criterion_residual_type2(self.kinematics(s), self.dynamics(s), self.n_dof, x_ddot,
                                        self.x_weights)
