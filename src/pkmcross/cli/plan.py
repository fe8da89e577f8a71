"""``pkmcross plan``: plan a crossing automatically from two poses, check it, write it.

Thin: parse → check every flag → :func:`pkmcross.planning.planner.plan_crossing_search`
(with a closed-loop check of each chosen leg on the controller's own model, unless
``--no-verify``) → the files of ``pkmcross trajectory`` plus ``candidates.png`` and
``candidates.json``.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross import robots
from pkmcross.cli.common import (OUT_HELP, UsageError, add_model_option, integer, model_from_file,
                                 preset_robot, real, run_directory)
from pkmcross.core.deprecation import renamed_kwargs

MECHANISMS = robots.cli_names()
OBJECTIVES = {"peak-torque": "peak_torque", "duration": "duration"}
FILES = ("trajectory.png", "trajectory_time.png", "trajectory.csv", "trajectory.json",
         "candidates.png", "candidates.json")
SAMPLES_RANGE = (2, 1_000_000)
#: per mechanism (its registry entry): pose values and units, the controller thresholds
#: ε = ε_s the plan is made for, and the lost-friction bound (see the planner's module
#: docstring, item 4)
_MECH = {r.cli_name: dict(names=r.pose_names, units=r.pose_units, eps=r.eps,
                          lost=r.lost_friction, who=r.who, unit=r.effort_unit,
                          slice=r.has_orientation) for r in robots.entries() if r.cli_name}
#: marker per refusal category in candidates.png
_REFUSED_STYLE = {"workspace": ("s", "leaves the workspace"),
                  "type 1": ("v", "meets a type 1 singularity"),
                  "mode change": ("D", "changes mode other than once on the arc"),
                  "timing": ("<", "times out of order"),
                  "model": ("h", "model fails"),
                  "friction": ("p", "friction lost in the projection too long"),
                  "plan_crossing": ("X", "refused by plan_crossing"),
                  "closed loop": ("*", "failed the closed-loop check")}


def add_parser(sub):
    p = sub.add_parser(
        "plan", help="plan a singularity crossing automatically from two poses",
        description="Plans a reference from --start to --end (and back with --round-trip) on "
        "the LS2N five-bar or (--mechanism 3rpr) the IPC 3-RPR: decides from the assembly "
        "modes whether each leg crosses the type 2 locus, chooses the crossing pose, the "
        "velocity (along the locus normal), the criterion-respecting acceleration and the "
        "times minimising the peak torque the degeneracy-free inverse dynamic model predicts "
        "within --duration (--objective peak-torque) or the duration under --torque-limit "
        "(--objective duration), checks it like `pkmcross trajectory` and, unless "
        "--no-verify, tracks each chosen leg in closed loop on the controller's own model "
        "(KKT plant). Writes to DIR: trajectory.png, trajectory_time.png, trajectory.csv, "
        "trajectory.json (as `pkmcross trajectory`; trajectory.json also holds the plan's "
        "summary under config.planner), candidates.png (the type 2 locus with every crossing "
        "candidate considered, coloured by its objective, the chosen ones marked, refused ones "
        "marked by reason) and candidates.json (every candidate), and manifest.json. Every "
        "flag is checked and the plan made before anything is written; a plan that cannot be "
        "made is refused with the reason (for limits: the smallest torque limit or duration "
        "that would work). Five-bar poses: X Y (m); 3-RPR: X Y PHI (m, m, rad).")
    p.add_argument("--start", nargs="+", type=float, metavar="V", required=True,
                   help="start pose: X Y (five-bar, m) or X Y PHI (3-RPR: m, m, rad)")
    p.add_argument("--end", nargs="+", type=float, metavar="V", required=True,
                   help="end pose, as --start")
    p.add_argument("--mechanism", choices=MECHANISMS, default="five-bar",
                   help="five-bar (LS2N five-bar; default) or 3rpr (IPC 3-RPR)")
    p.add_argument("--objective", choices=tuple(OBJECTIVES), default="peak-torque",
                   help="peak-torque (default: minimise the predicted peak torque within "
                   "--duration) or duration (minimise the duration under --torque-limit)")
    p.add_argument("--torque-limit", type=float, metavar="NM", default=None,
                   help="actuator limit, N·m (N for the 3-RPR's prismatic joints); the plan "
                   "keeps the predicted peak within 95 %% of it (required by --objective "
                   "duration)")
    p.add_argument("--duration", type=float, metavar="S", default=None,
                   help="bound on the total duration, s (default with peak-torque: 0.7 s per "
                   "leg, Table 2's pace; none with duration)")
    p.add_argument("--round-trip", action="store_true",
                   help="plan --start -> --end -> --start (two crossings when the modes differ)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="seed of the candidate sampling and search (default 0)")
    p.add_argument("--no-verify", action="store_true",
                   help="skip the closed-loop check of the chosen legs")
    p.add_argument("--samples", type=int, default=1401, metavar="N",
                   help=f"rows of trajectory.csv, in [{SAMPLES_RANGE[0]}, {SAMPLES_RANGE[1]}] "
                   "(default 1401)")
    p.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    add_model_option(p)
    p.set_defaults(func=run)
    return p


def _pose(flag, value, mechanism):
    spec = _MECH[mechanism]
    k = len(spec["names"])
    given = " ".join(f"{v:g}" for v in value)
    if len(value) != k:
        who = spec["who"]
        raise UsageError(f"{flag} takes {'two' if k == 2 else 'three'} values "
                         f"{' '.join(spec['names'])} ({spec['units']}) for {who}, got "
                         f"{len(value)}: {given}")
    if not all(math.isfinite(v) for v in value):
        raise UsageError(f"{flag} must be finite numbers ({spec['units']}), got {given}")
    return list(value)


def check(args):
    """Refuse bad or contradictory flags (UsageError naming the flag) before any work."""
    integer("--samples", args.samples, lo=SAMPLES_RANGE[0], hi=SAMPLES_RANGE[1],
            why="rows of trajectory.csv")
    integer("--seed", args.seed)
    _pose("--start", args.start, args.mechanism)
    _pose("--end", args.end, args.mechanism)
    unit = _MECH[args.mechanism]["unit"]
    real("--torque-limit", args.torque_limit, lo=0.0, lo_open=True, unit=unit)
    real("--duration", args.duration, lo=0.0, lo_open=True, unit="s")
    if args.objective == "duration" and args.torque_limit is None:
        raise UsageError("--objective duration minimises the duration under a torque limit: "
                         "give --torque-limit NM")
    if args.model is not None:           # the model file is refused before any work
        model_from_file(args, preset_robot(args.mechanism),
                        (robots.by_cli_name(args.mechanism).name,))
    if all(abs(a - b) < 1e-12 for a, b in zip(args.start, args.end)):
        raise UsageError(f"--start and --end are the same pose ({' '.join(f'{v:g}' for v in args.start)}): "
                         "there is nothing to plan")


@renamed_kwargs(mech="mechanism")
def closed_loop_verifier(mechanism, *, eps=0.1, eps_s=None, kp=900.0, kd=60.0, torque_limit=None,
                         rate_hz=1000.0, settle_s=0.2, plant_mechanism=None):
    """A ``verify`` for :func:`~pkmcross.planning.planner.plan_crossing_search`: track the
    leg with :class:`~pkmcross.control.SingularityCTC` (kp, kd, ε, ε_s) on the KKT plant of
    the controller's own model (:func:`~pkmcross.plants.kkt_plant`: KKTFiveBar for a
    five-bar with massless distal links, else KKTPlant) at ``rate_hz``, ``settle_s`` past the leg's end.
    The leg passes when the run ends ``ok``, every planned crossing succeeds and the peak
    |τ| stays within ``torque_limit`` (when given). ``plant_mechanism``: the plant's own
    parameters when they differ from the controller's (``--model``). Returns (ok, peak,
    detail)."""
    from pkmcross.control import SingularityCTC
    from pkmcross.plants import kkt_plant
    from pkmcross.simulation import simulate

    plant = kkt_plant(mechanism if plant_mechanism is None else plant_mechanism)
    eps_s = eps if eps_s is None else eps_s

    def verify(ref):
        res = simulate(plant, SingularityCTC(mechanism, ref, kp, kd, eps=eps, eps_s=eps_s), ref,
                       rate_hz=rate_hz, t_end=ref.t_end + settle_s)
        m = res.metrics
        peak = float(np.max(m["peak_abs_effort"]))
        crossed = m["all_crossings_succeeded"] if ref.crossings else True
        within = torque_limit is None or peak <= torque_limit
        ok = res.status == "ok" and crossed and within
        why = ("" if ok else
               f"closed loop: status {res.status}" if res.status != "ok" else
               "closed loop: the plant did not cross as planned" if not crossed else
               f"closed loop: peak |τ| {peak:.4g} above the limit {torque_limit:g}")
        return ok, peak, why or f"closed loop: peak |τ| {peak:.4g}"

    return verify


def slow_note(mechanism):
    """What to say before planning on a robot without compiled kernels (a declaration not
    among :data:`pkmcross.model.robots.declared.ALL`: its models are solved numerically and
    its closed-loop checks run on the numpy path), else None."""
    from pkmcross.model import mechanism_nb
    if mechanism_nb.spec(mechanism) is not None:
        return None
    return (f"note: the {robots.for_mechanism(mechanism).label} has no compiled kernels yet: its "
            "plan is searched on the numpy path and takes minutes (a round trip: about 8 "
            "minutes here); Ctrl-C stops it")


def plan(args):
    """The :class:`~pkmcross.planning.planner.PlanResult` the flags ask for (after
    :func:`check`); a plan the library refuses raises UsageError with its reason."""
    import sys

    from pkmcross.planning.planner import plan_crossing_search
    from pkmcross.reference import TrajectoryError

    spec = _MECH[args.mechanism]
    plant_robot = preset_robot(args.mechanism)
    # the controller's model (--model: identified parameters); the plant keeps its own
    robot = model_from_file(args, plant_robot, (robots.by_cli_name(args.mechanism).name,))
    note = slow_note(robot)
    if note:
        print(note, file=sys.stderr)
    verify = None if args.no_verify else closed_loop_verifier(
        robot, eps=spec["eps"], torque_limit=args.torque_limit, plant_mechanism=plant_robot)
    try:
        return plan_crossing_search(robot, args.start, args.end, torque_limit=args.torque_limit,
                                    duration=args.duration, objective=OBJECTIVES[args.objective],
                                    seed=args.seed, round_trip=args.round_trip, eps=spec["eps"],
                                    max_lost_friction=spec["lost"], verify=verify)
    except TrajectoryError as e:
        raise UsageError(f"no plan from --start to --end: {e}") from None


# ------------------------------------------------------------------ candidates figure

def candidates_figure(result, wmap, path, title=None):
    """The type 2 locus over the workspace with every crossing candidate: usable ones
    coloured by their objective (predicted peak |τ| at the leg's share of the duration, or
    the shortest duration under the torque limit), the chosen one per leg ringed, refused
    ones marked by reason; one panel per crossing leg. For the 3-RPR: positions of B1
    projected on (x, y) over the slice at the first crossing's φ."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.patches  # noqa: F401
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    from pkmcross.viz import plotting

    MM = 1e3
    traj = result.reference
    legs = [j for j, c in enumerate(result.crossing_legs) if c]
    if not legs:
        legs = [0]
    rpr = traj.mechanism.n_dof == 3
    unit = result.summary()["effort_unit"]
    what = (f"predicted peak |τ| (+ learned excess) [{unit}]" if result.objective == "peak_torque"
            else "shortest duration under the limit [s]")
    ok_vals = [c.objective + (c.excess if result.objective == "peak_torque" else 0.0)
               for c in result.candidates
               if c.status == "ok" and np.isfinite(c.objective) and c.crossing]
    vmin, vmax = (min(ok_vals), max(ok_vals)) if ok_vals else (0.0, 1.0)
    if vmax <= vmin:
        vmax = vmin + 1e-9
    # a log colour scale when the values span more than a decade
    norm = (matplotlib.colors.LogNorm(vmin, vmax) if vmin > 0 and vmax / vmin > 10
            else matplotlib.colors.Normalize(vmin, vmax))
    nleg = len(legs)
    width = 6.2 * nleg + 1.8
    fig = plt.figure(figsize=(width, 8.0))
    gs = fig.add_gridspec(1, nleg + 1, width_ratios=[1] * nleg + [0.05], left=0.85 / width,
                          right=1 - 1.0 / width, top=0.86, bottom=0.2, wspace=0.28)
    axes = np.array([[fig.add_subplot(gs[0, i]) for i in range(nleg)]])
    cax = fig.add_subplot(gs[0, nleg])
    sc = None
    for ax, j in zip(axes[0], legs):
        plotting.draw_workspace(ax, wmap, label_points=False, legend=False)
        cands = [c for c in result.candidates if c.leg == j and c.crossing]
        good = [c for c in cands if c.status == "ok" and np.isfinite(c.objective)]
        infeasible = [c for c in cands if c.status == "ok" and not np.isfinite(c.objective)]
        refused = [c for c in cands if c.status != "ok"]
        seg = traj.segments[j]
        t = np.linspace(seg.t0, seg.tf, 400)
        x = traj.cartesian(t)[0]
        ax.plot(x[:, 0] * MM, x[:, 1] * MM, color="k", lw=1.4, label="chosen path", zorder=3)
        if good:
            order = np.argsort([-c.objective for c in good])      # best drawn last, on top
            P = np.array([good[i].x_s for i in order])
            V = np.array([good[i].objective + (good[i].excess if result.objective ==
                                               "peak_torque" else 0.0) for i in order])
            sizes = np.array([36 if good[i].stage == "seed" else 14 for i in order])
            sc = ax.scatter(P[:, 0] * MM, P[:, 1] * MM, c=V, cmap="viridis_r", norm=norm,
                            s=sizes, edgecolors="k", linewidths=0.4, zorder=4)
        learned = [c for c in good if c.excess > 0]
        if learned:
            P = np.array([c.x_s for c in learned])
            ax.scatter(P[:, 0] * MM, P[:, 1] * MM, s=60, facecolors="none", edgecolors="darkorange",
                       linewidths=0.9, zorder=5)
        if infeasible:
            P = np.array([c.x_s for c in infeasible])
            ax.scatter(P[:, 0] * MM, P[:, 1] * MM, s=18, facecolors="none", edgecolors="0.3",
                       linewidths=0.8, zorder=4)
        for reason in dict.fromkeys(c.status for c in refused):
            P = np.array([c.x_s for c in refused if c.status == reason])
            ax.scatter(P[:, 0] * MM, P[:, 1] * MM, marker=_REFUSED_STYLE.get(reason, ("x",))[0],
                       s=30, color="0.35", alpha=0.8, zorder=4, linewidths=0.6)
        for c in cands:
            if c.chosen:
                ax.scatter([c.x_s[0] * MM], [c.x_s[1] * MM], s=260, facecolors="none",
                           edgecolors="crimson", linewidths=2.4, zorder=6)
                d = c.direction[:2] / max(np.linalg.norm(c.direction[:2]), 1e-12) * 12
                ax.annotate("", xy=(c.x_s[0] * MM + d[0], c.x_s[1] * MM + d[1]),
                            xytext=(c.x_s[0] * MM, c.x_s[1] * MM), zorder=7,
                            arrowprops=dict(arrowstyle="-|>", color="crimson", lw=1.8))
        p0, p1 = result.poses[j], result.poses[j + 1]
        for p, name, mk in ((p0, "start", "o"), (p1, "end", "s")):
            ax.plot(p[0] * MM, p[1] * MM, mk, color="white", mec="k", ms=9, zorder=7)
            ax.annotate(name, (p[0] * MM, p[1] * MM), textcoords="offset points", xytext=(7, 6),
                        fontsize=9, zorder=8,
                        bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.6", alpha=0.9))
        # the main view: the usable candidates; an inset: the whole leg over the workspace
        focus = ([c.x_s[:2] for c in good + infeasible] or [c.x_s[:2] for c in cands]
                 or list(x[:, :2]))
        pts = np.asarray(focus) * MM
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        span = max(0.5 * max(hi - lo) * 1.25, 12.0)
        mid = 0.5 * (lo + hi)
        ax.set_xlim(mid[0] - span, mid[0] + span)
        ax.set_ylim(mid[1] - span, mid[1] + span)
        # the inset goes in the corner of the view with the fewest drawn points
        drawn = np.vstack([x[:, :2] * MM, np.asarray(focus) * MM])
        u = (drawn - (mid - span)) / (2 * span)
        corners = [(0.0, 0.0), (0.64, 0.0), (0.0, 0.64), (0.64, 0.64)]
        busy = [np.count_nonzero((u[:, 0] >= cx) & (u[:, 0] <= cx + 0.36) & (u[:, 1] >= cy)
                                 & (u[:, 1] <= cy + 0.36)) for cx, cy in corners]
        cx, cy = corners[int(np.argmin(busy))]
        ins = ax.inset_axes([cx, cy, 0.36, 0.36])
        plotting.draw_workspace(ins, wmap, label_points=False, legend=False)
        ins.plot(x[:, 0] * MM, x[:, 1] * MM, color="k", lw=1.0)
        okp = np.array([c.x_s[:2] for c in cands if c.status == "ok"]).reshape(-1, 2) * MM
        ins.plot(okp[:, 0], okp[:, 1], ".", color="0.2", ms=2)
        for reason in dict.fromkeys(c.status for c in refused):
            P = np.array([c.x_s for c in refused if c.status == reason])
            ins.scatter(P[:, 0] * MM, P[:, 1] * MM, marker=_REFUSED_STYLE.get(reason, ("x",))[0],
                        s=9, color="0.25", zorder=4, linewidths=0.4)
        for p, mk in ((p0, "o"), (p1, "s")):
            ins.plot(p[0] * MM, p[1] * MM, mk, color="white", mec="k", ms=4)
        ins.add_patch(matplotlib.patches.Rectangle((mid[0] - span, mid[1] - span), 2 * span,
                                                   2 * span, fill=False, ec="crimson", lw=1.0))
        ins.set_xticks([])
        ins.set_yticks([])
        ins.set_xlabel("")
        ins.set_ylabel("")
        ins.text(0.5, 0.02, "whole leg; refused marked", transform=ins.transAxes, ha="center",
                 va="bottom", fontsize=6.5, bbox=dict(boxstyle="round,pad=0.15", fc="white",
                                                       ec="none", alpha=0.8))
        chosen = next((c for c in cands if c.chosen), None)
        sub = (f"leg {j}: {len(cands)} candidates, {len(good)} usable; chosen: "
               f"{chosen.peak_torque:.3g} {unit}, {chosen.duration_s:.3g} s, "
               f"{chosen.speed:.2f} m/s" if chosen else
               f"leg {j}: start and end in one assembly mode — no crossing needed, the "
               "straight quintic path")
        ax.set_title(sub, fontsize=9.5)
        if rpr:
            ax.set_xlabel("x of B1 [mm]  (candidates at their own φ; slice at the chosen φ)")
    handles = [Line2D([], [], color="crimson", lw=2, label="type 2 locus"),
               Line2D([], [], color="k", lw=1.4, label="chosen path"),
               Line2D([], [], marker="o", ls="", mfc="none", mec="crimson", mew=2.4, ms=13,
                      label="chosen crossing (arrow: velocity)"),
               ]
    cands_all = [c for c in result.candidates if c.crossing]
    if any(c.status == "ok" and c.excess > 0 for c in cands_all):
        handles.append(Line2D([], [], marker="o", ls="", mfc="none", mec="darkorange", mew=1.3,
                              ms=9, label="closed loop needed more torque than predicted\n"
                              "(the excess is added to its objective)"))
    if any(c.status == "ok" and not np.isfinite(c.objective) for c in cands_all):
        handles.append(Line2D([], [], marker="o", ls="", mfc="none", mec="0.3", ms=6,
                              label="usable, but no time scale meets the limits"))
    for reason in dict.fromkeys(c.status for c in result.candidates if c.status != "ok"):
        mk, text = _REFUSED_STYLE.get(reason, ("x", reason))
        handles.append(Line2D([], [], marker=mk, ls="", color="0.35", ms=7,
                              label=f"refused: {text}"))
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=8.5, framealpha=0.9)
    if sc is not None:
        cb = fig.colorbar(sc, cax=cax)
        cb.set_label(what + "\n(large dots: first pass, small: refinement)", fontsize=9)
    else:
        cax.axis("off")
    mech = robots.for_mechanism(traj.mechanism).title
    fig.suptitle(title or f"Candidate crossings on the {mech}, objective "
                 f"{result.objective.replace('_', ' ')}, seed {result.seed}\nplan: predicted peak "
                 f"|τ| {result.peak_torque:.3g} {unit}, {result.duration_s:.3g} s in total",
                 fontsize=11)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------ command

def run(args) -> int:
    check(args)
    rd = run_directory(args, FILES)
    from pkmcross.cli.trajectory import columns, trajectory_json
    from pkmcross.model.workspace import workspace_map
    from pkmcross.viz import plotting

    result = plan(args)                  # refuses before any file is written
    traj = result.reference
    robot = traj.mechanism
    with rd.open():
        rd.stage("writing")
        if _MECH[args.mechanism]["slice"]:
            phi = float(traj.crossings[0].point[2]) if traj.crossings else float(args.start[2])
            wmap = workspace_map(robot, points={}, n=300, phi=phi)
        else:
            pts = {"A": np.asarray(args.start, float), "B": np.asarray(args.end, float)}
            for i, v in enumerate(result.settings.get("via_poses", [])):
                pts[f"V{i + 1}"] = np.asarray(v, float)
            for i, c in enumerate(traj.crossings):
                pts["S" if i == 0 else f"S{i + 1}"] = c.point
            wmap = workspace_map(robot, traj.working_mode, points=pts, n=300)
        t = np.linspace(traj.t_start, traj.t_end, args.samples)
        cols = columns(traj, t, "type2")          # joints continuous in time (unwrapped)
        data = trajectory_json(traj)
        with rd.file("trajectory.png") as tmp:
            plotting.trajectory_path_figure(traj, wmap, robot, tmp)
        with rd.file("trajectory_time.png") as tmp:
            plotting.trajectory_time_figure(traj, tmp)
        with rd.file("candidates.png") as tmp:
            candidates_figure(result, wmap, tmp)
        rd.write_csv("trajectory.csv", cols)
        rd.write_json("trajectory.json", data)
        rd.write_json("candidates.json", {"summary": result.summary(),
                                          "candidates": [c.to_json() for c in result.candidates]})
        rd.finish()
    s = result.summary()
    print(f"wrote {rd.path}/trajectory.png, trajectory_time.png, trajectory.csv, trajectory.json, "
          "candidates.png, candidates.json")
    units = list(robot.coordinate_units)
    for c in traj.crossings:
        pose = ", ".join(f"{v:+.5f}" for v in c.point)
        print(f"  crossing at t = {c.t_s:.4f} s, x = ({pose}) ({', '.join(units)}), mode "
              f"{c.assembly_mode_before:+d} -> {c.assembly_mode_after:+d}")
    if not traj.crossings:
        print("  start and end are in the same assembly mode: no crossing needed")
    loops = s.get("closed_loop")
    cl = ("" if not loops else
          f", closed-loop peak {max(l['peak_torque'] for l in loops):.4g} {s['effort_unit']}")
    print(f"  predicted peak |τ| {s['predicted_peak_torque_max']:.4g} {s['effort_unit']}{cl}, "
          f"duration {s['duration_s']:.4g} s, {s['candidates_evaluated']} candidates, planned in "
          f"{s['planning_time_s']:.2f} s")
    return 0
