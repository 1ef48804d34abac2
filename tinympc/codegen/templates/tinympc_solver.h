/* tinympc generated solver: the public interface.
 *
 * One solver instance with statically allocated data and workspace (no malloc).
 * Typical loop:
 *
 *     tinympc_set_x0(x);            // measured state, TINYMPC_NX numbers
 *     tinympc_solve();              // warm-started from the previous solve
 *     u = tinympc_u0();             // first input, TINYMPC_NU numbers
 *
 * Arrays are row-major and stage-major, as in the Python package: a stage-wise
 * argument is either one stage (stagewise = 0, applied to every stage) or all
 * stages (stagewise = 1): (TINYMPC_N, n) for states, (TINYMPC_N - 1, m) for inputs.
 * Every setter validates its input and leaves the solver unchanged on error.
 */
#ifndef TINYMPC_SOLVER_H
#define TINYMPC_SOLVER_H

#include "tinympc_core.h"
#include "tinympc_data.h"

/* Return codes besides TINY_OK and TINY_ERROR_EMPTY_SET (tinympc_core.h). */
#define TINYMPC_ERROR_DATA (-2)     /* NaN, inverted bounds, empty set, ... */

/* Initial state x_1 (TINYMPC_NX). */
int tinympc_set_x0(const tiny_float *x0);
/* References: cost 1/2 (x - x_ref)' Q (x - x_ref) (Qf at the last stage), same for u. */
int tinympc_set_x_ref(const tiny_float *x_ref, int stagewise);
int tinympc_set_u_ref(const tiny_float *u_ref, int stagewise);
#if !TINYMPC_CONSTANT_SETS
/* Bounds (+-INFINITY: none). */
int tinympc_set_x_bounds(const tiny_float *lower, const tiny_float *upper, int stagewise);
int tinympc_set_u_bounds(const tiny_float *lower, const tiny_float *upper, int stagewise);
#if TINYMPC_PX > 0
/* Halfspaces G x <= h: G (TINYMPC_PX, n), h (TINYMPC_PX) per stage; h = +INFINITY disables a row. */
int tinympc_set_x_halfspaces(const tiny_float *G, const tiny_float *h, int stagewise);
#endif
#if TINYMPC_PU > 0
int tinympc_set_u_halfspaces(const tiny_float *G, const tiny_float *h, int stagewise);
#endif
#endif

#if TINYMPC_TIME_VARYING
/* A new linearization computed on the host (tinympc.TinyMPC.update(A=..., B=..., f=...)):
 * A (N-1, n, n), B (N-1, n, m), f (N-1, n) per transition and the Riccati caches of every
 * rho of the ladder, K (NUM_RHO, N-1, m, n), C1 (NUM_RHO, N-1, m, m), Pf (NUM_RHO, N-1, n)
 * (the solver's caches[i].K, C1, Pf one rho after the other). Copied in; the warm start is
 * kept. Q_k, R_k, Qf and the references are unchanged. */
int tinympc_set_linearization(const tiny_float *A, const tiny_float *B, const tiny_float *f,
                              const tiny_float *K, const tiny_float *C1, const tiny_float *Pf);
#endif

/* Solve from the current x0. Returns TINY_OK or TINY_ERROR_EMPTY_SET; the
 * outcome is tinympc_status(): TINY_SOLVED, TINY_MAX_ITER_REACHED,
 * TINY_TIME_LIMIT_REACHED or TINY_PRIMAL_INFEASIBLE. */
int tinympc_solve(void);
/* Forget the previous solution: the next solve starts cold at the initial rho. */
void tinympc_reset(void);

const tiny_float *tinympc_u0(void);   /* u_1, TINYMPC_NU numbers */
const tiny_float *tinympc_x(void);    /* (TINYMPC_N, TINYMPC_NX) state trajectory */
const tiny_float *tinympc_u(void);    /* (TINYMPC_N - 1, TINYMPC_NU) inputs */
int tinympc_status(void);
int tinympc_iterations(void);
/* 1 when x, u of the last solve are a verified polish (its multipliers in
 * tinympc_ws.polish), 0 for ADMM's iterate; the residuals of the last solve. */
int tinympc_polished(void);
tiny_float tinympc_primal_residual(void);
tiny_float tinympc_dual_residual(void);
tiny_float tinympc_rho(void);         /* rho in use (from the cached ladder) */
/* The settings (tolerances, max_iter, ...), as generated; may be changed in place
 * (time_limit only when generated with one, TINYMPC_TIME_LIMIT 1: without, config.mk builds
 * the core with -DTINY_NO_TIME_LIMIT, which never reads the clock). */
tiny_settings *tinympc_settings(void);

/* Warm start (Settings.warm_start, shift_warm_start), as generated. */
extern int tinympc_warm_start;
extern int tinympc_shift_warm_start;

#if TINYMPC_TIME_LIMIT
/* Seconds from an arbitrary origin, monotonic: provided by the application
 * when the solver was generated with a time limit. */
double tinympc_clock(void *ctx);
#endif

#endif
