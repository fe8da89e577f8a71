"""Closed-loop simulation: sampled control, zero-order hold, plant integration between samples.

``simulate(plant, controller, reference, ...)`` joins three separate objects: the plant
never calls the controller, the controller never sees the plant's state — only the
sensor's readings of the actuated joints. The loop owns time: it tabulates the reference
once on the control grid (or takes a table shared by a study) and hands one sample per
period to the controller; the controller's diagnostics flow forward into the record.
Events (crossings, torque-limit hits, divergence) are located and reported in the
:class:`~pkmcross.simulation.Result`, whose series all have the fixed shape (N,) or (N, n).

Two loops compute the same run: this interpreted one, which accepts any plant and any
object with ``reset()`` and ``step(t, qa, qa_dot)`` (plus ``step_diag`` for diagnostics),
and the compiled one of :mod:`pkmcross.simulation.compiled`, used when both the plant
and the controller have compiled twins (``loop="auto"``).
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.checks import real, real_array
from pkmcross.core.errors import InputError, InputTypeError
from pkmcross.core.grid import MAX_SAMPLES, control_grid, run_grid
from pkmcross.core.sensors import SensorModel
from pkmcross.model.mechanism import Mechanism
from pkmcross.observer.observer import (BRAKE_GAIN, STOP_GRACE_S, ObserverDGMEstimator,
                                        brake_torque, branch_at, branch_sigma, stop_outcome)
from pkmcross.simulation import compiled
from pkmcross.simulation.metrics import Metrics, compute_metrics
from pkmcross.simulation.record import (_observer_record, _observer_store, empty_record,
                                        finish_result, measured_stream)
from pkmcross.simulation.result import Result

__all__ = ["simulate", "prepare_run", "finish_result", "control_grid", "MAX_SAMPLES",
           "MAX_OBSERVER_WORK", "observer_work"]

#: largest work an assembly-mode observer may be given in a run, in observed samples ×
#: window samples: each sample refits regressions over the last ``window`` samples (a
#: ModeObserver's ``window_s`` × rate), so the work grows with the square of the rate —
#: measured here 0.6–0.8 ms per sample up to a 900-sample window, 1.7 ms with 1,500 (the
#: paper case at 10 kHz: 14,001 × 1,500 = 21 M, 24 s), while the simulation takes about
#: 0.1 ms per sample: about 1–2 µs per sample-window on a 2-core machine. 100 M is about
#: 2–3 minutes (the simulation's own limit, MAX_SAMPLES, is a few minutes too); 100 kHz
#: would be 2.1 G (an hour or more).
MAX_OBSERVER_WORK = 100_000_000


def prepare_run(plant, reference, *, rate_hz, t_end, sensor, torque_limit, rng,
                divergence_bound, table, max_samples=MAX_SAMPLES):
    """Validate a run and make everything both loops need: the grid, the reference table,
    the sensor draws, the limit. Raises ``ValueError`` naming the bad value before any
    work."""
    sensor = SensorModel() if sensor is None else sensor
    if not isinstance(sensor, SensorModel):
        raise InputTypeError(f"sensor must be a SensorModel, got {type(sensor).__name__}")
    divergence_bound = real("divergence_bound", divergence_bound, lo=0.0, lo_open=True)
    n = plant.n_dof
    if reference.mechanism.n_dof != n:
        raise InputError(f"the plant has {n} actuators but the reference's mechanism has "
                        f"{reference.mechanism.n_dof}")
    lim = None
    if torque_limit is not None:
        lim = np.broadcast_to(real_array("torque_limit", torque_limit), (n,)).astype(float)
        if np.any(lim <= 0):
            raise InputError(f"torque_limit must be > 0, got {torque_limit!r}")
    rate_hz, t_end, t = run_grid(reference, rate_hz, t_end, max_samples)
    seed_info = rng if isinstance(rng, (int, np.integer)) or rng is None else "generator"
    if isinstance(rng, (int, np.integer)) and rng < 0:
        raise InputError(f"rng seed must be a non-negative integer, got {rng!r}")
    rng = np.random.default_rng(rng)
    if table is None or not table.matches(t):
        table = reference.tabulate(t)
    nq, nv = sensor.draw(rng, t.size, n)
    return dict(sensor=sensor, lim=lim, rate_hz=rate_hz, t_end=t_end, t=t, table=table, nq=nq,
                nv=nv, offset=sensor.offset_vector(n), seed=seed_info,
                divergence_bound=divergence_bound)


def observer_work(observer, n_samples) -> int:
    """The work of an observer over ``n_samples`` samples: samples × its window (samples),
    the unit of :data:`MAX_OBSERVER_WORK`; 0 for an observer without a ``window``."""
    w = getattr(observer, "window", None)
    return int(n_samples) * int(w) if isinstance(w, (int, np.integer)) and w > 0 else 0


def _check_observer_work(observer, n_samples, rate_hz, max_work):
    work = observer_work(observer, n_samples)
    if work > max_work:
        w = observer.window
        top = rate_hz * math.sqrt(max_work / work)
        raise InputError(
            f"the observer at rate_hz={rate_hz:g} asks for {n_samples:,} samples × a "
            f"{w:,}-sample window = {work:,} sample-windows of work; the limit is "
            f"{max_work:,} (max_observer_work; the work grows with the square of the rate): "
            f"run without the observer, or at most about {top:,.0f} Hz")


def _replay_observer(observer, res, run, reference, near_crossing_s, zone_eps, progress=None):
    """Run a watching observer over a finished run's recorded stream (the compiled loop
    cannot host it; it is causal, so the replay makes the decisions it would have made in
    the loop) and add its series, config and metrics to the Result; ``progress(fraction)``
    is called as the replay advances."""
    N, n = res.qa.shape
    rec = {}
    _observer_record(rec, N, n)
    f = res.n_valid
    qm, vm, tau_prev = measured_stream(res.qa, res.qa_dot, res.tau, run, f)
    observer.reset()
    t = run["t"]
    every = max(1, f // 100)
    for k in range(f):
        _observer_store(rec, k, observer.update(t[k], qm[k], vm[k], tau_prev[k]))
        if progress is not None and (k % every == 0 or k == f - 1):
            progress((k + 1) / f)
    res.observed_mode, res.observer_llr = rec["observed_mode"], rec["observer_llr"]
    res.observed_x, res.observed_inv_kappa = rec["observed_x"], rec["observed_inv_kappa"]
    res.config["observer"] = _describe(observer, False, False, "replayed on the record", zone_eps)
    res.metrics = compute_metrics(res, near_crossing_s, reference.mechanism, res.config["kind"])
    return res


def simulate(plant, controller, reference, *, rate_hz: float = 1000.0, t_end=None,
             sensor: SensorModel | None = None, torque_limit=None, rng=None,
             divergence_bound: float = 0.5, near_crossing_s: float = 0.05,
             initial_state=None, progress=None, table=None, loop: str = "auto",
             max_samples: int = MAX_SAMPLES, observer=None,
             on_failed_crossing: str = "continue", observer_progress=None,
             max_observer_work: int = MAX_OBSERVER_WORK) -> Result:
    """Run ``controller`` on ``plant`` along ``reference``.

    Parameters
    ----------
    plant : a :class:`~pkmcross.plants.Plant`.
    controller : object with ``reset()`` and ``step(t, qa, qa_dot)``; with
        ``step_diag(t, qa, qa_dot, desired)`` it gets the loop's reference sample and its
        diagnostics are recorded.
    reference : the :class:`~pkmcross.reference.Reference`.
    rate_hz : control rate, Hz (default 1 kHz). The plant integrates with its own step.
    t_end : s, default the reference's end.
    sensor : :class:`SensorModel` (default ideal).
    torque_limit : actuator saturation, scalar or (n,) (None = none).
    rng : ``numpy.random.Generator``, int seed or None, for the sensor noise.
    divergence_bound : a joint tracking error above it ends the run, status ``diverged``.
    near_crossing_s : half-width of the window around planned crossings for the
        ``max_effort_step_near_crossing`` metric.
    initial_state : plant state to start from (default: at rest on the reference at t0).
    progress : optional callable(fraction) called as the run advances.
    table : a :class:`~pkmcross.reference.ReferenceTable` of this reference on this grid
        (shared by the trials of a study); tabulated here when None.
    loop : ``"auto"`` (compiled when plant and controller both are), ``"python"`` or
        ``"compiled"``.
    max_samples : refuse runs with more control samples than this.
    max_observer_work : refuse runs whose observer would have more than this much work
        (samples × its window samples, see :data:`MAX_OBSERVER_WORK`), before any work.
    observer_progress : optional callable(fraction) called as the observer is replayed on
        the record after a compiled run (an observer in the interpreted loop runs with it,
        under ``progress``).
    observer : a :class:`~pkmcross.observer.observer.ModeObserver` fed (t, measured qa,
        q̇a, applied τ) at every sample; its decisions are recorded (``observed_mode``,
        ``observer_llr``, ``observed_x``) and scored in ``metrics["observer"]``. When it
        only watches, the run may use the compiled loop and the observer is replayed on
        the recorded stream afterwards (it is causal). With a controller whose estimator
        is ``"dgm"`` the controller follows the observer's branch (Python loop; the
        controller needs ``backend="numpy"``).
    on_failed_crossing : ``"continue"`` (default) or ``"stop"``: when the observer
        confidently contradicts the planned mode outside the planned singular zone, switch
        to the observed branch's model and bring the robot to rest within the torque limit
        (:func:`~pkmcross.observer.observer.brake_torque`); ``Result.stop`` reports it and
        the status becomes ``stopped``. Needs an observer (Python loop).

    Returns
    -------
    Result — ``status`` is ``ok``, ``saturated`` (torque limit hit at least once),
    ``diverged``, ``plant_failure`` (non-finite plant state) or ``stopped``.
    """
    if loop not in ("auto", "python", "compiled"):
        raise InputError(f"loop must be 'auto', 'python' or 'compiled', got {loop!r}")
    for name in ("reset", "step"):
        if not callable(getattr(controller, name, None)):
            raise InputTypeError(f"controller must have reset() and step(t, qa, qa_dot); "
                                 f"{type(controller).__name__} has no {name}()")
    _check_mechanisms(plant, controller, reference)
    follow, feedback = _check_observer(observer, on_failed_crossing, controller, loop,
                                       reference, rate_hz)
    run = prepare_run(plant, reference, rate_hz=rate_hz, t_end=t_end, sensor=sensor,
                      torque_limit=torque_limit, rng=rng, divergence_bound=divergence_bound,
                      table=table, max_samples=max_samples)
    if observer is not None:
        _check_observer_work(observer, run["t"].size, run["rate_hz"], max_observer_work)
    use = compiled.can_run(plant, controller) if loop == "auto" else loop == "compiled"
    if use and not feedback:
        res = compiled.simulate_compiled(plant, controller, reference, run, near_crossing_s,
                                         initial_state, progress)
        if observer is None:
            return res
        return _replay_observer(observer, res, run, reference, near_crossing_s,
                                _zone_eps(controller, getattr(reference, "kind", "type2")),
                                progress=observer_progress)
    if not follow:
        return _simulate_python(plant, controller, reference, run, near_crossing_s,
                                initial_state, progress, observer=observer,
                                stop=on_failed_crossing == "stop", follow=False)
    saved = controller.estimator        # the run's dgm estimator follows the observer
    controller.estimator = ObserverDGMEstimator(saved.model, saved.eps)
    try:
        return _simulate_python(plant, controller, reference, run, near_crossing_s,
                                initial_state, progress, observer=observer,
                                stop=on_failed_crossing == "stop", follow=True)
    finally:
        controller.estimator = saved


#: plants that keep their parameters in another form than a Mechanism: what they model
_PLANT_MECHANISM = {"KKTFiveBar": "FiveBar"}


def _mechanism_of(obj):
    """The Mechanism a plant or a controller was built on, when it keeps it."""
    for attr in ("model", "mech", "p"):
        m = getattr(obj, attr, None)
        if isinstance(m, Mechanism):
            return m
    return None


def _check_mechanisms(plant, controller, reference):
    """ValueError naming both when the plant, the controller and the reference do not
    belong to one mechanism (before any work: a 3-RPR controller on a five-bar plant failed
    mid-run with numpy's "cannot reshape"). The controller's model must be of the
    reference's mechanism class with its actuators; the plant must have as many actuators
    and, where it says what it models, be that mechanism — or the same five-bar with or
    without the passive dyad, except for an LPJTS reference (its crossing is the dyad's)."""
    mech = getattr(reference, "mechanism", None)
    n_ref = getattr(mech, "n_dof", None)
    if mech is None or n_ref is None:
        return
    ref_name = f"{type(mech).__name__} ({n_ref} actuators)"
    model = _mechanism_of(controller)
    if model is not None and (type(model) is not type(mech) or model.n_dof != n_ref):
        raise InputError(
            f"the controller ({type(controller).__name__}) was built for a "
            f"{type(model).__name__} ({model.n_dof} actuators) but the reference is planned on "
            f"a {ref_name}: plant, controller and reference must belong to one mechanism "
            "(build the controller with the reference's mechanism)")
    n_plant = getattr(plant, "n_dof", None)
    pm = _mechanism_of(plant)
    p_name = type(pm).__name__ if pm is not None else _PLANT_MECHANISM.get(type(plant).__name__)
    what = f"{type(plant).__name__}" + (f", a {p_name}" if p_name and p_name != type(plant).__name__
                                        else "")
    if n_plant is not None and n_plant != n_ref:
        raise InputError(
            f"the plant ({what}) has {n_plant} actuators but the reference is planned on a "
            f"{ref_name}: plant, controller and reference must belong to one mechanism")
    if p_name is None:
        return

    def family(name, m=None):          # the five-bar with or without its passive dyad
        base = getattr(m, "five_bar", None)
        return type(base).__name__ if base is not None else name

    same = p_name == type(mech).__name__ or (
        getattr(reference, "kind", "type2") != "lpjts"
        and family(p_name, pm) == family(type(mech).__name__, mech))
    if not same:
        raise InputError(
            f"the plant ({what}) does not model the reference's mechanism, a {ref_name}"
            + (" with the passive dyad whose LPJTS singularity it crosses"
               if getattr(reference, "kind", "type2") == "lpjts" else "")
            + ": plant, controller and reference must belong to one mechanism")


def _check_observer(observer, on_failed_crossing, controller, loop, reference=None,
                    rate_hz=None):
    """(follow, feedback) of a run's observer options; ValueError naming a bad one (before
    any work: an observer built for another rate or mechanism would fail mid-run)."""
    if on_failed_crossing not in ("continue", "stop"):
        raise InputError(f"on_failed_crossing must be 'continue' or 'stop', got "
                        f"{on_failed_crossing!r}")
    if observer is None:
        if on_failed_crossing == "stop":
            raise InputError("on_failed_crossing='stop' needs an observer (a ModeObserver) to "
                            "tell that a crossing failed; got observer=None")
        return False, False
    for name in ("reset", "update"):
        if not callable(getattr(observer, name, None)):
            raise InputTypeError(f"observer must have reset() and update(t, qa, qa_dot, tau) "
                                 f"(a ModeObserver); {type(observer).__name__} has no "
                                 f"{name}()")
    o_rate = getattr(observer, "rate_hz", None)
    if o_rate is not None and rate_hz is not None and abs(o_rate - rate_hz) > 1e-9 * rate_hz:
        raise InputError(f"the observer was built for {o_rate:g} Hz but the run's rate_hz is "
                        f"{rate_hz:g}; build it with ModeObserver(model, {rate_hz:g}, ...)")
    o_model = getattr(observer, "model", None)
    mech = getattr(reference, "mechanism", None)
    if o_model is not None and mech is not None and (
            type(o_model) is not type(mech) or o_model.n_dof != mech.n_dof):
        raise InputError(f"the observer's model is a {type(o_model).__name__} but the "
                        f"reference's mechanism is a {type(mech).__name__}; give the observer "
                        "the controller's model")
    est = getattr(controller, "estimator", None)
    follow = getattr(est, "name", None) == "dgm"
    if follow and getattr(controller, "_fast", None) is not None:
        raise InputError("with an observer, a controller with estimator='dgm' follows the "
                        "observer's branch, which its compiled backend cannot; build the "
                        "controller with backend='numpy' (or use estimator='desired')")
    feedback = follow or on_failed_crossing == "stop"
    if feedback and loop == "compiled":
        raise InputError(f"loop='compiled' cannot host an observer that acts on the run "
                        f"(on_failed_crossing={on_failed_crossing!r}, follow the dgm branch: "
                        f"{follow}); use loop='auto' or 'python'")
    return follow, feedback


def _simulate_python(plant, controller, reference, run, near_crossing_s, initial_state, progress,
                     observer=None, stop=False, follow=False):
    t, tab, sensor, lim = run["t"], run["table"], run["sensor"], run["lim"]
    N, n = t.size, plant.n_dof
    T = 1.0 / run["rate_hz"]
    kind = getattr(reference, "kind", "type2")
    indicator = plant.lpjts_indicator if kind == "lpjts" else plant.type2_indicator
    if initial_state is None:
        z = plant.initial_state(tab.x[0], tab.qa[0], qd=tab.qd[0] if tab.qd.size else None)
    else:
        z = np.asarray(initial_state, float)
    pj = plant.passive_joints(z)
    rec = empty_record(N, n, 0 if pj is None else len(pj[0]), len(plant.loop_drifts(z)))
    step_diag = getattr(controller, "step_diag", None)
    fast = getattr(controller, "_fast", None)
    if fast is not None:       # a compiled controller reads its samples from the same table
        fast.tabulate(tab, run["rate_hz"])
    watch = None
    if observer is not None:
        _observer_record(rec, N, n)
        watch = _Watch(observer, controller, reference, tab, lim, kind, stop, follow)
    controller.reset()
    status, hits, filled = "ok", [], 0
    prev_meas, prev_q_meas = None, None
    tau_prev = np.zeros(n)
    nq, nv, off, bound = run["nq"], run["nv"], run["offset"], run["divergence_bound"]
    for k in range(N):
        if not np.all(np.isfinite(z)):
            status = "plant_failure"
            break
        qa, qa_dot = plant.joints(z)
        rec["qa"][k], rec["qa_dot"][k] = qa, qa_dot
        rec["x"][k] = plant.platform(z)[0]
        rec["crossing_indicator"][k] = indicator(z)
        dr = plant.loop_drifts(z)
        rec["loop_drifts"][k] = dr
        rec["loop_drift"][k] = max(dr)
        if rec["qd"] is not None:
            rec["qd"][k] = plant.passive_joints(z)[0]
        # sensor: offset, noise, quantisation; velocity measured or differenced; delay
        q_m = sensor.quantise(qa + off + nq[k])
        if sensor.velocity == "difference":
            v_m = np.zeros(n) if prev_q_meas is None else (q_m - prev_q_meas) / T
        else:
            v_m = qa_dot + nv[k]
        prev_q_meas = q_m
        meas = (q_m, v_m)
        if sensor.delay:
            meas, prev_meas = (prev_meas if prev_meas is not None else meas), meas
        braking = False
        if watch is not None:
            braking = watch.observe(k, t[k], meas[0], meas[1], tau_prev, rec)
        if braking:
            tau_cmd = watch.brake(meas[0], meas[1])
        elif step_diag is not None:
            tau_cmd, d = step_diag(t[k], meas[0], meas[1], None if fast else tab.sample(k))
            rec["sigma"][k], rec["sigma_s"][k] = d.sigma, d.sigma_s
            rec["sigma_p"][k], rec["sigma_sp"][k] = d.sigma_p, d.sigma_sp
            rec["inv_kappa_A"][k], rec["inv_kappa_Jd"][k] = d.inv_kappa_A, d.inv_kappa_Jd
            rec["criterion_residual"][k] = d.criterion_residual
            rec["ctrl_flags"][k] = d.flags
            if np.size(d.x_est) == n:
                rec["x_est"][k] = d.x_est
            if watch is not None:
                watch.sigma = d.sigma_p if watch.kind == "lpjts" else d.sigma
        else:
            tau_cmd = np.asarray(controller.step(t[k], meas[0], meas[1]), float)
        rec["tau_cmd"][k] = tau_cmd
        tau = tau_cmd
        if lim is not None and np.any(np.abs(tau_cmd) > lim):
            tau = np.clip(tau_cmd, -lim, lim)
            hits.append({"t": float(t[k]), "joints": np.flatnonzero(np.abs(tau_cmd) > lim).tolist()})
        rec["tau"][k] = tau
        tau_prev = tau
        filled = k + 1
        if not braking and np.max(np.abs(tab.qa[k] - qa)) > bound:
            status = "diverged"
            break
        if k < N - 1:
            with np.errstate(all="ignore"):
                try:
                    z = plant.step(z, tau, T)
                except (np.linalg.LinAlgError, ArithmeticError, ValueError):
                    z = np.full_like(z, np.nan)   # the plant cannot go on: plant_failure
        if progress is not None and (k % max(1, N // 50) == 0 or k == N - 1):
            progress((k + 1) / N)
    extra = {"loop": "python", "backend": getattr(controller, "backend", "python")}
    if watch is not None:
        extra["observer"] = _describe(observer, stop, follow, "inline", watch.eps)
        if watch.stop is not None:
            rec["stop"] = watch.report(rec, filled, reference.mechanism, lim)
            status = "stopped"
    if status == "ok" and hits:
        status = "saturated"
    name = getattr(controller, "name", type(controller).__name__)
    return finish_result(name, status, filled, rec, hits, run, plant, reference, near_crossing_s,
                         extra)


def _zone_eps(controller, kind) -> float:
    """The controller's threshold of the singular zone (ε of eq. 39, ε_p of eq. 42 for an
    LPJTS reference; 0.1 for controllers without one)."""
    return float(getattr(controller, "eps_p" if kind == "lpjts" else "eps", 0.1))


def _describe(observer, stop, follow, how, zone_eps):
    d = observer.describe() if callable(getattr(observer, "describe", None)) else {}
    return {**d, "on_failed_crossing": "stop" if stop else "continue",
            "controller_follows_observer": bool(follow), "run": how, "zone_eps": zone_eps}


class _Watch:
    """The observer's part of the interpreted loop: feed it, record it, let the dgm
    estimator follow it, and, with ``stop``, brake in the observed branch (within the torque
    limit — the run's, or without one the largest torque applied so far) once it confidently
    contradicts the plan outside the planned singular zone (the controller's σ = 1) and the
    robot is clear of the singularity itself (σ = 1 at the observed branch) or has not left
    its neighbourhood for ``STOP_GRACE_S`` after the zone (braking a robot still next to
    the locus could carry it through; a late one may yet cross)."""

    def __init__(self, observer, controller, reference, tab, lim, kind, stop, follow):
        self.obs, self.ctrl, self.tab, self.lim = observer, controller, tab, lim
        self.kind, self.stop_on, self.follow = kind, stop, follow
        self.model = observer.model if hasattr(observer, "model") else reference.mechanism
        self.sigma = 1.0
        self.eps = _zone_eps(controller, kind)
        self.zone_end = None
        self.stop = None
        self.peak = None
        observer.reset()

    def observe(self, k, tk, q, v, tau_prev, rec):
        """Feed sample k; True when the robot is (now) being stopped."""
        d = self.obs.update(tk, q, v, tau_prev)
        _observer_store(rec, k, d)
        if self.stop is None:
            a = np.abs(tau_prev)
            self.peak = a if self.peak is None else np.maximum(self.peak, a)
        if self.follow:
            self.ctrl.estimator.follow(d)
        if self.sigma < 1.0:
            self.zone_end = float(tk)
        if self.stop is None and self.stop_on and d.decided and not (self.sigma < 1.0):
            ke = max(0, k - self.obs.D)
            late = self.zone_end is None or tk - self.zone_end >= STOP_GRACE_S - 1e-12
            if self.obs.contradicts(d, self.tab.x[ke],
                                    self.tab.qd[ke] if self.tab.qd.size else None,
                                    planned_mode=self.tab.planned_mode[ke]) and (
                    late or branch_sigma(self.model, d.x, q, d.qd, self.kind, self.eps) >= 1.0):
                brake_lim = (self.lim if self.lim is not None else
                             np.maximum(self.peak, 1e-3))
                self.stop = {"t": float(tk), "sample": int(k), "observed_mode": int(d.mode),
                             "planned_mode": int(self.tab.planned_mode[ke]),
                             "llr": float(d.llr), "held": bool(d.held), "x": d.x.copy(),
                             "qd": d.qd.copy(), "brake_effort_limit": np.asarray(brake_lim).tolist()}
                self.brake_lim = brake_lim
                self._x, self._qd = d.x.copy(), d.qd.copy()
        return self.stop is not None

    def brake(self, q, v):
        self._x, self._qd = branch_at(self.model, q, self._x, self._qd)
        gain = self.stop.setdefault("brake_gain", BRAKE_GAIN)
        return brake_torque(self.model, self._x, self._qd, q, v, gain, self.brake_lim)

    def report(self, rec, filled, mechanism, lim):
        """The stop's outcome: at rest, in the observed mode, within the limit."""
        return Metrics({**{k: (v.tolist() if isinstance(v, np.ndarray) else v)
                           for k, v in self.stop.items()},
                        **stop_outcome(rec, filled, self.stop["sample"], self.kind, self.model,
                                       self.brake_lim, self._x, self._qd, self.obs.T)})
