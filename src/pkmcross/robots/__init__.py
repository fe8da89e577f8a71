"""The robot registry: one entry per robot, holding every fact about it that the layers
above the model use.

>>> from pkmcross import robots
>>> robots.names()
('five-bar', 'five-bar-dyad', '3rpr', '3rrr')
>>> robots.get("3rpr").eps
0.05

An entry (:class:`Robot`) says how to build the robot's default model, which preset its
experiment case runs (and with which ε, controllers, plants and perturbed parameters),
which sensor its repeated trials read, how its assembly-mode observer is set, how its plants
are built, how the CLI names it and how its figures are framed. Cases
(:mod:`pkmcross.experiments.cases`), the CLI, the figures, the observer study and the
warm-up iterate the registry instead of naming robots. The model itself (kinematics,
dynamics, its compiled twin) lives in ``pkmcross/model/robots/<name>/``; its entry in
``pkmcross/robots/<name>.py``.

Adding a robot: write its model, then one entry module here that calls :func:`register`
and one import line below.
"""

from __future__ import annotations

from pkmcross.robots.registry import (Robot, UnknownRobot, by_case, by_cli_name, case_names,
                                      cli_names, entries, for_mechanism, get, names, register)

# the entries, in the order commands list them: one line per robot
from pkmcross.robots import five_bar, five_bar_dyad, three_rpr  # noqa: E402,F401,I001
from pkmcross.robots import three_rrr  # noqa: E402,F401,I001  (declared: no hand-written model)

__all__ = ["Robot", "register", "names", "get", "entries", "for_mechanism", "by_case",
           "by_cli_name", "cli_names", "case_names", "UnknownRobot"]
