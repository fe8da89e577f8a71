"""Registry entry of the IPC 3-RPR (model: :mod:`pkmcross.model.robots.three_rpr`): case
``rpr-crossing``, a round trip between two assembly modes through a type 2 singularity."""

from __future__ import annotations

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.errors import InputError
from pkmcross.core.sensors import SensorModel
from pkmcross.model.robots.three_rpr.model import ThreeRPR
from pkmcross.plants.kkt import kkt_plant
from pkmcross.reference.presets import rpr_crossing
from pkmcross.robots.registry import Robot, register

#: a 1 µm linear scale with 1 µm noise on each prismatic actuator (a rotary 17-bit encoder
#: read as metres would be a 48 µm step)
LINEAR_SCALES = SensorModel(resolution=1e-6, noise_std=1e-6, velocity="difference")


@renamed_kwargs(model="mechanism")
def true_params(mechanism: ThreeRPR, scales: dict) -> ThreeRPR:
    """The model with its platform mass and inertia scaled (``m3`` and ``zz``)."""
    if scales.get("distal_mass"):
        raise InputError("true_distal_mass applies to the five-bar cases only")
    return mechanism.scaled({"m": scales.get("m3", 1.0), "Izz": scales.get("zz", 1.0)})


def _pinocchio(params, dt, backend):
    from pkmcross.plants.pinocchio_three_rpr import PinocchioThreeRPR
    return PinocchioThreeRPR(params, dt=dt)


ROBOT = register(Robot(
    name="3rpr", title="IPC 3-RPR", label="3-RPR", mechanism_class=ThreeRPR,
    build=ThreeRPR.ipc, build_name="ThreeRPR.ipc()",
    case="rpr-crossing", preset=lambda m, snap=False: rpr_crossing(m), case_alias="3rpr",
    cli_name="3rpr",
    controllers=("singular", "classic", "pd", "lqr", "crossing"), plants=("kkt", "pinocchio"),
    trial_parameters=("m", "Izz", "fs1", "fs2", "fs3", "fv1", "fv2", "fv3"),
    # 1/κ(A) ≤ 0.25 along the whole path (see rpr_crossing), so ε = 0.05
    eps=0.05, trial_sensor=LINEAR_SCALES,
    # the DGM is a polynomial solve (≈ 2 ms): continue the branches in between; 1/κ(A) ≤ 0.17
    # along the path: regular from 2ε = 0.1
    observer=dict(window_s=0.15, dgm_every=10, regular_inv_kappa=0.1),
    plant_builders={"kkt": lambda p, dt, backend: kkt_plant(p, dt=dt, backend=backend),
                    "pinocchio": _pinocchio},
    true_params=true_params,
    slice_phi=0.3,           # the rpr-crossing preset crosses at φ ≈ 0.3
    pose_point="B1", platform_joints="B"))
