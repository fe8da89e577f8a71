"""Per-sample cost of the assembly-mode observer (issues 12, 25): the observer as the study
builds it for each case (``experiments.cases.make_observer``: the case's window, DGM
continuation and regularity settings), its exact Gauss–Newton fits and its recursive fits,
and optionally the numpy path, on the same recorded stream, measured in the same run.

Run: python benchmarks/bench_observer.py [--repeat N] [--json FILE] [--fits exact,recursive]
     [--numpy]
     python benchmarks/bench_observer.py --against CHECKOUT [CHECKOUT ...] [--rounds N]

``--against``: the study's own observer of each checkout (its ``src`` on PYTHONPATH, its
defaults: ``make_observer`` with rel 0.1, threshold 10) and of this one, timed the same way
on the same streams (recorded once by this checkout and saved), one fresh process each, the
versions taking turns for ``--rounds`` rounds; prints each version's medians over the rounds
and the ratios of the means to this one.

Every sample of the stream is timed on its own (``time.thread_time``: CPU time of this
thread, so that the other processes of a shared machine weigh less than in wall time); per
case and fit it prints the median, mean, 99th percentile and maximum over the whole stream
and the mean over the crossing's approach (samples 250–450, where the windows restart and
the fits work hardest), each the median over ``--repeat`` passes, and the ratios exact /
recursive. Before any timing every kernel is compiled (or loaded from the cache).

Measured (issue 25 item 3): see docs/explanation/observer.md ("What it costs").
A stream is recorded once per case (compiled closed loop, ±10 % plant error, 17-bit
encoders with 2e-5 rad noise, velocity by differencing: ``experiments.cases.recorded_stream``,
the tests' too). The time per sample is all of ``ModeObserver.update``: the checks, the DGM
(continued in the kernel, solved in full by the mechanism in Python every ``dgm_every``-th
sample — the robot's setting, printed — or where two branches near), the record kernel
(terms, continuity, fits, decision).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

from pkmcross.experiments.cases import (ExperimentConfig, case_model_and_reference,
                                        make_observer, recorded_stream)

CASES = ("paper-table2", "lpjts-demo")
#: the crossing's approach: samples timed for the "crossing" column
CROSSING = slice(250, 450)


def stream(case, seed=0):
    """The recorded stream of ``case`` (experiments.cases.recorded_stream, the tests' too)."""
    return recorded_stream(case, seed)


def observer_of(case, fit, backend="compiled"):
    """The observer the study runs on ``case`` (make_observer), with the given fit."""
    cfg = ExperimentConfig(case=case)
    model, ref = case_model_and_reference(cfg)
    settings = {"fit": fit, "backend": backend}
    return make_observer(model, ref, cfg, settings=dict(rel=0.1, threshold=10.0, **settings))


def per_sample(obs, t, qm, vm, tp, n=None):
    """Seconds of thread CPU time of each ``update`` over the stream (reset first)."""
    obs.reset()
    n = len(t) if n is None else n
    out = np.empty(n)
    for k in range(n):
        t0 = time.thread_time()
        obs.update(t[k], qm[k], vm[k], tp[k])
        out[k] = time.thread_time() - t0
    return out


def summary(times):
    us = np.asarray(times) * 1e6
    return {"median": float(np.median(us)), "mean": float(us.mean()),
            "p99": float(np.percentile(us, 99)), "max": float(us.max()),
            "crossing_mean": float(us[CROSSING].mean())}


def time_saved_streams(npz, out_json, repeat=3):
    """(``--against``'s worker: runs under any checkout's src) the study's own observer of
    the checkout on PYTHONPATH with its defaults, timed on the streams saved in ``npz``."""
    saved = np.load(npz)
    res = {}
    for case in CASES:
        t, qm, vm, tp = (saved[f"{case}/{k}"] for k in ("t", "qm", "vm", "tp"))
        cfg = ExperimentConfig(case=case)
        model, ref = case_model_and_reference(cfg)
        obs = make_observer(model, ref, cfg, settings=dict(rel=0.1, threshold=10.0))
        per_sample(obs, t, qm, vm, tp, 500)            # compile / load the kernels
        passes = [summary(per_sample(obs, t, qm, vm, tp)) for _ in range(repeat)]
        res[case] = {k: statistics.median(p[k] for p in passes) for k in passes[0]}
    with open(out_json, "w") as f:
        json.dump(res, f)


def against(checkouts, rounds, repeat):
    """Each checkout and this one on the same saved streams, taking turns (see the module
    docstring)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    versions = [("this", os.path.join(here, "src"))] + [
        (c, os.path.join(os.path.abspath(c), "src")) for c in checkouts]
    for name, src in versions[1:]:
        if not os.path.isdir(os.path.join(src, "pkmcross")):
            raise SystemExit(f"--against {name}: no src/pkmcross there")
    with tempfile.TemporaryDirectory() as tmp:
        npz = os.path.join(tmp, "streams.npz")
        arrays = {}
        for case in CASES:
            _, _, _, t, qm, vm, tp = stream(case)
            arrays.update({f"{case}/t": t, f"{case}/qm": qm, f"{case}/vm": vm,
                           f"{case}/tp": tp})
        np.savez(npz, **arrays)
        runs = {name: [] for name, _ in versions}
        for r in range(rounds):
            for name, src in versions:
                out = os.path.join(tmp, f"{r}-{len(runs[name])}-{abs(hash(name))}.json")
                env = dict(os.environ, PYTHONPATH=src)
                subprocess.run([sys.executable, os.path.abspath(__file__), "--_worker", npz,
                                out, "--repeat", str(repeat)], env=env, check=True)
                with open(out) as f:
                    runs[name].append(json.load(f))
    table = {}
    for case in CASES:
        table[case] = {}
        for name, _ in versions:
            med = {k: statistics.median(run[case][k] for run in runs[name])
                   for k in ("mean", "median", "p99")}
            table[case][name] = med
            print(f"{case} {name}: µs/sample mean {med['mean']:.0f}, median "
                  f"{med['median']:.0f}, p99 {med['p99']:.0f} (medians of {rounds} rounds)")
        for name, _ in versions[1:]:
            print(f"{case} {name} / this (means): "
                  f"×{table[case][name]['mean'] / table[case]['this']['mean']:.2f}")
    return table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--against", nargs="+", default=None, metavar="CHECKOUT")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--_worker", nargs=2, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fits", default="exact,recursive")
    ap.add_argument("--numpy", action="store_true", help="also time the numpy path (slow)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args._worker:
        return time_saved_streams(*args._worker, repeat=args.repeat)
    if args.against:
        table = against(args.against, args.rounds, args.repeat)
        if args.json:
            with open(args.json, "w") as f:
                json.dump(table, f, indent=2)
        return table
    out = {"machine": platform.processor() or platform.machine(), "python":
           platform.python_version(), "repeat": args.repeat, "clock": "thread_time",
           "cases": {}}
    for case in CASES:
        _, _, _, t, qm, vm, tp = stream(case)
        runs = [(fit, "compiled") for fit in args.fits.split(",")]
        if args.numpy:
            runs.append(("exact", "numpy"))
        row = {}
        for fit, backend in runs:
            obs = observer_of(case, fit, backend)
            if backend == "compiled":            # compile / load the kernels
                per_sample(obs, t, qm, vm, tp, 500)
            passes = [summary(per_sample(obs, t, qm, vm, tp)) for _ in range(args.repeat)]
            key = fit if backend == "compiled" else "numpy"
            row[key] = {k: statistics.median(p[k] for p in passes) for k in passes[0]}
            row[key]["window_s"] = obs.window * obs.T
            row[key]["dgm_every"] = obs.dgm_every
            print(f"{case} {key:9s} (window {obs.window * obs.T:.2f} s, dgm_every "
                  f"{obs.dgm_every}): µs/sample median {row[key]['median']:.0f}, mean "
                  f"{row[key]['mean']:.0f}, p99 {row[key]['p99']:.0f}, max "
                  f"{row[key]['max']:.0f}; crossing mean {row[key]['crossing_mean']:.0f}",
                  flush=True)
        if "exact" in row and "recursive" in row:
            row["ratio_exact_over_recursive"] = {
                k: row["exact"][k] / row["recursive"][k] for k in
                ("median", "mean", "p99", "crossing_mean")}
            print(f"{case} exact/recursive: " + ", ".join(
                f"{k} ×{v:.2f}" for k, v in row["ratio_exact_over_recursive"].items()))
        out["cases"][case] = row
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return out


if __name__ == "__main__":
    main()
