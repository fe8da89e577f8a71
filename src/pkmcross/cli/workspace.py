"""``pkmcross workspace``: the workspace map of a mechanism, aspects and singular curves —
the LS2N five-bar, or a constant-orientation slice of the IPC 3-RPR."""

from __future__ import annotations

import math

import numpy as np

from pkmcross import robots
from pkmcross.cli.common import OUT_HELP, UsageError, integer, preset_robot, real, run_directory

#: grid points per axis: below 10 the curves cannot be traced, above 2000 the map holds
#: 4 million points (memory, and minutes of contouring)
GRID_RANGE = (10, 2000)
FILES = ("workspace.png", "workspace.json")
MECHANISMS = robots.cli_names()
#: default orientation of each sliced robot's slice, rad (the 3-RPR's: its preset's crossing)
DEFAULT_PHI = {r.cli_name: r.slice_phi for r in robots.entries()
               if r.cli_name and r.has_orientation}


def add_parser(sub):
    w = sub.add_parser("workspace", help="map the workspace, aspects and singularity curves",
                       description="Writes DIR/workspace.png, DIR/workspace.json (the same "
                       "data, SI units) and DIR/manifest.json (files written, command line, "
                       "complete flag). --mechanism five-bar (default): the LS2N five-bar's "
                       "reachable workspace of the working mode, type 1 and type 2 curves, the "
                       "two aspects shaded, A, B, S marked. --mechanism 3rpr: the IPC 3-RPR's "
                       "workspace slice at platform orientation --phi: positions of B1 with "
                       "every leg within its stroke, the two aspects (sign of det A), the type 2 "
                       "curves of the slice, the stroke-limit curves (ρ_i = ρ_min, ρ_i = ρ_max: "
                       "its type 1 boundary) and the base joints.")
    w.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    w.add_argument("--mechanism", default="five-bar", choices=MECHANISMS,
                   help="five-bar: the LS2N five-bar (default); 3rpr: the IPC 3-RPR, a slice "
                   "at one platform orientation (--phi)")
    w.add_argument("--phi", type=float, default=None, metavar="RAD",
                   help="with --mechanism 3rpr: platform orientation of the slice, in "
                   "RADIANS (not degrees), in [-π, π] (default "
                   + ", ".join(f"{v:g} for {k}" for k, v in DEFAULT_PHI.items())
                   + ", the crossing of its preset)")
    w.add_argument("--grid", type=int, default=400, metavar="N",
                   help=f"grid points per axis, in [{GRID_RANGE[0]}, {GRID_RANGE[1]}] "
                   "(default 400)")
    w.set_defaults(func=run)
    return w


def check(args):
    """Refuse bad flags (UsageError naming the flag) before any work."""
    integer("--grid", args.grid, lo=GRID_RANGE[0], hi=GRID_RANGE[1],
            why="grid points per axis: below 10 no curve can be traced, above 2000 the map "
            "holds 4 million points")
    args._mechanism = args.mechanism
    entry = robots.by_cli_name(args.mechanism)
    if not entry.has_orientation:
        if args.phi is not None:
            raise UsageError(f"--phi is the platform orientation of a 3-RPR slice; use it with "
                             f"--mechanism 3rpr (the {args.mechanism} has no platform "
                             f"orientation), got --phi {args.phi:g}")
        # the five-bar's run records the options it always had (manifest unchanged)
        del args.mechanism, args.phi
        args._phi = None
        return
    if args.phi is None:
        args.phi = entry.slice_phi
    args._phi = args.phi
    real("--phi", args.phi, lo=-math.pi, hi=math.pi, unit="rad",
         why="the slice's platform orientation in radians, not degrees")
    robot = entry.build()
    if hasattr(robot, "workspace_slice"):
        _, _, S = robot.workspace_slice(args.phi, 200)
        reachable = np.any(np.isfinite(S))
        how = "every leg within its stroke"
    else:                       # any other oriented robot: a coarse map of its interface
        from pkmcross.model.workspace import workspace_map
        reachable = np.any(workspace_map(robot, n=40, phi=args.phi).aspect != 0)
        how = f"in its working mode {tuple(robot.working_mode_default)}"
    if not reachable:
        raise UsageError(f"--phi {args.phi:g} rad: no position of the {entry.label} is reachable at "
                         f"this orientation ({how}); choose another --phi")


def run(args) -> int:
    check(args)
    rd = run_directory(args, FILES)
    from pkmcross.model.workspace import workspace_map
    from pkmcross.viz import plotting

    entry = robots.by_cli_name(args._mechanism)
    rpr = entry.has_orientation
    robot = preset_robot(args._mechanism)
    with rd.open():
        rd.stage("computing")
        wmap = (workspace_map(robot, n=args.grid, phi=args._phi) if rpr
                else workspace_map(robot, n=args.grid))
        rd.stage("writing")
        with rd.file("workspace.png") as tmp:
            plotting.workspace_figure(wmap, robot, tmp)
        data = wmap.to_json()
        data["robot"] = entry.describe(robot)
        data["grid"] = args.grid
        if rpr:             # what the map's (x, y) is, in the registry's words
            data["slice"]["coordinates"] = (f"position (x, y) of {entry.pose_point} at "
                                            "platform orientation phi")
        rd.write_json("workspace.json", data)
        rd.finish()
    out = rd.path
    print(f"wrote {out / 'workspace.png'} and {out / 'workspace.json'}")
    if rpr:
        a = data["aspect_area_m2"]
        print(f"  slice at phi = {args._phi:g} rad ({np.degrees(args._phi):.2f} deg): reachable "
              f"area {data['reachable_area_m2'] * 1e4:.1f} cm^2 (det A > 0: {a['+1'] * 1e4:.1f}, "
              f"det A < 0: {a['-1'] * 1e4:.1f}), {len(wmap.type2)} type 2 curve(s), "
              + (f"{len(wmap.type1)} stroke-limit arc(s)" if wmap.type1_labels else
                 "no type 1 curve traced (the shading's edge is the workspace boundary)"))
    for k, p in wmap.points.items():
        print(f"  {k}: x = ({p['x'][0]:+.3f}, {p['x'][1]:+.3f}) m, "
              f"qa = ({np.degrees(p['qa'][0]):.2f}, {np.degrees(p['qa'][1]):.2f}) deg, "
              f"assembly mode {p['assembly_mode']:+d}")
    return 0
