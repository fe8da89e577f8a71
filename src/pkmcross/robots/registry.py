"""The registry's entry type and lookups (see :mod:`pkmcross.robots`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.core.sensors import SensorModel

__all__ = ["Robot", "register", "names", "get", "entries", "for_mechanism", "by_case",
           "by_cli_name", "cli_names", "case_names", "UnknownRobot"]


class UnknownRobot(InputError, KeyError):
    """A robot, case or CLI name that is not in the registry."""

    def __str__(self):                 # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


@dataclass(frozen=True)
class Robot:
    """One robot of the registry.

    name : registry key (``pkmcross.robots.get(name)``).
    title : what reports call it ("LS2N five-bar").
    label : short name for figure titles ("Five-bar").
    mechanism_class : its :class:`~pkmcross.model.mechanism.Mechanism` subclass.
    build : () -> the default model (e.g. ``FiveBar.ls2n``); ``build_name`` spells it.
    case : name of its experiment case, which is also its preset's name.
    preset : (mechanism, snap) -> the case's reference (planned once per process).
    case_alias : the value of ``pkmcross reproduce --case`` that runs it.
    cli_name : the value of ``--mechanism`` of plan / trajectory / workspace / tune-eps
        (None: reached through its case only).
    controllers, plants : the controllers its case compares and the plants that run it.
    trial_parameters : the identified parameters its repeated trials perturb.
    eps : ε = ε_s of eqs. (39) and (52) its controllers use by default.
    trial_sensor : the encoders of its repeated trials.
    observer : :class:`~pkmcross.observer.observer.ModeObserver` keyword arguments of its
        case (window_s, regular_inv_kappa, dgm_every).
    plant_builders : {plant name: (params, dt, backend) -> Plant}.
    true_params : (model, scales) -> the plant's parameters, ``scales`` a dict with
        ``m3``, ``zz`` (multipliers) and ``distal_mass`` (kg, five-bar only).
    distal_mass : whether a distal-mass error (``true_distal_mass``) applies to it.
    snap : whether its preset can be snapped onto the locus (``--snap``).
    lost_friction : the planner's bound on friction lost in the projection (None: none).
    zoom_half : half-width (m) of the zoom around its crossings in figures (None: from
        the reference).
    map_zoom_half : half-width (m) of the zoomed workspace map under that zoom (a little
        wider, so that the map covers it; None: from the reference).
    map_points : whether workspace maps of its case label the preset's points A, B, S.
    kind : the singularity its preset crosses: "type2" or "lpjts" (a passive dyad's).
    reproduce_options : the ``pkmcross reproduce`` options only some cases take that its
        case takes (``--eps-p``, ``--study``, ``--true-distal-mass``, ``--snap``).
    slice_phi : rad, the default orientation of its workspace slice (robots whose pose has
        an orientation; None otherwise).
    pose_point : what the position part (x, y) of its pose is, as figures name it ("B1" on
        the 3-RPR, "the platform centre" on the 3-RRR; "the end effector" by default).
    pose_mark : the short name of that point written on animation frames (default: the
        pose point).
    scales_meaning : what ``--true-m3-scale`` and ``--true-zz-scale`` multiply on its plant,
        a format string with {m3} and {zz} (None: the five-bar's or 3-RPR's own wording).
    platform_joints : the letter figures name the platform's joints with ("B": B1, B2, B3),
        the vertices of the last closed polyline of ``link_polylines``.
    """

    name: str
    title: str
    label: str
    mechanism_class: type
    build: Callable
    build_name: str
    case: str
    preset: Callable
    case_alias: str
    cli_name: str | None
    controllers: tuple
    plants: tuple
    trial_parameters: tuple
    eps: float
    trial_sensor: SensorModel
    observer: dict = field(default_factory=dict)
    plant_builders: dict = field(default_factory=dict)
    true_params: Callable | None = None
    distal_mass: bool = False
    snap: bool = False
    lost_friction: float | None = None
    zoom_half: float | None = None
    map_zoom_half: float | None = None
    map_points: bool = False
    kind: str = "type2"
    reproduce_options: tuple = ()
    slice_phi: float | None = None
    pose_point: str = "the end effector"
    pose_mark: str | None = None
    platform_joints: str = "B"
    scales_meaning: str | None = None

    def plant(self, kind: str, params, dt: float = 1e-4, backend=None):
        """Its plant ``kind`` (one of :attr:`plants`) with true parameters ``params``."""
        if kind not in self.plant_builders:
            raise InputError(f"plant must be one of {list(self.plant_builders)} for the "
                             f"{self.title}, got {kind!r}")
        return self.plant_builders[kind](params, dt, backend)

    def _names(self, what: str) -> tuple:
        """The model's coordinate/joint names or units: class attributes of a hand-written
        robot, read off the declaration of a declared one (nothing is derived for it)."""
        v = getattr(self.mechanism_class, what, None)
        if isinstance(v, (tuple, list)):
            return tuple(v)
        decl = self.mechanism_class.declaration
        return {"coordinate_names": decl.x_names, "joint_names": decl.qa_names,
                "coordinate_units": tuple(c.unit for c in decl.x),
                "joint_units": tuple(j.unit for j in decl.qa)}[what]

    @property
    def pose_names(self) -> tuple:
        """The platform coordinates as the CLI spells a pose's values (X, Y[, PHI])."""
        return tuple(c.upper() for c in self._names("coordinate_names"))

    @property
    def pose_units(self) -> str:
        """Their units, "m" when all agree, else listed ("m, m, rad")."""
        u = self._names("coordinate_units")
        return u[0] if len(set(u)) == 1 else ", ".join(u)

    @property
    def effort_unit(self) -> str:
        """The unit of its actuator efforts: N·m for revolute actuators, N for prismatic
        ones, both when mixed."""
        u = {"N·m" if j == "rad" else "N" for j in self._names("joint_units")}
        return u.pop() if len(u) == 1 else "N or N·m"

    @property
    def has_orientation(self) -> bool:
        """Whether its platform pose has an orientation (workspace maps are then slices at
        one orientation, and figures show the platform)."""
        return len(self._names("coordinate_names")) > 2

    @property
    def joint_units(self) -> tuple:
        """The units of its actuated joints (rad or m), in joint order."""
        return self._names("joint_units")

    @property
    def prismatic(self) -> bool:
        """Whether its actuated joints are prismatic (lengths in m)."""
        return all(j == "m" for j in self._names("joint_units"))

    def describe(self, mechanism=None) -> str:
        """One line for reports: its title, how its default model is built and, for a
        robot with strokes, their range."""
        m = self.build() if mechanism is None else mechanism
        strokes = (f", strokes [{m.rho_min:g}, {m.rho_max:g}] m"
                   if hasattr(m, "rho_min") and hasattr(m, "rho_max") else "")
        return f"{self.title} ({self.build_name}){strokes}"

    @property
    def who(self) -> str:
        """How the CLI's messages name it: "the five-bar" (the commands' default robot),
        "the 3-RPR (--mechanism 3rpr)" (any other)."""
        name = self.label[0].lower() + self.label[1:]
        default = self.cli_name == cli_names()[0] if self.cli_name else True
        return f"the {name}" + ("" if default else f" (--mechanism {self.cli_name})")


_REGISTRY: dict[str, Robot] = {}


def register(robot: Robot) -> Robot:
    """Add ``robot`` to the registry (its name, case and CLI name must be new)."""
    if not isinstance(robot, Robot):
        raise InputTypeError(f"register takes a Robot, got {type(robot).__name__}")
    for other in _REGISTRY.values():
        for what in ("name", "case", "case_alias"):
            if getattr(other, what) == getattr(robot, what):
                raise InputError(f"robot {robot.name!r}: {what} {getattr(robot, what)!r} is "
                                 f"already robot {other.name!r}'s")
        if robot.cli_name is not None and other.cli_name == robot.cli_name:
            raise InputError(f"robot {robot.name!r}: CLI name {robot.cli_name!r} is already "
                             f"robot {other.name!r}'s")
    missing = [p for p in robot.plants if p not in robot.plant_builders]
    if missing:
        raise InputError(f"robot {robot.name!r}: plants {missing} have no builder")
    _REGISTRY[robot.name] = robot
    return robot


def names() -> tuple:
    """The registered robots, in registration order."""
    return tuple(_REGISTRY)


def entries() -> tuple:
    """The registered :class:`Robot` entries, in registration order."""
    return tuple(_REGISTRY.values())


def get(name: str) -> Robot:
    """The entry named ``name`` (UnknownRobot, a KeyError and ValueError, otherwise)."""
    try:
        return _REGISTRY[name]
    except (KeyError, TypeError):
        raise UnknownRobot(f"robot must be one of {list(_REGISTRY)}, got {name!r}") from None


def case_names() -> tuple:
    """The experiment cases, one per robot."""
    return tuple(r.case for r in _REGISTRY.values())


def by_case(case: str) -> Robot:
    """The robot whose experiment case (or ``reproduce --case`` alias) is ``case``."""
    for r in _REGISTRY.values():
        if case in (r.case, r.case_alias):
            return r
    raise UnknownRobot(f"case must be one of {list(case_names())}, got {case!r}")


def cli_names() -> tuple:
    """The values of ``--mechanism``."""
    return tuple(r.cli_name for r in _REGISTRY.values() if r.cli_name)


def by_cli_name(name: str) -> Robot:
    """The robot ``--mechanism name`` selects."""
    for r in _REGISTRY.values():
        if r.cli_name is not None and r.cli_name == name:
            return r
    raise UnknownRobot(f"--mechanism must be one of {list(cli_names())}, got {name!r}")


def for_mechanism(mechanism) -> Robot:
    """The entry of ``mechanism``'s class (a model instance or the class itself)."""
    cls = mechanism if isinstance(mechanism, type) else type(mechanism)
    for r in _REGISTRY.values():
        if cls is r.mechanism_class:
            return r
    for r in _REGISTRY.values():            # a subclass of a registered robot
        if issubclass(cls, r.mechanism_class):
            return r
    raise UnknownRobot(f"no registered robot is a {cls.__name__} (registered: "
                       f"{[r.mechanism_class.__name__ for r in _REGISTRY.values()]})")

