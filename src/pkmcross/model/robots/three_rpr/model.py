"""Planar 3-RPR parallel robot on the generic interface.

Leg i ∈ {1, 2, 3}: a passive revolute joint at the base point A_i (absolute leg angle θ_i),
an actuated prismatic joint of length ρ_i ∈ [rho_min, rho_max], a passive revolute joint
at the platform point B_i. The platform pose is x = (x, y, φ): the position of B1 and the
platform orientation. In the platform frame the joints are b_1 = (0, 0), b_2, b_3; in the
world p_i = (x, y) + R(φ) b_i. Actuated joints ``qa = (ρ1, ρ2, ρ3)``, passive joints with
dynamics ``qd = (θ1, θ2, θ3)``, so (n_dof, n_d) = (3, 3).

Loop closures (one pair per leg), with e_i = p_i − A_i, r_i = R(φ) b_i,
u(θ) = (cos θ, sin θ), u⊥(θ) = (−sin θ, cos θ)::

    h_i   = ½ (|e_i|² − ρ_i²) = 0                                  → A, B, b
    h_a,i = e_iᵀ u⊥(θ_i) = 0                                        → Jx, Ja, Jd, d

so that A = ∂h/∂x has rows [e_iᵀ, r_i × e_i], B = −diag(ρ), Jx has rows
[u⊥(θ_i)ᵀ, r_i·u(θ_i)], Ja = 0 and Jd = diag(e_i·u(θ_i)). Every Jacobian below is the exact
partial derivative of these functions, valid off the constraint manifold as well.

Modes and singularities
-----------------------
* The IGM is unique (ρ_i = |e_i|): a single working mode, labelled (1, 1, 1).
* Assembly modes: the DGM has up to six real solutions; :meth:`ThreeRPR.dgm_branches`
  lists them. The crossing indicator is the sign of the normalised det A.
* Type 2 (parallel) singularity ⇔ det A = 0 ⇔ the three leg lines are concurrent or
  parallel (the rows of A are the lines' Plücker coordinates).
* B = −diag(ρ) is regular for ρ > 0: the "type 1" boundary of this robot is its stroke
  limits, measured by :meth:`ThreeRPR.type1_margin`.
* Jd = diag(ρ) on the manifold: no LPJTS singularity.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.model.mechanism import Dynamics, Kinematics, Mechanism, State, check_finite
from pkmcross.model.robots.three_rpr.declaration import DECLARATION

__all__ = ["ThreeRPR"]


# one pose (a scalar angle) is the common case: np.array of the scalars gives the same
# values as np.stack at a quarter of its cost (the numpy path is the tests' oracle)
def _u(q):
    q = np.asarray(q, float)
    if q.ndim == 0:
        return np.array([np.cos(q), np.sin(q)])
    return np.stack([np.cos(q), np.sin(q)], axis=-1)


def _uperp(q):
    q = np.asarray(q, float)
    if q.ndim == 0:
        return np.array([-np.sin(q), np.cos(q)])
    return np.stack([-np.sin(q), np.cos(q)], axis=-1)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _E(v):
    """Rotation of planar vectors by +90°: E v = (−v_y, v_x)."""
    return np.stack([-v[..., 1], v[..., 0]], axis=-1)


def _rot(phi):
    """R(φ), shape (..., 2, 2)."""
    c, s = np.cos(phi), np.sin(phi)
    if np.ndim(phi) == 0:
        return np.array([[c, -s], [s, c]])
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _wrap(phi):
    """Angle(s) wrapped to (−π, π] (π, not −π, at the branch cut)."""
    return np.pi - np.mod(np.pi - np.asarray(phi, float), 2 * np.pi)


def _check_wm(name, value) -> tuple[int, int, int]:
    try:
        arr = np.asarray(value, dtype=float)
        ok = arr.shape == (3,) and bool(np.all(arr == 1.0))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"{name} must be (1, 1, 1) (the 3-RPR's IGM is unique: one working "
                        f"mode), got {value!r}")
    return (1, 1, 1)


def _nonneg_triple(name, value):
    arr = check_finite(name, value, (3,))
    if np.any(arr < 0):
        raise InputError(f"{name} must be >= 0 for every leg, got {value!r}")
    return arr


@dataclass(frozen=True)
class ThreeRPR(Mechanism):
    """A 3-RPR with every geometric and dynamic value a parameter (SI units).

    None of the dynamic values are published; the defaults are plausible values for a
    table-top prototype and each one is a parameter.

    Parameters
    ----------
    A1, A2, A3 : (2,) m — base joint positions (world frame).
    b2, b3 : (2,) m — platform joints 2 and 3 in the platform frame (b_1 = (0, 0) is the
        platform reference point: x gives the position of B1).
    rho_min, rho_max : m — stroke of every prismatic actuator, 0 <= rho_min < rho_max.
    m : kg — platform mass (default 1 kg: a uniform triangular plate through B1, B2, B3).
    c : (2,) m or None — platform centre of mass in the platform frame; None = the
        triangle's centroid (b_1 + b_2 + b_3)/3.
    Izz : kg·m² or None — platform inertia about its centre of mass; None = the uniform
        triangular plate's m (a² + b² + c²)/36, with a, b, c the side lengths. Must be > 0.
    fs : (3,) N — Coulomb friction of each prismatic joint, multiplying sign(ρ̇_i)
        (eq. 58 style); default 0.5 N.
    fv : (3,) N·s/m — viscous friction of each prismatic joint; default 2 N·s/m.
    I_leg : (3,) kg·m² — rotational inertia of each leg's stator about A_i (turning with
        θ_i); default 0 (massless legs).
    m_slider : (3,) kg — point mass of each leg's slider at the platform end p_i, kinetic
        energy ½ m (ρ̇² + ρ² θ̇²); default 0.
    working_mode_default : (1, 1, 1) — the only working mode.

    Notes
    -----
    The angle weight of :attr:`x_weights` is L_c, the RMS distance of the three platform
    joints from the centroid of the triangle B1 B2 B3 (a purely geometric length, not the
    centre of mass ``c``).

    Examples
    --------
    >>> robot = ThreeRPR.ipc()
    >>> x = np.array([0.05, 0.10, 0.3])
    >>> qa = robot.igm(x, robot.working_mode_default)
    >>> np.round(qa, 4)
    array([0.1118, 0.1597, 0.232 ])
    >>> branches = robot.dgm_branches(qa)
    >>> bool(np.any(np.all(np.isclose(branches, x, atol=1e-12), axis=1)))
    True
    >>> np.allclose(robot.dgm(qa, previous=x + 1e-3), x, atol=1e-12, rtol=0)
    True
    >>> len(robot.dgm_branches([0.1498, 0.1538, 0.12]))   # six assembly modes (IPC 1998)
    6
    """

    A1: tuple[float, float]
    A2: tuple[float, float]
    A3: tuple[float, float]
    b2: tuple[float, float]
    b3: tuple[float, float]
    rho_min: float
    rho_max: float
    m: float = 1.0
    c: tuple[float, float] | None = None
    Izz: float | None = None
    fs: tuple[float, float, float] = (0.5, 0.5, 0.5)
    fv: tuple[float, float, float] = (2.0, 2.0, 2.0)
    I_leg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    m_slider: tuple[float, float, float] = (0.0, 0.0, 0.0)
    working_mode_default: tuple[int, int, int] = (1, 1, 1)
    n_dof: int = field(default=3, init=False)
    n_d: int = field(default=3, init=False)

    #: see :meth:`dgm_consistent`
    NEAR_ASSEMBLY: ClassVar[float] = 1e-4
    coordinate_names: ClassVar[tuple] = ("x", "y", "phi")
    coordinate_units: ClassVar[tuple] = ("m", "m", "rad")
    joint_names: ClassVar[tuple] = ("rho1", "rho2", "rho3")
    joint_units: ClassVar[tuple] = ("m", "m", "m")

    #: dynamic parameters :meth:`scaled` accepts ("fs1" is fs[0], "I_leg2" is I_leg[1], …)
    dynamic_parameter_names: ClassVar[tuple] = (
        "m", "Izz", "fs1", "fs2", "fs3", "fv1", "fv2", "fv3", "I_leg1", "I_leg2", "I_leg3",
        "m_slider1", "m_slider2", "m_slider3")

    #: Newton polish of DGM candidates: maximum iterations, and the leg-length residual
    #: (relative to the largest ρ) under which a polished candidate is a real pose.
    _DGM_ITERS: ClassVar[int] = 60
    _DGM_TOL: ClassVar[float] = 1e-9

    def __post_init__(self):
        A = np.array([check_finite(n, getattr(self, n), (2,)) for n in ("A1", "A2", "A3")])
        b = np.array([np.zeros(2)] + [check_finite(n, getattr(self, n), (2,))
                                      for n in ("b2", "b3")])
        for name in ("rho_min", "rho_max"):
            v = getattr(self, name)
            if not (np.isscalar(v) and np.isfinite(v)):
                raise InputError(f"{name} must be a finite length in m, got {v!r}")
        if self.rho_min < 0:
            raise InputError(f"rho_min must be >= 0 m, got {self.rho_min!r}")
        if not self.rho_max > self.rho_min:
            raise InputError(f"rho_max must be > rho_min, got rho_min={self.rho_min!r}, "
                            f"rho_max={self.rho_max!r}")
        for name, P in (("base points A1, A2, A3", A), ("platform points b1=(0, 0), b2, b3", b)):
            side = max(np.linalg.norm(P[1] - P[0]), np.linalg.norm(P[2] - P[0]),
                       np.linalg.norm(P[2] - P[1]))
            if abs(_cross(P[1] - P[0], P[2] - P[0])) <= 1e-9 * side**2:
                raise InputError(f"{name} = {P.tolist()} m are collinear; the triangle must be "
                                "non-degenerate")
        if not (np.isscalar(self.m) and np.isfinite(self.m) and self.m > 0):
            raise InputError(f"m must be a finite platform mass > 0 kg, got {self.m!r}")
        cm = b.mean(axis=0) if self.c is None else check_finite("c", self.c, (2,))
        if self.Izz is None:
            sides2 = (np.sum((b[1] - b[0]) ** 2) + np.sum((b[2] - b[1]) ** 2)
                      + np.sum((b[0] - b[2]) ** 2))
            izz = self.m * sides2 / 36.0
        else:
            izz = self.Izz
            if not (np.isscalar(izz) and np.isfinite(izz) and izz > 0):
                raise InputError(f"Izz must be a finite platform inertia > 0 kg·m², got {izz!r}")
        for name in ("fs", "fv", "I_leg", "m_slider"):
            _nonneg_triple(name, getattr(self, name))
        _check_wm("working_mode_default", self.working_mode_default)
        g = b.mean(axis=0)
        Lc = float(np.sqrt(np.mean(np.sum((b - g) ** 2, axis=1))))
        # derived arrays (description, not state)
        object.__setattr__(self, "_A", A)
        object.__setattr__(self, "_b", b)
        object.__setattr__(self, "_cm", np.asarray(cm, float))
        object.__setattr__(self, "_Izz", float(izz))
        object.__setattr__(self, "_Lc", Lc)
        object.__setattr__(self, "_scale", float(max(np.abs(A).max(), np.abs(b).max(),
                                                    self.rho_max)))
        # D(φ) ≡ 0 would make the elimination of the DGM degenerate (see dgm_branches)
        phis = 2 * np.pi * np.arange(16) / 16
        D = self._elimination(phis, np.ones(3))[1]
        if np.max(np.abs(D)) <= 1e-12 * self._scale**2:
            raise InputError(f"b2={self.b2!r}, b3={self.b3!r} with A1={self.A1!r}, "
                            f"A2={self.A2!r}, A3={self.A3!r}: the platform is the mirror "
                            "image of the base, for which the DGM elimination used here is "
                            "degenerate (not supported)")
        if not self._has_reachable_pose():
            raise InputError(
                f"no platform pose is reachable: with A1={self.A1!r}, A2={self.A2!r}, "
                f"A3={self.A3!r}, b2={self.b2!r}, b3={self.b3!r} no pose keeps every leg "
                f"length in [rho_min, rho_max] = [{self.rho_min!r}, {self.rho_max!r}] m")

    def _has_reachable_pose(self, n_phi: int = 720) -> bool:
        """Whether some pose has every ρ_i in the stroke, checked exactly on a grid of φ
        (a workspace confined to less than the grid step of φ, 0.5°, would be missed).

        At fixed φ, B1 must lie in three annuli centred at C_i = A_i − R(φ) b_i. A non-empty
        intersection of annuli contains a vertex of its boundary (an intersection of two
        boundary circles of different legs) or is bounded by whole circles (then any point
        of such a circle is in it): both kinds of candidates are tested.
        """
        phi = 2 * np.pi * np.arange(n_phi) / n_phi
        C = self._A - np.einsum("pij,kj->pki", _rot(phi), self._b)        # (P, 3, 2)
        radii = np.array([self.rho_min, self.rho_max])
        cands = []
        for i in range(3):
            for r in radii:
                cands.append(C[:, i] + r * np.array([1.0, 0.0]))
        for i, j in ((0, 1), (0, 2), (1, 2)):
            d = C[:, j] - C[:, i]
            dist = np.linalg.norm(d, axis=-1)
            ok = dist > 0
            e = np.where(ok[:, None], d / np.where(ok, dist, 1.0)[:, None], 0.0)
            for ri in radii:
                for rj in radii:
                    a = (ri**2 - rj**2 + dist**2) / (2 * np.where(ok, dist, 1.0))
                    h = np.sqrt(np.clip(ri**2 - a**2, 0.0, None))
                    base = C[:, i] + a[:, None] * e
                    for sgn in (1.0, -1.0):
                        cands.append(base + sgn * h[:, None] * _E(e))
        X = np.stack(cands, axis=1)                                         # (P, K, 2)
        rho = np.linalg.norm(X[:, :, None, :] - C[:, None, :, :], axis=-1)  # (P, K, 3)
        tol = 1e-12 * self._scale
        return bool(np.any(np.all((rho >= self.rho_min - tol) & (rho <= self.rho_max + tol),
                                  axis=-1)))

    # ------------------------------------------------------------------ presets
    @classmethod
    def ipc(cls, **overrides) -> "ThreeRPR":
        """The Innocenti–Parenti-Castelli 3-RPR (ASME JMD 1998; also Zein, Wenger,
        Chablat, MMT 2008), literature values in cm converted to m: A1 = (0, 0),
        A2 = (0.1591, 0), A3 = (0, 0.10); b2 = (0.1704, 0), b3 = (0.13236, 0.16097) in the
        platform frame; strokes [0.10, 0.40] m. Dynamic values are the (unpublished)
        defaults of the class. Keyword arguments override any field."""
        p = dict(A1=(0.0, 0.0), A2=(0.1591, 0.0), A3=(0.0, 0.10), b2=(0.1704, 0.0),
                 b3=(0.13236, 0.16097), rho_min=0.10, rho_max=0.40)
        p.update(overrides)
        return cls(**p)

    #: the same robot declared (model/robots/three_rpr/declaration.py), its vectors' entries
    #: named one by one (fs1, fs2, fs3, ...)
    declaration: ClassVar = DECLARATION

    def declared_values(self) -> dict:
        """Every declared parameter → its value here (SI)."""
        p = dict(A1x=self.A1[0], A1y=self.A1[1], A2x=self.A2[0], A2y=self.A2[1], A3x=self.A3[0],
                 A3y=self.A3[1], b2x=self.b2[0], b2y=self.b2[1], b3x=self.b3[0],
                 b3y=self.b3[1], rho_min=self.rho_min, rho_max=self.rho_max, m=self.m,
                 cx=self._cm[0], cy=self._cm[1], Izz=self._Izz)
        for i in range(3):
            p.update({f"fs{i + 1}": self.fs[i], f"fv{i + 1}": self.fv[i],
                      f"I_leg{i + 1}": self.I_leg[i], f"m_slider{i + 1}": self.m_slider[i]})
        return p

    def with_declared_values(self, values: dict) -> "ThreeRPR":
        """A copy with the declared parameters ``values`` (name → SI value) set."""
        ch: dict = {}
        for k, v in values.items():
            if k[-1:].isdigit() and k[:-1] in ("fs", "fv", "I_leg", "m_slider"):
                vec = list(ch.get(k[:-1], getattr(self, k[:-1])))
                vec[int(k[-1]) - 1] = float(v)
                ch[k[:-1]] = tuple(vec)
            elif k in ("cx", "cy"):
                vec = list(ch.get("c", self._cm))
                vec[0 if k == "cx" else 1] = float(v)
                ch["c"] = tuple(vec)
            else:
                ch[k] = float(v)
        return self.replace(**ch)

    def replace(self, **changes) -> "ThreeRPR":
        """A copy with some fields changed (e.g. a perturbed model)."""
        return dataclasses.replace(self, **changes)

    #: base and platform joint coordinates, m (b1 = 0 is the platform's reference point)
    geometry_parameter_names: ClassVar[tuple] = ("A1x", "A1y", "A2x", "A2y", "A3x", "A3y",
                                                 "b2x", "b2y", "b3x", "b3y")

    def shifted(self, deltas: dict) -> "ThreeRPR":
        """A copy with joint coordinates shifted by ``deltas`` (name → m)."""
        unknown = set(deltas) - set(self.geometry_parameter_names)
        if unknown:
            raise InputError(f"unknown geometric values {sorted(unknown)}; expected some of "
                            f"{list(self.geometry_parameter_names)}")
        ch = {}
        for name, d in deltas.items():
            key, j = name[:2], 0 if name[-1] == "x" else 1
            vec = list(ch.get(key, getattr(self, key)))
            vec[j] = float(vec[j]) + float(d)
            ch[key] = tuple(vec)
        return self.replace(**ch)

    def scaled(self, factors: dict) -> "ThreeRPR":
        """A copy with dynamic parameters multiplied by ``factors`` (name of
        :attr:`dynamic_parameter_names` → factor). ``Izz`` left at None follows the
        plate formula, so scaling ``m`` alone scales it too; scaling ``Izz`` fixes it to
        the scaled value."""
        unknown = set(factors) - set(self.dynamic_parameter_names)
        if unknown:
            raise InputError(f"unknown dynamic parameters {sorted(unknown)}; expected some of "
                            f"{list(self.dynamic_parameter_names)}")
        ch = {}
        for name, f in factors.items():
            if not (np.isscalar(f) and np.isfinite(f)):
                raise InputError(f"factor for {name} must be a finite number, got {f!r}")
            f = float(f)
            if name == "Izz":
                ch["Izz"] = self._Izz * f
            elif name == "m":
                ch["m"] = self.m * f
            else:
                key, j = name[:-1], int(name[-1]) - 1
                vec = list(ch.get(key, getattr(self, key)))
                vec[j] = float(vec[j]) * f
                ch[key] = tuple(vec)
        return self.replace(**ch)

    # ------------------------------------------------------------------ geometry
    @property
    def x_weights(self) -> np.ndarray:
        """(1, 1, L_c): metres per unit of (x, y, φ); L_c (m) is the RMS distance of the
        platform joints from the centroid of the triangle B1 B2 B3."""
        return np.array([1.0, 1.0, self._Lc])

    @property
    def characteristic_length(self) -> float:
        """L_c, m (see :attr:`x_weights`)."""
        return self._Lc

    @property
    def base_points(self) -> np.ndarray:
        """(3, 2) m — A1, A2, A3."""
        return self._A.copy()

    @property
    def platform_joints(self) -> np.ndarray:
        """(3, 2) m — b_1 = 0, b_2, b_3 in the platform frame."""
        return self._b.copy()

    def platform_points(self, x) -> np.ndarray:
        """World positions p_i = (x, y) + R(φ) b_i, shape (..., 3, 2) m, of x (..., 3)."""
        x = np.asarray(x, float)
        r = np.einsum("...ij,kj->...ki", _rot(x[..., 2]), self._b)
        return x[..., None, :2] + r

    def link_polylines(self, x, qa=None, qd=None) -> list:
        """The three legs A_i → p_i, then the platform triangle p1 p2 p3 p1, m."""
        p = self.platform_points(np.asarray(x, float))
        return [np.array([self._A[i], p[i]]) for i in range(3)] + [np.vstack([p, p[:1]])]

    def fixed_points(self) -> np.ndarray:
        return self._A.copy()

    def leg_vectors(self, x) -> np.ndarray:
        """e_i = p_i − A_i, shape (..., 3, 2) m."""
        return self.platform_points(x) - self._A

    def leg_lengths(self, x) -> np.ndarray:
        """|e_i|, shape (..., 3) m (any pose, in the strokes or not)."""
        return np.linalg.norm(self.leg_vectors(x), axis=-1)

    def branch_distance(self, x1, x2) -> float:
        """‖W (x1 − x2)‖ with φ wrapped to (−π, π], W = :attr:`x_weights` (m)."""
        dx = np.asarray(x1, float) - np.asarray(x2, float)
        dx = np.array([dx[0], dx[1], _wrap(dx[2])])
        return float(np.linalg.norm(dx * self.x_weights))

    def in_workspace(self, x, margin: float = 0.0) -> np.ndarray:
        """Whether poses x (..., 3) have every ρ_i in [rho_min + margin, rho_max − margin]
        (``margin`` in m); bool array (...,)."""
        rho = self.leg_lengths(x)
        return np.all((rho >= self.rho_min + margin) & (rho <= self.rho_max - margin), axis=-1)

    def igm(self, x, working_mode) -> np.ndarray:
        """Inverse geometric model ρ_i = |p_i − A_i|, qa (3,) m, for x (3,) (m, m, rad).

        Raises ``ValueError`` if x is not finite, a leg is out of its stroke, or the
        working mode is not (1, 1, 1).
        """
        x = check_finite("x", x, (3,))
        _check_wm("working_mode", working_mode)
        rho = self.leg_lengths(x)
        if not np.all((rho >= self.rho_min) & (rho <= self.rho_max)):
            raise InputError(f"pose x={x.tolist()} is outside the workspace of this 3-RPR: leg "
                            f"lengths {rho.tolist()} m, the stroke is [{self.rho_min}, "
                            f"{self.rho_max}] m")
        return rho

    def passive(self, x, qa) -> np.ndarray:
        """qd = θ (3,) rad: the absolute angle of each leg at its base, atan2 of e_i."""
        e = self.leg_vectors(check_finite("x", x, (3,)))
        return np.arctan2(e[:, 1], e[:, 0])

    def closures(self, x, qa, qd):
        """Distance-like loop-closure residuals, m: (|e_i| − ρ_i (3,), e_i·u⊥(θ_i) (3,)),
        zero on the manifold of h, h_a (module docstring)."""
        x, qa, qd = (np.asarray(v, float) for v in (x, qa, qd))
        if x.shape == qa.shape == qd.shape == (3,):
            # one configuration (the DGM rule's Newton iterates): the same arithmetic in
            # scalars, without the stacking and einsum of the array path
            c, s = math.cos(x[2]), math.sin(x[2])
            h, h_a = np.empty(3), np.empty(3)
            for i in range(3):
                bx, by = self._b[i]
                ex = x[0] + c * bx - s * by - self._A[i, 0]
                ey = x[1] + s * bx + c * by - self._A[i, 1]
                h[i] = math.hypot(ex, ey) - qa[i]
                h_a[i] = ey * math.cos(qd[i]) - ex * math.sin(qd[i])
            return h, h_a
        e = self.leg_vectors(x)
        return np.linalg.norm(e, axis=-1) - qa, np.sum(e * _uperp(qd), axis=-1)

    def working_mode(self, x, qa) -> tuple[int, int, int]:
        """(1, 1, 1): the IGM is unique."""
        return (1, 1, 1)

    # ------------------------------------------------------------------ direct model
    def _elimination(self, phi, qa):
        """For orientations φ (P,): the legs-2,3-minus-leg-1 system M X = k, linear in the
        position X of B1, by Cramer's rule X = N/D, and G = F D² = |N − D A1|² − ρ1² D²
        with F = |X − A1|² − ρ1² the leg-1 residual. Returns (G, D, N, Gscale) with
        N (P, 2) and Gscale = |N − D A1|² + ρ1² D² (the size of G's terms)."""
        rho = np.asarray(qa, float)
        r = np.einsum("...ij,kj->...ki", _rot(phi), self._b)               # (P, 3, 2)
        w = r - self._A                                                    # |X + w_i| = ρ_i
        M = 2.0 * (w[..., 1:, :] - w[..., :1, :])                          # (P, 2, 2)
        k = (rho[1:] ** 2 - rho[0] ** 2 - np.sum(w[..., 1:, :] ** 2, -1)
             + np.sum(w[..., :1, :] ** 2, -1))                             # (P, 2)
        D = M[..., 0, 0] * M[..., 1, 1] - M[..., 0, 1] * M[..., 1, 0]
        N = np.stack([k[..., 0] * M[..., 1, 1] - k[..., 1] * M[..., 0, 1],
                      M[..., 0, 0] * k[..., 1] - M[..., 1, 0] * k[..., 0]], -1)
        V = N - D[..., None] * self._A[0]
        G = np.sum(V**2, -1) - rho[0] ** 2 * D**2
        return G, D, N, np.sum(V**2, -1) + rho[0] ** 2 * D**2

    def _closure_h(self, x, qa):
        e = self.leg_vectors(x)
        return 0.5 * (np.sum(e * e, -1) - np.asarray(qa, float) ** 2), e

    def _A_matrix(self, x):
        e = self.leg_vectors(x)
        r = e + self._A - np.asarray(x, float)[..., None, :2]
        return np.concatenate([e, _cross(r, e)[..., None]], axis=-1)

    def _newton(self, x, qa, iters):
        """Gauss–Newton on the closures h(x, qa) = 0 in x with backtracking (least squares
        where A is singular). Returns the last iterate."""
        x = np.array(x, float)
        h, _ = self._closure_h(x, qa)
        f = h @ h
        for _ in range(iters):
            if f == 0.0:
                break
            step = np.linalg.lstsq(self._A_matrix(x), -h, rcond=None)[0]
            t = 1.0
            while t > 1e-6:
                xn = x + t * step
                hn, _ = self._closure_h(xn, qa)
                fn = hn @ hn
                if fn < f:
                    break
                t *= 0.5
            else:
                break
            x, h, f = xn, hn, fn
            if np.linalg.norm(step * self.x_weights) * t < 1e-16 * self._scale:
                break
        return x

    def _least_squares(self, x0, qa):
        """argmin_x Σ h_i(x, qa)² from x0 (Levenberg–Marquardt, scipy): the pose used by
        ``dgm(..., clip=True)`` when qa cannot be assembled. At a minimum with h ≠ 0,
        Aᵀ h = 0, so A is singular: the pose is type 2 singular."""
        from scipy.optimize import least_squares

        res = least_squares(lambda x: self._closure_h(x, qa)[0], np.asarray(x0, float),
                            jac=self._A_matrix, method="lm", x_scale=1.0 / self.x_weights,
                            ftol=1e-15, xtol=1e-15, gtol=1e-15, max_nfev=2000)
        return res.x

    def _positions_at(self, phi, qa, D, N):
        """Candidate B1 positions at orientation φ: Cramer's X = N/D, or, when D is small
        (the linear system nearly singular, where two poses can share one φ), both
        intersections of the leg-1 and leg-2 circles."""
        if abs(D) > 1e-6 * self._scale**2:
            return [N / D]
        r = _rot(phi) @ self._b.T                                          # (2, 3)
        C = self._A - r.T                                                  # circle centres
        d = C[1] - C[0]
        dist = np.linalg.norm(d)
        if dist == 0.0:
            return [C[0] + qa[0] * np.array([1.0, 0.0])]
        e = d / dist
        a = (qa[0] ** 2 - qa[1] ** 2 + dist**2) / (2 * dist)
        hh = np.sqrt(max(qa[0] ** 2 - a**2, 0.0))
        return [C[0] + a * e + s * hh * _E(e) for s in (1.0, -1.0)]

    def dgm_branches(self, qa) -> np.ndarray:
        """Every real solution of the direct geometric model at ``qa``.

        Method (at most six solutions): for fixed φ, the leg-2 and leg-3 closures minus the
        leg-1 closure are linear in the position X of B1, so Cramer's rule gives X(φ) =
        N(φ)/D(φ); substituted in leg 1 it gives G(φ) = F(φ) D(φ)² = |N − D A1|² − ρ1² D²
        = 0, a trigonometric polynomial of degree ≤ 3 in φ (its e^{±4iφ} terms cancel),
        i.e. a polynomial of degree 6 in z = e^{iφ} (the classical sextic). Its exact
        Fourier coefficients come from 16 equispaced samples by FFT (aliasing-free up to
        degree 7). Real poses are its roots on the unit circle: every root within 1e-3 of
        it is taken (near a fold two real roots move off the circle by ~√eps), X is
        recovered by Cramer's rule — where D is small the linear system is nearly singular
        and two poses can share one φ (G then has the double root of D², located to only
        ~√eps), so both intersections of the leg-1 and leg-2 circles are taken instead —
        and each pose is polished by Gauss–Newton on the three closures h_i. A candidate is kept only when every leg
        length then matches ρ to 1e-9 relative, which discards complex roots and
        spurious ones; candidates polishing onto the same pose (1e-8 m, weighted) are
        merged (a double root, on the type 2 locus).

        This avoids the tan(φ/2) substitution (no special case at φ = π) and a dense
        scan; it is checked against an independent scan in the tests.

        Parameters
        ----------
        qa : (3,) m — leg lengths, > 0 (not required to lie in the stroke).

        Returns
        -------
        (k, 3) array of poses (x, y, φ) (m, m, rad), 0 <= k <= 6, φ in (−π, π],
        sorted by φ.

        Raises
        ------
        ValueError if qa is not three finite positive lengths, or if every φ solves the
        eliminant (a continuum of poses: an architecture singularity).
        """
        qa = check_finite("qa", qa, (3,))
        if np.any(qa <= 0):
            raise InputError(f"qa must be positive leg lengths in m, got {qa.tolist()}")
        nfft = 16
        phis = 2 * np.pi * np.arange(nfft) / nfft
        Gs, _, _, Gscale = self._elimination(phis, qa)
        F = np.fft.fft(Gs) / nfft                      # G(φ) = Σ g_k e^{ikφ}, g_k = F[k mod n]
        g = np.array([F[k % nfft] for k in range(4, -5, -1)])               # g_4 … g_-4
        gmax = np.max(np.abs(g))
        if gmax <= 1e-13 * np.max(Gscale):
            raise InputError(f"qa={qa.tolist()} m: every orientation solves the direct "
                            "geometric model (a continuum of poses)")
        keep = np.abs(g) > 1e-12 * gmax
        first, last = np.flatnonzero(keep)[[0, -1]]
        poly = g[first:last + 1]                       # z^4 G(z) without the zero roots/inf
        roots = np.roots(poly) if len(poly) > 1 else np.array([])
        cand = roots[np.abs(np.abs(roots) - 1.0) < 1e-3]
        tol = self._DGM_TOL * float(np.max(qa))
        out = []
        for z in cand:
            phi = float(np.angle(z))
            _, D, N, _ = self._elimination(np.array([phi]), qa)
            for X in self._positions_at(phi, qa, float(D[0]), N[0]):
                x = self._newton(np.array([X[0], X[1], phi]), qa, self._DGM_ITERS)
                if np.max(np.abs(self.leg_lengths(x) - qa)) > tol:
                    continue
                x[2] = _wrap(x[2])
                if all(self.branch_distance(x, y) > 1e-8 * self._scale for y in out):
                    out.append(x)
        if not out:
            return np.zeros((0, 3))
        out = np.array(out)
        return out[np.argsort(out[:, 2])]

    def dgm(self, qa, assembly_mode=None, previous=None, clip: bool = False) -> np.ndarray:
        """Direct geometric model: platform x (3,) for leg lengths qa (3,).

        Parameters
        ----------
        qa : (3,) m.
        assembly_mode : +1/−1 (the sign of :meth:`type2_indicator`, the side of the type 2
            locus), or None to take the branch nearest ``previous`` (continuity).
            With both, the branch of that sign nearest ``previous``; with only the mode,
            the first such branch by φ.
        previous : (3,) (m, m, rad), optional — a previous estimate; distances are
            :meth:`branch_distance` (φ wrapped, weighted by :attr:`x_weights`).
        clip : if True and qa cannot be assembled (a noisy reading near a type 2
            singularity), return the least-squares pose argmin Σ h_i² of the closures
            (Levenberg–Marquardt, i.e. damped Gauss–Newton, from ``previous``) instead of
            raising. At that minimum Aᵀh = 0 with h ≠ 0, so A is singular: a type 2 pose.

        Raises
        ------
        ValueError naming qa when no pose exists (and not ``clip``), when ``clip`` needs a
        ``previous`` that is not given, when no branch has ``assembly_mode``, or when
        neither ``assembly_mode`` nor ``previous`` is given.
        """
        qa = check_finite("qa", qa, (3,))
        if assembly_mode is not None and assembly_mode not in (-1, 1):
            raise InputError(f"assembly_mode must be +1, -1 or None, got {assembly_mode!r}")
        if previous is not None:
            previous = check_finite("previous", previous, (3,))
        elif assembly_mode is None:
            raise InputError("dgm needs an assembly_mode (+1/-1) or a previous estimate")
        branches = self.dgm_branches(qa)
        if len(branches) == 0:
            if not clip:
                raise InputError(f"qa={qa.tolist()} m cannot be assembled (no real DGM "
                                "solution)")
            if previous is None:
                raise InputError(f"qa={qa.tolist()} m cannot be assembled and clip=True needs "
                                "a previous estimate to start the least-squares pose from")
            return self._least_squares(previous, qa)
        if assembly_mode is not None:
            keep = [b for b in branches if self.assembly_mode(b, qa) == assembly_mode]
            if not keep:
                raise InputError(f"no assembly mode {assembly_mode!r} at qa={qa.tolist()} m")
            branches = np.asarray(keep)
            if previous is None:
                return branches[0]
        d = [self.branch_distance(b, previous) for b in branches]
        return branches[int(np.argmin(d))]

    def dgm_consistent(self, qa, previous):
        """``(x, qa_used)`` — see :meth:`Mechanism.dgm_consistent`.

        The branch reached from ``previous`` by damped Gauss–Newton on the closures h_i
        (the branch in whose basin the prediction lies); ``qa_used`` is qa when the closures
        are zeroed (relative residual |h_i|/ρ_i² ≤ 1e-9). When they are not: a residual
        within ``NEAR_ASSEMBLY`` means a noisy reading next to a fold, where the local
        pair of DGM solutions has vanished — the local least-squares pose (type 2 singular)
        is kept with its own leg lengths as ``qa_used`` (jumping to a far branch would
        leave the estimator there); a larger one means Gauss–Newton stopped at a spurious
        minimum — the real branch nearest ``previous`` is taken. The compiled twin applies
        the same rule (finding the branches by scanning the eliminant).
        """
        qa = check_finite("qa", qa, (3,))
        previous = check_finite("previous", previous, (3,))
        x = self._newton(previous, qa, 50)
        if not np.all(np.isfinite(x)):
            raise InputError(f"qa={qa.tolist()} m: no consistent pose near {previous.tolist()}")
        h, _ = self._closure_h(x, qa)
        residual = np.max(np.abs(h) / np.maximum(qa**2, 1e-300))
        if residual <= 1e-9:
            return x, qa
        if residual > self.NEAR_ASSEMBLY:
            # Gauss–Newton stopped at a local minimum that is no assembly: the real branch
            # nearest the prediction, when there is one
            branches = self.dgm_branches(qa)
            if len(branches):
                d = [self.branch_distance(b, previous) for b in branches]
                return branches[int(np.argmin(d))], qa
        return x, self.leg_lengths(x)

    # ------------------------------------------------------------------ singularities
    def _indicator(self, x) -> np.ndarray:
        """det of A with its φ column divided by L_c, over the product of its row norms,
        for poses x (..., 3); in [−1, 1] (Hadamard), 0 on the type 2 locus."""
        A = self._A_matrix(np.asarray(x, float)) / self.x_weights
        nr = np.prod(np.linalg.norm(A, axis=-1), axis=-1)
        det = np.linalg.det(A)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(nr > 0, det / np.where(nr > 0, nr, 1.0), 0.0)

    def type2_indicator(self, x, qa) -> float:
        """Signed, normalised det A at (x, qa) ∈ [−1, 1]: rows of A are the Plücker
        coordinates (e_i, (r_i × e_i)/L_c) of the leg lines, so it vanishes exactly when
        the three lines are concurrent or parallel (type 2). Depends on x only."""
        x = check_finite("x", x, (3,))
        check_finite("qa", qa, (3,))
        return float(self._indicator(x))

    def singularity_indicator(self, x, working_mode) -> np.ndarray:
        """:meth:`type2_indicator` of poses x (..., 3), NaN where a leg is out of its
        stroke."""
        _check_wm("working_mode", working_mode)
        x = np.asarray(x, float)
        s = self._indicator(x)
        return np.where(self.in_workspace(x), s, np.nan)

    def type1_margin(self, x, qa) -> float:
        """Dimensionless distance to the stroke limits (the 3-RPR's type 1 boundary;
        B = −diag(ρ) is otherwise regular): min over legs of min(ρ − rho_min,
        rho_max − ρ) / (½ (rho_max − rho_min)), in [0, 1]: 1 at mid-stroke, 0 on (or
        beyond) a limit."""
        qa = check_finite("qa", qa, (3,))
        half = 0.5 * (self.rho_max - self.rho_min)
        m = np.min(np.minimum(qa - self.rho_min, self.rho_max - qa)) / half
        return float(np.clip(m, 0.0, 1.0))

    def nearest_singular(self, p, working_mode):
        """Nearest type 2 pose to p (3,) in the weighted metric of :attr:`x_weights`.

        The type 2 surface is det A = 0 over the whole pose space (the leg lines exist for
        any pose; stroke limits are not imposed, so check :meth:`in_workspace` if needed).
        Start: the first sign change of the indicator along 26 rays from p (the directions
        of the cube's faces, edges and corners in weighted coordinates), refined by brentq;
        then SLSQP minimises ‖W (x − p)‖² subject to the indicator being 0 from the three
        nearest starts. A result is accepted only when it lies on the surface
        (|indicator| < 1e-10) and is no farther than its start.

        Returns
        -------
        (x_s (3,), distance m) — φ of x_s is p's φ plus the offset (not wrapped).

        Raises
        ------
        ValueError if p is not finite, the working mode is not (1, 1, 1), or no type 2
        pose is found within the search radius.
        """
        from scipy.optimize import brentq, minimize

        p = check_finite("p", p, (3,))
        _check_wm("working_mode", working_mode)
        W = self.x_weights

        def s_of(y):
            return float(self._indicator(p + np.asarray(y) / W))

        if s_of(np.zeros(3)) == 0.0:
            return p.copy(), 0.0
        dirs = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1)
                         if (i, j, k) != (0, 0, 0)], float)
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        x0, x1, y0, y1 = self.bounding_box(pad=0.0)
        R = float(np.hypot(x1 - x0, y1 - y0) + np.pi * self._Lc)
        t = np.linspace(0.0, R, 401)
        Y = t[None, :, None] * dirs[:, None, :]                           # (26, 401, 3)
        S = self._indicator(p + Y / W)
        seeds = []
        for k in range(len(dirs)):
            idx = np.flatnonzero(np.sign(S[k, :-1]) * np.sign(S[k, 1:]) <= 0)
            if idx.size == 0:
                continue
            i = idx[0]
            if S[k, i + 1] == 0.0:
                tk = t[i + 1]
            else:
                tk = brentq(lambda tt: s_of(tt * dirs[k]), t[i], t[i + 1], xtol=1e-13 * R)
            seeds.append(tk * dirs[k])
        if not seeds:
            raise InputError(f"no type 2 pose found within {R:.3g} m (weighted) of p={p.tolist()}")
        seeds = sorted(seeds, key=np.linalg.norm)
        h = 1e-7 * self._scale
        steps = np.vstack([np.eye(3), -np.eye(3)]) * h

        def s_jac(y):
            v = self._indicator(p + (np.asarray(y) + steps) / W)
            return ((v[:3] - v[3:]) / (2 * h))[None, :]

        best = seeds[0]
        for y0 in seeds[:3]:
            res = minimize(lambda y: y @ y, y0, jac=lambda y: 2 * y, method="SLSQP",
                           constraints=[{"type": "eq", "fun": s_of, "jac": s_jac}],
                           options={"ftol": 1e-12 * (y0 @ y0), "maxiter": 100})
            y = res.x
            if abs(s_of(y)) < 1e-10 and y @ y <= y0 @ y0 and y @ y < best @ best:
                best = y
        return p + best / W, float(np.linalg.norm(best))

    # ------------------------------------------------------------------ workspace
    def bounding_box(self, pad: float = 0.005):
        """(xmin, xmax, ymin, ymax) m — a box containing every reachable position of B1:
        the intersection of the boxes of the discs |B1 − A_i| <= rho_max + |b_i|,
        padded by ``pad`` m."""
        R = self.rho_max + np.linalg.norm(self._b, axis=1)
        lo = np.max(self._A - R[:, None], axis=0)
        hi = np.min(self._A + R[:, None], axis=0)
        return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad

    def workspace_slice(self, phi, n: int = 200):
        """Constant-orientation workspace slice: (X, Y, S), each (n, n), over
        :meth:`bounding_box`; S is the type 2 indicator at (X, Y, phi), NaN where a leg is
        out of its stroke. ``phi`` in rad."""
        phi = float(check_finite("phi", phi, ()))
        if int(n) != n or n < 2:
            raise InputError(f"n must be an integer >= 2, got {n!r}")
        x0, x1, y0, y1 = self.bounding_box()
        X, Y = np.meshgrid(np.linspace(x0, x1, int(n)), np.linspace(y0, y1, int(n)))
        S = self.singularity_indicator(np.stack([X, Y, np.full_like(X, phi)], -1),
                                       self.working_mode_default)
        return X, Y, S

    def type2_curves(self, phi, n: int = 200) -> list[np.ndarray]:
        """Type 2 locus in the workspace slice at orientation ``phi`` (rad): list of
        (k, 2) m curves of (x, y). Level set 0 of :meth:`workspace_slice` (contourpy),
        each vertex then refined onto the locus by Newton steps along the gradient at
        fixed φ."""
        import contourpy

        X, Y, S = self.workspace_slice(phi, n)
        if not np.any(np.isfinite(S)):
            return []
        gen = contourpy.contour_generator(X, Y, np.ma.masked_invalid(S))
        return [self._refine_to_locus(np.asarray(line), float(phi))
                for line in gen.lines(0.0) if len(line) >= 2]

    def _refine_to_locus(self, pts, phi, iters: int = 4):
        h = 1e-7
        wm = self.working_mode_default

        def s(q):
            return self.singularity_indicator(np.column_stack([q, np.full(len(q), phi)]), wm)

        for _ in range(iters):
            sv = s(pts)
            gx = (s(pts + [h, 0]) - s(pts - [h, 0])) / (2 * h)
            gy = (s(pts + [0, h]) - s(pts - [0, h])) / (2 * h)
            g2 = gx**2 + gy**2
            ok = np.isfinite(sv) & np.isfinite(g2) & (g2 > 0)
            step = np.zeros_like(pts)
            step[ok, 0] = sv[ok] * gx[ok] / g2[ok]
            step[ok, 1] = sv[ok] * gy[ok] / g2[ok]
            pts = pts - step
        return pts

    # ------------------------------------------------------------------ kinematics
    def first_order(self, x, qa, qd):
        """(A, B, Jx, Ja, Jd) of eqs. (1), (2): the velocity-independent part of
        :meth:`kinematics`."""
        x, qa, qd = (np.asarray(a, float) for a in (x, qa, qd))
        e = self.leg_vectors(x)
        r = e + self._A - x[:2]
        ut, upt = _u(qd), _uperp(qd)
        A = np.column_stack([e, _cross(r, e)])
        B = -np.diag(qa)
        Jx = np.column_stack([upt, np.sum(r * ut, axis=1)])
        return A, B, Jx, np.zeros((3, 3)), np.diag(np.sum(e * ut, axis=1))

    def kinematics(self, s: State) -> Kinematics:
        """A, B, Jx, Ja, Jd, b, d of the closures in the module docstring (eqs. 1, 2,
        26, 27). With ė_i = v + φ̇ E r_i (v the velocity of B1, E the +90° rotation):
        b_i = |ė_i|² − φ̇² e_i·r_i − ρ̇_i² and
        d_i = −φ̇² r_i·u⊥(θ_i) − 2 θ̇_i ė_i·u(θ_i) − θ̇_i² e_i·u⊥(θ_i)."""
        A, B, Jx, Ja, Jd = self.first_order(s.x, s.qa, s.qd)
        x = np.asarray(s.x, float)
        e = A[:, :2]
        r = e + self._A - x[:2]
        w = float(s.x_dot[2])
        edot = np.asarray(s.x_dot, float)[:2] + w * _E(r)
        th_dot = np.asarray(s.qd_dot, float)
        ut, upt = _u(s.qd), _uperp(s.qd)
        b = (np.sum(edot * edot, axis=1) - w**2 * np.sum(e * r, axis=1)
             - np.asarray(s.qa_dot, float) ** 2)
        d = (-w**2 * np.sum(r * upt, axis=1) - 2 * th_dot * np.sum(edot * ut, axis=1)
             - th_dot**2 * np.sum(e * upt, axis=1))
        return Kinematics(A=A, B=B, Jx=Jx, Ja=Ja, Jd=Jd, b=b, d=d)

    # ------------------------------------------------------------------ dynamics
    def friction(self, qa_dot, coulomb_velocity: float = 0.0) -> np.ndarray:
        """Actuator friction fs·sign(ρ̇) + fv·ρ̇ (eq. 58 style), N, shape (3,); with
        ``coulomb_velocity`` v_c > 0 (m/s) the sign is regularised as tanh(ρ̇/v_c) (plants)."""
        qa_dot = np.asarray(qa_dot, float)
        shape = np.sign(qa_dot) if coulomb_velocity == 0 else np.tanh(qa_dot / coulomb_velocity)
        return np.asarray(self.fs) * shape + np.asarray(self.fv) * qa_dot

    def dynamics(self, s: State) -> Dynamics:
        """Lagrangian terms of eqs. (9)–(11) in a horizontal plane (no gravity).

        Kinetic energy: the platform, T_p = ½ m |v_G|² + ½ Izz φ̇² with
        v_G = v + φ̇ E r_c, r_c = R(φ) c; each leg, ½ I_leg θ̇² + ½ m_slider (ρ̇² + ρ² θ̇²).
        Hence ``Mx = [[m I₂, m E r_c], [m (E r_c)ᵀ, Izz + m |c|²]]``, ``cx = (−m φ̇² r_c, 0)``;
        ``Ma = [diag(m_slider) 0]``, ``ca = friction − m_slider ρ θ̇²``;
        ``Md = [0 diag(I_leg + m_slider ρ²)]``, ``cd = 2 m_slider ρ ρ̇ θ̇``. (This energy has
        no ρ̇ θ̇ cross term, so the q̈a block of Md is zero; the legs couple the actuated
        and passive joints through cd and, once q̈d is eliminated with eq. (27), through
        Md Jd⁻¹ Jx.)
        """
        rho = np.asarray(s.qa, float)
        rho_dot = np.asarray(s.qa_dot, float)
        th_dot = np.asarray(s.qd_dot, float)
        ms = np.asarray(self.m_slider, float)
        Il = np.asarray(self.I_leg, float)
        Ma = np.zeros((3, 6))
        Ma[:, :3] = np.diag(ms)
        ca = self.friction(rho_dot) - ms * rho * th_dot**2
        Md = np.zeros((3, 6))
        Md[:, 3:] = np.diag(Il + ms * rho**2)
        cd = 2 * ms * rho * rho_dot * th_dot
        rc = _rot(float(s.x[2])) @ self._cm
        m = self.m
        Erc = _E(rc)
        Mx = np.zeros((3, 3))
        Mx[:2, :2] = m * np.eye(2)
        Mx[:2, 2] = Mx[2, :2] = m * Erc
        Mx[2, 2] = self._Izz + m * self._cm @ self._cm
        w = float(s.x_dot[2])
        cx = np.array([-m * w**2 * rc[0], -m * w**2 * rc[1], 0.0])
        return Dynamics(Ma=Ma, ca=ca, Md=Md, cd=cd, Mx=Mx, cx=cx)
