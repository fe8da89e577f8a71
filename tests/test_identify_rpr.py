"""Identification beyond the five-bar (issue 24): the 3-RPR's identification model against its
Pinocchio plant (an independent formulation: a kinematic tree closed by constraints,
Pinocchio's own dynamics), and the chain excite → simulate → identify through the CLI
against the plant's truth it was not given."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pkmcross import robots
from pkmcross.cli import main
from pkmcross.identification import Regressor, with_values
from pkmcross.identification.estimate import MIN_SPEED
from pkmcross.identification.regressor import random_pose
from pkmcross.identification.simulate import perturbed_parameters
from pkmcross.plants.pinocchio_three_rpr import PinocchioThreeRPR

#: τ of the identification model against the Pinocchio plant with an exact sign(ρ̇)
#: Coulomb law: rounding and the proximal solve (measured ≤ 2e-13 N)
TOL_EXACT = 1e-9
#: at the slowest rate identify keeps (MIN_SPEED), the plant's tanh(ρ̇/v_c) Coulomb law
#: may differ from the model's sign(ρ̇) by this fraction of fs: with v_c = 0.01 m/s and
#: 0.05 m/s it is 1 − tanh(5) = 9e-5 (the 0.005 m/s used before gave 1 − tanh(0.5) = 0.54,
#: which biased the friction by up to +320 % and Izz by +37 %)
TOL_FRICTION_AT_MIN_SPEED = 1e-3


@pytest.fixture(scope="module")
def rpr_plant_states():
    """The IPC 3-RPR with ±30 % dynamic parameters (seed 2), its identification model for
    m, Izz, fs, fv at those values, and 12 regular random poses."""
    entry = robots.get("3rpr")
    m = entry.build()
    rng = np.random.default_rng(2)
    truth = perturbed_parameters(m, 0.3, rng)
    tm = with_values(m, truth)
    reg = Regressor(tm, ["m", "Izz", "fs1", "fs2", "fs3", "fv1", "fv2", "fv3"])
    chi = np.array([truth[k] for k in reg.names])
    poses = []
    while len(poses) < 12:
        pose = random_pose(tm, rng)
        if pose is None:
            continue
        x, qa = pose
        st = reg.complete(qa, np.zeros(3), np.zeros(3), tm.assembly_mode(x, qa), previous=x)
        if min(st[4], st[5]) >= 0.1 and np.linalg.norm(st[0].x - x) < 1e-9:
            poses.append((x, qa))
    return tm, truth, reg, chi, poses, rng


@pytest.mark.parametrize("v_c", [0.0, 0.01], ids=["sign", "tanh"])
def test_the_3rpr_model_reproduces_its_pinocchio_plant_where_identify_keeps_rows(
        rpr_plant_states, v_c):
    """At regular poses, joint rates of magnitude exactly MIN_SPEED (the slowest a row is
    kept) with random signs and random forces τ: the plant's accelerations fed to
    τ = W χ_true + τ₀ give back τ — to rounding with an exact Coulomb sign, and within
    TOL_FRICTION_AT_MIN_SPEED × fs with the plant's default tanh(ρ̇ / 0.01 m/s)."""
    tm, truth, reg, chi, poses, rng = rpr_plant_states
    plant = PinocchioThreeRPR(tm, coulomb_velocity=v_c)
    fs = np.array([truth[f"fs{i}"] for i in (1, 2, 3)])
    worst = 0.0
    for x, qa in poses:
        qa_dot = MIN_SPEED["m"] * rng.choice([-1.0, 1.0], 3)
        z = plant.initial_state(x, qa, qa_dot=qa_dot)
        tau = rng.normal(size=3) * 5.0
        qa_ddot, _, x_ddot = plant.accelerations(z, tau)
        s, kin, xdd, qdd, *_ = reg.complete(qa, qa_dot, qa_ddot, tm.assembly_mode(x, qa),
                                            previous=x)
        assert np.abs(xdd - x_ddot).max() < 1e-9              # same kinematics
        worst = max(worst, float(np.max(np.abs(reg.torque(chi, s, kin, qa_ddot, xdd, qdd)
                                               - tau) / fs)))
    assert worst <= (TOL_EXACT if v_c == 0 else TOL_FRICTION_AT_MIN_SPEED), worst
