"""MCU benchmark: the generated C code on an emulated Cortex-M4F, side by side with OSQP's.

``python -m tinympc.bench.mcu`` (or ``run(options, progress)`` from the benchmark
driver) generates code for each problem, builds it with ``arm-none-eabi-gcc
-mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16``, runs a closed loop
on QEMU's ``mps2-an386`` (``-icount shift=0``: repeatable instruction counts)
and reports

- flash: ``.text + .rodata + .data`` (the initial values of .data live in flash),
- RAM: ``.data + .bss`` plus the stack high-water mark of the run,
- instructions per MPC step (median and max over the closed loop).

OSQP's own code generation (the ``osqp`` package's ``codegen``, single precision,
embedded mode 1 "vectors", no printing/profiling) is compiled with the same
toolchain, architecture and optimisation flags (its sources are not warning-clean,
so without ``-Werror -pedantic``) and driven by the same closed loop. Both solvers
use eps_abs = eps_rel = 1e-3, max_iter 500, warm start; OSQP without polishing and
with its default termination-check interval (25), TinyMPC with its own (1).

Problems are the host benchmark's (:mod:`tinympc.bench.problems`): the paper's Fig. 3
sweeps over n, m and N, the same systems, input boxes and kicks
(:func:`~tinympc.bench.problems.benchmark_problems`), and its quadrotor at the Crazyflie's
500 Hz with N = 15 (:func:`~tinympc.bench.problems.quadrotor_problem`). The closed loop on
the MCU is driven by the solver under test: ``x_1 = x_init + d_0``, then
``x_{t+1} = A x_t + B u_t + f + d_{t+1}`` with the problem's disturbances ``d``.
"""

import json
import os
import statistics
import sys
import tempfile

import numpy as np

from . import common, problems, report

# --------------------------------------------------------------- problems
#: The quadrotor of the MCU benchmark: the host benchmark's at the Crazyflie's rate.
QUADROTOR_DT, QUADROTOR_N = 0.002, 15


def quadrotor_problem(N=QUADROTOR_N, dt=QUADROTOR_DT):
    """The Crazyflie hover problem (:func:`tinympc.models.crazyflie.hover_problem`): n=12, m=4.

    The code-generation tests' problem (with :func:`quadrotor_x0`); the benchmark's loop is
    :func:`tinympc.bench.problems.quadrotor_problem` on the same model.
    """
    from ..models.crazyflie import hover_problem
    return hover_problem(dt=dt, N=N)


def quadrotor_x0():
    """A displaced initial state that saturates the motors for the first steps."""
    x0 = np.zeros(12)
    # 1.5x the first offset: with tinympc.models.crazyflie (Foerster's full inertia) the
    # smaller one left the first input 3e-2 inside the limits.
    x0[0:3] = [0.45, -0.3, 0.375]
    x0[3:6] = [0.075, -0.075, 0.15]
    return x0


def closed_loop(bp):
    """``(x_1, kicks)`` of a :class:`~tinympc.bench.problems.BenchProblem` for the MCU loop,
    which adds ``kicks[t]`` after step t: ``x_1 = x_init + d_0``, ``kicks[t] = d_{t+1}`` (and
    0 after the last step), the host benchmark's disturbances."""
    d = bp.disturbances
    return bp.x_init + d[0], np.vstack([d[1:], np.zeros((1, d.shape[1]))])


# ------------------------------------------------------------ C programs
def _c_floats(values):
    vals = np.ravel(np.asarray(values, dtype=np.float64))
    return ", ".join(repr(float(np.float32(v))) + "f" for v in vals) or "0.0f"


BENCH_MAIN = r"""/* MCU benchmark program: closed loop x <- A x + B u_0 + f + kick_t around a solver. */
#include <string.h>
#include "platform.h"

#define NX @NX@
#define NU @NU@
#define STEPS @STEPS@

int bench_solve(const float *x, float *u, int *iterations, int *status, int *polished);

static const float A[NX * NX] = {@A@};
static const float B[NX * NU] = {@B@};
static const float F[NX] = {@F@};
static const float X0[NX] = {@X0@};
static const float KICK[STEPS * NX] = {@KICKS@};

/* "<tag> <hex of each float>" (bit patterns: exact, no printf with float support) */
static void put_hex(const char *tag, const float *v, int len)
{
    int i;
    platform_puts(tag);
    for (i = 0; i < len; ++i) {
        uint32_t bits;
        memcpy(&bits, &v[i], sizeof bits);
        platform_puts(" ");
        platform_put_hex32(bits);
    }
    platform_puts("\n");
}

int main(void)
{
    float x[NX], xn[NX], u[NU];
    int t, i, j, iters, status, polished;
    platform_init();
    memcpy(x, X0, sizeof x);
    for (t = 0; t < STEPS; ++t) {
        uint64_t t0, t1;
        put_hex("X", x, NX);
        t0 = platform_ticks();
        if (bench_solve(x, u, &iters, &status, &polished) != 0) {
            platform_puts("ERROR solve\n");
            return 1;
        }
        t1 = platform_ticks();
        platform_puts("STEP ");
        platform_put_i32(t);
        platform_puts(" ");
        platform_put_i32(status);
        platform_puts(" ");
        platform_put_i32(iters);
        platform_puts(" ");
        platform_put_u32((uint32_t)(t1 - t0));
        platform_puts(" ");
        platform_put_i32(polished);
        platform_puts("\n");
        put_hex("U", u, NU);
        for (i = 0; i < NX; ++i) {
            float s = F[i] + KICK[t * NX + i];
            for (j = 0; j < NX; ++j) s += A[i * NX + j] * x[j];
            for (j = 0; j < NU; ++j) s += B[i * NU + j] * u[j];
            xn[i] = s;
        }
        memcpy(x, xn, sizeof x);
    }
    platform_puts("STACK ");
    platform_put_u32(platform_stack_used());
    platform_puts("\nDONE\n");
    return 0;
}
"""

TINYMPC_GLUE = r"""/* bench_solve over the generated tinympc solver. */
#include "tinympc_solver.h"

int bench_solve(const float *x, float *u, int *iterations, int *status, int *polished)
{
    int i;
    if (tinympc_set_x0(x) != TINY_OK || tinympc_solve() != TINY_OK) return 1;
    for (i = 0; i < TINYMPC_NU; ++i) u[i] = tinympc_u0()[i];
    *iterations = tinympc_iterations();
    *status = tinympc_status();
    *polished = tinympc_polished();
    return 0;
}
"""

OSQP_GLUE = r"""/* bench_solve over OSQP's generated solver (embedded mode 1, vectors). */
#include "osqp.h"
#include "workspace.h"

#define NX @NX@
#define NU @NU@
#define NCON @NCON@
#define U_OFFSET @UOFF@

static OSQPFloat lower[NCON] = {@L@};
static OSQPFloat upper[NCON] = {@U@};

int bench_solve(const float *x, float *u, int *iterations, int *status, int *polished)
{
    int i;
    *polished = 0;
    /* the first NX constraint rows are x_1 = x0 */
    for (i = 0; i < NX; ++i) lower[i] = upper[i] = x[i];
    if (osqp_update_data_vec(&solver, OSQP_NULL, lower, upper) != 0) return 1;
    if (osqp_solve(&solver) != 0) return 1;
    for (i = 0; i < NU; ++i) u[i] = solver.solution->x[U_OFFSET + i];
    *iterations = (int)solver.info->iter;
    *status = (int)solver.info->status_val;
    return 0;
}
"""

BASELINE_GLUE = r"""/* bench_solve doing nothing: the harness alone (subtracted from the sizes). */
int bench_solve(const float *x, float *u, int *iterations, int *status, int *polished)
{
    int i;
    for (i = 0; i < @NU@; ++i) u[i] = 0.0f * x[0];
    *polished = 0;
    *iterations = 0;
    *status = 1;
    return 0;
}
"""


def _write(path, text):
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)


def _bench_main(problem, x0, kick):
    return (BENCH_MAIN.replace("@NX@", str(problem.n)).replace("@NU@", str(problem.m))
            .replace("@STEPS@", str(len(kick))).replace("@A@", _c_floats(problem.A))
            .replace("@B@", _c_floats(problem.B)).replace("@F@", _c_floats(problem.f))
            .replace("@X0@", _c_floats(x0)).replace("@KICKS@", _c_floats(kick)))


def _measure(folder, sources, warn=None, extra_cflags="", timeout=600.0):
    from ..codegen import mcu
    elf = mcu.build(folder, "cm4", main="bench_main.c", sources=sources, warn=warn,
                    extra_cflags=extra_cflags, build_dir="build")
    lines = mcu.run(elf, "cm4", timeout=timeout)
    steps = mcu.parse_records(lines, "STEP")
    us = mcu.parse_records(lines, "U")
    insns = [int(s[3]) * mcu.INSNS_PER_TICK for s in steps]
    return dict(sizes=mcu.size(elf), stack=int(mcu.parse_records(lines, "STACK")[0][0]),
                insns=insns, iterations=[int(s[2]) for s in steps],
                polished=[int(s[4]) for s in steps],
                statuses=[int(s[1]) for s in steps],
                x=np.array([[mcu.hex_to_float(h) for h in x] for x in mcu.parse_records(lines, "X")]),
                u=np.array([[mcu.hex_to_float(h) for h in u] for u in us]))


def u0_error(problem, res):
    """The largest |u_0 - u_0*| over the loop's steps: each step's first input against the
    stated problem's optimum from the state the program passed (the Python solver in
    float64 at eps 1e-9, a verified polish: the KKT conditions hold to 1e-9; the host
    benchmark checks that solver against Clarabel at 1e-12). ``nan`` if a reference solve
    did not verify."""
    from .. import TinyMPC
    ref = TinyMPC(problem, eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)
    worst = 0.0
    for x, u in zip(res["x"], res["u"]):
        sol = ref.solve(x)
        if not sol.polished:
            return float("nan")
        worst = max(worst, float(np.max(np.abs(sol.u[0] - u))))
    return worst


def _summary(res, base):
    s, b = res["sizes"], base["sizes"]
    flash = s["text"] + s["rodata"]
    return dict(flash=flash, flash_solver=flash - (b["text"] + b["rodata"]),
                data=s["data"], bss=s["bss"], stack=res["stack"],
                ram=s["data"] + s["bss"] + res["stack"],
                ram_solver=(s["data"] + s["bss"] + res["stack"])
                - (b["data"] + b["bss"] + base["stack"]),
                insns_median=float(statistics.median(res["insns"])),
                insns_max=int(max(res["insns"])),
                insns_max_warm=int(max(res["insns"][1:] or res["insns"])),
                iter_median=float(statistics.median(res["iterations"])),
                iter_max=int(max(res["iterations"])), polished=int(sum(res["polished"])))


def _baseline(workdir, problem, x0, kick):
    from ..codegen import mcu
    folder = os.path.join(workdir, "baseline")
    mcu.copy_platform(folder)
    _write(os.path.join(folder, "bench_main.c"), _bench_main(problem, x0, kick))
    _write(os.path.join(folder, "bench_glue.c"), BASELINE_GLUE.replace("@NU@", str(problem.m)))
    return _measure(folder, ["bench_glue.c"])


def measure_tinympc(problem, x0, kick, workdir, settings):
    """Generate, build and run the tinympc solver in the benchmark loop (float32); a
    ``polish`` and ``keep_factorization`` entry of ``settings`` are codegen's (default: on)."""
    from .. import TinyMPC
    folder = os.path.join(workdir, "tinympc")
    settings = dict(settings)
    polish = settings.pop("polish", None)
    keep = settings.pop("keep_factorization", True)
    TinyMPC(problem, **settings).codegen(folder, use_float=True, force=True, polish=polish,
                                         keep_factorization=keep)
    _write(os.path.join(folder, "bench_main.c"), _bench_main(problem, x0, kick))
    _write(os.path.join(folder, "bench_glue.c"), TINYMPC_GLUE)
    srcs = sorted(f for f in os.listdir(folder) if f.startswith("tinympc_") and f.endswith(".c"))
    srcs += ["src/" + f for f in sorted(os.listdir(os.path.join(folder, "src")))
             if f.endswith(".c")]
    return _measure(folder, srcs + ["bench_glue.c"])


def osqp_settings(settings, check_termination=None):
    """OSQP settings matching the tinympc run: tolerances, iteration limit, warm start, no
    polishing; termination checked every ``check_termination`` iterations (None: OSQP's
    default, 25)."""
    eps = settings.get("eps_abs", 1e-3)
    out = dict(eps_abs=eps, eps_rel=settings.get("eps_rel", eps),
               max_iter=settings.get("max_iter", 500), warm_starting=True, polishing=False,
               verbose=False)
    if check_termination is not None:
        out["check_termination"] = int(check_termination)
    return out


def measure_osqp(problem, x0, kick, workdir, settings, check_termination=None):
    """Generate OSQP's code for the same QP (``osqp`` package, ``codegen``, single
    precision, vectors mode), build it with the same toolchain and flags, run it."""
    import osqp
    from ..qp import to_qp
    qp = to_qp(problem, x0)
    P, q, Acon, lower, upper = common.osqp_form(qp)      # rows 0..n-1: x_1 = x0
    big = 1e30                                           # no infinities in generated C data
    lower, upper = np.maximum(lower, -big), np.minimum(upper, big)
    solver = osqp.OSQP()
    solver.setup(P, q, Acon, lower, upper, **osqp_settings(settings, check_termination))
    folder = os.path.join(workdir, "osqp")
    from ..codegen import mcu
    mcu.copy_platform(folder)
    solver.codegen(os.path.join(folder, "osqp"), parameters="vectors", use_float=True,
                   printing_enable=False, profiling_enable=False, force_rewrite=True)
    _write(os.path.join(folder, "bench_main.c"), _bench_main(problem, x0, kick))
    _write(os.path.join(folder, "bench_glue.c"),
           OSQP_GLUE.replace("@NX@", str(problem.n)).replace("@NU@", str(problem.m))
           .replace("@NCON@", str(len(lower))).replace("@UOFF@", str(int(qp.u_index[0, 0])))
           .replace("@L@", _c_floats(lower)).replace("@U@", _c_floats(upper)))
    srcs = ["osqp/workspace.c"] + ["osqp/src/" + f for f in
                                   sorted(os.listdir(os.path.join(folder, "osqp", "src")))
                                   if f.endswith(".c")] + ["bench_glue.c"]
    # OSQP's sources warn under -Wall -Wextra (unused functions and parameters, missing
    # field initialisers): same flags but without -Werror -pedantic (code generation is
    # unaffected by warning flags).
    inc = "-Iosqp -Iosqp/inc/public -Iosqp/inc/private"
    res = _measure(folder, srcs, extra_cflags=inc, warn="-std=c99 -Wall -Wextra -w")
    res["relaxed_warnings"] = True
    return res


# ------------------------------------------------------------------ driver
#: The issue's budgets (quadrotor N=15, float32; RAM ratio at n=16, m=4, N=10).
TARGETS = dict(ram=32 * 1024, flash=64 * 1024, insns_median=200_000, insns_max=336_000,
               ram_ratio=0.2)
#: Memory of the emulated part's flash and RAM regions (mps2-an386: 4 MB each).
MCU_MEMORY = 4 * 1024 * 1024
#: The Crazyflie 2.1's STM32F405: 1 MB flash, 128 kB contiguous SRAM (plus 64 kB CCM).
F405_FLASH, F405_RAM = 1024 * 1024, 128 * 1024


#: Settings of the second quadrotor row: a cycle budget as on the Crazyflie (at most 3
#: iterations; an input box alone cannot be infeasible, so no certificate; no polishing,
#: whose steps that refactor cost up to ~2M instructions, over any such budget).
CAPPED_SETTINGS = dict(max_iter=3, check_infeasibility=False, polish=False)
#: The quadrotor's third row: ADMM on the variables scaled by the cost (Settings.scaling).
SCALED_SETTINGS = dict(scaling="cost")
#: The quadrotor's last two rows: as stated and scaled, without polishing (codegen's
#: polish=False: ADMM alone; polishing is generated by default).
UNPOLISHED_SETTINGS = dict(polish=False)
#: Their settings (OSQP has no row of its own there: its rows do not depend on them).
UNPOLISHED_ROWS = (UNPOLISHED_SETTINGS, dict(SCALED_SETTINGS, **UNPOLISHED_SETTINGS))
#: The quadrotor's row with the RAM-lean polish (codegen's keep_factorization=False: no
#: kept cost-to-go, every change of the active set refactors all stages).
LEAN_SETTINGS = dict(keep_factorization=False)
#: The quadrotor rows without an OSQP row of their own (its rows do not depend on them).
SOLVER_ONLY_ROWS = UNPOLISHED_ROWS + (LEAN_SETTINGS,)


def benchmark_problems(quick=False, families=("quadrotor", "n", "m", "N"), seed=0, steps=40):
    """``[(label, BenchProblem, settings)]`` for the selected families: the host benchmark's
    problems (:func:`tinympc.bench.problems.benchmark_problems`, ``steps`` long), the
    quadrotor at 500 Hz with N = 15, six times (as stated, with :data:`CAPPED_SETTINGS`, with
    :data:`SCALED_SETTINGS`, with :data:`LEAN_SETTINGS`, then as stated and scaled with
    :data:`UNPOLISHED_SETTINGS`)."""
    out = []
    if "quadrotor" in families:
        bp = problems.quadrotor_problem(steps, seed=seed + 12, N=QUADROTOR_N, dt=QUADROTOR_DT)
        out.append(("quadrotor", bp, {}))
        out.append(("quadrotor max_iter=3", bp, dict(CAPPED_SETTINGS)))
        out.append(("quadrotor scaling=cost", bp, dict(SCALED_SETTINGS)))
        out.append(("quadrotor keep_factorization=False", bp, dict(LEAN_SETTINGS)))
        out.append(("quadrotor polish=False", bp, dict(UNPOLISHED_ROWS[0])))
        out.append(("quadrotor scaling=cost polish=False", bp, dict(UNPOLISHED_ROWS[1])))
    sweeps = [f for f in ("n", "m", "N") if f in families]
    if sweeps:
        out += [(bp.name, bp, {}) for bp in
                problems.benchmark_problems(quick=quick, steps=steps, seed=seed, families=sweeps)]
    return out


def run(options=None, progress=None):
    """Run the MCU benchmark; returns one row (dict) per (problem, solver).

    ``options`` may be the host benchmark's parsed options or ``None``; read are
    ``quick``, ``families``, ``steps``, ``seed``, ``eps``, ``max_iter``, ``osqp``
    (False: tinympc only) and ``workdir``. Rows: ``problem, family, sweep_value, n, m, N,
    solver, flash, flash_solver, data, bss, stack, ram, ram_solver, insns_median,
    insns_max, iter_median, iter_max, fits`` (bytes; instructions per MPC step on the
    emulated Cortex-M4F), plus ``error`` when a build or run failed.
    """
    from ..codegen import mcu
    get = lambda name, default: getattr(options, name, default) if options is not None \
        else default  # noqa: E731
    quick = get("quick", False)
    families = tuple(f for f in get("families", ("quadrotor", "n", "m", "N")))
    steps = get("steps", None) or (20 if quick else 40)
    eps = get("eps", 1e-3)
    max_iter = get("max_iter", None) or 500
    with_osqp = get("osqp", True)
    osqp_ct = get("osqp_check_termination", None)
    progress = progress or report.Progress(enabled=not get("quiet", False))
    missing = mcu.missing_tools_message("cm4", "qemu")
    if missing:
        progress.note(f"[mcu] skipped: {missing}")
        return []
    if with_osqp:
        try:
            import osqp  # noqa: F401
        except ImportError:
            progress.note("[mcu] osqp is not installed: tinympc only (pip install osqp)")
            with_osqp = False
    settings = dict(eps_abs=eps, eps_rel=eps, max_iter=max_iter)
    selected = benchmark_problems(quick, families, get("seed", 0), steps)
    rows = []
    progress.begin("mcu", len(selected))
    base_dir = get("workdir", None)
    with tempfile.TemporaryDirectory(prefix="tinympc_mcu_", dir=base_dir) as workdir:
        for name, bp, extra in selected:
            progress.item(name)
            problem, (x0, kick) = bp.make_problem(), closed_loop(bp)
            fam, value = bp.family, bp.sweep_value
            pdir = os.path.join(workdir, name.replace("=", "_").replace(" ", "_"))
            prob_settings = dict(settings, **extra)
            os.makedirs(pdir)
            base = _baseline(pdir, problem, x0, kick)
            solvers = [("tinympc", measure_tinympc)]
            if with_osqp and extra not in SOLVER_ONLY_ROWS:   # OSQP's row: the quadrotor's
                solvers.append(("osqp", measure_osqp))
            summary = []
            for label, fn in solvers:
                row = dict(problem=name, family=fam, sweep_value=value, n=problem.n,
                           m=problem.m, N=problem.N, solver=label, steps=steps)
                try:
                    if label == "osqp":
                        res = fn(problem, x0, kick, pdir, prob_settings, osqp_ct)
                    else:
                        res = fn(problem, x0, kick, pdir, prob_settings)
                except (mcu.BuildError, mcu.RunError) as exc:
                    row["error"] = str(exc).splitlines()[0][:200]
                    row["fits"] = False
                    rows.append(row)
                    summary.append(f"{label}: failed")
                    continue
                row.update(_summary(res, base))
                row["relaxed_warnings"] = bool(res.get("relaxed_warnings", False))
                row["unsolved"] = int(sum(1 for s in res["statuses"] if s != 1))
                row["u0_err"] = u0_error(problem, res)
                row["fits"] = row["flash"] <= MCU_MEMORY and row["ram"] <= MCU_MEMORY
                rows.append(row)
                summary.append(f"{label}: RAM {row['ram'] / 1024:.1f} kB, flash "
                               f"{row['flash'] / 1024:.1f} kB, median "
                               f"{row['insns_median'] / 1e3:.0f}k insns")
            progress.done(f"{name}: " + "; ".join(summary))
    progress.end()
    return rows


def format_table(rows):
    """Markdown table of the rows, then the issue's targets against the measurements."""
    head = ("| problem | solver | RAM (kB) | data+bss | stack | flash (kB) | flash+data | solver RAM | "
            "solver flash | median insns/step | max insns/step | max after step 1 | "
            "median iters | max iters | unsolved | polished | u0 err | fits STM32F405 |")
    lines = [head, "|" + "---|" * 18]
    for r in rows:
        if "error" in r:
            lines.append(f"| {r['problem']} | {r['solver']} | failed: {r['error']} |"
                         + " |" * 15)
            continue
        flag = " (*)" if r.get("relaxed_warnings") else ""
        polished = "-" if r["solver"] == "osqp" else f"{r.get('polished', 0)}/{r['steps']}"
        err = f"{r['u0_err']:.1e}" if "u0_err" in r else "-"
        lines.append(
            f"| {r['problem']} | {r['solver']}{flag} | {r['ram'] / 1024:.1f} | "
            f"{(r['data'] + r['bss']) / 1024:.1f} | {r['stack']} | {r['flash'] / 1024:.1f} | "
            f"{(r['flash'] + r['data']) / 1024:.1f} | "
            f"{r['ram_solver'] / 1024:.1f} | {r['flash_solver'] / 1024:.1f} | "
            f"{r['insns_median'] / 1e3:.1f}k | {r['insns_max'] / 1e3:.1f}k | "
            f"{r['insns_max_warm'] / 1e3:.1f}k | {r['iter_median']:g} | {r['iter_max']} | "
            f"{r['unsolved']}/{r['steps']} | "
            f"{polished} | {err} | "
            f"{'yes' if r['flash'] + r['data'] <= F405_FLASH and r['ram'] <= F405_RAM else 'no'} |")
    lines.append("")
    lines.append("RAM = .data + .bss + stack high-water; flash = .text + .rodata; flash+data "
                 "adds the .data image (initial values, stored in flash too); 'solver' columns subtract the same harness without a "
                 "solver. Instructions per MPC step on QEMU mps2-an386 (-icount shift=0), "
                 "step 1 is a cold start; 'unsolved': steps not solved to tolerance (OSQP: "
                 "max_iter or inaccurate); 'polished': steps answered by a verified polish; "
                 "'u0 err': the largest |u_0 - u_0*| over the steps, u_0* the stated "
                 "problem's optimum from the state the program passed (float64, a verified "
                 "polish at eps 1e-9); 'fits STM32F405': flash + .data <= 1 MB and RAM <= "
                 "128 kB (the Crazyflie's MCU). (*) built without -Werror -pedantic (OSQP's "
                 "sources warn).")
    lines += [""] + targets_summary(rows)
    return "\n".join(lines)


def targets_summary(rows):
    """Lines comparing the measurements with the issue's targets."""
    out = []
    by = {(r["problem"], r["solver"]): r for r in rows if "error" not in r}
    q = by.get(("quadrotor", "tinympc"))
    c = by.get(("quadrotor max_iter=3", "tinympc"))
    s = by.get(("quadrotor scaling=cost", "tinympc"))
    polished = [(label, by.get((label, "tinympc"))) for label in
                ("quadrotor keep_factorization=False", "quadrotor polish=False",
                 "quadrotor scaling=cost polish=False")]
    if q:
        t = TARGETS
        out.append(f"- quadrotor N=15 float32: RAM {q['ram'] / 1024:.1f} kB (target <= 32), "
                   f"flash {q['flash'] / 1024:.1f} kB (<= 64), median "
                   f"{q['insns_median'] / 1e3:.0f}k insns/step (<= {t['insns_median'] // 1000}k), "
                   f"max {q['insns_max'] / 1e3:.0f}k (<= {t['insns_max'] // 1000}k; "
                   f"{q['insns_max_warm'] / 1e3:.0f}k after the cold first step)")
    if c:
        out.append(f"- quadrotor with max_iter=3, no infeasibility check: median "
                   f"{c['insns_median'] / 1e3:.0f}k, max {c['insns_max'] / 1e3:.0f}k insns/step "
                   f"({c['unsolved']}/{c['steps']} steps stopped at max_iter)")
    if s:
        t = TARGETS
        out.append(f"- quadrotor with scaling='cost': median {s['insns_median'] / 1e3:.0f}k "
                   f"(<= {t['insns_median'] // 1000}k), max {s['insns_max'] / 1e3:.0f}k insns/step "
                   f"(<= {t['insns_max'] // 1000}k; {s['insns_max_warm'] / 1e3:.0f}k after the "
                   f"cold first step), iterations median {s['iter_median']:g}, max "
                   f"{s['iter_max']:g}, {s['unsolved']}/{s['steps']} steps not solved")
    for label, p in polished:
        if p:
            t = TARGETS
            out.append(f"- {label}: median {p['insns_median'] / 1e3:.0f}k "
                       f"(<= {t['insns_median'] // 1000}k), max {p['insns_max'] / 1e3:.0f}k "
                       f"insns/step (<= {t['insns_max'] // 1000}k; "
                       f"{p['insns_max_warm'] / 1e3:.0f}k after the cold first step), RAM "
                       f"{p['ram'] / 1024:.1f} kB (<= 32), iterations median "
                       f"{p['iter_median']:g}, max {p['iter_max']:g}, "
                       f"{p.get('polished', 0)}/{p['steps']} steps polished, "
                       f"{p['unsolved']}/{p['steps']} not solved")
    a, b = by.get(("n=16", "tinympc")), by.get(("n=16", "osqp"))
    if a and b:
        out.append(f"- n=16, m=4, N=10: RAM {a['ram'] / 1024:.1f} kB vs OSQP "
                   f"{b['ram'] / 1024:.1f} kB, ratio {a['ram'] / b['ram']:.2f} (target <= 0.2); "
                   f"solver-only {a['ram_solver'] / 1024:.1f} vs {b['ram_solver'] / 1024:.1f} kB, "
                   f"ratio {a['ram_solver'] / max(b['ram_solver'], 1):.2f}")
    return out


#: Marker lines of the table in a document (``--doc``).
DOC_BEGIN = "<!-- bench mcu results begin -->"
DOC_END = "<!-- bench mcu results end -->"


def main(argv=None):
    """``python -m tinympc.bench.mcu [--quick] [--no-osqp] [--steps S] [--out DIR] [--doc F]``."""
    p = report.sub_parser("python -m tinympc bench --mcu", __doc__, "--mcu", DOC_BEGIN, DOC_END,
                          "docs/codegen.md")
    p.add_argument("--quick", action="store_true", help="the quadrotor and a few sweep points")
    p.add_argument("--no-osqp", dest="osqp", action="store_false", help="tinympc only")
    p.add_argument("--families", default="quadrotor,n,m,N",
                   help="comma-separated: quadrotor, n, m, N")
    p.add_argument("--steps", type=int, default=None, help="closed-loop steps (default 40)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--eps", type=float, default=1e-3, help="eps_abs = eps_rel (default 1e-3)")
    p.add_argument("--max-iter", dest="max_iter", type=int, default=None,
                   help="max_iter of both solvers (default 500)")
    p.add_argument("--osqp-check-termination", dest="osqp_check_termination", type=int,
                   default=None, help="OSQP's check_termination (default: OSQP's, 25)")
    p.add_argument("--out", default="bench_results", help="folder for mcu.md and mcu.json")
    p.add_argument("--quiet", action="store_true")
    options = p.parse_args(argv)
    options.families = tuple(s.strip() for s in options.families.split(",") if s.strip())
    bad = [f for f in options.families if f not in ("quadrotor", "n", "m", "N")]
    if bad:
        p.error(f"--families: unknown {', '.join(bad)}")
    if options.steps is not None and options.steps < 1:
        p.error("--steps: must be at least 1")
    rows = run(options)
    if not rows:
        return 1
    table = format_table(rows)
    print(table)
    os.makedirs(options.out, exist_ok=True)
    with open(os.path.join(options.out, "mcu.md"), "w", encoding="utf-8") as fh:
        fh.write(table + "\n")
    with open(os.path.join(options.out, "mcu.json"), "w", encoding="utf-8") as fh:
        json.dump(rows, fh, indent=1)
    if options.doc:
        settings = (f"Written by `python -m tinympc bench --mcu --doc` "
                    f"({len(rows) // (2 if options.osqp else 1)} problems, "
                    f"{rows[0]['steps']}-step closed loops, eps {options.eps:g}).\n\n")
        report.update_doc(options.doc, settings + table, {}, begin=DOC_BEGIN, end=DOC_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
