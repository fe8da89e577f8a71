"""The first ``pkmcross reproduce`` on a machine: wall and CPU time with an empty kernel
cache, the kernels compiled on two processes (the default) against one process
(``PKMCROSS_NO_PREPARE=1``), paired run by run; and the same command once the cache is warm.

Run: python benchmarks/bench_first_run.py [--repeat N] [--json FILE]
     python benchmarks/bench_first_run.py --generated [--repeat N] [--json FILE]

``--generated``: the first-run cost of the kernels generated from the declarations
(:mod:`pkmcross.model.derive_nb`) alone, in a new process with an empty ``NUMBA_CACHE_DIR``
and an empty ``PKMCROSS_DERIVED_DIR``: the sympy derivation, the source written, numba's
compilation of every kernel, for the four declared robots (one at a time, then in all);
and the same again with both caches warm.

Each run gets a new, empty ``NUMBA_CACHE_DIR`` (numba then neither reads nor writes the
cache beside the sources), a new, empty ``PKMCROSS_C_DIR`` (the C library built again), a
new, empty ``PKMCROSS_DERIVED_DIR`` (the numpy and numba modules derived from the
declarations again, as in a fresh clone) and a new output directory; the command is the
README's main job
(``pkmcross reproduce --out DIR``, the GIF included).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time


def run(cache_dir, out_dir, prepare=True):
    # an empty numba cache, an empty C library cache (the controllers' compiled step) and
    # an empty cache of the code derived from the declarations (numpy and numba modules), as
    # in a fresh clone
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, MPLBACKEND="Agg",
               PKMCROSS_C_DIR=os.path.join(cache_dir, "c"),
               PKMCROSS_DERIVED_DIR=os.path.join(cache_dir, "derived"))
    if not prepare:
        env["PKMCROSS_NO_PREPARE"] = "1"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "pkmcross.cli", "reproduce", "--out", out_dir],
                       env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"reproduce exited {p.returncode}:\n{p.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


_GEN = ("import sys, time\n"
        "from pkmcross.model.robots.declared import ALL\n"
        "from pkmcross.model.derive_nb import nb_module, compile_kernels\n"
        "for n in sys.argv[1:]:\n"
        "    t0 = time.perf_counter(); c0 = time.process_time()\n"
        "    compile_kernels(nb_module(ALL[n]))\n"
        "    print(n, time.perf_counter() - t0, time.process_time() - c0, flush=True)\n")


def run_generated(cache_dir, derived_dir, names):
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PKMCROSS_DERIVED_DIR=derived_dir)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", _GEN, *names], env=env, capture_output=True,
                       text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if p.returncode != 0:
        raise SystemExit(f"the generated kernels failed ({p.returncode}):\n{p.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    per = {ln.split()[0]: float(ln.split()[1]) for ln in p.stdout.splitlines()}
    return wall, cpu, per


def main_generated(a):
    from pkmcross.model.robots.declared import ALL
    names = sorted(ALL)
    rows: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeat):
            for n in names + ["all"]:
                which = names if n == "all" else [n]
                c, d = (os.path.join(tmp, f"{k}-{r}-{n}") for k in ("nb", "derived"))
                rows.setdefault(f"{n}, empty caches", []).append(run_generated(c, d, which)[:2])
                rows.setdefault(f"{n}, warm caches", []).append(run_generated(c, d, which)[:2])
    out = {k: {"wall_s_median": statistics.median(w for w, _ in v),
               "cpu_s_median": statistics.median(c for _, c in v), "runs": v}
           for k, v in rows.items()}
    print(f"generated kernels: a new process deriving and compiling them ({a.repeat} runs, "
          "medians; the process's start and imports included):")
    for k, v in out.items():
        print(f"  {k:34s} {v['wall_s_median']:6.1f} s wall  {v['cpu_s_median']:6.1f} s CPU")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", default=None)
    ap.add_argument("--generated", action="store_true",
                    help="the generated kernels' first-run cost alone (see the docstring)")
    a = ap.parse_args(argv)
    if a.generated:
        return main_generated(a)
    rows = {"two processes": [], "one process": [], "warm cache": []}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(a.repeat):
            for name, prep in (("two processes", True), ("one process", False)):
                cache = os.path.join(tmp, f"cache-{r}-{prep}")
                rows[name].append(run(cache, os.path.join(tmp, f"out-{r}-{prep}"), prep))
                print(f"  {name:14s} run {r + 1}: {rows[name][-1][0]:6.1f} s wall, "
                      f"{rows[name][-1][1]:6.1f} s CPU", file=sys.stderr)
            # the same cache again: nothing left to compile
            rows["warm cache"].append(run(cache, os.path.join(tmp, f"warm-{r}")))
    out = {}
    for name, v in rows.items():
        out[name] = {"wall_s_median": statistics.median(w for w, _ in v),
                     "cpu_s_median": statistics.median(c for _, c in v), "runs": v}
    ratios = [a_[0] / b[0] for a_, b in zip(rows["two processes"], rows["one process"])]
    out["wall_ratio_two_over_one_median"] = statistics.median(ratios)
    print(f"first reproduce, empty kernel cache ({a.repeat} paired runs, medians):")
    for name in rows:
        print(f"  {name:14s} {out[name]['wall_s_median']:6.1f} s wall  "
              f"{out[name]['cpu_s_median']:6.1f} s CPU")
    print(f"  wall time two processes / one process: {out['wall_ratio_two_over_one_median']:.2f}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
