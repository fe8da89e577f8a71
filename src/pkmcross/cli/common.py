"""What every command shares: the parser class, flag checks, the output directory, progress.

Every check here raises :class:`UsageError` with a message that names the flag, what was
expected and what was given (``--seed must be a non-negative integer, got -1``), before any
work starts and before any file or directory is created.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time

from pkmcross.core.errors import InputError

__all__ = ["UsageError", "ParseError", "Parser", "real", "integer", "finite_pair",
           "run_directory", "requested", "Progress", "OUT_HELP", "add_model_option",
           "model_from_file", "MODEL_HELP"]

MODEL_HELP = ("a model file (identified.json of `pkmcross identify`): the controller uses its "
              "dynamic parameters, the plant keeps its own (default: the robot's defaults)")

OUT_HELP = ("output directory (default: out); created if missing. It must be new, empty or "
            "hold a previous pkmcross run (its manifest.json), whose files are then removed "
            "first; a directory holding other files is refused")


class UsageError(InputError):
    """A flag value the command refuses; the message names the flag."""


class ParseError(Exception):
    """argparse's refusal of the command line, with the parser's ``prog``."""

    def __init__(self, prog, message):
        super().__init__(message)
        self.prog = prog


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are raised (one line, no usage dump) so that
    :func:`pkmcross.cli.main` can print them and return 2 instead of exiting."""

    def error(self, message):
        if message.startswith("argument "):
            message = message[len("argument "):]
        raise ParseError(self.prog, message)


def _num(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def _range(lo, hi, lo_open, hi_open, unit):
    u = f" {unit}" if unit else ""
    if lo is not None and hi is not None:
        return f"lie in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}{u}"
    if lo is not None:
        return f"be {'>' if lo_open else '>='} {_num(lo)}{u}"
    if hi is not None:
        return f"be {'<' if hi_open else '<='} {_num(hi)}{u}"
    return "be finite"


def real(flag, value, *, lo=None, hi=None, lo_open=False, hi_open=False, unit="", why=""):
    """``value`` (a float from argparse) if finite and within the range, else UsageError:
    ``--rate must lie in [10, 100000] Hz (why), got 1e+09``."""
    if value is None:
        return None
    rng = _range(lo, hi, lo_open, hi_open, unit)
    reason = f" ({why})" if why else ""
    if not math.isfinite(value):
        raise UsageError(f"{flag} must be a finite number and {rng}{reason}, got {_num(value)}")
    if (lo is not None and (value < lo or (lo_open and value == lo))) or \
            (hi is not None and (value > hi or (hi_open and value == hi))):
        raise UsageError(f"{flag} must {rng}{reason}, got {_num(value)}")
    return float(value)


def integer(flag, value, *, lo=0, hi=None, what=None, why=""):
    """``value`` (an int from argparse) if in [lo, hi], else UsageError."""
    reason = f" ({why})" if why else ""
    if what is None:
        what = (f"an integer in [{lo}, {hi}]" if hi is not None else
                "a non-negative integer" if lo == 0 else f"an integer >= {lo}")
    if value < lo or (hi is not None and value > hi):
        raise UsageError(f"{flag} must be {what}{reason}, got {value}")
    return int(value)


def finite_pair(flag, value, unit):
    """A ``nargs=2`` float pair, refused if not finite."""
    if value is None:
        return None
    if not all(math.isfinite(v) for v in value):
        raise UsageError(f"{flag} must be two finite numbers ({unit}), got "
                         f"{' '.join(_num(v) for v in value)}")
    return list(value)


def preset_robot(mechanism: str):
    """The commands' robot for ``--mechanism``: the default model of the registry entry of
    that CLI name (:func:`pkmcross.robots.by_cli_name`; e.g. ``3rpr`` ``ThreeRPR.ipc()``)."""
    from pkmcross import robots
    return robots.by_cli_name(mechanism).build()


def requested(args) -> dict:
    """Every option of the parsed command line as plain data (recorded with the run)."""
    return {k: v for k, v in sorted(vars(args).items()) if not k.startswith("_") and k != "func"}


def run_directory(args, planned, argv=None):
    """The command's :class:`pkmcross.core.io.RunDirectory` for ``--out``, checked (refused with
    a message naming --out before anything is created); ``args._rundir`` is set so that an
    interruption can say where the incomplete files are."""
    from pkmcross.core.io import RunDirectory
    rd = RunDirectory(args.out, command=args.command, requested=requested(args),
                      planned=planned, argv=argv or ["pkmcross", *getattr(args, "_argv", [])],
                      label="--out")
    rd.check()
    args._rundir = rd
    return rd


class Progress:
    """A one-line progress bar on stderr with elapsed time and an estimate of what is left.

    ``bar(label, fraction)``; on a terminal the line is redrawn in place, otherwise a line
    is printed at 0, 25, 50, 75 and 100 %. ``bar.note(text)`` prints a stage line. Safe to
    call from worker threads."""

    def __init__(self, stream=None, width=30):
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self._last = None
        self._start = {}
        self._lock = threading.Lock()

    def __call__(self, label, frac, detail=""):
        with self._lock:
            frac = min(max(float(frac), 0.0), 1.0)
            now = time.perf_counter()
            t0 = self._start.setdefault(label, now)
            pct = int(frac * 100)
            if not self.tty and pct % 25 and pct != 100:
                return
            if (label, pct) == self._last:
                return
            self._last = (label, pct)
            fill = int(frac * self.width)
            el = now - t0
            left = f", ~{el / frac - el:.0f} s left" if 0.02 < frac < 1 and el > 1 else ""
            end = "\n" if frac >= 1 or not self.tty else "\r"
            if self.tty:
                end = "\x1b[K" + end           # clear what a longer line left behind
            extra = f" {detail}" if detail else ""
            self.stream.write(f"  {label:<12s} [{'#' * fill}{'.' * (self.width - fill)}] "
                              f"{pct:3d}%{extra} {el:.0f} s{left}{end}")
            self.stream.flush()

    def note(self, text):
        with self._lock:
            self.stream.write(f"  {text}\n")
            self.stream.flush()


def add_model_option(parser):
    """``--model FILE``: the dynamic parameters the controller uses (:func:`model_from_file`)."""
    parser.add_argument("--model", default=None, metavar="FILE", help=MODEL_HELP)


def model_from_file(args, mechanism, robot_names=()):
    """``mechanism`` with the dynamic parameters of ``args.model`` (unchanged without
    --model); a file that is missing, not JSON, of another robot or with a parameter that is
    unknown, not finite or not physical is refused (UsageError naming --model)."""
    path = getattr(args, "model", None)
    if path is None:
        return mechanism
    from pkmcross.identification.params import declaration_of, with_values
    from pkmcross.model.model_file import load_model_file
    try:
        values = load_model_file(path, declaration_of(mechanism), robot_names)
        return with_values(mechanism, values)
    except InputError as e:
        raise UsageError(f"--model {e}") from None
