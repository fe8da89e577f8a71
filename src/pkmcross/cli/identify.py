"""``pkmcross identify``: the dynamic parameters of a robot from its recorded motion
(IDIM-LS, :mod:`pkmcross.identification`), written as a model file every command accepts."""

from __future__ import annotations

import math

import numpy as np

from pkmcross import robots
from pkmcross.cli.common import OUT_HELP, UsageError, integer, real, run_directory

FILES = ("identified.json", "torques.png", "residuals.png", "parameters.png")
ROBOTS = robots.names()


def add_parser(sub):
    p = sub.add_parser(
        "identify", help="identify the dynamic parameters from a recorded motion",
        description="Reads DATA.csv (header t,qa1,…,qan,tau1,…,taun, optional qad1,…; SI "
        "units; one row per sample at a constant rate; the robot in one assembly mode) and "
        "identifies the robot's base dynamic parameters by IDIM-LS: zero-phase low-pass of "
        "the positions, differentiation of the filtered positions, decimation, rejection of "
        "samples near singularities and of slow joints, weighted least squares with "
        "Gautier's standard deviations, physical-consistency check. Writes DIR/identified.json "
        "(a model file for --model), DIR/torques.png, DIR/residuals.png, DIR/parameters.png "
        "and DIR/manifest.json.")
    p.add_argument("data", metavar="DATA.csv", help="the recording")
    p.add_argument("--robot", required=True, choices=ROBOTS, help="the robot recorded")
    p.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    p.add_argument("--parameters", default=None, metavar="LIST",
                   help="comma-separated dynamic parameters to identify (default: the "
                   "declaration's base set); the others keep the robot's default values")
    p.add_argument("--exclude-near-singular", type=float, default=0.05, metavar="EPS",
                   help="reject samples with 1/κ(A) or 1/κ(J_d) below EPS, in [0, 1) "
                   "(default 0.05)")
    p.add_argument("--initial-pose", default=None, metavar="X,Y[,PHI]",
                   help="the platform near its pose at the start of the recording (m, rad): "
                   "picks the DGM branch when the assembly mode has several (the 3-RPR); "
                   "default: each branch is followed and the one the torques fit best kept")
    p.add_argument("--assembly-mode", type=int, default=1, choices=(-1, 1),
                   help="the recording's assembly mode (sign of det A; default +1)")
    p.add_argument("--cutoff", type=float, default=20.0, metavar="HZ",
                   help="low-pass cut-off of the positions, Hz (default 20)")
    p.add_argument("--min-speed", type=float, default=None, metavar="V",
                   help="reject a joint's equations where it moves slower than V (rad/s or "
                   "m/s; default 0.05 rad/s for a revolute joint, 0.05 m/s for a prismatic "
                   "one): the sign of its Coulomb friction is ambiguous there")
    p.add_argument("--torque-sampled", action="store_true",
                   help="the torques are sampled at their row's time (a current sensor); "
                   "default: each row's torque is held until the next row (a drive's command)")
    p.add_argument("--max-condition", type=float, default=1000.0, metavar="K",
                   help="refuse an excitation whose (column-normalised) regressor has a "
                   "condition number above K (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random states of the "
                   "base-parameter QR (default 0)")
    p.set_defaults(func=run)
    return p


def check(args):
    """Refuse bad flags (UsageError naming the flag) before any work or file."""
    real("--exclude-near-singular", args.exclude_near_singular, lo=0.0, hi=1.0, hi_open=True,
         why="a bound on 1/κ")
    real("--cutoff", args.cutoff, lo=0.0, lo_open=True, unit="Hz")
    real("--min-speed", args.min_speed, lo=0.0)
    real("--max-condition", args.max_condition, lo=1.0)
    integer("--seed", args.seed, lo=0)
    entry = robots.get(args.robot)
    mech = entry.build()
    args.initial_pose_values = None
    if args.initial_pose is not None:
        try:
            vals = [float(v) for v in args.initial_pose.split(",")]
        except ValueError:
            vals = []
        if len(vals) != mech.n_dof or not all(math.isfinite(v) for v in vals):
            raise UsageError(f"--initial-pose {args.initial_pose!r}: expected {mech.n_dof} "
                             f"finite comma-separated numbers ({', '.join(mech.coordinate_names)}"
                             f"; m, rad)")
        args.initial_pose_values = vals
    return entry, mech, parameter_list(args.parameters, mech, args.robot)


def parameter_list(text, mechanism, robot_name):
    """The names of ``--parameters`` (comma-separated), None when not given; a name that is
    not a dynamic parameter of ``mechanism`` (robot ``robot_name``) is refused (UsageError
    naming it)."""
    if text is None:
        return None
    from pkmcross.identification.params import declaration_of
    decl = declaration_of(mechanism)
    names = [s.strip() for s in text.split(",") if s.strip()]
    dyn = [q.name for q in decl.parameters if q.kind == "dynamic"]
    bad = [k for k in names if k not in dyn]
    if not names or bad:
        raise UsageError(f"--parameters {text!r}: {bad or 'empty'} not dynamic "
                         f"parameters of {robot_name}; expected some of {dyn}")
    return names


def read_recording(path, n_dof):
    """The Recording of ``path`` (UsageError naming DATA.csv when it cannot be read)."""
    from pathlib import Path

    from pkmcross.identification.recording import parse_recording
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise UsageError(f"DATA.csv {path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise UsageError(f"DATA.csv {path} cannot be read: {e}") from None
    return parse_recording(text, n_dof, source=str(path))


def run(args) -> int:
    entry, mech, names = check(args)
    rec = read_recording(args.data, mech.n_dof)      # refused before any file
    rd = run_directory(args, FILES)
    from pkmcross.identification.estimate import identify
    with rd.open():
        rd.stage("identifying")
        idn = identify(rec, mech, names, assembly_mode=args.assembly_mode, cutoff_hz=args.cutoff,
                       eps=args.exclude_near_singular, min_speed=args.min_speed,
                       max_condition=args.max_condition, seed=args.seed,
                       torque_hold=not args.torque_sampled,
                       initial_pose=args.initial_pose_values, robot_name=entry.name)
        rd.stage("writing")
        data = idn.to_json()
        data["config"]["data"] = str(args.data)
        rd.write_json("identified.json", data)
        joints = mech.joint_names
        with rd.file("torques.png") as tmp:
            torque_figure(idn, joints, entry, tmp)
        with rd.file("residuals.png") as tmp:
            residual_figure(idn, joints, entry, tmp)
        with rd.file("parameters.png") as tmp:
            parameter_figure(idn, mech, tmp)
        rd.finish()
    print(summary(idn, mech, entry))
    print(f"wrote {rd.path}/identified.json, torques.png, residuals.png, parameters.png")
    return 0


def summary(idn, mechanism, entry) -> str:
    """The identification's table for the screen."""
    from pkmcross.identification.params import declared_values
    default = declared_values(mechanism)
    lines = [f"identified {len(idn.names)} parameters of the {entry.title} from "
             f"{idn.samples_used} equations ({idn.rejected['samples_near_singularity']} samples "
             f"near a singularity and {idn.rejected['rows_slow_joint']} slow-joint rows "
             f"rejected); condition number {idn.condition_number:.3g}",
             f"  {'parameter':<10s} {'value':>12s} {'unit':<10s} {'σ/|value|':>10s} "
             f"{'95 % interval':>27s} {'default':>10s}"]
    for k in idn.names:
        v, s = idn.parameters[k], idn.std[k]
        rel = idn.relative_std[k]
        lines.append(f"  {k:<10s} {v:12.6g} {idn.units[k]:<10s} "
                     f"{(f'{rel:.2%}' if math.isfinite(rel) else 'inf'):>10s} "
                     f"[{v - 1.96 * s:11.5g}, {v + 1.96 * s:11.5g}] {default[k]:10.4g}")
    unit = entry.effort_unit
    lines.append("  residual rms per joint: " + ", ".join(
        f"{j} {r:.3g} {unit}" for j, r in zip(mechanism.joint_names, idn.residual_rms)))
    return "\n".join(lines)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def torque_figure(idn, joints, entry, path):
    """Measured (filtered, decimated) and predicted torque per joint, rejected rows grey."""
    plt = _plt()
    n = len(joints)
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.4 * n + 0.6), sharex=True, squeeze=False)
    for j, ax in enumerate(axes[:, 0]):
        u = idn.used[:, j]
        ax.plot(idn.t, idn.tau[:, j], color="0.6", lw=0.8, label="measured (all samples)")
        ax.plot(idn.t[u], idn.tau[u, j], ".", ms=2, color="C0", label="measured, used")
        ax.plot(idn.t, idn.tau_model[:, j], color="C3", lw=1.0, label="identified model")
        ax.set_ylabel(f"τ {joints[j]} ({entry.effort_unit})")
        ax.grid(alpha=0.3)
    h, lab = axes[0, 0].get_legend_handles_labels()
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle(f"{entry.title}: measured and identified-model torques", fontsize=11)
    fig.tight_layout(rect=(0, 0, 1, 0.93))
    fig.legend(h, lab, loc="upper center", bbox_to_anchor=(0.5, 0.95), ncol=3, fontsize=8,
               frameon=False)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def residual_figure(idn, joints, entry, path):
    """Residual τ − τ_model per joint over time (used rows) and its histogram."""
    plt = _plt()
    n = len(joints)
    fig, axes = plt.subplots(n, 2, figsize=(10, 2.4 * n + 0.6), squeeze=False,
                             gridspec_kw={"width_ratios": [3, 1]})
    for j in range(n):
        u = idn.used[:, j]
        r = idn.tau[u, j] - idn.tau_model[u, j]
        axes[j, 0].plot(idn.t[u], r, ".", ms=2, color="C0")
        axes[j, 0].set_ylabel(f"residual {joints[j]}\n({entry.effort_unit})")
        axes[j, 0].grid(alpha=0.3)
        axes[j, 1].hist(r, bins=40, color="C0", alpha=0.8)
        axes[j, 1].set_xlabel(f"rms {idn.residual_rms[j]:.3g} {entry.effort_unit}")
    axes[-1, 0].set_xlabel("t (s)")
    fig.suptitle("residuals of the identified model (rows used)", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def parameter_figure(idn, mechanism, path, truth=None):
    """Each identified parameter relative to the robot's default value, with its 95 %
    interval (and the truth when known)."""
    from pkmcross.identification.params import declared_values
    plt = _plt()
    default = declared_values(mechanism)
    names = list(idn.names)
    ref = np.array([default[k] if default[k] != 0 else 1.0 for k in names])
    v = np.array([idn.parameters[k] for k in names]) / ref
    e = 1.96 * np.array([idn.std[k] for k in names]) / np.abs(ref)
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(names) + 2), 4))
    x = np.arange(len(names))
    ax.bar(x, v, color="C0", alpha=0.7, label="identified")
    ax.errorbar(x, v, yerr=e, fmt="none", ecolor="k", capsize=4, label="95 % interval")
    if truth is not None:
        tv = np.array([truth.get(k, 0.0) for k in names]) / ref
        ax.plot(x, tv, "r_", ms=18, mew=2, label="truth")
    for i, k in enumerate(names):
        rel = idn.relative_std[k]
        ax.annotate(f"σ/|v| {rel:.2%}" if math.isfinite(rel) else "σ/|v| inf", (i, max(v[i], 0)),
                    xytext=(0, 4), textcoords="offset points", ha="center", fontsize=7)
    ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
    ax.set_xticks(x)
    ax.set_xticklabels([f"{k}\n({idn.units[k]})" for k in names], fontsize=8)
    ax.set_ylabel("value / default value\n(absolute value where the default is 0)")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("identified parameters with 95 % intervals", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
