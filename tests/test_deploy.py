"""The C library of the control step (issue 23) held to the numpy oracle.

* linear algebra: the C SVD, pseudo-inverse, floored inverse and solve against numpy's
  LAPACK on seeded random and rank-deficient matrices;
* the controllers' ``backend="c"`` = ``backend="numpy"`` on every control sample of the
  presets paper-table2 (singular both LPJTS forms, classic, pd; desired and dgm), lpjts-demo
  (singular both forms) and rpr-crossing (singular), on seeded random consistent states and
  on the exactly singular samples the presets hold;
* off-grid steps (the C library interpolates its table) against the numpy step at that time;
* bad input: NaN/Inf readings, times outside the reference, missing/truncated/corrupted/
  wrong-version controller files; no allocation after ``pkm_open`` (malloc wrapped at link
  time); two controllers in one process are independent; the export builds with ``make``.

Tolerances. 1e-10 relative (2-norm of τ), or, where the law itself is ill-conditioned,
``KAPPA_FACTOR · u · κ``: both sides are backward-stable computations of the same formula, so
their difference is bounded by the rounding unit u times the condition number κ of the
matrices inverted (κ = 1/min(1/κ(A), 1/κ(J_d)) from the numpy diagnostics; measured
worst ratio |Δτ|/(u κ |τ|) below 2 on these runs). The classical law on an exactly singular
matrix (1/κ below its floor rcond) is compared only as "both huge": the sign of its null
singular pair is set by rounding in both implementations.
"""

from __future__ import annotations

import ctypes
import os
import struct
import subprocess
import zlib

import numpy as np
import pytest

from pkmcross import robots
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.core.errors import InputError
from pkmcross.deploy import build as B
from pkmcross.deploy import file as F
from pkmcross.deploy.binding import N_DIAG, CController, Library
from pkmcross.deploy.call_nb import addresses, c_diagnostics, c_estimate, c_step
from pkmcross.deploy.config import controller_data, model_of
from pkmcross.deploy.export import run_text, write_export
from pkmcross.model.declared import DeclaredMechanism
from pkmcross.model.mechanism import State
from pkmcross.model.robots.declared import DECLARED

RTOL = 1e-10
KAPPA_FACTOR = 100.0
U = np.finfo(float).eps
KP, KD = 900.0, 60.0
RATE = 1000.0


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope="session")
def lib(tmp_path_factory):
    """The library with the three declared robots, compiled once per session into a
    temporary directory ($PKMCROSS_C_DIR while it is built, so the build itself runs every
    session). The controllers' backend="c" then finds its per-robot libraries in the usual
    cache, keyed by the hash of their sources, compiler and flags, as everywhere else in
    the suite: the variable stayed set for the rest of the worker's session before, and
    those libraries were compiled again at every run (~8 s of CPU, ``cc``)."""
    old = os.environ.get(B.CACHE_ENV)
    os.environ[B.CACHE_ENV] = str(tmp_path_factory.mktemp("pkmcross-c"))
    try:
        lib = Library.load(B.build_library([DECLARED[n] for n in
                                            ("five_bar", "five_bar_dyad", "three_rpr")]))
    finally:
        if old is None:
            os.environ.pop(B.CACHE_ENV, None)
        else:
            os.environ[B.CACHE_ENV] = old
    return lib


_CASES = {}


def case(name):
    if name not in _CASES:
        entry = robots.by_case(name)
        m = entry.build()
        ref = entry.preset(m)
        N = int(np.floor((ref.t_end - ref.t_start) * RATE + 1e-9)) + 1
        t = ref.t_start + np.arange(N) / RATE
        _CASES[name] = (entry, m, ref, t, ref.tabulate(t))
    return _CASES[name]


def make(law, m, ref, backend, **kw):
    if law == "pd":
        return PDFriction(m, ref, 0.02 * KP, 0.02 * KD, backend=backend, **kw)
    if law == "classic":
        return ClassicalCTC(m, ref, KP, KD, backend=backend, **kw)
    form = "eq24" if law == "singular-eq24" else "eq20"
    return SingularityCTC(m, ref, KP, KD, eps=kw.pop("eps", 0.1), lpjts_form=form,
                          backend=backend, **kw)


def close(a, b, kappa):
    tol = max(RTOL, KAPPA_FACTOR * U * kappa)
    return np.linalg.norm(a - b) <= tol * max(np.linalg.norm(a), 1e-300), tol


def _kappa(d):
    return 1.0 / max(min(d.inv_kappa_A, d.inv_kappa_Jd), 1e-300)


# ------------------------------------------------------------------ the DGM rule's model terms
_FN6 = ctypes.CFUNCTYPE(None, *[ctypes.POINTER(ctypes.c_double)] * 6)
_FN5 = ctypes.CFUNCTYPE(None, *[ctypes.POINTER(ctypes.c_double)] * 5)


class _Model(ctypes.Structure):
    """pkm_model (src/pkm_model.h, pkmcross.model.derive_c.MODEL_H): the fields up to the
    DGM rule's four functions; the others as opaque pointers."""
    _fields_ = [("name", ctypes.c_char_p), ("key", ctypes.c_char_p),
                ("n_dof", ctypes.c_int), ("n_d", ctypes.c_int), ("n_p", ctypes.c_int),
                ("n_labels", ctypes.c_int), ("parameter_names", ctypes.c_void_p),
                ("closures", _FN6), ("kinematics", ctypes.c_void_p),
                ("dynamics", ctypes.c_void_p), ("working_modes", ctypes.c_void_p),
                ("h", _FN5), ("h_A", _FN6), ("h_a", _FN5), ("h_a_Jd", _FN6)]


def test_the_dgm_rule_s_c_terms_equal_the_hand_written_models(lib):
    """h with A and h_a with Jd — the generated C functions the rule's Newton iterates call —
    against the robots' hand-written numpy models (first_order: independent of the
    declarations) on preset states and noisy readings; h and h_a alone equal to them and to
    the full closures (to rounding: 1e-15 m or rad, each function its own CSE), h, h_a, A
    to the declaration's numpy terms (1e-15, 1e-12 relative); A to the hand-written one
    up to each row's positive scale (the hand-written closures are |r| − l, the
    declarations' ½(|r|² − l²)), after which 1e-12 relative."""
    models = ctypes.cast(lib.lib.pkm_models, ctypes.POINTER(ctypes.POINTER(_Model)))
    by_name = {}
    for i in range(8):
        if not models[i]:
            break
        by_name[models[i].contents.name.decode()] = models[i].contents
    rng = np.random.default_rng(23)
    checked = 0
    for name, preset in (("five_bar", "paper-table2"), ("five_bar_dyad", "lpjts-demo"),
                         ("three_rpr", "rpr-crossing")):
        md = by_name[name]
        entry, m, ref, t, tab = case(preset)
        p = np.ascontiguousarray(model_of(m)[1], float)
        n, nd = m.n_dof, m.n_d
        dm = DeclaredMechanism(DECLARED[name], m.declared_values())   # numpy, same terms
        for k in range(0, len(t), 97):
            s = ref.state(float(t[k]))
            x = np.asarray(s.x, float) + rng.normal(size=n) * 1e-4 / m.x_weights
            qa = np.asarray(s.qa, float) + rng.normal(size=n) * 1e-4
            qd = np.asarray(s.qd, float) + rng.normal(size=nd) * 1e-4
            h, A, h1 = np.zeros(n), np.zeros(n * n), np.zeros(n)
            ha, Jd, ha1 = np.zeros(nd), np.zeros(nd * nd), np.zeros(nd)
            md.h_A(_p(x), _p(qa), _p(qd), _p(p), _p(h), _p(A))
            md.h(_p(x), _p(qa), _p(qd), _p(p), _p(h1))
            md.h_a_Jd(_p(x), _p(qa), _p(qd), _p(p), _p(ha), _p(Jd))
            md.h_a(_p(x), _p(qa), _p(qd), _p(p), _p(ha1))
            hc, hac = np.zeros(n), np.zeros(nd)
            md.closures(_p(x), _p(qa), _p(qd), _p(p), _p(hc), _p(hac))
            for a, b in ((h, h1), (h, hc), (ha, ha1), (ha, hac)):   # other CSEs: rounding
                np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)
            A_ref, _, _, _, Jd_ref = m.first_order(x, qa, qd)
            A = A.reshape(n, n)
            h_dec, ha_dec = dm.closures(x, qa, qd)
            A_dec = dm.first_order(x, qa, qd)[0]
            np.testing.assert_allclose(h, h_dec, rtol=0, atol=1e-15)
            np.testing.assert_allclose(ha, ha_dec, rtol=0, atol=1e-15)
            np.testing.assert_allclose(A, A_dec, rtol=0, atol=1e-12 * np.abs(A_dec).max())
            scale = np.einsum("ij,ij->i", A, A_ref) / np.einsum("ij,ij->i", A_ref, A_ref)
            assert np.all(scale > 0)
            np.testing.assert_allclose(A, scale[:, None] * A_ref, rtol=0,
                                       atol=1e-12 * np.abs(A).max())
            np.testing.assert_allclose(Jd.reshape(nd, nd), Jd_ref, rtol=0,
                                       atol=1e-12 * np.abs(Jd_ref).max())
            checked += 1
    assert checked >= 40


# ------------------------------------------------------------------ linear algebra
def _la(lib):
    L = lib.lib
    D = ctypes.POINTER(ctypes.c_double)
    L.pkm_svd.argtypes = [ctypes.c_int, ctypes.c_int, D, D, D, D]
    L.pkm_pinv.argtypes = [ctypes.c_int, ctypes.c_int, D, ctypes.c_double, D]
    L.pkm_floored_inverse.argtypes = [ctypes.c_int, D, ctypes.c_double, D]
    L.pkm_solve.argtypes = [ctypes.c_int, D, ctypes.c_int, D, D]
    L.pkm_solve.restype = ctypes.c_int
    return L


def _p(a):
    return np.ascontiguousarray(a, float).ctypes.data_as(ctypes.POINTER(ctypes.c_double))


def _matrices(rng):
    for m, n in ((2, 2), (3, 3), (3, 2), (4, 3), (5, 4)):
        for _ in range(20):
            yield rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-3, 2)
        A = rng.normal(size=(m, n - 1))                   # exactly rank-deficient
        yield np.hstack([A, A @ rng.normal(size=(n - 1, 1))])
    # the five-bar's A at an exact type 2 point (rows opposite): Jacobi leaves a column at
    # 3e-162, whose squares are denormal; U's second column once came out zero there, and
    # the classical law's floored inverse lost its huge null part (τ −0.56 against 1.3e22)
    yield np.array([[0.08990180622136537, 0.004203003466102848],
                    [-0.08990180622136537, -0.004203003466102848]])


def test_c_svd_pinv_solve_match_numpy(lib):
    """Singular values to 1e-13·e_max, pseudo-inverse (rcond 1e-13) and floored inverse
    (rcond 1e-12) to 1e-10 (κ-scaled; at rank-deficient matrices up to the null pair's sign,
    1e-6 relative: that part is 1/floor large), solve to 1e-12·κ, on 105 seeded matrices and
    an exactly singular one of the five-bar."""
    L = _la(lib)
    rng = np.random.default_rng(7)
    for A in _matrices(rng):
        m, n = A.shape
        Uc, e, V = np.zeros((m, n)), np.zeros(n), np.zeros((n, n))
        L.pkm_svd(m, n, _p(A), _p(Uc), _p(e), _p(V))
        e_np = np.linalg.svd(A, compute_uv=False)
        assert np.allclose(e, e_np, rtol=0, atol=1e-13 * e_np[0]), (A, e, e_np)
        assert np.allclose((Uc * e) @ V.T, A, atol=1e-13 * e_np[0])
        assert np.allclose(Uc.T @ Uc, np.eye(n), atol=1e-12)          # orthonormal, even
        P = np.zeros((n, m))                                          # for rank-deficient A
        L.pkm_pinv(m, n, _p(A), 1e-13, _p(P))
        Pn = np.linalg.pinv(A, rcond=1e-13)
        kappa = e_np[0] / e_np[e_np > 1e-13 * e_np[0]][-1]
        assert np.linalg.norm(P - Pn) <= max(1e-10, 100 * U * kappa) * np.linalg.norm(Pn)
        if m == n:
            X, b = np.zeros((n, 2)), rng.normal(size=(n, 2))
            singular = L.pkm_solve(n, _p(A), 2, _p(b), _p(X))
            if e_np[-1] > 1e-12 * e_np[0]:
                assert singular == 0
                k = e_np[0] / e_np[-1]
                assert np.linalg.norm(X - np.linalg.solve(A, b)) <= 1e-12 * k * np.linalg.norm(X)
            Fi = np.zeros((n, n))
            L.pkm_floored_inverse(n, _p(A), 1e-12, _p(Fi))
            Uu, ee, Vt = np.linalg.svd(A)
            ef = np.maximum(ee, 1e-12 * ee[0])
            Fn = (Vt.T / ef) @ Uu.T
            if e_np[-1] > 1e-12 * e_np[0]:
                assert np.linalg.norm(Fi - Fn) <= max(1e-10, 100 * U * ee[0] / ef[-1]) * \
                    np.linalg.norm(Fn)
            else:                                   # the null pair's sign is rounding's
                null = np.outer(Vt[-1], Uu[:, -1]) / ef[-1]
                err = min(np.linalg.norm(Fi - Fn), np.linalg.norm(Fi - Fn + 2 * null))
                assert err <= 1e-6 * np.linalg.norm(Fn), (A, Fi, Fn)


# ------------------------------------------------------------------ C = numpy oracle
#: (preset, law, estimator, stride): the singularity-crossing law on every control sample of
#: the paper's presets (type 2: paper-table2; LPJTS: lpjts-demo, both forms: eq. 24 on every
#: sample where it differs from eq. 20, σ_p < 1 — elsewhere both run the type 2 code); the other
#: laws and the dgm estimator on every 4th, the 3-RPR and the 3-RRR (and dgm on the presets
#: other than the paper's) on every 8th (test-time budget); dgm with the same seeded noisy
#: readings as desired: readings that cannot be assembled included (the DGM rule of
#: estimators.dgm_platform, mirrored in C). The 3-RPR's dgm on every 6th: at every 4th, 5th
#: and 8th (a 4–8 ms prediction through its first crossing, 1e-4 rad noise) both
#: implementations lose the robot alike (same flags, x within 1e-14 m) — no root or projection
#: converges near the extrapolated prediction — and in that lost state their convergence
#: decisions part after some tens of samples (measured); at every sample the run is not lost
#: (15 projected samples, torques within 2.6e-8 relative of numpy's, same flags)
ORACLE = [("paper-table2", "singular", "desired", 1), ("lpjts-demo", "singular", "desired", 1),
          ("paper-table2", "classic", "desired", 4), ("paper-table2", "pd", "desired", 4),
          ("paper-table2", "singular", "dgm", 4), ("lpjts-demo", "singular", "dgm", 8),
          ("rpr-crossing", "singular", "desired", 8), ("rpr-crossing", "singular", "dgm", 6),
          ("rrr-crossing", "singular", "desired", 8), ("rrr-crossing", "singular", "dgm", 8)]


#: criterion residual, C vs numpy, absolute (a ratio in [0, 1]; 6.4e-14 measured on the
#: presets' samples with noisy readings, desired estimator)
CRIT_ATOL = 1e-10


@pytest.mark.parametrize("preset,law,est,stride", ORACLE)
def test_c_backend_equals_numpy_on_every_sample(lib, preset, law, est, stride):
    """Control samples of the preset, readings = reference + seeded noise (1e-4 rad, 1e-3
    rad/s; with dgm the readings near a type 2 crossing that cannot be assembled are projected
    by both, asserted below where the preset has them), through the prepared C table
    (pkm_step) and through pkm_step_desired (the loop's sample, with the diagnostics'
    criterion residual)."""
    entry, m, ref, t, tab = case(preset)
    kw = {} if law == "pd" else {"estimator": est}
    cn, cc = make(law, m, ref, "numpy", **kw), make(law, m, ref, "c", **kw)
    if preset == "paper-table2" and law == "singular" and est == "desired":
        cc.prepare(RATE)                        # the public path, once
    else:
        cc._fast.tabulate(tab, RATE)            # the same table, without tabulating again
    cd = make(law, m, ref, "c", **kw)           # not prepared: the sample is handed over
    eq24 = (make("singular-eq24", m, ref, "numpy"), make("singular-eq24", m, ref, "c")) \
        if preset == "lpjts-demo" else None
    n24 = 0
    rng = np.random.default_rng(3)
    projected = 0
    for k in range(0, len(t), stride):
        qa = tab.qa[k] + rng.normal(0, 1e-4, m.n_dof)
        qd = tab.qa_dot[k] + rng.normal(0, 1e-3, m.n_dof)
        a, d = cn.step_diag(t[k], qa, qd, desired=tab.sample(k))
        b = cc.step(t[k], qa, qd)
        c, dc = cd.step_diag(t[k], qa, qd, desired=tab.sample(k))
        assert dc.flags == d.flags, (k, dc.flags, d.flags)
        projected += bool(d.flags)
        # the type 2 criterion's residual |v_nᵀ w|/|w| in [0, 1] (0 off that branch)
        assert abs(dc.criterion_residual - d.criterion_residual) <= CRIT_ATOL, \
            (k, d.branch, dc.criterion_residual, d.criterion_residual)
        kappa = 1.0 if law == "pd" else _kappa(d)
        if law == "classic" and kappa > 1e12:              # floored: both huge, see module doc
            assert min(np.abs(a).max(), np.abs(b).max()) > 1e6
            continue
        for got in (b, c):
            ok, tol = close(a, got, kappa)
            assert ok, (k, t[k], a, got, kappa)
        if eq24 is not None and d.sigma_p < 1.0:
            a24 = eq24[0].step(t[k], qa, qd, desired=tab.sample(k))
            b24 = eq24[1].step(t[k], qa, qd, desired=tab.sample(k))
            assert close(a24, b24, kappa)[0], (k, a24, b24)
            n24 += 1
    assert eq24 is None or n24 > 50
    assert est != "dgm" or projected >= 1        # the rule's projection is covered (1–2 each)


def _random_states(m, ref, tab, rng, n_states):
    """Consistent states near the reference path (x + 5 mm, random velocities through
    eqs. 1, 2 and accelerations through eq. 26)."""
    out = []
    ks = rng.integers(0, len(tab.t), n_states)
    for k in ks:
        x = tab.x[k] + rng.normal(0, 0.005, m.n_dof) * m.x_weights
        try:
            qa = m.igm(x, ref.working_mode)
            qd = m.passive(x, qa)
        except ValueError:
            continue
        A, Bm, Jx, Ja, Jd = m.first_order(x, qa, qd)
        xd = rng.normal(0, 0.2, m.n_dof) * m.x_weights
        qad = -np.linalg.solve(Bm, A @ xd)
        qdd = np.linalg.solve(Jd, Jx @ xd - Ja @ qad)
        out.append((State(qa, qd, x, qad, qdd, xd), rng.normal(0, 5, m.n_dof)))
    return out


@pytest.mark.parametrize("preset,law", [("paper-table2", "singular"),
                                        ("paper-table2", "classic"),
                                        ("lpjts-demo", "singular-eq24"),
                                        ("rpr-crossing", "singular")])
def test_c_equals_numpy_on_seeded_random_states(lib, preset, law):
    entry, m, ref, t, tab = case(preset)
    rng = np.random.default_rng(11)
    cn, cc = make(law, m, ref, "numpy"), make(law, m, ref, "c")
    states = _random_states(m, ref, tab, rng, 40)
    assert len(states) >= 25
    for s, qdd in states:
        qa = s.qa + rng.normal(0, 1e-3, m.n_dof)
        qd = s.qa_dot + rng.normal(0, 1e-2, m.n_dof)
        a, d = cn.step_diag(0.5, qa, qd, desired=(s, qdd))
        b, db = cc.step_diag(0.5, qa, qd, desired=(s, qdd))
        ok, tol = close(a, b, _kappa(d))
        assert ok, (s, a, b)
        assert db.branch == d.branch and abs(db.sigma - d.sigma) <= 1e-9
        assert np.array_equal(db.x_est, d.x_est) and np.array_equal(db.x_dot_est, d.x_dot_est)


_SINGULAR = {}


def _singular_states(preset, m, rng):
    """Exactly singular states: type 2 from each robot's nearest_singular (A singular to
    rounding) and, on the dyad, the LPJTS contact |x − C| = l31 + l32 (J_d singular)."""
    if preset not in _SINGULAR:
        _SINGULAR[preset] = _make_singular_states(preset, m, rng)
    return _SINGULAR[preset]


def _make_singular_states(preset, m, rng):
    out = []
    if preset == "rpr-crossing":
        for guess in ((0.0811, 0.1223, 0.3), (0.05, 0.10, 0.0), (0.10, 0.15, 0.6)):
            xs, _ = m.nearest_singular(np.asarray(guess), m.working_mode_default)
            qa = m.leg_lengths(xs)
            assert abs(m.type2_indicator(xs, qa)) < 1e-10
            out.append(m.state(xs, qa, x_dot=rng.normal(0, 0.1, 3) * m.x_weights))
        return out
    wm = m.working_mode_default if preset == "paper-table2" else (-1, 1)
    points = (((-0.048, 0.067), (0.03, 0.06), (-0.01, 0.08)) if preset == "paper-table2"
              else ((-0.03, 0.15), (0.0, 0.16), (0.035, 0.15)))
    for p in points:
        xs, _ = m.nearest_singular(np.asarray(p), wm)
        qa = m.igm(xs, wm)
        assert abs(m.type2_indicator(xs, qa)) < 1e-9
        out.append(m.state(xs, qa, x_dot=rng.normal(0, 0.5, 2)))
    if preset == "lpjts-demo":
        for phi in (-np.pi / 2, -np.pi / 2 - 0.2, -np.pi / 2 + 0.15):
            x = np.asarray(m.C) + m.L * np.array([np.cos(phi), np.sin(phi)])
            # the dyad stretched along φ by construction (q32 = 0 exactly), not through an
            # arccos of a rounded radius, which is 0 only when the rounding falls outward
            qa, qd = m.igm(x, wm), np.array([phi, 0.0])
            np.testing.assert_allclose(m.dyad_tip(qd), x, atol=1e-15)
            assert m.lpjts_indicator(x, qa, qd) == 0.0
            out.append(m.state(x, qa, x_dot=rng.normal(0, 0.5, 2), qd=qd))
    return out


@pytest.mark.parametrize("preset,law", [("paper-table2", "singular"),
                                        ("lpjts-demo", "singular"),
                                        ("lpjts-demo", "singular-eq24"),
                                        ("rpr-crossing", "singular"),
                                        ("paper-table2", "classic")])
def test_c_equals_numpy_on_exactly_singular_states(lib, preset, law):
    """κ ≥ 1e9 on every state here (asserted): the singular law's torques are bounded and
    agree to the u·κ-scaled tolerance; the classical law's are huge (its floored inverse) on
    both sides."""
    entry, m, ref, t, tab = case(preset)
    rng = np.random.default_rng(5)
    cn, cc = make(law, m, ref, "numpy"), make(law, m, ref, "c")
    states = _singular_states(preset, m, rng)
    for s in states:
        qdd = rng.normal(0, 5, m.n_dof)
        qa = s.qa + rng.normal(0, 1e-4, m.n_dof)
        a, d = cn.step_diag(0.5, qa, s.qa_dot, desired=(s, qdd))
        b, db = cc.step_diag(0.5, qa, s.qa_dot, desired=(s, qdd))
        kappa = _kappa(d)
        assert kappa >= 1e9, kappa
        assert np.all(np.isfinite(b)) and db.branch == d.branch
        if law == "classic":
            assert min(np.abs(a).max(), np.abs(b).max()) > 1e3 * np.abs(qdd).max()
            continue
        ok, tol = close(a, b, kappa)
        assert ok, (s, a, b, kappa)


#: the DGM estimator on encoder readings, C vs numpy: one rule (estimators.dgm_platform), so the
#: estimates agree on every sample, projected ones included (measured 1.2e-15 m in x; torques
#: within 0.09 of the κ-scaled bound of close() on every sample). Before the rule was shared
#: the five-bar's own touching rule and C's generic projection put x up to 1.1e-5 m apart on a
#: projected sample and the torques up to 36 % apart there.
DGM_X_TOL = 1e-12


def test_dgm_c_tracks_numpy_through_a_crossing_on_encoder_readings(lib):
    """The DGM estimator on 17-bit, 2e-5 rad encoder readings of paper-table2 through its first
    crossing (0.3–0.5 s): the same samples are flagged as projected (readings that cannot be
    assembled), the estimates are the same (x within DGM_X_TOL) and so are the torques (close(),
    κ-scaled), on the projected samples too."""
    entry, m, ref, t, tab = case("paper-table2")
    sensor = entry.trial_sensor
    rng = np.random.default_rng(0)
    cn = make("singular", m, ref, "numpy", estimator="dgm")
    cc = make("singular", m, ref, "c", estimator="dgm")
    prev, flagged = None, 0
    for k in range(300, 500):
        q = sensor.quantise(tab.qa[k] + rng.normal(0, 2e-5, 2))
        qd = np.zeros(2) if prev is None else (q - prev) * RATE
        prev = q
        a, d = cn.step_diag(t[k], q, qd, desired=tab.sample(k))
        b, db = cc.step_diag(t[k], q, qd, desired=tab.sample(k))
        assert bool(d.flags) == bool(db.flags), k
        assert np.abs(cc._fast.c.estimate()[0] - d.x_est).max() <= DGM_X_TOL, k
        flagged += bool(d.flags)
        ok, tol = close(a, b, _kappa(d))
        assert ok, (k, a, b)
    assert flagged >= 1           # the crossing's readings were projected: the case is covered


#: off-grid torque vs the numpy step at that time, relative; measured at 1 kHz on
#: paper-table2 (every 7th period, +0.43 period): median 4.9e-5, worst 2.9e-3 (1.8 ms from
#: a crossing, where the model's sensitivity to the state is κ-amplified)
OFF_GRID_RTOL, OFF_GRID_MEDIAN = 5e-3, 2e-4


def test_off_grid_steps_interpolate_the_table(lib):
    """Between grid points the C library interpolates its table: cubic Hermite on positions
    and velocities with their tabulated derivatives, linear on accelerations."""
    entry, m, ref, t, tab = case("paper-table2")
    cn, cc = make("singular", m, ref, "numpy"), make("singular", m, ref, "c")
    cc.prepare(RATE)
    errs = []
    for k in range(0, len(t) - 1, 7):
        tk = t[k] + 0.43 / RATE
        a = cn.step(tk, tab.qa[k], tab.qa_dot[k])
        code, b = cc._fast.c.step(tk, tab.qa[k], tab.qa_dot[k])
        assert code == 0
        errs.append(np.linalg.norm(a - b) / np.linalg.norm(a))
    assert max(errs) <= OFF_GRID_RTOL and np.median(errs) <= OFF_GRID_MEDIAN, \
        (max(errs), np.median(errs))


def test_lqr_online_step_in_c_equals_numpy(lib, kernels):
    """SingularityLQR's online step from its tables in the controller file: every 2nd sample
    of paper-table2 with noisy readings (desired; measured worst 1.8e-16 on every sample),
    every 8th with the dgm estimator on the reference's readings (measured 1.7e-12 on every
    sample), and off the grid, where C
    interpolates the reference state (within OFF_GRID_RTOL; measured 1.5e-7). The LQR designs
    its tables on the compiled KKT plant: the ``kernels`` fixture waits for their warm-up."""
    from pkmcross.control.lqr import SingularityLQR
    entry, m, ref, t, tab = case("paper-table2")
    rng = np.random.default_rng(3)
    for est, stride in (("desired", 2), ("dgm", 8)):
        ctrl = SingularityLQR(m, ref, rate_hz=RATE, omega=30.0, eps=0.1, estimator=est,
                              backend="numpy")
        c = CController(lib, data=F.encode(controller_data(ctrl), RATE, t[0], F.table_rows(tab)))
        noise = 1.0 if est == "desired" else 0.0
        for k in range(0, len(t), stride):
            qa = tab.qa[k] + noise * rng.normal(0, 1e-4, 2)
            qd = tab.qa_dot[k] + noise * rng.normal(0, 1e-3, 2)
            a, d = ctrl.step_diag(t[k], qa, qd)
            code, b = c.step(t[k], qa, qd)
            assert code == 0 and c.diagnostics()[6] == 5          # branch "lqr"
            assert np.linalg.norm(a - b) <= RTOL * np.linalg.norm(a), (est, k, a, b)
        if est == "desired":
            for k in range(0, len(t) - 1, 25):
                tk = t[k] + 0.43 / RATE
                a = ctrl.step(tk, tab.qa[k], tab.qa_dot[k])
                code, b = c.step(tk, tab.qa[k], tab.qa_dot[k])
                assert np.linalg.norm(a - b) <= OFF_GRID_RTOL * np.linalg.norm(a)
    with pytest.raises(InputError, match="own grid"):         # another rate than its tables'
        F.encode(controller_data(ctrl), 500.0, t[0], F.table_rows(tab)[::2])


# ------------------------------------------------------------------ bad input
def _controller(lib, preset="paper-table2", law="singular", est="desired"):
    entry, m, ref, t, tab = case(preset)
    ctrl = make(law, m, ref, "numpy", **({} if law == "pd" else {"estimator": est}))
    return CController(lib, data=F.encode(controller_data(ctrl), RATE, t[0],
                                          F.table_rows(tab))), tab


def test_bad_readings_and_times_hold_the_previous_torque(lib):
    c, tab = _controller(lib)
    code, tau = c.step(0.1, tab.qa[100], tab.qa_dot[100])
    assert code == 0 and np.all(np.isfinite(tau))
    for t, qa, qd, want in ((0.101, [np.nan, 0.0], tab.qa_dot[101], 1),
                            (0.101, tab.qa[101], [0.0, np.inf], 1),
                            (np.nan, tab.qa[101], tab.qa_dot[101], 2),
                            (-0.01, tab.qa[0], tab.qa_dot[0], 2),
                            (1.4 + 2e-3, tab.qa[-1], tab.qa_dot[-1], 2)):
        code2, held = c.step(t, qa, qd)
        assert code2 == want and np.array_equal(held, tau), (t, code2, held, tau)
        assert c.diagnostics()[6] == 4                       # branch "held"
    assert c.step(1.4, tab.qa[-1], tab.qa_dot[-1])[0] == 0    # the last sample is inside


def test_extreme_readings_never_give_nan_or_inf(lib):
    """Seeded readings from 1e-300 to 1e300 (and huge times) on every law and both
    estimators: each step returns a finite torque, or a code > 0 with the previous torque."""
    rng = np.random.default_rng(13)
    for law, est in (("singular", "desired"), ("singular", "dgm"), ("classic", "dgm"),
                     ("pd", "desired")):
        c, tab = _controller(lib, law=law, est=est)
        held = np.zeros(2)
        for i in range(300):
            k = int(rng.integers(0, 1401))
            scale = 10.0 ** rng.uniform(-300, 300)
            qa = tab.qa[k] + rng.choice([0.0, 1.0]) * scale * rng.normal(size=2)
            qd = tab.qa_dot[k] + rng.choice([0.0, 1.0]) * scale * rng.normal(size=2)
            t = k / RATE if rng.random() < 0.9 else rng.choice([1e300, -1e300, 1.5, -0.5])
            code, tau = c.step(t, qa, qd)
            assert np.all(np.isfinite(tau)), (law, est, t, qa, qd, tau)
            if code > 0:
                assert np.array_equal(tau, held)
            else:
                assert code == 0
                held = tau


def test_backend_c_refuses_or_holds_like_numpy(lib):
    entry, m, ref, t, tab = case("paper-table2")
    raising = make("singular", m, ref, "c")
    with pytest.raises(InputError, match="qa"):
        raising.step(0.1, [np.nan, 0.0], [0.0, 0.0])
    holding = make("singular", m, ref, "c", on_bad_input="hold")
    tau = holding.step(0.1, tab.qa[100], tab.qa_dot[100])
    tau2, d = holding.step_diag(0.101, [0.0, np.inf], [0.0, 0.0])
    assert np.array_equal(tau, tau2) and d.branch == "hold" and d.flags & 1


def _file(lib):
    entry, m, ref, t, tab = case("paper-table2")
    ctrl = make("singular", m, ref, "numpy")
    return F.encode(controller_data(ctrl), RATE, t[0], F.table_rows(tab))


def _recrc(b):
    b = bytearray(b)
    b[-4:] = struct.pack("<I", zlib.crc32(bytes(b[:-4])) & 0xFFFFFFFF)
    return bytes(b)


def test_pkm_open_refuses_bad_files_with_a_message(lib, tmp_path):
    good = _file(lib)
    p = tmp_path / "c.pkm"
    p.write_bytes(good)
    CController(lib, path=p).close()
    ver = bytearray(good)
    ver[8:12] = struct.pack("<I", 2)
    key = bytearray(good)
    key[56:60] = b"dead"
    half, big = bytearray(good), bytearray(good)          # the angle mask of x (n = 2 here)
    half[200:208], big[200:208] = struct.pack("<d", 0.5), struct.pack("<d", 4.0)
    cases = {"missing": (None, "cannot be opened"),
             "truncated": (good[:-100], "truncated"),
             "corrupted": (good[:3000] + bytes([good[3000] ^ 1]) + good[3001:], "corrupted"),
             "version": (bytes(ver), "version 2"),
             "magic": (b"NOTAPKM!" + good[8:], "PKMCTRL"),
             "key": (_recrc(key), "model key"),
             "angles not an integer": (_recrc(half), "angle mask"),
             "angles beyond 2^n": (_recrc(big), "angle mask")}
    for name, (data, msg) in cases.items():
        q = tmp_path / f"{name}.pkm"
        if data is not None:
            q.write_bytes(data)
        with pytest.raises(InputError, match=msg):
            CController(lib, path=q)
    assert F.decode(good)["rows"].shape == (1401, 18)     # 6 n + 3 n_d
    assert F.decode(good)["angles"] == 0                   # the five-bar's x: (x, y) in m
    with pytest.raises(F.FileError, match="corrupted"):
        F.decode(cases["corrupted"][0])


def test_two_controllers_in_one_process_are_independent(lib):
    """Interleaved steps of two dgm controllers (state: the previous estimate) give each the
    torques it gives alone."""
    c1, tab = _controller(lib, est="dgm")
    c2, _ = _controller(lib, est="dgm")
    alone, _ = _controller(lib, est="dgm")
    for k in range(0, 400, 3):
        t = k / RATE
        a = c1.step(t, tab.qa[k], tab.qa_dot[k])[1]
        c2.step(t, tab.qa[-1 - k], tab.qa_dot[-1 - k])           # another motion
        assert np.array_equal(a, alone.step(t, tab.qa[k], tab.qa_dot[k])[1])


def test_ctypes_and_cffi_bindings_give_the_same_steps(lib):
    """The step through ctypes (the fallback) equals the step through cffi (when installed)."""
    import copy
    c_fast, tab = _controller(lib)
    plain = copy.copy(lib)
    plain.fast = None
    c_plain = CController(plain, data=_file(lib))
    assert c_plain.binding == "ctypes"
    for k in range(0, 1401, 50):
        a, b = c_fast.step(k / RATE, tab.qa[k], tab.qa_dot[k]), c_plain.step(k / RATE, tab.qa[k],
                                                                             tab.qa_dot[k])
        assert a[0] == b[0] == 0 and np.array_equal(a[1], b[1])


def test_no_compiler_is_said_clearly(monkeypatch):
    """No C compiler: find_compiler says what to install; a controller asked for the compiled
    step refuses with that message, and the default falls back to numpy, said once in a
    RuntimeWarning (and runs: the numpy torques)."""
    import pkmcross.control.compiled as CC
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setattr(B.shutil, "which", lambda name: None)
    with pytest.raises(B.CompilerMissing, match="C99 compiler"):
        B.find_compiler()
    entry, m, ref, t, tab = case("paper-table2")
    for b in ("c", "compiled"):
        with pytest.raises(B.CompilerMissing, match="C99 compiler"):
            make("singular", m, ref, b)
    monkeypatch.setattr(CC, "_warned", [])
    with pytest.warns(RuntimeWarning, match="C99 compiler.*run on numpy"):
        ctrl = make("singular", m, ref, None)
    assert ctrl.backend == "numpy" and ctrl._fast is None
    q, qd, _ = ref.joint(0.3)
    np.testing.assert_array_equal(ctrl.step(0.3, q, qd),
                                  make("singular", m, ref, "numpy").step(0.3, q, qd))


# ------------------------------------------------------------------ export, make, malloc
_WRAP = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include "pkmcross.h"
static long calls;
void *__real_malloc(size_t); void *__real_calloc(size_t, size_t);
void *__real_realloc(void *, size_t); void __real_free(void *);
void *__wrap_malloc(size_t n) { calls++; return __real_malloc(n); }
void *__wrap_calloc(size_t a, size_t b) { calls++; return __real_calloc(a, b); }
void *__wrap_realloc(void *p, size_t n) { calls++; return __real_realloc(p, n); }
void __wrap_free(void *p) { calls++; __real_free(p); }
int main(int argc, char **argv) {
    char err[256];
    pkm_controller *c = pkm_open(argv[1], err, sizeof err);
    if (!c) { printf("open failed %s\n", err); return 1; }
    long after_open = calls;
    double qa[2] = {1.8, 1.3}, qd[2] = {0.1, -0.2}, tau[2], bad[2] = {NAN, 0};
    int codes = 0;
    for (int k = 0; k < 3000; k++) {
        double t = k * 0.0005;                            /* on and off the grid */
        codes += pkm_step(c, t, k % 97 ? qa : bad, qd, tau) != 0;
    }
    pkm_reset(c);
    long steps = calls - after_open;
    pkm_close(c);
    printf("%ld %ld %d\n", after_open, steps, codes);
    return 0;
}
"""


_CPP = r"""
#include "pkmcross.h"
#include <cstdio>
int main(int, char **argv) {
    char err[256];
    pkm_controller *a = pkm_open(argv[1], err, sizeof err), *b = pkm_open(argv[1], err, sizeof err);
    double qa[2] = {1.8, 1.3}, qd[2] = {0, 0}, ta[2], tb[2];
    int ra = pkm_step(a, 0.5, qa, qd, ta), rb = pkm_step(b, 0.5, qa, qd, tb);
    std::printf("%d %d %.17g %.17g\n", ra, rb, ta[0], tb[0]);
    pkm_close(a);
    pkm_close(b);
}
"""


def test_export_builds_with_make_runs_and_allocates_nothing_after_open(lib, tmp_path):
    entry, m, ref, t, tab = case("paper-table2")
    ctrl = make("singular", m, ref, "numpy", estimator="dgm")
    t0, rows, tt = t[0], F.table_rows(tab), t
    run = run_text(tt[:200], tab.qa[:200], tab.qa_dot[:200])
    out = write_export(tmp_path / "exp", controller_data(ctrl), RATE, t0, rows, run=run)
    for f in ("include/pkmcross.h", "src/pkm_model_five_bar.c", "Makefile", "CMakeLists.txt",
              "controller.pkm", "examples/rt_loop.c", "examples/run.txt", "export.json"):
        assert (out / f).is_file(), f
    cc = B.find_compiler()
    # the Makefile's own flags (-O2 -Wall -Wextra: what a user's `make` runs; -O2 is where gcc
    # warns of possibly uninitialised arrays)
    r = subprocess.run(["make", "-C", str(out), f"CC={cc}"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "warning" not in r.stderr, r.stderr          # -Wall -Wextra clean
    assert (out / "libpkmcross.a").is_file() and (out / "libpkmcross.so").is_file()
    r = subprocess.run([str(out / "examples/rt_loop"), str(out / "controller.pkm"),
                        str(out / "examples/run.txt"), "300", "5000"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "p99.9" in r.stdout and "deadline misses" in r.stdout
    (tmp_path / "wrap.c").write_text(_WRAP)
    exe = tmp_path / "wrap"
    r = subprocess.run([cc, "-std=c99", "-O1", "-I", str(out / "include"), str(tmp_path / "wrap.c"),
                        str(out / "libpkmcross.a"), "-lm", "-o", str(exe),
                        "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc,--wrap=free"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    after_open, steps, refused = map(int, subprocess.run(
        [str(exe), str(out / "controller.pkm")], capture_output=True, text=True,
        check=True).stdout.split())
    assert after_open >= 1            # the counter counts: pkm_open allocates
    assert steps == 0                 # 3000 steps (dgm, on/off grid, bad readings), reset
    assert refused >= 3000 // 97      # the NaN readings were refused
    # usable from C++ (extern "C"), two controllers in one program
    cxx = next((c for c in ("c++", "g++", "clang++") if B.shutil.which(c)), None)
    if cxx:
        (tmp_path / "use.cpp").write_text(_CPP)
        r = subprocess.run([cxx, "-std=c++11", "-O0", "-I", str(out / "include"),
                            str(tmp_path / "use.cpp"), str(out / "libpkmcross.a"), "-lm", "-o",
                            str(tmp_path / "use")], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        ra, rb, ta, tb = subprocess.run([str(tmp_path / "use"), str(out / "controller.pkm")],
                                        capture_output=True, text=True,
                                        check=True).stdout.split()
        assert ra == rb == "0" and ta == tb
    # a second export onto the first replaces it whole; a foreign directory is refused
    write_export(out, controller_data(ctrl), RATE, t0, rows)
    assert not (out / "examples/run.txt").exists()
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="no pkmcross export.json"):
        write_export(tmp_path / "foreign", controller_data(ctrl), RATE, t0, rows)


def test_cli_refuses_bad_flags_before_writing(tmp_path):
    from pkmcross.cli import main
    (tmp_path / "afile").write_text("x")
    for argv, msg in ((["--rate", "0"], "--rate"), (["--eps", "0.7"], "--eps"),
                      (["--cycles", "5"], "--rt-check"), (["--preset", "nope"], "--preset")):
        out = tmp_path / "x"
        assert main(["export", *argv, "--out", str(out)]) == 2
        assert not out.exists(), argv
    assert main(["export", "--out", str(tmp_path / "afile")]) == 2


@pytest.mark.parametrize("preset,est", [("paper-table2", "dgm"), ("lpjts-demo", "desired"),
                                        ("rpr-crossing", "desired")])
def test_the_compiled_loop_runs_the_c_step(lib, kernels, preset, est):
    """simulate() with a backend="c" controller and a compiled plant runs the compiled loop,
    which calls the C step through its address (it used to fail there): the same run as the
    interpreted loop with the same C step (every record, to 1e-12); ``backend="compiled"``
    and the default run the same step. (The compiled loop against the interpreted loop with
    the numpy controller: tests/test_compiled.py::test_compiled_loop_equals_python_loop.)"""
    from pkmcross.experiments.cases import TRIAL_SENSOR
    from pkmcross.simulation import simulate
    entry, m, ref, t, tab = case(preset)
    plant = entry.plant("kkt", m)
    ctrl = make("singular", m, ref, "c", estimator=est)
    rc = simulate(plant, ctrl, ref, sensor=TRIAL_SENSOR, rng=3)
    assert (rc.config["loop"], rc.config["backend"], rc.status) == ("compiled", "c", "ok")
    rp = simulate(plant, ctrl, ref, sensor=TRIAL_SENSOR, rng=3, loop="python")
    assert rp.config["loop"] == "python" and rp.n_valid == rc.n_valid == len(rc.t)
    for name in ("qa", "tau_cmd", "x_est", "sigma", "sigma_p", "inv_kappa_A", "inv_kappa_Jd",
                 "criterion_residual"):
        a, b = getattr(rc, name), getattr(rp, name)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * max(np.abs(b).max(), 1e-300),
                                   err_msg=name)
    np.testing.assert_array_equal(rc.ctrl_flags, rp.ctrl_flags)
    # backend="compiled" and the default are the same C step (the numba controller kernels
    # were retired): the same run, bit for bit
    for b in ("compiled", None):
        rn = simulate(plant, make("singular", m, ref, b, estimator=est), ref,
                      sensor=TRIAL_SENSOR, rng=3)
        assert rn.config["backend"] == "c"
        np.testing.assert_array_equal(rn.tau_cmd, rc.tau_cmd)
        np.testing.assert_array_equal(rc.ctrl_flags, rn.ctrl_flags)


def test_lqr_backend_c_runs_the_closed_loop_with_the_numpy_torques(kernels):
    """SingularityLQR(backend="c"): the C library's online step on the LQR's own tables, in
    the closed loop of the paper's round trip (the python loop, on the LQR's grid): both
    crossings, the numpy backend's torques to RTOL (see below). At 500 Hz: two LQR designs
    of half the samples; with backend="c" the design itself steps the C library (no numba
    controller kernel is needed for it)."""
    from pkmcross.control.lqr import SingularityLQR
    from pkmcross.experiments.cases import ExperimentConfig, make_plant
    from pkmcross.simulation import simulate
    entry, m, ref, t, tab = case("paper-table2")
    runs = {}
    for b in ("numpy", "c"):
        ctrl = SingularityLQR(m, ref, rate_hz=500.0, backend=b)
        assert ctrl.backend == b
        assert (type(ctrl._fast).__name__ == "CStep") == (b == "c")    # C steps, no fallback
        runs[b] = simulate(make_plant(m, ExperimentConfig()), ctrl, ref, rate_hz=500.0,
                           loop="python")
    a, c = runs["numpy"], runs["c"]
    assert c.status == "ok" and all(x["success"] for x in c.metrics["crossings"])
    assert a.n_valid == c.n_valid
    # RTOL (1e-10) of max |τ|: the offline design's SingularityCTC steps in C with backend="c"
    # (numba with "numpy"): the two designs' ū differ by 2.2e-11 relative (two backward-stable
    # evaluations, the feedforward's own rounding), and so do the closed loops' torques:
    # 5.6e-11 N·m, 2.3e-11 relative, measured (1e-12 held while both designs stepped numba)
    np.testing.assert_allclose(c.tau_cmd[:c.n_valid], a.tau_cmd[:a.n_valid], rtol=0,
                               atol=RTOL * np.abs(a.tau_cmd[:a.n_valid]).max())


_RT_LINES = {  # rt_loop's report lines: name → (pattern, number of figures)
    "cycles": (r"^cycles (\d+) at ([\d.]+) Hz \(period ([\d.]+) us\)$", 3),
    "latency": (r"^step latency us: p50 (\S+)  p99 (\S+)  p99\.9 (\S+)  max (\S+)$", 4),
    "jitter": (r"^period jitter us \(wake-up - scheduled\): p50 (\S+)  p99 (\S+)  p99\.9 (\S+)"
               r"  max (\S+)$", 4),
    "misses": (r"^deadline misses (\d+) of (\d+) \(([\d.]+) %\); refused steps (\d+)$", 4)}


def test_rt_check_builds_and_runs_the_loop_with_finite_percentiles(lib, tmp_path, capsys):
    """What ``pkmcross export --rt-check`` runs after the export (``cli.export.rt_check``):
    the export built with make and examples/rt_loop run for 2,000 periods at 1 kHz (2 s of
    sleeping) on a recorded run (here the reference's first 300 samples, not the command's
    closed-loop recording: 30 s of a test); every figure it prints parses and is finite, the
    percentiles are ordered, and no step was refused. Not a timing target (a shared
    machine): the figures' values are not checked."""
    import re
    from pkmcross.cli.export import rt_check
    entry, m, ref, t, tab = case("paper-table2")
    ctrl = make("singular", m, ref, "numpy")
    out = write_export(tmp_path / "rt", controller_data(ctrl), RATE, t[0], F.table_rows(tab),
                       run=run_text(t[:300], tab.qa[:300], tab.qa_dot[:300]))
    printed = rt_check(out, 2000)
    text = capsys.readouterr().out
    assert text == printed                 # what it returns is what it printed
    got = {}
    for name, (pat, k) in _RT_LINES.items():
        m = re.search(pat, text, re.MULTILINE)
        assert m, (name, text)
        got[name] = [float(g) for g in m.groups()]
        assert len(got[name]) == k and all(np.isfinite(got[name])), (name, got[name])
    assert got["cycles"][:2] == [2000.0, 1000.0]
    for name in ("latency", "jitter"):
        p50, p99, p999, mx = got[name]
        assert 0 <= p50 <= p99 <= p999 <= mx, (name, got[name])
    misses, cycles, pct, refused = got["misses"]
    assert cycles == 2000 and 0 <= misses <= cycles and refused == 0
    assert pct == pytest.approx(100 * misses / cycles, abs=1e-4)


def _numba_steps(fs, fd, fe, h, t, qa, qad, rows, taus, codes, diags, xs):
    """The C step, diagnostics and estimate of every row, called from nopython code."""
    n = qa.shape[1]
    tau, dg, x, xd = np.empty(n), np.empty(diags.shape[1]), np.empty(n), np.empty(n)
    for k in range(t.shape[0]):
        codes[k] = c_step(fs, h, t[k], qa[k], qad[k], rows[k], tau)
        c_diagnostics(fd, h, dg)
        c_estimate(fe, h, x, xd)
        taus[k], diags[k], xs[k, :n], xs[k, n:] = tau, dg, x, xd


def test_the_c_step_called_from_numba_equals_the_binding(lib):
    """pkmcross.deploy.call_nb (the C step called by address from nopython code, as
    benchmarks/bench_cloop.py does): the torques, codes, diagnostics and estimates of
    pkm_step_desired / pkm_diagnostics / pkm_estimate are those of the ctypes/cffi binding's
    calls on the same controller state (dgm: the estimator's history matters), bit for bit;
    a NaN reading is refused with the binding's code; and the kernel that calls them is
    cached on disk (numba says when it cannot: "Cannot cache ... dynamic globals")."""
    import warnings

    import numba as nb
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run = nb.njit(cache=True)(_numba_steps)
        _run_steps(lib, run)
    assert not [w for w in caught if "cache" in str(w.message).lower()], \
        [str(w.message) for w in caught]


def _run_steps(lib, run):
    entry, m, ref, t, tab = case("paper-table2")
    rows = np.ascontiguousarray(F.table_rows(tab)[280:420])
    tt = np.ascontiguousarray(t[280:420])
    rng = np.random.default_rng(3)
    qa = tab.qa[280:420] + rng.normal(0, 1e-4, (140, 2))
    qad = tab.qa_dot[280:420] + rng.normal(0, 1e-3, (140, 2))
    qa[70] = np.nan
    a, b = (_controller(lib, est="dgm")[0] for _ in range(2))
    N = len(tt)
    taus, codes = np.zeros((N, 2)), np.zeros(N, np.int64)
    diags, xs = np.zeros((N, N_DIAG)), np.zeros((N, 4))
    run(*addresses(lib.lib), a._h.value, tt, qa, qad, rows, taus, codes, diags, xs)
    for k in range(N):
        code, tau = b.step_desired(tt[k], qa[k], qad[k], rows[k])
        assert code == codes[k] and np.array_equal(tau, taus[k]), k
        assert np.array_equal(b.diagnostics(), diags[k]), k
        assert np.array_equal(np.concatenate(b.estimate()), xs[k]), k
    assert codes[70] == 1 and (codes == 0).sum() == N - 1


def test_dgm_c_follows_the_3rpr_orientation_modulo_2pi(lib):
    """The 3-RPR's platform angle φ (x[2], unit rad: bit 2 of the file's angle mask) is
    followed modulo 2π by the C DGM estimator, as by the robot's own DGM. rpr-crossing at
    1 kHz, readings = reference + seeded noise (1e-4, 1e-3): at sample 487 Newton lands on
    the pose with φ + 2π; unwrapped, the prediction (the line through the last two estimates)
    then moved φ by 2π a period and, from φ ≈ 19 rad on, Newton's step tolerance was below
    φ's rounding: 1,104 of 1,601 samples flagged, φ = 7,000 rad at the end (measured before
    the fix). Now: φ stays in (−π, π] (the preset's φ spans [−0.1, 0.9] rad) and at most
    MAX_FLAGGED samples are projected (87 measured with the shared DGM rule, numpy's oracle
    flagging the same 87; 8 with C's former generic projection, 1,104 unwrapped)."""
    entry, m, ref, t, tab = case("rpr-crossing")
    cc = make("singular", m, ref, "c", estimator="dgm")
    assert cc._fast.data.angles == 0b100
    cc.prepare(RATE)
    rng = np.random.default_rng(0)
    qa = tab.qa + rng.normal(0, 1e-4, tab.qa.shape)
    qad = tab.qa_dot + rng.normal(0, 1e-3, tab.qa.shape)
    res = [cc.step_diag(t[k], qa[k], qad[k]) for k in range(len(t))]
    phi = np.array([d.x_est[2] for _, d in res])
    flagged = sum(bool(d.flags) for _, d in res)
    assert np.all(np.isfinite([tau for tau, _ in res]))
    assert np.abs(phi).max() < np.pi, np.abs(phi).max()
    assert flagged <= MAX_FLAGGED, flagged


#: projected samples allowed on the noisy rpr-crossing run: 87 measured with the shared DGM rule
#: (numpy's estimator flags the same 87: after the second crossing the estimate, numpy's and
#: C's alike, follows another assembly mode, and from 1.40 s on its readings fall outside that
#: branch's assemblable set); 1,104 with φ unwrapped
MAX_FLAGGED = 120
