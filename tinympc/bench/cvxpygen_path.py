"""The generated path (the fourth): CVXPY to C, ``prob.solve(method="TINYMPC_GEN")``.

Each benchmark problem is written in CVXPY as the CVXPY path writes it
(:func:`tinympc.bench.cvxpy_path.cvxpy_problem`, ``x0`` a Parameter);
:func:`tinympc.cvxpy_plugin.generate_code` writes and builds its C project once, outside the
timed loop (the time it takes is ``generate_time`` in the row), and every closed-loop step is

    x0.value = x_t
    prob.solve(method="TINYMPC_GEN")      # the generated module's registered solve

against OSQP's DPP re-solve of the same problem (the CVXPY path's OSQP row, measured again in
this path so that the ratio is of one run), over the same state sequence, at the same
tolerances (``eps_abs = eps_rel = options.eps``; ``max_iter`` as the benchmark's). Rows follow
:func:`tinympc.bench.common.summarize` plus the front-end keys
(:func:`tinympc.bench.common.front_end_times`): ``first_call_time`` is the first
``prob.solve`` after the build, ``engine_time_median`` the generated solve's own time
(``prob.solver_stats.solve_time``: the C call), ``adapter_time_median`` the rest (CVXPY's
``solve(method=)`` dispatch, the parameter vector, writing the values and duals).
``python -m tinympc bench --cvxpygen`` is the same comparison with the standard path beside
it (docs/cvxpy.md).
"""

import os
import tempfile
import time

from . import common
from . import cvxpy_path

PATH = "cvxpygen"


def run_generated(bp, traj, options, workdir):
    """The generated solve of ``bp`` over the closed loop; returns a row (see module doc)."""
    from ..cvxpy_plugin import generate_code
    from ..cvxpy_plugin.codegen import load
    from ..problem import MPCProblem

    eps = getattr(options, "eps", None) or cvxpy_path.EPS
    opts = dict(eps_abs=eps, eps_rel=eps)
    if getattr(options, "max_iter", None):
        opts["max_iter"] = options.max_iter
    prob, x0, u = cvxpy_path.cvxpy_problem(MPCProblem(**bp.data))
    x0.value = traj.x0[0]
    start = time.perf_counter()
    folder = os.path.join(workdir, "gen_" + "".join(c for c in bp.name if c.isalnum()))
    solve = load(generate_code(prob, folder, solver_opts=opts))
    generate_time = time.perf_counter() - start
    prob.register_solve("TINYMPC_GEN", solve)
    times, own, iters, statuses, u0s = cvxpy_path.closed_loop(
        prob, x0, u, traj, lambda: prob.solve(method="TINYMPC_GEN"))
    first_call = times[0]
    sl = slice(1, None) if len(times) > 1 else slice(None)
    row = common.summarize(PATH, bp, traj.restrict(sl), "tinympc", "generated C",
                           times[sl], own[sl], iters[sl], statuses[sl], u0s[sl], "user_limit")
    row["generate_time"] = generate_time
    return common.front_end_times(row, first_call, times[sl], own[sl])


def run_osqp(bp, traj, options):
    row = cvxpy_path.run_solver(bp, traj, "OSQP", options)
    row["path"] = PATH
    return row


def run(options, progress):
    """Benchmark the generated solve and OSQP's DPP re-solve through CVXPY; returns rows
    (two per problem: ``solver`` "tinympc", the generated module, and "osqp")."""
    import tinympc  # noqa: F401  (registers TINYMPC with CVXPY)
    import cvxpy  # noqa: F401

    def summary(bp, rows):
        row_g, row_o = rows
        return (f"{bp.name:12s} prob.solve: generated {row_g['time_median'] * 1e6:8.1f} us "
                f"OSQP {row_o['time_median'] * 1e6:8.1f} us "
                f"(ratio {row_g['time_median'] / row_o['time_median']:.3g}; generated and "
                f"built in {row_g['generate_time']:.1f} s)")

    with tempfile.TemporaryDirectory(prefix="tinympc_bench_gen_") as workdir:
        return common.run_path(PATH, options, progress,
                               [("TINYMPC_GEN", lambda bp, traj: run_generated(bp, traj, options,
                                                                               workdir)),
                                ("OSQP", lambda bp, traj: run_osqp(bp, traj, options))],
                               summary)
