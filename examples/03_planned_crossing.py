"""Plan the paper's A → B → A round trip (sec. 4.2, Table 2) automatically from the two poses
alone — crossing points, velocities, criterion-respecting accelerations (Table 1) and times
chosen to minimise the peak torque the degeneracy-free model predicts in Table 2's 1.4 s —
then track it on the Pinocchio plant and compare with the Table 2 preset.

Writes 03_candidates.png (the candidate crossings considered) and 03_planned_fig5.png.

Run: python examples/03_planned_crossing.py [OUT_DIR]
"""

import sys
from pathlib import Path

import numpy as np

from pkmcross import FiveBar
from pkmcross.cli.plan import candidates_figure, closed_loop_verifier
from pkmcross.control import SingularityCTC
from pkmcross.model.workspace import workspace_map
from pkmcross.planning.planner import plan_crossing_search, predicted_torque
from pkmcross.plants import PinocchioFiveBar
from pkmcross.reference import paper_table2
from pkmcross.simulation import simulate
from pkmcross.viz.plotting import fig5


def main(out="out/examples"):
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = FiveBar.ls2n()
    plan = plan_crossing_search(robot, (0.0, 0.15), (0.0, 0.02), round_trip=True, seed=0,
                                verify=closed_loop_verifier(robot))
    ref = plan.reference
    preset = float(np.max(np.abs(predicted_torque(paper_table2(robot))[1])))
    points = {"A": plan.poses[0], "B": plan.poses[1], "S": ref.crossings[0].point,
              "S2": ref.crossings[1].point}
    candidates_figure(plan, workspace_map(robot, points=points, n=300),
                      out / "03_candidates.png")
    res = simulate(PinocchioFiveBar(robot), SingularityCTC(robot, ref, 900, 60), ref)
    fig5(res, out / "03_planned_fig5.png")
    m = res.metrics
    print(f"planned in {plan.planning_time_s:.1f} s: predicted peak |tau| {plan.peak_torque:.3f} "
          f"N·m (Table 2 preset: {preset:.3f} N·m), {plan.duration_s:.3f} s; on Pinocchio: "
          f"{m['status']}, crossings {[c['success'] for c in m['crossings']]}, peak |tau| "
          f"{np.round(m['peak_abs_effort'], 3)} N·m")
    return 0 if m["all_crossings_succeeded"] and plan.peak_torque <= preset else 1


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
