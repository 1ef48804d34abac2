"""The CVXPY solver interfaces ``TINYMPC`` (a :class:`cvxpy...QpSolver`) and
``TINYMPCConic`` (a :class:`cvxpy...ConicSolver` for problems with second-order cones, whose
SOC rows :class:`tinympc.structure.ConeStructure` reads as per-stage cones), one name.

CVXPY reduces a problem to the QP (``QpSolver.apply``)

    minimize 1/2 v'P v + q'v   s.t.   A v = b,   F v <= g,   lb <= v <= ub

(``lb``/``ub`` from Variable attributes such as ``bounds=``, since this interface
sets ``BOUNDED_VARIABLES``), stacking every Variable and every auxiliary variable
of its canonicalisation into ``v``. :meth:`TINYMPC.solve_via_data` hands that QP to
the structure detector (:func:`tinympc.structure.detect`), which recovers the MPC
problem (dynamics, weights, per-stage sets), the initial state and references;
the TinyMPC ADMM solver (Nguyen et al., ICRA 2024) solves it and the detector maps
the solution and duals back to ``v`` and to the rows of ``A`` and ``F``, in the
sign convention CVXPY's OSQP interface uses (``P v + q + A'y + F'z + z_box = 0``,
``z >= 0``).

Re-solves of a DPP problem (new Parameter values for x0 or references) keep the
solver in CVXPY's per-problem ``solver_cache``: while the detected structure
(dynamics, weights, constraint matrices) is unchanged, the Riccati caches are not
rebuilt and the solve is warm-started from the previous one, as CVXPY's OSQP
interface does with its ``solver.update``.

Option names are OSQP's or :class:`tinympc.Settings`', treated as the table of
:mod:`tinympc.options` says (the same for every entry point), with CVXPY's OSQP defaults
(:data:`CVXPY_OSQP_DEFAULTS`); an unknown, invalid or refused option raises
:class:`cvxpy.error.SolverError`.
"""

import time
import weakref

import numpy as np
import scipy.sparse as sp

import cvxpy.interface as intf
import cvxpy.settings as s
from cvxpy.error import SolverError
from cvxpy.reductions.solution import Solution, failure_solution
from cvxpy.reductions.solvers import utilities
from cvxpy.constraints import SOC
from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver
from cvxpy.reductions.solvers.qp_solvers.qp_solver import QpSolver

from .. import solution as _sol
from ..errors import DataError, NotMPCStructuredError, SettingsError
from ..options import settings_from_osqp
from ..settings import Settings

#: CVXPY's OSQP interface overrides OSQP's defaults with these; so do we.
CVXPY_OSQP_DEFAULTS = {"eps_abs": 1e-5, "eps_rel": 1e-5, "max_iter": 10000}

#: Options that only steer this interface (not the ADMM settings).
INTERFACE_OPTIONS = frozenset({"use_quad_obj"})

#: A solve that stopped on max_iter / time_limit is reported ``optimal_inaccurate``
#: when its residuals are within this factor of the tolerances (OSQP's rule for
#: ``solved inaccurate``), ``user_limit`` otherwise.
INACCURATE_FACTOR = 10.0



_CHECKED_OPTIONS = {}      # (options, verbose) -> keywords, for options already validated


def settings_from_options(solver_opts, verbose=False):
    """Translate CVXPY ``solver_opts`` (OSQP names) into :class:`tinympc.Settings` keywords.

    Returns
    -------
    dict
        Keyword arguments for :class:`tinympc.Settings` / :class:`tinympc.TinyMPC`.

    Raises
    ------
    cvxpy.error.SolverError
        For an unknown option or an invalid value (message of the
        :class:`tinympc.SettingsError`).
    """
    given = {k: v for k, v in (solver_opts or {}).items() if k not in INTERFACE_OPTIONS}
    try:
        key = (tuple(sorted(given.items())), bool(verbose))
        hash(key)
    except TypeError:                    # an unhashable value: validated every time
        key = None
    if key in _CHECKED_OPTIONS:          # a re-solve with the same options (no warning again)
        return dict(_CHECKED_OPTIONS[key])
    try:
        opts = dict(CVXPY_OSQP_DEFAULTS, **settings_from_osqp(given, who="TINYMPC",
                                                              stacklevel=5))
        if verbose:
            opts["verbose"] = True
        Settings(**opts)
    except SettingsError as exc:
        raise SolverError(f"TINYMPC: invalid solver option: {exc}") from exc
    # (options ignored with a warning are dropped from opts: those warn on every solve)
    if key is not None and set(given) <= set(opts) and len(_CHECKED_OPTIONS) < 256:
        _CHECKED_OPTIONS[key] = dict(opts)
    return opts


def _bounds(data, key, n, fill):
    v = data.get(key)
    if v is None:
        return np.full(n, fill)
    return np.asarray(v, dtype=np.float64).reshape(n)


def _csc(M):
    """``M`` as a CSC sparse array or matrix: CVXPY's own when it is one already (re-wrapping
    it costs a format check per matrix on every re-solve)."""
    if sp.issparse(M) and M.format == "csc":
        return M
    return sp.csc_array(M)


def _key(P, F, A, g, lb, ub, soc):
    """The structure of the problem data, as probes (:func:`tinympc.structure.fingerprint`):
    the QP's, and with cones their dimensions and the fingerprint of their rows."""
    from ..structure import fingerprint
    qp = fingerprint(P, F, A, g, lb, ub, copy=False)
    if soc is None:
        return (qp,)
    return (qp, tuple(soc[2]), fingerprint(soc[0], None, None, copy=False))


class _CacheEntry:
    """What TINYMPC keeps in CVXPY's ``solver_cache`` between solves of one problem."""

    __slots__ = ("key", "structure", "solver", "setups", "n_auxiliary")

    def __init__(self, key, structure, setups=0):
        self.key = key
        self.structure = structure
        self.solver = None
        self.setups = setups
        self.n_auxiliary = None


class _Interface:
    """What the two CVXPY interfaces of TinyMPC share: the solve on the detected structure
    and the inversion (duals in CVXPY's sign convention, as for OSQP and Clarabel)."""

    MIP_CAPABLE = False
    BOUNDED_VARIABLES = True

    STATUS_MAP = {
        _sol.SOLVED: s.OPTIMAL,
        _sol.MAX_ITER_REACHED: s.USER_LIMIT,
        _sol.TIME_LIMIT_REACHED: s.USER_LIMIT,
        _sol.PRIMAL_INFEASIBLE: s.INFEASIBLE,
    }

    def name(self):
        return "TINYMPC"

    def import_solver(self) -> None:
        import tinympc  # noqa: F401

    def supports_quad_obj(self) -> bool:
        return True

    def cite(self, data):
        return ("@inproceedings{nguyen2024tinympc,\n"
                "  title={TinyMPC: Model-Predictive Control on Resource-Constrained "
                "Microcontrollers},\n"
                "  author={Nguyen, Khai and Schoedel, Sam and Alavilli, Anoushka and "
                "Plancher, Brian and Manchester, Zachary},\n"
                "  booktitle={IEEE International Conference on Robotics and Automation (ICRA)},\n"
                "  year={2024}\n}\n")

    # ------------------------------------------------------------------ solve
    def _solve(self, data, qp, soc, warm_start, verbose, solver_opts, solver_cache):
        """Detect (or update) the structure of ``qp`` = (P, q, A, b, F, g, lb, ub) with the
        cone rows ``soc`` = (C, d, dims) or ``None``, and solve."""
        opts = settings_from_options(solver_opts, verbose)
        from .. import structure as _structure

        P, q, A, b, F, g, lb, ub = qp
        # One structure (and solver) per CVXPY problem, kept in its solver cache like
        # CVXPY's OSQP interface keeps its OSQP object: a re-solve with the same matrices
        # (new Parameter values for x0, references or bounds) only updates the vectors.
        start = time.perf_counter()
        key = _key(P, F, A, g, lb, ub, soc)
        entry = solver_cache.get(self.name()) if solver_cache is not None else None
        try:
            if entry is not None and entry.key == key:
                vectors = (q, g, b, lb, ub) + (() if soc is None else (soc[1],))
                structure = entry.structure.update(*vectors)
                same_key = True
            else:
                structure = _structure.detect(P, q, F, g, A, b, lb, ub, soc=soc,
                                              verbose=verbose, auxiliaries_first=True)
                frozen = tuple(k.frozen() if hasattr(k, "frozen") else k for k in key)
                entry = _CacheEntry(frozen, structure, (entry.setups if entry else 0))
                if solver_cache is not None:
                    solver_cache[self.name()] = entry
                same_key = False
        except NotMPCStructuredError as exc:
            exc = _in_cvxpy_terms(exc, data.get(s.PARAM_PROB))
            raise SolverError(f"TINYMPC: {exc}") from exc
        except DataError as exc:
            raise SolverError(f"TINYMPC: invalid problem data: {exc}") from exc
        detect_time = time.perf_counter() - start

        solver = None
        if structure.problem is not None:     # None: inconsistent bounds (infeasible QP)
            try:
                solver = structure.solver(**opts)
            except (SettingsError, DataError) as exc:
                raise SolverError(f"TINYMPC: {exc}") from exc
            reused = same_key and solver is entry.solver
            if not reused:
                entry.setups += 1
            entry.solver = solver
            if not warm_start:
                solver.reset()
        else:
            reused = same_key
        setup_time = time.perf_counter() - start

        res = structure.solve(**opts)
        sol = res.solution
        status = self.STATUS_MAP.get(res.status, s.SOLVER_ERROR)
        if status == s.USER_LIMIT and _nearly_solved(sol, solver.settings, res):
            status = s.OPTIMAL_INACCURATE
        extra = {
            "status": res.status,
            "qp_result": res,          # the detector's QPResult (QP residuals on demand)
            "setup_reused": bool(reused),
            "setups": entry.setups,
            "detect_time": detect_time,
            "problem": structure.problem,
            "structure": structure,
            "solution": sol,
        }
        if sol is not None:
            extra.update(primal_residual=sol.primal_residual, dual_residual=sol.dual_residual,
                         rho=sol.rho, rho_switches=sol.rho_switches, polished=sol.polished,
                         engine=getattr(solver._engine, "__name__", "?").rsplit(".", 1)[-1])
        v, y, z = res.x, res.y, res.z
        objective = None if v is None else res.obj     # the QP's own 1/2 v'Pv + q'v
        if entry.n_auxiliary is None:
            entry.n_auxiliary = len(structure.auxiliary)
        extra["eliminated_auxiliary"] = entry.n_auxiliary
        if y is not None:
            y = np.concatenate([y, z] + ([] if res.z_soc is None else [res.z_soc]))
        return {"status": status, "x": v, "y": y, "objective": objective,
                "solve_time": res.solve_time, "setup_time": 0.0 if reused else setup_time,
                "num_iters": res.iterations, "extra": extra}

    def invert(self, solution, inverse_data):
        attr = {s.SOLVE_TIME: solution["solve_time"], s.SETUP_TIME: solution["setup_time"],
                s.NUM_ITERS: solution["num_iters"], s.EXTRA_STATS: solution["extra"]}
        status = solution["status"]
        if status not in s.SOLUTION_PRESENT:
            return failure_solution(status, attr)
        n_eq = inverse_data[self.DIMS].zero
        y = solution["y"]
        plans = inverse_data.get(DUAL_PLAN)
        if plans is not None:                 # a re-application's: worked out once
            dual_vars = _dual_values(y[:n_eq], plans[0])
            dual_vars.update(_dual_values(y[n_eq:], plans[1]))
        else:
            dual_vars = utilities.get_dual_values(y[:n_eq], utilities.extract_dual_value,
                                                  inverse_data[self.EQ_CONSTR])
            dual_vars.update(utilities.get_dual_values(y[n_eq:], utilities.extract_dual_value,
                                                       inverse_data[self.NEQ_CONSTR]))
        primal_vars = {self.VAR_ID: solution["x"]}
        opt_val = solution["objective"] + inverse_data[s.OFFSET]
        return Solution(status, opt_val, primal_vars, dual_vars, attr)


def _close(a, b):
    """``a`` and ``b`` (arrays or ``None``) agree: the same infinite entries, the finite ones
    to rounding (CVXPY sums the same products in another order)."""
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        return False
    fa = np.isfinite(a)
    if not np.array_equal(fa, np.isfinite(b)) or not np.array_equal(a[~fa], b[~fa]):
        return False
    scale = 1.0 + float(np.max(np.abs(b[fa]), initial=0.0))
    return float(np.max(np.abs(a[fa] - b[fa]), initial=0.0)) <= 1e-12 * scale


#: The key of :class:`_Reapply`'s inverse data holding :func:`_dual_plan` of its constraints.
DUAL_PLAN = "tinympc_dual_plan"


def _dual_plan(constraints):
    """``(constraint id, start, stop)`` of each constraint's slice of the duals, in order."""
    plan, offset = [], 0
    for c in constraints:
        size = int(c.size)
        plan.append((c.id, offset, offset + size))
        offset += size
    return plan


def _dual_values(y, plan):
    """CVXPY's ``get_dual_values(y, extract_dual_value, constraints)`` along a
    :func:`_dual_plan`: each constraint's slice of ``y``, a scalar for a constraint of size
    one."""
    return {cid: (y[a:b] if b - a != 1 else intf.scalar_value(y[a:b])) for cid, a, b in plan}


class _Reapply:
    """CVXPY's data of one compiled DPP problem at new Parameter values, when no Parameter
    enters a matrix (P, and the constraint matrix): the matrices of the first call, and only
    the vectors (the linear cost, the constraints' right-hand sides, the objective's
    offset, parametric bounds) computed again, by one sparse product with the parameter
    vector (CVXPY's own tensors, read by :class:`~tinympc.cvxpy_plugin.codegen.QPVectors`).
    CVXPY's ``apply`` rebuilds every matrix from its tensors on each re-solve (most of a DPP
    re-solve of an MPC problem, whose Parameters are x0 and references).

    ``keys`` say where the vectors go: CVXPY's QP data (``q``; ``b`` of ``A v = b`` and
    ``g`` of ``F v <= g``) or its conic data (``c``; ``b`` of every cone's rows, the
    equalities first: :data:`CONIC_KEYS`).

    Built from the first call's data and checked against it: a problem whose vectors this
    does not reproduce (or whose matrices depend on a Parameter) is left to CVXPY's
    ``apply`` (:meth:`of` returns ``None``)."""

    #: QpSolver's data: the linear cost, the equalities' and the inequalities' right-hand
    #: sides (QPVectors' q, b, h).
    QP_KEYS = {"q": s.Q, "b": s.B, "h": s.G}
    #: ConicSolver's data: the linear cost and every cone row's offset (QPVectors with no
    #: equality rows: its h).
    CONIC_KEYS = {"q": s.C, "h": s.B}

    _known = weakref.WeakKeyDictionary()        # ParamConeProg -> _Reapply or False

    def __init__(self, data, inv_data, keys):
        from .codegen import ParameterVector, QPVectors
        param_prob = data[s.PARAM_PROB]         # the program CVXPY applied (formatted)
        self.pvec = ParameterVector(param_prob, unique_names=False)
        n_eq = int(data["n_eq"]) if keys is self.QP_KEYS else 0
        self.vectors = QPVectors(param_prob, n_eq, self.pvec)
        cols = param_prob.param_id_to_col
        self.params = [(p, int(cols[p.id]), int(p.size)) for p in param_prob.parameters]
        self.data, self.keys = data, keys
        self.inv_data = dict(inv_data)
        self.inv_data[DUAL_PLAN] = (_dual_plan(inv_data[QpSolver.EQ_CONSTR]),
                                    _dual_plan(inv_data[QpSolver.NEQ_CONSTR]))
        self.tensor_bounds = (param_prob.lb_tensor is not None, param_prob.ub_tensor is not None)
        p = self.values()
        out = None if p is None else self.vectors.all(p)
        if out is None or not (all(_close(out[name], data[key]) for name, key in keys.items())
                               and _close(np.squeeze(out["d"]), inv_data[s.OFFSET])):
            raise ValueError("the parameter-to-vector map does not reproduce CVXPY's data")
        for key, given, name in ((s.LOWER_BOUNDS, self.tensor_bounds[0], "lb"),
                                 (s.UPPER_BOUNDS, self.tensor_bounds[1], "ub")):
            if given and not _close(out[name], data[key]):
                raise ValueError("the parameter-to-bounds map does not reproduce CVXPY's data")

    @classmethod
    def of(cls, param_prob):
        """The re-application of ``param_prob`` (``None`` before its first call or when CVXPY's
        own is needed)."""
        return cls._known.get(param_prob) or None

    @classmethod
    def remember(cls, param_prob, data, inv_data, keys):
        """Build the re-application of ``param_prob`` (the program given to ``apply``) from
        its first call's ``data``, or note that there is none; returns it (``None`` for
        none)."""
        if not getattr(param_prob, "parameters", None):
            return None          # no Parameters (or not DPP: CVXPY recompiles every solve)
        if param_prob not in cls._known:
            try:
                cls._known[param_prob] = cls(data, inv_data, keys)
            except (NotMPCStructuredError, DataError, ValueError, TypeError, AttributeError,
                    KeyError, IndexError):
                cls._known[param_prob] = False
        return cls.of(param_prob)

    def values(self):
        """CVXPY's parameter vector (without its constant entry) at the Parameters' current
        values; ``None`` when one has no value or a value that is not finite (CVXPY's own
        ``apply`` then reports it as it does)."""
        try:
            return self.pvec.values(self.params)
        except DataError:
            return None

    def apply(self):
        """``(data, inv_data)`` at the current Parameter values, or ``None``."""
        p = self.values()
        if p is None:
            return None
        out = self.vectors.all(p)
        data, inv_data = dict(self.data), dict(self.inv_data)
        for name, key in self.keys.items():
            data[key] = out[name]
        if self.tensor_bounds[0]:
            data[s.LOWER_BOUNDS] = out["lb"]
        if self.tensor_bounds[1]:
            data[s.UPPER_BOUNDS] = out["ub"]
        inv_data[s.OFFSET] = np.squeeze(out["d"])
        return data, inv_data


def _reapplied(problem, apply, keys):
    """``apply(problem)`` (CVXPY's), or on a re-solve its :class:`_Reapply`."""
    again = _Reapply.of(problem)
    if again is not None:
        out = again.apply()
        if out is not None:
            return out
    data, inv_data = apply(problem)
    again = _Reapply.remember(problem, data, inv_data, keys)
    # from the first call on the vectors come from the one map (CVXPY sums in another order,
    # and writes -0.0 for 0.0): a re-solve that only moves x0 then leaves the other entries'
    # bytes alone, which the detector's cheap step looks for
    out = again.apply() if again is not None else None
    return out if out is not None else (data, inv_data)


class TINYMPC(_Interface, QpSolver):
    """CVXPY interface of the TinyMPC ADMM solver for MPC-structured QPs.

    Use ``prob.solve(solver="TINYMPC", eps_abs=..., max_iter=...)`` after
    ``import tinympc``, or pass an instance: ``prob.solve(solver=TINYMPC())``.
    A problem without MPC structure raises :class:`cvxpy.error.SolverError` whose
    message is that of the :class:`tinympc.NotMPCStructuredError` (its ``__cause__``).
    Problems with second-order cones go to :class:`TINYMPCConic` (the same name in
    CVXPY's conic table).
    """

    def apply(self, problem):
        """CVXPY's QP data (:meth:`QpSolver.apply`); on a re-solve of a DPP problem whose
        matrices no Parameter enters, the same matrices and only its vectors computed again
        (:class:`_Reapply`)."""
        return _reapplied(problem, super().apply, _Reapply.QP_KEYS)

    def solve_via_data(self, data, warm_start: bool, verbose: bool, solver_opts,
                       solver_cache=None):
        n = int(data["n_var"])
        P = _csc(data[s.P]) if data[s.P] is not None else sp.csc_array((n, n))
        qp = (P, np.asarray(data[s.Q], dtype=np.float64),
              _csc(data[s.A]), np.asarray(data[s.B], dtype=np.float64),
              _csc(data[s.F]), np.asarray(data[s.G], dtype=np.float64),
              _bounds(data, s.LOWER_BOUNDS, n, -np.inf), _bounds(data, s.UPPER_BOUNDS, n, np.inf))
        return self._solve(data, qp, None, warm_start, verbose, solver_opts, solver_cache)


class TINYMPCConic(_Interface, ConicSolver):
    """CVXPY's conic interface of TinyMPC: Zero, NonNeg and SOC cones (per-stage cones on
    states or inputs, read by :class:`tinympc.structure.ConeStructure`).

    Registered under the same name, ``"TINYMPC"``, in CVXPY's conic table: CVXPY takes the
    QP interface (:class:`TINYMPC`) for a problem without cones and this one for a problem
    with ``cp.norm(., 2) <= ...`` or ``cp.SOC`` (:meth:`can_solve` requires cones). As an
    instance: ``prob.solve(solver=TINYMPCConic())``.
    """

    SUPPORTED_CONSTRAINTS = ConicSolver.SUPPORTED_CONSTRAINTS + [SOC]

    def can_solve(self, problem_form) -> bool:
        """Only problems with second-order cones: the others keep the QP interface (CVXPY
        would otherwise try this one first for a problem without a quadratic objective)."""
        return SOC in problem_form.cones(quad_obj=True) and super().can_solve(problem_form)

    def apply(self, problem):
        """CVXPY's conic data (:meth:`ConicSolver.apply`), on a re-solve of a DPP problem
        whose matrices no Parameter enters with the vectors alone computed again
        (:class:`_Reapply`)."""
        return _reapplied(problem, super().apply, _Reapply.CONIC_KEYS)

    def solve_via_data(self, data, warm_start: bool, verbose: bool, solver_opts,
                       solver_cache=None):
        dims = data[self.DIMS]
        C = sp.csr_array(data[s.A])
        d = np.asarray(data[s.B], dtype=np.float64)
        q = np.asarray(data[s.C], dtype=np.float64)
        n = q.size
        P = _csc(data[s.P]) if data.get(s.P) is not None else sp.csc_array((n, n))
        z, l = dims.zero, dims.zero + dims.nonneg
        qp = (P, q, C[:z], d[:z], C[z:l], d[z:l],
              _bounds(data, s.LOWER_BOUNDS, n, -np.inf), _bounds(data, s.UPPER_BOUNDS, n, np.inf))
        soc = (C[l:], d[l:], list(dims.soc)) if dims.soc else None
        return self._solve(data, qp, soc, warm_start, verbose, solver_opts, solver_cache)


def variable_names(param_prob, indices):
    """CVXPY's names (``u[2, 0]``) of the QP variables ``indices`` of ``param_prob``.

    Variables CVXPY adds in its canonicalisation, and Variables without a name, are called
    ``var<id>`` as CVXPY itself calls them.
    """
    starts = sorted((col, var) for var in param_prob.variables
                    for col in (param_prob.var_id_to_col[var.id],))
    cols = np.array([c for c, _ in starts])
    names = []
    for j in np.asarray(indices, dtype=np.int64).tolist():
        col, var = starts[int(np.searchsorted(cols, j, side="right")) - 1]
        if var.ndim == 0:
            names.append(var.name())
            continue
        entry = np.unravel_index(j - col, var.shape, order="F")
        names.append(f"{var.name()}[{', '.join(str(int(i)) for i in entry)}]")
    return names


def _in_cvxpy_terms(exc, param_prob, shown=5):
    """``exc`` with the QP variables it names as CVXPY names them (``u[2, 0]``)."""
    if exc.template is None or param_prob is None:
        return exc
    names = variable_names(param_prob, exc.variables)
    listed = ", ".join(names[:shown]) + (f" and {len(names) - shown} more"
                                          if len(names) > shown else "")
    return NotMPCStructuredError(exc.rule, exc.template.format(variables=listed,
                                                               variable=names[0]),
                                 exc.variables, exc.template)


def _nearly_solved(sol, settings, res):
    """OSQP's ``solved inaccurate`` rule: residuals within 10x the tolerances.

    Scales as in the engine's termination test: primal against the iterate, dual
    against the duals of the QP.
    """
    if sol is None or res.x is None:
        return False
    v = res.x
    scale_p = float(np.max(np.abs(v), initial=0.0))
    scale_d = max(float(np.max(np.abs(d), initial=0.0)) for d in (res.y, res.z, res.z_box))
    tol_p = settings.abs_pri_tol + settings.rel_pri_tol * scale_p
    tol_d = settings.abs_dua_tol + settings.rel_dua_tol * scale_d
    return bool(np.isfinite(sol.primal_residual) and np.isfinite(sol.dual_residual)
                and sol.primal_residual <= INACCURATE_FACTOR * tol_p
                and sol.dual_residual <= INACCURATE_FACTOR * tol_d)


# Importing CVXPY above, when this module was the first to, ran the import hook's register()
# before the classes existed (it then waits for them): register now (idempotent).
from . import register as _register  # noqa: E402

_register()
