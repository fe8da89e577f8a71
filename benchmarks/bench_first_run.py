"""The first ``pkmcross reproduce`` on a machine: wall and CPU time with an empty kernel
cache, the kernels compiled on two processes (the default) against one process
(``PKMCROSS_NO_PREPARE=1``), paired run by run; and the same command once the cache is warm.

Run: python benchmarks/bench_first_run.py [--repeat N] [--json FILE]

Each run gets a new, empty ``NUMBA_CACHE_DIR`` (numba then neither reads nor writes the
cache beside the sources) and a new output directory; the command is the README's main job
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
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, MPLBACKEND="Agg")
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


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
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
