"""The first run's compilation (issue 20): one specialization per kernel, the two-process
preparation compiling exactly what the run itself uses, and the cold-cache test.

The compiled signatures are read from numba's on-disk index of each kernel (one entry per
signature): a kernel compiled twice — a constant argument typed as a literal, or a direct
call of the preparation with other argument types than the loop's — shows as two."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from pkmcross.model import forward_nb as PK
from pkmcross.model import idm_nb as IK
from pkmcross.observer import observer_nb as OK
from pkmcross.reference import crossing_nb as RK
from pkmcross.simulation import loop_nb as SK

#: the kernels the two-process preparation calls directly or relies on being shared (the
#: controllers' step is the C library's: no numba kernel of its own)
SHARED = {"run_loop": SK.run_loop, "rk4": PK.rk4, "sample_rows": RK.sample_rows,
          "classical_factors": IK.classical_factors, "classical_apply": IK.classical_apply,
          "observer _predict": OK._predict, "observer _fit": OK._fit,
          "observer _pairwise": OK._pairwise}


def signatures(dispatcher):
    """The distinct signatures in the kernel's on-disk cache index."""
    try:
        index = dispatcher._cache._cache_file._load_index()
    except Exception as e:               # pragma: no cover - another numba cache layout
        pytest.skip(f"numba's cache index cannot be read here: {e}")
    return {key[0] for key in index}


def test_each_shared_kernel_is_compiled_once(kernels):
    """After the suite's warm-up (every mechanism, controller, loop and the observer): one
    signature each. Before issue 20, the retired controller kernels ``control_step`` and
    ``lqr_step`` had two (tabulation passed ``use_tab`` as the constant False, a literal
    type: 19 s more of a first run), and the observer's ``_predict`` two."""
    counts = {name: len(signatures(d)) for name, d in SHARED.items()}
    assert all(c == 1 for c in counts.values()), counts


def test_the_preparation_calls_the_kernels_with_the_run_s_own_types(kernels):
    """The two-process preparation calls some callees directly (so that the other process
    loads them from the cache instead of compiling them): with the warm cache nothing new is
    compiled, i.e. those calls have the very signatures the step and the loop use."""
    from pkmcross.experiments.warmup import prepare_first_run
    before = {name: signatures(d) for name, d in SHARED.items()}
    prepare_first_run()
    after = {name: signatures(d) for name, d in SHARED.items()}
    assert after == before


def test_cold_cache_is_told_apart_from_a_warm_one(kernels, tmp_path):
    from pkmcross.experiments.warmup import kernels_ready
    assert kernels_ready()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "empty"))
    out = subprocess.run([sys.executable, "-c", "from pkmcross.experiments.warmup import kernels_ready; "
                          "print(kernels_ready())"], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_reproduce_says_it_compiles_on_a_cold_cache(tmp_path, capsys, monkeypatch):
    """On a cold cache reproduce says what it prepares and how long it takes, before it
    simulates (the compilation itself replaced by a stand-in here)."""
    import pkmcross.experiments.cases
    import pkmcross.experiments.warmup as W
    from pkmcross.cli import main
    calls = []
    monkeypatch.delenv("PKMCROSS_NO_PREPARE", raising=False)
    monkeypatch.setattr(W, "kernels_ready", lambda: False)
    monkeypatch.setattr(W, "prepare_first_run", lambda: calls.append(1) or 61.0)

    def stop(*a, **kw):
        raise KeyboardInterrupt
    monkeypatch.setattr(pkmcross.experiments.cases, "run_case", stop)
    d = tmp_path / "run"
    assert main(["reproduce", "--rate", "100", "--no-gif", "--out", str(d)]) == 130
    err = capsys.readouterr().err
    assert calls == [1]
    assert ("compiling the numba kernels on two processes and the controllers' C library "
            f"({W.FIRST_RUN_ESTIMATE}") in err
    assert "kernels ready in 61 s" in err
    assert err.index("kernels ready") < err.index("interrupted")
    # a warm cache: not a word about it
    monkeypatch.setattr(W, "kernels_ready", lambda: True)
    assert main(["reproduce", "--rate", "100", "--no-gif", "--out", str(d)]) == 130
    assert calls == [1] and "compiling" not in capsys.readouterr().err
