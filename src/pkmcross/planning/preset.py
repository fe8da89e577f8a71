"""A preset made by the automatic planner, planned once per machine and code.

A robot declared without a hand-designed reference (the 3-RRR's ``rrr-crossing``) names its
preset by what a user would give ``pkmcross plan``: two poses, a round trip, a duration, a
seed. :func:`planned_preset` runs :func:`~pkmcross.planning.planner.plan_crossing_auto` on
them (without the closed-loop check, which needs the simulation layer above this one: the
preset's closed-loop crossing is checked by the conformance suite and ``pkmcross reproduce``)
and keeps what it chose — every segment's times and boundary conditions, the tolerances and
the planner's summary — in the generated-code cache
(:func:`pkmcross.model.derive.cached_module`, the only I/O here), keyed by a hash of the
mechanism's parameters, the planner's inputs, the source of every layer the plan depends on
(core, model, reference, control, deploy, planning) and the numerical libraries' versions.
The reference is rebuilt from that record by :func:`~pkmcross.reference.plan_crossing` —
the planner's own last step, with every check — so a cached preset is the fresh planning,
bitwise (tested). Planning the 3-RRR's round trip costs 16–33 s of CPU here; each later
process reads it in milliseconds.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from importlib.metadata import version
from pathlib import Path

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.model.derive import cached_module
from pkmcross.planning.planner import plan_crossing_auto
from pkmcross.reference.crossing import plan_crossing
from pkmcross.reference.presets import describe

__all__ = ["planned_preset", "preset_key", "DEPENDS_ON"]

_ROOT = Path(__file__).resolve().parents[1]          # the package
#: the layers whose source a plan depends on (a change in any of them plans anew)
DEPENDS_ON = ("core", "model", "reference", "control", "deploy", "planning")
_SUFFIXES = (".py", ".c", ".h")
_LIBRARIES = ("numpy", "scipy", "numba")


@functools.lru_cache(maxsize=1)
def _sources_digest() -> str:
    h = hashlib.sha256()
    for layer in DEPENDS_ON:
        for f in sorted((_ROOT / layer).rglob("*")):
            if f.suffix in _SUFFIXES and "__pycache__" not in f.parts and f.is_file():
                h.update(str(f.relative_to(_ROOT)).encode())
                h.update(f.read_bytes())
    for lib in _LIBRARIES:
        h.update(version(lib).encode())
    return h.hexdigest()


def _mechanism_text(mechanism) -> str:
    """What identifies the mechanism's plans: a declared robot by its declaration's
    fingerprint (data and declaring source) and its parameter values, any other by
    :func:`~pkmcross.reference.presets.describe`."""
    robot = getattr(mechanism, "robot", None)
    if robot is not None and hasattr(robot, "fingerprint"):
        return "\n".join([type(mechanism).__qualname__, robot.fingerprint(),
                          repr(tuple(mechanism.values)),
                          repr(tuple(mechanism.working_mode_default))])
    return repr(describe(mechanism))


def preset_key(mechanism, name: str, request: dict) -> str:
    """The cache key of a planned preset: 16 hex digits of a hash of the mechanism (a
    declared robot's declaration and parameter values), the preset's name and
    planner inputs, and the source and libraries the plan depends on."""
    h = hashlib.sha256()
    h.update(_mechanism_text(mechanism).encode())
    h.update(name.encode())
    h.update(repr(describe(request)).encode())
    h.update(_sources_digest().encode())
    return h.hexdigest()[:16]


def _record_source(mechanism, name, request) -> str:
    """Plan, and return the cached module's source: the chosen segments, tolerances, working
    mode and the planner's summary (floats by ``repr``: exact)."""
    req = dict(request)
    start, end = req.pop("start"), req.pop("end")
    plan = plan_crossing_auto(mechanism, start, end, **req)
    ref = plan.reference
    if not ref.crossings or len(ref.crossings) != len(ref.segments):
        raise InputError(f"preset {name!r}: the planner's reference has a leg that does not "
                         "cross; a planned preset crosses on every leg")
    segs = [{k: np.asarray(getattr(s, k), float).tolist() for k in
             ("x_start", "x_end", "x_s", "xd_s", "xdd_s", "t0", "t_si", "t_s", "t_so", "tf")}
            for s in ref.segments]
    tols = {k: ref.config[k] for k in ("criterion_tol", "type1_tol", "tangent_tol")}
    return (f'"""Preset {name!r} planned by pkmcross.planning.planner.plan_crossing_auto '
            f'(generated: do not edit)."""\n'
            f"SEGMENTS = {segs!r}\n"
            f"WORKING_MODE = {tuple(int(v) for v in ref.working_mode)!r}\n"
            f"TOLERANCES = {tols!r}\n"
            f"PLANNER = {json.dumps(ref.config.get('planner', {}), sort_keys=True)!r}\n")


@functools.lru_cache(maxsize=16)
def _cached(mechanism, name, key, request_items):
    request = dict(request_items)
    module, _, _ = cached_module(f"preset_{name.replace('-', '_')}", key,
                                 lambda: _record_source(mechanism, name, request))
    specs = [{k: (np.asarray(v, float) if isinstance(v, list) else float(v))
              for k, v in seg.items()} for seg in module.SEGMENTS]
    ref = plan_crossing(mechanism, specs, module.WORKING_MODE, name=name, **module.TOLERANCES)
    return dataclasses.replace(ref, config=dict(ref.config, planner=json.loads(module.PLANNER)))


def planned_preset(mechanism, name: str, start, end, **request):
    """The reference ``name``: :func:`~pkmcross.planning.planner.plan_crossing_auto` from
    ``start`` to ``end`` with ``request`` (``round_trip``, ``duration``, ``seed``, ``eps``, …),
    planned on the first call for these inputs on this machine and code, read from the cache
    afterwards (module docstring). The same object for the same inputs within a process; do
    not write into it. Raises the planner's ``TrajectoryError`` when no plan can be made."""
    request = dict(request, start=tuple(float(v) for v in start),
                   end=tuple(float(v) for v in end))
    key = preset_key(mechanism, name, request)
    return _cached(mechanism, name, key, tuple(sorted(request.items())))
