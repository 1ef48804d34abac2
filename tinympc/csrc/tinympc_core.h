/*
 * tinympc_core.h -- the C99 core of tinympc: one ADMM solve per call.
 *
 * The ADMM iteration of TinyMPC (Nguyen, Schoedel, Alavilli, Plancher,
 * Manchester, "TinyMPC: Model-Predictive Control on Resource-Constrained
 * Microcontrollers", ICRA 2024, Algorithm 1) for the MPC problem exactly as
 * stated (its Q, R, Qf; rho is only an algorithm parameter), with the exact
 * finite-horizon Riccati tail cache of tinympc/cache.py, projections onto
 * boxes intersected with halfspaces (tinympc/sets.py), OSQP-style residuals,
 * termination, primal-infeasibility certificate and rho switching on a ladder
 * of cached rho values.  It mirrors tinympc/engine/numpy_engine.py step by
 * step; both engines give the same iterates.
 *
 * Portability: plain C99, no allocation, no recursion, no I/O; only <math.h>
 * (sqrt, log, fabs, isfinite) from the C library, so it builds for bare-metal
 * targets with newlib.  Time and logging are optional callbacks.
 *
 * Numbers: tiny_float is double, or float when compiled with -DTINY_USE_FLOAT.
 *
 * Conventions (0-based, stage-major, row-major, all arrays contiguous):
 *   n states, m inputs, N knot points; stage k = 0..N-1 for states
 *   (row 0 is x_1 = x0 of the paper), k = 0..N-2 for inputs.
 *   A matrix "(r, c)" is r*c numbers, row-major: M[i*c + j].
 *   A stage-wise "(S, d)" array is S*d numbers: stage k at offset k*d.
 *
 * The data (tiny_data) is read-only for the core; the workspace
 * (tiny_workspace) is read and written.  The caller owns all memory; the core
 * never validates its input: the caller (the Python side, or generated code)
 * guarantees the invariants listed below.
 */
#ifndef TINYMPC_CORE_H
#define TINYMPC_CORE_H

#ifdef __cplusplus
extern "C" {
#endif

#ifdef TINY_USE_FLOAT
typedef float tiny_float;
#else
typedef double tiny_float;
#endif

/* One entry of the polish's active masks (0/1; a cone's state 0, TINY_CONE_SURFACE,
 * TINY_CONE_APEX): one byte, whatever tiny_float is. */
typedef unsigned char tiny_mask;

/* Projection onto box intersected with halfspaces (tinympc/sets.py): sweeps of
 * exact coordinate ascent on the dual, each followed (several rows) by an exactly
 * line-searched active-set Newton step with a ridge of TINY_NEWTON_RIDGE times the
 * trace; stops when the optimality conditions hold to TINY_PROJECTION_KKT_TOL
 * (relative), at the latest after TINY_PROJECTION_MAX_SWEEPS sweeps. */
#ifndef TINY_PROJECTION_MAX_SWEEPS
#define TINY_PROJECTION_MAX_SWEEPS 100
#endif
#ifndef TINY_PROJECTION_KKT_TOL
#define TINY_PROJECTION_KKT_TOL 1e-10
#endif
#ifndef TINY_NEWTON_RIDGE
#define TINY_NEWTON_RIDGE 1e-12
#endif

/* Solve statuses (tiny_info.status). */
#define TINY_SOLVED 1
#define TINY_MAX_ITER_REACHED 2
#define TINY_TIME_LIMIT_REACHED 3
#define TINY_PRIMAL_INFEASIBLE 4

/* Return codes of tiny_solve and the steps that can fail. */
#define TINY_OK 0
/* A single halfspace misses its stage's box during a projection (the set is
 * empty); the Python side raises FloatingPointError. */
#define TINY_ERROR_EMPTY_SET (-1)

/* Number of tiny_float of the scratch of tiny_project, for dimension d and p
 * halfspace rows. */
#define TINY_PROJECT_SCRATCH(d, p) (5 * (d) + (p) * (p) + 2 * (p))

/* Number of tiny_float of tiny_workspace.scratch, for n states, m inputs and
 * px, pu halfspace rows per state / input stage (the largest of a projection's and the
 * certificate's: 4 n + 2 m, the copies' steps and the multipliers' step). */
#define TINY_SCRATCH_SIZE(n, m, px, pu) \
    ((4 + TINY_SIDE_COPIES) * ((n) + (m)) + 2 * (m) + (px) * (px) + (pu) * (pu) \
     + 4 * ((px) + (pu)) + 8)

/* The dynamics and cost: x_{k+1} = A_k x_k + B_k u_k + f_k, stage cost
 * 1/2 x'Q_k x + q_k'x + 1/2 u'R_k u + r_k'u, terminal 1/2 x'Qf x + q_N'x.
 * Q, Qf, R symmetric (exactly: the core uses rows for columns).  The per-stage arrays
 * A, B, f, Q, R, At, Bt hold S entries one after the other: S = 1 (time-invariant: one
 * entry for every stage) or S = N-1 (time-varying, LTV: entry k for the transition
 * x_k -> x_{k+1} and the weights of x_k, u_k, k = 0..N-2); TINY_MODEL_STAGE gives stage
 * k's entry.  TINY_MODEL_ARRAYS(X) lists the arrays, X(name, count) in n, m, S: A (S, n,
 * n), B (S, n, m), f (S, n), Q (S, n, n), Qf (n, n), R (S, m, m), and the optional copies
 * At = A' (S, n, n), Bt = B' (S, m, n), for speed (with them the forward pass runs in
 * vectorizable axpy form; NULL: the core uses A and B).  The struct and the Python
 * binding (which takes them by name, tinympc._core.model_fields, and S from the size of
 * A) are expanded from it. */
#define TINY_MODEL_ARRAYS(X) \
    X(A, (S) * (n) * (n)) X(B, (S) * (n) * (m)) X(f, (S) * (n)) X(Q, (S) * (n) * (n)) \
    X(Qf, (n) * (n)) X(R, (S) * (m) * (m)) X(At, (S) * (n) * (n)) X(Bt, (S) * (m) * (n))

#define TINY_CONST_FIELD(name, count) const tiny_float *name;

typedef struct {
    int n, m, N;              /* n >= 1, m >= 1, N >= 2 */
    int S;                    /* entries of the per-stage arrays: 1 or N - 1 */
    TINY_MODEL_ARRAYS(TINY_CONST_FIELD)
} tiny_model;

/* Stage k's entry (0-based, k = 0..N-2) of the per-stage model array `name` whose
 * entries are `size` numbers: the only entry when the model is time-invariant. */
#define TINY_MODEL_STAGE(model, name, k, size) \
    ((model)->name + ((model)->S > 1 ? (long)(k) * (long)(size) : 0L))

/* Per-stage sets { lower <= v <= upper, G v <= h } (tinympc.sets.StageSets).
 * lower may hold -INFINITY, upper +INFINITY (no bound); lower <= upper.
 * A halfspace row with h = +INFINITY is unused; used rows have unit norm
 * (tiny_unit_row: a row's violation is its distance) and meet the box.  With
 * num_halfspaces == 0, G and h may be NULL.
 * TINY_SETS_ARRAYS(X) lists the arrays, X(name, count) in stages, dim, p: lower, upper
 * (stages, dim), G (stages, p, dim), h (stages, p); the struct and the binding (by name,
 * tinympc._core.sets_fields) are expanded from it. */
#define TINY_SETS_ARRAYS(X) \
    X(lower, (stages) * (dim)) X(upper, (stages) * (dim)) \
    X(G, (stages) * (p) * (dim)) X(h, (stages) * (p))

typedef struct {
    int stages;               /* N for the states, N-1 for the inputs */
    int dim;                  /* n or m */
    int num_halfspaces;       /* p: rows per stage (>= 0) */
    TINY_SETS_ARRAYS(TINY_CONST_FIELD)
} tiny_sets;

/* Second-order cones on selected components (tinympc.sets.ConeSets), the set of the
 * cones' consensus copy: cone j uses the components index[offset[j]] ..
 * index[offset[j + 1] - 1], the last one the axis a_j, and at stage k reads
 * ||v[I_j]|| <= coef[k * num_cones + j] v[a_j]; coef = +INFINITY: no cone there.  The
 * cones of one side use disjoint components (the set is their product, free elsewhere).
 * num_cones == 0: no cones and no copy (the arrays may be NULL). */
typedef struct {
    int stages, dim, num_cones;
    const int *index;         /* offset[num_cones] component indices */
    const int *offset;        /* num_cones + 1 */
    const tiny_float *coef;   /* (stages, num_cones) */
} tiny_cones;

/* Whether a side has cones (then ADMM keeps their consensus copy).  Built with
 * TINY_NO_CONES (generated code of a problem without cones) the cones' steps are left out of
 * the solve altogether (num_cones must then be 0). */
#ifdef TINY_NO_CONES
#define TINY_HAS_CONES(cones) 0
#else
#define TINY_HAS_CONES(cones) ((cones).num_cones > 0)
#endif

/* The halfspace rows the projection of a set works on.  Built with TINY_NO_HALFSPACES
 * (generated code of a problem without halfspace rows) the projection is the box's clip
 * alone, its rows' steps left out (num_halfspaces must then be 0). */
#ifdef TINY_NO_HALFSPACES
#define TINY_HALFSPACES(sets) 0
#else
#define TINY_HALFSPACES(sets) ((sets)->num_halfspaces)
#endif

/* Riccati cache of one rho (tinympc.cache.RhoCache): the exact tail.
 * Entry j = 0..length-1 belongs to stage k = k_conv + j (k = 0..N-2);
 * stages k < k_conv use entry 0.  length = N - 1 - k_conv.
 * TINY_CACHE_ARRAYS(X) lists its arrays, X(name, count per entry) in n, m:
 *   K  (length, m, n) feedback gains
 *   C1 (length, m, m) (R + rho I + B'P_{k+1} B)^-1, symmetric
 *   Pf (length, n)    P_{k+1} f
 * (the struct, the Python binding's cache table, tinympc.engine.c_engine.PackedCaches
 * (by name: tinympc._core.cache_layout(n, m)), the code generator and the C test driver are
 * written from it).  Memory: length * (m*n + m*m + n) tiny_float. */
#define TINY_CACHE_ARRAYS(X) X(K, (m) * (n)) X(C1, (m) * (m)) X(Pf, (n))

typedef struct {
    tiny_float rho;
    int k_conv;
    int length;
    TINY_CACHE_ARRAYS(TINY_CONST_FIELD)
} tiny_cache;

/* All read-only data of a solver. */
typedef struct {
    tiny_model model;
    tiny_sets x_sets;         /* stages = N, dim = n */
    tiny_sets u_sets;         /* stages = N-1, dim = m */
    tiny_cones x_cones;       /* stages = N, dim = n; with cones the caches are those of */
    tiny_cones u_cones;       /* Q + 2 rho I (R + 2 rho I): one rho per consensus copy */
    const tiny_cache *caches; /* the rho ladder, ascending rho */
    int num_caches;           /* >= 1 */
    tiny_float input_rho_ratio;  /* the inputs' penalty is rho * input_rho_ratio (> 0; 1: the
                                    same rho on states and inputs), tinympc.cache.RhoCache.rho_u */
} tiny_data;

struct tiny_polish_workspace_s;

/* The iterates and per-solve data (tinympc.workspace.Workspace), px, pu =
 * x_sets / u_sets num_halfspaces.  Row 0 of the state slacks and duals is
 * x_1 = x0 (not iterated on).  TINY_WORKSPACE_ARRAYS(X) lists its arrays, X(name,
 * count) in order, count in n, m, N, px, pu: the struct, the Python binding's buffer
 * table (tinympc._core.workspace_layout, against which tinympc.workspace.Workspace and
 * the code generator are tested) and the C test driver are expanded from it.
 *   x0             (n)         initial state
 *   q, r           (N, n), (N-1, m)   linear cost (references folded in)
 *   x, u           (N, n), (N-1, m)   primal iterate (the output of a solve, see
 *                                     tiny_output_slack)
 *   z, w           slacks;  y, g  scaled duals
 *   nu_x, nu_u     (N, px), (N-1, pu) scaled halfspace multipliers
 *   nu_x_prev, nu_u_prev              the same, previous projection
 *   qt, rt         linear cost of the primal step;  p, d  linear cost-to-go, feedforward
 *   z_prev, w_prev previous slacks
 *   zc, yc, zc_prev (kx, n); wc, gc, wc_prev (ku, m): the cones' consensus copy (slack,
 *                  scaled dual, previous slack), kx = N with state cones, else 0 (NULL),
 *                  ku = N-1 with input cones, else 0 */
#define TINY_WORKSPACE_ARRAYS(X) \
    X(x0, (n)) \
    X(q, (N) * (n)) X(r, ((N) - 1) * (m)) \
    X(x, (N) * (n)) X(u, ((N) - 1) * (m)) \
    X(z, (N) * (n)) X(w, ((N) - 1) * (m)) \
    X(y, (N) * (n)) X(g, ((N) - 1) * (m)) \
    X(nu_x, (N) * (px)) X(nu_u, ((N) - 1) * (pu)) \
    X(nu_x_prev, (N) * (px)) X(nu_u_prev, ((N) - 1) * (pu)) \
    X(qt, (N) * (n)) X(rt, ((N) - 1) * (m)) \
    X(p, (N) * (n)) X(d, ((N) - 1) * (m)) \
    X(z_prev, (N) * (n)) X(w_prev, ((N) - 1) * (m)) \
    X(zc, (kx) * (n)) X(yc, (kx) * (n)) X(zc_prev, (kx) * (n)) \
    X(wc, (ku) * (m)) X(gc, (ku) * (m)) X(wc_prev, (ku) * (m))

#define TINY_WORKSPACE_FIELD(name, count) tiny_float *name;

typedef struct {
    TINY_WORKSPACE_ARRAYS(TINY_WORKSPACE_FIELD)
    tiny_float *scratch;      /* TINY_SCRATCH_SIZE(n, m, px, pu) */
    int rho_index;            /* current entry of the ladder, in/out */
    /* Polishing arrays (tiny_polish_workspace); NULL: tiny_solve does not polish. */
    struct tiny_polish_workspace_s *polish;
} tiny_workspace;

/* ---- constraint kinds ----------------------------------------------------
 * ADMM keeps one consensus copy per kind of set on each side (numpy_engine.copies): its
 * slack, scaled dual and previous slack, and the multipliers its projection keeps.  A kind
 * (the C twin of a class of tinympc/sets.py) is its data struct and these operations;
 * every ADMM step (linear cost, slacks, duals, residuals, certificate, rho switch, shift,
 * reset, output) loops over the copies that tiny_sides lists, so a new kind is its struct
 * and operations, a field of tiny_data, its arrays in TINY_WORKSPACE_ARRAYS and one line in
 * tiny_sides.  The kinds combine by consensus: the primal step's weight is rho per copy
 * (docs/algorithm.md); within a kind the projection is exact (the boxes with their
 * halfspaces together).  The polish has its own per-kind steps (the active-set rows of a
 * box or halfspace, a cone's surface). */
typedef struct {
    const char *name;                                   /* the class of tinympc/sets.py */
    /* whether the set constrains anything (else the copy is left out) */
    int (*present)(const void *set);
    /* multipliers per stage the projection keeps (0: none) */
    int (*multipliers)(const void *set);
    /* Z[k], NU[k] = proj_k(X[k] + Y[k]) for k = first..stages-1 (NU may be NULL without
     * multipliers); TINY_OK or TINY_ERROR_EMPTY_SET */
    int (*project_all)(const void *set, int first, const tiny_float *X, const tiny_float *Y,
                       tiny_float *Z, tiny_float *NU, tiny_float *scratch);
    /* z, nu = proj_k(v) (z must not alias v); scratch TINY_PROJECT_SCRATCH(dim, mult) */
    int (*project)(const void *set, int k, const tiny_float *v, tiny_float *z, tiny_float *nu,
                   tiny_float *scratch);
    /* largest violation of stage k's constraints at v (0 inside) */
    tiny_float (*violation)(const void *set, int k, const tiny_float *v);
    /* upper bound on the support function of stage k's set at d, given the multipliers'
     * step nu_step >= 0 (mult numbers); +inf when d is not (within tol) in its domain;
     * scratch: dim */
    tiny_float (*support_bound)(const void *set, int k, const tiny_float *d,
                                const tiny_float *nu_step, tiny_float tol,
                                tiny_float *scratch);
    /* a = a point of stage k's set made from v (a may alias v), toward which the output is
     * shrunk when it is outside the set (ConeSets.anchor); NULL for copy 0's kind */
    void (*anchor)(const void *set, int k, const tiny_float *v, tiny_float *a);
    /* z = the projection of v onto the points of stage k's set at distance >= depth from
     * its boundary (an interior anchor's rounds, ConeSets.project_within); NULL for copy
     * 0's kind */
    void (*project_within)(const void *set, int k, const tiny_float *v, tiny_float depth,
                           tiny_float *z);
    /* a = v (in copy 0's box lo..hi) with stage k's set at its widest within the box (a may
     * alias v): a cone's axis at its upper bound where finite (ConeSets.widest), tried
     * when the anchor and its projection are not in every set; NULL for copy 0's kind */
    void (*widest)(const void *set, int k, const tiny_float *v, const tiny_float *hi,
                   tiny_float *a);
} tiny_kind;

/* The kinds: boxes with halfspaces (tiny_sets, StageSets) and second-order cones
 * (tiny_cones, ConeSets). */
extern const tiny_kind tiny_box_halfspaces;
extern const tiny_kind tiny_second_order_cones;

/* One consensus copy: its kind and set, the stages it iterates (first..stages-1: the states
 * from x_2, x_1 = x0 is fixed), its dimension and multipliers per stage, and its arrays in
 * the workspace (nu, nu_prev NULL without multipliers). */
typedef struct {
    const tiny_kind *kind;
    const void *set;
    int first, stages, dim, mult;
    tiny_float *slack, *dual, *prev, *nu, *nu_prev;
} tiny_copy;

/* Copies per side at most (the boxes' and the cones'). */
#define TINY_SIDE_COPIES 2

/* The copies of one side (0: the states, 1: the inputs); copy 0 is the boxes' and
 * halfspaces' (always there: its slack is the output, tiny_output_slack). */
typedef struct {
    int count;
    tiny_copy copy[TINY_SIDE_COPIES];
} tiny_side;

/* The copies of the states and of the inputs of a solver (into side[0], side[1]). */
void tiny_sides(const tiny_data *data, const tiny_workspace *ws, tiny_side side[2]);

/* Seconds from an arbitrary origin (monotonic). */
typedef double (*tiny_clock_fn)(void *ctx);
/* Called at each termination check when set (the verbose line). */
typedef void (*tiny_log_fn)(void *ctx, int iter, tiny_float pri, tiny_float eps_pri,
                            tiny_float dua, tiny_float eps_dua, tiny_float rho);

/* Settings (tinympc.settings.Settings; booleans are ints 0/1).  TINY_SETTINGS_NUMBERS(X)
 * lists the numeric fields, X(name, type) with type tiny_float, int or double: the
 * struct and the Python binding (which takes them by name, tinympc._core.settings_fields)
 * are expanded from it.
 *   abs_pri_tol, abs_dua_tol, rel_pri_tol, rel_dua_tol   tolerances (per residual block)
 *   max_iter, check_termination (>= 1), adaptive_rho (0/1), adaptive_rho_interval (>= 1),
 *   adaptive_rho_tolerance (>= 1)
 *   check_infeasibility  0: off; k >= 1: look for a certificate at the termination checks
 *                        of every k-th iteration
 *   eps_primal_infeasible
 *   time_limit           seconds, 0 = none (then clock is not called; ignored when built
 *                        with TINY_NO_TIME_LIMIT, TINY_TIMED)
 *   polish_sigma, polish_delta, polish_tol, polish_refine_iter, polish_repairs  tiny_polish's
 *                        (with ws->polish set)
 *   polish_stable        also polish when the guessed active set has not changed over this
 *                        many termination checks (0: only when ADMM meets the tolerance) */
#define TINY_SETTINGS_NUMBERS(X) \
    X(abs_pri_tol, tiny_float) X(abs_dua_tol, tiny_float) \
    X(rel_pri_tol, tiny_float) X(rel_dua_tol, tiny_float) \
    X(max_iter, int) X(check_termination, int) X(adaptive_rho, int) \
    X(adaptive_rho_interval, int) X(adaptive_rho_tolerance, tiny_float) \
    X(check_infeasibility, int) X(eps_primal_infeasible, tiny_float) \
    X(time_limit, double) \
    X(polish_sigma, tiny_float) X(polish_delta, tiny_float) X(polish_tol, tiny_float) \
    X(polish_refine_iter, int) X(polish_repairs, int) X(polish_stable, int)

#define TINY_SETTINGS_FIELD(name, type) type name;

/* Whether a solve is timed. Built with TINY_NO_TIME_LIMIT (generated code without a time
 * limit, whose clock is NULL) never: time_limit is then ignored, and no double arithmetic
 * is left in the solve (on a single-precision FPU, libgcc's soft double: about 1.3 kB of
 * Cortex-M4 flash). */
#ifdef TINY_NO_TIME_LIMIT
#define TINY_TIMED(st) 0
#else
#define TINY_TIMED(st) ((st)->time_limit > 0)
#endif

typedef struct {
    TINY_SETTINGS_NUMBERS(TINY_SETTINGS_FIELD)
    tiny_clock_fn clock;                 /* required when time_limit > 0 */
    void *clock_ctx;
    tiny_log_fn log;                     /* NULL: silent */
    void *log_ctx;
} tiny_settings;

/* Run statistics of a solve. */
typedef struct {
    int status;                          /* TINY_SOLVED, ... */
    int iterations;
    int rho_switches;
    tiny_float primal_residual;          /* INFINITY if never checked; polished: the KKT */
    tiny_float dual_residual;            /* verification's residuals */
    int polished;                        /* x, u are a verified polish (duals in ws->polish) */
    int polish_attempts;                 /* tiny_polish calls */
    int factorizations;                  /* polish factorisations computed */
    int x0_feasible;                     /* 0: x0 leaves the problem infeasible by more than
                                          * the primal tolerance (tiny_x0_violation) */
} tiny_info;

/* Residuals of a termination check (infinity norms), per block and overall. The blocks
 * (TINY_BLOCKS) are 0: the states x_2..x_{N-1}, 1: the terminal state x_N, 2: the inputs;
 * each must meet the tolerance relative to its own scale, so that a large terminal
 * gradient |Qf x_N + q_N| cannot swallow the inputs' residual. */
#define TINY_BLOCKS 3
typedef struct {
    tiny_float pri;        /* max |x - z|, |u - w| (states from stage 2) */
    tiny_float dua;        /* rho max |z - z_prev|, |w - w_prev| */
    tiny_float pri_scale;  /* max |x|, |z|, |u|, |w| */
    tiny_float dua_scale;  /* rho max |y|, |g| (without the cost gradient) */
    tiny_float pri_block[TINY_BLOCKS], pri_scale_block[TINY_BLOCKS];
    tiny_float dua_block[TINY_BLOCKS], dua_scale_block[TINY_BLOCKS];
} tiny_residual;

/* ---- the whole solve ---------------------------------------------------- */

/* Run ADMM from the current workspace (warm start: z, w, y, g, nu as left by
 * the previous solve, shifted or reset by the caller; x0, q, r set) until
 * termination.  With ws->polish set, polish (tiny_polish) when ADMM meets the
 * tolerance, or earlier when the guessed active set has been stable for
 * polish_stable checks; a verified polish ends the solve (status solved, x and u
 * the polished point); a failed one at convergence continues ADMM at a tenth of
 * the tolerances (at most six times, and for at most it + 50 more iterations than
 * the first convergence took, ending at the first iterate there that meets the
 * stated tolerances); at max_iter the status is that of the last iterate against
 * the stated tolerances.  Updates ws in place (z, w, y, g, nu_*, rho_index, ...), leaves
 * the output of tiny_output_slack in x and u (inputs inside their sets on every
 * status) and fills *info.  Returns TINY_OK or TINY_ERROR_EMPTY_SET.  x0 is data:
 * when tiny_x0_violation exceeds the primal tolerance (abs_pri_tol + rel_pri_tol
 * max|x0|) the solve does not polish, its status is primal infeasible and
 * info->x0_feasible is 0 (ADMM still runs: x and u are its output). */
int tiny_solve(const tiny_data *data, const tiny_settings *settings,
               tiny_workspace *ws, tiny_info *info);

/* How far x0 (ws->x0) leaves the problem infeasible as far as stage 1's data tell
 * (numpy_engine.x0_violation): the largest of x_1 = x0's violation of the stage-1 state sets
 * (every kind) and, per finite stage-2 state row (a bound or a halfspace row), the least
 * amount by which x_2 = A_1 x0 + B_1 u_1 + f_1 misses it over u_1's box
 * (numpy_engine.first_transition_least); <= 0 inside.  Uses ws->scratch. */
tiny_float tiny_x0_violation(const tiny_data *data, tiny_workspace *ws);

/* ---- the algorithm steps (numpy_engine.py) ------------------------------ */

/* q~ = q + rho sum_c (y_c - z_c), r~ = r + rho_u sum_c (g_c - w_c) over the copies. */
void tiny_update_linear_cost(const tiny_data *data, tiny_workspace *ws, tiny_float rho);
/* Riccati backward pass for the feedforward d_k and the linear cost-to-go p_k. */
void tiny_backward_pass(const tiny_data *data, const tiny_cache *cache, tiny_workspace *ws);
/* u_k = -K_k x_k - d_k, x_{k+1} = A x_k + B u_k + f from x_1 = x0. */
void tiny_forward_pass(const tiny_data *data, const tiny_cache *cache, tiny_workspace *ws);
/* The output of a solve: u = w (the input slack, inside the input sets) and x
 * the states it produces from x0 (x_{k+1} = A x_k + B w_k + f). tiny_solve ends
 * with it; x and u are not read by the next iteration. */
void tiny_output_slack(const tiny_data *data, tiny_workspace *ws);
/* z_c = proj_X_c(x + y_c) (stages 2..N), z_c,1 = x_1, w_c = proj_U_c(u + g_c) for every
 * copy c; saves the previous slacks and multipliers. Returns TINY_OK or
 * TINY_ERROR_EMPTY_SET. */
int tiny_update_slacks(const tiny_data *data, tiny_workspace *ws);
/* y_c += x - z_c (stages 2..N), g_c += u - w_c for every copy c. */
void tiny_update_duals(const tiny_data *data, tiny_workspace *ws);
/* Residuals and the cheap part of their scales. */
tiny_residual tiny_residuals(const tiny_data *data, const tiny_workspace *ws, tiny_float rho);
/* max |Q x_k + q_k|, |Qf x_N + q_N|, |R u_k + r_k| (states from stage 2). */
tiny_float tiny_gradient_scale(const tiny_data *data, const tiny_workspace *ws);
/* The same per block (tiny_residual's blocks). */
void tiny_gradient_scales(const tiny_data *data, const tiny_workspace *ws,
                          tiny_float out[TINY_BLOCKS]);
/* 1 when the dual step rho (x - z, u - w) certifies primal infeasibility. */
int tiny_primal_infeasibility_certificate(const tiny_data *data, tiny_workspace *ws,
                                          tiny_float rho, tiny_float eps);
/* New ladder index by OSQP's rule (returns index when no switch). */
int tiny_choose_rho(const tiny_data *data, int index, const tiny_residual *res,
                    tiny_float tolerance);
/* Rescale the scaled duals (y, g, nu_*) for a change of rho. */
void tiny_switch_rho(const tiny_data *data, tiny_workspace *ws, tiny_float old_rho,
                     tiny_float new_rho);

/* ---- caches ------------------------------------------------------------ */

/* Number of tiny_float of the scratch of tiny_riccati_cache. */
#define TINY_RICCATI_SCRATCH(n, m) (4 * (n) * (n) + 4 * (m) * (n) + (m) * (m) + (m))

/* The Riccati cache of one rho (tinympc.cache.riccati_cache): the recursion from
 * P_N = Qf + rho_x I with stage k's A_k, B_k, f_k, Q_k + rho_x I, R_k + rho_u I, into K
 * (N-1, m, n), C1 (N-1, m, m), Pf (N-1, n) at their stages' places; one backward sweep (at
 * setup, a new linearization on the host, or on the target).  With tol > 0 (a
 * time-invariant problem) the sweep stops at the first stage k_conv > 0 where
 * max |P_k - P_{k+1}| <= tol max(1, max |P_k|): only stages k_conv..N-2 are written, the
 * stages before reuse k_conv's (the exact-tail cache); with tol <= 0 every stage is.
 * P_last (n x n, or NULL) receives the last cost-to-go computed: P_{k_conv}, the converged
 * value when k_conv > 0, else P_0 (P_1 with tol <= 0).  Returns 1 + k_conv, or 0 when some
 * R_k + rho_u I + B_k'P_{k+1}B_k is not positive definite. */
int tiny_riccati_cache(const tiny_model *model, tiny_float rho_x, tiny_float rho_u,
                       tiny_float tol, tiny_float *K, tiny_float *C1, tiny_float *Pf,
                       tiny_float *P_last, tiny_float *scratch);

/* ---- sets and warm start ------------------------------------------------ */

/* Projection of v (dim) onto stage k of sets: z (dim) and the multipliers nu
 * (num_halfspaces; may be NULL when num_halfspaces == 0).  scratch holds
 * TINY_PROJECT_SCRATCH(dim, num_halfspaces) tiny_float.  z must not alias v.
 * Returns TINY_OK or TINY_ERROR_EMPTY_SET. */
int tiny_project(const tiny_sets *sets, int k, const tiny_float *v, tiny_float *z,
                 tiny_float *nu, tiny_float *scratch);
/* Projection of v (dim) onto stage k of the cones, in place (exact: the cones are
 * disjoint, each projected in closed form, tinympc.sets.project_cone). */
void tiny_project_cones(const tiny_cones *cones, int k, tiny_float *v);
/* A halfspace row a (d entries, nonzero) and its right-hand side *h divided by ||a||, the
 * form tiny_sets holds (StageSets): a row whose norm is 1 to rounding is left as it is, so
 * a unit row given again stays what it was. */
void tiny_unit_row(tiny_float *a, tiny_float *h, int d);
/* Largest ||v[I_j]|| - c_j v[a_j] of stage k's cones (0 when inside). */
tiny_float tiny_cone_violation(const tiny_cones *cones, int k, const tiny_float *v);
/* Receding-horizon warm start (Workspace.shift): move z, w, y, g, nu_x, nu_u (and the
 * cones' copies) one stage earlier, repeating the last stage. */
void tiny_shift(const tiny_data *data, tiny_workspace *ws);
/* Cold start (Workspace.reset): zero every iterate and, with ws->polish, forget the last
 * verified active set; rho_index is untouched. */
void tiny_reset(const tiny_data *data, tiny_workspace *ws);

/* ---- polishing (tinympc/polish.py) ------------------------------------- */

/* Numbers of the packed storage of a symmetric n x n matrix: its upper triangle, row by
 * row (the kept cost-to-go P of the polish). */
#define TINY_PACKED(n) ((n) * ((n) + 1) / 2)

/* Number of tiny_float of tiny_polish_workspace.scratch. */
#define TINY_POLISH_SCRATCH(n, m) \
    (4 * (n) * (n) + 4 * (m) * (n) + (m) * (m) + 5 * (n) + 3 * (m))
/* Number of tiny_float of tiny_polish_workspace.recover: the verification's least-squares
 * system of one stage's held input components and active input rows (at most m + pu
 * unknowns: the matrix and its right-hand side), none without input rows. */
#define TINY_POLISH_RECOVERY(m, pu) ((pu) > 0 ? ((m) + (pu)) * ((m) + (pu) + 1) : 0)
/* Number of entries (tiny_mask) of the active masks (tiny_polish_workspace.active). */
#define TINY_POLISH_ACTIVE(n, m, N, px, pu) \
    ((N) * (3 * (n) + (px)) + ((N) - 1) * (3 * (m) + (pu)))

/* The polishing arrays, X(name, type, count) each in order: type tiny_mask (the masks)
 * or tiny_float, count in the dimensions n, m, N, px, pu (identifiers where the list is
 * expanded). This list is the one description of
 * them: the struct below, the Python binding's buffer table (tinympc._core.polish_layout,
 * from which tinympc.workspace.PolishArrays allocates), generated code's static arrays
 * and the C test driver are all expanded from it.
 *   active, active_prev, guess  the active masks (0/1): x_upper, x_lower (N, n),
 *       x_rows (N, px), u_upper, u_lower (N-1, m), u_rows (N-1, pu), then the cones' states
 *       x_cones (N, n), u_cones (N-1, m) (at each cone's axis component: 0 inactive,
 *       TINY_CONE_SURFACE, TINY_CONE_APEX; 0 elsewhere), one after the other;
 *       the masks of the last factorisation; the previous termination check's guess
 *   verified       the masks of the last verified polish, then 1 (0: none, as after
 *                  tiny_reset): warm-start state; a guess equal to them is polished at once
 *   K, C1, Pf      the factorisation of every stage (N-1, m, n), (N-1, m, m), (N-1, n)
 *   P              (N, TINY_PACKED(n)) the cost-to-go P_k, k = 1..N-1 (row 0 unused), each
 *                  packed (its upper triangle): a change of the active set at stage j
 *                  refactors only the stages up to j, and an active set moved one stage
 *                  earlier (a closed loop's) moves the factorisation where its tail repeats
 *                  itself; NULL: every change refactors all stages
 *   lam_x, lam_u   (N, n), (N-1, m) box multipliers (active components only)
 *   eta_x, eta_u   (N, px), (N-1, pu) halfspace multipliers
 *   x, u           (N, n), (N-1, m) the polished point
 *   qt, rt, p, d   the Riccati passes' arrays
 *   x_prev, u_prev (N, n), (N-1, m) the proximal point
 *   mu             (N, n) dynamics duals
 *   cone_x, cone_u (N, n), (N-1, m) the active cones' stationarity terms (Solution.x_cone_dual):
 *                  eta (n, -c) on a surface cone's components (eta >= 0 its multiplier,
 *                  n the unit vector of the linearisation point's v_I), the multiplier
 *                  vector on an apex cone's; with lin_x, lin_u NULL for a problem that
 *                  has no cones (and never gets any: generated code)
 *   lin_x, lin_u   (N, n), (N-1, m) the Newton steps' linearisation point
 *   twin_x, twin_u (N, px), (N-1, pu) each halfspace row's twin (polish.twin_rows: the row
 *                  -g'v <= -h of a pair stating g'v = h; -1 none), set by tiny_polish_twins
 *   scratch        TINY_POLISH_SCRATCH(n, m) */
#define TINY_POLISH_ARRAYS(X) \
    X(active, tiny_mask, TINY_POLISH_ACTIVE(n, m, N, px, pu)) \
    X(active_prev, tiny_mask, TINY_POLISH_ACTIVE(n, m, N, px, pu)) \
    X(guess, tiny_mask, TINY_POLISH_ACTIVE(n, m, N, px, pu)) \
    X(verified, tiny_mask, TINY_POLISH_ACTIVE(n, m, N, px, pu) + 1) \
    X(K, tiny_float, ((N) - 1) * (m) * (n)) \
    X(C1, tiny_float, ((N) - 1) * (m) * (m)) \
    X(Pf, tiny_float, ((N) - 1) * (n)) \
    X(P, tiny_float, (N) * TINY_PACKED(n)) \
    X(lam_x, tiny_float, (N) * (n)) \
    X(lam_u, tiny_float, ((N) - 1) * (m)) \
    X(eta_x, tiny_float, (N) * (px)) \
    X(eta_u, tiny_float, ((N) - 1) * (pu)) \
    X(x, tiny_float, (N) * (n)) \
    X(u, tiny_float, ((N) - 1) * (m)) \
    X(qt, tiny_float, (N) * (n)) \
    X(rt, tiny_float, ((N) - 1) * (m)) \
    X(p, tiny_float, (N) * (n)) \
    X(d, tiny_float, ((N) - 1) * (m)) \
    X(x_prev, tiny_float, (N) * (n)) \
    X(u_prev, tiny_float, ((N) - 1) * (m)) \
    X(mu, tiny_float, (N) * (n)) \
    X(cone_x, tiny_float, (N) * (n)) \
    X(cone_u, tiny_float, ((N) - 1) * (m)) \
    X(lin_x, tiny_float, (N) * (n)) \
    X(lin_u, tiny_float, ((N) - 1) * (m)) \
    X(twin_x, tiny_float, (N) * (px)) \
    X(twin_u, tiny_float, ((N) - 1) * (pu)) \
    X(scratch, tiny_float, TINY_POLISH_SCRATCH(n, m)) \
    X(recover, tiny_float, TINY_POLISH_RECOVERY(m, pu))

#define TINY_POLISH_FIELD(name, type, count) type *name;

/* Polishing arrays, owned by the caller (TINY_POLISH_ARRAYS), the views of the masks into
 * active (set them with tiny_polish_bind_masks) and whether the kept factorisation is
 * valid (set it to 0 when the data change). */
typedef struct tiny_polish_workspace_s {
    TINY_POLISH_ARRAYS(TINY_POLISH_FIELD)
    long active_len;
    tiny_mask *x_upper, *x_lower, *x_rows, *u_upper, *u_lower, *u_rows, *x_cones, *u_cones;
    int factor_valid;
    int factor_curved;   /* the factorisation holds cones' curvature (never reused) */
    int side_free[2];    /* the states' (0) and the inputs' (1) sets constrain nothing (no
                            finite bound, no used halfspace row, no cone): the polish leaves
                            the side out; set by tiny_polish_twins */
    tiny_float side_floor[2];   /* each side's least primal scale: min(1, its largest finite
                                   |bound|), 1 without one (polish.side_floor); set by
                                   tiny_polish_twins */
} tiny_polish_workspace;

/* A cone's state in the masks x_cones, u_cones (polish.CONE_SURFACE, polish.CONE_APEX). */
#define TINY_CONE_SURFACE 1
#define TINY_CONE_APEX 2

/* Point the mask views into pw->active, set active_len and invalidate the factorisation. */
void tiny_polish_bind_masks(tiny_polish_workspace *pw, int n, int m, int N, int px, int pu);

/* Penalty sigma and proximal weight delta of the regularised KKT system, the
 * verification tolerance, refinement steps and repairs of the guess. */
typedef struct {
    tiny_float sigma, delta, tol;
    int refine_iter, repairs;
} tiny_polish_settings;

typedef struct {
    int verified;
    int factorizations;                 /* computed in this call */
    tiny_float primal_residual, dual_residual, sign_violation, grad_scale;
    /* what the verification holds to tol: the largest primal residual relative to its
     * scale (a box entry's max(side_floor, |entry|), a row's and the dynamics' the side's
     * max(side_floor, largest |entry|)); the inputs' largest stationarity residual and
     * box multiplier's wrong sign, each against a bound on its equation's own terms
     * (max(1, colsum|R| max|u_k| + |r|, |c_u|, colsum|B| max|mu_{k+1}|)), held to
     * TINY_POLISH_ENTRY_FACTOR times the tolerance */
    tiny_float primal_relative, dual_relative, sign_relative;
} tiny_polish_info;

/* The halfspace rows' twins into pw->twin_x, twin_u and which sides are free
 * (pw->side_free); tiny_solve and tiny_polish call it: after a change of the sets, before
 * tiny_polish_guess. */
void tiny_polish_twins(const tiny_data *data, tiny_polish_workspace *pw);
/* Guess the active set from the ADMM slacks and duals (OSQP's rule). */
void tiny_polish_guess(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                       tiny_polish_workspace *pw);
/* Polish the ADMM iterate in ws (guess = 1) or on the masks in pw (guess = 0): solve
 * the equality-constrained problem on the active set, verify the KKT conditions,
 * repair and retry up to st->repairs times.  Returns info->verified. */
int tiny_polish(const tiny_data *data, const tiny_workspace *ws, tiny_float rho,
                tiny_polish_workspace *pw, const tiny_polish_settings *st, int guess,
                tiny_polish_info *info);

#ifdef __cplusplus
}
#endif

#endif /* TINYMPC_CORE_H */
