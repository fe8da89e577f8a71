"""Reproduce paper Fig. 5 (torques, σ and σ_s, joint errors on the Table 2 round trip) with the
library API, on a plant whose end-effector is 20 % heavier than the controller's model.

Run: python examples/01_paper_fig5.py [OUT_DIR]
"""

import sys
from pathlib import Path

from pkmcross import FiveBar
from pkmcross.control import SingularityCTC
from pkmcross.plants import PinocchioFiveBar
from pkmcross.reference import paper_table2
from pkmcross.simulation import simulate
from pkmcross.viz.plotting import fig5


def main(out="out/examples"):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = FiveBar.ls2n()
    ref = paper_table2(robot)
    ctrl = SingularityCTC(robot, ref, kp=900, kd=60, eps=0.1, eps_s=0.1)
    plant = PinocchioFiveBar(robot.replace(m3=1.2 * robot.m3))
    res = simulate(plant, ctrl, ref, rate_hz=1000)
    fig5(res, out / "01_fig5_heavier_payload.png")
    m = res.metrics
    print(f"status {m['status']}, crossings {[c['success'] for c in m['crossings']]}, "
          f"peak |tau| {m['peak_abs_effort']} N·m, peak error {m['peak_error']} rad")
    return 0 if m["all_crossings_succeeded"] else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
