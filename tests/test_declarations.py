"""Declared robots (issue 22, step A): the terms generated from each declaration equal the
hand-written models to 1e-12, agree with finite differences of the declared closures and
with Lagrange's equations for the generated inertia, and a wrong declaration is refused at
load time naming the robot, its file, the name and what was expected.

States: (a) 200 seeded random consistent states per robot (x in the workspace, qa from the
hand-written IGM, velocities and accelerations from the hand-written eqs. (1), (2), (26),
(27)); (b) exactly singular states (type 2 from each robot's ``nearest_singular``, the dyad's
LPJTS contact on its stretched circle); (c) samples of the presets paper-table2, lpjts-demo,
rpr-crossing. The random robots carry every optional mass (distal links, sliders, legs,
offset centre of mass) so that no term of the dynamics is a zero on both sides.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from support import closures as fb_closures_written_here

from pkmcross.model.declaration import (Body, Coordinate, DeclarationError, Friction, Joint,
                                        Parameter)
from pkmcross.model.derive import cache_key, derive, symbolic_terms
from pkmcross.model.robots.declared import DECLARED, main
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.model.robots.three_rpr.model import ThreeRPR

NAMES = ("five_bar", "five_bar_dyad", "three_rpr")
KIN = ("A", "B", "Jx", "Ja", "Jd", "b", "d")
DYN = ("Ma", "ca", "Md", "cd", "Mx", "cx")
#: generated vs hand-written, relative to the term's Frobenius norm (measured worst 8.1e-15,
#: the five-bar's b on the random states)
RTOL = 1e-12
#: 4-point central first differences, step 1e-4 on O(0.1) closures: truncation ~h⁴ ≈ 1e-16,
#: rounding ~eps·0.1/h ≈ 1e-13 on O(0.1–1) Jacobians; measured ≤ 4.8e-12 relative
H1, RTOL_FD1 = 1e-4, 1e-8
#: 5-point second differences along ż, a step moving the coordinates by at most 1e-2:
#: truncation ~1e-10, rounding ~eps·0.1/(1e-2)² ≈ 1e-13 relative to the |ż|² terms;
#: measured ≤ 2.8e-9 relative
H2, RTOL_FD2 = 1e-2, 1e-7


# ---------------------------------------------------------------- hand-written robots
def params_five_bar(r: FiveBar) -> dict:
    return dict(A11x=r.A11[0], A11y=r.A11[1], A21x=r.A21[0], A21y=r.A21[1], l11=r.l11,
                l12=r.l12, l21=r.l21, l22=r.l22, zz11=r.zz11, zz21=r.zz21, m3=r.m3,
                fs11=r.fs[0], fs21=r.fs[1], foff11=r.foff[0], foff21=r.foff[1], fv11=r.fv[0],
                fv21=r.fv[1], m12=r.m12, m22=r.m22, c12=r.c12, c22=r.c22, I12=r.I12, I22=r.I22)


def params_dyad(r: FiveBarDyad) -> dict:
    fb = params_five_bar(r.five_bar)
    for k in ("m12", "m22", "c12", "c22", "I12", "I22"):
        del fb[k]
    return dict(fb, Cx=r.C[0], Cy=r.C[1], l31=r.l31, l32=r.l32, m31=r.m31, m32=r.m32,
                I31=r.I31, I32=r.I32)


def params_three_rpr(r: ThreeRPR) -> dict:
    p = dict(A1x=r.A1[0], A1y=r.A1[1], A2x=r.A2[0], A2y=r.A2[1], A3x=r.A3[0], A3y=r.A3[1],
             b2x=r.b2[0], b2y=r.b2[1], b3x=r.b3[0], b3y=r.b3[1], rho_min=r.rho_min,
             rho_max=r.rho_max, m=r.m, cx=r._cm[0], cy=r._cm[1], Izz=r._Izz)
    for i in range(3):
        p.update({f"fs{i + 1}": r.fs[i], f"fv{i + 1}": r.fv[i], f"I_leg{i + 1}": r.I_leg[i],
                  f"m_slider{i + 1}": r.m_slider[i]})
    return p


PARAMS = {"five_bar": params_five_bar, "five_bar_dyad": params_dyad,
          "three_rpr": params_three_rpr}
#: robots with every optional mass, for the random states
MASSIVE = {
    "five_bar": FiveBar.ls2n(m12=0.03, m22=0.045, c12=0.04, c22=0.05, I12=2.5e-5, I22=3.5e-5,
                             fv=(0.011, 0.017)),
    "five_bar_dyad": FiveBarDyad.lpjts_demo(m31=0.07, m32=0.04, I31=3e-5, I32=1e-5,
                                            five_bar=FiveBar.ls2n(fv=(0.01, 0.02))),
    "three_rpr": ThreeRPR.ipc(c=(0.05, 0.02), Izz=4e-3, I_leg=(1e-3, 2e-3, 3e-3),
                              m_slider=(0.1, 0.2, 0.3)),
}
DEFAULT = {"five_bar": FiveBar.ls2n(), "five_bar_dyad": FiveBarDyad.lpjts_demo(),
           "three_rpr": ThreeRPR.ipc()}


@pytest.fixture(scope="session")
def derived():
    """Each declaration's generated module, derived once (then read from the cache)."""
    return {n: derive(DECLARED[n]) for n in NAMES}


def model(derived, name, robot):
    return derived[name].bind(PARAMS[name](robot))


# ---------------------------------------------------------------- states
def _complete(robot, x, qa, qd, rng):
    """A consistent state with random velocities (ẋ, then q̇a, q̇d from the hand-written
    eqs. (1), (2)) and accelerations (ẍ, then q̈a, q̈d from eqs. (26), (27))."""
    scale = np.where(np.asarray(robot.coordinate_units) == "rad", 2.0, 0.5)
    s = robot.state(x, qa, x_dot=rng.normal(0, 1, robot.n_dof) * scale, qd=qd)
    kin = robot.kinematics(s)
    x_dd = rng.normal(0, 1, robot.n_dof) * 4 * scale
    qa_dd = -np.linalg.solve(kin.B, kin.A @ x_dd + kin.b)
    qd_dd = robot.passive_acceleration(kin, x_dd, qa_dd)
    return s, (x_dd, qa_dd, qd_dd)


def random_states(name, robot, n, seed):
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = robot.bounding_box(pad=0.0)
    out = []
    while len(out) < n:
        if name == "three_rpr":
            x = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-np.pi, np.pi)])
            if not robot.in_workspace(x, margin=0.005):
                continue
            qa = robot.igm(x, robot.working_mode_default)
            if abs(robot.type2_indicator(x, qa)) < 1e-3:
                continue
            qd = robot.passive(x, qa)
        else:
            x = rng.uniform([x0, y0], [x1, y1])
            if not robot.in_workspace(x, margin=2e-3):
                continue
            fb = robot if name == "five_bar" else robot.five_bar
            qa = robot.igm(x, tuple(rng.choice([-1, 1], size=2)))
            if abs(fb.assembly_indicator(x, qa)) < 0.02 or fb.is_type1(x, qa, 0.02):
                continue
            qd = (robot.passive(x, qa) if name == "five_bar"
                  else robot.passive_branches(x, qa)[rng.integers(2)])
            if name == "five_bar_dyad" and abs(np.sin(qd[1])) < 0.02:
                continue
        out.append(_complete(robot, x, qa, qd, rng))
    return out


def singular_states(name, robot):
    """Exactly singular states: type 2 (each robot's nearest_singular), and for the dyad
    the LPJTS contact on its stretched circle |x − C| = l31 + l32."""
    rng = np.random.default_rng(7)
    wm = robot.working_mode_default
    out = []
    if name == "three_rpr":
        for guess in ((0.0811, 0.1223, 0.3), (0.05, 0.10, 0.0), (0.10, 0.15, 0.6)):
            xs, _ = robot.nearest_singular(np.asarray(guess), wm)
            qa = robot.leg_lengths(xs)
            assert abs(robot.type2_indicator(xs, qa)) < 1e-10
            out.append(("type2", *_complete(robot, xs, qa, robot.passive(xs, qa), rng)))
        return out
    # the dyad reaches the five-bar's type 2 locus only in the working mode (−1, 1)
    points = (((-0.048, 0.067), (0.03, 0.06), (-0.01, 0.08)) if name == "five_bar"
              else ((-0.03, 0.15), (0.0, 0.16), (0.035, 0.15)))
    wm = wm if name == "five_bar" else (-1, 1)
    for p in points:
        xs, _ = robot.nearest_singular(np.asarray(p), wm)
        qa = robot.igm(xs, wm)
        assert abs(robot.type2_indicator(xs, qa)) < 1e-9
        s = robot.state(xs, qa, x_dot=rng.normal(0, 0.5, 2))
        out.append(("type2", s, None))
    if name == "five_bar_dyad":
        for phi in (-np.pi / 2, -np.pi / 2 - 0.2, -np.pi / 2 + 0.15):
            x = np.asarray(robot.C) + robot.L * np.array([np.cos(phi), np.sin(phi)])
            qa = robot.igm(x, wm)
            qd = robot.dyad_joints(x)
            assert robot.lpjts_indicator(x, qa, qd) == 0.0     # q32 exactly 0: Jd singular
            s = robot.state(x, qa, x_dot=rng.normal(0, 0.5, 2), qd=qd)
            out.append(("lpjts", s, None))
    return out


def preset_states(name):
    from pkmcross.reference import lpjts_demo, paper_table2, rpr_crossing
    ref = {"five_bar": paper_table2, "five_bar_dyad": lpjts_demo,
           "three_rpr": rpr_crossing}[name]()
    t = np.concatenate([np.linspace(ref.t_start, ref.t_end, 41),
                        [c.t_s for c in ref.crossings]])
    return [ref.state(float(tk)) for tk in t]


# ---------------------------------------------------------------- comparisons
def rel_err(gen, hw) -> float:
    """max |gen − hw| over the term's Frobenius norm (0 when both are zero)."""
    gen, hw = np.asarray(gen, float), np.asarray(hw, float)
    assert gen.shape == hw.shape, (gen.shape, hw.shape)
    den = max(np.linalg.norm(hw), np.linalg.norm(gen))
    return float(np.max(np.abs(gen - hw)) / den) if den > 0 else 0.0


def worst_errors(gen_model, robot, states):
    """Worst relative error of each term of kinematics and dynamics over ``states``."""
    worst = dict.fromkeys(KIN + DYN, 0.0)
    for s in states:
        kg, kh = gen_model.kinematics(s), robot.kinematics(s)
        dg, dh = gen_model.dynamics(s), robot.dynamics(s)
        for k in KIN:
            worst[k] = max(worst[k], rel_err(getattr(kg, k), getattr(kh, k)))
        for k in DYN:
            worst[k] = max(worst[k], rel_err(getattr(dg, k), getattr(dh, k)))
    return worst


def assert_terms_equal(gen_model, robot, states, label):
    worst = worst_errors(gen_model, robot, states)
    bad = {k: v for k, v in worst.items() if not v <= RTOL}
    assert not bad, f"{label}: generated ≠ hand-written (relative error > {RTOL}): {bad}"


@pytest.mark.parametrize("name", NAMES)
def test_generated_terms_equal_hand_written_on_random_states(derived, name):
    """(a) 200 seeded random consistent states per robot, every optional mass present;
    also the efforts τ_a, τ_d, w_x of eqs. (9)–(11) at the states' accelerations."""
    robot = MASSIVE[name]
    gen = model(derived, name, robot)
    states = random_states(name, robot, 200, seed=2024)
    assert_terms_equal(gen, robot, [s for s, _ in states], f"{name} random")
    for s, (x_dd, qa_dd, qd_dd) in states[:20]:
        q_dd = np.concatenate([qa_dd, qd_dd])
        dg, dh = gen.dynamics(s), robot.dynamics(s)
        for M, c, acc in (("Ma", "ca", q_dd), ("Md", "cd", q_dd), ("Mx", "cx", x_dd)):
            eff_g = getattr(dg, M) @ acc + getattr(dg, c)
            eff_h = getattr(dh, M) @ acc + getattr(dh, c)
            assert rel_err(eff_g, eff_h) <= RTOL, (name, M)


@pytest.mark.parametrize("name", NAMES)
def test_generated_terms_equal_hand_written_at_exact_singularities(derived, name):
    """(b) on the type 2 locus (A singular) and, for the dyad, at the LPJTS contact
    (Jd singular), with the presets' robots and with every optional mass."""
    for robot in (DEFAULT[name], MASSIVE[name]):
        states = singular_states(name, robot)
        kinds = {k for k, *_ in states}
        assert kinds == ({"type2", "lpjts"} if name == "five_bar_dyad" else {"type2"})
        assert_terms_equal(model(derived, name, robot), robot, [s for _, s, _ in states],
                           f"{name} singular")


@pytest.mark.parametrize("name", NAMES)
def test_generated_terms_equal_hand_written_along_the_presets(derived, name):
    """(c) paper-table2, lpjts-demo and rpr-crossing: 41 samples and the crossing instants."""
    robot = DEFAULT[name]
    assert_terms_equal(model(derived, name, robot), robot, preset_states(name),
                       f"{name} preset")


@pytest.mark.parametrize("name", NAMES)
def test_regularised_coulomb_friction_matches_the_plants_friction(derived, name):
    """ca with v_c > 0 carries fs·tanh(q̇/v_c) where v_c = 0 gives fs·sign(q̇), as the
    hand-written friction(q̇, coulomb_velocity) used by the plants."""
    robot = MASSIVE[name]
    gen = model(derived, name, robot)
    for s, _ in random_states(name, robot, 5, seed=3):
        shift = gen.dynamics(s, coulomb_velocity=0.05).ca - gen.dynamics(s).ca
        want = robot.friction(s.qa_dot, 0.05) - robot.friction(s.qa_dot)
        np.testing.assert_allclose(shift, want, rtol=1e-12, atol=1e-15)


# ---------------------------------------------------------------- not against a hand-written model
def _d1(f, z, k, h):
    e = np.zeros_like(z)
    e[k] = h
    return (8 * (f(z + e) - f(z - e)) - (f(z + 2 * e) - f(z - 2 * e))) / (12 * h)


def _d2_along(f, z, dz, h):
    v = [f(z + j * h * dz) for j in (-2, -1, 0, 1, 2)]
    return (-v[0] + 16 * v[1] - 30 * v[2] + 16 * v[3] - v[4]) / (12 * h * h)


def _fd_rel(fd, an):
    return np.max(np.abs(fd - an)) / max(np.linalg.norm(an), 1e-300)


@pytest.mark.parametrize("name", NAMES)
def test_kinematic_terms_are_the_derivatives_of_the_declared_closures(derived, name):
    """A = ∂h/∂x, B = ∂h/∂qa, Jx = ∂h_a/∂x, Ja = −∂h_a/∂qa, Jd = −∂h_a/∂qd by finite
    differences of the generated closures, and b, d the second derivatives of h, h_a along
    a path at constant velocity (eqs. 26, 27 with zero accelerations), at random and
    singular states."""
    robot = MASSIVE[name]
    gen = model(derived, name, robot)
    n, nd = robot.n_dof, robot.n_d
    states = [s for s, _ in random_states(name, robot, 15, seed=11)]
    states += [s for _, s, _ in singular_states(name, robot)]
    for s in states:
        z = np.concatenate([s.x, s.qa, s.qd])
        dz = np.concatenate([s.x_dot, s.qa_dot, s.qd_dot])
        h = lambda z: gen.closures(z[:n], z[n:2 * n], z[2 * n:])[0]       # noqa: E731
        ha = lambda z: gen.closures(z[:n], z[n:2 * n], z[2 * n:])[1]      # noqa: E731
        Jh = np.column_stack([_d1(h, z, k, H1) for k in range(2 * n + nd)])
        Jha = np.column_stack([_d1(ha, z, k, H1) for k in range(2 * n + nd)])
        kin = gen.kinematics(s)
        for fd, an, what in ((Jh[:, :n], kin.A, "A"), (Jh[:, n:2 * n], kin.B, "B"),
                             (Jha[:, :n], kin.Jx, "Jx"), (-Jha[:, n:2 * n], kin.Ja, "Ja"),
                             (-Jha[:, 2 * n:], kin.Jd, "Jd")):
            assert _fd_rel(fd, an) <= RTOL_FD1, (name, what, fd, an)
        assert np.all(Jh[:, 2 * n:] == 0.0)                                # h is free of qd
        # steps that move the coordinates each closure depends on by at most H2
        h2b, h2d = (H2 / np.abs(v).max() for v in (dz[:2 * n], dz))
        assert _fd_rel(_d2_along(h, z, dz, h2b), kin.b) <= RTOL_FD2, (name, "b")
        assert _fd_rel(_d2_along(ha, z, dz, h2d), kin.d) <= RTOL_FD2, (name, "d")


@pytest.mark.parametrize("name", NAMES)
def test_coriolis_terms_follow_from_the_generated_inertia(derived, name):
    """Lagrange's equations: c = Ṁ q̇ − ½ ∂(q̇ᵀ M q̇)/∂q for the tree, M = [Ma; Md] symmetric
    positive semi-definite, and the same for the platform (Mx, cx) — with M differentiated
    by finite differences, not symbolically. Friction set to zero."""
    robot = MASSIVE[name]
    zero_friction = {k: 0.0 for k in DECLARED[name].parameter_names
                     if k[:2] in ("fs", "fv") or k.startswith("foff")}
    gen = derived[name].bind(dict(PARAMS[name](robot), **zero_friction))
    n = robot.n_dof
    for s, _ in random_states(name, robot, 10, seed=5):
        def tree_M(q, s=s):
            st = dataclasses.replace(s, qa=q[:n], qd=q[n:])
            d = gen.dynamics(st)
            return np.vstack([d.Ma, d.Md])

        def plat_M(x, s=s):
            return gen.dynamics(dataclasses.replace(s, x=x)).Mx

        d = gen.dynamics(s)
        for Mf, q, dq, c in ((tree_M, np.concatenate([s.qa, s.qd]),
                              np.concatenate([s.qa_dot, s.qd_dot]),
                              np.concatenate([d.ca, d.cd])),
                             (plat_M, np.asarray(s.x), np.asarray(s.x_dot), d.cx)):
            M = Mf(q)
            np.testing.assert_allclose(M, M.T, rtol=0, atol=1e-15 * np.abs(M).max())
            assert np.linalg.eigvalsh(M).min() >= -1e-14 * np.abs(M).max()
            dM = [_d1(Mf, q, k, H1) for k in range(len(q))]            # ∂M/∂q_k
            Mdot = sum(dMk * w for dMk, w in zip(dM, dq))
            want = Mdot @ dq - 0.5 * np.array([dq @ dMk @ dq for dMk in dM])
            scale = max(np.linalg.norm(want), np.abs(M).max() * dq @ dq)
            assert np.max(np.abs(c - want)) <= RTOL_FD1 * scale, (name, c, want)


def test_closures_agree_with_the_geometry_off_the_manifold(derived):
    """The declared closures, at random (x, qa, qd) off the constraint manifold: the
    five-bar's against the closures written in tests/support.py, the dyad's tip and the
    3-RPR's leg lengths against the hand-written geometric models."""
    rng = np.random.default_rng(1)
    fb = FiveBar.ls2n(l12=0.085)
    dy, rpr = FiveBarDyad.lpjts_demo(), ThreeRPR.ipc()
    g_fb = model(derived, "five_bar", fb)
    g_dy, g_rpr = model(derived, "five_bar_dyad", dy), model(derived, "three_rpr", rpr)
    geom = {k: getattr(fb, k) for k in ("A11", "A21", "l11", "l12", "l21", "l22")}
    for _ in range(20):
        x, qa, qd = rng.uniform(-0.1, 0.2, 2), rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)
        for got, want in zip(g_fb.closures(x, qa, qd), fb_closures_written_here(geom, x, qa, qd)):
            np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-16)
        h, ha = g_dy.closures(x, qa, qd)
        np.testing.assert_allclose(ha, x - dy.dyad_tip(qd), rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(h, fb_closures_written_here(
            {k: getattr(dy.five_bar, k) for k in geom}, x, qa, qd)[0], rtol=1e-13, atol=1e-16)
        x3, rho, th = rng.uniform([0, 0, -3], [0.2, 0.2, 3]), rng.uniform(0.1, 0.4, 3), \
            rng.uniform(-3, 3, 3)
        h, ha = g_rpr.closures(x3, rho, th)
        e = rpr.leg_vectors(x3)
        np.testing.assert_allclose(h, 0.5 * (np.sum(e * e, 1) - rho**2), rtol=1e-12, atol=1e-16)
        np.testing.assert_allclose(ha, rpr.closures(x3, rho, th)[1], rtol=1e-12, atol=1e-16)


def test_the_hand_written_five_bar_closures_one_configuration_and_batched():
    """FiveBar.closures has a scalar path for one configuration (the DGM rule's iterates) and
    the array path: both against the closures written in tests/support.py (½(|r|² − l²) there,
    |r| − l here: h_support = h (h + 2 l_i2) / 2), at random points off the manifold."""
    rng = np.random.default_rng(4)
    fb = FiveBar.ls2n(l12=0.085)
    geom = {k: getattr(fb, k) for k in ("A11", "A21", "l11", "l12", "l21", "l22")}
    l2 = np.array([fb.l12, fb.l22])
    X, QA, QD = rng.uniform(-0.1, 0.2, (20, 2)), rng.uniform(-3, 3, (20, 2)), \
        rng.uniform(-3, 3, (20, 2))
    hb, hab = fb.closures(X, QA, QD)                                # the array path
    for k in range(20):
        h, ha = fb.closures(X[k], QA[k], QD[k])                     # one configuration
        want_h, want_ha = fb_closures_written_here(geom, X[k], QA[k], QD[k])
        np.testing.assert_allclose(h * (h + 2 * l2) / 2, want_h, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(ha, want_ha, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(h, hb[k], rtol=0, atol=1e-16)
        np.testing.assert_allclose(ha, hab[k], rtol=0, atol=1e-16)


# ---------------------------------------------------------------- the cache and the command
def test_generated_code_is_cached_keyed_by_the_declaration(tmp_path, monkeypatch):
    """First use writes the module (derivation time > 0), the second reads it (0 s, same
    file); a changed declaration gets another key; the command regenerates."""
    monkeypatch.setenv("PKMCROSS_DERIVED_DIR", str(tmp_path))
    decl = DECLARED["five_bar_dyad"]
    first = derive(decl)
    assert first.seconds > 0 and first.path.parent == tmp_path
    assert "Do not edit" in first.path.read_text()
    again = derive(decl)
    assert again.seconds == 0.0 and again.path == first.path
    changed = dataclasses.replace(decl, parameters=decl.parameters[:-1] + (
        dataclasses.replace(decl.parameters[-1], default=2e-5),))
    assert cache_key(changed) != first.key and cache_key(decl) == first.key
    stale = tmp_path / "five_bar_dyad_0123456789abcdef.py"
    stale.write_text("")
    keep = tmp_path / "five_bar_dyad_notes.py"
    keep.write_text("")
    first.path.unlink()
    assert main(["five_bar_dyad"]) == 0
    assert first.path.exists() and not stale.exists() and keep.exists()
    assert main(["no_such_robot"]) == 2


# ---------------------------------------------------------------- refusals
FB = DECLARED["five_bar"]
FILE = "five_bar/declaration.py"


def _params_without(decl, name):
    return tuple(p for p in decl.parameters if p.name != name)


def _with_param(decl, name, **change):
    return tuple(dataclasses.replace(p, **change) if p.name == name else p
                 for p in decl.parameters)


REFUSED_AT_CONSTRUCTION = {
    "missing unit of a parameter": (dict(parameters=_with_param(FB, "l11", unit="")),
                                    r"'l11' has no unit"),
    "missing unit of a coordinate": (dict(x=(Coordinate("x", "m"), Coordinate("y", ""))),
                                     r"'y' has no unit"),
    "unit of a joint against its type": (dict(qa=(Joint("q11", "m", "revolute"),
                                                  FB.qa[1])), r"'q11' has unit 'm'.*'rad'"),
    "unknown joint type": (dict(qa=(Joint("q11", "rad", "spherical"), FB.qa[1])),
                           r"'q11' has type 'spherical'"),
    "unknown parameter kind": (dict(parameters=_with_param(FB, "m3", kind="inertial")),
                               r"'m3' has kind 'inertial'"),
    "base set not first": (dict(parameters=_with_param(FB, "m12", base=True)),
                           r"base parameter 'm12' is declared after 'fv21'.*base set first"),
    "friction on a joint that is not actuated": (
        dict(friction=(Friction("q31", coulomb="fs11"),)),
        r"joint 'q31', which is not an actuated joint; expected one of \('q11', 'q21'\)"),
    "friction with an undeclared parameter": (
        dict(friction=(Friction("q11", coulomb="fs99"),)), r"uses parameter 'fs99'"),
    "as many coordinates as actuated joints": (dict(x=FB.x[:1]), r"1 platform coordinates"),
    "a name declared twice": (dict(parameters=FB.parameters + (Parameter("x", "m", "geometric",
                                                                         0.0),)),
                              r"name 'x' is declared twice"),
}


@pytest.mark.parametrize("case", sorted(REFUSED_AT_CONSTRUCTION))
def test_a_wrong_declaration_is_refused_when_it_is_built(case):
    change, msg = REFUSED_AT_CONSTRUCTION[case]
    with pytest.raises(DeclarationError, match=msg) as e:
        dataclasses.replace(FB, **change)
    assert "robot 'five_bar'" in str(e.value) and FILE in str(e.value)


def _h_one(s, p, x, qa):
    return FB.h(s, p, x, qa)[:1]


def _bodies_undeclared(s, p, x, qa, qd):
    return FB.bodies(s, p, x, qa, qd) + [Body("extra", "tree", mass=p.m_extra, com=(0, 0))]


def _bodies_unknown_joint(s, p, x, qa, qd):
    return FB.bodies(s, p, x, qa, qd) + [Body("extra", "tree", mass=1, com=(0, 0),
                                              angle=qa.q31)]


def _bodies_tree_on_x(s, p, x, qa, qd):
    return FB.bodies(s, p, x, qa, qd) + [Body("extra", "tree", mass=1, com=(x.x, 0))]


def _bodies_mass_on_q(s, p, x, qa, qd):
    return FB.bodies(s, p, x, qa, qd) + [Body("extra", "tree", mass=qa.q11, com=(0, 0))]


def _ha_index(s, p, x, qa, qd):
    return [qd[2], qd[1]]


REFUSED_AT_LOAD = {
    "a parameter used but not declared": (dict(parameters=_params_without(FB, "l12")),
                                          r"parameter 'l12' is used but not declared"),
    "an undeclared parameter in a body": (dict(bodies=_bodies_undeclared),
                                          r"parameter 'm_extra' is used but not declared"),
    "a closure of the wrong dimension": (dict(h=_h_one),
                                         r"h returns 1 equations; expected 2 \(n_dof"),
    "an actuated joint not in the coordinates": (
        dict(bodies=_bodies_unknown_joint),
        r"qa.q31 is used but 'q31' is not one of the declared qa \('q11', 'q21'\)"),
    "a coordinate index not declared": (dict(h_a=_ha_index), r"h_a indexes a coordinate"),
    "a tree body moving with the platform": (dict(bodies=_bodies_tree_on_x),
                                             r"tree body 'extra' depends on \['x.x'\]"),
    "a mass that depends on a joint": (dict(bodies=_bodies_mass_on_q),
                                       r"mass of body 'extra' depends on \['qa.q11'\]"),
}


@pytest.mark.parametrize("case", sorted(REFUSED_AT_LOAD))
def test_a_wrong_declaration_is_refused_when_it_is_loaded(case, tmp_path, monkeypatch):
    """Refused by derive() before anything is generated (nothing written to the cache)."""
    monkeypatch.setenv("PKMCROSS_DERIVED_DIR", str(tmp_path))
    change, msg = REFUSED_AT_LOAD[case]
    decl = dataclasses.replace(FB, **change)
    with pytest.raises(DeclarationError, match=msg) as e:
        derive(decl)
    assert "robot 'five_bar'" in str(e.value)
    assert ".py" in str(e.value)                       # the declaring file
    assert not list(tmp_path.glob("*.py"))


def test_h_that_depends_on_the_passive_joints_is_refused():
    """h may not depend on qd (eqs. 1, 26 have no q̇d term): seen from its symbols, however
    it got hold of them."""
    import sympy
    qd_sym = sympy.Symbol("qd_q12")

    def h_bad(s, p, x, qa):
        return [FB.h(s, p, x, qa)[0] + qd_sym, FB.h(s, p, x, qa)[1]]

    with pytest.raises(DeclarationError, match=r"h depends on \['qd.q12'\]; expected a "
                                               r"function of the parameters, x, qa only"):
        symbolic_terms(dataclasses.replace(FB, h=h_bad))


def test_every_robot_folder_with_a_declaration_is_discovered(tmp_path, monkeypatch):
    """declared.ALL is the folders of model/robots/ that hold a declaration.py (no list to
    edit: the 3-RRR is there by its folder alone); in another package a folder without one
    is skipped and a declaration not named after its folder is refused, naming both."""
    import sys
    from pathlib import Path

    import pkmcross.model.robots as pkg
    from pkmcross.model.declaration import DeclarationError
    from pkmcross.model.robots.declared import ALL, discover
    folders = sorted(p.name for p in Path(pkg.__file__).parent.iterdir()
                     if (p / "declaration.py").is_file())
    assert list(ALL) == folders and "three_rrr" in ALL
    root = tmp_path / "myrobots"
    for name, decl_name in (("robo_a", "robo_a"), ("robo_b", None)):
        (root / name).mkdir(parents=True)
        (root / name / "__init__.py").write_text("")
        if decl_name:
            (root / name / "declaration.py").write_text(
                "import dataclasses\nfrom pkmcross.model.robots.declared import ALL\n"
                f"DECLARATION = dataclasses.replace(ALL['three_rrr'], name={decl_name!r})\n")
    (root / "__init__.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    found = discover(root, "myrobots")
    assert list(found) == ["robo_a"]
    assert found["robo_a"].h is ALL["three_rrr"].h
    (root / "robo_c").mkdir()
    (root / "robo_c" / "__init__.py").write_text("")
    (root / "robo_c" / "declaration.py").write_text(
        "import dataclasses\nfrom pkmcross.model.robots.declared import ALL\n"
        "DECLARATION = dataclasses.replace(ALL['three_rrr'], name='other')\n")
    for k in [k for k in sys.modules if k.startswith("myrobots")]:
        monkeypatch.delitem(sys.modules, k)
    with pytest.raises(DeclarationError, match="robo_c.*'other'"):
        discover(root, "myrobots")
