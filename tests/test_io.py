"""Atomic writes and the run directory of :mod:`pkmcross.core.io`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pkmcross.core import io


def test_failed_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path):
    f = tmp_path / "metrics.json"
    io.write_json(f, {"a": 1})
    with pytest.raises(RuntimeError, match="writer died"):
        with io.atomic_path(f, keep_suffix=False) as tmp:
            tmp.write_text('{"a": ')                 # half a file, then the writer fails
            raise RuntimeError("writer died")
    assert json.loads(f.read_text()) == {"a": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]


def test_temporary_names_are_hidden_and_marked(tmp_path):
    with io.atomic_path(tmp_path / "fig.png") as tmp:
        assert tmp.parent == tmp_path and tmp.name.startswith(".fig.png.partial-")
        assert tmp.suffix == ".png" and io.is_partial(tmp.name)
        tmp.write_bytes(b"png")
    with io.atomic_path(tmp_path / "data.csv", keep_suffix=False) as tmp:
        assert not tmp.name.endswith(".csv") and io.is_partial(tmp.name)
        tmp.write_text("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.csv", "fig.png"]
    assert not io.is_partial("metrics.json") and not io.is_partial(".hidden")


def test_nan_becomes_null_and_csv_round_trips(tmp_path):
    io.write_json(tmp_path / "a.json", {"x": np.array([1.0, np.nan]), "y": np.float64(np.inf)})
    assert json.loads((tmp_path / "a.json").read_text()) == {"x": [1.0, None], "y": None}
    io.write_csv(tmp_path / "a.csv", {"t": [0, 1], "x": [2.5, 3.5]})
    assert (tmp_path / "a.csv").read_text().splitlines() == ["t,x", "0,2.5", "1,3.5"]


def test_run_directory_records_files_and_refuses_unplanned_ones(tmp_path):
    d = tmp_path / "run"
    rd = io.RunDirectory(d, command="test", requested={"n": 3}, planned=["a.json", "b.png"],
                         argv=["pkmcross", "test"])
    rd.check()
    assert not d.exists()                                 # check writes nothing
    with rd.open():
        rd.write_json("a.json", {"k": 1})
        with pytest.raises(RuntimeError, match="not among the planned files"):
            rd.write_json("c.json", {})
        m = json.loads((d / "manifest.json").read_text())
        assert m["complete"] is False and m["status"] == "running"
        assert list(m["files"]) == ["a.json"] and m["files"]["a.json"]["bytes"] > 0
        rd.finish()
    m = json.loads((d / "manifest.json").read_text())
    assert m["complete"] is True and m["requested"] == {"n": 3} and m["argv"] == ["pkmcross", "test"]


def test_failed_figure_write_leaves_neither_result_nor_record(tmp_path):
    d = tmp_path / "run"
    rd = io.RunDirectory(d, command="test", requested={}, planned=["b.png"])
    with pytest.raises(ValueError, match="plot failed"):
        with rd.open():
            with rd.file("b.png") as tmp:
                tmp.write_bytes(b"\x89PNG half")
                raise ValueError("plot failed")
    assert sorted(p.name for p in d.iterdir()) == ["manifest.json"]
    m = json.loads((d / "manifest.json").read_text())
    assert m["files"] == {} and m["status"] == "failed" and "plot failed" in m["error"]


@pytest.mark.parametrize("write, data, read", [
    (io.write_json, {"a": 2}, lambda p: json.loads(p.read_text())),
    (io.write_csv, {"a": [2.0]}, lambda p: p.read_text()),
    (io.write_text, "new", lambda p: p.read_text())])
def test_a_write_killed_before_its_rename_leaves_the_old_file_whole(tmp_path, monkeypatch,
                                                                    write, data, read):
    f = tmp_path / "result"
    write(f, {"a": 1} if write is io.write_json else {"a": [1.0]} if write is io.write_csv
          else "old")
    before = read(f)

    def killed(*a, **kw):
        raise KeyboardInterrupt               # the process dies between write and rename

    monkeypatch.setattr(io.os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        write(f, data)
    assert read(f) == before
    assert [p.name for p in tmp_path.iterdir()] == ["result"]
