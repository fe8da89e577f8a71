"""Metric keys without units in their names, and their units from the mechanism (issue 21,
item 3): ``peak_abs_torque_nm`` held N and ``peak_error_rad`` m on the 3-RPR. The keys of
the previous release still read for one release, with a DeprecationWarning naming the new
key (metrics.json: test_simulation / test_rpr_cli; the campaign store: test_campaigns)."""

import json
import pickle
import warnings

import pytest

from pkmcross import FiveBar
from pkmcross.experiments.cases import CASES, ExperimentConfig, run_case, run_trials
from pkmcross.simulation.metrics import RENAMED_METRICS, Metrics, metric_units

pytestmark = pytest.mark.usefixtures("kernels")

#: the keys the previous release wrote and the ones now (spelled out here, not read from
#: RENAMED_METRICS: the table is what is under test)
TOP = {"peak_abs_torque_nm": "peak_abs_effort",
       "peak_abs_applied_torque_nm": "peak_abs_applied_effort",
       "max_torque_step_nm": "max_effort_step",
       "max_torque_step_near_crossing_nm": "max_effort_step_near_crossing",
       "rms_error_rad": "rms_error", "peak_error_rad": "peak_error",
       "final_position_error_m": "final_position_error", "max_loop_drift_m": "max_loop_drift",
       "max_loop_drift_per_loop_m": "max_loop_drift_per_loop",
       "time_sigma_below_1_s": "time_sigma_below_1",
       "time_sigma_p_below_1_s": "time_sigma_p_below_1"}
OBSERVER = {"deadline_s": "deadline"}
OBSERVER_CROSSING = {"decision_delay_s": "decision_delay",
                     "decision_delay_after_robot_zone_s": "decision_delay_after_robot_zone"}
STOP = {"peak_abs_torque_after_stop_nm": "peak_abs_effort_after_stop",
        "peak_abs_commanded_torque_after_stop_nm": "peak_abs_commanded_effort_after_stop",
        "time_to_rest_s": "time_to_rest", "brake_limit_nm": "brake_effort_limit",
        "gain_per_s": "brake_gain"}


@pytest.fixture(scope="module")
def stopped():
    """The paper's round trip at 250 Hz, PD with the torques limited to 0.5 N·m, observed
    and stopped after its failed crossing: a short run with every metric, observer and stop
    included."""
    cfg = ExperimentConfig(rate_hz=250.0, torque_limit=0.5)
    return run_case(cfg, ("pd",), observe=True, on_failed_crossing="stop")[2]["pd"]


def test_mechanism_units_five_bar_and_3rpr():
    """The five-bar's actuated joints are revolute: N·m and rad; the 3-RPR's legs are
    prismatic: N and m; and the metric units follow them."""
    five = FiveBar.ls2n()
    rpr = CASES["rpr-crossing"].model()
    assert five.joint_units == ("rad", "rad") and five.effort_units == ("N·m", "N·m")
    assert rpr.joint_units == ("m", "m", "m") and rpr.effort_units == ("N", "N", "N")
    u = metric_units(rpr.joint_units, rpr.effort_units, rpr.coordinate_names,
                     rpr.coordinate_units)
    assert u["peak_abs_effort"] == ["N", "N", "N"] and u["peak_error"] == ["m", "m", "m"]
    assert u["max_effort_step_near_crossing"] == "N"
    assert u["final_error_per_coordinate"] == {"x": "m", "y": "m", "phi": "rad"}
    u = metric_units(five.joint_units)                 # efforts from the joints' units
    assert u["peak_abs_effort"] == ["N·m", "N·m"] and u["rms_error"] == ["rad", "rad"]


def test_a_joint_unit_without_an_effort_unit_is_refused():
    from pkmcross.model.mechanism import Mechanism

    class Odd:
        joint_units = ("rad", "deg")
        effort_units = Mechanism.effort_units
    with pytest.raises(ValueError, match=r"Odd.joint_units = \('rad', 'deg'\).*'rad' or 'm'"
                                         r".*'deg'"):
        Odd().effort_units


def test_result_metrics_new_keys_with_units_and_the_old_keys_warn(stopped):
    m = stopped.metrics
    assert m["status"] == "stopped"
    for new in TOP.values():
        assert new in dict(m), new
    u = m["units"]
    assert u["peak_abs_effort"] == ["N·m", "N·m"] and u["peak_error"] == ["rad", "rad"]
    assert u["stop"]["time_to_rest"] == "s" and u["observer"]["deadline"] == "s"
    # every old key reads the new value, warning with the new key's name
    for part, table in ((m, TOP), (m["observer"], OBSERVER),
                        (m["observer"]["crossings"][0], OBSERVER_CROSSING),
                        (m["stop"], STOP), (stopped.stop, STOP)):
        for old, new in table.items():
            assert old not in dict(part) and new in dict(part), (old, new)
            with pytest.warns(DeprecationWarning, match=f"'{old}' is renamed '{new}'"):
                assert part[old] == part[new]
            with pytest.warns(DeprecationWarning, match=f"'{new}'"):
                assert part.get(old) == part[new]
            with pytest.warns(DeprecationWarning, match=f"'{new}'"):
                assert old in part
    assert set(TOP) | set(OBSERVER) | set(OBSERVER_CROSSING) | set(STOP) == set(RENAMED_METRICS)
    with warnings.catch_warnings():
        warnings.simplefilter("error")                # neither a new key nor any other warns
        assert m.get("no_such_metric", 3) == 3 and "no_such_metric" not in m
        with pytest.raises(KeyError):
            m["no_such_metric_nm"]
        m["peak_abs_effort"]


def test_metrics_serialise_and_pickle_with_the_new_keys_only(stopped):
    m = stopped.metrics
    text = json.dumps(m)
    assert [k for k in RENAMED_METRICS if f'"{k}"' in text] == []
    assert json.loads(text)["peak_abs_effort"] == m["peak_abs_effort"]
    back = pickle.loads(pickle.dumps(m))              # across run_batch's processes
    assert type(back) is Metrics and back == m
    with pytest.warns(DeprecationWarning, match="peak_error"):
        assert back["peak_error_rad"] == m["peak_error"]
    assert type(m.copy()) is Metrics


def test_run_trials_rows_and_spread_new_keys_units_and_aliases():
    tr = run_trials(ExperimentConfig(rate_hz=250.0), 2, workers=1)
    row, spread = tr["trials"][0], tr["spread"]
    assert {"peak_abs_effort", "peak_error", "rms_error", "max_effort_step_near_crossing",
            "final_position_error"} <= set(row)
    assert set(spread) == {"peak_abs_effort", "peak_error", "max_effort_step_near_crossing",
                           "final_position_error"}
    assert tr["units"]["peak_abs_effort"] == ["N·m", "N·m"]
    assert tr["units"]["final_position_error"] == "m"
    with pytest.warns(DeprecationWarning, match="'peak_abs_effort'"):
        assert row["peak_abs_torque_nm"] == row["peak_abs_effort"]
    with pytest.warns(DeprecationWarning, match="'max_effort_step_near_crossing'"):
        assert spread["max_torque_step_near_crossing_nm"] == \
            spread["max_effort_step_near_crossing"]
    text = json.dumps(tr)
    assert [k for k in RENAMED_METRICS if f'"{k}"' in text] == []
