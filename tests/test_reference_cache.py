"""The preset cache (reference/presets.py): a preset is planned once per process for the same
mechanism parameters and arguments, the cached reference is the one a fresh planning gives
(every sample of a tabulation, bitwise), a changed parameter plans anew, and a reproduce run
plans its reference once."""

import dataclasses

import numpy as np
import pytest

from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.reference import lpjts_demo, paper_table2, presets, rpr_crossing
from pkmcross.reference.base import ReferenceTable
from pkmcross.simulation.loop import control_grid

TABLE_FIELDS = [f.name for f in dataclasses.fields(ReferenceTable) if f.name != "reference"]


def assert_same_reference(a, b, rate_hz=1000.0):
    """Every array of the two references' tabulations on the control grid, bitwise, and
    their crossings, names and configs."""
    assert a.name == b.name and a.kind == b.kind and a.working_mode == b.working_mode
    assert a.mechanism == b.mechanism
    assert a.config == b.config
    assert (a.t_start, a.t_end) == (b.t_start, b.t_end)
    assert len(a.crossings) == len(b.crossings)
    for ca, cb in zip(a.crossings, b.crossings):
        assert ca.to_json() == cb.to_json()
        assert np.asarray(ca.point).tobytes() == np.asarray(cb.point).tobytes()
    t = control_grid(a, rate_hz)
    ta, tb = a.tabulate(t), b.tabulate(t)
    for name in TABLE_FIELDS:
        xa, xb = getattr(ta, name), getattr(tb, name)
        assert xa.dtype == xb.dtype and xa.shape == xb.shape, name
        assert xa.tobytes() == xb.tobytes(), f"{name} differs (max |Δ| " \
            f"{np.max(np.abs(xa.astype(float) - xb.astype(float))):.3g})"


# (cached builder, its uncached planner, mechanism, the planner's arguments)
PRESET_CASES = {
    "paper-table2": (lambda m: paper_table2(m), FiveBar.ls2n,
                     lambda m: presets._plan_paper_table2(
                         m, snap=False, A=(0.0, 0.15), B=(0.0, 0.02), S=(-0.048, 0.067))),
    "paper-table2-snapped": (lambda m: paper_table2(m, snap=True), FiveBar.ls2n,
                             lambda m: presets._plan_paper_table2(
                                 m, snap=True, A=(0.0, 0.15), B=(0.0, 0.02),
                                 S=(-0.048, 0.067))),
    # the case's reference: pressed for ±10 % parameter error (the registry's preset)
    "lpjts-demo": (lambda m: lpjts_demo(m, model_error=0.1), FiveBarDyad.lpjts_demo,
                   lambda m: presets._plan_lpjts_demo(m, 0.6, 0.015, 0.25, 0.1, 30.0)),
    "rpr-crossing": (lambda m: rpr_crossing(m), ThreeRPR.ipc,
                     lambda m: presets._plan_rpr_crossing(
                         m, guess=(0.0811, 0.1223, 0.3), span=0.06, speed=0.3, accel=0.2)),
}


@pytest.mark.parametrize("name", list(PRESET_CASES))
def test_cached_preset_is_the_fresh_planning(name):
    cached, model, fresh = PRESET_CASES[name]
    presets.clear_cache()
    ref = cached(model())
    again = cached(model())                 # an equal mechanism built anew: a hit
    assert again is ref
    assert presets.cache_info().hits == 1 and presets.cache_info().misses == 1
    assert_same_reference(ref, fresh(model()))
    # the default mechanism is the one the preset was designed on: the same entry
    assert {"paper-table2": paper_table2, "lpjts-demo": lambda: lpjts_demo(model_error=0.1),
            "rpr-crossing": rpr_crossing}.get(name, lambda: ref)() is ref


def test_a_changed_parameter_plans_anew():
    presets.clear_cache()
    ref = paper_table2(FiveBar.ls2n())
    # a changed geometry: another path in the joints; a changed mass: the same path, but
    # the reference's mechanism must be the one asked for (not the cached one's)
    for mech in (FiveBar.ls2n(l11=0.0905), FiveBar.ls2n(m3=0.6),
                 FiveBar.ls2n(m3=np.nextafter(0.537, 1.0))):
        other = paper_table2(mech)
        assert other is not ref and other.mechanism == mech
        assert_same_reference(other, presets._plan_paper_table2(
            mech, snap=False, A=(0.0, 0.15), B=(0.0, 0.02), S=(-0.048, 0.067)))
    t = control_grid(ref, 1000.0)
    assert not np.array_equal(paper_table2(FiveBar.ls2n(l11=0.0905)).tabulate(t).qa,
                              ref.tabulate(t).qa)
    # a changed preset argument
    assert paper_table2(snap=True) is not ref and paper_table2(snap=True).name.endswith("snapped")
    assert paper_table2(S=(-0.048, 0.068)) is not ref
    assert paper_table2(criterion_tol=2e-2) is not ref
    assert paper_table2(criterion_tol=2e-2).config["criterion_tol"] == 2e-2
    # nested mechanisms: the dyad's five-bar
    dy = lpjts_demo(FiveBarDyad.lpjts_demo())
    dy2 = lpjts_demo(FiveBarDyad.lpjts_demo(five_bar=FiveBar.ls2n(zz11=0.014)))
    assert dy2 is not dy and dy2.mechanism.five_bar.zz11 == 0.014
    assert lpjts_demo(T=0.7) is not dy and lpjts_demo(T=0.7).t_end == pytest.approx(1.4)
    # the cache is bounded
    assert presets.cache_info().maxsize == 16


def test_describe_tells_apart_what_hash_would_merge_and_refuses_the_unknown():
    d = presets.describe
    assert d(FiveBar.ls2n()) == d(FiveBar.ls2n())
    assert d(FiveBar.ls2n()) != d(FiveBar.ls2n(m3=0.5370000000000001))
    assert d(0.0) != d(-0.0) and d(1) != d(1.0) and d(True) != d(1)
    assert d((1.0, 2.0)) != d([1.0, 2.0])
    # an array-valued field (unhashable in the dataclass's own hash) is described
    m = FiveBar.ls2n(A11=np.array([-0.059, 0.0]))
    assert d(m) != d(FiveBar.ls2n())
    hash(d(m))
    with pytest.raises(TypeError):
        d(lambda: 0)
    # and a call it cannot describe is planned, not cached
    presets.clear_cache()
    paper_table2(m)
    assert presets.cache_info().misses == 1


@pytest.mark.parametrize("argv, planner", [
    (["--case", "lpjts", "--study", "--trials", "1", "--controller", "singular"],
     "plan_contact"),
    (["--trials", "1", "--controller", "singular"], "plan_crossing"),
])
def test_one_reproduce_run_plans_its_reference_once(tmp_path, monkeypatch, capsys, kernels,
                                                    argv, planner):
    from pkmcross.cli import main
    real = getattr(presets, planner)
    calls = []

    def counting(*a, **k):
        calls.append(k.get("name"))
        return real(*a, **k)

    monkeypatch.setattr(presets, planner, counting)
    presets.clear_cache()
    rc = main(["reproduce", *argv, "--rate", "100", "--no-gif", "--no-observer",
               "--out", str(tmp_path / "run")])
    assert rc in (0, 1)
    assert len(calls) == 1, calls
    # nothing in the run changed the shared reference: it is still a fresh planning
    monkeypatch.setattr(presets, planner, real)
    case = "lpjts-demo" if planner == "plan_contact" else "paper-table2"
    cached, model, fresh = PRESET_CASES[case]
    ref = cached(model())
    assert presets.cache_info().currsize == 1
    assert_same_reference(ref, fresh(model()), rate_hz=100.0)
