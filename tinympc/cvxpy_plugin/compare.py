"""``tinympc.compare``: one CVXPY problem, several solvers, one table."""

import contextlib
import math
import time
from dataclasses import dataclass, field

import numpy as np

#: Solvers ranked by the accuracy of their default solution, most accurate first:
#: the reference of the "distance" column is the first of these that solved the problem.
ACCURACY_RANK = ("CLARABEL", "MOSEK", "GUROBI", "CPLEX", "PIQP", "PROXQP", "ECOS", "CVXOPT",
                 "HIGHS", "DAQP", "OSQP", "TINYMPC", "SCS")


@dataclass
class ComparisonRow:
    """One solver's result in a :class:`Comparison`.

    ``distance`` is the largest absolute difference of any variable entry from
    the reference solution (``nan`` when either has no solution); ``max_violation``
    the largest violation of any constraint (CVXPY's ``Constraint.violation()``,
    Variable ``bounds`` included); times are in seconds: ``solve_time`` is
    ``prob.solver_stats.solve_time`` (the solver itself), ``total_time`` the wall
    time of the whole ``prob.solve`` call (compilation included).
    """

    solver: str
    status: str
    objective: float = math.nan
    max_violation: float = math.nan
    distance: float = math.nan
    solve_time: float = math.nan
    total_time: float = math.nan
    iterations: float = math.nan
    error: str = ""
    values: dict = field(default=None, repr=False)

    def as_dict(self):
        return {k: getattr(self, k) for k in ("solver", "status", "objective", "max_violation",
                                              "distance", "solve_time", "total_time",
                                              "iterations", "error")}


class Comparison(list):
    """A list of :class:`ComparisonRow`; ``str()`` gives the table."""

    reference = None

    def row(self, solver):
        for r in self:
            if r.solver == solver.upper():
                return r
        raise KeyError(solver)

    def table(self):
        head = ("solver", "status", "objective", "max viol", "distance", "solve [ms]",
                "total [ms]", "iters")
        lines = []
        for r in self:
            lines.append((r.solver + (" *" if r.solver == self.reference else ""), r.status,
                          _fmt(r.objective, "{:.8g}"), _fmt(r.max_violation, "{:.1e}"),
                          _fmt(r.distance, "{:.1e}"), _fmt(1e3 * r.solve_time, "{:.3f}"),
                          _fmt(1e3 * r.total_time, "{:.3f}"), _fmt(r.iterations, "{:.0f}")))
        widths = [max(len(h), *(len(li[i]) for li in lines)) if lines else len(h)
                  for i, h in enumerate(head)]
        out = ["  ".join(h.ljust(w) for h, w in zip(head, widths)),
               "  ".join("-" * w for w in widths)]
        out += ["  ".join(c.ljust(w) for c, w in zip(li, widths)) for li in lines]
        if self.reference:
            out.append(f"(* reference of the distance column: {self.reference})")
        for r in self:
            if r.error:
                out.append(f"{r.solver}: {r.error}")
        return "\n".join(out)

    def __str__(self):
        return self.table()


def _fmt(v, spec):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return spec.format(v)


def _max_violation(prob):
    worst = 0.0
    for c in prob.constraints:
        viol = c.violation()
        worst = max(worst, float(np.max(viol)) if np.size(viol) else 0.0)
    for v in prob.variables():
        lo, hi = v.attributes.get("bounds") or (None, None)
        val = v.value
        if lo is not None:
            worst = max(worst, float(np.max(np.asarray(lo) - val, initial=0.0)))
        if hi is not None:
            worst = max(worst, float(np.max(val - np.asarray(hi), initial=0.0)))
        if v.attributes.get("nonneg"):
            worst = max(worst, float(np.max(-val, initial=0.0)))
        if v.attributes.get("nonpos"):
            worst = max(worst, float(np.max(val, initial=0.0)))
    return worst


#: The state of a ``cvxpy.Problem`` a solve changes (besides variable and dual values): its
#: result, statistics and the caches of the last compilation and solver.
_PROBLEM_STATE = ("_value", "_status", "_solution", "_solver_stats", "_solve_time",
                  "_compilation_time", "_cache", "_solver_cache", "solver_context")


@contextlib.contextmanager
def _left_as_it_was(prob):
    """Solves inside see a fresh compilation and solver cache; afterwards ``prob`` is put
    back as the caller had it (values, duals, status, statistics, caches)."""
    values = [(v, v.value) for v in prob.variables()]
    duals = [(dv, dv.value) for c in prob.constraints for dv in c.dual_variables]
    state = {k: prob.__dict__[k] for k in _PROBLEM_STATE if k in prob.__dict__}
    prob._cache, prob._solver_cache = type(prob._cache)(), {}
    try:
        yield
    finally:
        for leaf, value in values + duals:
            leaf.save_value(value)
        for k in _PROBLEM_STATE:
            if k in state:
                prob.__dict__[k] = state[k]
            else:
                prob.__dict__.pop(k, None)


#: The default peers: OSQP and Clarabel for a QP; for a problem with cones (not a QP for
#: CVXPY) the conic ones, Clarabel and SCS.
DEFAULT_SOLVERS = ("TINYMPC", "OSQP", "CLARABEL")
DEFAULT_CONIC_SOLVERS = ("TINYMPC", "CLARABEL", "SCS")


def compare(prob, solvers=None, options=None, verbose=True, reference=None):
    """Solve ``prob`` with each solver and tabulate the results.

    Parameters
    ----------
    prob : cvxpy.Problem
        The problem (any problem CVXPY can send to these solvers).
    solvers : sequence of str, optional
        Solver names as in ``prob.solve(solver=...)``. Default: :data:`DEFAULT_SOLVERS`
        for a QP, :data:`DEFAULT_CONIC_SOLVERS` otherwise (e.g. with second-order cones).
    options : dict, optional
        ``{solver_name: {option: value}}`` passed to that solver's ``prob.solve``.
    verbose : bool
        Print the table.
    reference : str, optional
        Solver whose solution the ``distance`` column is measured from. Default:
        the most accurate solver (by :data:`ACCURACY_RANK`) that returned an
        optimal solution, else the one with the smallest constraint violation.

    Returns
    -------
    Comparison
        One :class:`ComparisonRow` per solver (status, objective, max constraint
        violation, distance to the reference, solver time, total time,
        iterations); ``str()`` gives the table. Each row's ``values`` holds its solution
        (``{variable id: value}``). The problem is left as the caller had it: its values,
        duals, status, statistics and solver cache are those from before the call.
    """
    import cvxpy as cp  # noqa: F401  (the caller has it)

    options = {k.upper(): dict(v) for k, v in (options or {}).items()}
    if solvers is None:
        solvers = DEFAULT_SOLVERS if prob.is_qp() else DEFAULT_CONIC_SOLVERS
    with _left_as_it_was(prob):
        rows = _solve_each(prob, solvers, options)
    _measure_distances(rows, reference)
    if verbose:
        print(rows.table())
    return rows


def _solve_each(prob, solvers, options):
    rows = Comparison()
    for name in solvers:
        name = name.upper()
        row = ComparisonRow(solver=name, status="")
        start = time.perf_counter()
        try:
            prob.solve(solver=name, **options.get(name, {}))
        except Exception as exc:  # a solver's failure is a row of the table
            row.total_time = time.perf_counter() - start
            row.status = "error"
            row.error = f"{type(exc).__name__}: {exc}"
            rows.append(row)
            continue
        row.total_time = time.perf_counter() - start
        row.status = prob.status
        stats = prob.solver_stats
        row.solve_time = _num(stats.solve_time)
        row.iterations = _num(stats.num_iters)
        if all(v.value is not None for v in prob.variables()):
            row.objective = _num(prob.value)
            row.max_violation = _max_violation(prob)
            row.values = {v.id: np.array(v.value, dtype=float) for v in prob.variables()}
        rows.append(row)
    return rows


def _measure_distances(rows, reference):
    solved = [r for r in rows if r.values is not None]
    ref = None
    if reference is not None:
        ref = next((r for r in solved if r.solver == reference.upper()), None)
    if ref is None:
        optimal = [r for r in solved if r.status == "optimal"]
        ranked = sorted(optimal, key=lambda r: (ACCURACY_RANK.index(r.solver)
                                                if r.solver in ACCURACY_RANK
                                                else len(ACCURACY_RANK)))
        ref = ranked[0] if ranked else (min(solved, key=lambda r: r.max_violation)
                                        if solved else None)
    if ref is not None:
        rows.reference = ref.solver
        for r in solved:
            r.distance = max((float(np.max(np.abs(r.values[k] - ref.values[k]), initial=0.0))
                              for k in ref.values), default=0.0)


def _num(v):
    return math.nan if v is None else float(v)
