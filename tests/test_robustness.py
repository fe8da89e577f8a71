"""Reliability of the library API and of the encoder-only estimator (issue 16): every bad
input names the parameter and what was expected, at construction where possible; the
controller never raises for finite readings in hold mode and stays bounded near the
reference whatever the estimator; its own torque limit clips and says so."""

import subprocess
import sys
import warnings

import numpy as np
import pytest

from pkmcross import FiveBar, InputError, InputTypeError, PkmcrossError
from pkmcross.control import (FLAG_ESTIMATE_PROJECTED, FLAG_TORQUE_LIMIT, SingularityCTC,
                              ThresholdWarning)
from pkmcross.reference import paper_table2
from pkmcross.simulation import SensorModel, simulate

ROBOT = FiveBar.ls2n()
REF = paper_table2(ROBOT)


#: a wrong type raises InputTypeError (a TypeError), a refused value InputError (a
#: ValueError); both are PkmcrossErrors
TYPE, VALUE = InputTypeError, InputError


@pytest.mark.parametrize("kwargs, kind, match", [
    (dict(eps="0.1"), TYPE, r"eps must be a real number in \(0, 0.5\).*'0.1' \(str\)"),
    (dict(eps=None), TYPE, r"eps must be a real number in \(0, 0.5\).*None"),
    (dict(eps=0.1 + 0j), TYPE, r"eps must be a real number .*complex"),
    (dict(eps_s=True), TYPE, r"eps_s must be a real number"),
    (dict(kp="fast"), TYPE, r"kp must be an array of real numbers, got 'fast'"),
    (dict(kd=[1j, 2.0]), TYPE, r"kd must be an array of real numbers"),
    (dict(overconstraint=[1.0, np.nan]), VALUE, r"overconstraint must be finite"),
    (dict(torque_limit=-1.0), VALUE, r"torque_limit must be > 0"),
    (dict(torque_limit="5"), TYPE, r"torque_limit must be an array of real numbers"),
    (dict(estimator=None), VALUE, r"estimator must be 'desired', 'dgm' or an estimator object"),
    (dict(backend="gpu"), VALUE, r"backend must be 'numpy', 'compiled', 'c' or None"),
    (dict(on_bad_input="ignore"), VALUE, r"on_bad_input must be 'raise' or 'hold'"),
])
def test_controller_construction_names_the_bad_parameter(kwargs, kind, match):
    args = dict(kp=900.0, kd=60.0)
    args.update(kwargs)
    with pytest.raises(kind, match=match) as exc:
        SingularityCTC(ROBOT, REF, **args)
    builtin = TypeError if kind is TYPE else ValueError
    assert isinstance(exc.value, PkmcrossError) and isinstance(exc.value, builtin)
    assert not isinstance(exc.value, ValueError if kind is TYPE else TypeError)


def test_model_and_reference_must_be_what_they_say():
    with pytest.raises(TypeError, match="mechanism must be a Mechanism.*got str") as exc:
        SingularityCTC("five-bar", REF, 900, 60)
    assert isinstance(exc.value, InputTypeError)
    with pytest.raises(TypeError, match="reference must be a reference trajectory.*NoneType"):
        SingularityCTC(ROBOT, None, 900, 60, backend="numpy")


@pytest.mark.parametrize("qa, qa_dot, kind, match", [
    (["a", "b"], [0.0, 0.0], TYPE, r"qa must be an array of real numbers, got \['a', 'b'\]"),
    ([1 + 1j, 0.0], [0.0, 0.0], TYPE, r"qa must be an array of real numbers"),
    ([0.1, 0.2], [0.0], VALUE, r"qa_dot must have shape \(2,\)"),
    ([0.1, np.inf], [0.0, 0.0], VALUE, r"qa must be finite"),
])
@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_step_input_names_the_bad_reading(qa, qa_dot, kind, match, backend, kernels):
    c = SingularityCTC(ROBOT, REF, 900, 60, backend=backend)
    with pytest.raises(kind, match=match):
        c.step(0.1, qa, qa_dot)
    held = SingularityCTC(ROBOT, REF, 900, 60, backend=backend, on_bad_input="hold")
    tau, d = held.step_diag(0.1, qa, qa_dot)
    assert d.held and np.all(tau == 0.0) and d.reason


@pytest.mark.parametrize("fields, match", [
    (dict(l22="0.09"), r"l22 must be a real number > 0.*'0.09' \(str\)"),
    (dict(A11=("a", 0.0)), r"A11 must be an array of real numbers"),
    (dict(A11=(-0.25, 0.0), A21=(0.25, 0.0)), r"this five-bar has no workspace: with base "
                                              r"distance 0.5 m"),
    (dict(l11=0.01, l12=0.3, l21=0.01, l22=0.3, A11=(-0.001, 0), A21=(0.001, 0)), None),
    (dict(m3=0.0), r"m3 must be > 0 kg"),
    (dict(zz11=np.nan), r"zz11 must be a finite real number"),
])
def test_five_bar_geometry_refused_or_accepted(fields, match):
    if match is None:       # a legitimate geometry with a small workspace is accepted
        FiveBar.ls2n(**fields)
        return
    with pytest.raises((ValueError, TypeError), match=match) as exc:
        FiveBar.ls2n(**fields)
    assert isinstance(exc.value, PkmcrossError)


def test_eps_s_above_eps_warns_with_the_reason():
    with pytest.warns(ThresholdWarning, match=r"eps_s=0.3 > eps=0.1: the projection .* acts "
                                              r"where the model still uses the classical inverse"):
        SingularityCTC(ROBOT, REF, 900, 60, eps=0.1, eps_s=0.3, backend="numpy")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        SingularityCTC(ROBOT, REF, 900, 60, eps=0.2, eps_s=0.1, backend="numpy")


def _near_reference_states(n, seed):
    """n states within 0.05 rad of the Table 2 reference, a fifth of them within 20 ms of
    each crossing."""
    rng = np.random.default_rng(seed)
    t = np.sort(np.concatenate([rng.uniform(0, 1.4, n - 2 * (n // 5)),
                                np.clip(rng.normal(0.35, 0.02, n // 5), 0, 1.4),
                                np.clip(rng.normal(1.15, 0.02, n // 5), 0, 1.4)]))
    tab = REF.tabulate(t)
    qa = tab.qa + rng.uniform(-0.05, 0.05, tab.qa.shape)
    qad = tab.qa_dot + rng.normal(size=tab.qa.shape) * 0.5
    return tab, qa, qad


def _largest_torque(estimator, tab, qa, qad, backend="compiled"):
    c = SingularityCTC(ROBOT, REF, 900, 60, estimator=estimator, on_bad_input="hold",
                       backend=backend)
    worst, flags = 0.0, 0
    for k in range(len(tab)):
        c.reset()
        tau, d = c.step_diag(tab.t[k], qa[k], qad[k], tab.sample(k))
        assert np.all(np.isfinite(tau)) and not d.held, (k, d.reason)
        worst = max(worst, float(np.abs(tau).max()))
        flags += bool(d.flags & FLAG_ESTIMATE_PROJECTED)
    return worst, flags


#: the numpy path's sample (its dgm estimator, the shared reading rule with central-difference
#: Jacobians, costs about 5 ms a state: 1,000 took 5 s of CPU)
N_NUMPY = 300
#: compiled-path states near the reference (its dgm step costs 0.1–0.2 ms with the shared
#: rule: 20,000 took 3 s; measured on 20,000 then: 6.29 vs 4.88 N·m, 4,363 projected)
N_NEAR = 6_000


def test_encoder_only_estimator_bounded_near_the_reference(kernels):
    """N_NEAR states within 0.05 rad of the reference, crossings included: no exception in
    hold mode, and the dgm estimator's largest torque at most twice the desired
    estimator's (measured: 5.97 vs 5.40 N·m, 1,287 readings projected; before the fix it reached 1.6e9 N·m on
    workspace states). A numpy-path sample of N_NUMPY obeys the same bound."""
    tab, qa, qad = _near_reference_states(N_NEAR, seed=0)
    des, _ = _largest_torque("desired", tab, qa, qad)
    dgm, projected = _largest_torque("dgm", tab, qa, qad)
    print(f"\n{N_NEAR} states within 0.05 rad: largest |τ| desired {des:.3g} N·m, dgm {dgm:.3g} "
          f"N·m; readings the DGM projected: {projected}")
    assert dgm <= 2.0 * des
    assert projected > 0          # non-assemblable readings were met, and handled
    tab, qa, qad = _near_reference_states(N_NUMPY, seed=1)
    des_np, _ = _largest_torque("desired", tab, qa, qad, "numpy")
    dgm_np, _ = _largest_torque("dgm", tab, qa, qad, "numpy")
    assert dgm_np <= 2.0 * des_np


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_readings_the_dgm_could_not_use(backend, kernels):
    """The issue's readings: a finite reading that put both elbows at one point raised in
    hold mode; exact type 1 points raised LinAlgError. Now: finite torque, flagged."""
    c = SingularityCTC(ROBOT, REF, 900, 60, estimator="dgm", on_bad_input="hold",
                       backend=backend)
    coincident = np.array([np.arccos(0.059 / 0.09), np.pi - np.arccos(0.059 / 0.09)])
    readings = [np.array([-0.8559, -2.2857]), coincident, np.array([2.6, 0.5])]
    for ang in np.linspace(0.6, 2.6, 9):            # leg 1 stretched: type 1, B singular
        x = np.array(ROBOT.A11) + 0.18 * np.array([np.cos(ang), np.sin(ang)])
        if ROBOT.in_workspace(x, margin=-1e-12):
            try:
                readings.append(ROBOT.igm(x, ROBOT.working_mode_default))
            except ValueError:
                pass
    assert len(readings) > 5
    worst = 0.0
    for q in readings:
        c.reset()
        tau, d = c.step_diag(0.3, q, np.zeros(2), REF.sample(0.3))
        assert np.all(np.isfinite(tau)) and not d.held, (q, d.reason)
        worst = max(worst, float(np.abs(tau).max()))
    # finite is not enough (a 9e19 N·m torque is finite): measured 24.6 N·m at the stretched
    # legs' readings (4.5 at the coincident elbows), both backends; bound about twice that
    assert worst < 50.0, worst
    raising = SingularityCTC(ROBOT, REF, 900, 60, estimator="dgm", backend=backend)
    tau = raising.step(0.3, coincident, np.zeros(2))          # no exception either
    assert np.all(np.isfinite(tau)) and np.abs(tau).max() < 10.0      # 4.59 N·m measured


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_controller_torque_limit_clips_and_flags(backend, kernels):
    c = SingularityCTC(ROBOT, REF, 900, 60, torque_limit=[0.5, 0.2], backend=backend)
    q, qd, _ = REF.joint(0.35)
    tau, d = c.step_diag(0.35, q + 0.05, qd)
    free, _ = SingularityCTC(ROBOT, REF, 900, 60, backend=backend).step_diag(0.35, q + 0.05, qd)
    assert np.any(np.abs(free) > [0.5, 0.2])
    np.testing.assert_allclose(tau, np.clip(free, [-0.5, -0.2], [0.5, 0.2]), rtol=1e-12)
    assert d.flags & FLAG_TORQUE_LIMIT and d.torque_clipped


def test_closed_loop_with_controller_limit_flags_every_clipped_sample(kernels):
    from pkmcross.plants import KKTFiveBar
    res = simulate(KKTFiveBar(ROBOT), SingularityCTC(ROBOT, REF, 900, 60, torque_limit=1.0),
                   REF, t_end=0.6, sensor=SensorModel(noise_std=1e-5), rng=1)
    clipped = (res.ctrl_flags[:res.n_valid].astype(int) & FLAG_TORQUE_LIMIT) > 0
    assert clipped.any()
    assert np.all(np.abs(res.tau_cmd[:res.n_valid]) <= 1.0 + 1e-12)
    assert res.metrics["controller_flags"]["torque_clipped"] == int(clipped.sum())


def test_importing_the_controller_needs_neither_pinocchio_nor_matplotlib():
    code = ("import sys; import pkmcross, pkmcross.control, pkmcross.simulation, "
            "pkmcross.reference, pkmcross.experiments.cases, pkmcross.plants; "
            "bad = [m for m in ('pinocchio', 'matplotlib') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
