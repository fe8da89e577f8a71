"""A five-bar with a passive dyad: the LPJTS case study.

The platform A13 = x is positioned by a five-bar (actuated q11, q21, massless distal links,
point mass m3 at x) exactly as in :mod:`~pkmcross.model.robots.five_bar.model`. A passive two-link
leg — the dyad — joins a base pivot C to A13: passive joint q31 at C (absolute angle of link
31) and q32 at its elbow (relative), links of lengths l31, l32 with mass and inertia. The
passive joints with dynamics are ``qd = (q31, q32)`` (n_d = 2 = n_dof).

Dyad closure ``h_a = x − C − l31 u(q31) − l32 u(q31 + q32) = 0`` gives

    Jx = I,  Ja = 0,  Jd = [l31 u⊥(q31) + l32 u⊥(θ),  l32 u⊥(θ)],  θ = q31 + q32
    d = l31 u(q31) q̇31² + l32 u(θ) θ̇²

``det Jd = l31 l32 sin q32``: Jd loses rank when the dyad is stretched (q32 = 0, |x − C| =
l31 + l32) or folded (q32 = π) — an LPJTS singularity, with the platform still fully
controlled by the five-bar. q̇_ds ∈ ker Jd is then (l32, −(l31 + l32))/norm at the stretched
configuration: the elbow swings while the tip stays still.

Leg (elbow) mode of the dyad: λ = sign(sin q32). Crossing the stretched circle flips it.

Criterion at the stretched contact (Table 1, q̇_dsᵀ τ_d = 0), for a platform path written
around C as radius r(t), angle φ(t), touching r = L = l31 + l32 at t_c with ṙ(t_c) = 0:
the dyad Coriolis terms vanish there (sin q32 = 0), q32 passes through 0 with
q̇32 = ±ω, ω² = −r̈ L/(l31 l32), q̈32 = ω r⃛/(3 r̈), and q̈31 = φ̈ − (l32/L) q̈32, so

    φ̈(t_c) (l32 M11 − L M12) + q̈32 [(l32 M12 − L M22) − (l32/L)(l32 M11 − L M12)] = 0

with M the dyad's 2×2 inertia matrix at q32 = 0. A radial profile symmetric about t_c
(r⃛(t_c) = 0) makes q̈32 = 0 and so requires φ̈(t_c) = 0. See
:func:`pkmcross.lpjts.required_phi_ddot`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pkmcross.core.checks import real, real_array
from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.model.mechanism import Dynamics, Kinematics, Mechanism, State, check_finite
from pkmcross.model.robots.five_bar.model import FiveBar, _sign_pm
from pkmcross.model.robots.five_bar_dyad.declaration import DECLARATION

__all__ = ["FiveBarDyad"]


def _u(q):
    return np.array([np.cos(q), np.sin(q)])


def _up(q):
    return np.array([-np.sin(q), np.cos(q)])


@dataclass(frozen=True)
class FiveBarDyad(Mechanism):
    """Five-bar + passive dyad from C to the end-effector.

    Parameters
    ----------
    five_bar : FiveBar — the actuated part (its distal links must be massless here).
    C : (2,) m — dyad base pivot.
    l31, l32 : m — dyad link lengths.
    m31, m32 : kg — dyad link masses (uniform bars: centre of mass at mid-length).
    I31, I32 : kg·m² — inertias about the centres of mass (default m l²/12).
    leg_mode_default : ±1 — dyad elbow mode used when none is given.
    """

    five_bar: FiveBar
    C: tuple[float, float]
    l31: float
    l32: float
    m31: float = 0.05
    m32: float = 0.05
    I31: float | None = None
    I32: float | None = None
    leg_mode_default: int = 1
    n_dof: int = field(default=2, init=False)
    n_d: int = field(default=2, init=False)

    def __post_init__(self):
        if not isinstance(self.five_bar, FiveBar):
            raise InputTypeError(f"five_bar must be a FiveBar, got {type(self.five_bar).__name__}")
        real_array("C", self.C, (2,))
        for n in ("l31", "l32"):
            real(n, getattr(self, n), lo=0.0, lo_open=True, what=" > 0 (a length in m)")
        for n in ("m31", "m32"):
            real(n, getattr(self, n), lo=0.0, lo_open=True,
                 what=" > 0 kg (the dyad carries the dynamics)")
        for n in ("I31", "I32"):
            real(n, getattr(self, n), lo=0.0, allow_none=True)
        if self.five_bar.m12 or self.five_bar.m22:
            raise InputError("the five-bar of FiveBarDyad must have massless distal links")
        _sign_pm("leg_mode_default", self.leg_mode_default)
        if self.I31 is None:
            object.__setattr__(self, "I31", self.m31 * self.l31**2 / 12)
        if self.I32 is None:
            object.__setattr__(self, "I32", self.m32 * self.l32**2 / 12)
        object.__setattr__(self, "_C", np.asarray(self.C, float))

    @classmethod
    def lpjts_demo(cls, **overrides) -> "FiveBarDyad":
        """The LS2N five-bar with a dyad C = (0, 0.23) m, l31 = l32 = 0.05 m, uniform links
        of 0.05 kg: the stretched circle |x − C| = 0.1 m touches the workspace at (0, 0.13)."""
        p = dict(five_bar=FiveBar.ls2n(), C=(0.0, 0.23), l31=0.05, l32=0.05, m31=0.05, m32=0.05)
        p.update(overrides)
        return cls(**p)

    @property
    def working_mode_default(self):
        return self.five_bar.working_mode_default

    @property
    def dynamic_parameter_names(self):
        """The five-bar's (the actuated part), then the dyad's m31, m32, I31, I32."""
        return self.five_bar.dynamic_parameter_names + ("m31", "m32", "I31", "I32")

    #: the same robot declared (model/robots/five_bar_dyad/declaration.py)
    declaration = DECLARATION

    def declared_values(self) -> dict:
        """Every declared parameter → its value here (SI): the five-bar's (massless distal
        links in this declaration) and the dyad's."""
        fb = self.five_bar.declared_values()
        for k in ("m12", "m22", "c12", "c22", "I12", "I22"):
            del fb[k]
        return dict(fb, Cx=self.C[0], Cy=self.C[1], l31=self.l31, l32=self.l32, m31=self.m31,
                    m32=self.m32, I31=self.I31, I32=self.I32)

    def with_declared_values(self, values: dict) -> "FiveBarDyad":
        """A copy with the declared parameters ``values`` (name → SI value) set."""
        own = {k: float(v) for k, v in values.items() if k in ("m31", "m32", "I31", "I32")}
        fb = self.five_bar.with_declared_values({k: v for k, v in values.items()
                                                 if k not in own})
        return self.replace(five_bar=fb, **own)

    def scaled(self, factors: dict) -> "FiveBarDyad":
        import dataclasses
        own = {k: v for k, v in factors.items() if k in ("m31", "m32", "I31", "I32")}
        fb = self.five_bar.scaled({k: v for k, v in factors.items() if k not in own})
        return dataclasses.replace(self, five_bar=fb,
                                   **{k: getattr(self, k) * float(v) for k, v in own.items()})

    def replace(self, **changes) -> "FiveBarDyad":
        """A copy with the given parameters changed (``dataclasses.replace``; the same checks
        as the constructor)."""
        import dataclasses
        return dataclasses.replace(self, **changes)

    @property
    def geometry_parameter_names(self):
        """The five-bar's, then the dyad's pivot and links."""
        return self.five_bar.geometry_parameter_names + ("Cx", "Cy", "l31", "l32")

    def shifted(self, deltas: dict) -> "FiveBarDyad":
        own = {k: v for k, v in deltas.items() if k in ("Cx", "Cy", "l31", "l32")}
        fb = self.five_bar.shifted({k: v for k, v in deltas.items() if k not in own})
        C = list(self.C)
        ch = {}
        for k, v in own.items():
            if k in ("Cx", "Cy"):
                C[0 if k == "Cx" else 1] = float(C[0 if k == "Cx" else 1]) + float(v)
            else:
                ch[k] = getattr(self, k) + float(v)
        return self.replace(five_bar=fb, C=tuple(C), **ch)

    @property
    def L(self) -> float:
        """Stretched length l31 + l32, m."""
        return self.l31 + self.l32

    # --------------------------------------------------------------- five-bar part
    def igm(self, x, working_mode):
        return self.five_bar.igm(x, working_mode)

    def dgm(self, qa, assembly_mode=None, previous=None, clip=False):
        return self.five_bar.dgm(qa, assembly_mode, previous, clip)

    def dgm_branches(self, qa):
        return self.five_bar.dgm_branches(qa)

    def dgm_consistent(self, qa, previous):
        return self.five_bar.dgm_consistent(qa, previous)

    def closures(self, x, qa, qd):
        """The five-bar's leg-length residuals |r_i| − l_i2 and the dyad closure
        x − C − l31 u(q31) − l32 u(θ), m."""
        h, _ = self.five_bar.closures(x, qa, np.zeros(2))     # h does not depend on qd
        return h, np.asarray(x, float) - self.dyad_tip(qd)

    def friction(self, qa_dot, coulomb_velocity: float = 0.0):
        return self.five_bar.friction(qa_dot, coulomb_velocity)

    def type2_indicator(self, x, qa) -> float:
        return self.five_bar.type2_indicator(x, qa)

    def nearest_singular(self, p, working_mode):
        """Nearest type 2 point of the five-bar (the dyad has no type 2 singularity)."""
        return self.five_bar.nearest_singular(p, working_mode)

    def bounding_box(self, pad: float = 0.005):
        return self.five_bar.bounding_box(pad)

    def working_mode(self, x, qa):
        return self.five_bar.working_mode(x, qa)

    def assembly_mode(self, x, qa):
        return self.five_bar.assembly_mode(x, qa)

    def singularity_indicator(self, x, working_mode):
        return self.five_bar.singularity_indicator(x, working_mode)

    def type1_margin(self, x, qa):
        return self.five_bar.type1_margin(x, qa)

    def in_workspace(self, x, margin=0.0):
        """Reachable by the five-bar and by the dyad."""
        x = np.asarray(x, float)
        r = np.linalg.norm(x - self._C, axis=-1)
        return self.five_bar.in_workspace(x, margin) & (r <= self.L) & (r >= abs(self.l31 - self.l32))

    # --------------------------------------------------------------- dyad
    def passive(self, x, qa) -> np.ndarray:
        """Dyad joints (q31, q32) reaching x in the default elbow mode
        (``leg_mode_default``); see :meth:`dyad_joints` for the other."""
        return self.dyad_joints(x, self.leg_mode_default)

    def passive_branches(self, x, qa) -> np.ndarray:
        """Both dyad branches at x: (2, 2), elbow modes (+1, −1)."""
        return np.array([self.dyad_joints(x, 1), self.dyad_joints(x, -1)])

    def dyad_joints(self, x, leg_mode=None) -> np.ndarray:
        """Dyad joints (q31, q32) reaching x in elbow mode ``leg_mode`` (default
        ``leg_mode_default``); x beyond the stretched circle by rounding is clipped."""
        lam = self.leg_mode_default if leg_mode is None else _sign_pm("leg_mode", leg_mode)
        v = np.asarray(x, float) - self._C
        r = np.linalg.norm(v)
        if r > self.L * (1 + 1e-9) or r < abs(self.l31 - self.l32) * (1 - 1e-9):
            raise InputError(f"x={np.asarray(x).tolist()} m is out of reach of the dyad "
                            f"(|x − C| = {r:.6g} m, must lie in [{abs(self.l31 - self.l32):g}, {self.L:g}])")
        c = np.clip((r**2 - self.l31**2 - self.l32**2) / (2 * self.l31 * self.l32), -1, 1)
        q32 = lam * np.arccos(c)
        q31 = np.arctan2(v[1], v[0]) - np.arctan2(self.l32 * np.sin(q32), self.l31 + self.l32 * np.cos(q32))
        return np.array([q31, q32])

    def link_polylines(self, x, qa, qd=None) -> list:
        """The five-bar's legs, then the dyad C → elbow → tip (when qd is given)."""
        out = self.five_bar.link_polylines(x, qa)
        if qd is not None:
            qd = np.asarray(qd, float)
            e = self._C + self.l31 * _u(qd[0])
            out.append(np.array([self._C, e, self.dyad_tip(qd)]))
        return out

    def fixed_points(self) -> np.ndarray:
        return np.vstack([self.five_bar.fixed_points(), self._C])

    def dyad_tip(self, qd) -> np.ndarray:
        """The dyad's direct geometric model: its tip C + l31 u(q31) + l32 u(q31 + q32), m."""
        qd = check_finite("qd", qd, (2,))
        return self._C + self.l31 * _u(qd[0]) + self.l32 * _u(qd[0] + qd[1])

    def leg_mode(self, qd) -> int:
        """Dyad elbow mode sign(sin q32) (+1 on the singularity)."""
        return 1 if np.sin(qd[1]) >= 0 else -1

    def lpjts_indicator(self, x, qa, qd) -> float:
        """det J_d over the product of J_d's column norms (the declared robots' definition,
        :meth:`DeclaredMechanism.lpjts_indicator
        <pkmcross.model.declared.DeclaredMechanism.lpjts_indicator>`, which the compiled and C
        paths compute): l31 sin q32 / |l31 u⊥(q31) + l32 u⊥(q31 + q32)|, zero at the LPJTS
        singularity (stretched or folded dyad), its sign the elbow mode sign(sin q32)."""
        qd = check_finite("qd", qd, (2,))
        # det J_d = l31 l32 sin q32 exactly (0.0 at the contact, not a rounded 2×2 det)
        nc = float(np.prod(np.linalg.norm(self._Jd(qd), axis=0)))
        return float(self.l31 * self.l32 * np.sin(qd[1]) / nc) if nc > 0 else 0.0

    def _Jd(self, qd):
        th = qd[0] + qd[1]
        return np.column_stack([self.l31 * _up(qd[0]) + self.l32 * _up(th), self.l32 * _up(th)])

    def first_order(self, x, qa, qd):
        fb = self.five_bar
        A, B, _, _, _ = fb.first_order(x, qa, fb.passive(x, qa))
        return A, B, np.eye(2), np.zeros((2, 2)), self._Jd(qd)

    def kinematics(self, s: State) -> Kinematics:
        fb = self.five_bar
        kin5 = fb.kinematics(State(s.qa, fb.passive(s.x, s.qa), s.x, s.qa_dot, np.zeros(2), s.x_dot))
        q31, q32 = s.qd
        th = q31 + q32
        w31, wth = s.qd_dot[0], s.qd_dot[0] + s.qd_dot[1]
        d = self.l31 * _u(q31) * w31**2 + self.l32 * _u(th) * wth**2
        return Kinematics(A=kin5.A, B=kin5.B, Jx=np.eye(2), Ja=np.zeros((2, 2)), Jd=self._Jd(s.qd),
                          b=kin5.b, d=d)

    def dyad_inertia(self, q32):
        """The dyad's 2×2 inertia matrix in (q31, q32)."""
        c1, c2 = self.l31 / 2, self.l32 / 2
        m1, m2 = self.m31, self.m32
        cq = np.cos(q32)
        M11 = self.I31 + m1 * c1**2 + self.I32 + m2 * (self.l31**2 + c2**2 + 2 * self.l31 * c2 * cq)
        M12 = self.I32 + m2 * (c2**2 + self.l31 * c2 * cq)
        M22 = self.I32 + m2 * c2**2
        return np.array([[M11, M12], [M12, M22]])

    def dynamics(self, s: State) -> Dynamics:
        """Ma = [Z 0], ca = friction (eq. 58), Md = [0 M_dyad], cd = dyad Coriolis,
        Mx = m3 I, cx = 0."""
        fb = self.five_bar
        Ma = np.zeros((2, 4))
        Ma[0, 0], Ma[1, 1] = fb.zz11, fb.zz21
        Md = np.zeros((2, 4))
        Md[:, 2:] = self.dyad_inertia(s.qd[1])
        hh = self.m32 * self.l31 * (self.l32 / 2) * np.sin(s.qd[1])
        w1, w2 = s.qd_dot
        cd = np.array([-hh * (2 * w1 * w2 + w2**2), hh * w1**2])
        return Dynamics(Ma=Ma, ca=fb.friction(s.qa_dot), Md=Md, cd=cd, Mx=fb.m3 * np.eye(2),
                        cx=np.zeros(2))
