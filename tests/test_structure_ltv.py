"""Time-varying (LTV) QPs through detection: per-stage A_k, B_k, f_k, Q_k, R_k are read into a
time-varying MPCProblem (one array where every stage agrees), solved through qpsolvers and
CVXPY in agreement with Clarabel (x, u, objective, duals), with every x0 form, any order,
scaled rows and auxiliary variables; an eliminated x_1 gets a virtual first transition that
reproduces the QP's first block exactly."""

import zlib

import numpy as np
import pytest
import scipy.sparse as sp

import tinympc
from tinympc.structure import detect

from mpcqp import ORDERS, X0_MODES, build, random_problem
from problems import clarabel_reference, feasible_x0
from test_ltv import ltv_problem

qpsolvers = pytest.importorskip("qpsolvers")

TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=30000)
CLARABEL = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-10)


def _seed(*parts):
    return zlib.crc32("-".join(map(str, parts)).encode())


def ltv_case(seed, n=4, m=2, N=10, hs=1, tries=40):
    """An LTV problem (tests/test_ltv.py) and x0 whose optimum has active input bounds and
    active state bounds after x_1 (Clarabel on the native problem)."""
    rng = np.random.default_rng(seed)
    for _ in range(tries):
        prob = ltv_problem(rng, n, m, N, halfspaces=hs)
        prob.set_constraints(x_min=-0.5, x_max=0.5)        # the reference is far outside
        x0 = feasible_x0(rng, prob, 0.3)
        status, x, u, _, _ = clarabel_reference(prob, x0, tol=1e-10)
        if (status == "solved" and np.any(np.isclose(np.abs(u), 0.3, atol=1e-7))
                and np.any(np.isclose(np.abs(x[1:]), 0.5, atol=1e-7))):
            return prob, x0
    raise RuntimeError("no LTV problem with active input and state bounds found")


def clarabel(qp):
    ref = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="clarabel", **CLARABEL)
    assert ref.found
    return ref


def assert_active(ref, x_index, u_index):
    """The reference optimum has active state and input bounds (Clarabel's box duals)."""
    zb = np.abs(ref.z_box)
    assert np.sum(zb[u_index.ravel()] > 1e-6) >= 1
    states = x_index[1:].ravel()
    active_rows = np.sum(ref.z > 1e-6) if ref.z is not None else 0
    assert np.sum(zb[states[states >= 0]] > 1e-6) + active_rows >= 1


def assert_agrees(sol, ref, tol=1e-6):
    """x (and so u), objective and duals agree with Clarabel's."""
    scale = max(1.0, float(np.max(np.abs(ref.x))))
    assert np.max(np.abs(sol.x - ref.x)) <= tol * scale
    assert abs(sol.obj - ref.obj) <= tol * max(1.0, abs(ref.obj))
    for mine, theirs in ((sol.y, ref.y), (sol.z, ref.z), (sol.z_box, ref.z_box)):
        if theirs is not None and len(theirs):
            assert np.max(np.abs(mine - theirs)) <= 1e-5 * max(1.0, float(np.max(np.abs(theirs))))


def assert_reproduces(st, qp, rng, trials=2):
    """The detected MPCProblem is the QP: every rollout of it from st.x0 satisfies the QP's
    equality rows, and the QP's objective and the MPC objective differ by one constant."""
    p, s = st.problem, st._s
    A, b = sp.csr_matrix(qp["A"]), qp["b"]
    P, q = sp.csr_matrix(qp["P"]), qp["q"]
    offsets = []
    for _ in range(trials):
        u = rng.uniform(-1.0, 1.0, (p.N - 1, p.m))
        x = p.rollout(st.x0, u)
        v = s.primal(x, u)
        assert np.max(np.abs(A @ v - b)) <= 1e-9 * max(1.0, float(np.max(np.abs(b))),
                                                        float(np.max(np.abs(v))))
        offsets.append(0.5 * v @ (P @ v) + q @ v - p.objective(x, u))
    assert abs(offsets[0] - offsets[1]) <= 1e-8 * max(1.0, abs(offsets[0]))


# ------------------------------------------------------------- qpsolvers backend

@pytest.mark.parametrize("x0_mode", X0_MODES)
@pytest.mark.parametrize("order", ORDERS)
def test_ltv_qp_through_qpsolvers_agrees_with_clarabel(order, x0_mode):
    prob, x0 = ltv_case(_seed("qps", order, x0_mode))
    rng = np.random.default_rng(_seed("build", order, x0_mode))
    qp, xi, ui = build(prob, x0, rng, order=order, x0_mode=x0_mode)   # rows scaled, shuffled
    ref = clarabel(qp)
    assert_active(ref, xi, ui)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **TIGHT)
    assert sol.found and sol.extras["status"] == "solved"
    assert_agrees(sol, ref)
    st = sol.extras["structure"]
    assert st.problem.time_varying
    assert st.problem.A.shape == (prob.N - 1, prob.n, prob.n)
    assert_reproduces(st, qp, rng)
    # x = qpsolvers.solve_qp(...) as well
    x = qpsolvers.solve_qp(**qp, solver="tinympc", **TIGHT)
    assert np.max(np.abs(x - ref.x)) <= 1e-6 * max(1.0, float(np.max(np.abs(ref.x))))


def _badly_scaled(qp, rng):
    """Equality and inequality rows scaled by 1e-3..1e3 and the variables by 0.1..10
    (v = S w: P -> S P S, q -> S q, A -> A S, G -> G S, bounds / S)."""
    sv = 10.0 ** rng.uniform(-1, 1, qp["P"].shape[0])
    S = sp.diags(sv)
    se = sp.diags(10.0 ** rng.uniform(-3, 3, qp["A"].shape[0]))
    sg = sp.diags(10.0 ** rng.uniform(-3, 3, qp["G"].shape[0]))
    return dict(P=sp.csc_matrix(S @ qp["P"] @ S), q=sv * qp["q"], A=sp.csc_matrix(se @ qp["A"] @ S),
                b=se @ qp["b"], G=sp.csc_matrix(sg @ qp["G"] @ S), h=sg @ qp["h"],
                lb=qp["lb"] / sv, ub=qp["ub"] / sv)


@pytest.mark.parametrize("x0_mode", X0_MODES)
def test_badly_scaled_ltv_qp_agrees_with_clarabel(x0_mode):
    prob, x0 = ltv_case(_seed("scaled", x0_mode))
    rng = np.random.default_rng(_seed("scaled-build", x0_mode))
    qp, xi, ui = build(prob, x0, rng, order="permuted", x0_mode=x0_mode)
    qp = _badly_scaled(qp, rng)
    ref = clarabel(qp)
    assert_active(ref, xi, ui)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **TIGHT)
    assert sol.found and sol.extras["structure"].problem.time_varying
    assert_agrees(sol, ref)


@pytest.mark.parametrize("x0_mode", X0_MODES)
def test_ltv_read_per_stage_exactly(x0_mode):
    """The detected A_k, B_k, f_k, Q_k, R_k are the problem's (in the detected order of each
    stage); the virtual first transition of an eliminated x_1 reproduces its block."""
    prob, x0 = ltv_case(_seed("exact", x0_mode), n=3, m=2, N=7, hs=0)
    qp, xi, ui = build(prob, x0, np.random.default_rng(5), order="permuted", x0_mode=x0_mode)
    st = detect(**qp)
    p, first = st.problem, int(x0_mode == "eliminated")
    px = [np.array([list(t).index(v) for v in row]) for row, t in zip(st.x_index, xi)]
    pu = [np.array([list(t).index(v) for v in row]) for row, t in zip(st.u_index, ui)]
    for k in range(first, prob.N - 1):
        np.testing.assert_allclose(p.A[k], prob.A[k][np.ix_(px[k + 1], px[k])], atol=1e-10)
        np.testing.assert_allclose(p.f[k], prob.f[k][px[k + 1]], atol=1e-10)
    for k in range(prob.N - 1):
        np.testing.assert_allclose(p.B[k], prob.B[k][np.ix_(px[k + 1], pu[k])], atol=1e-10)
        np.testing.assert_allclose(p.R[k], prob.R[k][np.ix_(pu[k], pu[k])], atol=1e-10)
    for k in range(1, prob.N - 1):
        np.testing.assert_allclose(p.Q[k], prob.Q[k][np.ix_(px[k], px[k])], atol=1e-10)
    np.testing.assert_allclose(p.Qf, prob.Qf[np.ix_(px[-1], px[-1])], atol=1e-10)
    np.testing.assert_allclose(p.Q[0], p.Q[1])          # x_1's weight: a constant
    if first:
        # x_2 = A_1 x0 + B_1 u_1 + f_1 with A_1 the reference block's A and f_1 = f_2
        c = prob.A[0] @ x0 + prob.f[0]
        np.testing.assert_allclose(p.A[0] @ st.x0 + p.f[0], c[px[1]], atol=1e-10)
        np.testing.assert_allclose(p.A[0], p.A[st._s.chain.k0])
        np.testing.assert_allclose(p.f[0], p.f[1])
    else:
        np.testing.assert_allclose(st.x0, x0[px[0]], atol=1e-12)


def _one_varies(prob, name):
    """``prob``'s LTI data with only ``name`` per stage."""
    rng = np.random.default_rng(len(name))
    A, B, Q, R, N, n, m = prob.A, prob.B, prob.Q, prob.R, prob.N, prob.n, prob.m
    data = dict(A=A, B=B, Q=Q, R=R, f=prob.f)
    if name == "A":
        data["A"] = np.array([A + 0.05 * rng.standard_normal((n, n)) for _ in range(N - 1)])
    elif name == "B":
        data["B"] = np.array([B * (1.0 + 0.3 * np.sin(k)) for k in range(N - 1)])
    elif name == "f":
        data["f"] = 0.05 * rng.standard_normal((N - 1, n))
    elif name == "Q":
        data["Q"] = np.array([Q * (1.0 + 0.5 * k) for k in range(N - 1)])
    elif name == "R":
        data["R"] = np.array([R * (1.0 + 0.5 * k) for k in range(N - 1)])
    return tinympc.MPCProblem(N=N, Qf=prob.Qf, x_min=-3.0, x_max=3.0, u_min=-0.15, u_max=0.15,
                              x_ref=prob.x_ref, **data)


@pytest.mark.parametrize("x0_mode", X0_MODES)
@pytest.mark.parametrize("name", ["A", "B", "f", "Q", "R"])
def test_only_what_varies_is_per_stage(name, x0_mode):
    rng = np.random.default_rng(_seed("one", name, x0_mode))
    prob = _one_varies(random_problem(rng, n=3, m=2, N=7, halfspaces=False), name)
    x0 = rng.uniform(-1, 1, prob.n)
    qp, xi, ui = build(prob, x0, rng, order="permuted", x0_mode=x0_mode)
    st = detect(**qp)
    p = st.problem
    shapes = dict(A=p.A.ndim == 3, B=p.B.ndim == 3, f=p.f.ndim == 2, Q=p.Q.ndim == 3,
                  R=p.R.ndim == 3)
    assert shapes == {key: key == name for key in shapes}
    assert p.time_varying
    assert_reproduces(st, qp, rng)
    sol = st.solve(**TIGHT)
    ref = clarabel(qp)
    assert sol.status == "solved"
    assert_agrees(sol, ref)


@pytest.mark.parametrize("x0_mode", X0_MODES)
@pytest.mark.parametrize("order", ORDERS)
def test_lti_qp_gives_time_invariant_arrays(order, x0_mode):
    rng = np.random.default_rng(_seed("lti", order, x0_mode))
    prob = random_problem(rng, n=3, m=2, N=6)
    x0 = rng.uniform(-1, 1, prob.n)
    qp, _, _ = build(prob, x0, rng, order=order, x0_mode=x0_mode)
    p = detect(**qp).problem
    assert not p.time_varying
    assert (p.A.shape, p.B.shape, p.f.shape, p.Q.shape, p.R.shape) == (
        (3, 3), (3, 2), (3,), (3, 3), (2, 2))


@pytest.mark.parametrize("order", ORDERS)
def test_x1_fixed_by_rows_of_g_gets_its_dual_there(order):
    """x_1 = x0 as two inequality rows per state (x_1 <= x0, -x_1 <= -x0): the QP's own
    stationarity holds with x_1's dual on the row its sign selects (the pair's duals are
    unique only in their difference, which is Clarabel's)."""
    prob, x0 = ltv_case(_seed("grows", order))
    qp, xi, ui = build(prob, x0, np.random.default_rng(3), order=order, x0_mode="eq",
                       scale_rows=False, permute_rows=False)
    n = prob.n
    E = sp.csr_matrix(qp["A"])
    rows = E[:n]                                        # mpcqp.build: x_1 = x0 comes first
    G = sp.vstack([rows, -rows, sp.csr_matrix(qp["G"])], format="csc")
    h = np.concatenate([qp["b"][:n], -qp["b"][:n], qp["h"]])
    qp = dict(qp, A=sp.csc_matrix(E[n:]), b=qp["b"][n:], G=G, h=h)
    ref = clarabel(qp)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **TIGHT)
    assert sol.found
    scale = max(1.0, float(np.max(np.abs(ref.z))))
    assert np.max(np.abs(sol.x - ref.x)) <= 1e-6 * max(1.0, float(np.max(np.abs(ref.x))))
    assert np.all(sol.z >= 0)
    np.testing.assert_allclose(sol.z[:n] - sol.z[n:2 * n], ref.z[:n] - ref.z[n:2 * n],
                               atol=1e-5 * scale)
    assert np.max(np.abs(sol.z[2 * n:] - ref.z[2 * n:])) <= 1e-5 * scale
    st = sol.extras["structure"]
    assert st.residuals(sol.x, sol.y, sol.z, sol.z_box)[1] <= 1e-8 * scale


# ---------------------------------------------------------- an eliminated x_1

def _rank_deficient(rng, n):
    """A contracting rank n-1 matrix with no zero row or column, and its left null vector."""
    S = 0.9 * np.eye(n) + 0.3 * rng.standard_normal((n, n))
    U, sv, Vt = np.linalg.svd(S)
    S = S - sv[-1] * np.outer(U[:, -1], Vt[-1])
    return 0.95 * S / sv[0], U[:, -1]        # contracting: u = 0 keeps the boxes feasible


@pytest.mark.parametrize("time_varying", [False, True])
def test_eliminated_x1_outside_the_range_of_a_singular_a(time_varying):
    """c - f_2 outside the range of the reference block's (singular) A: x0 is the
    least-squares solution and f_1 = c - A_1 x0, so the first block is still exact (an LTI
    QP whose first block is off the range was refused before time-varying f was accepted)."""
    rng = np.random.default_rng(_seed("singular", time_varying))
    n, m, N = 4, 2, 9
    S, w = _rank_deficient(rng, n)
    if time_varying:
        # the reference block is the middle one of the blocks with an A: x_4 -> x_5 here
        prob, x0 = ltv_case(_seed("singular-ltv"), n=n, m=m, N=N, hs=0)
        A = np.array(prob.A)
        A[3] = S
        prob = tinympc.MPCProblem(A, prob.B, prob.Q, prob.R, N, Qf=prob.Qf, f=prob.f,
                                  x_min=-1.5, x_max=1.5, u_min=-0.3, u_max=0.3,
                                  x_ref=prob.x_ref)
    else:
        lti = random_problem(rng, n=n, m=m, N=N, halfspaces=False)
        prob = tinympc.MPCProblem(S, lti.B, lti.Q, lti.R, N, Qf=lti.Qf, f=lti.f, x_min=-3.0,
                                  x_max=3.0, u_min=-0.15, u_max=0.15, x_ref=lti.x_ref)
        x0 = rng.uniform(-1, 1, n)
    qp, xi, ui = build(prob, x0, np.random.default_rng(2), order="interleaved",
                       x0_mode="eliminated", scale_rows=False, permute_rows=False)
    if not time_varying:
        qp["b"][:n] += 0.2 * w          # the first block's c leaves the range of A
    st = detect(**qp)
    s = st._s
    A1 = s.chain.A[s.chain.k0]
    assert np.linalg.matrix_rank(A1, tol=1e-8) == n - 1
    p = st.problem
    assert p.f.ndim == 2 and np.max(np.abs(p.f[0] - p.f[1])) > 1e-3     # f_1 absorbs c
    np.testing.assert_allclose(p.A[0] if p.A.ndim == 3 else p.A, A1)
    assert p.A.ndim == (3 if time_varying else 2)
    assert_reproduces(st, qp, np.random.default_rng(4))
    sol = st.solve(**TIGHT)
    assert sol.status == "solved"
    assert_agrees(sol, clarabel(qp))


@pytest.mark.parametrize("order", ORDERS)
def test_eliminated_x1_mpc_steps_move_x0_alone(order):
    """A new initial state of an LTV QP with x_1 eliminated (only the first block's b moves)
    is a new virtual x0: the problem and the warm-started solver are kept, the answers are
    Clarabel's."""
    prob, x0 = ltv_case(_seed("steps", order), n=4, m=2, N=10, hs=1)
    base, xi, ui = build(prob, x0, np.random.default_rng(9), order=order, x0_mode="eliminated",
                         scale_rows=False, permute_rows=False)
    st = detect(**base)
    assert st.eliminated_x1 and st.problem.time_varying
    first = st.solve(**TIGHT)
    assert_agrees(first, clarabel(base))
    problem, solver = st.problem, st.solver(**TIGHT)
    rebuilt = []
    read = st._s.mpc_data
    st._s.mpc_data = lambda data: rebuilt.append(1) or read(data)
    for step in range(3):
        x0_new = feasible_x0(np.random.default_rng(step), prob, 0.3)
        qp = dict(base)
        qp["b"] = base["b"].copy()
        # the first block reads x_2 - B_1 u_1 = A_1 x0 + f_1 (mpcqp.build: its rows come first)
        # mpcqp.build, rows neither scaled nor shuffled: the first block x_2 - B_1 u_1 =
        # A_1 x0 + f_1 is rows 0..n-1
        qp["b"][:prob.n] = prob.A[0] @ x0_new + prob.f[0]
        st.update(q=qp["q"], h=qp["h"], b=qp["b"], lb=qp["lb"], ub=qp["ub"])
        assert st.problem is problem and st.solver(**TIGHT) is solver and not rebuilt
        sol = st.solve(**TIGHT)
        assert sol.status == "solved"
        assert_agrees(sol, clarabel(qp))


# ------------------------------------------------- what is not MPC stays refused

def _coupling(P, E, G, h, xi, ui):
    P[xi[2][0], xi[3][0]] = 0.05
    P[xi[3][0], xi[2][0]] = 0.05
    return P, E, G, h


def _constraint_coupling(P, E, G, h, xi, ui):
    row = sp.lil_matrix((1, P.shape[0]))
    row[0, xi[2][0]] = 1.0
    row[0, ui[2][0]] = 1.0
    return P, E, sp.vstack([G, row]).tolil(), np.r_[h, 10.0]


def _non_convex(P, E, G, h, xi, ui):
    P[xi[3][0], xi[3][0]] = -5.0
    return P, E, G, h


@pytest.mark.parametrize("rule,mutate,where", [
    ("cost-coupling", _coupling, ("x_3", "x_4")),
    ("constraint-coupling", _constraint_coupling, ("x_3", "u_3")),
    ("non-convex", _non_convex, ("negative eigenvalue",))])
def test_ltv_qp_that_is_not_mpc_is_refused_naming_the_rule(rule, mutate, where):
    prob, x0 = ltv_case(_seed("rules", rule), n=3, m=2, N=7, hs=0)
    qp, _, _ = build(prob, x0, np.random.default_rng(1), order="permuted", mutate=mutate)
    with pytest.raises(tinympc.NotMPCStructuredError) as info:
        qpsolvers.solve_qp(**qp, solver="tinympc")
    assert info.value.rule == rule
    for text in where:
        assert text in str(info.value)


# -------------------------------------------------------------- the measurement

def test_ltv_detection_bench_writes_its_table_into_the_doc(tmp_path):
    from tinympc.bench import ltv_detection as bench

    doc = tmp_path / "detection.md"
    doc.write_text(f"intro\n\n{bench.DOC_BEGIN}\nold\n{bench.DOC_END}\n\ntail\n")
    bench.QUICK_SIZES, saved = ((3, 1, 6),), bench.QUICK_SIZES
    try:
        assert bench.main(["--quick", "--repeat", "1", "--doc", str(doc)]) == 0
    finally:
        bench.QUICK_SIZES = saved
    text = doc.read_text()
    assert text.startswith("intro") and text.rstrip().endswith("tail") and "old" not in text
    assert "| 3 | 1 | 6 | rows |" in text and "| 3 | 1 | 6 | eliminated |" in text
    assert "ltv_detection --doc" in text
    # the QPs it times are read as what they are (measure raises otherwise)
    row = bench.measure(3, 1, 6, "eliminated", repeat=1)
    for k in ("lti", "ltv", "ltvw"):
        assert row[f"{k}_first"] >= row[f"{k}_detect"] > 0
