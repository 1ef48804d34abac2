"""CVXPY to C: the generated registered solve against the standard path and OSQP's DPP re-solve.

``python -m tinympc bench --cvxpygen [--full] [--steps S] [--doc docs/cvxpy.md]``

Each benchmark problem (:mod:`tinympc.bench.problems`; by default the quick set: n=4,
n=12, m=8, N=6 and the quadrotor, n=12 m=4 N=20) is written in CVXPY as the CVXPY path
writes it (:func:`tinympc.bench.cvxpy_path.cvxpy_problem`, ``x0`` a Parameter), three
times, and the same closed-loop state sequence (:func:`tinympc.bench.common.trajectory`)
is solved by

- ``gen``: ``prob.solve(method="TINYMPC_GEN")`` after
  :func:`tinympc.cvxpy_plugin.generate_code` (C code built once, outside the loop);
- ``std``: ``prob.solve(solver="TINYMPC")`` (the standard plugin path);
- ``osqp``: ``prob.solve(solver="OSQP")`` (CVXPY's DPP re-solve: parameters applied,
  OSQP updated in place and warm started),

all at eps_abs = eps_rel = 1e-3 (OSQP unpolished, as the benchmark's CVXPY path), each
warm started from its own previous step. Reported: the median and p90 of
``perf_counter`` around ``prob.solve`` (the first call of each is left out, and shown
apart: compilation, detection and setup), the ratio gen / osqp (target <= 0.1 at n=12 m=4
N=20), and the largest difference of the first input ``u[:, 0]`` between gen and std
(results equal to the standard path) and against the benchmark's reference solution. The
machine is shared: compare the ratios of one run.
"""

import os
import sys
import tempfile
import time

import numpy as np

from . import report

#: Marker lines of the table in a document (``--doc``).
DOC_BEGIN = "<!-- bench cvxpygen begin -->"
DOC_END = "<!-- bench cvxpygen end -->"
EPS = 1e-3
METHODS = ("gen", "std", "osqp")


def _solve_call(method):
    """``prob -> prob.solve(...)`` of one method."""
    if method == "gen":
        return lambda prob: prob.solve(method="TINYMPC_GEN")
    if method == "std":
        return lambda prob: prob.solve(solver="TINYMPC", eps_abs=EPS, eps_rel=EPS)
    return lambda prob: prob.solve(solver="OSQP", eps_abs=EPS, eps_rel=EPS, polishing=False)


def _generated_solve(prob, folder):
    """Generate and import the code of ``prob``; returns its ``tinympc_solve``."""
    from ..cvxpy_plugin import generate_code
    from ..cvxpy_plugin.codegen import load

    generate_code(prob, folder, solver_opts=dict(eps_abs=EPS, eps_rel=EPS))
    return load(folder)


def measure(bp, traj, workdir):
    """One problem: ``{method: (times (steps-1,), first call, u0s (steps, m))}`` and the
    generation time (generate_code and the build)."""
    from ..problem import MPCProblem
    from .cvxpy_path import cvxpy_problem

    problem = MPCProblem(**bp.data)
    out = {}
    gen_time = np.nan
    for method in METHODS:
        prob, x0, u = cvxpy_problem(problem)
        x0.value = traj.x0[0]
        if method == "gen":
            start = time.perf_counter()
            solve = _generated_solve(prob, os.path.join(workdir, f"gen_{bp.name.replace('=', '')}"))
            gen_time = time.perf_counter() - start
            prob.register_solve("TINYMPC_GEN", solve)
        call = _solve_call(method)
        steps = len(traj.x0)
        times, u0s = np.zeros(steps), np.full((steps, bp.m), np.nan)
        for t in range(steps):
            x0.value = traj.x0[t]
            start = time.perf_counter()
            call(prob)
            times[t] = time.perf_counter() - start
            if u.value is not None:
                u0s[t] = np.asarray(u.value)[:, 0]
        out[method] = (times[1:], times[0], u0s)
    return out, gen_time


def summarize(bp, traj, res, gen_time):
    gen, std, osqp = (res[k] for k in METHODS)
    med = {k: float(np.median(res[k][0])) for k in METHODS}
    return dict(problem=bp.name, n=bp.n, m=bp.m, N=bp.N, steps=len(traj.x0),
                **{f"{k}_median": med[k] for k in METHODS},
                **{f"{k}_p90": float(np.percentile(res[k][0], 90)) for k in METHODS},
                **{f"{k}_first": res[k][1] for k in METHODS},
                ratio_osqp=med["gen"] / med["osqp"], ratio_std=med["gen"] / med["std"],
                u0_gen_std=float(np.nanmax(np.abs(gen[2] - std[2]))),
                u0_gen_ref=float(np.nanmax(np.abs(gen[2] - traj.u0_ref))),
                unsolved=int(np.sum(np.isnan(gen[2][:, 0]))), generate=gen_time)


def format_table(rows):
    head = ("| problem | n | m | N | steps | gen us (p90) | std us (p90) | OSQP us (p90) "
            "| gen / OSQP | gen / std | first call gen / std / OSQP ms | generate+build s "
            "| max abs u0 gen - std | max abs u0 gen - ref | unsolved |")
    lines = [head, "|" + "---|" * 15]
    for r in rows:
        cells = [r["problem"], str(r["n"]), str(r["m"]), str(r["N"]), str(r["steps"])]
        cells += [f"{r[f'{k}_median'] * 1e6:.1f} ({r[f'{k}_p90'] * 1e6:.1f})" for k in METHODS]
        cells += [f"{r['ratio_osqp']:.3f}", f"{r['ratio_std']:.3f}",
                  " / ".join(f"{r[f'{k}_first'] * 1e3:.1f}" for k in METHODS),
                  f"{r['generate']:.1f}", f"{r['u0_gen_std']:.1e}", f"{r['u0_gen_ref']:.1e}",
                  str(r["unsolved"])]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    import tinympc  # noqa: F401  (registers TINYMPC with CVXPY)

    from .common import trajectory
    from .problems import benchmark_problems

    p = report.sub_parser("python -m tinympc bench --cvxpygen", __doc__, "--cvxpygen", DOC_BEGIN,
                          DOC_END, "docs/cvxpy.md")
    p.add_argument("--full", action="store_true", help="every benchmark problem (default: the "
                                                       "quick set)")
    p.add_argument("--steps", type=int, default=None, help="closed-loop steps (default 40 "
                                                           "quick, 300 full)")
    p.add_argument("--families", default="n,m,N,quadrotor",
                   help="comma-separated families (default n,m,N,quadrotor)")
    p.add_argument("--seed", type=int, default=0)
    options = p.parse_args(argv)
    if options.steps is not None and options.steps < 2:
        p.error("--steps: must be at least 2")
    families = tuple(f for f in options.families.split(",") if f)
    bps = benchmark_problems(quick=not options.full, steps=options.steps, seed=options.seed,
                             families=families)
    rows = []
    with tempfile.TemporaryDirectory(prefix="tinympc_cvxpygen_") as workdir:
        for bp in bps:
            traj = trajectory(bp)
            res, gen_time = measure(bp, traj, workdir)
            rows.append(summarize(bp, traj, res, gen_time))
            print(f"{bp.name}: gen {rows[-1]['gen_median'] * 1e6:.1f} us, OSQP "
                  f"{rows[-1]['osqp_median'] * 1e6:.1f} us, ratio {rows[-1]['ratio_osqp']:.3f}",
                  file=sys.stderr)
    table = format_table(rows)
    print(table)
    if options.doc:
        cmd = "python -m tinympc bench --cvxpygen" + ("" if not argv else " " + " ".join(
            a for a in argv if a != "--cvxpygen"))
        head = (f"Written by `{cmd}` (medians over the closed loop after the first call; "
                "the machine is shared, compare the ratios of one run).\n\n")
        report.update_doc(options.doc, head + table, {}, begin=DOC_BEGIN, end=DOC_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
