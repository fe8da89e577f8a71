"""``pkmcross trajectory``: build, check and write a singularity-crossing reference."""

from __future__ import annotations

import math
import re

import numpy as np

from pkmcross import robots
from pkmcross.cli.common import OUT_HELP, UsageError, integer, preset_robot, real, run_directory
from pkmcross.core.deprecation import renamed_kwargs

PRESETS = robots.case_names()
#: the --mechanism each preset is planned on (a robot reached through its case only, the
#: five-bar with a dyad, is the five-bar of the commands)
PRESET_MECHANISM = {r.case: r.cli_name or "five-bar" for r in robots.entries()}
#: the default preset of each --mechanism
DEFAULT_PRESET = {r.cli_name: r.case for r in robots.entries() if r.cli_name}
MECHANISMS = robots.cli_names()
FILES = ("trajectory.png", "trajectory_time.png", "trajectory.csv", "trajectory.json")
#: rows of trajectory.csv: at least the two ends; 1e6 rows are about 200 MB of CSV
SAMPLES_RANGE = (2, 1_000_000)
#: the flags of a user-defined crossing and the library's names for them
CUSTOM = (("--start", "x_start", "m"), ("--end", "x_end", "m"), ("--cross", "x_s", "m"),
          ("--velocity", "xd_s", "m/s"), ("--acceleration", "xdd_s", "m/s²"))
#: per mechanism: the values each pose flag takes (names) and their units
_POSE = {r.cli_name: (r.pose_names, r.pose_units) for r in robots.entries() if r.cli_name}
_RATE = {"--velocity": (("VX", "VY", "WPHI"), ("m/s", "m/s, m/s, rad/s")),
         "--acceleration": (("AX", "AY", "APHI"), ("m/s²", "m/s², m/s², rad/s²"))}



def trajectory_json(traj) -> dict:
    """trajectory.json: the reference's own JSON with its units, mechanism and names."""
    data = traj.to_json()
    data["units"] = "SI: m, m/s, m/s², rad, s"
    m = traj.mechanism
    data["mechanism"] = type(m).__name__
    data["coordinates"] = {"names": list(m.coordinate_names), "units": list(m.coordinate_units)}
    data["joints"] = {"names": list(m.joint_names), "units": list(m.joint_units)}
    return data

def _spec(flag, mechanism):
    """(value names, units) of a pose-like flag for a mechanism."""
    k = 2 if mechanism == "five-bar" else 3
    if flag in _RATE:
        names, units = _RATE[flag]
        return names[:k], units[k - 2]
    names, units = _POSE[mechanism]
    return names, units


_WORDS = {2: "two", 3: "three"}


def add_parser(sub):
    p = sub.add_parser(
        "trajectory", help="plan and check a singularity-crossing reference",
        description="Builds a crossing reference (a preset, or one user-defined crossing from "
        "--start/--end/--cross/--velocity/--acceleration/--times) on the LS2N five-bar or "
        "(--mechanism 3rpr, preset rpr-crossing) the IPC 3-RPR, checks it (workspace, type 1, "
        "transversality, criterion, mode change) and writes to DIR: trajectory.png (path to "
        "scale over the workspace and type 2 curve, cf. Fig. 4; for the 3-RPR the path of B1 "
        "projected on (x, y) over the workspace slice at the crossing's φ, with φ(t)), "
        "trajectory_time.png (coordinates, actuated joints and their first two derivatives "
        "against time), trajectory.csv (the samples, SI units, columns named after the "
        "coordinates and joints) and trajectory.json (segments and, per crossing, t_s, point, "
        "criterion_residual, assembly modes), and manifest.json (files written, command line, "
        "complete flag). Every flag is checked, and the crossing planned, before anything is "
        "written. Five-bar: pose flags take X Y (m; m/s; m/s²). 3-RPR: X Y PHI, the position "
        "of B1 and the platform orientation (m, m, rad; m/s, m/s, rad/s; m/s², m/s², "
        "rad/s²). Times in s.")
    p.add_argument("--preset", choices=PRESETS, help="a named trajectory (default paper-table2, "
                   "or rpr-crossing with --mechanism 3rpr, when no --start is given); "
                   "rpr-crossing is planned on the 3-RPR")
    p.add_argument("--mechanism", choices=MECHANISMS, default=None,
                   help="five-bar (LS2N five-bar; default) or 3rpr (IPC 3-RPR); the preset's "
                   "own mechanism when --preset is given")
    p.add_argument("--snap", action="store_true", help="move the crossing point to the nearest "
                   "type 2 point and redesign the acceleration to meet the criterion exactly")
    p.add_argument("--start", nargs="+", type=float, metavar="V",
                   help="start pose: X Y (five-bar, m) or X Y PHI (3-RPR: m, m, rad)")
    p.add_argument("--end", nargs="+", type=float, metavar="V",
                   help="end pose, as --start")
    p.add_argument("--cross", nargs="+", type=float, metavar="V",
                   help="crossing pose, as --start")
    p.add_argument("--velocity", nargs="+", type=float, metavar="V",
                   help="crossing velocity: VX VY (m/s) or VX VY WPHI (m/s, m/s, rad/s)")
    p.add_argument("--acceleration", nargs="+", type=float, metavar="V",
                   help="acceleration on the crossing arc: AX AY (m/s²) or AX AY APHI "
                   "(m/s², m/s², rad/s²) (with --design: its norm and approximate direction)")
    p.add_argument("--design", action="store_true", help="compute the acceleration direction "
                   "from the criterion (Table 1) instead of using --acceleration as is")
    p.add_argument("--times", nargs=5, type=float, metavar=("T0", "TSI", "TS", "TSO", "TF"))
    p.add_argument("--samples", type=int, default=1401, metavar="N",
                   help=f"rows of trajectory.csv, in [{SAMPLES_RANGE[0]}, {SAMPLES_RANGE[1]}] "
                   "(default 1401)")
    p.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    p.set_defaults(func=run)
    return p


def _num(v) -> str:
    return f"{v:g}"


def _values(flag, value, mechanism):
    """A pose-like flag's values: as many as the mechanism's coordinates, all finite."""
    names, unit = _spec(flag, mechanism)
    k = len(names)
    given = " ".join(_num(v) for v in value)
    if len(value) != k:
        who = robots.by_cli_name(mechanism).who
        raise UsageError(f"{flag} takes {_WORDS[k]} values {' '.join(names)} ({unit}) for "
                         f"{who}, got {len(value)}: {given}")
    if not all(math.isfinite(v) for v in value):
        raise UsageError(f"{flag} must be {_WORDS[k]} finite numbers ({unit}), got {given}")
    return list(value)


def check(args):
    """Refuse bad or contradictory flags (UsageError naming the flag) before any work.

    Sets ``args._mechanism`` (five-bar or 3rpr) and ``args._preset`` (None for a
    user-defined crossing)."""
    integer("--samples", args.samples, lo=SAMPLES_RANGE[0], hi=SAMPLES_RANGE[1],
            why="rows of trajectory.csv: at least both ends of the trajectory; "
            f"{SAMPLES_RANGE[1]:,} rows are about 200 MB")
    custom = {flag: getattr(args, flag[2:]) for flag, _, _ in CUSTOM}
    custom["--times"] = args.times
    given = [f for f, v in custom.items() if v is not None]
    if args.preset and given:
        raise UsageError(f"give either --preset or a user-defined crossing, not both "
                         f"(--preset {args.preset} with {', '.join(given)})")
    if args.preset:
        own = PRESET_MECHANISM[args.preset]
        if args.mechanism is not None and args.mechanism != own:
            raise UsageError(f"--mechanism {args.mechanism} does not match --preset "
                             f"{args.preset}, which is planned on the {own}; leave --mechanism "
                             "out or choose a preset of that mechanism")
    mech = args.mechanism or (PRESET_MECHANISM[args.preset] if args.preset else "five-bar")
    args._mechanism = mech
    if given:
        args._preset = None
        missing = [f for f, v in custom.items() if v is None]
        if missing:
            raise UsageError(f"a user-defined crossing needs {', '.join(missing)} "
                             f"(given: {', '.join(given)})")
        for flag, _, _ in CUSTOM:
            _values(flag, custom[flag], mech)
        t = args.times
        for name, v in zip(("T0", "TSI", "TS", "TSO", "TF"), t):
            real(f"--times {name}", v, unit="s")
        if not all(a < b for a, b in zip(t, t[1:])):
            raise UsageError("--times must be increasing, T0 < TSI < TS < TSO < TF (s), got "
                             + " ".join(f"{v:g}" for v in t))
        return
    preset = args.preset or DEFAULT_PRESET[mech]
    args._preset = preset
    if args.design:
        raise UsageError(f"--design designs the acceleration of a user-defined crossing "
                         f"(--start ... --times); the preset {preset} is already designed")
    if args.snap and not robots.by_case(preset).snap:
        snappable = [r.case for r in robots.entries() if r.snap]
        why = ("crosses an LPJTS singularity" if robots.by_case(preset).case_alias == "lpjts"
               else "already crosses at the nearest type 2 pose with a designed acceleration")
        raise UsageError(f"--snap moves a type 2 crossing point onto the type 2 locus; the "
                         f"preset {preset} {why} (use --snap with "
                         f"{' or '.join(snappable + ['a user-defined crossing'])})")


def _flags_named(message: str) -> str:
    """A library refusal with its parameter names replaced by the flags that set them."""
    message = re.sub(r"^segment 0: ", "", message)
    for flag, name, _ in CUSTOM:
        message = re.sub(rf"\b{name}=", f"{flag} ", message)
        message = re.sub(rf"\b{name}\b", flag, message)
    return message


@renamed_kwargs(robot="mechanism")
def build(args, mechanism):
    """The reference the flags ask for (after :func:`check`); a crossing the library refuses
    raises UsageError with the library's reason, naming the flags."""
    from pkmcross.reference import TrajectoryError, plan_crossing

    if args.start is not None:
        t0, tsi, ts, tso, tf = args.times
        spec = dict(x_start=args.start, x_end=args.end, x_s=args.cross, xd_s=args.velocity,
                    xdd_s=args.acceleration, t0=t0, t_si=tsi, t_s=ts, t_so=tso, tf=tf)
        try:
            return plan_crossing(mechanism, [spec], snap=args.snap, design=args.design or args.snap)
        except TrajectoryError as e:
            raise UsageError("the crossing given by --start --end --cross --velocity "
                             f"--acceleration --times cannot be planned: "
                             f"{_flags_named(str(e))}") from None
    entry = robots.by_case(args._preset)
    if not isinstance(mechanism, entry.mechanism_class):     # the preset's own robot (the dyad)
        mechanism = entry.build()
    return entry.preset(mechanism, snap=args.snap)


def columns(traj, t, kind) -> dict:
    """The samples of trajectory.csv, columns named after the mechanism's coordinates and
    actuated joints (x_<coordinate>, x_dot_…, x_ddot_…, qa_<joint>, qa_dot_…, qa_ddot_…)."""
    m = traj.mechanism
    x, v, a = traj.cartesian(t)
    q, qd, qdd = traj.joint(t)
    cols = {"t": t}
    for nm, arr in (("x", x), ("x_dot", v), ("x_ddot", a)):
        for j, c in enumerate(m.coordinate_names):
            cols[f"{nm}_{c}"] = arr[:, j]
    for nm, arr in (("qa", q), ("qa_dot", qd), ("qa_ddot", qdd)):
        for j, c in enumerate(m.joint_names):
            cols[f"{nm}_{c}"] = arr[:, j]
    cols["assembly_mode" if kind == "type2" else "dyad_elbow_mode"] = traj.planned_mode(t)
    return cols


def run(args) -> int:
    check(args)
    rd = run_directory(args, FILES)
    from pkmcross.model.workspace import workspace_map
    from pkmcross.viz import plotting

    rpr = robots.by_cli_name(args._mechanism).has_orientation
    robot = preset_robot(args._mechanism)
    traj = build(args, robot)          # refuses before any file is written
    kind = getattr(traj, "kind", "type2")
    with rd.open():
        rd.stage("writing")
        if kind == "lpjts":
            wmap = workspace_map(traj.mechanism.five_bar, traj.working_mode, points={}, n=300)
            mech = traj.mechanism
        elif rpr:      # the slice at the (first) crossing's orientation
            wmap = workspace_map(robot, points={}, n=300, phi=float(traj.crossings[0].point[2]))
            mech = robot
        else:
            pts = {"A": traj.segments[0].x_start, "B": traj.segments[0].x_end}
            for i, s in enumerate(traj.segments):
                if not any(np.allclose(s.x_s, p, atol=1e-6) for p in pts.values()):
                    pts["S" if "S" not in pts else f"S{i+1}"] = s.x_s
            wmap = workspace_map(robot, traj.working_mode, points=pts, n=300)
            mech = robot
        t = np.linspace(traj.t_start, traj.t_end, args.samples)
        cols = columns(traj, t, kind)
        data = trajectory_json(traj)
        with rd.file("trajectory.png") as tmp:
            plotting.trajectory_path_figure(traj, wmap, mech, tmp)
        with rd.file("trajectory_time.png") as tmp:
            plotting.trajectory_time_figure(traj, tmp)
        rd.write_csv("trajectory.csv", cols)
        rd.write_json("trajectory.json", data)
        rd.finish()
    out = rd.path
    print(f"wrote {out}/trajectory.png, trajectory_time.png, trajectory.csv, trajectory.json")
    units = list(traj.mechanism.coordinate_units)
    for c in traj.crossings:
        pose = ", ".join(f"{v:+.5f}" for v in c.point)
        print(f"  crossing at t = {c.t_s:.4f} s, x = ({pose}) ({', '.join(units)}), "
              f"mode {c.assembly_mode_before:+d} -> {c.assembly_mode_after:+d}, criterion residual "
              f"{c.criterion_residual:.2e} ({np.degrees(np.arcsin(min(1, c.criterion_residual))):.3f} deg)")
    return 0
