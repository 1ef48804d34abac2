"""The qpsolvers path: ``qpsolvers.solve_qp(P, q, G, h, A, b, lb, ub, solver=...)`` per step.

An MPC loop written against qpsolvers calls ``solve_qp`` once per control step with the
same ``P``, ``G``, ``A`` (the stated QP of :func:`tinympc.to_qp`) and the new initial state
in ``b`` (the rows ``x_1 = x0``). The two solvers get the same arrays, the same closed-loop
state sequence (:func:`tinympc.bench.common.trajectory`) and the same tolerances
(``eps_abs = eps_rel = options.eps``):

- ``solver="tinympc"`` (``max_iter=options.max_iter``, ``engine=options.engine`` if
  given): the first call detects the MPC structure (:func:`tinympc.structure.detect`) and
  sets up a :class:`~tinympc.TinyMPC`; later calls find the structure in the cache (by the
  bytes of the matrices and of q, h, lb, ub of its last call, else by the fingerprint),
  put the new vectors in (here only x0 moves) and re-solve, warm started from the previous
  solution shifted by one stage; the duals and the objective are computed when read.
- ``solver="osqp"`` (``polishing=False``, ``raise_error=False`` on OSQP 1.x; OSQP's own
  ``max_iter`` and ``check_termination`` as in the native path): qpsolvers sets OSQP up and
  solves from scratch on every call (no ``initvals`` are passed to either solver).

Timed: ``perf_counter`` around what ``solve_qp`` does, ``qpsolvers.Problem(P, q, G, h, A, b,
lb, ub)`` and ``qpsolvers.solve_problem(problem, solver, **settings)`` (``solve_qp`` is
exactly these two calls and returns ``solution.x``; calling them directly gives access to
the iterations and statuses in ``solution.extras``). The first call of a run is timed
separately (``first_call_time``; for TinyMPC it includes the detection,
``detection_time``) and left out of the per-step statistics, which are thus those of the
cached path. Each run starts from an empty structure cache; the sequence is run
``options.repeat`` times and a step's time is its minimum over the runs (iterates are
identical in every run).

Rows: :func:`tinympc.bench.common.summarize` over steps 2..steps, plus extra keys

``first_call_time`` (float, s)
    Wall time of the first call (minimum over the runs).
``detection_time`` (float, s)
    TinyMPC: structure detection inside the first call (``extras["detection_time"]``);
    NaN for OSQP.
``engine_time_median`` (float, s)
    TinyMPC: median ``Solution.solve_time`` (the engine's solve); OSQP: median
    ``info.solve_time``. Equal to ``own_time_median``.
``adapter_time_median`` (float, s)
    Median over the steps of ``time - engine time``: for TinyMPC the qpsolvers adapter
    (Problem checks, fingerprint, new vectors, mapping the solution back to the QP's
    variables and duals); for OSQP qpsolvers' conversion, OSQP's setup and the wrapper.
"""

import math
import time
import warnings

import numpy as np
import scipy.sparse as sp

from ..qp import to_qp
from ..solution import MAX_ITER_REACHED
from . import common

PATH = "qpsolvers"
OSQP_MAX_ITER_STATUS = "maximum iterations reached"


def qp_arrays(bp):
    """qpsolvers' ``(P, q, G, h, A, b, lb, ub)`` of a benchmark problem, and its StandardQP.

    ``G``/``h`` are ``None`` when the problem has no halfspaces; ``b`` holds the first
    state of the closed loop in its first ``n`` entries (replaced at each step).
    """
    problem = bp.make_problem()
    qp = to_qp(problem, bp.x_init)
    G = sp.csc_matrix(qp.G) if qp.G.shape[0] else None
    arrays = dict(P=sp.csc_matrix(qp.P), q=qp.q.copy(), G=G,
                  h=qp.h.copy() if G is not None else None, A=sp.csc_matrix(qp.A),
                  b=qp.b.copy(), lb=qp.lb.copy(), ub=qp.ub.copy())
    return arrays, qp


def solver_settings(solver, options):
    """The keyword arguments given to ``solve_qp`` for ``solver`` ("tinympc" or "osqp")."""
    eps = getattr(options, "eps", common.EPS)
    kw = dict(eps_abs=eps, eps_rel=eps)
    if solver == "tinympc":
        if getattr(options, "max_iter", None):
            kw["max_iter"] = options.max_iter
        if getattr(options, "engine", None):
            kw["engine"] = options.engine
        return kw
    import osqp
    kw[common.osqp_settings_key(osqp)] = False
    if int(osqp.__version__.split(".")[0]) >= 1:
        kw["raise_error"] = False
    if getattr(options, "osqp_check_termination", None):
        kw["check_termination"] = options.osqp_check_termination
    return kw


def run_solver(bp, traj, solver, options):
    """Run one solver through qpsolvers over the closed loop; returns a row (see module doc)."""
    import qpsolvers
    from ..qpsolvers_backend import thread_cache

    clear_cache = thread_cache().clear               # the cache the backend uses by default

    arrays, qp = qp_arrays(bp)
    kw = solver_settings(solver, options)
    n, steps = bp.n, len(traj.x0)
    R = max(1, int(getattr(options, "repeat", 1) or 1))
    u_index = qp.u_index[0]
    Problem, solve_problem = qpsolvers.Problem, qpsolvers.solve_problem
    P, q, G, h, A, lb, ub = (arrays[k] for k in ("P", "q", "G", "h", "A", "lb", "ub"))
    bs = np.repeat(arrays["b"][None, :], steps, axis=0)
    bs[:, :n] = traj.x0
    times, own = np.full((R, steps), np.inf), np.full((R, steps), np.inf)
    iters, statuses, u0s = np.zeros(steps), [], np.zeros((steps, bp.m))
    detection, engine = math.nan, ""
    perf = time.perf_counter
    with warnings.catch_warnings():
        # a step that stops at max_iter warns (both backends); it is counted in the row
        warnings.simplefilter("ignore")
        clear_cache()                                  # warm-up: imports, first-use costs
        solve_problem(Problem(P, q, G, h, A, bs[0], lb, ub), solver, **kw)
        for rep in range(R):
            clear_cache()                              # every run detects anew
            for t in range(steps):
                b = bs[t]
                start = perf()
                problem = Problem(P, q, G, h, A, b, lb, ub)
                sol = solve_problem(problem, solver, **kw)
                times[rep, t] = perf() - start
                ex = sol.extras
                if solver == "tinympc":
                    tsol = ex["tinympc_solution"]
                    own[rep, t] = tsol.solve_time
                    it, status = ex["iterations"], ex["status"]
                    if t == 0:
                        detection = min(detection, ex["detection_time"]) if rep else \
                            ex["detection_time"]
                        engine = ex["structure"].solver(**kw)._engine.__name__.rsplit(".", 1)[-1]
                else:
                    info = ex["info"]
                    own[rep, t] = info.solve_time
                    it, status = info.iter, info.status
                if rep == 0:
                    iters[t] = it
                    statuses.append(status)
                    u0s[t] = sol.x[u_index] if sol.x is not None else np.nan
    clear_cache()
    if solver == "osqp":
        import osqp
        engine, max_iter_status = f"osqp {osqp.__version__}", OSQP_MAX_ITER_STATUS
    else:
        max_iter_status = MAX_ITER_REACHED
    t_min, own_min = times.min(axis=0), own.min(axis=0)
    sl = slice(1, None) if steps > 1 else slice(None)
    row = common.summarize(PATH, bp, traj.restrict(sl), solver, engine, t_min[sl], own_min[sl],
                           iters[sl], statuses[sl], u0s[sl], max_iter_status)
    row["detection_time"] = float(detection)
    return common.front_end_times(row, t_min[0], t_min[sl], own_min[sl])


def run(options, progress):
    """Benchmark TinyMPC and OSQP through ``qpsolvers.solve_qp``; returns result rows.

    Parameters
    ----------
    options : argparse.Namespace
        See :func:`tinympc.bench.parse_args` (``quick``, ``steps``, ``seed``, ``families``,
        ``reference``, ``eps``, ``repeat``, ``engine``, ``max_iter``,
        ``osqp_check_termination``).
    progress : tinympc.bench.report.Progress
        Progress display.

    Returns
    -------
    list of dict
        Two rows (``solver`` "tinympc" and "osqp") per problem: the schema of
        :data:`tinympc.bench.common.ROW_KEYS` plus the extra keys of the module doc.
    """
    import qpsolvers  # noqa: F401
    import tinympc  # noqa: F401  (registers "tinympc" with qpsolvers)
    import tinympc.qpsolvers_backend as backend
    import qpsolvers as qs
    if backend.SOLVER_NAME not in qs.available_solvers:
        backend.register()
    def summary(bp, rows):
        row_t, row_o = rows
        return (f"{bp.name:10s} tinympc {row_t['time_median'] * 1e6:9.1f} us "
                f"(adapter {row_t['adapter_time_median'] * 1e6:7.1f} us)  "
                f"osqp {row_o['time_median'] * 1e6:9.1f} us  "
                f"ratio {row_t['time_median'] / row_o['time_median']:.3g}  "
                f"first call {row_t['first_call_time'] * 1e3:.2f} ms "
                f"(detection {row_t['detection_time'] * 1e3:.2f} ms) [{row_t['engine']}]")

    return common.run_path(PATH, options, progress,
                           [(f"solve_qp {name}", lambda bp, traj, name=name:
                             run_solver(bp, traj, name, options)) for name in ("tinympc", "osqp")],
                           summary)
