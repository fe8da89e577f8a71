"""The singularity-robust LQR (Bordalba, Porta, Ros 2018) as a peer controller.

Every test that builds an LQR uses the compiled KKT plant (the linearisation integrates
it), so it asks for the ``kernels`` fixture. The controllers are built once per module:
the paper's round trip (1401 samples), its first 0.25 s, the snapped reference up to
0.4 s (the first crossing exactly on the type 2 locus) and the 3-RPR's way out.
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pkmcross import FiveBar, InputTypeError, NumericalError, PkmcrossError
from pkmcross.control import FLAG_TORQUE_LIMIT, SingularityCTC
from pkmcross.control.diagnostics import Diagnostics
from pkmcross.control.lqr import SingularityLQR, procrustes
from pkmcross.experiments.cases import ExperimentConfig, plant_params
from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.plants import KKTFiveBar, KKTPlant, PinocchioFiveBar
from pkmcross.reference import paper_table2, rpr_crossing
from pkmcross.simulation import simulate

ROBOT = FiveBar.ls2n()
RATE = 1000.0


@pytest.fixture(scope="module")
def ref():
    """The paper's Table 2 round trip (a fixture, not built at import: ~0.2 s in every
    xdist worker at collection)."""
    return paper_table2(ROBOT)


@pytest.fixture(scope="module")
def lqr(kernels, ref):
    """The LQR on the paper's round trip (desired estimator, the defaults)."""
    return SingularityLQR(ROBOT, ref, rate_hz=RATE)


@pytest.fixture(scope="module")
def snapped(kernels):
    """The snapped Table 2 reference (S exactly on the locus) up to 0.4 s, both estimators."""
    ref = paper_table2(ROBOT, snap=True)
    c = SingularityLQR(ROBOT, ref, horizon=0.4)
    cd = SingularityLQR(ROBOT, ref, horizon=0.4, estimator="dgm", table=c.table)
    return ref, c, cd


def _k(t):
    return int(round(t * RATE))


@pytest.mark.parametrize("where", ["regular", "crossing"])
def test_period_map_linearisation_is_second_order(lqr, ref, where):
    """y_{k+1} = A_k y + B_k δu + d_k to second order: the model's one-period map from
    chart_inverse(k, h·y) under u*_k + h·δu differs from the linear prediction by O(h²)
    (halving h divides the error by 4 ± 1), at a regular sample and at the crossing."""
    k = 150 if where == "regular" else _k(ref.crossings[0].t_s)
    rng = np.random.default_rng(3)
    y0 = rng.normal(size=4)
    y0 *= 0.5 / np.linalg.norm(y0)
    du0 = 0.5 * lqr.torque_scale * rng.normal(size=2)
    errs = []
    for h in (0.2, 0.1, 0.05):
        y1 = lqr.period_map(k, h * y0, h * du0)
        pred = lqr.A[k] @ (h * y0) + lqr.B[k] @ (h * du0) + lqr.d[k]
        errs.append(np.linalg.norm(y1 - pred))
    # the step itself moves y by ~h·|A y|: the error is a small fraction of it
    assert errs[0] < 0.05 * 0.2 * np.linalg.norm(lqr.A[k] @ y0)
    for a, b in zip(errs, errs[1:]):
        assert 3.0 < a / b < 5.0, errs


def test_tangent_bases_span_the_kernel_and_are_continuous(lqr, ref):
    """U_k spans ker F_z(z*_k) (F_z by central differences of F = [closures; C q̇], so an
    independent check of the polarisation for G), is orthonormal in the Bryson-scaled
    coordinates, and moves continuously along the trajectory (Procrustes)."""
    for k in (0, 200, _k(ref.crossings[0].t_s), 700, _k(ref.crossings[1].t_s)):
        z = lqr.gains(k)[3]
        F0 = lqr.constraint(z)
        assert np.max(np.abs(F0)) < 1e-10
        for j in range(4):
            v = lqr._Uphys[k][:, j]
            h = 1e-6
            dF = (lqr.constraint(z + h * v) - lqr.constraint(z - h * v)) / (2 * h)
            np.testing.assert_allclose(dF, 0.0, rtol=0, atol=1e-7 * max(1.0, np.abs(v).max()))
        np.testing.assert_allclose(lqr._Ut[k].T @ lqr._Ut[k], np.eye(4), rtol=0, atol=1e-12)
    jumps = np.linalg.norm(np.diff(lqr._Ut, axis=0), axis=(1, 2))
    assert jumps.max() < 0.05, jumps.max()
    # Procrustes: of all orthonormal bases of a span, the one nearest the target
    rng = np.random.default_rng(0)
    V = np.linalg.qr(rng.normal(size=(6, 3)))[0]
    target = V @ np.linalg.qr(rng.normal(size=(3, 3)))[0] + 1e-3 * rng.normal(size=(6, 3))
    best = np.linalg.norm(procrustes(V, target) - target)
    for _ in range(20):
        Rr = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        assert best <= np.linalg.norm(V @ Rr - target) + 1e-12


def test_linearised_closed_loop_is_stable_and_cost_bounded(lqr):
    """Along the whole round trip the linearised closed loop contracts: the spectral radius
    of Π(A_k − B_k K_k) over every 100-sample window (both crossings included) is < 0.5,
    and the Riccati cost-to-go stays within 10× the terminal (DARE) cost."""
    N = lqr.N
    for k0 in range(0, N - 100, 50):
        Phi = np.eye(4)
        for k in range(k0, k0 + 100):
            Phi = (lqr.A[k] - lqr.B[k] @ lqr.K[k]) @ Phi
        rho = np.max(np.abs(np.linalg.eigvals(Phi)))
        assert rho < 0.5, (k0, rho)
    top = np.linalg.eigvalsh(lqr.cost_to_go).max(axis=1)
    assert np.all(np.isfinite(top))
    assert top.max() < 10 * top[-1], (top.max(), top[-1])


#: the largest |τ| at the exact singular states below: 2.42 N·m measured, about twice that
LQR_SINGULAR_TAU_BOUND = 5.0           # 2.42 N·m measured


def test_finite_bounded_gains_and_torques_at_exact_singular_states(snapped):
    """On the snapped reference the crossing sample is exactly singular (1/κ(A) < 1e-12):
    the tables there are finite, the gains no larger than in the regular zone, u* within
    the paper's torque range; a step at that instant with the DGM estimator, from readings
    on the type 2 locus near S (nearest_singular), returns finite torques."""
    ref, c, cd = snapped
    k = _k(ref.crossings[0].t_s)
    assert c._ikA[k] < 1e-12
    for arr in (c.table_rows(), cd.table_rows(), c.A, c.B, c.d, c.cost_to_go):
        assert np.all(np.isfinite(arr))
    Kmax = np.abs(c.K).max(axis=(1, 2))
    assert Kmax[k - 5:k + 6].max() <= Kmax[:200].max()
    assert np.abs(c.u_star[k - 20:k + 21]).max() < 1.0
    assert np.abs(c.u_star).max() < 3.0
    t = float(c.times()[k])
    rng = np.random.default_rng(5)
    S = ref.crossings[0].point
    worst = 0.0
    for _ in range(5):
        xs, _ = ROBOT.nearest_singular(S + rng.normal(size=2) * 2e-3, ROBOT.working_mode_default)
        qa = ROBOT.igm(xs, ROBOT.working_mode_default)
        for ctrl in (c, cd):
            ctrl.reset()
            tau, diag = ctrl.step_diag(t, qa, rng.normal(size=2) * 0.5)
            assert np.all(np.isfinite(tau)) and np.all(np.isfinite(diag.y))
            worst = max(worst, float(np.abs(tau).max()))
    print(f"\nlargest |tau| at the exact singular states: {worst:.3g} N·m")
    # bound: twice the largest measured here (see the print), not the 100 N·m it once was
    assert worst < LQR_SINGULAR_TAU_BOUND, worst


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(dq=st.lists(st.floats(-0.05, 0.05), min_size=2, max_size=2),
       w=st.lists(st.floats(-5, 5), min_size=2, max_size=2))
def test_dgm_step_never_non_finite_near_the_crossing(snapped, dq, w):
    """Whatever the reading near the singular instant (including ones the DGM cannot
    assemble), the DGM-estimated LQR step returns finite torques."""
    ref, _, cd = snapped
    k = _k(ref.crossings[0].t_s)
    cd.reset()
    tau = cd.step(float(cd.times()[k]), cd.gains(k)[3][:2] + np.asarray(dq), np.asarray(w))
    assert np.all(np.isfinite(tau))


def test_regular_motion_tracks_like_the_ctc(kernels, ref):
    """On the first 0.25 s of Table 2 (one aspect, 1/κ(A) ≥ 0.33 > 2ε) the LQR tracks like the
    paper's CTC (ω = 30 rad/s) on the nominal KKT plant: peak joint errors within 1.25× of
    the CTC's (both ≈ 2e-4 rad) and the two runs' joints within 5e-4 rad."""
    c = SingularityLQR(ROBOT, ref, horizon=0.25)
    assert c._ikA.min() > 0.3          # σ = 1: the CTC is the classical model here
    ctc = SingularityCTC(ROBOT, ref, kp=900.0, kd=60.0)
    r1 = simulate(KKTFiveBar(ROBOT), c, ref, t_end=0.25)
    r2 = simulate(KKTFiveBar(ROBOT), ctc, ref, t_end=0.25)
    e1, e2 = np.max(r1.metrics["peak_error"]), np.max(r2.metrics["peak_error"])
    assert r1.status == "ok" and e1 <= 1.25 * e2, (e1, e2)
    assert np.abs(r1.qa - r2.qa).max() < 5e-4


@pytest.mark.parametrize("plant", ["kkt", "pinocchio-mismatch"])
def test_crosses_both_singularities_of_the_round_trip(lqr, ref, plant):
    """The paper's round trip: both planned crossings happen, status ok, peak torque below
    3 N·m. On the nominal KKT five-bar the peak joint error stays below 3e-3 rad; on
    Pinocchio with the model mismatch of the README (m3 × 1.2, proximal inertias × 0.8,
    20 g distal links) below 0.03 rad."""
    if plant == "kkt":
        pl, bound = KKTFiveBar(ROBOT), 3e-3
    else:
        p = plant_params(ROBOT, ExperimentConfig(true_m3_scale=1.2, true_zz_scale=0.8,
                                                 true_distal_mass=0.02))
        pl, bound = PinocchioFiveBar(p, dt=2.5e-4), 0.03
    r = simulate(pl, lqr, ref)
    assert r.status == "ok"
    assert r.metrics["all_crossings_succeeded"]
    assert len(r.crossings) == 2
    assert max(r.metrics["peak_abs_effort"]) < 3.0
    assert max(r.metrics["peak_error"]) < bound, r.metrics["peak_error"]


def test_online_law_is_the_table_product(lqr, ref):
    """step (lean path), step_diag, the flat tables and the compact encoder law give the
    same τ = ū − K Uᵀ(ẑ − z*); a copy shares the tables and steps the same."""
    rng = np.random.default_rng(1)
    rows, lay = lqr.table_rows(), lqr.row_layout
    for k in (0, 123, _k(ref.crossings[0].t_s), lqr.N - 1):
        t = float(lqr.times()[k])
        u, K, U, z = lqr.gains(k)
        qa = z[:2] + rng.normal(size=2) * 1e-3
        w = z[6:8] + rng.normal(size=2) * 1e-2
        zhat = z.copy()
        zhat[:2], zhat[6:8] = qa, w
        expect = u - K @ (U.T @ (zhat - z))
        row = rows[k]
        np.testing.assert_array_equal(row[slice(*lay["K"][:2])].reshape(lay["K"][2]), K)
        np.testing.assert_array_equal(row[slice(*lay["U"][:2])].reshape(lay["U"][2]), U)
        np.testing.assert_allclose(lqr.step(t, qa, w), expect, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(lqr.step_diag(t, qa, w)[0], expect, rtol=1e-12, atol=1e-14)
        u_a, Kc, zc = lqr.actuated_law()
        np.testing.assert_allclose(u_a[k] - Kc[k] @ (np.r_[qa, w] - zc[k]), expect, rtol=1e-12,
                                   atol=1e-14)
    twin = lqr.copy()                         # shares the tables, its own estimator
    assert twin.K is lqr.K and twin.estimator is not lqr.estimator
    np.testing.assert_array_equal(twin.step(t, qa, w), lqr.step(t, qa, w))


def test_torque_limit_clips_and_flags(kernels, lqr, ref):
    """With torque_limit the torque is clipped (both paths) and the step is flagged."""
    c = SingularityLQR(ROBOT, ref, horizon=0.05, torque_limit=0.2, table=None)
    k = 10
    t = float(c.times()[k])
    qa = c.gains(k)[3][:2] + 0.05                                 # a 3° error: far above 0.2 N·m
    tau, d = c.step_diag(t, qa, c.gains(k)[3][6:8])
    assert np.abs(tau).max() <= 0.2 and d.torque_clipped and d.flags & FLAG_TORQUE_LIMIT
    np.testing.assert_array_equal(c.step(t, qa, c.gains(k)[3][6:8]), tau)


def test_refuses_bad_options(kernels, lqr, ref):
    with pytest.raises(ValueError, match="feedforward"):
        SingularityLQR(ROBOT, ref, feedforward="exact")
    with pytest.raises(ValueError, match="horizon"):
        SingularityLQR(ROBOT, ref, horizon=5.0)
    with pytest.raises(ValueError, match="positive definite on the tangent space"):
        SingularityLQR(ROBOT, ref, horizon=0.02, Q=np.r_[np.ones(6), np.zeros(6)])
    with pytest.raises(InputTypeError, match="mechanism must be a Mechanism"):
        SingularityLQR("five-bar", ref)
    with pytest.raises(InputTypeError, match="t must be a real number"):
        lqr.step("0.1", lqr.gains(0)[3][:2], lqr.gains(0)[3][6:8])


def test_numerical_failures_raise_numerical_error(lqr):
    """chart_inverse that cannot converge in its Newton budget raises NumericalError: an
    ArithmeticError and a PkmcrossError, not a ValueError (the input was valid)."""
    with pytest.raises(NumericalError, match="did not converge") as exc:
        lqr.chart_inverse(100, np.full(4, 0.5), iters=1)
    assert isinstance(exc.value, ArithmeticError) and isinstance(exc.value, PkmcrossError)
    assert not isinstance(exc.value, ValueError)


def _ref_joints(ref, t):
    """(qa, q̇a) of the reference at t, sampled from the reference itself."""
    s = ref.sample(float(t))[0]
    return np.concatenate([s.qa, s.qa_dot])


@pytest.mark.parametrize("backend", ["numpy", "c"])
def test_off_grid_step_holds_the_preceding_samples_gain(lqr, ref, backend):
    """A step between two control instants holds the gain K_c,k and feedforward ū_k of the
    sample before it (zero-order hold) and takes the error to the reference at t:
    τ(t) = τ(t_k) + K_c,k (z*(t) − z*(t_k)) for the same reading, with z* from
    ``ref.sample`` (not the controller's tables). At zero tracking error τ(t) = ū_k.
    Before the start and after the last sample the end samples are held."""
    c = lqr if backend == "c" else SingularityLQR(ROBOT, ref, rate_hz=RATE,
                                                          backend="numpy", table=lqr.table)
    assert c.backend == backend
    u, Kc, _ = c.actuated_law()
    rng = np.random.default_rng(11)
    for k, frac in ((150, 0.3), (_k(ref.crossings[0].t_s), 0.5), (900, 0.999)):
        tk = k / RATE
        t = tk + frac / RATE
        qa = _ref_joints(ref, tk)[:2] + rng.normal(size=2) * 1e-3
        w = _ref_joints(ref, tk)[2:] + rng.normal(size=2) * 1e-2
        expected = c.step(tk, qa, w) + Kc[k] @ (_ref_joints(ref, t) - _ref_joints(ref, tk))
        np.testing.assert_allclose(c.step(t, qa, w), expected, rtol=0, atol=1e-9)
        tau, d = c.step_diag(t, qa, w)
        np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-9)
        assert d.k == k and d.branch == "lqr" and type(d) is Diagnostics
        z = _ref_joints(ref, t)
        np.testing.assert_allclose(c.step(t, z[:2], z[2:]), u[k], rtol=0, atol=1e-9)
    z0, zN = c._zc[0], c._zc[-1]
    np.testing.assert_array_equal(c.step(-0.0123, z0[:2] + 1e-3, z0[2:]),
                                  c.step(0.0, z0[:2] + 1e-3, z0[2:]))
    t_last = float(c.times()[-1])
    np.testing.assert_array_equal(c.step(t_last + 0.0377, zN[:2] + 1e-3, zN[2:]),
                                  c.step(t_last, zN[:2] + 1e-3, zN[2:]))


def test_runs_at_a_loop_rate_other_than_its_design_rate(lqr, ref):
    """simulate() at 1.5 kHz (two in three instants between the LQR's 1 kHz samples) and
    at 500 Hz with the LQR designed for 1 kHz: both cross, the compiled and the
    interpreted loops agree, and the peak joint error against the reference (sampled here
    from the reference) stays within 0.2° (0.108° at 1 kHz, 0.120° at 1.5 kHz, 0.145° at
    500 Hz measured; holding z*_k instead of z*(t) off the grid gave 0.29° at 1.5 kHz)."""
    slow = SingularityLQR(ROBOT, ref, rate_hz=RATE, backend="numpy", table=lqr.table)
    for rate in (1500.0, 500.0):
        a = simulate(KKTFiveBar(ROBOT), lqr.copy(), ref, rate_hz=rate)
        assert a.config["loop"] == "compiled" and a.status == "ok"
        assert len(a.crossings) == 2
        err = np.abs(a.qa - ref.tabulate(a.t).qa).max()
        assert np.degrees(err) < 0.2, np.degrees(err)
        if rate == 1500.0:
            b = simulate(KKTFiveBar(ROBOT), slow, ref, rate_hz=rate, loop="python")
            np.testing.assert_allclose(a.qa, b.qa, rtol=0, atol=1e-9)
            np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-6)


def test_one_diagnostics_type_for_every_controller(lqr):
    """The LQR and the CTC report the same type; the LQR's k and y are None elsewhere."""
    z = lqr._zc[150]
    _, dl = lqr.step_diag(0.15, z[:2], z[2:])
    _, dc = lqr._ctc.step_diag(0.15, z[:2], z[2:])
    assert type(dl) is type(dc) is Diagnostics
    assert dl.k == 150 and dl.y.shape == (4,) and dc.k is None and dc.y is None


def test_lqr_diagnostics_is_a_deprecated_alias():
    import pkmcross.control.diagnostics as diagnostics
    import pkmcross.control.lqr as lqr_module
    for mod in (diagnostics, lqr_module):
        with pytest.warns(DeprecationWarning, match="control.diagnostics.Diagnostics"):
            assert mod.LQRDiagnostics is Diagnostics


def test_three_rpr_crosses(kernels):
    """The 3-RPR's way out (rpr_crossing, ε = ε_s = 0.05, 1/κ(A) ≤ 0.17 throughout) on its
    KKT plant: the crossing happens, and the errors stay below 1 mm."""
    m = ThreeRPR.ipc()
    ref = rpr_crossing(m)
    c = SingularityLQR(m, ref, eps=0.05, horizon=0.8)
    r = simulate(KKTPlant(m), c, ref, t_end=0.8)
    assert r.status == "ok"
    assert len(r.crossings) == 1 and r.crossings[0].mode_after == -r.crossings[0].mode_before
    assert r.metrics["crossings"][0]["success"]
    assert max(r.metrics["peak_error"]) < 1e-3


def test_compiled_twin_and_loop_match_the_numpy_law(lqr, ref):
    """The C step (the default with the desired estimator; "compiled" names it too) reads the
    same tables as the numpy law: steps agree to 1e-10 relative at random readings (measured
    7e-12: the C step's arithmetic in another order; y, from the same tables, to 1e-12); the
    compiled closed loop on the compiled KKT five-bar gives the interpreted loop's record with the numpy controller
    (same seed, encoder noise) to 1e-9 rad. Both loops step the compiled plant: what is
    compared is the law and the loop (the numpy plant's stepping against the compiled one
    is test_compiled's test_compiled_plant_stepping_equals_numpy_plant; here it cost 90 %
    of the test, 56 000 interpreted KKT solves)."""
    from pkmcross.simulation import SensorModel
    slow = SingularityLQR(ROBOT, ref, rate_hz=RATE, backend="numpy", table=lqr.table)
    assert lqr.backend == "c" and slow.backend == "numpy"
    rng = np.random.default_rng(5)
    for k in rng.integers(0, lqr.N, 40):
        t = float(lqr.times()[k])
        z = lqr.gains(k)[3]
        qa, w = z[:2] + rng.normal(size=2) * 2e-3, z[6:8] + rng.normal(size=2) * 2e-2
        tol = 1e-10 * max(1.0, np.abs(slow.step(t, qa, w)).max())     # the C step's (1e-10)
        np.testing.assert_allclose(lqr.step(t, qa, w), slow.step(t, qa, w), rtol=0, atol=tol)
        (ta, da), (tb, db) = lqr.step_diag(t, qa, w), slow.step_diag(t, qa, w)
        np.testing.assert_allclose(ta, tb, rtol=0, atol=tol)
        np.testing.assert_allclose(da.u, db.u, rtol=0, atol=tol)
        np.testing.assert_allclose(da.y, db.y, rtol=0, atol=1e-12)
        assert da.branch == db.branch == "lqr" and da.inv_kappa_A == db.inv_kappa_A
    sensor = SensorModel(counts_per_rev=2**17, noise_std=2e-5, velocity="difference")
    a = simulate(KKTFiveBar(ROBOT), lqr.copy(), ref, sensor=sensor, rng=7)
    b = simulate(KKTFiveBar(ROBOT), slow, ref, sensor=sensor, rng=7, loop="python")
    assert a.config["loop"] == "compiled" and b.config["loop"] == "python"
    np.testing.assert_allclose(a.qa, b.qa, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.tau, b.tau, rtol=0, atol=1e-6)
    # the record's diagnostics: the C step's 1/κ(A W⁻¹) at z*_k is the table's
    np.testing.assert_allclose(a.inv_kappa_A, b.inv_kappa_A, rtol=0, atol=1e-9)
    for f in ("sigma", "sigma_s", "sigma_p", "sigma_sp", "inv_kappa_Jd"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.metrics["all_crossings_succeeded"] and b.metrics["all_crossings_succeeded"]
