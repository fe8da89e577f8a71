"""The compiled mechanism kernels before and after a change, in one process, alternating:
the ``mechanism_nb`` dispatch of another revision (``--before SRC``: its ``src`` folder, e.g.
the hand-written kernels of d08ed6b) against this checkout's (the kernels generated from the
declarations), each kernel called as the compiled code calls it, ``(mid, p, ...)``.

Run: git worktree add /tmp/before d08ed6b
     python benchmarks/bench_kernels_ab.py --before /tmp/before/src [--repeat N] [--json FILE]

ns per call: for each kernel, ``--repeat`` pairs (before, after, alternating) of 200 preset
states × 50 sweeps; the figure is the median, the ratio before/after the median of the pairs'
ratios (> 1: this checkout is faster). Robots: the five-bar (paper-table2), the dyad
(lpjts-demo), the 3-RPR (rpr-crossing). The before revision's kernel modules are loaded from
its files under other module names; its numba cache sits beside them.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import statistics
import sys
import time
from pathlib import Path

import numba as nb
import numpy as np

from bench_speed import _SIG, _sweep, kernel_inputs

_OLD = ("five_bar", "five_bar_dyad", "three_rpr")


def load_before(src: Path):
    """The other revision's mechanism_nb (with its robots' kernel modules) as a module."""
    src = Path(src)
    for name in _OLD:
        full = f"pkmcross.model.robots.{name}.model_nb"
        path = src / "pkmcross" / "model" / "robots" / name / "model_nb.py"
        if not path.is_file():
            raise SystemExit(f"--before {src}: no {path.relative_to(src)} (a revision with the "
                             "hand-written kernels, e.g. d08ed6b, is expected)")
        spec = importlib.util.spec_from_file_location(full, path)
        mod = importlib.util.module_from_spec(spec)
        sys.modules[full] = mod
        spec.loader.exec_module(mod)
    path = src / "pkmcross" / "model" / "mechanism_nb.py"
    spec = importlib.util.spec_from_file_location("_before_mechanism_nb", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod            # (numba's cache rebuilds kernels by module name)
    spec.loader.exec_module(mod)
    return mod


def _time(sweep, args, sweeps):
    t0 = time.perf_counter()
    sweep(*args, sweeps)
    return time.perf_counter() - t0


def rows(before, repeat):
    from pkmcross.model import FiveBar, FiveBarDyad, ThreeRPR
    from pkmcross.model import mechanism_nb as after
    from pkmcross.reference import lpjts_demo, paper_table2, rpr_crossing
    cases = (("five_bar", FiveBar.ls2n(), paper_table2),
             ("five_bar_dyad", FiveBarDyad.lpjts_demo(), lpjts_demo),
             ("three_rpr", ThreeRPR.ipc(), rpr_crossing))
    out, ratios = {}, {}
    sweeps = 50
    for name, mech, preset in cases:
        ref = preset(mech)
        states, arr, shapes = kernel_inputs(mech, ref)
        sides = []
        for mk in (before, after):
            mid, p = mk.spec(mech)
            sides.append((mk, mid, p))
        for kind in _SIG:
            ins, outs = _SIG[kind]
            ins_a = [arr[a] if a != "v_c" else 0.0 for a in ins.split()]
            runs = []
            for mk, mid, p in sides:
                outs_a = [np.empty(shapes[o]) for o in outs.split()]
                sweep = _sweep(getattr(mk, kind), kind)
                args = (mid, p, *ins_a, *outs_a)
                sweep(*args, 1)
                runs.append((sweep, args))
            pairs = [[_time(sw, a, sweeps) for sw, a in runs] for _ in range(repeat)]
            per = len(states) * sweeps
            for k, label in enumerate(("before", "after")):
                out[f"{name} {kind} [ns], {label}"] = (
                    statistics.median(p[k] for p in pairs) / per * 1e9)
            ratios[f"{name} {kind}: before / after"] = statistics.median(
                p[0] / p[1] for p in pairs)
    return out, ratios


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--before", required=True, type=Path,
                    help="the src folder of the revision to compare with")
    ap.add_argument("--repeat", type=int, default=9)
    ap.add_argument("--json", metavar="FILE")
    a = ap.parse_args(argv)
    before = load_before(a.before)
    figs, ratios = rows(before, a.repeat)
    for k, v in figs.items():
        print(f"  {k:70s} {v:9.1f}")
    for k, v in ratios.items():
        print(f"  ratio {k:64s} {v:5.2f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"repeat": a.repeat, "before": str(a.before),
                                            "numba": nb.__version__, "figures": figs,
                                            "ratios": ratios}, indent=1))


if __name__ == "__main__":
    main()
