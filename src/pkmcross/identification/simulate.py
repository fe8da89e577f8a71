"""A simulated recording: an excitation run in closed loop on a perturbed plant (issue 24).

The chain excite → record → identify → control runs here on the registry's plants; on a
real robot only the recording changes. :func:`perturbed_parameters` draws the plant's truth
(every dynamic parameter of the model that is not zero multiplied by 1 + δ,
δ ~ U(−R, R), seeded); :func:`simulate_recording` runs the singularity-robust computed
torque (eq. 18, the nominal model) along the excitation on that plant and reads the
run as a real robot's drive would: the trial encoders (quantisation, noise) on the
actuated joints, and the torque applied.

Math only: no I/O.
"""

from __future__ import annotations

import numpy as np

from pkmcross.control.controllers import SingularityCTC
from pkmcross.core.errors import InputError
from pkmcross.identification.params import declaration_of, declared_values, with_values
from pkmcross.simulation import simulate

__all__ = ["perturbed_parameters", "simulate_recording"]


def perturbed_parameters(mechanism, fraction: float, rng) -> dict:
    """The plant's dynamic parameters (declared name → value): each non-zero dynamic
    parameter of ``mechanism`` times 1 + δ, δ ~ U(−fraction, fraction), drawn in the
    declaration's order."""
    if not (np.isfinite(fraction) and 0 <= fraction < 1):
        raise InputError(f"fraction must lie in [0, 1), got {fraction!r}")
    vals = declared_values(mechanism)
    out = {}
    for p in declaration_of(mechanism).parameters:
        if p.kind != "dynamic" or p.unit == "m" or vals[p.name] == 0.0:
            continue
        out[p.name] = vals[p.name] * (1.0 + rng.uniform(-fraction, fraction))
    return out


def simulate_recording(entry, mechanism, reference, *, plant: str = "pinocchio",
                       plant_error_fraction: float = 0.3, seed: int = 0,
                       rate_hz: float = 1000.0, omega: float = 30.0, zeta: float = 1.0,
                       plant_dt: float = 1e-4, sensor=None, progress=None):
    """(t, qa measured, τ applied, truth, result): ``reference`` run at ``rate_hz`` by the
    computed-torque law of eq. (18) on the nominal ``mechanism``, on ``entry``'s plant
    ``plant`` whose dynamic parameters are :func:`perturbed_parameters` (``truth``, name →
    value); the joints read by ``sensor`` (default the robot's trial encoders) with the
    run's seed. The torque of a row is the one applied from that sample to the next."""
    ss = np.random.SeedSequence(seed)
    r_plant, r_loop, r_enc = (np.random.default_rng(s) for s in ss.spawn(3))
    truth = perturbed_parameters(mechanism, plant_error_fraction, r_plant)
    true_mech = with_values(mechanism, truth)
    pl = entry.plant(plant, true_mech, dt=plant_dt)
    ctrl = SingularityCTC(mechanism, reference, omega**2, 2 * zeta * omega, eps=entry.eps,
                          eps_s=entry.eps, estimator="desired")
    res = simulate(pl, ctrl, reference, rate_hz=rate_hz, rng=r_loop, progress=progress)
    if res.status not in ("ok",):
        raise InputError(f"the excitation run on the {plant} plant ended {res.status!r} "
                         f"(seed {seed}); try a smaller --plant-error-fraction or another seed")
    sensor = entry.trial_sensor if sensor is None else sensor
    qa = np.asarray(res.qa, float)
    noise = r_enc.normal(size=qa.shape) * sensor.noise_std
    qm = sensor.quantise(qa + noise)
    return np.asarray(res.t, float), qm, np.asarray(res.tau, float), truth, res
