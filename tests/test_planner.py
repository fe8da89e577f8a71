"""The automatic crossing planner (pkmcross.planning.planner) and ``pkmcross plan``.

Reference values: Table 2 of the paper (the A → B → A preset, ``paper_table2``) and the
IPC 3-RPR preset ``rpr_crossing``. Closed-loop checks use the singularity-robust CTC
(kp = 900 s⁻², kd = 60 s⁻¹, ε = ε_s = 0.1 on the five-bar, 0.05 on the 3-RPR, as in
sec. 4.3 and the presets' notes).
"""

import functools
import importlib.util
import io
import json
import os
import re
import time
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pytest

from pkmcross import FiveBar, ThreeRPR
from pkmcross.cli import plan as cli_plan
from pkmcross.cli.common import ParseError, Parser
from pkmcross.planning import planner
from pkmcross.planning.planner import (PlanResult, plan_crossing_auto, plan_crossing_search,
                                       predicted_torque)
from pkmcross.reference import TrajectoryError, paper_table2, rpr_crossing
from pkmcross.reference.crossing import CrossingSegment, CrossingTrajectory

ROBOT = FiveBar.ls2n()
A, B = (0.0, 0.15), (0.0, 0.02)
#: a quick search where the test is not about how good the optimum is (6 locus seeds and
#: 2 × 10 Nelder–Mead steps per leg: enough for the limits, the via pose, the IGM cut, the
#: 3-RPR and the closed-loop check below — each asserts what the plan it returns keeps,
#: not how near the optimum it is)
QUICK = dict(n_seeds=6, maxfev=10)
#: a smaller one still (3 locus seeds, one 4-step Nelder–Mead start) where the test is about
#: what is reported or written, not about the plan's torque: it still plans the crossing
TINY = dict(n_seeds=3, maxfev=4, n_refine=1)
EXAMPLE_03 = Path(__file__).parent.parent / "examples" / "03_planned_crossing.py"


def random_pairs(n, seed=2024, robot=ROBOT):
    """Seeded start/end pairs in different assembly modes over the LS2N workspace, each
    pose with a type 1 margin ≥ 0.1 and |type 2 indicator| ≥ 0.05 (the 30-pair study of
    the report draws from the same generator)."""
    wm = robot.working_mode_default
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = robot.bounding_box(pad=0)
    out = []
    while len(out) < n:
        p = [np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)]) for _ in range(2)]
        if not all(robot.in_workspace(x) for x in p):
            continue
        q = [robot.igm(x, wm) for x in p]
        if min(robot.type1_margin(x, qq) for x, qq in zip(p, q)) < 0.1:
            continue
        if min(abs(robot.type2_indicator(x, qq)) for x, qq in zip(p, q)) < 0.05:
            continue
        if robot.assembly_mode(p[0], q[0]) == robot.assembly_mode(p[1], q[1]):
            continue
        out.append(p)
    return out


def closed_loop(ref, plant, eps=0.1, settle=0.2):
    """Track ref with the singularity-robust CTC on plant, ``settle`` s past its end."""
    from pkmcross.control import SingularityCTC
    from pkmcross.simulation import simulate
    return simulate(plant, SingularityCTC(ref.mechanism, ref, 900, 60, eps=eps, eps_s=eps), ref,
                    t_end=ref.t_end + settle)


@pytest.fixture(scope="module")
def example_03(kernels, tmp_path_factory):
    """examples/03_planned_crossing.py run as tests/test_examples.py runs the others: (its
    exit status, its output folder, the PlanResult its plan_crossing_search returned). Its
    plan is the planned A → B → A (seed 0, the default search, checked in closed loop on
    the KKT plant) the round-trip tests below check: one search (~4 s) for both."""
    out = tmp_path_factory.mktemp("example_03")
    seen = []

    @functools.wraps(plan_crossing_search)
    def spy(*args, **kwargs):
        seen.append(plan_crossing_search(*args, **kwargs))
        return seen[-1]

    spec = importlib.util.spec_from_file_location(EXAMPLE_03.stem, EXAMPLE_03)
    mod = importlib.util.module_from_spec(spec)
    with pytest.MonkeyPatch.context() as mp:    # the example imports it from the planner
        mp.setattr(planner, "plan_crossing_search", spy)
        spec.loader.exec_module(mod)
        rc = mod.main(str(out))
    assert len(seen) == 1
    return rc, out, seen[0]


@pytest.fixture(scope="module")
def round_trip(example_03):
    """The planned A → B → A (seed 0), checked in closed loop on the KKT plant."""
    res = example_03[2]
    assert res.settings["round_trip"] and res.seed == 0
    assert res.settings["closed_loop"] is not None            # planned with verify
    np.testing.assert_array_equal(res.poses, [A, B, A])
    return res


def test_example_03_runs(example_03):
    """The example (headless) succeeds and draws its figures (see tests/test_examples.py:
    its run is shared with the round-trip tests here)."""
    rc, out, _ = example_03
    assert rc == 0
    assert (out / "03_candidates.png").stat().st_size > 0
    assert (out / "03_planned_fig5.png").stat().st_size > 0


# ------------------------------------------------------------------ the model behind it

def _slowed(seg, k):
    return CrossingSegment(k * seg.t0, k * seg.t_si, k * seg.t_s, k * seg.t_so, k * seg.tf,
                           seg.x_start, seg.x_end, seg.x_s, seg.xd_s / k, seg.xdd_s / k**2)


def test_time_scaling_of_predicted_torque_is_exact(kernels):
    """The planner's item 3: along x(t/k) the degeneracy-free model's torque is
    A/k² + B/k + C exactly. The planner's evaluation (one table at k = 1, the controller
    stepped at k t with q̇a/k, for k = 1, 2, 4) predicts k = 3 as the reference slowed down
    3 times and sampled afresh does — on Table 2's A → B leg with viscous friction added
    so that the 1/k term is not zero."""
    from pkmcross.planning import planner
    robot = FiveBar.ls2n(fv=(0.02, 0.03))
    wm = robot.working_mode_default
    seg = paper_table2(robot).segments[0]
    t = np.linspace(seg.t0, seg.tf, 151)
    ref = lambda k: CrossingTrajectory(robot, (_slowed(seg, k),), wm, ())  # noqa: E731
    tab = ref(1.0).tabulate(t)
    taus = [planner._torque_on(planner._controller(robot, ref(k), 0.1, 0.1), t, tab.qa,
                               tab.qa_dot, k) for k in planner._SCALES]
    parts = np.einsum("ij,jnm->inm", planner._V_INV, np.stack(taus))
    assert np.max(np.abs(parts[1])) > 1e-3                      # the viscous term is there
    np.testing.assert_allclose(parts[0] / 9 + parts[1] / 3 + parts[2],
                               predicted_torque(ref(3.0), t=3.0 * t)[1], rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------ the paper's round trip

def test_round_trip_beats_table2_and_crosses_on_pinocchio(round_trip, kernels):
    """Table 2: the planned A → B → A predicts at most the preset's peak torque, crosses
    twice (+1 → −1 → +1) and is tracked through both crossings on the Pinocchio plant
    with a peak torque within the 5 % tracking margin of the prediction."""
    from pkmcross.plants import PinocchioFiveBar
    ref = round_trip.reference
    preset = float(np.max(np.abs(predicted_torque(paper_table2(ROBOT))[1])))
    assert round_trip.peak_torque <= preset
    assert [(c.assembly_mode_before, c.assembly_mode_after) for c in ref.crossings] == \
        [(1, -1), (-1, 1)]
    assert max(c.criterion_residual for c in ref.crossings) < 1e-8
    res = closed_loop(ref, PinocchioFiveBar(ROBOT))
    assert res.status == "ok" and res.metrics["all_crossings_succeeded"]
    assert max(res.metrics["peak_abs_effort"]) <= 1.05 * round_trip.peak_torque + 1e-3
    assert ref.config["planner"]["closed_loop"] and \
        all(l["ok"] for l in ref.config["planner"]["closed_loop"])


def test_plan_records_its_search(round_trip):
    """Every candidate is recorded with a status from REASONS, one chosen per leg, the
    chosen legs' objective values match the final plan's predicted peak (coarse samples
    vs the 1 kHz grid, 3 %), and the reference records the summary."""
    from pkmcross.planning.planner import REASONS
    cands = round_trip.candidates
    assert {c.status for c in cands} <= {"ok", *REASONS}
    chosen = [c for c in cands if c.chosen]
    assert sorted(c.leg for c in chosen) == [0, 1]
    np.testing.assert_allclose(max(c.peak_torque for c in chosen), round_trip.peak_torque,
                               rtol=0.03, atol=0.0)
    s = round_trip.summary()
    assert s["candidates_evaluated"] == len(cands) and s["crossing_legs"] == [True, True]
    assert round_trip.reference.config["planner"] == s


def test_old_trajectory_forms_work_with_a_deprecation_warning(round_trip):
    """For one release: ``.trajectory`` and the reference's attributes read on the result
    (plan_crossing_auto returned the trajectory until issue 21) warn and give the
    reference's; a name neither has is an AttributeError."""
    ref = round_trip.reference
    with pytest.warns(DeprecationWarning, match=r"PlanResult\.trajectory is now PlanResult\.reference"):
        assert round_trip.trajectory is ref
    with pytest.warns(DeprecationWarning, match=r"use \.reference\.crossings"):
        assert round_trip.crossings is ref.crossings
    with pytest.warns(DeprecationWarning, match=r"use \.reference\.t_end"):
        assert round_trip.t_end == ref.t_end
    with pytest.raises(AttributeError, match="no attribute 'no_such_thing'"):
        round_trip.no_such_thing  # noqa: B018


def test_same_seed_same_plan_and_seed_matters(kernels):
    """Deterministic for a seed (every candidate tried, and the plan, also through
    plan_crossing_auto); another seed draws other candidates."""
    # 3 locus seeds (2 shortest paths and 1 seeded draw) and one 4-step Nelder–Mead start
    # with a seeded simplex: the seed reaches both, which is all this needs. The two runs
    # with seed 3 are one through each entry point (plan_crossing_auto is the search with
    # the same arguments): the same candidates from both is the determinism check too
    a = plan_crossing_search(ROBOT, A, B, seed=3, **TINY)
    c = plan_crossing_auto(ROBOT, A, B, seed=3, **TINY)
    assert type(c) is type(a) is PlanResult             # one result type for both
    d = plan_crossing_search(ROBOT, A, B, seed=4, **TINY)
    xs = lambda r: np.array([cand.x_s for cand in r.candidates])  # noqa: E731
    np.testing.assert_array_equal(xs(a), xs(c))
    for f in ("t0", "t_si", "t_s", "t_so", "tf", "x_s", "xd_s", "xdd_s"):
        np.testing.assert_array_equal(getattr(a.reference.segments[0], f),
                                      getattr(c.reference.segments[0], f))
    assert xs(a).shape != xs(d).shape or not np.array_equal(xs(a), xs(d))


# ------------------------------------------------------------------ random pairs, limits

@pytest.mark.parametrize("index", [0, 1])
def test_random_pairs_cross_within_the_limit(index, kernels):
    """Two of the study's pairs (the first crosses y = 0 left of A21, so its joint q21
    passes the IGM's ±π cut): planned for 5 N·m with the duration objective, the
    compiled KKT plant crosses and the peak |τ| stays within 5 N·m."""
    from pkmcross.plants import KKTFiveBar
    p0, p1 = random_pairs(index + 1)[index]
    res = plan_crossing_search(ROBOT, p0, p1, torque_limit=5.0, objective="duration",
                               seed=index,
                               verify=cli_plan.closed_loop_verifier(ROBOT, torque_limit=5.0),
                               **QUICK)
    assert res.peak_torque <= 0.95 * 5.0 + 1e-9
    sim = closed_loop(res.reference, KKTFiveBar(ROBOT))
    assert sim.status == "ok" and sim.metrics["all_crossings_succeeded"]
    assert max(sim.metrics["peak_abs_effort"]) <= 5.0


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("PKMCROSS_STUDY"),
                    reason="the 30-pair study takes ~1 min: set PKMCROSS_STUDY=1")
def test_study_30_random_pairs(kernels):
    """The study of the report: 30 seeded pairs in different modes, planned for 5 N·m with
    the duration objective and the closed-loop check; at least 95 % planned, each tracked on the KKT plant crossing
    within 5 N·m, in at most 5 s of planning each."""
    from pkmcross.plants import KKTFiveBar
    plant, planned, times = KKTFiveBar(ROBOT), 0, []
    verify = cli_plan.closed_loop_verifier(ROBOT, torque_limit=5.0)
    for i, (p0, p1) in enumerate(random_pairs(30)):
        t0 = time.perf_counter()
        try:
            res = plan_crossing_search(ROBOT, p0, p1, torque_limit=5.0, objective="duration",
                                       seed=i, verify=verify)
        except TrajectoryError:
            times.append(time.perf_counter() - t0)
            continue
        times.append(time.perf_counter() - t0)
        planned += 1
        sim = closed_loop(res.reference, plant)
        assert sim.metrics["all_crossings_succeeded"], i
        assert max(sim.metrics["peak_abs_effort"]) <= 5.0, i
    assert planned >= 0.95 * 30
    assert max(times) <= 5.0


def test_closed_loop_check_keeps_the_prediction_honest(kernels):
    """Items 4 and 7 of the planner: the cheapest A → B by the model alone crosses the
    symmetric axis, where the eq. (52) projection drops the friction compensation, and
    needs far more torque in closed loop than predicted; with the closed-loop check the
    excess is learned and the plan's closed-loop peak is within the 5 % margin of its
    prediction. The lost-friction bound holds for every usable candidate, and binds."""
    from pkmcross.plants import KKTFiveBar
    plant = KKTFiveBar(ROBOT)
    peak = lambda r: max(closed_loop(r.reference, plant).metrics["peak_abs_effort"])  # noqa
    # the model-only plan needs the default search: the symmetric-axis crossing is the
    # optimum it finds (QUICK's plan needs only 1.3 times its prediction)
    model_only = plan_crossing_search(ROBOT, A, B, seed=0)
    checked = plan_crossing_search(ROBOT, A, B, seed=0, **QUICK,
                                   verify=cli_plan.closed_loop_verifier(ROBOT))
    assert peak(model_only) > 1.5 * model_only.peak_torque
    assert peak(checked) <= 1.05 * checked.peak_torque + 1e-3
    lost = [c.lost_friction_s for c in model_only.candidates
            if c.status == "ok" and np.isfinite(c.lost_friction_s)]
    assert max(lost) <= 0.04 + 1e-9
    free = plan_crossing_search(ROBOT, A, B, seed=0, max_lost_friction=None, **QUICK)
    assert max(c.lost_friction_s for c in free.candidates if c.chosen) > 0.04


def test_leg_through_a_via_pose(kernels):
    """Pair 10 of the study: from the lower aspect −1 (below the bottom type 2 arc) to
    above the upper aspect −1 no single leg crosses once; the plan goes through a via pose
    (crossing, then straight) and the KKT plant crosses within 5 N·m."""
    from pkmcross.plants import KKTFiveBar
    p0, p1 = random_pairs(11)[10]
    res = plan_crossing_search(ROBOT, p0, p1, torque_limit=5.0, objective="duration", seed=10,
                               **QUICK)
    assert len(res.settings["via_poses"]) == 1 and res.crossing_legs == (True, False)
    sim = closed_loop(res.reference, KKTFiveBar(ROBOT))
    assert sim.metrics["all_crossings_succeeded"]
    assert max(sim.metrics["peak_abs_effort"]) <= 5.0


def test_no_crossing_needed_gives_the_straight_quintic(kernels):
    """Same assembly mode: a crossing-free rest-to-rest minimum-jerk straight path."""
    p0, p1 = np.array([0.0, 0.15]), np.array([0.03, 0.12])
    ref = plan_crossing_auto(ROBOT, p0, p1, **QUICK).reference
    assert ref.crossings == ()
    t = np.linspace(ref.t_start, ref.t_end, 201)
    x, v, _ = ref.cartesian(t)
    d = (p1 - p0) / np.linalg.norm(p1 - p0)
    off = (x - p0) - ((x - p0) @ d)[:, None] * d
    np.testing.assert_allclose(off, 0.0, rtol=0, atol=1e-12)               # straight
    u = (x - p0) @ d / np.linalg.norm(p1 - p0)
    tau = (t - ref.t_start) / (ref.t_end - ref.t_start)
    np.testing.assert_allclose(u, 10 * tau**3 - 15 * tau**4 + 6 * tau**5, rtol=0, atol=1e-5)
    np.testing.assert_allclose(v[[0, -1]], 0.0, rtol=0, atol=1e-12)
    assert np.all(ref.planned_mode(t) == 1)


# ------------------------------------------------------------------ refusals

@pytest.mark.parametrize("start, end, says", [
    ((0.5, 0.5), B, r"start \[0\.5, 0\.5\] is not reachable in working mode \(1, -1\)"),
    (A, (0.0, 0.17005), r"end \[0\.0, 0\.17005\] is at a type 1 singularity \(margin"),
    ((0.0, 0.0844926), B, r"lies on the type 2 locus .*assembly mode is undefined"),
    (A, A, r"same pose .*nothing to plan"),
    ((-0.1, 0.0), (0.1, 0.0), r"same assembly mode \(\+1\), so no crossing is needed, but the "
     r"rest-to-rest straight path between them cannot be used: it meets the type 2 locus"),
], ids=["unreachable", "type-1", "on-locus", "same-pose", "same-mode-blocked"])
def test_refusals_before_any_evaluation(start, end, says):
    """Refused with the reason before any torque is evaluated (no kernels needed)."""
    with pytest.raises(TrajectoryError, match=says):
        plan_crossing_auto(ROBOT, start, end)


def test_a_path_through_the_igm_cut_is_planned_and_tracked(kernels):
    """Every crossing from below the base line into the aspect −1 there passes q21 through
    the IGM's ±π cut (the raw IGM jumps by 2π); the reference's joints are continuous in
    time, on every sampling path (table, joint(t), sample(t)), so the plan is tracked and
    crosses on the KKT plant."""
    from pkmcross.plants import KKTFiveBar
    p0, p1 = (-0.0382, -0.0807), (-0.0602, 0.0252)
    ref = plan_crossing_auto(ROBOT, p0, p1, **QUICK).reference
    assert ref.config["planner"]["joint_wrap"] and len(ref.crossings) == 1
    t = np.linspace(ref.t_start, ref.t_end, 1401)
    raw = np.array([ROBOT.igm(x, ref.working_mode) for x in ref.cartesian(t)[0]])
    assert np.abs(np.diff(raw[:, 1])).max() > 6.0                    # the 2π jump
    tab = ref.tabulate(t)
    assert np.abs(np.diff(tab.qa, axis=0)).max() < 0.05
    np.testing.assert_allclose(np.cos(tab.qa - raw), 1.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ref.joint(t)[0], tab.qa, rtol=0, atol=1e-12)
    for k in range(0, t.size, 97):
        np.testing.assert_allclose(ref.sample(t[k])[0].qa, tab.qa[k], rtol=0, atol=1e-12)
    from pkmcross.control import SingularityCTC
    fast = SingularityCTC(ROBOT, ref, 900, 60)                 # off the grid: sampled unwrapped
    slow = SingularityCTC(ROBOT, ref, 900, 60, backend="numpy")
    for k in range(3, t.size, 131):
        tk = float(t[k]) + 1.3e-4
        s0 = ref.sample(tk)[0]
        np.testing.assert_allclose(fast.step(tk, s0.qa, s0.qa_dot), slow.step(tk, s0.qa, s0.qa_dot),
                                   rtol=1e-9, atol=1e-9)
    sim = closed_loop(ref, KKTFiveBar(ROBOT))
    assert sim.status == "ok" and sim.metrics["all_crossings_succeeded"]


def test_refusal_names_the_smallest_duration_that_works(kernels):
    """In 0.05 s no crossing keeps within 2 N·m: the refusal names the smallest duration
    the search found, and that duration (+2 %) plans."""
    with pytest.raises(TrajectoryError, match="smallest duration that would work") as e:
        plan_crossing_auto(ROBOT, A, B, torque_limit=2.0, duration=0.05, objective="duration",
                           **TINY)
    need = float(re.search(r"would work is ([0-9.]+) s", str(e.value)).group(1))
    ref = plan_crossing_auto(ROBOT, A, B, torque_limit=2.0, duration=1.02 * need,
                             objective="duration", **TINY).reference
    assert ref.t_end - ref.t_start <= 1.02 * need + 1e-9


@pytest.mark.parametrize("kwargs, says", [
    (dict(objective="duration"), "give torque_limit"),
    (dict(objective="fastest"), "objective must be one of"),
    (dict(seed=-1), "seed must be a non-negative integer"),
    (dict(torque_limit=float("nan")), "torque_limit must be a finite number > 0"),
    (dict(min_speed=0.0), "min_speed must be a finite number > 0"),
])
def test_invalid_arguments(kwargs, says):
    with pytest.raises(ValueError, match=says):
        plan_crossing_auto(ROBOT, A, B, **kwargs)


def test_arguments_of_the_wrong_type_are_type_errors():
    with pytest.raises(TypeError, match=r"seed must be a non-negative integer, got '3' \(str\)"):
        plan_crossing_auto(ROBOT, A, B, seed="3")
    with pytest.raises(TypeError, match="mechanism must be a Mechanism"):
        plan_crossing_auto("five-bar", A, B)
    with pytest.raises(TypeError, match="duration must be a finite number > 0, got '1'"):
        plan_crossing_auto(ROBOT, A, B, duration="1")


# ------------------------------------------------------------------ another mechanism

def test_three_rpr_plans_the_preset_crossing(kernels):
    """The IPC 3-RPR (type 2 surface in (x, y, φ), sampled by φ slices): from the
    rpr-crossing preset's start to its end in the other assembly mode; the KKT plant of the
    model crosses."""
    from pkmcross.plants import KKTPlant
    robot = ThreeRPR.ipc()
    seg = rpr_crossing(robot).segments[0]
    res = plan_crossing_search(robot, seg.x_start, seg.x_end, eps=0.05, max_lost_friction=None,
                               **QUICK)
    (c,) = res.reference.crossings
    assert (c.assembly_mode_before, c.assembly_mode_after) == (-1, 1)
    sim = closed_loop(res.reference, KKTPlant(robot), eps=0.05)
    assert sim.status == "ok" and sim.metrics["all_crossings_succeeded"]


# ------------------------------------------------------------------ the command

def _parser():
    p = Parser(prog="pkmcross")
    cli_plan.add_parser(p.add_subparsers(dest="command", required=True))
    return p


def run_cli(argv):
    """What pkmcross.cli.main does for this command: (exit status, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        try:
            args = _parser().parse_args(["plan", *argv])
            args._argv = ["plan", *argv]
            code = int(args.func(args))
        except ParseError as e:
            print(f"pkmcross plan: error: {e}", file=err)
            code = 2
        except (ValueError, OSError) as e:
            print(f"pkmcross plan: error: {' '.join(str(e).split())}", file=err)
            code = 2
    return code, out.getvalue(), err.getvalue()


@pytest.mark.parametrize("argv, says", [
    (["--start", "0", "0.15", "--end", "0", "0.02", "--objective", "duration"],
     "--objective duration .* give --torque-limit"),
    (["--start", "0", "0.15", "0.1", "--end", "0", "0.02"], "--start takes two values X Y"),
    (["--start", "0", "0.15", "--end", "0", "0.02", "--seed", "-1"], "--seed must be"),
    (["--start", "0", "0.15", "--end", "0", "0.02", "--torque-limit", "0"], "--torque-limit"),
    (["--start", "0", "0.15", "--end", "0", "0.15"], "--start and --end are the same pose"),
    (["--start", "0.5", "0.5", "--end", "0", "0.02"],
     r"no plan from --start to --end: start \[0.5, 0.5\] is not reachable"),
    (["--end", "0", "0.02"], "--start"),
])
def test_cli_refuses_before_writing(argv, says, tmp_path):
    out = tmp_path / "run"
    code, _, err = run_cli([*argv, "--out", str(out)])
    assert code == 2 and re.search(says, err) and err.count("\n") == 1
    assert not out.exists()


def test_cli_writes_the_plan_and_its_candidates(tmp_path, kernels, monkeypatch):
    """What the command writes and prints; its search is the library's (above), here with
    TINY's settings (the command imports plan_crossing_search from the planner when run)."""
    monkeypatch.setattr(planner, "plan_crossing_search",
                        functools.partial(plan_crossing_search, **TINY))
    out = tmp_path / "run"
    code, stdout, _ = run_cli(["--start", "0", "0.15", "--end", "0", "0.02", "--seed", "1",
                               "--out", str(out)])
    assert code == 0 and "crossing at t =" in stdout and "closed-loop peak" in stdout
    for f in cli_plan.FILES + ("manifest.json",):
        assert (out / f).stat().st_size > 0, f
    traj = json.loads((out / "trajectory.json").read_text())
    cands = json.loads((out / "candidates.json").read_text())
    assert traj["config"]["planner"]["seed"] == 1 and len(traj["crossings"]) == 1
    assert sum(c["chosen"] for c in cands["candidates"]) == 1
    assert cands["summary"]["closed_loop"][0]["ok"]
