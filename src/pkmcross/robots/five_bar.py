"""Registry entry of the LS2N five-bar (model: :mod:`pkmcross.model.robots.five_bar`), the
paper's robot: case ``paper-table2`` (Table 2's path A→B→A through S twice)."""

from __future__ import annotations

from pkmcross.core.deprecation import renamed_kwargs
from pkmcross.core.sensors import SensorModel
from pkmcross.model.robots.five_bar.model import FiveBar
from pkmcross.plants.kkt import kkt_plant
from pkmcross.reference.presets import paper_table2
from pkmcross.robots.registry import Robot, register

#: 17-bit encoders, 2e-5 rad noise, velocity by differencing (the trials of sec. 4)
ENCODERS = SensorModel(counts_per_rev=2**17, noise_std=2e-5, velocity="difference")
#: the parameters identified in sec. 4.1, which repeated trials perturb
IDENTIFIED = ("zz11", "zz21", "m3", "fs11", "fs21", "foff11")


@renamed_kwargs(model="mechanism")
def true_params(mechanism: FiveBar, scales: dict) -> FiveBar:
    """The model with its platform mass and proximal inertias scaled, plus optional distal
    links of ``distal_mass`` kg each (uniform bars: centre at mid-length, inertia m l²/12)."""
    m = scales.get("distal_mass", 0.0)
    return mechanism.replace(m3=mechanism.m3 * scales.get("m3", 1.0),
                             zz11=mechanism.zz11 * scales.get("zz", 1.0),
                             zz21=mechanism.zz21 * scales.get("zz", 1.0), m12=m, m22=m,
                             c12=mechanism.l12 / 2, c22=mechanism.l22 / 2,
                             I12=m * mechanism.l12**2 / 12, I22=m * mechanism.l22**2 / 12)


def _pinocchio(params, dt, backend):
    from pkmcross.plants.pinocchio_five_bar import PinocchioFiveBar
    return PinocchioFiveBar(params, dt=dt)


ROBOT = register(Robot(
    name="five-bar", title="LS2N five-bar", label="Five-bar", mechanism_class=FiveBar,
    build=FiveBar.ls2n, build_name="FiveBar.ls2n()",
    case="paper-table2", preset=lambda m, snap=False: paper_table2(m, snap=snap),
    case_alias="type2", cli_name="five-bar",
    controllers=("singular", "classic", "pd", "lqr", "crossing"), plants=("kkt", "pinocchio"),
    trial_parameters=IDENTIFIED, eps=0.1, trial_sensor=ENCODERS,
    # the two assembly modes differ strongly: a 0.15 s window is plenty. Its two DGM
    # branches exist wherever qa can be assembled and meet only on the type 2 locus, where
    # the continuation asks for a full solve itself: the periodic one (0.1 s) is a safety net
    observer=dict(window_s=0.15, dgm_every=100),
    plant_builders={"kkt": lambda p, dt, backend: kkt_plant(p, dt=dt, backend=backend),
                    "pinocchio": _pinocchio},
    true_params=true_params, distal_mass=True, snap=True, lost_friction=0.04,
    zoom_half=0.012, map_zoom_half=0.013, map_points=True,
    reproduce_options=("--eps-p", "--study", "--true-distal-mass", "--snap")))
