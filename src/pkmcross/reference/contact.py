"""LPJTS-crossing references: the platform path touches the dyad's stretched circle.

Each segment is written around the dyad pivot C (see
:mod:`~pkmcross.model.robots.five_bar_dyad.model`) as radius and angle::

    r(t) = L − δ (1 − w(τ)),   w(τ) = sin⁴(π τ / T),   τ = t − t0, T = tf − t0
    φ(t) = φ0 + (φ1 − φ0) s(τ/T) + b sin⁴(π τ / T)

s is the rest-to-rest quintic (10s³ − 15s⁴ + 6s⁵), so the platform starts and ends at
rest (w has zero first three derivatives at the ends). The path touches r = L = l31 + l32
tangentially at t_c = t0 + T/2 (ṙ = 0 there) from inside, and the dyad's elbow passes
through the stretched configuration, flipping its mode.

Criterion at the contact (Table 1, q̇_dsᵀ τ_d = 0): with r symmetric about t_c (r⃛ = 0),
q̈32(t_c) = 0 and the criterion reduces to φ̈(t_c) = 0 (module docstring of
``five_bar_dyad``) — true for b = 0 by symmetry of s; ``b ≠ 0`` gives φ̈(t_c) =
−4 b (π/T)² and violates it (the refusal is tested with it).

The dyad joints are computed from the gap L − r and the half-angle form
sin(q32/2) = ±sqrt((L − r)(L + r) / (4 l31 l32)), signed by cos(π τ/T) so q32 passes
smoothly through 0 at the contact (no cancellation near the singularity); their
derivatives by 5-point central differences of that smooth function.

Pressed contacts (issue 25): under model error the tracking error can leave the platform
short of the circle, and the elbow then swings back instead of flipping. With ``press`` p > 0
the actuated joints are driven along a commanded path tangent to the circle of radius L + p
(:meth:`ContactTrajectory.commanded`), while the platform and dyad state of the reference stay
the planned, reachable ones (the model's terms are evaluated there): the loop pushes the tip
onto the stretched circle with a margin p. :func:`press_margin` bounds the radial tracking
error at the contacts for a stated parameter error and loop gain (the margin to use);
:func:`press_limit` the press above which the push brings the elbow back through the stretched
configuration. Derivation: docs/explanation/lpjts.md.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError
from pkmcross.model.idm import joint_space_classical
from pkmcross.model.mechanism import State, inv_cond, kernel_direction
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.reference.base import (Crossing, Reference, ReferenceTable, TrajectoryError,
                                     check_path)

__all__ = ["ContactSegment", "ContactTrajectory", "plan_contact", "required_phi_ddot",
           "passive_effort", "press_margin", "press_limit"]


@renamed_kwargs(mech="mechanism")
def required_phi_ddot(mechanism: FiveBarDyad, r_ddot: float, r_dddot: float) -> float:
    """φ̈ at the stretched contact that meets the LPJTS criterion, for a radial profile with
    r̈ (< 0) and r⃛ there (derivation in :mod:`~pkmcross.model.robots.five_bar_dyad.model`)."""
    if not r_ddot < 0:
        raise InputError(f"the path must curve away from the stretched circle: r̈ < 0, got {r_ddot!r}")
    L, l1, l2 = mechanism.L, mechanism.l31, mechanism.l32
    M = mechanism.dyad_inertia(0.0)
    omega = np.sqrt(-r_ddot * L / (l1 * l2))
    q32dd = omega * r_dddot / (3 * r_ddot)
    a = l2 * M[0, 0] - L * M[0, 1]
    c = (l2 * M[0, 1] - L * M[1, 1]) - (l2 / L) * a
    return float(-q32dd * c / a)


@dataclass(frozen=True)
class ContactSegment:
    """One rest-to-rest motion whose platform path touches the stretched circle at t_c.

    t0, tf : s. phi0, phi1 : rad, polar angle around C at the ends. depth : δ, m, how far
    inside the circle the ends are. phi_bump : b, rad (0 meets the criterion). lam0 : dyad
    elbow mode before the contact (it flips at t_c). press : p, m, how far past the
    stretched circle the commanded path goes at t_c (:meth:`cartesian` with
    ``commanded=True``: r_c(t) = L + p − (δ + p)(1 − w(τ)), the same ends).
    """

    C: tuple
    L: float
    l31: float
    l32: float
    t0: float
    tf: float
    phi0: float
    phi1: float
    depth: float
    lam0: int
    phi_bump: float = 0.0
    press: float = 0.0

    @property
    def t_c(self) -> float:
        """Contact instant, s: the middle of the segment."""
        return 0.5 * (self.t0 + self.tf)

    def _polar(self, t, clamp=True, commanded=False):
        """r gap (L − r), r, ṙ, r̈, φ, φ̇, φ̈ at t (N,); with ``clamp=False`` the segment's
        formulas continued past its ends (smooth), for difference stencils. With
        ``commanded=True`` the commanded path: the same profile tangent to the circle of
        radius L + press (depth δ + press), so its gap goes down to −press."""
        T = self.tf - self.t0
        p = self.press if commanded else 0.0
        depth = self.depth + p
        tau = np.clip(t - self.t0, 0.0, T) if clamp else t - self.t0
        moving = (t > self.t0) & (t < self.tf) if clamp else np.ones(np.shape(t), bool)
        th = np.pi * tau / T
        k = np.pi / T
        s, c = np.sin(th), np.cos(th)
        # w = sin⁴, 1 − w = cos²(1 + sin²) — kept without cancellation
        gap = depth * c**2 * (1 + s**2) - p
        w1 = 4 * s**3 * c * k
        w2 = (12 * s**2 * c**2 - 4 * s**4) * k**2
        u = tau / T
        sq = 10 * u**3 - 15 * u**4 + 6 * u**5
        sq1 = (30 * u**2 - 60 * u**3 + 30 * u**4) / T
        sq2 = (60 * u - 180 * u**2 + 120 * u**3) / T**2
        dphi = self.phi1 - self.phi0
        b = self.phi_bump
        phi = self.phi0 + dphi * sq + b * s**4
        phi1 = dphi * sq1 + b * w1
        phi2 = dphi * sq2 + b * w2
        r1 = depth * w1
        r2 = depth * w2
        z = np.where(moving, 1.0, 0.0)
        return gap, self.L - gap, r1 * z, r2 * z, phi, phi1 * z, phi2 * z

    def cartesian(self, t, commanded=False):
        """Platform position, velocity and acceleration at the times ``t`` ((N,) array, s):
        three (N, 2) arrays in m, m/s, m/s². The planned path (the dyad's tip, tangent to
        the stretched circle), or with ``commanded=True`` the path the actuated joints are
        driven along (tangent to the circle of radius L + press)."""
        gap, r, r1, r2, phi, p1, p2 = self._polar(np.asarray(t, float), commanded=commanded)
        e = np.stack([np.cos(phi), np.sin(phi)], -1)
        n = np.stack([-np.sin(phi), np.cos(phi)], -1)
        x = np.asarray(self.C) + r[:, None] * e
        v = r1[:, None] * e + (r * p1)[:, None] * n
        a = ((r2 - r * p1**2)[:, None] * e + (2 * r1 * p1 + r * p2)[:, None] * n)
        return x, v, a

    def passive(self, t, clamp=True):
        """Dyad joints (q31, q32) at t (N,), smooth through the flip; ``clamp=False``
        continues the segment's formula past its ends (see :meth:`_polar`)."""
        t = np.asarray(t, float)
        _, r, _, _, phi, _, _ = self._polar(t, clamp)
        T = self.tf - self.t0
        th = np.pi * (np.clip(t - self.t0, 0, T) if clamp else t - self.t0) / T
        # the half-angle magnitude is |cos θ|·sqrt(δ(1 + sin²θ)(L + r)/(4 l31 l32)); the signed
        # cos θ continues it smoothly through the contact, where the elbow flips
        half = self.lam0 * np.cos(th) * np.sqrt(
            self.depth * (1 + np.sin(th) ** 2) * (self.L + r) / (4 * self.l31 * self.l32))
        q32 = 2 * np.arcsin(np.clip(half, -1, 1))
        q31 = phi - np.arctan2(self.l32 * np.sin(q32), self.l31 + self.l32 * np.cos(q32))
        return np.stack([q31, q32], -1)


@dataclass(frozen=True)
class ContactTrajectory(Reference):
    """Contact segments on one clock (the LPJTS counterpart of
    :class:`~pkmcross.reference.CrossingTrajectory`, same interface). ``crossings`` lists
    the LPJTS contacts, their modes being the dyad elbow modes; :meth:`planned_mode`
    returns the planned dyad elbow mode (what a simulation checks)."""

    mechanism: FiveBarDyad
    segments: tuple
    working_mode: tuple
    crossings: tuple = ()
    name: str = "lpjts"
    config: dict = field(default_factory=dict)
    kind: str = "lpjts"

    @property
    def t_start(self):
        """Start of the first segment, s."""
        return self.segments[0].t0

    @property
    def t_end(self):
        """End of the last segment, s."""
        return self.segments[-1].tf

    def _which(self, t):
        return np.searchsorted([s.tf for s in self.segments[:-1]], t, side="left")

    @property
    def press(self) -> float:
        """The press margin, m: how far past the stretched circle the commanded path goes
        (0: the commanded path is the planned one, tangent to the circle)."""
        return max((s.press for s in self.segments), default=0.0)

    def pressed(self, press: float) -> "ContactTrajectory":
        """The same reference with every contact's commanded path pressed ``press`` m past
        the stretched circle (the planned path, its checks and contacts unchanged)."""
        press = _check_press(press, self.mechanism)
        return dataclasses.replace(
            self, segments=tuple(dataclasses.replace(s, press=press) for s in self.segments),
            config={**self.config, "press": press})

    def cartesian(self, t, commanded=False):
        """(x, ẋ, ẍ) of the planned path (the dyad's tip); ``commanded=True``: of the
        path the actuated joints are driven along (:meth:`commanded`)."""
        scalar = np.ndim(t) == 0
        t = np.atleast_1d(np.asarray(t, float))
        if not np.all(np.isfinite(t)):
            raise InputError(f"t must be finite, got {t!r}")
        x, v, a = (np.empty((t.size, 2)) for _ in range(3))
        w = self._which(t)
        for k, seg in enumerate(self.segments):
            m = w == k
            if np.any(m):
                x[m], v[m], a[m] = seg.cartesian(t[m], commanded)
        return (x[0], v[0], a[0]) if scalar else (x, v, a)

    def commanded(self, t):
        """(x, ẋ, ẍ) of the commanded platform path: tangent to the circle of radius
        L + press around C, so it passes the stretched circle by ``press`` at each contact
        (equal to :meth:`cartesian` when press = 0). The actuated joints of the reference
        (:meth:`joint`, :meth:`tabulate`) are this path's IGM; the platform and passive
        state stay the planned ones, which the dyad can reach."""
        return self.cartesian(t, commanded=True)

    def joint(self, t):
        """(qa, q̇a, q̈a) of the commanded path (:meth:`commanded`)."""
        scalar = np.ndim(t) == 0
        tt = np.atleast_1d(np.asarray(t, float))
        x, v, a = self.commanded(tt)
        q, qd, qdd = self._joint_rows(x, v, a, self.passive(tt)[0], t=tt)
        return (q[0], qd[0], qdd[0]) if scalar else (q, qd, qdd)

    def planned_state(self, t) -> State:
        """The physical :class:`State` of the planned motion at scalar t: the platform, the
        dyad and the actuated joints that close the five-bar onto the planned platform (its
        IGM). :meth:`state` carries the commanded joints instead, which differ from these by
        the press near a contact."""
        tt = np.array([float(t)])
        x, v, a = self.cartesian(tt)
        qd, qd_dot, _ = self.passive(tt)
        q, qdot, _ = self._joint_rows(x, v, a, qd, t=tt)
        return State(q[0], qd[0], x[0], qdot[0], qd_dot[0], v[0])

    def tabulate(self, t) -> ReferenceTable:
        """Sample everything a run needs at times t (N,): the planned platform and
        passive state, the actuated joints of the commanded path (A, B and b of the
        five-bar do not depend on the dyad, so the planned qd serves both)."""
        t = np.atleast_1d(np.asarray(t, float))
        if not np.all(np.isfinite(t)):
            raise InputError(f"t must be finite, got {t!r}")
        x, v, a = self.cartesian(t)
        qd, qd_dot, qd_ddot = self.passive(t)
        q, qdot, qddot = self._joint_rows(*self.commanded(t), qd, t=t)
        return ReferenceTable(self, t, x, v, a, q, qdot, qddot, qd, qd_dot, qd_ddot,
                              np.asarray(self.planned_mode(t), int))

    def passive(self, t):
        """(qd, q̇d, q̈d), each (N, 2), by 5-point differences of the smooth dyad angles."""
        t = np.atleast_1d(np.asarray(t, float))
        h = 1e-3
        # each sample's stencil is evaluated on that sample's own segment
        f = [self._seg_passive(t, d * h) for d in (-2, -1, 0, 1, 2)]
        qd1 = (-f[4] + 8 * f[3] - 8 * f[1] + f[0]) / (12 * h)
        qd2 = (-f[4] + 16 * f[3] - 30 * f[2] + 16 * f[1] - f[0]) / (12 * h**2)
        return f[2], qd1, qd2

    def _seg_passive(self, t, dt):
        out = np.empty((t.size, 2))
        w = self._which(t)
        for k, seg in enumerate(self.segments):
            m = w == k
            if np.any(m):
                # the stencil of a sample near a segment end must see the segment's smooth
                # motion, not its clamped rest (a frozen stencil gave 1.5e-2 rad/s² errors)
                out[m] = seg.passive(t[m] + dt, clamp=False)
        return out

    def planned_mode(self, t):
        """Planned dyad elbow mode at times t (N,)."""
        t = np.atleast_1d(np.asarray(t, float))
        qd, _, _ = self.passive(t)
        lam = np.where(np.sin(qd[:, 1]) >= 0, 1, -1)
        # exactly at a contact the angle is 0: report the mode before it
        for c in self.crossings:
            lam[np.isclose(t, c.t_s, atol=1e-12, rtol=0)] = c.assembly_mode_before
        return lam

    leg_mode = planned_mode

    def to_json(self):
        """Plain-data form (``trajectory.json``): name, kind, working mode, times (s), each
        segment's parameters and contact instant, the located contacts and the configuration."""
        return {"name": self.name, "kind": self.kind, "working_mode": list(self.working_mode),
                "t_start": self.t_start, "t_end": self.t_end,
                "segments": [{k: getattr(s, k) for k in ("t0", "tf", "phi0", "phi1", "depth",
                                                         "lam0", "phi_bump", "press")}
                             | {"t_c": s.t_c}
                             for s in self.segments],
                "crossings": [c.to_json() for c in self.crossings], "config": self.config}


def passive_effort(traj: ContactTrajectory, t):
    """(q̇_dsᵀ τ_d, |τ_d|) of the reference at scalar t: N·m (q̇_ds unit)."""
    mech = traj.mechanism
    tab = traj.tabulate(np.array([float(t)]))
    s, qdd_a = tab.sample(0)
    qdd_d = tab.qd_ddot[0]
    kin, dyn = mech.kinematics(s), mech.dynamics(s)
    tau_d = dyn.Md @ np.concatenate([qdd_a, qdd_d]) + dyn.cd
    return float(kernel_direction(kin.Jd) @ tau_d), float(np.linalg.norm(tau_d))


def _contact_residual(traj: ContactTrajectory, t, scale):
    """|q̇_dsᵀ τ_d| / scale at t (the normalisation of criterion_residual_lpjts)."""
    return abs(passive_effort(traj, t)[0]) / scale if scale > 0 else 0.0


def _check_press(press, mechanism):
    """The press margin as a float, m, in [0, l31 + l32 − |l31 − l32|) (a commanded path
    past that would ask the five-bar to pull the folded dyad's tip); InputError otherwise."""
    lim = mechanism.L - abs(mechanism.l31 - mechanism.l32)
    if isinstance(press, bool) or not isinstance(press, (int, float, np.floating, np.integer)):
        raise TrajectoryError(f"press must be a margin in metres (a number >= 0), got "
                              f"{type(press).__name__} {press!r}")
    if not (np.isfinite(press) and 0.0 <= press < lim):
        raise TrajectoryError(f"press={press!r} m must be a finite margin in [0, {lim:g}) m "
                              "(how far past the stretched circle the commanded path goes)")
    return float(press)


@renamed_kwargs(mech="mechanism")
def plan_contact(mechanism: FiveBarDyad, segments, working_mode=None, *, criterion_tol=1e-4,
                 type1_tol=2e-2, type2_margin=0.3, press=0.0, press_for_error=None,
                 loop_omega=30.0, name="custom-lpjts") -> ContactTrajectory:
    """Build and check an LPJTS-crossing reference.

    segments : dicts with ``t0``, ``tf`` (s), ``phi0``, ``phi1`` (rad), ``depth`` (m),
    optional ``phi_bump`` (rad); consecutive segments share clock and end point; the dyad
    elbow mode starts at ``mechanism.leg_mode_default`` and flips at every contact.
    type2_margin : smallest 1/κ(A) of the five-bar accepted along the path.
    press : m, how far past the stretched circle the actuated joints are driven at each
        contact (:meth:`ContactTrajectory.commanded`); 0: the path only touches it.
    press_for_error : instead of ``press``, the plant's parameter error (fraction, e.g. 0.1
        for ±10 %) the press must absorb: press = :func:`press_margin` of the planned path
        for that error and ``loop_omega``.
    loop_omega : rad/s, natural frequency of the critically damped loop that will track
        the reference (the case's controllers: 30); sets :func:`press_margin` and the
        largest press the elbow survives, :func:`press_limit` — a press above it is refused.

    Raises ``TrajectoryError`` naming the offending value.
    """
    if press_for_error is not None and press != 0.0:
        raise TrajectoryError(f"give press (m) or press_for_error (a fraction), not both: "
                              f"press={press!r}, press_for_error={press_for_error!r}")
    try:
        _positive("loop_omega", loop_omega, np.inf)
        if press_for_error is not None:
            _positive("press_for_error", press_for_error, 1.0, zero=True)
    except InputError as e:
        raise TrajectoryError(str(e)) from None
    wm = tuple(mechanism.working_mode_default if working_mode is None else working_mode)
    press = _check_press(press, mechanism)
    segs, lam = [], mechanism.leg_mode_default
    for k, spec in enumerate(segments):
        missing = {"t0", "tf", "phi0", "phi1", "depth"} - set(spec)
        if missing:
            raise TrajectoryError(f"segment {k}: missing {sorted(missing)}")
        for key in ("t0", "tf", "phi0", "phi1", "depth", "phi_bump"):
            if key in spec and not np.isfinite(spec[key]):
                raise TrajectoryError(f"segment {k}: {key} must be finite, got {spec[key]!r}")
        if not spec["t0"] < spec["tf"]:
            raise TrajectoryError(f"segment {k}: times must be ordered t0 < tf, got "
                                  f"t0={spec['t0']}, tf={spec['tf']}")
        if not (0 < spec["depth"] < mechanism.L - abs(mechanism.l31 - mechanism.l32)):
            raise TrajectoryError(f"segment {k}: depth={spec['depth']} m must lie in (0, "
                                  f"{mechanism.L - abs(mechanism.l31 - mechanism.l32):g}) m")
        seg = ContactSegment(tuple(mechanism.C), mechanism.L, mechanism.l31, mechanism.l32,
                             float(spec["t0"]), float(spec["tf"]), float(spec["phi0"]),
                             float(spec["phi1"]), float(spec["depth"]), lam,
                             float(spec.get("phi_bump", 0.0)), press)
        if segs:
            if abs(seg.t0 - segs[-1].tf) > 1e-12:
                raise TrajectoryError(f"segment {k}: t0={seg.t0} must equal the previous tf={segs[-1].tf}")
            xa = segs[-1].cartesian(np.array([segs[-1].tf]))[0][0]
            xb = seg.cartesian(np.array([seg.t0]))[0][0]
            if not np.allclose(xa, xb, atol=1e-12):
                raise TrajectoryError(f"segment {k}: starts at {xb.tolist()} m, not where the "
                                      f"previous one ends ({xa.tolist()} m)")
        segs.append(seg)
        lam = -lam
    traj = ContactTrajectory(mechanism, tuple(segs), wm, (), name)
    for k, seg in enumerate(segs):
        def away_from_type2(ti, xi, q, k=k):
            A, _, _, _, _ = mechanism.first_order(xi, q, np.zeros(2))
            ik = inv_cond(A)
            if ik < type2_margin:
                raise TrajectoryError(f"segment {k}: the five-bar comes near its type 2 "
                                      f"singularity at t={ti:.4f} s, x={xi.tolist()} m "
                                      f"(1/κ(A) = {ik:.3g} < {type2_margin:g}); an LPJTS case "
                                      "must not coincide with a type 2 one")

        t = np.linspace(seg.t0, seg.tf, 401)
        check_path(mechanism, t, seg.cartesian(t)[0], wm, f"segment {k}", type1_tol,
                   away_from_type2)
    crossings = []
    for k, seg in enumerate(segs):
        # τ_d vanishes at a criterion-respecting contact: normalise by the segment's largest |τ_d|
        scale = max(passive_effort(traj, ti)[1] for ti in np.linspace(seg.t0, seg.tf, 61)[1:-1])
        res = _contact_residual(traj, seg.t_c, scale)
        if res > criterion_tol:
            raise TrajectoryError(
                f"segment {k}: the LPJTS criterion q̇_dsᵀ τ_d = 0 is violated at the contact "
                f"t={seg.t_c:.4f} s: normalised residual {res:.3g} > {criterion_tol:g} "
                f"(phi_bump={seg.phi_bump} makes φ̈(t_c) ≠ 0)")
        xc = seg.cartesian(np.array([seg.t_c]))[0][0]
        crossings.append(Crossing(seg.t_c, xc, res, seg.lam0, -seg.lam0, k))
    traj = ContactTrajectory(mechanism, tuple(segs), wm, tuple(crossings), name,
                             {"criterion_tol": criterion_tol, "type1_tol": type1_tol,
                              "type2_margin": type2_margin, "press": 0.0})
    if press_for_error is not None:
        press = _check_press(press_margin(traj, press_for_error, loop_omega), mechanism)
        traj = dataclasses.replace(traj, config={**traj.config,
                                                 "press_for_error": float(press_for_error),
                                                 "loop_omega": float(loop_omega)})
    if press == 0.0:
        return traj
    limit = press_limit(traj, loop_omega)
    if press > limit:
        why = (f" (the tracking-error bound for ±{100 * press_for_error:g} % parameter error)"
               if press_for_error is not None else "")
        raise TrajectoryError(
            f"press={press:.3g} m{why} exceeds {limit:.3g} m, the largest press the dyad's "
            f"elbow survives without flipping back under a loop of ω = {loop_omega:g} rad/s "
            "(press_limit): stiffen the loop (the margin falls as 1/ω², the limit as 1/ω) or "
            "lower the error to absorb")
    return dataclasses.replace(traj.pressed(press), config={**traj.config, "press": press,
                                                            "press_limit": limit})


def _inverse_dynamics(kin, dyn, qa_ddot, qd_ddot, x_ddot):
    """Actuator torques of eq. (12) for the accelerations given (J_d, A invertible)."""
    qdd = np.concatenate([qa_ddot, qd_ddot])
    lam2 = np.linalg.solve(kin.Jd.T, dyn.Md @ qdd + dyn.cd)
    w_d = dyn.Mx @ x_ddot + dyn.cx + kin.Jx.T @ lam2
    return dyn.Ma @ qdd + dyn.ca - kin.Ja.T @ lam2 - kin.B.T @ np.linalg.solve(kin.A.T, w_d)


def _positive(name, v, hi, zero=False):
    """Refuse ``v`` unless it is a finite real in (0, hi) ([0, hi) with ``zero``)."""
    ok = (not isinstance(v, bool) and isinstance(v, (int, float, np.floating, np.integer))
          and np.isfinite(v) and (0 <= v if zero else 0 < v) and v < hi)
    if not ok:
        raise InputError(f"{name} must be a finite number in {'[' if zero else '('}0, {hi:g}), "
                         f"got {v!r}")


def press_limit(reference: ContactTrajectory, omega: float) -> float:
    """Largest press (m) at which the elbow, once through the stretched configuration, is
    not pushed back through it before the commanded path returns inside the circle
    (derivation in docs/explanation/lpjts.md), the smallest over the contacts:

        m_max = sqrt(2 L I_e |r̈| / (ω² Λ_rr l31 l32))

    with I_e = aᵀ M_d a, a = (−l32/L, 1), the elbow's inertia with the tip held (M_d the
    dyad's inertia at q32 = 0), Λ_rr the five-bar's Cartesian inertia along the radius
    (J⁻ᵀ diag(zz) J⁻¹ + m3 I, J = −A⁻¹B) — the loop pushes the tip out with stiffness
    ω² Λ_rr — and r̈ the planned radial acceleration at the contact. It comes from
    Ω_m Δ < 2: the outward push makes q32 = 0 a stable point of the elbow (frequency
    Ω(t)² = ω² Λ_rr (l31 l32/L) (r_c(t) − L)/I_e), and over the time 2Δ = 2 sqrt(2 m/|r̈|)
    the commanded path spends outside, the elbow must turn by less than half a period."""
    if not isinstance(reference, ContactTrajectory):
        raise InputError(f"reference must be a ContactTrajectory (plan_contact), got "
                         f"{type(reference).__name__}")
    _positive("omega", omega, np.inf)
    mech = reference.mechanism
    a = np.array([-mech.l32 / mech.L, 1.0])
    Ie = float(a @ mech.dyad_inertia(0.0) @ a)
    out = np.inf
    for c in reference.crossings:
        s = reference.planned_state(c.t_s)
        kin, dyn = mech.kinematics(s), mech.dynamics(s)
        Jinv = np.linalg.inv(-np.linalg.solve(kin.A, kin.B))
        Mq = dyn.Ma[:, :mech.n_dof]
        Lam = Jinv.T @ Mq @ Jinv + dyn.Mx
        n = (s.x - np.asarray(mech.C)) / np.linalg.norm(s.x - np.asarray(mech.C))
        r_ddot = float(reference.segments[c.segment]._polar(np.array([c.t_s]))[3][0])
        out = min(out, float(np.sqrt(2 * mech.L * Ie * abs(r_ddot)
                                     / (omega**2 * float(n @ Lam @ n) * mech.l31 * mech.l32))))
    return out


def press_margin(reference: ContactTrajectory, error_fraction: float, omega: float,
                 zone_inv_kappa: float = 0.1, samples: int = 301) -> float:
    """Bound (m) on how far short of the stretched circle the platform can fall at a contact
    of ``reference`` when every dynamic parameter of the plant is within ±``error_fraction``
    of the model's and a critically damped computed-torque loop of natural frequency
    ``omega`` (rad/s) tracks the actuated joints (derivation in docs/explanation/lpjts.md):

        |Δτ_j(t)| ≤ ε Σ_i |τ_j,i(t)|          (τ is linear in the parameters p_i; τ_j,i = p_i ∂τ_j/∂p_i)
        |d_j(t)| ≤ Σ_k |(M⁻¹)_jk| |Δτ_k(t)| / (1 − ε)   (disturbance acceleration)
        |e_j(t_c)| ≤ ∫ g(t_c − s) |d_j(s)| ds,  g(t) = t e^{−ω t}   (ë + 2ωė + ω²e = d)
        |e_r(t_c)| ≤ Σ_j |n_rᵀ (−A⁻¹B)|_j |e_j(t_c)|

    the largest over the contacts. Inside the zone where 1/κ(J_d) < ``zone_inv_kappa``
    (eq. 12 degenerates there) the disturbance bound is the larger of its values at the
    zone's two edges. Evaluated on ``samples`` instants over the reference; the reference's
    own press is ignored (its planned state is the same)."""
    if not isinstance(reference, ContactTrajectory):
        raise InputError(f"reference must be a ContactTrajectory (plan_contact), got "
                         f"{type(reference).__name__}")
    _positive("error_fraction", error_fraction, 1.0, zero=True)
    _positive("omega", omega, np.inf)
    _positive("zone_inv_kappa", zone_inv_kappa, 1.0)
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 101:
        raise InputError(f"samples must be an integer >= 101, got {samples!r}")
    if error_fraction == 0:
        return 0.0
    mech = reference.mechanism
    t = np.linspace(reference.t_start, reference.t_end, int(samples))
    tab = reference.tabulate(t)
    scaled = [mech.scaled({n: 2.0}) for n in mech.dynamic_parameter_names]
    D = np.full((t.size, mech.n_dof), np.nan)
    for k in range(t.size):
        st, qa_ddot = tab.sample(k)
        kin = mech.kinematics(st)              # the geometry: the same for every parameter
        if inv_cond(kin.Jd) < zone_inv_kappa:
            continue
        acc = (qa_ddot, tab.qd_ddot[k], tab.x_ddot[k])
        dyn = mech.dynamics(st)
        tau0 = _inverse_dynamics(kin, dyn, *acc)
        parts = np.array([_inverse_dynamics(kin, m2.dynamics(st), *acc) - tau0 for m2 in scaled])
        M, _ = joint_space_classical(kin, dyn, mech.n_dof)
        D[k] = np.abs(np.linalg.inv(M)) @ np.abs(parts).sum(0)
    ok = np.where(~np.isnan(D[:, 0]))[0]
    for k in np.where(np.isnan(D[:, 0]))[0]:
        lo, hi = ok[ok < k], ok[ok > k]
        D[k] = np.maximum(D[lo[-1]] if lo.size else 0.0, D[hi[0]] if hi.size else 0.0)
    D *= error_fraction / (1.0 - error_fraction)
    dt = t[1] - t[0]
    out = 0.0
    for c in reference.crossings:
        kc = int(np.searchsorted(t, c.t_s))
        lag = c.t_s - t[:kc]
        e = np.trapezoid((lag * np.exp(-omega * lag))[:, None] * D[:kc], dx=dt, axis=0) \
            if kc > 1 else np.zeros(mech.n_dof)
        s = reference.planned_state(c.t_s)
        kin = mech.kinematics(s)
        n = (s.x - np.asarray(mech.C)) / np.linalg.norm(s.x - np.asarray(mech.C))
        gain = n @ (-np.linalg.solve(kin.A, kin.B))
        out = max(out, float(np.abs(gain) @ e))
    return out

