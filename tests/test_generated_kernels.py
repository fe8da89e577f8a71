"""The numba kernels generated from each declaration (issue 22 item 2b,
:mod:`pkmcross.model.derive_nb`: the kernels the compiled code runs) held to the hand-written
numpy models (the five-bar, the dyad, the 3-RPR) and to the numpy oracle (the 3-RRR's DeclaredMechanism, whose geometric models
and indicators are computed numerically from the declared closures by complex step).

States: the seeded random consistent states of tests/test_declarations.py (every optional
mass present, rates off the manifold for exact partials), its exactly singular states (type
2, the dyad's LPJTS contact) and samples of the presets paper-table2, lpjts-demo and
rpr-crossing; for the 3-RRR seeded random reachable states and its preset rrr-crossing.

Tolerance: 1e-12 relative to each term's Frobenius norm (the same terms in another
operation order; measured worst printed by the tests).
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from test_declarations import (DEFAULT, MASSIVE, preset_states, random_states,
                               singular_states)

from pkmcross.model.derive_nb import nb_module, params
from pkmcross.model.mechanism import State
from pkmcross.model.robots.declared import ALL

#: generated vs hand-written / oracle, relative to the term's norm
RTOL = 1e-12
KIN = ("A", "B", "Jx", "Ja", "Jd", "b", "d")
DYN = ("Ma", "ca", "Md", "cd", "Mx", "cx")
HAND = ("five_bar", "five_bar_dyad", "three_rpr")


@functools.cache
def generated(name):
    return nb_module(ALL[name]).module


def rel(got, want) -> float:
    got, want = np.asarray(got, float), np.asarray(want, float)
    assert got.shape == want.shape
    den = max(np.linalg.norm(want), np.linalg.norm(got))
    return float(np.max(np.abs(got - want)) / den) if den > 0 else 0.0


def _arrays(n, nd):
    kin = [np.empty(s) for s in ((n, n), (n, n), (nd, n), (nd, n), (nd, nd), (n,), (nd,))]
    dyn = [np.empty(s) for s in ((n, n + nd), (n,), (nd, n + nd), (nd,), (n, n), (n,))]
    return kin, dyn


def gen_terms(mod, p, s: State, v_c=0.0):
    """Every generated term at s: dict name → array/float."""
    n, nd = len(s.qa), len(s.qd)
    kin, dyn = _arrays(n, nd)
    args = (s.x, s.qa, s.qd, s.x_dot, s.qa_dot, s.qd_dot)
    mod.kin(p, *args, *kin)
    mod.dyn(p, *args, v_c, *dyn)
    out = dict(zip(KIN, kin)) | dict(zip(DYN, dyn))
    h, ha, fr = np.empty(n), np.empty(nd), np.empty(n)
    mod.closures(p, s.x, s.qa, s.qd, h, ha)
    mod.friction(p, s.qa_dot, v_c, fr)
    out.update(h=h, ha=ha, friction=fr, type2=mod.type2_indicator(p, s.x, s.qa),
               lpjts=mod.lpjts_indicator(p, s.x, s.qa, s.qd))
    return out


def hand_terms(mech, s: State, v_c=0.0):
    """The hand-written numpy model's terms at s (Coulomb friction as tanh(q̇/v_c) in ca
    when v_c > 0, as the kernels)."""
    kin, dyn = mech.kinematics(s), mech.dynamics(s)
    out = {k: getattr(kin, k) for k in KIN} | {k: getattr(dyn, k) for k in DYN}
    fr = mech.friction(s.qa_dot, v_c)
    out["ca"] = dyn.ca - mech.friction(s.qa_dot, 0.0) + fr
    h, ha = mech.closures(s.x, s.qa, s.qd)
    out.update(h=h, ha=ha, friction=fr, type2=mech.type2_indicator(s.x, s.qa),
               lpjts=mech.lpjts_indicator(s.x, s.qa, s.qd))
    return out


def _off_manifold(s: State, rng):
    """The state with passive rates off the manifold (every partial exercised)."""
    return State(s.qa, s.qd, s.x, s.qa_dot, s.qd_dot + rng.normal(size=len(s.qd)), s.x_dot)


def _states(name, robot, seed):
    rng = np.random.default_rng(seed)
    out = [("random", _off_manifold(s, rng)) for s, _ in random_states(name, robot, 60, seed)]
    out += [(kind, s) for kind, s, _ in singular_states(name, robot)]
    return out


def compare_with_hand_written(name, robot, states, worst):
    mod = generated(name)
    p = params(robot)
    for kind, s in states:
        for v_c in (0.0, 0.02):
            g, w = gen_terms(mod, p, s, v_c), hand_terms(robot, s, v_c)
            # (h, h_a vanish here up to rounding: held off the manifold in the next test)
            for k in KIN + DYN + ("friction",):
                worst[k] = max(worst.get(k, 0.0), rel(g[k], w[k]))
            # the type 2 indicators: det(A W⁻¹)/Π‖row‖ here, the hand-written five-bar's
            # (r1 × r2)/(l12 l22) — the same on the manifold, where |r_i| = l_i2
            worst["type2"] = max(worst.get("type2", 0.0), abs(g["type2"] - w["type2"]))
            worst["lpjts"] = max(worst.get("lpjts", 0.0), abs(g["lpjts"] - w["lpjts"]))
            if kind == "lpjts":
                assert g["lpjts"] == 0.0 or abs(g["lpjts"]) < 1e-15


@pytest.mark.parametrize("name", HAND)
def test_generated_kernels_equal_the_hand_written_models(name, kernels):
    """Random (every optional mass) and exactly singular states, the presets' robots and
    the massive ones; the presets' samples: every kinematic and dynamic term (Coulomb as
    sign and as tanh), friction, h_a and both indicators to 1e-12."""
    worst: dict = {}
    for robot, seed in ((MASSIVE[name], 2024), (DEFAULT[name], 7)):
        compare_with_hand_written(name, robot, _states(name, robot, seed), worst)
    compare_with_hand_written(name, DEFAULT[name],
                              [("preset", s) for s in preset_states(name)], worst)
    print(name, {k: f"{v:.1e}" for k, v in worst.items()})
    bad = {k: v for k, v in worst.items() if not v <= RTOL}
    assert not bad, f"{name}: generated kernels ≠ hand-written models (> {RTOL}): {bad}"


@pytest.mark.parametrize("name", HAND)
def test_generated_closures_equal_the_generated_numpy_module(name, kernels):
    """h as declared (the hand-written five-bar and 3-RPR write |r| − l, the declarations
    ½(|r|² − l²): the same zeros), held to derive's numpy module at points off the
    manifold; h_a to the hand-written numpy models there too."""
    from pkmcross.model.derive import derive
    from test_declarations import PARAMS
    robot = MASSIVE[name]
    numpy_model = derive(ALL[name]).bind(PARAMS[name](robot))
    mod, p = generated(name), params(robot)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _, s in _states(name, robot, 4)[:30]:
        x = s.x + rng.normal(size=len(s.x)) * 0.01
        qa = s.qa + rng.normal(size=len(s.qa)) * 0.05
        qd = s.qd + rng.normal(size=len(s.qd)) * 0.05
        h, ha = np.empty(len(qa)), np.empty(len(qd))
        mod.closures(p, x, qa, qd, h, ha)
        hn, han = numpy_model.closures(x, qa, qd)
        worst = max(worst, rel(h, hn), rel(ha, han))
        hw = hand_terms(robot, State(qa, qd, x, 0 * qa, 0 * qd, 0 * x))
        worst = max(worst, rel(ha, hw["ha"]))
        assert np.max(np.abs(h)) > 1e-6          # off the manifold: a non-trivial check
    assert worst <= RTOL, worst


# ---------------------------------------------------------------- the 3-RRR: the numpy oracle
def _rrr_states(m, n, seed):
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = m.bounding_box(pad=0.0)
    out = []
    while len(out) < n:
        x = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-0.5, 0.5)])
        if not m.in_workspace(x):
            continue
        qa = m.igm(x, m.working_mode_default)
        qd = m.passive(x, qa)
        out.append(State(qa, qd, x, rng.normal(size=3) * 2, rng.normal(size=3) * 2,
                         rng.normal(size=3) * [0.3, 0.3, 2]))
    return out


def test_generated_kernels_equal_the_numpy_oracle_for_the_3rrr(kernels):
    """Random reachable states (rates off the manifold) and the rrr-crossing preset's
    samples and crossing instants: kinematics, dynamics, closures, friction of the
    generated kernels = DeclaredMechanism's (the generated numpy module), and both
    indicators = DeclaredMechanism's (A by complex step of the declared h)."""
    from pkmcross import robots
    entry = {r.name: r for r in robots.entries()}["3rrr"]
    m = entry.build()
    ref = entry.preset(m)
    states = _rrr_states(m, 40, 12)
    t = np.concatenate([np.linspace(ref.t_start, ref.t_end, 21), [c.t_s for c in ref.crossings]])
    states += [ref.state(float(tk)) for tk in t]
    mod, p = generated("three_rrr"), params(m)
    worst: dict = {}
    for s in states:
        for v_c in (0.0, 0.02):
            g = gen_terms(mod, p, s, v_c)
            kin, dyn = m.kinematics(s), m.dynamics(s)
            for k in KIN:
                worst[k] = max(worst.get(k, 0.0), rel(g[k], getattr(kin, k)))
            for k in DYN:
                want = getattr(dyn, k)
                if k == "ca":               # DeclaredMechanism.dynamics: Coulomb as sign
                    want = want + m.friction(s.qa_dot, v_c) - m.friction(s.qa_dot)
                worst[k] = max(worst.get(k, 0.0), rel(g[k], want))
            worst["friction"] = max(worst.get("friction", 0.0),
                                    rel(g["friction"], m.friction(s.qa_dot, v_c)))
        h, ha = m.closures(s.x, s.qa, s.qd)
        worst["h"] = max(worst.get("h", 0.0), float(np.max(np.abs(g["h"] - h))))
        worst["ha"] = max(worst.get("ha", 0.0), float(np.max(np.abs(g["ha"] - ha))))
        worst["type2"] = max(worst.get("type2", 0.0),
                             abs(g["type2"] - m.type2_indicator(s.x, s.qa)))
        worst["lpjts"] = max(worst.get("lpjts", 0.0),
                             abs(g["lpjts"] - m.lpjts_indicator(s.x, s.qa, s.qd)))
    print("three_rrr", {k: f"{v:.1e}" for k, v in worst.items()})
    bad = {k: v for k, v in worst.items() if not v <= RTOL}
    assert not bad, f"3-RRR: generated kernels ≠ the numpy oracle (> {RTOL}): {bad}"
    # the preset crosses: the indicator changes sign between the crossing's neighbours
    for c in ref.crossings:
        a, b = (ref.state(c.t_s + dt) for dt in (-0.05, 0.05))
        assert (mod.type2_indicator(p, a.x, a.qa) * mod.type2_indicator(p, b.x, b.qa)) < 0


def test_kernel_modules_are_cached_at_one_path_per_key(tmp_path, monkeypatch):
    """Generated on first use into $PKMCROSS_DERIVED_DIR, read from there afterwards (the
    same file: numba's cache keys to it), regenerated under a new key only."""
    from pkmcross.model import derive_nb
    monkeypatch.setenv("PKMCROSS_DERIVED_DIR", str(tmp_path))
    monkeypatch.setattr(derive_nb, "_LOADED", {})
    first = derive_nb.nb_module(ALL["five_bar_dyad"])
    assert first.seconds > 0 and first.path.parent == tmp_path
    assert first.path.name == f"five_bar_dyad_nb_{first.key}.py"
    stamp = first.path.stat().st_mtime_ns
    monkeypatch.setattr(derive_nb, "_LOADED", {})
    again = derive_nb.nb_module(ALL["five_bar_dyad"])
    assert again.seconds == 0.0 and again.path == first.path
    assert again.path.stat().st_mtime_ns == stamp
    assert "Do not edit" in first.path.read_text()


# ---------------------------------------------------------------- geometric models (step 2)
def _mod2pi(a, units):
    """Angles (rad entries) wrapped to (−π, π]; lengths as they are."""
    a = np.asarray(a, float)
    rad = np.asarray(units) == "rad"
    return np.where(rad, np.pi - np.mod(np.pi - a, 2 * np.pi), a)


def _same_angles(got, want, units, atol):
    d = _mod2pi(np.asarray(got) - np.asarray(want), units)
    return float(np.max(np.abs(d))) <= atol


def _hand_dgm(robot):
    """The hand-written model's consistent DGM as the kernels' call: status 0 as measured,
    1 projected, 2 failed."""
    def call(qa, prev, x, q_used):
        try:
            xn, qn = robot.dgm_consistent(qa, prev)
        except ValueError:
            return 2
        x[:], q_used[:] = xn, qn
        return 0 if np.array_equal(qn, qa) else 1
    return call


@pytest.mark.parametrize("name", HAND)
def test_generated_geometric_models_equal_the_hand_written_models(name, kernels):
    """igm in the state's working mode, passive_default, passive_nearest (from the branch
    moved by 0.01 rad) and dgm_consistent (readings that assemble, from a prediction 1e-3
    away) against the hand-written numpy models on random, singular and preset states;
    angles modulo 2π (the generated models return (−π, π], the hand-written five-bar's IGM
    and passive joints atan2 ± acos)."""
    rng = np.random.default_rng(5)
    for robot in (MASSIVE[name], DEFAULT[name]):
        mod, p = generated(name), params(robot)
        hand_dgm = _hand_dgm(robot)
        n, nd = robot.n_dof, robot.n_d
        ja, jd = robot.joint_units, ("rad",) * nd
        states = [s for _, s in _states(name, robot, 9)[:40]]
        states += preset_states(name) if robot is DEFAULT[name] else []
        for s in states:
            wm = np.asarray(robot.working_mode(s.x, s.qa), float)
            qg = np.empty(n)
            assert mod.igm(p, s.x, wm, qg), (name, s.x)
            assert _same_angles(qg, robot.igm(s.x, robot.working_mode(s.x, s.qa)), ja,
                                1e-12), (name, "igm", qg, s.qa)
            dg = np.empty(nd)
            assert mod.passive_default(p, s.x, s.qa, dg)
            dh = robot.passive(s.x, s.qa)
            if name == "five_bar_dyad" and abs(np.sin(dh[1])) < 1e-6:
                pass       # the stretched dyad: both elbow modes are the same configuration
            else:
                assert _same_angles(dg, dh, jd, 1e-10), (name, "passive", dg, dh)
            prev = s.qd + 0.01
            assert mod.passive_nearest(p, s.x, s.qa, prev, dg)
            dh = robot.passive_nearest(s.x, s.qa, prev)
            # at the dyad's exact LPJTS contact h_a has a double root: Newton stops where
            # |h_a| ≤ 1e-14 of the lengths, i.e. ~√ of that in q32 (the closed form: acos(1))
            tol = 1e-6 if abs(robot.lpjts_indicator(s.x, s.qa, s.qd)) < 1e-6 else 1e-9
            assert _same_angles(dg, dh, jd, tol), (name, "nearest", dg, dh)
            assert np.max(np.abs(dg - prev)) < np.pi       # returned next to prev
            guess = s.x + rng.normal(size=n) * 1e-3
            xg, ug, xh, uh = (np.empty(n) for _ in range(4))
            stg = mod.dgm_consistent(p, s.qa, guess, xg, ug)
            sth = hand_dgm(s.qa, guess, xh, uh)
            if abs(robot.type2_indicator(s.x, s.qa)) > 1e-3:
                assert stg == sth == 0, (name, stg, sth)
                assert np.max(np.abs(xg - xh)) <= 1e-12, (name, "dgm", xg, xh)
                assert np.array_equal(ug, s.qa)


def _dgm_track(call, qa_rows, x0):
    """dgm_consistent along readings, the prediction the line through the last two
    estimates (as the encoder-only estimator): (poses, statuses)."""
    n = len(x0)
    xs, st = [np.asarray(x0, float)] * 2, []
    for qa in qa_rows:
        prev = 2 * xs[-1] - xs[-2]
        x, qu = np.empty(n), np.empty(n)
        st.append(call(qa, prev, x, qu))
        xs.append(x)
    return np.array(xs[2:]), np.array(st)


@pytest.mark.parametrize("name", HAND)
def test_generated_dgm_follows_the_same_branch_along_the_presets(name, kernels):
    """The presets' runs at 1 kHz, readings quantised as a 17-bit encoder: the generated
    dgm_consistent takes the hand-written numpy model's branch at every sample (poses within
    1e-9 m/rad where both assemble the reading)."""
    from pkmcross.reference import lpjts_demo, paper_table2, rpr_crossing
    robot = DEFAULT[name]
    ref = {"five_bar": paper_table2, "five_bar_dyad": lpjts_demo,
           "three_rpr": rpr_crossing}[name](robot)
    t = np.arange(ref.t_start, ref.t_end, 1e-3)
    states = [ref.state(float(tk)) for tk in t]
    lsb = 2 * np.pi / 2**17 if robot.joint_units[0] == "rad" else 1e-6
    qa = [np.round(s.qa / lsb) * lsb for s in states]
    mod, p = generated(name), params(robot)
    xg, sg = _dgm_track(lambda q, pr, x, u: mod.dgm_consistent(p, q, pr, x, u), qa, states[0].x)
    xh, sh = _dgm_track(_hand_dgm(robot), qa, states[0].x)
    both = (sg == 0) & (sh == 0)
    print(name, "samples", len(t), "assembled by both", int(both.sum()),
          "projected gen/hand", int((sg == 1).sum()), int((sh == 1).sum()))
    assert np.array_equal(sg, sh) and both.mean() > 0.99
    worst = float(np.max(np.abs(xg[both] - xh[both])))
    assert worst <= 1e-9, (name, worst)


def test_generated_geometric_models_equal_the_numpy_oracle_for_the_3rrr(kernels):
    """The 3-RRR's igm, passive_default, passive_nearest and dgm_consistent (assembling
    readings) = DeclaredMechanism's numerical models, at seeded random reachable states."""
    from pkmcross import robots
    m = {r.name: r for r in robots.entries()}["3rrr"].build()
    mod, p = generated("three_rrr"), params(m)
    rng = np.random.default_rng(21)
    wm = np.asarray(m.working_mode_default, float)
    for s in _rrr_states(m, 25, 8):
        q = np.empty(3)
        assert mod.igm(p, s.x, wm, q)
        assert _same_angles(q, s.qa, ("rad",) * 3, 1e-12), (q, s.qa)
        qd = np.empty(3)
        assert mod.passive_default(p, s.x, s.qa, qd)
        assert _same_angles(qd, s.qd, ("rad",) * 3, 1e-10), (qd, s.qd)
        assert mod.passive_nearest(p, s.x, s.qa, s.qd - 0.02, qd)
        assert _same_angles(qd, m.passive_nearest(s.x, s.qa, s.qd - 0.02), ("rad",) * 3, 1e-10)
        guess = s.x + rng.normal(size=3) * 1e-3
        x, u = np.empty(3), np.empty(3)
        if abs(m.type2_indicator(s.x, s.qa)) > 1e-3:
            assert mod.dgm_consistent(p, s.qa, guess, x, u) == 0
            xn, _ = m.dgm_consistent(s.qa, guess)
            assert np.max(np.abs(x - xn)) <= 1e-10, (x, xn)


def test_the_generated_dispatch_routes_each_mechanism_id_to_its_robot(kernels):
    """dispatch_module(ALL): mid k reaches the k-th robot's kernels (the same results, bit
    for bit, as calling that robot's module), for every dispatched kernel."""
    from pkmcross.model.derive_nb import dispatch_module
    disp, mids = dispatch_module(ALL)
    assert list(mids) == list(ALL)
    rng = np.random.default_rng(1)
    for name, mid in mids.items():
        mod = generated(name)
        n, nd = mod.N_DOF, mod.N_D
        p = np.concatenate([rng.uniform(0.05, 0.2, mod.N_PARAMS), np.ones(n)])
        x, qa, qd = rng.uniform(-0.1, 0.1, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, nd)
        v = [rng.normal(size=k) for k in (n, n, nd)]
        kin_d, dyn_d = _arrays(n, nd)
        kin_m, dyn_m = _arrays(n, nd)
        disp.kin(mid, p, x, qa, qd, *v, *kin_d)
        mod.kin(p, x, qa, qd, *v, *kin_m)
        disp.dyn(mid, p, x, qa, qd, *v, 0.01, *dyn_d)
        mod.dyn(p, x, qa, qd, *v, 0.01, *dyn_m)
        for a, b in zip(kin_d + dyn_d, kin_m + dyn_m):
            assert np.array_equal(a, b), name
        assert disp.type2_indicator(mid, p, x, qa) == mod.type2_indicator(p, x, qa)
        assert disp.lpjts_indicator(mid, p, x, qa, qd) == mod.lpjts_indicator(p, x, qa, qd)
        h1, h2, a1, a2 = np.empty(n), np.empty(n), np.empty(nd), np.empty(nd)
        disp.closures(mid, p, x, qa, qd, h1, a1)
        mod.closures(p, x, qa, qd, h2, a2)
        assert np.array_equal(h1, h2) and np.array_equal(a1, a2)
        f1, f2 = np.empty(n), np.empty(n)
        disp.friction(mid, p, v[1], 0.0, f1)
        mod.friction(p, v[1], 0.0, f2)
        assert np.array_equal(f1, f2)
        wm = np.ones(mod.N_LABELS)
        q1, q2 = np.empty(n), np.empty(n)
        assert disp.igm(mid, p, x, wm, q1) == mod.igm(p, x, wm, q2)
        d1, d2 = np.empty(nd), np.empty(nd)
        assert disp.passive_default(mid, p, x, qa, d1) == mod.passive_default(p, x, qa, d2)
        assert disp.passive_nearest(mid, p, x, qa, qd, d1) == mod.passive_nearest(p, x, qa, qd, d2)
        x1, x2, u1, u2 = (np.empty(n) for _ in range(4))
        assert disp.dgm_consistent(mid, p, qa, x, x1, u1) == mod.dgm_consistent(p, qa, x, x2, u2)
        assert np.array_equal(x1, x2)


# ------------------------------------------- the scalar geometric code against the generic
def _generic_module(name, tmp_path):
    """The robot's kernel module with the geometric models as the generic array versions
    (generate_nb(fast=False): every root combination, Newton from a grid of starts for a
    coupled passive block, the array Gauss–Newton)."""
    # cached like the kernel modules (derive.cached_module, at one path per key), so that
    # numba's cache of its kernels persists: compiled into a fresh temporary folder it cost
    # 6–7 s of CPU per robot on every run of the suite
    from pkmcross.model.derive import cached_module
    from pkmcross.model.derive_nb import generate_nb, nb_key
    robot = ALL[name]
    key = nb_key(robot)
    mod, _, _ = cached_module(f"{name}_nbgeneric", key,
                              lambda: generate_nb(robot, key, fast=False))
    return mod


@pytest.mark.parametrize("name", ("five_bar_dyad", "three_rpr"))
def test_the_scalar_geometric_models_equal_the_generic_ones(name, kernels, tmp_path):
    """The scalar igm, passive_default, passive_nearest and dgm_consistent the generator
    emits (per-block labels, the dyad's 2-link closed form, the unrolled Gauss–Newton) =
    the generic array versions, on random, singular and preset states, every working mode
    (a mismatched mode must fail in both) and dgm from a prediction 1e-3 (assembling) or
    from readings moved off the workspace (projected)."""
    import itertools
    fast, gen = generated(name), _generic_module(name, tmp_path)
    rng = np.random.default_rng(7)
    robot = DEFAULT[name]
    p = params(robot)
    n, nd = robot.n_dof, robot.n_d
    ja, jd = robot.joint_units, ("rad",) * nd
    states = [s for _, s in _states(name, robot, 3)[:40]] + preset_states(name)
    checked = 0
    for s in states:
        for wm in itertools.product((1.0, -1.0), repeat=fast.N_LABELS):
            wm = np.array(wm)
            qf, qg = np.empty(n), np.empty(n)
            okf, okg = fast.igm(p, s.x, wm, qf), gen.igm(p, s.x, wm, qg)
            assert okf == okg, (name, s.x, wm)
            if okf:
                assert _same_angles(qf, qg, ja, 1e-12), (name, "igm", qf, qg)
                checked += 1
        df, dg = np.empty(nd), np.empty(nd)
        okf, okg = fast.passive_default(p, s.x, s.qa, df), gen.passive_default(p, s.x, s.qa, dg)
        assert okf == okg, (name, "passive_default", s.x)
        stretched = abs(robot.lpjts_indicator(s.x, s.qa, s.qd)) < 1e-6
        if okf and not stretched:
            assert _same_angles(df, dg, jd, 1e-10), (name, "passive", df, dg)
        prev = s.qd + rng.normal(size=nd) * 0.05
        okf, okg = (fast.passive_nearest(p, s.x, s.qa, prev, df),
                    gen.passive_nearest(p, s.x, s.qa, prev, dg))
        assert okf == okg, (name, "passive_nearest", s.x)
        if okf:
            assert _same_angles(df, dg, jd, 1e-6 if stretched else 1e-9), (name, df, dg)
            assert np.max(np.abs(df - prev)) < np.pi
        for qa in (s.qa, s.qa * 1.3 + 0.2):       # assembling, then (mostly) not
            guess = s.x + rng.normal(size=n) * 1e-3
            xf, uf, xg, ug = (np.empty(n) for _ in range(4))
            stf = fast.dgm_consistent(p, qa, guess, xf, uf)
            stg = gen.dgm_consistent(p, qa, guess, xg, ug)
            assert stf == stg, (name, "dgm status", stf, stg)
            if stf < 2:
                assert np.max(np.abs(xf - xg)) <= 1e-12, (name, "dgm", xf, xg)
                assert _same_angles(uf, ug, ja, 1e-12), (name, "q_used", uf, ug)
    assert checked >= len(states)


def test_the_two_link_chain_closed_form_is_traced_only_where_it_holds():
    """_chain: v + R(q1) w(q2) = 0 (a relative elbow angle, the dyad) is solved in closed
    form — its roots close the rows to rounding; absolute link angles (no common rotation)
    are refused (Newton then)."""
    import sympy as sp

    from pkmcross.model.derive_nb import _chain
    q1, q2, l1, l2, cx, cy, x, y = sp.symbols("q1 q2 l1 l2 cx cy x y")
    rows = [x - cx - l1 * sp.cos(q1) - l2 * sp.cos(q1 + q2),
            y - cy - l1 * sp.sin(q1) - l2 * sp.sin(q1 + q2)]
    ch = _chain(rows, (0, 1), (q1, q2), [l1, l2, cx, cy], sp)
    assert ch is not None and ch[1] == (0, 1)
    _, _, (a, b, c), V, v, w = ch
    vals = {l1: 0.3, l2: 0.2, cx: 0.05, cy: -0.1, x: 0.31, y: 0.18}
    vv = [float(e.subs(vals)) for e in v]
    A, B, C = (float(sp.sympify(e).subs(vals).subs(dict(zip(V, vv)))) for e in (a, b, c))
    base, d = np.arctan2(B, A), np.arccos(-C / np.hypot(A, B))
    for r in (base + d, base - d):
        w_ = [float(e.subs(vals).subs(q2, r)) for e in w]
        s = np.arctan2(-vv[1], -vv[0]) - np.arctan2(w_[1], w_[0])
        res = [float(e.subs(vals).subs({q1: s, q2: r})) for e in rows]
        assert max(map(abs, res)) < 1e-14, res
    absolute = [x - cx - l1 * sp.cos(q1) - l2 * sp.cos(q2),
                y - cy - l1 * sp.sin(q1) - l2 * sp.sin(q2)]
    assert _chain(absolute, (0, 1), (q1, q2), [l1, l2, cx, cy], sp) is None


# ----------------------------------------------------- the source-level flattening itself
_FLAT_SRC = '''
import math


def _h(a, b):
    c = a * b
    return c + 1.0


def f(x, y, out):
    if x[0] > 0.0:
        out[0] = _h(x[0], x[1])
    elif _h(x[1], 2.0) > 3.0:
        out[0] = -1.0
    else:
        u = math.cos(x[0])
        v = math.cos(x[0])
        out[0] = u + v * _h(x[0] + 1.0, x[1])
    y[0] = out[0]
    out[1] = y[0] + y[1]
    return out[1]


def g(x, out):
    acc = 0.0
    for k in range(3):
        if k > 0:
            acc += prev
        t = x[0] * k
        prev = t
    out[0] = acc
    return acc
'''


def test_flatten_inlines_lazily_loads_read_only_entries_once_and_keeps_the_results():
    """derive_nb.flatten on a small module: the helper's calls are gone (the one in the
    elif inlined inside the else branch, not before the if: the chain stays lazy), x (only
    read) is loaded once at the top, y (written) is read where it was, and the results are
    the original's on inputs through every branch."""
    import ast

    from pkmcross.model.derive_nb import flatten
    flat = flatten(_FLAT_SRC)
    f = next(n for n in ast.parse(flat).body if isinstance(n, ast.FunctionDef) and n.name == "f")
    calls = [n.func.id for n in ast.walk(f) if isinstance(n, ast.Call)
             and isinstance(n.func, ast.Name)]
    assert "_h" not in calls
    top = [st for st in f.body if not isinstance(st, ast.If)]
    assert {st.targets[0].id for st in top[:2]} == {"_u_x_0", "_u_x_1"}
    assert not any(isinstance(st, ast.Assign) and isinstance(st.targets[0], ast.Name)
                   and st.targets[0].id.startswith("_i") for st in f.body), \
        "a helper inlined outside its branch"
    reads_y = [n for n in ast.walk(f) if isinstance(n, ast.Subscript)
               and getattr(n.value, "id", None) == "y" and isinstance(n.ctx, ast.Load)]
    assert len(reads_y) == 2
    # one cos(x[0]) left (the repeated pure statement computed once)
    assert flat.count("math.cos(") == 1
    a, b = {}, {}
    exec(_FLAT_SRC, a)
    exec(flat, b)
    for x in ([0.5, 0.3], [-0.5, 1.5], [-0.5, 0.2], [-2.0, -3.0]):
        ya, yb = np.array([0.0, 0.7]), np.array([0.0, 0.7])
        oa, ob = np.zeros(2), np.zeros(2)
        assert a["f"](np.array(x), ya, oa) == b["f"](np.array(x), yb, ob)
        assert np.array_equal(oa, ob) and np.array_equal(ya, yb)
        # a name bound once in a loop, read from the previous iteration: kept
        assert a["g"](np.array(x), oa) == b["g"](np.array(x), ob)
