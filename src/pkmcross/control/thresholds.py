"""A formal choice of the thresholds ε (eq. 39), ε_s (eq. 52), ε_p (eq. 42) and ε_sp.

The derivation is in ``docs/thresholds.md`` (equations T1–T12 there); this module computes
what it predicts and the rule it turns into. Everything is evaluated along the reference,
sample by sample on the control grid, with the controller's own model code
(:mod:`pkmcross.model.idm`) at the reference state — what
:class:`~pkmcross.control.SingularityCTC` does with the paper's ``"desired"`` estimator.

Per control sample t_k:

* The commanded torque (eq. 54) is τ = M(σ, σ_s) u + h(σ, σ_s), u = q̈_t + v (eq. 55). M and
  h are **bilinear** in the blends — eq. (38) is affine in σ (eq. 41 in σ_p) and the
  projection P = I − (1 − σ_s) v_n v_nᵀ affine in σ_s — so the model evaluated at the four
  corners (σ, σ_s) ∈ {0, 1}² gives them for every threshold (T1).
* The mechanism's forward dynamics q̈a = F τ + f (eqs. 6–11 with 26–27; a KKT system that
  stays regular at a type 2 singularity) says what that torque really does. The **model
  error** is the acceleration the model fails to produce, δ = q̈a − u = δ_0 + D v with
  D = F M − I and δ_0 = F (M q̈_t + h) + f − q̈_t (T2). On the classical model
  (σ = σ_s = σ_p = 1) δ = 0 exactly; below 2ε it is the extended equation's error (T4),
  under the projection the wrench it discards (T6).
* The error dynamics are ë + K_d ė + K_p e = −δ (T7). Sampled (zero-order hold, the sensor's
  velocity estimate) and driven by δ_0 and D they give the *nominal* error; driven by the
  sensitivity S_p of the forward dynamics to each dynamic parameter, the signed responses
  whose worst case over the parameter box (relative error ≤ ``model_error``) bounds the
  *random* error and feedback (T8); sensor noise adds to the feedback (T9). A given
  ``tracking_error`` replaces T8 by a box.
* The **torque excess** over the reference's exact minimum-norm torque τ_ref is bounded by
  X = |M q̈_t + h + M v_nom − τ_ref| + (worst case of |M v| over the random part) (T10): the
  classical inverse amplifies the feedback by M ~ 1/σ_min(A)² near the singularity, the
  blend and the projection cap it.

The rule (:func:`choose_thresholds`, T11): ε_s = ε/2 and ε_sp = ε_p/2 — the projection then
acts only where the extended equation has fully replaced the classical one (σ = 0), on a
criterion residual, never on real actuation — and ε the smallest candidate for which the
torque budget holds with the random feedback scaled by ``safety``, every blend ramp spans
at least ``samples_per_blend`` control periods and the nominal error stays bounded; ε_p
likewise for an LPJTS reference. The other singularity's pair keeps its blend off.

Math only: no I/O. SI units; joint units are rad (revolute) or m (prismatic), efforts N·m
or N.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np
from scipy.special import ndtri

from pkmcross.core.checks import positive_int, real, real_array
from pkmcross.core.errors import InputError, InputTypeError, NumericalError
from pkmcross.model.forward import forward_dynamics
from pkmcross.model.idm import (inv_cond_sv, joint_space_lpjts, joint_space_lpjts_lambda,
                                joint_space_type2, weighted_terms)
from pkmcross.model.mechanism import Dynamics, Kinematics, Mechanism

__all__ = ["ThresholdPrediction", "ThresholdChoice", "ThresholdTables", "threshold_tables",
           "predict_thresholds", "choose_thresholds",
           "forward_dynamics", "exact_torque", "error_kernels", "DEFAULT_CANDIDATES",
           "MAX_SAMPLES", "ASSUMPTIONS", "NOISE_RISK", "MAX_MODEL_ERROR",
           "model_error_refusal"]

#: candidate values of ε (and ε_p) the rule tries, smallest first
DEFAULT_CANDIDATES = tuple(float(v) for v in np.round(np.geomspace(0.005, 0.45, 25), 5))
#: largest control grid a prediction accepts (work and memory grow with it)
MAX_SAMPLES = 200_000
#: 1/κ below which the classical inverse (the σ = 1 corner) is not formed: every admissible
#: threshold weighs it by 0 there
_IK_FLOOR = 1e-6
#: a nominal error beyond this (joint units) is reported as divergence
_DIVERGED = 10.0
#: relative step of the parameter sensitivities (central differences)
_H = 1e-4
#: probability that the largest sensor-noise sample of a run exceeds the level used
NOISE_RISK = 0.01
#: largest relative parameter error the predictions accept (exclusive). With every
#: parameter of the plant within ±ρ of the model's, the model's inverse inertia is off by
#: up to ρ' = ρ/(1 − ρ) (T8), so the computed torque leaves an acceleration error
#: η = E u + …, ‖E‖ = ‖M⁻¹M̂ − I‖ ≤ ρ'. Computed-torque control is robust — its outer
#: loop can bound η by a fraction of the command, the premise of the linear error dynamics
#: (T7) and of the first-order bounds (T8–T10) — only while ‖E‖ ≤ α < 1 (the classical
#: condition of robust inverse dynamics, e.g. Spong, Hutchinson & Vidyasagar, Robot
#: Modeling and Control, sec. 8.4): ρ' < 1, i.e. ρ < 0.5. Beyond it the model error can be
#: as large as the command itself and the predicted bounds are meaningless (765° of
#: "error bound" at ρ = 0.99 on paper-table2; 7.4° at 0.49).
MAX_MODEL_ERROR = 0.5


def model_error_refusal(name, rho) -> str:
    """Why a relative parameter error ρ ≥ :data:`MAX_MODEL_ERROR` is refused (``name``: the
    argument or flag)."""
    return (f"{name} {rho:g} is beyond what the rule can predict: with every dynamic "
            f"parameter off by up to ±{rho:.0%} the model's inverse inertia may be off by "
            f"ρ/(1 − ρ) = {rho / (1 - rho):.0%} (docs/thresholds.md, T8), and computed-torque "
            f"control is robust only while that is below 100 % (‖M⁻¹M̂ − I‖ < 1, the classical "
            f"condition of robust inverse dynamics), i.e. {name} < {MAX_MODEL_ERROR:g}; "
            "beyond it the model error can cancel the feedback and the first-order bounds "
            "mean nothing. Identify the parameters better: the rule needs them within "
            f"±{MAX_MODEL_ERROR:.0%}")


# ----------------------------------------------------------------------------- dynamics
# the forward dynamics (F, f) is pkmcross.model.forward's, used here

def exact_torque(kin: Kinematics, dyn: Dynamics, qa_ddot, qd_ddot, x_ddot, rtol: float = 1e-10):
    """The minimum-norm torque producing the given accelerations (eqs. 6–8), (n,).

    τ = τ_a − Bᵀλ1 − J_aᵀλ2 with Aᵀλ1 − J_xᵀλ2 = w_x and J_dᵀλ2 = τ_d (eq. 6 with J_aᵀλ2,
    see DESIGN.md). Off singularities λ is unique (eq. 12); on one, the multipliers have a
    one-dimensional kernel (the overconstraint, eqs. 19/25) along which τ is chosen of least
    norm, as eq. (18) does. Accelerations that violate the criterion are met in the least
    squares sense.
    """
    n, nd = kin.B.shape[0], kin.Jd.shape[0]
    q = np.concatenate([np.asarray(qa_ddot, float), np.asarray(qd_ddot, float)])
    tau_a, tau_d = dyn.Ma @ q + dyn.ca, dyn.Md @ q + dyn.cd
    w_x = dyn.Mx @ np.asarray(x_ddot, float) + dyn.cx
    S = np.block([[kin.A.T, -kin.Jx.T], [np.zeros((nd, n)), kin.Jd.T]])
    r = np.concatenate([w_x, tau_d])
    G = -np.hstack([kin.B.T, kin.Ja.T])
    U, e, Vt = np.linalg.svd(S)
    keep = e > rtol * e[0]
    lam = Vt[keep].T @ ((U[:, keep].T @ r) / e[keep])
    tau = tau_a + G @ lam
    null = Vt[~keep].T
    if null.shape[1]:
        GN = G @ null
        tau = tau + GN @ np.linalg.lstsq(GN, -tau, rcond=None)[0]
    return tau


def error_kernels(kp, kd, T: float, N: int, signed: bool = False):
    """``(K, Kd)`` (N, n): the control-period integrals of |g| and |ġ|, g the impulse
    response of the error dynamics ë + k_d ė + k_p e = −δ (per joint, diagonal gains):
    ``K[m] ≈ ∫ |g|`` over [mT, (m+1)T] (midpoint rule), so that |e(t_k)| ≤ Σ_{i<k}
    K[k−1−i] |δ_i| for δ held over each period (T8). ∫₀^∞ |g| = 1/k_p when ζ ≥ 1.
    With ``signed``, the integrals of g and ġ themselves (e = −Σ K δ)."""
    kp, kd = np.atleast_1d(kp).astype(float), np.atleast_1d(kd).astype(float)
    s = (np.arange(N) + 0.5) * T
    K = np.empty((N, kp.size))
    Kd = np.empty((N, kp.size))
    for j, (p, d) in enumerate(zip(kp, kd)):
        disc = d * d - 4 * p
        if abs(disc) <= 1e-9 * d * d:                      # critically damped
            r = -d / 2
            g, gd = s * np.exp(r * s), (1 + r * s) * np.exp(r * s)
        elif disc > 0:                                       # two real poles
            r1, r2 = (-d + math.sqrt(disc)) / 2, (-d - math.sqrt(disc)) / 2
            e1, e2 = np.exp(r1 * s), np.exp(r2 * s)
            g, gd = (e1 - e2) / (r1 - r2), (r1 * e1 - r2 * e2) / (r1 - r2)
        else:                                                # complex pair
            a, b = d / 2, math.sqrt(-disc) / 2
            ea = np.exp(-a * s)
            g, gd = ea * np.sin(b * s) / b, ea * (b * np.cos(b * s) - a * np.sin(b * s)) / b
        K[:, j], Kd[:, j] = (g * T, gd * T) if signed else (np.abs(g) * T, np.abs(gd) * T)
    return K, Kd


def _causal_conv(K, d, nonneg=True):
    """Σ_{i<k} K[k−1−i] d_i along axis 0 (K (N, n) against d (N, n) or (N, P, n)); zero at
    k = 0. ``nonneg``: both factors are ≥ 0, clip the FFT's round-off."""
    N = d.shape[0]
    out = np.zeros_like(d, dtype=float)
    if N < 2:
        return out
    L = 1 << int(math.ceil(math.log2(2 * N)))
    fk = np.fft.rfft(K[:N - 1], L, axis=0)
    if d.ndim == 3:
        fk = fk[:, None, :]
    fd = np.fft.rfft(d[:N - 1], L, axis=0)
    c = np.fft.irfft(fk * fd, L, axis=0)[:N - 1]
    out[1:] = np.maximum(c, 0.0) if nonneg else c
    return out


# ----------------------------------------------------------------------------- tables
def _blend(x, eps):
    """Eqs. (39), (42), (52) vectorised: clip(1/(κε) − 1, 0, 1) on x = 1/κ."""
    return np.clip(np.asarray(x, float) / eps - 1.0, 0.0, 1.0)


def _bilinear(C, a, b):
    """Σ over the corners (i, j) ∈ {0, 1}² of C[:, i, j] weighted (a or 1−a)(b or 1−b);
    corners of zero weight never contribute (they may hold NaN where not formed)."""
    shape = a.shape + (1,) * (C.ndim - 3)
    a, b = a.reshape(shape), b.reshape(shape)
    out = np.zeros(C.shape[:1] + C.shape[3:])
    for i, wa in ((0, 1 - a), (1, a)):
        for j, wb in ((0, 1 - b), (1, b)):
            w = wa * wb
            c = C[:, i, j]
            out = out + np.where(w > 0, w * np.nan_to_num(c), 0.0)
            out = out + np.where((w > 0) & np.isnan(c), np.nan, 0.0)
    return out


@dataclass(frozen=True)
class ThresholdTables:
    """What a prediction needs along the reference, computed once for every threshold
    (:func:`threshold_tables`): the reference and the model on the control grid. Pass it as
    ``tables=`` to :func:`predict_thresholds` to predict many thresholds without
    tabulating again; it is refused there when it was made for another mechanism,
    reference, rate, LPJTS form, row scaling, LPJTS range or parameter set."""

    t: np.ndarray
    qa: np.ndarray
    qa_dot: np.ndarray
    qa_ddot: np.ndarray
    inv_kappa_A: np.ndarray
    inv_kappa_Jd: np.ndarray
    MT: np.ndarray       # (N, 2, 2, n, n) type 2 model at the (σ, σ_s) corners
    hT: np.ndarray
    MP: np.ndarray       # LPJTS model at the (σ_p, σ_sp) corners (NaN where not formed)
    hP: np.ndarray
    F: np.ndarray        # (N, n, n) forward dynamics q̈a = F τ + f
    f: np.ndarray
    tau_ref: np.ndarray  # (N, n)
    S: np.ndarray        # (N, P, n) ∂q̈a/∂ln p at τ_ref for each perturbed parameter
    parameters: tuple
    kind: str
    # what the tables were made for (checked by predict_thresholds(tables=...))
    mechanism: object = field(default=None, repr=False, compare=False)
    reference: object = field(default=None, repr=False, compare=False)
    rate_hz: float = float("nan")
    lpjts_form: str = ""
    row_scale: str = ""
    lp_limit: float = 0.0


    def model(self, sigma, sigma_s, lpjts: bool = False):
        """(M, h) of the controller's torque τ = M u + h at every sample for the blend
        factors ``sigma``, ``sigma_s`` ((N,) or scalars): the type 2 model's corners, or
        (``lpjts``) the LPJTS model's, interpolated bilinearly (NaN where not tabulated)."""
        N = self.t.size
        a = np.broadcast_to(np.asarray(sigma, float), (N,))
        b = np.broadcast_to(np.asarray(sigma_s, float), (N,))
        C, c = (self.MP, self.hP) if lpjts else (self.MT, self.hT)
        return _bilinear(C, a, b), _bilinear(c, a, b)

    def sigma(self, eps):
        """σ of eq. (39) along the reference for threshold ``eps`` (1 outside the blend)."""
        return _blend(self.inv_kappa_A, eps)


#: the previous name of the tables' type
_Tables = ThresholdTables


def _sensitive_parameters(mechanism, names):
    """The dynamic parameters whose relative error is propagated: ``names``, or every one
    the mechanism lists whose scaling changes it (the nonzero ones)."""
    listed = tuple(getattr(mechanism, "dynamic_parameter_names", ()))
    if names is None:
        out = []
        for p in listed:
            try:
                if mechanism.scaled({p: 2.0}) != mechanism:
                    out.append(p)
            except (ValueError, NotImplementedError):
                pass
        return tuple(out)
    if isinstance(names, str):
        names = (names,)
    names = tuple(names)
    unknown = [p for p in names if p not in listed]
    if unknown:
        raise InputError(f"parameters must be names of {type(mechanism).__name__}'s dynamic "
                        f"parameters {list(listed)}, got unknown {unknown}")
    return names


def _tables(mechanism, reference, rate_hz, lpjts_form, row_scale, lp_limit,
            parameters=()) -> _Tables:
    """Tabulate the reference on the control grid and the model there: the corners of the
    type 2 model; those of the LPJTS model where 1/κ(J_d) < 2·``lp_limit``; the forward
    dynamics; the reference's exact torque; the sensitivities to ``parameters``."""
    t0, t1 = float(reference.t_start), float(reference.t_end)
    N = int(math.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    if N > MAX_SAMPLES:
        raise InputError(f"rate_hz={rate_hz:g} over the reference's {t1 - t0:g} s asks for "
                        f"{N:,} control samples; a prediction takes at most {MAX_SAMPLES:,}")
    t = t0 + np.arange(N) / rate_hz
    tab = reference.tabulate(t)
    n, nd = mechanism.n_dof, mechanism.n_d
    W = np.asarray(mechanism.x_weights, float)
    weighted = not np.all(W == 1.0)
    kind = getattr(reference, "kind", "type2")
    MT, hT = np.full((N, 2, 2, n, n), np.nan), np.full((N, 2, 2, n), np.nan)
    MP, hP = np.full((N, 2, 2, n, n), np.nan), np.full((N, 2, 2, n), np.nan)
    F, f = np.empty((N, n, n)), np.empty((N, n))
    ikA, ikJ, tau_ref = np.empty(N), np.ones(N), np.empty((N, n))
    S = np.zeros((N, len(parameters), n))
    perturbed = [(mechanism.scaled({p: 1 + _H}), mechanism.scaled({p: 1 - _H}))
                 for p in parameters]
    lp_fn = joint_space_lpjts_lambda if lpjts_form == "eq20" else joint_space_lpjts
    for k in range(N):
        s, qdd = tab.sample(k)
        kin0, dyn0 = mechanism.kinematics(s), mechanism.dynamics(s)
        kin, dyn = weighted_terms(kin0, dyn0, W) if weighted else (kin0, dyn0)
        svd = np.linalg.svd(kin.A)
        ikA[k] = inv_cond_sv(svd[1])
        if nd:
            ikJ[k] = inv_cond_sv(np.linalg.svd(kin.Jd, compute_uv=False))
        for i in (0, 1):
            if i == 1 and ikA[k] < _IK_FLOOR:
                continue
            for j in (0, 1):
                try:
                    MT[k, i, j], hT[k, i, j], _ = joint_space_type2(
                        kin, dyn, n, float(i), float(j), row_scale=row_scale, svd_A=svd)
                except np.linalg.LinAlgError:     # J_d singular: the LPJTS branch serves there
                    pass
        if nd and ikJ[k] < 2 * lp_limit:
            for i in (0, 1):
                if i == 1 and ikJ[k] < _IK_FLOOR:
                    continue
                for j in (0, 1):
                    MP[k, i, j], hP[k, i, j], _ = lp_fn(kin, dyn, n, float(i), float(j),
                                                        row_scale=row_scale)
        F[k], f[k] = forward_dynamics(kin0, dyn0)
        tau_ref[k] = exact_torque(kin0, dyn0, qdd, tab.qd_ddot[k], tab.x_ddot[k])
        for m, (mp, mm) in enumerate(perturbed):
            Fp, fp = forward_dynamics(kin0, mp.dynamics(s))
            Fm, fm = forward_dynamics(kin0, mm.dynamics(s))
            S[k, m] = ((Fp - Fm) @ tau_ref[k] + fp - fm) / (2 * _H)
    arrays = (t, np.array(tab.qa), np.array(tab.qa_dot), np.array(tab.qa_ddot), ikA, ikJ, MT,
              hT, MP, hP, F, f, tau_ref, S)
    for a in arrays:
        a.flags.writeable = False
    return ThresholdTables(*arrays, tuple(parameters), kind, mechanism=mechanism,
                           reference=reference, rate_hz=float(rate_hz), lpjts_form=lpjts_form,
                           row_scale=row_scale, lp_limit=float(lp_limit))


# ----------------------------------------------------------------------------- inputs
@dataclass(frozen=True)
class _Bounds:
    """The validated quantities a user knows or bounds (SI, joint units)."""

    kp: np.ndarray
    kd: np.ndarray
    rate_hz: float
    tracking_error: np.ndarray | None
    velocity_error: np.ndarray | None
    model_error: float
    parameters: tuple
    torque_budget: np.ndarray | None
    position_noise: float       # std of a reading, quantisation included
    velocity_noise: float       # std of the velocity estimate's noise
    velocity: str               # "true" or "difference"
    delay: bool
    safety: float
    samples_per_blend: int
    lpjts_form: str
    row_scale: str

    def to_json(self) -> dict:
        def v(a):
            return None if a is None else np.asarray(a).tolist()
        return {"kp": v(self.kp), "kd": v(self.kd), "rate_hz": self.rate_hz,
                "tracking_error": v(self.tracking_error), "velocity_error": v(self.velocity_error),
                "model_error": self.model_error, "parameters": list(self.parameters),
                "torque_budget": v(self.torque_budget),
                "position_noise_std": self.position_noise,
                "velocity_noise_std": self.velocity_noise, "velocity": self.velocity,
                "delay": self.delay, "safety": self.safety,
                "samples_per_blend": self.samples_per_blend, "lpjts_form": self.lpjts_form,
                "row_scale": self.row_scale}


def _positive_vector(name, value, n, unit, allow_none=True):
    if value is None and allow_none:
        return None
    if isinstance(value, numbers.Real) and not isinstance(value, (bool, np.bool_)):
        v = real(name, value, lo=0.0, lo_open=True, what=f" > 0 {unit}")
        return np.full(n, v)
    arr = real_array(name, value)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise InputError(f"{name} must be a number > 0 {unit} or ({n},) of them, got shape "
                        f"{arr.shape} ({value!r})")
    if np.any(arr <= 0):
        raise InputError(f"{name} must be > 0 {unit}, got {value!r}")
    return arr


def _sensor_terms(sensor, rate_hz):
    """(position noise std, velocity-noise std, velocity mode, delay) of a sensor
    description (any object with SensorModel's attributes; None = ideal encoders giving the
    true velocity)."""
    if sensor is None:
        return 0.0, 0.0, "true", False
    need = ("noise_std", "step", "velocity", "velocity_noise_std", "delay")
    missing = [a for a in need if not hasattr(sensor, a)]
    if missing:
        raise InputError(f"sensor must describe the encoders like pkmcross.simulation."
                        f"SensorModel (attributes {', '.join(need)}); "
                        f"{type(sensor).__name__} lacks {', '.join(missing)}")
    noise = real("sensor.noise_std", sensor.noise_std, lo=0.0)
    step = real("sensor.step", sensor.step, lo=0.0)
    sd = math.sqrt(noise ** 2 + step ** 2 / 12.0)             # quantisation: uniform ±step/2
    if sensor.velocity == "difference":                       # backward difference of readings
        return sd, math.sqrt(2.0) * sd * rate_hz, "difference", bool(sensor.delay)
    if sensor.velocity == "true":
        vn = real("sensor.velocity_noise_std", sensor.velocity_noise_std, lo=0.0)
        return sd, vn, "true", bool(sensor.delay)
    raise InputError(f"sensor.velocity must be 'difference' or 'true', got {sensor.velocity!r}")


def _check_common(mechanism, reference, *, tracking_error, velocity_error, model_error,
                  parameters, torque_budget, rate_hz, sensor, kp, kd, safety,
                  samples_per_blend, lpjts_form, row_scale) -> _Bounds:
    if not isinstance(mechanism, Mechanism):
        raise InputTypeError(f"mechanism must be a Mechanism (the controller's model, e.g. "
                             f"FiveBar.ls2n()), got {type(mechanism).__name__}")
    if reference is None or not all(hasattr(reference, a) for a in
                                    ("tabulate", "t_start", "t_end", "mechanism")):
        raise InputTypeError("reference must be a reference trajectory (e.g. paper_table2(robot)), "
                         f"got {type(reference).__name__}")
    kind = getattr(reference, "kind", "type2")
    if kind not in ("type2", "lpjts"):
        raise InputError(f"reference.kind must be 'type2' or 'lpjts', got {kind!r}")
    n = mechanism.n_dof
    if reference.mechanism.n_dof != n:
        raise InputError(f"the mechanism has {n} actuators but the reference was planned on one "
                        f"with {reference.mechanism.n_dof}")
    rate_hz = real("rate_hz", rate_hz, lo=0.0, lo_open=True, what=" > 0 Hz")
    kp = _positive_vector("kp", kp, n, "1/s²", allow_none=False)
    kd = _positive_vector("kd", kd, n, "1/s", allow_none=False)
    unit = "/".join(dict.fromkeys(mechanism.joint_units))
    te = _positive_vector("tracking_error", tracking_error, n, unit)
    ve = _positive_vector("velocity_error", velocity_error, n, f"{unit}/s")
    if ve is not None and te is None:
        raise InputError("velocity_error needs tracking_error (without it both are predicted "
                        "from model_error)")
    rho = real("model_error", model_error, lo=0.0, hi=1.0, hi_open=True,
               what=" in [0, 1) (relative error of the dynamic parameters)")
    if rho >= MAX_MODEL_ERROR:
        raise InputError(model_error_refusal("model_error", rho))
    names = _sensitive_parameters(mechanism, parameters) if te is None and rho > 0 else ()
    tb = _positive_vector("torque_budget", torque_budget, n, "N·m (N for a prismatic joint)")
    safety = real("safety", safety, lo=1.0, what=" >= 1 (factor on the random feedback)")
    spb = positive_int("samples_per_blend", samples_per_blend)
    if lpjts_form not in ("eq20", "eq24"):
        raise InputError(f"lpjts_form must be 'eq20' or 'eq24', got {lpjts_form!r}")
    if row_scale not in ("paper", "matched"):
        raise InputError(f"row_scale must be 'paper' or 'matched', got {row_scale!r}")
    pn, vn, vel, delay = _sensor_terms(sensor, rate_hz)
    return _Bounds(kp, kd, rate_hz, te, ve, rho, names, tb, pn, vn, vel, delay, safety, spb,
                   lpjts_form, row_scale)


def _threshold(name, v):
    return real(name, v, lo=0.0, hi=0.5, lo_open=True, hi_open=True,
                what=f" in (0, 0.5) (1/κ ≤ 1, and σ = 1 needs 1/κ > 2·{name})")


# ----------------------------------------------------------------------------- prediction
@dataclass(frozen=True)
class ThresholdPrediction:
    """What the model predicts along the reference for one set of thresholds.

    Arrays are over the control grid t (N,), s; n actuated joints. Joint units: rad (m for a
    prismatic joint); efforts N·m (N); accelerations joint units/s².

    Attributes
    ----------
    eps, eps_s, eps_p, eps_sp : the thresholds of eqs. (39), (52), (42) and of the LPJTS
        projection.
    t : (N,) s. inv_kappa_A, inv_kappa_Jd : (N,) 1/κ(A) (weighted coordinates) and
        1/κ(J_d) at the reference state. sigma, sigma_s, sigma_p, sigma_sp : (N,) blends.
    branch : (N,) int, 1 where the type 2 model serves, 2 the LPJTS one (σ_p < 1).
    tau_ref : (N, n) the exact minimum-norm torque of the reference.
    tau_nominal : (N, n) the commanded torque along the nominal run (T7).
    torque_excess : (N, n) X ≥ |τ − τ_ref| for any random feedback within v̄ (T10).
    model_error : (N, n) Δ ≥ |q̈a − u|, the acceleration the model fails to produce (T2).
    nominal_error : (N, n) the signed tracking error of the sampled loop on an exact model
        with noise-free encoders: zero-order hold, velocity estimate and thresholds (T7).
    threshold_error : (N, n) the part of nominal_error the thresholds cause: nominal_error
        minus the same loop on the exact (classical) inverse dynamics.
    assumed_error : (N, n) e_b, the random error bound: given, or from the parameter
        sensitivities and ``model_error`` (T8).
    error_bound : (N, n) |nominal_error| + e_b + |g| ∗ (|D| v̄): a bound on the tracking
        error, the last term for the random feedback the model fails to execute (T9).
    feedback : (N, n) v̄, the bound on the random feedback (position, velocity, noise).
    feedback_nominal : (N, n) the feedback along the nominal run, v_nom; the bounds hold for
        any feedback in v_nom ± v̄ (and are attained at its corners).
    peak_torque : (n,) max_t |τ_ref| + |τ_nominal − τ_ref| + safety·|M| v̄.
    torque_step : largest |τ_nominal(t_{k+1}) − τ_nominal(t_k)| along the reference.
    samples_per_blend : fewest control periods any ramp of an active blend spans (inf when
        no blend is active).
    bounded : whether the nominal error stays below 10 joint units.
    """

    eps: float
    eps_s: float
    eps_p: float
    eps_sp: float
    t: np.ndarray
    inv_kappa_A: np.ndarray
    inv_kappa_Jd: np.ndarray
    sigma: np.ndarray
    sigma_s: np.ndarray
    sigma_p: np.ndarray
    sigma_sp: np.ndarray
    branch: np.ndarray
    tau_ref: np.ndarray
    tau_nominal: np.ndarray
    torque_excess: np.ndarray
    model_error: np.ndarray
    nominal_error: np.ndarray
    threshold_error: np.ndarray
    assumed_error: np.ndarray
    error_bound: np.ndarray
    feedback: np.ndarray
    feedback_nominal: np.ndarray
    peak_torque: np.ndarray
    torque_step: float
    samples_per_blend: float
    bounded: bool

    def summary(self) -> dict:
        """Plain-data peaks of the prediction (JSON-ready)."""
        spb = self.samples_per_blend
        return {"eps": self.eps, "eps_s": self.eps_s, "eps_p": self.eps_p, "eps_sp": self.eps_sp,
                "peak_torque": self.peak_torque.tolist(),
                "peak_torque_excess": self.torque_excess.max(axis=0).tolist(),
                "peak_model_error": self.model_error.max(axis=0).tolist(),
                "peak_nominal_error": np.abs(self.nominal_error).max(axis=0).tolist(),
                "peak_threshold_error": np.abs(self.threshold_error).max(axis=0).tolist(),
                "peak_assumed_error": self.assumed_error.max(axis=0).tolist(),
                "peak_error_bound": self.error_bound.max(axis=0).tolist(),
                "torque_step": self.torque_step,
                "samples_per_blend": spb if np.isfinite(spb) else None,
                "bounded": self.bounded}


def _loop(tb: _Tables, b: _Bounds, D, w, ref_cols):
    """The sampled closed loop linearised about the reference (T7), from e = ė = 0, for a
    batch of inputs w (N, m, n); the columns flagged in ``ref_cols`` (m,) also carry the
    reference's own sampling terms.

    Over each period the controller holds u_k = q̈_t(t_k) + v_k, v_k = K_p e_m + K_d ė_m from
    the *measured* errors (the encoder reading one period late with ``delay``; ė_m from the
    backward difference of the readings with ``velocity="difference"``, 0 at the first
    sample), and the mechanism produces q̈a = u_k + δ_k, δ_k = w_k + D_k v_k. With q̈_t linear
    over the period,

        ë = q̈_t(t) − q̈a = −v_k − δ_k + (q̈_t,k+1 − q̈_t,k)(t − t_k)/T,

    integrated exactly. Returns (e, ė, v), each (N, m, n); a diverging column is clipped at
    ±_DIVERGED from there on.
    """
    T = 1.0 / b.rate_hz
    N, m, n = w.shape
    r = np.asarray(ref_cols, float)[:, None]
    q, qd, qdd = tb.qa, tb.qa_dot, tb.qa_ddot
    E, Ed, V = np.zeros((N, m, n)), np.zeros((N, m, n)), np.zeros((N, m, n))
    e, ed = np.zeros((m, n)), np.zeros((m, n))
    prev = None
    gone = np.full(m, -1)                                  # the sample a column diverged at
    sign = np.zeros((m, n))
    for k in range(N):
        E[k], Ed[k] = e, ed
        j = k - 1 if (b.delay and k > 0) else k
        reading = r * q[j] - E[j]                          # the encoder reading (per column)
        e_m = r * q[k] - reading
        if b.velocity == "difference":
            ed_m = r * qd[k] - (0.0 if prev is None else (reading - prev) / T)
        else:
            ed_m = Ed[j] + r * (qd[k] - qd[j])
        prev = reading
        v = b.kp * e_m + b.kd * ed_m
        V[k] = v
        a = -v - w[k] - v @ D[k].T
        dq = r * (qdd[k + 1] - qdd[k]) if k + 1 < N else 0.0
        e, ed = (e + T * ed + 0.5 * T * T * a + T * T / 6.0 * dq,
                 ed + T * a + 0.5 * T * dq)
        bad = (gone < 0) & ~np.all(np.abs(e) < _DIVERGED, axis=1)
        if np.any(bad):
            gone[bad], sign[bad] = k + 1, np.sign(e[bad])
    for c in np.flatnonzero(gone >= 0):
        E[gone[c]:, c], Ed[gone[c]:, c], V[gone[c]:, c] = sign[c] * _DIVERGED, 0.0, 0.0
    return E, Ed, V


def _predict(tb: _Tables, b: _Bounds, eps, eps_s, eps_p, eps_sp,
             baseline=None) -> ThresholdPrediction:
    T = 1.0 / b.rate_hz
    N, n = tb.qa_ddot.shape
    s, ss = _blend(tb.inv_kappa_A, eps), _blend(tb.inv_kappa_A, eps_s)
    sp, ssp = _blend(tb.inv_kappa_Jd, eps_p), _blend(tb.inv_kappa_Jd, eps_sp)
    lp = sp < 1.0                                      # the controller's branch choice
    M, h = _bilinear(tb.MT, s, ss), _bilinear(tb.hT, s, ss)
    branch = np.ones(N, int)
    if np.any(lp):
        M[lp], h[lp] = _bilinear(tb.MP, sp, ssp)[lp], _bilinear(tb.hP, sp, ssp)[lp]
        branch[lp] = 2
    bad = ~(np.isfinite(M).all(axis=(1, 2)) & np.isfinite(h).all(axis=1))
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise NumericalError(f"the model cannot be evaluated at t={tb.t[k]:.4f} s with "
                             f"eps={eps:g}, eps_s={eps_s:g}, eps_p={eps_p:g}, eps_sp={eps_sp:g} "
                             f"(1/κ(A)={tb.inv_kappa_A[k]:.3g}, "
                             f"1/κ(J_d)={tb.inv_kappa_Jd[k]:.3g})")
    qdd = tb.qa_ddot
    tau_ff = np.einsum("kij,kj->ki", M, qdd) + h
    D = np.einsum("kij,kjl->kil", tb.F, M) - np.eye(n)               # T2
    d0 = np.einsum("kij,kj->ki", tb.F, tau_ff) + tb.f - qdd
    K, Kd = error_kernels(b.kp, b.kd, T, N)
    # T7: the nominal run (column 0) and, when the random error comes from the parameters,
    # the response to a unit relative error of each one (columns 1…P), through the same loop
    use_params = b.tracking_error is None and tb.S.shape[1] > 0
    w = np.concatenate([d0[:, None, :], tb.S], axis=1) if use_params else d0[:, None, :]
    E_all, Ed_all, V_all = _loop(tb, b, D, w, [1.0] + [0.0] * (w.shape[1] - 1))
    nominal, v_nom = E_all[:, 0], V_all[:, 0]
    tau_nom = tau_ff + np.einsum("kij,kj->ki", M, v_nom)
    bounded = bool(np.all(np.abs(nominal) < _DIVERGED))
    if baseline is None:                                      # δ ≡ 0: the exact model
        baseline = _loop(tb, b, np.zeros_like(D), np.zeros((N, 1, n)), [1.0])[0][:, 0]
    # noise: the level the run's N·n readings exceed with probability ≤ 1 % (T9)
    z = float(ndtri(1.0 - NOISE_RISK / (2.0 * N * n)))
    v_noise = np.broadcast_to(b.kp * z * b.position_noise + b.kd * z * b.velocity_noise,
                              (N, n))
    absM, absD = np.abs(M), np.abs(D)
    # the random error (T8): a given box, or the response to each parameter's error
    if not use_params:
        if b.tracking_error is not None:
            e_b = np.broadcast_to(b.tracking_error, (N, n)).copy()
            ve = b.velocity_error if b.velocity_error is not None else \
                np.sqrt(b.kp) * b.tracking_error
            ed_b = np.broadcast_to(ve, (N, n)).copy()
        else:
            e_b, ed_b = np.zeros((N, n)), np.zeros((N, n))
        v_box = b.kp * e_b + b.kd * ed_b + v_noise
        rand_M = np.einsum("kij,kj->ki", absM, v_box)
        rand_D = np.einsum("kij,kj->ki", absD, v_box)
        e_fb = _causal_conv(K, rand_D)                                        # T9
    else:
        # e_p: the signed response to a unit relative error of p through the loop with the
        # model error (T7); the worst case over |ρ_p| ≤ ρ' of any linear image L e is
        # ρ' Σ_p |L e_p|, ρ' = ρ/(1 − ρ) since an inertia off by 1 ± ρ has its inverse off
        # by up to that
        rho = b.model_error / (1.0 - b.model_error)
        E_p, Ed_p, V_p = E_all[:, 1:], Ed_all[:, 1:], V_all[:, 1:]
        e_b, ed_b = rho * np.abs(E_p).sum(axis=1), rho * np.abs(Ed_p).sum(axis=1)
        rand_M = rho * np.abs(np.einsum("kij,kpj->kpi", M, V_p)).sum(axis=1) \
            + np.einsum("kij,kj->ki", absM, v_noise)
        rand_D = rho * np.abs(np.einsum("kij,kpj->kpi", D, V_p)).sum(axis=1) \
            + np.einsum("kij,kj->ki", absD, v_noise)
        e_fb = _causal_conv(K, np.einsum("kij,kj->ki", absD, v_noise))       # T9
    v_rand = b.kp * e_b + b.kd * ed_b + v_noise
    Delta = np.abs(d0 + np.einsum("kij,kj->ki", D, v_nom)) + rand_D
    fb = rand_M                                                               # T10
    dev = np.abs(tau_nom - tb.tau_ref)
    X = dev + fb
    peak = (np.abs(tb.tau_ref) + dev + b.safety * fb).max(axis=0)
    step = float(np.abs(np.diff(tau_nom, axis=0)).max()) if N > 1 else 0.0
    spb = np.inf
    for x, e_ in ((tb.inv_kappa_A, eps), (tb.inv_kappa_A, eps_s), (tb.inv_kappa_Jd, eps_p),
                  (tb.inv_kappa_Jd, eps_sp)):
        lo, hi = np.minimum(x[1:], x[:-1]), np.maximum(x[1:], x[:-1])
        inside = (lo < 2 * e_) & (hi > e_)                     # the ramp ε < 1/κ < 2ε
        if np.any(inside):
            dx = (hi - lo)[inside].max()
            if dx > 0:
                spb = min(spb, e_ / dx)
    out = dict(t=tb.t, inv_kappa_A=tb.inv_kappa_A, inv_kappa_Jd=tb.inv_kappa_Jd, sigma=s,
               sigma_s=ss, sigma_p=sp, sigma_sp=ssp, branch=branch, tau_ref=tb.tau_ref,
               tau_nominal=tau_nom, torque_excess=X, model_error=Delta,
               nominal_error=nominal, threshold_error=nominal - baseline, assumed_error=e_b,
               error_bound=np.abs(nominal) + e_b + e_fb, feedback=v_rand,
               feedback_nominal=v_nom, peak_torque=peak)
    for a in out.values():
        if isinstance(a, np.ndarray) and a.flags.writeable:
            a.flags.writeable = False
    return ThresholdPrediction(eps=float(eps), eps_s=float(eps_s), eps_p=float(eps_p),
                               eps_sp=float(eps_sp), torque_step=step,
                               samples_per_blend=float(spb), bounded=bounded, **out)


def threshold_tables(mechanism, reference, *, rate_hz=1000.0, lpjts_form="eq20",
                     row_scale="paper", eps_p_max=0.1, model_error=0.0, parameters=None,
                     tracking_error=None) -> ThresholdTables:
    """The tables :func:`predict_thresholds` computes along ``reference`` (the model's
    corners, the forward dynamics, the exact torque, the parameter sensitivities), made once
    for predictions at many thresholds (``predict_thresholds(..., tables=...)``).

    ``eps_p_max``: the largest ε_p, ε_sp the predictions will use (the LPJTS model is
    tabulated where 1/κ(J_d) < 2·eps_p_max). ``model_error``, ``parameters``
    and ``tracking_error`` decide, as in :func:`predict_thresholds`, whether parameter
    sensitivities are tabulated (only when the tracking error is predicted from the model
    error); the predictions must then give the same ones."""
    b = _check_common(mechanism, reference, tracking_error=tracking_error, velocity_error=None,
                      model_error=model_error, parameters=parameters, torque_budget=None,
                      rate_hz=rate_hz, sensor=None, kp=900.0, kd=60.0, safety=1.0,
                      samples_per_blend=4, lpjts_form=lpjts_form, row_scale=row_scale)
    lp = _threshold("eps_p_max", eps_p_max)
    return _tables(mechanism, reference, b.rate_hz, b.lpjts_form, b.row_scale, lp, b.parameters)


def _tables_for(tables, mechanism, reference, b: _Bounds, lp_limit) -> ThresholdTables:
    """``tables`` when they were made for this prediction, else ValueError saying which
    input differs."""
    if not isinstance(tables, ThresholdTables):
        raise ValueError(f"tables must be what threshold_tables() returns, got "
                         f"{type(tables).__name__}")
    diff = []
    if tables.mechanism is not mechanism and tables.mechanism != mechanism:
        diff.append("mechanism")
    if tables.reference is not reference:
        diff.append("reference")
    for name, want in (("rate_hz", b.rate_hz), ("lpjts_form", b.lpjts_form),
                       ("row_scale", b.row_scale), ("parameters", tuple(b.parameters))):
        have = tables.parameters if name == "parameters" else getattr(tables, name)
        if have != want:
            diff.append(f"{name} (tables {have!r}, prediction {want!r})")
    if lp_limit > tables.lp_limit:
        diff.append(f"eps_p/eps_sp up to {lp_limit:g} (tables up to {tables.lp_limit:g}; "
                    "make them with eps_p_max >= that)")
    if diff:
        raise ValueError("tables were made for another prediction: they differ in "
                         + "; ".join(diff))
    return tables


def predict_thresholds(mechanism, reference, eps=0.1, eps_s=None, eps_p=0.1, eps_sp=None, *,
                       tracking_error=None, velocity_error=None, model_error=0.0,
                       parameters=None, torque_budget=None, rate_hz=1000.0, sensor=None,
                       kp=900.0, kd=60.0, safety=2.0, samples_per_blend=4, lpjts_form="eq20",
                       row_scale="paper", tables=None) -> ThresholdPrediction:
    """Predict torque excess, model error and tracking error along ``reference`` for given
    thresholds (module docstring; docs/thresholds.md).

    Parameters
    ----------
    mechanism : the controller's model (a :class:`~pkmcross.model.Mechanism`).
    reference : the reference it tracks (``tabulate``, ``t_start``, ``t_end``, ``kind``).
    eps, eps_s, eps_p, eps_sp : thresholds in (0, 0.5); eps_s defaults to eps, eps_sp to
        eps_p (as in the cases).
    tracking_error : scalar or (n,) > 0, joint units — a bound on the random part of
        |q_t − qa| (what the loop keeps apart from the thresholds); None: from
        ``model_error`` through the parameter sensitivities (T8).
    velocity_error : the same for |q̇_t − q̇a|, joint units/s; None: √k_p × tracking_error
        when that is given, else from the sensitivities.
    model_error : ρ ∈ [0, 0.5), relative error bound of each dynamic parameter (refused
        from :data:`MAX_MODEL_ERROR` = 0.5 on: the computed torque is no longer robust,
        ρ/(1 − ρ) ≥ 1, and the first-order bounds lose their meaning).
    parameters : names of the dynamic parameters that err (default: all nonzero ones).
    torque_budget : actuator limit, N·m (N), scalar or (n,) (used by the rule only).
    rate_hz : control rate, Hz.
    sensor : the encoders (a :class:`~pkmcross.simulation.SensorModel` or any object with its
        attributes), None for ideal ones with the true velocity.
    kp, kd : gains of eq. (55), scalar or (n,) (diagonal), 1/s² and 1/s.
    safety : factor ≥ 1 on the random feedback in ``peak_torque`` (default 2: inside a blend
        zone the first-order random response underestimates the measured one by up to
        1.8×, docs/thresholds.md §3.2).
    samples_per_blend, lpjts_form, row_scale : as :func:`choose_thresholds` and the
        controller.
    tables : what :func:`threshold_tables` made for this mechanism, reference and these
        settings (None: tabulated here) — the prediction is the same, without tabulating.

    Raises
    ------
    ValueError naming the input and what was expected, before any work.
    """
    b = _check_common(mechanism, reference, tracking_error=tracking_error,
                      velocity_error=velocity_error, model_error=model_error,
                      parameters=parameters, torque_budget=torque_budget, rate_hz=rate_hz,
                      sensor=sensor, kp=kp, kd=kd, safety=safety,
                      samples_per_blend=samples_per_blend, lpjts_form=lpjts_form,
                      row_scale=row_scale)
    eps = _threshold("eps", eps)
    eps_s = eps if eps_s is None else _threshold("eps_s", eps_s)
    eps_p = _threshold("eps_p", eps_p)
    eps_sp = eps_p if eps_sp is None else _threshold("eps_sp", eps_sp)
    if tables is not None:
        tb = _tables_for(tables, mechanism, reference, b, max(eps_p, eps_sp))
    else:
        tb = _tables(mechanism, reference, b.rate_hz, b.lpjts_form, b.row_scale,
                     max(eps_p, eps_sp), b.parameters)
    return _predict(tb, b, eps, eps_s, eps_p, eps_sp)


# ----------------------------------------------------------------------------- the rule
#: the assumptions of the threshold rule, in words (printed by ``pkmcross tune-eps`` and
#: stored in its JSON)
ASSUMPTIONS = (
    "the controller evaluates its model at the reference state (estimator 'desired', as in "
    "the paper's experiment); the state error's own effect on the dynamics is neglected "
    "(first order), so with 'dgm' the prediction holds while the estimate stays close",
    "the random tracking error and its rate stay within the bounds used (given, or the "
    "first-order response to parameter errors of at most model_error): the torque budget "
    "then holds for a random feedback up to 'safety' times its bound",
    "rank-one degeneracy of A (or J_d), one singularity at a time, the reference meeting "
    "the criterion of Table 1 at each crossing",
    "linear error dynamics of eq. (55) with diagonal gains; the bounds add worst-case terms "
    "(triangle inequality, worst-case parameter combination, noise at the level the run's "
    "readings exceed with probability 1 %); the random error is propagated with the "
    "closed loop's own response, which inside a blend zone (feedback partly lost) is first "
    "order only",
    "no calibration offset (sec. 4.3), no unmodelled links, no actuator dynamics; the "
    "zero-order hold and the encoder model are the only sampling effects",
    "the blends are resolved when each ramp ε < 1/κ < 2ε spans samples_per_blend control "
    "periods",
)


@dataclass(frozen=True)
class ThresholdChoice:
    """The thresholds the rule chooses, what it predicts with them, its margins and the
    assumptions it rests on.

    Attributes
    ----------
    eps, eps_s, eps_p, eps_sp : the chosen thresholds (pass them to SingularityCTC).
    t, inv_kappa : (N,) the control grid (s) and 1/κ of the crossed singularity's matrix (A
        for a type 2 reference, J_d for an LPJTS one) along the reference.
    torque_excess : (N, n) bound on |τ − τ_ref|, N·m (N); model_error : (N, n) bound on the
        acceleration the model fails to produce, joint units/s²; error_bound : (N, n) bound on
        the tracking error, joint units; nominal_error : (N, n) the error the thresholds
        cause by themselves (see :class:`ThresholdPrediction`).
    peak_torque : (n,) predicted peak commanded torque (random feedback × safety).
    torque_margin : (n,) budget − peak_torque (None without a budget).
    feedback_margin : factor by which the random feedback may exceed its bound before the
        budget is reached (inf without a budget): the margin the rule guarantees is
        ``safety`` (≤ feedback_margin when feasible).
    feasible : whether every condition of the rule holds; reason : why not, if not.
    trade_off : dict of arrays over the candidates tried: "eps", "eps_s", "eps_p",
        "eps_sp" (K,), "peak_torque" (K, n), "peak_nominal_error" (K, n),
        "peak_threshold_error" (K, n),
        "peak_error_bound" (K, n), "samples_per_blend" (K,), "bounded" (K,),
        "admissible" (K,).
    kind : "type2" or "lpjts"; units : joint and effort units; inputs : the bounds used;
        assumptions : the hypotheses the prediction and its margins rest on.
    prediction : the full :class:`ThresholdPrediction` at the chosen thresholds;
    candidates : the predictions of every candidate, in trade_off's order (for figures).
    """

    eps: float
    eps_s: float
    eps_p: float
    eps_sp: float
    t: np.ndarray
    inv_kappa: np.ndarray
    torque_excess: np.ndarray
    model_error: np.ndarray
    error_bound: np.ndarray
    nominal_error: np.ndarray
    peak_torque: np.ndarray
    torque_margin: np.ndarray | None
    feedback_margin: float
    feasible: bool
    reason: str
    trade_off: dict
    kind: str
    units: dict
    inputs: dict
    assumptions: tuple
    prediction: ThresholdPrediction = field(repr=False)
    candidates: tuple = field(repr=False, default=())

    def to_json(self) -> dict:
        """Plain data: the thresholds, margins, assumptions, inputs and the trade-off table
        (the arrays along the reference are in :attr:`prediction`)."""
        fbm = self.feedback_margin
        return {"eps": self.eps, "eps_s": self.eps_s, "eps_p": self.eps_p,
                "eps_sp": self.eps_sp, "kind": self.kind, "feasible": self.feasible,
                "reason": self.reason, "peak_torque": self.peak_torque.tolist(),
                "torque_margin": (None if self.torque_margin is None
                                  else self.torque_margin.tolist()),
                "feedback_margin": fbm if np.isfinite(fbm) else None,
                "units": {k: list(v) for k, v in self.units.items()},
                "prediction": self.prediction.summary(), "inputs": self.inputs,
                "assumptions": list(self.assumptions),
                "trade_off": {k: np.where(np.isfinite(v), v, -1).tolist()
                              if np.asarray(v).dtype.kind == "f" else np.asarray(v).tolist()
                              for k, v in self.trade_off.items()}}


def _other_pair(x_min: float):
    """Thresholds of the singularity the reference does not cross: keep its blend off
    (2ε below 1/κ along the whole path, with a 20 % margin), 0.1 when that allows it."""
    e = max(min(0.1, 0.4 * float(x_min)), 1e-4)
    return e, e / 2


def choose_thresholds(mechanism, reference, *, tracking_error=None, velocity_error=None,
                      model_error=0.0, parameters=None, torque_budget=None, rate_hz=1000.0,
                      sensor=None, kp=900.0, kd=60.0, safety=2.0, samples_per_blend=4,
                      lpjts_form="eq20", row_scale="paper", candidates=None) -> ThresholdChoice:
    """Choose (ε, ε_s) — and (ε_p, ε_sp) for an LPJTS reference — by the rule of
    docs/thresholds.md (T11):

    1. ε_s = ε/2 (ε_sp = ε_p/2): the projection acts only where σ = 0 (eqs. 39, 52).
    2. ε (ε_p): the smallest of ``candidates`` such that (a) the predicted peak torque, with
       the random feedback × ``safety``, stays within ``torque_budget`` (dropped without a
       budget); (b) every ramp of an active blend spans ≥ ``samples_per_blend`` control
       periods; (c) the nominal error stays bounded.
    3. The other singularity's pair keeps its blend off along the reference.

    If no candidate meets (a)–(c), ``feasible=False`` with the reason, and the closest
    candidate: the lowest peak torque relative to the budget among those meeting (b)–(c),
    or, when none does, the best-resolved blend among those meeting (a) and (c).

    Parameters are those of :func:`predict_thresholds`, plus ``candidates``: the ε values to
    try, in (0, 0.5) (default :data:`DEFAULT_CANDIDATES`, 0.005 … 0.45, geometric).

    Returns
    -------
    ThresholdChoice

    Raises
    ------
    ValueError naming the input and what was expected, before any work.
    """
    b = _check_common(mechanism, reference, tracking_error=tracking_error,
                      velocity_error=velocity_error, model_error=model_error,
                      parameters=parameters, torque_budget=torque_budget, rate_hz=rate_hz,
                      sensor=sensor, kp=kp, kd=kd, safety=safety,
                      samples_per_blend=samples_per_blend, lpjts_form=lpjts_form,
                      row_scale=row_scale)
    if candidates is None:
        cand = np.asarray(DEFAULT_CANDIDATES)
    else:
        cand = real_array("candidates", candidates)
        if cand.ndim != 1 or cand.size == 0:
            raise InputError(f"candidates must be a non-empty 1-D sequence of thresholds, got "
                            f"shape {cand.shape}")
        if np.any((cand <= 0) | (cand >= 0.5)):
            raise InputError(f"candidates must lie in (0, 0.5), got {cand.tolist()}")
        cand = np.unique(cand)
    lp = getattr(reference, "kind", "type2") == "lpjts"
    tb = _tables(mechanism, reference, b.rate_hz, b.lpjts_form, b.row_scale,
                 float(cand.max()) if lp else 0.0, b.parameters)
    other = _other_pair(tb.inv_kappa_A.min() if lp else tb.inv_kappa_Jd.min())
    rows = []
    N, n = tb.qa_ddot.shape
    baseline = _loop(tb, b, np.zeros((N, n, n)), np.zeros((N, 1, n)), [1.0])[0][:, 0]
    for e in cand:
        pair = (float(e), float(e) / 2)
        p = _predict(tb, b, *((*other, *pair) if lp else (*pair, *other)), baseline=baseline)
        ok_torque = b.torque_budget is None or bool(np.all(p.peak_torque <= b.torque_budget))
        ok_samples = p.samples_per_blend >= b.samples_per_blend
        rows.append((p, ok_torque, ok_samples, p.bounded))
    pick = next((r[0] for r in rows if r[1] and r[2] and r[3]), None)
    feasible, reason = pick is not None, ""
    if not feasible:
        scale = b.torque_budget if b.torque_budget is not None else 1.0
        resolved = [r for r in rows if r[2] and r[3]]
        within = [r for r in rows if r[1] and r[3]]
        if resolved:        # the budget is what fails: the least torque among the resolved
            reason = ("no candidate keeps the predicted peak torque within the budget "
                      f"{np.asarray(b.torque_budget).tolist()} (random feedback × {b.safety:g})")
            pick = min(resolved, key=lambda r: float(np.max(r[0].peak_torque / scale)))[0]
        else:               # the control rate is what fails: the best resolved blend
            reason = (f"no candidate's blend ramps span {b.samples_per_blend} control periods "
                      f"at {b.rate_hz:g} Hz with a bounded nominal error"
                      + ("" if within else " and the torque within the budget"))
            pick = max(within or rows, key=lambda r: r[0].samples_per_blend)[0]
    p = pick
    if b.torque_budget is not None:
        margin = b.torque_budget - p.peak_torque
        dev = np.abs(p.tau_nominal - p.tau_ref)
        fb = p.torque_excess - dev
        room = b.torque_budget - np.abs(p.tau_ref) - dev
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(fb > 0, room / np.where(fb > 0, fb, 1.0), np.inf)
        fbm = float(ratio.min())
    else:
        margin, fbm = None, float("inf")
    trade = {"eps": np.array([r[0].eps for r in rows]),
             "eps_s": np.array([r[0].eps_s for r in rows]),
             "eps_p": np.array([r[0].eps_p for r in rows]),
             "eps_sp": np.array([r[0].eps_sp for r in rows]),
             "peak_torque": np.array([r[0].peak_torque for r in rows]),
             "peak_nominal_error": np.array([np.abs(r[0].nominal_error).max(axis=0) for r in rows]),
             "peak_threshold_error": np.array([np.abs(r[0].threshold_error).max(axis=0)
                                               for r in rows]),
             "peak_error_bound": np.array([r[0].error_bound.max(axis=0) for r in rows]),
             "samples_per_blend": np.array([r[0].samples_per_blend for r in rows]),
             "bounded": np.array([r[3] for r in rows]),
             "admissible": np.array([r[1] and r[2] and r[3] for r in rows])}
    for a in trade.values():
        a.flags.writeable = False
    ju = tuple(mechanism.joint_units)
    units = {"joint": list(ju), "effort": ["N" if u == "m" else "N·m" for u in ju]}
    return ThresholdChoice(
        eps=p.eps, eps_s=p.eps_s, eps_p=p.eps_p, eps_sp=p.eps_sp, t=p.t,
        inv_kappa=p.inv_kappa_Jd if lp else p.inv_kappa_A, torque_excess=p.torque_excess,
        model_error=p.model_error, error_bound=p.error_bound, nominal_error=p.nominal_error,
        peak_torque=p.peak_torque, torque_margin=None if margin is None else np.asarray(margin),
        feedback_margin=fbm, feasible=feasible, reason=reason, trade_off=trade, kind=tb.kind,
        units=units, inputs=b.to_json(), assumptions=ASSUMPTIONS, prediction=p,
        candidates=tuple(r[0] for r in rows))
