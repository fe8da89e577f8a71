"""Closed-loop simulation: sampled control, zero-order hold, plant integration between samples.

``simulate(plant, controller, reference, ...)`` joins three separate objects: the plant
never calls the controller, the controller never sees the plant's state — only the
sensor's readings of the actuated joints. Events (type 2 crossings, torque-limit hits,
divergence) are located and reported in the :class:`Result`, whose time series all have
the fixed shape (N,) or (N, n) with N the number of control samples.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = ["SensorModel", "Result", "simulate", "CrossingEvent"]


@dataclass(frozen=True)
class SensorModel:
    """Encoders of the actuated joints.

    counts_per_rev : encoder resolution (positions quantised to 2π/counts), None = ideal.
    noise_std : Gaussian position noise, rad (added before quantisation).
    velocity : ``"true"`` — the plant's joint velocity plus ``velocity_noise_std`` noise
        (a tachometer); ``"difference"`` — backward difference of the measured positions
        over one control period (what an encoder-only drive computes).
    velocity_noise_std : rad/s.
    delay : deliver each reading one control sample late.
    """

    counts_per_rev: int | None = None
    noise_std: float = 0.0
    velocity: str = "true"
    velocity_noise_std: float = 0.0
    delay: bool = False

    def __post_init__(self):
        if self.counts_per_rev is not None and (int(self.counts_per_rev) != self.counts_per_rev
                                                or self.counts_per_rev <= 0):
            raise ValueError(f"counts_per_rev must be a positive integer or None, got {self.counts_per_rev!r}")
        for n in ("noise_std", "velocity_noise_std"):
            v = getattr(self, n)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"{n} must be finite and >= 0, got {v!r}")
        if self.velocity not in ("true", "difference"):
            raise ValueError(f"velocity must be 'true' or 'difference', got {self.velocity!r}")

    def quantise(self, q):
        if self.counts_per_rev is None:
            return q
        step = 2 * np.pi / self.counts_per_rev
        return np.round(q / step) * step


@dataclass(frozen=True)
class CrossingEvent:
    """A sign change of the plant's assembly indicator between two control samples."""

    t: float
    mode_before: int
    mode_after: int


@dataclass
class Result:
    """Time series (fixed shapes), events, metrics and the configuration of one run.

    Arrays (N samples, n joints): t (N,) s; qa, qa_dot, qa_des, qa_dot_des (N, n) rad, rad/s;
    x, x_des, x_est (N, 2) m; tau_cmd (controller output) and tau (applied, after the
    limit) (N, n) N·m; sigma, sigma_s, sigma_p, sigma_sp, inv_kappa_A, inv_kappa_Jd (N,)
    from the controller; qd (N, n_d) the plant's passive joints where it reports them;
    assembly_indicator, loop_drift (N,) from the plant (the indicator of the mode the
    reference changes: the five-bar's assembly mode for a type 2 reference, the dyad's
    elbow for an LPJTS one); loop_drifts (N, n_loops); assembly_mode (N,) int;
    planned_mode (N,) int. Samples after an early stop are NaN (modes 0); ``n_valid``
    counts the filled ones.
    """

    controller: str
    status: str
    n_valid: int
    t: np.ndarray
    qa: np.ndarray
    qa_dot: np.ndarray
    qa_des: np.ndarray
    qa_dot_des: np.ndarray
    x: np.ndarray
    x_des: np.ndarray
    x_est: np.ndarray
    tau_cmd: np.ndarray
    tau: np.ndarray
    sigma: np.ndarray
    sigma_s: np.ndarray
    sigma_p: np.ndarray
    sigma_sp: np.ndarray
    inv_kappa_A: np.ndarray
    inv_kappa_Jd: np.ndarray
    assembly_indicator: np.ndarray
    assembly_mode: np.ndarray
    planned_mode: np.ndarray
    loop_drift: np.ndarray
    loop_drifts: np.ndarray | None = None
    qd: np.ndarray | None = None
    crossings: list = field(default_factory=list)
    planned_crossings: list = field(default_factory=list)
    limit_hits: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        """Joint tracking error qa_des − qa, (N, n) rad."""
        return self.qa_des - self.qa

    def plot(self, path, **kw):
        """Fig. 5-style figure of this run (hands off to :mod:`pkmcross.plotting`)."""
        from .plotting import fig5
        return fig5(self, path, **kw)

    def columns(self) -> dict:
        """Flat columns for CSV output."""
        cols = {"t": self.t}
        for name in ("qa", "qa_dot", "qa_des", "qa_dot_des", "tau_cmd", "tau"):
            arr = getattr(self, name)
            for j in range(arr.shape[1]):
                cols[f"{name}_{j+1}"] = arr[:, j]
        err = self.error
        for j in range(err.shape[1]):
            cols[f"error_{j+1}"] = err[:, j]
        for name in ("x", "x_des", "x_est"):
            arr = getattr(self, name)
            cols[f"{name}_x"], cols[f"{name}_y"] = arr[:, 0], arr[:, 1]
        for name in ("sigma", "sigma_s", "sigma_p", "sigma_sp", "inv_kappa_A", "inv_kappa_Jd",
                     "assembly_indicator", "assembly_mode", "planned_mode", "loop_drift"):
            cols[name] = getattr(self, name)
        if self.loop_drifts is not None and self.loop_drifts.shape[1] > 1:
            for j in range(self.loop_drifts.shape[1]):
                cols[f"loop_drift_{j+1}"] = self.loop_drifts[:, j]
        if self.qd is not None:
            for j in range(self.qd.shape[1]):
                cols[f"qd_{j+1}"] = self.qd[:, j]
        return cols


def _locate_crossings(t, ind, n):
    out = []
    for k in range(1, n):
        a, b = ind[k - 1], ind[k]
        if np.sign(a) != np.sign(b) and np.sign(a) != 0 and np.sign(b) != 0:
            tc = t[k - 1] + (t[k] - t[k - 1]) * a / (a - b)
            out.append(CrossingEvent(float(tc), int(np.sign(a)), int(np.sign(b))))
    return out


def _crossing_success(res: Result, window: float):
    """Planned crossing j succeeds when the plant is in the planned mode before it and in
    the planned mode after it, checked ``window`` s (or halfway to the neighbouring planned
    crossing) on either side, and an actual crossing was located in between."""
    n = res.n_valid
    t = res.t[:n]
    mode = res.assembly_mode[:n]
    plan = res.planned_crossings
    out = []
    for j, c in enumerate(plan):
        lo = c["t"] - window if j == 0 else max(c["t"] - window, 0.5 * (plan[j - 1]["t"] + c["t"]))
        hi = c["t"] + window if j == len(plan) - 1 else min(c["t"] + window,
                                                             0.5 * (plan[j + 1]["t"] + c["t"]))
        ok_range = n > 0 and t[-1] >= hi
        before = int(mode[np.searchsorted(t, lo)]) if ok_range else 0
        after = int(mode[min(np.searchsorted(t, hi), n - 1)]) if ok_range else 0
        actual = [e for e in res.crossings if lo <= e.t <= hi]
        out.append({"t_planned": c["t"], "t": actual[0].t if actual else None,
                    "mode_before": before, "mode_after": after,
                    "planned_mode_before": c["mode_before"], "planned_mode_after": c["mode_after"],
                    "n_actual_crossings": len(actual),
                    "success": bool(ok_range and before == c["mode_before"]
                                    and after == c["mode_after"] and len(actual) >= 1)})
    return out


def _metrics(res: Result, near: float):
    n = res.n_valid
    tau = res.tau_cmd[:n]
    err = res.error[:n]
    dtau = np.abs(np.diff(tau, axis=0)) if n > 1 else np.zeros((0, tau.shape[1]))
    tmid = res.t[1:n]
    near_mask = np.zeros(len(tmid), bool)
    for c in res.planned_crossings:
        near_mask |= np.abs(tmid - c["t"]) <= near
    crossings = _crossing_success(res, window=0.1)
    fin = n - 1
    m = {
        "status": res.status,
        "crossings": [{"t": c["t"], "t_planned": c["t_planned"], "mode_before": c["mode_before"],
                       "mode_after": c["mode_after"],
                       "planned_mode_after": c["planned_mode_after"], "success": c["success"]}
                      for c in crossings],
        "all_crossings_succeeded": bool(crossings) and all(c["success"] for c in crossings)
        and res.status in ("ok", "saturated"),
        "peak_abs_torque_nm": np.max(np.abs(tau), axis=0).tolist() if n else None,
        "peak_abs_applied_torque_nm": np.max(np.abs(res.tau[:n]), axis=0).tolist() if n else None,
        "max_torque_step_nm": float(dtau.max()) if dtau.size else 0.0,
        "max_torque_step_near_crossing_nm": float(dtau[near_mask].max()) if near_mask.any() else 0.0,
        "rms_error_rad": np.sqrt(np.mean(err**2, axis=0)).tolist() if n else None,
        "peak_error_rad": np.max(np.abs(err), axis=0).tolist() if n else None,
        "final_position_error_m": float(np.linalg.norm(res.x[fin] - res.x_des[fin])) if n else None,
        "final_mode": int(res.assembly_mode[fin]) if n else 0,
        "start_mode": int(res.assembly_mode[0]) if n else 0,
        "max_loop_drift_m": float(np.max(res.loop_drift[:n])) if n else None,
        "max_loop_drift_per_loop_m": (np.max(res.loop_drifts[:n], axis=0).tolist()
                                      if n and res.loop_drifts is not None else None),
        "time_sigma_p_below_1_s": float(np.sum(res.sigma_p[:n] < 1) / res.config["control_rate_hz"]),
        "torque_limit_hits": len(res.limit_hits),
        "time_sigma_below_1_s": float(np.sum(res.sigma[:n] < 1) / res.config["control_rate_hz"]),
        "n_samples": n,
    }
    return m


def simulate(plant, controller, reference, *, rate_hz: float = 1000.0, t_end=None,
             sensor: SensorModel | None = None, torque_limit=None, rng=None,
             divergence_bound: float = 0.5, near_crossing_s: float = 0.05,
             initial_state=None, progress=None) -> Result:
    """Run ``controller`` on ``plant`` along ``reference``.

    Parameters
    ----------
    plant : a :class:`~pkmcross.plants.Plant`.
    controller : object with ``reset()``, ``step(t, qa, qa_dot)`` and ``last`` diagnostics.
    reference : the trajectory (for the desired values recorded and the planned crossings).
    rate_hz : control rate, Hz (default 1 kHz). The plant integrates with its own step.
    t_end : s, default the reference's end.
    sensor : :class:`SensorModel` (default ideal).
    torque_limit : N·m, scalar or (n,), actuator saturation (None = none).
    rng : ``numpy.random.Generator``, int seed or None, for the sensor noise.
    divergence_bound : rad; a joint tracking error above it ends the run, status ``diverged``.
    near_crossing_s : half-width of the window around planned crossings for the
        ``max_torque_step_near_crossing_nm`` metric.
    initial_state : plant state to start from (default: at rest on the reference at t0).
    progress : optional callable(fraction) called as the run advances.

    Returns
    -------
    Result — ``status`` is ``ok``, ``saturated`` (torque limit hit at least once),
    ``diverged`` or ``plant_failure`` (non-finite plant state).
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
    if not (np.isfinite(divergence_bound) and divergence_bound > 0):
        raise ValueError(f"divergence_bound must be > 0 rad, got {divergence_bound!r}")
    sensor = SensorModel() if sensor is None else sensor
    n = plant.n_dof
    if torque_limit is not None:
        lim = np.broadcast_to(np.asarray(torque_limit, float), (n,)).copy()
        if not np.all(np.isfinite(lim)) or np.any(lim <= 0):
            raise ValueError(f"torque_limit must be > 0 N·m, got {torque_limit!r}")
    else:
        lim = None
    seed_info = rng if isinstance(rng, (int, np.integer)) or rng is None else "generator"
    rng = np.random.default_rng(rng)
    t0 = reference.t_start
    t_end = reference.t_end if t_end is None else float(t_end)
    T = 1.0 / rate_hz
    N = int(np.floor((t_end - t0) * rate_hz + 1e-9)) + 1
    t = t0 + T * np.arange(N)

    def nan(*shape):
        return np.full(shape, np.nan)

    indicator = getattr(plant, "crossing_indicator", plant.assembly_indicator)
    drifts = getattr(plant, "loop_drifts", lambda z: (plant.loop_drift(z),))
    rec = dict(qa=nan(N, n), qa_dot=nan(N, n), x=nan(N, 2), x_est=nan(N, 2), tau_cmd=nan(N, n),
               tau=nan(N, n), sigma=nan(N), sigma_s=nan(N), sigma_p=nan(N), sigma_sp=nan(N),
               inv_kappa_A=nan(N), inv_kappa_Jd=nan(N), assembly_indicator=nan(N),
               loop_drift=nan(N))
    passive_of = getattr(plant, "passive_joints", None)
    qa_des, qa_dot_des, _ = reference.joint(t)
    x_des, _, _ = reference.cartesian(t)
    planned_mode = reference.assembly_mode(t)

    if initial_state is None:
        x0, _, _ = reference.cartesian(t0)
        q0, _, _ = reference.joint(t0)
        z = plant.initial_state(x0, q0)
    else:
        z = np.asarray(initial_state, float)
    controller.reset()
    status = "ok"
    hits = []
    prev_meas = None
    prev_q_meas = None
    filled = 0
    for k in range(N):
        qa, qa_dot = plant.joints(z)
        x, _ = plant.platform(z)
        if not (np.all(np.isfinite(z))):
            status = "plant_failure"
            break
        rec["qa"][k], rec["qa_dot"][k], rec["x"][k] = qa, qa_dot, x
        rec["assembly_indicator"][k] = indicator(z)
        dr = drifts(z)
        if k == 0:
            rec["loop_drifts"] = nan(N, len(dr))
            if passive_of is not None:
                rec["qd"] = nan(N, len(passive_of(z)[0]))
        rec["loop_drifts"][k] = dr
        if passive_of is not None:
            rec["qd"][k] = passive_of(z)[0]
        rec["loop_drift"][k] = max(dr)
        # sensor
        q_m = sensor.quantise(qa + (rng.normal(size=n) * sensor.noise_std if sensor.noise_std else 0))
        if sensor.velocity == "difference":
            v_m = np.zeros(n) if prev_q_meas is None else (q_m - prev_q_meas) / T
        else:
            v_m = qa_dot + (rng.normal(size=n) * sensor.velocity_noise_std
                            if sensor.velocity_noise_std else 0)
        prev_q_meas = q_m
        meas = (q_m, v_m)
        if sensor.delay:
            meas, prev_meas = (prev_meas if prev_meas is not None else meas), meas
        tau_cmd = controller.step(t[k], *meas)
        d = controller.last
        rec["tau_cmd"][k] = tau_cmd
        rec["sigma"][k], rec["sigma_s"][k], rec["sigma_p"][k] = d.sigma, d.sigma_s, d.sigma_p
        rec["sigma_sp"][k] = d.sigma_sp
        rec["inv_kappa_A"][k], rec["inv_kappa_Jd"][k] = d.inv_kappa_A, d.inv_kappa_Jd
        rec["x_est"][k] = d.x_est if np.size(d.x_est) == 2 else np.nan
        tau = tau_cmd
        if lim is not None and np.any(np.abs(tau_cmd) > lim):
            tau = np.clip(tau_cmd, -lim, lim)
            hits.append({"t": float(t[k]), "joints": np.flatnonzero(np.abs(tau_cmd) > lim).tolist()})
        rec["tau"][k] = tau
        filled = k + 1
        if np.max(np.abs(qa_des[k] - qa)) > divergence_bound:
            status = "diverged"
            break
        if k < N - 1:
            with np.errstate(all="ignore"):
                z = plant.step(z, tau, T)
        if progress is not None and (k % max(1, N // 50) == 0 or k == N - 1):
            progress((k + 1) / N)
    if status == "ok" and hits:
        status = "saturated"
    ind = rec["assembly_indicator"]
    mode = np.where(np.isnan(ind), 0, np.where(ind >= 0, 1, -1)).astype(int)
    res = Result(controller=getattr(controller, "name", type(controller).__name__), status=status,
                 n_valid=filled, t=t, qa_des=qa_des, qa_dot_des=qa_dot_des, x_des=x_des,
                 assembly_mode=mode, planned_mode=planned_mode, **rec)
    res.crossings = _locate_crossings(t, ind, filled)
    res.planned_crossings = [{"t": c.t_s, "mode_before": c.assembly_mode_before,
                              "mode_after": c.assembly_mode_after} for c in reference.crossings]
    res.limit_hits = hits
    res.config = {"control_rate_hz": rate_hz, "t_end": t_end, "sensor": asdict(sensor),
                  "torque_limit_nm": None if lim is None else lim.tolist(), "seed": seed_info,
                  "divergence_bound_rad": divergence_bound, "plant": plant.describe(),
                  "reference": getattr(reference, "name", "custom"),
                  "kind": getattr(reference, "kind", "type2")}
    res.metrics = _metrics(res, near_crossing_s)
    return res
