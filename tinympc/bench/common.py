"""Pieces every benchmark path shares: the closed-loop state sequence, the reference, the row.

The closed loop (:func:`trajectory`) is driven by the high-accuracy reference: at step t
the plant is at ``x_t``, the reference solves the stated QP from ``x_t`` and its first
input is applied, ``x_{t+1} = A x_t + B u_ref,t + d_{t+1}`` (disturbance ``d``). Every
benchmarked solver then solves the same sequence of QPs ``x_0, x_1, ...`` in order, warm
started from its own previous solve, exactly as inside an MPC loop, and its first input
is compared with the reference's. Driving the plant with the reference (not with one of
the compared solvers) keeps the QPs identical for all solvers and paths, so times and
errors compare like with like. The reference is never timed.

Reference solvers: Clarabel (interior point, tolerances 1e-10) or OSQP at
eps_abs = eps_rel = 1e-9 with polishing; both on :func:`tinympc.to_qp` of the problem.
"""

import math
import platform

import numpy as np
import scipy.sparse as sp

from ..qp import to_qp

#: Tolerances every benchmarked solver is run at (OSQP's eps_abs / eps_rel).
EPS = 1e-3
#: Bound activity threshold (relative to the box width) for the "active share".
ACTIVE_TOL = 1e-6

ROW_KEYS = (
    "path", "problem", "family", "sweep_value", "n", "m", "N", "steps", "solver", "engine",
    "time_median", "time_p99", "time_max", "own_time_median", "iter_median", "iter_max",
    "time_per_iter", "own_time_per_iter", "fit_time_per_iter", "fit_time_per_call",
    "max_iter_hits", "unsolved", "u0_err_median", "u0_err_p99", "u0_err_max",
    "active_share", "reference", "step_times", "step_iters",
)


class Trajectory:
    """The closed-loop state sequence of a problem and the reference solution at each step.

    Attributes
    ----------
    x0 : (steps, n) ndarray
        State at each step (the ``x0`` of each QP).
    u0_ref : (steps, m) ndarray
        The reference's first input at each step.
    active : (steps,) ndarray of bool
        Whether the reference solution has an input bound active anywhere on the horizon.
    reference : str
        The reference solver (e.g. ``"clarabel"``).
    """

    def __init__(self, x0, u0_ref, active, reference):
        self.x0, self.u0_ref, self.active, self.reference = x0, u0_ref, active, reference

    @property
    def active_share(self):
        return float(np.mean(self.active))

    def restrict(self, sl):
        """The same trajectory restricted to the steps ``sl`` (a slice)."""
        return Trajectory(self.x0[sl], self.u0_ref[sl], np.asarray(self.active)[sl],
                          self.reference)


def front_end_times(row, first_call, times, own):
    """Add a front-end path's extra keys to ``row``: the first call, and the solver's own
    time (``engine``) and the rest of a call (``adapter``) as medians over ``times``/``own``."""
    row["first_call_time"] = float(first_call)
    row["engine_time_median"] = row["own_time_median"]
    row["adapter_time_median"] = float(np.median(np.asarray(times) - np.asarray(own)))
    return row


def osqp_form(qp):
    """OSQP's ``(P_upper, q, A, l, u)`` of a :class:`~tinympc.qp.StandardQP`.

    Rows: the dynamics (``l = u = b``), the halfspaces (``l = -inf``), then one identity
    row per variable with a finite bound. Returns also the row slice of the dynamics, so a
    caller can put a new ``x0`` into ``l`` and ``u`` (``x_1 = x0`` is rows ``0..n-1``).
    """
    nv = qp.P.shape[0]
    bounded = np.flatnonzero(np.isfinite(qp.lb) | np.isfinite(qp.ub))
    Ib = sp.csc_matrix((np.ones(len(bounded)), (np.arange(len(bounded)), bounded)),
                       shape=(len(bounded), nv))
    A = sp.vstack([qp.A, qp.G, Ib], format="csc")
    l = np.concatenate([qp.b, np.full(len(qp.h), -np.inf), qp.lb[bounded]])
    u = np.concatenate([qp.b, qp.h, qp.ub[bounded]])
    return sp.triu(qp.P, format="csc"), qp.q.copy(), A, l, u


def osqp_settings_key(osqp_module):
    """Name of OSQP's polishing setting: ``polishing`` (OSQP >= 1) or ``polish`` (0.6)."""
    major = int(str(getattr(osqp_module, "__version__", "1")).split(".")[0])
    return "polishing" if major >= 1 else "polish"


def osqp_solve(solver, osqp_module):
    """``solver.solve()`` without OSQP 1.x's raise_error warning."""
    major = int(str(getattr(osqp_module, "__version__", "1")).split(".")[0])
    return solver.solve(raise_error=False) if major >= 1 else solver.solve()


class _ClarabelReference:
    name = "clarabel"

    def __init__(self, qp):
        import clarabel
        self._clarabel = clarabel
        nv = qp.P.shape[0]
        rows, rhs = [qp.A], [qp.b]
        if qp.G.shape[0]:
            rows.append(qp.G)
            rhs.append(qp.h)
        up = np.flatnonzero(np.isfinite(qp.ub))
        lo = np.flatnonzero(np.isfinite(qp.lb))
        rows.append(sp.csc_matrix((np.ones(len(up)), (np.arange(len(up)), up)),
                                  shape=(len(up), nv)))
        rhs.append(qp.ub[up])
        rows.append(sp.csc_matrix((-np.ones(len(lo)), (np.arange(len(lo)), lo)),
                                  shape=(len(lo), nv)))
        rhs.append(-qp.lb[lo])
        self.M = sp.vstack(rows, format="csc")
        self.rhs = np.concatenate(rhs)
        self.P = sp.triu(qp.P, format="csc")
        self.q = qp.q
        self.n_eq = qp.A.shape[0]
        self.cones = [clarabel.ZeroConeT(self.n_eq),
                      clarabel.NonnegativeConeT(len(self.rhs) - self.n_eq)]
        s = clarabel.DefaultSettings()
        s.verbose = False
        # 1e-12: at 1e-10 Clarabel's own first input is off by up to 4e-6 on the n=12
        # sweep point (checked against a 1e-12 solve), too coarse for polished answers.
        s.tol_gap_abs = s.tol_gap_rel = s.tol_feas = 1e-12
        s.tol_ktratio = 1e-10
        s.max_iter = 400
        self.settings = s

    def solve(self, x0):
        rhs = self.rhs.copy()
        rhs[:len(x0)] = x0
        sol = self._clarabel.DefaultSolver(self.P, self.q, self.M, rhs, self.cones,
                                           self.settings).solve()
        if str(sol.status) not in ("Solved", "SolverStatus.Solved"):
            raise RuntimeError(f"reference (Clarabel) did not solve: {sol.status}")
        return np.asarray(sol.x)


class _OSQPReference:
    name = "osqp-1e-9"

    def __init__(self, qp):
        import osqp
        self._osqp = osqp
        P, q, A, l, u = osqp_form(qp)
        self.l, self.u = l, u
        self.solver = osqp.OSQP()
        settings = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=200000, verbose=False)
        settings[osqp_settings_key(osqp)] = True
        self.solver.setup(P, q, A, l, u, **settings)

    def solve(self, x0):
        l, u = self.l.copy(), self.u.copy()
        l[:len(x0)] = x0
        u[:len(x0)] = x0
        self.solver.update(l=l, u=u)
        res = osqp_solve(self.solver, self._osqp)
        if res.info.status not in ("solved", "solved inaccurate") and res.info.status_val != 1:
            raise RuntimeError(f"reference (OSQP 1e-9) did not solve: {res.info.status}")
        return np.asarray(res.x)


def make_reference(qp, name="clarabel"):
    """A reference solver on ``qp``: ``name`` is ``"clarabel"`` or ``"osqp"``.

    ``"clarabel"`` falls back to OSQP at 1e-9 when Clarabel is not installed.
    """
    if name == "clarabel":
        try:
            return _ClarabelReference(qp)
        except ImportError:
            name = "osqp"
    if name == "osqp":
        return _OSQPReference(qp)
    raise ValueError(f"reference: must be 'clarabel' or 'osqp', got {name!r}")


_TRAJECTORIES = {}


def trajectory(bp, reference="clarabel"):
    """The reference-driven closed loop of a :class:`~tinympc.bench.problems.BenchProblem`.

    Cached per problem (name, seed, steps) and reference within the process, so several
    paths share it.
    """
    key = (bp.name, bp.seed, bp.steps, bp.N, reference)
    if key in _TRAJECTORIES:
        return _TRAJECTORIES[key]
    problem = bp.make_problem()
    qp = to_qp(problem, bp.x_init)
    ref = make_reference(qp, reference)
    A, B = problem.A, problem.B
    lo, hi = problem.u_sets.lower, problem.u_sets.upper
    width = np.where(np.isfinite(hi - lo), hi - lo, 1.0)
    xs = np.zeros((bp.steps, bp.n))
    us = np.zeros((bp.steps, bp.m))
    active = np.zeros(bp.steps, dtype=bool)
    x = bp.x_init + bp.disturbances[0]
    for t in range(bp.steps):
        xs[t] = x
        v = ref.solve(x)
        _, u = qp.split(v)
        us[t] = u[0]
        active[t] = bool(np.any((u - lo <= ACTIVE_TOL * width) | (hi - u <= ACTIVE_TOL * width)))
        if t + 1 < bp.steps:
            x = A @ x + B @ u[0] + problem.f + bp.disturbances[t + 1]
    traj = Trajectory(xs, us, active, ref.name)
    _TRAJECTORIES[key] = traj
    return traj


def percentile(values, p):
    values = np.asarray(values, dtype=float)
    return float(np.percentile(values, p)) if values.size else math.nan


def fit_time_model(times, iters):
    """Robust fit ``time = per_call + per_iter * iterations`` over the steps (Theil-Sen).

    The slope (the median of the pairwise slopes) is the marginal cost of one iteration,
    the intercept (the median of ``time - slope * iterations``) the fixed cost of a call:
    Python wrapper, setup of the solve, building the result. Being medians, both ignore
    the odd step that was preempted. NaN when the steps have fewer than two distinct
    iteration counts.
    """
    iters = np.asarray(iters, dtype=float)
    times = np.asarray(times, dtype=float)
    if np.unique(iters).size < 2:
        return math.nan, math.nan
    i, j = np.triu_indices(len(iters), k=1)
    keep = iters[i] != iters[j]
    slopes = (times[j][keep] - times[i][keep]) / (iters[j][keep] - iters[i][keep])
    slope = float(np.median(slopes))
    return slope, float(np.median(times - slope * iters))


def summarize(path, bp, traj, solver, engine, times, own_times, iters, statuses, u0s,
              max_iter_status):
    """One result row (keys :data:`ROW_KEYS`) from the per-step records of one solver.

    ``times`` are the wall-clock times (seconds) of the user's solve call(s) of each
    step, ``own_times`` the solver's own reported solve time, ``iters`` the iterations,
    ``statuses`` the status strings (``"solved"`` counts as solved, ``max_iter_status``
    as a max-iter hit), ``u0s`` the first inputs (steps, m).
    """
    times = np.asarray(times, dtype=float)
    iters = np.asarray(iters, dtype=float)
    err = np.max(np.abs(np.asarray(u0s) - traj.u0_ref), axis=1)
    total_iters = max(float(np.sum(iters)), 1.0)
    fit_iter, fit_call = fit_time_model(times, iters)
    row = dict(
        path=path, problem=bp.name, family=bp.family, sweep_value=bp.sweep_value,
        n=bp.n, m=bp.m, N=bp.N, steps=bp.steps, solver=solver, engine=engine,
        time_median=float(np.median(times)), time_p99=percentile(times, 99),
        time_max=float(np.max(times)),
        own_time_median=float(np.median(own_times)) if own_times is not None else math.nan,
        iter_median=float(np.median(iters)), iter_max=int(np.max(iters)),
        time_per_iter=float(np.sum(times)) / total_iters,
        own_time_per_iter=(float(np.sum(own_times)) / total_iters if own_times is not None
                           else math.nan),
        fit_time_per_iter=fit_iter, fit_time_per_call=fit_call,
        max_iter_hits=int(sum(s == max_iter_status for s in statuses)),
        unsolved=int(sum(s != "solved" for s in statuses)),
        u0_err_median=float(np.median(err)), u0_err_p99=percentile(err, 99),
        u0_err_max=float(np.max(err)),
        active_share=traj.active_share, reference=traj.reference,
        step_times=[round(float(v), 9) for v in times], step_iters=[int(v) for v in iters],
    )
    assert set(row) == set(ROW_KEYS)
    return row


def machine_info():
    """CPU model, cores and library versions, for the report header."""
    cpu = platform.processor() or "unknown"
    fields = {}
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "cpu family", "model", "cpu MHz") and key not in fields:
                    fields[key] = value.strip()
                if not line.strip() and fields:
                    break
    except OSError:
        pass
    if "model name" in fields:
        cpu = fields["model name"]
        extra = [f"family {fields['cpu family']} model {fields['model']}"
                 if "cpu family" in fields and "model" in fields else "",
                 f"{float(fields['cpu MHz']):.0f} MHz" if "cpu MHz" in fields else ""]
        cpu += "".join(f", {e}" for e in extra if e)
    import os
    info = {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform()}
    for mod in ("numpy", "scipy", "osqp", "clarabel"):
        try:
            info[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 (a missing or broken package is reported as such)
            info[mod] = "not installed"
    try:
        info["load_average"] = " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        info["load_average"] = "unknown"
    from importlib import metadata
    for dist in ("daqp", "piqp", "proxsuite"):
        try:
            info[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            info[dist] = "not installed"
    for var in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE", "OMP_NUM_THREADS"):
        info[var] = os.environ.get(var, "unset")
    return info


#: ``import tinympc`` in a fresh interpreter (issue 14's target), seconds.
IMPORT_TIME_TARGET = 0.3


def import_time(runs=5):
    """Seconds of ``import tinympc`` in a fresh interpreter: the fastest of ``runs`` (each its
    own process, timed inside it with ``perf_counter``); ``None`` when it cannot be run."""
    import subprocess
    import sys
    code = ("import time; t = time.perf_counter(); import tinympc; "
            "print(time.perf_counter() - t)")
    best = None
    for _ in range(runs):
        try:
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 timeout=60, check=True).stdout
            value = float(out.split()[-1])
        except (OSError, subprocess.SubprocessError, ValueError, IndexError):
            return None
        best = value if best is None else min(best, value)
    return best


def run_path(path, options, progress, solvers, summary):
    """The closed loops of one benchmark path, shared by every path.

    For each benchmark problem (:func:`tinympc.bench.problems.benchmark_problems` with
    ``options``): the reference trajectory (:func:`trajectory`, not timed), then each
    ``(label, run)`` of ``solvers`` with ``run(bp, traj) -> row``; ``summary(bp, rows)``
    gives the problem's progress line. Returns all rows, problem by problem.
    """
    from .problems import benchmark_problems

    bps = benchmark_problems(quick=options.quick, steps=getattr(options, "steps", None),
                             seed=getattr(options, "seed", 0),
                             families=getattr(options, "families", ("n", "m", "N", "quadrotor")))
    reference = getattr(options, "reference", "clarabel")
    rows = []
    progress.begin(path, len(bps))
    for bp in bps:
        progress.item(f"{bp.name} (n={bp.n}, m={bp.m}, N={bp.N}, {bp.steps} steps): reference")
        traj = trajectory(bp, reference)
        got = []
        for label, run in solvers:
            progress.item(f"{bp.name}: {label}")
            got.append(run(bp, traj))
        rows += got
        progress.done(summary(bp, got))
    progress.end()
    return rows
