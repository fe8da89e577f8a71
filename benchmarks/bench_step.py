"""Cost of one control step and one plant step (median of repeated timings, µs).

Run: python benchmarks/bench_step.py [--repeat N]
Reports medians and the ratios that matter: control step vs the 1 kHz budget (1000 µs),
singular vs classical controller, plant RK4 step vs forward-dynamics call.
"""

import argparse
import statistics
import time

import numpy as np

from pkmcross import FiveBar
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.plants import KKTFiveBar, PinocchioFiveBar
from pkmcross.trajectory import paper_table2


def median_us(fn, items, repeat):
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for it in items:
            fn(*it)
        runs.append((time.perf_counter() - t0) / len(items) * 1e6)
    return statistics.median(runs)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args(argv)
    robot = FiveBar.ls2n()
    ref = paper_table2(robot)
    ts = np.linspace(0, 1.4, 400)
    samples = [(t, *ref.joint(t)[:2]) for t in ts]
    rows = {}
    for name, ctrl in (("singular", SingularityCTC(robot, ref, 900, 60)),
                       ("singular (dgm estimator)", SingularityCTC(robot, ref, 900, 60, estimator="dgm")),
                       ("classic", ClassicalCTC(robot, ref, 900, 60)),
                       ("pd", PDFriction(robot, ref, 12.0, 0.8))):
        ctrl.reset()
        rows[name] = median_us(ctrl.step, samples, args.repeat)
    P, K = PinocchioFiveBar(robot), KKTFiveBar(robot)
    x0, q0 = ref.cartesian(0.2)[0], ref.joint(0.2)[0]
    zp, zk = P.initial_state(x0, q0), K.initial_state(x0, q0)
    tau = np.array([0.3, -0.2])
    rows["plant: Pinocchio forward dynamics"] = median_us(P.derivative, [(zp, tau)] * 200, args.repeat)
    rows["plant: Pinocchio RK4 step (1e-4 s)"] = median_us(lambda z, u: P.step(z, u, 1e-4),
                                                          [(zp, tau)] * 100, args.repeat)
    rows["plant: KKT RK4 step (1e-4 s)"] = median_us(lambda z, u: K.step(z, u, 1e-4),
                                                    [(zk, tau)] * 100, args.repeat)
    print(f"median of {args.repeat} runs, µs per call")
    for k, v in rows.items():
        print(f"  {k:<38s} {v:9.1f}")
    print(f"  singular / classic step ratio          {rows['singular'] / rows['classic']:9.2f}")
    print(f"  singular step / 1 kHz budget           {rows['singular'] / 1000:9.2f}")
    print(f"  Pinocchio RK4 / forward dynamics       "
          f"{rows['plant: Pinocchio RK4 step (1e-4 s)'] / rows['plant: Pinocchio forward dynamics']:9.2f}")


if __name__ == "__main__":
    main()
