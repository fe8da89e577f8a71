"""Pinocchio plant built from a robot declaration (issue 22, item 3), valid through type 2
singularities.

From a :class:`~pkmcross.model.declaration.Robot` with ``legs`` and parameter values only —
no hand-written geometry, no generated model term — a Pinocchio ``Model`` (joints in the
plane z = 0, no gravity: the horizontal plane of the paper)::

    world ─ leg i: its LegJoints (RZ revolute | PX prismatic) ─ tip i  ┐ pinned by a point
    world ─ PX x ─ PY y [─ RZ φ] ─ platform ─ on_platform i            ┘ constraint per leg

* every leg is a serial chain from the base, each link carrying the declared bodies its
  LegJoint names, their mass, centre of mass and inertia turned into a Pinocchio
  ``Inertia`` in the link frame (read from the declared :class:`Body` expressions at two
  configurations of the chain: a body that does not move rigidly with its link is refused);
* the platform is a free planar body whose joint coordinates are x itself (x must be
  (x, y) in m or (x, y, φ) in m, m, rad: the position of the platform frame's origin and its
  angle), carrying the declared platform bodies;
* each leg's tip is pinned to its point of the platform by a ``RigidConstraintModel``
  (CONTACT_3D: the planar z row is identically zero and absorbed by the proximal solver,
  as in :mod:`pkmcross.plants.pinocchio_five_bar`); the forward dynamics are Pinocchio's
  ``constraintDynamics`` with proximal regularisation.

Why a free platform and not the platform on leg 1 (as the hand-written plants do): x is then
read from the state as it is, every leg is built the same way whatever the robot, and a
platform with two coordinates needs no joint that is not in the declaration. Every leg is a
loop closure, so ``loop_drifts`` has one entry per leg (the hand-written plants report one
per independent loop).

Massless links (the five-bar's distal links, the 3-RPR's legs) would leave the open tree's
inertia matrix singular (the solve returns NaN). Each leg's last link therefore carries an
*anchor* point mass at its tip, and the same mass is taken off the platform at the point the
tip is pinned to: the two points move together in every constrained motion, so the moved
mass changes no constrained dynamics, yet the tree's inertia matrix is definite. The anchor
is ``anchor_fraction`` of the platform's mass shared between the legs (halved until the
platform keeps at least half of its rotational inertia).

The indicators are read from the declaration's own closures at the state's (x, qa, qd),
differentiated by complex step (exact to rounding): ``type2_indicator`` = det A / Π‖row‖
with A = ∂h/∂x, the angle columns scaled by L_c, the RMS distance of the legs' platform
points from their centroid (1 m if they coincide); ``lpjts_indicator`` = det Jd / Π‖column‖,
Jd = −∂h_a/∂qd (1 when n_d = 0) — DeclaredMechanism's definitions, which the hand-written
plants compute in closed form.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pinocchio as pin

from pkmcross.core.errors import InputError, InputTypeError, NumericalError
from pkmcross.model.declaration import Named, Ops, Robot, evaluate
from pkmcross.model.mechanism import check_finite
from pkmcross.plants.base import Plant, coulomb

__all__ = ["PinocchioDeclared"]

_TINY = 1e-12      # rotational inertia about x and y: irrelevant in the plane, kept PD
_RIGID_TOL = 1e-9  # a body's pose in its link frame, between two configurations (m, rad)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


class _Values:
    """Parameter values by attribute, as a declaration's functions read them (``p.l11``)."""

    def __init__(self, values: dict):
        self.__dict__.update(values)


class PinocchioDeclared(Plant):
    """Closed-chain dynamics of a declared robot, computed by Pinocchio.

    Parameters
    ----------
    declaration : Robot — with ``legs`` (see :class:`~pkmcross.model.declaration.Leg`).
    params : dict | None — parameter name → value (SI); the declaration's defaults for the
        rest.
    dt : RK4 step, s (default 1e-4).
    coulomb_velocity : v_c of the regularised Coulomb friction tanh(q̇/v_c), in the actuated
        joints' units per second (default 0.01; 0 = exact sign).
    mu : proximal regularisation of the constraint solve; iterations : its iterations.
    baumgarte : (Kp, Kd) loop-closure stabilisation gains (default none).
    anchor_fraction : in (0, 1), the share of the platform's mass moved to the legs' tips
        (see the module docstring).

    State
    -----
    z = (q, v): Pinocchio's coordinates in the order of the legs' joints, then x.

    Raises
    ------
    InputTypeError if ``declaration`` is not a Robot; InputError naming the value for a
    declaration without legs or whose x is not a planar pose, an unknown or non-finite
    parameter, a body not carried rigidly by its link, a massless platform, bad settings.
    """

    def __init__(self, declaration: Robot, params: dict | None = None, dt: float = 1e-4,
                 coulomb_velocity: float = 0.01, mu: float = 1e-9, iterations: int = 3,
                 baumgarte=(0.0, 0.0), anchor_fraction: float = 0.1):
        if not isinstance(declaration, Robot):
            raise InputTypeError(f"declaration must be a Robot, got {type(declaration).__name__}")
        r = declaration
        if not r.legs:
            raise InputError(f"robot {r.name!r} ({r.source}) declares no legs; PinocchioDeclared "
                             "needs Robot.legs (each leg as a serial chain of LegJoints)")
        units = tuple(c.unit for c in r.x)
        if units not in (("m", "m"), ("m", "m", "rad")):
            raise InputError(f"robot {r.name!r} ({r.source}) has platform coordinates "
                             f"{r.x_names} in {units}; PinocchioDeclared expects (x, y) in m or "
                             "(x, y, φ) in (m, m, rad): the platform frame's origin and angle")
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be > 0 s, got {dt!r}")
        if not (np.isfinite(coulomb_velocity) and coulomb_velocity >= 0):
            raise InputError(f"coulomb_velocity must be >= 0, got {coulomb_velocity!r}")
        if not (np.isfinite(mu) and mu > 0):
            raise InputError(f"mu must be > 0, got {mu!r}")
        if int(iterations) != iterations or iterations < 1:
            raise InputError(f"iterations must be an integer >= 1, got {iterations!r}")
        if not (np.isfinite(anchor_fraction) and 0 < anchor_fraction < 1):
            raise InputError(f"anchor_fraction must be in (0, 1), got {anchor_fraction!r}")
        self.robot = r
        self.values = self._bind(params)
        self.dt = float(dt)
        self.v_c = float(coulomb_velocity)
        self.mu, self.iterations = float(mu), int(iterations)
        self.baumgarte = tuple(float(v) for v in check_finite("baumgarte", baumgarte, (2,)))
        self.anchor_fraction = float(anchor_fraction)
        self.n_dof, self.n_d = r.n_dof, r.n_d
        self._P = _Values(self.values)
        self._ops = Ops(math.sin, math.cos, math.sqrt)
        self._ops_c = Ops(cmath.sin, cmath.cos, cmath.sqrt)
        self._build()

    # --------------------------------------------------------------- parameters
    def _bind(self, params):
        r = self.robot
        if params is None:
            params = {}
        if not isinstance(params, dict):
            raise InputTypeError(f"params must be a dict of parameter values, got "
                                 f"{type(params).__name__}")
        return r.values(params)

    def _point(self, spec):
        for e in spec:
            if isinstance(e, str) and e not in self.values:
                r = self.robot
                raise r.refuse(f"legs use parameter {e!r}, which is not declared; expected one "
                               f"of {r.parameter_names}")
        return np.array([self.values[e] if isinstance(e, str) else float(e) for e in spec]
                        + [0.0])

    def describe(self) -> dict:
        r = self.robot
        return {"plant": "PinocchioDeclared", "declaration": r.name, "source": r.source,
                "dt": self.dt, "coulomb_velocity": self.v_c, "params": dict(self.values),
                "legs": [leg.name for leg in r.legs], "anchor_mass": self.anchor_mass,
                "mu": self.mu, "iterations": self.iterations, "baumgarte": list(self.baumgarte)}

    # --------------------------------------------------------------- model building
    def _build(self):
        r = self.robot
        m = pin.Model()
        m.gravity = pin.Motion.Zero()            # the horizontal plane
        self._legs = []                          # per leg: joint ids, tip and platform points
        carried = {}                             # body name → joint id
        for leg in r.legs:
            parent, jids = 0, []
            for lj in leg.joints:
                jm = pin.JointModelRZ() if lj.type == "revolute" else pin.JointModelPX()
                jid = m.addJoint(parent, jm, pin.SE3(np.eye(3), self._point(lj.at)), lj.name)
                m.appendBodyToJoint(jid, pin.Inertia.Zero(), pin.SE3.Identity())
                for b in lj.bodies:
                    carried[b] = jid
                jids.append(jid)
                parent = jid
            self._legs.append({"name": leg.name, "joints": jids, "tip": self._point(leg.tip),
                               "on": self._point(leg.on_platform)})
        parent = 0
        self._jx = []
        for name, jm in zip(r.x_names, (pin.JointModelPX(), pin.JointModelPY(),
                                        pin.JointModelRZ())):
            parent = m.addJoint(parent, jm, pin.SE3.Identity(), f"platform.{name}")
            m.appendBodyToJoint(parent, pin.Inertia.Zero(), pin.SE3.Identity())
            self._jx.append(parent)
        self.j_platform = parent
        for leg in self._legs:
            leg["f_tip"] = m.addFrame(pin.Frame(f"{leg['name']}.tip", leg["joints"][-1],
                                                pin.SE3(np.eye(3), leg["tip"]),
                                                pin.FrameType.OP_FRAME))
            leg["f_on"] = m.addFrame(pin.Frame(f"{leg['name']}.on_platform", parent,
                                               pin.SE3(np.eye(3), leg["on"]),
                                               pin.FrameType.OP_FRAME))
        self.model, self.nq = m, m.nq
        self.data = m.createData()
        idx = {m.names[j]: m.joints[j].idx_q for j in range(1, m.njoints)}
        self._iqa = np.array([idx[n] for n in r.qa_names])
        self._iqd = np.array([idx[n] for n in r.qd_names], dtype=int)
        self._ix = np.array([idx[f"platform.{n}"] for n in r.x_names])
        self._leg_iq = [np.array([m.joints[j].idx_q for j in leg["joints"]]) for leg in self._legs]
        self._revolute = np.array([m.joints[j].shortname() == "JointModelRZ"
                                   for j in range(1, m.njoints)])
        self._set_inertias(carried)
        self.cmodels = pin.StdVec_RigidConstraintModel()
        self.cdatas = pin.StdVec_RigidConstraintData()
        for leg in self._legs:
            cm = pin.RigidConstraintModel(pin.ContactType.CONTACT_3D, m, leg["joints"][-1],
                                          pin.SE3(np.eye(3), leg["tip"]), self.j_platform,
                                          pin.SE3(np.eye(3), leg["on"]), pin.ReferenceFrame.LOCAL)
            cm.setBaumgarteCorrectorParameters(pin.BaumgarteCorrectorParameters(*self.baumgarte))
            self.cmodels.append(cm)
            self.cdatas.append(cm.createData())
        self.data = m.createData()
        pin.initConstraintDynamics(m, self.data, self.cmodels, self.cdatas)
        self.settings = pin.ProximalSettings(1e-14, self.mu, self.iterations)
        on = np.array([leg["on"][:2] for leg in self._legs])
        lc = float(np.sqrt(np.mean(np.sum((on - on.mean(axis=0)) ** 2, axis=1))))
        self.L_c = lc if lc > 0 else 1.0
        self._xw = np.array([1.0 if c.unit == "m" else self.L_c for c in r.x])
        fr = {f.joint: f for f in r.friction}
        def get(f, term):
            name = None if f is None else getattr(f, term)
            return self.values[name] if name else 0.0
        self._fs, self._fv, self._foff = (np.array([get(fr.get(n), t) for n in r.qa_names])
                                          for t in ("coulomb", "viscous", "offset"))

    def _coordinates(self, q):
        """(x, qa, qd) of Pinocchio's coordinates q."""
        return q[self._ix], q[self._iqa], q[self._iqd]

    def _local_bodies(self, q, carried):
        """Each declared body as (joint id, mass, local centre of mass, local angle,
        inertia) at the tree configuration q."""
        r = self.robot
        pin.forwardKinematics(self.model, self.data, q)
        x, qa, qd = self._coordinates(q)
        _, _, bodies = evaluate(r, self._ops, self.values, list(x), list(qa), list(qd))
        out = {}
        for b in bodies:
            if b.part == "platform":
                jid = self.j_platform
            elif b.name in carried:
                jid = carried[b.name]
            else:
                raise InputError(f"robot {r.name!r} ({r.source}): body {b.name!r} of the tree "
                                 "is carried by no LegJoint; expected its name in the bodies "
                                 "of the joint whose link carries it")
            oMi = self.data.oMi[jid]
            R, o = oMi.rotation[:2, :2], oMi.translation[:2]
            com = R.T @ (np.array([float(b.com[0]), float(b.com[1])]) - o)
            ang = float(b.angle) - math.atan2(R[1, 0], R[0, 0])
            mass, izz = float(b.mass), float(b.inertia)
            if not (mass >= 0 and izz >= 0):
                raise InputError(f"robot {r.name!r}: body {b.name!r} has mass {mass} kg and "
                                 f"inertia {izz} kg·m²; expected both >= 0")
            out[b.name] = (jid, mass, com, ang, izz)
        unknown = sorted(set(carried) - set(out))
        if unknown:
            raise InputError(f"robot {r.name!r} ({r.source}): legs carry bodies {unknown} that "
                             f"bodies() does not return; expected some of {sorted(out)}")
        return out

    def _set_inertias(self, carried):
        r, m = self.robot, self.model
        rng = np.random.default_rng(0)
        configs = []
        for _ in range(2):
            q = np.where(self._revolute, rng.uniform(-np.pi, np.pi, self.nq),
                         rng.uniform(0.1, 1.0, self.nq))
            configs.append(self._local_bodies(q, carried))
        first, second = configs
        for name, (jid, mass, com, ang, izz) in first.items():
            _, mass2, com2, ang2, izz2 = second[name]
            bad = (np.abs(com - com2).max() > _RIGID_TOL * (1 + np.abs(com).max())
                   or abs(_wrap(ang - ang2)) > _RIGID_TOL or mass != mass2 or izz != izz2)
            if bad:
                raise InputError(
                    f"robot {r.name!r} ({r.source}): body {name!r} does not move rigidly with the "
                    f"link of joint {m.names[jid]!r} (in that link's frame its centre of mass "
                    f"moves from {com.tolist()} to {com2.tolist()} m, its angle from {ang:.6g} "
                    f"to {ang2:.6g} rad between two configurations); expected it carried by "
                    "that link")
        inertia = {j: pin.Inertia(0.0, np.zeros(3), np.diag([_TINY, _TINY, 0.0]))
                   for j in range(1, m.njoints)}
        for jid, mass, com, _, izz in first.values():
            if jid != self.j_platform:
                inertia[jid] += pin.Inertia(mass, np.array([com[0], com[1], 0.0]),
                                            np.diag([_TINY, _TINY, izz]))
        # the platform: its bodies less one anchor mass at each leg's point
        plat = [(mass, com, izz) for jid, mass, com, _, izz in first.values()
                if jid == self.j_platform]
        M = sum(p[0] for p in plat)
        if not M > 0:
            raise InputError(f"robot {r.name!r} ({r.source}): the platform's bodies have no mass "
                             f"({M} kg); PinocchioDeclared needs a platform with mass (the legs' "
                             "anchor masses are taken from it)")
        S = sum(p[0] * p[1] for p in plat)
        J = sum(p[2] + p[0] * p[1] @ p[1] for p in plat)      # about the frame's origin
        I0 = J - S @ S / M
        ons = [leg["on"][:2] for leg in self._legs]

        def without(ma):
            Mn = M - ma * len(ons)
            Sn = S - ma * sum(ons)
            Jn = J - ma * sum(o @ o for o in ons)
            return Mn, Sn / Mn, Jn - Sn @ Sn / Mn

        ma = self.anchor_fraction * M / len(ons)
        for _ in range(60):
            Mn, cn, In = without(ma)
            if self.n_dof == 2 or In >= 0.5 * I0:
                break
            ma /= 2
        self.anchor_mass = float(ma)
        inertia[self.j_platform] += pin.Inertia(Mn, np.array([cn[0], cn[1], 0.0]),
                                                np.diag([_TINY, _TINY, max(In, 0.0)]))
        for leg in self._legs:
            inertia[leg["joints"][-1]] += pin.Inertia(ma, leg["tip"], np.zeros((3, 3)))
        for j, I in inertia.items():
            m.inertias[j] = I

    # --------------------------------------------------------------- kinematics
    def _points(self, q, jacobians=False):
        """Tip and platform point of each leg (2,) each, and with ``jacobians`` their
        planar velocity Jacobians (2, nv)."""
        m, d = self.model, self.data
        if jacobians:
            pin.computeJointJacobians(m, d, q)
        else:
            pin.forwardKinematics(m, d, q)
        pin.updateFramePlacements(m, d)
        out = []
        for leg in self._legs:
            pts = [d.oMf[leg[f]].translation[:2].copy() for f in ("f_tip", "f_on")]
            if jacobians:
                pts += [pin.getFrameJacobian(m, d, leg[f], pin.LOCAL_WORLD_ALIGNED)[:2].copy()
                        for f in ("f_tip", "f_on")]
            out.append(pts)
        return out

    def _solve_leg(self, i, q, unknown, given):
        """Pinocchio coordinates of leg i's ``unknown`` joints (positions in q) that put its
        tip on its platform point: every solution found by Gauss–Newton from a grid of
        starts, as q vectors."""
        leg = self._legs[i]
        found = []
        if len(unknown) == 0:
            tip, on = self._points(q)[i][:2]
            miss = float(np.linalg.norm(tip - on))
            if miss > 1e-8:
                raise InputError(f"{given} do not close leg {leg['name']!r}: its tip misses the "
                                 f"platform point by {miss:.3g} m")
            return [q]
        if len(unknown) > 2:
            raise InputError(f"leg {leg['name']!r} has {len(unknown)} joints not fixed by "
                             f"{given}; expected at most 2 (give qd)")
        starts = []
        for k in unknown:
            if self._revolute[k]:
                starts.append(np.array([-2.4, -0.8, 0.8, 2.4]))
            else:
                base = self._points(q)[i][1]
                starts.append(np.array([0.5, 1.0, 2.0]) * max(np.linalg.norm(base), 0.1))
        grid = np.stack(np.meshgrid(*starts, indexing="ij"), -1).reshape(-1, len(unknown))
        for s0 in grid:
            qq = q.copy()
            qq[unknown] = s0
            for _ in range(60):
                tip, on, Jt, Jo = self._points(qq, jacobians=True)[i]
                res = tip - on
                if np.linalg.norm(res) < 1e-14:
                    break
                step = np.linalg.lstsq((Jt - Jo)[:, unknown], -res, rcond=None)[0]
                qq[unknown] += np.clip(step, -0.5, 0.5)
            tip, on = self._points(qq)[i][:2]
            if np.linalg.norm(tip - on) < 1e-12:
                rev = [k for k in unknown if self._revolute[k]]
                qq[rev] = _wrap(qq[rev])
                if not any(np.abs(qq[unknown] - f[unknown]).max() < 1e-7 for f in found):
                    found.append(qq)
        if not found:
            raise InputError(f"{given} do not close leg {leg['name']!r}: no value of its "
                             "other joints puts its tip on its platform point")
        return found

    def initial_state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None) -> np.ndarray:
        """State at platform x with actuated joints qa (the declaration's units).

        The legs' other joints are solved so that every tip is on its platform point; where
        a leg has several solutions and ``qd`` does not pick one, the one whose relative
        revolute joints (after the leg's first) have the largest sum of sines (elbow up).
        ``qa`` and ``qd`` must close the loops at x (1e-8 m). At rest unless velocities
        are given; the ones not given are solved from the velocity closures (refused when
        they do not determine them, e.g. ``qa_dot`` alone at a type 2 singularity, or when
        the given ones contradict each other).
        """
        r = self.robot
        x = check_finite("x", x, (r.n_dof,))
        qa = check_finite("qa", qa, (r.n_dof,))
        q = np.zeros(self.nq)
        known = np.zeros(self.nq, bool)
        q[self._ix], q[self._iqa] = x, qa
        known[self._ix] = known[self._iqa] = True
        given = f"x={x.tolist()}, qa={qa.tolist()}"
        if qd is not None and r.n_d:
            qd = check_finite("qd", qd, (r.n_d,))
            q[self._iqd] = qd
            known[self._iqd] = True
            given += f", qd={qd.tolist()}"
        for i, iq in enumerate(self._leg_iq):
            unknown = np.array([k for k in iq if not known[k]], dtype=int)
            sols = self._solve_leg(i, q, unknown, given)
            later = [k for k in unknown if self._revolute[k] and k != iq[0]]
            best = max(sols, key=lambda s: float(np.sum(np.sin(s[later]))))
            q[unknown] = best[unknown]
        v = np.zeros(self.nq)
        if x_dot is None and qa_dot is None:
            if qd_dot is not None:
                raise InputError("qd_dot given without x_dot or qa_dot: give the platform or "
                                 "joint velocities")
            return np.concatenate([q, v])
        vk = np.zeros(self.nq, bool)
        for name, val, idx, n in (("x_dot", x_dot, self._ix, r.n_dof),
                                  ("qa_dot", qa_dot, self._iqa, r.n_dof),
                                  ("qd_dot", qd_dot, self._iqd, r.n_d)):
            if val is not None and n:
                v[idx] = check_finite(name, val, (n,))
                vk[idx] = True
        C = np.vstack([Jt - Jo for _, _, Jt, Jo in self._points(q, jacobians=True)])
        u = np.flatnonzero(~vk)
        rhs = -C[:, vk] @ v[vk]
        if u.size:
            Cu = C[:, u]
            sv = np.linalg.svd(Cu, compute_uv=False)
            if sv.size < u.size or sv[-1] <= 1e-10 * max(sv[0], 1e-300):
                raise InputError(f"the given velocities do not determine the others at {given} "
                                 "(a singular configuration): give x_dot and qa_dot")
            v[u] = np.linalg.lstsq(Cu, rhs, rcond=None)[0]
        res = float(np.abs(C @ v).max())
        if res > 1e-8 * max(1.0, float(np.abs(rhs).max())):
            raise InputError(f"the given velocities contradict each other at {given}: the loop "
                             f"closures' velocity residual is {res:.3g}")
        return np.concatenate([q, v])

    def _split(self, z):
        z = np.asarray(z, float)
        if z.shape != (2 * self.nq,):
            raise InputError(f"z must have shape ({2 * self.nq},), got {z.shape}")
        return z[:self.nq], z[self.nq:]

    def joints(self, z):
        q, v = self._split(z)
        return q[self._iqa].copy(), v[self._iqa].copy()

    def platform(self, z):
        q, v = self._split(z)
        return q[self._ix].copy(), v[self._ix].copy()

    def passive_joints(self, z):
        """(qd, q̇d) of the declaration's passive joints, or None when it has none."""
        if not self.n_d:
            return None
        q, v = self._split(z)
        return q[self._iqd].copy(), v[self._iqd].copy()

    def loop_drifts(self, z) -> tuple:
        """Distance of each leg's tip from its platform point, m (one entry per leg)."""
        q, _ = self._split(z)
        return tuple(float(np.linalg.norm(tip - on)) for tip, on in self._points(q))

    # --------------------------------------------------------------- indicators
    def _jacobian(self, which, x, qa, qd):
        """∂h/∂x (which = "h") or ∂h_a/∂qd ("h_a") of the declared closures, by complex
        step (exact to rounding; the declaration's functions are analytic)."""
        r, h = self.robot, 1e-30
        n = len(x) if which == "h" else len(qd)
        out = np.zeros((r.n_dof if which == "h" else r.n_d, n))
        for j in range(n):
            xc, qdc = np.asarray(x, complex), np.asarray(qd, complex)
            if which == "h":
                xc[j] += 1j * h
            else:
                qdc[j] += 1j * h
            X = Named(r, "x", r.x_names, list(xc))
            QA = Named(r, "qa", r.qa_names, [complex(v) for v in qa])
            QD = Named(r, "qd", r.qd_names, list(qdc))
            val = (r.h(self._ops_c, self._P, X, QA) if which == "h"
                   else r.h_a(self._ops_c, self._P, X, QA, QD))
            out[:, j] = [complex(e).imag / h for e in val]
        return out

    def type2_indicator(self, z) -> float:
        """det A / Π‖row‖ of A = ∂h/∂x at the state (angle columns scaled by L_c)."""
        q, _ = self._split(z)
        x, qa, qd = self._coordinates(q)
        A = self._jacobian("h", x, qa, qd) / self._xw
        nr = np.prod(np.linalg.norm(A, axis=1))
        return float(np.linalg.det(A) / nr) if nr > 0 else 0.0

    def lpjts_indicator(self, z) -> float:
        """det Jd / Π‖column‖ of Jd = −∂h_a/∂qd at the state; 1 when n_d = 0 (columns: a
        row can vanish with det Jd, see DeclaredMechanism.lpjts_indicator)."""
        if not self.n_d:
            return 1.0
        q, _ = self._split(z)
        x, qa, qd = self._coordinates(q)
        Jd = -self._jacobian("h_a", x, qa, qd)
        nc = np.prod(np.linalg.norm(Jd, axis=0))
        return float(np.linalg.det(Jd) / nc) if nc > 0 else 0.0

    # --------------------------------------------------------------- dynamics
    def generalized_force(self, z, tau):
        """τ − (fs S(q̇a) + fv q̇a + f_off) on the actuated coordinates (eq. 58), S = tanh(q̇/v_c)
        (sign if v_c = 0); zero on the others."""
        tau = check_finite("tau", tau, (self.n_dof,))
        _, v = self._split(z)
        w = v[self._iqa]
        Q = np.zeros(self.nq)
        Q[self._iqa] = tau - (self._fs * coulomb(w, self.v_c) + self._fv * w + self._foff)
        return Q

    def acceleration(self, z, tau):
        """Tree accelerations (nv,) from Pinocchio's constrained dynamics."""
        q, v = self._split(z)
        a = pin.constraintDynamics(self.model, self.data, q, v, self.generalized_force(z, tau),
                                   self.cmodels, self.cdatas, self.settings)
        if not np.all(np.isfinite(a)):
            raise NumericalError(f"robot {self.robot.name!r}: Pinocchio's constrained dynamics "
                                 f"returned {a.tolist()} at q={q.tolist()}")
        return a

    def derivative(self, z, tau) -> np.ndarray:
        _, v = self._split(z)
        return np.concatenate([v, self.acceleration(z, tau)])

    def accelerations(self, z, tau):
        """(q̈a, q̈d, ẍ) under tau at state z."""
        a = self.acceleration(z, tau)
        return a[self._iqa], a[self._iqd], a[self._ix]

    def joint_acceleration(self, z, tau):
        """(q̈a, ẍ) under tau at state z (for cross-checks)."""
        a = self.acceleration(z, tau)
        return a[self._iqa], a[self._ix]
