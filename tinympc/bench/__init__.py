"""Benchmark: TinyMPC against OSQP on closed-loop MPC, as in the TinyMPC paper's Fig. 3.

``python -m tinympc bench [--quick] [--out DIR] [--path native,qpsolvers,cvxpy] ...`` or, as
a library, ``rows = tinympc.bench.run(tinympc.bench.parse_args(["--quick"]))``.

Problems (:mod:`tinympc.bench.problems`): random controllable marginally stable LTI
systems in the paper's three sweeps (n, m, N) and a Crazyflie-like quadrotor hover
(n = 12, m = 4, N = 20), each with a closed-loop scenario whose kicks saturate the
input box. All solvers solve the same sequence of stated QPs, the one of a closed loop
driven by a high-accuracy reference (:mod:`tinympc.bench.common`), at
eps_abs = eps_rel = 1e-3, warm started.

Paths
-----
A *path* is a way of calling the solvers, in module ``tinympc.bench.<name>`` (or
``<name>_path``) exposing ``run(options, progress) -> list[dict]``:

- ``native`` (:mod:`tinympc.bench.native`): TinyMPC's and OSQP's own Python APIs;
- ``qpsolvers`` (``tinympc.bench.qpsolvers_path``) and ``cvxpy``
  (``tinympc.bench.cvxpy_path``): through those front ends (other modules; a path whose
  module is missing is skipped with a message).

A path gets the parsed ``options`` (see :func:`parse_args`; ``steps``, ``eps``,
``max_iter``, ``repeat`` are concrete numbers) and a :class:`~tinympc.bench.report.Progress`
(also callable with a status text), should build its problems with
:func:`tinympc.bench.problems.benchmark_problems` and its state sequences and reference
with :func:`tinympc.bench.common.trajectory`, and makes its rows with
:func:`tinympc.bench.common.summarize`. Rows without the schema's keys are left out of the
table (see :func:`run`).

Row schema
----------
One dict per (path, problem, solver), keys :data:`tinympc.bench.common.ROW_KEYS`:

``path`` (str)
    The path's name (``"native"``, ``"qpsolvers"``, ``"cvxpy"``, ``"cvxpygen"``).
``problem`` (str), ``family`` (str), ``sweep_value`` (int or None)
    Problem label (``"n=12"``, ``"quadrotor"``), its sweep (``"n"``, ``"m"``, ``"N"``,
    ``"quadrotor"``) and the swept value.
``n``, ``m``, ``N``, ``steps`` (int)
    Dimensions (N = knot points) and closed-loop length.
``solver`` (str)
    ``"tinympc"``, ``"osqp"`` (unpolished), and on the native path ``"osqp-polished"``,
    ``"daqp"``, ``"piqp"``, ``"proxqp"``: the ratio columns divide TinyMPC's times by
    each other solver's within (path, problem).
``engine`` (str)
    TinyMPC's engine (``solver._engine.__name__`` without the package, e.g.
    ``"numpy_engine"``, ``"c_engine"``) or the peer's package and version.
``time_median``, ``time_p99``, ``time_max`` (float, seconds)
    ``perf_counter`` around the user's call(s) of a step, over the closed loop (a step's
    time is its minimum over ``--repeat`` runs of the same deterministic sequence).
``own_time_median`` (float, seconds)
    The solver's own reported solve time (OSQP ``info.solve_time``; TinyMPC
    ``Solution.solve_time``), NaN if the path has none.
``iter_median`` (float), ``iter_max`` (int)
    Iterations per step.
``time_per_iter``, ``own_time_per_iter`` (float, seconds)
    Total time / total iterations over the closed loop (wall-clock time of the user's
    call; the solver's own solve time).
``fit_time_per_iter``, ``fit_time_per_call`` (float, seconds)
    Least-squares fit of a step's time against its iterations, ``time = per_call +
    per_iter * iterations``: the marginal cost of an iteration and the fixed cost of a call.
``max_iter_hits``, ``unsolved`` (int)
    Steps that hit the iteration limit; steps whose status is not solved.
``u0_err_median``, ``u0_err_p99``, ``u0_err_max`` (float)
    ``max_i |u0_i - u0_ref,i|`` of the first input against the reference, over the steps.
``active_share`` (float)
    Share of steps whose reference solution has an active input bound.
``reference`` (str)
    The reference solver (``"clarabel"`` or ``"osqp-1e-9"``).
``step_times`` (list of float, seconds), ``step_iters`` (list of int)
    The time and iterations of every step of the closed loop.
"""

import argparse
import importlib
import os
import sys
import time

from . import common, problems, report

PATHS = ("native", "qpsolvers", "cvxpy", "cvxpygen")


def parse_args(argv=None):
    """Parse the benchmark's command line (``python -m tinympc bench --help``)."""
    p = argparse.ArgumentParser(prog="python -m tinympc bench",
                                description="Benchmark TinyMPC against OSQP on closed-loop MPC "
                                            "(the TinyMPC paper's Fig. 3 sweeps and a quadrotor).")
    p.add_argument("--mcu", action="store_true",
                   help="the microcontroller benchmark instead: the generated C code on an "
                        "emulated Cortex-M4F against OSQP's (its options: bench --mcu --help)")
    p.add_argument("--batch", action="store_true",
                   help="the batch benchmark instead: solve_batch on threads and Dask against a "
                        "Python loop of solves (its options: bench --batch --help)")
    p.add_argument("--ltv", action="store_true",
                   help="time-varying problems in the C core: per-iteration cost against LTI, "
                        "setup, cache memory and update() of a new linearization (its "
                        "options: bench --ltv --help)")
    p.add_argument("--cones", action="store_true",
                   help="second-order cone problems (the rocket) against Clarabel and SCS "
                        "(its options: bench --cones --help)")
    p.add_argument("--cvxpygen", action="store_true",
                   help="CVXPY to C: the generated module's registered solve against CVXPYgen's "
                        "OSQP and the standard paths (its options: bench --cvxpygen --help)")
    p.add_argument("--quick", action="store_true", help="a few small problems, short loops")
    p.add_argument("--out", default="bench_results", help="output folder (table, plots, JSON)")
    p.add_argument("--path", default="native",
                   help="comma-separated paths: native, qpsolvers, cvxpy, cvxpygen (the "
                        "generated module of generate_code; default: native)")
    p.add_argument("--families", default="n,m,N,quadrotor",
                   help="comma-separated problem families: n, m, N, quadrotor")
    p.add_argument("--steps", type=int, default=None,
                   help="closed-loop steps per problem (default 300, 40 with --quick)")
    p.add_argument("--seed", type=int, default=0, help="base seed of the random problems")
    p.add_argument("--reference", choices=("clarabel", "osqp"), default="clarabel",
                   help="high-accuracy reference solver (default clarabel)")
    p.add_argument("--eps", type=float, default=common.EPS,
                   help="eps_abs = eps_rel of both solvers (default 1e-3)")
    p.add_argument("--repeat", type=int, default=None,
                   help="run each closed loop this many times and keep each step's minimum "
                        "time (default 3, 1 with --quick)")
    p.add_argument("--engine", choices=("auto", "c", "numpy"), default=None,
                   help="TinyMPC engine (default: the solver's default)")
    p.add_argument("--no-polish", dest="polishing", action="store_false",
                   help="TinyMPC with polishing=False (default: polished, the solver's default)")
    p.add_argument("--max-iter", dest="max_iter", type=int, default=None,
                   help="TinyMPC max_iter (default: the solver's default)")
    p.add_argument("--osqp-check-termination", dest="osqp_check_termination", type=int,
                   default=None, help="OSQP's check_termination (default: OSQP's own, 25 in "
                                      "OSQP 1.x); 1 checks every iteration like TinyMPC")
    p.add_argument("--doc", default=None,
                   help="also write the results into this markdown file, between the lines "
                        "'<!-- bench results begin -->' and '<!-- bench results end -->' "
                        "(e.g. docs/benchmarks.md)")
    p.add_argument("--no-plots", dest="plots", action="store_false", help="skip the PNG plots")
    p.add_argument("--quiet", action="store_true", help="no progress display")
    options = p.parse_args(argv)
    options.paths = tuple(s.strip() for s in options.path.split(",") if s.strip())
    bad = [s for s in options.paths if s not in PATHS]
    if bad:
        p.error(f"--path: unknown path(s) {', '.join(bad)}; choose from {', '.join(PATHS)}")
    options.families = tuple(s.strip() for s in options.families.split(",") if s.strip())
    bad = [s for s in options.families if s not in ("n", "m", "N", "quadrotor")]
    if bad:
        p.error(f"--families: unknown family {', '.join(bad)}; choose from n, m, N, quadrotor")
    if options.steps is None:
        options.steps = 40 if options.quick else 300
    if options.steps < 1:
        p.error("--steps: must be at least 1")
    if options.max_iter is None:
        from ..settings import Settings
        options.max_iter = Settings().max_iter
    if options.max_iter < 1:
        p.error("--max-iter: must be at least 1")
    if options.repeat is None:
        options.repeat = 1 if options.quick else 3
    if options.repeat < 1:
        p.error("--repeat: must be at least 1")
    if not options.eps > 0:
        p.error("--eps: must be positive")
    return options


def load_path(name):
    """``(module, None)`` of a path, or ``(None, reason)`` when it cannot be loaded.

    The module is ``tinympc.bench.<name>`` or ``tinympc.bench.<name>_path``; it is skipped
    when neither exists or when it needs a package that is not installed.
    """
    for mod in (f"{__name__}.{name}", f"{__name__}.{name}_path"):
        try:
            module = importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name == mod:
                continue
            return None, f"module {mod} needs {exc.name}, which is not installed"
        if hasattr(module, "run"):
            return module, None
    return None, f"module {__name__}.{name}_path is not available"


def run(options, progress=None):
    """Run the selected paths and return their rows (see the row schema above).

    A path that is not installed is skipped; a path that raises, or returns rows without
    the schema's keys, is reported on the progress display and its rows are left out of
    the table (rows without the keys are kept in ``options.other_rows`` and in the JSON).
    What happened to each path is recorded in ``options.path_status`` (name -> text).
    """
    progress = progress or report.Progress(enabled=not getattr(options, "quiet", False))
    rows, other = [], []
    status = {}
    for name in options.paths:
        module, reason = load_path(name)
        if module is None:
            status[name] = f"skipped: {reason}"
            progress.note(f"[{name}] {status[name]}")
            continue
        try:
            got = module.run(options, progress)
        except Exception as exc:  # noqa: BLE001 (one broken path must not lose the others)
            status[name] = f"failed: {type(exc).__name__}: {exc}"
            progress.note(f"[{name}] {status[name]}")
            continue
        bad = [r for r in got if set(common.ROW_KEYS) - set(r)]
        if bad:
            missing = sorted(set().union(*(set(common.ROW_KEYS) - set(r) for r in bad)))
            status[name] = (f"left out: {len(bad)} of {len(got)} rows lack the row schema's keys "
                            f"({', '.join(missing)})")
            progress.note(f"[{name}] {status[name]}")
            other += bad
            got = [r for r in got if r not in bad]
        else:
            status[name] = f"ran: {len(got)} rows"
        rows += got
    options.path_status = status
    options.other_rows = other
    return rows


def write_outputs(rows, options, elapsed=None):
    """Write results.md, results.json and the plots to ``options.out``; returns file names."""
    os.makedirs(options.out, exist_ok=True)
    info = common.machine_info()
    info["import_time"] = common.import_time()
    engines = {r["engine"] for r in rows if r["solver"] == "tinympc"}
    files = {}
    md = ["# TinyMPC vs OSQP, DAQP, PIQP, ProxQP: benchmark results", "",
          report.machine_markdown(info, engines, getattr(options, "load_start", None)),
          *([f"Quadrotor model: {problems.quadrotor_model()['source']}", ""]
            if any(r["family"] == "quadrotor" for r in rows) else []),
          *([f"Paths: " + "; ".join(f"{k} {v}" for k, v in options.path_status.items()), ""]
            if getattr(options, "path_status", None) else []),
          *([f"Notes: " + "; ".join(options.notes), ""] if getattr(options, "notes", None)
            else []),
          f"Run: `{getattr(options, 'command_line', 'python -m tinympc bench')}`"
          + (f", {elapsed:.0f} s" if elapsed is not None else ""), "",
          "Times per MPC step (perf_counter around the user's call; each step's minimum over "
          f"{getattr(options, 'repeat', 1)} run(s) of the sequence), "
          f"eps_abs = eps_rel = {getattr(options, 'eps', common.EPS):g} (ProxQP: eps_abs, its "
          "eps_rel 0; DAQP, an exact active-set method: its own tolerances), warm started "
          "where the API does it (TinyMPC, OSQP, DAQP's working set; PIQP and ProxQP start "
          "from their defaults); `TinyMPC/solver med` and `p99` "
          "(on each peer's line) are TinyMPC's median and p99 time over that solver's, "
          "measured in this run; not solved: steps whose status is not solved; "
          "u0 err is max_i |u0_i - u0_ref,i| against the reference "
          f"({', '.join(sorted({r['reference'] for r in rows})) or 'n/a'}); "
          "active: share of steps with an active input bound.", "",
          report.markdown_table(rows), "",
          *(["Front-end paths: the first call of a closed loop (for TinyMPC: CVXPY's "
             "compilation or the qpsolvers structure detection, plus setup), left out of the "
             "per-step statistics above; engine = the solver's own solve time, adapter = "
             "median of (time - engine time) per call; setups = solvers the CVXPY plugin "
             "built over the loop.", "", report.extras_markdown(rows)]
            if report.extras_markdown(rows) else []),
          "## Targets (issue 3)", "",
          report.targets_markdown(rows),
          "## Targets (issue 10)", "",
          report.targets_issue10_markdown(rows, polished=getattr(options, "polishing", True))
          or "- no native rows in this run\n"]
    files["table"] = os.path.join(options.out, "results.md")
    with open(files["table"], "w") as fh:
        fh.write("\n".join(md))
    files["json"] = report.write_json(rows, info, os.path.join(options.out, "results.json"),
                                      other_rows=getattr(options, "other_rows", None))
    if getattr(options, "plots", True):
        for path in sorted({r["path"] for r in rows}):
            suffix = "" if path == "native" else f"_{path}"
            f1 = report.plot_sweeps(rows, os.path.join(options.out, f"sweeps{suffix}.png"), path)
            f2 = report.plot_per_iteration(rows, os.path.join(options.out,
                                                              f"per_iteration{suffix}.png"), path)
            f3 = report.plot_closed_loop(rows, os.path.join(options.out,
                                                            f"quadrotor{suffix}.png"), path)
            f4 = report.plot_accuracy(rows, os.path.join(options.out, f"accuracy{suffix}.png"),
                                      path)
            for key, f in ((f"sweeps{suffix}", f1), (f"per_iteration{suffix}", f2),
                           (f"quadrotor{suffix}", f3), (f"accuracy{suffix}", f4)):
                if f:
                    files[key] = f
    if getattr(options, "doc", None):
        files["doc"] = report.update_doc(options.doc, "\n".join(md[2:]), files)
    return files


#: The benchmarks of their own, by flag: each module's ``main(argv)`` takes the command line.
SUB_BENCHMARKS = {"--mcu": "mcu", "--batch": "batch", "--ltv": "ltv", "--cones": "cones",
                  "--cvxpygen": "cvxpygen"}


def main(argv=None):
    """Command-line entry point of ``python -m tinympc bench`` (``--mcu``, ``--batch``,
    ``--ltv``, ``--cones``, ``--cvxpygen``: the modules of :data:`SUB_BENCHMARKS`)."""
    import importlib

    args = sys.argv[1:] if argv is None else argv
    for flag, module in SUB_BENCHMARKS.items():
        if flag in args:
            return importlib.import_module(f".{module}", __name__).main(argv)
    options = parse_args(argv)
    options.command_line = "python -m tinympc bench" + ("" if not argv else " " + " ".join(argv))
    try:
        options.load_start = " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        options.load_start = None
    progress = report.Progress(enabled=not options.quiet)
    start = time.perf_counter()
    rows = run(options, progress)
    if not rows:
        progress.note("no results (no path ran)")
        return 1
    files = write_outputs(rows, options, time.perf_counter() - start)
    print(report.markdown_table(rows))
    for key, f in files.items():
        print(f"{key}: {f}")
    failed = [k for k, v in getattr(options, "path_status", {}).items() if not v.startswith("ran")]
    return 1 if failed else 0
