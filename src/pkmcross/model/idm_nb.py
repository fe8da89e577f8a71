"""Compiled twin (numba) of :func:`pkmcross.model.idm.joint_space_classical`: the classical
inverse dynamic model, eq. (12), with floored inverses — what the assembly-mode observer's
kernels (:mod:`pkmcross.observer.observer_nb`) predict with, in two parts: the kinematics'
(:func:`classical_factors`, once per state) and the dynamics' (:func:`classical_apply`,
linear in them: once per parameter copy). The controllers' compiled step is the C library's
(:mod:`pkmcross.deploy`): the numba control laws it replaced were retired.
"""

from __future__ import annotations

import numpy as np

from pkmcross.core.linalg_nb import borrowed, floored_inverse, kernel, matmul, matvec, svd

__all__ = ["classical_factors", "classical_apply"]


# ---- eq. (12) ---------------------------------------------------------------------------
@kernel
def classical_factors(n, nd, A, B, Jx, Ja, Jd, b, d, rcond, Phi, phi, Jdinv, J, nvv, C):
    """The part of the classical model that depends on the kinematics only, shared by every
    set of dynamic parameters at one state: Φ = A⁻¹B, φ = A⁻¹b, J_d⁻¹ (floored inverses) and
    J, nvv (the passive rates J q̇a + nvv; both zeroed by the caller), and
    C = (J_a + J_x Φ)ᵀ J_d⁻ᵀ (n, nd): what :func:`classical_apply` needs of the kinematics."""
    A, B, Jx, Ja, Jd = borrowed(A), borrowed(B), borrowed(Jx), borrowed(Ja), borrowed(Jd)
    b, d, Phi, phi, Jdinv = borrowed(b), borrowed(d), borrowed(Phi), borrowed(phi), borrowed(Jdinv)
    J, nvv, C = borrowed(J), borrowed(nvv), borrowed(C)
    U = np.empty((n, n))
    s = np.empty(n)
    V = np.empty((n, n))
    svd(A, U, s, V)
    Ainv = np.empty((n, n))
    floored_inverse(U, s, V, rcond, Ainv)
    if nd > 0:
        Ud = np.empty((nd, nd))
        sd = np.empty(nd)
        Vd = np.empty((nd, nd))
        svd(Jd, Ud, sd, Vd)
        floored_inverse(Ud, sd, Vd, rcond, Jdinv)
    matmul(Ainv, B, Phi)
    matvec(Ainv, b, phi)
    Jda = np.empty((nd, n))
    matmul(Jx, Phi, Jda)
    nv = np.empty(nd)
    matvec(Jx, phi, nv)
    for r in range(nd):
        nv[r] -= d[r]
        for j in range(n):
            Jda[r, j] += Ja[r, j]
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
    # C = (Ja + Jx Φ)ᵀ Jd⁻ᵀ, i.e. C[i, r] = Σ_k (Ja + Jx Φ)[k, i] Jd⁻¹[r, k]
    for i in range(n):
        for r in range(nd):
            acc = 0.0
            for k in range(nd):
                g = Ja[k, i]
                for j in range(n):
                    g += Jx[k, j] * Phi[j, i]
                acc += g * Jdinv[r, k]
            C[i, r] = acc


@kernel
def classical_apply(n, nd, Phi, phi, J, nvv, C, Ma, ca, Md, cd, Mx, cx, M, h):
    """The classical model's M, h at one state from :func:`classical_factors` and the
    dynamics (Ma, ca, Md, cd, Mx, cx) of one set of parameters, in the form linear in them:

        M = Ma J + Φᵀ Mx Φ − C Md J,    h = Ma nvv + ca − Φᵀ (cx − Mx φ) − C (Md nvv + cd)

    (eq. 12 with the passive rates of J, nvv; no allocation: it runs once per parameter
    copy in the observer)."""
    Phi, phi, J, nvv, C = borrowed(Phi), borrowed(phi), borrowed(J), borrowed(nvv), borrowed(C)
    Ma, ca, Md, cd, Mx = borrowed(Ma), borrowed(ca), borrowed(Md), borrowed(cd), borrowed(Mx)
    cx, M, h = borrowed(cx), borrowed(M), borrowed(h)
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n + nd):
                acc += Ma[i, k] * J[k, j]
            for k in range(n):
                mp = 0.0
                for l in range(n):
                    mp += Mx[k, l] * Phi[l, j]
                acc += Phi[k, i] * mp
            for r in range(nd):
                mdj = 0.0
                for k in range(n + nd):
                    mdj += Md[r, k] * J[k, j]
                acc -= C[i, r] * mdj
            M[i, j] = acc
        acc = ca[i]
        for k in range(n + nd):
            acc += Ma[i, k] * nvv[k]
        for k in range(n):
            w = cx[k]
            for l in range(n):
                w -= Mx[k, l] * phi[l]
            acc -= Phi[k, i] * w
        for r in range(nd):
            w = cd[r]
            for k in range(n + nd):
                w += Md[r, k] * nvv[k]
            acc -= C[i, r] * w
        h[i] = acc
