"""Workspace analysis of a mechanism: reachable region, aspects, singularity curves.

Math only: returns arrays and plain data; :mod:`pkmcross.plotting` draws them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mechanisms.five_bar import FiveBar

__all__ = ["WorkspaceMap", "workspace_map", "PAPER_POINTS"]

#: Points of paper sec. 4.2 (m): start A, end B, singular point S.
PAPER_POINTS = {"A": (0.0, 0.15), "B": (0.0, 0.02), "S": (-0.048, 0.067)}


@dataclass(frozen=True)
class WorkspaceMap:
    """Everything a workspace figure shows, in SI units.

    X, Y : (n, n) grid, m. aspect : (n, n) assembly mode (+1/−1) at each reachable grid
    point of the working mode, 0 outside the workspace. type1, type2 : lists of (k, 2)
    curves, m. points : name → dict(x (2,) m, qa (2,) rad, assembly_mode, working_mode).
    """

    working_mode: tuple[int, int]
    X: np.ndarray
    Y: np.ndarray
    aspect: np.ndarray
    type1: list
    type2: list
    points: dict

    def to_json(self) -> dict:
        return {
            "working_mode": list(self.working_mode),
            "units": "m, rad",
            "type1_curves": [c.tolist() for c in self.type1],
            "type2_curves": [c.tolist() for c in self.type2],
            "points": {k: {kk: (np.asarray(vv).tolist() if not isinstance(vv, int) else vv)
                           for kk, vv in v.items()} for k, v in self.points.items()},
            "aspect_area_m2": {
                "+1": float(np.sum(self.aspect > 0) * self._cell()),
                "-1": float(np.sum(self.aspect < 0) * self._cell()),
            },
        }

    def _cell(self) -> float:
        return float((self.X[0, 1] - self.X[0, 0]) * (self.Y[1, 0] - self.Y[0, 0]))


def workspace_map(robot: FiveBar, working_mode=None, points=None, n: int = 400,
                  bounds=None) -> WorkspaceMap:
    """Reachable workspace of ``working_mode`` with its two aspects and singularity curves.

    ``points`` maps names to (2,) m positions to locate (default: A, B, S of the paper);
    each must be reachable. ``bounds`` (xmin, xmax, ymin, ymax) m restricts the shading
    grid (the curves always cover the whole workspace).
    """
    wm = tuple(robot.working_mode_default if working_mode is None else working_mode)
    pts = PAPER_POINTS if points is None else points
    if bounds is None:
        X, Y = robot.grid(n)
    else:
        X, Y = np.meshgrid(np.linspace(bounds[0], bounds[1], n), np.linspace(bounds[2], bounds[3], n))
    s = robot.singularity_indicator(np.stack([X, Y], -1), wm)
    aspect = np.where(np.isfinite(s), np.where(s >= 0, 1, -1), 0)
    located = {}
    for name, p in pts.items():
        qa = robot.igm(p, wm)
        located[name] = {"x": np.asarray(p, float), "qa": qa,
                         "assembly_mode": robot.assembly_mode(p, qa),
                         "working_mode": list(robot.working_mode(p, qa))}
    return WorkspaceMap(wm, X, Y, aspect, robot.type1_curves(), robot.type2_locus(wm, n), located)
