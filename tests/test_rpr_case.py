"""The 3-RPR through the same controller and plants (issue 10): the degeneracy-free model
against the classical one away from singularities, the plants realising the commanded
acceleration on the singular surface, and the closed-loop crossing on Pinocchio."""

import numpy as np
import pytest

from pkmcross import ThreeRPR
from pkmcross.control import SingularityCTC
from pkmcross.model.idm import joint_space_classical, joint_space_type2, weighted_terms
from pkmcross.plants import KKTPlant
from pkmcross.reference import rpr_crossing

RPR = ThreeRPR.ipc()
LEGS = ThreeRPR.ipc(I_leg=(1e-3, 2e-3, 1.5e-3), m_slider=(0.1, 0.2, 0.15))
WM = RPR.working_mode_default


@pytest.fixture(scope="module")
def regular_poses():
    """60 random (x, qa, ẋ) of the IPC geometry, well away from type 2 singularities. Which
    poses pass depends on the geometry only (the workspace and 1/κ of the weighted A), which
    both mechanisms share (LEGS differs in the legs' inertia): drawn once, for both."""
    rng = np.random.default_rng(1)
    out = []
    while len(out) < 60:
        x = np.array([rng.uniform(-0.2, 0.3), rng.uniform(-0.2, 0.3), rng.uniform(-1.0, 1.4)])
        if not RPR.in_workspace(x, margin=2e-3):
            continue
        qa = RPR.igm(x, WM)
        x_dot = rng.normal(size=3) * [0.2, 0.2, 1.0]
        s = RPR.state(x, qa, x_dot=x_dot)
        kin = weighted_terms(RPR.kinematics(s), RPR.dynamics(s), RPR.x_weights)[0]
        e = np.linalg.svd(kin.A, compute_uv=False)
        if e[-1] / e[0] < 0.25:            # σ = σ_s = 1 needs 1/κ > 2ε with ε = 0.1
            continue
        out.append((x, qa, x_dot))
    return out


@pytest.mark.parametrize("mech", [RPR, LEGS], ids=["massless-legs", "leg-inertia"])
def test_degeneracy_free_model_equals_classical_away_from_singularities(mech, regular_poses):
    """σ = σ_s = 1: eqs. (43)–(45) give eq. (12)'s M and h to 1e-10 (relative), in the
    weighted coordinates the controller uses (τ does not depend on them)."""
    for x, qa, x_dot in regular_poses:
        s = mech.state(x, qa, x_dot=x_dot)
        kin, dyn = weighted_terms(mech.kinematics(s), mech.dynamics(s), mech.x_weights)
        e = np.linalg.svd(kin.A, compute_uv=False)
        assert e[-1] / e[0] >= 0.25                     # as regular for mech (σ = σ_s = 1)
        M18, h18, _ = joint_space_type2(kin, dyn, 3, 1.0, 1.0)
        M12, h12 = joint_space_classical(kin, dyn, 3)
        scale = max(1.0, np.abs(M12).max(), np.abs(h12).max())
        np.testing.assert_allclose(M18, M12, rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(h18, h12, rtol=0, atol=1e-10 * scale)
        # and the weights change nothing in the classical torque
        Mu, hu = joint_space_classical(mech.kinematics(s), mech.dynamics(s), 3)
        np.testing.assert_allclose(Mu, M12, rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("mech", [RPR, LEGS], ids=["massless-legs", "leg-inertia"])
def test_plants_realise_the_commanded_acceleration_on_the_singular_surface(mech):
    """At the reference's crossing poses (exactly type 2: the leg lines concurrent), with
    the reference's velocity and its criterion-respecting acceleration (Table 1, designed
    exactly), the degeneracy-free torque (σ = σ_s = 0) makes the KKT plant and the
    independent Pinocchio plant produce the commanded q̈a and ẍ."""
    pytest.importorskip("pinocchio")
    from pkmcross.plants import PinocchioThreeRPR
    ref = rpr_crossing(mech)
    ctrl = SingularityCTC(mech, ref, 900, 60, eps=0.05, eps_s=0.05, backend="numpy")
    for c in ref.crossings:
        tab = ref.tabulate(np.array([c.t_s]))
        s, qdd = tab.sample(0)
        M, h, d = ctrl.model_terms(s)
        assert d.sigma == 0.0 and d.sigma_s == 0.0 and d.inv_kappa_A < 1e-9
        tau = M @ qdd + h
        for plant in (KKTPlant(mech, coulomb_velocity=0.0), PinocchioThreeRPR(mech, coulomb_velocity=0.0)):
            z = plant.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, s.qd, s.qd_dot)
            got_qa, got_x = plant.joint_acceleration(z, tau)
            scale = max(1.0, np.abs(qdd).max())
            np.testing.assert_allclose(got_qa, qdd, rtol=0, atol=1e-6 * scale)
            np.testing.assert_allclose(got_x, tab.x_ddot[0], rtol=0,
                                       atol=1e-6 * max(1.0, np.abs(tab.x_ddot[0]).max()))
        # 1 % of |τ| added along the direction M reaches least changes nothing (at the
        # singularity it is an internal force, the overconstraint of eq. 19); along any
        # other direction it is not realised: the check can fail
        kkt = KKTPlant(mech, coulomb_velocity=0.0)
        z = kkt.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, s.qd, s.qd_dot)
        U = np.linalg.svd(M)[0]
        dt = 0.01 * np.abs(tau).max()
        same, _ = kkt.joint_acceleration(z, tau + dt * U[:, -1])
        other, _ = kkt.joint_acceleration(z, tau + dt * U[:, 0])
        np.testing.assert_allclose(same, qdd, rtol=0, atol=1e-6 * max(1.0, np.abs(qdd).max()))
        assert np.abs(other - qdd).max() > 1e-3 * max(1.0, np.abs(qdd).max())


# The plants here integrate at 5 kHz (5 RK4 steps per 1 kHz control period) rather than the
# default 10 kHz: the Pinocchio plant is a Python loop, and its 64,000 derivative calls at
# 10 kHz were most of this file's time. The closed loop is the same to the figures checked
# (peak forces 15.011, 7.009, 15.423 N and peak leg error 1.971 mm at both rates); the loop
# drift is 1.6e-11 m (1e-12 at 10 kHz, bound 1e-9) and the KKT plant follows Pinocchio to
# 5e-13 m in qa, 3e-9 N in f (bounds 1e-9, 1e-6).
PLANT_DT = 2e-4


@pytest.fixture(scope="module")
def pinocchio_runs(kernels):
    pytest.importorskip("pinocchio")
    from pkmcross.experiments.cases import ExperimentConfig, run_case
    _, _, res = run_case(ExperimentConfig(case="rpr-crossing", plant="pinocchio",
                                          plant_dt=PLANT_DT), ("singular", "classic"))
    for name, r in res.items():
        m = r.metrics
        print(f"\n3-RPR on Pinocchio, {name}: {m['status']}, crossings "
              f"{[c['success'] for c in m['crossings']]}, peak |f| {m['peak_abs_effort']} N, "
              f"peak leg error {np.max(m['peak_error']) * 1e3:.3f} mm, final "
              f"{m['final_position_error'] * 1e3:.3f} mm")
    return res


def test_singular_controller_crosses_into_the_planned_assembly_modes(pinocchio_runs):
    m = pinocchio_runs["singular"].metrics
    assert m["status"] == "ok" and m["all_crossings_succeeded"]
    assert [c["mode_after"] for c in m["crossings"]] == [1, -1]
    assert all(c["branch_after_ok"] for c in m["crossings"])
    assert max(m["peak_abs_effort"]) < 20.0                 # measured 15.4 N
    assert max(m["peak_error"]) < 3e-3                      # leg lengths, m (1.97 mm)
    assert m["max_loop_drift"] < 1e-9


def test_classical_controller_needs_ten_times_the_force(pinocchio_runs):
    s = pinocchio_runs["singular"].metrics
    c = pinocchio_runs["classic"].metrics
    assert max(c["peak_abs_effort"]) >= 10 * max(s["peak_abs_effort"])
    assert not c["all_crossings_succeeded"]


def test_same_run_on_the_kkt_plant(kernels, pinocchio_runs):
    """The compiled generic KKT plant gives the Pinocchio run's record to 1e-9."""
    from pkmcross.experiments.cases import ExperimentConfig, run_case
    _, _, res = run_case(ExperimentConfig(case="rpr-crossing", plant_dt=PLANT_DT), ("singular",))
    a, b = res["singular"], pinocchio_runs["singular"]
    assert a.config["loop"] == "compiled"
    np.testing.assert_allclose(a.qa, b.qa, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-6)


def test_final_errors_in_their_own_units(pinocchio_runs):
    """final_position_error is the platform point's distance only (no m + rad norm); each
    coordinate's final error is reported in its own unit."""
    r = pinocchio_runs["singular"]
    k = r.n_valid - 1
    m = r.metrics
    e = r.x[k] - r.x_des[k]
    assert m["final_position_error"] == pytest.approx(np.hypot(e[0], e[1]), rel=1e-12)
    assert m["final_error_per_coordinate"]["phi"] == pytest.approx(abs(e[2]), rel=1e-12)


def test_trials_use_a_linear_scale(kernels):
    """Prismatic legs are read by a 1 µm linear encoder in trials, not by a 17-bit rotary
    one read as metres (a 48 µm step, which tripled the peak forces)."""
    from pkmcross.experiments.cases import ExperimentConfig, run_trials
    tr = run_trials(ExperimentConfig(case="rpr-crossing", seed=3, plant_dt=PLANT_DT), 2,
                    workers=1)            # peaks as at 10 kHz to 1e-3 N
    s = tr["distributions"]["sensor"]
    assert s["resolution"] == 1e-6 and s["counts_per_rev"] is None
    assert tr["successes"] == 2
    assert max(d["max"] for d in tr["spread"]["peak_abs_effort"]) < 25.0  # 11–20 N measured


def test_the_encoder_only_estimator_keeps_the_branch_through_both_crossings(kernels):
    """Issue 25, item 4. Replayed on the plant's encoders of a run with the desired
    estimator, the DGM estimate (numpy, the oracle) stays on the robot's branch through both
    type 2 crossings of rpr-crossing: the branch is chosen by the line through the last two
    estimates (x + ẋΔt, ẋ from the extended eq. 1, kept the old branch for 0.1 s after each
    crossing, 0.17 weighted from the robot). In closed loop the controller with that
    estimator crosses both (before: the plant failed after the second at 6.8e6 N)."""
    from pkmcross.control.estimators import DGMEstimator
    from pkmcross.experiments.cases import ExperimentConfig, run_case
    m, ref, res = run_case(ExperimentConfig(case="rpr-crossing"), ["singular"])
    r = res["singular"]
    est = DGMEstimator(m, eps=0.05)
    worst = 0.0
    for j in range(r.n_valid):
        s = est.estimate(r.t[j], r.qa[j], r.qa_dot[j], ref.state(r.t[j]))
        worst = max(worst, float(np.linalg.norm((s.x - r.x[j]) * m.x_weights)))
        assert m.assembly_mode(s.x, s.qa) == r.assembly_mode[j] or abs(r.sigma[j]) < 1
    assert worst < 1e-6
    _, _, res = run_case(ExperimentConfig(case="rpr-crossing", estimator="dgm"), ["singular"])
    d = res["singular"]
    assert d.status == "ok" and [c["success"] for c in d.metrics["crossings"]] == [True, True]
    assert np.abs(d.tau_cmd[:d.n_valid]).max() < 50.0
