"""The campaign directory: its description, a Parquet dataset of finished chunks, a lock.

::

    DIR/campaign.json              normalised config, its hash, the campaign id, the runs
    DIR/trials/part-<first trial id>-n<count>.parquet    one file per finished chunk
    DIR/summary.md, DIR/*.png      the report (pkmcross.experiments.campaigns.report)
    DIR/report.json                what its figures were drawn from (redrawn when it changes)
    DIR/replay/<trial id>_*        what ``pkmcross campaign replay`` writes

Every file is written to a hidden temporary name and renamed (:func:`pkmcross.core.io.atomic_path`),
so the dataset is exactly the set of finished chunks: a killed run loses only unfinished
work, and a resume is "skip the trial ids already stored". A chunk's file is named after its
first trial, which is never stored when the chunk is made, so names never collide. A run
holds an exclusive lock on DIR (``flock``): two runs cannot write the same campaign at once.

Metric columns carry no unit in their names (issue 21); each chunk's Parquet metadata
records their units (``metric_units``, JSON). A chunk written by an earlier pkmcross, whose
metric columns were named with units (``peak_abs_tau_nm.q11``, ``peak_error_m.rho1``,
``final_position_error_m``, ``crossing1.t_s``…), is read under the new names
(:func:`legacy_column`): such a campaign still reports, replays and resumes (its new chunks
are written under the new names), and :attr:`CampaignStore.legacy_chunks` lists those read so.
"""

from __future__ import annotations

import json
import os
import re
from datetime import datetime, timezone
from pathlib import Path

from pkmcross.core.errors import InputError
from pkmcross.core.io import atomic_path, is_partial, write_json
from pkmcross.experiments.campaigns.config import CampaignConfig
from pkmcross.simulation.metrics import RENAMED_METRICS

__all__ = ["CampaignStore", "StoreError", "arrow_schema", "legacy_column", "META", "TRIALS"]

#: the campaign's metadata file in its output directory
META = "campaign.json"
#: the folder of the finished chunks (Parquet) in the output directory
TRIALS = "trials"


class StoreError(InputError):
    """A campaign directory that cannot be used (the message names it and says why)."""


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


#: metric column names of earlier releases (units in the name, one name per mechanism) → now
_LEGACY_PATTERNS = (
    (re.compile(r"peak_abs_tau_(?:nm|n)\.(.+)"), r"peak_abs_effort.\1"),
    (re.compile(r"peak_abs_applied_tau_(?:nm|n)\.(.+)"), r"peak_abs_applied_effort.\1"),
    (re.compile(r"peak_error_(?:rad|m)\.(.+)"), r"peak_error.\1"),
    (re.compile(r"rms_error_(?:rad|m)\.(.+)"), r"rms_error.\1"),
    (re.compile(r"peak_abs_tau_max_(?:nm|n)"), "peak_abs_effort_max"),
    (re.compile(r"peak_error_max_(?:rad|m)"), "peak_error_max"),
    (re.compile(r"max_tau_step_(?:nm|n)"), "max_effort_step"),
    (re.compile(r"max_tau_step_near_crossing_(?:nm|n)"), "max_effort_step_near_crossing"),
    (re.compile(r"crossing(\d+)\.t_s"), r"crossing\1.t"),
)


def legacy_column(name: str) -> str | None:
    """The column name now of a metric column named by an earlier pkmcross (None when
    ``name`` is not one).

    >>> legacy_column("peak_abs_tau_n.rho1"), legacy_column("final_position_error_m")
    ('peak_abs_effort.rho1', 'final_position_error')
    """
    for pat, new in _LEGACY_PATTERNS:
        if pat.fullmatch(name):
            return pat.sub(new, name)
    return RENAMED_METRICS.get(name)


def _renamed_legacy(table):
    """``table`` with its legacy metric column names replaced (and whether any was)."""
    names = table.column_names
    new = [legacy_column(n) or n for n in names]
    return (table, False) if new == names else (table.rename_columns(new), True)


def arrow_schema(cols, metadata=None):
    """pyarrow schema of (name, type) columns (see :func:`pkmcross.experiments.campaigns.trial.columns`)."""
    import pyarrow as pa
    types = {"int64": pa.int64(), "float64": pa.float64(), "bool": pa.bool_(),
             "string": pa.string(), "list<int64>": pa.list_(pa.int64())}
    return pa.schema([pa.field(n, types[t]) for n, t in cols],
                     metadata={k: str(v) for k, v in (metadata or {}).items()})


class CampaignStore:
    """A campaign directory (see the module docstring)."""

    def __init__(self, path):
        self.path = Path(path)
        self.trials = self.path / TRIALS
        self._fd = None
        #: chunks the last :meth:`read` found with the metric column names of an earlier
        #: release (read under the new names)
        self.legacy_chunks = []

    # ---- checks, without side effects -----------------------------------------------
    def meta(self) -> dict | None:
        """The stored ``campaign.json``, or None when there is none."""
        f = self.path / META
        if not f.is_file():
            return None
        try:
            meta = json.loads(f.read_text())
        except (OSError, ValueError):
            raise StoreError(f"{f} is not a pkmcross campaign description (unreadable or "
                             "damaged)") from None
        if not isinstance(meta, dict) or meta.get("tool") != "pkmcross" \
                or meta.get("kind") != "campaign" or "config" not in meta:
            raise StoreError(f"{f} is not a pkmcross campaign description")
        return meta

    def check_new_or_same(self, cfg, resume: bool = False) -> dict | None:
        """Refuse a directory that holds something else or another campaign; returns the
        stored description (None for a new campaign). Writes nothing."""
        p = self.path
        if p.exists() and not p.is_dir():
            raise StoreError(f"--out {p} exists and is not a directory")
        meta = self.meta() if p.is_dir() else None
        if meta is None:
            if resume:
                raise StoreError(f"--resume: {p} holds no campaign (no {META}); run without "
                                 "--resume to start one")
            if p.is_dir():
                others = sorted(n for n in os.listdir(p) if not is_partial(n))
                if others:
                    shown = ", ".join(others[:3]) + (", …" if len(others) > 3 else "")
                    raise StoreError(f"--out {p} already holds {len(others)} file(s) ({shown}) "
                                     f"and no {META}; a campaign is written into a new or "
                                     "empty directory, or resumed in its own")
                if not os.access(p, os.W_OK | os.X_OK):
                    raise StoreError(f"--out {p} is not writable")
            else:
                anc = p.absolute().parent
                while not anc.exists() and anc != anc.parent:
                    anc = anc.parent
                if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
                    raise StoreError(f"--out {p} cannot be created ({anc} is not a writable "
                                     "directory)")
            return None
        if meta.get("config_hash") != cfg.config_hash:
            try:
                legacy = CampaignConfig.from_dict(meta["config"]).config_hash == cfg.config_hash
            except Exception:
                legacy = False
            if legacy:
                raise StoreError(f"--out {p} holds campaign {meta.get('campaign_id')}, written "
                                 "by an earlier pkmcross whose configuration hash also covered "
                                 "the description: its rows carry that hash, so it cannot be "
                                 "resumed by this version; choose another --out")
            raise StoreError(f"--out {p} holds campaign {meta.get('campaign_id')} with another "
                             f"configuration; changed: {_changes(meta['config'], cfg.to_dict())}"
                             ". A changed campaign cannot be resumed into the same directory: "
                             "choose another --out (or restore the configuration)")
        if not os.access(p, os.W_OK | os.X_OK):
            raise StoreError(f"--out {p} is not writable")
        return meta

    # ---- the lock --------------------------------------------------------------------
    def lock(self):
        """Take the output directory's exclusive lock (created if needed).

        Raises :class:`StoreError` when another run holds it."""
        import fcntl
        self.path.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDONLY)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise StoreError(f"--out {self.path} is in use by another pkmcross campaign "
                             "run") from None
        self._fd = fd

    def unlock(self):
        """Release the lock (no-op when not held)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    @property
    def locked(self) -> bool:
        """Whether this object holds the directory's lock."""
        return self._fd is not None

    def try_lock(self) -> bool:
        """Take the lock if no other run holds it (True), else False; never waits."""
        try:
            self.lock()
        except StoreError:
            return False
        return True

    # ---- description -----------------------------------------------------------------
    def write_meta(self, meta: dict):
        """Write ``campaign.json`` atomically."""
        write_json(self.path / META, meta)

    def new_meta(self, cfg, toml_text=None, source=None) -> dict:
        """The ``campaign.json`` content of a new campaign of configuration ``cfg`` (the TOML
        text and its source path kept with it)."""
        return {"tool": "pkmcross", "kind": "campaign", "format": 1,
                "campaign_id": cfg.campaign_id, "config_hash": cfg.config_hash,
                "config": cfg.to_dict(), "source": source, "toml": toml_text,
                "n_cells": cfg.n_cells, "trials_per_cell": cfg.trials_per_cell,
                "n_trials": cfg.n_trials, "cells": cfg.cells(), "created": _now(), "runs": []}

    # ---- the dataset -----------------------------------------------------------------
    def part_files(self) -> list:
        """The finished chunks (Parquet files), sorted; partial files are left out."""
        if not self.trials.is_dir():
            return []
        return sorted(f for f in self.trials.iterdir()
                      if f.suffix == ".parquet" and not is_partial(f.name))

    def clean_partial(self):
        """Remove temporary files a killed run left behind (never a finished chunk)."""
        for d in (self.trials, self.path):
            if d.is_dir():
                for f in d.iterdir():
                    if is_partial(f.name):
                        f.unlink(missing_ok=True)

    def stored_ids(self) -> list:
        """Trial ids of every stored row (with repetitions, if any); StoreError naming a
        chunk that cannot be read, and what to do about it."""
        import pyarrow.parquet as pq
        ids = []
        for f in self.part_files():
            try:
                ids += pq.read_table(f, columns=["trial_id"]).column(0).to_pylist()
            except Exception as e:
                raise StoreError(f"{f} is not a readable Parquet chunk ({_first_line(e)}): "
                                 f"{_CORRUPT_ADVICE}") from None
        return ids

    def write_chunk(self, rows: list, schema) -> Path:
        """Write one finished chunk atomically; returns its path."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        self.trials.mkdir(parents=True, exist_ok=True)
        name = f"part-{rows[0]['trial_id']}-n{len(rows)}.parquet"
        table = pa.Table.from_pylist(rows, schema=schema)
        with atomic_path(self.trials / name) as tmp:
            pq.write_table(table, tmp)
        return self.trials / name

    def read(self, skip_unreadable: bool = False, digest=None):
        """Every stored row as one pyarrow Table (None when nothing is stored). A chunk that
        cannot be read raises StoreError naming it, or with ``skip_unreadable`` is left out:
        then ``(table, [unreadable paths])`` is returned.

        ``digest`` (a :mod:`hashlib` object): updated with the name and the bytes of every
        chunk file, in order, the very bytes the table is parsed from (a chunk stored while
        this reads is in both or in neither), so equal digests mean equal rows.

        Chunks of an earlier release are read under today's column names (see the module
        docstring) and listed in :attr:`legacy_chunks`."""
        import pyarrow as pa
        import pyarrow.parquet as pq
        tables, bad = [], []
        self.legacy_chunks = []
        for f in self.part_files():
            try:
                if digest is None:
                    t = pq.read_table(f)
                else:
                    try:
                        raw = f.read_bytes()
                    except OSError:
                        digest.update(f"{f.name}\0unreadable\0".encode())
                        raise
                    digest.update(f"{f.name}\0{len(raw)}\0".encode())
                    digest.update(raw)
                    t = pq.read_table(pa.BufferReader(raw))
            except Exception as e:
                if not skip_unreadable:
                    raise StoreError(f"{f} is not a readable Parquet chunk "
                                     f"({_first_line(e)}): {_CORRUPT_ADVICE}") from None
                bad.append(f)
                continue
            t, legacy = _renamed_legacy(t)
            tables.append(t)
            if legacy:
                self.legacy_chunks.append(f)
        try:
            table = pa.concat_tables(tables) if tables else None
        except pa.ArrowInvalid as e:
            raise StoreError(f"the chunks of {self.trials} do not share their columns "
                             f"({_first_line(e)}): written by pkmcross versions whose rows "
                             "differ beyond the renamed metrics; report them apart") from None
        return (table, bad) if skip_unreadable else table


_CORRUPT_ADVICE = ("delete it and run the same `pkmcross campaign run` again (or with "
                   "--resume): the trials it held are run again")


def _first_line(e) -> str:
    return " ".join(str(e).split())[:200] or type(e).__name__


def _flat(d, prefix=""):
    out = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}{k}."))
    else:
        out[prefix[:-1]] = d
    return out


def _changes(old: dict, new: dict) -> str:
    """What differs between two normalised configs (the hashed part), in words."""
    o, n = _flat(old), _flat(new)
    skip = ("campaign.chunk_size", "campaign.description", "given")
    diffs = []
    for k in sorted(set(o) | set(n)):
        if k.startswith(skip):
            continue
        if o.get(k) != n.get(k):
            key = k.removeprefix("factors.")
            key = key.rsplit(".", 1)[0] if key.rsplit(".", 1)[-1] in (
                "value", "grid", "uniform", "normal", "choice", "clip") else key
            diffs.append(f"{key} (stored {_short(old, k)}, now {_short(new, k)})")
    seen, out = set(), []
    for d in diffs:
        k = d.split(" (")[0]
        if k not in seen:
            seen.add(k)
            out.append(d)
    return "; ".join(out[:6]) + (f"; and {len(out) - 6} more" if len(out) > 6 else "") \
        if out else "(the hash only)"


def _short(cfg: dict, flat_key: str) -> str:
    parts = flat_key.split(".")
    if parts[0] == "factors":
        key = ".".join(parts[1:])
        for k, v in cfg.get("factors", {}).items():
            if key.startswith(k + ".") or key == k:
                return json.dumps(v, ensure_ascii=False)
        return "default"
    v = cfg
    for p in parts:
        if not isinstance(v, dict) or p not in v:
            return "absent"
        v = v[p]
    return json.dumps(v, ensure_ascii=False)
