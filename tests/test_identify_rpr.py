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


#: a 4 s excitation of the IPC 3-RPR designed once by ``design_excitation(m, 4.0,
#: min_inv_kappa=0.1, seed=4, candidates=20, polish=0, samples=40, period=3.0)`` (cost 15.3,
#: min 1/κ 0.186; 3 s of CPU, so stored here). At its first pose the DGM has three branches
#: in assembly mode +1, the robot is on the second one identify finds
SHORT_EXCITATION = dict(
    q0=[0.185276, 0.155121, 0.134119],
    a=[[-0.01348, 0.008767, -0.004999, -0.000646, 0.006078],
       [0.010163, -0.003931, 0.009133, 0.001719, -0.003002],
       [0.002119, 0.003321, 0.002662, -0.007139, 0.005755]],
    b=[[-0.010737, -0.000865, 0.00581, 0.001466, -6e-06],
       [-0.003927, 0.002956, 0.0056, -0.001768, 0.001408],
       [-0.002307, -0.00185, -0.008061, 0.001023, 0.003009]],
    period=3.0, duration=4.0, fade=0.5, assembly_mode=1, working_mode=[1, 1, 1],
    x0=[0.185205, 0.005104, 2.441169])
#: issue 24's targets (2 % inertial, 5 % friction) and 95 % intervals covering (|error| ≤
#: 1.96 σ): measured on this 4 s run, errors ≤ 0.07 % (m, Izz), 0.08 % (fs), 0.21 % (fv),
#: |error|/σ ≤ 1.1. The two biases found: with the former 0.005 m/s min speed fs2 came out
#: −3.0 % at −8.6 σ and fv2 +10.4 % at +6.5 σ; following the first branch of the mode
#: (as identify did) m came out −0.012 kg and the model was refused
TOL_INERTIAL, TOL_FRICTION, Z_95 = 0.02, 0.05, 1.96


@pytest.fixture(scope="module")
def rpr_recording():
    """SHORT_EXCITATION run in closed loop on the Pinocchio 3-RPR with ±30 % parameters
    (seed 3), 1 µm linear scales, 1 kHz; plant step 1 ms (the identified values agree with
    the 0.5 ms step's within 0.003 %)."""
    from pkmcross.identification import FourierReference, Recording
    from pkmcross.identification.simulate import simulate_recording
    entry = robots.get("3rpr")
    m = entry.build()
    ref = FourierReference.from_json(m, SHORT_EXCITATION)
    t, qm, tau, truth, _ = simulate_recording(entry, m, ref, plant="pinocchio", seed=3,
                                              plant_dt=1e-3)
    return m, Recording(t=t, qa=qm, tau=tau, lines=np.arange(len(t)) + 2), truth


def test_3rpr_identification_meets_the_issue_targets_on_the_pinocchio_plant(rpr_recording):
    """identify with its defaults (the 3-RPR has no declared base set: its non-zero masses,
    inertias and friction, m, Izz, fs1-3, fv1-3) on the recording, which starts where the
    DGM has three branches of the assembly mode: each value within the targets of the
    plant's truth it never saw, each 95 % interval covering it."""
    from pkmcross.identification import identify
    m, rec, truth = rpr_recording
    idn = identify(rec, m)
    assert idn.names == ("m", "Izz", "fs1", "fs2", "fs3", "fv1", "fv2", "fv3")
    assert idn.config["start_branches"] == 3
    for k in idn.names:
        err = idn.parameters[k] - truth[k]
        tol = TOL_INERTIAL if k in ("m", "Izz") else TOL_FRICTION
        assert abs(err) <= tol * truth[k], (k, idn.parameters[k], truth[k])
        assert abs(err) <= Z_95 * idn.std[k], (k, err / idn.std[k])


def test_the_3rpr_model_and_its_pinocchio_plant_agree_with_massive_legs():
    """No drift between the declaration and the plant's leg bodies: with stator inertias,
    slider masses and an off-centroid platform centre of mass (zero in the IPC defaults),
    τ = W χ + τ₀ of every mass, inertia and friction (m_slider3 included) reproduces the
    exact-sign Pinocchio plant's forces at regular random states (measured ≤ 1.3e-13 N)."""
    from pkmcross.model.robots.three_rpr.model import ThreeRPR
    tm = ThreeRPR.ipc(c=(0.05, 0.02), Izz=4e-3, I_leg=(1e-3, 2e-3, 3e-3),
                      m_slider=(0.1, 0.2, 0.3))
    reg = Regressor(tm, ["m", "Izz", "fs1", "fs2", "fs3", "fv1", "fv2", "fv3", "I_leg1",
                         "I_leg2", "I_leg3", "m_slider1", "m_slider2", "m_slider3"])
    chi = np.array([reg.values[k] for k in reg.names])
    plant = PinocchioThreeRPR(tm, coulomb_velocity=0.0)
    rng = np.random.default_rng(5)
    done = 0
    while done < 8:
        pose = random_pose(tm, rng)
        if pose is None:
            continue
        x, qa = pose
        mode = tm.assembly_mode(x, qa)
        if min(reg.complete(qa, np.zeros(3), np.zeros(3), mode, previous=x)[4:]) < 0.1:
            continue
        qa_dot = rng.normal(size=3) * 0.1
        tau = rng.normal(size=3) * 5.0
        qa_ddot, _, _ = plant.accelerations(plant.initial_state(x, qa, qa_dot=qa_dot), tau)
        s, kin, xdd, qdd, *_ = reg.complete(qa, qa_dot, qa_ddot, mode, previous=x)
        assert np.abs(reg.torque(chi, s, kin, qa_ddot, xdd, qdd) - tau).max() <= 1e-9
        done += 1
