"""The compiled closed loop: :func:`pkmcross.simulation.simulate` runs here when the plant
has a compiled twin and the controller runs the C library's step (``backend="c"``, the
default where it can; called from the loop through its address). Same inputs, same record,
same Result as the interpreted loop (tests hold the two together on the same seeds)."""

from __future__ import annotations

import numpy as np

from pkmcross.core.errors import InputError
from pkmcross.deploy import file as DF
from pkmcross.deploy.call_nb import addresses
from pkmcross.simulation import loop_nb as SK
from pkmcross.simulation.record import empty_record, finish_result

__all__ = ["can_run", "simulate_compiled"]


def _compiled_controller(controller):
    return getattr(controller, "_fast", None)


def can_run(plant, controller) -> bool:
    """Whether both the plant and the controller have compiled twins."""
    return _compiled_controller(controller) is not None and plant.compiled() is not None


def _c_calls(cc):
    """cfn of a controller's C step (deploy.backend.CStep) for the loop kernel: the library's
    function addresses with the controller's handle."""
    fs, fd, fe = addresses(cc.lib.lib)
    return np.array([fs, fd, fe, cc.c._h.value], np.int64)


def simulate_compiled(plant, controller, reference, run, near_crossing_s, initial_state, progress):
    """Run the closed loop in the compiled kernels (called by
    :func:`~pkmcross.simulation.loop.simulate`, which checks the inputs and builds ``run``:
    the control grid, the tabulated reference and the rate); returns the same
    :class:`~pkmcross.simulation.result.Result` as the interpreted loop.

    Raises ``InputError`` when the plant or the controller has no compiled twin."""
    cc = _compiled_controller(controller)
    spec = plant.compiled()
    if cc is None or spec is None:
        raise InputError("loop='compiled' needs a plant and a controller with compiled twins "
                        f"(got {type(plant).__name__}, {type(controller).__name__} with backend "
                        f"{getattr(controller, 'backend', None)!r})")
    kind, pp = spec
    t, tab = run["t"], run["table"]
    N, n = t.size, plant.n_dof
    controller.reset()
    cc.tabulate(tab, run["rate_hz"])            # the C table (the grid's steps pass their row)
    cc.reset()
    rows = np.ascontiguousarray(DF.table_rows(tab), dtype=float)
    cfn = _c_calls(cc)
    if initial_state is None:
        z = plant.initial_state(tab.x[0], tab.qa[0], qd=tab.qd[0] if tab.qd.size else None)
    else:
        z = np.asarray(initial_state, float)
    z = np.ascontiguousarray(z, dtype=float)
    pj = plant.passive_joints(z)
    n_d = 0 if pj is None else len(pj[0])
    n_loops = len(plant.loop_drifts(z))
    rec = empty_record(N, n, n_d, n_loops)
    diag = np.full((N, SK.R_SIZE), np.nan)
    hit = np.zeros((N, n), np.int64)
    qd_rec = rec["qd"] if rec["qd"] is not None else np.zeros((N, 0))
    sensor = run["sensor"]
    sv = np.array([sensor.step, 1.0 if sensor.velocity == "difference" else 0.0,
                   1.0 if sensor.delay else 0.0, plant.dt, 1.0 / run["rate_hz"]])
    lim = np.zeros(0) if run["lim"] is None else run["lim"]
    kind_l = getattr(reference, "kind", "type2") == "lpjts"
    if progress is not None:
        progress(0.0)
    status, filled = SK.run_loop(rows, kind, pp, z, t, sv,
                                 np.ascontiguousarray(run["offset"], dtype=float), run["nq"],
                                 run["nv"], lim, run["divergence_bound"], kind_l, n_loops,
                                 rec["qa"], rec["qa_dot"], rec["x"], rec["x_est"], rec["tau_cmd"],
                                 rec["tau"], diag, rec["crossing_indicator"], rec["loop_drifts"],
                                 qd_rec, hit, cfn)
    if progress is not None:
        progress(1.0)
    f = filled
    for name, j in (("sigma", SK.R_SIGMA), ("sigma_s", SK.R_SIGMA_S), ("sigma_p", SK.R_SIGMA_P),
                    ("sigma_sp", SK.R_SIGMA_SP), ("inv_kappa_A", SK.R_IKA),
                    ("inv_kappa_Jd", SK.R_IKJ), ("criterion_residual", SK.R_CRIT),
                    ("ctrl_flags", SK.R_FLAGS)):
        rec[name][:f] = diag[:f, j]
    rec["loop_drift"][:f] = np.max(rec["loop_drifts"][:f], axis=1)
    hits = [{"t": float(t[k]), "joints": np.flatnonzero(hit[k]).tolist()}
            for k in np.flatnonzero(hit[:f].any(axis=1))]
    status = SK.STATUS[int(status)]
    if status == "ok" and hits:
        status = "saturated"
    name = getattr(controller, "name", type(controller).__name__)
    return finish_result(name, status, f, rec, hits, run, plant, reference, near_crossing_s,
                         {"loop": "compiled", "backend": "c"})
