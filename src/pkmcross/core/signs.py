"""Sign changes of a sampled indicator, robust to exact zeros and NaN gaps.

A crossing of a singular locus is a change of sign of its indicator (det A for a type 2
singularity, det J_d for an LPJTS one). Sampled on a grid, the indicator can be *exactly*
0.0 at a sample — a crossing time placed on a sample of the grid, with a machine whose
rounding lands there — and a test ``sign(s[i]) * sign(s[i + 1]) < 0`` then sees no change
at all (0 · ±1 = 0). Every place that counts crossings goes through this module instead:

* samples that are exactly 0 or not finite (NaN, ±Inf) carry no sign; a sign change is a
  pair of consecutive *signed* samples of opposite signs, whatever lies between them;
* a run of exact zeros between two samples of the *same* sign is a touch, not a crossing;
* a NaN gap between two samples of opposite signs is counted as one crossing somewhere in
  the gap (the indicator could not be evaluated there — e.g. a diverged or unreachable
  state — but the side changed); :func:`crossing_times` places it by linear interpolation
  between the signed samples around the gap and reports the gap.

Pure functions on arrays; no I/O.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["SignChange", "sign_changes", "side_labels", "end_sides", "crossing_times"]


class SignChange(NamedTuple):
    """One change of sign between samples ``i`` < ``j`` (both signed; every sample strictly
    between them is 0 or not finite)."""
    i: int
    j: int
    before: int
    after: int


def _signed(s):
    s = np.asarray(s, dtype=float).ravel()
    k = np.flatnonzero(np.isfinite(s) & (s != 0.0))
    return s, k, np.sign(s[k]).astype(int)


def sign_changes(s) -> list[SignChange]:
    """Every change of sign of the samples ``s`` (N,), across exact zeros and NaN gaps (see
    the module docstring), in order."""
    _, k, sg = _signed(s)
    ch = np.flatnonzero(sg[:-1] != sg[1:])
    return [SignChange(int(k[c]), int(k[c + 1]), int(sg[c]), int(sg[c + 1])) for c in ch]


def side_labels(s, default: int = 1) -> np.ndarray:
    """(N,) int labels ±1 of the side of the locus at each sample: the sign where it has
    one; at an exact zero, the side the samples were on before it (the mode holds until the
    indicator has changed sign), or after it for zeros that open the record; 0 where the
    sample is not finite. ``default`` labels a record that is zero everywhere. The labels
    change exactly at the :func:`sign_changes` (never twice at a touch)."""
    s, k, sg = _signed(s)
    out = np.zeros(s.size, dtype=int)
    if k.size == 0:
        out[np.isfinite(s)] = default
        return out
    # index of the last signed sample at or before each sample (the first one before it)
    pos = np.searchsorted(k, np.arange(s.size), side="right") - 1
    out[:] = sg[np.maximum(pos, 0)]
    out[~np.isfinite(s)] = 0
    return out


def end_sides(s) -> tuple[int, int]:
    """(side at the start, side at the end): the signs of the first and the last signed
    samples (0, 0 when no sample has a sign)."""
    _, k, sg = _signed(s)
    if k.size == 0:
        return 0, 0
    return int(sg[0]), int(sg[-1])


def crossing_times(t, s) -> list[tuple[float, SignChange, bool]]:
    """(time, change, across_gap) of every sign change of ``s`` sampled at ``t`` (N,): the
    zero itself where samples are exactly 0 (the middle of a run of zeros), else linear
    interpolation between the two signed samples; ``across_gap`` is True when non-finite
    samples lie between them."""
    t = np.asarray(t, dtype=float).ravel()
    s = np.asarray(s, dtype=float).ravel()
    out = []
    for c in sign_changes(s):
        mid = s[c.i + 1:c.j]
        gap = bool(mid.size and not np.all(np.isfinite(mid)))
        zeros = np.flatnonzero(mid == 0.0)
        if zeros.size and not gap:
            tc = 0.5 * (t[c.i + 1 + zeros[0]] + t[c.i + 1 + zeros[-1]])
        else:
            a, b = s[c.i], s[c.j]
            tc = t[c.i] + (t[c.j] - t[c.i]) * a / (a - b)
        out.append((float(tc), c, gap))
    return out
