/* Example program of a tinympc generated solver: a closed loop on the model.
 *
 * From the initial state below, for TINYMPC_EXAMPLE_STEPS steps: set x0, solve,
 * apply u_0 to the model x <- A x + B u_0 + f. Each step prints
 *     STEP <step> <status> <iterations> <ticks>
 *     X <x0 as hex bit patterns>
 *     U <u_0 as hex bit patterns>
 * (bit patterns are exact and need no printf with float support), and at the end
 *     STACK <bytes of stack used>  and  DONE.
 * On the MCU a tick is platform_ticks_per_unit() instructions under QEMU -icount
 * shift=0; on the host it is 1 / platform_ticks_per_unit() seconds. */
#include <string.h>

#include "platform.h"
#include "tinympc_solver.h"

#define TINYMPC_EXAMPLE_STEPS @STEPS@

static const tiny_float example_x0[TINYMPC_NX] = {@X0@};

#if TINYMPC_TIME_LIMIT
double tinympc_clock(void *ctx)
{
    (void)ctx;
    return platform_seconds();
}
#endif

static void put_values(const char *tag, const tiny_float *v, int count)
{
    int i;
    platform_puts(tag);
    for (i = 0; i < count; ++i) {
        platform_puts(" ");
#ifdef TINY_USE_FLOAT
        {
            uint32_t bits;
            memcpy(&bits, &v[i], sizeof bits);
            platform_put_hex32(bits);
        }
#else
        {
            uint64_t bits;
            memcpy(&bits, &v[i], sizeof bits);
            platform_put_hex64(bits);
        }
#endif
    }
    platform_puts("\n");
}

int main(void)
{
    tiny_float x[TINYMPC_NX], xn[TINYMPC_NX];
    const tiny_model *model = &tinympc_data.model;
    int step, i, j, ret;
    platform_init();
    memcpy(x, example_x0, sizeof x);
    for (step = 0; step < TINYMPC_EXAMPLE_STEPS; ++step) {
        uint64_t t0, t1;
        const tiny_float *u0;
        if (tinympc_set_x0(x) != TINY_OK) {
            platform_puts("ERROR set_x0\n");
            return 1;
        }
        t0 = platform_ticks();
        ret = tinympc_solve();
        t1 = platform_ticks();
        if (ret != TINY_OK) {
            platform_puts("ERROR solve ");
            platform_put_i32(ret);
            platform_puts("\n");
            return 1;
        }
        u0 = tinympc_u0();
        platform_puts("STEP ");
        platform_put_i32(step);
        platform_puts(" ");
        platform_put_i32(tinympc_status());
        platform_puts(" ");
        platform_put_i32(tinympc_iterations());
        platform_puts(" ");
        platform_put_u32((uint32_t)(t1 - t0));
        platform_puts(" ");
        platform_put_i32(tinympc_polished());
        platform_puts("\n");
        put_values("X", x, TINYMPC_NX);
        put_values("U", u0, TINYMPC_NU);
        /* the plant: the model's first stage (x_1 -> x_2 when the model is time-varying) */
        for (i = 0; i < TINYMPC_NX; ++i) {
            tiny_float s = model->f[i];
            for (j = 0; j < TINYMPC_NX; ++j) {
                s += model->A[i * TINYMPC_NX + j] * x[j];
            }
            for (j = 0; j < TINYMPC_NU; ++j) {
                s += model->B[i * TINYMPC_NU + j] * u0[j];
            }
            xn[i] = s;
        }
        memcpy(x, xn, sizeof x);
    }
    platform_puts("STACK ");
    platform_put_u32(platform_stack_used());
    platform_puts("\nDONE\n");
    return 0;
}
