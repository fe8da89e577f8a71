"""Identification (issue 24): the regressor against the hand-written models, the base
parameters against the grouping of eq. (57), the filter against analytic derivatives, the
whole chain through the CLI (excite → closed loop on the Pinocchio plant → identify)
against the plant's truth, and every refusal of a bad recording."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pkmcross import robots
from pkmcross.cli import main
from pkmcross.identification import (
    IdentificationError,
    Recording,
    RecordingError,
    Regressor,
    base_parameters,
    filtered,
    identify,
    parse_recording,
    random_states,
)
from pkmcross.identification.estimate import weighted_least_squares
from pkmcross.identification.recording import recording_text
from pkmcross.model.idm import torque_classical
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.three_rpr.model import ThreeRPR

#: τ = W χ + τ₀ against the hand-written eq. (12): rounding only (measured ≤ 1e-15)
RTOL_REGRESSOR = 1e-12
#: a 3 s excitation on the Pinocchio plant (``excite --simulate``, seed 4, a short design:
#: 20 draws, 60 polish evaluations, condition number 2.07), 17-bit encoders: measured errors
#: ≤ 0.10 % (inertial: m3 −0.097 %), 0.002 % (friction: fs11), foff21 (0 in the plant)
#: 1.4e-5 N·m; the targets of the 20 s validation are 2 % and 5 %
TOL_INERTIAL, TOL_FRICTION = 0.02, 0.01


# ---------------------------------------------------------------- the regressor
@pytest.mark.parametrize("robot, names", [
    (FiveBar.ls2n(m12=0.03, m22=0.045, c12=0.04, c22=0.05, I12=2.5e-5, I22=3.5e-5,
                  fv=(0.011, 0.017)),
     ["zz11", "zz21", "m3", "fs11", "fs21", "foff11", "foff21", "fv11", "fv21", "m12", "m22",
      "I12", "I22"]),
    (ThreeRPR.ipc(c=(0.05, 0.02), Izz=4e-3, I_leg=(1e-3, 2e-3, 3e-3), m_slider=(0.1, 0.2, 0.3)),
     None),
], ids=["five_bar", "three_rpr"])
def test_regressor_reproduces_the_hand_written_inverse_dynamics(robot, names):
    """τ = W(q, q̇, q̈) χ + τ₀ from the declaration equals eq. (12) of the hand-written model
    (its own kinematics and dynamics) on random states."""
    reg = Regressor(robot, names)
    chi = np.array([reg.values[k] for k in reg.names])
    rng = np.random.default_rng(3)
    for s, kin, qdd, xdd, qddd in random_states(reg, 12, rng):
        W, t0 = reg.rows(s, kin, qdd, xdd, qddd)
        tau = torque_classical(robot.kinematics(s), robot.dynamics(s), qdd, xdd, qddd)
        assert np.abs(W @ chi + t0 - tau).max() <= RTOL_REGRESSOR * np.abs(tau).max()


def test_a_length_is_refused_as_non_linear_and_the_base_set_regroups_as_eq57():
    """c12 enters τ quadratically: refused, named. On random states m12 regroups into zz11
    with β = l11² (eq. 57's grouping zz11R = zz11 + m12 l11²), and the declared base set is
    independent."""
    fb = FiveBar.ls2n(l11=0.1)
    rng = np.random.default_rng(0)
    reg = Regressor(fb, ["zz11", "zz21", "m3", "m12", "I12", "fs11"])
    states = random_states(reg, 30, rng)
    base, regrouped = base_parameters(reg, states)
    assert "m12" not in base and set(regrouped["m12"]) == {"zz11"}
    assert regrouped["m12"]["zz11"] == pytest.approx(0.1**2, rel=1e-9)
    assert base_parameters(Regressor(fb), states)[0] == list(Regressor(fb).names)
    with pytest.raises(IdentificationError, match="'m12' is not a base parameter"):
        identify(_still_recording(), fb, ["zz11", "m12"])
    with pytest.raises(Exception, match="not linear in parameter 'c12'"):
        Regressor(fb, ["zz11", "c12"]).check_linear(states[:2], rng)


def test_filtered_derivatives_follow_the_analytic_ones():
    """Zero-phase filtering then central differences of a noisy sine recover q̇ and q̈
    (away from the trimmed edges): 0.5 % of the amplitudes with 1e-5 rad noise."""
    t = np.arange(0, 4, 1e-3)
    w = 2 * np.pi * 1.3
    q = 0.3 * np.sin(w * t)[:, None] + np.random.default_rng(1).normal(0, 1e-5, (t.size, 1))
    tt, qf, v, a, tau, idx = filtered(t, q, np.zeros_like(q), 20.0)
    assert np.abs(v[:, 0] - 0.3 * w * np.cos(w * tt)).max() < 5e-3 * 0.3 * w
    assert np.abs(a[:, 0] + 0.3 * w**2 * np.sin(w * tt)).max() < 5e-3 * 0.3 * w**2
    assert tt[0] >= 3 / 20.0 and np.all(np.diff(idx) == int(1000 // 50))


def test_gautier_standard_deviations_match_the_spread_of_the_estimates():
    """Monte Carlo: equations with known noise (σ = 0.01 on joint 1, 0.05 on joint 2); over
    400 draws the spread of χ̂ equals the mean σ of Gautier's formula within 10 % (the
    sampling error of a std from 400 draws is 3.5 %), and χ̂ is unbiased."""
    rng = np.random.default_rng(7)
    W = [rng.normal(size=(150, 3)), rng.normal(size=(150, 3)) * [1, 3, 0.5]]
    chi = np.array([0.5, -1.0, 2.0])
    est, sig = [], []
    for _ in range(400):
        Y = [W[0] @ chi + rng.normal(0, 0.01, 150), W[1] @ chi + rng.normal(0, 0.05, 150)]
        c, s, cnum, _ = weighted_least_squares(W, Y, ("a", "b", "c"))
        est.append(c)
        sig.append(s)
    est, sig = np.array(est), np.array(sig)
    assert np.allclose(est.std(axis=0) / sig.mean(axis=0), 1.0, atol=0.10)
    assert np.all(np.abs(est.mean(axis=0) - chi) < 4 * est.std(axis=0) / np.sqrt(400))


# ---------------------------------------------------------------- the whole chain
@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """The issue's chain through the CLI: ``pkmcross excite --simulate --plant pinocchio``, a
    3 s five-bar excitation (3 harmonics, a short design) run on the Pinocchio plant with ±30 % parameters
    (seed 4), 17-bit encoders, 1 kHz: (model, excitation.json, exc dir, Recording, truth)."""
    exc = tmp_path_factory.mktemp("chain") / "exc"
    assert main(["excite", "--robot", "five-bar", "--duration", "3", "--harmonics", "3",
                 "--candidates", "20", "--polish", "60",
                 "--out", str(exc), "--simulate", "--plant", "pinocchio",
                 "--plant-error-fraction", "0.3", "--seed", "4"]) == 0
    m = robots.get("five-bar").build()
    rec = parse_recording((exc / "DATA.csv").read_text(), 2, source="DATA.csv")
    truth = json.loads((exc / "truth.json").read_text())["parameters"]
    return m, json.loads((exc / "excitation.json").read_text()), exc, rec, truth


def test_identify_cli_recovers_the_plants_parameters(recorded, tmp_path, capsys):
    """``pkmcross identify`` on the DATA.csv ``excite --simulate`` wrote: identified.json has
    the issue's keys, each identified value is near the plant's truth.json it never saw
    (most of which is far from the model identify starts from), its 95 % intervals are
    reported, the figures and the manifest written."""
    m, exc_json, exc, rec, truth = recorded
    assert exc_json["margins"]["min_inv_kappa"] >= 0.2 and exc_json["condition_number"] < 10
    out = tmp_path / "out"
    assert main(["identify", str(exc / "DATA.csv"), "--robot", "five-bar", "--out",
                 str(out)]) == 0
    got = json.loads((out / "identified.json").read_text())
    for key in ("robot", "parameters", "relative_std", "condition_number", "residual_rms",
                "samples_used", "method", "config"):
        assert key in got
    assert got["robot"] == "five-bar"
    for k, v in got["parameters"].items():
        tv = truth.get(k, 0.0)
        if k in ("zz11", "zz21", "m3"):
            assert abs(v - tv) <= TOL_INERTIAL * tv, k
        elif tv:
            assert abs(v - tv) <= TOL_FRICTION * tv, k
        else:
            assert abs(v) < 1e-3, k                          # foff21: 0 in the plant
    defaults = m.declared_values()
    moved = [k for k in got["parameters"]
             if abs(truth.get(k, 0.0) - defaults[k]) > 3 * TOL_FRICTION * abs(defaults[k])]
    assert len(moved) >= 5, moved                            # identify had to find them
    assert all((out / f).stat().st_size > 1000 for f in ("torques.png", "residuals.png",
                                                         "parameters.png"))
    assert json.loads((out / "manifest.json").read_text())["complete"] is True
    assert "zz11" in capsys.readouterr().out


def test_poor_and_inconsistent_recordings_are_refused_naming_the_parameter(recorded):
    m, _, _, rec, _ = recorded
    t, qm, tau = rec.t, rec.qa, rec.tau
    lines = np.arange(len(t)) + 2
    rec = Recording(t=t, qa=qm, tau=tau, lines=lines)
    with pytest.raises(IdentificationError, match=r"condition number .* exceeds 1\.5.*parameter"):
        identify(rec, m, max_condition=1.5)
    with pytest.raises(IdentificationError, match="'zz11' = .* not physically consistent"):
        identify(Recording(t=t, qa=qm, tau=-tau, lines=lines), m)
    still = qm.copy()
    still[:, 1] = qm[0, 1]                                  # joint 2 never moves
    with pytest.raises(IdentificationError, match="joint 2"):
        identify(Recording(t=t, qa=still, tau=tau, lines=lines), m)


# ---------------------------------------------------------------- bad recordings
def _still_recording(n=2, rows=400):
    t = np.arange(rows) * 1e-3
    return Recording(t=t, qa=np.full((rows, n), 1.5), tau=np.zeros((rows, n)),
                     lines=np.arange(rows) + 2)


def _text(rows=300, n=2):
    t = np.arange(rows) * 1e-3
    q = 1.5 + 0.1 * np.sin(np.outer(t, np.arange(1, n + 1)))
    return recording_text(t, q, 0.1 * q)


@pytest.mark.parametrize("edit, match", [
    (lambda s: s.replace("tau2", "torque2"), r"missing column\(s\) \['tau2'\]"),
    (lambda s: s.replace("t,qa1,qa2,tau1,tau2", "t,qa1,qa2,qa3,tau1,tau2,tau3"),
     "3 joints .* the robot has 2"),
    (lambda s: "\n".join(l if i != 10 else "nan" + l[l.index(","):]
                         for i, l in enumerate(s.splitlines())), r"line 11, column 't'.*nan"),
    (lambda s: "\n".join(l if i != 20 else l.replace(l.split(",")[3], "abc", 1)
                         for i, l in enumerate(s.splitlines())),
     r"line 21, column 'tau1': 'abc' is not a finite number"),
    (lambda s: "\n".join(s.splitlines()[:30] + [s.splitlines()[29]] + s.splitlines()[31:]),
     r"line 31, column 't'.* repeats"),
    (lambda s: "\n".join(s.splitlines()[:30] + [s.splitlines()[28]] + s.splitlines()[31:]),
     r"line 31, column 't'.* goes back"),
    (lambda s: "\n".join(s.splitlines()[:200]), r"199 samples; expected at least 200"),
    (lambda s: "\n".join(s.splitlines()[:50] + s.splitlines()[52:]), r"line 51.*constant period"),
    (lambda s: "", "empty"),
    (lambda s: "\n".join(l + ",1" if i else l + ",extra" for i, l in enumerate(s.splitlines())),
     r"unknown column\(s\) \['extra'\]"),
], ids=["missing", "joints", "nan", "text", "duplicate", "backwards", "short", "gap", "empty",
        "unknown"])
def test_a_bad_recording_is_refused_naming_line_and_column(edit, match):
    with pytest.raises(RecordingError, match=match):
        parse_recording(edit(_text()), 2, source="DATA.csv")


def test_identify_cli_refuses_bad_input_in_one_line(tmp_path, capsys):
    bad = tmp_path / "DATA.csv"
    bad.write_text(_text().replace("tau2", "x"))
    out = tmp_path / "out"
    assert main(["identify", str(bad), "--robot", "five-bar", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "missing column(s) ['tau2']" in err and "Traceback" not in err
    assert not out.exists()                                  # refused before any file
    assert main(["identify", str(tmp_path / "none.csv"), "--robot", "five-bar"]) == 2
    assert "no such file" in capsys.readouterr().err
    bad.write_text(_text())
    assert main(["identify", str(bad), "--robot", "five-bar", "--parameters", "zz11,c99",
                 "--out", str(out)]) == 2
    assert "['c99'] not dynamic parameters" in capsys.readouterr().err
    assert main(["identify", str(bad), "--robot", "five-bar", "--initial-pose", "0,nan",
                 "--out", str(out)]) == 2
    assert "--initial-pose '0,nan': expected 2 finite" in capsys.readouterr().err
    assert main(["excite", "--robot", "five-bar", "--duration", "5", "--parameters",
                 "zz11,c99", "--out", str(out)]) == 2
    assert "['c99'] not dynamic parameters" in capsys.readouterr().err
    assert main(["excite", "--robot", "five-bar", "--duration", "1", "--out", str(out)]) == 2
    assert "--duration must lie in [2, 600]" in capsys.readouterr().err
    assert main(["excite", "--robot", "five-bar", "--duration", "5", "--rate", "500",
                 "--out", str(out)]) == 2
    assert "only apply with --simulate" in capsys.readouterr().err
    assert main(["excite", "--robot", "3rpr", "--duration", "5", "--min-inv-kappa", "0.5",
                 "--out", str(out)]) == 2
    assert "--min-inv-kappa must lie in (0, 0.5)" in capsys.readouterr().err
    assert main(["excite", "--robot", "five-bar", "--duration", "5", "--candidates", "0",
                 "--out", str(out)]) == 2
    assert "--candidates must be an integer in [1, 10000], got 0" in capsys.readouterr().err
    assert main(["excite", "--robot", "five-bar", "--duration", "5", "--polish", "-1",
                 "--out", str(out)]) == 2
    assert "--polish must be an integer in [0, 100000], got -1" in capsys.readouterr().err
    assert not out.exists()

