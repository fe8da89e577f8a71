"""Registry entry of the symmetric 3-RRR (model: its declaration alone,
:mod:`pkmcross.model.robots.three_rrr.declaration`): case ``rrr-crossing``, a round trip
through a type 2 singularity (the three distal links' lines concurrent) and back.

Everything about this robot is derived from the declaration: its model terms (sympy), its
geometric models (numerically, :class:`~pkmcross.model.declared.DeclaredMechanism`) and its
Pinocchio plant (:class:`~pkmcross.plants.pinocchio_declared.PinocchioDeclared`). It has no
compiled kernels yet: its controllers, plants and loop run on the numpy path."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.core.sensors import SensorModel
from pkmcross.model.robots.three_rrr.declaration import DECLARATION, ThreeRRR
from pkmcross.plants.kkt import kkt_plant
from pkmcross.reference.crossing import plan_crossing
from pkmcross.reference.presets import type2_normal
from pkmcross.robots.registry import Robot, register

#: 17-bit encoders on the three revolute actuators, 2e-5 rad noise, velocity by differencing
ENCODERS = SensorModel(counts_per_rev=2**17, noise_std=2e-5, velocity="difference")
#: where the preset crosses: the type 2 pose nearest this one (φ = 0, on the y axis, where
#: the three distal lines meet in the working mode (+1, +1, −1))
GUESS = (0.0, 0.05, 0.0)


@lru_cache(maxsize=8)
def rrr_crossing(mechanism: ThreeRRR | None = None, *, guess=GUESS, span: float = 0.05,
                 speed: float = 0.25, accel: float = 0.2):
    """Preset ``rrr-crossing``: a round trip between the two assembly modes through the
    type 2 surface, crossing it twice. As ``rpr-crossing``: x_s the type 2 pose nearest
    ``guess``; along the surface's normal d (weighted coordinates) from x_s − span·d to
    x_s + span·d and back, at rest at the ends, through x_s at ±``speed``·d with a
    criterion-respecting acceleration designed there (Table 1). Out on [0, 0.7] s crossing at
    0.35 s, back on [0.7, 1.4] s crossing at 1.05 s (Table 2's pace)."""
    mechanism = ThreeRRR() if mechanism is None else mechanism
    wm = mechanism.working_mode_default
    x_s, _ = mechanism.nearest_singular(np.asarray(guess, float), wm)
    d = type2_normal(mechanism, x_s, wm)
    a, b = x_s - span * d, x_s + span * d
    specs = [dict(x_start=a, x_end=b, x_s=x_s, xd_s=speed * d, xdd_s=accel * d, t0=0.0,
                  t_si=0.25, t_s=0.35, t_so=0.45, tf=0.7),
             dict(x_start=b, x_end=a, x_s=x_s, xd_s=-speed * d, xdd_s=-accel * d, t0=0.7,
                  t_si=0.95, t_s=1.05, t_so=1.15, tf=1.4)]
    return plan_crossing(mechanism, specs, design=True, name="rrr-crossing")


def true_params(mechanism: ThreeRRR, scales: dict) -> ThreeRRR:
    """The model with its platform mass (``m3`` scale) and proximal inertias (``zz``)
    scaled; a distal-mass error does not apply (its distal links' masses are modelled)."""
    if scales.get("distal_mass"):
        raise InputError("true_distal_mass applies to the five-bar cases only")
    zz = scales.get("zz", 1.0)
    return mechanism.scaled({"m": scales.get("m3", 1.0), "zz11": zz, "zz21": zz, "zz31": zz})


def _pinocchio(params, dt, backend):
    from pkmcross.plants.pinocchio_declared import PinocchioDeclared
    return PinocchioDeclared(DECLARATION, dict(params.values), dt=dt)


ROBOT = register(Robot(
    name="3rrr", title="symmetric 3-RRR", label="3-RRR", mechanism_class=ThreeRRR,
    build=ThreeRRR, build_name="ThreeRRR()",
    case="rrr-crossing", preset=lambda m, snap=False: rrr_crossing(m), case_alias="3rrr",
    cli_name="3rrr",
    # no LQR: it linearises the compiled KKT plant, which a declared robot has not yet
    controllers=("singular", "classic", "pd"), plants=("kkt", "pinocchio"),
    trial_parameters=("zz11", "zz21", "zz31", "m", "Izz", "fs1", "fs2", "fs3"),
    eps=0.1, trial_sensor=ENCODERS,
    # its DGM is solved numerically (≈ 25 ms): the observer continues the branches in between
    observer=dict(window_s=0.15, dgm_every=10),
    plant_builders={"kkt": lambda p, dt, backend: kkt_plant(p, dt=dt, backend="numpy"),
                    "pinocchio": _pinocchio},
    true_params=true_params, slice_phi=0.0,
    pose_point="the platform centre", pose_mark="C", platform_joints="P",
    scales_meaning="platform mass × {m3:g}, proximal inertias zz11, zz21, zz31 × {zz:g} "
                   "(distal links' masses modelled in both)"))
