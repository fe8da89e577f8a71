"""The robot registry (issue 21, item 2): one entry per robot, iterated by the cases, the CLI,
the figures, the observer study and the warm-up; no other module names a robot."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pkmcross import robots
from pkmcross.robots import register

SRC = Path(__file__).resolve().parents[1] / "src" / "pkmcross"
ENTRIES = robots.entries()
IDS = [r.name for r in ENTRIES]


def test_names_get_and_lookups_agree():
    assert robots.names() == tuple(r.name for r in ENTRIES)
    assert len(set(robots.names())) == len(ENTRIES) >= 3
    for r in ENTRIES:
        assert robots.get(r.name) is r
        assert robots.by_case(r.case) is r and robots.by_case(r.case_alias) is r
        if r.cli_name:
            assert robots.by_cli_name(r.cli_name) is r
        assert robots.for_mechanism(r.build()) is r
        assert robots.for_mechanism(r.mechanism_class) is r


@pytest.mark.parametrize("call, arg, match", [
    (robots.get, "delta", r"robot must be one of \['five-bar', 'five-bar-dyad', '3rpr', '3rrr'\], "
                          r"got 'delta'"),
    (robots.by_case, "delta", r"case must be one of .*rpr-crossing.*got 'delta'"),
    (robots.by_cli_name, "five-bar-dyad",
     r"--mechanism must be one of \['five-bar', '3rpr', '3rrr'\]"),
    (robots.for_mechanism, object(), r"no registered robot is a object"),
])
def test_an_unknown_name_is_refused_naming_what_exists(call, arg, match):
    with pytest.raises(ValueError, match=match) as e:
        call(arg)
    assert isinstance(e.value, KeyError)            # dict-like lookups keep working


def test_register_refuses_a_taken_name_and_a_plant_without_builder(monkeypatch):
    r = robots.get("3rpr")
    monkeypatch.setattr(robots.registry, "_REGISTRY", dict(robots.registry._REGISTRY))
    with pytest.raises(ValueError, match="name '3rpr' is already robot '3rpr'"):
        register(r)
    fresh = dataclasses.replace(r, name="other", case="other-case", case_alias="other",
                                cli_name="other")
    with pytest.raises(ValueError, match=r"plants \['pinocchio'\] have no builder"):
        register(dataclasses.replace(fresh, plant_builders={"kkt": r.plant_builders["kkt"]}))
    with pytest.raises(TypeError, match="register takes a Robot, got dict"):
        register({"name": "x"})
    assert register(fresh) is fresh and robots.get("other") is fresh
    assert robots.for_mechanism(r.build()) is r     # the class's first entry still answers


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_an_entry_is_consistent_with_its_model(r):
    """What the entry says against what the model says of itself."""
    m = r.build()
    assert isinstance(m, r.mechanism_class)
    k = len(m.coordinate_names)
    assert len(r.pose_names) == k and r.pose_units.count(",") == (0 if r.pose_units == "m" else k - 1)
    assert r.effort_unit == ("N" if m.joint_units[0] == "m" else "N·m")
    assert set(r.trial_parameters) <= set(m.dynamic_parameter_names)
    perturbed = m.scaled({p: 1.1 for p in r.trial_parameters})     # each one moves the model
    assert perturbed != m
    assert 0 < r.eps < 0.5
    assert set(r.controllers) >= {"singular", "classic", "pd"}
    assert r.kind in ("type2", "lpjts")
    assert r.has_orientation == (r.slice_phi is not None)


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_the_preset_crosses_what_the_entry_says(r):
    m = r.build()
    ref = r.preset(m)
    assert ref.mechanism == m
    assert getattr(ref, "kind", "type2") == r.kind
    assert len(ref.crossings) >= 1
    # the reference starts regular: σ away from the locus by more than the entry's ε
    s = ref.state(ref.t_start)
    kin = m.kinematics(s)
    from pkmcross.model.mechanism import inv_cond
    M = kin.A / m.x_weights if r.kind == "type2" else kin.Jd   # σ's weighted coordinates
    assert inv_cond(M) > 2 * r.eps        # beyond the blend: the controller starts classical


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_its_two_plants_are_of_its_robot_and_agree(r):
    """Both plant builders of an entry give the same motion from the preset's start under a
    constant effort (the KKT plant and the independent Pinocchio closed chain): a builder of
    another robot's plant, or wrong parameters, would not build or not agree."""
    m = r.build()
    ref = r.preset(m)
    s = ref.state(ref.t_start)
    tau = 0.2 * np.ones(m.n_dof) * (1.0 if r.effort_unit == "N·m" else 5.0)
    out = {}
    for kind in r.plants:
        plant = r.plant(kind, m, dt=1e-4)
        z = plant.initial_state(s.x, s.qa)
        qa, _ = plant.joints(plant.step(z, tau, 0.02))
        out[kind] = qa - s.qa
    moved = np.abs(out["kkt"]).max()
    assert moved > 1e-5                               # it moved measurably ...
    # ... and the two plants agree to 1e-9 of that motion (RK4 at 1e-4 s on both; measured
    # 7e-15 rad of 1e-4 rad on the five-bar, 3e-17 m of 5e-4 m on the 3-RPR)
    np.testing.assert_allclose(out["pinocchio"], out["kkt"], atol=1e-9 * moved)
    with pytest.raises(ValueError, match=f"plant must be one of \\['kkt', 'pinocchio'\\] for the "
                                         f"{r.title}, got 'mujoco'"):
        r.plant("mujoco", m)


def test_the_cases_are_the_registry():
    from pkmcross.experiments.cases import CASES, ExperimentConfig, trial_sensor
    assert tuple(CASES) == robots.case_names()
    for r in ENTRIES:
        c = CASES[r.case]
        assert (c.controllers, c.plants, c.trial_parameters, c.eps) == \
            (r.controllers, r.plants, r.trial_parameters, r.eps)
        assert trial_sensor(r.case) is r.trial_sensor
        assert ExperimentConfig(case=r.case).eps == r.eps


def test_the_observer_of_a_case_takes_its_robots_settings():
    from pkmcross.experiments.cases import ExperimentConfig, make_observer
    for r in ENTRIES:
        m = r.build()
        obs = make_observer(m, r.preset(m), ExperimentConfig(case=r.case))
        for k, v in r.observer.items():
            got = obs.window / 1000.0 if k == "window_s" else getattr(obs, k)   # at 1 kHz
            assert got == pytest.approx(v), (r.name, k)


def test_the_cli_choices_are_the_registry():
    from pkmcross.cli import plan, reproduce, trajectory, tune_eps, workspace
    assert set(reproduce.CASE_NAMES) == {r.case_alias for r in ENTRIES}
    assert plan.MECHANISMS == trajectory.MECHANISMS == workspace.MECHANISMS == robots.cli_names()
    assert tune_eps.PRESETS == trajectory.PRESETS == robots.case_names()
    for r in ENTRIES:
        if r.cli_name:
            assert plan._MECH[r.cli_name]["eps"] == r.eps
            assert trajectory._POSE[r.cli_name] == (r.pose_names, r.pose_units)


# ---- no module outside the robots' own folders names a robot ---------------------------

#: the robots' classes and their hand-written plants
ROBOT_NAMES = {"FiveBar", "FiveBarDyad", "ThreeRPR", "KKTFiveBar", "PinocchioFiveBar",
               "PinocchioFiveBarDyad", "PinocchioThreeRPR"}
#: the modules that still name robots, each for a reason (the compiled kernels' dispatch no
#: longer does: it reads the list of declarations, model/robots/declared.py)
STILL_NAMED = {
    "plants/kkt.py": "KKTFiveBar, the smaller (qa, x) plant of the massless-distal five-bar",
    "plants/pinocchio_five_bar.py": "the Pinocchio plants, written per robot",
    "plants/pinocchio_five_bar_dyad.py": "the Pinocchio plants, written per robot",
    "plants/pinocchio_three_rpr.py": "the Pinocchio plants, written per robot",
    "plants/__init__.py": "the plants' public names (imported on use: Pinocchio is optional)",
    "model/__init__.py": "the model's public names",
    "model/workspace.py": "the workspace maps: the five-bar's aspects, the 3-RPR's slices",
    "reference/presets.py": "the presets are planned on their robots (the registry's preset)",
    "reference/contact.py": "the LPJTS contact of the dyad's elbow",
    "experiments/warmup.py": "the first run's compile plan: the kernels of the default case",
}


def _names_a_robot(path: Path) -> set:
    hits = set()
    for n in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(n, ast.Name) and n.id in ROBOT_NAMES:
            hits.add(n.id)
        elif isinstance(n, ast.Attribute) and n.attr in ROBOT_NAMES:
            hits.add(n.attr)
        elif isinstance(n, ast.ImportFrom) and n.module and (
                (".model.robots" in n.module and n.module != "pkmcross.model.robots.declared")
                or n.module.startswith("pkmcross.plants.pinocchio_")):
            hits.add(n.module)
    return hits


def _naming_modules() -> dict:
    out = {}
    for f in sorted(SRC.rglob("*.py")):
        if "__pycache__" in f.parts:       # generated modules (rewritten while tests run)
            continue
        rel = f.relative_to(SRC).as_posix()
        if rel.startswith(("model/robots/", "robots/")):
            continue
        hits = _names_a_robot(f)
        if hits:
            out[rel] = hits
    return out


def test_no_module_outside_the_robots_folders_names_a_robot():
    named = _naming_modules()
    new = {k: sorted(v) for k, v in named.items() if k not in STILL_NAMED}
    assert not new, (f"these modules name a robot; take the fact from its registry entry "
                     f"(pkmcross.robots) instead: {new}")
    stale = sorted(set(STILL_NAMED) - set(named))
    assert not stale, f"no longer name a robot: remove them from STILL_NAMED: {stale}"


def test_the_check_sees_a_robot_named_in_a_new_module(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from pkmcross.model import ThreeRPR\n\ndef f(m):\n"
                 "    return isinstance(m, ThreeRPR)\n")
    assert _names_a_robot(f) == {"ThreeRPR"}
    f.write_text("from pkmcross.model.robots.five_bar.model import ls2n_geometry\n")
    assert _names_a_robot(f) == {"pkmcross.model.robots.five_bar.model"}
    f.write_text("'''FiveBar in a docstring is prose'''\nx = 'ThreeRPR'\n")
    assert _names_a_robot(f) == set()
