"""Workspace maps of a mechanism without closed-form curves (a declared robot): the type 2
locus as the zero level of its indicator."""

from __future__ import annotations

import numpy as np

from pkmcross.model.workspace import zero_contours


def test_zero_contours_trace_a_known_curve():
    """The zero level of x² + y² − r² is the circle of radius r: every segment end within
    the linear interpolation's error (O(h²/r) ≈ 1.6e-4 for h = 0.025, r = 0.5) of it, and
    the segments go all the way round (their total length ≈ 2πr)."""
    X, Y = np.meshgrid(np.linspace(-1, 1, 81), np.linspace(-1, 1, 81))
    segs = zero_contours(X, Y, X**2 + Y**2 - 0.25)
    r = np.concatenate([np.linalg.norm(s, axis=1) for s in segs])
    assert np.abs(r - 0.5).max() < 2e-4
    length = sum(np.linalg.norm(s[1] - s[0]) for s in segs)
    assert abs(length - np.pi) < 1e-3 * np.pi
    # NaN cells (outside a workspace) are skipped, not traced
    S = X**2 + Y**2 - 0.25
    S[X > 0] = np.nan
    half = zero_contours(X, Y, S)
    assert all(np.all(s[:, 0] <= 1e-12) for s in half) and 0 < len(half) < len(segs)
