"""Per-sample cost of the assembly-mode observer (issue 12): the numpy path and the compiled
one on the same recorded stream, measured in the same run (medians of repeated timings and
their ratio), for the paper's round trip (two DGM branches) and the LPJTS demo (the dyad's two elbow
modes on the five-bar's branch; the hypotheses counted at the timed samples are printed).

Run: python benchmarks/bench_observer.py [--repeat N] [--samples N] [--json FILE]
     python benchmarks/bench_observer.py --against OTHER_CHECKOUT [--rounds N]

Measured (issue 25 item 3; ``--against`` a checkout of the code before the compiled record
kernel, 3 alternating rounds, two shared and loaded cores): compiled 400 µs/sample on the
five-bar (603 µs before, ×1.51) and 558 µs on the dyad (806 µs, ×1.44); numpy 5.4 and
4.6 ms. Fits started from each chain's previous estimate and stopped at 1 % steps
(``--against`` d15782b, 3 rounds): 280 → 227 µs on the five-bar (×1.23), 384 → 237 µs on
the dyad (×1.62). Not yet the ≤ 50 / 150 µs of a 1 kHz loop: see
docs/explanation/observer.md.

A stream is recorded once per case (compiled closed loop, ±10 % plant error, 17-bit
encoders with 2e-5 rad noise, velocity by differencing); the observer (window 0.25 s: the
dyad's study setting; the five-bar's study uses 0.15 s) is then fed ``--samples`` samples of it from the start of the first crossing's
approach (the windows restart where the branches meet: on the five-bar a median of 67
intervals in the fits made over the timed samples). The time per sample includes the DGM
branches (Python), the record kernel (terms, continuity, decision) and the window fits. The
compiled kernels are compiled (or loaded from the cache) before any timing.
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

from pkmcross.experiments.cases import TRIAL_SENSOR, recorded_stream
from pkmcross.observer.observer import ModeObserver


def stream(case, seed=0):
    """The recorded stream of ``case`` (experiments.cases.recorded_stream, the tests' too)."""
    return recorded_stream(case, seed)


def per_sample(obs, t, qm, vm, tp, k0, n):
    """Seconds per sample over samples k0 … k0+n (the observer fed from 0, untimed, first)."""
    obs.reset()
    for k in range(k0):
        obs.update(t[k], qm[k], vm[k], tp[k])
    t_start = time.perf_counter()
    for k in range(k0, k0 + n):
        obs.update(t[k], qm[k], vm[k], tp[k])
    return (time.perf_counter() - t_start) / n


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--json", default=None)
    ap.add_argument("--backends", default="numpy,compiled",
                    help="comma-separated backends to time (default numpy,compiled)")
    ap.add_argument("--against", default=None, metavar="WORKTREE",
                    help="also time the code of another checkout (its src/ first on the path, "
                    "its own numba cache), in alternating subprocess runs, and print both "
                    "medians and their ratio")
    ap.add_argument("--rounds", type=int, default=3,
                    help="alternating rounds with --against (default 3)")
    args = ap.parse_args(argv)
    if args.against:
        return compare(args)
    out = {"machine": platform.processor() or platform.machine(), "python":
           platform.python_version(), "repeat": args.repeat, "samples": args.samples,
           "cases": {}}
    for case, k0 in (("paper-table2", 250), ("lpjts-demo", 250)):
        model, ref, names, t, qm, vm, tp = stream(case)
        kind = getattr(ref, "kind", "type2")
        row = {}
        for backend in args.backends.split(","):
            obs = ModeObserver(model, 1000.0, kind=kind, sensor=TRIAL_SENSOR, parameters=names,
                               backend=backend)
            if backend == "compiled":          # compile / load the kernels
                per_sample(obs, t, qm, vm, tp, 5, 5)
            reps = [per_sample(obs, t, qm, vm, tp, k0, args.samples)
                    for _ in range(args.repeat)]
            row[backend] = {"median_us_per_sample": statistics.median(reps) * 1e6,
                            "runs_us": [r * 1e6 for r in reps]}
        if "numpy" not in row or "compiled" not in row:
            out["cases"][case] = row
            print(case + ": " + ", ".join(f"{b} {v['median_us_per_sample']:.0f} µs/sample"
                                          for b, v in row.items()))
            continue
        row["ratio_numpy_over_compiled"] = (row["numpy"]["median_us_per_sample"]
                                            / row["compiled"]["median_us_per_sample"])
        row["hypotheses"] = int(ModeObserver(model, 1000.0, kind=kind, noise_std=2e-5,
                                             parameters=names, backend="numpy")
                                .hypotheses(qm[k0]).__len__())
        out["cases"][case] = row
        print(f"{case}: {row['hypotheses']} hypotheses, window 0.25 s — numpy "
              f"{row['numpy']['median_us_per_sample']:.0f} µs/sample, compiled "
              f"{row['compiled']['median_us_per_sample']:.0f} µs/sample "
              f"(×{row['ratio_numpy_over_compiled']:.1f}); medians of {args.repeat} × "
              f"{args.samples} samples")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return out


def compare(args):
    """The compiled backend of this checkout and of ``--against``, in alternating runs (so
    that both see the same load), each run a subprocess of this script; prints per case the
    median over the runs of each side's median and their ratio."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    sides = {"this": here, "against": os.path.abspath(args.against)}
    runs = {k: [] for k in sides}
    for _ in range(args.rounds):
        for side, root in sides.items():
            env = dict(os.environ, PYTHONPATH=os.path.join(root, "src"),
                       NUMBA_CACHE_DIR=os.path.join(root, ".numba"))
            with tempfile.NamedTemporaryFile(suffix=".json", delete=False) as f:
                path = f.name
            subprocess.run([sys.executable, os.path.abspath(__file__), "--backends", "compiled",
                            "--repeat", str(args.repeat), "--samples", str(args.samples),
                            "--json", path], env=env, check=True, stdout=subprocess.DEVNULL)
            with open(path) as f:
                runs[side].append(json.load(f))
            os.unlink(path)
    out = {"machine": platform.processor() or platform.machine(), "rounds": args.rounds,
           "against": sides["against"], "cases": {}}
    for case in runs["this"][0]["cases"]:
        med = {side: statistics.median(r["cases"][case]["compiled"]["median_us_per_sample"]
                                       for r in runs[side]) for side in sides}
        out["cases"][case] = {"this_us": med["this"], "against_us": med["against"],
                              "ratio_against_over_this": med["against"] / med["this"],
                              "runs_this_us": [r["cases"][case]["compiled"]
                                               ["median_us_per_sample"] for r in runs["this"]],
                              "runs_against_us": [r["cases"][case]["compiled"]
                                                  ["median_us_per_sample"]
                                                  for r in runs["against"]]}
        print(f"{case}: compiled {med['this']:.0f} µs/sample here, {med['against']:.0f} "
              f"µs/sample in {sides['against']} (×{med['against'] / med['this']:.2f}); "
              f"medians of {args.rounds} alternating runs, each the median of {args.repeat} × "
              f"{args.samples} samples")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return out


if __name__ == "__main__":
    main()
