"""Planar five-bar mechanism (paper sec. 4, Fig. 3) on the generic interface.

Leg i ∈ {1, 2}: an actuated revolute joint at the base point A_i1 (absolute angle q_i1),
a proximal link of length l_i1 to the elbow A_i2, a distal link of length l_i2 to the
end-effector A_i3 = x. Passive joints with dynamics ``qd = (q12, q22)``: the distal angle
relative to the proximal link, so the distal link points at θ_i = q_i1 + q_i2.

Loop closures (one pair per leg)::

    h_i   = ½ (|r_i|² − l_i2²) = 0,        r_i = x − A_i2(q_i1)        → A, B, b
    h_a,i = r_iᵀ u⊥(q_i1 + q_i2) = 0                                    → Jx, Ja, Jd, d

with u(q) = (cos q, sin q), u⊥(q) = (−sin q, cos q). Every Jacobian below is the exact
partial derivative of these functions, valid off the constraint manifold as well.

Modes
-----
* working mode ρ = (ρ_1, ρ_2), ρ_i = sign((x − A_i1) × (A_i2 − A_i1)): the elbow of leg i
  on the left (+1) or right (−1) of the line from its base to the end-effector.
  IGM: q_i1 = atan2(x − A_i1) + ρ_i γ_i.
* assembly mode μ = sign(r_1 × r_2): sign of the sine of the angle between the distal
  links. Type 2 singularity ⇔ r_1 × r_2 = 0 (distal links aligned).
* type 1 singularity of leg i ⇔ u(q_i1) × r_i = 0 (proximal and distal aligned), the
  boundary of the leg's annulus |l_i1 − l_i2| ≤ |x − A_i1| ≤ l_i1 + l_i2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pkmcross.core.checks import real, real_array
from pkmcross.core.errors import InputError
from pkmcross.model.robots.five_bar.declaration import DECLARATION
from pkmcross.model.mechanism import (Dynamics, Kinematics, Mechanism, State, check_finite,
                                      kernel_direction)

__all__ = ["FiveBar"]


def _u(q):
    return np.stack([np.cos(q), np.sin(q)], axis=-1)


def _uperp(q):
    return np.stack([-np.sin(q), np.cos(q)], axis=-1)


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _mode_pair(name, value) -> tuple[int, int]:
    try:
        vals = tuple(int(v) for v in np.atleast_1d(value))
        ok = len(vals) == 2 and all(v in (-1, 1) for v in vals) and all(
            float(v) == iv for v, iv in zip(np.atleast_1d(value), vals))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise InputError(f"{name} must be a pair of ±1 (one per leg), got {value!r}")
    return vals


def _sign_pm(name, value) -> int:
    if value not in (-1, 1):
        raise InputError(f"{name} must be +1 or -1, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class FiveBar(Mechanism):
    """A five-bar with every geometric and dynamic value a parameter (SI units).

    Parameters
    ----------
    A11, A21 : (2,) m — base joint positions of legs 1 and 2.
    l11, l21 : m — proximal link lengths; l12, l22 : m — distal link lengths.
    zz11, zz21 : kg·m² — grouped inertia of each proximal link about its base axis (eq. 57).
    m3 : kg — point mass grouped at the end-effector (eq. 56).
    fs : (2,) N·m — Coulomb friction multiplying sign(q̇_i1) (eq. 58).
    foff : (2,) N·m — friction offset (eq. 58).
    fv : (2,) N·m·s/rad — viscous friction (not in the identified model; default 0).
    m12, m22 : kg — distal link masses (the identified model neglects them; default 0),
    c12, c22 : m — distance from the elbow to each distal link's centre of mass,
    I12, I22 : kg·m² — distal link inertias about their centre of mass.
    working_mode_default : pair of ±1 — the working mode presets and the CLI use.

    Examples
    --------
    >>> robot = FiveBar.ls2n()
    >>> qa = robot.igm([0.0, 0.15], robot.working_mode_default)
    >>> np.round(np.degrees(qa), 2)
    array([94.96, 85.04])
    >>> robot.assembly_mode([0.0, 0.15], qa), robot.assembly_mode([0.0, 0.02],
    ...     robot.igm([0.0, 0.02], robot.working_mode_default))
    (1, -1)
    """

    A11: tuple[float, float]
    A21: tuple[float, float]
    l11: float
    l12: float
    l21: float
    l22: float
    zz11: float = 0.0
    zz21: float = 0.0
    m3: float = 0.0
    fs: tuple[float, float] = (0.0, 0.0)
    foff: tuple[float, float] = (0.0, 0.0)
    fv: tuple[float, float] = (0.0, 0.0)
    m12: float = 0.0
    m22: float = 0.0
    c12: float = 0.0
    c22: float = 0.0
    I12: float = 0.0
    I22: float = 0.0
    working_mode_default: tuple[int, int] = (1, -1)
    n_dof: int = field(default=2, init=False)
    n_d: int = field(default=2, init=False)

    def __post_init__(self):
        base = real_array("A11", self.A11, (2,)), real_array("A21", self.A21, (2,))
        if np.linalg.norm(base[1] - base[0]) < 1e-9:
            raise InputError(f"base points A11={self.A11} and A21={self.A21} coincide; "
                            "they must be distinct")
        for name in ("l11", "l12", "l21", "l22"):
            real(name, getattr(self, name), lo=0.0, lo_open=True, what=" > 0 (a length in m)")
        for name in ("zz11", "zz21", "m3", "m12", "m22", "I12", "I22"):
            real(name, getattr(self, name), lo=0.0, what=" >= 0")
        real("m3", self.m3, lo=0.0, lo_open=True, what=" > 0 kg (the platform needs mass)")
        real("zz11", self.zz11, lo=0.0, lo_open=True, what=" > 0 kg·m²")
        real("zz21", self.zz21, lo=0.0, lo_open=True, what=" > 0 kg·m²")
        for name in ("fs", "foff", "fv"):
            real_array(name, getattr(self, name), (2,))
        if np.any(np.asarray(self.fs) < 0) or np.any(np.asarray(self.fv) < 0):
            raise InputError(f"fs and fv must be >= 0, got fs={self.fs!r}, fv={self.fv!r}")
        for name in ("c12", "c22"):
            real(name, getattr(self, name))
        _mode_pair("working_mode_default", self.working_mode_default)
        # derived arrays (description, not state): base points and lengths per leg
        object.__setattr__(self, "_base", np.array([base[0], base[1]]))
        object.__setattr__(self, "_l1", np.array([self.l11, self.l21], float))
        object.__setattr__(self, "_l2", np.array([self.l12, self.l22], float))
        # the two legs' annuli must overlap: otherwise no point is reachable by both
        d = float(np.linalg.norm(base[1] - base[0]))
        r1, R1 = abs(self.l11 - self.l12), self.l11 + self.l12
        r2, R2 = abs(self.l21 - self.l22), self.l21 + self.l22
        # ρ1 = |x − A11| must lie in [r1, R1] ∩ [d − R2, d + R2] ∩ [r2 − d, ∞)
        lo, hi = max(r1, d - R2, r2 - d), min(R1, d + R2)
        if lo >= hi:
            raise InputError(f"this five-bar has no workspace: with base distance {d:.6g} m "
                            f"(A11={tuple(self.A11)}, A21={tuple(self.A21)}) and links "
                            f"l11={self.l11}, l12={self.l12}, l21={self.l21}, l22={self.l22} m "
                            "no point is reachable by both legs")

    # ------------------------------------------------------------------ presets
    @classmethod
    def ls2n(cls, **overrides) -> "FiveBar":
        """The LS2N five-bar of paper sec. 4 (geometry inferred in DESIGN.md, base
        parameters of sec. 4.1, working mode of the experiment). Keyword arguments
        override any field."""
        p = dict(A11=(-0.059, 0.0), A21=(0.059, 0.0), l11=0.09, l12=0.09, l21=0.09,
                 l22=0.09, zz11=0.0133, zz21=0.0142, m3=0.537, fs=(0.345, 0.430),
                 foff=(0.0855, 0.0), working_mode_default=(1, -1))
        p.update(overrides)
        return cls(**p)

    def replace(self, **changes) -> "FiveBar":
        """A copy with some fields changed (e.g. a perturbed model)."""
        import dataclasses
        return dataclasses.replace(self, **changes)

    #: base joint coordinates and link lengths, m
    geometry_parameter_names = ("A11x", "A11y", "A21x", "A21y", "l11", "l12", "l21", "l22")

    #: the same robot declared (model/robots/five_bar/declaration.py), its parameters named
    #: one by one (fs11, fs21 for the vector fs): the names identification and model files use
    declaration = DECLARATION

    def declared_values(self) -> dict:
        """Every declared parameter → its value here (SI)."""
        return dict(A11x=self.A11[0], A11y=self.A11[1], A21x=self.A21[0], A21y=self.A21[1],
                    l11=self.l11, l12=self.l12, l21=self.l21, l22=self.l22, zz11=self.zz11,
                    zz21=self.zz21, m3=self.m3, fs11=self.fs[0], fs21=self.fs[1],
                    foff11=self.foff[0], foff21=self.foff[1], fv11=self.fv[0], fv21=self.fv[1],
                    m12=self.m12, m22=self.m22, c12=self.c12, c22=self.c22, I12=self.I12,
                    I22=self.I22)

    def with_declared_values(self, values: dict) -> "FiveBar":
        """A copy with the declared parameters ``values`` (name → SI value) set."""
        ch: dict = {}
        for k, v in values.items():
            if k[:-2] in ("fs", "foff", "fv") and k[-2:] in ("11", "21"):
                vec = list(ch.get(k[:-2], getattr(self, k[:-2])))
                vec[0 if k[-2:] == "11" else 1] = float(v)
                ch[k[:-2]] = tuple(vec)
            else:
                ch[k] = float(v)
        return self.replace(**ch)

    def shifted(self, deltas: dict) -> "FiveBar":
        """A copy with geometric values shifted by ``deltas`` (name → m)."""
        unknown = set(deltas) - set(self.geometry_parameter_names)
        if unknown:
            raise InputError(f"unknown geometric values {sorted(unknown)}; expected some of "
                            f"{list(self.geometry_parameter_names)}")
        ch = {}
        for name, d in deltas.items():
            d = float(d)
            if name[0] == "A":
                key, j = name[:3], 0 if name[-1] == "x" else 1
                vec = list(ch.get(key, getattr(self, key)))
                vec[j] = float(vec[j]) + d
                ch[key] = tuple(vec)
            else:
                ch[name] = getattr(self, name) + d
        return self.replace(**ch)

    #: the identified base parameters of sec. 4.1 first (the order trials perturb them in),
    #: then the ones the identified model leaves at zero; "fs11" is fs[0], "fs21" fs[1], …
    dynamic_parameter_names = ("zz11", "zz21", "m3", "fs11", "fs21", "foff11", "foff21",
                               "fv11", "fv21", "m12", "m22", "I12", "I22")

    def scaled(self, factors: dict) -> "FiveBar":
        """A copy with dynamic parameters multiplied by ``factors`` (name → factor)."""
        unknown = set(factors) - set(self.dynamic_parameter_names)
        if unknown:
            raise InputError(f"unknown dynamic parameters {sorted(unknown)}; expected some of "
                            f"{list(self.dynamic_parameter_names)}")
        ch = {}
        for name, f in factors.items():
            f = float(f)
            if name[:-2] in ("fs", "foff", "fv") and name[-2:] in ("11", "21"):
                key, j = name[:-2], 0 if name[-2:] == "11" else 1
                vec = list(ch.get(key, getattr(self, key)))
                vec[j] = vec[j] * f
                ch[key] = tuple(vec)
            else:
                ch[name] = getattr(self, name) * f
        return self.replace(**ch)

    # ------------------------------------------------------------------ geometry
    def elbows(self, qa) -> np.ndarray:
        """Elbow points A_i2, shape (..., 2 legs, 2), for qa (..., 2)."""
        qa = np.asarray(qa, float)
        return self._base + self._l1[:, None] * _u(qa)

    def link_polylines(self, x, qa, qd=None) -> list:
        """Each leg as base joint → elbow → end-effector, (3, 2) m."""
        P = self.elbows(qa)
        x = np.asarray(x, float)
        return [np.array([self._base[i], P[i], x]) for i in range(2)]

    def fixed_points(self) -> np.ndarray:
        return self._base.copy()

    def distal_vectors(self, x, qa) -> np.ndarray:
        """r_i = x − A_i2, shape (..., 2 legs, 2)."""
        return np.asarray(x, float)[..., None, :] - self.elbows(qa)

    def in_workspace(self, x, margin: float = 0.0) -> np.ndarray:
        """Whether points x (..., 2) are reachable by both legs (within ``margin`` m of
        the annulus boundaries counts as outside)."""
        x = np.asarray(x, float)
        r = np.linalg.norm(x[..., None, :] - self._base, axis=-1)
        return np.all((r <= self._l1 + self._l2 - margin)
                      & (r >= np.abs(self._l1 - self._l2) + margin), axis=-1)

    def igm_array(self, x, working_mode) -> np.ndarray:
        """Vectorised IGM: qa (..., 2) for x (..., 2); NaN where unreachable."""
        rho = np.array(_mode_pair("working_mode", working_mode), float)
        x = np.asarray(x, float)
        v = x[..., None, :] - self._base                       # (..., 2, 2)
        r = np.linalg.norm(v, axis=-1)
        with np.errstate(invalid="ignore", divide="ignore"):
            c = (self._l1**2 + r**2 - self._l2**2) / (2 * self._l1 * r)
            gamma = np.where(np.abs(c) <= 1.0, np.arccos(np.clip(c, -1, 1)), np.nan)
        return np.arctan2(v[..., 1], v[..., 0]) + rho * gamma

    def igm(self, x, working_mode) -> np.ndarray:
        """Inverse geometric model, qa (2,) rad, for x (2,) m in ``working_mode`` (pair of ±1).

        Raises ``ValueError`` if x is not finite, not reachable, or the mode is not ±1.
        """
        x = check_finite("x", x, (2,))
        _mode_pair("working_mode", working_mode)
        if not self.in_workspace(x):
            raise InputError(f"point x={x.tolist()} m is outside the workspace of this five-bar "
                            f"(each |x − A_i1| must lie in [|l_i1 − l_i2|, l_i1 + l_i2])")
        return self.igm_array(x, working_mode)

    def dgm(self, qa, assembly_mode=None, previous=None, clip: bool = False) -> np.ndarray:
        """Direct geometric model in closed form: x (2,) for qa (2,).

        Parameters
        ----------
        qa : (2,) rad.
        assembly_mode : +1/−1, or None to choose the branch nearest ``previous``
            (continuity with a previous estimate).
        previous : (2,) m, optional — used when ``assembly_mode`` is None.
        clip : if True and qa cannot be assembled (e.g. a noisy reading at a type 2
            singularity), return the type 2 point of the nearest assemblable qa (see
            :meth:`dgm_consistent`) instead of raising.
        """
        qa = check_finite("qa", qa, (2,))
        if assembly_mode is None:
            if previous is None:
                raise InputError("dgm needs an assembly_mode (+1/-1) or a previous estimate")
            previous = check_finite("previous", previous, (2,))
        else:
            _sign_pm("assembly_mode", assembly_mode)
        cands = self.dgm_branches(qa)
        if len(cands) == 0:
            P = self.elbows(qa)
            dist = np.linalg.norm(P[1] - P[0])
            if dist < 1e-12:
                raise InputError(f"qa={qa.tolist()} puts both elbows at one point: the "
                                "end-effector is undetermined")
            if not clip:
                raise InputError(f"qa={qa.tolist()} rad is not assemblable: the distal circles "
                                f"do not meet (elbow distance {dist:.6g} m)")
            return self.dgm_consistent(qa, P.mean(axis=0) if previous is None else previous)[0]
        if assembly_mode is None:
            return cands[int(np.argmin(np.linalg.norm(cands - previous, axis=1)))]
        if len(cands) == 1:
            return cands[0]
        return cands[0] if assembly_mode == 1 else cands[1]

    def closures(self, x, qa, qd):
        """Distance-like closure residuals (m): |r_i| − l_i2 and r_iᵀu⊥(θ_i) (zero on the
        manifold of the module docstring's h, h_a)."""
        x, qa, qd = (np.asarray(v, float) for v in (x, qa, qd))
        if x.shape == qa.shape == qd.shape == (2,):
            # one configuration (the DGM rule's Newton iterates call this thousands of times
            # a trajectory): the same arithmetic in scalars, 4x faster than the stacking
            h, h_a = np.empty(2), np.empty(2)
            for i in range(2):
                rx = x[0] - (self._base[i, 0] + self._l1[i] * math.cos(qa[i]))
                ry = x[1] - (self._base[i, 1] + self._l1[i] * math.sin(qa[i]))
                th = qa[i] + qd[i]
                h[i] = math.hypot(rx, ry) - self._l2[i]
                h_a[i] = ry * math.cos(th) - rx * math.sin(th)
            return h, h_a
        r = self.distal_vectors(x, qa)
        return np.linalg.norm(r, axis=-1) - self._l2, np.sum(r * _uperp(qa + qd), axis=-1)

    def dgm_consistent(self, qa, previous):
        """``(x, qa_used)`` — see :meth:`Mechanism.dgm_consistent`.

        When the distal circles do not meet (elbows too far apart or too close: a noisy
        reading at a type 2 singularity), qa is moved by the smallest step (Newton on the
        elbow distance, to rounding) to where they touch, and x is the touching point:
        a type 2 configuration. When both elbows coincide (the DGM is undetermined), x is
        the predicted point projected onto the circle the distal links allow.
        """
        qa = check_finite("qa", qa, (2,))
        previous = check_finite("previous", previous, (2,))
        l1, l2 = self.l12, self.l22
        P = self.elbows(qa)
        e = P[1] - P[0]
        dist = float(np.hypot(e[0], e[1]))
        if dist < 1e-12:
            if abs(l1 - l2) > 1e-12:
                raise InputError(f"qa={qa.tolist()} puts both elbows at one point and the "
                                "distal links differ in length: it cannot be assembled")
            v = previous - P[0]
            nv = np.linalg.norm(v)
            u = v / nv if nv > 0 else np.array([0.0, 1.0])
            return P[0] + l1 * u, qa
        if abs(l1 - l2) <= dist <= l1 + l2:
            cands = self.dgm_branches(qa)
            if len(cands):
                return cands[int(np.argmin(np.linalg.norm(cands - previous, axis=1)))], qa
        target = l1 + l2 if dist > l1 + l2 else abs(l1 - l2)
        q = qa.copy()
        for _ in range(12):
            P = self.elbows(q)
            e = P[1] - P[0]
            dist = float(np.hypot(e[0], e[1]))
            if dist < 1e-12:
                raise InputError(f"qa={qa.tolist()} cannot be projected onto an assemblable "
                                "configuration")
            e = e / dist
            if abs(dist - target) <= 1e-15 * target:
                break
            dP = self._l1[:, None] * _uperp(q)                 # ∂P_i/∂q_i1
            g = np.array([-e @ dP[0], e @ dP[1]])             # ∂dist/∂qa
            gg = g @ g
            if gg < 1e-24:
                raise InputError(f"qa={qa.tolist()} cannot be projected onto an assemblable "
                                "configuration")
            q = q - (dist - target) * g / gg
        P = self.elbows(q)
        e = P[1] - P[0]
        dist = float(np.hypot(e[0], e[1]))
        a = (l1**2 - l2**2 + dist**2) / (2 * dist)
        return P[0] + a * e / dist, q

    def dgm_branches(self, qa) -> np.ndarray:
        """Both DGM solutions at qa, (2, 2) ordered (+1, −1) by assembly mode; (1, 2) when
        the distal circles touch (a type 2 configuration); (0, 2) when qa cannot be
        assembled or puts both elbows at one point."""
        qa = check_finite("qa", qa, (2,))
        P = self.elbows(qa)
        e = P[1] - P[0]
        dist = np.linalg.norm(e)
        if dist < 1e-12:
            return np.zeros((0, 2))
        e = e / dist
        l1, l2 = self.l12, self.l22
        a = (l1**2 - l2**2 + dist**2) / (2 * dist)
        h2 = l1**2 - a**2
        if h2 < 0:
            return np.zeros((0, 2))
        base = P[0] + a * e
        if h2 == 0:
            return base[None, :]
        h = np.sqrt(h2)
        eperp = np.array([-e[1], e[0]])
        cands = np.array([base + h * eperp, base - h * eperp])
        # assembly_mode of each candidate, on the elbows already computed (the same arithmetic)
        r = cands[:, None, :] - P
        modes = np.where(_cross(r[:, 0], r[:, 1]) >= 0, 1, -1)
        return cands if modes[0] >= modes[1] else cands[::-1]

    def type2_indicator(self, x, qa) -> float:
        """(r_1 × r_2)/(l12 l22): the normalised det A (its rows are r_1, r_2)."""
        return float(self.assembly_indicator(x, qa))

    def passive(self, x, qa) -> np.ndarray:
        """qd = (q12, q22): distal angles relative to the proximal links, rad."""
        r = self.distal_vectors(x, qa)
        theta = np.arctan2(r[..., 1], r[..., 0])
        return np.asarray(theta - np.asarray(qa, float))

    def working_mode(self, x, qa) -> tuple[int, int]:
        """ρ_i = sign((x − A_i1) × (A_i2 − A_i1)) for each leg."""
        x = np.asarray(x, float)
        s = _cross(x - self._base, self.elbows(qa) - self._base)
        return tuple(int(v) for v in np.where(s >= 0, 1, -1))

    def assembly_mode(self, x, qa) -> int:
        """μ = sign(r_1 × r_2) (+1 or −1; +1 exactly on the locus)."""
        r = self.distal_vectors(x, qa)
        return 1 if _cross(r[0], r[1]) >= 0 else -1

    def assembly_indicator(self, x, qa) -> np.ndarray:
        """(r_1 × r_2)/(l12 l22): sine of the angle between the distal links."""
        r = self.distal_vectors(x, qa)
        return _cross(r[..., 0, :], r[..., 1, :]) / (self.l12 * self.l22)

    def singularity_indicator(self, x, working_mode) -> np.ndarray:
        """Type 2 indicator of points x (..., 2) in ``working_mode``: the assembly
        indicator at the IGM solution (NaN outside the workspace)."""
        return self.assembly_indicator(x, self.igm_array(x, working_mode))

    def type1_indicator(self, x, qa) -> np.ndarray:
        """Per leg, (u(q_i1) × r_i)/l_i2: sine of the angle between proximal and distal
        links, shape (..., 2). Zero at a type 1 (serial) singularity of that leg."""
        r = self.distal_vectors(x, qa)
        return _cross(_u(np.asarray(qa, float)), r) / self._l2

    def type1_margin(self, x, qa) -> float:
        """min over legs of |sin(angle between proximal and distal link)|."""
        return float(np.min(np.abs(self.type1_indicator(x, qa))))

    def distal_angles(self, x, qa) -> np.ndarray:
        """Absolute angles θ_i = q_i1 + q_i2 of the distal links, rad, shape (..., 2)."""
        r = self.distal_vectors(x, qa)
        return np.arctan2(r[..., 1], r[..., 0])

    def is_type2(self, x, qa, tol: float = 1e-3) -> bool:
        """|sin(angle between distal links)| < tol."""
        return bool(abs(self.assembly_indicator(x, qa)) < tol)

    def is_type1(self, x, qa, tol: float = 1e-3) -> bool:
        """Some leg has |sin(angle between its links)| < tol."""
        return bool(np.any(np.abs(self.type1_indicator(x, qa)) < tol))

    # ------------------------------------------------------------------ workspace curves
    def bounding_box(self, pad: float = 0.005):
        """(xmin, xmax, ymin, ymax) m of the reachable workspace, padded."""
        R = self._l1 + self._l2
        lo = np.max(self._base - R[:, None], axis=0)
        hi = np.min(self._base + R[:, None], axis=0)
        return lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad

    def grid(self, n: int = 400):
        """Regular grid over the bounding box: (X, Y) each (n, n)."""
        x0, x1, y0, y1 = self.bounding_box()
        return np.meshgrid(np.linspace(x0, x1, n), np.linspace(y0, y1, n))

    def type2_locus(self, working_mode, n: int = 400) -> list[np.ndarray]:
        """Type 2 singularity locus of ``working_mode`` as Cartesian curves, each (k, 2) m.

        Level set s(x) = 0 of :meth:`singularity_indicator` on an n×n grid, each vertex
        then refined onto s = 0 by Newton steps along the gradient.
        """
        import contourpy

        X, Y = self.grid(n)
        S = self.singularity_indicator(np.stack([X, Y], -1), working_mode)
        S = np.ma.masked_invalid(S)
        gen = contourpy.contour_generator(X, Y, S)
        curves = []
        for line in gen.lines(0.0):
            if len(line) >= 2:
                curves.append(self._refine_to_locus(np.asarray(line), working_mode))
        return curves

    def _refine_to_locus(self, pts, working_mode, iters: int = 4):
        h = 1e-7
        wm = working_mode
        for _ in range(iters):
            s = self.singularity_indicator(pts, wm)
            gx = (self.singularity_indicator(pts + [h, 0], wm)
                  - self.singularity_indicator(pts - [h, 0], wm)) / (2 * h)
            gy = (self.singularity_indicator(pts + [0, h], wm)
                  - self.singularity_indicator(pts - [0, h], wm)) / (2 * h)
            g2 = gx**2 + gy**2
            ok = np.isfinite(s) & np.isfinite(g2) & (g2 > 0)
            step = np.zeros_like(pts)
            step[ok, 0] = s[ok] * gx[ok] / g2[ok]
            step[ok, 1] = s[ok] * gy[ok] / g2[ok]
            pts = pts - step
        return pts

    def type1_curves(self, n: int = 720) -> list[np.ndarray]:
        """Type 1 curves bounding the workspace: arcs of each leg's annulus circles that
        lie inside the other leg's annulus. Each (k, 2) m."""
        out = []
        phi = np.linspace(0, 2 * np.pi, n)
        for i in range(2):
            for R in (self._l1[i] + self._l2[i], abs(self._l1[i] - self._l2[i])):
                if R <= 0:
                    continue
                pts = self._base[i] + R * _u(phi)
                j = 1 - i
                rj = np.linalg.norm(pts - self._base[j], axis=-1)
                inside = ((rj <= self._l1[j] + self._l2[j] + 1e-12)
                          & (rj >= abs(self._l1[j] - self._l2[j]) - 1e-12))
                # split into contiguous runs
                idx = np.flatnonzero(inside)
                if idx.size == 0:
                    continue
                splits = np.flatnonzero(np.diff(idx) > 1) + 1
                for run in np.split(idx, splits):
                    if run.size >= 2:
                        out.append(pts[run])
        return out

    def nearest_singular(self, p, working_mode, n: int = 300):
        """Nearest point of the type 2 locus (in ``working_mode``) to p (2,) m.

        Returns ``(x_s, distance_m)``. Starts at the nearest locus vertex and refines by
        constrained minimisation of |x − p|² subject to s(x) = 0.
        """
        from scipy.optimize import minimize

        p = check_finite("p", p, (2,))
        curves = self.type2_locus(working_mode, n)
        if not curves:
            raise InputError(f"working mode {working_mode!r} has no type 2 locus in the workspace")
        pts = np.concatenate(curves)
        x0 = pts[np.argmin(np.linalg.norm(pts - p, axis=1))]
        res = minimize(lambda z: np.sum((z - p) ** 2), x0, method="SLSQP",
                       constraints=[{"type": "eq",
                                     "fun": lambda z: self.singularity_indicator(z, working_mode)}],
                       options={"ftol": 1e-16, "maxiter": 200})
        xs = res.x if (res.success and abs(self.singularity_indicator(res.x, working_mode)) < 1e-9) else x0
        return xs, float(np.linalg.norm(xs - p))

    # ------------------------------------------------------------------ kinematics
    def first_order(self, x, qa, qd):
        """(A, B, Jx, Ja, Jd) — the velocity-independent part of :meth:`kinematics`."""
        l1 = self._l1
        c, s_ = np.cos(qa), np.sin(qa)
        r = x - (self._base + l1[:, None] * np.stack([c, s_], -1))
        th = qa + qd
        ct, st = np.cos(th), np.sin(th)
        r_ut = r[:, 0] * ct + r[:, 1] * st
        B = np.diag(-l1 * (-r[:, 0] * s_ + r[:, 1] * c))
        Jx = np.stack([-st, ct], -1)
        Ja = np.diag(l1 * (s_ * st + c * ct) + r_ut)
        return r, B, Jx, Ja, np.diag(r_ut)

    def kinematics(self, s: State) -> Kinematics:
        """A, B, Jx, Ja, Jd, b, d of the closures in the module docstring."""
        qa, qd, x = s.qa, s.qd, s.x
        qa_dot, qd_dot, x_dot = s.qa_dot, s.qd_dot, s.x_dot
        l1 = self._l1
        uq, upq = _u(qa), _uperp(qa)                             # (2 legs, 2)
        r = x - (self._base + l1[:, None] * uq)                   # r_i
        rdot = x_dot - l1[:, None] * upq * qa_dot[:, None]        # ṙ_i
        theta = qa + qd
        theta_dot = qa_dot + qd_dot
        ut, upt = _u(theta), _uperp(theta)
        A = r.copy()                                              # ∂h/∂x
        B = np.diag(-l1 * np.sum(r * upq, axis=1))                # ∂h/∂qa
        b = np.sum(rdot * rdot, axis=1) + l1 * qa_dot**2 * np.sum(r * uq, axis=1)
        r_dot_ut = np.sum(r * ut, axis=1)
        Jx = upt.copy()                                           # ∂h_a/∂x
        Ja = np.diag(l1 * np.sum(upq * upt, axis=1) + r_dot_ut)  # −∂h_a/∂qa
        Jd = np.diag(r_dot_ut)                                    # −∂h_a/∂qd
        d = (l1 * qa_dot**2 * np.sum(uq * upt, axis=1)
             - 2 * theta_dot * np.sum(rdot * ut, axis=1)
             - theta_dot**2 * np.sum(r * upt, axis=1))
        return Kinematics(A=A, B=B, Jx=Jx, Ja=Ja, Jd=Jd, b=b, d=d)

    # ------------------------------------------------------------------ dynamics
    def friction(self, qa_dot, coulomb_velocity: float = 0.0) -> np.ndarray:
        """Actuator friction of eq. (58): fs·sign(q̇) + f_off (+ fv·q̇), N·m; with
        ``coulomb_velocity`` v_c > 0 the sign is regularised as tanh(q̇/v_c) (plants)."""
        qa_dot = np.asarray(qa_dot, float)
        shape = np.sign(qa_dot) if coulomb_velocity == 0 else np.tanh(qa_dot / coulomb_velocity)
        return np.asarray(self.fs) * shape + np.asarray(self.foff) + np.asarray(self.fv) * qa_dot

    def dynamics(self, s: State) -> Dynamics:
        """Identified model eqs. (56)–(58), plus optional distal link inertia.

        With massless distal links (the identified model) ``Ma = [Z 0]``, ``ca = f``,
        ``Md = 0``, ``cd = 0``, ``Mx = m3 I``, ``cx = 0`` (horizontal plane, no gravity).
        A distal link of mass m, centre of mass c from the elbow and inertia I adds the
        two-link arm terms of (q_i1, q_i2) to leg i.
        """
        Ma = np.zeros((2, 4))
        Md = np.zeros((2, 4))
        Ma[0, 0], Ma[1, 1] = self.zz11, self.zz21
        ca = self.friction(s.qa_dot)
        cd = np.zeros(2)
        for i, (m, c, inertia) in enumerate(((self.m12, self.c12, self.I12),
                                             (self.m22, self.c22, self.I22))):
            if m == 0.0 and inertia == 0.0:
                continue
            l1 = self._l1[i]
            cq = np.cos(s.qd[i])
            sq = np.sin(s.qd[i])
            M11 = m * (l1**2 + c**2 + 2 * l1 * c * cq) + inertia
            M12 = m * (c**2 + l1 * c * cq) + inertia
            M22 = m * c**2 + inertia
            hh = m * l1 * c * sq
            q1d, q2d = s.qa_dot[i], s.qd_dot[i]
            Ma[i, i] += M11
            Ma[i, 2 + i] += M12
            Md[i, i] += M12
            Md[i, 2 + i] += M22
            ca[i] += -hh * (2 * q1d * q2d + q2d**2)
            cd[i] += hh * q1d**2
        return Dynamics(Ma=Ma, ca=ca, Md=Md, cd=cd, Mx=self.m3 * np.eye(2), cx=np.zeros(2))

    # ------------------------------------------------------------------ criterion
    def criterion_eq59(self, x, qa, x_ddot) -> float:
        """Residual of eq. (59) for massless distal links: angle (rad, in [0, π/2])
        between ẍ and the distal-link line at the configuration (zero when
        ÿ = ẍ tan(q_i1 + q_i2))."""
        x_ddot = check_finite("x_ddot", x_ddot, (2,))
        theta = self.distal_angles(x, qa)[0]
        n = np.linalg.norm(x_ddot)
        if n == 0:
            return 0.0
        s = abs(_cross(_u(theta), x_ddot)) / n
        return float(np.arcsin(min(1.0, s)))

    def kernel_x(self, x, qa) -> np.ndarray:
        """ẋ_s: kernel direction of A (unit), orthogonal to the distal links at a
        type 2 singularity."""
        return kernel_direction(self.distal_vectors(x, qa))
