"""The compiled (numba) loop calling the C step (issue 23, item 5): what it costs, per step
and per sample of the whole loop, and a first run's cost. Medians in one run.

Run: python benchmarks/bench_cloop.py [--repeat N] [--passes P] [--first-run R] [--json FILE]

Until the retirement of the numba controller kernels (issue 23) this benchmark measured them
beside the C step, in the same run: that was the retirement's condition (the figures are in
docs/deploy.md). The kernels are gone; a before/after comparison runs this script of an
earlier commit (e.g. b59f734) beside this one.

* per step inside a numba loop, on the 1 kHz grid of each preset (paper-table2 five-bar,
  lpjts-demo dyad, rpr-crossing 3-RPR), SingularityCTC (900, 60), estimators desired and
  dgm, readings = the reference's joints + seeded noise (1e-4 rad, 1e-3 rad/s):
  ``pkm_step_desired`` + ``pkm_diagnostics`` + ``pkm_estimate`` called through their
  addresses (:mod:`pkmcross.deploy.call_nb`) with the reference sample of the row; a median
  of ``--repeat`` runs of ``--passes`` passes over the grid, per step;
* the whole compiled closed loop (``simulate``: plant, sensor, controller), µs per sample;
* first-run cost (fresh processes): the first steps of four controllers (singular desired +
  dgm, classic, pd — prepared at 1 kHz, one step_diag each) with empty ``NUMBA_CACHE_DIR``
  and ``PKMCROSS_C_DIR`` (building the C library, five-bar model); wall and CPU (the
  process's and its children's: the C compiler), median of ``--first-run`` runs; the
  reference's own kernels are compiled before the clock starts;
* the C step against the numpy oracle on those noisy readings (every sample, the
  controllers' ``step`` after ``prepare``): max relative torque difference;
* the diagnostics the loop records, and which ``pkm_diagnostics`` / ``pkm_estimate`` give.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import numba as nb
import numpy as np

from pkmcross import robots
from pkmcross.control import SingularityCTC
from pkmcross.deploy import file as F
from pkmcross.deploy.binding import N_DIAG
from pkmcross.deploy.call_nb import addresses, c_diagnostics, c_estimate, c_step
from pkmcross.simulation.loop import control_grid

from bench_speed import median  # noqa: E402  (beside this script: one timing helper)


@nb.njit(cache=False)
def _c_loop(fs, fd, fe, h, rows, qa, qad, t, reps, taus):
    n = qa.shape[1]
    tau = np.empty(n)
    dg = np.empty(N_DIAG)
    x = np.empty(n)
    xd = np.empty(n)
    acc = 0.0
    for _ in range(reps):
        for k in range(t.shape[0]):
            c_step(fs, h, t[k], qa[k], qad[k], rows[k], tau)
            c_diagnostics(fd, h, dg)
            c_estimate(fe, h, x, xd)
            acc += tau[0] + dg[0] + x[0]
            for i in range(n):
                taus[k, i] = tau[i]
    return acc


def _noisy_case(case):
    """(mechanism, reference, 1 kHz grid, its table, readings qa, q̇a): the preset's reference
    with seeded noise (1e-4 rad, 1e-3 rad/s)."""
    entry = robots.by_case(case)
    m = entry.build()
    ref = entry.preset(m)
    grid = control_grid(ref, 1000.0)
    tab = ref.tabulate(grid)
    rng = np.random.default_rng(0)
    qa = np.ascontiguousarray(tab.qa + rng.normal(size=tab.qa.shape) * 1e-4)
    qad = np.ascontiguousarray(tab.qa_dot + rng.normal(size=tab.qa.shape) * 1e-3)
    return m, ref, grid, tab, qa, qad


def per_step(case, est, repeat, passes):
    m, ref, grid, tab, qa, qad = _noisy_case(case)
    N, n = qa.shape
    out = {}
    cc = SingularityCTC(m, ref, 900, 60, estimator=est, backend="c")._fast
    crows = np.ascontiguousarray(F.table_rows(tab))
    fs, fd, fe = addresses(cc.lib.lib)
    h = cc.c._h.value
    tau_c = np.zeros((N, n))

    def c_run(reps):
        cc.reset()
        return _c_loop(fs, fd, fe, h, crows, qa, qad, grid, reps, tau_c)
    c_run(1)
    out["C"] = median(lambda: c_run(passes), repeat) / (passes * N) * 1e6
    return out


_COMPILE = r"""
import json, resource, time
t0 = time.perf_counter(); c0 = resource.getrusage(resource.RUSAGE_SELF)
from pkmcross import robots
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.simulation.loop import control_grid
entry = robots.by_case("paper-table2"); m = entry.build(); ref = entry.preset(m)
tab = ref.tabulate(control_grid(ref, 1000.0))
t1 = time.perf_counter(); c1 = resource.getrusage(resource.RUSAGE_SELF)
backend = "{backend}"
ctrls = [SingularityCTC(m, ref, 900, 60, backend=backend),
         SingularityCTC(m, ref, 900, 60, estimator="dgm", backend=backend),
         ClassicalCTC(m, ref, 900, 60, backend=backend), PDFriction(m, ref, 12.0, 0.8, backend=backend)]
for c in ctrls:
    assert c.backend == backend, (c, c.backend)
    c.prepare(1000.0)
    c.step_diag(float(tab.t[5]), tab.qa[5], tab.qa_dot[5])
t2 = time.perf_counter(); c2 = resource.getrusage(resource.RUSAGE_SELF)
c3 = resource.getrusage(resource.RUSAGE_CHILDREN)     # the C compiler (backend="c")
cpu = lambda a, b: (b.ru_utime + b.ru_stime) - (a.ru_utime + a.ru_stime)
print(json.dumps({{"setup_wall_s": t1 - t0, "wall_s": t2 - t1,
                  "cpu_s": cpu(c1, c2) + c3.ru_utime + c3.ru_stime}}))
"""


def oracle(case, est):
    """max |τ_c − τ_numpy| / max |τ_numpy| over the grid (noisy readings)."""
    m, ref, grid, tab, qa, qad = _noisy_case(case)
    taus = {}
    for b in ("numpy", "c"):
        c = SingularityCTC(m, ref, 900, 60, estimator=est, backend=b)
        c.prepare(1000.0)
        c.reset()
        taus[b] = np.array([c.step(float(grid[k]), qa[k], qad[k]) for k in range(len(grid))])
    sc = np.abs(taus["numpy"]).max()
    return {"c": float(np.abs(taus["c"] - taus["numpy"]).max() / sc)}


def whole_loop(case, est, repeat):
    """µs per sample of the whole compiled closed loop (KKT plant, 17-bit encoders with noise,
    velocity by differencing: the trials' sensor, seed 3) with the C step (each simulate()
    tabulates what it needs, as a run does): medians."""
    from pkmcross.experiments.cases import TRIAL_SENSOR
    from pkmcross.simulation import simulate
    entry = robots.by_case(case)
    m = entry.build()
    ref = entry.preset(m)
    plant = entry.plant("kkt", m)
    out = {}
    for b in ("c",):
        c = SingularityCTC(m, ref, 900, 60, estimator=est, backend=b)
        r = simulate(plant, c, ref, sensor=TRIAL_SENSOR, rng=3)
        assert r.config["loop"] == "compiled" and r.config["backend"] == b, r.config
        out[b] = median(lambda: simulate(plant, c, ref, sensor=TRIAL_SENSOR, rng=3),
                        repeat) / r.n_valid * 1e6
    return out


def first_run(backend, runs):
    """Wall and CPU (s) of the controllers' first steps in a fresh process with empty caches."""
    res = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory() as nc, tempfile.TemporaryDirectory() as cd:
            env = dict(os.environ, NUMBA_CACHE_DIR=nc, PKMCROSS_C_DIR=cd)
            r = subprocess.run([sys.executable, "-c", _COMPILE.format(backend=backend)],
                               env=env, capture_output=True, text=True)
            if r.returncode:
                raise RuntimeError(r.stderr)
            res.append(json.loads(r.stdout.strip().splitlines()[-1]))
    return {k: statistics.median(x[k] for x in res) for k in res[0]}


#: the loop's per-sample record from the controller, and where the C library gives it
DIAGNOSTICS = {"sigma": "pkm_diagnostics[0]", "sigma_s": "pkm_diagnostics[1]",
               "sigma_p": "pkm_diagnostics[2]", "sigma_sp": "pkm_diagnostics[3]",
               "inv_kappa_A": "pkm_diagnostics[4]", "inv_kappa_Jd": "pkm_diagnostics[5]",
               "branch": "pkm_diagnostics[6]", "ctrl_flags": "pkm_diagnostics[7] (+ held)",
               "x_est": "pkm_estimate x", "tau_cmd": "pkm_step tau",
               "criterion_residual": "pkm_diagnostics[9]"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--first-run", type=int, default=3, help="fresh-process runs (0: skip)")
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = {"machine": platform.platform(), "numba": nb.__version__,
           "load_average": list(map(float, open("/proc/loadavg").read().split()[:3])),
           "repeat": a.repeat, "passes": a.passes, "per_step_us": {}}
    print(f"per step inside a numba loop [us], medians of {a.repeat} x {a.passes} passes")
    for case in ("paper-table2", "lpjts-demo", "rpr-crossing"):
        for est in ("desired", "dgm"):
            r = per_step(case, est, a.repeat, a.passes)
            out["per_step_us"][f"{case}, {est}"] = r
            print(f"  {case:13s} {est:8s} C {r['C']:7.3f}")
    out["whole_loop_us"] = {}
    print(f"the whole compiled closed loop per sample [us] (plant included), medians of {a.repeat}")
    for case in ("paper-table2", "lpjts-demo", "rpr-crossing"):
        for est in ("desired", "dgm"):
            r = whole_loop(case, est, a.repeat)
            out["whole_loop_us"][f"{case}, {est}"] = r
            print(f"  {case:13s} {est:8s} C step {r['c']:7.1f}")
    out["oracle"] = {}
    for case in ("paper-table2", "lpjts-demo", "rpr-crossing"):
        for est in ("desired", "dgm"):
            r = oracle(case, est)
            out["oracle"][f"{case}, {est}"] = r
            print(f"  vs numpy, {case:13s} {est:8s} max rel. dtau: c {r['c']:.1e}")
    if a.first_run:
        out["first_run"] = {b: first_run(b, a.first_run) for b in ("c",)}
        for b, r in out["first_run"].items():
            print(f"first steps of 4 controllers, empty caches, backend={b!r}: wall "
                  f"{r['wall_s']:.2f} s, CPU {r['cpu_s']:.2f} s (median of {a.first_run})")
    out["diagnostics"] = DIAGNOSTICS
    print("loop record from the controller -> C source: " + "; ".join(
        f"{k}: {v or 'MISSING'}" for k, v in DIAGNOSTICS.items()))
    out["load_average_end"] = list(map(float, open("/proc/loadavg").read().split()[:3]))
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
