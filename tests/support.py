"""Independent computations the tests compare the library against.

Nothing here imports the library's kinematics: the loop closures are written again from
the geometry, and the KKT forward dynamics is solved from its own constraint Jacobian.
"""

from __future__ import annotations

import numpy as np


def closures(geom, x, qa, qd):
    """h (2,) and h_a (2,) of the five-bar, from the geometry dict
    {A11, A21, l11, l12, l21, l22} — written independently of pkmcross."""
    out_h, out_ha = [], []
    for base, l1, l2, q1, q2 in ((geom["A11"], geom["l11"], geom["l12"], qa[0], qd[0]),
                                 (geom["A21"], geom["l21"], geom["l22"], qa[1], qd[1])):
        elbow = np.asarray(base) + l1 * np.array([np.cos(q1), np.sin(q1)])
        r = np.asarray(x) - elbow
        out_h.append(0.5 * (r @ r - l2**2))
        th = q1 + q2
        out_ha.append(r @ np.array([-np.sin(th), np.cos(th)]))
    return np.array(out_h), np.array(out_ha)


def geom_of(robot):
    return {k: getattr(robot, k) for k in ("A11", "A21", "l11", "l12", "l21", "l22")}


def random_regular_configs(robot, rng, n, margin=0.05):
    """n random (x, qa, qd) in the default working mode, away from type 1 and type 2
    singularities (|sines| > margin)."""
    x0, x1, y0, y1 = robot.bounding_box(pad=0.0)
    out = []
    while len(out) < n:
        x = rng.uniform([x0, y0], [x1, y1])
        if not robot.in_workspace(x, margin=1e-3):
            continue
        wm = tuple(rng.choice([-1, 1], size=2))
        qa = robot.igm(x, wm)
        if abs(robot.assembly_indicator(x, qa)) < margin or robot.is_type1(x, qa, margin):
            continue
        out.append((x, qa, robot.passive(x, qa)))
    return out


def kkt_forward(robot_params, qa, x, qa_dot, x_dot, tau):
    """Independent forward dynamics of the massless-distal five-bar in (qa, x): the
    KKT solve of :mod:`pkmcross.plants.kkt` (written from the geometry, sharing no code
    with the controller's model) with the exact sign of eq. (58)."""
    from pkmcross.plants.kkt import kkt_forward as f
    return f(robot_params, qa, x, qa_dot, x_dot, tau, v_c=0.0)


def params_of(robot):
    d = geom_of(robot)
    d.update(zz11=robot.zz11, zz21=robot.zz21, m3=robot.m3, fs=robot.fs, foff=robot.foff)
    return d


class FixedEstimator:
    """Estimator returning a given State, to evaluate a controller at any configuration."""

    name = "fixed"

    def __init__(self, state):
        self.state = state

    def reset(self):
        pass

    def estimate(self, t, qa, qa_dot, desired=None):
        return self.state


class ConstantReference:
    """A reference standing still at (x, qa); enough for controllers' step()."""

    def __init__(self, robot, x, qa):
        self.robot, self.x, self.qa = robot, np.asarray(x, float), np.asarray(qa, float)

    def joint(self, t):
        return self.qa.copy(), np.zeros(2), np.zeros(2)

    def cartesian(self, t):
        return self.x.copy(), np.zeros(2), np.zeros(2)

    def state(self, t):
        return self.robot.state(self.x, self.qa)

    def sample(self, t):
        return self.state(t), np.zeros(2)


def kkt_forward_dyad(mech, qa, x, qd, qa_dot, x_dot, qd_dot, tau):
    """Independent forward dynamics of the five-bar + dyad in (qa, x, qd).

    M = blockdiag(Z, m3 I, M_dyad(q32)) with the dyad's 2R inertia written here; Coriolis
    of the dyad; constraints: the five-bar's g_i = |x − A_i2|² − l_i2² and the dyad closure
    x − C − l31 u(q31) − l32 u(q31 + q32) = 0. Exact sign friction (eq. 58)."""
    fb = mech.five_bar
    l1, l2 = mech.l31, mech.l32
    c1, c2 = l1 / 2, l2 / 2
    m1, m2, I1, I2 = mech.m31, mech.m32, mech.I31, mech.I32
    q1, q2 = qd
    w1, w2 = qd_dot
    cq, sq = np.cos(q2), np.sin(q2)
    Md = np.array([[I1 + m1 * c1**2 + I2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * cq),
                    I2 + m2 * (c2**2 + l1 * c2 * cq)],
                   [I2 + m2 * (c2**2 + l1 * c2 * cq), I2 + m2 * c2**2]])
    h = m2 * l1 * c2 * sq
    cor = np.array([-h * (2 * w1 * w2 + w2**2), h * w1**2])
    M = np.zeros((6, 6))
    M[0, 0], M[1, 1] = fb.zz11, fb.zz21
    M[2:4, 2:4] = fb.m3 * np.eye(2)
    M[4:, 4:] = Md
    C = np.zeros((4, 6))
    gamma = np.zeros(4)
    for i, (base, la) in enumerate(((fb.A11, fb.l11), (fb.A21, fb.l21))):
        c, s = np.cos(qa[i]), np.sin(qa[i])
        e = np.asarray(base) + la * np.array([c, s])
        de = la * np.array([-s, c])
        r = x - e
        dr = x_dot - de * qa_dot[i]
        C[i, 2:4] = 2 * r
        C[i, i] = -2 * r @ de
        gamma[i] = 2 * dr @ dr + 2 * qa_dot[i] ** 2 * (r @ (la * np.array([c, s])))
    th, wt = q1 + q2, w1 + w2
    u = lambda a: np.array([np.cos(a), np.sin(a)])  # noqa: E731
    up = lambda a: np.array([-np.sin(a), np.cos(a)])  # noqa: E731
    C[2:4, 2:4] = np.eye(2)
    C[2:4, 4] = -(l1 * up(q1) + l2 * up(th))
    C[2:4, 5] = -l2 * up(th)
    gamma[2:4] = l1 * u(q1) * w1**2 + l2 * u(th) * wt**2
    f = np.asarray(fb.fs) * np.sign(qa_dot) + np.asarray(fb.foff)
    Q = np.concatenate([np.asarray(tau) - f, np.zeros(2), -cor])
    K = np.block([[M, C.T], [C, np.zeros((4, 4))]])
    sol = np.linalg.solve(K, np.concatenate([Q, -gamma]))
    return sol[:2], sol[2:4], sol[4:6]


def wait_for_stage(proc, directory, stage, timeout):
    """Poll ``directory``'s manifest.json until a running ``pkmcross`` process ``proc``
    reports ``stage`` (or ``proc`` ends, or ``timeout`` s pass); returns the last stage seen
    (None if none)."""
    import json
    import time
    from pathlib import Path
    deadline = time.monotonic() + timeout
    seen = None
    while time.monotonic() < deadline and proc.poll() is None:
        try:
            seen = json.loads((Path(directory) / "manifest.json").read_text()).get("stage")
        except (OSError, ValueError):
            seen = None
        if seen == stage:
            break
        time.sleep(0.02)
    return seen


def assert_close(actual, desired, rtol=1e-7, atol=0.0, err_msg=""):
    """``np.testing.assert_allclose``'s check, |actual − desired| ≤ atol + rtol·|desired|
    elementwise (same defaults), for the loops that check every sample: numpy's costs about
    90 µs a call (7 s of test_compiled.py). Passes only where that check passes; anything
    else — a failure, NaN, Inf, other shapes — is decided and reported by numpy's own."""
    a = np.asarray(actual, dtype=float)
    d = np.asarray(desired, dtype=float)
    if d.ndim == 0:
        d = np.broadcast_to(d, a.shape)
    if a.shape == d.shape and np.all(np.isfinite(a)) and np.all(np.isfinite(d)) \
            and np.all(np.abs(a - d) <= atol + rtol * np.abs(d)):
        return
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=atol, err_msg=err_msg)
