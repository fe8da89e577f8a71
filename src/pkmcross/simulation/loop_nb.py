"""The closed loop compiled (numba): sensor, the controller's C step (called through its
address), actuator limit, divergence check and RK4 plant integration for every control
sample, in one call — the twin of :func:`pkmcross.simulation.loop._simulate_python`, step for
step, so that the same inputs (the same pre-drawn sensor noise) give the same run.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel
from pkmcross.deploy.call_nb import c_diagnostics, c_estimate, c_step
from pkmcross.model import forward_nb as PK

__all__ = ["run_loop", "STATUS", "R_SIGMA", "R_SIGMA_S", "R_SIGMA_P", "R_SIGMA_SP", "R_IKA",
           "R_IKJ", "R_CRIT", "R_FLAGS", "R_SIZE"]

#: status codes of :func:`run_loop`
STATUS = {0: "ok", 1: "diverged", 2: "plant_failure"}

#: the columns of the loop's diagnostics record ``r_diag``: σ, σ_s, σ_p, σ_sp, 1/κ(A),
#: 1/κ(J_d), criterion residual, flags (control.diagnostics' FLAG_* bits)
R_SIGMA, R_SIGMA_S, R_SIGMA_P, R_SIGMA_SP, R_IKA, R_IKJ, R_CRIT, R_FLAGS, R_SIZE = range(9)
#: control.diagnostics' FLAG_HELD, FLAG_ESTIMATE_PROJECTED, FLAG_TORQUE_LIMIT
_FL_HELD, _FL_ESTIMATE, _FL_LIMIT = 1, 2, 4
#: the C library's PKM_N_DIAG
_C_N_DIAG = 10


@kernel
def run_loop(tab, kind, pp, z0, t, sensor, offset, nq, nv, lim, bound, lpjts, n_loops, r_qa,
             r_qad, r_x, r_xest, r_taucmd, r_tau, r_diag, r_ind, r_drift, r_qd, r_hit, cfn):
    """Run the loop over the control instants ``t`` (N,). ``tab`` (N, ·): the C library's
    reference rows (deploy.file.table_rows), one per instant, passed to each step. ``sensor``:
    (quantisation step, velocity by differencing 0/1, delay 0/1, plant step dt, control
    period T). ``lim``: actuator limits (empty for none). ``cfn`` (int64 (4,)): the
    addresses of the C library's pkm_step_desired, pkm_diagnostics, pkm_estimate and the
    controller's handle. The rows' first n columns, the reference's qa, are what the
    divergence check compares the joints with. Records into the ``r_*`` arrays (``r_diag``: the R_* columns);
    returns (status, samples filled)."""
    N = t.shape[0]
    n = offset.shape[0]
    cdg = np.zeros(_C_N_DIAG)
    xe = np.zeros(n)
    xde = np.zeros(n)
    T = sensor[4]
    step = sensor[0]
    diff = sensor[1] != 0.0
    delay = sensor[2] != 0.0
    z = z0.copy()
    znew = np.empty(z.shape[0])
    qa = np.empty(n)
    qad = np.empty(n)
    x = np.empty(n)
    nd_rec = r_qd.shape[1]
    qd = np.empty(max(nd_rec, 1))
    drifts = np.zeros(max(n_loops, 2))
    q_m = np.empty(n)
    v_m = np.empty(n)
    prev_q = np.empty(n)
    have_prev_q = False
    prev_meas_q = np.empty(n)
    prev_meas_v = np.empty(n)
    have_prev_meas = False
    mq = np.empty(n)
    mv = np.empty(n)
    tau_cmd = np.empty(n)
    tau = np.empty(n)
    last_tau = np.zeros(n)
    dg = np.zeros(R_SIZE)
    status = 0
    filled = 0
    has_lim = lim.shape[0] > 0
    for k in range(N):
        finite = True
        for i in range(z.shape[0]):
            if not math.isfinite(z[i]):
                finite = False
        if not finite:
            status = 2
            break
        ind = PK.read(kind, pp, z, lpjts, qa, qad, x, qd, drifts)
        for i in range(n):
            r_qa[k, i] = qa[i]
            r_qad[k, i] = qad[i]
            r_x[k, i] = x[i]
        r_ind[k] = ind
        for j in range(n_loops):
            r_drift[k, j] = drifts[j]
        for j in range(nd_rec):
            r_qd[k, j] = qd[j]
        # sensor: offset, noise, quantisation; velocity measured or differenced; delay
        for i in range(n):
            qv = qa[i] + offset[i] + nq[k, i]
            q_m[i] = round(qv / step) * step if step > 0 else qv
        for i in range(n):
            if diff:
                v_m[i] = (q_m[i] - prev_q[i]) / T if have_prev_q else 0.0
            else:
                v_m[i] = qad[i] + nv[k, i]
            prev_q[i] = q_m[i]
        have_prev_q = True
        if delay:
            if have_prev_meas:
                for i in range(n):
                    mq[i], mv[i] = prev_meas_q[i], prev_meas_v[i]
            else:
                for i in range(n):
                    mq[i], mv[i] = q_m[i], v_m[i]
            for i in range(n):
                prev_meas_q[i], prev_meas_v[i] = q_m[i], v_m[i]
            have_prev_meas = True
        else:
            for i in range(n):
                mq[i], mv[i] = q_m[i], v_m[i]
        st = c_step(cfn[0], cfn[3], t[k], mq, mv, tab[k], tau_cmd)
        if st == 0:
            c_diagnostics(cfn[1], cfn[3], cdg)
            c_estimate(cfn[2], cfn[3], xe, xde)
            for j in range(6):
                dg[j] = cdg[j]                    # σ, σ_s, σ_p, σ_sp, 1/κ(A), 1/κ(J_d)
            dg[R_CRIT] = cdg[9]
            fl = int(cdg[7])
            dg[R_FLAGS] = (_FL_ESTIMATE if fl & 1 else 0) + (_FL_LIMIT if fl & 2 else 0)
            for i in range(n):
                last_tau[i] = tau_cmd[i]
        else:                                     # hold the previous torque, flagged
            for i in range(n):
                tau_cmd[i] = last_tau[i]
                xe[i] = np.nan
            for j in range(6):
                dg[j] = 1.0
            dg[R_CRIT] = 0.0
            dg[R_FLAGS] = _FL_HELD
        for i in range(n):
            r_taucmd[k, i] = tau_cmd[i]
        for j in range(r_diag.shape[1]):
            r_diag[k, j] = dg[j]
        for i in range(n):
            r_xest[k, i] = xe[i]
        for i in range(n):
            tau[i] = tau_cmd[i]
            if has_lim and abs(tau_cmd[i]) > lim[i]:
                tau[i] = min(lim[i], max(-lim[i], tau_cmd[i]))
                r_hit[k, i] = 1
            r_tau[k, i] = tau[i]
        filled = k + 1
        worst = 0.0
        for i in range(n):
            worst = max(worst, abs(tab[k, i] - qa[i]))
        if worst > bound:
            status = 1
            break
        if k < N - 1:
            PK.rk4(kind, pp, z, tau, T, sensor[3], znew)
            for i in range(z.shape[0]):
                z[i] = znew[i]
    return status, filled
