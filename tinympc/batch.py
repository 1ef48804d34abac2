"""Many solves at once: :func:`solve_batch` and :func:`simulate_batch`.

One MPC problem, K initial states. The states are cut into chunks; a chunk is one call
of the C core (``Core.solve_batch`` of ``tinympc/csrc/_coremodule.c``) that loops over its
states with the GIL released, so chunks run on several threads at once, each thread with
its own C workspace (a *lane*) over the shared, read-only problem data and Riccati caches.
Every state is solved as a fresh ``TinyMPC(problem, settings).solve(x0)`` would solve it
(cold start at the initial rho, no kept polish factorisation), so the results do not depend
on the number of threads or on the chunking. With ``client=`` (a ``dask.distributed``
Client) the chunks run on Dask's workers instead: the setup is sent to every worker once
(``client.scatter(..., broadcast=True)``), each worker builds its solver once, and Dask
schedules the chunks.

Without the compiled core (or with ``engine="numpy"``) the same results come from a
Python loop over the states (one thread).
"""

import copy
import math
import os
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor, as_completed

import numpy as np

from ._validate import float_array
from .errors import DataError, SettingsError
from .polish import Polisher
from .problem import MPCProblem
from .settings import Settings
from .solution import STATUSES
from .solver import TinyMPC
from .workspace import Workspace

#: The per-state arrays a warm-started closed loop keeps between solves, in the order of
#: ``BATCH_WARM_ARRAYS`` of _coremodule.c (what ``tiny_shift`` moves and the next solve reads).
WARM_FIELDS = ("z", "w", "y", "g", "nu_x", "nu_u", "zc", "yc", "wc", "gc")

#: Columns of the core's per-state integers (``BATCH_INTS`` of _coremodule.c).
_INTS = ("rc", "status", "iterations", "rho_index", "rho_switches", "polished",
         "polish_attempts")
_ERROR_EMPTY_SET = -1        # TINY_ERROR_EMPTY_SET of tinympc_core.h
_MAX_CHUNK = 1024            # states per chunk by default (progress, load balance)
_CHUNKS_PER_WORKER = 4

_WARNED_NO_CORE = []
_SETUPS_BUILT = [0]          # solvers built by _Setup in this process (Dask workers: tests)


def _status_code(status):
    """The core's status number of a Solution status (TINY_SOLVED = 1, ... in STATUSES order)."""
    return STATUSES.index(status) + 1


class BatchResult:
    """The solutions of a batch, stacked: row i belongs to ``X0[i]``.

    Attributes
    ----------
    status : (K,) str array
        The :class:`~tinympc.Solution` statuses (``"solved"``, ``"max_iter_reached"``,
        ``"time_limit_reached"``, ``"primal_infeasible"``); ``status_code`` the core's
        numbers (1..4 in that order).
    x, u : (K, N, n), (K, N-1, m)
        As :attr:`Solution.x` and :attr:`Solution.u` of each solve.
    iterations, rho_switches : (K,) int
    polished, solved : (K,) bool
    primal_residual, dual_residual, rho : (K,) float
    objective : (K,) float
        The stated cost of each solution (computed on first access).
    wall_time : float
        Seconds of the whole call; ``chunk_times`` the seconds each chunk's solves took
        where they ran (a Dask run: ``workers`` the number of Dask workers).
    """

    def __init__(self, problem, out, rho_values, x_ref, u_ref, wall_time, chunk_times, workers):
        self.status_code = out.ints[:, 1].copy()
        self.status = np.array(STATUSES)[self.status_code - 1]
        self.x, self.u = out.x, out.u
        self.iterations = out.ints[:, 2].astype(np.int64)
        self.rho = np.asarray(rho_values, dtype=np.float64)[out.ints[:, 3]]
        self.rho_switches = out.ints[:, 4].astype(np.int64)
        self.polished = out.ints[:, 5].astype(bool)
        self.primal_residual = out.reals[:, 0].copy()
        self.dual_residual = out.reals[:, 1].copy()
        self.wall_time = wall_time
        self.chunk_times = list(chunk_times)
        self.workers = workers
        self._problem, self._x_ref, self._u_ref = problem, x_ref, u_ref
        self._objective = None

    @property
    def solved(self):
        return self.status_code == _status_code(STATUSES[0])

    @property
    def objective(self):
        if self._objective is None:
            self._objective = np.array([
                _with_references(self._problem, self._x_ref, self._u_ref, i)
                .objective_function()(self.x[i], self.u[i]) for i in range(len(self))])
        return self._objective

    def __len__(self):
        return len(self.status)

    def __repr__(self):
        kinds, counts = np.unique(self.status, return_counts=True)
        summary = ", ".join(f"{k}: {c}" for k, c in zip(kinds, counts))
        return f"BatchResult({len(self)} states; {summary}; {self.wall_time:.3g} s)"


class SimulationResult:
    """K closed loops of ``steps`` steps (:func:`simulate_batch`).

    Attributes
    ----------
    x : (K, steps + 1, n)   the plant's states, ``x[:, 0] = X0``
    u : (K, steps, m)       the inputs applied (each solve's first input)
    status : (K, steps) str, iterations : (K, steps) int, polished : (K, steps) bool
    wall_time : float       seconds of the whole call
    """

    def __init__(self, x, u, status, iterations, polished, wall_time):
        self.x, self.u, self.status = x, u, status
        self.iterations, self.polished, self.wall_time = iterations, polished, wall_time

    def __repr__(self):
        K, steps = self.status.shape
        return (f"SimulationResult({K} loops x {steps} steps; solved "
                f"{np.mean(self.status == STATUSES[0]):.1%}; {self.wall_time:.3g} s)")


# ------------------------------------------------------------------------ arguments
def _with_references(problem, x_ref, u_ref, i):
    """``problem`` with the references of state ``i`` (a shallow copy: set_references
    replaces arrays, never writes into them), or ``problem`` itself without references."""
    if x_ref is None and u_ref is None:
        return problem
    view = copy.copy(problem)
    view.set_references(x_ref=None if x_ref is None else x_ref[i],
                        u_ref=None if u_ref is None else u_ref[i])
    return view


def _states(name, X0, n):
    X = np.ascontiguousarray(float_array(name, X0))
    if X.ndim != 2 or X.shape[1] != n:
        raise DataError(name, f"must have shape (K, {n}) (one initial state per row), "
                              f"got {X.shape}")
    bad = np.flatnonzero(~np.isfinite(X).all(axis=1))
    if bad.size:
        raise DataError(name, f"row {bad[0]} contains NaN or inf ({bad.size} such rows)")
    return X


def _references(name, ref, K, stages, dim):
    """Per-state references: (K, stages, dim), or (K, dim) for one value at every stage."""
    if ref is None:
        return None
    arr = np.ascontiguousarray(float_array(name, ref))
    if arr.shape not in ((K, stages, dim), (K, dim)):
        raise DataError(name, f"must have shape ({K}, {stages}, {dim}) or ({K}, {dim}) "
                              f"(one reference per state of X0), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DataError(name, "contains NaN or inf")
    return arr


def _workers(workers):
    if workers is None:
        try:
            return len(os.sched_getaffinity(0))
        except AttributeError:
            return os.cpu_count() or 1
    if isinstance(workers, (bool, np.bool_)) or not isinstance(workers, (int, np.integer)) \
            or workers < 1:
        raise SettingsError("workers", f"must be a positive integer or None (all cores), "
                                       f"got {workers!r}")
    return int(workers)


def _chunk_size(chunk_size, K, workers):
    if chunk_size is None:
        return max(1, min(_MAX_CHUNK, math.ceil(K / (_CHUNKS_PER_WORKER * workers))))
    if isinstance(chunk_size, (bool, np.bool_)) or not isinstance(chunk_size, (int, np.integer)) \
            or chunk_size < 1:
        raise SettingsError("chunk_size", f"must be a positive integer or None, got "
                                          f"{chunk_size!r}")
    return int(chunk_size)


# ------------------------------------------------------------------------ progress
def _progress_bar(enabled, total, what):
    """A bar with ``update(count)`` and ``close()``: tqdm, else rich, else an ImportError."""
    if not enabled:
        return _NoBar()
    try:
        import tqdm
        return tqdm.tqdm(total=total, unit=what)
    except ImportError:
        pass
    try:
        import rich.progress
        return _RichBar(rich.progress, total, what)
    except ImportError:
        pass
    raise ImportError("progress=True needs tqdm or rich (optional dependencies), and neither "
                      "is installed: pip install tqdm")


class _NoBar:
    def update(self, count):
        pass

    def close(self):
        pass


class _RichBar:
    def __init__(self, module, total, what):
        self._progress = module.Progress()
        self._progress.start()
        self._task = self._progress.add_task(what, total=total)

    def update(self, count):
        self._progress.advance(self._task, count)

    def close(self):
        self._progress.stop()


# ------------------------------------------------------------------------ the work
class _Out:
    """The core's outputs for a range of states (views into the whole batch's arrays)."""

    def __init__(self, K, N, n, m, arrays=None):
        if arrays is None:
            arrays = dict(x=np.empty((K, N, n)), u=np.empty((K, N - 1, m)),
                          ints=np.zeros((K, len(_INTS)), np.int32), reals=np.empty((K, 2)))
        self.__dict__.update(arrays)

    def rows(self, a, b):
        return _Out(0, 0, 0, 0, {k: v[a:b] for k, v in vars(self).items()})

    def put(self, a, b, part):
        for k, v in vars(self).items():
            v[a:b] = getattr(part, k)


class _Warm:
    """Per-state warm starts of closed loops: the arrays of :data:`WARM_FIELDS` and an
    int32 (K, 2) of ``rho_index`` and ``has_solution``, as K fresh solvers start."""

    def __init__(self, solver, K, arrays=None):
        if arrays is None:
            ws = solver.workspace
            arrays = {name: np.zeros((K,) + getattr(ws, name).shape) for name in WARM_FIELDS}
            arrays["state"] = np.zeros((K, 2), np.int32)
            arrays["state"][:, 0] = solver._rho_home
            # the polish's last verified set: the core's masks (none yet), the NumPy
            # engine's ActiveSets
            verified = None if ws.polish is None else ws.polish.verified
            arrays["verified"] = (None if verified is None
                                  else np.zeros((K, verified.size), verified.dtype))
            arrays["verified_set"] = np.full(K, None, dtype=object)
        self.__dict__.update(arrays)

    def rows(self, a, b):
        return _Warm(None, 0, {k: None if v is None else v[a:b] for k, v in vars(self).items()})

    def as_tuple(self):
        return tuple(getattr(self, name) for name in WARM_FIELDS) + (self.state, self.verified)


class _Setup:
    """What the solves of a batch need: the problem and settings (what is pickled, e.g. to
    Dask's workers, once per worker) and, built where the solves run on first use, the
    solver (its Riccati caches, the core's settings) and the lanes: one C workspace per
    thread running a chunk."""

    def __init__(self, problem, settings):
        if settings.scaling != "none":
            raise SettingsError("scaling", f"solve_batch and simulate_batch run the problem as "
                                           f"stated: scaling must be 'none', got "
                                           f"{settings.scaling!r}")
        self.problem, self.settings = problem, settings
        self._lock = threading.RLock()
        self._solver = None
        self._free = []

    def __getstate__(self):
        return {"problem": self.problem, "settings": self.settings}

    def __setstate__(self, state):
        self.__init__(state["problem"], state["settings"])

    @property
    def solver(self):
        with self._lock:
            if self._solver is None:
                self._solver = TinyMPC(self.problem, self.settings)
                _SETUPS_BUILT[0] += 1
                self.compiled = self._solver._engine.__name__.endswith(".c_engine")
                if self.compiled:
                    from .engine import c_engine
                    self._core_settings = c_engine.core_settings(self._solver.settings,
                                                                 self._solver.polisher)
        return self._solver

    def _lane(self):
        """A free C workspace over the solver's data, or a new one."""
        with self._lock:
            if self._free:
                return self._free.pop()
        from .engine import c_engine
        solver = self.solver
        ws = Workspace(solver.problem)
        ws.q[...], ws.r[...] = solver.workspace.q, solver.workspace.r
        return c_engine._Binding(solver.problem, solver._bound.packed, ws).core

    def run(self, X0, x_ref, u_ref, out, warm=None):
        """Solve the states ``X0`` into ``out`` (a chunk); returns the seconds it took."""
        start = time.perf_counter()
        solver = self.solver
        prob, st = solver.problem, solver.settings
        if not self.compiled:
            with self._lock:
                self._run_python(X0, x_ref, u_ref, out, warm)
            return time.perf_counter() - start
        q = r = None
        if x_ref is not None or u_ref is not None:
            terms = [_with_references(prob, x_ref, u_ref, i).linear_terms()
                     for i in range(len(X0))]
            q = np.array([t[0] for t in terms])
            r = np.array([t[1] for t in terms])
        core = self._lane()
        try:
            core.solve_batch(solver._rho_home, self._core_settings, bool(st.polishing),
                             bool(st.shift_warm_start), X0, q, r,
                             None if warm is None else warm.as_tuple(),
                             out.x, out.u, out.ints, out.reals)
        finally:
            with self._lock:
                self._free.append(core)
        return time.perf_counter() - start

    def _run_python(self, X0, x_ref, u_ref, out, warm):
        """The fallback: the solver's own solve, state after state, each as a fresh solver
        (or its closed loop's warm start) would start."""
        solver = self.solver
        ws = solver.workspace
        for i, x0 in enumerate(X0):
            if warm is None:
                solver.reset()
            else:
                for name in WARM_FIELDS:
                    getattr(ws, name)[...] = getattr(warm, name)[i]
                ws.rho_index, ws.has_solution = int(warm.state[i, 0]), bool(warm.state[i, 1])
                ws.verified_set = warm.verified_set[i]
                solver._skip_shift = solver._cold_next = False
            solver.polisher = Polisher(solver.problem)   # no kept factorisation
            if x_ref is not None or u_ref is not None:
                solver.update(x_ref=None if x_ref is None else x_ref[i],
                              u_ref=None if u_ref is None else u_ref[i])
            sol = solver.solve(x0)
            out.x[i], out.u[i] = sol.x, sol.u
            out.ints[i] = (0, _status_code(sol.status), sol.iterations, ws.rho_index,
                           sol.rho_switches, sol.polished, 0)
            out.reals[i] = sol.primal_residual, sol.dual_residual
            if warm is not None:
                if solver._cold_next:        # after a primal infeasible solve
                    solver.reset()
                for name in WARM_FIELDS:
                    getattr(warm, name)[i] = getattr(ws, name)
                warm.state[i] = ws.rho_index, ws.has_solution
                warm.verified_set[i] = ws.verified_set


def _setup(problem, settings):
    if not isinstance(problem, MPCProblem):
        raise DataError("problem", f"must be an MPCProblem, got {type(problem).__name__}")
    if settings is not None and not isinstance(settings, Settings):
        raise SettingsError("settings", f"must be a Settings, got {type(settings).__name__}")
    setup = _Setup(problem.copy(frozen=True), settings.copy() if settings is not None
                   else Settings())
    setup.solver   # build here: bad data or settings fail now, in the caller's terms
    if not setup.compiled and setup.settings.engine != "numpy" and not _WARNED_NO_CORE:
        _WARNED_NO_CORE.append(True)
        warnings.warn("tinympc: the compiled C core (tinympc._core) is not available; "
                      "solve_batch and simulate_batch run a Python loop of solves on one "
                      "core (same answers, much slower)", RuntimeWarning, stacklevel=3)
    return setup


def _chunks(K, size):
    return [(a, min(K, a + size)) for a in range(0, K, size)]


def _run_local(setup, X0, x_ref, u_ref, out, warm, workers, size, bar):
    """The chunks on ``workers`` threads (the calling thread alone for one)."""
    def job(a, b):
        return setup.run(X0[a:b], None if x_ref is None else x_ref[a:b],
                         None if u_ref is None else u_ref[a:b], out.rows(a, b),
                         None if warm is None else warm.rows(a, b))

    chunks = _chunks(len(X0), size)
    if not setup.compiled:
        workers = 1   # the Python fallback holds the GIL: threads would only wait
    times = []
    if workers == 1 or len(chunks) == 1:
        for a, b in chunks:
            times.append(job(a, b))
            bar.update(b - a)
        return times
    with ThreadPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(job, a, b): b - a for a, b in chunks}
        for fut in as_completed(futures):
            times.append(fut.result())
            bar.update(futures[fut])
    return times


def _dask_chunk(setup, X0, x_ref, u_ref):
    """One chunk on a Dask worker (``setup`` is the worker's copy, kept between chunks)."""
    solver = setup.solver
    out = _Out(len(X0), solver.problem.N, solver.problem.n, solver.problem.m)
    seconds = setup.run(X0, x_ref, u_ref, out)
    return out, seconds


def _run_dask(client, setup, X0, x_ref, u_ref, out, size, bar):
    try:
        from distributed import as_completed as dask_completed
    except ImportError:
        raise ImportError("client= needs dask.distributed: pip install \"dask[distributed]\"") \
            from None
    if not (hasattr(client, "scatter") and hasattr(client, "submit")):
        raise DataError("client", f"must be a dask.distributed Client, got "
                                  f"{type(client).__name__}")
    remote = client.scatter(setup, broadcast=True, hash=False)
    futures = {}
    for a, b in _chunks(len(X0), size):
        fut = client.submit(_dask_chunk, remote, X0[a:b], None if x_ref is None else x_ref[a:b],
                            None if u_ref is None else u_ref[a:b], pure=False)
        futures[fut] = (a, b)
    times = []
    for fut in dask_completed(list(futures)):
        part, seconds = fut.result()
        a, b = futures[fut]
        out.put(a, b, part)
        times.append(seconds)
        bar.update(b - a)
    return times


def _raise_empty_sets(out):
    bad = np.flatnonzero(out.ints[:, 0] == _ERROR_EMPTY_SET)
    if bad.size:
        raise FloatingPointError(f"empty constraint set met during projection (the solve of "
                                 f"X0[{bad[0]}], {bad.size} state(s) in all)")


# ------------------------------------------------------------------------ the API
def solve_batch(problem, X0, settings=None, workers=None, client=None, progress=False,
                x_ref=None, u_ref=None, chunk_size=None):
    """Solve ``problem`` from every initial state in ``X0`` (K, n); returns a :class:`BatchResult`.

    Row i is what ``TinyMPC(problem, settings).solve(X0[i], x_ref=x_ref[i], u_ref=u_ref[i])``
    returns (a fresh solver: cold start), whatever ``workers``, ``client`` or
    ``chunk_size``.

    Parameters
    ----------
    workers : int, optional
        Threads solving chunks at once (default: every core this process may use).
    client : dask.distributed.Client, optional
        Run the chunks on Dask's workers (the setup is sent once to each); leave
        ``workers`` out then.
    progress : bool
        Show a progress bar (needs tqdm or rich).
    x_ref, u_ref : array_like, optional
        Per-state references: (K, N, n) / (K, N-1, m), or (K, n) / (K, m) for the same value
        at every stage.
    chunk_size : int, optional
        States per chunk (one C call each; default: about four chunks per worker, at most
        1024 states).
    """
    start = time.perf_counter()
    setup = _setup(problem, settings)
    prob = setup.solver.problem
    X = _states("X0", X0, prob.n)
    K = len(X)
    xr = _references("x_ref", x_ref, K, prob.N, prob.n)
    ur = _references("u_ref", u_ref, K, prob.N - 1, prob.m)
    if client is not None and workers is not None:
        raise SettingsError("workers", "with client=, Dask's workers run the chunks: leave "
                                       "workers=None")
    nworkers = len(client.scheduler_info()["workers"]) if client is not None \
        else _workers(workers)
    size = _chunk_size(chunk_size, K, max(1, nworkers))
    bar = _progress_bar(progress, K, "solve")
    out = _Out(K, prob.N, prob.n, prob.m)
    try:
        if client is not None:
            times = _run_dask(client, setup, X, xr, ur, out, size, bar)
        else:
            times = _run_local(setup, X, xr, ur, out, None, nworkers, size, bar)
    finally:
        bar.close()
    _raise_empty_sets(out)
    rhos = [c.rho for c in setup.solver.caches]
    return BatchResult(prob, out, rhos, xr, ur, time.perf_counter() - start, times, nworkers)


def simulate_batch(problem, X0, plant, steps, settings=None, workers=None, progress=False,
                   x_ref=None, u_ref=None, chunk_size=None):
    """K closed loops at once: at each of ``steps`` steps solve from every state, apply each
    solution's first input to the plant, ``X_next = plant(X, U)`` ((K, n), (K, m) arrays:
    a vectorized NumPy function of all K states). Returns a :class:`SimulationResult`.

    Each loop is warm started from its own previous solve as its own ``TinyMPC`` would be
    (``warm_start``, ``shift_warm_start``): loop i gives what a solver of its own calling
    ``solve(x)`` at each step gives. Other arguments as :func:`solve_batch`.
    """
    start = time.perf_counter()
    setup = _setup(problem, settings)
    solver = setup.solver
    prob, st = solver.problem, solver.settings
    X = _states("X0", X0, prob.n)
    K = len(X)
    if not callable(plant):
        raise DataError("plant", f"must be a function plant(X, U) -> X_next, got "
                                 f"{type(plant).__name__}")
    if isinstance(steps, (bool, np.bool_)) or not isinstance(steps, (int, np.integer)) \
            or steps < 1:
        raise DataError("steps", f"must be a positive integer, got {steps!r}")
    xr = _references("x_ref", x_ref, K, prob.N, prob.n)
    ur = _references("u_ref", u_ref, K, prob.N - 1, prob.m)
    nworkers = _workers(workers)
    size = _chunk_size(chunk_size, K, nworkers)
    warm = _Warm(solver, K) if st.warm_start else None
    xs = np.empty((K, steps + 1, prob.n))
    us = np.empty((K, steps, prob.m))
    status = np.empty((K, steps), dtype=np.array(STATUSES).dtype)
    iterations = np.empty((K, steps), np.int64)
    polished = np.empty((K, steps), bool)
    xs[:, 0] = X
    bar = _progress_bar(progress, K * steps, "solve")
    try:
        for t in range(steps):
            out = _Out(K, prob.N, prob.n, prob.m)
            _run_local(setup, X, xr, ur, out, warm, nworkers, size, bar)
            _raise_empty_sets(out)
            res = BatchResult(prob, out, [c.rho for c in solver.caches], xr, ur, 0.0, [],
                              nworkers)
            status[:, t], iterations[:, t], polished[:, t] = (res.status, res.iterations,
                                                              res.polished)
            us[:, t] = res.u[:, 0]
            X = _plant_step(plant, X, us[:, t].copy(), t)
            xs[:, t + 1] = X
    finally:
        bar.close()
    return SimulationResult(xs, us, status, iterations, polished, time.perf_counter() - start)


def _plant_step(plant, X, U, t):
    X_next = plant(X.copy(), U)
    if np.iscomplexobj(X_next):       # NumPy would drop the imaginary part with a warning
        raise DataError("plant", f"returned complex values at step {t + 1}: the next states "
                                 "must be real")
    try:
        X_next = np.array(X_next, dtype=np.float64, order="C")
    except (TypeError, ValueError) as exc:
        raise DataError("plant", f"returned something that is not a float array at step "
                                 f"{t + 1} ({exc})") from None
    if X_next.shape != X.shape:
        raise DataError("plant", f"returned shape {X_next.shape} at step {t + 1}, expected "
                                 f"{X.shape} (the next state of every loop)")
    bad = np.flatnonzero(~np.isfinite(X_next).all(axis=1))
    if bad.size:
        raise DataError("plant", f"returned NaN or inf at step {t + 1} for loop {bad[0]} "
                                 f"({bad.size} loops)")
    return X_next
