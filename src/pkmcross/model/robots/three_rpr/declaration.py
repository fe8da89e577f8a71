"""The planar 3-RPR parallel robot as a declaration (issue 22).

Leg i ∈ {1, 2, 3}: a passive revolute joint at the base point A_i (absolute leg angle θ_i),
an actuated prismatic joint of length ρ_i, a passive revolute joint at the platform point
B_i. The platform pose is x = (x, y, φ): the position of B1 and the orientation; in the
platform frame the joints are b_1 = (0, 0), b_2, b_3, in the world p_i = (x, y) + R(φ) b_i.
qa = (ρ1, ρ2, ρ3), qd = (θ1, θ2, θ3).

Closures, with e_i = p_i − A_i (the leg as a vector)::

    h_i   = ½ (|e_i|² − ρ_i²)      the leg has the actuated length      → A, B, b
    h_a,i = e_i · u⊥(θ_i)          and points along θ_i                 → Jx, Ja, Jd, d

Virtual tree: each leg's stator turns about A_i with θ_i (inertia I_leg_i about A_i); its
slider is a point mass m_slider_i at the platform end A_i + ρ_i u(θ_i); the platform is a
rigid body of mass m, centre of mass c in its frame, inertia Izz about it. Friction of each
prismatic joint: Coulomb fs_i and viscous fv_i. Defaults: the Innocenti–Parenti-Castelli
geometry of ``ThreeRPR.ipc()`` and its class defaults (a uniform triangular plate of 1 kg:
c the centroid, Izz = m (a² + b² + c²)/36).
"""

from __future__ import annotations

from pkmcross.model.declaration import (
    Body,
    Coordinate,
    Friction,
    Joint,
    Leg,
    LegJoint,
    Parameter,
    Robot,
)

__all__ = ["DECLARATION"]


def _leg_vectors(s, p, x):
    """e_i = (x, y) + R(φ) b_i − A_i for the three legs."""
    pos = (x.x, x.y)
    b = ((0, 0), (p.b2x, p.b2y), (p.b3x, p.b3y))
    A = ((p.A1x, p.A1y), (p.A2x, p.A2y), (p.A3x, p.A3y))
    return [s.sub(s.add(pos, s.rot(x.phi, bi)), Ai) for bi, Ai in zip(b, A)]


def h(s, p, x, qa):
    return [s.dot(e, e) / 2 - rho**2 / 2 for e, rho in zip(_leg_vectors(s, p, x), qa)]


def h_a(s, p, x, qa, qd):
    return [s.dot(e, s.uperp(th)) for e, th in zip(_leg_vectors(s, p, x), qd)]


def bodies(s, p, x, qa, qd):
    A = ((p.A1x, p.A1y), (p.A2x, p.A2y), (p.A3x, p.A3y))
    out = []
    for i, (Ai, rho, th) in enumerate(zip(A, qa, qd), start=1):
        out.append(Body(f"stator{i}", "tree", mass=0, com=Ai, angle=th,
                        inertia=getattr(p, f"I_leg{i}")))
        out.append(Body(f"slider{i}", "tree", mass=getattr(p, f"m_slider{i}"),
                        com=s.add(Ai, s.scale(rho, s.u(th))), angle=th))
    com = s.add((x.x, x.y), s.rot(x.phi, (p.cx, p.cy)))
    out.append(Body("platform", "platform", mass=p.m, com=com, angle=x.phi, inertia=p.Izz))
    return out


def passive_valid(s, p, x, qa, qd):
    """Each leg points from its base joint to its platform joint (h_a also vanishes at
    θ_i + π)."""
    return [s.dot(e, s.u(th)) for e, th in zip(_leg_vectors(s, p, x), qd)]


def links(s, p, x, qa, qd):
    """The three legs A_i → p_i, then the platform triangle p1 p2 p3 p1."""
    A = ((p.A1x, p.A1y), (p.A2x, p.A2y), (p.A3x, p.A3y))
    pts = [s.add(e, Ai) for e, Ai in zip(_leg_vectors(s, p, x), A)]
    return [(Ai, pi) for Ai, pi in zip(A, pts)] + [tuple(pts) + (pts[0],)]


def characteristic_length(s, p):
    """L_c: the RMS distance of the platform joints from the centroid of B1 B2 B3."""
    b = ((0, 0), (p.b2x, p.b2y), (p.b3x, p.b3y))
    g = s.scale(1 / 3, s.add(*b))
    return s.sqrt(sum(s.dot(s.sub(bi, g), s.sub(bi, g)) for bi in b) / 3)


_B2, _B3 = (0.1704, 0.0), (0.13236, 0.16097)
_SIDES2 = (_B2[0]**2 + _B2[1]**2 + (_B3[0] - _B2[0])**2 + (_B3[1] - _B2[1])**2
           + _B3[0]**2 + _B3[1]**2)
G, D = "geometric", "dynamic"
DECLARATION = Robot(
    name="three_rpr",
    doc=__doc__,
    parameters=(
        Parameter("A1x", "m", G, 0.0, doc="base joint of leg 1"),
        Parameter("A1y", "m", G, 0.0),
        Parameter("A2x", "m", G, 0.1591, doc="base joint of leg 2"),
        Parameter("A2y", "m", G, 0.0),
        Parameter("A3x", "m", G, 0.0, doc="base joint of leg 3"),
        Parameter("A3y", "m", G, 0.10),
        Parameter("b2x", "m", G, _B2[0], doc="platform joint 2 in the platform frame"),
        Parameter("b2y", "m", G, _B2[1]),
        Parameter("b3x", "m", G, _B3[0], doc="platform joint 3 in the platform frame"),
        Parameter("b3y", "m", G, _B3[1]),
        Parameter("rho_min", "m", G, 0.10, doc="shortest leg (stroke)"),
        Parameter("rho_max", "m", G, 0.40, doc="longest leg (stroke)"),
        Parameter("m", "kg", D, 1.0, doc="platform mass"),
        Parameter("cx", "m", D, (_B2[0] + _B3[0]) / 3, doc="platform centre of mass, frame"),
        Parameter("cy", "m", D, (_B2[1] + _B3[1]) / 3),
        Parameter("Izz", "kg·m²", D, 1.0 * _SIDES2 / 36, doc="about the centre of mass"),
        *(Parameter(f"fs{i}", "N", D, 0.5, doc=f"Coulomb friction, rho{i}") for i in (1, 2, 3)),
        *(Parameter(f"fv{i}", "N·s/m", D, 2.0, doc=f"viscous friction, rho{i}")
          for i in (1, 2, 3)),
        *(Parameter(f"I_leg{i}", "kg·m²", D, 0.0, doc=f"stator {i} about A{i}")
          for i in (1, 2, 3)),
        *(Parameter(f"m_slider{i}", "kg", D, 0.0, doc=f"slider {i}, at the platform end")
          for i in (1, 2, 3)),
    ),
    x=(Coordinate("x", "m"), Coordinate("y", "m"), Coordinate("phi", "rad")),
    qa=tuple(Joint(f"rho{i}", "m", "prismatic", limits=("rho_min", "rho_max"))
             for i in (1, 2, 3)),
    qd=tuple(Joint(f"theta{i}", "rad", "revolute") for i in (1, 2, 3)),
    h=h, h_a=h_a, bodies=bodies,
    friction=tuple(Friction(f"rho{i}", coulomb=f"fs{i}", viscous=f"fv{i}") for i in (1, 2, 3)),
    # the legs as chains for the Pinocchio plant: θ_i at A_i, ρ_i along the leg, the slider's
    # end pivoting on the platform at b_i
    legs=tuple(Leg(f"leg{i}", (LegJoint(f"theta{i}", "revolute", at=(f"A{i}x", f"A{i}y"),
                                        bodies=(f"stator{i}",)),
                               LegJoint(f"rho{i}", "prismatic", bodies=(f"slider{i}",))),
                   on_platform=(0, 0) if i == 1 else (f"b{i}x", f"b{i}y")) for i in (1, 2, 3)),
    passive_valid=passive_valid, links=links, characteristic_length=characteristic_length,
)
