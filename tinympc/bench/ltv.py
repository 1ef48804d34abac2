"""Benchmark of time-varying (LTV) problems: what per-stage data cost in the C core.

``python -m tinympc bench --ltv [--quick] [--repeat R] [--doc docs/ltv.md]``

For each size (n, m, N) it builds a random LTI problem (:func:`tinympc.bench.problems.
random_system`, Q = I, R = 0.1 I, an explicit Qf, input box) and an LTV one whose A_k,
B_k, f_k drift along the horizon around the same system, and measures in the C core:

- the time per ADMM iteration of both (a solve of exactly ``iters`` iterations: zero
  tolerances, no polishing, no rho adaptation, one termination check at the end; the
  minimum over ``repeat`` runs), and their ratio (target <= 1.3);
- ``setup_time`` and ``cache_bytes`` of both;
- ``update(A=, B=, f=)`` of a new linearization: the whole call and its cache rebuild
  (``solver.update_time``, one backward Riccati sweep per rho of the ladder), per rho, in
  LTV iterations (target <= 20 at n=12, m=4, N=20).

Times are medians of a noisy shared machine's minima: compare the ratios, measured in the
same run, not the absolute numbers.
"""

import sys
import time

import numpy as np

from .. import MPCProblem, TinyMPC
from . import report
from .problems import random_system

SIZES = ((12, 4, 20), (4, 2, 30), (24, 8, 20), (12, 4, 50))
QUICK_SIZES = ((12, 4, 20),)

#: Marker lines of the table in a document (``--doc``).
DOC_BEGIN = "<!-- bench ltv results begin -->"
DOC_END = "<!-- bench ltv results end -->"


def problems(n, m, N, seed=0):
    """``(lti, ltv, (A, B, f))``: the LTI problem, the LTV one and a second linearization."""
    rng = np.random.default_rng(seed + 1000 * n + 10 * m + N)
    A, B = random_system(n, m, rng)
    kw = dict(Qf=10.0 * np.eye(n), u_min=-1.0, u_max=1.0)
    lti = MPCProblem(A, B, np.eye(n), 0.1 * np.eye(m), N, **kw)

    def linearization():
        dA = 0.02 * rng.standard_normal((N - 1, n, n))
        dB = 0.1 * rng.standard_normal((N - 1, n, m)) / np.sqrt(n)
        return A + dA, B + dB, 0.01 * rng.standard_normal((N - 1, n))

    Ak, Bk, fk = linearization()
    ltv = MPCProblem(Ak, Bk, np.eye(n), 0.1 * np.eye(m), N, f=fk, **kw)
    return lti, ltv, linearization()


def _fixed_iterations_solver(problem, iters):
    return TinyMPC(problem, engine="c", max_iter=iters, eps_abs=0.0, eps_rel=0.0,
                   polishing=False, adaptive_rho=False, check_termination=iters,
                   check_infeasibility=False, warm_start=False)


def time_per_iteration(problem, iters, repeat, x0):
    """Minimum over ``repeat`` solves of exactly ``iters`` iterations, per iteration."""
    solver = _fixed_iterations_solver(problem, iters)
    best = np.inf
    for _ in range(repeat):
        sol = solver.solve(x0)
        assert sol.iterations == iters
        best = min(best, sol.solve_time / iters)
    return best


def measure(n, m, N, iters=200, repeat=30, seed=0):
    """One row of the table (times in seconds)."""
    lti, ltv, (A2, B2, f2) = problems(n, m, N, seed)
    x0 = np.random.default_rng(seed).uniform(-1.0, 1.0, n)
    # Interleaved, so that a change of the machine's load hits both alike.
    t_lti, t_ltv = [], []
    for _ in range(3):
        t_lti.append(time_per_iteration(lti, iters, repeat, x0))
        t_ltv.append(time_per_iteration(ltv, iters, repeat, x0))
    it_lti, it_ltv = min(t_lti), min(t_ltv)
    s_lti, s_ltv = TinyMPC(lti, engine="c"), TinyMPC(ltv, engine="c")
    new, old = (A2, B2, f2), (ltv.A, ltv.B, ltv.f)
    calls, rebuilds = [], []
    for i in range(repeat):
        A, B, f = new if i % 2 == 0 else old
        start = time.perf_counter()
        s_ltv.update(A=A, B=B, f=f)
        calls.append(time.perf_counter() - start)
        rebuilds.append(s_ltv.update_time)
    rungs = len(s_ltv.caches)
    rebuild = float(np.median(rebuilds))
    return dict(n=n, m=m, N=N, iter_lti=it_lti, iter_ltv=it_ltv, iter_ratio=it_ltv / it_lti,
                setup_lti=s_lti.setup_time, setup_ltv=s_ltv.setup_time,
                bytes_lti=s_lti.cache_bytes, bytes_ltv=s_ltv.cache_bytes, rungs=rungs,
                update_call=float(np.median(calls)), update_rebuild=rebuild,
                rebuild_per_rho=rebuild / rungs,
                rebuild_per_rho_iters=rebuild / rungs / it_ltv,
                update_call_iters=float(np.median(calls)) / it_ltv)


def format_table(rows):
    us = lambda t: f"{1e6 * t:.2f}"  # noqa: E731
    lines = ["| n | m | N | LTI us/iter | LTV us/iter | LTV/LTI | setup LTI / LTV ms | "
             "cache LTI / LTV kB | update() us | rebuild us (rungs) | rebuild per rho "
             "(LTV iters) | update() (LTV iters) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['n']} | {r['m']} | {r['N']} | {us(r['iter_lti'])} | {us(r['iter_ltv'])} | "
            f"{r['iter_ratio']:.2f} | {1e3 * r['setup_lti']:.2f} / {1e3 * r['setup_ltv']:.2f} | "
            f"{r['bytes_lti'] / 1024:.1f} / {r['bytes_ltv'] / 1024:.1f} | "
            f"{us(r['update_call'])} | {us(r['update_rebuild'])} ({r['rungs']}) | "
            f"{us(r['rebuild_per_rho'])} ({r['rebuild_per_rho_iters']:.1f}) | "
            f"{r['update_call_iters']:.0f} |")
    return "\n".join(lines)


def targets(rows):
    """The issue's targets against this run's rows (a list of markdown lines)."""
    out = []
    for r in rows:
        out.append(f"- n={r['n']} m={r['m']} N={r['N']}: LTV/LTI per iteration "
                   f"{r['iter_ratio']:.2f} (target <= 1.3: "
                   f"{'met' if r['iter_ratio'] <= 1.3 else 'missed'})"
                   + (f"; cache rebuild per rho {r['rebuild_per_rho_iters']:.1f} LTV iterations "
                      f"(target <= 20: {'met' if r['rebuild_per_rho_iters'] <= 20 else 'missed'})"
                      if (r["n"], r["m"], r["N"]) == (12, 4, 20) else ""))
    return out


def main(argv=None):
    p = report.sub_parser("python -m tinympc bench --ltv", __doc__, "--ltv", DOC_BEGIN, DOC_END,
                          "docs/ltv.md")
    p.add_argument("--quick", action="store_true", help="n=12 m=4 N=20 only, fewer repeats")
    p.add_argument("--repeat", type=int, default=None, help="runs per measurement (default 30)")
    p.add_argument("--iters", type=int, default=200, help="iterations per timed solve")
    p.add_argument("--seed", type=int, default=0)
    options = p.parse_args(argv)
    if options.iters < 1:
        p.error("--iters: must be at least 1")
    repeat = options.repeat or (5 if options.quick else 30)
    rows = [measure(n, m, N, options.iters, repeat, options.seed)
            for n, m, N in (QUICK_SIZES if options.quick else SIZES)]
    table = format_table(rows)
    lines = [table, "", *targets(rows)]
    print("\n".join(lines))
    if options.doc:
        head = (f"Written by `python -m tinympc bench --ltv --doc` ({options.iters} iterations "
                f"per timed solve, minimum of {repeat} runs, C core; update(): median of "
                f"{repeat} calls alternating two linearizations).\n\n")
        report.update_doc(options.doc, head + "\n".join(lines), {}, begin=DOC_BEGIN,
                          end=DOC_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
