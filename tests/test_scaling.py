"""Settings.scaling: ADMM in scaled units (tinympc.scaling), results in the stated ones."""

import warnings

import numpy as np
import pytest

import tinympc
from tinympc.errors import SettingsError
from tinympc.scaling import Scaling

from problems import (clarabel_reference, feasible_x0, random_problem, random_system,
                      stage2_row_problem)

TIGHT = dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)
DUALS = ("dynamics_dual", "x_box_dual", "u_box_dual", "x_halfspace_dual", "u_halfspace_dual")


def badly_weighted(seed, N=12):
    """Weights over six orders of magnitude between components, a state box, halfspaces on
    states and inputs, references: the case the scaling is for."""
    rng = np.random.default_rng(seed)
    n, m = 5, 2
    A, B = random_system(rng, n, m)
    w = np.array([400.0, 100.0, 4.0, 0.25, 1e-2])
    Q = np.diag(w)
    R = np.diag([25.0, 0.04])
    G = rng.standard_normal((2, n))
    Gu = np.array([[1.0, 1.0]])
    return tinympc.MPCProblem(A, B, Q, R, N, Qf=10 * Q, x_min=-1.0, x_max=1.0,
                              u_min=-0.4, u_max=0.5, x_halfspaces=(G / np.linalg.norm(G, axis=1,
                                                                                     keepdims=True),
                                                                   np.full(2, 0.5)),
                              u_halfspaces=(Gu, np.array([0.6])),
                              x_ref=0.2 * rng.standard_normal((N, n)), u_ref=[0.05, -0.02])


def x0_of(prob, seed):
    return feasible_x0(np.random.default_rng(seed), prob, 0.4)


def rel(a, b):
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.parametrize("engine", ["c", "numpy"])
@pytest.mark.parametrize("seed", [0, 1, 3])
def test_scaled_solve_is_the_stated_optimum_with_the_stated_duals(engine, seed):
    prob = badly_weighted(seed)
    x0 = x0_of(prob, seed)
    plain = tinympc.TinyMPC(prob, engine=engine, **TIGHT).solve(x0)
    scaled = tinympc.TinyMPC(prob, engine=engine, scaling="cost", **TIGHT).solve(x0)
    status, x_ref, u_ref, obj, _ = clarabel_reference(prob, x0)
    assert status == "solved" and plain.polished and scaled.polished
    assert scaled.status == "solved"
    assert rel(scaled.u, u_ref) < 1e-7 and rel(scaled.x, x_ref) < 1e-7
    assert abs(scaled.objective - obj) <= 1e-7 * max(1.0, abs(obj))
    for name in DUALS:
        assert rel(getattr(scaled, name), getattr(plain, name)) < 1e-6, name
    # active constraints exist (the comparison is not vacuous)
    assert np.max(np.abs(plain.u_box_dual)) > 1e-6 or np.max(plain.x_halfspace_dual) > 1e-6


def test_unpolished_duals_are_in_the_stated_units():
    prob = badly_weighted(3)
    x0 = x0_of(prob, 3)
    exact = tinympc.TinyMPC(prob, **TIGHT).solve(x0)
    sol = tinympc.TinyMPC(prob, scaling="cost", polishing=False, eps_abs=1e-10, eps_rel=1e-10,
                          max_iter=200000).solve(x0)
    assert not sol.polished and sol.status == "solved"
    for name in ("u_box_dual", "x_box_dual", "x_halfspace_dual", "dynamics_dual"):
        assert rel(getattr(sol, name), getattr(exact, name)) < 1e-4, name


@pytest.mark.parametrize("max_iter", [1, 2, 5])
def test_the_returned_input_is_inside_the_stated_box_at_every_budget(max_iter):
    prob = badly_weighted(4)
    solver = tinympc.TinyMPC(prob, scaling="cost", max_iter=max_iter)
    rng = np.random.default_rng(4)
    for _ in range(5):
        sol = solver.solve(feasible_x0(rng, prob, 3.0))
        assert np.all(sol.u >= prob.u_sets.lower) and np.all(sol.u <= prob.u_sets.upper)


def test_updates_and_warm_starts_are_given_in_the_stated_units():
    prob = badly_weighted(5)
    x0 = x0_of(prob, 5)
    solver = tinympc.TinyMPC(prob, scaling="cost", **TIGHT)
    solver.solve(x0)
    rng = np.random.default_rng(55)
    x_ref = 0.3 * rng.standard_normal((prob.N, prob.n))
    G = rng.standard_normal((1, prob.n))
    A2 = prob.A + 0.01 * rng.standard_normal(prob.A.shape)
    solver.update(x_ref=x_ref, u_max=0.45, x_halfspaces=(G / np.linalg.norm(G), [0.8]), A=A2)
    changed = prob.copy()
    changed.set_model(A=A2)
    changed.set_constraints(u_max=0.45, x_halfspaces=(G / np.linalg.norm(G), [0.8]))
    changed.set_references(x_ref=x_ref)
    sol = solver.solve(x0)
    status, xr, ur, obj, _ = clarabel_reference(changed, x0)
    assert status == "solved" and sol.polished
    assert rel(sol.u, ur) < 1e-7 and rel(sol.x, xr) < 1e-7
    assert np.max(sol.u) <= 0.45
    # a warm start in the stated units: from the optimum, the solve ends at once
    solver.warm_start(x=sol.x, u=sol.u)
    again = solver.solve(x0)
    assert again.polished and again.iterations <= 3 and rel(again.u, ur) < 1e-7


def test_scaling_is_a_setting_that_sets_the_solver_up_anew():
    prob = badly_weighted(6)
    x0 = x0_of(prob, 6)
    solver = tinympc.TinyMPC(prob, **TIGHT)
    plain = solver.solve(x0)
    solver.update_settings(scaling="cost")
    assert solver.settings.scaling == "cost" and solver._p is not solver.problem
    scaled = solver.solve(x0)
    assert rel(scaled.u, plain.u) < 1e-7
    solver.update_settings(scaling="none")
    assert solver._p is solver.problem


def test_the_scales_are_the_weights_square_roots_and_cones_keep_theirs():
    prob = badly_weighted(7)
    sc = Scaling.of(prob, "cost")
    np.testing.assert_allclose(sc.s_x, [20.0, 10.0, 2.0, 0.5, 0.1])
    np.testing.assert_allclose(sc.s_u, [5.0, 0.2])
    assert Scaling.of(prob, "none") is None
    coned = prob.copy()
    coned.set_constraints(u_halfspaces=(np.zeros((0, 2)), np.zeros(0)),
                          x_cones=[([0, 1, 2], 2.0)])
    sc = Scaling.of(coned, "cost")
    np.testing.assert_allclose(sc.s_x, [1.0, 1.0, 1.0, 0.5, 0.1])
    x0 = np.array([0.3, 0.1, 0.4, 0.0, 0.0])
    a = tinympc.TinyMPC(coned, **TIGHT).solve(x0)
    b = tinympc.TinyMPC(coned, scaling="cost", **TIGHT).solve(x0)
    status, xr, ur, obj, _ = clarabel_reference(coned, x0)
    assert status == "solved" and rel(b.u, a.u) < 1e-5 and rel(b.u, ur) < 1e-5


def test_refused_where_the_stated_problem_is_needed(tmp_path):
    prob = random_problem(np.random.default_rng(8), 3, 2, 6)
    with pytest.raises(SettingsError, match=r"^scaling: must be one of 'none', 'cost', got 'ruiz'"):
        tinympc.TinyMPC(prob, scaling="ruiz")
    tv = tinympc.MPCProblem(np.stack([np.eye(3)] * 5), np.ones((3, 2)), np.eye(3), np.eye(2), 6,
                            Qf=np.eye(3))
    with pytest.raises(SettingsError, match="^scaling: generated code for a time-varying "
                                            "problem .* runs the problem as stated"):
        tinympc.TinyMPC(tv, scaling="cost").codegen(str(tmp_path / "gen"))
    with pytest.raises(SettingsError,
                       match="^scaling: solve_batch and simulate_batch run the problem"):
        tinympc.solve_batch(prob, np.zeros((2, 3)), settings=tinympc.Settings(scaling="cost"))


def test_osqp_scaling_count_is_ignored_and_ours_accepted():
    from tinympc.options import settings_from_osqp
    with pytest.warns(UserWarning, match="scaling"):
        assert settings_from_osqp({"scaling": 10}) == {}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert settings_from_osqp({"scaling": "cost"}) == {"scaling": "cost"}


def test_cvxpy_takes_the_scaling_option():
    cp = pytest.importorskip("cvxpy")
    import tinympc.cvxpy_plugin  # noqa: F401  (registers TINYMPC)
    prob = badly_weighted(9, N=8)
    x0 = x0_of(prob, 9)
    qp = tinympc.to_qp(prob, x0)
    v = cp.Variable(qp.P.shape[0])
    cons = [qp.A @ v == qp.b, qp.G @ v <= qp.h, v >= qp.lb, v <= qp.ub]
    problem = cp.Problem(cp.Minimize(0.5 * cp.quad_form(v, qp.P) + qp.q @ v), cons)
    problem.solve(solver="TINYMPC", scaling="cost", eps_abs=1e-8, eps_rel=1e-8)
    ref = tinympc.TinyMPC(prob, **TIGHT).solve(x0)
    assert problem.status == "optimal"
    assert rel(v.value[qp.u_index], ref.u) < 1e-6


def test_cones_given_later_on_scaled_components_are_refused_by_name():
    """A cone needs one scale on its components: cones added by update() on components the
    scaling chose are a SettingsError naming scaling and the side, and the solver keeps its
    problem."""
    prob = badly_weighted(10)
    solver = tinympc.TinyMPC(prob, scaling="cost")
    with pytest.raises(SettingsError, match=r"^scaling: x_cones on components the scaling "
                                            r"chose .*set scaling='none'"):
        solver.update(x_cones=[([0, 1, 2], 2.0)])
    with pytest.raises(SettingsError, match=r"^scaling: u_cones on components"):
        solver.update(u_cones=[([0, 1], 1.0)], A=2 * prob.A)
    assert solver.problem.x_cones.num_cones == solver.problem.u_cones.num_cones == 0
    np.testing.assert_array_equal(solver.problem.A, prob.A)
    x0 = x0_of(prob, 10)
    ref = tinympc.TinyMPC(prob, **TIGHT).solve(x0)
    solver.update_settings(**TIGHT)
    assert rel(solver.solve(x0).u, ref.u) < 1e-7


@pytest.mark.parametrize("engine", ["c", "numpy"])
def test_x0_is_checked_in_the_stated_units(engine):
    """With scaling="cost" the core sees x0 in its scaled units, where the relative primal
    tolerance grows with the scaled |x0|; the stated problem's check (stated units) still
    decides: a first transition that misses a stage-2 row by 5e-3 (stated tolerance 2e-3,
    scaled one 2.1e-2) is primal infeasible, with its reason, as without scaling."""
    prob = stage2_row_problem()
    x0 = np.array([1.0, 0.605])            # x_2,2 >= 0.605 - 0.1 = 0.505 > 0.5
    for scaling in ("none", "cost"):
        solver = tinympc.TinyMPC(prob, engine=engine, scaling=scaling)
        st = solver.settings
        assert st.abs_pri_tol + st.rel_pri_tol * 1.0 < 5e-3 < \
            st.abs_pri_tol + st.rel_pri_tol * 20.0          # the scaled x0's largest entry
        sol = solver.solve(x0)
        assert sol.status == "primal_infeasible" and not sol.polished, scaling
        assert sol.reason.startswith("the first transition cannot reach"), sol.reason
        assert np.all(np.abs(sol.u) <= 1.0)
