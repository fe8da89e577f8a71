"""Encoder model of the actuated joints: quantisation, noise, calibration offset, velocity
estimation, one-sample delay.

The random draws of a run are made up front (:meth:`SensorModel.draw`), in a fixed order,
from one ``numpy.random.Generator``: the interpreted and the compiled loops read the same
arrays, so the same seed gives the same run on either.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkmcross.core.checks import real
from pkmcross.core.errors import InputError

__all__ = ["SensorModel"]


@dataclass(frozen=True)
class SensorModel:
    """Encoders of the actuated joints.

    counts_per_rev : rotary encoder resolution (positions quantised to 2π/counts), None =
        ideal. resolution : quantisation step in joint units (m for a linear encoder),
        overrides counts_per_rev when given.
    noise_std : Gaussian position noise (joint units), added before quantisation.
    offset : constant calibration error added to every reading, scalar or (n,) (the
        paper's sec. 4.3 names it among the causes of error at a crossing).
    velocity : ``"true"`` — the plant's joint velocity plus ``velocity_noise_std`` noise
        (a tachometer); ``"difference"`` — backward difference of the measured positions
        over one control period (what an encoder-only drive computes; 0 at the first sample).
    velocity_noise_std : joint units per s.
    delay : deliver each reading one control sample late.
    """

    counts_per_rev: int | None = None
    noise_std: float = 0.0
    velocity: str = "true"
    velocity_noise_std: float = 0.0
    delay: bool = False
    offset: float | tuple = 0.0
    resolution: float | None = None

    def __post_init__(self):
        c = self.counts_per_rev
        if c is not None:
            ok = (not isinstance(c, (bool, np.bool_)) and isinstance(c, (int, np.integer, float))
                  and float(c).is_integer() and c > 0)
            if not ok:
                raise InputError(f"counts_per_rev must be a positive integer or None, got {c!r}")
        real("resolution", self.resolution, lo=0.0, lo_open=True, allow_none=True)
        for n in ("noise_std", "velocity_noise_std"):
            real(n, getattr(self, n), lo=0.0)
        if self.velocity not in ("true", "difference"):
            raise InputError(f"velocity must be 'true' or 'difference', got {self.velocity!r}")
        if not isinstance(self.delay, (bool, np.bool_)):
            raise InputError(f"delay must be True or False, got {self.delay!r}")
        off = np.atleast_1d(np.asarray(self.offset, dtype=float))
        if off.ndim != 1 or not np.all(np.isfinite(off)):
            raise InputError(f"offset must be a finite scalar or (n,) vector, got {self.offset!r}")

    @property
    def step(self) -> float:
        """Quantisation step (joint units), 0 for ideal encoders."""
        if self.resolution is not None:
            return float(self.resolution)
        return 0.0 if self.counts_per_rev is None else 2 * np.pi / self.counts_per_rev

    def offset_vector(self, n: int) -> np.ndarray:
        """The calibration offset as an (n,) array in joint units (rad or m).

        Raises ``InputError`` when ``offset`` is neither a scalar nor of shape (n,)."""
        off = np.atleast_1d(np.asarray(self.offset, float))
        if off.size == 1:
            return np.full(n, off[0])
        if off.shape != (n,):
            raise InputError(f"sensor offset must be a scalar or ({n},), got {self.offset!r}")
        return off

    def quantise(self, q):
        """Positions ``q`` (any shape, joint units) rounded to the encoder step (unchanged for an
        ideal encoder, step 0)."""
        step = self.step
        return q if step == 0 else np.round(q / step) * step

    def draw(self, rng: np.random.Generator, N: int, n: int):
        """(position noise (N, n), velocity noise (N, n)) for a run of N samples: position
        noise first, then velocity noise, each drawn only when its std is > 0."""
        nq = rng.normal(size=(N, n)) * self.noise_std if self.noise_std else np.zeros((N, n))
        nv = (rng.normal(size=(N, n)) * self.velocity_noise_std
              if self.velocity_noise_std and self.velocity == "true" else np.zeros((N, n)))
        return nq, nv
