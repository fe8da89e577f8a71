"""Write an export directory: the C library's sources, its build files, the controller
file and the example real-time loop (``pkmcross export``).

::

    DIR/include/pkmcross.h      the interface
    DIR/src/*.c, *.h            the laws (hand-written C) and the robot's generated terms
    DIR/Makefile                `make -C DIR`: libpkmcross.a, libpkmcross.so, examples/rt_loop
    DIR/CMakeLists.txt          the same with CMake
    DIR/controller.pkm          the controller (docs/deploy.md)
    DIR/examples/rt_loop.c      the fixed-rate loop that measures itself
    DIR/examples/run.txt        a recorded run it replays (when given)
    DIR/export.json             what was exported, with which options

The tree is written into a hidden sibling directory and renamed onto DIR at the end, so DIR
never looks complete when it is not; an existing DIR is replaced only when it is empty or
holds a previous export (its ``export.json``), never a directory of other files.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from pathlib import Path

import numpy as np

from pkmcross.core.io import OutputError
from pkmcross.deploy import file as F
from pkmcross.deploy.config import ControllerData
from pkmcross.deploy.sources import CMAKELISTS, RT_LOOP, library_sources, makefile

__all__ = ["reference_rows", "check_out", "write_export", "MARKER", "run_text"]

#: the file that marks a directory as a pkmcross export
MARKER = "export.json"


def reference_rows(reference, rate_hz: float):
    """(t0, rows): the reference tabulated at t0 + k/rate_hz up to its end."""
    t0, t1 = float(reference.t_start), float(reference.t_end)
    N = int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1
    t = t0 + np.arange(N) / rate_hz
    return t0, F.table_rows(reference.tabulate(t)), t


def check_out(out) -> Path:
    """Refuse an output location the export cannot own (writes nothing)."""
    p = Path(out)
    if str(out) == "":
        raise OutputError("--out must name a directory, got ''")
    if p.exists():
        if not p.is_dir():
            raise OutputError(f"--out {p} exists and is not a directory")
        names = os.listdir(p)
        if names and MARKER not in names:
            raise OutputError(f"--out {p} already holds {len(names)} file(s) and no pkmcross "
                              f"{MARKER}; export writes only into a new or empty directory or "
                              "one holding a previous export: choose another --out or empty it")
        if not os.access(p, os.W_OK | os.X_OK) or not os.access(p.absolute().parent, os.W_OK):
            raise OutputError(f"--out {p} is not writable")
    else:
        anc = p.absolute().parent
        while not anc.exists() and anc != anc.parent:
            anc = anc.parent
        if not anc.is_dir() or not os.access(anc, os.W_OK | os.X_OK):
            raise OutputError(f"--out {p} cannot be created: {anc} is not a writable directory")
    return p


def run_text(t, qa, qa_dot) -> str:
    """examples/run.txt: a recorded run, one line per period: t qa... qa_dot..."""
    n = np.asarray(qa).shape[1]
    head = "# t " + " ".join(f"qa_{i}" for i in range(n)) + " " + \
        " ".join(f"qa_dot_{i}" for i in range(n)) + "\n"
    data = np.column_stack([t, qa, qa_dot])
    return head + "".join(" ".join(f"{v:.17g}" for v in row) + "\n" for row in data)


def write_export(out, data: ControllerData, rate_hz: float, t0: float, rows: np.ndarray,
                 run: str | None = None, info: dict | None = None) -> Path:
    """Write the export tree (see the module docstring) atomically onto ``out``."""
    out = check_out(out)
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    tmp = out.absolute().parent / f".{out.name}.partial-{secrets.token_hex(4)}"
    try:
        tmp.mkdir()
        files = dict(library_sources([data.robot]))
        files["Makefile"] = makefile(files)
        files["CMakeLists.txt"] = CMAKELISTS
        files["examples/rt_loop.c"] = RT_LOOP.read_text()
        if run is not None:
            files["examples/run.txt"] = run
        for rel, text in files.items():
            p = tmp / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_text(text)
        F.write(tmp / "controller.pkm", data, rate_hz, t0, rows)
        meta = dict(info or {}, robot=data.robot.name, law=data.law, estimator=data.estimator,
                    rate_hz=rate_hz, t0=t0, samples=int(rows.shape[0]),
                    format_version=F.VERSION, files=sorted([*files, "controller.pkm"]))
        (tmp / MARKER).write_text(json.dumps(meta, indent=2) + "\n")
        old = None
        if out.exists():
            old = out.absolute().parent / f".{out.name}.old-{secrets.token_hex(4)}"
            os.replace(out, old)
        os.replace(tmp, out)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out
