"""qpsolvers backend: solve_qp(..., solver="tinympc") and solve_problem follow qpsolvers'
conventions and agree with Clarabel."""

import subprocess
import sys

import numpy as np
import pytest

import tinympc
from tinympc.qpsolvers_backend import StructureCache, thread_cache

from mpcqp import active_case, build

qpsolvers = pytest.importorskip("qpsolvers")

TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=30000)


@pytest.fixture
def case():
    rng = np.random.default_rng(17)
    prob, x0 = active_case(rng, n=3, m=2, N=6)
    qp, x_index, u_index = build(prob, x0, rng, order="permuted", x0_mode="eq")
    return prob, x0, qp, x_index, u_index


def test_registered_in_qpsolvers_tables():
    from qpsolvers import solvers

    assert "tinympc" in qpsolvers.available_solvers
    assert "tinympc" in solvers.sparse_solvers and "tinympc" in solvers.dense_solvers
    assert solvers.solve_function["tinympc"] is tinympc.qpsolvers_backend.tinympc_solve_problem
    n_before = qpsolvers.available_solvers.count("tinympc")
    tinympc.qpsolvers_backend.register()
    assert qpsolvers.available_solvers.count("tinympc") == n_before == 1


def test_solve_qp_and_solve_problem_match_clarabel(case):
    prob, x0, qp, _, _ = case
    x = qpsolvers.solve_qp(**qp, solver="tinympc", **TIGHT)
    ref = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="clarabel", tol_gap_abs=1e-11,
                                  tol_gap_rel=1e-11, tol_feas=1e-11)
    np.testing.assert_allclose(x, ref.x, atol=1e-4)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **TIGHT)
    assert sol.found
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-4)
    np.testing.assert_allclose(sol.y, ref.y, atol=1e-4)
    np.testing.assert_allclose(sol.z, ref.z, atol=1e-4)
    np.testing.assert_allclose(sol.z_box, ref.z_box, atol=1e-4)
    assert np.all(sol.z >= 0)
    assert sol.obj == pytest.approx(ref.obj, abs=1e-4)
    assert sol.is_optimal(1e-6)
    assert sol.extras["status"] == "solved"
    # the second call on the same data reuses the first one's solver: a warm step, answered
    # by the polish of the warm start's guess before any ADMM iteration
    assert sol.extras["iterations"] == 0
    assert sol.extras["primal_residual"] <= 1e-8 and sol.extras["dual_residual"] <= 1e-8
    assert sol.build_time >= 0 and sol.solve_time > 0


def test_default_tolerance_is_optimal_at_its_own_level(case):
    _, _, qp, _, _ = case
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", polishing=False)
    assert sol.found
    assert sol.is_optimal(1e-1)
    assert not sol.is_optimal(1e-12)


def test_polished_by_default_is_optimal_to_round_off(case):
    _, _, qp, _, _ = case
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc")
    assert sol.found and sol.extras["status"] == "solved"
    assert sol.is_optimal(1e-9)


def test_osqp_names_are_accepted_and_unknown_ones_rejected(case):
    _, _, qp, _, _ = case
    with pytest.warns(UserWarning, match="sigma"):
        sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", eps_abs=1e-6,
                                      eps_rel=1e-6, warm_starting=False, polish=True, sigma=1e-6,
                                      max_iter=20000, eps_prim_inf=1e-5)
    assert sol.found
    assert sol.extras["tinympc_solution"].solved
    with pytest.raises(tinympc.SettingsError) as info:
        qpsolvers.solve_qp(**qp, solver="tinympc", not_a_setting=1)
    assert info.value.argument == "not_a_setting"


def test_not_mpc_raises_instead_of_returning_none():
    P = np.eye(3)
    with pytest.raises(tinympc.NotMPCStructuredError):
        qpsolvers.solve_qp(P, np.ones(3), np.ones((1, 3)), np.ones(1), solver="tinympc")


def test_mpc_loop_new_x0_each_step(case):
    cache = StructureCache()
    prob, x0, qp, x_index, u_index = case
    A = qp["A"].tocsr()
    x1_vars = {int(v): i for i, v in enumerate(x_index[0])}
    x1_rows = [(r, x1_vars[int(A.indices[A.indptr[r]])], A.data[A.indptr[r]])
               for r in range(A.shape[0])
               if A.indptr[r + 1] - A.indptr[r] == 1 and int(A.indices[A.indptr[r]]) in x1_vars]
    assert len(x1_rows) == prob.n
    x = x0.copy()
    structure = None
    for step in range(4):
        b = qp["b"].copy()
        for r, i, a in x1_rows:           # rows are permuted and scaled: a * x_1,i = b_r
            b[r] = a * x[i]
        step_qp = dict(qp, b=b)
        sol = qpsolvers.solve_problem(qpsolvers.Problem(**step_qp), solver="tinympc",
                                      eps_abs=1e-8, eps_rel=1e-8, max_iter=20000,
                                      structure_cache=cache)
        if structure is None:
            structure = sol.extras["structure"]
        assert sol.extras["structure"] is structure       # detected once, solver reused
        ref = qpsolvers.solve_problem(qpsolvers.Problem(**step_qp), solver="clarabel")
        np.testing.assert_allclose(sol.x, ref.x, atol=1e-4)
        np.testing.assert_allclose(sol.y, ref.y, atol=1e-4)
        np.testing.assert_allclose(sol.x[x_index[0]], x, atol=1e-12)
        x = prob.A @ x + prob.B @ sol.x[u_index[0]] + prob.f
    assert (cache.misses, cache.hits, len(cache)) == (1, 3, 1)


def test_import_without_qpsolvers():
    code = ("import sys; sys.modules['qpsolvers'] = None\n"
            "import tinympc\n"
            "print('ok', tinympc.MPCProblem)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=str(__import__("pathlib").Path(tinympc.__file__).parents[1]))
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok")


@pytest.mark.parametrize("x0_mode", ["eq", "box"])
def test_initial_state_outside_its_bounds_is_infeasible(x0_mode):
    rng = np.random.default_rng(2)
    prob, _ = active_case(rng)
    x0 = np.array([5.0, 0.0, 0.0])                      # x_min = -3, x_max = 3 at every stage
    qp, _, _ = build(prob, x0, rng, order="permuted", x0_mode=x0_mode)
    with pytest.warns(UserWarning, match="primal_infeasible"):
        sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc")
    assert not sol.found
    assert sol.extras["status"] == "primal_infeasible"
    assert sol.x is None and sol.obj is None and sol.z_box is None
    assert qpsolvers.solve_qp(**qp, solver="tinympc") is None


def test_an_infeasible_qp_has_no_solution_whatever_proves_it():
    """ADMM's certificate (a terminal box the input box cannot reach, x_1 free of bounds):
    no x and no objective either, as when the data prove it (qpsolvers' convention); TinyMPC's
    own output stays in the extras."""
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    N = 8
    lo, hi = np.full((N, 2), -np.inf), np.full((N, 2), np.inf)
    lo[-1], hi[-1] = -0.01, 0.01
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), N, x_min=lo, x_max=hi,
                              u_min=-0.1, u_max=0.1)
    qp = tinympc.to_qp(prob, np.array([10.0, 0.0]))
    with pytest.warns(UserWarning, match="primal_infeasible"):
        sol = qpsolvers.solve_problem(qpsolvers.Problem(qp.P, qp.q, None, None, qp.A, qp.b,
                                                        qp.lb, qp.ub), solver="tinympc")
    assert not sol.found and sol.extras["status"] == "primal_infeasible"
    assert sol.extras["tinympc_solution"].iterations > 0          # ADMM's certificate
    assert sol.x is None and sol.obj is None and sol.y is None
    assert np.all(np.abs(sol.extras["tinympc_solution"].u) <= 0.1)


def _run_python(code):
    """Run ``code`` in a fresh interpreter without the interpreter-start registration
    (tests/test_autoregister.py covers that), so the order of the imports matters."""
    import os
    import subprocess
    import sys
    import textwrap
    res = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=120, env=dict(os.environ, TINYMPC_AUTOREGISTER="0"))
    assert res.returncode == 0, res.stderr
    return res.stdout.strip().split("\n")


def test_import_tinympc_does_not_import_qpsolvers_and_registers_on_its_import():
    out = _run_python("""
        import sys, tinympc
        print("qpsolvers" in sys.modules)
        import qpsolvers
        print("tinympc" in qpsolvers.available_solvers, "tinympc" in qpsolvers.solvers.solve_function)
    """)
    assert out == ["False", "True True"]


def test_import_qpsolvers_first_registers_at_tinympc_import():
    out = _run_python("""
        import qpsolvers
        print("tinympc" in qpsolvers.available_solvers)
        import tinympc
        print(qpsolvers.available_solvers.count("tinympc"))
    """)
    assert out == ["False", "1"]


# ------------------------------------------------------------------ structure cache

@pytest.fixture
def box_case():
    """x0 given as lb = ub on x_1: a new x0 is a new lb/ub on the same matrices."""
    rng = np.random.default_rng(23)
    prob, x0 = active_case(rng, n=3, m=2, N=6)
    qp, x_index, u_index = build(prob, x0, rng, order="permuted", x0_mode="box")
    return prob, x0, qp, x_index


def _with_x0(qp, x_index, x0):
    lb, ub = qp["lb"].copy(), qp["ub"].copy()
    lb[x_index[0]] = ub[x_index[0]] = x0
    return dict(qp, lb=lb, ub=ub)


def _clarabel(qp):
    return qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="clarabel", tol_gap_abs=1e-11,
                                   tol_gap_rel=1e-11, tol_feas=1e-11).x


@pytest.mark.parametrize("shared", [False, True], ids=["thread_caches", "one_shared_cache"])
def test_two_threads_same_matrices_different_x0_get_their_own_answers(box_case, shared):
    import threading

    prob, x0, qp, x_index = box_case
    steps = 6
    x0s = {0: [x0 * (1 - 0.1 * k) for k in range(steps)],
           1: [-x0 * (0.5 + 0.05 * k) for k in range(steps)]}
    shared_cache = StructureCache()
    barrier = threading.Barrier(2)
    results, errors, caches = {0: [], 1: []}, [], {}

    def run(who):
        try:
            cache = shared_cache if shared else thread_cache()
            caches[who] = cache
            barrier.wait()
            for x in x0s[who]:
                sol = qpsolvers.solve_problem(qpsolvers.Problem(**_with_x0(qp, x_index, x)),
                                              solver="tinympc", structure_cache=cache, **TIGHT)
                results[who].append((sol.found, sol.x))
        except Exception as exc:            # reported below: an assert here would be lost
            errors.append(exc)

    threads = [threading.Thread(target=run, args=(who,)) for who in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    for who in (0, 1):
        for x, (found, v) in zip(x0s[who], results[who]):
            assert found
            np.testing.assert_allclose(v[x_index[0]], x, atol=1e-12)
            np.testing.assert_allclose(v, _clarabel(_with_x0(qp, x_index, x)), atol=1e-4)
    if shared:
        assert shared_cache.hits + shared_cache.misses == 2 * steps
        assert 1 <= len(shared_cache) <= 2
    else:
        assert caches[0] is not caches[1]
        assert (caches[0].misses, caches[0].hits) == (caches[1].misses, caches[1].hits) == (1, 5)


def test_a_structure_in_use_is_not_handed_to_a_second_caller(box_case):
    _, x0, qp, x_index = box_case
    cache = StructureCache()
    qp_a, qp_b = _with_x0(qp, x_index, x0), _with_x0(qp, x_index, -x0)
    with cache.use(**qp_a) as a:
        with cache.use(**qp_b) as b:
            assert b is not a and b.solver() is not a.solver()
            np.testing.assert_array_equal(b.x0, -a.x0)   # (in the detected state order)
            x0_a = a.x0.copy()
    assert (cache.misses, cache.hits, len(cache)) == (2, 0, 2)
    with cache.use(**qp_a) as again:            # both are idle now: one is reused
        assert again is a or again is b
        np.testing.assert_array_equal(again.x0, x0_a)
    assert cache.hits == 1


def test_structure_cache_is_bounded_least_recently_used_first(box_case):
    _, x0, qp, x_index = box_case
    cache = StructureCache(maxsize=2)
    qps = [dict(_with_x0(qp, x_index, x0), P=qp["P"] * c) for c in (1.0, 2.0, 3.0)]
    for one in qps:
        with cache.use(**one):
            pass
    assert len(cache) == 2 and cache.misses == 3
    with cache.use(**qps[2]):                   # kept
        pass
    assert cache.hits == 1
    with cache.use(**qps[0]):                   # dropped when the third came in
        pass
    assert cache.misses == 4 and len(cache) == 2
    with pytest.raises(ValueError, match="maxsize must be a non-negative integer"):
        StructureCache(maxsize=-1)


def test_a_failed_solve_drops_its_structure_and_none_disables_the_cache(box_case):
    _, x0, qp, x_index = box_case
    cache = StructureCache()
    with pytest.raises(RuntimeError, match="boom"):
        with cache.use(**_with_x0(qp, x_index, x0)):
            raise RuntimeError("boom")
    assert len(cache) == 0
    problem = qpsolvers.Problem(**_with_x0(qp, x_index, x0))
    first = qpsolvers.solve_problem(problem, solver="tinympc", structure_cache=None)
    second = qpsolvers.solve_problem(problem, solver="tinympc", structure_cache=None)
    assert first.extras["structure"] is not second.extras["structure"]
    np.testing.assert_allclose(first.x, second.x)


@pytest.mark.parametrize("x0_mode", ["eq", "box", "eliminated"])
def test_a_matrix_changed_in_place_is_never_missed(x0_mode):
    # the cache looks structures up with a probe of the caller's own arrays: an entry of P
    # or A changed in place between two calls is a new structure, and x0 moving through b or
    # lb = ub alone is the fast path (the answer is the QP's own either way)
    rng = np.random.default_rng(23)
    prob, x0 = active_case(rng, n=3, m=2, N=6)
    qp, x_index, _ = build(prob, x0, rng, order="permuted", x0_mode=x0_mode)
    qp = {k: (v.copy() if v is not None else None) for k, v in qp.items()}
    cache = StructureCache()

    def solve():
        sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc",
                                      structure_cache=cache, **TIGHT)
        ref = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="clarabel")
        np.testing.assert_allclose(sol.x, ref.x, atol=1e-5)
        np.testing.assert_allclose(sol.obj, ref.obj, rtol=1e-6, atol=1e-6)
        return sol

    first = solve()
    qp["P"].data *= 1.5                              # same object, new values
    second = solve().extras["structure"]
    assert second is not first.extras["structure"]
    assert (cache.misses, cache.hits) == (2, 0)
    a = qp["A"].copy()
    qp["A"].data[np.argmax(np.abs(qp["A"].data))] *= 1.01    # a dynamics coefficient
    assert a.nnz == qp["A"].nnz
    varying = solve().extras["structure"]          # one stage's dynamics differ: a new one
    assert varying is not second and cache.misses == 3
    qp["A"] = a                                      # back to time-invariant dynamics
    before = solve()
    assert before.extras["structure"] is second and cache.hits == 1
    if x0_mode == "box":
        qp["lb"][x_index[0]] += 0.1
        qp["ub"][x_index[0]] += 0.1
    else:
        qp["b"] = qp["b"] * 1.1                      # x0 and f move together: rebuilt
    after = solve()
    assert after.extras["structure"] is second
    assert (cache.misses, cache.hits) == (3, 2)
    qp["P"].data *= 2.0                  # changed in place after hits: still a new structure
    assert solve().extras["structure"] is not second
    assert (cache.misses, cache.hits) == (4, 2)


def test_verbose_prints_what_detection_found_once(box_case, capsys):
    prob, x0, qp, x_index = box_case
    cache = StructureCache()
    import qpsolvers
    for step in range(2):
        qpsolvers.solve_problem(qpsolvers.Problem(**_with_x0(qp, x_index, x0 * (1 - 0.1 * step))),
                                solver="tinympc", verbose=True, structure_cache=cache)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if "MPC structure detected" in ln]
    assert len(lines) == 1                                    # the second call reused it
    assert f"n={prob.n} states, m={prob.m} inputs, N={prob.N} stages" in lines[0]
    assert lines[0].startswith("tinympc: MPC structure detected in ")


def _eq_case(x0_mode="eq", order="permuted"):
    rng = np.random.default_rng(31)
    prob, x0 = active_case(rng, n=3, m=2, N=6)
    qp, x_index, u_index = build(prob, x0, rng, order=order, x0_mode=x0_mode)
    return prob, {k: (v.copy() if v is not None else None) for k, v in qp.items()}, x_index


def _fresh(qp):
    """The answer of a solve that detects anew (no cache): what a cached call must match."""
    return qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc",
                                   structure_cache=None, **TIGHT)


@pytest.mark.parametrize("changed", ["q", "lb", "ub", "h", "b_not_x0"])
def test_a_vector_changed_in_place_between_calls_is_honoured(changed):
    # the cache keeps copies of the last call's vectors: a vector changed in place (the
    # same array object again) is a new vector, not the previous call's (q used to be missed)
    prob, qp, x_index = _eq_case()
    cache = StructureCache()
    kw = dict(structure_cache=cache, **TIGHT)
    qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **kw)
    if changed == "q":
        qp["q"][x_index[2]] += 0.5
    elif changed in ("lb", "ub"):
        finite = np.flatnonzero(np.isfinite(qp[changed]) & (qp["lb"] != qp["ub"]))
        qp[changed][finite] *= 0.5
    elif changed == "h":
        qp["h"] *= 0.5
    else:
        A = qp["A"].tocsr()
        dyn = np.flatnonzero(np.diff(A.indptr) >= 2)
        qp["b"][dyn[0]] += 0.3                     # an affine term f_k, not x0
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **kw)
    ref = _fresh(qp)
    assert (cache.misses, cache.hits) == (1, 1)
    assert sol.found and ref.found
    for name in ("x", "y", "z_box"):                 # warm started: equal to the tolerance
        np.testing.assert_allclose(getattr(sol, name), getattr(ref, name), atol=1e-7)
    assert sol.obj == pytest.approx(ref.obj, abs=1e-7)


@pytest.mark.parametrize("x0_mode", ["eq", "eliminated"])
def test_new_x0_in_b_takes_the_cheap_step_and_equals_a_fresh_detection(x0_mode):
    prob, qp, x_index = _eq_case(x0_mode)
    cache = StructureCache()
    kw = dict(structure_cache=cache, **TIGHT)
    first = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **kw)
    st = first.extras["structure"]
    rows = np.setdiff1d(np.arange(len(qp["b"])), st._s.fast_x0.b_keep)
    for step in range(3):
        b = qp["b"].copy()
        b[rows] *= 0.8 - 0.2 * step                 # only x0's rows of b
        qp = dict(qp, b=b)
        sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **kw)
        assert sol.extras["structure"] is st
        ref = _fresh(qp)
        np.testing.assert_allclose(sol.x, ref.x, atol=1e-7)
        np.testing.assert_array_equal(st.x0, ref.extras["structure"].x0)
    assert (cache.misses, cache.hits) == (1, 3)
    bad = qp["b"].copy()
    bad[rows[0]] = np.nan                            # the same error as without the cache
    with pytest.raises(tinympc.DataError, match="b.*NaN"):
        qpsolvers.solve_problem(qpsolvers.Problem(**dict(qp, b=bad)), solver="tinympc", **kw)


def test_duals_and_objective_on_first_access_equal_the_eager_ones_of_that_solve():
    # y, z, z_box and obj are computed when first read, from the solve's own data: a later
    # solve with the same structure (new x0) does not change them
    prob, qp, x_index = _eq_case("eq", order="states_first")
    cache = StructureCache()
    kw = dict(structure_cache=cache, **TIGHT)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **kw)
    st = sol.extras["structure"]
    eager = st.qp_point(sol.extras["tinympc_solution"])       # computed now, same data
    v = eager[0]
    obj = float(0.5 * v @ (qp["P"] @ v) + qp["q"] @ v)
    later = dict(qp, b=qp["b"] * 0.5)                          # moves x0 and the f_k
    other = qpsolvers.solve_problem(qpsolvers.Problem(**later), solver="tinympc", **kw)
    assert other.extras["structure"] is st
    for got, want in zip((sol.x, sol.y, sol.z, sol.z_box), eager):
        np.testing.assert_array_equal(got, want)
    assert sol.obj == obj
    assert isinstance(sol, qpsolvers.Solution) and sol.is_optimal(1e-6)
    assert not np.array_equal(other.y, sol.y)
    sol.z_box = None                                 # fields stay assignable
    assert sol.z_box is None


def test_solution_with_lazy_duals_pickles_with_its_values():
    import pickle

    prob, qp, x_index = _eq_case()
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc",
                                  structure_cache=StructureCache(), **TIGHT)
    sol.extras = {}                                  # the solver objects are not the point
    back = pickle.loads(pickle.dumps(sol))
    for name in ("x", "y", "z", "z_box"):
        np.testing.assert_array_equal(getattr(back, name), getattr(sol, name))
    assert back.obj == sol.obj


def test_an_idle_structure_updated_by_its_user_is_not_taken_as_unchanged():
    # the cache's cheap look-up trusts the structure's vectors only while nobody else gave
    # it new ones: a caller updating the structure it got in extras between two calls
    prob, qp, x_index = _eq_case()
    cache = StructureCache()
    kw = dict(structure_cache=cache, **TIGHT)
    first = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **kw)
    st = first.extras["structure"]
    st.update(qp["q"] + 1.0, qp["h"], qp["b"], qp["lb"], qp["ub"])    # by hand, while idle
    again = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **kw)
    assert again.extras["structure"] is st and cache.hits == 1
    np.testing.assert_allclose(again.x, first.x, atol=1e-7)
    np.testing.assert_allclose(again.x, _fresh(qp).x, atol=1e-7)


def test_the_callers_non_canonical_matrices_are_left_as_passed(box_case):
    """Duplicate entries, explicit zeros and unsorted indices in the caller's CSR matrix are
    read as the matrix they sum to, and the caller's arrays are not canonicalized in place."""
    import scipy.sparse as sp
    prob, x0, qp, x_index = box_case
    A = qp["A"].tocoo()
    rng = np.random.default_rng(5)
    # every entry split into two halves, plus an explicit zero; rows in order, columns not
    rows = np.concatenate([A.row, A.row, [0]])
    cols = np.concatenate([A.col, A.col, [A.col[A.row == 0][0]]])
    vals = np.concatenate([A.data / 2, A.data / 2, [0.0]])
    order = np.lexsort((rng.random(rows.size), rows))
    indptr = np.concatenate([[0], np.cumsum(np.bincount(rows, minlength=A.shape[0]))])
    M = sp.csr_matrix((vals[order], cols[order], indptr), shape=A.shape)
    assert not M.has_canonical_format
    kept = (M.data.copy(), M.indices.copy(), M.indptr.copy())
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**dict(qp, A=M)), solver="tinympc",
                                  structure_cache=None, **TIGHT)
    ref = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="clarabel")
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-5)
    for a, b in zip(kept, (M.data, M.indices, M.indptr)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("copies_first", [True, False])
def test_a_bounded_copy_of_a_state_with_a_one_nonzero_b_column_is_solved(copies_first):
    """A double integrator with B = [0; dt] (its inputs look like auxiliaries: one nonzero
    per column) and a bounded zero-cost copy t = x_3 (an output y_k = C x_k with C = I): the
    terminal states' rows were substituted as definitions once the inputs were excluded, and
    the QP was refused (unassigned-variable / irregular-stages). Solved, as Clarabel."""
    n, m, N, dt = 2, 1, 6, 0.1
    A, B = np.array([[1.0, dt], [0.0, 1.0]]), np.array([[0.0], [dt]])
    nx, nu = n * N, m * (N - 1)
    off = n if copies_first else 0                       # states, inputs after the copies
    t_at = 0 if copies_first else nx + nu
    nv = nx + nu + n
    X = lambda k: off + n * k + np.arange(n)             # noqa: E731
    U = lambda k: off + nx + m * k + np.arange(m)        # noqa: E731
    P = np.zeros((nv, nv))
    P[off:off + nx + nu, off:off + nx + nu] = np.eye(nx + nu)
    rows = []
    for i in range(n):
        rows.append({X(0)[i]: 1.0})
    for k in range(N - 1):
        for i in range(n):
            r = {X(k + 1)[i]: 1.0, U(k)[0]: -B[i, 0]}
            for j in range(n):
                r[X(k)[j]] = r.get(X(k)[j], 0.0) - A[i, j]
            rows.append(r)
    for i in range(n):
        rows.append({t_at + i: 1.0, X(2)[i]: -1.0})      # t = x_3
    Aeq = np.zeros((len(rows), nv))
    for r, entries in enumerate(rows):
        for j, v in entries.items():
            Aeq[r, j] = v
    b = np.zeros(len(rows))
    b[:n] = [1.0, 0.0]
    lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
    lb[t_at:t_at + n] = [-5.0, -0.01]                    # the copy's bound: active on x_3,2
    lb[off + nx:off + nx + nu], ub[off + nx:off + nx + nu] = -1.0, 1.0
    qp = dict(P=P, q=np.zeros(nv), A=Aeq, b=b, lb=lb, ub=ub)
    ref = _clarabel(qp)
    assert ref[t_at + 1] == pytest.approx(-0.01, abs=1e-7)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **TIGHT)
    assert sol.found and sol.extras["tinympc_solution"].polished
    np.testing.assert_allclose(sol.x, ref, atol=1e-7)


@pytest.mark.parametrize("extra", ["linked_pair", "copy_with_cost"])
def test_a_separate_problem_beside_the_mpc_one_names_its_variables(box_case, extra):
    """Two variables coupled to no state or input, with an equality row of their own
    (w_1 - w_2 = 0, or t = w - 1 with a cost on t): refused as unassigned-variable naming
    them (before: irregular-stages, "the transition x_7 -> x_8 has 4 dynamics rows, expected
    3": their row was read into the chain's last block)."""
    import scipy.linalg as sl
    prob, x0, qp, x_index = box_case
    nv, k = qp["P"].shape[0], 2 if extra == "linked_pair" else 4
    P = sl.block_diag(np.asarray(qp["P"].todense() if hasattr(qp["P"], "todense") else qp["P"]),
                      np.eye(2) if extra == "linked_pair" else np.diag([0, 0, 2.0, 2.0]))
    rows = np.zeros((1 if extra == "linked_pair" else 2, nv + k))
    if extra == "linked_pair":
        rows[0, nv:nv + 2] = [1.0, -1.0]
        b_extra = [0.0]
    else:
        rows[0, [nv, nv + 2]] = [1.0, -1.0]
        rows[1, [nv + 1, nv + 3]] = [1.0, -1.0]
        b_extra = [1.0, 1.0]
    A_full = np.asarray(qp["A"].todense() if hasattr(qp["A"], "todense") else qp["A"])
    big = dict(qp, P=P, q=np.concatenate([qp["q"], np.zeros(k)]),
               A=np.vstack([np.hstack([A_full, np.zeros((A_full.shape[0], k))]), rows]),
               b=np.concatenate([qp["b"], b_extra]),
               lb=np.concatenate([qp["lb"], np.full(k, -np.inf)]),
               ub=np.concatenate([qp["ub"], np.full(k, np.inf)]))
    if qp.get("G") is not None:
        G = np.asarray(qp["G"].todense() if hasattr(qp["G"], "todense") else qp["G"])
        big["G"] = np.hstack([G, np.zeros((G.shape[0], k))])
    with pytest.raises(tinympc.NotMPCStructuredError) as info:
        qpsolvers.solve_problem(qpsolvers.Problem(**big), solver="tinympc", structure_cache=None)
    assert info.value.rule == "unassigned-variable"
    named = list(range(nv, nv + k))
    assert str(info.value).endswith(f"variables {named} belong to no stage: they are coupled "
                                    "to no state or input (a separate problem beside the MPC "
                                    "one)")
    assert info.value.variables.tolist() == named


def test_x0_as_two_scaled_rows_of_G_is_solved():
    """x_1 = x0 as x_1 <= x0, -x_1 <= -x0 with each row scaled by the caller: (2.5 * -0.46) /
    2.5 is -0.46 by one ulp off, so the two bounds crossed and the QP was primal_infeasible
    (Clarabel: solved). Bounds crossed by rounding are one value."""
    n, m, N = 2, 1, 4
    A, B = np.array([[0.9, 0.2], [0.1, 0.8]]), np.array([[1.0], [0.5]])
    x0 = np.array([0.27, -0.46])
    nx, nv = N * n, N * n + (N - 1) * m
    P = np.eye(nv)
    E, b = np.zeros(((N - 1) * n, nv)), np.zeros((N - 1) * n)
    for k in range(N - 1):
        r = slice(k * n, (k + 1) * n)
        E[r, (k + 1) * n:(k + 2) * n] = np.eye(n)
        E[r, k * n:(k + 1) * n] = -A
        E[r, nx + k * m:nx + (k + 1) * m] = -B
    G, h = np.zeros((2 * n, nv)), np.zeros(2 * n)
    scale = np.array([0.6, 0.5, 2.5, 2.8])
    for i in range(n):
        G[2 * i, i], h[2 * i] = scale[2 * i], scale[2 * i] * x0[i]
        G[2 * i + 1, i], h[2 * i + 1] = -scale[2 * i + 1], -scale[2 * i + 1] * x0[i]
    assert (h[3] / 2.8) != -x0[1] or (h[2] / 2.5) != x0[1]          # the rounding is there
    lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
    lb[nx:], ub[nx:] = -1.0, 1.0
    qp = dict(P=P, q=np.zeros(nv), G=G, h=h, A=E, b=b, lb=lb, ub=ub)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **TIGHT)
    assert sol.found
    np.testing.assert_allclose(sol.x, _clarabel(qp), atol=1e-7)
    np.testing.assert_allclose(sol.x[:n], x0, rtol=1e-15)


@pytest.mark.parametrize("form", ["row", "lb_eq_ub"])
def test_a_terminal_equality_on_one_component_with_a_one_nonzero_b_is_solved(form):
    """x_N,1 = 0 (an equality row or lb = ub) with B = [0; 1]: x_N,2 and the last input are
    the last block's free leaves (the input is in a single row), two of them for n = 2, and
    were taken as x_N; the reading failed and the QP was refused (initial-state, though x_1
    is fixed). A fixed leaf among them makes the ends' data ambiguous: the neighbour's
    dynamics tell x_N."""
    n, m, N = 2, 1, 4
    A, B = np.array([[0.9, 0.2], [0.1, 0.8]]), np.array([[0.0], [1.0]])
    x0 = np.array([0.5, -0.5])
    nx, nv = N * n, N * n + (N - 1) * m
    E, b = np.zeros((N * n, nv)), np.zeros(N * n)
    E[:n, :n], b[:n] = np.eye(n), x0
    for k in range(N - 1):
        r = slice((k + 1) * n, (k + 2) * n)
        E[r, (k + 1) * n:(k + 2) * n] = np.eye(n)
        E[r, k * n:(k + 1) * n] = -A
        E[r, nx + k * m:nx + (k + 1) * m] = -B
    lb, ub = np.full(nv, -np.inf), np.full(nv, np.inf)
    lb[nx:], ub[nx:] = -2.0, 2.0
    last = (N - 1) * n
    if form == "row":
        row = np.zeros((1, nv))
        row[0, last] = 1.0
        E, b = np.vstack([E, row]), np.append(b, 0.0)
    else:
        lb[last] = ub[last] = 0.0
    qp = dict(P=np.eye(nv), q=np.zeros(nv), A=E, b=b, lb=lb, ub=ub)
    sol = qpsolvers.solve_problem(qpsolvers.Problem(**qp), solver="tinympc", **TIGHT)
    assert sol.found and abs(sol.x[last]) <= 1e-9
    np.testing.assert_allclose(sol.x, _clarabel(qp), atol=1e-7)
