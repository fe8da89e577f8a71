"""The command-line interface refuses bad input before any work or file, owns its output
directory, writes every file atomically and never lets a partial run pass for a whole one.

Most tests refuse before any simulation. The few full runs use ``--rate 10`` (a run of 15
control samples: the singular controller diverges there, which is irrelevant to the files)
and ``--no-gif``; the SIGINT test runs a real ``python -m pkmcross.cli``, the SIGKILL test
a forked child of the test process (a separate process, killed for real).
The tests that simulate ask for the ``kernels`` fixture (compiled kernels ready, see
conftest).
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from pkmcross.cli import main
from pkmcross.core.io import is_partial

from support import wait_for_stage

FAST = ["--controller", "singular", "--no-gif", "--rate", "10"]
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def cli(capsys, *args):
    """Run ``pkmcross args`` in-process: (status, stdout, stderr)."""
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def snapshot(root: Path) -> dict:
    """Every file and directory under ``root`` (hidden included) with size and content hash."""
    if not root.exists():
        return {}
    snap = {".": "dir" if root.is_dir() else hashlib.sha256(root.read_bytes()).hexdigest()}
    if root.is_dir():
        for dirpath, dirs, files in os.walk(root):
            for d in dirs:
                snap[os.path.relpath(os.path.join(dirpath, d), root)] = "dir"
            for f in files:
                p = Path(dirpath, f)
                snap[os.path.relpath(p, root)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return snap


def assert_refused(rc, err, command, *fragments):
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"pkmcross {command}: error: "), err
    for f in fragments:
        assert f in lines[0], (f, err)


# --- every flag is checked before any work or file ------------------------------------------

REFUSED = [
    # reproduce: the size of the run
    ("reproduce", ["--rate", "1e9"], ["--rate must lie in [10, 100000] Hz", "got 1e+09"]),
    ("reproduce", ["--rate", "1e6"], ["--rate must lie in [10, 100000] Hz", "got 1e+06"]),
    ("reproduce", ["--rate", "5"], ["--rate must lie in [10, 100000] Hz", "got 5"]),
    ("reproduce", ["--rate", "nan"], ["--rate must be a finite number", "got nan"]),
    ("reproduce", ["--rate", "-5"], ["--rate must lie in [10, 100000] Hz", "got -5"]),
    ("reproduce", ["--trials", "1001"], ["--trials must be an integer in [0, 1000]", "got 1001"]),
    ("reproduce", ["--trials", "-1"], ["--trials must be an integer in [0, 1000]", "got -1"]),
    ("reproduce", ["--rate", "100000", "--trials", "20"],
     ["--rate 100000", "20 --trials", "3,360,024 samples", "the limit is 2,000,000"]),
    ("reproduce", ["--case", "lpjts", "--study", "--rate", "100000", "--trials", "4"],
     ["4 controllers + 9 for --study + 4 --trials asks for 17 runs", "the limit is 2,000,000"]),
    # reproduce: values
    ("reproduce", ["--seed", "-1"], ["--seed must be a non-negative integer, got -1"]),
    ("reproduce", ["--seed", "x"], ["--seed: invalid int value: 'x'"]),
    ("reproduce", ["--omega", "0"], ["--omega must lie in (0, 3141.59] rad/s", "got 0"]),
    ("reproduce", ["--omega", "-30"], ["--omega must lie in (0, ", "got -30"]),
    ("reproduce", ["--omega", "inf"], ["--omega must be a finite number", "got inf"]),
    ("reproduce", ["--omega", "40", "--rate", "10"], ["--omega must lie in (0, 31.4159] rad/s"]),
    ("reproduce", ["--torque-limit", "0"], ["--torque-limit must be > 0 N·m", "got 0"]),
    ("reproduce", ["--torque-limit", "-2"], ["--torque-limit must be > 0 N·m", "got -2"]),
    ("reproduce", ["--true-m3-scale", "0"], ["--true-m3-scale must lie in (0, 100]", "got 0"]),
    ("reproduce", ["--true-m3-scale", "1e3"], ["--true-m3-scale must lie in (0, 100]"]),
    ("reproduce", ["--true-zz-scale", "-1"], ["--true-zz-scale must lie in (0, 100]", "got -1"]),
    ("reproduce", ["--true-distal-mass", "-0.1"],
     ["--true-distal-mass must lie in [0, 10] kg", "got -0.1"]),
    ("reproduce", ["--case", "lpjts", "--true-distal-mass", "0.05"],
     ["--true-distal-mass must be 0 with --case lpjts", "got 0.05"]),
    ("reproduce", ["--eps-p", "0"], ["--eps-p must lie in (0, 0.5)", "got 0"]),
    ("reproduce", ["--eps-p", "0.5"], ["--eps-p must lie in (0, 0.5)", "got 0.5"]),
    ("reproduce", ["--eps-p", "nan"], ["--eps-p must be a finite number"]),
    # reproduce: combinations
    ("reproduce", ["--study"], ["--study", "use it with --case lpjts"]),
    ("reproduce", ["--on-failed-crossing", "stop", "--no-observer"],
     ["--on-failed-crossing stop needs the observer"]),
    ("reproduce", ["--on-failed-crossing", "halt"], ["--on-failed-crossing: invalid choice"]),
    ("reproduce", ["--controller", "singular-eq24"],
     ["--controller singular-eq24 is not run with --case type2"]),
    ("reproduce", ["--case", "x"], ["--case: invalid choice: 'x'"]),
    ("reproduce", ["--controller", "x"], ["--controller: invalid choice: 'x'"]),
    ("reproduce", ["--estimator", "x"], ["--estimator: invalid choice: 'x'"]),
    ("reproduce", ["--plant", "x"], ["--plant: invalid choice: 'x'"]),
    ("reproduce", ["--row-scale", "x"], ["--row-scale: invalid choice: 'x'"]),
    ("reproduce", ["--rate", "fast"], ["--rate: invalid float value: 'fast'"]),
    ("reproduce", ["--bogus"], ["unrecognized arguments: --bogus"]),
    # trajectory
    ("trajectory", ["--preset", "paper-table2", "--samples", "-1"],
     ["--samples must be an integer in [2, 1000000]", "got -1"]),
    ("trajectory", ["--samples", "0"], ["--samples must be an integer in [2, 1000000]", "got 0"]),
    ("trajectory", ["--samples", "1"], ["--samples must be an integer in [2, 1000000]", "got 1"]),
    ("trajectory", ["--samples", "1000001"], ["--samples must be an integer in [2, 1000000]"]),
    ("trajectory", ["--preset", "paper-table2", "--design"], ["--design", "user-defined"]),
    ("trajectory", ["--preset", "lpjts-demo", "--snap"], ["--snap", "lpjts-demo"]),
    ("trajectory", ["--preset", "paper-table2", "--start", "0", "0.15"],
     ["either --preset or a user-defined crossing"]),
    ("trajectory", ["--start", "0", "0.15"], ["needs --end, --cross, --velocity"]),
    ("trajectory", ["--start", "0", "nan", "--end", "0", "0.02", "--cross", "-0.048", "0.067",
                    "--velocity", "0", "-0.374", "--acceleration", "2", "0.7",
                    "--times", "0", "0.25", "0.35", "0.45", "0.7"],
     ["--start must be two finite numbers (m), got 0 nan"]),
    ("trajectory", ["--start", "0", "0.15", "--end", "0", "0.02", "--cross", "-0.048", "0.067",
                    "--velocity", "0", "-0.374", "--acceleration", "2", "0.7",
                    "--times", "0", "0.25", "0.2", "0.45", "0.7"],
     ["--times must be increasing, T0 < TSI < TS < TSO < TF (s), got 0 0.25 0.2 0.45 0.7"]),
    ("trajectory", ["--start", "0", "0.15", "--end", "0", "0.02", "--cross", "-0.048", "0.067",
                    "--velocity", "0", "-0.374", "--acceleration", "2", "0.7",
                    "--times", "0", "0.25", "0.35", "0.45", "inf"],
     ["--times TF must be a finite number"]),
    ("trajectory", ["--start", "0", "0.15", "--end", "0", "0.02", "--cross", "-0.048", "0.067",
                    "--velocity", "0", "-0.374", "--acceleration", "2", "0.7",
                    "--times", "0", "0.25", "0.35", "0.45", "0.7"],
     ["cannot be planned", "--acceleration [2.0, 0.7] m/s² violates the type 2 criterion"]),
    ("trajectory", ["--start", "0", "0.15", "--end", "0", "0.02", "--cross", "-0.048", "0.067",
                    "--velocity", "0", "0", "--acceleration", "2", "0.7",
                    "--times", "0", "0.25", "0.35", "0.45", "0.7"],
     ["--velocity [0.0, 0.0] m/s is zero"]),
    ("trajectory", ["--samples", "many"], ["--samples: invalid int value: 'many'"]),
    # workspace
    ("workspace", ["--grid", "0"], ["--grid must be an integer in [10, 2000]", "got 0"]),
    ("workspace", ["--grid", "1"], ["--grid must be an integer in [10, 2000]", "got 1"]),
    ("workspace", ["--grid", "9"], ["--grid must be an integer in [10, 2000]", "got 9"]),
    ("workspace", ["--grid", "2001"], ["--grid must be an integer in [10, 2000]", "got 2001"]),
    ("workspace", ["--grid", "1.5"], ["--grid: invalid int value: '1.5'"]),
]


@pytest.mark.parametrize("command, flags, expected", REFUSED,
                         ids=[f"{c}: {e[0][:50]}" for c, _, e in REFUSED])
def test_bad_flag_is_refused_before_anything_is_written(tmp_path, capsys, command, flags,
                                                         expected):
    out = tmp_path / "deep" / "out"
    rc, stdout, err = cli(capsys, command, *flags, "--out", out)
    assert_refused(rc, err, command, *expected)
    assert stdout == ""
    assert not (tmp_path / "deep").exists()


def test_missing_or_unknown_command_is_one_line(capsys):
    rc, _, err = cli(capsys)
    assert rc == 2 and err.count("\n") == 1
    assert err.startswith("pkmcross: error: the following arguments are required: COMMAND")
    rc, _, err = cli(capsys, "simulate")
    assert rc == 2 and "invalid choice: 'simulate'" in err and err.count("\n") == 1


def test_help_exits_0(capsys):
    rc, out, _ = cli(capsys, "reproduce", "--help")
    assert rc == 0 and "manifest.json" in out and "[10, 100000] Hz" in out


# --- the output directory --------------------------------------------------------------------

CHEAP = {"workspace": ["--grid", "10"], "trajectory": ["--samples", "5"],
         "reproduce": ["--controller", "singular", "--no-gif"]}


@pytest.mark.parametrize("command", list(CHEAP))
def test_out_is_a_regular_file(tmp_path, capsys, command):
    f = tmp_path / "results"
    f.write_text("mine")
    rc, _, err = cli(capsys, command, *CHEAP[command], "--out", f)
    assert_refused(rc, err, command, f"--out {f} exists and is not a directory")
    assert f.read_text() == "mine"


@pytest.mark.parametrize("command", list(CHEAP))
def test_out_under_a_regular_file(tmp_path, capsys, command):
    f = tmp_path / "results"
    f.write_text("mine")
    rc, _, err = cli(capsys, command, *CHEAP[command], "--out", f / "a" / "b")
    assert_refused(rc, err, command, "cannot be created", f"{f} is a file, not a directory")
    assert f.read_text() == "mine"


@pytest.mark.parametrize("command", list(CHEAP))
def test_out_holding_foreign_files_is_refused_and_untouched(tmp_path, capsys, command):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("keep")
    (d / "metrics.json").write_text("{}")
    before = snapshot(d)
    rc, _, err = cli(capsys, command, *CHEAP[command], "--out", d)
    assert_refused(rc, err, command, f"--out {d} already holds 2 file(s)",
                   "no pkmcross manifest.json", "never deletes files it did not write")
    assert snapshot(d) == before


@pytest.mark.parametrize("manifest", [
    "not json", json.dumps({"tool": "other", "files": {}}),
    json.dumps({"tool": "pkmcross", "files": {"../outside.txt": {}}}),
    json.dumps({"tool": "pkmcross", "files": {"/etc/passwd": {}}})])
def test_out_with_a_foreign_or_damaged_manifest_is_refused(tmp_path, capsys, manifest):
    d = tmp_path / "run"
    d.mkdir()
    (d / "manifest.json").write_text(manifest)
    (tmp_path / "outside.txt").write_text("keep")
    before = snapshot(tmp_path)
    rc, _, err = cli(capsys, "workspace", "--grid", "10", "--out", d)
    assert_refused(rc, err, "workspace", "holds a manifest.json that is not a pkmcross manifest")
    assert snapshot(tmp_path) == before


def test_out_empty_string(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    rc, _, err = cli(capsys, "workspace", "--grid", "10", "--out", "")
    assert_refused(rc, err, "workspace", "--out must name a directory, got ''")
    assert list(tmp_path.iterdir()) == []


def test_out_read_only_directory(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("permissions do not stop writes for this user (root): a chmod 0o555 "
                        "directory is writable, so there is nothing to refuse; the refusal "
                        "itself is checked by test_out_not_writable_is_refused_*")
        rc, _, err = cli(capsys, "workspace", "--grid", "10", "--out", ro / "sub")
        assert_refused(rc, err, "workspace", f"cannot be created: {ro} is not writable")
        assert list(ro.iterdir()) == []
        rc, _, err = cli(capsys, "workspace", "--grid", "10", "--out", ro)
        assert_refused(rc, err, "workspace", f"--out {ro} is not writable")
    finally:
        ro.chmod(0o755)


def test_out_not_writable_is_refused_before_work(tmp_path, capsys, monkeypatch):
    """What a read-only mount looks like to os.access (EROFS), whoever the user is."""
    ro = tmp_path / "mnt"
    ro.mkdir()
    real_access = os.access

    def access(path, mode, **kw):
        if Path(path) == ro and mode & os.W_OK:
            return False
        return real_access(path, mode, **kw)

    monkeypatch.setattr(os, "access", access)
    rc, _, err = cli(capsys, "reproduce", *FAST, "--out", ro / "run")
    assert_refused(rc, err, "reproduce", f"cannot be created: {ro} is not writable")
    rc, _, err = cli(capsys, "trajectory", "--out", ro)
    assert_refused(rc, err, "trajectory", f"--out {ro} is not writable")
    assert list(ro.iterdir()) == []


def test_out_that_cannot_be_created_is_refused_before_work(tmp_path, capsys, monkeypatch):
    """A mount that refuses the mkdir itself (os.access said yes) gives one line too."""
    real_mkdir = Path.mkdir

    def mkdir(self, *a, **kw):
        if tmp_path in self.parents:
            raise OSError(errno.EROFS, "Read-only file system", str(self))
        return real_mkdir(self, *a, **kw)

    monkeypatch.setattr(Path, "mkdir", mkdir)
    rc, _, err = cli(capsys, "workspace", "--grid", "10", "--out", tmp_path / "a" / "b")
    assert_refused(rc, err, "workspace", "cannot be written: Read-only file system")
    assert list(tmp_path.iterdir()) == []


def test_out_in_use_by_another_run_is_refused(tmp_path, capsys):
    d = tmp_path / "busy"
    d.mkdir()
    fd = os.open(d, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        rc, _, err = cli(capsys, "workspace", "--grid", "10", "--out", d)
        assert_refused(rc, err, "workspace", "is in use by another pkmcross run")
        assert list(d.iterdir()) == []
    finally:
        os.close(fd)


def test_interrupt_marks_the_run_incomplete(tmp_path, capsys, monkeypatch):
    import pkmcross.experiments.cases

    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(pkmcross.experiments.cases, "run_case", interrupted)
    d = tmp_path / "run"
    rc, out, err = cli(capsys, "reproduce", *FAST, "--trials", "3", "--out", d)
    assert rc == 130 and out == ""
    assert err.strip() == (f"pkmcross reproduce: interrupted; the files in {d} are marked "
                           "incomplete (manifest.json)")
    m = json.loads((d / "manifest.json").read_text())
    assert m["complete"] is False and m["status"] == "interrupted"
    assert m["requested"]["trials"] == 3 and m["finished"] is not None


def test_write_error_during_a_run_is_one_line_and_marks_it_failed(tmp_path, capsys,
                                                                  monkeypatch):
    import pkmcross.experiments.cases

    def full(*a, **kw):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(pkmcross.experiments.cases, "run_case", full)
    d = tmp_path / "run"
    rc, _, err = cli(capsys, "reproduce", *FAST, "--out", d)
    assert_refused(rc, err, "reproduce", "No space left on device")
    m = json.loads((d / "manifest.json").read_text())
    assert m["complete"] is False and m["status"] == "failed" and "No space" in m["error"]


# --- whole runs: ownership, manifest, atomic files -------------------------------------------

def check_manifest(d: Path, complete: bool, extra=()) -> dict:
    """The manifest lists exactly the result files present (but the user's ``extra``), with
    their sizes and hashes."""
    m = json.loads((d / "manifest.json").read_text())
    assert m["tool"] == "pkmcross" and m["complete"] is complete
    present = {p.name for p in d.iterdir() if not is_partial(p.name)}
    present -= {"manifest.json", *extra}
    assert present == set(m["files"]), (present, set(m["files"]))
    for name, info in m["files"].items():
        data = (d / name).read_bytes()
        assert info["bytes"] == len(data)
        assert info["sha256"] == hashlib.sha256(data).hexdigest()
    return m


def test_ownership_applies_to_trajectory_and_workspace(tmp_path, capsys):
    d = tmp_path / "run"
    rc, _, err = cli(capsys, "trajectory", "--preset", "paper-table2", "--samples", "5",
                     "--out", d)
    assert rc == 0, err
    m = check_manifest(d, complete=True)
    assert set(m["files"]) == {"trajectory.png", "trajectory_time.png", "trajectory.csv",
                               "trajectory.json"}
    assert np.loadtxt(d / "trajectory.csv", delimiter=",", skiprows=1).shape == (5, 14)
    rc, _, err = cli(capsys, "workspace", "--grid", "10", "--out", d)
    assert rc == 0, err
    m = check_manifest(d, complete=True)
    assert set(m["files"]) == {"workspace.png", "workspace.json"}
    assert m["requested"] == {"command": "workspace", "grid": 10, "out": str(d)}



class _Forked:
    """``pkmcross argv`` in a forked child of this process, with ``subprocess.Popen``'s
    ``pid``, ``poll``, ``wait`` and ``returncode``: a separate process that a signal really
    stops, without the ~2 s of CPU a new interpreter spends importing the package and loading
    the compiled kernels (forked after a run in this process, the child has them). Its output
    goes to /dev/null."""

    def __init__(self, argv):
        self.returncode = None
        self.pid = os.fork()
        if self.pid == 0:                     # the child: never returns into pytest
            code = 70
            try:
                null = os.open(os.devnull, os.O_RDWR)
                for fd in (0, 1, 2):
                    os.dup2(null, fd)
                sys.stdout = sys.stderr = open(os.devnull, "w")
                code = main([str(a) for a in argv])
            finally:
                os._exit(code)

    def poll(self):
        if self.returncode is None:
            pid, status = os.waitpid(self.pid, os.WNOHANG)
            if pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout):
        deadline = time.monotonic() + timeout
        while self.poll() is None:
            if time.monotonic() > deadline:
                raise TimeoutError(f"pid {self.pid} still running after {timeout} s")
            time.sleep(0.01)
        return self.returncode

    def kill(self):
        os.kill(self.pid, signal.SIGKILL)


def test_reruns_take_the_directory_over_and_sigkill_leaves_it_marked_incomplete(
        tmp_path, capsys, kernels):
    """One directory through three runs, each with fewer controllers than the one before: a
    complete run of every controller with trials; a run killed (SIGKILL, a separate process)
    during its trials, which took the directory over (no stale file of the first run) and
    leaves every file parsable and the run marked incomplete; a run that takes the killed
    one's directory over, nothing of it surviving. The user's own file is kept throughout.
    (The observer, which writes no file of its own, is off in the first two: at 1 kHz it was
    most of the killed run's time; the last run has it.)"""
    d = tmp_path / "D"
    rc, out, err = cli(capsys, "reproduce", "--controller", "all", "--rate", "10", "--no-gif",
                       "--no-observer", "--trials", "2", "--out", d)
    assert rc == 1, err                  # at 10 Hz the singular controller does not cross
    first = check_manifest(d, complete=True)
    assert {"timeseries_classic.csv", "fig5_pd.png", "trials.json"} <= set(first["files"])
    (d / "notes.txt").write_text("mine")            # a file of the user's: kept

    # killed during the trials (forked after this process loaded the kernels: see _Forked)
    p = _Forked(["reproduce", "--trials", "20", "--out", d, "--no-gif", "--no-observer",
                 "--controller", "singular"])
    try:
        stage = wait_for_stage(p, d, "trials", 120)
        assert p.poll() is None, "the run ended before it could be killed"
        assert stage == "trials", "the trials did not start within 120 s"
        os.kill(p.pid, signal.SIGKILL)
        p.wait(30)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(30)
    assert p.returncode == -signal.SIGKILL
    for f in d.iterdir():
        if f.suffix == ".json":
            json.loads(f.read_text())                   # every JSON present parses
        elif f.name != "notes.txt" and not f.name.endswith((".png", ".csv", ".md")):
            assert is_partial(f.name) and f.name.startswith("."), f.name
    for f in d.iterdir():                               # a temporary file is hidden, marked
        if is_partial(f.name):
            assert not f.name.endswith((".json", ".csv", ".md"))
    m = check_manifest(d, complete=False, extra={"notes.txt"})
    assert m["status"] == "running" and m["stage"] == "trials" and m["finished"] is None
    assert m["requested"]["trials"] == 20 and m["requested"]["controller"] == "singular"
    assert not {"timeseries_classic.csv", "fig5_pd.png"} & {f.name for f in d.iterdir()}
    metrics = json.loads((d / "metrics.json").read_text())
    assert metrics["complete"] is False and "trials" in metrics["pending"]
    assert metrics["requested"]["trials"] == 20 and metrics["trials"] is None
    assert not (d / "trials.json").exists()

    # the next run takes the directory over: nothing of the killed run survives
    rc, out, err = cli(capsys, "reproduce", *FAST, "--out", d)
    assert rc == 1, err
    m = check_manifest(d, complete=True, extra={"notes.txt"})
    assert not any(is_partial(f.name) for f in d.iterdir())
    assert {p.name for p in d.iterdir()} == {
        "manifest.json", "metrics.json", "comparison.md", "fig4_path.png", "fig5_singular.png",
        "timeseries_singular.csv", "notes.txt"}
    assert (d / "notes.txt").read_text() == "mine"
    assert m["requested"]["trials"] == 0 and "trials.json" not in m["files"]
    metrics = json.loads((d / "metrics.json").read_text())
    assert metrics["complete"] is True and metrics["pending"] == []
    assert metrics["requested"]["controller"] == "singular"
    assert metrics["requested"]["rate"] == 10 and metrics["requested"]["trials"] == 0
    assert list(metrics["controllers"]) == ["singular"]
    assert m["argv"][:2] == ["pkmcross", "reproduce"] and m["started"] and m["finished"]
    # stdout: the one-screen summary only; progress went to stderr
    assert out.startswith("pkmcross reproduce — paper-table2, 10 Hz") and "[" not in out
    assert "singular     [" in err


def test_sigint_is_one_line_exit_130_and_marks_the_run(tmp_path, kernels):
    d = tmp_path / "D"
    p = subprocess.Popen([sys.executable, "-m", "pkmcross.cli", "reproduce", "--out", str(d),
                          "--no-gif", "--controller", "singular"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    try:
        stage = wait_for_stage(p, d, "simulating", 60)
        assert p.poll() is None and stage == "simulating", "the run did not start simulating"
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
        p.communicate()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == (f"pkmcross reproduce: interrupted; the files in "
                                            f"{d} are marked incomplete (manifest.json)")
    m = check_manifest(d, complete=False)
    assert m["status"] == "interrupted"


def test_user_errors_never_show_a_traceback(tmp_path, capsys, monkeypatch):
    f = tmp_path / "file"
    f.write_text("x")
    cases = [
        (["reproduce", "--rate", "1e9"], "reproduce", "--rate must lie in [10, 100000] Hz"),
        (["reproduce", "--seed", "-1"], "reproduce", "--seed must be a non-negative integer, got -1"),
        (["reproduce", "--study"], "reproduce", "--study"),
        (["reproduce", "--out", str(f)], "reproduce", "exists and is not a directory"),
        (["trajectory", "--preset", "paper-table2", "--samples", "-1"], "trajectory", "--samples"),
        (["trajectory", "--out", str(f / "sub")], "trajectory", "is a file, not a directory"),
        (["workspace", "--grid", "0"], "workspace", "--grid must be an integer in [10, 2000]"),
    ]
    # in this process (one import, not seven): what a terminal would show is what main()
    # writes to stdout/stderr plus any warning (shown on stderr outside pytest); an
    # exception escaping main() would fail the test as a traceback would show.
    # `python -m pkmcross.cli` itself: test_python_dash_m_runs_the_cli.
    monkeypatch.chdir(tmp_path)
    for args, command, fragment in cases:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            rc = main(list(args))
        out, err = capsys.readouterr()
        assert rc == 2, (args, err)
        assert not caught, (args, [str(w.message) for w in caught])
        assert "Traceback" not in err and out == ""
        assert err.count("\n") == 1 and err.startswith(f"pkmcross {command}: error: "), err
        assert fragment in err, (args, err)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["file"]


def test_python_dash_m_runs_the_cli():
    r = subprocess.run([sys.executable, "-m", "pkmcross.cli", "--help"], capture_output=True,
                       text=True, env=ENV, timeout=120)
    assert r.returncode == 0 and "reproduce" in r.stdout


# --- the crossing animation shows the whole mechanism ---------------------------------------

def _reference_run(case):
    """A Result-like record of the reference itself (no simulation)."""
    from pkmcross.experiments.cases import ExperimentConfig, case_model_and_reference
    model, ref = case_model_and_reference(ExperimentConfig(case=case))
    t = np.linspace(ref.t_start, ref.t_end, 141)
    tab = ref.tabulate(t)
    n = t.size
    one = np.ones(n)
    res = SimpleNamespace(n_valid=n, t=t, qa=tab.qa, x=tab.x, x_des=tab.x,
                          qd=tab.qd if ref.kind == "lpjts" else None,
                          config={"kind": ref.kind}, assembly_mode=tab.planned_mode,
                          sigma=one, sigma_s=one, sigma_p=one, error=np.zeros((n, 2)))
    return model, ref, res


@pytest.mark.parametrize("case", ["paper-table2", "lpjts-demo"])
def test_crossing_animation_holds_every_link(tmp_path, monkeypatch, case):
    from pkmcross.model.workspace import workspace_map
    from pkmcross.viz import plotting
    model, ref, res = _reference_run(case)
    five = getattr(model, "five_bar", model)
    wmap = workspace_map(five, ref.working_mode, n=40, points={})
    figs = []
    monkeypatch.setattr(plotting.plt, "close", lambda fig=None: figs.append(fig))
    seen = []
    plotting.crossing_animation(res, model, wmap, tmp_path / "c.gif", t_window=(0.33, 0.35),
                                progress=seen.append)
    assert (tmp_path / "c.gif").stat().st_size > 1000 and seen[-1] == 1.0
    ax = figs[0].axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    assert x1 - x0 == pytest.approx(y1 - y0, rel=1e-9, abs=0)     # equal aspect fills it
    elbows = five.elbows(res.qa)
    pts = [np.asarray(five._base), elbows.reshape(-1, 2), res.x]
    if case == "lpjts-demo":
        c = np.asarray(model.C)
        q31, q32 = res.qd[:, 0], res.qd[:, 1]
        e = c + model.l31 * np.stack([np.cos(q31), np.sin(q31)], -1)
        pts += [c[None], e, e + model.l32 * np.stack([np.cos(q31 + q32), np.sin(q31 + q32)], -1)]
    else:   # the left elbow near the first crossing lies beyond the old fixed −110 mm
        k = np.argmin(abs(res.t - 0.34))
        assert elbows[k, 0, 0] < -0.13
    P = np.concatenate(pts) * 1e3
    margin = 5.0                                   # mm: no link touches the frame
    assert P[:, 0].min() >= x0 + margin and P[:, 0].max() <= x1 - margin
    assert P[:, 1].min() >= y0 + margin and P[:, 1].max() <= y1 - margin
