"""The five-bar with a passive dyad (the LPJTS case study) as a declaration (issue 22).

The platform A13 = x is placed by the five-bar exactly as in
:mod:`pkmcross.model.robots.five_bar.declaration` (its closures h are reused; its distal links
are massless here, so their angles are not coordinates). A passive two-link leg, the dyad,
joins a base pivot C to A13: joint q31 at C (absolute angle of link 31), q32 at its elbow
(relative), links of lengths l31, l32. The passive joints with dynamics are qd = (q31, q32).

Closure of the dyad: its tip is the platform point::

    h_a = x − (C + l31 u(q31) + l32 u(q31 + q32)) = 0                  → Jx, Ja, Jd, d

Virtual tree: the five-bar's proximal links (grouped inertias zz11, zz21) and the dyad's two
uniform bars (centres of mass at mid-length, masses m31, m32, inertias I31, I32 about their
centres); the platform is the point mass m3. Defaults: ``FiveBarDyad.lpjts_demo()``: the
LS2N five-bar, C = (0, 0.23) m, l31 = l32 = 0.05 m, 0.05 kg bars with I = m l²/12.
"""

from __future__ import annotations

from pkmcross.model.declaration import (
    Body,
    Coordinate,
    Joint,
    Leg,
    LegJoint,
    Parameter,
    Robot,
)
from pkmcross.model.robots.five_bar import declaration as five_bar

__all__ = ["DECLARATION"]

_FB = {p.name: p for p in five_bar.DECLARATION.parameters}


def h(s, p, x, qa):
    return five_bar.h(s, p, x, qa)


def h_a(s, p, x, qa, qd):
    C = (p.Cx, p.Cy)
    tip = s.add(C, s.scale(p.l31, s.u(qd.q31)), s.scale(p.l32, s.u(qd.q31 + qd.q32)))
    return list(s.sub(x, tip))


def bodies(s, p, x, qa, qd):
    C = (p.Cx, p.Cy)
    elbow = s.add(C, s.scale(p.l31, s.u(qd.q31)))
    th = qd.q31 + qd.q32
    return [
        Body("proximal1", "tree", mass=0, com=(p.A11x, p.A11y), angle=qa.q11, inertia=p.zz11),
        Body("proximal2", "tree", mass=0, com=(p.A21x, p.A21y), angle=qa.q21, inertia=p.zz21),
        Body("dyad31", "tree", mass=p.m31, com=s.add(C, s.scale(p.l31 / 2, s.u(qd.q31))),
             angle=qd.q31, inertia=p.I31),
        Body("dyad32", "tree", mass=p.m32, com=s.add(elbow, s.scale(p.l32 / 2, s.u(th))),
             angle=th, inertia=p.I32),
        Body("platform", "platform", mass=p.m3, com=(x.x, x.y)),
    ]


def passive_modes(s, p, x, qa, qd):
    """The dyad's elbow mode λ = sign(sin q32)."""
    return [s.sin(qd.q32)]


def links(s, p, x, qa, qd):
    """The five-bar's legs, then the dyad C → elbow → tip."""
    C = (p.Cx, p.Cy)
    elbow = s.add(C, s.scale(p.l31, s.u(qd.q31)))
    tip = s.add(elbow, s.scale(p.l32, s.u(qd.q31 + qd.q32)))
    return five_bar.links(s, p, x, qa, qd) + [(C, elbow, tip)]


G, D = "geometric", "dynamic"
DECLARATION = Robot(
    name="five_bar_dyad",
    doc=__doc__,
    parameters=tuple(_FB[n] for n in ("A11x", "A11y", "A21x", "A21y", "l11", "l12", "l21",
                                      "l22", "zz11", "zz21", "m3", "fs11", "fs21", "foff11",
                                      "foff21", "fv11", "fv21")) + (
        Parameter("Cx", "m", G, 0.0, doc="dyad base pivot"),
        Parameter("Cy", "m", G, 0.23),
        Parameter("l31", "m", G, 0.05, doc="dyad link 31"),
        Parameter("l32", "m", G, 0.05, doc="dyad link 32"),
        Parameter("m31", "kg", D, 0.05, doc="dyad link 31 mass (uniform bar)"),
        Parameter("m32", "kg", D, 0.05, doc="dyad link 32 mass (uniform bar)"),
        Parameter("I31", "kg·m²", D, 0.05 * 0.05**2 / 12, doc="about its centre of mass"),
        Parameter("I32", "kg·m²", D, 0.05 * 0.05**2 / 12, doc="about its centre of mass"),
    ),
    x=(Coordinate("x", "m"), Coordinate("y", "m")),
    qa=(Joint("q11", "rad", "revolute"), Joint("q21", "rad", "revolute")),
    qd=(Joint("q31", "rad", "revolute"), Joint("q32", "rad", "revolute")),
    h=h, h_a=h_a, bodies=bodies,
    friction=five_bar.DECLARATION.friction,
    # the legs as chains for the Pinocchio plant; the five-bar's massless distal links keep
    # their angles q12, q22 there (joints the model eliminates)
    legs=(Leg("leg1", (LegJoint("q11", "revolute", at=("A11x", "A11y"), bodies=("proximal1",)),
                       LegJoint("q12", "revolute", at=("l11", 0))), tip=("l12", 0)),
          Leg("leg2", (LegJoint("q21", "revolute", at=("A21x", "A21y"), bodies=("proximal2",)),
                       LegJoint("q22", "revolute", at=("l21", 0))), tip=("l22", 0)),
          Leg("dyad", (LegJoint("q31", "revolute", at=("Cx", "Cy"), bodies=("dyad31",)),
                       LegJoint("q32", "revolute", at=("l31", 0), bodies=("dyad32",))),
              tip=("l32", 0))),
    working_modes=five_bar.working_modes, working_mode_default=(1, -1),
    passive_modes=passive_modes, passive_mode_default=(1,), links=links,
)
