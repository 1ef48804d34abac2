"""Exact projection onto a box intersected with halfspaces, against a QP solver."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tinympc.sets import StageSets, project_box_halfspaces


def _projection_reference(v, lo, hi, G, h):
    """The projection QP solved by Clarabel, with only the finite bounds as rows."""
    import qpsolvers
    n = v.size
    I = np.eye(n)
    rows = [G[np.isfinite(h)], I[np.isfinite(hi)], -I[np.isfinite(lo)]]
    rhs = [h[np.isfinite(h)], hi[np.isfinite(hi)], -lo[np.isfinite(lo)]]
    Gall, hall = np.vstack(rows), np.concatenate(rhs)
    if Gall.shape[0] == 0:
        return v.copy()
    ref = qpsolvers.solve_qp(np.eye(n), -v, Gall, hall, solver="clarabel",
                             tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    if ref is None:        # Clarabel at its iteration limit (seen at seed=6000, n=6, p=3):
        ref = qpsolvers.solve_qp(np.eye(n), -v, Gall, hall, solver="daqp")    # an exact one
    return ref


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 10**6), n=st.integers(1, 8), p=st.integers(0, 4),
       unbounded=st.booleans())
def test_projection_matches_qp(seed, n, p, unbounded):
    rng = np.random.default_rng(seed)
    lo = -rng.uniform(0.2, 2.0, n)
    hi = rng.uniform(0.2, 2.0, n)
    if unbounded:
        lo[rng.random(n) < 0.5] = -np.inf
        hi[rng.random(n) < 0.5] = np.inf
    G = rng.standard_normal((p, n))
    h = rng.uniform(0.0, 0.5, p)   # the origin is feasible, so the set is non-empty
    v = 3.0 * rng.standard_normal(n)
    z, nu = project_box_halfspaces(v, lo, hi, G, h)
    # Optimality certificate: z = clip(v - G' nu), nu >= 0, G z <= h, complementarity.
    assert np.all(nu >= 0)
    assert np.allclose(np.clip(v - G.T @ nu, lo, hi), z, atol=1e-12)
    gap = G @ z - h
    assert np.all(gap <= 1e-9)
    assert np.all(np.abs(gap[nu > 0]) <= 1e-9)
    # And the same point as an interior-point solver's.
    ref = _projection_reference(v, lo, hi, G, h)
    assert ref is not None
    assert np.max(np.abs(z - ref)) < 1e-5 * max(1.0, np.max(np.abs(ref)))


def test_single_halfspace_projection_is_exact():
    v = np.array([2.0, 2.0, -3.0])
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    G, h = np.array([[1.0, 1.0, 0.0]]), np.array([0.5])
    z, nu = project_box_halfspaces(v, lo, hi, G, h)
    np.testing.assert_allclose(z, [0.25, 0.25, -1.0], atol=1e-15)
    assert nu[0] == pytest.approx(1.75, abs=1e-15)


def test_stage_sets_violation_and_unused_rows():
    G = np.array([[[1.0, 0.0], [0.0, 1.0]]] * 3)
    h = np.array([[1.0, np.inf], [np.inf, np.inf], [0.0, 0.0]])
    s = StageSets("x", 3, 2, lower=-2.0, upper=2.0, halfspaces=(G, h))
    assert s.violation(0, np.array([1.5, 10.0])) == pytest.approx(8.0)  # box dominates
    assert s.violation(1, np.array([1.5, 1.5])) == 0.0
    assert s.violation(2, np.array([0.5, -0.5])) == pytest.approx(0.5)
    z, nu = s.project(1, np.array([3.0, -3.0]))
    np.testing.assert_allclose(z, [2.0, -2.0])
    np.testing.assert_allclose(nu, [0.0, 0.0])


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), d=st.integers(1, 6), p=st.integers(2, 5),
       K=st.integers(1, 6))
def test_a_stage_set_is_refused_exactly_when_it_is_empty(seed, d, p, K):
    """Random rows through random offsets, checked against an LP: nonempty sets are taken
    (also by the NumPy projection when the C core is not there), empty ones refused with the
    stage named."""
    import sys
    from scipy.optimize import linprog
    from tinympc import DataError
    from tinympc import sets as S

    rng = np.random.default_rng(seed)
    lo = np.where(rng.random((K, d)) < 0.3, -np.inf, -rng.uniform(0.1, 2.0, (K, d)))
    hi = np.where(rng.random((K, d)) < 0.3, np.inf, rng.uniform(0.1, 2.0, (K, d)))
    G = rng.standard_normal((K, p, d))
    h = rng.standard_normal((K, p)) - 0.3
    h[rng.random((K, p)) < 0.2] = np.inf
    empty = []
    for k in range(K):
        rows = np.isfinite(h[k])
        if not rows.any():
            empty.append(False)
            continue
        res = linprog(np.zeros(d), A_ub=G[k][rows], b_ub=h[k][rows],
                      bounds=np.column_stack([lo[k], hi[k]]), method="highs")
        empty.append(res.status == 2)
    for core in (True, False):
        saved = sys.modules.get("tinympc._core")
        if not core:
            sys.modules["tinympc._core"] = None          # import fails: the NumPy projection
        try:
            if any(empty):
                with pytest.raises(DataError) as info:
                    StageSets("x", K, d, lo, hi, (G, h))
                # the first empty stage, or a single row missing the box before it
                first = empty.index(True)
                msg = str(info.value)
                assert msg.startswith("x_halfspaces: row")
                assert f"at x_{first + 1} " in msg or "does not meet the box" in msg
            else:
                StageSets("x", K, d, lo, hi, (G, h))
        finally:
            if saved is not None:
                sys.modules["tinympc._core"] = saved
            else:
                sys.modules.pop("tinympc._core", None)


def test_stage_projections_of_the_core_and_numpy_agree():
    from tinympc import sets as S
    rng = np.random.default_rng(5)
    K, p, d = 8, 3, 4
    lo, hi = -np.ones((K, d)), np.ones((K, d))
    G, h = rng.standard_normal((K, p, d)), rng.uniform(0.0, 0.5, (K, p))
    V = 3 * rng.standard_normal((K, d))
    Z = S._project_stages(lo, hi, G, h, V)
    for k in range(K):
        np.testing.assert_allclose(Z[k], project_box_halfspaces(V[k], lo[k], hi[k], G[k], h[k])[0],
                                   atol=1e-12)


@pytest.mark.parametrize("engine", ["c", "numpy"])
@pytest.mark.parametrize("max_iter, polishing", [(1, True), (4, True), (2000, False)])
def test_rows_of_very_different_norms_are_met_by_the_returned_input(engine, max_iter, polishing):
    """Input rows of norms 3e-3 .. 7e2 in one set: the projection's stop test measured each
    gap in the row's units against the largest |h| (1e4), so the row of norm 3e-3 was missed
    by 1e-8 (2e-7 of |g||u|) on every status. Each gap is now a distance (over |g_i|)."""
    import tinympc

    rng = np.random.default_rng(8)
    n, m, N = int(rng.integers(2, 13)), int(rng.integers(2, 5)), int(rng.integers(5, 31))
    A = rng.standard_normal((n, n))
    A = A / np.max(np.abs(np.linalg.eigvals(A))) * rng.uniform(0.95, 1.02)
    B = rng.standard_normal((n, m))
    xs = 10 ** rng.uniform(-3, 3)
    p = int(rng.integers(1, 5))
    G = rng.standard_normal((p, m)) * 10 ** rng.uniform(-4, 4, (p, 1))
    h = np.abs(rng.standard_normal(p)) * np.linalg.norm(G, axis=1) * xs * 0.05
    Q, R = np.diag(10 ** rng.uniform(-2, 4, n)), np.diag(10 ** rng.uniform(-3, 1, m))
    umax = xs * rng.uniform(0.1, 1, m)
    norms = np.linalg.norm(G, axis=1)
    assert norms.max() / norms.min() > 1e5
    prob = tinympc.MPCProblem(A, B, Q, R, N=N, u_min=-umax, u_max=umax, u_halfspaces=(G, h))
    solver = tinympc.TinyMPC(prob, engine=engine, max_iter=max_iter, polishing=polishing)
    x = rng.standard_normal(n) * xs * 10
    for _ in range(5):
        sol = solver.solve(x)
        gap = (sol.u @ G.T - h) / (norms * np.maximum(1.0, np.abs(sol.u).max(axis=1))[:, None])
        assert gap.max() <= 1e-9, (sol.status, gap.max())
        x = A @ x + B @ sol.u[0]
