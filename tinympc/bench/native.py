"""The native-API path: TinyMPC and its peers, each through its own Python API, on the same QP.

For each problem every solver runs through the closed-loop sequence of
:func:`tinympc.bench.common.trajectory`, each as a user would call it from Python:

- TinyMPC: ``solver = tinympc.TinyMPC(problem, eps_abs=1e-3, eps_rel=1e-3)`` once, then
  ``sol = solver.solve(x0)`` per step (warm started and shifted by default; ``max_iter``
  500, adaptive rho on the cached ladder, polishing: the defaults; ``--no-polish`` sets
  ``polishing=False``).
- OSQP (rows ``osqp`` and ``osqp-polished``): ``osqp.OSQP().setup(P, q, A, l, u,
  eps_abs=1e-3, eps_rel=1e-3, polishing=False / True)`` once on :func:`tinympc.to_qp` of
  the problem, then the new ``x0`` into ``l``/``u``, ``update(q=q, l=l, u=u)`` and
  ``solve()`` per step (warm started from its previous solution by default; adaptive
  rho, ``check_termination`` and ``max_iter`` on OSQP's defaults).
- DAQP (optional): on the condensed QP (:func:`condense`: the states eliminated once per
  problem, as DAQP is used for MPC), ``daqp.Model`` set up once, per step the linear
  cost ``F x0 + f0``, ``update(f=...)`` and ``solve()``.
- PIQP (optional): ``piqp.SparseSolver`` set up once on the same QP, per step the new
  ``x0`` into ``b``, ``update(b=b)`` and ``solve()``.
- ProxQP (optional, package ``proxsuite``): ``proxqp.sparse.QP`` in the same way.

An optional peer whose package is not installed is skipped with a note (progress display
and results header). The time of a step is ``perf_counter`` around everything the user
does in the step (:func:`closed_loop`): the x0-dependent vectors, the update and the
solve; the solvers' own ``solve_time`` is recorded where it is reported by default
(TinyMPC's excludes input checking and building the Solution; OSQP's ``info.solve_time``
excludes ``update`` and the Python wrapper; DAQP's ``solve_time``; NaN for PIQP and
ProxQP, whose timings are off by default). Each solver runs the whole sequence after one
untimed warm-up solve from the same first state on a throw-away instance.

Repeats: the whole sequence is run ``--repeat`` times (default 3), each time on a fresh
solver, so the iterates are identical in every repeat; the time of a step is its minimum
over the repeats. This removes preemption by other processes (the benchmark machine may
be shared) while keeping the real step-to-step variation (kicks, iteration counts) that
the p99 and max columns are about.
"""

import importlib
import math
import time

import numpy as np

from ..qp import to_qp
from ..solution import MAX_ITER_REACHED
from ..solver import TinyMPC
from . import common

PATH = "native"
#: Optional peers: row name -> the package it needs (skipped with a note when missing).
OPTIONAL_PEERS = {"daqp": "daqp", "piqp": "piqp", "proxqp": "proxsuite"}
#: ProxQP's ``initial_guess``: its default. WARM_START_WITH_PREVIOUS_RESULT was measured
#: too: at eps 1e-3 it stops after one iteration with first inputs off by up to 0.8 on the
#: unit box (sweep points n=12, N=20 and the quadrotor), so a user would not keep it.
PROXQP_INITIAL_GUESS = "EQUALITY_CONSTRAINED_INITIAL_GUESS"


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


def run_osqp(bp, traj, options, polishing=False):
    """OSQP: ``setup`` once on :func:`tinympc.to_qp`, per step the new x0 into ``l``/``u``,
    ``update(q=q, l=l, u=u)`` and ``solve()``; row ``osqp`` (unpolished) or
    ``osqp-polished`` (``polishing=True``)."""
    import osqp
    qp = to_qp(bp.make_problem(), traj.x0[0])
    P, q, A, l, u = common.osqp_form(qp)
    n, u_index = bp.n, qp.u_index[0]
    settings = dict(eps_abs=_eps(options), eps_rel=_eps(options), verbose=False)
    settings[common.osqp_settings_key(osqp)] = polishing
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
    return common.summarize(PATH, bp, traj, "osqp-polished" if polishing else "osqp",
                            f"osqp {osqp.__version__}", *out, "maximum iterations reached")


def condense(qp, n):
    """The QP of :func:`tinympc.to_qp` with the states eliminated (condensing), for DAQP.

    The dynamics give the variables as ``v = M u + S x0 + c`` (``u``: all inputs, stage
    by stage). Returns a dict: the dense cost ``1/2 u'H u + (F x0 + f0)'u``; the input
    bounds ``lb``/``ub`` (DAQP's simple bounds); the general rows ``Ag u`` in
    ``[lo0 - D x0, hi0 - D x0]`` (state bounds and halfspaces; rows on ``x_1`` alone,
    which do not depend on ``u``, are left out). Built once per problem.
    """
    ix, iu = qp.x_index.ravel(), qp.u_index.ravel()
    E = qp.A.tocsc()
    Ex, Eu = E[:, ix].toarray(), E[:, iu].toarray()
    b0 = qp.b.copy()
    b0[:n] = 0.0                                   # rows 0..n-1 are x_1 = x0
    rhs = np.hstack([-Eu, np.eye(E.shape[0], n), b0[:, None]])
    sol = np.linalg.solve(Ex, rhs)                 # x = Tu u + Sx x0 + cx
    nv, nu = qp.P.shape[0], len(iu)
    M, S, c = np.zeros((nv, nu)), np.zeros((nv, n)), np.zeros(nv)
    M[ix], S[ix], c[ix] = sol[:, :nu], sol[:, nu:nu + n], sol[:, -1]
    M[iu] = np.eye(nu)
    P = qp.P.toarray()
    H = M.T @ P @ M
    boxed = np.flatnonzero(np.isfinite(qp.lb[ix]) | np.isfinite(qp.ub[ix]))
    R = np.vstack([np.eye(nv)[ix[boxed]], qp.G.toarray()])
    lo = np.concatenate([qp.lb[ix[boxed]], np.full(qp.G.shape[0], -np.inf)])
    hi = np.concatenate([qp.ub[ix[boxed]], qp.h])
    Ag = R @ M
    keep = np.any(Ag != 0.0, axis=1)
    return dict(H=(H + H.T) / 2, F=M.T @ P @ S, f0=M.T @ (P @ c + qp.q),
                lb=qp.lb[iu], ub=qp.ub[iu], Ag=Ag[keep], D=(R @ S)[keep],
                lo0=(lo - R @ c)[keep], hi0=(hi - R @ c)[keep])


def run_daqp(bp, traj, options):
    """DAQP on the condensed QP (:func:`condense`, once per problem): ``daqp.Model`` set up
    once, per step ``f = F x0 + f0`` (and the general rows' bounds, when there are any),
    ``update`` and ``solve()`` (DAQP keeps its working set: warm started). DAQP is an exact
    active-set method (its tolerances: its defaults; ``--eps`` does not apply)."""
    import daqp
    d = condense(to_qp(bp.make_problem(), traj.x0[0]), bp.n)
    nu, m, rows = len(d["lb"]), bp.m, len(d["Ag"])

    def new_step():
        model = daqp.Model()
        upper = np.concatenate([d["ub"], d["hi0"]])
        lower = np.concatenate([d["lb"], d["lo0"]])
        model.setup(d["H"], d["f0"].copy(), d["Ag"], upper.copy(), lower.copy())
        F, f0, D = d["F"], d["f0"], d["D"]

        def step(x0):
            if rows:
                shift = D @ x0
                upper[nu:] = d["hi0"] - shift
                lower[nu:] = d["lo0"] - shift
                model.update(f=F @ x0 + f0, bupper=upper, blower=lower)
            else:
                model.update(f=F @ x0 + f0)
            return model.solve()
        return step

    out = closed_loop(traj, options, new_step, lambda res: (
        res[3]["solve_time"], res[3]["iterations"], "solved" if res[2] == 1 else
        f"exitflag {res[2]}", res[0][:m]))
    return common.summarize(PATH, bp, traj, "daqp", f"daqp {_version('daqp')}", *out,
                            "exitflag -4")


def run_piqp(bp, traj, options):
    """PIQP (sparse interface): ``SparseSolver`` set up once on :func:`tinympc.to_qp` with
    ``eps_abs = eps_rel = --eps``, per step the new x0 into ``b``, ``update(b=b)`` and
    ``solve()``. Interior point: no warm start."""
    import piqp
    qp = to_qp(bp.make_problem(), traj.x0[0])
    n, u_index = bp.n, qp.u_index[0]
    G, h = (qp.G, qp.h) if qp.G.shape[0] else (None, None)

    def new_step():
        solver = piqp.SparseSolver()
        solver.settings.eps_abs = solver.settings.eps_rel = _eps(options)
        b = qp.b.copy()
        solver.setup(qp.P, qp.q, A=qp.A, b=b, G=G, h_u=h, x_l=qp.lb, x_u=qp.ub)

        def step(x0):
            b[:n] = x0
            solver.update(b=b)
            return solver.solve(), solver.result
        return step

    out = closed_loop(traj, options, new_step, lambda res: (
        math.nan, res[1].info.iter,
        "solved" if res[0] == piqp.PIQP_SOLVED else str(res[0]), res[1].x[u_index]))
    return common.summarize(PATH, bp, traj, "piqp", f"piqp {_version('piqp')}", *out,
                            str(piqp.PIQP_MAX_ITER_REACHED))


def run_proxqp(bp, traj, options):
    """ProxQP (proxsuite, sparse interface): ``proxqp.sparse.QP`` initialised once on
    :func:`tinympc.to_qp` (bounds as inequality rows) with ``eps_abs = --eps`` (its
    ``eps_rel`` stays 0) and its default initial guess (:data:`PROXQP_INITIAL_GUESS`);
    per step the new x0 into ``b``, ``update(b=b)`` and ``solve()``."""
    from proxsuite import proxqp
    qp = to_qp(bp.make_problem(), traj.x0[0])
    _, _, rows, low, up = common.osqp_form(qp)
    neq, n, u_index = qp.A.shape[0], bp.n, qp.u_index[0]
    C, low, up = rows[neq:], np.maximum(low[neq:], -1e20), np.minimum(up[neq:], 1e20)
    solved = proxqp.QPSolverOutput.PROXQP_SOLVED

    def new_step():
        solver = proxqp.sparse.QP(qp.P.shape[0], neq, C.shape[0])
        solver.settings.eps_abs = _eps(options)
        solver.settings.initial_guess = getattr(proxqp.InitialGuess, PROXQP_INITIAL_GUESS)
        b = qp.b.copy()
        solver.init(qp.P, qp.q, qp.A, b, C, low, up)

        def step(x0):
            b[:n] = x0
            solver.update(b=b)
            solver.solve()
            return solver.results
        return step

    out = closed_loop(traj, options, new_step, lambda res: (
        math.nan, res.info.iter, "solved" if res.info.status == solved else str(res.info.status),
        res.x[u_index]))
    return common.summarize(PATH, bp, traj, "proxqp", f"proxsuite {_version('proxsuite')}",
                            *out, str(proxqp.QPSolverOutput.PROXQP_MAX_ITER_REACHED))


def _version(package):
    from importlib import metadata
    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return "?"


PEER_RUNS = {"daqp": run_daqp, "piqp": run_piqp, "proxqp": run_proxqp}


def solvers(options):
    """``[(label, run(bp, traj) -> row)]`` of the native path, and the notes on skipped peers.

    TinyMPC, OSQP unpolished and polished, then each optional peer of
    :data:`OPTIONAL_PEERS` whose package imports.
    """
    out = [("tinympc", lambda bp, traj: run_tinympc(bp, traj, options)),
           ("osqp", lambda bp, traj: run_osqp(bp, traj, options)),
           ("osqp-polished", lambda bp, traj: run_osqp(bp, traj, options, polishing=True))]
    notes = []
    for name, package in OPTIONAL_PEERS.items():
        try:
            importlib.import_module(package)
        except ImportError as exc:
            notes.append(f"{name} skipped: package {package} is not installed ({exc})")
            continue
        out.append((name, lambda bp, traj, run=PEER_RUNS[name]: run(bp, traj, options)))
    return out, notes


def run(options, progress):
    """Benchmark TinyMPC and its peers through their native APIs; returns result rows.

    Parameters
    ----------
    options : argparse.Namespace
        See :func:`tinympc.bench.parse_args` (``quick``, ``steps``, ``seed``, ``families``,
        ``reference``, ``eps``, ``repeat``, ``engine``, ``max_iter``,
        ``osqp_check_termination``). Notes on skipped peers are appended to
        ``options.notes``.
    progress : tinympc.bench.report.Progress
        Progress display.
    """
    def summary(bp, rows):
        return (f"{bp.name:10s} " + "  ".join(f"{r['solver']} {r['time_median'] * 1e6:.1f} us"
                                              for r in rows)
                + f"  [tinympc.engine.{rows[0]['engine']}]")

    runs, notes = solvers(options)
    for note in notes:
        progress.note(f"[{PATH}] {note}")
    options.notes = list(getattr(options, "notes", None) or []) + notes
    return common.run_path(PATH, options, progress, runs, summary)
