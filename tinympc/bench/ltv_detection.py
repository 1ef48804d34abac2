"""Structure detection of time-varying (LTV) QPs against the same-size LTI ones.

``python -m tinympc.bench.ltv_detection [--quick] [--repeat R] [--doc docs/detection.md]``

For each size (n, m, N) the LTI and LTV problems of :func:`tinympc.bench.ltv.problems`
(input box; the LTV A_k, B_k, f_k drift around the LTI system), and the LTV one with
per-stage weights Q_k, R_k too ("LTV+W"), are written as QPs
(:func:`tinympc.to_qp`) with their variables in a random order, x0 given as equality rows
or eliminated (the first block reads ``x_2 - B_1 u_1 = A_1 x0 + f_1``), and solved by
``qpsolvers.solve_problem(..., solver="tinympc")`` with a new structure cache each time: the
first call of an MPC loop. Reported (minimum over ``repeat`` calls): the detection time
(``extras["detection_time"]``: reading the stages and building the ``MPCProblem``) and the
whole first call (detection, solver setup with its Riccati caches, solve). The machine is
shared: compare the ratios of one run.
"""

import sys
import time

import numpy as np
import scipy.sparse as sp

from .. import MPCProblem, to_qp
from . import report
from .ltv import problems

SIZES = ((4, 2, 10), (12, 4, 20), (12, 4, 50))
QUICK_SIZES = ((4, 2, 10),)
X0_FORMS = ("rows", "eliminated")

#: Marker lines of the table in a document (``--doc``).
DOC_BEGIN = "<!-- bench ltv detection begin -->"
DOC_END = "<!-- bench ltv detection end -->"


def qp_of(problem, x0, x0_form, rng):
    """The QP of ``problem`` (qpsolvers' argument names), variables in a random order."""
    qp = to_qp(problem, x0)
    P, q, E, b = qp.P.tocsc(), qp.q.copy(), qp.A.tocsr(), qp.b.copy()
    lb, ub, nv, n = qp.lb.copy(), qp.ub.copy(), qp.P.shape[0], problem.n
    keep = np.arange(nv)
    if x0_form == "eliminated":
        x1 = qp.x_index[0]
        b = b - E[:, x1] @ x0
        q = q + P[:, x1] @ x0
        keep = np.setdiff1d(keep, x1)
        E, b = E[n:], b[n:]
    perm = keep[rng.permutation(len(keep))]
    return dict(P=sp.csc_matrix(P[perm][:, perm]), q=q[perm], A=sp.csc_matrix(E[:, perm]),
                b=b, lb=lb[perm], ub=ub[perm])


def first_call(qp, repeat):
    """``(detection, first call)`` seconds (minima) and whether the problem is time-varying."""
    import qpsolvers

    from ..qpsolvers_backend import StructureCache

    problem = qpsolvers.Problem(**qp)
    det = tot = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        sol = qpsolvers.solve_problem(problem, solver="tinympc", structure_cache=StructureCache(),
                                      eps_abs=1e-6, eps_rel=1e-6)
        tot = min(tot, time.perf_counter() - start)
        det = min(det, sol.extras["detection_time"])
    return det, tot, sol.extras["structure"].problem.time_varying


def with_stage_weights(ltv):
    """``ltv`` with Q_k, R_k that change along the horizon as well."""
    N, n, m = ltv.N, ltv.n, ltv.m
    s = 1.0 + 0.5 * np.sin(np.arange(N - 1))[:, None, None]
    return MPCProblem(ltv.A, ltv.B, s * np.eye(n), 0.1 * s * np.eye(m), N, Qf=ltv.Qf, f=ltv.f,
                      u_min=ltv.u_sets.lower, u_max=ltv.u_sets.upper)


def measure(n, m, N, x0_form, repeat, seed=0):
    lti, ltv, _ = problems(n, m, N, seed)
    x0 = 0.5 * np.random.default_rng(seed).uniform(-1, 1, n)
    row = dict(n=n, m=m, N=N, x0=x0_form)
    for name, problem in (("lti", lti), ("ltv", ltv), ("ltvw", with_stage_weights(ltv))):
        qp = qp_of(problem, x0, x0_form, np.random.default_rng(seed + 1))
        det, tot, varying = first_call(qp, repeat)
        if varying != (name != "lti"):
            raise RuntimeError(f"the {name} QP was detected as "
                               f"{'time-varying' if varying else 'time-invariant'}")
        row[f"{name}_detect"], row[f"{name}_first"] = det, tot
    return row


def format_table(rows):
    head = ("| n | m | N | x0 | detect LTI / LTV / LTV+W ms | LTV/LTI | LTV+W/LTI "
            "| first call LTI / LTV / LTV+W ms | LTV/LTI | LTV+W/LTI |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        cells = [f"{r['n']}", f"{r['m']}", f"{r['N']}", r["x0"]]
        for what in ("detect", "first"):
            base = r[f"lti_{what}"]
            cells.append(" / ".join(f"{r[f'{k}_{what}'] * 1e3:.2f}" for k in ("lti", "ltv", "ltvw")))
            cells += [f"{r[f'ltv_{what}'] / base:.2f}", f"{r[f'ltvw_{what}'] / base:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None):
    p = report.sub_parser("python -m tinympc.bench.ltv_detection", __doc__, None, DOC_BEGIN, DOC_END,
                          "docs/detection.md")
    p.add_argument("--quick", action="store_true", help="n=4 m=2 N=10 only, fewer repeats")
    p.add_argument("--repeat", type=int, default=None, help="calls per measurement (default 9)")
    p.add_argument("--seed", type=int, default=0)
    options = p.parse_args(argv)
    repeat = options.repeat or (3 if options.quick else 9)
    if repeat < 1:
        p.error("--repeat: must be at least 1")
    rows = [measure(n, m, N, form, repeat, options.seed)
            for n, m, N in (QUICK_SIZES if options.quick else SIZES) for form in X0_FORMS]
    table = format_table(rows)
    print(table)
    if options.doc:
        head = (f"Written by `python -m tinympc.bench.ltv_detection --doc` (minimum of {repeat} "
                "first calls, each with a new structure cache).\n\n")
        report.update_doc(options.doc, head + table, {}, begin=DOC_BEGIN, end=DOC_END)
    return 0


if __name__ == "__main__":
    sys.exit(main())
