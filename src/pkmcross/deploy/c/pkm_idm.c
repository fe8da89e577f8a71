/* pkm_idm.c: see pkm_idm.h; equation numbers are the paper's (Six et al., JMR 2017), with
   the corrections of pkmcross.model.idm's docstring. */
#include <math.h>
#include <string.h>
#include "pkm_idm.h"
#include "pkm_linalg.h"

#define N_ PKM_MAX_N
#define ND_ PKM_MAX_ND
#define Q_ PKM_MAX_Q
#define L2 (PKM_LA_MAX * PKM_LA_MAX)

double pkm_sigma_blend(double inv_kappa, double eps) {
    if (inv_kappa >= 2.0 * eps) return 1.0;
    if (inv_kappa <= eps) return 0.0;
    return inv_kappa / eps - 1.0;
}

void pkm_weight_terms(pkm_kin *k, pkm_dyn *d, int n, int nd, const double *W) {
    for (int j = 0; j < n; j++) {
        double wi = 1.0 / W[j];
        for (int i = 0; i < n; i++) k->A[i * n + j] *= wi;
        for (int i = 0; i < nd; i++) k->Jx[i * n + j] *= wi;
        for (int i = 0; i < n; i++) d->Mx[i * n + j] *= wi * (1.0 / W[i]);
        d->cx[j] *= wi;
    }
}

static double norm2_matrix(int m, int n, const double *A) {
    double U[L2], e[PKM_LA_MAX], V[L2];
    if (m >= n) { pkm_svd(m, n, A, U, e, V); return e[0]; }
    double T[L2];
    pkm_transpose(m, n, A, T);
    pkm_svd(n, m, T, U, e, V);
    return e[0];
}

static double vnorm(int n, const double *v) {
    double s = 0.0;
    for (int i = 0; i < n; i++) s += v[i] * v[i];
    return sqrt(s);
}

/* weight of the criterion row appended to rows (m, n) (idm._row_weight) */
static double row_weight(int m, int n, const double *rows, const double *extra, int row_scale) {
    if (row_scale != PKM_ROW_MATCHED) return 1.0;
    double ne = vnorm(n, extra);
    return ne > 0.0 ? norm2_matrix(m, n, rows) / ne : 1.0;
}

/* (M_ax, N_ax, c_ax) of eq. (33) (mechanism.platform_dynamics) */
static int platform_dynamics(const pkm_kin *k, const pkm_dyn *d, int n, int nd,
                             double *M_ax, double *N_ax, double *c_ax) {
    double JiJx[ND_ * N_], JiJa[ND_ * N_], Jid[ND_], Mdd[ND_ * ND_], Mda[ND_ * N_];
    double T1[ND_ * N_], T2[N_ * N_], Tv[ND_];
    int q = n + nd;
    if (pkm_solve(nd, k->Jd, n, k->Jx, JiJx) || pkm_solve(nd, k->Jd, n, k->Ja, JiJa)
        || pkm_solve(nd, k->Jd, 1, k->d, Jid)) return 1;
    for (int i = 0; i < nd; i++) {
        for (int j = 0; j < n; j++) Mda[i * n + j] = d->Md[i * q + j];
        for (int j = 0; j < nd; j++) Mdd[i * nd + j] = d->Md[i * q + n + j];
    }
    /* M_ax = Mx + G Md_d Jd^-1 Jx, G = (Jd^-1 Jx)^T */
    pkm_mm(nd, nd, n, Mdd, JiJx, T1);
    pkm_mtm(n, nd, n, JiJx, T1, T2);
    for (int i = 0; i < n * n; i++) M_ax[i] = d->Mx[i] + T2[i];
    /* N_ax = G (Md_a - Md_d Jd^-1 Ja) */
    pkm_mm(nd, nd, n, Mdd, JiJa, T1);
    for (int i = 0; i < nd * n; i++) T1[i] = Mda[i] - T1[i];
    pkm_mtm(n, nd, n, JiJx, T1, N_ax);
    /* c_ax = cx + G (Md_d Jd^-1 d + cd) */
    pkm_mv(nd, nd, Mdd, Jid, Tv);
    for (int i = 0; i < nd; i++) Tv[i] += d->cd[i];
    pkm_mtv(nd, n, JiJx, Tv, c_ax);
    for (int i = 0; i < n; i++) c_ax[i] += d->cx[i];
    return 0;
}

/* (Phi, phi) of eq. (38) (idm.platform_acceleration_map), x_s = vn */
static int platform_acceleration_map(const pkm_kin *k, const pkm_dyn *d, int n, int nd,
                                     double sigma, int row_scale, const double *vn,
                                     double *Phi, double *phi) {
    double T[N_ * N_], t[N_];
    memset(Phi, 0, sizeof(double) * (size_t)(n * n));
    memset(phi, 0, sizeof(double) * (size_t)n);
    if (sigma > 0.0) {
        if (pkm_solve(n, k->A, n, k->B, T) || pkm_solve(n, k->A, 1, k->b, t)) return 1;
        for (int i = 0; i < n * n; i++) Phi[i] += sigma * T[i];
        for (int i = 0; i < n; i++) phi[i] += sigma * t[i];
    }
    if (sigma < 1.0) {
        double M_ax[N_ * N_], N_ax[N_ * N_], c_ax[N_], rM[N_], rN[N_], rc = 0.0;
        double Ae[(N_ + 1) * N_], Be[(N_ + 1) * N_], be[N_ + 1], P[N_ * (N_ + 1)];
        if (platform_dynamics(k, d, n, nd, M_ax, N_ax, c_ax)) return 1;
        pkm_mtv(n, n, M_ax, vn, rM);
        pkm_mtv(n, n, N_ax, vn, rN);
        for (int i = 0; i < n; i++) rc += vn[i] * c_ax[i];
        double w = row_weight(n, n, k->A, rM, row_scale);
        memcpy(Ae, k->A, sizeof(double) * (size_t)(n * n));
        memcpy(Be, k->B, sizeof(double) * (size_t)(n * n));
        memcpy(be, k->b, sizeof(double) * (size_t)n);
        for (int j = 0; j < n; j++) { Ae[n * n + j] = w * rM[j]; Be[n * n + j] = w * rN[j]; }
        be[n] = w * rc;
        pkm_pinv(n + 1, n, Ae, 1e-15, P);
        pkm_mm(n, n + 1, n, P, Be, T);
        pkm_mv(n, n + 1, P, be, t);
        for (int i = 0; i < n * n; i++) Phi[i] += (1.0 - sigma) * T[i];
        for (int i = 0; i < n; i++) phi[i] += (1.0 - sigma) * t[i];
    }
    return 0;
}

int pkm_joint_space_type2(const pkm_kin *k, const pkm_dyn *d, int n, int nd, double sigma,
                          double sigma_s, double rcond, int row_scale, const double *vn,
                          double *M, double *h, double *pinv, double *JTt, double *Wout,
                          double *w0out) {
    double Phi[N_ * N_], phi[N_], JiJx[ND_ * N_], JiJa[ND_ * N_], Jid[ND_];
    double Jsig[Q_ * N_], nsig[Q_], JT2[N_ * N_], Jdinv[ND_ * ND_], I[ND_ * ND_];
    double K[N_ * ND_], KT[N_ * ND_], Wm[N_ * N_], w0[N_], T1[Q_ * N_], T2[N_ * N_];
    double Tv[Q_], Tw[N_], P[N_ * N_], PW[N_ * N_];
    int q = n + nd;
    if (platform_acceleration_map(k, d, n, nd, sigma, row_scale, vn, Phi, phi)) return 1;
    if (pkm_solve(nd, k->Jd, n, k->Jx, JiJx) || pkm_solve(nd, k->Jd, n, k->Ja, JiJa)
        || pkm_solve(nd, k->Jd, 1, k->d, Jid)) return 1;
    /* J_sigma = [I; -(Jd^-1 Jx Phi + Jd^-1 Ja)], n_sigma = [0; -(Jd^-1 Jx phi - Jd^-1 d)] */
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) Jsig[i * n + j] = (i == j) ? 1.0 : 0.0;
        nsig[i] = 0.0;
    }
    pkm_mm(nd, n, n, JiJx, Phi, T1);
    pkm_mv(nd, n, JiJx, phi, Tv);
    for (int i = 0; i < nd; i++) {
        for (int j = 0; j < n; j++) Jsig[(n + i) * n + j] = -(T1[i * n + j] + JiJa[i * n + j]);
        nsig[n + i] = -(Tv[i] - Jid[i]);
    }
    /* J_T2 = B^-1 A (floored inverse when B is exactly singular: idm.solve_B) */
    if (pkm_solve(n, k->B, n, k->A, JT2)) {
        double Bi[N_ * N_];
        pkm_floored_inverse(n, k->B, 1e-12, Bi);
        pkm_mm(n, n, n, Bi, k->A, JT2);
    }
    pkm_transpose(n, n, JT2, JTt);
    /* K = (Jx^T + JT2^T Ja^T) Jd^-T */
    for (int i = 0; i < nd; i++)
        for (int j = 0; j < nd; j++) I[i * nd + j] = (i == j) ? 1.0 : 0.0;
    if (nd && pkm_solve(nd, k->Jd, nd, I, Jdinv)) return 1;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < nd; j++) {
            double s = k->Jx[j * n + i];
            for (int l = 0; l < n; l++) s += JTt[i * n + l] * k->Ja[j * n + l];
            KT[i * nd + j] = s;
        }
    for (int i = 0; i < n; i++)                       /* K = KT Jdinv^T */
        for (int j = 0; j < nd; j++) {
            double s = 0.0;
            for (int l = 0; l < nd; l++) s += KT[i * nd + l] * Jdinv[j * nd + l];
            K[i * nd + j] = s;
        }
    /* W = JT2^T Ma Jsig + Mx Phi - K Md Jsig */
    pkm_mm(n, q, n, d->Ma, Jsig, T1);
    pkm_mm(n, n, n, JTt, T1, Wm);
    pkm_mm(n, n, n, d->Mx, Phi, T2);
    for (int i = 0; i < n * n; i++) Wm[i] += T2[i];
    pkm_mm(nd, q, n, d->Md, Jsig, T1);
    pkm_mm(n, nd, n, K, T1, T2);
    for (int i = 0; i < n * n; i++) Wm[i] -= T2[i];
    /* w0 = JT2^T (Ma nsig + ca) + Mx phi - cx - K (Md nsig + cd) */
    pkm_mv(n, q, d->Ma, nsig, Tv);
    for (int i = 0; i < n; i++) Tv[i] += d->ca[i];
    pkm_mv(n, n, JTt, Tv, w0);
    pkm_mv(n, n, d->Mx, phi, Tw);
    for (int i = 0; i < n; i++) w0[i] += Tw[i] - d->cx[i];
    pkm_mv(nd, q, d->Md, nsig, Tv);
    for (int i = 0; i < nd; i++) Tv[i] += d->cd[i];
    pkm_mv(n, nd, K, Tv, Tw);
    for (int i = 0; i < n; i++) w0[i] -= Tw[i];
    /* P = I - (1 - sigma_s) vn vn^T; M = pinv P W, h = pinv P w0 */
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) P[i * n + j] = (i == j ? 1.0 : 0.0) - (1.0 - sigma_s) * vn[i] * vn[j];
    pkm_pinv(n, n, JTt, rcond, pinv);
    pkm_mm(n, n, n, P, Wm, PW);
    pkm_mm(n, n, n, pinv, PW, M);
    pkm_mv(n, n, P, w0, Tw);
    pkm_mv(n, n, pinv, Tw, h);
    memcpy(Wout, Wm, sizeof(double) * (size_t)(n * n));
    memcpy(w0out, w0, sizeof(double) * (size_t)n);
    return 0;
}

/* (Psi, psi) of eq. (41) (idm.passive_acceleration_map) and A^-1 B, A^-1 b, J_da, n */
static int passive_acceleration_map(const pkm_kin *k, const pkm_dyn *d, int n, int nd,
                                    double sigma_p, int row_scale, double *Psi, double *psi,
                                    double *AinvB, double *Ainvb, double *Jda, double *nv) {
    double T[ND_ * N_], t[ND_ + 1];
    int q = n + nd;
    if (pkm_solve(n, k->A, n, k->B, AinvB) || pkm_solve(n, k->A, 1, k->b, Ainvb)) return 1;
    pkm_mm(nd, n, n, k->Jx, AinvB, Jda);
    for (int i = 0; i < nd * n; i++) Jda[i] += k->Ja[i];
    pkm_mv(nd, n, k->Jx, Ainvb, nv);
    for (int i = 0; i < nd; i++) nv[i] -= k->d[i];
    memset(Psi, 0, sizeof(double) * (size_t)(nd * n));
    memset(psi, 0, sizeof(double) * (size_t)nd);
    if (sigma_p > 0.0) {
        if (pkm_solve(nd, k->Jd, n, Jda, T) || pkm_solve(nd, k->Jd, 1, nv, t)) return 1;
        for (int i = 0; i < nd * n; i++) Psi[i] += sigma_p * T[i];
        for (int i = 0; i < nd; i++) psi[i] += sigma_p * t[i];
    }
    if (sigma_p < 1.0) {
        if (nd != n) return 1;            /* eq. (40) needs n_d = n_dof (refused at open) */
        double qds[ND_], JiJd[N_ * ND_], Jin[N_], S[Q_ * ND_], Mde[ND_ * ND_], sv[Q_];
        double cde[ND_], rM[ND_], rc = 0.0;
        double Jde[(ND_ + 1) * ND_], Jdae[(ND_ + 1) * N_], ne[ND_ + 1], P[ND_ * (ND_ + 1)];
        pkm_inv_cond(nd, nd, k->Jd, qds);
        if (pkm_solve(n, Jda, nd, k->Jd, JiJd) || pkm_solve(n, Jda, 1, nv, Jin)) return 1;
        for (int i = 0; i < n; i++) {
            for (int j = 0; j < nd; j++) S[i * nd + j] = -JiJd[i * nd + j];
            sv[i] = -Jin[i];
        }
        for (int i = 0; i < nd; i++) {
            for (int j = 0; j < nd; j++) S[(n + i) * nd + j] = (i == j) ? 1.0 : 0.0;
            sv[n + i] = 0.0;
        }
        pkm_mm(nd, q, nd, d->Md, S, Mde);
        pkm_mv(nd, q, d->Md, sv, cde);
        for (int i = 0; i < nd; i++) cde[i] += d->cd[i];
        pkm_mtv(nd, nd, Mde, qds, rM);
        for (int i = 0; i < nd; i++) rc += qds[i] * cde[i];
        double w = row_weight(nd, nd, k->Jd, rM, row_scale);
        memcpy(Jde, k->Jd, sizeof(double) * (size_t)(nd * nd));
        memcpy(Jdae, Jda, sizeof(double) * (size_t)(nd * n));
        memcpy(ne, nv, sizeof(double) * (size_t)nd);
        for (int j = 0; j < nd; j++) Jde[nd * nd + j] = w * rM[j];
        for (int j = 0; j < n; j++) Jdae[nd * n + j] = 0.0;
        ne[nd] = w * rc;
        pkm_pinv(nd + 1, nd, Jde, 1e-15, P);
        pkm_mm(nd, nd + 1, n, P, Jdae, T);
        pkm_mv(nd, nd + 1, P, ne, t);
        for (int i = 0; i < nd * n; i++) Psi[i] += (1.0 - sigma_p) * T[i];
        for (int i = 0; i < nd; i++) psi[i] += (1.0 - sigma_p) * t[i];
    }
    return 0;
}

/* the parts both LPJTS forms share: J_sp, n_sp, the platform term Bt A^-T Mx A^-1 B and
   Bt A^-T (Mx A^-1 b - cx), and the projection P of ker J_d */
typedef struct {
    double Jsp[Q_ * N_], nsp[Q_], AinvB[N_ * N_], Ainvb[N_], Jda[ND_ * N_], nv[ND_];
    double Mplat[N_ * N_], hplat[N_], P[ND_ * ND_];
} lpjts_parts;

static int lpjts_common(const pkm_kin *k, const pkm_dyn *d, int n, int nd, double sigma_p,
                        double sigma_sp, int row_scale, lpjts_parts *s) {
    double Psi[ND_ * N_], psi[ND_], T[N_ * N_], t[N_], vn[ND_];
    if (passive_acceleration_map(k, d, n, nd, sigma_p, row_scale, Psi, psi, s->AinvB, s->Ainvb,
                                 s->Jda, s->nv)) return 1;
    for (int i = 0; i < n; i++) {
        for (int j = 0; j < n; j++) s->Jsp[i * n + j] = (i == j) ? 1.0 : 0.0;
        s->nsp[i] = 0.0;
    }
    for (int i = 0; i < nd; i++) {
        for (int j = 0; j < n; j++) s->Jsp[(n + i) * n + j] = -Psi[i * n + j];
        s->nsp[n + i] = -psi[i];
    }
    pkm_mm(n, n, n, d->Mx, s->AinvB, T);
    pkm_mtm(n, n, n, s->AinvB, T, s->Mplat);
    pkm_mv(n, n, d->Mx, s->Ainvb, t);
    for (int i = 0; i < n; i++) t[i] -= d->cx[i];
    pkm_mtv(n, n, s->AinvB, t, s->hplat);
    pkm_inv_cond(nd, nd, k->Jd, vn);
    for (int i = 0; i < nd; i++)
        for (int j = 0; j < nd; j++)
            s->P[i * nd + j] = (i == j ? 1.0 : 0.0) - (1.0 - sigma_sp) * vn[i] * vn[j];
    return 0;
}

int pkm_joint_space_lpjts(const pkm_kin *k, const pkm_dyn *d, int n, int nd, double sigma_p,
                          double sigma_sp, double rcond, int row_scale,
                          double *M, double *h, double *pinv, double *Jpt) {
    lpjts_parts s;
    double Jp[N_ * ND_], T1[Q_ * N_], Wp[ND_ * N_], wp0[ND_], Tv[Q_], PW[ND_ * N_], Pw[ND_];
    int q = n + nd;
    if (lpjts_common(k, d, n, nd, sigma_p, sigma_sp, row_scale, &s)) return 1;
    if (nd != n || pkm_solve(n, s.Jda, nd, k->Jd, Jp)) return 1;   /* J_p = J_da^-1 J_d */
    pkm_transpose(n, nd, Jp, Jpt);
    /* W_p = -Md Jsp + Jp^T (Ma Jsp + Mplat) */
    pkm_mm(n, q, n, d->Ma, s.Jsp, T1);
    for (int i = 0; i < n * n; i++) T1[i] += s.Mplat[i];
    pkm_mm(nd, n, n, Jpt, T1, Wp);
    pkm_mm(nd, q, n, d->Md, s.Jsp, T1);
    for (int i = 0; i < nd * n; i++) Wp[i] -= T1[i];
    /* w_p0 = -Md nsp - cd + Jp^T (Ma nsp + ca + hplat) */
    pkm_mv(n, q, d->Ma, s.nsp, Tv);
    for (int i = 0; i < n; i++) Tv[i] += d->ca[i] + s.hplat[i];
    pkm_mv(nd, n, Jpt, Tv, wp0);
    pkm_mv(nd, q, d->Md, s.nsp, Tv);
    for (int i = 0; i < nd; i++) wp0[i] -= Tv[i] + d->cd[i];
    /* M = (Jp^T)^+ P Wp, h = (Jp^T)^+ P wp0 */
    pkm_pinv(nd, n, Jpt, rcond, pinv);
    pkm_mm(nd, nd, n, s.P, Wp, PW);
    pkm_mm(n, nd, n, pinv, PW, M);
    pkm_mv(nd, nd, s.P, wp0, Pw);
    pkm_mv(n, nd, pinv, Pw, h);
    return 0;
}

int pkm_joint_space_lpjts_lambda(const pkm_kin *k, const pkm_dyn *d, int n, int nd,
                                 double sigma_p, double sigma_sp, double rcond, int row_scale,
                                 double *M, double *h) {
    lpjts_parts s;
    double JdT[ND_ * ND_], G[ND_ * ND_], GP[ND_ * ND_], K[N_ * ND_], T1[Q_ * N_], T2[N_ * N_];
    double Tv[Q_], Tw[N_];
    int q = n + nd;
    if (lpjts_common(k, d, n, nd, sigma_p, sigma_sp, row_scale, &s)) return 1;
    pkm_transpose(nd, nd, k->Jd, JdT);
    pkm_pinv(nd, nd, JdT, rcond, G);                 /* (J_d^T)^+ */
    pkm_mm(nd, nd, nd, G, s.P, GP);
    pkm_mtm(n, nd, nd, s.Jda, GP, K);                 /* K = J_da^T G P */
    /* M = Ma Jsp + Mplat - K Md Jsp */
    pkm_mm(n, q, n, d->Ma, s.Jsp, M);
    for (int i = 0; i < n * n; i++) M[i] += s.Mplat[i];
    pkm_mm(nd, q, n, d->Md, s.Jsp, T1);
    pkm_mm(n, nd, n, K, T1, T2);
    for (int i = 0; i < n * n; i++) M[i] -= T2[i];
    /* h = Ma nsp + ca + hplat - K (Md nsp + cd) */
    pkm_mv(n, q, d->Ma, s.nsp, h);
    for (int i = 0; i < n; i++) h[i] += d->ca[i] + s.hplat[i];
    pkm_mv(nd, q, d->Md, s.nsp, Tv);
    for (int i = 0; i < nd; i++) Tv[i] += d->cd[i];
    pkm_mv(n, nd, K, Tv, Tw);
    for (int i = 0; i < n; i++) h[i] -= Tw[i];
    return 0;
}

int pkm_joint_space_classical(const pkm_kin *k, const pkm_dyn *d, int n, int nd, double rcond,
                              double *M, double *h) {
    double Ai[N_ * N_], Ji[ND_ * ND_], Phi[N_ * N_], phi[N_], Jda[ND_ * N_], nv[ND_];
    double J[Q_ * N_], nvv[Q_], MaJ[N_ * N_], MdJ[ND_ * N_], GMdJ[ND_ * N_], T1[N_ * N_];
    double T2[N_ * N_], ta0[N_], td0[ND_], wx0[N_], Gtd[ND_], Tv[N_], Tw[N_];
    int q = n + nd;
    (void)q;
    pkm_floored_inverse(n, k->A, rcond, Ai);
    if (nd) pkm_floored_inverse(nd, k->Jd, rcond, Ji);
    pkm_mm(n, n, n, Ai, k->B, Phi);                  /* eq. (29) */
    pkm_mv(n, n, Ai, k->b, phi);
    pkm_mm(nd, n, n, k->Jx, Phi, Jda);
    for (int i = 0; i < nd * n; i++) Jda[i] += k->Ja[i];
    pkm_mv(nd, n, k->Jx, phi, nv);
    for (int i = 0; i < nd; i++) nv[i] -= k->d[i];
    for (int i = 0; i < n; i++) {                     /* eq. (30) */
        for (int j = 0; j < n; j++) J[i * n + j] = (i == j) ? 1.0 : 0.0;
        nvv[i] = 0.0;
    }
    pkm_mm(nd, nd, n, Ji, Jda, T1);
    pkm_mv(nd, nd, Ji, nv, Tv);
    for (int i = 0; i < nd; i++) {
        for (int j = 0; j < n; j++) J[(n + i) * n + j] = -T1[i * n + j];
        nvv[n + i] = -Tv[i];
    }
    pkm_mm(n, q, n, d->Ma, J, MaJ);
    pkm_mm(nd, q, n, d->Md, J, MdJ);
    pkm_mtm(nd, nd, n, Ji, MdJ, GMdJ);               /* G Md_J, G = Jd^-T */
    /* M = MaJ - Ja^T G MdJ - (Ai B)^T (-Mx Phi + Jx^T G MdJ) */
    pkm_mtm(n, nd, n, k->Ja, GMdJ, T1);
    for (int i = 0; i < n * n; i++) M[i] = MaJ[i] - T1[i];
    pkm_mm(n, n, n, d->Mx, Phi, T1);
    pkm_mtm(n, nd, n, k->Jx, GMdJ, T2);
    for (int i = 0; i < n * n; i++) T2[i] -= T1[i];
    pkm_mtm(n, n, n, Phi, T2, T1);
    for (int i = 0; i < n * n; i++) M[i] -= T1[i];
    /* h = ta0 - Ja^T G td0 - (Ai B)^T (wx0 + Jx^T G td0) */
    pkm_mv(n, q, d->Ma, nvv, ta0);
    for (int i = 0; i < n; i++) ta0[i] += d->ca[i];
    pkm_mv(nd, q, d->Md, nvv, td0);
    for (int i = 0; i < nd; i++) td0[i] += d->cd[i];
    pkm_mv(n, n, d->Mx, phi, wx0);
    for (int i = 0; i < n; i++) wx0[i] = -wx0[i] + d->cx[i];
    pkm_mtv(nd, nd, Ji, td0, Gtd);
    pkm_mtv(nd, n, k->Ja, Gtd, Tv);
    for (int i = 0; i < n; i++) h[i] = ta0[i] - Tv[i];
    pkm_mtv(nd, n, k->Jx, Gtd, Tw);
    for (int i = 0; i < n; i++) Tw[i] += wx0[i];
    pkm_mtv(n, n, Phi, Tw, Tv);
    for (int i = 0; i < n; i++) h[i] -= Tv[i];
    return 0;
}
