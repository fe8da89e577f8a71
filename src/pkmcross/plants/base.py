"""Plant interface: the stand-in for the real robot, independent of the controller's model.

A plant holds no time-varying state of its own; its state is an explicit vector that
``step`` maps to the next one. Everything a simulation reads from it — joint positions
and velocities (what encoders would measure), the platform position, the loop-closure
drift, the assembly indicator — is computed from that vector by the plant's own code.
"""

from __future__ import annotations

import abc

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
    n_dof : number of actuators.
    """

    dt: float
    n_dof: int = 2

    @abc.abstractmethod
    def initial_state(self, x, qa) -> np.ndarray:
        """State vector at rest at platform ``x`` (m) with actuated joints ``qa`` (rad)."""

    @abc.abstractmethod
    def derivative(self, z, tau) -> np.ndarray:
        """Time derivative of the state vector under actuator torques ``tau`` (N·m)."""

    @abc.abstractmethod
    def joints(self, z):
        """(qa, q̇a) of the state: rad, rad/s."""

    @abc.abstractmethod
    def platform(self, z):
        """(x, ẋ) of the state: m, m/s."""

    @abc.abstractmethod
    def loop_drift(self, z) -> float:
        """Loop-closure violation of the state, m."""

    @abc.abstractmethod
    def assembly_indicator(self, z) -> float:
        """Sine of the angle between the distal links (sign = assembly mode)."""

    def describe(self) -> dict:
        return {"plant": type(self).__name__, "dt": self.dt}

    def step(self, z, tau, duration) -> np.ndarray:
        """Integrate over ``duration`` s with constant ``tau`` (zero-order hold): RK4 with
        ``ceil(duration/dt)`` equal sub-steps."""
        n = max(1, int(np.ceil(duration / self.dt - 1e-9)))
        h = duration / n
        f = self.derivative
        for _ in range(n):
            k1 = f(z, tau)
            k2 = f(z + 0.5 * h * k1, tau)
            k3 = f(z + 0.5 * h * k2, tau)
            k4 = f(z + h * k3, tau)
            z = z + (h / 6.0) * (k1 + 2 * k2 + 2 * k3 + k4)
        return z
