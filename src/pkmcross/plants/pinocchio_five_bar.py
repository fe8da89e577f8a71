"""Five-bar physics plant built with Pinocchio (PyPI ``pin``), valid through type 2
singularities.

The kinematic tree is one serial chain A11 → elbow 1 → A13 → elbow 2 → A21 (four revolute
joints about z, at A11, elbow 1, A13 and elbow 2), closed by a point constraint (CONTACT_3D) between the tip of the last
body and the base point A21, solved by ``constraintDynamics`` with proximal
regularisation. Two separate RR legs with massless distal links would make the joint-space
inertia singular; the single chain keeps the constrained problem well posed even where
the distal links align (DESIGN.md). The planar z row of the point constraint is redundant
and absorbed by the proximal solver.

Coordinates: q = (q11, q12, q13, q22') — q11 absolute, the others relative; the
second actuated angle is q21 = Σq − π (the last body points from elbow 2 to A21). The
motor torque τ21 acts between the base and that body, so its generalised force is τ21 on
every joint (virtual work).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from pkmcross.core.errors import InputError
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.plants.base import Plant

__all__ = ["PinocchioFiveBar"]


class PinocchioFiveBar(Plant):
    """Closed-chain five-bar dynamics from *true* physical parameters.

    Parameters
    ----------
    params : FiveBar — geometry and true dynamics: proximal inertias zz11, zz21 about the
        base axes, end-effector mass m3, distal masses m12, m22 (centre of mass c12, c22 from
        the elbow, inertia I12, I22), Coulomb fs, offset foff, viscous fv friction.
    dt : RK4 step, s (default 1e-4).
    coulomb_velocity : v_c of the regularised Coulomb friction tanh(q̇/v_c), rad/s
        (default 0.01; 0 = exact sign).
    mu : proximal regularisation of the constraint solve; iterations : its iterations.
    baumgarte : (Kp, Kd) loop-closure stabilisation gains (default none).
    anchor_mass : kg, a point mass at the constrained point A21 of the last body: it never
        moves under the constraint, so it changes no constrained motion, and it keeps the
        tree's inertia matrix definite when distal link 2 is massless.
    """

    def __init__(self, params: FiveBar, dt: float = 1e-4, coulomb_velocity: float = 0.01,
                 mu: float = 1e-9, iterations: int = 3, baumgarte=(0.0, 0.0),
                 anchor_mass: float = 0.1):
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be > 0 s, got {dt!r}")
        if not (np.isfinite(coulomb_velocity) and coulomb_velocity >= 0):
            raise InputError(f"coulomb_velocity must be >= 0 rad/s, got {coulomb_velocity!r}")
        self.p = params
        self.dt = float(dt)
        self.v_c = float(coulomb_velocity)
        self.mu, self.iterations = float(mu), int(iterations)
        self.baumgarte = tuple(float(v) for v in baumgarte)
        self.anchor_mass = float(anchor_mass)
        self._fric = (tuple(map(float, params.fs)), tuple(map(float, params.foff)),
                      tuple(map(float, params.fv)), self.v_c)
        self._build()
        self._Q = np.zeros(self.nq)

    def describe(self) -> dict:
        p = self.p
        return {"plant": "PinocchioFiveBar", "dt": self.dt, "coulomb_velocity": self.v_c,
                "zz11": p.zz11, "zz21": p.zz21, "m3": p.m3, "m12": p.m12, "m22": p.m22,
                "fs": list(p.fs), "foff": list(p.foff), "fv": list(p.fv)}

    # --------------------------------------------------------------- model building
    def _build(self):
        p = self.p
        m = pin.Model()
        tiny = 1e-12  # rotational inertia about x/y: irrelevant in the plane, kept PD

        def rot_inertia(zz):
            return pin.Inertia(0.0, np.zeros(3), np.diag([tiny, tiny, zz]))

        def link_inertia(mass, com, izz):
            return pin.Inertia(mass, np.array([com, 0.0, 0.0]), np.diag([tiny, tiny, izz]))

        A11 = np.array([p.A11[0], p.A11[1], 0.0])
        A21 = np.array([p.A21[0], p.A21[1], 0.0])
        RZ = pin.JointModelRZ
        j1 = m.addJoint(0, RZ(), pin.SE3(np.eye(3), A11), "q11")
        m.appendBodyToJoint(j1, rot_inertia(p.zz11), pin.SE3.Identity())
        j2 = m.addJoint(j1, RZ(), pin.SE3(np.eye(3), np.array([p.l11, 0, 0])), "q12")
        I2 = link_inertia(p.m12, p.c12, p.I12) + pin.Inertia(p.m3, np.array([p.l12, 0, 0]),
                                                            np.zeros((3, 3)))
        m.appendBodyToJoint(j2, I2, pin.SE3.Identity())
        j3 = m.addJoint(j2, RZ(), pin.SE3(np.eye(3), np.array([p.l12, 0, 0])), "q13")
        # distal link 2 runs from A13 to elbow 2; its centre is c22 from the elbow
        m.appendBodyToJoint(j3, link_inertia(p.m22, p.l22 - p.c22, p.I22), pin.SE3.Identity())
        j4 = m.addJoint(j3, RZ(), pin.SE3(np.eye(3), np.array([p.l22, 0, 0])), "q22")
        # The last body also carries a point mass at its tip, which the constraint pins to
        # A21: it adds no kinetic energy to any constrained motion, but makes the tree's
        # inertia matrix positive definite when distal link 2 is massless (otherwise the
        # chain has a zero-energy mode and the solve returns NaN).
        anchor = pin.Inertia(self.anchor_mass, np.array([p.l21, 0.0, 0.0]), np.zeros((3, 3)))
        m.appendBodyToJoint(j4, rot_inertia(p.zz21) + anchor, pin.SE3.Identity())
        self.j_ee, self.j_last = j3, j4
        # point constraints (joint1, placement1, joint2, placement2); built once the tree is complete
        specs = [(j4, np.array([p.l21, 0, 0]), 0, A21)] + self._extra_chains(m, j3)
        cms = [pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, m, ja, pin.SE3(np.eye(3), pa),
                                        jb, pin.SE3(np.eye(3), pb), pin.ReferenceFrame.LOCAL)
               for ja, pa, jb, pb in specs]
        self.model = m
        self.data = m.createData()
        self.cmodels = pin.StdVec_RigidConstraintModel()
        self.cdatas = pin.StdVec_RigidConstraintData()
        for c in cms:
            c.setBaumgarteCorrectorParameters(pin.BaumgarteCorrectorParameters(*self.baumgarte))
            self.cmodels.append(c)
            self.cdatas.append(c.createData())
        pin.initConstraintDynamics(m, self.data, self.cmodels, self.cdatas)
        self.nq = m.nq
        self.settings = pin.ProximalSettings(1e-14, self.mu, self.iterations)
        self._A11, self._A21 = A11[:2], A21[:2]

    def _extra_chains(self, model, j_ee):
        """Hook for subclasses: add bodies to ``model`` and return their point constraints
        as (joint1, point1 in joint1, joint2, point2 in joint2) tuples."""
        return []

    # --------------------------------------------------------------- state helpers
    def initial_state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None) -> np.ndarray:
        """State (q, v) at platform x with joints qa; at rest unless velocities given
        (both, consistent with eq. (1))."""
        p = self.p
        x = np.asarray(x, float)
        qa = np.asarray(qa, float)
        E1 = self._A11 + p.l11 * np.array([np.cos(qa[0]), np.sin(qa[0])])
        E2 = self._A21 + p.l21 * np.array([np.cos(qa[1]), np.sin(qa[1])])
        th1 = np.arctan2(*(x - E1)[::-1])
        ph3 = np.arctan2(*(E2 - x)[::-1])
        ph4 = qa[1] + np.pi
        # unwrapped on purpose: the angles telescope, Σq = q21 + π exactly
        q = np.array([qa[0], th1 - qa[0], ph3 - th1, ph4 - ph3])
        v = np.zeros(4)
        if (x_dot is None) != (qa_dot is None):
            raise InputError("initial_state needs both x_dot and qa_dot (consistent with "
                            f"eq. (1)) or neither; got x_dot={x_dot!r}, qa_dot={qa_dot!r}")
        if x_dot is not None:
            x_dot, qa_dot = np.asarray(x_dot, float), np.asarray(qa_dot, float)
            # absolute angular rates of each body from the link geometry
            u1p = p.l11 * np.array([-np.sin(qa[0]), np.cos(qa[0])]) * qa_dot[0]
            u2p = p.l21 * np.array([-np.sin(qa[1]), np.cos(qa[1])]) * qa_dot[1]
            r1, r2 = x - E1, E2 - x
            def cross(a, b):
                return a[0] * b[1] - a[1] * b[0]
            w1 = cross(r1, x_dot - u1p) / (r1 @ r1)
            w3 = cross(r2, u2p - x_dot) / (r2 @ r2)
            v = np.array([qa_dot[0], w1 - qa_dot[0], w3 - w1, qa_dot[1] - w3])
        return np.concatenate([q, v])

    def _qv(self, z):
        n = self.nq
        return z[:n], z[n:]

    def joints(self, z):
        n = self.nq
        return (np.array([z[0], z[0] + z[1] + z[2] + z[3] - np.pi]),
                np.array([z[n], z[n] + z[n + 1] + z[n + 2] + z[n + 3]]))

    def platform(self, z):
        p = self.p
        q, v = self._qv(z)
        a1, a2 = q[0], q[0] + q[1]
        x = self._A11 + p.l11 * np.array([np.cos(a1), np.sin(a1)]) + p.l12 * np.array(
            [np.cos(a2), np.sin(a2)])
        xd = (p.l11 * np.array([-np.sin(a1), np.cos(a1)]) * v[0]
              + p.l12 * np.array([-np.sin(a2), np.cos(a2)]) * (v[0] + v[1]))
        return x, xd

    def loop_drifts(self, z) -> tuple:
        """Violation of each loop closure, m (here the five-bar loop only)."""
        q, _ = self._qv(z)
        pin.forwardKinematics(self.model, self.data, q)
        tip = self.data.oMi[self.j_last].act(np.array([self.p.l21, 0.0, 0.0]))
        return (float(np.linalg.norm(tip[:2] - self._A21)),)

    def type2_indicator(self, z) -> float:
        q, _ = self._qv(z)
        a2 = q[0] + q[1]                     # distal 1 direction (elbow 1 → A13)
        a3 = a2 + q[2]                       # body 3 direction (A13 → elbow 2)
        r1 = np.array([np.cos(a2), np.sin(a2)])
        r2 = -np.array([np.cos(a3), np.sin(a3)])   # distal 2 from elbow 2 to A13
        return float(r1[0] * r2[1] - r1[1] * r2[0])

    # --------------------------------------------------------------- dynamics
    def generalized_force(self, z, tau):
        """Actuator torques minus friction as generalised forces of the tree (virtual
        work: τ11 on q11, τ21 on every joint of the chain). Scalar arithmetic: this runs
        four times per RK4 step."""
        n = self.nq
        w1 = float(z[n])
        w2 = w1 + float(z[n + 1]) + float(z[n + 2]) + float(z[n + 3])
        fs, foff, fv, vc = self._fric
        if vc > 0:
            s1, s2 = math.tanh(w1 / vc), math.tanh(w2 / vc)
        else:
            s1, s2 = float(np.sign(w1)), float(np.sign(w2))
        net1 = float(tau[0]) - (fs[0] * s1 + foff[0] + fv[0] * w1)
        net2 = float(tau[1]) - (fs[1] * s2 + foff[1] + fv[1] * w2)
        Q = self._Q
        Q[:4] = net2
        Q[0] += net1
        return Q.copy()

    def acceleration(self, z, tau):
        """Generalised accelerations of Pinocchio's tree (``constraintDynamics``) at state ``z``
        under torques ``tau`` (2,) N·m."""
        q, v = self._qv(z)
        return pin.constraintDynamics(self.model, self.data, q, v, self.generalized_force(z, tau),
                                      self.cmodels, self.cdatas, self.settings)

    def derivative(self, z, tau) -> np.ndarray:
        _, v = self._qv(z)
        return np.concatenate([v, self.acceleration(z, tau)])

    def joint_acceleration(self, z, tau):
        """(q̈a, ẍ) under tau at state z (for cross-checks)."""
        a = self.acceleration(z, tau)
        p = self.p
        q, v = self._qv(z)
        a1, a2 = q[0], q[0] + q[1]
        w1, w2 = v[0], v[0] + v[1]
        al1, al2 = a[0], a[0] + a[1]
        u = lambda t: np.array([np.cos(t), np.sin(t)])  # noqa: E731
        up = lambda t: np.array([-np.sin(t), np.cos(t)])  # noqa: E731
        xdd = p.l11 * (up(a1) * al1 - u(a1) * w1**2) + p.l12 * (up(a2) * al2 - u(a2) * w2**2)
        return np.array([a[0], np.sum(a[:4])]), xdd
