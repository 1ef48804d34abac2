"""Structure detection: recover an MPC problem from a standard-form QP.

    minimize 1/2 v'P v + q'v   s.t.  G v <= h,  A v = b,  lb <= v <= ub

:func:`detect` finds the stages of the horizon whatever the order of the variables and
rows, builds the :class:`~tinympc.MPCProblem` of the TinyMPC paper (Nguyen, Schoedel,
Alavilli, Plancher, Manchester, ICRA 2024) with its initial state ``x0``, and maps a
:class:`~tinympc.Solution` back to the QP's variables and duals. The rules are in
docs/detection.md; a QP that breaks one raises :class:`~tinympc.NotMPCStructuredError`
naming it.

Every call of :func:`detect` detects anew and returns a new object. The next MPC step, with
new ``b``/``h``/``lb``/``ub``/``q`` for the same matrices (a new x0, new references), is
:meth:`MPCStructure.update` on the structure the caller kept: it only recomputes the stage
data and reuses the warm-started :class:`~tinympc.TinyMPC` solver. :func:`fingerprint` tells
whether two QPs can share a structure; the adapters keep structures by it (the qpsolvers
backend in a :class:`~tinympc.qpsolvers_backend.StructureCache`, CVXPY in its per-problem
``solver_cache``).
"""

import time

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from ..errors import DataError, NotMPCStructuredError
from ..settings import Settings
from ..solution import PRIMAL_INFEASIBLE, SOLVED
from ..solver import TinyMPC
from .chain import DetectionFailure, fill_in
from .auxiliary import reductions
from .cones import Epigraphs, SOCRows, StageCones
from .detector import NO_DYNAMICS, Structure, byte_runs
from .qpdata import _F64, QPData, _vector, fingerprint

__all__ = ["detect", "MPCStructure", "ConeStructure", "QPResult", "fingerprint"]


class QPResult:
    """A TinyMPC solution written back in the QP's variable and row order.

    ``x`` (primal), ``y`` (equality duals), ``z`` (inequality duals, >= 0), ``z_box`` (bound
    duals: > 0 at an active upper bound, < 0 at a lower one) follow qpsolvers' convention
    ``P x + q + A'y + G'z + z_box = 0``. ``obj`` is the QP's own objective 1/2 x'Px + q'x.
    With cone rows (``detect(..., soc=...)``) ``z_soc`` are their duals, in the cones, with
    ``+ C'z_soc`` in that sum.

    ``y``, ``z``, ``z_box`` and ``obj`` may be computed on first access (``lazy``: a function
    returning ``(y, z, z_box, obj)`` from a snapshot of the solve's data, so that a later
    solve with the same structure does not change them): an MPC loop that reads only ``x``
    does not pay for them.
    """

    _LAZY = ("y", "z", "z_box", "obj")

    def __init__(self, found, status, x, y=None, z=None, z_box=None, obj=None, solution=None,
                 iterations=0, solve_time=0.0, structure=None, z_soc=None, lazy=None):
        self.found, self.status, self.x = found, status, x
        self._values = None if lazy is not None else (y, z, z_box, obj)
        self._lazy = lazy
        self.solution, self.iterations, self.solve_time = solution, iterations, solve_time
        self.structure, self.z_soc = structure, z_soc

    def _value(self, i):
        if self._values is None:
            self._values = tuple(self._lazy())
            self._lazy = None
        return self._values[i]

    def _setter(i):
        def set_value(self, value):
            values = list(self._values if self._values is not None else self._lazy())
            values[i] = value
            self._values, self._lazy = tuple(values), None
        return set_value

    y = property(lambda self: self._value(0), _setter(0))
    z = property(lambda self: self._value(1), _setter(1))
    z_box = property(lambda self: self._value(2), _setter(2))
    obj = property(lambda self: self._value(3), _setter(3))
    del _setter

    def __getstate__(self):
        self._value(0)                 # computed before pickling (the function is not kept)
        return dict(self.__dict__)

    def __repr__(self):
        return (f"QPResult(found={self.found!r}, status={self.status!r}, x={self.x!r}, "
                f"y={self.y!r}, z={self.z!r}, z_box={self.z_box!r}, obj={self.obj!r}, "
                f"iterations={self.iterations!r}, solve_time={self.solve_time!r}, "
                f"z_soc={self.z_soc!r})")

    @property
    def primal_residual(self):
        """QP primal residual (infinity norm), as qpsolvers computes it."""
        return self._residuals()[0]

    @property
    def dual_residual(self):
        """QP dual residual ||P x + q + A'y + G'z + z_box||_inf."""
        return self._residuals()[1]

    def _residuals(self):
        if self.x is None:
            return np.inf, np.inf
        extra = () if self.z_soc is None else (self.z_soc,)
        return self.structure.residuals(self.x, self.y, self.z, self.z_box, *extra)


class _Vectors:
    """The vectors of a QP at one solve (references: :class:`QPData` replaces its vectors,
    never changes them in place), for the duals computed on first access."""

    __slots__ = ("q", "h", "b", "lb", "ub")

    def __init__(self, qp):
        self.q, self.h, self.b, self.lb, self.ub = qp.q, qp.h, qp.b, qp.lb, qp.ub


def _same(new, old, default=0.0, keep=None):
    """``new`` (user input, possibly None) equals the stored vector ``old`` bit for bit (only
    at the entries ``keep``, when given)."""
    if new is None:
        return bool((old == default).all())
    new = np.asarray(new).reshape(-1)
    if new.shape != old.shape or new.dtype != old.dtype:
        return False
    if keep is not None:
        return new[keep].tobytes() == old[keep].tobytes()
    return new.tobytes() == old.tobytes()


def _only_defines_auxiliaries(qp):
    """Every equality row linking two or more variables defines an auxiliary: it has a
    variable that appears in no other equality row, no inequality row and no bound."""
    E, Ec = qp.A, qp.csc("A")
    alone = ((np.diff(Ec.indptr) == 1) & (np.diff(qp.csc("G").indptr) == 0)
             & ~np.isfinite(qp.lb) & ~np.isfinite(qp.ub))
    linking = np.flatnonzero(np.diff(E.indptr) >= 2)
    return all(np.any(alone[E.indices[E.indptr[r]:E.indptr[r + 1]]]) for r in linking)


def _separate_part(qp):
    """The variables coupled to none of the MPC problem's: the connected components of the
    QP's variables (linked by P and by the rows of A and G) that fix no variable (by a
    one-variable equality row or lb == ub), when exactly one component fixes some (the MPC
    problem's, whose x_1 is fixed); else ``None``."""
    E, G = abs(sp.csr_matrix(qp.A)), abs(sp.csr_matrix(qp.G))
    links = abs(sp.csr_matrix(qp.P)) + E.T @ E + G.T @ G
    count, label = csgraph.connected_components(links, directed=False)
    if count < 2:
        return None
    one = np.flatnonzero(np.diff(E.indptr) == 1)
    fixed = np.concatenate([E.indices[E.indptr[one]],
                            np.flatnonzero(np.isfinite(qp.lb) & (qp.lb == qp.ub))])
    owners = np.unique(label[fixed])
    if len(owners) != 1:
        return None
    return np.flatnonzero(label != owners[0])


def _beside_the_mpc_problem(qp, exc, auxiliaries_first):
    """``exc``, or ``unassigned-variable`` naming the variables of a separate part of the QP
    (:func:`_separate_part`) when the QP without them is an MPC problem: the rows of such a
    part (``w_1 = w_2``, CVXPY's ``t = z - 1``) were read into the chain's blocks, and the
    failure named a rule of the chain (irregular-stages) for a problem whose stages are
    regular."""
    if exc.rule == "unassigned-variable":
        return exc
    apart = _separate_part(qp)
    if apart is None:
        return exc
    inside = np.ones(qp.nv, dtype=bool)
    inside[apart] = False
    keep = np.flatnonzero(inside)

    def rows_inside(M):
        M = sp.csr_matrix(M)
        return np.flatnonzero(abs(M) @ (~inside).astype(float) == 0)

    g, a = rows_inside(qp.G), rows_inside(qp.A)
    try:
        MPCStructure(QPData(sp.csr_matrix(qp.P)[keep][:, keep], qp.q[keep],
                            sp.csr_matrix(qp.G)[g][:, keep], qp.h[g],
                            sp.csr_matrix(qp.A)[a][:, keep], qp.b[a], qp.lb[keep],
                            qp.ub[keep]), auxiliaries_first)
    except (NotMPCStructuredError, DataError):
        return exc
    template = ("variables {variables} belong to no stage: they are coupled to no state or "
                "input (a separate problem beside the MPC one)")
    return NotMPCStructuredError("unassigned-variable", fill_in(template, apart), apart,
                                 template)


def _as_error(exc, red=None):
    """The user's exception for a detection failure on ``qp`` or on ``red.reduced`` (then
    the variables it names are put back in the QP's own numbering)."""
    if exc.template is None:
        return NotMPCStructuredError(exc.rule, exc.message)
    variables = exc.variables if red is None else red.keep[exc.variables]
    return NotMPCStructuredError(exc.rule, fill_in(exc.template, variables), variables,
                                 exc.template)


class MPCStructure:
    """The MPC structure of a QP, its current data and a reusable solver.

    Attributes
    ----------
    problem : MPCProblem
        The MPC problem for the QP's current vectors (``None`` if they are inconsistent,
        i.e. the QP is primal infeasible). Its stage 1 is x_1 = x0; when the QP has no
        variable for the initial state (x_2 - B u_1 = A x0 + f), stage 1 is virtual.
    x0 : ndarray (n,)
        The initial state.
    x_index : ndarray (N, n)
        QP variable of each state (``-1`` for a virtual x_1).
    u_index : ndarray (N-1, m)
        QP variable of each input.
    detection_time : float
        Seconds spent detecting the structure (the first call).
    """

    _last, updates = None, 0            # also for a structure pickled before they existed

    def __init__(self, qp, auxiliaries_first=False):
        start = time.perf_counter()
        self._orig = qp
        self._red = None
        found = self._broadest_reduction(qp) if auxiliaries_first else None
        if found is not None:
            self._s, self._qp, self._red = found
        else:
            try:
                self._s = Structure(qp)
                self._qp = qp
            except DetectionFailure as first:
                try:
                    self._s, self._qp, self._red = self._with_reductions(qp, first)
                except NotMPCStructuredError as exc:
                    raise _beside_the_mpc_problem(qp, exc, auxiliaries_first) from None
        self._cones = self._stage_cones()
        self._last = None                # the last vectors given (:meth:`_remember`)
        self.updates = 0                 # calls that gave new vectors (:meth:`update_b`)
        self._solver = None
        self._settings_given = None
        self.problem = None
        self._data = None
        self._set_data()
        self.detection_time = time.perf_counter() - start

    @staticmethod
    def _broadest_reduction(qp):
        """``(Structure, reduced QP, Reduction)`` read after the broadest elimination of
        auxiliary variables, or ``None`` (then the QP as given is read first, as always).

        A modeling tool's QP (CVXPY's ``t = x - r`` of ``quad_form(x - r, Q)``) has
        auxiliaries: on such a QP the attempt on the QP as given costs most of the detection
        (22 of 33 ms on the quadrotor) before it fails. Any reading found is exact."""
        red = next(reductions(qp), None)
        if red is None:
            return None
        try:
            return Structure(red.reduced), red.reduced, red
        except DetectionFailure:
            return None

    @staticmethod
    def _with_reductions(qp, first):
        """Detection after eliminating auxiliary variables: ``(Structure, reduced QP, Reduction)``.

        When the first attempt (``first``, on the QP as given) read the whole chain and only
        some variables were left over, those are the auxiliaries; otherwise the reductions are
        tried from the broadest (an input in a single dynamics row looks like an
        equality-defined auxiliary). Raises :class:`NotMPCStructuredError` when none is read.
        """
        unassigned = first.variables if first.rule == "unassigned-variable" else None
        best, best_red = first, None
        for red in reductions(qp, unassigned):
            try:
                return Structure(red.reduced), red.reduced, red
            except DetectionFailure as exc:
                # a reading (of the QP as given or of a reduction) left variables over: one
                # that gets as far and assigns them fails for a reason of the problem's own
                # (a coupling row or cost, say), not for the variables the other left (with
                # B = [0; dt] a reduction left u_N-1 over and a cost coupling x_4 with x_5
                # was reported as unassigned-variable)
                prefer = (best.rule == "unassigned-variable" and exc.depth >= best.depth
                          and (best_red is None or exc.rule != best.rule))
                if exc.depth > best.depth or prefer:
                    best, best_red = exc, red
        if best_red is not None and best.rule == "unassigned-variable":
            best.template = ("variables {variables} belong to no stage (they appear in no "
                             "dynamics row and are not auxiliary variables that can be "
                             "eliminated)")
        if best.rule == "too-few-stages" and _only_defines_auxiliaries(qp):
            # CVXPY's t == M x of sum_squares(M x) are the only linking rows: the same rule as
            # for the QP without them (qpsolvers' P = M'M)
            raise NotMPCStructuredError(
                "no-dynamics", "the QP's only equality rows linking two or more variables define "
                               "auxiliary variables (a modeling tool's t == M x), " + NO_DYNAMICS
            ) from None
        raise _as_error(best, best_red) from None

    def _stage_cones(self):
        """The cones of the QP on its stages (:class:`ConeStructure`; none here)."""
        return None

    # ------------------------------------------------------------ properties
    num_variables = property(lambda self: self._orig.nv, doc="Variables of the QP as given.")
    N = property(lambda self: self._s.N)
    n = property(lambda self: self._s.n)
    m = property(lambda self: self._s.m)
    p_x = property(lambda self: self._s.p_x, doc="Halfspace rows per state stage.")
    p_u = property(lambda self: self._s.p_u, doc="Halfspace rows per input stage.")

    def __getstate__(self):
        """Pickled without its solver (a new one is set up on demand)."""
        state = dict(self.__dict__)
        state["_solver"], state["_settings_given"] = None, None
        return state

    @property
    def x_index(self):
        xi = self._s.x_index
        if self._red is None:
            return xi
        return np.where(xi >= 0, self._red.keep[np.maximum(xi, 0)], -1)

    @property
    def u_index(self):
        ui = self._s.u_index
        return ui if self._red is None else self._red.keep[ui]

    @property
    def auxiliary(self):
        """QP variables eliminated as auxiliary (empty when there were none)."""
        if self._red is None:
            return np.zeros(0, dtype=np.int64)
        return np.setdiff1d(np.arange(self._orig.nv), self._red.keep)
    eliminated_x1 = property(lambda self: self._s.eliminated,
                             doc="True when the QP has no variables for x_1 (virtual stage 1).")

    # ------------------------------------------------------------------ data
    def update(self, q=None, h=None, b=None, lb=None, ub=None):
        """New vectors for the same matrices (the next MPC step). ``None`` means no entries.

        When only x0 moved (through its rows of ``b``, or ``lb = ub`` on x_1: the usual MPC
        step), only x0 is recomputed; otherwise the stage data are rebuilt and the solver
        updated in place with what changed.
        """
        if self._x0_step(q, h, b, lb, ub):
            return self
        self._last = None
        self.updates += 1
        if self._red is not None:
            self._orig.set_vectors(q, h, b, lb, ub)
            reduced = self._red.update(self._orig, store=False)
            if not self._new_x0_only(*reduced):
                self._qp.set_vectors(*reduced)
                self._set_data()
        elif not self._new_x0_only(q, h, b, lb, ub):
            self._qp.set_vectors(q, h, b, lb, ub)
            self._set_data()
        self._remember(q, h, b, lb, ub)
        return self

    def _remember(self, q, h, b, lb, ub):
        """Keep the shapes of the vectors given (``None`` for one not given) and their bytes
        (the QP holds copies of them), for :meth:`_x0_step` to tell the next call's unchanged
        ones."""
        self._last = None
        if self._b_runs() is None:
            return
        qp = self._orig
        given = [(v, a) for v, a in zip((q, h, lb, ub), (qp.q, qp.h, qp.lb, qp.ub))
                 if v is not None]
        self._last = (tuple(None if v is None else a.shape for v, a in
                            zip((q, h, lb, ub), (qp.q, qp.h, qp.lb, qp.ub))),
                      b"".join(a for _, a in given), qp.b.tobytes())

    def _b_runs(self):
        """The byte ranges of the QP's ``b`` (as given, :meth:`update`'s numbering) that a call
        moving only x0 leaves alone, or ``None`` when x0 does not come from ``b`` alone.
        Through auxiliary reductions x0's rows of ``b`` pass as they are
        (:meth:`~tinympc.structure.auxiliary.Reduction.source_rows`)."""
        runs = self._s.b_kept_runs
        if self._red is None or runs is None:
            return runs
        kept = self.__dict__.get("_red_runs")
        if kept is None:
            rows = self._red.source_rows(self._s.x0_b_rows)
            kept = self._red_runs = byte_runs(np.setdiff1d(np.arange(len(self._orig.b)), rows))
        return kept

    def _x0_step(self, q, h, b, lb, ub):
        """The usual MPC step, told cheaply: ``q``, ``h``, ``lb``, ``ub`` bit for bit the last
        call's (float64 arrays of the same shapes, or ``None`` again) and ``b`` changed only
        in the rows of x0; x0 is then computed from ``b`` alone. ``False`` (nothing changed)
        when that is not evident: the caller takes the general path (same results, checks
        and errors)."""
        last = self._last
        if (last is None or self._data is None or type(b) is not np.ndarray
                or b.dtype is not _F64 or b.shape != self._orig.b.shape):
            return False
        given = [v for v in (q, h, lb, ub) if v is not None]
        for v in given:
            if type(v) is not np.ndarray or v.dtype is not _F64:
                return False
        if tuple(None if v is None else v.shape for v in (q, h, lb, ub)) != last[0]:
            return False
        try:
            if b"".join(given) != last[1]:
                return False
        except (TypeError, ValueError, BufferError):      # not C-contiguous
            return False
        return self._b_step(b)

    def _b_step(self, b):
        """:meth:`_x0_step` for ``q``, ``h``, ``lb``, ``ub`` known to be the last call's."""
        last = self._last
        if (last is None or self._data is None or type(b) is not np.ndarray
                or b.dtype is not _F64 or b.shape != self._orig.b.shape):
            return False
        raw, old = b.tobytes(), last[2]
        for i, j in self._b_runs():
            if raw[i:j] != old[i:j]:
                return False
        if self._red is None:
            x0 = self._s.x0_of_b(b)
            if x0 is None:
                return False
            self._qp.b = b.copy()        # a new array: a result's snapshot keeps the old one
        else:
            b = b.copy()
            carried = self._red.carried_b(b)
            x0 = self._s.x0_of_b(carried[-1])
            if x0 is None:
                return False
            self._red.store_b(self._orig, b, carried)
        self._last = (last[0], last[1], raw)
        self.x0 = x0
        self.updates += 1
        return True

    def update_b(self, q, h, b, lb, ub):
        """:meth:`update` for a caller that checked that ``q``, ``h``, ``lb``, ``ub`` are, bit
        for bit, those of the last update (:attr:`updates` unchanged since): a ``b`` that only
        moves x0 is the cheap step without comparing them again."""
        if not self._b_step(b):
            self.update(q, h, b, lb, ub)
        return self

    def set_vectors(self, q, h, b, lb, ub, reduced=None):
        """Take new vectors for mapping a solution computed elsewhere back to the QP
        (:meth:`qp_point`), computing no MPC data (the generated module's solve:
        :mod:`tinympc.cvxpy_plugin.codegen`). The vectors are float64 arrays of the QP's
        sizes, stored unchecked (:meth:`QPData.store_vectors`); ``reduced``, when given,
        are the vectors of the QPs without the auxiliary variables (:meth:`reduced_vectors`'
        layout), else they are computed."""
        self._last = None
        self.updates += 1
        self._orig.store_vectors(q, h, b, lb, ub)
        if self._red is not None:
            if reduced is None:
                self._red.update(self._orig)
            else:
                self._red.store_chain(self._orig, reduced)
        return self

    def reduced_vectors(self):
        """The vectors of the QPs without the auxiliary variables (empty without them), of
        the last :meth:`set_vectors`: an affine function of the QP's vectors."""
        return np.zeros(0) if self._red is None else self._red.chain_vectors()

    def stage_vectors(self, q=None, h=None, b=None, lb=None, ub=None):
        """The MPC data of the vectors given, as :meth:`update` computes it, without touching
        the problem or the solver: ``(data, x0)`` (``data`` also for inconsistent bounds).

        The map these vectors -> MPC data is affine while every bound keeps its source;
        :func:`tinympc.structure.datamap.linearize` reads it off as a sparse matrix."""
        self.set_vectors(q, h, b, lb, ub)
        return self._s.mpc_data(self._qp, always=True)

    def vectors_consistent(self, q=None, h=None, b=None, lb=None, ub=None):
        """Whether the vectors given have consistent bounds (a feasible box per stage); as
        :meth:`stage_vectors`, it leaves them as the structure's current vectors."""
        self.set_vectors(q, h, b, lb, ub)
        return self._s.mpc_data(self._qp)[0] is not None

    def _new_x0_only(self, q, h, b, lb, ub):
        """Take the new vectors when they only move x0 (True), else change nothing (False)."""
        s, qp = self._s, self._qp
        box, fast = s.x1_box, s.fast_x0
        if (self._data is None or fast is None or not _same(q, qp.q) or not _same(h, qp.h, np.inf)
                or not _same(lb, qp.lb, -np.inf, fast.lb_keep)
                or not _same(ub, qp.ub, np.inf, fast.lb_keep)
                or not _same(b, qp.b, 0.0, fast.b_keep)):
            return False
        b = _vector("b", b, len(qp.b), 0.0)
        lo = hi = None
        if len(box):
            lo = np.asarray(lb, dtype=np.float64).reshape(-1)[box]
            hi = np.asarray(ub, dtype=np.float64).reshape(-1)[box]
            if not (np.isfinite(lo).all() and lo.tobytes() == hi.tobytes()):
                return False
        x0 = s.x0_fast(b, lo)
        if x0 is None:
            return False
        qp.b = b
        if len(box):         # new arrays: a result's snapshot (:class:`_Vectors`) keeps the old
            qp.lb, qp.ub = qp.lb.copy(), qp.ub.copy()
            qp.lb[box], qp.ub[box] = lo, hi
        self.x0 = x0
        return True

    def _set_data(self):
        s = self._s
        data, x0 = s.mpc_data(self._qp)
        if data is not None and self._cones is not None:
            data.update(self._cones.sets())
        self.x0 = x0
        # after vectors whose bounds cannot hold (no data), the problem and the solver of
        # the last data that could are kept: the next feasible vectors update them
        old = self._data if self._data is not None else self.__dict__.get("_held")
        self._data = data
        self._held = old if data is None else None
        if data is None:
            return
        if self.problem is None or old is None or not np.array_equal(old["f"], data["f"]):
            try:
                self.problem = s.make_problem(data)
            except DataError:
                self._data = None
                return
            self._solver = None
            return
        changed = {}
        for key in ("x_min", "x_max", "u_min", "u_max", "q", "r"):
            if not np.array_equal(old[key], data[key]):
                changed[key] = data[key]
        for key in ("x_halfspaces", "u_halfspaces"):
            if not np.array_equal(old[key][1], data[key][1]):
                changed[key] = data[key]
        if (s.p_x == 0):
            changed.pop("x_halfspaces", None)
        if (s.p_u == 0):
            changed.pop("u_halfspaces", None)
        if not changed:
            return
        try:
            if self._solver is not None:
                self._solver.update(**changed)   # the solver's own copy of the problem
            refs = {k: changed.pop(k) for k in ("q", "r") if k in changed}
            if changed:
                self.problem.set_constraints(**changed)
            if refs:
                self.problem.set_references(**refs)
        except DataError:
            # bounds or halfspaces that cannot hold together: the QP is infeasible
            self._data = None
            self.problem = None
            self._solver = None

    # ---------------------------------------------------------------- solve
    def solver(self, **settings):
        """The (cached, warm-started) :class:`TinyMPC` for this structure, with ``settings``."""
        if self.problem is None:
            raise DataError("h", "the QP's bounds are inconsistent (primal infeasible): no MPC "
                                 "problem to solve")
        if self._solver is not None and settings == self._settings_given:
            return self._solver
        wanted = Settings(**settings)
        if self._solver is None:
            self._solver = TinyMPC(self.problem, settings=wanted)
        elif wanted.as_dict() != self._solver.settings.as_dict():
            self._solver.update_settings(**wanted.as_dict())
        self._settings_given = dict(settings)
        return self._solver

    def solve(self, initvals=None, **settings):
        """Solve the QP for its current vectors; returns a :class:`QPResult`."""
        if self._data is None:
            Settings(**settings)   # still report bad settings
            return QPResult(found=False, status=PRIMAL_INFEASIBLE, x=None, y=None, z=None,
                            z_box=None, obj=None)
        solver = self.solver(**settings)
        if initvals is not None:
            v = np.asarray(initvals, dtype=np.float64).reshape(-1)
            if v.shape != (self.num_variables,):
                raise DataError("initvals", f"has {v.size} entries, expected "
                                            f"{self.num_variables}")
            x = np.zeros((self.N, self.n))
            xi = self.x_index
            valid = xi >= 0
            x[valid] = v[xi[valid]]
            solver.warm_start(x=x, u=v[self.u_index])
        sol = solver.solve(self.x0)
        return self.result(sol)

    # ------------------------------------------------------- back to the QP
    def _lifted(self, solution):
        v = self._s.primal(solution.x, solution.u)
        y, z, z_box = self._s.duals(self._qp, solution, v)
        if self._red is not None:
            v, y, z, z_box = self._red.lift(self._orig, v, y, z, z_box)
        return v, y, z, z_box

    def qp_point(self, solution):
        """``(v, y, z, z_box)``: the QP's primal vector and duals of a
        :class:`~tinympc.Solution` (qpsolvers' conventions)."""
        return self._lifted(solution)

    def primal(self, solution):
        """The QP's primal vector of a :class:`~tinympc.Solution`."""
        return self._lifted(solution)[0]

    def duals(self, solution):
        """``(y, z, z_box)`` of a :class:`~tinympc.Solution`, in qpsolvers' conventions."""
        return self._lifted(solution)[1:]

    def objective(self, v):
        """The QP's own objective 1/2 v'Pv + q'v."""
        return self._orig.objective(np.asarray(v, dtype=np.float64))

    def residuals(self, v, y, z, z_box):
        """QP primal and dual residuals (infinity norms), as qpsolvers computes them."""
        qp = self._orig
        pri = max(0.0,
                  float(np.max(qp.G @ v - qp.h, initial=0.0)),
                  float(np.max(np.abs(qp.A @ v - qp.b), initial=0.0)),
                  float(np.max(qp.lb - v, initial=0.0)),
                  float(np.max(v - qp.ub, initial=0.0)))
        dua = float(np.max(np.abs(qp.P @ v + qp.q + qp.A.T @ y + qp.G.T @ z + z_box),
                           initial=0.0))
        return pri, dua

    def result(self, sol):
        """The :class:`QPResult` of a :class:`~tinympc.Solution`. Without auxiliary variables
        or cones the duals and the objective are computed on first access, from the solution
        and the QP's vectors of this solve."""
        common = dict(found=sol.status == SOLVED, status=sol.status, solution=sol,
                      iterations=sol.iterations, solve_time=sol.solve_time, structure=self)
        if self._red is None and self._cones is None:
            s, vectors, P = self._s, _Vectors(self._qp), self._qp.P
            v = s.primal(sol.x, sol.u)

            def lazy():
                y, z, z_box = s.duals(vectors, sol, v)
                return y, z, z_box, float(0.5 * v @ (P @ v) + vectors.q @ v)
            return QPResult(x=v, lazy=lazy, **common)
        v, y, z, z_box = self._lifted(sol)
        return QPResult(x=v, y=y, z=z, z_box=z_box, obj=self.objective(v),
                        z_soc=self._soc_duals(sol), **common)

    def _soc_duals(self, sol):
        return None

    def __repr__(self):
        return (f"MPCStructure(N={self.N}, n={self.n}, m={self.m}, "
                f"x1={'eliminated' if self.eliminated_x1 else 'fixed'})")


class ConeStructure(MPCStructure):
    """The MPC structure of a conic program: a QP and second-order cone rows
    ``d - C v in SOC(dims)`` (:mod:`tinympc.structure.cones`), read as per-stage cones on
    states and inputs (``x_cones``, ``u_cones`` of the :class:`~tinympc.MPCProblem`).

    Norm epigraph variables are eliminated first (:class:`~tinympc.structure.cones.Epigraphs`);
    the indices, results and errors are in the numbering of the program as given.
    """

    def __init__(self, qp, soc, auxiliaries_first=False):
        self._full, self._soc_full = qp, soc
        self._epi = Epigraphs(qp, soc)
        reduced, self._soc = self._epi.reduce(qp, soc)
        try:
            super().__init__(reduced, auxiliaries_first)
        except NotMPCStructuredError as exc:
            if exc.template is None:
                raise
            variables = self._epi.keep[exc.variables]
            raise NotMPCStructuredError(exc.rule, fill_in(exc.template, variables), variables,
                                        exc.template) from None

    def _stage_cones(self):
        return StageCones(self._soc, MPCStructure.x_index.fget(self),
                          MPCStructure.u_index.fget(self))

    num_variables = property(lambda self: self._full.nv)

    @property
    def x_index(self):
        xi = MPCStructure.x_index.fget(self)
        return np.where(xi >= 0, self._epi.keep[np.maximum(xi, 0)], -1)

    @property
    def u_index(self):
        return self._epi.keep[MPCStructure.u_index.fget(self)]

    @property
    def auxiliary(self):
        return np.union1d(self._epi.vars, self._epi.keep[MPCStructure.auxiliary.fget(self)])

    def update(self, q=None, h=None, b=None, lb=None, ub=None, d=None):
        """New vectors (``d``: the cone rows' offsets, which must stay zero on the stages)."""
        self._full.set_vectors(q, h, b, lb, ub)
        self._soc_full.set_offsets(d)
        vectors, d_r = self._epi.vectors(self._full, self._soc_full)
        self._cones.check(d_r)
        return super().update(*vectors)

    def _lifted(self, solution):
        v, y, z, z_box = super()._lifted(solution)
        return self._epi.lift(self._full, v, y, z, z_box, self._cones.duals(solution))

    def _soc_duals(self, sol):
        return self._cones.duals(sol)

    def objective(self, v):
        return self._full.objective(np.asarray(v, dtype=np.float64))

    def residuals(self, v, y, z, z_box, z_soc=None):
        """Primal (with the cones' violation) and dual residuals of the conic program."""
        qp, soc = self._full, self._soc_full
        pri = max(0.0,
                  float(np.max(qp.G @ v - qp.h, initial=0.0)),
                  float(np.max(np.abs(qp.A @ v - qp.b), initial=0.0)),
                  float(np.max(qp.lb - v, initial=0.0)),
                  float(np.max(v - qp.ub, initial=0.0)), soc.violation(v))
        r = qp.P @ v + qp.q + qp.A.T @ y + qp.G.T @ z + z_box
        if z_soc is not None:
            r = r + soc.C.T @ z_soc
        return pri, float(np.max(np.abs(r), initial=0.0))


def detect(P, q, G=None, h=None, A=None, b=None, lb=None, ub=None, soc=None, verbose=False,
           auxiliaries_first=False):
    """Detect the MPC structure of a QP (dense or ``scipy.sparse`` matrices).

    Parameters
    ----------
    P, q, G, h, A, b, lb, ub :
        The QP ``min 1/2 v'Pv + q'v  s.t.  G v <= h, A v = b, lb <= v <= ub`` (qpsolvers'
        names; ``None`` for an absent constraint).
    soc : (C, d, dims), optional
        Second-order cone rows ``d - C v in SOC(dims[0]) x SOC(dims[1]) x ...`` (CVXPY's
        conic form, ``SOC(p) = {(t, y) : ||y|| <= t}``): per-stage cones on states or inputs
        (docs/detection.md, "Cones"); the result is then a :class:`ConeStructure`.
    auxiliaries_first : bool
        Try the QP with its auxiliary variables eliminated before the QP as given (the CVXPY
        adapter: a modeling tool's QP usually has them). The result is the same exact
        reading; only the detection time differs (33 -> 14 ms on the quadrotor through CVXPY).
    verbose : bool
        Print one line with the dimensions found and the time detection took (the CVXPY
        and qpsolvers adapters pass their ``verbose``: detection happens once per problem,
        on the first solve, and can take long on a large one).

    Returns
    -------
    MPCStructure
        A new structure, owned by the caller (call :meth:`MPCStructure.update` with the
        next step's vectors to reuse it and its warm-started solver).

    Raises
    ------
    NotMPCStructuredError
        The QP is not an MPC problem; the error names the rule that failed and where.
    DataError
        Malformed input (shapes, NaN).
    """
    qp = QPData(P, q, G, h, A, b, lb, ub)
    if soc is None:
        structure = MPCStructure(qp, auxiliaries_first)
        structure._remember(q, h, b, lb, ub)
    else:
        C, d, dims = soc
        structure = ConeStructure(qp, SOCRows(C, d, dims, qp.nv), auxiliaries_first)
    if verbose:
        print(describe(structure), flush=True)
    return structure


def describe(structure):
    """One line: what detection found in how long (``detect(..., verbose=True)`` prints it)."""
    prob = structure.problem
    found = ("inconsistent bounds (infeasible)" if prob is None else
             f"n={prob.n} states, m={prob.m} inputs, N={prob.N} stages"
             + (", time-varying model" if prob.time_varying else ""))
    return (f"tinympc: MPC structure detected in {structure.detection_time * 1e3:.1f} ms "
            f"({found}); solves with the same matrices reuse it")
