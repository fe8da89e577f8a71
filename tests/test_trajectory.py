"""Crossing trajectories (issue 3): eq. 61 segment, quintic blends, the Table 2 preset,
criterion design, refusals."""

import json

import numpy as np
import pytest

from pkmcross import FiveBar
from pkmcross.reference import (TrajectoryError, criterion_at, design_acceleration, paper_table2,
                                plan_crossing)

ROBOT = FiveBar.ls2n()
# continuity across t_si, t_so: both sides are polynomials evaluated at the same instant;
# the quintic is solved to ~1e-15 relative on values ≤ 10 m/s²
CONT_TOL = 1e-9


@pytest.fixture(scope="module")
def table2():
    return paper_table2(ROBOT)


def _one_sided(seg, t, eps=1e-12):
    a = seg.evaluate(np.array([t - eps]))
    b = seg.evaluate(np.array([t + eps]))
    return a, b


def test_continuity_at_blend_instants(table2):
    for seg in table2.segments:
        for t in (seg.t_si, seg.t_so):
            (xa, va, aa), (xb, vb, ab) = _one_sided(seg, t)
            # values may move by at most |v| eps, |a| eps over the 2e-12 s gap
            np.testing.assert_allclose(xa, xb, rtol=0, atol=CONT_TOL)
            np.testing.assert_allclose(va, vb, rtol=0, atol=CONT_TOL)
            np.testing.assert_allclose(aa, ab, rtol=0, atol=CONT_TOL)


def test_boundary_values(table2):
    A, B = np.array([0.0, 0.15]), np.array([0.0, 0.02])
    for t, p in ((0.0, A), (0.7, B), (1.4, A)):
        x, v, a = table2.cartesian(t)
        np.testing.assert_allclose(x, p, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, rtol=0, atol=1e-12)
    # the second segment starts where and as the first ends: at rest at B, from both sides
    for t in (0.7 - 1e-9, 0.7 + 1e-9):
        x, v, a = table2.cartesian(t)
        np.testing.assert_allclose(x, B, rtol=0, atol=1e-12)
        np.testing.assert_allclose(v, 0.0, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a, 0.0, rtol=0, atol=1e-6)   # |jerk| ≲ 1e3 m/s³ × 1e-9 s


def _indicator(tr, t):
    """r_1 × r_2 /(l12 l22) along the reference at t, from the geometry (elbows of the IGM
    joints): zero exactly on the type 2 locus, its sign the assembly mode."""
    x = tr.cartesian(t)[0]
    q = ROBOT.igm(x, ROBOT.working_mode_default)
    r = [x - (np.asarray(base) + l * np.array([np.cos(qi), np.sin(qi)]))
         for base, l, qi in ((ROBOT.A11, ROBOT.l11, q[0]), (ROBOT.A21, ROBOT.l21, q[1]))]
    return (r[0][0] * r[1][1] - r[0][1] * r[1][0]) / (ROBOT.l12 * ROBOT.l22)


@pytest.mark.parametrize("snap", [False, True], ids=["printed", "snapped"])
def test_located_crossings_are_the_zeros_of_the_indicator(snap):
    """The located crossing t_c is where the reference meets the locus: the indicator
    (computed here from the geometry) vanishes there (slope ≈ 7 /s, so 1e-12 ↔ 1.4e-13 s)
    and changes sign from the recorded mode before to the mode after; it is the only sign
    change of the segment (on a 1 ms grid). Printed S lies 0.4 mm off the locus, so t_c is
    not t_s: one Newton step from t_s predicts it to 1e-5 s (second order: measured
    offset 1.3993e-3 s, Newton 1.3954e-3 s); snapped S is on it, and t_c = t_s."""
    tr = paper_table2(ROBOT, snap=snap)
    for seg, c in zip(tr.segments, tr.crossings):
        assert abs(_indicator(tr, c.t_s)) < 1e-12
        assert np.sign(_indicator(tr, c.t_s - 1e-9)) == c.assembly_mode_before
        assert np.sign(_indicator(tr, c.t_s + 1e-9)) == c.assembly_mode_after
        grid = np.linspace(seg.t0 + 1e-3, seg.tf - 1e-3, 699)
        s = np.array([_indicator(tr, ti) for ti in grid])
        assert np.count_nonzero(np.sign(s[:-1]) != np.sign(s[1:])) == 1
        if snap:
            assert abs(c.t_s - seg.t_s) < 1e-12
        else:
            slope = (_indicator(tr, seg.t_s + 1e-6) - _indicator(tr, seg.t_s - 1e-6)) / 2e-6
            newton = seg.t_s - _indicator(tr, seg.t_s) / slope
            assert abs(c.t_s - seg.t_s) > 1e-3
            assert abs(c.t_s - newton) < 1e-5


def test_output_shapes(table2):
    x, v, a = table2.cartesian(0.3)
    assert x.shape == v.shape == a.shape == (2,)
    x, v, a = table2.cartesian(np.linspace(0, 1.4, 7))
    assert x.shape == v.shape == a.shape == (7, 2)
    q, qd, qdd = table2.joint(np.linspace(0, 1.4, 5))
    assert q.shape == qd.shape == qdd.shape == (5, 2)


def test_joint_derivatives_match_finite_differences(table2):
    """q̇a and q̈a (eqs. 1, 26 solved with B) vs central differences of qa(t) = IGM(x(t))."""
    h = 1e-5
    t = np.linspace(0.02, 1.38, 137)
    # away from the crossings and from the blend instants, where the jerk jumps
    breaks = [c.t_s for c in table2.crossings] + [getattr(s, k) for s in table2.segments
                                                   for k in ("t0", "t_si", "t_so", "tf")]
    t = t[np.min(np.abs(t[:, None] - np.array(breaks)), axis=1) > 1e-3]
    q, qd, qdd = table2.joint(t)
    qp, _, _ = table2.joint(t + h)
    qm, _, _ = table2.joint(t - h)
    # truncation h²/6 |q'''| with |q'''| ≲ 1e4 rad/s³ → 2e-7 rad/s; rounding eps/h ~ 1e-11
    np.testing.assert_allclose(qd, (qp - qm) / (2 * h), rtol=0, atol=1e-6)
    # second difference: truncation h²/12 |q''''| ≲ 1e-4, rounding eps/h² ~ 1e-6 rad/s²
    np.testing.assert_allclose(qdd, (qp - 2 * q + qm) / h**2, rtol=0, atol=1e-2)


def test_everything_finite_at_crossing(table2):
    for c in table2.crossings:
        q, qd, qdd = table2.joint(c.t_s)
        assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))
        assert abs(ROBOT.assembly_indicator(c.point, q)) < 1e-10  # really at the singularity


def test_assembly_mode_changes_at_each_crossing(table2):
    before = [c.assembly_mode_before for c in table2.crossings]
    after = [c.assembly_mode_after for c in table2.crossings]
    assert before == [1, -1] and after == [-1, 1]
    m = table2.planned_mode(np.array([0.0, 1.4]))
    assert m[0] == m[1] == 1
    assert table2.planned_mode(np.array([0.7]))[0] == -1
    assert [round(c.t_s, 2) for c in table2.crossings] == [0.35, 1.15]


def test_criterion_residuals_printed_and_snapped(table2):
    """Table 2 as printed meets eq. (59) to the digits printed (residual ~2e-3, 0.11°);
    snapped and redesigned it meets it to rounding (tolerance 1e-12)."""
    res = [c.criterion_residual for c in table2.crossings]
    print(f"\nprinted S: residuals {res}")
    assert all(r < 5e-3 for r in res)
    snapped = paper_table2(ROBOT, snap=True)
    res_s = [c.criterion_residual for c in snapped.crossings]
    print(f"snapped S: residuals {res_s}")
    assert all(r < 1e-12 for r in res_s)
    # the redesign keeps the printed norms
    for seg, row in zip(snapped.segments, ([2.0, 0.469], [1.0, 0.234])):
        np.testing.assert_allclose(np.linalg.norm(seg.xdd_s), np.linalg.norm(row), rtol=1e-12)


def test_design_acceleration_is_eq59():
    """For massless distal links, the designed acceleration is along the distal links."""
    xs, _ = ROBOT.nearest_singular([-0.048, 0.067], ROBOT.working_mode_default)
    a = design_acceleration(ROBOT, xs, [0, -0.374], 2.0, ROBOT.working_mode_default, [1, 0])
    qs = ROBOT.igm(xs, ROBOT.working_mode_default)
    assert ROBOT.criterion_eq59(xs, qs, a) < 1e-12
    assert np.linalg.norm(a) == pytest.approx(2.0)
    assert criterion_at(ROBOT, xs, [0, -0.374], a, ROBOT.working_mode_default) < 1e-12


def _spec(**over):
    s = dict(x_start=(0.0, 0.15), x_end=(0.0, 0.02), x_s=(-0.048, 0.067), xd_s=(0.0, -0.374),
             xdd_s=(2.0, 0.469), t0=0.0, t_si=0.25, t_s=0.35, t_so=0.45, tf=0.7)
    s.update(over)
    return s


@pytest.mark.parametrize("over, match", [
    (dict(x_start=(0.0, 0.30)), "x_start=.* not reachable"),
    (dict(x_end=(0.5, 0.0)), "x_end=.* not reachable"),
    (dict(x_start=(np.nan, 0.1)), "must be finite"),
    (dict(xd_s=(0.0, 0.0)), "crossing velocity .* is zero"),
    (dict(xdd_s=(2.0, 0.7)), "violates the type 2 criterion"),
    (dict(t_si=0.36), "times must be ordered"),
    (dict(tf=0.45), "times must be ordered"),
    (dict(x_end=(0.0, 0.12)), "changes assembly mode 2 times"),
    (dict(x_start=(0.0, 0.14), x_end=(0.0, 0.10), x_s=(0.0, 0.12), xd_s=(0.0, -0.05),
          xdd_s=(0.0, 0.0)), "changes assembly mode 0 times"),
])
def test_refusals(over, match):
    with pytest.raises(TrajectoryError, match=match):
        plan_crossing(ROBOT, [_spec(**over)])


def test_refusal_tangent_velocity():
    xs, _ = ROBOT.nearest_singular([-0.048, 0.067], ROBOT.working_mode_default)
    h = 1e-6
    g = np.array([(ROBOT.singularity_indicator(xs + h * e, (1, -1))
                   - ROBOT.singularity_indicator(xs - h * e, (1, -1))) / (2 * h) for e in np.eye(2)])
    tangent = np.array([-g[1], g[0]]) / np.linalg.norm(g) * 0.3
    with pytest.raises(TrajectoryError, match="tangent to the type 2"):
        plan_crossing(ROBOT, [_spec(x_s=xs, xd_s=tangent)])


def test_refusal_type1_on_path():
    # a start point on leg 1's outer boundary (proximal and distal links aligned)
    start = np.array([-0.059, 0.0]) + (0.18 - 1e-12) * np.array([np.cos(1.2), np.sin(1.2)])
    with pytest.raises(TrajectoryError, match="type 1 singularity on the path at t=0.0000"):
        plan_crossing(ROBOT, [_spec(x_start=start)])


def test_user_crossing_elsewhere_on_locus_and_second_geometry():
    """A crossing at another point of the locus (right-hand side), and on a second geometry."""
    for robot, start, end, guess, v in (
        (ROBOT, (0.0, 0.15), (0.0, 0.02), (0.06, 0.06), (0.0, -0.3)),
        (FiveBar(A11=(-0.10, 0.0), A21=(0.10, 0.0), l11=0.12, l12=0.15, l21=0.12, l22=0.15,
                 zz11=0.02, zz21=0.02, m3=0.5), None, None, None, None),
    ):
        wm = robot.working_mode_default
        if start is None:
            locus = np.concatenate(robot.type2_locus(wm))
            top = locus[np.argmax(locus[:, 1])]
            guess = top
            start, end = (top[0], top[1] + 0.06), (top[0], top[1] - 0.06)
            v = (0.0, -0.3)
        xs, _ = robot.nearest_singular(guess, wm)
        tr = plan_crossing(robot, [_spec(x_start=start, x_end=end, x_s=xs, xd_s=v, xdd_s=(1.0, 0.5))],
                           design=True)
        c = tr.crossings[0]
        assert c.assembly_mode_before == -c.assembly_mode_after
        assert c.criterion_residual < 1e-10
        q, qd, qdd = tr.joint(np.linspace(0, 0.7, 50))
        assert np.all(np.isfinite(qdd))


def test_trajectory_cli_writes_files(tmp_path):
    from pkmcross.cli import main
    assert main(["trajectory", "--preset", "paper-table2", "--out", str(tmp_path), "--samples", "201"]) == 0
    data = json.loads((tmp_path / "trajectory.json").read_text())
    assert len(data["crossings"]) == 2
    for c in data["crossings"]:
        assert {"t_s", "point", "criterion_residual", "assembly_mode_before",
                "assembly_mode_after"} <= set(c)
    rows = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    assert rows.shape == (201, 14)
    for f in ("trajectory.png", "trajectory_time.png"):
        assert (tmp_path / f).stat().st_size > 10_000


def test_trajectory_cli_refuses_before_writing(tmp_path, capsys):
    from pkmcross.cli import main
    out = tmp_path / "nothing"
    rc = main(["trajectory", "--start", "0", "0.15", "--end", "0", "0.02", "--cross", "-0.048",
               "0.067", "--velocity", "0", "-0.374", "--acceleration", "2", "0.7",
               "--times", "0", "0.25", "0.35", "0.45", "0.7", "--out", str(out)])
    assert rc == 2
    assert "violates the type 2 criterion" in capsys.readouterr().err
    assert not out.exists()
