/* pkm_linalg.c: see pkm_linalg.h. */
#include <math.h>
#include <string.h>
#include "pkm_linalg.h"

void pkm_mm(int m, int k, int n, const double *A, const double *B, double *C) {
    for (int i = 0; i < m; i++)
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) s += A[i * k + l] * B[l * n + j];
            C[i * n + j] = s;
        }
}

void pkm_mtm(int m, int k, int n, const double *A, const double *B, double *C) {
    for (int i = 0; i < m; i++)
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int l = 0; l < k; l++) s += A[l * m + i] * B[l * n + j];
            C[i * n + j] = s;
        }
}

void pkm_mv(int m, int n, const double *A, const double *x, double *y) {
    for (int i = 0; i < m; i++) {
        double s = 0.0;
        for (int j = 0; j < n; j++) s += A[i * n + j] * x[j];
        y[i] = s;
    }
}

void pkm_mtv(int m, int n, const double *A, const double *x, double *y) {
    for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int i = 0; i < m; i++) s += A[i * n + j] * x[i];
        y[j] = s;
    }
}

void pkm_transpose(int m, int n, const double *A, double *B) {
    for (int i = 0; i < m; i++)
        for (int j = 0; j < n; j++) B[j * m + i] = A[i * n + j];
}

int pkm_solve(int n, const double *A, int nrhs, const double *B, double *X) {
    double L[PKM_LA_MAX * PKM_LA_MAX];
    memcpy(L, A, sizeof(double) * (size_t)(n * n));
    memcpy(X, B, sizeof(double) * (size_t)(n * nrhs));
    for (int c = 0; c < n; c++) {
        int p = c;
        double best = fabs(L[c * n + c]);
        for (int r = c + 1; r < n; r++)
            if (fabs(L[r * n + c]) > best) { best = fabs(L[r * n + c]); p = r; }
        if (best == 0.0) return 1;
        if (p != c) {
            for (int j = 0; j < n; j++) { double t = L[c * n + j]; L[c * n + j] = L[p * n + j]; L[p * n + j] = t; }
            for (int j = 0; j < nrhs; j++) { double t = X[c * nrhs + j]; X[c * nrhs + j] = X[p * nrhs + j]; X[p * nrhs + j] = t; }
        }
        for (int r = c + 1; r < n; r++) {
            double f = L[r * n + c] / L[c * n + c];
            L[r * n + c] = f;
            for (int j = c + 1; j < n; j++) L[r * n + j] -= f * L[c * n + j];
            for (int j = 0; j < nrhs; j++) X[r * nrhs + j] -= f * X[c * nrhs + j];
        }
    }
    for (int c = n - 1; c >= 0; c--)
        for (int j = 0; j < nrhs; j++) {
            double s = X[c * nrhs + j];
            for (int l = c + 1; l < n; l++) s -= L[c * n + l] * X[l * nrhs + j];
            X[c * nrhs + j] = s / L[c * n + c];
        }
    return 0;
}

/* v -= its projection on the first j columns of U (m, n), twice; returns |v|^2 */
static double gram_schmidt(int m, int n, int j, const double *U, double *v) {
    for (int rep = 0; rep < 2; rep++)
        for (int l = 0; l < j; l++) {
            double d = 0.0;
            for (int i = 0; i < m; i++) d += U[i * n + l] * v[i];
            for (int i = 0; i < m; i++) v[i] -= d * U[i * n + l];
        }
    double s = 0.0;
    for (int i = 0; i < m; i++) s += v[i] * v[i];
    return s;
}

void pkm_svd(int m, int n, const double *A, double *U, double *e, double *V) {
    /* one-sided Jacobi (Hestenes): rotate column pairs of U = A until orthogonal,
       accumulating the rotations in V; e_j = |U_j|. Converges quadratically; 30 sweeps
       are far more than 2x2..5x4 matrices need (they converge in 4-6). */
    memcpy(U, A, sizeof(double) * (size_t)(m * n));
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) V[i * n + j] = (i == j) ? 1.0 : 0.0;
    for (int sweep = 0; sweep < 30; sweep++) {
        int rotated = 0;
        for (int p = 0; p < n - 1; p++)
            for (int q = p + 1; q < n; q++) {
                double a = 0.0, b = 0.0, g = 0.0;
                for (int i = 0; i < m; i++) {
                    double up = U[i * n + p], uq = U[i * n + q];
                    a += up * up; b += uq * uq; g += up * uq;
                }
                if (g == 0.0 || fabs(g) <= 2.220446049250313e-16 * sqrt(a * b)) continue;
                rotated = 1;
                double zeta = (b - a) / (2.0 * g);
                double t = (zeta >= 0 ? 1.0 : -1.0) / (fabs(zeta) + sqrt(1.0 + zeta * zeta));
                double c = 1.0 / sqrt(1.0 + t * t), s = c * t;
                for (int i = 0; i < m; i++) {
                    double up = U[i * n + p], uq = U[i * n + q];
                    U[i * n + p] = c * up - s * uq;
                    U[i * n + q] = s * up + c * uq;
                }
                for (int i = 0; i < n; i++) {
                    double vp = V[i * n + p], vq = V[i * n + q];
                    V[i * n + p] = c * vp - s * vq;
                    V[i * n + q] = s * vp + c * vq;
                }
            }
        if (!rotated) break;
    }
    for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int i = 0; i < m; i++) s += U[i * n + j] * U[i * n + j];
        e[j] = sqrt(s);
    }
    /* sort decreasing (selection sort on n <= PKM_LA_MAX columns) */
    for (int j = 0; j < n - 1; j++) {
        int best = j;
        for (int l = j + 1; l < n; l++) if (e[l] > e[best]) best = l;
        if (best != j) {
            double t = e[j]; e[j] = e[best]; e[best] = t;
            for (int i = 0; i < m; i++) { t = U[i * n + j]; U[i * n + j] = U[i * n + best]; U[i * n + best] = t; }
            for (int i = 0; i < n; i++) { t = V[i * n + j]; V[i * n + j] = V[i * n + best]; V[i * n + best] = t; }
        }
    }
    /* U_j = A v_j / e_j; for a singular value at rounding level (e_j <= m eps e_0) that
       direction is noise: it is made orthogonal to U_0..U_j-1 (Gram-Schmidt) and, when little
       is left of it, replaced by the canonical vector with the largest such residual, so that
       U is orthonormal like LAPACK's */
    double tiny = (double)m * 2.220446049250313e-16 * e[0];
    for (int j = 0; j < n; j++) {
        if (e[j] > tiny) {
            for (int i = 0; i < m; i++) U[i * n + j] /= e[j];
            continue;
        }
        double col[PKM_LA_MAX], best[PKM_LA_MAX], before = 0.0, after, bn = -1.0, cmax = 0.0;
        /* scaled to a largest entry of 1 first: a column at 1e-162 would square to denormals
           (and its residual to 0), which left U_j zero at an exactly singular A */
        for (int i = 0; i < m; i++) if (fabs(U[i * n + j]) > cmax) cmax = fabs(U[i * n + j]);
        for (int i = 0; i < m; i++) {
            col[i] = cmax > 0.0 ? U[i * n + j] / cmax : 0.0;
            before += col[i] * col[i];
        }
        after = gram_schmidt(m, n, j, U, col);
        if (!(before > 0.0) || after < 0.25 * before) {
            for (int c = 0; c < m; c++) {
                double v[PKM_LA_MAX];
                for (int i = 0; i < m; i++) v[i] = (i == c) ? 1.0 : 0.0;
                double r = gram_schmidt(m, n, j, U, v);
                if (r > bn) { bn = r; memcpy(best, v, sizeof(double) * (size_t)m); }
            }
            memcpy(col, best, sizeof(double) * (size_t)m);
            after = bn;
        }
        double nrm = sqrt(after);
        for (int i = 0; i < m; i++) U[i * n + j] = nrm > 0.0 ? col[i] / nrm : 0.0;
    }
}

void pkm_pinv(int m, int n, const double *A, double rcond, double *P) {
    double U[PKM_LA_MAX * PKM_LA_MAX], e[PKM_LA_MAX], V[PKM_LA_MAX * PKM_LA_MAX];
    pkm_svd(m, n, A, U, e, V);
    double cut = rcond * e[0];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < m; j++) {
            double s = 0.0;
            for (int l = 0; l < n; l++)
                if (e[l] > cut) s += V[i * n + l] * U[j * n + l] / e[l];
            P[i * m + j] = s;
        }
}

void pkm_floored_inverse(int n, const double *A, double rcond, double *Ai) {
    double U[PKM_LA_MAX * PKM_LA_MAX], e[PKM_LA_MAX], V[PKM_LA_MAX * PKM_LA_MAX];
    pkm_svd(n, n, A, U, e, V);
    double e0 = e[0];
    for (int l = 0; l < n; l++)
        e[l] = e0 > 0.0 ? (e[l] > rcond * e0 ? e[l] : rcond * e0) : rcond;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double s = 0.0;
            for (int l = 0; l < n; l++) s += V[i * n + l] * U[j * n + l] / e[l];
            Ai[i * n + j] = s;
        }
}

double pkm_inv_cond(int m, int n, const double *A, double *v) {
    double U[PKM_LA_MAX * PKM_LA_MAX], e[PKM_LA_MAX], V[PKM_LA_MAX * PKM_LA_MAX];
    pkm_svd(m, n, A, U, e, V);
    if (v) for (int i = 0; i < n; i++) v[i] = V[i * n + n - 1];
    return e[0] > 0.0 ? e[n - 1] / e[0] : 0.0;
}
