"""Regenerate the figures of the documentation with the commands its pages show.

    python docs/make_figures.py [--only NAME ...] [--list]

Each entry of :data:`FIGURES` names an image under ``docs/images/``, the page that shows it,
the ``pkmcross`` command that page shows for it (run here into a temporary directory) and
the file of that command's output copied over the image. ``tests/test_docs.py`` checks that
every image the pages show is listed here and that each command is written, verbatim, on the
page that shows its figure — so a page cannot show a figure made by another command.
The whole set takes minutes (the observer study alone 195 s on a quiet 2-core machine).
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

DOCS = Path(__file__).resolve().parent

#: image → (page showing it, command shown there, output file of the command)
FIGURES = {
    "fig4_path.png": ("tutorials/paper-experiment.md", "pkmcross reproduce --out out", "fig4_path.png"),
    "fig5_singular.png": ("tutorials/paper-experiment.md", "pkmcross reproduce --out out",
                          "fig5_singular.png"),
    "trajectory.png": ("guides/own-crossing.md",
                       "pkmcross trajectory --preset paper-table2 --out out/traj", "trajectory.png"),
    "lpjts_fig5_singular.png": ("explanation/lpjts.md",
                                "pkmcross reproduce --case lpjts --out out/lpjts",
                                "fig5_singular.png"),
    "lpjts_fig5_singular_eq24.png": ("explanation/lpjts.md",
                                     "pkmcross reproduce --case lpjts --out out/lpjts",
                                     "fig5_singular-eq24.png"),
    "lpjts_fig4_path.png": ("explanation/lpjts.md",
                            "pkmcross reproduce --case lpjts --out out/lpjts", "fig4_path.png"),
    "observer_study.png": ("explanation/observer.md", "pkmcross observer-study --out out/study",
                           "observer_study.png"),
    "observer_study_type2.png": ("explanation/observer.md",
                                 "pkmcross observer-study --trials 280 --seed 31 --families "
                                 "paper-nominal,paper-torque-limit,paper-slow,paper-criterion,"
                                 "rpr-crossing --workers 1 --out out/study-type2",
                                 "observer_study.png"),
    # a chain (a tuple of lines): run in order, as written, in one working directory, the
    # output file relative to it
    "identify/torques.png": ("identify.md", (
        "pkmcross excite   --robot five-bar --duration 20 --out exc --simulate --seed 0",
        "pkmcross identify exc/DATA.csv --robot five-bar --out ident"), "ident/torques.png"),
    "identify/identify_errors.png": ("identify.md", (
        "python benchmarks/study_identify.py --seeds 20",),
        "docs/images/identify/identify_errors.png"),
    "identify/identify_roundtrip.png": ("identify.md", (
        "python benchmarks/study_identify.py --seeds 20",),
        "docs/images/identify/identify_roundtrip.png"),
    "identify/identify_errors_3rpr.png": ("identify.md", (
        "python benchmarks/study_identify.py --robot 3rpr --min-inv-kappa 0.1 --seeds 10",),
        "docs/images/identify/identify_errors_3rpr.png"),
}


def _chain(lines: tuple, cwd: Path) -> None:
    """Run each line as written in ``cwd``: ``pkmcross ...`` through this Python, ``python
    X.py ...`` with X relative to the project's root."""
    cwd.mkdir(parents=True, exist_ok=True)
    for line in lines:
        argv = shlex.split(line)
        if argv[0] == "pkmcross":
            cmd = [sys.executable, "-m", "pkmcross.cli", *argv[1:]]
        elif argv[0] == "python":
            cmd = [sys.executable, str(DOCS.parent / argv[1]), *argv[2:]]
        else:
            raise SystemExit(f"cannot run {line!r}")
        print("+", " ".join(cmd), flush=True)
        rc = subprocess.run(cmd, cwd=cwd).returncode
        if rc not in (0, 1):
            raise SystemExit(f"{line!r} exited {rc}")


def _run(command: str, out: Path) -> None:
    """Run ``command`` (a ``pkmcross ...`` line) with its ``--out`` redirected to ``out``."""
    argv = shlex.split(command)
    i = argv.index("--out")
    argv[i + 1] = str(out)
    cmd = [sys.executable, "-m", "pkmcross.cli", *argv[1:]]
    print("+", " ".join(cmd), flush=True)
    rc = subprocess.run(cmd).returncode
    if rc not in (0, 1):          # 1: ran, but the singular controller failed a crossing
        raise SystemExit(f"{command!r} exited {rc}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--only", nargs="+", choices=sorted(FIGURES), help="these images only")
    ap.add_argument("--list", action="store_true", help="print the table and stop")
    args = ap.parse_args(argv)
    names = args.only or sorted(FIGURES)
    if args.list:
        for n in names:
            c = FIGURES[n][1]
            print(f"{n}: {' && '.join(c) if isinstance(c, tuple) else c}  ({FIGURES[n][0]})")
        return 0
    done = {}
    with tempfile.TemporaryDirectory() as tmp:
        for n in names:
            page, command, produced = FIGURES[n]
            if command not in done:
                done[command] = Path(tmp) / f"run{len(done)}"
                if isinstance(command, tuple):
                    _chain(command, done[command])
                else:
                    _run(command, done[command])
            src = done[command] / produced
            if not src.exists():
                raise SystemExit(f"{command!r} wrote no {produced}")
            shutil.copyfile(src, DOCS / "images" / n)
            print(f"{n} <- {command}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
