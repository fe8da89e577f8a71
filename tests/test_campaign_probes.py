"""Campaign runs under a hostile user (issue 20): bounded --workers, SIGTERM that ends the run
and its cluster, --scheduler addresses that are not Dask schedulers (silent, HTTP, garbage,
refused, out of range), a cluster without workers, two runs into one directory, trial ids
written loosely, a description edited between runs, a run killed without recording its end,
a corrupt chunk.

Every server a test talks to is started here, in a thread, on 127.0.0.1; nothing reaches any
other address. Timeouts are passed short (``--connect-timeout``, ``no_worker_timeout``); the
only time bounds asserted are generous ones on things that used to hang.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from test_campaigns import ENV, cli, expected_ids, tiny, unrendered

from pkmcross.experiments.campaigns import (CampaignStore, parse_config, plan,
                                            run_campaign)
from pkmcross.experiments.campaigns import run as run_mod
from pkmcross.experiments.campaigns.report import load
from pkmcross.experiments.campaigns.run import CampaignError, execute


def _cores():
    from pkmcross.experiments.batch import default_workers
    return default_workers()


def _in_thread(fn, timeout=60):
    """fn() in a daemon thread; its result or exception; fails the test if it does not
    return within ``timeout`` s (what used to hang forever)."""
    box = {}

    def target():
        try:
            box["value"] = fn()
        except BaseException as e:  # noqa: BLE001 - handed back to the test
            box["error"] = e

    t = threading.Thread(target=target, daemon=True)
    t.start()
    t.join(timeout)
    if t.is_alive():
        pytest.fail(f"still running after {timeout} s (it used to hang forever)")
    return box


def _cli_bounded(capsys, *args, timeout=60):
    """``cli(...)`` in a thread: (rc, stderr + stdout); a hang (what used to happen) fails
    the test after ``timeout`` s instead of hanging the suite."""
    box = _in_thread(lambda: cli(capsys, *args), timeout)
    if "error" in box:
        raise box["error"]
    rc, so, err = box["value"]
    return rc, err + so


@pytest.fixture
def inproc_cluster():
    """A cluster of its own, for a test that takes its worker away."""
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                           dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
    client = Client(cluster)
    yield client, cluster
    client.close()
    cluster.close()


@pytest.fixture(scope="module")
def shared_client():
    """One in-process LocalCluster (one worker thread) for the module's tests that only run
    campaigns on it (none stops or scales it)."""
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                           dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


# --------------------------------------------------------------------------- --workers

def test_workers_above_the_bound_refused_before_any_work(tmp_path, capsys):
    limit = run_mod.max_workers()
    assert limit == 2 * _cores()
    out = tmp_path / "out"
    for n in (1000, limit + 1):
        rc, so, err = cli(capsys, "run", tiny(tmp_path), "--out", out, "--workers", n)
        assert rc == 2, err
        assert len(err.strip().splitlines()) == 1, err
        assert f"got {n}" in err and f"at most {limit}" in err, err
        assert not out.exists()


def _wait_gone(pgid, timeout):
    """True when no process of group ``pgid`` is left within ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def _spawned_workers(pid) -> int:
    """How many multiprocessing children (spawned worker processes) ``pid`` has now."""
    n = 0
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            with open(f"/proc/{d}/cmdline", "rb") as f:
                cmd = f.read()
        except (OSError, ValueError, IndexError):
            continue
        n += ppid == pid and b"spawn_main" in cmd
    return n


def test_sigterm_while_the_cluster_starts_ends_the_run_and_its_workers(kernels, tmp_path):
    """SIGTERM to the driver while its LocalCluster's worker processes start (the largest
    --workers allowed): exit 143 within a bounded time, one line and no traceback, no
    worker process left behind, nothing left in the new --out. (No trial runs: one per cell
    is enough.)"""
    cfg_path = tiny(tmp_path, trials=1, chunk=1)
    out = tmp_path / "out"
    log_path = tmp_path / "run.log"
    slow = tmp_path / "slow_start.py"           # workers that take long to start
    started = tmp_path / "in_preload"           # ... and say when one is in its preload
    slow.write_text("import pathlib, time\n\ndef dask_setup(worker):\n"
                    f"    pathlib.Path({str(started)!r}).touch()\n    time.sleep(30)\n")
    env = {**ENV, "DASK_DISTRIBUTED__WORKER__PRELOAD": json.dumps([str(slow)])}
    with open(log_path, "w") as log:
        p = subprocess.Popen([sys.executable, "-m", "pkmcross.cli.campaign", "run",
                              str(cfg_path), "--out", str(out), "--workers",
                              str(2 * _cores())],
                             stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
                             env=env)
    try:
        deadline = time.monotonic() + 60
        while not started.exists():                 # a worker process is in its preload
            assert p.poll() is None and time.monotonic() < deadline, log_path.read_text()
            time.sleep(0.02)
        assert _spawned_workers(p.pid) >= 1         # ... a spawned child of the driver
        p.send_signal(signal.SIGTERM)
        try:
            rc = p.wait(timeout=25)
        except subprocess.TimeoutExpired:
            pytest.fail("SIGTERM did not end the run within 25 s")
        assert _wait_gone(p.pid, 20), "worker processes outlived the driver"
    finally:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait(timeout=30)
    text = log_path.read_text()
    assert rc == 143, text
    assert "Traceback" not in text and "interrupted" in text, text
    assert not out.exists() or not list((out / "trials").glob("*.parquet")), text


# --------------------------------------------------------------------------- --scheduler

class _Server:
    """A TCP server on 127.0.0.1 (port chosen by the system) that does ``behave(conn)`` with
    each connection, in a daemon thread."""

    def __init__(self, behave):
        self.sock = socket.socket()
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.port = self.sock.getsockname()[1]
        self.behave = behave
        self.conns = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.conns.append(conn)
            try:
                self.behave(conn)
            except OSError:
                pass

    def close(self):
        self.sock.close()
        for c in self.conns:
            c.close()


def _silent(conn):
    pass                                       # accepts, says nothing, keeps it open


def _garbage(conn):
    conn.sendall(b"\xfe\xff\xff\xff\xff\xff\xff\x2f" + os.urandom(56))


@pytest.fixture
def http_server():
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer
    srv = ThreadingHTTPServer(("127.0.0.1", 0), SimpleHTTPRequestHandler)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    yield srv.server_address[1]
    srv.shutdown()
    srv.server_close()


@pytest.mark.parametrize("kind", ["silent", "http"])
def test_scheduler_that_is_not_dask_times_out_with_a_message(tmp_path, capsys, kind,
                                                             http_server):
    """A port that accepts but never sends Dask's handshake (a silent socket, an HTTP
    server) used to hang forever: now refused after --connect-timeout, nothing written."""
    srv = _Server(_silent) if kind == "silent" else None
    port = srv.port if srv else http_server
    out = tmp_path / "out"
    try:
        rc, text = _cli_bounded(capsys, "run", tiny(tmp_path), "--out", out, "--scheduler",
                                f"tcp://127.0.0.1:{port}", "--connect-timeout", "0.4")
    finally:
        if srv:
            srv.close()
    assert rc == 2, text
    assert "not a Dask scheduler" in text and "within 0.4 s" in text, text
    assert "Traceback" not in text
    assert not out.exists()


def test_scheduler_answering_garbage_is_not_dask_not_out_of_memory(tmp_path, capsys):
    srv = _Server(_garbage)
    out = tmp_path / "out"
    try:
        rc, text = _cli_bounded(capsys, "run", tiny(tmp_path), "--out", out, "--scheduler",
                                f"tcp://127.0.0.1:{srv.port}", "--connect-timeout", "5")
    finally:
        srv.close()
    assert rc == 2, text
    assert "not a Dask scheduler" in text and "not Dask's protocol" in text, text
    assert "out of memory" not in text and "Traceback" not in text, text
    assert not out.exists()


def test_refused_port_says_connection_refused_and_bad_ports_refused(tmp_path, capsys):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()                                      # nothing listens there now
    out = tmp_path / "out"
    rc, so, err = cli(capsys, "run", tiny(tmp_path), "--out", out, "--scheduler",
                      f"tcp://127.0.0.1:{port}", "--connect-timeout", "8")
    assert rc == 2, err
    assert "connection refused" in err and "timed out" not in err, err
    assert not out.exists()
    for bad in (99999, 0, 65536):
        rc, so, err = cli(capsys, "run", tiny(tmp_path), "--out", out, "--scheduler",
                          f"tcp://127.0.0.1:{bad}")
        assert rc == 2, err
        assert f"port {bad}" in err and "1–65535" in err, err
    assert not out.exists()


@pytest.mark.parametrize("flag, value", [("--connect-timeout", "0"),
                                         ("--connect-timeout", "nan"),
                                         ("--no-worker-timeout", "-1")])
def test_timeouts_refused_when_not_positive(tmp_path, capsys, flag, value):
    rc, so, err = cli(capsys, "run", tiny(tmp_path), "--out", tmp_path / "out", flag, value)
    assert rc == 2 and flag in err and f"got {value}" in err, err
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- no workers

def test_cluster_without_workers_fails_with_a_message(kernels, tmp_path, monkeypatch):
    from distributed import Client, LocalCluster
    monkeypatch.setattr(run_mod, "NO_WORKER_TIMEOUT_S", 0.2, raising=False)
    cfg = parse_config(tiny(tmp_path).read_text())
    out = tmp_path / "out"
    cluster = LocalCluster(n_workers=0, processes=False, dashboard_address=None,
                           scheduler_kwargs={"dashboard_address": ":0"})
    client = Client(cluster)
    try:
        box = _in_thread(lambda: run_campaign(cfg, out, client=client))
    finally:
        client.close()
        cluster.close()
    assert isinstance(box.get("error"), CampaignError), box
    msg = str(box["error"])
    assert "no worker for 0.2 s" in msg and "0/4 trials stored" in msg, msg
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["runs"][-1]["status"] == "failed" and "no worker" in meta["runs"][-1]["error"]


def test_last_worker_gone_fails_keeps_chunks_and_resume_completes(kernels, tmp_path,
                                                                  monkeypatch, inproc_cluster):
    client, cluster = inproc_cluster
    monkeypatch.setattr(run_mod, "NO_WORKER_TIMEOUT_S", 0.2, raising=False)
    cfg = parse_config(tiny(tmp_path, trials=4).read_text())
    out = tmp_path / "out"
    seen = []

    def progress(done, total, elapsed):
        if done and not seen:
            seen.append(done)
            cluster.scale(0)                      # the cluster's only worker goes away

    box = _in_thread(lambda: run_campaign(cfg, out, client=client, progress=progress))
    assert isinstance(box.get("error"), CampaignError), box
    assert "no worker" in str(box["error"])
    kept = CampaignStore(out).stored_ids()
    assert 1 <= len(kept) < cfg.n_trials and len(kept) == len(set(kept))
    cluster.scale(1)
    client.wait_for_workers(1, timeout=20)
    s = run_campaign(cfg, out, client=client, resume=True)
    ids = CampaignStore(out).stored_ids()
    assert s["trials_run"] == cfg.n_trials - len(kept)
    assert len(ids) == len(set(ids)) == cfg.n_trials and set(ids) == expected_ids(cfg)


# --------------------------------------------------------------------------- one --out, two runs

def test_a_run_planned_before_another_replans_under_the_lock(kernels, tmp_path,
                                                             shared_client):
    """Run B plans (reads the stored ids) before run A stores its trials; B then runs
    only what A left: every trial stored once. (Four trials: A stores two, two are left.)"""
    client = shared_client
    cfg = parse_config(tiny(tmp_path).read_text())
    out = tmp_path / "out"
    p_b = plan(cfg, out)
    assert len(p_b.pending) == cfg.n_trials
    run_campaign(cfg, out, client=client, limit=2)
    s = execute(p_b, client=client)
    ids = CampaignStore(out).stored_ids()
    assert len(ids) == len(set(ids)) == cfg.n_trials, sorted(ids)
    assert s["trials_run"] == cfg.n_trials - 2


def test_a_second_run_is_refused_before_starting_a_cluster(tmp_path, capsys, monkeypatch):
    import distributed
    started = []

    def no_cluster(*a, **k):
        started.append(1)
        raise AssertionError("a LocalCluster was started")

    monkeypatch.setattr(distributed, "LocalCluster", no_cluster)
    out = tmp_path / "out"
    holder = CampaignStore(out)
    holder.lock()                                  # another run holds the directory
    try:
        rc, so, err = cli(capsys, "run", tiny(tmp_path), "--out", out, "--workers", "1")
    finally:
        holder.unlock()
    assert rc == 2, err
    assert "in use by another pkmcross campaign run" in err, err
    assert not started


# --------------------------------------------------------------------------- shutdown noise

def test_heartbeat_failures_at_shutdown_are_quiet_other_errors_shown():
    """A worker's heartbeat that meets the closing scheduler (CommClosedError) is expected
    while the cluster closes: not printed. Any other error record still is."""
    from distributed.comm.core import CommClosedError
    logger = logging.getLogger("distributed.worker")
    records = []

    class Keep(logging.Handler):
        def emit(self, record):
            records.append(record.getMessage())

    handler = Keep(logging.ERROR)
    logger.addHandler(handler)
    run_mod._quiet_shutdown_logs()
    try:
        try:
            raise CommClosedError("in <TCP (closed) ConnectionPool.heartbeat_worker>")
        except CommClosedError:
            logger.exception("Failed to communicate with scheduler during heartbeat.")
        try:
            raise RuntimeError("a real failure")
        except RuntimeError:
            logger.exception("Unexpected exception during heartbeat. Closing worker.")
        try:
            raise OSError("disk full")
        except OSError:
            logger.exception("Failed to communicate with scheduler during heartbeat.")
    finally:
        run_mod._quiet_shutdown_logs(False)
        logger.removeHandler(handler)
    assert records == ["Unexpected exception during heartbeat. Closing worker.",
                       "Failed to communicate with scheduler during heartbeat."], records


# --------------------------------------------------------------------------- replay ids

def test_replay_reads_trial_ids_by_their_numbers_and_names_the_nearest(kernels, tmp_path,
                                                                       capsys, shared_client):
    client = shared_client
    cfg = parse_config(tiny(tmp_path, trials=3).read_text())
    out = tmp_path / "out"
    run_campaign(cfg, out, client=client, limit=2)          # c000-t0000, c000-t0001
    rc, so, err = cli(capsys, "replay", out, "c0-t1")
    assert rc == 0, so + err
    assert "replay reproduces all" in so
    assert (out / "replay" / "c000-t0001_fig5.png").is_file()
    rc, so, err = cli(capsys, "replay", out, "c1-t2")
    assert rc == 2, err
    assert "c001-t0002 is not stored" in err and "c000-t0001" in err, err


# --------------------------------------------------------------------------- resume fingerprint

def test_description_is_not_part_of_the_campaign_fingerprint(tmp_path, capsys):
    a = tiny(tmp_path, **{'name = "tiny"': 'name = "tiny"\ndescription = "ε ± 0.1"'})
    b = tiny(tmp_path, name="b.toml",
             **{'name = "tiny"': 'name = "tiny"\ndescription = "another text"'})
    ca, cb = parse_config(a.read_text()), parse_config(b.read_text())
    assert ca.config_hash == cb.config_hash and ca.campaign_id == cb.campaign_id
    out = tmp_path / "out"
    store = CampaignStore(out)
    out.mkdir()
    store.write_meta(store.new_meta(ca))
    p = plan(cb, out, resume=True)
    assert p.meta is not None
    # a real change is still refused, in words, with real characters and no description
    c = tiny(tmp_path, name="c.toml", **{'name = "tiny"': 'name = "tiny"\ndescription = "x"',
                                          "all = 0.1": "all = 0.2"})
    rc, so, err = cli(capsys, "run", c, "--out", out, "--resume")
    assert rc == 2, err
    assert 'plant_error_fraction.all (stored {"value": 0.1}, now {"value": 0.2})' in err
    assert "campaign.description" not in err
    from pkmcross.experiments.campaigns.store import _changes
    msg = _changes({"factors": {"sensor.velocity": {"value": "ω±"}}},
                   {"factors": {"sensor.velocity": {"value": "ω"}}})
    assert msg == 'sensor.velocity (stored {"value": "ω±"}, now {"value": "ω"})', msg


def test_resume_records_the_new_description(kernels, tmp_path, capsys, shared_client):
    client = shared_client
    a = tiny(tmp_path, trials=1, **{'name = "tiny"': 'name = "tiny"\ndescription = "first"'})
    b = tiny(tmp_path, trials=1, name="b.toml",
             **{'name = "tiny"': 'name = "tiny"\ndescription = "second"'})
    out = tmp_path / "out"
    run_campaign(parse_config(a.read_text()), out, client=client, limit=1)
    run_campaign(parse_config(b.read_text()), out, client=client, resume=True)
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["config"]["campaign"]["description"] == "second"
    assert len(CampaignStore(out).stored_ids()) == 2


# --------------------------------------------------------------------------- killed run

def _fake_killed(out, trials_run):
    """campaign.json as a run killed with SIGKILL leaves it: the last run 'running'."""
    f = out / "campaign.json"
    meta = json.loads(f.read_text())
    meta["runs"][-1].update(status="running", finished=None, wall_s=None,
                            trials_run=trials_run)
    meta["runs"][-1].pop("trials_stored", None)
    f.write_text(json.dumps(meta))


def test_a_killed_run_is_shown_as_interrupted_with_the_stored_count(kernels, tmp_path, capsys,
                                                                   shared_client, monkeypatch):
    client = shared_client
    unrendered(monkeypatch)                     # what the report says, not its pixels
    cfg_path = tiny(tmp_path)                   # four trials: three stored, then the last
    cfg = parse_config(cfg_path.read_text())
    out = tmp_path / "out"
    run_campaign(cfg, out, client=client, limit=3)
    _fake_killed(out, trials_run=1)
    holder = CampaignStore(out)                # while a live run holds the lock: untouched
    holder.lock()
    warnings = []
    try:
        load(out, warnings)
    finally:
        holder.unlock()
    assert len(warnings) == 1 and "in progress" in warnings[0], warnings
    assert json.loads((out / "campaign.json").read_text())["runs"][-1]["status"] == "running"
    rc, so, err = cli(capsys, "report", out)           # the holder is gone: reconciled
    assert rc == 0, err
    assert "interrupted" in so + err and "3/4 trials stored" in so + err, so + err
    run = json.loads((out / "campaign.json").read_text())["runs"][-1]
    assert run["status"] == "interrupted" and run["trials_run"] == 3
    assert run["trials_stored"] == 3 and "ended without recording" in run["error"]
    assert "interrupted" in (out / "summary.md").read_text()
    run_campaign(cfg, out, client=client, resume=True)     # the last trial
    _fake_killed(out, trials_run=0)                    # and a resume says so too
    rc, so, err = cli(capsys, "run", cfg_path, "--out", out, "--resume")
    assert rc == 0, err
    assert "4 stored, running 0" in err and "interrupted" in err, err
    runs = json.loads((out / "campaign.json").read_text())["runs"]
    assert runs[-2]["status"] == "interrupted" and runs[-1]["status"] == "complete"


# --------------------------------------------------------------------------- corrupt chunk

def test_corrupt_chunk_named_with_what_to_do_and_report_shows_the_rest(kernels, tmp_path,
                                                                       capsys,
                                                                       shared_client,
                                                                       monkeypatch):
    client = shared_client
    unrendered(monkeypatch)                     # what the report says, not its pixels
    cfg_path = tiny(tmp_path, trials=2)
    cfg = parse_config(cfg_path.read_text())
    out = tmp_path / "out"
    run_campaign(cfg, out, client=client)
    bad = out / "trials" / "part-c000-t0001-n1.parquet"
    bad.write_bytes(b"not parquet at all")
    rc, so, err = cli(capsys, "run", cfg_path, "--out", out, "--resume")
    assert rc == 2, err
    assert str(bad) in err and "delete it" in err and "--resume" in err, err
    rc, so, err = cli(capsys, "report", out)
    assert rc == 0, err
    assert "/3 trials" in so and "warning" in err.lower() and str(bad) in err, so + err
    text = (out / "summary.md").read_text()
    assert "part-c000-t0001-n1.parquet" in text and "unreadable" in text
    bad.unlink()
    s = run_campaign(cfg, out, client=client, resume=True)
    assert s["trials_run"] == 1 and s["trials_stored"] == cfg.n_trials
