"""The record of one closed-loop run: fixed-shape time series, events, metrics, config."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Result", "CrossingEvent", "SERIES"]


@dataclass(frozen=True)
class CrossingEvent:
    """A sign change of the plant's crossing indicator between two control samples."""

    t: float
    mode_before: int
    mode_after: int


#: time series of a Result and their shape given (N samples, n joints, n_d passive joints)
SERIES = {
    "qa": "n", "qa_dot": "n", "qa_des": "n", "qa_dot_des": "n", "x": "n", "x_des": "n",
    "x_est": "n", "tau_cmd": "n", "tau": "n", "sigma": "", "sigma_s": "", "sigma_p": "",
    "sigma_sp": "", "inv_kappa_A": "", "inv_kappa_Jd": "", "criterion_residual": "",
    "ctrl_flags": "", "crossing_indicator": "", "loop_drift": "", "qd": "d", "qd_des": "d",
}


@dataclass
class Result:
    """Time series (fixed shapes), events, metrics and the configuration of one run.

    Arrays (N control samples, n actuated joints = platform coordinates, n_d passive):
    t (N,) s; qa, qa_dot, qa_des, qa_dot_des (N, n); x, x_des, x_est (N, n) platform pose
    (units per ``config["coordinate_units"]``); tau_cmd (controller output) and tau
    (applied, after the actuator limit) (N, n); sigma, sigma_s, sigma_p, sigma_sp,
    inv_kappa_A, inv_kappa_Jd, criterion_residual (N,) and ctrl_flags (N,) int from the
    controller's diagnostics (NaN / 0 for a controller without them); crossing_indicator
    (N,) from the plant — normalised det A for a type 2 reference, det J_d for an LPJTS
    one — and assembly_mode (N,) int its sign; planned_mode (N,) int the reference's;
    loop_drift (N,) and loop_drifts (N, n_loops) m; qd, qd_des (N, n_d) when the plant
    reports passive joints. Samples after an early stop are NaN (modes 0); ``n_valid``
    counts the filled ones.

    With an observer (``simulate(..., observer=...)``): observed_mode (N,) int, the
    observer's confident mode label per sample (0 = undecided), observer_llr (N,) its
    log-likelihood ratio, observed_x (N, n) the pose of the branch it decided (NaN when
    undecided), observed_inv_kappa (N,) its 1/κ at the measured joints
    (:attr:`~pkmcross.observer.ModeDecision.inv_kappa`: the third verdict, "still
    singular", reads it); ``stop`` reports a stop after a failed crossing (``on_failed_crossing=
    "stop"``), None otherwise. All None without an observer.

    ``metrics`` (:func:`pkmcross.simulation.metrics.compute_metrics`): plain data with the
    unit of each metric in ``metrics["units"]``; the keys of earlier releases
    (``peak_abs_torque_nm``…, :data:`~pkmcross.simulation.metrics.RENAMED_METRICS`) still
    read, with a DeprecationWarning naming the new key.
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
    criterion_residual: np.ndarray
    ctrl_flags: np.ndarray
    crossing_indicator: np.ndarray
    assembly_mode: np.ndarray
    planned_mode: np.ndarray
    loop_drift: np.ndarray
    loop_drifts: np.ndarray
    qd: np.ndarray | None = None
    qd_des: np.ndarray | None = None
    observed_mode: np.ndarray | None = None
    observer_llr: np.ndarray | None = None
    observed_x: np.ndarray | None = None
    observed_inv_kappa: np.ndarray | None = None
    stop: dict | None = None
    crossings: list = field(default_factory=list)
    planned_crossings: list = field(default_factory=list)
    limit_hits: list = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)

    @property
    def error(self) -> np.ndarray:
        """Joint tracking error qa_des − qa, (N, n)."""
        return self.qa_des - self.qa

    def plot(self, path, **kw):
        """Deprecated: ``pkmcross.viz.plotting.fig5(result, path)`` draws the Fig. 5-style
        figure of a run (the figures sit above the simulation, issue 21)."""
        import warnings
        warnings.warn("Result.plot is deprecated: use pkmcross.viz.plotting.fig5(result, path)",
                      DeprecationWarning, stacklevel=2)
        from pkmcross.viz.plotting import fig5
        return fig5(self, path, **kw)

    def columns(self) -> dict:
        """Flat columns for CSV output, named after the mechanism's joints and coordinates."""
        jn = self.config.get("joint_names") or [str(j + 1) for j in range(self.qa.shape[1])]
        cn = self.config.get("coordinate_names") or [str(j) for j in range(self.x.shape[1])]
        cols = {"t": self.t}
        for name in ("qa", "qa_dot", "qa_des", "qa_dot_des", "tau_cmd", "tau"):
            arr = getattr(self, name)
            for j in range(arr.shape[1]):
                cols[f"{name}_{jn[j]}"] = arr[:, j]
        err = self.error
        for j in range(err.shape[1]):
            cols[f"error_{jn[j]}"] = err[:, j]
        for name in ("x", "x_des", "x_est"):
            arr = getattr(self, name)
            for j in range(arr.shape[1]):
                cols[f"{name}_{cn[j]}"] = arr[:, j]
        for name in ("sigma", "sigma_s", "sigma_p", "sigma_sp", "inv_kappa_A", "inv_kappa_Jd",
                     "criterion_residual", "ctrl_flags", "crossing_indicator", "assembly_mode",
                     "planned_mode", "loop_drift"):
            cols[name] = getattr(self, name)
        if self.loop_drifts is not None and self.loop_drifts.shape[1] > 1:
            for j in range(self.loop_drifts.shape[1]):
                cols[f"loop_drift_{j+1}"] = self.loop_drifts[:, j]
        if self.qd is not None:
            for j in range(self.qd.shape[1]):
                cols[f"qd_{j+1}"] = self.qd[:, j]
        if self.observed_mode is not None:
            cols["observed_mode"] = self.observed_mode
            cols["observer_llr"] = self.observer_llr
            if self.observed_inv_kappa is not None:
                cols["observed_inv_kappa"] = self.observed_inv_kappa
        return cols
