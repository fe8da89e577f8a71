"""Speed of the control step, the plants, the closed loop and repeated trials: the numpy
path and the compiled one measured in the same run (medians of repeated timings, ratios).

Run: python benchmarks/bench_speed.py [--repeat N] [--trials N] [--json FILE] [--steps-only]
     python benchmarks/bench_speed.py --kernels [--repeat N] [--json FILE]

``--kernels``: the mechanism kernels one call at a time — the ones generated from the
declarations (:mod:`pkmcross.model.derive_nb`; no kernel is hand-written since issue 22) —
through :mod:`pkmcross.model.mechanism_nb`'s dispatch on the mechanism id over every declared
robot, as the compiled code calls them, and from the robot's own module behind a one-branch
dispatch (the cost of the dispatch): the terms and the geometric models (the IGM in the
state's working mode, the passive joints, the consistent DGM from the true pose): ns per
call, the median over ``--repeat`` repetitions of 200 preset states × 50 sweeps, for every
robot of the registry on its preset. (The hand-written kernels they replaced: run this at
d08ed6b or before, which timed them beside the generated ones.)

Each figure is the median over ``--repeat`` repetitions; a step time is the mean over the
1,401 Table 2 samples of one repetition, through the public ``ctrl.step(t, qa, qa_dot)``.
The compiled controller step is the C library's (``backend="compiled"`` = ``"c"``). "on the
grid" is a step at a control instant after ``ctrl.prepare(1000.0)`` (the real-time case: the
reference sample comes from the C table); "on the grid, not prepared" is the same instants
without ``prepare`` (the reference sampled in Python and passed at each step); "off the grid"
the same at instants between control samples. "control step inside the compiled loop" is the
C step as the compiled simulation loop calls it (through its address, with the reference
row), timed on its own. The kernels and the C library are compiled (or loaded from their
caches) before any timing.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numba as nb
import numpy as np

from pkmcross import FiveBar
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.experiments.cases import ExperimentConfig, run_trials
from pkmcross.plants import KKTFiveBar, PinocchioFiveBar
from pkmcross.deploy import file as DF
from pkmcross.deploy.binding import N_DIAG
from pkmcross.deploy.call_nb import addresses, c_diagnostics, c_step
from pkmcross.reference import paper_table2
from pkmcross.simulation import SensorModel, simulate
from pkmcross.simulation.loop import control_grid


def median(fn, repeat):
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        runs.append(time.perf_counter() - t0)
    return statistics.median(runs)


@nb.njit(cache=False)
def _steps_in_loop(fs, fd, h, rows, qa, qad, t, reps):
    """The C step (pkm_step_desired + pkm_diagnostics) as the compiled loop calls it."""
    n = qa.shape[1]
    tau = np.empty(n)
    dg = np.zeros(N_DIAG)
    acc = 0.0
    for _ in range(reps):
        for k in range(t.shape[0]):
            c_step(fs, h, t[k], qa[k], qad[k], rows[k], tau)
            c_diagnostics(fd, h, dg)
            acc += tau[0] + dg[0]
    return acc


# ---------------------------------------------------------------- --kernels
_SIG = {   # kernel → (arguments after p, the outputs it fills)
    "kin": ("x qa qd xd qad qdd", "A B Jx Ja Jd b d"),
    "dyn": ("x qa qd xd qad qdd v_c", "Ma ca Md cd Mx cx"),
    "closures": ("x qa qd", "h ha"),
    "friction": ("qad v_c", "fr"),
    "type2_indicator": ("x qa", ""),
    "lpjts_indicator": ("x qa qd", ""),
    "igm": ("x wm", "qo"),
    "passive_default": ("x qa", "qdo"),
    "passive_nearest": ("x qa qd", "qdo"),
    "dgm_consistent": ("qa x", "xo qo"),
}


def _sweep(call, kind):
    """A compiled loop over the states calling ``call(mid, p, ...)`` (kernel ``kind``)."""
    ins, outs = _SIG[kind]
    rows_in = ", ".join(f"{a}[k]" if a != "v_c" else "v_c" for a in ins.split())
    args = ", ".join(["mid", "p"] + ins.split() + outs.split() + ["reps"])
    body = f"call(mid, p, {rows_in}{', ' if outs else ''}{', '.join(outs.split())})"
    acc = (f"acc += {outs.split()[0]}.ravel()[0]" if outs else "")
    if kind in ("igm", "passive_default", "passive_nearest", "dgm_consistent"):
        body = f"acc += {body}"
    src = (f"def sweep({args}):\n    acc = 0.0\n    for _ in range(reps):\n"
           f"        for k in range({ins.split()[0]}.shape[0]):\n"
           + (f"            {body}\n            {acc}\n" if outs else
              f"            acc += {body}\n") + "    return acc\n")
    env = {"call": call}
    exec(src, env)
    return nb.njit(cache=False)(env["sweep"])


def _generated_dispatch(mod, kind):
    f = getattr(mod, kind)
    ins, outs = _SIG[kind]
    args = ", ".join(ins.split() + outs.split())
    src = (f"def g(mid, p, {args}):\n    if mid >= 0:\n        return f(p, {args})\n"
           f"    return f(p, {args})\n")
    env = {"f": f}
    exec(src, env)
    return nb.njit(cache=False)(env["g"])


def kernel_inputs(mech, ref, count=200):
    """The kernels' inputs at ``count`` states along ``ref``: (states, {argument: (count, …)
    rows}, {output: shape})."""
    states = [ref.state(float(t)) for t in np.linspace(ref.t_start, ref.t_end, count)]
    n, nd = mech.n_dof, mech.n_d
    arr = {a: np.ascontiguousarray([getattr(s, f) for s in states], dtype=float)
           for a, f in (("x", "x"), ("qa", "qa"), ("qd", "qd"), ("xd", "x_dot"),
                        ("qad", "qa_dot"), ("qdd", "qd_dot"))}
    arr["wm"] = np.ascontiguousarray([mech.working_mode(s.x, s.qa) for s in states],
                                     dtype=float)
    shapes = dict(A=(n, n), B=(n, n), Jx=(nd, n), Ja=(nd, n), Jd=(nd, nd), b=(n,),
                  d=(nd,), Ma=(n, n + nd), ca=(n,), Md=(nd, n + nd), cd=(nd,), Mx=(n, n),
                  cx=(n,), h=(n,), ha=(nd,), fr=(n,), qo=(n,), qdo=(nd,), xo=(n,))
    return states, arr, shapes


def kernel_rows(repeat):
    """ns per call of each mechanism kernel, through the dispatch and from the robot's
    generated module (see --kernels)."""
    from pkmcross import robots
    from pkmcross.model import mechanism_nb as mk
    from pkmcross.model.derive_nb import nb_module, params
    rows = {}
    sweeps = 50
    for entry in robots.entries():
        mech = entry.build()
        ref = entry.preset(mech, False)
        name = mk._declaration(mech).name
        states, arr, shapes = kernel_inputs(mech, ref)
        mid, p = mk.spec(mech)
        mod = nb_module(mk._declaration(mech)).module
        assert np.array_equal(p, params(mech))
        for kind in _SIG:
            ins, outs = _SIG[kind]
            outs_a = [np.empty(shapes[o]) for o in outs.split()]
            ins_a = [arr[a] if a != "v_c" else 0.0 for a in ins.split()]
            for label, call, m in (("dispatch", getattr(mk, kind), mid),
                                   ("module", _generated_dispatch(mod, kind), 0)):
                sweep = _sweep(call, kind)
                sweep(m, p, *ins_a, *outs_a, 1)
                sec = median(lambda: sweep(m, p, *ins_a, *outs_a, sweeps), repeat)
                rows[f"{name} {kind} [ns], {label}"] = sec / (sweeps * len(states)) * 1e9
    ratios = {}
    for key in list(rows):
        if key.endswith(", dispatch"):
            base = key[:-len(", dispatch")]
            ratios[f"{base}: dispatch / module"] = rows[key] / rows[f"{base}, module"]
    return rows, ratios


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--kernels", action="store_true",
                    help="only the mechanism kernels (generated), through the dispatch")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--trials", type=int, default=400, help="trials of the throughput figure")
    ap.add_argument("--json", metavar="FILE", help="also write the figures as JSON")
    ap.add_argument("--steps-only", action="store_true",
                    help="only the controller step figures (no loop, plants or trials)")
    args = ap.parse_args(argv)
    if args.kernels:
        rows, ratios = kernel_rows(args.repeat)
        _report(args, rows, ratios)
        return
    robot = FiveBar.ls2n()
    ref = paper_table2(robot)
    grid = control_grid(ref, 1000.0)
    tab = ref.tabulate(grid)
    rng = np.random.default_rng(0)
    qa = np.ascontiguousarray(tab.qa + rng.normal(size=tab.qa.shape) * 1e-3)
    qad = np.ascontiguousarray(tab.qa_dot + rng.normal(size=tab.qa.shape) * 1e-2)
    qa_rows, qad_rows = list(qa), list(qad)
    off = grid + 0.3e-3                      # instants between control samples
    rows = {}

    def per_step(ctrl, times, prepared):
        if prepared:
            ctrl.prepare(1000.0)
        ctrl.reset()
        for k in range(3):
            ctrl.step(float(times[k]), qa_rows[k], qad_rows[k])
        ts = [float(t) for t in times]

        def run():
            ctrl.reset()
            for k in range(len(ts)):
                ctrl.step(ts[k], qa_rows[k], qad_rows[k])
        return median(run, args.repeat) / len(times) * 1e6

    for label, make in (
            ("SingularityCTC.step, desired",
             lambda b: SingularityCTC(robot, ref, 900, 60, backend=b)),
            ("SingularityCTC.step, dgm",
             lambda b: SingularityCTC(robot, ref, 900, 60, estimator="dgm", backend=b)),
            ("ClassicalCTC.step, desired", lambda b: ClassicalCTC(robot, ref, 900, 60, backend=b)),
            ("PDFriction.step", lambda b: PDFriction(robot, ref, 12.0, 0.8, backend=b))):
        rows[f"{label} [us], numpy"] = per_step(make("numpy"), grid, False)
        rows[f"{label} [us], compiled, on the grid"] = per_step(make("compiled"), grid, True)
        rows[f"{label} [us], compiled, on the grid, not prepared"] = per_step(
            make("compiled"), grid, False)
        rows[f"{label} [us], compiled, off the grid"] = per_step(make("compiled"), off, False)
    from pkmcross.control.lqr import SingularityLQR
    lq_np = SingularityLQR(robot, ref, backend="numpy", table=tab)
    lq_c = SingularityLQR(robot, ref, table=tab)
    rows["SingularityLQR.step, desired [us], numpy"] = per_step(lq_np, grid, False)
    rows["SingularityLQR.step, desired [us], compiled, on the grid"] = per_step(lq_c, grid, True)
    rows["SingularityLQR offline tables, paper round trip [s]"] = median(
        lambda: SingularityLQR(robot, ref, backend="numpy", table=tab), max(1, args.repeat // 3))
    crows = np.ascontiguousarray(DF.table_rows(tab))
    for est in ("desired", "dgm"):
        cc = SingularityCTC(robot, ref, 900, 60, estimator=est)._fast
        fs, fd, _ = addresses(cc.lib.lib)
        h = cc.c._h.value
        _steps_in_loop(fs, fd, h, crows, qa, qad, grid, 1)
        sec = median(lambda: _steps_in_loop(fs, fd, h, crows, qa, qad, grid, 10), args.repeat)
        rows[f"control step inside the compiled loop, {est} [us]"] = sec / (10 * len(grid)) * 1e6

    if not args.steps_only:
        sensor = SensorModel(counts_per_rev=2**17, noise_std=2e-5, velocity="difference")
        kk = KKTFiveBar(robot)
        simulate(kk, SingularityCTC(robot, ref, 900, 60), ref, t_end=0.01)
        rows["paper round trip, compiled plant and loop, table shared [ms]"] = 1e3 * median(
            lambda: simulate(kk, SingularityCTC(robot, ref, 900, 60), ref, sensor=sensor, rng=1,
                             table=tab), args.repeat)
        rows["paper round trip, compiled plant and loop, tabulating [ms]"] = 1e3 * median(
            lambda: simulate(kk, SingularityCTC(robot, ref, 900, 60), ref, sensor=sensor, rng=1),
            args.repeat)
        slow_rep = max(1, args.repeat // 3)
        rows["paper round trip, numpy controller and KKT plant (interpreted) [s]"] = median(
            lambda: simulate(KKTFiveBar(robot, backend="numpy"),
                             SingularityCTC(robot, ref, 900, 60, backend="numpy"), ref, table=tab),
            slow_rep)
        pp = PinocchioFiveBar(robot)
        rows["paper round trip, Pinocchio plant, compiled controller [s]"] = median(
            lambda: simulate(pp, SingularityCTC(robot, ref, 900, 60), ref, table=tab), slow_rep)
        rows["paper round trip, Pinocchio plant, numpy controller [s]"] = median(
            lambda: simulate(pp, SingularityCTC(robot, ref, 900, 60, backend="numpy"), ref,
                             table=tab), slow_rep)
        z = pp.initial_state(tab.x[200], tab.qa[200])
        tau = np.array([0.3, -0.2])
        rows["Pinocchio forward dynamics call [us]"] = median(
            lambda: [pp.derivative(z, tau) for _ in range(2000)], args.repeat) / 2000 * 1e6
        zk = kk.initial_state(tab.x[200], tab.qa[200])
        kn = KKTFiveBar(robot, backend="numpy")
        rows["KKT five-bar RK4 step 1e-4 s, numpy [us]"] = median(
            lambda: [kn.step(zk, tau, 1e-4) for _ in range(200)], args.repeat) / 200 * 1e6
        rows["KKT five-bar RK4 step 1e-4 s, compiled [us]"] = median(
            lambda: [kk.step(zk, tau, 1e-4) for _ in range(2000)], args.repeat) / 2000 * 1e6

        cfg = ExperimentConfig(seed=3)
        run_trials(cfg, 4, workers=2)
        for w in (1, 2):
            sec = median(lambda w=w: run_trials(cfg, args.trials, workers=w),
                         max(1, args.repeat // 3))
            rows[f"trials per minute, ±10 % parameters + 17-bit encoders, {w} worker(s)"] = \
                args.trials / sec * 60

    pairs = {
        "SingularityCTC.step desired: compiled on the grid, not prepared / prepared":
            ("SingularityCTC.step, desired [us], compiled, on the grid, not prepared",
             "SingularityCTC.step, desired [us], compiled, on the grid", 1.0),
        "SingularityCTC.step desired: numpy / compiled on the grid":
            ("SingularityCTC.step, desired [us], numpy",
             "SingularityCTC.step, desired [us], compiled, on the grid", 1.0),
        "SingularityCTC.step dgm: numpy / compiled on the grid":
            ("SingularityCTC.step, dgm [us], numpy",
             "SingularityCTC.step, dgm [us], compiled, on the grid", 1.0),
        "round trip: interpreted numpy / compiled (table shared)":
            ("paper round trip, numpy controller and KKT plant (interpreted) [s]",
             "paper round trip, compiled plant and loop, table shared [ms]", 1e3),
        "trials per minute: 2 workers / 1 worker":
            ("trials per minute, ±10 % parameters + 17-bit encoders, 2 worker(s)",
             "trials per minute, ±10 % parameters + 17-bit encoders, 1 worker(s)", 1.0),
    }
    ratios = {k: rows[a] * f / rows[b] for k, (a, b, f) in pairs.items()
              if a in rows and b in rows}
    _report(args, rows, ratios)


def _report(args, rows, ratios):
    print(f"medians of {args.repeat} repetitions ({platform.processor() or platform.machine()}, "
          f"numba {nb.__version__}, numpy {np.__version__})")
    for k, v in rows.items():
        print(f"  {k:<78s} {v:10.3f}")
    for k, v in ratios.items():
        print(f"  ratio {k:<72s} {v:10.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"repeat": args.repeat, "trials": args.trials, "figures": rows,
                       "ratios": ratios, "numba": nb.__version__, "numpy": np.__version__},
                      f, indent=2)


if __name__ == "__main__":
    main()
