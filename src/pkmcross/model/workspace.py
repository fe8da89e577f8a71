"""Workspace analysis of a mechanism: reachable region, aspects, singularity curves.

Math only: returns arrays and plain data; :mod:`pkmcross.viz.plotting` draws them.

* Five-bar (:class:`~pkmcross.model.FiveBar`): the reachable workspace of a working
  mode, its type 1 curves (the boundary), type 2 curves and two aspects.
* 3-RPR (:class:`~pkmcross.model.ThreeRPR`): the pose space is 3-D, so the map is the
  constant-orientation *slice* at φ: positions (x, y) of B1 with every leg in its stroke,
  shaded by the sign of the type 2 indicator (det A), with the type 2 curves of the slice
  and its stroke-limit curves ρ_i = rho_min, ρ_i = rho_max (the 3-RPR's "type 1" boundary:
  B = −diag(ρ) never degenerates inside the stroke).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.three_rpr.model import ThreeRPR

__all__ = ["WorkspaceMap", "workspace_map", "PAPER_POINTS", "stroke_limit_curves", "zero_contours"]

#: Points of paper sec. 4.2 (m): start A, end B, singular point S.
PAPER_POINTS = {"A": (0.0, 0.15), "B": (0.0, 0.02), "S": (-0.048, 0.067)}


@dataclass(frozen=True)
class WorkspaceMap:
    """Everything a workspace figure shows, in SI units.

    X, Y : (n, n) grid, m. aspect : (n, n) assembly mode (+1/−1) at each reachable grid
    point of the working mode, 0 outside the workspace. type1, type2 : lists of (k, 2)
    curves, m. points : name → dict(x m (rad), qa, assembly_mode, working_mode).

    For a 3-RPR slice: ``phi`` the slice's orientation (rad), aspect the sign of det A at
    (x, y, phi), type1 the stroke-limit arcs bounding the slice and ``type1_labels`` what
    each one is (leg, limit, ρ). ``mechanism`` names the mechanism's class; ``fixed`` holds
    its base joints, m.
    """

    working_mode: tuple
    X: np.ndarray
    Y: np.ndarray
    aspect: np.ndarray
    type1: list
    type2: list
    points: dict
    mechanism: str = "FiveBar"
    phi: float | None = None
    type1_labels: tuple = ()
    fixed: np.ndarray | None = None

    @property
    def is_slice(self) -> bool:
        """Whether this is a constant-orientation slice of a 3-D pose space."""
        return self.phi is not None

    def to_json(self) -> dict:
        """Plain-data form written to ``workspace.json``: the working mode, the type 1 and type 2
        curves (lists of points, m), the labelled points, each aspect's area (m²) and, for a
        slice, its orientation (rad)."""
        out = {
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
        if self.is_slice:
            strokes = bool(self.type1_labels)
            out.update({
                "mechanism": self.mechanism,
                "slice": {"phi_rad": self.phi, "coordinates": "position (x, y) of "
                          + ("B1" if strokes else "the pose") + " at platform orientation phi"},
                "aspect_meaning": "sign of the normalised det A (type 2 indicator) at "
                                  "(x, y, phi); 0 where "
                                  + ("a leg is out of its stroke" if strokes else
                                     "the pose is not reachable in the working mode"),
                "type1_curves_meaning": ("stroke limits: arcs of the circles rho_i = rho_min "
                                         "and rho_i = rho_max bounding the slice" if strokes else
                                         "none traced: the edge of the reachable region is "
                                         "the workspace boundary"),
                "type1_labels": [dict(d) for d in self.type1_labels],
                "reachable_area_m2": float(np.sum(self.aspect != 0) * self._cell()),
                "grid_extent_m": [float(self.X[0, 0]), float(self.X[0, -1]),
                                  float(self.Y[0, 0]), float(self.Y[-1, 0])],
                "base_joints_m": None if self.fixed is None else np.asarray(self.fixed).tolist(),
            })
        return out

    def _cell(self) -> float:
        return float((self.X[0, 1] - self.X[0, 0]) * (self.Y[1, 0] - self.Y[0, 0]))


@renamed_kwargs(robot="mechanism")
def workspace_map(mechanism, working_mode=None, points=None, n: int = 400,
                  bounds=None, phi=None) -> WorkspaceMap:
    """Reachable workspace of ``working_mode`` with its two aspects and singularity curves.

    ``points`` maps names to positions to locate (five-bar: (2,) m, default A, B, S of the
    paper; 3-RPR: (3,) poses or (2,) positions at ``phi``, default none); each must be
    reachable. ``bounds`` (xmin, xmax, ymin, ymax) m restricts the shading grid (the curves
    always cover the whole workspace). A :class:`~pkmcross.model.FiveBarDyad` is
    mapped through its five-bar. For a :class:`~pkmcross.model.ThreeRPR`, ``phi``
    (rad, required) is the orientation of the slice (see the module docstring).
    """
    if isinstance(mechanism, ThreeRPR):
        return _rpr_slice(mechanism, phi, points, n, bounds)
    if not isinstance(getattr(mechanism, "five_bar", mechanism), FiveBar):
        return _generic_map(mechanism, working_mode, phi, points, n, bounds)
    if phi is not None:
        raise InputError(f"phi is the orientation of a 3-RPR slice; a {type(mechanism).__name__} "
                        "has no platform orientation")
    mechanism = getattr(mechanism, "five_bar", mechanism)
    if not isinstance(mechanism, FiveBar):
        raise InputTypeError(f"no workspace map for a {type(mechanism).__name__}")
    wm = tuple(mechanism.working_mode_default if working_mode is None else working_mode)
    pts = PAPER_POINTS if points is None else points
    if bounds is None:
        X, Y = mechanism.grid(n)
    else:
        X, Y = np.meshgrid(np.linspace(bounds[0], bounds[1], n), np.linspace(bounds[2], bounds[3], n))
    s = mechanism.singularity_indicator(np.stack([X, Y], -1), wm)
    aspect = np.where(np.isfinite(s), np.where(s >= 0, 1, -1), 0)
    located = {}
    for name, p in pts.items():
        qa = mechanism.igm(p, wm)
        located[name] = {"x": np.asarray(p, float), "qa": qa,
                         "assembly_mode": mechanism.assembly_mode(p, qa),
                         "working_mode": list(mechanism.working_mode(p, qa))}
    return WorkspaceMap(wm, X, Y, aspect, mechanism.type1_curves(),
                        mechanism.type2_locus(wm, n), located,
                        mechanism=type(mechanism).__name__, fixed=mechanism.fixed_points())


def _rpr_slice(mechanism: ThreeRPR, phi, points, n, bounds) -> WorkspaceMap:
    if phi is None:
        raise InputError("a 3-RPR workspace map is a slice at one platform orientation: "
                        "give phi (rad)")
    phi = float(phi)
    if not np.isfinite(phi):
        raise InputError(f"phi must be a finite orientation in rad, got {phi!r}")
    wm = tuple(mechanism.working_mode_default)
    if bounds is None:
        x0, x1, y0, y1 = mechanism.bounding_box()
    else:
        x0, x1, y0, y1 = bounds
    X, Y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    s = mechanism.singularity_indicator(np.stack([X, Y, np.full_like(X, phi)], -1), wm)
    aspect = np.where(np.isfinite(s), np.where(s >= 0, 1, -1), 0)
    located = {}
    for name, p in ({} if points is None else points).items():
        p = np.asarray(p, float)
        x = np.array([p[0], p[1], phi]) if p.shape == (2,) else p
        qa = mechanism.igm(x, wm)
        located[name] = {"x": x, "qa": qa, "assembly_mode": mechanism.assembly_mode(x, qa),
                         "working_mode": list(mechanism.working_mode(x, qa))}
    arcs, labels = stroke_limit_curves(mechanism, phi)
    return WorkspaceMap(wm, X, Y, aspect, arcs, mechanism.type2_curves(phi, n), located,
                        mechanism=type(mechanism).__name__, phi=phi, type1_labels=tuple(labels),
                        fixed=mechanism.fixed_points())


def zero_contours(X, Y, S) -> list:
    """The zero level of ``S`` on the grid (X, Y) as short segments (marching squares, the
    crossing points on cell edges by linear interpolation; NaN cells skipped): a list of
    (2, 2) arrays, m. Pure numpy, for mechanisms whose locus has no closed form."""
    S = np.asarray(S, float)
    out = []
    xs, ys = X[0], Y[:, 0]
    for i in range(S.shape[0] - 1):
        for j in range(S.shape[1] - 1):
            c = (S[i, j], S[i, j + 1], S[i + 1, j + 1], S[i + 1, j])
            if not all(np.isfinite(c)):
                continue
            P = ((xs[j], ys[i]), (xs[j + 1], ys[i]), (xs[j + 1], ys[i + 1]), (xs[j], ys[i + 1]))
            pts = []
            for k in range(4):
                a, b = c[k], c[(k + 1) % 4]
                if (a < 0) != (b < 0):
                    w = a / (a - b)
                    pts.append((P[k][0] + w * (P[(k + 1) % 4][0] - P[k][0]),
                                P[k][1] + w * (P[(k + 1) % 4][1] - P[k][1])))
            for k in range(0, len(pts) - 1, 2):
                out.append(np.array([pts[k], pts[k + 1]]))
    return out


def _generic_map(mechanism, working_mode, phi, points, n, bounds) -> WorkspaceMap:
    """The map of any other mechanism, from its interface only: the grid over ``bounds``
    (default the mechanism's ``bounding_box()``), at orientation ``phi`` when its pose has
    one; aspect the sign of its singularity indicator, the type 2 locus the indicator's
    zero level (:func:`zero_contours`); no type 1 curves (the shading's edge is the
    workspace boundary)."""
    k = len(mechanism.coordinate_names)
    if k > 2 and phi is None:
        raise InputError(f"a {type(mechanism).__name__} workspace map is a slice at one "
                         "platform orientation: give phi (rad)")
    if k == 2 and phi is not None:
        raise InputError(f"phi is the orientation of a slice; a {type(mechanism).__name__} "
                         "has no platform orientation")
    if phi is not None:
        phi = float(phi)
        if not np.isfinite(phi):
            raise InputError(f"phi must be a finite orientation in rad, got {phi!r}")
    if bounds is None:
        if not hasattr(mechanism, "bounding_box"):
            raise InputTypeError(f"no workspace map for a {type(mechanism).__name__}: it has "
                                 "no bounding_box(); give bounds")
        bounds = mechanism.bounding_box()
    wm = tuple(np.atleast_1d(mechanism.working_mode_default if working_mode is None
                             else working_mode))
    x0, x1, y0, y1 = bounds
    X, Y = np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))
    grid = np.stack([X, Y] + ([np.full_like(X, phi)] if k > 2 else []), -1)
    s = mechanism.singularity_indicator(grid, wm)
    aspect = np.where(np.isfinite(s), np.where(s >= 0, 1, -1), 0)
    located = {}
    for name, p in ({} if points is None else points).items():
        p = np.asarray(p, float)
        x = np.array([p[0], p[1], phi]) if (k > 2 and p.shape == (2,)) else p
        qa = mechanism.igm(x, wm)
        located[name] = {"x": x, "qa": qa, "assembly_mode": mechanism.assembly_mode(x, qa),
                         "working_mode": list(np.atleast_1d(mechanism.working_mode(x, qa)))}
    return WorkspaceMap(wm, X, Y, aspect, [], zero_contours(X, Y, s), located,
                        mechanism=type(mechanism).__name__, phi=phi,
                        fixed=mechanism.fixed_points())


@renamed_kwargs(robot="mechanism")
def stroke_limit_curves(mechanism: ThreeRPR, phi: float, n: int = 2000):
    """Stroke-limit curves of the 3-RPR slice at orientation ``phi`` (rad).

    At fixed φ, leg i is at length ρ exactly when B1 lies on the circle of radius ρ about
    C_i = A_i − R(φ) b_i. Of the six circles ρ_i ∈ {rho_min, rho_max} the arcs on which the
    two other legs are within their strokes bound the slice; they are sampled at ``n``
    points per circle and each arc's ends refined by bisection onto the other legs' limits.

    Returns (curves, labels): each curve (k, 2) m, each label a dict (leg 1..3, limit
    "rho_min"/"rho_max", rho m).
    """
    c, s = np.cos(phi), np.sin(phi)
    R = np.array([[c, -s], [s, c]])
    b = mechanism.platform_joints
    C = mechanism.base_points - b @ R.T
    lo, hi = mechanism.rho_min, mechanism.rho_max
    tol = 1e-12 * max(hi, 1.0)

    def others_ok(i, P):
        rho = np.linalg.norm(P[..., None, :] - C, axis=-1)
        ok = (rho >= lo - tol) & (rho <= hi + tol)
        ok[..., i] = True
        return np.all(ok, axis=-1)

    curves, labels = [], []
    th = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    for i in range(3):
        for name, r in (("rho_min", lo), ("rho_max", hi)):
            if r <= 0:
                continue

            def at(t, i=i, r=r):
                t = np.asarray(t, float)
                return C[i] + r * np.stack([np.cos(t), np.sin(t)], -1)

            ok = others_ok(i, at(th))
            if not ok.any():
                continue
            if ok.all():
                curves.append(at(np.append(th, 2 * np.pi)))
                labels.append({"leg": i + 1, "limit": name, "rho_m": float(r)})
                continue
            # runs of True, rotated so that no run wraps around the end of the array
            k0 = int(np.flatnonzero(~ok)[0])
            order = (np.arange(n) + k0) % n
            okr = ok[order]
            thr = th[order] + np.where(order < k0, 2 * np.pi, 0.0)
            edges = np.flatnonzero(np.diff(np.concatenate([[0], okr.astype(int), [0]])))
            for a, e in zip(edges[::2], edges[1::2]):
                t0 = _bisect(lambda t: others_ok(i, at(t)), thr[a] - 2 * np.pi / n, thr[a])
                t1 = _bisect(lambda t: others_ok(i, at(t)), thr[e - 1] + 2 * np.pi / n,
                             thr[e - 1])
                ts = np.concatenate([[t0], thr[a:e], [t1]])
                curves.append(at(ts))
                labels.append({"leg": i + 1, "limit": name, "rho_m": float(r)})
    return curves, labels


def _bisect(inside, t_out, t_in, iters=40):
    """The boundary between an angle outside (``inside`` false) and one inside."""
    for _ in range(iters):
        m = 0.5 * (t_out + t_in)
        if inside(m):
            t_in = m
        else:
            t_out = m
    return t_in
