"""Robustness campaigns: TOML refused with key and line before any work, trials pure in
(config, cell, trial), Dask on an in-process LocalCluster and on an external scheduler,
Parquet chunks that survive SIGKILL and resume with every trial stored exactly once, a
changed configuration refused, and a replay that reproduces the stored row exactly.

Campaigns here are a handful of trials of the paper's round trip at 250 Hz (351 control
samples, ~10 ms a trial). Tests that simulate ask for the ``kernels`` fixture (conftest).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pkmcross.cli.campaign import main
from pkmcross.experiments.campaigns import (CampaignConfig, CampaignStore, ConfigError,
                                            draw_trial, parse_config, plan, run_campaign,
                                            run_trial, trial_id)
from pkmcross.experiments.campaigns.report import wilson
from pkmcross.experiments.campaigns.trial import TrialContext

TINY = """\
[campaign]
name = "tiny"
case = "paper-table2"
trials_per_cell = {trials}
seed = 7
chunk_size = {chunk}

[controller]
eps = {{grid = [0.1, 0.2]}}

[loop]
rate_hz = {rate}

[sensor]
encoder_bits = 17
noise_std_rad = 2e-5
offset_level_rad = 8.7e-4
velocity = "difference"

[plant_error_fraction]
all = 0.1
m3 = {{uniform = [0.0, 0.2]}}

[geometry_error_m]
all = 5e-4
"""
ENV = {**os.environ, "MPLBACKEND": "Agg"}


def tiny(tmp_path, trials=2, chunk=1, rate=250.0, name="tiny.toml", **subs):
    text = TINY.format(trials=trials, chunk=chunk, rate=rate)
    for old, new in subs.items():
        text = text.replace(old, new)
    p = tmp_path / name
    p.write_text(text)
    return p


def cli(capsys, *args):
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def expected_ids(cfg):
    return {trial_id(c, t) for c in range(cfg.n_cells) for t in range(cfg.trials_per_cell)}


def same_row(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
            continue
        assert x == y, (k, x, y)


def stored_rows(out):
    table = CampaignStore(out).read()
    return {r["trial_id"]: r for r in table.to_pylist()}


def unrendered(monkeypatch):
    """The campaign report's figures built but not rendered to PNG (rendering is most of a
    report's time): each file holds its name and figure size. For tests that check what the
    report says, not its pixels (the rendered figures are checked by
    test_resume_after_sigkill_stores_every_trial_exactly_once and
    test_campaign_report_cache.test_a_run_that_adds_rows_redraws)."""
    from pkmcross.experiments.campaigns import report as report_mod

    def save(fig, path):
        w, h = fig.get_size_inches()
        path = Path(path)
        path.write_bytes(f"{path.name} {w:.3f}x{h:.3f}\n".encode())
        report_mod._plt().close(fig)

    monkeypatch.setattr(report_mod, "_save", save)


# --------------------------------------------------------------------------- config

BAD = [
    # (what to change, key named, line, what the message says)
    ("eps = {grid = [0.1, 0.2]}", "eps = {grid = [0.1, 0.2]}\nepss = 0.1", "controller.epss", 10,
     "did you mean eps"),
    ("rate_hz = 250.0", "rate_hz = 5.0", "loop.rate_hz", 12, "a number in [10, 100000] Hz"),
    ("encoder_bits = 17", 'encoder_bits = "17"', "sensor.encoder_bits", 15,
     "an integer in [1, 40]"),
    ("velocity = \"difference\"", "velocity = \"diff\"", "sensor.velocity", 18,
     "one of 'true', 'difference'"),
    ("m3 = {uniform = [0.0, 0.2]}", "m3 = {uniform = [0.0, 1.5]}", "plant_error_fraction.m3",
     22, "a number in [0, 1)"),
    ("encoder_bits = 17", "encoder_bits = {uniform = [14, 17]}", "sensor.encoder_bits", 15,
     "use a value, a grid or a choice"),
    ("all = 5e-4", "all = [5e-4]", "geometry_error_m.all", 25, "{grid = [...]}"),
    ("[loop]", "[lop]", "lop", 11, "did you mean [loop]"),
    ("seed = 7", "seed = -1", "campaign.seed", 5, "a non-negative integer"),
    ("trials_per_cell = 2", "trials_per_cell = 2.5", "campaign.trials_per_cell", 4,
     "an integer"),
]


@pytest.mark.parametrize("old, new, key, line, says", BAD, ids=[b[2] for b in BAD])
def test_bad_toml_refused_with_key_and_line_nothing_written(tmp_path, capsys, old, new, key,
                                                            line, says):
    cfg = tiny(tmp_path, **{old: new})
    out = tmp_path / "out"
    rc, so, err = cli(capsys, "run", cfg, "--out", out)
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert f"{cfg}:{line}: " in lines[0], lines[0]
    assert key in lines[0] and says in lines[0], lines[0]
    assert not out.exists()


def test_contradictions_refused(tmp_path):
    base = TINY.format(trials=2, chunk=1, rate=250.0)
    with pytest.raises(ConfigError, match=r"sensor.counts_per_rev: encoder_bits and "
                                          r"counts_per_rev both set"):
        parse_config(base.replace("encoder_bits = 17", "encoder_bits = 17\ncounts_per_rev = 9"))
    with pytest.raises(ConfigError, match=r"<config>:11: controller.omega_rad_per_s: .* above π"):
        parse_config(base.replace("[loop]", "omega_rad_per_s = 900.0\n[loop]"))
    with pytest.raises(ConfigError, match=r"velocity noise applies to velocity"):
        parse_config(base.replace('velocity = "difference"',
                                  'velocity = "difference"\nvelocity_noise_std_rad_per_s = 0.1'))
    with pytest.raises(ConfigError, match=r"plant.distal_mass_kg: unknown key .* paper-table2 "
                                          "case only"):
        parse_config(base.replace('"paper-table2"', '"lpjts-demo"')
                     .replace("[controller]", "[plant]\ndistal_mass_kg = 0.02\n[controller]"))
    with pytest.raises(ConfigError, match=r"normal \[0.1, 0.2\] reaches outside"):
        parse_config(base.replace("all = 0.1", "all = {normal = [0.1, 0.2]}"))


def test_normalised_form_round_trips_and_hash_ignores_chunk_size():
    a = parse_config(TINY.format(trials=2, chunk=1, rate=250.0))
    b = parse_config(TINY.format(trials=2, chunk=5, rate=250.0))
    c = parse_config(TINY.format(trials=3, chunk=1, rate=250.0))
    assert CampaignConfig.from_dict(json.loads(json.dumps(a.to_dict()))).config_hash \
        == a.config_hash
    assert a.config_hash == b.config_hash != c.config_hash
    assert a.n_cells == 2 and a.cells() == [{"controller.eps": 0.1}, {"controller.eps": 0.2}]


def test_cells_are_the_cartesian_product_in_schema_order():
    cfg = parse_config(TINY.format(trials=1, chunk=1, rate=250.0).replace(
        "[loop]\nrate_hz = 250.0", "[loop]\nrate_hz = {grid = [250.0, 500.0, 1000.0]}"))
    assert cfg.n_cells == 6
    assert [cfg.cell_values(i) for i in range(6)] == cfg.cells()
    assert cfg.cells()[:4] == [{"controller.eps": 0.1, "loop.rate_hz": r} for r in
                               (250.0, 500.0, 1000.0)] + [{"controller.eps": 0.2,
                                                           "loop.rate_hz": 250.0}]


def test_trial_draws_follow_the_seed_specification():
    """Each trial's generator is SeedSequence(seed, spawn_key=(cell, trial)); it draws the
    random factors, then one U(-1, 1) per dynamic parameter, per geometric value, per joint
    offset (module docstring of pkmcross.experiments.campaigns.trial)."""
    cfg = parse_config(TINY.format(trials=3, chunk=1, rate=250.0))
    ctx = TrialContext(cfg)
    m = ctx.model
    for cell, trial in ((0, 0), (1, 2), (0, 2)):
        d = draw_trial(cfg, cell, trial, ctx)
        rng = np.random.default_rng(np.random.SeedSequence(7, spawn_key=(cell, trial)))
        m3_level = rng.uniform(0.0, 0.2)
        u_p = rng.uniform(-1, 1, len(m.dynamic_parameter_names))
        u_g = rng.uniform(-1, 1, len(m.geometry_parameter_names))
        u_o = rng.uniform(-1, 1, 2)
        assert d.values["plant_error_fraction.m3"] == m3_level
        levels = [m3_level if n == "m3" else 0.1 for n in m.dynamic_parameter_names]
        np.testing.assert_array_equal(list(d.plant_errors.values()), np.multiply(levels, u_p))
        np.testing.assert_array_equal(list(d.geometry_errors.values()), 5e-4 * u_g)
        np.testing.assert_array_equal(d.offsets, 8.7e-4 * u_o)
        assert d.values["controller.eps"] == (0.1, 0.2)[cell]
        # what is left of the stream is the sensor noise, drawn by simulate()
        assert d.rng.normal() == rng.normal()


def test_wilson_interval():
    """Wilson score interval, 95 % (Agresti & Coull 1998, table 1 style values)."""
    np.testing.assert_allclose(wilson(0, 10), (0.0, 0.27753), rtol=0, atol=1e-5)
    np.testing.assert_allclose(wilson(5, 10), (0.23659, 0.76341), rtol=0, atol=1e-5)
    np.testing.assert_allclose(wilson(1000, 1000), (0.99617, 1.0), rtol=0, atol=1e-5)


# --------------------------------------------------------------------------- running

@pytest.fixture(scope="module")
def inproc_client():
    """One in-process LocalCluster (one worker thread) for the module: the tests that use it
    neither stop nor scale it (those that do start their own, see test_campaign_probes)."""
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                           dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
    client = Client(cluster)
    yield client
    client.close()
    cluster.close()


@pytest.fixture(scope="module")
def stored_tiny(kernels, tmp_path_factory, inproc_client):
    """The tiny campaign (2 cells × 2 trials, chunks of 1) run once on ``inproc_client``:
    (config, its directory, run_campaign's summary). Tests that change the directory work
    on a copy."""
    tmp = tmp_path_factory.mktemp("stored_tiny")
    cfg = parse_config(tiny(tmp).read_text())
    out = tmp / "out"
    return cfg, out, run_campaign(cfg, out, client=inproc_client)


def test_campaign_on_in_process_local_cluster(kernels, tmp_path, inproc_client, stored_tiny):
    """Every trial stored once; a row is the same whatever the chunking and equals the
    trial run directly. (The report of this campaign, success per cell with its interval,
    is checked where the command-line run writes it: the end of
    test_resume_after_sigkill_stores_every_trial_exactly_once.)"""
    cfg, out1, s = stored_tiny
    out3 = tmp_path / "chunk3"
    assert s["trials_run"] == s["trials_stored"] == 4
    cfg3 = parse_config(tiny(tmp_path, chunk=3, name="c3.toml").read_text())
    run_campaign(cfg3, out3, client=inproc_client)
    r1, r3 = stored_rows(out1), stored_rows(out3)
    assert set(r1) == set(r3) == expected_ids(cfg)
    assert sorted(f.name for f in (out3 / "trials").iterdir()) == [
        "part-c000-t0000-n3.parquet", "part-c001-t0001-n1.parquet"]
    for tid in r1:
        same_row(r1[tid], r3[tid])
    same_row(r1["c001-t0001"], run_trial(cfg, 1, 1))
    drawn = [r["drawn.geometry_error_m.l11"] for r in r1.values()]
    assert len(set(drawn)) == 4                  # every trial its own draw
    assert all(r["campaign_id"] == cfg.campaign_id and r["status"] != "error"
               for r in r1.values())


def _start(args, log, env=ENV):
    return subprocess.Popen([sys.executable, *args], stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True, env=env)


def _stop(procs):
    for p in procs:
        if p.poll() is None:
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
    for p in procs:
        p.wait(timeout=30)


def test_campaign_through_scheduler_address(kernels, tmp_path, capsys):
    """`--scheduler` sends the same campaign to a running cluster (a scheduler started here,
    listening on TCP, and a `dask worker` process started here): the rows come from that
    worker and equal the in-process trials. (The scheduler runs in this process, on its own
    thread: the command reaches it through its TCP address like any other; the trials can
    only run on the separate worker process.)"""
    from distributed import Client, LocalCluster
    log = open(tmp_path / "dask.log", "w")
    procs = []
    scheduler = LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1",
                             dashboard_address=None,
                             scheduler_kwargs={"dashboard_address": ":0"})
    try:
        address = scheduler.scheduler_address
        assert address.startswith("tcp://127.0.0.1:")
        procs.append(_start(["-m", "distributed.cli.dask_worker", address, "--nthreads", "1",
                             "--nworkers", "1", "--no-dashboard", "--no-nanny"], log))
        cfg_path = tiny(tmp_path, trials=2, chunk=2)
        out = tmp_path / "out"
        rc, so, err = cli(capsys, "run", cfg_path, "--out", out, "--scheduler", address)
        assert rc == 0, err
        assert f"on scheduler {address}" in err
        cfg = parse_config(cfg_path.read_text())
        rows = stored_rows(out)
        assert set(rows) == expected_ids(cfg)
        same_row(rows["c000-t0001"], run_trial(cfg, 0, 1))
        with Client(address, timeout=30) as c:
            seen = c.run(lambda: (os.getpid(), sorted(__import__(
                "pkmcross.experiments.campaigns.trial", fromlist=["_CONTEXTS"])._CONTEXTS)))
        # the external worker, the only one, ran it
        assert list(seen.values()) == [(procs[0].pid, [cfg.config_hash])]
        meta = json.loads((out / "campaign.json").read_text())
        assert meta["runs"][-1]["where"] == f"scheduler {address}"
    finally:
        _stop(procs)
        scheduler.close()
        log.close()


#: a worker preload (imported in each worker process before it runs a task): the first
#: ``stored`` chunks run, every later one waits (until the run is killed). A chunk is sent by
#: reference to ``pkmcross.experiments.campaigns.run.run_chunk``, so the worker runs this wrapper.
#: (Dask imports a preload file and then reloads it, so the module runs twice: the
#: wrapper is installed once.)
_GATE = """\
import threading

import pkmcross.experiments.campaigns.run as run

if not hasattr(run, "_ungated"):
    _lock, _started = threading.Lock(), [0]

    def run_chunk(*args):
        with _lock:
            _started[0] += 1
            n = _started[0]
        if n > {stored}:
            threading.Event().wait(300)      # held here until the process is killed
        return run._ungated(*args)

    run._ungated, run.run_chunk = run.run_chunk, run_chunk
"""


def test_resume_after_sigkill_stores_every_trial_exactly_once(kernels, tmp_path, capsys,
                                                              inproc_client):
    """A real `python -m pkmcross.cli.campaign run` killed with SIGKILL mid-run (driver and
    worker processes): the finished chunks are stored, a resume runs exactly the others.

    The run is provably mid-way when killed: its worker runs two chunks and holds the third
    (a preload, ``_GATE``), so the kill lands with 2 of the 4 trials stored and the others
    submitted. Four trials in chunks of one are enough: two stored, two left to resume."""
    cfg_path = tiny(tmp_path)
    cfg = parse_config(cfg_path.read_text())
    out = tmp_path / "out"
    gate = tmp_path / "gate_after_two_chunks.py"
    gate.write_text(_GATE.format(stored=2))
    env = {**ENV, "DASK_DISTRIBUTED__WORKER__PRELOAD": json.dumps([str(gate)])}
    log = open(tmp_path / "run.log", "w")
    p = _start(["-m", "pkmcross.cli.campaign", "run", str(cfg_path), "--out", str(out),
                "--workers", "1"], log, env)
    try:
        t0 = time.time()
        while len(list((out / "trials").glob("part-*.parquet"))) < 2:
            assert p.poll() is None, (tmp_path / "run.log").read_text()
            assert time.time() - t0 < 120, "no chunk was stored"
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGKILL)                  # the driver and its workers
        p.wait(timeout=30)
    finally:
        _stop([p])
        log.close()
    assert p.returncode == -signal.SIGKILL
    before = CampaignStore(out).stored_ids()
    assert len(before) == 2, "the run was not killed mid-way"
    assert len(before) == len(set(before))
    meta = json.loads((out / "campaign.json").read_text())
    assert meta["runs"][-1]["status"] == "running"        # it never recorded its end
    p = plan(cfg, out, resume=True)
    assert p.stored == set(before) and len(p.pending) == cfg.n_trials - len(before)
    s = run_campaign(cfg, out, client=inproc_client, resume=True)
    assert s["trials_run"] == cfg.n_trials - len(before)
    ids = CampaignStore(out).stored_ids()
    assert len(ids) == len(set(ids)) == cfg.n_trials
    assert set(ids) == expected_ids(cfg)
    # the same command again finds nothing to do
    rc, so, err = cli(capsys, "run", cfg_path, "--out", out, "--workers", "1")
    assert rc == 0 and "running 0 in 0 chunk(s)" in err
    assert len(CampaignStore(out).stored_ids()) == cfg.n_trials
    # ... and writes the report of every stored trial (what `pkmcross campaign report`
    # writes): success per cell with its interval, the replay commands, the figures
    text = (out / "summary.md").read_text()
    assert "| 0 | 0.1 | 2 |" in text and "Wilson 95 %" in text
    assert "pkmcross campaign replay" in text
    figures = sorted(out.glob("*.png"))
    assert figures, "no figure written"
    for f in figures:
        assert f.stat().st_size > 10_000, f


def test_changed_config_refused_on_resume(tmp_path, capsys):
    cfg_path = tiny(tmp_path)
    cfg = parse_config(cfg_path.read_text())
    out = tmp_path / "out"
    store = CampaignStore(out)
    out.mkdir()
    store.write_meta(store.new_meta(cfg))
    before = {f.name: f.read_bytes() for f in out.iterdir()}
    changed = tiny(tmp_path, name="changed.toml", **{"eps = {grid = [0.1, 0.2]}":
                                                     "eps = {grid = [0.1, 0.3]}"})
    for extra in ([], ["--resume"]):
        rc, so, err = cli(capsys, "run", changed, "--out", out, *extra)
        assert rc == 2, err
        assert len(err.strip().splitlines()) == 1
        assert "changed: controller.eps (stored {\"grid\": [0.1, 0.2]}, now {\"grid\": " \
               "[0.1, 0.3]})" in err, err
        assert {f.name: f.read_bytes() for f in out.iterdir()} == before
    # a new chunk size is not a change of the campaign
    assert plan(parse_config(tiny(tmp_path, chunk=7, name="c7.toml").read_text()),
                out).meta is not None
    rc, so, err = cli(capsys, "run", tiny(tmp_path, name="r.toml"), "--out", tmp_path / "new",
                      "--resume")
    assert rc == 2 and "holds no campaign" in err
    assert not (tmp_path / "new").exists()


def test_replay_reproduces_the_stored_row(kernels, tmp_path, capsys, stored_tiny):
    import shutil
    out = tmp_path / "out"
    shutil.copytree(stored_tiny[1], out)           # its stored row is changed below
    rc, so, err = cli(capsys, "replay", out, "c001-t0000")
    assert rc == 0, so + err
    assert "replay reproduces all" in so and "DIFFERS" not in so
    assert (out / "replay" / "c001-t0000_fig5.png").stat().st_size > 10_000
    csv = (out / "replay" / "c001-t0000_timeseries.csv").read_text().splitlines()
    assert csv[0].startswith("t,") and len(csv) == 1 + 351
    # a stored value that the simulation does not give is reported, exit 1
    import pyarrow.parquet as pq
    f = next((out / "trials").glob("part-c001-t0000-*.parquet"))
    t = pq.read_table(f)
    col = t.column_names.index("peak_error.q11")
    t = t.set_column(col, "peak_error.q11",
                     [[t["peak_error.q11"][0].as_py() * (1 + 1e-15)]])
    pq.write_table(t, f)
    rc, so, err = cli(capsys, "replay", out, "c001-t0000")
    assert rc == 1
    assert "peak_error.q11" in so and "DIFFERS" in so
    rc, so, err = cli(capsys, "replay", out, "c009-t0000")
    assert rc == 2 and "not a trial of" in err


def test_numpy_backend_trial_equals_the_compiled_one(kernels, tmp_path):
    """loop.backend = "numpy" runs the readable path (numpy controller, numpy KKT plant,
    interpreted loop); the same trial's metrics agree with the compiled path's (a 1 ms plant
    step, the largest allowed, to keep the numpy run short)."""
    rows = {}
    for backend in ("compiled", "numpy"):
        p = tiny(tmp_path, trials=1, name=f"{backend}.toml",
                 **{"rate_hz = 250.0": f'rate_hz = 250.0\nbackend = "{backend}"',
                    "[plant_error_fraction]": "[plant]\ndt_s = 1e-3\n\n[plant_error_fraction]"})
        cfg = parse_config(p.read_text())
        rows[backend] = run_trial(cfg, 0, 0)
    a, b = rows["compiled"], rows["numpy"]
    assert a["status"] == b["status"] == "ok" and a["crossings_ok"] and b["crossings_ok"]
    for k in ("peak_error.q11", "peak_error.q21", "peak_abs_effort.q11",
              "max_effort_step_near_crossing", "final_position_error"):
        assert b[k] == pytest.approx(a[k], rel=1e-6, abs=1e-10), k


def test_lqr_trials_share_one_build_and_match_a_fresh_one(kernels, tmp_path):
    """controller.name = "lqr": the worker builds its tables once and copies them per trial;
    a trial run after another equals the same trial on a fresh worker context."""
    from pkmcross.experiments.campaigns import trial as T
    p = tiny(tmp_path, trials=2, **{"[controller]": '[controller]\nname = "lqr"'})
    cfg = parse_config(p.read_text())
    T._CONTEXTS.clear()
    first = run_trial(cfg, 0, 0)
    second = run_trial(cfg, 0, 1)
    ctx = T.context_for(cfg)
    assert len(ctx._controllers) == 1
    T._CONTEXTS.clear()
    fresh = run_trial(cfg, 0, 1)
    assert first["status"] == "ok" and first["crossings_ok"]
    same_row(second, fresh)


# --------------------------------------------------------------------------- metric names

#: the metric columns of the tiny (five-bar) campaign as pkmcross wrote them before
#: issue 21 (units in the names), and their names now
OLD_COLUMNS = {"peak_abs_tau_nm.q11": "peak_abs_effort.q11",
               "peak_abs_applied_tau_nm.q21": "peak_abs_applied_effort.q21",
               "peak_error_rad.q11": "peak_error.q11", "rms_error_rad.q21": "rms_error.q21",
               "peak_abs_tau_max_nm": "peak_abs_effort_max",
               "peak_error_max_rad": "peak_error_max", "max_tau_step_nm": "max_effort_step",
               "max_tau_step_near_crossing_nm": "max_effort_step_near_crossing",
               "final_position_error_m": "final_position_error",
               "max_loop_drift_m": "max_loop_drift", "time_sigma_below_1_s": "time_sigma_below_1",
               "time_sigma_p_below_1_s": "time_sigma_p_below_1", "crossing1.t_s": "crossing1.t"}


def _as_old_version(out):
    """Rename the metric columns of every chunk in ``out`` the way the previous release
    named them (every per-joint column, both joints)."""
    import pyarrow.parquet as pq
    back = {}
    for old, new in OLD_COLUMNS.items():
        base, _, joint = old.partition(".")
        if joint in ("q11", "q21"):
            for j in ("q11", "q21"):
                back[f"{new.split('.')[0]}.{j}"] = f"{base}.{j}"
        else:
            back[new] = old
    back["crossing2.t"] = "crossing2.t_s"
    for f in (out / "trials").glob("*.parquet"):
        t = pq.read_table(f)
        t = t.rename_columns([back.get(n, n) for n in t.column_names])
        pq.write_table(t.replace_schema_metadata({}), f)


def test_parquet_columns_carry_no_units_and_the_metadata_has_them(stored_tiny):
    """Every metric column under its new name (none ends in a unit), one column per metric,
    and each chunk's metadata gives the units: N·m and rad on the five-bar."""
    import pyarrow.parquet as pq
    _, out, _ = stored_tiny
    f = next((out / "trials").glob("*.parquet"))
    schema = pq.read_schema(f)
    names = schema.names
    assert set(OLD_COLUMNS.values()) <= set(names)
    assert not set(OLD_COLUMNS) & set(names)
    from pkmcross.experiments.campaigns.trial import metric_columns
    metrics = [c for c, _ in metric_columns(TrialContext(stored_tiny[0]))]
    assert set(metrics) <= set(names)
    assert not [c for c in metrics if c.split(".")[0].endswith(("_nm", "_rad", "_m", "_s", "_n"))
                or c.endswith("_s")]
    units = json.loads(schema.metadata[b"metric_units"])
    assert units["peak_abs_effort.q11"] == "N·m" and units["peak_error.q21"] == "rad"
    assert units["max_effort_step_near_crossing"] == "N·m"
    assert units["final_position_error"] == "m" and units["crossing1.t"] == "s"


def test_old_named_store_reports_replays_and_resumes(kernels, tmp_path, capsys, stored_tiny,
                                                     inproc_client, monkeypatch):
    """A store written before the renaming reads under the new names: the report is the
    same as the new store's (plus a warning that says so), a replay reproduces its rows, and
    --resume adds new-named chunks beside the old ones."""
    import shutil
    unrendered(monkeypatch)                     # what the report says, not its pixels
    cfg, new, _ = stored_tiny
    old = tmp_path / "old"
    shutil.copytree(new, old)
    _as_old_version(old)
    import pyarrow.parquet as pq
    assert "peak_abs_tau_nm.q11" in pq.read_schema(next((old / "trials").glob("*.parquet"))).names
    rows_new, rows_old = stored_rows(new), stored_rows(old)
    assert rows_old.keys() == rows_new.keys()
    for tid in rows_new:
        same_row(rows_old[tid], rows_new[tid])
    rc, so, err = cli(capsys, "report", old)
    assert rc == 0, so + err
    summary = (old / "summary.md").read_text()
    assert "written by an earlier pkmcross with units in their metric column names" in summary
    assert "| `peak_abs_effort.q11` | N·m |" in summary
    rc, so, err = cli(capsys, "replay", old, "c001-t0000")
    assert rc == 0 and "replay reproduces all" in so, so + err
    # resume: one chunk lost, run again, stored under the new names beside the old ones
    lost = next((old / "trials").glob("part-c001-t0001-*.parquet"))
    lost.unlink()
    s = run_campaign(cfg, old, client=inproc_client, resume=True)
    assert s["trials_run"] == 1 and s["trials_stored"] == 4
    again = next((old / "trials").glob("part-c001-t0001-*.parquet"))
    assert "peak_abs_effort.q11" in pq.read_schema(again).names
    store = CampaignStore(old)
    rows = {r["trial_id"]: r for r in store.read().to_pylist()}
    assert len(store.legacy_chunks) == 3
    for tid in rows_new:
        same_row(rows[tid], rows_new[tid])


@pytest.mark.parametrize("path", sorted((Path(__file__).parents[1] / "campaigns").glob("*.toml")),
                         ids=lambda p: p.name)
def test_every_shipped_campaign_is_accepted_as_written(path):
    """The campaign files the README lists load and validate (the checks a run makes before
    anything is written), each with at least one trial planned."""
    from pkmcross.experiments.campaigns.config import load_config
    cfg, _ = load_config(path)
    assert cfg.n_trials == cfg.n_cells * cfg.trials_per_cell > 0
    assert cfg.name == path.stem                   # the file is named after its campaign
