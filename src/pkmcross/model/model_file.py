"""A model file: the dynamic parameters a controller should use, e.g. ``identified.json``
written by ``pkmcross identify`` (issue 24).

The file is JSON with at least ``{"robot": NAME, "parameters": {name: value}}`` (SI units,
the declared names of the robot's dynamic parameters). :func:`load_model_file` reads and
validates it against the robot's declaration and returns the values; every refusal
(:class:`ModelFileError`) names the file and the key or parameter at fault. The caller
applies them to its model (``pkmcross.identification.with_values``); the plant keeps its
own parameters.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from pkmcross.core.errors import InputError
from pkmcross.model.declaration import Robot as Declaration

__all__ = ["ModelFileError", "check_model_data", "load_model_file"]

#: units whose parameters must be > 0 (masses, inertias), and the friction kinds ≥ 0
POSITIVE_UNITS = ("kg", "kg·m²")


class ModelFileError(InputError):
    """A model file refused; the message names the file and what is wrong."""


def check_model_data(data, declaration: Declaration, robot_names=(), source="<model>") -> dict:
    """The parameter values (name → float) of model data ``data`` (a parsed model file) for
    ``declaration``; ``robot_names``: the names its ``robot`` key may have (besides the
    declaration's own)."""
    if not isinstance(data, dict):
        raise ModelFileError(f"{source}: expected a JSON object with 'robot' and 'parameters', "
                             f"got {type(data).__name__}")
    names = {declaration.name, *robot_names}
    robot = data.get("robot")
    if robot is None:
        raise ModelFileError(f"{source}: no 'robot' key; expected one of {sorted(names)}")
    if robot not in names:
        raise ModelFileError(f"{source}: robot {robot!r} is not this robot "
                             f"({sorted(names)}); identify it on this robot")
    params = data.get("parameters")
    if not isinstance(params, dict) or not params:
        raise ModelFileError(f"{source}: 'parameters' must be a non-empty object "
                             "{name: value}")
    decl = {p.name: p for p in declaration.parameters}
    nonneg = {f.coulomb for f in declaration.friction} | {f.viscous for f in declaration.friction}
    out = {}
    for k, v in params.items():
        p = decl.get(k)
        if p is None or p.kind != "dynamic":
            dyn = [q.name for q in declaration.parameters if q.kind == "dynamic"]
            raise ModelFileError(f"{source}: parameters.{k} is not a dynamic parameter of robot "
                                 f"{declaration.name!r}; expected some of {dyn}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ModelFileError(f"{source}: parameters.{k} = {v!r}; expected a finite number "
                                 f"({p.unit})")
        if p.unit in POSITIVE_UNITS and not v > 0:
            raise ModelFileError(f"{source}: parameters.{k} = {v!r} {p.unit}; a mass or inertia "
                                 "must be > 0")
        if k in nonneg and v < 0:
            raise ModelFileError(f"{source}: parameters.{k} = {v!r} {p.unit}; friction must be "
                                 ">= 0")
        out[k] = float(v)
    return out


def load_model_file(path, declaration: Declaration, robot_names=()) -> dict:
    """The validated parameter values of the model file at ``path`` (see the module
    docstring); ModelFileError names the file and the fault (missing, not JSON, another
    robot, an unknown parameter, a value that is not finite or not physical)."""
    p = Path(path)
    src = str(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ModelFileError(f"{src}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{src} cannot be read: {e}") from None
    try:
        data = json.loads(text)
    except ValueError as e:
        raise ModelFileError(f"{src} is not JSON ({e}); give an identified.json written by "
                             "`pkmcross identify`") from None
    return check_model_data(data, declaration, robot_names, src)
