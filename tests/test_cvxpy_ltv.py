"""Time-varying (LTV) MPC problems written in CVXPY (per-stage A_k in a Python loop, stacked
variables, the QP in matrix form, every x0 form, scaled rows, auxiliary variables) solve
with TINYMPC in agreement with Clarabel: variables, objective and duals."""

import numpy as np
import pytest

cp = pytest.importorskip("cvxpy")

import tinympc  # noqa: E402

N, n, m = 8, 3, 2
TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=30000)
CLARABEL = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-10,
                max_iter=400)


def ltv_system(seed=0):
    """tests/cvxpy_mpc_styles.py's system with A_k, B_k, f_k, Q_k, R_k drifting along the
    horizon (a linearization along a trajectory)."""
    rng = np.random.default_rng(seed)
    A0 = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 1.02]])
    B0 = np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.1]])
    M = rng.standard_normal((n, n))
    L = rng.standard_normal((n, n))
    Q0 = np.eye(n) + 0.2 * (L @ L.T)
    R0 = np.array([[0.2, 0.05], [0.05, 0.1]])
    K = N - 1
    d = dict(A=np.array([A0 + 0.05 * np.sin(k) * M for k in range(K)]),
             B=np.array([B0 * (1.0 + 0.3 * np.cos(k)) for k in range(K)]),
             f=np.array([[0.01 * np.sin(k), -0.02, 0.01 * np.cos(k)] for k in range(K)]),
             Q=np.array([Q0 * (1.0 + 0.2 * k) for k in range(K)]),
             R=np.array([R0 * (1.0 + 0.1 * k) for k in range(K)]),
             Qf=4.0 * Q0, u_max=np.array([1.0, 0.8]), x_max=np.array([1.76, 1.5, 0.97]),
             x0=np.array([1.5, 1.0, -1.0]))
    d["Q_half"] = np.array([np.linalg.cholesky(W).T for W in d["Q"]])
    d["R_half"] = np.array([np.linalg.cholesky(W).T for W in d["R"]])
    d["Qf_half"] = np.linalg.cholesky(d["Qf"]).T
    return d


def _x0(d):
    return cp.Parameter(n, value=d["x0"], name="x0")


def _cost(d, X, U):
    return (sum(cp.quad_form(X[k], d["Q"][k]) + cp.quad_form(U[k], d["R"][k])
                for k in range(N - 1)) + cp.quad_form(X[N - 1], d["Qf"]))


def _boxes(d, X, U):
    return ([cp.abs(U[k]) <= d["u_max"] for k in range(N - 1)]
            + [cp.abs(X[k]) <= d["x_max"] for k in range(1, N)])


def loop_columns(d):
    """x (n, N), u (m, N-1); x[:, k+1] == A[k] @ x[:, k] + B[k] @ u[:, k] + f[k] in a loop."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    X, U = [x[:, k] for k in range(N)], [u[:, k] for k in range(N - 1)]
    cons = [x[:, 0] == x0]
    cons += [x[:, k + 1] == d["A"][k] @ x[:, k] + d["B"][k] @ u[:, k] + d["f"][k]
             for k in range(N - 1)]
    cons += [-d["u_max"][:, None] <= u, u <= d["u_max"][:, None],
             cp.abs(x[:, 1:]) <= d["x_max"][:, None]]
    return cp.Problem(cp.Minimize(0.5 * _cost(d, X, U)), cons), {"x0": x0}


def shuffled_stage_variables(d):
    """Per-stage Variables declared in a shuffled order, dynamics rows scaled by 3 and
    written the other way round (-3 x_{k+1} + 3 A x + 3 B u == -3 f)."""
    x0 = _x0(d)
    rng = np.random.default_rng(1)
    names = [("x", k) for k in range(N)] + [("u", k) for k in range(N - 1)]
    made = {}
    for i in rng.permutation(len(names)):
        kind, k = names[i]
        made[names[i]] = cp.Variable(n if kind == "x" else m, name=f"{kind}{k}")
    X, U = [made["x", k] for k in range(N)], [made["u", k] for k in range(N - 1)]
    cons = [X[0] == x0]
    cons += [-3.0 * X[k + 1] + 3.0 * (d["A"][k] @ X[k]) + 3.0 * (d["B"][k] @ U[k])
             == -3.0 * d["f"][k] for k in range(N - 1)]
    cons += _boxes(d, X, U)
    order = rng.permutation(len(cons))
    return cp.Problem(cp.Minimize(_cost(d, X, U)), [cons[i] for i in order]), {"x0": x0}


def stacked_interleaved(d):
    """One Variable v = [x_1, u_1, x_2, ...] indexed by slices; A x - x+ == -B u - f."""
    x0 = _x0(d)
    v = cp.Variable(N * n + (N - 1) * m, name="v")
    X = [v[k * (n + m):k * (n + m) + n] for k in range(N)]
    U = [v[k * (n + m) + n:(k + 1) * (n + m)] for k in range(N - 1)]
    cons = [X[0] == x0]
    cons += [d["A"][k] @ X[k] - X[k + 1] == -d["B"][k] @ U[k] - d["f"][k] for k in range(N - 1)]
    cons += _boxes(d, X, U)
    return cp.Problem(cp.Minimize(_cost(d, X, U)), cons), {"x0": x0}


def matrix_form(d):
    """The QP of the LTV MPCProblem (tinympc.to_qp) in matrix form, bounds= attribute."""
    import scipy.sparse as sp

    problem = tinympc.MPCProblem(d["A"], d["B"], d["Q"], d["R"], N, Qf=d["Qf"], f=d["f"],
                                 u_min=-d["u_max"], u_max=d["u_max"], x_min=-d["x_max"],
                                 x_max=d["x_max"])
    qp = tinympc.to_qp(problem, d["x0"], order="states_first")
    x0 = _x0(d)
    lb, ub = qp.lb.copy(), qp.ub.copy()
    lb[qp.x_index[0]], ub[qp.x_index[0]] = -np.inf, np.inf     # x_1 by its rows alone
    v = cp.Variable(qp.P.shape[0], name="v", bounds=[lb, ub])
    cons = [qp.A @ v == cp.hstack([x0, qp.b[n:]])]
    cost = 0.5 * cp.quad_form(v, cp.psd_wrap(sp.csc_matrix(qp.P))) + qp.q @ v
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def x0_as_inequalities(d):
    """x_1 fixed by two inequalities x0 <= x_1 <= x0 (rows of G, not equalities)."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    X, U = [x[:, k] for k in range(N)], [u[:, k] for k in range(N - 1)]
    cons = [x[:, 0] <= x0, x[:, 0] >= x0]
    cons += [x[:, k + 1] == d["A"][k] @ x[:, k] + d["B"][k] @ u[:, k] + d["f"][k]
             for k in range(N - 1)]
    cons += _boxes(d, X, U)
    return cp.Problem(cp.Minimize(_cost(d, X, U)), cons), {"x0": x0}


def eliminated_x1(d):
    """No variable for x_1: x holds x_2..x_N, the first transition reads
    x_2 == A_1 x0 + B_1 u_1 + f_1 with x0 a Parameter. (B_k dense here: with time-varying
    dynamics, inputs in a single dynamics row and an eliminated x_1 are a documented limit,
    see test_eliminated_x1_with_single_row_inputs_is_a_clear_error.)"""
    d = dict(d, B=d["B"] + 0.03)
    x0 = _x0(d)
    x, u = cp.Variable((n, N - 1), name="x"), cp.Variable((m, N - 1), name="u")
    X = [None] + [x[:, k] for k in range(N - 1)]
    U = [u[:, k] for k in range(N - 1)]
    cons = [x[:, 0] == d["A"][0] @ x0 + d["B"][0] @ u[:, 0] + d["f"][0]]
    cons += [x[:, k] == d["A"][k] @ x[:, k - 1] + d["B"][k] @ u[:, k] + d["f"][k]
             for k in range(1, N - 1)]
    cons += _boxes(d, X, U)
    cost = (sum(cp.quad_form(X[k], d["Q"][k]) for k in range(1, N - 1))
            + sum(cp.quad_form(U[k], d["R"][k]) for k in range(N - 1))
            + cp.quad_form(X[N - 1], d["Qf"]))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def tracking_auxiliaries(d):
    """sum_squares(Q_half_k @ (x_k - r_k)) (CVXPY's copies t == x - r), input box as
    cp.max(cp.abs(u_k)) <= c (epigraph variables), state box by cp.norm(x_k, "inf")."""
    x0 = _x0(d)
    r = cp.Parameter((n, N), value=np.tile([[0.5], [0.0], [0.2]], (1, N)), name="x_ref")
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0]
    cons += [x[:, k + 1] == d["A"][k] @ x[:, k] + d["B"][k] @ u[:, k] + d["f"][k]
             for k in range(N - 1)]
    cons += [cp.max(cp.abs(u[:, k])) <= 1.0 for k in range(N - 1)]
    cons += [cp.norm(x[:, k], "inf") <= 1.75 for k in range(1, N)]
    cost = sum(cp.sum_squares(d["Q_half"][k] @ (x[:, k] - r[:, k])) for k in range(N - 1))
    cost += cp.sum_squares(d["Qf_half"] @ (x[:, -1] - r[:, -1]))
    cost += sum(cp.sum_squares(d["R_half"][k] @ u[:, k]) for k in range(N - 1))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0, "x_ref": r}


def halfspaces_per_stage(d):
    """State halfspaces a_k @ x_k <= b_k that change along the horizon."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    X, U = [x[:, k] for k in range(N)], [u[:, k] for k in range(N - 1)]
    cons = [x[:, 0] == x0]
    cons += [x[:, k + 1] == d["A"][k] @ x[:, k] + d["B"][k] @ u[:, k] + d["f"][k]
             for k in range(N - 1)]
    cons += [np.array([0.0, 0.05 * k, -1.0]) @ x[:, k] <= 0.96 for k in range(1, N)]
    cons += [cp.abs(u) <= d["u_max"][:, None]]
    return cp.Problem(cp.Minimize(_cost(d, X, U)), cons), {"x0": x0}


def outputs_bounded(d):
    """Zero-cost outputs y_k == C_k x_k (C_k changing along the horizon) with bounds:
    equality-defined auxiliaries that become state halfspaces."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    y = cp.Variable((2, N - 1), name="y")
    X, U = [x[:, k] for k in range(N)], [u[:, k] for k in range(N - 1)]
    cons = [x[:, 0] == x0]
    cons += [x[:, k + 1] == d["A"][k] @ x[:, k] + d["B"][k] @ u[:, k] + d["f"][k]
             for k in range(N - 1)]
    for k in range(1, N):
        C = np.array([[1.0, 0.1 * k, 0.0], [0.0, 0.5, -1.0 - 0.05 * k]])
        cons += [y[:, k - 1] == C @ x[:, k], cp.abs(y[:, k - 1]) <= np.array([1.78, 1.5])]
    cons += [cp.abs(u) <= d["u_max"][:, None]]
    return cp.Problem(cp.Minimize(_cost(d, X, U)), cons), {"x0": x0}


STYLES = {f.__name__: f for f in (
    loop_columns, shuffled_stage_variables, stacked_interleaved, matrix_form,
    x0_as_inequalities, eliminated_x1, tracking_auxiliaries, halfspaces_per_stage,
    outputs_bounded)}


def _snapshot(prob):
    return (prob.value, [np.array(v.value, dtype=float) for v in prob.variables()],
            [np.array(c.dual_value, dtype=float) for c in prob.constraints])


def _assert_agree(prob, ref, tol=1e-6, fixed_by_pairs=False):
    """Objective and variables to ``tol``, duals to 1e-5. ``fixed_by_pairs``: the first two
    constraints fix x_1 from both sides, whose duals are unique only in their difference."""
    val, values, duals = ref
    assert abs(prob.value - val) <= tol * max(1.0, abs(val))
    for v, ref_v in zip(prob.variables(), values):
        assert np.max(np.abs(v.value - ref_v)) <= tol * max(1.0, np.max(np.abs(ref_v))), v.name()
    cons = prob.constraints
    if fixed_by_pairs:
        net = cons[0].dual_value - cons[1].dual_value
        ref_net = duals[0] - duals[1]
        assert np.max(np.abs(net - ref_net)) <= 1e-5 * max(1.0, np.max(np.abs(ref_net)))
        assert np.min(cons[0].dual_value) >= 0 and np.min(cons[1].dual_value) >= 0
        cons, duals = cons[2:], duals[2:]
    for c, ref_d in zip(cons, duals):
        scale = max(1.0, float(np.max(np.abs(ref_d), initial=0.0)))
        assert np.max(np.abs(c.dual_value - ref_d), initial=0.0) <= 1e-5 * scale, str(c)


def _assert_active(sol):
    """Input and state constraints (after x_1) are active at the solution (TinyMPC's duals,
    which agree with Clarabel's)."""
    assert np.max(np.abs(sol.u_box_dual)) > 1e-6
    x_side = [np.abs(a[1:]) for a in (sol.x_box_dual, sol.x_halfspace_dual) if a is not None]
    assert max(float(np.max(a, initial=0.0)) for a in x_side) > 1e-6


@pytest.mark.parametrize("style", sorted(STYLES))
def test_ltv_style_agrees_with_clarabel(style):
    prob, params = STYLES[style](ltv_system())
    prob.solve(solver="CLARABEL", **CLARABEL)
    assert prob.status == "optimal"
    ref = _snapshot(prob)
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "optimal"
    stats = prob.solver_stats.extra_stats
    assert stats["status"] == "solved"
    assert stats["problem"].time_varying
    # every style but the matrix form has auxiliary variables (cp.abs's epigraphs, the
    # copies of sum_squares, the outputs), eliminated by detection
    assert (stats["eliminated_auxiliary"] > 0) == (style != "matrix_form")
    _assert_active(stats["solution"])
    _assert_agree(prob, ref, fixed_by_pairs=style == "x0_as_inequalities")
    # the next MPC step: a new x0 through the Parameter (DPP), the same structure
    solver = stats["structure"].solver(**TIGHT)
    params["x0"].value = np.array([1.2, -0.5, 0.8])
    prob.solve(solver="TINYMPC", **TIGHT)
    stats = prob.solver_stats.extra_stats
    assert stats["setup_reused"] and stats["setups"] == 1
    assert stats["structure"].solver(**TIGHT) is solver          # warm-started, not rebuilt
    again = _snapshot(prob)
    prob.solve(solver="CLARABEL", **CLARABEL)
    ref2 = _snapshot(prob)
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "optimal"
    _assert_agree(prob, ref2, fixed_by_pairs=style == "x0_as_inequalities")
    assert again[0] == pytest.approx(prob.value, rel=1e-9, abs=1e-9)


def test_ltv_inputs_and_states_are_active_in_the_loop_style():
    prob, _ = loop_columns(ltv_system())
    prob.solve(solver="CLARABEL", **CLARABEL)
    x, u = (v.value for v in sorted(prob.variables(), key=lambda v: v.name(), reverse=True))
    d = ltv_system()
    assert np.any(np.isclose(np.abs(u), d["u_max"][:, None], atol=1e-7))
    assert np.any(np.isclose(np.abs(x[:, 1:]), d["x_max"][:, None], atol=1e-7))


def test_ltv_time_invariant_data_stay_time_invariant():
    """The same styles with every stage's data equal give a time-invariant MPCProblem."""
    d = ltv_system()
    for key in ("A", "B", "f", "Q", "R", "Q_half", "R_half"):
        d[key] = np.broadcast_to(d[key][0], d[key].shape).copy()
    prob, _ = loop_columns(d)
    prob.solve(solver="TINYMPC", **TIGHT)
    p = prob.solver_stats.extra_stats["problem"]
    assert not p.time_varying
    assert (p.A.shape, p.B.shape, p.f.shape) == ((n, n), (n, m), (n,))


def test_eliminated_x1_with_single_row_inputs_is_a_clear_error():
    """Documented limit (docs/detection.md): time-varying dynamics, an eliminated x_1 and an
    input that appears in a single dynamics row (a column of B_k with one nonzero): the seeds
    that tell such inputs from terminal states compare the rows' coefficients, which differ
    per stage. The QP is refused with the rule, never misread."""
    d = ltv_system()
    assert np.count_nonzero(d["B"][0][:, 1]) == 1
    prob, _ = STYLES["eliminated_x1"](dict(d, B=d["B"] - 0.03))      # undo the dense shift
    with pytest.raises(cp.error.SolverError, match=r"not MPC-structured \(irregular-stages\)"):
        prob.solve(solver="TINYMPC")


@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_polish_verifies_complementarity_on_the_native_ltv_problem(engine):
    """A polished point 9e-7 inside a bound whose multiplier is 190 used to verify (2.8e-4
    above the optimum): the verification now also bounds the active constraints' distance
    from equality."""
    from problems import clarabel_reference

    d = ltv_system()
    x_max = np.array([1.76, 1.5, 0.95])          # a state bound with a large multiplier
    lo = np.vstack([np.full(n, -np.inf), np.tile(-x_max, (N - 1, 1))])
    p = tinympc.MPCProblem(d["A"], d["B"], d["Q"], d["R"], N, Qf=d["Qf"], f=d["f"],
                           u_min=-d["u_max"], u_max=d["u_max"], x_min=lo, x_max=-lo)
    status, x, _, obj, _ = clarabel_reference(p, d["x0"], tol=1e-12)
    sol = tinympc.TinyMPC(p, engine=engine, **TIGHT).solve(d["x0"])
    assert status == "solved" and sol.status == "solved"
    assert abs(sol.objective - obj) <= 1e-6 * max(1.0, abs(obj))


def test_time_varying_dynamics_with_per_stage_cones_through_cvxpy():
    """A random B_k per stage and the cone ||u[:2, k]|| <= 0.5 u[2, k] at every stage: the
    time-varying reading keeps CVXPY's order of the inputs at every stage (aligned by the
    variable order where B_k differ), so each stage's cone is one cone on components
    (0, 1; axis 2) of u_k, and the answer is Clarabel's."""
    rng = np.random.default_rng(0)
    nx, nu, K = 4, 3, 8
    As = [np.eye(nx) + 0.1 * rng.standard_normal((nx, nx)) for _ in range(K - 1)]
    Bs = [0.1 * rng.standard_normal((nx, nu)) for _ in range(K - 1)]
    x, u = cp.Variable((nx, K)), cp.Variable((nu, K - 1))
    cons = [x[:, 0] == np.array([1.0, -0.5, 0.3, 0.2])]
    cons += [x[:, k + 1] == As[k] @ x[:, k] + Bs[k] @ u[:, k] for k in range(K - 1)]
    cons += [cp.norm(u[:2, k]) <= 0.5 * u[2, k] for k in range(K - 1)] + [u[2, :] <= 1.0]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + 0.1 * cp.sum_squares(u)), cons)
    prob.solve(solver="TINYMPC", eps_abs=1e-9, eps_rel=1e-9, max_iter=50000)
    got, stats = u.value.copy(), prob.solver_stats.extra_stats
    mpc = stats["problem"]
    assert prob.status == "optimal" and mpc.time_varying
    assert mpc.u_cones.num_cones == 1
    assert mpc.u_cones.indices[0].tolist() == [0, 1, 2]
    assert np.all(np.diff(stats["structure"].u_index, axis=1) > 0)   # CVXPY's order, per stage
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert np.max(np.abs(got - u.value)) < 1e-5
    assert np.max(np.linalg.norm(got[:2], axis=0) - 0.5 * got[2]) < 1e-6   # active cones
    assert np.max(np.abs(np.linalg.norm(u.value[:2], axis=0) - 0.5 * u.value[2])) < 1e-6
