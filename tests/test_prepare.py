"""The public real-time path (issue 21, item 5): ``ctrl.prepare(rate_hz, t0=..., t_end=...)``
tabulates the reference (and M, h where they depend on time only) on the control grid;
steps on that grid read the table, every other step is computed in full, and the torques
are those of the unprepared controller and of the numpy oracle.

Tolerance: CTRL_RTOL = 1e-10 relative to max(1, |τ|), the one tests/test_compiled.py holds
the compiled controllers to against numpy (the same kernels, operations in another order).
Prepared against unprepared on the same backend differs only where M, h come from the table
(SingularityCTC, desired estimator): the same kernel evaluated in a batch. The largest
differences measured are printed (``pytest -s``).
"""

import functools

import numpy as np
import pytest

from pkmcross import FiveBar, PkmcrossError
from pkmcross.control import ClassicalCTC, PDFriction, SingularityCTC
from pkmcross.core.grid import MAX_SAMPLES
from pkmcross.reference import paper_table2

ROBOT = FiveBar.ls2n()
CTRL_RTOL = 1e-10
RATE = 1000.0

CONTROLLERS = {
    "singular-desired": lambda ref, b: SingularityCTC(ROBOT, ref, 900, 60, backend=b),
    "singular-dgm": lambda ref, b: SingularityCTC(ROBOT, ref, 900, 60, estimator="dgm",
                                                  backend=b),
    "classical": lambda ref, b: ClassicalCTC(ROBOT, ref, 900, 60, backend=b),
    "pd": lambda ref, b: PDFriction(ROBOT, ref, 12.0, 0.8, backend=b),
}


@functools.cache
def _ref():
    return paper_table2(ROBOT)


def _inputs(times, seed):
    """Encoder readings near the reference at each time (1 mrad, 10 mrad/s off)."""
    rng = np.random.default_rng(seed)
    out = []
    for t in times:
        q, qd, _ = _ref().joint(float(t))
        out.append((float(t), np.ascontiguousarray(q + rng.normal(size=2) * 1e-3),
                    np.ascontiguousarray(qd + rng.normal(size=2) * 1e-2)))
    return out


def _run(ctrl, inputs):
    ctrl.reset()
    return np.array([ctrl.step(t, qa, qad) for t, qa, qad in inputs])


def _worst(a, b):
    """Largest |a − b| / max(1, |b|) over the steps (row-wise scale)."""
    scale = np.maximum(1.0, np.abs(b).max(axis=1))
    return float((np.abs(a - b).max(axis=1) / scale).max())


def _grid(rate, t0=0.0, t_end=1.4):
    return t0 + np.arange(int(np.floor((t_end - t0) * rate + 1e-9)) + 1) / rate


# times: every 7th instant of the 1 kHz grid (crossings included), instants between them,
# and instants of a 300 Hz grid (one in ten of them on the 1 kHz grid)
ON = _grid(RATE)[::7]
OFF = np.random.default_rng(3).uniform(0.0, 1.4, 60)
OTHER = _grid(300.0)[::3]


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_prepared_steps_equal_unprepared_and_numpy(name, kernels):
    """On the prepared grid, between its instants and on another rate's grid, a prepared
    compiled controller gives the unprepared one's torques and the numpy oracle's."""
    make = CONTROLLERS[name]
    worst = {}
    for label, times in (("on the grid", ON), ("off the grid", OFF), ("300 Hz grid", OTHER)):
        inputs = _inputs(times, seed=len(times))
        oracle = _run(make(_ref(), "numpy"), inputs)
        plain = _run(make(_ref(), "compiled"), inputs)
        ctrl = make(_ref(), "compiled")
        assert ctrl.prepare(RATE) is ctrl
        prepared = _run(ctrl, inputs)
        again = _run(ctrl, inputs)             # reset() keeps the table
        np.testing.assert_array_equal(again, prepared)
        w_plain, w_oracle = _worst(prepared, plain), _worst(prepared, oracle)
        worst[label] = (w_plain, w_oracle)
        assert w_plain <= CTRL_RTOL, (label, w_plain)
        assert w_oracle <= CTRL_RTOL, (label, w_oracle)
    print(f"\n{name}: largest relative difference prepared vs unprepared / vs numpy: "
          + ", ".join(f"{k} {a:.1e} / {b:.1e}" for k, (a, b) in worst.items()))


def test_prepared_grid_with_its_own_start_and_end(kernels):
    """prepare(rate, t0, t_end): the grid t0 + k/rate up to t_end is tabulated; the old
    grid's instants (now between samples) and instants after t_end are computed in full;
    all equal the numpy oracle."""
    t0, t_end = 0.2003, 0.9
    own = _grid(RATE, t0, t_end)
    times = np.concatenate([own[::5], _grid(RATE)[::13], [t_end + 0.05, t_end + 0.1003]])
    inputs = _inputs(times, seed=11)
    oracle = _run(CONTROLLERS["singular-desired"](_ref(), "numpy"), inputs)
    ctrl = CONTROLLERS["singular-desired"](_ref(), "compiled").prepare(RATE, t0=t0,
                                                                        t_end=t_end)
    assert _worst(_run(ctrl, inputs), oracle) <= CTRL_RTOL
    # a second prepare replaces the first grid
    ctrl.prepare(250.0)
    assert _worst(_run(ctrl, inputs), oracle) <= CTRL_RTOL


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_numpy_backend_accepts_prepare_and_is_unchanged(name):
    """The numpy backend checks the arguments and tabulates nothing: its torques are
    bit for bit those of an unprepared numpy controller."""
    make = CONTROLLERS[name]
    inputs = _inputs(np.concatenate([ON[::4], OFF[::4]]), seed=5)
    ctrl = make(_ref(), "numpy")
    assert ctrl.prepare(RATE, t0=0.0, t_end=1.4) is ctrl
    np.testing.assert_array_equal(_run(ctrl, inputs), _run(make(_ref(), "numpy"), inputs))


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
@pytest.mark.parametrize("kwargs, kind, words", [
    ({"rate_hz": 0.0}, ValueError, "rate_hz must be > 0 Hz, got 0.0"),
    ({"rate_hz": -1000}, ValueError, "rate_hz must be > 0 Hz, got -1000"),
    ({"rate_hz": float("nan")}, ValueError, "rate_hz must be a finite real number > 0 Hz, got nan"),
    ({"rate_hz": float("inf")}, ValueError, "rate_hz must be a finite real number > 0 Hz, got inf"),
    ({"rate_hz": "1000"}, TypeError, "rate_hz must be a real number > 0 Hz, got '1000'"),
    ({"rate_hz": True}, TypeError, "rate_hz must be a real number > 0 Hz, got True"),
    ({"rate_hz": None}, TypeError, "rate_hz must be a real number > 0 Hz, got None"),
    ({"rate_hz": 1000, "t0": float("nan")}, ValueError, "t0 must be a finite real number of seconds, got nan"),
    ({"rate_hz": 1000, "t0": "0"}, TypeError, "t0 must be a real number of seconds, got '0'"),
    ({"rate_hz": 1000, "t0": 0.5, "t_end": 0.4}, ValueError, "t_end must be >= t0 = 0.5 s, got 0.4"),
    ({"rate_hz": 1000, "t_end": float("inf")}, ValueError, "t_end must be a finite real number"),
    ({"rate_hz": 1e12}, ValueError, f"the limit is {MAX_SAMPLES:,}"),
])
def test_bad_prepare_arguments_are_refused(backend, kwargs, kind, words, kernels):
    """A value refused is an InputError (ValueError), a wrong type an InputTypeError
    (TypeError); both are PkmcrossErrors."""
    ctrl = CONTROLLERS["singular-desired"](_ref(), backend)
    with pytest.raises(kind) as info:
        ctrl.prepare(**kwargs)
    assert words in str(info.value)
    assert isinstance(info.value, PkmcrossError)
    assert not isinstance(info.value, ValueError if kind is TypeError else TypeError)


@functools.cache
def _lqr(backend):
    from pkmcross.control.lqr import SingularityLQR
    return SingularityLQR(ROBOT, _ref(), horizon=0.1, backend=backend)


@pytest.mark.parametrize("backend", ["numpy", "compiled"])
def test_lqr_prepare_accepts_any_grid(backend, kernels):
    """The LQR's tables exist from construction: prepare at its own rate and start, or at
    another rate or start (its steps between the LQR's samples hold their gains), returns
    it unchanged (same torques); a rate that is not a number > 0 is refused."""
    c = _lqr(backend)
    inputs = _inputs(_grid(RATE, 0.0, 0.1)[::3], seed=2)
    before = _run(c, inputs)
    assert c.prepare(RATE) is c and c.prepare(RATE, t0=0.004, t_end=0.1) is c
    assert c.prepare(500.0) is c and c.prepare(RATE, t0=0.0005) is c
    np.testing.assert_array_equal(_run(c, inputs), before)
    with pytest.raises(ValueError, match="rate_hz must be > 0 Hz, got -1"):
        c.prepare(-1)
