"""Per-sample cost of the assembly-mode observer (issues 12, 25): the observer as the study
builds it for each case (``experiments.cases.make_observer``: the case's window, DGM
continuation and regularity settings), its exact Gauss–Newton fits and its recursive fits,
and optionally the numpy path, on the same recorded stream, measured in the same run.

Run: python benchmarks/bench_observer.py [--repeat N] [--json FILE] [--fits exact,recursive]
     [--numpy]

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
(continued in the kernel, solved in full by the mechanism in Python every 10th sample or
where two branches near), the record kernel (terms, continuity, fits, decision).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fits", default="exact,recursive")
    ap.add_argument("--numpy", action="store_true", help="also time the numpy path (slow)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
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
