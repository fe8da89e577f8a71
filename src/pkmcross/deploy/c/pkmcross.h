/* pkmcross.h: the control step of a pkmcross controller, as a dependency-free C99 library.

   A controller file (controller.pkm, written by `pkmcross export`) holds the robot's
   parameters, the control law and its gains and thresholds, and the reference sampled on
   the export rate's grid. The library depends on libm only, allocates only in pkm_open,
   makes no system call after it and keeps no global state: two controllers in one process
   are independent. Not thread-safe per controller (one controller, one thread). */
#ifndef PKMCROSS_H
#define PKMCROSS_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

typedef struct pkm_controller pkm_controller;
/* Reads a controller written by `pkmcross export`; NULL and a message in err on failure. */
pkm_controller *pkm_open(const char *path, char *err, size_t err_len);
int  pkm_n_dof(const pkm_controller *c);
void pkm_reset(pkm_controller *c);
/* Torques for time t (s) and encoder readings; returns 0 when computed, > 0 when the input was
   refused and tau holds the previous torque (the code says why), < 0 on an internal error. */
int  pkm_step(pkm_controller *c, double t, const double *qa, const double *qa_dot, double *tau);
void pkm_close(pkm_controller *c);

/* ---- additions ---- */
/* return codes of pkm_step */
#define PKM_OK 0
#define PKM_BAD_READING 1      /* qa or qa_dot holds NaN or Inf */
#define PKM_BAD_TIME 2         /* t is not finite or outside the reference [t_start, t_end] */
#define PKM_NUMERICAL 3        /* the model could not be evaluated (non-finite terms) */
#define PKM_BAD_DESIRED 4      /* pkm_step_desired: the given sample holds NaN or Inf */
#define PKM_NULL -1            /* a NULL controller or array */
/* A short English text of a pkm_step code. */
const char *pkm_strerror(int code);
/* Like pkm_open, from a controller file already in memory (len bytes); the bytes are
   copied, data may be freed afterwards. */
pkm_controller *pkm_open_buffer(const void *data, size_t len, char *err, size_t err_len);
/* Number of passive joints with dynamics, and the reference: first and last time (s) and
   its rate (Hz). */
int  pkm_n_d(const pkm_controller *c);
double pkm_t_start(const pkm_controller *c);
double pkm_t_end(const pkm_controller *c);
double pkm_rate(const pkm_controller *c);
/* Length of a reference sample: 3*n_dof + 3*n_dof + 3*n_d doubles, in the order
   qa, qa_dot, qa_ddot, x, x_dot, x_ddot, qd, qd_dot, qd_ddot. */
int  pkm_sample_size(const pkm_controller *c);
/* The reference sample at t, as pkm_step uses it (a row on the grid, interpolated off it);
   returns 0 or PKM_BAD_TIME. */
int  pkm_sample(const pkm_controller *c, double t, double *sample);
/* pkm_step with the reference sample given by the caller (a loop that samples its own
   reference); the controller's own reference is not read. */
int  pkm_step_desired(pkm_controller *c, double t, const double *qa, const double *qa_dot,
                      const double *sample, double *tau);
/* Diagnostics of the last pkm_step, PKM_N_DIAG doubles: sigma, sigma_s, sigma_p, sigma_sp,
   1/kappa(A), 1/kappa(J_d), branch (0 type 2, 1 LPJTS, 2 classical, 3 PD, 4 held), flags
   (1: the DGM estimate was projected, 2: torque limited), code of the step, and the type 2
   criterion's residual |v_n^T w| / |w|, w = W u + w0 (0 off the type 2 branch). */
#define PKM_N_DIAG 10
void pkm_diagnostics(const pkm_controller *c, double *out);
/* The platform pose x and velocity x_dot (n_dof each) the last computed step used: the
   reference's (desired estimator) or the DGM estimate. */
void pkm_estimate(const pkm_controller *c, double *x, double *x_dot);
/* The auxiliary control the last computed step used (n_dof): u of eq. (55) for the singular
   and classic laws (rad/s^2 or m/s^2), zeros for pd, the LQR's feedback torque -K y (N m). */
void pkm_auxiliary(const pkm_controller *c, double *u);
/* The crossing law: the calibration offsets b (n_dof) its readings are corrected by, the
   known ones plus those measured at the crossings so far (docs/crossing.md); the file's
   known offsets (zeros) for the other laws. */
void pkm_offset_estimate(const pkm_controller *c, double *b);

#ifdef __cplusplus
}
#endif
#endif
