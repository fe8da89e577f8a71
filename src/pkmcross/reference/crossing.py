"""Singularity-crossing reference trajectories (paper sec. 4.2, eq. 61, Table 2).

A crossing segment goes from a start point at rest to an end point at rest through a
crossing point ``x_s`` reached at ``t_s`` with velocity ``ẋ_s``:

* on ``[t_si, t_so]`` a constant-acceleration arc (eq. 61)
  ``x(t) = x_s + ẋ_s (t − t_s) + ẍ_s (t − t_s)²/2``;
* on ``[t0, t_si]`` and ``[t_so, tf]`` fifth-degree polynomials matching position,
  velocity and acceleration of the arc, with zero velocity and acceleration at the ends.

The acceleration ``ẍ_s`` must satisfy the type 2 criterion at the singular configuration
(Table 1: ẋ_sᵀ w_d = 0; for the massless-distal five-bar eq. 59, ẍ along the distal links).
Because ẍ is constant on the arc, the criterion keeps (nearly) holding wherever in the arc
the path actually meets the locus.

The joint-space image is computed through the IGM and the first/second-order models solved
with B (never A): ``q̇a = −B⁻¹ A ẋ``, ``q̈a = −B⁻¹ (A ẍ + b)`` — finite at type 2
singularities.

Math only: no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import brentq

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError
from pkmcross.core.signs import end_sides, side_labels, sign_changes
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.mechanism import Mechanism, check_finite, kernel_direction, platform_dynamics
from pkmcross.reference import crossing_nb as RK
from pkmcross.reference.base import (Crossing, Reference, ReferenceTable, TrajectoryError,
                                     check_path)

__all__ = [
    "CrossingSegment",
    "CrossingTrajectory",
    "plan_crossing",
    "design_acceleration",
    "criterion_at",
]


def _quintic(ta, tb, p0, v0, a0, p1, v1, a1):
    """Coefficients c (6, n) of p(τ) = Σ c_k τ^k, τ = t − ta, matching both ends."""
    T = tb - ta
    M = np.array([
        [1, 0, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [0, 0, 2, 0, 0, 0],
        [1, T, T**2, T**3, T**4, T**5],
        [0, 1, 2 * T, 3 * T**2, 4 * T**3, 5 * T**4],
        [0, 0, 2, 6 * T, 12 * T**2, 20 * T**3],
    ], float)
    rhs = np.stack([p0, v0, a0, p1, v1, a1])
    return np.linalg.solve(M, rhs)


def _poly_eval(c, tau):
    """Value, first and second derivative of the quintic c (6, n) at τ (N,) → (N, n) each."""
    tau = tau[:, None]
    p = sum(c[k] * tau**k for k in range(6))
    v = sum(k * c[k] * tau ** (k - 1) for k in range(1, 6))
    a = sum(k * (k - 1) * c[k] * tau ** (k - 2) for k in range(2, 6))
    return p, v, a


@dataclass(frozen=True)
class CrossingSegment:
    """One rest-to-rest motion through a crossing point (eq. 61 + two quintics).

    Attributes
    ----------
    t0, t_si, t_s, t_so, tf : s, strictly increasing.
    x_start, x_end, x_s : (n,) m — start, end and crossing point.
    xd_s : (n,) m/s — velocity at x_s; xdd_s : (n,) m/s² — constant acceleration on the arc.
    """

    t0: float
    t_si: float
    t_s: float
    t_so: float
    tf: float
    x_start: np.ndarray
    x_end: np.ndarray
    x_s: np.ndarray
    xd_s: np.ndarray
    xdd_s: np.ndarray
    _c_in: np.ndarray = field(init=False, repr=False)
    _c_out: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        times = [self.t0, self.t_si, self.t_s, self.t_so, self.tf]
        names = ["t0", "t_si", "t_s", "t_so", "tf"]
        for n, t in zip(names, times):
            if not np.isfinite(t):
                raise TrajectoryError(f"{n} must be finite, got {t!r}")
        if not all(a < b for a, b in zip(times, times[1:])):
            raise TrajectoryError("times must be ordered t0 < t_si < t_s < t_so < tf, got "
                                  + ", ".join(f"{n}={t:g}" for n, t in zip(names, times)))
        n = np.asarray(self.x_start).shape
        for name in ("x_start", "x_end", "x_s", "xd_s", "xdd_s"):
            try:
                object.__setattr__(self, name, check_finite(name, getattr(self, name), n))
            except ValueError as e:
                raise TrajectoryError(str(e)) from None
        ps_in = self.arc(np.array([self.t_si]))
        ps_out = self.arc(np.array([self.t_so]))
        z = np.zeros(n)
        object.__setattr__(self, "_c_in", _quintic(self.t0, self.t_si, self.x_start, z, z,
                                                   ps_in[0][0], ps_in[1][0], ps_in[2][0]))
        object.__setattr__(self, "_c_out", _quintic(self.t_so, self.tf, ps_out[0][0],
                                                    ps_out[1][0], ps_out[2][0], self.x_end, z, z))

    def arc(self, t):
        """Eq. (61) on the constant-acceleration arc: (x, ẋ, ẍ) at t (N,) → (N, n) each."""
        dt = (np.asarray(t, float) - self.t_s)[:, None]
        return (self.x_s + self.xd_s * dt + 0.5 * self.xdd_s * dt**2,
                self.xd_s + self.xdd_s * dt,
                np.broadcast_to(self.xdd_s, (dt.shape[0], self.xdd_s.size)).copy())

    def evaluate(self, t):
        """(x, ẋ, ẍ), each (N, n), at times t (N,); at rest at the ends outside [t0, tf]."""
        t = np.asarray(t, float)
        n = self.x_start.size
        x = np.empty((t.size, n))
        v = np.zeros((t.size, n))
        a = np.zeros((t.size, n))
        before, after = t <= self.t0, t >= self.tf
        x[before], x[after] = self.x_start, self.x_end
        m_in = (t > self.t0) & (t < self.t_si)
        m_arc = (t >= self.t_si) & (t <= self.t_so)
        m_out = (t > self.t_so) & (t < self.tf)
        for mask, fn in ((m_in, lambda tt: _poly_eval(self._c_in, tt - self.t0)),
                         (m_arc, self.arc),
                         (m_out, lambda tt: _poly_eval(self._c_out, tt - self.t_so))):
            if np.any(mask):
                x[mask], v[mask], a[mask] = fn(t[mask])
        return x, v, a


@renamed_kwargs(mech="mechanism")
def criterion_at(mechanism: Mechanism, x, x_dot, x_ddot, working_mode) -> float:
    """Normalised type 2 criterion residual for (x, ẋ, ẍ) in ``working_mode``."""
    qa = mechanism.igm(x, working_mode)
    return mechanism.criterion_residual(mechanism.state(x, qa, x_dot=x_dot), x_ddot)


def _criterion_affine(mechanism, x_s, xd_s, working_mode):
    """ẋ_sᵀ w_d is affine in ẍ at (x_s, ẋ_s): return (g, g0) with ẋ_sᵀw_d = g·ẍ + g0."""
    qa = mechanism.igm(x_s, working_mode)
    s = mechanism.state(x_s, qa, x_dot=xd_s)
    kin, dyn = mechanism.kinematics(s), mechanism.dynamics(s)
    M_ax, N_ax, c_ax = platform_dynamics(kin, dyn, mechanism.n_dof)
    k = kernel_direction(kin.A)
    BinvA = np.linalg.solve(kin.B, kin.A)
    Binvb = np.linalg.solve(kin.B, kin.b)
    # q̈a = −B⁻¹(A ẍ + b): w_d = (M_ax − N_ax B⁻¹A) ẍ + c_ax − N_ax B⁻¹ b
    return k @ (M_ax - N_ax @ BinvA), float(k @ (c_ax - N_ax @ Binvb))


@renamed_kwargs(mech="mechanism")
def design_acceleration(mechanism: Mechanism, x_s, xd_s, magnitude, working_mode, hint=None):
    """Platform acceleration of norm ``magnitude`` satisfying the type 2 criterion at
    (x_s, ẋ_s) exactly (Table 1), the one closest in direction to ``hint``.

    For a massless-distal five-bar this is eq. (59): ẍ along the distal links. The
    admissible accelerations form a hyperplane g·ẍ + g0 = 0; ``hint`` (n,) is projected on
    it to choose the direction (default: all-ones, e.g. +x+y on the five-bar). Norms and
    directions are taken in the weighted coordinates W x (``Mechanism.x_weights``: m/s²
    for positions, L_c·rad/s² for angles), so they do not depend on the unit of an angle.
    """
    x_s = check_finite("x_s", x_s, (mechanism.n_dof,))
    xd_s = check_finite("xd_s", xd_s, (mechanism.n_dof,))
    if not np.isfinite(magnitude) or magnitude <= 0:
        raise TrajectoryError(f"acceleration magnitude must be > 0, got {magnitude!r}")
    W = np.asarray(mechanism.x_weights, float)
    g, g0 = _criterion_affine(mechanism, x_s, xd_s, working_mode)
    g = g / W                                            # g·ẍ = (g/W)·(W ẍ)
    gn = np.linalg.norm(g)
    ghat = g / gn
    p = -g0 / gn * ghat                                  # nearest admissible point to 0
    if np.linalg.norm(p) > magnitude:
        raise TrajectoryError(f"no acceleration of norm {magnitude:g} satisfies the "
                              f"criterion here: at least {np.linalg.norm(p):.4g} is needed")
    h = (np.ones(mechanism.n_dof) if hint is None
         else check_finite("hint", hint, (mechanism.n_dof,)) * W)
    d = h - (h @ ghat) * ghat                            # hint projected on the admissible plane
    if np.linalg.norm(d) < 1e-12:
        raise TrajectoryError(f"hint {(h / W).tolist()} is normal to the admissible "
                              "accelerations; give another direction")
    d = d / np.linalg.norm(d)
    along = np.sqrt(magnitude**2 - p @ p)
    return (p + along * d) / W


def _locate_crossings(mechanism, seg: CrossingSegment, working_mode, k_seg, n=2001):
    t = np.linspace(seg.t0, seg.tf, n)
    x, _, _ = seg.evaluate(t)
    s = mechanism.singularity_indicator(x, working_mode)
    out = []
    # sign changes across exact zeros: a crossing time on a sample of this grid makes the
    # indicator exactly 0.0 there on some machines (issue 20)
    for ch in sign_changes(s):
        def f(tt):
            return float(mechanism.singularity_indicator(seg.evaluate(np.array([tt]))[0][0],
                                                         working_mode))
        zeros = np.flatnonzero(s[ch.i + 1:ch.j] == 0.0)
        if zeros.size:                       # the sample itself is the root
            tc = float(t[ch.i + 1 + zeros[zeros.size // 2]])
        else:
            tc = brentq(f, t[ch.i], t[ch.j], xtol=1e-14)
        xc, vc, ac = (arr[0] for arr in seg.evaluate(np.array([tc])))
        res = criterion_at(mechanism, xc, vc, ac, working_mode)
        out.append(Crossing(float(tc), xc, res, ch.before, ch.after, k_seg))
    return out, t, x, s


@dataclass(frozen=True)
class CrossingTrajectory(Reference):
    """Crossing segments chained on one clock, with the type 2 crossings located and
    checked. Use :func:`plan_crossing` or :func:`~pkmcross.reference.paper_table2` to
    build one. ``cartesian(t)`` and ``joint(t)`` accept a scalar (outputs (n,)) or an
    array (N,) (outputs (N, n))."""

    mechanism: Mechanism
    segments: tuple
    working_mode: tuple
    crossings: tuple
    name: str = "custom"
    config: dict = field(default_factory=dict)
    kind: str = "type2"

    @property
    def t_start(self) -> float:
        """Start of the first segment, s."""
        return self.segments[0].t0

    @property
    def t_end(self) -> float:
        """End of the last segment, s."""
        return self.segments[-1].tf

    def cartesian(self, t):
        """(x, ẋ, ẍ): platform pose and its first two derivatives."""
        scalar = np.ndim(t) == 0
        t = np.atleast_1d(np.asarray(t, float))
        if not np.all(np.isfinite(t)):
            raise InputError(f"t must be finite, got {t!r}")
        n = self.mechanism.n_dof
        x, v, a = np.empty((t.size, n)), np.empty((t.size, n)), np.empty((t.size, n))
        bounds = [s.tf for s in self.segments[:-1]]
        which = np.searchsorted(bounds, t, side="left")
        for k, seg in enumerate(self.segments):
            m = which == k
            if np.any(m):
                x[m], v[m], a[m] = seg.evaluate(t[m])
        return (x[0], v[0], a[0]) if scalar else (x, v, a)

    def planned_mode(self, t) -> np.ndarray:
        """Planned assembly mode (side of the type 2 locus) at times t (N,) → (N,) int."""
        x, _, _ = self.cartesian(np.atleast_1d(t))
        s = self.mechanism.singularity_indicator(x, self.working_mode)
        return side_labels(s)

    def tabulate(self, t):
        """Sample everything a run needs at times t (N,), once — through the compiled
        kernels when the mechanism has them (the same values as the generic
        :meth:`Reference.tabulate`, which tests hold them to), else generically."""
        sp = mk.spec(self.mechanism)
        t = np.atleast_1d(np.asarray(t, float))
        if sp is None or not np.all(np.isfinite(t)):
            return super().tabulate(t)
        n, nd = self.mechanism.n_dof, self.mechanism.n_d
        br, co, rest = (np.ascontiguousarray(a, dtype=float) for a in self.piecewise_polynomial())
        rows = np.empty((t.size, RK.sample_size(n, nd)))
        qdd = np.empty((t.size, nd))
        bad = RK.sample_rows(sp[0], sp[1], n, nd, np.asarray(self.working_mode, float), br, co,
                             rest, np.array(t, dtype=float, order="C"), rows, qdd)
        # (a writable copy: a read-only t, e.g. a cached grid, would compile a second kernel)
        if bad >= 0:
            return super().tabulate(t)          # raises the generic path's clear error
        c = np.cumsum([0, n, n, n, n, n, nd, nd])
        x, xd, qa, qad, qadd, qd, qdv = (rows[:, c[i]:c[i + 1]] for i in range(7))
        qa = self.unwrap_joints(t, qa)
        return ReferenceTable(self, t, x.copy(), xd.copy(), self.cartesian(t)[2], qa,
                              qad.copy(), qadd.copy(), self._passive_branch(t, qd, x, qa),
                              qdv.copy(), qdd,
                              np.asarray(self.planned_mode(t), int))

    def _passive_branch(self, t, qd, x, qa):
        """The compiled passive joints (N, n_d) at times t, angles in (−π, π], made
        continuous in time and moved by the multiple of 2π that puts the earliest sample on
        the generic path's value there (``mechanism.passive``); prismatic joints as they are."""
        qd = np.array(qd, float, copy=True)
        if qd.size == 0:
            return qd
        order = np.argsort(t, kind="stable")
        k0 = order[0]
        want = np.asarray(self.mechanism.passive(x[k0], qa[k0]), float)
        for j, joint in enumerate(mk._declaration(self.mechanism).qd):
            if joint.type != "revolute":
                continue
            col = np.unwrap(qd[order, j])
            qd[order, j] = col + 2 * np.pi * round((want[j] - col[0]) / (2 * np.pi))
        return qd

    def piecewise_polynomial(self):
        """``(breaks (P+1,), coefs (P, 6, n), rest (P+1, n+1))``: x(t) = Σ_k coefs[p, k]
        (t − breaks[p])^k on [breaks[p], breaks[p+1]]; ``rest[i]`` = (1, x) where the motion
        is at rest exactly at breaks[i] (segment ends, where :meth:`cartesian` returns the end
        point with zero velocity), else (0, …). The same motion as :meth:`cartesian`, in a
        form compiled code evaluates."""
        breaks, coefs, rest = [], [], []
        n = self.mechanism.n_dof
        for k, seg in enumerate(self.segments):
            arc = np.zeros((6, n))
            x0, v0, a0 = (arr[0] for arr in seg.arc(np.array([seg.t_si])))
            arc[0], arc[1], arc[2] = x0, v0, 0.5 * a0
            for i, (ta, c) in enumerate(((seg.t0, seg._c_in), (seg.t_si, arc), (seg.t_so, seg._c_out))):
                breaks.append(ta)
                coefs.append(np.asarray(c, float))
                at_rest = i == 0          # t == t0: the start point (k = 0) or the previous end
                pos = seg.x_start if k == 0 else self.segments[k - 1].x_end
                rest.append([1.0, *pos] if at_rest else [0.0] * (n + 1))
        breaks.append(self.segments[-1].tf)
        rest.append([1.0, *self.segments[-1].x_end])
        return np.asarray(breaks), np.asarray(coefs), np.asarray(rest, float)

    def to_json(self) -> dict:
        """Plain-data form (``trajectory.json``): name, kind, working mode, times (s), each
        segment's timing (s) and boundary conditions (m, m/s, m/s²), the located crossings and
        the configuration the reference was built from."""
        return {"name": self.name, "kind": self.kind, "working_mode": list(self.working_mode),
                "t_start": self.t_start, "t_end": self.t_end,
                "segments": [{k: (np.asarray(getattr(s, k)).tolist()) for k in
                              ("t0", "t_si", "t_s", "t_so", "tf", "x_start", "x_end", "x_s",
                               "xd_s", "xdd_s")} for s in self.segments],
                "crossings": [c.to_json() for c in self.crossings], "config": self.config}


def _units(mechanism, suffix=""):
    """' m/s' for a planar point, ' (m/s, m/s, rad/s)' when coordinates differ in unit."""
    u = tuple(getattr(mechanism, "coordinate_units", ("m",) * mechanism.n_dof))
    if len(set(u)) == 1:
        return f" {u[0]}{suffix}"
    return " (" + ", ".join(f"{v}{suffix}" for v in u) + ")"


def _check_segment(mechanism, seg, working_mode, k, criterion_tol, type1_tol, tangent_tol):
    label = f"segment {k}"
    pu, vu, au = _units(mechanism), _units(mechanism, "/s"), _units(mechanism, "/s²")
    for name in ("x_start", "x_end", "x_s"):
        p = getattr(seg, name)
        try:
            mechanism.igm(p, working_mode)
        except ValueError as e:
            raise TrajectoryError(f"{label}: {name}={p.tolist()}{pu} is not reachable: {e}") from None
    if np.linalg.norm(seg.xd_s) < 1e-9:
        raise TrajectoryError(f"{label}: crossing velocity xd_s={seg.xd_s.tolist()}{vu} is zero; "
                              "a type 2 singularity is crossed with non-zero velocity")
    # transversality: ẋ_s must not be tangent to the locus (∇s · ẋ_s ≠ 0)
    h = 1e-7
    grad = np.array([(mechanism.singularity_indicator(seg.x_s + h * e, working_mode)
                      - mechanism.singularity_indicator(seg.x_s - h * e, working_mode)) / (2 * h)
                     for e in np.eye(mechanism.n_dof)])
    W = np.asarray(mechanism.x_weights, float)
    if np.all(np.isfinite(grad)) and np.linalg.norm(grad) > 0:
        gw, vw = grad / W, seg.xd_s * W                  # in weighted coordinates
        c = abs(gw @ vw) / (np.linalg.norm(gw) * np.linalg.norm(vw))
        if c < tangent_tol:
            raise TrajectoryError(
                f"{label}: crossing velocity xd_s={seg.xd_s.tolist()}{vu} is tangent to the type 2 "
                f"locus at x_s (|cos| to its normal = {c:.3g} < {tangent_tol:g})")
    t = np.linspace(seg.t0, seg.tf, 701)
    check_path(mechanism, t, seg.evaluate(t)[0], working_mode, label, type1_tol)
    crossings, _, _, s = _locate_crossings(mechanism, seg, working_mode, k)
    first, last = end_sides(s)
    if first == last or len(crossings) != 1:
        raise TrajectoryError(
            f"{label}: a crossing was requested but the path from {seg.x_start.tolist()} to "
            f"{seg.x_end.tolist()}{pu} changes assembly mode {len(crossings)} times "
            f"(mode {first:+d} at start, {last:+d} at end); "
            "it must cross the type 2 locus exactly once")
    c = crossings[0]
    if not (seg.t_si <= c.t_s <= seg.t_so):
        raise TrajectoryError(f"{label}: the path meets the type 2 locus at t={c.t_s:.4f} s, "
                              f"outside the constant-acceleration arc [{seg.t_si:g}, {seg.t_so:g}] s "
                              "where the criterion is enforced")
    if c.criterion_residual > criterion_tol:
        raise TrajectoryError(
            f"{label}: acceleration xdd_s={seg.xdd_s.tolist()}{au} violates the type 2 criterion "
            f"at the crossing x={c.point.tolist()}{pu}: normalised residual "
            f"{c.criterion_residual:.3g} > {criterion_tol:g} "
            f"({np.degrees(np.arcsin(min(1, c.criterion_residual))):.3f} deg)")
    return c


@renamed_kwargs(mech="mechanism")
def plan_crossing(mechanism: Mechanism, segments, working_mode=None, *, snap=False,
                  design=False, criterion_tol=1e-2, type1_tol=2e-2, tangent_tol=0.05,
                  name="custom") -> CrossingTrajectory:
    """Build and check a crossing trajectory.

    Parameters
    ----------
    mechanism : the mechanism.
    segments : sequence of dicts with keys ``x_start``, ``x_end``, ``x_s`` (m), ``xd_s``
        (m/s), ``xdd_s`` (m/s², or its magnitude when ``design``), ``t0``, ``t_si``,
        ``t_s``, ``t_so``, ``tf`` (s). Consecutive segments must share the clock
        (``tf`` of one = ``t0`` of the next) and the point (``x_end`` = next ``x_start``).
    working_mode : the mechanism's working mode (default: its ``working_mode_default``).
    snap : move each x_s to the nearest point of the type 2 locus first.
    design : replace each ``xdd_s`` by the criterion-respecting acceleration of the same
        norm closest in direction (see :func:`design_acceleration`).
    criterion_tol : largest normalised criterion residual accepted at a crossing
        (1e-2 ≈ 0.57° between ẍ and the admissible direction).
    type1_tol : smallest type 1 margin accepted along the path.
    tangent_tol : smallest |cos| between ẋ_s and the locus normal.

    Raises
    ------
    TrajectoryError naming the offending value, before anything is simulated.
    """
    wm = tuple(getattr(mechanism, "working_mode_default", None) if working_mode is None
               else working_mode)
    segs = []
    for k, spec in enumerate(segments):
        spec = dict(spec)
        missing = {"x_start", "x_end", "x_s", "xd_s", "xdd_s", "t0", "t_si", "t_s", "t_so",
                   "tf"} - set(spec)
        if missing:
            raise TrajectoryError(f"segment {k}: missing {sorted(missing)}")
        if k > 0:
            prev = segs[-1]
            if abs(spec["t0"] - prev.tf) > 1e-12:
                raise TrajectoryError(f"segment {k}: t0={spec['t0']} must equal the previous tf={prev.tf}")
            if not np.allclose(spec["x_start"], prev.x_end, atol=1e-12, rtol=0):
                raise TrajectoryError(f"segment {k}: x_start={spec['x_start']} must equal the "
                                      f"previous x_end={prev.x_end.tolist()}")
        try:
            xs = check_finite(f"segment {k} x_s", spec["x_s"], (mechanism.n_dof,))
        except ValueError as e:
            raise TrajectoryError(str(e)) from None
        if snap:
            xs, _ = mechanism.nearest_singular(xs, wm)
        xdd = np.asarray(spec["xdd_s"], float)
        if design:
            mag = float(np.linalg.norm(xdd)) if xdd.ndim else float(xdd)
            hint = xdd if xdd.ndim else None
            xdd = design_acceleration(mechanism, xs, spec["xd_s"], mag, wm, hint)
        seg = CrossingSegment(spec["t0"], spec["t_si"], spec["t_s"], spec["t_so"], spec["tf"],
                              spec["x_start"], spec["x_end"], xs, spec["xd_s"], xdd)
        segs.append(seg)
    crossings = tuple(_check_segment(mechanism, s, wm, k, criterion_tol, type1_tol, tangent_tol)
                      for k, s in enumerate(segs))
    config = {"snap": snap, "design": design, "criterion_tol": criterion_tol,
              "type1_tol": type1_tol, "tangent_tol": tangent_tol}
    return CrossingTrajectory(mechanism, tuple(segs), wm, crossings, name, config)
