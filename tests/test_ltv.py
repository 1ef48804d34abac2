"""Time-varying (LTV) problems: A_k, B_k, f_k, Q_k, R_k per stage, in both engines."""

import os

import numpy as np
import pytest

import tinympc
from problems import (assert_caches_equal, clarabel_reference, feasible_x0, random_psd,
                      random_system, rel_err)
from tinympc.cache import build_caches
from tinympc.problem import lqr_cost_to_go

TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=20000)


def ltv_data(rng, n, m, N, spread=0.3):
    """Per-stage A_k, B_k (a random system whose dynamics drift along the horizon), f_k,
    Q_k, R_k."""
    A0, B0 = random_system(rng, n, m)
    A = np.array([A0 + spread * 0.1 * rng.standard_normal((n, n)) for _ in range(N - 1)])
    B = np.array([B0 * (1.0 + spread * np.sin(k)) for k in range(N - 1)])
    f = 0.02 * rng.standard_normal((N - 1, n))
    Q = np.array([random_psd(rng, n) for _ in range(N - 1)])
    R = np.array([random_psd(rng, m) for _ in range(N - 1)])
    return A, B, f, Q, R


def ltv_problem(rng, n, m, N, halfspaces=0, Qf="dense"):
    A, B, f, Q, R = ltv_data(rng, n, m, N)
    x_ref = 2.0 * rng.standard_normal(n)
    kw = dict(u_min=-0.3, u_max=0.3, x_min=-1.5, x_max=1.5, f=f, x_ref=x_ref,
              u_ref=0.1 * rng.standard_normal(m))
    if halfspaces:
        # Rows facing the reference, so that they hold the trajectory back.
        G = x_ref / np.linalg.norm(x_ref) + 0.5 * rng.standard_normal((halfspaces, n))
        G /= np.linalg.norm(G, axis=1, keepdims=True)
        kw["x_halfspaces"] = (G, np.full(halfspaces, 0.05))
    return tinympc.MPCProblem(A, B, Q, R, N, Qf=5.0 * random_psd(rng, n) if Qf == "dense" else None,
                              **kw)


def _active_case(seed, n, m, N, hs):
    rng = np.random.default_rng(seed)
    prob = ltv_problem(rng, n, m, N, halfspaces=hs)
    x0 = feasible_x0(rng, prob, 0.3)
    return prob, x0


@pytest.mark.parametrize("n,m,N,hs", [(4, 2, 12, 0), (6, 3, 15, 2), (12, 4, 20, 2)])
@pytest.mark.parametrize("polishing", [True, False])
def test_ltv_matches_clarabel_with_active_constraints(engine, n, m, N, hs, polishing):
    prob, x0 = _active_case(100 * n + N, n, m, N, hs)
    assert prob.time_varying
    status, x_ref, u_ref, obj_ref, _ = clarabel_reference(prob, x0, tol=1e-12)
    assert status == "solved"
    # The input bounds (and the halfspaces, where present) are really active.
    assert np.sum(np.isclose(np.abs(u_ref), 0.3, atol=1e-8)) >= 1
    if hs:
        G, h = prob.x_sets.G, prob.x_sets.h
        assert np.any(np.isclose(np.einsum("kpn,kn->kp", G, x_ref)[1:], h[1:], atol=1e-7))
    sol = tinympc.TinyMPC(prob, engine=engine, polishing=polishing, **TIGHT).solve(x0)
    assert sol.status == "solved"
    assert sol.polished == polishing
    assert rel_err(sol.x, x_ref) < 1e-6
    assert rel_err(sol.u, u_ref) < 1e-6
    assert abs(sol.objective - obj_ref) <= 1e-6 * max(1.0, abs(obj_ref))
    assert np.all(sol.u <= 0.3) and np.all(sol.u >= -0.3)


def test_ltv_duals_match_clarabel(engine):
    """Dynamics and box duals of an LTV problem agree with Clarabel's."""
    prob, x0 = _active_case(7, 6, 3, 12, 1)
    _, _, _, _, ref = clarabel_reference(prob, x0, tol=1e-12)
    qp = tinympc.to_qp(prob, x0)
    for polishing in (True, False):
        sol = tinympc.TinyMPC(prob, engine=engine, polishing=polishing, **TIGHT).solve(x0)
        scale = max(1.0, float(np.max(np.abs(ref.y))))
        assert np.max(np.abs(sol.dynamics_dual.ravel() - ref.y)) < 1e-5 * scale
        assert np.max(np.abs(sol.u_box_dual - ref.z_box[qp.u_index])) < 1e-5 * scale
        assert np.max(np.abs(sol.u_box_dual)) > 1e-3


@pytest.mark.parametrize("Qf", ["dense", "lqr"])
def test_ltv_with_equal_stages_is_the_lti_problem(engine, Qf):
    rng = np.random.default_rng(3)
    n, m, N = 5, 2, 14
    A, B = random_system(rng, n, m)
    Q, R = random_psd(rng, n), random_psd(rng, m)
    f = 0.02 * rng.standard_normal(n)
    Qf_arg = 5.0 * random_psd(rng, n) if Qf == "dense" else None
    kw = dict(Qf=Qf_arg, u_min=-0.3, u_max=0.3, x_min=-1.5, x_max=1.5,
              x_ref=0.3 * rng.standard_normal((N, n)))
    lti = tinympc.MPCProblem(A, B, Q, R, N, f=f, **kw)
    tile = lambda M: np.array([M] * (N - 1))  # noqa: E731
    ltv = tinympc.MPCProblem(tile(A), tile(B), tile(Q), tile(R), N, f=tile(f), **kw)
    assert ltv.time_varying and not lti.time_varying
    np.testing.assert_allclose(ltv.Qf, lti.Qf, rtol=0, atol=1e-12)
    x0 = feasible_x0(rng, lti, 0.5)
    for polishing in (True, False):
        a = tinympc.TinyMPC(lti, engine=engine, polishing=polishing, **TIGHT).solve(x0)
        b = tinympc.TinyMPC(ltv, engine=engine, polishing=polishing, **TIGHT).solve(x0)
        assert a.status == b.status == "solved"
        assert rel_err(b.x, a.x) < 1e-8 and rel_err(b.u, a.u) < 1e-8
        assert abs(a.objective - b.objective) <= 1e-9 * max(1.0, abs(a.objective))
        assert np.any(np.isclose(np.abs(a.u), 0.3))


def test_only_some_data_time_varying():
    """A per-stage Q alone makes the problem time-varying; the other data stay one array."""
    rng = np.random.default_rng(5)
    n, m, N = 3, 1, 6
    A, B = random_system(rng, n, m)
    Q = np.array([(k + 1.0) * np.eye(n) for k in range(N - 1)])
    prob = tinympc.MPCProblem(A, B, Q, np.eye(m), N, u_min=-0.2, u_max=0.2)
    assert prob.time_varying and prob.A.shape == (n, n) and prob.Q.shape == (N - 1, n, n)
    arrays = prob.model_arrays()
    assert arrays["A"].shape == (N - 1, n, n) and arrays["f"].shape == (N - 1, n)
    x0 = np.ones(n)
    _, x_ref, u_ref, _, _ = clarabel_reference(prob, x0, tol=1e-12)
    sol = tinympc.TinyMPC(prob, **TIGHT).solve(x0)
    assert rel_err(sol.u, u_ref) < 1e-6


def test_ltv_lqr_terminal_cost_is_the_last_stages():
    rng = np.random.default_rng(11)
    A, B, f, Q, R = ltv_data(rng, 4, 2, 9)
    prob = tinympc.MPCProblem(A, B, Q, R, 9, f=f)
    np.testing.assert_allclose(prob.Qf, lqr_cost_to_go(A[-1], B[-1], Q[-1], R[-1]),
                               rtol=1e-12, atol=1e-12)
    assert prob.Qf_is_lqr


def test_ltv_caches_every_stage_of_every_rho(engine):
    rng = np.random.default_rng(2)
    n, m, N = 4, 2, 30
    prob = ltv_problem(rng, n, m, N)
    solver = tinympc.TinyMPC(prob, engine=engine)
    ladder = solver.settings.rho_values
    assert len(solver.caches) == len(ladder) > 1
    for cache, rho in zip(solver.caches, ladder):
        assert cache.rho == rho and cache.k_conv == 0 and cache.length == N - 1
    assert solver.cache_bytes == len(ladder) * (N - 1) * (m * n + m * m + n) * 8
    assert solver.setup_time > 0.0
    # Each stage's gain is its own stage's (recomputed here from stage k's data alone).
    rho = ladder[0]
    P = prob.Qf + rho * np.eye(n)
    for k in range(N - 2, N - 5, -1):
        Rk = prob.R[k] + rho * np.eye(m)
        K = np.linalg.solve(Rk + prob.B[k].T @ P @ prob.B[k], prob.B[k].T @ P @ prob.A[k])
        np.testing.assert_allclose(solver.caches[0].K[k], K, rtol=1e-9, atol=1e-12)
        Acl = prob.A[k] - prob.B[k] @ K
        P = prob.Q[k] + rho * np.eye(n) + K.T @ Rk @ K + Acl.T @ P @ Acl
    # The same data held constant (a fast-converging one) keep the converged tail only.
    lti = tinympc.MPCProblem(0.5 * np.eye(n), np.ones((n, m)), np.eye(n), np.eye(m), N)
    ltv = tinympc.MPCProblem(np.array([0.5 * np.eye(n)] * (N - 1)), np.ones((n, m)), np.eye(n),
                             np.eye(m), N)
    assert min(c.k_conv for c in build_caches(lti, ladder)) > 0
    assert max(c.k_conv for c in build_caches(ltv, ladder)) == 0


def test_ltv_primal_infeasibility_is_certified(engine):
    """The wall problem with a time-varying input gain: the certificate uses B_k, A_k, f_k."""
    N = 20
    A = np.array([[[1.0, 0.1], [0.0, 1.0]]] * (N - 1))
    B = np.array([[[0.005], [0.1 * (1.0 + 0.2 * np.sin(k))]] for k in range(N - 1)])
    f = np.array([[0.0, -0.001 * k] for k in range(N - 1)])
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), N, f=f, u_min=-1.0, u_max=1.0,
                              x_min=[-np.inf, -np.inf], x_max=[1.0, np.inf])
    x0 = np.array([0.0, 3.0])
    assert clarabel_reference(prob, x0)[0] == "infeasible"
    sol = tinympc.TinyMPC(prob, engine=engine, max_iter=5000).solve(x0)
    assert sol.status == "primal_infeasible"
    assert sol.iterations < 5000
    ok = tinympc.TinyMPC(prob, engine=engine, max_iter=5000).solve([0.0, 0.5])
    assert ok.status == "solved"


def test_ltv_warm_start_shift_solves_the_shifted_problem(engine):
    """Receding horizon on an LTV problem: the user updates A_k (here: the data of the
    window starting one step later); the warm-started solve equals a cold one."""
    rng = np.random.default_rng(21)
    n, m, N, T = 4, 2, 10, 4
    A, B, f, Q, R = ltv_data(rng, n, m, N + T)
    kw = dict(u_min=-0.3, u_max=0.3, x_min=-1.5, x_max=1.5)
    window = lambda t: tinympc.MPCProblem(A[t:t + N - 1], B[t:t + N - 1], Q[t:t + N - 1],  # noqa
                                          R[t:t + N - 1], N, f=f[t:t + N - 1], Qf=np.eye(n), **kw)
    solver = tinympc.TinyMPC(window(0), engine=engine, **TIGHT)
    x = feasible_x0(rng, solver.problem, 2.0)
    for t in range(T):
        if t:
            solver.update(A=A[t:t + N - 1], B=B[t:t + N - 1], f=f[t:t + N - 1],
                          Q=Q[t:t + N - 1], R=R[t:t + N - 1])
        warm = solver.solve(x)
        _, _, u_ref, _, _ = clarabel_reference(window(t), x, tol=1e-12)
        assert warm.status == "solved" and rel_err(warm.u, u_ref) < 1e-6
        x = A[t] @ x + B[t] @ warm.u[0] + f[t]


N_BAD = 6


@pytest.mark.parametrize("arg,value,pattern", [
    ("A", np.zeros((N_BAD - 2, 3, 3)), r"^A: .*one per transition x_k -> x_\{k\+1\}, k = 1\.\.5 "
                                       r"\(5, n, n\), got shape \(4, 3, 3\)"),
    ("A", np.zeros((N_BAD - 1, 3, 2)), r"^A: must be a non-empty square matrix"),
    ("B", np.zeros((N_BAD, 3, 1)),
     r"^B: .*one per transition .*\(5, 3, m\), got shape \(6, 3, 1\)"),
    ("f", np.zeros((N_BAD, 3)), r"^f: has shape \(6, 3\), expected \(3,\) \(time-invariant\) or "
                                r"\(5, 3\) \(one per transition x_k -> x_\{k\+1\}, k = 1\.\.5\)"),
    ("Q", np.zeros((N_BAD, 3, 3)),
     r"^Q: has shape \(6, 3, 3\), expected \(3, 3\) \(time-invariant\)"
     r" or \(5, 3, 3\) \(one per stage x_k, k = 1\.\.5\)"),
    ("R", np.zeros((N_BAD - 1, 2, 2)), r"^R: has shape \(5, 2, 2\), expected \(1, 1\)"),
    ("Q", np.array([np.eye(3)] * 3 + [-np.eye(3)] + [np.eye(3)]),
     r"^Q\[3\] \(stage 4\): must be positive semidefinite"),
    ("A", np.full((N_BAD - 1, 3, 3), np.nan), r"^A: contains NaN or inf"),
])
def test_bad_ltv_shapes_are_clear_errors(arg, value, pattern):
    kw = dict(A=np.eye(3), B=np.ones((3, 1)), Q=np.eye(3), R=np.eye(1), N=N_BAD, Qf=np.eye(3))
    kw[arg] = value
    with pytest.raises(tinympc.DataError, match=pattern) as err:
        tinympc.MPCProblem(**kw)
    assert err.value.argument.startswith(arg)


def test_compiled_ltv_caches_equal_the_numpy_recursion():
    pytest.importorskip("tinympc._core")
    rng = np.random.default_rng(8)
    prob = ltv_problem(rng, 7, 3, 16)
    ladder = tinympc.Settings().rho_values
    fast, ref = build_caches(prob, ladder), build_caches(prob, ladder, compiled=False)
    assert all(c.k_conv == 0 for c in ref)
    assert_caches_equal(fast, ref, 1e-11)


def test_update_of_the_model_rebuilds_caches_and_keeps_the_rest(engine):
    """An LTI solver updated with per-stage A, B, Q becomes the LTV problem's solver."""
    rng = np.random.default_rng(12)
    n, m, N = 4, 2, 10
    prob = ltv_problem(rng, n, m, N, halfspaces=1)
    lti = tinympc.MPCProblem(prob.A[0], prob.B[0], prob.Q[0], prob.R[0], N, Qf=prob.Qf,
                             f=prob.f[0], u_min=-0.3, u_max=0.3, x_min=-1.5, x_max=1.5,
                             x_ref=prob.x_ref, u_ref=prob.u_ref,
                             x_halfspaces=(prob.x_sets.G[0], prob.x_sets.h[0]))
    solver = tinympc.TinyMPC(lti, engine=engine, **TIGHT)
    x0 = feasible_x0(rng, prob, 0.3)
    solver.solve(x0)
    solver.update(A=prob.A, B=prob.B, f=prob.f, Q=prob.Q, R=prob.R)
    assert solver.problem.time_varying and solver.update_time > 0.0
    assert all(c.length == N - 1 for c in solver.caches)
    sol = solver.solve(x0)
    _, x_ref, u_ref, obj_ref, _ = clarabel_reference(prob, x0, tol=1e-12)
    assert sol.status == "solved"
    assert rel_err(sol.x, x_ref) < 1e-6 and rel_err(sol.u, u_ref) < 1e-6
    assert abs(sol.objective - obj_ref) <= 1e-6 * max(1.0, abs(obj_ref))
    assert not lti.time_varying   # the caller's problem is untouched
    assert not solver.problem.A.flags.writeable   # the solver's copy stays read-only
    with pytest.raises(tinympc.DataError, match=r"^A: has shape \(3, 3\), expected \(4, 4\) "
                                                r"\(time-invariant\) or \(9, 4, 4\) \(one per "
                                                r"transition"):
        solver.update(A=np.eye(3))
    with pytest.raises(tinympc.DataError, match=r"^B: .*one per transition"):
        solver.update(B=np.zeros((N, n, m)))
    with pytest.raises(tinympc.DataError, match=r"^R\[2\] \(stage 3\): must be symmetric"):
        solver.update(R=np.array([np.eye(m)] * 2 + [np.triu(np.ones((m, m)))] + [np.eye(m)] * 6))
    # A refused update leaves the solver as it was.
    again = solver.solve(x0)
    assert rel_err(again.u, u_ref) < 1e-6
    # New weights alone: the references' linear terms (q - Q_k x_ref_k) follow them.
    Q2 = np.array([2.0 * Qk for Qk in prob.Q])
    solver.update(Q=Q2)
    sol = solver.solve(x0)
    stated = tinympc.MPCProblem(prob.A, prob.B, Q2, prob.R, N, Qf=prob.Qf, f=prob.f,
                                u_min=-0.3, u_max=0.3, x_min=-1.5, x_max=1.5, x_ref=prob.x_ref,
                                u_ref=prob.u_ref, x_halfspaces=(prob.x_sets.G, prob.x_sets.h))
    _, _, u_ref2, obj_ref2, _ = clarabel_reference(stated, x0, tol=1e-12)
    assert rel_err(sol.u, u_ref2) < 1e-6 and rel_err(u_ref2, u_ref) > 1e-3
    assert abs(sol.objective - obj_ref2) <= 1e-6 * max(1.0, abs(obj_ref2))
    # and r - R_k u_ref_k follows a new R (with this explicit Qf it kept the old R's)
    R2 = np.array([0.1 * Rk for Rk in prob.R])
    solver.update(R=R2)
    sol = solver.solve(x0)
    stated = tinympc.MPCProblem(prob.A, prob.B, Q2, R2, N, Qf=prob.Qf, f=prob.f,
                                u_min=-0.3, u_max=0.3, x_min=-1.5, x_max=1.5, x_ref=prob.x_ref,
                                u_ref=prob.u_ref, x_halfspaces=(prob.x_sets.G, prob.x_sets.h))
    _, _, u_ref3, obj_ref3, _ = clarabel_reference(stated, x0, tol=1e-12)
    assert np.any(prob.u_ref != 0) and rel_err(u_ref3, u_ref2) > 1e-3
    assert rel_err(sol.u, u_ref3) < 1e-6
    assert abs(sol.objective - obj_ref3) <= 1e-6 * max(1.0, abs(obj_ref3))


# ------------------------------------------------------------------ generated C code

def _codegen_records(folder, target):
    from test_codegen import _records
    from tinympc.codegen import mcu

    return _records(mcu.run(mcu.build(folder, target), target))


def test_ltv_codegen_double_on_host(tmp_path):
    """Generated code holds the per-stage model (tiny_model.S = N-1) and the per-stage caches
    of every rho as const data: the same statuses, iterations and u_0 as the Python solver."""
    from test_codegen import _compare_closed_loop, _need

    _need("host")
    rng = np.random.default_rng(31)
    prob = ltv_problem(rng, 4, 2, 12, halfspaces=1)
    x0 = feasible_x0(rng, prob, 0.3)
    solver = tinympc.TinyMPC(prob)
    folder = solver.codegen(str(tmp_path / "ltv"), use_float=False, x0=x0, steps=5)
    data = _generated_data(folder)
    assert ".S = 11" in data and "model_A[176]" in data   # 11 stages of 4 x 4
    for polish in (True, False):
        folder = solver.codegen(str(tmp_path / f"ltv{polish}"), use_float=False, x0=x0,
                                steps=5, polish=polish)
        records = _codegen_records(folder, "host")
        assert len(records) == 5
        reference = tinympc.TinyMPC(prob, engine="numpy", polishing=polish)
        _compare_closed_loop(records, reference, atol=1e-9)


def test_ltv_codegen_float32_on_emulator(tmp_path):
    from test_codegen import _compare_closed_loop, _need

    _need("cm4", "qemu")
    rng = np.random.default_rng(32)
    prob = ltv_problem(rng, 4, 2, 12, halfspaces=1)
    x0 = feasible_x0(rng, prob, 0.3)
    settings = dict(eps_abs=1e-3, eps_rel=1e-3, max_iter=1000)
    folder = tinympc.TinyMPC(prob, **settings).codegen(str(tmp_path / "ltv32"), use_float=True,
                                                        x0=x0, steps=5, polish=False)
    records = _codegen_records(folder, "cm4")
    assert len(records) == 5
    reference = tinympc.TinyMPC(prob, engine="numpy", polishing=False, **settings)
    # float32 on the MCU against float64 Python: same statuses, u_0 within 2e-5.
    _compare_closed_loop(records, reference, atol=2e-5, same_iterations=False)


def _generated_data(folder):
    """The text of every generated C file (where the data initializer lives)."""
    texts = []
    for root, _, files in os.walk(folder):
        texts += [open(os.path.join(root, f)).read() for f in files if f.endswith(".c")]
    return "\n".join(texts)


# ------------------------------------------------------------------ benchmark and demo

def test_ltv_bench_writes_its_table_into_the_doc(tmp_path):
    pytest.importorskip("tinympc._core")
    from tinympc.bench import ltv as bench

    doc = tmp_path / "ltv.md"
    doc.write_text(f"intro\n\n{bench.DOC_BEGIN}\nold\n{bench.DOC_END}\n\ntail\n")
    bench.SIZES, saved = ((3, 1, 6),), bench.SIZES
    try:
        assert bench.main(["--repeat", "2", "--iters", "5", "--doc", str(doc)]) == 0
    finally:
        bench.SIZES = saved
    text = doc.read_text()
    assert text.startswith("intro") and text.rstrip().endswith("tail") and "old" not in text
    assert "| 3 | 1 | 6 |" in text and "bench --ltv --doc" in text
    row = bench.measure(3, 1, 6, iters=5, repeat=2)
    assert row["rungs"] == len(tinympc.Settings().rho_values)
    assert row["bytes_ltv"] == row["rungs"] * 5 * (3 + 1 + 3) * 8
    assert row["iter_ltv"] > 0 and row["update_rebuild"] > 0
    assert row["rebuild_per_rho"] == pytest.approx(row["update_rebuild"] / row["rungs"])


def test_reference_linearization_is_the_rk4_steps():
    """The LTV model passes through the reference step and is its first-order expansion."""
    from tinympc.experiments import ltv as lx
    from tinympc.experiments import quadrotor as qx
    from tinympc.models import crazyflie as cf

    ref = qx.FigureEight.with_peak_speed(2.5)
    dt = 0.002
    times = dt * np.arange(4)
    A, B, f, du_ref = lx.linearize_along(ref, times, dt, every=1)
    x_ref = ref.state_reference(times)
    u_ref = du_ref + cf.hover_input()
    rng = np.random.default_rng(0)
    for k in range(len(times)):
        step = lx._step12(x_ref[k], u_ref[k], dt)
        np.testing.assert_allclose(A[k] @ x_ref[k] + B[k] @ du_ref[k] + f[k], step,
                                   rtol=0, atol=1e-12)
        errs = []
        for scale in (1e-2, 1e-3):
            dx, du = scale * rng.standard_normal(12), scale * rng.standard_normal(4)
            exact = lx._step12(x_ref[k] + dx, u_ref[k] + du, dt)
            errs.append(np.max(np.abs(exact - (step + A[k] @ dx + B[k] @ du))))
        assert errs[1] < 0.03 * errs[0]   # second order: 100x smaller for a 10x smaller step
    # The reference thrust is m |a + g e_z|, equal on the four motors (no torque).
    _, _, acc, _ = ref.derivatives(times)
    p = cf.DEFAULT_PARAMETERS
    thrust = p.mass * np.linalg.norm(acc + [0.0, 0.0, p.gravity], axis=1)
    np.testing.assert_allclose((cf.mixer() @ u_ref.T).T, np.column_stack(
        [thrust, np.zeros((len(times), 3))]), rtol=0, atol=1e-12)


def test_ltv_figure_eight_tracks_better_than_hover_lti_where_it_degrades():
    """A short closed loop at 2.5 m/s from the reference: both solve every step (polished,
    inside the motor limits); the LTV MPC's position error is the smaller one."""
    pytest.importorskip("tinympc._core")
    from tinympc.experiments import ltv as lx

    rows, results, _ = lx.figure_eight_ltv(2.5, duration=0.4, start="reference")
    lti, ltv = rows
    assert (lti["controller"], ltv["controller"]) == ("TinyMPC hover LTI", "TinyMPC LTV")
    for row in rows:
        assert row["not_solved"] == 0 and row["polished"] == row["steps"] == 200
        assert row["mpc_u_violation"] == 0.0
    assert ltv["rmse_m"] < 0.8 * lti["rmse_m"]
    assert ltv["update_ms_mean"] > 0.0
    with pytest.raises(ValueError, match="^start: must be 'rest' or 'reference'"):
        lx.figure_eight_ltv(2.5, duration=0.01, start="moving")


def test_ltv_demo_is_listed(capsys):
    from tinympc.demos import run_demo

    assert run_demo(list_only=True) == 0
    assert "figure-eight-ltv" in capsys.readouterr().out


LTV_REF_MAIN = r"""
#include <stdio.h>
#include "tinympc_solver.h"

int main(void)
{
    tiny_float x0[TINYMPC_NX] = {@X0@};
    tiny_float xr[TINYMPC_N * TINYMPC_NX] = {@XR@};
    tiny_float ur[TINYMPC_NU] = {@UR@};
    int i, ret;
    tinympc_set_x0(x0);
    printf("S %d %d\n", tinympc_set_x_ref(xr, 1), tinympc_set_u_ref(ur, 0));
    ret = tinympc_solve();
    printf("A %d %d %d", ret, tinympc_status(), tinympc_iterations());
    for (i = 0; i < TINYMPC_NU; ++i) printf(" %a", tinympc_u0()[i]);
    printf("\n");
    return 0;
}
"""


def test_ltv_codegen_reference_setters_use_each_stages_weights(tmp_path):
    """tinympc_set_x_ref / set_u_ref fold references with Q_k, R_k of their own stage."""
    from test_codegen import STATUS, _need
    from tinympc.codegen import mcu

    _need("host")
    rng = np.random.default_rng(33)
    prob = ltv_problem(rng, 4, 2, 10)
    x0 = feasible_x0(rng, prob, 0.3)
    x_ref, u_ref = 0.5 * rng.standard_normal((10, 4)), 0.05 * rng.standard_normal(2)
    settings = dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=3000)
    folder = tinympc.TinyMPC(prob, **settings).codegen(str(tmp_path / "ltvref"),
                                                        use_float=False, polish=False)
    lit = lambda v: ", ".join(float(a).hex() for a in np.ravel(v))  # noqa: E731
    with open(os.path.join(folder, "refs.c"), "w") as fh:
        fh.write(LTV_REF_MAIN.replace("@X0@", lit(x0)).replace("@XR@", lit(x_ref))
                 .replace("@UR@", lit(u_ref)))
    lines = mcu.run(mcu.build(folder, "host", main="refs.c", build_dir="b"), "host")
    out = {line.split()[0]: line.split()[1:] for line in lines if line.strip()}
    assert out["S"] == ["0", "0"]
    ref = tinympc.TinyMPC(prob, engine="numpy", polishing=False, **settings)
    ref.update(x_ref=x_ref, u_ref=u_ref)
    sol = ref.solve(x0)
    ret, status, iters, *u = out["A"]
    assert int(ret) == 0 and STATUS[int(status)] == sol.status == "solved"
    assert int(iters) == sol.iterations
    np.testing.assert_allclose([float.fromhex(v) for v in u], sol.u[0], rtol=0, atol=1e-9)


LTV_SETTER_MAIN = r"""
#include <math.h>
#include <stdio.h>
#include "tinympc_solver.h"

static void report(const char *tag)
{
    int ret = tinympc_solve(), i;
    printf("%s %d %d %d", tag, ret, tinympc_status(), tinympc_iterations());
    for (i = 0; i < TINYMPC_NU; ++i) printf(" %a", tinympc_u0()[i]);
    printf("\n");
}

int main(void)
{
    static const tiny_float x0[TINYMPC_NX] = {@X0@};
    static const tiny_float A[] = {@A@}, B[] = {@B@}, f[] = {@F@};
    static const tiny_float K[] = {@K@}, C1[] = {@C1@}, Pf[] = {@PF@};
    static tiny_float bad[sizeof(A) / sizeof(A[0])];
    tinympc_set_x0(x0);
    report("A");
    bad[3] = NAN;   /* the rest zero: only the NaN makes it invalid */
    printf("E %d\n", tinympc_set_linearization(bad, B, f, K, C1, Pf));
    report("B");                                  /* unchanged by the refused data */
    printf("S %d\n", tinympc_set_linearization(A, B, f, K, C1, Pf));
    report("C");
    return 0;
}
"""


@pytest.mark.parametrize("polish", [True, False])
def test_ltv_codegen_setter_of_a_host_linearization(tmp_path, polish):
    """tinympc_set_linearization takes A_k, B_k, f_k and the caches the host computed
    (solver.update(A=, B=, f=) then solver.caches): the generated solver then gives the
    Python solver's answer on the new model; invalid data is refused and changes nothing."""
    from test_codegen import STATUS, _need
    from tinympc.codegen import mcu

    _need("host")
    rng = np.random.default_rng(34)
    prob = ltv_problem(rng, 4, 2, 10, halfspaces=1)
    # A new linearization around the same trajectory: the data move a little.
    A2 = prob.A + 0.02 * rng.standard_normal(prob.A.shape)
    B2 = prob.B * (1.0 + 0.2 * rng.standard_normal(prob.B.shape))
    f2 = prob.f + 0.01 * rng.standard_normal(prob.f.shape)
    x0 = feasible_x0(rng, prob, 0.3)
    settings = dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=3000)
    solver = tinympc.TinyMPC(prob, **settings)
    folder = solver.codegen(str(tmp_path / "ltvset"), use_float=False, polish=polish)
    host = tinympc.TinyMPC(prob, **settings)
    host.update(A=A2, B=B2, f=f2)
    lit = lambda v: ", ".join(float(a).hex() for a in np.ravel(v))  # noqa: E731
    caches = {name: np.concatenate([getattr(c, name) for c in host.caches])
              for name in ("K", "C1", "Pf")}
    main = (LTV_SETTER_MAIN.replace("@X0@", lit(x0)).replace("@A@", lit(A2))
            .replace("@B@", lit(B2)).replace("@F@", lit(f2)).replace("@K@", lit(caches["K"]))
            .replace("@C1@", lit(caches["C1"])).replace("@PF@", lit(caches["Pf"])))
    with open(os.path.join(folder, "setter.c"), "w") as fh:
        fh.write(main)
    lines = mcu.run(mcu.build(folder, "host", main="setter.c", build_dir="b"), "host")
    out = {line.split()[0]: line.split()[1:] for line in lines if line.strip()}
    assert out["E"] == ["-2"] and out["S"] == ["0"]
    ref = tinympc.TinyMPC(prob, engine="numpy", polishing=polish, **settings)

    def check(tag, sol):
        ret, status, iters, *u = out[tag]
        assert int(ret) == 0 and STATUS[int(status)] == sol.status == "solved"
        assert int(iters) == sol.iterations
        np.testing.assert_allclose([float.fromhex(v) for v in u], sol.u[0], rtol=0, atol=1e-9)

    check("A", ref.solve(x0))
    check("B", ref.solve(x0))
    ref.update(A=A2, B=B2, f=f2)
    new = ref.solve(x0)
    check("C", new)
    _, _, u_clarabel, _, _ = clarabel_reference(ref.problem, x0, tol=1e-12)
    assert rel_err(new.u, u_clarabel) < 1e-5


def test_codegen_refuses_a_time_varying_problem_with_the_lqr_terminal_weight(tmp_path):
    """update(A=...) recomputes Qf=None's cost-to-go on the host; the generated
    tinympc_set_linearization keeps the generated Qf: refused, with the way out named."""
    rng = np.random.default_rng(3)
    prob = ltv_problem(rng, 3, 2, 6, Qf="lqr")
    assert prob.Qf_is_lqr
    with pytest.raises(tinympc.DataError, match=r"^Qf: a time-varying problem made with Qf=None"):
        tinympc.TinyMPC(prob).codegen(str(tmp_path / "g"))
    explicit = tinympc.MPCProblem(prob.A, prob.B, prob.Q, prob.R, prob.N, Qf=prob.Qf, f=prob.f)
    assert os.path.isdir(tinympc.TinyMPC(explicit).codegen(str(tmp_path / "g2")))
