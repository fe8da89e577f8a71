"""The crossing families of the observer study (plain data: the CLI reads them to build its
help without importing the study and its dependencies)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Family", "FAMILIES"]


@dataclass(frozen=True)
class Family:
    """A way to build crossings: the case, the weight in the default mix, and a draw of the
    trial's settings from its generator."""

    name: str
    case: str
    weight: float
    description: str


#: the observer study's families of runs: name → :class:`Family`
FAMILIES = {f.name: f for f in (
    Family("paper-nominal", "paper-table2", 0.05,
           "paper round trip (Table 2), plant error ±10 %"),
    Family("paper-torque-limit", "paper-table2", 0.52,
           "paper round trip, torques limited to U(0.5, 0.8) N·m, plant error ±10 %"),
    Family("paper-slow", "paper-table2", 0.13,
           "crossing speed scaled by U(0.15, 0.35) (too little speed), plant error ±10 %"),
    Family("paper-criterion", "paper-table2", 0.10,
           "crossing acceleration U(30°, 60°) off the criterion, speed × 0.5, plant error ±10 %"),
    Family("paper-strong-error", "paper-table2", 0.0,
           "paper round trip, plant error ±30 % (the observer still assumes ±10 %; not in the "
           "default mix: ask for it with --families)"),
    Family("lpjts-contacts", "lpjts-demo", 0.16, "LPJTS demo contacts, plant error ±10 %"),
    Family("rpr-crossing", "rpr-crossing", 0.04, "3-RPR round trip, plant error ±10 %"),
    # on the numpy path (no compiled kernels yet): ~75 s a trial at 1 kHz (measured), out
    # of the default mix
    Family("rrr-crossing", "rrr-crossing", 0.0,
           "3-RRR round trip, plant error ±10 % (its numpy path: slow; not in the default "
           "mix: ask for it with --families)"),
)}
