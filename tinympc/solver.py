"""The solver: problem data -> caches -> engine -> solution.

:class:`TinyMPC` owns an :class:`~tinympc.problem.MPCProblem`, the Riccati caches of
every rho on the ladder (:mod:`tinympc.cache`), a :class:`~tinympc.workspace.Workspace`
and an engine that runs ADMM on it. It also offers the official ``tinympc`` Python
API (``TinyMPC()``, ``setup``, ``set_x0``, ..., ``solve()``), see :mod:`tinympc.compat`.
"""

import copy
import time
import warnings

import numpy as np

from . import compat
from .cache import build_caches, penalty_scales
from .engine import numpy_engine
from .engine.numpy_engine import first_transition_least
from .errors import DataError, SettingsError
from .polish import Polisher
from .problem import MPCProblem, stage_matrix
from .scaling import Scaling, ScaledDuals
from .settings import Settings
from .solution import (MAX_ITER_REACHED, PRIMAL_INFEASIBLE, SOLVED, DualSource, PolishedDuals,
                       Solution)
from .workspace import Workspace

_CACHE_SETTINGS = ("rho", "rho_ladder", "rho_scaling")
_SETUP_SETTINGS = ("scaling",)   # a change sets the solver up anew


_WARNED_NO_CORE = []


def _load_engine(name):
    if name in ("auto", "c"):
        try:
            from . import _core  # noqa: F401  (compiled C core)
            from .engine import c_engine
            return c_engine
        except ImportError:
            if name == "c":
                raise SettingsError("engine", "the compiled C core (tinympc._core) is not "
                                              "available in this installation") from None
            if not _WARNED_NO_CORE:   # once per process: "auto" falls back, not silently
                _WARNED_NO_CORE.append(True)
                warnings.warn("tinympc: the compiled C core (tinympc._core) is not available "
                              "in this installation; engine='auto' uses the NumPy reference "
                              "engine (same answers, much slower)", RuntimeWarning,
                              stacklevel=3)
    return numpy_engine


def first_transition_violation(prob, x0):
    """``(amount, description)`` of the stage-2 state row (a bound or a halfspace row) that
    the inputs of stage 1 miss by the most: ``x_2 = A_1 x0 + B_1 u_1 + f_1`` with ``u_1`` in
    its box reaches at best ``amount`` beyond the row (exact per row: a linear function over
    a box; the box contains u_1's set, so a positive amount proves the problem infeasible).
    ``(-inf, None)`` when no row is finite."""
    least = first_transition_least(prob, x0)
    r, n = int(np.argmax(least)), prob.n
    if not np.isfinite(least[r]):
        return -np.inf, None
    what = (f"x_max[{r}]" if r < n else f"x_min[{r - n}]" if r < 2 * n
            else f"x_halfspaces row {r - 2 * n}")
    return float(least[r]), (f"no input u_1 in its box brings x_2 within {what}: it stays "
                             f"at least {float(least[r]):.6g} beyond")


def _riccati_breakdown(p, cause):
    """The DataError of Riccati caches that floating point cannot hold: the cost-to-go grew
    beyond its range or accuracy over the horizon (a model unstable by orders of magnitude,
    or data of extreme size)."""
    radius = max(float(np.max(np.abs(np.linalg.eigvals(stage_matrix(p.A, k))), initial=0.0))
                 if np.isfinite(stage_matrix(p.A, k)).all() else np.inf
                 for k in range(p.N - 1 if p.time_varying else 1))
    return DataError("A", f"the Riccati recursion of the solver's caches broke down in floating "
                          f"point ({cause}): over N = {p.N} stages the cost-to-go grows like "
                          f"the spectral radius of A ({radius:.3g}) to the power 2 N; "
                          f"shorten the horizon or restate the model (its units, its "
                          f"time step)")


#: Solution.reason of a verified polish: x_1 = x0 is data (its stage-1 set is checked at the
#: primal tolerance, docs/algorithm.md "The problem"), so the conditions are the other stages'.
POLISHED_REASON = ("polished: the stated problem's KKT conditions hold to polish_tol (x_1 = x0 "
                   "as given, its stage-1 set checked at the primal tolerance)")


class TinyMPC(compat.OfficialAPI):
    """ADMM solver for an :class:`MPCProblem`.

    Parameters
    ----------
    problem : MPCProblem, optional
        The problem. Leave it out to use the official API's ``setup(...)``.
    settings : Settings, optional
        Solver settings; keyword arguments are applied on top (OSQP names accepted).

    Examples
    --------
    >>> solver = TinyMPC(MPCProblem(A, B, Q, R, N=20, u_min=-1, u_max=1))   # doctest: +SKIP
    >>> sol = solver.solve(x0)                                              # doctest: +SKIP
    >>> sol.status, sol.u[0]                                                # doctest: +SKIP
    """

    _cold_next = False      # the next solve starts cold (after a primal infeasible one)

    def __init__(self, problem=None, settings=None, **kwargs):
        self.problem = None
        self._x0 = None
        if problem is not None:
            self._setup(problem, settings, **kwargs)
        elif settings is not None or kwargs:
            raise DataError("problem", "settings were given without a problem")

    def __getstate__(self):
        """Pickled (and deep-copied) without the engine's binding, which unpickling makes
        anew: the copy has the problem, settings, caches and warm start of this solver."""
        state = dict(self.__dict__)
        state.pop("_bound", None)
        state.pop("_engine", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        if self.problem is not None:
            self._engine = _load_engine(self.settings.engine)
            self._bind()

    def __copy__(self):
        """An independent solver, as :func:`copy.deepcopy` makes (a shallow copy would share
        the problem, the workspace and the engine's state with this one)."""
        return copy.deepcopy(self)

    # ------------------------------------------------------------------ setup
    def _setup(self, problem, settings=None, **kwargs):
        if not isinstance(problem, MPCProblem):
            raise DataError("problem", f"must be an MPCProblem, got {type(problem).__name__}")
        if settings is not None and not isinstance(settings, Settings):
            raise SettingsError("settings", f"must be a Settings, got {type(settings).__name__}")
        # The solver's own, read-only copy: two solvers never share data, and a change of
        # the caller's arrays cannot leave the caches stale (changes go through update()).
        self.problem = problem.copy(frozen=True)
        self.settings = settings.copy() if settings is not None else Settings()
        self.settings.update(**kwargs)
        self._engine = _load_engine(self.settings.engine)
        self.setup_time = 0.0
        self.update_time = 0.0   # the last model update (update(A=...)): its cache rebuild
        self._set_scaling()
        self.workspace = Workspace(self._p)
        self.polisher = Polisher(self._p)
        self._build_caches()
        self._refresh_linear_terms()
        self.reset()

    def _set_scaling(self):
        """The problem the caches, engine and polish work on: :attr:`problem` itself, or its
        scaled copy (``Settings.scaling``, :mod:`tinympc.scaling`)."""
        self._scaling = Scaling.of(self.problem, self.settings.scaling)
        self._p = (self.problem if self._scaling is None
                   else self._scaling.problem(self.problem).copy(frozen=True))

    def _build_caches(self):
        start = time.perf_counter()
        self.caches = self._caches()
        self._rho_home = self.settings.rho_ladder.index(1.0)
        self._bind()
        self.setup_time = time.perf_counter() - start

    def _caches(self, problem=None):
        """The Riccati caches of the ladder for ``problem`` (the solver's own by default),
        with the penalties of ``rho_scaling``."""
        p = self._p if problem is None else problem
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                sx, su = penalty_scales(p, self.settings.rho_scaling)
                caches = build_caches(p, [r * sx for r in self.settings.rho_values],
                                      input_rho_ratio=su / sx)
        except (np.linalg.LinAlgError, ZeroDivisionError) as exc:
            raise _riccati_breakdown(p, exc) from None
        except ValueError as exc:
            if "infs or NaNs" not in str(exc):
                raise
            raise _riccati_breakdown(p, exc) from None
        if not all(np.isfinite(c.K).all() and np.isfinite(c.C1).all() for c in caches):
            raise _riccati_breakdown(p, "a non-finite gain")
        return caches

    def _bind(self):
        """The engine bound to the current problem, caches and workspace (owned here)."""
        self._bound = self._engine.bind(self._p, self.caches, self.workspace,
                                        previous=getattr(self, "_bound", None))

    def _refresh_linear_terms(self):
        q, r, const = self._p.linear_terms()
        self.workspace.q[...] = q
        self.workspace.r[...] = r
        self._cost_constant = const

    def _require_setup(self):
        if self.problem is None:
            raise DataError("problem", "the solver has no problem yet: pass an MPCProblem to "
                                       "TinyMPC(...) or call setup(...)")

    @property
    def rho(self):
        """The rho currently in use (from the cached ladder)."""
        self._require_setup()
        return self.caches[self.workspace.rho_index].rho

    @property
    def cache_bytes(self):
        """Memory of all Riccati caches, in bytes (float64)."""
        return sum(c.nbytes for c in self.caches)

    # ------------------------------------------------------------- updates
    def update(self, x_min=None, x_max=None, u_min=None, u_max=None, x_halfspaces=None,
               u_halfspaces=None, x_ref=None, u_ref=None, q=None, r=None, x_cones=None,
               u_cones=None, A=None, B=None, f=None, Q=None, R=None):
        """Change constraints, references and the model between solves (no new setup).

        ``A, B, f, Q, R`` (once or per stage, as in :class:`MPCProblem`): a new
        linearization. It rebuilds the Riccati caches (one backward sweep per rho of the
        ladder, timed in :attr:`update_time`) and the engine's model, and keeps the warm
        start: an LTV receding horizon passes the window's new A_k, B_k, f_k here before
        each solve (the shift moves the iterates, not the data). Cones that appear or go
        change the primal step's weights and rebuild the caches too.
        """
        self._require_setup()
        model = any(v is not None for v in (A, B, f, Q, R))
        constraints = (x_min, x_max, u_min, u_max, x_halfspaces, u_halfspaces, x_cones, u_cones)
        sets = any(v is not None for v in constraints)
        refs = any(v is not None for v in (x_ref, u_ref, q, r))
        sc = self._scaling
        if sc is not None:   # before anything changes
            sc.check_cones(self.problem, x_cones, u_cones)
        # Everything is validated (and the caches built) on shallow copies first, so that a
        # refused update changes nothing: the problems' set_* methods replace attributes,
        # never write into arrays.
        stated = copy.copy(self.problem)
        if model:
            stated.set_model(A=A, B=B, f=f, Q=Q, R=R)
        if sets:
            stated.set_constraints(*constraints)
        if refs:
            stated.set_references(x_ref=x_ref, u_ref=u_ref, q=q, r=r)
        p = stated if sc is None else copy.copy(self._p)
        if sc is not None:   # the stated data (validated, Qf re-derived) in scaled units
            if model:
                p.set_model(**sc.model(A=stated.A, B=stated.B, f=stated.f, Q=stated.Q,
                                       R=stated.R))
            if sets:
                p.set_constraints(**sc.stated_sets(stated, constraints))
            if refs:
                p.set_references(**sc.references(
                    x_ref=None if x_ref is None else stated.x_ref,
                    u_ref=None if u_ref is None else stated.u_ref,
                    q=None if q is None else stated.q, r=None if r is None else stated.r))
        caches = None
        if model or p.penalty_copies != self._p.penalty_copies:
            start = time.perf_counter()
            caches = self._caches(p)
            self.update_time = time.perf_counter() - start
        # nothing was refused: the solver's problems take the new data
        self.problem.__dict__.update(stated.__dict__)
        if sc is not None:
            self._p.__dict__.update(p.__dict__)
        p = self._p
        if model:
            self.polisher.model_changed(Q is not None or R is not None
                                        or self.problem.Qf_is_lqr)
        if sets:
            self.workspace.resize_halfspaces(p)
        if caches is not None:
            self.caches = caches
        if model or sets:
            self._bind()   # the new model and caches, the new sets (and multiplier arrays)
        if refs or (model and (Q is not None or R is not None or self.problem.Qf_is_lqr)):
            # q_eff = q - Q x_ref and r_eff = r - R u_ref follow Q (and Qf) and R: a new R
            # with an explicit Qf and a nonzero u_ref kept the old r_eff (polished, 0.18 off)
            self._refresh_linear_terms()

    def update_settings(self, **kwargs):
        """Change settings; a change of ``rho`` or ``rho_ladder`` rebuilds the caches."""
        self._require_setup()
        kwargs = self._official_settings(kwargs)   # official names (compat): flags, rho clip
        old = {k: getattr(self.settings, k) for k in _CACHE_SETTINGS + _SETUP_SETTINGS}
        trial = self.settings.copy().update(**kwargs)
        engine = _load_engine(trial.engine)
        if any(getattr(trial, k) != old[k] for k in _SETUP_SETTINGS):
            self._setup(self.problem, trial)     # the problem in other units: anew
            return
        self.settings = trial
        self._engine = engine
        if any(getattr(trial, k) != v for k, v in old.items()):
            self._build_caches()
            self.reset()
        else:
            self._bind()

    def warm_start(self, x=None, u=None):
        """Start the next solve from the state trajectory ``x`` (N, n) and inputs ``u`` (N-1, m)."""
        self._require_setup()
        ws, prob = self.workspace, self.problem
        if x is not None:
            x = np.asarray(x, dtype=np.float64)
            if x.shape != (prob.N, prob.n) or not np.all(np.isfinite(x)):
                raise DataError("x", f"must be a finite array of shape ({prob.N}, {prob.n})")
        if u is not None:
            u = np.asarray(u, dtype=np.float64)
            if u.shape != (prob.N - 1, prob.m) or not np.all(np.isfinite(u)):
                raise DataError("u", f"must be a finite array of shape ({prob.N - 1}, {prob.m})")
        if self._scaling is not None:
            x, u = self._scaling.to_scaled(x, u)
        if x is not None:
            for slack, dual in ((ws.z, ws.y), (ws.zc, ws.yc)):
                if len(slack):
                    slack[...] = x
                    dual[...] = 0.0
            ws.nu_x[...] = 0.0
        if u is not None:
            for slack, dual in ((ws.w, ws.g), (ws.wc, ws.gc)):
                if len(slack):
                    slack[...] = u
                    dual[...] = 0.0
            ws.nu_u[...] = 0.0
        ws.has_solution = True
        self._skip_shift = True
        self._cold_next = False

    def reset(self):
        """Forget the previous solution: the next solve starts cold at the initial rho."""
        self._require_setup()
        self.workspace.reset()
        self.workspace.rho_index = self._rho_home
        self._skip_shift = False
        self._cold_next = False

    def codegen(self, folder, verbose=False, *, use_float=True, x0=None, steps=20,
                constant_sets=False, force=False, polish=None, keep_factorization=True):
        """Write a standalone C99 project for this solver (see :func:`tinympc.codegen.codegen`).

        Also the official API's ``codegen(output_dir, verbose=False)``. The project holds
        the same C core the extension runs, the data as C arrays (caches of every rho on
        the ladder), ``tinympc_solver.h``, an example ``main.c`` and a Makefile with host
        and Cortex-M4F targets; ``use_float`` selects single precision, ``polish``
        polishing (default: the ``polishing`` setting, in double and in float),
        ``keep_factorization`` the polish's kept cost-to-go (RAM for fewer refactorisations).
        """
        from .codegen import codegen
        self._require_setup()
        return codegen(self, folder, use_float=use_float, x0=x0, steps=steps,
                       constant_sets=constant_sets, force=force, verbose=verbose, polish=polish,
                       keep_factorization=keep_factorization)

    # ---------------------------------------------------------------- solve
    def solve(self, x0=None, x_ref=None, u_ref=None):
        """Solve from the initial state ``x0`` and return a :class:`Solution`.

        ``x0`` may be left out when it was given by ``set_x0`` (official API). After the
        official ``setup(...)`` the result is the official dict
        (:class:`tinympc.compat.OfficialSolution`: keys ``states_all``, ``controls_all``,
        ``controls``; the Solution's attributes read through it).
        """
        self._require_setup()
        prob, ws, st = self.problem, self.workspace, self.settings
        if x0 is None:
            if self._x0 is None:
                raise DataError("x0", "no initial state: pass x0 or call set_x0 first")
            x0 = self._x0
        x0 = prob.check_x0(x0)
        if x_ref is not None or u_ref is not None:
            self.update(x_ref=x_ref, u_ref=u_ref)
        start = time.perf_counter()
        if not st.warm_start or self._cold_next:
            # after a primal infeasible solve too: ADMM's duals grow without bound on an
            # infeasible problem, and the next (feasible) problem would start from them
            self.reset()
        elif ws.has_solution and st.shift_warm_start and not self._skip_shift:
            self._bound.shift()
        self._skip_shift = False
        ws.x0[...] = x0 if self._scaling is None else x0 * self._scaling.s_x
        info = self._bound.solve(st, polisher=self.polisher)
        ws.has_solution = True
        status, polished, x0_feasible = info["status"], info["polished"], info["x0_feasible"]
        if self._scaling is not None and x0_feasible and polished is None:
            # The core checks x0 in its own (scaled) units, whose relative tolerance grows
            # with the scaled |x0|: the stated problem is checked in the stated units, by the
            # same function the NumPy engine runs (a verified polish is feasible to
            # polish_tol, so it never fails this check).
            tol = st.abs_pri_tol + st.rel_pri_tol * float(np.max(np.abs(x0)))
            if numpy_engine.x0_violation(prob, x0) > tol:
                status, x0_feasible = PRIMAL_INFEASIBLE, False
        self._cold_next = status == PRIMAL_INFEASIBLE
        if polished is not None:
            source = PolishedDuals(self._p, polished.duals)
        else:
            # Not polished: the engine's output, the input slack w (inside the input sets)
            # and the states it produces (on the dynamics; solved: in the state sets to the
            # states' primal tolerance, numpy_engine.output_states_hold).
            cache = self.caches[ws.rho_index]
            source = DualSource(self._p, ws, cache.rho, cache.rho_u)
        sol = Solution(status, ws.x.copy(), ws.u.copy(), info["iterations"],
                       info["primal_residual"], info["dual_residual"], info["rho"],
                       time.perf_counter() - start, info["rho_switches"],
                       prob.objective_function(), source, None, polished is not None,
                       self._reason(status, polished is not None, x0_feasible, x0))
        return self._present(sol if self._scaling is None else self._unscaled(sol))

    def _unscaled(self, sol):
        """A solution of the scaled problem in the stated problem's units (the input clipped
        to the stated box, which the scaled one meets exactly: only round-off moves)."""
        sc, us = self._scaling, self.problem.u_sets
        sol.x = sol.x / sc.s_x
        sol.u = np.clip(sol.u / sc.s_u, us.lower, us.upper)
        sol._dual_source = ScaledDuals(sol._dual_source, sc)
        return sol

    def _reason(self, status, polished, x0_feasible, x0):
        """Why the solve ended, in the user's terms (:attr:`Solution.reason`)."""
        st = self.settings
        if not x0_feasible:
            amount, what = self.problem.state_violation(0, x0)
            if amount > 0:
                return "x0 is outside the stage-1 state set: " + what
            return "the first transition cannot reach the stage-2 state set: " + \
                first_transition_violation(self.problem, x0)[1]
        if status == SOLVED:
            return (POLISHED_REASON if polished
                    else "ADMM's residuals meet the tolerances (not polished)")
        if status == PRIMAL_INFEASIBLE:
            return "a primal infeasibility certificate (the constraints cannot hold together)"
        if status == MAX_ITER_REACHED:
            return f"max_iter ({st.max_iter}) reached before the tolerances were met"
        return f"time_limit ({st.time_limit:g} s) reached"
