"""The forward dynamics of a mechanism, written once: the Lagrange equations (3)–(11) with
the loop closures (26)–(27) as constraints. The KKT plant integrates it, the threshold rule
linearises it (q̈a = F τ + f) and the LQR design's compiled twin (:mod:`.forward_nb`) steps
it; tests hold it to the independent Pinocchio plants."""

from __future__ import annotations

import numpy as np

from pkmcross.model import mechanism_nb as mk
from pkmcross.model.forward_nb import KIND_GENERIC
from pkmcross.model.mechanism import Dynamics, Kinematics, Mechanism

__all__ = ["kkt_system", "accelerations", "forward_dynamics", "compiled_params"]


def kkt_system(kin: Kinematics, dyn: Dynamics):
    """``(K, r0, n)``: the KKT matrix of the forward dynamics and its right-hand side at
    τ = 0, in the unknowns (q̈a, q̈d, ẍ, μ)::

        [ M   Cᵀ ] [ q̈ ]   [ (τ, 0, 0) − c ]       M = [[M_a], [M_d], [0 M_x]],
        [ C   0  ] [ μ ] = [ −(b, d)        ],      C = [[B, 0, A], [−J_a, −J_d, J_x]],

    c = (c_a, c_d, c_x). K stays regular at a type 2 singularity (only A drops rank) and,
    when the passive links carry inertia, at an LPJTS one."""
    n, nd = kin.B.shape[0], kin.Jd.shape[0]
    nq = 2 * n + nd
    Mq = np.zeros((nq, nq))
    Mq[:n + nd, :n + nd] = np.vstack([dyn.Ma, dyn.Md])
    Mq[n + nd:, n + nd:] = dyn.Mx
    C = np.zeros((n + nd, nq))
    C[:n, :n], C[:n, n + nd:] = kin.B, kin.A
    C[n:, :n], C[n:, n:n + nd], C[n:, n + nd:] = -kin.Ja, -kin.Jd, kin.Jx
    K = np.block([[Mq, C.T], [C, np.zeros((n + nd, n + nd))]])
    r0 = np.concatenate([-dyn.ca, -dyn.cd, -dyn.cx, -kin.b, -kin.d])
    return K, r0, n


def accelerations(kin: Kinematics, dyn: Dynamics, tau):
    """``(q̈a, q̈d, ẍ)`` under the actuator efforts ``tau`` (n,) at the state of ``kin``,
    ``dyn`` (see :func:`kkt_system`)."""
    K, r0, n = kkt_system(kin, dyn)
    rhs = r0.copy()
    rhs[:n] += np.asarray(tau, float)
    sol = np.linalg.solve(K, rhs)
    nd = kin.Jd.shape[0]
    return sol[:n], sol[n:n + nd], sol[n + nd:2 * n + nd]


def forward_dynamics(kin: Kinematics, dyn: Dynamics):
    """``(F, f)`` with q̈a = F τ + f: the forward dynamics at a state, linear in τ. F (n, n)
    is finite everywhere; near a singularity it loses rank (a torque along the
    overconstraint direction moves nothing)."""
    K, r0, n = kkt_system(kin, dyn)
    rhs = np.zeros((K.shape[0], n + 1))
    rhs[:n, :n] = np.eye(n)
    rhs[:, n] = r0
    sol = np.linalg.solve(K, rhs)
    return sol[:n, :n], sol[:n, n]


def compiled_params(mechanism: Mechanism, coulomb_velocity: float):
    """``(kind, params)`` of the compiled forward dynamics of ``mechanism``
    (:func:`pkmcross.model.forward_nb.rk4`, generic kind), None when it has no kernels."""
    sp = mk.spec(mechanism)
    if sp is None:
        return None
    return KIND_GENERIC, np.concatenate([[sp[0], float(coulomb_velocity), mechanism.n_dof,
                                          mechanism.n_d], sp[1]])
