"""The native-API path: TinyMPC's own API against OSQP's own API on the same QP.

For each problem both solvers run through the closed-loop sequence of
:func:`tinympc.bench.common.trajectory`, each as a user would call it from Python:

- TinyMPC: ``solver = tinympc.TinyMPC(problem, eps_abs=1e-3, eps_rel=1e-3)`` once, then
  ``sol = solver.solve(x0)`` per step (warm started and shifted by default; ``max_iter``
  500, adaptive rho on the cached ladder, polishing: the defaults; ``--no-polish`` sets
  ``polishing=False``).
- OSQP: ``osqp.OSQP().setup(P, q, A, l, u, eps_abs=1e-3, eps_rel=1e-3, polishing=False)``
  once on :func:`tinympc.to_qp` of the problem, then ``update(q=q, l=l, u=u)`` with the new
  ``x0`` in ``l``/``u`` and ``solve()`` per step (warm started from its previous solution
  by default; adaptive rho, ``check_termination`` and ``max_iter`` on OSQP's defaults).

The time of a step is ``perf_counter`` around those calls (:func:`closed_loop`; ``solve``
for TinyMPC; writing x0 into ``l``/``u``, ``update`` + ``solve`` for OSQP); the solvers'
own ``solve_time`` is recorded too (TinyMPC's excludes input checking and building the Solution; OSQP's ``info.solve_time``
excludes ``update`` and the Python wrapper). Each solver runs the whole sequence after
one untimed warm-up solve from the same first state on a throw-away instance.

Repeats: the whole sequence is run ``--repeat`` times (default 3), each time on a fresh
solver, so the iterates are identical in every repeat; the time of a step is its minimum
over the repeats. This removes preemption by other processes (the benchmark machine may
be shared) while keeping the real step-to-step variation (kicks, iteration counts) that
the p99 and max columns are about.
"""

import time

import numpy as np

from ..qp import to_qp
from ..solution import MAX_ITER_REACHED
from ..solver import TinyMPC
from . import common

PATH = "native"


def engine_name(solver):
    """Short name of a TinyMPC solver's engine (``numpy_engine``, ``c_engine``)."""
    return solver._engine.__name__.rsplit(".", 1)[-1]


def _repeats(options):
    return max(1, int(getattr(options, "repeat", 1) or 1))


def _eps(options):
    return getattr(options, "eps", common.EPS)


def closed_loop(traj, options, new_step, record):
    """Time one solver on the closed-loop sequence; the loop every native solver shares.

    ``new_step()`` makes a fresh solver and returns its per-step call ``step(x0) ->
    result`` (everything a user does in a step: the x0-dependent vectors, the update, the
    solve), the only thing timed; ``record(result) -> (own_time, iterations, status, u0)``
    reads the result (not timed). One untimed warm-up step on a throw-away solver, then
    ``options.repeat`` runs of the sequence, each on a fresh solver (identical iterates);
    a step's time is its minimum over the runs. Returns ``(times, own_times, iters,
    statuses, u0s)`` for :func:`tinympc.bench.common.summarize`.
    """
    new_step()(traj.x0[0])                                      # warm-up (imports, caches)
    steps, R = len(traj.x0), _repeats(options)
    times, own = np.full((R, steps), np.inf), np.full((R, steps), np.inf)
    iters, statuses, u0s = np.zeros(steps), [], np.zeros((steps, traj.u0_ref.shape[1]))
    perf = time.perf_counter
    for rep in range(R):
        step = new_step()
        for t in range(steps):
            x0 = traj.x0[t]
            start = perf()
            res = step(x0)
            times[rep, t] = perf() - start
            own_t, it, status, u0 = record(res)
            own[rep, t] = own_t
            if rep == 0:
                iters[t] = it
                statuses.append(status)
                u0s[t] = u0
    return times.min(axis=0), own.min(axis=0), iters, statuses, u0s


def run_tinympc(bp, traj, options):
    """TinyMPC: ``TinyMPC(problem, eps_abs=eps, eps_rel=eps)`` once, ``solve(x0)`` per step."""
    kwargs = dict(eps_abs=_eps(options), eps_rel=_eps(options))
    if getattr(options, "engine", None):
        kwargs["engine"] = options.engine
    if getattr(options, "max_iter", None):
        kwargs["max_iter"] = options.max_iter
    if not getattr(options, "polishing", True):
        kwargs["polishing"] = False
    made = []

    def new_step():
        made.append(TinyMPC(bp.make_problem(), **kwargs))
        return made[-1].solve

    out = closed_loop(traj, options, new_step,
                      lambda sol: (sol.solve_time, sol.iterations, sol.status, sol.u[0]))
    return common.summarize(PATH, bp, traj, "tinympc", engine_name(made[-1]), *out,
                            MAX_ITER_REACHED)


def run_osqp(bp, traj, options):
    """OSQP: ``setup`` once on :func:`tinympc.to_qp`, per step the new x0 into ``l``/``u``,
    ``update(q=q, l=l, u=u)`` and ``solve()``."""
    import osqp
    qp = to_qp(bp.make_problem(), traj.x0[0])
    P, q, A, l, u = common.osqp_form(qp)
    n, u_index = bp.n, qp.u_index[0]
    settings = dict(eps_abs=_eps(options), eps_rel=_eps(options), verbose=False)
    settings[common.osqp_settings_key(osqp)] = False
    if getattr(options, "osqp_check_termination", None):
        settings["check_termination"] = options.osqp_check_termination
    major = int(osqp.__version__.split(".")[0])

    def new_step():
        solver = osqp.OSQP()
        solver.setup(P, q, A, l, u, **settings)
        solve = (lambda: solver.solve(raise_error=False)) if major >= 1 else solver.solve
        lt, ut = l.copy(), u.copy()

        def step(x0):
            lt[:n] = x0
            ut[:n] = x0
            solver.update(q=q, l=lt, u=ut)
            return solve()
        return step

    out = closed_loop(traj, options, new_step, lambda res: (
        res.info.solve_time, res.info.iter, res.info.status, res.x[u_index]))
    return common.summarize(PATH, bp, traj, "osqp", f"osqp {osqp.__version__}", *out,
                            "maximum iterations reached")


def run(options, progress):
    """Benchmark TinyMPC and OSQP through their native APIs; returns result rows.

    Parameters
    ----------
    options : argparse.Namespace
        See :func:`tinympc.bench.parse_args` (``quick``, ``steps``, ``seed``, ``families``,
        ``reference``, ``eps``, ``repeat``, ``engine``, ``max_iter``,
        ``osqp_check_termination``).
    progress : tinympc.bench.report.Progress
        Progress display.
    """
    def summary(bp, rows):
        row_t, row_o = rows
        return (f"{bp.name:10s} tinympc {row_t['time_median'] * 1e6:9.1f} us  "
                f"osqp {row_o['time_median'] * 1e6:9.1f} us  "
                f"ratio {row_t['time_median'] / row_o['time_median']:.3g}  "
                f"[tinympc.engine.{row_t['engine']}]")

    return common.run_path(PATH, options, progress,
                           [("tinympc", lambda bp, traj: run_tinympc(bp, traj, options)),
                            ("osqp", lambda bp, traj: run_osqp(bp, traj, options))], summary)
