"""The solver against Clarabel on problems with active constraints, and its statuses."""

import numpy as np
import pytest

import tinympc
from problems import (assert_caches_equal, clarabel_reference, feasible_x0, random_problem,
                      random_system, rel_err)

TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)

CASES = [
    # n, m, N, halfspaces per stage
    (4, 4, 10, 0),
    (12, 4, 20, 2),
    (16, 8, 30, 0),
    (32, 4, 8, 1),
    (8, 32, 6, 0),
    (10, 4, 50, 1),
    (6, 5, 4, 3),
]


@pytest.mark.parametrize("n,m,N,hs", CASES)
def test_matches_clarabel_with_active_constraints(engine, n, m, N, hs):
    rng = np.random.default_rng(1000 * n + 10 * m + N)
    prob = random_problem(rng, n, m, N, halfspaces=hs, affine=True)
    x0 = feasible_x0(rng, prob, 2.0)
    status, x_ref, u_ref, obj_ref, _ = clarabel_reference(prob, x0)
    assert status == "solved"
    sol = tinympc.TinyMPC(prob, engine=engine, **TIGHT).solve(x0)
    assert sol.status == "solved"
    # The constraints are really active at the optimum.
    assert np.sum(np.isclose(np.abs(u_ref), 0.3, atol=1e-6)) >= 1
    assert rel_err(sol.x, x_ref) < 1e-4
    assert rel_err(sol.u, u_ref) < 1e-4
    assert abs(sol.objective - obj_ref) <= 1e-4 * max(1.0, abs(obj_ref))


def test_duals_match_clarabel(engine):
    """Dynamics, box and halfspace duals agree with Clarabel's (qpsolvers sign convention)."""
    rng = np.random.default_rng(7)
    prob = random_problem(rng, 6, 3, 12, halfspaces=1)
    x0 = feasible_x0(rng, prob, 2.0)
    status, _, _, _, ref = clarabel_reference(prob, x0)
    sol = tinympc.TinyMPC(prob, engine=engine, **TIGHT).solve(x0)
    qp = tinympc.to_qp(prob, x0)
    N, n = prob.N, prob.n
    scale = max(1.0, float(np.max(np.abs(ref.y))))
    assert np.max(np.abs(sol.dynamics_dual.ravel() - ref.y)) < 1e-4 * scale
    zbox = ref.z_box
    assert np.max(np.abs(sol.u_box_dual - zbox[qp.u_index])) < 1e-4 * scale
    # Stage-1 state duals are zero on our side; Clarabel folds them into the x0 row.
    assert np.max(np.abs(sol.x_box_dual[1:] - zbox[qp.x_index][1:])) < 1e-4 * scale
    assert np.max(np.abs(sol.x_halfspace_dual[1:, 0] - ref.z[1:N])) < 1e-4 * scale
    assert np.max(np.abs(sol.u_box_dual)) > 1e-3  # some input bound is active


def _lqr_kkt(prob, x0):
    """Unconstrained finite-horizon LQR by solving the KKT system of the stated QP directly."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    qp = tinympc.to_qp(prob, x0)
    K = sp.bmat([[qp.P, qp.A.T], [qp.A, None]], format="csc")
    sol = spla.spsolve(K, np.concatenate([-qp.q, qp.b]))
    return qp.split(sol[: qp.P.shape[0]])


@pytest.mark.parametrize("Qf_kind", ["lqr", "dense"])
def test_unconstrained_matches_riccati_lqr(engine, Qf_kind):
    rng = np.random.default_rng(3)
    n, m, N = 6, 3, 25
    A, B = random_system(rng, n, m)
    M = rng.standard_normal((n, n))
    Q = M @ M.T + np.eye(n)
    R = np.eye(m) + 0.2 * np.ones((m, m))
    Qf = None if Qf_kind == "lqr" else 4.0 * Q
    prob = tinympc.MPCProblem(A, B, Q, R, N, Qf=Qf)
    x0 = rng.standard_normal(n)
    x_ref, u_ref = _lqr_kkt(prob, x0)
    sol = tinympc.TinyMPC(prob, engine=engine, eps_abs=1e-10, eps_rel=1e-10).solve(x0)
    assert sol.status == "solved"
    assert rel_err(sol.x, x_ref) < 1e-8
    assert rel_err(sol.u, u_ref) < 1e-8
    if Qf_kind == "lqr":
        # Qf=None is the infinite-horizon LQR cost-to-go, so u_k = -K_lqr x_k exactly.
        import scipy.linalg
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        assert np.max(np.abs(sol.u + sol.x[:-1] @ K.T)) < 1e-8


def test_rho_does_not_change_the_solution(engine):
    """rho is an algorithm parameter: every rho gives the stated problem's optimum."""
    rng = np.random.default_rng(11)
    prob = random_problem(rng, 5, 2, 15, halfspaces=1)
    x0 = feasible_x0(rng, prob, 2.0)
    sols = [tinympc.TinyMPC(prob, engine=engine, rho=rho, adaptive_rho=False, **TIGHT).solve(x0)
            for rho in (0.1, 1.0, 30.0)]
    for s in sols:
        assert s.status == "solved"
        assert rel_err(s.u, sols[0].u) < 1e-6


def test_tail_cache_is_exact_and_converges_on_long_horizons():
    """A long horizon's Riccati tail converges: early stages share K_inf, later ones differ."""
    rng = np.random.default_rng(5)
    A, B = random_system(rng, 4, 2, dt=0.5)
    Q, R = np.eye(4), np.eye(2)
    prob = tinympc.MPCProblem(A, B, Q, R, 200, Qf=10 * np.eye(4), u_min=-0.2, u_max=0.2)
    solver = tinympc.TinyMPC(prob, eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)
    cache = solver.caches[solver.settings.rho_ladder.index(1.0)]
    assert 0 < cache.k_conv < prob.N - 2
    assert cache.length == prob.N - 1 - cache.k_conv
    # The cached K at k_conv equals the infinite-horizon gain of (Q + rho I, R + rho I).
    import scipy.linalg
    rho = cache.rho
    P = scipy.linalg.solve_discrete_are(A, B, Q + rho * np.eye(4), R + rho * np.eye(2))
    K_inf = np.linalg.solve(R + rho * np.eye(2) + B.T @ P @ B, B.T @ P @ A)
    assert np.max(np.abs(cache.K[0] - K_inf)) < 1e-9
    assert np.max(np.abs(cache.K[-1] - K_inf)) > 1e-3  # the terminal stage is not stationary
    x0 = np.array([1.0, -1.0, 0.5, 0.0])
    sol = solver.solve(x0)
    _, x_ref, u_ref, obj, _ = clarabel_reference(prob, x0)
    assert sol.status == "solved"
    assert rel_err(sol.u, u_ref) < 1e-4


@pytest.mark.parametrize("copies, ratio", [((1, 1), 1.0), ((2, 2), 0.3)],
                         ids=["one_copy", "cone_copies_input_ratio"])
def test_compiled_caches_equal_the_numpy_recursion_convergence_stage_included(copies, ratio,
                                                                              monkeypatch):
    """The C sweep (tiny_riccati_cache) stops at the same stage as cache.riccati_recursion
    and gives its matrices to round-off, with the cones' extra copy and an input ratio."""
    pytest.importorskip("tinympc._core")
    from tinympc.cache import build_caches
    rng = np.random.default_rng(5)
    A, B = random_system(rng, 4, 2, dt=0.5)
    prob = tinympc.MPCProblem(A, B, np.eye(4), np.eye(2), 200, Qf=10 * np.eye(4),
                              f=rng.normal(size=4) * 0.1, u_min=-0.2, u_max=0.2)
    monkeypatch.setattr(type(prob), "penalty_copies", property(lambda self: copies))
    ladder = tinympc.Settings().rho_values
    fast = build_caches(prob, ladder, input_rho_ratio=ratio)
    ref = build_caches(prob, ladder, compiled=False, input_rho_ratio=ratio)
    assert all(0 < c.k_conv < prob.N - 2 for c in ref)
    assert_caches_equal(fast, ref, 1e-10)


# ----------------------------------------------------------------- statuses

def test_max_iter_status(engine):
    rng = np.random.default_rng(2)
    prob = random_problem(rng, 8, 4, 20, halfspaces=1)
    x0 = feasible_x0(rng, prob, 2.0)
    sol = tinympc.TinyMPC(prob, engine=engine, max_iter=3, eps_abs=1e-12, eps_rel=0,
                          polishing=False).solve(x0)
    assert sol.status == "max_iter_reached"
    assert sol.iterations == 3
    assert sol.primal_residual > 1e-12


def test_time_limit_status(engine):
    rng = np.random.default_rng(2)
    prob = random_problem(rng, 8, 4, 20, halfspaces=1)
    x0 = feasible_x0(rng, prob, 2.0)
    # Zero tolerances: the residuals stall at round-off, so only the clock can stop it
    # (the C core reaches 1e-14 in ~150 iterations, well within the limit).
    sol = tinympc.TinyMPC(prob, engine=engine, max_iter=10**7, eps_abs=0.0, eps_rel=0,
                          time_limit=0.05, check_infeasibility=False, polishing=False).solve(x0)
    assert sol.status == "time_limit_reached"
    assert 1 <= sol.iterations < 10**7


def test_x0_outside_state_box_is_primal_infeasible(engine):
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 10, x_min=-1.0, x_max=1.0)
    sol = tinympc.TinyMPC(prob, engine=engine).solve([1.5, 0.0])
    assert sol.status == "primal_infeasible"


def test_unreachable_box_is_primal_infeasible_with_certificate(engine):
    """x0 is feasible, but the input limits cannot stop the mass before the wall."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 20, u_min=-1.0, u_max=1.0,
                              x_min=[-np.inf, -np.inf], x_max=[1.0, np.inf])
    x0 = np.array([0.0, 3.0])
    status, *_ = clarabel_reference(prob, x0)
    assert status == "infeasible"
    sol = tinympc.TinyMPC(prob, engine=engine, max_iter=5000).solve(x0)
    assert sol.status == "primal_infeasible"
    assert sol.iterations < 5000
    # A feasible start of the same problem is solved, not flagged.
    ok = tinympc.TinyMPC(prob, engine=engine, max_iter=5000).solve([0.0, 0.5])
    assert ok.status == "solved"


def test_halfspace_infeasibility_is_certified(engine):
    """A halfspace per stage that the dynamics cannot reach in time."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    G = np.array([[1.0, 0.0]])
    h = np.full((10, 1), np.inf)
    h[2:, 0] = -1.0   # x position must be <= -1 from stage 3 on
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 10, u_min=-1, u_max=1,
                              x_halfspaces=(np.tile(G, (10, 1, 1)), h))
    x0 = np.zeros(2)
    assert clarabel_reference(prob, x0)[0] == "infeasible"
    sol = tinympc.TinyMPC(prob, engine=engine, max_iter=5000).solve(x0)
    assert sol.status == "primal_infeasible"


@pytest.mark.parametrize("rho_scaling", ["auto", (1e8, 1.0)])
def test_a_feasible_problem_gets_no_certificate(engine, rho_scaling):
    """A state row the largest input keeps 3.4% clear of (B = -1.5e-5, one state): with the
    states' penalty 5e9 against the inputs' 10, the dual step was 17116 on x_N and the
    inputs' leftover |du + B' mu| ~ 0.5 within eps |delta|, but worth the box's width
    (25) times that in the support: `primal_infeasible` after 30 iterations. The inputs'
    step is now made exactly -B' mu before the support is bounded."""
    G, h = np.array([[2.818]]), np.array([0.00928])
    prob = tinympc.MPCProblem(np.array([[1.092]]), np.array([[-1.5e-5]]), np.eye(1), np.eye(1),
                              10, Qf=np.eye(1), u_min=-8.43, u_max=16.8, x_halfspaces=(G, h))
    x0 = np.array([0.00294])
    greedy = prob.rollout(x0, np.full((9, 1), 16.8))
    assert np.max(greedy[1:] @ G.T - h) < -0.03 * h[0]          # feasible with a margin
    sol = tinympc.TinyMPC(prob, engine=engine, rho_scaling=rho_scaling).solve(x0)
    assert sol.status != "primal_infeasible"


def test_returned_inputs_meet_their_rows_when_the_duals_grow(engine):
    """Inputs of ~5e-4 with rows of h ~4e-5 and a weight of 1e4 on x_N: the input slack is
    the projection of u + g, exact to a KKT test relative to |u + g|, which grew to ~1e4,
    and the returned inputs missed their rows by up to 3e-8 (6e-5 on an infeasible problem).
    Where the slack misses its set beyond rounding it is projected again, from itself."""
    A = np.array([[1.3192137334371694, -0.3476169224286298, -0.1717896169191938],
                  [-0.783509877467605, 0.8935390523399664, 1.1169194918598087],
                  [0.6943844745721542, 0.15881521671152438, 0.8792962226396349]])
    B = np.array([[0.00731647090892387, -0.01054878483475455, -0.00510404840984213],
                  [-0.02298222400390494, -0.00067614638231264, 0.0171141804795474],
                  [0.00598894377555547, -0.01072421730779392, -0.03473474762605868]])
    G = np.array([[-0.8073050591897867, -1.6471657221342328, -0.05610911621263313],
                  [-0.6989868086004953, -0.2949943076728846, 0.8911822118401427]])
    h = np.array([2.4364371051966642e-04, 4.1494705333117731e-05])
    prob = tinympc.MPCProblem(
        A, B, np.diag([0.0, 0.05696195852407967, 0.00879328502820369]),
        np.diag([1.3429618588465342, 0.12141830259734392, 0.26819623189962594]), 20,
        Qf=1e4 * np.eye(3), u_min=[-0.00023763133608263, -0.0006568574686441, -0.00016117237815289],
        u_max=[0.00040549738844884, 0.0005101925648507, 0.00044293151791353],
        u_halfspaces=(G, h), x_ref=[-0.3241192132828926, 0.561880655953759, 3.345141227096097])
    x0 = np.array([0.16671658332216563, 0.8682673587107566, 1.174450612652572])
    for settings in (dict(max_iter=50), dict(), dict(polishing=False)):
        sol = tinympc.TinyMPC(prob, engine=engine, **settings).solve(x0)
        assert float(np.max(sol.u @ G.T - h)) <= 1e-12, settings
        assert np.all(sol.u >= prob.u_sets.lower) and np.all(sol.u <= prob.u_sets.upper)


# ------------------------------------------------------------- warm starts

def test_warm_start_shift_and_update(engine):
    rng = np.random.default_rng(4)
    prob = random_problem(rng, 6, 3, 15, halfspaces=1, refs=False)
    solver = tinympc.TinyMPC(prob, engine=engine, eps_abs=1e-6, eps_rel=1e-6, max_iter=5000)
    x = feasible_x0(rng, prob, 1.0)
    cold = tinympc.TinyMPC(prob, engine=engine, eps_abs=1e-6, eps_rel=1e-6, max_iter=5000,
                           warm_start=False)
    warm_iters, cold_iters = [], []
    for _ in range(8):
        s = solver.solve(x)
        c = cold.solve(x)
        assert s.status == c.status == "solved"
        assert rel_err(s.u, c.u) < 1e-3
        warm_iters.append(s.iterations)
        cold_iters.append(c.iterations)
        x = prob.A @ x + prob.B @ s.u[0]
    assert sum(warm_iters[1:]) < sum(cold_iters[1:])
    # update(): new input box without a new setup; the answer follows the new data.
    solver.update(u_min=-0.1, u_max=0.1)
    s = solver.solve(x)
    _, _, u_ref, _, _ = clarabel_reference(solver.problem, x, tol=1e-10)   # the solver's copy
    assert np.max(np.abs(s.u)) <= 0.1 + 1e-5
    assert rel_err(s.u, u_ref) < 1e-3
    solver.reset()
    assert not solver.workspace.has_solution


def test_warm_start_with_explicit_trajectory(engine):
    rng = np.random.default_rng(9)
    prob = random_problem(rng, 4, 2, 10)
    x0 = feasible_x0(rng, prob)
    solver = tinympc.TinyMPC(prob, engine=engine, **TIGHT)
    ref = solver.solve(x0)
    solver.reset()
    solver.warm_start(x=ref.x, u=ref.u)
    again = solver.solve(x0)
    assert again.status == "solved"
    assert rel_err(again.u, ref.u) < 1e-6
    with pytest.raises(tinympc.DataError, match="^x: "):
        solver.warm_start(x=np.zeros((3, 3)))


def test_termination_is_per_block():
    """A large terminal gradient |Qf x_N + q_N| scales only the terminal block: an input
    block that has not converged keeps the solve going (the single scale accepted it)."""
    from tinympc.engine import numpy_engine as ne
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 5, Qf=1e4 * np.eye(2),
                              u_min=-1.0, u_max=1.0)
    solver = tinympc.TinyMPC(prob, engine="numpy")
    ws, st = solver.workspace, solver.settings
    ws.x[...] = 0.0
    ws.x[-1] = [0.3, 0.0]                  # Qf x_N = 3000
    ws.z[...] = ws.x
    ws.z_prev[...] = ws.z
    ws.u[...] = 0.0
    ws.w[...] = 0.0
    ws.w_prev[...] = ws.w
    ws.w_prev[0] = 0.5                     # rho |w - w_prev| = 0.5 on the inputs
    pri, dua, pscale, dscale, (pri_b, dua_b, pscale_b, dscale_b) = ne.residuals(prob, ws, 1.0)
    dscale = max(dscale, ne.gradient_scale(prob, ws))
    assert dua == pytest.approx(0.5) and dscale == pytest.approx(3000.0)
    # the single scale: 0.5 <= 1e-3 + 1e-3 * 3000, accepted
    assert dua <= st.abs_dua_tol + st.rel_dua_tol * dscale
    # per block: the inputs' scale is |R u + r| = 0 and rho |g| = 0: refused
    dscale_b = [max(a, b) for a, b in zip(dscale_b, ne.gradient_scales(prob, ws))]
    assert dscale_b == [0.0, pytest.approx(3000.0), 0.0]
    assert not ne._blocks_pass(dua_b, dscale_b, st.abs_dua_tol, st.rel_dua_tol)
    assert ne._blocks_pass(pri_b, pscale_b, st.abs_pri_tol, st.rel_pri_tol)


def test_two_solvers_on_one_problem_are_independent(engine):
    """Issue 11: a solver owns a copy of its problem; update() on one leaves the other alone."""
    rng = np.random.default_rng(4)
    prob = random_problem(rng, 5, 2, 10)
    x0 = feasible_x0(rng, prob, 1.0)
    s1 = tinympc.TinyMPC(prob, engine=engine)
    s2 = tinympc.TinyMPC(prob, engine=engine)
    G = rng.standard_normal((3, prob.n))
    s1.update(x_halfspaces=(G, np.full(3, 0.5)), u_max=0.2)
    a, b = s1.solve(x0), s2.solve(x0)
    fresh = tinympc.TinyMPC(prob, engine=engine).solve(x0)
    assert prob.x_sets.num_halfspaces == 0 and s2.problem.x_sets.num_halfspaces == 0
    np.testing.assert_allclose(b.u, fresh.u, rtol=0, atol=1e-12)
    assert np.max(a.u) <= 0.2 + 1e-12 and not np.allclose(a.u, b.u)


def test_a_solvers_problem_changes_only_through_update(engine):
    rng = np.random.default_rng(5)
    prob = random_problem(rng, 4, 2, 8)
    x0 = feasible_x0(rng, prob, 1.0)
    solver = tinympc.TinyMPC(prob, engine=engine)
    before = solver.solve(x0).u.copy()
    prob.A[0, 0] += 1.0                  # the caller's array: the solver keeps its own copy
    prob.u_sets.upper[...] = 0.01
    solver.reset()
    np.testing.assert_allclose(solver.solve(x0).u, before, rtol=0, atol=1e-12)
    for arr in (solver.problem.A, solver.problem.Qf, solver.problem.x_sets.lower,
                solver.problem.u_sets.upper, solver.problem.x_ref):
        with pytest.raises(ValueError, match="read-only"):
            arr[...] = 0.0


def test_status_reason_names_the_violated_bound_of_x0(engine):
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 10, x_min=-1.0, x_max=[2.0, 1.0],
                              u_min=-1.0, u_max=1.0)
    solver = tinympc.TinyMPC(prob, engine=engine)
    sol = solver.solve([0.5, 1.5])
    assert sol.status == "primal_infeasible"
    assert sol.reason == "x0 is outside the stage-1 state set: x_max[1] at x_1: 1.5 > 1"
    # outside by less than the primal tolerance (x0's check): solved and polished, the
    # reason saying what the polish's KKT conditions are (x_1 = x0 is data: the other
    # stages')
    for x1 in (1.00000001, 1.0015):
        near = tinympc.TinyMPC(prob, engine=engine).solve([0.5, x1])
        assert near.status == "solved" and near.polished
        assert near.reason == ("polished: the stated problem's KKT conditions hold to "
                               "polish_tol (x_1 = x0 as given, its stage-1 set checked at the "
                               "primal tolerance)")
    ok = solver.solve([0.5, 0.5])
    assert ok.status == "solved" and ok.reason.startswith("polished")
    capped = tinympc.TinyMPC(prob, engine=engine, max_iter=1, polishing=False, eps_abs=1e-12,
                             eps_rel=0.0).solve([0.9, 0.9])
    assert capped.status == "max_iter_reached"
    assert capped.reason == "max_iter (1) reached before the tolerances were met"


def test_scipy_sparse_weights_and_dynamics_are_accepted():
    import scipy.sparse as sp
    rng = np.random.default_rng(8)
    dense = random_problem(rng, 4, 2, 8)
    sparse = tinympc.MPCProblem(sp.csr_matrix(dense.A), sp.csc_matrix(dense.B),
                                sp.coo_matrix(dense.Q), sp.csr_matrix(dense.R), dense.N,
                                Qf=sp.csr_matrix(dense.Qf),
                                x_min=dense.x_sets.lower, x_max=dense.x_sets.upper,
                                u_min=dense.u_sets.lower, u_max=dense.u_sets.upper,
                                x_ref=dense.x_ref, u_ref=dense.u_ref)
    x0 = feasible_x0(rng, dense, 1.0)
    a = tinympc.TinyMPC(dense).solve(x0)
    b = tinympc.TinyMPC(sparse).solve(x0)
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-12)
    with pytest.raises(tinympc.DataError, match="^Q: has shape"):
        tinympc.MPCProblem(dense.A, dense.B, sp.eye(3), dense.R, dense.N)


def test_missing_core_falls_back_with_a_warning(monkeypatch):
    import sys
    import tinympc.solver as solver_module
    monkeypatch.setitem(sys.modules, "tinympc._core", None)      # import raises ImportError
    monkeypatch.delattr(tinympc, "_core", raising=False)
    monkeypatch.setattr(solver_module, "_WARNED_NO_CORE", [])
    with pytest.warns(RuntimeWarning, match="compiled C core .* NumPy reference engine"):
        engine = solver_module._load_engine("auto")
    assert engine is solver_module.numpy_engine
    with pytest.raises(tinympc.SettingsError, match="^engine: the compiled C core"):
        solver_module._load_engine("c")


@pytest.mark.parametrize("row", ["bound", "halfspace", "halfspace times 1e-10"])
def test_a_stage2_row_no_input_reaches_is_primal_infeasible_with_its_reason(row):
    """x_2 = A x0 + B u_1 + f with u_1 in its box cannot meet a stage-2 state row: the
    problem is infeasible whatever the later stages do, proven per row (Clarabel agrees),
    reported at once in the status and the reason, the input still inside its box."""
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    N = 8
    x_max = np.full((N, 2), np.inf)
    G, h = np.zeros((N, 1, 2)), np.full((N, 1), np.inf)
    if row == "bound":
        x_max[1, 1] = 0.5           # x_2,2 = x0_2 + 0.1 u_1 >= 0.9 - 0.1
    else:                           # a row's miss is its distance, whatever its norm
        s = 1e-10 if row.endswith("1e-10") else 1.0
        G[1, 0] = [0.0, s]
        h[1, 0] = 0.5 * s
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), N, u_min=-1.0, u_max=1.0,
                              x_max=x_max, x_halfspaces=(G, h))
    x0 = np.array([0.0, 0.9])
    status, *_ = clarabel_reference(prob, x0)
    assert status == "infeasible"
    sol = tinympc.TinyMPC(prob).solve(x0)
    assert sol.status == "primal_infeasible" and not sol.polished
    assert sol.reason.startswith("the first transition cannot reach the stage-2 state set")
    assert ("x_max[1]" if row == "bound" else "x_halfspaces row 0") in sol.reason
    assert "0.3" in sol.reason                       # 0.9 - 0.1 - 0.5 beyond the row
    assert np.all(np.abs(sol.u) <= 1.0)
    # one row short of reachable: feasible, solved as before
    ok = x0 - np.array([0.0, 0.35])
    assert tinympc.TinyMPC(prob).solve(ok).status == "solved"


def test_a_pickled_or_copied_solver_goes_on_as_the_original(engine):
    """pickle, copy.deepcopy and copy.copy make independent solvers with the original's
    problem, caches and warm start: the next solves are the original's, bit for bit, and
    an update of one leaves the other alone. Solutions pickle with their objective and
    duals (the official dict too)."""
    import copy
    import pickle

    rng = np.random.default_rng(4)
    prob = random_problem(rng, 6, 3, 12, halfspaces=1)
    X0 = [feasible_x0(rng, prob, 2.0) for _ in range(4)]
    solver = tinympc.TinyMPC(prob, engine=engine)
    solver.solve(X0[0])
    copies = [pickle.loads(pickle.dumps(solver)), copy.deepcopy(solver), copy.copy(solver)]
    for x0 in X0[1:]:
        ref = solver.solve(x0)
        for other in copies:
            sol = other.solve(x0)
            assert sol.status == ref.status and sol.iterations == ref.iterations
            assert np.array_equal(sol.u, ref.u) and np.array_equal(sol.x, ref.x)
    copies[2].update(u_max=0.01 * np.ones(3))
    assert np.all(solver.problem.u_sets.upper > 0.01)
    assert copies[2].solve(X0[0]).u.max() <= 0.01 + 1e-12
    back = pickle.loads(pickle.dumps(ref))
    assert back.objective == ref.objective and back.status == ref.status
    for name in ("dynamics_dual", "u_box_dual", "x_halfspace_dual"):
        assert np.array_equal(getattr(back, name), getattr(ref, name))
    official = tinympc.TinyMPC()
    official.setup(prob.A, prob.B, prob.Q, prob.R, prob.N, u_min=-1.0, u_max=1.0)
    official.set_x0(X0[1])
    result = official.solve()
    again = pickle.loads(pickle.dumps(result))
    assert np.array_equal(again["controls"], result["controls"]) and again.status == result.status
