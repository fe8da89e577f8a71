"""Joint-space controllers on one interface: ``reset()`` and ``step(t, qa, qa_dot) -> tau``.

* :class:`SingularityCTC` — the paper's computed-torque control (eqs. 54–55) on the
  degeneracy-free inverse dynamic model (type 2: eqs. 18, 38, 43–45 and the projection
  49–52; LPJTS: eqs. 24, 41, 46–48 and its projection).
* :class:`ClassicalCTC` — the same law on the classical model, eq. (12): the baseline
  that degenerates at the singularity.
* :class:`PDFriction` — PD with friction (and Coriolis) compensation.

A controller receives only what encoders give — time, qa, q̇a — and owns its model
instance and its estimator; a model-mismatch study only needs a different plant.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..mechanisms.base import Mechanism, State
from .estimators import DesiredEstimator, DGMEstimator, make_estimator
from .idm import (inv_cond, joint_space_classical, joint_space_lpjts, joint_space_lpjts_lambda,
                  joint_space_type2, sigma_blend)

__all__ = ["Diagnostics", "SingularityCTC", "ClassicalCTC", "PDFriction", "gain_matrix",
           "DesiredEstimator", "DGMEstimator"]


def gain_matrix(name: str, g, n: int) -> np.ndarray:
    """A symmetric positive-definite (n, n) gain from a scalar, a diagonal (n,) or a matrix.

    Raises ``ValueError`` naming the gain otherwise."""
    arr = np.asarray(g, dtype=float)
    if arr.ndim == 0:
        arr = arr * np.eye(n)
    elif arr.ndim == 1:
        if arr.shape != (n,):
            raise ValueError(f"{name} must be a scalar, ({n},) or ({n}, {n}); got shape {arr.shape}")
        arr = np.diag(arr)
    elif arr.shape != (n, n):
        raise ValueError(f"{name} must be a scalar, ({n},) or ({n}, {n}); got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {g!r}")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=1e-12):
        raise ValueError(f"{name} must be symmetric, got {arr.tolist()}")
    ev = np.linalg.eigvalsh(arr)
    if ev.min() <= 0:
        raise ValueError(f"{name} must be positive definite (eigenvalues {ev.tolist()})")
    return arr


def _threshold(name, v):
    if not np.isfinite(v) or not (0.0 < v < 0.5):
        raise ValueError(f"{name} must lie in (0, 0.5) (1/κ ≤ 1, and σ = 1 needs 1/κ > 2·{name}); "
                         f"got {v!r}")
    return float(v)


@dataclass
class Diagnostics:
    """What one control step computed (SI units).

    sigma, sigma_s, sigma_p, sigma_sp : blends of eqs. (39), (52), (42) and the LPJTS
    projection; inv_kappa_A, inv_kappa_Jd : 1/κ in the 2-norm (0 on the singularity);
    criterion_residual : |v_nᵀ w|/|w| of the unprojected desired wrench (type 2 branch)
    or passive effort (LPJTS branch); x_est, x_dot_est : estimated platform state; u : the
    auxiliary control (eq. 55); branch : which model produced τ; held : the step returned
    the previous torque because its input was invalid (``on_bad_input="hold"``).
    """

    t: float = float("nan")
    sigma: float = 1.0
    sigma_s: float = 1.0
    sigma_p: float = 1.0
    sigma_sp: float = 1.0
    inv_kappa_A: float = 1.0
    inv_kappa_Jd: float = 1.0
    criterion_residual: float = 0.0
    x_est: np.ndarray = field(default_factory=lambda: np.zeros(0))
    x_dot_est: np.ndarray = field(default_factory=lambda: np.zeros(0))
    u: np.ndarray = field(default_factory=lambda: np.zeros(0))
    branch: str = ""
    held: bool = False

    @property
    def kappa_A(self) -> float:
        return 1.0 / self.inv_kappa_A if self.inv_kappa_A > 0 else float("inf")

    @property
    def kappa_Jd(self) -> float:
        return 1.0 / self.inv_kappa_Jd if self.inv_kappa_Jd > 0 else float("inf")


class _JointController:
    """Shared plumbing: input checks, reference sampling, estimator, hold-on-bad-input."""

    name = "controller"

    def __init__(self, model: Mechanism, reference, estimator="desired", on_bad_input="raise"):
        if not isinstance(model, Mechanism):
            raise ValueError(f"model must be a Mechanism, got {type(model).__name__}")
        if on_bad_input not in ("raise", "hold"):
            raise ValueError(f"on_bad_input must be 'raise' or 'hold', got {on_bad_input!r}")
        self.model = model
        self.reference = reference
        self.n = model.n_dof
        self.estimator = make_estimator(estimator, model, reference)
        self.on_bad_input = on_bad_input
        self.reset()

    def reset(self):
        """Forget everything from previous runs (estimator state, last torque)."""
        self.estimator.reset()
        self._last_tau = np.zeros(self.n)
        self.last = Diagnostics()

    def _check(self, t, qa, qa_dot):
        try:
            t = float(t)
        except (TypeError, ValueError):
            raise ValueError(f"t must be a real number of seconds, got {t!r}") from None
        qa = np.asarray(qa, dtype=float)
        qa_dot = np.asarray(qa_dot, dtype=float)
        problems = []
        if not np.isfinite(t):
            problems.append(f"t must be finite, got {t!r}")
        for nm, v in (("qa", qa), ("qa_dot", qa_dot)):
            if v.shape != (self.n,):
                problems.append(f"{nm} must have shape ({self.n},), got {v.shape}")
            elif not np.all(np.isfinite(v)):
                problems.append(f"{nm} must be finite, got {v.tolist()}")
        return t, qa, qa_dot, problems

    def step(self, t, qa, qa_dot) -> np.ndarray:
        """Joint torques τ (n_dof,) N·m for time t (s) and encoder readings qa (rad),
        q̇a (rad/s). Never NaN/Inf: invalid input raises ``ValueError`` (default) or,
        with ``on_bad_input="hold"``, returns the previous torque and flags ``last.held``."""
        t, qa, qa_dot, problems = self._check(t, qa, qa_dot)
        if problems:
            if self.on_bad_input == "raise":
                raise ValueError("; ".join(problems))
            self.last = Diagnostics(t=t, held=True, branch="hold")
            return self._last_tau.copy()
        if hasattr(self.reference, "sample"):
            desired, qt_ddot = self.reference.sample(t)
        else:
            desired = self.reference.state(t)
            qt_ddot = self.reference.joint(t)[2]
        tau, diag = self._torque(t, qa, qa_dot, desired, qt_ddot)
        if not np.all(np.isfinite(tau)):        # cannot happen by construction; guard anyway
            diag.held = True
            tau = self._last_tau.copy()
        diag.t = t
        self.last = diag
        self._last_tau = tau
        return tau.copy()

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):  # pragma: no cover - abstract
        raise NotImplementedError


class SingularityCTC(_JointController):
    """Computed-torque control through type 2 and LPJTS singularities (paper sec. 3).

    τ = M u + h (eq. 54), u = q̈_t + K_d (q̇_t − q̇a) + K_p (q_t − qa) (eq. 55), with (M, h)
    from :func:`~pkmcross.control.idm.joint_space_type2` (eqs. 43–45 with the blend of
    eq. 38 and the projection of eqs. 49–52), or, when the LPJTS blend is active (σ_p < 1),
    from :func:`~pkmcross.control.idm.joint_space_lpjts` (eqs. 46–48, 41). Away from both
    singularities (σ = σ_s = σ_p = 1) both equal the classical model, eq. (12).

    Parameters
    ----------
    model : the controller's own mechanism model (may differ from the plant).
    reference : a trajectory with ``joint(t)``, ``cartesian(t)`` and ``state(t)``.
    kp, kd : positive-definite gains, 1/s² and 1/s (scalar, (n,) or (n, n)).
    eps, eps_s : thresholds of eqs. (39) and (52) on 1/κ(A), in (0, 0.5).
    eps_p : threshold of eq. (42) on 1/κ(J_d); eps_sp : LPJTS projection threshold
        (default eps_s).
    estimator : ``"desired"`` (platform and passive state from the reference, as in the
        paper's experiment), ``"dgm"`` (from the encoders through the DGM with the branch
        kept continuous), or an estimator object.
    overconstraint : v of eqs. (19)/(25) (n,) N·m, default 0 (minimum-norm torque).
    row_scale : weight of the criterion row in the extended equations (35)/(40):
        ``"paper"`` (as printed) or ``"matched"`` (rescaled to the norm of A, resp. J_d).
    lpjts_form : ``"eq20"`` (default: eqs. 20–21 with the projection on τ_d, minimum-norm
        λ2; see :func:`~pkmcross.control.idm.joint_space_lpjts_lambda`) or ``"eq24"`` (the
        paper's eqs. 24, 46–48: projection on the passive efforts, minimum-norm τ). On the
        LPJTS demo the paper's form tracks to 0.056 rad at ε_p = 0.1, this one to 5e-4 rad.
    on_bad_input : ``"raise"`` or ``"hold"`` (see :meth:`step`).

    Raises
    ------
    ValueError at construction for non-positive-definite gains or thresholds outside (0, 0.5).
    """

    name = "singular"

    def __init__(self, model, reference, kp, kd, eps=0.1, eps_s=0.1, eps_p=0.1, eps_sp=None,
                 estimator="desired", overconstraint=None, on_bad_input="raise",
                 row_scale="paper", lpjts_form="eq20"):
        n = model.n_dof
        if lpjts_form not in ("eq24", "eq20"):
            raise ValueError(f"lpjts_form must be 'eq24' or 'eq20', got {lpjts_form!r}")
        self.lpjts_form = lpjts_form
        if row_scale not in ("paper", "matched"):
            raise ValueError(f"row_scale must be 'paper' or 'matched', got {row_scale!r}")
        self.row_scale = row_scale
        self.Kp = gain_matrix("kp", kp, n)
        self.Kd = gain_matrix("kd", kd, n)
        self.eps = _threshold("eps", eps)
        self.eps_s = _threshold("eps_s", eps_s)
        self.eps_p = _threshold("eps_p", eps_p)
        self.eps_sp = _threshold("eps_sp", self.eps_s if eps_sp is None else eps_sp)
        self.v = None if overconstraint is None else np.asarray(overconstraint, float)
        if self.v is not None and (self.v.shape != (n,) or not np.all(np.isfinite(self.v))):
            raise ValueError(f"overconstraint must be a finite ({n},) vector, got {overconstraint!r}")
        super().__init__(model, reference, estimator, on_bad_input)

    def model_terms(self, s: State):
        """(M, h, Diagnostics) of the inverse dynamic model at estimated state ``s``."""
        kin = self.model.kinematics(s)
        dyn = self.model.dynamics(s)
        n = self.n
        svd_A = np.linalg.svd(kin.A)
        ikA = inv_cond(svd_A[1])
        ikJ = inv_cond(np.linalg.svd(kin.Jd, compute_uv=False)) if kin.Jd.size else 1.0
        d = Diagnostics(sigma=sigma_blend(ikA, self.eps), sigma_s=sigma_blend(ikA, self.eps_s),
                        sigma_p=sigma_blend(ikJ, self.eps_p),
                        sigma_sp=sigma_blend(ikJ, self.eps_sp),
                        inv_kappa_A=ikA, inv_kappa_Jd=ikJ, x_est=s.x, x_dot_est=s.x_dot)
        if d.sigma_p < 1.0 and self.lpjts_form == "eq20":
            M, h, info = joint_space_lpjts_lambda(kin, dyn, n, d.sigma_p, d.sigma_sp,
                                                  row_scale=self.row_scale)
            d.branch = "lpjts"
            pinv, JTt = np.eye(n), np.eye(n)      # no τ kernel: v has no effect here
        elif d.sigma_p < 1.0:
            M, h, info = joint_space_lpjts(kin, dyn, n, d.sigma_p, d.sigma_sp,
                                           row_scale=self.row_scale)
            d.branch = "lpjts"
            pinv, JTt = info["Jpt_pinv"], info["Jpt"]
        else:
            M, h, info = joint_space_type2(kin, dyn, n, d.sigma, d.sigma_s,
                                           row_scale=self.row_scale, svd_A=svd_A)
            d.branch = "type2"
            pinv, JTt = info["JT2t_pinv"], info["JT2t"]
            d._wparts = (info["W"], info["w0"], info["vn"])
        if self.v is not None:
            h = h + (np.eye(n) - pinv @ JTt) @ self.v
        return M, h, d

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):
        u = qt_ddot + self.Kd @ (desired.qa_dot - qa_dot) + self.Kp @ (desired.qa - qa)
        s = self.estimator.estimate(t, qa, qa_dot, desired)
        M, h, d = self.model_terms(s)
        if d.branch == "type2":
            W, w0, vn = d.__dict__.pop("_wparts")
            w = W @ u + w0
            nw = np.linalg.norm(w)
            d.criterion_residual = float(abs(vn @ w) / nw) if nw > 0 else 0.0
        d.u = u
        return M @ u + h, d


class ClassicalCTC(_JointController):
    """Computed-torque control on the classical inverse dynamic model, eq. (12).

    Same law and estimator as :class:`SingularityCTC`; A⁻¹ and J_d⁻¹ are formed (with
    singular values floored at ``rcond``·e_max so the output stays finite), so its torque
    grows without bound near a type 2 or LPJTS singularity.
    """

    name = "classic"

    def __init__(self, model, reference, kp, kd, estimator="desired", rcond=1e-12,
                 on_bad_input="raise"):
        n = model.n_dof
        self.Kp = gain_matrix("kp", kp, n)
        self.Kd = gain_matrix("kd", kd, n)
        if not (0 < rcond < 1):
            raise ValueError(f"rcond must lie in (0, 1), got {rcond!r}")
        self.rcond = float(rcond)
        super().__init__(model, reference, estimator, on_bad_input)

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):
        u = qt_ddot + self.Kd @ (desired.qa_dot - qa_dot) + self.Kp @ (desired.qa - qa)
        s = self.estimator.estimate(t, qa, qa_dot, desired)
        kin, dyn = self.model.kinematics(s), self.model.dynamics(s)
        M, h = joint_space_classical(kin, dyn, self.n, self.rcond)
        ikA = inv_cond(np.linalg.svd(kin.A, compute_uv=False))
        ikJ = inv_cond(np.linalg.svd(kin.Jd, compute_uv=False)) if kin.Jd.size else 1.0
        d = Diagnostics(inv_kappa_A=ikA, inv_kappa_Jd=ikJ, x_est=s.x, x_dot_est=s.x_dot, u=u,
                        branch="classical")
        tau = M @ u + h
        big = np.finfo(float).max / 1e10                 # keep finite whatever the scale
        return np.clip(tau, -big, big), d


class PDFriction(_JointController):
    """PD control with model compensation of friction (and velocity terms c_a).

    τ = K_p (q_t − qa) + K_d (q̇_t − q̇a) + c_a(desired state); K_p in N·m/rad, K_d in
    N·m·s/rad. With the identified five-bar model c_a is the friction of eq. (58).
    """

    name = "pd"

    def __init__(self, model, reference, kp, kd, on_bad_input="raise"):
        n = model.n_dof
        self.Kp = gain_matrix("kp", kp, n)
        self.Kd = gain_matrix("kd", kd, n)
        super().__init__(model, reference, "desired", on_bad_input)

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):
        dyn = self.model.dynamics(desired)
        d = Diagnostics(x_est=desired.x, x_dot_est=desired.x_dot, u=np.zeros(self.n), branch="pd")
        return (self.Kp @ (desired.qa - qa) + self.Kd @ (desired.qa_dot - qa_dot) + dyn.ca, d)
