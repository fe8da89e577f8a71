"""A preset made by the automatic planner (planning/preset.py; the 3-RRR's rrr-crossing): the
cached reference is the planner's own, bitwise; a second process reads it without planning;
anything the plan depends on plans anew; two processes missing it plan it once."""

import multiprocessing
import os

import numpy as np
import pytest

from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.planning import preset as P
from pkmcross.planning.planner import plan_crossing_auto
from test_reference_cache import assert_same_reference

A, B = (0.0, 0.15), (0.0, 0.02)
#: a small search (about 1 s): the cache, not the planner, is under test
TINY = dict(round_trip=True, n_seeds=3, maxfev=4, n_refine=1, seed=2)


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("PKMCROSS_DERIVED_DIR", str(tmp_path))
    P._cached.cache_clear()
    yield tmp_path
    P._cached.cache_clear()


def _files(d):
    return sorted(f.name for f in d.glob("preset_*.py"))


def test_the_cached_preset_is_the_planner_s_reference_bitwise(cache_dir, monkeypatch):
    robot = FiveBar.ls2n()
    ref = P.planned_preset(robot, "tiny-trip", A, B, **TINY)
    assert len(_files(cache_dir)) == 1
    fresh = plan_crossing_auto(robot, A, B, **TINY).reference
    # the planner names its result "planned" and times itself; the rest is the same
    assert ref.name == "tiny-trip" and fresh.name == "planned"
    fresh = type(fresh)(fresh.mechanism, fresh.segments, fresh.working_mode, fresh.crossings,
                        ref.name, dict(fresh.config, planner=dict(
                            fresh.config["planner"],
                            planning_time_s=ref.config["planner"]["planning_time_s"])))
    assert_same_reference(ref, fresh)
    # another process: read from the file, no planning (the planner would fail here)
    P._cached.cache_clear()

    def refuse(*a, **k):
        raise AssertionError("planned again although the cache holds the plan")

    monkeypatch.setattr(P, "plan_crossing_auto", refuse)
    again = P.planned_preset(robot, "tiny-trip", A, B, **TINY)
    assert again is not ref
    assert_same_reference(again, ref)
    assert P.planned_preset(robot, "tiny-trip", A, B, **TINY) is again   # one per process


def test_anything_the_plan_depends_on_gives_another_key():
    robot = FiveBar.ls2n()
    req = dict(TINY, start=A, end=B)
    key = P.preset_key(robot, "tiny-trip", req)
    assert P.preset_key(FiveBar.ls2n(), "tiny-trip", dict(req)) == key
    assert P.preset_key(robot.scaled({"m3": 1.01}), "tiny-trip", req) != key
    assert P.preset_key(robot, "tiny-trip", dict(req, seed=3)) != key
    assert P.preset_key(robot, "tiny-trip", dict(req, end=(0.0, 0.021))) != key
    assert P.preset_key(robot, "other", req) != key


def test_a_changed_source_plans_anew(cache_dir, monkeypatch):
    robot = FiveBar.ls2n()
    P.planned_preset(robot, "tiny-trip", A, B, **TINY)
    first = _files(cache_dir)
    monkeypatch.setattr(P, "_sources_digest", lambda: "another version of the code")
    P._cached.cache_clear()
    P.planned_preset(robot, "tiny-trip", A, B, **TINY)
    second = _files(cache_dir)
    assert len(first) == len(second) == 1 and first != second    # the stale one removed


def _plan_in_child(d, q):
    os.environ["PKMCROSS_DERIVED_DIR"] = d
    from pkmcross.planning import preset as PP
    calls = []
    real = PP._record_source

    def counted(*a):
        calls.append(1)
        return real(*a)

    PP._record_source = counted
    ref = PP.planned_preset(FiveBar.ls2n(), "tiny-trip", A, B, **TINY)
    q.put((len(calls), ref.segments[0].t_s))


def test_two_processes_missing_the_preset_plan_it_once(cache_dir):
    ctx = multiprocessing.get_context("fork")
    q = ctx.Queue()
    ps = [ctx.Process(target=_plan_in_child, args=(str(cache_dir), q)) for _ in range(2)]
    for p in ps:
        p.start()
    out = [q.get(timeout=120) for _ in ps]
    for p in ps:
        p.join(timeout=60)
    assert sorted(c for c, _ in out) == [0, 1], out
    assert out[0][1] == out[1][1]


def test_the_3rrr_preset_is_planned_by_the_planner():
    from pkmcross import robots
    entry = robots.get("3rrr")
    ref = entry.preset(entry.build())
    planner = ref.config["planner"]
    assert ref.name == "rrr-crossing"
    assert planner["round_trip"] and planner["seed"] == 0 and planner["crossing_legs"] == [
        True, True]
    assert [(c.assembly_mode_before, c.assembly_mode_after) for c in ref.crossings] == [
        (-1, 1), (1, -1)]
    assert np.allclose(planner["poses"][0], planner["poses"][2])
