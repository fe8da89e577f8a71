"""Speed of the C library's control step (issue 23): pkm_step called from C, and the
controllers' backend="c" called from Python, on the paper preset (Table 2, 1 kHz).

Run: python benchmarks/bench_c.py [--repeat N] [--json FILE] [--rt-cycles N]

* "from C": a C program (built here with the system compiler, -O2, against the export's
  static library) calls pkm_step on the 1,401 control instants of paper-table2 with the
  reference's joints plus seeded noise (1e-4 rad, 1e-3 rad/s), ``--repeat`` passes; each
  call is timed alone (clock_gettime CLOCK_MONOTONIC around it; the timer's own cost,
  measured on an empty pair, is printed and not subtracted); median, p99, p99.9 and max.
  Estimators desired and dgm; the dgm run is reset at the start of each pass; and the
  crossing law (CrossingCTC, offset bound 3°, desired estimator: docs/crossing.md).
* "from Python": ``ctrl.step(t, qa, qa_dot)`` of SingularityCTC(backend="c") after
  ``ctrl.prepare(1000)``: each call timed alone (perf_counter_ns; median and p99, the
  statistic of the C figure), and the mean per step over the 1,401 instants (median of
  ``--repeat`` passes: wall time, preemptions included); the numpy backend's loop mean in
  the same run for the ratio; and the binding's own ``CController.step`` (no controller
  plumbing; cffi when installed, else ctypes).
* ``--rt-cycles N``: also runs the export's examples/rt_loop for N periods at 1 kHz.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from pkmcross import robots
from pkmcross.control import SingularityCTC
from pkmcross.control.crossing import CrossingCTC
from pkmcross.deploy.build import find_compiler
from pkmcross.deploy.config import controller_data
from pkmcross.deploy.export import reference_rows, run_text, write_export

from bench_speed import median  # noqa: E402  (beside this script: one timing helper)

BENCH_C = r"""
#define _GNU_SOURCE
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "pkmcross.h"
static double ns(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1e9 + t.tv_nsec; }
static int cmp(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
int main(int argc, char **argv) {
    char err[256];
    pkm_controller *c = pkm_open(argv[1], err, sizeof err);
    if (!c) { fprintf(stderr, "%s\n", err); return 1; }
    int n = pkm_n_dof(c), reps = atoi(argv[3]);
    FILE *f = fopen(argv[2], "r"); char line[4096]; long rows = 0, cap = 4096;
    double *d = malloc(sizeof(double) * cap * (1 + 2 * n));
    while (fgets(line, sizeof line, f)) {
        if (line[0] == '#') continue;
        char *p = line, *e;
        for (int j = 0; j < 1 + 2 * n; j++) { d[rows * (1 + 2 * n) + j] = strtod(p, &e); p = e; }
        rows++;
    }
    fclose(f);
    long N = rows * reps; double *lat = malloc(sizeof(double) * N), tau[8], acc = 0, t0, t1;
    double empty[1000];
    for (int i = 0; i < 1000; i++) { t0 = ns(); t1 = ns(); empty[i] = t1 - t0; }
    qsort(empty, 1000, sizeof(double), cmp);
    long k = 0; int bad = 0;
    for (int r = 0; r < reps; r++) {
        pkm_reset(c);
        for (long i = 0; i < rows; i++) {
            const double *row = d + i * (1 + 2 * n);
            t0 = ns();
            bad += pkm_step(c, row[0], row + 1, row + 1 + n, tau) != 0;
            t1 = ns();
            lat[k++] = t1 - t0; acc += tau[0];
        }
    }
    qsort(lat, N, sizeof(double), cmp);
    printf("{\"calls\": %ld, \"median_us\": %.4f, \"p99_us\": %.4f, \"p999_us\": %.4f, "
           "\"max_us\": %.4f, \"timer_us\": %.4f, \"refused\": %d, \"checksum\": %.6g}\n",
           N, lat[N / 2] / 1e3, lat[(long)(0.99 * N)] / 1e3, lat[(long)(0.999 * N)] / 1e3,
           lat[N - 1] / 1e3, empty[500] / 1e3, bad, acc);
    pkm_close(c);
    return 0;
}
"""




def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeat", type=int, default=20)
    ap.add_argument("--json", default=None)
    ap.add_argument("--rt-cycles", type=int, default=0)
    a = ap.parse_args(argv)
    entry = robots.get("five-bar")
    m = entry.build()
    ref = entry.preset(m)
    rate = 1000.0
    t0, rows, t = reference_rows(ref, rate)
    tab = ref.tabulate(t)
    rng = np.random.default_rng(0)
    qa = tab.qa + rng.normal(0, 1e-4, tab.qa.shape)
    qd = tab.qa_dot + rng.normal(0, 1e-3, tab.qa.shape)
    cc = find_compiler()
    out = {"machine": platform.platform(), "python": platform.python_version(),
           "compiler": subprocess.run([cc, "--version"], capture_output=True,
                                      text=True).stdout.splitlines()[0],
           "load_average": list(map(float, Path("/proc/loadavg").read_text().split()[:3])),
           "repeat": a.repeat, "samples": len(t)}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for est in ("desired", "dgm", "crossing"):
            ctrl = (CrossingCTC(m, ref, 900.0, 60.0, offset_bound=np.radians(3.0),
                                backend="numpy") if est == "crossing" else
                    SingularityCTC(m, ref, 900.0, 60.0, estimator=est, backend="numpy"))
            d = write_export(tmp / est, controller_data(ctrl), rate, t0, rows,
                             run=run_text(t, qa, qd))
            subprocess.run(["make", "-C", str(d), f"CC={cc}"], check=True, capture_output=True)
            (tmp / "bench.c").write_text(BENCH_C)
            exe = tmp / f"bench_{est}"
            subprocess.run([cc, "-std=c99", "-O2", "-I", str(d / "include"), str(tmp / "bench.c"),
                            str(d / "libpkmcross.a"), "-lm", "-o", str(exe)], check=True)
            r = subprocess.run([str(exe), str(d / "controller.pkm"), str(d / "examples/run.txt"),
                                str(a.repeat)], capture_output=True, text=True, check=True)
            out[f"c_step_{est}"] = json.loads(r.stdout)
            if a.rt_cycles and est == "desired":
                r = subprocess.run([str(d / "examples/rt_loop"), str(d / "controller.pkm"),
                                    str(d / "examples/run.txt"), str(a.rt_cycles)],
                                   capture_output=True, text=True)
                out["rt_loop"] = r.stdout
    for est in ("desired", "dgm"):
        for backend in ("c", "numpy"):
            ctrl = SingularityCTC(m, ref, 900.0, 60.0, estimator=est, backend=backend)
            ctrl.prepare(rate)

            def run():
                ctrl.reset()
                for k in range(len(t)):
                    ctrl.step(t[k], qa[k], qd[k])
            out[f"python_{backend}_{est}_us"] = median(run, a.repeat if backend == "c"
                                                            else max(3, a.repeat // 5)) / len(t) * 1e6
        ctrl = SingularityCTC(m, ref, 900.0, 60.0, estimator=est, backend="c")
        ctrl.prepare(rate)
        h = ctrl._fast.c
        out["binding"] = h.binding
        tl, ql, dl = t.tolist(), [np.array(r) for r in qa], [np.array(r) for r in qd]
        clock = time.perf_counter_ns
        for name, fn in (("ctrl", ctrl.step), ("binding", h.step)):
            per = []
            for _ in range(a.repeat):
                ctrl.reset()
                for k in range(len(t)):
                    t0 = clock()
                    fn(tl[k], ql[k], dl[k])
                    per.append(clock() - t0)
            per.sort()
            out[f"python_{name}_{est}_per_call"] = {
                "median_us": per[len(per) // 2] / 1e3, "p99_us": per[int(0.99 * len(per))] / 1e3}

        def raw():
            h.reset()
            for k in range(len(t)):
                h.step(t[k], qa[k], qd[k])
        out[f"python_binding_{est}_us"] = median(raw, a.repeat) / len(t) * 1e6
    for est in ("desired", "dgm", "crossing"):
        c = out[f"c_step_{est}"]
        print(f"pkm_step from C, {est:7s}: median {c['median_us']:.3f} µs, p99 {c['p99_us']:.3f}, "
              f"p99.9 {c['p999_us']:.3f}, max {c['max_us']:.1f} µs over {c['calls']} calls "
              f"(timer pair {c['timer_us'] * 1e3:.0f} ns)")
    for est in ("desired", "dgm"):
        pc, pn, pb = (out[f"python_{b}_{est}_us"] for b in ("c", "numpy", "binding"))
        pcm = out[f"python_ctrl_{est}_per_call"]
        pbm = out[f"python_binding_{est}_per_call"]
        print(f"from Python, {est:7s}: ctrl.step backend='c' per call median "
              f"{pcm['median_us']:.2f} µs (p99 {pcm['p99_us']:.2f}), loop mean {pc:.2f} µs; "
              f"binding ({out['binding']}) median {pbm['median_us']:.2f} µs, loop mean "
              f"{pb:.2f} µs; backend='numpy' loop mean {pn:.1f} µs (numpy/c = {pn / pc:.0f}x)")
    if "rt_loop" in out:
        print(out["rt_loop"], end="")
    print(f"load average {out['load_average']}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
