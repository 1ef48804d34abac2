"""Random MPC problems for the tests, and reference solutions from Clarabel."""

import numpy as np
import scipy.linalg

import tinympc


def random_system(rng, n, m, dt=0.1):
    """A marginally stable random (A, B): the discretization of a lightly damped random system."""
    M = rng.standard_normal((n, n))
    Ac = (M - M.T) / np.sqrt(n) - 0.05 * np.eye(n)
    A = scipy.linalg.expm(Ac * dt)
    B = dt * rng.standard_normal((n, m)) / np.sqrt(m)
    return A, B


def planar_double_integrator(dt=0.1):
    """Two double integrators (positions x_0, x_1, velocities x_2, x_3), the inputs their
    accelerations: ``(A, B, Q)`` with the position weights 10, the velocities' 1."""
    A = np.eye(4)
    A[0, 2] = A[1, 3] = dt
    B = np.zeros((4, 2))
    B[0, 0] = B[1, 1] = 0.5 * dt * dt
    B[2, 0] = B[3, 1] = dt
    return A, B, np.diag([10.0, 10.0, 1.0, 1.0])


def random_psd(rng, n, eps=0.1):
    M = rng.standard_normal((n, n))
    return M @ M.T / n + eps * np.eye(n)


def random_problem(rng, n, m, N, *, halfspaces=0, state_box=True, refs=True, affine=False,
                   u_bound=None):
    """A problem with dense weights, Qf != P_inf, boxes (and halfspaces) that will be active."""
    A, B = random_system(rng, n, m)
    Q = random_psd(rng, n)
    R = random_psd(rng, m)
    Qf = 5.0 * random_psd(rng, n)
    kw = {}
    if state_box:
        kw["x_min"] = np.full(n, -1.5)
        kw["x_max"] = np.full(n, 1.5)
    if halfspaces:
        G = rng.standard_normal((halfspaces, n))
        G /= np.linalg.norm(G, axis=1, keepdims=True)
        kw["x_halfspaces"] = (G, np.full(halfspaces, 0.8))
    if refs:
        kw["x_ref"] = 0.3 * rng.standard_normal((N, n))
        kw["u_ref"] = 0.1 * rng.standard_normal(m)
    if affine:
        kw["f"] = 0.01 * rng.standard_normal(n)
    ub = 0.3 if u_bound is None else u_bound
    return tinympc.MPCProblem(A, B, Q, R, N, Qf=Qf, u_min=-ub, u_max=ub, **kw)


def feasible_x0(rng, problem, scale=1.0):
    """A random x0 inside the stage-1 set (shrunk towards 0 until it is)."""
    x0 = scale * rng.standard_normal(problem.n)
    for _ in range(60):
        if problem.x_sets.violation(0, x0) <= 0.0:
            return x0
        x0 *= 0.8
    return np.zeros(problem.n)


def clarabel_reference(problem, x0, tol=1e-10):
    """Solve the stated problem with Clarabel; returns (status, x, u, objective, qpsolvers solution)."""
    import qpsolvers

    qp = tinympc.to_qp(problem, x0)
    sol = qpsolvers.solve_problem(
        qpsolvers.Problem(qp.P, qp.q, qp.G if qp.G.shape[0] else None,
                          qp.h if qp.G.shape[0] else None, qp.A, qp.b, qp.lb, qp.ub),
        solver="clarabel", tol_gap_abs=tol, tol_gap_rel=tol, tol_feas=tol,
        tol_ktratio=1e-8, max_iter=500, verbose=False)
    if not sol.found:
        return "infeasible", None, None, None, sol
    x, u = qp.split(sol.x)
    return "solved", x, u, problem.objective(x, u), sol


def rel_err(a, b):
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


def assert_caches_equal(got, ref, tol):
    """Two ladders of Riccati caches (:class:`tinympc.cache.RhoCache`) equal: the same rho,
    input rho and convergence stage, and K, C1, Pf, P_inf to ``tol`` relative to their size."""
    assert len(got) == len(ref)
    for a, b in zip(got, ref):
        assert (a.rho, a.rho_u, a.k_conv) == (b.rho, b.rho_u, b.k_conv)
        for name in ("K", "C1", "Pf", "P_inf"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.shape == y.shape, name
            assert np.max(np.abs(x - y)) <= tol * max(1.0, np.max(np.abs(y))), name


def stage2_row_problem():
    """A double integrator (N = 8, |u| <= 1, Q = diag(400, 1)) whose only halfspace row is
    x_2,2 <= 0.5 at stage 2: every other stage holds an unused zero row (G = 0, h = inf)."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    N = 8
    G, h = np.zeros((N, 1, 2)), np.full((N, 1), np.inf)
    G[1, 0] = [0.0, 1.0]
    h[1, 0] = 0.5
    return tinympc.MPCProblem(A, B, np.diag([400.0, 1.0]), np.eye(1), N, u_min=-1.0,
                              u_max=1.0, x_halfspaces=(G, h))
