"""LPJTS case study (issue 6): the dyad's model, the contact trajectory, the plant."""

import numpy as np
import pytest

from pkmcross import State
from pkmcross.model.idm import joint_space_classical, joint_space_lpjts
from pkmcross.model.mechanism import kernel_direction
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.plants import PinocchioFiveBarDyad
from pkmcross.reference import (TrajectoryError, lpjts_demo, passive_effort, plan_contact,
                                required_phi_ddot)

from support import kkt_forward_dyad

MECH = FiveBarDyad.lpjts_demo()
WM = MECH.working_mode_default


def dyad_closure(q, C=MECH.C, l1=MECH.l31, l2=MECH.l32):
    return np.asarray(C) + l1 * np.array([np.cos(q[0]), np.sin(q[0])]) + l2 * np.array(
        [np.cos(q[0] + q[1]), np.sin(q[0] + q[1])])


def random_states(rng, n):
    out = []
    while len(out) < n:
        x = rng.uniform([-0.04, 0.133], [0.04, 0.165])
        if not MECH.in_workspace(x, margin=1e-3):
            continue
        qa = MECH.igm(x, WM)
        lam = int(rng.choice([-1, 1]))
        qd = MECH.dyad_joints(x, lam)
        if abs(np.sin(qd[1])) < 0.2:
            continue
        out.append(MECH.state(x, qa, x_dot=rng.normal(size=2) * 0.2, qd=qd))
    return out


def test_dyad_jacobian_kernel_and_d_against_finite_differences():
    rng = np.random.default_rng(4)
    h = 1e-6
    for s in random_states(rng, 30):
        kin = MECH.kinematics(s)
        Jd_fd = np.column_stack([(dyad_closure(s.qd + h * e) - dyad_closure(s.qd - h * e)) / (2 * h)
                                 for e in np.eye(2)])
        np.testing.assert_allclose(kin.Jd, Jd_fd, rtol=0, atol=1e-8)   # h_a = x − closure
        H = 1e-4
        f = lambda t: dyad_closure(s.qd + s.qd_dot * t)  # noqa: E731
        D = lambda hh: (f(hh) - 2 * f(0) + f(-hh)) / hh**2  # noqa: E731
        second = (4 * D(H / 2) - D(H)) / 3                 # Richardson, O(h⁴)
        np.testing.assert_allclose(kin.d, -second, rtol=0, atol=1e-6)  # h_a = x − closure: d = −closure″
    # kernel at the stretched configuration: the elbow swings, the tip stays
    qd = np.array([-np.pi / 2, 0.0])
    k = kernel_direction(MECH._Jd(qd))
    np.testing.assert_allclose(MECH._Jd(qd) @ k, 0, atol=1e-15)
    np.testing.assert_allclose(abs(k @ np.array([MECH.l32, -MECH.L])) / np.hypot(MECH.l32, MECH.L), 1.0)


def test_first_and_second_order_equations_hold_for_the_plant_motion():
    """Eqs. (1), (2), (26), (27) of the model, evaluated with the velocities and
    accelerations of the Pinocchio plant (five-bar + dyad) after 10 ms of its own motion
    under a random torque: the plant keeps its loops closed by its own constraint Jacobians,
    so this tests A, B, J_x, J_a, J_d, b, d against them. Residuals relative to |B q̇a|,
    |ẋ|, |B q̈a|, |ẍ|: measured 6e-13, 2.7e-10 (the velocity constraint of the fast dyad,
    up to 47 rad/s, drifts at the RK4 step), 3e-13, 9e-15; tolerance 1e-8."""
    P = PinocchioFiveBarDyad(MECH)
    rng = np.random.default_rng(14)
    for s in random_states(rng, 10):
        z = P.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, s.qd)     # q̇d from the plant's J
        tau = rng.normal(size=2) * 0.5
        z = P.step(z, tau, 0.01)
        (qa, qa_dot), (x, x_dot), (qd, qd_dot) = P.joints(z), P.platform(z), P.passive_joints(z)
        kin = MECH.kinematics(State(qa, qd, x, qa_dot, qd_dot, x_dot))
        qa_dd, x_dd = P.joint_acceleration(z, tau)
        qd_dd = P.acceleration(z, tau)[4:6]
        for r, scale in ((kin.A @ x_dot + kin.B @ qa_dot, kin.B @ qa_dot),
                         (kin.Jx @ x_dot - kin.Ja @ qa_dot - kin.Jd @ qd_dot, x_dot),
                         (kin.A @ x_dd + kin.B @ qa_dd + kin.b, kin.B @ qa_dd),
                         (kin.Jx @ x_dd - kin.Ja @ qa_dd - kin.Jd @ qd_dd + kin.d, x_dd)):
            np.testing.assert_allclose(r, 0.0, rtol=0, atol=1e-8 * np.linalg.norm(scale))


def test_dyad_effort_against_lagrangian_finite_differences():
    """τ_d = M_d q̈ + c_d equals d/dt ∂T/∂q̇d − ∂T/∂qd of the dyad's kinetic energy
    (two uniform bars), evaluated by finite differences along a motion."""
    def T(q, w):
        l1, l2, m1, m2 = MECH.l31, MECH.l32, MECH.m31, MECH.m32
        p1 = np.array([-np.sin(q[0]), np.cos(q[0])]) * w[0] * l1 / 2
        e = np.array([-np.sin(q[0]), np.cos(q[0])]) * w[0] * l1
        p2 = e + np.array([-np.sin(q[0] + q[1]), np.cos(q[0] + q[1])]) * (w[0] + w[1]) * l2 / 2
        return 0.5 * (m1 * p1 @ p1 + MECH.I31 * w[0] ** 2 + m2 * p2 @ p2 + MECH.I32 * (w[0] + w[1]) ** 2)

    rng = np.random.default_rng(8)
    h = 1e-5
    for s in random_states(rng, 20):
        qdd = rng.normal(size=2) * 10
        dyn = MECH.dynamics(s)
        tau_d = dyn.Md @ np.concatenate([np.zeros(2), qdd]) + dyn.cd

        def dTdw(q, w):
            return np.array([(T(q, w + h * e) - T(q, w - h * e)) / (2 * h) for e in np.eye(2)])

        dt = 1e-5
        q_p, w_p = s.qd + s.qd_dot * dt + 0.5 * qdd * dt**2, s.qd_dot + qdd * dt
        q_m, w_m = s.qd - s.qd_dot * dt + 0.5 * qdd * dt**2, s.qd_dot - qdd * dt
        ddt = (dTdw(q_p, w_p) - dTdw(q_m, w_m)) / (2 * dt)
        dTdq = np.array([(T(s.qd + h * e, s.qd_dot) - T(s.qd - h * e, s.qd_dot)) / (2 * h) for e in np.eye(2)])
        np.testing.assert_allclose(tau_d, ddt - dTdq, rtol=1e-5, atol=1e-9)


def test_lpjts_idm_equals_classical_away_from_singularity():
    """Eq. (24) and the eq. (20)–(21) form equal eq. (12) with σ_p = σ_sp = 1 (1e-10)."""
    from pkmcross.model.idm import joint_space_lpjts_lambda
    rng = np.random.default_rng(12)
    for s in random_states(rng, 30):
        kin, dyn = MECH.kinematics(s), MECH.dynamics(s)
        M12, h12 = joint_space_classical(kin, dyn, 2)
        for fn in (joint_space_lpjts, joint_space_lpjts_lambda):
            Mp, hp, _ = fn(kin, dyn, 2, 1.0, 1.0)
            np.testing.assert_allclose(Mp, M12, rtol=0, atol=1e-10 * max(1, np.abs(M12).max()))
            np.testing.assert_allclose(hp, h12, rtol=0, atol=1e-10 * max(1, np.abs(h12).max()))


@pytest.fixture(scope="module")
def demo():
    """The case's reference: the preset pressed for ±10 % parameter error (the registry's)."""
    from pkmcross import robots
    ref = robots.by_case("lpjts-demo").preset(MECH)
    assert ref is lpjts_demo(MECH, model_error=0.1)
    return ref


@pytest.fixture(scope="module")
def touch(demo):
    """The preset's path without the press (the actuated joints on the planned path, as
    ``lpjts_demo()`` plans it)."""
    return demo.pressed(0.0)


def test_demo_contacts_meet_the_criterion_and_flip_the_elbow(demo):
    assert [round(c.t_s, 6) for c in demo.crossings] == [0.3, 0.9]
    for c in demo.crossings:
        np.testing.assert_allclose(c.point, [0.0, 0.13], atol=1e-12)
        assert c.criterion_residual < 1e-9
        assert c.assembly_mode_after == -c.assembly_mode_before
        s = demo.state(c.t_s)
        assert abs(np.sin(s.qd[1])) < 1e-12          # exactly stretched
        assert np.linalg.norm(s.qd_dot) > 1.0         # and moving through it
    lam = demo.leg_mode(np.array([0.0, 0.5, 1.2]))
    assert lam.tolist() == [1, -1, 1]


def test_five_bar_stays_away_from_its_own_singularities(demo):
    """The issue's placement claim: 1/κ(A) > 0.5 along the path."""
    from pkmcross.model.idm import inv_cond_sv
    x, _, _ = demo.cartesian(np.linspace(0, 1.2, 400))
    ik = [inv_cond_sv(np.linalg.svd(MECH.first_order(xi, MECH.igm(xi, WM), np.zeros(2))[0],
                                    compute_uv=False)) for xi in x]
    print(f"\nmin 1/kappa(A) along lpjts-demo: {min(ik):.3f}")
    assert min(ik) > 0.5


_SEGMENT_ENDS = np.array([0.0, 0.6, 1.2])


def _dyad_rates(demo, t):
    """(q̇d, q̈d) of the dyad from the platform motion, analytically: ẋ = J q̇d and
    ẍ = J q̈d − l31 u(q31) q̇31² − l32 u(θ) θ̇², J = [l31 u⊥(q31) + l32 u⊥(θ), l32 u⊥(θ)]
    written here (the dyad's forward kinematics differentiated twice), valid where J is
    invertible (everywhere but the contact instants)."""
    p, _, _ = demo.passive(t)
    _, v, a = demo.cartesian(t)
    l1, l2 = MECH.l31, MECH.l32
    u = lambda q: np.array([np.cos(q), np.sin(q)])  # noqa: E731
    up = lambda q: np.array([-np.sin(q), np.cos(q)])  # noqa: E731
    w, wd = np.empty_like(p), np.empty_like(p)
    for i, (q1, q2) in enumerate(p):
        th = q1 + q2
        J = np.column_stack([l1 * up(q1) + l2 * up(th), l2 * up(th)])
        w[i] = np.linalg.solve(J, v[i])
        wd[i] = np.linalg.solve(J, a[i] + l1 * u(q1) * w[i, 0] ** 2 + l2 * u(th) * w[i].sum() ** 2)
    return w, wd


def test_joint_and_passive_derivatives_match_finite_differences(demo):
    """q̇a against central differences of the IGM; ẋ, ẍ against 5-point differences of x(t);
    the reference's q̇d, q̈d (5-point differences with h = 1e-3 of the half-angle form, see
    trajectory/contact.py) against the analytic rates of the dyad (:func:`_dyad_rates`), and at
    the contact instants, where J_d is singular, against the analytic rates at t_c ± δ
    extrapolated to t_c (O(δ⁴), δ = 3e-4 s).

    Tolerances from the truncation order, h = 1e-3: the 5-point stencils err by h⁴|f⁽⁵⁾|/30
    (first derivative) and h⁴|f⁽⁶⁾|/90 (second); measured against the exact derivatives:
    ẋ 3.1e-10 m/s, ẍ 2.3e-9 m/s² (rounding, eps|x|/h² ≈ 2e-10 times the stencil's weights),
    q̇d 6.4e-9 rad/s, q̈d 6.3e-8 rad/s² (|q⁽⁶⁾| ≈ 5e6 rad/s⁶ near the contacts); the
    tolerances are 3× these. Samples closer than 2.5 ms to a segment end are left out: there
    the stencil reaches into the next segment, where the platform's jerk jumps (see
    test_passive_rates_at_segment_ends)."""
    t_c = np.array([c.t_s for c in demo.crossings])
    t = np.linspace(0.0, 1.2, 481)
    t = t[(np.min(np.abs(t[:, None] - _SEGMENT_ENDS), axis=1) > 2.5e-3)
          & (np.min(np.abs(t[:, None] - t_c), axis=1) > 1e-6)]
    t = np.sort(np.concatenate([t, t_c]))                  # the contact instants exactly
    h = 1e-5
    q, qd, _ = demo.joint(t)
    qp, qm = demo.joint(t + h)[0], demo.joint(t - h)[0]
    np.testing.assert_allclose(qd, (qp - qm) / (2 * h), rtol=0, atol=1e-6)
    x, v, a = demo.cartesian(t)
    H = 1e-3
    f = [demo.cartesian(t + k * H)[0] for k in (-2, -1, 0, 1, 2)]
    np.testing.assert_allclose(v, (-f[4] + 8 * f[3] - 8 * f[1] + f[0]) / (12 * H), rtol=0,
                               atol=1e-9)
    np.testing.assert_allclose(a, (-f[4] + 16 * f[3] - 30 * f[2] + 16 * f[1] - f[0]) / (12 * H**2),
                               rtol=0, atol=7e-9)
    p, pd, pdd = demo.passive(t)
    contact = np.isin(t, t_c)
    assert contact.sum() == 2
    w, wd = _dyad_rates(demo, t[~contact])
    np.testing.assert_allclose(pd[~contact], w, rtol=0, atol=2e-8)
    np.testing.assert_allclose(pdd[~contact], wd, rtol=0, atol=2e-7)
    d = 3e-4
    for tc, got1, got2 in zip(t[contact], pd[contact], pdd[contact]):
        w1, wd1 = _dyad_rates(demo, tc + np.array([-d, d]))
        w2, wd2 = _dyad_rates(demo, tc + np.array([-2 * d, 2 * d]))
        np.testing.assert_allclose(got1, (4 * w1.mean(0) - w2.mean(0)) / 3, rtol=0, atol=2e-8)
        np.testing.assert_allclose(got2, (4 * wd1.mean(0) - wd2.mean(0)) / 3, rtol=0, atol=2e-7)
    # the angles: the half-angle inverse kinematics closes the dyad onto x (forward
    # kinematics written here), on the planned elbow branch — which the closure alone
    # cannot tell (both branches close it)
    for pi, xi in zip(p, x):
        np.testing.assert_allclose(dyad_closure(pi), xi, atol=1e-14)
    lam = np.where(np.sin(p[:, 1]) >= 0, 1, -1)
    planned = np.where((t < 0.3) | (t > 0.9), MECH.leg_mode_default, -MECH.leg_mode_default)
    np.testing.assert_array_equal(lam[~contact], planned[~contact])


def test_passive_rates_at_segment_ends(demo):
    """At the ends of the contact segments the platform is at rest: q̇d = q̈d = 0 (each
    sample's stencil sees its segment's smooth motion, not the clamped rest beyond it:
    before the fix, q̈d was ±1.5e-2 rad/s² there)."""
    _, pd, pdd = demo.passive(_SEGMENT_ENDS)
    _, v, a = demo.cartesian(_SEGMENT_ENDS)
    assert np.all(v == 0) and np.all(a == 0)
    np.testing.assert_allclose(pd, 0.0, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pdd, 0.0, rtol=0, atol=1e-6)


def test_required_phi_ddot_matches_numerical_criterion():
    """The closed-form condition: a contact with φ̈(t_c) from required_phi_ddot meets the
    criterion; symmetric radial profiles need φ̈ = 0, and a bump violates it."""
    assert required_phi_ddot(MECH, -1.6, 0.0) == 0.0
    assert abs(required_phi_ddot(MECH, -1.6, 30.0)) > 0
    with pytest.raises(TrajectoryError, match="LPJTS criterion .* violated"):
        plan_contact(MECH, [dict(t0=0, tf=0.6, phi0=-np.pi / 2 - 0.25, phi1=-np.pi / 2 + 0.25,
                                 depth=0.015, phi_bump=0.05)])


@pytest.mark.parametrize("spec, match", [
    (dict(t0=0.5, tf=0.2, phi0=-1.8, phi1=-1.3, depth=0.015), "times must be ordered"),
    (dict(t0=0, tf=0.6, phi0=-1.8, phi1=-1.3, depth=0.0), "depth=0.0"),
    (dict(t0=0, tf=0.6, phi0=-2.6, phi1=-0.5, depth=0.015), "leaves the workspace|type 1"),
    (dict(t0=0, tf=0.6, phi0=np.nan, phi1=-1.3, depth=0.015), "phi0 must be finite"),
])
def test_refusals(spec, match):
    with pytest.raises(TrajectoryError, match=match):
        plan_contact(MECH, [spec])


def test_plant_agrees_with_independent_kkt_including_the_contact(demo):
    rng = np.random.default_rng(3)
    P = PinocchioFiveBarDyad(MECH, coulomb_velocity=0.0)
    states = random_states(rng, 25) + [demo.planned_state(c.t_s) for c in demo.crossings]
    for s in states:
        z = P.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, s.qd, s.qd_dot)
        tau = rng.normal(size=2)
        a = P.acceleration(z, tau)
        qa_dd, x_dd = P.joint_acceleration(z, tau)
        k_qa, k_x, k_qd = kkt_forward_dyad(MECH, s.qa, s.x, s.qd, s.qa_dot, s.x_dot, s.qd_dot, tau)
        np.testing.assert_allclose(qa_dd, k_qa, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(x_dd, k_x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(a[4:6], k_qd, rtol=1e-9, atol=1e-7)
        assert max(P.loop_drifts(z)) < 1e-12


def test_at_contact_the_kkt_plant_realises_the_commanded_acceleration(touch):
    """At the contact, with the criterion met, τ from the LPJTS model (σ_p = 0, eq. 24)
    makes the independent KKT dynamics produce q̈a = the reference's q̈a (on the path
    without the press, whose joints are the planned motion's)."""
    demo = touch
    from pkmcross.control import SingularityCTC

    from support import FixedEstimator
    for c in demo.crossings:
        s, qdd = demo.sample(c.t_s)
        for form in ("eq24", "eq20"):
            ctrl = SingularityCTC(MECH, demo, 100, 20, estimator=FixedEstimator(s), lpjts_form=form)
            M, h, d = ctrl.model_terms(s)
            assert d.branch == "lpjts" and d.sigma_p == 0.0
            tau = M @ qdd + h
            k_qa, _, _ = kkt_forward_dyad(MECH, s.qa, s.x, s.qd, s.qa_dot, s.x_dot, s.qd_dot, tau)
            np.testing.assert_allclose(k_qa, qdd, rtol=1e-6, atol=1e-6 * np.abs(qdd).max())
        # and the effort along the kernel is (numerically) zero there
        assert abs(passive_effort(demo, c.t_s)[0]) < 1e-10


def _run_case_on(demo, cfg, controllers):
    """run_case of the LPJTS case on the module's planned reference (``planned=``: the same
    deterministic plan, checked by the tests above)."""
    import pkmcross.experiments.cases as cases
    model, ref, res = cases.run_case(cfg, controllers, planned=(demo.mechanism, demo))
    assert ref is demo
    return res


@pytest.fixture(scope="module")
def lpjts_run(kernels, touch):
    """The case's controllers that the tests below compare (its fourth, pd, is not), on the
    path that only touches the circle (issue 6's figures; the press of issue 25 adds its own
    joint error near the contacts, measured in docs/explanation/lpjts.md)."""
    from pkmcross.experiments.cases import ExperimentConfig
    res = _run_case_on(touch, ExperimentConfig(case="lpjts-demo"),
                       ("singular", "singular-eq24", "classic"))
    for n, r in res.items():
        m = r.metrics
        print(f"\n{n}: {m['status']}, crossings {[c['success'] for c in m['crossings']]}, peak err "
              f"{m['peak_error']}, peak tau {m['peak_abs_effort']}, step near "
              f"{m['max_effort_step_near_crossing']:.3g}, drifts {m['max_loop_drift_per_loop']}")
    return res


def test_lpjts_crossing_goal_met_by_the_singular_controller(lpjts_run):
    """Issue 6 goal: both dyad flips, peak tracking error < 0.01 rad, bounded continuous τ."""
    m = lpjts_run["singular"].metrics
    assert m["all_crossings_succeeded"] and m["status"] == "ok"
    assert [c["mode_after"] for c in m["crossings"]] == [-1, 1]
    assert max(m["peak_error"]) < 0.01
    assert max(m["peak_abs_effort"]) < 1.0
    assert m["max_effort_step_near_crossing"] < 0.1
    assert max(m["max_loop_drift_per_loop"]) < 1e-9
    assert m["time_sigma_p_below_1"] > 0.3     # the σ_p zone was really used


def test_lpjts_paper_form_and_classical_baseline(lpjts_run):
    """The paper's eq. (24) form crosses but tracks 100× worse at ε_p = 0.1; the classical
    model (which inverts J_d) blows up at the contact."""
    s, p, c = (lpjts_run[k].metrics for k in ("singular", "singular-eq24", "classic"))
    assert p["all_crossings_succeeded"]
    assert max(p["peak_error"]) > 10 * max(s["peak_error"])
    assert c["status"] in ("plant_failure", "diverged") or max(c["peak_abs_effort"]) > 1e3
    assert not c["all_crossings_succeeded"]


def test_matched_row_scale_removes_the_paper_forms_torque_steps(lpjts_run, touch, kernels):
    """README: rescaling the criterion row of eq. (40) to the norm of J_d (row_scale =
    "matched") removes the torque steps of the paper's eq. (24) form near the contacts,
    1.58 → 0.012 N·m at ε_p = 0.1 (measured here: 1.580 and 0.0122 N·m), not its error."""
    from pkmcross.experiments.cases import ExperimentConfig
    res = _run_case_on(touch, ExperimentConfig(case="lpjts-demo", row_scale="matched"),
                       ("singular-eq24",))
    m = res["singular-eq24"].metrics
    paper = lpjts_run["singular-eq24"].metrics
    print(f"\neq24 torque step near the contacts: paper {paper['max_effort_step_near_crossing']:.4g}"
          f" N·m, matched {m['max_effort_step_near_crossing']:.4g} N·m")
    assert m["all_crossings_succeeded"] and m["status"] == "ok"
    assert paper["max_effort_step_near_crossing"] > 1.0
    assert m["max_effort_step_near_crossing"] < 0.03          # 2.5× the measured 0.0122
    assert max(m["peak_error"]) > 0.02                        # "but not its error"


def test_reproduce_cli_lpjts(tmp_path, kernels):
    import json

    from pkmcross.cli import main
    rc = main(["reproduce", "--case", "lpjts", "--controller", "singular", "--no-observer",
               "--no-gif", "--out", str(tmp_path)])
    assert rc == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["case"] == "lpjts-demo"
    assert m["controllers"]["singular"]["all_crossings_succeeded"]
    # (the dyad's animation is checked by test_cli.test_crossing_animation_holds_every_link)
    for f in ("fig4_path.png", "fig5_singular.png", "comparison.md"):
        assert (tmp_path / f).stat().st_size > 300, f
    assert main(["reproduce", "--case", "type2", "--controller", "singular-eq24",
                 "--out", str(tmp_path / "no")]) == 2


def test_trajectory_cli_lpjts_preset(tmp_path):
    import json

    from pkmcross.cli import main
    assert main(["trajectory", "--preset", "lpjts-demo", "--out", str(tmp_path), "--samples", "121"]) == 0
    data = json.loads((tmp_path / "trajectory.json").read_text())
    assert data["kind"] == "lpjts" and len(data["crossings"]) == 2
    assert [c["assembly_mode_after"] for c in data["crossings"]] == [-1, 1]
    np.testing.assert_allclose(MECH.dyad_tip(MECH.dyad_joints([0.0, 0.13], 1)), [0.0, 0.13], atol=1e-12)


from hypothesis import HealthCheck, assume, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

#: draws of the property test and how many were rejected (checked below)
_DRAWS = {"run": 0, "rejected": 0}


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(phi=st.floats(-np.pi / 2 - 0.3, -np.pi / 2 + 0.3), gap=st.sampled_from([0.0, 1e-12, 1e-6, 1e-3]),
       lam=st.sampled_from([-1, 1]), vel=st.sampled_from([0.0, 0.1, 10.0]),
       w=st.floats(-20, 20), err=st.floats(-0.3, 0.3))
def test_property_torque_finite_near_and_at_lpjts(phi, gap, lam, vel, w, err):
    """τ finite for every controller at exactly stretched dyads (gap 0) and near them, any
    elbow rate, zero and large platform velocities."""
    from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC

    from support import ConstantReference, FixedEstimator
    _DRAWS["run"] += 1
    x = np.asarray(MECH.C) + (MECH.L - gap) * np.array([np.cos(phi), np.sin(phi)])
    ok = bool(MECH.five_bar.in_workspace(x, margin=1e-4))
    _DRAWS["rejected"] += not ok
    assume(ok)
    qa = MECH.igm(x, WM)
    qd = MECH.dyad_joints(x, lam)
    xd = vel * np.array([-np.sin(phi), np.cos(phi)])
    Jd = MECH._Jd(qd)
    qd_dot = np.linalg.lstsq(Jd, xd, rcond=None)[0] + w * kernel_direction(Jd)
    s = MECH.state(x, qa, x_dot=xd, qd=qd, qd_dot=qd_dot)
    ref = ConstantReference(MECH, x, qa)
    ref.state = lambda t: s
    est = FixedEstimator(s)
    for c in (SingularityCTC(MECH, ref, 400, 40, estimator=est, backend="numpy"),
              SingularityCTC(MECH, ref, 400, 40, estimator=est, lpjts_form="eq24",
                             backend="numpy"),
              ClassicalCTC(MECH, ref, 400, 40, estimator=est, backend="numpy"),
              PDFriction(MECH, ref, 5.0, 0.3, backend="numpy")):
        tau = c.step(0.1, qa + err, s.qa_dot + err)
        assert np.all(np.isfinite(tau)), (type(c).__name__, tau)


def test_property_draws_are_rarely_rejected():
    """The property test above really tests its 80 examples: fewer than 10 % of its draws
    fall outside the five-bar's workspace (the φ range is inside it: none is, measured)."""
    if _DRAWS["run"] == 0:                        # run on its own (-k): draw them first
        test_property_torque_finite_near_and_at_lpjts()
    share = _DRAWS["rejected"] / _DRAWS["run"]
    print(f"\nLPJTS property test: {_DRAWS['rejected']} of {_DRAWS['run']} draws rejected")
    assert share < 0.10


@pytest.mark.parametrize("r2, r3", [(-1.6, 0.0), (-1.6, 25.0), (-0.8, -40.0)])
def test_required_phi_ddot_against_a_numerical_contact(r2, r3):
    """Independent check of the derived contact condition: a polar path with r̈, r⃛ at the
    contact and φ̈ from required_phi_ddot gives q̇_dsᵀ τ_d = 0 there (dyad angles from the
    exact closure, derivatives by finite differences); another φ̈ does not."""
    L, l1, l2 = MECH.L, MECH.l31, MECH.l32

    def qd_of(tau, phi2):
        gap_over_tau2 = -(r2 / 2 + r3 * tau / 6)             # L − r = τ²·(this)
        r = L - tau**2 * gap_over_tau2
        phi = -np.pi / 2 + 2.0 * tau + phi2 * tau**2 / 2
        half = tau * np.sqrt(gap_over_tau2 * (L + r) / (4 * l1 * l2))   # signed: the elbow flips
        q32 = 2 * np.arcsin(half)
        q31 = phi - np.arctan2(l2 * np.sin(q32), l1 + l2 * np.cos(q32))
        return np.array([q31, q32])

    h = 1e-3
    M = MECH.dyad_inertia(0.0)
    k = kernel_direction(MECH._Jd(qd_of(0.0, 0.0)))
    need = required_phi_ddot(MECH, r2, r3)
    for phi2, should_vanish in ((need, True), (need + 3.0, False)):
        f = [qd_of(d * h, phi2) for d in (-2, -1, 0, 1, 2)]
        qdd = (-f[4] + 16 * f[3] - 30 * f[2] + 16 * f[1] - f[0]) / (12 * h**2)
        resid = abs(k @ (M @ qdd)) / np.linalg.norm(M @ np.array([3.0, 0.0]))
        assert (resid < 1e-6) == should_vanish, (phi2, resid)


# --------------------------------------------------------------- pressed contacts (issue 25)

def _five_bar_tip(qa, near):
    """The five-bar's platform for actuated joints qa (N, 2), written here from its geometry:
    the point at l12, l22 from the elbows A_i1 + l_i1 u(q_i), on the side of ``near``."""
    fb = MECH.five_bar
    e1 = np.asarray(fb.A11) + fb.l11 * np.stack([np.cos(qa[:, 0]), np.sin(qa[:, 0])], -1)
    e2 = np.asarray(fb.A21) + fb.l21 * np.stack([np.cos(qa[:, 1]), np.sin(qa[:, 1])], -1)
    d = np.linalg.norm(e2 - e1, axis=1)
    a = (fb.l12**2 - fb.l22**2 + d**2) / (2 * d)
    h = np.sqrt(fb.l12**2 - a**2)
    u = (e2 - e1) / d[:, None]
    perp = np.stack([-u[:, 1], u[:, 0]], -1)
    mid = e1 + a[:, None] * u
    cands = [mid + h[:, None] * perp, mid - h[:, None] * perp]
    pick = np.linalg.norm(cands[0] - near, axis=1) <= np.linalg.norm(cands[1] - near, axis=1)
    return np.where(pick[:, None], cands[0], cands[1])


def test_pressed_reference_drives_the_joints_past_the_stretched_circle_by_the_margin(demo, touch):
    """The preset's actuated joints, run through the five-bar's geometry (written above, not
    the model's DGM), put the platform past |x − C| = l31 + l32 by exactly the press at each
    contact (its largest excess, within 1e-9 m, at t_c) and inside the circle away from it,
    while the planned platform only touches the circle. The press is the tracking-error
    bound of press_margin for ±10 % and ω = 30 rad/s (0.86 mm, measured), under press_limit."""
    from pkmcross.reference.contact import press_limit, press_margin
    assert demo.press == press_margin(touch, 0.1, 30.0)
    assert 5e-4 < demo.press < press_limit(touch, 30.0)
    L = MECH.l31 + MECH.l32
    t = np.linspace(0.0, 1.2, 601)
    tab = demo.tabulate(t)
    tip = _five_bar_tip(tab.qa, tab.x)
    np.testing.assert_allclose(_five_bar_tip(touch.tabulate(t[::20]).qa, tab.x[::20]),
                               tab.x[::20], atol=1e-12)       # the geometry written above
    past = np.linalg.norm(tip - np.asarray(MECH.C), axis=1) - L
    planned = np.linalg.norm(tab.x - np.asarray(MECH.C), axis=1) - L
    assert planned.max() < 1e-12
    for c in demo.crossings:
        k = int(np.argmin(np.abs(t - c.t_s)))
        assert t[k] == pytest.approx(c.t_s, abs=1e-12)
        assert abs(past[k] - demo.press) < 1e-9 and abs(planned[k]) < 1e-12
        near = np.abs(t - c.t_s) < 0.3
        assert past[near].max() == pytest.approx(demo.press, abs=1e-9)
    # the press is spent near the contacts only: at rest at the segment ends, both paths agree
    ends = np.isin(t, [0.0, 0.6, 1.2])
    np.testing.assert_allclose(tip[ends], tab.x[ends], atol=1e-12)


def test_press_limit_against_the_energies_of_the_dyad_and_the_five_bar(touch):
    """press_limit's m_max = sqrt(2 L I_e |r̈| / (ω² Λ_rr l31 l32)), its pieces computed here
    from kinetic energies: I_e = 2 T_dyad / q̇32² for the elbow swinging with the tip held
    (link centres' velocities by differences of the dyad's geometry), Λ_rr = 2 T / ṙ² for a
    radial platform velocity (five-bar joint rates by differences of its IGM), r̈ from
    differences of |x(t) − C|. Tolerance 1e-6 relative (differences with h = 1e-6)."""
    from pkmcross.reference.contact import press_limit
    h = 1e-6
    l1, l2, L = MECH.l31, MECH.l32, MECH.L

    def dyad_energy(q, qdot):
        def centres(q):
            k = np.array([np.cos(q[0]), np.sin(q[0])])
            e = l1 * k
            th = q[0] + q[1]
            return l1 / 2 * k, e + l2 / 2 * np.array([np.cos(th), np.sin(th)])
        cp, cm = centres(q + h * qdot), centres(q - h * qdot)
        v1, v2 = (cp[0] - cm[0]) / (2 * h), (cp[1] - cm[1]) / (2 * h)
        return 0.5 * (MECH.m31 * v1 @ v1 + MECH.m32 * v2 @ v2 + MECH.I31 * qdot[0]**2
                      + MECH.I32 * (qdot[0] + qdot[1])**2)

    c = touch.crossings[0]
    s = touch.planned_state(c.t_s)
    Ie = 2 * dyad_energy(s.qd, np.array([-l2 / L, 1.0]))      # the tip held: q̇31 = −(l32/L) q̇32
    n = (s.x - np.asarray(MECH.C)) / np.linalg.norm(s.x - np.asarray(MECH.C))
    qdot = (MECH.igm(s.x + h * n, WM) - MECH.igm(s.x - h * n, WM)) / (2 * h)
    fb = MECH.five_bar
    Lam = fb.zz11 * qdot[0]**2 + fb.zz21 * qdot[1]**2 + fb.m3
    H = 1e-3
    rad = [np.linalg.norm(touch.cartesian(np.array([c.t_s + k * H]))[0][0] - np.asarray(MECH.C))
           for k in (-2, -1, 0, 1, 2)]
    r_dd = (-rad[4] + 16 * rad[3] - 30 * rad[2] + 16 * rad[1] - rad[0]) / (12 * H**2)
    want = np.sqrt(2 * L * Ie * abs(r_dd) / (30.0**2 * Lam * l1 * l2))
    assert press_limit(touch, 30.0) == pytest.approx(want, rel=1e-6)


def test_a_draw_that_failed_on_the_touching_path_crosses_when_pressed(kernels, touch):
    """Trial c004-t0004 of campaigns/lpjts-robustness.toml (±10 % parameter errors, seed 24):
    on the path that only touches the circle the dyad flips at neither contact (measured);
    on the pressed preset it flips at both."""
    from pathlib import Path

    from pkmcross.experiments.campaigns.config import load_config
    from pkmcross.experiments.campaigns.trial import TrialContext, simulate_trial
    cfg, _ = load_config(Path(__file__).parents[1] / "campaigns" / "lpjts-robustness.toml")
    rows = {}
    for label, ref in (("pressed", None), ("touch", touch)):
        ctx = TrialContext(cfg)
        if ref is not None:
            ctx.reference = ref
        rows[label] = simulate_trial(cfg, 4, 4, ctx)[0]
    assert rows["pressed"]["plant_error_fraction.all"] == 0.1
    assert rows["touch"]["crossings_ok_count"] == 0
    assert rows["pressed"]["crossings_ok"] and rows["pressed"]["status"] == "ok"


@pytest.mark.parametrize("kwargs, match", [
    (dict(press=-1e-4), r"press=-0\.0001 m must be a finite margin in \[0, 0\.1\)"),
    (dict(press=float("nan")), "press=nan m must be a finite margin"),
    (dict(press="1 mm"), "press must be a margin in metres .* got str '1 mm'"),
    (dict(press=2e-3), r"press=0\.002 m exceeds 0\.0015\d* m, the largest press"),
    (dict(press=1e-3, press_for_error=0.1), "give press .* or press_for_error .*, not both"),
    (dict(press_for_error=1.0), r"press_for_error must be a finite number in \[0, 1\), got 1\.0"),
    (dict(press=1e-3, loop_omega=0.0), r"loop_omega must be a finite number in \(0, inf\)"),
])
def test_press_refusals(kwargs, match):
    spec = [dict(t0=0.0, tf=0.6, phi0=-np.pi / 2 - 0.25, phi1=-np.pi / 2 + 0.25, depth=0.015)]
    with pytest.raises(TrajectoryError, match=match):
        plan_contact(MECH, spec, **kwargs)
