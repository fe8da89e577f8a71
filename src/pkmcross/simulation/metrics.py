"""Events and metrics of a run, from its recorded arrays (shared by every loop).

* Crossings are sign changes of the plant's crossing indicator (det A for a type 2
  reference, det J_d for an LPJTS one), located by linear interpolation.
* A planned crossing succeeds when, ``window`` s on either side of it (or halfway to the
  neighbouring planned crossing), the plant is on the planned side of the locus, an actual
  crossing was located in between, and after it the plant is in the planned *branch*: of
  the branches the model admits at the plant's joints (DGM branches, or the passive
  branches for an LPJTS contact), the one the plant is in is the one nearest the reference.

Metric keys carry no unit (issue 21): the same key holds N·m and rad on the five-bar's
revolute joints and N and m on the 3-RPR's prismatic legs. ``metrics["units"]`` says which,
key by key (:func:`metric_units`), from the mechanism's ``joint_units`` and
``effort_units``. The keys of earlier releases, :data:`RENAMED_METRICS`, still read for one
release (:class:`Metrics`), with a DeprecationWarning naming the new key.
"""

from __future__ import annotations

import warnings

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.signs import crossing_times
from pkmcross.model.mechanism import EFFORT_UNITS, inv_cond
from pkmcross.simulation.result import CrossingEvent, Result

__all__ = ["locate_crossings", "crossing_success", "compute_metrics", "observer_metrics",
           "singular_zones", "metric_units", "Metrics", "RENAMED_METRICS",
           "OBSERVER_DEADLINE_S"]

#: the observer's decision must come within this time after the σ < 1 zone ends (issue 12)
OBSERVER_DEADLINE_S = 0.05

#: metric keys of earlier releases → the key now (issue 21: a unit in a name lied on the
#: 3-RPR, whose "_nm" efforts are N and "_rad" errors m). The one table of the renaming:
#: :class:`Metrics` reads the old keys through it for one release, the campaign store maps
#: its old column names from it.
RENAMED_METRICS = {
    # compute_metrics
    "peak_abs_torque_nm": "peak_abs_effort",
    "peak_abs_applied_torque_nm": "peak_abs_applied_effort",
    "max_torque_step_nm": "max_effort_step",
    "max_torque_step_near_crossing_nm": "max_effort_step_near_crossing",
    "rms_error_rad": "rms_error",
    "peak_error_rad": "peak_error",
    "final_position_error_m": "final_position_error",
    "max_loop_drift_m": "max_loop_drift",
    "max_loop_drift_per_loop_m": "max_loop_drift_per_loop",
    "time_sigma_below_1_s": "time_sigma_below_1",
    "time_sigma_p_below_1_s": "time_sigma_p_below_1",
    # observer_metrics (and each of its crossings)
    "decision_delay_s": "decision_delay",
    "decision_delay_after_robot_zone_s": "decision_delay_after_robot_zone",
    "deadline_s": "deadline",
    # the stop report (metrics["stop"], Result.stop)
    "peak_abs_torque_after_stop_nm": "peak_abs_effort_after_stop",
    "peak_abs_commanded_torque_after_stop_nm": "peak_abs_commanded_effort_after_stop",
    "time_to_rest_s": "time_to_rest",
    "brake_limit_nm": "brake_effort_limit",
    "gain_per_s": "brake_gain",
}


def _renamed(key, warn_stacklevel=3):
    """The new key of an old metric key (with its DeprecationWarning), else None."""
    new = RENAMED_METRICS.get(key) if isinstance(key, str) else None
    if new is not None:
        warnings.warn(f"metric {key!r} is renamed {new!r} (its unit is in metrics['units'] "
                      f"now); the old key is read for one release", DeprecationWarning,
                      stacklevel=warn_stacklevel)
    return new


class Metrics(dict):
    """A dict of metrics (plain data, JSON-ready) in which the keys of earlier releases
    (:data:`RENAMED_METRICS`) still read the new values, with a DeprecationWarning naming
    the new key. It holds, iterates and serialises the new keys only.

    >>> m = Metrics(peak_error=[0.1, 0.2])
    >>> import json; json.dumps(m)
    '{"peak_error": [0.1, 0.2]}'
    """

    __slots__ = ()

    def __missing__(self, key):
        new = _renamed(key)
        if new is not None and dict.__contains__(self, new):
            return dict.__getitem__(self, new)
        raise KeyError(key)

    def get(self, key, default=None):
        if dict.__contains__(self, key):
            return dict.__getitem__(self, key)
        new = _renamed(key)
        if new is not None and dict.__contains__(self, new):
            return dict.__getitem__(self, new)
        return default

    def __contains__(self, key):
        if dict.__contains__(self, key):
            return True
        new = _renamed(key)
        return new is not None and dict.__contains__(self, new)

    def copy(self):
        return Metrics(self)

    def __reduce__(self):
        return (Metrics, (dict(self),))


def _one(units) -> str:
    """One unit for a maximum over joints: theirs when they share it, else 'N·m or N'."""
    u = list(dict.fromkeys(units))
    return u[0] if len(u) == 1 else " or ".join(u)


def metric_units(joint_units, effort_units=None, coordinate_names=(), coordinate_units=(),
                 observer=False, stop=False) -> dict:
    """The unit of each metric of :func:`compute_metrics`, under the same keys: a string,
    or a list (one per actuated joint) for a per-joint metric, or a dict for a nested one
    (``crossings``: the unit of each key of every crossing). ``effort_units`` default from
    ``joint_units`` (rad → N·m, m → N); counts of samples are "samples", of events "count",
    ratios "1". Keys that are labels (status, modes, flags of success) have none."""
    ju = [str(u) for u in joint_units]
    eu = [str(u) for u in effort_units] if effort_units is not None else \
        [EFFORT_UNITS.get(u, "N·m") for u in ju]
    out = {"crossings": {"t": "s", "t_planned": "s"},
           "peak_abs_effort": eu, "peak_abs_applied_effort": eu,
           "max_effort_step": _one(eu), "max_effort_step_near_crossing": _one(eu),
           "rms_error": ju, "peak_error": ju,
           "final_position_error": "m",
           "final_error_per_coordinate": {str(c): str(u) for c, u in
                                          zip(coordinate_names, coordinate_units)},
           "max_loop_drift": "m", "max_loop_drift_per_loop": "m",
           "time_sigma_below_1": "s", "time_sigma_p_below_1": "s",
           "torque_limit_hits": "count", "controller_flags": "samples", "n_samples": "samples"}
    if observer:
        out["observer"] = {"crossings": {"t_planned": "s", "zone_start_t": "s",
                                         "zone_end_t": "s", "decision_delay": "s",
                                         "robot_zone_end_t": "s",
                                         "decision_delay_after_robot_zone": "s",
                                         "verdict_delay": "s",
                                         "confident_wrong_samples": "samples"},
                           "confident_wrong_samples": "samples", "decided_fraction": "1",
                           "deadline": "s", "lag_samples": "samples"}
    if stop:
        out["stop"] = {"t": "s", "sample": "samples", "llr": "1",
                       "x": [str(u) for u in coordinate_units], "qd": "rad",
                       "brake_effort_limit": eu, "brake_gain": "1/s",
                       "final_speed": [f"{u}/s" for u in ju],
                       "peak_abs_effort_after_stop": eu,
                       "peak_abs_commanded_effort_after_stop": eu, "time_to_rest": "s"}
    return out


def locate_crossings(t, ind, n):
    """Sign changes of ``ind`` among the first ``n`` samples → list of CrossingEvent.

    Counted across exact zeros (a sample exactly on the locus: the crossing is at that
    sample) and across NaN gaps (the side changed while the indicator could not be
    evaluated: placed by linear interpolation between the signed samples around the gap),
    by :func:`pkmcross.core.signs.crossing_times`."""
    n = max(int(n), 0)
    return [CrossingEvent(tc, c.before, c.after) for tc, c, _ in crossing_times(t[:n], ind[:n])]


def _branch_ok(res: Result, mechanism, kind, k):
    """Whether the plant at sample k is in the branch the reference plans (None when the
    model admits no branch at the plant's joints, e.g. under a geometry error)."""
    if mechanism is None:
        return None
    qa = res.qa[k]
    if kind == "lpjts":
        if res.qd is None or res.qd_des is None:
            return None
        cands = mechanism.passive_branches(res.x[k], qa)

        def dist(c, q):
            return float(np.linalg.norm(np.angle(np.exp(1j * (c - q)))))
        plant, plan = res.qd[k], res.qd_des[k]
    else:
        cands = mechanism.dgm_branches(qa)
        dist = mechanism.branch_distance
        plant, plan = res.x[k], res.x_des[k]
    if len(cands) == 0:
        return None
    i_plant = int(np.argmin([dist(c, plant) for c in cands]))
    i_plan = int(np.argmin([dist(c, plan) for c in cands]))
    return i_plant == i_plan


@renamed_kwargs(model="mechanism")
def crossing_success(res: Result, window: float, mechanism=None, kind="type2"):
    """Per planned crossing: located time, modes on either side, branch after it, success
    (see the module docstring)."""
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
        k_lo = int(np.searchsorted(t, lo)) if ok_range else 0
        k_hi = min(int(np.searchsorted(t, hi)), n - 1) if ok_range else 0
        before = int(mode[k_lo]) if ok_range else 0
        after = int(mode[k_hi]) if ok_range else 0
        branch = _branch_ok(res, mechanism, kind, k_hi) if ok_range else False
        actual = [e for e in res.crossings if lo <= e.t <= hi]
        out.append({"t_planned": c["t"], "t": actual[0].t if actual else None,
                    "mode_before": before, "mode_after": after,
                    "planned_mode_before": c["mode_before"], "planned_mode_after": c["mode_after"],
                    "n_actual_crossings": len(actual), "branch_after_ok": branch,
                    "success": bool(ok_range and before == c["mode_before"]
                                    and after == c["mode_after"] and len(actual) >= 1
                                    and branch is not False)})
    return out


@renamed_kwargs(model="mechanism")
def compute_metrics(res: Result, near: float, mechanism=None, kind="type2", window: float = 0.1):
    """Plain-data metrics of a run (JSON-ready, a :class:`Metrics`); ``mechanism`` classifies
    branches. ``units`` gives the unit of each (:func:`metric_units`): per-joint efforts
    and errors are in the actuated joints' units (N·m and rad for a revolute joint, N and m
    for a prismatic one)."""
    n = res.n_valid
    rate = res.config["control_rate_hz"]
    tau = res.tau_cmd[:n]
    err = res.error[:n]
    dtau = np.abs(np.diff(tau, axis=0)) if n > 1 else np.zeros((0, tau.shape[1]))
    tmid = res.t[1:n]
    near_mask = np.zeros(len(tmid), bool)
    for c in res.planned_crossings:
        near_mask |= np.abs(tmid - c["t"]) <= near
    crossings = crossing_success(res, window, mechanism, kind)
    fin = n - 1
    names = tuple(res.config.get("coordinate_names") or range(res.x.shape[1]))
    units = tuple(res.config.get("coordinate_units") or ("m",) * res.x.shape[1])
    pos = [j for j, u in enumerate(units) if u == "m"]       # positions only: no m + rad norm
    flags = res.ctrl_flags[:n].astype(int)
    ju = res.config.get("joint_units") or ("rad",) * res.qa.shape[1]
    eu = res.config.get("effort_units") or getattr(mechanism, "effort_units", None)
    return Metrics({
        "status": res.status,
        "crossings": [{k: c[k] for k in ("t", "t_planned", "mode_before", "mode_after",
                                         "planned_mode_after", "branch_after_ok", "success")}
                      for c in crossings],
        "all_crossings_succeeded": bool(crossings) and all(c["success"] for c in crossings)
        and res.status in ("ok", "saturated"),
        "peak_abs_effort": np.max(np.abs(tau), axis=0).tolist() if n else None,
        "peak_abs_applied_effort": np.max(np.abs(res.tau[:n]), axis=0).tolist() if n else None,
        "max_effort_step": float(dtau.max()) if dtau.size else 0.0,
        "max_effort_step_near_crossing": float(dtau[near_mask].max()) if near_mask.any() else 0.0,
        "rms_error": np.sqrt(np.mean(err**2, axis=0)).tolist() if n else None,
        "peak_error": np.max(np.abs(err), axis=0).tolist() if n else None,
        "final_position_error": float(np.linalg.norm(res.x[fin, pos] - res.x_des[fin, pos]))
        if n else None,
        "final_error_per_coordinate": {str(c): float(abs(res.x[fin, j] - res.x_des[fin, j]))
                                       for j, c in enumerate(names)} if n else None,
        "final_mode": int(res.assembly_mode[fin]) if n else 0,
        "start_mode": int(res.assembly_mode[0]) if n else 0,
        "max_loop_drift": float(np.max(res.loop_drift[:n])) if n else None,
        "max_loop_drift_per_loop": np.max(res.loop_drifts[:n], axis=0).tolist() if n else None,
        "time_sigma_below_1": float(np.sum(res.sigma[:n] < 1) / rate),
        "time_sigma_p_below_1": float(np.sum(res.sigma_p[:n] < 1) / rate),
        "torque_limit_hits": len(res.limit_hits),
        "controller_flags": {"held": int(np.sum(flags & 1 > 0)),
                             "estimate_projected": int(np.sum(flags & 2 > 0)),
                             "torque_clipped": int(np.sum(flags & 4 > 0))},
        "n_samples": n,
        **({"observer": observer_metrics(res, mechanism, kind)} if res.observed_mode is not None
           else {}),
        **({"stop": Metrics(res.stop)} if res.stop is not None else {}),
        "units": metric_units(ju, eu, names, units, observer=res.observed_mode is not None,
                              stop=res.stop is not None),
    })


def _zone_sigma(res: Result, mechanism, kind, eps: float = 0.1):
    """σ (N,) of the singular zone: the controller's (σ of eq. 39, or σ_p of eq. 42 for an
    LPJTS reference) or, when it recorded none, the blend of 1/κ at the desired state."""
    n = res.n_valid
    sig = (res.sigma_p if kind == "lpjts" else res.sigma)[:n]
    # a controller that blends records σ < 1 somewhere; one that does not (classic, PD, or
    # a σ always 1) gets the zone of the desired state
    if mechanism is None or (np.any(np.isfinite(sig)) and np.nanmin(sig) < 1.0):
        return np.where(np.isfinite(sig), sig, 1.0)
    out = np.ones(n)
    for k in range(n):
        qd = (res.qd_des[k] if res.qd_des is not None
              else mechanism.passive(res.x_des[k], res.qa_des[k]))
        A, _, _, _, Jd = mechanism.first_order(res.x_des[k], res.qa_des[k], qd)
        ik = inv_cond(Jd) if kind == "lpjts" else inv_cond(A / mechanism.x_weights)
        out[k] = min(1.0, max(0.0, ik / eps - 1.0))
    return out


@renamed_kwargs(model="mechanism")
def robot_sigma(res: Result, mechanism, kind="type2", eps: float = 0.1):
    """σ (N,) at the plant's own pose — the record's ``x`` (and ``qd``): where the *robot*
    is near the singularity, which is where the hypotheses of an observer coincide. The blend
    of eq. (39) (type 2, 1/κ of the weighted A) or eq. (42) (LPJTS, 1/κ(J_d)) with ``eps``;
    1 where the pose is not finite."""
    n = res.n_valid
    out = np.ones(n)
    for k in range(n):
        x, qa = res.x[k], res.qa[k]
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(qa))):
            continue
        try:
            qd = res.qd[k] if res.qd is not None else mechanism.passive(x, qa)
            A, _, _, _, Jd = mechanism.first_order(x, qa, qd)
        except (ValueError, np.linalg.LinAlgError):
            out[k] = 0.0              # the pose cannot be assembled: at the singularity
            continue
        ik = inv_cond(Jd) if kind == "lpjts" else inv_cond(A / mechanism.x_weights)
        out[k] = min(1.0, max(0.0, ik / eps - 1.0))
    return out


@renamed_kwargs(model="mechanism")
def singular_zones(res: Result, mechanism=None, kind="type2", sig=None):
    """(start, end) sample indices of the σ < 1 zone around each planned crossing (end: the
    first sample with σ = 1 again; (k, k) when the run has no σ < 1 sample near it). σ is the
    controller's (or ``sig``)."""
    n = res.n_valid
    if sig is None:
        eps = float(res.config.get("observer", {}).get("zone_eps") or 0.1)
        sig = _zone_sigma(res, mechanism, kind, eps)
    below = sig < 1.0
    runs, k = [], 0
    while k < n:
        if below[k]:
            j = k
            while j + 1 < n and below[j + 1]:
                j += 1
            runs.append((k, min(j + 1, n - 1)))
            k = j + 1
        else:
            k += 1
    out = []
    t = res.t
    for c in res.planned_crossings:
        if n and c["t"] > t[n - 1]:        # the run ended before it: an empty zone at its end
            out.append((n - 1, n - 1))
            continue
        kc = int(np.clip(np.searchsorted(t[:n], c["t"]), 0, max(n - 1, 0)))
        inside = [r for r in runs if r[0] <= kc <= r[1]]
        if inside:
            out.append(inside[0])
        elif runs:
            out.append(min(runs, key=lambda r: min(abs(r[0] - kc), abs(r[1] - kc))))
        else:
            out.append((kc, kc))
    return out


def _plant_branch_matches(res, mechanism, k_obs, k_plant, kind):
    """Whether the observer's decided pose at sample k_obs names the branch the plant is in
    at sample k_plant (None when the model admits no branch there)."""
    if mechanism is None or not np.all(np.isfinite(res.observed_x[k_obs])):
        return None
    qa = res.qa[k_plant]
    try:
        cands = mechanism.dgm_branches(qa)
    except ValueError:
        return None
    if len(cands) == 0:
        return None
    i_plant = int(np.argmin([mechanism.branch_distance(c, res.x[k_plant]) for c in cands]))
    i_obs = int(np.argmin([mechanism.branch_distance(c, res.observed_x[k_obs]) for c in cands]))
    return i_plant == i_obs


@renamed_kwargs(model="mechanism")
def observer_metrics(res: Result, mechanism=None, kind="type2", deadline=OBSERVER_DEADLINE_S,
                     eps=None):
    """The observer's scores (plain data).

    Per planned crossing: the σ < 1 zone (start, end) and, from its end, the first sample at
    which the observer is confident (``decision_delay``, s; None when it never is before the
    next zone or the run's end), the mode it then names (``observed_mode_after``, 0 when
    undecided), the plant's mode at the sample that decision is about
    (``true_mode_after``; the observer lags by its velocity half-width), ``correct`` (the
    same branch, decided within ``deadline`` s) and ``confident_wrong_samples`` in between.

    The planned zone is the controller's σ < 1 (the reference's). A robot that fails may
    linger near the singularity after it, where no observer can tell the branches apart; so
    the same scores are also given from the *robot's* exit — the first sample at or after
    the planned zone's end at which σ at the plant's own pose (:func:`robot_sigma`, with
    ``eps``, default the observer config's ``zone_eps`` or 0.1) is 1: ``robot_zone_end_t``,
    ``decision_delay_after_robot_zone`` and ``correct_after_robot_zone`` (equal to the
    planned ones when the robot has left with the plan). Without a model they are the same.
    Over the run: ``confident_wrong_samples`` — samples at which the observer is confident
    and names another mode (or branch, for mechanisms with more than two) than the plant's.

    The third verdict (issue 25), the one standing ``deadline`` s after the planned zone's
    end: ``"mode"`` when the observer named a branch by then (scored as ``correct``); else
    ``"still singular"`` when its encoders say the robot is still next to the singularity
    there (``observed_inv_kappa`` below 2 ``eps``: σ < 1 at the measured joints, a fold, or
    branches that just vanished) — the crossing has not happened when the plan says it has,
    scored against the plant: correct when the robot's own σ is < 1 at the sample the reading
    is about; else ``"undecided"`` (or a ``"mode"`` named late: not correct). With
    ``verdict_delay`` (s: when the standing verdict was first given) and ``verdict_correct``. Without a model, or a record without
    ``observed_inv_kappa``, the verdict is the branch verdict alone.
    """
    n = res.n_valid
    cfg = res.config.get("observer", {})
    lag = int(cfg.get("velocity_halfwidth", 0))
    rate = res.config["control_rate_hz"]
    obs = res.observed_mode[:n]
    truth = res.assembly_mode[:n]
    lagged = np.concatenate([truth[:1].repeat(min(lag, n)), truth[: max(n - lag, 0)]])[:n]
    wrong = (obs != 0) & (obs != lagged)
    multi = False
    if mechanism is not None and kind != "lpjts" and n:
        try:
            multi = len(mechanism.dgm_branches(res.qa[0])) > 2
        except ValueError:
            multi = False
    if multi:           # several branches per label: check the branch itself, every 10 ms
        step = max(1, int(round(0.01 * rate)))
        for k in range(lag, n, step):
            if obs[k] != 0 and not wrong[k]:
                ok = _plant_branch_matches(res, mechanism, k, k - lag, kind)
                if ok is False:
                    wrong[k] = True
    zones = singular_zones(res, mechanism, kind)
    if eps is None:
        eps = float(cfg.get("zone_eps") or 0.1)
    rsig = robot_sigma(res, mechanism, kind, eps) if mechanism is not None else None
    oik = getattr(res, "observed_inv_kappa", None)
    if oik is not None and rsig is not None:
        with np.errstate(invalid="ignore"):
            sing = np.asarray(oik[:n], float) < 2.0 * eps
    else:
        sing = np.zeros(n, dtype=bool)

    def verdict(z, hi):
        """(decision sample, mode named, truth, delay, correct) counted from sample z."""
        dec = np.flatnonzero(obs[z:hi + 1] != 0)
        kd = int(z + dec[0]) if dec.size else None
        after = int(obs[kd]) if kd is not None else 0
        kt = max(0, (kd if kd is not None else min(z + int(round(deadline * rate)), n - 1)) - lag)
        true_after = int(truth[kt]) if n else 0
        delay = None if kd is None else float((kd - z) / rate)
        correct = bool(kd is not None and delay <= deadline + 1e-12 and after == true_after)
        if correct and multi:
            correct = bool(_plant_branch_matches(res, mechanism, kd, kt, kind))
        return kd, after, true_after, delay, correct

    def third(z, hi, branch):
        """(verdict, delay, correct) standing at the deadline, counted from sample z."""
        kd, _, _, delay, correct = branch
        if kd is not None and delay <= deadline + 1e-12:
            return "mode", delay, bool(correct)     # a branch named in time
        kl = min(z + int(round(deadline * rate)), hi)
        if sing[kl]:
            k0 = kl                                  # named since the start of this run
            while k0 - 1 >= z + lag and sing[k0 - 1]:
                k0 -= 1
            truth = bool(rsig[max(0, kl - lag)] < 1.0)
            return "still singular", float((k0 - z) / rate), truth
        return ("undecided" if kd is None else "mode"), delay, False

    out = []
    plan = res.planned_crossings
    for j, (c, (z0, z1)) in enumerate(zip(plan, zones)):
        # up to the next planned crossing's zone (the run's end when it ends before that one)
        hi = zones[j + 1][0] - 1 if j + 1 < len(zones) and plan[j + 1]["t"] <= res.t[n - 1] \
            else n - 1
        hi = max(hi, z1)
        kd, after, true_after, delay, correct = verdict(z1, hi)
        v3, v3_delay, v3_ok = third(z1, hi, (kd, after, true_after, delay, correct))
        zr = z1                       # the robot's own exit from its σ < 1 zone
        if rsig is not None:
            clear = np.flatnonzero(rsig[z1:hi + 1] >= 1.0)
            zr = int(z1 + clear[0]) if clear.size else hi
        _, _, _, delay_r, correct_r = verdict(zr, hi) if zr != z1 else (
            kd, after, true_after, delay, correct)
        out.append(Metrics({"t_planned": c["t"], "planned_mode_after": c["mode_after"],
                    "zone_start_t": float(res.t[z0]), "zone_end_t": float(res.t[z1]),
                    "decision_delay": delay, "observed_mode_after": after,
                    "true_mode_after": true_after, "correct": correct,
                    "robot_zone_end_t": float(res.t[zr]),
                    "decision_delay_after_robot_zone": delay_r,
                    "correct_after_robot_zone": correct_r,
                    "crossed": true_after == c["mode_after"],
                    "observed_crossed": None if after == 0 else after == c["mode_after"],
                    "verdict": v3, "verdict_delay": v3_delay, "verdict_correct": v3_ok,
                    "confident_wrong_samples": int(np.sum(wrong[z1:hi + 1]))}))
    return Metrics({"crossings": out, "confident_wrong_samples": int(np.sum(wrong)),
                    "decided_fraction": float(np.mean(obs != 0)) if n else 0.0,
                    "deadline": deadline, "lag_samples": lag})
