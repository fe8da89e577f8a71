"""3-RPR physics plant built with Pinocchio (PyPI ``pin``), valid through type 2
singularities.

Kinematic tree (all joints act in the plane z = 0)::

    world ─RZ θ1 (at A1)─ stator 1 ─PX ρ1─ slider 1 ─RZ ψ1 (at B1)─ platform
    platform ─RZ α2 (at b2)─ slider 2 ─PX ρ2─ stator 2      (tip pinned to A2)
    platform ─RZ α3 (at b3)─ slider 3 ─PX ρ3─ stator 3      (tip pinned to A3)

Leg 1 is in the tree; legs 2 and 3 are reversed chains hanging from the platform, each
closed by a point constraint (CONTACT_3D) between the origin of its stator body and the
base point A_i, solved by ``constraintDynamics`` with proximal regularisation (the planar
z row of each point constraint is identically zero and is absorbed by the proximal
solver, as in :mod:`pkmcross.plants.pinocchio_five_bar`).

The prismatic coordinates of the reversed chains run from B_i towards A_i, so on the
constraint manifold they *are* the leg lengths ρ_i (no sign flip): the actuator force τ_i,
pushing slider and stator apart, has generalised force +τ_i on that coordinate. The leg
angle at the base is θ_i = φ + α_i − π (the stator points from B_i to A_i), θ1 = q[θ1],
φ = θ1 + ψ1.

Massless legs would leave the reversed chains without inertia (a zero-energy mode: the
solve returns NaN). Each stator body therefore also carries ``anchor_mass`` at its tip,
which the constraint pins to A_i: it never moves in any constrained motion, so it changes
no constrained dynamics, yet it makes the tree's inertia matrix positive definite.

Written from the geometry and the true parameters of a :class:`ThreeRPR`, independently of
its kinematics code (only its parameter fields are read).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.plants.base import Plant, coulomb

__all__ = ["PinocchioThreeRPR"]


def _u(t):
    return np.array([np.cos(t), np.sin(t)])


def _up(t):
    return np.array([-np.sin(t), np.cos(t)])


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _finite(name, value, shape):
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got shape {arr.shape} ({value!r})")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must be finite, got {value!r}")
    return arr


class PinocchioThreeRPR(Plant):
    """Closed-chain 3-RPR dynamics from *true* physical parameters.

    Parameters
    ----------
    params : ThreeRPR — geometry (A1, A2, A3, b2, b3) and true dynamics: platform mass m,
        centre of mass c (None = centroid of B1 B2 B3), inertia Izz about it (None =
        uniform triangular plate, m (a² + b² + c²)/36), Coulomb fs and viscous fv friction
        of the prismatic joints, stator inertias I_leg about A_i, slider masses m_slider
        at B_i.
    dt : RK4 step, s (default 1e-4).
    coulomb_velocity : v_c of the regularised Coulomb friction tanh(ρ̇/v_c), m/s
        (default 0.01; 0 = exact sign).
    mu : proximal regularisation of the constraint solve; iterations : its iterations.
    baumgarte : (Kp, Kd) loop-closure stabilisation gains (default none).
    anchor_mass : kg, > 0 — the point mass at the constrained tip of each reversed chain
        (see the module docstring).

    State
    -----
    z = (q, v), q = (θ1, ρ1, ψ1, α2, ρ2, α3, ρ3) in Pinocchio's joint order.
    """

    n_dof = 3
    n_d = 3

    def __init__(self, params: ThreeRPR, dt: float = 1e-4, coulomb_velocity: float = 0.01,
                 mu: float = 1e-9, iterations: int = 3, baumgarte=(0.0, 0.0),
                 anchor_mass: float = 0.1):
        if not isinstance(params, ThreeRPR):
            raise InputTypeError(f"params must be a ThreeRPR, got {type(params).__name__}")
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be > 0 s, got {dt!r}")
        if not (np.isfinite(coulomb_velocity) and coulomb_velocity >= 0):
            raise InputError(f"coulomb_velocity must be >= 0 m/s, got {coulomb_velocity!r}")
        if not (np.isfinite(mu) and mu > 0):
            raise InputError(f"mu must be > 0, got {mu!r}")
        if int(iterations) != iterations or iterations < 1:
            raise InputError(f"iterations must be an integer >= 1, got {iterations!r}")
        if not (np.isfinite(anchor_mass) and anchor_mass > 0):
            raise InputError(f"anchor_mass must be > 0 kg, got {anchor_mass!r}")
        bg = _finite("baumgarte", baumgarte, (2,))
        self.p = params
        self.dt = float(dt)
        self.v_c = float(coulomb_velocity)
        self.mu, self.iterations = float(mu), int(iterations)
        self.baumgarte = tuple(float(v) for v in bg)
        self.anchor_mass = float(anchor_mass)
        self._build()

    # --------------------------------------------------------------- true parameters
    def _true_values(self):
        p = self.p
        A = np.array([p.A1, p.A2, p.A3], float)
        b = np.array([(0.0, 0.0), p.b2, p.b3], float)
        c = b.mean(axis=0) if p.c is None else np.asarray(p.c, float)
        if p.Izz is None:
            s2 = sum(np.sum((b[i] - b[j]) ** 2) for i, j in ((0, 1), (1, 2), (2, 0)))
            izz = p.m * s2 / 36.0
        else:
            izz = float(p.Izz)
        g = b.mean(axis=0)
        Lc = float(np.sqrt(np.mean(np.sum((b - g) ** 2, axis=1))))
        return A, b, c, izz, Lc

    def describe(self) -> dict:
        p = self.p
        return {"plant": "PinocchioThreeRPR", "dt": self.dt, "coulomb_velocity": self.v_c,
                "A1": list(p.A1), "A2": list(p.A2), "A3": list(p.A3), "b2": list(p.b2),
                "b3": list(p.b3), "rho_min": p.rho_min, "rho_max": p.rho_max, "m": p.m,
                "c": self._c.tolist(), "Izz": self._Izz, "fs": list(p.fs), "fv": list(p.fv),
                "I_leg": list(p.I_leg), "m_slider": list(p.m_slider),
                "anchor_mass": self.anchor_mass, "mu": self.mu, "iterations": self.iterations,
                "baumgarte": list(self.baumgarte)}

    # --------------------------------------------------------------- model building
    def _build(self):
        p = self.p
        A, b, c, izz, Lc = self._true_values()
        self._A, self._b, self._c, self._Izz, self._Lc = A, b, c, izz, Lc
        I_leg = np.asarray(p.I_leg, float)
        m_s = np.asarray(p.m_slider, float)
        tiny = 1e-12  # rotational inertia about x/y: irrelevant in the plane, kept PD

        def body(mass, com, izz_):
            return pin.Inertia(float(mass), np.array([com[0], com[1], 0.0]),
                               np.diag([tiny, tiny, float(izz_)]))

        m = pin.Model()
        RZ, PX = pin.JointModelRZ, pin.JointModelPX

        def at(v):
            return pin.SE3(np.eye(3), np.array([v[0], v[1], 0.0]))

        # leg 1 in the tree: θ1 at A1, ρ1, then ψ1 at B1 carrying the platform
        j_t1 = m.addJoint(0, RZ(), at(A[0]), "theta1")
        m.appendBodyToJoint(j_t1, body(0.0, (0, 0), I_leg[0]), pin.SE3.Identity())
        j_r1 = m.addJoint(j_t1, PX(), pin.SE3.Identity(), "rho1")
        m.appendBodyToJoint(j_r1, body(m_s[0], (0, 0), 0.0), pin.SE3.Identity())
        j_p = m.addJoint(j_r1, RZ(), pin.SE3.Identity(), "psi1")
        m.appendBodyToJoint(j_p, body(p.m, c, izz), pin.SE3.Identity())
        joints = [j_t1, j_r1, j_p]
        tips = []
        for i in (1, 2):
            j_a = m.addJoint(j_p, RZ(), at(b[i]), f"alpha{i + 1}")
            m.appendBodyToJoint(j_a, body(m_s[i], (0, 0), 0.0), pin.SE3.Identity())
            j_r = m.addJoint(j_a, PX(), pin.SE3.Identity(), f"rho{i + 1}")
            # stator: inertia I_leg about its origin (A_i once closed) + the anchor mass there
            m.appendBodyToJoint(j_r, body(self.anchor_mass, (0, 0), I_leg[i]), pin.SE3.Identity())
            joints += [j_a, j_r]
            tips.append(j_r)
        self.model = m
        self.data = m.createData()
        self.nq = m.nq
        iq = [m.joints[j].idx_q for j in joints]
        iv = [m.joints[j].idx_v for j in joints]
        # positions of θ1, ρ1, ψ1, α2, ρ2, α3, ρ3 in q and in v
        self._iq, self._iv = np.array(iq), np.array(iv)
        self._tips = tips
        self.cmodels = pin.StdVec_RigidConstraintModel()
        self.cdatas = pin.StdVec_RigidConstraintData()
        for j_r, Ai in zip(tips, A[1:]):
            cm = pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, m, j_r, pin.SE3.Identity(),
                                          0, at(Ai), pin.ReferenceFrame.LOCAL)
            cm.setBaumgarteCorrectorParameters(pin.BaumgarteCorrectorParameters(*self.baumgarte))
            self.cmodels.append(cm)
            self.cdatas.append(cm.createData())
        pin.initConstraintDynamics(m, self.data, self.cmodels, self.cdatas)
        self.settings = pin.ProximalSettings(1e-14, self.mu, self.iterations)

    # --------------------------------------------------------------- state helpers
    def _split(self, z):
        z = np.asarray(z, float)
        if z.shape != (2 * self.nq,):
            raise InputError(f"z must have shape ({2 * self.nq},), got {z.shape}")
        q, v = z[:self.nq], z[self.nq:]
        return q[self._iq], v[self._iv]            # (θ1, ρ1, ψ1, α2, ρ2, α3, ρ3) and rates

    def _pack(self, qs, vs):
        q, v = np.zeros(self.nq), np.zeros(self.nq)
        q[self._iq], v[self._iv] = qs, vs
        return np.concatenate([q, v])

    def initial_state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None) -> np.ndarray:
        """State at platform pose x = (x, y, φ) (m, m, rad) with leg lengths qa (m).

        The tree coordinates come from x, so the loops close exactly; ``qa`` must agree
        with the leg lengths of x (1e-8 m), ``qd`` (if given) with the leg angles modulo 2π
        (it then picks their unwrapped values). At rest unless ``x_dot`` (m/s, m/s, rad/s)
        or ``qa_dot`` (m/s) is given; with ``qa_dot`` alone ẋ solves A ẋ = diag(ρ) ρ̇ (not
        at a type 2 singularity). Velocities given together, and ``qd_dot``, are checked
        against each other.

        Raises
        ------
        ValueError naming the inconsistent or non-finite value.
        """
        x = _finite("x", x, (3,))
        qa = _finite("qa", qa, (3,))
        A, b = self._A, self._b
        r = np.array([[np.cos(x[2]) * bi[0] - np.sin(x[2]) * bi[1],
                       np.sin(x[2]) * bi[0] + np.cos(x[2]) * bi[1]] for bi in b])
        e = x[:2] + r - A
        rho = np.linalg.norm(e, axis=1)
        if np.any(rho <= 0):
            raise InputError(f"x={x.tolist()} puts a platform joint on its base joint")
        tol = 1e-8
        if np.max(np.abs(rho - qa)) > tol:
            raise InputError(f"qa={qa.tolist()} m does not close the loops at x={x.tolist()}: "
                            f"the leg lengths there are {rho.tolist()} m")
        theta = np.arctan2(e[:, 1], e[:, 0])
        if qd is not None:
            qd = _finite("qd", qd, (3,))
            gap = np.angle(np.exp(1j * (qd - theta)))
            if np.max(np.abs(gap)) > tol:
                raise InputError(f"qd={qd.tolist()} rad are not the leg angles at x={x.tolist()} "
                                f"(modulo 2π they are {theta.tolist()})")
            theta = qd
        phi = x[2]
        if x_dot is None and qa_dot is None:
            if qd_dot is not None:
                raise InputError("qd_dot given without x_dot or qa_dot: give the platform or "
                                "joint velocities")
            xd = np.zeros(3)
        elif x_dot is None:
            qa_dot = _finite("qa_dot", qa_dot, (3,))
            Amat = np.column_stack([e, r[:, 0] * e[:, 1] - r[:, 1] * e[:, 0]])
            if np.linalg.cond(Amat) > 1e12:
                raise InputError(f"qa_dot alone does not determine x_dot at the type 2 "
                                f"singular pose x={x.tolist()}: give x_dot")
            xd = np.linalg.solve(Amat, rho * qa_dot)
        else:
            xd = _finite("x_dot", x_dot, (3,))
        edot = xd[:2] + xd[2] * np.column_stack([-r[:, 1], r[:, 0]])
        rho_dot = np.sum(e * edot, axis=1) / rho
        th_dot = (e[:, 0] * edot[:, 1] - e[:, 1] * edot[:, 0]) / rho**2
        for name, given, want in (("qa_dot", qa_dot, rho_dot), ("qd_dot", qd_dot, th_dot)):
            if given is not None:
                given = _finite(name, given, (3,))
                if np.max(np.abs(given - want)) > 1e-8 * max(1.0, np.abs(want).max()):
                    raise InputError(f"{name}={given.tolist()} is inconsistent with x_dot="
                                    f"{xd.tolist()} (which gives {want.tolist()})")
        qs = np.array([theta[0], rho[0], phi - theta[0],
                       theta[1] + np.pi - phi, rho[1], theta[2] + np.pi - phi, rho[2]])
        vs = np.array([th_dot[0], rho_dot[0], xd[2] - th_dot[0],
                       th_dot[1] - xd[2], rho_dot[1], th_dot[2] - xd[2], rho_dot[2]])
        return self._pack(qs, vs)

    def joints(self, z):
        """(ρ (3,) m, ρ̇ (3,) m/s): the prismatic coordinates (the encoders)."""
        qs, vs = self._split(z)
        return qs[[1, 4, 6]].copy(), vs[[1, 4, 6]].copy()

    def platform(self, z):
        """(x (3,), ẋ (3,)): pose of B1 (m, m, rad; φ unwrapped) and its rate."""
        qs, vs = self._split(z)
        t1, r1, psi = qs[:3]
        w1, rd1, wpsi = vs[:3]
        pos = self._A[0] + r1 * _u(t1)
        vel = rd1 * _u(t1) + r1 * w1 * _up(t1)
        return np.array([pos[0], pos[1], t1 + psi]), np.array([vel[0], vel[1], w1 + wpsi])

    def passive_joints(self, z):
        """(θ (3,) rad, θ̇ (3,) rad/s): absolute leg angles at the base joints."""
        qs, vs = self._split(z)
        phi, wphi = qs[0] + qs[2], vs[0] + vs[2]
        th = np.array([qs[0], phi + qs[3] - np.pi, phi + qs[5] - np.pi])
        thd = np.array([vs[0], wphi + vs[3], wphi + vs[5]])
        return th, thd

    def loop_drifts(self, z) -> tuple:
        """Distance of the tips of the reversed chains 2 and 3 from A2 and A3, m."""
        q = np.asarray(z, float)[:self.nq]
        pin.forwardKinematics(self.model, self.data, q)
        return tuple(float(np.linalg.norm(self.data.oMi[j].translation[:2] - Ai))
                     for j, Ai in zip(self._tips, self._A[1:]))

    def type2_indicator(self, z) -> float:
        """Normalised det A from the tree's own leg lines: rows (e_i, (r_i × e_i)/L_c) of
        the leg directions e_i and platform arms r_i = R(φ) b_i, divided by the product of
        the row norms (the definition of ThreeRPR.type2_indicator)."""
        qs, _ = self._split(z)
        phi = qs[0] + qs[2]
        rows = []
        for i, (ang, length) in enumerate(((qs[0], qs[1]), (phi + qs[3] - np.pi, qs[4]),
                                           (phi + qs[5] - np.pi, qs[6]))):
            e = length * _u(ang)
            bi = self._b[i]
            r = np.array([np.cos(phi) * bi[0] - np.sin(phi) * bi[1],
                          np.sin(phi) * bi[0] + np.cos(phi) * bi[1]])
            rows.append([e[0], e[1], _cross(r, e) / self._Lc])
        Am = np.array(rows)
        nr = np.prod(np.linalg.norm(Am, axis=1))
        return float(np.linalg.det(Am) / nr) if nr > 0 else 0.0

    # --------------------------------------------------------------- dynamics
    def generalized_force(self, z, tau):
        """Generalised forces of the tree: τ_i − fs_i tanh(ρ̇_i/v_c) − fv_i ρ̇_i on each
        prismatic coordinate, N."""
        tau = _finite("tau", tau, (3,))
        p = self.p
        _, rho_dot = self.joints(z)
        net = tau - np.asarray(p.fs) * coulomb(rho_dot, self.v_c) - np.asarray(p.fv) * rho_dot
        Q = np.zeros(self.nq)
        Q[self._iv[[1, 4, 6]]] = net
        return Q

    def acceleration(self, z, tau):
        """Tree accelerations (nv,) from the constrained dynamics."""
        z = np.asarray(z, float)
        q, v = z[:self.nq], z[self.nq:]
        return pin.constraintDynamics(self.model, self.data, q, v, self.generalized_force(z, tau),
                                      self.cmodels, self.cdatas, self.settings)

    def derivative(self, z, tau) -> np.ndarray:
        return np.concatenate([np.asarray(z, float)[self.nq:], self.acceleration(z, tau)])

    def accelerations(self, z, tau):
        """(ρ̈ (3,) m/s², θ̈ (3,) rad/s², ẍ (3,)) under tau at state z."""
        a = np.asarray(self.acceleration(z, tau))[self._iv]
        qs, vs = self._split(z)
        t1, r1 = qs[0], qs[1]
        w1, rd1 = vs[0], vs[1]
        acc = (a[1] * _u(t1) + (2 * rd1 * w1 + r1 * a[0]) * _up(t1) - r1 * w1**2 * _u(t1))
        phidd = a[0] + a[2]
        xdd = np.array([acc[0], acc[1], phidd])
        thdd = np.array([a[0], phidd + a[3], phidd + a[5]])
        return a[[1, 4, 6]], thdd, xdd

    def joint_acceleration(self, z, tau):
        """(ρ̈, ẍ) under tau at state z (for cross-checks)."""
        rdd, _, xdd = self.accelerations(z, tau)
        return rdd, xdd
