"""IDIM-LS (Gautier): identify a robot's base dynamic parameters from a recording (issue 24).

1. **Filter** (:func:`filtered`). The positions are low-passed by a zero-phase Butterworth
   filter (``scipy.signal.filtfilt``, order 4, cut-off f_c), then differentiated — central
   differences of the *filtered* positions, twice: q̇ = D q_f, q̈ = D² q_f — so the noise
   is not differentiated. Every row is then decimated by d = ⌊f_s / (2.5 f_c)⌋ (the rows
   kept are about one filter time-constant apart, so their errors are nearly independent,
   which Gautier's σ assumes) and 3/f_c seconds are cut at each end (the filter's edges).
   The torques are decimated with the rows but not low-passed (``filter_torque=False``): the
   regressor is not filtered either, and a low-pass of τ smears the Coulomb steps that
   sign(q̇_f) keeps sharp — measured on a KKT-plant recording with the rows near reversals
   kept, a 20 Hz filter of τ biased zz21 by −20 % (+3.9 % unfiltered); with them rejected
   (step 3) both stay within 0.05 %. A torque held from its sample to the next (a drive's command,
   ``torque_hold=True``) acts on the half-periods on both sides of a sample's centred
   acceleration: it is taken as (τ_{k−1} + τ_k) / 2.
2. **Stack** (:class:`~pkmcross.identification.regressor.Regressor`): Y = τ_f − τ₀ and
   W over the samples kept.
3. **Reject** samples near a singularity — 1/κ(A) or 1/κ(J_d) below ``eps`` (the model of
   eq. 12 divides by A and J_d there and amplifies every error) — and the rows of a joint
   moving slower than ``min_speed`` (default 0.05 rad/s, 0.005 m/s) or within ``reversal_s`` (default 2/f_c) of a reversal
   of its rate: the sign of its Coulomb friction is ambiguous there, and the drive's
   stick and the closed loop's response to the friction step make the acceleration jump
   faster than the filter can follow (measured on a KKT-plant recording: residuals 10–36×
   larger within 0.1 rad/s of a reversal than above 1 rad/s, zz21 biased by +3.9 % when
   those rows are kept; on three Pinocchio-plant tuning recordings, not the validation's:
   with a window of 1/f_c the 95 % intervals covered the truth in 17 of 21 cases, with
   2/f_c in 21 of 21).
4. **Weighted least squares** with Gautier's standard deviations: an ordinary solution
   χ̂₀ gives each joint's error variance σ_j² = ‖Y_j − W_j χ̂₀‖² / (r_j − b) (r_j rows of
   joint j, b parameters); its rows are divided by σ_j and the weighted system solved,
   χ̂ = W_w⁺ Y_w, with σ² = ‖Y_w − W_w χ̂‖² / (r − b), C = σ² (W_wᵀ W_w)⁻¹,
   σ_χk = √C_kk and the relative standard deviation σ_χk / |χ̂_k|.
5. **Refuse** a poor excitation: a parameter whose column is (numerically) a combination
   of the others, or a condition number of the column-normalised W_w above
   ``max_condition``, is named; and **check physical consistency**: masses and inertias
   (units kg, kg·m²) must come out > 0 and Coulomb and viscous friction ≥ 0 — otherwise
   no model is returned (the error names the parameter, its value and interval).

Supported recordings: one assembly mode (the DGM branch of ``assembly_mode``, tracked by
continuity), away from type 2 singularities — samples within ``eps`` are rejected. A
recording that crosses a type 2 singularity is not supported: from qa alone the branch
after the crossing is not known.

Math only: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pkmcross.core.errors import InputError, NumericalError
from pkmcross.identification.recording import Recording
from pkmcross.identification.regressor import Regressor, base_parameters, random_states

__all__ = [
    "DEFAULTS",
    "MAX_CONDITION",
    "METHOD",
    "Identification",
    "IdentificationError",
    "filtered",
    "identify",
]

#: the method's description written into identified.json
METHOD = ("IDIM-LS (Gautier): inverse dynamic model of eq. (12), linear in the base "
          "parameters; zero-phase Butterworth low-pass (filtfilt, order 4) of positions and "
          "torques, central differences of the filtered positions, decimation; samples near "
          "singularities and slow joints rejected; weighted least squares with Gautier's "
          "standard deviations")
#: the column-normalised weighted regressor's condition number beyond which an excitation
#: is refused as too poor
MAX_CONDITION = 1000.0
#: the identification's defaults (recorded in its config)
DEFAULTS = dict(cutoff_hz=20.0, order=4, decimation=None, edge_s=None, eps=0.05,
                min_speed=None, max_condition=MAX_CONDITION, assembly_mode=1)
#: the default ``min_speed`` per joint unit: rad/s for a revolute joint, m/s for a prismatic one
MIN_SPEED = {"rad": 0.05, "m": 0.05}


class IdentificationError(InputError):
    """A recording from which no trustworthy model can be identified; the message names
    the parameter (or the samples) at fault."""


@dataclass
class Identification:
    """What :func:`identify` found. ``parameters``, ``std``, ``relative_std``: name → value
    (SI), σ, σ/|value|; ``condition_number`` of the column-normalised weighted regressor;
    ``residual_rms`` (n,) per joint (N·m or N); ``samples_used`` (equations = rows kept);
    ``rejected``: counts by reason; ``config``: every setting; for figures ``t`` (K,),
    ``tau`` (K, n) the filtered measured torque, ``tau_model`` (K, n) the identified
    model's, ``used`` (K, n) bool the rows kept; ``base`` / ``regrouped`` the QR analysis."""

    robot: str
    names: tuple
    parameters: dict
    std: dict
    relative_std: dict
    condition_number: float
    residual_rms: list
    samples_used: int
    rejected: dict
    config: dict
    t: np.ndarray
    tau: np.ndarray
    tau_model: np.ndarray
    used: np.ndarray
    units: dict = field(default_factory=dict)
    base: list = field(default_factory=list)
    regrouped: dict = field(default_factory=dict)
    method: str = METHOD

    def to_json(self) -> dict:
        """identified.json (issue 24's keys, then the details)."""
        return {"robot": self.robot, "parameters": dict(self.parameters),
                "relative_std": dict(self.relative_std),
                "condition_number": self.condition_number,
                "residual_rms": list(self.residual_rms), "samples_used": self.samples_used,
                "method": self.method, "config": dict(self.config),
                "std": dict(self.std), "units": dict(self.units),
                "interval_95": {k: [self.parameters[k] - 1.96 * self.std[k],
                                    self.parameters[k] + 1.96 * self.std[k]]
                                for k in self.names},
                "rejected": dict(self.rejected),
                "base_parameters": {"base": list(self.base), "regrouped": self.regrouped}}


def filtered(t, qa, tau, cutoff_hz: float, order: int = 4, decimation=None, edge_s=None,
             filter_torque: bool = False):
    """(t, q, q̇, q̈, τ) low-passed, differentiated, decimated and trimmed (step 1 of the
    module docstring), plus the indices of the raw samples kept."""
    from scipy.signal import butter, filtfilt
    t = np.asarray(t, float)
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    if not (0 < cutoff_hz < 0.5 * fs):
        raise InputError(f"cutoff_hz must lie in (0, {0.5 * fs:g}) Hz (below the recording's "
                         f"Nyquist frequency), got {cutoff_hz!r}")
    d = max(1, int(fs // (2.5 * cutoff_hz))) if decimation is None else int(decimation)
    edge = 3.0 / cutoff_hz if edge_s is None else float(edge_s)
    b, a = butter(order, cutoff_hz / (0.5 * fs))
    padlen = min(3 * max(len(a), len(b)) * 10, len(t) - 1)
    qf = filtfilt(b, a, qa, axis=0, padlen=padlen)
    tf = filtfilt(b, a, tau, axis=0, padlen=padlen) if filter_torque else np.asarray(tau, float)
    v = np.gradient(qf, dt, axis=0)
    acc = np.gradient(v, dt, axis=0)
    m = int(np.ceil(edge * fs))
    idx = np.arange(m, len(t) - m, d)
    return t[idx], qf[idx], v[idx], acc[idx], tf[idx], idx


def identify(recording: Recording, mechanism, parameters=None, *, assembly_mode: int = 1,
             cutoff_hz: float = DEFAULTS["cutoff_hz"], order: int = DEFAULTS["order"],
             decimation=None, edge_s=None, eps: float = DEFAULTS["eps"],
             min_speed=None,
             max_condition: float = DEFAULTS["max_condition"], seed: int = 0,
             filter_torque: bool = False, reversal_s=None, torque_hold: bool = True,
             initial_pose=None, robot_name: str | None = None) -> Identification:
    """Identify the dynamic parameters ``parameters`` (declared names; default the
    declaration's base set) of ``mechanism`` (its geometry and other parameters are taken
    as known) from ``recording`` by IDIM-LS (see the module docstring). ``seed`` draws the
    random states of the base-parameter QR. ``initial_pose`` (n,): the platform near its
    pose at the first sample kept; without it, when the DGM has several branches in
    ``assembly_mode`` there (the 3-RPR can have three), each is followed and the one whose
    ordinary least-squares residual is smallest is kept (a wrong branch is a wrong model:
    measured on a 3-RPR recording, Izz came out −0.0027 kg·m² for a truth of +0.0028).
    Raises :class:`IdentificationError` for a
    recording too short or too poor, and for a physically inconsistent result."""
    reg = Regressor(mechanism, parameters)
    n, p = reg.n, len(reg.names)
    if recording.n != n:
        raise IdentificationError(f"{recording.source}: {recording.n} joints; robot "
                                  f"{reg.declaration.name!r} has {n}")
    if assembly_mode not in (-1, 1):
        raise InputError(f"assembly_mode must be +1 or -1, got {assembly_mode!r}")
    if not (np.isfinite(eps) and 0 <= eps < 1):
        raise InputError(f"eps must be a finite number in [0, 1), got {eps!r}")
    if min_speed is None:
        min_speed = [MIN_SPEED.get(u, 0.05) for u in mechanism.joint_units]
    min_speed = np.broadcast_to(np.asarray(min_speed, float), (n,)).copy()
    if not np.all(np.isfinite(min_speed) & (min_speed >= 0)):
        raise InputError(f"min_speed must be finite numbers >= 0, got {min_speed.tolist()}")
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    # structural: linear and base on random states (independent of the recording)
    states = random_states(reg, max(30, 4 * p), rng)
    reg.check_linear(states[:3], rng)
    base, regrouped = base_parameters(reg, states)
    if len(base) < p:
        k = next(nm for nm in reg.names if nm not in base)
        grp = " + ".join(f"{b:.6g}·{nm}" for nm, b in regrouped[k].items()) or "0"
        raise IdentificationError(
            f"parameter {k!r} is not a base parameter of robot {reg.declaration.name!r}: on "
            f"every state its regressor column is {grp} (structurally not identifiable); "
            f"leave it out of --parameters, it regroups into the others")
    # the recording; a held torque (applied from its sample to the next) acts on both
    # half-periods around a sample's centred acceleration: (τ_{k−1} + τ_k) / 2
    tau_in = np.asarray(recording.tau, float)
    if torque_hold:
        tau_in = np.vstack([tau_in[:1], 0.5 * (tau_in[1:] + tau_in[:-1])])
    t, q, v, a, tau, idx = filtered(recording.t, recording.qa, tau_in, cutoff_hz,
                                    order, decimation, edge_s, filter_torque)
    lines = recording.lines[idx] if recording.lines is not None else None
    if len(t) < 2 * p:
        raise IdentificationError(f"{recording.source}: {len(t)} samples left after the filter's "
                                  f"edges and decimation; expected at least {2 * p}: record "
                                  "longer")
    slow = np.abs(v) < min_speed                                    # (K, n)
    if reversal_s is None:
        reversal_s = 2.0 / cutoff_hz
    slow |= _near_reversal(t, v, reversal_s)
    starts = _start_poses(mechanism, q[0], assembly_mode, initial_pose)
    best, failure = None, None
    for x_start in starts:       # each DGM branch of the mode at the first sample
        try:
            st = reg.stack(q, v, a, assembly_mode, rows_of=lines, x_start=x_start)
        except InputError as e:
            failure = e
            continue
        score = _branch_score(st, tau, ~((st[3] < eps) | (st[4] < eps))[:, None] & ~slow)
        if best is None or score < best[0]:
            best = (score, st)
    if best is None:
        raise failure
    W, T0, X, ikA, ikJ = best[1]
    near = (ikA < eps) | (ikJ < eps)
    used = ~near[:, None] & ~slow
    r_j = used.sum(axis=0)
    if np.any(r_j <= p):
        j = int(np.argmin(r_j))
        raise IdentificationError(
            f"{recording.source}: only {int(r_j[j])} equations of joint {j + 1} are usable "
            f"({int(near.sum())} samples near a singularity (1/κ < {eps:g}), "
            f"{int(slow[:, j].sum())} with |q̇{j + 1}| < {min_speed[j]:g} or near a reversal); "
            f"expected more than "
            f"{p}: excite the robot away from singularities, faster")
    Y = tau - T0
    rows_W = [W[used[:, j], j, :] for j in range(n)]
    rows_Y = [Y[used[:, j], j] for j in range(n)]
    chi, std, cnum, Ww = weighted_least_squares(rows_W, rows_Y, reg.names, recording.source)
    if cnum > max_condition:
        _, _, Vt = np.linalg.svd(Ww / np.linalg.norm(Ww, axis=0), full_matrices=False)
        k = int(np.argmax(np.abs(Vt[-1])))
        raise IdentificationError(
            f"{recording.source}: the excitation is too poor: condition number {cnum:.4g} of "
            f"the (column-normalised) regressor exceeds {max_condition:g}; parameter "
            f"{reg.names[k]!r} is the worst determined — design a richer excitation "
            f"(pkmcross excite)")
    params = {k: float(c) for k, c in zip(reg.names, chi)}
    stds = {k: float(s) for k, s in zip(reg.names, std)}
    rel = {k: (float(stds[k] / abs(params[k])) if params[k] != 0 else float("inf"))
           for k in reg.names}
    _check_consistent(reg, params, stds, recording.source)
    tau_model = np.einsum("knp,p->kn", W, chi) + T0
    res = [float(np.sqrt(np.mean((tau[used[:, j], j] - tau_model[used[:, j], j]) ** 2)))
           for j in range(n)]
    config = dict(assembly_mode=int(assembly_mode), cutoff_hz=float(cutoff_hz), order=int(order),
                  decimation=int(max(1, round(np.median(np.diff(idx))))) if len(idx) > 1 else 1,
                  edge_s=float(3.0 / cutoff_hz if edge_s is None else edge_s), eps=float(eps),
                  min_speed=min_speed.tolist(), reversal_s=float(reversal_s),
                  filter_torque=bool(filter_torque), torque_hold=bool(torque_hold),
                  max_condition=float(max_condition), seed=int(seed),
                  parameters=list(reg.names), rate_hz=recording.rate_hz,
                  initial_pose=X[0].tolist(), start_branches=len(starts),
                  samples_in_file=int(len(recording.t)), held=dict(
                      {k: reg.values[k] for k in reg.values if k not in reg.names}))
    return Identification(
        robot=robot_name or reg.declaration.name, names=reg.names, parameters=params, std=stds,
        relative_std=rel, condition_number=cnum, residual_rms=res,
        samples_used=int(used.sum()),
        rejected={"samples_near_singularity": int(near.sum()),
                  "rows_slow_joint": int((~near[:, None] & slow).sum()),
                  "samples_after_filter": int(len(t))},
        config=config, t=t, tau=tau, tau_model=tau_model, used=used,
        units={k: reg.units[k] for k in reg.names}, base=list(base), regrouped=regrouped)


def _start_poses(mechanism, qa0, assembly_mode, initial_pose):
    """The candidate poses at the first sample: ``initial_pose`` alone when given, else
    every DGM branch of ``assembly_mode`` at ``qa0`` (one None when the DGM finds none: the
    stack then names the sample)."""
    if initial_pose is not None:
        x = np.asarray(initial_pose, float)
        if x.shape != (mechanism.n_dof,) or not np.all(np.isfinite(x)):
            raise InputError(f"initial_pose must be {mechanism.n_dof} finite numbers, got "
                             f"{np.asarray(initial_pose).tolist()}")
        return [x]
    try:
        br = [b for b in mechanism.dgm_branches(qa0)
              if mechanism.assembly_mode(b, qa0) == assembly_mode]
    except (InputError, ValueError):
        br = []
    return br or [None]


def _branch_score(stacked, tau, used) -> float:
    """RMS residual of the ordinary least squares over the rows ``used`` (K, n) of a
    stacked regressor (W, τ₀, …): how well this branch's model explains the torques."""
    W, T0 = stacked[0], stacked[1]
    if used.sum() <= W.shape[2]:
        return np.inf
    A, y = W[used], (tau - T0)[used]
    chi = np.linalg.lstsq(A, y, rcond=None)[0]
    return float(np.sqrt(np.mean((y - A @ chi) ** 2)))


def _near_reversal(t, v, window) -> np.ndarray:
    """(K, n) bool: samples within ``window`` s of a sign change of the joint rate."""
    out = np.zeros(v.shape, bool)
    if window <= 0:
        return out
    for j in range(v.shape[1]):
        sgn = np.sign(v[:, j])
        flips = t[1:][sgn[1:] * sgn[:-1] < 0]
        if flips.size:
            k = np.searchsorted(flips, t)
            lo = np.abs(t - flips[np.clip(k - 1, 0, flips.size - 1)])
            hi = np.abs(flips[np.clip(k, 0, flips.size - 1)] - t)
            out[:, j] = np.minimum(lo, hi) < window
    return out


def weighted_least_squares(rows_W, rows_Y, names, source="<recording>"):
    """Gautier's weighted least squares (step 4 of the module docstring) over the joints'
    equations ``rows_W[j]`` (r_j, b), ``rows_Y[j]`` (r_j,): returns (χ̂ (b,), σ_χ (b,), the
    condition number of the column-normalised weighted regressor, W_w)."""
    n, p = len(rows_W), len(names)
    r_j = np.array([len(y) for y in rows_Y])
    Wall, Yall = np.vstack(rows_W), np.concatenate(rows_Y)
    chi0 = _solve(Wall, Yall, names, source)
    sig_j = np.array([np.linalg.norm(rows_Y[j] - rows_W[j] @ chi0) / np.sqrt(r_j[j] - p)
                      for j in range(n)])
    sig_j = np.where(sig_j > 0, sig_j, max(sig_j.max(), 1e-300))
    Ww = np.vstack([rows_W[j] / sig_j[j] for j in range(n)])
    Yw = np.concatenate([rows_Y[j] / sig_j[j] for j in range(n)])
    chi = _solve(Ww, Yw, names, source)
    sigma2 = float(np.sum((Yw - Ww @ chi) ** 2) / (len(Yw) - p))
    C = sigma2 * np.linalg.inv(Ww.T @ Ww)
    return chi, np.sqrt(np.clip(np.diag(C), 0.0, None)), _condition(Ww), Ww


def _condition(Wm) -> float:
    norms = np.linalg.norm(Wm, axis=0)
    e = np.linalg.svd(Wm / np.where(norms > 0, norms, 1.0), compute_uv=False)
    return float(e[0] / e[-1]) if e[-1] > 0 else float("inf")


def _solve(Wm, Y, names, source):
    """Least squares; a column that is zero or a combination of the others is named."""
    norms = np.linalg.norm(Wm, axis=0)
    for k, nv in enumerate(norms):
        if nv == 0:
            raise IdentificationError(f"{source}: parameter {names[k]!r} is not excited by this "
                                      "recording (its regressor column is zero)")
    Wn = Wm / norms
    R = np.linalg.qr(Wn, mode="r")
    d = np.abs(np.diag(R))
    bad = np.flatnonzero(d < 1e-10 * d.max())
    if bad.size:
        raise IdentificationError(f"{source}: the recording does not separate parameter "
                                  f"{names[int(bad[0])]!r} from the others (rank-deficient "
                                  "regressor); design a richer excitation (pkmcross excite)")
    sol, *_ = np.linalg.lstsq(Wn, Y, rcond=None)
    out = sol / norms
    if not np.all(np.isfinite(out)):
        raise NumericalError(f"{source}: the least-squares solution is not finite")
    return out


def _check_consistent(reg, params, stds, source):
    """Masses and inertias > 0, Coulomb and viscous friction ≥ 0 (see module docstring)."""
    decl = reg.declaration
    nonneg = {f.coulomb for f in decl.friction} | {f.viscous for f in decl.friction}
    # a base parameter that absorbs a regrouped one with a negative coefficient is a
    # difference (e.g. m_slider1 − m_slider3 on the 3-RPR): its sign says nothing physical,
    # it is not checked (with positive coefficients it is a sum of positive terms: checked)
    grouped = {b for rel in getattr(reg, "regrouped", {}).values() for b, beta in rel.items()
               if beta < 0}
    for k in reg.names:
        if k in grouped:
            continue
        unit = reg.units[k]
        v, s = params[k], stds[k]
        if unit in ("kg", "kg·m²") and not v > 0:
            hint = (f"its 95 % interval reaches {v + 1.96 * s:.3g} {unit} > 0: the recording "
                    "cannot tell it from 0 — if it is 0 (or negligible) in your robot, leave "
                    "it out of --parameters (the model then keeps its value), or excite the "
                    "robot more" if v + 1.96 * s > 0 else
                    "check the recording's units and signs, or excite the robot more")
            raise IdentificationError(
                f"{source}: parameter {k!r} = {v:.6g} {unit} (95 % interval ± {1.96 * s:.3g}) is "
                f"not physically consistent: a mass or inertia must be > 0; no model is given — "
                f"{hint}")
        if k in nonneg and v < 0:
            raise IdentificationError(
                f"{source}: parameter {k!r} = {v:.6g} {unit} (95 % interval ± {1.96 * s:.3g}) is "
                "not physically consistent: friction must be ≥ 0; no model is given — check "
                "the torque signs, or excite the robot more")
