"""Second, cheap five-bar plant: the KKT system in coordinates (qa, x).

With massless distal links the five-bar's Lagrangian is ½ q̇aᵀ Z q̇a + ½ m3 |ẋ|², and the
legs impose g_i(qa, x) = |x − A_i2(q_i1)|² − l_i2² = 0. The forward dynamics is

    [ M   Cᵀ ] [ q̈ ]   [ Q     ]
    [ C   0  ] [ λ ] = [ −γ    ],    M = diag(Z, m3 I),  C = [∂g/∂qa  ∂g/∂x],  γ = Ċ q̇,

which stays non-singular at type 2 singularities (only the x-block of C loses rank) and
at type 1 ones taken alone. Written from the geometry here, independently of
``pkmcross.model``; tests use it as the reference for the controller's model.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.model import forward
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.forward_nb import KIND_FIVE_BAR, rk4
from pkmcross.model.mechanism import Mechanism, State
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.plants.base import Plant, coulomb

__all__ = ["KKTFiveBar", "kkt_forward", "KKTPlant"]


def kkt_forward(p: dict, qa, x, qa_dot, x_dot, tau, v_c: float = 0.0):
    """(q̈a, ẍ) of the massless-distal five-bar in (qa, x) for torques tau.

    p : dict with A11, A21, l11, l12, l21, l22 (m), zz11, zz21 (kg·m²), m3 (kg), fs, foff
    (N·m) and optionally fv (N·m·s/rad). v_c : Coulomb regularisation (0 = sign).
    """
    qa, x, qa_dot, x_dot = (np.asarray(a, float) for a in (qa, x, qa_dot, x_dot))
    Cq = np.zeros((2, 2))
    Cx = np.zeros((2, 2))
    gamma = np.zeros(2)
    for i, (base, l1) in enumerate(((p["A11"], p["l11"]), (p["A21"], p["l21"]))):
        c, s = np.cos(qa[i]), np.sin(qa[i])
        e = np.asarray(base, float) + l1 * np.array([c, s])
        de_dq = l1 * np.array([-s, c])
        r = x - e
        dr = x_dot - de_dq * qa_dot[i]
        Cx[i] = 2 * r
        Cq[i, i] = -2 * r @ de_dq
        gamma[i] = 2 * dr @ dr + 2 * qa_dot[i] ** 2 * (r @ (l1 * np.array([c, s])))
    M = np.diag([p["zz11"], p["zz21"], p["m3"], p["m3"]])
    C = np.hstack([Cq, Cx])
    f = (np.asarray(p["fs"]) * coulomb(qa_dot, v_c) + np.asarray(p["foff"])
         + np.asarray(p.get("fv", (0.0, 0.0))) * qa_dot)
    K = np.block([[M, C.T], [C, np.zeros((2, 2))]])
    rhs = np.concatenate([np.asarray(tau, float) - f, np.zeros(2), -gamma])
    sol = np.linalg.solve(K, rhs)
    return sol[:2], sol[2:4]


def _backend(backend, available=True):
    if backend not in (None, "numpy", "compiled"):
        raise InputError(f"backend must be 'numpy', 'compiled' or None, got {backend!r}")
    if backend == "compiled" and not available:
        raise InputError("backend='compiled' needs a mechanism with kernels")
    return backend or ("compiled" if available else "numpy")


class _CompiledStep:
    """``step`` through the compiled RK4 twin when the backend is compiled (the numpy
    ``derivative`` stays the readable reference; tests hold the two together)."""

    def step(self, z, tau, duration):
        if self.backend != "compiled":
            return Plant.step(self, z, tau, duration)
        kind, pp = self._spec()
        out = np.empty(len(z))
        rk4(kind, pp, np.ascontiguousarray(z, dtype=float),
            np.ascontiguousarray(tau, dtype=float), float(duration), self.dt, out)
        return out

    def _spec(self):
        spec = getattr(self, "_spec_cache", None)
        if spec is None:
            spec = self.compiled()
            self._spec_cache = spec
        return spec


class KKTFiveBar(_CompiledStep, Plant):
    """Five-bar plant integrating the KKT system of :func:`kkt_forward` with RK4.

    State z = (qa, x, q̇a, ẋ). Refuses parameters with distal-link inertia (this model has
    none); use :class:`~pkmcross.plants.PinocchioFiveBar` for those.
    """

    def __init__(self, params: FiveBar, dt: float = 1e-4, coulomb_velocity: float = 0.01,
                 backend: str | None = None):
        if params.m12 or params.m22 or params.I12 or params.I22:
            raise InputError("KKTFiveBar models massless distal links; got m12="
                            f"{params.m12}, m22={params.m22}, I12={params.I12}, I22={params.I22}")
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be > 0 s, got {dt!r}")
        self.dt = float(dt)
        self.v_c = float(coulomb_velocity)
        self.p = {k: getattr(params, k) for k in ("A11", "A21", "l11", "l12", "l21", "l22",
                                                  "zz11", "zz21", "m3", "fs", "foff", "fv")}
        self.backend = _backend(backend)

    def describe(self) -> dict:
        return {"plant": "KKTFiveBar", "dt": self.dt, "coulomb_velocity": self.v_c,
                **{k: self.p[k] for k in ("zz11", "zz21", "m3", "fs", "foff", "fv")}}

    def initial_state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None):
        z = np.zeros(8)
        z[:2], z[2:4] = qa, x
        if x_dot is not None:
            z[4:6], z[6:8] = qa_dot, x_dot
        return z

    def derivative(self, z, tau):
        qdd, xdd = kkt_forward(self.p, z[:2], z[2:4], z[4:6], z[6:8], tau, self.v_c)
        return np.concatenate([z[4:8], qdd, xdd])

    def joints(self, z):
        return z[:2].copy(), z[4:6].copy()

    def platform(self, z):
        return z[2:4].copy(), z[6:8].copy()

    def _r(self, z):
        p = self.p
        out = []
        for i, (base, l1) in enumerate(((p["A11"], p["l11"]), (p["A21"], p["l21"]))):
            e = np.asarray(base) + l1 * np.array([np.cos(z[i]), np.sin(z[i])])
            out.append(z[2:4] - e)
        return out

    def loop_drifts(self, z) -> tuple:
        r1, r2 = self._r(z)
        return (float(max(abs(np.linalg.norm(r1) - self.p["l12"]),
                          abs(np.linalg.norm(r2) - self.p["l22"]))),)

    def type2_indicator(self, z) -> float:
        r1, r2 = self._r(z)
        return float((r1[0] * r2[1] - r1[1] * r2[0]) / (np.linalg.norm(r1) * np.linalg.norm(r2)))

    def joint_acceleration(self, z, tau):
        """q̈a (2,) rad/s² of the KKT forward dynamics at state ``z`` (8,) under torques ``tau``
        (2,) N·m."""
        return kkt_forward(self.p, z[:2], z[2:4], z[4:6], z[6:8], tau, self.v_c)

    def compiled(self):
        """(kind, params) of the compiled twin (:mod:`pkmcross.model.forward_nb`), None with
        ``backend="numpy"``."""
        if self.backend != "compiled":
            return None
        p = self.p
        return KIND_FIVE_BAR, np.array([*p["A11"], *p["A21"], p["l11"], p["l12"], p["l21"],
                                        p["l22"], p["zz11"], p["zz21"], p["m3"], *p["fs"],
                                        *p["foff"], *p["fv"], self.v_c], dtype=float)


class KKTPlant(_CompiledStep, Plant):
    """Generic plant built only from the mechanism interface: the KKT system of the
    Lagrangian in (qa, qd, x) with the loop closures of eqs. (26)–(27) as constraints,

        [ M   Cᵀ ] [ q̈ ]   [ Q − c ]        M = [[Ma], [Md], [0 Mx]] (symmetric),
        [ C   0  ] [ μ ] = [ −γ    ],       C = [[B, 0, A], [−Ja, −Jd, Jx]], γ = (b, d),

    Q = (τ, 0, 0), c = (ca, cd, cx) with the actuator friction's Coulomb sign regularised
    as tanh(q̇/v_c). It stays non-singular at type 2 singularities (only A drops rank) and,
    when the passive legs carry inertia, at LPJTS ones. It shares the mechanism's model
    code, so it is a second formulation, not an independent check: the Pinocchio plants
    are, and tests hold this one to them. State z = (qa, qd, x, q̇a, q̇d, ẋ).
    """

    def __init__(self, mechanism: Mechanism, dt: float = 1e-4, coulomb_velocity: float = 0.01,
                 backend: str | None = None):
        if not isinstance(mechanism, Mechanism):
            raise InputTypeError(f"mechanism must be a Mechanism, got {type(mechanism).__name__}")
        if not (np.isfinite(dt) and dt > 0):
            raise InputError(f"dt must be > 0 s, got {dt!r}")
        self.mech = mechanism
        self.dt = float(dt)
        self.v_c = float(coulomb_velocity)
        self.n_dof, self.n_d = mechanism.n_dof, mechanism.n_d
        n, nd = self.n_dof, self.n_d
        self._sl = (slice(0, n), slice(n, n + nd), slice(n + nd, 2 * n + nd))
        self.backend = _backend(backend, mk.spec(mechanism) is not None)

    def describe(self) -> dict:
        return {"plant": "KKTPlant", "mechanism": type(self.mech).__name__, "dt": self.dt,
                "coulomb_velocity": self.v_c}

    def _split(self, z):
        m = 2 * self.n_dof + self.n_d
        q, v = z[:m], z[m:]
        a, d, x = self._sl
        return q[a], q[d], q[x], v[a], v[d], v[x]

    def initial_state(self, x, qa, x_dot=None, qa_dot=None, qd=None, qd_dot=None):
        s = self.mech.state(x, qa, x_dot=x_dot, qa_dot=qa_dot, qd=qd, qd_dot=qd_dot)
        return np.concatenate([s.qa, s.qd, s.x, s.qa_dot, s.qd_dot, s.x_dot])

    def accelerations(self, z, tau):
        """(q̈a, q̈d, ẍ) under tau at state z."""
        qa, qd, x, wa, wd, xd = self._split(z)
        s = State(qa, qd, x, wa, wd, xd)
        m = self.mech
        kin, dyn = m.kinematics(s), m.dynamics(s)
        # the actuators' Coulomb friction with its sign regularised as tanh(q̇/v_c)
        dyn = replace(dyn, ca=dyn.ca - m.friction(wa, 0.0) + m.friction(wa, self.v_c))
        return forward.accelerations(kin, dyn, tau)

    def derivative(self, z, tau):
        a, d, x = self.accelerations(z, tau)
        m = 2 * self.n_dof + self.n_d
        return np.concatenate([z[m:], a, d, x])

    def joints(self, z):
        qa, _, _, wa, _, _ = self._split(z)
        return qa.copy(), wa.copy()

    def platform(self, z):
        _, _, x, _, _, xd = self._split(z)
        return x.copy(), xd.copy()

    def passive_joints(self, z):
        _, qd, _, _, wd, _ = self._split(z)
        return qd.copy(), wd.copy()

    def loop_drifts(self, z) -> tuple:
        qa, qd, x = self._split(z)[:3]
        h, ha = self.mech.closures(x, qa, qd)
        return (float(np.max(np.abs(h))), float(np.max(np.abs(ha))) if self.n_d else 0.0)

    def type2_indicator(self, z) -> float:
        qa, qd, x = self._split(z)[:3]
        return float(self.mech.type2_indicator(x, qa))

    def lpjts_indicator(self, z) -> float:
        qa, qd, x = self._split(z)[:3]
        return float(self.mech.lpjts_indicator(x, qa, qd))

    def joint_acceleration(self, z, tau):
        """(q̈a, ẍ) under tau at state z (for cross-checks)."""
        a, _, x = self.accelerations(z, tau)
        return a, x

    def compiled(self):
        """(kind, params) of the compiled twin, or None when the mechanism has no kernels."""
        if self.backend != "compiled":
            return None
        return forward.compiled_params(self.mech, self.v_c)


def kkt_plant(mechanism: Mechanism, dt: float = 1e-4, coulomb_velocity: float = 0.01,
              backend: str | None = None):
    """The KKT plant of ``mechanism``: :class:`KKTFiveBar` (the smaller (qa, x) system) for a
    plain five-bar whose distal links carry no mass or inertia, :class:`KKTPlant` for
    anything else — a five-bar with distal masses included (KKTFiveBar refuses it). The one
    place that choice is made."""
    if (type(mechanism) is FiveBar
            and not (mechanism.m12 or mechanism.m22 or mechanism.I12 or mechanism.I22)):
        return KKTFiveBar(mechanism, dt=dt, coulomb_velocity=coulomb_velocity, backend=backend)
    return KKTPlant(mechanism, dt=dt, coulomb_velocity=coulomb_velocity, backend=backend)
