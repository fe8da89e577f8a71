"""Compile every numba kernel once: ``python -m pkmcross.warmup``.

The kernels are cached on disk (next to the sources, or in ``NUMBA_CACHE_DIR``), so the
JIT cost is paid by the first process that needs them; this module pays it up front, for
every mechanism, controller, estimator, plant and loop, through the public API (so the
compiled signatures are exactly the ones later calls use). The test suite runs it in the
background on the second core while the numpy-only tests run.
"""

from __future__ import annotations

import sys
import time

import numpy as np

__all__ = ["compile_all"]


def _runs():
    from .control import ClassicalCTC, PDFriction, SingularityCTC
    from .mechanisms import FiveBar, FiveBarDyad
    from .plants import KKTFiveBar, KKTPlant
    from .simulation import SensorModel, simulate
    from .trajectory import lpjts_demo, paper_table2

    fb = FiveBar.ls2n()
    ref = paper_table2(fb)
    heavy = fb.replace(m12=0.02, m22=0.02, c12=0.045, c22=0.045, I12=1.35e-5, I22=1.35e-5)
    dy = FiveBarDyad.lpjts_demo()
    dref = lpjts_demo(dy)
    sensor = SensorModel(counts_per_rev=2**17, noise_std=2e-5, velocity="difference", delay=True)
    short = dict(t_end=0.01, rng=0)
    for est in ("desired", "dgm"):
        yield lambda est=est: simulate(KKTFiveBar(fb), SingularityCTC(fb, ref, 900, 60,
                                       estimator=est, torque_limit=5.0,
                                       overconstraint=[0.1, 0.1]), ref, sensor=sensor,
                                       torque_limit=3.0, **short)
        yield lambda est=est: simulate(KKTFiveBar(fb), ClassicalCTC(fb, ref, 900, 60,
                                       estimator=est), ref, **short)
    yield lambda: simulate(KKTFiveBar(fb), PDFriction(fb, ref, 12.0, 0.8), ref, **short)
    yield lambda: simulate(KKTPlant(heavy), SingularityCTC(heavy, ref, 900, 60), ref, **short)
    for form in ("eq20", "eq24"):
        yield lambda form=form: simulate(KKTPlant(dy), SingularityCTC(dy, dref, 900, 60,
                                         lpjts_form=form, row_scale="matched"), dref, **short)
    # the interpreted loop with the plants stepped by their compiled RK4
    for plant, mech, r in ((KKTFiveBar(fb), fb, ref), (KKTPlant(dy), dy, dref)):
        yield lambda plant=plant, mech=mech, r=r: simulate(
            plant, SingularityCTC(mech, r, 900, 60, backend="numpy"), r, loop="python",
            t_end=0.003)
    yield _direct_calls
    # controller steps called from Python, on and off the control grid
    c = SingularityCTC(fb, ref, 900, 60)
    q, qd, _ = ref.joint(0.3)
    yield lambda: (c.step(0.3, q, qd), c.step_diag(0.3001, q, qd),
                   c.step(0.3, q, qd, ref.sample(0.3)))
    # the assembly-mode observer's kernels: replayed on short compiled runs
    from .control.observer import ModeObserver
    for mech, r, kind in ((fb, ref, "type2"), (dy, dref, "lpjts")):
        yield lambda mech=mech, r=r, kind=kind: simulate(
            KKTPlant(mech), SingularityCTC(mech, r, 900, 60), r, sensor=sensor, t_end=0.06,
            rng=0, observer=ModeObserver(mech, 1000.0, kind=kind, noise_std=3e-5))
    three = _three_rpr_runs()
    if three is not None:
        yield from three


def _direct_calls():
    """The low-level kernels called from Python (by tests and the plants' helpers)."""
    from .mechanisms import FiveBar, FiveBarDyad
    from .mechanisms import kernels as mk
    from .mechanisms.kernels import linalg as la
    from .plants import KKTFiveBar, KKTPlant
    from .plants import kernels as PK
    for shape in ((2, 2), (3, 2), (3, 3), (4, 3)):
        m, n = shape
        M = np.eye(m, n)
        U, s, V = np.empty((m, n)), np.empty(n), np.empty((n, n))
        la.svd(M, U, s, V)
        la.pinv_from_svd(U, s, V, 1e-15, np.empty((n, m)))
        if m == n:
            piv = np.empty(n, np.int64)
            LU = M.copy()
            la.lu_factor(LU, piv)
            la.lu_solve(LU, piv, np.ones(n))
            la.floored_inverse(U, s, V, 1e-12, np.empty((n, n)))
    for mech in (FiveBar.ls2n(), FiveBarDyad.lpjts_demo()):
        mid, p = mk.spec(mech)
        x = np.array([0.0, 0.14])
        qa = mech.igm(x, mech.working_mode_default)
        qd = mech.passive(x, qa)
        z2 = np.zeros(2)
        e = [np.empty(k) for k in ((2, 2), (2, 2), (2, 2), (2, 2), (2, 2), 2, 2)]
        mk.kin(mid, p, x, qa, qd, z2, z2, z2, *e)
        e = [np.empty(k) for k in ((2, 4), 2, (2, 4), 2, (2, 2), 2)]
        mk.dyn(mid, p, x, qa, qd, z2, z2, z2, 0.0, *e)
        mk.friction(mid, p, z2, 0.01, np.empty(2))
        mk.igm(mid, p, x, np.ones(2), np.empty(2))
        mk.closures(mid, p, x, qa, qd, np.empty(2), np.empty(2))
        mk.type2_indicator(mid, p, x, qa)
        mk.lpjts_indicator(mid, p, x, qa, qd)
        mk.passive_nearest(mid, p, x, qa, qd, np.empty(2))
        mk.dgm_consistent(mid, p, qa, x, np.empty(2), np.empty(2))
    for plant in (KKTFiveBar(FiveBar.ls2n()), KKTPlant(FiveBarDyad.lpjts_demo())):
        kind, pp = plant.compiled()
        z = plant.initial_state(np.array([0.0, 0.14]), plant_qa(plant))
        PK.accelerations(kind, pp, z, np.zeros(2), np.empty(len(z) // 2))


def plant_qa(plant):
    mech = getattr(plant, "mech", None)
    from .mechanisms import FiveBar
    mech = mech if mech is not None else FiveBar.ls2n()
    return mech.igm(np.array([0.0, 0.14]), mech.working_mode_default)


def _three_rpr_runs():
    try:
        from .cases import CASES
    except ImportError:  # pragma: no cover
        return None
    if "rpr-crossing" not in CASES:
        return None
    from .cases import ExperimentConfig, run_case
    return [lambda: run_case(ExperimentConfig(case="rpr-crossing", rate_hz=1000.0),
                             ("singular",))]


def compile_all(verbose: bool = False) -> float:
    """Trigger the compilation (or the cache load) of every kernel; returns seconds."""
    t0 = time.perf_counter()
    for run in _runs():
        run()
        if verbose:
            print(f"  {time.perf_counter() - t0:6.1f} s", file=sys.stderr)
    return time.perf_counter() - t0


def main(argv=None) -> int:
    dt = compile_all(verbose="-v" in (argv or sys.argv[1:]))
    print(f"pkmcross kernels ready in {dt:.1f} s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    np.seterr(all="ignore")
    sys.exit(main())
