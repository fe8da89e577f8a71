"""A configured controller as the data of a controller file.

Read by attribute (duck typing: this layer sits under ``control``, which it must not
import): the law (``ctrl.name``: ``singular``, ``classic``, ``pd``), gains ``Kp``/``Kd``,
thresholds, LPJTS form, row scale, overconstraint ``v``, torque limit, estimator
(``desired`` or ``dgm`` and its ε) and the controller's own mechanism as a robot
declaration plus its parameter vector (:func:`model_of`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.model.declaration import Robot

__all__ = ["ControllerData", "model_of", "controller_data", "angle_mask", "LAWS", "ESTIMATORS"]

#: law codes of the file
LAWS = {"singular": 0, "classic": 1, "pd": 2, "lqr": 3, "crossing": 4}
#: estimator codes of the file
ESTIMATORS = {"desired": 0, "dgm": 1}


@dataclass
class ControllerData:
    """Everything of a controller but its reference, in the file's units (SI)."""

    robot: Robot
    p: np.ndarray                  # parameter values, in robot.parameter_names order
    law: str
    estimator: str
    Kp: np.ndarray
    Kd: np.ndarray
    W: np.ndarray
    eps: float = 0.1
    eps_s: float = 0.1
    eps_p: float = 0.1
    eps_sp: float = 0.1
    eps_dgm: float = 0.1
    rcond: float = 1e-12
    lpjts_form: str = "eq20"
    row_scale: str = "paper"
    torque_limit: np.ndarray | None = None
    v: np.ndarray | None = None
    coulomb_velocity: float = 0.0
    #: the LQR's online tables (N, n + 2n² + 2nm + m): ū, K, U, z* per control sample, and
    #: the grid they are on (rate_hz, t0)
    lqr_rows: np.ndarray | None = None
    lqr_grid: tuple | None = None
    #: bit i set: the platform coordinate x_i is an angle (unit rad), its DGM estimate
    #: followed modulo 2π
    angles: int = 0
    #: the crossing law's block (docs/deploy.md): n_cross, loop_time, margin_after (< 0: the
    #: default), blend_s, estimate, offsets (n), then per crossing t_s, q_s, normal, margin,
    #: the boundary's curvature Q (n, n) and its press time T
    crossing: np.ndarray | None = None


def angle_mask(robot: Robot) -> int:
    """The bits of the platform coordinates of ``robot`` that are angles (unit ``rad``)."""
    return sum(1 << i for i, c in enumerate(robot.x) if c.unit == "rad")


def model_of(mechanism, parameters: dict | None = None):
    """``(Robot, p)``: the declaration of ``mechanism`` and its parameter vector (in the
    declaration's order), with ``parameters`` (name → SI value) overriding."""
    robot = getattr(mechanism, "robot", None)
    if isinstance(robot, Robot):                       # a DeclaredMechanism
        values = dict(mechanism.values)
    else:                                              # a hand-written robot: its twin
        robot = getattr(type(mechanism), "declaration", None)
        if not isinstance(robot, Robot):
            raise InputError(f"no declaration for a {type(mechanism).__name__}; the C library "
                             f"needs a robot of the registry (pkmcross.robots)")
        values = mechanism.declared_values()
    if parameters:
        unknown = sorted(set(parameters) - set(robot.parameter_names))
        if unknown:
            raise InputError(f"unknown parameter(s) {unknown} for robot {robot.name!r}; "
                             f"expected some of {list(robot.parameter_names)}")
        values.update({k: float(v) for k, v in parameters.items()})
    vals = robot.values(values)
    return robot, np.array([float(vals[n]) for n in robot.parameter_names])


def crossing_block(ctrl) -> np.ndarray:
    """The crossing law's block of a CrossingCTC (its layout: :class:`ControllerData`)."""
    cr = ctrl._crossings
    if len(cr) > 16:
        raise InputError(f"the C library's crossing law takes at most 16 crossings; the "
                         f"reference has {len(cr)}")
    ma = -1.0 if ctrl.margin_after is None else float(ctrl.margin_after)
    parts = [[float(len(cr)), float(ctrl.loop_time), ma, float(ctrl.blend_s),
              float(ctrl.estimate_offsets)], np.asarray(ctrl.offsets, float)]
    for t_s, q_s, nrm, first, Q, T in cr:
        parts += [[t_s], q_s, nrm, [first], Q, [T]]
    return np.concatenate([np.asarray(p, float).ravel() for p in parts])


def controller_data(ctrl, parameters: dict | None = None) -> ControllerData:
    """The file data of a configured controller (SingularityCTC, ClassicalCTC, PDFriction)."""
    law = {"singular": "singular", "classical": "classic", "pd": "pd",
           "crossing": "crossing"}.get(
        getattr(ctrl, "compiled_kind", None))
    if law is None and hasattr(ctrl, "row_layout") and hasattr(ctrl, "table_rows"):
        law = "lqr"                                    # SingularityLQR: its online step
    if law not in LAWS:
        raise InputError(f"the C library has the laws {sorted(LAWS)}; got a controller "
                         f"{type(ctrl).__name__} (kind {getattr(ctrl, 'compiled_kind', None)!r})")
    est = getattr(getattr(ctrl, "estimator", None), "name", None)
    if est not in ESTIMATORS:
        raise InputError(f"the C library has the estimators {sorted(ESTIMATORS)}; got "
                         f"{type(ctrl.estimator).__name__}")
    robot, p = model_of(ctrl.model, parameters)
    n = ctrl.model.n_dof
    gain = (lambda nm: np.eye(n)) if law == "lqr" else (lambda nm: np.asarray(getattr(ctrl, nm), float))
    d = ControllerData(robot=robot, p=p, law=law, estimator=est, Kp=gain("Kp"), Kd=gain("Kd"),
                       W=np.asarray(ctrl.model.x_weights, float),
                       eps_dgm=float(getattr(ctrl.estimator, "eps", 0.1)),
                       torque_limit=None if ctrl.torque_limit is None else
                       np.asarray(ctrl.torque_limit, float), angles=angle_mask(robot))
    if law == "crossing":
        d.crossing = crossing_block(ctrl)
    if law in ("singular", "crossing"):
        d.eps, d.eps_s, d.eps_p, d.eps_sp = ctrl.eps, ctrl.eps_s, ctrl.eps_p, ctrl.eps_sp
        d.lpjts_form, d.row_scale = ctrl.lpjts_form, ctrl.row_scale
        d.v = None if ctrl.v is None else np.asarray(ctrl.v, float).reshape(n)
    elif law == "classic":
        d.rcond = float(ctrl.rcond)
    elif law == "lqr":
        d.lqr_rows = np.ascontiguousarray(ctrl.table_rows(), float)
        d.lqr_grid = (float(ctrl.rate_hz), float(ctrl.t0))
    return d
