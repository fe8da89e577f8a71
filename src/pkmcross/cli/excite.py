"""``pkmcross excite``: an identification excitation (finite Fourier series in joint space,
optimised for the condition number of the base regressor) and, with ``--simulate``, its
recording in closed loop on a perturbed plant (DATA.csv for ``pkmcross identify``)."""

from __future__ import annotations

import numpy as np

from pkmcross import robots
from pkmcross.core.errors import NumericalError
from pkmcross.cli.common import (
    OUT_HELP,
    Progress,
    UsageError,
    integer,
    real,
    run_directory,
)

FILES = ("excitation.json", "trajectory.csv", "excitation.png", "DATA.csv", "truth.json")
ROBOTS = robots.names()
DURATION_RANGE = (2.0, 600.0)
#: joint-space samples of trajectory.csv per second
CSV_RATE = 100


def add_parser(sub):
    p = sub.add_parser(
        "excite", help="design an identification excitation (and simulate its recording)",
        description="Designs a finite Fourier series in joint space (faded in and out, at rest "
        "at both ends) inside the workspace, away from singularities and type 1 limits, "
        "optimised for the condition number of the base regressor; writes DIR/excitation.json "
        "(the excitation, kind 'fourier'), DIR/trajectory.csv (its samples, the columns of "
        "`pkmcross trajectory`), DIR/excitation.png. With --simulate it is run in closed loop "
        "(computed torque of eq. 18 on the nominal model) on a plant whose dynamic parameters "
        "are each off by up to ±R, read by the robot's trial encoders: DIR/DATA.csv for "
        "`pkmcross identify`, and DIR/truth.json (the plant's parameters).")
    p.add_argument("--robot", required=True, choices=ROBOTS, help="the robot")
    p.add_argument("--duration", type=float, required=True, metavar="S",
                   help=f"seconds, in [{DURATION_RANGE[0]:g}, {DURATION_RANGE[1]:g}]")
    p.add_argument("--out", default="out", metavar="DIR", help=OUT_HELP)
    p.add_argument("--harmonics", type=int, default=5, metavar="K",
                   help="harmonics of the series, in [1, 20] (default 5)")
    p.add_argument("--parameters", default=None, metavar="LIST",
                   help="comma-separated dynamic parameters the excitation is designed for "
                   "(default: identify's default set); give identify the same list")
    p.add_argument("--min-inv-kappa", type=float, default=0.2, metavar="K",
                   help="the smallest 1/κ of A (and J_d) the excitation may reach, in (0, 0.5) "
                        "(default 0.2; the 3-RPR's designs reach about 0.195: give 0.1)")
    p.add_argument("--candidates", type=int, default=60, metavar="N",
                   help="random series drawn before the polish, in [1, 10000] (default 60)")
    p.add_argument("--polish", type=int, default=200, metavar="N",
                   help="Nelder–Mead evaluations polishing the best draw, in [0, 100000] "
                        "(default 200; 0: none). Each evaluation costs about 18 ms on the "
                        "five-bar: fewer draws and evaluations design faster, maybe worse")
    p.add_argument("--assembly-mode", type=int, default=1, choices=(-1, 1),
                   help="assembly mode the excitation stays in (default +1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the design and of the "
                   "simulation (plant error, encoder noise) (default 0)")
    p.add_argument("--simulate", action="store_true",
                   help="run it in closed loop on a perturbed plant and write DATA.csv")
    p.add_argument("--plant", default="pinocchio", help="with --simulate: the plant "
                   "(default pinocchio)")
    p.add_argument("--plant-error-fraction", type=float, default=0.3, metavar="R",
                   help="with --simulate: each dynamic parameter of the plant is the model's "
                   "times 1 + U(−R, R), R in [0, 0.9] (default 0.3)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help="with --simulate: control and recording rate, in [100, 10000] Hz "
                   "(default 1000)")
    p.set_defaults(func=run)
    return p


def check(args):
    real("--duration", args.duration, lo=DURATION_RANGE[0], hi=DURATION_RANGE[1], unit="s")
    integer("--harmonics", args.harmonics, lo=1, hi=20)
    real("--min-inv-kappa", args.min_inv_kappa, lo=0.0, hi=0.5, lo_open=True, hi_open=True)
    integer("--seed", args.seed, lo=0)
    integer("--candidates", args.candidates, lo=1, hi=10000)
    integer("--polish", args.polish, lo=0, hi=100000)
    real("--plant-error-fraction", args.plant_error_fraction, lo=0.0, hi=0.9)
    real("--rate", args.rate, lo=100.0, hi=10000.0, unit="Hz")
    entry = robots.get(args.robot)
    from pkmcross.cli.identify import parameter_list
    args.parameter_names = parameter_list(args.parameters, entry.build(), args.robot)
    if args.plant not in entry.plants:
        raise UsageError(f"--plant must be one of {list(entry.plants)} for the {entry.title}, "
                         f"got {args.plant!r}")
    if not args.simulate:
        given = [f for f, v, d in (("--plant", args.plant, "pinocchio"),
                                   ("--plant-error-fraction", args.plant_error_fraction, 0.3),
                                   ("--rate", args.rate, 1000.0)) if v != d]
        if given:
            raise UsageError(f"{', '.join(given)} only apply with --simulate")
    return entry


def run(args) -> int:
    entry = check(args)
    files = [f for f in FILES if args.simulate or f not in ("DATA.csv", "truth.json")]
    rd = run_directory(args, files)
    from pkmcross.cli.identify import _plt
    from pkmcross.cli.trajectory import columns
    from pkmcross.identification.excitation import design_excitation
    from pkmcross.identification.recording import recording_text
    mech = entry.build()
    bar = Progress()
    with rd.open():
        rd.stage("designing")
        try:
            d = design_excitation(mech, args.duration, parameters=args.parameter_names,
                                  harmonics=args.harmonics,
                                  assembly_mode=args.assembly_mode, seed=args.seed,
                                  min_inv_kappa=args.min_inv_kappa,
                                  candidates=args.candidates, polish=args.polish,
                                  progress=lambda f: bar("design", f))
        except NumericalError as e:
            raise UsageError(f"{e} (--min-inv-kappa {args.min_inv_kappa:g}: give a smaller "
                             "one, or fewer --harmonics)") from None
        ref = d.reference
        data = dict(ref.to_json(), robot=entry.name, condition_number=d.condition_number,
                    margins=d.margins, config=d.config)
        rd.write_json("excitation.json", data)
        t = np.linspace(0.0, ref.duration, int(ref.duration * CSV_RATE) + 1)
        rd.write_csv("trajectory.csv", columns(ref, t, "type2"))
        with rd.file("excitation.png") as tmp:
            excitation_figure(ref, entry, tmp, _plt())
        if args.simulate:
            rd.stage("simulating")
            from pkmcross.identification.simulate import simulate_recording
            ts, qm, tau, truth, res = simulate_recording(
                entry, mech, ref, plant=args.plant,
                plant_error_fraction=args.plant_error_fraction, seed=args.seed,
                rate_hz=args.rate, progress=lambda f: bar("simulate", f))
            rd.write_text("DATA.csv", recording_text(ts, qm, tau))
            rd.write_json("truth.json", {"robot": entry.name, "parameters": truth,
                                         "plant": args.plant, "seed": args.seed,
                                         "plant_error_fraction": args.plant_error_fraction,
                                         "rate_hz": args.rate,
                                         "sensor": {"counts_per_rev": entry.trial_sensor.counts_per_rev,
                                                    "noise_std": entry.trial_sensor.noise_std},
                                         "torque": "applied from each row to the next (held)"})
        rd.finish()
    print(f"designed a {args.duration:g} s excitation of the {entry.title}: condition number "
          f"{d.condition_number:.3g} of the base regressor ({len(d.config['parameters'])} "
          f"parameters), min 1/κ {d.margins['min_inv_kappa']:.3f}, min type 1 margin "
          f"{d.margins['min_type1_margin']:.3f}")
    extra = ", DATA.csv, truth.json" if args.simulate else ""
    print(f"wrote {rd.path}/excitation.json, trajectory.csv, excitation.png{extra}")
    return 0


def excitation_figure(ref, entry, path, plt):
    """The joints over time and the platform's path."""
    t = np.linspace(0.0, ref.duration, int(ref.duration * 50) + 1)
    q, qd, _ = ref.joint(t)
    x = ref.cartesian(t)[0]
    m = ref.mechanism
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for j, name in enumerate(m.joint_names):
        unit = m.joint_units[j]
        scale = np.degrees(1.0) if unit == "rad" else 1.0
        axes[0].plot(t, q[:, j] * scale, label=f"{name} ({'deg' if unit == 'rad' else unit})")
    axes[0].set_xlabel("t (s)")
    axes[0].set_ylabel("actuated joints")
    axes[0].legend(fontsize=8)
    axes[0].grid(alpha=0.3)
    axes[1].plot(x[:, 0] * 1e3, x[:, 1] * 1e3, lw=0.8)
    axes[1].plot(x[0, 0] * 1e3, x[0, 1] * 1e3, "ko", label="start/end (rest)")
    axes[1].set_xlabel(f"{m.coordinate_names[0]} (mm)")
    axes[1].set_ylabel(f"{m.coordinate_names[1]} (mm)")
    axes[1].set_aspect("equal", adjustable="datalim")
    axes[1].legend(fontsize=8)
    axes[1].grid(alpha=0.3)
    fig.suptitle(f"{entry.title}: excitation ({ref.a.shape[1]} harmonics, period "
                 f"{ref.period:g} s, assembly mode {ref.assembly_mode:+d})", fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
