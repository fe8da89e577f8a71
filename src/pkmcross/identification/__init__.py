"""Identification of a robot's dynamic parameters from its recorded motion (issue 24).

* :mod:`~pkmcross.identification.recording` — the DATA.csv format (parsed from text);
* :mod:`~pkmcross.identification.regressor` — τ = W χ + τ₀ from the declaration, base
  parameters by QR on random states;
* :mod:`~pkmcross.identification.estimate` — IDIM-LS: filtering, rejection, weighted least
  squares with Gautier's standard deviations, physical consistency;
* :mod:`~pkmcross.identification.excitation` — Fourier excitations optimised for the
  condition number of the base regressor;
* :mod:`~pkmcross.identification.simulate` — a recording simulated on a perturbed plant;
* :mod:`~pkmcross.identification.params` — a model's parameters by declared name.

Math only: no I/O (the CLI reads and writes the files).
"""

from pkmcross.identification.estimate import (
                                              Identification,
                                              IdentificationError,
                                              filtered,
                                              identify,
)
from pkmcross.identification.excitation import FourierReference, design_excitation
from pkmcross.identification.params import declaration_of, declared_values, with_values
from pkmcross.identification.recording import Recording, RecordingError, parse_recording
from pkmcross.identification.regressor import Regressor, base_parameters, random_states

__all__ = [
                                              "FourierReference",
                                              "Identification",
                                              "IdentificationError",
                                              "Recording",
                                              "RecordingError",
                                              "Regressor",
                                              "base_parameters",
                                              "declaration_of",
                                              "declared_values",
                                              "design_excitation",
                                              "filtered",
                                              "identify",
                                              "parse_recording",
                                              "random_states",
                                              "with_values",
]
