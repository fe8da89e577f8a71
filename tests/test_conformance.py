"""The conformance suite (issue 22, item 6): what every robot of the registry must satisfy,
checked through the Mechanism interface only, against computations that do not use the
robot's own Jacobians — so a new robot passes it by being right, not by being registered.

* eqs. (1), (2), (26), (27) along the preset: positions from the geometric models alone
  (the reference's platform path, the IGM, the passive joints), velocities and
  accelerations by finite differences in time; the first- and second-order relations
  must vanish with the robot's A, B, Jx, Ja, Jd, b, d;
* IGM ∘ DGM: the platform is among the DGM's branches at the IGM's joints, for every
  working mode, at seeded random reachable points;
* type 2: at the robot's nearest singular pose A loses rank and the indicator vanishes,
  and the indicator changes sign across it;
* physics: the KKT plant and the Pinocchio plant from the preset's start, 0.1 s open loop;
* one closed-loop crossing of its preset with the singularity-robust controller (250 Hz).
"""

from __future__ import annotations

import numpy as np
import pytest

from pkmcross import robots
from pkmcross.model.mechanism import State

ENTRIES = robots.entries()
IDS = [r.name for r in ENTRIES]
#: finite differences in time: five-point central stencils, step H (s) — truncation
#: O(H⁴ ω⁴) ≈ 1e-9 for the presets' paths, rounding O(1e-16 / H²) ≈ 4e-10 for ẍ
H = 5e-4
#: relations (1)–(2) and (26)–(27), relative to the size of their terms, sampled off the
#: segments' knots (a quintic blend's jerk jumps there): measured worst 4.7e-9 (first order,
#: five-bar) and 5.1e-9 (second order, the dyad) over the four robots
TOL_1, TOL_2 = 1e-7, 1e-7


@pytest.fixture(scope="module")
def planned():
    out = {}
    for r in ENTRIES:
        m = r.build()
        out[r.name] = (m, r.preset(m))
    return out


def _geometric_path(m, ref, t):
    """(x, qa, qd) at times t from the geometric models only (no Jacobian): the platform
    path, the IGM, and the reference's passive joints (its planned branch, e.g. the dyad's
    elbow after a contact; positions from the geometry)."""
    x, _, _ = ref.cartesian(t)
    qa = np.array([m.igm(xi, ref.working_mode) for xi in x])
    return x, qa, np.asarray(ref.passive(t)[0], float)


def _residuals(m, kin, v, a):
    """Relations (1), (2), (26), (27) relative to the size of their terms (norm products)."""
    n = np.linalg.norm
    out = [n(kin.A @ v[0] + kin.B @ v[1]) / (n(kin.A) * n(v[0]) + n(kin.B) * n(v[1])),
           n(kin.A @ a[0] + kin.B @ a[1] + kin.b)
           / (n(kin.A) * n(a[0]) + n(kin.B) * n(a[1]) + n(kin.b))]
    if m.n_d:
        out.append(n(kin.Jx @ v[0] - kin.Ja @ v[1] - kin.Jd @ v[2])
                   / (n(kin.Jx) * n(v[0]) + n(kin.Ja) * n(v[1]) + n(kin.Jd) * n(v[2])))
        out.append(n(kin.Jx @ a[0] - kin.Ja @ a[1] - kin.Jd @ a[2] + kin.d)
                   / (n(kin.Jx) * n(a[0]) + n(kin.Ja) * n(a[1]) + n(kin.Jd) * n(a[2])
                      + n(kin.d)))
    return out


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_first_and_second_order_relations_hold_along_the_preset(r, planned):
    m, ref = planned[r.name]
    ts = np.linspace(ref.t_start, ref.t_end, 41)[1:-1] + 0.003   # off the segments' knots
    rows = []
    for t0 in ts:
        x, qa, qd = _geometric_path(m, ref, t0 + H * np.arange(-2.0, 3.0))
        v = [(z[0] - 8 * z[1] + 8 * z[3] - z[4]) / (12 * H) for z in (x, qa, qd)]
        a = [(-z[0] + 16 * z[1] - 30 * z[2] + 16 * z[3] - z[4]) / (12 * H**2)
             for z in (x, qa, qd)]
        kin = m.kinematics(State(qa[2], qd[2], x[2], v[1], v[2], v[0]))
        rows.append((t0, np.linalg.norm(v[0]), _residuals(m, kin, v, a)))
    vmax = max(sp for _, sp, _ in rows)
    moving = 0
    for t0, speed, res in rows:
        if speed > 1e-3 * vmax:       # at rest (0 = 0) the relative FD noise means nothing
            assert max(res[0], *res[2::2]) < TOL_1, (t0, res)
            moving += 1
        assert max(res[1], *res[3::2]) < TOL_2, (t0, res)
    assert moving >= 0.8 * len(rows)


def _reachable_points(m, ref, rng, n):
    """Seeded points near the preset's path (a box around it) that the robot reaches."""
    x, _, _ = ref.cartesian(np.linspace(ref.t_start, ref.t_end, 50))
    lo, hi = x.min(axis=0), x.max(axis=0)
    pad = 0.2 * (hi - lo) + 1e-3
    pts = rng.uniform(lo - pad, hi + pad, size=(20 * n, m.n_dof))
    ok = [p for p in pts if m.in_workspace(p[None, :])[0]]
    return ok[:n]


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_the_dgm_finds_the_platform_the_igm_was_given(r, planned):
    m, ref = planned[r.name]
    rng = np.random.default_rng(22)
    pts = _reachable_points(m, ref, rng, 25)
    assert len(pts) >= 10
    found = 0
    for p in pts:
        try:
            qa = m.igm(p, ref.working_mode)
        except ValueError:
            continue                        # the workspace is the union of working modes
        branches = m.dgm_branches(qa)
        d = min(m.branch_distance(b, p) for b in branches)
        assert d < 1e-8, (p, qa, branches)
        found += 1
    assert found >= 10


def _lipschitz(Mf, z, w, step=1e-6):
    """A bound of |∂M/∂u| (2-norm) over unit directions u of the weighted coordinates w z:
    sqrt(Σ_j |∂M/∂(w_j z_j)|²), central differences."""
    cols = []
    for j in range(len(z)):
        e = np.zeros(len(z))
        e[j] = step / w[j]
        cols.append(np.linalg.norm((Mf(z + e) - Mf(z - e)) / (2 * step), 2))
    return float(np.sqrt(np.sum(np.square(cols))))


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_the_dgm_rule_s_fold_radius_is_below_its_matrices_scale(r, planned):
    """The DGM rule skips its second start when the root is nearer the prediction than
    DGM_FOLD_RADIUS / κ (control/estimators.py), which is safe while σ_max(M) / L ≥
    DGM_FOLD_RADIUS for M = A W⁻¹ (in x, weighted) and M = Jd (in qd), L the Lipschitz
    constant of M: measured here from the robot's first_order by central differences along
    the preset and at seeded reachable points, held to twice the radius."""
    from pkmcross.control.estimators import DGM_FOLD_RADIUS
    m, ref = planned[r.name]
    W = np.asarray(m.x_weights, float)
    states = [ref.state(float(t)) for t in np.linspace(ref.t_start, ref.t_end, 120)]
    for p in _reachable_points(m, ref, np.random.default_rng(5), 20):
        try:
            qa = m.igm(p, ref.working_mode)
        except ValueError:
            continue
        states.append(State(qa, m.passive(p, qa), p, np.zeros(m.n_dof), np.zeros(m.n_d),
                            np.zeros(m.n_dof)))
    worst = [np.inf, np.inf]
    for s in states:
        x, qa, qd = (np.asarray(v, float) for v in (s.x, s.qa, s.qd))
        for i, (Mf, z, w) in enumerate((
                (lambda v: m.first_order(v, qa, qd)[0] / W, x, W),
                (lambda v: m.first_order(x, qa, v)[4], qd, np.ones(m.n_d)))):
            if z.size == 0:
                continue
            L = _lipschitz(Mf, z, w)
            if L > 1e-9 * np.linalg.norm(Mf(z), 2):
                worst[i] = min(worst[i], np.linalg.norm(Mf(z), 2) / L)
    # measured (m for A W⁻¹, rad for Jd): five-bar 0.045 / –, dyad 0.047 / 0.80,
    # 3-RPR 0.076 / –, 3-RRR 0.033 / – (– : Jd constant in qd)
    assert len(states) >= 130
    assert min(worst) >= 2 * DGM_FOLD_RADIUS, worst


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_the_crossed_matrix_loses_rank_where_the_preset_crosses(r, planned):
    """Type 2 (A) at the robot's nearest singular pose to the preset's crossing, LPJTS (J_d)
    at the preset's contact: the matrix loses rank there, its indicator vanishes, and the
    indicator changes sign across."""
    m, ref = planned[r.name]
    c = ref.crossings[0]
    if r.kind == "lpjts":
        s = ref.state(c.t_s)
        Jd = m.first_order(s.x, s.qa, s.qd)[4]
        sv = np.linalg.svd(Jd, compute_uv=False)
        assert sv[-1] < 1e-6 * sv[0]
        assert abs(m.lpjts_indicator(s.x, s.qa, s.qd)) < 1e-6
        side = [np.sign(m.lpjts_indicator(q.x, q.qa, q.qd))
                for q in (ref.state(c.t_s - 0.02), ref.state(c.t_s + 0.02))]
        assert side[0] == -side[1] != 0
        return
    p = np.asarray(c.point, float) + np.r_[0.01, -0.01, 0.0][:m.n_dof]
    x_s, _ = m.nearest_singular(p, ref.working_mode)
    qa = m.igm(x_s, ref.working_mode)
    qd = m.passive(x_s, qa)
    A = m.first_order(x_s, qa, qd)[0] / m.x_weights
    sv = np.linalg.svd(A, compute_uv=False)
    assert sv[-1] < 1e-7 * sv[0]
    assert abs(m.type2_indicator(x_s, qa)) < 1e-7
    # and the indicator changes sign across the locus (along A's null direction)
    nvec = np.linalg.svd(A)[2][-1] / m.x_weights
    sides = [np.sign(m.type2_indicator(x_s + e * nvec, m.igm(x_s + e * nvec, ref.working_mode)))
             for e in (-1e-4, 1e-4)]
    assert sides[0] == -sides[1] != 0


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_its_kkt_and_pinocchio_plants_agree_over_a_tenth_of_a_second(r, planned):
    m, ref = planned[r.name]
    if "pinocchio" not in r.plants:
        pytest.skip(f"{r.name} has no Pinocchio plant")
    s = ref.state(ref.t_start)
    tau = (0.3 if r.effort_unit == "N·m" else 3.0) * np.sin(np.arange(1, m.n_dof + 1))
    out = {}
    for kind in ("kkt", "pinocchio"):
        plant = r.plant(kind, m, dt=1e-4)
        z = plant.initial_state(s.x, s.qa)
        for _ in range(10):
            z = plant.step(z, tau, 0.01)
        out[kind] = (plant.joints(z)[0] - s.qa, plant.platform(z)[0] - s.x)
    moved = np.abs(out["kkt"][0]).max()
    assert moved > 1e-4
    for a, b in zip(out["kkt"], out["pinocchio"]):
        np.testing.assert_allclose(b, a, atol=1e-7 * moved)


@pytest.mark.parametrize("r", ENTRIES, ids=IDS)
def test_its_preset_is_crossed_in_closed_loop(r, planned, kernels):
    from pkmcross.experiments.cases import ExperimentConfig, run_case
    m, ref = planned[r.name]
    # the compiled KKT plant where the robot has one; otherwise Pinocchio (its physics is
    # not the model's, and on the numpy path it is the faster of the two: 2.3 s against
    # 5.1 s for the 3-RRR at 250 Hz)
    plant = "kkt" if r.plant("kkt", m).compiled() is not None else "pinocchio"
    cfg = ExperimentConfig(case=r.case, rate_hz=250.0, plant=plant)
    _, _, res = run_case(cfg, ("singular",), planned=(m, ref))
    out = res["singular"]
    assert out.status == "ok" and out.metrics["all_crossings_succeeded"], out.metrics
