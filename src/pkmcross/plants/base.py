"""Plant interface: the stand-in for the real robot, independent of the controller's model.

A plant holds no time-varying state of its own; its state is an explicit vector that
``step`` maps to the next one. Everything a simulation reads from it — joint positions
and velocities (what encoders would measure), the platform pose, the passive joints, the
loop-closure drift, the signed type 2 and LPJTS indicators — is computed from that vector
by the plant's own code.
"""

from __future__ import annotations

import abc
import math

import numpy as np

__all__ = ["Plant", "coulomb"]


def coulomb(v, v_c):
    """Coulomb friction shape: sign(v) if ``v_c == 0``, else tanh(v / v_c) (a regularised
    sign that keeps explicit integrators stable near zero velocity)."""
    v = np.asarray(v, float)
    return np.sign(v) if v_c == 0 else np.tanh(v / v_c)


class Plant(abc.ABC):
    """Closed-chain forward dynamics integrated with fixed-step RK4.

    Attributes
    ----------
    dt : integration step, s.
    n_dof : number of actuators (= platform coordinates).
    n_d : number of passive joints the plant reports (``passive_joints``), 0 if none.
    """

    dt: float
    n_dof: int = 2
    n_d: int = 0

    @abc.abstractmethod
    def initial_state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None) -> np.ndarray:
        """State vector at platform ``x`` with actuated joints ``qa`` (at rest unless the
        velocities are given, consistent with eq. 1); ``qd`` picks the passive branch
        where there is more than one."""

    @abc.abstractmethod
    def derivative(self, z, tau) -> np.ndarray:
        """Time derivative of the state vector under actuator efforts ``tau``."""

    @abc.abstractmethod
    def joints(self, z):
        """(qa, q̇a) of the state."""

    @abc.abstractmethod
    def platform(self, z):
        """(x, ẋ) of the state."""

    def passive_joints(self, z):
        """(qd, q̇d) of the state, or None when the plant does not report them."""
        return None

    @abc.abstractmethod
    def loop_drifts(self, z) -> tuple:
        """Violation of each loop closure of the state, m."""

    def loop_drift(self, z) -> float:
        """Largest loop-closure violation, m."""
        return max(self.loop_drifts(z))

    @abc.abstractmethod
    def type2_indicator(self, z) -> float:
        """Signed, normalised det A of the state from the plant's own geometry (its sign
        is the side of the type 2 locus)."""

    def lpjts_indicator(self, z) -> float:
        """Signed, normalised det J_d of the state (plants with passive legs override)."""
        return 1.0

    def describe(self) -> dict:
        """Plain-data description of the plant (its class, step ``dt`` in s and the parameters
        that differ from the controller's model), stored in ``manifest.json`` and results."""
        return {"plant": type(self).__name__, "dt": self.dt}

    def compiled(self):
        """``(kind, params)`` of this plant's compiled twin for the compiled loop, or None
        when it has none (see :mod:`pkmcross.simulation.compiled`)."""
        return None

    def step(self, z, tau, duration) -> np.ndarray:
        """Integrate over ``duration`` s with constant ``tau`` (zero-order hold): RK4 with
        ``ceil(duration/dt)`` equal sub-steps."""
        n = max(1, math.ceil(duration / self.dt - 1e-9))
        h = duration / n
        f = self.derivative
        for _ in range(n):
            k1 = f(z, tau)
            k2 = f(z + 0.5 * h * k1, tau)
            k3 = f(z + 0.5 * h * k2, tau)
            k4 = f(z + h * k3, tau)
            z = z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return z
