"""One name for the mechanism argument: ``mechanism`` (issue 21, item 4).

The old keyword names (``mech``, ``model``, ``robot``) keep working for one release with a
DeprecationWarning naming ``mechanism``; giving both is a TypeError. No public signature of
src/pkmcross still calls the mechanism anything else (read from the source with ``ast``)."""

from __future__ import annotations

import ast
import importlib
import warnings
from pathlib import Path

import numpy as np
import pytest

from pkmcross import FiveBar
from pkmcross.control import SingularityCTC
from pkmcross.experiments.cases import ExperimentConfig, make_controller
from pkmcross.model.workspace import workspace_map
from pkmcross.observer.observer import ModeObserver
from pkmcross.reference import paper_table2, plan_crossing

SRC = Path(__file__).resolve().parents[1] / "src"
ROBOT = FiveBar.ls2n()
SPEC = dict(x_start=(0.0, 0.15), x_end=(0.0, 0.02), x_s=(-0.048, 0.067), xd_s=(0.0, -0.374),
            xdd_s=(2.0, 0.469), t0=0.0, t_si=0.25, t_s=0.35, t_so=0.45, tf=0.7)
T_PROBE = (0.1, 0.3, 0.35, 0.5)                  # s: before, at and after the crossing


def _ref():
    return paper_table2(ROBOT)


def _samples(ref):
    return np.array([np.concatenate([ref.state(t).x, ref.state(t).qa]) for t in T_PROBE])


def _torques(ctrl):
    ref = ctrl.reference
    out = []
    for t in T_PROBE:
        s = ref.state(t)
        out.append(ctrl.step(t, s.qa + 1e-3, s.qa_dot))
    return np.array(out)


def _observer(obs):
    return (obs.model, obs.kind, obs.Hmax, len(obs.parameters))


# (what, call(**mechanism keyword) -> a comparable result, old keyword)
CASES = {
    "SingularityCTC": (lambda **kw: _torques(SingularityCTC(reference=_ref(), kp=900.0, kd=60.0,
                                                            backend="numpy", **kw)), "model"),
    "ModeObserver": (lambda **kw: _observer(ModeObserver(rate_hz=1000.0, **kw)), "model"),
    "plan_crossing": (lambda **kw: _samples(plan_crossing(segments=[SPEC], design=True, **kw)),
                      "mech"),
    "paper_table2": (lambda **kw: _samples(paper_table2(**kw)), "mech"),
    "workspace_map": (lambda **kw: workspace_map(n=30, points={}, **kw).aspect, "robot"),
    "make_controller": (lambda **kw: _torques(make_controller(
        name="singular", reference=_ref(), cfg=ExperimentConfig(backend="numpy"), **kw)),
        "model"),
}


def _same(a, b):
    """a and b equal: arrays exactly (the same computation), tuples item by item."""
    if isinstance(a, tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_allclose(a, b, rtol=0.0, atol=0.0)
    else:
        assert a == b


@pytest.mark.parametrize("name", list(CASES))
def test_old_keyword_warns_naming_mechanism_and_gives_the_same_result(name):
    call, old = CASES[name]
    with warnings.catch_warnings():
        warnings.simplefilter("error")             # the new keyword does not warn
        new = call(mechanism=ROBOT)
    with pytest.warns(DeprecationWarning, match=rf"^{name}\(\): keyword '{old}' is deprecated, "
                                                r"use 'mechanism'") as rec:
        got = call(**{old: ROBOT})
    assert all(r.filename == __file__ for r in rec)  # attributed to the caller's line
    _same(got, new)


@pytest.mark.parametrize("name", list(CASES))
def test_old_and_new_keyword_together_is_a_type_error(name):
    call, old = CASES[name]
    with pytest.raises(TypeError, match=rf"got both '{old}' .*'mechanism'; pass only mechanism="):
        call(**{old: ROBOT, "mechanism": ROBOT})


def test_results_depend_on_the_mechanism_passed():
    """The comparison above is not vacuous: another mechanism gives other numbers."""
    other = ROBOT.replace(l12=ROBOT.l12 * 1.02)
    call, old = CASES["workspace_map"]
    with pytest.warns(DeprecationWarning):
        a = call(**{old: other})
    assert not np.array_equal(a, call(mechanism=ROBOT))


def test_controller_observer_and_estimator_expose_mechanism_beside_model():
    ref = _ref()
    ctrl = SingularityCTC(ROBOT, ref, 900.0, 60.0, estimator="dgm")
    obs = ModeObserver(ROBOT, 1000.0)
    for o in (ctrl, obs, ctrl.estimator):
        assert o.mechanism is ROBOT and o.model is ROBOT


# --- every public callable renamed in issue 21 keeps its old keyword --------------------------
#: (module, qualified name, old keyword): the public callables whose mechanism argument was
#: renamed to ``mechanism``; each accepts the old keyword for one release
RENAMED = [
    ("pkmcross.cli.plan", "closed_loop_verifier", "mech"),
    ("pkmcross.cli.trajectory", "build", "robot"),
    ("pkmcross.control.controllers", "JointController.__init__", "model"),
    ("pkmcross.control.controllers", "SingularityCTC.__init__", "model"),
    ("pkmcross.control.controllers", "ClassicalCTC.__init__", "model"),
    ("pkmcross.control.controllers", "PDFriction.__init__", "model"),
    ("pkmcross.control.estimators", "DesiredEstimator.__init__", "model"),
    ("pkmcross.control.estimators", "DGMEstimator.__init__", "model"),
    ("pkmcross.control.estimators", "make_estimator", "model"),
    ("pkmcross.control.lqr", "SingularityLQR.__init__", "model"),
    ("pkmcross.experiments.cases", "true_params", "model"),
    ("pkmcross.experiments.cases", "plant_params", "model"),
    ("pkmcross.experiments.cases", "perturbed_plant_params", "model"),
    ("pkmcross.experiments.cases", "make_observer", "model"),
    ("pkmcross.experiments.cases", "make_controller", "model"),
    ("pkmcross.model.workspace", "workspace_map", "robot"),
    ("pkmcross.model.workspace", "stroke_limit_curves", "robot"),
    ("pkmcross.observer.observer", "has_passive_branches", "model"),
    ("pkmcross.observer.observer", "ModeObserver.__init__", "model"),
    ("pkmcross.observer.observer", "brake_torque", "model"),
    ("pkmcross.observer.observer", "branch_spread", "model"),
    ("pkmcross.observer.observer", "branch_inv_kappa", "model"),
    ("pkmcross.observer.observer", "branch_sigma", "model"),
    ("pkmcross.observer.observer", "branch_at", "model"),
    ("pkmcross.observer.observer", "stop_outcome", "model"),
    ("pkmcross.observer.observer", "ObserverDGMEstimator.__init__", "model"),
    ("pkmcross.planning.planner", "friction_floor", "mech"),
    ("pkmcross.plants.pinocchio_five_bar_dyad", "PinocchioFiveBarDyad.__init__", "mech"),
    ("pkmcross.reference.base", "check_path", "mech"),
    ("pkmcross.reference.contact", "required_phi_ddot", "mech"),
    ("pkmcross.reference.contact", "plan_contact", "mech"),
    ("pkmcross.reference.crossing", "criterion_at", "mech"),
    ("pkmcross.reference.crossing", "design_acceleration", "mech"),
    ("pkmcross.reference.crossing", "plan_crossing", "mech"),
    ("pkmcross.reference.presets", "paper_table2", "mech"),
    ("pkmcross.reference.presets", "lpjts_demo", "mech"),
    ("pkmcross.reference.presets", "type2_normal", "mech"),
    ("pkmcross.reference.presets", "rpr_crossing", "mech"),
    ("pkmcross.robots.five_bar", "true_params", "model"),
    ("pkmcross.robots.five_bar_dyad", "true_params", "model"),
    ("pkmcross.robots.three_rpr", "true_params", "model"),
    ("pkmcross.simulation.metrics", "crossing_success", "model"),
    ("pkmcross.simulation.metrics", "compute_metrics", "model"),
    ("pkmcross.simulation.metrics", "robot_sigma", "model"),
    ("pkmcross.simulation.metrics", "singular_zones", "model"),
    ("pkmcross.simulation.metrics", "observer_metrics", "model"),
    ("pkmcross.viz.plotting", "draw_base", "robot"),
    ("pkmcross.viz.plotting", "draw_robot", "robot"),
    ("pkmcross.viz.plotting", "workspace_figure", "robot"),
    ("pkmcross.viz.plotting", "trajectory_path_figure", "robot"),
    ("pkmcross.viz.plotting", "draw_dyad_circle", "mech"),
    ("pkmcross.viz.plotting", "fig4_path", "robot"),
    ("pkmcross.viz.plotting", "crossing_animation", "robot"),
]


@pytest.mark.parametrize("module, qualname, old", RENAMED,
                         ids=[f"{m.rsplit('.', 1)[1]}.{q}" for m, q, _ in RENAMED])
def test_every_renamed_callable_maps_its_old_keyword(module, qualname, old):
    if module.startswith("pkmcross.plants.pinocchio_"):
        pytest.importorskip("pinocchio")
    obj = importlib.import_module(module)
    for part in qualname.split("."):
        obj = getattr(obj, part)
    assert getattr(obj, "__renamed_kwargs__", None) == {old: "mechanism"}, (
        f"{module}.{qualname} does not accept its old keyword {old!r}")


# --- no public signature still names the mechanism mech, robot or model --------------------
OLD_NAMES = {"mech", "robot", "model"}
#: (file under src/pkmcross, function qualname, parameter): public parameters with an old
#: name on purpose — each is not the mechanism, or cannot be renamed cheaply
EXCEPTIONS = {
    ("robots/registry.py", "register", "robot"): "a Robot registry entry, not a Mechanism",
    # a robot *declaration* (pkmcross.model.declaration.Robot) — what a Mechanism is made
    # from — not a Mechanism
    **{("model/derive.py", f, "robot"): "a declaration, not a Mechanism"
       for f in ("Terms.__init__", "symbolic_terms", "cache_key", "Derived.__init__", "derive")},
    ("model/declaration.py", "evaluate", "robot"): "a declaration, not a Mechanism",
    ("deploy/config.py", "angle_mask", "robot"): "a declaration, not a Mechanism",
    **{("model/derive_c.py", f, "robot"): "a declaration, not a Mechanism"
       for f in ("generate_c", "c_key", "c_source")},
}


def _public_signatures():
    """(file, qualname, parameter) of every parameter of a public function or method
    (neither it nor its class starts with '_'; __init__ counts), nested functions aside."""
    out = []
    for f in sorted((SRC / "pkmcross").rglob("*.py")):
        if "__pycache__" in f.parts:       # generated modules (rewritten while tests run)
            continue
        rel = f.relative_to(SRC / "pkmcross").as_posix()

        def visit(node, prefix):
            for ch in ast.iter_child_nodes(node):
                if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    if ch.name.startswith("_") and ch.name != "__init__":
                        continue
                    a = ch.args
                    for arg in a.posonlyargs + a.args + a.kwonlyargs:
                        out.append((rel, prefix + ch.name, arg.arg))
                elif isinstance(ch, ast.ClassDef) and not ch.name.startswith("_"):
                    visit(ch, prefix + ch.name + ".")
                elif not isinstance(ch, ast.ClassDef):
                    visit(ch, prefix)
        visit(ast.parse(f.read_text(encoding="utf-8")), "")
    return out


def test_no_public_signature_calls_the_mechanism_mech_robot_or_model():
    sigs = _public_signatures()
    assert ("reference/crossing.py", "plan_crossing", "mechanism") in sigs   # the scan sees them
    offenders = [s for s in sigs if s[2] in OLD_NAMES and s not in EXCEPTIONS]
    assert not offenders, ("public parameters still named mech/robot/model (rename them to "
                           f"'mechanism' with renamed_kwargs, or justify in EXCEPTIONS): "
                           f"{offenders}")
    assert set(EXCEPTIONS) <= set(sigs), "an exception no longer exists: drop it"
