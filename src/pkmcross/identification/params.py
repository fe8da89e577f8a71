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
from pkmcross.model.robots.declared import DECLARED

__all__ = ["declaration_of", "declared_values", "with_values"]


def declaration_of(mechanism) -> Declaration:
    """The declaration of ``mechanism``'s robot: its own (a declared robot) or the
    declaration of the hand-written robot of the same name."""
    decl = getattr(mechanism, "robot", None)
    if isinstance(decl, Declaration):
        return decl
    decl = getattr(type(mechanism), "declaration", None)
    if isinstance(decl, Declaration):
        return decl
    name = _HAND_WRITTEN.get(type(mechanism).__name__)
    if name is None:
        raise InputError(f"no declaration is known for a {type(mechanism).__name__}; expected "
                         f"a declared robot or one of {sorted(_HAND_WRITTEN)}")
    return DECLARED[name]


#: hand-written model class → its declaration's name
_HAND_WRITTEN = {"FiveBar": "five_bar", "FiveBarDyad": "five_bar_dyad", "ThreeRPR": "three_rpr"}


def _five_bar(r) -> dict:
    return dict(A11x=r.A11[0], A11y=r.A11[1], A21x=r.A21[0], A21y=r.A21[1], l11=r.l11,
                l12=r.l12, l21=r.l21, l22=r.l22, zz11=r.zz11, zz21=r.zz21, m3=r.m3,
                fs11=r.fs[0], fs21=r.fs[1], foff11=r.foff[0], foff21=r.foff[1], fv11=r.fv[0],
                fv21=r.fv[1], m12=r.m12, m22=r.m22, c12=r.c12, c22=r.c22, I12=r.I12, I22=r.I22)


def _dyad(r) -> dict:
    fb = _five_bar(r.five_bar)
    for k in ("m12", "m22", "c12", "c22", "I12", "I22"):
        del fb[k]
    return dict(fb, Cx=r.C[0], Cy=r.C[1], l31=r.l31, l32=r.l32, m31=r.m31, m32=r.m32,
                I31=r.I31, I32=r.I32)


def _three_rpr(r) -> dict:
    p = dict(A1x=r.A1[0], A1y=r.A1[1], A2x=r.A2[0], A2y=r.A2[1], A3x=r.A3[0], A3y=r.A3[1],
             b2x=r.b2[0], b2y=r.b2[1], b3x=r.b3[0], b3y=r.b3[1], rho_min=r.rho_min,
             rho_max=r.rho_max, m=r.m, cx=r._cm[0], cy=r._cm[1], Izz=r._Izz)
    for i in range(3):
        p.update({f"fs{i + 1}": r.fs[i], f"fv{i + 1}": r.fv[i], f"I_leg{i + 1}": r.I_leg[i],
                  f"m_slider{i + 1}": r.m_slider[i]})
    return p


_READERS = {"FiveBar": _five_bar, "FiveBarDyad": _dyad, "ThreeRPR": _three_rpr}


def declared_values(mechanism) -> dict:
    """Every declared parameter of ``mechanism``'s robot → its value in the model (SI)."""
    if hasattr(mechanism, "parameters") and isinstance(mechanism.parameters, dict):
        return {k: float(v) for k, v in mechanism.parameters.items()}
    reader = _READERS.get(type(mechanism).__name__)
    if reader is None:
        raise InputError(f"the parameters of a {type(mechanism).__name__} cannot be read by "
                         f"name; expected a declared robot or one of {sorted(_READERS)}")
    return {k: float(v) for k, v in reader(mechanism).items()}


def _set_vector(mech, key, j, value, changes):
    vec = list(changes.get(key, getattr(mech, key)))
    vec[j] = float(value)
    changes[key] = tuple(vec)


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
    name = type(mechanism).__name__
    if name not in _READERS:                            # a declared robot
        return mechanism.replace(**{k: float(v) for k, v in values.items()})
    if name == "FiveBarDyad":
        own = {k: float(v) for k, v in values.items() if k in ("m31", "m32", "I31", "I32")}
        fb = with_values(mechanism.five_bar, {k: v for k, v in values.items() if k not in own})
        return mechanism.replace(five_bar=fb, **own)
    ch: dict = {}
    for k, v in values.items():
        if name == "FiveBar" and k[:-2] in ("fs", "foff", "fv") and k[-2:] in ("11", "21"):
            _set_vector(mechanism, k[:-2], 0 if k[-2:] == "11" else 1, v, ch)
        elif name == "ThreeRPR" and k[-1:].isdigit() and k[:-1] in ("fs", "fv", "I_leg",
                                                                      "m_slider"):
            _set_vector(mechanism, k[:-1], int(k[-1]) - 1, v, ch)
        elif name == "ThreeRPR" and k in ("cx", "cy"):
            vec = list(ch.get("c", mechanism._cm))
            vec[0 if k == "cx" else 1] = float(v)
            ch["c"] = tuple(vec)
        else:
            ch[k] = float(v)
    return mechanism.replace(**ch)
