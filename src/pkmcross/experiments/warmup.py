"""Compile every kernel once: ``python -m pkmcross.experiments.warmup``.

The numba kernels are cached on disk (next to the sources, or in ``NUMBA_CACHE_DIR``) and the
controllers' C library in its own cache (:mod:`pkmcross.deploy.build`), so the compilation
is paid by the first process that needs them; this module pays it up front, for every
mechanism, controller, estimator, plant and loop, through the public API (so the compiled
signatures are exactly the ones later calls use). The test suite runs it in the background
on the second core while the numpy-only tests run.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.core import linalg_nb as la
from pkmcross.core.kernel_cache import STAMP_DIR, sources_hash
from pkmcross.experiments.cases import CASES, ExperimentConfig, run_case
from pkmcross.model import FiveBar, FiveBarDyad
from pkmcross.model import forward_nb as PK
from pkmcross.model import mechanism_nb as mk
from pkmcross.observer.observer import ModeObserver
from pkmcross.plants import KKTFiveBar, KKTPlant
from pkmcross.reference import crossing_nb as RK
from pkmcross.reference import lpjts_demo, paper_table2
from pkmcross.simulation import SensorModel, simulate
from pkmcross.simulation import loop_nb as SK

__all__ = ["compile_all"]


def _runs():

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
    for mech, r, kind in ((fb, ref, "type2"), (dy, dref, "lpjts")):
        yield lambda mech=mech, r=r, kind=kind: simulate(
            KKTPlant(mech), SingularityCTC(mech, r, 900, 60), r, sensor=sensor, t_end=0.06,
            rng=0, observer=ModeObserver(mech, 1000.0, kind=kind, noise_std=3e-5))
    yield from _case_runs()


def _direct_calls():
    """The low-level kernels called from Python (by tests and the plants' helpers)."""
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
    mech = mech if mech is not None else FiveBar.ls2n()
    return mech.igm(np.array([0.0, 0.14]), mech.working_mode_default)


def _case_runs():
    """Every registered robot's case with its singularity-robust controller: its model's
    kernels, its plant's and its reference's, in the signatures its commands use."""
    return [lambda case=case: run_case(ExperimentConfig(case=case, rate_hz=1000.0),
                                       ("singular",))
            for case, c in CASES.items() if mk.spec(c.model()) is not None]   # has kernels


# ---- the first run of a command: only its kernels, on both cores ------------------------
#
# numba compiles a kernel the first time it is called and caches it on disk; a kernel that
# another kernel calls is looked up in that cache before it is compiled. So a second process
# can compile some of the callees of the loop's kernel while this one compiles others: when
# this process reaches them they are loaded, not compiled again. The controllers' step is the
# C library's (built by the system C compiler in its own process, a few seconds). The split,
# by measured compile times (a fresh cache, 2 cores): the observer is the longest part, its
# pairwise fits a third of it; this process compiles the C library and those fits, then the
# reference sampling and the loop; the side process the plant's RK4, then — once the fits
# are cached — the rest of the observer.

#: what the first run's compilation takes, said on screen before it starts (measured with
#: ``benchmarks/bench_first_run.py`` on a 2-core machine of the project's kind: 60.8 s for the
#: whole first ``pkmcross reproduce`` on an hour when the release before the numba controller
#: kernels' retirement took 92.8 s; that release's fresh clone had had its kernels ready in
#: 41–49 s at quiet hours and 95 s on a slow one)
FIRST_RUN_ESTIMATE = "about a minute on 2 cores, more on a loaded machine"


def kernels_ready() -> bool:
    """Whether the kernels of a five-bar run are in numba's on-disk cache (cheap: looks for
    their index files; False when that cannot be told)."""
    try:
        for d in (SK.run_loop, RK.sample_rows):
            path = d._cache._cache_file._index_path          # numba's index of the entries
            if not os.path.exists(path):
                return False
        return True
    except Exception:                        # pragma: no cover - another numba layout
        return False


def _five_bar_state():
    fb = FiveBar.ls2n()
    ref = paper_table2(fb)
    mid, p = mk.spec(fb)
    return fb, ref, mid, p


def _side_part(stage_done=lambda: None, wait_main=lambda: None):
    """In the second process: the plant's RK4 (a callee of the loop); then, once this one has
    compiled the observer's fits (``wait_main``), the rest of the observer."""
    fb, ref, _, _ = _five_bar_state()
    n = fb.n_dof
    x, _, _ = ref.cartesian(0.3)
    q, _, _ = ref.joint(0.3)
    plant = KKTFiveBar(fb)
    z = plant.initial_state(x, q)
    plant.step(z, np.zeros(n), 1e-3)
    stage_done()
    wait_main()
    obs = ModeObserver(fb, 1000.0, kind="type2", noise_std=3e-5)
    for k in range(60):
        qa, qad, _ = ref.joint(k * 1e-3)
        obs.update(k * 1e-3, qa, qad, np.zeros(n))


def _main_first(wait=lambda: None, release=lambda: None):
    """In this process, while the side part runs: the controllers' C library (built once,
    by the C compiler), the observer's fits (its pairwise comparison and the Gauss–Newton fit
    under it; then ``release`` lets the side compile the rest of the observer, which calls
    them), the reference sampling; then the side's RK4."""
    fb, ref, _, _ = _five_bar_state()
    SingularityCTC(fb, ref, 900, 60)          # builds the C library (a no-op once cached)
    ModeObserver(fb, 1000.0, kind="type2", noise_std=3e-5).pairwise_llr()
    release()
    ref.tabulate(np.linspace(0.0, 0.01, 11))
    wait()


def _main_rest():
    """The step of every controller and the closed loop (their callees now cached)."""
    fb, ref, _, _ = _five_bar_state()
    for ctrl in (SingularityCTC(fb, ref, 900, 60), ClassicalCTC(fb, ref, 900, 60),
                 PDFriction(fb, ref, 12.0, 0.8)):
        simulate(KKTFiveBar(fb), ctrl, ref, t_end=0.01)


def prepare_first_run(timeout_s: float = 600.0) -> float:
    """Compile the kernels of a five-bar run on two processes (see above); returns seconds.
    Nothing depends on the second process: if it fails or is slow, this one compiles what it
    has not."""
    import subprocess
    t0 = time.perf_counter()
    side = None
    try:
        side = subprocess.Popen([sys.executable, "-c", "from pkmcross.experiments.warmup import _side_main; "
                                 "_side_main()"], stdout=subprocess.PIPE,
                                stdin=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    except OSError:                          # pragma: no cover - no second process here
        side = None

    def wait():                              # the side's next stage (or its end)
        if side is not None:
            side.stdout.readline()

    def release():                           # the side may go on (the fits are cached)
        if side is not None:
            try:
                side.stdin.write("go\n")
                side.stdin.flush()
            except OSError:                  # pragma: no cover - the side has gone
                pass

    try:
        _main_first(wait, release)
        _main_rest()
        if side is not None:
            side.wait(timeout=timeout_s)
    finally:
        if side is not None:
            if side.poll() is None:
                side.kill()
                side.wait()
            side.stdout.close()
            side.stdin.close()
    return time.perf_counter() - t0


def _side_main():                            # pragma: no cover - runs in the side process
    np.seterr(all="ignore")
    _side_part(lambda: print("stage", flush=True), sys.stdin.readline)
    print("done", flush=True)


def _all_stamp():
    """(path, value) of the mark that :func:`compile_all` finished for these kernel sources,
    this numba and this cache location."""
    import numba

    value = (f"{sources_hash()} numba {numba.__version__} python {sys.version_info[:2]} "
             f"cache {os.environ.get('NUMBA_CACHE_DIR', '')}")
    return STAMP_DIR / "pkmcross-all-compiled", value


def all_compiled() -> bool:
    """Whether :func:`compile_all` has run to the end for the current kernel sources (and
    the loop's kernels are still in the cache): then there is nothing left to compile."""
    path, value = _all_stamp()
    try:
        return path.read_text() == value and kernels_ready()
    except OSError:
        return False


def compile_all(verbose: bool = False) -> float:
    """Trigger the compilation (or the cache load) of every kernel; returns seconds."""
    t0 = time.perf_counter()
    for run in _runs():
        run()
        if verbose:
            print(f"  {time.perf_counter() - t0:6.1f} s", file=sys.stderr)
    path, value = _all_stamp()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(value)
    except OSError:                          # a read-only install: nothing to remember
        pass
    return time.perf_counter() - t0


def main(argv=None) -> int:
    dt = compile_all(verbose="-v" in (argv or sys.argv[1:]))
    print(f"pkmcross kernels ready in {dt:.1f} s")
    return 0


if __name__ == "__main__":  # pragma: no cover
    np.seterr(all="ignore")
    sys.exit(main())
