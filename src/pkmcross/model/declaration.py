"""A robot declared once: parameters, coordinates, loop closures and the virtual tree (issue 22).

A :class:`Robot` is data plus three functions of symbols, in the paper's formulation:

* parameters (:class:`Parameter`: name, unit, kind ``geometric`` | ``dynamic``, default
  value; the identified base set of dynamic parameters first, marked ``base=True``);
* the platform coordinates ``x`` (:class:`Coordinate`: name, unit ``m`` | ``rad``), the
  actuated joints ``qa`` and the passive joints with dynamics ``qd`` (:class:`Joint`: name,
  unit, ``revolute`` (rad) | ``prismatic`` (m)); ``len(x) == len(qa) == n_dof``;
* ``h(s, p, x, qa)`` → n_dof expressions, the closures whose derivatives give A, B, b
  (eqs. 1, 26); ``h_a(s, p, x, qa, qd)`` → n_d expressions giving Jx, Ja, Jd, d (eqs. 2, 27);
* ``bodies(s, p, x, qa, qd)`` → the rigid bodies of the virtual tree (:class:`Body`: mass,
  centre of mass (x, y), angle, inertia about the centre of mass, in the plane): the legs'
  bodies are functions of (qa, qd) (``part="tree"``), the platform's of x
  (``part="platform"``). Their Lagrangian gives eqs. (3)–(5), (9)–(11);
* actuator friction (:class:`Friction`, eq. 58): Coulomb (sign, regularised as tanh(q̇/v_c)
  by plants), viscous and offset terms, each a dynamic parameter's name.
* optionally ``legs`` (:class:`Leg`, :class:`LegJoint`): the same tree as serial chains —
  joint positions and types, the bodies each link carries, the tip pinned to the platform —
  for the Pinocchio plant built from the declaration (the derived model does not read them).

In the three functions ``s`` is the symbolic backend (:class:`Ops`: ``sin``, ``cos``,
``sqrt`` and planar-vector helpers), ``p`` the parameters by name (``p.l11``) and ``x``,
``qa``, ``qd`` the coordinates, by index or name (``qa[0]``, ``qa.q11``). The functions never
see numbers: :mod:`pkmcross.model.derive` calls them with symbols and differentiates.

A declaration that is wrong is refused with a :class:`DeclarationError` naming the robot,
its file, the name at fault and what was expected: here for what the data say (units,
kinds, names, base set order, joint types, friction on a joint that is not actuated), in
:func:`evaluate` for what the functions do (an undeclared parameter or coordinate, a closure
of the wrong dimension, a body that is not a :class:`Body`).

Math only: no I/O.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import dataclass, field
from typing import Any, Callable

from pkmcross.core.errors import InputError

__all__ = ["DeclarationError", "Parameter", "Coordinate", "Joint", "Body", "Friction", "Robot",
           "Ops", "Named", "evaluate", "KINDS", "JOINT_UNITS", "COORDINATE_UNITS",
           "Leg", "LegJoint", "LEG_JOINT_TYPES"]

#: parameter kinds
KINDS = ("geometric", "dynamic")
#: joint type → the unit of its coordinate
JOINT_UNITS = {"revolute": "rad", "prismatic": "m"}
#: units a platform coordinate may have
COORDINATE_UNITS = ("m", "rad")
#: the parts of the virtual tree a body belongs to
PARTS = ("tree", "platform")


class DeclarationError(InputError):
    """A robot declaration refused at load time; the message names the robot, its file, the
    name at fault and what was expected."""


@dataclass(frozen=True)
class Parameter:
    """A scalar parameter: ``name`` (an identifier), ``unit`` (e.g. "m", "kg", "kg·m²",
    "N·m"), ``kind`` ("geometric" | "dynamic"), ``default`` value in that unit; ``base`` marks
    the identified base set (declared before the other dynamic parameters)."""

    name: str
    unit: str
    kind: str
    default: float
    base: bool = False
    doc: str = ""


@dataclass(frozen=True)
class Coordinate:
    """A platform coordinate: ``name`` and ``unit`` ("m" or "rad")."""

    name: str
    unit: str
    doc: str = ""


@dataclass(frozen=True)
class Joint:
    """A joint coordinate: ``name``, ``unit`` and ``type`` ("revolute" → "rad",
    "prismatic" → "m")."""

    name: str
    unit: str
    type: str
    doc: str = ""
    #: optional stroke (lo, hi) of the joint coordinate, each a parameter's name or a number
    #: (in the joint's unit); None = unlimited. Used by the geometric models
    #: (:mod:`pkmcross.model.declared`): an IGM outside it is no solution, in_workspace false.
    limits: tuple | None = None


@dataclass(frozen=True)
class Body:
    """A planar rigid body of the virtual tree, as expressions: ``mass`` (kg), centre of mass
    ``com`` = (x, y) (m), ``angle`` (rad) and ``inertia`` about the centre of mass (kg·m²);
    ``part`` "tree" (a function of qa, qd) or "platform" (a function of x)."""

    name: str
    part: str
    mass: Any
    com: tuple
    angle: Any = 0
    inertia: Any = 0


@dataclass(frozen=True)
class Friction:
    """Friction of the actuated joint ``joint`` (eq. 58): ``coulomb`` · sign(q̇) +
    ``viscous`` · q̇ + ``offset``, each the name of a dynamic parameter (or None)."""

    joint: str
    coulomb: str | None = None
    viscous: str | None = None
    offset: str | None = None



# ====================================================================== legs (optional)
# The virtual tree's legs as serial chains, for the Pinocchio plant built from the declaration
# (issue 22, item 3; pkmcross.plants.pinocchio_declared). Optional: a declaration without
# ``legs`` is derived exactly as before, and the derived model never reads them.
#: the joint types a leg may have (revolute about z, prismatic along the link's x axis)
LEG_JOINT_TYPES = ("revolute", "prismatic")


@dataclass(frozen=True)
class LegJoint:
    """A joint of a leg's serial chain. ``name``: a declared ``qa`` or ``qd`` coordinate
    (the chain's joint coordinate *is* that coordinate) or a new name for a passive joint
    the model does not keep (e.g. the angle of a massless link); ``type`` "revolute"
    (about z, relative to the previous link) | "prismatic" (along the previous link's x
    axis); ``at``: the joint's position in the previous link's frame (in the world for a
    leg's first joint), two entries each a number (m) or a parameter's name; ``bodies``:
    the names of the declared bodies rigidly carried by the link this joint moves."""

    name: str
    type: str
    at: tuple = (0, 0)
    bodies: tuple = ()


@dataclass(frozen=True)
class Leg:
    """A leg of the virtual tree: ``joints`` from the base to the platform (LegJoint); its
    ``tip`` (a point of the last link's frame) is pinned (a pivot) to ``on_platform``, the
    same point in the platform frame — origin (x[0], x[1]), angle x[2] when n_dof = 3.
    Points: two entries, each a number (m) or a parameter's name."""

    name: str
    joints: tuple
    tip: tuple = (0, 0)
    on_platform: tuple = (0, 0)


def _check_legs(robot) -> None:
    """Refuse legs that do not fit the declaration (names, types, points, coverage)."""
    if not robot.legs:
        return
    params = set(robot.parameter_names)
    coords = {j.name: j for j in robot.qa + robot.qd}
    taken = params | set(robot.x_names)
    seen_legs, seen_joints, seen_bodies = set(), {}, {}

    def point(where, v):
        v = tuple(v) if isinstance(v, (tuple, list)) else v
        if not (isinstance(v, tuple) and len(v) == 2):
            raise robot.refuse(f"{where} is {v!r}; expected two entries (x, y)")
        for e in v:     # a name's existence is checked where the values are bound (a
            # declaration missing a parameter is refused when loaded, naming it)
            ok = (e.isidentifier() if isinstance(e, str) else
                  isinstance(e, (int, float)) and not isinstance(e, bool) and math.isfinite(e))
            if not ok:
                raise robot.refuse(f"{where} holds {e!r}; expected a finite number (m) or a "
                                   "parameter's name")

    for leg in robot.legs:
        if not isinstance(leg, Leg):
            raise robot.refuse(f"legs holds {leg!r}: expected a Leg")
        if not (isinstance(leg.name, str) and leg.name.isidentifier()) or leg.name in seen_legs:
            raise robot.refuse(f"leg name {leg.name!r}: expected a unique identifier")
        seen_legs.add(leg.name)
        joints = tuple(leg.joints)
        if not joints:
            raise robot.refuse(f"leg {leg.name!r} has no joint; expected at least one LegJoint")
        for j in joints:
            if not isinstance(j, LegJoint):
                raise robot.refuse(f"leg {leg.name!r} holds {j!r}: expected a LegJoint")
            if not (isinstance(j.name, str) and j.name.isidentifier()):
                raise robot.refuse(f"leg {leg.name!r}: joint name {j.name!r}; expected an "
                                   "identifier")
            if j.name in seen_joints:
                raise robot.refuse(f"joint {j.name!r} is in legs {seen_joints[j.name]!r} and "
                                   f"{leg.name!r}; expected each joint in one leg")
            seen_joints[j.name] = leg.name
            if j.name in taken:
                raise robot.refuse(f"leg {leg.name!r}: joint {j.name!r} is also a parameter or "
                                   "a platform coordinate; expected a qa/qd name or a new one")
            if j.type not in LEG_JOINT_TYPES:
                raise robot.refuse(f"leg {leg.name!r}: joint {j.name!r} has type {j.type!r}; "
                                   f"expected one of {LEG_JOINT_TYPES}")
            if j.name in coords and coords[j.name].type != j.type:
                raise robot.refuse(f"leg {leg.name!r}: joint {j.name!r} is {j.type} but the "
                                   f"declared coordinate is {coords[j.name].type}")
            point(f"leg {leg.name!r}, joint {j.name!r}: at", j.at)
            for b in tuple(j.bodies):
                if not isinstance(b, str) or b in seen_bodies:
                    raise robot.refuse(f"leg {leg.name!r}, joint {j.name!r}: body {b!r}; "
                                       "expected the unique name of a declared body")
                seen_bodies[b] = j.name
        point(f"leg {leg.name!r}: tip", leg.tip)
        point(f"leg {leg.name!r}: on_platform", leg.on_platform)
    missing = [n for n in coords if n not in seen_joints]
    if missing:
        raise robot.refuse(f"the joint coordinates {missing} are in no leg; expected every qa "
                           "and qd coordinate as a LegJoint when legs are declared")
# ====================================================================== end of legs

def _source_of(fn) -> str:
    try:
        return inspect.getsourcefile(fn) or "<unknown file>"
    except TypeError:
        return "<unknown file>"


@dataclass(frozen=True)
class Robot:
    """A robot declaration (see the module docstring). ``source`` (the declaring file) is
    found from ``h`` when not given; every refusal names it."""

    name: str
    parameters: tuple
    x: tuple
    qa: tuple
    qd: tuple
    h: Callable
    h_a: Callable
    bodies: Callable
    friction: tuple = ()
    doc: str = ""
    source: str = field(default="")
    #: the legs as serial chains, for the Pinocchio plant (optional; see ``Leg``)
    legs: tuple = ()
    # ---- optional geometric facts (all default to "not declared"; see
    # :mod:`pkmcross.model.declared`, which solves the geometric models numerically):
    #: ``working_modes(s, p, x, qa)`` → expressions whose signs (+1 where ≥ 0) are the
    #: working-mode label; None = one working mode, labelled (1,) * n_dof
    working_modes: Callable | None = None
    #: the working-mode label presets and the CLI use; None = all +1
    working_mode_default: tuple | None = None
    #: ``passive_modes(s, p, x, qa, qd)`` → expressions whose signs label a branch of the
    #: passive joints (e.g. a dyad's elbow); None = no label
    passive_modes: Callable | None = None
    #: the passive-branch label :meth:`passive` returns; None = all +1
    passive_mode_default: tuple | None = None
    #: ``passive_valid(s, p, x, qa, qd)`` → expressions that are > 0 on every real
    #: configuration: discards solutions of h_a that the robot cannot take (e.g. a link
    #: pointing away from the joint it reaches: h_a = r·u⊥(θ) also vanishes at θ + π)
    passive_valid: Callable | None = None
    #: ``links(s, p, x, qa, qd)`` → polylines (sequences of (x, y) points) of the links,
    #: one per leg from its base joint, then any other (a platform outline); for figures
    links: Callable | None = None
    #: ``characteristic_length(s, p)`` → the length (m) weighting angle coordinates
    #: (Mechanism.x_weights); None = the platform's radius of gyration
    characteristic_length: Callable | None = None
    #: optional closed forms, numeric, with ``p`` the parameter values by attribute:
    #: ``igm(p, x, working_mode)`` → qa; ``dgm(p, qa)`` → (k, n_dof) every real branch;
    #: ``passive(p, x, qa)`` → (k, n_d) every branch. None = solved numerically.
    igm: Callable | None = None
    dgm: Callable | None = None
    passive: Callable | None = None

    # ------------------------------------------------------------------ checks of the data
    def refuse(self, what: str) -> DeclarationError:
        """A :class:`DeclarationError` naming this robot and its source file, for ``what``."""
        return DeclarationError(f"robot {self.name!r} ({self.source}): {what}")

    def __post_init__(self):
        if not self.source:
            object.__setattr__(self, "source", _source_of(self.h) if callable(self.h)
                               else "<unknown file>")
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise DeclarationError(f"robot name {self.name!r} ({self.source}): expected an "
                                   "identifier")
        for attr in ("parameters", "x", "qa", "qd", "friction", "legs"):
            object.__setattr__(self, attr, tuple(getattr(self, attr)))
        seen = {}
        for group, cls in (("parameters", Parameter), ("x", Coordinate), ("qa", Joint),
                           ("qd", Joint)):
            for item in getattr(self, group):
                if not isinstance(item, cls):
                    raise self.refuse(f"{group} holds {item!r}: expected a {cls.__name__}")
                if not (isinstance(item.name, str) and item.name.isidentifier()):
                    raise self.refuse(f"{group} name {item.name!r}: expected an identifier")
                if item.name in seen:
                    raise self.refuse(f"name {item.name!r} is declared twice (in "
                                      f"{seen[item.name]} and {group}); expected unique names")
                seen[item.name] = group
                if not (isinstance(item.unit, str) and item.unit.strip()):
                    raise self.refuse(f"{cls.__name__.lower()} {item.name!r} has no unit "
                                      f"(unit={item.unit!r}); expected e.g. 'm', 'rad', 'kg'")
        for p in self.parameters:
            if p.kind not in KINDS:
                raise self.refuse(f"parameter {p.name!r} has kind {p.kind!r}; expected one of "
                                  f"{KINDS}")
            if not (isinstance(p.default, (int, float)) and not isinstance(p.default, bool)
                    and math.isfinite(p.default)):
                raise self.refuse(f"parameter {p.name!r} has default {p.default!r}; expected "
                                  "a finite number")
            if p.base and p.kind != "dynamic":
                raise self.refuse(f"parameter {p.name!r} is marked base but is {p.kind}; the "
                                  "identified base set holds dynamic parameters")
        dyn = [p for p in self.parameters if p.kind == "dynamic"]
        for a, b in zip(dyn, dyn[1:]):
            if b.base and not a.base:
                raise self.refuse(f"base parameter {b.name!r} is declared after {a.name!r}, "
                                  "which is not in the base set; expected the identified base "
                                  "set first")
        for c in self.x:
            if c.unit not in COORDINATE_UNITS:
                raise self.refuse(f"coordinate {c.name!r} has unit {c.unit!r}; expected one of "
                                  f"{COORDINATE_UNITS}")
        for group in ("qa", "qd"):
            for j in getattr(self, group):
                if j.type not in JOINT_UNITS:
                    raise self.refuse(f"joint {j.name!r} has type {j.type!r}; expected one of "
                                      f"{tuple(JOINT_UNITS)}")
                if j.unit != JOINT_UNITS[j.type]:
                    raise self.refuse(f"{j.type} joint {j.name!r} has unit {j.unit!r}; "
                                      f"expected {JOINT_UNITS[j.type]!r}")
        if not self.qa:
            raise self.refuse("no actuated joint is declared; expected at least one")
        if len(self.x) != len(self.qa):
            raise self.refuse(f"{len(self.x)} platform coordinates {self.x_names} and "
                              f"{len(self.qa)} actuated joints {self.qa_names}; expected as "
                              "many of each (n_dof)")
        for fn in ("h", "h_a", "bodies"):
            if not callable(getattr(self, fn)):
                raise self.refuse(f"{fn} is {getattr(self, fn)!r}; expected a function")
        names = {p.name: p for p in self.parameters}
        self._check_geometry(names)
        done = set()
        for f in self.friction:
            if not isinstance(f, Friction):
                raise self.refuse(f"friction holds {f!r}: expected a Friction")
            if f.joint not in self.qa_names:
                raise self.refuse(f"friction on joint {f.joint!r}, which is not an actuated "
                                  f"joint; expected one of {self.qa_names}")
            if f.joint in done:
                raise self.refuse(f"friction on joint {f.joint!r} is declared twice")
            done.add(f.joint)
            for term in ("coulomb", "viscous", "offset"):
                pn = getattr(f, term)
                if pn is None:
                    continue
                if pn not in names:
                    raise self.refuse(f"friction {term} of {f.joint!r} uses parameter {pn!r}, "
                                      f"which is not declared; expected one of "
                                      f"{tuple(names)}")
                if names[pn].kind != "dynamic":
                    raise self.refuse(f"friction {term} of {f.joint!r} uses {pn!r}, a "
                                      f"{names[pn].kind} parameter; expected a dynamic one")
        _check_legs(self)

    def _check_geometry(self, names):
        for fn in ("working_modes", "passive_modes", "passive_valid", "links",
                   "characteristic_length", "igm", "dgm", "passive"):
            v = getattr(self, fn)
            if v is not None and not callable(v):
                raise self.refuse(f"{fn} is {v!r}; expected a function or None")
        for attr in ("working_mode_default", "passive_mode_default"):
            v = getattr(self, attr)
            if v is None:
                continue
            try:
                ok = len(v) > 0 and all(int(e) == e and e in (-1, 1) for e in v)
            except TypeError:
                ok = False
            if not ok:
                raise self.refuse(f"{attr} is {v!r}; expected a tuple of +1/-1")
            object.__setattr__(self, attr, tuple(int(e) for e in v))
        for group in ("qa", "qd"):
            for j in getattr(self, group):
                if j.limits is None:
                    continue
                ok = isinstance(j.limits, tuple) and len(j.limits) == 2
                for b in (j.limits if ok else ()):
                    if isinstance(b, str):
                        ok = ok and b in names
                    else:
                        ok = ok and isinstance(b, (int, float)) and math.isfinite(b)
                if not ok:
                    raise self.refuse(f"joint {j.name!r} has limits {j.limits!r}; expected "
                                      "(lo, hi), each a declared parameter's name or a number")

    # ------------------------------------------------------------------ views
    @property
    def n_dof(self) -> int:
        """Number of actuated joints (= platform coordinates)."""
        return len(self.qa)

    @property
    def n_d(self) -> int:
        """Number of passive joints with dynamics."""
        return len(self.qd)

    @property
    def parameter_names(self) -> tuple:
        """Names of the declared parameters, in declaration order."""
        return tuple(p.name for p in self.parameters)

    @property
    def x_names(self) -> tuple:
        """Names of the platform coordinates, in order."""
        return tuple(c.name for c in self.x)

    @property
    def qa_names(self) -> tuple:
        """Names of the actuated joints, in order."""
        return tuple(j.name for j in self.qa)

    @property
    def qd_names(self) -> tuple:
        """Names of the passive joints, in order."""
        return tuple(j.name for j in self.qd)

    def defaults(self) -> dict:
        """Parameter name → default value."""
        return {p.name: float(p.default) for p in self.parameters}

    def values(self, given=None) -> dict:
        """Every parameter's value: the defaults with ``given`` (name → value, SI) applied;
        an unknown name or a value that is not a finite number is refused, named."""
        vals = self.defaults()
        given = dict(given or {})
        unknown = sorted(set(given) - set(vals))
        if unknown:
            raise InputError(f"robot {self.name!r} has no parameter(s) {unknown}; expected "
                             f"some of {self.parameter_names}")
        for k, v in given.items():
            try:
                f = float(v)
            except (TypeError, ValueError):
                f = float("nan")
            if not math.isfinite(f):
                raise InputError(f"parameter {k}={v!r} of robot {self.name!r}: expected a "
                                 "finite number")
            vals[k] = f
        return vals

    def fingerprint(self) -> str:
        """Text that changes whenever the declaration does: its data, and the source of the
        module(s) that define its functions (read by :mod:`inspect`, no other I/O)."""
        parts = [repr((self.name, self.parameters, self.x, self.qa, self.qd, self.friction))]
        seen: set = set()
        todo = []
        for fn in (self.h, self.h_a, self.bodies):
            mod = inspect.getmodule(fn)
            if mod is None:
                parts.append(getattr(fn, "__qualname__", repr(fn)))
            else:
                todo.append(mod)
        while todo:             # the declaring modules and the pkmcross modules they use
            mod = todo.pop()
            if mod.__name__ in seen:
                continue
            seen.add(mod.__name__)
            try:
                parts.append(inspect.getsource(mod))
            except (OSError, TypeError):
                parts.append(mod.__name__)
            for v in vars(mod).values():
                dep = v if inspect.ismodule(v) else inspect.getmodule(v) if callable(v) else None
                if dep is not None and dep.__name__.startswith("pkmcross."):
                    todo.append(dep)
        return "\n".join(parts)


# ---------------------------------------------------------------------- symbols seen by a declaration
class Named(tuple):
    """A tuple of symbols that can also be read by name (``qa.q11``); an unknown name is a
    :class:`DeclarationError` naming the group and what it holds."""

    def __new__(cls, robot: Robot, group: str, names, values):
        obj = super().__new__(cls, values)
        obj._robot, obj._group, obj._names = robot, group, tuple(names)
        return obj

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self[self._names.index(name)]
        except ValueError:
            raise self._robot.refuse(f"{self._group}.{name} is used but {name!r} is not one of "
                                     f"the declared {self._group} {self._names}") from None


class _Params:
    """The parameters as symbols, by name; an undeclared one is refused."""

    def __init__(self, robot: Robot, symbols: dict):
        self._robot, self._symbols = robot, symbols

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        try:
            return self._symbols[name]
        except KeyError:
            raise self._robot.refuse(f"parameter {name!r} is used but not declared; expected "
                                     f"one of {tuple(self._symbols)}") from None


class Ops:
    """The functions a declaration may call, on a symbolic backend's scalars: ``sin``,
    ``cos``, ``sqrt``, and planar vectors as 2-tuples (``u``, ``uperp``, ``rot``, ``add``,
    ``sub``, ``scale``, ``dot``, ``cross``)."""

    def __init__(self, sin, cos, sqrt):
        self.sin, self.cos, self.sqrt = sin, cos, sqrt

    def u(self, q):
        """(cos q, sin q)."""
        return (self.cos(q), self.sin(q))

    def uperp(self, q):
        """(−sin q, cos q): u(q) turned by +90°."""
        return (-self.sin(q), self.cos(q))

    def rot(self, phi, v):
        """R(φ) v."""
        c, s = self.cos(phi), self.sin(phi)
        return (c * v[0] - s * v[1], s * v[0] + c * v[1])

    @staticmethod
    def add(*vs):
        """Sum of 2-vectors given as (x, y) pairs."""
        return (sum(v[0] for v in vs), sum(v[1] for v in vs))

    @staticmethod
    def sub(a, b):
        """Difference a − b of two (x, y) pairs."""
        return (a[0] - b[0], a[1] - b[1])

    @staticmethod
    def scale(k, v):
        """The (x, y) pair ``v`` scaled by ``k``."""
        return (k * v[0], k * v[1])

    @staticmethod
    def dot(a, b):
        """Dot product of two (x, y) pairs."""
        return a[0] * b[0] + a[1] * b[1]

    @staticmethod
    def cross(a, b):
        """Planar cross product a_x b_y − a_y b_x of two (x, y) pairs (a scalar)."""
        return a[0] * b[1] - a[1] * b[0]


def evaluate(robot: Robot, ops: Ops, params: dict, x, qa, qd):
    """Call the declaration's functions on symbols: ``(h, h_a, bodies)`` as lists.

    ``params`` maps every parameter name to its symbol; ``x``, ``qa``, ``qd`` are sequences
    of symbols. Refuses (:class:`DeclarationError`) an undeclared parameter or coordinate, a
    coordinate index beyond those declared, a closure of the wrong dimension and a body
    that is not a :class:`Body` of a known part with a 2-vector centre of mass.
    """
    p = _Params(robot, dict(params))
    X = Named(robot, "x", robot.x_names, x)
    QA = Named(robot, "qa", robot.qa_names, qa)
    QD = Named(robot, "qd", robot.qd_names, qd)
    out = []
    for fn, args, n in (("h", (X, QA), robot.n_dof), ("h_a", (X, QA, QD), robot.n_d),
                        ("bodies", (X, QA, QD), None)):
        try:
            val = list(getattr(robot, fn)(ops, p, *args))
        except IndexError as e:
            raise robot.refuse(f"{fn} indexes a coordinate that is not declared ({e}); "
                               f"declared: x {robot.x_names}, qa {robot.qa_names}, "
                               f"qd {robot.qd_names}") from None
        if n is not None and len(val) != n:
            what = {"h": "n_dof = len(qa)", "h_a": "n_d = len(qd)"}[fn]
            raise robot.refuse(f"{fn} returns {len(val)} equations; expected {n} ({what})")
        out.append(val)
    for b in out[2]:
        if not isinstance(b, Body):
            raise robot.refuse(f"bodies returns {b!r}; expected Body instances")
        if b.part not in PARTS:
            raise robot.refuse(f"body {b.name!r} has part {b.part!r}; expected one of {PARTS}")
        if len(tuple(b.com)) != 2:
            raise robot.refuse(f"body {b.name!r} has a centre of mass of {len(tuple(b.com))} "
                               "components; expected (x, y)")
    return out[0], out[1], out[2]
