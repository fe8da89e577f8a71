"""Joint-space controllers on one interface: ``reset()``, ``step(t, qa, qa_dot) -> tau`` and
``step_diag(...) -> (tau, Diagnostics)``.

* :class:`SingularityCTC` — the paper's computed-torque control (eqs. 54–55) on the
  degeneracy-free inverse dynamic model (type 2: eqs. 18, 38, 43–45 and the projection
  49–52; LPJTS: eqs. 24, 41, 46–48 and its projection, or the eqs. 20–21 form).
* :class:`ClassicalCTC` — the same law on the classical model, eq. (12): the baseline
  that degenerates at the singularity.
* :class:`PDFriction` — PD with friction (and Coriolis) compensation.

A controller receives only what encoders give — time, qa, q̇a — and owns its model
instance and its estimator; a model-mismatch study only needs a different plant. A control
loop samples the reference once per period and hands the sample over (``desired``);
called without it, the controller samples its reference itself. Diagnostics are returned
(:meth:`~JointController.step_diag`), never read back from the controller.

Every controller has two backends with the same constructor arguments and the same
results: ``"numpy"`` (the readable path, one function per equation, the oracle) and the
compiled step, ``"c"`` (also spelt ``"compiled"``): the C library of :mod:`pkmcross.deploy`,
compiled with the system C compiler at first use, for the robots of the registry (the laws
singular, classic, pd and the LQR's online step; the estimators desired and dgm). The
default is the C step where it can run (:func:`pkmcross.control.compiled.choose_backend`).

A real-time loop calls :meth:`JointController.prepare` once with its rate (and its start
time): the C step then loads the reference sampled on that grid, so a ``step`` at
t0 + k/rate_hz reads its row instead of sampling the reference in Python. A step at any
other time passes its own sample, as without ``prepare``; the torques are the same either
way (to 1e-10 relative).
"""

from __future__ import annotations

import warnings

import numpy as np

from pkmcross.control import compiled
from pkmcross.control.diagnostics import (BRANCHES, FLAG_ESTIMATE_PROJECTED, FLAG_HELD,
                                          FLAG_TORQUE_LIMIT, Diagnostics)
from pkmcross.control.estimators import DesiredEstimator, DGMEstimator, make_estimator
from pkmcross.core.checks import real, real_array
from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError, InputTypeError, NumericalError, refusal
from pkmcross.core.grid import MAX_SAMPLES
from pkmcross.deploy.backend import CStep
from pkmcross.model.idm import (inv_cond_sv, joint_space_classical, joint_space_lpjts,
                                joint_space_lpjts_lambda, joint_space_type2, sigma_blend,
                                weighted_terms)
from pkmcross.model.mechanism import Mechanism, State

__all__ = ["Diagnostics", "JointController", "SingularityCTC", "ClassicalCTC", "PDFriction",
           "gain_matrix", "DesiredEstimator", "DGMEstimator", "ThresholdWarning",
           "FLAG_HELD", "FLAG_ESTIMATE_PROJECTED", "FLAG_TORQUE_LIMIT", "BRANCHES"]

class ThresholdWarning(UserWarning):
    """A threshold choice that is allowed but known to degrade tracking."""


def gain_matrix(name: str, g, n: int) -> np.ndarray:
    """A symmetric positive-definite (n, n) gain from a scalar, a diagonal (n,) or a matrix.

    Raises ``ValueError`` naming the gain otherwise."""
    arr = real_array(name, g)
    if arr.ndim == 0:
        arr = arr * np.eye(n)
    elif arr.ndim == 1:
        if arr.shape != (n,):
            raise InputError(f"{name} must be a scalar, ({n},) or ({n}, {n}); got shape {arr.shape}")
        arr = np.diag(arr)
    elif arr.shape != (n, n):
        raise InputError(f"{name} must be a scalar, ({n},) or ({n}, {n}); got shape {arr.shape}")
    if not np.allclose(arr, arr.T, rtol=1e-12, atol=1e-12):
        raise InputError(f"{name} must be symmetric, got {arr.tolist()}")
    ev = np.linalg.eigvalsh(arr)
    if ev.min() <= 0:
        raise InputError(f"{name} must be positive definite (eigenvalues {ev.tolist()})")
    return arr


def _threshold(name, v):
    return real(name, v, lo=0.0, hi=0.5, lo_open=True, hi_open=True,
                what=f" in (0, 0.5) (1/κ ≤ 1, and σ = 1 needs 1/κ > 2·{name})")


def _torque_limit(value, n):
    if value is None:
        return None
    lim = real_array("torque_limit", value)
    try:
        lim = np.broadcast_to(lim, (n,)).astype(float)
    except ValueError:
        raise InputError(f"torque_limit must be a scalar or ({n},) of limits > 0, got {value!r}") from None
    if np.any(lim <= 0):
        raise InputError(f"torque_limit must be > 0, got {value!r}")
    return lim


class JointController:
    """Shared plumbing: input checks, reference sampling, estimator, hold-on-bad-input,
    the optional torque limit, and the backend choice."""

    name = "controller"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism: Mechanism, reference, estimator="desired", on_bad_input="raise",
                 torque_limit=None, backend=None):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                                 f"{type(mechanism).__name__}")
        if reference is None or not hasattr(reference, "sample"):
            raise InputTypeError("reference must be a reference trajectory with sample(t) "
                             f"(e.g. paper_table2(robot)), got {type(reference).__name__}")
        if on_bad_input not in ("raise", "hold"):
            raise InputError(f"on_bad_input must be 'raise' or 'hold', got {on_bad_input!r}")
        self.model = mechanism
        self.reference = reference
        self.n = mechanism.n_dof
        self.estimator = make_estimator(estimator, mechanism)
        self.on_bad_input = on_bad_input
        self.torque_limit = _torque_limit(torque_limit, self.n)
        self._W = np.asarray(mechanism.x_weights, float)
        self._weighted = not np.all(self._W == 1.0)
        # the compiled step is the C library's (pkmcross.deploy), built on first use
        self.backend = compiled.choose_backend(self, backend)
        self._fast = None
        if self.backend == "c":
            self._fast = CStep(self, Diagnostics, (FLAG_HELD, FLAG_ESTIMATE_PROJECTED,
                                                   FLAG_TORQUE_LIMIT))
            smp = compiled.ReferenceSampler.make(reference)
            self._fast.sampler = None if smp is None else smp.row
        self.reset()

    @property
    def mechanism(self):
        """The controller's mechanism model: the object held as ``model`` (its older name, still
        there)."""
        return self.model

    def reset(self):
        """Forget everything from previous runs (estimator state, last torque)."""
        self.estimator.reset()
        self._last_tau = np.zeros(self.n)
        if self._fast is not None:
            self._fast.reset()

    def prepare(self, rate_hz, t0=None, t_end=None):
        """Tabulate what can be tabulated for steps at the control instants
        t0 + k/rate_hz, k = 0 … ⌊(t_end − t0)·rate_hz⌋; returns ``self``.

        ``rate_hz`` > 0 Hz; ``t0`` the first control instant (default the reference's
        start); ``t_end`` ≥ t0 the last one (default the reference's end). With the
        C backend (``"c"``, ``"compiled"``) the reference is sampled once on that grid: a
        :meth:`step` on the grid (within 1e-6 of a period, without ``desired``) then reads
        its row. A step at any other time, or with ``desired``, passes its own sample; the
        torques are the same (to 1e-10 relative to max(1, |τ|), the tolerance the C
        backend is held to). The ``"numpy"`` backend checks the
        arguments and tabulates nothing (it stays the readable oracle). A later call, or a
        :func:`~pkmcross.simulation.simulate` run (which tabulates its own grid), replaces
        the table; :meth:`reset` keeps it. A reference without ``tabulate`` is not
        tabulated (every step is then computed in full).

        Raises ``ValueError`` naming the value for a rate that is not a finite number > 0,
        a t0 or t_end that is not finite, t_end < t0, or a grid above
        :data:`~pkmcross.core.grid.MAX_SAMPLES` samples."""
        rate_hz = real("rate_hz", rate_hz, lo=0.0, lo_open=True, what=" > 0 Hz")
        ref = self.reference
        if t0 is None:
            if not hasattr(ref, "t_start"):
                raise InputError(f"t0 is needed: the reference {type(ref).__name__} has no "
                                "t_start")
            t0 = ref.t_start
        t0 = real("t0", t0, what=" of seconds")
        if t_end is None:
            t_end = max(t0, getattr(ref, "t_end", t0))
        t_end = real("t_end", t_end, lo=t0, what=f" >= t0 = {t0:g} s")
        N = int(np.floor((t_end - t0) * rate_hz + 1e-9)) + 1
        if N > MAX_SAMPLES:
            raise InputError(f"rate_hz={rate_hz:g} from t0={t0:g} to t_end={t_end:g} s asks "
                            f"for {N:,} control samples; the limit is {MAX_SAMPLES:,}")
        if self._fast is not None and hasattr(ref, "tabulate"):
            self._fast.tabulate(ref.tabulate(t0 + np.arange(N) / rate_hz), rate_hz)
        return self

    def _terms(self, s: State):
        """(kin, dyn) of the model at s, in weighted platform coordinates."""
        kin, dyn = self.model.kinematics(s), self.model.dynamics(s)
        return weighted_terms(kin, dyn, self._W) if self._weighted else (kin, dyn)

    def _check(self, t, qa, qa_dot):
        """(t, qa, qa_dot, problems): the checked inputs and the refusals, each an
        InputError or InputTypeError (see :func:`refusal`)."""
        problems = []
        try:
            t = real("t", t, what=" of seconds")
        except (InputError, InputTypeError) as e:
            problems.append(e)
            t = float("nan")
        out = []
        for nm, v in (("qa", qa), ("qa_dot", qa_dot)):
            try:
                out.append(real_array(nm, v, (self.n,)))
            except (InputError, InputTypeError) as e:
                problems.append(e)
                out.append(None)
        return t, out[0], out[1], problems

    def step(self, t, qa, qa_dot, desired=None) -> np.ndarray:
        """Joint torques τ (n_dof,) for time t (s) and encoder readings qa, q̇a.

        ``desired``: the reference sample ``(State, q̈a)`` at t when the caller has it (a
        control loop); otherwise the controller samples its reference. Never NaN/Inf:
        invalid input raises ``ValueError`` (default) or, with ``on_bad_input="hold"``,
        returns the previous torque (flagged in :meth:`step_diag`'s diagnostics)."""
        if self._fast is not None:
            return self._fast.step(t, qa, qa_dot, desired)
        return self.step_diag(t, qa, qa_dot, desired)[0]

    def step_diag(self, t, qa, qa_dot, desired=None):
        """``(τ, Diagnostics)`` of one step; see :meth:`step`."""
        if self._fast is not None:
            return self._fast.step_diag(t, qa, qa_dot, desired)
        return self._step_diag_numpy(t, qa, qa_dot, desired)

    def _step_diag_numpy(self, t, qa, qa_dot, desired=None):
        """:meth:`step_diag` on the numpy path, whatever the backend."""
        t, qa, qa_dot, problems = self._check(t, qa, qa_dot)
        if problems:
            if self.on_bad_input == "raise":
                raise refusal(problems)
            return self._hold(t, "; ".join(map(str, problems)))
        try:
            if desired is None:
                desired = self.reference.sample(t)
            tau, diag = self._torque(t, qa, qa_dot, desired[0], desired[1])
        except (ValueError, NumericalError, np.linalg.LinAlgError) as e:
            if self.on_bad_input == "raise":
                raise
            return self._hold(t, f"{type(e).__name__}: {e}")
        if not np.all(np.isfinite(tau)):        # cannot happen by construction; guard anyway
            return self._hold(t, "non-finite torque")
        diag.flags |= FLAG_ESTIMATE_PROJECTED if getattr(self.estimator, "flag", 0) else 0
        if self.torque_limit is not None and np.any(np.abs(tau) > self.torque_limit):
            tau = np.clip(tau, -self.torque_limit, self.torque_limit)
            diag.flags |= FLAG_TORQUE_LIMIT
        diag.t = t
        self._last_tau = tau
        return tau.copy(), diag

    def _hold(self, t, reason):
        return self._last_tau.copy(), Diagnostics(t=t, flags=FLAG_HELD, branch="hold",
                                                  reason=reason)

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):  # pragma: no cover - abstract
        raise NotImplementedError

    def _aux(self, qa, qa_dot, desired, qt_ddot):
        """u = q̈_t + K_d (q̇_t − q̇a) + K_p (q_t − qa), eq. (55)."""
        return qt_ddot + self.Kd @ (desired.qa_dot - qa_dot) + self.Kp @ (desired.qa - qa)


class SingularityCTC(JointController):
    """Computed-torque control through type 2 and LPJTS singularities (paper sec. 3).

    τ = M u + h (eq. 54), u = q̈_t + K_d (q̇_t − q̇a) + K_p (q_t − qa) (eq. 55), with (M, h)
    from :func:`~pkmcross.model.idm.joint_space_type2` (eqs. 43–45 with the blend of
    eq. 38 and the projection of eqs. 49–52), or, when the LPJTS blend is active (σ_p < 1),
    from the LPJTS model (eqs. 20–21 form by default, or the paper's eqs. 24, 46–48). Away
    from both singularities (σ = σ_s = σ_p = 1) both equal the classical model, eq. (12).

    Parameters
    ----------
    mechanism : the controller's own mechanism model (may differ from the plant).
    reference : a :class:`~pkmcross.reference.Reference` (``sample(t)``).
    kp, kd : positive-definite gains, 1/s² and 1/s (scalar, (n,) or (n, n)).
    eps, eps_s : thresholds of eqs. (39) and (52) on 1/κ(A), in (0, 0.5). ``eps_s > eps``
        is accepted with a :class:`ThresholdWarning`: the projection then removes wrench
        in a zone where the model still uses the classical inverse (σ = 1), where that
        wrench is real actuation, not a criterion residual; on the paper's round trip
        ε_s = 0.3 with ε = 0.1 turns a 0.32° peak error into 6.1°.
    eps_p : threshold of eq. (42) on 1/κ(J_d); eps_sp : LPJTS projection threshold
        (default eps_s).
    estimator : ``"desired"`` (platform and passive state from the reference, as in the
        paper's experiment), ``"dgm"`` (from the encoders through the DGM with the branch
        kept continuous), or an estimator object.
    overconstraint : v of eqs. (19)/(25) (n,), default 0 (minimum-norm torque).
    row_scale : weight of the criterion row in the extended equations (35)/(40):
        ``"paper"`` (as printed) or ``"matched"`` (rescaled to the norm of A, resp. J_d).
    lpjts_form : ``"eq20"`` (default: eqs. 20–21 with the projection on τ_d, minimum-norm
        λ2; see :func:`~pkmcross.model.idm.joint_space_lpjts_lambda`) or ``"eq24"`` (the
        paper's eqs. 24, 46–48: projection on the passive efforts, minimum-norm τ).
    on_bad_input : ``"raise"`` or ``"hold"`` (see :meth:`step`).
    torque_limit : optional actuator limit (scalar or (n,)), applied by the controller
        itself and flagged (FLAG_TORQUE_LIMIT) when it clips.
    backend : ``"numpy"``, ``"c"`` (the C library's step; ``"compiled"`` is the same) or
        None (the C step where it can run, see
        :func:`~pkmcross.control.compiled.choose_backend`).

    Real time: ``ctrl.prepare(rate_hz, t0=...)`` once, then ``ctrl.step(t, qa, qa_dot)`` at
    t = t0 + k/rate_hz reads the reference sample and, with the ``desired`` estimator, M
    and h from a table (the README's on-grid figure); other times are computed in full,
    with the same torques (:meth:`~JointController.prepare`).

    Raises
    ------
    ValueError at construction for non-numeric or non-positive-definite gains, thresholds
    outside (0, 0.5), or an unknown option.
    """

    compiled_kind = "singular"  # the kernel law of its compiled twin

    name = "singular"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, reference, kp, kd, eps=0.1, eps_s=0.1, eps_p=0.1, eps_sp=None,
                 estimator="desired", overconstraint=None, on_bad_input="raise",
                 row_scale="paper", lpjts_form="eq20", torque_limit=None, backend=None):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                                 f"{type(mechanism).__name__}")
        n = mechanism.n_dof
        if lpjts_form not in ("eq24", "eq20"):
            raise InputError(f"lpjts_form must be 'eq24' or 'eq20', got {lpjts_form!r}")
        self.lpjts_form = lpjts_form
        if row_scale not in ("paper", "matched"):
            raise InputError(f"row_scale must be 'paper' or 'matched', got {row_scale!r}")
        self.row_scale = row_scale
        self.Kp = gain_matrix("kp", kp, n)
        self.Kd = gain_matrix("kd", kd, n)
        self.eps = _threshold("eps", eps)
        self.eps_s = _threshold("eps_s", eps_s)
        self.eps_p = _threshold("eps_p", eps_p)
        self.eps_sp = _threshold("eps_sp", self.eps_s if eps_sp is None else eps_sp)
        if self.eps_s > self.eps:
            warnings.warn(f"eps_s={self.eps_s:g} > eps={self.eps:g}: the projection of eq. (52) "
                          "acts where the model still uses the classical inverse and removes "
                          "real actuation (tracking degrades; the paper uses eps_s = eps)",
                          ThresholdWarning, stacklevel=2)
        self.v = None if overconstraint is None else real_array("overconstraint", overconstraint, (n,))
        super().__init__(mechanism, reference, estimator, on_bad_input, torque_limit, backend)

    def model_terms(self, s: State):
        """(M, h, Diagnostics) of the inverse dynamic model at estimated state ``s``."""
        kin, dyn = self._terms(s)
        n = self.n
        svd_A = np.linalg.svd(kin.A)
        ikA = inv_cond_sv(svd_A[1])
        ikJ = inv_cond_sv(np.linalg.svd(kin.Jd, compute_uv=False)) if kin.Jd.size else 1.0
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
        u = self._aux(qa, qa_dot, desired, qt_ddot)
        s = self.estimator.estimate(t, qa, qa_dot, desired)
        M, h, d = self.model_terms(s)
        if d.branch == "type2":
            W, w0, vn = d.__dict__.pop("_wparts")
            w = W @ u + w0
            nw = np.linalg.norm(w)
            d.criterion_residual = float(abs(vn @ w) / nw) if nw > 0 else 0.0
        d.u = u
        return M @ u + h, d


class ClassicalCTC(JointController):
    """Computed-torque control on the classical inverse dynamic model, eq. (12).

    Same law and estimator as :class:`SingularityCTC`; A⁻¹ and J_d⁻¹ are formed (with
    singular values floored at ``rcond``·e_max so the output stays finite), so its torque
    grows without bound near a type 2 or LPJTS singularity.

    Real time: after ``ctrl.prepare(rate_hz, t0=...)`` a step at t0 + k/rate_hz reads the
    reference sample from a table (M, h are still evaluated: with an estimated state they
    are not functions of time only); other times sample the reference, with the same
    torques (:meth:`~JointController.prepare`).
    """

    compiled_kind = "classical"  # the kernel law of its compiled twin

    name = "classic"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, reference, kp, kd, estimator="desired", rcond=1e-12,
                 on_bad_input="raise", torque_limit=None, backend=None):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                                 f"{type(mechanism).__name__}")
        n = mechanism.n_dof
        self.Kp = gain_matrix("kp", kp, n)
        self.Kd = gain_matrix("kd", kd, n)
        self.rcond = real("rcond", rcond, lo=0.0, hi=1.0, lo_open=True, hi_open=True)
        super().__init__(mechanism, reference, estimator, on_bad_input, torque_limit, backend)

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):
        u = self._aux(qa, qa_dot, desired, qt_ddot)
        s = self.estimator.estimate(t, qa, qa_dot, desired)
        kin, dyn = self._terms(s)
        M, h = joint_space_classical(kin, dyn, self.n, self.rcond)
        ikA = inv_cond_sv(np.linalg.svd(kin.A, compute_uv=False))
        ikJ = inv_cond_sv(np.linalg.svd(kin.Jd, compute_uv=False)) if kin.Jd.size else 1.0
        d = Diagnostics(inv_kappa_A=ikA, inv_kappa_Jd=ikJ, x_est=s.x, x_dot_est=s.x_dot, u=u,
                        branch="classical")
        tau = M @ u + h
        big = np.finfo(float).max / 1e10                 # keep finite whatever the scale
        return np.clip(tau, -big, big), d


class PDFriction(JointController):
    """PD control with model compensation of friction (and velocity terms c_a).

    τ = K_p (q_t − qa) + K_d (q̇_t − q̇a) + c_a(desired state); K_p in N·m/rad, K_d in
    N·m·s/rad (per actuated-joint unit). With the identified five-bar model c_a is the
    friction of eq. (58).

    Real time: after ``ctrl.prepare(rate_hz, t0=...)`` a step at t0 + k/rate_hz reads the
    reference sample from a table; other times sample the reference, with the same torques
    (:meth:`~JointController.prepare`).
    """

    compiled_kind = "pd"  # the kernel law of its compiled twin

    name = "pd"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism, reference, kp, kd, on_bad_input="raise", torque_limit=None,
                 backend=None):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism (e.g. FiveBar.ls2n()), got "
                                 f"{type(mechanism).__name__}")
        n = mechanism.n_dof
        self.Kp = gain_matrix("kp", kp, n)
        self.Kd = gain_matrix("kd", kd, n)
        super().__init__(mechanism, reference, "desired", on_bad_input, torque_limit, backend)

    def _torque(self, t, qa, qa_dot, desired, qt_ddot):
        dyn = self.model.dynamics(desired)
        d = Diagnostics(x_est=desired.x, x_dot_est=desired.x_dot, u=np.zeros(self.n), branch="pd")
        return (self.Kp @ (desired.qa - qa) + self.Kd @ (desired.qa_dot - qa_dot) + dyn.ca, d)
