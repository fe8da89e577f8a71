"""The declared robots (issue 22): name → :class:`~pkmcross.model.declaration.Robot`.

``python -m pkmcross.model.robots.declared [NAME ...]`` regenerates their numpy model terms
(:func:`pkmcross.model.derive.regenerate`; all of them when no name is given);
``... --c DIR [NAME ...]`` writes their C model terms, the 3-RRR's too, to DIR
(:func:`pkmcross.model.derive_c.write_c`); ``... --nb [NAME ...]`` regenerates their numba
kernel modules, the 3-RRR's too (:func:`pkmcross.model.derive_nb.regenerate_nb`).
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path

from pkmcross.model.declaration import DeclarationError
from pkmcross.model.derive import regenerate
from pkmcross.model.derive_c import write_c
from pkmcross.model.derive_nb import regenerate_nb
from pkmcross.model.robots.five_bar.declaration import DECLARATION as FIVE_BAR
from pkmcross.model.robots.five_bar_dyad.declaration import DECLARATION as FIVE_BAR_DYAD
from pkmcross.model.robots.three_rpr.declaration import DECLARATION as THREE_RPR

__all__ = ["DECLARED", "ALL", "discover", "main"]

#: the declared robots with a hand-written twin, by name
DECLARED = {r.name: r for r in (FIVE_BAR, FIVE_BAR_DYAD, THREE_RPR)}


def discover(folder=None, package=None) -> dict:
    """Every declaration under this folder — ``<name>/declaration.py`` defining
    ``DECLARATION`` — by declaration name, in folder-name order: a robot's folder with its
    declaration is all it takes for it to be here (and so to have compiled kernels and C
    model terms); a folder whose declaration names itself otherwise is refused. ``folder``
    and ``package`` (its import name): another folder of robots (default: this one)."""
    folder = Path(__file__).parent if folder is None else Path(folder)
    package = __package__ if package is None else package
    out = {}
    for m in sorted(pkgutil.iter_modules([str(folder)]), key=lambda m: m.name):
        if not m.ispkg or not (folder / m.name / "declaration.py").is_file():
            continue
        robot = importlib.import_module(f"{package}.{m.name}.declaration").DECLARATION
        if robot.name != m.name:
            raise DeclarationError(f"{robot.source}: the declaration in folder {m.name!r} is "
                                   f"named {robot.name!r}; expected the folder's name")
        out[robot.name] = robot
    return out


#: every declaration (the hand-written robots' and those declared only, as the 3-RRR)
ALL = discover()


def main(argv=None) -> int:
    """Regenerate the declared robots' modules (or write their C); 0, or 2 for an unknown
    name."""
    ap = argparse.ArgumentParser(prog="python -m pkmcross.model.robots.declared",
                                 description="Regenerate the numpy model terms of the declared "
                                             "robots (the cached generated modules).")
    ap.add_argument("names", nargs="*", help=f"robots (default: all of {sorted(DECLARED)}; "
                                             f"with --c, all of {sorted(ALL)})")
    ap.add_argument("--c", metavar="DIR", help="write the generated C model terms "
                                               "(pkm_model.h, pkm_model_NAME.c) to DIR instead")
    ap.add_argument("--nb", action="store_true", help="regenerate the generated numba kernel "
                                                       "modules instead")
    a = ap.parse_args(argv)
    if a.nb:
        return regenerate_nb(ALL, a.names)
    if a.c:
        return write_c(ALL, a.names, a.c)
    return regenerate(DECLARED, a.names)


if __name__ == "__main__":
    sys.exit(main())
