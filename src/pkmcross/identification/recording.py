"""A recording of a robot's motion: the DATA.csv format, read from text (issue 24).

Header row ``t,qa1,…,qan,tau1,…,taun`` (optional ``qad1,…,qadn``, measured joint rates),
SI units (s; rad or m; N·m or N), one row per sample, times strictly increasing at a
constant period (the zero-phase filter of the identification needs a uniform rate). Every
refusal names the line (1 = the header) and the column.

Math only: parsing of text the caller read; no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from pkmcross.core.errors import InputError

__all__ = [
    "MIN_SAMPLES",
    "PERIOD_TOL",
    "Recording",
    "RecordingError",
    "parse_recording",
    "recording_text",
]

#: fewest rows a recording may have (the filter's edges alone take 2 × 3/f_c seconds)
MIN_SAMPLES = 200
#: largest deviation of a sampling period from the median one, as a fraction of it
PERIOD_TOL = 0.01


class RecordingError(InputError):
    """A recording refused; the message names the line and/or the column."""


@dataclass(frozen=True)
class Recording:
    """t (N,) s; qa (N, n); tau (N, n); qa_dot (N, n) or None; ``lines`` (N,) the file line
    of each row (the header is line 1)."""

    t: np.ndarray
    qa: np.ndarray
    tau: np.ndarray
    qa_dot: np.ndarray | None = None
    lines: np.ndarray | None = None
    source: str = "<recording>"

    @property
    def n(self) -> int:
        """The number of actuated joints recorded."""
        return self.qa.shape[1]

    @property
    def rate_hz(self) -> float:
        """The sampling rate (Hz): 1 / the median sample period."""
        return float(1.0 / np.median(np.diff(self.t)))


def _columns(n: int, with_rates: bool) -> list:
    cols = ["t"] + [f"qa{i + 1}" for i in range(n)] + [f"tau{i + 1}" for i in range(n)]
    return cols + ([f"qad{i + 1}" for i in range(n)] if with_rates else [])


def parse_recording(text: str, n_dof: int, source: str = "<recording>",
                    min_samples: int = MIN_SAMPLES) -> Recording:
    """The :class:`Recording` in ``text`` for a robot of ``n_dof`` actuated joints, or a
    :class:`RecordingError` naming what is wrong: no header, a missing or unknown column,
    the wrong number of joints, a row of the wrong length, a value that is not a finite
    number (line, column), times that do not increase (line), a non-uniform period (line),
    fewer than ``min_samples`` rows."""
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise RecordingError(f"{source}: empty, or no header on line 1; expected "
                             f"{','.join(_columns(n_dof, False))}")
    header = [h.strip() for h in lines[0].split(",")]
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise RecordingError(f"{source}, line 1: columns {dup} appear twice")
    joints = sorted(int(h[2:]) for h in header if h.startswith("qa") and h[2:].isdigit())
    taus = sorted(int(h[3:]) for h in header if h.startswith("tau") and h[3:].isdigit())
    k = max(joints + taus + [0])
    if k and k != n_dof and (joints == list(range(1, k + 1)) or taus == list(range(1, k + 1))):
        raise RecordingError(f"{source}, line 1: the recording has {k} joints "
                             f"(qa1…qa{k}, tau1…tau{k}); the robot has {n_dof}")
    rates = any(h.startswith("qad") for h in header)
    want = _columns(n_dof, rates)
    missing = [c for c in want if c not in header]
    if missing:
        raise RecordingError(f"{source}, line 1: missing column(s) {missing}; expected the "
                             f"header {','.join(_columns(n_dof, False))} (optional "
                             f"{','.join(f'qad{i + 1}' for i in range(n_dof))})")
    unknown = [c for c in header if c not in want]
    if unknown:
        raise RecordingError(f"{source}, line 1: unknown column(s) {unknown}; expected only "
                             f"{','.join(want)}")
    idx = [header.index(c) for c in want]
    rows, where = [], []
    for ln, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(header):
            raise RecordingError(f"{source}, line {ln}: {len(cells)} values; expected "
                                 f"{len(header)} (one per column of the header)")
        vals = []
        for c, j in zip(want, idx):
            cell = cells[j].strip()
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise RecordingError(f"{source}, line {ln}, column {c!r}: {cell!r} is not a "
                                     "finite number")
            vals.append(v)
        rows.append(vals)
        where.append(ln)
    if len(rows) < min_samples:
        raise RecordingError(f"{source}: {len(rows)} samples; expected at least {min_samples} "
                             "(the zero-phase filter's edges are discarded and every parameter "
                             "needs many equations)")
    a = np.asarray(rows)
    where = np.asarray(where)
    t = a[:, 0]
    dt = np.diff(t)
    bad = np.flatnonzero(dt <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        what = "repeats" if dt[i - 1] == 0 else "goes back from"
        raise RecordingError(f"{source}, line {where[i]}, column 't': t = {t[i]!r} s {what} "
                             f"t = {t[i - 1]!r} s on line {where[i - 1]}; expected strictly "
                             "increasing times")
    med = float(np.median(dt))
    off = np.flatnonzero(np.abs(dt - med) > PERIOD_TOL * med)
    if off.size:
        i = int(off[0]) + 1
        raise RecordingError(f"{source}, line {where[i]}, column 't': period {dt[i - 1]:.6g} s "
                             f"from line {where[i - 1]}; expected a constant period "
                             f"({med:.6g} s ± {PERIOD_TOL:.0%}): the zero-phase filter needs a "
                             "uniform rate")
    n = n_dof
    return Recording(t=t, qa=a[:, 1:1 + n], tau=a[:, 1 + n:1 + 2 * n],
                     qa_dot=a[:, 1 + 2 * n:1 + 3 * n] if rates else None, lines=where,
                     source=source)


def recording_text(t, qa, tau, qa_dot=None) -> str:
    """The DATA.csv text of a recording (the inverse of :func:`parse_recording`), full
    precision."""
    t = np.asarray(t, float)
    qa, tau = np.atleast_2d(qa), np.atleast_2d(tau)
    n = qa.shape[1]
    cols = [t[:, None], qa, tau] + ([np.atleast_2d(qa_dot)] if qa_dot is not None else [])
    a = np.hstack(cols)
    head = ",".join(_columns(n, qa_dot is not None))
    body = "\n".join(",".join(repr(float(v)) for v in row) for row in a)
    return head + "\n" + body + "\n"
