"""Planning crossings: the automatic planner. It stands on the controller (its torque
prediction is the degeneracy-free inverse dynamic model stepped on the reference, eq. 54
with zero error), so it sits above ``control``, not in ``reference``."""

from pkmcross.planning.planner import plan_crossing_auto, plan_crossing_search, predicted_torque

__all__ = ["plan_crossing_auto", "plan_crossing_search", "predicted_torque"]
