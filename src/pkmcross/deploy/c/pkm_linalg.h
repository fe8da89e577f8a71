/* pkm_linalg.h: small dense linear algebra of the pkmcross C library (internal).
   Row-major matrices with explicit sizes; every routine works in caller-given memory and
   calls nothing but <math.h>. Sizes are at most PKM_LA_MAX rows or columns. */
#ifndef PKM_LINALG_H
#define PKM_LINALG_H

#define PKM_LA_MAX 12   /* the DGM projection's KKT system: 3 n_dof <= 9 */

/* C (m, n) = A (m, k) B (k, n) */
void pkm_mm(int m, int k, int n, const double *A, const double *B, double *C);
/* C (m, n) = A^T B with A (k, m), B (k, n) */
void pkm_mtm(int m, int k, int n, const double *A, const double *B, double *C);
/* y (m) = A (m, n) x */
void pkm_mv(int m, int n, const double *A, const double *x, double *y);
/* y (n) = A^T x with A (m, n) */
void pkm_mtv(int m, int n, const double *A, const double *x, double *y);
/* B (n, m) = A^T, A (m, n) */
void pkm_transpose(int m, int n, const double *A, double *B);

/* X (n, nrhs) = A^-1 B by Gaussian elimination with partial pivoting (as LAPACK getrf/getrs).
   Returns 0, or 1 when a pivot is exactly zero (X is then left unspecified). */
int pkm_solve(int n, const double *A, int nrhs, const double *B, double *X);

/* Thin SVD of A (m, n), m >= n, by one-sided Jacobi: A = U diag(e) V^T with U (m, n),
   e (n) in decreasing order, V (n, n) (its column j is the right singular vector j, i.e.
   row j of numpy's Vt). Columns of U for e_j = 0 are zero. */
void pkm_svd(int m, int n, const double *A, double *U, double *e, double *V);
/* P (n, m) = A^+ for A (m, n), m >= n, singular values <= rcond * e_max dropped (numpy's
   pinv and idm._pinv_from_svd). */
void pkm_pinv(int m, int n, const double *A, double rcond, double *P);
/* Ai (n, n) = A^-1 with singular values floored at rcond * e_max (idm._floored_inverse). */
void pkm_floored_inverse(int n, const double *A, double rcond, double *Ai);
/* 1/kappa of A (m, n), m >= n: e_min / e_max (0 when e_max = 0); v (n), when not NULL,
   receives the last right singular vector (kernel direction, sign not fixed). */
double pkm_inv_cond(int m, int n, const double *A, double *v);

#endif
