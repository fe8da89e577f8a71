"""The closed loop compiled (numba): sensor, control step, actuator limit, divergence check
and RK4 plant integration for every control sample, in one call — the twin of
:func:`pkmcross.simulation.loop._simulate_python`, step for step, so that the same inputs
(the same pre-drawn sensor noise) give the same run.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.control import controllers_nb as CK
from pkmcross.core.linalg_nb import kernel
from pkmcross.deploy.call_nb import c_diagnostics, c_estimate, c_step
from pkmcross.model import forward_nb as PK
from pkmcross.model import idm_nb as IK

__all__ = ["run_loop", "STATUS"]

#: status codes of :func:`run_loop`
STATUS = {0: "ok", 1: "diverged", 2: "plant_failure"}


#: pkm_diagnostics' branch codes (deploy.backend.BRANCH_NAMES) → the kernels' (idm_nb.BR_*)
_C_BRANCH = (IK.BR_TYPE2, IK.BR_LPJTS, IK.BR_CLASSICAL, IK.BR_PD, IK.BR_HOLD, IK.BR_LQR)
#: the C library's PKM_N_DIAG
_C_N_DIAG = 10


@kernel
def run_loop(I, F, tab, width, use_tab, kind, pp, z0, t, sensor, offset, nq, nv, lim, bound,
             lpjts, n_loops, r_qa, r_qad, r_x, r_xest, r_taucmd, r_tau, r_diag, r_ind, r_drift,
             r_qd, r_hit, cfn, qcol):
    """Run the loop over the control instants ``t`` (N,). ``tab`` (N, ·): the reference
    samples (``width`` columns) and, with ``use_tab``, the tabulated model terms. ``sensor``:
    (quantisation step, velocity by differencing 0/1, delay 0/1, plant step dt, control
    period T). ``lim``: actuator limits
    (empty for none). Records into the ``r_*`` arrays; returns (status, samples filled).

    ``cfn`` (int64 (4,)): zeros for the numba controller kernels (``I``, ``F``); else the
    addresses of the C library's pkm_step_desired, pkm_diagnostics, pkm_estimate and the
    controller's handle — the C step then runs each sample (``tab``: the C library's reference
    rows, deploy.file.table_rows), its diagnostics recorded in the kernels' layout. ``qcol``:
    the column of the reference's qa in ``tab`` (the divergence check)."""
    N = t.shape[0]
    n = offset.shape[0]
    use_c = cfn[0] != 0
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
    dg = np.zeros(CK.diag_size(n))
    no_out = np.zeros(0)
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
        if use_c:
            st = c_step(cfn[0], cfn[3], t[k], mq, mv, tab[k], tau_cmd)
            if st == 0:
                c_diagnostics(cfn[1], cfn[3], cdg)
                c_estimate(cfn[2], cfn[3], xe, xde)
                for j in range(6):
                    dg[j] = cdg[j]                    # σ, σ_s, σ_p, σ_sp, 1/κ(A), 1/κ(Jd)
                dg[CK.D_CRIT] = cdg[9]
                fl = int(cdg[7])
                dg[CK.D_FLAGS] = ((IK.FL_ESTIMATE if fl & 1 else 0)
                                  + (IK.FL_LIMIT if fl & 2 else 0))
                dg[CK.D_BRANCH] = _C_BRANCH[int(cdg[6])]
                for i in range(n):
                    dg[CK.D_VEC + i] = xe[i]
                    dg[CK.D_VEC + n + i] = xde[i]
                    dg[CK.D_VEC + 2 * n + i] = 0.0
        else:
            st = CK.control_step(I, F, t[k], mq, mv, tab[k, 0:width], tab[k, width:], use_tab,
                                 tau_cmd, dg, no_out)
        if st != 0:                                  # hold the previous torque, flagged
            for i in range(n):
                tau_cmd[i] = last_tau[i]
            for i in range(dg.shape[0]):
                dg[i] = 0.0
            for j in (CK.D_SIGMA, CK.D_SIGMA_S, CK.D_SIGMA_P, CK.D_SIGMA_SP, CK.D_IKA, CK.D_IKJ):
                dg[j] = 1.0
            for i in range(n):
                dg[CK.D_VEC + i] = np.nan
            dg[CK.D_FLAGS] = IK.FL_HELD
        else:
            for i in range(n):
                last_tau[i] = tau_cmd[i]
        for i in range(n):
            r_taucmd[k, i] = tau_cmd[i]
        for j in range(r_diag.shape[1]):
            r_diag[k, j] = dg[j]
        for i in range(n):
            r_xest[k, i] = dg[CK.D_VEC + i]
        for i in range(n):
            tau[i] = tau_cmd[i]
            if has_lim and abs(tau_cmd[i]) > lim[i]:
                tau[i] = min(lim[i], max(-lim[i], tau_cmd[i]))
                r_hit[k, i] = 1
            r_tau[k, i] = tau[i]
        filled = k + 1
        worst = 0.0
        for i in range(n):
            worst = max(worst, abs(tab[k, qcol + i] - qa[i]))
        if worst > bound:
            status = 1
            break
        if k < N - 1:
            PK.rk4(kind, pp, z, tau, T, sensor[3], znew)
            for i in range(z.shape[0]):
                z[i] = znew[i]
    return status, filled
