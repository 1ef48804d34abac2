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
from tinympc.structure.chain import peel_layers as _PEEL_LAYERS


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


def _record_calls(monkeypatch, module, name, log):
    original = getattr(module, name)

    def recorded(*args, **kwargs):
        out = original(*args, **kwargs)
        log.append((args, kwargs, out))
        return out
    monkeypatch.setattr(module, name, recorded)


@pytest.mark.parametrize("varying", [False, True], ids=["lti", "ltv"])
@pytest.mark.parametrize("x0_mode", X0_MODES)
@pytest.mark.parametrize("order", ORDERS)
def test_compiled_peel_and_reading_at_once_equal_the_layer_by_layer_ones(
        monkeypatch, order, x0_mode, varying):
    # the peel from breadth-first distances and the reading of agreeing blocks all at once
    # give exactly the blocks, numbering and A_k, B_k of the layer-by-layer, block-by-block
    # reading (chain.peel_layers; read_chain without the agreeing run)
    from tinympc.structure import chain, detector

    rng = np.random.default_rng(zlib.crc32(f"peel-{order}-{x0_mode}-{varying}".encode()))
    n, m, N = 3, 2, 7
    prob = random_problem(rng, n=n, m=m, N=N)
    mutate = time_varying(rng, n, m, N)[3] if varying else None
    qp, _, _ = build(prob, rng.uniform(-1, 1, n), rng, order=order, x0_mode=x0_mode,
                     mutate=mutate)
    peels, reads = [], []
    _record_calls(monkeypatch, detector, "peel", peels)
    _record_calls(monkeypatch, detector, "read_chain", reads)
    Structure(QPData(**qp))
    assert peels and reads
    for args, kwargs, blocks in peels:
        slow = chain.peel_layers(*args, **kwargs)
        assert len(slow) == len(blocks)
        for a, b in zip(slow, blocks):
            np.testing.assert_array_equal(a, b)
    monkeypatch.setattr(chain._Reader, "agreeing_run", lambda self, k0: (k0, k0))
    for args, kwargs, fast in reads:
        slow = chain.read_chain(*args, **kwargs)
        for a, b in zip(slow.states + slow.inputs, fast.states + fast.inputs):
            assert (a is None and b is None) or np.array_equal(a, b)
        np.testing.assert_array_equal(slow.A, fast.A)
        np.testing.assert_array_equal(slow.B, fast.B)
        assert slow.variation == fast.variation


def test_a_short_block_is_peeled_layer_by_layer(monkeypatch):
    # x_2,1 = c_1 is a single-variable row (an eliminated x_1, no input on it): the block of
    # x_1 -> x_2 has one dynamics row for two states, which the layer-by-layer peel completes
    # with that row; the peel hands such a chain to it
    from tinympc.structure import chain

    # variables x_3 (0, 1), x_2 (2, 3), u_2 (4), u_1 (5)
    E = sp_csr([[1, 0, -0.9, -0.1, -1.0, 0], [0, 1, -0.2, -0.8, -0.5, 0],
                [0, 0, 1, 0, 0, -1], [0, 0, 0, 1, 0, 0]])
    multi = np.diff(E.indptr) >= 2
    single = {3: [3]}
    calls = []
    monkeypatch.setattr(chain, "peel_layers", lambda *a: calls.append(a) or _PEEL_LAYERS(*a))
    got = chain.peel(E, E.tocsc(), multi, single, np.array([0, 1]), 2)
    assert len(calls) == 1
    assert [b.tolist() for b in got] == [[0, 1], [2, 3]]


def sp_csr(rows):
    import scipy.sparse as sp
    return sp.csr_matrix(np.array(rows, dtype=float))
