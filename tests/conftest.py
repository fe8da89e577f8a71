import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import tempfile

# One BLAS thread per test process (before numpy is first imported; a value the user set is
# kept): the two xdist workers already fill both cores, and OpenBLAS's second thread per
# worker only spins beside them — 11 % of CPU (user + sys) on four of the slower test files,
# medians of 4 paired runs (farm-bench). The results do not depend on it (issue 20, item 2).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# PYTHONDONTWRITEBYTECODE=1 (set on some machines of this kind) makes every xdist worker
# parse and assertion-rewrite all test modules anew (~2.7 s of CPU per worker, issue 20);
# the rewritten modules are then cached outside the source tree, which such a setting keeps
# clean (Python's own sys.pycache_prefix, honoured by pytest's rewriting). The processes the
# tests start (the CLI's signal tests, campaign drivers and their Dask workers, a second
# planner) inherit the same cache through PYTHONPYCACHEPREFIX: each of them otherwise
# compiled every pkmcross module it imports from source again (~0.3 s of CPU a process,
# measured on `import pkmcross.experiments.warmup, pkmcross.cli.reproduce`).
if sys.dont_write_bytecode and not sys.pycache_prefix:
    sys.pycache_prefix = os.path.join(tempfile.gettempdir(), "pkmcross-test-pycache")
    sys.dont_write_bytecode = False
    os.environ["PYTHONPYCACHEPREFIX"] = sys.pycache_prefix
    os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

import matplotlib  # noqa: E402
import pytest  # noqa: E402

matplotlib.use("Agg")
sys.path.insert(0, str(Path(__file__).parent))

# The numba kernels are compiled once and cached on disk. On a cold cache (a fresh clone)
# the compilation runs in one background process while the tests that use only the numpy
# path run; tests that need the kernels ask for the ``kernels`` fixture, run last, and wait
# for it. With pytest-xdist (``-n``) the controlling process starts that one compilation
# and the workers wait for the exit status it writes to ``.pytest_warmup.rc``.
_WARMUP = {}
_WORKER = os.environ.get("PYTEST_XDIST_WORKER")
_WARMUP_SCRIPT = (
    "import sys, pathlib\n"
    "from pkmcross.experiments.warmup import compile_all\n"
    "rc = 1\n"
    "try:\n"
    "    print(f'compiled in {compile_all():.1f} s', flush=True)\n"
    "    rc = 0\n"
    "finally:\n"
    "    pathlib.Path(sys.argv[1]).write_text(str(rc))\n")


def _rc_file(config) -> Path:
    return Path(config.rootpath) / ".pytest_warmup.rc"


# NUMBA_DISABLE_JIT=1 runs the kernels as plain Python: the tests that need them are then
# skipped (they would take hours), the others — the numpy oracle — run (issue 20: shaking out
# what depends on the last bits of a compiled result).
_NO_JIT = os.environ.get("NUMBA_DISABLE_JIT", "0") not in ("", "0")
# the suite compiles the kernels in its own background process (above): the commands it runs
# do not also prepare them on two processes (`pkmcross reproduce` does on a cold cache)
os.environ.setdefault("PKMCROSS_NO_PREPARE", "1")

# The tests that send SIGINT to a command model Ctrl-C at a terminal, to a foreground job. A
# suite started as a background job (`cmd &` in a script, some CI runners) has SIGINT
# ignored, and an ignored signal stays ignored across exec: the commands would then — rightly,
# as any Unix program — ignore the test's SIGINT, and those tests fail (issue 20: both failed
# in a background run, passed in the foreground). A handled signal is reset to the default at
# exec, so catching it here gives the commands the foreground job's disposition.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


def pytest_sessionstart(session):
    if os.environ.get("PKMCROSS_NO_WARMUP") or _WORKER or _NO_JIT:
        return
    rc = _rc_file(session.config)
    rc.unlink(missing_ok=True)
    from pkmcross.experiments.warmup import all_compiled
    if all_compiled():                       # a warm cache: no process to start (~6 s of CPU)
        rc.write_text("0")
        return
    log = open(Path(session.config.rootpath) / ".pytest_warmup.log", "w")
    _WARMUP["proc"] = subprocess.Popen([sys.executable, "-c", _WARMUP_SCRIPT, str(rc)],
                                       stdout=log, stderr=subprocess.STDOUT)
    _WARMUP["log"] = log
    _WARMUP["t0"] = time.perf_counter()


def pytest_sessionfinish(session, exitstatus):
    proc = _WARMUP.get("proc")
    if proc is not None and proc.poll() is None:
        proc.terminate()
        proc.wait(timeout=30)
    if "log" in _WARMUP:
        _WARMUP["log"].close()


def pytest_collection_modifyitems(session, config, items):
    """Tests that need compiled kernels run after the others (stable order otherwise)."""
    items.sort(key=lambda it: "kernels" in getattr(it, "fixturenames", ()))


@pytest.fixture(scope="session")
def kernels(request):
    """Wait for the background compilation of the kernels (see module comment)."""
    if _NO_JIT:
        pytest.skip("NUMBA_DISABLE_JIT=1: the compiled kernels are not compiled")
    proc = _WARMUP.get("proc")
    if proc is not None:
        rc = proc.wait(timeout=600)
    elif _WORKER and not os.environ.get("PKMCROSS_NO_WARMUP"):
        path, t0 = _rc_file(request.config), time.perf_counter()
        while not path.exists():
            if time.perf_counter() - t0 > 600:
                raise RuntimeError("the kernels' background compilation did not finish in "
                                   "600 s: see .pytest_warmup.log")
            time.sleep(0.2)
        time.sleep(0.05)                      # the status is written in one small write
        rc = int(path.read_text() or 1)
    else:
        return True
    if rc != 0:
        raise RuntimeError("compiling the kernels failed: see .pytest_warmup.log")
    return True


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    import matplotlib.pyplot as plt
    plt.close("all")
