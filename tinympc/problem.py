"""Problem data: the MPC problem exactly as the user states it.

    minimize   sum_{k=1}^{N-1} 1/2 (x_k - xr_k)' Q (x_k - xr_k) + q_k' x_k
                             + 1/2 (u_k - ur_k)' R (u_k - ur_k) + r_k' u_k
               + 1/2 (x_N - xr_N)' Qf (x_N - xr_N) + q_N' x_N
    subject to x_{k+1} = A x_k + B u_k + f,   x_1 = x0,
               x_k in X_k (k = 1..N),  u_k in U_k (k = 1..N-1)

Time-varying (LTV) data: ``A``, ``B``, ``f`` may be given per transition
x_k -> x_{k+1} (k = 1..N-1, leading axis N-1), ``Q`` and ``R`` per stage (Q_k weighs
x_k for k = 1..N-1, R_k weighs u_k). Q_1 weighs x_1 = x0, which is data: it adds a
constant to the objective and does not change the solution.

``N`` is the number of knot points (states x_1..x_N, inputs u_1..u_{N-1}, the
TinyMPC paper's convention). Arrays are stage-major: ``x`` has shape (N, n)
and row 0 is x_1 = x0. ``X_k`` and ``U_k`` are :class:`~tinympc.sets.StageSets`
(boxes intersected with halfspaces). Since x_1 = x0 is data, the stage-1 state
set is not iterated on by the solver: x0 is checked against it and a violation
makes the problem primal infeasible.
"""

import math

import numpy as np

from ._validate import as_matrix, as_stagewise, check_symmetric_psd, dense_array
from .errors import DataError
from .sets import ConeSets, StageSets


def _positive_int(name, value, minimum):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise DataError(name, f"must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise DataError(name, f"must be at least {minimum}, got {value}")
    return int(value)


def stage_matrix(M, k):
    """``M_k`` of a matrix given once (2-D) or per stage (3-D); 0-based stage ``k``."""
    return M[k] if M.ndim == 3 else M


def stage_vector(v, k):
    """``v_k`` of a vector given once (1-D) or per stage (2-D)."""
    return v[k] if v.ndim == 2 else v


def stage_products(M, X, transpose=False):
    """Rows ``M_k X_k`` (``M_k' X_k`` with ``transpose``) for ``X`` (S, d), ``M`` one matrix
    or S of them (stage ``k`` of ``X`` with ``M_k``)."""
    if M.ndim == 2:
        return X @ (M if transpose else M.T)
    return np.einsum("kji,kj->ki" if transpose else "kij,kj->ki", M, X)


def _transition(k):
    """The name of entry ``k`` of a per-transition array (A, B, f), for the messages."""
    return f"transition x_{k + 1} -> x_{k + 2}"


def _stage_data(name, value, shape, stages, per, label):
    """``value`` as one array of ``shape`` or ``stages`` of them (leading axis).

    ``per`` names what the leading axis counts, ``label(k)`` its entry k, for the messages.
    """
    arr = dense_array(name, value, label)
    shape = tuple(shape)
    if arr.shape != shape and arr.shape != (stages,) + shape:
        raise DataError(name, f"has shape {arr.shape}, expected {shape} (time-invariant) or "
                              f"{(stages,) + shape} (one per {per})")
    if not np.all(np.isfinite(arr)):
        where = ""
        if arr.shape != shape:
            k = int(np.flatnonzero(~np.isfinite(arr.reshape(stages, -1)).all(axis=1))[0])
            where = f" (at {label(k)})"
        raise DataError(name, "contains NaN or inf" + where)
    return np.ascontiguousarray(arr)


def _check_stabilizable(A, B):
    """PBH test: rank [A - lambda I, B] = n for every eigenvalue with |lambda| >= 1."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1.0 - 1e-9:
            M = np.hstack([A - lam * np.eye(n), B])
            s = np.linalg.svd(M, compute_uv=False)
            if s[-1] <= 1e-9 * max(1.0, s[0]):
                raise DataError("A", f"(A, B) is not stabilizable (mode {lam:.4g} is not "
                                     "controllable), so Qf=None (the infinite-horizon LQR "
                                     "cost-to-go) does not exist; pass Qf explicitly")


def lqr_cost_to_go(A, B, Q, R):
    """Infinite-horizon LQR cost-to-go ``P`` of (A, B, Q, R) (discrete Riccati equation).

    Solved for the weights divided by their largest entry (``P`` scales with them: weights
    of 1e30 gave an indefinite ``P`` unscaled) and checked: finite, positive semidefinite."""
    _check_stabilizable(A, B)
    scale = float(max(np.max(np.abs(Q)), np.max(np.abs(R))))
    low = np.linalg.eigvalsh(R)[0]
    if not low > 1e-12 * scale:
        raise DataError("R", f"must be positive definite when Qf=None (the infinite-horizon "
                             f"LQR cost-to-go needs it; its smallest eigenvalue is {low:.3g}, "
                             f"the weights' largest entry {scale:.3g}); pass Qf explicitly")
    try:
        import scipy.linalg     # on use: at the top it adds about 30 ms to `import tinympc`
        P = scipy.linalg.solve_discrete_are(A, B, Q / scale, R / scale)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DataError("Qf", f"Qf=None: the discrete Riccati equation has no stabilizing "
                              f"solution ({exc}); pass Qf explicitly") from None
    P = 0.5 * (P + P.T)
    if not np.all(np.isfinite(P)) or np.linalg.eigvalsh(P)[0] < -1e-9 * np.max(np.abs(P)):
        raise DataError("Qf", "Qf=None: the discrete Riccati equation's solution is not "
                              "positive semidefinite to working accuracy (badly conditioned "
                              "A, B, Q, R); pass Qf explicitly")
    return P * scale


def _dimensions(A, B, N):
    """``(n, m)`` of ``A`` (n, n) or (N-1, n, n) and ``B`` (n, m) or (N-1, n, m)."""
    trans = f"transition x_k -> x_{{k+1}}, k = 1..{N - 1}"
    # shapes only here: the values are checked per stage (_stage_data)
    A = dense_array("A", A, _transition)
    if not (A.ndim in (2, 3) and A.shape[-1] == A.shape[-2] and A.shape[-1] > 0
            and (A.ndim == 2 or A.shape[0] == N - 1)):
        raise DataError("A", f"must be a non-empty square matrix (n, n) or one per "
                             f"{trans} ({N - 1}, n, n), got shape {A.shape}")
    n = A.shape[-1]
    B = dense_array("B", B, _transition)
    if not (B.ndim in (2, 3) and B.shape[-2] == n and B.shape[-1] > 0
            and (B.ndim == 2 or B.shape[0] == N - 1)):
        raise DataError("B", f"must have shape ({n}, m) with m >= 1, or one per {trans} "
                             f"({N - 1}, {n}, m), got shape {B.shape}")
    return n, B.shape[-1]


def _symmetric_stages(name, M):
    """Check a weight (one, or one per stage) symmetric PSD; return it symmetrised."""
    if M.ndim == 2:
        check_symmetric_psd(name, M)
    else:
        for k, Mk in enumerate(M):
            check_symmetric_psd(f"{name}[{k}] (stage {k + 1})", Mk)
    return np.ascontiguousarray(0.5 * (M + np.swapaxes(M, -1, -2)))


def _quadratic_sum(W, X):
    """``sum_k X_k' W_k X_k`` (``W`` one matrix or one per row of ``X``)."""
    return float(np.sum(stage_products(W, X) * X))


class MPCProblem:
    """A linear MPC problem with quadratic cost, box and halfspace constraints.

    Parameters
    ----------
    A : (n, n) or (N-1, n, n) array_like
        State transition matrix, or one per transition x_k -> x_{k+1} (k = 1..N-1; LTV).
        Every matrix argument may also be a scipy.sparse matrix (it is stored dense: the
        core works on dense stage blocks).
    B : (n, m) or (N-1, n, m) array_like
        Input matrix (or one per transition).
    Q : (n, n) or (N-1, n, n) array_like
        Stage state weight (or one per stage x_1..x_{N-1}; Q_1 weighs x_1 = x0, a constant
        of the objective), symmetric positive semidefinite.
    R : (m, m) or (N-1, m, m) array_like
        Input weight (or one per input u_1..u_{N-1}), symmetric positive semidefinite
        (``R = 0`` is allowed).
    N : int
        Number of knot points (N >= 2): states x_1..x_N, inputs u_1..u_{N-1}.
    Qf : (n, n) array_like, optional
        Terminal weight, honoured exactly. ``None`` means the infinite-horizon
        LQR cost-to-go of (A, B, Q, R); with time-varying data, of the last stage's
        (A_{N-1}, B_{N-1}, Q_{N-1}, R_{N-1}), as if they were held after the horizon.
    f : (n,) or (N-1, n) array_like, optional
        Affine dynamics term: x_{k+1} = A x_k + B u_k + f (or f_k per transition).
    x_min, x_max : scalar, (n,) or (N, n) array_like, optional
        State bounds (+-inf for none), the same at every stage or per stage.
    u_min, u_max : scalar, (m,) or (N-1, m) array_like, optional
        Input bounds.
    x_halfspaces, u_halfspaces : tuple (G, h), optional
        Halfspaces ``G x_k <= h`` with ``G`` of shape (p, n) or (N, p, n) and ``h``
        of shape (p,) or (N, p) (inputs: N-1 stages); ``h = +inf`` disables a row.
    x_cones, u_cones : sequence of (indices, c), optional
        Second-order cones ``||v[indices[:-1]]|| <= c v[indices[-1]]`` on the states
        (inputs) at every stage (``c`` a positive scalar or one value per stage, ``inf``
        for no cone there); the cones of one side use disjoint components
        (:class:`~tinympc.sets.ConeSets`).
    x_ref : (n,) or (N, n) array_like, optional
        State reference: the cost is 1/2 (x_k - x_ref_k)' Q (x_k - x_ref_k).
    u_ref : (m,) or (N-1, m) array_like, optional
        Input reference.
    q : (n,) or (N, n) array_like, optional
        Extra linear state cost q_k' x_k.
    r : (m,) or (N-1, m) array_like, optional
        Extra linear input cost r_k' u_k.
    """

    def __init__(self, A, B, Q, R, N, Qf=None, f=None, x_min=None, x_max=None,
                 u_min=None, u_max=None, x_halfspaces=None, u_halfspaces=None,
                 x_ref=None, u_ref=None, q=None, r=None, x_cones=None, u_cones=None):
        self.N = N = _positive_int("N", N, 2)
        self.n, self.m = _dimensions(A, B, N)   # then the dimensions stay
        self.Qf_is_lqr = Qf is None
        self._set_model(A, B, f, Q, R, Qf)
        n, m = self.n, self.m
        self.x_sets = StageSets("x", self.N, n, x_min, x_max, x_halfspaces)
        self.u_sets = StageSets("u", self.N - 1, m, u_min, u_max, u_halfspaces)
        self.x_cones = ConeSets("x", self.N, n, x_cones or ())
        self.u_cones = ConeSets("u", self.N - 1, m, u_cones or ())
        self._check_cones_meet_boxes(self.x_cones, self.u_cones, self.x_sets, self.u_sets)
        self.set_references(x_ref=x_ref, u_ref=u_ref, q=q, r=r, replace=True)

    @staticmethod
    def _check_cones_meet_boxes(x_cones, u_cones, x_sets, u_sets):
        x_cones.check_meets_box(x_sets)
        u_cones.check_meets_box(u_sets)

    # ------------------------------------------------------------------ data
    def set_model(self, A=None, B=None, f=None, Q=None, R=None):
        """Replace dynamics and weights (a new linearization); ``None`` keeps the current one.

        Each may be given once or per stage as in the constructor (the problem becomes
        time-varying or time-invariant accordingly). With ``Qf=None`` at construction the
        terminal weight is recomputed (the LQR cost-to-go of the new last stage).
        """
        given = dict(A=A, B=B, f=f, Q=Q, R=R)
        new = {name: self._model_argument(name, value) for name, value in given.items()
               if value is not None}
        frozen = not self.A.flags.writeable   # a solver's own copy stays read-only
        for name, value in new.items():
            setattr(self, name, value)
        self._finish_model(None if self.Qf_is_lqr else self.Qf, checked=True)
        if frozen:
            for arr in (*new.values(), self.Qf):
                arr.setflags(write=False)

    def _set_model(self, A, B, f, Q, R, Qf):
        for name, value in dict(A=A, B=B, f=f, Q=Q, R=R).items():
            setattr(self, name, self._model_argument(name, value))
        self._finish_model(Qf)

    def _model_argument(self, name, value):
        """A validated model array: one, or one per transition (A, B, f) / stage (Q, R)."""
        N, n, m = self.N, self.n, self.m
        trans = f"transition x_k -> x_{{k+1}}, k = 1..{N - 1}"
        if name in ("A", "B"):
            return _stage_data(name, value, (n, n) if name == "A" else (n, m), N - 1, trans,
                               _transition)
        if name == "f":
            return (np.zeros(n) if value is None
                    else _stage_data("f", value, (n,), N - 1, trans, _transition))
        if name == "Q":
            return _symmetric_stages("Q", _stage_data("Q", value, (n, n), N - 1,
                                                      f"stage x_k, k = 1..{N - 1}",
                                                      lambda k: f"stage x_{k + 1}"))
        return _symmetric_stages("R", _stage_data("R", value, (m, m), N - 1,
                                                  f"input u_k, k = 1..{N - 1}",
                                                  lambda k: f"input u_{k + 1}"))

    def _finish_model(self, Qf, checked=False):
        """Set Qf (``None``: the LQR cost-to-go of the last stage; ``checked``: Qf is the
        problem's own, already validated) and ``time_varying``."""
        A, B, f, Q, R, N, n = self.A, self.B, self.f, self.Q, self.R, self.N, self.n
        if Qf is None:
            # LTV: the cost-to-go of the last stage's data, as if it were held forever.
            last = N - 2
            Qf = lqr_cost_to_go(stage_matrix(A, last), stage_matrix(B, last),
                                stage_matrix(Q, last), stage_matrix(R, last))
        elif not checked:
            Qf = as_matrix("Qf", Qf, (n, n))
            check_symmetric_psd("Qf", Qf)
            Qf = 0.5 * (Qf + Qf.T)
        self.Qf = Qf
        #: Whether any of A, B, f, Q, R is given per stage (the caches are then per stage).
        self.time_varying = any(a.ndim == d + 1 for a, d in (
            (A, 2), (B, 2), (f, 1), (Q, 2), (R, 2)))

    def set_references(self, x_ref=None, u_ref=None, q=None, r=None, replace=False):
        """Set references and linear terms (``None`` keeps the current one unless ``replace``)."""
        N, n, m = self.N, self.n, self.m
        if replace or x_ref is not None:
            self.x_ref = as_stagewise("x_ref", x_ref, N, n, 0.0, allow_inf=False)
        if replace or u_ref is not None:
            self.u_ref = as_stagewise("u_ref", u_ref, N - 1, m, 0.0, allow_inf=False)
        if replace or q is not None:
            self.q = as_stagewise("q", q, N, n, 0.0, allow_inf=False)
        if replace or r is not None:
            self.r = as_stagewise("r", r, N - 1, m, 0.0, allow_inf=False)

    def set_constraints(self, x_min=None, x_max=None, u_min=None, u_max=None,
                        x_halfspaces=None, u_halfspaces=None, x_cones=None, u_cones=None):
        """Replace constraint data; an argument left as ``None`` keeps its current value
        (``x_cones=()`` removes the state cones)."""
        new_xc = self.x_cones if x_cones is None else ConeSets("x", self.N, self.n, x_cones)
        new_uc = self.u_cones if u_cones is None else ConeSets("u", self.N - 1, self.m, u_cones)
        xs, us = self.x_sets, self.u_sets
        new_x = StageSets("x", self.N, self.n,
                          xs.lower if x_min is None else x_min,
                          xs.upper if x_max is None else x_max,
                          xs.halfspaces if x_halfspaces is None else x_halfspaces,
                          changed="upper" if x_min is None and x_max is not None else None)
        new_u = StageSets("u", self.N - 1, self.m,
                          us.lower if u_min is None else u_min,
                          us.upper if u_max is None else u_max,
                          us.halfspaces if u_halfspaces is None else u_halfspaces,
                          changed="upper" if u_min is None and u_max is not None else None)
        self._check_cones_meet_boxes(new_xc, new_uc, new_x, new_u)
        self.x_sets, self.u_sets = new_x, new_u
        self.x_cones, self.u_cones = new_xc, new_uc

    def linear_terms(self):
        """Linear cost of the stated problem: ``(q_eff (N, n), r_eff (N-1, m), constant)``.

        ``q_eff_k = q_k - Q x_ref_k`` (``Qf`` at the last stage), ``r_eff_k = r_k - R u_ref_k``;
        ``constant`` collects 1/2 x_ref' Q x_ref and 1/2 u_ref' R u_ref.
        """
        Q, R, xr, ur = self.Q, self.R, self.x_ref, self.u_ref
        q_eff = self.q.copy()
        q_eff[:-1] -= stage_products(Q, xr[:-1])
        q_eff[-1] -= self.Qf @ xr[-1]
        r_eff = self.r - stage_products(R, ur)
        const = 0.5 * (_quadratic_sum(Q, xr[:-1]) + xr[-1] @ self.Qf @ xr[-1]
                       + _quadratic_sum(R, ur))
        return q_eff, r_eff, float(const)

    def model_arrays(self):
        """``A, B, f, Q, R`` as the C core holds them (``tiny_model``): one entry each
        (time-invariant) or all of them per stage (``(N-1, ...)``) when any one varies."""
        arrays = dict(A=self.A, B=self.B, f=self.f, Q=self.Q, R=self.R)
        if not self.time_varying:
            return arrays
        # A solver's read-only copy: its arrays are replaced, never written, so the
        # broadcast copies are kept while the arrays are the same objects.
        key = tuple(map(id, arrays.values()))
        kept = getattr(self, "_model_arrays", None)
        if kept is not None and kept[0] == key:
            return kept[1]
        S, n, m = self.N - 1, self.n, self.m
        shapes = dict(A=(n, n), B=(n, m), f=(n,), Q=(n, n), R=(m, m))
        out = {name: arr if arr.shape == (S,) + shapes[name]
               else np.ascontiguousarray(np.broadcast_to(arr, (S,) + shapes[name]))
               for name, arr in arrays.items()}
        if not any(arr.flags.writeable for arr in arrays.values()):
            self._model_arrays = (key, out, arrays)   # holding them keeps the ids unique
        return out

    def objective(self, x, u):
        """Value of the stated cost at a trajectory ``x`` (N, n), ``u`` (N-1, m)."""
        return self.objective_function()(x, u)

    def objective_function(self):
        """The stated cost as a function of ``(x, u)``, bound to the current data
        (a :class:`StatedCost`: it pickles with a Solution).

        References and linear terms are replaced (never mutated) by
        :meth:`set_references`, so the function keeps evaluating the cost of the
        problem as it was when it was made.
        """
        return StatedCost(self.Q, self.R, self.Qf, self.x_ref, self.u_ref, self.q, self.r)

    def copy(self, frozen=False):
        """An independent copy; ``frozen``: its arrays read-only (a solver's own copy, changed
        only through ``TinyMPC.update``, which replaces arrays rather than writing into them)."""
        new = _deep_copy(self, {})
        if frozen:
            for owner in (new, new.x_sets, new.u_sets, new.x_cones, new.u_cones):
                for value in vars(owner).values():
                    if isinstance(value, np.ndarray):
                        value.setflags(write=False)
        return new

    @property
    def penalty_copies(self):
        """``(c_x, c_u)``: the consensus copies ADMM keeps of the states and the inputs (one
        for the boxes and halfspaces, one more where cones are present); the primal step's
        weights are ``Q + c_x rho I`` and ``R + c_u rho I``."""
        return 1 + bool(self.x_cones), 1 + bool(self.u_cones)

    def state_violation(self, k, v):
        """``(amount, description)`` of the worst violation of stage ``k``'s state constraints."""
        return max(self.x_sets.worst_violation(k, v), self.x_cones.worst_violation(k, v),
                   key=lambda found: found[0])

    def rollout(self, x0, u):
        """States ``x`` (N, n) produced by the inputs ``u`` (N-1, m) from ``x_1 = x0``."""
        x = np.empty((self.N, self.n))
        x[0] = x0
        A, B, f = self.A, self.B, self.f
        for k in range(self.N - 1):
            x[k + 1] = stage_matrix(A, k) @ x[k] + stage_matrix(B, k) @ u[k] + stage_vector(f, k)
        return x

    def check_x0(self, x0):
        """Validate an initial state and return it as a float array of shape (n,)."""
        if (type(x0) is np.ndarray and x0.dtype == np.float64 and x0.shape == (self.n,)
                and math.isfinite(x0.dot(x0))):
            return x0   # the common case in an MPC loop, without a copy (|x0|^2 overflows
                        # only beyond 1e154: such an x0 takes the checked path below)
        return as_matrix("x0", np.ravel(x0) if np.ndim(x0) == 2 and 1 in np.shape(x0) else x0,
                         (self.n,))

    def __repr__(self):
        return (f"MPCProblem(n={self.n}, m={self.m}, N={self.N}, "
                f"{'time-varying, ' if self.time_varying else ''}"
                f"x halfspaces={self.x_sets.num_halfspaces}, "
                f"u halfspaces={self.u_sets.num_halfspaces}, x cones={self.x_cones.num_cones}, "
                f"u cones={self.u_cones.num_cones})")


class StatedCost:
    """The stated cost ``sum_k 1/2 dx'Q dx + 1/2 du'R du + q'x + r'u + 1/2 dx_N'Qf dx_N``
    (``dx = x - x_ref``, ``du = u - u_ref``) of ``(x, u)``, for the data it was made with."""

    __slots__ = ("Q", "R", "Qf", "x_ref", "u_ref", "q", "r")

    def __init__(self, Q, R, Qf, x_ref, u_ref, q, r):
        self.Q, self.R, self.Qf, self.x_ref, self.u_ref, self.q, self.r = Q, R, Qf, x_ref, u_ref, q, r

    def __call__(self, x, u):
        dx = x - self.x_ref
        du = u - self.u_ref
        val = 0.5 * (_quadratic_sum(self.Q, dx[:-1]) + dx[-1] @ self.Qf @ dx[-1]
                     + _quadratic_sum(self.R, du))
        return float(val + np.sum(self.q * x) + np.sum(self.r * u))


_ATOMIC = (type(None), bool, int, float, complex, str, bytes)


def _deep_copy(value, memo):
    """``copy.deepcopy(value, memo)`` for a problem's data, without deepcopy's generic
    protocol where the types are known: float and int arrays (``copy(order="K")``, as
    ``ndarray.__deepcopy__``), lists, tuples, dicts, and :class:`MPCProblem`,
    :class:`~tinympc.sets.StageSets`, :class:`~tinympc.sets.ConeSets` (their ``__dict__``
    copied). Shared objects stay shared (``memo``, deepcopy's own); anything else goes to
    ``copy.deepcopy`` with the same ``memo``."""
    kind = type(value)
    if kind in _ATOMIC:
        return value
    found = memo.get(id(value), memo)
    if found is not memo:
        return found
    if kind is np.ndarray and value.dtype.kind in "biuf":
        new = value.copy(order="K")
    elif kind is tuple:
        new = tuple(_deep_copy(v, memo) for v in value)
    elif kind is list:
        new = memo[id(value)] = []
        new.extend(_deep_copy(v, memo) for v in value)
    elif kind is dict:
        new = memo[id(value)] = {}
        new.update((_deep_copy(k, memo), _deep_copy(v, memo)) for k, v in value.items())
    elif kind in (MPCProblem, StageSets, ConeSets):
        new = memo[id(value)] = object.__new__(kind)
        new.__dict__.update((k, _deep_copy(v, memo)) for k, v in value.__dict__.items())
    else:
        import copy

        return copy.deepcopy(value, memo)
    memo[id(value)] = new
    return new
