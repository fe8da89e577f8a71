"""The paper's experiment as a library call: preset, controllers, plant, repeated trials.

Returns results and plain-data metrics; writing files is the CLI's job.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from .control import ClassicalCTC, PDFriction, SingularityCTC
from .lpjts import lpjts_demo
from .mechanisms.five_bar import FiveBar
from .mechanisms.five_bar_dyad import FiveBarDyad
from .plants import KKTFiveBar, PinocchioFiveBar, PinocchioFiveBarDyad
from .simulation import SensorModel, simulate
from .trajectory import paper_table2

__all__ = ["ExperimentConfig", "make_controller", "run_case", "run_trials", "CONTROLLERS",
           "CASES", "perturbed_plant_params", "case_model_and_reference"]

#: controllers each case compares, in order
CASES = {"paper-table2": ("singular", "classic", "pd"),
         "lpjts-demo": ("singular", "singular-eq24", "classic", "pd")}
CONTROLLERS = CASES["paper-table2"]


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything that defines a reproduction run (recorded with its results).

    Gains: the CTC laws use u = q̈_t + kd ė + kp e (eq. 55) with kp = ω², kd = 2ζω; the PD
    baseline uses the same ω and ζ scaled by the proximal inertias (N·m/rad).
    """

    case: str = "paper-table2"    # or "lpjts-demo"
    rate_hz: float = 1000.0
    omega: float = 30.0            # closed-loop natural frequency, rad/s
    zeta: float = 1.0
    eps: float = 0.1               # eq. (39)
    eps_s: float = 0.1             # eq. (52)
    eps_p: float = 0.1             # eq. (42); the LPJTS projection uses the same threshold
    row_scale: str = "paper"
    estimator: str = "desired"
    snap: bool = False
    torque_limit: float | None = None
    plant: str = "pinocchio"       # or "kkt"
    plant_dt: float = 1e-4
    true_m3_scale: float = 1.0
    true_zz_scale: float = 1.0
    true_distal_mass: float = 0.0  # kg per distal link (uniform bar), not in the model
    sensor: SensorModel = field(default_factory=SensorModel)
    seed: int = 0

    def __post_init__(self):
        if self.case not in CASES:
            raise ValueError(f"case must be one of {sorted(CASES)}, got {self.case!r}")
        if self.case == "lpjts-demo" and (self.plant != "pinocchio" or self.true_distal_mass):
            raise ValueError("the lpjts-demo case runs on the Pinocchio plant with massless "
                             "five-bar distal links (the dyad carries the passive dynamics)")
        for n in ("rate_hz", "omega", "zeta", "plant_dt", "true_m3_scale", "true_zz_scale"):
            v = getattr(self, n)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"{n} must be > 0, got {v!r}")
        if not (np.isfinite(self.true_distal_mass) and self.true_distal_mass >= 0):
            raise ValueError(f"true_distal_mass must be >= 0 kg, got {self.true_distal_mass!r}")
        if self.torque_limit is not None and not (np.isfinite(self.torque_limit) and self.torque_limit > 0):
            raise ValueError(f"torque_limit must be > 0 N·m, got {self.torque_limit!r}")
        if self.plant not in ("pinocchio", "kkt"):
            raise ValueError(f"plant must be 'pinocchio' or 'kkt', got {self.plant!r}")
        if self.estimator not in ("desired", "dgm"):
            raise ValueError(f"estimator must be 'desired' or 'dgm', got {self.estimator!r}")

    def to_json(self):
        d = asdict(self)
        return d


def true_params(model: FiveBar, cfg: ExperimentConfig) -> FiveBar:
    """The plant's physical parameters: the model scaled, plus optional distal links
    (uniform bars: centre at mid-length, inertia m l²/12)."""
    m = cfg.true_distal_mass
    return model.replace(m3=model.m3 * cfg.true_m3_scale, zz11=model.zz11 * cfg.true_zz_scale,
                         zz21=model.zz21 * cfg.true_zz_scale, m12=m, m22=m,
                         c12=model.l12 / 2, c22=model.l22 / 2, I12=m * model.l12**2 / 12,
                         I22=m * model.l22**2 / 12)


def perturbed_plant_params(model: FiveBar, rng, rel: float = 0.1):
    """Plant parameters with every identified parameter multiplied by 1 + δ, δ ~ U(−rel, rel)
    independently (zz11, zz21, m3, fs, foff). Returns (params, deltas dict)."""
    names = ["zz11", "zz21", "m3", "fs11", "fs21", "foff11"]
    d = dict(zip(names, rng.uniform(-rel, rel, size=len(names))))
    p = model.replace(zz11=model.zz11 * (1 + d["zz11"]), zz21=model.zz21 * (1 + d["zz21"]),
                      m3=model.m3 * (1 + d["m3"]),
                      fs=(model.fs[0] * (1 + d["fs11"]), model.fs[1] * (1 + d["fs21"])),
                      foff=(model.foff[0] * (1 + d["foff11"]), model.foff[1]))
    return p, {k: float(v) for k, v in d.items()}


def make_controller(name: str, model, reference, cfg: ExperimentConfig):
    """``singular`` (eq. 18 for type 2; eqs. 20–21 form for LPJTS), ``singular-eq24`` (the
    paper's LPJTS form), ``classic`` (eq. 12) or ``pd``; its ``name`` is set to ``name``."""
    ctrl = _make_controller(name, model, reference, cfg)
    ctrl.name = name
    return ctrl


def _make_controller(name, model, reference, cfg):
    kp, kd = cfg.omega**2, 2 * cfg.zeta * cfg.omega
    if name in ("singular", "singular-eq24"):
        return SingularityCTC(model, reference, kp, kd, eps=cfg.eps, eps_s=cfg.eps_s,
                              eps_p=cfg.eps_p, eps_sp=cfg.eps_p, estimator=cfg.estimator,
                              row_scale=cfg.row_scale,
                              lpjts_form="eq24" if name == "singular-eq24" else "eq20")
    if name == "classic":
        return ClassicalCTC(model, reference, kp, kd, estimator=cfg.estimator)
    if name == "pd":
        fb = getattr(model, "five_bar", model)
        Z = np.array([fb.zz11, fb.zz21])
        return PDFriction(model, reference, Z * kp, Z * kd)
    raise ValueError(f"controller must be one of {CASES[cfg.case]}, got {name!r}")


def make_plant(params, cfg: ExperimentConfig):
    if isinstance(params, FiveBarDyad):
        return PinocchioFiveBarDyad(params, dt=cfg.plant_dt)
    if cfg.plant == "kkt":
        return KKTFiveBar(params, dt=cfg.plant_dt)
    return PinocchioFiveBar(params, dt=cfg.plant_dt)


def case_model_and_reference(cfg: ExperimentConfig):
    """(controller model, reference) of the case."""
    if cfg.case == "lpjts-demo":
        model = FiveBarDyad.lpjts_demo()
        return model, lpjts_demo(model)
    model = FiveBar.ls2n()
    return model, paper_table2(model, snap=cfg.snap)


def plant_params(model, cfg: ExperimentConfig, base=None):
    """True parameters for the plant of the case (see :func:`true_params`)."""
    if isinstance(model, FiveBarDyad):
        fb = true_params(model.five_bar if base is None else base, cfg)
        return FiveBarDyad(five_bar=fb, C=model.C, l31=model.l31, l32=model.l32, m31=model.m31,
                           m32=model.m32, I31=model.I31, I32=model.I32,
                           leg_mode_default=model.leg_mode_default)
    return true_params(model if base is None else base, cfg)


def run_case(cfg: ExperimentConfig, controllers=None, progress=None):
    """Run the preset with each controller on the same plant.

    Returns (model, reference, {name: Result}). ``controllers`` defaults to the case's
    list in :data:`CASES`; ``progress(name, fraction)`` is called as each run advances.
    """
    controllers = CASES[cfg.case] if controllers is None else controllers
    model, ref = case_model_and_reference(cfg)
    params = plant_params(model, cfg)
    results = {}
    for name in controllers:
        ctrl = make_controller(name, model, ref, cfg)
        cb = (lambda f, n=name: progress(n, f)) if progress else None
        results[name] = simulate(make_plant(params, cfg), ctrl, ref, rate_hz=cfg.rate_hz,
                                 sensor=cfg.sensor, torque_limit=cfg.torque_limit,
                                 rng=np.random.default_rng(np.random.SeedSequence(cfg.seed)),
                                 progress=cb)
        results[name].config["experiment"] = cfg.to_json()
    return model, ref, results


def run_trials(cfg: ExperimentConfig, n: int, rel: float = 0.1, sensor: SensorModel | None = None,
               controller: str = "singular", progress=None) -> dict:
    """Repeated trials: each draws plant-parameter errors (±``rel``, uniform) and sensor
    noise from its own child of ``SeedSequence(cfg.seed).spawn(n)``.

    Returns plain data: per-trial seeds (entropy, spawn key), drawn errors, success and
    metrics, and the success count with the spread (median, min, max) of the metrics.
    """
    if int(n) != n or n < 1:
        raise ValueError(f"number of trials must be a positive integer, got {n!r}")
    sensor = sensor or SensorModel(counts_per_rev=2**17, noise_std=2e-5, velocity="difference")
    model, ref = case_model_and_reference(cfg)
    five = getattr(model, "five_bar", model)
    children = np.random.SeedSequence(cfg.seed).spawn(int(n))
    trials = []
    for i, ss in enumerate(children):
        rng = np.random.default_rng(ss)
        perturbed, deltas = perturbed_plant_params(five, rng, rel)
        params = plant_params(model, cfg, base=perturbed)
        ctrl = make_controller(controller, model, ref, cfg)
        res = simulate(make_plant(params, cfg), ctrl, ref, rate_hz=cfg.rate_hz, sensor=sensor,
                       torque_limit=cfg.torque_limit, rng=rng)
        m = res.metrics
        trials.append({"trial": i, "seed_entropy": ss.entropy, "spawn_key": list(ss.spawn_key),
                       "parameter_errors": deltas, "success": m["all_crossings_succeeded"],
                       "status": m["status"], "peak_abs_torque_nm": m["peak_abs_torque_nm"],
                       "peak_error_rad": m["peak_error_rad"], "rms_error_rad": m["rms_error_rad"],
                       "max_torque_step_near_crossing_nm": m["max_torque_step_near_crossing_nm"],
                       "final_position_error_m": m["final_position_error_m"]})
        if progress:
            progress((i + 1) / n)

    def spread(key, j=None):
        v = np.array([t[key] if j is None else t[key][j] for t in trials], float)
        return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}

    return {"controller": controller, "n": int(n), "seed": cfg.seed,
            "distributions": {"parameter_errors": f"uniform ±{rel:.0%} on zz11, zz21, m3, fs11, fs21, foff11 (plant vs model)",
                              "sensor": asdict(sensor)},
            "successes": int(sum(t["success"] for t in trials)),
            "spread": {"peak_abs_torque_nm": [spread("peak_abs_torque_nm", j) for j in range(2)],
                       "peak_error_rad": [spread("peak_error_rad", j) for j in range(2)],
                       "max_torque_step_near_crossing_nm": spread("max_torque_step_near_crossing_nm"),
                       "final_position_error_m": spread("final_position_error_m")},
            "trials": trials}
