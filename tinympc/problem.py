"""Problem data: the MPC problem exactly as the user states it.

    minimize   sum_{k=1}^{N-1} 1/2 (x_k - xr_k)' Q (x_k - xr_k) + q_k' x_k
                             + 1/2 (u_k - ur_k)' R (u_k - ur_k) + r_k' u_k
               + 1/2 (x_N - xr_N)' Qf (x_N - xr_N) + q_N' x_N
    subject to x_{k+1} = A x_k + B u_k + f,   x_1 = x0,
               x_k in X_k (k = 1..N),  u_k in U_k (k = 1..N-1)

``N`` is the number of knot points (states x_1..x_N, inputs u_1..u_{N-1}, the
TinyMPC paper's convention). Arrays are stage-major: ``x`` has shape (N, n)
and row 0 is x_1 = x0. ``X_k`` and ``U_k`` are :class:`~tinympc.sets.StageSets`
(boxes intersected with halfspaces). Since x_1 = x0 is data, the stage-1 state
set is not iterated on by the solver: x0 is checked against it and a violation
makes the problem primal infeasible.
"""

import numpy as np
import scipy.linalg

from ._validate import as_matrix, as_stagewise, check_symmetric_psd
from .errors import DataError
from .sets import ConeSets, StageSets


def _positive_int(name, value, minimum):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise DataError(name, f"must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise DataError(name, f"must be at least {minimum}, got {value}")
    return int(value)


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
    """Infinite-horizon LQR cost-to-go ``P`` of (A, B, Q, R) (discrete Riccati equation)."""
    _check_stabilizable(A, B)
    if np.linalg.eigvalsh(R)[0] <= 1e-12 * max(1.0, np.max(np.abs(R))):
        raise DataError("R", "must be positive definite when Qf=None (the infinite-horizon "
                             "LQR cost-to-go needs it); pass Qf explicitly")
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DataError("Qf", f"Qf=None: the discrete Riccati equation has no stabilizing "
                              f"solution ({exc}); pass Qf explicitly") from None
    return 0.5 * (P + P.T)


class MPCProblem:
    """A linear MPC problem with quadratic cost, box and halfspace constraints.

    Parameters
    ----------
    A : (n, n) array_like
        State transition matrix. Every matrix argument may also be a scipy.sparse matrix
        (it is stored dense: the core works on dense stage blocks).
    B : (n, m) array_like
        Input matrix.
    Q : (n, n) array_like
        Stage state weight, symmetric positive semidefinite (dense allowed).
    R : (m, m) array_like
        Input weight, symmetric positive semidefinite (``R = 0`` is allowed).
    N : int
        Number of knot points (N >= 2): states x_1..x_N, inputs u_1..u_{N-1}.
    Qf : (n, n) array_like, optional
        Terminal weight, honoured exactly. ``None`` means the infinite-horizon
        LQR cost-to-go of (A, B, Q, R).
    f : (n,) array_like, optional
        Affine dynamics term: x_{k+1} = A x_k + B u_k + f.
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
        self.N = _positive_int("N", N, 2)
        A = as_matrix("A", A, np.shape(A))
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
            raise DataError("A", f"must be a non-empty square matrix, got shape {A.shape}")
        n = A.shape[0]
        B = as_matrix("B", B, np.shape(B))
        if B.ndim != 2 or B.shape[0] != n or B.shape[1] == 0:
            raise DataError("B", f"must have shape ({n}, m) with m >= 1, got shape {B.shape}")
        m = B.shape[1]
        self.n, self.m = n, m
        self.A, self.B = np.ascontiguousarray(A), np.ascontiguousarray(B)
        self.Q = as_matrix("Q", Q, (n, n))
        self.R = as_matrix("R", R, (m, m))
        check_symmetric_psd("Q", self.Q)
        check_symmetric_psd("R", self.R)
        self.Q = 0.5 * (self.Q + self.Q.T)
        self.R = 0.5 * (self.R + self.R.T)
        self.Qf_is_lqr = Qf is None
        if Qf is None:
            self.Qf = lqr_cost_to_go(self.A, self.B, self.Q, self.R)
        else:
            self.Qf = as_matrix("Qf", Qf, (n, n))
            check_symmetric_psd("Qf", self.Qf)
            self.Qf = 0.5 * (self.Qf + self.Qf.T)
        self.f = np.zeros(n) if f is None else as_matrix("f", f, (n,))
        self.x_sets = StageSets("x", self.N, n, x_min, x_max, x_halfspaces)
        self.u_sets = StageSets("u", self.N - 1, m, u_min, u_max, u_halfspaces)
        self.x_cones = ConeSets("x", self.N, n, x_cones or ())
        self.u_cones = ConeSets("u", self.N - 1, m, u_cones or ())
        self.set_references(x_ref=x_ref, u_ref=u_ref, q=q, r=r, replace=True)

    # ------------------------------------------------------------------ data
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
        if x_cones is not None:
            self.x_cones = ConeSets("x", self.N, self.n, x_cones)
        if u_cones is not None:
            self.u_cones = ConeSets("u", self.N - 1, self.m, u_cones)
        xs, us = self.x_sets, self.u_sets
        new_x = StageSets("x", self.N, self.n,
                          xs.lower if x_min is None else x_min,
                          xs.upper if x_max is None else x_max,
                          (xs.G, xs.h) if x_halfspaces is None else x_halfspaces,
                          changed="upper" if x_min is None and x_max is not None else None)
        new_u = StageSets("u", self.N - 1, self.m,
                          us.lower if u_min is None else u_min,
                          us.upper if u_max is None else u_max,
                          (us.G, us.h) if u_halfspaces is None else u_halfspaces,
                          changed="upper" if u_min is None and u_max is not None else None)
        self.x_sets, self.u_sets = new_x, new_u

    def linear_terms(self):
        """Linear cost of the stated problem: ``(q_eff (N, n), r_eff (N-1, m), constant)``.

        ``q_eff_k = q_k - Q x_ref_k`` (``Qf`` at the last stage), ``r_eff_k = r_k - R u_ref_k``;
        ``constant`` collects 1/2 x_ref' Q x_ref and 1/2 u_ref' R u_ref.
        """
        q_eff = self.q - self.x_ref @ self.Q
        q_eff[-1] = self.q[-1] - self.Qf @ self.x_ref[-1]
        r_eff = self.r - self.u_ref @ self.R
        xr, ur = self.x_ref, self.u_ref
        const = 0.5 * (np.einsum("ki,ij,kj->", xr[:-1], self.Q, xr[:-1])
                       + xr[-1] @ self.Qf @ xr[-1]
                       + np.einsum("ki,ij,kj->", ur, self.R, ur))
        return q_eff, r_eff, float(const)

    def objective(self, x, u):
        """Value of the stated cost at a trajectory ``x`` (N, n), ``u`` (N-1, m)."""
        return self.objective_function()(x, u)

    def objective_function(self):
        """The stated cost as a function of ``(x, u)``, bound to the current data.

        References and linear terms are replaced (never mutated) by
        :meth:`set_references`, so the function keeps evaluating the cost of the
        problem as it was when it was made.
        """
        Q, R, Qf, xr, ur, q, r = self.Q, self.R, self.Qf, self.x_ref, self.u_ref, self.q, self.r

        def cost(x, u):
            dx = x - xr
            du = u - ur
            val = 0.5 * (np.einsum("ki,ij,kj->", dx[:-1], Q, dx[:-1]) + dx[-1] @ Qf @ dx[-1]
                         + np.einsum("ki,ij,kj->", du, R, du))
            return float(val + np.sum(q * x) + np.sum(r * u))

        return cost

    def copy(self, frozen=False):
        """An independent copy; ``frozen``: its arrays read-only (a solver's own copy, changed
        only through ``TinyMPC.update``, which replaces arrays rather than writing into them)."""
        import copy

        new = copy.deepcopy(self)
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
        At, Bt, f = self.A.T, self.B.T, self.f
        for k in range(self.N - 1):
            x[k + 1] = x[k] @ At + u[k] @ Bt + f
        return x

    def check_x0(self, x0):
        """Validate an initial state and return it as a float array of shape (n,)."""
        if (type(x0) is np.ndarray and x0.dtype == np.float64 and x0.shape == (self.n,)
                and np.isfinite(x0).all()):
            return x0   # the common case in an MPC loop, without a copy
        return as_matrix("x0", np.ravel(x0) if np.ndim(x0) == 2 and 1 in np.shape(x0) else x0,
                         (self.n,))

    def __repr__(self):
        return (f"MPCProblem(n={self.n}, m={self.m}, N={self.N}, "
                f"x halfspaces={self.x_sets.num_halfspaces}, "
                f"u halfspaces={self.u_sets.num_halfspaces}, x cones={self.x_cones.num_cones}, "
                f"u cones={self.u_cones.num_cones})")
