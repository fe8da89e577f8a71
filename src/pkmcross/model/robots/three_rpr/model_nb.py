"""Compiled twin of :class:`~pkmcross.model.ThreeRPR`: closures, Jacobians, dynamics,
IGM, leg angles, the type 2 indicator, and the DGM branch followed by Gauss–Newton
continuation from a prediction (what the encoder-only estimator needs).

Parameter vector ``p`` (29 values, SI): A1, A2, A3 (6), b2 (2), b3 (2), rho_min, rho_max,
m, c (2, the centre of mass used), Izz (about it), fs (3), fv (3), I_leg (3),
m_slider (3), L_c.
"""

from __future__ import annotations

import math

import numpy as np

from pkmcross.core.linalg_nb import kernel, lu_factor, lu_solve, pinv_from_svd, svd

__all__ = ["params", "N_PARAMS"]

N_PARAMS = 29
#: relative closure residual (|h_i|/ρ_i²) below which a reading Gauss–Newton cannot zero is
#: taken as noise next to the assembly (projected), above which it is a spurious minimum
NEAR_ASSEMBLY = 1e-4


def params(r) -> np.ndarray:
    return np.array([*np.asarray(r.base_points).ravel(), *r.b2, *r.b3, r.rho_min, r.rho_max,
                     r.m, *r._cm, r._Izz, *r.fs, *r.fv, *r.I_leg, *r.m_slider, r._Lc], dtype=float)


@kernel
def _geometry(p, x, e, rr):
    """e_i = p_i − A_i and r_i = R(φ) b_i, (3, 2) each."""
    c, s = math.cos(x[2]), math.sin(x[2])
    for i in range(3):
        if i == 0:
            bx, by = 0.0, 0.0
        else:
            bx, by = p[6 + 2 * (i - 1)], p[7 + 2 * (i - 1)]
        rr[i, 0] = c * bx - s * by
        rr[i, 1] = s * bx + c * by
        e[i, 0] = x[0] + rr[i, 0] - p[2 * i]
        e[i, 1] = x[1] + rr[i, 1] - p[2 * i + 1]


@kernel
def kin(p, x, qa, qd, xd, qad, qdd, A, B, Jx, Ja, Jd, b, d):
    """(ThreeRPR.kinematics) A, B, Jx, Ja, Jd, b, d."""
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    w = xd[2]
    for i in range(3):
        ex, ey = e[i, 0], e[i, 1]
        rx, ry = rr[i, 0], rr[i, 1]
        ct, st = math.cos(qd[i]), math.sin(qd[i])
        A[i, 0] = ex
        A[i, 1] = ey
        A[i, 2] = rx * ey - ry * ex
        for j in range(3):
            B[i, j] = 0.0
            Ja[i, j] = 0.0
            Jd[i, j] = 0.0
        B[i, i] = -qa[i]
        Jx[i, 0] = -st
        Jx[i, 1] = ct
        Jx[i, 2] = rx * ct + ry * st
        Jd[i, i] = ex * ct + ey * st
        edx = xd[0] - w * ry
        edy = xd[1] + w * rx
        b[i] = edx * edx + edy * edy - w * w * (ex * rx + ey * ry) - qad[i] * qad[i]
        d[i] = (-w * w * (-rx * st + ry * ct) - 2.0 * qdd[i] * (edx * ct + edy * st)
                - qdd[i] * qdd[i] * (-ex * st + ey * ct))


@kernel
def friction(p, qad, v_c, out):
    """fs·sign(ρ̇) (tanh(ρ̇/v_c) when v_c > 0) + fv·ρ̇ (ThreeRPR.friction)."""
    for i in range(3):
        w = qad[i]
        if v_c > 0.0:
            sh = math.tanh(w / v_c)
        else:
            sh = 1.0 if w > 0 else (-1.0 if w < 0 else 0.0)
        out[i] = p[16 + i] * sh + p[19 + i] * w


@kernel
def dyn(p, x, qa, qd, xd, qad, qdd, v_c, Ma, ca, Md, cd, Mx, cx):
    """(ThreeRPR.dynamics) the platform at B1, the legs' stators and sliders."""
    m = p[12]
    friction(p, qad, v_c, ca)
    for i in range(3):
        for j in range(6):
            Ma[i, j] = 0.0
            Md[i, j] = 0.0
        ms = p[25 + i]
        Ma[i, i] = ms
        ca[i] -= ms * qa[i] * qdd[i] * qdd[i]
        Md[i, 3 + i] = p[22 + i] + ms * qa[i] * qa[i]
        cd[i] = 2.0 * ms * qa[i] * qad[i] * qdd[i]
    c, s = math.cos(x[2]), math.sin(x[2])
    rcx = c * p[13] - s * p[14]
    rcy = s * p[13] + c * p[14]
    Ex, Ey = -rcy, rcx
    Mx[0, 0], Mx[0, 1], Mx[0, 2] = m, 0.0, m * Ex
    Mx[1, 0], Mx[1, 1], Mx[1, 2] = 0.0, m, m * Ey
    Mx[2, 0], Mx[2, 1] = m * Ex, m * Ey
    Mx[2, 2] = p[15] + m * (p[13] * p[13] + p[14] * p[14])
    w = xd[2]
    cx[0] = -m * w * w * rcx
    cx[1] = -m * w * w * rcy
    cx[2] = 0.0


@kernel
def igm(p, x, qa):
    """ρ_i = |e_i| (ThreeRPR.igm); False when a leg is out of its stroke."""
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    for i in range(3):
        rho = math.hypot(e[i, 0], e[i, 1])
        if rho < p[10] or rho > p[11]:
            return False
        qa[i] = rho
    return True


@kernel
def passive(p, x, qd):
    """θ_i = atan2 of e_i (ThreeRPR.passive)."""
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    for i in range(3):
        qd[i] = math.atan2(e[i, 1], e[i, 0])


@kernel
def type2_indicator(p, x):
    """det of A with its φ column over L_c, over the product of the row norms."""
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    M = np.empty((3, 3))
    prod = 1.0
    for i in range(3):
        M[i, 0] = e[i, 0]
        M[i, 1] = e[i, 1]
        M[i, 2] = (rr[i, 0] * e[i, 1] - rr[i, 1] * e[i, 0]) / p[28]
        prod *= math.sqrt(M[i, 0] ** 2 + M[i, 1] ** 2 + M[i, 2] ** 2)
    det = (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
           - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
           + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))
    return det / prod if prod > 0 else 0.0


@kernel
def lpjts_indicator(p, x, qd):
    """det J_d / Π|rows| = Π sign(e_i·u(θ_i)) (J_d is diagonal)."""
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    s = 1.0
    for i in range(3):
        v = e[i, 0] * math.cos(qd[i]) + e[i, 1] * math.sin(qd[i])
        s *= 1.0 if v > 0 else (-1.0 if v < 0 else 0.0)
    return s


@kernel
def closures(p, x, qa, qd, h, ha):
    """|e_i| − ρ_i and e_i·u⊥(θ_i) (ThreeRPR.closures)."""
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    for i in range(3):
        h[i] = math.hypot(e[i, 0], e[i, 1]) - qa[i]
        ha[i] = -e[i, 0] * math.sin(qd[i]) + e[i, 1] * math.cos(qd[i])


@kernel
def _residual(p, x, qa, h, A):
    """h_i = ½(|e_i|² − ρ_i²) and A = ∂h/∂x; returns Σ h_i²."""
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    f = 0.0
    for i in range(3):
        h[i] = 0.5 * (e[i, 0] ** 2 + e[i, 1] ** 2 - qa[i] ** 2)
        A[i, 0] = e[i, 0]
        A[i, 1] = e[i, 1]
        A[i, 2] = rr[i, 0] * e[i, 1] - rr[i, 1] * e[i, 0]
        f += h[i] * h[i]
    return f


@kernel
def _eliminant(p, qa, phi, X):
    """G(φ) = F·D² of ThreeRPR._elimination and B1's position X = N/D (when D ≠ 0)."""
    c, s = math.cos(phi), math.sin(phi)
    wx = np.empty(3)
    wy = np.empty(3)
    for i in range(3):
        if i == 0:
            bx, by = 0.0, 0.0
        else:
            bx, by = p[6 + 2 * (i - 1)], p[7 + 2 * (i - 1)]
        wx[i] = c * bx - s * by - p[2 * i]
        wy[i] = s * bx + c * by - p[2 * i + 1]
    M00, M01 = 2.0 * (wx[1] - wx[0]), 2.0 * (wy[1] - wy[0])
    M10, M11 = 2.0 * (wx[2] - wx[0]), 2.0 * (wy[2] - wy[0])
    w0 = wx[0] ** 2 + wy[0] ** 2
    k0 = qa[1] ** 2 - qa[0] ** 2 - (wx[1] ** 2 + wy[1] ** 2) + w0
    k1 = qa[2] ** 2 - qa[0] ** 2 - (wx[2] ** 2 + wy[2] ** 2) + w0
    D = M00 * M11 - M01 * M10
    N0 = k0 * M11 - k1 * M01
    N1 = M00 * k1 - M10 * k0
    Vx, Vy = N0 + D * wx[0], N1 + D * wy[0]
    if D != 0.0:
        X[0] = N0 / D
        X[1] = N1 / D
    return Vx * Vx + Vy * Vy - qa[0] ** 2 * D * D, D


@kernel
def branches(p, qa, out):
    """The real DGM solutions at qa found by scanning the eliminant G(φ) (ThreeRPR's
    dgm_branches finds them from its polynomial form): sign changes on 128 orientations,
    bisection, Cramer's rule, Gauss–Newton polish, duplicates merged. Writes up to six
    poses into out (6, 3); returns how many."""
    count = 0
    K = 128
    X = np.zeros(2)
    x = np.empty(3)
    h = np.empty(3)
    A = np.empty((3, 3))
    step = np.empty(3)
    piv = np.empty(3, np.int64)
    g_prev, _ = _eliminant(p, qa, -math.pi, X)
    for k in range(1, K + 1):
        phi_b = -math.pi + 2 * math.pi * k / K
        g_b, _ = _eliminant(p, qa, phi_b, X)
        if g_prev * g_b <= 0.0 and not (g_prev == 0.0 and k > 1):
            lo, hi, glo = phi_b - 2 * math.pi / K, phi_b, g_prev
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                gm, _ = _eliminant(p, qa, mid, X)
                if (gm <= 0.0) == (glo <= 0.0):
                    lo, glo = mid, gm
                else:
                    hi = mid
            phi = 0.5 * (lo + hi)
            _, D = _eliminant(p, qa, phi, X)
            if D != 0.0:
                x[0], x[1], x[2] = X[0], X[1], phi
                for _ in range(20):
                    _residual(p, x, qa, h, A)
                    LU = A.copy()
                    if not lu_factor(LU, piv):
                        break
                    for i in range(3):
                        step[i] = -h[i]
                    lu_solve(LU, piv, step)
                    for i in range(3):
                        x[i] += step[i]
                _residual(p, x, qa, h, A)
                ok = True
                for i in range(3):
                    if not (abs(h[i]) <= 1e-9 * qa[i] * qa[i]):
                        ok = False
                if ok:
                    x[2] = math.atan2(math.sin(x[2]), math.cos(x[2]))
                    dup = False
                    for j in range(count):
                        dd = (out[j, 0] - x[0]) ** 2 + (out[j, 1] - x[1]) ** 2 + \
                            (p[28] * math.atan2(math.sin(out[j, 2] - x[2]),
                                                math.cos(out[j, 2] - x[2]))) ** 2
                        if dd < 1e-16:
                            dup = True
                    if not dup and count < 6:
                        for i in range(3):
                            out[count, i] = x[i]
                        count += 1
        g_prev = g_b
    return count


@kernel
def dgm_consistent(p, qa, prev, x, q_used):
    """(ThreeRPR.dgm_consistent) The DGM branch reached from ``prev`` by Gauss–Newton
    continuation on the closures; when it stops short of an assembly: the local
    least-squares pose and its own leg lengths (status 1) if its relative residual is
    within NEAR_ASSEMBLY (a noisy reading next to a fold), else the real branch nearest
    ``prev`` (status 0), else the least-squares pose (status 1). Returns 0, 1, or 2 when
    the iteration leaves the finite numbers."""
    for i in range(3):
        x[i] = prev[i]
        q_used[i] = qa[i]
    h = np.empty(3)
    A = np.empty((3, 3))
    hn = np.empty(3)
    An = np.empty((3, 3))
    xn = np.empty(3)
    step = np.empty(3)
    U = np.empty((3, 3))
    sv = np.empty(3)
    V = np.empty((3, 3))
    P = np.empty((3, 3))
    piv = np.empty(3, np.int64)
    Lc = p[28]
    scale = p[11]                          # ThreeRPR._scale: max(|A_i|, |b_i|, rho_max)
    for i in range(10):
        scale = max(scale, abs(p[i]))
    f = _residual(p, x, qa, h, A)
    for _ in range(50):
        if f == 0.0:
            break
        LU = A.copy()
        if lu_factor(LU, piv):
            for i in range(3):
                step[i] = -h[i]
            lu_solve(LU, piv, step)
        else:
            svd(A, U, sv, V)
            pinv_from_svd(U, sv, V, 3 * 2.220446049250313e-16 * sv[0], P)
            for i in range(3):
                acc = 0.0
                for j in range(3):
                    acc -= P[i, j] * h[j]
                step[i] = acc
        t = 1.0
        accepted = False
        while t > 1e-6:
            for i in range(3):
                xn[i] = x[i] + t * step[i]
            fn = _residual(p, xn, qa, hn, An)
            if fn < f:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            break
        for i in range(3):
            x[i] = xn[i]
            h[i] = hn[i]
            for j in range(3):
                A[i, j] = An[i, j]
        f = fn
        nrm = math.sqrt(step[0] ** 2 + step[1] ** 2 + (Lc * step[2]) ** 2) * t
        if nrm < 1e-16 * scale:
            break
    for i in range(3):
        if not math.isfinite(x[i]):
            return 2
    worst = 0.0
    for i in range(3):
        worst = max(worst, abs(h[i]) / max(qa[i] * qa[i], 1e-300))
    if worst <= 1e-9:
        return 0
    if worst > NEAR_ASSEMBLY:
        # Gauss–Newton stopped at a local minimum that is no assembly: take the real branch
        # nearest the prediction, when there is one
        out = np.empty((6, 3))
        cnt = branches(p, qa, out)
        if cnt > 0:
            best, bj = 1e300, 0
            for j in range(cnt):
                dphi = math.atan2(math.sin(out[j, 2] - prev[2]), math.cos(out[j, 2] - prev[2]))
                dd = (out[j, 0] - prev[0]) ** 2 + (out[j, 1] - prev[1]) ** 2 + (Lc * dphi) ** 2
                if dd < best:
                    best, bj = dd, j
            for i in range(3):
                x[i] = out[bj, i]
            return 0
    e = np.empty((3, 2))
    rr = np.empty((3, 2))
    _geometry(p, x, e, rr)
    for i in range(3):
        q_used[i] = math.hypot(e[i, 0], e[i, 1])
    return 1
