"""A Mechanism built from a declaration alone (issue 22, step B): DeclaredMechanism against
the hand-written FiveBar.ls2n(), FiveBarDyad.lpjts_demo() and ThreeRPR.ipc(), with the
declarations' parameter values set from them (test_declarations.PARAMS).

Angles from the numerical solves are wrapped to (−π, π]; the hand-written closed forms are
not (q12 = atan2(r) − q11), so joint angles are compared modulo 2π.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_declarations import PARAMS

import pkmcross.simulation.loop as loop
from pkmcross.control import SingularityCTC
from pkmcross.core.errors import InputError
from pkmcross.model.declared import DeclaredMechanism
from pkmcross.model.mechanism import State
from pkmcross.model.robots.declared import DECLARED
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.plants.kkt import KKTPlant
from pkmcross.reference import paper_table2
from pkmcross.simulation import simulate

NAMES = ("five_bar", "five_bar_dyad", "three_rpr")
HAND = {"five_bar": FiveBar.ls2n(), "five_bar_dyad": FiveBarDyad.lpjts_demo(),
        "three_rpr": ThreeRPR.ipc()}
MODES = {"five_bar": [(1, 1), (1, -1), (-1, 1), (-1, -1)],
         "five_bar_dyad": [(1, 1), (1, -1), (-1, 1), (-1, -1)], "three_rpr": [(1, 1, 1)]}


@pytest.fixture(scope="module")
def mech():
    return {n: DeclaredMechanism(DECLARED[n], PARAMS[n](HAND[n])) for n in NAMES}


def wrapped(a):
    return np.pi - np.mod(np.pi - np.asarray(a, float), 2 * np.pi)


def angle_diff(a, b, units):
    d = np.asarray(a, float) - np.asarray(b, float)
    return np.where(np.asarray(units) == "rad", wrapped(d), d)


def reachable_points(name, n, seed, margin=0.003):
    """Seeded random points of the hand-written workspace, away from type 2 (|s| > 1e-2)."""
    hand, rng, out = HAND[name], np.random.default_rng(seed), []
    x0, x1, y0, y1 = hand.bounding_box(pad=0.0)
    while len(out) < n:
        x = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)]
                     + ([rng.uniform(-np.pi, np.pi)] if hand.n_dof == 3 else []))
        if hand.in_workspace(x, margin=margin):
            qa = hand.igm(x, hand.working_mode_default)
            if abs(hand.type2_indicator(x, qa)) > 1e-2:
                out.append(x)
    return out


def same_rows(a, b, units, tol):
    """Every row of a matches a row of b within tol (angles modulo 2π) and vice versa."""
    a, b = np.asarray(a, float).reshape(-1, len(units)), np.asarray(b, float).reshape(-1, len(units))
    if len(a) != len(b):
        return False
    for A, B in ((a, b), (b, a)):
        for r in A:
            if not any(np.max(np.abs(angle_diff(r, q, units))) <= tol for q in B):
                return False
    return True


# ---------------------------------------------------------------- geometric models
@pytest.mark.parametrize("name", NAMES)
def test_igm_equals_the_closed_form_in_every_working_mode(mech, name):
    m, hand = mech[name], HAND[name]
    for x in reachable_points(name, 12, seed=1):
        for wm in MODES[name]:
            d = angle_diff(m.igm(x, wm), hand.igm(x, wm), hand.joint_units)
            assert np.max(np.abs(d)) <= 1e-10, (x, wm)
            assert m.working_mode(x, m.igm(x, wm)) == hand.working_mode(x, hand.igm(x, wm)) == wm


def test_dgm_branches_are_the_five_bars_closed_form(mech):
    m, hand, rng = mech["five_bar"], HAND["five_bar"], np.random.default_rng(2)
    counts = set()
    for _ in range(25):
        qa = rng.uniform(-np.pi, np.pi, 2) if len(counts) < 2 else \
            hand.igm(reachable_points("five_bar", 1, rng.integers(1 << 30))[0], (1, -1))
        ref = hand.dgm_branches(qa)
        counts.add(len(ref))
        assert same_rows(m.dgm_branches(qa), ref, ("m", "m"), 1e-9), qa
    assert counts >= {0, 2}


def test_dgm_branches_of_the_three_rpr_have_0_2_4_and_6_real_solutions_as_the_sextic(mech):
    m, hand, rng = mech["three_rpr"], HAND["three_rpr"], np.random.default_rng(3)
    seen = {}
    for _ in range(400):
        qa = rng.uniform(0.1, 0.4, 3)
        k = len(hand.dgm_branches(qa))
        if seen.get(k, 0) < 3:
            seen[k] = seen.get(k, 0) + 1
            assert same_rows(m.dgm_branches(qa), hand.dgm_branches(qa), ("m", "m", "rad"),
                             1e-9), qa
        if all(seen.get(k, 0) >= 3 for k in (0, 2, 4, 6)):
            break
    qa6 = np.array([0.1498, 0.1538, 0.12])              # the six assembly modes of IPC 1998
    assert len(m.dgm_branches(qa6)) == 6
    assert all(seen.get(k, 0) >= 3 for k in (0, 2, 4, 6)), seen


@pytest.mark.parametrize("name", NAMES)
def test_passive_joints_and_their_branches_equal(mech, name):
    m, hand = mech[name], HAND[name]
    units = ("rad",) * hand.n_d
    for x in reachable_points(name, 8, seed=4, margin=0.005):
        qa = hand.igm(x, hand.working_mode_default)
        assert np.max(np.abs(angle_diff(m.passive(x, qa), hand.passive(x, qa), units))) <= 1e-10
        assert same_rows(m.passive_branches(x, qa), hand.passive_branches(x, qa), units, 1e-9)
        if name == "five_bar_dyad":          # ordered as the hand-written: elbow +1 first
            assert np.all(np.sign(np.sin(m.passive_branches(x, qa)[:, 1])) == [1, -1])


@pytest.mark.parametrize("name", NAMES)
def test_modes_and_indicators_equal(mech, name):
    m, hand = mech[name], HAND[name]
    pts = reachable_points(name, 10, seed=5)
    for x in pts:
        for wm in MODES[name]:
            qa = hand.igm(x, wm)
            assert m.assembly_mode(x, qa) == hand.assembly_mode(x, qa)
            assert abs(m.type2_indicator(x, qa) - hand.type2_indicator(x, qa)) <= 1e-10
            qd = hand.passive(x, qa)
            li, lh = m.lpjts_indicator(x, qa, qd), hand.lpjts_indicator(x, qa, qd)
            if name == "five_bar_dyad":
                # det Jd over its columns' norms, l31 sin q32 / |x − C|, not over l31 l32:
                # the sign and the zeros of the hand-written sin q32, another scale
                assert np.sign(li) == np.sign(lh) and abs(li) <= 1 + 1e-12
            else:
                assert abs(li - lh) <= 1e-10
    P = np.array(pts)
    for wm in MODES[name]:
        a, b = m.singularity_indicator(P, wm), hand.singularity_indicator(P, wm)
        assert np.max(np.abs(a - b)) <= 1e-10


def test_the_lpjts_indicator_vanishes_on_the_dyads_stretched_circle(mech):
    m, hand = mech["five_bar_dyad"], HAND["five_bar_dyad"]
    x = np.array([0.0, 0.13])                                  # |x − C| = l31 + l32
    qa = hand.igm(x, hand.working_mode_default)
    qd = m.passive(x, qa)
    # a double root of h_a: located to about the square root of the residual
    # (measured 1.2e-7); the indicator is then l31 sin q32 / |x − C| = q32 / 2
    assert abs(qd[1]) < 1e-6 and abs(m.lpjts_indicator(x, qa, qd) - qd[1] / 2) < 1e-12
    x2 = np.array([0.02, 0.14])
    qa2 = hand.igm(x2, hand.working_mode_default)
    for qd2 in m.passive_branches(x2, qa2):
        r = np.linalg.norm(x2 - np.array([0.0, 0.23]))
        assert np.isclose(m.lpjts_indicator(x2, qa2, qd2), 0.05 * np.sin(qd2[1]) / r,
                          rtol=1e-12)


@pytest.mark.parametrize("name", NAMES)
def test_in_workspace_equals_on_a_grid_but_a_band_of_1e_4_m_at_the_boundary(mech, name):
    m, hand = mech[name], HAND[name]
    x0, x1, y0, y1 = hand.bounding_box(pad=0.01)
    if name == "five_bar_dyad":             # around the dyad's disc |x − C| <= 0.1 m
        x0, x1, y0, y1 = -0.11, 0.11, 0.12, 0.19
    nx, ny = (23, 19) if name == "five_bar_dyad" else (37, 31)
    X, Y = np.meshgrid(np.linspace(x0, x1, nx), np.linspace(y0, y1, ny))
    phis = [0.0, 0.3, -1.2] if hand.n_dof == 3 else [None]
    band = 1e-4
    for phi in phis:
        P = np.stack([X, Y] + ([np.full_like(X, phi)] if phi is not None else []), -1)
        P = P.reshape(-1, hand.n_dof)
        near = np.zeros(len(P), bool)
        inside = hand.in_workspace(P)
        for j in range(2):
            for sgn in (1, -1):
                Q = P.copy()
                Q[:, j] += sgn * band
                near |= hand.in_workspace(Q) != inside
        got = m.in_workspace(P)
        assert inside.sum() > 40 and (~inside).sum() > 40
        assert np.array_equal(got[~near], inside[~near]), P[~near][got[~near] != inside[~near]]


@pytest.mark.parametrize("name, p", [("five_bar", (0.0, 0.1)), ("five_bar", (-0.03, 0.06)),
                                     ("three_rpr", (0.0811, 0.1223, 0.3))])
def test_nearest_singular_within_1e_6_m_of_the_hand_written(mech, name, p):
    m, hand = mech[name], HAND[name]
    wm = hand.working_mode_default
    xs, d = m.nearest_singular(np.array(p), wm)
    xh, dh = hand.nearest_singular(np.array(p), wm)
    assert np.max(np.abs(angle_diff(xs, xh, hand.coordinate_units) * hand.x_weights)) <= 1e-6
    assert abs(d - dh) <= 1e-6
    assert abs(m.singularity_indicator(xs, wm)) < 1e-9


def test_dgm_consistent_clips_an_unassemblable_reading_to_a_close_type2_configuration(mech):
    m, hand = mech["five_bar"], HAND["five_bar"]
    xs, _ = hand.nearest_singular(np.array([0.0, 0.1]), (1, -1))
    qs = hand.igm(xs, (1, -1))
    x = xs + np.array([0.0, 1e-3])
    for sgn in (1, -1):                 # a reading 1e-3 rad past the fold, either way
        qa = qs + sgn * np.array([-1e-3, 1e-3])
        if len(hand.dgm_branches(qa)) == 0:
            break
    assert len(hand.dgm_branches(qa)) == 0 and len(m.dgm_branches(qa)) == 0
    xc, q_used = m.dgm_consistent(qa, x)
    h, _ = m.closures(xc, q_used, np.zeros(2))
    assert np.max(np.abs(h)) < 1e-12                           # an assemblable configuration
    assert abs(m.type2_indicator(xc, q_used)) < 1e-2           # next to the type 2 locus
    xh, qh = hand.dgm_consistent(qa, x)
    assert np.max(np.abs(q_used - qa)) < 3e-3 and np.max(np.abs(xc - xh)) < 1e-3
    assert np.allclose(m.dgm(qa, previous=x, clip=True), xc, atol=1e-12)
    with pytest.raises(InputError, match="cannot be assembled"):
        m.dgm(qa, previous=x)


# ---------------------------------------------------------------- the rest of the interface
@pytest.mark.parametrize("name", NAMES)
def test_names_units_weights_friction_and_figures_equal(mech, name):
    m, hand = mech[name], HAND[name]
    assert (m.n_dof, m.n_d) == (hand.n_dof, hand.n_d)
    assert m.coordinate_units == tuple(hand.coordinate_units)
    assert m.joint_units == tuple(hand.joint_units) and m.effort_units == hand.effort_units
    assert np.allclose(m.x_weights, hand.x_weights, rtol=1e-14, atol=0)
    assert m.working_mode_default == tuple(hand.working_mode_default)
    for v in ([0.3, -0.2, 0.1], [-1e-3, 2.0, 0.0]):
        qd = np.array(v[:hand.n_dof])
        for vc in (0.0, 0.01):
            assert np.allclose(m.friction(qd, vc), hand.friction(qd, vc), rtol=1e-14, atol=0)
    assert np.allclose(m.fixed_points(), hand.fixed_points(), atol=1e-15)
    x = reachable_points(name, 1, seed=6)[0]
    qa = hand.igm(x, hand.working_mode_default)
    qd = hand.passive(x, qa)
    got, ref = m.link_polylines(x, qa, qd), hand.link_polylines(x, qa, qd)
    assert len(got) == len(ref) and all(np.allclose(a, b, atol=1e-14) for a, b in zip(got, ref))
    s = hand.state(x, qa, x_dot=np.full(hand.n_dof, 0.1))
    k1, k2 = m.kinematics(s), hand.kinematics(s)
    assert np.allclose(k1.A, k2.A, atol=1e-13) and np.allclose(k1.d, k2.d, atol=1e-12)


def test_scaled_shifted_and_replace_follow_the_hand_written(mech):
    m, hand = mech["five_bar"], HAND["five_bar"]
    x = np.array([0.01, 0.14])
    a, b = m.shifted({"l11": 2e-3, "A21x": -1e-3}), hand.shifted({"l11": 2e-3, "A21x": -1e-3})
    assert np.max(np.abs(a.igm(x, (1, -1)) - b.igm(x, (1, -1)))) <= 1e-10
    assert np.max(np.abs(a.igm(x, (1, -1)) - m.igm(x, (1, -1)))) > 1e-3
    qa = b.igm(x, (1, -1))
    s = State(qa, b.passive(x, qa), x, np.array([0.2, -0.1]), np.zeros(2), np.zeros(2))
    c, e = m.scaled({"zz11": 1.5, "fs21": 2.0}), hand.scaled({"zz11": 1.5, "fs21": 2.0})
    assert np.allclose(c.dynamics(s).Ma, e.dynamics(s).Ma, atol=1e-15)
    assert np.allclose(c.dynamics(s).ca, e.dynamics(s).ca, atol=1e-15)
    assert m.replace(l12=0.1).parameters["l12"] == 0.1 and m.parameters["l12"] == hand.l12
    assert m.replace(working_mode_default=(-1, 1)).working_mode_default == (-1, 1)
    assert "rho_min" not in mech["three_rpr"].geometry_parameter_names
    assert mech["three_rpr"].dynamic_parameter_names[0] == "m"
    assert m == DeclaredMechanism(DECLARED["five_bar"], PARAMS["five_bar"](hand))
    assert hash(m) == hash(DeclaredMechanism(DECLARED["five_bar"], PARAMS["five_bar"](hand)))


def test_a_declared_closed_form_is_used_and_an_undeclared_length_is_derived(mech):
    hand = HAND["five_bar"]
    calls = []

    def igm(p, x, wm):
        calls.append(tuple(x))
        return hand.igm(x, wm)

    r = dataclasses.replace(DECLARED["five_bar"], igm=igm)
    m = DeclaredMechanism(r, PARAMS["five_bar"](hand))
    x = np.array([0.0, 0.15])
    assert np.array_equal(m.igm(x, (1, -1)), hand.igm(x, (1, -1))) and calls
    # no declared characteristic length: the platform's radius of gyration √(Izz/m)
    r3 = dataclasses.replace(DECLARED["three_rpr"], characteristic_length=None)
    m3 = DeclaredMechanism(r3, dict(PARAMS["three_rpr"](HAND["three_rpr"]), Izz=4e-3))
    assert np.isclose(m3.x_weights[2], np.sqrt(4e-3 / 1.0), rtol=1e-14)


@pytest.mark.parametrize("call, match", [
    (lambda m: m.igm([0.0, 0.15, 0.0], (1, -1)), r"x must have shape \(2,\)"),
    (lambda m: m.igm([0.0, 0.15], (1, 0)), r"working_mode must be 2 signs.*got \(1, 0\)"),
    (lambda m: m.igm([0.0, 0.5], (1, -1)), r"x=\[0.0, 0.5\] is outside the workspace"),
    (lambda m: m.igm([np.nan, 0.1], (1, -1)), r"x must be finite"),
    (lambda m: m.replace(l13=0.1), r"no parameter\(s\) \['l13'\]"),
    (lambda m: m.replace(m3=-1.0), r"m3=-1.0 kg .*expected >= 0"),
    (lambda m: m.replace(fs11=-0.1), r"coulomb fs11=-0.1 .*expected >= 0"),
    (lambda m: m.scaled({"l11": 2.0}), r"unknown dynamic parameters \['l11'\]"),
    (lambda m: m.shifted({"l11": "a"}), r"l11='a': expected a finite number"),
    (lambda m: DeclaredMechanism("five_bar"), r"robot must be a Robot declaration, got str"),
])
def test_bad_input_is_refused_naming_the_value(mech, call, match):
    with pytest.raises((InputError, TypeError), match=match):
        call(mech["five_bar"])


def test_the_dyad_refuses_a_point_it_cannot_reach(mech):
    m, hand = mech["five_bar_dyad"], HAND["five_bar_dyad"]
    x = np.array([0.0, 0.1])                                   # |x − C| = 0.13 > 0.1
    qa = hand.igm(x, hand.working_mode_default)
    with pytest.raises(InputError, match=r"cannot close the loops"):
        m.passive(x, qa)
    assert not m.in_workspace(x) and len(m.passive_branches(x, qa)) == 0


# ---------------------------------------------------------------- end to end
def test_the_declared_five_bar_controller_crosses_twice_with_the_hand_written_torques(
        mech, monkeypatch):
    """SingularityCTC (numpy) on the DeclaredMechanism, tracking paper-table2 planned on it,
    on the numpy KKTPlant of the hand-written FiveBar; the hand-written controller, fed the
    same measurements, gives the same torques to 1e-9 N·m."""
    m, hand = mech["five_bar"], HAND["five_bar"]
    ref = paper_table2(m)
    assert [(c.assembly_mode_before, c.assembly_mode_after) for c in ref.crossings] == \
        [(1, -1), (-1, 1)]
    # simulate refuses a plant of another mechanism class than the reference's: here the
    # hand-written physics under the declared model is the point of the test
    monkeypatch.setattr(loop, "_check_mechanisms", lambda *a: None)
    ctrl = SingularityCTC(m, ref, 900, 60, backend="numpy")
    res = simulate(KKTPlant(hand, dt=1e-3, backend="numpy"), ctrl, ref, rate_hz=200.0,
                   loop="python")
    assert res.status == "ok" and res.metrics["all_crossings_succeeded"]
    assert len(res.metrics["crossings"]) == 2
    twin = SingularityCTC(hand, paper_table2(hand), 900, 60, backend="numpy")
    k = np.arange(res.n_valid)
    tau = np.array([twin.step(res.t[i], res.qa[i], res.qa_dot[i]) for i in k])
    assert np.max(np.abs(tau - res.tau_cmd[k])) <= 1e-9


def test_the_coupled_block_solver_agrees_with_the_polynomial_one(mech):
    """The multi-start path (used for a closure that is not a polynomial in one joint, like
    the dyad's), forced on the five-bar's legs, finds the same IGM and passive joints."""
    hand = HAND["five_bar"]
    m = DeclaredMechanism(DECLARED["five_bar"], PARAMS["five_bar"](hand))
    object.__setattr__(m, "_igm_blocks", [([0, 1], [0, 1], "multi", 0)])
    object.__setattr__(m, "_pas_blocks", [([0, 1], [0, 1], "multi", 0)])
    for x in reachable_points("five_bar", 2, seed=7):
        for wm in MODES["five_bar"]:
            assert np.max(np.abs(wrapped(m.igm(x, wm) - hand.igm(x, wm)))) <= 1e-10
        qa = hand.igm(x, (1, -1))
        assert np.max(np.abs(wrapped(m.passive(x, qa) - hand.passive(x, qa)))) <= 1e-10


@pytest.mark.parametrize("name", NAMES)
def test_type1_margin_without_the_passive_solve(mech, name):
    """The declared type 1 margin takes B = ∂h/∂qa without solving the passive joints (h
    does not depend on them): equal to the base class's 1/κ(B) at the solved state, at poses
    along the hand-written robot's preset; and check_path, which maps a declared robot's
    path with its vectorised IGM, refuses a point out of reach as it does for the
    hand-written robot."""
    from pkmcross.model.mechanism import Mechanism
    from pkmcross.reference import lpjts_demo, rpr_crossing
    from pkmcross.reference.base import check_path
    m, h = mech[name], HAND[name]
    r = {"five_bar": paper_table2, "five_bar_dyad": lpjts_demo, "three_rpr": rpr_crossing}[name](h)
    t = np.linspace(r.t_start, r.t_end, 60)
    xs = r.cartesian(t)[0]
    wm = r.working_mode
    for xi in xs[::6]:
        q = m.igm(xi, wm)
        assert m.type1_margin(xi, q) == pytest.approx(Mechanism.type1_margin(m, xi, q),
                                                      rel=1e-12, abs=1e-15)
    check_path(m, t, xs, wm, "path", 1e-3)              # reachable everywhere on both
    far = xs.copy()
    far[30] = xs[30] + 10.0                             # 10 m away: out of reach
    for mm in (m, h):
        with pytest.raises(ValueError, match=r"path: the path leaves the workspace at t="):
            check_path(mm, t, far, wm, "path", 1e-3)
