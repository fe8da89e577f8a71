"""Issue 25, item 4, for the 3-RRR: the encoder-only (``dgm``) estimator keeps the robot's
branch through both type 2 crossings of its preset ``rrr-crossing``.

Readings: the reference's joints at RATE quantised as the robot's trial encoders
(``ENCODERS`` of its registry entry) plus seeded Gaussian noise of that sensor's std — the
branch the reference is on (its planned assembly mode, sign of det A, and its pose) is what
the estimate must follow. An independent check: the pose is compared with the reference's
own pose, and the mode with the sign of det A of the reference's state (not of the
estimate's)."""

from __future__ import annotations

import numpy as np

from pkmcross import robots
from pkmcross.control.estimators import DGMEstimator

#: Hz: the rate of the 3-RRR's command-line tests (its models run on the numpy path, where
#: a sample costs about 7 ms to tabulate and 2 ms to estimate); at 1 kHz the same test passes
#: (worst 2.8e-5, 854 of 1,400 samples checked) in 11 s
RATE = 200.0
#: weighted distance (m) between the estimate and the reference's pose, outside the crossing
#: windows (σ < 1 there, where the estimate follows the prediction through the fold): the
#: encoders' quantum and noise mapped through A⁻¹B (measured worst 1.8e-5 at RATE, 2.8e-5 at 1 kHz)
POSE_TOL = 1e-3


def test_the_encoder_only_estimator_keeps_the_branch_through_both_crossings_of_the_3rrr():
    entry = robots.get("3rrr")
    m = entry.build()
    ref = entry.preset(m)
    sensor = entry.trial_sensor
    tab = ref.tabulate(np.arange(ref.t_start, ref.t_end, 1.0 / RATE))
    rng = np.random.default_rng(25)
    lsb = 2 * np.pi / sensor.counts_per_rev
    est = DGMEstimator(m, eps=entry.eps)
    W = np.asarray(m.x_weights)
    worst, checked = 0.0, 0
    for k in range(len(tab)):
        s, _ = tab.sample(k)
        qa = np.round((s.qa + rng.normal(0, sensor.noise_std, m.n_dof)) / lsb) * lsb
        e = est.estimate(float(tab.t[k]), qa, s.qa_dot, s)
        A = m.first_order(s.x, s.qa, s.qd)[0]
        if 1.0 / np.linalg.cond(A / W) > 2 * entry.eps:     # away from the crossing windows
            assert m.assembly_mode(e.x, e.qa) == np.sign(np.linalg.det(A)), (tab.t[k], e.x, s.x)
            worst = max(worst, float(np.linalg.norm((e.x - s.x) * W)))
            checked += 1
    changes = int(np.sum(np.diff(tab.planned_mode) != 0))
    print("3-RRR dgm estimate: worst weighted pose error off the crossings", worst, "on",
          checked, "of", len(tab), "samples; planned mode changes", changes)
    assert changes == 2 and checked > 0.5 * len(tab)    # the preset crosses twice
    assert worst < POSE_TOL
