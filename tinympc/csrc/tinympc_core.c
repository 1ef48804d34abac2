/*
 * tinympc_core.c -- the ADMM iteration of TinyMPC in plain C99.
 *
 * Mirrors tinympc/engine/numpy_engine.py (the reference) step by step, and
 * tinympc/sets.py for the projections; see tinympc_core.h for the API and the
 * data layout, docs/c_core.md for the design.
 *
 * No allocation, no recursion, no I/O; only <math.h> (and the freestanding <stddef.h>).
 */
#include "tinympc_core.h"

#include <math.h>
#include <stddef.h>
#include <string.h>

#ifdef TINY_USE_FLOAT
#define TINY_SQRT sqrtf
#define TINY_LOG logf
#define TINY_FABS fabsf
#define TINY_INF ((tiny_float)INFINITY)
#define TINY_LIT(x) x##f
#define TINY_EPS TINY_LIT(1.1920929e-7)   /* FLT_EPSILON */
#else
#define TINY_SQRT sqrt
#define TINY_LOG log
#define TINY_FABS fabs
#define TINY_INF ((tiny_float)INFINITY)
#define TINY_LIT(x) x
#define TINY_EPS 2.220446049250313e-16  /* DBL_EPSILON */
#endif

#define TINY_TINY TINY_LIT(1e-30)
/* Functions that run rarely (the infeasibility certificate, the polish's repairs): optimised
 * for size (GCC's cold), 0.4 kB of the Cortex-M4 build's flash, where the budget is 64 kB.
 * (The once-per-solve x0 checks and twins as well saved 2.1 kB but added 9% to the
 * quadrotor's median instructions.) */
#if defined(__GNUC__)
#define TINY_COLD __attribute__((cold))
#else
#define TINY_COLD
#endif

/* Copies a side can have in this build (TINY_NO_CONES: the boxes' alone), and the number
 * of copies of a side (a constant 1 in such a build, so its loops over copies fold away). */
#ifdef TINY_NO_CONES
#define BUILT_COPIES 1
#else
#define BUILT_COPIES TINY_SIDE_COPIES
#endif
#define COPIES(side) (BUILT_COPIES == 1 ? 1 : (side).count)

/* ------------------------------------------------------------ small helpers */

/* The hot kernels are also compiled for AVX2 with GCC (6 or later) on x86-64 with glibc:
 * the loader picks the version the CPU runs (an ifunc, which musl and other C libraries do
 * not have). Both versions do the same operations in the same order, without FMA (not
 * enabled, and not contracted in ISO C mode), so they give the same bits;
 * -DTINY_NO_TARGET_CLONES builds the default version alone. */
#if defined(__GNUC__) && __GNUC__ >= 6 && !defined(__clang__) && defined(__x86_64__) \
    && defined(__GLIBC__) && !defined(TINY_NO_TARGET_CLONES)
#define TINY_HOT __attribute__((target_clones("avx2", "default")))
#else
#define TINY_HOT
#endif

static tiny_float tiny_max(tiny_float a, tiny_float b) { return a > b ? a : b; }

static tiny_float clip1(tiny_float v, tiny_float lo, tiny_float hi)
{
    /* numpy: minimum(maximum(v, lo), hi) */
    tiny_float t = v > lo ? v : lo;
    return t < hi ? t : hi;
}

static void copy_vec(tiny_float *dst, const tiny_float *src, int len)
{
    int i;
    for (i = 0; i < len; ++i) dst[i] = src[i];
}

static void zero_vec(tiny_float *dst, int len)
{
    int i;
    for (i = 0; i < len; ++i) dst[i] = 0;
}

static void zero_mask(tiny_mask *dst, long len)
{
    if (len > 0) memset(dst, 0, (size_t)len);
}

/* Masks are bytes: copied and compared by the C library (a byte loop otherwise). */
static void copy_mask(tiny_mask *dst, const tiny_mask *src, long len)
{
    if (len > 0) memcpy(dst, src, (size_t)len);
}

static int masks_differ(const tiny_mask *a, const tiny_mask *b, long len)
{
    return len > 0 && memcmp(a, b, (size_t)len) != 0;
}

static void scale_vec(tiny_float *dst, tiny_float s, int len)
{
    int i;
    for (i = 0; i < len; ++i) dst[i] *= s;
}

static tiny_float dot(const tiny_float *a, const tiny_float *b, int len)
{
    tiny_float s = 0;
    int i;
    for (i = 0; i < len; ++i) s += a[i] * b[i];
    return s;
}

/* out = M v, M (rows, cols) row-major. Four rows at a time: four independent sums
 * share the loads of v (the small dot products are latency-bound otherwise). */
static void mat_vec(tiny_float *restrict out, const tiny_float *restrict M,
                    const tiny_float *restrict v, int rows, int cols)
{
    int i = 0, j;
    for (; i + 4 <= rows; i += 4) {
        const tiny_float *r0 = M + (long)i * cols, *r1 = r0 + cols, *r2 = r1 + cols,
                         *r3 = r2 + cols;
        tiny_float s0 = 0, s1 = 0, s2 = 0, s3 = 0;
        for (j = 0; j < cols; ++j) {
            const tiny_float vj = v[j];
            s0 += r0[j] * vj;
            s1 += r1[j] * vj;
            s2 += r2[j] * vj;
            s3 += r3[j] * vj;
        }
        out[i] = s0;
        out[i + 1] = s1;
        out[i + 2] = s2;
        out[i + 3] = s3;
    }
    for (; i < rows; ++i) out[i] = dot(M + (long)i * cols, v, cols);
}

/* out += M' v (sub = 0) or out -= M' v (sub = 1), M (rows, cols) row-major, out has
 * cols entries. Axpy form over the contiguous rows (vectorizes), four rows per pass
 * over out, and the last one to three rows in one more pass (a pass per row had been
 * most of this function's instructions at n = 6, m = 3: the rocket of bench --cones). */
TINY_HOT static void mat_t_vec_acc(tiny_float *restrict out, const tiny_float *restrict M,
                          const tiny_float *restrict v, int rows, int cols, int sub)
{
    const tiny_float *r0, *r1, *r2;
    tiny_float v0, v1, v2;
    int i = 0, j;
    for (; i + 4 <= rows; i += 4) {
        const tiny_float *r3;
        tiny_float v3;
        r0 = M + (long)i * cols;
        r1 = r0 + cols;
        r2 = r1 + cols;
        r3 = r2 + cols;
        v0 = v[i];
        v1 = v[i + 1];
        v2 = v[i + 2];
        v3 = v[i + 3];
        if (sub) {
            for (j = 0; j < cols; ++j)
                out[j] -= (r0[j] * v0 + r1[j] * v1) + (r2[j] * v2 + r3[j] * v3);
        } else {
            for (j = 0; j < cols; ++j)
                out[j] += (r0[j] * v0 + r1[j] * v1) + (r2[j] * v2 + r3[j] * v3);
        }
    }
    if (i == rows) return;
    r0 = M + (long)i * cols;
    v0 = sub ? -v[i] : v[i];
    if (rows - i == 1) {
        for (j = 0; j < cols; ++j) out[j] += r0[j] * v0;
        return;
    }
    r1 = r0 + cols;
    v1 = sub ? -v[i + 1] : v[i + 1];
    if (rows - i == 2) {
        for (j = 0; j < cols; ++j) out[j] += r0[j] * v0 + r1[j] * v1;
        return;
    }
    r2 = r1 + cols;
    v2 = sub ? -v[i + 2] : v[i + 2];
    for (j = 0; j < cols; ++j) out[j] += (r0[j] * v0 + r1[j] * v1) + r2[j] * v2;
}

/* out = M' v (see mat_t_vec_acc) */
static void mat_t_vec(tiny_float *restrict out, const tiny_float *restrict M,
                      const tiny_float *restrict v, int rows, int cols)
{
    const tiny_float v0 = v[0];
    int j;
    for (j = 0; j < cols; ++j) out[j] = M[j] * v0;
    mat_t_vec_acc(out, M + cols, v + 1, rows - 1, cols, 0);
}

/* out_j = sum_i |M_ij| (M rows x cols, row-major): with max |v| a bound on the sizes of the
 * terms of M' v before they cancel (the polish's verification) */
static void abs_col_sums(tiny_float *restrict out, const tiny_float *restrict M, int rows,
                         int cols)
{
    int i, j;
    for (j = 0; j < cols; ++j) out[j] = 0;
    for (i = 0; i < rows; ++i)
        for (j = 0; j < cols; ++j) out[j] += TINY_FABS(M[(long)i * cols + j]);
}

/* -------------------------------------------------------------- the steps */

/* o = (y - z) r + base, or o += (y - z) r with base NULL */
static void add_scaled_gap(tiny_float *restrict o, const tiny_float *restrict y,
                           const tiny_float *restrict z, tiny_float r,
                           const tiny_float *restrict base, int len)
{
    int i;
    if (base)
        for (i = 0; i < len; ++i) o[i] = (y[i] - z[i]) * r + base[i];
    else
        for (i = 0; i < len; ++i) o[i] += (y[i] - z[i]) * r;
}

static void linear_cost(const tiny_data *data, const tiny_side *sides, tiny_workspace *ws,
                        tiny_float rho)
{
    const tiny_float rhos[2] = {rho, rho * data->input_rho_ratio};
    tiny_float *const out[2] = {ws->qt, ws->rt};
    const tiny_float *const lin[2] = {ws->q, ws->r};
    int s, c;
    for (s = 0; s < 2; ++s)
        for (c = 0; c < COPIES(sides[s]); ++c) {
            const tiny_copy *cc = &sides[s].copy[c];
            add_scaled_gap(out[s], cc->dual, cc->slack, rhos[s], c == 0 ? lin[s] : NULL,
                           cc->stages * cc->dim);
        }
}

void tiny_update_linear_cost(const tiny_data *data, tiny_workspace *ws, tiny_float rho)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    linear_cost(data, sides, ws, rho);
}

static int cache_index(const tiny_cache *cache, int k)
{
    const int j = k - cache->k_conv;
    return j > 0 ? j : 0;
}

void tiny_backward_pass(const tiny_data *data, const tiny_cache *cache, tiny_workspace *ws)
{
    const tiny_model *md = &data->model;
    const int n = md->n, m = md->m, N = md->N;
    tiny_float *ph = ws->scratch;       /* n */
    tiny_float *t = ws->scratch + n;    /* m */
    int k, i;
    copy_vec(ws->p + (long)(N - 1) * n, ws->qt + (long)(N - 1) * n, n);
    for (k = N - 2; k >= 0; --k) {
        const int j = cache_index(cache, k);
        const tiny_float *K = cache->K + (long)j * m * n;
        const tiny_float *C1 = cache->C1 + (long)j * m * m;
        const tiny_float *Pf = cache->Pf + (long)j * n;
        const tiny_float *A = TINY_MODEL_STAGE(md, A, k, n * n);
        const tiny_float *B = TINY_MODEL_STAGE(md, B, k, n * m);
        const tiny_float *p1 = ws->p + (long)(k + 1) * n;
        const tiny_float *rt = ws->rt + (long)k * m;
        tiny_float *dk = ws->d + (long)k * m;
        for (i = 0; i < n; ++i) ph[i] = p1[i] + Pf[i];
        /* t = B' ph + rt */
        copy_vec(t, rt, m);
        mat_t_vec_acc(t, B, ph, n, m, 0);
        /* d = C1 t (C1 is symmetric: C1' t, the vectorizable form) */
        mat_t_vec(dk, C1, t, m, m);
        if (k > 0) {
            /* p = qt + A' ph - K' t */
            tiny_float *pk = ws->p + (long)k * n;
            copy_vec(pk, ws->qt + (long)k * n, n);
            mat_t_vec_acc(pk, A, ph, n, n, 0);
            mat_t_vec_acc(pk, K, t, m, n, 1);
        }
    }
}

/* x1 = A_k xk + B_k uk + f_k */
static void step_dynamics(const tiny_data *data, int k, const tiny_float *xk,
                          const tiny_float *uk, tiny_float *x1, tiny_float *scratch)
{
    const tiny_model *md = &data->model;
    const int n = md->n, m = md->m;
    const tiny_float *A = TINY_MODEL_STAGE(md, A, k, n * n);
    const tiny_float *B = TINY_MODEL_STAGE(md, B, k, n * m);
    const tiny_float *f = TINY_MODEL_STAGE(md, f, k, n);
    const tiny_float *At = md->Bt ? TINY_MODEL_STAGE(md, At, k, n * n) : NULL;
    const tiny_float *Bt = md->Bt ? TINY_MODEL_STAGE(md, Bt, k, m * n) : NULL;
    int i;
    if (At) {
        /* x1 = f + (A')' x + (B')' u: axpy form */
        copy_vec(x1, f, n);
        mat_t_vec_acc(x1, At, xk, n, n, 0);
        mat_t_vec_acc(x1, Bt, uk, m, n, 0);
    } else {
        tiny_float *ax = scratch, *bu = scratch + n;
        mat_vec(ax, A, xk, n, n);
        mat_vec(bu, B, uk, n, m);
        for (i = 0; i < n; ++i) x1[i] = ax[i] + bu[i] + f[i];
    }
}

void tiny_forward_pass(const tiny_data *data, const tiny_cache *cache, tiny_workspace *ws)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    int k, i;
    copy_vec(ws->x, ws->x0, n);
    for (k = 0; k < N - 1; ++k) {
        const tiny_float *K = cache->K + (long)cache_index(cache, k) * m * n;
        const tiny_float *xk = ws->x + (long)k * n;
        const tiny_float *dk = ws->d + (long)k * m;
        tiny_float *uk = ws->u + (long)k * m;
        mat_vec(uk, K, xk, m, n);
        for (i = 0; i < m; ++i) uk[i] = -uk[i] - dk[i];
        step_dynamics(data, k, xk, uk, ws->x + (long)(k + 1) * n, ws->scratch);
    }
}

/* Rounds of alternating projections that put the output inside both the input cones and
 * the boxes and halfspaces (numpy_engine.OUTPUT_PROJECTIONS, OUTPUT_SET_TOL). */
#define TINY_OUTPUT_PROJECTIONS 50
/* Relative tolerance of the output's set checks: its cones, and the rows the slack misses. */
#define TINY_OUTPUT_SET_TOL TINY_LIT(1e-12)
/* Halvings of the segment from the anchor (numpy_engine.OUTPUT_BISECTIONS). */
#define TINY_OUTPUT_BISECTIONS 60

/* Whether u (stage k) is, to TINY_OUTPUT_SET_TOL relative, in the sets of the copies
 * 1..count-1 of the inputs' side. */
static int in_other_copies(const tiny_side *side, int k, const tiny_float *u, int m)
{
    tiny_float scale = 1;
    int c, i;
    for (i = 0; i < m; ++i) scale = tiny_max(scale, TINY_FABS(u[i]));
    for (c = 1; c < COPIES(*side); ++c) {
        const tiny_copy *cc = &side->copy[c];
        if (cc->kind->violation(cc->set, k, u) > TINY_OUTPUT_SET_TOL * scale) return 0;
    }
    return 1;
}

/* Depths (relative to max(1, |u|)) of the interior anchor's rounds
 * (numpy_engine.OUTPUT_DEPTHS). */
static const double output_depths[] = {0.3, 0.1, 1e-2, 1e-3, 1e-4, 1e-6};

/* A point of every set found from u (stage k, in copy 0's set) by alternating projections
 * onto the other copies' sets shrunk by a depth (project_within; projection otherwise)
 * and copy 0's set: within the depth of the shrunk sets, copy 0's point is in theirs
 * (numpy_engine._interior_anchor). Returns 1 with it in a, else 0. Scratch: m, then the
 * projection's. */
static int interior_anchor(const tiny_side *side, int k, const tiny_float *u, int m,
                           tiny_float *a, tiny_float *nu, tiny_float *scratch)
{
    const tiny_copy *c0 = &side->copy[0];
    tiny_float *v = scratch, *scr = v + m, scale = 1;
    int d, round, c, i;
    for (i = 0; i < m; ++i) scale = tiny_max(scale, TINY_FABS(u[i]));
    copy_vec(a, u, m);
    for (d = 0; d < (int)(sizeof output_depths / sizeof output_depths[0]); ++d) {
        const tiny_float depth = (tiny_float)output_depths[d] * scale;
        for (round = 0; round < TINY_OUTPUT_PROJECTIONS; ++round) {
            for (c = 1; c < COPIES(*side); ++c) {
                const tiny_copy *cc = &side->copy[c];
                if (cc->kind->project_within)
                    cc->kind->project_within(cc->set, k, a, depth, v);
                else if (cc->kind->project(cc->set, k, a, v, nu, scr) != TINY_OK)
                    return 0;
                if (c0->kind->project(c0->set, k, v, a, nu, scr) != TINY_OK) return 0;
            }
            if (in_other_copies(side, k, a, m)) return 1;
        }
    }
    return 0;
}

/* u (stage k, in copy 0's set, not in the others') moved to the farthest point toward it,
 * from an anchor in every set, that the other copies' sets hold: bisection on the segment,
 * which stays in copy 0's set as both ends are (numpy_engine._toward_anchor). The anchor is
 * the other copies' own when copy 0's set holds it, else its projection onto that set when
 * the others still hold it, or with the others at their widest within copy 0's box
 * (kind->widest) when every set holds that, else the interior anchor; without one u is
 * kept. Scratch: 3 m,
 * then the projection's. */
static void toward_anchor(const tiny_side *side, int k, tiny_float *u, int m,
                          tiny_float *scratch)
{
    const tiny_copy *c0 = &side->copy[0];
    tiny_float *a = scratch, *p = a + m, *nu = p + m, *scr = nu + c0->mult;
    tiny_float lo = 0, hi = 1, scale = 1;
    int c, i, it;
    copy_vec(a, u, m);
    for (c = 1; c < COPIES(*side); ++c)
        if (side->copy[c].kind->anchor) side->copy[c].kind->anchor(side->copy[c].set, k, a, a);
    for (i = 0; i < m; ++i) scale = tiny_max(scale, TINY_FABS(a[i]));
    if (c0->kind->violation(c0->set, k, a) > TINY_OUTPUT_SET_TOL * scale) {
        int found = c0->kind->project(c0->set, k, a, p, nu, scr) == TINY_OK;
        if (found && !in_other_copies(side, k, p, m)) {
            /* the projection with the others at their widest within copy 0's box (a cone
             * narrow beside its box: alternating projections crawl there) */
            const tiny_float *hi = ((const tiny_sets *)c0->set)->upper + (long)k * m;
            for (c = 1; c < COPIES(*side); ++c) {
                const tiny_copy *cc = &side->copy[c];
                if (cc->kind->widest) cc->kind->widest(cc->set, k, p, hi, p);
            }
            found = c0->kind->violation(c0->set, k, p) <= TINY_OUTPUT_SET_TOL * scale
                    && in_other_copies(side, k, p, m);
        }
        if (found)
            copy_vec(a, p, m);
        else if (!interior_anchor(side, k, u, m, a, nu, scr))
            return;
    }
    for (it = 0; it < TINY_OUTPUT_BISECTIONS; ++it) {
        const tiny_float t = TINY_LIT(0.5) * (lo + hi);
        for (i = 0; i < m; ++i) p[i] = a[i] + t * (u[i] - a[i]);
        if (in_other_copies(side, k, p, m)) lo = t;
        else hi = t;
    }
    for (i = 0; i < m; ++i) u[i] = a[i] + lo * (u[i] - a[i]);
}

static void output_slack(const tiny_data *data, const tiny_side *sides, tiny_workspace *ws)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    int k;
    copy_vec(ws->u, sides[1].copy[0].slack, (N - 1) * m);
    /* w is copy 0's projection of u + g, exact to its KKT test relative to |u + g|, which
     * grows with the duals (an infeasible problem: input rows missed by 6e-5): where w
     * misses its set beyond rounding it is projected again, from itself */
    for (k = 0; k < N - 1; ++k) {
        const tiny_copy *c0 = &sides[1].copy[0];
        tiny_float *uk = ws->u + (long)k * m, *v = ws->scratch, *nu = v + m, *scr = nu + c0->mult;
        tiny_float scale = 1;
        int i;
        for (i = 0; i < m; ++i) scale = tiny_max(scale, TINY_FABS(uk[i]));
        if (c0->kind->violation(c0->set, k, uk) > TINY_OUTPUT_SET_TOL * scale
            && c0->kind->project(c0->set, k, uk, v, nu, scr) == TINY_OK)
            copy_vec(uk, v, m);
    }
    if (COPIES(sides[1]) > 1) {
        /* w is in copy 0's set (boxes and halfspaces), only the other copies' slacks in
         * theirs: alternate from w, through each other copy's projection and back into
         * copy 0's set */
        const tiny_copy *c0 = &sides[1].copy[0];
        tiny_float *v = ws->scratch, *nu = v + m, *scr = nu + c0->mult;
        for (k = 0; k < N - 1; ++k) {
            tiny_float *uk = ws->u + (long)k * m;
            int round, c, ok = 1;
            for (round = 0; ok && round < TINY_OUTPUT_PROJECTIONS; ++round) {
                if (in_other_copies(&sides[1], k, uk, m)) break;
                for (c = 1; ok && c < COPIES(sides[1]); ++c) {
                    const tiny_copy *cc = &sides[1].copy[c];
                    ok = cc->kind->project(cc->set, k, uk, v, nu, scr) == TINY_OK
                         && c0->kind->project(c0->set, k, v, uk, nu, scr) == TINY_OK;
                }
            }
            if (ok && round == TINY_OUTPUT_PROJECTIONS && !in_other_copies(&sides[1], k, uk, m))
                toward_anchor(&sides[1], k, uk, m, ws->scratch);
        }
    }
    copy_vec(ws->x, ws->x0, n);
    for (k = 0; k < N - 1; ++k)
        step_dynamics(data, k, ws->x + (long)k * n, ws->u + (long)k * m,
                      ws->x + (long)(k + 1) * n, ws->scratch);
}

void tiny_output_slack(const tiny_data *data, tiny_workspace *ws)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    output_slack(data, sides, ws);
}

/* ------------------------------------------------------------ projections */

/* Insert t into the ascending, duplicate-free list bps[0..*count). */
static void insert_breakpoint(tiny_float *bps, int *count, tiny_float t)
{
    int pos = *count;
    while (pos > 0 && bps[pos - 1] > t) --pos;
    if (pos > 0 && bps[pos - 1] == t) return;
    {
        int i;
        for (i = *count; i > pos; --i) bps[i] = bps[i - 1];
    }
    bps[pos] = t;
    ++*count;
}

/* psi(t) = a' clip(s - t a, lo, hi) */
static tiny_float psi_at(const tiny_float *s, const tiny_float *a, const tiny_float *lo,
                         const tiny_float *hi, tiny_float t, int d)
{
    tiny_float acc = 0;
    int j;
    for (j = 0; j < d; ++j) acc += a[j] * clip1(s[j] - t * a[j], lo[j], hi[j]);
    return acc;
}

/* Smallest t >= 0 with a' clip(s - t a, lo, hi) <= b (sets.halfspace_multiplier):
 * exact walk over the sorted breakpoints of the piecewise-linear psi.
 * Returns 0 and sets *t, or TINY_ERROR_EMPTY_SET when no such t exists. */
static int halfspace_multiplier(const tiny_float *s, const tiny_float *a, tiny_float b,
                                const tiny_float *lo, const tiny_float *hi, int d,
                                tiny_float *bps, tiny_float *t_out)
{
    tiny_float psi0 = 0, t_prev, psi_prev;
    int j, count = 0;
    for (j = 0; j < d; ++j) psi0 += a[j] * clip1(s[j], lo[j], hi[j]);
    if (psi0 <= b) {
        *t_out = 0;
        return TINY_OK;
    }
    for (j = 0; j < d; ++j) {
        if (a[j] != 0) {
            const tiny_float t1 = (s[j] - hi[j]) / a[j];
            const tiny_float t2 = (s[j] - lo[j]) / a[j];
            if (isfinite(t1) && t1 > 0) insert_breakpoint(bps, &count, t1);
            if (isfinite(t2) && t2 > 0) insert_breakpoint(bps, &count, t2);
        }
    }
    t_prev = 0;
    psi_prev = psi0;
    for (j = 0; j < count; ++j) {
        const tiny_float t = bps[j];
        const tiny_float psi = psi_at(s, a, lo, hi, t, d);
        if (psi <= b) {
            /* psi is linear on [t_prev, t]: interpolate exactly */
            *t_out = t_prev + (psi_prev - b) * (t - t_prev) / (psi_prev - psi);
            return TINY_OK;
        }
        t_prev = t;
        psi_prev = psi;
    }
    {
        /* beyond the last breakpoint psi is linear with slope -sum a_j^2 over the
         * components unbounded in the direction they move (-a_j) */
        tiny_float slope = 0;
        for (j = 0; j < d; ++j) {
            if ((a[j] > 0 && lo[j] == -TINY_INF) || (a[j] < 0 && hi[j] == TINY_INF))
                slope += a[j] * a[j];
        }
        if (slope > 0) {
            *t_out = t_prev + (psi_prev - b) / slope;
            return TINY_OK;
        }
    }
    return TINY_ERROR_EMPTY_SET;
}

/* out = v - G' nu (d), G (p, d) */
static void v_minus_gt_nu(tiny_float *restrict out, const tiny_float *restrict v,
                          const tiny_float *restrict G, const tiny_float *restrict nu, int p,
                          int d)
{
    int j, l;
    for (j = 0; j < d; ++j) out[j] = 0;
    for (l = 0; l < p; ++l) {
        const tiny_float *gl = G + (long)l * d;
        const tiny_float nl = nu[l];
        for (j = 0; j < d; ++j) out[j] += gl[j] * nl;
    }
    for (j = 0; j < d; ++j) out[j] = v[j] - out[j];
}

/* |a| of a halfspace row (never zero where used: StageSets refuses zero rows) */
static tiny_float row_norm(const tiny_float *a, int d) { return TINY_SQRT(dot(a, a, d)); }

/* Optimality of z = clip(v - G' nu) (sets._kkt_holds): the used rows feasible and
 * complementary, each row's gap as a distance (over |g_i|), to PROJECTION_KKT_TOL *
 * max(1, max |v|, max |h_i| / |g_i|) (a row of norm 3e-3 beside rows of 1e3 had been missed
 * by 1e-8 raw). zbuf: d. */
static int kkt_holds(const tiny_float *v, const tiny_float *lo, const tiny_float *hi,
                     const tiny_float *G, const tiny_float *h, const tiny_float *nu, int p,
                     int d, tiny_float *zbuf)
{
    tiny_float scale = 1, tol;
    int i, j;
    v_minus_gt_nu(zbuf, v, G, nu, p, d);
    for (j = 0; j < d; ++j) {
        zbuf[j] = clip1(zbuf[j], lo[j], hi[j]);
        scale = tiny_max(scale, TINY_FABS(v[j]));
    }
    for (i = 0; i < p; ++i)
        if (isfinite(h[i]))
            scale = tiny_max(scale, TINY_FABS(h[i]) / row_norm(G + (long)i * d, d));
    tol = (tiny_float)TINY_PROJECTION_KKT_TOL * scale;
    for (i = 0; i < p; ++i) {
        tiny_float gap;
        if (!isfinite(h[i])) continue;
        gap = (dot(G + (long)i * d, zbuf, d) - h[i]) / row_norm(G + (long)i * d, d);
        if (!(gap <= tol)) return 0;
        if (nu[i] > 0 && !(TINY_FABS(gap) <= tol)) return 0;
    }
    return 1;
}

/* In-place Cholesky M = L L' of the (p, p) matrix M (lower triangle used, L written
 * there); returns 0 when a pivot is not positive. */
static int cholesky(tiny_float *M, int p)
{
    int i, j, l;
    for (j = 0; j < p; ++j) {
        tiny_float dj = M[(long)j * p + j];
        for (l = 0; l < j; ++l) dj -= M[(long)j * p + l] * M[(long)j * p + l];
        if (!(dj > 0)) return 0;
        dj = TINY_SQRT(dj);
        M[(long)j * p + j] = dj;
        for (i = j + 1; i < p; ++i) {
            tiny_float sij = M[(long)i * p + j];
            for (l = 0; l < j; ++l) sij -= M[(long)i * p + l] * M[(long)j * p + l];
            M[(long)i * p + j] = sij / dj;
        }
    }
    return 1;
}

/* x = (L L')^-1 x for the factor of cholesky() */
static void cholesky_solve(const tiny_float *L, tiny_float *x, int p)
{
    int i, l;
    for (i = 0; i < p; ++i) {
        tiny_float si = x[i];
        for (l = 0; l < i; ++l) si -= L[(long)i * p + l] * x[l];
        x[i] = si / L[(long)i * p + i];
    }
    for (i = p - 1; i >= 0; --i) {
        tiny_float si = x[i];
        for (l = i + 1; l < p; ++l) si -= L[(long)l * p + i] * x[l];
        x[i] = si / L[(long)i * p + i];
    }
}

/* One dual ascent step along the active-set Newton direction with exact line search
 * (sets._newton_step), in place on nu. The rows outside the active set S are
 * embedded as identity rows of the (p, p) system, which leaves the S block and its
 * solution unchanged. scratch: TINY_PROJECT_SCRATCH(d, p) - 2 d. */
static void newton_step(const tiny_float *v, const tiny_float *lo, const tiny_float *hi,
                        const tiny_float *G, const tiny_float *h, tiny_float *nu, int p, int d,
                        tiny_float *scratch)
{
    tiny_float *s = scratch, *zb = s + d, *a = zb + d, *bps = a + d;   /* d, d, d, 2d */
    tiny_float *M = bps + 2 * d, *delta = M + (long)p * p, *inS = delta + p;  /* p*p, p, p */
    tiny_float trace = 0, ridge, t_max = TINY_INF, b = 0, t;
    int i, j, l, count = 0;
    v_minus_gt_nu(s, v, G, nu, p, d);
    for (j = 0; j < d; ++j) zb[j] = clip1(s[j], lo[j], hi[j]);
    for (i = 0; i < p; ++i) {
        inS[i] = 0;
        if (isfinite(h[i]) && nu[i] + (dot(G + (long)i * d, zb, d) - h[i]) > 0) {
            inS[i] = 1;
            ++count;
        }
    }
    if (count == 0) return;
    /* M = G_SF G_SF' (free: lo < s < hi), rhs = G_S (v_F, z_B) - h_S into delta */
    for (i = 0; i < p; ++i) {
        const tiny_float *gi = G + (long)i * d;
        for (l = 0; l < p; ++l) M[(long)i * p + l] = 0;
        delta[i] = 0;
        if (!inS[i]) {
            M[(long)i * p + i] = 1;
            continue;
        }
        for (l = 0; l < p; ++l) {
            const tiny_float *gl = G + (long)l * d;
            tiny_float acc = 0;
            if (!inS[l]) continue;
            for (j = 0; j < d; ++j)
                if (s[j] > lo[j] && s[j] < hi[j]) acc += gi[j] * gl[j];
            M[(long)i * p + l] = acc;
        }
        {
            tiny_float acc = 0;
            for (j = 0; j < d; ++j) acc += gi[j] * ((s[j] > lo[j] && s[j] < hi[j]) ? v[j] : zb[j]);
            delta[i] = acc - h[i];
        }
        trace += M[(long)i * p + i];
    }
    ridge = (tiny_float)TINY_NEWTON_RIDGE * tiny_max(1, trace);
    for (i = 0; i < p; ++i)
        if (inS[i]) M[(long)i * p + i] += ridge;
    if (!cholesky(M, p)) return;
    cholesky_solve(M, delta, p);
    /* delta = target - nu (rows outside S: -nu); step bound t_max keeps nu >= 0 */
    for (i = 0; i < p; ++i) {
        delta[i] = inS[i] ? delta[i] - nu[i] : -nu[i];
        if (delta[i] < 0) {
            const tiny_float ti = nu[i] / -delta[i];
            t_max = ti < t_max ? ti : t_max;
        }
        if (isfinite(h[i])) b += h[i] * delta[i];
    }
    /* a = G' delta; exact line search on the dual along delta */
    for (j = 0; j < d; ++j) a[j] = 0;
    for (i = 0; i < p; ++i) {
        const tiny_float *gi = G + (long)i * d;
        for (j = 0; j < d; ++j) a[j] += gi[j] * delta[i];
    }
    if (halfspace_multiplier(s, a, b, lo, hi, d, bps, &t) != TINY_OK) t = TINY_INF;
    t = t < t_max ? t : t_max;
    if (!isfinite(t)) return;
    for (i = 0; i < p; ++i) {
        const tiny_float ni = nu[i] + t * delta[i];
        nu[i] = ni > 0 ? ni : 0;
    }
}

int tiny_project(const tiny_sets *sets, int k, const tiny_float *v, tiny_float *z,
                 tiny_float *nu, tiny_float *scratch)
{
    const int d = sets->dim, p = TINY_HALFSPACES(sets);
    const tiny_float *lo = sets->lower + (long)k * d;
    const tiny_float *hi = sets->upper + (long)k * d;
    const tiny_float *G, *h;
    tiny_float *s = scratch, *bps = scratch + d;
    int i, j, rows = 0, feasible = 1, sweep;
    for (j = 0; j < d; ++j) z[j] = clip1(v[j], lo[j], hi[j]);
    if (p == 0) return TINY_OK;
    G = sets->G + (long)k * p * d;
    h = sets->h + (long)k * p;
    for (i = 0; i < p; ++i) {
        nu[i] = 0;
        if (isfinite(h[i])) {
            ++rows;
            if (!(dot(G + (long)i * d, z, d) <= h[i])) feasible = 0;
        }
    }
    if (rows == 0 || feasible) return TINY_OK;
    for (sweep = 0; sweep < TINY_PROJECTION_MAX_SWEEPS; ++sweep) {
        for (i = 0; i < p; ++i) {
            const tiny_float *a = G + (long)i * d;
            tiny_float t;
            if (!isfinite(h[i])) continue;
            /* s = v - G' nu + nu_i a */
            v_minus_gt_nu(s, v, G, nu, p, d);
            for (j = 0; j < d; ++j) s[j] += nu[i] * a[j];
            if (halfspace_multiplier(s, a, h[i], lo, hi, d, bps, &t) != TINY_OK)
                return TINY_ERROR_EMPTY_SET;
            nu[i] = t;
        }
        if (rows == 1 || kkt_holds(v, lo, hi, G, h, nu, p, d, s)) break;
        newton_step(v, lo, hi, G, h, nu, p, d, scratch);
        if (kkt_holds(v, lo, hi, G, h, nu, p, d, s)) break;
    }
    /* z = clip(v - G' nu) */
    v_minus_gt_nu(s, v, G, nu, p, d);
    for (j = 0; j < d; ++j) z[j] = clip1(s[j], lo[j], hi[j]);
    return TINY_OK;
}

/* Cone j of stage k: 0 when absent there (coefficient +inf); else its coefficient c, its
 * components idx[0..q] (idx[q] the axis) and the norm of v over idx[0..q-1]. */
static int cone_at(const tiny_cones *cones, int k, int j, const tiny_float *v, tiny_float *c,
                   const int **idx, int *q, tiny_float *norm)
{
    tiny_float ss = 0;
    int i;
    *c = cones->coef[(long)k * cones->num_cones + j];
    if (!isfinite(*c)) return 0;
    *idx = cones->index + cones->offset[j];
    *q = cones->offset[j + 1] - cones->offset[j] - 1;
    for (i = 0; i < *q; ++i) ss += v[(*idx)[i]] * v[(*idx)[i]];
    *norm = TINY_SQRT(ss);
    return 1;
}

/* Projection onto the points of stage k's cones at distance >= depth from their boundary:
 * each cone's apex moved up its axis by depth sqrt(1 + c^2) / c (depth 0: the cones). */
static void project_cones_within(const tiny_cones *cones, int k, tiny_float *v,
                                 tiny_float depth)
{
    int j, i, q;
    const int *idx;
    tiny_float c, s, t, alpha, t0;
    for (j = 0; j < cones->num_cones; ++j) {
        if (!cone_at(cones, k, j, v, &c, &idx, &q, &s)) continue;
        t0 = depth > 0 ? depth * TINY_SQRT(1 + c * c) / c : 0;
        t = v[idx[q]] - t0;
        if (s <= c * t) continue;                 /* inside */
        if (c * s <= -t) {                        /* in the polar cone: the apex */
            for (i = 0; i < q; ++i) v[idx[i]] = 0;
            v[idx[q]] = t0;
            continue;
        }
        alpha = (c * s + t) / (1 + c * c);        /* onto the boundary ray through v */
        for (i = 0; i < q; ++i) v[idx[i]] *= alpha * c / s;
        v[idx[q]] = alpha + t0;
    }
}

void tiny_project_cones(const tiny_cones *cones, int k, tiny_float *v)
{
    project_cones_within(cones, k, v, 0);
}

tiny_float tiny_cone_violation(const tiny_cones *cones, int k, const tiny_float *v)
{
    tiny_float viol = 0, c, s;
    const int *idx;
    int j, q;
    for (j = 0; j < cones->num_cones; ++j)
        if (cone_at(cones, k, j, v, &c, &idx, &q, &s)) viol = tiny_max(viol, s - c * v[idx[q]]);
    return viol;
}

void tiny_unit_row(tiny_float *a, tiny_float *h, int d)
{
    const tiny_float norm = row_norm(a, d);
    if (norm > 0 && TINY_FABS(norm - 1) > 4 * d * TINY_EPS) {
        scale_vec(a, 1 / norm, d);
        *h /= norm;
    }
}

/* Largest violation of stage k's box and halfspaces at v (StageSets.violation). */
static tiny_float sets_violation(const tiny_sets *sets, int k, const tiny_float *v)
{
    const int d = sets->dim, p = sets->num_halfspaces;
    const tiny_float *lo = sets->lower + (long)k * d, *hi = sets->upper + (long)k * d;
    tiny_float viol = 0;
    int i;
    for (i = 0; i < d; ++i) viol = tiny_max(viol, tiny_max(lo[i] - v[i], v[i] - hi[i]));
    for (i = 0; i < p; ++i) {
        const tiny_float hk = sets->h[(long)k * p + i];
        if (isfinite(hk))
            viol = tiny_max(viol, dot(sets->G + ((long)k * p + i) * d, v, d) - hk);
    }
    return viol;
}

/* ------------------------------------------------------- constraint kinds */

/* Z[k] = proj_k(X[k] + Y[k]) through a kind's one-stage projection, k = first..stages-1
 * (a kind without a faster way for all stages). */
static int project_stages(const tiny_kind *kind, const void *set, int first, int stages,
                          int dim, int mult, const tiny_float *X, const tiny_float *Y,
                          tiny_float *Z, tiny_float *NU, tiny_float *scratch)
{
    tiny_float *v = scratch;
    int k, j;
    for (k = first; k < stages; ++k) {
        const long o = (long)k * dim;
        for (j = 0; j < dim; ++j) v[j] = X[o + j] + Y[o + j];
        if (kind->project(set, k, v, Z + o, NU ? NU + (long)k * mult : NULL, scratch + dim)
            != TINY_OK)
            return TINY_ERROR_EMPTY_SET;
    }
    return TINY_OK;
}

static int sets_present(const void *set) { (void)set; return 1; }
static int sets_multipliers(const void *set) { return ((const tiny_sets *)set)->num_halfspaces; }
/* Boxes alone: one clip over all stages at once. */
static int sets_project_all(const void *set, int first, const tiny_float *X,
                            const tiny_float *Y, tiny_float *Z, tiny_float *NU,
                            tiny_float *scratch)
{
    const tiny_sets *sets = (const tiny_sets *)set;
    const int d = sets->dim, p = sets->num_halfspaces;
    int j;
    if (p > 0)
        return project_stages(&tiny_box_halfspaces, set, first, sets->stages, d, p, X, Y, Z,
                              NU, scratch);
    for (j = first * d; j < sets->stages * d; ++j)
        Z[j] = clip1(X[j] + Y[j], sets->lower[j], sets->upper[j]);
    return TINY_OK;
}
static int sets_project(const void *set, int k, const tiny_float *v, tiny_float *z,
                        tiny_float *nu, tiny_float *scratch)
{
    return tiny_project((const tiny_sets *)set, k, v, z, nu, scratch);
}
static tiny_float sets_violation_of(const void *set, int k, const tiny_float *v)
{
    return sets_violation((const tiny_sets *)set, k, v);
}
static tiny_float support_bound(const tiny_sets *sets, int k, const tiny_float *c,
                                const tiny_float *nu, tiny_float tol, tiny_float *cbuf);
static tiny_float sets_support(const void *set, int k, const tiny_float *d,
                               const tiny_float *nu_step, tiny_float tol, tiny_float *scratch)
{
    return support_bound((const tiny_sets *)set, k, d, nu_step, tol, scratch);
}

const tiny_kind tiny_box_halfspaces = {
    "StageSets", sets_present, sets_multipliers, sets_project_all, sets_project,
    sets_violation_of, sets_support, NULL, NULL, NULL,
};

#ifndef TINY_NO_CONES
static int cones_present(const void *set) { return ((const tiny_cones *)set)->num_cones > 0; }
static int cones_multipliers(const void *set) { (void)set; return 0; }
static int cones_project(const void *set, int k, const tiny_float *v, tiny_float *z,
                         tiny_float *nu, tiny_float *scratch)
{
    const tiny_cones *cones = (const tiny_cones *)set;
    (void)nu;
    (void)scratch;
    copy_vec(z, v, cones->dim);
    tiny_project_cones(cones, k, z);
    return TINY_OK;
}
static int cones_project_all(const void *set, int first, const tiny_float *X,
                             const tiny_float *Y, tiny_float *Z, tiny_float *NU,
                             tiny_float *scratch)
{
    const tiny_cones *cones = (const tiny_cones *)set;
    return project_stages(&tiny_second_order_cones, set, first, cones->stages, cones->dim, 0,
                          X, Y, Z, NU, scratch);
}
static tiny_float cones_violation(const void *set, int k, const tiny_float *v)
{
    return tiny_cone_violation((const tiny_cones *)set, k, v);
}
static tiny_float cone_support_bound(const tiny_cones *cones, int k, const tiny_float *d,
                                     tiny_float tol, tiny_float *free);
static tiny_float cones_support(const void *set, int k, const tiny_float *d,
                                const tiny_float *nu_step, tiny_float tol, tiny_float *scratch)
{
    (void)nu_step;
    return cone_support_bound((const tiny_cones *)set, k, d, tol, scratch);
}

static void cones_project_within(const void *set, int k, const tiny_float *v,
                                 tiny_float depth, tiny_float *z)
{
    const tiny_cones *cones = (const tiny_cones *)set;
    copy_vec(z, v, cones->dim);
    project_cones_within(cones, k, z, depth);
}

/* On each cone's axis ray: its other components 0, its axis max(v_a, 0) (ConeSets.anchor). */
static void cones_anchor(const void *set, int k, const tiny_float *v, tiny_float *a)
{
    const tiny_cones *cones = (const tiny_cones *)set;
    int j, i, q;
    copy_vec(a, v, cones->dim);
    for (j = 0; j < cones->num_cones; ++j) {
        const int *idx = cones->index + cones->offset[j];
        if (!isfinite(cones->coef[(long)k * cones->num_cones + j])) continue;
        q = cones->offset[j + 1] - cones->offset[j] - 1;
        for (i = 0; i < q; ++i) a[idx[i]] = 0;
        a[idx[q]] = tiny_max(a[idx[q]], 0);
    }
}

/* Each cone's axis at its box's upper bound where that is finite: a cone is widest at its
 * largest axis (ConeSets.widest). */
static void cones_widest(const void *set, int k, const tiny_float *v, const tiny_float *hi,
                         tiny_float *a)
{
    const tiny_cones *cones = (const tiny_cones *)set;
    int j, q;
    copy_vec(a, v, cones->dim);
    for (j = 0; j < cones->num_cones; ++j) {
        const int *idx = cones->index + cones->offset[j];
        q = cones->offset[j + 1] - cones->offset[j] - 1;
        if (isfinite(cones->coef[(long)k * cones->num_cones + j]) && isfinite(hi[idx[q]]))
            a[idx[q]] = hi[idx[q]];
    }
}

const tiny_kind tiny_second_order_cones = {
    "ConeSets", cones_present, cones_multipliers, cones_project_all, cones_project,
    cones_violation, cones_support, cones_anchor, cones_project_within, cones_widest,
};
#endif

/* Appends the copy of `set` (of `kind`) to side s when the set constrains anything. */
static void add_copy(tiny_side *side, const tiny_kind *kind, const void *set, int first,
                     int stages, int dim, tiny_float *slack, tiny_float *dual, tiny_float *prev,
                     tiny_float *nu, tiny_float *nu_prev)
{
    tiny_copy *c;
    if (!kind->present(set)) return;
    c = &side->copy[side->count++];
    c->kind = kind;
    c->set = set;
    c->first = first;
    c->stages = stages;
    c->dim = dim;
    c->mult = kind->multipliers(set);
    c->slack = slack;
    c->dual = dual;
    c->prev = prev;
    c->nu = c->mult > 0 ? nu : NULL;
    c->nu_prev = c->mult > 0 ? nu_prev : NULL;
}

void tiny_sides(const tiny_data *data, const tiny_workspace *ws, tiny_side side[2])
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    side[0].count = side[1].count = 0;
    /* copy 0 of each side: the boxes and halfspaces */
    add_copy(&side[0], &tiny_box_halfspaces, &data->x_sets, 1, N, n, ws->z, ws->y,
             ws->z_prev, ws->nu_x, ws->nu_x_prev);
    add_copy(&side[1], &tiny_box_halfspaces, &data->u_sets, 0, N - 1, m, ws->w, ws->g,
             ws->w_prev, ws->nu_u, ws->nu_u_prev);
#ifndef TINY_NO_CONES
    add_copy(&side[0], &tiny_second_order_cones, &data->x_cones, 1, N, n, ws->zc, ws->yc,
             ws->zc_prev, NULL, NULL);
    add_copy(&side[1], &tiny_second_order_cones, &data->u_cones, 0, N - 1, m, ws->wc, ws->gc,
             ws->wc_prev, NULL, NULL);
#endif
}

static int update_slacks(const tiny_data *data, const tiny_side *sides, tiny_workspace *ws)
{
    const int n = data->model.n;
    const tiny_float *const v[2] = {ws->x, ws->u};
    int s, c;
    for (s = 0; s < 2; ++s)
        for (c = 0; c < COPIES(sides[s]); ++c) {
            const tiny_copy *cc = &sides[s].copy[c];
            copy_vec(cc->prev, cc->slack, cc->stages * cc->dim);
            if (cc->mult > 0) copy_vec(cc->nu_prev, cc->nu, cc->stages * cc->mult);
            if (cc->kind->project_all(cc->set, cc->first, v[s], cc->dual, cc->slack, cc->nu,
                                      ws->scratch) != TINY_OK)
                return TINY_ERROR_EMPTY_SET;
            if (s == 0) copy_vec(cc->slack, ws->x, n);   /* z_1 = x_1 = x0 */
        }
    return TINY_OK;
}

int tiny_update_slacks(const tiny_data *data, tiny_workspace *ws)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    return update_slacks(data, sides, ws);
}

/* y[i] += v[i] - z[i], i = from..len-1 */
static void add_gap(tiny_float *restrict y, const tiny_float *restrict v,
                    const tiny_float *restrict z, int from, int len)
{
    int i;
    for (i = from; i < len; ++i) y[i] += v[i] - z[i];
}

static void update_duals(const tiny_side *sides, tiny_workspace *ws)
{
    const tiny_float *const v[2] = {ws->x, ws->u};
    int s, c;
    for (s = 0; s < 2; ++s)
        for (c = 0; c < COPIES(sides[s]); ++c) {
            const tiny_copy *cc = &sides[s].copy[c];
            const int len = cc->stages * cc->dim;
            add_gap(cc->dual, v[s], cc->slack, cc->first * cc->dim, len);
        }
}

void tiny_update_duals(const tiny_data *data, tiny_workspace *ws)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    update_duals(sides, ws);
}

/* -------------------------------------------------------------- residuals */

#define TINY_MAXTO(r, v) ((r) = (v) > (r) ? (v) : (r))

/* max |a - b|, |b - c|, |a|, |b| and |d| over len entries, in one pass (two running
 * maxima each; max is exact, so the order does not matter) */
static void residual_pass(const tiny_float *restrict a, const tiny_float *restrict b,
                          const tiny_float *restrict c, const tiny_float *restrict d, int len,
                          tiny_float out[5])
{
    tiny_float p0 = 0, p1 = 0, q0 = 0, q1 = 0, a0 = 0, a1 = 0, b0 = 0, b1 = 0, d0 = 0, d1 = 0;
    int i = 0;
    for (; i + 2 <= len; i += 2) {
        TINY_MAXTO(p0, TINY_FABS(a[i] - b[i]));
        TINY_MAXTO(p1, TINY_FABS(a[i + 1] - b[i + 1]));
        TINY_MAXTO(q0, TINY_FABS(b[i] - c[i]));
        TINY_MAXTO(q1, TINY_FABS(b[i + 1] - c[i + 1]));
        TINY_MAXTO(a0, TINY_FABS(a[i]));
        TINY_MAXTO(a1, TINY_FABS(a[i + 1]));
        TINY_MAXTO(b0, TINY_FABS(b[i]));
        TINY_MAXTO(b1, TINY_FABS(b[i + 1]));
        TINY_MAXTO(d0, TINY_FABS(d[i]));
        TINY_MAXTO(d1, TINY_FABS(d[i + 1]));
    }
    if (i < len) {
        TINY_MAXTO(p0, TINY_FABS(a[i] - b[i]));
        TINY_MAXTO(q0, TINY_FABS(b[i] - c[i]));
        TINY_MAXTO(a0, TINY_FABS(a[i]));
        TINY_MAXTO(b0, TINY_FABS(b[i]));
        TINY_MAXTO(d0, TINY_FABS(d[i]));
    }
    out[0] = tiny_max(p0, p1);
    out[1] = tiny_max(q0, q1);
    out[2] = tiny_max(a0, a1);
    out[3] = tiny_max(b0, b1);
    out[4] = tiny_max(d0, d1);
}

/* A block's residuals (numpy_engine.residuals) over the entries o..o+len-1 of the side's
 * iterate v and copies: r[0] = max_c |v - z_c|, r[1] = max |sum_c (z_c - z_c_prev)| (the
 * step of the copies together), r[2] = |v|, r[3] = max_c |z_c|, r[4] = max_c |y_c|. */
static void block_residuals(const tiny_float *v, const tiny_side *side, long o, int len,
                            tiny_float r[5])
{
    const tiny_copy *c0 = &side->copy[0];
    tiny_float step = 0, gap = 0, zmax = 0, ymax = 0;
    int c, i;
    residual_pass(v + o, c0->slack + o, c0->prev + o, c0->dual + o, len, r);
    if (COPIES(*side) == 1) return;
    /* the other copies' entries and the copies' summed step in one pass per entry */
    for (i = 0; i < len; ++i) {
        const tiny_float vi = v[o + i];
        tiny_float sum = c0->slack[o + i] - c0->prev[o + i];
        for (c = 1; c < COPIES(*side); ++c) {
            const tiny_copy *cc = &side->copy[c];
            const tiny_float z = cc->slack[o + i];
            TINY_MAXTO(gap, TINY_FABS(vi - z));
            TINY_MAXTO(zmax, TINY_FABS(z));
            TINY_MAXTO(ymax, TINY_FABS(cc->dual[o + i]));
            sum += z - cc->prev[o + i];
        }
        TINY_MAXTO(step, TINY_FABS(sum));
    }
    r[0] = tiny_max(r[0], gap);
    r[1] = step;
    r[3] = tiny_max(r[3], zmax);
    r[4] = tiny_max(r[4], ymax);
}

static tiny_residual residuals(const tiny_data *data, const tiny_side *sides,
                               const tiny_workspace *ws, tiny_float rho)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    tiny_float r[TINY_BLOCKS][5];
    tiny_residual res;
    int b;
    /* x - z_c, the copies' step, x, z_c, y_c over the states x_2..x_{N-1}, then x_N; the
     * same over the inputs */
    block_residuals(ws->x, &sides[0], n, (N - 2) * n, r[0]);
    block_residuals(ws->x, &sides[0], (long)(N - 1) * n, n, r[1]);
    block_residuals(ws->u, &sides[1], 0, (N - 1) * m, r[2]);
    res.pri = res.dua = res.pri_scale = res.dua_scale = 0;
    for (b = 0; b < TINY_BLOCKS; ++b) {
        /* the inputs' block (2) with the inputs' penalty */
        const tiny_float rb = b == 2 ? rho * data->input_rho_ratio : rho;
        res.pri_block[b] = r[b][0];
        res.dua_block[b] = rb * r[b][1];
        res.pri_scale_block[b] = tiny_max(r[b][2], r[b][3]);
        res.dua_scale_block[b] = rb * r[b][4];
        res.pri = tiny_max(res.pri, res.pri_block[b]);
        res.dua = tiny_max(res.dua, res.dua_block[b]);
        res.pri_scale = tiny_max(res.pri_scale, res.pri_scale_block[b]);
        res.dua_scale = tiny_max(res.dua_scale, res.dua_scale_block[b]);
    }
    return res;
}

tiny_residual tiny_residuals(const tiny_data *data, const tiny_workspace *ws, tiny_float rho)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    return residuals(data, sides, ws, rho);
}

void tiny_gradient_scales(const tiny_data *data, const tiny_workspace *ws,
                          tiny_float out[TINY_BLOCKS])
{
    const tiny_model *md = &data->model;
    const int n = md->n, m = md->m, N = md->N;
    int k, i;
    out[0] = out[1] = out[2] = 0;
    for (k = 1; k < N; ++k) {
        const tiny_float *M = k < N - 1 ? TINY_MODEL_STAGE(md, Q, k, n * n) : md->Qf;
        const tiny_float *xk = ws->x + (long)k * n, *qk = ws->q + (long)k * n;
        tiny_float *o = k < N - 1 ? &out[0] : &out[1];
        for (i = 0; i < n; ++i) *o = tiny_max(*o, TINY_FABS(dot(M + (long)i * n, xk, n) + qk[i]));
    }
    for (k = 0; k < N - 1; ++k) {
        const tiny_float *uk = ws->u + (long)k * m, *rk = ws->r + (long)k * m;
        const tiny_float *R = TINY_MODEL_STAGE(md, R, k, m * m);
        for (i = 0; i < m; ++i)
            out[2] = tiny_max(out[2], TINY_FABS(dot(R + (long)i * m, uk, m) + rk[i]));
    }
}

tiny_float tiny_gradient_scale(const tiny_data *data, const tiny_workspace *ws)
{
    tiny_float g[TINY_BLOCKS];
    tiny_gradient_scales(data, ws, g);
    return tiny_max(g[0], tiny_max(g[1], g[2]));
}

/* Whether every block's residual meets t (abs + rel * its scale). */
static int blocks_pass(const tiny_float *r, const tiny_float *scale, tiny_float abs_tol,
                       tiny_float rel_tol, tiny_float t)
{
    int b;
    for (b = 0; b < TINY_BLOCKS; ++b)
        if (!(r[b] <= t * (abs_tol + rel_tol * scale[b]))) return 0;
    return 1;
}

/* --------------------------------------------- primal infeasibility */

/* Upper bound on the support function of stage k's set at c, with the
 * multipliers nu >= 0 (sets.StageSets.support_bound):
 * sigma_box(c - G' nu) + h' nu (over the rows with nu > 0). Components of
 * c - G' nu along an infinite bound count as zero when within tol, else the
 * bound is +inf. cbuf: dim. */
static tiny_float support_bound(const tiny_sets *sets, int k, const tiny_float *c,
                                const tiny_float *nu, tiny_float tol, tiny_float *cbuf)
{
    const int d = sets->dim, p = sets->num_halfspaces;
    const tiny_float *lo = sets->lower + (long)k * d, *hi = sets->upper + (long)k * d;
    tiny_float pos = 0, neg = 0, hnu = 0;
    int i, j;
    for (j = 0; j < d; ++j) cbuf[j] = 0;
    if (p > 0) {
        const tiny_float *G = sets->G + (long)k * p * d, *h = sets->h + (long)k * p;
        for (i = 0; i < p; ++i) {
            const tiny_float ni = nu[i];
            for (j = 0; j < d; ++j) cbuf[j] += G[(long)i * d + j] * ni;
            if (ni > 0) hnu += h[i] * ni;
        }
    }
    for (j = 0; j < d; ++j) {
        const tiny_float cj = c[j] - cbuf[j];
        if ((cj > 0 && hi[j] == TINY_INF) || (cj < 0 && lo[j] == -TINY_INF)) {
            if (TINY_FABS(cj) > tol) return TINY_INF;
        } else if (cj > 0) {
            pos += cj * hi[j];
        } else if (cj < 0) {
            neg += cj * lo[j];
        }
    }
    return pos + neg + hnu;
}

#ifndef TINY_NO_CONES
/* Support function of stage k's cones' set at d (ConeSets.support_bound): 0 when d is,
 * within tol, in the polar set (zero off the cones, c ||d_I|| <= -d_a on each), else +inf.
 * free: dim scratch. */
static tiny_float cone_support_bound(const tiny_cones *cones, int k, const tiny_float *d,
                                     tiny_float tol, tiny_float *free)
{
    tiny_float c, s;
    const int *idx;
    int j, i, q;
    for (i = 0; i < cones->dim; ++i) free[i] = 1;
    for (j = 0; j < cones->num_cones; ++j) {
        if (!cone_at(cones, k, j, d, &c, &idx, &q, &s)) continue;
        for (i = 0; i <= q; ++i) free[idx[i]] = 0;
        /* outside the polar cone: at distance (c s + d_a) / sqrt(1 + c^2) from it */
        if (c * s + d[idx[q]] > tol * TINY_SQRT(1 + c * c)) return TINY_INF;
    }
    for (i = 0; i < cones->dim; ++i)
        if (free[i] != 0 && TINY_FABS(d[i]) > tol) return TINY_INF;
    return 0;
}
#endif

/* The dual steps of stage k of one side: step + c * dim = rho (v - z_c) for each copy c;
 * returns their sum (step itself with one copy, else sum, written). */
static const tiny_float *dual_steps(const tiny_side *side, int k, const tiny_float *v,
                                    tiny_float rho, tiny_float *step, tiny_float *sum)
{
    const int d = side->copy[0].dim;
    const long o = (long)k * d;
    int c, i;
    for (c = 0; c < COPIES(*side); ++c) {
        const tiny_float *z = side->copy[c].slack + o;
        tiny_float *st = step + (long)c * d;
        for (i = 0; i < d; ++i) st[i] = rho * (v[o + i] - z[i]);
        if (c == 1) for (i = 0; i < d; ++i) sum[i] = step[i] + st[i];
        else if (c > 1) for (i = 0; i < d; ++i) sum[i] += st[i];
    }
    return COPIES(*side) == 1 ? step : sum;
}

/* The sum of the support bounds of stage k's copies at their dual steps (dual_steps),
 * with each copy's multipliers' step rho max(nu - nu_prev, 0) (into nud). */
static tiny_float side_support(const tiny_side *side, int k, const tiny_float *step,
                               tiny_float rho, tiny_float tol, tiny_float *nud,
                               tiny_float *cbuf)
{
    tiny_float support = 0;
    int c, i;
    for (c = 0; c < COPIES(*side) && isfinite(support); ++c) {
        const tiny_copy *cc = &side->copy[c];
        for (i = 0; i < cc->mult; ++i) {
            const long j = (long)k * cc->mult + i;
            const tiny_float dn = cc->nu[j] - cc->nu_prev[j];
            nud[i] = (dn > 0 ? dn : 0) * rho;
        }
        support += cc->kind->support_bound(cc->set, k, step + (long)c * cc->dim, nud, tol,
                                           cbuf);
    }
    return support;
}

TINY_COLD
static int certificate(const tiny_data *data, const tiny_side *sides, tiny_workspace *ws,
                       tiny_float rho, tiny_float eps)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    const tiny_model *md = &data->model;
    const tiny_float rho_u = rho * data->input_rho_ratio;
    tiny_float *mu = ws->scratch;              /* n */
    tiny_float *mu1 = mu + n;                  /* n */
    tiny_float *dx = mu1 + n;                  /* n: the sum of the copies' steps */
    tiny_float *dusum = dx + n;                /* m */
    tiny_float *cbuf = dusum + m;              /* max(n, m) */
    tiny_float *sx = cbuf + n + m;             /* TINY_SIDE_COPIES * n: each copy's step */
    tiny_float *su = sx + TINY_SIDE_COPIES * n;        /* TINY_SIDE_COPIES * m */
    tiny_float *nud = su + TINY_SIDE_COPIES * m;       /* max(px, pu) */
    tiny_float norm = 0, orth = 0, support = 0, b_mu = 0;
    int k, i, c;
    for (c = 0; c < COPIES(sides[0]); ++c)
        for (i = n; i < N * n; ++i)
            norm = tiny_max(norm, TINY_FABS(rho * (ws->x[i] - sides[0].copy[c].slack[i])));
    for (c = 0; c < COPIES(sides[1]); ++c)
        for (i = 0; i < (N - 1) * m; ++i)
            norm = tiny_max(norm, TINY_FABS(rho_u * (ws->u[i] - sides[1].copy[c].slack[i])));
    if (norm <= TINY_TINY) return 0;
    /* sx holds the copies' steps of stage k: computed once per stage, for mu at stage
     * k + 1 and then for stage k's support */
    copy_vec(mu, dual_steps(&sides[0], N - 1, ws->x, rho, sx, dx), n);
    for (k = N - 1; k >= 1; --k) {
        /* mu = mu_{k+1} (1-based numbering of the certificate, row k of E) */
        /* the transition x_{k-1} -> x_k (0-based) */
        const tiny_float *A = TINY_MODEL_STAGE(md, A, k - 1, n * n);
        const tiny_float *B = TINY_MODEL_STAGE(md, B, k - 1, n * m);
        const tiny_float *f = TINY_MODEL_STAGE(md, f, k - 1, n);
        const tiny_float *du;
        support += side_support(&sides[0], k, sx, rho, eps * norm, nud, cbuf);
        if (!isfinite(support)) return 0;
        b_mu += dot(mu, f, n);
        du = dual_steps(&sides[1], k - 1, ws->u, rho_u, su, dusum);
        mat_t_vec(cbuf, B, mu, n, m);
        for (i = 0; i < m; ++i) {
            /* the inputs' step made exactly -B' mu (copy 0's, the box's, takes the
             * difference): the support is then bounded at a delta exactly in E's row
             * space, and a leftover within eps |delta| cannot pass for a certificate at
             * the width of the box times it (a feasible problem was primal_infeasible) */
            const tiny_float r = du[i] + cbuf[i];
            orth = tiny_max(orth, TINY_FABS(r));
            su[i] -= r;
        }
        /* orth only grows and must end <= eps norm: stop as soon as it cannot */
        if (!(orth <= eps * norm)) return 0;
        support += side_support(&sides[1], k - 1, su, rho_u, eps * norm, nud, cbuf);
        if (!isfinite(support)) return 0;
        mat_t_vec(mu1, A, mu, n, n);
        if (k > 1) {
            const tiny_float *dxk = dual_steps(&sides[0], k - 1, ws->x, rho, sx, dx);
            for (i = 0; i < n; ++i) mu1[i] += dxk[i];
        }
        copy_vec(mu, mu1, n);
    }
    b_mu += dot(mu, ws->x0, n);
    return orth <= eps * norm && support - b_mu < -eps * norm;
}

int tiny_primal_infeasibility_certificate(const tiny_data *data, tiny_workspace *ws,
                                          tiny_float rho, tiny_float eps)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    return certificate(data, sides, ws, rho, eps);
}

/* ------------------------------------------------------------ rho ladder */

int tiny_choose_rho(const tiny_data *data, int index, const tiny_residual *res,
                    tiny_float tolerance)
{
    tiny_float rho, ideal;
    /* a zero residual is the rule's limit: ideal 0 (r_pri = 0) or +inf (r_dua = 0) */
    if (res->pri <= 0 && res->dua <= 0) return index;
    rho = data->caches[index].rho;
    if (res->pri <= 0) {
        ideal = 0;
    } else if (res->dua <= 0) {
        ideal = TINY_INF;
    } else {
        ideal = rho * TINY_SQRT((res->pri / tiny_max(res->pri_scale, TINY_TINY))
                                / (res->dua / tiny_max(res->dua_scale, TINY_TINY)));
    }
    /* one rung of the ladder towards the ideal value */
    if (ideal > tolerance * rho) return index + 1 < data->num_caches ? index + 1 : index;
    if (ideal < rho / tolerance) return index > 0 ? index - 1 : index;
    return index;
}

static void switch_rho(const tiny_side *sides, tiny_float old_rho, tiny_float new_rho)
{
    const tiny_float s = old_rho / new_rho;
    int side, c;
    for (side = 0; side < 2; ++side)
        for (c = 0; c < COPIES(sides[side]); ++c) {
            const tiny_copy *cc = &sides[side].copy[c];
            scale_vec(cc->dual, s, cc->stages * cc->dim);
            if (cc->mult == 0) continue;
            scale_vec(cc->nu, s, cc->stages * cc->mult);
            scale_vec(cc->nu_prev, s, cc->stages * cc->mult);
        }
}

void tiny_switch_rho(const tiny_data *data, tiny_workspace *ws, tiny_float old_rho,
                     tiny_float new_rho)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    switch_rho(sides, old_rho, new_rho);
}

/* ------------------------------------------------------------ warm start */

static void shift_rows(tiny_float *arr, int rows, int width)
{
    if (rows > 1) copy_vec(arr, arr + width, (rows - 1) * width);
}

void tiny_shift(const tiny_data *data, tiny_workspace *ws)
{
    tiny_side sides[2];
    int side, c;
    tiny_sides(data, ws, sides);
    for (side = 0; side < 2; ++side)
        for (c = 0; c < COPIES(sides[side]); ++c) {
            const tiny_copy *cc = &sides[side].copy[c];
            shift_rows(cc->slack, cc->stages, cc->dim);
            shift_rows(cc->dual, cc->stages, cc->dim);
            if (cc->mult > 0) shift_rows(cc->nu, cc->stages, cc->mult);
        }
}

void tiny_reset(const tiny_data *data, tiny_workspace *ws)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    const int lx = N * n, lu = (N - 1) * m;
    tiny_side sides[2];
    int side, c;
    zero_vec(ws->x, lx);
    zero_vec(ws->u, lu);
    zero_vec(ws->qt, lx);
    zero_vec(ws->rt, lu);
    zero_vec(ws->p, lx);
    zero_vec(ws->d, lu);
    tiny_sides(data, ws, sides);
    for (side = 0; side < 2; ++side)
        for (c = 0; c < COPIES(sides[side]); ++c) {
            const tiny_copy *cc = &sides[side].copy[c];
            zero_vec(cc->slack, cc->stages * cc->dim);
            zero_vec(cc->dual, cc->stages * cc->dim);
            zero_vec(cc->prev, cc->stages * cc->dim);
            if (cc->mult == 0) continue;
            zero_vec(cc->nu, cc->stages * cc->mult);
            zero_vec(cc->nu_prev, cc->stages * cc->mult);
        }
    if (ws->polish != NULL) ws->polish->verified[ws->polish->active_len] = 0;
}

/* ------------------------------------------------------------- the solve */

/* Polish attempt inside tiny_solve: guess the active set at this check and compare it
 * with the previous check's (pw->guess); try tiny_polish when ADMM has converged or the
 * guess has been stable for polish_stable checks, once per guess. Returns 1 when a
 * polish verified (its point is then copied to ws->x, ws->u). */
/* polish.POLISH_EARLY_REFINE, polish.POLISH_CONE_FREE_EVERY (see polish_at_check) */
#define TINY_POLISH_EARLY_REFINE 10
#define TINY_POLISH_CONE_FREE_EVERY 4

typedef struct {
    int have_guess;    /* pw->guess holds this solve's previous guess */
    int stable;        /* checks the current guess has been unchanged */
    int tried;         /* the current guess was polished already: 1 with repairs, 2 without
                        * (its cones-inactive form, see polish_at_check) */
    int held;          /* checks so far whose guess held a cone before ADMM's convergence */
} polish_state;

/* The cones' part of the guess; whether it holds a cone (with the polish's steps below). */
static int polish_guess_cones(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                              tiny_polish_workspace *pw, int write);
static void polish_guess_sets(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                              tiny_polish_workspace *pw);
/* The box and row masks of a mask array laid out as pw->active (tiny_polish_bind_masks):
 * the blocks x_upper, x_lower, x_rows (N stages), u_upper, u_lower, u_rows (N - 1 stages),
 * block b at offset[b], width[b] masks a stage. */
#define MASK_BLOCKS 6
typedef struct {
    long offset[MASK_BLOCKS];
    int width[MASK_BLOCKS], stages[MASK_BLOCKS];
} mask_layout;

static mask_layout mask_layout_of(const tiny_data *data)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    const int width[MASK_BLOCKS] = {n, n, data->x_sets.num_halfspaces,
                                    m, m, data->u_sets.num_halfspaces};
    mask_layout l;
    long at = 0;
    int b;
    for (b = 0; b < MASK_BLOCKS; ++b) {
        l.width[b] = width[b];
        l.stages[b] = b < 3 ? N : N - 1;
        l.offset[b] = at;
        at += (long)l.stages[b] * width[b];
    }
    return l;
}

/* The kept factorisation moved one stage earlier (with the polish's steps below). */
static int stage_differs(const tiny_mask *a, int ka, const tiny_mask *b, int kb, int width);
static int polish_run(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                      tiny_polish_workspace *pw, const tiny_polish_settings *st, int guess,
                      tiny_polish_info *info);
static int factored_stage(int k, int moved);
static int latest_differing_stage(const tiny_data *data, const tiny_mask *a, const tiny_mask *b,
                                  int moved);
static tiny_float side_relative(const tiny_data *data, const tiny_polish_workspace *pw,
                                tiny_float ax, tiny_float au);
static int polish_repair(const tiny_data *data, tiny_polish_workspace *pw,
                         const tiny_polish_settings *st, const tiny_polish_info *info);
static void polish_solve_on(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                            tiny_polish_workspace *pw, const tiny_polish_settings *st,
                            tiny_polish_info *info);

/* Whether the kept factorisation can ever move one stage earlier (polish_shift_stage): a
 * time-invariant model (S = 1) without cones, and the kept P. */
static int polish_can_move(const tiny_data *data, const tiny_polish_workspace *pw)
{
    return pw->P != NULL && data->model.S == 1 && !TINY_HAS_CONES(data->x_cones)
           && !TINY_HAS_CONES(data->u_cones);
}

/* The polish's settings of a solve (tiny_settings' polish_* fields). */
static tiny_polish_settings polish_settings(const tiny_settings *st)
{
    tiny_polish_settings pst;
    pst.sigma = st->polish_sigma;
    pst.delta = st->polish_delta;
    pst.tol = st->polish_tol;
    pst.refine_iter = st->polish_refine_iter;
    pst.repairs = st->polish_repairs;
    return pst;
}

/* A verified polish is the solve's answer: its masks become the last verified set, its
 * point ws->x, ws->u, its residuals the info's. Returns pinfo->verified. */
static int polish_accept(const tiny_data *data, tiny_workspace *ws,
                         const tiny_polish_info *pinfo, tiny_info *info)
{
    tiny_polish_workspace *pw = ws->polish;
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    info->factorizations += pinfo->factorizations;
    if (!pinfo->verified) return 0;
    copy_mask(pw->verified, pw->active, pw->active_len);
    pw->verified[pw->active_len] = 1;
    copy_vec(ws->x, pw->x, N * n);
    copy_vec(ws->u, pw->u, (N - 1) * m);
    info->primal_residual = pinfo->primal_residual;
    info->dual_residual = pinfo->dual_residual;
    return 1;
}

/* One block's verified polish in ADMM's variables (the fixed point of the box-and-halfspace
 * copy): slack = the point, scaled dual = (lam + G'eta) / rho, scaled halfspace multipliers
 * eta / rho; stages first.. (x_1 = x0 is not iterated on). */
static void block_into_iterate(const tiny_sets *s, const tiny_float *V, const tiny_float *lam,
                               const tiny_float *eta, tiny_float rho, int first,
                               tiny_float *slack, tiny_float *dual, tiny_float *nu)
{
    const int d = s->dim, p = s->num_halfspaces;
    int k, i, l;
    for (k = first; k < s->stages; ++k) {
        for (i = 0; i < d; ++i) {
            const long j = (long)k * d + i;
            tiny_float v = lam[j];
            for (l = 0; l < p; ++l) v += s->G[((long)k * p + l) * d + i] * eta[(long)k * p + l];
            slack[j] = V[j];
            dual[j] = v / rho;
        }
        for (l = 0; l < p; ++l) nu[(long)k * p + l] = eta[(long)k * p + l] / rho;
    }
}

/* After a warm step's verified polish (no cones): the ADMM iterate is the polished
 * solution, the warm start of the next step (numpy_engine.polish_into_iterate). */
static void polish_into_iterate(const tiny_data *data, tiny_workspace *ws, tiny_float rho)
{
    const tiny_polish_workspace *pw = ws->polish;
    const int n = data->model.n, N = data->model.N, px = data->x_sets.num_halfspaces;
    if (pw->side_free[0]) {      /* nothing held: the slack is the point, the duals zero */
        copy_vec(ws->z + n, pw->x + n, (N - 1) * n);
        zero_vec(ws->y + n, (N - 1) * n);
        zero_vec(ws->nu_x + px, (N - 1) * px);
    } else {
        block_into_iterate(&data->x_sets, pw->x, pw->lam_x, pw->eta_x, rho, 1, ws->z, ws->y,
                           ws->nu_x);
    }
    block_into_iterate(&data->u_sets, pw->u, pw->lam_u, pw->eta_u, rho * data->input_rho_ratio,
                       0, ws->w, ws->g, ws->nu_u);
}

static int polish_at_check(const tiny_data *data, const tiny_settings *st, tiny_workspace *ws,
                           tiny_float rho, int converged, polish_state *ps, tiny_info *info)
{
    tiny_polish_workspace *pw = ws->polish;
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    tiny_polish_settings pst;
    tiny_polish_info pinfo;
    int same = ps->have_guess, kept;
    /* Before ADMM's convergence a guess holding a cone is tried in its cones-inactive form
     * (the boxes' and halfspaces' part, no cone held), without repairs and with at most
     * TINY_POLISH_EARLY_REFINE refinement steps: the cones' copies carry multipliers long
     * after the cones have left the optimal active set, while an early held cone is rarely
     * right (each wrong one costs Newton steps and repairs: on the rocket 5 attempts and
     * 14.7 ms instead of 250 us). That form is guessed at every
     * TINY_POLISH_CONE_FREE_EVERY-th such check only (its stability counted over those):
     * guessed at every check it made the rocket's solves 15% slower. */
    const int cone_free = !converged && polish_guess_cones(data, ws, rho, pw, 0);
    if (cone_free) {
        if (st->polish_stable <= 0 || ++ps->held % TINY_POLISH_CONE_FREE_EVERY != 0) return 0;
        polish_guess_sets(data, ws, rho, pw);
        zero_mask(pw->x_cones, (long)N * n);
        zero_mask(pw->u_cones, (long)(N - 1) * m);
    } else {
        tiny_polish_guess(data, ws, rho, pw);
    }
    ps->have_guess = 1;
    /* A guess equal to the last verified set (warm-start state; in a closed loop the
     * active set rarely changes from one step to the next, and its factorisation is
     * usually the one kept) is tried at once, without waiting for it to be stable. */
    kept = st->polish_stable > 0 && !cone_free && pw->verified[pw->active_len] != 0;
    if (masks_differ(pw->active, pw->guess, pw->active_len)) same = 0;
    if (masks_differ(pw->active, pw->verified, pw->active_len)) kept = 0;
    copy_mask(pw->guess, pw->active, pw->active_len);
    if (same) {
        ++ps->stable;
    } else {
        ps->stable = 0;
        ps->tried = 0;
    }
    if (ps->tried == 1 || (ps->tried && cone_free)
        || !(converged || kept || (st->polish_stable > 0 && ps->stable >= st->polish_stable)))
        return 0;
    ps->tried = cone_free ? 2 : 1;
    pst = polish_settings(st);
    if (cone_free) {
        if (pst.refine_iter > TINY_POLISH_EARLY_REFINE) pst.refine_iter = TINY_POLISH_EARLY_REFINE;
        pst.repairs = 0;
    }
    ++info->polish_attempts;
    polish_run(data, ws, rho, pw, &pst, 0, &pinfo);
    return polish_accept(data, ws, &pinfo, info);
}

/* Whether the masks (pw->active, a fresh guess) are the last verified set or, on a
 * time-invariant model without cones and with the kept P, that set moved one stage earlier
 * as the warm start was (tiny_shift: the last stage repeated): in a closed loop the held
 * input limits of a saturation move one stage earlier per step. When the verified set
 * holds nothing at its last stages (the states' N-2, N-1, the inputs' N-2) the kept
 * factorisation moves with it (the free tail's, polish_shift_stage); otherwise (a limit
 * held to the horizon's end) the moved set is tried only if it differs from the verified
 * one before stage N/2, so that a wrong guess costs at most half a factorisation
 * (emulated Cortex-M4, quadrotor: steps saturated to the end 599k-422k -> 411k-236k;
 * without that bound the n sweep's largest steps grew by up to 1.5x). */
static int polish_guess_is_verified(const tiny_data *data, const tiny_polish_workspace *pw)
{
    const mask_layout l = mask_layout_of(data);
    const tiny_mask *a = pw->active, *v = pw->verified;
    long j;
    int b, k, tail_free = 1;
    if (!masks_differ(a, v, pw->active_len)) return 1;
    /* (without a move, generated single precision code, every such step would refactor
     * all stages) */
    if (!polish_can_move(data, pw)) return 0;
    for (b = 0; b < MASK_BLOCKS; ++b) {
        const int last = l.stages[b] - 1, w = l.width[b];
        for (j = (long)(b < 3 ? last - 1 : last) * w; j < (long)(last + 1) * w; ++j)
            if (v[l.offset[b] + j] != 0) tail_free = 0;
        for (k = 0; k < l.stages[b]; ++k)
            if (stage_differs(a + l.offset[b], k, v + l.offset[b], factored_stage(k, last), w))
                return 0;
    }
    return tail_free || 2 * latest_differing_stage(data, a, v, 0) < data->model.N;
}

/* A warm step (the last verified set exists, so ws holds the previous solve's iterate,
 * shifted) is polished before any ADMM iteration when the guess from that warm start is
 * the last verified set or that set moved one stage earlier (polish_guess_is_verified;
 * the kept factorisation, or it moved, polish_shift_stage). A guess that fails only by
 * multipliers' signs (a held limit the new plan leaves: the point feasible) gets one
 * repair, which releases them; one that fails otherwise is left to ADMM and the polish at
 * its checks (emulated Cortex-M4, quadrotor: a released saturation 693k -> 352k
 * instructions; every repair, or any guess, grew the sweeps' largest steps by up to 1.3x:
 * the repairs' factorisations; numpy_engine._polish_warm_step). Returns 1 when the polish
 * verified; the ADMM iterate is then that solution in ADMM's variables
 * (polish_into_iterate), as after any verified polish without cones. */
static int polish_warm_step(const tiny_data *data, const tiny_settings *st, tiny_workspace *ws,
                            tiny_info *info)
{
    tiny_polish_workspace *pw = ws->polish;
    const tiny_float rho = data->caches[ws->rho_index].rho;
    tiny_polish_settings pst;
    tiny_polish_info pinfo;
    pst = polish_settings(st);
    pst.repairs = 0;
    tiny_polish_guess(data, ws, rho, pw);
    if (!polish_guess_is_verified(data, pw)) return 0;
    ++info->polish_attempts;
    polish_run(data, ws, rho, pw, &pst, 0, &pinfo);
    if (!pinfo.verified && st->polish_repairs > 0 && pw->factor_valid
        && pinfo.primal_relative <= pst.tol && polish_repair(data, pw, &pst, &pinfo))
        polish_solve_on(data, ws, rho, pw, &pst, &pinfo);
    if (!polish_accept(data, ws, &pinfo, info)) return 0;
    polish_into_iterate(data, ws, rho);
    return 1;
}

/* ------------------------------------------------ x0 and the first transition */

/* The least c'u over the box of stage 0 of `us` (-inf when unbounded below). */
static tiny_float least_over_box(const tiny_sets *us, const tiny_float *c)
{
    tiny_float least = 0;
    int j;
    for (j = 0; j < us->dim; ++j) {
        if (c[j] > 0) {
            least += c[j] * us->lower[j];
        } else if (c[j] < 0) {
            least += c[j] * us->upper[j];
        }
    }
    return least;
}

/* The largest over the finite stage-2 state rows g'x_2 <= h (the upper bounds, the lower
 * bounds, the halfspace rows) of the least g'x_2 - h over u_1's box, x_2 = A_1 x0 + B_1 u_1
 * + f_1 (numpy_engine.first_transition_least); -inf without finite rows.  scratch: n + m. */
static tiny_float first_transition_violation(const tiny_data *data, const tiny_float *x0,
                                             tiny_float *scratch)
{
    const tiny_model *md = &data->model;
    const tiny_sets *xs = &data->x_sets, *us = &data->u_sets;
    const int n = md->n, m = md->m, p = xs->num_halfspaces;
    const tiny_float *A = TINY_MODEL_STAGE(md, A, 0, n * n);
    const tiny_float *B = TINY_MODEL_STAGE(md, B, 0, n * m);
    const tiny_float *f = TINY_MODEL_STAGE(md, f, 0, n);
    const tiny_float *lo = xs->lower + n, *hi = xs->upper + n;
    tiny_float *ax = scratch, *c = scratch + n, worst = -TINY_INF;
    int i, j, r;
    mat_vec(ax, A, x0, n, n);
    for (i = 0; i < n; ++i) ax[i] += f[i];
    for (i = 0; i < n; ++i) {
        if (hi[i] != TINY_INF) {          /* x_2,i <= hi */
            copy_vec(c, B + (long)i * m, m);
            worst = tiny_max(worst, ax[i] + least_over_box(us, c) - hi[i]);
        }
        if (lo[i] != -TINY_INF) {         /* -x_2,i <= -lo */
            for (j = 0; j < m; ++j) c[j] = -B[(long)i * m + j];
            worst = tiny_max(worst, -ax[i] + least_over_box(us, c) + lo[i]);
        }
    }
    for (r = 0; r < p; ++r) {
        const tiny_float *g = xs->G + ((long)p + r) * n;
        const tiny_float h = xs->h[p + r];
        if (h == TINY_INF) continue;
        mat_t_vec(c, B, g, n, m);          /* c = B' g */
        worst = tiny_max(worst, dot(g, ax, n) + least_over_box(us, c) - h);
    }
    return worst;
}

static tiny_float x0_violation(const tiny_data *data, const tiny_side *states,
                               tiny_workspace *ws)
{
    tiny_float worst = first_transition_violation(data, ws->x0, ws->scratch);
    int c;
    for (c = 0; c < states->count; ++c) {
        const tiny_copy *cp = &states->copy[c];
        worst = tiny_max(worst, cp->kind->violation(cp->set, 0, ws->x0));
    }
    return worst;
}

tiny_float tiny_x0_violation(const tiny_data *data, tiny_workspace *ws)
{
    tiny_side sides[2];
    tiny_sides(data, ws, sides);
    return x0_violation(data, &sides[0], ws);
}

/* Whether the output's states (x0 rolled out with the input slack w, as output_slack returns
 * them; not written) meet the states' sets to the stated primal tolerance of their block
 * (x_2..x_{N-1}, x_N): ADMM's residuals are its iterate's, and the rollout of w carries
 * |w - u| through the dynamics (numpy_engine.output_states_hold). Scratch: 4 n. */
static int output_states_hold(const tiny_data *data, const tiny_side *sides,
                              const tiny_workspace *ws, const tiny_settings *st,
                              const tiny_residual *res, tiny_float *scratch)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    tiny_float *cur = scratch, *next = cur + n, *scr = next + n, *t;
    int k, c;
    copy_vec(cur, ws->x0, n);
    for (k = 0; k < N - 1; ++k) {
        const int b = k + 2 == N ? 1 : 0;
        const tiny_float tol = st->abs_pri_tol + st->rel_pri_tol * res->pri_scale_block[b];
        step_dynamics(data, k, cur, sides[1].copy[0].slack + (long)k * m, next, scr);
        for (c = 0; c < COPIES(sides[0]); ++c) {
            const tiny_copy *cc = &sides[0].copy[c];
            if (cc->kind->violation(cc->set, k + 1, next) > tol) return 0;
        }
        t = cur;
        cur = next;
        next = t;
    }
    return 1;
}

int tiny_solve(const tiny_data *data, const tiny_settings *st, tiny_workspace *ws,
               tiny_info *info)
{
    const int timed = TINY_TIMED(st);
    const double start = timed ? st->clock(st->clock_ctx) : 0.0;
    int polishing = ws->polish != NULL && st->polish_refine_iter > 0;
    int status = TINY_MAX_ITER_REACHED, switches = 0, it, polished = 0, warm = 0, x0_feasible, i;
    tiny_float x0max = 0;
    long next_adapt = st->adaptive_rho_interval, retry_until = -1;
    tiny_float pri = TINY_INF, dua = TINY_INF, tighten = 1;
    polish_state ps;
    tiny_side sides[2];
    ps.have_guess = 0;
    ps.stable = 0;
    ps.tried = 0;
    ps.held = 0;
    info->polished = 0;
    info->polish_attempts = 0;
    info->factorizations = 0;
    tiny_sides(data, ws, sides);
    /* x_1 = x0 is data: its set and the first transition are checked at the primal
     * tolerance, not iterated on; an infeasible x0 is not polished (a polish holds
     * x_1 = x0 as given: its KKT conditions are those of the other stages) */
    for (i = 0; i < data->model.n; ++i) x0max = tiny_max(x0max, TINY_FABS(ws->x0[i]));
    x0_feasible = x0_violation(data, &sides[0], ws) <= st->abs_pri_tol + st->rel_pri_tol * x0max;
    info->x0_feasible = x0_feasible;
    if (!x0_feasible) polishing = 0;
    if (polishing) tiny_polish_twins(data, ws->polish);
    /* a warm step is polished before any iteration (polish_warm_step); not with cones,
     * whose early guesses are rarely right (polish_at_check) */
    if (polishing && st->polish_stable > 0 && ws->polish->verified[ws->polish->active_len] != 0
        && !TINY_HAS_CONES(data->x_cones) && !TINY_HAS_CONES(data->u_cones)
        && polish_warm_step(data, st, ws, info)) {
        status = TINY_SOLVED;
        polished = warm = 1;
    }
    for (it = 1; !polished && it <= st->max_iter; ++it) {
        const tiny_cache *cache = &data->caches[ws->rho_index];
        const tiny_float rho = cache->rho;
        linear_cost(data, sides, ws, rho);
        tiny_backward_pass(data, cache, ws);
        tiny_forward_pass(data, cache, ws);
        if (update_slacks(data, sides, ws) != TINY_OK) {
            output_slack(data, sides, ws);
            info->status = status;
            info->iterations = it;
            info->rho_switches = switches;
            info->primal_residual = pri;
            info->dual_residual = dua;
            return TINY_ERROR_EMPTY_SET;
        }
        update_duals(sides, ws);
        if (it % st->check_termination == 0 || it == st->max_iter) {
            tiny_residual res = residuals(data, sides, ws, rho);
            const tiny_float eps_pri = st->abs_pri_tol + st->rel_pri_tol * res.pri_scale;
            tiny_float eps_dua = st->abs_dua_tol + st->rel_dua_tol * res.dua_scale;
            const int adapt = st->adaptive_rho && data->num_caches > 1
                              && it >= next_adapt;
            const int pri_ok = blocks_pass(res.pri_block, res.pri_scale_block, st->abs_pri_tol,
                                           st->rel_pri_tol, 1);
            int full_scale = 0, converged, b;
            pri = res.pri;
            dua = res.dua;
            if ((pri_ok && st->rel_dua_tol > 0
                 && !blocks_pass(res.dua_block, res.dua_scale_block, st->abs_dua_tol,
                                 st->rel_dua_tol, 1)) || adapt) {
                /* the dual scales' cost-gradient parts are needed: compute them now */
                tiny_float g[TINY_BLOCKS];
                tiny_gradient_scales(data, ws, g);
                for (b = 0; b < TINY_BLOCKS; ++b) {
                    res.dua_scale_block[b] = tiny_max(res.dua_scale_block[b], g[b]);
                    res.dua_scale = tiny_max(res.dua_scale, g[b]);
                }
                eps_dua = st->abs_dua_tol + st->rel_dua_tol * res.dua_scale;
                full_scale = 1;
            }
            if (st->log) st->log(st->log_ctx, it, pri, eps_pri, dua, eps_dua, rho);
            converged = blocks_pass(res.pri_block, res.pri_scale_block, st->abs_pri_tol,
                                    st->rel_pri_tol, tighten)
                        && blocks_pass(res.dua_block, res.dua_scale_block, st->abs_dua_tol,
                                       st->rel_dua_tol, tighten);
            if (polishing && polish_at_check(data, st, ws, rho, converged, &ps, info)) {
                status = TINY_SOLVED;
                polished = 1;
                /* the next step's warm start (and guess) from the exact solution, in
                 * single precision too: its multipliers carry float32's rounding times the
                 * penalty, but the next step's guess is then the plan shifted, not ADMM's
                 * few iterations (emulated Cortex-M4: the quadrotor's largest warm step
                 * 1869k -> 934k instructions, no sweep's by more than 0.4%. A first input
                 * moved to 1.6e-4 from the optimum at n = 16, where a held bound's true
                 * multiplier is 0: inside float32's verification tolerance, POLISH_TOL_FLOAT) */
                if (!TINY_HAS_CONES(data->x_cones) && !TINY_HAS_CONES(data->u_cones))
                    polish_into_iterate(data, ws, rho);
                break;
            }
            if (converged) {
                /* without polishing, or after a polish failed: a tenth of the tolerances,
                 * six times at most (then the iterate is as good as ADMM gets it) */
                if (!polishing || tighten < TINY_LIT(2e-6)) {
                    /* solved when the states returned meet the tolerance too; else on */
                    if (output_states_hold(data, sides, ws, st, &res, ws->scratch)) {
                        status = TINY_SOLVED;
                        break;
                    }
                } else {
                    tighten *= TINY_LIT(0.1);
                    /* and at most as many iterations again (at least 50) as the first
                     * convergence took: a problem infeasible below the tolerance never
                     * polishes */
                    if (retry_until < 0) retry_until = 2L * it + 50;
                }
            }
            if (retry_until >= 0 && it >= retry_until && pri_ok
                && blocks_pass(res.dua_block, res.dua_scale_block, st->abs_dua_tol,
                               st->rel_dua_tol, 1)
                && output_states_hold(data, sides, ws, st, &res, ws->scratch)) {
                status = TINY_SOLVED;
                break;
            }
            if (st->check_infeasibility > 0 && it % st->check_infeasibility == 0
                && certificate(data, sides, ws, rho, st->eps_primal_infeasible)) {
                status = TINY_PRIMAL_INFEASIBLE;
                break;
            }
            if (adapt && full_scale) {
                const int new_index = tiny_choose_rho(data, ws->rho_index, &res,
                                                      st->adaptive_rho_tolerance);
                if (new_index != ws->rho_index) {
                    switch_rho(sides, rho, data->caches[new_index].rho);
                    ws->rho_index = new_index;
                    ++switches;
                }
                /* back off: the k-th switch waits interval * 2^k iterations for the next */
                next_adapt = it + st->adaptive_rho_interval * (1L << (switches < 20 ? switches : 20));
            }
            if (it == st->max_iter && pri_ok
                && blocks_pass(res.dua_block, res.dua_scale_block, st->abs_dua_tol,
                               st->rel_dua_tol, 1)
                && output_states_hold(data, sides, ws, st, &res, ws->scratch))
                status = TINY_SOLVED;   /* the last iterate meets the stated tolerances */
        }
        if (timed && st->clock(st->clock_ctx) - start >= st->time_limit) {
            if (it % st->check_termination != 0) {
                const tiny_residual res = residuals(data, sides, ws, rho);
                pri = res.pri;
                dua = res.dua;
            }
            status = TINY_TIME_LIMIT_REACHED;
            break;
        }
    }
    if (it > st->max_iter) it = st->max_iter;
    if (warm) it = 0;    /* answered by the warm step's polish: no ADMM iteration */
    if (!polished) output_slack(data, sides, ws);
    info->status = x0_feasible ? status : TINY_PRIMAL_INFEASIBLE;
    info->iterations = it;
    info->rho_switches = switches;
    info->polished = polished;
    if (!polished) {
        info->primal_residual = pri;
        info->dual_residual = dua;
    }
    return TINY_OK;
}

/* ------------------------------------------------------------- polishing */
/* tinympc/polish.py step by step: guess the active set, factor the stage-wise
 * Riccati recursion of the regularised equality-constrained problem, refine by
 * the proximal method of multipliers, verify the stated problem's KKT
 * conditions, repair the guess. */

static int is_on(tiny_mask v) { return v != 0; }

static tiny_float amax(const tiny_float *a, long len)
{
    tiny_float v = 0;
    long i;
    for (i = 0; i < len; ++i) v = tiny_max(v, TINY_FABS(a[i]));
    return v;
}

/* max |a_i|, or +inf when an entry is not finite */
static tiny_float amax_finite(const tiny_float *a, long len)
{
    tiny_float v = 0;
    long i;
    for (i = 0; i < len; ++i) {
        const tiny_float t = TINY_FABS(a[i]);
        if (!(t <= v)) v = isfinite(t) ? t : TINY_INF;
    }
    return v;
}

/* The largest sign violation of a block's box multipliers lam: >= 0 at an upper bound,
 * <= 0 at a lower one, free when both are held (an equality) */
static tiny_float box_sign_violation(const tiny_mask *upper, const tiny_mask *lower,
                                     const tiny_float *lam, long len)
{
    tiny_float sign = 0;
    long i;
    for (i = 0; i < len; ++i)
        if (is_on(upper[i]) != is_on(lower[i]))
            sign = tiny_max(sign, is_on(upper[i]) ? -lam[i] : lam[i]);
    return sign;
}

/* ---- active cones in the polish (polish.ConeTerms) ---------------------------------- */

/* polish.CONE_APEX_TOL, polish.POLISH_NEWTON */
#define TINY_CONE_APEX_TOL TINY_LIT(1e-7)
#define TINY_POLISH_NEWTON 12
/* polish.POLISH_NEWTON_REFINE: refinement steps of one Newton step at most (the multipliers
 * carry over to the next Newton step) */
#define TINY_POLISH_NEWTON_REFINE 20
/* polish.POLISH_ESCALATE, polish.POLISH_NEAR: a stalled refinement that fails only by its
 * active rows' residual is continued once at TINY_POLISH_ESCALATE times the penalty; not in
 * single precision (1: never), whose rounding the larger penalty carries into the
 * multipliers */
#ifndef TINY_POLISH_ESCALATE
#ifdef TINY_USE_FLOAT
#define TINY_POLISH_ESCALATE 1
#else
#define TINY_POLISH_ESCALATE 100
#endif
#endif
#define TINY_POLISH_NEAR TINY_LIT(1e4)
/* polish.POLISH_ENTRY_FACTOR: each input's stationarity and box multiplier sign against its
 * own terms, to this times the tolerance (beside the test against the gradient's scale) */
#define TINY_POLISH_ENTRY_FACTOR TINY_LIT(1e3)
/* polish.RECOVER_PIVOT: the least pivot^2 of a stage's multiplier recovery (its columns are
 * unit vectors: below it they are dependent to rounding) */
#ifdef TINY_USE_FLOAT
#define TINY_RECOVER_PIVOT TINY_LIT(1e-4)
#else
#define TINY_RECOVER_PIVOT 1e-8
#endif

/* One side's cones in a polish: the cones, the first stage iterated on, and the side's
 * states (masks), stationarity terms and linearisation point, each (stages, dim). */
typedef struct {
    const tiny_cones *cones;
    int first;
    tiny_mask *state;
    tiny_float *term, *lin;
} cone_side;

static cone_side cone_side_of(const tiny_data *data, const tiny_polish_workspace *pw,
                              int inputs)
{
    cone_side cs;
    cs.cones = inputs ? &data->u_cones : &data->x_cones;
    cs.first = inputs ? 0 : 1;
    cs.state = inputs ? pw->u_cones : pw->x_cones;
    cs.term = inputs ? pw->cone_u : pw->cone_x;
    cs.lin = inputs ? pw->lin_u : pw->lin_x;
    return cs;
}

/* Component i < q of the unit vector of v_I (norm s; e_0 where v_I = 0). */
static tiny_float unit_at(const tiny_float *v, const int *idx, int i, tiny_float s)
{
    return s > 0 ? v[idx[i]] / s : (i == 0 ? 1 : 0);
}

/* Component i <= q of grad f = (n, -c) at v. */
static tiny_float grad_at(const tiny_float *v, const int *idx, int i, int q, tiny_float s,
                          tiny_float c)
{
    return i < q ? unit_at(v, idx, i, s) : -c;
}

/* Guess (polish._guess_cones): active where the copy's multiplier exceeds its distance to
 * the surface, at the apex where the copy is ~0 (scale: the slacks'). Into the side's
 * states with ``write``; else only whether a cone is active (the first one ends the scan).
 * Returns whether a cone is active. */
static int cone_guess_side(const cone_side *cs, const tiny_float *Zc, const tiny_float *Yc,
                           tiny_float rho, const tiny_workspace *ws, int n, int m, int N,
                           tiny_float *scale, int write)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s, lam, t;
    int k, j, i, q, found = 0;
    if (write) zero_mask(cs->state, cones->stages * d);
    for (k = cs->first; k < cones->stages; ++k) {
        const long o = (long)k * d;
        for (j = 0; j < cones->num_cones; ++j) {
            if (!cone_at(cones, k, j, Zc + o, &c, &idx, &q, &s)) continue;
            lam = 0;
            for (i = 0; i <= q; ++i) lam += Yc[o + idx[i]] * Yc[o + idx[i]];
            lam = rho * TINY_SQRT(lam);
            t = Zc[o + idx[q]];
            if (!(lam > 0 && (c * t - s) / TINY_SQRT(1 + c * c) < lam)) continue;
            if (!write) return 1;
            found = 1;
            if (*scale < 0)    /* the slacks' scale, computed once it is needed */
                *scale = tiny_max(1, tiny_max(amax(ws->z, (long)N * n),
                                              amax(ws->w, (long)(N - 1) * m)));
            cs->state[o + idx[q]] = TINY_SQRT(s * s + t * t) <= TINY_CONE_APEX_TOL * *scale
                                        ? TINY_CONE_APEX : TINY_CONE_SURFACE;
        }
    }
    return found;
}

/* Whether a side holds a cone. */
static int cone_held(const cone_side *cs)
{
    long i;
    for (i = 0; i < (long)cs->cones->stages * cs->cones->dim; ++i)
        if (is_on(cs->state[i])) return 1;
    return 0;
}


/* term = eta grad f(v) on a surface cone's components (v, term at the stage). */
static void cone_set_term(tiny_float *term, const tiny_float *v, const int *idx, int q,
                          tiny_float s, tiny_float c, tiny_float eta)
{
    int i;
    for (i = 0; i <= q; ++i) term[idx[i]] = eta * grad_at(v, idx, i, q, s, c);
}

/* The start (ConeTerms.start): the linearisation point is the cones' copy Zc on the held
 * cones' components (0 at the apex; V where Zc_I = 0), V elsewhere; the multipliers are
 * ADMM's (rho Yc), projected on grad f at a surface cone. */
static void cone_start_side(const cone_side *cs, const tiny_float *Zc, const tiny_float *Yc,
                            tiny_float rho, const tiny_float *V)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s, eta;
    int k, j, i, q;
    copy_vec(cs->lin, V, cones->stages * d);
    zero_vec(cs->term, cones->stages * d);
    for (k = 0; k < cones->stages; ++k) {
        const long o = (long)k * d;
        tiny_float *lin = cs->lin + o;
        for (j = 0; j < cones->num_cones; ++j) {
            int st;
            if (!cone_at(cones, k, j, Zc + o, &c, &idx, &q, &s)) continue;
            st = (int)cs->state[o + idx[q]];
            if (st == TINY_CONE_APEX) {
                for (i = 0; i <= q; ++i) {
                    lin[idx[i]] = 0;
                    cs->term[o + idx[i]] = rho * Yc[o + idx[i]];
                }
            } else if (st == TINY_CONE_SURFACE) {
                for (i = 0; i <= q; ++i) lin[idx[i]] = s > 0 || i == q ? Zc[o + idx[i]] : V[o + idx[i]];
                cone_at(cones, k, j, lin, &c, &idx, &q, &s);
                eta = 0;
                for (i = 0; i <= q; ++i) eta += grad_at(lin, idx, i, q, s, c) * rho * Yc[o + idx[i]];
                cone_set_term(cs->term + o, lin, idx, q, s, c, eta / (1 + c * c));
            }
        }
    }
}

/* Stage k's weights of the held cones (ConeTerms.weight): the row's penalty
 * sigma / |grad f|^2 grad f grad f' and the curvature max(eta, 0) (I - n n') / ||v_I|| at a
 * surface cone, sigma I on an apex cone's components; into M (dim x dim). */
static void cone_stage_weight(const cone_side *cs, int k, tiny_float *M, tiny_float sigma)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const long o = (long)k * d;
    const tiny_float *lin = cs->lin + o;
    const int *idx;
    tiny_float c, s, eta, sr, w, ai, al;
    int j, i, l, q, st;
    for (j = 0; j < cones->num_cones; ++j) {
        if (!cone_at(cones, k, j, lin, &c, &idx, &q, &s)) continue;
        st = (int)cs->state[o + idx[q]];
        if (st == TINY_CONE_APEX) {
            for (i = 0; i <= q; ++i) M[(long)idx[i] * d + idx[i]] += sigma;
        } else if (st == TINY_CONE_SURFACE) {
            eta = -cs->term[o + idx[q]] / c;
            sr = sigma / (1 + c * c);      /* |grad f|^2 = |n|^2 + c^2 */
            w = eta > 0 ? eta / (s > 0 ? s : 1) : 0;
            for (i = 0; i <= q; ++i) {
                ai = grad_at(lin, idx, i, q, s, c);
                for (l = 0; l <= q; ++l) {
                    al = grad_at(lin, idx, l, q, s, c);
                    M[(long)idx[i] * d + idx[l]] += sr * ai * al
                        + (i < q && l < q ? w * ((i == l ? 1 : 0) - ai * al) : 0);
                }
            }
        }
    }
}

/* Multiplier step of the held cones at V (ConeTerms.step); returns the largest residual of
 * the held rows (grad f(lin)' v; v on an apex cone's components). */
static tiny_float cone_multiplier_step(const cone_side *cs, const tiny_float *V,
                                       tiny_float sigma)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s, r, step = 0;
    int k, j, i, q, st;
    for (k = 0; k < cones->stages; ++k) {
        const long o = (long)k * d;
        for (j = 0; j < cones->num_cones; ++j) {
            if (!cone_at(cones, k, j, cs->lin + o, &c, &idx, &q, &s)) continue;
            st = (int)cs->state[o + idx[q]];
            if (st == TINY_CONE_APEX) {
                for (i = 0; i <= q; ++i) {
                    r = V[o + idx[i]];
                    cs->term[o + idx[i]] += sigma * r;
                    step = tiny_max(step, TINY_FABS(r));
                }
            } else if (st == TINY_CONE_SURFACE) {
                r = 0;
                for (i = 0; i <= q; ++i) r += grad_at(cs->lin + o, idx, i, q, s, c) * V[o + idx[i]];
                cone_set_term(cs->term + o, cs->lin + o, idx, q, s, c,
                              -cs->term[o + idx[q]] / c + sigma / (1 + c * c) * r);
                step = tiny_max(step, TINY_FABS(r));
            }
        }
    }
    return step;
}

/* Re-linearise at V (ConeTerms.linearize): lin = V, the surface cones' terms eta grad f(V). */
static void cone_relinearize(const cone_side *cs, const tiny_float *V)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s;
    int k, j, q;
    copy_vec(cs->lin, V, cones->stages * d);
    for (k = 0; k < cones->stages; ++k) {
        const long o = (long)k * d;
        for (j = 0; j < cones->num_cones; ++j)
            if (cone_at(cones, k, j, cs->lin + o, &c, &idx, &q, &s)
                && (int)cs->state[o + idx[q]] == TINY_CONE_SURFACE)
                cone_set_term(cs->term + o, cs->lin + o, idx, q, s, c, -cs->term[o + idx[q]] / c);
    }
}

/* Complementarity of the held cones at V (ConeTerms.residual): |f(V)| on the surface ones,
 * |V| on the apex ones' components. */
static tiny_float cone_residual(const cone_side *cs, const tiny_float *V)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s, res = 0;
    int k, j, i, q, st;
    for (k = 0; k < cones->stages; ++k) {
        const long o = (long)k * d;
        for (j = 0; j < cones->num_cones; ++j) {
            if (!cone_at(cones, k, j, V + o, &c, &idx, &q, &s)) continue;
            st = (int)cs->state[o + idx[q]];
            if (st == TINY_CONE_APEX)
                for (i = 0; i <= q; ++i) res = tiny_max(res, TINY_FABS(V[o + idx[i]]));
            else if (st == TINY_CONE_SURFACE)
                res = tiny_max(res, TINY_FABS(s - c * V[o + idx[q]]));
        }
    }
    return res;
}

/* Largest violation of the held cones' multiplier conditions (ConeTerms.sign_violation):
 * eta >= 0 on the surface, c ||s_I|| <= -s_a at the apex. */
static tiny_float cone_sign_violation(const cone_side *cs)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s, sign = 0;
    int k, j, q, st;
    for (k = 0; k < cones->stages; ++k) {
        const long o = (long)k * d;
        for (j = 0; j < cones->num_cones; ++j) {
            if (!cone_at(cones, k, j, cs->term + o, &c, &idx, &q, &s)) continue;
            st = (int)cs->state[o + idx[q]];
            if (st == TINY_CONE_SURFACE)
                sign = tiny_max(sign, cs->term[o + idx[q]] / c);
            else if (st == TINY_CONE_APEX)
                sign = tiny_max(sign, c * s + cs->term[o + idx[q]]);
        }
    }
    return sign;
}

/* The largest |eta| of a side's surface cones. */
static tiny_float cone_eta_max(const cone_side *cs)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s, e = 0;
    int k, j, q;
    for (k = 0; k < cones->stages; ++k)
        for (j = 0; j < cones->num_cones; ++j)
            if (cone_at(cones, k, j, cs->term + (long)k * d, &c, &idx, &q, &s)
                && (int)cs->state[(long)k * d + idx[q]] == TINY_CONE_SURFACE)
                e = tiny_max(e, TINY_FABS(cs->term[(long)k * d + idx[q]] / c));
    return e;
}

/* One repair of a side's cone states (ConeTerms.repaired); returns 1 if any changed. */
static int cone_repair_side(const cone_side *cs, const tiny_float *V, tiny_float gtol,
                            tiny_float ptol)
{
    const tiny_cones *cones = cs->cones;
    const int d = cones->dim;
    const int *idx;
    tiny_float c, s, sl;
    int k, j, q, st, now, changed = 0;
    for (k = cs->first; k < cones->stages; ++k) {
        const long o = (long)k * d;
        for (j = 0; j < cones->num_cones; ++j) {
            if (!cone_at(cones, k, j, V + o, &c, &idx, &q, &s)) continue;
            st = now = (int)cs->state[o + idx[q]];
            if (st == TINY_CONE_SURFACE && -cs->term[o + idx[q]] / c < -gtol) now = 0;
            if (st == TINY_CONE_APEX) {
                cone_at(cones, k, j, cs->term + o, &c, &idx, &q, &sl);
                if (c * sl + cs->term[o + idx[q]] > gtol) now = 0;
            }
            if (st == 0 && s - c * V[o + idx[q]] > ptol) now = TINY_CONE_SURFACE;
            changed |= now != st;
            cs->state[o + idx[q]] = (tiny_mask)now;
        }
    }
    return changed;
}

/* The polished inputs into the box exactly and the cones to rounding: alternating
 * projections (polish._into_box_and_cones). */
static void into_box_and_cones(const tiny_data *data, tiny_float *u)
{
    const int m = data->model.m, N = data->model.N;
    const tiny_sets *us = &data->u_sets;
    int k, i, round;
    for (k = 0; k < N - 1; ++k) {
        tiny_float *uk = u + (long)k * m;
        for (round = 0; round < TINY_OUTPUT_PROJECTIONS; ++round) {
            tiny_float scale = 1;
            for (i = 0; i < m; ++i) scale = tiny_max(scale, TINY_FABS(uk[i]));
            if (tiny_cone_violation(&data->u_cones, k, uk) <= TINY_OUTPUT_SET_TOL * scale)
                break;
            tiny_project_cones(&data->u_cones, k, uk);
            for (i = 0; i < m; ++i)
                uk[i] = clip1(uk[i], us->lower[(long)k * m + i], us->upper[(long)k * m + i]);
        }
    }
}

/* Guess one block's active masks (polish._guess_block). */
/* Whether row l of stage k is the first of a twin pair (held always, sign-free) or its
 * twin (never held); twin (stages, p), polish.equality_rows. */
static int row_is_equal(const tiny_float *twin, int p, int k, int l)
{
    return twin[(long)k * p + l] > l;
}

static int row_is_twin(const tiny_float *twin, int p, int k, int l)
{
    const tiny_float t = twin[(long)k * p + l];
    return t >= 0 && t < l;
}

/* The twins of one block's rows (polish.twin_rows). */
static void twins_block(const tiny_sets *s, tiny_float *twin)
{
    const int d = s->dim, p = s->num_halfspaces;
    int k, i, j, c;
    for (k = 0; k < s->stages; ++k) {
        const tiny_float *G = s->G + (long)k * p * d, *h = s->h + (long)k * p;
        tiny_float *tw = twin + (long)k * p;
        for (i = 0; i < p; ++i) tw[i] = -1;
        for (i = 0; i < p; ++i) {
            if (tw[i] >= 0 || !isfinite(h[i])) continue;
            for (j = i + 1; j < p; ++j) {
                if (tw[j] >= 0 || h[j] != -h[i]) continue;
                for (c = 0; c < d && G[(long)j * d + c] == -G[(long)i * d + c]; ++c) {}
                if (c == d) {
                    tw[i] = (tiny_float)j;
                    tw[j] = (tiny_float)i;
                    break;
                }
            }
        }
    }
}

/* Whether a side's sets constrain nothing: every bound infinite, every halfspace row
 * unused, no cone. Its masks then stay empty, and the polish leaves out its per-component
 * work on the side (which would find nothing to hold, no multiplier and no violation). */
static int side_is_free(const tiny_sets *s, const tiny_cones *c)
{
    const long len = (long)s->stages * s->dim, rows = (long)s->stages * s->num_halfspaces;
    long i;
    (void)c;                  /* (TINY_NO_CONES) */
    if (TINY_HAS_CONES(*c)) return 0;
    for (i = 0; i < len; ++i)
        if (s->lower[i] != -TINY_INF || s->upper[i] != TINY_INF) return 0;
    for (i = 0; i < rows; ++i)
        if (s->h[i] != TINY_INF) return 0;
    return 1;
}

/* min(1, the largest finite |bound| of s), 1 without one (polish.side_floor) */
static tiny_float side_floor(const tiny_sets *s)
{
    const long len = (long)s->stages * s->dim;
    tiny_float big = 0;
    long i;
    for (i = 0; i < len; ++i) {
        if (isfinite(s->lower[i])) big = tiny_max(big, TINY_FABS(s->lower[i]));
        if (isfinite(s->upper[i])) big = tiny_max(big, TINY_FABS(s->upper[i]));
    }
    return big > 0 && big < 1 ? big : 1;
}

void tiny_polish_twins(const tiny_data *data, tiny_polish_workspace *pw)
{
    twins_block(&data->x_sets, pw->twin_x);
    twins_block(&data->u_sets, pw->twin_u);
    pw->side_free[0] = side_is_free(&data->x_sets, &data->x_cones);
    pw->side_free[1] = side_is_free(&data->u_sets, &data->u_cones);
    pw->side_floor[0] = side_floor(&data->x_sets);
    pw->side_floor[1] = side_floor(&data->u_sets);
}

static void polish_guess_block(const tiny_sets *s, const tiny_float *slack, const tiny_float *dual,
                               const tiny_float *nu, tiny_float rho, int first,
                               const tiny_float *twin, tiny_mask *upper, tiny_mask *lower,
                               tiny_mask *rows)
{
    const int d = s->dim, p = s->num_halfspaces;
    int k, i, l;
    for (k = 0; k < s->stages; ++k) {
        const tiny_float *lo = s->lower + (long)k * d, *hi = s->upper + (long)k * d;
        const tiny_float *v = slack + (long)k * d, *y = dual + (long)k * d;
        const tiny_float *nk = nu + (long)k * p, *G = s->G + (long)k * p * d;
        const tiny_float *h = s->h + (long)k * p;
        for (i = 0; i < d; ++i) {
            tiny_float lam = rho * y[i];
            int fixed = lo[i] == hi[i];
            for (l = 0; l < p; ++l) lam -= G[(long)l * d + i] * rho * nk[l];
            upper[(long)k * d + i] = (k >= first && (fixed || hi[i] - v[i] < lam)) ? 1 : 0;
            lower[(long)k * d + i] = (k >= first && (fixed || v[i] - lo[i] < -lam)) ? 1 : 0;
        }
        for (l = 0; l < p; ++l) {
            int on = 0;
            if (k >= first && isfinite(h[l]))
                on = h[l] - dot(G + (long)l * d, v, d) < rho * nk[l];
            if (k >= first && row_is_equal(twin, p, k, l)) on = 1;
            if (row_is_twin(twin, p, k, l)) on = 0;
            rows[(long)k * p + l] = on ? 1 : 0;
        }
    }
}

void tiny_polish_bind_masks(tiny_polish_workspace *pw, int n, int m, int N, int px, int pu)
{
    const long lx = (long)N * n, lu = (long)(N - 1) * m;
    pw->active_len = TINY_POLISH_ACTIVE(n, m, N, px, pu);
    pw->x_upper = pw->active;
    pw->x_lower = pw->x_upper + lx;
    pw->x_rows = pw->x_lower + lx;
    pw->u_upper = pw->x_rows + (long)N * px;
    pw->u_lower = pw->u_upper + lu;
    pw->u_rows = pw->u_lower + lu;
    pw->x_cones = pw->u_rows + (long)(N - 1) * pu;
    pw->u_cones = pw->x_cones + lx;
    pw->side_free[0] = pw->side_free[1] = 0;   /* (tiny_polish_twins tells) */
    pw->side_floor[0] = pw->side_floor[1] = 1;
    pw->factor_valid = 0;
    pw->factor_curved = 0;
}

/* The cones' part of the guess (polish._guess_cones): into the masks x_cones, u_cones with
 * ``write``, else only whether a cone is guessed active (cheaper: the first ends the scan);
 * returns whether one is. */
static int polish_guess_cones(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                              tiny_polish_workspace *pw, int write)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    tiny_float scale = -1;
    int found = 0;
    cone_side cs = cone_side_of(data, pw, 0);
    if (TINY_HAS_CONES(data->x_cones))
        found = cone_guess_side(&cs, ws->zc, ws->yc, rho, ws, n, m, N, &scale, write);
    else if (write)
        zero_mask(pw->x_cones, N * n);
    if (found && !write) return 1;
    cs = cone_side_of(data, pw, 1);
    if (TINY_HAS_CONES(data->u_cones))
        found |= cone_guess_side(&cs, ws->wc, ws->gc, rho * data->input_rho_ratio, ws, n, m, N,
                                 &scale, write);
    else if (write)
        zero_mask(pw->u_cones, (N - 1) * m);
    return found;
}

/* The boxes' and halfspaces' part of the guess (the cones' masks untouched). */
static void polish_guess_sets(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                              tiny_polish_workspace *pw)
{
    const mask_layout l = mask_layout_of(data);
    if (pw->side_free[0])
        zero_mask(pw->x_upper, l.offset[3]);        /* x_upper, x_lower, x_rows */
    else
        polish_guess_block(&data->x_sets, ws->z, ws->y, ws->nu_x, rho, 1, pw->twin_x,
                           pw->x_upper, pw->x_lower, pw->x_rows);
    if (pw->side_free[1])         /* u_upper, u_lower, u_rows (the cones' masks follow) */
        zero_mask(pw->u_upper, l.offset[5] + (long)l.stages[5] * l.width[5] - l.offset[3]);
    else
        polish_guess_block(&data->u_sets, ws->w, ws->g, ws->nu_u, rho * data->input_rho_ratio,
                           0, pw->twin_u, pw->u_upper, pw->u_lower, pw->u_rows);
}

void tiny_polish_guess(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                       tiny_polish_workspace *pw)
{
    polish_guess_sets(data, ws, rho, pw);
    polish_guess_cones(data, ws, rho, pw, 1);
}

/* The penalty of the active input box components: TINY_POLISH_BOX_GAIN times sigma
 * (polish.POLISH_BOX_GAIN). Their multipliers are recovered from stationarity by the
 * verification, so the larger penalty's rounding in them does no harm, and the refinement's
 * first pass holds them to ~1 / gain of the ADMM multipliers' error. Single precision keeps
 * sigma there (gain 1: its rounding, ~6e-8 relative, times a larger penalty was not measured
 * on the Cortex-M4). */
#ifndef TINY_POLISH_BOX_GAIN
#ifdef TINY_USE_FLOAT
#define TINY_POLISH_BOX_GAIN TINY_LIT(1.0)
#else
#define TINY_POLISH_BOX_GAIN TINY_LIT(1e9)
#endif
#endif
/* polish.POLISH_ONE_STEP: a refinement step whose box residual is below this times the
 * tolerance (relative) ends the refinement where only input box components are held
 * without a proximal term (the next step would move the point by the residual times the
 * sensitivity of the free part to the held inputs, up to 1e4 measured) */
#define TINY_POLISH_ONE_STEP TINY_LIT(1e-5)

/* M = W + delta I + box_sigma on the active box components + sigma G_a' G_a (normalised
 * rows) of stage k. */
static void polish_stage_weight(tiny_float *M, const tiny_float *W, const tiny_sets *s, int k,
                                const tiny_mask *upper, const tiny_mask *lower,
                                const tiny_mask *rows, tiny_float sigma, tiny_float box_sigma,
                                tiny_float delta)
{
    const int d = s->dim, p = s->num_halfspaces;
    int i, j, l;
    for (i = 0; i < d * d; ++i) M[i] = W[i];
    for (i = 0; i < d; ++i) {
        M[(long)i * d + i] += delta;
        if (is_on(upper[(long)k * d + i]) || is_on(lower[(long)k * d + i]))
            M[(long)i * d + i] += box_sigma;
    }
    for (l = 0; l < p; ++l) {
        const tiny_float *g = s->G + ((long)k * p + l) * d;
        tiny_float sr;
        if (!is_on(rows[(long)k * p + l])) continue;
        sr = sigma / dot(g, g, d);   /* the normalised row's penalty */
        for (i = 0; i < d; ++i)
            for (j = 0; j < d; ++j) M[(long)i * d + j] += sr * g[i] * g[j];
    }
}

/* C (r, c) += sign op(A) B with B (k, c) row-major, op(A) = A (r, k) or, trans, the
 * transpose of A stored (k, r). The innermost loop runs along rows of B and C
 * (contiguous: vectorizes). */
static void mat_mul_acc(tiny_float *restrict C, const tiny_float *restrict A, int trans,
                        const tiny_float *restrict Bm, int r, int k, int c, tiny_float sign)
{
    int i, l, j;
    for (i = 0; i < r; ++i) {
        tiny_float *ci = C + (long)i * c;
        for (l = 0; l < k; ++l) {
            const tiny_float a = sign * (trans ? A[(long)l * r + i] : A[(long)i * k + l]);
            const tiny_float *bl = Bm + (long)l * c;
            if (a == 0) continue;   /* sparse A (a quadrotor's: 26 of 144) costs its nonzeros */
            for (j = 0; j < c; ++j) ci[j] += a * bl[j];
        }
    }
}

static void symmetrize(tiny_float *M, int d)
{
    int i, j;
    for (i = 0; i < d; ++i)
        for (j = 0; j < i; ++j) {
            const tiny_float s = (M[(long)i * d + j] + M[(long)j * d + i]) / 2;
            M[(long)i * d + j] = M[(long)j * d + i] = s;
        }
}

/* Whether stage ka of the (stages, width) mask a differs from stage kb of b. */
static int stage_differs(const tiny_mask *a, int ka, const tiny_mask *b, int kb, int width)
{
    return masks_differ(a + (long)ka * width, b + (long)kb * width, width);
}

/* The stage of the factored masks (active_prev) that stage k's are compared with: k + 1
 * below `moved` (the stages a move of the factorisation one stage earlier replaces,
 * polish_shift; 0: none), k from there on. */
static int factored_stage(int k, int moved)
{
    return k < moved ? k + 1 : k;
}

/* The latest stage whose weights differ between the masks and the factored ones
 * (active_prev, its stages below `moved` one stage later, factored_stage): the recursion
 * is redone from there down (N - 1: all of it; -1: nothing). State stage j changes P_j
 * (computed at step j), input stage j changes step j. */
static int polish_first_changed(const tiny_data *data, const tiny_polish_workspace *pw,
                                int moved)
{
    if (!pw->factor_valid || pw->factor_curved) return data->model.N - 1;
    return latest_differing_stage(data, pw->active, pw->active_prev, moved);
}

/* The latest stage k at which the masks `a` differ from stage factored_stage(k, moved) of
 * `b` (-1: none). */
static int latest_differing_stage(const tiny_data *data, const tiny_mask *a, const tiny_mask *b,
                                  int moved)
{
    const mask_layout l = mask_layout_of(data);
    const int last = MASK_BLOCKS - 1;
    int k, c;
    /* equal masks, stage for stage (the usual case): one comparison of them all */
    if (moved == 0
        && !masks_differ(a, b, l.offset[last] + (long)l.stages[last] * l.width[last]))
        return -1;
    for (k = data->model.N - 1; k >= 0; --k)
        for (c = 0; c < MASK_BLOCKS; ++c)
            if (k < l.stages[c] && stage_differs(a + l.offset[c], k, b + l.offset[c],
                                                 factored_stage(k, moved), l.width[c]))
                return k;
    return -1;
}

/* Whether the held rows of stages 1..last of a side's masks have the same G one stage
 * earlier (their weights move with them). */
static int held_rows_move(const tiny_sets *s, const tiny_mask *rows, int last)
{
    const int d = s->dim, p = s->num_halfspaces;
    int k, l, i;
    for (k = 1; k <= last; ++k)
        for (l = 0; l < p; ++l) {
            const tiny_float *g = s->G + ((long)k * p + l) * d;
            if (!is_on(rows[(long)k * p + l])) continue;
            for (i = 0; i < d; ++i)
                if (g[i] != g[i - (long)p * d]) return 0;
        }
    return 1;
}

/* Whether two arrays hold the same numbers, bit for bit. */
static int same_numbers(const tiny_float *a, const tiny_float *b, long len)
{
    long i;
    for (i = 0; i < len; ++i)
        if (a[i] != b[i]) return 0;
    return 1;
}

/* How far the kept factorisation may move one stage earlier (polish_shift): the latest
 * stage j (1..N-2) with P_j = P_{j+1} bit for bit, or 0. From there down the recursion
 * repeats itself (a time-invariant model, S = 1: stage j-1 computed from P_j is stage j's
 * computation), so stages 0..j-1 taking stages 1..j's numbers and masks is the
 * factorisation of those masks, the same numbers as refactoring them: a closed loop's
 * active set moves one stage earlier per step with the warm start (the held input limits
 * of a saturation), and with Qf the LQR cost-to-go the free tail reaches its fixed point
 * within a few stages. Not with cones, nor without the kept P (pw->P), nor when a held row
 * that moves has another G one stage earlier. */
static int polish_shift_stage(const tiny_data *data, const tiny_polish_workspace *pw)
{
    const int n = data->model.n, N = data->model.N;
    const long np = TINY_PACKED(n);
    const mask_layout l = mask_layout_of(data);
    const tiny_mask *qxr = pw->active_prev + l.offset[2], *qur = pw->active_prev + l.offset[5];
    int j;
    if (!polish_can_move(data, pw) || N < 3 || !pw->factor_valid || pw->factor_curved)
        return 0;
    for (j = N - 2; j >= 1; --j)
        if (same_numbers(pw->P + (long)j * np, pw->P + (long)(j + 1) * np, np)) break;
    if (j < 1 || !held_rows_move(&data->x_sets, qxr, j) || !held_rows_move(&data->u_sets, qur, j))
        return 0;
    return j;
}

/* Move stages 1..j of the kept factorisation and its masks to stages 0..j-1
 * (polish_shift_stage). */
static void polish_shift(const tiny_data *data, tiny_polish_workspace *pw, int j)
{
    const int n = data->model.n, m = data->model.m;
    const mask_layout l = mask_layout_of(data);
    int b;
    /* forward copies (P_0 is not kept: P_k, k = 1..j-1) */
    copy_vec(pw->K, pw->K + (long)m * n, j * m * n);
    copy_vec(pw->C1, pw->C1 + (long)m * m, j * m * m);
    copy_vec(pw->Pf, pw->Pf + n, j * n);
    copy_vec(pw->P + TINY_PACKED(n), pw->P + 2L * TINY_PACKED(n), (j - 1) * TINY_PACKED(n));
    for (b = 0; b < MASK_BLOCKS; ++b) {      /* overlapping: moved, not copied */
        const long len = (long)j * l.width[b];
        tiny_mask *q = pw->active_prev + l.offset[b];
        if (len > 0) memmove(q, q + l.width[b], (size_t)len);
    }
}

/* out = the upper triangle of the symmetric M (n x n), row by row (TINY_PACKED(n)) */
static void pack_upper(tiny_float *restrict out, const tiny_float *restrict M, int n)
{
    int i;
    for (i = 0; i < n; ++i) {
        copy_vec(out, M + (long)i * n + i, n - i);
        out += n - i;
    }
}

/* M (n x n) = the symmetric matrix whose upper triangle is packed in `in` (pack_upper) */
static void unpack_upper(tiny_float *restrict M, const tiny_float *restrict in, int n)
{
    int i, j;
    for (i = 0; i < n; ++i)
        for (j = i; j < n; ++j) M[(long)i * n + j] = M[(long)j * n + i] = *in++;
}

static void transpose(tiny_float *restrict out, const tiny_float *restrict M, int r, int c)
{
    int i, j;
    for (i = 0; i < r; ++i)
        for (j = 0; j < c; ++j) out[(long)j * r + i] = M[(long)i * c + j];
}

/* The upper triangle (j >= i) of C (d x d) += sign * A' Bm, A (k x d), Bm (k x d). */
static void upper_at_b_acc(tiny_float *restrict C, const tiny_float *restrict A,
                           const tiny_float *restrict Bm, int d, int k, tiny_float sign)
{
    int i, l, j;
    for (i = 0; i < d; ++i) {
        tiny_float *ci = C + (long)i * d;
        for (l = 0; l < k; ++l) {
            const tiny_float a = sign * A[(long)l * d + i];
            const tiny_float *bl = Bm + (long)l * d;
            if (a == 0) continue;
            for (j = i; j < d; ++j) ci[j] += a * bl[j];
        }
    }
}

/* Numbers of the work array of riccati_stage. */
#define RICCATI_STAGE_WORK(n, m) (2 * (n) * (n) + 4 * (m) * (n) + (m))

/* One stage k of the backward Riccati recursion from P = P_{k+1}: with H the input weight
 * of stage k on entry (overwritten by the factor of H + B_k'P B_k), K_k = C1_k B_k'P A_k,
 * C1_k = (H + B_k'P B_k)^-1, Pf_k = P f_k and, when Pk is not NULL (holding the state
 * weight of stage k on entry), P_k = Pk + A_k'P A_k - (B_k'P A_k)' K_k.  work:
 * RICCATI_STAGE_WORK(n, m).  Returns 0 when H + B_k'P B_k is not positive definite. */
TINY_HOT static int riccati_stage(const tiny_model *md, int k, const tiny_float *P, tiny_float *H,
                         tiny_float *K, tiny_float *C1, tiny_float *Pf, tiny_float *Pk,
                         tiny_float *work)
{
    const int n = md->n, m = md->m;
    const long nn = (long)n * n;
    const tiny_float *A = TINY_MODEL_STAGE(md, A, k, nn);
    const tiny_float *B = TINY_MODEL_STAGE(md, B, k, n * m);
    const tiny_float *f = TINY_MODEL_STAGE(md, f, k, n);
    tiny_float *U = work, *Ut = U + nn, *BtP = Ut + nn;
    tiny_float *PB = BtP + (long)m * n, *W = PB + (long)m * n, *BtPA = W + (long)m * n;
    tiny_float *col = BtPA + (long)m * n;
    int i, j;
    zero_vec(BtP, m * n);
    mat_mul_acc(BtP, B, 1, P, m, n, n, 1);          /* B' P */
    mat_mul_acc(H, BtP, 0, B, m, n, m, 1);          /* H = R_k + B'P B */
    transpose(PB, BtP, m, n);                       /* P B */
    zero_vec(W, n * m);
    mat_mul_acc(W, A, 1, PB, n, n, m, 1);           /* A' P B */
    transpose(BtPA, W, n, m);                       /* B' P A */
    symmetrize(H, m);
    if (!cholesky(H, m)) return 0;
    for (j = 0; j < m; ++j) {
        for (i = 0; i < m; ++i) col[i] = i == j ? 1 : 0;
        cholesky_solve(H, col, m);
        for (i = 0; i < m; ++i) C1[(long)i * m + j] = col[i];
    }
    symmetrize(C1, m);
    zero_vec(K, m * n);
    mat_mul_acc(K, C1, 0, BtPA, m, m, n, 1);        /* K = C1 B'PA */
    mat_vec(Pf, P, f, n, n);
    if (Pk) {
        /* P_k is symmetric: its upper triangle only, then mirrored */
        zero_vec(U, n * n);
        mat_mul_acc(U, A, 1, P, n, n, n, 1);        /* A' P */
        transpose(Ut, U, n, n);                     /* P A */
        upper_at_b_acc(Pk, A, Ut, n, n, 1);         /* + A' P A */
        upper_at_b_acc(Pk, BtPA, K, n, m, -1);      /* - (B'PA)' K */
        for (i = 0; i < n; ++i)
            for (j = 0; j < i; ++j) Pk[(long)i * n + j] = Pk[(long)j * n + i];
    }
    return 1;
}

static int riccati_converged(const tiny_float *Pk, const tiny_float *P, long nn, tiny_float tol);

/* polish.POLISH_SNAP_TOL: a cost-to-go P_k within this (relative, as cache.RICCATI_TOL) of
 * P_{k+1} is replaced by P_{k+1} (with the kept P only: then a move of the factorisation is
 * exact, polish_shift_stage); single precision: its rounding. */
#ifdef TINY_USE_FLOAT
#define TINY_POLISH_SNAP_TOL TINY_LIT(1e-6)
#else
#define TINY_POLISH_SNAP_TOL TINY_LIT(1e-12)
#endif

/* The Riccati recursion of the polish (cache.riccati_recursion with every stage cached)
 * from step k_start down (k_start = N - 1: from P_N = W_N; else from the stored
 * P_{k_start+1}): per step H = R_k + B'PB, C1 = H^-1, K = C1 B'PA, Pf = P f,
 * P <- Q_k + A'PA - (B'PA)' K (symmetrised), P_k stored packed (P_{k+1} itself when within
 * TINY_POLISH_SNAP_TOL of it; the terminal P_N from its upper triangle). Every product
 * with A takes A as the coefficient matrix (riccati_stage: A'P, A'(PB), A'(PA)), so a
 * sparse A costs its nonzeros. Returns 0 when an H is not positive definite. */
static int polish_factor(const tiny_data *data, tiny_polish_workspace *pw, tiny_float sigma,
                         tiny_float delta, int k_start, int curved)
{
    const cone_side cx = cone_side_of(data, pw, 0), cu = cone_side_of(data, pw, 1);
    const tiny_model *md = &data->model;
    const int n = md->n, m = md->m, N = md->N;
    const long nn = (long)n * n, np = TINY_PACKED(n);
    tiny_float *H = pw->scratch + RICCATI_STAGE_WORK(n, m);
    /* P_{k+1} and P_k alternate between two scratch matrices (SLOT(k)); the kept P holds
     * each packed. Without it (generated code short of RAM) every factorisation starts
     * from P_N. */
    tiny_float *ping = H + (long)m * m;
#define SLOT(k) (ping + ((N - 1 - (k)) % 2) * nn)
    int k;
    if (pw->P == NULL) k_start = N - 1;
    if (k_start >= N - 1) {
        k_start = N - 2;
        polish_stage_weight(SLOT(N - 1), md->Qf, &data->x_sets, N - 1, pw->x_upper,
                            pw->x_lower, pw->x_rows, sigma, sigma, delta);
        if (curved && TINY_HAS_CONES(data->x_cones))
            cone_stage_weight(&cx, N - 1, SLOT(N - 1), sigma);
        if (pw->P) {
            /* kept as its upper triangle, and used so: the same numbers as a later
             * factorisation that starts from the kept one */
            pack_upper(pw->P + (long)(N - 1) * np, SLOT(N - 1), n);
            unpack_upper(SLOT(N - 1), pw->P + (long)(N - 1) * np, n);
        }
    } else {
        unpack_upper(SLOT(k_start + 1), pw->P + (long)(k_start + 1) * np, n);
    }
    for (k = k_start; k >= 0; --k) {
        const tiny_float *P = SLOT(k + 1);
        /* P_0 is not needed: x_1 = x0 is fixed */
        tiny_float *Pk = k == 0 ? NULL : SLOT(k);
        polish_stage_weight(H, TINY_MODEL_STAGE(md, R, k, m * m), &data->u_sets, k, pw->u_upper,
                            pw->u_lower, pw->u_rows, sigma, sigma * TINY_POLISH_BOX_GAIN, delta);
        if (curved && TINY_HAS_CONES(data->u_cones)) cone_stage_weight(&cu, k, H, sigma);
        if (Pk) {
            polish_stage_weight(Pk, TINY_MODEL_STAGE(md, Q, k, nn), &data->x_sets, k,
                                pw->x_upper, pw->x_lower, pw->x_rows, sigma, sigma, delta);
            if (curved && TINY_HAS_CONES(data->x_cones)) cone_stage_weight(&cx, k, Pk, sigma);
        }
        if (!riccati_stage(md, k, P, H, pw->K + (long)k * m * n, pw->C1 + (long)k * m * m,
                           pw->Pf + (long)k * n, Pk, pw->scratch))
            return 0;
        /* a stage that repeats the one after it to TINY_POLISH_SNAP_TOL (a converged free
         * tail) is that one bit for bit: the stages before it then repeat exactly, which
         * polish_shift_stage relies on */
        if (Pk && pw->P) {
            if (riccati_converged(Pk, P, nn, TINY_POLISH_SNAP_TOL)) copy_vec(Pk, P, (int)nn);
            pack_upper(pw->P + (long)k * np, Pk, n);
        }
    }
#undef SLOT
    return 1;
}

/* W + rho I into M (n x n). */
static void weight_plus_rho(tiny_float *M, const tiny_float *W, int d, tiny_float rho)
{
    int i;
    copy_vec(M, W, d * d);
    for (i = 0; i < d; ++i) M[(long)i * d + i] += rho;
}

/* max |Pk - P| <= tol max(1, max |Pk|) (cache.riccati_recursion's convergence test). */
static int riccati_converged(const tiny_float *Pk, const tiny_float *P, long nn, tiny_float tol)
{
    tiny_float diff = 0, size = 1;
    long i;
    for (i = 0; i < nn; ++i) {
        diff = tiny_max(diff, TINY_FABS(Pk[i] - P[i]));
        size = tiny_max(size, TINY_FABS(Pk[i]));
    }
    return diff <= tol * size;
}

int tiny_riccati_cache(const tiny_model *md, tiny_float rho_x, tiny_float rho_u, tiny_float tol,
                       tiny_float *K, tiny_float *C1, tiny_float *Pf, tiny_float *P_last,
                       tiny_float *scratch)
{
    const int n = md->n, m = md->m, N = md->N;
    const long nn = (long)n * n;
    tiny_float *H = scratch + RICCATI_STAGE_WORK(n, m), *ping = H + (long)m * m;
    int k;
    weight_plus_rho(ping, md->Qf, n, rho_x);             /* P_N */
    for (k = N - 2; k >= 0; --k) {
        const tiny_float *P = ping + ((N - 1 - (k + 1)) % 2) * nn;
        /* P_0 only for P_last of a converging sweep (x_1 = x0 is fixed) */
        tiny_float *Pk = k == 0 && (!P_last || tol <= 0) ? NULL : ping + ((N - 1 - k) % 2) * nn;
        weight_plus_rho(H, TINY_MODEL_STAGE(md, R, k, m * m), m, rho_u);
        if (Pk) weight_plus_rho(Pk, TINY_MODEL_STAGE(md, Q, k, nn), n, rho_x);
        if (!riccati_stage(md, k, P, H, K + (long)k * m * n, C1 + (long)k * m * m,
                           Pf + (long)k * n, Pk, scratch))
            return 0;
        if (P_last && Pk) copy_vec(P_last, Pk, (int)nn);
        if (k > 0 && tol > 0 && riccati_converged(Pk, P, nn, tol))
            return k + 1;     /* stages before k would repeat stage k's entries */
    }
    return 1;
}

/* Value of the active bound of component j (upper where held at the upper bound). */
static tiny_float bound_value(const tiny_sets *s, long j, const tiny_mask *upper)
{
    return is_on(upper[j]) ? s->upper[j] : s->lower[j];
}

/* The linear cost of one regularised step of a block (polish.Polisher.solve_on):
 * out = q + lam - box_sigma e - delta v_prev + G'(eta - sigma h) on the active rows. */
static void polish_linear_cost(const tiny_sets *s, const tiny_float *q, const tiny_float *lam,
                               const tiny_float *eta, const tiny_float *vprev,
                               const tiny_mask *upper, const tiny_mask *lower,
                               const tiny_mask *rows, tiny_float sigma, tiny_float box_sigma,
                               tiny_float delta, tiny_float *out)
{
    const int d = s->dim, p = s->num_halfspaces;
    int k, i, l;
    for (k = 0; k < s->stages; ++k)
        for (i = 0; i < d; ++i) {
            const long j = (long)k * d + i;
            tiny_float v = q[j] + lam[j] - delta * vprev[j];
            if (is_on(upper[j]) || is_on(lower[j])) v -= box_sigma * bound_value(s, j, upper);
            for (l = 0; l < p; ++l)
                if (is_on(rows[(long)k * p + l])) {
                    const tiny_float *g = s->G + ((long)k * p + l) * d;
                    v += g[i] * (eta[(long)k * p + l] - sigma / dot(g, g, d) * s->h[(long)k * p + l]);
                }
            out[j] = v;
        }
}

/* Multiplier step of a block, lam += box_sigma (v - e) on the box components and
 * eta += sigma (G v - h) / |g|^2 on the rows; returns max |C v - e|. */
static tiny_float polish_multiplier_step(const tiny_sets *s, const tiny_float *v,
                                         const tiny_mask *upper, const tiny_mask *lower,
                                         const tiny_mask *rows, tiny_float sigma,
                                         tiny_float box_sigma, tiny_float *lam, tiny_float *eta)
{
    const int d = s->dim, p = s->num_halfspaces;
    tiny_float step = 0;
    int k, i, l;
    for (k = 0; k < s->stages; ++k) {
        for (i = 0; i < d; ++i) {
            const long j = (long)k * d + i;
            if (is_on(upper[j]) || is_on(lower[j])) {
                const tiny_float r = v[j] - bound_value(s, j, upper);
                lam[j] += box_sigma * r;
                step = tiny_max(step, TINY_FABS(r));
            }
        }
        for (l = 0; l < p; ++l) {
            const long j = (long)k * p + l;
            if (is_on(rows[j])) {
                const tiny_float *g = s->G + j * d;
                const tiny_float r = dot(g, v + (long)k * d, d) - s->h[j];
                eta[j] += sigma / dot(g, g, d) * r;
                step = tiny_max(step, TINY_FABS(r));
            }
        }
    }
    return step;
}

/* Starting multipliers of a block from the ADMM duals (zero off the active set). */
static void polish_start_multipliers(const tiny_sets *s, const tiny_float *dual,
                                     const tiny_float *nu, tiny_float rho,
                                     const tiny_mask *upper, const tiny_mask *lower,
                                     const tiny_mask *rows, const tiny_float *twin,
                                     tiny_float *lam, tiny_float *eta)
{
    const int d = s->dim, p = s->num_halfspaces;
    int k, i, l;
    for (k = 0; k < s->stages; ++k) {
        for (i = 0; i < d; ++i) {
            const long j = (long)k * d + i;
            tiny_float v = 0;
            if (is_on(upper[j]) || is_on(lower[j])) {
                v = rho * dual[j];
                for (l = 0; l < p; ++l)
                    v -= rho * s->G[((long)k * p + l) * d + i] * nu[(long)k * p + l];
            }
            lam[j] = v;
        }
        for (l = 0; l < p; ++l) {
            const long j = (long)k * p + l;
            /* a twin pair's multipliers folded onto its first row (polish._pair_multipliers) */
            const tiny_float v = row_is_equal(twin, p, k, l)
                                     ? nu[j] - nu[(long)k * p + (long)twin[j]] : nu[j];
            eta[j] = is_on(rows[j]) ? rho * v : 0;
        }
    }
}

/* max(floor, |v|): a box entry's own size, the scale of its violation and held residual in
 * the verification and the repairs (polish.entry_scale) */
static tiny_float entry_scale(tiny_float floor, tiny_float v)
{
    return tiny_max(floor, TINY_FABS(v));
}

/* Largest violation of a block's box and used halfspace rows over stages first..; *rel the
 * largest relative one, a box entry's against max(floor, |v|), a row's against side
 * (polish._violation: one scale per side let a state in units of 1e-5 beside states of
 * 1e4 miss its bound by 30%, polished). */
static tiny_float block_violation(const tiny_sets *s, const tiny_float *V, int first,
                                  tiny_float floor, tiny_float side, tiny_float *rel)
{
    const int d = s->dim, p = s->num_halfspaces;
    tiny_float viol = 0, r = 0;
    int k, i, l;
    for (k = first; k < s->stages; ++k) {
        for (i = 0; i < d; ++i) {
            const long j = (long)k * d + i;
            const tiny_float e = tiny_max(s->lower[j] - V[j], V[j] - s->upper[j]);
            if (e > 0) {
                viol = tiny_max(viol, e);
                r = tiny_max(r, e / entry_scale(floor, V[j]));
            }
        }
        for (l = 0; l < p; ++l) {
            const long j = (long)k * p + l;
            if (isfinite(s->h[j])) {
                const tiny_float e = dot(s->G + j * d, V + (long)k * d, d) - s->h[j];
                viol = tiny_max(viol, e);
                r = tiny_max(r, e / side);
            }
        }
    }
    *rel = r;
    return viol;
}

/* Largest distance of a block's active constraints from equality (polish.active_residual):
 * |v - upper| (|v - lower|) on the components held at a bound, |g'v - h| on the active rows:
 * a point inside a constraint that carries a multiplier breaks complementarity. *rel: the
 * largest relative one, as block_violation's. */
static tiny_float active_residual(const tiny_sets *s, const tiny_float *V,
                                  const tiny_mask *upper, const tiny_mask *lower,
                                  const tiny_mask *rows, tiny_float floor, tiny_float side,
                                  tiny_float *rel)
{
    const int d = s->dim, p = s->num_halfspaces;
    tiny_float res = 0, r = 0;
    int k, i, l;
    for (k = 0; k < s->stages; ++k) {
        for (i = 0; i < d; ++i) {
            const long j = (long)k * d + i;
            tiny_float e;
            if (is_on(upper[j]))
                e = TINY_FABS(V[j] - s->upper[j]);
            else if (is_on(lower[j]))
                e = TINY_FABS(V[j] - s->lower[j]);
            else
                continue;
            res = tiny_max(res, e);
            r = tiny_max(r, e / entry_scale(floor, V[j]));
        }
        for (l = 0; l < p; ++l) {
            const long j = (long)k * p + l;
            if (is_on(rows[j])) {
                const tiny_float e = TINY_FABS(dot(s->G + j * d, V + (long)k * d, d) - s->h[j]);
                res = tiny_max(res, e);
                r = tiny_max(r, e / side);
            }
        }
    }
    *rel = r;
    return res;
}

/* c = lam + G' eta per stage of a block (the constraint part of the stationarity). */
static void block_constraint_gradient(const tiny_sets *s, int k, const tiny_float *lam,
                                      const tiny_float *eta, tiny_float *c)
{
    const int d = s->dim, p = s->num_halfspaces;
    int i, l;
    for (i = 0; i < d; ++i) c[i] = lam[(long)k * d + i];
    for (l = 0; l < p; ++l) {
        const tiny_float e = eta[(long)k * p + l];
        const tiny_float *g = s->G + ((long)k * p + l) * d;
        for (i = 0; i < d; ++i) c[i] += g[i] * e;
    }
}

/* The largest wrong sign of the held state box components', halfspace rows' and cones'
 * multipliers (>= 0 at an upper bound, <= 0 at a lower one, free when both; eta >= 0, a
 * twin pair's sign-free): the verification's, without the input box (whose multipliers it
 * recovers first), and the refinement's wrong-guess test (polish_wrong_sign). */
static tiny_float held_sign_violation(const tiny_data *data, const tiny_polish_workspace *pw,
                                      const cone_side *cx, const cone_side *cu)
{
    const int N = data->model.N, px = data->x_sets.num_halfspaces,
              pu = data->u_sets.num_halfspaces;
    tiny_float sign = 0;
    int k, l;
    if (!pw->side_free[0])
        sign = box_sign_violation(pw->x_upper, pw->x_lower, pw->lam_x, (long)N * data->model.n);
    for (k = 0; k < N; ++k)
        for (l = 0; l < px; ++l)
            if (!row_is_equal(pw->twin_x, px, k, l))
                sign = tiny_max(sign, -pw->eta_x[(long)k * px + l]);
    for (k = 0; k < N - 1; ++k)
        for (l = 0; l < pu; ++l)
            if (!row_is_equal(pw->twin_u, pu, k, l))
                sign = tiny_max(sign, -pw->eta_u[(long)k * pu + l]);
    if (TINY_HAS_CONES(data->x_cones)) sign = tiny_max(sign, cone_sign_violation(cx));
    if (TINY_HAS_CONES(data->u_cones)) sign = tiny_max(sign, cone_sign_violation(cu));
    return sign;
}

/* Column c of a stage's recovery system (recover_stage): the held input components first,
 * then the active input rows, each in order; *is_row says which (-1: no such column). */
static int recovery_column(const tiny_mask *up, const tiny_mask *lo, const tiny_mask *rows,
                           int m, int p, int c, int *is_row)
{
    int i;
    *is_row = 0;
    for (i = 0; i < m; ++i)
        if ((is_on(up[i]) || is_on(lo[i])) && c-- == 0) return i;
    for (i = 0; i < p; ++i)
        if (is_on(rows[i]) && c-- == 0) {
            *is_row = 1;
            return i;
        }
    return -1;
}

/* The multipliers of stage k's held input components and active input rows that zero the
 * inputs' stationarity residual rs (least squares; polish.kkt_residuals' recovery): with
 * M = [e_j held, g_l active], (M'M) d = M' rs, then lam_u, eta_u -= d and rs, cu -= M d.
 * The rows' refined multipliers carry sigma times the rounding of their residual (6.5e-7
 * where the verification needs 5e-8); the recovered ones do not. Returns 0 (nothing
 * changed: the box's components alone are then recovered) without an active row or when
 * its columns are dependent (a pivot^2 at most TINY_RECOVER_PIVOT). The system lives in
 * pw->recover (q <= m + pu unknowns). */
static int recover_stage(const tiny_sets *us, tiny_polish_workspace *pw, int k, tiny_float *rs,
                         tiny_float *cu)
{
    const int m = us->dim, p = TINY_HALFSPACES(us);
    const tiny_mask *up = pw->u_upper + (long)k * m, *lo = pw->u_lower + (long)k * m;
    const tiny_mask *rows = p ? pw->u_rows + (long)k * p : NULL;
    const tiny_float *G = p ? us->G + (long)k * p * m : NULL;
    tiny_float *M = pw->recover, *d;
    int q = 0, nrows = 0, a, b, i, ra = 0, rb = 0, ia, ib;
    for (i = 0; i < p; ++i) nrows += is_on(rows[i]);
    if (nrows == 0) return 0;
    for (i = 0; i < m; ++i) q += is_on(up[i]) || is_on(lo[i]);
    q += nrows;
    d = M + (long)q * q;
    for (a = 0; a < q; ++a) {
        ia = recovery_column(up, lo, rows, m, p, a, &ra);
        for (b = 0; b <= a; ++b) {
            tiny_float v;
            ib = recovery_column(up, lo, rows, m, p, b, &rb);
            if (ra && rb) v = dot(G + (long)ia * m, G + (long)ib * m, m);
            else if (ra) v = G[(long)ia * m + ib];
            else if (rb) v = G[(long)ib * m + ia];
            else v = ia == ib ? 1 : 0;
            M[(long)a * q + b] = M[(long)b * q + a] = v;
        }
        d[a] = ra ? dot(G + (long)ia * m, rs, m) : rs[ia];
    }
    if (!cholesky(M, q)) return 0;
    for (a = 0; a < q; ++a)
        if (!(M[(long)a * q + a] * M[(long)a * q + a] > TINY_RECOVER_PIVOT)) return 0;
    cholesky_solve(M, d, q);
    for (a = 0; a < q; ++a) {
        ia = recovery_column(up, lo, rows, m, p, a, &ra);
        if (ra) {
            pw->eta_u[(long)k * p + ia] -= d[a];
            for (i = 0; i < m; ++i) {
                rs[i] -= G[(long)ia * m + i] * d[a];
                cu[i] -= G[(long)ia * m + i] * d[a];
            }
        } else {
            pw->lam_u[(long)k * m + ia] -= d[a];
            rs[ia] -= d[a];
            cu[ia] -= d[a];
        }
    }
    return 1;
}

/* KKT verification (polish.kkt_residuals and polish.verify) of pw->x, pw->u with the
 * multipliers lam_*, eta_*; writes pw->mu and the residuals into *info. */
static void polish_verify(const tiny_data *data, const tiny_workspace *ws,
                          tiny_polish_workspace *pw, tiny_float tol, tiny_polish_info *info)
{
    const cone_side csx = cone_side_of(data, pw, 0), csu = cone_side_of(data, pw, 1);
    const tiny_model *md = &data->model;
    const int n = md->n, m = md->m, N = md->N;
    const tiny_sets *xs = &data->x_sets, *us = &data->u_sets;
    tiny_float *gx = pw->scratch, *cx = gx + n, *gu = cx + n, *cu = gu + m, *tmp = cu + m;
    tiny_float *su_ru = tmp + m, *su_bmu = su_ru + m;    /* column sums of |R|, |B| */
    /* gscale: the stationarity terms' scale, at least 1 (polish.GRAD_SCALE_FLOOR) */
    tiny_float px = 0, pu = 0, dual = 0, dual_rel = 0, sign_u = 0, gscale = 1, sign, rel;
    tiny_float umax, mumax;
    tiny_float rx = 0, ru = 0, cxv = 0, cuv = 0;
    /* each side's violations against its own scale: states of 3.6e7 (an unstable model)
     * let the inputs' rows of 1e-4 be missed by 9e-4 with one scale; its box entries each
     * against its own size (block_violation) */
    const tiny_float sx = tiny_max(pw->side_floor[0], amax_finite(pw->x, (long)N * n));
    const tiny_float su = tiny_max(pw->side_floor[1], amax_finite(pw->u, (long)(N - 1) * m));
    int k, i;
    if (!pw->side_free[0]) {
        px = block_violation(xs, pw->x, 1, pw->side_floor[0], sx, &rx);
        px = tiny_max(px, active_residual(xs, pw->x, pw->x_upper, pw->x_lower, pw->x_rows,
                                          pw->side_floor[0], sx, &rel));
        rx = tiny_max(rx, rel);
    }
    if (!pw->side_free[1]) {
        pu = block_violation(us, pw->u, 0, pw->side_floor[1], su, &ru);
        pu = tiny_max(pu, active_residual(us, pw->u, pw->u_upper, pw->u_lower, pw->u_rows,
                                          pw->side_floor[1], su, &rel));
        ru = tiny_max(ru, rel);
    }
    if (TINY_HAS_CONES(data->x_cones)) cxv = cone_residual(&csx, pw->x);
    if (TINY_HAS_CONES(data->u_cones)) cuv = cone_residual(&csu, pw->u);
    for (k = 1; TINY_HAS_CONES(data->x_cones) && k < N; ++k)
        cxv = tiny_max(cxv, tiny_cone_violation(&data->x_cones, k, pw->x + (long)k * n));
    for (k = 0; TINY_HAS_CONES(data->u_cones) && k < N - 1; ++k)
        cuv = tiny_max(cuv, tiny_cone_violation(&data->u_cones, k, pw->u + (long)k * m));
    px = tiny_max(px, cxv);
    pu = tiny_max(pu, cuv);
    rx = tiny_max(rx, cxv / sx);
    ru = tiny_max(ru, cuv / su);
    /* The dynamics hold exactly: pw->x is the forward pass's rollout of pw->u by
     * step_dynamics, the very function a residual check would call again (polish.verify's
     * kkt_residuals computes it in NumPy, ~1e-16 there). */
    /* mu_N = -(grad_N + c_N); mu_k = A' mu_{k+1} - grad_k - c_k (c_1 = 0) */
    for (k = N - 1; k >= 0; --k) {
        tiny_float *mu = pw->mu + (long)k * n;
        /* grad_k = Q_k x_k + q_k, with Q_k' x_k (the weights are symmetric: the axpy form
         * over their contiguous rows) */
        copy_vec(gx, ws->q + (long)k * n, n);
        mat_t_vec_acc(gx, k == N - 1 ? md->Qf : TINY_MODEL_STAGE(md, Q, k, n * n),
                      pw->x + (long)k * n, n, n, 0);
        if (k > 0) {
            block_constraint_gradient(xs, k, pw->lam_x, pw->eta_x, cx);
            if (TINY_HAS_CONES(data->x_cones))
                for (i = 0; i < n; ++i) cx[i] += pw->cone_x[(long)k * n + i];
            gscale = tiny_max(gscale, amax(gx, n));
            gscale = tiny_max(gscale, amax(cx, n));
        } else {
            zero_vec(cx, n);
        }
        for (i = 0; i < n; ++i) mu[i] = -(gx[i] + cx[i]);
        if (k < N - 1) mat_t_vec_acc(mu, TINY_MODEL_STAGE(md, A, k, n * n), mu + n, n, n, 0);
    }
    /* stationarity in u_k: R u + r + c_u - B' mu_{k+1}; an active box component's
     * multiplier is the one that zeroes it (polish.kkt_residuals' `recover`), with active
     * input rows the held components' and the rows' together (recover_stage) */
    for (k = 0; k < N - 1; ++k) {
        copy_vec(gu, ws->r + (long)k * m, m);
        mat_t_vec_acc(gu, TINY_MODEL_STAGE(md, R, k, m * m), pw->u + (long)k * m, m, m, 0);
        block_constraint_gradient(us, k, pw->lam_u, pw->eta_u, cu);
        if (TINY_HAS_CONES(data->u_cones))
            for (i = 0; i < m; ++i) cu[i] += pw->cone_u[(long)k * m + i];
        mat_t_vec(tmp, TINY_MODEL_STAGE(md, B, k, n * m), pw->mu + (long)(k + 1) * n, n, m);
        if (k == 0 || md->S > 1) {
            abs_col_sums(su_ru, TINY_MODEL_STAGE(md, R, k, m * m), m, m);
            abs_col_sums(su_bmu, TINY_MODEL_STAGE(md, B, k, n * m), n, m);
        }
        umax = amax(pw->u + (long)k * m, m);
        mumax = amax(pw->mu + (long)(k + 1) * n, n);
        for (i = 0; i < m; ++i) tmp[i] = gu[i] + cu[i] - tmp[i];      /* the residual */
        if (!recover_stage(us, pw, k, tmp, cu)) {
            for (i = 0; i < m; ++i) {
                const long j = (long)k * m + i;
                if (is_on(pw->u_upper[j]) || is_on(pw->u_lower[j])) {
                    pw->lam_u[j] -= tmp[i];
                    cu[i] -= tmp[i];
                    tmp[i] = 0;
                }
            }
        }
        for (i = 0; i < m; ++i) {
            const long j = (long)k * m + i;
            const int up = is_on(pw->u_upper[j]), lo = is_on(pw->u_lower[j]);
            tiny_float res = tmp[i], scale;
            /* this equation's own terms, before they cancel (polish.kkt_residuals'
             * u_scale): one scale for all let an input in units of 1e4, its terms 1e-3,
             * pass with a residual of 1e-3 beside state gradients of 1e6 */
            scale = tiny_max(tiny_max(1, su_ru[i] * umax + TINY_FABS(ws->r[j])),
                             tiny_max(TINY_FABS(cu[i]), su_bmu[i] * mumax));
            dual = tiny_max(dual, TINY_FABS(res));
            dual_rel = tiny_max(dual_rel, TINY_FABS(res) / scale);
            if (up && !lo) sign_u = tiny_max(sign_u, -pw->lam_u[j] / scale);
            if (lo && !up) sign_u = tiny_max(sign_u, pw->lam_u[j] / scale);
        }
        gscale = tiny_max(gscale, amax(gu, m));
        gscale = tiny_max(gscale, amax(cu, m));
    }
    /* signs: >= 0 at an upper bound, <= 0 at a lower one (free when both), eta >= 0 */
    sign = held_sign_violation(data, pw, &csx, &csu);
    info->sign_relative = sign_u;
    if (!pw->side_free[1])
        sign = tiny_max(sign, box_sign_violation(pw->u_upper, pw->u_lower, pw->lam_u,
                                                 (long)(N - 1) * m));
    info->primal_residual = tiny_max(px, pu);
    info->primal_relative = tiny_max(rx, ru);
    info->dual_residual = dual;
    info->dual_relative = dual_rel;
    info->sign_violation = sign;
    info->grad_scale = gscale;
    /* a non-finite point is never verified (a NaN compares false in every max above; an
     * infinite entry makes a side's scale infinite) */
    info->verified = isfinite(sx) && isfinite(su) && info->primal_relative <= tol
                     && dual <= tol * gscale && sign <= tol * gscale
                     && tiny_max(dual_rel, sign_u) <= TINY_POLISH_ENTRY_FACTOR * tol;
}

/* A twin pair's sign-free multiplier in the rows' convention (>= 0): a negative one goes to
 * the twin (polish.split_pair_multipliers). */
static void split_pair_multipliers(const tiny_sets *s, const tiny_float *twin, tiny_float *eta)
{
    const int p = s->num_halfspaces;
    int k, l;
    for (k = 0; k < s->stages; ++k)
        for (l = 0; l < p; ++l) {
            const long j = (long)k * p + l;
            if (row_is_equal(twin, p, k, l) && eta[j] < 0) {
                eta[(long)k * p + (long)twin[j]] = -eta[j];
                eta[j] = 0;
            }
        }
}

/* Whether the active set holds input box components only (polish._only_input_box): no
 * state component, no halfspace row, no cone held. */
static int polish_only_input_box(const tiny_data *data, const tiny_polish_workspace *pw,
                                 int curved)
{
    const long lx = (long)data->model.N * data->model.n;
    const long rx = (long)data->model.N * data->x_sets.num_halfspaces;
    const long ru = (long)(data->model.N - 1) * data->u_sets.num_halfspaces;
    long i;
    if (curved) return 0;
    for (i = 0; i < lx; ++i) if (is_on(pw->x_upper[i]) || is_on(pw->x_lower[i])) return 0;
    for (i = 0; i < rx; ++i) if (is_on(pw->x_rows[i])) return 0;
    for (i = 0; i < ru; ++i) if (is_on(pw->u_rows[i])) return 0;
    return 1;
}

/* polish.POLISH_SIGN_EVERY, polish.POLISH_WRONG_SIGN: every TINY_POLISH_SIGN_EVERY
 * refinement steps without meeting the stop test, a held state box component, halfspace
 * row or cone whose refined multiplier has the wrong sign beyond TINY_POLISH_WRONG_SIGN
 * times the scale ends the refinement (a wrong guess, which the verification then fails by
 * that sign) */
#define TINY_POLISH_SIGN_EVERY 5
#define TINY_POLISH_WRONG_SIGN TINY_LIT(0.1)

/* Whether a refined multiplier of a held state box component, halfspace row or cone has
 * the wrong sign beyond TINY_POLISH_WRONG_SIGN times max(1, |q|, |r|, the held rows' and
 * cones' multipliers) (polish._wrong_sign; input box multipliers are recovered by the
 * verification, so left out). */
static int polish_wrong_sign(const tiny_data *data, const tiny_workspace *ws,
                             const tiny_polish_workspace *pw, const cone_side *cx,
                             const cone_side *cu)
{
    const int N = data->model.N, px = data->x_sets.num_halfspaces,
              pu = data->u_sets.num_halfspaces;
    const long lx = (long)N * data->model.n;
    const tiny_float sign = held_sign_violation(data, pw, cx, cu);
    tiny_float scale;
    if (sign == 0) return 0;
    scale = tiny_max(1, tiny_max(amax(ws->q, lx), amax(ws->r, (long)(N - 1) * data->model.m)));
    scale = tiny_max(scale, amax(pw->lam_x, lx));
    scale = tiny_max(scale, tiny_max(amax(pw->eta_x, (long)N * px),
                                     amax(pw->eta_u, (long)(N - 1) * pu)));
    if (TINY_HAS_CONES(data->x_cones)) scale = tiny_max(scale, cone_eta_max(cx));
    if (TINY_HAS_CONES(data->u_cones)) scale = tiny_max(scale, cone_eta_max(cu));
    return sign > TINY_POLISH_WRONG_SIGN * scale;
}

/* Iterative refinement (the proximal method of multipliers, penalty sigma, sigma
 * TINY_POLISH_BOX_GAIN on the input box) on the kept factorisation
 * (polish.Polisher._refine): at most st->refine_iter steps from the point pw->x_prev,
 * pw->u_prev and the multipliers; returns whether it met its stop test. Without the
 * proximal term (delta = 0) and with input box components alone active, a step is the
 * solution up to its box residual (the ADMM multipliers' error over the box penalty): it
 * stops as soon as that residual is below TINY_POLISH_ONE_STEP times the tolerance. */
static int polish_refine(const tiny_data *data, const tiny_workspace *ws,
                         tiny_polish_workspace *pw, const tiny_polish_settings *st,
                         tiny_float sigma, const tiny_cache *cache, tiny_workspace *pass,
                         int curved)
{
    const long lx = (long)data->model.N * data->model.n, lu = (long)(data->model.N - 1) * data->model.m;
    const tiny_sets *xs = &data->x_sets, *us = &data->u_sets;
    const int hx = TINY_HAS_CONES(data->x_cones), hu = TINY_HAS_CONES(data->u_cones);
    const cone_side cx = cone_side_of(data, pw, 0), cu = cone_side_of(data, pw, 1);
    const tiny_float box_sigma = sigma * TINY_POLISH_BOX_GAIN;
    const int one_step = st->delta == 0 && polish_only_input_box(data, pw, curved);
    const int limit = curved && st->refine_iter > TINY_POLISH_NEWTON_REFINE
                      ? TINY_POLISH_NEWTON_REFINE : st->refine_iter;
    long i;
    int it;
    for (it = 0; it < limit; ++it) {
        tiny_float step_x = 0, step_u = 0, moved_x = 0, moved_u = 0, conv, one;
        if (pw->side_free[0])     /* nothing held: polish_linear_cost's first term alone */
            for (i = 0; i < lx; ++i)
                pw->qt[i] = ws->q[i] + pw->lam_x[i] - st->delta * pw->x_prev[i];
        else
            polish_linear_cost(xs, ws->q, pw->lam_x, pw->eta_x, pw->x_prev, pw->x_upper,
                               pw->x_lower, pw->x_rows, sigma, sigma, st->delta, pw->qt);
        polish_linear_cost(us, ws->r, pw->lam_u, pw->eta_u, pw->u_prev, pw->u_upper,
                           pw->u_lower, pw->u_rows, sigma, box_sigma, st->delta, pw->rt);
        if (curved && hx) for (i = 0; i < lx; ++i) pw->qt[i] += pw->cone_x[i];
        if (curved && hu) for (i = 0; i < lu; ++i) pw->rt[i] += pw->cone_u[i];
        tiny_backward_pass(data, cache, pass);
        tiny_forward_pass(data, cache, pass);
        if (!pw->side_free[0])
            step_x = polish_multiplier_step(xs, pw->x, pw->x_upper, pw->x_lower, pw->x_rows,
                                            sigma, sigma, pw->lam_x, pw->eta_x);
        if (!pw->side_free[1])
            step_u = polish_multiplier_step(us, pw->u, pw->u_upper, pw->u_lower, pw->u_rows,
                                            sigma, box_sigma, pw->lam_u, pw->eta_u);
        if (curved && hx) step_x = tiny_max(step_x, cone_multiplier_step(&cx, pw->x, sigma));
        if (curved && hu) step_u = tiny_max(step_u, cone_multiplier_step(&cu, pw->u, sigma));
        for (i = 0; i < lx; ++i) moved_x = tiny_max(moved_x, TINY_FABS(pw->x[i] - pw->x_prev[i]));
        for (i = 0; i < lu; ++i) moved_u = tiny_max(moved_u, TINY_FABS(pw->u[i] - pw->u_prev[i]));
        copy_vec(pw->x_prev, pw->x, (int)lx);
        copy_vec(pw->u_prev, pw->u, (int)lu);
        conv = side_relative(data, pw, tiny_max(moved_x, step_x), tiny_max(moved_u, step_u));
        one = side_relative(data, pw, step_x, step_u);
        if (conv <= TINY_LIT(1e-2) * st->tol || (one_step && one <= TINY_POLISH_ONE_STEP * st->tol))
            return 1;
        if ((it + 1) % TINY_POLISH_SIGN_EVERY == 0 && polish_wrong_sign(data, ws, pw, &cx, &cu))
            return 0;
    }
    return 0;
}

/* Whether a polish failed its verification only by its active rows' residual: signs and
 * stationarity hold, the primal residual within TINY_POLISH_NEAR times the tolerance
 * (polish._near). */
static int polish_near(const tiny_polish_info *info, tiny_float tol)
{
    const tiny_float g = tol * info->grad_scale;
    return info->sign_violation <= g && info->dual_residual <= g
           && tiny_max(info->dual_relative, info->sign_relative)
                  <= TINY_POLISH_ENTRY_FACTOR * tol
           && info->primal_relative <= TINY_POLISH_NEAR * tol;
}

/* The equality-constrained problem on the current masks, then its verification
 * (polish.Polisher.solve_on). Factors unless the masks equal the last factored ones. With
 * held cones, Newton steps: each re-linearises the cones at the last point, refactors and
 * refines, until the cones hold with equality to rounding (at most TINY_POLISH_NEWTON). */
static void polish_solve_on(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                            tiny_polish_workspace *pw, const tiny_polish_settings *st,
                            tiny_polish_info *info)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    const long lx = (long)N * n, lu = (long)(N - 1) * m;
    const tiny_sets *xs = &data->x_sets, *us = &data->u_sets;
    const tiny_float rho_u = rho * data->input_rho_ratio;
    const int hx = TINY_HAS_CONES(data->x_cones), hu = TINY_HAS_CONES(data->u_cones);
    const cone_side cx = cone_side_of(data, pw, 0), cu = cone_side_of(data, pw, 1);
    const int curved = (hx && cone_held(&cx)) || (hu && cone_held(&cu));
    tiny_cache cache;
    tiny_workspace pass;
    long i;
    int it, newton, converged = 0;
    info->verified = 0;
    cache.rho = 0;
    cache.k_conv = 0;
    cache.length = N - 1;
    cache.K = pw->K;
    cache.C1 = pw->C1;
    cache.Pf = pw->Pf;
    /* the Riccati passes run on the polish's own arrays */
    pass = *ws;
    pass.x = pw->x;
    pass.u = pw->u;
    pass.qt = pw->qt;
    pass.rt = pw->rt;
    pass.p = pw->p;
    pass.d = pw->d;
    pass.scratch = pw->scratch;
    copy_vec(pw->x_prev, ws->z, (int)lx);
    copy_vec(pw->u_prev, ws->w, (int)lu);
    /* (a free side holds nothing: no multiplier) */
    if (pw->side_free[0]) {
        zero_vec(pw->lam_x, (int)lx);
        zero_vec(pw->eta_x, N * xs->num_halfspaces);
    } else {
        polish_start_multipliers(xs, ws->y, ws->nu_x, rho, pw->x_upper, pw->x_lower,
                                 pw->x_rows, pw->twin_x, pw->lam_x, pw->eta_x);
    }
    if (pw->side_free[1]) {
        zero_vec(pw->lam_u, (int)lu);
        zero_vec(pw->eta_u, (N - 1) * us->num_halfspaces);
    } else {
        polish_start_multipliers(us, ws->g, ws->nu_u, rho_u, pw->u_upper, pw->u_lower,
                                 pw->u_rows, pw->twin_u, pw->lam_u, pw->eta_u);
    }
    /* (generated code without cones leaves the cones' arrays out: NULL) */
    if (pw->cone_x) zero_vec(pw->cone_x, (int)lx);
    if (pw->cone_u) zero_vec(pw->cone_u, (int)lu);
    if (curved) {
        copy_vec(pw->lin_x, ws->z, (int)lx);
        copy_vec(pw->lin_u, ws->w, (int)lu);
        if (hx) cone_start_side(&cx, ws->zc, ws->yc, rho, ws->z);
        if (hu) cone_start_side(&cu, ws->wc, ws->gc, rho_u, ws->w);
    }
    for (newton = 0; newton < (curved ? TINY_POLISH_NEWTON : 1); ++newton) {
        tiny_float moved_x, moved_u, conv, scale;
        int k_start = curved ? N - 1 : polish_first_changed(data, pw, 0);
        /* or fewer after moving the kept one a stage earlier */
        const int shift = k_start >= 0 && !curved ? polish_shift_stage(data, pw) : 0;
        const int after = shift > 0 ? polish_first_changed(data, pw, shift) : k_start;
        if (after < k_start) {
            polish_shift(data, pw, shift);
            k_start = after;
        }
        if (k_start >= 0) {
            copy_mask(pw->active_prev, pw->active, pw->active_len);
            pw->factor_valid = polish_factor(data, pw, st->sigma, st->delta, k_start, curved);
            pw->factor_curved = curved;
            ++info->factorizations;
        }
        if (!pw->factor_valid) {
            info->primal_residual = info->dual_residual = info->sign_violation = TINY_INF;
            info->primal_relative = info->dual_relative = info->sign_relative = TINY_INF;
            info->grad_scale = 1;
            return;
        }
        converged = polish_refine(data, ws, pw, st, st->sigma, &cache, &pass, curved);
        if (!curved) break;
        /* a cone held with a multiplier of the wrong sign is not active at the optimum: the
         * verification fails and the repair drops it (Newton does not converge there) */
        scale = tiny_max(1, tiny_max(amax(ws->q, lx), amax(ws->r, lu)));
        if (hx) scale = tiny_max(scale, cone_eta_max(&cx));
        if (hu) scale = tiny_max(scale, cone_eta_max(&cu));
        if (tiny_max(hx ? cone_sign_violation(&cx) : 0, hu ? cone_sign_violation(&cu) : 0)
                > st->tol * scale)
            break;
        moved_x = moved_u = 0;
        for (i = 0; i < lx; ++i) moved_x = tiny_max(moved_x, TINY_FABS(pw->x[i] - pw->lin_x[i]));
        for (i = 0; i < lu; ++i) moved_u = tiny_max(moved_u, TINY_FABS(pw->u[i] - pw->lin_u[i]));
        conv = side_relative(data, pw, tiny_max(moved_x, hx ? cone_residual(&cx, pw->x) : 0),
                             tiny_max(moved_u, hu ? cone_residual(&cu, pw->u) : 0));
        if (hx) cone_relinearize(&cx, pw->x);
        else copy_vec(pw->lin_x, pw->x, (int)lx);
        if (hu) cone_relinearize(&cu, pw->u);
        else copy_vec(pw->lin_u, pw->u, (int)lu);
        if (conv <= TINY_LIT(1e-2) * st->tol) break;
    }
    /* the stationarity terms at the point itself: eta grad f(x) */
    if (curved && hx) cone_relinearize(&cx, pw->x);
    if (curved && hu) cone_relinearize(&cu, pw->u);
    polish_verify(data, ws, pw, st->tol, info);
    if (TINY_POLISH_ESCALATE > 1 && !info->verified && !curved && !converged
        && polish_near(info, st->tol)) {
        /* a stalled refinement: once more with TINY_POLISH_ESCALATE times the penalty, on
         * its own factorisation (not kept: the next polish refactors at st->sigma) */
        const tiny_float sigma = st->sigma * TINY_POLISH_ESCALATE;
        pw->factor_valid = polish_factor(data, pw, sigma, st->delta, N - 1, 0);
        ++info->factorizations;
        if (pw->factor_valid) {
            polish_refine(data, ws, pw, st, sigma, &cache, &pass, 0);
            polish_verify(data, ws, pw, st->tol, info);
        }
        pw->factor_valid = 0;
    }
    if (info->verified) {
        split_pair_multipliers(xs, pw->twin_x, pw->eta_x);
        split_pair_multipliers(us, pw->twin_u, pw->eta_u);
        /* inputs exactly inside their box (they were to the AL's residual) and the cones
         * (to the Newton steps' residual), states rolled out again; only now, as a clip
         * before the verification would hide a violated bound behind a stationarity
         * residual that no repair acts on */
        int clipped = hu;
        for (i = 0; i < lu; ++i) {
            const tiny_float v = clip1(pw->u[i], us->lower[i], us->upper[i]);
            clipped |= v != pw->u[i];
            pw->u[i] = v;
        }
        if (hu) into_box_and_cones(data, pw->u);
        /* unchanged inputs: the states are their rollout already (the forward pass's) */
        if (clipped) {
            copy_vec(pw->x, ws->x0, n);
            for (it = 0; it < N - 1; ++it)
                step_dynamics(data, it, pw->x + (long)it * n, pw->u + (long)it * m,
                              pw->x + (long)(it + 1) * n, pw->scratch);
        }
    }
}

/* One repair of a block's masks (polish.repair_active_set); returns 1 if any changed. */
TINY_COLD
static int polish_repair_block(const tiny_sets *s, const tiny_float *V, const tiny_float *lam,
                               const tiny_float *eta, const tiny_float *twin, int first,
                               tiny_float gtol, tiny_float ptol, tiny_float tol,
                               tiny_float floor, tiny_mask *upper, tiny_mask *lower,
                               tiny_mask *rows)
{
    const int d = s->dim, p = s->num_halfspaces;
    int k, i, l, changed = 0;
    for (k = first; k < s->stages; ++k) {
        for (i = 0; i < d; ++i) {
            const long j = (long)k * d + i;
            const int fixed = s->lower[j] == s->upper[j];
            /* a box entry's violation against its own size, as block_violation's */
            const tiny_float etol = tol * entry_scale(floor, V[j]);
            const int up = (is_on(upper[j]) && (fixed || lam[j] >= -gtol)) || V[j] - s->upper[j] > etol;
            const int lo = (is_on(lower[j]) && (fixed || lam[j] <= gtol)) || s->lower[j] - V[j] > etol;
            changed |= up != is_on(upper[j]) || lo != is_on(lower[j]);
            upper[j] = up ? 1 : 0;
            lower[j] = lo ? 1 : 0;
        }
        for (l = 0; l < p; ++l) {
            const long j = (long)k * p + l;
            const int equal = row_is_equal(twin, p, k, l);
            int on = is_on(rows[j]) && (eta[j] >= -gtol || equal);
            if (isfinite(s->h[j]) && dot(s->G + j * d, V + (long)k * d, d) - s->h[j] > ptol) on = 1;
            if (equal) on = 1;
            if (row_is_twin(twin, p, k, l)) on = 0;
            changed |= on != is_on(rows[j]);
            rows[j] = on ? 1 : 0;
        }
    }
    return changed;
}

/* max(ax / s_x, au / s_u), s the side's max(side_floor, largest |entry|) of the polished point: a
 * states' and an inputs' amount each against its side's scale (the verification's,
 * polish_verify; the refinement's and the Newton steps' convergence) */
static tiny_float side_relative(const tiny_data *data, const tiny_polish_workspace *pw,
                                tiny_float ax, tiny_float au)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    return tiny_max(ax / tiny_max(pw->side_floor[0], amax(pw->x, (long)N * n)),
                    au / tiny_max(pw->side_floor[1], amax(pw->u, (long)(N - 1) * m)));
}

/* One primal-dual active-set step from a failed polish (polish.repair_active_set): rows
 * whose multiplier has the wrong sign leave the masks, constraints the point violates join
 * them. Returns whether the masks changed. */
static int polish_repair(const tiny_data *data, tiny_polish_workspace *pw,
                         const tiny_polish_settings *st, const tiny_polish_info *info)
{
    const int n = data->model.n, m = data->model.m, N = data->model.N;
    const tiny_float gtol = st->tol * info->grad_scale;
    /* violations join the masks beyond the verification's tolerance (polish_verify): a
     * row's of its side's scale, a box entry's of its own size */
    const tiny_float ptol_x = st->tol * tiny_max(pw->side_floor[0], amax(pw->x, (long)N * n));
    const tiny_float ptol_u = st->tol * tiny_max(pw->side_floor[1], amax(pw->u, (long)(N - 1) * m));
    int changed = 0;
    if (!pw->side_free[0])
        changed = polish_repair_block(&data->x_sets, pw->x, pw->lam_x, pw->eta_x, pw->twin_x,
                                      1, gtol, ptol_x, st->tol, pw->side_floor[0], pw->x_upper,
                                      pw->x_lower, pw->x_rows);
    if (!pw->side_free[1])
        changed |= polish_repair_block(&data->u_sets, pw->u, pw->lam_u, pw->eta_u, pw->twin_u,
                                       0, gtol, ptol_u, st->tol, pw->side_floor[1], pw->u_upper,
                                       pw->u_lower, pw->u_rows);
    if (TINY_HAS_CONES(data->x_cones)) {
        const cone_side cs = cone_side_of(data, pw, 0);
        changed |= cone_repair_side(&cs, pw->x, gtol, ptol_x);
    }
    if (TINY_HAS_CONES(data->u_cones)) {
        const cone_side cs = cone_side_of(data, pw, 1);
        changed |= cone_repair_side(&cs, pw->u, gtol, ptol_u);
    }
    return changed;
}

/* tiny_polish after tiny_polish_twins (tiny_solve calls it once, before its polishes) */
static int polish_run(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                      tiny_polish_workspace *pw, const tiny_polish_settings *st, int guess,
                      tiny_polish_info *info)
{
    int r;
    info->factorizations = 0;
    if (guess) tiny_polish_guess(data, ws, rho, pw);
    polish_solve_on(data, ws, rho, pw, st, info);
    for (r = 0; r < st->repairs && !info->verified && pw->factor_valid; ++r) {
        if (!polish_repair(data, pw, st, info)) break;
        polish_solve_on(data, ws, rho, pw, st, info);
    }
    return info->verified;
}

int tiny_polish(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                tiny_polish_workspace *pw, const tiny_polish_settings *st, int guess,
                tiny_polish_info *info)
{
    tiny_polish_twins(data, pw);
    return polish_run(data, ws, rho, pw, st, guess, info);
}
