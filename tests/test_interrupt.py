"""Ctrl-C that Python could not raise where it arrived (issue 20, found by a fresh-clone CI
run): numba compiles a first run's kernels through llvmlite, which calls Python back from C;
a KeyboardInterrupt raised inside such a callback is printed ("Exception ignored ...") and
dropped, and the run went on to finish with exit 0 and its files marked complete. A ctypes
callback drops exceptions the same way: the tests deliver SIGINT inside one."""

from __future__ import annotations

import ctypes
import json
import os
import signal
import time

import pytest

from pkmcross import cli
from pkmcross.core import interrupt
from pkmcross.core.io import RunDirectory


def _sigint_inside_a_callback():
    """Send SIGINT to this process while C code runs a Python callback; returns normally
    when the callback swallowed the KeyboardInterrupt (the case under test)."""
    def body():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)                         # the handler runs here, inside the callback
    cb = ctypes.CFUNCTYPE(None)(body)
    cb()


# the callback's swallowed exception is reported by pytest as unraisable: that is the case
SWALLOWED = pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")


@SWALLOWED
def test_a_swallowed_ctrl_c_is_raised_at_the_next_record(tmp_path):
    with cli._signals_as_interrupt():
        rd = RunDirectory(tmp_path / "run", command="test", requested={},
                          planned=["a.txt"]).open()
        _sigint_inside_a_callback()             # returns: the interrupt was swallowed ...
        assert isinstance(interrupt.pending(), KeyboardInterrupt)
        with pytest.raises(KeyboardInterrupt):   # ... and the run's next record raises it
            rd.stage("simulating")
        assert interrupt.pending() is None
    # without the command's handler a swallowed Ctrl-C is simply lost: nothing is noted
    old = signal.signal(signal.SIGINT, lambda s, f: None)
    try:
        _sigint_inside_a_callback()
        assert interrupt.pending() is None
    finally:
        signal.signal(signal.SIGINT, old)


@SWALLOWED
def test_reproduce_interrupted_inside_a_callback_exits_130_and_marks_the_run(tmp_path,
                                                                              monkeypatch):
    from pkmcross.experiments import cases
    real = cases.run_case

    def run_case(*a, **kw):                     # as if Ctrl-C came while a kernel compiled
        _sigint_inside_a_callback()
        return real(*a, **kw)
    monkeypatch.setattr(cases, "run_case", run_case)
    d = tmp_path / "D"
    rc = cli.main(["reproduce", "--controller", "singular", "--no-gif", "--rate", "10",
                   "--no-observer", "--out", str(d)])
    assert rc == 130
    m = json.loads((d / "manifest.json").read_text())
    assert m["complete"] is False and m["status"] == "interrupted"
    assert interrupt.pending() is None


def test_a_swallowed_ctrl_c_prints_no_traceback_and_other_unraisables_still_report(capfd):
    """The fresh-clone failure of test_sigint_is_one_line_exit_130_and_marks_the_run: Ctrl-C
    while llvmlite's callback ran printed Python's "Exception ignored ... Traceback" under
    the command's one-line message. The noted interrupt is silent; anything else a callback
    drops still reaches the previous hook."""
    import sys
    seen = []
    old = sys.unraisablehook
    sys.unraisablehook = lambda u: seen.append(type(u.exc_value).__name__)
    try:
        with cli._signals_as_interrupt():
            _sigint_inside_a_callback()
            assert isinstance(interrupt.pending(), KeyboardInterrupt)

            def fails():
                raise ZeroDivisionError
            ctypes.CFUNCTYPE(None)(fails)()
        assert seen == ["ZeroDivisionError"]
    finally:
        sys.unraisablehook = old
    assert "KeyboardInterrupt" not in capfd.readouterr().err
