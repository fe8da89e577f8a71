"""Closed-loop simulation: the loop, the sensor model, the Result and its metrics."""

from pkmcross.core.sensors import SensorModel
from pkmcross.simulation.loop import MAX_SAMPLES, simulate
from pkmcross.simulation.metrics import compute_metrics, crossing_success, locate_crossings
from pkmcross.simulation.result import CrossingEvent, Result

__all__ = ["simulate", "SensorModel", "Result", "CrossingEvent", "compute_metrics",
           "crossing_success", "locate_crossings", "MAX_SAMPLES"]
