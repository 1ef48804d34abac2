"""The stage graph reads every stage's data: per-stage A_k, B_k, f_k, Q_k, R_k of a
time-varying QP are read exactly (in any order, scaled, every x0 form) into a time-varying
MPC problem (per-stage arrays only for what differs)."""

import zlib

import numpy as np
import pytest

import tinympc
from tinympc.structure.detector import Structure
from tinympc.structure.qpdata import QPData

from mpcqp import ORDERS, X0_MODES, build, random_problem


def time_varying(rng, n, m, N, dynamics=True, cost=True):
    """Per-stage A_k, B_k (N-1 of each), Q_k (stages 2..N-1) and a mutation writing them into
    the QP of :func:`mpcqp.build` (rows of E: x_1 = x0, then x_{k+1} - A_k x_k - B_k u_k = f)."""
    A = np.array([np.eye(n) * 0.9 + 0.2 * rng.standard_normal((n, n)) for _ in range(N - 1)])
    B = np.array([rng.standard_normal((n, m)) for _ in range(N - 1)])
    L = rng.standard_normal((N, n, n))
    Q = L @ np.transpose(L, (0, 2, 1)) / n + 0.1 * np.eye(n)

    def mutate(P, E, G, h, xi, ui):
        for k in range(N - 1):
            for i in range(n):
                row = n + k * n + i
                if dynamics:
                    for j in range(n):
                        E[row, xi[k][j]] = -A[k, i, j]
                    for j in range(m):
                        E[row, ui[k][j]] = -B[k, i, j]
        for k in range(1, N - 1):
            if cost:
                for i in range(n):
                    for j in range(n):
                        P[xi[k][i], xi[k][j]] = Q[k, i, j]
        return P, E, G, h

    return A, B, Q, mutate


def detected_order(index, true_index):
    """Position in the generating problem of each detected variable, per stage."""
    return np.array([[list(t).index(v) for v in row] for row, t in zip(index, true_index)])


@pytest.mark.parametrize("x0_mode", X0_MODES)
@pytest.mark.parametrize("order", ORDERS)
def test_per_stage_dynamics_and_weights_are_read(order, x0_mode):
    rng = np.random.default_rng(zlib.crc32(f"ltv-{order}-{x0_mode}".encode()))
    n, m, N = 3, 2, 6
    prob = random_problem(rng, n=n, m=m, N=N)
    A, B, Q, mutate = time_varying(rng, n, m, N)
    x0 = rng.uniform(-1, 1, n)
    qp, xi, ui = build(prob, x0, rng, order=order, x0_mode=x0_mode, mutate=mutate)
    st = Structure(QPData(**qp))
    assert (st.N, st.n, st.m) == (N, n, m)
    first = 1 if x0_mode == "eliminated" else 0
    px = detected_order(st.x_index[first:], xi[first:])
    pu = detected_order(st.u_index, ui)
    for k in range(N - 1):
        if k >= first:
            np.testing.assert_allclose(st.chain.A[k], A[k][np.ix_(px[k + 1 - first],
                                                                  px[k - first])], atol=1e-10)
        np.testing.assert_allclose(st.chain.B[k], B[k][np.ix_(px[k + 1 - first], pu[k])],
                                   atol=1e-10)
    if first:
        assert np.all(np.isnan(st.chain.A[0]))
    for k in range(1, N - 1):
        np.testing.assert_allclose(st.Q[k], Q[k][np.ix_(px[k - first], px[k - first])],
                                   atol=1e-10)
    np.testing.assert_allclose(st.Q[N - 1], prob.Qf[np.ix_(px[-1], px[-1])], atol=1e-10)
    for k in range(N - 1):
        np.testing.assert_allclose(st.R[k], prob.R[np.ix_(pu[k], pu[k])], atol=1e-10)
    f, _ = st.affine(QPData(**qp))
    for k in range(len(f)):
        np.testing.assert_allclose(f[k], prob.f[px[k + 1]], atol=1e-10)
    # the per-stage model data, in the shapes of a time-varying MPCProblem
    stages = st.stages(f)
    assert stages["A"].shape == (N - 1, n, n) and stages["B"].shape == (N - 1, n, m)
    assert stages["Q"].shape == (N - 1, n, n) and stages["R"].shape == (N - 1, m, m)
    assert stages["f"].shape == (N - 1 - first, n) and stages["Qf"].shape == (n, n)
    np.testing.assert_allclose(stages["Q"][2], Q[2][np.ix_(px[2 - first], px[2 - first])],
                               atol=1e-10)
    # the time-varying MPCProblem holds them per stage (x_1's weight is Q_2's, an eliminated
    # x_1's A_1 the reference block's)
    p = tinympc.structure.detect(**qp).problem
    assert p.time_varying and p.A.shape == (N - 1, n, n) and p.B.shape == (N - 1, n, m)
    for k in range(first, N - 1):
        np.testing.assert_allclose(p.A[k], st.chain.A[k], atol=1e-12)
    np.testing.assert_allclose(p.B, st.chain.B, atol=1e-12)
    np.testing.assert_allclose(p.Q[1:], stages["Q"][1:], atol=1e-12)
    np.testing.assert_allclose(p.Q[0], stages["Q"][1], atol=1e-12)
    # (f, R: one array when they agree at every stage in the detected numbering, which
    # follows B_k's columns for the inputs: per stage otherwise)
    np.testing.assert_allclose(np.broadcast_to(p.f, (N - 1, n))[first:], f, atol=1e-12)
    np.testing.assert_allclose(np.broadcast_to(p.R, (N - 1, m, m)), st.R, atol=1e-12)
    if first:
        np.testing.assert_allclose(p.A[0], st.chain.A[st.chain.k0], atol=1e-12)


@pytest.mark.parametrize("order", ORDERS)
def test_per_stage_state_weights_are_read_into_a_per_stage_q(order):
    rng = np.random.default_rng(zlib.crc32(f"ltv-cost-{order}".encode()))
    n, m, N = 3, 2, 6
    prob = random_problem(rng, n=n, m=m, N=N)
    _, _, Q, mutate = time_varying(rng, n, m, N, dynamics=False)
    x0 = rng.uniform(-1, 1, n)
    qp, xi, ui = build(prob, x0, rng, order=order, x0_mode="eq", mutate=mutate)
    st = Structure(QPData(**qp))
    px = detected_order(st.x_index, xi)
    assert np.all(px == px[1])               # time-invariant dynamics: one state order
    assert st.chain.variation is None
    np.testing.assert_allclose(st.chain.A[2], prob.A[np.ix_(px[1], px[1])], atol=1e-10)
    for k in range(1, N - 1):
        np.testing.assert_allclose(st.Q[k], Q[k][np.ix_(px[1], px[1])], atol=1e-10)
    # only Q varies: A, B, f, R stay single arrays
    p = tinympc.structure.detect(**qp).problem
    assert p.Q.shape == (N - 1, n, n)
    assert (p.A.shape, p.B.shape, p.f.shape, p.R.shape) == ((n, n), (n, m), (n,), (m, m))
    for k in range(1, N - 1):
        np.testing.assert_allclose(p.Q[k], Q[k][np.ix_(px[1], px[1])], atol=1e-10)
