"""3-RPR model: Jacobians vs finite differences of closures written here, the DGM against an
independent dense scan, the type 2 indicator against the concurrency of the leg lines,
the dynamics against a Lagrangian written here, workspace helpers and input validation.

Nothing below calls the model's kinematics to build a reference: the geometry is read
from the parameters and every reference quantity is re-derived in this file.
"""

import numpy as np
import pytest
from scipy.optimize import brentq

from pkmcross.model.mechanism import State
from pkmcross.model.robots.three_rpr.model import ThreeRPR

WM = (1, 1, 1)
ROBOTS = {
    "ipc": ThreeRPR.ipc(),
    # a second, asymmetric geometry with an offset centre of mass and massive legs
    "second": ThreeRPR(A1=(0.0, 0.0), A2=(0.30, 0.02), A3=(0.12, 0.25), b2=(0.10, -0.01),
                       b3=(0.04, 0.08), rho_min=0.05, rho_max=0.35, m=0.8, c=(0.06, 0.01),
                       Izz=1.5e-3, I_leg=(2e-3, 3e-3, 1e-3), m_slider=(0.2, 0.3, 0.1)),
}
# Central differences with h = 1e-6 on O(0.1) closures: truncation ~h² ≈ 1e-12, rounding
# ~eps·0.1/h ≈ 1e-11; the Jacobians are O(0.3): 1e-9 absolute leaves a 100× margin.
H1, ATOL1 = 1e-6, 1e-9
# Richardson second differences with h = 1e-3: truncation ~h⁴·|H⁽⁶⁾| ≈ 1e-10 at rates of a
# few rad/s, rounding ~eps·0.1/h² ≈ 1e-11, on O(1) terms.
H2, ATOL2 = 1e-3, 1e-8
# DGM poses are Newton-polished to rounding: 1e-12 m / rad on O(0.3) values.
ATOL_DGM = 1e-12
# The dense scan bisects φ to 1e-14 rad; the position follows to ~1e-13 m, except near a
# double root (conditioning ~1/|G'|): 1e-9 is still far below the spacing of the roots.
ATOL_SCAN = 1e-9


# ---------------------------------------------------------------- references written here
def geom(robot):
    A = np.array([robot.A1, robot.A2, robot.A3], float)
    b = np.array([(0.0, 0.0), robot.b2, robot.b3], float)
    return A, b


def world_points(robot, x):
    """p_i = (x, y) + R(φ) b_i, (..., 3, 2) for poses x (..., 3)."""
    _, b = geom(robot)
    x = np.asarray(x, float)
    c, s = np.cos(x[..., 2])[..., None], np.sin(x[..., 2])[..., None]
    return np.stack([x[..., :1] + c * b[:, 0] - s * b[:, 1],
                     x[..., 1:2] + s * b[:, 0] + c * b[:, 1]], axis=-1)


def closures(robot, x, qa, qd):
    """h (3,) and h_a (3,) from the geometry: h_i = ½(|p_i − A_i|² − ρ_i²),
    h_a,i = (p_i − A_i)·u⊥(θ_i)."""
    A, _ = geom(robot)
    e = world_points(robot, x) - A
    h = 0.5 * (np.sum(e * e, axis=1) - np.asarray(qa) ** 2)
    ha = -e[:, 0] * np.sin(qd) + e[:, 1] * np.cos(qd)
    return h, ha


def leg_lengths(robot, x):
    A, _ = geom(robot)
    return np.linalg.norm(world_points(robot, x) - A, axis=-1)


def Lc_of(robot):
    _, b = geom(robot)
    return np.sqrt(np.mean(np.sum((b - b.mean(axis=0)) ** 2, axis=1)))


def lines_det(robot, x):
    """det of the homogeneous coordinates l_i = (A_i, 1) × (p_i, 1) of the three leg lines
    (poses x (..., 3)): zero iff they are concurrent or parallel."""
    A, _ = geom(robot)
    p = world_points(robot, x)
    one = np.ones(p.shape[:-1] + (1,))
    L = np.cross(np.concatenate([np.broadcast_to(A, p.shape), one], -1),
                 np.concatenate([p, one], -1))
    return np.linalg.det(L)


def lines_indicator(robot, x):
    """The normalised indicator from the line coordinates, poses x (..., 3). l_i = T (e_i,
    m_i) with m_i the moment (p_i − B1) × e_i and det T = 1, so det L = det A; the
    normalisation divides the moment by L_c and each line by its norm √(|e_i|² + (m_i/L_c)²)."""
    A, _ = geom(robot)
    x = np.asarray(x, float)
    p = world_points(robot, x)
    e = p - A
    arm = p - x[..., None, :2]
    mom = arm[..., 0] * e[..., 1] - arm[..., 1] * e[..., 0]
    Lc = Lc_of(robot)
    norms = np.sqrt(np.sum(e * e, axis=-1) + (mom / Lc) ** 2)
    return lines_det(robot, x) / Lc / np.prod(norms, axis=-1)


def concurrency_distance(robot, x):
    """Signed distance from line 3 to the intersection point of lines 1 and 2, m (an
    independent test of concurrency; it goes through ±∞ where lines 1 and 2 turn
    parallel, and is 1e300 when they are exactly parallel)."""
    A, _ = geom(robot)
    p = world_points(robot, x)
    d = p - A
    M = np.column_stack([d[0], -d[1]])
    if np.linalg.det(M) == 0.0:
        return 1e300
    t = np.linalg.solve(M, A[1] - A[0])
    P = A[0] + t[0] * d[0]
    n3 = np.array([-d[2, 1], d[2, 0]]) / np.linalg.norm(d[2])
    return float((P - A[2]) @ n3)


def random_poses(robot, rng, n, margin=0.005, min_indicator=0.0):
    """n random poses with every leg inside its stroke (by ``margin`` m)."""
    A, b = geom(robot)
    R = robot.rho_max
    out = []
    while len(out) < n:
        x = np.array([*rng.uniform(A[0] - R, A[0] + R), rng.uniform(-np.pi, np.pi)])
        rho = leg_lengths(robot, x)
        if np.all((rho >= robot.rho_min + margin) & (rho <= robot.rho_max - margin)):
            if abs(lines_indicator(robot, x)) >= min_indicator:
                out.append(x)
    return out


def fd_jac(f, z, h=H1):
    z = np.asarray(z, float)
    cols = []
    for k in range(z.size):
        e = np.zeros_like(z)
        e[k] = h
        cols.append((f(z + e) - f(z - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def dense_scan(robot, qa, n=40001):
    """Independent DGM: for φ on a fine grid, solve the legs-2,3-minus-leg-1 linear system
    for the position, locate sign changes of the leg-1 residual |X − A1|² − ρ1² and refine
    them by bisection. The residual has a double pole (→ +∞ on both sides) where the linear
    system is singular, so its sign changes are genuine roots."""
    A, b = geom(robot)
    qa = np.asarray(qa, float)

    def solve(phi):
        phi = np.atleast_1d(phi)
        c, s = np.cos(phi), np.sin(phi)
        r = np.stack([np.outer(c, b[:, 0]) - np.outer(s, b[:, 1]),
                      np.outer(s, b[:, 0]) + np.outer(c, b[:, 1])], -1)      # (P, 3, 2)
        o = r - A                                                          # |X + o_i| = ρ_i
        M = 2 * (o[:, 1:] - o[:, :1])
        k = qa[1:] ** 2 - qa[0] ** 2 - np.sum(o[:, 1:] ** 2, -1) + np.sum(o[:, :1] ** 2, -1)
        det = M[:, 0, 0] * M[:, 1, 1] - M[:, 0, 1] * M[:, 1, 0]
        good = np.abs(det) > 1e-14
        X = np.full((len(phi), 2), np.nan)
        X[good] = np.linalg.solve(M[good], k[good][..., None])[..., 0]
        f = np.where(good, np.sum((X - A[0]) ** 2, -1) - qa[0] ** 2, np.inf)
        return f, X

    phi = np.linspace(-np.pi, np.pi, n)
    f, _ = solve(phi)
    idx = np.flatnonzero(np.isfinite(f[:-1]) & np.isfinite(f[1:]) & (np.sign(f[:-1]) != np.sign(f[1:])))
    lo, hi = phi[idx], phi[idx + 1]
    flo = f[idx]
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        fm, _ = solve(mid)
        left = np.sign(fm) == np.sign(flo)
        lo, flo = np.where(left, mid, lo), np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    roots = 0.5 * (lo + hi)
    _, X = solve(roots)
    out = np.column_stack([X, roots]) if len(roots) else np.zeros((0, 3))
    return out[np.argsort(out[:, 2])]


# ---------------------------------------------------------------- first and second order
@pytest.mark.parametrize("name", list(ROBOTS))
def test_first_order_jacobians_match_finite_differences(name):
    """A = ∂h/∂x, B = ∂h/∂qa, Jx = ∂h_a/∂x, Ja = −∂h_a/∂qa, Jd = −∂h_a/∂qd (eqs. 1, 2),
    on and off the constraint manifold."""
    robot = ROBOTS[name]
    rng = np.random.default_rng(20261214)
    for k, x in enumerate(random_poses(robot, rng, 40)):
        qa = leg_lengths(robot, x)
        e = world_points(robot, x) - geom(robot)[0]
        qd = np.arctan2(e[:, 1], e[:, 0])
        if k % 2:  # off the manifold: the Jacobians are exact partial derivatives anyway
            qa = qa + rng.normal(size=3) * 0.02
            qd = qd + rng.normal(size=3) * 0.3
        kin = robot.kinematics(State(qa, qd, x, np.zeros(3), np.zeros(3), np.zeros(3)))
        want = dict(
            A=fd_jac(lambda z: closures(robot, z, qa, qd)[0], x),
            B=fd_jac(lambda z: closures(robot, x, z, qd)[0], qa),
            Jx=fd_jac(lambda z: closures(robot, z, qa, qd)[1], x),
            Ja=-fd_jac(lambda z: closures(robot, x, z, qd)[1], qa),
            Jd=-fd_jac(lambda z: closures(robot, x, qa, z)[1], qd))
        for key, w in want.items():
            np.testing.assert_allclose(getattr(kin, key), w, rtol=0, atol=ATOL1, err_msg=key)
        fo = robot.first_order(x, qa, qd)
        for got, key in zip(fo, ("A", "B", "Jx", "Ja", "Jd")):
            np.testing.assert_allclose(got, getattr(kin, key), rtol=0, atol=0, err_msg=key)


@pytest.mark.parametrize("name", list(ROBOTS))
def test_second_order_terms_match_finite_differences(name):
    """b and d are the velocity-quadratic parts of d²h/dt², d²h_a/dt² (eqs. 26, 27): along
    a straight line in (x, qa, qd) (zero accelerations) they are the second time
    derivative, taken by a Richardson-extrapolated central second difference."""
    robot = ROBOTS[name]
    rng = np.random.default_rng(7)
    for k, x in enumerate(random_poses(robot, rng, 40)):
        qa = leg_lengths(robot, x) + (rng.normal(size=3) * 0.02 if k % 2 else 0.0)
        qd = rng.uniform(-np.pi, np.pi, 3)
        xd = np.array([*rng.normal(size=2) * 0.5, rng.normal() * 3])
        qad, qdd = rng.normal(size=3) * 0.5, rng.normal(size=3) * 3
        kin = robot.kinematics(State(qa, qd, x, qad, qdd, xd))

        def H(t):
            return np.concatenate(closures(robot, x + xd * t, qa + qad * t, qd + qdd * t))

        def D(h):
            return (H(h) - 2 * H(0.0) + H(-h)) / h**2

        second = (4 * D(H2 / 2) - D(H2)) / 3
        np.testing.assert_allclose(kin.b, second[:3], rtol=0, atol=ATOL2)
        np.testing.assert_allclose(kin.d, second[3:], rtol=0, atol=ATOL2)


def test_state_velocities_satisfy_eqs_1_and_2():
    robot = ROBOTS["second"]
    rng = np.random.default_rng(11)
    for x in random_poses(robot, rng, 20, min_indicator=0.05):
        qa = robot.igm(x, WM)
        s = robot.state(x, qa, x_dot=rng.normal(size=3) * 0.3)
        e = world_points(robot, x) - geom(robot)[0]
        np.testing.assert_allclose(s.qd, np.arctan2(e[:, 1], e[:, 0]), rtol=0, atol=1e-15)
        # along the motion the closures stay zero to first order
        t = 1e-6
        h_p = np.concatenate(closures(robot, x + s.x_dot * t, qa + s.qa_dot * t, s.qd + s.qd_dot * t))
        h_m = np.concatenate(closures(robot, x - s.x_dot * t, qa - s.qa_dot * t, s.qd - s.qd_dot * t))
        np.testing.assert_allclose((h_p - h_m) / (2 * t), 0.0, rtol=0, atol=1e-9)
        # and the round trip from q̇a alone
        s2 = robot.state(x, qa, qa_dot=s.qa_dot)
        np.testing.assert_allclose(s2.x_dot, s.x_dot, rtol=0, atol=1e-9)


# ---------------------------------------------------------------- geometric models
@pytest.mark.parametrize("name", list(ROBOTS))
def test_igm_dgm_identities_every_assembly_mode(name):
    robot = ROBOTS[name]
    rng = np.random.default_rng(3)
    n_modes = set()
    for x in random_poses(robot, rng, 15, min_indicator=1e-3):
        qa = robot.igm(x, WM)
        np.testing.assert_allclose(qa, leg_lengths(robot, x), rtol=0, atol=1e-15)
        assert robot.working_mode(x, qa) == WM
        branches = robot.dgm_branches(qa)
        n_modes.add(len(branches))
        assert branches.shape[1] == 3 and np.all(np.diff(branches[:, 2]) > 0)
        assert np.all((branches[:, 2] > -np.pi) & (branches[:, 2] <= np.pi))
        # DGM∘IGM: x itself is a branch
        wrapped = np.array([x[0], x[1], np.angle(np.exp(1j * x[2]))])
        gap = [robot.branch_distance(b, wrapped) for b in branches]
        assert min(gap) < ATOL_DGM
        for y in branches:
            # IGM∘DGM: every branch has the leg lengths qa
            np.testing.assert_allclose(leg_lengths(robot, y), qa, rtol=0, atol=ATOL_DGM)
            # continuity picks it back, with or without its assembly-mode label
            np.testing.assert_allclose(robot.dgm(qa, previous=y + [1e-5, -1e-5, 1e-4]), y,
                                       rtol=0, atol=ATOL_DGM)
            mu = robot.assembly_mode(y, qa)
            assert mu == (1 if lines_indicator(robot, y) >= 0 else -1)
            np.testing.assert_allclose(robot.dgm(qa, mu, previous=y + 2 * np.pi * np.array([0, 0, 1])),
                                       y, rtol=0, atol=ATOL_DGM)   # φ compared modulo 2π
            assert robot.assembly_mode(robot.dgm(qa, mu), qa) == mu
    assert len(n_modes) >= 2


def test_dgm_against_independent_dense_scan():
    """Number and values of the DGM solutions against :func:`dense_scan`, for random qa in
    the strokes, the six-solution qa of the IPC robot and qa with none."""
    robot = ROBOTS["ipc"]
    rng = np.random.default_rng(12)
    cases = [rng.uniform(robot.rho_min, robot.rho_max, 3) for _ in range(16)]
    six = np.array([0.1498, 0.1538, 0.12])      # Innocenti & Parenti-Castelli's six-mode qa (cm → m)
    none = np.array([0.10, 0.10, 0.40])
    counts = []
    for qa in cases + [six, none]:
        got, want = robot.dgm_branches(qa), dense_scan(robot, qa)
        assert len(got) == len(want), (qa, got, want)
        counts.append(len(got))
        if len(got):
            np.testing.assert_allclose(got, want, rtol=0, atol=ATOL_SCAN)
    assert counts[-2] == 6 and counts[-1] == 0
    assert {0, 2, 4} <= set(counts)
    second = ROBOTS["second"]
    for x in random_poses(second, rng, 8):
        qa = leg_lengths(second, x)
        got, want = second.dgm_branches(qa), dense_scan(second, qa)
        assert len(got) == len(want)
        np.testing.assert_allclose(got, want, rtol=0, atol=ATOL_SCAN)


def test_dgm_where_the_elimination_is_singular():
    """At an orientation φ* where the legs-2,3-minus-leg-1 system is singular (its
    determinant D(φ*) = 0, found here from the geometry), a pose with that φ* shares it with
    a twin (the other intersection of the leg-1 and leg-2 circles) and the eliminant has
    only D²'s double root there, which the dense scan cannot see: the DGM must return both
    poses (to rounding, so they are polished) plus exactly the scan's other solutions."""
    robot = ROBOTS["ipc"]
    A, b = geom(robot)

    def D(phi):
        c, s = np.cos(phi), np.sin(phi)
        Rb = b @ np.array([[c, s], [-s, c]])
        return np.linalg.det(np.array([Rb[1] - (A[1] - A[0]), Rb[2] - (A[2] - A[0])]))

    grid = np.linspace(-np.pi, np.pi, 721)
    vals = np.array([D(p) for p in grid])
    roots = [brentq(D, grid[i], grid[i + 1], xtol=1e-16)
             for i in np.flatnonzero(np.sign(vals[:-1]) != np.sign(vals[1:]))]
    assert len(roots) == 2
    for phi in roots:
        for X in ([0.1, 0.1], [-0.05, 0.2]):
            x = np.array([*X, phi])
            qa = leg_lengths(robot, x)
            # the twin: the other intersection of the circles of legs 1 and 2 at φ*
            c2 = A[1] - world_points(robot, np.array([0.0, 0.0, phi]))[1]
            e = (c2 - A[0]) / np.linalg.norm(c2 - A[0])
            foot = A[0] + ((x[:2] - A[0]) @ e) * e
            twin = np.array([*(2 * foot - x[:2]), phi])
            np.testing.assert_allclose(leg_lengths(robot, twin), qa, rtol=0, atol=1e-13)
            got = robot.dgm_branches(qa)
            for pose in (x, twin):
                k = np.argmin([robot.branch_distance(g, pose) for g in got])
                np.testing.assert_allclose(got[k], pose, rtol=0, atol=ATOL_DGM)
            others = np.array([g for g in got if min(robot.branch_distance(g, x),
                                                     robot.branch_distance(g, twin)) > 1e-9])
            scan = dense_scan(robot, qa)
            assert len(others) == len(scan)
            if len(scan):
                np.testing.assert_allclose(others, scan, rtol=0, atol=ATOL_SCAN)


def test_dgm_near_a_fold_and_clip():
    """On the type 2 locus two assembly modes merge (a double root of the eliminant): the
    DGM still returns that pose. With qa that cannot be assembled, ``clip`` returns the
    least-squares pose of the closures: stationary (Aᵀh = 0, with A by finite differences
    of the closures written here) and, since h ≠ 0 there, type 2 singular."""
    robot = ROBOTS["ipc"]
    rng = np.random.default_rng(5)
    x0 = random_poses(robot, rng, 1, margin=0.03, min_indicator=0.05)[0]
    xs, _ = robot.nearest_singular(x0, WM)
    qs = leg_lengths(robot, xs)
    assert robot.in_workspace(xs)
    br = robot.dgm_branches(qs)
    wrapped = np.array([xs[0], xs[1], np.angle(np.exp(1j * xs[2]))])
    assert min(robot.branch_distance(b, wrapped) for b in br) < 1e-6
    # no real solution: every leg at its shortest and the third one longest
    qa = np.array([0.10, 0.10, 0.40])
    assert len(dense_scan(robot, qa)) == 0
    with pytest.raises(ValueError, match=r"cannot be assembled"):
        robot.dgm(qa, previous=xs)
    with pytest.raises(ValueError, match=r"clip=True needs a previous"):
        robot.dgm(qa, assembly_mode=1, clip=True)
    prev = np.array([0.05, 0.05, 0.5])
    x_ls = robot.dgm(qa, previous=prev, clip=True)
    h = closures(robot, x_ls, qa, np.zeros(3))[0]
    A = fd_jac(lambda z: closures(robot, z, qa, np.zeros(3))[0], x_ls)
    h_prev = closures(robot, prev, qa, np.zeros(3))[0]
    assert h @ h < h_prev @ h_prev
    np.testing.assert_allclose(A.T @ h / (np.linalg.norm(A) * np.linalg.norm(h)), 0.0,
                               rtol=0, atol=1e-8)
    assert abs(lines_indicator(robot, x_ls)) < 1e-6


# ---------------------------------------------------------------- singularities
@pytest.mark.parametrize("name", list(ROBOTS))
def test_type2_indicator_against_concurrency_of_the_leg_lines(name):
    robot = ROBOTS[name]
    rng = np.random.default_rng(21)
    poses = random_poses(robot, rng, 40)
    for x in poses:
        s = robot.type2_indicator(x, leg_lengths(robot, x))
        np.testing.assert_allclose(s, lines_indicator(robot, x), rtol=1e-12, atol=1e-15)
        assert -1 <= s <= 1
    # exact type 2 poses: roots of the independent concurrency distance along segments
    # (its sign also flips through infinity where lines 1 and 2 turn parallel: such
    # brackets are recognised by |distance| not vanishing at the "root" and skipped)
    found = 0
    for x in poses:
        d = rng.normal(size=3) * [0.05, 0.05, 1.0]
        f = lambda t: concurrency_distance(robot, x + t * d)  # noqa: E731
        ts = np.linspace(-1, 1, 41)
        fs = np.array([f(t) for t in ts])
        idx = np.flatnonzero(np.isfinite(fs[:-1]) & np.isfinite(fs[1:])
                             & (np.sign(fs[:-1]) != np.sign(fs[1:])))
        for i in idx:
            xs = x + brentq(f, ts[i], ts[i + 1], xtol=1e-15) * d
            if abs(concurrency_distance(robot, xs)) > 1e-12:
                continue
            assert abs(robot.type2_indicator(xs, leg_lengths(robot, xs))) < 1e-12
            found += 1
    assert found >= 10


def test_singularity_indicator_workspace_and_margins():
    robot = ROBOTS["ipc"]
    rng = np.random.default_rng(4)
    A, _ = geom(robot)
    pts = np.column_stack([rng.uniform(-0.4, 0.4, (500, 2)), rng.uniform(-np.pi, np.pi, 500)])
    rho = np.array([leg_lengths(robot, p) for p in pts])
    inside = np.all((rho >= robot.rho_min) & (rho <= robot.rho_max), axis=1)
    assert 20 < inside.sum() < 480
    np.testing.assert_array_equal(robot.in_workspace(pts), inside)
    inside_m = np.all((rho >= robot.rho_min + 0.01) & (rho <= robot.rho_max - 0.01), axis=1)
    np.testing.assert_array_equal(robot.in_workspace(pts, margin=0.01), inside_m)
    s = robot.singularity_indicator(pts.reshape(50, 10, 3), WM).reshape(-1)
    assert np.all(np.isnan(s[~inside]))
    np.testing.assert_allclose(s[inside], [lines_indicator(robot, p) for p in pts[inside]],
                               rtol=1e-12, atol=1e-15)
    x0, x1, y0, y1 = robot.bounding_box(pad=0.0)
    assert np.all((pts[inside, 0] >= x0) & (pts[inside, 0] <= x1)
                  & (pts[inside, 1] >= y0) & (pts[inside, 1] <= y1))
    # type 1 margin: 1 at mid-stroke, 0 on a limit, linear in between
    mid = 0.5 * (robot.rho_min + robot.rho_max)
    half = 0.5 * (robot.rho_max - robot.rho_min)
    assert robot.type1_margin(None, [mid, mid, mid]) == pytest.approx(1.0, abs=1e-15)
    assert robot.type1_margin(None, [mid, robot.rho_max, mid]) == 0.0
    assert robot.type1_margin(None, [robot.rho_min - 0.01, mid, mid]) == 0.0
    np.testing.assert_allclose(robot.type1_margin(None, [mid, mid, robot.rho_min + 0.3 * half]),
                               0.3, rtol=1e-12, atol=0)
    np.testing.assert_allclose(robot.x_weights, [1, 1, Lc_of(robot)], rtol=1e-15, atol=0)


def test_workspace_slice_and_type2_curves():
    robot = ROBOTS["ipc"]
    phi = 0.4
    X, Y, S = robot.workspace_slice(phi, n=80)
    assert X.shape == Y.shape == S.shape == (80, 80)
    k = np.flatnonzero(np.isfinite(S.ravel()))
    assert k.size > 50
    for i in k[:: max(1, k.size // 30)]:
        x = np.array([X.ravel()[i], Y.ravel()[i], phi])
        np.testing.assert_allclose(S.ravel()[i], lines_indicator(robot, x), rtol=1e-12, atol=1e-15)
    curves = robot.type2_curves(phi, n=120)
    assert curves
    pts = np.concatenate(curves)
    assert pts.shape[1] == 2 and len(pts) > 50
    vals = np.array([lines_indicator(robot, np.array([p[0], p[1], phi])) for p in pts])
    rho = np.array([leg_lengths(robot, np.array([p[0], p[1], phi])) for p in pts])
    inside = np.all((rho >= robot.rho_min) & (rho <= robot.rho_max), axis=1)
    assert inside.mean() > 0.95
    assert np.max(np.abs(vals[inside])) < 1e-9


def test_nearest_singular_is_on_the_locus_stationary_and_nearest():
    """x_s lies on the type 2 surface (independent line test), the weighted offset is
    normal to the surface there (a stationary point of the distance), and no point of
    the surface found by bisection along 300 random rays from p is nearer."""
    robot = ROBOTS["ipc"]
    rng = np.random.default_rng(9)
    W = np.array([1.0, 1.0, Lc_of(robot)])
    for p in random_poses(robot, rng, 4, min_indicator=0.02):
        xs, dist = robot.nearest_singular(p, WM)
        assert abs(lines_indicator(robot, xs)) < 1e-10
        y = (xs - p) * W
        np.testing.assert_allclose(dist, np.linalg.norm(y), rtol=1e-14, atol=0)
        g = fd_jac(lambda yy: np.atleast_1d(lines_indicator(robot, p + yy / W)), y, h=1e-7)[0]
        sin_angle = np.linalg.norm(np.cross(y, g)) / (np.linalg.norm(y) * np.linalg.norm(g))
        assert sin_angle < 1e-6
        D = rng.normal(size=(300, 3))
        D /= np.linalg.norm(D, axis=1, keepdims=True)
        ts = np.linspace(0, 3 * dist, 61)
        vals = lines_indicator(robot, p + ts[None, :, None] * D[:, None, :] / W)   # (300, 61)
        best = np.inf
        for k in range(len(D)):
            i = np.flatnonzero(np.sign(vals[k, :-1]) != np.sign(vals[k, 1:]))
            if i.size:
                best = min(best, brentq(lambda t: lines_indicator(robot, p + t * D[k] / W),
                                        ts[i[0]], ts[i[0] + 1], xtol=1e-14))
        assert best >= dist - 1e-9
        assert best < 1.5 * dist      # the rays did probe the neighbourhood


# ---------------------------------------------------------------- dynamics
def kinetic_energy(robot, q, w):
    """T of the platform and legs in q = (ρ, θ, x) (9,), written from the parameters:
    platform ½ m |v_G|² + ½ Izz φ̇² (centre of mass c, default centroid; Izz default the
    uniform triangular plate); legs ½ I_leg θ̇² + ½ m_slider (ρ̇² + ρ² θ̇²). Complex-safe
    (no abs/conj), for complex-step derivatives."""
    _, b = geom(robot)
    c = b.mean(axis=0) if robot.c is None else np.asarray(robot.c, float)
    izz = robot.Izz if robot.Izz is not None else robot.m * (
        np.sum((b[1] - b[0]) ** 2) + np.sum((b[2] - b[1]) ** 2) + np.sum((b[0] - b[2]) ** 2)) / 36
    rho, x = q[:3], q[6:]
    rd, thd, xd = w[:3], w[3:6], w[6:]
    phi = x[2]
    vG = xd[:2] + xd[2] * np.array([-np.sin(phi) * c[0] - np.cos(phi) * c[1],
                                    np.cos(phi) * c[0] - np.sin(phi) * c[1]])
    T = 0.5 * robot.m * (vG[0] * vG[0] + vG[1] * vG[1]) + 0.5 * izz * xd[2] * xd[2]
    I_leg, ms = np.asarray(robot.I_leg), np.asarray(robot.m_slider)
    return T + np.sum(0.5 * I_leg * thd * thd + 0.5 * ms * (rd * rd + rho * rho * thd * thd))


def lagrange_efforts(robot, q, w, a):
    """d/dt ∂T/∂q̇ − ∂T/∂q along q(t) = q + w t + ½ a t²: inner derivatives by complex
    step (exact to rounding), the time derivative by a Richardson central difference."""
    hc = 1e-30
    eye = np.eye(9)

    def dT_dw(qq, ww):
        return np.array([kinetic_energy(robot, qq, ww + 1j * hc * e).imag / hc for e in eye])

    def p_at(t):
        return dT_dw(q + w * t + 0.5 * a * t**2, w + a * t)

    def ddt(dt):
        return (p_at(dt) - p_at(-dt)) / (2 * dt)

    dt = 1e-3
    dpdt = (4 * ddt(dt / 2) - ddt(dt)) / 3
    dTdq = np.array([kinetic_energy(robot, q + 1j * hc * e, w + 0j).imag / hc for e in eye])
    return dpdt - dTdq


@pytest.mark.parametrize("legs", ["massless", "massive"])
def test_dynamics_against_lagrangian_finite_differences(legs):
    """τ_a = Ma q̈ + ca, τ_d = Md q̈ + cd, w_x = Mx ẍ + cx (eqs. 9–11) equal the Lagrange
    efforts of the kinetic energy written here (friction excluded, checked apart)."""
    robot = ROBOTS["second"] if legs == "massive" else ROBOTS["ipc"]
    rng = np.random.default_rng(8)
    for x in random_poses(robot, rng, 12):
        qa = leg_lengths(robot, x)
        qd = rng.uniform(-np.pi, np.pi, 3)          # Lagrange terms need no closure
        w = np.concatenate([rng.normal(size=3) * 0.3, rng.normal(size=3) * 2,
                            [*rng.normal(size=2) * 0.3, rng.normal() * 2]])
        a = rng.normal(size=9) * 5
        s = State(qa, qd, x, w[:3], w[3:6], w[6:])
        dyn = robot.dynamics(s)
        fric = np.asarray(robot.fs) * np.sign(w[:3]) + np.asarray(robot.fv) * w[:3]
        got = np.concatenate([dyn.Ma @ a[:6] + dyn.ca - fric, dyn.Md @ a[:6] + dyn.cd,
                              dyn.Mx @ a[6:] + dyn.cx])
        want = lagrange_efforts(robot, np.concatenate([qa, qd, x]), w, a)
        # Richardson with dt = 1e-3 on O(10) efforts: truncation ~dt⁴ q⁽⁵⁾, rounding ~eps/dt
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    assert dyn.Mx.shape == (3, 3) and dyn.Ma.shape == (3, 6) and dyn.Md.shape == (3, 6)
    np.testing.assert_allclose(dyn.Mx, dyn.Mx.T, rtol=0, atol=0)
    assert np.all(np.linalg.eigvalsh(dyn.Mx) > 0)


def test_default_platform_inertia_is_the_uniform_triangle():
    """Izz = m (a² + b² + c²)/36 about the centroid of a uniform triangular plate, checked
    against a quadrature of r² over the triangle; Mx couples φ through the centroid."""
    robot = ROBOTS["ipc"]
    _, b = geom(robot)
    g = b.mean(axis=0)
    # the edge-midpoint rule integrates quadratics exactly over a triangle
    mids = 0.5 * (b + np.roll(b, -1, axis=0))
    Izz_num = robot.m * np.mean(np.sum((mids - g) ** 2, axis=1))
    s = State(np.ones(3) * 0.2, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
    Mx = robot.dynamics(s).Mx
    np.testing.assert_allclose(Mx[2, 2] - robot.m * g @ g, Izz_num, rtol=1e-14, atol=0)
    np.testing.assert_allclose(Mx[:2, 2], robot.m * np.array([-g[1], g[0]]), rtol=1e-14, atol=0)


def test_closures_friction_scaled_and_dgm_consistent():
    robot = ROBOTS["second"]
    rng = np.random.default_rng(14)
    A, _ = geom(robot)
    for x in random_poses(robot, rng, 10):
        qa = rng.uniform(robot.rho_min, robot.rho_max, 3)
        qd = rng.uniform(-np.pi, np.pi, 3)
        h, ha = robot.closures(x, qa, qd)
        e = world_points(robot, x) - A
        np.testing.assert_allclose(h, np.linalg.norm(e, axis=1) - qa, rtol=0, atol=1e-15)
        np.testing.assert_allclose(ha, closures(robot, x, qa, qd)[1], rtol=0, atol=1e-15)
        on = robot.closures(x, robot.igm(x, WM), robot.passive(x, None))
        np.testing.assert_allclose(np.concatenate(on), 0.0, rtol=0, atol=1e-15)
        hb, hab = robot.closures(x[None], qa[None], qd[None])   # the array path, one row
        np.testing.assert_allclose(hb[0], h, rtol=0, atol=1e-16)
        np.testing.assert_allclose(hab[0], ha, rtol=0, atol=1e-16)
    v = np.array([0.02, -0.001, 0.0])
    fs, fv = np.asarray(robot.fs), np.asarray(robot.fv)
    np.testing.assert_allclose(robot.friction(v), fs * np.sign(v) + fv * v, rtol=1e-15, atol=0)
    np.testing.assert_allclose(robot.friction(v, 0.01), fs * np.tanh(v / 0.01) + fv * v,
                               rtol=1e-15, atol=0)
    sc = robot.scaled({"m": 1.1, "Izz": 0.9, "fs2": 2.0, "fv3": 0.5, "I_leg1": 3.0,
                       "m_slider2": 1.5})
    assert sc.m == pytest.approx(0.88) and sc.Izz == pytest.approx(1.35e-3)
    assert sc.fs == (robot.fs[0], 2 * robot.fs[1], robot.fs[2])
    assert sc.fv[2] == pytest.approx(0.5 * robot.fv[2]) and sc.I_leg[0] == pytest.approx(6e-3)
    assert sc.m_slider[1] == pytest.approx(0.45) and sc.A2 == robot.A2
    with pytest.raises(ValueError, match="unknown dynamic parameters"):
        robot.scaled({"rho_max": 1.1})
    # dgm_consistent: the nearest branch, or the least-squares pose and its own joints
    ipc = ROBOTS["ipc"]
    x = np.array([0.05, 0.10, 0.3])
    qa = ipc.igm(x, WM)
    got, used = ipc.dgm_consistent(qa, x + 1e-4)
    np.testing.assert_allclose(got, x, rtol=0, atol=ATOL_DGM)
    assert used is qa or np.array_equal(used, qa)
    bad, prev = np.array([0.10, 0.10, 0.40]), np.array([0.05, 0.05, 0.5])
    got, used = ipc.dgm_consistent(bad, prev)
    np.testing.assert_allclose(used, leg_lengths(ipc, got), rtol=0, atol=1e-15)
    assert len(ipc.dgm_branches(used)) >= 1
    h_got, h_prev = closures(ipc, got, bad, np.zeros(3))[0], closures(ipc, prev, bad, np.zeros(3))[0]
    assert h_got @ h_got < h_prev @ h_prev
    # a reading a little off the assembly (noise at a singularity): the local least-squares
    # pose reached from the prediction, type 2 singular, next to it
    xs = ipc.nearest_singular(np.array([0.0811, 0.1223, 0.3]), WM)[0]
    qs = ipc.igm(xs, WM)
    projected = 0
    for sign in (1.0, -1.0):
        q_read = qs + sign * 1e-6
        got, used = ipc.dgm_consistent(q_read, xs + 1e-5)
        np.testing.assert_allclose(used, leg_lengths(ipc, got), rtol=0, atol=1e-15)
        assert ipc.branch_distance(got, xs) < 1e-3
        if not np.array_equal(used, q_read):
            projected += 1
            assert abs(lines_indicator(ipc, got)) < 1e-6      # a type 2 pose
    assert projected >= 1          # one side of the singularity cannot be assembled


# ---------------------------------------------------------------- validation
MIRROR = dict(A1=(0.0, 0.0), A2=(0.15, 0.0), A3=(0.0, 0.10), b2=(0.15, 0.0), b3=(0.0, -0.10))


@pytest.mark.parametrize("kwargs, match", [
    (dict(A1=(np.nan, 0.0)), "A1 must be finite"),
    (dict(A2=(0.1, 0.0, 0.0)), r"A2 must have shape \(2,\)"),
    (dict(b3=(np.inf, 0.0)), "b3 must be finite"),
    (dict(A3=(0.3, 0.0)), "base points .* collinear"),
    (dict(b3=(0.3408, 0.0)), "platform points .* collinear"),
    (dict(rho_min=-0.1), "rho_min must be >= 0"),
    (dict(rho_max=0.10), "rho_max must be > rho_min"),
    (dict(rho_max=np.nan), "rho_max must be a finite length"),
    (dict(m=0.0), "m must be a finite platform mass > 0"),
    (dict(m=np.inf), "m must be a finite platform mass"),
    (dict(Izz=0.0), "Izz must be a finite platform inertia > 0"),
    (dict(c=(0.0, np.nan)), "c must be finite"),
    (dict(fs=(0.5, -0.1, 0.5)), "fs must be >= 0"),
    (dict(fv=(2.0, 2.0)), r"fv must have shape \(3,\)"),
    (dict(I_leg=(0.0, -1e-3, 0.0)), "I_leg must be >= 0"),
    (dict(m_slider=(0.0, np.nan, 0.0)), "m_slider must be finite"),
    (dict(working_mode_default=(1, -1, 1)), r"must be \(1, 1, 1\)"),
    (dict(A2=(10.0, 0.0)), "no platform pose is reachable"),
    (dict(rho_min=0.0, rho_max=0.01), "no platform pose is reachable"),
    (MIRROR, "mirror image of the base"),
])
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ThreeRPR.ipc(**kwargs)


def test_bad_inputs_raise():
    robot = ROBOTS["ipc"]
    with pytest.raises(ValueError, match="outside the workspace"):
        robot.igm([1.0, 0.0, 0.0], WM)
    with pytest.raises(ValueError, match="x must be finite"):
        robot.igm([np.nan, 0.1, 0.0], WM)
    with pytest.raises(ValueError, match=r"x must have shape \(3,\)"):
        robot.igm([0.05, 0.1], WM)
    with pytest.raises(ValueError, match=r"working_mode must be \(1, 1, 1\)"):
        robot.igm([0.05, 0.1, 0.3], (1, -1, 1))
    with pytest.raises(ValueError, match=r"working_mode must be \(1, 1, 1\)"):
        robot.singularity_indicator([0.05, 0.1, 0.3], 1)
    with pytest.raises(ValueError, match="qa must be finite"):
        robot.dgm_branches([np.nan, 0.2, 0.2])
    with pytest.raises(ValueError, match="qa must be positive"):
        robot.dgm_branches([-0.1, 0.2, 0.2])
    with pytest.raises(ValueError, match="assembly_mode must be"):
        robot.dgm([0.2, 0.2, 0.2], 0)
    with pytest.raises(ValueError, match="needs an assembly_mode"):
        robot.dgm([0.2, 0.2, 0.2])
    with pytest.raises(ValueError, match="previous must be finite"):
        robot.dgm([0.2, 0.2, 0.2], previous=[0.0, np.inf, 0.0])
    with pytest.raises(ValueError, match="qa must be finite"):
        robot.type1_margin(None, [0.2, np.nan, 0.2])
    with pytest.raises(ValueError, match="p must be finite"):
        robot.nearest_singular([np.nan, 0.1, 0.0], WM)
    with pytest.raises(ValueError, match="n must be an integer"):
        robot.workspace_slice(0.0, n=1)
    with pytest.raises(ValueError, match="phi must be finite"):
        robot.type2_curves(np.nan)
    assert robot.replace(m=2.0).m == 2.0 and robot.m == 1.0
    assert robot.coordinate_names == ("x", "y", "phi") and robot.joint_units == ("m",) * 3
    assert (robot.n_dof, robot.n_d) == (3, 3) and robot.working_mode_default == WM


def test_shifted_geometry_moves_the_joints_it_names():
    """Calibration errors on base and platform joints: the shifted robot's IGM equals leg
    lengths measured on the independently built shifted points."""
    robot = ROBOTS["ipc"]
    sh = robot.shifted({"A2x": 0.003, "A3y": -0.002, "b2y": 0.001})
    A, b = geom(robot)
    A[1, 0] += 0.003
    A[2, 1] -= 0.002
    b[1, 1] += 0.001
    x = np.array([0.05, 0.10, 0.3])
    c, s = np.cos(x[2]), np.sin(x[2])
    p = x[:2] + b @ np.array([[c, s], [-s, c]])
    np.testing.assert_allclose(sh.igm(x, WM), np.linalg.norm(p - A, axis=1), rtol=0, atol=1e-14)
    assert np.max(np.abs(sh.igm(x, WM) - robot.igm(x, WM))) > 5e-4
    with pytest.raises(ValueError, match="unknown geometric values"):
        robot.shifted({"A4x": 0.001})
