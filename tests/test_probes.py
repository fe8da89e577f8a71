"""Probe findings of issue 20 (a hostile user's runs): each test names the finding it covers.

Kept fast: low rates, short references, the planner's quick search settings; tests that
need compiled kernels take the ``kernels`` fixture.
"""

import re

import numpy as np
import pytest

from pkmcross import FiveBar
from pkmcross.cli import plan as cli_plan
from pkmcross.planning import planner
from pkmcross.reference import TrajectoryError

ROBOT = FiveBar.ls2n()
A, B = (0.0, 0.15), (0.0, 0.02)
#: the planner's quick search (as tests/test_planner.py's QUICK)
QUICK = dict(n_seeds=6, maxfev=10)


# ---- plan --torque-limit: the smallest limit named must work ------------------------------

def _plan(limit, **kw):
    return planner.plan_crossing_search(
        ROBOT, A, B, torque_limit=limit, eps=0.1,
        verify=cli_plan.closed_loop_verifier(ROBOT, eps=0.1, torque_limit=limit), **QUICK, **kw)


def test_plan_refusal_names_a_torque_limit_that_works(kernels):
    """Issue 20, probe 7: `plan --torque-limit L` named a "smallest torque limit that would
    work" that was refused again when passed back (it came from the predictions, while the
    closed-loop check needs more; and it was rounded down). The limit named is now checked:
    passed back it plans, and the smaller limit the refusal says fails does fail. Under
    0.3 N·m (less than the identified Coulomb friction, sec. 4.1) no crossing exists: the
    limit named lies above the friction (this replaces the planner's own refusal test, which
    checked the same without the closed-loop check)."""
    with pytest.raises(TrajectoryError, match="smallest torque limit that would work") as e:
        _plan(0.3)
    text = str(e.value)
    need = float(re.search(r"would work is ([0-9.]+) N·m", text).group(1))
    assert need > 0.43                  # the identified Coulomb friction fs21 = 0.43 N·m
    res = _plan(need)                                     # refused here before the fix
    peak = max(l["peak_torque"] for l in res.summary()["closed_loop"])
    assert peak <= need
    assert float(np.max(res.peak_torque)) <= 0.95 * need * (1 + 1e-9)
    m = re.search(r"; ([0-9.]+) N·m does not", text)
    assert m, text
    assert float(m.group(1)) < need
    with pytest.raises(TrajectoryError, match="smallest torque limit that would work"):
        _plan(float(m.group(1)))


def test_plan_refuses_a_limit_below_the_friction_floor_before_any_search(monkeypatch):
    """Issue 20, weak probe: `plan --torque-limit 1e-6` took 13 s to refuse (the whole
    search). Below the friction the actuators must overcome to move at all it is refused
    before any candidate is built, naming that floor."""
    def searched(self):
        raise AssertionError("the candidate search ran")
    monkeypatch.setattr(planner._Leg, "search", searched)
    with pytest.raises(TrajectoryError, match=r"at least 0\.2595 N·m"):
        planner.plan_crossing_search(ROBOT, A, B, torque_limit=1e-6)


def test_friction_floor_is_the_weakest_moving_joint_friction():
    """min over the joints that move of (static friction − |offset|): q11 has fs 0.345 and
    an offset of 0.0855 N·m; the 3-RPR's legs 0.5 N (no offset)."""
    from pkmcross import ThreeRPR
    floor, j = planner.friction_floor(ROBOT, [A, B])
    assert j == 0 and floor == pytest.approx(0.345 - 0.0855, rel=1e-9)
    rpr = ThreeRPR.ipc()
    from pkmcross.reference import rpr_crossing
    seg = rpr_crossing(rpr).segments[0]
    assert planner.friction_floor(rpr, [seg.x_start, seg.x_end])[0] == pytest.approx(0.5, rel=1e-9)
    assert planner.friction_floor(ROBOT, [A, A]) == (0.0, None)     # nothing moves


def test_suggested_values_are_rounded_up():
    """A value printed as "the smallest that would work" reads back ≥ the value (0.7152 for
    0.71516 was refused when passed back: printed with :.4g it rounded down)."""
    assert planner._ceil_text(0.715155) == "0.7152"
    assert planner._ceil_text(0.7152) == "0.7152"
    rng = np.random.default_rng(0)
    for v in 10.0 ** rng.uniform(-6, 4, 2000):
        t = planner._ceil_text(v)
        assert v <= float(t) <= v * (1 + 1.01e-3), (v, t)


# ---- simulate: plant, controller and reference of one mechanism ---------------------------

def _case_parts(case, rate=200.0):
    from pkmcross.experiments.cases import (ExperimentConfig, case_model_and_reference,
                                            make_controller, make_plant, plant_params)
    cfg = ExperimentConfig(case=case, rate_hz=rate)
    model, ref = case_model_and_reference(cfg)
    return (make_plant(plant_params(model, cfg), cfg), make_controller("classic", model, ref, cfg),
            ref)


def test_simulate_refuses_a_controller_of_another_mechanism(kernels):
    """Issue 20, weak probe: a five-bar plant with a 3-RPR controller failed with numpy's
    "cannot reshape array of size 22 into shape (11,3)"; now a named error before any
    work, naming both mechanisms."""
    from pkmcross.simulation import simulate
    plant5, ctrl5, ref5 = _case_parts("paper-table2")
    plant3, ctrl3, ref3 = _case_parts("rpr-crossing")
    with pytest.raises(ValueError, match=r"controller \(ClassicalCTC\) was built for a ThreeRPR "
                                         r"\(3 actuators\).*FiveBar \(2 actuators\)"):
        simulate(plant5, ctrl3, ref5, rate_hz=200.0, t_end=ref5.t_start + 0.02)
    with pytest.raises(ValueError, match=r"plant \(KKTFiveBar, a FiveBar\) has 2 actuators.*"
                                         r"ThreeRPR \(3 actuators\)"):
        simulate(plant5, ctrl3, ref3, rate_hz=200.0, t_end=ref3.t_start + 0.02)
    with pytest.raises(ValueError, match=r"plant \(KKTPlant, a ThreeRPR\).*FiveBar"):
        simulate(plant3, ctrl5, ref5, rate_hz=200.0, t_end=ref5.t_start + 0.02)


def test_simulate_refuses_an_lpjts_reference_on_a_plant_without_the_dyad(kernels):
    """An LPJTS reference crosses the dyad's singularity: a plant of the bare five-bar
    (no dyad, its LPJTS indicator constant) cannot run it."""
    from pkmcross.plants import KKTFiveBar
    from pkmcross.simulation import simulate
    _, ctrl, ref = _case_parts("lpjts-demo")
    with pytest.raises(ValueError, match=r"plant \(KKTFiveBar, a FiveBar\) does not model the "
                                         r"reference's mechanism, a FiveBarDyad .*passive dyad"):
        simulate(KKTFiveBar(ref.mechanism.five_bar), ctrl, ref, rate_hz=200.0,
                 t_end=ref.t_start + 0.02)


# ---- ModeObserver(kind="lpjts") needs passive branches ------------------------------------

def test_lpjts_observer_needs_a_mechanism_with_passive_branches():
    """Issue 20, weak probe: ModeObserver(kind="lpjts") was accepted on a five-bar without
    a dyad (its passive joints have one branch: nothing to decide)."""
    from pkmcross import ThreeRPR
    from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
    from pkmcross.observer.observer import ModeObserver
    for m in (ROBOT, ThreeRPR.ipc()):
        with pytest.raises(ValueError, match=rf"kind='lpjts'.*a {type(m).__name__} has one "
                                             "passive branch"):
            ModeObserver(m, 1000.0, kind="lpjts", backend="numpy")
    obs = ModeObserver(FiveBarDyad.lpjts_demo(), 1000.0, kind="lpjts", backend="numpy")
    assert obs.kind == "lpjts"
    assert ModeObserver(ROBOT, 1000.0, backend="numpy").kind == "type2"


# ---- tune-eps --model-error: only where the rule's bounds mean something --------------------

@pytest.mark.parametrize("rho", [0.5, 0.7, 0.99])
def test_tune_eps_refuses_a_model_error_the_rule_cannot_bound(rho, tmp_path, capsys):
    """Issue 20, weak probe: `tune-eps --model-error 0.99` exited 0 with a 765° error bound.
    From ρ = 0.5 on the model's inverse inertia may be off by ρ/(1 − ρ) ≥ 100 % (T8) and
    computed-torque control is no longer robust (‖M⁻¹M̂ − I‖ < 1): refused, exit 2, no
    file, no traceback, before any work."""
    from pkmcross import cli
    out = tmp_path / "o"
    rc = cli.main(["tune-eps", "--model-error", str(rho), "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert re.search(rf"--model-error {rho:g} is beyond what the rule can predict.*"
                     r"--model-error < 0\.5", err), err
    assert not out.exists()


def test_threshold_rule_refuses_a_model_error_from_one_half():
    """The library refuses it too (ValueError naming the value and the bound); 0.49 and the
    [0, 1) range check stay as they were."""
    from pkmcross.control.thresholds import MAX_MODEL_ERROR, _check_common
    from pkmcross.reference import paper_table2
    ref = paper_table2(ROBOT)
    common = dict(tracking_error=None, velocity_error=None, parameters=None, torque_budget=None,
                  rate_hz=1000.0, sensor=None, kp=900.0, kd=60.0, safety=2.0,
                  samples_per_blend=4, lpjts_form="eq20", row_scale="paper")
    assert MAX_MODEL_ERROR == 0.5
    with pytest.raises(ValueError, match=r"model_error 0\.5 is beyond .* ρ/\(1 − ρ\) = 100%"):
        _check_common(ROBOT, ref, model_error=0.5, **common)
    with pytest.raises(ValueError, match=r"model_error must be in \[0, 1\)"):
        _check_common(ROBOT, ref, model_error=1.0, **common)
    assert _check_common(ROBOT, ref, model_error=0.49, **common).model_error == 0.49


# ---- reproduce: the stop summary names the applied peak beside the limit --------------------

def test_reproduce_summary_prints_the_applied_peak_beside_the_limit(kernels, tmp_path, capsys):
    """Issue 20, weak probe: the stop summary of `reproduce --on-failed-crossing stop
    --torque-limit 0.5` printed the commanded peak (19 N·m) beside "within the limit True";
    the applied peak was only in metrics.json. Now the applied peak stands beside the limit,
    the commanded one is labelled, and the stop's check says it is about the efforts after
    the stop (250 Hz, the PD controller: a short run)."""
    import json

    from pkmcross import cli
    out = tmp_path / "o"
    rc = cli.main(["reproduce", "--controller", "pd", "--rate", "250", "--no-gif",
                   "--on-failed-crossing", "stop", "--torque-limit", "0.5", "--out", str(out)])
    text = capsys.readouterr().out
    m = json.loads((out / "metrics.json").read_text())["controllers"]["pd"]
    assert rc == 0 and m["status"] == "stopped"
    applied, cmd = max(m["peak_abs_applied_effort"]), max(m["peak_abs_effort"])
    assert applied <= 0.5 + 1e-12 < cmd
    line = next(l for l in text.splitlines() if l.lstrip().startswith("pd "))
    assert re.search(rf"peak\|τ\| applied +{applied:.3g} N·m \(limit 0\.5; commanded {cmd:.3g}\)",
                     line), line
    stop = next(l for l in text.splitlines() if "stopped at t =" in l)
    after = max(m["stop"]["peak_abs_effort_after_stop"])
    assert re.search(rf"within the limit after the stop True \(applied peak {after:.3g}, "
                     r"commanded [0-9.e+-]+; limit 0\.5 N·m\)", stop), stop


# ---- reproduce: the observer counted in the budget, its progress shown ----------------------

def _reproduce_args(argv):
    from pkmcross import cli
    return cli.build_parser().parse_args(["reproduce", *argv])


def test_reproduce_counts_the_observer_in_its_budget(monkeypatch, tmp_path, capsys):
    """Issue 20, probe 6: `reproduce --rate 100000 --controller singular --no-gif` simulated
    in 1 s, then the observer ran for over 300 s with nothing on screen (its work is
    samples × window samples, the square of the rate). It is now counted before any work:
    beyond MAX_OBSERVER_WORK the run is refused (exit 2, nothing written) naming the rate,
    the limit, --no-observer and the highest rate that fits. Tested with a small limit at
    200 Hz (the 100 kHz case is not run)."""
    from pkmcross import cli
    from pkmcross.cli import reproduce
    # 281 samples × a 30-sample window (0.15 s at 200 Hz) = 8,430 per run
    monkeypatch.setattr(reproduce, "MAX_OBSERVER_WORK", 5_000, raising=False)
    out = tmp_path / "o"
    rc = cli.main(["reproduce", "--controller", "pd", "--rate", "200", "--no-gif",
                   "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and not out.exists()
    assert re.search(r"--rate 200: the assembly-mode observer .*30-sample window .*281 "
                     r"samples of 1 run = 8,430 sample-windows of work; the limit is 5,000 .*"
                     r"add --no-observer, or lower --rate to at most 15[0-9] Hz", err), err
    top = int(re.search(r"at most ([0-9,]+) Hz", err).group(1).replace(",", ""))
    args = _reproduce_args(["--controller", "pd", "--rate", str(top)])
    cfg, names = reproduce.check(args)
    assert reproduce.check_size(args, cfg, names) > 0          # the rate named fits
    args = _reproduce_args(["--controller", "pd", "--rate", "200", "--no-observer"])
    cfg, names = reproduce.check(args)
    assert reproduce.check_size(args, cfg, names) == 281       # without the observer: fits


def test_observer_budget_of_the_issue_cases():
    """The default limit (100 M sample-windows): 100 kHz with the observer is refused
    (2.1 G), four controllers at 10 kHz (84 M) fit; the highest single-controller rate that
    fits is named, and it fits while 1 % more does not."""
    from pkmcross.cli import reproduce
    from pkmcross.cli.common import UsageError
    args = _reproduce_args(["--controller", "singular", "--rate", "100000", "--no-gif"])
    cfg, names = reproduce.check(args)
    with pytest.raises(UsageError, match=r"--rate 100000: .*15,000-sample window .*140,001 "
                                         r"samples of 1 run = 2,100,015,000 sample-windows"):
        reproduce.check_size(args, cfg, names)
    assert reproduce.observer_budget(args, cfg, names, 1.4)[0] == 140_001 * 15_000
    top = reproduce.observer_top_rate(args, cfg, names, 1.4)
    import dataclasses
    fits = reproduce.observer_budget(args, dataclasses.replace(cfg, rate_hz=float(top)),
                                     names, 1.4)[0]
    over = reproduce.observer_budget(args, dataclasses.replace(cfg, rate_hz=top * 1.01),
                                     names, 1.4)[0]
    assert fits <= reproduce.MAX_OBSERVER_WORK < over
    args = _reproduce_args(["--rate", "10000"])
    cfg, names = reproduce.check(args)
    assert reproduce.observer_budget(args, cfg, names, 1.4)[0] == 4 * 14_001 * 1_500
    assert reproduce.check_size(args, cfg, names) == 14_001


def test_reproduce_says_the_observer_will_take_long_and_shows_its_progress(
        kernels, monkeypatch, tmp_path, capsys):
    """Before the work: a note when the observer's work is large (here made small); during
    it: the observer's own progress bar after the simulation's."""
    from pkmcross import cli
    from pkmcross.cli import reproduce
    monkeypatch.setattr(reproduce, "OBSERVER_NOTE_WORK", 1, raising=False)
    rc = cli.main(["reproduce", "--controller", "pd", "--rate", "200", "--no-gif",
                   "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 0
    assert re.search(r"the assembly-mode observer refits a 30-sample window at every sample", err)
    assert re.search(r"pd observer +\[#+\] 100%", err), err


def test_simulate_refuses_observer_work_beyond_its_limit_and_reports_its_progress(kernels):
    """The library: simulate(observer=, max_observer_work=) refuses before any work;
    observer_progress follows the replay after a compiled run, up to 1."""
    from pkmcross.experiments.cases import ExperimentConfig, make_observer
    from pkmcross.simulation import simulate
    plant, ctrl, ref = _case_parts("paper-table2")
    cfg = ExperimentConfig(case="paper-table2", rate_hz=200.0)
    obs = make_observer(ref.mechanism, ref, cfg)
    t_end = ref.t_start + 0.3                                   # 61 samples, window 30
    with pytest.raises(ValueError, match=r"observer at rate_hz=200 asks for 61 samples × a "
                                         r"30-sample window = 1,830 .* limit is 1,000"):
        simulate(plant, ctrl, ref, rate_hz=200.0, t_end=t_end, observer=obs,
                 max_observer_work=1_000, progress=lambda f: pytest.fail("work started"))
    seen = []
    res = simulate(plant, ctrl, ref, rate_hz=200.0, t_end=t_end, observer=obs,
                   observer_progress=seen.append)
    assert res.observed_mode.shape == (61,)
    assert seen and seen[-1] == 1.0 and np.all(np.diff(seen) > 0)
