"""The crossing controller (pkmcross.control.crossing, docs/crossing.md): the boundary's
outward normal against the closed-form gap of the five-bar and the DGM of the others, the
margin against a brute force over the offset box, the offset measured at a crossing
against the drawn offset, the crossing a calibration offset makes the singular CTC miss,
the known-offset correction, the C twin against the numpy oracle, and the refusals."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest

import pkmcross.experiments.campaigns.trial as T
from pkmcross.control import SingularityCTC
from pkmcross.control.crossing import (CrossingCTC, boundary_curvature, boundary_excursion,
                                       outward_normal, press_margin, press_window)
from pkmcross.core.errors import InputError
from pkmcross.experiments.campaigns.config import parse_config
from pkmcross.experiments.cases import ExperimentConfig, case_model_and_reference

DEG = np.pi / 180
#: how far the offset measured at the first crossing may be from the drawn one's normal
#: component (rad): S's curvature over the contact and the encoder quantum; measured
#: ≤ 0.2° on the 20 draws of the ±3° cell (the largest where the robot meets S early)
MEASURE_TOL = 0.3 * DEG
#: the C twin against numpy, closed loop, relative to max(1, |τ|) (the C backend's tolerance)
TWIN_TOL = 1e-10


def _five_bar():
    return case_model_and_reference(ExperimentConfig(case="paper-table2"))


def _gap_gradient(m, qa):
    """∇ of the five-bar's elbow gap |B2 − B1| (closed form): the type 2 boundary is the
    gap = l12 + l22 level set, outward where the gap grows."""
    B1 = np.asarray(m.A11) + m.l11 * np.array([np.cos(qa[0]), np.sin(qa[0])])
    B2 = np.asarray(m.A21) + m.l21 * np.array([np.cos(qa[1]), np.sin(qa[1])])
    u = (B2 - B1) / np.linalg.norm(B2 - B1)
    dB1 = m.l11 * np.array([-np.sin(qa[0]), np.cos(qa[0])])
    dB2 = m.l21 * np.array([-np.sin(qa[1]), np.cos(qa[1])])
    return np.array([-u @ dB1, u @ dB2])


def test_the_outward_normal_is_the_gradient_of_the_five_bars_elbow_gap():
    m, ref = _five_bar()
    for c in ref.crossings:
        s = ref.state(c.t_s)
        g = _gap_gradient(m, s.qa)
        assert np.linalg.norm(outward_normal(m, s) - g / np.linalg.norm(g)) < 1e-6


def test_the_boundarys_curvature_puts_the_five_bars_exact_boundary_at_zero_excursion():
    """Points of S from the closed-form gap (gap = l12 + l22, solved along n̂ from the
    tangent line): eq. (C6') puts them within 1e-5 rad of S, where the tangent plane alone
    is off by up to 3e-4 rad at 0.05 rad along S."""
    m, ref = _five_bar()
    s = ref.state(ref.crossings[0].t_s)
    nrm = outward_normal(m, s)
    Q = boundary_curvature(m, s.x, ref.working_mode, nrm, 0.02)
    L = m.l12 + m.l22

    def gap(q):
        B1 = np.asarray(m.A11) + m.l11 * np.array([np.cos(q[0]), np.sin(q[0])])
        B2 = np.asarray(m.A21) + m.l21 * np.array([np.cos(q[1]), np.sin(q[1])])
        return np.linalg.norm(B2 - B1) - L

    tang = np.array([-nrm[1], nrm[0]])
    flat = []
    for z in (-0.05, -0.02, 0.02, 0.05):
        lam = 0.0
        for _ in range(30):                            # Newton on the gap along n̂
            q = s.qa + z * tang + lam * nrm
            lam -= gap(q) / (_gap_gradient(m, q) @ nrm)
        dq = z * tang + lam * nrm
        assert abs(boundary_excursion(dq, nrm, Q)) < 1e-5
        flat.append(abs(nrm @ dq))
    assert max(flat) > 1e-4                            # the correction is not idle


@pytest.mark.parametrize("case", ["rpr-crossing", "rrr-crossing"])
def test_the_outward_normal_points_where_the_branch_cannot_be_assembled(case):
    """Beyond the boundary the DGM finds no pose near the crossing's (it fails, or lands on
    another branch far away); inside it finds one within √δ."""
    m, ref = case_model_and_reference(ExperimentConfig(case=case))
    c = ref.crossings[0]
    s = ref.state(c.t_s)
    n = outward_normal(m, s)
    delta = 1e-3

    def near(q):
        try:
            return np.linalg.norm(m.dgm(q, previous=s.x) - s.x) < 10 * np.sqrt(delta)
        except InputError:
            return False

    assert near(s.qa - delta * n)
    assert not near(s.qa + delta * n)


def test_the_margin_is_the_largest_normal_offset_of_the_box():
    rng = np.random.default_rng(3)
    for n_dof in (2, 3):
        for _ in range(20):
            nrm = rng.normal(size=n_dof)
            nrm /= np.linalg.norm(nrm)
            beta = rng.uniform(0, 0.05, n_dof)
            brute = max(nrm @ (np.array(v) * beta)
                        for v in itertools.product((-1.0, 1.0), repeat=n_dof))
            assert press_margin(nrm, beta) == pytest.approx(brute, rel=1e-12)


def test_the_press_window_builds_up_before_the_touch_and_lets_go_after_it():
    T_ = 0.06
    assert press_window(0.0, T_) == 1.0 and press_window(-0.03, T_) == 1.0
    assert press_window(-0.06, T_) == 0.0 and press_window(0.015, T_) == 0.0
    assert press_window(-0.1, T_) == 0.0 and press_window(0.1, T_) == 0.0
    up = [press_window(dt, T_) for dt in np.linspace(-0.06, -0.03, 31)]
    down = [press_window(dt, T_) for dt in np.linspace(0.0, 0.015, 31)]
    assert np.all(np.diff(up) >= 0) and np.all(np.diff(down) <= 0)
    assert 0 < press_window(-0.045, T_) < 1 and 0 < press_window(0.0075, T_) < 1


CAMPAIGN = """
[campaign]
name = "crossing-test"
case = "paper-table2"
trials_per_cell = 20
seed = 11
[controller]
name = {grid = ["singular", "crossing"]}
[loop]
rate_hz = 1000.0
[sensor]
encoder_bits = 17
noise_std_rad = 2e-5
offset_level_rad = 0.05235987755982988
velocity = "difference"
[plant_error_fraction]
all = 0.2
"""


@pytest.fixture(scope="module")
def offset_case():
    """The ±3° cell of the issue's table: a draw the singular CTC fails to cross with,
    run with both controllers on the same draw (same cell, same generator)."""
    cfg = parse_config(CAMPAIGN)
    ctx = T.TrialContext(cfg)
    return cfg, ctx


def _run(cfg, ctx, trial, name, backend="compiled"):
    """Trial ``trial`` of the singular cell's draws, run by controller ``name``."""
    draw = T.draw_trial(cfg, 0, trial, ctx)           # cell 0: the singular cell's draws
    made = []
    orig = T.make_controller

    def make(nm, m, ref, ecfg):
        ctrl = orig(name, m, ref, dataclasses.replace(ecfg, backend=backend))
        made.append(ctrl)
        return ctrl

    T.make_controller = make
    try:
        row, res = T.simulate_trial(cfg, 0, trial, ctx)
    finally:
        T.make_controller = orig
    return draw, row, res, made[-1]


#: trial 2 of the ±3° cell: n̂·b = 2.71°, the robot kept that far inside the boundary; the
#: singular CTC stays in the first assembly mode
FAILING = 2


def test_a_calibration_offset_the_singular_ctc_cannot_cross_with_is_crossed(offset_case):
    cfg, ctx = offset_case
    draw, row_s, _, _ = _run(cfg, ctx, FAILING, "singular")
    nrm = outward_normal(ctx.model, ctx.reference.state(ctx.reference.crossings[0].t_s))
    assert nrm @ draw.offsets > 2.5 * DEG             # the robot held well inside S
    assert row_s["crossings_ok_count"] == 0
    _, row_c, _, ctrl = _run(cfg, ctx, FAILING, "crossing")
    assert isinstance(ctrl, CrossingCTC)
    assert row_c["crossings_ok_count"] == 2 and row_c["status"] == "ok"
    # the press costs no more than the singular CTC demanded on its failed run
    assert row_c["peak_abs_effort_max"] <= 1.5 * row_s["peak_abs_effort_max"]


@pytest.mark.parametrize("trial", [1, FAILING, 12])    # n̂·b = −3.23°, 2.71°, 2.95°
def test_the_first_crossing_measures_the_offsets_normal_component(offset_case, trial):
    cfg, ctx = offset_case
    draw, row, _, ctrl = _run(cfg, ctx, trial, "crossing", backend="numpy")
    assert row["crossings_ok_count"] == 2
    first = ctrl.measurements[0]
    nrm = np.asarray(first["normal"])
    assert first["gamma"] == pytest.approx(nrm @ draw.offsets, abs=MEASURE_TOL)
    b = ctrl.offset_estimate
    # what was measured is the normal part; the tangential part stays zero (to the second
    # crossing's normal, 1e-6 rad from the first's)
    assert abs(nrm @ (b - draw.offsets)) < MEASURE_TOL
    tang = np.array([-nrm[1], nrm[0]])
    assert abs(tang @ b) < 1e-6


def test_the_c_twin_runs_the_numpy_laws_closed_loop(offset_case):
    cfg, ctx = offset_case
    for trial in (FAILING, 7):
        _, _, a, ca = _run(cfg, ctx, trial, "crossing", backend="numpy")
        _, _, b, cb = _run(cfg, ctx, trial, "crossing", backend="compiled")
        assert cb.backend == "c" and ca.backend == "numpy"
        n = a.n_valid
        assert b.n_valid == n
        scale = np.maximum(1.0, np.abs(a.tau_cmd[:n]))
        assert np.max(np.abs(a.tau_cmd[:n] - b.tau_cmd[:n]) / scale) < TWIN_TOL
        np.testing.assert_allclose(cb.offset_estimate, ca.offset_estimate, rtol=0, atol=1e-10)
        assert np.any(ca.offset_estimate != 0)


def test_known_offsets_are_subtracted_from_the_readings():
    """With the offsets known (and nothing measured), the crossing controller on readings
    q + b gives the singular CTC's torques on readings q."""
    m, ref = _five_bar()
    b = np.array([0.02, -0.03])
    cc = CrossingCTC(m, ref, 900.0, 60.0, offsets=b, estimate_offsets=False, backend="numpy")
    sc = SingularityCTC(m, ref, 900.0, 60.0, backend="numpy")
    rng = np.random.default_rng(0)
    for t in np.linspace(0.0, ref.t_end, 23):
        s = ref.state(t)
        q = s.qa + rng.normal(0, 1e-3, 2)
        qd = s.qa_dot + rng.normal(0, 1e-2, 2)
        np.testing.assert_allclose(cc.step(t, q + b, qd), sc.step(t, q, qd), rtol=1e-9,
                                   atol=1e-9)


def test_with_no_bound_and_nothing_to_measure_it_is_the_singular_ctc():
    m, ref = _five_bar()
    cc = CrossingCTC(m, ref, 900.0, 60.0, estimate_offsets=False, backend="numpy")
    sc = SingularityCTC(m, ref, 900.0, 60.0, backend="numpy")
    for t in np.linspace(0.0, ref.t_end, 17):
        s = ref.state(t)
        np.testing.assert_array_equal(cc.step(t, s.qa + 1e-3, s.qa_dot),
                                      sc.step(t, s.qa + 1e-3, s.qa_dot))


@pytest.mark.parametrize("kw, text", [
    (dict(offset_bound=-0.01), "offset_bound must be >= 0"),
    (dict(offset_bound=[0.01, 0.01, 0.01]), "offset_bound must be a scalar or (2,)"),
    (dict(offsets=[0.0]), "offsets"),
    (dict(press_time=0.0), "press_time"),
    (dict(margin_after=-1.0), "margin_after"),
    (dict(blend_s=-0.1), "blend_s"),
    (dict(allowance=-0.1), "allowance"),
])
def test_bad_settings_are_refused_by_name(kw, text):
    m, ref = _five_bar()
    with pytest.raises(InputError) as e:
        CrossingCTC(m, ref, 900.0, 60.0, backend="numpy", **kw)
    assert text in str(e.value)


def test_the_c_library_refuses_a_damaged_crossing_block():
    from pkmcross.deploy import file as F
    from pkmcross.deploy.backend import CStep
    from pkmcross.deploy.binding import CController
    from pkmcross.deploy.config import controller_data
    m, ref = _five_bar()
    cc = CrossingCTC(m, ref, 900.0, 60.0, offset_bound=0.01, backend="compiled")
    assert isinstance(cc._fast, CStep)
    d = controller_data(cc)
    row = cc._fast._row(*ref.sample(0.0))[None]
    back = F.decode(F.encode(d, 1000.0, 0.0, row))
    np.testing.assert_array_equal(back["crossing"], d.crossing)
    d.crossing = d.crossing.copy()
    d.crossing[5 + 2 + 2 * 2 + 2 + 4] = -1.0          # crossing 0's press time
    with pytest.raises(Exception) as e:
        CController(cc._fast.lib, data=F.encode(d, 1000.0, 0.0, row))
    assert "press time" in str(e.value)


# ------------------------------------------------------------------ the tools

def test_reproduce_with_offsets_compares_the_crossing_controller(tmp_path, capsys):
    """Offsets (0.5°, −2.8°) hold the robot 2.6° inside S: only the crossing controller
    crosses on the nominal plant."""
    import json
    from pkmcross.cli import main
    out = tmp_path / "rep"
    rc = main(["reproduce", "--encoder-offset", "0.5,-2.8", "--no-gif", "--no-observer",
               "--controller", "all", "--out", str(out)])
    assert rc in (0, 1)
    m = json.loads((out / "metrics.json").read_text())
    ctrl = m["controllers"]
    assert set(ctrl) == {"singular", "classic", "pd", "lqr", "crossing"}
    assert ctrl["crossing"]["all_crossings_succeeded"]
    assert not ctrl["singular"]["all_crossings_succeeded"]
    assert m["config"]["offset_bound"] == pytest.approx(2.8 * DEG)
    assert m["config"]["sensor"]["offset"] == pytest.approx([0.5 * DEG, -2.8 * DEG])


@pytest.mark.parametrize("flags, text", [
    (["--encoder-offset", "1,2,3"], "--encoder-offset must be one finite number or 2"),
    (["--encoder-offset", "a"], "--encoder-offset must be one number or 2"),
    (["--offset-bound", "-1"], "--offset-bound must be >= 0"),
    (["--case", "lpjts", "--controller", "crossing"], "--controller crossing is not run with "
                                                      "--case lpjts"),
])
def test_reproduce_refuses_bad_offset_flags_by_name(tmp_path, capsys, flags, text):
    from pkmcross.cli import main
    rc = main(["reproduce", *flags, "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and text in err and "Traceback" not in err
    assert not (tmp_path / "r").exists()


def test_export_writes_the_crossing_law_the_c_library_opens(tmp_path, capsys):
    from pkmcross.cli import main
    from pkmcross.deploy import file as F
    out = tmp_path / "exp"
    assert main(["export", "--preset", "paper-table2", "--controller", "crossing",
                 "--offset-bound", "3", "--out", str(out)]) == 0
    d = F.decode((out / "controller.pkm").read_bytes())
    assert d["law"] == 4
    m, ref = _five_bar()
    nrm = outward_normal(m, ref.state(ref.crossings[0].t_s))
    n = 2
    first = d["crossing"][5 + n + 2 * n + 1]        # crossing 0: t_s, q_s, normal, margin
    assert first == pytest.approx(1.25 * 3 * DEG * np.abs(nrm).sum(), rel=1e-9)   # eq. (C4)


def test_observer_study_watches_the_crossing_controller(tmp_path, capsys):
    import json
    from pkmcross.cli import main
    out = tmp_path / "obs"
    assert main(["observer-study", "--controller", "crossing", "--offset-bound", "1",
                 "--families", "paper-nominal", "--trials", "1", "--workers", "1",
                 "--no-stop", "--out", str(out)]) == 0
    cfg = json.loads((out / "observer_study.json").read_text())["config"]
    assert cfg["controller"].startswith("crossing") and cfg["offset_bound"] == pytest.approx(DEG)


def test_the_offset_bound_key_leaves_earlier_campaign_hashes_alone():
    base = parse_config(CAMPAIGN)
    same = parse_config(CAMPAIGN.replace("[controller]", '[controller]\noffset_bound_rad = "none"'))
    other = parse_config(CAMPAIGN.replace("[controller]", "[controller]\noffset_bound_rad = 0.01"))
    assert base.config_hash == same.config_hash != other.config_hash
    assert "controller.offset_bound_rad" not in base.hashed_dict()["factors"]


@pytest.mark.parametrize("case, est, bound, stride", [("paper-table2", "desired", 3 * DEG, 2),
                                                      ("paper-table2", "dgm", 3 * DEG, 4),
                                                      ("rpr-crossing", "desired", 3e-3, 4),
                                                      ("rrr-crossing", "desired", 3 * DEG, 8)])
def test_every_step_of_the_c_twin_is_the_numpy_one(case, est, bound, stride):
    """Step by step on every ``stride``-th control sample (test-time budget) and at each
    crossing's instant t_s itself (the reference exactly singular there), readings =
    reference + a constant offset + seeded noise: the same torque and, at the end, the same
    b̂."""
    m, ref = case_model_and_reference(ExperimentConfig(case=case))
    rng = np.random.default_rng(5)
    off = rng.uniform(-1, 1, m.n_dof) * bound
    a = CrossingCTC(m, ref, 900.0, 60.0, offset_bound=bound, estimator=est, backend="numpy")
    b = CrossingCTC(m, ref, 900.0, 60.0, offset_bound=bound, estimator=est, backend="c")
    # next to the singularity the law's M carries a κ-sized rounding error, which the press's
    # larger u brings out: tests/test_deploy.py's tolerance, max(1e-10, 100 u κ) relative
    t = np.unique(np.concatenate([np.arange(0.0, ref.t_end, stride * 1e-3),
                                  [c.t_s for c in ref.crossings]]))
    pressed = 0
    for tk in t:
        s, qdd = ref.sample(tk)
        qa = s.qa + off + rng.normal(0, 1e-5, m.n_dof)
        qd = s.qa_dot + rng.normal(0, 1e-4, m.n_dof)
        ta, d = a.step_diag(tk, qa, qd, desired=(s, qdd))
        tb = b.step(tk, qa, qd, desired=(s, qdd))
        kappa = 1.0 / max(min(d.inv_kappa_A, d.inv_kappa_Jd), 1e-300)
        tol = max(TWIN_TOL, 100.0 * np.finfo(float).eps * kappa)
        assert np.linalg.norm(ta - tb) <= tol * max(np.linalg.norm(ta), 1.0), (tk, ta, tb, tol)
        pressed += a._window is not None
    np.testing.assert_allclose(b.offset_estimate, a.offset_estimate, rtol=0, atol=1e-10)
    assert pressed > 10 and len(a.measurements) == len(ref.crossings)


def test_extreme_readings_give_a_finite_torque_or_a_refusal():
    """Readings from 1e-300 to 1e300 through the first press window: a finite torque, or
    the previous one held (numpy's own overflow warnings on such readings are not the
    point: the suite makes them errors)."""
    import warnings
    m, ref = _five_bar()
    rng = np.random.default_rng(13)
    for backend in ("numpy", "c"):
        ctrl = CrossingCTC(m, ref, 900.0, 60.0, offset_bound=3 * DEG, backend=backend,
                           on_bad_input="hold")
        for tk in np.linspace(0.25, 0.45, 41):         # through the first press window
            scale = 10.0 ** rng.uniform(-300, 300)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                tau = ctrl.step(tk, rng.normal(0, 1, 2) * scale, rng.normal(0, 1, 2) * scale)
            assert np.all(np.isfinite(tau)), (backend, tk, scale, tau)
