"""Experiment cases as library calls: preset, controllers, plant, repeated trials.

A *case* names a mechanism, its reference preset and the controllers compared on it.
Returns results and plain-data metrics; writing files is the CLI's job.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from pkmcross import robots
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.control.crossing import CrossingCTC
from pkmcross.control.lqr import SingularityLQR
from pkmcross.core.checks import real
from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.experiments.batch import TrialSpec, run_batch
from pkmcross.model.idm import joint_space_classical
from pkmcross.observer.observer import ModeObserver, position_noise
from pkmcross.simulation import SensorModel, simulate
from pkmcross.simulation.loop import control_grid, measured_stream, prepare_run
from pkmcross.simulation.metrics import Metrics

__all__ = ["ExperimentConfig", "Case", "CASES", "make_controller", "make_plant", "run_case",
           "recorded_stream",
           "run_trials", "case_model_and_reference", "plant_params", "TRIAL_PARAMETERS",
           "TRIAL_SENSOR", "LINEAR_TRIAL_SENSOR", "trial_sensor", "observer_window"]


@dataclass(frozen=True)
class Case:
    """A named experiment: how to build its model and reference, which controllers it
    compares, which plants can run it, and the dynamic parameters its trials perturb.
    Made from a robot's registry entry (:mod:`pkmcross.robots`), one case per robot."""

    name: str
    model: object            # () -> Mechanism
    reference: object        # (mechanism, cfg) -> Reference
    controllers: tuple
    plants: tuple
    trial_parameters: tuple
    eps: float = 0.1         # ε = ε_s of eqs. (39), (52) unless the config sets them
    trial_sensor: object = None   # encoders of repeated trials (None: TRIAL_SENSOR)
    robot: object = None     # its registry entry


def _case(r) -> Case:
    return Case(r.case, r.build, lambda m, cfg, r=r: r.preset(m, snap=cfg.snap), r.controllers,
                r.plants, r.trial_parameters, eps=r.eps, trial_sensor=r.trial_sensor, robot=r)


#: the experiment cases, one per registered robot: case name → :class:`Case`
CASES = {r.case: _case(r) for r in robots.entries()}
#: kept for callers of the first versions
CONTROLLERS = CASES["paper-table2"].controllers
#: parameters the trials of the paper case perturb (the identified ones of sec. 4.1)
TRIAL_PARAMETERS = CASES["paper-table2"].trial_parameters
#: sensor of repeated trials: 17-bit encoders, 2e-5 rad noise, velocity by differencing
TRIAL_SENSOR = robots.get("five-bar").trial_sensor
#: sensor of trials on prismatic actuators: a 1 µm linear scale with 1 µm noise (a rotary
#: 17-bit encoder read as metres would be a 48 µm step)
LINEAR_TRIAL_SENSOR = robots.get("3rpr").trial_sensor


def trial_sensor(case: str) -> SensorModel:
    """The sensor repeated trials of ``case`` use by default (its robot's)."""
    return robots.by_case(case).trial_sensor


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything that defines a reproduction run (recorded with its results).

    Gains: the CTC laws use u = q̈_t + kd ė + kp e (eq. 55) with kp = ω², kd = 2ζω; the PD
    baseline uses the same ω and ζ scaled by the actuated-joint inertias (see
    :func:`make_controller`).
    """

    case: str = "paper-table2"
    rate_hz: float = 1000.0
    omega: float = 30.0            # closed-loop natural frequency, rad/s
    zeta: float = 1.0
    eps: float | None = None       # eq. (39); None: the case's (0.1 for the five-bar cases)
    eps_s: float | None = None     # eq. (52); None: equal to eps
    eps_p: float = 0.1             # eq. (42); the LPJTS projection uses the same threshold
    row_scale: str = "paper"
    estimator: str = "desired"
    snap: bool = False
    torque_limit: float | None = None
    plant: str = "kkt"             # "kkt" (compiled where possible) or "pinocchio"
    plant_dt: float = 1e-4
    true_m3_scale: float = 1.0
    true_zz_scale: float = 1.0
    true_distal_mass: float = 0.0  # kg per distal link (uniform bar), not in the model
    sensor: SensorModel = field(default_factory=SensorModel)
    seed: int = 0
    backend: str | None = None     # controllers' backend (None: compiled where available)
    #: the crossing controller's calibration accuracy β (joint units): |offset_i| ≤ β
    offset_bound: float = 0.0

    def __post_init__(self):
        if self.case not in CASES:
            raise ValueError(f"case must be one of {sorted(CASES)}, got {self.case!r}")
        c = CASES[self.case]
        if self.eps is None:
            object.__setattr__(self, "eps", c.eps)
        if self.eps_s is None:
            object.__setattr__(self, "eps_s", self.eps)
        if self.plant not in c.plants:
            raise ValueError(f"plant must be one of {list(c.plants)} for case {self.case}, "
                             f"got {self.plant!r}")
        if self.true_distal_mass and not c.robot.distal_mass:
            raise ValueError(f"the {self.case} case's robot ({c.robot.title}) takes no "
                             "distal-mass error (its distal links are massless, or it has "
                             "none); true_distal_mass must be 0")
        for n in ("rate_hz", "omega", "zeta", "plant_dt", "true_m3_scale", "true_zz_scale"):
            real(n, getattr(self, n), lo=0.0, lo_open=True)
        real("true_distal_mass", self.true_distal_mass, lo=0.0, what=" >= 0 kg")
        real("offset_bound", self.offset_bound, lo=0.0, what=" >= 0 (joint units)")
        real("torque_limit", self.torque_limit, lo=0.0, lo_open=True, allow_none=True,
             what=" > 0 N·m")
        for n in ("eps", "eps_s", "eps_p"):
            real(n, getattr(self, n), lo=0.0, hi=0.5, lo_open=True, hi_open=True)
        if self.estimator not in ("desired", "dgm"):
            raise ValueError(f"estimator must be 'desired' or 'dgm', got {self.estimator!r}")
        if self.row_scale not in ("paper", "matched"):
            raise ValueError(f"row_scale must be 'paper' or 'matched', got {self.row_scale!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if self.backend not in (None, "numpy", "compiled"):
            raise ValueError(f"backend must be 'numpy', 'compiled' or None, got {self.backend!r}")

    @property
    def controllers(self) -> tuple:
        """The controllers the case compares (``CASES[case].controllers``)."""
        return CASES[self.case].controllers

    def to_json(self):
        """Plain-data form of the configuration (stored in ``manifest.json``)."""
        return asdict(self)


@renamed_kwargs(model="mechanism")
def true_params(mechanism, cfg: ExperimentConfig):
    """The plant's physical parameters: the model with the config's scalings applied by its
    robot's entry (five-bar: platform mass m3, proximal inertias zz11 and zz21, optional
    distal links as uniform bars — centre at mid-length, inertia m l²/12; 3-RPR: platform
    mass and inertia)."""
    scales = {"m3": cfg.true_m3_scale, "zz": cfg.true_zz_scale,
              "distal_mass": cfg.true_distal_mass}
    return robots.for_mechanism(mechanism).true_params(mechanism, scales)


@renamed_kwargs(model="mechanism")
def plant_params(mechanism, cfg: ExperimentConfig, base=None):
    """True parameters for the plant of the case: the model (or ``base``, e.g. a perturbed
    copy) with the config's scalings (see :func:`true_params`)."""
    return true_params(mechanism if base is None else base, cfg)


@renamed_kwargs(model="mechanism")
def perturbed_plant_params(mechanism, rng, rel: float = 0.1, names=None):
    """Plant parameters with each parameter of ``names`` (default: the case's identified
    ones) multiplied by 1 + δ, δ ~ U(−rel, rel) independently, drawn in that order.
    Returns (params, deltas dict)."""
    names = TRIAL_PARAMETERS if names is None else tuple(names)
    d = dict(zip(names, rng.uniform(-rel, rel, size=len(names))))
    return mechanism.scaled({k: 1 + v for k, v in d.items()}), {k: float(v) for k, v in d.items()}


#: tracking error (rad or m) that ends a run with ``on_failed_crossing="stop"``: large, so
#: that a failed crossing goes on until the observer has seen it and the robot is stopped
STOP_DIVERGENCE_BOUND = float(np.pi)
#: the observer's default settings (ModeObserver keyword arguments); per case, see
#: :func:`make_observer`
OBSERVER_SETTINGS = dict(rel=0.1, threshold=10.0)
#: observer window of each case, s (its robot's observer settings)
CASE_WINDOW_S = {r.case: r.observer.get("window_s", 0.25) for r in robots.entries()}
#: the observer's encoder-noise floor for an ideal sensor, joint units: the observer
#: integrates the predicted accelerations linearly over each sample, which leaves errors of
#: order T³·jerk (≈ 1e-7 rad at 1 kHz on the paper's path), so a noise-free reading is not
#: explained to the nano-radian; a 17-bit encoder's step is 4.8e-5 rad
OBSERVER_NOISE_FLOOR = 1e-6


def observer_window(cfg: "ExperimentConfig", settings: dict | None = None) -> int:
    """Samples in the window of the case's observer at the config's rate (what
    :func:`make_observer` builds, without building it): the unit of its work per sample
    (:data:`pkmcross.simulation.loop.MAX_OBSERVER_WORK`)."""
    kw = dict(OBSERVER_SETTINGS if settings is None else settings)
    window_s = kw.get("window_s", CASE_WINDOW_S.get(cfg.case, 0.25))
    return max(2, int(round(float(window_s) * cfg.rate_hz)))


@renamed_kwargs(model="mechanism")
def make_observer(mechanism, ref, cfg: "ExperimentConfig", sensor: SensorModel | None = None,
                  settings: dict | None = None):
    """The assembly-mode observer of a case (:class:`~pkmcross.observer.observer.ModeObserver`):
    the model, the encoder noise of ``sensor`` (default the case's trial sensor; at least
    :data:`OBSERVER_NOISE_FLOOR`), the case's identified parameters trusted to ±10 %, and the
    case's window and regularity settings (``settings`` overrides them)."""
    sensor = trial_sensor(cfg.case) if sensor is None else sensor
    kw = dict(OBSERVER_SETTINGS if settings is None else settings)
    kw.setdefault("window_s", CASE_WINDOW_S.get(cfg.case, 0.25))
    for k, v in CASES[cfg.case].robot.observer.items():    # the robot's own settings
        kw.setdefault(k, v)
    noise = max(position_noise(sensor), OBSERVER_NOISE_FLOOR)
    return ModeObserver(mechanism, cfg.rate_hz, kind=getattr(ref, "kind", "type2"),
                        noise_std=noise, parameters=CASES[cfg.case].trial_parameters, **kw)


@renamed_kwargs(model="mechanism")
def make_controller(name: str, mechanism, reference, cfg: ExperimentConfig):
    """``singular`` (eq. 18 for type 2; eqs. 20–21 form for LPJTS), ``singular-eq24`` (the
    paper's LPJTS form), ``classic`` (eq. 12), ``pd`` or ``lqr`` (the singularity-robust LQR
    peer, :class:`~pkmcross.control.lqr.SingularityLQR`, at the config's rate, ω and ε);
    its ``name`` is set to ``name``.

    PD gains: ω² and 2ζω times the actuated joints' own inertia (the diagonal of M_a's
    actuated block: the proximal inertias zz11, zz21 on the five-bar); where the actuators
    carry no inertia of their own, the diagonal of the joint-space inertia of eq. (12) at
    the start of the reference."""
    ctrl = _make_controller(name, mechanism, reference, cfg)
    ctrl.name = name
    return ctrl


def _pd_inertia(mechanism, reference):
    s = reference.state(reference.t_start)
    dyn = mechanism.dynamics(s)
    Z = np.diag(dyn.Ma[:, :mechanism.n_dof]).copy()
    if np.all(Z > 0):
        return Z
    M, _ = joint_space_classical(mechanism.kinematics(s), dyn, mechanism.n_dof)
    return np.abs(np.diag(M))


def _make_controller(name, mechanism, reference, cfg):
    kp, kd = cfg.omega**2, 2 * cfg.zeta * cfg.omega
    if name in ("singular", "singular-eq24"):
        return SingularityCTC(mechanism, reference, kp, kd, eps=cfg.eps, eps_s=cfg.eps_s,
                              eps_p=cfg.eps_p, eps_sp=cfg.eps_p, estimator=cfg.estimator,
                              row_scale=cfg.row_scale, backend=cfg.backend,
                              lpjts_form="eq24" if name == "singular-eq24" else "eq20")
    if name == "crossing":
        return CrossingCTC(mechanism, reference, kp, kd, offset_bound=cfg.offset_bound,
                           eps=cfg.eps, eps_s=cfg.eps_s, eps_p=cfg.eps_p, eps_sp=cfg.eps_p,
                           estimator=cfg.estimator, row_scale=cfg.row_scale,
                           backend=cfg.backend)
    if name == "classic":
        return ClassicalCTC(mechanism, reference, kp, kd, estimator=cfg.estimator,
                            backend=cfg.backend)
    if name == "pd":
        Z = _pd_inertia(mechanism, reference)
        return PDFriction(mechanism, reference, Z * kp, Z * kd, backend=cfg.backend)
    if name == "lqr" and name in CASES[cfg.case].controllers:
        return SingularityLQR(mechanism, reference, rate_hz=cfg.rate_hz, omega=cfg.omega,
                              eps=cfg.eps, eps_s=cfg.eps_s, estimator=cfg.estimator,
                              backend=cfg.backend if cfg.estimator == "desired" else "numpy")
    raise ValueError(f"controller must be one of {CASES[cfg.case].controllers}, got {name!r}")


def make_plant(params, cfg: ExperimentConfig):
    """The case's plant with true parameters ``params``: ``kkt`` — the KKT five-bar in
    (qa, x) for massless distal links, otherwise the generic KKT plant; ``pinocchio`` —
    the independent Pinocchio closed chain. ``cfg.backend == "numpy"`` selects the KKT
    plants' numpy path (compiled otherwise)."""
    kb = "numpy" if cfg.backend == "numpy" else None
    return robots.for_mechanism(params).plant(cfg.plant, params, dt=cfg.plant_dt, backend=kb)


def case_model_and_reference(cfg: ExperimentConfig):
    """(controller model, reference) of the case. The presets are planned once per process
    for the same mechanism and arguments (:mod:`pkmcross.reference.presets`), so a second
    call returns the same reference; :func:`run_case` and :func:`run_trials` take the pair
    as ``planned`` to skip even the model's construction."""
    c = CASES[cfg.case]
    model = c.model()
    return model, c.reference(model, cfg)


def run_case(cfg: ExperimentConfig, controllers=None, progress=None, observe=False,
             on_failed_crossing="continue", planned=None, controller_model=None):
    """Run the case's reference with each controller on the same plant.

    Returns (model, reference, {name: Result}). ``controllers`` defaults to the case's
    list; ``progress(name, fraction)`` is called as each run advances. ``observe``: each run
    has the case's assembly-mode observer (:func:`make_observer`, fed the run's sensor) and
    records its decisions; with ``cfg.estimator == "dgm"`` the controller follows the
    observer's branch (its numpy backend: the compiled one cannot).
    ``on_failed_crossing="stop"`` (needs ``observe``) stops a run whose crossing the
    observer sees fail (see :func:`pkmcross.simulation.simulate`). ``planned``: the
    (model, reference) :func:`case_model_and_reference` gave for this ``cfg``, to reuse.
    ``controller_model``: the model the controllers (and observers) use when it is not the
    plant's (e.g. identified parameters, ``--model``); the plant is built from ``model``.
    """
    import dataclasses
    if on_failed_crossing not in ("continue", "stop"):
        raise ValueError(f"on_failed_crossing must be 'continue' or 'stop', got "
                         f"{on_failed_crossing!r}")
    if on_failed_crossing == "stop" and not observe:
        raise ValueError("on_failed_crossing='stop' needs observe=True (the observer tells "
                         "that a crossing failed)")
    controllers = CASES[cfg.case].controllers if controllers is None else controllers
    model, ref = case_model_and_reference(cfg) if planned is None else planned
    params = plant_params(model, cfg)
    cm = model if controller_model is None else controller_model
    table = ref.tabulate(control_grid(ref, cfg.rate_hz))      # one sampling for every run
    results = {}
    for name in controllers:
        ctrl = make_controller(name, cm, ref, cfg)
        obs = make_observer(cm, ref, cfg, cfg.sensor) if observe else None
        if obs is not None and getattr(getattr(ctrl, "estimator", None), "name", None) == "dgm" \
                and getattr(ctrl, "_fast", None) is not None:
            ctrl = make_controller(name, cm, ref, dataclasses.replace(cfg, backend="numpy"))
        cb = (lambda f, n=name: progress(n, f)) if progress else None
        # the observer replayed after a compiled run: its own bar (it can take longer)
        ocb = (lambda f, n=name: progress(f"{n} observer", f)) if progress and obs else None
        res = simulate(make_plant(params, cfg), ctrl, ref, rate_hz=cfg.rate_hz,
                       sensor=cfg.sensor, torque_limit=cfg.torque_limit,
                       rng=np.random.default_rng(np.random.SeedSequence(cfg.seed)),
                       progress=cb, table=table, observer=obs,
                       on_failed_crossing=on_failed_crossing, observer_progress=ocb,
                       # with a stop the observer is the safety net: a failed crossing runs
                       # on until it is seen and stopped, not cut at the default 0.5 rad
                       **({"divergence_bound": STOP_DIVERGENCE_BOUND}
                          if on_failed_crossing == "stop" else {}))
        res.config["experiment"] = cfg.to_json()
        results[name] = res
    return model, ref, results


def recorded_stream(case: str, seed: int = 0, t_end=None, rel: float = 0.1):
    """``(model, reference, parameter names, t, qa, q̇a, τ_prev)``: what the encoders of one
    closed-loop run of ``case`` measured (the singular CTC, every trial parameter off by up
    to ``rel``, the trial sensor, ``seed``), as an observer is fed it — the stream the
    observer's benchmark and its tests replay (one definition for both)."""
    cfg = ExperimentConfig(case=case)
    model, ref = case_model_and_reference(cfg)
    names = CASES[case].trial_parameters
    rng = np.random.default_rng(seed)
    pert, _ = perturbed_plant_params(model, rng, rel, names)
    params = plant_params(model, cfg, base=pert)
    res = simulate(make_plant(params, cfg), make_controller("singular", model, ref, cfg), ref,
                   sensor=TRIAL_SENSOR, rng=rng, t_end=t_end)
    rng = np.random.default_rng(seed)                  # the run's noise, drawn again
    perturbed_plant_params(model, rng, rel, names)
    run = prepare_run(make_plant(params, cfg), ref, rate_hz=cfg.rate_hz, t_end=t_end,
                      sensor=TRIAL_SENSOR, torque_limit=None, rng=rng, divergence_bound=0.5,
                      table=None)
    qm, vm, tp = measured_stream(res.qa, res.qa_dot, res.tau, run, res.n_valid)
    return model, ref, names, res.t[:res.n_valid], qm, vm, tp


def run_trials(cfg: ExperimentConfig, n: int, rel: float = 0.1, sensor: SensorModel | None = None,
               controller: str = "singular", progress=None, workers: int | None = None,
               planned=None, controller_model=None) -> dict:
    """Repeated trials: each draws plant-parameter errors (±``rel``, uniform, on the case's
    identified parameters) and sensor noise from its own child of
    ``SeedSequence(cfg.seed).spawn(n)``; runs through :func:`pkmcross.experiments.batch.run_batch`.

    Returns plain data: per-trial seeds (entropy, spawn key), drawn errors, success and
    metrics, and the success count with the spread (median, min, max) of the metrics, and
    ``units``, the unit of each metric (N·m/rad or N/m per joint, see
    :func:`pkmcross.simulation.metrics.metric_units`). The metric keys of earlier releases
    still read in the trial rows and the spread, with a DeprecationWarning.
    ``planned``: the (model, reference) :func:`case_model_and_reference` gave for this
    ``cfg``, to reuse. ``controller_model``: the controller's model when it is not the one
    the plants are drawn around (``--model``).
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"number of trials must be a positive integer, got {n!r}")
    rel = real("rel", rel, lo=0.0, hi=1.0, hi_open=True)
    sensor = sensor or trial_sensor(cfg.case)
    model, ref = case_model_and_reference(cfg) if planned is None else planned
    names = CASES[cfg.case].trial_parameters
    children = np.random.SeedSequence(cfg.seed).spawn(int(n))
    specs = []
    for i, ss in enumerate(children):
        rng = np.random.default_rng(ss)
        perturbed, deltas = perturbed_plant_params(model, rng, rel, names)
        specs.append(TrialSpec(index=i, params=plant_params(model, cfg, base=perturbed), rng=rng,
                               info={"trial": i, "seed_entropy": ss.entropy,
                                     "spawn_key": list(ss.spawn_key), "parameter_errors": deltas}))
    cm = model if controller_model is None else controller_model
    rows = run_batch(ref, specs, lambda: make_controller(controller, cm, ref, cfg),
                     lambda params: make_plant(params, cfg), rate_hz=cfg.rate_hz, sensor=sensor,
                     torque_limit=cfg.torque_limit, progress=progress, workers=workers)
    keys = ("status", "peak_abs_effort", "peak_error", "rms_error",
            "max_effort_step_near_crossing", "final_position_error")
    trials = []
    for spec, m in zip(specs, rows):
        trials.append(Metrics({**spec.info, "success": m["all_crossings_succeeded"],
                               **{k: m[k] for k in keys}}))
    nj = model.n_dof

    def spread(key, j=None):
        v = np.array([t[key] if j is None else t[key][j] for t in trials], float)
        return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max())}

    return {"controller": controller, "n": int(n), "seed": cfg.seed,
            "distributions": {"parameter_errors": f"uniform ±{rel:.0%} on {', '.join(names)} "
                              "(plant vs model)", "sensor": asdict(sensor)},
            "successes": int(sum(t["success"] for t in trials)),
            "spread": Metrics({"peak_abs_effort": [spread("peak_abs_effort", j) for j in range(nj)],
                               "peak_error": [spread("peak_error", j) for j in range(nj)],
                               "max_effort_step_near_crossing":
                               spread("max_effort_step_near_crossing"),
                               "final_position_error": spread("final_position_error")}),
            "units": {k: u for k, u in rows[0]["units"].items() if k in keys},
            "trials": trials}
