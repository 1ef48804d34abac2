/*
 * Standalone driver of the C core, for sanitizer (ASan/UBSan) runs and timing.
 *
 *   driver IN OUT [REPEAT]
 *
 * IN: a problem dumped by tests/test_c_sanitizers.py (float64 numbers, see
 * read_problem); runs tiny_solve once from the dumped workspace and writes the
 * run statistics and the final workspace to OUT. With REPEAT > 0 it then
 * times REPEAT more solves from the same start and prints ns per iteration.
 * Every array is allocated with exactly its size so that ASan catches any
 * out-of-bounds access of the core.
 */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "tinympc_core.h"

static FILE *in;

static double next(void)
{
    double v;
    if (fread(&v, sizeof v, 1, in) != 1) {
        fprintf(stderr, "driver: input file too short\n");
        exit(2);
    }
    return v;
}

static double *array(long len)
{
    /* malloc(0) may return NULL: allocate one extra guard-free element only when empty */
    double *a = malloc(sizeof(double) * (size_t)(len > 0 ? len : 1));
    long i;
    if (!a) exit(3);
    for (i = 0; i < len; ++i) a[i] = next();
    return a;
}

/* An array the core must write before it reads it: NaN-filled, so a read of an
 * unwritten entry shows in the results. */
static double *unwritten(long len)
{
    double *a = malloc(sizeof(double) * (size_t)(len > 0 ? len : 1));
    long i;
    if (!a) exit(3);
    for (i = 0; i < len; ++i) a[i] = NAN;
    return a;
}

/* The same for a mask (tiny_mask): filled with 0xA5, neither 0/1 nor a cone's state. */
static tiny_mask *unwritten_mask(long len)
{
    tiny_mask *a = malloc((size_t)(len > 0 ? len : 1));
    if (!a) exit(3);
    memset(a, 0xA5, (size_t)(len > 0 ? len : 1));
    return a;
}

/* A polishing array of its type, unwritten. */
#define unwritten_tiny_float unwritten
#define unwritten_tiny_mask unwritten_mask

static double now(void *ctx)
{
    struct timespec ts;
    (void)ctx;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

#define DRIVER_WS_ONE(name, count) +1
#define NWS (0 TINY_WORKSPACE_ARRAYS(DRIVER_WS_ONE))

int main(int argc, char **argv)
{
    tiny_data data;
    tiny_settings st;
    tiny_workspace ws;
    tiny_info info;
    tiny_cache *caches;
    int n, m, N, px, pu, nc, i, rc, repeat;
    long lens[NWS];
    double **ptrs[NWS];
    double *start[NWS];
    FILE *out;
    if (argc < 3) {
        fprintf(stderr, "usage: driver IN OUT [REPEAT]\n");
        return 2;
    }
    repeat = argc > 3 ? atoi(argv[3]) : 0;
    in = fopen(argv[1], "rb");
    if (!in) return 2;
    n = (int)next(); m = (int)next(); N = (int)next();
    px = (int)next(); pu = (int)next(); nc = (int)next();
    /* the settings, the model and the sets in the order of their X-macro lists
     * (tests/c_driver.py writes them in the same lists' order, by name) */
#define DRIVER_SETTING(name, type) st.name = (type)next();
    TINY_SETTINGS_NUMBERS(DRIVER_SETTING)
    st.clock = now; st.clock_ctx = NULL; st.log = NULL; st.log_ctx = NULL;
    data.model.n = n; data.model.m = m; data.model.N = N; data.model.S = 1;
    {
        const int S = 1;   /* the driver's problems are time-invariant */
#define DRIVER_MODEL(name, count) data.model.name = array((long)(count));
        TINY_MODEL_ARRAYS(DRIVER_MODEL)
    }
    if (!getenv("TINY_DRIVER_TRANSPOSES")) {   /* the optional A', B' of tiny_model */
        data.model.At = NULL;
        data.model.Bt = NULL;
    }
    data.x_sets.stages = N; data.x_sets.dim = n; data.x_sets.num_halfspaces = px;
    data.u_sets.stages = N - 1; data.u_sets.dim = m; data.u_sets.num_halfspaces = pu;
    {
        int stages = N, dim = n, p = px;
#define DRIVER_SETS(name, count) data.x_sets.name = array((long)(count));
        TINY_SETS_ARRAYS(DRIVER_SETS)
#undef DRIVER_SETS
        stages = N - 1; dim = m; p = pu;
#define DRIVER_SETS(name, count) data.u_sets.name = array((long)(count));
        TINY_SETS_ARRAYS(DRIVER_SETS)
        (void)stages; (void)dim; (void)p;
    }
    data.x_cones.num_cones = data.u_cones.num_cones = 0;   /* the driver's problems: none */
    data.input_rho_ratio = 1;                              /* and one rho on both sides */
    caches = malloc(sizeof(tiny_cache) * (size_t)nc);
    if (!caches) return 3;
    for (i = 0; i < nc; ++i) {
        caches[i].rho = next();
        caches[i].k_conv = (int)next();
        caches[i].length = N - 1 - caches[i].k_conv;
#define DRIVER_CACHE(name, count) caches[i].name = array((long)caches[i].length * (count));
        TINY_CACHE_ARRAYS(DRIVER_CACHE)
    }
    data.caches = caches;
    data.num_caches = nc;
    {
#define DRIVER_WS_PTR(name, count) &ws.name,
#define DRIVER_WS_COUNT(name, count) (long)(count),
        const int kx = 0, ku = 0;   /* the driver's problems have no cones */
        double **p[NWS] = {TINY_WORKSPACE_ARRAYS(DRIVER_WS_PTR)};
        long l[NWS] = {TINY_WORKSPACE_ARRAYS(DRIVER_WS_COUNT)};
        for (i = 0; i < NWS; ++i) {
            ptrs[i] = p[i];
            lens[i] = l[i];
            *ptrs[i] = array(lens[i]);
        }
    }
    ws.rho_index = (int)next();
    ws.scratch = malloc(sizeof(double) * (size_t)TINY_SCRATCH_SIZE(n, m, px, pu));
    if (!ws.scratch) return 3;
    /* polishing: the flag (its settings are among the settings above); every polish array
     * allocated with exactly its size (tinympc.workspace.PolishArrays) */
    ws.polish = NULL;
    if ((int)next()) {
        static tiny_polish_workspace pw;
#define DRIVER_POLISH_ALLOC(name, type, count) pw.name = unwritten_##type(count);
        TINY_POLISH_ARRAYS(DRIVER_POLISH_ALLOC)
        tiny_polish_bind_masks(&pw, n, m, N, px, pu);
        /* no last verified set (the documented initial state, as after tiny_reset): the
         * dumped solver is a fresh one */
        for (i = 0; i <= pw.active_len; ++i) pw.verified[i] = 0;
        ws.polish = &pw;
    }
    fclose(in);
    for (i = 0; i < NWS; ++i) {
        start[i] = malloc(sizeof(double) * (size_t)(lens[i] > 0 ? lens[i] : 1));
        if (!start[i]) return 3;
        if (lens[i] > 0) memcpy(start[i], *ptrs[i], sizeof(double) * (size_t)lens[i]);
    }
    {
        const int rho0 = ws.rho_index;
        rc = tiny_solve(&data, &st, &ws, &info);
        out = fopen(argv[2], "wb");
        if (!out) return 2;
        {
            double head[8];
            head[0] = rc; head[1] = info.status; head[2] = info.iterations;
            head[3] = info.primal_residual; head[4] = info.dual_residual;
            head[5] = ws.rho_index; head[6] = info.rho_switches; head[7] = info.polished;
            fwrite(head, sizeof(double), 8, out);
        }
        for (i = 0; i < NWS; ++i)
            if (lens[i] > 0) fwrite(*ptrs[i], sizeof(double), (size_t)lens[i], out);
        fclose(out);
        if (repeat > 0) {
            double t0, best = 1e300;
            long iters = 0;
            int r, j;
            for (r = 0; r < repeat; ++r) {
                for (j = 0; j < NWS; ++j)
                    if (lens[j] > 0) memcpy(*ptrs[j], start[j], sizeof(double) * (size_t)lens[j]);
                ws.rho_index = rho0;
                t0 = now(NULL);
                tiny_solve(&data, &st, &ws, &info);
                t0 = (now(NULL) - t0) / info.iterations;
                if (t0 < best) best = t0;
                iters += info.iterations;
            }
            printf("%.1f ns per iteration (best of %d solves, %d iterations each)\n", best * 1e9,
                   repeat, info.iterations);
        }
    }
    return 0;
}
