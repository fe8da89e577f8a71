"""The Pinocchio 3-RPR plant against an independent KKT solve written here, through exact
type 2 singularities, with and without leg inertia; loop drift and energy over RK4 runs.

The reference is a KKT system in q = (ρ, θ, x) (9,): M = blockdiag over (ρ, θ, x) of the
kinetic energy

    T = Σ_i [½ I_leg,i θ̇_i² + ½ m_slider,i (ρ̇_i² + ρ_i² θ̇_i²)] + ½ m |v_G|² + ½ Izz φ̇²,
    v_G = v + φ̇ E R(φ) c,  E = rotation by +90°,

with its velocity terms h, and the six loop closures g_i = p_i(x) − A_i − ρ_i u(θ_i) = 0
(two per leg) giving C = ∂g/∂q and γ = Ċ q̇:

    [ M  Cᵀ ] [ q̈ ]   [ Q − h ]
    [ C  0  ] [ λ ] = [ −γ    ].

It is regular at a type 2 singularity (C keeps full row rank: its (ρ_i, θ_i) blocks
[−u, −ρ u⊥] are invertible) and with massless legs (M is positive definite on ker C,
which ẋ parametrises).
"""

import numpy as np
import pytest
from scipy.optimize import brentq

from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.plants import KKTPlant

pin = pytest.importorskip("pinocchio")
from pkmcross.plants.pinocchio_three_rpr import PinocchioThreeRPR

ROBOTS = {"massless_legs": ThreeRPR.ipc(),
          "massive_legs": ThreeRPR.ipc(I_leg=(2e-3, 3e-3, 1e-3), m_slider=(0.2, 0.3, 0.1),
                                       c=(0.09, 0.06), Izz=3e-3)}
# Both solve the same constrained dynamics; Pinocchio's proximal solve (mu = 1e-9, three
# iterations) is exact to rounding on these well-conditioned systems: relative 1e-10 of
# accelerations of order 1–100.
KKT_RTOL, KKT_ATOL = 1e-10, 1e-10


def geom(robot):
    return (np.array([robot.A1, robot.A2, robot.A3], float),
            np.array([(0.0, 0.0), robot.b2, robot.b3], float))


def u(t):
    return np.array([np.cos(t), np.sin(t)])


def up(t):
    return np.array([-np.sin(t), np.cos(t)])


def arms(robot, phi):
    """R(φ) b_i, (3, 2)."""
    _, b = geom(robot)
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([c * b[:, 0] - s * b[:, 1], s * b[:, 0] + c * b[:, 1]])


def legs(robot, x):
    A, _ = geom(robot)
    return x[:2] + arms(robot, x[2]) - A


def lines_det(robot, x):
    """det of the homogeneous coordinates of the three leg lines (0 ⇔ concurrent or
    parallel), a polynomial in the pose: no poles, fit for root finding."""
    A, _ = geom(robot)
    p = x[:2] + arms(robot, x[2])
    return np.linalg.det(np.array([np.cross([*A[i], 1.0], [*p[i], 1.0]) for i in range(3)]))


def joint_rates(robot, x, x_dot):
    """(ρ̇, θ̇) from ṗ_i = ρ̇_i u(θ_i) + ρ_i θ̇_i u⊥(θ_i) (the closures' velocity)."""
    e = legs(robot, x)
    rho, th = np.linalg.norm(e, axis=1), np.arctan2(e[:, 1], e[:, 0])
    r = arms(robot, x[2])
    out = [np.linalg.solve(np.column_stack([u(th[i]), rho[i] * up(th[i])]),
                           x_dot[:2] + x_dot[2] * np.array([-r[i, 1], r[i, 0]]))
           for i in range(3)]
    return rho, th, np.array([o[0] for o in out]), np.array([o[1] for o in out])


def kkt_forward(robot, x, x_dot, tau):
    """(ρ̈, θ̈, ẍ) of the KKT system in the module docstring, exact-sign Coulomb friction."""
    _, b = geom(robot)
    rho, th, rd, thd = joint_rates(robot, x, x_dot)
    c = b.mean(axis=0) if robot.c is None else np.asarray(robot.c, float)
    izz = robot.Izz if robot.Izz is not None else robot.m * sum(
        np.sum((b[i] - b[j]) ** 2) for i, j in ((0, 1), (1, 2), (2, 0))) / 36
    ms, Il, m = np.asarray(robot.m_slider), np.asarray(robot.I_leg), robot.m
    phi, w = x[2], x_dot[2]
    rc = np.array([np.cos(phi) * c[0] - np.sin(phi) * c[1], np.sin(phi) * c[0] + np.cos(phi) * c[1]])
    Erc = np.array([-rc[1], rc[0]])
    M = np.zeros((9, 9))
    M[:3, :3] = np.diag(ms)
    M[3:6, 3:6] = np.diag(Il + ms * rho**2)
    M[6:8, 6:8] = m * np.eye(2)
    M[6:8, 8] = M[8, 6:8] = m * Erc
    M[8, 8] = izz + m * c @ c
    h = np.concatenate([-ms * rho * thd**2, 2 * ms * rho * rd * thd, -m * w**2 * rc, [0.0]])
    Q = np.zeros(9)
    Q[:3] = np.asarray(tau) - np.asarray(robot.fs) * np.sign(rd) - np.asarray(robot.fv) * rd
    C = np.zeros((6, 9))
    gamma = np.zeros(6)
    r = arms(robot, phi)
    for i in range(3):
        rows = slice(2 * i, 2 * i + 2)
        C[rows, i] = -u(th[i])
        C[rows, 3 + i] = -rho[i] * up(th[i])
        C[rows, 6:8] = np.eye(2)
        C[rows, 8] = [-r[i, 1], r[i, 0]]
        gamma[rows] = (-w**2 * r[i] - 2 * rd[i] * thd[i] * up(th[i])
                       + rho[i] * thd[i] ** 2 * u(th[i]))
    K = np.block([[M, C.T], [C, np.zeros((6, 6))]])
    sol = np.linalg.solve(K, np.concatenate([Q - h, -gamma]))
    return sol[:3], sol[3:6], sol[6:9]


def random_poses(robot, rng, n, margin=0.01):
    A, _ = geom(robot)
    out = []
    while len(out) < n:
        x = np.array([*rng.uniform(A[0] - robot.rho_max, A[0] + robot.rho_max),
                      rng.uniform(-np.pi, np.pi)])
        rho = np.linalg.norm(legs(robot, x), axis=1)
        if np.all((rho >= robot.rho_min + margin) & (rho <= robot.rho_max - margin)):
            out.append(x)
    return out


def type2_poses(robot, rng, n):
    """Exact type 2 poses: roots of :func:`lines_det` along random segments, in the strokes."""
    out = []
    while len(out) < n:
        x = random_poses(robot, rng, 1, margin=0.02)[0]
        d = rng.normal(size=3) * [0.03, 0.03, 0.6]
        f = lambda t: lines_det(robot, x + t * d)  # noqa: E731
        ts = np.linspace(-1, 1, 21)
        fs = np.array([f(t) for t in ts])
        for i in np.flatnonzero(np.sign(fs[:-1]) != np.sign(fs[1:])):
            xs = x + brentq(f, ts[i], ts[i + 1], xtol=1e-16) * d
            rho = np.linalg.norm(legs(robot, xs), axis=1)
            if np.all((rho >= robot.rho_min) & (rho <= robot.rho_max)):
                out.append(xs)
    return out[:n]


@pytest.mark.parametrize("name", list(ROBOTS))
def test_forward_dynamics_agree_with_kkt_including_exact_type2(name):
    robot = ROBOTS[name]
    P = PinocchioThreeRPR(robot, coulomb_velocity=0.0)
    rng = np.random.default_rng(2027)
    poses = random_poses(robot, rng, 25) + type2_poses(robot, rng, 15)
    n_sing, worst = 0, 0.0
    for x in poses:
        x_dot = np.array([*rng.normal(size=2) * 0.3, rng.normal() * 2])
        rho, th, rd, thd = joint_rates(robot, x, x_dot)
        z = P.initial_state(x, rho, x_dot=x_dot)
        np.testing.assert_allclose(P.joints(z)[0], rho, rtol=0, atol=1e-15)
        np.testing.assert_allclose(P.joints(z)[1], rd, rtol=0, atol=1e-12)
        np.testing.assert_allclose(P.passive_joints(z)[1], thd, rtol=0, atol=1e-12)
        if abs(P.type2_indicator(z)) < 1e-12:
            n_sing += 1
        tau = rng.normal(size=3) * 2
        got = P.accelerations(z, tau)
        want = kkt_forward(robot, x, x_dot, tau)
        for g, wv, label in zip(got, want, ("rho_ddot", "theta_ddot", "x_ddot")):
            scale = max(1.0, np.abs(wv).max())
            np.testing.assert_allclose(g, wv, rtol=KKT_RTOL, atol=KKT_ATOL * scale, err_msg=label)
            worst = max(worst, np.abs(g - wv).max() / scale)
        rdd, xdd = P.joint_acceleration(z, tau)
        np.testing.assert_allclose(rdd, got[0], rtol=0, atol=0)
        np.testing.assert_allclose(xdd, got[2], rtol=0, atol=0)
    print(f"\n{name}: worst |Pinocchio − KKT| / max(1, |a|) = {worst:.2e} over {len(poses)} "
          f"states, {n_sing} exactly type 2")
    assert n_sing >= 15


@pytest.mark.parametrize("name", list(ROBOTS))
def test_controller_model_kkt_plant_agrees_with_pinocchio(name):
    """The generic KKTPlant built on ThreeRPR's own kinematics and dynamics (what the
    controller uses) against the independent Pinocchio plant, regularised Coulomb
    friction (v_c = 0.01 m/s) in both, at random and exact type 2 states."""
    robot = ROBOTS[name]
    P, K = PinocchioThreeRPR(robot), KKTPlant(robot, coulomb_velocity=0.01)
    rng = np.random.default_rng(31)
    for x in random_poses(robot, rng, 10) + type2_poses(robot, rng, 6):
        x_dot = np.array([*rng.normal(size=2) * 0.05, rng.normal() * 0.5])
        qa = robot.igm(x, robot.working_mode_default)
        zp, zk = P.initial_state(x, qa, x_dot=x_dot), K.initial_state(x, qa, x_dot=x_dot)
        tau = rng.normal(size=3)
        got, want = P.accelerations(zp, tau), K.accelerations(zk, tau)
        for g, wv in zip(got, want):
            np.testing.assert_allclose(g, wv, rtol=KKT_RTOL,
                                       atol=KKT_ATOL * max(1.0, np.abs(wv).max()))
        np.testing.assert_allclose(P.type2_indicator(zp), K.type2_indicator(zk),
                                   rtol=1e-12, atol=1e-14)


def test_initial_state_readouts_and_indicator():
    robot = ROBOTS["massive_legs"]
    P = PinocchioThreeRPR(robot)
    rng = np.random.default_rng(3)
    for x in random_poses(robot, rng, 10):
        qa = robot.igm(x, robot.working_mode_default)
        s = robot.state(x, qa, x_dot=rng.normal(size=3) * 0.2)
        qd = s.qd + 2 * np.pi * np.array([1, -1, 0])      # unwrapped branch is kept
        z = P.initial_state(x, qa, x_dot=s.x_dot, qa_dot=s.qa_dot, qd=qd, qd_dot=s.qd_dot)
        xp, xdp = P.platform(z)
        np.testing.assert_allclose(xp, x, rtol=0, atol=1e-15)
        np.testing.assert_allclose(xdp, s.x_dot, rtol=0, atol=1e-14)
        np.testing.assert_allclose(P.passive_joints(z)[0], qd, rtol=0, atol=1e-14)
        assert max(P.loop_drifts(z)) < 1e-15 and len(P.loop_drifts(z)) == 2
        np.testing.assert_allclose(P.type2_indicator(z), robot.type2_indicator(x, qa),
                                   rtol=1e-12, atol=1e-15)
        # only q̇a given: ẋ from the plant's own A
        z2 = P.initial_state(x, qa, qa_dot=s.qa_dot)
        np.testing.assert_allclose(P.platform(z2)[1], s.x_dot, rtol=0, atol=1e-10)
    d = P.describe()
    assert d["plant"] == "PinocchioThreeRPR" and d["m_slider"] == [0.2, 0.3, 0.1]
    assert d["Izz"] == 3e-3 and d["c"] == [0.09, 0.06]
    assert (P.n_dof, P.n_d) == (3, 3)


def test_loop_drift_over_open_loop_rk4_run():
    """0.3 s of RK4 at dt = 1e-4 s under a varying torque, no stabilisation: the loop
    closures drift by less than 1e-9 m."""
    robot = ROBOTS["massive_legs"]
    P = PinocchioThreeRPR(robot)
    x = np.array([0.05, 0.10, 0.3])
    z = P.initial_state(x, robot.igm(x, robot.working_mode_default), x_dot=[0.1, -0.1, 0.5])
    worst = 0.0
    for k in range(300):
        tau = np.array([0.8 * np.sin(20 * k * 1e-3), -0.5, 0.6 * np.cos(15 * k * 1e-3)])
        z = P.step(z, tau, 1e-3)
        worst = max(worst, P.loop_drift(z))
    assert np.all(np.isfinite(z))
    print(f"\nloop drift over 0.3 s: {worst:.2e} m")
    assert worst < 1e-9


def test_kinetic_energy_conserved_without_friction_and_torque():
    """No torque, no friction, no gravity: T is constant up to RK4 error over 0.2 s; at the
    start the tree's ½ vᵀ M(q) v equals the kinetic energy written here (the anchor masses
    do not move)."""
    robot = ROBOTS["massive_legs"].replace(fs=(0.0, 0.0, 0.0), fv=(0.0, 0.0, 0.0))
    P = PinocchioThreeRPR(robot)
    x, x_dot = np.array([0.05, 0.10, 0.3]), np.array([0.3, -0.2, 2.0])
    z = P.initial_state(x, robot.igm(x, robot.working_mode_default), x_dot=x_dot)
    nq = P.model.nq

    def energy(z):
        return 0.5 * z[nq:] @ pin.crba(P.model, P.data, z[:nq]) @ z[nq:]

    rho, th, rd, thd = joint_rates(robot, x, x_dot)
    c, ph = np.asarray(robot.c), x[2]
    rc = np.array([np.cos(ph) * c[0] - np.sin(ph) * c[1], np.sin(ph) * c[0] + np.cos(ph) * c[1]])
    vG = x_dot[:2] + x_dot[2] * np.array([-rc[1], rc[0]])
    T = (0.5 * robot.m * vG @ vG + 0.5 * robot.Izz * x_dot[2] ** 2
         + np.sum(0.5 * np.asarray(robot.I_leg) * thd**2
                  + 0.5 * np.asarray(robot.m_slider) * (rd**2 + rho**2 * thd**2)))
    e0 = energy(z)
    np.testing.assert_allclose(e0, T, rtol=1e-13, atol=0)
    for _ in range(200):
        z = P.step(z, np.zeros(3), 1e-3)
    assert abs(energy(z) - e0) / e0 < 1e-6


def test_bad_arguments_raise():
    robot = ROBOTS["massless_legs"]
    with pytest.raises(TypeError, match="params must be a ThreeRPR"):
        PinocchioThreeRPR({"A1": (0, 0)})
    with pytest.raises(ValueError, match="dt must be > 0"):
        PinocchioThreeRPR(robot, dt=0.0)
    with pytest.raises(ValueError, match="coulomb_velocity must be >= 0"):
        PinocchioThreeRPR(robot, coulomb_velocity=-1.0)
    with pytest.raises(ValueError, match="anchor_mass must be > 0"):
        PinocchioThreeRPR(robot, anchor_mass=0.0)
    with pytest.raises(ValueError, match="iterations must be an integer"):
        PinocchioThreeRPR(robot, iterations=0)
    with pytest.raises(ValueError, match="mu must be > 0"):
        PinocchioThreeRPR(robot, mu=np.nan)
    P = PinocchioThreeRPR(robot)
    x = np.array([0.05, 0.10, 0.3])
    qa = robot.igm(x, robot.working_mode_default)
    with pytest.raises(ValueError, match="x must be finite"):
        P.initial_state([np.nan, 0.1, 0.3], qa)
    with pytest.raises(ValueError, match="does not close the loops"):
        P.initial_state(x, qa + [0.0, 1e-3, 0.0])
    with pytest.raises(ValueError, match="qd=.* are not the leg angles"):
        P.initial_state(x, qa, qd=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="qa_dot=.* is inconsistent"):
        P.initial_state(x, qa, x_dot=[0.1, 0.0, 0.0], qa_dot=[1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="qd_dot given without"):
        P.initial_state(x, qa, qd_dot=[0.0, 0.0, 0.0])
    xs = type2_poses(robot, np.random.default_rng(1), 1)[0]
    with pytest.raises(ValueError, match="qa_dot alone does not determine x_dot"):
        P.initial_state(xs, np.linalg.norm(legs(robot, xs), axis=1), qa_dot=[0.1, 0.0, 0.0])
    z = P.initial_state(x, qa)
    with pytest.raises(ValueError, match=r"tau must have shape \(3,\)"):
        P.derivative(z, [1.0, 2.0])
    with pytest.raises(ValueError, match=r"z must have shape \(14,\)"):
        P.joints(z[:-1])
