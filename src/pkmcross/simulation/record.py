"""The record of a run: the fixed-shape arrays both loops fill (one row per control
sample), the measured stream an observer reads back, and the Result built from a record."""

from __future__ import annotations

from dataclasses import asdict

import numpy as np

from pkmcross.core.signs import side_labels
from pkmcross.simulation.metrics import compute_metrics, locate_crossings
from pkmcross.simulation.result import Result

__all__ = ["empty_record", "measured_stream", "finish_result"]


def empty_record(N, n, n_d, n_loops):
    """The per-sample arrays of a run of ``N`` samples, filled with NaN: joint arrays (N, n),
    scalars (N,), loop drifts (N, n_loops), passive joints (N, n_d) or None."""
    nan = lambda *s: np.full(s, np.nan)  # noqa: E731
    rec = {k: nan(N, n) for k in ("qa", "qa_dot", "x", "x_est", "tau_cmd", "tau")}
    for k in ("sigma", "sigma_s", "sigma_p", "sigma_sp", "inv_kappa_A", "inv_kappa_Jd",
              "criterion_residual", "crossing_indicator", "loop_drift"):
        rec[k] = nan(N)
    rec["ctrl_flags"] = np.zeros(N)
    rec["loop_drifts"] = nan(N, n_loops)
    rec["qd"] = nan(N, n_d) if n_d else None
    return rec


def _observer_record(rec, N, n):
    """Add the observer's series to a record (observed mode per sample, 0 = undecided)."""
    rec["observed_mode"] = np.zeros(N, dtype=int)
    rec["observer_llr"] = np.full(N, np.nan)
    rec["observed_x"] = np.full((N, n), np.nan)
    rec["observed_inv_kappa"] = np.full(N, np.nan)


def _observer_store(rec, k, d):
    rec["observed_mode"][k] = d.mode
    rec["observer_llr"][k] = d.llr
    rec["observed_inv_kappa"][k] = d.inv_kappa
    if d.decided:
        rec["observed_x"][k] = d.x


def measured_stream(qa, qa_dot, tau, run, filled):
    """The encoder readings the controller saw, re-created from the plant's true joints
    ``qa``, ``qa_dot`` (N, n) of a record and the run's pre-drawn sensor draws, step for
    step as :func:`_simulate_python` (and the compiled loop) make them; and the torque
    applied over the period before each sample (from the record's applied ``tau``).
    Returns (qa_meas, qa_dot_meas, tau_prev), each (filled, n)."""
    sensor, n = run["sensor"], qa.shape[1]
    T = 1.0 / run["rate_hz"]
    f = filled
    qm = np.empty((f, n))
    vm = np.empty((f, n))
    for k in range(f):
        qm[k] = sensor.quantise(qa[k] + run["offset"] + run["nq"][k])
        if sensor.velocity == "difference":
            vm[k] = np.zeros(n) if k == 0 else (qm[k] - qm[k - 1]) / T
        else:
            vm[k] = qa_dot[k] + run["nv"][k]
    if sensor.delay and f > 1:
        qm = np.vstack([qm[:1], qm[:-1]])
        vm = np.vstack([vm[:1], vm[:-1]])
    tau_prev = np.vstack([np.zeros((1, n)), tau[: max(f - 1, 0)]])
    return qm, vm, tau_prev


def finish_result(name, status, filled, rec, hits, run, plant, reference, near_crossing_s,
                  extra_config=None) -> Result:
    """Build the Result of a run from its record and compute events and metrics."""
    tab = run["table"]
    ind = rec["crossing_indicator"]
    # the side of the locus; a sample exactly on it keeps the side before (pkmcross.core.signs)
    mode = side_labels(ind)
    m = reference.mechanism
    obs = {k: rec.pop(k) for k in ("observed_mode", "observer_llr", "observed_x",
                                  "observed_inv_kappa", "stop")
           if k in rec}
    res = Result(controller=name, status=status, n_valid=filled, t=run["t"], qa_des=tab.qa,
                 qa_dot_des=tab.qa_dot, x_des=tab.x, assembly_mode=mode,
                 planned_mode=tab.planned_mode,
                 qd_des=tab.qd if rec["qd"] is not None else None, **rec, **obs)
    res.crossings = locate_crossings(run["t"], ind, filled)
    res.planned_crossings = [{"t": c.t_s, "mode_before": c.assembly_mode_before,
                              "mode_after": c.assembly_mode_after} for c in reference.crossings]
    res.limit_hits = hits
    lim = run["lim"]
    res.config = {"control_rate_hz": run["rate_hz"], "t_end": run["t_end"],
                  "sensor": asdict(run["sensor"]),
                  "torque_limit_nm": None if lim is None else lim.tolist(), "seed": run["seed"],
                  "divergence_bound_rad": run["divergence_bound"], "plant": plant.describe(),
                  "reference": getattr(reference, "name", "custom"),
                  "kind": getattr(reference, "kind", "type2"),
                  "mechanism": type(m).__name__,
                  "coordinate_names": list(m.coordinate_names),
                  "coordinate_units": list(m.coordinate_units),
                  "joint_names": list(m.joint_names), "joint_units": list(m.joint_units),
                  "effort_units": list(m.effort_units)}
    if extra_config:
        res.config.update(extra_config)
    res.metrics = compute_metrics(res, near_crossing_s, m, res.config["kind"])
    return res
