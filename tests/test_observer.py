"""The assembly-mode observer (issue 12): its predictions against independent forward
dynamics, its window fit against an independent plant, the numpy and compiled paths, the
replay of a compiled run against the interpreted loop, decisions on a crossing that
succeeds and one that fails, the stop, the dgm estimator following it, the study's summary,
refusals."""

import math

import numpy as np
import pytest

from pkmcross.control import SingularityCTC
from pkmcross.experiments.cases import (CASES, TRIAL_SENSOR, ExperimentConfig,
                                        case_model_and_reference, make_controller, make_plant,
                                        perturbed_plant_params, plant_params, recorded_stream)
from pkmcross.model import FiveBar, FiveBarDyad
from pkmcross.observer.observer import (GN_TOL, ModeObserver, brake_torque, hypothesis_terms,
                                       linearised_window_fit, window_fit)
from pkmcross.plants import KKTFiveBar
from pkmcross.reference import paper_table2
from pkmcross.simulation import simulate

from support import kkt_forward, kkt_forward_dyad, params_of, wait_for_stage

ROBOT = FiveBar.ls2n()
NAMES = CASES["paper-table2"].trial_parameters
#: relative agreement of two exact formulations of the same dynamics (rounding of 4×4 solves)
RTOL_EXACT = 1e-9
#: absolute floor for accelerations that are zero (rad/s²)
ATOL_ACC = 1e-9
#: central differences of a linear-in-parameter quantity: exact but for rounding
RTOL_FD = 1e-6
#: numpy and compiled paths of the observer: same arithmetic, another order of operations
RTOL_TWIN = 1e-7


def _copies(model, names=NAMES):
    return [model] + [model.scaled({k: 2.0}) for k in names]


def _regular_states(rng, n):
    """(qa, x branch, qa_dot) away from type 1/2 singularities and from zero rates."""
    out = []
    while len(out) < n:
        x = rng.uniform([-0.06, 0.05], [0.06, 0.16])
        if not ROBOT.in_workspace(x, margin=2e-3):
            continue
        qa = ROBOT.igm(x, ROBOT.working_mode_default)
        for b in ROBOT.dgm_branches(qa):
            if abs(ROBOT.assembly_indicator(b, qa)) < 0.1 or ROBOT.is_type1(b, qa, 0.1):
                break
        else:
            v = rng.uniform(0.3, 3.0, 2) * rng.choice([-1, 1], 2)
            out.append((qa, v))
    return out


def test_hypothesis_predictions_are_the_kkt_forward_dynamics_in_each_branch():
    """q̈a = M⁻¹(τ − h − F) of every DGM branch equals the independent KKT solve of
    tests/support in that branch (x from the branch, ẋ from eq. 1)."""
    rng = np.random.default_rng(3)
    copies = _copies(ROBOT)
    p = params_of(ROBOT)
    checked = 0
    for qa, v in _regular_states(rng, 12):
        tau = rng.uniform(-1.5, 1.5, 2)
        for x in ROBOT.dgm_branches(qa):
            M0, h0, F0, *_ = hypothesis_terms(copies, x, qa, v, ROBOT.passive(x, qa), 1e-12)
            qdd = np.linalg.solve(M0, tau - h0 - F0)
            s = ROBOT.state(x, qa, qa_dot=v)
            ref, _ = kkt_forward(p, qa, x, v, s.x_dot, tau)
            np.testing.assert_allclose(qdd, ref, rtol=RTOL_EXACT, atol=ATOL_ACC)
            checked += 1
    assert checked == 24


def test_parameter_sensitivities_match_finite_differences_of_the_kkt_plant():
    """∂q̈a/∂δ_k = −M⁻¹(M_k q̈a + h_k + F_k) (δ_k: relative error of parameter k) against
    central differences of the independent KKT forward dynamics."""
    rng = np.random.default_rng(5)
    copies = _copies(ROBOT)
    keys = {"zz11": ("zz11", None), "zz21": ("zz21", None), "m3": ("m3", None),
            "fs11": ("fs", 0), "fs21": ("fs", 1), "foff11": ("foff", 0)}
    eps = 1e-4
    for qa, v in _regular_states(rng, 4):
        tau = rng.uniform(-1.0, 1.0, 2)
        x = ROBOT.dgm_branches(qa)[1]
        M0, h0, F0, Mk, hk, Fk = hypothesis_terms(copies, x, qa, v, ROBOT.passive(x, qa), 1e-12)
        qdd = np.linalg.solve(M0, tau - h0 - F0)
        xd = ROBOT.state(x, qa, qa_dot=v).x_dot
        for k, name in enumerate(NAMES):
            key, j = keys[name]
            acc = []
            for sgn in (1, -1):
                p = params_of(ROBOT)
                if j is None:
                    p[key] = p[key] * (1 + sgn * eps)
                else:
                    arr = list(p[key])
                    arr[j] *= 1 + sgn * eps
                    p[key] = tuple(arr)
                acc.append(kkt_forward(p, qa, x, v, xd, tau)[0])
            fd = (acc[0] - acc[1]) / (2 * eps)
            sens = -np.linalg.solve(M0, Mk[k] @ qdd + hk[k] + Fk[k])
            np.testing.assert_allclose(sens, fd, rtol=RTOL_FD, atol=1e-6)


def test_dyad_elbow_hypotheses_match_the_independent_dyad_dynamics():
    """The LPJTS case: both elbow branches of the dyad predict the independent KKT solve in
    (qa, x, qd) of tests/support."""
    mech = FiveBarDyad.lpjts_demo()
    copies = _copies(mech, CASES["lpjts-demo"].trial_parameters)
    rng = np.random.default_rng(8)
    n = 0
    for _ in range(20):
        x = np.array([rng.uniform(-0.03, 0.03), rng.uniform(0.14, 0.16)])
        if not mech.in_workspace(x, margin=1e-3):
            continue
        qa = mech.igm(x, mech.working_mode_default)
        v = rng.uniform(0.5, 2.0, 2) * rng.choice([-1, 1], 2)
        tau = rng.uniform(-1, 1, 2)
        for qd in mech.passive_branches(x, qa):
            if abs(np.sin(qd[1])) < 0.2:
                continue
            M0, h0, F0, *_ = hypothesis_terms(copies, x, qa, v, qd, 1e-12)
            s = mech.state(x, qa, qa_dot=v, qd=qd)
            ref = kkt_forward_dyad(mech, qa, x, qd, v, s.x_dot, s.qd_dot, tau)[0]
            np.testing.assert_allclose(np.linalg.solve(M0, tau - h0 - F0), ref,
                                       rtol=RTOL_EXACT, atol=ATOL_ACC)
            n += 1
    assert n >= 10


def test_integration_matrices_integrate_piecewise_linear_accelerations_exactly():
    """q = Ps a_s + Pe a_e from rest at 0 against the acceleration integrated in closed form
    over each interval, a(τ) = a_s + (a_e − a_s) τ/T: v(τ) = v₀ + a_s τ + (a_e − a_s) τ²/2T,
    q(τ) = q₀ + v₀ τ + a_s τ²/2 + (a_e − a_s) τ³/6T."""
    from pkmcross.observer.observer import integration_matrices
    rng = np.random.default_rng(0)
    L, T = 9, 1e-3
    a_s, a_e = rng.normal(size=L), rng.normal(size=L)
    Ps, Pe = integration_matrices(L, T)
    q, v, out = 0.0, 0.0, [0.0]
    for l in range(L):
        da = a_e[l] - a_s[l]
        q, v = q + v * T + a_s[l] * T**2 / 2 + da * T**2 / 6, v + a_s[l] * T + da * T / 2
        out.append(q)
    np.testing.assert_allclose(Ps @ a_s + Pe @ a_e, out, rtol=1e-12, atol=1e-20)
    # a constant acceleration gives ½ a t²
    np.testing.assert_allclose((Ps + Pe) @ np.ones(L), 0.5 * (np.arange(L + 1) * T) ** 2,
                               rtol=1e-12, atol=1e-20)


def _open_loop_stream(plant, z0, T, N, sensor, rng):
    """Encoder readings of the plant driven open loop (ZOH) by torques above the friction,
    of the sign of its initial rates (no reversal), the torque applied before each sample,
    and the plant's mode (sign of its own det A)."""
    t = np.arange(N) * T
    qd0 = plant.joints(np.asarray(z0, float))[1]
    taus = np.column_stack([np.sign(qd0[0]) * (0.75 + 0.25 * np.sin(2 * np.pi * 6 * t)),
                            np.sign(qd0[1]) * (0.8 + 0.25 * np.cos(2 * np.pi * 5 * t))])
    z = np.array(z0, float)
    nq = rng.normal(size=(N, 2)) * sensor.noise_std
    q, tau_prev, mode = np.zeros((N, 2)), np.zeros((N, 2)), np.zeros(N, int)
    for k in range(N):
        q[k] = sensor.quantise(plant.joints(z)[0] + nq[k])
        mode[k] = 1 if plant.type2_indicator(z) >= 0 else -1
        if k:
            tau_prev[k] = taus[k - 1]
        z = plant.step(z, taus[k], T)
    return t, q, tau_prev, mode


def test_window_fit_explains_an_independent_plant_to_the_encoder_noise(kernels):
    """Open loop on the KKT plant with ±10 % parameter errors and 17-bit encoders: the true
    branch's fit reaches the noise level (cost/dof ≈ 1) with the parameter errors recovered,
    the other branch's does not; the observer decides the true branch. (The plant steps
    compiled — the same KKT solve, bitwise the same stream here; its numpy twin took 1 300
    interpreted RK4 steps, a quarter of the test: test_compiled checks the two agree.)"""
    true = ROBOT.scaled({"zz11": 0.93, "zz21": 1.06, "m3": 1.08, "fs11": 0.95, "fs21": 1.04,
                         "foff11": 0.97})
    plant = KKTFiveBar(true, dt=1e-4, backend="compiled")
    x0, xd0 = np.array([-0.01, 0.12]), np.array([0.2, -0.1])
    qa0 = ROBOT.igm(x0, ROBOT.working_mode_default)
    A, B = ROBOT.first_order(x0, qa0, ROBOT.passive(x0, qa0))[:2]
    z0 = plant.initial_state(x0, qa0, x_dot=xd0, qa_dot=-np.linalg.solve(B, A @ xd0))
    T, N = 1e-3, 130
    t, q, tau_prev, mode = _open_loop_stream(plant, z0, T, N, TRIAL_SENSOR,
                                             np.random.default_rng(1))
    obs = ModeObserver(ROBOT, 1000.0, sensor=TRIAL_SENSOR, parameters=NAMES,
                       backend="numpy", window_s=0.12)
    for k in range(N):
        d = obs.update(t[k], q[k], np.zeros(2), tau_prev[k])
    L = int(min(obs._chain_lengths()))
    assert L >= 100
    s = obs._rec % obs._R
    i_true = int(np.flatnonzero(obs.LAB[s, :2] == mode[N - 1 - obs.D])[0])
    res = {}
    for a in range(2):
        cost, delta, nn = window_fit(*obs._gather(a, L), obs.T, obs.sigma, obs.s_prior)
        res[a] = (cost / (2 * (L + 1) - nn - len(NAMES)), delta)
    fit_true, delta = res[i_true]
    assert 0.6 < fit_true < 1.5                                   # the noise level
    np.testing.assert_allclose(delta[:3], [-0.07, 0.06, 0.08], atol=0.04)   # inertias
    assert res[1 - i_true][0] > 5 * fit_true
    assert d.decided and d.mode == mode[-4]


def test_a_model_worse_than_trusted_is_not_decided(kernels):
    """Plant errors of ±30 % against an observer trusting ±10 %: no branch explains the data
    with errors it believes, so it decides nothing; trusting ±30 % it decides the true one
    (its Gauss–Newton iterations run to convergence: two steps would not get there). The
    plant steps compiled, as in the test above."""
    true = ROBOT.scaled({"zz11": 0.72, "zz21": 1.28, "m3": 0.75, "fs11": 1.25, "fs21": 0.7,
                         "foff11": 1.2})
    plant = KKTFiveBar(true, dt=1e-4, backend="compiled")
    x0, xd0 = np.array([-0.01, 0.12]), np.array([0.2, -0.1])
    qa0 = ROBOT.igm(x0, ROBOT.working_mode_default)
    A, B = ROBOT.first_order(x0, qa0, ROBOT.passive(x0, qa0))[:2]
    z0 = plant.initial_state(x0, qa0, x_dot=xd0, qa_dot=-np.linalg.solve(B, A @ xd0))
    t, q, tau_prev, mode = _open_loop_stream(plant, z0, 1e-3, 120, TRIAL_SENSOR,
                                             np.random.default_rng(1))
    out = {}
    for rel in (0.1, 0.3):
        obs = ModeObserver(ROBOT, 1000.0, sensor=TRIAL_SENSOR, parameters=NAMES,
                           backend="numpy", window_s=0.12, rel=rel)
        out[rel] = [obs.update(t[k], q[k], np.zeros(2), tau_prev[k]) for k in range(120)]
    assert not any(d.decided for d in out[0.1])
    assert out[0.3][-1].decided and out[0.3][-1].mode == mode[-1 - 3]
    assert all(d.mode in (0, mode[-1]) for d in out[0.3])


def _fixture_run(seed, torque_limit, **kw):
    cfg = ExperimentConfig(torque_limit=torque_limit)
    model, ref = case_model_and_reference(cfg)
    rng = np.random.default_rng(seed)
    pert, _ = perturbed_plant_params(model, rng, 0.1, NAMES)
    obs = ModeObserver(model, cfg.rate_hz, sensor=TRIAL_SENSOR, parameters=NAMES)
    res = simulate(make_plant(plant_params(model, cfg, base=pert), cfg),
                   make_controller("singular", model, ref, cfg), ref, sensor=TRIAL_SENSOR,
                   torque_limit=torque_limit, rng=rng, divergence_bound=np.pi, observer=obs,
                   **kw)
    return res


@pytest.fixture(scope="module")
def limited_run(kernels):
    """Paper round trip, ±10 % plant error, trial sensor, torques limited to 0.7 N·m: the
    first crossing succeeds, the second fails (the robot stays in mode −1). The compiled
    loop, the observer replayed on its record."""
    return _fixture_run(5, 0.7)


@pytest.fixture(scope="module")
def stopped_run(kernels):
    """The same run (same seed) with on_failed_crossing="stop": the interpreted loop with
    the observer inside, which stops the robot after the second crossing fails."""
    return _fixture_run(5, 0.7, on_failed_crossing="stop")


def test_observer_decides_a_success_and_a_failure_within_50_ms(limited_run):
    res = limited_run
    assert [c["success"] for c in res.metrics["crossings"]] == [True, False]
    om = res.metrics["observer"]
    assert [c["true_mode_after"] for c in om["crossings"]] == [-1, -1]
    for c in om["crossings"]:
        assert c["correct"] and c["decision_delay"] <= 0.05
    assert [c["observed_crossed"] for c in om["crossings"]] == [True, False]
    assert om["confident_wrong_samples"] == 0
    assert res.config["loop"] == "compiled" and res.config["observer"]["run"].startswith("replay")
    # on_failed_crossing="continue" (the default): the failed crossing is seen, not acted on
    assert res.stop is None and res.status != "stopped" and "stop" not in res.metrics


def test_undecided_where_the_branches_coincide(limited_run):
    """Around the plant's actual crossing (the branches meet) the observer names no mode
    (its decisions are about the sample its velocity half-width D earlier)."""
    res = limited_run
    c = res.crossings[0]
    D = res.config["observer"]["velocity_halfwidth"]
    k = int(np.searchsorted(res.t, c.t)) + D
    assert np.all(res.observed_mode[k - 1:k + 5] == 0)
    assert np.all(res.observed_mode[k - 60:k - 40] == 1)      # before: decided, mode +1


def test_lpjts_elbow_flips_are_seen_and_nothing_is_held_across_them(kernels):
    """The LPJTS demo's two contacts (±10 % plant error, trial sensor): the observer is
    undecided where the two elbows coincide, names the flipped mode after each, never holds
    a decision across a contact and is never confidently wrong."""
    cfg = ExperimentConfig(case="lpjts-demo")
    model, ref = case_model_and_reference(cfg)
    names = CASES["lpjts-demo"].trial_parameters
    rng = np.random.default_rng(4)
    pert, _ = perturbed_plant_params(model, rng, 0.1, names)
    obs = ModeObserver(model, 1000.0, kind="lpjts", sensor=TRIAL_SENSOR, parameters=names,
                       regular_inv_kappa=0.1)
    res = simulate(make_plant(plant_params(model, cfg, base=pert), cfg),
                   make_controller("singular", model, ref, cfg), ref, sensor=TRIAL_SENSOR,
                   rng=rng, observer=obs, t_end=1.0)
    assert [(c.mode_before, c.mode_after) for c in res.crossings] == [(1, -1), (-1, 1)]
    ks = [int(np.searchsorted(res.t, c.t)) + obs.D for c in res.crossings]
    for k in ks:
        assert np.all(res.observed_mode[k - 1:k + 3] == 0)
    assert np.all(res.observed_mode[ks[1] - 60:ks[1] - 20] == -1)   # decided before the 2nd
    assert res.observed_mode[res.n_valid - 1] == 1
    assert res.metrics["observer"]["confident_wrong_samples"] == 0


def test_stop_brings_the_robot_to_rest_in_the_observed_mode_within_the_limit(stopped_run):
    res = stopped_run
    assert res.status == "stopped" and res.config["loop"] == "python"
    st = res.stop
    assert st["observed_mode"] == -1 and st["planned_mode"] == 1
    assert 1.2 <= st["t"] <= 1.26                        # after the second crossing's zone
    assert st["at_rest"] and st["in_observed_mode"] and st["within_torque_limit"]
    k = st["sample"]
    assert np.all(np.abs(res.tau[k:res.n_valid]) <= 0.7 + 1e-12)
    assert res.assembly_mode[res.n_valid - 1] == -1
    assert np.max(np.abs(res.qa_dot[res.n_valid - 50:res.n_valid])) < 0.01
    assert res.metrics["stop"]["at_rest"]
    # at rest the window holds no information: the decision is held (the branch has met no
    # other since it was decided)
    assert np.all(res.observed_mode[res.n_valid - 50:res.n_valid] == -1)


def test_brake_torque_decelerates_within_the_limit():
    """τ = M(−g q̇a) + c scaled to the limit: opposes the rates (power < 0) and never
    exceeds the limit; without a limit it is the computed torque itself."""
    x = np.array([-0.02, 0.12])
    qa = ROBOT.igm(x, ROBOT.working_mode_default)
    qd = ROBOT.passive(x, qa)
    v = np.array([2.0, -1.0])
    free = brake_torque(ROBOT, x, qd, qa, v, 20.0)
    s = ROBOT.state(x, qa, qa_dot=v)
    from pkmcross.model.idm import joint_space_classical
    M, h = joint_space_classical(ROBOT.kinematics(s), ROBOT.dynamics(s), 2)
    np.testing.assert_allclose(free, M @ (-20.0 * v) + h - ROBOT.friction(v), rtol=1e-12)
    lim = brake_torque(ROBOT, x, qd, qa, v, 20.0, limit=0.3)
    assert np.max(np.abs(lim)) == pytest.approx(0.3, rel=1e-12)
    np.testing.assert_allclose(lim / np.linalg.norm(lim), free / np.linalg.norm(free),
                               rtol=1e-12)
    assert lim @ v < 0


def test_replay_of_a_compiled_run_equals_the_observer_inside_the_python_loop(limited_run,
                                                                            stopped_run):
    """Same seed: the compiled loop + replay (limited_run) and the interpreted loop with the
    observer inside (stopped_run, which acts on no decision before its stop) make the same
    decisions up to the stop — 1.2 s through both crossings, the first succeeding, the
    second failing. (The two runs the other tests need, instead of two runs of their own.)"""
    a, b = limited_run, stopped_run
    assert a.config["loop"] == "compiled" and b.config["loop"] == "python"
    k = b.stop["sample"]
    assert k > 1000                                     # past both crossings (1401 samples)
    assert np.count_nonzero(a.observed_mode[:k]) > 300              # something was decided
    np.testing.assert_array_equal(a.observed_mode[:k], b.observed_mode[:k])
    np.testing.assert_allclose(a.observer_llr[:k], b.observer_llr[:k], rtol=1e-6, atol=1e-6)


def test_numpy_and_compiled_observers_agree(kernels):
    """The two backends on one stream (a short stretch through the first crossing)."""
    cfg = ExperimentConfig()
    model, ref = case_model_and_reference(cfg)
    rng = np.random.default_rng(2)
    res = simulate(make_plant(model, cfg), make_controller("singular", model, ref, cfg), ref,
                   sensor=TRIAL_SENSOR, rng=rng, t_end=0.45)
    from pkmcross.simulation.loop import measured_stream, prepare_run
    run = prepare_run(make_plant(model, cfg), ref, rate_hz=1000.0, t_end=0.45,
                      sensor=TRIAL_SENSOR, torque_limit=None, rng=np.random.default_rng(2),
                      divergence_bound=0.5, table=None)
    qm, vm, tp = measured_stream(res.qa, res.qa_dot, res.tau, run, res.n_valid)
    dec = {}
    for backend in ("numpy", "compiled"):
        obs = ModeObserver(model, 1000.0, sensor=TRIAL_SENSOR, parameters=NAMES,
                           backend=backend, window_s=0.06, fit="exact")
        dec[backend] = [obs.update(res.t[k], qm[k], vm[k], tp[k]) for k in range(250, 420)]
    for a, b in zip(dec["numpy"], dec["compiled"]):
        assert (a.decided, a.mode, a.held) == (b.decided, b.mode, b.held)
        np.testing.assert_allclose(a.llr, b.llr, rtol=RTOL_TWIN, atol=1e-6)
    assert any(d.decided for d in dec["numpy"]) and not all(d.decided for d in dec["numpy"])


def _recorded_stream(case, seed, t_end):
    """(model, names, kind, t, measured qa, q̇a, τ_prev) of a closed-loop run of ``case`` with
    ±10 % plant error and the trial sensor (the benchmark's stream, shortened)."""
    model, ref, names, t, qm, vm, tp = recorded_stream(case, seed, t_end)
    return model, names, getattr(ref, "kind", "type2"), t, qm, vm, tp


@pytest.mark.parametrize("case, window_s, t_end, fit, dgm_every", [
    ("paper-table2", 0.1, 0.6, "exact", 1),
    ("paper-table2", 0.15, 0.6, "recursive", 10),
    ("lpjts-demo", 0.25, 1.0, "recursive", 10)])
def test_compiled_record_step_is_the_python_bookkeeping(kernels, case, window_s, t_end, fit,
                                                        dgm_every):
    """The compiled observer's per-record kernel (observer_nb.step: terms, continuity, merges,
    decision, refit skipping) against the Python bookkeeping driving the same compiled fits,
    on a recorded stream through the first crossing: every field of every decision the same,
    bit for bit (the same rules, the same arithmetic) — with either fit, and with the
    branches continued between full DGM solves (``dgm_every``: in the kernel on one side,
    by ``ModeObserver._continue`` on the other)."""
    model, names, kind, t, qm, vm, tp = _recorded_stream(case, 0, t_end)
    out = {}
    for fast in (True, False):
        obs = ModeObserver(model, 1000.0, kind=kind, sensor=TRIAL_SENSOR, parameters=names,
                           backend="compiled", window_s=window_s, fit=fit, dgm_every=dgm_every)
        assert obs._fast                      # the kernel can follow this branch distance
        obs._fast = fast
        out[fast] = [obs.update(t[k], qm[k], vm[k], tp[k]) for k in range(len(t))]
    decided = 0
    for a, b in zip(out[True], out[False]):
        for f, va in a.__dict__.items():
            np.testing.assert_array_equal(va, b.__dict__[f], err_msg=f"{f} at t={a.t}")
        decided += a.decided
    # the stretch has decided and undecided samples with several hypotheses (and, on the
    # five-bar, held ones)
    assert 0 < decided < len(t)
    assert any(not d.decided and d.n_hypotheses >= 2 for d in out[True])
    assert any(d.held for d in out[True]) or kind == "lpjts"


def test_a_refused_reading_leaves_the_compiled_observer_as_it_was(kernels):
    """The compiled observer's one-kernel update (observer_nb.feed) refuses a reading that is
    not finite, of another length or too soon after the last, by name and before it changes
    anything: a stream with refused readings slipped in decides exactly as the same stream
    without them; readings given as lists or strided views are taken as the arrays."""
    model, names, kind, t, qm, vm, tp = _recorded_stream("paper-table2", 0, 0.3)
    make = lambda: ModeObserver(model, 1000.0, kind=kind, sensor=TRIAL_SENSOR,  # noqa: E731
                                parameters=names, backend="compiled", window_s=0.1,
                                dgm_every=10)
    clean, dirty = make(), make()
    assert clean._fast
    wide = np.repeat(qm, 2, axis=1)                   # qm[k] as a strided view: wide[k, ::2]
    refused = decided = 0
    for k in range(len(t)):
        a = clean.update(t[k], qm[k], vm[k], tp[k])
        decided += a.decided
        if k % 37 == 5:
            bad_q = qm[k].copy()
            bad_q[1] = np.nan
            for args, match in (((t[k], bad_q, vm[k], tp[k]), r"qa must be a finite \(2,\)"),
                                ((t[k], qm[k], vm[k], [0.0, np.inf]), "tau must be a finite"),
                                ((t[k], qm[k], [0.0], tp[k]), r"qa_dot must be a finite \(2,\)"),
                                ((float("nan"), qm[k], vm[k], tp[k]), "t must be a finite"),
                                ((t[k] + 0.4e-3, qm[k], vm[k], tp[k]), "1/rate_hz")):
                with pytest.raises(ValueError, match=match):
                    dirty.update(*args)
                refused += 1
        b = dirty.update(t[k], list(qm[k]) if k % 2 else wide[k, ::2], vm[k], tp[k])
        for f, va in a.__dict__.items():
            np.testing.assert_array_equal(va, b.__dict__[f], err_msg=f"{f} at t={a.t}")
    assert refused >= 40 and decided > 0


def test_readings_taken_from_arrays_go_straight_to_the_compiled_update(kernels, monkeypatch):
    """A stream's own elements — t[k] a numpy float64, qm[k] a row — are what the kernel takes:
    the compiled update passes them on unconverted (its kernel checks them), instead of
    checking and converting each in Python first (~2 µs of a ~60 µs sample)."""
    import pkmcross.observer.observer as O
    model, names, kind, t, qm, vm, tp = _recorded_stream("paper-table2", 0, 0.05)
    obs = ModeObserver(model, 1000.0, kind=kind, sensor=TRIAL_SENSOR, parameters=names,
                       backend="compiled", window_s=0.1, dgm_every=10)
    assert obs._fast and type(t[0]) is np.float64

    def refuse(name, *args, **kwargs):
        raise AssertionError(f"{name} was checked in Python")

    monkeypatch.setattr(O, "_vec", refuse)
    monkeypatch.setattr(O, "real", refuse)
    for k in range(len(t)):
        obs.update(float(t[k]) if k % 2 else t[k], qm[k], vm[k], tp[k])   # python floats too
    assert obs.last.n_hypotheses == 2


@pytest.mark.parametrize("case", ["paper-table2", "lpjts-demo"])
def test_the_robots_own_settings_decide_as_a_full_dgm_at_every_sample(kernels, case):
    """The five-bar's and the dyad's observers solve the full DGM only every 100th sample
    (``Robot.observer``), continuing the branches in between: on a recorded stream through
    both crossings they decide as the observer that solves it at every sample — the same
    decision, mode, hypotheses and window at every sample, the LLRs to the rounding of the
    continued poses (1e-4 relative, 0.05 absolute — a two-hundredth of the threshold;
    measured here: 4e-6 relative where |LLR| > 1, 4.4e-3 absolute; the relinearisation's
    trigger amplifies rounding, which another CPU's code generation changes)."""
    from pkmcross.experiments.cases import case_model_and_reference, make_observer
    cfg = ExperimentConfig(case=case)
    model, ref = case_model_and_reference(cfg)
    _, _, _, t, qm, vm, tp = recorded_stream(case, 0)
    shipped = make_observer(model, ref, cfg)
    full = make_observer(model, ref, cfg, settings=dict(dgm_every=1))
    assert shipped.dgm_every == 100 and full.dgm_every == 1
    solves = []
    solve = shipped.hypotheses
    shipped.hypotheses = lambda qa, previous=None: (solves.append(1), solve(qa, previous))[1]
    decided = 0
    for k in range(len(t)):
        a = shipped.update(t[k], qm[k], vm[k], tp[k])
        b = full.update(t[k], qm[k], vm[k], tp[k])
        for f in ("decided", "mode", "n_hypotheses", "window", "held", "best_label"):
            assert getattr(a, f) == getattr(b, f), (f, a.t)
        np.testing.assert_allclose(a.llr, b.llr, rtol=1e-4, atol=0.05, err_msg=f"t={a.t}")
        decided += a.decided
    assert decided > len(t) // 2
    assert len(solves) < len(t) // 10           # the full solves are few: near the merges


def test_the_dyads_elbow_branches_are_continued_between_full_dgm_solves(kernels):
    """The dyad's two elbow modes share the five-bar's pose, so a near-merge test on the pose
    alone solved the full DGM at every sample (dgm_every=10 had no effect there): with the
    passive joints in the test, about one sample in ten is solved in full on the LPJTS demo's
    stream — and two branches continued to elbows within twice the merge angle of each other
    still ask for a full solve."""
    from pkmcross.observer import observer_nb as OK
    model, names, kind, t, qm, vm, tp = _recorded_stream("lpjts-demo", 0, 1.0)
    obs = ModeObserver(model, 1000.0, kind=kind, sensor=TRIAL_SENSOR, parameters=names,
                       backend="compiled", window_s=0.25, dgm_every=10)
    solve = obs.hypotheses
    full = []

    def counting(qa, previous=None):
        full.append(previous is None)
        return solve(qa, previous)

    obs.hypotheses = counting
    pair = None
    for k in range(len(t)):
        obs.update(t[k], qm[k], vm[k], tp[k])
        s = obs._rec % obs._R
        if pair is None and obs._rec > 0 and int(obs.NH[s]) == 2:
            pair = (qm[k - obs.D], obs.X[s].copy(), obs.QD[s].copy())
    records = obs._rec + 1
    assert 0.1 * records <= sum(full) <= 0.2 * records
    qa, X, QD = pair
    assert np.allclose(X[0], X[1]) and _angle(QD[0], QD[1]) > 4 * obs.merge_angle
    Xo, QDo = np.empty_like(X), np.empty_like(QD)
    args = (obs._mid, obs._P[0], qa)
    tail = (obs._W, obs._xang, obs.merge_distance, obs.merge_angle, Xo, QDo)
    assert OK.continue_branches(*args, X, QD, 2, *tail)
    near = QD.copy()
    near[1] = QD[0] + 0.5 * obs.merge_angle
    assert not OK.continue_branches(*args, X, near, 2, *tail)


def _angle(a, b):
    d = np.remainder(np.asarray(a) - np.asarray(b) + np.pi, 2 * np.pi) - np.pi
    return float(np.sqrt(d @ d))


def _random_window(rng, L, n, p, q_step):
    """Random but consistent terms of a window of L intervals (h0, F0, M_k, h_k, F_k, q, τ, no
    ambiguous interval yet), drawn in this order from ``rng``; q a walk of ``q_step``."""
    h0, F0 = rng.normal(size=(L + 1, n)) * 0.05, rng.normal(size=(L + 1, n)) * 0.3
    Mk = rng.normal(size=(L + 1, p, n, n)) * 1e-3
    Mk = Mk + Mk.transpose(0, 1, 3, 2)
    hk, Fk = rng.normal(size=(L + 1, p, n)) * 1e-2, rng.normal(size=(L + 1, p, n)) * 1e-2
    q = np.cumsum(rng.normal(size=(L + 1, n)) * q_step, axis=0)
    tau = rng.normal(size=(L, n)) * 0.3
    return h0, F0, Mk, hk, Fk, q, tau, np.zeros((L, n), bool)


def test_window_fit_impulses_in_closed_form_match_numpy_at_rest(kernels):
    """The compiled fit projects the friction impulses through their normal equations (the
    columns' Gram matrix in closed form); the numpy reference orthonormalises them (QR). A
    window at rest: 24 ambiguous intervals, 12 in a row on both joints, the worst-conditioned
    case the observer meets (max_ambiguous = 24)."""
    from pkmcross.observer import observer_nb as OK
    rng = np.random.default_rng(11)
    L, n, p = 150, 2, len(NAMES)
    M0 = np.array([np.array([[0.02, 0.003], [0.003, 0.015]]) + 0.004 * np.sin(0.05 * i)
                   for i in range(L + 1)])
    h0, F0, Mk, hk, Fk, q, tau, amb = _random_window(rng, L, n, p, 1e-4)
    amb[60:72] = True                                   # 12 intervals, both joints
    costs = []
    for steps in (1, 4):
        c_np, _, nn_np = window_fit(q, tau, M0, h0, F0, Mk, hk, Fk, amb, 1e-3, 2e-5, 0.06,
                                    steps)
        c_nb, nn_nb = OK.fit_window(q, tau, M0, h0, F0, Mk, hk, Fk, amb, 1e-3, 2e-5, 0.06,
                                    steps)
        assert nn_np == nn_nb == 2 * n + 24
        np.testing.assert_allclose(c_nb, c_np, rtol=RTOL_TWIN)
        costs.append(c_np)
    assert costs[1] < costs[0]                    # the Gauss–Newton steps do something here


@pytest.mark.parametrize("case", ["paper-table2", "lpjts-demo"])
def test_the_record_kernels_spreads_labels_and_terms_are_the_numpy_ones(kernels, case):
    """What the compiled record step stores for each hypothesis of a record — its spread
    under the reading's noise and 1/κ (SPREAD), its mode label (LAB) and its eq. (12) terms
    (M0, H0, F0, MK) — against the numpy functions of the same branch (branch_spread,
    branch_inv_kappa, ModeObserver.label, hypothesis_terms), at records across a recorded
    stream through the crossing, on the five-bar and on the dyad (whose passive spread
    matters)."""
    from pkmcross.observer.observer import branch_inv_kappa, branch_spread
    model, names, kind, t, qm, vm, tp = _recorded_stream(case, 0, 0.9)
    obs = ModeObserver(model, 1000.0, kind=kind, sensor=TRIAL_SENSOR, parameters=names,
                       backend="compiled", window_s=0.1, dgm_every=10)
    assert obs._fast
    checked = 0
    for k in range(len(t)):
        obs.update(t[k], qm[k], vm[k], tp[k])
        if k % 97 != 50:
            continue
        s = obs._rec % obs._R
        qa, v = obs.Q[s], obs.V[s]
        for j in range(int(obs.NH[s])):
            x, qd = obs.X[s, j], obs.QD[s, j]
            np.testing.assert_allclose(obs.SPREAD[s, j, :2], branch_spread(model, x, qa, qd),
                                       rtol=1e-9)
            np.testing.assert_allclose(obs.SPREAD[s, j, 2],
                                       branch_inv_kappa(model, x, qa, qd, kind), rtol=1e-9)
            assert obs.LAB[s, j] == obs.label(x, qd, qa)
            M0, h0, F0, Mk, *_ = hypothesis_terms(obs.copies, x, qa, v, qd, obs.v_c)
            for got, want in ((obs.M0[s, j], M0), (obs.H0[s, j], h0), (obs.F0[s, j], F0),
                              (obs.MK[s, j], Mk)):
                np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)
            checked += 1
    assert checked >= 12


def test_readings_through_the_exact_type2_locus_decide_alike_compiled_and_numpy(kernels):
    """Joint readings moving through the type 2 locus — one of them exactly on it (the paper's
    reference at its crossing: the distal links aligned to 3e-17 m, the two DGM branches one)
    — fed to the compiled observer (one kernel), to its Python bookkeeping and to the numpy
    observer: nothing raises, every decision is finite (posterior in [0, 1], 1/κ ≥ 0), and
    the three agree on the hypotheses, the decision and the mode at every sample."""
    ref = paper_table2(ROBOT)
    qc = np.asarray(ref.state(ref.crossings[0].t_s).qa, float)
    P = ROBOT.elbows(qc)
    assert abs(np.linalg.norm(P[1] - P[0]) - (ROBOT.l12 + ROBOT.l22)) < 1e-15
    K = 80
    t = np.arange(K) * 1e-3
    qm = qc + np.outer(np.arange(K) - 40, [0.0, 2e-4])
    assert np.array_equal(qm[40], qc)
    vm, tp = np.zeros((K, 2)), np.full((K, 2), 0.05)
    make = lambda backend: ModeObserver(ROBOT, 1000.0, sensor=TRIAL_SENSOR,  # noqa: E731
                                        parameters=NAMES, backend=backend, window_s=0.03,
                                        dgm_every=10)
    fast, slow, ref_np = make("compiled"), make("compiled"), make("numpy")
    slow._fast = False
    hyps = set()
    for k in range(K):
        ds = [o.update(t[k], qm[k], vm[k], tp[k]) for o in (fast, slow, ref_np)]
        for d in ds:
            assert math.isfinite(d.llr) and 0.0 <= d.posterior <= 1.0, (k, d)
            assert math.isfinite(d.inv_kappa) and d.inv_kappa >= 0.0, (k, d)
        assert len({(d.n_hypotheses, d.decided, d.mode) for d in ds}) == 1, (k, ds)
        hyps.add(ds[0].n_hypotheses)
    assert 2 in hyps and min(hyps) < 2          # two branches, and where they are one or none


def test_compiled_terms_and_fit_match_numpy(kernels):
    from pkmcross.model import mechanism_nb as mk
    from pkmcross.observer import observer_nb as OK
    copies = _copies(ROBOT)
    P = np.array([mk.spec(c)[1] for c in copies])
    rng = np.random.default_rng(4)
    for qa, v in _regular_states(rng, 5):
        for x in ROBOT.dgm_branches(qa):
            qd = ROBOT.passive(x, qa)
            a = hypothesis_terms(copies, x, qa, v, qd, 0.01)
            b = OK.hypothesis_terms(mk.MIDS["five_bar"], P, x, qa, qd, v, 0.01)
            for u, w in zip(a, b):
                np.testing.assert_allclose(w, u, rtol=1e-10, atol=1e-12)
    # one window of random but consistent terms, with ambiguous intervals
    L, n, p = 40, 2, len(NAMES)
    M0 = np.array([np.eye(2) * 0.02 + 0.004 * np.sin(0.1 * i) for i in range(L + 1)])
    h0, F0, Mk, hk, Fk, q, tau, amb = _random_window(rng, L, n, p, 1e-3)
    amb[7, 0] = amb[8, 1] = amb[30, 0] = True
    assert OK.GN_TOL == GN_TOL
    c_np, _, nn_np = window_fit(q, tau, M0, h0, F0, Mk, hk, Fk, amb, 1e-3, 2e-5, 0.06)
    c_nb, nn_nb = OK.fit_window(q, tau, M0, h0, F0, Mk, hk, Fk, amb, 1e-3, 2e-5, 0.06)
    assert nn_np == nn_nb == 4 + 3
    np.testing.assert_allclose(c_nb, c_np, rtol=RTOL_TWIN)


def test_dgm_estimator_follows_the_observer(kernels):
    """The plant starts in the other assembly mode than the plan (−1 at A). A dgm estimator
    keeps the planned branch by continuity; with an observer it switches to the observed
    one once the observer decides — and is restored after the run."""
    ref = paper_table2(ROBOT)
    x0 = ROBOT.dgm_branches(ref.joint(0.0)[0])[1]          # mode −1 at A's joints
    qa0 = ref.joint(0.0)[0]
    out = {}
    for with_obs in (False, True):
        ctrl = SingularityCTC(ROBOT, ref, 900.0, 60.0, estimator="dgm", backend="numpy")
        est = ctrl.estimator
        plant = KKTFiveBar(ROBOT)
        obs = ModeObserver(ROBOT, 1000.0, sensor=TRIAL_SENSOR, parameters=NAMES) \
            if with_obs else None
        res = simulate(plant, ctrl, ref, sensor=TRIAL_SENSOR, rng=3, t_end=0.2,
                       initial_state=plant.initial_state(x0, qa0), observer=obs)
        assert ctrl.estimator is est
        out[with_obs] = res
    k = out[True].n_valid - 1
    plain, follow = out[False], out[True]
    assert follow.config["observer"]["controller_follows_observer"]
    assert np.any(follow.observed_mode == -1)
    first = int(np.argmax(follow.observed_mode == -1))
    # after the decision the estimate is the plant's branch; without, the planned one
    assert np.linalg.norm(follow.x_est[k] - follow.x[k]) < 2e-3
    assert np.linalg.norm(plain.x_est[k] - plain.x[k]) > 0.05
    assert np.all(np.linalg.norm(follow.x_est[first + 2:k] - follow.x[first + 2:k],
                                 axis=1) < 2e-3)


def test_summary_counts_and_confusion_matrix():
    """summarise() on hand-made rows: two successes (one decided late), one failure stopped
    well, one failure with a wrong decision."""
    from pkmcross.experiments.observer_study import StudyConfig, summarise

    def c(success, delay, obs_after, true_after, planned=-1, wrong=0, robot_delay=None,
          end_mode=None):
        ok = delay is not None and delay <= 0.05 and obs_after == true_after
        rd = delay if robot_delay is None else robot_delay
        return {"t_planned": 0.35, "success": success, "zone_end_t": 0.4,
                "decision_delay": delay, "observed_mode_after": obs_after,
                "true_mode_after": true_after, "planned_mode_after": planned,
                "correct": ok, "robot_zone_end_t": 0.4,
                "decision_delay_after_robot_zone": rd,
                "correct_after_robot_zone": rd is not None and rd <= 0.05
                and obs_after == true_after,
                "mode_at_segment_end": true_after if end_mode is None else end_mode,
                "crossed": true_after == planned,
                "observed_crossed": None if obs_after == 0 else obs_after == planned,
                "confident_wrong_samples": wrong}
    stop_ok = {"triggered": True, "at_rest": True, "in_observed_mode": True,
               "within_torque_limit": True, "status": "stopped", "time_to_rest": 0.04}
    rows = [{"index": 0, "family": "paper-nominal", "case": "paper-table2",
             "crossings": [c(True, 0.0, -1, -1), c(True, 0.08, 1, 1, 1, robot_delay=0.01)],
             "confident_wrong_samples": 0, "stop": None, "would_stop_t": None},
            {"index": 1, "family": "paper-torque-limit", "case": "paper-table2",
             "crossings": [c(False, 0.01, 1, 1), c(False, 0.0, 1, -1, 1, wrong=5)],
             "confident_wrong_samples": 5, "stop": stop_ok, "would_stop_t": 0.4},
            # failed by its timing only: not crossed at the zone's end, but by the segment's
            {"index": 2, "family": "paper-torque-limit", "case": "paper-table2",
             "crossings": [c(True, 0.0, -1, -1), c(False, 0.0, -1, -1, 1, end_mode=1)],
             "confident_wrong_samples": 0, "stop": dict(stop_ok, triggered=False),
             "would_stop_t": None}]
    s = summarise(rows, StudyConfig(trials=3, families=("paper-nominal",
                                                        "paper-torque-limit")))
    assert s["counts"]["crossings"] == 6 and s["counts"]["succeeded"] == 3
    # rows: plant crossed / not; columns: observed crossed / not / undecided
    assert s["confusion_matrix"]["counts"] == [[3, 0, 0], [1, 2, 0]]
    assert s["accuracy"]["correct"] == 4 and s["accuracy"]["correct_within_deadline"] == 4 / 6
    # the late decision is in time counted from the robot's own exit
    assert s["accuracy"]["after_robot_zone"]["correct"] == 5
    assert s["accuracy"]["by_kind"]["type2"]["of"] == 6
    assert s["confident_wrong_decisions"]["at_decision"] == 1
    assert s["stop"]["all_three"] == 1 and s["stop"]["runs_with_a_failed_crossing"] == 2
    assert s["stop"]["runs_left_in_another_mode"] == 1        # the second crossing: 1 ≠ −1
    assert s["stop"]["runs_failed_by_timing_only"] == 1
    assert not s["targets"]["no_confident_wrong_decision"]


def test_observed_mode_strip_and_study_figure(tmp_path, limited_run):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pkmcross.viz.plotting import observed_mode_strip
    fig, ax = plt.subplots()
    res = limited_run
    observed_mode_strip(ax, res)

    def runs(a):
        return 1 + int(np.count_nonzero(np.diff(a[:res.n_valid])))
    below = (res.sigma[:res.n_valid] < 1).astype(int)
    zones = int(np.count_nonzero(np.diff(below) == 1)) + int(below[0])
    assert zones == 2
    # one band per constant stretch of the plant's and of the observed mode, one per zone
    assert len(ax.collections) == runs(res.assembly_mode) + runs(res.observed_mode) + zones
    assert [t.get_text() for t in ax.get_yticklabels()] == ["observed", "plant assembly"]
    plain = simulate(KKTFiveBar(ROBOT), SingularityCTC(ROBOT, paper_table2(ROBOT), 900, 60),
                     paper_table2(ROBOT), t_end=0.01)
    with pytest.raises(ValueError, match="observer"):
        observed_mode_strip(ax, plain)


@pytest.mark.parametrize("kw, match", [
    (dict(kind="both"), "kind must be 'type2' or 'lpjts'"),
    (dict(rate_hz=0.0), "rate_hz"),
    (dict(window_s=0.005, min_window_s=0.01), "min_window_s"),
    (dict(parameters=("zz99",)), r"\['zz99'\]"),
    (dict(rel=1.5), "rel"),
    (dict(threshold=-1.0), "threshold"),
    (dict(backend="gpu"), "backend"),
    (dict(fit="fast"), "fit must be 'exact', 'recursive' or None, got 'fast'"),
    (dict(backend="numpy", fit="recursive"), "fit='recursive' .* backend='compiled'"),
    (dict(threshold=10.0, relinearize_llr=5.0),
     r"relinearize_llr must be ≥ the threshold \(10\) or inf, got 5.0"),
    (dict(relinearize_tol=0.0), r"relinearize_tol must be > 0, got 0.0"),
    (dict(sensor=TRIAL_SENSOR, noise_std=1e-5), "sensor or noise_std"),
])
def test_bad_observer_settings_are_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        ModeObserver(ROBOT, kw.pop("rate_hz", 1000.0), **kw)


def test_a_relinearize_llr_that_is_not_a_number_is_refused():
    with pytest.raises(TypeError, match="relinearize_llr must be a real number ≥ the threshold"):
        ModeObserver(ROBOT, 1000.0, relinearize_llr="all")


def test_bad_stream_and_simulate_options_are_refused():
    obs = ModeObserver(ROBOT, 1000.0, noise_std=2e-5, backend="numpy")
    qa = ROBOT.igm([0.0, 0.15], ROBOT.working_mode_default)
    with pytest.raises(ValueError, match=r"qa must be a finite \(2,\)"):
        obs.update(0.0, [0.1, 0.2, 0.3], [0, 0], [0, 0])
    with pytest.raises(ValueError, match="tau must be a finite"):
        obs.update(0.0, qa, [0, 0], [np.nan, 0])
    obs.update(0.0, qa, [0, 0], [0, 0])
    with pytest.raises(ValueError, match="1/rate_hz"):
        obs.update(0.0025, qa, [0, 0], [0, 0])
    ref = paper_table2(ROBOT)
    ctrl = SingularityCTC(ROBOT, ref, 900, 60)
    with pytest.raises(ValueError, match="on_failed_crossing must be 'continue' or 'stop', "
                                         "got 'halt'"):
        simulate(KKTFiveBar(ROBOT), ctrl, ref, observer=obs, on_failed_crossing="halt")
    with pytest.raises(ValueError, match="needs an observer"):
        simulate(KKTFiveBar(ROBOT), ctrl, ref, on_failed_crossing="stop")
    with pytest.raises(TypeError, match="observer must have reset"):
        simulate(KKTFiveBar(ROBOT), ctrl, ref, observer=object())
    with pytest.raises(ValueError, match="loop='compiled' cannot host"):
        simulate(KKTFiveBar(ROBOT), ctrl, ref, observer=obs, on_failed_crossing="stop",
                 loop="compiled")
    dgm = SingularityCTC(ROBOT, ref, 900, 60, estimator="dgm")
    if dgm.backend == "compiled":
        with pytest.raises(ValueError, match="backend='numpy'"):
            simulate(KKTFiveBar(ROBOT), dgm, ref, observer=obs)
    with pytest.raises(ValueError, match="built for 1000 Hz but the run's rate_hz is 500"):
        simulate(KKTFiveBar(ROBOT), ctrl, ref, observer=obs, rate_hz=500.0)
    from pkmcross.model import FiveBarDyad
    with pytest.raises(ValueError, match="observer's model is a FiveBarDyad"):
        simulate(KKTFiveBar(ROBOT), ctrl, ref,
                 observer=ModeObserver(FiveBarDyad.lpjts_demo(), 1000.0, noise_std=2e-5))


def _cli(argv):
    from pkmcross.cli import observer_study as cli
    from pkmcross.cli.common import Parser
    p = Parser(prog="pkmcross")
    cli.add_parser(p.add_subparsers(dest="command"))
    args = p.parse_args(argv)
    args._argv = argv
    return cli, args


@pytest.mark.parametrize("argv, match", [
    (["--trials", "0"], r"--trials must be an integer in \[1, 5000\]"),
    (["--seed", "-1"], "--seed must be a non-negative integer"),
    (["--families", "paper-nominal,nope"], "--families must be a comma-separated list"),
    (["--workers", "0"], "--workers"),
])
def test_cli_refuses_bad_flags_before_any_work(tmp_path, argv, match):
    from pkmcross.cli.common import UsageError
    cli, args = _cli(["observer-study", "--out", str(tmp_path / "o"), *argv])
    with pytest.raises(UsageError, match=match):
        cli.run(args)
    assert not (tmp_path / "o").exists()


def test_cli_writes_the_study_and_marks_it_complete(tmp_path, kernels, capsys):
    import json
    out = tmp_path / "study"
    cli, args = _cli(["observer-study", "--out", str(out), "--trials", "1", "--families",
                      "paper-nominal", "--workers", "1", "--no-stop", "--seed", "3"])
    assert cli.run(args) == 0
    data = json.loads((out / "observer_study.json").read_text())
    man = json.loads((out / "manifest.json").read_text())
    assert man["complete"] and set(man["files"]) == {"observer_study.json", "observer_study.png"}
    assert data["seed"] == 3 and data["counts"]["crossings"] == 2
    assert data["confusion_matrix"]["counts"] == [[2, 0, 0], [0, 0, 0]]
    assert data["accuracy"]["correct"] == 2 and data["trials"][0]["family"] == "paper-nominal"
    assert "correct within 50 ms" in capsys.readouterr().out


def test_trial_plan_is_reproducible_and_follows_the_weights():
    from pkmcross.experiments.observer_study import FAMILIES, StudyConfig, plan_trials
    a = plan_trials(StudyConfig(trials=50, seed=4))
    b = plan_trials(StudyConfig(trials=50, seed=4))
    assert a == b and len(a) == 50
    counts = {f: sum(s["family"] == f for s in a) for f in FAMILIES}
    assert counts["paper-strong-error"] == 0               # weight 0: out of the default mix
    w = np.array([FAMILIES[f].weight for f in FAMILIES])
    np.testing.assert_allclose(list(counts.values()), 50 * w / w.sum(), atol=1.0)
    lims = [s["settings"]["torque_limit"] for s in a if s["family"] == "paper-torque-limit"]
    assert all(0.5 <= x <= 0.8 for x in lims) and len(set(lims)) == len(lims)
    assert plan_trials(StudyConfig(trials=50, seed=5)) != a


def test_observer_metrics_on_a_hand_made_record():
    """observer_metrics on arrays made by hand: the plant crosses at sample 100 inside a σ < 1
    zone [90, 110); the observer lags by 3 samples, is undecided from 101 and names the new
    mode from 118 — a delay of 8 ms after the zone, no wrong sample (the lag is accounted
    for) — and the second planned crossing is never decided."""
    from pkmcross.simulation.metrics import observer_metrics
    from pkmcross.simulation.result import Result
    N = 300
    t = np.arange(N) * 1e-3
    z = np.zeros((N, 2))
    truth = np.where(np.arange(N) < 100, 1, -1)
    obs = np.zeros(N, int)
    obs[20:103] = 1                                   # about sample k − 3: still mode +1
    obs[118:200] = -1
    sigma = np.ones(N)
    sigma[90:110] = 0.5
    sigma[240:260] = 0.5
    res = Result(controller="x", status="ok", n_valid=N, t=t, qa=z, qa_dot=z, qa_des=z,
                 qa_dot_des=z, x=z, x_des=z, x_est=z, tau_cmd=z, tau=z, sigma=sigma,
                 sigma_s=sigma, sigma_p=np.ones(N), sigma_sp=np.ones(N),
                 inv_kappa_A=np.ones(N), inv_kappa_Jd=np.ones(N),
                 criterion_residual=np.zeros(N), ctrl_flags=np.zeros(N),
                 crossing_indicator=truth.astype(float), assembly_mode=truth,
                 planned_mode=truth, loop_drift=np.zeros(N), loop_drifts=np.zeros((N, 1)),
                 observed_mode=obs, observer_llr=np.zeros(N), observed_x=np.full((N, 2), 0.1),
                 planned_crossings=[{"t": 0.1, "mode_before": 1, "mode_after": -1},
                                    {"t": 0.25, "mode_before": -1, "mode_after": 1}],
                 config={"control_rate_hz": 1000.0, "observer": {"velocity_halfwidth": 3}})
    m = observer_metrics(res)
    c1, c2 = m["crossings"]
    assert (c1["zone_start_t"], c1["zone_end_t"]) == (0.09, 0.11)
    assert c1["decision_delay"] == pytest.approx(0.008, abs=1e-12)
    assert (c1["observed_mode_after"], c1["true_mode_after"], c1["correct"]) == (-1, -1, True)
    assert c2["decision_delay"] is None and not c2["correct"]
    assert m["confident_wrong_samples"] == 0
    obs[103] = 1                                      # one sample too long: now wrong
    assert observer_metrics(res)["confident_wrong_samples"] == 1


def test_reproduce_stops_a_torque_limited_round_trip_and_says_so(tmp_path, kernels, capsys):
    """The issue's case: the paper's round trip with the torques limited to 0.5 N·m does not
    cross. ``pkmcross reproduce --on-failed-crossing stop`` sees it (observer), stops the
    robot at rest in the observed (unplanned) mode within the limit, reports it in
    metrics.json and Fig. 5, and exits 1 (the singular controller failed). (Without the
    flag nothing is stopped: test_observer_decides_a_success_and_a_failure_within_50_ms.)

    At 500 Hz, not the default 1 kHz: what is checked is the command's stop path (flag,
    observer, brake, report, exit status), which needs a rate at which the loop tracks and
    the observer decides — at 500 Hz it stops as at 1 kHz (t = 0.400 s against 0.399 s; with
    the dgm estimator 0.356 against 0.352 s), in a third less time (the observer's work
    grows with the square of the rate, the interpreted loop's with the rate)."""
    import json

    from pkmcross.cli import main
    d = tmp_path / "stop"
    rc = main(["reproduce", "--controller", "singular", "--no-gif", "--torque-limit", "0.5",
               "--on-failed-crossing", "stop", "--rate", "500", "--out", str(d)])
    out = capsys.readouterr().out
    assert rc == 1 and "stopped at t =" in out
    m = json.loads((d / "metrics.json").read_text())["controllers"]["singular"]
    st = m["stop"]
    assert m["status"] == "stopped"
    assert st["observed_mode"] == 1 and st["planned_mode"] == -1     # it never crossed
    assert st["at_rest"] and st["in_observed_mode"] and st["within_torque_limit"]
    assert m["observer"]["crossings"][0]["observed_mode_after"] == 1
    header = (d / "timeseries_singular.csv").read_text().splitlines()[0].split(",")
    assert "observed_mode" in header and "observer_llr" in header
    # the encoder-only estimator follows the observer; with 39° of tracking error the branch
    # nearest the planned pose is not the robot's, but the mode is as planned until the
    # crossing: no stop before it, a stop in the unplanned mode after it
    d3 = tmp_path / "dgm"
    assert main(["reproduce", "--controller", "singular", "--no-gif", "--torque-limit", "0.5",
                 "--estimator", "dgm", "--on-failed-crossing", "stop", "--rate", "500",
                 "--out", str(d3)]) == 1
    m3 = json.loads((d3 / "metrics.json").read_text())
    st3 = m3["controllers"]["singular"]["stop"]
    assert st3["t"] > m3["reference_crossings"][0]["t_s"]
    assert (st3["observed_mode"], st3["planned_mode"]) == (1, -1) and st3["at_rest"]


def test_robot_sigma_is_zero_on_the_locus_and_one_far_from_it():
    """robot_sigma (σ at the plant's own pose, eq. 39's blend of 1/κ(A)) against independent
    values: 0 at the paper's crossing point S (det A = 0 there, to the 1e-12 the preset is
    built to), 1 at a regular pose (x = 0, y = 0.14 m), and in between on the way to S,
    where 1/κ(A) is recomputed from a central finite difference of the loop closures
    (A = ∂closure/∂x, rows |r_i| − l_i) and numpy's SVD."""
    from pkmcross.model import FiveBar
    from pkmcross.reference import paper_table2
    from pkmcross.simulation.metrics import robot_sigma
    from pkmcross.simulation.result import Result
    fb = FiveBar.ls2n()
    ref = paper_table2(fb)
    S = np.asarray(ref.crossings[0].point, float)
    far = np.array([0.0, 0.14])
    mid = np.asarray(ref.cartesian(0.3)[0], float)      # 48 ms before the crossing
    xs = np.array([far, S, mid])
    qas = np.array([fb.igm(x, ref.working_mode) for x in xs])
    N = len(xs)
    z, one = np.zeros((N, 2)), np.ones(N)
    res = Result(controller="x", status="ok", n_valid=N, t=np.arange(N, dtype=float), qa=qas,
                 qa_dot=z, qa_des=qas, qa_dot_des=z, x=xs, x_des=xs, x_est=xs, tau_cmd=z,
                 tau=z, sigma=one, sigma_s=one, sigma_p=one, sigma_sp=one, inv_kappa_A=one,
                 inv_kappa_Jd=one, criterion_residual=np.zeros(N), ctrl_flags=np.zeros(N),
                 crossing_indicator=one, assembly_mode=np.ones(N, int),
                 planned_mode=np.ones(N, int), loop_drift=np.zeros(N),
                 loop_drifts=np.zeros((N, 1)))
    eps = 0.1
    sig = robot_sigma(res, fb, "type2", eps)
    assert sig[0] == 1.0
    assert sig[1] == pytest.approx(0.0, abs=1e-9)
    qd = fb.passive(mid, qas[2])
    h = 1e-7
    A = np.column_stack([(fb.closures(mid + h * e, qas[2], qd)[0]
                          - fb.closures(mid - h * e, qas[2], qd)[0]) / (2 * h)
                         for e in np.eye(2)])
    s = np.linalg.svd(A, compute_uv=False)
    expected = min(1.0, max(0.0, s[-1] / s[0] / eps - 1.0))
    assert 0.05 < expected < 0.95                          # a point inside the blend
    assert sig[2] == pytest.approx(expected, abs=1e-6)


def test_three_rpr_observer_names_the_branch_among_more_than_two(kernels):
    """The 3-RPR (up to six DGM branches, several per sign of det A): on its first crossing
    under the trial sensor (1 µm scale) and ±10 % plant error the observer decides the
    plant's own branch after the zone — checked branch by branch, not only by the sign
    label — with no confident wrong sample on the way. The run ends before the second
    planned crossing: that one must not cut the first one's scoring short."""
    from pkmcross.experiments.cases import (CASES, ExperimentConfig, case_model_and_reference,
                                            make_controller, make_observer, make_plant,
                                            perturbed_plant_params, plant_params, trial_sensor)
    from pkmcross.simulation import simulate
    cfg = ExperimentConfig(case="rpr-crossing")
    model, ref = case_model_and_reference(cfg)
    rng = np.random.default_rng(7)
    pert, _ = perturbed_plant_params(model, rng, 0.1, CASES[cfg.case].trial_parameters)
    sensor = trial_sensor(cfg.case)
    t_end = ref.crossings[0].t_s + 0.25
    res = simulate(make_plant(plant_params(model, cfg, base=pert), cfg),
                   make_controller("singular", model, ref, cfg), ref, sensor=sensor,
                   t_end=t_end, rng=rng, observer=make_observer(model, ref, cfg, sensor))
    assert len(model.dgm_branches(res.qa[0])) > 2
    om = res.metrics["observer"]
    c = om["crossings"][0]
    assert c["correct"] and c["observed_mode_after"] == c["true_mode_after"] == 1
    assert c["decision_delay"] <= 0.05
    assert om["confident_wrong_samples"] == 0


def test_cli_interrupt_ends_the_workers_at_once_and_marks_the_study(tmp_path, kernels):
    """Ctrl-C (SIGINT to the process group, as a terminal sends it) during the trials: exit
    130 with one line and no worker traceback, the worker processes gone at once (not after
    their current trials), the directory marked incomplete."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time
    d = tmp_path / "study"
    p = subprocess.Popen([sys.executable, "-m", "pkmcross.cli", "observer-study", "--out",
                          str(d), "--trials", "40", "--workers", "2"], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True,
                         env={**os.environ, "MPLBACKEND": "Agg"})
    try:
        stage = wait_for_stage(p, d, "simulating", 60)
        assert p.poll() is None and stage == "simulating", "the study did not start"
        time.sleep(1.0)                                  # the workers are in their trials
        t0 = time.monotonic()
        os.killpg(p.pid, signal.SIGINT)
        out, err = p.communicate(timeout=60)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("pkmcross observer-study: interrupted;")
    assert took < 2.0, took           # a trial with its stop run takes 1–3 s
    m = json.loads((d / "manifest.json").read_text())
    assert m["complete"] is False and m["status"] == "interrupted"
    assert not (d / "observer_study.json").exists()


def test_observer_inv_kappa_is_the_plants_from_the_encoders_alone(limited_run):
    """The observer's 1/κ at the measured joints (what "still singular" reads) is the
    plant's own 1/κ(A) (weighted) at the sample the reading is about — the DGM of the noisy
    encoders against the plant's true pose, an independent computation — to 2e-3 where the
    robot is regular; and near_singular(ε) is on inside each σ < 1 zone of the plant."""
    from pkmcross.model.mechanism import inv_cond
    from pkmcross.simulation.metrics import robot_sigma, singular_zones
    res = limited_run
    model, _ = case_model_and_reference(ExperimentConfig(torque_limit=0.7))
    D = res.config["observer"]["velocity_halfwidth"]
    n = res.n_valid
    oik = res.observed_inv_kappa[:n]
    ks = np.arange(D + 50, n, 37)
    truth = np.array([inv_cond(model.first_order(res.x[k - D], res.qa[k - D],
                                                 model.passive(res.x[k - D], res.qa[k - D]))[0]
                               / model.x_weights) for k in ks])
    regular = truth > 0.3
    assert regular.sum() > 20
    np.testing.assert_allclose(oik[ks][regular], truth[regular], atol=2e-3)
    rs = robot_sigma(res, model, "type2", 0.1)
    for z0, z1 in singular_zones(res, model, "type2", sig=rs):
        k = (z0 + z1) // 2 + D
        assert oik[k] < 0.2, (k, oik[k])          # ε = 0.1: σ < 1 ⇔ 1/κ < 2ε


def test_third_verdict_still_singular_is_scored_against_the_plant(limited_run):
    """The verdict standing 50 ms after the planned zone: on limited_run both crossings are
    named in time ("mode"). Made undecided after the first zone (observed_mode 0 for 80 ms)
    with the encoders saying "singular" (observed 1/κ 0): "still singular" — correct when the
    plant really lingers on the locus (its pose replaced by the one where it crossed), not
    when it has left (the pose as recorded); with the encoders saying "regular": undecided,
    not correct."""
    import dataclasses
    from pkmcross.simulation.metrics import observer_metrics
    res = limited_run
    model, _ = case_model_and_reference(ExperimentConfig(torque_limit=0.7))
    om = res.metrics["observer"]["crossings"]
    assert [c["verdict"] for c in om] == ["mode", "mode"]
    assert all(c["verdict_correct"] for c in om)
    n = res.n_valid
    z1 = int(np.searchsorted(res.t[:n], om[0]["zone_end_t"]))
    obs = res.observed_mode.copy()
    obs[z1:z1 + 80] = 0
    oik = res.observed_inv_kappa.copy()
    oik[z1:z1 + 80] = 0.0
    left = dataclasses.replace(res, observed_mode=obs, observed_inv_kappa=oik)
    c = observer_metrics(left, model)["crossings"][0]
    assert c["verdict"] == "still singular" and not c["verdict_correct"]
    kc = int(np.searchsorted(res.t[:n], res.crossings[0].t))     # the plant on the locus
    x, qa, qd = res.x.copy(), res.qa.copy(), res.qd
    x[z1 - 5:z1 + 80], qa[z1 - 5:z1 + 80] = res.x[kc], res.qa[kc]
    lingers = dataclasses.replace(left, x=x, qa=qa)
    c = observer_metrics(lingers, model)["crossings"][0]
    assert c["verdict"] == "still singular" and c["verdict_correct"]
    assert c["verdict_delay"] == pytest.approx(0.003, abs=1e-12)   # from z1 + the lag
    oik[z1:z1 + 80] = 1.0
    c = observer_metrics(dataclasses.replace(lingers, observed_inv_kappa=oik),
                         model)["crossings"][0]
    assert c["verdict"] == "mode" and c["verdict_delay"] >= 0.08 and not c["verdict_correct"]


def test_summary_counts_the_three_verdicts_and_the_strict_score():
    """summarise() on hand-made crossings: a "still singular" verdict on a crossing that then
    succeeded late is correct (scored against the plant) but not strictly (the issue's
    wording: correct only when the crossing failed); the type 2 targets count both."""
    from pkmcross.experiments.observer_study import summarise

    def c(success, verdict, ok):
        return {"t_planned": 0.35, "success": success, "zone_end_t": 0.4,
                "decision_delay": 0.01 if verdict == "mode" else None,
                "observed_mode_after": -1 if verdict == "mode" else 0, "true_mode_after": -1,
                "planned_mode_after": -1, "correct": verdict == "mode" and ok,
                "robot_zone_end_t": 0.4, "decision_delay_after_robot_zone": None,
                "correct_after_robot_zone": False, "mode_at_segment_end": -1,
                "crossed": success, "observed_crossed": None, "confident_wrong_samples": 0,
                "verdict": verdict, "verdict_delay": 0.003, "verdict_correct": ok}
    rows = [{"index": 0, "family": "paper-criterion", "case": "paper-table2",
             "crossings": [c(True, "mode", True), c(True, "still singular", True)],
             "confident_wrong_samples": 0, "stop": None, "would_stop_t": None},
            {"index": 1, "family": "paper-criterion", "case": "paper-table2",
             "crossings": [c(False, "still singular", True), c(False, "undecided", False)],
             "confident_wrong_samples": 0, "stop": None, "would_stop_t": None}]
    v = summarise(rows)["three_verdicts"]["type2"]
    assert (v["correct"], v["strict_correct"], v["of"]) == (3, 2, 4)
    assert (v["still_singular"], v["still_singular_then_succeeded"], v["undecided"]) == (2, 1, 1)
    assert (v["succeeded"], v["failed"]) == (2, 2)


def test_a_fit_started_at_its_solution_stays_there_in_both_paths(kernels):
    """window_fit's delta0 (the observer starts each fit from its chain's previous estimate),
    on a window of a recorded closed-loop stream (±10 % plant error) through the first
    crossing's approach: from the converged δ* one step keeps the converged cost, where one
    step from δ = 0 does not reach it; the compiled twin starts where it is told, too."""
    from pkmcross.observer import observer_nb as OK
    model, names, kind, t, qm, vm, tp = _recorded_stream("paper-table2", 0, 0.3)
    obs = ModeObserver(model, 1000.0, sensor=TRIAL_SENSOR, parameters=names, backend="compiled",
                       window_s=0.1)
    for k in range(len(t)):
        obs.update(t[k], qm[k], vm[k], tp[k])
    L = int(obs._chain_lengths()[0])
    assert L >= 40
    q, tau, M0, h0, F0, Mk, hk, Fk, amb = obs._gather(0, L)
    args = (q, tau, M0, h0, F0, Mk, hk, Fk, amb, obs.T, obs.sigma, obs.s_prior)
    c_conv, d_conv, _ = window_fit(*args, steps=12)
    assert np.max(np.abs(d_conv)) > 0.01                     # a fit that moves δ
    c_one, _, _ = window_fit(*args, steps=1)
    c_warm, d_warm, _ = window_fit(*args, steps=1, delta0=d_conv)
    assert c_one > c_conv + 1.0                              # one step from 0 falls short
    # within the stopping rule's tolerance: δ within GN_TOL, the cost within 0.01
    assert abs(c_warm - c_conv) < 0.01
    np.testing.assert_allclose(d_warm, d_conv, atol=GN_TOL)
    for d0 in (d_conv, 0.5 * d_conv):
        for steps in (1, 4):
            c_np, _, _ = window_fit(*args, steps=steps, delta0=d0)
            c_nb, _ = OK.fit_window(*args, steps=steps, delta0=d0)
            np.testing.assert_allclose(c_nb, c_np, rtol=RTOL_TWIN)


def test_both_paths_stop_their_steps_by_the_same_rules(kernels):
    """From starts scattered about the converged δ of a recorded window (some steps end on
    GN_TOL, some on the step count), the numpy and compiled fits take
    the same steps: equal costs."""
    from pkmcross.observer import observer_nb as OK
    model, names, kind, t, qm, vm, tp = _recorded_stream("paper-table2", 0, 0.3)
    obs = ModeObserver(model, 1000.0, sensor=TRIAL_SENSOR, parameters=names, backend="compiled",
                       window_s=0.1)
    for k in range(len(t)):
        obs.update(t[k], qm[k], vm[k], tp[k])
    L = int(obs._chain_lengths()[0])
    q, tau, M0, h0, F0, Mk, hk, Fk, amb = obs._gather(0, L)
    args = (q, tau, M0, h0, F0, Mk, hk, Fk, amb, obs.T, obs.sigma, obs.s_prior)
    _, d_conv, _ = window_fit(*args, steps=12)
    rng = np.random.default_rng(5)
    p = len(d_conv)
    for scale in (0.005, 0.02, 0.05, 0.1, 0.2):
        for _ in range(4):
            d0 = d_conv + scale * rng.normal(size=p)
            c_np, _, _ = window_fit(*args, steps=4, delta0=d0)
            c_nb, _ = OK.fit_window(*args, steps=4, delta0=d0)
            np.testing.assert_allclose(c_nb, c_np, rtol=RTOL_TWIN)


# ---- the recursive fits (issue 25, item 3) ---------------------------------------------------

#: the recursive fit's closed form (normal equations from running sums, Cholesky) against the
#: numpy reference's QR of the same linearised window: rounding of sums over ≤ 2 windows,
#: squared by the normal equations (2e-7 of a wrong branch's cost of 2·10⁵ on this stream)
RTOL_RECURSIVE = 1e-6
#: … and its parameter errors (relative errors, dimensionless; 3e-7 on a wrong branch fitted
#: at δ = −2.9)
ATOL_RECURSIVE_DELTA = 1e-6
#: the linearised statistic against the exact Gauss–Newton one where the hypothesis explains
#: the data: the intervals are relinearised within GN_TOL of the fitted δ, so the model
#: error is of order GN_TOL² (cost units: twice the LLR's)
ATOL_LINEARISED_COST = 0.1


def _recursive_window(obs, a, L):
    """(cost, δ, n_nuisance) of the compiled recursive fit of hypothesis a over L intervals
    (recursive_nb._solve on the observer's running sums, no relinearisation), and the
    numpy reference's linearised_window_fit on the same intervals' terms."""
    from pkmcross.observer import recursive_nb as RK
    sl, hy = np.empty(L + 2, np.int64), np.empty(L + 2, np.int64)
    RK.chain_slots(obs._rec, obs._R, obs.LINK, a, L, sl, hy)
    c = RK._pick(obs._rec, obs._R, obs.ORG, sl[L], hy[L], obs._rec - L)
    est = np.empty(len(obs.parameters))
    cost, nn, _ = RK._solve(obs._rec, L, sl, hy, c, obs.AMB, obs.UI, obs.ACC, obs.ORG,
                            obs.sigma, obs.s_prior, est)
    w, h = sl[:L + 1], hy[:L + 1]
    ref = linearised_window_fit(obs.Q[w], obs.AS[w[1:], h[1:]], obs.AE[w[1:], h[1:]],
                                obs.DAS[w[1:], h[1:]], obs.DAE[w[1:], h[1:]],
                                obs.LIN[w[1:], h[1:]], obs.M0[w, h], obs.AMB[w[1:]], obs.T,
                                obs.sigma, obs.s_prior)
    return (cost, est, nn), ref


def test_recursive_fit_is_the_linearised_window_fit_and_the_exact_one_to_gn_tol(kernels):
    """On a recorded round trip (±10 % plant error), at samples before, between and after the
    crossings — windows of 150 intervals with and without friction impulses, and one
    restarted after the crossing — the compiled fit from running sums equals the numpy
    reference fitted from the window's columns (QR), cost and δ; and where the hypothesis
    explains the data, the exact Gauss–Newton fit of the model itself (window_fit run to
    convergence: an independent computation of the dynamics at δ) to GN_TOL²."""
    model, names, kind, t, qm, vm, tp = _recorded_stream("paper-table2", 0, 0.6)
    obs = ModeObserver(model, 1000.0, sensor=TRIAL_SENSOR, parameters=names,
                       backend="compiled", window_s=0.15, fit="recursive")
    checked, impulses, explained = 0, 0, 0
    for k in range(len(t)):
        obs.update(t[k], qm[k], vm[k], tp[k])
        if k not in (200, 330, 420, 560):
            continue
        L = int(min(obs._chain_lengths()))
        assert L >= 40
        for a in range(int(obs.NH[obs._rec % obs._R])):
            (cost, delta, nn), (c_ref, d_ref, nn_ref) = _recursive_window(obs, a, L)
            assert nn == nn_ref
            np.testing.assert_allclose(cost, c_ref, rtol=RTOL_RECURSIVE)
            np.testing.assert_allclose(delta, d_ref, atol=ATOL_RECURSIVE_DELTA)
            checked += 1
            impulses += nn > 2 * model.n_dof
            dof = model.n_dof * (L + 1) - nn - len(names)
            if cost / dof < 2.0:
                c_ex, d_ex, _ = window_fit(*obs._gather(a, L), obs.T, obs.sigma, obs.s_prior,
                                           steps=12)
                assert abs(cost - c_ex) < ATOL_LINEARISED_COST
                np.testing.assert_allclose(delta, d_ex, atol=GN_TOL)
                explained += 1
    assert checked == 8 and impulses >= 2 and explained == 4


def test_recursive_observer_decides_as_the_exact_one(kernels):
    """The compiled observer with its recursive fits against the exact Gauss–Newton fits on
    the benchmark's two recorded streams (the round trip, the LPJTS demo): every decision the
    same, and every LLR below 100 within 0.05 (the order of GN_TOL² the relinearisation
    leaves; the decisions need 10)."""
    for case, window_s, t_end in (("paper-table2", 0.15, 0.9), ("lpjts-demo", 0.25, 1.2)):
        model, names, kind, t, qm, vm, tp = _recorded_stream(case, 0, t_end)
        out = {}
        for fit in ("exact", "recursive"):
            obs = ModeObserver(model, 1000.0, kind=kind, sensor=TRIAL_SENSOR,
                               parameters=names, backend="compiled", window_s=window_s,
                               fit=fit)
            out[fit] = [obs.update(t[k], qm[k], vm[k], tp[k]) for k in range(len(t))]
        ex, rc = out["exact"], out["recursive"]
        assert [(d.decided, d.mode) for d in ex] == [(d.decided, d.mode) for d in rc]
        # whether a decision is carried (held) or fresh may differ where the refits are
        # skipped on one side only (a wrong branch's LLR above skip_llr on one side)
        assert sum(a.held != b.held for a, b in zip(ex, rc)) <= 0.01 * len(t)
        la, lb = np.array([d.llr for d in ex]), np.array([d.llr for d in rc])
        low = (np.abs(la) < 100) & (la != 0)
        assert low.sum() > 50
        assert np.max(np.abs(la - lb)[low]) < 0.05
        assert sum(d.decided for d in ex) > 100


@pytest.mark.parametrize("case", ["paper-table2", "lpjts-demo"])
def test_the_default_relinearisation_tolerance_decides_as_the_exact_fits_tolerance(kernels,
                                                                                   case):
    """The recursive fits relinearise a window where an interval is more than
    relinearize_tol (default 2 × GN_TOL) from the fitted δ: on both bench streams the
    observer decides as with GN_TOL itself — the same decision and mode at every sample,
    LLRs within 10 % where above 1 (measured here 1.5 % and 4.3 %) — and the tolerance
    reaches the kernel (the LLRs are not the same bit for bit)."""
    from pkmcross.experiments.cases import case_model_and_reference, make_observer
    cfg = ExperimentConfig(case=case)
    model, ref = case_model_and_reference(cfg)
    _, _, _, t, qm, vm, tp = recorded_stream(case, 0)
    default = make_observer(model, ref, cfg)
    tight = make_observer(model, ref, cfg, settings=dict(relinearize_tol=GN_TOL))
    assert default.relinearize_tol == 2 * GN_TOL and default.fit == "recursive"
    la, lb = [], []
    for k in range(len(t)):
        a = default.update(t[k], qm[k], vm[k], tp[k])
        b = tight.update(t[k], qm[k], vm[k], tp[k])
        assert (a.decided, a.mode) == (b.decided, b.mode), a.t
        la.append(a.llr)
        lb.append(b.llr)
    la, lb = np.array(la), np.array(lb)
    big = np.abs(lb) > 1
    assert big.sum() > len(t) // 2
    np.testing.assert_allclose(la[big], lb[big], rtol=0.1)
    assert np.any(la != lb)


def test_a_pairs_worse_fit_is_left_unrelinearised_only_when_it_trails_by_relinearize_llr(
        kernels):
    """The pairwise statistic with relinearize_llr = 1000 against the same state evaluated with
    every fit relinearised (inf) and with each fit's first closed-form solve alone (rfit
    lazy): the better fit is the fully relinearised one, bit for bit; the worse one is its
    first solve where that trails the better by an LLR of at least 1000 and the fully
    relinearised one otherwise — at samples across a recorded round trip, both cases met."""
    from pkmcross.observer import observer_nb as OK, recursive_nb as RK
    model, names, kind, t, qm, vm, tp = _recorded_stream("paper-table2", 0, 0.9)
    lazy = 1000.0             # (the default's 100 is not reached by a fit to relinearise here)
    obs = ModeObserver(model, 1000.0, sensor=TRIAL_SENSOR, parameters=names,
                       backend="compiled", window_s=0.15, fit="recursive",
                       relinearize_llr=lazy)
    n, p = model.n_dof, len(names)
    kept = relinearised = 0
    for k in range(len(t)):
        obs.update(t[k], qm[k], vm[k], tp[k])
        if k < 150 or int(obs.NH[obs._rec % obs._R]) != 2:
            continue
        snap = [b.copy() for b in (obs._fb, obs._ib, obs._bb)]

        def restore():
            for b, v in zip((obs._fb, obs._ib, obs._bb), snap):
                b[:] = v

        out = {}
        for value in (np.inf, lazy):
            restore()
            obs._prm[OK.PRM_LAZY] = value
            out[value] = OK.pairwise_llr(obs)
        restore()
        obs._prm[OK.PRM_LAZY] = lazy
        L = int(out[lazy][1][0, 1])
        if L < obs.min_window:
            continue
        first = []
        for a in range(2):
            c, nn, _, _ = RK.rfit(obs._rec, obs._R, obs.LINK, obs.AMB, obs.Q, obs.V, obs.TAU,
                                  obs.M0, obs.H0, obs.F0, obs.MK, obs.HK, obs.FK, obs.AS,
                                  obs.AE, obs.DAS, obs.DAE, obs.LIN, obs.ACC, obs.ORG, obs.UI,
                                  a, L,
                                  obs.T, obs.sigma, obs.s_prior, obs.steps, OK.GN_TOL,
                                  np.empty(p), True, False)
            first.append((c, nn))
        restore()
        if min(first[0][0], first[1][0]) < 0:
            continue                          # fitted the exact way: nothing to exempt
        dof = max(1, n * (L + 1) - max(first[0][1], first[1][1]) - p)
        fit_inf, fit_lazy = out[np.inf][2], out[lazy][2]
        lo = 0 if first[0][0] <= first[1][0] else 1
        hi = 1 - lo
        assert fit_lazy[lo, hi] == fit_inf[lo, hi]
        phi = max(1.0, fit_lazy[lo, hi])
        if 0.5 * (first[hi][0] - fit_lazy[lo, hi] * dof) / phi >= lazy:
            assert fit_lazy[hi, lo] == first[hi][0] / dof
            kept += fit_lazy[hi, lo] != fit_inf[hi, lo]
        else:
            assert fit_lazy[hi, lo] == fit_inf[hi, lo]
            relinearised += first[hi][0] / dof != fit_inf[hi, lo]
    assert kept >= 100 and relinearised >= 5


def test_a_window_at_rest_is_fitted_the_exact_way_and_keeps_the_exact_verdicts(kernels):
    """A torque-limited round trip of the type 2 study (seed 31, trial 64) that comes to rest
    next to the locus: there a window holds a friction impulse in every interval, whose
    columns are so nearly collinear that the closed form cannot resolve the residual (it
    returned 0 where the QR reference gives 28); such windows are fitted the exact way, and
    the observer's mode sequence is the exact observer's, sample for sample (with the
    residual trusted regardless: 111 confidently wrong samples)."""
    from pkmcross.experiments.cases import OBSERVER_SETTINGS
    from pkmcross.experiments.observer_study import StudyConfig, plan_trials, simulate_trial
    spec = plan_trials(StudyConfig(
        trials=280, seed=31, families=("paper-nominal", "paper-torque-limit", "paper-slow",
                                       "paper-criterion", "rpr-crossing")))[64]
    assert spec["family"] == "paper-torque-limit"
    modes = {fit: simulate_trial(spec, observer_settings=dict(OBSERVER_SETTINGS, fit=fit))
             for fit in ("exact", "recursive")}
    ex, rc = modes["exact"], modes["recursive"]
    n = ex.n_valid
    assert rc.n_valid == n
    np.testing.assert_array_equal(rc.observed_mode[:n], ex.observed_mode[:n])
    assert np.any(ex.observed_mode[:n] != 0)
