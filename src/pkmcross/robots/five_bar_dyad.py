"""Registry entry of the five-bar with a passive dyad (model:
:mod:`pkmcross.model.robots.five_bar_dyad`): case ``lpjts-demo``, two LPJTS contacts."""

from __future__ import annotations

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.model.robots.five_bar_dyad.model import FiveBarDyad
from pkmcross.plants.kkt import kkt_plant
from pkmcross.reference.presets import lpjts_demo
from pkmcross.robots.registry import Robot, register
from pkmcross.robots.five_bar import ENCODERS, IDENTIFIED
from pkmcross.robots.five_bar import true_params as _five_bar_true_params


@renamed_kwargs(model="mechanism")
def true_params(mechanism: FiveBarDyad, scales: dict) -> FiveBarDyad:
    """The dyad with its five-bar's parameters scaled (the five-bar's distal links stay
    massless: the dyad carries the passive dynamics)."""
    return mechanism.replace(five_bar=_five_bar_true_params(mechanism.five_bar, scales))


def _pinocchio(params, dt, backend):
    from pkmcross.plants.pinocchio_five_bar_dyad import PinocchioFiveBarDyad
    return PinocchioFiveBarDyad(params, dt=dt)


ROBOT = register(Robot(
    name="five-bar-dyad", title="five-bar with a passive dyad", label="Five-bar with a passive dyad",
    mechanism_class=FiveBarDyad, build=FiveBarDyad.lpjts_demo,
    build_name="FiveBarDyad.lpjts_demo()",
    # the case's reference presses its contacts by the tracking-error bound for ±10 %
    # parameter error (issue 25; lpjts_demo(m) alone only touches the circle)
    case="lpjts-demo", preset=lambda m, snap=False: lpjts_demo(m, model_error=0.1),
    case_alias="lpjts",
    cli_name=None,
    controllers=("singular", "singular-eq24", "classic", "pd"), plants=("kkt", "pinocchio"),
    trial_parameters=IDENTIFIED, eps=0.1, trial_sensor=ENCODERS,
    # the dyad's elbow modes barely differ (the LLR grows by about 10 per 0.1 s), and their
    # evidence peaks inside the σ_p zone (1/κ(J_d) < 0.2): decide from 1/κ(J_d) = ε_p = 0.1
    # (dgm_every: as the five-bar's; its elbow branches meet on the LPJTS locus, where the
    # continuation asks for a full solve)
    observer=dict(window_s=0.25, dgm_every=100, regular_inv_kappa=0.1),
    plant_builders={"kkt": lambda p, dt, backend: kkt_plant(p, dt=dt, backend=backend),
                    "pinocchio": _pinocchio},
    true_params=true_params, zoom_half=0.030, map_zoom_half=0.032,
    kind="lpjts", reproduce_options=("--eps-p", "--study", "--true-distal-mass", "--snap")))
