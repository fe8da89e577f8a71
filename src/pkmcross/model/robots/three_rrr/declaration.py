"""The symmetric planar 3-RRR parallel robot as a declaration (issue 22, item 5).

Leg i ∈ {1, 2, 3}: an actuated revolute joint at the base point A_i (on a circle of radius
r_b = 0.25 m at α_i = 90°, 210°, 330°), a proximal link of length l_i1 (absolute angle q_i1
from the base x-axis) to the elbow E_i = A_i + l_i1 u(q_i1), a distal link of length l_i2
(relative angle q_i2, so it points along θ_i = q_i1 + q_i2) to the platform joint P_i. The
platform pose is x = (x, y, φ): its centre and rotation; in the platform frame the joints are
b_i = r_p u(α_i) (r_p = 0.06 m; φ = 0 puts them at 90°, 210°, 330°), in the world
P_i = (x, y) + R(φ) b_i. qa = (q11, q21, q31), qd = (q12, q22, q32).

Closures, with r_i = P_i − E_i (the distal link as seen from its elbow)::

    h_i   = ½ (|r_i|² − l_i2²)     the distal link has its length       → A, B, b
    h_a,i = r_i · u⊥(θ_i)          and points along θ_i                 → Jx, Ja, Jd, d

Type 2 singularity: the three distal links' lines concurrent (or parallel), det A = 0.

Virtual tree: each proximal link turns about its base axis (uniform bar of 0.3 kg: grouped
inertia zz_i1 = m l²/3 about the axis); each distal link is a uniform bar of 0.2 kg (centre of
mass c_i2 = l_i2/2 from the elbow, inertia I_i2 = m l²/12 about it) hanging from its elbow, so
eq. (33)'s leg terms matter; the platform is a rigid body of 0.4 kg, Izz = 1e-3 kg·m² about
its centre. Friction per actuator: Coulomb 0.1 N·m, viscous 0.01 N·m·s/rad.
"""

from __future__ import annotations

import math

from pkmcross.model.declared import DeclaredMechanism
from pkmcross.model.declaration import (Body, Coordinate, Friction, Joint, Leg, LegJoint,
                                        Parameter, Robot)

__all__ = ["DECLARATION", "ALPHA", "ThreeRRR"]

#: the legs' angles on the base and platform circles, rad
ALPHA = (math.pi / 2, 7 * math.pi / 6, 11 * math.pi / 6)
_RB, _RP, _L1, _L2 = 0.25, 0.06, 0.15, 0.15
_M1, _M2 = 0.3, 0.2


def _legs(s, p, x, qa):
    """(base A_i, elbow E_i, platform joint P_i) of each leg."""
    pos = (x.x, x.y)
    out = []
    for i, q in enumerate(qa, start=1):
        A = (getattr(p, f"A{i}x"), getattr(p, f"A{i}y"))
        E = s.add(A, s.scale(getattr(p, f"l{i}1"), s.u(q)))
        P = s.add(pos, s.rot(x.phi, (getattr(p, f"b{i}x"), getattr(p, f"b{i}y"))))
        out.append((A, E, P))
    return out


def h(s, p, x, qa):
    return [s.dot(s.sub(P, E), s.sub(P, E)) / 2 - getattr(p, f"l{i}2")**2 / 2
            for i, (_, E, P) in enumerate(_legs(s, p, x, qa), start=1)]


def h_a(s, p, x, qa, qd):
    return [s.dot(s.sub(P, E), s.uperp(q1 + q2))
            for (_, E, P), q1, q2 in zip(_legs(s, p, x, qa), qa, qd)]


def bodies(s, p, x, qa, qd):
    out = []
    for i, ((A, E, _), q1, q2) in enumerate(zip(_legs(s, p, x, qa), qa, qd), start=1):
        th = q1 + q2
        out.append(Body(f"proximal{i}", "tree", mass=0, com=A, angle=q1,
                        inertia=getattr(p, f"zz{i}1")))
        out.append(Body(f"distal{i}", "tree", mass=getattr(p, f"m{i}2"),
                        com=s.add(E, s.scale(getattr(p, f"c{i}2"), s.u(th))), angle=th,
                        inertia=getattr(p, f"I{i}2")))
    out.append(Body("platform", "platform", mass=p.m, com=(x.x, x.y), angle=x.phi,
                    inertia=p.Izz))
    return out


def working_modes(s, p, x, qa):
    """ρ_i = sign((P_i − A_i) × (E_i − A_i)): the elbow of leg i left (+1) or right (−1) of
    the line from its base to its platform joint."""
    return [s.cross(s.sub(P, A), s.sub(E, A)) for A, E, P in _legs(s, p, x, qa)]


def passive_valid(s, p, x, qa, qd):
    """The distal link points from its elbow to the platform joint (h_a also vanishes at
    θ_i + π)."""
    return [s.dot(s.sub(P, E), s.u(q1 + q2)) for (_, E, P), q1, q2 in zip(_legs(s, p, x, qa), qa, qd)]


def links(s, p, x, qa, qd):
    """Each leg: base joint → elbow → platform joint; then the platform's triangle."""
    legs = _legs(s, p, x, qa)
    return [(A, E, P) for A, E, P in legs] + [tuple(P for _, _, P in legs) + (legs[0][2],)]


G, D = "geometric", "dynamic"


def _per_leg(fmt, unit, kind, value, doc, **kw):
    return tuple(Parameter(fmt.format(i=i), unit, kind, value, doc=doc.format(i=i), **kw)
                 for i in (1, 2, 3))


DECLARATION = Robot(
    name="three_rrr",
    doc=__doc__,
    parameters=(
        *(Parameter(f"A{i}{c}", "m", G, round(_RB * f(a), 15), doc=f"base joint of leg {i}")
          for i, a in enumerate(ALPHA, start=1) for c, f in (("x", math.cos), ("y", math.sin))),
        *(Parameter(f"b{i}{c}", "m", G, round(_RP * f(a), 15),
                    doc=f"platform joint of leg {i}, platform frame")
          for i, a in enumerate(ALPHA, start=1) for c, f in (("x", math.cos), ("y", math.sin))),
        *_per_leg("l{i}1", "m", G, _L1, "proximal link of leg {i}"),
        *_per_leg("l{i}2", "m", G, _L2, "distal link of leg {i}"),
        # the base set: what the actuators and the platform see directly
        *_per_leg("zz{i}1", "kg·m²", D, _M1 * _L1**2 / 3,
                  "proximal link {i}: inertia about its base axis (uniform bar)", base=True),
        Parameter("m", "kg", D, 0.4, base=True, doc="platform mass"),
        Parameter("Izz", "kg·m²", D, 1e-3, base=True, doc="platform inertia about its centre"),
        *_per_leg("fs{i}", "N·m", D, 0.1, "Coulomb friction, joint q{i}1", base=True),
        *_per_leg("fv{i}", "N·m·s/rad", D, 0.01, "viscous friction, joint q{i}1", base=True),
        # the distal links (uniform bars)
        *_per_leg("m{i}2", "kg", D, _M2, "distal link {i} mass"),
        *_per_leg("c{i}2", "m", D, _L2 / 2, "elbow to centre of mass, distal link {i}"),
        *_per_leg("I{i}2", "kg·m²", D, _M2 * _L2**2 / 12,
                  "distal link {i} inertia about its centre of mass"),
    ),
    x=(Coordinate("x", "m"), Coordinate("y", "m"), Coordinate("phi", "rad")),
    qa=tuple(Joint(f"q{i}1", "rad", "revolute") for i in (1, 2, 3)),
    qd=tuple(Joint(f"q{i}2", "rad", "revolute") for i in (1, 2, 3)),
    h=h, h_a=h_a, bodies=bodies,
    friction=tuple(Friction(f"q{i}1", coulomb=f"fs{i}", viscous=f"fv{i}") for i in (1, 2, 3)),
    working_modes=working_modes, working_mode_default=(1, 1, -1), passive_valid=passive_valid,
    links=links,
    legs=tuple(Leg(f"leg{i}", (LegJoint(f"q{i}1", "revolute", at=(f"A{i}x", f"A{i}y"),
                                        bodies=(f"proximal{i}",)),
                               LegJoint(f"q{i}2", "revolute", at=(f"l{i}1", 0),
                                        bodies=(f"distal{i}",))),
                   tip=(f"l{i}2", 0), on_platform=(f"b{i}x", f"b{i}y")) for i in (1, 2, 3)),
)


class ThreeRRR(DeclaredMechanism):
    """The 3-RRR from its declaration alone (:class:`~pkmcross.model.declared.DeclaredMechanism`):
    ``ThreeRRR()`` the robot of the declaration's defaults, ``ThreeRRR(values={...})`` another."""

    #: the declaration (what the registry reads names and units from, without deriving)
    declaration = DECLARATION

    def __init__(self, values=None, working_mode_default=None):
        super().__init__(DECLARATION, values, working_mode_default)
