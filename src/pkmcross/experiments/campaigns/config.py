"""Campaign configuration: the TOML schema, its validation and the normalised form.

A campaign file has one ``[campaign]`` table (what is run, how often, with which seed) and
tables of *factors* — every setting of a trial that may vary::

    [campaign]
    name = "paper-robustness"         # letters, digits, . _ -
    case = "paper-table2"             # one of pkmcross.experiments.cases.CASES
    trials_per_cell = 1000
    seed = 0                          # default 0
    chunk_size = 25                   # trials per task (default 20); not part of the hash

    [controller]
    name = "singular"
    eps = {grid = [0.05, 0.1, 0.2]}   # a grid: one cell per value

    [sensor]
    encoder_bits = 17
    noise_std_rad = 2e-5
    offset_level_rad = 8.726646e-4    # per joint U(-level, level), drawn per trial

    [plant_error_fraction]            # relative: factor 1 + δ, δ ~ U(-level, level)
    all = 0.2                         # every dynamic parameter of the case's mechanism
    m3 = {uniform = [0.0, 0.3]}       # a per-name level overrides ``all``

    [geometry_error_m]                # absolute, m: δ ~ U(-level, level)
    all = 5e-4

An optional ``[model]`` table gives the *controller* other dynamic parameters than the
case's defaults (e.g. identified ones, issue 24) — the plant's truth is still drawn around
the case's mechanism::

    [model]
    file = "ident/identified.json"    # a model file (relative to the campaign file), or
    # parameters = {zz11 = 0.0135, m3 = 0.55}

A factor's value is a constant (``eps = 0.1``), a grid (``{grid = [...]}``: the cells of the
campaign are the cartesian product of every gridded factor, in schema order), or a
distribution drawn per trial: ``{uniform = [lo, hi]}``, ``{normal = [mean, std]}`` (with
``clip = [lo, hi]`` when the factor is bounded) or ``{choice = [...]}``. Integer, text and
true/false factors take constants, grids and choices only. ``"none"`` stands for "not set"
where a factor may be unset (a torque limit, an encoder).

Units are SI and in the key names where a reader could doubt: angles in rad, lengths in m,
efforts in N·m (``_nm``). The joint unit of the case replaces ``rad`` by ``m`` and ``nm``
by ``n`` for the prismatic joints of ``rpr-crossing`` (``noise_std_m``,
``torque_limit_n``).

Every unknown key, bad value or contradiction is refused (:class:`ConfigError`) with the key,
the TOML line and what was expected, before any trial runs. :class:`CampaignConfig` is the
validated, frozen form; :meth:`CampaignConfig.to_dict` its normalised plain-data form (every
factor explicit, defaults included), stored with the results with its hash.
"""

from __future__ import annotations

import difflib
import hashlib
import itertools
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pkmcross import robots
from pkmcross.core.errors import InputError
from pkmcross.experiments.cases import CASES, ExperimentConfig, case_model_and_reference
from pkmcross.identification.params import declaration_of
from pkmcross.model.mechanism_nb import spec as kernel_spec
from pkmcross.model.model_file import check_model_data
from pkmcross.simulation.loop import MAX_SAMPLES

__all__ = ["ConfigError", "Key", "Factor", "CampaignConfig", "schema", "load_config",
           "parse_config", "SECTIONS", "META_KEYS", "FORMAT", "RATE_RANGE", "MAX_TRIALS"]

#: version of the normalised form (stored with the results)
FORMAT = 1
#: control rate range, Hz (as ``pkmcross reproduce --rate``)
RATE_RANGE = (10.0, 100_000.0)
#: trials of one campaign
MAX_TRIALS = 1_000_000
#: tables of a campaign file, in schema order
SECTIONS = ("campaign", "plant", "controller", "loop", "sensor", "plant_error_fraction",
            "geometry_error_m")
#: the ``[campaign]`` keys (not factors): name → (kind, required, what is expected)
META_KEYS = {
    "name": ("str", True, "a name of letters, digits, '.', '_' or '-' (at most 64)"),
    "case": ("str", True, None),
    "description": ("str", False, "text"),
    "seed": ("int", False, "a non-negative integer"),
    "trials_per_cell": ("int", True, f"an integer in [1, {MAX_TRIALS:,}]"),
    "chunk_size": ("int", False, "an integer in [1, 100000] (trials per task)"),
}
_DISTRIBUTIONS = ("grid", "uniform", "normal", "choice")
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}$")


class ConfigError(InputError):
    """A refused campaign configuration: ``key`` (dotted path), ``line`` (1-based, when
    known) and the message naming what was expected."""

    def __init__(self, key, message, line=None, source=None):
        self.key, self.line, self.source, self.reason = key, line, source, message
        super().__init__(self._text())

    def _text(self):
        where = ""
        if self.source:
            where = f"{self.source}:{self.line}: " if self.line else f"{self.source}: "
        elif self.line:
            where = f"line {self.line}: "
        return f"{where}{self.key}: {self.reason}" if self.key else f"{where}{self.reason}"

    def located(self, line, source):
        """The same error with the TOML line and source file attached (a line already known
        is kept)."""
        return ConfigError(self.key, self.reason, line if self.line is None else self.line,
                           source)


# --------------------------------------------------------------------------- the schema

def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return repr(v) if isinstance(v, str) else str(v)


@dataclass(frozen=True)
class Key:
    """One factor of the schema: ``section.name``, its kind (``float``, ``int``, ``str``,
    ``bool``), default, range or choices, whether it may be unset (``"none"``), unit and a
    line of documentation."""

    section: str
    name: str
    kind: str
    default: object = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple | None = None
    optional: bool = False
    unit: str = ""
    doc: str = ""

    @property
    def path(self) -> str:
        """``section.name``: the key as the normalised configuration names it."""
        return f"{self.section}.{self.name}"

    def expected(self) -> str:
        """What a value of this key must be, in words."""
        if self.kind == "bool":
            text = "true or false"
        elif self.choices is not None:
            text = "one of " + ", ".join(_fmt(c) for c in self.choices)
        else:
            what = "an integer" if self.kind == "int" else "a number"
            u = f" {self.unit}" if self.unit else ""
            if self.lo is not None and self.hi is not None:
                text = (f"{what} in {'(' if self.lo_open else '['}{_fmt(self.lo)}, "
                        f"{_fmt(self.hi)}{')' if self.hi_open else ']'}{u}")
            elif self.lo is not None:
                text = f"{what} {'>' if self.lo_open else '>='} {_fmt(self.lo)}{u}"
            else:
                text = what + u
        return text + (' or "none"' if self.optional else "")

    def check(self, v):
        """``v`` converted to this key's type, or :class:`ConfigError`."""
        if v is None or (isinstance(v, str) and v == "none"):
            if self.optional:
                return None
            raise ConfigError(self.path, f"expected {self.expected()}, got {_fmt(v)}")
        bad = ConfigError(self.path, f"expected {self.expected()}, got {_fmt(v)} "
                                     f"({_tname(v)})")
        if self.kind == "bool":
            if not isinstance(v, (bool, np.bool_)):
                raise bad
            return bool(v)
        if self.kind == "str":
            if not isinstance(v, str) or (self.choices is not None and v not in self.choices):
                raise bad
            return v
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer,
                                                                  np.floating)):
            raise bad
        if self.kind == "int":
            if isinstance(v, (float, np.floating)):
                raise bad
            v = int(v)
        else:
            v = float(v)
            if not math.isfinite(v):
                raise bad
        if (self.lo is not None and (v < self.lo or (self.lo_open and v == self.lo))) or \
                (self.hi is not None and (v > self.hi or (self.hi_open and v == self.hi))):
            raise ConfigError(self.path, f"expected {self.expected()}, got {_fmt(v)}")
        return v


def _tname(v) -> str:
    return {bool: "true/false", int: "integer", float: "number", str: "text", list: "array",
            dict: "table"}.get(type(v), type(v).__name__)


def _case_units(case: str):
    """(joint unit 'rad' | 'm', effort suffix 'nm' | 'n', mechanism model) of a case."""
    model = CASES[case].model()
    ju = model.joint_units[0]
    return ("m" if ju == "m" else "rad"), ("n" if ju == "m" else "nm"), model


_SCHEMAS: dict = {}


#: keys added after campaigns were run: at their default they are left out of the hash, so
#: an earlier campaign's output still resumes
_ADDED_KEYS = ("controller.offset_bound_rad", "controller.offset_bound_m")


def schema(case: str) -> dict:
    """The factors of ``case``: ``{path: Key}`` in schema order (the order of the cells'
    cartesian product and of the per-trial draws)."""
    if case in _SCHEMAS:
        return _SCHEMAS[case]
    c = CASES[case]
    J, E, model = _case_units(case)
    rev = J == "rad"
    compiled = kernel_spec(model) is not None
    keys = [
        Key("plant", "model", "str", "kkt", choices=tuple(c.plants),
            doc="plant: kkt (the KKT closed chain, compiled) or pinocchio (slow)"),
        Key("plant", "dt_s", "float", 1e-4, lo=0.0, hi=1e-3, lo_open=True, unit="s",
            doc="RK4 step of the plant"),
    ]
    if c.robot.distal_mass:
        keys.append(Key("plant", "distal_mass_kg", "float", 0.0, lo=0.0, hi=10.0, unit="kg",
                        doc="mass of each distal link in the plant (uniform bar; the model "
                            "has none)"))
    keys += [
        Key("controller", "name", "str", "singular", choices=tuple(c.controllers),
            doc="controller of pkmcross.experiments.cases.make_controller"),
        Key("controller", "omega_rad_per_s", "float", 30.0, lo=0.0, hi=1e4, lo_open=True,
            unit="rad/s", doc="closed-loop natural frequency: kp = ω², kd = 2ζω"),
        Key("controller", "zeta", "float", 1.0, lo=0.0, hi=10.0, lo_open=True,
            doc="damping ratio"),
        Key("controller", "kp_per_s2", "float", None, lo=0.0, hi=1e8, lo_open=True,
            optional=True, unit="1/s²", doc="proportional gain (with kd_per_s, instead of "
            "omega and zeta: ω = √kp, ζ = kd / (2√kp))"),
        Key("controller", "kd_per_s", "float", None, lo=0.0, hi=1e5, lo_open=True,
            optional=True, unit="1/s", doc="derivative gain (with kp_per_s2)"),
        Key("controller", "eps", "float", float(c.eps), lo=0.0, hi=0.5, lo_open=True,
            hi_open=True, doc="ε of eq. (39) on 1/κ(A)"),
        Key("controller", "eps_s", "float", None, lo=0.0, hi=0.5, lo_open=True, hi_open=True,
            optional=True, doc="ε_s of eq. (52) (none: equal to eps)"),
        Key("controller", "eps_p", "float", 0.1, lo=0.0, hi=0.5, lo_open=True, hi_open=True,
            doc="ε_p of eq. (42), also the LPJTS projection threshold"),
        Key("controller", "estimator", "str", "desired", choices=("desired", "dgm"),
            doc="platform state from the reference (paper) or from the DGM"),
        Key("controller", "row_scale", "str", "paper", choices=("paper", "matched"),
            doc="weight of the criterion row of eqs. (35)/(40)"),
        Key("controller", f"offset_bound_{J}", "float", None, lo=0.0, hi=1.0, optional=True,
            unit=J, doc="the crossing controller's calibration accuracy β: every offset within ±β "
                        "(none: the sensor's offset_level, the bound the trial's offsets "
                        "are drawn within); the other controllers ignore it"),
        Key("loop", "rate_hz", "float", 1000.0, lo=RATE_RANGE[0], hi=RATE_RANGE[1], unit="Hz",
            doc="control rate"),
        # a robot without compiled kernels (a declared one, the 3-RRR) runs the numpy path:
        # its default, and its only choice (the others' default, and so their hashes, stay)
        Key("loop", "backend", "str", "compiled" if compiled else "numpy",
            choices=("compiled", "numpy") if compiled else ("numpy",),
            doc="compiled controller, plant and loop, or the readable numpy path (slow)"
                + ("" if compiled else f"; the {c.robot.label} has no compiled kernels yet")),
        Key("loop", f"torque_limit_{E}", "float", None, lo=0.0, hi=1e6, lo_open=True,
            optional=True, unit="N·m" if rev else "N",
            doc="actuator saturation applied by the loop (none: no limit)"),
    ]
    if rev:
        keys += [
            Key("sensor", "encoder_bits", "int", None, lo=1, hi=40, optional=True,
                doc="rotary encoders of 2^bits counts per revolution (none: ideal)"),
            Key("sensor", "counts_per_rev", "int", None, lo=1, hi=2**40, optional=True,
                doc="rotary encoder counts per revolution (instead of encoder_bits)"),
        ]
    keys += [
        Key("sensor", f"resolution_{J}", "float", None, lo=0.0, hi=1.0, lo_open=True,
            optional=True, unit=J, doc="quantisation step (instead of encoder bits/counts)"),
        Key("sensor", f"noise_std_{J}", "float", 0.0, lo=0.0, hi=1.0, unit=J,
            doc="Gaussian position noise, added before quantisation"),
        Key("sensor", f"offset_level_{J}", "float", 0.0, lo=0.0, hi=1.0, unit=J,
            doc="calibration offset (sec. 4.3): per joint U(-level, level), drawn per trial "
                "and constant during it"),
        Key("sensor", "velocity", "str", "true", choices=("true", "difference"),
            doc="true: plant velocity + noise (tachometer); difference: backward difference "
                "of the measured positions"),
        Key("sensor", f"velocity_noise_std_{J}_per_s", "float", 0.0, lo=0.0, hi=100.0,
            unit=f"{J}/s", doc="Gaussian velocity noise (velocity = \"true\")"),
        Key("sensor", "delay", "bool", False, doc="deliver each reading one control period "
                                                   "late"),
    ]
    keys.append(Key("plant_error_fraction", "all", "float", 0.0, lo=0.0, hi=1.0, hi_open=True,
                    doc="relative level of every dynamic parameter (friction included): "
                        "plant value = model value × (1 + δ), δ ~ U(-level, level)"))
    for n in model.dynamic_parameter_names:
        keys.append(Key("plant_error_fraction", n, "float", None, lo=0.0, hi=1.0,
                        hi_open=True, doc=f"relative level of {n} (overrides all)"))
    keys.append(Key("geometry_error_m", "all", "float", 0.0, lo=0.0, hi=0.02, unit="m",
                    doc="absolute level of every geometric value of the plant (the controller "
                        "keeps the nominal geometry): δ ~ U(-level, level)"))
    for n in model.geometry_parameter_names:
        keys.append(Key("geometry_error_m", n, "float", None, lo=0.0, hi=0.02, unit="m",
                        doc=f"absolute level of {n} (overrides all)"))
    out = {k.path: k for k in keys}
    _SCHEMAS[case] = out
    return out


# --------------------------------------------------------------------------- factors

@dataclass(frozen=True)
class Factor:
    """The setting of one key: ``mode`` is ``value`` (``values = (v,)``), ``grid`` or
    ``choice`` (the values), ``uniform`` (lo, hi) or ``normal`` (mean, std) with ``clip``
    (lo, hi) or None."""

    key: str
    mode: str
    values: tuple
    clip: tuple | None = None

    @property
    def random(self) -> bool:
        """Whether the factor is drawn per trial (uniform, normal or choice)."""
        return self.mode in ("uniform", "normal", "choice")

    def to_dict(self) -> dict:
        """Plain-data form: ``{mode: value or values}`` (and ``clip``)."""
        d = {self.mode: self.values[0] if self.mode == "value" else list(self.values)}
        if self.clip is not None:
            d["clip"] = list(self.clip)
        return d

    @classmethod
    def from_dict(cls, key, d) -> "Factor":
        """From the normalised form (``{"value": v}``, ``{"grid": [...]}``, ...)."""
        if not isinstance(d, dict):
            raise ConfigError(key, f"expected a value or a table {{grid|uniform|normal|choice "
                              f"= [...]}}, got {_fmt(d)} ({_tname(d)})")
        modes = [m for m in ("value", *_DISTRIBUTIONS) if m in d]
        extra = sorted(set(d) - {"value", *_DISTRIBUTIONS, "clip"})
        if extra:
            raise ConfigError(key, f"unknown key {extra[0]!r} in the factor table; expected "
                              "one of grid, uniform, normal (with clip), choice")
        if len(modes) != 1:
            raise ConfigError(key, "a factor table takes exactly one of grid, uniform, normal, "
                              f"choice; got {', '.join(modes) or 'none'}")
        mode = modes[0]
        if "clip" in d and mode != "normal":
            raise ConfigError(key, "clip applies to normal distributions only")
        if mode == "value":
            v = d["value"]
            if isinstance(v, (list, dict)):
                raise ConfigError(key, f"expected a single value, got {_fmt(v)} ({_tname(v)}); "
                                  "write {grid = [...]} for a grid")
            return cls(key, "value", (v,))
        vals = d[mode]
        if not isinstance(vals, list):
            raise ConfigError(key, f"{mode} takes an array, got {_fmt(vals)} ({_tname(vals)})")
        clip = d.get("clip")
        if clip is not None and (not isinstance(clip, list) or len(clip) != 2):
            raise ConfigError(key, f"clip takes [lo, hi], got {_fmt(clip)}")
        return cls(key, mode, tuple(vals), None if clip is None else tuple(clip))


def _check_factor(f: Factor, k: Key) -> Factor:
    """A factor with its values checked and converted by its key."""
    if f.mode in ("value", "grid", "choice"):
        if f.mode != "value" and not f.values:
            raise ConfigError(k.path, f"{f.mode} needs at least one value")
        vals = tuple(k.check(v) for v in f.values)
        if f.mode == "grid" and len(set(vals)) != len(vals):
            dup = next(v for v in vals if vals.count(v) > 1)
            raise ConfigError(k.path, f"grid repeats the value {_fmt(dup)}")
        return Factor(f.key, f.mode, vals)
    if k.kind != "float":
        raise ConfigError(k.path, f"{f.mode} draws numbers; {k.path} takes {k.expected()}: "
                          "use a value, a grid or a choice")
    if len(f.values) != 2:
        what = "[lo, hi]" if f.mode == "uniform" else "[mean, std]"
        raise ConfigError(k.path, f"{f.mode} takes {what}, got {_fmt(list(f.values))}")
    if f.mode == "uniform":
        lo, hi = (k.check(v) for v in f.values)
        if lo is None or hi is None or lo > hi:
            raise ConfigError(k.path, f"uniform takes [lo, hi] with lo <= hi, each "
                              f"{k.expected()}; got {_fmt(list(f.values))}")
        return Factor(f.key, "uniform", (lo, hi))
    mean, std = f.values
    free = Key(k.section, k.name, "float")
    mean, std = free.check(mean), free.check(std)
    if std < 0:
        raise ConfigError(k.path, f"normal takes [mean, std] with std >= 0, got std {std:g}")
    clip = f.clip
    if clip is None:
        lo, hi = mean - 6 * std, mean + 6 * std
        try:
            k.check(lo), k.check(hi)
        except ConfigError:
            raise ConfigError(k.path, f"normal [{mean:g}, {std:g}] reaches outside "
                              f"{k.expected()} (mean ± 6 std = [{lo:g}, {hi:g}]); add "
                              "clip = [lo, hi] inside that range") from None
        return Factor(f.key, "normal", (mean, std))
    lo, hi = (k.check(v) for v in clip)
    if lo is None or hi is None or lo > hi:
        raise ConfigError(k.path, f"clip takes [lo, hi] with lo <= hi, each {k.expected()}")
    return Factor(f.key, "normal", (mean, std), (lo, hi))


def _possible(f: Factor) -> tuple:
    """The values a factor can take (the bounds for continuous draws)."""
    if f.mode == "uniform":
        return f.values
    if f.mode == "normal":
        return f.clip if f.clip is not None else (f.values[0] - 6 * f.values[1],
                                                  f.values[0] + 6 * f.values[1])
    return f.values


# --------------------------------------------------------------------------- the config

@dataclass(frozen=True)
class CampaignConfig:
    """A validated campaign: the ``[campaign]`` settings and one :class:`Factor` per key of
    :func:`schema` (defaults included), in schema order.

    Raises :class:`ConfigError` (naming the key) for any bad value or contradiction.
    """

    name: str
    case: str
    trials_per_cell: int
    factors: tuple
    seed: int = 0
    chunk_size: int = 20
    description: str = ""
    #: keys the file set explicitly (the rest are defaults); used for cross-key checks
    given: frozenset = field(default_factory=frozenset)
    #: the controller's dynamic parameters ((name, value), sorted) of a ``[model]`` table;
    #: empty: the case's defaults
    model: tuple = ()

    def __post_init__(self):
        meta = {"name": self.name, "case": self.case, "trials_per_cell": self.trials_per_cell,
                "seed": self.seed, "chunk_size": self.chunk_size,
                "description": self.description}
        for k, v in meta.items():
            _check_meta(k, v)
        sch = schema(self.case)
        by_key = {}
        for f in self.factors:
            if f.key not in sch:
                raise ConfigError(f.key, _unknown_text(f.key, sch, self.case))
            if f.key in by_key:
                raise ConfigError(f.key, "given twice")
            by_key[f.key] = _check_factor(f, sch[f.key])
        for path, k in sch.items():          # every key explicit, in schema order
            if path not in by_key and (k.default is not None or not _level_key(path)):
                by_key[path] = Factor(path, "value", (k.default,))
        ordered = tuple(by_key[p] for p in sch if p in by_key)
        object.__setattr__(self, "factors", ordered)
        object.__setattr__(self, "given", frozenset(self.given) & frozenset(by_key))
        object.__setattr__(self, "model", _check_model(dict(self.model), self.case))
        _cross_checks(self, CASES[self.case])

    # ---- factors -----------------------------------------------------------------
    def factor(self, key) -> Factor | None:
        """The factor of key ``key`` (``section.name``), or None."""
        return next((f for f in self.factors if f.key == key), None)

    @property
    def grid_factors(self) -> tuple:
        """The gridded factors, in schema order (the cells' cartesian product)."""
        return tuple(f for f in self.factors if f.mode == "grid")

    @property
    def random_factors(self) -> tuple:
        """The factors drawn per trial, in schema order."""
        return tuple(f for f in self.factors if f.random)

    @property
    def n_cells(self) -> int:
        """Number of cells: the product of the grids' lengths (1 without a grid)."""
        return int(np.prod([len(f.values) for f in self.grid_factors])) if self.grid_factors \
            else 1

    @property
    def n_trials(self) -> int:
        """Number of trials: cells × trials per cell."""
        return self.n_cells * self.trials_per_cell

    def cell_values(self, cell: int) -> dict:
        """Values of the gridded factors in cell ``cell`` (cartesian product in schema
        order, the last factor varying fastest)."""
        if not 0 <= cell < self.n_cells:
            raise InputError(f"cell must be in [0, {self.n_cells - 1}], got {cell}")
        out = {}
        for f in reversed(self.grid_factors):
            cell, i = divmod(cell, len(f.values))
            out[f.key] = f.values[i]
        return dict(reversed(list(out.items())))

    def cells(self):
        """All cells as dicts, in index order."""
        grids = self.grid_factors
        return [dict(zip([f.key for f in grids], combo))
                for combo in itertools.product(*[f.values for f in grids])]

    # ---- plain data ----------------------------------------------------------------
    def to_dict(self) -> dict:
        """The normalised form (JSON-ready; :meth:`from_dict` reads it back). A ``model``
        entry only when the campaign has a ``[model]`` table (so the hash of a campaign
        without one is unchanged)."""
        extra = {"model": dict(self.model)} if self.model else {}
        return {"format": FORMAT, **extra,
                "campaign": {"name": self.name, "case": self.case,
                             "description": self.description, "seed": self.seed,
                             "trials_per_cell": self.trials_per_cell,
                             "chunk_size": self.chunk_size},
                "factors": {f.key: f.to_dict() for f in self.factors},
                "given": sorted(self.given)}

    @classmethod
    def from_dict(cls, d) -> "CampaignConfig":
        """The configuration from its normalised form (:meth:`to_dict`).

        Raises :class:`ConfigError` when ``d`` is not of format :data:`FORMAT`."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ConfigError(None, f"not a normalised campaign configuration of format "
                              f"{FORMAT}")
        c = d["campaign"]
        factors = tuple(Factor.from_dict(k, v) for k, v in d["factors"].items())
        return cls(name=c["name"], case=c["case"], trials_per_cell=c["trials_per_cell"],
                   factors=factors, seed=c["seed"], chunk_size=c["chunk_size"],
                   description=c["description"], given=frozenset(d.get("given", ())),
                   model=tuple(sorted((d.get("model") or {}).items())))

    def hashed_dict(self) -> dict:
        """What the rows depend on: the normalised form without the execution setting
        ``chunk_size`` (rows do not depend on how trials are grouped into tasks), without
        ``description`` (documentation: editing it must not block a resume; hashed as the
        empty text, so that a campaign without one keeps the hash earlier versions gave it)
        and without ``given`` (a default written out gives the same rows)."""
        d = self.to_dict()
        for k in _ADDED_KEYS:            # keys added later: at their default, hashed as before
            if d["factors"].get(k) == {"value": None}:
                del d["factors"][k]
        del d["campaign"]["chunk_size"]
        d["campaign"]["description"] = ""
        del d["given"]
        return d

    @property
    def config_hash(self) -> str:
        """SHA-256 of the canonical JSON of :meth:`hashed_dict`."""
        text = json.dumps(self.hashed_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def campaign_id(self) -> str:
        """``<name>-<first 10 hex digits of the configuration hash>``."""
        return f"{self.name}-{self.config_hash[:10]}"


def _check_model(params: dict, case: str) -> tuple:
    """The ``[model]`` parameters, validated against the case's robot declaration (a model
    file's rules: known dynamic parameters, finite, masses > 0, friction ≥ 0)."""
    if not params:
        return ()
    entry = robots.by_case(case)
    try:
        vals = check_model_data({"robot": entry.name, "parameters": params},
                                declaration_of(CASES[case].model()), (entry.name,),
                                source="[model]")
    except InputError as e:
        raise ConfigError("model.parameters", str(e)) from None
    return tuple(sorted(vals.items()))


def _model_table(body, source) -> dict:
    """The parameters of a ``[model]`` table: ``parameters = {…}`` or ``file = "…"`` (a
    model file, relative to the campaign file's directory)."""
    keys = set(body)
    if keys - {"file", "parameters"} or len(keys) != 1:
        raise ConfigError("model", f"[model] takes one of file = \"identified.json\" or "
                          f"parameters = {{name = value}}; got {sorted(keys)}")
    if "parameters" in body:
        if not isinstance(body["parameters"], dict):
            raise ConfigError("model.parameters", "expected a table {name = value}")
        return dict(body["parameters"])
    f = body["file"]
    if not isinstance(f, str):
        raise ConfigError("model.file", f"expected a path, got {_fmt(f)}")
    p = Path(f)
    if not p.is_absolute() and source not in (None, "<config>"):
        p = Path(source).parent / p
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError:
        raise ConfigError("model.file", f"{p}: no such file") from None
    except (OSError, ValueError) as e:
        raise ConfigError("model.file", f"{p} cannot be read as JSON: {e}") from None
    if not isinstance(data, dict) or not isinstance(data.get("parameters"), dict):
        raise ConfigError("model.file", f"{p}: expected a model file with 'parameters'")
    return dict(data["parameters"])


def _level_key(path) -> bool:
    """Per-name error levels: absent unless given (they override ``all``)."""
    sec, name = path.split(".", 1)
    return sec in ("plant_error_fraction", "geometry_error_m") and name != "all"


def _unknown_text(path, sch, case) -> str:
    sec, _, name = path.partition(".")
    keys = [p.split(".", 1)[1] for p in sch if p.startswith(sec + ".")]
    near = difflib.get_close_matches(name, keys, n=1)
    hint = f"; did you mean {near[0]}?" if near else ""
    why = ""
    if sec == "plant" and name == "distal_mass_kg":
        takes = [r.case for r in robots.entries() if r.distal_mass]
        why = f" (distal_mass_kg applies to the {', '.join(takes)} case only: the other " \
              "cases have no five-bar distal links with a mass to add)"
    elif sec == "sensor" and name in ("encoder_bits", "counts_per_rev"):
        why = f" ({case} has prismatic joints: give resolution_m)"
    elif re.search(r"_(rad|nm)(_|$)", name) and "rad" not in str(keys):
        why = f" ({case} has prismatic joints: units m and N)"
    return f"unknown key in [{sec}]{why}; expected one of {', '.join(keys)}{hint}"


def _check_meta(k, v):
    kind, _, what = META_KEYS[k]
    path = f"campaign.{k}"
    if k == "case":
        if v not in CASES:
            raise ConfigError(path, f"expected one of {', '.join(CASES)}, got {_fmt(v)}")
        return
    if kind == "str":
        if not isinstance(v, str) or (k == "name" and not _NAME.match(v)):
            raise ConfigError(path, f"expected {what}, got {_fmt(v)} ({_tname(v)})")
        return
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ConfigError(path, f"expected {what}, got {_fmt(v)} ({_tname(v)})")
    lo, hi = {"seed": (0, 2**63 - 1), "trials_per_cell": (1, MAX_TRIALS),
              "chunk_size": (1, 100_000)}[k]
    if not lo <= v <= hi:
        raise ConfigError(path, f"expected {what}, got {v}")


def _cross_checks(cfg: CampaignConfig, case):
    """Contradictions between keys, refused before any trial runs."""
    f = cfg.factor
    given = cfg.given
    if cfg.n_trials > MAX_TRIALS:
        raise ConfigError("campaign.trials_per_cell", f"{cfg.n_cells} cells × "
                          f"{cfg.trials_per_cell} trials = {cfg.n_trials:,} trials; the limit "
                          f"is {MAX_TRIALS:,}")
    has_k = [k for k in ("controller.kp_per_s2", "controller.kd_per_s")
             if f(k) is not None and _possible(f(k)) != (None,)]
    if has_k:
        if len(has_k) == 1:
            other = ({"controller.kp_per_s2", "controller.kd_per_s"} - set(has_k)).pop()
            raise ConfigError(other, f"give both kp_per_s2 and kd_per_s (or neither: then "
                              f"omega_rad_per_s and zeta set kp = ω², kd = 2ζω); only "
                              f"{has_k[0].split('.')[1]} is given")
        for k in ("controller.omega_rad_per_s", "controller.zeta"):
            if k in given:
                raise ConfigError(k, "omega_rad_per_s/zeta and kp_per_s2/kd_per_s are two ways "
                                  "to set the same gains; give one pair")
        for k in has_k:
            if None in _possible(f(k)):
                raise ConfigError(k, "a grid or choice of gains may not hold \"none\"")
    J = "m" if "sensor.resolution_m" in schema(cfg.case) else "rad"
    enc = [k for k in ("sensor.encoder_bits", "sensor.counts_per_rev", f"sensor.resolution_{J}")
           if f(k) is not None and any(v is not None for v in _possible(f(k)))]
    if len(enc) > 1:
        raise ConfigError(enc[1], f"{enc[0].split('.')[1]} and {enc[1].split('.')[1]} both set "
                          "the encoder quantisation; give one")
    vel, vn = f("sensor.velocity"), f(f"sensor.velocity_noise_std_{J}_per_s")
    if vel.mode == "value" and vel.values[0] == "difference" and any(v for v in _possible(vn)):
        raise ConfigError(vn.key, "velocity noise applies to velocity = \"true\" (a "
                          "tachometer); with velocity = \"difference\" the noise comes from "
                          "the positions: set it to 0 or change sensor.velocity")
    rates = _possible(f("loop.rate_hz"))
    rmin, rmax = min(rates), max(rates)
    if has_k:
        wmax = math.sqrt(max(_possible(f("controller.kp_per_s2"))))
        wkey = "controller.kp_per_s2"
    else:
        wmax, wkey = max(_possible(f("controller.omega_rad_per_s"))), "controller.omega_rad_per_s"
    if wmax > math.pi * rmin:
        raise ConfigError(wkey, f"the closed-loop frequency reaches {wmax:g} rad/s, above π × "
                          f"the lowest control rate ({math.pi * rmin:g} rad/s at {rmin:g} Hz): "
                          "the sampled loop cannot follow it")
    ref_duration = _reference_duration(cfg.case)
    n_samples = int(math.floor(ref_duration * rmax + 1e-9)) + 1
    if n_samples > MAX_SAMPLES:
        raise ConfigError("loop.rate_hz", f"{rmax:g} Hz over the {ref_duration:g} s reference "
                          f"asks for {n_samples:,} control samples per trial; the limit is "
                          f"{MAX_SAMPLES:,}")


_DURATIONS: dict = {}


def _reference_duration(case) -> float:
    if case not in _DURATIONS:
        _, ref = case_model_and_reference(ExperimentConfig(case=case))
        _DURATIONS[case] = float(ref.t_end - ref.t_start)
    return _DURATIONS[case]


# --------------------------------------------------------------------------- TOML

def _line_of(lines, section, key=None) -> int | None:
    """1-based line of ``key`` in ``[section]`` (or of the header), by scanning the text."""
    cur = None
    head = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\-\"]+)\s*\]")
    for i, raw in enumerate(lines, 1):
        line = raw.split("#", 1)[0]
        m = head.match(line)
        if m:
            cur = m.group(1).replace('"', "")
            if key is None and cur == section:
                return i
            continue
        if key is None:
            continue
        k = re.escape(key)
        if cur == section and re.match(rf'^\s*"?{k}"?\s*=', line):
            return i
        if cur is None and re.match(rf'^\s*"?{re.escape(section)}"?\s*\.\s*"?{k}"?\s*=', line):
            return i
    if key is not None:
        return _line_of(lines, section)
    return None


def parse_config(text: str, source: str = "<config>") -> CampaignConfig:
    """Validate the text of a campaign TOML file; :class:`ConfigError` names the key and
    line of the first problem."""
    import tomllib
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"line (\d+)", str(e))
        raise ConfigError(None, f"not valid TOML: {e}", int(m.group(1)) if m else None,
                          source) from None
    lines = text.splitlines()

    def fail(key, message):
        sec, _, name = (key or "").partition(".")
        return ConfigError(key, message, _line_of(lines, sec, name or None) if key else None,
                           source)

    model_body = data.pop("model", None)
    for sec, body in data.items():
        if sec not in SECTIONS:
            near = difflib.get_close_matches(sec, SECTIONS, n=1)
            tables = ", ".join(f"[{s}]" for s in SECTIONS) + ", [model]"
            raise fail(sec, f"unknown table [{sec}]; expected {tables}"
                       + (f"; did you mean [{near[0]}]?" if near else ""))
        if not isinstance(body, dict):
            raise fail(sec, f"expected a table [{sec}], got {_fmt(body)} ({_tname(body)})")
    meta = data.get("campaign")
    if meta is None:
        raise ConfigError("campaign", "the file needs a [campaign] table with name, case and "
                          "trials_per_cell", None, source)
    for k in meta:
        if k not in META_KEYS:
            near = difflib.get_close_matches(k, META_KEYS, n=1)
            raise fail(f"campaign.{k}", "unknown key in [campaign]; expected one of "
                       f"{', '.join(META_KEYS)}" + (f"; did you mean {near[0]}?" if near else ""))
    for k, (_, required, _) in META_KEYS.items():
        if required and k not in meta:
            raise fail("campaign", f"[campaign] needs {k}")
    try:
        for k, v in meta.items():
            _check_meta(k, v)
    except ConfigError as e:
        raise e.located(_line_of(lines, "campaign", e.key.split(".", 1)[1]), source) from None
    case = meta["case"]
    sch = schema(case)
    factors = []
    for sec in SECTIONS[1:]:
        for name, v in data.get(sec, {}).items():
            path = f"{sec}.{name}"
            if path not in sch:
                raise fail(path, _unknown_text(path, sch, case))
            if isinstance(v, dict):
                d = v
            elif isinstance(v, list):
                raise fail(path, f"expected {sch[path].expected()}, got an array; write "
                           f"{name} = {{grid = [...]}} for a grid or {{choice = [...]}} for a "
                           "random choice")
            else:
                d = {"value": v}
            try:
                factors.append(Factor.from_dict(path, d))
            except ConfigError as e:
                raise e.located(_line_of(lines, sec, name), source) from None
    given = frozenset(f.key for f in factors)
    model = ()
    if model_body is not None:
        if not isinstance(model_body, dict):
            raise fail("model", f"expected a table [model], got {_fmt(model_body)}")
        try:
            model = tuple(sorted(_model_table(model_body, source).items()))
            model = _check_model(dict(model), case)
        except ConfigError as e:
            raise e.located(_line_of(lines, "model", None), source) from None
    try:
        return CampaignConfig(name=meta["name"], case=case, model=model,
                              trials_per_cell=meta["trials_per_cell"], factors=tuple(factors),
                              seed=meta.get("seed", 0), chunk_size=meta.get("chunk_size", 20),
                              description=meta.get("description", ""), given=given)
    except ConfigError as e:
        if e.key and "." in e.key:
            sec, name = e.key.split(".", 1)
            line = _line_of(lines, sec, name) if e.key in given or sec == "campaign" else None
            raise e.located(line, source) from None
        raise e.located(None, source) from None


def load_config(path) -> tuple:
    """(CampaignConfig, text) of the TOML file at ``path``; :class:`ConfigError` (a
    ``ValueError``) naming file, line and key when it is refused."""
    from pathlib import Path
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(None, f"campaign file {p} does not exist") from None
    except IsADirectoryError:
        raise ConfigError(None, f"campaign file {p} is a directory") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(None, f"campaign file {p} cannot be read: {e}") from None
    return parse_config(text, str(p)), text
