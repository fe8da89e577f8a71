"""Estimation of the platform and passive-joint state from encoder data (paper sec. 3.4).

Two ways the paper names:

* :class:`DesiredEstimator` — from the desired trajectory, "as long as the tracking is
  reliable" (as in the paper's experiment): x, ẋ, qd, q̇d are the reference's at time t.
* :class:`DGMEstimator` — from the measured qa through the direct geometric model, the
  branch kept continuous with a prediction from the previous estimate; ẋ from the
  first-order equation (1), extended near a type 2 singularity where A cannot be solved:
  ``[A; ẋ_sᵀ] ẋ = [−B q̇a; ẋ_sᵀ ẋ_prior]`` blended with σ of eq. (39), ẋ_prior being the
  previous estimate. Passive joints likewise: the leg branch nearest the previous qd
  (when the mechanism offers ``passive_nearest``), q̇d from eq. (2) extended near an LPJTS
  singularity with ``[J_d; q̇_dsᵀ] q̇d = [J_x ẋ − J_a q̇a; q̇_dsᵀ q̇d_prior]``. This uses
  only encoder data.

An estimator holds explicit state (the previous estimate), cleared by ``reset()``.
"""

from __future__ import annotations

import numpy as np

from ..mechanisms.base import Mechanism, State, kernel_direction
from .idm import inv_cond, sigma_blend

__all__ = ["DesiredEstimator", "DGMEstimator", "make_estimator"]


class DesiredEstimator:
    """Platform and passive state taken from the reference at time t."""

    name = "desired"

    def __init__(self, model: Mechanism, reference):
        self.model = model
        self.reference = reference

    def reset(self):
        pass

    def estimate(self, t, qa, qa_dot, desired=None) -> State:
        """The desired state at t (``desired`` when the caller already sampled it)."""
        return self.reference.state(t) if desired is None else desired


class DGMEstimator:
    """Platform state from measured joints through the DGM, continuous branch.

    Parameters
    ----------
    model : mechanism with ``dgm(qa, assembly_mode=None, previous=..., clip=True)``.
    reference : used only once, for the starting assembly mode (its x at the first call).
    eps : threshold of the σ blend used for the extended first-order equation.
    """

    name = "dgm"

    def __init__(self, model: Mechanism, reference, eps: float = 0.1):
        self.model = model
        self.reference = reference
        self.eps = float(eps)
        self.reset()

    def reset(self):
        self._x = None
        self._xd = None
        self._t = None
        self._qd = None
        self._qdd = None

    def estimate(self, t, qa, qa_dot, desired=None) -> State:
        m = self.model
        if self._x is None:
            pred = self.reference.cartesian(float(t))[0]
            xd_prior = np.zeros(m.n_dof)
        else:
            pred = self._x + self._xd * (t - self._t)
            xd_prior = self._xd
        x = m.dgm(qa, None, previous=pred, clip=True)
        A, B, _, _, _ = m.first_order(x, qa, m.passive(x, qa))
        ik = inv_cond(np.linalg.svd(A, compute_uv=False))
        sig = sigma_blend(ik, self.eps)
        rhs = -B @ qa_dot
        xd = np.zeros(m.n_dof)
        if sig > 0:
            xd += sig * np.linalg.solve(A, rhs)
        if sig < 1:
            k = kernel_direction(A)
            Ae = np.vstack([A, k])
            xd += (1 - sig) * np.linalg.lstsq(Ae, np.concatenate([rhs, [k @ xd_prior]]),
                                              rcond=None)[0]
        # passive joints: continuous branch, extended first-order equation near LPJTS
        if self._qd is None:
            qd = self.reference.state(float(t)).qd
            qdd_prior = np.zeros(m.n_d)
        else:
            dt = t - self._t
            pred = self._qd + self._qdd * dt
            qd = m.passive_nearest(x, qa, pred) if hasattr(m, "passive_nearest") else m.passive(x, qa)
            qdd_prior = self._qdd
        _, _, Jx, Ja, Jd = m.first_order(x, qa, qd)
        ikd = inv_cond(np.linalg.svd(Jd, compute_uv=False))
        sp = sigma_blend(ikd, self.eps)
        rhs_d = Jx @ xd - Ja @ qa_dot
        qdd = np.zeros(m.n_d)
        if sp > 0:
            qdd += sp * np.linalg.solve(Jd, rhs_d)
        if sp < 1:
            kd = kernel_direction(Jd)
            qdd += (1 - sp) * np.linalg.lstsq(np.vstack([Jd, kd]),
                                              np.concatenate([rhs_d, [kd @ qdd_prior]]),
                                              rcond=None)[0]
        self._x, self._xd, self._t = x, xd, float(t)
        self._qd, self._qdd = qd, qdd
        return m.state(x, qa, x_dot=xd, qa_dot=qa_dot, qd=qd, qd_dot=qdd)


def make_estimator(spec, model, reference):
    """``"desired"``, ``"dgm"`` or an object with ``reset()`` and ``estimate(t, qa, qa_dot)``."""
    if spec == "desired":
        return DesiredEstimator(model, reference)
    if spec == "dgm":
        return DGMEstimator(model, reference)
    if hasattr(spec, "estimate") and hasattr(spec, "reset"):
        return spec
    raise ValueError(f"estimator must be 'desired', 'dgm' or an estimator object, got {spec!r}")
