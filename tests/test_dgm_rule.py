"""The DGM rule for a reading (control/estimators.py: dgm_platform, dgm_passive), its second
start and the fold criterion that decides when a second start is needed.

* One rule: the constants of the numpy rule and of the C library are the same numbers (two
  files; a drift would make the implementations disagree only near a fold).
* Near a fold (pairs of DGM branches a few mm apart at perturbed type 2 readings of the 3-RPR
  and the 3-RRR), the rule with the fold criterion returns exactly what the rule that starts a
  second time whenever the root is more than DGM_MIRROR_TOL away returns; and the second start
  does find the nearer branch where one start reaches the farther one.
* Far from a fold, a noisy reading needs no second start.

The criterion's premise — DGM_FOLD_RADIUS below σ_max / L of every robot — is checked per robot
in tests/test_conformance.py.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from pkmcross import robots
from pkmcross.control import estimators as E

C_SOURCE = Path(E.__file__).resolve().parents[1] / "deploy" / "c" / "pkm_control.c"


def _c_define(name):
    text = C_SOURCE.read_text()
    m = re.search(rf"^#define {name} (.+)$", text, re.M)
    assert m, name
    return float(eval(m.group(1), {}))          # numbers and products of numbers only


def test_the_two_implementations_share_the_rule_s_constants():
    for name in ("DGM_ITERS", "DGM_HALVINGS", "DGM_ROOT_TOL", "DGM_MIRROR_TOL", "DGM_PROJ_X",
                 "DGM_FOLD_RADIUS", "DGM_FLOOR", "DGM_ACCEPT_TOL"):
        assert getattr(E, name) == _c_define(name), name


def _fold_pairs(m, ref, rng, n_pairs):
    """(qa, x_a, x_b): readings near the preset's first type 2 crossing with two DGM branches
    within 5 cm (weighted) of the crossing pose (closed-form ``dgm_branches``)."""
    W = np.asarray(m.x_weights, float)
    s = ref.state(ref.crossings[0].t_s)
    out = []
    for _ in range(200):
        qa = np.asarray(s.qa, float) + rng.normal(size=m.n_dof) * 10 ** rng.uniform(-5, -3)
        near = sorted((b for b in m.dgm_branches(qa) if np.linalg.norm((b - s.x) * W) < 0.05),
                      key=lambda b: np.linalg.norm((b - s.x) * W))
        if len(near) >= 2:
            out.append((qa, near[0], near[1]))
            if len(out) == n_pairs:
                break
    return out


@pytest.mark.parametrize("name", ["3rpr", "3rrr"])
def test_near_a_fold_the_criterion_skips_only_second_starts_that_find_nothing_nearer(
        name, monkeypatch):
    r = next(e for e in robots.entries() if e.name == name)
    m = r.build()
    ref = r.preset(m)
    W = np.asarray(m.x_weights, float)
    rng = np.random.default_rng(25)
    pairs = _fold_pairs(m, ref, rng, 6)
    assert len(pairs) == 6
    rescued = compared = 0
    for qa, xa, xb in pairs:
        sep = np.linalg.norm((xa - xb) * W)
        F = (lambda q: lambda v: np.asarray(m.closures(v, q, np.zeros(m.n_d))[0], float))(qa)
        for _ in range(40):
            pred = 0.5 * (xa + xb) + rng.normal(size=m.n_dof) * sep / W
            x_rule = E.dgm_platform(m, qa, pred)[0]
            with monkeypatch.context() as mp:         # a second start beyond DGM_MIRROR_TOL
                mp.setattr(E, "DGM_FOLD_RADIUS", 0.0)
                x_always = E.dgm_platform(m, qa, pred)[0]
            assert np.linalg.norm((x_rule - x_always) * W) < 1e-12 * max(1.0, sep), pred
            compared += 1
            z, ok = E._newton(F, pred, W)
            d = [np.linalg.norm((b - pred) * W) for b in (xa, xb)]
            near, far = (xa, xb) if d[0] < d[1] else (xb, xa)
            if ok and np.linalg.norm((z - far) * W) < 1e-8 and abs(d[0] - d[1]) > 0.05 * min(d):
                # one start reached the farther branch: the rule's second start finds the nearer?
                rescued += np.linalg.norm((x_rule - near) * W) < 1e-8
    assert compared == 240
    assert rescued >= 2, rescued      # measured: 3-RPR 8, 3-RRR 4 (seed 25; 0–11 over seeds 1–4)


def test_far_from_a_fold_a_noisy_reading_needs_one_start():
    """Along the paper's round trip with 1e-4 rad of noise on every sample, the second start
    is needed only near the two crossings (measured: 4 % of the samples)."""
    r = next(e for e in robots.entries() if e.name == "five-bar")
    m = r.build()
    ref = r.preset(m)
    W = np.asarray(m.x_weights, float)
    rng = np.random.default_rng(3)
    fired = total = 0
    for t in np.arange(ref.t_start, ref.t_end, 4e-3):
        s = ref.state(float(t))
        qa = np.asarray(s.qa, float) + rng.normal(size=2) * 1e-4
        x, _, flag = E.dgm_platform(m, qa, np.asarray(s.x, float))
        if flag:
            continue
        A = m.first_order(x, qa, s.qd)[0]
        fired += E._mirror_needed(float(np.linalg.norm((x - s.x) * W)), A / W)
        total += 1
    assert total > 300
    assert fired / total < 0.1, (fired, total)
    assert fired > 0                  # and near the crossings it still does


@pytest.mark.parametrize("r", robots.entries(), ids=[e.name for e in robots.entries()])
def test_the_rule_s_root_is_the_closed_form_branch_to_rounding(r):
    """Noisy readings (1e-5) along the preset: the rule's pose is the nearest of the robot's
    DGM branches (``dgm_branches``: closed forms, the 3-RRR's a multi-start solve — another
    algorithm) to 1e-13 / κ(A W⁻¹)
    (weighted m; measured at most 9.1e-15 over the four robots — 1e-11 if the Newton solves
    stopped at a residual floor of 1e-8 instead of DGM_FLOOR)."""
    from pkmcross.model.mechanism import inv_cond
    m = r.build()
    ref = r.preset(m)
    W = np.asarray(m.x_weights, float)
    rng = np.random.default_rng(7)
    checked = 0
    for t in np.linspace(ref.t_start, ref.t_end, 30):
        s = ref.state(float(t))
        qa = np.asarray(s.qa, float) + rng.normal(size=m.n_dof) * 1e-5
        x, _, flag = E.dgm_platform(m, qa, np.asarray(s.x, float))
        if flag:                               # projected: no root at this reading
            continue
        b = min(m.dgm_branches(qa), key=lambda b: np.linalg.norm((b - x) * W))
        ic = inv_cond(m.first_order(x, qa, s.qd)[0] / W)
        assert np.linalg.norm((b - x) * W) * ic < 1e-13, (t, x, b, ic)
        checked += 1
    assert checked >= 25
