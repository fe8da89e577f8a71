"""Plants: physics the controller did not write (Pinocchio), and the KKT systems that are
their fast second formulations.

Pinocchio is imported only when a Pinocchio plant is asked for (``pkmcross[sim]``), so the
controllers and the KKT plants work without it.
"""

from pkmcross.plants.base import Plant
from pkmcross.plants.kkt import KKTFiveBar, KKTPlant, kkt_plant

__all__ = ["Plant", "KKTFiveBar", "KKTPlant", "kkt_plant", "PinocchioFiveBar",
           "PinocchioFiveBarDyad", "PinocchioThreeRPR"]


def __getattr__(name):
    if name == "PinocchioFiveBar":
        from pkmcross.plants.pinocchio_five_bar import PinocchioFiveBar
        return PinocchioFiveBar
    if name == "PinocchioFiveBarDyad":
        from pkmcross.plants.pinocchio_five_bar_dyad import PinocchioFiveBarDyad
        return PinocchioFiveBarDyad
    if name == "PinocchioThreeRPR":
        from pkmcross.plants.pinocchio_three_rpr import PinocchioThreeRPR
        return PinocchioThreeRPR
    raise AttributeError(f"module 'pkmcross.plants' has no attribute {name!r}")
