"""Cost of the encoder-only (``dgm``) estimator's reading rule on every preset: the numpy
estimate and the C step called from Python, in one run; and how often the rule's second
Newton start fires.

Run: python benchmarks/bench_dgm.py [--repeat N] [--stride K] [--json FILE] [CASE ...]

Each preset's reference is sampled at 1 kHz from its start to its end; the encoder readings
are the reference's joints plus seeded noise (1e-4 rad or m, 1e-3 per s on the velocities).
* numpy: ``DGMEstimator.estimate`` on every ``--stride``-th sample (the estimator fed the
  reference's state as its prediction source), ms per call, with the Newton solves per
  sample counted (1 platform + 1 passive when no second start fires);
* C: ``SingularityCTC(..., estimator="dgm", backend="c").step`` after ``prepare(1000)``,
  µs per step, the median of ``--repeat`` passes over all the samples (the binding's call
  from Python included; ``benchmarks/bench_c.py`` times ``pkm_step`` from C). The numba
  controller kernels this benchmark also timed until issue 23 retired them are gone (the
  compiled step is the C one).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time

import numpy as np

from pkmcross.control import SingularityCTC
from pkmcross.control import estimators as E
from pkmcross.core.errors import InputError
from pkmcross.experiments.cases import CASES, ExperimentConfig, case_model_and_reference


def readings(case, seed=3):
    m, ref = case_model_and_reference(ExperimentConfig(case=case))
    ts = np.arange(ref.t_start, ref.t_end, 1e-3)
    rng = np.random.default_rng(seed)
    states = [ref.state(float(t)) for t in ts]
    qa = np.array([s.qa for s in states]) + rng.normal(size=(len(ts), m.n_dof)) * 1e-4
    qad = np.array([s.qa_dot for s in states]) + rng.normal(size=(len(ts), m.n_dof)) * 1e-3
    return m, ref, ts, states, qa, qad


def numpy_estimate(m, ts, states, qa, qad, stride):
    """(ms per estimate, Newton solves per estimate)."""
    count = [0]
    newton = E._newton

    def counting(F, z, W):
        count[0] += 1
        return newton(F, z, W)

    E._newton = counting
    try:
        est = E.DGMEstimator(m)
        ks = range(0, len(ts), stride)
        t0 = time.perf_counter()
        for k in ks:
            est.estimate(float(ts[k]), qa[k], qad[k], states[k])
        sec = (time.perf_counter() - t0) / len(ks)
    finally:
        E._newton = newton
    return 1e3 * sec, count[0] / len(ks)


def step_us(m, ref, ts, qa, qad, backend, repeat):
    ctrl = SingularityCTC(m, ref, 900, 60, estimator="dgm", backend=backend)
    ctrl.prepare(1000.0)
    rows = [(float(t), a, b) for t, a, b in zip(ts, qa, qad)]

    def run():
        ctrl.reset()
        for t, a, b in rows:
            ctrl.step(t, a, b)
    run()
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        run()
        runs.append(time.perf_counter() - t0)
    return 1e6 * statistics.median(runs) / len(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("cases", nargs="*", default=list(CASES))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--stride", type=int, default=5)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = {"machine": platform.platform(), "repeat": a.repeat, "stride": a.stride, "cases": {}}
    for case in a.cases:
        m, ref, ts, states, qa, qad = readings(case)
        ms, solves = numpy_estimate(m, ts, states, qa, qad, a.stride)
        row = {"numpy_ms": ms, "newton_solves_per_sample": solves}
        for b in ("c",):
            try:
                row[f"{b}_us"] = step_us(m, ref, ts, qa, qad, b, a.repeat)
            except InputError as e:
                row[f"{b}_us"] = None
                row[f"{b}_missing"] = str(e).splitlines()[0]
        out["cases"][case] = row
        fmt = lambda v: "–" if v is None else f"{v:.1f} µs"  # noqa: E731
        print(f"{case:14s} numpy {ms:6.2f} ms ({solves:.2f} solves/sample) | "
              f"C from Python {fmt(row['c_us'])}",
              flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
