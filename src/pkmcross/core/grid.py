"""The control grid of a run: the instants t0 + k/rate at which the loop samples the
encoders and steps the controller, and the bound on its size."""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.checks import real
from pkmcross.core.errors import InputError

__all__ = ["control_grid", "run_grid", "MAX_SAMPLES"]

#: largest number of control samples a run may ask for (memory: ~0.3 kB per sample)
MAX_SAMPLES = 2_000_000


def control_grid(reference, rate_hz, t_end=None, max_samples=MAX_SAMPLES) -> np.ndarray:
    """The control instants t0 + k/rate of a run (what :func:`pkmcross.simulation.simulate` samples)."""
    return run_grid(reference, rate_hz, t_end, max_samples)[2]


def run_grid(reference, rate_hz, t_end, max_samples=MAX_SAMPLES):
    """(rate_hz, t_end, t): the checked rate and end of a run on ``reference`` and its grid
    t (N,) s; ``ValueError`` naming the value for a bad rate or end, or a grid above
    ``max_samples``."""
    rate_hz = real("rate_hz", rate_hz, lo=0.0, lo_open=True, what=" > 0 Hz")
    t0 = reference.t_start
    t_end = reference.t_end if t_end is None else real("t_end", t_end, lo=t0, lo_open=True,
                                                      what=f" > the reference start {t0:g} s")
    N = int(math.floor((t_end - t0) * rate_hz + 1e-9)) + 1
    if N > max_samples:
        raise InputError(f"rate_hz={rate_hz:g} over {t_end - t0:g} s asks for {N:,} control "
                        f"samples (about {N * 300 / 2**30:.1f} GiB of records); the limit is "
                        f"{max_samples:,} samples")
    return rate_hz, t_end, t0 + np.arange(N) / rate_hz
