"""Compiled twin (numba) of :func:`pkmcross.model.idm.joint_space_classical`: the classical
inverse dynamic model, eq. (12), with floored inverses — what the assembly-mode observer's
kernels (:mod:`pkmcross.observer.observer_nb`) predict with. The controllers' compiled step is
the C library's (:mod:`pkmcross.deploy`): the numba control laws it replaced were retired.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.linalg_nb import floored_inverse, kernel, matmul, matvec, svd

__all__ = ["joint_space_classical"]


# ---- eq. (12) ---------------------------------------------------------------------------
@kernel
def joint_space_classical(n, nd, A, B, Jx, Ja, Jd, b, d, Ma, ca, Md, cd, Mx, cx, rcond, M, h):
    """(idm.joint_space_classical) the classical model with floored inverses of A, J_d."""
    U = np.empty((n, n))
    s = np.empty(n)
    V = np.empty((n, n))
    svd(A, U, s, V)
    Ainv = np.empty((n, n))
    floored_inverse(U, s, V, rcond, Ainv)
    Jdinv = np.empty((nd, nd))
    if nd > 0:
        Ud = np.empty((nd, nd))
        sd = np.empty(nd)
        Vd = np.empty((nd, nd))
        svd(Jd, Ud, sd, Vd)
        floored_inverse(Ud, sd, Vd, rcond, Jdinv)
    Phi = np.empty((n, n))
    matmul(Ainv, B, Phi)
    phi = np.empty(n)
    matvec(Ainv, b, phi)
    Jda = np.empty((nd, n))
    matmul(Jx, Phi, Jda)
    nv = np.empty(nd)
    matvec(Jx, phi, nv)
    for r in range(nd):
        nv[r] -= d[r]
        for j in range(n):
            Jda[r, j] += Ja[r, j]
    J = np.zeros((n + nd, n))
    nvv = np.zeros(n + nd)
    for i in range(n):
        J[i, i] = 1.0
    for r in range(nd):
        for j in range(n):
            acc = 0.0
            for k in range(nd):
                acc += Jdinv[r, k] * Jda[k, j]
            J[n + r, j] = -acc
        acc = 0.0
        for k in range(nd):
            acc += Jdinv[r, k] * nv[k]
        nvv[n + r] = -acc
    MaJ = np.empty((n, n))
    matmul(Ma, J, MaJ)
    MdJ = np.empty((nd, n))
    matmul(Md, J, MdJ)
    GMdJ = np.empty((nd, n))            # Jd⁻ᵀ Md J
    for r in range(nd):
        for j in range(n):
            acc = 0.0
            for k in range(nd):
                acc += Jdinv[k, r] * MdJ[k, j]
            GMdJ[r, j] = acc
    tau_a0 = np.empty(n)
    matvec(Ma, nvv, tau_a0)
    for i in range(n):
        tau_a0[i] += ca[i]
    tau_d0 = np.empty(nd)
    matvec(Md, nvv, tau_d0)
    for r in range(nd):
        tau_d0[r] += cd[r]
    Gtd = np.empty(nd)
    for r in range(nd):
        acc = 0.0
        for k in range(nd):
            acc += Jdinv[k, r] * tau_d0[k]
        Gtd[r] = acc
    # inner = −Mx Φ + Jxᵀ G Md J;  inner0 = w_x0 + Jxᵀ G τ_d0 with w_x0 = −Mx φ + cx
    inner = np.empty((n, n))
    inner0 = np.empty(n)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc -= Mx[i, k] * Phi[k, j]
            for r in range(nd):
                acc += Jx[r, i] * GMdJ[r, j]
            inner[i, j] = acc
        acc = cx[i]
        for k in range(n):
            acc -= Mx[i, k] * phi[k]
        for r in range(nd):
            acc += Jx[r, i] * Gtd[r]
        inner0[i] = acc
    big = 1.7976931348623157e308 / 1e10
    for i in range(n):
        for j in range(n):
            acc = MaJ[i, j]
            for r in range(nd):
                acc -= Ja[r, i] * GMdJ[r, j]
            for k in range(n):
                acc -= Phi[k, i] * inner[k, j]          # BᵀA⁻ᵀ = (A⁻¹B)ᵀ = Φᵀ
            M[i, j] = acc
        acc = tau_a0[i]
        for r in range(nd):
            acc -= Ja[r, i] * Gtd[r]
        for k in range(n):
            acc -= Phi[k, i] * inner0[k]
        h[i] = acc
    return big
