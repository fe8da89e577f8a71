"""Plants: physics the controller did not write."""

from .base import Plant
from .kkt import KKTFiveBar
from .pinocchio_five_bar import PinocchioFiveBar

__all__ = ["Plant", "PinocchioFiveBar", "KKTFiveBar"]
