"""Small dense linear algebra for the compiled kernels (numba): LU with partial pivoting,
one-sided Jacobi SVD, pseudo-inverses, products.

The matrices of a control step are at most a few rows by a few columns; LAPACK's call
overhead dominates there, and these loops, compiled, cost tens of nanoseconds. Every
routine writes into caller-provided arrays, allocates nothing and takes its arrays
:func:`borrowed` (a call counts no references). Accuracy: partial-pivot
LU as LAPACK's getrf; one-sided Jacobi (Hestenes) is accurate to rounding in every
singular value and converges in one sweep for two columns. Tests hold each routine to
numpy.linalg on random and singular matrices.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from pkmcross.core.kernel_cache import ensure_consistent

ensure_consistent()

__all__ = ["kernel", "borrowed", "lu_factor", "lu_solve", "lu_solve_mat", "svd", "pinv_from_svd",
           "floored_inverse", "matmul", "matmul_tn", "matvec", "matvec_t"]

#: decorator of every compiled kernel: cached on disk, releases the GIL, numpy's error
#: model (division by zero gives inf/nan as numpy does, no exception checks)
kernel = nb.njit(cache=True, nogil=True, error_model="numpy")


@intrinsic
def borrowed(typingctx, arr):
    """The array ``arr`` without its reference count: the same data, shape and strides, no
    memory owner. For a kernel's own arguments, which its caller keeps alive for the whole
    call: every view of them and every call taking them then skips numba's atomic
    reference counting (NRT_incref/NRT_decref on a null owner return at once). numba
    counts a reference for each array argument of a kernel that is not inlined and for
    each view, and its pruning leaves many of them in long call chains: in the observer's
    (feed → step → … → the fits → the LU of each record) they cost more than the
    arithmetic. So the entry kernels (``observer_nb.feed``, ``step_packed``) and the
    kernels that take their callers' scratch arrays (this module's routines, the fits'
    helpers, the generated mechanism dispatch) start by borrowing their arrays. Never
    for an array the kernel allocates itself, returns or stores beyond the call."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        ary = context.make_array(arr)(context, builder, value=args[0])
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    return arr(arr), codegen



@kernel
def lu_factor(M, piv):
    """In-place LU of square M with partial pivoting (M = P L U); returns False when a
    pivot is exactly zero (the matrix is singular, as numpy.linalg.solve would raise)."""
    M, piv = borrowed(M), borrowed(piv)
    n = M.shape[0]
    ok = True
    for k in range(n):
        p = k
        best = abs(M[k, k])
        for i in range(k + 1, n):
            v = abs(M[i, k])
            if v > best:
                best, p = v, i
        piv[k] = p
        if p != k:
            for j in range(n):
                tmp = M[k, j]
                M[k, j] = M[p, j]
                M[p, j] = tmp
        if M[k, k] == 0.0:
            ok = False
            continue
        inv = 1.0 / M[k, k]
        for i in range(k + 1, n):
            f = M[i, k] * inv
            M[i, k] = f
            if f != 0.0:
                for j in range(k + 1, n):
                    M[i, j] -= f * M[k, j]
    return ok


@kernel
def lu_solve(LU, piv, b):
    """Solve in place with the factors of :func:`lu_factor` (b (n,) overwritten)."""
    LU, piv, b = borrowed(LU), borrowed(piv), borrowed(b)
    n = LU.shape[0]
    for k in range(n):
        p = piv[k]
        if p != k:
            tmp = b[k]
            b[k] = b[p]
            b[p] = tmp
    for i in range(n):
        s = b[i]
        for j in range(i):
            s -= LU[i, j] * b[j]
        b[i] = s
    for i in range(n - 1, -1, -1):
        s = b[i]
        for j in range(i + 1, n):
            s -= LU[i, j] * b[j]
        b[i] = s / LU[i, i]


@kernel
def lu_solve_mat(LU, piv, Bm):
    """Solve for every column of Bm (n, m) in place."""
    LU, piv, Bm = borrowed(LU), borrowed(piv), borrowed(Bm)
    n = LU.shape[0]
    m = Bm.shape[1]
    for k in range(n):
        p = piv[k]
        if p != k:
            for c in range(m):
                tmp = Bm[k, c]
                Bm[k, c] = Bm[p, c]
                Bm[p, c] = tmp
    for c in range(m):
        for i in range(n):
            s = Bm[i, c]
            for j in range(i):
                s -= LU[i, j] * Bm[j, c]
            Bm[i, c] = s
        for i in range(n - 1, -1, -1):
            s = Bm[i, c]
            for j in range(i + 1, n):
                s -= LU[i, j] * Bm[j, c]
            Bm[i, c] = s / LU[i, i]


@kernel
def svd(M, U, s, V):
    """Thin SVD of M (m, n), m ≥ n: M = U diag(s) Vᵀ with U (m, n), s (n,) decreasing,
    V (n, n), by one-sided Jacobi rotations on the columns."""
    M, U, s, V = borrowed(M), borrowed(U), borrowed(s), borrowed(V)
    m, n = M.shape
    for i in range(m):
        for j in range(n):
            U[i, j] = M[i, j]
    for i in range(n):
        for j in range(n):
            V[i, j] = 1.0 if i == j else 0.0
    eps = 2.220446049250313e-16
    for _sweep in range(60):
        rotated = False
        for p in range(n - 1):
            for q in range(p + 1, n):
                a = 0.0
                b = 0.0
                g = 0.0
                for i in range(m):
                    up = U[i, p]
                    uq = U[i, q]
                    a += up * up
                    b += uq * uq
                    g += up * uq
                if g == 0.0 or abs(g) <= eps * math.sqrt(a * b):
                    continue
                rotated = True
                zeta = (b - a) / (2.0 * g)
                t = (1.0 if zeta >= 0 else -1.0) / (abs(zeta) + math.sqrt(1.0 + zeta * zeta))
                c = 1.0 / math.sqrt(1.0 + t * t)
                sn = c * t
                for i in range(m):
                    up = U[i, p]
                    uq = U[i, q]
                    U[i, p] = c * up - sn * uq
                    U[i, q] = sn * up + c * uq
                for i in range(n):
                    vp = V[i, p]
                    vq = V[i, q]
                    V[i, p] = c * vp - sn * vq
                    V[i, q] = sn * vp + c * vq
        if not rotated:
            break
    for j in range(n):
        nrm = 0.0
        for i in range(m):
            nrm += U[i, j] * U[i, j]
        nrm = math.sqrt(nrm)
        s[j] = nrm
        if nrm > 0.0:
            for i in range(m):
                U[i, j] /= nrm
    _sort_svd(U, s, V)
    # columns of U for (numerically) zero singular values: U = M V / s is rounding noise
    # there; complete them as an orthonormal basis instead (exact for square M)
    tiny = 1e-13 * s[0] * m
    for j in range(n):
        if s[j] > tiny and s[0] > 0:
            continue
        best = -1.0
        for k in range(m):
            # residual of e_k against the columns before j
            r2 = 1.0
            for c in range(j):
                r2 -= U[k, c] * U[k, c]
            if r2 > best:
                best, kk = r2, k
        for i in range(m):
            U[i, j] = 1.0 if i == kk else 0.0
        for _ in range(2):
            for c in range(j):
                dot = 0.0
                for i in range(m):
                    dot += U[i, c] * U[i, j]
                for i in range(m):
                    U[i, j] -= dot * U[i, c]
        nrm = 0.0
        for i in range(m):
            nrm += U[i, j] * U[i, j]
        nrm = math.sqrt(nrm)
        for i in range(m):
            U[i, j] /= nrm


@kernel
def _sort_svd(U, s, V):
    """Sort singular values decreasing, permuting the columns of U and V (n ≤ 4)."""
    m, n = U.shape
    for j in range(n - 1):
        k = j
        for i in range(j + 1, n):
            if s[i] > s[k]:
                k = i
        if k != j:
            tmp = s[j]
            s[j] = s[k]
            s[k] = tmp
            for i in range(m):
                tmp = U[i, j]
                U[i, j] = U[i, k]
                U[i, k] = tmp
            for i in range(n):
                tmp = V[i, j]
                V[i, j] = V[i, k]
                V[i, k] = tmp


@kernel
def pinv_from_svd(U, s, V, cut, out):
    """Pseudo-inverse V diag(1/s) Uᵀ (n, m) keeping singular values > cut."""
    U, s, V, out = borrowed(U), borrowed(s), borrowed(V), borrowed(out)
    m, n = U.shape
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(n):
                if s[k] > cut:
                    acc += V[i, k] * U[j, k] / s[k]
            out[i, j] = acc


@kernel
def floored_inverse(U, s, V, rcond, out):
    """M⁻¹ from its SVD with singular values floored at rcond·s_max (finite everywhere)."""
    U, s, V, out = borrowed(U), borrowed(s), borrowed(V), borrowed(out)
    n = s.shape[0]
    floor = rcond * s[0] if s[0] > 0 else rcond
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                e = s[k] if s[k] > floor else floor
                if s[0] <= 0:
                    e = rcond
                acc += V[i, k] * U[j, k] / e
            out[i, j] = acc


@kernel
def matmul(A, B, out):
    """out = A @ B."""
    A, B, out = borrowed(A), borrowed(B), borrowed(out)
    m, k = A.shape
    n = B.shape[1]
    for i in range(m):
        for j in range(n):
            acc = 0.0
            for r in range(k):
                acc += A[i, r] * B[r, j]
            out[i, j] = acc


@kernel
def matmul_tn(A, B, out):
    """out = Aᵀ @ B."""
    A, B, out = borrowed(A), borrowed(B), borrowed(out)
    k, m = A.shape
    n = B.shape[1]
    for i in range(m):
        for j in range(n):
            acc = 0.0
            for r in range(k):
                acc += A[r, i] * B[r, j]
            out[i, j] = acc


@kernel
def matvec(A, x, out):
    """out = A @ x."""
    A, x, out = borrowed(A), borrowed(x), borrowed(out)
    m, k = A.shape
    for i in range(m):
        acc = 0.0
        for r in range(k):
            acc += A[i, r] * x[r]
        out[i] = acc


@kernel
def matvec_t(A, x, out):
    """out = Aᵀ @ x."""
    A, x, out = borrowed(A), borrowed(x), borrowed(out)
    k, m = A.shape
    for i in range(m):
        acc = 0.0
        for r in range(k):
            acc += A[r, i] * x[r]
        out[i] = acc


