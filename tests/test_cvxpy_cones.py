"""CVXPY problems with second-order cones through ``solver="TINYMPC"`` (the conic interface,
tinympc.cvxpy_plugin.TINYMPCConic, and tinympc.structure.cones): the rocket of test_cones.py
written the ways users write it, against Clarabel at tight tolerances, and every refusal rule."""

import warnings

import numpy as np
import pytest

import tinympc

cp = pytest.importorskip("cvxpy")
from cvxpy.error import SolverError  # noqa: E402

from test_cones import X0, rocket  # noqa: E402

TIGHT = dict(eps_abs=1e-9, eps_rel=0.0, max_iter=50000)
CLARABEL_TIGHT = dict(tol_gap_abs=1e-14, tol_gap_rel=1e-14, tol_feas=1e-14, tol_ktratio=1e-10,
                      static_regularization_constant=1e-12, max_iter=1000)
MODEL = rocket()
U_LO, U_HI = np.array([-10.0, -10.0, 0.0]), np.array([10.0, 10.0, 15.0])


def _half(M):
    return np.linalg.cholesky(M).T


def rows_per_stage(x0=X0, N=20):
    """x (N, n), u (N-1, m); per-stage constraints, cp.norm on slices, quad_form costs."""
    p = MODEL
    x, u = cp.Variable((N, p.n), name="x"), cp.Variable((N - 1, p.m), name="u")
    cost = 0.5 * cp.quad_form(x[N - 1], p.Qf)
    cons, cones = [x[0] == x0], []
    for k in range(N - 1):
        cost += 0.5 * cp.quad_form(x[k], p.Q) + 0.5 * cp.quad_form(u[k], p.R)
        cons += [x[k + 1] == p.A @ x[k] + p.B @ u[k] + p.f, u[k] >= U_LO, u[k] <= U_HI]
        cones.append(cp.norm(u[k, :2]) <= 0.25 * u[k, 2])
    for k in range(1, N):
        cones.append(cp.norm(x[k, :2], 2) <= 0.5 * x[k, 2])
    return cp.Problem(cp.Minimize(cost), cons + cones), x, u, cones


def columns_vectorized(x0=X0, N=20):
    """x (n, N) column per stage as in CVXPY's MPC example; vectorized dynamics and box,
    cp.SOC for the glide cone, a scaled norm for the thrust cone."""
    p = MODEL
    x, u = cp.Variable((p.n, N), name="x"), cp.Variable((p.m, N - 1), name="u")
    cost = (0.5 * cp.sum_squares(_half(p.Q) @ x[:, :-1]) + 0.5 * cp.sum_squares(_half(p.R) @ u)
            + 0.5 * cp.sum_squares(_half(p.Qf) @ x[:, -1]))
    cons = [x[:, 0] == x0, x[:, 1:] == p.A @ x[:, :-1] + p.B @ u + p.f[:, None],
            u >= U_LO[:, None], u <= U_HI[:, None]]
    cones = [4 * cp.norm(u[:2, k]) <= u[2, k] for k in range(N - 1)]
    cones += [cp.SOC(0.5 * x[2, k], x[:2, k]) for k in range(1, N)]
    return cp.Problem(cp.Minimize(cost), cons + cones), x.T, u.T, cones


def axis_vectorized(x0=X0, N=20):
    """One constraint per cone family: cp.norm(., axis=1) and cp.SOC(..., axis=1); the
    thrust cone written with an equally scaled argument (||2 u_xy|| <= 0.5 u_z)."""
    p = MODEL
    x, u = cp.Variable((N, p.n), name="x"), cp.Variable((N - 1, p.m), name="u")
    cost = 0.5 * (cp.sum([cp.quad_form(x[k], p.Q) for k in range(N - 1)])
                  + cp.quad_form(x[N - 1], p.Qf) + cp.sum_squares(u @ _half(p.R).T))
    cons = [x[0] == x0, x[1:].T == p.A @ x[:-1].T + p.B @ u.T + p.f[:, None],
            cp.abs(u[:, :2]) <= 10, u[:, 2] >= 0, u[:, 2] <= 15]
    cones = [cp.norm(2 * u[:, :2], 2, axis=1) <= 0.5 * u[:, 2],
             cp.SOC(0.5 * x[1:, 2], x[1:, :2], axis=1)]
    return cp.Problem(cp.Minimize(cost), cons + cones), x, u, cones


def stage_variables(x0=X0, N=20):
    """A Variable per stage (x_k, u_k as lists), the box partly as cp.abs, the cones on
    slices of each stage's Variable."""
    p = MODEL
    xs = [cp.Variable(p.n, name=f"x{k + 1}") for k in range(N)]
    us = [cp.Variable(p.m, name=f"u{k + 1}") for k in range(N - 1)]
    cost = 0.5 * sum(cp.quad_form(xs[k], p.Q) + cp.quad_form(us[k], p.R) for k in range(N - 1))
    cost += 0.5 * cp.quad_form(xs[-1], p.Qf)
    cons = [xs[0] == x0] + [xs[k + 1] == p.A @ xs[k] + p.B @ us[k] + p.f for k in range(N - 1)]
    cons += [cp.abs(uk[:2]) <= 10 for uk in us] + [uk[2] >= 0 for uk in us]
    cons += [uk[2] <= 15 for uk in us]
    cones = [cp.norm(uk[:2]) <= 0.25 * uk[2] for uk in us]
    cones += [cp.norm(xk[:2]) <= 0.5 * xk[2] for xk in xs[1:]]
    return cp.Problem(cp.Minimize(cost), cons + cones), cp.vstack(xs), cp.vstack(us), cones


def matrix_form(x0=X0, N=20):
    """Whole-horizon matrix expressions: x[1:] == x[:-1] A' + u B' + f, the box as Variable
    bounds=, both cone families as cp.norm(., axis=1)."""
    p = MODEL
    x = cp.Variable((N, p.n), name="x")
    u = cp.Variable((N - 1, p.m), name="u", bounds=[np.tile(U_LO, (N - 1, 1)),
                                                     np.tile(U_HI, (N - 1, 1))])
    cost = 0.5 * (cp.sum_squares(x[:-1] @ np.linalg.cholesky(p.Q))
                  + cp.quad_form(x[-1], p.Qf) + cp.sum_squares(u @ np.linalg.cholesky(p.R)))
    cons = [x[0] == x0, x[1:] == x[:-1] @ p.A.T + u @ p.B.T + p.f]
    cones = [cp.norm(u[:, :2], axis=1) <= 0.25 * u[:, 2],
             cp.norm(x[1:, :2], axis=1) <= 0.5 * x[1:, 2]]
    return cp.Problem(cp.Minimize(cost), cons + cones), x, u, cones


STYLES = [rows_per_stage, columns_vectorized, axis_vectorized, stage_variables, matrix_form]


def _dual(c):
    v = c.dual_value
    parts = v if isinstance(v, (list, tuple)) else [v]
    return np.concatenate([np.ravel(np.asarray(a, dtype=float)) for a in parts])


def _clarabel(prob, x, u, cones):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver="CLARABEL", **CLARABEL_TIGHT)
    assert prob.status in ("optimal", "optimal_inaccurate")
    return x.value.copy(), u.value.copy(), prob.value, [_dual(c) for c in cones]


@pytest.mark.parametrize("style", STYLES, ids=lambda f: f.__name__)
def test_cone_problems_agree_with_clarabel(style):
    prob, x, u, cones = style()
    xr, ur, obj, duals = _clarabel(prob, x, u, cones)
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "optimal"
    assert type(prob.solver_stats.extra_stats["structure"]).__name__ == "ConeStructure"
    problem = prob.solver_stats.extra_stats["problem"]
    assert problem.u_cones.num_cones == 1 and problem.x_cones.num_cones == 1
    assert np.allclose(problem.u_cones.coef, 0.25) and np.allclose(problem.x_cones.coef[1:], 0.5)
    assert np.abs(u.value - ur).max() <= 1e-6
    assert np.abs(x.value - xr).max() <= 1e-6
    assert abs(prob.value - obj) <= 1e-6 * max(1.0, abs(obj))
    # both cones are active somewhere (else the duals test nothing)
    scale = max(np.abs(d).max() for d in duals)
    assert np.abs(duals[0]).max() > 1e-3 * scale and np.abs(duals[-1]).max() > 1e-3 * scale
    for c, ref in zip(cones, duals):
        assert np.abs(_dual(c) - ref).max() <= 1e-6 * scale, str(c)


def test_dpp_resolves_reuse_the_setup_and_agree_with_clarabel():
    x0 = cp.Parameter(6)
    prob, x, u, cones = rows_per_stage(x0=x0)
    x0.value = X0
    prob.solve(solver="TINYMPC", **TIGHT)
    nxt = x.value[1].copy()
    x0.value = nxt
    prob.solve(solver="TINYMPC", **TIGHT)
    stats = prob.solver_stats.extra_stats
    assert stats["setup_reused"] and stats["setups"] == 1
    ut, xt, vt = u.value.copy(), x.value.copy(), prob.value
    xr, ur, obj, _ = _clarabel(prob, x, u, cones)
    assert np.abs(ut - ur).max() <= 1e-6 and np.abs(xt - xr).max() <= 1e-6
    assert abs(vt - obj) <= 1e-6 * max(1.0, abs(obj))


def test_dpp_resolve_recomputes_only_the_vectors_as_cvxpy_would():
    """A DPP re-solve of a cone problem: TINYMPC's conic ``apply`` keeps the first call's
    matrices and gives CVXPY's vectors (to rounding) at the new x0; the solves agree with
    Clarabel."""
    from cvxpy.reductions.solvers.conic_solvers.conic_solver import ConicSolver
    import cvxpy.settings as s

    x0 = cp.Parameter(6, name="x0")
    prob, x, u, cones = rows_per_stage(x0=x0)
    ref, xr_, ur_, cones_r = rows_per_stage(x0=x0)              # Clarabel's, apart
    x0.value = X0
    prob.solve(solver="TINYMPC", **TIGHT)
    first, chain, _ = prob.get_problem_data("TINYMPC")
    param_prob = prob._cache.param_prog                        # what CVXPY gives apply
    for scale in (0.97, 0.9, 1.05):
        x0.value = X0 * scale
        data, inv = chain.solver.apply(param_prob)
        cvx, cvx_inv = ConicSolver.apply(chain.solver, param_prob)     # CVXPY's own
        for key in (s.P, s.A):
            assert data[key] is first[key]
            assert abs(data[key] - cvx[key]).max() == 0.0
        for key in (s.C, s.B):
            np.testing.assert_allclose(data[key], cvx[key], rtol=1e-13, atol=1e-13)
        assert not np.array_equal(data[s.B], first[s.B])
        assert float(inv[s.OFFSET]) == pytest.approx(float(cvx_inv[s.OFFSET]), rel=1e-13)
        prob.solve(solver="TINYMPC", **TIGHT)
        assert prob.status == "optimal" and prob.solver_stats.extra_stats["setups"] == 1
        xr, ur, obj, _ = _clarabel(ref, xr_, ur_, cones_r)
        assert np.abs(u.value - ur).max() <= 1e-6 and np.abs(x.value - xr).max() <= 1e-6
        assert abs(prob.value - obj) <= 1e-6 * max(1.0, abs(obj))


def test_x0_outside_the_glide_cone_is_infeasible():
    prob, x, u, cones = rows_per_stage(x0=np.array([3.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
    prob.constraints.append(cp.norm(x[0, :2]) <= 0.5 * x[0, 2])    # a cone on x_1 itself
    prob = cp.Problem(prob.objective, prob.constraints)
    prob.solve(solver="TINYMPC")
    assert prob.status == "infeasible"


def test_problems_without_cones_keep_the_qp_interface():
    from tinympc.cvxpy_plugin import TINYMPC, TINYMPCConic
    prob, x, u, cones = rows_per_stage()
    plain = cp.Problem(prob.objective, prob.constraints[:-len(cones)])
    assert type(plain.get_problem_data(solver="TINYMPC")[1].solver) is TINYMPC
    assert type(prob.get_problem_data(solver="TINYMPC")[1].solver) is TINYMPCConic
    lp = cp.Problem(cp.Minimize(cp.sum(u[:, 2])), plain.constraints)   # no quadratic objective
    assert type(lp.get_problem_data(solver="TINYMPC")[1].solver) is TINYMPC
    plain.solve(solver="TINYMPC", **TIGHT)
    assert type(plain.solver_stats.extra_stats["structure"]).__name__ == "MPCStructure"
    prob.solve(solver=TINYMPCConic(), **TIGHT)      # an instance works too
    assert prob.status == "optimal"


def test_compare_on_a_cone_problem():
    prob, x, u, cones = rows_per_stage()
    table = tinympc.compare(prob, solvers=("TINYMPC", "CLARABEL"), verbose=False,
                            options={"TINYMPC": TIGHT, "CLARABEL": CLARABEL_TIGHT})
    tiny, clar = table.row("TINYMPC"), table.row("CLARABEL")
    assert tiny.status == "optimal" and not tiny.error
    assert clar.status in ("optimal", "optimal_inaccurate")
    assert tiny.distance <= 1e-6
    assert abs(tiny.objective - clar.objective) <= 1e-6 * abs(clar.objective)
    assert tiny.max_violation <= 1e-8


# ------------------------------------------------------------------ refusals
def _with(extra, drop_cones=True, N=6):
    prob, x, u, cones = rows_per_stage(N=N)
    base = prob.constraints[:-len(cones)] if drop_cones else prob.constraints
    return cp.Problem(prob.objective, base + extra(x, u))


REFUSALS = [
    ("cone-coupling", "couples two stages (u_2 with u_3)",
     lambda x, u: [cp.norm(u[1, :2]) <= 0.25 * u[2, 2]]),
    ("cone-coupling", "couples states with inputs",
     lambda x, u: [cp.norm(x[2, :2]) <= 0.25 * u[2, 2]]),
    ("cone-affine", "has a constant term",
     lambda x, u: [cp.norm(u[1, :2] - np.array([1.0, 0.0])) <= 0.25 * u[1, 2]]),
    ("cone-affine", "has a constant term",
     lambda x, u: [cp.norm(u[1, :2]) <= 0.25 * u[1, 2] + 1.0]),
    ("cone-affine", "combines 2 variables",
     lambda x, u: [cp.norm(np.array([[1.0, 1.0], [0.0, 1.0]]) @ u[1, :2]) <= u[1, 2]]),
    ("cone-form", "scales its components differently",
     lambda x, u: [cp.norm(cp.multiply(np.array([1.0, 2.0]), u[1, :2])) <= u[1, 2]]),
    ("cone-form", "uses a component twice",
     lambda x, u: [cp.norm(cp.hstack([u[1, 0], u[1, 0]])) <= u[1, 2]]),
    ("cone-form", "axis (first) row must be a positive multiple",
     lambda x, u: [cp.SOC(-u[1, 2], u[1, :2])]),
    ("cone-overlap", "share component",
     lambda x, u: [cp.norm(u[1, :2]) <= 0.25 * u[1, 2], cp.norm(u[1, 1:]) <= 2 * u[1, 0]]),
    ("cone-overlap", "two cones on the same components of u_2",
     lambda x, u: [cp.norm(u[1, :2]) <= 0.25 * u[1, 2], cp.norm(u[1, [1, 0]]) <= 0.5 * u[1, 2]]),
    # the same norm bounded twice: CVXPY gives it one epigraph variable in two rows
    ("cone-variable", "which is no state or input of a stage",
     lambda x, u: [cp.norm(u[1, :2]) <= 0.25 * u[1, 2], cp.norm(u[1, :2]) <= 0.5 * u[1, 2]]),
]


@pytest.mark.parametrize("rule, text, extra", REFUSALS, ids=[f"{r[0]}-{i}" for i, r in
                                                                enumerate(REFUSALS)])
def test_cones_that_do_not_fit_are_refused_with_their_rule(rule, text, extra):
    prob = _with(extra)
    with pytest.raises(SolverError) as err:
        prob.solve(solver="TINYMPC")
    cause = err.value.__cause__
    assert isinstance(cause, tinympc.NotMPCStructuredError)
    assert cause.rule == rule and text in str(cause), str(cause)
    assert rule in str(err.value)


def test_a_cone_on_a_variable_of_no_stage_is_refused():
    s = cp.Variable(2, name="s")
    prob = _with(lambda x, u: [cp.SOC(u[1, 2], s), s >= 0.1])
    with pytest.raises(SolverError) as err:
        prob.solve(solver="TINYMPC")
    cause = err.value.__cause__
    assert cause.rule == "cone-variable"
    assert "uses variable s[0], which is no state or input of a stage" in str(cause)


def test_an_offset_that_appears_in_a_later_call_is_refused():
    c = cp.Parameter(nonneg=True, value=0.0)
    prob = _with(lambda x, u: [cp.norm(u[1, :2]) <= 0.25 * u[1, 2] + c])
    prob.solve(solver="TINYMPC")
    assert prob.status == "optimal"
    c.value = 1.0
    with pytest.raises(SolverError, match="cone-affine"):
        prob.solve(solver="TINYMPC")


def test_per_stage_coefficients_and_stages_without_a_cone():
    """The thrust cone's coefficient changes along the horizon and the last input has none:
    one ConeSets cone with per-stage coefficients (inf where there is no cone)."""
    prob, x, u, cones = rows_per_stage(N=12)
    coefs = np.where(np.arange(11) < 5, 0.25, 0.3)
    thrust = [cp.norm(u[k, :2]) <= coefs[k] * u[k, 2] for k in range(10)]
    prob = cp.Problem(prob.objective, prob.constraints[:-len(cones)] + thrust)
    xr, ur, obj, duals = _clarabel(prob, x, u, thrust)
    prob.solve(solver="TINYMPC", **TIGHT)
    c = prob.solver_stats.extra_stats["problem"].u_cones.coef[:, 0]
    assert np.allclose(c[:10], coefs[:10]) and c[10] == np.inf
    assert np.abs(u.value - ur).max() <= 1e-6 and abs(prob.value - obj) <= 1e-6 * abs(obj)
    # the duals are the QP's KKT multipliers; at the apex u = 0 (u_1 here), where the box's
    # u_z >= 0 is active too, they are not unique: compared off the apex
    assert prob.solver_stats.extra_stats["qp_result"].dual_residual <= 1e-8
    scale = max(np.abs(d).max() for d in duals)
    off_apex = [k for k in range(10) if np.linalg.norm(ur[k]) > 1e-6]
    assert len(off_apex) == 9
    assert max(abs(float(thrust[k].dual_value) - float(duals[k][0])) for k in off_apex) \
        <= 1e-6 * scale


# ------------------------------------------------- the detector's cone rows
def _rocket_conic_program(x0, order="interleaved"):
    """The rocket as a conic program without CVXPY: the QP of tinympc.qp.to_qp, the thrust
    cones as CVXPY writes cp.norm (epigraph variables t_k appended: SOC(t_k, u_k[:2]),
    t_k - 0.25 u_k[2] <= 0) and the glide cones directly, SOC(0.5 x_k[2], x_k[:2])."""
    import scipy.sparse as sp
    from tinympc.qp import to_qp
    qp = to_qp(rocket(x_cones=None, u_cones=None), x0, order=order)
    nv, K = len(qp.q), MODEL.N - 1
    nt = nv + K
    t = nv + np.arange(K)
    widen = lambda M: sp.hstack([sp.csr_matrix(M), sp.csr_matrix((M.shape[0], K))]).tocsr()
    P = sp.block_diag([qp.P, sp.csr_matrix((K, K))]).tocsr()
    q = np.concatenate([qp.q, np.zeros(K)])
    G_epi = sp.csr_matrix((np.r_[np.ones(K), -0.25 * np.ones(K)],
                           (np.r_[np.arange(K), np.arange(K)], np.r_[t, qp.u_index[:, 2]])),
                          shape=(K, nt))
    G = sp.vstack([widen(qp.G), G_epi]).tocsr()
    h = np.concatenate([qp.h, np.zeros(K)])
    rows, cols, vals = [], [], []
    for k in range(K):                                   # thrust: (t_k, u_k,0, u_k,1)
        rows += [3 * k, 3 * k + 1, 3 * k + 2]
        cols += [t[k], qp.u_index[k, 0], qp.u_index[k, 1]]
        vals += [-1.0, -1.0, -1.0]
    for k in range(1, MODEL.N):                          # glide: (0.5 x_k,2, x_k,0, x_k,1)
        r = 3 * K + 3 * (k - 1)
        rows += [r, r + 1, r + 2]
        cols += list(qp.x_index[k, [2, 0, 1]])
        vals += [-0.5, -1.0, -1.0]
    C = sp.csr_matrix((vals, (rows, cols)), shape=(3 * (K + MODEL.N - 1), nt))
    lb = np.concatenate([qp.lb, np.full(K, -np.inf)])
    ub = np.concatenate([qp.ub, np.full(K, np.inf)])
    soc = (C, np.zeros(C.shape[0]), [3] * (K + MODEL.N - 1))
    return (P, q, G, h, widen(qp.A), qp.b, lb, ub), soc, qp, t


def test_detect_reads_cone_rows_and_returns_their_duals():
    """detect(..., soc=...) without CVXPY: the cones, the epigraph variables eliminated,
    the conic program's KKT conditions at the result (duals in the cones, complementary),
    the epigraph rows' duals against Clarabel's cone multipliers, and the next MPC step."""
    from test_cones import TIGHT as NATIVE_TIGHT, reference
    args, soc, qp, t = _rocket_conic_program(X0)
    st = tinympc.structure.detect(*args, soc=soc)
    assert isinstance(st, tinympc.structure.ConeStructure)
    assert np.array_equal(st.auxiliary, t)
    assert np.array_equal(st.u_index, qp.u_index) and np.array_equal(st.x_index, qp.x_index)
    assert st.problem.u_cones.indices[0].tolist() == [0, 1, 2]
    assert st.problem.x_cones.indices[0].tolist() == [0, 1, 2]
    first = _check_conic_result(st, st.solve(**NATIVE_TIGHT), X0, soc, qp, t, reference)
    x1 = first.solution.x[1]           # the next MPC step: a new x0 in b only
    b = args[5].copy()
    b[:6] = x1
    st.update(args[1], args[3], b, args[6], args[7], soc[1])
    _check_conic_result(st, st.solve(**NATIVE_TIGHT), x1, soc, qp, t, reference)


def _check_conic_result(st, res, x0, soc, qp, t, reference):
    status, xr, ur, obj = reference(st.problem, x0)
    eta = reference.cone_multipliers
    assert res.status == "solved"
    v = res.x
    assert np.abs(v[qp.u_index] - ur).max() <= 1e-6
    assert np.abs(v[qp.x_index] - xr).max() <= 1e-6
    assert res.primal_residual <= 1e-9 and res.dual_residual <= 1e-8
    s, w = soc[1] - soc[0] @ v, res.z_soc
    for a in range(0, len(w), 3):       # duals in the cones, complementary
        assert w[a] >= np.linalg.norm(w[a + 1:a + 3]) - 1e-12
        assert abs(s[a:a + 3] @ w[a:a + 3]) <= 1e-8
    scale = max(eta.values())
    z_epi = res.z[-len(t):]
    assert max(abs(z_epi[k] - eta["u", k, 0]) for k in range(len(t))) <= 1e-6 * scale
    assert np.allclose(v[t], 0.25 * v[qp.u_index[:, 2]])
    return res


def test_cone_and_box_that_do_not_meet_are_infeasible_through_cvxpy():
    """||u_xy|| <= 0.25 u_z needs u_z >= 0; the box asks u_z <= -1."""
    prob, x, u, cones = rows_per_stage(N=8)
    prob = cp.Problem(prob.objective, prob.constraints + [u[:, 2] <= -1])
    prob.solve(solver="TINYMPC", max_iter=5000)
    assert prob.status == "infeasible"


def test_a_norm_bound_that_gets_a_cost_later_is_refused():
    """The epigraph variable of cp.norm was eliminated with zero cost; a Parameter that gives
    the norm a linear cost in a later call (DPP: same matrices) is refused, not ignored."""
    w = cp.Parameter(nonneg=True, value=0.0)
    prob, x, u, cones = rows_per_stage(N=6)
    thrust = cp.norm(u[1, :2])
    prob = cp.Problem(cp.Minimize(prob.objective.expr + w * thrust),
                      prob.constraints[:-len(cones)] + [thrust <= 0.25 * u[1, 2]])
    prob.solve(solver="TINYMPC")
    assert prob.status == "optimal"
    assert prob.solver_stats.extra_stats["problem"].u_cones.num_cones == 1
    w.value = 1.0
    with pytest.raises(SolverError, match="auxiliary-variable"):
        prob.solve(solver="TINYMPC")


def test_compare_picks_conic_peers_for_a_cone_problem():
    """By default a problem with cones is compared with Clarabel and SCS (OSQP, a QP solver,
    would only add an error row)."""
    prob, x, u, cones = rows_per_stage()
    table = tinympc.compare(prob, verbose=False)
    assert [r.solver for r in table] == ["TINYMPC", "CLARABEL", "SCS"]
    assert not any(r.error for r in table)
