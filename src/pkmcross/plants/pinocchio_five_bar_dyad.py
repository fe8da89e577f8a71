"""Pinocchio plant of the five-bar with a passive dyad: both loops closed by point
constraints (the five-bar loop at A21, the dyad loop at A13)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.plants.pinocchio_five_bar import PinocchioFiveBar

__all__ = ["PinocchioFiveBarDyad"]


class PinocchioFiveBarDyad(PinocchioFiveBar):
    """Closed-chain dynamics of :class:`~pkmcross.model.FiveBarDyad`.

    Tree: the five-bar chain of :class:`PinocchioFiveBar` plus the dyad C → elbow 3 → tip,
    joints q31 (absolute) and q32 (relative); the dyad tip is pinned to A13 (the origin of
    the five-bar's A13 joint). State z = (q11, q12, q13, q22', q31, q32, velocities).
    ``lpjts_indicator`` is det J_d / Π‖column‖ (sign: the dyad elbow the LPJTS reference
    flips).
    Parameters as :class:`PinocchioFiveBar`; ``mechanism`` gives the true dyad too.
    """

    n_d = 2

    @renamed_kwargs(mech="mechanism")
    def __init__(self, mechanism: FiveBarDyad, **kw):
        self.mech = mechanism
        super().__init__(mechanism.five_bar, **kw)

    def describe(self) -> dict:
        d = super().describe()
        d.update(plant="PinocchioFiveBarDyad", C=list(self.mech.C), l31=self.mech.l31,
                 l32=self.mech.l32, m31=self.mech.m31, m32=self.mech.m32)
        return d

    def _extra_chains(self, m, j_ee):
        d = self.mech
        tiny = 1e-12
        C = np.array([d.C[0], d.C[1], 0.0])
        j5 = m.addJoint(0, pin.JointModelRZ(), pin.SE3(np.eye(3), C), "q31")
        m.appendBodyToJoint(j5, pin.Inertia(d.m31, np.array([d.l31 / 2, 0, 0]),
                                            np.diag([tiny, tiny, d.I31])), pin.SE3.Identity())
        j6 = m.addJoint(j5, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([d.l31, 0, 0])), "q32")
        m.appendBodyToJoint(j6, pin.Inertia(d.m32, np.array([d.l32 / 2, 0, 0]),
                                            np.diag([tiny, tiny, d.I32])), pin.SE3.Identity())
        self.j_dyad_tip = j6
        return [(j6, np.array([d.l32, 0, 0]), j_ee, np.zeros(3))]

    def initial_state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None):
        """At x, qa with dyad joints qd (default: the elbow-up branch, sin q32 ≥ 0); q̇d from
        the dyad's own geometry, ẋ = J q̇d, unless given."""
        z5 = super().initial_state(x, qa, x_dot, qa_dot)
        qd = self._dyad_ik(np.asarray(x, float)) if qd is None else np.asarray(qd, float)
        if qd_dot is None:
            if x_dot is None:
                qd_dot = np.zeros(2)
            else:
                d = self.mech
                th = qd[0] + qd[1]
                up = lambda a: np.array([-np.sin(a), np.cos(a)])  # noqa: E731
                J = np.column_stack([d.l31 * up(qd[0]) + d.l32 * up(th), d.l32 * up(th)])
                qd_dot = np.linalg.lstsq(J, np.asarray(x_dot, float), rcond=None)[0]
        return np.concatenate([z5[:4], qd, z5[4:], np.asarray(qd_dot, float)])

    def _dyad_ik(self, x):
        d = self.mech
        v = x - np.asarray(d.C, float)
        r = np.hypot(v[0], v[1])
        q32 = np.arccos(np.clip((r**2 - d.l31**2 - d.l32**2) / (2 * d.l31 * d.l32), -1, 1))
        q31 = np.arctan2(v[1], v[0]) - np.arctan2(d.l32 * np.sin(q32), d.l31 + d.l32 * np.cos(q32))
        return np.array([q31, q32])

    def passive_joints(self, z):
        """(qd, q̇d) of the dyad."""
        return z[4:6].copy(), z[10:12].copy()

    def lpjts_indicator(self, z) -> float:
        """det J_d over J_d's column norms, in closed form from the dyad's joints:
        l31 sin q32 / √(l31² + l32² + 2 l31 l32 cos q32) — the dyad's elbow (its sign flips at
        a contact), the declared robots' definition."""
        l31, l32, q32 = self.mech.l31, self.mech.l32, float(z[5])
        nc = np.sqrt(l31 * l31 + l32 * l32 + 2 * l31 * l32 * np.cos(q32))
        return float(l31 * np.sin(q32) / nc) if nc > 0 else 0.0

    def loop_drifts(self, z) -> tuple:
        q, _ = self._qv(z)
        pin.forwardKinematics(self.model, self.data, q)
        five = np.linalg.norm(self.data.oMi[self.j_last].act(np.array([self.p.l21, 0, 0]))[:2]
                              - self._A21)
        tip = self.data.oMi[self.j_dyad_tip].act(np.array([self.mech.l32, 0, 0]))
        dyad = np.linalg.norm(tip[:2] - self.data.oMi[self.j_ee].translation[:2])
        return float(five), float(dyad)
