"""``pkmcross reproduce``: the paper's experiment (Figs. 4–5) on an independent plant."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from pkmcross import robots
from pkmcross.cli.common import (OUT_HELP, Progress, UsageError, add_model_option, integer,
                                 model_from_file, real, run_directory)
from pkmcross.core.sensors import SensorModel
from pkmcross.simulation.loop import MAX_OBSERVER_WORK

__all__ = ["add_parser", "run", "Progress", "comparison_md", "RATE_RANGE", "MAX_TRIALS",
           "MAX_CONTROL_SAMPLES", "MAX_OBSERVER_WORK"]

#: control rate, Hz: a run takes rate × duration control steps (1401 for the 1.4 s preset at
#: 1 kHz); below 10 Hz the loop cannot follow the crossing arcs (0.2 s long), above
#: 100 kHz a single run takes minutes to hours and a control period is a tenth of the plant's
#: 0.1 ms step
RATE_RANGE = (10.0, 100_000.0)
#: repeated trials: 1000 at 1 kHz is about 1.4 million control steps
MAX_TRIALS = 1000
#: control samples of a whole reproduce run (controllers + ε_p study + trials), each held in
#: memory while its run lasts (about 0.3 kB per sample: 2 million ≈ 0.6 GB)
MAX_CONTROL_SAMPLES = 2_000_000
#: ε_p values swept by --study
STUDY_EPS_P = (0.1, 0.05, 0.02)
STUDY_CONTROLLERS = ("singular", "singular-eq24", "classic")


#: --case → the library's case (one per robot of the registry)
CASE_NAMES = {r.case_alias: r.case for r in robots.entries()}
#: options only some cases take (their robot's ``reproduce_options``), refused by the others
FIVE_BAR_ONLY = {
    "--eps-p": "the LPJTS threshold of eq. (42); the 3-RPR has no LPJTS singularity",
    "--study": "it sweeps ε_p of the LPJTS case",
    "--true-distal-mass": "the mass of the five-bar's distal links; the 3-RPR's legs are "
                          "massless in model and plant",
    "--snap": "it snaps S of paper-table2 onto the locus; rpr-crossing already crosses at a "
              "type 2 pose with a designed acceleration",
}
DEFAULT_EPS_P = 0.1


def add_parser(sub):
    p = sub.add_parser(
        "reproduce", help="run the paper's crossing experiment on an independent plant",
        description="Runs a crossing case with the chosen controllers on a closed-chain plant "
        "(--plant) and writes to DIR: fig4_path.png (desired and tracked paths to scale), "
        "fig5_<controller>.png (actuator efforts; σ and σ_s; joint errors against time), "
        "comparison.md and metrics.json (per controller: status, crossings, peak effort, effort "
        "steps, errors, drift; and the trials), timeseries_<controller>.csv, crossing.gif (the "
        "mechanism moving through the crossings), trials.json with --trials, eps_p_study.json "
        "with --study, and manifest.json (the command line, every option, the files written "
        "with their sizes, start and end times). Cases: type2 (default) — the paper's "
        "experiment, preset paper-table2 (A→B→A through S twice, ε = ε_s = 0.1) on the LS2N "
        "five-bar; lpjts — the five-bar with a passive dyad (preset lpjts-demo); 3rpr — the IPC "
        "3-RPR through a type 2 singularity twice (preset rpr-crossing, ε = ε_s = 0.05; forces "
        "in N, leg-length errors in mm; --eps-p, --study, --true-distal-mass and --snap are "
        "five-bar options, refused with it). metrics.json and manifest.json say \"complete\": "
        "false until the last file is written. Every flag and DIR are checked before any "
        "work; progress goes to stderr, the summary to stdout. Exit status 0 only if the "
        "singular controller succeeded at every crossing (and in every trial); a run without "
        "the singular controller exits 0; 1 if it failed; 2 if a flag or DIR is refused "
        "(nothing is written), 130 if interrupted (the files stay marked incomplete).")
    p.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    p.add_argument("--case", default="type2", choices=list(CASE_NAMES),
                   help="type2: the paper's five-bar experiment (preset paper-table2); lpjts: "
                   "the five-bar with a passive dyad crossing the dyad's LPJTS singularity "
                   "twice (preset lpjts-demo); 3rpr: the IPC 3-RPR crossing a type 2 "
                   "singularity twice (preset rpr-crossing; controllers singular, classic, pd, lqr)")
    p.add_argument("--controller", default="all",
                   choices=["singular", "singular-eq24", "classic", "pd", "lqr", "crossing",
                            "all"],
                   help="singular-eq24 (the paper's LPJTS form) is run with --case lpjts only; "
                   "lqr (the singularity-robust LQR peer of Bordalba, Porta, Ros 2018) with "
                   "--case type2, 3rpr or 3rrr; crossing (the singular CTC that presses through "
                   "the type 2 boundary and measures the encoders' offsets there, "
                   "docs/crossing.md) with the type 2 cases. all: the case's comparison, and "
                   "crossing too when --encoder-offset is given")
    p.add_argument("--encoder-offset", default=None, metavar="LIST",
                   help="simulate encoders with this calibration offset (reading = true joint "
                   "+ offset): one value for every joint or one per joint, comma-separated, "
                   "degrees (mm on prismatic joints); default none")
    p.add_argument("--offset-bound", type=float, default=None, metavar="B",
                   help="the crossing controller's calibration accuracy β (every offset within "
                   "±β), degrees (mm on prismatic joints); default the largest "
                   "--encoder-offset, else 0")
    p.add_argument("--eps-p", type=float, default=None, metavar="E",
                   help="five-bar cases: LPJTS threshold ε_p of eq. (42), also used for its "
                   f"projection, in (0, 0.5) (default {DEFAULT_EPS_P})")
    p.add_argument("--row-scale", default="paper", choices=["paper", "matched"],
                   help="weight of the criterion row of eqs. (35)/(40)")
    p.add_argument("--study", action="store_true",
                   help="with --case lpjts: also sweep ε_p ∈ {0.1, 0.05, 0.02} for the singular "
                   "(both forms) and classical controllers, writing eps_p_study.json")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help=f"control rate, in [{RATE_RANGE[0]:g}, {RATE_RANGE[1]:g}] Hz (default "
                   f"1000); the whole run may take at most {MAX_CONTROL_SAMPLES:,} control "
                   "samples (controllers, study and trials together) and, with the observer, "
                   f"{MAX_OBSERVER_WORK:,} observer sample-windows (samples × its 0.15–0.25 s "
                   "window in samples: the observer's work grows with the square of the "
                   "rate; 1 kHz with four controllers is 0.84 M, 10 kHz 84 M)")
    p.add_argument("--trials", type=int, default=0, metavar="N",
                   help="repeated trials of the singular controller with ±10%% parameter errors "
                   f"and encoder noise, in [0, {MAX_TRIALS}] (default 0)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of every random draw, a non-negative integer (default 0)")
    p.add_argument("--torque-limit", type=float, default=None, metavar="NM",
                   help="actuator saturation, > 0: N·m on the five-bar, N on the 3-RPR "
                   "(default none)")
    p.add_argument("--estimator", default="desired", choices=["desired", "dgm"],
                   help="platform state from the reference (paper) or from the DGM")
    p.add_argument("--omega", type=float, default=30.0, metavar="W",
                   help="closed-loop natural frequency, rad/s, in (0, π × rate] (default 30)")
    p.add_argument("--snap", action="store_true", help="type2 case: snap S to the locus "
                   "(criterion exact)")
    p.add_argument("--true-m3-scale", type=float, default=1.0, metavar="K",
                   help="plant end-effector mass (3-RPR: platform mass) / identified (model "
                   "mismatch), in (0, 100] (default 1)")
    p.add_argument("--true-zz-scale", type=float, default=1.0, metavar="K",
                   help="plant proximal inertias (3-RPR: platform inertia Izz) / identified, "
                   "in (0, 100] (default 1)")
    p.add_argument("--true-distal-mass", type=float, default=None, metavar="KG",
                   help="mass of each distal link in the plant (the model has none), in "
                   "[0, 10] kg (default 0; type2 case only)")
    p.add_argument("--plant", default="kkt", choices=["kkt", "pinocchio"],
                   help="kkt: the KKT closed-chain plant (compiled; agrees with Pinocchio to "
                   "1e-10 per step), pinocchio: the independent Pinocchio plant (default kkt)")
    p.add_argument("--no-observer", action="store_true",
                   help="do not run the assembly-mode observer (by default every run records "
                   "the mode a ModeObserver infers from the encoders and drive torques alone: "
                   "the observed_mode column, metrics 'observer', the strip under Fig. 5)")
    p.add_argument("--on-failed-crossing", default="continue", choices=["continue", "stop"],
                   help="'stop': when the observer sees a crossing fail (the robot in another "
                   "mode than planned), switch to that mode's model and bring the robot to "
                   "rest within the torque limit, and report it (metrics 'stop', status "
                   "'stopped'); 'continue' (default) goes on with the planned model")
    p.add_argument("--no-gif", action="store_true", help="skip crossing.gif")
    add_model_option(p)
    p.set_defaults(func=run)
    return p


def _units(metrics) -> dict:
    """Display units of a run's metrics (five-bar defaults when metrics.json has none).

    ``rpr``: prismatic actuators (forces, leg lengths); ``oriented``: the pose has an
    orientation φ (final errors of the pose point and of φ); ``pose_point``: what the
    position (x, y) of the pose is (the registry's ``pose_point``)."""
    u = metrics.get("units") or {}
    ju = (u.get("joints") or {}).get("units") or ["rad", "rad"]
    cn = (u.get("coordinates") or {}).get("names") or ["x", "y"]
    prismatic = ju[0] == "m"
    try:
        pp = robots.by_case(metrics.get("case")).pose_point
    except (robots.UnknownRobot, TypeError):
        pp = "B1" if prismatic else "the end effector"
    return {"effort": "N" if prismatic else "N·m", "what": "force" if prismatic else "tau",
            "err": "mm" if prismatic else "deg", "err_scale": 1e3 if prismatic else 180 / np.pi,
            "joint": "leg" if prismatic else "joint", "rpr": prismatic,
            "oriented": prismatic or "phi" in cn, "pose_point": pp}


def _table(controllers: dict, units=None) -> list:
    u = units or _units({})
    rpr = u["oriented"]
    final = (f"final {u['pose_point'].removeprefix('the ')} position error [mm] | final orientation error [mrad]"
             if rpr else "final pos. error [mm]")
    rows = [f"| controller | status | crossings ok (modes after) | peak abs {u['what']} "
            f"[{u['effort']}] | max step near crossing [{u['effort']}] | peak error [{u['err']}] | "
            f"RMS error [{u['err']}] | {final} | loop drift per loop [m] | time σ or σ_p < 1 [s] |",
            "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if rpr else "")]
    for name, m in controllers.items():
        ok = sum(c["success"] for c in m["crossings"])
        modes = ", ".join(f"{c['mode_after']:+d}" for c in m["crossings"])
        drift = ", ".join(f"{v:.1e}" for v in (m.get("max_loop_drift_per_loop")
                                                or [m["max_loop_drift"]]))
        tz = max(m.get("time_sigma_below_1", 0), m.get("time_sigma_p_below_1", 0))
        k = u["err_scale"]
        if rpr and m.get("final_error_per_coordinate"):
            fe = m["final_error_per_coordinate"]
            fin = f"{np.hypot(fe['x'], fe['y']) * 1e3:.3g} | {fe['phi'] * 1e3:.3g}"
        else:
            fin = f"{m['final_position_error'] * 1e3:.3g}" + (" | –" if rpr else "")
        rows.append(
            f"| {name} | {m['status']} | {ok}/{len(m['crossings'])} ({modes}) | "
            f"{', '.join(f'{v:.3g}' for v in m['peak_abs_effort'])} | "
            f"{m['max_effort_step_near_crossing']:.3g} | "
            f"{', '.join(f'{v * k:.3g}' for v in m['peak_error'])} | "
            f"{', '.join(f'{v * k:.3g}' for v in m['rms_error'])} | "
            f"{fin} | {drift} | {tz:.3g} |")
    return rows


def comparison_md(metrics, cfg):
    u = _units(metrics)
    rows = _table(metrics["controllers"], u)
    lp = (f", ε_p = {cfg.eps_p:g} (criterion row: {cfg.row_scale})"
          if cfg.case == "lpjts-demo" else "")
    from pkmcross.experiments.cases import CASES
    case_eps = CASES[cfg.case].eps
    eps = (f"ε = ε_s = {cfg.eps:g}" if cfg.eps == cfg.eps_s else
           f"ε = {cfg.eps:g}, ε_s = {cfg.eps_s:g}")
    if cfg.eps == case_eps and cfg.eps_s == case_eps:
        eps += f" (the case's, set by `{cfg.case}`)"
    lim = f"{cfg.torque_limit:g} {u['effort']}" if cfg.torque_limit else "none"
    scales = robots.by_case(cfg.case).scales_meaning
    if scales:
        plant_vs = ("Plant vs model: " + scales.format(m3=cfg.true_m3_scale, zz=cfg.true_zz_scale)
                    + ".\n")
        limit = "force limit" if u["rpr"] else "torque limit"
    elif u["rpr"]:
        plant_vs = (f"Plant vs model: platform mass × {cfg.true_m3_scale:g}, platform inertia "
                    f"Izz × {cfg.true_zz_scale:g} (legs massless in both).\n")
        limit = "force limit"
    else:
        plant_vs = (f"Plant vs model: m3 × {cfg.true_m3_scale:g}, zz × {cfg.true_zz_scale:g}, "
                    f"distal links {cfg.true_distal_mass * 1e3:g} g each.\n")
        limit = "torque limit"
    head = (f"# Reproduction of Six et al. 2017, Figs. 4–5: `{metrics['case']}`\n\n"
            f"Control rate {metrics['control_rate_hz']:g} Hz, {eps}{lp}, gains "
            f"kp = {cfg.omega**2:g} s⁻², kd = {2 * cfg.zeta * cfg.omega:g} s⁻¹, estimator "
            f"`{cfg.estimator}`, plant `{cfg.plant}` (RK4, {cfg.plant_dt:g} s), {limit} "
            f"{lim}, seed {cfg.seed}.\n" + plant_vs + "\n")
    out = head + "\n".join(rows) + "\n"
    if u["oriented"] and not u["rpr"]:
        out += ("\nEfforts are torques in N·m, errors joint-angle errors in deg (metrics.json "
                "keeps SI values, N·m and rad; its `units` says which). Modes are the sign of "
                "det A (planned after each crossing: "
                + ", ".join(f"{c.get('assembly_mode_after', 0):+d}"
                            for c in metrics.get("reference_crossings", [])) + ").\n")
    if u["rpr"]:
        out += ("\nThe 3-RPR's actuated joints are its leg lengths ρ1, ρ2, ρ3: efforts are "
                "forces in N, errors leg-length errors in mm (metrics.json keeps SI values, N "
                "and m, under keys without units, e.g. `peak_abs_effort`, `peak_error`; its "
                "`units` says which). "
                "Modes are the sign of det A (planned after each crossing: "
                + ", ".join(f"{c.get('assembly_mode_after', 0):+d}"
                            for c in metrics.get("reference_crossings", [])) + ").\n")
    if cfg.case == "lpjts-demo":
        out += ("\nModes are the dyad's elbow modes (planned: -1 then +1). `singular` uses the "
                "LPJTS model in the form of eqs. 20–21 (projection on τ_d), `singular-eq24` the "
                "paper's eqs. 24, 46–48.\n")
    study = metrics.get("eps_p_study")
    if study:
        out += "\n## ε_p study\n"
        for ep, ctrls in study.items():
            out += f"\n### ε_p = {ep}\n\n" + "\n".join(_table(ctrls, u)) + "\n"
    tr = metrics.get("trials")
    if tr:
        s = tr["spread"]
        out += (f"\n## Repeated trials ({tr['controller']})\n\n{tr['successes']}/{tr['n']} trials crossed "
                f"both singularities. Parameter errors: {tr['distributions']['parameter_errors']}; "
                f"sensor: {tr['distributions']['sensor']}.\n\n"
                "| metric | median | min | max |\n|---|---|---|---|\n")
        if u["rpr"]:
            keys = (("peak_abs_effort", "peak abs force", "N", 1.0),
                    ("peak_error", "peak leg-length error", "mm", 1e3))
        else:
            keys = (("peak_abs_effort", "peak abs torque", "N·m", 1.0),
                    ("peak_error", "peak joint error", "rad", 1.0))
        for key, label, unit, k in keys:
            for j in range(len(s[key])):
                v = s[key][j]
                out += (f"| {label} {u['joint']} {j+1} [{unit}] | {v['median'] * k:.3g} | "
                        f"{v['min'] * k:.3g} | {v['max'] * k:.3g} |\n")
        finals = (("max_effort_step_near_crossing", "max force step near a crossing [N]"),
                  ("final_position_error", "final position error ‖(x, y) − (x, y)_d‖ [m]")
                  ) if u["rpr"] else (
                  ("max_effort_step_near_crossing", "max torque step near a crossing [N·m]"),
                  ("final_position_error", "final position error [m]"))
        for key, label in finals:
            v = s[key]
            out += f"| {label} | {v['median']:.3g} | {v['min']:.3g} | {v['max']:.3g} |\n"
    return out


def check(args):
    """Refuse bad or contradictory flags before any work or file.

    Returns (config, controller names)."""
    from pkmcross.experiments.cases import CASES, ExperimentConfig

    case = CASE_NAMES[args.case]
    entry = robots.by_case(case)
    given = {"--eps-p": args.eps_p is not None, "--study": args.study,
             "--true-distal-mass": args.true_distal_mass is not None, "--snap": args.snap}
    refused = [f for f in FIVE_BAR_ONLY if f not in entry.reproduce_options]
    for flag in refused:   # options of other cases first: the clearest reason a value is refused
        if given[flag]:
            raise UsageError(f"{flag} is a five-bar option ({FIVE_BAR_ONLY[flag]}); leave it "
                             f"out with --case {args.case}")
    if not refused:        # the five-bar cases record the defaults they always had
        if args.eps_p is None:
            args.eps_p = DEFAULT_EPS_P
        if args.true_distal_mass is None:
            args.true_distal_mass = 0.0
    rate = real("--rate", args.rate, lo=RATE_RANGE[0], hi=RATE_RANGE[1], unit="Hz",
                why="a run takes rate × duration control steps; below 10 Hz the loop cannot "
                "follow the 0.2 s crossing arcs, above 100 kHz one run takes minutes "
                "to hours")
    integer("--trials", args.trials, lo=0, hi=MAX_TRIALS,
            why="each trial is one more closed-loop run")
    integer("--seed", args.seed, lo=0)
    real("--omega", args.omega, lo=0.0, hi=math.pi * rate, lo_open=True, unit="rad/s",
         why="the closed loop's natural frequency: positive, and at most the Nyquist "
         "limit π × --rate")
    real("--eps-p", args.eps_p, lo=0.0, hi=0.5, lo_open=True, hi_open=True,
         why="the LPJTS threshold of eq. (42)")
    real("--torque-limit", args.torque_limit, lo=0.0, lo_open=True, unit=entry.effort_unit,
         why="actuator saturation; leave the flag out for none")
    for flag in ("--true-m3-scale", "--true-zz-scale"):
        real(flag, getattr(args, flag[2:].replace("-", "_")), lo=0.0, hi=100.0, lo_open=True,
             why="plant value / identified value")
    real("--true-distal-mass", args.true_distal_mass, lo=0.0, hi=10.0, unit="kg",
         why="mass of each distal link of the plant")
    if not entry.distal_mass and args.true_distal_mass:
        raise UsageError(f"--true-distal-mass must be 0 with --case {args.case} (its five-bar "
                         f"distal links are massless; the dyad carries the passive dynamics), "
                         f"got {args.true_distal_mass:g}")
    if args.controller not in ("all", *CASES[case].controllers):
        raise UsageError(f"--controller {args.controller} is not run with --case {args.case}; "
                         f"choose one of {', '.join(CASES[case].controllers)} or all")
    if args.study and entry.kind != "lpjts":
        lpjts = [r.case_alias for r in robots.entries() if r.kind == "lpjts"]
        raise UsageError(f"--study sweeps ε_p of the LPJTS case; use it with --case "
                         f"{' or '.join(lpjts)}")
    offset, bound = _offsets(args, entry)
    cfg = ExperimentConfig(case=case, rate_hz=rate, omega=args.omega,
                           estimator=args.estimator, snap=args.snap, offset_bound=bound,
                           sensor=SensorModel(offset=offset) if offset is not None
                           else SensorModel(),
                           torque_limit=args.torque_limit, plant=args.plant,
                           true_m3_scale=args.true_m3_scale, true_zz_scale=args.true_zz_scale,
                           true_distal_mass=args.true_distal_mass or 0.0, seed=args.seed,
                           eps_p=DEFAULT_EPS_P if args.eps_p is None else args.eps_p,
                           row_scale=args.row_scale)
    if args.controller == "all":
        names = tuple(c for c in CASES[case].controllers
                      if c != "crossing" or offset is not None)
    else:
        names = (args.controller,)
    if args.model is not None:         # the model file is refused before any work
        model_from_file(args, entry.build(), (entry.name,))
    if args.on_failed_crossing == "stop" and args.no_observer:
        raise UsageError("--on-failed-crossing stop needs the observer (it tells that a "
                         "crossing failed); leave out --no-observer")
    return cfg, names


def check_size(args, cfg, names, ref=None) -> int:
    """Refuse a run whose control samples (controllers, study and trials together) exceed
    :data:`MAX_CONTROL_SAMPLES`; returns the samples per run. ``ref``: the case's reference
    if already planned (else it is planned here)."""
    from pkmcross.experiments.cases import case_model_and_reference
    rate = cfg.rate_hz
    if ref is None:
        _, ref = case_model_and_reference(cfg)
    duration = ref.t_end - ref.t_start
    n = int(math.floor(duration * rate + 1e-9)) + 1
    parts = [f"{len(names)} controller{'s' * (len(names) > 1)}"]
    runs = len(names)
    if args.study:
        k = len(STUDY_EPS_P) * len(STUDY_CONTROLLERS)
        parts.append(f"{k} for --study")
        runs += k
    if args.trials:
        parts.append(f"{args.trials} --trials")
        runs += args.trials
    if runs * n > MAX_CONTROL_SAMPLES:
        raise UsageError(
            f"--rate {rate:g} with {' + '.join(parts)} asks for {runs} runs of {n:,} control "
            f"samples ({duration:g} s at {rate:g} Hz) = {runs * n:,} samples; the limit is "
            f"{MAX_CONTROL_SAMPLES:,} (each sample is a control and a plant step and about "
            f"0.3 kB of record in memory): lower --rate or --trials")
    work, window = observer_budget(args, cfg, names, duration)
    if work > MAX_OBSERVER_WORK:
        k = len(names)
        raise UsageError(
            f"--rate {rate:g}: the assembly-mode observer (on by default) would refit a "
            f"{window:,}-sample window ({window / rate:g} s) at each of the {n:,} samples of "
            f"{k} run{'s' * (k > 1)} = {work:,} sample-windows of work; the limit is "
            f"{MAX_OBSERVER_WORK:,} ({_observer_time(MAX_OBSERVER_WORK)}; the work grows with "
            f"the square of the rate, the simulation alone takes a fraction of it): add "
            f"--no-observer, or lower --rate to at most "
            f"{observer_top_rate(args, cfg, names, duration):,} Hz"
            + (" (or run fewer controllers)" if k > 1 else ""))
    return n


#: observer work from which reproduce says, before it starts, that the observer will take
#: long (sample-windows; the default 1 kHz run with four controllers is 0.84 M)
OBSERVER_NOTE_WORK = 10_000_000


def _samples(duration, rate) -> int:
    return int(math.floor(duration * rate + 1e-9)) + 1


def observer_budget(args, cfg, names, duration) -> tuple:
    """(work, window): the observer's work over the run's controllers (samples × window
    samples, the unit of :data:`MAX_OBSERVER_WORK`) for a reference of ``duration`` s, and
    its window; (0, 0) without it. The ε_p study and the trials run without the observer."""
    if args.no_observer:
        return 0, 0
    from pkmcross.experiments.cases import observer_window
    w = observer_window(cfg)
    return len(names) * _samples(duration, cfg.rate_hz) * w, w


def observer_top_rate(args, cfg, names, duration) -> int:
    """The largest whole rate (3 significant digits) whose observer work fits
    :data:`MAX_OBSERVER_WORK`."""
    import dataclasses
    work, _ = observer_budget(args, cfg, names, duration)
    r = cfg.rate_hz * math.sqrt(MAX_OBSERVER_WORK / work) if work else cfg.rate_hz
    while r > RATE_RANGE[0]:
        e = 10 ** max(0, int(math.floor(math.log10(r))) - 2)
        top = int(r // e * e)
        if observer_budget(args, dataclasses.replace(cfg, rate_hz=float(top)), names,
                           duration)[0] <= MAX_OBSERVER_WORK:
            return top
        r = top * 0.99
    return int(RATE_RANGE[0])


def _observer_time(work) -> str:
    """What ``work`` sample-windows take: about 1–2 µs each on a 2-core machine."""
    lo, hi = work * 1e-6, work * 2e-6
    return (f"about {lo / 60:.2g}–{hi / 60:.2g} min" if lo >= 60 else
            f"about {lo:.0f}–{hi:.0f} s")


def planned_files(args, names) -> list:
    """The files a run with these flags writes."""
    files = ["metrics.json", "comparison.md", "fig4_path.png"]
    for n in names:
        files += [f"fig5_{n}.png", f"timeseries_{n}.csv"]
    if args.study:
        files.append("eps_p_study.json")
    if args.trials:
        files.append("trials.json")
    if not args.no_gif:
        files.append("crossing.gif")
    return files


def _peak_text(m, sym, unit, limit) -> str:
    """A run's peak effort for the summary: with a torque limit the applied (saturated) peak
    beside the limit, the commanded one labelled as such; without one they are equal."""
    cmd = max(m["peak_abs_effort"])
    if limit is None or m.get("peak_abs_applied_effort") is None:
        return f"peak{sym} {cmd:8.3g} {unit}"
    applied = max(m["peak_abs_applied_effort"])
    return (f"peak{sym} applied {applied:8.3g} {unit} (limit {limit:g}; commanded "
            f"{cmd:.3g})")


def _stop_limit_text(st, unit) -> str:
    """What a stop's ``within_torque_limit`` is about: the efforts after the stop."""
    lim = st.get("brake_effort_limit")
    applied = st.get("peak_abs_effort_after_stop")
    cmd = st.get("peak_abs_commanded_effort_after_stop")
    if not applied or lim is None:
        return f"within the limit {st['within_torque_limit']}"
    lim = np.broadcast_to(np.asarray(lim, float), (len(applied),))
    limit = (f"{lim[0]:g}" if np.all(lim == lim[0]) else
             "(" + ", ".join(f"{v:g}" for v in lim) + ")")
    what = f"applied peak {max(applied):.3g}" + (
        f", commanded {max(cmd):.3g}" if cmd else "")
    return (f"within the limit after the stop {st['within_torque_limit']} ({what}; limit "
            f"{limit} {unit})")


def _units_block(mechanism, results) -> dict:
    """metrics.json's ``units``: the mechanism's coordinates, joints and efforts, and the
    unit of each metric key (that of every controller's ``metrics["units"]``)."""
    eu = list(mechanism.effort_units)
    first = next(iter(results.values()), None)
    return {"coordinates": {"names": list(mechanism.coordinate_names),
                            "units": list(mechanism.coordinate_units)},
            "joints": {"names": list(mechanism.joint_names), "units": list(mechanism.joint_units)},
            "effort": eu[0] if len(set(eu)) == 1 else eu,
            "metrics": dict(first.metrics["units"]) if first is not None else {},
            "note": "SI values; the unit of each metric is under metrics (and in each "
                    "controller's own units): N·m and rad for a revolute joint, N and m for a "
                    "prismatic one"}


def prepare_kernels(bar, rd=None):
    """On the first run on a machine, compile the kernels a run needs on both cores, and say
    so: nothing else is on screen for that minute. ``PKMCROSS_NO_PREPARE=1`` leaves the
    compilation to the run itself (one process; the test suite compiles in its own)."""
    from pkmcross.experiments.warmup import FIRST_RUN_ESTIMATE, kernels_ready, prepare_first_run
    if kernels_ready() or os.environ.get("PKMCROSS_NO_PREPARE"):
        return
    if rd is not None:
        rd.stage("compiling")
    bar.note(f"first run on this machine: compiling the numba kernels on two processes and "
             f"the controllers' C library ({FIRST_RUN_ESTIMATE}; cached for every later run)")
    bar.note(f"kernels ready in {prepare_first_run():.0f} s")


def _offsets(args, entry):
    """(offset tuple in joint units or None, the crossing controller's β in joint units)
    from --encoder-offset and --offset-bound (degrees, or mm on prismatic joints)."""
    n = len(entry.joint_units)
    scale, name = (1e-3, "mm") if entry.prismatic else (math.pi / 180, "degrees")
    offset = None
    if args.encoder_offset is not None:
        try:
            vals = [float(v) for v in str(args.encoder_offset).split(",")]
        except ValueError:
            raise UsageError(f"--encoder-offset must be one number or {n} comma-separated "
                             f"numbers ({name}), got {args.encoder_offset!r}") from None
        if len(vals) not in (1, n) or not all(math.isfinite(v) for v in vals):
            raise UsageError(f"--encoder-offset must be one finite number or {n} "
                             f"comma-separated ones ({name}), got {args.encoder_offset!r}")
        offset = tuple(v * scale for v in (vals * n if len(vals) == 1 else vals))
    bound = real("--offset-bound", args.offset_bound, lo=0.0, unit=f" {name}")
    if bound is None:
        bound = max((abs(o) for o in offset), default=0.0) if offset else 0.0
    else:
        bound *= scale
    return offset, bound


def run(args) -> int:
    cfg, names = check(args)                              # refuses before any work,
    rd = run_directory(args, planned_files(args, names))  # before any file,
    from pkmcross.experiments.cases import case_model_and_reference, run_case, run_trials
    planned = case_model_and_reference(cfg)               # the one planning of the run
    n = check_size(args, cfg, names, planned[1])          # and before the directory exists
    # --model: the controllers use its parameters, the plant keeps the case's own
    cmodel = model_from_file(args, planned[0], (robots.by_case(cfg.case).name,))
    from pkmcross.model.workspace import workspace_map
    from pkmcross.viz import plotting

    case = cfg.case
    entry = robots.by_case(case)
    rpr = entry.has_orientation
    bar = Progress()
    t_start = time.perf_counter()
    work, window = observer_budget(args, cfg, names, (n - 1) / cfg.rate_hz)
    if work >= OBSERVER_NOTE_WORK:
        bar.note(f"the assembly-mode observer refits a {window:,}-sample window at every "
                 f"sample: {work / 1e6:.0f} M sample-windows, {_observer_time(work)} after the "
                 "simulation (its own progress bar; --no-observer skips it)")
    with rd.open():
        prepare_kernels(bar, rd)
        rd.stage("simulating")
        model, ref, results = run_case(cfg, names, progress=bar, observe=not args.no_observer,
                                       on_failed_crossing=args.on_failed_crossing,
                                       planned=planned, controller_model=cmodel)
        pending = ((["eps_p_study"] if args.study else []) + (["trials"] if args.trials else [])
                   + ["comparison.md"] + ([] if args.no_gif else ["crossing.gif"]))
        metrics = {"case": ref.name, "complete": False, "pending": pending,
                   "requested": rd.requested, "control_rate_hz": cfg.rate_hz,
                   "config": cfg.to_json(),
                   "controller_model": (None if args.model is None else
                                        {"file": str(args.model),
                                         "note": "the controllers' dynamic parameters; the "
                                                 "plant keeps the case's own"}),
                   "reference_crossings": [c.to_json() for c in ref.crossings],
                   "controllers": {n: r.metrics
                                   for n, r in results.items()},
                   "trials": None if args.trials else {}}
        metrics["units"] = _units_block(model, results)
        # results are written as soon as they exist, so an error later loses none of them
        rd.stage("writing results")
        bar.note(f"writing results to {rd.path}/")
        for n, r in results.items():
            rd.write_csv(f"timeseries_{n}.csv", r.columns())
            with rd.file(f"fig5_{n}.png") as tmp:
                plotting.fig5(r, tmp)
        rd.write_json("metrics.json", metrics)
        S = ref.crossings[0].point
        if rpr:     # the pose space is 3-D: the slice at the (first) crossing's orientation
            wmap = workspace_map(model, n=300, points={}, phi=float(S[2]))
            zh = plotting.crossing_zoom_half(ref)
            zoom = workspace_map(model, n=300, points={}, phi=float(S[2]),
                                 bounds=(S[0] - zh, S[0] + zh, S[1] - zh, S[1] + zh))
        else:
            five = getattr(model, "five_bar", model)
            pts = None if entry.map_points else {}
            wmap = workspace_map(five, ref.working_mode, n=300, points=pts)
            zh = entry.map_zoom_half
            zoom = workspace_map(five, ref.working_mode, n=300, points=pts,
                                 bounds=(S[0] - zh, S[0] + zh, S[1] - zh, S[1] + 2 * zh))
        with rd.file("fig4_path.png") as tmp:
            plotting.fig4_path(results, ref, wmap, model, tmp, zoom_map=zoom,
                               zoom_half=zh if rpr else None)

        def done(stage):
            metrics["pending"].remove(stage)
            rd.write_json("metrics.json", metrics)

        if args.study:
            import dataclasses
            rd.stage("eps_p_study")
            study = {}
            for ep in STUDY_EPS_P:
                c2 = dataclasses.replace(cfg, eps_p=ep)
                _, _, rr = run_case(c2, STUDY_CONTROLLERS,
                                    progress=lambda n, f, ep=ep: bar(f"{n} ε_p={ep}"[:12], f),
                                    controller_model=cmodel)
                study[str(ep)] = {n: r.metrics for n, r in rr.items()}
            metrics["eps_p_study"] = study
            rd.write_json("eps_p_study.json", study)
            done("eps_p_study")
        if args.trials:
            rd.stage("trials")
            nt = args.trials
            bar("trials", 0, f"0/{nt}")
            tr = run_trials(cfg, nt, progress=lambda f: bar("trials", f, f"{round(f * nt)}/{nt}"),
                            planned=planned, controller_model=cmodel)
            metrics["trials"] = tr
            rd.write_json("trials.json", tr)
            done("trials")
        rd.stage("comparison.md")
        rd.write_text("comparison.md", comparison_md(metrics, cfg))
        done("comparison.md")
        if not args.no_gif:
            rd.stage("crossing.gif")
            key = "singular" if "singular" in results else names[0]
            bar("crossing.gif", 0)
            with rd.file("crossing.gif") as tmp:
                plotting.crossing_animation(results[key], model, wmap, tmp,
                                            progress=lambda f: bar("crossing.gif", f))
            done("crossing.gif")
        metrics["complete"] = True
        rd.write_json("metrics.json", metrics)
        rd.finish()
    # one-screen summary
    u = _units(metrics)
    print(f"pkmcross reproduce — {ref.name}, {cfg.rate_hz:g} Hz, written to {rd.path}/ "
          f"in {time.perf_counter() - t_start:.0f} s")
    sym = "|f|" if u["rpr"] else "|τ|"
    deg = u["err"] == "deg"
    for n, m in metrics["controllers"].items():
        ok = sum(c["success"] for c in m["crossings"])
        err = max(m["peak_error"]) * u["err_scale"]
        fe = m.get("final_error_per_coordinate")
        final = (f"final {u['pose_point'].removeprefix('the ')} {np.hypot(fe['x'], fe['y']) * 1e3:.3f} mm, φ {fe['phi'] * 1e3:.3f} mrad"
                 if fe and "phi" in fe else f"final {m['final_position_error']*1e3:.3f} mm")
        print(f"  {n:<13s} {m['status']:<13s} crossings {ok}/{len(m['crossings'])}  "
              f"{_peak_text(m, sym, u['effort'], cfg.torque_limit)}  step@crossing "
              f"{m['max_effort_step_near_crossing']:8.3g} {u['effort']}  peak err "
              f"{err:6.3f}{'°' if deg else ' mm'}  {final}")
        om = m.get("observer")
        if om:
            seen = ", ".join(
                f"mode {c['observed_mode_after']:+d} (planned {c['planned_mode_after']:+d}) "
                f"{c['decision_delay'] * 1e3:.0f} ms after the zone"
                if c["observed_mode_after"] else
                "still singular 50 ms after the zone" if c.get("verdict") == "still singular"
                else "undecided" for c in om["crossings"])
            print(f"  {'':<13s} observer after each crossing: {seen}; "
                  f"{om['confident_wrong_samples']} confident wrong samples")
        if m.get("stop"):
            st = m["stop"]
            print(f"  {'':<13s} stopped at t = {st['t']:.3f} s in observed mode "
                  f"{st['observed_mode']:+d} (planned {st['planned_mode']:+d}): at rest "
                  f"{st['at_rest']}, in the observed mode {st['in_observed_mode']}, "
                  f"{_stop_limit_text(st, u['effort'])}")
    if metrics["trials"]:
        tr = metrics["trials"]
        print(f"  trials    {tr['successes']}/{tr['n']} crossed both singularities (seed {cfg.seed})")
    if "singular" not in results:
        return 0
    ok = results["singular"].metrics["all_crossings_succeeded"]
    if metrics["trials"]:
        ok = ok and metrics["trials"]["successes"] == metrics["trials"]["n"]
    return 0 if ok else 1
