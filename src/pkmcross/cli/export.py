"""``pkmcross export``: the controller of a preset as a dependency-free C library."""

from __future__ import annotations

import math
import subprocess
import sys
import time

from pkmcross import robots
from pkmcross.cli.common import UsageError, add_model_option, integer, model_from_file, real

PRESETS = robots.case_names()
CONTROLLERS = ("singular", "singular-eq24", "classic", "pd", "lqr", "crossing")
ESTIMATORS = ("desired", "dgm")
#: export rate range, Hz: the reference table holds (t_end − t0)·rate + 1 rows
RATE_RANGE = (1.0, 100_000.0)
#: rt_loop cycles range (10⁶ cycles at 1 kHz is 1000 s)
CYCLES_RANGE = (1, 100_000_000)


def add_parser(sub):
    p = sub.add_parser(
        "export", help="write the controller of a preset as a C library with a real-time loop",
        description="Writes to DIR the controller of a preset as a dependency-free C99 library "
        "(docs/deploy.md): include/pkmcross.h, src/ (the control laws, written once in C, and "
        "the robot's model terms generated from its declaration), Makefile and CMakeLists.txt "
        "(both build libpkmcross.a and libpkmcross.so; `make -C DIR`), controller.pkm (the "
        "robot's parameters, the law's gains and thresholds and the reference sampled at "
        "--rate; versioned, with a checksum), examples/rt_loop.c (the step in a fixed-rate "
        "loop that measures its latency, jitter and deadline misses) and examples/run.txt (a "
        "closed-loop run of the same controller on the KKT plant with the robot's trial "
        "encoders, seed 0, recorded for rt_loop to replay), and export.json. Every flag is "
        "checked before anything is written; DIR is written whole or not at all. With "
        "--rt-check it then builds DIR with make and runs rt_loop, printing its figures.")
    p.add_argument("--preset", choices=PRESETS, default="paper-table2",
                   help="the reference (default paper-table2); its robot is the preset's")
    p.add_argument("--controller", choices=CONTROLLERS, default="singular",
                   help="singular (eqs. 18, 20–21; default), singular-eq24 (LPJTS form of "
                   "eq. 24), classic (eq. 12), pd, lqr (the singularity-robust LQR's online "
                   "step, its tables designed at --rate) or crossing (the singular CTC that "
                   "presses through the type 2 boundary and measures the encoders' offset there, "
                   "docs/crossing.md; see --offset-bound)")
    p.add_argument("--offset-bound", type=float, default=0.0, metavar="B",
                   help="crossing controller: the encoders' calibration accuracy β (every "
                   "offset within ±β), degrees on rotary joints, mm on prismatic ones (default 0)")
    p.add_argument("--estimator", choices=ESTIMATORS, default="desired",
                   help="platform and passive state from the reference (desired, default) or "
                   "from the encoders through the DGM (dgm)")
    p.add_argument("--rate", type=float, default=1000.0, metavar="HZ",
                   help=f"control rate of the reference table, Hz, in [{RATE_RANGE[0]:g}, "
                   f"{RATE_RANGE[1]:g}] (default 1000)")
    p.add_argument("--eps", type=float, default=None,
                   help="ε of eq. (39) in (0, 0.5) (default: the preset's); ε_s = ε")
    p.add_argument("--rt-check", action="store_true",
                   help="build DIR (make) and run examples/rt_loop on the recorded run")
    p.add_argument("--cycles", type=int, default=None, metavar="N",
                   help=f"rt_loop periods with --rt-check, in [{CYCLES_RANGE[0]}, "
                   f"{CYCLES_RANGE[1]:,}] (default: the recorded run's length)")
    add_model_option(p)
    p.add_argument("--out", required=True, metavar="DIR",
                   help="output directory: new, empty or a previous export (its export.json), "
                   "which is then replaced whole")
    p.set_defaults(func=run)
    return p


def check(args):
    """Refuse bad flags, naming them (nothing is written)."""
    real("--rate", args.rate, lo=RATE_RANGE[0], hi=RATE_RANGE[1], unit="Hz")
    if args.eps is not None:
        real("--eps", args.eps, lo=0.0, hi=0.5, lo_open=True, hi_open=True)
    if args.cycles is not None:
        integer("--cycles", args.cycles, lo=CYCLES_RANGE[0], hi=CYCLES_RANGE[1])
        if not args.rt_check:
            raise UsageError("--cycles needs --rt-check")
    entry = robots.by_case(args.preset)
    bound = real("--offset-bound", args.offset_bound, lo=0.0)
    args._offset_bound = bound * (1e-3 if entry.prismatic else math.pi / 180)
    # --model: the controller's parameters (the file's, by declared name); refused here
    args._parameters = None
    if getattr(args, "model", None) is not None:
        from pkmcross.identification.params import declared_values
        mech = model_from_file(args, entry.build(), (entry.name,))
        base = declared_values(entry.build())
        args._parameters = {k: v for k, v in declared_values(mech).items() if v != base[k]}
    if args.controller not in entry.controllers and args.controller != "singular-eq24":
        raise UsageError(f"--controller {args.controller} is not run on preset {args.preset}; "
                         f"expected one of {[c for c in entry.controllers if c in CONTROLLERS]}")
    if args.rt_check:                 # what --rt-check needs, before anything is written
        import shutil
        from pkmcross.deploy.build import find_compiler
        find_compiler()
        if shutil.which("make") is None:
            raise UsageError("--rt-check builds the export with make, and make is not on PATH")
    from pkmcross.deploy.export import check_out
    check_out(args.out)
    return entry


def export(preset: str, out, controller: str = "singular", estimator: str = "desired",
           rate_hz: float = 1000.0, eps: float | None = None, parameters: dict | None = None,
           record_run: bool = True, progress=None, offset_bound: float = 0.0):
    """Export the ``controller`` of ``preset`` to ``out`` (library API of the command).

    ``parameters``: overrides (name → SI value, declared names) of the controller's model
    parameters (e.g. from a model file, ``--model``): in the controller file, and the
    controller of the recorded run; the reference is planned, and the recorded run's plant
    built, on the preset's default model (the robot's own). ``offset_bound``: the crossing
    controller's calibration accuracy β, joint units. Returns ``(path, info)``."""
    from pkmcross.deploy.config import controller_data
    from pkmcross.deploy.export import reference_rows, run_text, write_export
    from pkmcross.experiments.cases import ExperimentConfig, make_controller
    from pkmcross.simulation import simulate

    say = progress or (lambda s: None)
    entry = robots.by_case(preset)
    mechanism = entry.build()
    reference = entry.preset(mechanism)
    cfg = ExperimentConfig(case=preset, rate_hz=rate_hz, eps=eps, estimator=estimator,
                           backend="numpy", offset_bound=offset_bound)
    cmodel = mechanism
    if parameters:
        from pkmcross.identification.params import with_values
        cmodel = with_values(mechanism, parameters)
    ctrl = make_controller(controller, cmodel, reference, cfg)
    data = controller_data(ctrl, parameters)       # refuses what the C library lacks
    say(f"tabulating the reference at {rate_hz:g} Hz")
    t0, rows, _ = reference_rows(reference, rate_hz)
    run = None
    info = {"preset": preset, "controller": controller, "eps": cfg.eps, "parameters":
            dict(parameters or {})}
    if controller == "crossing":
        info["offset_bound"] = offset_bound
    if record_run:
        say("recording a closed-loop run on the KKT plant (trial encoders, seed 0)")
        rec = _Recorder(ctrl)
        plant = entry.plant("kkt", mechanism, dt=1e-4)
        res = simulate(plant, rec, reference, rate_hz=rate_hz, sensor=entry.trial_sensor, rng=0,
                       loop="python")
        run = run_text(*rec.arrays())
        info["recorded_run"] = {"plant": "kkt", "sensor": "trial", "seed": 0,
                                "status": res.status, "samples": len(rec.t)}
    say("writing the export")
    path = write_export(out, data, rate_hz, t0, rows, run=run, info=info)
    return path, info


class _Recorder:
    """The controller, logging the readings it is given (the recorded run)."""

    def __init__(self, ctrl):
        self.ctrl, self.t, self.qa, self.qa_dot = ctrl, [], [], []

    def reset(self):
        self.ctrl.reset()
        self.t, self.qa, self.qa_dot = [], [], []

    def step(self, t, qa, qa_dot):
        self.t.append(float(t))
        self.qa.append(list(map(float, qa)))
        self.qa_dot.append(list(map(float, qa_dot)))
        return self.ctrl.step(t, qa, qa_dot)

    def arrays(self):
        import numpy as np
        return np.array(self.t), np.array(self.qa), np.array(self.qa_dot)


def rt_check(path, cycles=None, out=None) -> str:
    """Build the export with make and run examples/rt_loop; its report (printed to ``out``)."""
    from pkmcross.deploy.build import BuildError, find_compiler
    out = sys.stdout if out is None else out
    cc = find_compiler()
    r = subprocess.run(["make", "-C", str(path), f"CC={cc}"], capture_output=True, text=True)
    if r.returncode != 0:
        raise BuildError(f"make -C {path} failed: {r.stderr.strip()[-2000:]}")
    cmd = [str(path / "examples" / "rt_loop"), str(path / "controller.pkm"),
           str(path / "examples" / "run.txt")] + ([str(cycles)] if cycles else [])
    r = subprocess.run(cmd, capture_output=True, text=True)
    print(r.stdout, end="", file=out)
    if r.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} exited {r.returncode}: {r.stderr.strip()}")
    return r.stdout


def run(args) -> int:
    check(args)
    t0 = time.perf_counter()
    path, info = export(args.preset, args.out, args.controller, args.estimator, args.rate,
                        args.eps, parameters=getattr(args, "_parameters", None),
                        offset_bound=getattr(args, "_offset_bound", 0.0),
                        progress=lambda s: print(f"  {s}", file=sys.stderr))
    run_info = info.get("recorded_run", {})
    print(f"wrote {path}/ (include/pkmcross.h, src/, Makefile, CMakeLists.txt, controller.pkm, "
          f"examples/rt_loop.c, examples/run.txt: {run_info.get('samples')} samples, run "
          f"{run_info.get('status')}) in {time.perf_counter() - t0:.1f} s; build with "
          f"`make -C {path}`")
    if args.rt_check:
        rt_check(path, args.cycles)
    return 0
