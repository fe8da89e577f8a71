"""Compiled twins (numba) of the inverse dynamic models of :mod:`pkmcross.model.idm`, of
the DGM estimator and of one control step of each controller.

Every kernel mirrors the numpy function named in its docstring, operation for operation
where the numpy path allows it, with the small dense algebra of
:mod:`pkmcross.core.linalg_nb`; tests hold each to the numpy path on random,
exactly singular and reference states.

Layouts (flat float arrays):

* a *sample* ``des`` of the reference: x (n), ẋ (n), qa (n), q̇a (n), q̈a (n), qd (n_d),
  q̇d (n_d) — :func:`sample_size`;
* the *diagnostics* ``dg``: σ, σ_s, σ_p, σ_sp, 1/κ(A), 1/κ(J_d), criterion residual,
  flags, branch code, then x_est (n), ẋ_est (n), u (n) — :func:`diag_size`;
* the controller configuration: integers ``I`` and floats ``F`` built by
  :mod:`pkmcross.control.compiled` (offsets named by the ``I_*``/``F_*`` constants).
"""


from __future__ import annotations

import math

import numpy as np

from pkmcross.control.estimators_nb import dgm_estimate, est_size
from pkmcross.core.linalg_nb import kernel, svd
from pkmcross.model import mechanism_nb as mk
from pkmcross.model.idm_nb import (BR_CLASSICAL, BR_LQR, BR_PD, BR_TYPE2, D_BRANCH, D_CRIT,
                                   D_FLAGS, D_IKA, D_IKJ, D_SIGMA, D_SIGMA_P, D_SIGMA_S,
                                   D_SIGMA_SP, D_VEC, FL_ESTIMATE, FL_LIMIT, add_overconstraint,
                                   criterion_residual, diag_size, evaluate, inv_cond_sv,
                                   joint_space_classical, model_terms)

# ---- integer configuration I --------------------------------------------------------------
(I_KIND, I_MID, I_N, I_ND, I_EST, I_FORM, I_ROWSCALE, I_HAS_V, I_HAS_LIM, I_WEIGHTED,
 I_OFF_MP, I_NP, I_OFF_KP, I_OFF_KD, I_OFF_V, I_OFF_LIM, I_OFF_W, I_OFF_EST, I_SIZE) = range(19)
KIND_SINGULAR, KIND_CLASSICAL, KIND_PD, KIND_LQR = 0, 1, 2, 3
# ---- scalar floats at the start of F -------------------------------------------------------
F_EPS, F_EPS_S, F_EPS_P, F_EPS_SP, F_RCOND, F_RCOND_CLASSIC, F_EST_EPS, F_SCALARS = range(8)


@kernel
def lqr_width(n):
    """Columns of an LQR row: ū (n), K_c (n × 2n, row-major), z_c (2n), 1/κ(A) at t_k."""
    return 2 * n * n + 3 * n + 1


@kernel
def control_step(I, F, t, qa, qad, des, tabrow, use_tab, tau, dg, mh_out):
    """One step of the configured controller at time t with readings qa, q̇a and the
    reference sample ``des``; ``tabrow`` holds the tabulated model terms of this sample
    when ``use_tab`` (desired estimator). Writes τ and the diagnostics; returns 0, 1 when
    the input is not finite (nothing computed: the caller holds or raises), 2 when τ is
    not finite. With a non-empty ``mh_out`` (:func:`tab_width` values) the singular
    controller also writes its model terms there (tabulation along a reference)."""
    n = I[I_N]
    nd = I[I_ND]
    if not math.isfinite(t):
        return 1
    for i in range(n):
        if not (math.isfinite(qa[i]) and math.isfinite(qad[i])):
            return 1
    for i in range(dg.shape[0]):
        dg[i] = 0.0
    dg[D_SIGMA] = dg[D_SIGMA_S] = dg[D_SIGMA_P] = dg[D_SIGMA_SP] = 1.0
    dg[D_IKA] = dg[D_IKJ] = 1.0
    kind = I[I_KIND]
    if kind == KIND_LQR:
        return lqr_step(I, F, n, qa, qad, des, tabrow, use_tab, tau, dg)
    mid = I[I_MID]
    p = F[I[I_OFF_MP]:I[I_OFF_MP] + I[I_NP]]
    Kp = F[I[I_OFF_KP]:I[I_OFF_KP] + n * n].reshape((n, n))
    Kd = F[I[I_OFF_KD]:I[I_OFF_KD] + n * n].reshape((n, n))
    W = F[I[I_OFF_W]:I[I_OFF_W] + n]
    # desired sample: x, ẋ, qa, q̇a, q̈a, qd, q̇d
    u = np.empty(n)
    e_q = np.empty(n)
    e_v = np.empty(n)
    for i in range(n):
        e_q[i] = des[2 * n + i] - qa[i]
        e_v[i] = des[3 * n + i] - qad[i]
    for i in range(n):
        acc = des[4 * n + i]
        for j in range(n):
            acc += Kd[i, j] * e_v[j] + Kp[i, j] * e_q[j]
        u[i] = acc
    if kind == KIND_PD:
        ca = np.empty(n)
        Ma = np.empty((n, n + nd))
        Md = np.empty((nd, n + nd))
        cd = np.empty(nd)
        Mx = np.empty((n, n))
        cx = np.empty(n)
        mk.dyn(mid, p, des[0:n], des[2 * n:3 * n], des[5 * n:5 * n + nd], des[n:2 * n],
               des[3 * n:4 * n], des[5 * n + nd:5 * n + 2 * nd], 0.0, Ma, ca, Md, cd, Mx, cx)
        for i in range(n):
            acc = ca[i]
            for j in range(n):
                acc += Kp[i, j] * e_q[j] + Kd[i, j] * e_v[j]
            tau[i] = acc
            dg[D_VEC + i] = des[i]
            dg[D_VEC + n + i] = des[n + i]
            dg[D_VEC + 2 * n + i] = 0.0
        dg[D_BRANCH] = BR_PD
    else:
        x = np.empty(n)
        q = np.empty(n)
        qd = np.empty(nd)
        xd = np.empty(n)
        qdd = np.empty(nd)
        if I[I_EST] == 1:
            est = F[I[I_OFF_EST]:I[I_OFF_EST] + est_size(n, nd)]
            if dgm_estimate(mid, p, n, nd, W, F[F_EST_EPS], t, qa, qad, des, est, x, q, qd, xd,
                            qdd):
                dg[D_FLAGS] = FL_ESTIMATE
        else:
            for i in range(n):
                x[i] = des[i]
                xd[i] = des[n + i]
                q[i] = des[2 * n + i]
            for i in range(nd):
                qd[i] = des[5 * n + i]
                qdd[i] = des[5 * n + nd + i]
        M = np.empty((n, n))
        h = np.empty(n)
        if kind == KIND_CLASSICAL:
            A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx = evaluate(
                mid, p, n, nd, W, I[I_WEIGHTED], x, q, qd, xd, qad if I[I_EST] == 1 else des[3 * n:4 * n],
                qdd, 0.0)
            big = joint_space_classical(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx,
                                        F[F_RCOND_CLASSIC], M, h)
            U = np.empty((n, n))
            s = np.empty(n)
            V = np.empty((n, n))
            svd(A, U, s, V)
            dg[D_IKA] = inv_cond_sv(s)
            if nd > 0:
                Ud = np.empty((nd, nd))
                sd = np.empty(nd)
                Vd = np.empty((nd, nd))
                svd(Jd, Ud, sd, Vd)
                dg[D_IKJ] = inv_cond_sv(sd)
            dg[D_BRANCH] = BR_CLASSICAL
            for i in range(n):
                acc = h[i]
                for j in range(n):
                    acc += M[i, j] * u[j]
                tau[i] = min(big, max(-big, acc))
        else:
            if use_tab:
                # row: M (n²), h (n), W (n²), w0 (n), vn (n), σ, σ_s, σ_p, σ_sp, 1/κA, 1/κJ, branch
                o = 0
                for i in range(n):
                    for j in range(n):
                        M[i, j] = tabrow[o]
                        o += 1
                for i in range(n):
                    h[i] = tabrow[o]
                    o += 1
                Wm = tabrow[o:o + n * n].reshape((n, n))
                o += n * n
                w0 = tabrow[o:o + n]
                o += n
                vn = tabrow[o:o + n]
                o += n
                for k in range(7):
                    dg[k if k < 6 else D_BRANCH] = tabrow[o + k]
            else:
                Wm = np.zeros((n, n))
                w0 = np.zeros(n)
                vn = np.zeros(n)
                qa_dot_model = qad if I[I_EST] == 1 else des[3 * n:4 * n]
                pinv, JTt = model_terms(mid, p, n, nd, W, I[I_WEIGHTED], I[I_FORM],
                                        I[I_ROWSCALE], F[F_EPS], F[F_EPS_S], F[F_EPS_P],
                                        F[F_EPS_SP], F[F_RCOND], x, q, qd, xd, qa_dot_model, qdd,
                                        M, h, Wm, w0, vn, dg)
                if I[I_HAS_V]:
                    add_overconstraint(n, pinv, JTt, F[I[I_OFF_V]:I[I_OFF_V] + n], h)
            for i in range(n):
                acc = h[i]
                for j in range(n):
                    acc += M[i, j] * u[j]
                tau[i] = acc
            if dg[D_BRANCH] == BR_TYPE2:
                dg[D_CRIT] = criterion_residual(n, Wm, w0, vn, u)
            if mh_out.shape[0] > 0:
                write_terms(n, M, h, Wm, w0, vn, dg, mh_out)
        for i in range(n):
            dg[D_VEC + i] = x[i]
            dg[D_VEC + n + i] = xd[i]
            dg[D_VEC + 2 * n + i] = u[i]
    for i in range(n):
        if not math.isfinite(tau[i]):
            return 2
    clip_torque(I, F, n, tau, dg)
    return 0


@kernel
def clip_torque(I, F, n, tau, dg):
    """Saturate τ at the torque limit (when configured), flagging it."""
    if I[I_HAS_LIM]:
        lim = F[I[I_OFF_LIM]:I[I_OFF_LIM] + n]
        clipped = False
        for i in range(n):
            if tau[i] > lim[i]:
                tau[i] = lim[i]
                clipped = True
            elif tau[i] < -lim[i]:
                tau[i] = -lim[i]
                clipped = True
        if clipped:
            dg[D_FLAGS] = dg[D_FLAGS] + FL_LIMIT


@kernel
def lqr_step(I, F, n, qa, qad, des, row, use_tab, tau, dg):
    """The LQR's online law with the ``desired`` estimator, τ = ū_k − K_c,k ((qa, q̇a) − z_c,k)
    (:meth:`pkmcross.control.lqr.SingularityLQR.actuated_law`), from the row of sample k
    (:func:`lqr_width`). Returns 2 without a row (the tables are on a fixed grid)."""
    if not use_tab:
        return 2
    r = 2 * n
    ko = n
    zo = n + n * r
    for i in range(n):
        acc = row[i]
        for j in range(n):
            acc -= row[ko + i * r + j] * (qa[j] - row[zo + j])
            acc -= row[ko + i * r + n + j] * (qad[j] - row[zo + n + j])
        tau[i] = acc
        dg[D_VEC + i] = des[i]
        dg[D_VEC + n + i] = des[n + i]
        dg[D_VEC + 2 * n + i] = acc - row[i]
    dg[D_IKA] = row[zo + r]
    dg[D_BRANCH] = BR_LQR
    for i in range(n):
        if not math.isfinite(tau[i]):
            return 2
    clip_torque(I, F, n, tau, dg)
    return 0


@kernel
def write_terms(n, M, h, Wm, w0, vn, dg, row):
    """A tabulated row: M (n²), h (n), W (n²), w0 (n), v_n (n), σ, σ_s, σ_p, σ_sp, 1/κA,
    1/κJ, branch — what :func:`control_step` reads back with ``use_tab``."""
    o = 0
    for i in range(n):
        for j in range(n):
            row[o] = M[i, j]
            o += 1
    for i in range(n):
        row[o] = h[i]
        o += 1
    for i in range(n):
        for j in range(n):
            row[o] = Wm[i, j]
            o += 1
    for i in range(n):
        row[o] = w0[i]
        o += 1
    for i in range(n):
        row[o] = vn[i]
        o += 1
    for k in range(6):
        row[o + k] = dg[k]
    row[o + 6] = dg[D_BRANCH]


@kernel
def tabulate_terms(I, F, t, full, w):
    """Fill the model-term columns (``full[:, w:]``, :func:`tab_width`) of the reference
    rows ``full[:, :w]`` at instants ``t``, with the controller at zero tracking error (its
    terms depend on time only with the ``desired`` estimator). Returns the index of the
    first row whose model is not finite, or -1."""
    n = I[I_N]
    tau = np.empty(n)
    dg = np.zeros(diag_size(n))
    empty = np.zeros(0)
    for k in range(full.shape[0]):
        des = full[k, :w]
        qa = des[2 * n:3 * n].copy()
        qad = des[3 * n:4 * n].copy()
        # np.bool_: a literal False would compile a second specialization of control_step
        # (numba types constants as literals): 19 s more of a first run (issue 20)
        if control_step(I, F, t[k], qa, qad, des, empty, np.bool_(False), tau, dg,
                        full[k, w:]) != 0:
            return k
    return -1


@kernel
def tab_width(n):
    """Columns of a tabulated row (see :func:`tabulate_terms`)."""
    return 2 * n * n + 3 * n + 7


