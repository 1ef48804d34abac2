"""Detection rules: QPs that are not MPC-structured get NotMPCStructuredError naming the rule;
property-based tests recover A, B, Q, R exactly under random permutations and scalings."""

import os
import pathlib

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import tinympc
from tinympc.structure import detect

from mpcqp import ORDERS, X0_MODES, build, random_problem

qpsolvers = pytest.importorskip("qpsolvers")

# ../shared/mpc_qpbenchmark beside the repository (MPC_QPBENCHMARK overrides, for worktrees)
SHARED = pathlib.Path(os.environ.get("MPC_QPBENCHMARK", pathlib.Path(__file__).resolve().parents[1]
                                     / ".." / "shared" / "mpc_qpbenchmark"))


# ------------------------------------------------------------ mutations (not MPC)

def time_varying(P, E, G, h, xi, ui):
    n = xi.shape[1]
    k = 2                                   # block defining x_4 from x_3
    row = k * n + n
    cols = E.rows[row]
    j = [c for c in cols if c in set(xi[k].tolist())][0]
    E[row, j] = E[row, j] * 1.5 + 0.1
    return P, E, G, h


def cost_two_stages(P, E, G, h, xi, ui):
    P[xi[2][0], xi[3][0]] = 0.05
    P[xi[3][0], xi[2][0]] = 0.05
    return P, E, G, h


def cost_state_input(P, E, G, h, xi, ui):
    P[xi[2][0], ui[2][0]] = 0.05
    P[ui[2][0], xi[2][0]] = 0.05
    return P, E, G, h


def constraint_two_stages(P, E, G, h, xi, ui):
    row = sp.lil_matrix((1, P.shape[0]))
    row[0, xi[2][0]] = 1.0
    row[0, xi[3][0]] = 1.0
    return P, E, sp.vstack([G, row]).tolil(), np.r_[h, 10.0]


def constraint_state_input(P, E, G, h, xi, ui):
    row = sp.lil_matrix((1, P.shape[0]))
    row[0, xi[2][0]] = 1.0
    row[0, ui[2][0]] = 1.0
    return P, E, sp.vstack([G, row]).tolil(), np.r_[h, 10.0]


def time_varying_cost(P, E, G, h, xi, ui):
    P[xi[2][0], xi[2][0]] = P[xi[2][0], xi[2][0]] + 1.0
    return P, E, G, h


def non_convex(P, E, G, h, xi, ui):
    for k in range(1, xi.shape[0] - 1):
        P[xi[k][0], xi[k][0]] = -1.0
    return P, E, G, h


MUTATIONS = {
    "cost-coupling": cost_two_stages,
    "cost-coupling/state-input": cost_state_input,
    "constraint-coupling": constraint_two_stages,
    "constraint-coupling/state-input": constraint_state_input,
    "non-convex": non_convex,
}

# still MPC: time-varying data (read into a time-varying MPCProblem)
TIME_VARYING = {"time-varying/dynamics": time_varying, "time-varying/cost": time_varying_cost}


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("name", sorted(MUTATIONS))
def test_each_rule_is_named(name, order):
    rng = np.random.default_rng(len(name) + 7 * len(order))
    prob = random_problem(rng, n=3, m=2, N=6)
    x0 = rng.uniform(-1, 1, prob.n)
    qp, _, _ = build(prob, x0, rng, order=order, x0_mode="eq", mutate=MUTATIONS[name])
    with pytest.raises(tinympc.NotMPCStructuredError) as info:
        detect(**qp)
    rule = name.split("/")[0]
    assert info.value.rule == rule
    assert isinstance(info.value, ValueError)
    assert f"({rule})" in str(info.value)
    if "state-input" in name:
        assert "x_3" in str(info.value) and "u_3" in str(info.value)
    elif rule in ("cost-coupling", "constraint-coupling"):
        assert "x_3" in str(info.value) and "x_4" in str(info.value)


def _assert_is_the_qp(st, qp, rng):
    """Rollouts of the detected problem satisfy the QP's equality rows, and the QP's and the
    MPC objectives differ by one constant (x_1's terms)."""
    p, s = st.problem, st._s
    A, P = sp.csr_matrix(qp["A"]), sp.csr_matrix(qp["P"])
    offsets = []
    for _ in range(2):
        u = rng.uniform(-1, 1, (p.N - 1, p.m))
        x = p.rollout(st.x0, u)
        v = s.primal(x, u)
        assert np.max(np.abs(A @ v - qp["b"])) <= 1e-9 * max(1.0, np.max(np.abs(v)))
        offsets.append(0.5 * v @ (P @ v) + qp["q"] @ v - p.objective(x, u))
    assert offsets[0] == pytest.approx(offsets[1], rel=1e-9, abs=1e-9)


def test_time_varying_affine_term_is_read_per_stage():
    rng = np.random.default_rng(2)
    prob = random_problem(rng, n=3, m=2, N=6)
    base = tinympc.to_qp(prob, np.zeros(3))
    b = base.b.copy()
    b[3 * 3] += 0.5                         # f differs at one stage (rows 9..11 define x_4)
    st = detect(base.P, base.q, base.G, base.h, base.A, b, base.lb, base.ub)
    p = st.problem
    assert p.f.shape == (5, 3) and p.A.shape == (3, 3)     # only f is per stage
    changed = np.flatnonzero(np.max(np.abs(p.f - p.f[0]), axis=1) > 0.1)
    assert changed.tolist() == [2]          # the transition x_3 -> x_4
    np.testing.assert_allclose(np.abs(p.f[2] - p.f[0]).max(), 0.5, rtol=1e-12)


def test_free_initial_state():
    rng = np.random.default_rng(4)
    prob = random_problem(rng, n=3, m=2, N=6)
    base = tinympc.to_qp(prob, np.zeros(3))
    A, b = base.A.tocsr()[3:], base.b[3:]        # drop x_1 = x0: nothing fixes the initial state
    with pytest.raises(tinympc.NotMPCStructuredError) as info:
        detect(base.P, base.q, base.G, base.h, A, b, base.lb, base.ub)
    assert info.value.rule == "initial-state"


def test_no_equality_rows():
    P = np.eye(4)
    with pytest.raises(tinympc.NotMPCStructuredError) as info:
        detect(P, np.ones(4), np.ones((1, 4)), np.ones(1))
    assert info.value.rule == "no-dynamics"


def test_bad_input_is_a_data_error():
    with pytest.raises(tinympc.DataError) as info:
        detect(np.eye(3), np.ones(2))
    assert info.value.argument == "q"
    with pytest.raises(tinympc.DataError) as info:
        detect(np.eye(3), np.ones(3), A=np.ones((1, 3)), b=np.array([np.nan]))
    assert info.value.argument == "b"


@pytest.mark.parametrize("name", ["get_qpsut01", "get_qpsut02", "get_qpsut03", "get_qpsut04",
                                  "get_qpsut05", "get_qptest", "get_qpgurdu", "get_qpgurabs",
                                  "get_qpgureq"])
def test_qpsolvers_test_problems_are_not_mpc(name):
    import qpsolvers.problems

    problem, _ = getattr(qpsolvers.problems, name)()
    with pytest.raises(tinympc.NotMPCStructuredError) as info:
        qpsolvers.solve_problem(problem, solver="tinympc")
    assert info.value.rule in ("no-dynamics", "too-few-stages", "chain")


# ------------------------------------------------------------------- properties

@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 4), m=st.integers(1, 3),
       N=st.integers(3, 7), order=st.sampled_from(ORDERS), x0_mode=st.sampled_from(X0_MODES),
       mutation=st.sampled_from([None, None, None] + sorted(MUTATIONS) + sorted(TIME_VARYING)))
def test_property_recovers_dynamics_and_weights_or_rejects(seed, n, m, N, order, x0_mode,
                                                          mutation):
    rng = np.random.default_rng(seed)
    prob = random_problem(rng, n=n, m=m, N=N, halfspaces=(n >= 2))
    x0 = rng.uniform(-1, 1, n)
    if mutation is not None and N < 5:
        mutation = None       # the mutations edit stages 3 and 4
    if x0_mode == "eliminated" and N == 3 and n == 1:
        # x_2 - B u_1 = c and one more block: terminal state and input are both single-row
        # variables of the last block, with no middle block to learn A from (documented limit)
        x0_mode = "eq"
    mutate = {**MUTATIONS, **TIME_VARYING}[mutation] if mutation else None
    qp, xi, ui = build(prob, x0, rng, order=order, x0_mode=x0_mode, mutate=mutate)
    if mutation is None:
        stc = detect(**qp)
        # detected state i is true state px[i] (the same permutation at every stage)
        px = np.array([list(xi[1]).index(v) for v in stc.x_index[1]])
        pu = np.array([list(ui[0]).index(v) for v in stc.u_index[0]])
        for k in range(1, N):
            assert np.array_equal(stc.x_index[k], xi[k][px])
        for k in range(N - 1):
            assert np.array_equal(stc.u_index[k], ui[k][pu])
        p = stc.problem
        scale = max(1.0, np.max(np.abs(prob.A)), np.max(np.abs(prob.B)))
        assert np.max(np.abs(p.A - prob.A[np.ix_(px, px)])) <= 1e-10 * scale
        assert np.max(np.abs(p.B - prob.B[np.ix_(px, pu)])) <= 1e-10 * scale
        assert np.max(np.abs(p.Q - prob.Q[np.ix_(px, px)])) <= 1e-10 * max(1.0, np.max(prob.Q))
        assert np.max(np.abs(p.R - prob.R[np.ix_(pu, pu)])) <= 1e-10 * max(1.0, np.max(prob.R))
        assert np.max(np.abs(p.Qf - prob.Qf[np.ix_(px, px)])) <= 1e-10 * max(1.0, np.max(prob.Qf))
        if x0_mode != "eliminated":
            assert np.max(np.abs(stc.x0 - x0[px])) <= 1e-12
        else:
            assert np.max(np.abs(stc.x0 - x0[px])) <= 1e-8
    elif mutation in TIME_VARYING:
        stc = detect(**qp)
        assert stc.problem.time_varying
        _assert_is_the_qp(stc, qp, rng)
    else:
        with pytest.raises(tinympc.NotMPCStructuredError) as info:
            detect(**qp)
        assert info.value.rule == mutation.split("/")[0]


# ----------------------------------------------------------- external problems

def _load(name):
    path = SHARED / f"{name}.npz"
    if not path.exists():
        pytest.skip(f"external MPC problems not found at {SHARED.resolve()} (expected "
                    "../shared/mpc_qpbenchmark beside the repository)")
    return qpsolvers.Problem.load(str(path))


@pytest.mark.parametrize("name,eps", [("QUADCMPC3", 1e-5), ("QUADCMPC4", 1e-6)])
def test_quadruped_mpc_is_detected_and_solved(name, eps):
    problem = _load(name)
    problem = qpsolvers.Problem(*(sp.csc_matrix(M) if M is not None and getattr(M, "ndim", 0) == 2
                                  else M for M in problem.unpack()))
    structure = detect(*problem.unpack())
    assert (structure.N, structure.n, structure.m) == (17, 12, 12)
    assert structure.eliminated_x1
    # rho = 0.01: the problem is degenerate (R = 0, objective 0); from rho = 1 the adaptive
    # rho rule of the engine does not move and ADMM crawls (see docs/detection.md)
    sol = qpsolvers.solve_problem(problem, solver="tinympc", eps_abs=eps, eps_rel=eps,
                                  max_iter=5000, rho=0.01)
    ref = qpsolvers.solve_problem(problem, solver="clarabel")
    assert sol.found and ref.found
    assert abs(sol.obj - ref.obj) <= 1e-4
    assert sol.primal_residual() <= 1e-4
    assert sol.dual_residual() <= 1e-3


@pytest.mark.parametrize("name", ["LIPMWALK0", "WHLIPBAL0"])
def test_condensed_mpc_gets_the_clear_error(name):
    problem = _load(name)
    with pytest.raises(tinympc.NotMPCStructuredError) as info:
        qpsolvers.solve_problem(problem, solver="tinympc")
    assert info.value.rule == "no-dynamics"
    assert "condensed" in str(info.value)


# --------------------------------------------------- messages in the user's terms

def _changed_transition(k):
    """Change A in the transition x_{k+1} -> x_{k+2} (the rows defining x_{k+2})."""
    def mutate(P, E, G, h, xi, ui):
        n = xi.shape[1]
        row = k * n + n
        j = [c for c in E.rows[row] if c in set(xi[k].tolist())][0]
        E[row, j] = E[row, j] * 1.5 + 0.1
        return P, E, G, h
    return mutate


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("x0_mode", ["eq", "box", "eliminated"])
@pytest.mark.parametrize("k", [0, 2, 6])
def test_one_changed_transition_is_read_as_its_own_a(k, x0_mode, order):
    """A changed A in the transition x_{k+1} -> x_{k+2} (one entry) is that stage's A_k; the
    other stages keep the time-invariant A (and B, f, Q, R stay single arrays)."""
    rng = np.random.default_rng(5)
    prob = random_problem(rng, n=3, m=2, N=8)
    x0 = rng.uniform(-1, 1, prob.n)
    qp, _, _ = build(prob, x0, rng, order=order, x0_mode=x0_mode, mutate=_changed_transition(k))
    st = detect(**qp)
    p = st.problem
    if k == 0 and x0_mode == "eliminated":
        # the QP has no A_1 to change: the changed entry multiplied x0, a constant
        assert not p.time_varying
    else:
        assert p.A.shape == (7, 3, 3) and p.B.ndim == 2 and p.Q.ndim == 2 and p.R.ndim == 2
        changed = np.flatnonzero(np.max(np.abs(p.A - p.A[4]), axis=(1, 2)) > 1e-6)
        assert changed.tolist() == [k]
    _assert_is_the_qp(st, qp, rng)


def test_time_varying_cost_is_read_per_stage():
    rng = np.random.default_rng(8)
    prob = random_problem(rng, n=3, m=2, N=6)
    x0 = rng.uniform(-1, 1, prob.n)
    qp, _, _ = build(prob, x0, rng, order="states_first", x0_mode="eq", mutate=time_varying_cost)
    p = detect(**qp).problem
    assert p.Q.shape == (5, 3, 3) and p.A.ndim == 2
    changed = np.flatnonzero(np.max(np.abs(p.Q - p.Q[1]), axis=(1, 2)) > 1e-6)
    assert changed.tolist() == [2]          # the state weight of x_3


@pytest.mark.parametrize("m, seed", [(3, 1), (3, 5), (2, 5)])
@pytest.mark.parametrize("x0_mode", ["eq", "box", "eliminated"])
def test_time_varying_single_state_reads_the_terminal_state_the_cost_separates(m, seed, x0_mode):
    """n = 1 with time-varying dynamics: x_N and every input of the last block appear in its
    row alone, and the dynamics no longer tell them apart; the reading whose stages the
    (dense) input weight does not couple is taken (these cases were refused as
    cost-coupling, found by the property test)."""
    rng = np.random.default_rng(seed)
    prob = random_problem(rng, n=1, m=m, N=5, halfspaces=False)
    x0 = rng.uniform(-1, 1, 1)
    qp, xi, ui = build(prob, x0, rng, order="states_first", x0_mode=x0_mode,
                       mutate=time_varying)
    stc = detect(**qp)
    assert stc.problem.time_varying
    assert set(stc.x_index[-1].tolist()) == set(xi[-1].tolist())
    assert set(stc.u_index[-1].tolist()) == set(ui[-1].tolist())
    _assert_is_the_qp(stc, qp, rng)
