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
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError
from pkmcross.model.mechanism import inv_cond, kernel_direction
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.reference.base import Crossing, Reference, TrajectoryError, check_path

__all__ = ["ContactSegment", "ContactTrajectory", "plan_contact", "required_phi_ddot",
           "passive_effort"]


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
    elbow mode before the contact (it flips at t_c).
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

    @property
    def t_c(self) -> float:
        """Contact instant, s: the middle of the segment."""
        return 0.5 * (self.t0 + self.tf)

    def _polar(self, t, clamp=True):
        """r gap (L − r), r, ṙ, r̈, φ, φ̇, φ̈ at t (N,); with ``clamp=False`` the segment's
        formulas continued past its ends (smooth), for difference stencils."""
        T = self.tf - self.t0
        tau = np.clip(t - self.t0, 0.0, T) if clamp else t - self.t0
        moving = (t > self.t0) & (t < self.tf) if clamp else np.ones(np.shape(t), bool)
        th = np.pi * tau / T
        k = np.pi / T
        s, c = np.sin(th), np.cos(th)
        # w = sin⁴, 1 − w = cos²(1 + sin²) — kept without cancellation
        gap = self.depth * c**2 * (1 + s**2)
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
        r1 = self.depth * w1
        r2 = self.depth * w2
        z = np.where(moving, 1.0, 0.0)
        return gap, self.L - gap, r1 * z, r2 * z, phi, phi1 * z, phi2 * z

    def cartesian(self, t):
        """Platform position, velocity and acceleration at the times ``t`` ((N,) array, s):
        three (N, 2) arrays in m, m/s, m/s²."""
        gap, r, r1, r2, phi, p1, p2 = self._polar(np.asarray(t, float))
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

    def cartesian(self, t):
        scalar = np.ndim(t) == 0
        t = np.atleast_1d(np.asarray(t, float))
        if not np.all(np.isfinite(t)):
            raise InputError(f"t must be finite, got {t!r}")
        x, v, a = (np.empty((t.size, 2)) for _ in range(3))
        w = self._which(t)
        for k, seg in enumerate(self.segments):
            m = w == k
            if np.any(m):
                x[m], v[m], a[m] = seg.cartesian(t[m])
        return (x[0], v[0], a[0]) if scalar else (x, v, a)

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
                                                         "lam0", "phi_bump")} | {"t_c": s.t_c}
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


@renamed_kwargs(mech="mechanism")
def plan_contact(mechanism: FiveBarDyad, segments, working_mode=None, *, criterion_tol=1e-4,
                 type1_tol=2e-2, type2_margin=0.3, name="custom-lpjts") -> ContactTrajectory:
    """Build and check an LPJTS-crossing reference.

    segments : dicts with ``t0``, ``tf`` (s), ``phi0``, ``phi1`` (rad), ``depth`` (m),
    optional ``phi_bump`` (rad); consecutive segments share clock and end point; the dyad
    elbow mode starts at ``mechanism.leg_mode_default`` and flips at every contact.
    type2_margin : smallest 1/κ(A) of the five-bar accepted along the path.

    Raises ``TrajectoryError`` naming the offending value.
    """
    wm = tuple(mechanism.working_mode_default if working_mode is None else working_mode)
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
                             float(spec.get("phi_bump", 0.0)))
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
    return ContactTrajectory(mechanism, tuple(segs), wm, tuple(crossings), name,
                           {"criterion_tol": criterion_tol, "type1_tol": type1_tol,
                            "type2_margin": type2_margin})
