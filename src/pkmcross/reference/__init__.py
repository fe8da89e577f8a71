"""Reference motions through singularities: one interface (:class:`Reference`), crossing
references (eq. 61 with quintic blends), LPJTS contact references and presets. The automatic
crossing planner is :mod:`pkmcross.planning` (it stands on the controller)."""

from pkmcross.reference.base import (Crossing, Reference, ReferenceTable, TrajectoryError,
                                     check_path)
from pkmcross.reference.contact import (ContactSegment, ContactTrajectory, passive_effort,
                                        plan_contact, required_phi_ddot)
from pkmcross.reference.crossing import (CrossingSegment, CrossingTrajectory, criterion_at,
                                         design_acceleration, plan_crossing)
from pkmcross.reference.presets import PRESETS, TABLE2, lpjts_demo, paper_table2, rpr_crossing

__all__ = ["Reference", "ReferenceTable", "Crossing", "TrajectoryError", "check_path",
           "CrossingSegment", "CrossingTrajectory", "plan_crossing", "design_acceleration",
           "criterion_at", "ContactSegment", "ContactTrajectory", "plan_contact",
           "required_phi_ddot", "passive_effort", "PRESETS", "TABLE2", "paper_table2",
           "lpjts_demo", "rpr_crossing"]

_PLANNING = ("plan_crossing_auto", "plan_crossing_search", "predicted_torque")


def __getattr__(name):
    # the planner's names were here before the layers (issue 21): one release of aliases
    if name in _PLANNING:
        import warnings
        warnings.warn(f"pkmcross.reference.{name} (pkmcross.trajectory.{name}) moved to "
                      f"pkmcross.planning.{name}", DeprecationWarning, stacklevel=2)
        from pkmcross import planning
        return getattr(planning, name)
    raise AttributeError(f"module 'pkmcross.reference' has no attribute {name!r}")
