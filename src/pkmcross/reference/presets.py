"""Named references: the paper's Table 2 round trip and the LPJTS demo.

``PRESETS`` maps a preset name to a function ``mechanism -> Reference`` (the mechanism
defaulting to the one the preset was designed on).

Each preset is planned once per process for the same inputs: the planned reference is kept
(the 16 most recent, :func:`functools.lru_cache`) under an immutable description of the
mechanism's parameters and the preset's arguments (:func:`describe`), and the same object is
returned to every caller. A reference is not changed after planning (the planner's variants
are new objects made with ``dataclasses.replace``), so sharing it is safe; do not write into
its arrays or its ``config``. Planning costs 0.2 s (``paper-table2``) to 1.5 s of CPU
(``lpjts-demo``). :func:`clear_cache` empties the cache, :func:`cache_info` reports it.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.reference.contact import plan_contact
from pkmcross.reference.crossing import plan_crossing

__all__ = ["TABLE2", "paper_table2", "lpjts_demo", "rpr_crossing", "PRESETS", "describe",
           "clear_cache", "cache_info"]


class _Undescribable(TypeError):
    """A value :func:`describe` cannot turn into an immutable description."""


def describe(value):
    """An immutable, hashable description of ``value`` that two values share only if they
    plan the same reference: a (frozen) dataclass by its type and every field, numbers and
    arrays by dtype, shape and bytes (so 0.09 and 0.09 + 1e-17 differ, 1 and 1.0 differ:
    a description errs towards a new planning, never towards a stale one), sequences by
    their type and items, dicts by their sorted items. Raises ``TypeError`` for anything
    else (a callable, an object of unknown state): such a call is planned, not cached."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return (type(value), tuple((f.name, describe(getattr(value, f.name)))
                                   for f in dataclasses.fields(value)))
    if value is None or isinstance(value, (bool, str)):
        return (type(value), value)
    if isinstance(value, (int, float, complex, np.number, np.bool_, np.ndarray, tuple, list)):
        try:
            a = np.asarray(value)
        except ValueError:          # ragged
            a = None
        if a is not None and a.dtype.kind in "biufc":
            return (type(value), a.dtype.str, a.shape, a.tobytes())
        if isinstance(value, (tuple, list)):
            return (type(value), tuple(describe(v) for v in value))
    if isinstance(value, dict):
        return (dict, tuple(sorted(((k, describe(v)) for k, v in value.items()),
                                   key=lambda kv: repr(kv[0]))))
    raise _Undescribable(f"cannot describe a {type(value).__name__} for the preset cache")


class _Call:
    """A preset call: compares and hashes by its description, carries the arguments."""

    __slots__ = ("key", "plan", "args", "kwargs")

    def __init__(self, plan, args, kwargs):
        self.plan, self.args, self.kwargs = plan, args, kwargs
        self.key = (plan.__qualname__, describe(args), describe(kwargs))

    def __hash__(self):
        return hash(self.key)

    def __eq__(self, other):
        return isinstance(other, _Call) and self.key == other.key


@functools.lru_cache(maxsize=16)
def _planned(call: _Call):
    return call.plan(*call.args, **call.kwargs)


def _cached(plan, *args, **kwargs):
    """``plan(*args, **kwargs)``, planned once per process for the same description."""
    try:
        call = _Call(plan, args, kwargs)
    except _Undescribable:
        return plan(*args, **kwargs)
    return _planned(call)


def clear_cache() -> None:
    """Forget every planned preset (the next call plans again)."""
    _planned.cache_clear()


def cache_info():
    """The preset cache's hits, misses, size (:func:`functools.lru_cache`'s info)."""
    return _planned.cache_info()

#: Table 2 of the paper as read in DESIGN.md: one clock; ẏ_s = +0.374 m/s on the way back
#: (the printed −0.374 makes the return path loop through itself).
TABLE2 = (
    dict(t0=0.0, tf=0.7, t_s=0.35, t_si=0.25, t_so=0.45, xd_s=(0.0, -0.374), xdd_s=(2.0, 0.469)),
    dict(t0=0.7, tf=1.4, t_s=1.15, t_si=1.05, t_so=1.25, xd_s=(0.0, 0.374), xdd_s=(1.0, 0.234)),
)


@renamed_kwargs(mech="mechanism")
def paper_table2(mechanism: FiveBar | None = None, *, snap=False, A=(0.0, 0.15), B=(0.0, 0.02),
                 S=(-0.048, 0.067), **kwargs):
    """Preset ``paper-table2``: the A→B→A round trip of Table 2 through S, one clock.

    A→B on [0, 0.7] s crossing near t = 0.35 s; B→A on [0.7, 1.4] s crossing near
    t = 1.15 s, with ẏ_s = +0.374 m/s on the way back (the printed −0.374 makes the
    return path loop through itself; see DESIGN.md). With ``snap``, S is moved to the
    nearest point of the type 2 locus and both accelerations are redesigned with their
    printed norms so that the criterion holds exactly there.
    """
    mechanism = FiveBar.ls2n() if mechanism is None else mechanism
    return _cached(_plan_paper_table2, mechanism, snap=snap, A=A, B=B, S=S, **kwargs)


def _plan_paper_table2(mechanism, *, snap, A, B, S, **kwargs):
    specs = []
    for k, row in enumerate(TABLE2):
        spec = dict(row)
        spec.update(x_start=A if k == 0 else B, x_end=B if k == 0 else A, x_s=S)
        specs.append(spec)
    return plan_crossing(mechanism, specs, snap=snap, design=snap,
                         name="paper-table2" + ("-snapped" if snap else ""), **kwargs)


@renamed_kwargs(mech="mechanism")
def lpjts_demo(mechanism: FiveBarDyad | None = None, T: float = 0.6, depth: float = 0.015,
               half_angle: float = 0.25, model_error: float = 0.0, omega: float = 30.0):
    """Preset ``lpjts-demo``: a round trip under C that touches the stretched circle at
    (0, 0.13) m twice — left to right on [0, T], back on [T, 2T] — flipping the dyad elbow
    at each contact (t = T/2 and 3T/2).

    ``model_error`` > 0 presses the contacts: the actuated joints are driven along a path
    past the stretched circle by the bound on the radial tracking error at the contacts
    (:func:`~pkmcross.reference.contact.press_margin`) for plant parameters within
    ±``model_error`` of the model and a critically damped loop of natural frequency
    ``omega`` rad/s (the case's controllers: 30). The case ``lpjts-demo`` (its robot's
    registry entry: campaigns, ``pkmcross reproduce --case lpjts``) runs
    ``model_error=0.1``: 0.86 mm, under the 1.51 mm the elbow survives
    (:func:`~pkmcross.reference.contact.press_limit`; ±20 % asks for 1.94 mm and is
    refused). The default, 0, is the path that only touches the circle, its platform, dyad
    and actuated joints one physical motion (the preset before issue 25)."""
    mechanism = FiveBarDyad.lpjts_demo() if mechanism is None else mechanism
    return _cached(_plan_lpjts_demo, mechanism, T, depth, half_angle, model_error, omega)


def _plan_lpjts_demo(mechanism, T, depth, half_angle, model_error=0.0, omega=30.0):
    a, b = -np.pi / 2 - half_angle, -np.pi / 2 + half_angle
    return plan_contact(mechanism, [dict(t0=0.0, tf=T, phi0=a, phi1=b, depth=depth),
                                    dict(t0=T, tf=2 * T, phi0=b, phi1=a, depth=depth)],
                        press_for_error=model_error, loop_omega=omega, name="lpjts-demo")


@renamed_kwargs(mech="mechanism")
def type2_normal(mechanism, x_s, working_mode, h: float = 1e-6) -> np.ndarray:
    """Unit normal of the type 2 locus at x_s in the weighted coordinates W x, returned in
    plain coordinates (so that W·d is a unit vector): the direction of steepest change of
    the type 2 indicator."""
    W = np.asarray(mechanism.x_weights, float)
    g = np.array([(mechanism.singularity_indicator(x_s + h * e, working_mode)
                   - mechanism.singularity_indicator(x_s - h * e, working_mode)) / (2 * h)
                  for e in np.eye(mechanism.n_dof)])
    gw = g / W
    return gw / np.linalg.norm(gw) / W


@renamed_kwargs(mech="mechanism")
def rpr_crossing(mechanism: ThreeRPR | None = None, *, guess=(0.0811, 0.1223, 0.3),
                 span: float = 0.06, speed: float = 0.3, accel: float = 0.2):
    """Preset ``rpr-crossing``: a round trip of the IPC 3-RPR between two assembly modes
    through a type 2 singularity, crossing it twice.

    The crossing pose x_s is the point of the type 2 surface nearest ``guess`` (the three
    leg lines concurrent there); the motion runs along the surface's normal d (in the
    weighted coordinates of ``x_weights``: mostly a rotation of the platform, 0.06 of it is
    ±0.57 rad with ±6 mm of translation) from x_s − span·d to x_s + span·d and back, at
    rest at the ends, through x_s at speed ±``speed``·d with a criterion-respecting
    acceleration of weighted norm ``accel`` designed there (Table 1: exact at x_s). Times
    on one clock: out on [0, 0.8] s crossing at 0.4 s, back on [0.8, 1.6] s crossing at
    1.2 s. Every pose stays within the strokes and 1/κ(A) ≤ 0.17 along the path (the IPC
    geometry is poorly conditioned here), which is why the 3-RPR case uses
    ε = ε_s = 0.05 (ε = 0.1 would keep the extended model on for the whole motion).
    """
    mechanism = ThreeRPR.ipc() if mechanism is None else mechanism
    return _cached(_plan_rpr_crossing, mechanism, guess=guess, span=span, speed=speed, accel=accel)


def _plan_rpr_crossing(mechanism, *, guess, span, speed, accel):
    wm = mechanism.working_mode_default
    x_s, _ = mechanism.nearest_singular(np.asarray(guess, float), wm)
    d = type2_normal(mechanism, x_s, wm)
    a, b = x_s - span * d, x_s + span * d
    hint = d
    specs = [dict(x_start=a, x_end=b, x_s=x_s, xd_s=speed * d, xdd_s=accel * hint, t0=0.0,
                  t_si=0.3, t_s=0.4, t_so=0.5, tf=0.8),
             dict(x_start=b, x_end=a, x_s=x_s, xd_s=-speed * d, xdd_s=-accel * hint, t0=0.8,
                  t_si=1.1, t_s=1.2, t_so=1.3, tf=1.6)]
    return plan_crossing(mechanism, specs, design=True, name="rpr-crossing")


#: preset name → builder(mechanism=None) -> Reference
PRESETS = {"paper-table2": paper_table2, "lpjts-demo": lpjts_demo, "rpr-crossing": rpr_crossing}
