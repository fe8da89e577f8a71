"""Closed-loop simulation and the reproduction's acceptance figures (issue 5)."""

import json

import numpy as np
import pytest

from pkmcross import FiveBar
from pkmcross.control import SingularityCTC
from pkmcross.experiments.cases import ExperimentConfig, run_case, run_trials
from pkmcross.plants import KKTFiveBar
from pkmcross.reference import paper_table2
from pkmcross.simulation import SensorModel, simulate

ROBOT = FiveBar.ls2n()
# closed loops run on the compiled path: wait for the kernels (see conftest)
pytestmark = pytest.mark.usefixtures("kernels")


@pytest.fixture(scope="module")
def ref():
    """Table 2's A → B → A (built here, not at import: collection runs in every worker)."""
    return paper_table2(ROBOT)


@pytest.fixture(scope="module")
def nominal():
    """Plant = identified model, 1 kHz, all three controllers (paper's Figs. 4–5)."""
    _, _, res = run_case(ExperimentConfig())
    for name, r in res.items():
        m = r.metrics
        print(f"\n{name}: status {m['status']}, peak |tau| {m['peak_abs_effort']}, step near "
              f"crossing {m['max_effort_step_near_crossing']:.3g}, peak err {m['peak_error']}, "
              f"final {m['final_position_error']:.2e} m, drift {m['max_loop_drift']:.1e}")
    return res


def test_singular_controller_crosses_both(nominal):
    m = nominal["singular"].metrics
    assert m["status"] == "ok"
    assert [c["success"] for c in m["crossings"]] == [True, True]
    assert [c["mode_after"] for c in m["crossings"]] == [-1, 1]
    assert m["start_mode"] == m["final_mode"] == 1
    assert m["final_position_error"] < 1e-4           # 3.45e-5 m measured (the print above)
    assert max(m["peak_abs_effort"]) < 3.0
    assert m["max_effort_step_near_crossing"] < 1.0
    assert m["max_loop_drift"] < 1e-9


def test_classical_ctc_degenerates(nominal):
    s, c = nominal["singular"].metrics, nominal["classic"].metrics
    near = lambda r: np.max(np.abs(r.tau_cmd[np.abs(r.t - 0.35) < 0.05]))  # noqa: E731
    assert near(nominal["classic"]) >= 10 * near(nominal["singular"])
    assert c["max_effort_step_near_crossing"] > 50
    assert max(c["peak_abs_effort"]) >= 10 * max(s["peak_abs_effort"])


def test_classical_ctc_with_torque_limit_is_not_silently_ok():
    _, _, res = run_case(ExperimentConfig(torque_limit=5.0), ("classic", "singular"))
    assert res["classic"].status in ("saturated", "diverged")
    assert res["classic"].metrics["torque_limit_hits"] > 0
    assert res["singular"].status == "ok"
    assert np.all(np.abs(res["classic"].tau[: res["classic"].n_valid]) <= 5.0)


def test_singular_controller_survives_model_mismatch():
    """True plant: +20 % end-effector mass, −20 % proximal inertias, 20 g distal links."""
    cfg = ExperimentConfig(true_m3_scale=1.2, true_zz_scale=0.8, true_distal_mass=0.02)
    _, _, res = run_case(cfg, ("singular",))
    m = res["singular"].metrics
    print(f"\nmismatch: {m['status']}, crossings {[c['success'] for c in m['crossings']]}, "
          f"peak err {m['peak_error']}, final {m['final_position_error']:.2e} m")
    assert m["all_crossings_succeeded"]
    assert m["final_mode"] == 1


def test_twenty_trials_with_noise_and_parameter_errors():
    from pkmcross.experiments.cases import (TRIAL_PARAMETERS, TRIAL_SENSOR,
                                            case_model_and_reference, make_controller, make_plant,
                                            perturbed_plant_params, plant_params)
    cfg = ExperimentConfig(seed=7)
    tr = run_trials(cfg, 20)
    print(f"\ntrials: {tr['successes']}/{tr['n']}, spread {tr['spread']}")
    assert tr["successes"] == 20
    # every trial records its seed and draws, and replays exactly: rebuild trial 3 from its
    # record alone (entropy and spawn key → its generator → parameter draws, then sensor
    # noise from the same generator) and run it on its own, outside the batch's threads
    t3 = tr["trials"][3]
    assert t3["spawn_key"] == [3] and set(t3["parameter_errors"]) >= {"zz11", "m3"}
    assert all(abs(v) <= 0.1 for v in t3["parameter_errors"].values())
    rng = np.random.default_rng(np.random.SeedSequence(t3["seed_entropy"],
                                                       spawn_key=tuple(t3["spawn_key"])))
    model, ref = case_model_and_reference(cfg)
    params, deltas = perturbed_plant_params(model, rng, 0.1, TRIAL_PARAMETERS)
    assert deltas == t3["parameter_errors"]
    res = simulate(make_plant(plant_params(model, cfg, base=params), cfg),
                   make_controller("singular", model, ref, cfg), ref, rate_hz=cfg.rate_hz,
                   sensor=TRIAL_SENSOR, torque_limit=cfg.torque_limit, rng=rng)
    m = res.metrics
    assert m["all_crossings_succeeded"] == t3["success"] and m["status"] == t3["status"]
    for key in ("peak_abs_effort", "peak_error", "rms_error",
                "max_effort_step_near_crossing", "final_position_error"):
        assert m[key] == t3[key], key
    # and another trial's record does not replay as this one
    assert tr["trials"][4]["peak_error"] != t3["peak_error"]


def test_result_shapes_and_zero_order_hold(ref):
    """Shapes of the record; and the torque is held over each control period: integrating
    the plant's own numpy dynamics (RK4, the same step) period by period with the recorded
    τ_k held constant reproduces the compiled loop's joint record (to rounding: measured
    1e-17; a torque interpolated between samples would be off by 2e-3 rad)."""
    ctrl = SingularityCTC(ROBOT, ref, 900, 60)
    res = simulate(KKTFiveBar(ROBOT), ctrl, ref, rate_hz=500, t_end=0.1)
    N = 51
    assert res.t.shape == (N,) and res.qa.shape == (N, 2) and res.tau.shape == (N, 2)
    assert res.sigma.shape == res.assembly_mode.shape == (N,)
    assert res.n_valid == N and res.status == "ok"
    assert res.config["control_rate_hz"] == 500 and res.config["loop"] == "compiled"
    plant = KKTFiveBar(ROBOT, backend="numpy")
    z = plant.initial_state(res.x_des[0], res.qa_des[0])
    for k in range(N - 1):
        z = plant.step(z, res.tau[k], 1 / 500)
        qa, qa_dot = plant.joints(z)
        np.testing.assert_allclose(qa, res.qa[k + 1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(qa_dot, res.qa_dot[k + 1], rtol=0, atol=1e-10)
    assert np.abs(np.diff(res.tau, axis=0)).max() > 0.1      # τ really changes between periods


def test_same_seed_same_run_and_noise_changes_it(ref):
    sensor = SensorModel(counts_per_rev=2**14, noise_std=1e-4, velocity="difference")

    def go(seed):
        return simulate(KKTFiveBar(ROBOT), SingularityCTC(ROBOT, ref, 900, 60), ref,
                        sensor=sensor, rng=seed, t_end=0.2)

    a, b, c = go(1), go(1), go(2)
    np.testing.assert_array_equal(a.tau, b.tau)
    assert np.max(np.abs(a.tau - c.tau)) > 0
    assert a.config["sensor"]["counts_per_rev"] == 2**14 and a.config["seed"] == 1

    # quantised readings: a spy in front of the same controller records what it is handed
    # (the interpreted loop, the same seed): every position reading is an integer multiple
    # of 2π/2^14, every differenced rate a multiple of that over the period, the reading is
    # within half a count plus the noise (5σ) of the plant's joint, and the controller,
    # given exactly these readings, returns the compiled run's torques bit for bit
    class Spy:
        name = "spy"

        def __init__(self, inner):
            self.inner, self.seen = inner, []

        def reset(self):
            self.seen.clear()
            self.inner.reset()

        def step(self, t, qa, qa_dot):
            self.seen.append((np.array(qa, float), np.array(qa_dot, float)))
            return self.inner.step(t, qa, qa_dot)

    spy = Spy(SingularityCTC(ROBOT, ref, 900, 60))
    r = simulate(KKTFiveBar(ROBOT), spy, ref, sensor=sensor, rng=1, t_end=0.2)
    assert r.config["loop"] == "python" and len(spy.seen) == len(r.t)
    q = np.array([s[0] for s in spy.seen])
    v = np.array([s[1] for s in spy.seen])
    step = 2 * np.pi / 2**14
    counts = q / step
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-9)
    rate_counts = v * (1 / 1000) / step
    np.testing.assert_allclose(rate_counts, np.round(rate_counts), rtol=0, atol=1e-9)
    assert np.all(v[0] == 0)
    assert np.all(np.abs(q - r.qa) <= step / 2 + 5 * 1e-4)
    assert np.unique(np.round(counts[:, 0])).size > 20          # the joint moved across counts
    np.testing.assert_array_equal(r.tau, a.tau)


def test_divergence_is_detected_and_arrays_keep_their_shape(ref):
    class Kick:
        name = "kick"

        def __init__(self):
            from pkmcross.control.controllers import Diagnostics
            self.last = Diagnostics()

        def reset(self):
            pass

        def step(self, t, qa, qa_dot):
            return np.array([2.0, -2.0])

    res = simulate(KKTFiveBar(ROBOT), Kick(), ref, divergence_bound=0.2)
    assert res.status == "diverged"
    assert res.n_valid < len(res.t)
    assert np.all(np.isnan(res.qa[res.n_valid:]))
    assert res.t.shape == (1401,)
    assert not res.metrics["all_crossings_succeeded"]


def test_one_sample_delay_shifts_measurements(ref):
    seen = []

    class Spy:
        name = "spy"

        def __init__(self):
            from pkmcross.control.controllers import Diagnostics
            self.last = Diagnostics()

        def reset(self):
            pass

        def step(self, t, qa, qa_dot):
            seen.append(np.array(qa))
            return np.array([0.5, 0.5])

    res = simulate(KKTFiveBar(ROBOT), Spy(), ref, sensor=SensorModel(delay=True), t_end=0.05)
    np.testing.assert_allclose(seen[5], res.qa[4], atol=0)
    np.testing.assert_allclose(seen[0], res.qa[0], atol=0)


def test_reproduce_cli_writes_everything(tmp_path, capsys):
    """Every file (crossing.gif too), the metrics and the observer's verdicts of one run
    of all the controllers. At 500 Hz, not the default 1 kHz (checked below without a
    run): the files and keys do not depend on the rate, the three controllers still cross
    both singularities and the observer decides both crossings right (it leaves the second
    undecided from 300 Hz down), and its work, samples × window samples, is a quarter."""
    from pkmcross.cli import build_parser, main, reproduce
    cfg, _ = reproduce.check(build_parser().parse_args(["reproduce"]))
    assert cfg.rate_hz == 1000                                   # the default rate
    rc = main(["reproduce", "--out", str(tmp_path), "--controller", "all", "--rate", "500"])
    assert rc == 0
    for f in ("fig4_path.png", "fig5_singular.png", "fig5_classic.png", "fig5_pd.png",
              "comparison.md", "metrics.json", "timeseries_singular.csv"):
        assert (tmp_path / f).stat().st_size > 500, f
    assert (tmp_path / "crossing.gif").stat().st_size > 10_000
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["case"] == "paper-table2" and m["control_rate_hz"] == 500
    keys = {"status", "crossings", "all_crossings_succeeded", "peak_abs_effort",
            "max_effort_step", "max_effort_step_near_crossing", "rms_error",
            "peak_error", "final_position_error", "max_loop_drift"}
    for name in ("singular", "classic", "pd"):
        assert keys <= set(m["controllers"][name])
        for c in m["controllers"][name]["crossings"]:
            assert {"t", "mode_before", "mode_after", "planned_mode_after", "success"} <= set(c)
    out = capsys.readouterr().out
    assert "singular" in out and "crossings 2/2" in out
    rows = np.loadtxt(tmp_path / "timeseries_singular.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] == 701                                  # 1.4 s at 500 Hz
    # the observer watched every run: its verdict per crossing, its column in the CSV
    header = (tmp_path / "timeseries_singular.csv").read_text().splitlines()[0].split(",")
    obs = rows[:, header.index("observed_mode")]
    assert set(np.unique(obs)) == {-1.0, 0.0, 1.0}
    for name in ("singular", "classic", "pd"):
        om = m["controllers"][name]["observer"]
        assert [c["observed_mode_after"] for c in om["crossings"]] == [-1, 1], name
        assert om["confident_wrong_samples"] == 0, name
    # metrics.json: the metric keys without units (none of the old ones), the units beside
    from pkmcross.simulation.metrics import RENAMED_METRICS
    text = (tmp_path / "metrics.json").read_text()
    assert [k for k in RENAMED_METRICS if f'"{k}"' in text] == []
    assert "_nm\"" not in text and "_rad\"" not in text
    for name in ("singular", "classic", "pd"):
        u = m["controllers"][name]["units"]
        assert u["peak_abs_effort"] == ["N·m", "N·m"] and u["peak_error"] == ["rad", "rad"]
        assert u["max_effort_step_near_crossing"] == "N·m"
        assert u["observer"]["crossings"]["decision_delay"] == "s"
        assert "decision_delay" in m["controllers"][name]["observer"]["crossings"][0]
    assert m["units"]["effort"] == "N·m"
    assert m["units"]["metrics"] == m["controllers"]["singular"]["units"]


def test_reproduce_cli_bad_input(tmp_path, capsys):
    """Refused before any work (the GIF: test_reproduce_cli_writes_everything)."""
    from pkmcross.cli import main
    assert main(["reproduce", "--out", str(tmp_path / "x"), "--rate", "-5"]) == 2
    assert "--rate must lie in [10, 100000] Hz" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(tmp_path / "y"), "--torque-limit", "0"]) == 2
    assert not (tmp_path / "y").exists()


def test_encoder_only_estimator_crosses_both():
    """The DGM estimator (encoders only) on the nominal plant crosses both singularities."""
    _, _, res = run_case(ExperimentConfig(estimator="dgm"), ("singular",))
    m = res["singular"].metrics
    print(f"\ndgm estimator: {m['status']}, peak err {m['peak_error']}, final {m['final_position_error']:.2e}")
    assert m["all_crossings_succeeded"] and m["final_mode"] == 1
