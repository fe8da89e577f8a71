"""The assembly-mode observer study (issue 12): crossings that succeed and crossings that
honestly fail, the observer's verdict on each, and what ``on_failed_crossing="stop"`` does.

A *trial* is a pure function of its spec (family, settings, seeds) → one plain-data row:
the case's model and a reference of the family, plant parameters drawn with a model error
(uniform ±rel on the case's identified parameters), the case's trial sensor (17-bit encoders
with 2e-5 rad noise; the 3-RPR's legs a 1 µm linear scale; velocity by differencing), the case's singularity-crossing controller and a
:class:`~pkmcross.observer.observer.ModeObserver` that knows only the model, the encoder
noise and the ±10 % the identification is trusted to. The run watches (compiled loop, the
observer replayed on its record); when one of its crossings fails, the same trial (same
seeds) is run again with ``on_failed_crossing="stop"`` (interpreted loop).

Families (weights of the default mix, :data:`FAMILIES`; every one with ±10 % plant error
but the last probe):

* ``paper-nominal`` — the paper's round trip (Table 2), ±10 %: crossings that succeed;
* ``paper-torque-limit`` — the same with the torques limited to U(0.5, 0.8) N·m (below
  ≈ 0.6 N·m neither crossing happens, up to ≈ 0.8 N·m the second fails, from ≈ 0.85 N·m
  both succeed);
* ``paper-slow`` — the crossing speed ẏ_s scaled by U(0.15, 0.35): too little speed at the
  first crossing (the robot arrives late or turns back);
* ``paper-criterion`` — ẍ_s turned U(30°, 60°) off the criterion direction (eq. 59) and the
  crossing speed halved;
* ``paper-strong-error`` — ±30 % plant error, the observer still assuming ±10 % (the
  controller still crosses: it makes no failures; a probe of the observer outside what it
  is tuned to, out of the default mix — weight 0 — and asked for with ``families``);
* ``lpjts-contacts`` — the LPJTS demo under ±10 % (contacts fail about half the time);
* ``rpr-crossing`` — the 3-RPR's round trip, ±10 % (four DGM branches at most samples).

The study returns plain data; writing files is the CLI's job.
:func:`pkmcross.viz.observer_study.study_figure` draws the summary (with
:func:`pkmcross.viz.plotting.observed_mode_strip`, the strip Fig. 5 shows too).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import signal
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from pkmcross import robots
from pkmcross.core.checks import positive_int
from pkmcross.core.errors import InputError
from pkmcross.experiments.cases import (CASE_WINDOW_S, CASES, OBSERVER_NOISE_FLOOR,
                                        OBSERVER_SETTINGS, ExperimentConfig,
                                        case_model_and_reference, make_controller, make_observer,
                                        make_plant, perturbed_plant_params, plant_params,
                                        trial_sensor)
from pkmcross.experiments.observer_families import FAMILIES
from pkmcross.observer.observer import STOP_GRACE_S, branch_sigma
from pkmcross.reference import plan_crossing
from pkmcross.reference.presets import TABLE2
from pkmcross.simulation import simulate
from pkmcross.simulation.metrics import OBSERVER_DEADLINE_S

__all__ = ["FAMILIES", "StudyConfig", "plan_trials", "run_trial", "run_study", "summarise",
           "example_result", "simulate_trial",
           "DIVERGENCE_BOUND", "OBSERVER_SETTINGS"]

#: the controllers a study can watch
STUDY_CONTROLLERS = ("singular", "crossing")
#: tracking error (rad) above which a study run ends: large, so that failed crossings run on
#: and the observer can be scored after them (the default 0.5 rad would end most of them)
DIVERGENCE_BOUND = math.pi
#: the runs go on this long after the reference ends (at rest at its end point), so that a
#: robot stopped late can come to rest — type 2 cases only: the LPJTS contact reference does
#: not hold its passive joints after its end (its planned elbow mode flips again at 1.5 s)
SETTLE_S = 0.25


@dataclass(frozen=True)
class StudyConfig:
    """What defines a study (recorded with its results).

    trials : number of runs (each has two planned crossings). seed : root of every draw.
    families : names of :data:`FAMILIES` to mix (weights renormalised). stop : re-run the
    trials with a failed crossing with ``on_failed_crossing="stop"``. workers : processes
    (None: one per core). controller : the controller the observer watches, ``singular``
    (the case's SingularityCTC) or ``crossing`` (:class:`~pkmcross.control.crossing.
    CrossingCTC`, with ``offset_bound`` in joint units).
    """

    trials: int = 220
    seed: int = 0
    families: tuple = tuple(f for f in FAMILIES if FAMILIES[f].weight > 0)
    stop: bool = True
    workers: int | None = None
    observer: dict = field(default_factory=lambda: dict(OBSERVER_SETTINGS))
    controller: str = "singular"
    offset_bound: float = 0.0

    def __post_init__(self):
        if self.controller not in STUDY_CONTROLLERS:
            raise InputError(f"controller must be one of {list(STUDY_CONTROLLERS)}, got "
                             f"{self.controller!r}")
        if not (isinstance(self.offset_bound, (int, float)) and self.offset_bound >= 0
                and math.isfinite(self.offset_bound)):
            raise InputError(f"offset_bound must be a finite number >= 0 (joint units), got "
                             f"{self.offset_bound!r}")
        positive_int("trials", self.trials)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise InputError(f"seed must be a non-negative integer, got {self.seed!r}")
        bad = [f for f in self.families if f not in FAMILIES]
        if bad or not self.families:
            raise InputError(f"families must be some of {list(FAMILIES)}, got "
                            f"{list(self.families)!r}")
        if self.workers is not None:
            positive_int("workers", self.workers)

    def to_json(self):
        """Plain-data form of the configuration (stored in ``observer_study.json``)."""
        return asdict(self)


# ---- trials ----------------------------------------------------------------------------------

def plan_trials(cfg: StudyConfig) -> list:
    """The trial specs (plain dicts) of a study: family counts by largest remainder of the
    weights, each trial's seeds a child of ``SeedSequence(cfg.seed)`` and its settings drawn
    from it. The same config gives the same specs."""
    fams = list(cfg.families)
    # a family out of the default mix (weight 0) asked for by name weighs 0.1
    w = np.array([FAMILIES[f].weight or 0.1 for f in fams], float)
    w = w / w.sum() * cfg.trials
    counts = np.floor(w).astype(int)
    for i in np.argsort(-(w - counts))[: cfg.trials - counts.sum()]:
        counts[i] += 1
    children = np.random.SeedSequence(cfg.seed).spawn(cfg.trials)
    specs, i = [], 0
    for fam, c in zip(fams, counts):
        for _ in range(int(c)):
            ss = children[i]
            rng = np.random.default_rng(ss.spawn(1)[0])
            specs.append({"index": i, "family": fam, "case": FAMILIES[fam].case,
                          "controller": cfg.controller, "offset_bound": cfg.offset_bound,
                          "seed_entropy": ss.entropy, "spawn_key": list(ss.spawn_key),
                          "settings": _draw_settings(fam, rng)})
            i += 1
    return specs


def _draw_settings(fam, rng) -> dict:
    if fam == "paper-torque-limit":
        return {"torque_limit": round(float(rng.uniform(0.5, 0.8)), 4), "rel": 0.1}
    if fam == "paper-slow":
        return {"speed": round(float(rng.uniform(0.15, 0.35)), 4), "rel": 0.1}
    if fam == "paper-criterion":
        return {"speed": 0.5, "rotation_deg": round(float(rng.uniform(30.0, 60.0)), 3),
                "rel": 0.1}
    if fam == "paper-strong-error":
        return {"rel": 0.3}
    return {"rel": 0.1}


_REFS = {}


def _reference(case, settings):
    """The case's model and the family's reference (built once per process and setting)."""
    key = (case, settings.get("speed"), settings.get("rotation_deg"))
    if key not in _REFS:
        model, ref = case_model_and_reference(ExperimentConfig(case=case))
        if key[1] is not None or key[2] is not None:
            ref = _paper_variant(model, settings.get("speed", 1.0),
                                 math.radians(settings.get("rotation_deg", 0.0)))
        if len(_REFS) > 64:
            _REFS.clear()
        _REFS[key] = (model, ref)
    return _REFS[key]


def _paper_variant(mechanism, speed, rotation):
    """Table 2's round trip with the crossing speed scaled and the crossing acceleration
    turned by ``rotation`` rad off the criterion direction (the criterion check relaxed)."""
    A, B, S = (0.0, 0.15), (0.0, 0.02), (-0.048, 0.067)
    c, s = math.cos(rotation), math.sin(rotation)
    specs = []
    for k, row in enumerate(TABLE2):
        sp = dict(row)
        sp.update(x_start=A if k == 0 else B, x_end=B if k == 0 else A, x_s=S)
        sp["xd_s"] = tuple(float(v) * speed for v in row["xd_s"])
        a = row["xdd_s"]
        sp["xdd_s"] = (c * a[0] - s * a[1], s * a[0] + c * a[1])
        specs.append(sp)
    return plan_crossing(mechanism, specs, criterion_tol=1.0, tangent_tol=0.01,
                         name=f"paper-variant(speed×{speed:g}, ẍ_s {math.degrees(rotation):g}°)")


def _trial_parts(spec):
    """(cfg, model, ref, plant params, parameter errors, sim seed) of a trial spec."""
    ss = np.random.SeedSequence(spec["seed_entropy"], spawn_key=tuple(spec["spawn_key"]))
    s_set, s_par, s_sim = ss.spawn(3)
    st = spec["settings"]
    cfg = ExperimentConfig(case=spec["case"], torque_limit=st.get("torque_limit"),
                           offset_bound=float(spec.get("offset_bound", 0.0)))
    model, ref = _reference(spec["case"], st)
    names = CASES[spec["case"]].trial_parameters
    pert, deltas = perturbed_plant_params(model, np.random.default_rng(s_par), st["rel"], names)
    return cfg, model, ref, plant_params(model, cfg, base=pert), deltas, s_sim


def simulate_trial(spec, on_failed_crossing="continue", observer_settings=None):
    """The Result of one trial (see the module docstring)."""
    cfg, model, ref, params, deltas, s_sim = _trial_parts(spec)
    sensor = trial_sensor(spec["case"])
    obs = make_observer(model, ref, cfg, sensor, observer_settings)
    ctrl = make_controller(spec.get("controller", "singular"), model, ref, cfg)
    res = simulate(make_plant(params, cfg), ctrl, ref, rate_hz=cfg.rate_hz, sensor=sensor,
                   t_end=ref.t_end + (0.0 if getattr(ref, "kind", "type2") == "lpjts"
                                      else SETTLE_S),
                   torque_limit=cfg.torque_limit, rng=np.random.default_rng(s_sim),
                   divergence_bound=DIVERGENCE_BOUND, observer=obs,
                   on_failed_crossing=on_failed_crossing)
    res.config["trial"] = {**spec, "parameter_errors": deltas}
    return res


#: the controller's ε (eq. 39) of each case (its σ decides the planned zone): its robot's
CASES_EPS = {r.case: r.eps for r in robots.entries()}


def _model_of(spec):
    return _reference(spec["case"], spec["settings"])[0]


def _would_stop(res, mechanism, eps=0.1):
    """First time the observer confidently contradicts the planned mode in a watching run
    where a stop would act on it (the rule of ``simulate(on_failed_crossing="stop")``: outside
    the planned σ < 1 zone, the robot clear of the singularity or the grace time past), None
    if never. ``eps``: the controller's threshold."""
    n = res.n_valid
    lag = int(res.config.get("observer", {}).get("velocity_halfwidth", 0))
    kind = res.config.get("kind", "type2")
    sig = res.sigma_p if kind == "lpjts" else res.sigma
    obs = res.observed_mode[:n]
    zone_end = None
    for k in range(1, n):
        if sig[k - 1] < 1:
            zone_end = float(res.t[k - 1])
        if obs[k] != 0 and obs[k] != res.planned_mode[max(0, k - lag)] and not sig[k - 1] < 1:
            if zone_end is None or res.t[k] - zone_end >= STOP_GRACE_S - 1e-12:
                return float(res.t[k])
            qd = (res.qd[max(0, k - lag)] if res.qd is not None and kind == "lpjts"
                  else mechanism.passive(res.observed_x[k], res.qa[k]))
            try:
                if branch_sigma(mechanism, res.observed_x[k], res.qa[k], qd, kind, eps) >= 1.0:
                    return float(res.t[k])
            except ValueError:
                continue
    return None


def run_trial(spec, stop=True, observer_settings=None) -> dict:
    """One study row (plain data): the crossings with their outcome and the observer's
    verdict, and, when a crossing failed and ``stop``, the stop run's outcome."""
    t0 = time.perf_counter()
    res = simulate_trial(spec, "continue", observer_settings)
    m = res.metrics
    om = m["observer"]
    crossings = []
    n = res.n_valid
    oc = om["crossings"]
    for j, (c, o) in enumerate(zip(m["crossings"], oc)):
        # the plant's mode where this crossing's segment ends (the next planned zone, or the
        # run's end): a failure that persists, as opposed to a crossing late or early
        t_hi = oc[j + 1]["zone_start_t"] if j + 1 < len(oc) else float(res.t[n - 1])
        k_hi = int(np.clip(np.searchsorted(res.t[:n], t_hi) - 1, 0, n - 1))
        crossings.append({"t_planned": c["t_planned"], "success": bool(c["success"]),
                          **{k: o[k] for k in ("zone_end_t", "decision_delay",
                                               "observed_mode_after", "true_mode_after",
                                               "planned_mode_after", "correct", "crossed",
                                               "observed_crossed", "confident_wrong_samples",
                                               "robot_zone_end_t",
                                               "decision_delay_after_robot_zone",
                                               "correct_after_robot_zone", "verdict",
                                               "verdict_delay", "verdict_correct")},
                          "mode_at_segment_end": int(res.assembly_mode[k_hi])})
    row = {"index": spec["index"], "family": spec["family"], "case": spec["case"],
           "settings": spec["settings"], "seed_entropy": spec["seed_entropy"],
           "spawn_key": spec["spawn_key"],
           "parameter_errors": res.config["trial"]["parameter_errors"],
           "status": res.status, "n_valid": res.n_valid, "crossings": crossings,
           "confident_wrong_samples": om["confident_wrong_samples"],
           "decided_fraction": om["decided_fraction"],
           "would_stop_t": _would_stop(res, _model_of(spec),
                                       CASES_EPS.get(spec["case"], 0.1)),
           "stop": None}
    if stop and any(not c["success"] for c in crossings):
        rs = simulate_trial(spec, "stop", observer_settings)
        first_fail = next(c["t_planned"] for c in crossings if not c["success"])
        row["stop"] = {"status": rs.status, "triggered": rs.stop is not None,
                       "first_failed_crossing_t": first_fail, "torque_limit": res.config[
                           "torque_limit_nm"], **({} if rs.stop is None else {
                           k: rs.stop[k] for k in ("t", "observed_mode", "planned_mode", "held",
                                                   "at_rest", "in_observed_mode",
                                                   "within_torque_limit",
                                                   "brake_effort_limit", "final_speed",
                                                   "peak_abs_effort_after_stop",
                                                   "time_to_rest")})}
        if rs.stop is None:     # not stopped: how did it end?
            n = rs.n_valid
            row["stop"]["final_speed"] = np.abs(rs.qa_dot[n - 1]).tolist()
    row["seconds"] = time.perf_counter() - t0
    return row


def _row_worker(args):
    spec, stop, settings = args
    return run_trial(spec, stop, settings)


def _indexed_row_worker(item):
    i, args = item
    return i, _row_worker(args)


def _ignore_sigint():
    """Workers leave Ctrl-C to the parent, which ends them with SIGTERM: that ends a worker
    quietly (not the CLI's handler, inherited by the fork, which would print a traceback)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def run_study(cfg: StudyConfig, progress=None) -> dict:
    """Run every trial of the study (processes; the same config gives the same rows on any
    number of workers) and return :func:`summarise` of the rows plus the rows."""
    specs = plan_trials(cfg)
    workers = cfg.workers or _cores()
    args = [(s, cfg.stop, cfg.observer) for s in specs]
    rows = [None] * len(specs)
    t0 = time.perf_counter()
    if workers == 1:
        for i, a in enumerate(args):
            rows[i] = _row_worker(a)
            if progress:
                progress((i + 1) / len(args))
    else:
        # the slow families first, so that the workers finish together
        order = sorted(range(len(args)), key=lambda i: specs[i]["case"] != "rpr-crossing")
        # leaving the block terminates the workers at once, also on an interrupt or an error
        with multiprocessing.Pool(workers, initializer=_ignore_sigint) as pool:
            items = [(i, args[i]) for i in order]
            for done, (i, row) in enumerate(pool.imap_unordered(_indexed_row_worker, items), 1):
                rows[i] = row
                if progress:
                    progress(done / len(args))
    out = summarise(rows, cfg)
    out["wall_time_s"] = time.perf_counter() - t0
    out["workers"] = workers
    return out


def _cores():
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


# ---- summary ------------------------------------------------------------------------------------

def _stats(v):
    v = np.asarray([x for x in v if x is not None], float)
    if v.size == 0:
        return {"n": 0, "median": None, "p95": None, "max": None}
    return {"n": int(v.size), "median": float(np.median(v)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max())}


def _three_verdicts(cr) -> dict:
    """Counts of the three verdicts (metrics.observer_metrics' ``verdict``) over crossings."""
    ss = [c for c in cr if c.get("verdict") == "still singular"]
    ok = sum(bool(c.get("verdict_correct")) for c in cr)
    strict = sum(bool(c.get("verdict_correct")) and (c.get("verdict") != "still singular"
                                                      or not c["success"]) for c in cr)
    return {"correct": ok, "of": len(cr), "accuracy": ok / len(cr) if cr else None,
            "strict_correct": strict,
            "succeeded": sum(c["success"] for c in cr),
            "failed": sum(not c["success"] for c in cr),
            "named_a_mode": sum(c.get("verdict") == "mode" for c in cr),
            "still_singular": len(ss),
            "still_singular_then_succeeded": sum(c["success"] for c in ss),
            "still_singular_wrong": sum(not c.get("verdict_correct") for c in ss),
            "undecided": sum(c.get("verdict") == "undecided" for c in cr),
            "verdict_delay": _stats([c.get("verdict_delay") for c in cr])}


def summarise(rows, cfg: StudyConfig | None = None) -> dict:
    """The study's figures (plain data) from its rows: counts, confusion matrix, accuracy,
    decision delays, confident wrong decisions, stop outcomes, targets met."""
    cr = [dict(c, family=r["family"], trial=r["index"]) for r in rows for c in r["crossings"]]
    succ = [c for c in cr if c["success"]]
    fail = [c for c in cr if not c["success"]]
    labels_obs = ("crossed", "not crossed", "undecided")
    conf = {t: {o: 0 for o in labels_obs} for t in ("crossed", "not crossed")}
    for c in cr:
        t = "crossed" if c["crossed"] else "not crossed"
        o = ("undecided" if c["observed_crossed"] is None else
             "crossed" if c["observed_crossed"] else "not crossed")
        conf[t][o] += 1
    n = len(cr)
    correct = sum(c["correct"] for c in cr)
    delays = [c["decision_delay"] for c in cr]
    late = [c for c in cr if c["decision_delay"] is None
            or c["decision_delay"] > OBSERVER_DEADLINE_S + 1e-12]
    wrong_cr = [c for c in cr if c["confident_wrong_samples"] > 0]
    wrong_decision = [c for c in cr if c["observed_mode_after"] != 0
                      and c["observed_mode_after"] != c["true_mode_after"]]
    by_fam = {}
    for f in dict.fromkeys(r["family"] for r in rows):
        fc = [c for c in cr if c["family"] == f]
        by_fam[f] = {"trials": sum(r["family"] == f for r in rows), "crossings": len(fc),
                     "succeeded": sum(c["success"] for c in fc),
                     "failed": sum(not c["success"] for c in fc),
                     "correct_within_deadline": sum(c["correct"] for c in fc),
                     "correct_within_deadline_after_robot_zone": sum(
                         c["correct_after_robot_zone"] for c in fc),
                     "undecided_at_deadline": sum(
                         c["decision_delay"] is None
                         or c["decision_delay"] > OBSERVER_DEADLINE_S + 1e-12 for c in fc),
                     "confident_wrong_decisions": sum(
                         c["observed_mode_after"] != 0
                         and c["observed_mode_after"] != c["true_mode_after"] for c in fc),
                     "decision_delay": _stats([c["decision_delay"] for c in fc]),
                     "description": FAMILIES[f].description}
    stops = [r for r in rows if r["stop"] is not None]
    # a failed crossing that left the robot in another mode than planned needs the stop;
    # one that failed only by its timing (the robot crossed early or late) does not
    left = [r for r in stops if any(not c["success"] and c["mode_at_segment_end"]
                                    != c["planned_mode_after"] for c in r["crossings"])]
    timing = [r for r in stops if r not in left]
    trig = [r for r in left if r["stop"]["triggered"]]
    ok_all = [r for r in trig if r["stop"]["at_rest"] and r["stop"]["in_observed_mode"]
              and r["stop"]["within_torque_limit"]]
    runs_wrong = [r for r in rows if r["confident_wrong_samples"] > 0]
    false_stop = [r for r in rows if all(c["success"] for c in r["crossings"])
                  and r["would_stop_t"] is not None]
    acc = correct / n if n else 0.0
    correct_r = sum(c["correct_after_robot_zone"] for c in cr)
    acc_r = correct_r / n if n else 0.0
    case_of = {r["index"]: r["case"] for r in rows}
    by_kind = {}
    for c in cr:
        k = "lpjts" if case_of[c["trial"]] == "lpjts-demo" else "type2"
        by_kind.setdefault(k, []).append(c)
    three = {k: _three_verdicts(v) for k, v in by_kind.items()}
    three["all"] = _three_verdicts(cr)
    t2 = three.get("type2", _three_verdicts([]))
    summary = {
        "seed": None if cfg is None else cfg.seed,
        "config": None if cfg is None else {
            **cfg.to_json(), "observer_settings": dict(cfg.observer),
            "observer": {**cfg.observer, "parameters": "the case's identified "
                                          "parameters (cases.CASES[...].trial_parameters)",
                                          "sensor_by_case": {
                                              c: asdict(trial_sensor(c)) for c in CASE_WINDOW_S},
                                          "noise_floor": OBSERVER_NOISE_FLOOR},
            "families": {f: FAMILIES[f].description for f in cfg.families},
            "observer_window_s_by_case": dict(CASE_WINDOW_S),
            # the robots' own observer settings (make_observer), as they are
            "observer_per_case": {c: dict(CASES[c].robot.observer) for c in CASE_WINDOW_S},
            "settle_s_after_reference": SETTLE_S,
            "divergence_bound": DIVERGENCE_BOUND, "deadline": OBSERVER_DEADLINE_S,
            "controller": ("singular (the case's SingularityCTC, estimator 'desired')"
                           if cfg.controller == "singular" else
                           f"crossing (CrossingCTC, estimator 'desired', offset bound "
                           f"{cfg.offset_bound:g} in joint units)"),
            "truth": "the plant's assembly mode (type 2) or dyad elbow mode (LPJTS) at the "
                     "sample the decision is about; 'succeeded' is the project's crossing "
                     "metric (metrics.crossing_success)"},
        "counts": {"trials": len(rows), "crossings": n, "succeeded": len(succ),
                   "failed": len(fail), "by_family": by_fam},
        "confusion_matrix": {"rows_true": ["crossed", "not crossed"],
                             "columns_observed": list(labels_obs),
                             "counts": [[conf[t][o] for o in labels_obs]
                                        for t in ("crossed", "not crossed")],
                             "note": "truth and verdict at the observer's first confident "
                                     "decision after the σ < 1 zone (undecided: none before "
                                     "the next zone or the run's end)"},
        "accuracy": {"correct_within_deadline": acc, "correct": correct, "of": n,
                     "after_robot_zone": {
                         "correct_within_deadline": acc_r, "correct": correct_r, "of": n,
                         "note": "the deadline counted from the robot's own exit from σ < 1 "
                                 "(σ at the plant's pose), where that is later than the "
                                 "planned zone's end: a failing robot may linger near the "
                                 "singularity, where no observer can tell the branches apart"},
                     "by_kind": {k: {"correct": sum(c["correct"] for c in v),
                                     "correct_after_robot_zone": sum(
                                         c["correct_after_robot_zone"] for c in v),
                                     "of": len(v)} for k, v in by_kind.items()},
                     "succeeded_crossings": (sum(c["correct"] for c in succ) / len(succ)
                                             if succ else None),
                     "failed_crossings": (sum(c["correct"] for c in fail) / len(fail)
                                          if fail else None)},
        "three_verdicts": {**three, "note": (
            "issue 25: from the planned zone's end, the first of a confident branch decision "
            "and 'still singular' (the encoders' σ < 1: the robot has not left the "
            "singularity when the plan says it has), within the deadline; 'still singular' is "
            "scored against the plant (its own σ < 1 at the sample the reading is about). "
            "'strict' scores it as the issue words it — correct only when the crossing "
            "failed — so a robot that lingers and then crosses late counts against it")},
        "decision_delays": {**_stats(delays), "over_deadline_or_never": len(late),
                            "never": sum(d is None for d in delays)},
        "confident_wrong_decisions": {"at_decision": len(wrong_decision),
                                      "crossings_with_any_wrong_sample": len(wrong_cr),
                                      "runs_with_any_wrong_sample": len(runs_wrong),
                                      "wrong_samples": int(sum(r["confident_wrong_samples"]
                                                               for r in rows)),
                                      "successful_runs_that_would_stop": len(false_stop)},
        "stop": {"runs_with_a_failed_crossing": len(stops),
                 "runs_left_in_another_mode": len(left),
                 "runs_failed_by_timing_only": len(timing),
                 "timing_only_runs_stopped": sum(bool(r["stop"]["triggered"]) for r in timing),
                 "stopped": len(trig),
                 "at_rest": sum(bool(r["stop"].get("at_rest")) for r in trig),
                 "in_observed_mode": sum(bool(r["stop"].get("in_observed_mode")) for r in trig),
                 "within_torque_limit": sum(bool(r["stop"].get("within_torque_limit"))
                                            for r in trig),
                 "all_three": len(ok_all),
                 "not_stopped": [{"trial": r["index"], "family": r["family"],
                                  "status": r["stop"]["status"]}
                                 for r in left if not r["stop"]["triggered"]],
                 "note": "runs with a failed crossing (metrics.crossing_success) that left the "
                         "robot in another mode than planned are the ones to stop; those that "
                         "failed only by their timing (the robot crossed early or late, "
                         "within the observer's view, and ended in the planned mode) are "
                         "counted apart",
                 "time_to_rest": _stats([r["stop"].get("time_to_rest") for r in trig])},
        "units": {"decision_delay": "s", "decision_delays": "s", "deadline": "s",
                  "time_to_rest": "s", "zone_end_t": "s", "t_planned": "s",
                  "divergence_bound": "the joints' units: rad (five-bar), m (3-RPR legs)",
                  "torque_limit": "the efforts' units: N·m (five-bar), N (3-RPR legs)",
                  "brake_effort_limit": "N·m (five-bar), N (3-RPR legs)",
                  "peak_abs_effort_after_stop": "N·m (five-bar), N (3-RPR legs)",
                  "final_speed": "rad/s (five-bar), m/s (3-RPR legs)"},
    }
    summary["targets"] = {
        "at_least_200_succeeded_and_200_failed": len(succ) >= 200 and len(fail) >= 200,
        "accuracy_at_least_99_percent_within_50_ms": acc >= 0.99,
        "accuracy_at_least_99_percent_within_50_ms_of_the_robot_leaving": acc_r >= 0.99,
        "no_confident_wrong_decision": len(wrong_decision) == 0 and len(runs_wrong) == 0,
        "type2_at_least_200_succeeded_and_200_failed":
            t2["succeeded"] >= 200 and t2["failed"] >= 200,
        "type2_three_verdicts_at_least_99_percent_within_50_ms":
            bool(t2["of"]) and t2["correct"] >= 0.99 * t2["of"],
        # None: no run was left in another mode, so there was nothing to stop
        "every_failed_run_stopped_at_rest_in_mode_within_limit":
            (len(ok_all) == len(left)) if left else None}
    summary["trials"] = rows
    return summary


def example_result(summary):
    """The Result of one of the study's trials for its figure's strip: a paper round trip
    whose crossing failed and was stopped (else any stopped trial, else the first), run
    again from its spec (same seeds, same run)."""
    rows = summary["trials"]
    if not rows:
        return None
    pick = [r for r in rows if r["stop"] and r["stop"].get("triggered")
            and r["case"] == "paper-table2"] or [r for r in rows if r["stop"]
                                                 and r["stop"].get("triggered")]
    r = (pick or rows)[0]
    spec = {k: r[k] for k in ("index", "family", "case", "settings", "seed_entropy",
                              "spawn_key")}
    cfg = summary.get("config") or {}
    return simulate_trial(spec, "stop" if r["stop"] else "continue", cfg.get("observer_settings"))


def __getattr__(name):
    # the study's figure moved to the figures layer (issue 21): one release of an alias
    if name == "study_figure":
        import warnings
        warnings.warn("pkmcross.experiments.observer_study.study_figure moved to "
                      "pkmcross.viz.observer_study.study_figure", DeprecationWarning,
                      stacklevel=2)
        from pkmcross.viz.observer_study import study_figure
        return study_figure
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
