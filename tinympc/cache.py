"""Caches: the Riccati matrices of the ADMM primal step, precomputed for each cached rho.

The primal step of ADMM is the equality-constrained LQR problem with weights
``Q + rho I`` (stages 2..N-1), ``Qf + rho I`` (stage N) and ``R + rho I``. Its
backward Riccati recursion, started from ``P_N = Qf + rho I``,

    C1_k = (R + rho I + B' P_{k+1} B)^-1
    K_k  = C1_k B' P_{k+1} A
    P_k  = Q + rho I + K_k' (R + rho I) K_k + (A - B K_k)' P_{k+1} (A - B K_k)

is not stationary unless ``Qf + rho I`` happens to be its fixed point, so a cache
of ``K_inf`` alone would solve a different problem (the official TinyMPC's
behaviour). We cache the exact finite-horizon *tail*: the per-stage matrices
from stage N-1 back to the stage ``k_conv`` where ``P`` has converged (relative
change below ``RICCATI_TOL``); every stage before ``k_conv`` reuses the matrices
of stage ``k_conv``, which are K_inf, C1_inf to that tolerance. When the
recursion does not converge within the horizon, every stage is cached.

Per stage we store ``K_k`` (m x n), ``C1_k`` (m x m) and ``Pf_k = P_{k+1} f``
(n): the linear-cost recursion is written as ``p_k = q_k + A' p^_{k+1} - K_k' t_k``
with ``t_k = B' p^_{k+1} + r_k``, which equals the paper's
``C2_k p^_{k+1} - K_k' r_k`` with ``C2 = (A - B K)'`` without storing C2.
Memory per cached rho: ``L * (m n + m^2 + n)`` numbers, ``L = N - 1 - k_conv``.

Time-varying data (A_k, B_k, f_k, Q_k, R_k per stage): there is no stationary tail,
so every stage is cached (``k_conv = 0``, ``L = N - 1``), with the recursion above
written with stage k's matrices.
"""

from dataclasses import dataclass

import numpy as np

from .problem import stage_matrix, stage_vector

RICCATI_TOL = 1e-12


@dataclass
class RhoCache:
    """Riccati cache of one rho value.

    ``K[j], C1[j], Pf[j]`` belong to stage ``k = k_conv + j`` (0-based, ``k = 0..N-2``);
    stages ``k < k_conv`` use entry 0.
    """

    rho: float
    k_conv: int
    K: np.ndarray    # (L, m, n)
    C1: np.ndarray   # (L, m, m)
    Pf: np.ndarray   # (L, n)   P_{k+1} f
    P_inf: np.ndarray  # (n, n) the cost-to-go at k_conv (converged value if k_conv > 0);
    rho_u: float = None   # the inputs' penalty (rho * input_rho_ratio; None: rho)

    def __post_init__(self):
        if self.rho_u is None:
            self.rho_u = self.rho

    @property
    def length(self):
        return self.K.shape[0]

    def index(self, k):
        """Cache entry used at stage ``k`` (0-based)."""
        return max(0, k - self.k_conv)

    @property
    def nbytes(self):
        return self.K.nbytes + self.C1.nbytes + self.Pf.nbytes


def riccati_recursion(A, B, f, N, P_N, Q_of, R_of, rho, converge_tol=RICCATI_TOL,
                      snap_tol=None):
    """Backward Riccati recursion from ``P_N`` with stage weights ``Q_of(k)``, ``R_of(k)``.

    ``A``, ``B``, ``f`` are one matrix (vector) or one per transition (leading axis N-1).

    Returns a :class:`RhoCache` labelled ``rho``. With ``converge_tol`` the recursion
    stops at the stage where ``P`` has converged (for constant weights: the stages
    before it reuse that stage's matrices); with ``None`` every stage is cached
    (stage-varying weights, as in the polish of :mod:`tinympc.polish`). With ``snap_tol``
    a ``P`` within it (the same relative test) of the one before is replaced by that one
    (the polish's, ``polish_factor`` in C: a converged tail then repeats itself exactly).
    """
    import scipy.linalg     # on use: at the top it adds about 30 ms to `import tinympc`
    P = P_N
    Ks, C1s, Pfs = [], [], []
    k_conv = 0
    for k in range(N - 2, -1, -1):
        Ak, Bk = stage_matrix(A, k), stage_matrix(B, k)
        Rk = R_of(k)
        H = Rk + Bk.T @ P @ Bk
        chol = scipy.linalg.cho_factor(0.5 * (H + H.T))
        C1 = scipy.linalg.cho_solve(chol, np.eye(Bk.shape[1]))
        C1 = 0.5 * (C1 + C1.T)
        K = C1 @ (Bk.T @ P @ Ak)
        Ks.append(K)
        C1s.append(C1)
        Pfs.append(P @ stage_vector(f, k))
        if k == 0 and converge_tol is None:
            break   # P_0 is not needed: x_1 = x0 is fixed
        Acl = Ak - Bk @ K
        P_new = Q_of(k) + K.T @ Rk @ K + Acl.T @ P @ Acl
        P_new = 0.5 * (P_new + P_new.T)
        converged = (converge_tol is not None and
                     np.max(np.abs(P_new - P)) <= converge_tol * max(1.0, np.max(np.abs(P_new))))
        if snap_tol is not None and (np.max(np.abs(P_new - P))
                                     <= snap_tol * max(1.0, np.max(np.abs(P_new)))):
            P_new = P
        P = P_new
        if converged and k > 0:
            # K_{k-1}, C1_{k-1} would be computed from P_k == P_{k+1}: identical to stage k's.
            k_conv = k
            break
    # Entries were appended from stage N-2 downwards; store them by increasing stage.
    return RhoCache(rho=float(rho), k_conv=k_conv,
                    K=np.ascontiguousarray(Ks[::-1]), C1=np.ascontiguousarray(C1s[::-1]),
                    Pf=np.ascontiguousarray(Pfs[::-1]), P_inf=P)


def riccati_cache(problem, rho, tol=RICCATI_TOL, input_rho_ratio=1.0):
    """Build the exact Riccati cache of ``problem`` for penalty ``rho`` on the states and
    ``rho * input_rho_ratio`` on the inputs (every stage when the problem is time-varying)."""
    n, m = problem.n, problem.m
    cx, cu = problem.penalty_copies   # one rho per consensus copy (cones add one)
    rho_u = rho * input_rho_ratio
    Qr = problem.Q + cx * rho * np.eye(n)
    Rr = problem.R + cu * rho_u * np.eye(m)
    if problem.time_varying:
        tol = None
    cache = riccati_recursion(problem.A, problem.B, problem.f, problem.N,
                              problem.Qf + cx * rho * np.eye(n), lambda k: stage_matrix(Qr, k),
                              lambda k: stage_matrix(Rr, k), rho, tol)
    cache.rho_u = float(rho_u)
    return cache


def build_caches(problem, rho_values, compiled=True, input_rho_ratio=1.0):
    """One :class:`RhoCache` per rho value (the adaptive-rho ladder), ``rho *
    input_rho_ratio`` on the inputs.

    Built by the compiled core when it is available and ``compiled``
    (``tiny_riccati_cache``: the recursion of :func:`riccati_cache`, convergence test
    included, one C sweep per rho, tested equal to it; 7 rho values of the quadrotor take
    0.3 ms there against 5 ms here); otherwise by :func:`riccati_cache`.
    """
    if compiled:
        built = _compiled_caches(problem, rho_values, input_rho_ratio)
        if built is not None:
            return built
    return [riccati_cache(problem, rho, input_rho_ratio=input_rho_ratio) for rho in rho_values]


def penalty_scales(problem, scaling="auto"):
    """``(s_x, s_u)``: the scales of the states' and the inputs' penalties.

    ``scaling``: ``"none"`` gives (1, 1); a pair is returned as given; ``"auto"``
    equilibrates the rows of the constraints ``x = z``, ``u = w`` of the condensed QP (the
    states as functions of the inputs, ``x = Gamma u`` + const, Hessian ``H = R_blk +
    Gamma' Q_blk Gamma``): in the variables scaled by ``D = diag(H)^-1/2`` a state row is
    ``Gamma_i D`` and an input row ``D_jj``, and a row's penalty should go as one over its
    squared norm, so ``s_x = 1 / mean_i ||Gamma_i D||^2``, ``s_u = 1 / mean_j D_jj^2``
    (OSQP reaches a similar balance by Ruiz equilibration). Cost: one dense condensing at
    setup, O(N^2 n^2 m).
    """
    if scaling == "none":
        return 1.0, 1.0
    if not isinstance(scaling, str):
        return float(scaling[0]), float(scaling[1])
    N, n, m = problem.N, problem.n, problem.m
    A = [stage_matrix(problem.A, k) for k in range(N - 1)]
    B = [stage_matrix(problem.B, k) for k in range(N - 1)]
    gamma = np.zeros(((N - 1) * n, (N - 1) * m))
    for j in range(N - 1):        # the response of x_{k+2} (row block k) to u_{j+1}
        block = B[j]
        for k in range(j, N - 1):
            if k > j:
                block = A[k] @ block
            gamma[k * n:(k + 1) * n, j * m:(j + 1) * m] = block
    h = np.concatenate([np.diag(stage_matrix(problem.R, j)) for j in range(N - 1)])
    for k in range(N - 1):
        W = problem.Qf if k == N - 2 else stage_matrix(problem.Q, k + 1)
        rows = gamma[k * n:(k + 1) * n]
        h = h + np.einsum("ij,ik,kj->j", rows, W, rows)
    big = max(1.0, float(np.max(h)))
    h = np.where(h > 1e-12 * big, h, big)
    scaled = gamma / np.sqrt(h)
    s_x = 1.0 / max(float(np.mean(np.sum(scaled ** 2, axis=1))), 1e-300)
    s_u = 1.0 / float(np.mean(1.0 / h))
    return s_x, s_u


def _compiled_caches(problem, rho_values, input_rho_ratio=1.0):
    try:
        from . import _core
        from .engine.c_engine import _model_arrays
    except ImportError:
        return None
    n, m, N = problem.n, problem.m, problem.N
    L, c = N - 1, len(rho_values)
    cx, cu = problem.penalty_copies   # one rho per consensus copy (cones add one)
    rhos = tuple(map(float, rho_values))
    tol = 0.0 if problem.time_varying else RICCATI_TOL
    K, C1, Pf = np.empty((c, L, m, n)), np.empty((c, L, m, m)), np.empty((c, L, n))
    P = np.empty((c, n, n))
    try:
        k_conv = _core.riccati_caches((n, m, N), _model_arrays(problem),
                                      tuple(cx * r for r in rhos),
                                      tuple(cu * r * input_rho_ratio for r in rhos), tol,
                                      K, C1, Pf, P)
    except ValueError:
        return None   # not positive definite: the NumPy recursion raises its own error
    caches = []
    for i, (rho, kc) in enumerate(zip(rhos, k_conv)):
        cache = RhoCache(rho=rho, k_conv=kc, K=np.ascontiguousarray(K[i, kc:]),
                         C1=np.ascontiguousarray(C1[i, kc:]), Pf=np.ascontiguousarray(Pf[i, kc:]),
                         P_inf=P[i])
        cache.rho_u = rho * input_rho_ratio
        caches.append(cache)
    return caches