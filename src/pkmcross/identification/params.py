"""A robot model's parameters by their declared names, both ways (issue 24).

The registry's hand-written models keep some parameters as vectors (the five-bar's
``fs = (fs11, fs21)``, the 3-RPR's ``fs = (fs1, fs2, fs3)``), the declarations name each
scalar. :func:`declaration_of` gives a model's declaration, :func:`declared_values` its
parameter values by declared name, :func:`with_values` a copy with some of them set.

Math only: no I/O.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.model.declaration import Robot as Declaration

__all__ = ["declaration_of", "declared_values", "with_values"]


def declaration_of(mechanism) -> Declaration:
    """The declaration of ``mechanism``'s robot: its own (a declared robot) or its class's
    ``declaration`` (a hand-written robot, declared beside it)."""
    decl = getattr(mechanism, "robot", None)
    if isinstance(decl, Declaration):
        return decl
    decl = getattr(type(mechanism), "declaration", None)
    if isinstance(decl, Declaration):
        return decl
    raise InputError(f"no declaration is known for a {type(mechanism).__name__}; expected a "
                     "robot of the registry (pkmcross.robots)")


def declared_values(mechanism) -> dict:
    """Every declared parameter of ``mechanism``'s robot → its value in the model (SI)."""
    if hasattr(mechanism, "parameters") and isinstance(mechanism.parameters, dict):
        return {k: float(v) for k, v in mechanism.parameters.items()}
    if not callable(getattr(mechanism, "declared_values", None)):
        raise InputError(f"the parameters of a {type(mechanism).__name__} cannot be read by "
                         "name; expected a robot of the registry (pkmcross.robots)")
    return {k: float(v) for k, v in mechanism.declared_values().items()}


def with_values(mechanism, values: dict):
    """A copy of ``mechanism`` with the dynamic parameters ``values`` (declared name → SI
    value) set; an unknown or geometric name, or a value that is not finite, is refused."""
    decl = declaration_of(mechanism)
    kinds = {p.name: p.kind for p in decl.parameters}
    for k, v in values.items():
        if kinds.get(k) != "dynamic":
            raise InputError(f"{k!r} is not a dynamic parameter of robot {decl.name!r}; "
                             f"expected some of "
                             f"{[n for n, kd in kinds.items() if kd == 'dynamic']}")
        if not (isinstance(v, (int, float, np.floating)) and not isinstance(v, bool)
                and math.isfinite(float(v))):
            raise InputError(f"parameter {k}={v!r}: expected a finite number")
    if callable(getattr(mechanism, "with_declared_values", None)):     # a hand-written robot
        return mechanism.with_declared_values(values)
    return mechanism.replace(**{k: float(v) for k, v in values.items()})
