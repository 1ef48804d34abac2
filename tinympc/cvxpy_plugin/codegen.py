"""CVXPY to C, cvxpygen-style: :func:`generate_code` and the generated ``tinympc_solve``.

::

    from tinympc.cvxpy_plugin import generate_code
    generate_code(prob, code_dir="mpc_gen")            # a DPP MPC problem with Parameters
    from mpc_gen.tinympc_solver import tinympc_solve   # builds/loads the generated extension
    prob.register_solve("TINYMPC_GEN", tinympc_solve)
    x0.value = ...; prob.solve(method="TINYMPC_GEN")   # fills variable values and duals

An adapter over detection and codegen, done once in :func:`generate_code`:

1. CVXPY's own parameter-to-data map (the tensors of ``data[s.PARAM_PROB]``,
   :class:`QPVectors`) gives the QP vectors ``q, b, g, lb, ub`` as affine functions of the
   parameter vector ``p``; a Parameter in ``P`` or in a constraint matrix is refused.
2. The structure is detected once on the QP at the Parameters' current values.
3. The composition p -> QP vectors -> MPC data (x0, linear costs, bounds, halfspace
   right-hand sides) is read off as one sparse affine map
   (:func:`tinympc.structure.datamap.linearize`), and the C project of today's codegen is
   written with it (``tinympc_set_params`` in ``c/tinympc_params.c``).
4. The maps from the QP's solution and duals to the CVXPY Variables and constraints are
   read off CVXPY's own inversion (index and sign arrays).

A solve (:class:`GeneratedSolve`) is then: the parameter vector, ``tinympc_set_params`` and
``tinympc_solve`` in C, and the values (and duals, through the detector's back-map, as the
standard ``solver="TINYMPC"`` path computes them) written into the problem.
"""

import importlib.util
import os
import pickle
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp

from ..errors import DataError, NotMPCStructuredError

SOLVER_FILE = "tinympc_solver.py"
DATA_FILE = "tinympc_problem.pickle"
C_DIR = "c"
#: options of a generated solve (the ADMM settings are fixed at generation)
SOLVE_OPTIONS = frozenset({"warm_start", "verbose"})

_STATUS = {1: "solved", 2: "max_iter_reached", 3: "time_limit_reached",
           4: "primal_infeasible"}


# ------------------------------------------------------------ parameter vector
class ParameterVector:
    """The order of CVXPY's parameter vector: ``(name, column, size, shape)`` per Parameter
    (``data[s.PARAM_PROB].param_id_to_col``), by the Parameters' names (which must differ,
    unless ``unique_names=False``: then they only name entries in messages)."""

    def __init__(self, param_prob, unique_names=True):
        import cvxpy.lin_ops.lin_op as lo
        cols = param_prob.param_id_to_col
        self.entries = []
        names = {}
        for param in param_prob.parameters:
            name = param.name()
            if name in names and unique_names:
                raise DataError(name, "two Parameters have this name: give each Parameter of "
                                      "a generated problem its own name "
                                      "(cp.Parameter(..., name=...))")
            names[name] = param
            self.entries.append((name, int(cols[param.id]), int(param.size), param.shape))
        self.entries.sort(key=lambda e: e[1])
        self.size = int(param_prob.total_param_size)
        self.constant_col = int(cols.get(lo.CONSTANT_ID, self.size))

    def name_of(self, j):
        """CVXPY's name of entry ``j`` (``ref[3, 0]``)."""
        for name, col, size, shape in self.entries:
            if col <= j < col + size:
                if not shape:
                    return name
                idx = np.unravel_index(j - col, shape, order="F")
                return f"{name}[{', '.join(str(int(i)) for i in idx)}]"
        return f"parameter entry {j}"

    def names(self, columns):
        """The Parameters' names of parameter entries ``columns``, sorted, once each."""
        out = set()
        for j in np.asarray(columns).tolist():
            out.add(self.name_of(int(j)).split("[")[0])
        return sorted(out)

    def bind(self, parameters):
        """``[(Parameter, column, size)]`` of ``parameters`` (a problem's) in this order, by
        name and shape."""
        by_name = {p.name(): p for p in parameters}
        out = []
        for name, col, size, shape in self.entries:
            param = by_name.get(name)
            if param is None or param.shape != shape:
                raise DataError(name, "this problem has no Parameter of this name and shape: "
                                      "tinympc_solve solves the problem generate_code was "
                                      "given")
            out.append((param, col, size))
        return out

    def values(self, params):
        """The parameter vector of ``params`` (``[(Parameter, col, size)]``), checked."""
        p = np.empty(self.size)
        for param, col, size in params:
            value = param.value
            if value is None:
                raise DataError(param.name(), "the Parameter has no value")
            p[col:col + size] = np.ravel(np.asarray(value, dtype=np.float64), order="F")
        if not np.isfinite(p).all():
            j = int(np.flatnonzero(~np.isfinite(p))[0])
            raise DataError(self.name_of(j).split("[")[0],
                            f"the Parameter's entry {self.name_of(j)} is not finite")
        return p


# ------------------------------------------------------------ CVXPY's data map
class _Tensor:
    """One of CVXPY's parameter-to-data tensors (rows: the entries of the data, columns: the
    parameter vector's entries and its constant ``last``), read through its nonzeros only:
    CVXPY's tensors have one row per entry of a matrix and its offset column, many more
    rows than nonzeros."""

    def __init__(self, T, last):
        T = sp.csc_array(T)
        self.shape, self.last = T.shape, last
        self.data, self.row = T.data, T.indices
        self.col = np.repeat(np.arange(T.shape[1]), np.diff(T.indptr))

    def parameters(self, start, stop):
        """The parameter entries (columns other than the constant) with a nonzero in rows
        ``start:stop``."""
        sel = ((self.row >= start) & (self.row < stop) & (self.data != 0)
               & (self.col != self.last))
        return np.unique(self.col[sel])

    def rows(self, start, stop, order):
        """Rows ``start:stop`` as a CSR matrix with its columns in ``order``."""
        sel = (self.row >= start) & (self.row < stop)
        where = np.empty(len(order), dtype=np.int64)
        where[order] = np.arange(len(order))
        M = sp.csr_array((self.data[sel], (self.row[sel] - start, where[self.col[sel]])),
                         shape=(stop - start, self.shape[1]))
        M.sort_indices()
        return M


class QPVectors:
    """CVXPY's parameter-to-data map of one DPP problem, for TinyMPC's QP
    ``min 1/2 v'Pv + q'v  s.t.  A v = b, F v <= g, lb <= v <= ub``: each vector is
    ``T @ [p; 1]`` with ``T`` sparse (read from the tensors of ``data[s.PARAM_PROB]``, as
    CVXPY's :class:`QpSolver` applies them: ``b = -bg[:n_eq]``, ``g = bg[n_eq:]``)."""

    def __init__(self, param_prob, n_eq, pvec):
        nv = param_prob.x.size
        self.nv, self.n_eq = nv, n_eq
        last = pvec.constant_col
        order = np.r_[np.delete(np.arange(pvec.size + 1), last), last]   # [p; 1]
        Tq = sp.csr_array(param_prob.q)[:, order]
        if param_prob.P is not None:
            P = _Tensor(param_prob.P, last)
            self._refuse(P.parameters(0, P.shape[0]), pvec,
                         "the objective's quadratic term (P: the weights Q, R)")
        rows = param_prob.constr_size
        TA = _Tensor(param_prob.A, last)           # rows: [A | b] column by column
        self._refuse(TA.parameters(0, nv * rows), pvec, "a constraint matrix (A, B of the "
                                                        "dynamics or a halfspace's G)")
        Tbg = TA.rows(nv * rows, (nv + 1) * rows, order)
        parts = dict(q=Tq[:nv], d=Tq[nv:nv + 1], h=Tbg[n_eq:], b=-Tbg[:n_eq],
                     lb=self._bounds(param_prob.lb_tensor, param_prob.lower_bounds, order,
                                     -np.inf),
                     ub=self._bounds(param_prob.ub_tensor, param_prob.upper_bounds, order,
                                     np.inf))
        # one sparse product per call: the parametrized vectors stacked
        self._const = {k: v for k, v in parts.items() if isinstance(v, np.ndarray)}
        mats = [(k, v) for k, v in parts.items() if not isinstance(v, np.ndarray)]
        self._T = sp.vstack([v for _, v in mats], format="csr")
        bounds = np.cumsum([0] + [v.shape[0] for _, v in mats])
        self._slices = {k: slice(int(bounds[i]), int(bounds[i + 1]))
                        for i, (k, _) in enumerate(mats)}

    @staticmethod
    def _refuse(cols, pvec, where):
        if len(cols):
            names = pvec.names(cols)
            raise NotMPCStructuredError(
                "parameter-in-matrix", f"the Parameter {names[0]} enters {where}: TinyMPC's "
                "generated code takes Parameters in x0, references, linear costs, bounds and "
                "halfspace right-hand sides only (solve with solver='TINYMPC' instead)")

    def _bounds(self, tensor, constant, order, fill):
        if tensor is not None:
            return sp.csr_array(tensor)[:, order]
        value = np.full(self.nv, fill) if constant is None else np.asarray(constant, float)
        return value                       # constant: a vector

    def append(self, name, amap):
        """Add ``name`` = ``amap(p)`` (an :class:`~tinympc.structure.datamap.AffineMap`) to
        the vectors of one product."""
        offset = amap.offset
        finite = np.isfinite(offset)
        if not finite.all():           # constant infinite entries: kept apart
            self._const_rows = getattr(self, "_const_rows", {})
            self._const_rows[name] = np.where(finite, 0.0, offset)
        col = sp.csr_array(np.where(finite, offset, 0.0)[:, None])
        T = sp.hstack([amap.M, col], format="csr")
        start = self._T.shape[0]
        self._T = sp.vstack([self._T, T], format="csr")
        self._slices[name] = slice(start, start + T.shape[0])

    def all(self, p):
        """``dict(q, d, h, b, lb, ub)`` at parameter vector ``p`` (``d``: the objective's
        constant, an array of one)."""
        flat = self._T @ np.append(p, 1.0)
        out = {k: flat[sl] for k, sl in self._slices.items()}
        out.update(self._const)
        for k, inf in getattr(self, "_const_rows", {}).items():
            out[k] = out[k] + inf
        return out

    def __call__(self, p):
        """``dict(q, h, b, lb, ub)`` at parameter vector ``p`` (the detector's names)."""
        out = self.all(p)
        return {k: out[k] for k in ("q", "h", "b", "lb", "ub")}


# --------------------------------------------------------- CVXPY's inversion
def _selection(values, limit, what):
    """``(index, sign)`` of a probed value array (entries ``sign * (index + 1)``)."""
    values = np.asarray(values, dtype=np.float64)
    k = np.rint(np.abs(values))
    if (np.any(np.abs(np.abs(values) - k) > 1e-9) or np.any(k < 1) or np.any(k > limit)):
        raise NotMPCStructuredError("inversion", f"CVXPY maps the solution to {what} by more "
                                                 "than a selection: not supported by "
                                                 "generate_code")
    return (k - 1).astype(np.int64), np.sign(values)


def inversion_maps(prob, chain, inverse_data, nv, ny):
    """How CVXPY's inversion (``prob.unpack_results``) writes the QP's solution ``v`` and
    duals ``[y; z]`` into the Variables and constraints: ``({name: index}, [(index, sign)
    or None per constraint])``, read by inverting the solution ``1..nv``, ``1..ny``."""
    import cvxpy.settings as s
    raw = {"status": s.OPTIMAL, "x": np.arange(1.0, nv + 1), "y": np.arange(1.0, ny + 1),
           "objective": 0.0, "solve_time": 0.0, "setup_time": 0.0, "num_iters": 0,
           "extra": {}}
    kept = _solution_state(prob)         # the problem's own solution, put back below
    prob.unpack_results(raw, chain, inverse_data)
    try:
        primal = {}
        for var in prob.variables():
            primal[var.name()] = _selection(var.value, nv, f"the Variable {var.name()}")[0]
        duals = []
        for con in prob.constraints:
            value = con.dual_value
            duals.append(None if value is None else
                         _selection(value, ny, f"the duals of constraint {con}"))
    finally:
        _restore_solution_state(prob, kept)
    return primal, duals


def _solution_state(prob):
    """What ``prob.unpack_results`` overwrites: the values of the Variables and of the
    constraints' duals, the status, value, solution and statistics."""
    return ([v.value for v in prob.variables()],
            [[dv.value for dv in c.dual_variables] for c in prob.constraints],
            (prob._status, prob._value, prob._solution, getattr(prob, "_solver_stats", None)))


def _restore_solution_state(prob, kept):
    values, duals, (status, value, solution, stats) = kept
    for v, val in zip(prob.variables(), values):
        v.save_value(val)
    for c, vals in zip(prob.constraints, duals):
        for dv, val in zip(c.dual_variables, vals):
            dv.save_value(val)
    prob._status, prob._value, prob._solution = status, value, solution
    prob._solver_stats = stats


# ------------------------------------------------------------ generate_code
def _names_unique(items, kind):
    seen = set()
    for item in items:
        if item.name() in seen:
            raise DataError(item.name(), f"two {kind}s have this name: give each {kind} of a "
                                         f"generated problem its own name")
        seen.add(item.name())


def generate_code(prob, code_dir="tinympc_code", solver_opts=None, use_float=False,
                  polish=None, force=False, verbose=False):
    """Generate C code and a Python module for a DPP MPC problem written in CVXPY.

    Parameters
    ----------
    prob : cvxpy.Problem
        A DPP problem with MPC structure (docs/detection.md) whose Parameters enter only
        x0, references, linear costs, bounds and halfspace right-hand sides; every
        Parameter has a value (the structure is detected there) and its own name.
    code_dir : str or os.PathLike
        The folder written: a Python package (``tinympc_solver``: ``tinympc_solve``) with
        the C project of :func:`tinympc.codegen.codegen` in ``c/`` plus
        ``tinympc_set_params``.
    solver_opts : dict, optional
        TinyMPC options as for ``prob.solve(solver="TINYMPC", **solver_opts)`` (OSQP's
        names or :class:`tinympc.Settings`'); fixed in the generated code.
    use_float : bool
        Single precision (for a microcontroller); default double, as the Python solver.
    polish : bool, optional
        As :func:`tinympc.codegen.codegen`.
    force, verbose : bool
        As :func:`tinympc.codegen.codegen`.

    Returns
    -------
    str
        ``code_dir``.

    Raises
    ------
    cvxpy.error.DPPError
        The problem is not DPP.
    tinympc.NotMPCStructuredError
        A Parameter in P or a constraint matrix (``parameter-in-matrix``), in the dynamics'
        offset (``parameter-in-dynamics``), a map that is not affine (``not-affine``), a
        problem without MPC structure (the detection rule), or cones (``cones``).
    tinympc.DataError
        A Parameter without a value, two Parameters or Variables of one name, bad options.
    """
    import cvxpy as cp

    from ..codegen import generator

    if not isinstance(prob, cp.Problem):
        raise DataError("prob", f"must be a cvxpy.Problem, got {type(prob).__name__}")
    opts = _check_problem(prob, solver_opts)
    start = time.perf_counter()
    data, chain, inverse_data = _compile(prob)
    pvec = ParameterVector(data["param_prob"])
    qpv = QPVectors(data["param_prob"], data["n_eq"], pvec)
    p0 = pvec.values(pvec.bind(prob.parameters()))
    structure = _detect(data, qpv(p0))
    amap = _parameter_maps(structure, qpv, pvec, p0)
    solver = structure.solver(**opts)
    primal, duals = inversion_maps(prob, chain, inverse_data, qpv.nv,
                                   data["n_eq"] + data["n_ineq"])
    prepared = time.perf_counter() - start

    folder = generator._prepare_folder(code_dir, force)
    generator.generate(solver, os.path.join(folder, C_DIR), use_float=use_float, polish=polish,
                       force=force, param_map=amap)
    record = dict(version=1, params=pvec, qp=qpv, P=data["P"], structure=structure,
                  primal=primal, duals=duals, maximize=isinstance(prob.objective, cp.Maximize),
                  settings=solver.settings, num_constraints=len(prob.constraints),
                  constants=constants_digest(prob))
    _write_package(folder, record)
    if verbose:
        print(f"tinympc generate_code: wrote {folder} (N={structure.N}, n={structure.n}, "
              f"m={structure.m}, {pvec.size} parameter entries, {amap.M.nnz} map entries; "
              f"detection and maps {prepared:.2f} s)")
    return folder


def _check_problem(prob, solver_opts):
    """What can be told before compiling: DPP, values, names, options (the settings)."""
    from cvxpy.error import DPPError, SolverError

    from .solver import settings_from_options

    if not prob.is_dpp():
        raise DPPError("generate_code: the problem is not DPP (CVXPY's disciplined "
                       "parametrized programming): its Parameters must enter affinely, "
                       "never multiplied with each other (see cvxpy's DPP rules)")
    for param in prob.parameters():
        if param.value is None:
            raise DataError(param.name(), "the Parameter has no value: generate_code detects "
                                          "the structure at the Parameters' values")
    _names_unique(prob.parameters(), "Parameter")
    _names_unique(prob.variables(), "Variable")
    try:
        return settings_from_options(solver_opts)
    except SolverError as exc:
        raise DataError("solver_opts", str(exc)) from None


def _compile(prob):
    """CVXPY's compilation for TINYMPC: ``(data, chain, inverse_data)``; ``data`` holds the
    QP's matrices (``P``, ``A``, ``F``), ``n_eq``, ``n_ineq`` and ``param_prob``."""
    import cvxpy.settings as s
    from cvxpy.error import DPPError

    from . import register
    from .solver import TINYMPC

    register()
    raw, chain, inverse_data = prob.get_problem_data(solver="TINYMPC")
    if not isinstance(chain.solver, TINYMPC):
        raise NotMPCStructuredError("cones", "generate_code takes problems without cones "
                                             "(second-order cone constraints)")
    param_prob = raw[s.PARAM_PROB]
    kept = {p.id for p in param_prob.parameters}
    lost = [p.name() for p in prob.parameters() if p.id not in kept]
    if lost:      # CVXPY compiled the problem as not DPP (values substituted)
        raise DPPError(f"generate_code: the problem is not DPP for CVXPY's QP path (the "
                       f"Parameter {lost[0]} was replaced by its value when compiling): write "
                       "it as DPP, e.g. cp.sum_squares(M @ (x - ref)) rather than "
                       "cp.quad_form(x - ref, M)")
    data = dict(P=sp.csc_array(raw[s.P]), A=sp.csc_array(raw[s.A]), F=sp.csc_array(raw[s.F]),
                n_eq=int(raw["n_eq"]), n_ineq=int(raw["n_ineq"]), param_prob=param_prob)
    return data, chain, inverse_data


def _detect(data, v0):
    """The structure of the QP at the Parameters' values ``v0``, errors in CVXPY's names."""
    from .. import structure as _structure
    from .solver import _in_cvxpy_terms

    try:
        return _structure.detect(data["P"], v0["q"], data["F"], v0["h"], data["A"], v0["b"],
                                 v0["lb"], v0["ub"])
    except NotMPCStructuredError as exc:
        raise _in_cvxpy_terms(exc, data["param_prob"]) from None


def _parameter_maps(structure, qpv, pvec, p0):
    """The map p -> MPC data (for the C code) and, with auxiliary variables, p -> the
    vectors of the QPs without them (appended to ``qpv``, for the back-map); leaves the
    structure at ``p0``."""
    from ..structure.datamap import flatten, layout, linearize

    blocks = layout(structure.N, structure.n, structure.m, structure.p_x, structure.p_u)
    amap = linearize(lambda p: flatten(*structure.stage_vectors(**qpv(p))), p0,
                     pvec.name_of, blocks,
                     consistent=lambda p: structure.vectors_consistent(**qpv(p)))
    amap.parameters = tuple(pvec.entries)
    if amap.live("f"):
        raise NotMPCStructuredError(
            "parameter-in-dynamics", f"the Parameter {pvec.names(amap.columns_of('f'))[0]} "
            "enters the dynamics' offset (x_k+1 = A x_k + B u_k + f): the generated model is "
            "constant")
    if len(structure.auxiliary):
        def reduced(p):
            structure.set_vectors(**qpv(p))
            return structure.reduced_vectors()
        qpv.append("reduced", linearize(reduced, p0, pvec.name_of, {}))
    structure.update(**qpv(p0))
    if structure.problem is None:
        raise NotMPCStructuredError("infeasible", "the problem is infeasible at the "
                                                  "Parameters' values (crossed bounds): "
                                                  "give values at which it is feasible")
    return amap


def constants_digest(problem):
    """A digest of the problem's constants (values, in the order CVXPY lists them): two
    problems of the same Variables and constraints but other weights or bounds differ."""
    import hashlib

    import scipy.sparse as sp

    h = hashlib.sha1()
    for c in problem.constants():
        v = c.value
        if sp.issparse(v):
            v = v.toarray()
        a = np.ascontiguousarray(np.asarray(v, dtype=np.float64))
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _write_package(folder, record):
    """The Python side of the generated folder: the maps, ``tinympc_solver.py``, the
    package's ``__init__.py`` and codegen's marker."""
    from ..codegen import generator

    with open(os.path.join(folder, DATA_FILE), "wb") as fh:
        pickle.dump(record, fh)
    files = {SOLVER_FILE: _SOLVER_MODULE,
             "__init__.py": '"""Generated by tinympc.cvxpy_plugin.generate_code."""\n',
             generator.MARKER: "written by tinympc.cvxpy_plugin.generate_code; safe to "
                               "overwrite\n"}
    for name, text in files.items():
        with open(os.path.join(folder, name), "w", encoding="utf-8") as fh:
            fh.write(text)


_SOLVER_MODULE = '''"""Generated by tinympc.cvxpy_plugin.generate_code: the registered solve of one problem.

    from <this package>.tinympc_solver import tinympc_solve
    prob.register_solve("TINYMPC_GEN", tinympc_solve)
    prob.solve(method="TINYMPC_GEN")

Importing this module builds the C extension in c/ (once; python setup.py build_ext
--inplace) and loads it.
"""
import os

from tinympc.cvxpy_plugin.codegen import GeneratedSolve

solver = GeneratedSolve(os.path.dirname(os.path.abspath(__file__)))


def tinympc_solve(problem, **options):
    """Solve ``problem`` (the generated one) with the generated C code; see
    tinympc.cvxpy_plugin.codegen.GeneratedSolve."""
    return solver(problem, **options)
'''


# ------------------------------------------------------------ the generated solve
def load(code_dir):
    """``tinympc_solve`` of a generated folder, imported from its path (under a module name
    of its own, whatever the folder is called): the same as ``from <code_dir>.tinympc_solver
    import tinympc_solve`` without putting the folder's parent on ``sys.path``."""
    path = os.path.join(os.path.abspath(code_dir), SOLVER_FILE)
    if not os.path.exists(path):
        raise DataError("code_dir", f"{code_dir!r} holds no generated solver ({SOLVER_FILE})")
    name = f"_tinympc_generated_{abs(hash(path)):x}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.tinympc_solve


def build_extension(c_dir, verbose=False):
    """Build the generated project's Python extension ``tinympcgen`` in ``c_dir`` unless a
    build newer than every source is there; returns its path."""
    from importlib.machinery import EXTENSION_SUFFIXES
    found = [os.path.join(c_dir, f"tinympcgen{sfx}") for sfx in EXTENSION_SUFFIXES]
    found = [p for p in found if os.path.exists(p)]
    sources = [os.path.join(root, name) for root, _, names in os.walk(c_dir)
               for name in names if name.endswith((".c", ".h", ".mk"))]
    newest = max(os.path.getmtime(p) for p in sources)
    if found and os.path.getmtime(found[0]) >= newest:
        return found[0]
    # --force: setuptools decides what is up to date by mtimes it truncates to the second,
    # and kept the first build of a project generated again within that second
    proc = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace",
                           "--force"], cwd=c_dir, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"building the generated extension in {c_dir} failed:\n"
                           f"{proc.stdout}\n{proc.stderr}")
    if verbose:
        print(f"tinympc: built the generated extension in {c_dir}")
    found = [p for p in (os.path.join(c_dir, f"tinympcgen{sfx}") for sfx in EXTENSION_SUFFIXES)
             if os.path.exists(p)]
    if not found:
        raise RuntimeError(f"building the generated extension in {c_dir} left no tinympcgen "
                           f"module:\n{proc.stdout}\n{proc.stderr}")
    # now, not the copy's whole-second mtime (older than sources written later in that
    # second: every load rebuilt, the check calling itself until a RecursionError)
    os.utime(found[0])
    return found[0]


def load_extension(path):
    """Import the extension at ``path`` (module ``tinympcgen`` with its ``tinympcgen_api``)
    without taking the names ``tinympcgen``/``tinympcgen_api`` in ``sys.modules``, so that
    several generated projects load in one process."""
    from ..codegen.pyload import private_copy

    names = ("tinympcgen", "tinympcgen_api")
    saved = {k: sys.modules.pop(k) for k in names if k in sys.modules}
    folder = os.path.dirname(os.path.abspath(path))
    # from a private copy: the interpreter and the dynamic loader keep an extension by its
    # path, so a project generated again into the same folder would run its first build
    copy = private_copy(path)
    sys.path.insert(0, folder)
    try:
        spec = importlib.util.spec_from_file_location("tinympcgen", copy)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(folder)
        for k in names:
            sys.modules.pop(k, None)
        sys.modules.update(saved)
    return module


class GeneratedSolve:
    """``tinympc_solve(problem, warm_start=True, verbose=False)`` of a generated folder.

    Per call: the parameter vector from the Parameters' values, ``tinympc_set_params`` and
    ``tinympc_solve`` in C, then the Variables' values and the constraints' duals (the
    detector's back-map of the TinyMPC solution, as for ``solver="TINYMPC"``), and the
    problem's status, value and solver stats, as CVXPY's own solve leaves them. Statuses:
    ``optimal``, ``optimal_inaccurate`` / ``user_limit`` (max_iter, OSQP's 10x rule as the
    standard path), ``infeasible`` (an x0 outside the stage-1 set, crossed bounds, a
    certificate).
    """

    def __init__(self, folder):
        with open(os.path.join(folder, DATA_FILE), "rb") as fh:
            rec = pickle.load(fh)
        self.__dict__.update(rec)
        self.folder = folder
        self.ext = load_extension(build_extension(os.path.join(folder, C_DIR)))
        d = self.ext._c_dims()
        self.N, self.n, self.m = d["N"], d["nx"], d["nu"]
        self.px, self.pu = d["px"], d["pu"]
        self.dtype = np.float32 if d["use_float"] else np.float64
        self._problem = None

    def _bind(self, problem):
        """The problem's Parameters, Variables and constraints in the generated order."""
        if problem is self._problem:
            return
        entries = self.params.bind(problem.parameters())
        variables = {v.name(): v for v in problem.variables()}
        if set(variables) != set(self.primal) or len(problem.constraints) != \
                self.num_constraints:
            raise DataError("problem", "is not the problem generate_code was given (other "
                                       "Variables or constraints)")
        known = self.__dict__.get("constants")
        if known is not None and constants_digest(problem) != known:
            raise DataError("problem", "is not the problem generate_code was given (its "
                                       "constants differ; CVXPY's register_solve names are "
                                       "shared by every Problem: register each generated "
                                       "solver under a name of its own)")
        self._entries = entries
        self._vars = [(variables[name], idx) for name, idx in self.primal.items()]
        self._cons = [(con, d) for con, d in zip(problem.constraints, self.duals)
                      if d is not None]
        self._problem = problem

    def __call__(self, problem, **options):
        import cvxpy.settings as s
        from cvxpy.problems.problem import SolverStats

        unknown = set(options) - SOLVE_OPTIONS
        if unknown:
            raise DataError(sorted(unknown)[0], "is not an option of a generated solve (the "
                                                "solver's settings are fixed at generation: "
                                                "generate_code(..., solver_opts=...)); options: "
                                                "warm_start, verbose")
        self._bind(problem)
        start = time.perf_counter()
        p = self.params.values(self._entries)
        ext = self.ext
        if not options.get("warm_start", True):
            ext._c_reset()
        set_ok = ext._c_set_params(p.astype(self.dtype)) == 0
        if set_ok:
            ret, code, iterations = ext._c_solve()
            status = _STATUS.get(code, "unknown") if ret == 0 else "primal_infeasible"
        else:               # crossed bounds, a halfspace that misses its box
            status, iterations = "primal_infeasible", 0
        solve_time = time.perf_counter() - start
        cvx_status = {"solved": s.OPTIMAL, "primal_infeasible": s.INFEASIBLE}.get(
            status, s.USER_LIMIT)
        value = None
        if cvx_status != s.INFEASIBLE:
            qp = self._write_solution(problem, p)
            if cvx_status == s.USER_LIMIT and self._nearly_solved(qp):
                cvx_status = s.OPTIMAL_INACCURATE
            value = qp.objective
            if cvx_status == s.USER_LIMIT:
                problem._clear_solution()
                value = None
        else:
            problem._clear_solution()
            value = np.inf
        if value is not None and self.maximize:
            value = -value
        problem._status = cvx_status
        problem._value = value
        problem._solver_stats = SolverStats(
            "TINYMPC_GEN", solve_time=solve_time, setup_time=0.0, num_iters=iterations,
            extra_stats={"status": status})
        if options.get("verbose"):
            print(f"tinympc generated solve: {status} in {iterations} iterations, "
                  f"{solve_time * 1e6:.0f} us")
        return value

    def _solution(self, x, u):
        """A :class:`tinympc.Solution` of the last C solve, with its duals."""
        from ..solution import DualSource, PolishedDuals, Solution
        d = self.ext._c_duals()
        pri, dua = self.ext._c_residuals()
        f = lambda key, shape: np.frombuffer(d[key], dtype=self.dtype).astype(
            np.float64).reshape(shape)
        N, n, m, px, pu = self.N, self.n, self.m, self.px, self.pu
        common = dict(status="solved", x=x, u=u, iterations=0, primal_residual=pri,
                      dual_residual=dua, rho=0.0, solve_time=0.0)
        if d["polished"]:
            duals = dict(x_box=f("x_box", (N, n)), u_box=f("u_box", (N - 1, m)),
                         x_rows=f("x_rows", (N, px)), u_rows=f("u_rows", (N - 1, pu)),
                         dynamics=f("dynamics", (N, n)))
            return Solution(**common, dual_source=PolishedDuals(self.structure.problem, duals),
                            polished=True)
        ws = SimpleNamespace(q=f("q", (N, n)), y=f("y", (N, n)), g=f("g", (N - 1, m)),
                             nu_x=f("nu_x", (N, px)), nu_u=f("nu_u", (N - 1, pu)),
                             yc=np.zeros(0), gc=np.zeros(0))
        return Solution(**common, dual_source=DualSource(self.structure.problem, ws, d["rho"],
                                                         d["rho_u"]))

    def _write_solution(self, problem, p):
        """Values and duals into the problem; returns the QP point (with its objective)."""
        xb, ub = self.ext._c_trajectories()
        x = np.frombuffer(xb, dtype=self.dtype).reshape(self.N, self.n).astype(np.float64)
        u = np.frombuffer(ub, dtype=self.dtype).reshape(self.N - 1, self.m).astype(np.float64)
        vectors = self.qp.all(p)
        const = float(vectors.pop("d")[0])
        structure = self.structure.set_vectors(**vectors)   # "reduced": without re-reducing
        sol = self._solution(x, u)
        v, y, z, z_box = structure.qp_point(sol)
        for var, idx in self._vars:
            var.save_value(v[idx])
        yz = np.concatenate([y, z])
        for con, (idx, sign) in self._cons:
            con.save_dual_value(sign * yz[idx])
        obj = float(0.5 * v @ (self.P @ v) + vectors["q"] @ v + const)
        return SimpleNamespace(x=v, y=y, z=z, z_box=z_box, objective=obj, solution=sol)

    def _nearly_solved(self, qp):
        from .solver import _nearly_solved
        return _nearly_solved(qp.solution, self.settings, qp)
