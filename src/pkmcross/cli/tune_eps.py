"""``pkmcross tune-eps``: choose the thresholds ε, ε_s (eqs. 39, 52) and ε_p, ε_sp (eq. 42)
for a reference from what the user knows (issue 13; docs/thresholds.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from pkmcross import robots
from pkmcross.cli.common import (OUT_HELP, UsageError, add_model_option, integer, model_from_file,
                                 real, run_directory)

__all__ = ["add_parser", "run", "load_reference", "PRESETS", "FILES"]

PRESETS = robots.case_names()
FILES = ("thresholds.png", "thresholds.json", "thresholds.csv")
#: mechanism class name in trajectory.json → its registry entry (its default model, and
#: its case, whose trial sensor is the default)
_MECHANISMS = {r.mechanism_class.__name__: r for r in robots.entries()}
RATE_RANGE = (10.0, 100_000.0)


def add_parser(sub):
    p = sub.add_parser(
        "tune-eps", help="choose the singularity thresholds ε, ε_s (and ε_p, ε_sp) for a reference",
        description="Chooses the thresholds of the singularity-robust controller for a reference "
        "(a preset, or a trajectory.json written by `pkmcross trajectory`) from bounds the user "
        "knows: the model error, the sensor, the control rate and gains, the torque budget (and "
        "optionally the expected tracking error). Rule (docs/thresholds.md): ε_s = ε/2 (ε_sp = "
        "ε_p/2), and ε the smallest candidate whose predicted peak effort stays within the "
        "budget, whose blend ramps span --samples-per-blend control periods and whose nominal "
        "error stays bounded. Prints the choice, its margins and predictions; writes to DIR: "
        "thresholds.png (predicted peak effort and model error against 1/κ along the path, and "
        "the trade-off over the candidates), thresholds.json (the choice, margins, assumptions, "
        "inputs, every candidate's predicted peaks), thresholds.csv (along the reference: t, 1/κ(A), "
        "1/κ(J_d), σ's, per joint the reference torque, torque excess bound, model error bound, "
        "nominal and bounded tracking error; SI units) and manifest.json. --json prints "
        "thresholds.json's content on stdout instead of the summary. Errors are given in deg "
        "(mm for the 3-RPR's prismatic legs), efforts in N·m (N). Exit status 0 if the rule "
        "found thresholds meeting every bound, 1 if not (the closest candidate is reported), "
        "2 if a flag or DIR is refused (nothing is written).")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--preset", choices=PRESETS, help="a named reference (default paper-table2)")
    src.add_argument("--reference", metavar="FILE", help="a trajectory.json (or the directory "
                     "holding it) written by `pkmcross trajectory`; rebuilt on the default "
                     "geometry of its mechanism and checked against the crossings it records")
    p.add_argument("--torque-budget", type=float, default=None, metavar="T",
                   help="actuator limit, > 0: N·m (five-bar) or N (3-RPR) (default: none — "
                   "then ε is the smallest the control rate resolves)")
    p.add_argument("--model-error", type=float, default=0.1, metavar="R",
                   help="relative error bound of each dynamic parameter of the model, in "
                   "[0, 0.5) (default 0.1, the ±10 %% of the project's trials; from 0.5 on the "
                   "model's inverse inertia may be off by 100 %% or more and computed-torque "
                   "control is no longer robust: refused)")
    p.add_argument("--tracking-error", type=float, default=None, metavar="E",
                   help="bound on the tracking error apart from the thresholds, deg (mm for "
                   "prismatic joints), > 0 (default: predicted from --model-error)")
    p.add_argument("--velocity-error", type=float, default=None, metavar="E",
                   help="bound on its rate, deg/s (mm/s), > 0 (default: ω × --tracking-error, "
                   "or predicted from --model-error)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help=f"control rate, in [{RATE_RANGE[0]:g}, {RATE_RANGE[1]:g}] Hz (default 1000)")
    p.add_argument("--omega", type=float, default=30.0, metavar="W",
                   help="closed-loop natural frequency of eq. (55), rad/s: kp = ω², kd = 2ζω "
                   "(default 30)")
    p.add_argument("--zeta", type=float, default=1.0, metavar="Z",
                   help="damping ratio, > 0 (default 1)")
    p.add_argument("--sensor", choices=["trial", "ideal"], default="trial",
                   help="trial: the encoders of the project's trials for this mechanism (17-bit "
                   "rotary, 2e-5 rad noise; 1 µm linear scale with 1 µm noise for the 3-RPR; "
                   "velocity by differencing); ideal: noise-free, true velocity (default trial)")
    p.add_argument("--noise", type=float, default=None, metavar="E",
                   help="encoder noise std, deg (mm), >= 0: replaces the sensor's")
    p.add_argument("--lpjts-form", choices=["eq20", "eq24"], default="eq20",
                   help="the controller's LPJTS model: eq20 (eqs. 20–21, default) or eq24 (the "
                   "paper's eqs. 24, 46–48)")
    p.add_argument("--row-scale", choices=["paper", "matched"], default="paper",
                   help="weight of the criterion row of eqs. (35)/(40), as the controller's")
    p.add_argument("--safety", type=float, default=2.0, metavar="S",
                   help="factor >= 1 on the random feedback when checking the budget (default 2: "
                   "inside a blend zone the first-order prediction of the random error "
                   "underestimates the measured one by up to 1.8×)")
    p.add_argument("--samples-per-blend", type=int, default=4, metavar="N",
                   help="fewest control periods a blend ramp ε < 1/κ < 2ε must span, in [1, 1000] "
                   "(default 4)")
    p.add_argument("--json", action="store_true", help="print the JSON result on stdout")
    add_model_option(p)
    p.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    p.set_defaults(func=run)
    return p


# --------------------------------------------------------------------------- reference
def load_reference(path):
    """(mechanism, reference, case) rebuilt from a trajectory.json; UsageError naming
    --reference and what is wrong otherwise."""
    from pkmcross.reference import TrajectoryError, plan_contact, plan_crossing

    p = Path(path)
    if p.is_dir():
        p = p / "trajectory.json"
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise UsageError(f"--reference {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"--reference {path} cannot be read: {e}") from None
    except ValueError as e:
        raise UsageError(f"--reference {path} is not JSON ({e}); give a trajectory.json written "
                         "by `pkmcross trajectory`") from None
    if not isinstance(data, dict) or not isinstance(data.get("segments"), list) \
            or not data["segments"]:
        raise UsageError(f"--reference {path} has no 'segments'; give a trajectory.json written "
                         "by `pkmcross trajectory`")
    name = data.get("mechanism")
    if name not in _MECHANISMS:
        raise UsageError(f"--reference {path}: mechanism {name!r} is not one of "
                         f"{sorted(_MECHANISMS)}")
    kind = data.get("kind", "type2")
    mech = _MECHANISMS[name].build()
    cfg = data.get("config") or {}
    wm = tuple(data.get("working_mode") or mech.working_mode_default)
    try:
        if kind == "lpjts":
            keys = ("t0", "tf", "phi0", "phi1", "depth", "phi_bump")
            segs = [{k: s[k] for k in keys if k in s} for s in data["segments"]]
            ref = plan_contact(mech, segs, wm, **{k: cfg[k] for k in
                                                 ("criterion_tol", "type1_tol", "type2_margin")
                                                 if k in cfg}, name=data.get("name", "custom"))
        elif kind == "type2":
            keys = ("t0", "t_si", "t_s", "t_so", "tf", "x_start", "x_end", "x_s", "xd_s", "xdd_s")
            segs = [{k: s[k] for k in keys} for s in data["segments"]]
            ref = plan_crossing(mech, segs, wm, **{k: cfg[k] for k in
                                                  ("criterion_tol", "type1_tol", "tangent_tol")
                                                  if k in cfg}, name=data.get("name", "custom"))
        else:
            raise UsageError(f"--reference {path}: kind {kind!r} is not 'type2' or 'lpjts'")
    except KeyError as e:
        raise UsageError(f"--reference {path}: a segment lacks {e}") from None
    except (TrajectoryError, TypeError, ValueError) as e:
        raise UsageError(f"--reference {path} cannot be rebuilt on the default {name}: "
                         f"{e}") from None
    want = [c.get("t_s") for c in data.get("crossings", [])]
    got = [c.t_s for c in ref.crossings]
    if want and (len(want) != len(got) or
                 any(not isinstance(a, (int, float)) or abs(a - b) > 1e-6
                     for a, b in zip(want, got))):
        raise UsageError(f"--reference {path}: rebuilt on the default {name} it crosses at "
                         f"t = {[round(t, 6) for t in got]} s, the file says {want}; it was "
                         "planned on another geometry")
    return mech, ref, _MECHANISMS[name].case


# --------------------------------------------------------------------------- run
def check(args):
    """Refuse bad flags (UsageError naming the flag) before any work or file."""
    rate = real("--rate", args.rate, lo=RATE_RANGE[0], hi=RATE_RANGE[1], unit="Hz")
    real("--omega", args.omega, lo=0.0, hi=math.pi * rate, lo_open=True, unit="rad/s",
         why="the closed loop's natural frequency: positive, at most π × --rate")
    real("--zeta", args.zeta, lo=0.0, hi=100.0, lo_open=True)
    real("--model-error", args.model_error, lo=0.0, hi=1.0, hi_open=True,
         why="a relative error of the dynamic parameters")
    from pkmcross.control.thresholds import MAX_MODEL_ERROR, model_error_refusal
    if args.model_error >= MAX_MODEL_ERROR:
        raise UsageError(model_error_refusal("--model-error", args.model_error))
    real("--torque-budget", args.torque_budget, lo=0.0, lo_open=True, unit="N·m or N")
    real("--tracking-error", args.tracking_error, lo=0.0, lo_open=True, unit="deg or mm")
    real("--velocity-error", args.velocity_error, lo=0.0, lo_open=True, unit="deg/s or mm/s")
    real("--noise", args.noise, lo=0.0, unit="deg or mm")
    real("--safety", args.safety, lo=1.0, why="a factor on the feedback bound")
    integer("--samples-per-blend", args.samples_per_blend, lo=1, hi=1000)
    if args.velocity_error is not None and args.tracking_error is None:
        raise UsageError("--velocity-error needs --tracking-error (without it both are "
                         "predicted from --model-error)")
    if args.model_error == 0 and args.tracking_error is None and args.sensor == "ideal" \
            and not args.noise:
        raise UsageError("with --model-error 0, --sensor ideal and no --tracking-error or "
                         "--noise nothing bounds the feedback: the torque excess would be "
                         "predicted as zero; give one of them")


def _sensor(args, case, mechanism):
    from pkmcross.experiments.cases import trial_sensor
    from pkmcross.simulation import SensorModel
    base = trial_sensor(case) if args.sensor == "trial" else SensorModel()
    if args.noise is None:
        return base
    k = 1e-3 if mechanism.joint_units[0] == "m" else math.pi / 180
    return SensorModel(counts_per_rev=base.counts_per_rev, noise_std=args.noise * k,
                       velocity=base.velocity, velocity_noise_std=base.velocity_noise_std,
                       delay=base.delay, offset=base.offset, resolution=base.resolution)


def _csv_columns(choice, mechanism):
    p = choice.prediction
    cols = {"t": p.t, "inv_kappa_A": p.inv_kappa_A, "inv_kappa_Jd": p.inv_kappa_Jd,
            "sigma": p.sigma, "sigma_s": p.sigma_s, "sigma_p": p.sigma_p, "sigma_sp": p.sigma_sp}
    for j, jn in enumerate(mechanism.joint_names):
        cols[f"tau_ref_{jn}"] = p.tau_ref[:, j]
        cols[f"torque_excess_{jn}"] = p.torque_excess[:, j]
        cols[f"model_error_{jn}"] = p.model_error[:, j]
        cols[f"nominal_error_{jn}"] = p.nominal_error[:, j]
        cols[f"threshold_error_{jn}"] = p.threshold_error[:, j]
        cols[f"error_bound_{jn}"] = p.error_bound[:, j]
    return cols


def _fmt(v, k=1.0):
    return ", ".join(f"{x * k:.3g}" for x in np.atleast_1d(v))


def _summary(choice, name, mechanism, args, seconds):
    prism = mechanism.joint_units[0] == "m"
    ek, eu = (1e3, "mm") if prism else (180 / math.pi, "deg")
    tu = "N" if prism else "N·m"
    lp = choice.kind == "lpjts"
    p = choice.prediction
    kind = "LPJTS" if lp else "type 2"
    lines = [f"pkmcross tune-eps: {name} ({kind} crossing, {type(mechanism).__name__}), "
             f"{p.t.size} control samples at {args.rate:g} Hz ({seconds:.1f} s)"]
    peak_b = _fmt(p.assumed_error.max(axis=0), ek)
    te = (f"{args.tracking_error:g} {eu}" if args.tracking_error is not None
          else f"predicted from the model error (peak {peak_b} {eu})")
    budget = "none" if args.torque_budget is None else f"{args.torque_budget:g} {tu}"
    lines.append(f"  bounds: model error ±{args.model_error:.0%}, tracking error {te}, sensor "
                 f"{args.sensor}, kp = {args.omega ** 2:g}, kd = {2 * args.zeta * args.omega:g}, "
                 f"budget {budget}, safety {args.safety:g}")
    first = (f"eps_p = {choice.eps_p:.4g}, eps_sp = {choice.eps_sp:.4g} (eq. 42 and its "
             f"projection); eps = {choice.eps:.4g}, eps_s = {choice.eps_s:.4g} (type 2 blend "
             "off along the path)") if lp else (
             f"eps = {choice.eps:.4g}, eps_s = {choice.eps_s:.4g} (eqs. 39, 52); eps_p = "
             f"{choice.eps_p:.4g}, eps_sp = {choice.eps_sp:.4g} (LPJTS blend off along the path)")
    lines.append(("  choice: " if choice.feasible else "  NO FEASIBLE CHOICE, closest: ") + first)
    if not choice.feasible:
        lines.append(f"  why: {choice.reason}")
    marg = "" if choice.torque_margin is None else (
        f" (margin {_fmt(choice.torque_margin)} {tu}; the random feedback may reach "
        f"{choice.feedback_margin:.2g}× its bound)")
    lines.append(f"  predicted peak effort {_fmt(choice.peak_torque)} {tu}{marg}")
    thr = _fmt(np.abs(p.threshold_error).max(axis=0), ek)
    nom = _fmt(np.abs(p.nominal_error).max(axis=0), ek)
    lines.append(f"  error the thresholds cause {thr} {eu} (noise-free loop with them: {nom} "
                 f"{eu}); tracking-error bound {_fmt(p.error_bound.max(axis=0), ek)} {eu}")
    spb = p.samples_per_blend
    lines.append(f"  blend ramps span >= {spb:.3g} control periods" if np.isfinite(spb)
                 else "  no blend is active along the path")
    return lines


def run(args) -> int:
    import time
    check(args)
    if args.reference is not None:
        mech, ref, case = load_reference(args.reference)
        name = f"{ref.name} ({args.reference})"
    else:
        case = preset = args.preset or PRESETS[0]
        entry = robots.by_case(case)
        mech = entry.build()
        ref = entry.preset(mech)
        name = preset
    # the controller's model: the reference stays planned on the robot's geometry
    mech = model_from_file(args, mech, (robots.for_mechanism(mech).name,))
    rd = run_directory(args, FILES)
    from pkmcross.control.thresholds import choose_thresholds
    from pkmcross.viz.thresholds import trade_off_figure
    prism = mech.joint_units[0] == "m"
    k = 1e-3 if prism else math.pi / 180
    t0 = time.perf_counter()
    with rd.open():
        rd.stage("predicting")
        te, ve = args.tracking_error, args.velocity_error
        choice = choose_thresholds(
            mech, ref, tracking_error=None if te is None else te * k,
            velocity_error=None if ve is None else ve * k,
            model_error=args.model_error, torque_budget=args.torque_budget, rate_hz=args.rate,
            sensor=_sensor(args, case, mech), kp=args.omega ** 2, kd=2 * args.zeta * args.omega,
            safety=args.safety, samples_per_blend=args.samples_per_blend,
            lpjts_form=args.lpjts_form, row_scale=args.row_scale)
        seconds = time.perf_counter() - t0
        rd.stage("writing")
        data = choice.to_json()
        data["reference"] = {"name": ref.name, "kind": ref.kind, "source": args.reference or name,
                             "mechanism": type(mech).__name__}
        data["units"]["display"] = {"error": "mm" if prism else "deg",
                                    "effort": "N" if prism else "N·m"}
        with rd.file("thresholds.png") as tmp:
            trade_off_figure(choice, tmp, title=None)
        rd.write_json("thresholds.json", data)
        rd.write_csv("thresholds.csv", _csv_columns(choice, mech))
        rd.finish()
    if args.json:
        print(json.dumps(json.loads((rd.path / "thresholds.json").read_text()), indent=2))
    else:
        print("\n".join(_summary(choice, name, mech, args, seconds)))
        print(f"  wrote {rd.path}/thresholds.png, thresholds.json, thresholds.csv")
    return 0 if choice.feasible else 1
