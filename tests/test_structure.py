"""Structure detection: MPC problems written as QPs in many orders are recovered exactly,
solved by TinyMPC, and their solutions and duals agree with Clarabel and OSQP."""

import zlib

import numpy as np
import pytest
import scipy.sparse as sp

import tinympc
from tinympc.structure import detect, fingerprint

from mpcqp import ORDERS, X0_MODES, active_case, build

clarabel = pytest.importorskip("clarabel")
qpsolvers = pytest.importorskip("qpsolvers")

TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=30000)


def reference(qp, solver="clarabel"):
    problem = qpsolvers.Problem(**qp)
    if solver == "clarabel":
        kw = dict(tol_gap_abs=1e-11, tol_gap_rel=1e-11, tol_feas=1e-11)
    else:
        kw = dict(eps_abs=1e-10, eps_rel=1e-10, max_iter=200000, polish=True)
    sol = qpsolvers.solve_problem(problem, solver=solver, **kw)
    assert sol.found
    return sol


def state_permutation(st, x_index, u_index):
    """Detected state i is true state px[i], detected input j is true input pu[j]."""
    N = x_index.shape[0]
    px = None
    for k in range(1, N):
        where = {int(v): j for j, v in enumerate(x_index[k])}
        perm = np.array([where[int(v)] for v in st.x_index[k]])
        if px is None:
            px = perm
        assert np.array_equal(perm, px), "state order differs between stages"
    pu = None
    for k in range(N - 1):
        where = {int(v): j for j, v in enumerate(u_index[k])}
        perm = np.array([where[int(v)] for v in st.u_index[k]])
        if pu is None:
            pu = perm
        assert np.array_equal(perm, pu), "input order differs between stages"
    return px, pu


def assert_recovered(st, prob, x0, x_index, u_index, x0_mode):
    px, pu = state_permutation(st, x_index, u_index)
    p = st.problem
    assert (p.N, p.n, p.m) == (prob.N, prob.n, prob.m)
    np.testing.assert_allclose(p.A, prob.A[np.ix_(px, px)], atol=1e-10)
    np.testing.assert_allclose(p.B, prob.B[np.ix_(px, pu)], atol=1e-10)
    np.testing.assert_allclose(p.R, prob.R[np.ix_(pu, pu)], atol=1e-10)
    np.testing.assert_allclose(p.Q, prob.Q[np.ix_(px, px)], atol=1e-10)
    np.testing.assert_allclose(p.Qf, prob.Qf[np.ix_(px, px)], atol=1e-10)
    np.testing.assert_allclose(p.f, prob.f[px], atol=1e-10)
    np.testing.assert_allclose(st.x0, x0[px], atol=1e-9)
    assert st.eliminated_x1 == (x0_mode == "eliminated")


@pytest.mark.parametrize("x0_mode", X0_MODES)
@pytest.mark.parametrize("order", ORDERS)
def test_detect_solve_and_duals_match_clarabel(order, x0_mode):
    rng = np.random.default_rng(zlib.crc32(f"{order}-{x0_mode}".encode()))
    prob, x0 = active_case(rng, n=3, m=2, N=6)
    qp, x_index, u_index = build(prob, x0, rng, order=order, x0_mode=x0_mode)
    st = detect(**qp)
    assert_recovered(st, prob, x0, x_index, u_index, x0_mode)
    res = st.solve(**TIGHT)
    assert res.status == "solved"
    ref = reference(qp)
    # the comparison is only meaningful with active constraints
    assert np.sum(np.abs(ref.z_box) > 1e-6) + np.sum(ref.z > 1e-6) >= 2
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
    assert abs(res.obj - ref.obj) <= 1e-4 * max(1.0, abs(ref.obj))
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z, ref.z, atol=1e-4)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)
    assert np.all(res.z >= 0)
    assert res.primal_residual <= 1e-6 and res.dual_residual <= 1e-6


def test_engine_and_osqp_agree_on_a_permuted_problem(engine):
    rng = np.random.default_rng(7)
    prob, x0 = active_case(rng, n=4, m=2, N=7)
    qp, _, _ = build(prob, x0, rng, order="permuted", x0_mode="eq")
    res = detect(**qp).solve(engine=engine, **TIGHT)
    ref = reference(qp, solver="osqp")
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z, ref.z, atol=1e-4)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)
    ref_obj = 0.5 * ref.x @ (qp["P"] @ ref.x) + qp["q"] @ ref.x
    assert abs(res.obj - ref_obj) <= 1e-4 * max(1.0, abs(ref_obj))


def test_objective_is_the_qps_own_objective():
    rng = np.random.default_rng(11)
    prob, x0 = active_case(rng)
    qp, _, _ = build(prob, x0, rng, order="interleaved", x0_mode="box")
    res = detect(**qp).solve(**TIGHT)
    v = res.x
    assert res.obj == pytest.approx(0.5 * v @ (qp["P"] @ v) + qp["q"] @ v, rel=1e-12, abs=1e-12)


def test_terminal_equality_and_x1_weight_and_bounds_are_folded():
    """x_N = c as equality rows becomes a box lo = hi; a different weight on x_1, a coupling of
    x_1 with x_2 in P and bounds on x_1 are constants (x_1 = x0) and do not block detection."""
    rng = np.random.default_rng(5)
    prob, x0 = active_case(rng, n=3, m=2, N=7, halfspaces=False)
    base = tinympc.to_qp(prob, x0)
    n, nv = prob.n, base.P.shape[0]
    x1, x2, xN = base.x_index[0], base.x_index[1], base.x_index[-1]
    P = base.P.tolil()
    P[np.ix_(x1, x1)] = 7.0 * np.eye(n)
    C = rng.standard_normal((n, n))
    P[np.ix_(x1, x2)] = C
    P[np.ix_(x2, x1)] = C.T
    c = x0.copy()
    for _ in range(prob.N - 1):          # reachable: the state after N-1 steps with u = 0
        c = prob.A @ c + prob.f
    E = sp.vstack([base.A, sp.csr_matrix((np.ones(n), (np.arange(n), xN)), shape=(n, nv))])
    b = np.concatenate([base.b, c])
    lb, ub = base.lb.copy(), base.ub.copy()
    lb[x1], ub[x1] = x0 - 5.0, x0 + 5.0
    qp = dict(P=sp.csc_matrix(P), q=base.q, G=None, h=None, A=sp.csc_matrix(E), b=b, lb=lb, ub=ub)
    st = detect(**qp)
    np.testing.assert_allclose(st.problem.x_sets.lower[-1], c)
    np.testing.assert_allclose(st.problem.x_sets.upper[-1], c)
    np.testing.assert_allclose(st.problem.Q, prob.Q, atol=1e-12)
    res = st.solve(**TIGHT)
    ref = reference(qp)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)
    assert abs(res.obj - ref.obj) <= 1e-4 * max(1.0, abs(ref.obj))


def test_single_variable_inequality_rows_become_bounds():
    rng = np.random.default_rng(9)
    prob, x0 = active_case(rng, n=2, m=2, N=6, halfspaces=False)
    base = tinympc.to_qp(prob, x0)
    nv = base.P.shape[0]
    u = base.u_index[:, 0]
    # u_k,0 <= 0.1 as a scaled row of G, and -3 u_k,0 <= 0.3 (u >= -0.1), instead of lb/ub
    rows = sp.csr_matrix((np.r_[2.0 * np.ones(len(u)), -3.0 * np.ones(len(u))],
                          (np.arange(2 * len(u)), np.r_[u, u])), shape=(2 * len(u), nv))
    h = np.r_[0.2 * np.ones(len(u)), 0.3 * np.ones(len(u))]
    lb, ub = base.lb.copy(), base.ub.copy()
    lb[u], ub[u] = -np.inf, np.inf
    qp = dict(P=base.P, q=base.q, G=sp.csc_matrix(rows), h=h, A=base.A, b=base.b, lb=lb, ub=ub)
    st = detect(**qp)
    np.testing.assert_allclose(st.problem.u_sets.upper[:, 0], 0.1)
    np.testing.assert_allclose(st.problem.u_sets.lower[:, 0], -0.1)
    res = st.solve(**TIGHT)
    ref = reference(qp)
    assert np.sum(ref.z > 1e-6) >= 1
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
    np.testing.assert_allclose(res.z, ref.z, atol=1e-4)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)


def test_single_variable_rows_on_x1_are_its_stage1_set():
    """A state box written as rows of G on x_1 too: x0 is checked against it (the stage-1
    set), as lb/ub on x_1 are; the fixing row x_1 = x0 is not a bound."""
    rng = np.random.default_rng(4)
    prob, x0 = active_case(rng, n=2, m=2, N=6, halfspaces=False)
    base = tinympc.to_qp(prob, x0)
    nv = base.P.shape[0]
    x1 = base.x_index[0]
    hi, lo = float(np.max(x0)) + 0.1, float(np.min(x0)) - 0.1
    assert np.all(base.ub[x1] > hi) and np.all(base.lb[x1] < lo)   # the rows are tighter
    rows = sp.csr_matrix((np.r_[np.ones(2), -2.0 * np.ones(2)], (np.arange(4), np.r_[x1, x1])),
                         shape=(4, nv))           # x_1 <= hi, -2 x_1 <= -2 lo
    qp = dict(P=base.P, q=base.q, G=sp.csc_matrix(rows), h=np.r_[hi, hi, -2 * lo, -2 * lo],
              A=base.A, b=base.b, lb=base.lb, ub=base.ub)
    st = detect(**qp)
    np.testing.assert_allclose(st.problem.x_sets.upper[0], hi)
    np.testing.assert_allclose(st.problem.x_sets.lower[0], lo)
    np.testing.assert_allclose(st.problem.x_sets.upper[1], base.ub[base.x_index[1]])
    assert st.solve(**TIGHT).status == "solved"
    outside = tinympc.to_qp(prob, np.array([hi + 0.5, x0[1]]))      # x0 above the row
    res = detect(**dict(qp, b=outside.b)).solve(**TIGHT)
    assert res.status == "primal_infeasible"


def test_dense_inputs_work_like_sparse():
    rng = np.random.default_rng(21)
    prob, x0 = active_case(rng)
    qp, _, _ = build(prob, x0, rng, order="permuted", x0_mode="eq")
    dense = {k: (v.toarray() if sp.issparse(v) else v) for k, v in qp.items()}
    a = detect(**qp).solve(**TIGHT)
    b = detect(**dense).solve(**TIGHT)
    np.testing.assert_allclose(a.x, b.x, atol=1e-12)
    np.testing.assert_allclose(a.y, b.y, atol=1e-12)


# ------------------------------------------------------------------ the fast path

def _next_step(st, qp):
    """The MPC step's new vectors into the caller's structure (same matrices)."""
    return st.update(*(qp.get(k) for k in ("q", "h", "b", "lb", "ub")))


def test_new_x0_each_step_reuses_structure_and_warm_solver(monkeypatch):
    import importlib

    detect_module = importlib.import_module("tinympc.structure.detector")

    rng = np.random.default_rng(3)
    prob, x0 = active_case(rng, n=3, m=2, N=8)
    qp, x_index, _ = build(prob, x0, rng, order="permuted", x0_mode="eq", permute_rows=False,
                           scale_rows=False)
    st = detect(**qp)
    first = st.solve(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)
    solver = st.solver(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)

    built = []
    original = detect_module.Structure.__init__

    def counting(self, qp_):
        built.append(1)
        original(self, qp_)

    monkeypatch.setattr(detect_module.Structure, "__init__", counting)
    # the next MPC step: the x_1 = x0 rows get the state reached after applying u_1
    x1_rows = np.arange(prob.n)      # rows not permuted: x_1 = x0 comes first
    xnext = prob.A @ x0 + prob.B @ first.solution.u[0] + prob.f
    b2 = qp["b"].copy()
    b2[x1_rows] = xnext
    qp2 = dict(qp, b=b2)
    assert fingerprint(qp2["P"], qp2["G"], qp2["A"], qp2["h"], qp2["lb"], qp2["ub"]) == \
        fingerprint(qp["P"], qp["G"], qp["A"], qp["h"], qp["lb"], qp["ub"])
    st2 = _next_step(st, qp2)
    assert st2 is st and not built
    res = st2.solve(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)
    np.testing.assert_allclose(res.x[x_index[0]], xnext, atol=1e-12)
    assert st2.solver(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000) is solver
    ref = reference(qp2)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    # a different P is a different structure
    qp3 = dict(qp, P=qp["P"] * 2.0)
    assert fingerprint(qp3["P"], qp3["G"], qp3["A"], qp3["h"], qp3["lb"], qp3["ub"]) != \
        fingerprint(qp["P"], qp["G"], qp["A"], qp["h"], qp["lb"], qp["ub"])
    assert built == []


def test_two_detect_calls_return_independent_structures():
    rng = np.random.default_rng(3)
    prob, x0 = active_case(rng, n=3, m=2, N=8)
    qp, x_index, _ = build(prob, x0, rng, order="permuted", x0_mode="eq", permute_rows=False,
                           scale_rows=False)
    x0_b = 0.5 * x0
    qp_b = dict(qp, b=qp["b"].copy())
    qp_b["b"][:prob.n] = x0_b                 # rows not permuted: x_1 = x0 comes first
    s1 = detect(**qp)
    x0_1 = s1.x0.copy()                       # x0 in the detected state order
    s2 = detect(**qp_b)
    assert s2 is not s1
    assert s2.solver() is not s1.solver()
    np.testing.assert_array_equal(s1.x0, x0_1)  # the second call did not move the first's x0
    np.testing.assert_allclose(s2.x0, 0.5 * x0_1, rtol=1e-15)
    r1, r2 = s1.solve(**TIGHT), s2.solve(**TIGHT)
    np.testing.assert_allclose(r1.x, reference(qp).x, atol=1e-4)
    np.testing.assert_allclose(r2.x, reference(qp_b).x, atol=1e-4)
    np.testing.assert_allclose(r2.x[x_index[0]], x0_b, atol=1e-12)


# ------------------------------------------------------------ auxiliary variables

def _with_auxiliaries(prob, x0, output_bounds=None):
    """The QP of ``prob`` rewritten as a modeling tool would: the state cost on t_k = x_k - x_ref
    (equality-defined, carrying the cost), |u_k,0| <= s_k <= 0.1 with zero-cost epigraph
    variables s_k, and optionally an output y_k = c'x_k with bounds (zero cost)."""
    base = tinympc.to_qp(prob, x0)
    N, n = prob.N, prob.n
    nv = base.P.shape[0]
    nt, ns = (N - 1) * n, N - 1
    ny = (N - 1) if output_bounds is not None else 0
    tot = nv + nt + ns + ny
    P = sp.lil_matrix((tot, tot))
    P[:nv, :nv] = base.P
    q = np.r_[base.q, np.zeros(tot - nv)]
    me0 = base.A.shape[0]
    E = sp.lil_matrix((me0 + nt + ny, tot))
    E[:me0, :nv] = base.A
    b = np.r_[base.b, np.zeros(nt + ny)]
    c = np.linspace(1.0, -0.5, n)
    for k in range(1, N):
        xi = base.x_index[k]
        ti = nv + (k - 1) * n + np.arange(n)
        P[np.ix_(xi, xi)] = 0.0
        q[xi] = 0.0
        P[np.ix_(ti, ti)] = prob.Qf if k == N - 1 else prob.Q
        rows = me0 + (k - 1) * n + np.arange(n)
        E[rows, ti] = 1.0
        E[rows, xi] = -1.0
        b[rows] = -prob.x_ref[k]
        if ny:
            r = me0 + nt + k - 1
            E[r, nv + nt + ns + k - 1] = 2.0          # 2 y_k - 2 c'x_k = 0
            E[r, xi] = -2.0 * c
    G = sp.lil_matrix((2 * ns, tot))
    for k in range(N - 1):
        u, s = base.u_index[k][0], nv + nt + k
        G[2 * k, u], G[2 * k, s] = 1.0, -1.0
        G[2 * k + 1, u], G[2 * k + 1, s] = -1.0, -1.0
    lb = np.r_[base.lb, -np.inf * np.ones(nt), np.zeros(ns), -np.inf * np.ones(ny)]
    ub = np.r_[base.ub, np.inf * np.ones(nt), 0.1 * np.ones(ns), np.inf * np.ones(ny)]
    if ny:
        lb[nv + nt + ns:] = output_bounds[0]
        ub[nv + nt + ns:] = output_bounds[1]
    qp = dict(P=sp.csc_matrix(P), q=q, G=sp.csc_matrix(G), h=np.zeros(2 * ns),
              A=sp.csc_matrix(E), b=b, lb=lb, ub=ub)
    return qp, nv, c


@pytest.mark.parametrize("with_output", [False, True])
def test_auxiliary_variables_are_eliminated_exactly(with_output):
    rng = np.random.default_rng(31)
    prob, x0 = active_case(rng, n=3, m=2, N=6, halfspaces=False)
    qp, nv, c = _with_auxiliaries(prob, x0, output_bounds=(-0.3, 0.3) if with_output else None)
    st = detect(**qp)
    assert np.array_equal(st.auxiliary, np.arange(nv, qp["P"].shape[0]))
    np.testing.assert_allclose(st.problem.Q, prob.Q, atol=1e-12)
    np.testing.assert_allclose(st.problem.u_sets.upper[:, 0], 0.1)
    np.testing.assert_allclose(st.problem.u_sets.lower[:, 0], -0.1)
    if with_output:
        G = st.problem.x_sets.halfspaces[0][1]   # the rows as stated
        assert G.shape[0] == 2 and np.allclose(np.abs(G), np.abs(c))
    res = st.solve(**TIGHT)
    ref = reference(qp)
    assert np.sum(ref.z > 1e-6) + np.sum(np.abs(ref.z_box) > 1e-6) >= 2
    # the epigraph variables s_k are not unique (any value in [|u_k,0|, 0.1]); the rest is
    epi = np.arange(nv + (prob.N - 1) * prob.n, nv + (prob.N - 1) * (prob.n + 1))
    rest = np.setdiff1d(np.arange(len(res.x)), epi)
    np.testing.assert_allclose(res.x[rest], ref.x[rest], atol=1e-4)
    u0 = prob.N * prob.n + np.arange(prob.N - 1) * prob.m       # u_k,0 in to_qp's order
    assert np.all(res.x[epi] <= 0.1 + 1e-9)
    assert np.all(res.x[epi] >= np.abs(res.x[u0]) - 1e-7)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z, ref.z, atol=1e-4)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)
    assert abs(res.obj - ref.obj) <= 1e-4 * max(1.0, abs(ref.obj))
    assert res.dual_residual <= 1e-6 and res.primal_residual <= 1e-6


def _with_epigraphs(scaled=False, extra_upper=None, x0=(1.2, 1.0, -1.0)):
    """A QP written the way CVXPY writes ``cp.abs(u_k) <= u_max`` with per-stage variables.

    The input matrix B has a column with a single nonzero (that input appears in one dynamics
    row, as an equality-defined auxiliary does). Each stage gets zero-cost epigraph variables
    t_k (after all the others) with rows in CVXPY's order: ``u_k - t_k <= 0``,
    ``-u_k - t_k <= 0``, ``t_k <= u_max``; ``scaled`` multiplies every row by a positive
    factor. ``extra_upper = (k, i, c)`` adds a second upper row ``t_k,i <= c`` (then t_k,i has
    two bounds on each side and cannot be eliminated).
    """
    A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 1.02]])
    B = np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.1]])
    Q = np.diag([1.0, 2.0, 0.5])
    R = np.array([[0.2, 0.05], [0.05, 0.1]])
    u_max = np.array([1.0, 0.8])
    N, n, m = 6, 3, 2
    x_max = np.array([1.76, 1.5, 1.5])
    prob = tinympc.MPCProblem(A, B, Q, R, N, Qf=4.0 * Q, x_min=-x_max, x_max=x_max)
    x0 = np.array(x0)
    base = tinympc.to_qp(prob, x0, order="interleaved")
    nv, nt = base.P.shape[0], (N - 1) * m
    tot = nv + nt
    t_index = nv + np.arange(nt).reshape(N - 1, m)
    rows, h = [], []
    for k in range(N - 1):
        u, t = base.u_index[k], t_index[k]
        for sign in (1.0, -1.0):
            for i in range(m):
                r = np.zeros(tot)
                r[u[i]], r[t[i]] = sign, -1.0
                rows.append(r)
                h.append(0.0)
        for i in range(m):
            r = np.zeros(tot)
            r[t[i]] = 1.0
            rows.append(r)
            h.append(u_max[i])
    if extra_upper is not None:
        k, i, c = extra_upper
        r = np.zeros(tot)
        r[t_index[k, i]] = 1.0
        rows.append(r)
        h.append(c)
    G, h = np.array(rows), np.array(h)
    if scaled:
        scale = np.random.default_rng(5).uniform(0.5, 3.0, len(h))
        G, h = scale[:, None] * G, scale * h
    pad = sp.csr_matrix((base.A.shape[0], nt))
    qp = dict(P=sp.block_diag([base.P, sp.csr_matrix((nt, nt))], format="csc"),
              q=np.r_[base.q, np.zeros(nt)], G=sp.csc_matrix(G), h=h,
              A=sp.hstack([base.A, pad], format="csc"), b=base.b,
              lb=np.r_[base.lb, np.full(nt, -np.inf)], ub=np.r_[base.ub, np.full(nt, np.inf)])
    return qp, base, t_index, u_max


@pytest.mark.parametrize("scaled", [False, True])
def test_epigraph_variables_next_to_single_row_inputs(scaled):
    """Only the variables outside the stages are eliminated: the input in a single dynamics row
    stays an input (it used to be substituted out, which broke the chain), and every epigraph
    variable goes, with its value and duals recovered."""
    qp, base, t_index, u_max = _with_epigraphs(scaled=scaled)
    st = detect(**qp)
    assert (st.N, st.n, st.m) == (6, 3, 2)
    assert np.array_equal(st.auxiliary, t_index.ravel())
    assert sorted(st.u_index.ravel().tolist()) == sorted(base.u_index.ravel().tolist())
    np.testing.assert_allclose(st.problem.u_sets.upper, np.tile(u_max, (5, 1)), rtol=1e-12)
    np.testing.assert_allclose(st.problem.u_sets.lower, -np.tile(u_max, (5, 1)), rtol=1e-12)
    res = st.solve(**TIGHT)
    ref = reference(qp)
    epi_rows = np.flatnonzero(np.abs(qp["G"][:, t_index.ravel()]).sum(axis=1).A1 > 0)
    assert np.sum(ref.z[epi_rows] > 1e-6) >= 4       # saturated inputs
    rest = np.setdiff1d(np.arange(len(res.x)), t_index.ravel())
    np.testing.assert_allclose(res.x[rest], ref.x[rest], atol=1e-5)
    u, t = res.x[base.u_index], res.x[t_index]
    # any t in [|u|, u_max] is optimal: the lifted one must be feasible and complementary
    assert np.all(t >= np.abs(u) - 1e-7) and np.all(t <= u_max + 1e-9)
    slack = qp["h"] - qp["G"] @ res.x
    assert slack.min() >= -1e-7 and np.all(res.z >= 0.0)
    assert np.max(np.abs(res.z * slack)) <= 1e-6
    np.testing.assert_allclose(res.z, ref.z, atol=1e-4)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)
    assert abs(res.obj - ref.obj) <= 1e-6 * max(1.0, abs(ref.obj))
    assert res.dual_residual <= 1e-6 and res.primal_residual <= 1e-6
    # a linear cost on an eliminated epigraph variable later is refused, not ignored
    q = qp["q"].copy()
    q[t_index[2, 1]] = 0.5
    with pytest.raises(tinympc.NotMPCStructuredError) as err:
        st.update(q, qp["h"], qp["b"], qp["lb"], qp["ub"])
    assert err.value.rule == "auxiliary-variable"
    assert f"variable {t_index[2, 1]} " in str(err.value)


@pytest.mark.parametrize("with_output", [False, True])
def test_auxiliary_variables_next_to_single_row_inputs(with_output):
    """Cost-carrying copies t_k = x_k - x_ref, epigraph variables and (optionally) bounded
    outputs y_k = c'x_k on a system whose second input appears in one dynamics row: the first
    detection cannot tell which variables belong to stages, and substituting every
    equality-defined candidate would take that input for an auxiliary; the reduction that
    keeps it is found and the solution is the QP's own."""
    A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 1.02]])
    B = np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.1]])
    Q = np.diag([1.0, 2.0, 0.5])
    x_ref = np.tile([0.3, 0.0, 0.1], (6, 1))
    prob = tinympc.MPCProblem(A, B, Q, np.diag([0.2, 0.1]), 6, Qf=4.0 * Q, x_ref=x_ref,
                              u_min=-0.8, u_max=0.8)
    x0 = np.array([1.2, 1.0, 1.0])
    qp, nv, c = _with_auxiliaries(prob, x0, output_bounds=(-0.5, 1.7) if with_output else None)
    st = detect(**qp)
    assert np.array_equal(st.auxiliary, np.arange(nv, qp["P"].shape[0]))
    assert (st.N, st.n, st.m) == (6, 3, 2)
    np.testing.assert_allclose(st.problem.B[:, np.argsort(st.u_index[0])], B, atol=1e-12)
    res = st.solve(**TIGHT)
    ref = reference(qp)
    assert np.sum(ref.z > 1e-6) + np.sum(np.abs(ref.z_box) > 1e-6) >= 3
    if with_output:
        assert np.abs(ref.z_box[-1]) > 1e-3          # the last output bound is active
    epi = np.arange(nv + 5 * 3, nv + 5 * 4)
    rest = np.setdiff1d(np.arange(len(res.x)), epi)
    np.testing.assert_allclose(res.x[rest], ref.x[rest], atol=1e-5)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z, ref.z, atol=1e-4)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)
    assert abs(res.obj - ref.obj) <= 1e-6 * max(1.0, abs(ref.obj))


def test_epigraph_variable_that_cannot_be_eliminated_is_refused():
    """When only some epigraph variables can be eliminated the QP is refused (no answer with a
    variable dropped), naming the variable left over in the QP's own numbering."""
    qp, base, t_index, u_max = _with_epigraphs(extra_upper=(3, 0, 0.9))
    with pytest.raises(tinympc.NotMPCStructuredError) as err:
        detect(**qp)
    assert err.value.rule == "unassigned-variable"
    assert f"variables [{t_index[3, 0]}] belong to no stage" in str(err.value)


# ------------------------------------------------------------ structured dynamics

def _integrator_chain(k, dt):
    A = np.eye(k) + dt * np.eye(k, k=1)
    B = np.zeros((k, 1))
    B[-1, 0] = dt
    return A, B


def _structured(kind, rng):
    import scipy.linalg

    if kind == "chain":                   # inputs appear in a single dynamics row each
        return _integrator_chain(3, 0.1)
    if kind == "twin-chains":             # two identical decoupled subsystems (symmetry)
        A1, B1 = _integrator_chain(2, 0.1)
        return scipy.linalg.block_diag(A1, A1), scipy.linalg.block_diag(B1, B1)
    A = np.eye(6)                         # position/velocity blocks, dense input matrix
    A[:3, 3:] = 0.05 * np.eye(3)
    B = np.zeros((6, 2))
    B[3:] = 0.05 * rng.standard_normal((3, 2))
    return A, B


@pytest.mark.parametrize("x0_mode", X0_MODES)
@pytest.mark.parametrize("kind", ["chain", "twin-chains", "pos-vel"])
def test_structured_dynamics(kind, x0_mode):
    rng = np.random.default_rng(zlib.crc32(f"{kind}-{x0_mode}".encode()))
    A, B = _structured(kind, rng)
    n, m = B.shape
    Q = np.diag(rng.uniform(0.5, 2.0, n))
    prob = tinympc.MPCProblem(A, B, Q, 0.1 * np.eye(m), 6, Qf=5.0 * Q, u_min=-0.3, u_max=0.3,
                              x_min=-5.0, x_max=5.0)
    x0 = rng.uniform(-1.0, 1.0, n)
    qp, x_index, u_index = build(prob, x0, rng, order="permuted", x0_mode=x0_mode)
    st = detect(**qp)
    px, pu = state_permutation(st, x_index, u_index)
    np.testing.assert_allclose(st.problem.A, A[np.ix_(px, px)], atol=1e-10)
    np.testing.assert_allclose(st.problem.B, B[np.ix_(px, pu)], atol=1e-10)
    res = st.solve(**TIGHT)
    ref = reference(qp)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)


# ------------------------------------------------------------ CVXPY's QP data

@pytest.mark.parametrize("style", ["box", "abs"])
def test_cvxpy_problem_data_is_detected(style):
    """CVXPY's QP (auxiliary variables for quad_form/sum_squares, epigraph for abs) is detected."""
    cp = pytest.importorskip("cvxpy")
    rng = np.random.default_rng(0)
    n, m, N = 3, 2, 7
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    A *= 0.95 / np.linalg.norm(A, 2)
    B = rng.standard_normal((n, m))
    Q, xr = np.diag([1.0, 2.0, 0.5]), np.array([1.0, -0.5, 0.2])
    x0 = cp.Parameter(n, value=rng.uniform(-1, 1, n))
    x, u = cp.Variable((n, N)), cp.Variable((m, N - 1))
    cons, cost = [x[:, 0] == x0], 0
    for k in range(N - 1):
        cons.append(x[:, k + 1] == A @ x[:, k] + B @ u[:, k])
        cons += [cp.abs(u[:, k]) <= 0.2] if style == "abs" else [u[:, k] <= 0.2, u[:, k] >= -0.2]
        cost += cp.quad_form(x[:, k] - xr, Q) + 0.1 * cp.sum_squares(u[:, k])
    cost += cp.quad_form(x[:, N - 1] - xr, 5 * Q)
    problem = cp.Problem(cp.Minimize(cost), cons)
    data, _, _ = problem.get_problem_data(cp.OSQP)
    P, q, Aeq, b, F, G = (data[k] for k in ("P", "q", "A", "b", "F", "G"))
    st = detect(P, q, F, G, Aeq, b)
    assert (st.N, st.n, st.m) == (N, n, m)
    assert len(st.auxiliary) > 0
    res = st.solve(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)
    problem.solve(solver=cp.CLARABEL)
    # CVXPY's columns of u (column-major): u[i, k] is QP variable off + k m + i
    off = data["param_prob"].var_id_to_col[u.id]
    cvx_index = off + np.arange((N - 1) * m).reshape(N - 1, m)
    assert sorted(st.u_index.ravel().tolist()) == sorted(cvx_index.ravel().tolist())
    np.testing.assert_allclose(res.x[cvx_index], u.value.T, atol=1e-4)
    ref = qpsolvers.solve_problem(qpsolvers.Problem(sp.csc_matrix(P), q, sp.csc_matrix(F), G,
                                                    sp.csc_matrix(Aeq), b), solver="clarabel")
    assert abs(res.obj - ref.obj) <= 1e-5 * max(1.0, abs(ref.obj))
    np.testing.assert_allclose(res.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(res.z, ref.z, atol=1e-4)


def test_fast_path_still_checks_empty_equality_rows():
    rng = np.random.default_rng(3)
    prob, x0 = active_case(rng)
    qp, _, _ = build(prob, x0, rng, order="states_first", x0_mode="eq", permute_rows=False,
                     scale_rows=False)
    A = sp.vstack([qp["A"], sp.csr_matrix((1, qp["A"].shape[1]))]).tocsc()   # a row 0 = b
    b = np.r_[qp["b"], 0.0]
    st = detect(**dict(qp, A=A, b=b))
    assert st.solve().status == "solved"
    b2 = b.copy()
    b2[:prob.n] = 0.9 * x0
    b2[-1] = 1.0                                                           # 0 = 1
    st2 = _next_step(st, dict(qp, A=A, b=b2))
    assert st2 is st
    assert st2.solve().status == "primal_infeasible"


def test_mpc_loop_with_x0_as_lb_equal_ub():
    rng = np.random.default_rng(3)
    prob, x0 = active_case(rng)
    qp, x_index, u_index = build(prob, x0, rng, order="permuted", x0_mode="box")
    st = detect(**qp)
    res = st.solve(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)
    x = x0.copy()
    for _ in range(3):
        x = prob.A @ x + prob.B @ res.x[u_index[0]] + prob.f
        lb, ub = qp["lb"].copy(), qp["ub"].copy()
        lb[x_index[0]] = ub[x_index[0]] = x
        step = dict(qp, lb=lb, ub=ub)
        assert _next_step(st, step) is st
        res = st.solve(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000)
        ref = reference(step)
        np.testing.assert_allclose(res.x[x_index[0]], x, atol=1e-12)
        np.testing.assert_allclose(res.x, ref.x, atol=1e-4)
        np.testing.assert_allclose(res.z_box, ref.z_box, atol=1e-4)
        np.testing.assert_allclose(res.y, ref.y, atol=1e-4)


def test_fingerprint_is_exact_and_keeps_its_own_copy():
    rng = np.random.default_rng(3)
    prob, x0 = active_case(rng, n=3, m=2, N=8)
    qp, _, _ = build(prob, x0, rng, order="permuted", x0_mode="box")
    P, G, A = qp["P"].copy(), qp["G"].copy(), qp["A"].copy()
    key = fingerprint(P, G, A, qp["h"], qp["lb"], qp["ub"])
    again = fingerprint(qp["P"], qp["G"], qp["A"], qp["h"], qp["lb"], qp["ub"])
    assert key == again and hash(key) == hash(again) and {key: 1}[again] == 1
    P.data[0] += 1e-13                        # the caller changes its array in place
    assert key == again                        # the fingerprint kept its own copy
    assert fingerprint(P, G, A, qp["h"], qp["lb"], qp["ub"]) != key
    lb = qp["lb"].copy()
    lb[np.flatnonzero(np.isfinite(lb) & (lb != qp["ub"]))[0]] = -np.inf   # one bound less
    assert fingerprint(qp["P"], qp["G"], qp["A"], qp["h"], lb, qp["ub"]) != key
    new_x0 = _with_new_values(qp)             # new finite values: the same structure
    assert fingerprint(qp["P"], qp["G"], qp["A"], new_x0["h"], new_x0["lb"], new_x0["ub"]) == key


def _with_new_values(qp):
    lb, ub = qp["lb"].copy(), qp["ub"].copy()
    fixed = np.isfinite(lb) & (lb == ub)
    lb[fixed] = ub[fixed] = lb[fixed] + 0.5
    return dict(qp, lb=lb, ub=ub)


@pytest.mark.parametrize("with_output", [False, True])
def test_new_x0_through_auxiliaries_is_the_cheap_step_and_the_same_answer(with_output,
                                                                          monkeypatch):
    """A QP with auxiliary variables (CVXPY's ``t = x - r``, epigraphs, outputs): a new x0 in
    its rows of ``b`` skips the reductions, and gives bit for bit what the general update
    gives; a ``b`` that also moves a defining row takes the general update."""
    from tinympc.structure import auxiliary

    rng = np.random.default_rng(31)
    prob, x0 = active_case(rng, n=3, m=2, N=6, halfspaces=False)
    qp, nv, _ = _with_auxiliaries(prob, x0, output_bounds=(-0.3, 0.3) if with_output else None)
    base = tinympc.to_qp(prob, x0)
    np.testing.assert_array_equal(base.b[:prob.n], x0)     # x_1 = x0: the first rows of b
    cheap, general = detect(**qp), detect(**qp)
    cheap.solve(**TIGHT), general.solve(**TIGHT)
    reductions = []
    original = auxiliary.Reduction.update

    def counting(self, *args, **kwargs):
        reductions.append(1)
        return original(self, *args, **kwargs)

    monkeypatch.setattr(auxiliary.Reduction, "update", counting)
    x = x0.copy()
    for _ in range(3):
        x = 0.8 * x + 0.05
        b = qp["b"].copy()
        b[:prob.n] = x
        vectors = dict(q=qp["q"], h=qp["h"], b=b, lb=qp["lb"], ub=qp["ub"])
        assert cheap.update(**vectors) is cheap
        assert reductions == []                     # the cheap step: no reduction redone
        general.update(**dict(vectors, b=b.tolist()))   # a list: the general update
        assert len(reductions) == 1
        np.testing.assert_array_equal(cheap.x0, general.x0)
        a, g = cheap.solve(**TIGHT), general.solve(**TIGHT)
        for name in ("x", "y", "z", "z_box"):
            np.testing.assert_array_equal(getattr(a, name), getattr(g, name))
        assert a.obj == g.obj
        ref = reference(dict(qp, b=b))
        rest = np.arange(nv)
        np.testing.assert_allclose(a.x[rest], ref.x[rest], atol=1e-5)
        np.testing.assert_allclose(a.y, ref.y, atol=1e-5)
        reductions.clear()
    # a new reference: a defining row of b moves too
    b = b.copy()
    b[len(base.b)] += 0.3
    cheap.update(q=qp["q"], h=qp["h"], b=b, lb=qp["lb"], ub=qp["ub"])
    assert reductions == [1]
    res, ref = cheap.solve(**TIGHT), reference(dict(qp, b=b))
    np.testing.assert_allclose(res.x[:nv], ref.x[:nv], atol=1e-5)
    np.testing.assert_allclose(res.y, ref.y, atol=1e-5)


def test_infeasible_step_keeps_the_solver_for_the_next_feasible_one():
    """A step whose x0 is outside the state box while the linear cost also moves (the
    general update): primal infeasible, and the next feasible step updates the same solver
    (no new setup) and is the QP's optimum."""
    rng = np.random.default_rng(3)
    prob, x0 = active_case(rng)
    qp = tinympc.to_qp(prob, x0)
    arrays = dict(P=qp.P, q=qp.q, G=qp.G if qp.G.shape[0] else None,
                  h=qp.h if qp.G.shape[0] else None, A=qp.A, b=qp.b, lb=qp.lb, ub=qp.ub)
    st = detect(**arrays)
    st.solve(**TIGHT)
    solver = st.solver(**TIGHT)
    outside = np.array(prob.x_sets.upper[0]) + 0.5
    assert np.all(np.isfinite(outside))
    for k, state in enumerate((outside, 0.5 * x0, outside, 0.8 * x0)):
        b = qp.b.copy()
        b[:prob.n] = state
        q = qp.q * (1.0 + 0.1 * (k + 1)) + 0.01 * (k + 1)
        step = dict(arrays, q=q, b=b)
        assert _next_step(st, step) is st
        res = st.solve(**TIGHT)
        assert st.solver(**TIGHT) is solver
        if state is outside:
            assert res.status == "primal_infeasible" and res.x is None
        else:
            assert res.status == "solved"
            ref = reference(step)
            np.testing.assert_allclose(res.x, ref.x, atol=1e-5)
            np.testing.assert_allclose(res.y, ref.y, atol=1e-5)
