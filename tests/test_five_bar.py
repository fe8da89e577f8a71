"""Five-bar model (issue 2): Jacobians vs finite differences, geometric models, modes,
singularity analysis at the paper's point S, and input validation."""

import numpy as np
import pytest

from pkmcross import FiveBar, State

from support import closures, geom_of, random_regular_configs

SECOND = dict(A11=(-0.10, 0.0), A21=(0.10, 0.0), l11=0.12, l12=0.15, l21=0.12, l22=0.15,
              zz11=0.02, zz21=0.02, m3=0.5, working_mode_default=(1, -1))
ROBOTS = {"ls2n": FiveBar.ls2n(), "second": FiveBar(**SECOND)}

# Central differences with h = 1e-6 have truncation error ~h² |h'''| ≈ 1e-12 and rounding
# ~eps/h ≈ 1e-10 on O(0.1) quantities: 1e-7 absolute is a safe bound for first
# derivatives; second differences (h = 1e-4) carry ~eps/h² ≈ 1e-8 rounding.
H1, ATOL1 = 1e-6, 1e-7
H2, ATOL2 = 1e-4, 1e-6


def fd_jac(f, z, h=H1):
    z = np.asarray(z, float)
    cols = []
    for k in range(z.size):
        e = np.zeros_like(z)
        e[k] = h
        cols.append((f(z + e) - f(z - e)) / (2 * h))
    return np.stack(cols, axis=-1)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_first_order_jacobians_match_finite_differences(name):
    robot = ROBOTS[name]
    g = geom_of(robot)
    rng = np.random.default_rng(20261213)
    configs = random_regular_configs(robot, rng, 60)
    for x, qa, qd in configs:
        kin = robot.kinematics(State(qa, qd, x, np.zeros(2), np.zeros(2), np.zeros(2)))
        A = fd_jac(lambda z: closures(g, z, qa, qd)[0], x)
        B = fd_jac(lambda z: closures(g, x, z, qd)[0], qa)
        Jx = fd_jac(lambda z: closures(g, z, qa, qd)[1], x)
        Ja = -fd_jac(lambda z: closures(g, x, z, qd)[1], qa)
        Jd = -fd_jac(lambda z: closures(g, x, qa, z)[1], qd)
        for got, want in ((kin.A, A), (kin.B, B), (kin.Jx, Jx), (kin.Ja, Ja), (kin.Jd, Jd)):
            np.testing.assert_allclose(got, want, rtol=0, atol=ATOL1)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_second_order_terms_match_finite_differences(name):
    """b and d are the velocity-quadratic parts of d²h/dt², d²h_a/dt² (eqs. 26, 27):
    along a straight line z(t) = z0 + v t (zero accelerations) they equal the second
    time derivative, taken here by a central second difference."""
    robot = ROBOTS[name]
    g = geom_of(robot)
    rng = np.random.default_rng(7)
    for x, qa, qd in random_regular_configs(robot, rng, 50):
        xd, qad, qdd = rng.normal(size=2) * 0.5, rng.normal(size=2) * 3, rng.normal(size=2) * 3
        kin = robot.kinematics(State(qa, qd, x, qad, qdd, xd))

        def H(t):
            return np.concatenate(closures(g, x + xd * t, qa + qad * t, qd + qdd * t))

        def D(h):
            return (H(h) - 2 * H(0.0) + H(-h)) / h**2

        second = (4 * D(H2 / 2) - D(H2)) / 3  # Richardson: O(h⁴) truncation
        np.testing.assert_allclose(kin.b, second[:2], rtol=0, atol=ATOL2)
        np.testing.assert_allclose(kin.d, second[2:], rtol=0, atol=ATOL2)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_igm_dgm_identities_every_mode(name):
    robot = ROBOTS[name]
    rng = np.random.default_rng(3)
    for x, _, _ in random_regular_configs(robot, rng, 40):
        for wm in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            qa = robot.igm(x, wm)
            assert robot.working_mode(x, qa) == wm
            mu = robot.assembly_mode(x, qa)
            np.testing.assert_allclose(robot.dgm(qa, mu), x, rtol=0, atol=1e-12)
            # both branches, ordered (+1, −1) by their assembly mode, x among them
            br = robot.dgm_branches(qa)
            assert [robot.assembly_mode(b, qa) for b in br] == [1, -1]
            np.testing.assert_allclose(br[0 if mu == 1 else 1], x, rtol=0, atol=1e-12)
            # the other assembly mode is another point with the same qa
            other = robot.dgm(qa, -mu)
            assert robot.assembly_mode(other, qa) == -mu or np.allclose(other, x, atol=1e-9)
            # DGM∘IGM: the other solution maps back to the same joints in its own mode
            back = robot.igm(other, robot.working_mode(other, qa))
            np.testing.assert_allclose(np.angle(np.exp(1j * (back - qa))), 0.0,
                                       rtol=0, atol=1e-10)
            # branch continuity with a previous estimate
            np.testing.assert_allclose(robot.dgm(qa, None, previous=x + 1e-4), x, atol=1e-12)


def test_paper_point_S_is_near_singular():
    """Paper sec. 4.2: S = (−0.048, 0.067) m is the crossing point; Table 2 gives
    ÿ/ẍ = 0.469/2, i.e. distal links at atan(0.2345) = 13.2° (criterion (59))."""
    robot = ROBOTS["ls2n"]
    wm = robot.working_mode_default
    S = np.array([-0.048, 0.067])
    qa = robot.igm(S, wm)
    s = robot.state(S, qa)
    e = np.linalg.svd(robot.kinematics(s).A, compute_uv=False)
    ratio = e[-1] / e[0]
    xs, dist = robot.nearest_singular(S, wm)
    qs = robot.igm(xs, wm)
    theta = np.degrees(robot.distal_angles(xs, qs))
    print(f"\nS: sigma_min/sigma_max(A) = {ratio:.3e}; nearest type 2 point "
          f"{xs} m at {dist*1e3:.3f} mm; distal links at {theta[0]:.3f} deg and "
          f"{(theta[1] + 180) % 360:.3f} deg (mod 180)")
    assert ratio < 1e-2
    assert dist < 1e-3
    assert abs(robot.assembly_indicator(xs, qs)) < 1e-9
    np.testing.assert_allclose(theta[0], 13.2, atol=0.1)
    np.testing.assert_allclose((theta[1] + 180) % 360, 13.2, atol=0.1)
    # Table 2's acceleration satisfies eq. (59) there to the 3 printed digits
    assert robot.criterion_eq59(xs, qs, [2.0, 0.469]) < np.radians(0.1)


def test_A_and_B_in_different_assembly_modes_same_working_mode():
    robot = ROBOTS["ls2n"]
    wm = robot.working_mode_default
    A, B = np.array([0.0, 0.15]), np.array([0.0, 0.02])
    qA, qB = robot.igm(A, wm), robot.igm(B, wm)
    np.testing.assert_allclose(np.degrees(qA), [94.96, 85.04], atol=0.01)  # DESIGN.md
    np.testing.assert_allclose(np.degrees(qB), [88.48, 91.52], atol=0.01)
    assert robot.working_mode(A, qA) == robot.working_mode(B, qB) == wm
    assert robot.assembly_mode(A, qA) == 1 and robot.assembly_mode(B, qB) == -1


def test_kernel_and_condition_numbers():
    robot = ROBOTS["ls2n"]
    wm = robot.working_mode_default
    xs, _ = robot.nearest_singular([-0.048, 0.067], wm)
    qs = robot.igm(xs, wm)
    kin = robot.kinematics(robot.state(xs, qs))
    xs_dot = robot.kernel_x(xs, qs)
    np.testing.assert_allclose(kin.A @ xs_dot, 0.0, atol=1e-9)
    # ẋ_s ⊥ the distal links (paper Fig. 1)
    th = robot.distal_angles(xs, qs)[0]
    assert abs(xs_dot @ [np.cos(th), np.sin(th)]) < 1e-8
    from pkmcross.model.mechanism import cond2
    assert cond2(kin.A) > 1e6
    assert cond2(kin.Jd) == pytest.approx(1.0)  # Jd = diag(l12, l22): no LPJTS on a five-bar


def test_locus_curves_lie_on_singularity_and_type1_on_boundary():
    robot = ROBOTS["second"]
    wm = robot.working_mode_default
    curves = robot.type2_locus(wm, n=200)
    pts = np.concatenate(curves)
    s = robot.singularity_indicator(pts, wm)
    ok = np.isfinite(s)
    assert ok.mean() > 0.95
    assert np.max(np.abs(s[ok])) < 1e-7  # sine of the angle between distal links
    for c in robot.type1_curves():
        r = np.linalg.norm(c[:, None, :] - robot._base, axis=-1)
        on = np.isclose(r, robot._l1 + robot._l2, atol=1e-12) | np.isclose(
            r, np.abs(robot._l1 - robot._l2), atol=1e-12)
        assert np.all(on.any(axis=1))


@pytest.mark.parametrize("kwargs, match", [
    (dict(l11=0.0), r"l11 must be > 0 \(a length in m\), got 0.0"),
    (dict(l22=-0.1), r"l22 must be > 0 \(a length in m\), got -0.1"),
    (dict(A21=(-0.059, 0.0)), "coincide"),
    (dict(A11=(np.nan, 0.0)), "A11 must be finite"),
    (dict(m3=np.inf), "m3 must be a finite real number"),
    (dict(working_mode_default=(1, 0)), "pair of ±1"),
])
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FiveBar.ls2n(**kwargs)


def test_bad_inputs_raise():
    robot = ROBOTS["ls2n"]
    with pytest.raises(ValueError, match="outside the workspace"):
        robot.igm([0.0, 0.3], (1, -1))
    with pytest.raises(ValueError, match="x must be finite"):
        robot.igm([np.nan, 0.1], (1, -1))
    with pytest.raises(ValueError, match="x must be finite"):
        robot.igm([np.inf, 0.1], (1, -1))
    with pytest.raises(ValueError, match="pair of ±1"):
        robot.igm([0.0, 0.1], (2, -1))
    with pytest.raises(ValueError, match="pair of ±1"):
        robot.igm([0.0, 0.1], 1)
    with pytest.raises(ValueError, match="qa must be finite"):
        robot.dgm([np.nan, 1.0], 1)
    with pytest.raises(ValueError, match="assembly_mode must be"):
        robot.dgm([1.0, 1.0], 0)
    with pytest.raises(ValueError, match="not assemblable"):
        robot.dgm([np.pi, 0.0], 1)


def test_workspace_cli_writes_png_and_json(tmp_path):
    import json

    from pkmcross.cli import main
    assert main(["workspace", "--out", str(tmp_path), "--grid", "120"]) == 0
    data = json.loads((tmp_path / "workspace.json").read_text())
    assert (tmp_path / "workspace.png").stat().st_size > 10_000
    assert data["points"]["A"]["assembly_mode"] == 1
    assert data["points"]["B"]["assembly_mode"] == -1
    assert len(data["type2_curves"]) >= 1


def test_shifted_geometry_moves_the_joints_it_names():
    """A calibration error: the shifted robot's own IGM closes the independently written
    loop with the shifted geometry, and no longer with the nominal one."""
    robot = FiveBar.ls2n()
    d = {"A11x": 0.004, "A21y": -0.003, "l12": 0.002, "l21": -0.001}
    sh = robot.shifted(d)
    g = geom_of(robot)
    g["A11"] = (g["A11"][0] + 0.004, g["A11"][1])
    g["A21"] = (g["A21"][0], g["A21"][1] - 0.003)
    g["l12"] += 0.002
    g["l21"] -= 0.001
    x = np.array([0.0, 0.10])
    qa = sh.igm(x, (1, 1))
    qd = sh.passive(x, qa)
    np.testing.assert_allclose(np.concatenate(closures(g, x, qa, qd)), 0.0, atol=1e-12)
    assert np.max(np.abs(closures(geom_of(robot), x, qa, qd)[0])) > 1e-4
    assert robot.shifted({}) == robot
    with pytest.raises(ValueError, match="unknown geometric values"):
        robot.shifted({"l13": 0.001})
