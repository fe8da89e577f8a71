"""Estimation of the platform and passive-joint state from encoder data (paper sec. 3.4).

Two ways the paper names:

* :class:`DesiredEstimator` — from the desired trajectory, "as long as the tracking is
  reliable" (as in the paper's experiment): x, ẋ, qd, q̇d are the reference's at time t.
* :class:`DGMEstimator` — from the measured qa through the direct geometric model, the
  branch kept continuous with a prediction from the previous estimate; ẋ from the
  first-order equation (1), extended near a type 2 singularity where A cannot be solved:
  ``[A; ẋ_sᵀ] ẋ = [−B q̇a; ẋ_sᵀ ẋ_prior]`` blended with σ of eq. (39), ẋ_prior being the
  previous estimate. Passive joints likewise: the branch nearest the previous qd, q̇d from
  eq. (2) extended near an LPJTS singularity with
  ``[J_d; q̇_dsᵀ] q̇d = [J_x ẋ − J_a q̇a; q̇_dsᵀ q̇d_prior]``. This uses only encoder data.

Readings the DGM cannot use are handled, never raised (the estimate is flagged in
:attr:`DGMEstimator.flag`): a reading that cannot be assembled (noise at a type 2
singularity) is replaced by the nearest assemblable configuration; a reading where the
DGM is undetermined (both five-bar elbows at one point) keeps the predicted platform
position projected onto the constraint. Either way the estimate is a consistent
configuration of the model, so the inverse dynamic model evaluated there stays bounded.

An estimator holds explicit state (the previous estimate), cleared by ``reset()``.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError
from pkmcross.model.idm import sigma_blend
from pkmcross.model.mechanism import Mechanism, State, inv_cond, kernel_direction

__all__ = ["DesiredEstimator", "DGMEstimator", "make_estimator", "FLAG_ESTIMATE_PROJECTED"]

#: estimator flag: the reading could not be used as is and was projected (see module doc)
FLAG_ESTIMATE_PROJECTED = 1


class DesiredEstimator:
    """Platform and passive state taken from the reference at time t."""

    name = "desired"
    flag = 0

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism: Mechanism):
        self.model = mechanism

    @property
    def mechanism(self):
        """The estimator's mechanism model: the object held as ``model`` (its older name, still
        there)."""
        return self.model

    def reset(self):
        """Nothing to forget: this estimator keeps no state."""
        pass

    def estimate(self, t, qa, qa_dot, desired: State) -> State:
        """The desired state at t (the sample the control loop handed over)."""
        return desired


class DGMEstimator:
    """Platform state from measured joints through the DGM, continuous branch.

    Parameters
    ----------
    mechanism : the controller's mechanism model.
    eps : threshold of the σ blend used for the extended first-order equation.

    The branch at the first call is the one nearest the desired pose (the robot starts on
    its reference); after that, the one nearest the prediction (``_prediction``: the line
    through the last two estimates).
    """

    name = "dgm"

    @renamed_kwargs(model="mechanism")
    def __init__(self, mechanism: Mechanism, eps: float = 0.1):
        self.model = mechanism
        self.eps = float(eps)
        self.reset()

    @property
    def mechanism(self):
        """The estimator's mechanism model: the object held as ``model`` (its older name, still
        there)."""
        return self.model

    def reset(self):
        """Forget the previous estimate (the next call starts from the reference's pose)."""
        self._x = None
        self._xd = None
        self._t = None
        self._x_prev = None
        self._t_prev = None
        self._qd = None
        self._qdd = None
        self.flag = 0

    def _prediction(self, t, desired):
        """(platform prediction the branch is chosen by, ẋ prior). The desired pose at the
        first call; x + ẋ Δt at the second; then the line through the last two estimates,
        which stays on the branch the robot is on through a type 2 crossing, where the ẋ of
        the first-order equation (extended with the prior along A's kernel) drifts: with it
        the 3-RPR's estimate kept the old branch for 0.1 s after each crossing of
        rpr-crossing, 0.17 (weighted) from the robot, and the closed loop failed."""
        if self._x is None:
            return np.asarray(desired.x, float), np.zeros(self.model.n_dof)
        if self._x_prev is not None and self._t > self._t_prev:
            v = (self._x - self._x_prev) / (self._t - self._t_prev)
        else:
            v = self._xd
        return self._x + v * (t - self._t), self._xd

    def _platform(self, qa, pred):
        """(x, qa_used, flag): the DGM branch nearest ``pred`` at qa, or a consistent
        configuration close to the reading when qa cannot be used as is."""
        m = self.model
        try:
            x, q_used = m.dgm_consistent(qa, pred)
        except ValueError:
            return pred.copy(), qa, FLAG_ESTIMATE_PROJECTED
        flag = 0 if np.array_equal(q_used, qa) else FLAG_ESTIMATE_PROJECTED
        return x, q_used, flag

    def estimate(self, t, qa, qa_dot, desired: State) -> State:
        """The platform state (a :class:`~pkmcross.model.mechanism.State`) from the encoder
        readings alone: the DGM branch nearest the previous estimate predicted to ``t`` (the
        reference's pose at the first call), ẋ from eq. (1) extended with the previous estimate
        near the singularity.

        Parameters
        ----------
        t : float
            Time, s.
        qa, qa_dot : (n_dof,) arrays
            Encoder readings, rad and rad/s (m, m/s for prismatic joints).
        desired : State
            The reference sample at ``t`` (used only as the first prediction).

        The estimate's projection onto the reachable set (when a reading has no DGM solution)
        is flagged in ``flag`` (``FLAG_ESTIMATE_PROJECTED``)."""
        m = self.model
        W = m.x_weights
        pred, xd_prior = self._prediction(t, desired)
        x, qa, flag = self._platform(np.asarray(qa, float), pred)
        prev_d = (np.asarray(desired.qd, float) if self._qd is None else
                  self._qd + self._qdd * (t - self._t))
        qd = prev_d
        if m.n_d:
            try:
                qd = m.passive_nearest(x, qa, prev_d)
            except ValueError:      # the legs cannot reach x (a noisy reading): keep the prediction
                qd, flag = prev_d.copy(), FLAG_ESTIMATE_PROJECTED
        A, B, Jx, Ja, Jd = m.first_order(x, qa, qd)
        Aw = A / W                                   # A in weighted coordinates (Mechanism.x_weights)
        sig = sigma_blend(inv_cond(Aw), self.eps)
        rhs = -B @ qa_dot
        xd = np.zeros(m.n_dof)
        if sig > 0:
            xd += sig * np.linalg.solve(A, rhs)
        if sig < 1:
            k = kernel_direction(Aw) / W            # ẋ_s in plain coordinates
            k = k / np.linalg.norm(k)
            xd += (1 - sig) * np.linalg.lstsq(np.vstack([A, k]),
                                              np.concatenate([rhs, [k @ xd_prior]]), rcond=None)[0]
        if not np.all(np.isfinite(xd)):             # cannot happen for finite input; guard
            xd, flag = xd_prior.copy(), FLAG_ESTIMATE_PROJECTED
        qdd = np.zeros(m.n_d)
        if m.n_d:
            qdd_prior = np.zeros(m.n_d) if self._qdd is None else self._qdd
            sp = sigma_blend(inv_cond(Jd), self.eps)
            rhs_d = Jx @ xd - Ja @ qa_dot
            if sp > 0:
                qdd += sp * np.linalg.solve(Jd, rhs_d)
            if sp < 1:
                kd = kernel_direction(Jd)
                qdd += (1 - sp) * np.linalg.lstsq(np.vstack([Jd, kd]),
                                                  np.concatenate([rhs_d, [kd @ qdd_prior]]),
                                                  rcond=None)[0]
        if self._x is not None:
            self._x_prev, self._t_prev = self._x, self._t
        self._x, self._xd, self._t = x, xd, float(t)
        self._qd, self._qdd = qd, qdd
        self.flag = flag
        return State(qa, qd, x, np.asarray(qa_dot, float), qdd, xd)


@renamed_kwargs(model="mechanism")
def make_estimator(spec, mechanism):
    """``"desired"``, ``"dgm"`` or an object with ``reset()`` and
    ``estimate(t, qa, qa_dot, desired_state)``."""
    if isinstance(spec, str) and spec == "desired":
        return DesiredEstimator(mechanism)
    if isinstance(spec, str) and spec == "dgm":
        return DGMEstimator(mechanism)
    if hasattr(spec, "estimate") and hasattr(spec, "reset"):
        return spec
    raise InputError(f"estimator must be 'desired', 'dgm' or an estimator object, got {spec!r}")
