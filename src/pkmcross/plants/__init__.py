"""Plants: physics the controller did not write."""

from .base import Plant
from .kkt import KKTFiveBar
from .pinocchio_five_bar import PinocchioFiveBar
from .pinocchio_five_bar_dyad import PinocchioFiveBarDyad

__all__ = ["Plant", "PinocchioFiveBar", "PinocchioFiveBarDyad", "KKTFiveBar"]
