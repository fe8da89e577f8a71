"""The declared robots (issue 22): name → :class:`~pkmcross.model.declaration.Robot`.

``python -m pkmcross.model.robots.declared [NAME ...]`` regenerates their numpy model terms
(:func:`pkmcross.model.derive.regenerate`; all of them when no name is given).
"""

from __future__ import annotations

import argparse
import sys

from pkmcross.model.derive import regenerate
from pkmcross.model.robots.five_bar.declaration import DECLARATION as FIVE_BAR
from pkmcross.model.robots.five_bar_dyad.declaration import DECLARATION as FIVE_BAR_DYAD
from pkmcross.model.robots.three_rpr.declaration import DECLARATION as THREE_RPR

__all__ = ["DECLARED", "main"]

#: the declared robots by name
DECLARED = {r.name: r for r in (FIVE_BAR, FIVE_BAR_DYAD, THREE_RPR)}


def main(argv=None) -> int:
    """Regenerate the declared robots' modules; 0, or 2 for an unknown name."""
    ap = argparse.ArgumentParser(prog="python -m pkmcross.model.robots.declared",
                                 description="Regenerate the numpy model terms of the declared "
                                             "robots (the cached generated modules).")
    ap.add_argument("names", nargs="*", help=f"robots (default: all of {sorted(DECLARED)})")
    return regenerate(DECLARED, ap.parse_args(argv).names)


if __name__ == "__main__":
    sys.exit(main())
