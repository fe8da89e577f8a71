/* pkm_idm.h: the degeneracy-free inverse dynamic models in joint space (internal), the C
   twin of pkmcross.model.idm: each gives (M, h) with tau = M qa_ddot + h (eq. 53).
   Mechanism-agnostic: they read only the terms of pkm_model.h. Each returns 0, or 1 when a
   linear solve met an exactly zero pivot (numpy's LinAlgError). */
#ifndef PKM_IDM_H
#define PKM_IDM_H

#include "pkm_model.h"

#define PKM_ROW_PAPER 0
#define PKM_ROW_MATCHED 1

/* transition function of eqs. (39), (42), (52) of 1/kappa */
double pkm_sigma_blend(double inv_kappa, double eps);
/* the terms in weighted platform coordinates (idm.weighted_terms), in place */
void pkm_weight_terms(pkm_kin *k, pkm_dyn *d, int n, int nd, const double *W);
/* eqs. (43)-(45), (49)-(52); vn: last right singular vector of A. pinv (n, n) and JTt
   (n, n) receive (J_T2^T)^+ and J_T2^T (for the overconstraint v of eq. 19), Wout (n, n)
   and w0out (n) the W, w0 of w = W u + w0 (the criterion's residual). */
int pkm_joint_space_type2(const pkm_kin *k, const pkm_dyn *d, int n, int nd, double sigma,
                          double sigma_s, double rcond, int row_scale, const double *vn,
                          double *M, double *h, double *pinv, double *JTt, double *Wout,
                          double *w0out);
/* eqs. (46)-(48), (24) with the LPJTS projection; pinv (n, nd), Jpt (nd, n) */
int pkm_joint_space_lpjts(const pkm_kin *k, const pkm_dyn *d, int n, int nd, double sigma_p,
                          double sigma_sp, double rcond, int row_scale,
                          double *M, double *h, double *pinv, double *Jpt);
/* eqs. (20)-(21) form, projection on tau_d */
int pkm_joint_space_lpjts_lambda(const pkm_kin *k, const pkm_dyn *d, int n, int nd,
                                 double sigma_p, double sigma_sp, double rcond, int row_scale,
                                 double *M, double *h);
/* the classical model, eq. (12) with (29)-(30), inverses floored at rcond */
int pkm_joint_space_classical(const pkm_kin *k, const pkm_dyn *d, int n, int nd, double rcond,
                              double *M, double *h);

#endif
