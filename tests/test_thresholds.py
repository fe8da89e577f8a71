"""The formal threshold rule (issue 13, docs/thresholds.md): its predictions against
independent computations, its limits and monotonicity, its refusals, and ``tune-eps``.

Independent computations: the controller itself (SingularityCTC, numpy path) for the torque
the bilinear tables predict; the geometry-based KKT five-bar plant and the Pinocchio 3-RPR
plant for the acceleration a torque really produces; closed-loop simulations for the torque
excess bound and the nominal error.
"""

import argparse
import functools
import json
import re

import numpy as np
import pytest

from pkmcross import FiveBar, FiveBarDyad, InputError, InputTypeError, PkmcrossError, ThreeRPR
from pkmcross.cli import tune_eps
from pkmcross.control import SingularityCTC, ThresholdWarning
from pkmcross.control.thresholds import (choose_thresholds, error_kernels, exact_torque,
                                         forward_dynamics, predict_thresholds, threshold_tables)
from pkmcross.plants import KKTFiveBar, PinocchioThreeRPR
from pkmcross.reference import lpjts_demo, paper_table2, rpr_crossing
from pkmcross.simulation import SensorModel, simulate

ROBOT = FiveBar.ls2n()
RATE = 250.0                 # a coarse grid keeps the tables cheap (351 samples)
SENSOR = SensorModel(counts_per_rev=2**17, noise_std=2e-5, velocity="difference")
FEW = ("zz11", "m3", "fs21")      # the parameters whose errors the rule's tests propagate


@functools.cache
def _ref():
    """The paper's Table 2 round trip, built once on first use (not at import: ~0.2 s in
    every xdist worker at collection, whichever tests it runs)."""
    return paper_table2(ROBOT)


@pytest.fixture(scope="module")
def tables():
    return threshold_tables(ROBOT, _ref(), rate_hz=RATE)


BOUNDS = dict(tracking_error=None, velocity_error=None, model_error=0.0, parameters=None,
              torque_budget=None, rate_hz=RATE, sensor=None, kp=900.0, kd=60.0, safety=1.0,
              samples_per_blend=4, lpjts_form="eq20", row_scale="paper")


def _predict_on(tb, eps, eps_s, **bounds):
    """predict_thresholds on the shared tables (not tabulated again)."""
    return predict_thresholds(ROBOT, _ref(), eps, eps_s, 0.1, 0.1, tables=tb,
                              **{**BOUNDS, **bounds})


def test_tables_made_for_another_prediction_are_refused(tables):
    """Shared tables are used only where they were made for the prediction: another rate,
    reference, mechanism, LPJTS range or parameter set is named, not silently predicted
    with (a prediction from tables made at 250 Hz for a 500 Hz loop would be wrong)."""
    for kw, match in [(dict(rate_hz=500.0), r"rate_hz \(tables 250\.0, prediction 500\.0\)"),
                      (dict(eps_p=0.2), r"eps_p/eps_sp up to 0\.2 \(tables up to 0\.1"),
                      (dict(tracking_error=None, model_error=0.1, parameters=["m3"]),
                       r"parameters \(tables \(\), prediction \('m3',\)\)"),
                      (dict(lpjts_form="eq24"), r"lpjts_form")]:
        args = {**BOUNDS, "tracking_error": 1e-3, **kw}
        eps_p = args.pop("eps_p", 0.1)
        with pytest.raises(ValueError, match=match):
            predict_thresholds(ROBOT, _ref(), 0.1, 0.05, eps_p, tables=tables, **args)
    with pytest.raises(ValueError, match=r"differ in mechanism; reference"):
        other = ROBOT.scaled({"m3": 2.0})
        predict_thresholds(other, paper_table2(other), 0.1, tables=tables, tracking_error=1e-3,
                           rate_hz=RATE)
    with pytest.raises(ValueError, match="tables must be what threshold_tables"):
        predict_thresholds(ROBOT, _ref(), 0.1, tables={}, tracking_error=1e-3, rate_hz=RATE)


def _model(tb, eps, eps_s):
    M, h = tb.model(tb.sigma(eps), tb.sigma(eps_s))
    D = np.einsum("kij,kjl->kil", tb.F, M) - np.eye(2)
    d0 = np.einsum("kij,kj->ki", tb.F, np.einsum("kij,kj->ki", M, tb.qa_ddot) + h) + tb.f \
        - tb.qa_ddot
    return M, h, D, d0


def _ctrl(eps, eps_s, **kw):
    """The controller under test; ε_s > ε is allowed with its ThresholdWarning."""
    if eps_s > eps:
        with pytest.warns(ThresholdWarning, match="eps_s="):
            return SingularityCTC(ROBOT, _ref(), 900.0, 60.0, eps=eps, eps_s=eps_s, **kw)
    return SingularityCTC(ROBOT, _ref(), 900.0, 60.0, eps=eps, eps_s=eps_s, **kw)


def _near_crossings(tb, n=12):
    """Sample indices across the blend zones (1/κ from 0.3 down to the crossing)."""
    k = np.flatnonzero(tb.inv_kappa_A < 0.3)
    return k[np.linspace(0, k.size - 1, n).astype(int)]


@pytest.mark.parametrize("eps, eps_s", [(0.1, 0.05), (0.05, 0.1), (0.2, 0.2), (0.03, 0.01)])
def test_bilinear_tables_are_the_controllers_model(tables, eps, eps_s):
    """T1: M and h are bilinear in (σ, σ_s), so the four corners give the controller's
    torque for any thresholds — held to SingularityCTC itself at sampled states with
    feedback."""
    M, h, _, _ = _model(tables, eps, eps_s)
    ctrl = _ctrl(eps, eps_s, backend="numpy")
    tab = _ref().tabulate(tables.t)
    rng = np.random.default_rng(1)
    for k in _near_crossings(tables):
        e = rng.uniform(-5e-3, 5e-3, 2)
        s, qdd = tab.sample(k)
        tau = ctrl.step(tab.t[k], s.qa - e, s.qa_dot, (s, qdd))
        u = qdd + 900.0 * e
        np.testing.assert_allclose(tau, M[k] @ u + h[k], rtol=1e-9, atol=1e-9)


def _corner(W, row, sign_of):
    """The signs s such that v = v_nom + s v̄ makes row ``row`` of W v reach its bound."""
    return np.sign(W[row]) * np.sign(sign_of[row] if sign_of[row] != 0 else 1.0)


@pytest.mark.parametrize("eps, eps_s", [(0.1, 0.05), (0.2, 0.1), (0.1, 0.3)])
def test_model_error_is_what_an_independent_plant_does(tables, eps, eps_s):
    """T2: the acceleration the KKT five-bar plant (written from the geometry, not from the
    model code) produces under the controller's torque differs from u by exactly
    δ0 + D v; and the predicted bound Δ = |δ0 + D v_nom| + |D| v̄ is that difference at
    the corner of the feedback box v_nom ± v̄ that aligns with each row (attained, not
    just respected)."""
    M, h, D, d0 = _model(tables, eps, eps_s)
    plant = KKTFiveBar(ROBOT, coulomb_velocity=0.0, backend="numpy")
    tab = _ref().tabulate(tables.t)
    e_b = np.array([4e-3, 3e-3])
    p = _predict_on(tables, eps, eps_s, tracking_error=e_b, velocity_error=30 * e_b)
    rng = np.random.default_rng(2)
    for k in _near_crossings(tables):
        z = plant.initial_state(tab.x[k], tab.qa[k], tab.x_dot[k], tab.qa_dot[k])
        vn, vb = p.feedback_nominal[k], p.feedback[k]

        def delta(v):
            u = tab.qa_ddot[k] + v
            return plant.joint_acceleration(z, M[k] @ u + h[k])[0] - u
        v = vn + rng.uniform(-1, 1, 2) * vb
        scale = np.abs(tab.qa_ddot[k]).max() + np.abs(v).max()
        np.testing.assert_allclose(delta(v), d0[k] + D[k] @ v, rtol=1e-7, atol=1e-9 * scale)
        assert np.all(np.abs(delta(v)) <= p.model_error[k] + 1e-9 * scale)
        mid = d0[k] + D[k] @ vn
        for i in range(2):
            v = vn + _corner(D[k], i, mid) * vb
            np.testing.assert_allclose(abs(delta(v)[i]), p.model_error[k, i], rtol=1e-6,
                                       atol=1e-9 * scale)


@pytest.mark.parametrize("eps, eps_s", [(0.05, 0.025), (0.2, 0.1)])
def test_torque_excess_is_attained_by_the_controller(tables, eps, eps_s):
    """T10 at sampled states: the controller's own torque, for readings whose feedback is
    the corner of v_nom ± v̄ aligned with a row of M, is τ_ref ± the predicted excess."""
    M, h, _, _ = _model(tables, eps, eps_s)
    ctrl = _ctrl(eps, eps_s, backend="numpy")
    tab = _ref().tabulate(tables.t)
    e_b = np.array([2e-3, 3e-3])
    p = _predict_on(tables, eps, eps_s, tracking_error=e_b)
    for k in _near_crossings(tables):
        s, qdd = tab.sample(k)
        vn, vb = p.feedback_nominal[k], p.feedback[k]
        mid = p.tau_nominal[k] - p.tau_ref[k]
        for i in range(2):
            v = vn + _corner(M[k], i, mid) * vb
            tau = ctrl.step(tab.t[k], s.qa - v / 900.0, s.qa_dot, (s, qdd))   # u = q̈_t + v
            np.testing.assert_allclose(abs(tau[i] - p.tau_ref[k, i]), p.torque_excess[k, i],
                                       rtol=1e-7, atol=1e-9)


@pytest.fixture(scope="module")
def lpjts_case():
    """The LPJTS demo's mechanism and reference, planned once for both forms (planning the
    contacts is ~0.5 s, as much as the rest of one form's test)."""
    mech = FiveBarDyad.lpjts_demo()
    return mech, lpjts_demo(mech)


@pytest.mark.parametrize("form", ["eq20", "eq24"])
def test_lpjts_tables_are_the_controllers_model(lpjts_case, form):
    """T1 on the LPJTS case: where σ_p < 1 the controller serves the LPJTS model (eqs. 20–21
    or 24, 46–48), bilinear in (σ_p, σ_sp); elsewhere the type 2 one."""
    mech, ref = lpjts_case
    tb = threshold_tables(mech, ref, rate_hz=50.0, lpjts_form=form, eps_p_max=0.1)
    p = predict_thresholds(mech, ref, 0.1, 0.05, 0.06, 0.02, tracking_error=1e-3, rate_hz=50.0,
                           lpjts_form=form)
    assert np.any(p.branch == 2) and np.any(p.branch == 1)
    ctrl = SingularityCTC(mech, ref, 900.0, 60.0, eps=0.1, eps_s=0.05, eps_p=0.06, eps_sp=0.02,
                          lpjts_form=form, backend="numpy")
    tab = ref.tabulate(tb.t)
    for k in range(0, len(tab), 3):
        s, qdd = tab.sample(k)
        tau = ctrl.step(tab.t[k], s.qa - 1e-3, s.qa_dot, (s, qdd))
        u = qdd + 900.0 * 1e-3
        lp = p.branch[k] == 2
        a, b2 = (p.sigma_p[k], p.sigma_sp[k]) if lp else (p.sigma[k], p.sigma_s[k])
        M, h = tb.model(a, b2, lpjts=lp)
        M, h = M[k], h[k]
        np.testing.assert_allclose(tau, M @ u + h, rtol=1e-9, atol=1e-9)
    c = choose_thresholds(mech, ref, tracking_error=1e-3, torque_budget=2.0, rate_hz=50.0,
                          lpjts_form=form, samples_per_blend=1,
                          candidates=(0.01, 0.02, 0.05, 0.1, 0.2))
    assert c.kind == "lpjts" and c.eps_sp == pytest.approx(c.eps_p / 2)
    assert 2 * c.eps < c.prediction.inv_kappa_A.min()                # type 2 blend off


def test_model_error_three_rpr_against_pinocchio():
    """T2 on the 3-RPR (weighted coordinates, prismatic legs) against the independent
    Pinocchio plant: δ = δ0 + D v at sampled states across the blend."""
    mech = ThreeRPR.ipc()
    ref = rpr_crossing(mech)
    tb = threshold_tables(mech, ref, rate_hz=100.0)
    M, h = tb.model(tb.sigma(0.05), tb.sigma(0.025))
    plant = PinocchioThreeRPR(mech, coulomb_velocity=0.0)
    tab = ref.tabulate(tb.t)
    rng = np.random.default_rng(3)
    ks = np.flatnonzero(tb.inv_kappa_A < 0.1)[::9]
    assert ks.size >= 5
    for k in ks:
        z = plant.initial_state(tab.x[k], tab.qa[k], tab.x_dot[k], tab.qa_dot[k])
        v = rng.uniform(-2, 2, 3)
        u = tab.qa_ddot[k] + v
        tau = M[k] @ u + h[k]
        qdd = plant.joint_acceleration(z, tau)[0]
        pred = tb.F[k] @ tau + tb.f[k]
        np.testing.assert_allclose(qdd, pred, rtol=1e-6, atol=1e-6 * np.abs(qdd).max())


def test_forward_dynamics_inverts_the_exact_torque(tables):
    """exact_torque (min-norm, eqs. 6–8) followed by forward_dynamics gives back the
    reference's acceleration away from the singularity, and stays finite on it."""
    tab = _ref().tabulate(tables.t)
    for k in range(0, len(tab), 25):
        s, qdd = tab.sample(k)
        kin, dyn = ROBOT.kinematics(s), ROBOT.dynamics(s)
        F, f = forward_dynamics(kin, dyn)
        tau = exact_torque(kin, dyn, qdd, tab.qd_ddot[k], tab.x_ddot[k])
        assert np.all(np.isfinite(tau))
        if tables.inv_kappa_A[k] > 0.05:
            np.testing.assert_allclose(F @ tau + f, qdd, rtol=1e-8, atol=1e-8)


def test_parameter_sensitivities_against_a_perturbed_plant():
    """T8: S_p = ∂q̈a/∂ln p at the reference torque, held to the independent KKT plant with
    one parameter off by 2 %: Δq̈a ≈ 0.02 S_p (first order)."""
    names = ("zz11", "m3", "fs21")
    tb = threshold_tables(ROBOT, _ref(), rate_hz=50.0, model_error=0.1, parameters=names)
    tab = _ref().tabulate(tb.t)
    for m, name in enumerate(names):
        plant = KKTFiveBar(ROBOT.scaled({name: 1.02}), coulomb_velocity=0.0, backend="numpy")
        for k in range(3, len(tb.t) - 3, 4):
            if tb.inv_kappa_A[k] < 0.2 or np.any(np.abs(tab.qa_dot[k]) < 1e-3):
                continue
            z = plant.initial_state(tab.x[k], tab.qa[k], tab.x_dot[k], tab.qa_dot[k])
            dq = plant.joint_acceleration(z, tb.tau_ref[k])[0] - tab.qa_ddot[k]
            np.testing.assert_allclose(dq, 0.02 * tb.S[k, m], rtol=0.05,
                                       atol=1e-3 * np.abs(tab.qa_ddot[k]).max() + 1e-9)


def test_classical_zone_has_no_model_error_and_excess_is_linear_in_the_error(tables):
    """Limits: where 1/κ > 2ε the model is the classical one, so it makes no model error;
    the feedback part of the torque excess is linear in the assumed tracking error."""
    a = _predict_on(tables, 0.05, 0.025, tracking_error=1e-3)
    b = _predict_on(tables, 0.05, 0.025, tracking_error=2e-3)
    far = a.inv_kappa_A > 0.1
    assert far.sum() > 100
    assert np.all(a.model_error[far] <= 1e-9 * (1 + np.abs(a.tau_ref[far]).max()))
    assert np.all(np.abs(a.threshold_error[far]) < 1e-3)   # only what it carried out of the zone
    fa = a.torque_excess - np.abs(a.tau_nominal - a.tau_ref)
    fb = b.torque_excess - np.abs(b.tau_nominal - b.tau_ref)
    np.testing.assert_allclose(fb, 2 * fa, rtol=1e-9, atol=1e-12)


def test_torque_excess_peaks_at_twice_eps_and_scales_as_inverse_square(tables):
    """T5: with ε_s = ε/2 the torque the feedback commands peaks where the classical inverse
    still serves, 1/κ ≈ 2ε, and grows like 1/ε²."""
    peaks = []
    for eps in (0.06, 0.12):
        p = _predict_on(tables, eps, eps / 2, tracking_error=1e-3, velocity_error=0.03)
        fb = (p.torque_excess - np.abs(p.tau_nominal - p.tau_ref)).max(axis=1)
        k = int(np.argmax(fb))
        assert 1.6 * eps <= p.inv_kappa_A[k] <= 2.4 * eps, (eps, p.inv_kappa_A[k])
        peaks.append(fb[k])
    assert 2.5 <= peaks[0] / peaks[1] <= 6.0, peaks


@pytest.mark.parametrize("eps", [0.03, 0.12])
def test_torque_excess_bounds_a_simulated_run(eps, tables, kernels):
    """T10 against a closed loop with parameter errors and encoder noise: given the run's own
    tracking-error and rate bounds, |τ − τ_ref| stays below the predicted excess at every
    sample, and the bound is not vacuous."""
    plant = KKTFiveBar(ROBOT.scaled({"m3": 1.08, "zz11": 0.93, "fs21": 1.1}))
    ctrl = SingularityCTC(ROBOT, _ref(), 900.0, 60.0, eps=eps, eps_s=eps / 2)
    res = simulate(plant, ctrl, _ref(), rate_hz=RATE, sensor=SENSOR, rng=3)
    assert res.metrics["all_crossings_succeeded"]
    e, ed = np.abs(res.error), np.abs(res.qa_dot_des - res.qa_dot)
    p = _predict_on(tables, eps, eps / 2, tracking_error=e.max(axis=0),
                    velocity_error=ed.max(axis=0), sensor=SENSOR)
    ratio = np.abs(res.tau_cmd - p.tau_ref) / p.torque_excess
    assert ratio.max() <= 1.0, ratio.max()
    assert ratio.max() >= 0.3, ratio.max()


@pytest.mark.parametrize("velocity", ["true", "difference"])
def test_nominal_error_before_the_blend_is_the_sampled_loop(velocity, tables, kernels):
    """T7 where the model is classical: the zero-order hold (true velocity: its error alone)
    and the differenced velocity's lag, sample by sample against a noise-free run."""
    sensor = SensorModel(velocity=velocity)
    ctrl = _ctrl(0.1, 0.05)
    res = simulate(KKTFiveBar(ROBOT, coulomb_velocity=0.0), ctrl, _ref(), rate_hz=RATE,
                   sensor=sensor)
    p = _predict_on(tables, 0.1, 0.05, sensor=sensor, tracking_error=1e-6)
    # before the first blend and well away from the singularity (near it the linearisation
    # about the reference degrades), where the joint moves (Coulomb friction at rest)
    before = (np.arange(len(p.t)) < np.flatnonzero(p.sigma < 1)[0]) & (p.inv_kappa_A > 0.7)
    sel = before[:, None] & (np.abs(_ref().tabulate(p.t).qa_dot) > 0.1)
    assert sel.sum() > 40
    np.testing.assert_allclose(p.nominal_error[sel], res.error[sel], rtol=0.1,
                               atol=0.15 * np.abs(res.error[sel]).max())


def test_noise_part_of_the_excess_bounds_a_noisy_run(tables, kernels):
    """T9/T10 with sensor noise alone (exact model, noisy encoders, differenced velocity):
    the commanded torque stays within τ_ref ± X, and X is not vacuous."""
    sensor = SensorModel(noise_std=2e-4, velocity="difference")
    p = _predict_on(tables, 0.1, 0.05, tracking_error=1e-9, velocity_error=1e-9, sensor=sensor)
    worst = []
    for seed in (1, 2, 3):
        res = simulate(KKTFiveBar(ROBOT, coulomb_velocity=0.0), _ctrl(0.1, 0.05), _ref(),
                       rate_hz=RATE, sensor=sensor, rng=seed)
        worst.append(float((np.abs(res.tau_cmd - p.tau_ref) / p.torque_excess).max()))
    assert max(worst) <= 1.0 and min(worst) >= 0.5, worst


def test_assumed_error_bounds_a_run_with_parameter_errors(kernels):
    """T8, T10: the first-order response to parameter errors of at most ±10 % bounds the error
    and the torque of a run whose plant has every identified parameter 10 % low, before the
    first blend (inside it the response is first order only, see the assumptions)."""
    names = ("zz11", "zz21", "m3", "fs11", "fs21", "foff11")
    sensor = SensorModel(velocity="difference")
    p = predict_thresholds(ROBOT, _ref(), 0.1, 0.05, model_error=0.1, parameters=names,
                           rate_hz=RATE, sensor=sensor)
    plant = KKTFiveBar(ROBOT.scaled({k: 0.9 for k in names}), coulomb_velocity=0.0)
    res = simulate(plant, _ctrl(0.1, 0.05), _ref(), rate_hz=RATE, sensor=sensor)
    before = np.arange(len(p.t)) < np.flatnonzero(p.sigma < 1)[0]
    d = np.abs(res.error - p.nominal_error)[before]
    e_b = p.assumed_error[before]
    assert np.all(d <= e_b + 0.1 * e_b.max())
    assert d.max() >= 0.5 * e_b.max()
    # the torque that error commands (worst case over the parameter box, T10)
    moving = np.abs(_ref().tabulate(p.t).qa_dot[before]) > 0.1      # Coulomb friction at rest
    ratio = (np.abs(res.tau_cmd - p.tau_ref) / p.torque_excess)[before][moving]
    assert 0.75 <= ratio.max() <= 1.0, ratio.max()          # attained within 25 %


def test_nominal_error_matches_a_noise_free_run(tables, kernels):
    """T7: the sampled linear error dynamics reproduce a noise-free run on the exact model —
    sample by sample before the first blend (zero-order hold and differenced velocity), and
    each joint's peak within −40 %/+80 % through the blends (at ε_s > ε the projection
    discards real actuation: 7° of error). Inside the blend the linearisation about the
    reference overestimates (the state error shifts the singularity)."""
    sensor = SensorModel(velocity="difference")
    for eps, eps_s in ((0.2, 0.1), (0.1, 0.3)):
        ctrl = _ctrl(eps, eps_s)
        res = simulate(KKTFiveBar(ROBOT, coulomb_velocity=0.0), ctrl, _ref(), rate_hz=RATE,
                       sensor=sensor)
        p = _predict_on(tables, eps, eps_s, sensor=sensor, tracking_error=1e-6)
        # before the first blend, where the joint moves (Coulomb friction switches at rest)
        before = np.arange(len(p.t)) < np.flatnonzero(p.sigma_s < 1)[0]
        moving = np.abs(_ref().tabulate(p.t).qa_dot) > 0.1
        sel = before[:, None] & moving
        # the joints couple through the state error (second order): atol on the window's scale
        np.testing.assert_allclose(p.nominal_error[sel], res.error[sel], rtol=0.1,
                                   atol=0.08 * np.abs(res.error[sel]).max())
        ratio = np.abs(p.nominal_error).max(axis=0) / np.abs(res.error).max(axis=0)
        assert np.all((0.6 <= ratio) & (ratio <= 1.8)), (eps, eps_s, ratio)


def test_error_kernels_integrate_to_the_static_gain():
    """∫|g| = 1/k_p for ζ ≥ 1; the underdamped kernel's integral exceeds it."""
    for kp, kd in ((900.0, 60.0), (900.0, 90.0)):
        K, _ = error_kernels(kp, kd, 1e-4, 40000)
        assert abs(K.sum() * kp - 1.0) < 1e-3
    K, _ = error_kernels(900.0, 20.0, 1e-4, 40000)
    assert K.sum() * 900.0 > 1.2


# ----------------------------------------------------------------------------- the rule
@pytest.fixture(scope="module")
def paper_choice():
    return choose_thresholds(ROBOT, _ref(), model_error=0.1, torque_budget=5.0, rate_hz=RATE,
                             sensor=SENSOR, parameters=FEW)


def test_rule_structure_and_margins(paper_choice):
    """ε_s = ε/2; the choice is the smallest admissible candidate; its predicted peak torque
    is within the budget, with the margins reported consistently."""
    c = paper_choice
    assert c.feasible and c.kind == "type2"
    assert c.eps_s == pytest.approx(c.eps / 2)
    tr = c.trade_off
    k = int(np.flatnonzero(tr["eps"] == c.eps)[0])
    assert tr["admissible"][k] and not np.any(tr["admissible"][:k])
    assert np.all(c.peak_torque <= 5.0)
    np.testing.assert_allclose(c.torque_margin, 5.0 - c.peak_torque)
    assert c.feedback_margin >= 1.0
    assert 2 * c.eps_p < c.prediction.inv_kappa_Jd.min()          # LPJTS blend off
    json.dumps(c.to_json())                                         # plain data


def test_rule_monotone_in_the_budget_and_the_rate(paper_choice):
    """A tighter budget or a slower loop never allows a smaller ε; an impossible budget is
    reported infeasible with the reason."""
    cand = paper_choice.trade_off["eps"]
    tight = choose_thresholds(ROBOT, _ref(), model_error=0.1, torque_budget=3.5, rate_hz=RATE,
                              sensor=SENSOR, parameters=FEW,
                              candidates=cand[cand >= paper_choice.eps / 2])
    assert tight.eps >= paper_choice.eps
    slow = choose_thresholds(ROBOT, _ref(), model_error=0.1, torque_budget=5.0, rate_hz=100.0,
                             sensor=SENSOR, parameters=FEW, candidates=cand[::3])
    assert not slow.feasible and "control periods at 100 Hz" in slow.reason
    assert slow.eps == max(slow.trade_off["eps"])
    bad = choose_thresholds(ROBOT, _ref(), model_error=0.1, torque_budget=1.0, rate_hz=100.0,
                            sensor=SENSOR, parameters=FEW, candidates=cand[::4],
                            samples_per_blend=1)
    assert not bad.feasible and "budget" in bad.reason


def test_trade_off_torque_falls_and_error_grows_with_eps(paper_choice):
    """The two sides of the trade: below the choice the peak torque bound falls as ε grows;
    the error the thresholds cause grows with ε."""
    tr = paper_choice.trade_off
    pk = tr["peak_torque"].max(axis=1)
    small = tr["eps"] < 0.06
    assert np.all(np.diff(pk[small]) <= 1e-6 * pk[0]) and pk[small][-1] < 0.05 * pk[0]
    te = tr["peak_threshold_error"].max(axis=1)
    assert te[-1] > 10 * te[0]
    assert np.all(np.diff(te) >= -0.05 * te.max())


# ----------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("kwargs, match", [
    (dict(mechanism="five-bar"), r"mechanism must be a Mechanism .*got str"),
    (dict(reference=None), r"reference must be a reference trajectory.*NoneType"),
    (dict(tracking_error=-1e-3), r"tracking_error must be > 0 rad"),
    (dict(tracking_error="small"), r"tracking_error must be an array of real numbers"),
    (dict(tracking_error=[1e-3, 1e-3, 1e-3]), r"tracking_error must be a number > 0 rad or \(2,\)"),
    (dict(velocity_error=0.0), r"velocity_error must be > 0 rad/s"),
    (dict(model_error=1.0), r"model_error must be in \[0, 1\)"),
    (dict(model_error=True), r"model_error must be a real number"),
    (dict(torque_budget=0.0), r"torque_budget must be > 0 N·m"),
    (dict(rate_hz=float("nan")), r"rate_hz must be a finite real number > 0 Hz"),
    (dict(rate_hz=1e7), r"asks for 14,000,001 control samples"),
    (dict(kp=-900.0), r"kp must be > 0 1/s²"),
    (dict(kd=[60.0]), r"kd must be a number > 0 1/s or \(2,\)"),
    (dict(safety=0.5), r"safety must be >= 1"),
    (dict(samples_per_blend=0), r"samples_per_blend must be an integer >= 1, got 0"),
    (dict(lpjts_form="eq99"), r"lpjts_form must be 'eq20' or 'eq24', got 'eq99'"),
    (dict(row_scale="x"), r"row_scale must be 'paper' or 'matched'"),
    (dict(candidates=[0.1, 0.6]), r"candidates must lie in \(0, 0.5\)"),
    (dict(candidates=[]), r"candidates must be a non-empty 1-D sequence"),
    (dict(parameters=["mass"], model_error=0.1), r"parameters must be names of FiveBar's dynamic"),
    (dict(sensor=object()), r"sensor must describe the encoders .*lacks noise_std"),
    (dict(kp="a"), r"kp must be an array of real numbers"),
])
def test_bad_inputs_are_named(kwargs, match):
    args = dict(mechanism=ROBOT, reference=_ref(), torque_budget=5.0, rate_hz=RATE)
    args.update(kwargs)
    mech, ref = args.pop("mechanism"), args.pop("reference")
    with pytest.raises(PkmcrossError, match=match) as exc:
        choose_thresholds(mech, ref, **args)
    # a wrong type is an InputTypeError, a refused value an InputError
    wrong_type = bool(re.search(r"must be a (real number|Mechanism|reference)|array of real",
                                match))
    assert isinstance(exc.value, InputTypeError if wrong_type else InputError)


@pytest.mark.parametrize("eps, match", [(0.5, r"eps must be in \(0, 0.5\)"),
                                        (0.0, r"eps must be in \(0, 0.5\)"),
                                        ("0.1", r"eps must be a real number")])
def test_predict_refuses_bad_thresholds(eps, match):
    with pytest.raises(TypeError if isinstance(eps, str) else ValueError, match=match):
        predict_thresholds(ROBOT, _ref(), eps, rate_hz=RATE)


def test_mechanism_and_reference_must_agree():
    with pytest.raises(ValueError, match=r"the mechanism has 3 actuators but the reference"):
        choose_thresholds(ThreeRPR.ipc(), _ref(), rate_hz=RATE)


# ----------------------------------------------------------------------------- CLI
@pytest.fixture
def cli_main(monkeypatch):
    """``pkmcross.cli.main`` with tune-eps registered (until the lead registers it)."""
    from pkmcross import cli
    if "tune-eps" not in cli.COMMANDS:
        build = cli.build_parser

        def with_tune_eps():
            p = build()
            sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
            tune_eps.add_parser(sub)
            return p
        monkeypatch.setattr(cli, "build_parser", with_tune_eps)
        monkeypatch.setattr(cli, "COMMANDS", (*cli.COMMANDS, "tune-eps"))
    return cli.main


def test_cli_json_and_files(cli_main, tmp_path, capsys):
    out = tmp_path / "o"
    rc = cli_main(["tune-eps", "--torque-budget", "5", "--rate", "100", "--json",
                   "--samples-per-blend", "1", "--tracking-error", "0.3", "--out", str(out)])
    assert rc == 0
    data = json.loads(capsys.readouterr().out)
    assert data["feasible"] and data["eps_s"] == pytest.approx(data["eps"] / 2)
    np.testing.assert_allclose(data["inputs"]["tracking_error"], np.radians([0.3, 0.3]))
    assert data["units"]["display"] == {"error": "deg", "effort": "N·m"}
    assert set(p.name for p in out.iterdir()) == {"thresholds.png", "thresholds.json",
                                                  "thresholds.csv", "manifest.json"}
    assert json.loads((out / "manifest.json").read_text())["complete"]
    assert json.loads((out / "thresholds.json").read_text())["eps"] == data["eps"]


def test_cli_infeasible_budget_exits_1(cli_main, tmp_path, capsys):
    rc = cli_main(["tune-eps", "--torque-budget", "0.5", "--rate", "100", "--sensor", "ideal",
                   "--samples-per-blend", "1", "--tracking-error", "0.3",
                   "--out", str(tmp_path / "o")])
    assert rc == 1
    assert "NO FEASIBLE CHOICE" in capsys.readouterr().out


@pytest.mark.parametrize("argv, match", [
    (["--model-error", "1.5"], r"--model-error must lie in \[0, 1\)"),
    (["--rate", "5"], r"--rate must lie in \[10, 100000\] Hz"),
    (["--samples-per-blend", "0"], r"--samples-per-blend must be an integer in \[1, 1000\]"),
    (["--torque-budget", "-2"], r"--torque-budget must be > 0"),
    (["--velocity-error", "1"], r"--velocity-error needs --tracking-error"),
    (["--safety", "nan"], r"--safety must be a finite number"),
    (["--preset", "paper-table2", "--reference", "x.json"], r"not allowed with argument"),
    (["--reference", "/nonexistent/trajectory.json"], r"--reference /nonexistent/trajectory.json: no such file"),
    (["--lpjts-form", "eq21"], r"invalid choice: 'eq21'"),
])
def test_cli_refuses_bad_flags(cli_main, tmp_path, capsys, argv, match):
    out = tmp_path / "o"
    rc = cli_main(["tune-eps", *argv, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("pkmcross tune-eps: error:") and "Traceback" not in err
    assert re.search(match, err), err
    assert not out.exists()


def test_reference_file_round_trip_and_geometry_check(tmp_path):
    """A trajectory.json as `pkmcross trajectory` writes it is rebuilt with the same
    crossings; one whose crossings do not match the default geometry is refused."""
    data = _ref().to_json()
    data["mechanism"] = "FiveBar"
    f = tmp_path / "trajectory.json"
    f.write_text(json.dumps(data))
    mech, ref, case = tune_eps.load_reference(tmp_path)
    assert case == "paper-table2" and isinstance(mech, FiveBar)
    np.testing.assert_allclose([c.t_s for c in ref.crossings], [c.t_s for c in _ref().crossings],
                               rtol=0, atol=1e-12)
    data["crossings"][0]["t_s"] += 1e-3
    f.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"planned on another geometry"):
        tune_eps.load_reference(f)
    f.write_text("{not json")
    with pytest.raises(ValueError, match=r"is not JSON"):
        tune_eps.load_reference(f)
