"""The planar five-bar (paper sec. 4, Fig. 3) as a declaration (issue 22).

Leg i ∈ {1, 2}: an actuated revolute joint at the base point A_i1 (absolute angle q_i1), a
proximal link of length l_i1 to the elbow A_i2 = A_i1 + l_i1 u(q_i1), a distal link of length
l_i2 to the end-effector A_i3 = x. Passive joints with dynamics qd = (q12, q22): each distal
angle relative to its proximal link, so the distal link points along θ_i = q_i1 + q_i2.

Closures, with r_i = x − A_i2 (the distal link as seen from the elbow)::

    h_i   = ½ (|r_i|² − l_i2²)     the distal link has its length       → A, B, b
    h_a,i = r_i · u⊥(θ_i)          and points along θ_i                 → Jx, Ja, Jd, d

Virtual tree: each proximal link turns about its base axis with the grouped inertia zz_i1 of
the identified model (eq. 57); each distal link (mass m_i2, centre of mass c_i2 from the
elbow along the link, inertia I_i2 about it) hangs from its elbow; the platform is the point
mass m3 grouped at the end-effector (eq. 56). Friction per eq. (58). Defaults: the LS2N
five-bar (geometry as inferred in DESIGN.md, base parameters of sec. 4.1).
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


def _legs(s, p, qa):
    """(base A_i1, elbow A_i2) of each leg."""
    out = []
    for base, l1, q in (((p.A11x, p.A11y), p.l11, qa.q11), ((p.A21x, p.A21y), p.l21, qa.q21)):
        out.append((base, s.add(base, s.scale(l1, s.u(q)))))
    return out


def h(s, p, x, qa):
    return [s.dot(r, r) / 2 - l2**2 / 2
            for r, l2 in ((s.sub(x, elbow), l2) for (_, elbow), l2 in
                          zip(_legs(s, p, qa), (p.l12, p.l22)))]


def h_a(s, p, x, qa, qd):
    thetas = (qa.q11 + qd.q12, qa.q21 + qd.q22)
    return [s.dot(s.sub(x, elbow), s.uperp(th))
            for (_, elbow), th in zip(_legs(s, p, qa), thetas)]


def bodies(s, p, x, qa, qd):
    (b1, e1), (b2, e2) = _legs(s, p, qa)
    th1, th2 = qa.q11 + qd.q12, qa.q21 + qd.q22
    return [
        Body("proximal1", "tree", mass=0, com=b1, angle=qa.q11, inertia=p.zz11),
        Body("proximal2", "tree", mass=0, com=b2, angle=qa.q21, inertia=p.zz21),
        Body("distal1", "tree", mass=p.m12, com=s.add(e1, s.scale(p.c12, s.u(th1))),
             angle=th1, inertia=p.I12),
        Body("distal2", "tree", mass=p.m22, com=s.add(e2, s.scale(p.c22, s.u(th2))),
             angle=th2, inertia=p.I22),
        Body("platform", "platform", mass=p.m3, com=(x.x, x.y)),
    ]


def working_modes(s, p, x, qa):
    """ρ_i = sign((x − A_i1) × (A_i2 − A_i1)): the elbow of leg i left (+1) or right (−1) of
    the line from its base to the end-effector."""
    return [s.cross(s.sub(x, base), s.sub(elbow, base)) for base, elbow in _legs(s, p, qa)]


def passive_valid(s, p, x, qa, qd):
    """The distal link points from its elbow to the end-effector (h_a also vanishes at
    θ_i + π)."""
    thetas = (qa.q11 + qd.q12, qa.q21 + qd.q22)
    return [s.dot(s.sub(x, elbow), s.u(th)) for (_, elbow), th in zip(_legs(s, p, qa), thetas)]


def links(s, p, x, qa, qd):
    """Each leg: base joint → elbow → end-effector."""
    return [(base, elbow, (x.x, x.y)) for base, elbow in _legs(s, p, qa)]


G, D = "geometric", "dynamic"
DECLARATION = Robot(
    name="five_bar",
    doc=__doc__,
    parameters=(
        Parameter("A11x", "m", G, -0.059, doc="base joint of leg 1"),
        Parameter("A11y", "m", G, 0.0),
        Parameter("A21x", "m", G, 0.059, doc="base joint of leg 2"),
        Parameter("A21y", "m", G, 0.0),
        Parameter("l11", "m", G, 0.09, doc="proximal link of leg 1"),
        Parameter("l12", "m", G, 0.09, doc="distal link of leg 1"),
        Parameter("l21", "m", G, 0.09, doc="proximal link of leg 2"),
        Parameter("l22", "m", G, 0.09, doc="distal link of leg 2"),
        # the identified base set of sec. 4.1 (eqs. 56–58)
        Parameter("zz11", "kg·m²", D, 0.0133, base=True, doc="grouped inertia, proximal 1"),
        Parameter("zz21", "kg·m²", D, 0.0142, base=True, doc="grouped inertia, proximal 2"),
        Parameter("m3", "kg", D, 0.537, base=True, doc="point mass grouped at the end-effector"),
        Parameter("fs11", "N·m", D, 0.345, base=True, doc="Coulomb friction, joint q11"),
        Parameter("fs21", "N·m", D, 0.430, base=True, doc="Coulomb friction, joint q21"),
        Parameter("foff11", "N·m", D, 0.0855, base=True, doc="friction offset, joint q11"),
        Parameter("foff21", "N·m", D, 0.0, base=True, doc="friction offset, joint q21"),
        # what the identified model leaves at zero
        Parameter("fv11", "N·m·s/rad", D, 0.0, doc="viscous friction, joint q11"),
        Parameter("fv21", "N·m·s/rad", D, 0.0, doc="viscous friction, joint q21"),
        Parameter("m12", "kg", D, 0.0, doc="distal link 1 mass"),
        Parameter("m22", "kg", D, 0.0, doc="distal link 2 mass"),
        Parameter("c12", "m", D, 0.0, doc="elbow to centre of mass, distal link 1"),
        Parameter("c22", "m", D, 0.0, doc="elbow to centre of mass, distal link 2"),
        Parameter("I12", "kg·m²", D, 0.0, doc="distal link 1 inertia about its centre of mass"),
        Parameter("I22", "kg·m²", D, 0.0, doc="distal link 2 inertia about its centre of mass"),
    ),
    x=(Coordinate("x", "m"), Coordinate("y", "m")),
    qa=(Joint("q11", "rad", "revolute"), Joint("q21", "rad", "revolute")),
    qd=(Joint("q12", "rad", "revolute"), Joint("q22", "rad", "revolute")),
    h=h, h_a=h_a, bodies=bodies,
    friction=(Friction("q11", coulomb="fs11", viscous="fv11", offset="foff11"),
              Friction("q21", coulomb="fs21", viscous="fv21", offset="foff21")),
    # the legs as chains for the Pinocchio plant: each distal tip pivots on the platform point
    legs=(Leg("leg1", (LegJoint("q11", "revolute", at=("A11x", "A11y"), bodies=("proximal1",)),
                       LegJoint("q12", "revolute", at=("l11", 0), bodies=("distal1",))),
              tip=("l12", 0)),
          Leg("leg2", (LegJoint("q21", "revolute", at=("A21x", "A21y"), bodies=("proximal2",)),
                       LegJoint("q22", "revolute", at=("l21", 0), bodies=("distal2",))),
              tip=("l22", 0))),
    working_modes=working_modes, working_mode_default=(1, -1), passive_valid=passive_valid,
    links=links,
)
