"""The CVXPY path of the benchmark: ``prob.solve(solver="TINYMPC")`` against ``"OSQP"``.

Each benchmark problem is written once in CVXPY as people write MPC (one vectorized
dynamics constraint, ``cp.quad_form`` costs, ``lo <= u <= hi``) with a DPP
``cp.Parameter`` for ``x0``. Per closed-loop step the user's code is

    x0.value = x_t
    prob.solve(solver=name, eps_abs=eps, eps_rel=eps)   # eps = options.eps (1e-3)

and the two solvers run on two copies of the problem (each its own CVXPY solver
cache), warm started from their previous solve, over the same state sequence. Recorded
per step: ``time`` = ``perf_counter`` around the whole ``prob.solve`` call (CVXPY's
parameter application and result unpacking included), ``own time`` =
``prob.solver_stats.solve_time`` (the solver alone), iterations, status and the first
input ``u[:, 0]``.

The problems and state sequences are the benchmark's (:mod:`tinympc.bench.problems`,
:func:`tinympc.bench.common.trajectory`: a closed loop driven by a high-accuracy
reference, never timed); rows follow the schema of :func:`tinympc.bench.common.summarize`
plus the front-end keys of :func:`tinympc.bench.common.front_end_times`. The TINYMPC rows also carry
``setups`` (how many times the plugin built a new solver over the loop; 1 means every
re-solve reused the setup); both rows ``first_call_time`` (the first ``prob.solve`` of a
new problem: CVXPY's compilation, for TINYMPC plus detection and setup; the fastest of the
loop's first call and ``options.repeat`` more, each after ``gc.collect()``).
"""

import gc
import time

import numpy as np

from . import common

PATH = "cvxpy"
EPS = 1e-3


# ------------------------------------------------------------------- CVXPY problem
def cvxpy_problem(problem):
    """An :class:`~tinympc.MPCProblem` written in CVXPY: ``(prob, x0 Parameter, u Variable)``.

    Vectorized dynamics ``x[:, 1:] == A x[:, :-1] + B u (+ f)``, ``cp.quad_form`` stage
    costs with Q, R and the terminal Qf, references as constants, input/state boxes
    as ``lo <= u``, ``u <= hi`` (only the finite ones) and halfspaces ``G x_k <= h``.
    """
    import cvxpy as cp
    p = problem
    N, n, m = p.N, p.n, p.m
    x0 = cp.Parameter(n, name="x0", value=np.zeros(n))
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    f = p.f[:, None] if np.any(p.f) else 0.0
    cons = [x[:, 0] == x0, x[:, 1:] == p.A @ x[:, :-1] + p.B @ u + f]
    for sets, var, first in ((p.u_sets, u, 0), (p.x_sets, x, 1)):
        lo, hi = sets.lower[first:].T, sets.upper[first:].T
        v = var[:, first:]
        if np.all(np.isfinite(lo)):
            cons.append(lo <= v)
        if np.all(np.isfinite(hi)):
            cons.append(v <= hi)
        Gs, hs = sets.halfspaces                  # the rows as stated
        for k in range(first, sets.stages):
            rows = np.isfinite(hs[k])
            if np.any(rows):
                cons.append(Gs[k][rows] @ var[:, k] <= hs[k][rows])
    cost = 0
    for k in range(N - 1):
        cost += 0.5 * cp.quad_form(x[:, k] - p.x_ref[k], p.Q)
        cost += 0.5 * cp.quad_form(u[:, k] - p.u_ref[k], p.R)
    cost += 0.5 * cp.quad_form(x[:, N - 1] - p.x_ref[N - 1], cp.psd_wrap(p.Qf))
    return cp.Problem(cp.Minimize(cost), cons), x0, u


def run_solver(bp, traj, solver, options=None):
    """Run one solver (``"TINYMPC"`` or ``"OSQP"``) through CVXPY over the closed loop."""
    extra = {}
    if solver == "TINYMPC":
        if getattr(options, "engine", None):
            extra["engine"] = options.engine
        if getattr(options, "max_iter", None):
            extra["max_iter"] = options.max_iter
    else:
        extra["polishing"] = False
    eps = getattr(options, "eps", None) or EPS
    kwargs = dict(eps_abs=eps, eps_rel=eps, **extra)
    from ..problem import MPCProblem
    problem = MPCProblem(**bp.data)
    warm, wx0, _ = cvxpy_problem(problem)                     # warm-up (imports, compile)
    wx0.value = traj.x0[0]
    warm.solve(solver=solver, **kwargs)
    # The first call compiles the problem (CVXPY) and, for TINYMPC, detects and sets up: it
    # is reported separately (the fastest of the loop's and of ``repeat`` more first calls,
    # each on a new problem after a garbage collection: one compilation allocates enough to
    # trigger a collection pause of its own) and left out of the per-step statistics.
    first_calls = []
    for _ in range(max(0, int(getattr(options, "repeat", 1) or 1))):
        again, again_x0, _ = cvxpy_problem(problem)
        again_x0.value = traj.x0[0]
        gc.collect()
        start = time.perf_counter()
        again.solve(solver=solver, **kwargs)
        first_calls.append(time.perf_counter() - start)
    prob, x0, u = cvxpy_problem(problem)
    gc.collect()
    times, own, iters, statuses, u0s = closed_loop(
        prob, x0, u, traj, lambda: prob.solve(solver=solver, **kwargs))
    first_call = min([times[0]] + first_calls)
    sl = slice(1, None) if len(times) > 1 else slice(None)
    engine, setups = "", None
    if solver == "TINYMPC":
        extra_stats = prob.solver_stats.extra_stats
        engine = extra_stats.get("engine", "")
        setups = extra_stats.get("setups")
    else:
        import osqp
        engine = f"osqp {osqp.__version__}"
    row = common.summarize(PATH, bp, traj.restrict(sl), solver.lower(), engine, times[sl],
                           own[sl], iters[sl], statuses[sl], u0s[sl], "user_limit")
    row["setups"] = setups
    return common.front_end_times(row, first_call, times[sl], own[sl])


def closed_loop(prob, x0, u, traj, solve):
    """``solve()`` once per step of ``traj`` with ``x0.value`` its state: per step the wall
    time of ``solve()``, CVXPY's ``solver_stats`` solve time and iterations, the status
    (``"optimal"`` read as ``"solved"``) and the first input ``u[:, 0]``."""
    steps = len(traj.x0)
    times, own, iters = np.zeros(steps), np.zeros(steps), np.zeros(steps)
    statuses, u0s = [], np.full((steps, u.shape[0]), np.nan)
    for t in range(steps):
        x0.value = traj.x0[t]
        start = time.perf_counter()
        solve()
        times[t] = time.perf_counter() - start
        st = prob.solver_stats
        own[t] = st.solve_time
        iters[t] = st.num_iters or 0
        statuses.append("solved" if prob.status == "optimal" else prob.status)
        if u.value is not None:
            u0s[t] = np.asarray(u.value)[:, 0]
    return times, own, iters, statuses, u0s


def run(options, progress):
    """Benchmark TINYMPC and OSQP through CVXPY (DPP re-solve with a new x0 per step).

    Parameters
    ----------
    options : argparse.Namespace or types.SimpleNamespace
        ``quick`` (bool), and optionally ``steps``, ``seed``, ``families``, ``reference``,
        ``engine``, ``max_iter`` as in the benchmark's command line.
    progress : object with ``begin(path, total)``, ``item(text)``, ``done(text)``, ``end()``
        Progress display (e.g. :class:`tinympc.bench.report.Progress`).

    Returns
    -------
    list of dict
        Two rows (``solver`` "tinympc" and "osqp") per problem.
    """
    import tinympc  # noqa: F401  (registers TINYMPC with CVXPY)
    import cvxpy  # noqa: F401

    def summary(bp, rows):
        row_t, row_o = rows
        return (f"{bp.name:12s} prob.solve: TINYMPC {row_t['time_median'] * 1e3:8.3f} ms "
                f"OSQP {row_o['time_median'] * 1e3:8.3f} ms | solve_time: TINYMPC "
                f"{row_t['own_time_median'] * 1e6:8.1f} us OSQP "
                f"{row_o['own_time_median'] * 1e6:8.1f} us "
                f"(ratio {row_t['own_time_median'] / row_o['own_time_median']:.3g}) "
                f"[{row_t['engine']}, setups {row_t['setups']}]")

    return common.run_path(PATH, options, progress,
                           [(name, lambda bp, traj, name=name: run_solver(bp, traj, name, options))
                            for name in ("TINYMPC", "OSQP")], summary)
