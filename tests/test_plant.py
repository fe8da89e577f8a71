"""The independent plants (issue 5): Pinocchio closed chain vs the KKT system in (qa, x)."""

import numpy as np
import pytest

from pkmcross import FiveBar
from pkmcross.plants import KKTFiveBar, PinocchioFiveBar

from support import random_regular_configs

ROBOT = FiveBar.ls2n()
WM = ROBOT.working_mode_default
# Both solve the same constrained dynamics; Pinocchio's proximal solve with mu = 1e-9 and
# 3 iterations is exact to rounding: relative 1e-10 bounds accelerations of order 1e2.
FD_RTOL, FD_ATOL = 1e-10, 1e-10


def _states(rng, n):
    out = []
    for x, qa, _ in random_regular_configs(ROBOT, rng, n, margin=0.02):
        s = ROBOT.state(x, qa, x_dot=rng.normal(size=2) * 0.4)
        out.append(s)
    # exact type 2 configurations on the locus, with velocities consistent with eq. (1)
    locus = np.concatenate(ROBOT.type2_locus(WM, n=200))
    for x in locus[rng.choice(len(locus), size=n // 2, replace=False)]:
        if not ROBOT.in_workspace(x, margin=1e-4):
            continue
        qa = ROBOT.igm(x, WM)
        if ROBOT.type1_margin(x, qa) < 0.05:
            continue
        out.append(ROBOT.state(x, qa, x_dot=rng.normal(size=2) * 0.4))
    return out


def test_forward_dynamics_agree_including_exact_type2():
    rng = np.random.default_rng(2026)
    P, K = PinocchioFiveBar(ROBOT, coulomb_velocity=0.0), KKTFiveBar(ROBOT, coulomb_velocity=0.0)
    n_sing = 0
    for s in _states(rng, 60):
        zp = P.initial_state(s.x, s.qa, s.x_dot, s.qa_dot)
        zk = K.initial_state(s.x, s.qa, s.x_dot, s.qa_dot)
        np.testing.assert_allclose(P.joints(zp)[1], s.qa_dot, atol=1e-12)
        np.testing.assert_allclose(P.platform(zp)[1], s.x_dot, atol=1e-12)
        n_sing += abs(P.type2_indicator(zp)) < 1e-8
        tau = rng.normal(size=2)
        (qp, xp), (qk, xk) = P.joint_acceleration(zp, tau), K.joint_acceleration(zk, tau)
        np.testing.assert_allclose(qp, qk, rtol=FD_RTOL, atol=FD_ATOL * max(1, np.abs(qk).max()))
        np.testing.assert_allclose(xp, xk, rtol=FD_RTOL, atol=FD_ATOL * max(1, np.abs(xk).max()))
    assert n_sing >= 10  # the exact singular states were really tested


def test_trajectories_agree_under_the_same_torque():
    """Open-loop: the same ZOH torque sequence through the crossing region; both plants
    integrated with RK4 at 1e-4 s agree to 1e-10 rad / 1e-10 m over 0.5 s (same equations,
    so only rounding separates them)."""
    from pkmcross.reference import paper_table2
    ref = paper_table2(ROBOT)
    t = np.arange(0, 0.5, 1e-3)
    _, _, qdd = ref.joint(t)
    tau = qdd * np.array([ROBOT.zz11, ROBOT.zz21]) + 0.3 * np.sin(20 * t)[:, None]
    P, K = PinocchioFiveBar(ROBOT), KKTFiveBar(ROBOT)
    x0, q0 = ref.cartesian(0.0)[0], ref.joint(0.0)[0]
    zp, zk = P.initial_state(x0, q0), K.initial_state(x0, q0)
    worst_q, worst_x, worst_drift = 0.0, 0.0, 0.0
    for tk in tau:
        zp, zk = P.step(zp, tk, 1e-3), K.step(zk, tk, 1e-3)
        worst_q = max(worst_q, np.abs(P.joints(zp)[0] - K.joints(zk)[0]).max())
        worst_x = max(worst_x, np.abs(P.platform(zp)[0] - K.platform(zk)[0]).max())
        worst_drift = max(worst_drift, P.loop_drift(zp))
    print(f"\nopen-loop 0.5 s: max |Δqa| {worst_q:.2e} rad, max |Δx| {worst_x:.2e} m, "
          f"Pinocchio loop drift {worst_drift:.2e} m")
    assert worst_q < 1e-10 and worst_x < 1e-10
    assert worst_drift < 1e-9


def test_energy_conserved_without_torque_and_friction():
    """No torque, no friction, no gravity: kinetic energy is constant (RK4 error only)."""
    frictionless = ROBOT.replace(fs=(0.0, 0.0), foff=(0.0, 0.0), m12=0.02, m22=0.02,
                                 c12=0.045, c22=0.045, I12=1.35e-5, I22=1.35e-5)
    P = PinocchioFiveBar(frictionless)
    x = np.array([0.0, 0.12])
    qa = frictionless.igm(x, WM)
    s = frictionless.state(x, qa, x_dot=[0.3, -0.2])
    z = P.initial_state(s.x, s.qa, s.x_dot, s.qa_dot)
    import pinocchio as pin

    def energy(z):
        return 0.5 * z[4:] @ pin.crba(P.model, P.data, z[:4]) @ z[4:]

    e0 = energy(z)
    for _ in range(200):
        z = P.step(z, np.zeros(2), 1e-3)
    assert abs(energy(z) - e0) / e0 < 1e-6


def test_rk4_convergence_order():
    """RK4: halving the step divides the error by ~16 (slope of log error vs log step ≈ 4)."""
    P = PinocchioFiveBar(ROBOT.replace(fs=(0.0, 0.0), foff=(0.0, 0.0)))
    x = np.array([0.0, 0.12])
    qa = ROBOT.igm(x, WM)
    s = ROBOT.state(x, qa, x_dot=[0.4, -0.3])
    z0 = P.initial_state(s.x, s.qa, s.x_dot, s.qa_dot)
    tau = np.array([0.2, -0.1])

    def run(dt):
        P.dt = dt
        return P.step(z0, tau, 0.04)

    ref = run(1e-5)
    errs = [np.abs(run(dt) - ref).max() for dt in (4e-3, 2e-3, 1e-3)]
    slopes = np.diff(np.log(errs)) / np.diff(np.log([4e-3, 2e-3, 1e-3]))
    print(f"\nRK4 errors {errs}, slopes {slopes}")
    assert np.all((slopes > 3.5) & (slopes < 4.5))


def test_kkt_plant_refuses_massive_distal_links():
    with pytest.raises(ValueError, match="massless distal links"):
        KKTFiveBar(ROBOT.replace(m12=0.02))


def test_kkt_plant_chooses_the_model_that_holds_and_a_plan_on_distal_masses_verifies(kernels):
    """kkt_plant: KKTFiveBar only where its model holds (massless distal links); a five-bar
    with distal masses gets the generic KKT plant, whose forward dynamics equal Pinocchio's
    closed chain for that robot. The plan command's closed-loop check on such a robot used
    to build KKTFiveBar for any FiveBar and raise (issue 21)."""
    from pkmcross.cli.plan import closed_loop_verifier
    from pkmcross.plants import KKTPlant, kkt_plant
    from pkmcross.reference import paper_table2
    heavy = ROBOT.replace(m12=0.02, m22=0.03, c12=0.045, c22=0.04, I12=2e-5, I22=3e-5)
    assert type(kkt_plant(ROBOT)) is KKTFiveBar
    plant = kkt_plant(heavy)
    assert type(plant) is KKTPlant
    pin = PinocchioFiveBar(heavy)
    rng = np.random.default_rng(4)
    for x, qa, _ in random_regular_configs(heavy, rng, 5, margin=0.02):
        s = heavy.state(x, qa, x_dot=rng.normal(size=2) * 0.4)
        tau = rng.normal(size=2) * 0.5
        z = plant.initial_state(s.x, s.qa, x_dot=s.x_dot, qa_dot=s.qa_dot)
        qdd_kkt = plant.joint_acceleration(z, tau)[0]
        zp = pin.initial_state(s.x, s.qa, x_dot=s.x_dot, qa_dot=s.qa_dot)
        qdd_pin = pin.joint_acceleration(zp, tau)[0]
        np.testing.assert_allclose(qdd_kkt, qdd_pin, rtol=FD_RTOL, atol=FD_ATOL)
    with pytest.raises(ValueError, match="both x_dot and qa_dot"):
        pin.initial_state(s.x, s.qa, x_dot=s.x_dot)
    ok, peak, detail = closed_loop_verifier(heavy)(paper_table2(heavy))
    assert ok, detail
    assert 0 < peak < 5.0, peak
