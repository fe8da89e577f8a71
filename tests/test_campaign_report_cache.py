"""The campaign report redraws its figures exactly when what they are drawn from changed
(``report.json`` holds the fingerprint of the stored chunks, configuration, heatmap
factors and code, and the SHA-256 of each figure), and a run plans its row schema once per
configuration (the same schema as one built from a fresh trial context).

The campaign is the tiny one of test_campaigns (2 cells × 2 trials at 250 Hz), run on an
in-process cluster. Drawing the figures is what these tests spend their time on: the first
report of the 3-trial directory is drawn once (``drawn``) and each test starts from a copy.
"""

from __future__ import annotations

import json
import shutil

import pytest
from test_campaigns import cli, same_row, tiny, unrendered

from pkmcross.experiments.campaigns import (
    CampaignStore,
    parse_config,
    plan,
    run_campaign,
)
from pkmcross.experiments.campaigns import report as report_mod
from pkmcross.experiments.campaigns import run as run_mod
from pkmcross.experiments.campaigns.report import FIGURES, REPORT_STATE, write_report
from pkmcross.experiments.campaigns.store import arrow_schema
from pkmcross.experiments.campaigns.trial import TrialContext, columns, metric_units


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                           dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"})
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def partial(kernels, tmp_path_factory, client):
    """(config, TOML path, directory holding 3 of the 4 trials)."""
    tmp = tmp_path_factory.mktemp("report_cache")
    path = tiny(tmp)
    cfg = parse_config(path.read_text())
    out = tmp / "out"
    run_campaign(cfg, out, client=client, limit=3)
    return cfg, path, out


@pytest.fixture(scope="module")
def drawn(partial, tmp_path_factory):
    """(directory, write_report's result): a copy of ``partial`` with its first report
    drawn. Tests work on a copy of the directory."""
    out = tmp_path_factory.mktemp("report_drawn") / "out"
    shutil.copytree(partial[2], out)
    return out, write_report(out)


def figures(out) -> dict:
    """name → (bytes, mtime_ns) of the figures in ``out``."""
    return {f: ((out / f).read_bytes(), (out / f).stat().st_mtime_ns)
            for f in FIGURES if (out / f).is_file()}


def test_a_run_that_adds_rows_redraws(partial, drawn, tmp_path, client, capsys):
    cfg, path, _ = partial
    out = tmp_path / "out"
    shutil.copytree(drawn[0], out)
    first = drawn[1]                   # the first report of the 3 trials, drawn from nothing
    assert first["figures_redrawn"] and (out / REPORT_STATE).is_file()
    drawn = figures(out)
    assert set(drawn) == {f.name for f in first["figures"]} and len(drawn) >= 3
    assert "3/3 trials" in first["headline"] and "1 of 4 not run yet" in first["headline"]
    # the same rows again: the figures are kept as they are, the summary is the same text
    # (the summary names its directory: compared between two reports of the copy)
    again = write_report(out)
    assert not again["figures_redrawn"]
    assert again["figures"] == [out / f.name for f in first["figures"]]
    assert figures(out) == drawn
    summary = (out / "summary.md").read_text()
    assert not write_report(out)["figures_redrawn"]
    assert figures(out) == drawn
    assert (out / "summary.md").read_text() == summary
    # ... and they are what drawing them again gives, byte for byte
    (out / REPORT_STATE).unlink()
    assert write_report(out)["figures_redrawn"]
    assert {f: b for f, (b, _) in figures(out).items()} == {f: b for f, (b, _) in drawn.items()}
    drawn = figures(out)
    # a run that stores the last trial: the report is drawn again from all four
    s = run_campaign(cfg, out, client=client)
    assert s["trials_run"] == 1 and s["trials_stored"] == 4
    after = write_report(out)
    assert after["figures_redrawn"]
    assert "not run yet" not in after["headline"] and "4/4" in after["headline"]
    now = figures(out)
    assert set(now) == set(drawn)
    assert all(now[f][1] != drawn[f][1] for f in now), "a figure was not drawn again"
    assert now["hist_peak_tau.png"][0] != drawn["hist_peak_tau.png"][0]   # 4 trials, not 3
    state = json.loads((out / REPORT_STATE).read_text())
    assert state["figures"] == [[f.name, report_mod._sha256(f)] for f in after["figures"]]
    # the command-line run with nothing to run writes the summary, keeps the figures
    rc, _, err = cli(capsys, "run", path, "--out", out, "--workers", "1")
    assert rc == 0 and "running 0 in 0 chunk(s)" in err, err
    assert figures(out) == now
    assert "3 run(s)" in (out / "summary.md").read_text()        # the summary is new


@pytest.mark.parametrize("change", ["chunk bytes", "chunk removed", "figure removed",
                                    "figure edited", "state edited", "heatmap", "format"])
def test_anything_the_figures_depend_on_redraws(drawn, tmp_path, change, monkeypatch):
    out = tmp_path / "out"
    shutil.copytree(drawn[0], out)            # drawn: the copy's report vouches for it
    assert drawn[1]["figures_redrawn"]
    assert not write_report(out)["figures_redrawn"]
    if change != "heatmap":                   # the only test that renders the heatmaps
        unrendered(monkeypatch)
    heatmap = None
    chunks = CampaignStore(out).part_files()
    if change == "chunk bytes":          # the same rows, written again: other bytes
        import pyarrow.parquet as pq
        t = pq.read_table(chunks[0])
        pq.write_table(t, chunks[0], compression="gzip")
    elif change == "chunk removed":
        chunks[-1].unlink()
    elif change == "figure removed":
        (out / "hist_peak_error.png").unlink()
    elif change == "figure edited":
        with open(out / "hist_peak_tau.png", "ab") as f:
            f.write(b"\0")
    elif change == "state edited":
        state = json.loads((out / REPORT_STATE).read_text())
        state["fingerprint"] = "0" * 64
        (out / REPORT_STATE).write_text(json.dumps(state))
    elif change == "heatmap":
        heatmap = ("controller.eps", "plant_error_fraction.m3")
    elif change == "format":
        monkeypatch.setattr(report_mod, "_FIGURES_FORMAT", report_mod._FIGURES_FORMAT + 1)
    rep = write_report(out, heatmap=heatmap)
    assert rep["figures_redrawn"], change
    assert all((out / f).is_file() for f in rep["figures"])
    assert not write_report(out, heatmap=heatmap)["figures_redrawn"]


def test_a_report_killed_while_drawing_vouches_for_nothing(drawn, tmp_path, monkeypatch):
    out = tmp_path / "out"
    shutil.copytree(drawn[0], out)            # a drawn report: report.json is there
    assert (out / REPORT_STATE).is_file()
    unrendered(monkeypatch)
    real = report_mod._hist

    def dies(*a, **k):
        raise KeyboardInterrupt

    # a redraw (the chunks changed) that is killed after its first figure: no report.json
    chunks = CampaignStore(out).part_files()
    chunks[-1].unlink()
    monkeypatch.setattr(report_mod, "_hist", dies)
    with pytest.raises(KeyboardInterrupt):
        write_report(out)
    assert not (out / REPORT_STATE).exists()
    monkeypatch.setattr(report_mod, "_hist", real)
    assert write_report(out)["figures_redrawn"]
    assert (out / REPORT_STATE).is_file()


def test_the_digest_covers_what_is_read(partial, tmp_path):
    import hashlib
    _, _, src = partial
    out = tmp_path / "out"
    shutil.copytree(src, out)
    store = CampaignStore(out)
    d1, d2 = hashlib.sha256(), hashlib.sha256()
    t1, bad = store.read(skip_unreadable=True, digest=d1)
    t2 = store.read()
    assert not bad and t1.schema.equals(t2.schema, check_metadata=True)
    assert t1.num_rows == t2.num_rows == 3
    for a, b in zip(t1.to_pylist(), t2.to_pylist()):   # the same rows, parsed from its bytes
        same_row(a, b)
    (store.trials / "part-c009-t0000-n1.parquet").write_bytes(b"not parquet")
    t3, bad = store.read(skip_unreadable=True, digest=d2)
    assert t3.num_rows == 3 and len(bad) == 1
    assert d1.hexdigest() != d2.hexdigest()           # an unreadable chunk is seen too


def test_plan_builds_the_schema_once_per_configuration(partial, tmp_path, client,
                                                        monkeypatch):
    cfg, _, src = partial
    calls = []

    def counted(c, ctx):
        calls.append(c.config_hash)
        return columns(c, ctx)

    monkeypatch.setattr(run_mod, "columns", counted)
    monkeypatch.setattr(run_mod, "_SCHEMAS", {})
    out = tmp_path / "out"
    shutil.copytree(src, out)
    s = run_campaign(cfg, out, client=client)       # plan, then execute's plan under the lock
    assert s["trials_run"] == 1
    assert calls == [cfg.config_hash]
    p = plan(cfg, out)
    assert calls == [cfg.config_hash]
    ctx = TrialContext(cfg)
    fresh = arrow_schema(columns(cfg, ctx), {"campaign_id": cfg.campaign_id,
                                             "config_hash": cfg.config_hash,
                                             "metric_units": json.dumps(metric_units(ctx),
                                                                        ensure_ascii=False)})
    assert p.schema.equals(fresh, check_metadata=True)
    # another configuration (other factors, so other columns) gets its own schema
    other = parse_config(tiny(tmp_path, name="o.toml", **{
        "m3 = {uniform = [0.0, 0.2]}": "m3 = {uniform = [0.0, 0.2]}\nzz11 = 0.05"}).read_text())
    q = plan(other, tmp_path / "other")
    assert calls == [cfg.config_hash, other.config_hash]
    assert "plant_error_fraction.zz11" in q.schema.names
    assert "plant_error_fraction.zz11" not in p.schema.names
    octx = TrialContext(other)
    assert q.schema.equals(arrow_schema(columns(other, octx),
                                        {"campaign_id": other.campaign_id,
                                         "config_hash": other.config_hash,
                                         "metric_units": json.dumps(metric_units(octx),
                                                                    ensure_ascii=False)}),
                           check_metadata=True)
