"""Batches of trials: N runs with per-trial plant parameters and sensor seeds in one call,
spread over the cores, returning one metrics row per trial.

Each trial is a pure function of its spec (plant parameters, random generator) and the
shared case (model, reference table, controller settings): the same specs give the same
rows whatever the number of workers. Runs on the compiled loop release the GIL, so the
workers are threads sharing the reference table.
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.core.grid import control_grid
from pkmcross.simulation import simulate

__all__ = ["TrialSpec", "run_batch", "default_workers"]


@dataclass
class TrialSpec:
    """One trial: its index, the plant's true parameters, its random generator (sensor
    noise) and plain-data info recorded with its row."""

    index: int
    params: object
    rng: np.random.Generator
    info: dict = field(default_factory=dict)


def default_workers() -> int:
    """One worker per core available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def run_batch(reference, specs, build_controller, build_plant, *, rate_hz: float,
              sensor=None, torque_limit=None, progress=None, workers: int | None = None,
              table=None, keep_results: bool = False):
    """Run every trial of ``specs`` and return their metrics dicts in spec order (and the
    Results with ``keep_results``).

    ``build_controller()`` makes a fresh controller (one is built first; if it has a
    ``copy()`` — offline tables, the LQR — the others are its copies; one per thread, reused
    for its trials: simulate resets it), ``build_plant(params)``
    the plant of a spec's true parameters; every trial runs at ``rate_hz`` with ``sensor``
    and the loop's ``torque_limit``. ``table`` is the reference tabulated on the control
    grid (made here when None) — shared by all trials; ``workers`` threads (default: one
    per core). :func:`pkmcross.experiments.cases.run_trials` builds them from a case.
    """
    specs = list(specs)
    if table is None:
        table = reference.tabulate(control_grid(reference, rate_hz))
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise InputError(f"workers must be >= 1, got {workers}")
    done = [0]
    # a controller with offline tables (the LQR) is built once and copied; each thread keeps
    # its own controller for all its trials (simulate resets it; the C step then keeps the
    # shared table loaded: a fresh controller per trial cost about 1 ms of a 25 ms trial)
    proto = build_controller()
    shared = callable(getattr(proto, "copy", None))
    local = threading.local()

    def one(spec):
        ctrl = getattr(local, "ctrl", None)
        if ctrl is None:
            ctrl = local.ctrl = proto.copy() if shared else build_controller()
        res = simulate(build_plant(spec.params), ctrl, reference, rate_hz=rate_hz,
                       sensor=sensor, torque_limit=torque_limit, rng=spec.rng, table=table)
        done[0] += 1
        if progress is not None:
            progress(done[0] / len(specs))
        return res if keep_results else res.metrics       # a row, not the whole record

    if workers == 1 or len(specs) <= 1:
        out = [one(s) for s in specs]
    else:
        pool = ThreadPoolExecutor(max_workers=workers)
        futures = [pool.submit(one, s) for s in specs]
        try:
            out = [f.result() for f in futures]
        except BaseException:             # Ctrl-C or an error: drop the trials not started
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown()
    if keep_results:
        return [r.metrics for r in out], out
    return out
