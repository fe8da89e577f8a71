"""The Pinocchio plant built from a declaration (issue 22, item 3) against the hand-written
Pinocchio plants, over the three declared robots.

Both are Pinocchio's constrained dynamics of the same bodies, built differently (here one
chain per leg and a free platform with every tip pinned; there a single chain or the platform
on leg 1, anchor masses pinned to the ground): they agree to rounding. Measured worst over
the states below: 1.4e-12 relative in (q̈a, ẍ) (the dyad at its default parameters, its
singular states included), and over the 0.5 s open-loop runs 1.5e-12 in qa and x.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_declarations import DEFAULT, MASSIVE, PARAMS, random_states, singular_states

from pkmcross.core.errors import InputError
from pkmcross.model.declaration import DeclarationError, Leg, LegJoint
from pkmcross.model.robots.declared import DECLARED
from pkmcross.plants.pinocchio_declared import PinocchioDeclared
from pkmcross.plants.pinocchio_five_bar import PinocchioFiveBar
from pkmcross.plants.pinocchio_five_bar_dyad import PinocchioFiveBarDyad
from pkmcross.plants.pinocchio_three_rpr import PinocchioThreeRPR

NAMES = ("five_bar", "five_bar_dyad", "three_rpr")
HAND_WRITTEN = {"five_bar": PinocchioFiveBar, "five_bar_dyad": PinocchioFiveBarDyad,
                "three_rpr": PinocchioThreeRPR}
#: forward dynamics, relative to the largest component (the brief's bound; measured ≤ 1.4e-12)
RTOL_FD = 1e-8
#: 0.5 s open loop, m and rad (the brief's bound; measured ≤ 1.5e-12)
TOL_RUN = 1e-6
#: loop drift over the 0.5 s runs, m: the hand-written plants' tests' bound
DRIFT = 1e-9


def plants(name, robot):
    return PinocchioDeclared(DECLARED[name], PARAMS[name](robot)), HAND_WRITTEN[name](robot)


def states(name, robot):
    """Seeded random states and (for the default robots) the exactly singular ones."""
    out = [s for s, _ in random_states(name, robot, 12, 11)]
    if robot is DEFAULT[name]:
        for kind, s, _ in singular_states(name, robot):
            if kind == "lpjts":     # the stretched dyad: only ẋ ⟂ (x − C) closes its loop
                u = (s.x - np.asarray(robot.C)) / np.linalg.norm(s.x - np.asarray(robot.C))
                s = robot.state(s.x, s.qa, x_dot=s.x_dot - (s.x_dot @ u) * u, qd=s.qd)
            out.append(s)
    return out


def pair(P, H, name, s):
    """The same state in both plants (the hand-written five-bar takes no qd)."""
    kw = {} if name == "five_bar" else {"qd": s.qd, "qd_dot": s.qd_dot}
    return (P.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, qd=s.qd, qd_dot=s.qd_dot),
            H.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, **kw))


@pytest.mark.parametrize("which", ("massive", "default"))
@pytest.mark.parametrize("name", NAMES)
def test_forward_dynamics_equal_the_hand_written_plant(name, which):
    """(q̈a, ẍ) under a seeded random effort at seeded random states — and at exactly type 2
    (and, for the dyad, LPJTS) singular ones — equal the hand-written Pinocchio plant's to
    1e-8 relative; the states read back as given and the loops close."""
    robot = (MASSIVE if which == "massive" else DEFAULT)[name]
    P, H = plants(name, robot)
    rng = np.random.default_rng(5)
    n_singular, worst = 0, 0.0
    for s in states(name, robot):
        zp, zh = pair(P, H, name, s)
        np.testing.assert_allclose(P.platform(zp)[1], s.x_dot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(P.joints(zp)[1], s.qa_dot, rtol=0, atol=1e-12)
        np.testing.assert_allclose(P.passive_joints(zp)[0], s.qd, rtol=0, atol=1e-12)
        assert max(P.loop_drifts(zp)) < 1e-12
        n_singular += abs(H.type2_indicator(zh)) < 1e-9
        tau = rng.normal(size=robot.n_dof) * (2.0 if name == "three_rpr" else 0.5)
        (qp, xp), (qh, xh) = P.joint_acceleration(zp, tau), H.joint_acceleration(zh, tau)
        for got, want in ((qp, qh), (xp, xh)):
            np.testing.assert_allclose(got, want, rtol=RTOL_FD,
                                       atol=RTOL_FD * np.abs(want).max())
            worst = max(worst, np.abs(got - want).max() / np.abs(want).max())
    print(f"\n{name} ({which}): worst relative |Δ(q̈a, ẍ)| {worst:.1e}")
    assert n_singular >= (3 if which == "default" else 0)   # the singular states were tested


PRESETS = {  # preset, effort (constant (−1)^i a, or a sin(4πt + 2i)), what the run crosses
    "five_bar": ("paper_table2", "sin", 1.0, "type2"),
    "five_bar_dyad": ("lpjts_demo", "const", 0.5, "lpjts"),
    "three_rpr": ("rpr_crossing", "const", 1.0, "type2"),
}


@pytest.mark.parametrize("name", NAMES)
def test_open_loop_run_equals_the_hand_written_plant(name):
    """0.5 s open loop from the preset's start (RK4 at 1e-4 s, ZOH every 1 ms), through at
    least one singularity: qa and x equal the hand-written plant's to 1e-6 (m, rad), and
    the loops drift by less than 1e-9 m (measured ≤ 2.1e-10, the dyad crossing its LPJTS
    singularity three times; the hand-written plant drifts as much there)."""
    from pkmcross import reference
    preset, kind, amp, crossing = PRESETS[name]
    ref = getattr(reference, preset)()
    robot = DEFAULT[name]
    P, H = plants(name, robot)
    s = ref.state(ref.t_start)
    zp, zh = P.initial_state(s.x, s.qa), H.initial_state(s.x, s.qa)
    sign = [np.sign(getattr(P, f"{crossing}_indicator")(zp))]
    worst_q = worst_x = drift = 0.0
    for k in range(500):
        i = np.arange(robot.n_dof)
        tau = amp * ((-1.0) ** i if kind == "const" else np.sin(4 * np.pi * k * 1e-3 + 2 * i))
        zp, zh = P.step(zp, tau, 1e-3), H.step(zh, tau, 1e-3)
        worst_q = max(worst_q, np.abs(P.joints(zp)[0] - H.joints(zh)[0]).max())
        worst_x = max(worst_x, np.abs(P.platform(zp)[0] - H.platform(zh)[0]).max())
        drift = max(drift, P.loop_drift(zp))
        sign.append(np.sign(getattr(P, f"{crossing}_indicator")(zp)))
    print(f"\n{name}: 0.5 s open loop, max |Δqa| {worst_q:.1e}, max |Δx| {worst_x:.1e}, "
          f"drift {drift:.1e} m, {crossing} crossings {int(np.sum(np.diff(sign) != 0))}")
    assert np.any(np.diff(sign) != 0), f"the run does not cross its {crossing} singularity"
    assert worst_q < TOL_RUN and worst_x < TOL_RUN
    assert drift < DRIFT


@pytest.mark.parametrize("name", NAMES)
def test_initial_state_defaults_and_indicators_follow_the_hand_written_plant(name):
    """At rest from (x, qa) alone the passive branch is the hand-written plant's default
    (the dyad elbow up); the type 2 indicator equals the hand-written one (1e-12), the LPJTS
    one has its sign; ẋ solved from q̇a alone (3-RPR) or q̇a from ẋ alone equals the given
    state's; qa that does not close the loops is refused."""
    robot = DEFAULT[name]
    P, H = plants(name, robot)
    for s in [s for s, _ in random_states(name, robot, 6, 2)]:
        zp, zh = P.initial_state(s.x, s.qa), H.initial_state(s.x, s.qa)
        if name != "five_bar":
            np.testing.assert_allclose(P.passive_joints(zp)[0], H.passive_joints(zh)[0],
                                       rtol=0, atol=1e-12)
        assert not np.any(zp[P.nq:])
        np.testing.assert_allclose(P.type2_indicator(zp), H.type2_indicator(zh), rtol=0,
                                   atol=1e-12)
        assert np.sign(P.lpjts_indicator(zp)) == np.sign(H.lpjts_indicator(zh))
        z1 = P.initial_state(s.x, s.qa, x_dot=s.x_dot, qd=s.qd)
        np.testing.assert_allclose(P.joints(z1)[1], s.qa_dot, rtol=0, atol=1e-10)
        z2 = P.initial_state(s.x, s.qa, qa_dot=s.qa_dot, qd=s.qd)
        np.testing.assert_allclose(P.platform(z2)[1], s.x_dot, rtol=0, atol=1e-9)
    with pytest.raises(InputError, match="do not close leg"):
        P.initial_state(s.x, np.asarray(s.qa) + 0.05, qd=s.qd)
    with pytest.raises(InputError, match="contradict"):
        P.initial_state(s.x, s.qa, x_dot=s.x_dot, qa_dot=np.asarray(s.qa_dot) + 0.1, qd=s.qd)


def test_describe_names_the_declaration_and_the_plant_has_no_compiled_twin():
    P = PinocchioDeclared(DECLARED["three_rpr"], {"m": 2.0})
    d = P.describe()
    assert d["plant"] == "PinocchioDeclared" and d["declaration"] == "three_rpr"
    assert d["source"].endswith("three_rpr/declaration.py")
    assert d["params"]["m"] == 2.0 and d["legs"] == ["leg1", "leg2", "leg3"]
    assert 0 < d["anchor_mass"] < 2.0 / 3
    assert P.compiled() is None and (P.n_dof, P.n_d) == (3, 3)
    from pkmcross.reference import rpr_crossing
    ref = rpr_crossing()
    s = ref.state(ref.t_start)
    assert len(P.loop_drifts(P.initial_state(s.x, s.qa))) == 3     # one per leg


# ---------------------------------------------------------------- refusals
def _replace_leg(robot, i, **kw):
    legs = list(robot.legs)
    legs[i] = dataclasses.replace(legs[i], **kw)
    return dataclasses.replace(robot, legs=tuple(legs))


def test_bad_declarations_and_values_are_refused_naming_what_is_wrong():
    fb = DECLARED["five_bar"]
    leg1 = fb.legs[0]
    with pytest.raises(InputError, match="declares no legs"):
        PinocchioDeclared(dataclasses.replace(fb, legs=()))
    with pytest.raises(InputError, match=r"no parameter\(s\) \['l99'\]"):
        PinocchioDeclared(fb, {"l99": 1.0})
    with pytest.raises(InputError, match="l11=nan"):
        PinocchioDeclared(fb, {"l11": float("nan")})
    # a distal joint placed at the wrong distance from the base joint: the distal link's
    # body does not move with its link
    wrong = (leg1.joints[0], dataclasses.replace(leg1.joints[1], at=("l12", 0.01)))
    with pytest.raises(InputError, match="body 'distal1' does not move rigidly"):
        PinocchioDeclared(_replace_leg(fb, 0, joints=wrong), MASSIVE_FB)
    # a body that no joint carries
    bare = (dataclasses.replace(leg1.joints[0], bodies=()), leg1.joints[1])
    with pytest.raises(InputError, match="body 'proximal1' of the tree is carried by no"):
        PinocchioDeclared(_replace_leg(fb, 0, joints=bare))
    with pytest.raises(InputError, match="bodies \\['elbow'\\] that bodies\\(\\) does not"):
        PinocchioDeclared(_replace_leg(fb, 0, joints=(
            leg1.joints[0], dataclasses.replace(leg1.joints[1], bodies=("distal1", "elbow")))))
    with pytest.raises(DeclarationError, match="legs use parameter 'l99', which is not"):
        PinocchioDeclared(_replace_leg(fb, 0, tip=("l99", 0)))
    with pytest.raises(InputError, match="the platform's bodies have no mass"):
        PinocchioDeclared(fb, {"m3": 0.0})
    from pkmcross.model.declaration import Coordinate
    with pytest.raises(InputError, match=r"\('m', 'rad'\); PinocchioDeclared expects"):
        PinocchioDeclared(dataclasses.replace(fb, x=(Coordinate("x", "m"),
                                                     Coordinate("y", "rad"))))


MASSIVE_FB = PARAMS["five_bar"](MASSIVE["five_bar"])


@pytest.mark.parametrize("legs, match", [
    ((Leg("leg1", (LegJoint("q11", "revolute"), LegJoint("q12", "revolute"))),),
     r"coordinates \['q21', 'q22'\] are in no leg"),
    ((Leg("leg1", (LegJoint("q11", "prismatic"),)),), "'q11' is prismatic but the declared"),
    ((Leg("leg1", (LegJoint("q11", "revolute", at=("1x", 0)),)),), "holds '1x'"),
    ((Leg("leg1", (LegJoint("q11", "revolute"),)), Leg("leg2", (LegJoint("q11", "revolute"),))),
     "joint 'q11' is in legs 'leg1' and 'leg2'"),
    ((Leg("leg1", ()),), "has no joint"),
    ((Leg("leg1", (LegJoint("l11", "revolute"),)),), "'l11' is also a parameter"),
    ((Leg("leg1", (LegJoint("q11", "helical"),)),), "type 'helical'"),
    ((Leg("leg1", (LegJoint("q11", "revolute"),), tip=(0, 0, 0)),), "tip is"),
])
def test_a_wrong_leg_is_refused_when_the_declaration_is_built(legs, match):
    with pytest.raises(DeclarationError, match=match) as e:
        dataclasses.replace(DECLARED["five_bar"], legs=legs)
    assert "five_bar/declaration.py" in str(e.value)
