"""The controller's inverse dynamic models against physics they did not write.

The plant is the Pinocchio closed chain (:mod:`pkmcross.plants.pinocchio_five_bar`), built
from the link masses and lengths only: its forward dynamics shares no code with eqs.
(9)–(52). The model under test is the five-bar with massive distal links (``HEAVY``), so
that every passive-link term of eq. (33) — ``M_ax``'s leg part, ``N_ax``, ``c_ax`` — and of
eqs. (43)–(45) is non-zero.

The tests use one fact of the physics: at an *exact* type 2 configuration, the accelerations
the plant produces under any torque satisfy the criterion ẋ_sᵀ w_d = 0 (Table 1): the legs
can only apply wrenches in Im Aᵀ = ker(A)^⊥ (eq. 15). So the extended equations (35)–(36),
which assume the criterion, are exact there for *physical* accelerations, whatever the
weight of the criterion row; and the degeneracy-free torque for those accelerations differs
from the one that produced them only by an internal force, a vector of ker(J_T2ᵀ) (eq. 19),
which the plant does not feel. The same holds at an exact LPJTS contact for eqs. (40)–(41)
(J_d singular: τ_d ∈ Im J_dᵀ, q̇_dsᵀ τ_d = 0).

Tolerances. Pinocchio's proximal constraint solve (μ = 1e-9, 3 iterations) and the model's
SVDs at a rank-deficient A agree to rounding. Measured, relative to max(1, |value|): q̈a
≤ 4.8e-15, ẍ ≤ 6.1e-15, eq. (36)'s ẍ ≤ 3.9e-15, the dyad's q̈d by eq. (41) ≤ 2.5e-15 (rates
up to 300 rad/s²), realised wrenches ≤ 1.6e-14. ``RTOL = 1e-11`` sits 600× above the largest
(room for another BLAS) and far below what the deliberate breakages of eq. (33) produce:
tripling N_ax, c_ax or the leg term of M_ax moves eq. (36)'s ẍ by 3e-2, 8e-3, 8e-4 and the
realised q̈a by 2e-5, 1e-5, 6e-7 (relative).
"""

import numpy as np
import pytest

from pkmcross import FiveBar
from pkmcross.control import SingularityCTC, ThresholdWarning
from pkmcross.model.idm import (joint_space_type2, passive_acceleration_map,
                                platform_acceleration_map)
from pkmcross.model.mechanism import inv_cond, kernel_direction
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.plants import PinocchioFiveBar, PinocchioFiveBarDyad

from support import ConstantReference, FixedEstimator, random_regular_configs

HEAVY = FiveBar.ls2n(m12=0.02, m22=0.03, c12=0.045, c22=0.04, I12=2e-5, I22=3e-5)
WM = HEAVY.working_mode_default
DYAD = FiveBarDyad.lpjts_demo()
RTOL = 1e-11


def _close(actual, desired, what):
    """|actual − desired| ≤ RTOL·max(1, |desired|) (absolute floor 1: accelerations here
    are 1–800 rad/s², m/s²)."""
    scale = max(1.0, float(np.abs(desired).max()))
    np.testing.assert_allclose(actual, desired, rtol=0, atol=RTOL * scale, err_msg=what)


@pytest.fixture(scope="module")
def plant():
    # exact sign friction (coulomb_velocity = 0), as the model's eq. (58); every state below
    # has non-zero actuated rates, so the sign is defined
    return PinocchioFiveBar(HEAVY, coulomb_velocity=0.0)


@pytest.fixture(scope="module")
def type2_states():
    """Eight states at exact type 2 configurations (1/κ(A) < 1e-12), spread along the
    locus, away from type 1, with random platform velocities."""
    pts = np.concatenate(HEAVY.type2_locus(WM, n=120))
    rng = np.random.default_rng(20)
    out = []
    for x in pts[rng.permutation(len(pts))]:
        if not HEAVY.in_workspace(x, margin=1e-3):
            continue
        qa = HEAVY.igm(x, WM)
        if HEAVY.type1_margin(x, qa) < 0.05:
            continue
        A = HEAVY.first_order(x, qa, HEAVY.passive(x, qa))[0]
        if inv_cond(A) >= 1e-12:
            continue
        out.append(HEAVY.state(x, qa, x_dot=rng.normal(size=2) * 0.3))
        if len(out) == 8:
            break
    assert len(out) == 8, "the type 2 locus has too few exact points away from type 1"
    return out


def _pin(plant, s, tau):
    """(q̈a, ẍ) of the Pinocchio plant at state s under actuator torque tau."""
    z = plant.initial_state(s.x, s.qa, s.x_dot, s.qa_dot)
    return plant.joint_acceleration(z, tau)


def _controller(model, s, **kw):
    return SingularityCTC(model, ConstantReference(model, s.x, s.qa), 100, 20,
                          estimator=FixedEstimator(s), backend="numpy", **kw)


def test_classical_branch_is_realised_by_pinocchio_away_from_singularities(plant):
    """σ = σ_s = 1 (1/κ(A) > 0.25): Pinocchio under τ = M u + h (eq. 54) gives q̈a = u and
    ẍ = −A⁻¹(B u + b) for random u, with massive distal links (M_a, c_a, M_d, c_d of the
    two-link legs against the closed chain's own inertia)."""
    rng = np.random.default_rng(31)
    n = 0
    for x, qa, _ in random_regular_configs(HEAVY, rng, 40, margin=0.2):
        s = HEAVY.state(x, qa, x_dot=rng.normal(size=2) * 0.3)
        kin = HEAVY.kinematics(s)
        if inv_cond(kin.A) < 0.25 or HEAVY.type1_margin(x, qa) < 0.05:
            continue
        M, h, d = _controller(HEAVY, s).model_terms(s)
        assert d.sigma == 1.0 and d.sigma_s == 1.0 and d.branch == "type2"
        u = rng.normal(size=2) * 30
        qdd, xdd = _pin(plant, s, M @ u + h)
        _close(qdd, u, "q̈a")
        _close(xdd, -np.linalg.solve(kin.A, kin.B @ u + kin.b), "ẍ")
        n += 1
    assert n >= 20


@pytest.mark.parametrize("row_scale", ["paper", "matched"])
def test_extended_type2_equations_are_exact_for_physical_accelerations(plant, type2_states,
                                                                       row_scale):
    """At exact type 2 points: draw τ, let Pinocchio give the physical (q̈a, ẍ). Then

    * eq. (36) with σ = 0, ẍ = −A_e⁺(B_e q̈a + b_e), reproduces the plant's ẍ — this is
      eq. (33)'s M_ax, N_ax, c_ax against the plant, for either weight of the criterion row;
    * the σ = 0 torque (eqs. 43–45) for that q̈a differs from the drawn τ only in
      ker(J_T2ᵀ), and Pinocchio fed with it reproduces q̈a and ẍ;
    * so does the controller at that state (σ = σ_s = 0, the projection included)."""
    rng = np.random.default_rng(32)
    moved = 0
    for s in type2_states:
        kin, dyn = HEAVY.kinematics(s), HEAVY.dynamics(s)
        tau = rng.normal(size=2)
        qdd, xdd = _pin(plant, s, tau)
        Phi, phi = platform_acceleration_map(kin, dyn, 2, 0.0, row_scale)
        _close(-Phi @ qdd - phi, xdd, "eq. (36) ẍ")
        M, h, _ = joint_space_type2(kin, dyn, 2, 0.0, 1.0, row_scale=row_scale)
        tau_m = M @ qdd + h
        JT2t = np.linalg.solve(kin.B, kin.A).T
        np.testing.assert_allclose(JT2t @ (tau_m - tau), 0.0, rtol=0,
                                   atol=1e-12 * np.abs(JT2t).max() * max(1, np.abs(tau).max()))
        moved += np.linalg.norm(tau_m - tau) > 1e-3 * np.linalg.norm(tau)
        q2, x2 = _pin(plant, s, tau_m)
        _close(q2, qdd, "q̈a under the model torque")
        _close(x2, xdd, "ẍ under the model torque")
        Mc, hc, d = _controller(HEAVY, s, row_scale=row_scale).model_terms(s)
        assert d.sigma == 0.0 and d.sigma_s == 0.0
        q3, x3 = _pin(plant, s, Mc @ qdd + hc)
        _close(q3, qdd, "q̈a under the controller's torque")
        _close(x3, xdd, "ẍ under the controller's torque")
    # the model's torque is the minimum-norm one, not the drawn one: the check is not trivial
    assert moved >= 6


def _geometric_kernel(s):
    """ẋ_s at an exact type 2 point from the geometry: orthogonal to the aligned distal
    links (the rows of A are r_1, r_2)."""
    r1 = s.x - HEAVY.elbows(s.qa)[0]
    return np.array([-r1[1], r1[0]]) / np.linalg.norm(r1)


def test_projection_keeps_the_realisable_wrench_at_type2(plant, type2_states):
    """Eqs. (49)–(52) at an exact type 2 point (σ = σ_s = 0), for an arbitrary u that the
    criterion does not allow: the torque makes the plant realise a q̈a' whose wrench
    W q̈a' + w0 (eq. 17) is P(W u + w0), P removing only the component along ẋ_s (taken from
    the geometry): the rest of the commanded wrench is delivered."""
    rng = np.random.default_rng(33)
    for s in type2_states:
        kin, dyn = HEAVY.kinematics(s), HEAVY.dynamics(s)
        M, h, d = _controller(HEAVY, s).model_terms(s)
        assert d.sigma == 0.0 and d.sigma_s == 0.0
        _, _, info = joint_space_type2(kin, dyn, 2, 0.0, 1.0)
        W, w0 = info["W"], info["w0"]
        u = rng.normal(size=2) * 30
        qdd, _ = _pin(plant, s, M @ u + h)
        w_cmd, w_real = W @ u + w0, W @ qdd + w0
        k = _geometric_kernel(s)
        _close(w_real, w_cmd - (k @ w_cmd) * k, "realised wrench")
        assert np.linalg.norm(qdd - u) > 1.0        # u itself is not realisable here


def _point_at_inv_kappa(target):
    """A configuration on the kernel line through a type 2 point where 1/κ(A) = target."""
    pts = np.concatenate(HEAVY.type2_locus(WM, n=120))
    xs = pts[np.argmin(np.linalg.norm(pts - [-0.048, 0.067], axis=1))]
    k = HEAVY.kernel_x(xs, HEAVY.igm(xs, WM))

    def ik(step):
        x = xs + step * k
        qa = HEAVY.igm(x, WM)
        return inv_cond(HEAVY.first_order(x, qa, HEAVY.passive(x, qa))[0])

    lo, hi = 0.0, 0.03
    assert ik(hi) > target
    for _ in range(60):                               # bisection to rounding
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ik(mid) < target else (lo, mid)
    return xs + hi * k


@pytest.mark.parametrize("target", [0.12, 0.15, 0.18])
def test_projection_scales_the_kernel_wrench_by_sigma_s(plant, target):
    """Eq. (51)–(52) off the singularity, measured through the plant: with ε = 0.05 (σ = 1,
    the exact classical map) and ε_s = 0.1, 1/κ(A) in (ε_s, 2ε_s) gives
    σ_s = 1/(κ ε_s) − 1 ∈ (0, 1); the wrench the plant realises, W q̈a' + w0, has the
    commanded wrench's component along v_n (last right singular vector of A) times σ_s and
    the other component unchanged."""
    rng = np.random.default_rng(34)
    x = _point_at_inv_kappa(target)
    s = HEAVY.state(x, HEAVY.igm(x, WM), x_dot=rng.normal(size=2) * 0.3)
    kin, dyn = HEAVY.kinematics(s), HEAVY.dynamics(s)
    _, e, Vt = np.linalg.svd(kin.A)
    sigma_s = (e[-1] / e[0]) / 0.1 - 1.0             # eq. (52): 1/(κ ε_s) − 1
    assert 0.1 < sigma_s < 0.9
    with pytest.warns(ThresholdWarning):
        ctrl = _controller(HEAVY, s, eps=0.05, eps_s=0.1)
    M, h, d = ctrl.model_terms(s)
    assert d.sigma == 1.0
    np.testing.assert_allclose(d.sigma_s, sigma_s, rtol=1e-9)
    _, _, info = joint_space_type2(kin, dyn, 2, 1.0, 1.0)
    W, w0 = info["W"], info["w0"]
    u = rng.normal(size=2) * 30
    qdd, _ = _pin(plant, s, M @ u + h)
    w_cmd, w_real = W @ u + w0, W @ qdd + w0
    vn, v1 = Vt[-1], Vt[0]
    scale = np.abs(w_cmd).max()
    np.testing.assert_allclose(vn @ w_real, sigma_s * (vn @ w_cmd), rtol=0, atol=RTOL * scale)
    np.testing.assert_allclose(v1 @ w_real, v1 @ w_cmd, rtol=0, atol=RTOL * scale)
    assert abs(vn @ w_cmd) > 1e-2 * scale           # there was something to scale


def test_overconstraint_only_adds_an_internal_force(plant, type2_states):
    """Eqs. (19), (25) with v ≠ 0: at exact type 2 points the torque differs from the
    minimum-norm one by a non-zero vector of ker(J_T2ᵀ), and both give the plant the same
    accelerations; away from singularities (σ = σ_s = 1) the two torques are identical."""
    rng = np.random.default_rng(35)
    v = np.array([0.7, -1.3])
    for s in type2_states:
        kin = HEAVY.kinematics(s)
        err = rng.normal(size=2) * 0.01
        tau0 = _controller(HEAVY, s).step(0.0, s.qa + err, s.qa_dot)
        tauv = _controller(HEAVY, s, overconstraint=v).step(0.0, s.qa + err, s.qa_dot)
        JT2t = np.linalg.solve(kin.B, kin.A).T
        k = np.linalg.svd(JT2t)[2][-1]                 # ker J_T2ᵀ (unit)
        dtau = tauv - tau0
        # (I − (J_T2ᵀ)⁺J_T2ᵀ) v is the projection of v on the kernel
        np.testing.assert_allclose(dtau, (k @ v) * k, rtol=0, atol=1e-12 * np.linalg.norm(v))
        assert np.linalg.norm(dtau) > 1e-2
        a0, av = _pin(plant, s, tau0), _pin(plant, s, tauv)
        _close(av[0], a0[0], "q̈a with v")
        _close(av[1], a0[1], "ẍ with v")
    n = 0
    for x, qa, _ in random_regular_configs(HEAVY, rng, 20, margin=0.2):
        s = HEAVY.state(x, qa, x_dot=rng.normal(size=2) * 0.3)
        c0, cv = _controller(HEAVY, s), _controller(HEAVY, s, overconstraint=v)
        tau0, d = c0.step_diag(0.0, qa + 0.01, s.qa_dot)
        if d.sigma < 1.0 or d.sigma_s < 1.0:
            continue
        np.testing.assert_allclose(cv.step(0.0, qa + 0.01, s.qa_dot), tau0, rtol=0,
                                   atol=1e-12 * max(1.0, np.abs(tau0).max()))
        n += 1
    assert n >= 10


@pytest.fixture(scope="module")
def contact_states():
    """Eight states with the dyad exactly stretched (q32 = 0, J_d singular), either elbow
    branch, platform moving along the circle, the elbow swinging at a random rate."""
    rng = np.random.default_rng(36)
    out = []
    for phi in np.linspace(-np.pi / 2 - 0.25, -np.pi / 2 + 0.25, 8):
        x = np.asarray(DYAD.C) + DYAD.L * np.array([np.cos(phi), np.sin(phi)])
        qa = DYAD.igm(x, WM)
        qd = DYAD.dyad_joints(x, int(rng.choice([-1, 1])))
        assert qd[1] == 0.0
        xd = rng.normal() * 0.3 * np.array([-np.sin(phi), np.cos(phi)])
        Jd = DYAD.first_order(x, qa, qd)[4]
        qd_dot = np.linalg.lstsq(Jd, xd, rcond=None)[0] + rng.normal() * 5 * kernel_direction(Jd)
        out.append(DYAD.state(x, qa, x_dot=xd, qd=qd, qd_dot=qd_dot))
    return out


@pytest.mark.parametrize("row_scale", ["paper", "matched"])
def test_extended_lpjts_equations_are_exact_for_physical_accelerations(contact_states,
                                                                       row_scale):
    """At exact LPJTS contacts: draw τ, let Pinocchio (five-bar + dyad) give the physical
    accelerations. Eq. (41) with σ_p = 0 (the extended eq. 40 only) reproduces the plant's
    q̈d for either weight of the criterion row; the σ_p = 0 torque of either LPJTS form for
    that q̈a makes the plant realise it; and for eq. (24) an overconstraint v (eq. 25) changes
    the torque but not the motion."""
    P = PinocchioFiveBarDyad(DYAD, coulomb_velocity=0.0)
    rng = np.random.default_rng(37)
    v = np.array([0.7, -1.3])
    for s in contact_states:
        kin, dyn = DYAD.kinematics(s), DYAD.dynamics(s)
        z = P.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, s.qd, s.qd_dot)
        tau = rng.normal(size=2)
        qdd_d = P.acceleration(z, tau)[4:6]
        qdd, xdd = P.joint_acceleration(z, tau)
        Psi, psi = passive_acceleration_map(kin, dyn, 2, 0.0, row_scale)
        _close(-Psi @ qdd - psi, qdd_d, "eq. (41) q̈d")
        for form in ("eq20", "eq24"):
            M, h, d = _controller(DYAD, s, row_scale=row_scale, lpjts_form=form).model_terms(s)
            assert d.branch == "lpjts" and d.sigma_p == 0.0
            q2, x2 = P.joint_acceleration(z, M @ qdd + h)
            _close(q2, qdd, f"{form}: q̈a under the model torque")
            _close(x2, xdd, f"{form}: ẍ under the model torque")
        Mv, hv, _ = _controller(DYAD, s, row_scale=row_scale, lpjts_form="eq24",
                                overconstraint=v).model_terms(s)
        assert np.linalg.norm((Mv @ qdd + hv) - (M @ qdd + h)) > 1e-2
        q3, _ = P.joint_acceleration(z, Mv @ qdd + hv)
        _close(q3, qdd, "eq24 with v: q̈a")
