"""Plan a crossing on your own five-bar: a wider geometry (base 0.20 m, proximal 0.12 m, distal
0.15 m), crossing the top of its type 2 locus with a criterion-respecting acceleration
(Table 1, eq. 59), then track it with the singularity-robust controller.

Run: python examples/02_custom_crossing.py [OUT_DIR]
"""

import sys
from pathlib import Path

import numpy as np

from pkmcross import FiveBar
from pkmcross.control import SingularityCTC
from pkmcross.plants import PinocchioFiveBar
from pkmcross.reference import plan_crossing
from pkmcross.simulation import simulate
from pkmcross.viz.plotting import fig5


def main(out="out/examples"):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = FiveBar(A11=(-0.10, 0.0), A21=(0.10, 0.0), l11=0.12, l12=0.15, l21=0.12, l22=0.15,
                    zz11=0.02, zz21=0.02, m3=0.5, fs=(0.2, 0.2))
    wm = robot.working_mode_default
    locus = np.concatenate(robot.type2_locus(wm))
    top = locus[np.argmax(locus[:, 1])]
    xs, _ = robot.nearest_singular(top, wm)
    ref = plan_crossing(robot, [dict(x_start=(xs[0], xs[1] + 0.06), x_end=(xs[0], xs[1] - 0.06),
                                     x_s=xs, xd_s=(0.0, -0.3), xdd_s=(1.0, 0.0), t0=0.0,
                                     t_si=0.3, t_s=0.4, t_so=0.5, tf=0.8)], design=True)
    c = ref.crossings[0]
    print(f"crossing at t = {c.t_s:.3f} s, x = {np.round(c.point, 4)} m, criterion residual "
          f"{c.criterion_residual:.1e}, mode {c.assembly_mode_before:+d} -> {c.assembly_mode_after:+d}")
    res = simulate(PinocchioFiveBar(robot), SingularityCTC(robot, ref, 900, 60), ref)
    fig5(res, out / "02_custom_crossing.png")
    m = res.metrics
    print(f"status {m['status']}, crossed {m['all_crossings_succeeded']}, "
          f"peak |tau| {np.round(m['peak_abs_effort'], 3)} N·m")
    return 0 if m["all_crossings_succeeded"] else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
