"""The 3-RPR through every command: ``reproduce --case 3rpr``, ``workspace --mechanism 3rpr``,
``trajectory --preset rpr-crossing`` / ``--mechanism 3rpr``, and the refusals that go with them.

One full ``reproduce --case 3rpr --no-gif`` run (all three controllers, 1 kHz, about a second
of simulation on the compiled path) is shared by the tests that read its files; one short run
(``--rate 10``, the singular controller only) writes the GIF and trials.json. Every test that
simulates asks for the ``kernels`` fixture (compiled kernels ready, see conftest).
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from pkmcross.cli import main
from pkmcross.model import ThreeRPR

ROBOT = ThreeRPR.ipc()
CONTROLLERS = ("singular", "classic", "pd", "lqr")


def cli(capsys, *args):
    """Run ``pkmcross args`` in-process: (status, stdout, stderr)."""
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def read_csv(path: Path):
    """(header, rows) of a CSV written by pkmcross."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    return header, np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def png(path: Path) -> tuple:
    with Image.open(path) as im:
        assert im.format == "PNG", path
        im.load()
        return im.size


@pytest.fixture(scope="module")
def rpr_run(tmp_path_factory, kernels):
    """``pkmcross reproduce --case 3rpr --no-gif``: (status, stdout, directory)."""
    d = tmp_path_factory.mktemp("rpr") / "run"
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["reproduce", "--case", "3rpr", "--no-gif", "--no-observer", "--out", str(d)])
    return rc, out.getvalue(), d


# --- reproduce --case 3rpr -------------------------------------------------------------------

def test_reproduce_3rpr_writes_every_file_parsable(rpr_run, kernels):
    rc, out, d = rpr_run
    assert rc == 0, out
    expected = {"manifest.json", "metrics.json", "comparison.md", "fig4_path.png",
                *(f"fig5_{c}.png" for c in CONTROLLERS),
                *(f"timeseries_{c}.csv" for c in CONTROLLERS)}
    assert {p.name for p in d.iterdir()} == expected
    man = json.loads((d / "manifest.json").read_text())
    assert man["complete"] is True and set(man["files"]) == expected - {"manifest.json"}
    assert man["requested"]["case"] == "3rpr"
    assert man["requested"]["eps_p"] is None and man["requested"]["true_distal_mass"] is None
    m = json.loads((d / "metrics.json").read_text())
    assert m["case"] == "rpr-crossing" and m["complete"] is True and m["pending"] == []
    assert list(m["controllers"]) == list(CONTROLLERS)
    assert m["config"]["eps"] == 0.05 and m["config"]["eps_s"] == 0.05
    assert m["units"]["joints"] == {"names": ["rho1", "rho2", "rho3"], "units": ["m", "m", "m"]}
    assert m["units"]["effort"] == "N"
    # the metric keys carry no unit (the old ones said N·m and rad for N and m), the units
    # are beside them: N and m per leg
    from pkmcross.simulation.metrics import RENAMED_METRICS
    text = (d / "metrics.json").read_text()
    assert [k for k in RENAMED_METRICS if f'"{k}"' in text] == []
    assert "_nm\"" not in text and "_rad\"" not in text
    assert m["units"]["metrics"]["peak_abs_effort"] == ["N", "N", "N"]
    for c in CONTROLLERS:
        u = m["controllers"][c]["units"]
        assert u["peak_abs_effort"] == u["peak_abs_applied_effort"] == ["N", "N", "N"]
        assert u["peak_error"] == u["rms_error"] == ["m", "m", "m"]
        assert u["max_effort_step_near_crossing"] == "N" and u["final_position_error"] == "m"
        assert u["final_error_per_coordinate"] == {"x": "m", "y": "m", "phi": "rad"}
    for c in CONTROLLERS:
        fe = m["controllers"][c]["final_error_per_coordinate"]
        assert set(fe) == {"x", "y", "phi"} and all(v >= 0 for v in fe.values())
        header, rows = read_csv(d / f"timeseries_{c}.csv")
        for col in ("t", "tau_cmd_rho1", "tau_cmd_rho2", "tau_cmd_rho3", "error_rho3",
                    "x_phi", "x_des_phi", "sigma", "assembly_mode"):
            assert col in header, (c, col)
        assert rows.shape == (1601, len(header))
    # the 3-RPR's figures: Fig. 4 with its φ(t) panel, Fig. 5 with the legends beside the axes
    assert png(d / "fig4_path.png") == (1560, 912)
    for c in CONTROLLERS:
        assert png(d / f"fig5_{c}.png") == (1500, 1080)


def test_reproduce_3rpr_singular_crosses_and_classic_spikes(rpr_run, kernels):
    rc, out, d = rpr_run
    m = json.loads((d / "metrics.json").read_text())["controllers"]
    s = m["singular"]
    assert s["all_crossings_succeeded"] is True
    assert len(s["crossings"]) == 2 and all(c["success"] for c in s["crossings"])
    assert [c["mode_after"] for c in s["crossings"]] == [1, -1]
    peak_s = max(s["peak_abs_effort"])
    peak_c = max(m["classic"]["peak_abs_effort"])
    assert len(s["peak_abs_effort"]) == 3
    assert peak_c >= 10 * peak_s, (peak_c, peak_s)
    assert rc == 0            # the singular controller crossed both singularities


def test_reproduce_3rpr_comparison_and_summary_in_the_legs_units(rpr_run, kernels):
    rc, out, d = rpr_run
    md = (d / "comparison.md").read_text()
    head = md.split("\n\n")[1]
    assert "ε = ε_s = 0.05" in head and "`rpr-crossing`" in head
    assert "force limit none" in head and "platform mass × 1" in head
    table = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert "peak abs force [N]" in table[0] and "peak error [mm]" in table[0]
    assert "final orientation error [mrad]" in table[0] and "N·m" not in table[0]
    assert len(table) == 2 + len(CONTROLLERS) and all(ln.count("|") == table[0].count("|") for ln in table)
    m = json.loads((d / "metrics.json").read_text())["controllers"]["singular"]
    row = next(ln for ln in table if ln.startswith("| singular |")).split("|")
    peak_mm = [float(v) for v in row[6].split(",")]
    np.testing.assert_allclose(peak_mm, np.array(m["peak_error"]) * 1e3, rtol=2e-3)
    assert out.startswith("pkmcross reproduce — rpr-crossing, 1000 Hz")
    assert "peak|f|" in out and " N  step@crossing" in out and "°" not in out


def test_reproduce_3rpr_gif_trials_and_exit_status(tmp_path, capsys, kernels):
    d = tmp_path / "run"
    rc, out, err = cli(capsys, "reproduce", "--case", "3rpr", "--controller", "singular",
                       "--rate", "10", "--trials", "1", "--no-observer", "--out", d)
    m = json.loads((d / "metrics.json").read_text())
    ok = m["controllers"]["singular"]["all_crossings_succeeded"] and \
        m["trials"]["successes"] == m["trials"]["n"]
    assert rc == (0 if ok else 1), (rc, err)
    assert rc == 1            # at 10 Hz the loop cannot follow the crossing: reported
    assert m["complete"] is True and list(m["controllers"]) == ["singular"]
    tr = json.loads((d / "trials.json").read_text())
    assert tr["n"] == 1 and tr["controller"] == "singular"
    assert "m, Izz" in tr["distributions"]["parameter_errors"]
    assert len(tr["spread"]["peak_abs_effort"]) == 3
    with Image.open(d / "crossing.gif") as im:
        assert im.format == "GIF" and im.size == (480, 480) and im.n_frames >= 2
    assert "## Repeated trials (singular)" in (d / "comparison.md").read_text()


def test_crossing_animation_holds_the_whole_3rpr(tmp_path, monkeypatch):
    """Every leg and the platform triangle stay inside the frame over the whole run."""
    from types import SimpleNamespace

    from pkmcross.model.workspace import workspace_map
    from pkmcross.reference import rpr_crossing
    from pkmcross.viz import plotting
    ref = rpr_crossing(ROBOT)
    t = np.linspace(ref.t_start, ref.t_end, 161)
    tab = ref.tabulate(t)
    n, one = t.size, np.ones(t.size)
    res = SimpleNamespace(n_valid=n, t=t, qa=tab.qa, x=tab.x, x_des=tab.x, qd=None,
                          config={"kind": "type2", "joint_units": ["m"] * 3,
                                  "coordinate_names": ["x", "y", "phi"]},
                          assembly_mode=tab.planned_mode, sigma=one, sigma_s=one,
                          error=np.zeros((n, 3)))
    wmap = workspace_map(ROBOT, n=40, points={}, phi=float(ref.crossings[0].point[2]))
    figs = []
    monkeypatch.setattr(plotting.plt, "close", lambda fig=None: figs.append(fig))
    plotting.crossing_animation(res, ROBOT, wmap, tmp_path / "c.gif", t_window=(0.39, 0.41))
    ax = figs[0].axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x1 - x0 == pytest.approx(y1 - y0, rel=1e-9, abs=0)
    P = np.concatenate([ROBOT.platform_points(res.x).reshape(-1, 2), ROBOT.base_points]) * 1e3
    assert P[:, 0].min() >= x0 + 5 and P[:, 0].max() <= x1 - 5
    assert P[:, 1].min() >= y0 + 5 and P[:, 1].max() <= y1 - 5
    assert f"φ = {wmap.phi:.3f} rad" in ax.get_title()


# --- workspace --mechanism 3rpr --------------------------------------------------------------

@pytest.mark.parametrize("phi", [0.3, -0.5])
def test_workspace_3rpr_slice(tmp_path, capsys, phi):
    d = tmp_path / "ws"
    rc, out, err = cli(capsys, "workspace", "--mechanism", "3rpr", "--phi", phi, "--grid", 80,
                       "--out", d)
    assert rc == 0, err
    assert {p.name for p in d.iterdir()} == {"workspace.png", "workspace.json", "manifest.json"}
    png(d / "workspace.png")
    w = json.loads((d / "workspace.json").read_text())
    assert w["mechanism"] == "ThreeRPR" and w["slice"]["phi_rad"] == phi and w["grid"] == 80
    np.testing.assert_allclose(w["base_joints_m"], ROBOT.base_points)
    assert w["aspect_area_m2"]["+1"] > 0 and w["aspect_area_m2"]["-1"] > 0
    assert w["reachable_area_m2"] == pytest.approx(sum(w["aspect_area_m2"].values()))
    # type 2 curves of this slice: det A = 0 at (x, y, phi), every leg in its stroke
    assert len(w["type2_curves"]) >= 1
    for c in w["type2_curves"]:
        x = np.column_stack([np.asarray(c), np.full(len(c), phi)])
        s = ROBOT.singularity_indicator(x, (1, 1, 1))
        ok = np.isfinite(s)
        assert ok.mean() > 0.9 and np.max(np.abs(s[ok])) < 1e-6
    # stroke-limit arcs: one leg at rho_min or rho_max, the others within their stroke
    labels = w["type1_labels"]
    assert len(w["type1_curves"]) == len(labels) >= 2
    assert {lab["limit"] for lab in labels} == {"rho_min", "rho_max"}
    for c, lab in zip(w["type1_curves"], labels):
        rho = ROBOT.leg_lengths(np.column_stack([np.asarray(c), np.full(len(c), phi)]))
        np.testing.assert_allclose(rho[:, lab["leg"] - 1], lab["rho_m"], atol=1e-9)
        assert rho.min() >= ROBOT.rho_min - 1e-9 and rho.max() <= ROBOT.rho_max + 1e-9
    assert f"slice at phi = {phi:g} rad" in out


# --- trajectory --preset rpr-crossing / --mechanism 3rpr -------------------------------------

COLUMNS = (["t"] + [f"{k}_{c}" for k in ("x", "x_dot", "x_ddot") for c in ("x", "y", "phi")]
           + [f"{k}_{j}" for k in ("qa", "qa_dot", "qa_ddot") for j in ("rho1", "rho2", "rho3")]
           + ["assembly_mode"])


def test_trajectory_rpr_preset(tmp_path, capsys):
    d = tmp_path / "tr"
    rc, out, err = cli(capsys, "trajectory", "--preset", "rpr-crossing", "--samples", 41,
                       "--out", d)
    assert rc == 0, err
    assert {p.name for p in d.iterdir()} == {"trajectory.png", "trajectory_time.png",
                                            "trajectory.csv", "trajectory.json", "manifest.json"}
    assert png(d / "trajectory.png") == (1560, 910)
    assert png(d / "trajectory_time.png") == (1980, 960)       # three columns: x y | φ | ρ
    header, rows = read_csv(d / "trajectory.csv")
    assert header == COLUMNS and rows.shape == (41, len(COLUMNS))
    col = {name: rows[:, k] for k, name in enumerate(header)}
    x = np.column_stack([col["x_x"], col["x_y"], col["x_phi"]])
    rho = np.column_stack([col["qa_rho1"], col["qa_rho2"], col["qa_rho3"]])
    np.testing.assert_allclose(rho, ROBOT.leg_lengths(x), atol=1e-9)     # qa = IGM(x)
    data = json.loads((d / "trajectory.json").read_text())
    assert data["name"] == "rpr-crossing" and data["mechanism"] == "ThreeRPR"
    assert data["coordinates"] == {"names": ["x", "y", "phi"], "units": ["m", "m", "rad"]}
    cr = data["crossings"]
    assert [round(c["t_s"], 6) for c in cr] == [0.4, 1.2]
    assert [(c["assembly_mode_before"], c["assembly_mode_after"]) for c in cr] == [(-1, 1), (1, -1)]
    assert out.count("crossing at t =") == 2 and "(m, m, rad)" in out


PRESET_SEGMENT = ["--start", "0.102177", "0.107782", "0.815207",
                  "--end", "0.0600182", "0.136822", "-0.215324",
                  "--cross", "0.0810976", "0.122302", "0.299941",
                  "--velocity", "-0.105397", "0.0726", "-2.57633",
                  "--acceleration", "-0.954622", "0.638021", "-12.1556",
                  "--times", "0", "0.3", "0.4", "0.5", "0.8"]


def test_trajectory_3rpr_user_defined(tmp_path, capsys):
    d = tmp_path / "tr"
    rc, out, err = cli(capsys, "trajectory", "--mechanism", "3rpr", *PRESET_SEGMENT,
                       "--samples", 21, "--out", d)
    assert rc == 0, err
    data = json.loads((d / "trajectory.json").read_text())
    assert data["mechanism"] == "ThreeRPR" and len(data["crossings"]) == 1
    c = data["crossings"][0]
    assert c["t_s"] == pytest.approx(0.4, abs=1e-6) and c["criterion_residual"] < 1e-3
    np.testing.assert_allclose(data["segments"][0]["x_start"], [0.102177, 0.107782, 0.815207])
    header, rows = read_csv(d / "trajectory.csv")
    assert header == COLUMNS and rows.shape == (21, len(COLUMNS))


# --- refusals: exit 2, one line naming the flag, nothing written -----------------------------

def _custom(**change):
    """The preset's first segment as flags, with some flags' values replaced."""
    args, out, flag = list(PRESET_SEGMENT), [], None
    for a in args:
        if a.startswith("--"):
            flag = a
            out.append(a)
            if flag[2:] in change:
                out += [str(v) for v in change[flag[2:]]]
        elif flag[2:] not in change:
            out.append(a)
    return out


REFUSED = [
    ("reproduce", ["--case", "3rpr", "--eps-p", "0.05"],
     ["--eps-p is a five-bar option", "leave it out with --case 3rpr"]),
    ("reproduce", ["--case", "3rpr", "--eps-p", "0"], ["--eps-p is a five-bar option"]),
    ("reproduce", ["--case", "3rpr", "--study"], ["--study is a five-bar option"]),
    ("reproduce", ["--case", "3rpr", "--true-distal-mass", "0.02"],
     ["--true-distal-mass is a five-bar option"]),
    ("reproduce", ["--case", "3rpr", "--true-distal-mass", "0"],
     ["--true-distal-mass is a five-bar option"]),
    ("reproduce", ["--case", "3rpr", "--snap"], ["--snap is a five-bar option"]),
    ("reproduce", ["--case", "3rpr", "--controller", "singular-eq24"],
     ["--controller singular-eq24 is not run with --case 3rpr", "singular, classic, pd"]),
    ("reproduce", ["--case", "3rpr", "--torque-limit", "0"],
     ["--torque-limit must be > 0 N (", "got 0"]),
    ("reproduce", ["--case", "3rpr", "--rate", "5"], ["--rate must lie in [10, 100000] Hz"]),
    ("reproduce", ["--case", "3RPR"], ["--case: invalid choice: '3RPR'"]),
    ("trajectory", ["--mechanism", "3rpr", *_custom(start=[0.1, 0.1])],
     ["--start takes three values X Y PHI (m, m, rad) for the 3-RPR", "got 2: 0.1 0.1"]),
    ("trajectory", ["--mechanism", "3rpr", *_custom(velocity=[0.1, 0.1])],
     ["--velocity takes three values VX VY WPHI (m/s, m/s, rad/s)", "got 2"]),
    ("trajectory", ["--mechanism", "3rpr", *_custom(acceleration=[1, 2, 3, 4])],
     ["--acceleration takes three values AX AY APHI (m/s², m/s², rad/s²)", "got 4"]),
    ("trajectory", ["--start", "0", "0.15", "0.3", "--end", "0", "0.02", "--cross", "-0.048",
                    "0.067", "--velocity", "0", "-0.374", "--acceleration", "2", "0.7",
                    "--times", "0", "0.25", "0.35", "0.45", "0.7"],
     ["--start takes two values X Y (m) for the five-bar, got 3: 0 0.15 0.3"]),
    ("trajectory", ["--mechanism", "3rpr", *_custom(cross=[0.08, "nan", 0.3])],
     ["--cross must be three finite numbers (m, m, rad), got 0.08 nan 0.3"]),
    ("trajectory", ["--mechanism", "3rpr", *_custom(velocity=[0, 0, 0])],
     ["cannot be planned", "--velocity", "is zero"]),
    ("trajectory", ["--mechanism", "3rpr", *_custom(times=[0, 0.3, 0.2, 0.5, 0.8])],
     ["--times must be increasing"]),
    ("trajectory", ["--preset", "rpr-crossing", "--mechanism", "five-bar"],
     ["--mechanism five-bar does not match --preset rpr-crossing", "planned on the 3rpr"]),
    ("trajectory", ["--preset", "paper-table2", "--mechanism", "3rpr"],
     ["--mechanism 3rpr does not match --preset paper-table2"]),
    ("trajectory", ["--preset", "rpr-crossing", "--snap"], ["--snap", "rpr-crossing"]),
    ("trajectory", ["--mechanism", "3rpr", "--design"], ["--design", "rpr-crossing"]),
    ("trajectory", ["--preset", "rpr-crossing", "--start", "0", "0", "0"],
     ["either --preset or a user-defined crossing"]),
    ("workspace", ["--mechanism", "3rpr", "--phi", "17"],
     ["--phi must lie in [-3.14159, 3.14159] rad", "radians, not degrees", "got 17"]),
    ("workspace", ["--mechanism", "3rpr", "--phi", "-4"], ["--phi must lie in", "got -4"]),
    ("workspace", ["--mechanism", "3rpr", "--phi", "nan"], ["--phi must be a finite number"]),
    ("workspace", ["--mechanism", "3rpr", "--phi", "inf"], ["--phi must be a finite number"]),
    ("workspace", ["--mechanism", "3rpr", "--phi", "x"], ["--phi: invalid float value: 'x'"]),
    ("workspace", ["--phi", "0.3"], ["--phi is the platform orientation of a 3-RPR slice",
                                     "--mechanism 3rpr"]),
    ("workspace", ["--mechanism", "3rpr", "--grid", "5"],
     ["--grid must be an integer in [10, 2000]"]),
    ("workspace", ["--mechanism", "5bar"], ["--mechanism: invalid choice: '5bar'"]),
]


@pytest.mark.parametrize("command, flags, expected", REFUSED,
                         ids=[f"{c}: {' '.join(f)[:60]}" for c, f, _ in REFUSED])
def test_refused_with_one_line_naming_the_flag(tmp_path, capsys, command, flags, expected):
    rc, out, err = cli(capsys, command, *flags, "--out", tmp_path / "deep" / "out")
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"pkmcross {command}: error: "), err
    for frag in expected:
        assert frag in lines[0], (frag, err)
    assert out == "" and "Traceback" not in err
    assert not (tmp_path / "deep").exists()
