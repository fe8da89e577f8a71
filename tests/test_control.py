"""Degeneracy-free inverse dynamics and controllers (issue 4)."""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from pkmcross import FiveBar, State
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC, sigma_blend
from pkmcross.model.idm import (joint_space_classical, joint_space_lpjts, joint_space_type2,
                                torque_classical, torque_type2)
from pkmcross.model.mechanism import kernel_direction, platform_dynamics
from pkmcross.reference import paper_table2

from support import (ConstantReference, FixedEstimator, kkt_forward, params_of,
                     random_regular_configs)

ROBOT = FiveBar.ls2n()
# a model with massive distal links, so that τ_d ≠ 0 and every J_d term is exercised
HEAVY = FiveBar.ls2n(m12=0.02, m22=0.03, c12=0.045, c22=0.04, I12=2e-5, I22=3e-5)
WM = ROBOT.working_mode_default


def random_states(robot, seed, n):
    rng = np.random.default_rng(seed)
    out = []
    for x, qa, _ in random_regular_configs(robot, rng, n, margin=0.2):
        xd = rng.normal(size=2) * 0.3
        out.append(robot.state(x, qa, x_dot=xd))
    return out, rng


@pytest.mark.parametrize("robot", [ROBOT, HEAVY], ids=["ls2n", "heavy-distal"])
def test_eq18_equals_eq12_away_from_singularities(robot):
    """With σ = σ_s = 1, eqs. (43)–(45) give the classical model (12): M and h to 1e-10."""
    states, rng = random_states(robot, 11, 60)
    for s in states:
        kin, dyn = robot.kinematics(s), robot.dynamics(s)
        M18, h18, _ = joint_space_type2(kin, dyn, 2, 1.0, 1.0)
        M12, h12 = joint_space_classical(kin, dyn, 2)
        Mp, hp, _ = joint_space_lpjts(kin, dyn, 2, 1.0, 1.0)
        scale = max(1.0, np.abs(M12).max(), np.abs(h12).max())
        np.testing.assert_allclose(M18, M12, rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(h18, h12, rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(Mp, M12, rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(hp, h12, rtol=0, atol=1e-10 * scale)
        # the acceleration-level forms (18) and (12) agree as well
        qdd_a = rng.normal(size=2) * 20
        xdd = -np.linalg.solve(kin.A, kin.B @ qdd_a + kin.b)
        qdd_d = robot.passive_acceleration(kin, xdd, qdd_a)
        np.testing.assert_allclose(torque_type2(kin, dyn, 2, qdd_a, xdd, qdd_d),
                                   torque_classical(kin, dyn, qdd_a, xdd, qdd_d),
                                   rtol=0, atol=1e-10 * scale)
        np.testing.assert_allclose(M12 @ qdd_a + h12, torque_classical(kin, dyn, qdd_a, xdd, qdd_d),
                                   rtol=0, atol=1e-10 * scale)


def _criterion_qdd(robot, kin, dyn, rng):
    """A q̈a for which ẋ_sᵀ w_d = 0 holds at this state (ẋ_s = smallest right singular
    vector of A), so that the extended eq. (35) is exact even off the singularity."""
    M_ax, N_ax, c_ax = platform_dynamics(kin, dyn, 2)
    k = kernel_direction(kin.A)
    AinvB, Ainvb = np.linalg.solve(kin.A, kin.B), np.linalg.solve(kin.A, kin.b)
    g = k @ (-M_ax @ AinvB + N_ax)
    g0 = k @ (-M_ax @ Ainvb + c_ax)
    q = rng.normal(size=2) * 20
    return q - (g @ q + g0) / (g @ g) * g


@pytest.mark.parametrize("row_scale", ["paper", "matched"])
@pytest.mark.parametrize("robot", [ROBOT, HEAVY], ids=["ls2n", "heavy-distal"])
def test_extended_type2_equation_exact_when_criterion_holds(robot, row_scale):
    """σ = 0 (eq. 36 only) with σ_s = 1 gives the classical torque whenever the
    criterion holds, for either weight of the criterion row: this checks the assembly of
    A_e, B_e, b_e (eqs. 35–36) *given* eq. (33) — the criterion-respecting q̈a is built from
    the library's own M_ax, N_ax, c_ax, so it cannot check those; test_physics.py does,
    against the Pinocchio plant."""
    states, rng = random_states(robot, 5, 40)
    for s in states:
        kin, dyn = robot.kinematics(s), robot.dynamics(s)
        qdd = _criterion_qdd(robot, kin, dyn, rng)
        M0, h0, _ = joint_space_type2(kin, dyn, 2, 0.0, 1.0, row_scale=row_scale)
        M12, h12 = joint_space_classical(kin, dyn, 2)
        want = M12 @ qdd + h12
        np.testing.assert_allclose(M0 @ qdd + h0, want, rtol=0, atol=1e-9 * max(1, np.abs(want).max()))


@pytest.mark.parametrize("row_scale", ["paper", "matched"])
def test_extended_lpjts_equation_exact_when_criterion_holds(row_scale):
    """σ_p = 0 (eq. 40 only) gives the classical torque when q̇_dsᵀ τ_d = 0 holds, for
    either weight of the criterion row — a check of J_d,e, J_da,e, n_e, M_de, c_de on a
    model where τ_d ≠ 0 (the criterion-respecting q̈a comes from eq. 30 and τ_d, not from
    M_de, c_de). At an exact LPJTS contact of the dyad c_de vanishes, so this off-contact
    check is the one that sees it."""
    from pkmcross.model.idm import passive_acceleration_map
    states, rng = random_states(HEAVY, 9, 40)
    for s in states:
        kin, dyn = HEAVY.kinematics(s), HEAVY.dynamics(s)
        # τ_d is affine in q̈a through eq. (30): pick q̈a with q̇_dsᵀ τ_d = 0
        Psi1, psi1 = passive_acceleration_map(kin, dyn, 2, 1.0)
        J = np.vstack([np.eye(2), -Psi1])
        nv = np.concatenate([np.zeros(2), -psi1])
        k = kernel_direction(kin.Jd)
        g = k @ dyn.Md @ J
        g0 = k @ (dyn.Md @ nv + dyn.cd)
        q = rng.normal(size=2) * 20
        qdd = q - (g @ q + g0) / (g @ g) * g
        M0, h0, _ = joint_space_lpjts(kin, dyn, 2, 0.0, 1.0, row_scale=row_scale)
        M12, h12 = joint_space_classical(kin, dyn, 2)
        want = M12 @ qdd + h12
        np.testing.assert_allclose(M0 @ qdd + h0, want, rtol=0, atol=1e-9 * max(1, np.abs(want).max()))


@pytest.fixture(scope="module")
def singular_point():
    xs, _ = ROBOT.nearest_singular([-0.048, 0.067], WM)
    return xs, ROBOT.igm(xs, WM)


def test_exact_singularity_matches_eq60(singular_point):
    """At an exactly singular configuration with a criterion-respecting acceleration the
    torque is finite and equals the closed form of eq. (60) with friction (rtol 1e-9)."""
    xs, qs = singular_point
    snapped = paper_table2(ROBOT, snap=True)
    t_s = snapped.crossings[0].t_s
    x, xd, xdd = snapped.cartesian(t_s)
    np.testing.assert_allclose(x, xs, atol=1e-12)
    q, qd, qdd = snapped.joint(t_s)
    s = ROBOT.state(x, q, x_dot=xd)
    kin = ROBOT.kinematics(s)
    assert np.linalg.svd(kin.A, compute_uv=False)[-1] < 1e-12 * 0.13
    ctc = SingularityCTC(ROBOT, snapped, kp=400, kd=40, estimator=FixedEstimator(s))
    M, h, d = ctc.model_terms(s)
    assert d.sigma == 0 and d.sigma_s == 0
    tau = M @ qdd + h
    # eq. (60) with the friction of eq. (58)
    JT2t = np.linalg.solve(kin.B, kin.A).T
    Z = np.diag([ROBOT.zz11, ROBOT.zz21])
    tau60 = np.linalg.pinv(JT2t) @ (JT2t @ (Z @ qdd + ROBOT.friction(qd)) - ROBOT.m3 * xdd)
    print(f"\ntau at the singular point: {tau}, eq. 60: {tau60}")
    assert np.all(np.isfinite(tau))
    np.testing.assert_allclose(tau, tau60, rtol=1e-9, atol=1e-12)
    # and the controller step at zero error returns it
    np.testing.assert_allclose(ctc.step(t_s, q, qd), tau60, rtol=1e-9, atol=1e-12)


# The projection of eqs. (49)–(52) is checked through the Pinocchio plant in
# test_physics.py (test_projection_keeps_the_realisable_wrench_at_type2,
# test_projection_scales_the_kernel_wrench_by_sigma_s), not by restating its formula.


def test_exact_linearisation_against_independent_kkt():
    """σ = 1, model = plant: the KKT forward dynamics (qa, x), M = diag(Z, m3 I),
    constraint Jacobian [B A], applied to τ = M u + h gives q̈a = u (to 1e-9)."""
    states, rng = random_states(ROBOT, 21, 50)
    p = params_of(ROBOT)
    for s in states:
        s = State(s.qa, s.qd, s.x, s.qa_dot + 0.5, s.qd_dot, s.x_dot)  # non-zero q̇a sign
        s = ROBOT.state(s.x, s.qa, qa_dot=s.qa_dot)
        ctc = SingularityCTC(ROBOT, ConstantReference(ROBOT, s.x, s.qa), 100, 20,
                             estimator=FixedEstimator(s))
        M, h, d = ctc.model_terms(s)
        if d.sigma < 1 or d.sigma_s < 1:
            continue
        u = rng.normal(size=2) * 30
        qdd, xdd = kkt_forward(p, s.qa, s.x, s.qa_dot, s.x_dot, M @ u + h)
        np.testing.assert_allclose(qdd, u, rtol=0, atol=1e-9 * max(1, np.abs(u).max()))


def test_sigma_functions():
    eps = 0.1
    grid = np.linspace(0, 1, 10001)
    vals = np.array([sigma_blend(g, eps) for g in grid])
    assert np.all(vals[grid > 2 * eps] == 1.0)
    assert np.all(vals[grid < eps] == 0.0)
    mid = (grid > eps) & (grid < 2 * eps)
    kappa = 1 / grid[mid]
    np.testing.assert_allclose(vals[mid], (1 - kappa * eps) / (kappa * eps), rtol=1e-12)  # eq. 39
    assert np.max(np.abs(np.diff(vals))) < 2e-3                # continuous on a 1e-4 grid
    assert np.all(np.diff(vals) >= 0)                           # monotone


def _controllers(ref, est):
    return [SingularityCTC(ROBOT, ref, 400, 40, estimator=est, backend="numpy"),
            ClassicalCTC(ROBOT, ref, 400, 40, estimator=est, backend="numpy"),
            PDFriction(ROBOT, ref, 5.0, 0.3, backend="numpy")]


# Valid-by-construction draws for the property test (ROBOT's legs have l_i1 = l_i2, so each
# leg reaches the disc of radius R = l_i1 + l_i2 around its base; its bases lie on y = 0;
# the workspace is the lens where the two discs overlap):
_LOCUS = np.concatenate(ROBOT.type2_locus(WM, n=150))
_D = float(np.linalg.norm(np.subtract(ROBOT.A21, ROBOT.A11)))
_R1, _R2 = ROBOT.l11 + ROBOT.l12, ROBOT.l21 + ROBOT.l22
_XI = (_D**2 + _R1**2 - _R2**2) / (2 * _D)           # the circles meet at x = A11x + _XI
_H = float(np.sqrt(_R1**2 - _XI**2))                # and y = ±_H
_ANG_MAX = float(np.arccos(_XI / _R1)) - 1e-3          # leg 1's outer circle inside leg 2's disc
#: draws of the property test and how many were rejected (checked below)
_DRAWS = {"run": 0, "rejected": 0}


def _keep(ok):
    if not ok:
        _DRAWS["rejected"] += 1
    assume(ok)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(kind=st.sampled_from(["type2", "near_type1", "random"]),
       a=st.floats(0, 1), b=st.floats(0, 1),
       vel=st.sampled_from([0.0, 1e-3, 1.0, 50.0, 1e4]),
       err=st.floats(-0.5, 0.5))
def test_property_torque_finite(kind, a, b, vel, err):
    """τ finite for every controller at exact type 2 configurations, near type 1, zero
    and large velocities and arbitrary tracking errors."""
    _DRAWS["run"] += 1
    if kind == "type2":
        x = _LOCUS[int(a * (len(_LOCUS) - 1))]
        _keep(bool(ROBOT.in_workspace(x, margin=1e-6)))
    elif kind == "near_type1":
        # on leg 1's outer boundary, pulled in by 1e-9..1e-5 m
        ang = 0.4 + (_ANG_MAX - 0.4) * a
        x = np.array(ROBOT.A11) + (_R1 - 10 ** (-9 + 4 * b)) * np.array([np.cos(ang), np.sin(ang)])
        _keep(bool(ROBOT.in_workspace(x)))
    else:
        # anywhere in the lens, its boundaries (type 1 of a leg) included
        y = -_H + 2 * _H * b
        lo = ROBOT.A21[0] - np.sqrt(max(_R2**2 - y**2, 0.0))
        hi = ROBOT.A11[0] + np.sqrt(max(_R1**2 - y**2, 0.0))
        x = np.array([lo + a * (hi - lo), y])
        _keep(bool(ROBOT.in_workspace(x)))
    qa = ROBOT.igm(x, WM)
    rng = np.random.default_rng(int(a * 1e6) ^ int(b * 1e6))
    xd = rng.normal(size=2) * vel
    s = ROBOT.state(x, qa, x_dot=xd) if ROBOT.type1_margin(x, qa) > 1e-6 else ROBOT.state(x, qa)
    _keep(bool(np.all(np.isfinite(s.qa_dot))))
    ref = ConstantReference(ROBOT, x, qa)
    for c in _controllers(ref, FixedEstimator(s)):
        tau = c.step(0.1, qa + err, s.qa_dot + err * vel)
        assert tau.shape == (2,) and np.all(np.isfinite(tau)), (c.name, tau)


def test_property_draws_are_rarely_rejected():
    """The property test above really tests its 150 examples: fewer than 10 % of its draws
    are rejected (about 17 % were silently skipped when the workspace was drawn from its
    bounding box)."""
    if _DRAWS["run"] == 0:                        # run on its own (-k): draw them first
        test_property_torque_finite()
    share = _DRAWS["rejected"] / _DRAWS["run"]
    print(f"\nproperty test: {_DRAWS['rejected']} of {_DRAWS['run']} draws rejected ({share:.1%})")
    assert share < 0.10


def test_bad_input_raises_or_holds():
    ref = paper_table2(ROBOT)
    q, qd, _ = ref.joint(0.1)
    for c in _controllers(ref, "desired")[:2]:
        for args, match in (((np.nan, q, qd), "t must be a finite real number"),
                            ((0.1, [np.nan, 1.0], qd), "qa must be finite"),
                            ((0.1, q, [np.inf, 0.0]), "qa_dot must be finite"),
                            ((0.1, q[:1], qd), r"qa must have shape \(2,\)"),
                            (("soon", q, qd), "t must be a real number")):
            with pytest.raises((ValueError, TypeError), match=match) as exc:
                c.step(*args)
            # a wrong type is a TypeError, a refused value a ValueError: never both
            assert isinstance(exc.value, TypeError) == isinstance(args[0], str)
            assert isinstance(exc.value, ValueError) != isinstance(args[0], str)
    hold = SingularityCTC(ROBOT, ref, 400, 40, on_bad_input="hold", backend="numpy")
    tau1 = hold.step(0.1, q, qd)
    tau2, diag = hold.step_diag(0.101, [np.nan, 0.0], qd)
    np.testing.assert_array_equal(tau1, tau2)
    assert diag.held


@pytest.mark.parametrize("kwargs, match", [
    (dict(kp=-1.0), "kp must be positive definite"),
    (dict(kd=[[1.0, 2.0], [2.0, 1.0]]), "kd must be positive definite"),
    (dict(kp=[[1.0, 0.5], [0.0, 1.0]]), "kp must be symmetric"),
    (dict(kp=[1.0, 2.0, 3.0]), "kp must be a scalar"),
    (dict(eps=0.0), r"eps must be (a finite real number )?in \(0, 0.5\)"),
    (dict(eps_s=-0.1), r"eps_s must be in \(0, 0.5\)"),
    (dict(eps=np.nan), r"eps must be (a finite real number )?in \(0, 0.5\)"),
    (dict(estimator="kalman"), "estimator must be"),
])
def test_construction_refuses_bad_parameters(kwargs, match):
    ref = paper_table2(ROBOT)
    args = dict(kp=400.0, kd=40.0)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        SingularityCTC(ROBOT, ref, **args)


def test_dgm_estimator_tracks_reference_through_crossing():
    """Fed the reference's own joints, the DGM estimator recovers x (branch switched at
    the crossing) and ẋ (extended first-order equation near the singularity)."""
    from pkmcross.control import DGMEstimator
    ref = paper_table2(ROBOT)
    est = DGMEstimator(ROBOT)
    est.reset()
    err_x, err_v = 0.0, 0.0
    for t in np.arange(0, 1.4, 1e-3):
        q, qd, _ = ref.joint(t)
        s = est.estimate(t, q, qd, ref.state(t))
        x, v, _ = ref.cartesian(t)
        err_x = max(err_x, np.linalg.norm(s.x - x))
        err_v = max(err_v, np.linalg.norm(s.x_dot - v))
    print(f"\nDGM estimator on the reference: max |x err| {err_x:.2e} m, max |v err| {err_v:.2e} m/s")
    # x: closed-form DGM; next to the locus its square root turns rounding into
    # ~sqrt(eps)·l ≈ 1e-9 m (measured 2.2e-14 m on this grid)
    assert err_x < 1e-9
    # ẋ: inside the σ = 0 zone the kernel component is the previous sample's, so it lags by
    # |ẋ_sᵀ ẍ|·Δt ≤ |ẍ|·Δt ≈ 2.05 m/s² · 1e-3 s; measured 1.01e-3 m/s, bound 2.5× that
    assert err_v < 2.5e-3
