/* pkm_control.c: controller file, reference, estimators and control laws of pkmcross.h.

   The laws are the C twins of pkmcross.control.controllers (SingularityCTC, ClassicalCTC,
   PDFriction) and the estimators of pkmcross.control.estimators (desired, dgm), written once
   over the generated terms of pkm_model.h. The file format is documented in docs/deploy.md
   and written by pkmcross.deploy.file. */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "pkmcross.h"
#include "pkm_model.h"
#include "pkm_idm.h"
#include "pkm_linalg.h"

#define N_ PKM_MAX_N
#define ND_ PKM_MAX_ND

/* the models compiled into this library (pkm_models.c, generated), NULL-terminated */
extern const pkm_model *const pkm_models[];

enum { LAW_SINGULAR = 0, LAW_CLASSIC = 1, LAW_PD = 2, LAW_LQR = 3, LAW_CROSSING = 4 };
/* the crossing law's (pkmcross.control.crossing.CrossingCTC) crossings at most */
#define PKM_MAX_CROSS 16
/* two boundary normals are the same measurement when |n_j . n_k| >= this (SAME_NORMAL) */
#define SAME_NORMAL 0.99
/* the press lets go over this fraction of T after the touch (RELEASE) */
#define RELEASE 0.25
enum { EST_DESIRED = 0, EST_DGM = 1 };
enum { FORM_EQ20 = 0, FORM_EQ24 = 1 };
enum { BR_TYPE2 = 0, BR_LPJTS = 1, BR_CLASSICAL = 2, BR_PD = 3, BR_HOLD = 4, BR_LQR = 5 };

#define PKM_MAGIC "PKMCTRL"
#define PKM_VERSION 1u
#define HEADER_BYTES 208u
/* a time is on the grid when within this many sample periods of a grid point */
#define GRID_TOL 1e-6
#define M_PI_ 3.14159265358979323846

struct pkm_controller {
    const pkm_model *m;
    int n, nd, np, law, est, form, row_scale, has_limit, has_v, n_rows, ss, lw;
    double rate, t0, eps, eps_s, eps_p, eps_sp, eps_dgm, rcond, vc, angles_d;
    int angles;                          /* bit i: x_i is an angle (compared modulo 2 pi) */
    double W[N_], Kp[N_ * N_], Kd[N_ * N_], limit[N_], v[N_];
    const double *p, *rows, *lqr;        /* into the block allocated by pkm_open */
    /* state */
    double last_tau[N_], diag[PKM_N_DIAG], last_x[N_], last_xd[N_], last_u[N_];
    int have_est;
    double est_x[N_], est_xd[N_], est_t, est_qd[ND_], est_qdd[ND_];
    double est_x_prev[N_], est_t_prev;   /* the estimate before (have_est == 2) */
    /* the crossing law: settings (file) */
    int n_cross, cr_estimate;
    double margin_after, blend_s, offsets[N_];
    double cr_t[PKM_MAX_CROSS], cr_q[PKM_MAX_CROSS * N_], cr_n[PKM_MAX_CROSS * N_],
           cr_m[PKM_MAX_CROSS], cr_Q[PKM_MAX_CROSS * N_ * N_], cr_T[PKM_MAX_CROSS];
    /* ... and state: b-hat, its blend, the normals measured, the open window */
    double bhat[N_], bl_t1, bl_old[N_], bl_new[N_], meas[PKM_MAX_CROSS * N_], win_g, win_t;
    int bl_on, n_meas, win_on, win_k;
    unsigned char *block;
};

/* ------------------------------------------------------------------ file */
static uint32_t crc32_bytes(const unsigned char *b, size_t n) {
    /* table-driven (the table made here, on the stack: no global state); bit by bit it took
       2.5 ms for a 200 kB controller file, a third of a simulated run's overhead */
    uint32_t tab[256], c = 0xFFFFFFFFu;
    for (uint32_t v = 0; v < 256; v++) {
        uint32_t r = v;
        for (int k = 0; k < 8; k++) r = (r >> 1) ^ (0xEDB88320u & (0u - (r & 1u)));
        tab[v] = r;
    }
    for (size_t i = 0; i < n; i++) c = tab[(c ^ b[i]) & 0xFFu] ^ (c >> 8);
    return c ^ 0xFFFFFFFFu;
}

static uint32_t rd_u32(const unsigned char *b) {
    return (uint32_t)b[0] | ((uint32_t)b[1] << 8) | ((uint32_t)b[2] << 16) | ((uint32_t)b[3] << 24);
}
static int32_t rd_i32(const unsigned char *b) { return (int32_t)rd_u32(b); }
static uint64_t rd_u64(const unsigned char *b) { return (uint64_t)rd_u32(b) | ((uint64_t)rd_u32(b + 4) << 32); }
static double rd_f64(const unsigned char *b) {
    uint64_t u = rd_u64(b);
    double d;
    memcpy(&d, &u, sizeof d);
    return d;
}

static void set_err(char *err, size_t len, const char *msg, const char *path) {
    if (err && len) snprintf(err, len, "%s%s%s", path ? path : "", path ? ": " : "", msg);
}

static int all_finite(int n, const double *v) {
    for (int i = 0; i < n; i++) if (!isfinite(v[i])) return 0;
    return 1;
}

/* parse and check the file in b (len bytes, owned by the caller); NULL + err on failure */
/* The crossing law's block: n_cross, loop_time (s, the press time's floor), margin_after (< 0: a quarter of each
   crossing's first margin), blend_s, estimate (0/1), offsets (n), then per crossing t_s,
   q_s (n), its outward normal (n), its first margin, the boundary's curvature Q (n, n) and
   its press time T (s). NULL, or what is wrong. */
static const char *crossing_block(pkm_controller *c, const double *b, int lw) {
    int n = c->n;
    double nc = b[0];
    if (!(nc >= 0 && nc <= PKM_MAX_CROSS && nc == floor(nc))) return "the number of crossings is not an integer in [0, 16]";
    c->n_cross = (int)nc;
    if (lw != 5 + n + c->n_cross * (2 * n + 3 + n * n)) return "the crossing block's length does not match its crossings";
    c->margin_after = b[2]; c->blend_s = b[3];      /* b[1]: the press times' floor (the
                                                       file's record; each crossing has its T) */
    if (!(b[1] > 0)) return "the press time is not > 0";
    if (!(c->blend_s >= 0)) return "the blend time is negative";
    if (b[4] != 0.0 && b[4] != 1.0) return "the estimate flag is not 0 or 1";
    c->cr_estimate = (int)b[4];
    memcpy(c->offsets, b + 5, sizeof(double) * (size_t)n);
    const double *q = b + 5 + n;
    for (int k = 0; k < c->n_cross; k++, q += 2 * n + 3 + n * n) {
        c->cr_t[k] = q[0];
        memcpy(c->cr_q + k * n, q + 1, sizeof(double) * (size_t)n);
        memcpy(c->cr_n + k * n, q + 1 + n, sizeof(double) * (size_t)n);
        c->cr_m[k] = q[1 + 2 * n];
        memcpy(c->cr_Q + k * n * n, q + 2 + 2 * n, sizeof(double) * (size_t)(n * n));
        c->cr_T[k] = q[2 + 2 * n + n * n];
        if (!(c->cr_T[k] > 0)) return "a press time is not > 0";
        if (!(c->cr_m[k] >= 0)) return "a press margin is negative";
    }
    return NULL;
}

static pkm_controller *parse(const unsigned char *b, size_t len, char *err, size_t err_len,
                             const char *path) {
    char msg[256];
    if (sizeof(double) != 8 || sizeof(uint64_t) != 8) { set_err(err, err_len, "doubles are not 64-bit on this platform", path); return NULL; }
    if (len < 16 || memcmp(b, PKM_MAGIC, 8) != 0) {
        set_err(err, err_len, "not a pkmcross controller file (no PKMCTRL magic at its start)", path);
        return NULL;
    }
    uint32_t ver = rd_u32(b + 8);
    if (ver != PKM_VERSION) {
        snprintf(msg, sizeof msg, "controller file version %u; this library reads version %u "
                 "(re-export it with this pkmcross)", (unsigned)ver, (unsigned)PKM_VERSION);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    if (len < HEADER_BYTES + 4) {
        snprintf(msg, sizeof msg, "truncated: %zu bytes, shorter than the %u-byte header", len, HEADER_BYTES + 4);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    uint64_t total = rd_u64(b + 16);
    if (total != (uint64_t)len) {
        snprintf(msg, sizeof msg, "%s: %zu bytes, the header says %llu",
                 (uint64_t)len < total ? "truncated" : "trailing bytes", len, (unsigned long long)total);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    uint32_t crc = rd_u32(b + len - 4), got = crc32_bytes(b, len - 4);
    if (crc != got) {
        snprintf(msg, sizeof msg, "corrupted: checksum %08x, the file says %08x", (unsigned)got, (unsigned)crc);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    char robot[33], key[25];
    memcpy(robot, b + 24, 32); robot[32] = 0;
    memcpy(key, b + 56, 24); key[24] = 0;
    const pkm_model *m = NULL;
    for (int i = 0; pkm_models[i]; i++) if (strcmp(pkm_models[i]->name, robot) == 0) m = pkm_models[i];
    if (!m) {
        snprintf(msg, sizeof msg, "robot '%.32s' is not compiled into this library", robot);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    if (strcmp(m->key, key) != 0) {
        snprintf(msg, sizeof msg, "robot '%.32s' was exported with model key %.24s, this library "
                 "has %s (export and library from different declarations)", robot, key, m->key);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    int32_t I[12];
    for (int i = 0; i < 12; i++) I[i] = rd_i32(b + 80 + 4 * i);
    int law = I[0], est = I[1], form = I[2], rs = I[3], n = I[4], nd = I[5], np = I[6];
    int has_limit = I[7], has_v = I[8], n_rows = I[9], ss = I[10], lw = I[11];
    if (n != m->n_dof || nd != m->n_d || np != m->n_p) {
        snprintf(msg, sizeof msg, "sizes n_dof=%d n_d=%d n_p=%d; robot '%s' has %d, %d, %d",
                 n, nd, np, m->name, m->n_dof, m->n_d, m->n_p);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    if (law < 0 || law > 4 || est < 0 || est > 1 || form < 0 || form > 1 || rs < 0 || rs > 1
        || (has_limit != 0 && has_limit != 1) || (has_v != 0 && has_v != 1)) {
        snprintf(msg, sizeof msg, "unknown option codes law=%d estimator=%d form=%d row_scale=%d",
                 law, est, form, rs);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    if (ss != 6 * n + 3 * nd || n_rows < 1) {
        snprintf(msg, sizeof msg, "reference of %d rows of %d values; expected >= 1 rows of %d",
                 n_rows, ss, 6 * n + 3 * nd);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    int m_lqr = 2 * (2 * n + nd), lw_want = n + 2 * n * n + 2 * n * m_lqr + m_lqr;
    /* the crossing law: lw is the length of its block (5 + n + n_cross (2 n + 3 + n^2)) */
    if (law == LAW_CROSSING ? lw < 5 + n : (law == LAW_LQR) ? lw != lw_want : lw != 0) {
        snprintf(msg, sizeof msg, "LQR table rows of %d values; expected %d for law %d", lw,
                 law == LAW_LQR ? lw_want : 0, law);
        set_err(err, err_len, msg, path);
        return NULL;
    }
    if ((law == LAW_SINGULAR || law == LAW_CROSSING) && nd != n) {
        set_err(err, err_len, "the singularity-crossing law needs n_d = n_dof (eq. 40)", path);
        return NULL;
    }
    size_t n_data = (size_t)np + (size_t)(3 * n + 2 * n * n) + (size_t)n_rows * (size_t)ss
                    + (law == LAW_CROSSING ? (size_t)lw : (size_t)n_rows * (size_t)lw);
    if ((uint64_t)len != (uint64_t)HEADER_BYTES + 8u * n_data + 4u) {
        snprintf(msg, sizeof msg, "%zu bytes; its sizes need %llu", len,
                 (unsigned long long)(HEADER_BYTES + 8u * n_data + 4u));
        set_err(err, err_len, msg, path);
        return NULL;
    }
    unsigned char *block = malloc(sizeof(pkm_controller) + 8u * n_data + 16u);
    if (!block) { set_err(err, err_len, "out of memory", path); return NULL; }
    pkm_controller *c = (pkm_controller *)block;
    memset(c, 0, sizeof *c);
    double *data = (double *)(block + ((sizeof(pkm_controller) + 15u) & ~(size_t)15u));
    for (size_t i = 0; i < n_data; i++) data[i] = rd_f64(b + HEADER_BYTES + 8u * i);
    c->block = block;
    c->m = m; c->n = n; c->nd = nd; c->np = np; c->law = law; c->est = est; c->form = form;
    c->row_scale = rs; c->has_limit = has_limit; c->has_v = has_v; c->n_rows = n_rows; c->ss = ss;
    c->lw = lw;
    double *D[10] = {&c->rate, &c->t0, &c->eps, &c->eps_s, &c->eps_p, &c->eps_sp, &c->eps_dgm,
                     &c->rcond, &c->vc, &c->angles_d};
    for (int i = 0; i < 10; i++) *D[i] = rd_f64(b + 128 + 8 * i);
    const double *q = data;
    c->p = q; q += np;
    memcpy(c->W, q, sizeof(double) * (size_t)n); q += n;
    memcpy(c->Kp, q, sizeof(double) * (size_t)(n * n)); q += n * n;
    memcpy(c->Kd, q, sizeof(double) * (size_t)(n * n)); q += n * n;
    memcpy(c->limit, q, sizeof(double) * (size_t)n); q += n;
    memcpy(c->v, q, sizeof(double) * (size_t)n); q += n;
    c->rows = q;
    c->lqr = q + (size_t)n_rows * (size_t)ss;      /* (n_rows, lw): u_bar, K, U, z* */
    const char *bad = NULL;
    if (!(c->rate > 0) || !isfinite(c->rate) || !isfinite(c->t0)) bad = "rate or t0 not finite and > 0";
    else if (!all_finite(np, c->p)) bad = "a parameter is not finite";
    else if (!all_finite(n, c->W) || !all_finite(n * n, c->Kp) || !all_finite(n * n, c->Kd)
             || !all_finite(n, c->limit) || !all_finite(n, c->v)) bad = "a gain, weight, limit or v is not finite";
    else if (!all_finite(n_rows * ss, c->rows)) bad = "the reference holds NaN or Inf";
    else if (law == LAW_LQR && !all_finite(n_rows * lw, c->lqr)) bad = "the LQR table holds NaN or Inf";
    else if (law == LAW_CROSSING && !all_finite(lw, c->lqr)) bad = "the crossing block holds NaN or Inf";
    else if (law == LAW_CROSSING) bad = crossing_block(c, c->lqr, lw);
    else {
        for (int i = 0; i < n; i++) if (!(c->W[i] > 0)) bad = "a platform weight is <= 0";
        double th[4] = {c->eps, c->eps_s, c->eps_p, c->eps_sp};
        for (int i = 0; i < 4; i++) if (!(th[i] > 0 && th[i] < 0.5)) bad = "a threshold is outside (0, 0.5)";
        if (!(c->eps_dgm > 0 && c->eps_dgm < 0.5)) bad = "the DGM threshold is outside (0, 0.5)";
        if (!(c->rcond > 0 && c->rcond < 1)) bad = "rcond is outside (0, 1)";
        if (!(c->vc >= 0) || !isfinite(c->vc)) bad = "the Coulomb velocity is negative or not finite";
        /* an integer bit mask of the angles among x: 0 (none, and files before it) to 2^n - 1 */
        if (!(c->angles_d >= 0 && c->angles_d < (double)(1 << n) && c->angles_d == floor(c->angles_d)))
            bad = "the angle mask of x is not an integer in [0, 2^n)";
        else c->angles = (int)c->angles_d;
        if (has_limit) for (int i = 0; i < n; i++) if (!(c->limit[i] > 0)) bad = "a torque limit is <= 0";
    }
    if (bad) {
        set_err(err, err_len, bad, path);
        free(block);
        return NULL;
    }
    pkm_reset(c);
    return c;
}

pkm_controller *pkm_open_buffer(const void *data, size_t len, char *err, size_t err_len) {
    if (!data) { set_err(err, err_len, "no data", NULL); return NULL; }
    return parse((const unsigned char *)data, len, err, err_len, NULL);
}

pkm_controller *pkm_open(const char *path, char *err, size_t err_len) {
    if (!path) { set_err(err, err_len, "no path", NULL); return NULL; }
    FILE *f = fopen(path, "rb");
    if (!f) { set_err(err, err_len, "cannot be opened (missing or unreadable)", path); return NULL; }
    long len = -1;
    if (fseek(f, 0, SEEK_END) == 0) len = ftell(f);
    if (len < 0 || fseek(f, 0, SEEK_SET) != 0) { fclose(f); set_err(err, err_len, "cannot be read", path); return NULL; }
    unsigned char *buf = malloc((size_t)len + 1u);
    if (!buf) { fclose(f); set_err(err, err_len, "out of memory", path); return NULL; }
    size_t got = fread(buf, 1, (size_t)len, f);
    fclose(f);
    pkm_controller *c = NULL;
    if (got != (size_t)len) set_err(err, err_len, "read error", path);
    else c = parse(buf, (size_t)len, err, err_len, path);
    free(buf);
    return c;
}

void pkm_close(pkm_controller *c) { if (c) free(c->block); }
int pkm_n_dof(const pkm_controller *c) { return c ? c->n : PKM_NULL; }
int pkm_n_d(const pkm_controller *c) { return c ? c->nd : PKM_NULL; }
int pkm_sample_size(const pkm_controller *c) { return c ? c->ss : PKM_NULL; }
double pkm_t_start(const pkm_controller *c) { return c ? c->t0 : NAN; }
double pkm_t_end(const pkm_controller *c) { return c ? c->t0 + (c->n_rows - 1) / c->rate : NAN; }
double pkm_rate(const pkm_controller *c) { return c ? c->rate : NAN; }

void pkm_reset(pkm_controller *c) {
    if (!c) return;
    memset(c->last_tau, 0, sizeof c->last_tau);
    memset(c->diag, 0, sizeof c->diag);
    memset(c->last_u, 0, sizeof c->last_u);
    c->have_est = 0;
    memcpy(c->bhat, c->offsets, sizeof c->bhat);
    c->bl_on = c->n_meas = c->win_on = 0;
}

void pkm_offset_estimate(const pkm_controller *c, double *b) {
    if (!c || !b) return;
    memcpy(b, c->bl_on ? c->bl_new : c->bhat, sizeof(double) * (size_t)c->n);
}

void pkm_diagnostics(const pkm_controller *c, double *out) {
    if (c && out) memcpy(out, c->diag, sizeof c->diag);
}

void pkm_auxiliary(const pkm_controller *c, double *u) {
    if (c && u) memcpy(u, c->last_u, sizeof(double) * (size_t)c->n);
}

void pkm_estimate(const pkm_controller *c, double *x, double *x_dot) {
    if (!c) return;
    if (x) memcpy(x, c->last_x, sizeof(double) * (size_t)c->n);
    if (x_dot) memcpy(x_dot, c->last_xd, sizeof(double) * (size_t)c->n);
}

const char *pkm_strerror(int code) {
    switch (code) {
    case PKM_OK: return "computed";
    case PKM_BAD_READING: return "encoder reading holds NaN or Inf; previous torque held";
    case PKM_BAD_TIME: return "time not finite or outside the reference; previous torque held";
    case PKM_NUMERICAL: return "model could not be evaluated; previous torque held";
    case PKM_BAD_DESIRED: return "given reference sample holds NaN or Inf; previous torque held";
    case PKM_NULL: return "NULL controller or array";
    default: return "unknown code";
    }
}

/* ------------------------------------------------------------------ reference */
static double hermite(double p0, double d0, double p1, double d1, double s, double h) {
    /* cubic Hermite on [0, 1] of values p and derivatives d (per second, h s per sample) */
    double s2 = s * s, s3 = s2 * s;
    return (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * h * d0
           + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * h * d1;
}

int pkm_sample(const pkm_controller *c, double t, double *out) {
    if (!c || !out) return PKM_NULL;
    if (!isfinite(t)) return PKM_BAD_TIME;
    double s = (t - c->t0) * c->rate;
    double last = (double)(c->n_rows - 1);
    if (s < -GRID_TOL || s > last + GRID_TOL) return PKM_BAD_TIME;
    double k = floor(s + 0.5);
    if (fabs(s - k) <= GRID_TOL) {
        memcpy(out, c->rows + (size_t)k * (size_t)c->ss, sizeof(double) * (size_t)c->ss);
        return PKM_OK;
    }
    int k0 = (int)floor(s);
    const double *r0 = c->rows + (size_t)k0 * (size_t)c->ss, *r1 = r0 + c->ss;
    double f = s - k0, h = 1.0 / c->rate;
    int n = c->n, nd = c->nd;
    /* blocks (value, derivative): qa|qa_dot, qa_dot|qa_ddot, x|x_dot, x_dot|x_ddot,
       qd|qd_dot, qd_dot|qd_ddot; accelerations (derivative unknown) linear */
    int off[3] = {0, 3 * n, 6 * n}, len[3] = {n, n, nd};
    for (int g = 0; g < 3; g++) {
        int a = off[g], m = len[g];
        for (int i = 0; i < m; i++) {
            int j = a + 2 * m + i;
            out[a + i] = hermite(r0[a + i], r0[a + m + i], r1[a + i], r1[a + m + i], f, h);
            out[a + m + i] = hermite(r0[a + m + i], r0[j], r1[a + m + i], r1[j], f, h);
            /* accelerations linear: the reference's jerk is not tabulated, and it jumps
               where its segments meet (a slope from neighbours would overshoot there) */
            out[j] = (1 - f) * r0[j] + f * r1[j];
        }
    }
    return PKM_OK;
}

/* ------------------------------------------------------------------ estimators */
typedef struct { double qa[N_], qd[ND_], x[N_], qa_dot[N_], qd_dot[ND_], x_dot[N_]; } state;

static void eval_kin(const pkm_controller *c, const state *s, pkm_kin *k) {
    c->m->kinematics(s->x, s->qa, s->qd, s->x_dot, s->qa_dot, s->qd_dot, c->p, k);
}

/* The DGM rule for a reading (pkmcross.control.estimators.dgm_platform, its constants
   DGM_*): damped Newton from the prediction, a second start mirrored through it, and, when
   the reading cannot be assembled near the prediction, the nearest point of the closures. */
#define DGM_ITERS 60
#define DGM_HALVINGS 12
#define DGM_ROOT_TOL 1e-10
#define DGM_MIRROR_TOL 1e-5
#define DGM_PROJ_X 1e2
/* the second start only where another root can be nearer the prediction: beyond
   DGM_MIRROR_TOL and DGM_FOLD_RADIUS / kappa(A W^-1) (Jd for the passive joints) at the
   root found (estimators.DGM_FOLD_RADIUS, its derivation) */
#define DGM_FOLD_RADIUS 1e-2
/* the Newton solves stop at the rounding floor (estimators.DGM_FLOOR, 64 eps) */
#define DGM_FLOOR (64 * 2.220446049250313e-16)

/* every |h_i| over |dh_i/d(W x)| (a distance, m) within DGM_ROOT_TOL of the pose's size */
static int on_closures(const pkm_controller *c, const double *x, const double *h,
                       const double *A) {
    int n = c->n;
    double size = 1e-3;
    for (int i = 0; i < n; i++) size = fmax(size, fabs(x[i]) * c->W[i]);
    for (int i = 0; i < n; i++) {
        double g = 0.0;
        for (int j = 0; j < n; j++) g += (A[i * n + j] / c->W[j]) * (A[i * n + j] / c->W[j]);
        if (!(fabs(h[i]) <= DGM_ROOT_TOL * size * sqrt(g))) return 0;
    }
    return 1;
}

static double norm2(int n, const double *v) {
    double s = 0.0;
    for (int i = 0; i < n; i++) s += v[i] * v[i];
    return sqrt(s);
}

/* Levenberg-Marquardt on r(z) = 0 from z (in place), z's weights w (estimators._newton):
   the step (J^T J + mu I)^-1 J^T r in weighted coordinates, mu / 3 after a step that
   decreases |r| (2-norm), x 4 (up to DGM_HALVINGS times) until one does, from
   mu = 1e-3 max diag(J^T J). which 0: r = h(z, qa), J = A (z = x); which 1:
   r = h_a(x, qa, z), J = -Jd (z = qd). 0 when on the closures */
static void lm_terms(const pkm_controller *c, int which, const double *x, const double *qa,
                     const double *qd, const double *z, double *r, double *J) {
    int nd = c->nd;
    if (which == 0) {
        if (J) c->m->h_A(z, qa, qd, c->p, r, J);
        else c->m->h(z, qa, qd, c->p, r);
    } else if (J) {
        c->m->h_a_Jd(x, qa, z, c->p, r, J);
        for (int i = 0; i < nd * nd; i++) J[i] = -J[i];
    } else
        c->m->h_a(x, qa, z, c->p, r);
}

/* every |r_i| over |dr_i/d(w z)| within tol of max(|w z|, 1e-3) (estimators._on_closures) */
static int within(int m, const double *z, const double *w, const double *r, const double *J,
                  double tol) {
    double size = 1e-3;
    for (int i = 0; i < m; i++) size = fmax(size, fabs(z[i]) * w[i]);
    for (int i = 0; i < m; i++) {
        double gg = 0.0;
        for (int j = 0; j < m; j++) gg += (J[i * m + j] / w[j]) * (J[i * m + j] / w[j]);
        if (!(fabs(r[i]) <= tol * size * sqrt(gg))) return 0;
    }
    return 1;
}

static int lm_solve(const pkm_controller *c, int which, const double *x, const double *qa,
                    const double *qd, double *z, const double *w, double *ic) {
    int m = which == 0 ? c->n : c->nd;
    double r[PKM_LA_MAX], J[PKM_LA_MAX * PKM_LA_MAX], JtJ[PKM_LA_MAX * PKM_LA_MAX],
        M[PKM_LA_MAX * PKM_LA_MAX], g[PKM_LA_MAX], dzw[PKM_LA_MAX], z1[PKM_LA_MAX],
        r1[PKM_LA_MAX], mu = -1.0;
    int current = 0;                          /* r and J are at z */
    for (int it = 0; it < DGM_ITERS; it++) {
        lm_terms(c, which, x, qa, qd, z, r, J);
        if (!all_finite(m, r)) return 1;
        current = 1;
        if (within(m, z, w, r, J, DGM_FLOOR)) break;  /* a root to rounding */
        for (int i = 0; i < m; i++) {
            double acc = 0.0;
            for (int l = 0; l < m; l++) acc += J[l * m + i] / w[i] * r[l];
            g[i] = acc;
            for (int j = 0; j < m; j++) {
                double a = 0.0;
                for (int l = 0; l < m; l++) a += (J[l * m + i] / w[i]) * (J[l * m + j] / w[j]);
                JtJ[i * m + j] = a;
            }
        }
        if (mu < 0) {
            double dmax = 1e-300;
            for (int i = 0; i < m; i++) dmax = fmax(dmax, JtJ[i * m + i]);
            mu = 1e-3 * dmax;
        }
        double r0 = norm2(m, r);
        int dec = 0;
        for (int ls = 0; ls < DGM_HALVINGS; ls++) {
            memcpy(M, JtJ, sizeof(double) * (size_t)(m * m));
            for (int i = 0; i < m; i++) M[i * m + i] += mu;
            if (pkm_solve(m, M, 1, g, dzw)) memcpy(dzw, g, sizeof(double) * (size_t)m);
            for (int i = 0; i < m; i++) z1[i] = z[i] - dzw[i] / w[i];
            lm_terms(c, which, x, qa, qd, z1, r1, NULL);
            if (all_finite(m, r1) && norm2(m, r1) < r0) { mu /= 3.0; dec = 1; break; }
            mu *= 4.0;
        }
        if (!dec) break;                      /* no decrease: a root to rounding, or stalled */
        double step = 0.0;
        for (int i = 0; i < m; i++) { step = fmax(step, fabs(dzw[i])); z[i] = z1[i]; }
        current = 0;
        if (step <= 1e-14) break;
    }
    if (!all_finite(m, z)) return 1;
    if (!current) lm_terms(c, which, x, qa, qd, z, r, J);
    if (!within(m, z, w, r, J, DGM_ROOT_TOL)) return 3;      /* on_closures */
    if (ic) {                       /* 1/kappa of A W^-1 (which 0) or Jd (which 1) at the root */
        for (int i = 0; i < m; i++)
            for (int j = 0; j < m; j++) M[i * m + j] = J[i * m + j] / w[j];
        *ic = pkm_inv_cond(m, m, M, NULL);
    }
    return 0;
}

/* a second start is needed (d2: squared weighted distance of the root from the prediction) */
static int mirror_needed(double d2, double ic) {
    return d2 > DGM_MIRROR_TOL * DGM_MIRROR_TOL && sqrt(d2) > DGM_FOLD_RADIUS * ic;
}

static int dgm_newton(const pkm_controller *c, const double *qa, double *x, const double *qd,
                      double *ic) {
    return lm_solve(c, 0, NULL, qa, qd, x, c->W, ic);
}

/* h and J = dh/dz (n, 2n) at z = (S x, qa') */
static int proj_terms(const pkm_controller *c, const double *z, const double *S,
                      const double *qd, double *h, double *J) {
    int n = c->n, m2 = 2 * n;
    double x[N_] = {0}, q[N_] = {0}, ha[ND_], zero[N_ + ND_] = {0};
    pkm_kin k;
    for (int i = 0; i < n; i++) { x[i] = z[i] / S[i]; q[i] = z[n + i]; }
    c->m->closures(x, q, qd, c->p, h, ha);
    if (!all_finite(n, h)) return 1;
    if (J) {
        c->m->kinematics(x, q, qd, zero, zero, zero, c->p, &k);
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) {
                J[i * m2 + j] = k.A[i * n + j] / S[j];
                J[i * m2 + n + j] = k.B[i * n + j];
            }
    }
    return 0;
}

/* the point is on the closures (on_closures at z = (S x, qa')) */
static int proj_on(const pkm_controller *c, const double *z, const double *S, const double *qd) {
    int n = c->n;
    double x[N_] = {0}, q[N_] = {0}, h[N_], ha[ND_], zero[N_ + ND_] = {0};
    pkm_kin k;
    for (int i = 0; i < n; i++) { x[i] = z[i] / S[i]; q[i] = z[n + i]; }
    c->m->closures(x, q, qd, c->p, h, ha);
    c->m->kinematics(x, q, qd, zero, zero, zero, c->p, &k);
    return all_finite(n, h) && on_closures(c, x, h, k.A);
}

#define DGM_FD_HESS 1e-6
#define DGM_ACCEPT_TOL 1e-10

/* estimators._project: the point of the closures {h(x, qa') = 0} nearest (pred, qa) in the
   metric |qa' - qa|^2 + |W (x - pred) / DGM_PROJ_X|^2 (x moves freely, qa least):
   1. onto the closures: damped Gauss-Newton with minimum-norm steps in (W x, qa') from
      (pred, qa), each step halved until |h| decreases;
   2. the nearest point: Newton on its KKT conditions (z - z0) + J^T mu = 0, h(z) = 0 from
      there, in z = (W x / DGM_PROJ_X, qa'), the Hessian of mu^T h by central differences
      of J (exact); kept when it converges onto the closures, else the point of step 1.
   For a reading a hair outside the assemblable set: the edge of that set (the type 2
   configuration where the branches meet) near the prediction; 0 when converged */
static int dgm_project(const pkm_controller *c, const double *qa, const double *pred,
                       double *x, double *qa_used, const double *qd) {
    int n = c->n, m2 = 2 * n, m3 = 3 * n;
    double S1[N_], S[N_], z[2 * N_], z1[2 * N_], h[N_], J[N_ * 2 * N_], Jt[2 * N_ * N_],
        P[2 * N_ * N_];
    for (int i = 0; i < n; i++) {
        S1[i] = c->W[i];
        S[i] = c->W[i] / DGM_PROJ_X;
        z[i] = S1[i] * pred[i];
        z[n + i] = qa[i];
    }
    /* 1. onto the closures */
    for (int it = 0; it < DGM_ITERS; it++) {
        if (proj_terms(c, z, S1, qd, h, J)) return 1;
        if (proj_on(c, z, S1, qd)) break;
        pkm_transpose(n, m2, J, Jt);
        pkm_pinv(m2, n, Jt, 1e-12, P);                 /* (J^T)^+ (n, 2n) = (J^+)^T */
        double dz[2 * N_], r0 = norm2(n, h), lam = 1.0, h1[N_];
        pkm_mtv(n, m2, P, h, dz);                      /* J^+ h */
        int dec = 0;
        for (int ls = 0; ls < DGM_HALVINGS; ls++, lam *= 0.5) {
            for (int j = 0; j < m2; j++) z1[j] = z[j] - lam * dz[j];
            if (proj_terms(c, z1, S1, qd, h1, NULL) == 0 && norm2(n, h1) < r0) { dec = 1; break; }
        }
        if (!dec) break;
        memcpy(z, z1, sizeof(double) * (size_t)m2);
    }
    if (!all_finite(m2, z) || !proj_on(c, z, S1, qd)) return 2;
    for (int i = 0; i < n; i++) { x[i] = z[i] / S1[i]; qa_used[i] = z[n + i]; }
    /* 2. the nearest point: Newton on the KKT conditions */
    double z0[2 * N_], w[2 * N_], mu[N_];
    for (int i = 0; i < n; i++) {
        z0[i] = S[i] * pred[i];
        z0[n + i] = qa[i];
        w[i] = S[i] * x[i];
        w[n + i] = qa_used[i];
    }
    if (proj_terms(c, w, S, qd, h, J)) return 0;
    {                                                  /* mu = -(J^T)^+ (w - z0) */
        double dw[2 * N_];
        for (int j = 0; j < m2; j++) dw[j] = w[j] - z0[j];
        pkm_transpose(n, m2, J, Jt);
        pkm_pinv(m2, n, Jt, 1e-12, P);
        pkm_mv(n, m2, P, dw, mu);
        for (int i = 0; i < n; i++) mu[i] = -mu[i];
    }
    double step = 1e300;
    for (int it = 0; it < DGM_ITERS; it++) {
        double K[3 * N_ * 3 * N_], rhs[3 * N_], d[3 * N_], Jp[N_ * 2 * N_], Jm[N_ * 2 * N_],
            hp[N_], wp[2 * N_];
        int bad = proj_terms(c, w, S, qd, h, J);
        memset(K, 0, sizeof K);
        for (int j = 0; j < m2 && !bad; j++) {         /* H = I + d(J^T mu)/dz */
            memcpy(wp, w, sizeof wp);
            wp[j] = w[j] + DGM_FD_HESS;
            bad = proj_terms(c, wp, S, qd, hp, Jp);
            wp[j] = w[j] - DGM_FD_HESS;
            bad = bad || proj_terms(c, wp, S, qd, hp, Jm);
            for (int r = 0; r < m2; r++) {
                double a = 0.0;
                for (int i = 0; i < n; i++) a += (Jp[i * m2 + r] - Jm[i * m2 + r]) * mu[i];
                K[r * m3 + j] = a / (2.0 * DGM_FD_HESS) + (r == j ? 1.0 : 0.0);
            }
        }
        if (bad) { step = 1e300; break; }
        for (int r = 0; r < m2; r++)                   /* symmetrised */
            for (int j = r + 1; j < m2; j++) {
                double a = 0.5 * (K[r * m3 + j] + K[j * m3 + r]);
                K[r * m3 + j] = K[j * m3 + r] = a;
            }
        for (int i = 0; i < n; i++)
            for (int j = 0; j < m2; j++) {
                K[(m2 + i) * m3 + j] = J[i * m2 + j];  /* J below, J^T right */
                K[j * m3 + m2 + i] = J[i * m2 + j];
            }
        for (int j = 0; j < m2; j++) {                 /* -[(w - z0) + J^T mu; h] */
            double a = w[j] - z0[j];
            for (int i = 0; i < n; i++) a += J[i * m2 + j] * mu[i];
            rhs[j] = -a;
        }
        for (int i = 0; i < n; i++) rhs[m2 + i] = -h[i];
        if (pkm_solve(m3, K, 1, rhs, d)) {
            double Pk[3 * N_ * 3 * N_];
            pkm_pinv(m3, m3, K, 1e-12, Pk);
            pkm_mv(m3, m3, Pk, rhs, d);
        }
        if (!all_finite(m3, d)) { step = 1e300; break; }
        double wmax = 1.0, dmax = 0.0;
        for (int j = 0; j < m2; j++) { w[j] += d[j]; wmax = fmax(wmax, fabs(w[j])); dmax = fmax(dmax, fabs(d[j])); }
        for (int i = 0; i < n; i++) mu[i] += d[m2 + i];
        double last = step;
        step = dmax / wmax;
        if (last <= DGM_ACCEPT_TOL) { step = last; break; }  /* converged, one more step */
    }
    if (step <= DGM_ACCEPT_TOL && proj_on(c, w, S, qd))
        for (int i = 0; i < n; i++) { x[i] = w[i] / S[i]; qa_used[i] = w[n + i]; }
    return 0;
}

/* h_a(x, qa, qd) = 0 in qd from qd (in place), as dgm_newton (unit weights) */
static int passive_newton(const pkm_controller *c, const double *x, const double *qa, double *qd,
                          double *ic) {
    double one[PKM_LA_MAX];
    for (int i = 0; i < PKM_LA_MAX; i++) one[i] = 1.0;
    double qd_in[ND_];
    memcpy(qd_in, qd, sizeof(double) * (size_t)c->nd);
    return lm_solve(c, 1, x, qa, qd_in, qd, one, ic);
}

/* estimators.dgm_passive: the root of h_a nearest the prediction pred_d (a second start
   mirrored through it beyond DGM_MIRROR_TOL); 0 when found (qd set) */
static int passive_nearest(const pkm_controller *c, const double *x, const double *qa,
                           const double *pred_d, double *qd) {
    int nd = c->nd;
    memcpy(qd, pred_d, sizeof(double) * (size_t)nd);
    double ic = 1.0;
    if (passive_newton(c, x, qa, qd, &ic)) return 1;
    double q2[ND_], d1 = 0.0, d2 = 0.0;
    for (int i = 0; i < nd; i++) {
        d1 += (qd[i] - pred_d[i]) * (qd[i] - pred_d[i]);
        q2[i] = 2.0 * pred_d[i] - qd[i];
    }
    if (mirror_needed(d1, ic) && passive_newton(c, x, qa, q2, NULL) == 0) {
        for (int i = 0; i < nd; i++) d2 += (q2[i] - pred_d[i]) * (q2[i] - pred_d[i]);
        if (d2 < d1) { memcpy(qd, q2, sizeof(double) * (size_t)nd); d1 = d2; }
    }
    return 0;
}

/* the least-squares solution of [M (m, n); k^T] y = [r; k.prior] (numpy lstsq, rcond eps) */
static void extended_lstsq(int n, const double *M, const double *k, const double *r,
                           double kprior, double *y) {
    double E[(PKM_LA_MAX) * PKM_LA_MAX], rhs[PKM_LA_MAX], P[PKM_LA_MAX * PKM_LA_MAX];
    memcpy(E, M, sizeof(double) * (size_t)(n * n));
    memcpy(E + n * n, k, sizeof(double) * (size_t)n);
    memcpy(rhs, r, sizeof(double) * (size_t)n);
    rhs[n] = kprior;
    pkm_pinv(n + 1, n, E, DBL_EPSILON * (n + 1), P);
    pkm_mv(n, n + 1, P, rhs, y);
}

/* x moved by whole turns in its angles (c->angles) to within pi of ref: an angle's estimate
   is compared, and followed, modulo 2 pi (as the robots' own DGMs wrap it) */
static void wrap_near(const pkm_controller *c, double *x, const double *ref) {
    for (int i = 0; i < c->n; i++)
        if (c->angles & (1 << i))
            x[i] -= 2.0 * M_PI_ * floor((x[i] - ref[i] + M_PI_) / (2.0 * M_PI_));
}


/* DGMEstimator.estimate: 0, or 1 when the estimate was projected (flag) */
static int estimate_dgm(pkm_controller *c, double t, const double *qa, const double *qa_dot,
                        const state *des, state *s) {
    int n = c->n, nd = c->nd, flag = 0;
    double pred[N_], xd_prior[N_], prev_d[ND_], zero[N_ + ND_] = {0};
    if (!c->have_est) {
        memcpy(pred, des->x, sizeof pred);
        memset(xd_prior, 0, sizeof xd_prior);
        memcpy(prev_d, des->qd, sizeof prev_d);
    } else {
        /* DGMEstimator._prediction: x + xd dt at the second call, then the line through
           the last two estimates (stays on the robot's branch through a type 2 crossing) */
        double dt = t - c->est_t;
        int two = c->have_est >= 2 && c->est_t > c->est_t_prev;
        for (int i = 0; i < n; i++) {
            double v = two ? (c->est_x[i] - c->est_x_prev[i]) / (c->est_t - c->est_t_prev)
                           : c->est_xd[i];
            pred[i] = c->est_x[i] + v * dt;
            xd_prior[i] = c->est_xd[i];
        }
        for (int i = 0; i < nd; i++) prev_d[i] = c->est_qd[i] + c->est_qdd[i] * dt;
    }
    memset(s, 0, sizeof *s);
    memcpy(s->qa, qa, sizeof(double) * (size_t)n);
    memcpy(s->qa_dot, qa_dot, sizeof(double) * (size_t)n);
    memcpy(s->x, pred, sizeof(double) * (size_t)n);
    double ic = 1.0;
    int rc_dgm = dgm_newton(c, qa, s->x, prev_d, &ic);
    if (rc_dgm == 0) {
        wrap_near(c, s->x, pred);
        /* the branch nearest the prediction: Newton's basin near a fold can hold the other
           branch, so also start from the first solution mirrored through the prediction
           and keep the nearer solution (weighted distance), as DGMEstimator's nearest
           branch */
        double x2[N_], d1 = 0.0, d2 = 0.0;
        for (int i = 0; i < n; i++) {
            double a = (s->x[i] - pred[i]) * c->W[i];
            d1 += a * a;
            x2[i] = 2.0 * pred[i] - s->x[i];
        }
        /* only near a fold can another solution be nearer (mirror_needed) */
        if (mirror_needed(d1, ic) && dgm_newton(c, qa, x2, prev_d, NULL) == 0) {
            wrap_near(c, x2, pred);
            for (int i = 0; i < n; i++) {
                double b = (x2[i] - pred[i]) * c->W[i];
                d2 += b * b;
            }
            if (d2 < d1) { memcpy(s->x, x2, sizeof(double) * (size_t)n); d1 = d2; }
        }
    }
    if (rc_dgm) {             /* no root near the prediction: the nearest configuration */
        double qa_used[N_];
        flag = 1;
        if (dgm_project(c, qa, pred, s->x, qa_used, prev_d) == 0) {
            memcpy(s->qa, qa_used, sizeof(double) * (size_t)n);
            wrap_near(c, s->x, pred);
        } else
            memcpy(s->x, pred, sizeof pred);           /* keep the prediction */
    }
    memcpy(s->qd, prev_d, sizeof(double) * (size_t)nd);
    if (nd && passive_nearest(c, s->x, s->qa, prev_d, s->qd)) { memcpy(s->qd, prev_d, sizeof prev_d); flag = 1; }
    pkm_kin k;
    c->m->kinematics(s->x, s->qa, s->qd, zero, zero, zero, c->p, &k);
    double Aw[N_ * N_], kv[N_], rhs[N_], y[N_];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) Aw[i * n + j] = k.A[i * n + j] / c->W[j];
    double sig = pkm_sigma_blend(pkm_inv_cond(n, n, Aw, kv), c->eps_dgm);
    pkm_mv(n, n, k.B, qa_dot, rhs);
    for (int i = 0; i < n; i++) rhs[i] = -rhs[i];
    if (sig > 0 && pkm_solve(n, k.A, 1, rhs, y) == 0)
        for (int i = 0; i < n; i++) s->x_dot[i] += sig * y[i];
    else if (sig > 0) flag = 1;
    if (sig < 1) {
        double nk = 0.0, kp = 0.0;
        for (int i = 0; i < n; i++) { kv[i] /= c->W[i]; nk += kv[i] * kv[i]; }
        nk = sqrt(nk);
        for (int i = 0; i < n; i++) { kv[i] /= nk; kp += kv[i] * xd_prior[i]; }
        extended_lstsq(n, k.A, kv, rhs, kp, y);
        for (int i = 0; i < n; i++) s->x_dot[i] += (1 - sig) * y[i];
    }
    if (!all_finite(n, s->x_dot)) { memcpy(s->x_dot, xd_prior, sizeof xd_prior); flag = 1; }
    if (nd) {
        double kd[ND_], rd[ND_], yd[ND_], qdd_prior[ND_] = {0};
        if (c->have_est) memcpy(qdd_prior, c->est_qdd, sizeof qdd_prior);
        double sp = pkm_sigma_blend(pkm_inv_cond(nd, nd, k.Jd, kd), c->eps_dgm);
        pkm_mv(nd, n, k.Jx, s->x_dot, rd);
        pkm_mv(nd, n, k.Ja, qa_dot, yd);
        for (int i = 0; i < nd; i++) rd[i] -= yd[i];
        if (sp > 0 && pkm_solve(nd, k.Jd, 1, rd, yd) == 0)
            for (int i = 0; i < nd; i++) s->qd_dot[i] += sp * yd[i];
        if (sp < 1) {
            double kp = 0.0;
            for (int i = 0; i < nd; i++) kp += kd[i] * qdd_prior[i];
            extended_lstsq(nd, k.Jd, kd, rd, kp, yd);
            for (int i = 0; i < nd; i++) s->qd_dot[i] += (1 - sp) * yd[i];
        }
    }
    if (c->have_est) {
        memcpy(c->est_x_prev, c->est_x, sizeof c->est_x_prev);
        c->est_t_prev = c->est_t;
    }
    memcpy(c->est_x, s->x, sizeof c->est_x);
    memcpy(c->est_xd, s->x_dot, sizeof c->est_xd);
    memcpy(c->est_qd, s->qd, sizeof c->est_qd);
    memcpy(c->est_qdd, s->qd_dot, sizeof c->est_qdd);
    c->est_t = t;
    c->have_est = c->have_est ? 2 : 1;
    return flag;
}

/* ------------------------------------------------------------------ the step */
static void desired_state(const pkm_controller *c, const double *r, state *s, double *qa_ddot) {
    int n = c->n, nd = c->nd;
    memset(s, 0, sizeof *s);
    memcpy(s->qa, r, sizeof(double) * (size_t)n);
    memcpy(s->qa_dot, r + n, sizeof(double) * (size_t)n);
    memcpy(qa_ddot, r + 2 * n, sizeof(double) * (size_t)n);
    memcpy(s->x, r + 3 * n, sizeof(double) * (size_t)n);
    memcpy(s->x_dot, r + 4 * n, sizeof(double) * (size_t)n);
    memcpy(s->qd, r + 6 * n, sizeof(double) * (size_t)nd);
    memcpy(s->qd_dot, r + 6 * n + nd, sizeof(double) * (size_t)nd);
}

/* The online step of the singularity-robust LQR (pkmcross.control.lqr.SingularityLQR):
   tau = u_bar_k - K_k U_k^T (z_est - z*), k the sample at or before t (zero-order hold; within
   GRID_TOL of a period counts as on it), z* the table's z*_k on the grid and the reference
   sample's state off it; z = (qa, qd, x, qa_dot, qd_dot, x_dot), the estimate's error with the
   passive angles wrapped to (-pi, pi]. Desired estimator: only the measured rows differ. */
static int lqr_torque(pkm_controller *c, double t, const double *qa, const double *qa_dot,
                      const state *des, double *tau) {
    int n = c->n, nd = c->nd, mq = 2 * n + nd, m = 2 * mq, r = 2 * n;
    double kf = (t - c->t0) * c->rate, kr = floor(kf + 0.5);
    int on = fabs(kf - kr) <= GRID_TOL;
    int k = (int)(on ? kr : floor(kf));
    if (k < 0) k = 0;
    if (k > c->n_rows - 1) k = c->n_rows - 1;
    const double *row = c->lqr + (size_t)k * (size_t)c->lw;
    const double *ubar = row, *K = row + n, *U = row + n + n * r, *zt = row + n + n * r + m * r;
    double zs[2 * (2 * PKM_MAX_N + PKM_MAX_ND)], e[2 * (2 * PKM_MAX_N + PKM_MAX_ND)], y[2 * PKM_MAX_N];
    if (on) memcpy(zs, zt, sizeof(double) * (size_t)m);
    else {
        memcpy(zs, des->qa, sizeof(double) * (size_t)n);
        memcpy(zs + n, des->qd, sizeof(double) * (size_t)nd);
        memcpy(zs + n + nd, des->x, sizeof(double) * (size_t)n);
        memcpy(zs + mq, des->qa_dot, sizeof(double) * (size_t)n);
        memcpy(zs + mq + n, des->qd_dot, sizeof(double) * (size_t)nd);
        memcpy(zs + mq + n + nd, des->x_dot, sizeof(double) * (size_t)n);
    }
    memset(e, 0, sizeof e);
    if (c->est == EST_DGM) {
        state s, d0 = *des;
        if (on) {                                  /* the table's sample k seeds the estimator */
            const double *rk = c->rows + (size_t)k * (size_t)c->ss;
            double qdd[PKM_MAX_N];
            desired_state(c, rk, &d0, qdd);
        }
        if (estimate_dgm(c, t, qa, qa_dot, &d0, &s)) c->diag[7] = 1;
        const double *parts[6] = {s.qa, s.qd, s.x, s.qa_dot, s.qd_dot, s.x_dot};
        int lens[6] = {n, nd, n, n, nd, n}, o = 0;
        for (int g = 0; g < 6; g++)
            for (int i = 0; i < lens[g]; i++, o++) e[o] = parts[g][i] - zs[o];
        for (int i = n; i < n + nd; i++)               /* passive angles wrapped */
            e[i] = e[i] - 2.0 * M_PI_ * floor((e[i] + M_PI_) / (2.0 * M_PI_));
        memcpy(c->last_x, s.x, sizeof c->last_x);
        memcpy(c->last_xd, s.x_dot, sizeof c->last_xd);
    } else {
        for (int i = 0; i < n; i++) { e[i] = qa[i] - zs[i]; e[mq + i] = qa_dot[i] - zs[mq + i]; }
        memcpy(c->last_x, zs + n + nd, sizeof(double) * (size_t)n);
        memcpy(c->last_xd, zs + mq + n + nd, sizeof(double) * (size_t)n);
    }
    pkm_mtv(m, r, U, e, y);                             /* y = U^T e */
    for (int i = 0; i < n; i++) {
        double s2 = 0.0;
        for (int j = 0; j < r; j++) s2 += K[i * r + j] * y[j];
        tau[i] = ubar[i] - s2;
        c->last_u[i] = -s2;
    }
    {   /* diagnostics as SingularityLQR's: no blend (sigma's 1), 1/kappa(A W^-1) at z*_k */
        double xk[N_], qk[N_], qdk[ND_ > 0 ? ND_ : 1], zero[N_ + ND_] = {0}, AW[N_ * N_];
        pkm_kin kk;
        memcpy(qk, zt, sizeof(double) * (size_t)n);
        memcpy(qdk, zt + n, sizeof(double) * (size_t)nd);
        memcpy(xk, zt + n + nd, sizeof(double) * (size_t)n);
        c->m->kinematics(xk, qk, qdk, zero, zero, zero, c->p, &kk);
        for (int i = 0; i < n; i++)
            for (int j = 0; j < n; j++) AW[i * n + j] = kk.A[i * n + j] / c->W[j];
        c->diag[0] = c->diag[1] = c->diag[2] = c->diag[3] = c->diag[5] = 1.0;
        c->diag[4] = pkm_inv_cond(n, n, AW, NULL);
    }
    c->diag[6] = BR_LQR;
    return all_finite(n, tau) ? PKM_OK : PKM_NUMERICAL;
}

/* ---- the crossing law (pkmcross.control.crossing.CrossingCTC, docs/crossing.md) ---- */
/* b-hat at t: the last estimate, blended in over blend_s (CrossingCTC._correction) */
static void cr_correction(pkm_controller *c, double t, double *out) {
    int n = c->n;
    if (!c->bl_on) { memcpy(out, c->bhat, sizeof(double) * (size_t)n); return; }
    double f = c->blend_s == 0 ? 1.0 : (t - c->bl_t1) / c->blend_s;
    if (f < 0) f = 0;
    if (f >= 1.0) {
        memcpy(c->bhat, c->bl_new, sizeof c->bhat);
        c->bl_on = 0;
        memcpy(out, c->bhat, sizeof(double) * (size_t)n);
        return;
    }
    for (int i = 0; i < n; i++) out[i] = c->bl_old[i] + f * (c->bl_new[i] - c->bl_old[i]);
}

static double cr_margin(const pkm_controller *c, int k) {
    int n = c->n;
    for (int j = 0; j < c->n_meas; j++) {
        double d = 0.0;
        for (int i = 0; i < n; i++) d += c->cr_n[k * n + i] * c->meas[j * n + i];
        if (fabs(d) >= SAME_NORMAL) return c->margin_after < 0 ? 0.25 * c->cr_m[k] : c->margin_after;
    }
    return c->cr_m[k];
}

/* the window of crossing win_k ended: b-hat += clip(gamma) n (eq. C6), blended in */
static void cr_close(pkm_controller *c, double t) {
    int n = c->n, k = c->win_k;
    c->win_on = 0;
    if (!c->cr_estimate || !isfinite(c->win_g)) return;
    double first = c->cr_m[k], g = c->win_g, old[N_];
    if (first > 0) g = g < -first ? -first : (g > first ? first : g);
    cr_correction(c, t, old);
    c->bl_t1 = t;
    for (int i = 0; i < n; i++) { c->bl_old[i] = old[i]; c->bl_new[i] = old[i] + g * c->cr_n[k * n + i]; }
    c->bl_on = 1;
    if (c->n_meas < PKM_MAX_CROSS) {
        memcpy(c->meas + c->n_meas * n, c->cr_n + k * n, sizeof(double) * (size_t)n);
        c->n_meas++;
    }
}

/* the corrected readings qc and the press's shift of the target (eq. C5; zeros outside the
   windows); 0, or PKM_NUMERICAL (CrossingCTC._torque and _press) */
static int cr_press(pkm_controller *c, double t, const double *qa, const state *des,
                    double *qc, double *shift) {
    int n = c->n;
    double b[N_];
    cr_correction(c, t, b);
    for (int i = 0; i < n; i++) { qc[i] = qa[i] - b[i]; shift[i] = 0.0; }
    if (c->n_cross == 0) return PKM_OK;
    int kn = 0;
    for (int j = 1; j < c->n_cross; j++)
        if (fabs(t - c->cr_t[j]) < fabs(t - c->cr_t[kn])) kn = j;
    /* phi of eq. (C5), press_window: 1 for -T/2 <= t - t_s <= 0, 0 for t - t_s <= -T and
       >= RELEASE T, smoothsteps between */
    double T = c->cr_T[kn], dt = t - c->cr_t[kn];
    double u = dt <= 0.0 ? (-dt - 0.5 * T) / (0.5 * T) : dt / (RELEASE * T);
    if (u < 0) u = 0;
    if (u > 1) u = 1;
    double phi = 1.0 - u * u * (3.0 - 2.0 * u);
    if (c->win_on && (phi == 0.0 || c->win_k != kn)) cr_close(c, c->win_t);
    if (phi == 0.0) return PKM_OK;
    pkm_kin k;
    eval_kin(c, des, &k);
    double AWt[N_ * N_], w[N_];
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) AWt[j * n + i] = k.A[i * n + j] / c->W[j];
    if (!all_finite(n * n, AWt) || !all_finite(n * n, k.B)) return PKM_NUMERICAL;
    pkm_inv_cond(n, n, AWt, w);                      /* w: A W^-1's last left singular vector */
    const double *nrm = c->cr_n + kn * n, *qs = c->cr_q + kn * n;
    double nt[N_], nn = 0.0, dot = 0.0, gamma = 0.0;
    pkm_mtv(n, n, k.B, w, nt);                        /* B^T w */
    for (int i = 0; i < n; i++) { nn += nt[i] * nt[i]; dot += nt[i] * nrm[i]; }
    nn = sqrt(nn);
    const double *Q = c->cr_Q + kn * n * n;
    for (int i = 0; i < n; i++) {                     /* eq. (C6'): n.dq - dq^T Q dq / 2 */
        nt[i] = nn == 0 ? nrm[i] : (dot >= 0 ? nt[i] / nn : -nt[i] / nn);
        double di = qc[i] - qs[i], qd = 0.0;
        for (int j = 0; j < n; j++) qd += Q[i * n + j] * (qc[j] - qs[j]);
        gamma += nrm[i] * di - 0.5 * di * qd;
    }
    if (!c->win_on) { c->win_on = 1; c->win_k = kn; c->win_g = gamma; }
    else if (gamma > c->win_g) c->win_g = gamma;
    c->win_t = t;
    double m = cr_margin(c, kn) * phi;
    for (int i = 0; i < n; i++) shift[i] = m * nt[i];
    return PKM_OK;
}

/* tau of the law at the reference sample r; 0, or PKM_NUMERICAL */
static int compute(pkm_controller *c, double t, const double *qa, const double *qa_dot,
                   const double *r, double *tau) {
    int n = c->n, nd = c->nd;
    state des, s;
    double qtdd[N_], u[N_], e[N_], ed[N_], Mm[N_ * N_], h[N_];
    pkm_kin k;
    pkm_dyn d;
    desired_state(c, r, &des, qtdd);
    double qc[N_], shift[N_];
    if (c->law == LAW_CROSSING) {              /* corrected readings, the press's target */
        if (cr_press(c, t, qa, &des, qc, shift)) return PKM_NUMERICAL;
        qa = qc;
        for (int i = 0; i < n; i++) des.qa[i] += shift[i];
    }
    for (int i = 0; i < n; i++) { e[i] = des.qa[i] - qa[i]; ed[i] = des.qa_dot[i] - qa_dot[i]; }
    if (c->law == LAW_CROSSING)                /* the model's terms at the planned state */
        for (int i = 0; i < n; i++) des.qa[i] -= shift[i];
    double *dg = c->diag;
    for (int i = 0; i < PKM_N_DIAG; i++) dg[i] = 0.0;
    memset(c->last_u, 0, sizeof c->last_u);
    if (c->law == LAW_LQR) return lqr_torque(c, t, qa, qa_dot, &des, tau);
    if (c->law == LAW_PD) {
        c->m->dynamics(des.x, des.qa, des.qd, des.x_dot, des.qa_dot, des.qd_dot, c->p, c->vc, &d);
        double a[N_], b[N_];
        pkm_mv(n, n, c->Kp, e, a);
        pkm_mv(n, n, c->Kd, ed, b);
        for (int i = 0; i < n; i++) tau[i] = a[i] + b[i] + d.ca[i];
        dg[0] = dg[1] = dg[2] = dg[3] = dg[4] = dg[5] = 1.0;
        dg[6] = BR_PD;
        memcpy(c->last_x, des.x, sizeof c->last_x);
        memcpy(c->last_xd, des.x_dot, sizeof c->last_xd);
        return all_finite(n, tau) ? PKM_OK : PKM_NUMERICAL;
    }
    /* u = q_t'' + Kd (q_t' - qa') + Kp (q_t - qa), eq. (55) */
    pkm_mv(n, n, c->Kd, ed, u);
    pkm_mv(n, n, c->Kp, e, h);
    for (int i = 0; i < n; i++) u[i] += qtdd[i] + h[i];
    memcpy(c->last_u, u, sizeof(double) * (size_t)n);
    if (c->est == EST_DGM) {
        if (estimate_dgm(c, t, qa, qa_dot, &des, &s)) dg[7] = 1;
    } else {
        s = des;
    }
    memcpy(c->last_x, s.x, sizeof c->last_x);
    memcpy(c->last_xd, s.x_dot, sizeof c->last_xd);
    eval_kin(c, &s, &k);
    c->m->dynamics(s.x, s.qa, s.qd, s.x_dot, s.qa_dot, s.qd_dot, c->p, c->vc, &d);
    pkm_weight_terms(&k, &d, n, nd, c->W);
    if (!all_finite(n * n, k.A) || !all_finite(n * n, k.B) || !all_finite(nd * nd, k.Jd))
        return PKM_NUMERICAL;
    double vn[N_], vd[ND_];
    double ikA = pkm_inv_cond(n, n, k.A, vn);
    double ikJ = nd ? pkm_inv_cond(nd, nd, k.Jd, vd) : 1.0;
    dg[4] = ikA; dg[5] = ikJ;
    if (c->law == LAW_CLASSIC) {
        if (pkm_joint_space_classical(&k, &d, n, nd, c->rcond, Mm, h)) return PKM_NUMERICAL;
        pkm_mv(n, n, Mm, u, tau);
        double big = DBL_MAX / 1e10;
        for (int i = 0; i < n; i++) {
            tau[i] += h[i];
            if (tau[i] > big) tau[i] = big;
            if (tau[i] < -big) tau[i] = -big;
        }
        dg[0] = dg[1] = dg[2] = dg[3] = 1.0;
        dg[6] = BR_CLASSICAL;
        return all_finite(n, tau) ? PKM_OK : PKM_NUMERICAL;
    }
    double sg = pkm_sigma_blend(ikA, c->eps), sgs = pkm_sigma_blend(ikA, c->eps_s);
    double sp = pkm_sigma_blend(ikJ, c->eps_p), sps = pkm_sigma_blend(ikJ, c->eps_sp);
    dg[0] = sg; dg[1] = sgs; dg[2] = sp; dg[3] = sps;
    double pinv[N_ * ND_], JTt[ND_ * N_], Wc[N_ * N_], w0c[N_];
    int have_kernel = 1, rc;
    if (sp < 1.0 && c->form == FORM_EQ20) {
        rc = pkm_joint_space_lpjts_lambda(&k, &d, n, nd, sp, sps, 1e-13, c->row_scale, Mm, h);
        have_kernel = 0;
        dg[6] = BR_LPJTS;
    } else if (sp < 1.0) {
        rc = pkm_joint_space_lpjts(&k, &d, n, nd, sp, sps, 1e-13, c->row_scale, Mm, h, pinv, JTt);
        dg[6] = BR_LPJTS;
    } else {
        rc = pkm_joint_space_type2(&k, &d, n, nd, sg, sgs, 1e-13, c->row_scale, vn, Mm, h, pinv,
                                   JTt, Wc, w0c);
        dg[6] = BR_TYPE2;
    }
    if (rc) return PKM_NUMERICAL;
    if (c->has_v && have_kernel) {                 /* h += (I - pinv JTt) v, eq. (19) */
        double PJ[N_ * N_], w[N_];
        int m2 = (dg[6] == BR_TYPE2) ? n : nd;
        pkm_mm(n, m2, n, pinv, JTt, PJ);
        for (int i = 0; i < n; i++) PJ[i * n + i] -= 1.0;
        pkm_mv(n, n, PJ, c->v, w);
        for (int i = 0; i < n; i++) h[i] -= w[i];
    }
    pkm_mv(n, n, Mm, u, tau);
    for (int i = 0; i < n; i++) tau[i] += h[i];
    if (dg[6] == BR_TYPE2) {       /* |vn^T w| / |w|, w = W u + w0 (SingularityCTC._torque) */
        double w[N_], nw = 0.0, vw = 0.0;
        pkm_mv(n, n, Wc, u, w);
        for (int i = 0; i < n; i++) { w[i] += w0c[i]; nw += w[i] * w[i]; vw += vn[i] * w[i]; }
        nw = sqrt(nw);
        dg[9] = nw > 0 ? fabs(vw) / nw : 0.0;
    }
    return all_finite(n, tau) ? PKM_OK : PKM_NUMERICAL;
}

static int hold(pkm_controller *c, int code, double *tau) {
    memcpy(tau, c->last_tau, sizeof(double) * (size_t)c->n);
    for (int i = 0; i < PKM_N_DIAG; i++) c->diag[i] = 0.0;
    c->diag[6] = BR_HOLD;
    c->diag[8] = code;
    return code;
}

int pkm_step_desired(pkm_controller *c, double t, const double *qa, const double *qa_dot,
                     const double *sample, double *tau) {
    if (!c || !qa || !qa_dot || !sample || !tau) return PKM_NULL;
    int n = c->n;
    if (!isfinite(t)) return hold(c, PKM_BAD_TIME, tau);
    if (!all_finite(n, qa) || !all_finite(n, qa_dot)) return hold(c, PKM_BAD_READING, tau);
    if (!all_finite(c->ss, sample)) return hold(c, PKM_BAD_DESIRED, tau);
    double out[N_];
    int rc = compute(c, t, qa, qa_dot, sample, out);
    if (rc != PKM_OK) return hold(c, rc, tau);
    int limited = 0;
    if (c->has_limit) {
        for (int i = 0; i < n; i++) {
            double l = c->limit[i];
            if (out[i] > l || out[i] < -l) { out[i] = out[i] > l ? l : -l; limited = 1; }
        }
    }
    if (limited) c->diag[7] += 2;
    memcpy(c->last_tau, out, sizeof(double) * (size_t)n);
    memcpy(tau, out, sizeof(double) * (size_t)n);
    return PKM_OK;
}

int pkm_step(pkm_controller *c, double t, const double *qa, const double *qa_dot, double *tau) {
    if (!c || !qa || !qa_dot || !tau) return PKM_NULL;
    double r[6 * N_ + 3 * ND_];
    if (!isfinite(t)) return hold(c, PKM_BAD_TIME, tau);
    if (!all_finite(c->n, qa) || !all_finite(c->n, qa_dot)) return hold(c, PKM_BAD_READING, tau);
    if (pkm_sample(c, t, r) != PKM_OK) return hold(c, PKM_BAD_TIME, tau);
    return pkm_step_desired(c, t, qa, qa_dot, r, tau);
}
