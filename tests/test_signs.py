"""Crossings counted across exact zeros of the indicator (issue 20).

Each case puts a sample *exactly* on the singular locus — by construction, so that the
indicator is 0.0 on every machine — and checks every place that counts crossings: the
shared sign-change helper, the trajectory planner's crossing location, the planned mode
labels, and the run metrics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from pkmcross import FiveBar
from pkmcross.core.signs import crossing_times, end_sides, side_labels, sign_changes
from pkmcross.reference import plan_crossing
from pkmcross.simulation.metrics import locate_crossings

NAN = float("nan")


@pytest.mark.parametrize("s, expected", [
    ([-2.0, -1.0, 1.0, 2.0], [(1, 2, -1, 1)]),                 # plain change
    ([-1.0, 0.0, 1.0], [(0, 2, -1, 1)]),                       # a sample exactly on the locus
    ([1.0, 0.0, 0.0, 0.0, -1.0], [(0, 4, 1, -1)]),             # a run of zeros
    ([-1.0, 0.0, -1.0], []),                                   # a touch: no crossing
    ([0.0, 0.0, 1.0, -1.0, 0.0], [(2, 3, 1, -1)]),             # zeros at both ends
    ([1.0, NAN, NAN, -1.0], [(0, 3, 1, -1)]),                  # the side changed in a NaN gap
    ([1.0, NAN, 1.0], []),
    ([0.0, 0.0], []),
    ([], []),
])
def test_sign_changes(s, expected):
    assert [tuple(c) for c in sign_changes(s)] == expected


def test_side_labels_change_once_per_crossing_and_never_at_a_touch():
    s = np.array([0.0, -1.0, 0.0, 1.0, 1.0, 0.0, 1.0, NAN, -1.0])
    lab = side_labels(s)
    assert lab.tolist() == [-1, -1, -1, 1, 1, 1, 1, 0, -1]
    assert end_sides(s) == (-1, -1)
    assert side_labels([0.0, 0.0]).tolist() == [1, 1]       # no side known: the default
    assert end_sides([0.0, NAN]) == (0, 0)


def test_crossing_time_is_the_zero_sample_or_the_interpolated_root():
    t = np.arange(6) * 0.1
    (tc, c, gap), = crossing_times(t, [-3.0, -1.0, 0.0, 0.0, 2.0, 3.0])
    assert tc == pytest.approx(0.25, abs=1e-15) and not gap        # middle of the zero run
    (tc, c, gap), = crossing_times(t[:2], [-1.0, 3.0])
    assert tc == pytest.approx(0.025, abs=1e-15) and not gap       # linear: 0.1 · 1/4
    (tc, c, gap), = crossing_times(t[:4], [-1.0, NAN, NAN, 2.0])
    assert tc == pytest.approx(0.1, abs=1e-15) and gap             # 0.3 · 1/3, across a gap


def test_run_metrics_locate_a_crossing_through_an_exact_zero():
    t = np.linspace(0.0, 1.0, 11)
    ind = np.array([-5, -4, -3, -2, -1, 0, 1, 2, 3, 4, 5], float)   # exactly 0 at t = 0.5
    ev = locate_crossings(t, ind, len(t))
    assert len(ev) == 1
    assert (ev[0].t, ev[0].mode_before, ev[0].mode_after) == (0.5, -1, 1)
    # only the first n samples count: n = 5 stops before the zero
    assert locate_crossings(t, ind, 5) == []


@dataclass(frozen=True)
class _OnGridFiveBar(FiveBar):
    """The LS2N five-bar whose type 2 indicator is exactly 0.0 within 1e-12 m of ``x_hit``
    (the point the test puts on a sample of the planner's grid): the rounding that makes it
    0.0 on some machines, made to happen on every machine. Elsewhere it is the five-bar's."""

    x_hit: tuple = (0.0, 0.0)

    def singularity_indicator(self, x, working_mode):
        s = np.array(super().singularity_indicator(x, working_mode), float)
        x = np.atleast_2d(np.asarray(x, float))
        on = np.linalg.norm(x - np.asarray(self.x_hit), axis=-1) < 1e-12
        s = np.where(on.reshape(s.shape), 0.0, s) if s.ndim else (0.0 if on[0] else s)
        return s


def test_plan_crossing_with_the_crossing_time_on_a_sample():
    """The failure of issue 20: t_s = 0.35 s falls on sample 1000 of the 2001-sample
    location grid of [0, 0.7] s; with the indicator exactly 0.0 there a sign-product test saw
    no crossing and refused a valid plan ("changes assembly mode 0 times")."""
    robot = FiveBar.ls2n()
    wm = robot.working_mode_default
    xs, _ = robot.nearest_singular((0.06, 0.06), wm)
    spec = dict(t0=0.0, t_si=0.25, t_s=0.35, t_so=0.45, tf=0.7, x_start=(0.0, 0.15),
                x_end=(0.0, 0.02), x_s=xs, xd_s=(0.0, -0.3), xdd_s=(1.0, 0.5))
    from dataclasses import fields
    hit = _OnGridFiveBar(**{f.name: getattr(robot, f.name) for f in fields(robot) if f.init},
                         x_hit=tuple(xs))
    grid = np.linspace(0.0, 0.7, 2001)
    assert grid[1000] == pytest.approx(0.35, abs=1e-16)
    tr = plan_crossing(hit, [spec], design=True)
    c, = tr.crossings
    assert c.t_s == pytest.approx(0.35, abs=1e-12)
    assert c.assembly_mode_before == -c.assembly_mode_after
    assert c.criterion_residual < 1e-10
    # the planned mode labels change once, at the crossing, also with that zero sample
    lab = tr.planned_mode(grid)
    assert np.count_nonzero(np.diff(lab)) == 1
    assert lab[1000] == c.assembly_mode_before and lab[1001] == c.assembly_mode_after
    # the same plan on the unmodified robot: same crossing
    ref = plan_crossing(robot, [spec], design=True).crossings[0]
    assert ref.t_s == pytest.approx(c.t_s, abs=1e-9)
