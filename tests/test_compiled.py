"""The compiled twins held to the numpy path (issue 9): the small linear algebra, the
mechanism kernels, every controller's compiled step (the C library's, since the numba
controller kernels were retired) over both estimators and five state sets, the KKT plants
against Pinocchio, the compiled loop against the interpreted one, batches.

Tolerances: the kernels perform the same operations as the numpy path in a different
order (partial-pivot LU, Jacobi SVD against LAPACK), so results differ by rounding
amplified by the conditioning of what is solved. The controllers' A⁻¹ is only formed where
1/κ(A) > ε (σ > 0), J_T2 and J_d are well conditioned on these states, and the classical
model's floored inverse is itself computed from an SVD. The largest differences measured
(printed by the tests): 4e-13 for the degeneracy-free controller, 6e-12 for the classical
one near the crossings; 1e-10 relative keeps a margin of 16 over the worst.
"""

import functools

import numpy as np
import pytest

from pkmcross import FiveBar, State, ThreeRPR
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.model import FiveBarDyad
from pkmcross.model.idm import _floored_inverse
from pkmcross.plants import KKTFiveBar, KKTPlant
from pkmcross.reference import lpjts_demo, paper_table2, rpr_crossing
from pkmcross.simulation import SensorModel, simulate
from pkmcross.simulation.loop import control_grid

from support import assert_close, random_regular_configs

ROBOT = FiveBar.ls2n()
HEAVY = FiveBar.ls2n(m12=0.02, m22=0.03, c12=0.045, c22=0.04, I12=2e-5, I22=3e-5)
SECOND = FiveBar(A11=(-0.10, 0.0), A21=(0.10, 0.0), l11=0.12, l12=0.15, l21=0.12, l22=0.15,
                 zz11=0.02, zz21=0.02, m3=0.5, fs=(0.2, 0.2))
DYAD = FiveBarDyad.lpjts_demo()
RPR = ThreeRPR.ipc()
RPR_LEGS = ThreeRPR.ipc(I_leg=(1e-3, 2e-3, 1.5e-3), m_slider=(0.1, 0.2, 0.15))


# The references are planned on first use, not at import: every pytest-xdist worker imports
# this module to collect it, and only the one that runs its tests needs them (~3 s).
@functools.cache
def _ref():
    return paper_table2(ROBOT)


@functools.cache
def _demo():
    return lpjts_demo(DYAD)


@functools.cache
def _rpr_ref():
    return rpr_crossing(RPR)


CTRL_RTOL = 1e-10
KERNEL_ATOL = 1e-13       # mechanism terms computed with the same formulas
KERNEL_RTOL = 1e-14


# ---------------------------------------------------------------- linear algebra
@pytest.mark.parametrize("shape", [(2, 2), (3, 2), (3, 3), (4, 3)])
def test_small_linear_algebra_against_numpy(shape, kernels):
    from pkmcross.core import linalg_nb as la
    rng = np.random.default_rng(5)
    m, n = shape
    mats = [rng.normal(size=shape) for _ in range(200)]
    # rank-deficient and zero matrices: the singular cases the controller meets
    for _ in range(50):
        a = rng.normal(size=(m, 1)) @ rng.normal(size=(1, n))
        mats.append(a)
    mats.append(np.zeros(shape))
    worst_s = worst_rec = worst_pinv = 0.0
    for M in mats:
        U, s, V = np.empty((m, n)), np.empty(n), np.empty((n, n))
        la.svd(M, U, s, V)
        s_np = np.linalg.svd(M, compute_uv=False)
        scale = max(s_np[0], 1e-300)
        worst_s = max(worst_s, np.max(np.abs(s - s_np)) / scale if s_np[0] else np.max(np.abs(s)))
        assert_close(s, s_np, rtol=0, atol=1e-14 * max(1.0, s_np[0]) * m)
        assert_close(U @ np.diag(s) @ V.T, M, rtol=0, atol=1e-14 * max(1.0, s_np[0]) * m)
        assert_close(V.T @ V, np.eye(n), rtol=0, atol=1e-14)
        assert_close(U.T @ U, np.eye(n), rtol=0, atol=1e-12)
        worst_rec = max(worst_rec, np.max(np.abs(U @ np.diag(s) @ V.T - M)))
        P = np.empty((n, m))
        la.pinv_from_svd(U, s, V, max(m, n) * 2.220446049250313e-16 * s[0], P)
        if s_np[0] > 0 and s_np[-1] / s_np[0] > 1e-10:      # well-posed pseudo-inverses only
            assert_close(P, np.linalg.pinv(M), rtol=0,
                                       atol=1e-12 * np.abs(np.linalg.pinv(M)).max())
            worst_pinv = max(worst_pinv, np.max(np.abs(P - np.linalg.pinv(M))))
        if m == n and s_np[0] > 0 and s_np[-1] / s_np[0] > 1e-8:
            LU, piv = M.copy(), np.empty(n, np.int64)
            assert la.lu_factor(LU, piv)
            b = rng.normal(size=n)
            x = b.copy()
            la.lu_solve(LU, piv, x)
            kappa = s_np[0] / s_np[-1]
            assert_close(x, np.linalg.solve(M, b), rtol=0,
                                       atol=1e-14 * kappa * np.abs(np.linalg.solve(M, b)).max())
            Fi = np.empty((n, n))
            la.floored_inverse(U, s, V, 1e-12, Fi)
            assert_close(Fi, _floored_inverse(M, 1e-12), rtol=0,
                                       atol=1e-13 * kappa * np.abs(Fi).max())
    print(f"\n{shape}: max |s − s_numpy|/s_max {worst_s:.1e}, reconstruction {worst_rec:.1e}, "
          f"pinv {worst_pinv:.1e}")


def test_lu_reports_exactly_singular_matrices(kernels):
    from pkmcross.core import linalg_nb as la
    piv = np.empty(2, np.int64)
    assert not la.lu_factor(np.array([[1.0, 2.0], [2.0, 4.0]]), piv)
    assert la.lu_factor(np.array([[1.0, 2.0], [2.0, 4.0 + 1e-9]]), piv)


def test_borrowed_arrays_are_the_callers_data(kernels):
    """linalg_nb.borrowed drops the owner, not the data: a kernel factorising borrowed
    views of a strided stack in place leaves exactly what the managed path leaves; a
    non-array is refused at typing."""
    import numba as nb
    from pkmcross.core import linalg_nb as la

    @nb.njit
    def factor_all(stack, piv, use_borrowed):
        if use_borrowed:
            stack, piv = la.borrowed(stack), la.borrowed(piv)
        ok = 0
        for k in range(stack.shape[0]):
            ok += la.lu_factor(stack[k], piv[k])
        return ok

    rng = np.random.default_rng(3)
    base = rng.normal(size=(5, 3, 3, 2))
    ours, theirs = base.copy(), base.copy()
    piv_ours, piv_theirs = np.zeros((5, 3), np.int64), np.zeros((5, 3), np.int64)
    # every other matrix column: views with strides that are not contiguous
    assert factor_all(ours[:, :, :, 0], piv_ours, True) == 5
    assert factor_all(theirs[:, :, :, 0], piv_theirs, False) == 5
    assert np.array_equal(ours, theirs) and np.array_equal(piv_ours, piv_theirs)
    assert not np.array_equal(ours, base)            # the factorisation did land
    with pytest.raises(nb.core.errors.TypingError):
        nb.njit(lambda v: la.borrowed(v))(1.0)


# ---------------------------------------------------------------- mechanism kernels
def _random_states(mech, rng, n, margin=0.01):
    if isinstance(mech, ThreeRPR):
        return _rpr_states(mech, rng, n)
    out = []
    for x, qa, _ in random_regular_configs(mech, rng, n, margin=margin):
        out.append(mech.state(x, qa, x_dot=rng.normal(size=2) * 0.3))
    return out


def _rpr_states(mech, rng, n):
    """Poses within the strokes (2 mm margin), away from type 2 (|indicator| > 0.01)."""
    out = []
    while len(out) < n:
        x = np.array([rng.uniform(-0.2, 0.3), rng.uniform(-0.2, 0.3), rng.uniform(-1.0, 1.4)])
        if not mech.in_workspace(x, margin=2e-3):
            continue
        qa = mech.igm(x, mech.working_mode_default)
        if abs(mech.type2_indicator(x, qa)) < 0.01:
            continue
        out.append(mech.state(x, qa, x_dot=rng.normal(size=3) * [0.2, 0.2, 1.0]))
    return out


def _dyad_states(rng, n):
    out = []
    while len(out) < n:
        x = rng.uniform([-0.04, 0.133], [0.04, 0.165])
        if not DYAD.in_workspace(x, margin=1e-3):
            continue
        qa = DYAD.igm(x, DYAD.working_mode_default)
        qd = DYAD.dyad_joints(x, int(rng.choice([-1, 1])))
        if abs(np.sin(qd[1])) < 0.05:
            continue
        out.append(DYAD.state(x, qa, x_dot=rng.normal(size=2) * 0.2, qd=qd))
    return out


@pytest.mark.parametrize("name, mech", [("ls2n", ROBOT), ("heavy", HEAVY), ("second", SECOND),
                                        ("dyad", DYAD), ("3rpr", RPR), ("3rpr-legs", RPR_LEGS)])
def test_mechanism_kernels_against_numpy(name, mech, kernels):
    from pkmcross.model import mechanism_nb as mk
    rng = np.random.default_rng(11)
    mid, p = mk.spec(mech)
    states = _dyad_states(rng, 150) if mech is DYAD else _random_states(mech, rng, 150)
    n, nd = mech.n_dof, mech.n_d
    rad = np.array([u == "rad" for u in mech.joint_units])
    twin = _declared_twin(mech)
    for s in states:
        qdd = s.qd_dot + rng.normal(size=nd)         # rates off the manifold: exact partials
        kin = mech.kinematics(State(s.qa, s.qd, s.x, s.qa_dot, qdd, s.x_dot))
        dyn = mech.dynamics(State(s.qa, s.qd, s.x, s.qa_dot, qdd, s.x_dot))
        out = [np.empty(a.shape) for a in (kin.A, kin.B, kin.Jx, kin.Ja, kin.Jd, kin.b, kin.d)]
        mk.kin(mid, p, s.x, s.qa, s.qd, s.x_dot, s.qa_dot, qdd, *out)
        for got, want in zip(out, (kin.A, kin.B, kin.Jx, kin.Ja, kin.Jd, kin.b, kin.d)):
            assert_close(got, want, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
        outd = [np.empty(a.shape) for a in (dyn.Ma, dyn.ca, dyn.Md, dyn.cd, dyn.Mx, dyn.cx)]
        mk.dyn(mid, p, s.x, s.qa, s.qd, s.x_dot, s.qa_dot, qdd, 0.0, *outd)
        for got, want in zip(outd, (dyn.Ma, dyn.ca, dyn.Md, dyn.cd, dyn.Mx, dyn.cx)):
            assert_close(got, want, rtol=KERNEL_RTOL, atol=KERNEL_ATOL)
        fr = np.empty(n)
        mk.friction(mid, p, s.qa_dot, 0.01, fr)
        assert_close(fr, mech.friction(s.qa_dot, 0.01), rtol=0, atol=KERNEL_ATOL)
        q = np.empty(n)
        assert mk.igm(mid, p, s.x, np.asarray(mech.working_mode(s.x, s.qa), float), q)
        assert_close(_turns_to(q, s.qa, mech.joint_units), s.qa, rtol=0, atol=1e-12)
        assert np.all(np.abs(q[rad]) <= np.pi)          # the kernels' angles: (−π, π]
        h, ha = np.empty(n), np.empty(nd)
        mk.closures(mid, p, s.x, s.qa, s.qd, h, ha)
        hn, han = mech.closures(s.x, s.qa, s.qd)
        assert_close(h, hn, rtol=0, atol=KERNEL_ATOL)
        assert_close(ha, han, rtol=0, atol=KERNEL_ATOL)
        assert mk.type2_indicator(mid, p, s.x, s.qa) == pytest.approx(
            mech.type2_indicator(s.x, s.qa), abs=KERNEL_ATOL)
        assert mk.lpjts_indicator(mid, p, s.x, s.qa, s.qd) == pytest.approx(
            mech.lpjts_indicator(s.x, s.qa, s.qd), abs=KERNEL_ATOL)
        qd = np.empty(nd)
        assert mk.passive_nearest(mid, p, s.x, s.qa, s.qd + 0.01, qd)
        want = mech.passive_nearest(s.x, s.qa, s.qd + 0.01)
        assert_close(_turns_to(qd, want, ("rad",) * nd), want, atol=1e-12)
        # consistent DGM: assemblable readings, and readings pushed off the assembly (the
        # 3-RPR follows its branch from a prediction close to the pose, as an estimator)
        prev = s.x + (rng.normal(size=n) * 1e-3 if n == 3 else 0.0)
        regular = abs(mech.type2_indicator(s.x, s.qa)) > DGM_REGULAR
        for dq in (np.zeros(n), rng.normal(size=n) * (1e-4 if n == 3 else 0.05)):
            xk, qk = np.empty(n), np.empty(n)
            st = mk.dgm_consistent(mid, p, s.qa + dq, prev, xk, qk)
            try:
                xn, qn = mech.dgm_consistent(s.qa + dq, prev)
            except ValueError:
                assert st == 2
                continue
            assembled = np.array_equal(qn, s.qa + dq)
            if st == 0 or (assembled and regular):
                # as measured: the same branch as the hand-written model, never a false
                # "assembled" (next to the locus a reading the model assembles may be
                # reported projected: the observer then solves every branch)
                assert st == 0 and assembled
                assert_close(xk, xn, rtol=0, atol=1e-12)
                assert np.array_equal(qk, s.qa + dq)
            else:
                _assert_projection(twin, s.qa + dq, xk, qk, compare=not assembled)


#: a projection's residual |h(x*, qa)| against the numpy Levenberg–Marquardt's: the kernels'
#: damped Gauss–Newton stops earlier on the flat minimum next to the locus (measured worst
#: 1.11 on these states)
LSQ_FACTOR = 1.2
#: |type 2 indicator| above which a reading the hand-written model assembles must be
#: assembled by the kernels too (from a prediction 1e-3 away)
DGM_REGULAR = 0.05


def _turns_to(q, want, units):
    """q with its angles (unit "rad") moved by the multiples of 2π nearest ``want``."""
    q = np.array(q, float)
    rad = np.array([u == "rad" for u in units])
    q[rad] += 2 * np.pi * np.round((np.asarray(want, float)[rad] - q[rad]) / (2 * np.pi))
    return q


def _declared_twin(mech):
    """The declared robot at the hand-written model's values: the closures the kernels
    solve (their parametrisation decides where a least-squares projection lands)."""
    from pkmcross.model.declared import DeclaredMechanism
    return DeclaredMechanism(type(mech).declaration, mech.declared_values())


def _closure_norm(twin, x, qa):
    """|h(x, qa)| of the declared closures h (the platform's; h_a is solved by qd)."""
    return float(np.linalg.norm(twin._h(np.asarray(x, float), np.asarray(qa, float))))


def _assert_projection(twin, qa, x, q_used, compare=True):
    """A projected reading (status 1): q_used is a configuration of x (the declared loops
    close at (x, q_used)); with ``compare``, x is a least-squares pose of h(·, qa) nearly as
    good as the declared numpy model's projection from it (DeclaredMechanism.dgm_consistent,
    Levenberg–Marquardt): residual within :data:`LSQ_FACTOR` of it."""
    assert not np.array_equal(q_used, qa)
    S2 = twin._S ** 2
    assert _closure_norm(twin, x, q_used) <= 1e-9 * S2
    if not compare:
        return
    xt, _ = twin.dgm_consistent(qa, x)
    want = _closure_norm(twin, xt, qa)
    assert _closure_norm(twin, x, qa) <= want * LSQ_FACTOR + 1e-12 * S2


def test_consistent_dgm_at_coincident_elbows_and_beyond_reach(kernels):
    """The readings the encoder-only estimator could not use (issue 16): both elbows at
    one point, and elbows too far apart; the hand-written model projects them onto a
    configuration, and so do the kernels — onto a least-squares pose of the declared
    closures (their parametrisation decides where: see _assert_projection)."""
    from pkmcross.model import mechanism_nb as mk
    mid, p = mk.spec(ROBOT)
    # both elbows at one point: q11, q21 with A11 + l11 u(q11) = A21 + l21 u(q21)
    q = np.array([np.arccos(0.059 / 0.09), np.pi - np.arccos(0.059 / 0.09)])
    P = ROBOT.elbows(q)
    assert np.linalg.norm(P[0] - P[1]) < 1e-12
    twin = _declared_twin(ROBOT)
    results = []
    for qa, prev in ((q, np.array([0.0, 0.12])), (np.array([2.6, 0.5]), np.array([0.0, 0.1]))):
        xn, qn = ROBOT.dgm_consistent(qa, prev)
        h, _ = ROBOT.closures(xn, qn, ROBOT.passive(xn, qn))
        assert_close(h, 0.0, atol=1e-9)       # a configuration of the model
        xk, qk = np.empty(2), np.empty(2)
        st = mk.dgm_consistent(mid, p, qa, prev, xk, qk)
        if st == 0:      # coincident elbows: the circle of poses is assembled (not projected)
            assert np.array_equal(qk, qa)
            assert _closure_norm(twin, xk, qa) <= 1e-11 * twin._S ** 2
        else:
            assert st == 1
            _assert_projection(twin, qa, xk, qk)
        results.append(st)
    assert results == [0, 1]


# ---------------------------------------------------------------- controllers
def _controllers(mech, ref, estimator):
    eps = dict(eps=0.05, eps_s=0.05) if isinstance(mech, ThreeRPR) else {}
    out = [("singular", SingularityCTC, dict(kp=900, kd=60, estimator=estimator, **eps)),
           ("singular-matched-v", SingularityCTC, dict(kp=900, kd=60, estimator=estimator,
                                                       row_scale="matched",
                                                       overconstraint=[0.3, -0.2, 0.1][:mech.n_dof]))]
    if isinstance(mech, FiveBarDyad):
        out.append(("singular-eq24", SingularityCTC, dict(kp=900, kd=60, estimator=estimator,
                                                          lpjts_form="eq24")))
    out.append(("classic", ClassicalCTC, dict(kp=900, kd=60, estimator=estimator)))
    if estimator == "desired":
        out.append(("pd", PDFriction, dict(kp=12.0, kd=0.8)))
    return [(name, cls(mech, ref, backend="numpy", **kw), cls(mech, ref, backend="compiled", **kw))
            for name, cls, kw in out]


def _state_set(name, rng):
    """(mechanism, reference, [(t, desired State, q̈a, qa reading, q̇a reading)])."""
    if name == "random":
        rows = []
        for mech in (ROBOT, HEAVY):
            for s in _random_states(mech, rng, N_RANDOM, margin=0.005):
                rows.append((mech, s, rng.normal(size=2) * 20, s.qa + rng.normal(size=2) * 0.02,
                             s.qa_dot + rng.normal(size=2) * 0.5))
        return rows
    if name == "locus":
        locus = np.concatenate(ROBOT.type2_locus(ROBOT.working_mode_default, n=300))
        rows = []
        for x in locus:
            if not ROBOT.in_workspace(x, margin=1e-4):
                continue
            qa = ROBOT.igm(x, ROBOT.working_mode_default)
            if ROBOT.type1_margin(x, qa) < 0.02:
                continue
            s = ROBOT.state(x, qa, x_dot=rng.normal(size=2) * 0.3)
            rows.append((ROBOT, s, rng.normal(size=2) * 20, s.qa + rng.normal(size=2) * 0.01,
                         s.qa_dot))
        assert len(rows) >= 100
        return rows
    if name == "rpr":
        rows = []
        for mech in (RPR, RPR_LEGS):
            for st in _rpr_states(mech, rng, N_RPR_RANDOM):
                rows.append((mech, st, rng.normal(size=3) * [2, 2, 20],
                             st.qa + rng.normal(size=3) * 1e-3,
                             st.qa_dot + rng.normal(size=3) * 0.02))
        tab = _rpr_ref().tabulate(control_grid(_rpr_ref(), RPR_TABLE_HZ))
        for k in range(len(tab)):
            st, qdd = tab.sample(k)
            rows.append((RPR, st, qdd, tab.qa[k] + rng.normal(size=3) * 2e-4,
                         tab.qa_dot[k] + rng.normal(size=3) * 0.01))
        n_sing = 0
        for phi in (0.2, 0.3, 0.5, 0.8):
            for c in RPR.type2_curves(phi, n=150):
                for p in c[::6]:
                    x = np.array([p[0], p[1], phi])
                    if not RPR.in_workspace(x, margin=5e-3):
                        continue
                    qa = RPR.igm(x, RPR.working_mode_default)
                    st = RPR.state(x, qa, x_dot=rng.normal(size=3) * [0.2, 0.2, 1.0])
                    rows.append((RPR, st, rng.normal(size=3) * [2, 2, 20], qa, st.qa_dot))
                    n_sing += 1
        assert n_sing >= 100
        return rows
    ref = _ref() if name == "table2" else _demo()
    tab = ref.tabulate(control_grid(ref, TABLE_HZ))
    # every sample of the TABLE_HZ grid, and the crossings (type 2) or contacts (LPJTS) exactly
    extra = ref.tabulate(np.array([c.t_s for c in ref.crossings]))
    tabs = [tab, extra]
    rows = []
    for tb in tabs:
        for k in range(len(tb)):
            s, qdd = tb.sample(k)
            rows.append((ref.mechanism, s, qdd, tb.qa[k] + rng.normal(size=2) * 2e-3,
                         tb.qa_dot[k] + rng.normal(size=2) * 0.02))
    return rows


#: grids of the reference sample sets (the references' every sample at these rates; the
#: exact crossings are added to them): 351 samples of Table 2 and 301 of the LPJTS demo,
#: about a sample per 1.5 mm of motion; the DGM estimator is fed them in order
TABLE_HZ = 250.0
RPR_TABLE_HZ = 125.0
#: seeded random states per mechanism: each one exercises the whole step (an error in a term
#: shows on almost every state); the rare branches are the locus and crossing sets' business
N_RANDOM = 200
N_RPR_RANDOM = 100
#: the dgm estimator on every DGM_STRIDE-th independent state (random, type 2 points): its
#: numpy oracle (the shared reading rule, central-difference Jacobians) costs about 2 ms a
#: state; the reference sequences are fed in order at a third of their rate
DGM_STRIDE = 5


def _sequence(states, mech, k):
    """Whether item k continues a motion (a reference's samples, fed to the stateful DGM
    estimator in order) or is an independent state (random, exact singular points: each
    estimated afresh, its first branch chosen next to the desired pose)."""
    if states in ("table2", "lpjts"):
        return True
    if states == "rpr":
        return mech is RPR and N_RPR_RANDOM <= k < N_RPR_RANDOM + len(control_grid(_rpr_ref(), RPR_TABLE_HZ))
    return False


def _tolerance(d, estimator="desired"):
    """CTRL_RTOL times this: 1 + 20 ε κ(A) / CTRL_RTOL. Above the pseudo-inverse cut of
    eq. (18) (1/κ > 1e-13) the minimum-norm torque keeps the direction of the smallest
    singular value of J_T2ᵀ, and any backward-stable computation of it carries a relative
    rounding error of order ε·κ(J_T2) (measured: 2e-5 at 1/κ = 9e-12 on the 3-RPR's
    crossing sample; both backends are such computations); away from singularities the
    term is below 1e-13, so the tolerance is 1e-10. κ(J_T2) ≤ κ(B)·κ(A) and κ(B) ≤ 4 on
    these mechanisms: the tolerance grows as 20 ε κ(A) there. The classical model inverts A
    itself (singular values floored at 1e-12): the same bound; at an exact singularity its
    (finite, ~1e20) torque is b's component along the null direction over the floor, a
    cancellation: 100 × (measured 2.8e-9 on the 3-RPR). Below the pseudo-inverse cut the
    degeneracy-free model drops the direction and the full 1e-10 applies."""
    ik = d.inv_kappa_A
    cut = {"type2": 1e-13, "classical": 1e-12}.get(d.branch)
    if d.branch == "classical" and ik < cut:
        return 100.0
    if cut is None or ik < cut:
        return 1.0
    if estimator == "dgm" and d.branch == "classical":
        # the estimate is itself computed to ε κ, and the classical model amplifies it by κ
        return 1.0 + 20 * 2.220446049250313e-16 / ik**2 / CTRL_RTOL
    return 1.0 + 20 * 2.220446049250313e-16 / ik / CTRL_RTOL


@pytest.mark.parametrize("estimator", ["desired", "dgm"])
@pytest.mark.parametrize("states", ["random", "locus", "table2", "lpjts", "rpr"])
def test_compiled_controllers_equal_numpy(states, estimator, kernels):
    """Every controller, both estimators, on 2 × N_RANDOM seeded random states, ≥ 100 exact
    type 2 points (the dgm estimator on every DGM_STRIDE-th of these, and on every third
    sample of the sequences), every Table 2 and
    LPJTS-demo sample at TABLE_HZ and their exact crossings: τ and the
    diagnostics of the compiled backend equal the numpy path's (CTRL_RTOL, relative to
    max(1, |τ|); κ-scaled in the thin shell next to the singular set, see _tolerance). The
    dgm estimator is stateful: reference samples are fed in order, independent states each
    to a fresh estimator."""
    rng = np.random.default_rng({"random": 1, "locus": 2, "table2": 3, "lpjts": 4, "rpr": 5}[states])
    rows = _state_set(states, rng)
    by_mech = {}
    for mech, *rest in rows:
        by_mech.setdefault(id(mech), (mech, []))[1].append(rest)
    worst = {}
    for mech, items in by_mech.values():
        ref = (_demo() if mech is DYAD else _rpr_ref() if isinstance(mech, ThreeRPR)
               else _ref() if mech is ROBOT else paper_table2(ROBOT))
        for name, a, b in _controllers(mech, ref, estimator):
            a.reset(), b.reset()
            w = 0.0
            for k, (s, qdd, qa, qad) in enumerate(items):
                t = 1e-3 * k
                if not _sequence(states, mech, k):     # independent states: a fresh estimate
                    if estimator == "dgm" and k % DGM_STRIDE:
                        continue
                    a.reset(), b.reset()
                elif estimator == "dgm" and k % 3:     # a sequence at a third of its rate
                    continue
                ta, da = a.step_diag(t, qa, qad, (s, qdd))
                tb, db = b.step_diag(t, qa, qad, (s, qdd))
                scale = max(1.0, np.abs(ta).max())
                err = np.max(np.abs(ta - tb)) / scale
                tol = _tolerance(da, estimator)
                w = max(w, err / tol)
                assert err <= CTRL_RTOL * tol, (name, k, ta, tb, da.inv_kappa_A)
                assert da.branch == db.branch and da.flags == db.flags, (name, k)
                for f in ("sigma", "sigma_s", "sigma_p", "sigma_sp", "inv_kappa_A",
                          "inv_kappa_Jd", "criterion_residual"):
                    assert abs(getattr(da, f) - getattr(db, f)) <= 1e-10, (name, f, k)
                # the DGM estimate x(qa) is as ill-conditioned as A: ε κ(A), capped
                x_tol = min(1e-3, 1e-12 + 20 * 2.220446049250313e-16 / max(da.inv_kappa_A, 1e-300))
                assert_close(db.x_est, da.x_est, rtol=0, atol=x_tol)
                assert_close(db.u, da.u, rtol=0, atol=1e-9 * max(1, np.abs(da.u).max()))
            worst[name] = max(worst.get(name, 0.0), w)
    print(f"\n{states}/{estimator} ({len(rows)} states): largest relative difference over "
          "its tolerance's multiple of 1e-10 (the κ-scaled factor, 1 almost everywhere): "
          + ", ".join(f"{k} {v:.1e}" for k, v in worst.items()))


def test_tabulated_grid_path_equals_numpy(kernels):
    """Steps on the prepared control grid read the C table's reference row; they equal the
    numpy path, and steps off the grid (their sample passed) equal it too."""
    a = SingularityCTC(ROBOT, _ref(), 900, 60, backend="numpy")
    b = SingularityCTC(ROBOT, _ref(), 900, 60, backend="compiled")
    grid = control_grid(_ref(), 1000.0)
    b.prepare(1000.0)                     # the public on-grid path
    rng = np.random.default_rng(8)
    for t in list(grid[::7]) + list(rng.uniform(0, 1.4, 60)):
        q, qd, _ = _ref().joint(t)
        qa, qad = q + rng.normal(size=2) * 1e-3, qd + rng.normal(size=2) * 1e-2
        ta, tb = a.step(t, qa, qad), b.step(t, qa, qad)
        assert_close(tb, ta, rtol=0, atol=CTRL_RTOL * max(1, np.abs(ta).max()))


def test_reference_tabulation_kernel_equals_generic(kernels):
    """CrossingTrajectory.tabulate (compiled) against the generic Reference.tabulate."""
    from pkmcross.reference.base import Reference
    t = np.concatenate([control_grid(_ref(), 1000.0), [0.25, 0.45, 0.7, 1.05, 1.25]])
    fast, slow = _ref().tabulate(t), Reference.tabulate(_ref(), t)
    for f in ("x", "x_dot", "x_ddot", "qa", "qa_dot", "qa_ddot", "qd", "qd_dot", "qd_ddot"):
        a, b = getattr(fast, f), getattr(slow, f)
        if f == "qd":     # angles: the hand-written passive model's cut is elsewhere
            a = _turns_to(a.T, b.T, ("rad",) * a.shape[1]).T
        assert_close(a, b, rtol=0, atol=1e-11 * max(1, np.abs(b).max()), err_msg=f)
    np.testing.assert_array_equal(fast.planned_mode, slow.planned_mode)
    # the compiled table's passive joints are continuous in time (unwrapped) and start on
    # the generic path's branch
    order = np.argsort(t)
    assert np.max(np.abs(np.diff(fast.qd[order], axis=0))) < 0.1
    assert_close(fast.qd[order[0]], slow.qd[order[0]], rtol=0, atol=1e-11)


# ---------------------------------------------------------------- plants
def _plant_states(mech, rng, n):
    out = _random_states(mech, rng, n, margin=0.02)
    locus = np.concatenate(mech.type2_locus(mech.working_mode_default, n=200))
    for x in locus[rng.choice(len(locus), size=n // 2, replace=False)]:
        if not mech.in_workspace(x, margin=1e-4):
            continue
        qa = mech.igm(x, mech.working_mode_default)
        if mech.type1_margin(x, qa) < 0.05:
            continue
        out.append(mech.state(x, qa, x_dot=rng.normal(size=2) * 0.4))
    return out


@pytest.mark.parametrize("name", ["kkt-five-bar", "generic-heavy", "generic-dyad", "generic-3rpr",
                                  "generic-3rpr-legs"])
def test_compiled_plants_against_pinocchio(name, kernels):
    """Forward dynamics of the compiled KKT plants against the independent Pinocchio plants
    (1e-10 relative), on random and exactly type 2 (and, for the dyad, LPJTS) states."""
    pytest.importorskip("pinocchio")
    from pkmcross import plants as pin_plants
    from pkmcross.model import forward_nb as PK
    rng = np.random.default_rng(31)
    if name == "kkt-five-bar":
        mech, fast = ROBOT, KKTFiveBar(ROBOT, coulomb_velocity=0.0)
        ref_plant = pin_plants.PinocchioFiveBar(ROBOT, coulomb_velocity=0.0)
        states = _plant_states(ROBOT, rng, 60)
    elif name == "generic-heavy":
        mech, fast = HEAVY, KKTPlant(HEAVY, coulomb_velocity=0.0)
        ref_plant = pin_plants.PinocchioFiveBar(HEAVY, coulomb_velocity=0.0)
        states = _plant_states(HEAVY, rng, 60)
    elif name == "generic-dyad":
        mech, fast = DYAD, KKTPlant(DYAD, coulomb_velocity=0.0)
        ref_plant = pin_plants.PinocchioFiveBarDyad(DYAD, coulomb_velocity=0.0)
        states = _dyad_states(rng, 40) + [_demo().state(c.t_s) for c in _demo().crossings]
    else:
        mech = RPR if name == "generic-3rpr" else RPR_LEGS
        fast = KKTPlant(mech, coulomb_velocity=0.0)
        ref_plant = pin_plants.PinocchioThreeRPR(mech, coulomb_velocity=0.0)
        states = _rpr_states(mech, rng, 40)
        for c in _rpr_ref().crossings:           # exactly type 2 (leg lines concurrent)
            states.append(mech.state(c.point, mech.igm(c.point, mech.working_mode_default),
                                     x_dot=_rpr_ref().cartesian(c.t_s)[1]))
    kind, pp = fast.compiled()
    n_sing = 0
    for s in states:
        z = fast.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, s.qd, s.qd_dot)
        zp = ref_plant.initial_state(s.x, s.qa, s.x_dot, s.qa_dot, s.qd, s.qd_dot)
        tau = rng.normal(size=mech.n_dof)
        acc = np.empty(len(z) // 2)
        PK.accelerations(kind, pp, z, tau, acc)
        n, nd = mech.n_dof, (0 if name == "kkt-five-bar" else mech.n_d)
        qa_dd, x_dd = acc[:n], acc[n + nd:2 * n + nd]
        qp, xp = ref_plant.joint_acceleration(zp, tau)
        assert_close(qa_dd, qp, rtol=1e-10, atol=1e-10 * max(1, np.abs(qp).max()))
        assert_close(x_dd, xp, rtol=1e-10, atol=1e-10 * max(1, np.abs(xp).max()))
        n_sing += abs(fast.type2_indicator(z)) < 1e-8
        # the numpy derivative of the same plant (the readable path) agrees too
        dz = fast.derivative(z, tau)
        assert_close(acc, dz[len(z) // 2:], rtol=1e-12,
                                   atol=1e-12 * max(1, np.abs(dz).max()))
    assert name == "generic-dyad" or n_sing >= (2 if "3rpr" in name else 10)


def test_compiled_plant_open_loop_matches_pinocchio(kernels):
    """The same ZOH torques through the crossing region for 0.5 s: the compiled KKT
    five-bar (RK4, 1e-4 s) and Pinocchio agree to 1e-9 rad / 1e-9 m."""
    pytest.importorskip("pinocchio")
    from pkmcross.plants import PinocchioFiveBar
    t = np.arange(0, 0.5, 1e-3)
    _, _, qdd = _ref().joint(t)
    tau = qdd * np.array([ROBOT.zz11, ROBOT.zz21]) + 0.3 * np.sin(20 * t)[:, None]
    P, K = PinocchioFiveBar(ROBOT), KKTFiveBar(ROBOT, backend="compiled")
    x0, q0 = _ref().cartesian(0.0)[0], _ref().joint(0.0)[0]
    zp, zk = P.initial_state(x0, q0), K.initial_state(x0, q0)
    worst = 0.0
    for tk in tau:
        zp, zk = P.step(zp, tk, 1e-3), K.step(zk, tk, 1e-3)
        worst = max(worst, np.abs(P.joints(zp)[0] - K.joints(zk)[0]).max(),
                    np.abs(P.platform(zp)[0] - K.platform(zk)[0]).max())
    print(f"\nopen loop 0.5 s, compiled KKT vs Pinocchio: {worst:.1e}")
    assert worst < 1e-9


# ---------------------------------------------------------------- loops
LOOP_CASES = {
    "desired-noise": dict(sensor=SensorModel(counts_per_rev=2**17, noise_std=2e-5,
                                             velocity="difference"), rng=3),
    "dgm-delay-offset": dict(estimator="dgm", sensor=SensorModel(noise_std=1e-5, delay=True,
                                                                 offset=(1e-4, -2e-4),
                                                                 velocity_noise_std=1e-3), rng=4),
    "limit": dict(torque_limit=1.5, t_end=0.6),
    "classic-limit": dict(controller="classic", torque_limit=5.0, t_end=0.6),
    "pd": dict(controller="pd"),
    "diverge": dict(divergence_bound=1e-3),
    "lpjts": dict(mech="dyad"),
    # no quantisation here: on this poorly conditioned robot a rounding-level difference
    # flips a reading by one count somewhere in the run and the two runs part
    "3rpr": dict(mech="3rpr", sensor=SensorModel(noise_std=1e-6, velocity="difference"), rng=6),
}


def _loop_run(case, loop, ctrl_backend, plant_backend):
    c = dict(LOOP_CASES[case])
    mech = {"dyad": DYAD, "3rpr": RPR}.get(c.pop("mech", None), ROBOT)
    ref = {id(DYAD): _demo(), id(RPR): _rpr_ref()}.get(id(mech), _ref())
    name = c.pop("controller", "singular")
    est = c.pop("estimator", "desired")
    if name == "singular":
        eps = dict(eps=0.05, eps_s=0.05) if mech is RPR else {}
        ctrl = SingularityCTC(mech, ref, 900, 60, estimator=est, backend=ctrl_backend, **eps)
    elif name == "classic":
        ctrl = ClassicalCTC(mech, ref, 900, 60, backend=ctrl_backend)
    else:
        ctrl = PDFriction(mech, ref, 12.0, 0.8, backend=ctrl_backend)
    plant = (KKTFiveBar(mech, backend=plant_backend) if mech is ROBOT
             else KKTPlant(mech, backend=plant_backend))
    return simulate(plant, ctrl, ref, loop=loop, **c)


@pytest.mark.parametrize("case", list(LOOP_CASES))
def test_compiled_loop_equals_python_loop(case, kernels):
    """The compiled loop against the interpreted loop with the numpy controller (the plant
    stepped by the compiled RK4 in both, checked against the numpy plant below and against
    Pinocchio above): every series of the Result to 1e-9, the same status and events."""
    fast = _loop_run(case, "compiled", "compiled", "compiled")
    slow = _loop_run(case, "python", "numpy", "compiled")
    # the 3-RPR reference passes exactly through the singular set at a control instant
    # (t = 0.4 s, 1/κ(A) = 9e-12), where either backend computes τ to ε κ ≈ 2e-5 relative
    # (see _tolerance): the runs agree to 1e-5 of each series' largest value
    # The dgm case's estimate passes within 1/κ(A) = 1.5e-8 of the singular set (samples 347
    # and 1,150), where τ is computed to ε κ ≈ 1.5e-8 relative by either backend: measured
    # worst 5.2e-10 with this machine's OpenBLAS kernels (Haswell) and 1.6e-9 with
    # OPENBLAS_CORETYPE=SkylakeX (an Intel AVX-512 machine's), over 1e-9: held to 1e-8.
    tol = {"3rpr": 1e-5, "dgm-delay-offset": 1e-8}.get(case, 1e-9)
    assert fast.config["loop"] == "compiled" and slow.config["loop"] == "python"
    assert fast.status == slow.status and fast.n_valid == slow.n_valid
    for f in ("qa", "qa_dot", "x", "x_est", "tau_cmd", "tau", "sigma", "sigma_s", "sigma_p",
              "sigma_sp", "inv_kappa_A", "inv_kappa_Jd", "criterion_residual",
              "crossing_indicator", "loop_drifts", "qd"):
        a, b = getattr(fast, f), getattr(slow, f)
        if a is None:
            assert b is None
            continue
        n = fast.n_valid
        assert_close(a[:n], b[:n], rtol=0, atol=tol * max(1, np.nanmax(np.abs(b[:n]))),
                                   err_msg=f)
    np.testing.assert_array_equal(fast.ctrl_flags, slow.ctrl_flags)
    np.testing.assert_array_equal(fast.assembly_mode, slow.assembly_mode)
    assert [(h["t"], h["joints"]) for h in fast.limit_hits] == \
        [(h["t"], h["joints"]) for h in slow.limit_hits]
    assert len(fast.crossings) == len(slow.crossings)
    for e1, e2 in zip(fast.crossings, slow.crossings):
        assert e1.t == pytest.approx(e2.t, abs=tol)
    assert fast.metrics["all_crossings_succeeded"] == slow.metrics["all_crossings_succeeded"]
    if case == "limit":
        assert fast.status in ("saturated", "diverged") and fast.limit_hits
    if case == "diverge":
        assert fast.status == "diverged"


def test_compiled_plant_stepping_equals_numpy_plant(kernels):
    """The interpreted loop with the numpy KKT plant against the same loop with the
    compiled plant stepping (0.1 s through the start of the motion): 1e-9."""
    kw = dict(t_end=0.1, rng=0)
    a = simulate(KKTFiveBar(ROBOT, backend="numpy"), SingularityCTC(ROBOT, _ref(), 900, 60),
                 _ref(), loop="python", **kw)
    b = simulate(KKTFiveBar(ROBOT, backend="compiled"), SingularityCTC(ROBOT, _ref(), 900, 60),
                 _ref(), loop="python", **kw)
    assert_close(a.qa, b.qa, rtol=0, atol=1e-9)
    assert_close(a.tau, b.tau, rtol=0, atol=1e-9)


def test_a_batch_s_reused_controller_gives_each_trial_its_fresh_run(kernels):
    """run_batch keeps one controller per thread for all its trials: the third trial run
    after two others equals the same trial run alone on a fresh controller (the rows, bit
    for bit), with the desired and the dgm estimators."""
    from pkmcross.experiments.batch import TrialSpec, run_batch
    from pkmcross.experiments.cases import TRIAL_SENSOR
    ref = _ref()

    def specs(idx):
        return [TrialSpec(index=i, params=ROBOT, rng=np.random.default_rng(40 + i)) for i in idx]
    for est in ("desired", "dgm"):
        make = lambda: SingularityCTC(ROBOT, ref, 900, 60, estimator=est)  # noqa: E731
        plant = lambda params: KKTFiveBar(params)  # noqa: E731
        kw = dict(rate_hz=1000.0, sensor=TRIAL_SENSOR, workers=1)
        rows = run_batch(ref, specs([0, 1, 2]), make, plant, **kw)
        alone = run_batch(ref, specs([2]), make, plant, **kw)
        assert rows[2] == alone[0], est
        assert rows[0] != rows[2]                          # other noise: another run


def test_batches_give_the_same_rows_whatever_the_workers(kernels):
    from pkmcross.experiments.cases import ExperimentConfig, run_trials
    one = run_trials(ExperimentConfig(seed=5), 4, workers=1)
    two = run_trials(ExperimentConfig(seed=5), 4, workers=2)
    assert one["trials"] == two["trials"]
    assert one["successes"] == 4
