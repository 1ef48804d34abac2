/* tinympc generated solver: the interface of tinympc_solver.h over the C core.
 *
 * What tinympc.TinyMPC does around the engine in Python (tinympc/solver.py) is
 * done here: references folded into the linear cost (MPCProblem.linear_terms),
 * input validation (tinympc/sets.py StageSets), warm start shift or reset, and
 * the x_1 = x0 feasibility check; the iteration itself is tiny_solve. */
#include <math.h>
#include <stddef.h>

#include "tinympc_solver.h"

#define NX TINYMPC_NX
#define NU TINYMPC_NU
#define NK TINYMPC_N

int tinympc_warm_start = TINYMPC_WARM_START;
int tinympc_shift_warm_start = TINYMPC_SHIFT_WARM_START;

static int has_solution = 0;
static tiny_info info;   /* static: zero-initialised */

/* Scaled data (Settings.scaling, tinympc/scaling.py): the core runs on x^ = S x, u^ = T u
 * (tinympc_scale_x = diag S, tinympc_scale_u = diag T); the setters take and the outputs
 * give the stated problem's units.  Unscaled: factors of 1, which the compiler folds. */
#if TINYMPC_SCALED
#define SCALE_X(i) tinympc_scale_x[i]
#define SCALE_U(i) tinympc_scale_u[i]
#define SCALES_X tinympc_scale_x
#define SCALES_U tinympc_scale_u
#define UNSCALES_X tinympc_unscale_x
#define UNSCALES_U tinympc_unscale_u
static tiny_float out_x[NK * NX], out_u[(NK - 1) * NU];
#else
#define SCALE_X(i) ((tiny_float)1)
#define SCALE_U(i) ((tiny_float)1)
#define SCALES_X NULL
#define SCALES_U NULL
#define UNSCALES_X NULL
#define UNSCALES_U NULL
#endif

static int all_finite(const tiny_float *v, int count)
{
    int i;
    for (i = 0; i < count; ++i) {
        if (!isfinite(v[i])) {
            return 0;
        }
    }
    return 1;
}

int tinympc_set_x0(const tiny_float *x0)
{
    int i;
    if (!all_finite(x0, NX)) {
        return TINYMPC_ERROR_DATA;
    }
    for (i = 0; i < NX; ++i) {
        tinympc_ws.x0[i] = x0[i] * SCALE_X(i);
    }
    return TINY_OK;
}

/* q_k = q_lin_k - W x_ref_k with W = Q_k (Qf at the last stage; Q_k per stage when the
 * model is time-varying). */
int tinympc_set_x_ref(const tiny_float *x_ref, int stagewise)
{
    int k, i, j;
    if (!all_finite(x_ref, stagewise ? NK * NX : NX)) {
        return TINYMPC_ERROR_DATA;
    }
    for (k = 0; k < NK; ++k) {
        const tiny_float *xr = stagewise ? x_ref + k * NX : x_ref;
        const tiny_float *W = (k == NK - 1) ? tinympc_data.model.Qf
                              : TINY_MODEL_STAGE(&tinympc_data.model, Q, k, NX * NX);
        for (i = 0; i < NX; ++i) {
            tiny_float s = 0;
            for (j = 0; j < NX; ++j) {
                s += W[i * NX + j] * (xr[j] * SCALE_X(j));
            }
#if TINYMPC_HAS_LINEAR_COST
            tinympc_ws.q[k * NX + i] = tinympc_q_lin[k * NX + i] - s;
#else
            tinympc_ws.q[k * NX + i] = -s;
#endif
        }
    }
    return TINY_OK;
}

int tinympc_set_u_ref(const tiny_float *u_ref, int stagewise)
{
    int k, i, j;
    if (!all_finite(u_ref, stagewise ? (NK - 1) * NU : NU)) {
        return TINYMPC_ERROR_DATA;
    }
    for (k = 0; k < NK - 1; ++k) {
        const tiny_float *ur = stagewise ? u_ref + k * NU : u_ref;
        const tiny_float *R = TINY_MODEL_STAGE(&tinympc_data.model, R, k, NU * NU);
        for (i = 0; i < NU; ++i) {
            tiny_float s = 0;
            for (j = 0; j < NU; ++j) {
                s += R[i * NU + j] * (ur[j] * SCALE_U(j));
            }
#if TINYMPC_HAS_LINEAR_COST
            tinympc_ws.r[k * NU + i] = tinympc_r_lin[k * NU + i] - s;
#else
            tinympc_ws.r[k * NU + i] = -s;
#endif
        }
    }
    return TINY_OK;
}

#if TINYMPC_TIME_VARYING
static void copy_into(tiny_float *dst, const tiny_float *src, long count)
{
    long i;
    for (i = 0; i < count; ++i) {
        dst[i] = src[i];
    }
}

int tinympc_set_linearization(const tiny_float *A, const tiny_float *B, const tiny_float *f,
                              const tiny_float *K, const tiny_float *C1, const tiny_float *Pf)
{
    const long S = NK - 1, R = TINYMPC_NUM_RHO;
    if (!all_finite(A, (int)(S * NX * NX)) || !all_finite(B, (int)(S * NX * NU))
        || !all_finite(f, (int)(S * NX)) || !all_finite(K, (int)(R * S * NU * NX))
        || !all_finite(C1, (int)(R * S * NU * NU)) || !all_finite(Pf, (int)(R * S * NX))) {
        return TINYMPC_ERROR_DATA;
    }
    copy_into(tinympc_model_A, A, S * NX * NX);
    copy_into(tinympc_model_B, B, S * NX * NU);
    copy_into(tinympc_model_f, f, S * NX);
    copy_into(tinympc_cache_K, K, R * S * NU * NX);
    copy_into(tinympc_cache_C1, C1, R * S * NU * NU);
    copy_into(tinympc_cache_Pf, Pf, R * S * NX);
    if (tinympc_ws.polish != NULL) {
        tinympc_ws.polish->factor_valid = 0;   /* the kept factorisation is of the old model */
    }
    return TINY_OK;
}
#endif

#if !TINYMPC_CONSTANT_SETS
static tiny_float absval(tiny_float v) { return v < 0 ? -v : v; }

/* v[j] times s[j] (s NULL: 1). */
static tiny_float times(const tiny_float *v, const tiny_float *s, int j)
{
    return s ? v[j] * s[j] : v[j];
}

/* One stage of a set is valid (tinympc/sets.py StageSets): lower <= upper, no
 * +inf lower / -inf upper, no NaN; used halfspace rows finite, nonzero and
 * meeting the box (min over the box of g'v <= h).  The bounds are lo * bs, hi * bs and
 * the rows G_ij * gs_j (bs, gs NULL: as given): the core's units. */
static int stage_valid(int dim, int p, const tiny_float *lo, const tiny_float *hi,
                       const tiny_float *G, const tiny_float *h, const tiny_float *bs,
                       const tiny_float *gs)
{
    int i, j;
    for (j = 0; j < dim; ++j) {
        if (isnan(lo[j]) || isnan(hi[j]) || lo[j] > hi[j] || lo[j] == INFINITY
            || hi[j] == -INFINITY) {
            return 0;
        }
    }
    for (i = 0; i < p; ++i) {
        tiny_float row[TINYMPC_ROW_MAX], lowest = 0, hu = h[i];
        int nonzero;
        if (isnan(h[i]) || h[i] == -INFINITY) {
            return 0;
        }
        if (h[i] == INFINITY) {
            continue;
        }
        for (j = 0; j < dim; ++j) {
            row[j] = times(G + i * dim, gs, j);
            if (!isfinite(row[j])) {
                return 0;
            }
        }
        tiny_unit_row(row, &hu, dim);      /* the check in the row's distance, as StageSets */
        nonzero = 0;
        for (j = 0; j < dim; ++j) {
            nonzero |= row[j] != 0;
            if (row[j] > 0) {
                lowest += row[j] * times(lo, bs, j);
            } else if (row[j] < 0) {
                lowest += row[j] * times(hi, bs, j);
            }
        }
        if (!nonzero || !isfinite(hu)   /* a zero row, or one whose norm is beyond range */
            || lowest > hu + TINYMPC_SET_TOL * (absval(hu) > 1 ? absval(hu) : 1)) {
            return 0;
        }
    }
    return 1;
}

/* New bounds lo, hi (the stated units) into lower, upper (the core's: times scale, or as
 * given with scale NULL). */
static int set_bounds(tiny_float *lower, tiny_float *upper, const tiny_sets *sets,
                      const tiny_float *lo, const tiny_float *hi, int stagewise,
                      const tiny_float *scale)
{
    int k, j, d = sets->dim, p = sets->num_halfspaces;
    for (k = 0; k < sets->stages; ++k) {
        const tiny_float *l = stagewise ? lo + k * d : lo;
        const tiny_float *u = stagewise ? hi + k * d : hi;
        if (!stage_valid(d, p, l, u, p ? sets->G + k * p * d : NULL, p ? sets->h + k * p : NULL,
                         scale, NULL)) {
            return TINYMPC_ERROR_DATA;
        }
    }
    for (k = 0; k < sets->stages; ++k) {
        const tiny_float *l = stagewise ? lo + k * d : lo;
        const tiny_float *u = stagewise ? hi + k * d : hi;
        for (j = 0; j < d; ++j) {
            lower[k * d + j] = times(l, scale, j);
            upper[k * d + j] = times(u, scale, j);
        }
    }
    return TINY_OK;
}

/* New constraint data: the polish's kept factorisation no longer applies. */
static int sets_changed(int ret)
{
    if (ret == TINY_OK && tinympc_ws.polish != NULL) {
        tinympc_ws.polish->factor_valid = 0;
    }
    return ret;
}

int tinympc_set_x_bounds(const tiny_float *lower, const tiny_float *upper, int stagewise)
{
    return sets_changed(set_bounds(tinympc_x_lower, tinympc_x_upper, &tinympc_data.x_sets,
                                   lower, upper, stagewise, SCALES_X));
}

int tinympc_set_u_bounds(const tiny_float *lower, const tiny_float *upper, int stagewise)
{
    int ret = set_bounds(tinympc_u_lower, tinympc_u_upper, &tinympc_data.u_sets, lower, upper,
                         stagewise, SCALES_U);
#if TINYMPC_SCALED
    if (ret == TINY_OK) {   /* the stated box, which the output is clipped to */
        int k, j;
        for (k = 0; k < NK - 1; ++k) {
            for (j = 0; j < NU; ++j) {
                tinympc_u_stated_lower[k * NU + j] = stagewise ? lower[k * NU + j] : lower[j];
                tinympc_u_stated_upper[k * NU + j] = stagewise ? upper[k * NU + j] : upper[j];
            }
        }
    }
#endif
    return sets_changed(ret);
}

#if TINYMPC_PX > 0 || TINYMPC_PU > 0
/* New rows G v <= h (the stated units) into Gs, hs (the core's: G's columns times
 * unscale, the inverse scale, or as given with unscale NULL). */
static int set_halfspaces(tiny_float *Gs, tiny_float *hs, const tiny_sets *sets,
                          const tiny_float *G, const tiny_float *h, int stagewise,
                          const tiny_float *unscale)
{
    int k, i, d = sets->dim, p = sets->num_halfspaces;
    for (k = 0; k < sets->stages; ++k) {
        const tiny_float *Gk = stagewise ? G + k * p * d : G;
        const tiny_float *hk = stagewise ? h + k * p : h;
        if (!stage_valid(d, p, sets->lower + k * d, sets->upper + k * d, Gk, hk, NULL,
                         unscale)) {
            return TINYMPC_ERROR_DATA;
        }
    }
    for (k = 0; k < sets->stages; ++k) {
        const tiny_float *Gk = stagewise ? G + k * p * d : G;
        for (i = 0; i < p * d; ++i) {     /* entry i of the rows: column i % d */
            Gs[k * p * d + i] = unscale ? Gk[i] * unscale[i % d] : Gk[i];
        }
        for (i = 0; i < p; ++i) {
            hs[k * p + i] = stagewise ? h[k * p + i] : h[i];
            if (hs[k * p + i] != INFINITY) {    /* unit rows, as tiny_sets holds them */
                tiny_unit_row(Gs + (k * p + i) * d, hs + k * p + i, d);
            }
        }
    }
    return TINY_OK;
}
#endif

#if TINYMPC_PX > 0
int tinympc_set_x_halfspaces(const tiny_float *G, const tiny_float *h, int stagewise)
{
    return sets_changed(set_halfspaces(tinympc_x_G, tinympc_x_h, &tinympc_data.x_sets, G, h,
                                       stagewise, UNSCALES_X));
}
#endif

#if TINYMPC_PU > 0
int tinympc_set_u_halfspaces(const tiny_float *G, const tiny_float *h, int stagewise)
{
    return sets_changed(set_halfspaces(tinympc_u_G, tinympc_u_h, &tinympc_data.u_sets, G, h,
                                       stagewise, UNSCALES_U));
}
#endif
#endif /* !TINYMPC_CONSTANT_SETS */

#if TINYMPC_SCALED
/* x = S^-1 x^, u = T^-1 u^ clipped to the stated input box (tinympc_u_stated_lower,
 * upper: u^ is in the core's box, so only round-off is clipped). */
static void unscale_outputs(void)
{
    int k, i;
    for (k = 0; k < NK; ++k) {
        for (i = 0; i < NX; ++i) {
            out_x[k * NX + i] = tinympc_ws.x[k * NX + i] * tinympc_unscale_x[i];
        }
    }
    for (k = 0; k < NK - 1; ++k) {
        for (i = 0; i < NU; ++i) {
            const int j = k * NU + i;
            const tiny_float lo = tinympc_u_stated_lower[j], hi = tinympc_u_stated_upper[j];
            const tiny_float v = tinympc_ws.u[j] * tinympc_unscale_u[i];
            out_u[j] = v < lo ? lo : (v > hi ? hi : v);
        }
    }
}
#endif

int tinympc_solve(void)
{
    int ret;
    if (tinympc_ws.polish != NULL && tinympc_ws.polish->active_len == 0) {
        tiny_polish_bind_masks(tinympc_ws.polish, NX, NU, NK, TINYMPC_PX, TINYMPC_PU);
    }
    if (!tinympc_warm_start || info.status == TINY_PRIMAL_INFEASIBLE) {
        /* cold after a primal infeasible solve too: ADMM's duals grow without bound on an
         * infeasible problem, and the next (feasible) one would start from them */
        tinympc_reset();
    } else if (has_solution && tinympc_shift_warm_start) {
        tiny_shift(&tinympc_data, &tinympc_ws);
    }
    /* x_1 = x0 is data: tiny_solve checks it and the first transition (tiny_x0_violation)
     * at the primal tolerance; an infeasible x0 is primal infeasible. */
    ret = tiny_solve(&tinympc_data, &tinympc_settings_data, &tinympc_ws, &info);
    has_solution = 1;
#if TINYMPC_SCALED
    unscale_outputs();
#endif
    return ret;
}

void tinympc_reset(void)
{
    tiny_reset(&tinympc_data, &tinympc_ws);
    tinympc_ws.rho_index = TINYMPC_RHO_HOME;
    has_solution = 0;
}

#if TINYMPC_SCALED
const tiny_float *tinympc_u0(void) { return out_u; }
const tiny_float *tinympc_x(void) { return out_x; }
const tiny_float *tinympc_u(void) { return out_u; }
#else
const tiny_float *tinympc_u0(void) { return tinympc_ws.u; }
const tiny_float *tinympc_x(void) { return tinympc_ws.x; }
const tiny_float *tinympc_u(void) { return tinympc_ws.u; }
#endif
int tinympc_status(void) { return info.status; }
int tinympc_iterations(void) { return info.iterations; }
int tinympc_polished(void) { return info.polished; }
tiny_float tinympc_primal_residual(void) { return info.primal_residual; }
tiny_float tinympc_dual_residual(void) { return info.dual_residual; }
tiny_float tinympc_rho(void) { return tinympc_data.caches[tinympc_ws.rho_index].rho; }
tiny_settings *tinympc_settings(void) { return &tinympc_settings_data; }
