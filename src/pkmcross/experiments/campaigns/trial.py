"""One trial of a campaign: a pure function of (config, cell index, trial index) → one row.

The trial's generator is ``numpy.random.default_rng(SeedSequence(seed, spawn_key=(cell,
trial)))``. It draws, in this order and always all of them (so a level of 0 still takes its
draws and the stream stays aligned):

1. the random factors (uniform, normal, choice), in schema order;
2. one ``u ~ U(-1, 1)`` per dynamic parameter of the case's mechanism (in
   ``dynamic_parameter_names`` order): relative error δ = level × u, plant value = model
   value × (1 + δ);
3. one ``u`` per geometric value (``geometry_parameter_names`` order): δ = level × u, m;
4. one ``u`` per actuated joint: the encoder's constant calibration offset, level × u;
5. then :func:`pkmcross.simulation.simulate` draws the sensor noise from the same generator.

The plant gets the perturbed parameters and the shifted geometry (the controller keeps the
nominal model); under a geometry error it starts at rest at the pose its own geometry gives
the reference's initial joints, ``true.dgm(qa0, previous=x0)``. Warnings raised while the
controller is built or run (the :class:`~pkmcross.control.ThresholdWarning` of ε_s > ε, …)
are recorded in the row, not shown. A trial that raises records status ``error`` and the
message; it does not stop the campaign.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from pkmcross.control import ThresholdWarning
from pkmcross.experiments.campaigns.config import CampaignConfig, schema
from pkmcross.experiments.cases import (ExperimentConfig, case_model_and_reference,
                                        make_controller, make_plant)
from pkmcross.identification.params import with_values
from pkmcross.simulation import SensorModel, simulate
from pkmcross.simulation.loop import control_grid

__all__ = ["TrialContext", "TrialDraw", "draw_trial", "run_trial", "simulate_trial",
           "trial_id", "parse_trial_id", "columns", "metric_columns", "metric_units",
           "context_for"]


def trial_id(cell: int, trial: int) -> str:
    """``c<cell>-t<trial>``, zero-padded (``c003-t0017``)."""
    return f"c{cell:03d}-t{trial:04d}"


def parse_trial_id(tid: str) -> tuple:
    """(cell, trial) of a trial id; ``ValueError`` when it is not one."""
    import re
    m = re.fullmatch(r"c(\d+)-t(\d+)", str(tid))
    if not m:
        raise ValueError(f"trial id must look like c003-t0017, got {tid!r}")
    return int(m.group(1)), int(m.group(2))


class TrialContext:
    """What the trials of a campaign share on one worker: the controller model, the
    reference and its tables on each control grid (tabulated once, reused by every trial
    at that rate)."""

    def __init__(self, cfg: CampaignConfig):
        self.cfg = cfg
        self.model, self.reference = case_model_and_reference(ExperimentConfig(case=cfg.case))
        m = self.model
        #: the controller's model: the case's, or with the ``[model]`` table's parameters
        #: (identified ones); the plant's truth is still drawn around ``model``
        self.controller_model = (with_values(m, dict(cfg.model)) if getattr(cfg, "model", ())
                                 else m)
        self.joint_names = tuple(m.joint_names)
        # J, E: the unit suffixes of the configuration's keys (sensor.noise_std_{J},
        # loop.torque_limit_{E}); the metric columns carry none (metric_units)
        self.J = "m" if m.joint_units[0] == "m" else "rad"
        self.E = "n" if self.J == "m" else "nm"
        self.joint_units = tuple(m.joint_units)
        self.effort_units = tuple(m.effort_units)
        self.n_crossings = len(self.reference.crossings)
        self._tables = {}
        self._controllers = {}

    def controller(self, name: str, ecfg):
        """A controller for a trial. One with offline tables (the LQR: ~1 s to build) is
        built once per configuration on this worker and copied for each trial."""
        key = (name, ecfg.rate_hz, ecfg.omega, ecfg.zeta, ecfg.eps, ecfg.eps_s, ecfg.eps_p,
               ecfg.estimator, ecfg.row_scale, ecfg.backend, ecfg.offset_bound)
        proto = self._controllers.get(key)
        if proto is not None:
            return proto.copy()
        ctrl = make_controller(name, self.controller_model, self.reference, ecfg)
        if callable(getattr(ctrl, "copy", None)):
            if len(self._controllers) > 16:
                self._controllers.clear()
            self._controllers[key] = ctrl
            return ctrl.copy()
        return ctrl

    def table(self, rate_hz: float):
        """The reference tabulated on the control grid of ``rate_hz`` (Hz), cached per rate."""
        if rate_hz not in self._tables:
            if len(self._tables) > 16:
                self._tables.clear()
            self._tables[rate_hz] = self.reference.tabulate(control_grid(self.reference, rate_hz))
        return self._tables[rate_hz]


_CONTEXTS: dict = {}


def context_for(cfg: CampaignConfig) -> TrialContext:
    """The worker's :class:`TrialContext` of ``cfg`` (made once per process and config)."""
    key = cfg.config_hash
    if key not in _CONTEXTS:
        if len(_CONTEXTS) > 4:
            _CONTEXTS.clear()
        _CONTEXTS[key] = TrialContext(cfg)
    return _CONTEXTS[key]


@dataclass
class TrialDraw:
    """The values of one trial: every factor (effective, by key), the drawn errors and the
    generator left for the sensor noise."""

    cell: int
    trial: int
    values: dict
    plant_errors: dict       # name → δ (fraction)
    geometry_errors: dict    # name → δ, m
    offsets: np.ndarray      # (n,) joint units
    rng: np.random.Generator


def draw_trial(cfg: CampaignConfig, cell: int, trial: int, ctx: TrialContext) -> TrialDraw:
    """Draw everything random of trial (cell, trial) (see the module docstring)."""
    if not 0 <= trial < cfg.trials_per_cell:
        raise ValueError(f"trial must be in [0, {cfg.trials_per_cell - 1}], got {trial}")
    grid = cfg.cell_values(cell)
    rng = np.random.default_rng(np.random.SeedSequence(cfg.seed, spawn_key=(cell, trial)))
    values = {}
    for f in cfg.factors:
        if f.mode == "value":
            v = f.values[0]
        elif f.mode == "grid":
            v = grid[f.key]
        elif f.mode == "uniform":
            v = float(rng.uniform(f.values[0], f.values[1]))
        elif f.mode == "normal":
            v = float(rng.normal(f.values[0], f.values[1]))
            if f.clip is not None:
                v = float(min(max(v, f.clip[0]), f.clip[1]))
        else:
            v = f.values[int(rng.integers(len(f.values)))]
        values[f.key] = v
    m = ctx.model

    def level(sec, name):
        own = values.get(f"{sec}.{name}")
        return float(values[f"{sec}.all"] if own is None else own)

    u = rng.uniform(-1.0, 1.0, size=len(m.dynamic_parameter_names))
    perr = {n: level("plant_error_fraction", n) * float(u[i])
            for i, n in enumerate(m.dynamic_parameter_names)}
    u = rng.uniform(-1.0, 1.0, size=len(m.geometry_parameter_names))
    gerr = {n: level("geometry_error_m", n) * float(u[i])
            for i, n in enumerate(m.geometry_parameter_names)}
    u = rng.uniform(-1.0, 1.0, size=m.n_dof)
    offsets = values[f"sensor.offset_level_{ctx.J}"] * u
    return TrialDraw(cell, trial, values, perr, gerr, offsets, rng)


def _effective(values: dict, ctx: TrialContext) -> dict:
    """Derived settings: gains as (ω, ζ, kp, kd), ε_s, the encoder quantum."""
    v = values
    kp, kd = v.get("controller.kp_per_s2"), v.get("controller.kd_per_s")
    if kp is not None:
        omega, zeta = math.sqrt(kp), kd / (2 * math.sqrt(kp))
    else:
        omega, zeta = v["controller.omega_rad_per_s"], v["controller.zeta"]
        kp, kd = omega**2, 2 * zeta * omega
    eps_s = v["controller.eps_s"]
    eps_s = v["controller.eps"] if eps_s is None else eps_s
    J = ctx.J
    counts = v.get("sensor.counts_per_rev")
    if v.get("sensor.encoder_bits") is not None:
        counts = 2 ** int(v["sensor.encoder_bits"])
    res = v.get(f"sensor.resolution_{J}")
    quantum = res if res is not None else (2 * math.pi / counts if counts else 0.0)
    bound = v.get(f"controller.offset_bound_{J}")
    bound = v[f"sensor.offset_level_{J}"] if bound is None else bound
    return {"omega": float(omega), "zeta": float(zeta), "kp": float(kp), "kd": float(kd),
            "eps_s": float(eps_s), "counts_per_rev": counts, "resolution": res,
            "quantum": float(quantum), "offset_bound": float(bound)}


def _true_mechanism(mechanism, draw: TrialDraw, distal_mass: float):
    """Plant parameters: geometry shifted, distal links given a mass (uniform bars on the
    shifted lengths), then every dynamic parameter scaled by 1 + δ."""
    true = (mechanism.shifted(draw.geometry_errors) if any(draw.geometry_errors.values())
            else mechanism)
    if distal_mass:
        true = true.replace(m12=distal_mass, m22=distal_mass, c12=true.l12 / 2,
                            c22=true.l22 / 2, I12=distal_mass * true.l12**2 / 12,
                            I22=distal_mass * true.l22**2 / 12)
    return true.scaled({k: 1.0 + d for k, d in draw.plant_errors.items()})


def _initial_state(plant, true, tab):
    """At rest on the reference's initial joints, at the pose the plant's own geometry
    gives them (branch nearest the reference's pose)."""
    qa0, x0 = tab.qa[0], tab.x[0]
    x = true.dgm(qa0, previous=x0)
    qd = None
    if true.n_d and tab.qd.size:
        qd = true.passive_nearest(x, qa0, tab.qd[0])
    return plant.initial_state(x, qa0, qd=qd)


def simulate_trial(cfg: CampaignConfig, cell: int, trial: int, ctx: TrialContext | None = None):
    """Run trial (cell, trial): returns (row dict, Result or None when it raised)."""
    ctx = context_for(cfg) if ctx is None else ctx
    draw = draw_trial(cfg, cell, trial, ctx)
    v, eff = draw.values, _effective(draw.values, ctx)
    J, E = ctx.J, ctx.E
    res, err, caught = None, "", []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sensor = SensorModel(
                counts_per_rev=eff["counts_per_rev"] if eff["resolution"] is None else None,
                resolution=eff["resolution"], noise_std=v[f"sensor.noise_std_{J}"],
                velocity=v["sensor.velocity"],
                velocity_noise_std=v[f"sensor.velocity_noise_std_{J}_per_s"],
                delay=v["sensor.delay"], offset=tuple(float(o) for o in draw.offsets))
            rate = float(v["loop.rate_hz"])
            lim = v[f"loop.torque_limit_{E}"]
            ecfg = ExperimentConfig(case=cfg.case, rate_hz=rate, omega=eff["omega"],
                                    zeta=eff["zeta"], eps=v["controller.eps"],
                                    eps_s=eff["eps_s"], eps_p=v["controller.eps_p"],
                                    row_scale=v["controller.row_scale"],
                                    estimator=v["controller.estimator"], torque_limit=lim,
                                    plant=v["plant.model"], plant_dt=v["plant.dt_s"],
                                    sensor=sensor, seed=cfg.seed,
                                    backend=v.get("loop.backend", "compiled"),
                                    offset_bound=eff["offset_bound"])
            true = _true_mechanism(ctx.model, draw, v.get("plant.distal_mass_kg", 0.0))
            plant = make_plant(true, ecfg)
            tab = ctx.table(rate)
            z0 = _initial_state(plant, true, tab) if any(draw.geometry_errors.values()) \
                else None
            ctrl = ctx.controller(v["controller.name"], ecfg)
            res = simulate(plant, ctrl, ctx.reference, rate_hz=rate, sensor=sensor,
                           torque_limit=lim, rng=draw.rng, table=tab, initial_state=z0)
    except Exception as e:      # a trial that cannot run is a result, not a crash
        err = " ".join(f"{type(e).__name__}: {e}".split())[:500]
        res = None
    thr = any(issubclass(w.category, ThresholdWarning) for w in caught)
    others = sorted({" ".join(f"{w.category.__name__}: {w.message}".split())[:200]
                     for w in caught if not issubclass(w.category, ThresholdWarning)})
    row = _row(cfg, ctx, draw, eff, res, err, thr, "; ".join(others))
    return row, res


def run_trial(cfg: CampaignConfig, cell: int, trial: int, ctx: TrialContext | None = None) -> dict:
    """The row of trial (cell, trial) (see :func:`columns` for its columns)."""
    return simulate_trial(cfg, cell, trial, ctx)[0]


# --------------------------------------------------------------------------- the row

def _factor_type(key, cfg) -> str:
    k = schema(cfg.case)[key]
    return {"float": "float64", "int": "int64", "str": "string", "bool": "bool"}[k.kind]


def metric_columns(ctx: TrialContext) -> list:
    """(name, type) of the metrics of a row, in order. The names carry no unit (the same
    column holds N·m on the five-bar and N on the 3-RPR): :func:`metric_units` gives them."""
    cols = [("status", "string"), ("error", "string"), ("threshold_warning", "bool"),
            ("warnings", "string"), ("crossings_ok", "bool"), ("crossings_ok_count", "int64"),
            ("crossings_planned", "int64")]
    for j in range(1, ctx.n_crossings + 1):
        cols += [(f"crossing{j}.ok", "bool"), (f"crossing{j}.mode_after", "int64"),
                 (f"crossing{j}.planned_mode_after", "int64"), (f"crossing{j}.t", "float64")]
    cols += [("final_mode", "int64")]
    for base in ("peak_abs_effort", "peak_abs_applied_effort", "peak_error", "rms_error"):
        cols += [(f"{base}.{n}", "float64") for n in ctx.joint_names]
    cols += [("peak_abs_effort_max", "float64"), ("peak_error_max", "float64"),
             ("max_effort_step", "float64"), ("max_effort_step_near_crossing", "float64"),
             ("final_position_error", "float64"), ("max_loop_drift", "float64"),
             ("torque_limit_hits", "int64"), ("time_sigma_below_1", "float64"),
             ("time_sigma_p_below_1", "float64"), ("flags.held", "int64"),
             ("flags.estimate_projected", "int64"), ("flags.torque_clipped", "int64"),
             ("n_samples", "int64")]
    return cols


def _one(units) -> str:
    u = list(dict.fromkeys(units))
    return u[0] if len(u) == 1 else " or ".join(u)


def metric_units(ctx: TrialContext) -> dict:
    """The unit of each metric column of :func:`metric_columns` that has one (from the
    case's mechanism: efforts N·m or N, errors rad or m per joint; times s; counts of
    samples "samples", of limit hits "count"); labels and flags have none."""
    out = {f"crossing{j}.t": "s" for j in range(1, ctx.n_crossings + 1)}
    for base, units in (("peak_abs_effort", ctx.effort_units),
                        ("peak_abs_applied_effort", ctx.effort_units),
                        ("peak_error", ctx.joint_units), ("rms_error", ctx.joint_units)):
        out.update({f"{base}.{n}": u for n, u in zip(ctx.joint_names, units)})
    e, j = _one(ctx.effort_units), _one(ctx.joint_units)
    out.update({"peak_abs_effort_max": e, "peak_error_max": j, "max_effort_step": e,
                "max_effort_step_near_crossing": e, "final_position_error": "m",
                "max_loop_drift": "m", "torque_limit_hits": "count",
                "time_sigma_below_1": "s", "time_sigma_p_below_1": "s",
                "flags.held": "samples", "flags.estimate_projected": "samples",
                "flags.torque_clipped": "samples", "n_samples": "samples"})
    return out


def columns(cfg: CampaignConfig, ctx: TrialContext) -> list:
    """(name, type) of every column of a row, in order: identity, every factor (its value
    in this trial), the effective settings, the drawn errors, the metrics. Types are
    ``int64``, ``float64``, ``bool``, ``string`` and ``list<int64>``."""
    m, J = ctx.model, ctx.J
    cols = [("campaign_id", "string"), ("trial_id", "string"), ("cell", "int64"),
            ("trial", "int64"), ("seed", "int64"), ("spawn_key", "list<int64>")]
    cols += [(f.key, _factor_type(f.key, cfg)) for f in cfg.factors]
    cols += [("effective.omega_rad_per_s", "float64"), ("effective.zeta", "float64"),
             ("effective.kp_per_s2", "float64"), ("effective.kd_per_s", "float64"),
             ("effective.eps_s", "float64"), (f"effective.quantum_{J}", "float64")]
    cols += [(f"drawn.plant_error_fraction.{n}", "float64") for n in m.dynamic_parameter_names]
    cols += [(f"drawn.geometry_error_m.{n}", "float64") for n in m.geometry_parameter_names]
    cols += [(f"drawn.sensor.offset_{J}.{n}", "float64") for n in ctx.joint_names]
    return cols + metric_columns(ctx)


def _row(cfg, ctx, draw, eff, res, err, thr, others) -> dict:
    J = ctx.J
    nan = float("nan")
    row = {"campaign_id": cfg.campaign_id, "trial_id": trial_id(draw.cell, draw.trial),
           "cell": draw.cell, "trial": draw.trial, "seed": cfg.seed,
           "spawn_key": [draw.cell, draw.trial]}
    for f in cfg.factors:
        v = draw.values[f.key]
        row[f.key] = (nan if v is None else float(v)) if _factor_type(f.key, cfg) == "float64" \
            else v
    row["controller.eps_s"] = eff["eps_s"]
    row.update({"effective.omega_rad_per_s": eff["omega"], "effective.zeta": eff["zeta"],
                "effective.kp_per_s2": eff["kp"], "effective.kd_per_s": eff["kd"],
                "effective.eps_s": eff["eps_s"], f"effective.quantum_{J}": eff["quantum"]})
    for n, d in draw.plant_errors.items():
        row[f"drawn.plant_error_fraction.{n}"] = d
    for n, d in draw.geometry_errors.items():
        row[f"drawn.geometry_error_m.{n}"] = d
    for n, o in zip(ctx.joint_names, draw.offsets):
        row[f"drawn.sensor.offset_{J}.{n}"] = float(o)
    row.update({"error": err, "threshold_warning": bool(thr), "warnings": others})
    names = ctx.joint_names
    if res is None:
        for name, typ in metric_columns(ctx):
            if name not in row:
                row[name] = {"float64": nan, "int64": 0, "bool": False, "string": ""}[typ]
        row["status"] = "error"
        row["crossings_planned"] = ctx.n_crossings
        for j in range(1, ctx.n_crossings + 1):
            row[f"crossing{j}.planned_mode_after"] = int(
                ctx.reference.crossings[j - 1].assembly_mode_after)
        return row
    mt = res.metrics
    cr = mt["crossings"]
    row.update({"status": mt["status"], "crossings_ok": bool(mt["all_crossings_succeeded"]),
                "crossings_ok_count": int(sum(bool(c["success"]) for c in cr)),
                "crossings_planned": len(cr)})
    for j in range(1, ctx.n_crossings + 1):
        c = cr[j - 1] if j <= len(cr) else None
        row[f"crossing{j}.ok"] = bool(c["success"]) if c else False
        row[f"crossing{j}.mode_after"] = int(c["mode_after"]) if c else 0
        row[f"crossing{j}.planned_mode_after"] = int(c["planned_mode_after"]) if c else 0
        row[f"crossing{j}.t"] = nan if not c or c["t"] is None else float(c["t"])
    row["final_mode"] = int(mt["final_mode"])

    def per_joint(base, vals):
        for n, x in zip(names, vals if vals is not None else [nan] * len(names)):
            row[f"{base}.{n}"] = float(x)

    for base in ("peak_abs_effort", "peak_abs_applied_effort", "peak_error", "rms_error"):
        per_joint(base, mt[base])

    def fl(x):
        return nan if x is None else float(x)
    row["peak_abs_effort_max"] = fl(max(mt["peak_abs_effort"])) \
        if mt["peak_abs_effort"] else nan
    row["peak_error_max"] = fl(max(mt["peak_error"])) if mt["peak_error"] else nan
    flags = mt["controller_flags"]
    row.update({k: fl(mt[k]) for k in ("max_effort_step", "max_effort_step_near_crossing",
                                       "final_position_error", "max_loop_drift",
                                       "time_sigma_below_1", "time_sigma_p_below_1")})
    row.update({"torque_limit_hits": int(mt["torque_limit_hits"]),
                "flags.held": int(flags["held"]),
                "flags.estimate_projected": int(flags["estimate_projected"]),
                "flags.torque_clipped": int(flags["torque_clipped"]),
                "n_samples": int(mt["n_samples"])})
    return row
