"""``pkmcross observer-study``: how well the assembly-mode observer tells a crossing that
succeeded from one that failed, from encoders and drive torques alone (issue 12)."""

from __future__ import annotations

import time

import math

from pkmcross.cli.common import OUT_HELP, Progress, UsageError, integer, real, run_directory

__all__ = ["add_parser", "run", "check", "FILES", "MAX_TRIALS"]

FILES = ("observer_study.json", "observer_study.png")
#: a trial is one round trip (two crossings), about 1–3 s of one core (the 3-RPR's ≈ 3 s)
MAX_TRIALS = 5000


def add_parser(sub):
    from pkmcross.experiments.observer_families import FAMILIES
    p = sub.add_parser(
        "observer-study", help="score the assembly-mode observer on crossings that succeed "
        "and crossings that fail",
        description="Runs N trials (round trips, two planned crossings each) of the "
        "singularity-crossing controller with ±10 % model error (±30 % in the optional "
        "paper-strong-error family), "
        "17-bit encoders with 2e-5 rad noise and velocity by differencing, mixing crossings "
        "that succeed and that fail (torque limits, too little speed at the crossing, "
        "criterion-violating accelerations, strong model error, LPJTS contacts, the 3-RPR); "
        "a ModeObserver fed only the encoders and the applied torque decides each crossing's "
        "outcome; every trial with a failed crossing is run again with "
        "on_failed_crossing='stop'. Writes DIR/observer_study.json (counts, confusion matrix, "
        "accuracy, decision delays, confident wrong decisions, stop outcomes, the targets "
        "met, seed and configuration, one row per trial), DIR/observer_study.png (the "
        "figure) and DIR/manifest.json (command line, options, files, \"complete\": false "
        "until the last file is written). Families: " + "; ".join(
            f"{k}: {f.description}" for k, f in FAMILIES.items())
        + ". Exit status 0 when done (whether or not the targets are met: see the JSON's "
        "\"targets\"), 2 if a flag or DIR is refused (nothing is written), 130 if "
        "interrupted (the files stay marked incomplete).")
    p.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    p.add_argument("--trials", type=int, default=220, metavar="N",
                   help=f"number of trials (round trips), in [1, {MAX_TRIALS}] (default 220: "
                   "440 crossings, about as many succeeding as failing; a few minutes on two "
                   "cores)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of every random draw, a non-negative integer (default 0)")
    p.add_argument("--families", default=None, metavar="LIST",
                   help="comma-separated families to mix by their weights (default all but "
                   "paper-strong-error): " + ", ".join(FAMILIES))
    p.add_argument("--workers", type=int, default=None, metavar="K",
                   help="worker processes, in [1, 64] (default one per core)")
    p.add_argument("--controller", default="singular", choices=["singular", "crossing"],
                   help="the controller the observer watches: singular (the case's "
                   "singularity-crossing CTC, default) or crossing (the same with the press "
                   "and offset measurement of docs/crossing.md)")
    p.add_argument("--offset-bound", type=float, default=0.0, metavar="B",
                   help="crossing controller: the encoders' calibration accuracy, degrees on "
                   "rotary joints and mm on prismatic ones (default 0)")
    p.add_argument("--no-stop", action="store_true",
                   help="skip the on_failed_crossing='stop' runs")
    p.set_defaults(func=run)
    return p


def _joint_unit(case) -> str:
    """``"m"`` for a case whose actuated joints are prismatic, else ``"rad"``."""
    from pkmcross import robots
    return "m" if robots.by_case(case).prismatic else "rad"


def check(args):
    """Refuse bad flags (UsageError naming the flag) before any work; returns the study's
    configuration."""
    from pkmcross.experiments.observer_study import FAMILIES, StudyConfig
    integer("--trials", args.trials, lo=1, hi=MAX_TRIALS,
            why="each trial is a round trip with two crossings")
    integer("--seed", args.seed, lo=0)
    if args.workers is not None:
        integer("--workers", args.workers, lo=1, hi=64)
    fams = tuple(f for f in FAMILIES if FAMILIES[f].weight > 0)
    if args.families is not None:
        fams = tuple(f.strip() for f in args.families.split(",") if f.strip())
        bad = [f for f in fams if f not in FAMILIES]
        if bad or not fams:
            raise UsageError(f"--families must be a comma-separated list of {', '.join(FAMILIES)}"
                             f", got {args.families!r}")
    bound = real("--offset-bound", args.offset_bound, lo=0.0)
    units = {_joint_unit(FAMILIES[f].case) for f in fams}
    if bound and len(units) > 1:
        raise UsageError("--offset-bound is in degrees on rotary joints and mm on prismatic "
                         "ones; pick --families of one kind of joint")
    scale = 1e-3 if units == {"m"} else math.pi / 180
    return StudyConfig(trials=args.trials, seed=args.seed, families=fams,
                       stop=not args.no_stop, workers=args.workers, controller=args.controller,
                       offset_bound=bound * scale)


def run(args) -> int:
    cfg = check(args)
    rd = run_directory(args, FILES)
    from pkmcross.experiments.observer_study import example_result, run_study
    from pkmcross.viz.observer_study import study_figure
    bar = Progress()
    t0 = time.perf_counter()
    with rd.open():
        rd.stage("simulating", trials=cfg.trials)
        summary = run_study(cfg, progress=lambda f: bar("trials", f))
        rd.stage("writing")
        summary["requested"] = rd.requested
        rd.write_json("observer_study.json", summary)
        example = example_result(summary)
        with rd.file("observer_study.png") as tmp:
            study_figure(summary, tmp, example=example)
        rd.finish()
    c, a, s = summary["counts"], summary["accuracy"], summary["stop"]
    d, w = summary["decision_delays"], summary["confident_wrong_decisions"]
    print(f"wrote {rd.path / FILES[0]} and {rd.path / FILES[1]} "
          f"({time.perf_counter() - t0:.0f} s)")
    print(f"  {c['trials']} trials, {c['crossings']} crossings: {c['succeeded']} succeeded, "
          f"{c['failed']} failed")
    print(f"  correct within 50 ms of the sigma < 1 zone: {a['correct']}/{a['of']} "
          f"({100 * a['correct_within_deadline']:.1f} %); over the deadline or never decided: "
          f"{d['over_deadline_or_never']}")
    ar = a["after_robot_zone"]
    print(f"  counted from the robot's own exit from sigma < 1: {ar['correct']}/{ar['of']} "
          f"({100 * ar['correct_within_deadline']:.1f} %)")
    for k, v in a["by_kind"].items():
        print(f"    {k:<6s} crossings: {v['correct']}/{v['of']} correct within 50 ms "
              f"({v['correct_after_robot_zone']} from the robot's exit)")
    for k, v in summary["three_verdicts"].items():
        if k == "note" or not v["of"]:
            continue
        print(f"    {k:<6s} three verdicts (mode, still singular, undecided): "
              f"{v['correct']}/{v['of']} correct within 50 ms "
              f"({v['named_a_mode']} named a mode, {v['still_singular']} still singular "
              f"[{v['still_singular_then_succeeded']} then crossed late], "
              f"{v['undecided']} undecided; strictly {v['strict_correct']}); "
              f"{v['succeeded']} succeeded, {v['failed']} failed")
    print(f"  confident wrong decisions: {w['at_decision']} at a crossing, "
          f"{w['wrong_samples']} samples")
    print(f"  stop: {s['stopped']}/{s['runs_left_in_another_mode']} runs left in another mode "
          f"than planned stopped, {s['all_three']} at rest in the observed mode within the "
          f"limit ({s['runs_failed_by_timing_only']} more failed by timing only, "
          f"{s['timing_only_runs_stopped']} of them stopped)")
    for k, v in summary["targets"].items():
        verdict = "not applicable (no such run)" if v is None else "met" if v else "NOT met"
        print(f"  target {k.replace('_', ' ')}: {verdict}")
    return 0
