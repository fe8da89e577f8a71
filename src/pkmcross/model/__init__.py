"""Mechanism models: the generic interface and concrete mechanisms."""

from pkmcross.model.mechanism import Dynamics, Kinematics, Mechanism, State
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.model.robots.three_rpr.model import ThreeRPR

__all__ = ["Mechanism", "State", "Kinematics", "Dynamics", "FiveBar", "FiveBarDyad", "ThreeRPR"]
