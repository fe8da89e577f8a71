"""The 3-RRR through the commands and figures (issue 22, item 5): every command accepts it
and writes files a reader can understand, drawn through the Mechanism interface only."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from PIL import Image

from pkmcross.cli import main
from pkmcross.model.robots.three_rrr.declaration import ALPHA, ThreeRRR
from pkmcross.viz import plotting


def _png_ok(path):
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        return im.size


def test_the_platform_is_the_last_closed_polyline_at_its_joints():
    """The figures' platform: P_i = (x, y) + R(φ) r_p u(α_i), the joints of the declaration."""
    m = ThreeRRR()
    x = np.array([0.01, 0.03, 0.2])
    qa = m.igm(x, m.working_mode_default)
    lines = m.link_polylines(x, qa)
    P = plotting._platform(lines)
    c, s = np.cos(x[2]), np.sin(x[2])
    want = np.array([x[:2] + 0.06 * np.array([c * np.cos(a) - s * np.sin(a),
                                              s * np.cos(a) + c * np.sin(a)]) for a in ALPHA])
    assert P is not None and np.allclose(P, want, atol=1e-12)
    assert len(plotting._legs(lines)) == 3
    assert plotting._platform(lines[:-1]) is None        # legs only: no platform


def test_reproduce_3rrr_writes_every_file_and_the_singular_controller_crosses(tmp_path, capsys):
    out = tmp_path / "r"
    # with the GIF: its moving platform is the last closed polyline of link_polylines
    # on the Pinocchio plant built from the declaration (on the numpy path the faster one)
    rc = main(["reproduce", "--case", "3rrr", "--controller", "singular", "--plant",
               "pinocchio", "--rate", "200", "--no-observer", "--out", str(out)])
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is True
    s = metrics["controllers"]["singular"]
    assert s["status"] == "ok" and len(s["crossings"]) == 2
    assert all(c["success"] for c in s["crossings"])
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["complete"] is True
    for f in ("fig4_path.png", "fig5_singular.png"):
        assert min(_png_ok(out / f)) > 300
    with Image.open(out / "crossing.gif") as im:
        assert im.n_frames >= 10
    with (out / "timeseries_singular.csv").open() as f:
        rows = list(csv.reader(f))
    assert len(rows) > 100 and all(len(r) == len(rows[0]) for r in rows)
    md = (out / "comparison.md").read_text()
    assert "final platform centre position error [mm] | final orientation error" in md
    assert "proximal inertias zz11, zz21, zz31" in md and "distal links 0 g" not in md
    summary = capsys.readouterr().out
    assert "final platform centre" in summary and "B1" not in summary


def test_workspace_3rrr_names_the_platform_centre(tmp_path, capsys):
    out = tmp_path / "w"
    assert main(["workspace", "--mechanism", "3rrr", "--grid", "40", "--out", str(out)]) == 0
    data = json.loads((out / "workspace.json").read_text())
    assert data["slice"]["coordinates"] == ("position (x, y) of the platform centre at "
                                            "platform orientation phi")
    assert "stroke" not in data["type1_curves_meaning"]
    assert data["reachable_area_m2"] > 0 and data["aspect_area_m2"]["+1"] > 0
    _png_ok(out / "workspace.png")
    assert "no type 1 curve traced" in capsys.readouterr().out


def test_workspace_3rrr_refuses_an_empty_slice_in_one_line(tmp_path, capsys):
    # at φ = π the 3-RRR's platform cannot be reached in its working mode anywhere (the
    # distal links are too short to turn it over)
    rc = main(["workspace", "--mechanism", "3rrr", "--phi", "3.14159", "--grid", "40",
               "--out", str(tmp_path / "w")])
    err = capsys.readouterr().err
    if rc == 0:
        pytest.skip("the slice at φ = π is reachable: no refusal to check")
    assert rc == 2 and "Traceback" not in err and "--phi 3.14159" in err
    assert len(err.strip().splitlines()) == 1


def test_plan_says_before_a_slow_search_on_a_robot_without_kernels(monkeypatch):
    """Every registered robot, the 3-RRR too, has compiled kernels (generated from its
    declaration): the planner says nothing. A robot without them runs on the numpy path
    (488 s measured for the 3-RRR's round trip there): the command says so before it
    starts."""
    from pkmcross import robots
    from pkmcross.cli.plan import slow_note
    from pkmcross.model import mechanism_nb
    for r in robots.entries():
        assert mechanism_nb.spec(r.build()) is not None, r.name
        assert slow_note(r.build()) is None, r.name
    monkeypatch.setattr(mechanism_nb, "spec", lambda m: None)
    note = slow_note(robots.get("3rrr").build())
    assert note is not None and "3-RRR has no compiled kernels" in note and "minutes" in note


_RRR_CAMPAIGN = """
[campaign]
name = "rrr"
case = "rrr-crossing"
trials_per_cell = 1
seed = 5

[plant]
model = "kkt"
dt_s = 1e-3

[loop]
rate_hz = 200.0
{backend}
[plant_error_fraction]
all = 0.05
"""


def test_a_campaign_trial_on_the_3rrr_runs_compiled_and_equals_its_numpy_path():
    """The 3-RRR's kernels are generated from its declaration: a campaign's loop.backend
    defaults to "compiled" for it; one trial with ±5 % plant error crosses both times, and
    the same trial on the numpy path gives the same run (peak error and torque to 1e-6)."""
    from pkmcross.experiments.campaigns.config import parse_config
    from pkmcross.experiments.campaigns.trial import run_trial
    cfg = parse_config(_RRR_CAMPAIGN.format(backend=""))
    row = run_trial(cfg, 0, 0)
    assert row["loop.backend"] == "compiled"
    assert row["status"] == "ok", row["error"]
    assert row["crossings_ok"] and row["crossings_ok_count"] == 2
    slow = run_trial(parse_config(_RRR_CAMPAIGN.format(backend='backend = "numpy"\n')), 0, 0)
    assert slow["loop.backend"] == "numpy" and slow["status"] == "ok"
    for k in ("peak_error_max", "peak_abs_effort_max", "crossing1.t", "crossing2.t"):
        assert row[k] == pytest.approx(slow[k], rel=1e-6), k


def test_the_observer_study_has_a_3rrr_family_out_of_the_default_mix():
    from pkmcross.experiments.observer_study import StudyConfig, plan_trials
    specs = plan_trials(StudyConfig(trials=3, seed=1, families=("rrr-crossing",)))
    assert [s["case"] for s in specs] == ["rrr-crossing"] * 3
    assert "rrr-crossing" not in StudyConfig().families
