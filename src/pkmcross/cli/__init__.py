"""Command-line interface: parse → check every flag → call the library → write files.

``pkmcross workspace``   workspace map with aspects and singularity curves
``pkmcross trajectory``  a singularity-crossing reference (preset or user-defined)
``pkmcross reproduce``   the paper's closed-loop experiment on an independent plant
``pkmcross plan``        plan a crossing automatically between two poses (and check it)
``pkmcross tune-eps``    a formal choice of the thresholds ε, ε_s (ε_p, ε_sp) along a reference
``pkmcross campaign``    robustness campaigns (TOML → Dask → Parquet), their reports and replays
``pkmcross observer-study``  score the assembly-mode observer on crossings that succeed and fail
``pkmcross excite``      design an identification excitation (and simulate its recording)
``pkmcross identify``    identify the dynamic parameters from a recorded motion (IDIM-LS)
``pkmcross export``      the controller of a preset as a dependency-free C library + real-time loop

Every flag and the output directory are checked before any work or file; a refused input
prints one line, ``pkmcross <command>: error: ...``, and exits 2. Each command writes its
files atomically into a directory it owns, with a manifest.json that says whether the run is
complete. Ctrl-C (or SIGTERM) stops a run with one line and exit status 130 (143), leaving
its files marked incomplete.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading

from pkmcross.core import interrupt
from pkmcross.core.errors import PkmcrossError

from pkmcross.cli.common import ParseError, Parser

__all__ = ["main", "build_parser"]

COMMANDS = ("workspace", "trajectory", "plan", "reproduce", "campaign", "tune-eps",
            "observer-study", "excite", "identify", "export")


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled like Ctrl-C (the run's files are marked incomplete)."""


def build_parser() -> Parser:
    """The ``pkmcross`` argument parser with every command's subparser (the CLI reference
    of the documentation is generated from it)."""
    p = Parser(prog="pkmcross", description=__doc__,
               formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    from pkmcross.cli import (campaign, excite, export, identify, observer_study, plan,
                              reproduce, trajectory, tune_eps, workspace)
    workspace.add_parser(sub)
    trajectory.add_parser(sub)
    plan.add_parser(sub)
    reproduce.add_parser(sub)
    campaign.add_parser(sub)
    tune_eps.add_parser(sub)
    observer_study.add_parser(sub)
    excite.add_parser(sub)
    identify.add_parser(sub)
    export.add_parser(sub)
    return p


@contextlib.contextmanager
def _signals_as_interrupt():
    """Within the block SIGTERM raises :class:`_Terminated` and Ctrl-C KeyboardInterrupt in
    the main thread, each noted first in :mod:`pkmcross.core.interrupt`: where Python cannot
    raise it (a callback whose exceptions are dropped, e.g. numba compiling a kernel through
    llvmlite) the run's next record raises it again. An ignored SIGINT (a background job)
    stays ignored."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_term(signum, frame):
        e = _Terminated("terminated (SIGTERM)")
        interrupt.note(e)
        raise e

    def on_int(signum, frame):
        e = KeyboardInterrupt()
        interrupt.note(e)
        raise e

    try:
        old_term = signal.signal(signal.SIGTERM, on_term)
    except (ValueError, OSError):  # pragma: no cover - no signals here
        yield
        return
    old_int = None
    if signal.getsignal(signal.SIGINT) is not signal.SIG_IGN:
        old_int = signal.signal(signal.SIGINT, on_int)
    old_hook = sys.unraisablehook

    def on_unraisable(u):
        # the interrupt dropped in a callback (llvmlite's, while numba compiles): it is
        # noted and raised again at the run's next record, so Python's "Exception ignored
        # ... Traceback" print would only be noise on the user's screen
        if u.exc_value is not None and u.exc_value is interrupt.pending():
            return
        old_hook(u)

    sys.unraisablehook = on_unraisable
    try:
        yield
    finally:
        sys.unraisablehook = old_hook
        signal.signal(signal.SIGTERM, old_term)
        if old_int is not None:
            signal.signal(signal.SIGINT, old_int)
        interrupt.clear()


def _one_line(e) -> str:
    text = " ".join(str(e).split())
    return text or type(e).__name__


def main(argv=None) -> int:
    """Run ``pkmcross`` with ``argv`` (default ``sys.argv[1:]``); returns the exit status:
    0 done, 1 done but the singular controller failed (``reproduce``), 2 refused input,
    unwritable output or a computation that failed on it (any PkmcrossError), 130
    interrupted (143 on SIGTERM)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser().parse_args(argv)
    except ParseError as e:
        prog = e.prog
        if prog == "pkmcross":
            cmd = next((a for a in argv if a in COMMANDS), None)
            prog = f"pkmcross {cmd}" if cmd else prog
        print(f"{prog}: error: {_one_line(e)} (see {prog} --help)", file=sys.stderr)
        return 2
    except SystemExit as e:          # --help
        return e.code if isinstance(e.code, int) else 0
    args._argv = argv
    prog = f"pkmcross {args.command}"
    with _signals_as_interrupt():
        try:
            rc = int(args.func(args))
            interrupt.raise_pending()      # swallowed where it arrived, after the last record
            return rc
        except KeyboardInterrupt as e:
            rd = getattr(args, "_rundir", None)
            where = (f"; the files in {rd.path} are marked incomplete (manifest.json)"
                     if rd is not None and rd.manifest is not None else "")
            print(f"{prog}: interrupted{where}", file=sys.stderr)
            return 143 if isinstance(e, _Terminated) else 130
        except (PkmcrossError, ValueError, OSError) as e:
            print(f"{prog}: error: {_one_line(e)}", file=sys.stderr)
            return 2
        except MemoryError:
            print(f"{prog}: error: out of memory; ask for a smaller run", file=sys.stderr)
            return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
