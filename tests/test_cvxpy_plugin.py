"""The CVXPY plugin: prob.solve(solver="TINYMPC") against CLARABEL and OSQP."""

import os
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest

cp = pytest.importorskip("cvxpy")

import tinympc  # noqa: E402
from cvxpy.error import SolverError  # noqa: E402
from tinympc.cvxpy_plugin import TINYMPC  # noqa: E402

import cvxpy_mpc_styles as styles  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TIGHT = dict(eps_abs=1e-8, eps_rel=1e-8, max_iter=10000)       # TINYMPC in agreement tests
OSQP_TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=200000)


def _run(code):
    """Run ``code`` in a fresh interpreter with this worktree first on sys.path, without the
    interpreter-start registration (tests/test_autoregister.py covers that), so the order of
    the imports matters."""
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""),
               TINYMPC_AUTOREGISTER="0")
    res = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, env=env, cwd=ROOT, timeout=120)
    assert res.returncode == 0, res.stderr
    return res.stdout


# --------------------------------------------------------------------- registration
def test_import_tinympc_then_cvxpy_registers_lazily():
    out = _run("""
        import sys, tinympc
        print("cvxpy imported by tinympc:", "cvxpy" in sys.modules)
        import cvxpy as cp
        print("TINYMPC" in cp.installed_solvers())
        from cvxpy.reductions.solvers import defines
        print(type(defines.SOLVER_MAP_QP["TINYMPC"]).__name__, "TINYMPC" in defines.QP_SOLVERS,
              "TINYMPC" in defines.INSTALLED_SOLVERS)
        print(any(type(f).__name__ == "_ImportHook" and f.name == "cvxpy" for f in sys.meta_path))
    """)
    assert out.split("\n")[:4] == ["cvxpy imported by tinympc: False", "True",
                                   "TINYMPC True True", "False"]


def test_import_cvxpy_then_tinympc_registers_at_once():
    out = _run("""
        import cvxpy as cp
        print("TINYMPC" in cp.installed_solvers())
        import tinympc
        print("TINYMPC" in cp.installed_solvers(), cp.installed_solvers().count("TINYMPC"))
        x = cp.Variable(2)
        try:
            cp.Problem(cp.Minimize(cp.sum_squares(x) + x[0]), [x <= 1]).solve(solver="TINYMPC")
        except cp.error.SolverError as exc:
            print("SolverError")
    """)
    assert out.split("\n")[:3] == ["False", "True 1", "SolverError"]


def test_import_without_cvxpy_installed():
    out = _run("""
        import importlib.machinery as m, sys
        find = m.PathFinder.find_spec
        def hidden(name, path=None, target=None):
            return None if name.split(".")[0] == "cvxpy" else find(name, path, target)
        m.PathFinder.find_spec = hidden
        import tinympc
        print("cvxpy" in sys.modules, any(type(f).__name__ == "_ImportHook" and f.name == "cvxpy"
                                            for f in sys.meta_path))
        print(tinympc.cvxpy_plugin.autoregister())
        try:
            import cvxpy
        except ModuleNotFoundError:
            print("no cvxpy")
    """)
    assert out.split("\n")[:3] == ["False False", "unavailable", "no cvxpy"]


def test_registered_in_this_process():
    assert "TINYMPC" in cp.installed_solvers()
    assert tinympc.cvxpy_plugin.is_registered()
    assert tinympc.cvxpy_plugin.register() is True            # idempotent
    assert cp.installed_solvers().count("TINYMPC") == 1


def test_verbose_prints_what_detection_found(capsys):
    prob, _ = styles.cols_list(styles.system())
    prob.solve(solver="TINYMPC", verbose=True)
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "MPC structure detected" in ln)
    assert line.startswith("tinympc: MPC structure detected in ")
    assert "states" in line and "inputs" in line and "stages" in line
    prob.solve(solver="TINYMPC")
    assert "MPC structure detected" not in capsys.readouterr().out


# ------------------------------------------------------------------------- options
def test_unknown_option_is_a_solver_error():
    prob, _ = styles.cols_list(styles.system())
    with pytest.raises(SolverError, match="no_such_option"):
        prob.solve(solver="TINYMPC", no_such_option=3)
    with pytest.raises(SolverError, match="max_iter"):
        prob.solve(solver="TINYMPC", max_iter=-1)


def test_settings_from_osqp_names():
    from tinympc.cvxpy_plugin.solver import settings_from_options
    opts = settings_from_options({"eps_abs": 1e-6, "rho": 0.5, "adaptive_rho": False,
                                  "warm_starting": False, "time_limit": 2.0, "max_iter": 7})
    st = tinympc.Settings(**opts)
    assert (st.abs_pri_tol, st.abs_dua_tol, st.rel_pri_tol) == (1e-6, 1e-6, 1e-5)
    assert (st.rho, st.adaptive_rho, st.warm_start, st.time_limit, st.max_iter) == \
        (0.5, False, False, 2.0, 7)
    defaults = tinympc.Settings(**settings_from_options({}))
    assert (defaults.abs_pri_tol, defaults.rel_dua_tol, defaults.max_iter) == (1e-5, 1e-5, 10000)
    with pytest.warns(UserWarning, match="sigma"):
        settings_from_options({"sigma": 1e-6})
    assert tinympc.Settings(**settings_from_options({"polish": False})).polishing is False


# ----------------------------------------------------------- MPC styles vs CLARABEL
def _snapshot(prob):
    values = [np.array(v.value, dtype=float) for v in prob.variables()]
    duals = [np.array(c.dual_value, dtype=float) for c in prob.constraints]
    return prob.value, values, duals


def _assert_agree(prob, ref, tol=1e-4, duals=True):
    val, values, dual_values = ref
    assert prob.value == pytest.approx(val, rel=tol, abs=tol)
    for v, ref_v in zip(prob.variables(), values):
        np.testing.assert_allclose(v.value, ref_v, atol=tol, rtol=tol, err_msg=v.name())
    if duals:
        for c, ref_d in zip(prob.constraints, dual_values):
            np.testing.assert_allclose(c.dual_value, ref_d, atol=tol * max(1.0, np.max(np.abs(
                ref_d), initial=0.0)), rtol=tol, err_msg=str(c))


@pytest.mark.parametrize("style", list(styles.STYLES))
def test_style_agrees_with_clarabel_and_osqp(style):
    prob, _ = styles.STYLES[style](styles.system())
    prob.solve(solver="CLARABEL")
    assert prob.status == "optimal"
    ref = _snapshot(prob)
    prob.solve(solver="OSQP", **OSQP_TIGHT)
    osqp_value = prob.value
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "optimal"
    _assert_agree(prob, ref)
    assert prob.value == pytest.approx(osqp_value, rel=1e-4)
    stats = prob.solver_stats
    assert stats.solver_name == "TINYMPC"
    assert stats.num_iters > 0 and stats.solve_time > 0 and stats.setup_time > 0
    assert stats.extra_stats["status"] == "solved"
    assert isinstance(stats.extra_stats["problem"], tinympc.MPCProblem)


def test_instance_works_like_the_name():
    prob, _ = styles.stacked_matrix_form(styles.system())
    prob.solve(solver="CLARABEL")
    ref = _snapshot(prob)
    prob.solve(solver=TINYMPC(), **TIGHT)
    assert prob.status == "optimal"
    _assert_agree(prob, ref)


def test_same_call_site_for_osqp_and_tinympc():
    prob, _ = styles.stacked_matrix_form(styles.system())
    values = {}
    for name in ("OSQP", "TINYMPC"):
        prob.solve(solver=name, eps_abs=1e-8, eps_rel=1e-8, max_iter=100000, rho=0.1,
                   adaptive_rho=True, time_limit=100.0, verbose=False)
        assert prob.status == "optimal"
        values[name] = prob.variables()[0].value.copy()
    np.testing.assert_allclose(values["TINYMPC"], values["OSQP"], atol=1e-5)


# --------------------------------------------------------------------------- statuses
def test_max_iter_is_user_limit_with_values():
    prob, _ = styles.stacked_matrix_form(styles.system())
    prob.solve(solver="TINYMPC", eps_abs=1e-12, eps_rel=1e-12, max_iter=3, warm_start=False,
               polishing=False)
    assert prob.status == "user_limit"
    assert prob.solver_stats.num_iters == 3
    assert prob.solver_stats.extra_stats["status"] == "max_iter_reached"
    assert all(v.value is not None for v in prob.variables())
    assert np.isfinite(prob.value)


def test_time_limit_is_user_limit():
    prob, _ = styles.stacked_matrix_form(styles.system())
    prob.solve(solver="TINYMPC", eps_abs=1e-14, eps_rel=1e-14, max_iter=10 ** 7,
               time_limit=1e-6)
    assert prob.status == "user_limit"
    assert prob.solver_stats.extra_stats["status"] == "time_limit_reached"


def test_inaccurate_when_close_to_the_tolerance():
    prob, _ = styles.stacked_matrix_form(styles.system())
    opts = dict(eps_abs=1e-6, eps_rel=1e-6, adaptive_rho=False, polishing=False)
    prob.solve(solver="TINYMPC", max_iter=100000, **opts)
    k = prob.solver_stats.num_iters
    assert prob.status == "optimal" and k > 2
    prob.solve(solver="TINYMPC", max_iter=k - 1, warm_start=False, **opts)
    extra = prob.solver_stats.extra_stats
    assert extra["status"] == "max_iter_reached"
    assert prob.status == "optimal_inaccurate"


def test_infeasible_terminal_constraint():
    d = styles.system()
    prob, params = styles.terminal_equality(d)
    params["x0"].value = 50.0 * d["x0"]      # |u| <= 10 cannot reach x_N = 0 from here
    prob.solve(solver="CLARABEL")
    assert prob.status == "infeasible"
    prob.solve(solver="TINYMPC", eps_abs=1e-6, eps_rel=1e-6, max_iter=100000)
    assert prob.status == "infeasible"
    assert prob.value == np.inf
    assert all(v.value is None for v in prob.variables())


def test_infeasible_initial_state():
    d = styles.system()
    prob, params = styles.stacked_matrix_form(d)
    params["x0"].value = np.array([5.0, 0.0, 0.0])     # outside x's bounds at stage 1
    prob.solve(solver="CLARABEL")
    assert prob.status == "infeasible"
    prob.solve(solver="TINYMPC")
    assert prob.status == "infeasible"



def test_halfspace_rows_with_no_common_point_are_infeasible():
    """a'x_6 >= lo and a'x_6 <= 0.4: each row meets the (absent) box, together they do not
    for lo = 0.5; a Parameter moves lo across 0.4 and back on the same setup."""
    d = styles.system()
    n, N = d["A"].shape[0], 10
    a = np.ones(n)
    lo = cp.Parameter()
    x, u = cp.Variable((n, N)), cp.Variable((d["B"].shape[1], N - 1))
    cons = [x[:, 0] == d["x0"], x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            a @ x[:, 5] >= lo, a @ x[:, 5] <= 0.4]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)), cons)
    for value, status in ((0.3, "optimal"), (0.5, "infeasible"), (0.35, "optimal")):
        lo.value = value
        prob.solve(solver="CLARABEL")
        assert prob.status == status
        ref = prob.value
        prob.solve(solver="TINYMPC", **TIGHT)
        assert prob.status == status, value
        if status == "optimal":
            assert prob.value == pytest.approx(ref, rel=1e-7)
            assert a @ x.value[:, 5] <= 0.4 + 1e-8
        else:
            assert prob.value == np.inf


def test_a_feasible_resolve_after_an_infeasible_one_starts_cold():
    """ADMM's duals grow without bound on an infeasible problem: the warm start after one is
    a cold start, so the next feasible Parameter value takes what it takes cold."""
    d = styles.system()
    prob, params = styles.terminal_equality(d)
    params["x0"].value = d["x0"]
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "optimal"
    cold = prob.solver_stats.num_iters
    sol_cold = {v.name(): v.value.copy() for v in prob.variables()}
    params["x0"].value = 50.0 * d["x0"]          # x_N = 0 cannot be reached
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "infeasible"
    params["x0"].value = d["x0"]
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "optimal"
    assert prob.solver_stats.num_iters == cold
    for v in prob.variables():
        np.testing.assert_allclose(v.value, sol_cold[v.name()], atol=1e-12)


@pytest.mark.parametrize("terminal", ["all", "velocities", "one"])
def test_decoupled_subsystems_with_a_fixed_terminal_state(terminal):
    """Two double integrators (block-diagonal A and B) with x_N (or part of it) fixed: both
    ends of the horizon are fixed variables, one cluster of them per subsystem."""
    dt, n, m, N = 0.1, 4, 2, 15
    A = np.array([[1, 0, dt, 0], [0, 1, 0, dt], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    B = np.array([[0.5 * dt ** 2, 0], [0, 0.5 * dt ** 2], [dt, 0], [0, dt]])
    x, u = cp.Variable((n, N)), cp.Variable((m, N - 1))
    end = {"all": x[:, -1] == 0, "velocities": x[2:, -1] == 0, "one": x[0, -1] == 0}[terminal]
    cons = [x[:, 0] == [2.0, 1.0, -1.0, 0.5], x[:, 1:] == A @ x[:, :-1] + B @ u,
            cp.abs(u) <= 5, end]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)), cons)
    prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    ref = _snapshot(prob)
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.status == "optimal"
    assert prob.solver_stats.extra_stats["structure"].n == n
    _assert_agree(prob, ref, tol=1e-6)


def test_initial_state_leaving_the_box_on_a_resolve_is_infeasible():
    """The cheap re-solve (same matrices, only x0 moved) still sees an x0 outside the
    stage-1 box, and the next feasible x0 is solved again, with the same setup."""
    d = styles.system()
    prob, params = styles.stacked_matrix_form(d)
    ref, ref_params = styles.stacked_matrix_form(d)            # Clarabel's, apart
    for x0, status in (([1.5, 1.0, -1.0], "optimal"), ([5.0, 0.0, 0.0], "infeasible"),
                       ([1.0, -0.5, 0.5], "optimal"), ([0.0, 0.0, -3.2], "infeasible"),
                       ([0.2, 0.1, 0.0], "optimal")):
        params["x0"].value = ref_params["x0"].value = np.array(x0)
        prob.solve(solver="TINYMPC", **TIGHT)
        assert prob.status == status, x0
        assert prob.solver_stats.extra_stats["setups"] == 1
        if status == "optimal":
            ref.solve(solver="CLARABEL")
            _assert_agree(ref, _snapshot(prob))
        else:
            assert all(v.value is None for v in prob.variables())


# ------------------------------------------------------------------ DPP re-solves
def test_parameter_resolve_reuses_setup_and_agrees_with_fresh_solve():
    d = styles.system()
    prob, params = styles.tracking_parameter(d)
    prob.solve(solver="TINYMPC", **TIGHT)
    entry = prob._solver_cache["TINYMPC"]
    solver, caches = entry.solver, entry.solver.caches
    assert prob.solver_stats.extra_stats["setup_reused"] is False
    rng = np.random.default_rng(3)
    for step in range(3):
        new_x0 = d["x0"] + 0.3 * rng.standard_normal(3)
        new_ref = params["x_ref"].value + 0.1 * rng.standard_normal(params["x_ref"].shape)
        params["x0"].value, params["x_ref"].value = new_x0, new_ref
        prob.solve(solver="TINYMPC", **TIGHT)
        assert prob.status == "optimal"
        extra = prob.solver_stats.extra_stats
        assert extra["setup_reused"] is True and extra["setups"] == 1
        assert prob._solver_cache["TINYMPC"].solver is solver
        assert solver.caches is caches                    # no new Riccati caches
        assert prob.solver_stats.setup_time == 0.0
        fresh, fresh_params = styles.tracking_parameter(d)
        fresh_params["x0"].value, fresh_params["x_ref"].value = new_x0, new_ref
        fresh.solve(solver="CLARABEL")
        _assert_agree(prob, _snapshot(fresh))


def test_resolve_warm_start_saves_iterations():
    d = styles.system()
    prob, params = styles.stacked_matrix_form(d)
    opts = dict(eps_abs=1e-6, eps_rel=1e-6, max_iter=100000, shift_warm_start=False)
    prob.solve(solver="TINYMPC", **opts)
    cold = prob.solver_stats.num_iters
    params["x0"].value = d["x0"] * 1.001
    prob.solve(solver="TINYMPC", **opts)
    assert prob.solver_stats.extra_stats["setup_reused"]
    assert prob.solver_stats.num_iters < cold



def test_resolve_recomputes_only_the_vectors_as_cvxpy_would():
    """A DPP re-solve whose matrices no Parameter enters: the data of TINYMPC's ``apply`` has
    the first call's matrices and CVXPY's vectors (to rounding) at the new values."""
    from cvxpy.reductions.solvers.qp_solvers.qp_solver import QpSolver
    import cvxpy.settings as s

    d = styles.system()
    prob, params = styles.tracking_parameter(d)
    prob.solve(solver="TINYMPC", **TIGHT)
    first, chain, _ = prob.get_problem_data("TINYMPC")
    param_prob = first[s.PARAM_PROB]
    rng = np.random.default_rng(7)
    for _ in range(2):
        params["x0"].value = d["x0"] + 0.3 * rng.standard_normal(3)
        params["x_ref"].value = rng.standard_normal(params["x_ref"].shape)
        data, inv = chain.solver.apply(param_prob)
        ref, ref_inv = QpSolver.apply(chain.solver, param_prob)       # CVXPY's own
        for key in (s.P, s.A, s.F):
            assert data[key] is first[key]
            assert (data[key] != ref[key]).nnz == 0
        for key in (s.Q, s.B, s.G):
            np.testing.assert_allclose(data[key], ref[key], rtol=1e-13, atol=1e-13)
        assert not np.array_equal(data[s.B], first[s.B])        # x0 and x_ref are in b
        assert float(inv[s.OFFSET]) == pytest.approx(float(ref_inv[s.OFFSET]), rel=1e-13)
        assert inv[chain.solver.EQ_CONSTR] == ref_inv[chain.solver.EQ_CONSTR]
        prob.solve(solver="TINYMPC", **TIGHT)
        tiny = _snapshot(prob)
        prob.solve(solver="CLARABEL")
        _assert_agree(prob, tiny)


def test_resolves_with_parameters_in_the_linear_cost_offset_and_bounds():
    """Re-solves whose Parameters move the linear cost (a state weight vector), the
    objective's constant and an input bound: the values and duals agree with Clarabel's, the
    setup is reused."""
    d = styles.system()
    prob, params = styles.input_reference_linear(d)
    qlin = cp.Parameter(3, name="qlin", value=np.zeros(3))
    const = cp.Parameter(name="const", value=0.0)
    u_hi = cp.Parameter(2, name="u_hi", nonneg=True, value=d["u_max"])
    x, u = (next(v for v in prob.variables() if v.name() == name) for name in ("x", "u"))
    prob = cp.Problem(cp.Minimize(prob.objective.expr + cp.sum(qlin @ x[:, 1:]) + const),
                      prob.constraints + [u <= cp.reshape(u_hi, (2, 1), order="F")
                                          @ np.ones((1, u.shape[1]))])
    assert prob.is_dpp()
    rng = np.random.default_rng(11)
    for step in range(4):
        params["x0"].value = d["x0"] * (1.0 - 0.2 * step)
        params["u_ref"].value = rng.uniform(-0.5, 0.5, 2)
        qlin.value, const.value = rng.standard_normal(3), float(rng.uniform(-5, 5))
        u_hi.value = d["u_max"] * rng.uniform(0.3, 1.0, 2)
        prob.solve(solver="TINYMPC", **TIGHT)
        assert prob.status == "optimal"
        assert prob.solver_stats.extra_stats["setups"] == 1
        tiny = _snapshot(prob)
        ref = cp.Problem(prob.objective, prob.constraints)
        ref.solve(solver="CLARABEL")
        _assert_agree(ref, tiny)


def test_a_map_that_does_not_reproduce_cvxpys_data_is_not_used(monkeypatch):
    """The re-application is checked against CVXPY's data on the first call: a map that
    does not reproduce it (here: perturbed by 1e-9) leaves CVXPY's apply on every call, and
    the answers stay Clarabel's."""
    from cvxpy.reductions.solvers.qp_solvers.qp_solver import QpSolver
    import cvxpy.settings as s
    from tinympc.cvxpy_plugin import codegen
    from tinympc.cvxpy_plugin.solver import _Reapply

    original = codegen.QPVectors.all

    def perturbed(self, p):
        out = original(self, p)
        return dict(out, b=out["b"] + 1e-9)

    monkeypatch.setattr(codegen.QPVectors, "all", perturbed)
    d = styles.system()
    prob, params = styles.tracking_parameter(d)
    prob.solve(solver="TINYMPC", **TIGHT)
    first, chain, _ = prob.get_problem_data("TINYMPC")
    param_prob = first[s.PARAM_PROB]
    assert _Reapply.of(param_prob) is None
    params["x0"].value = d["x0"] * 0.8
    data, _ = chain.solver.apply(param_prob)
    ref, _ = QpSolver.apply(chain.solver, param_prob)
    assert data[s.A] is not first[s.A]                  # CVXPY's, built anew
    np.testing.assert_array_equal(data[s.B], ref[s.B])
    prob.solve(solver="TINYMPC", **TIGHT)
    tiny = _snapshot(prob)
    prob.solve(solver="CLARABEL")
    _assert_agree(prob, tiny)


def test_a_parameter_in_a_matrix_keeps_cvxpys_data_on_every_solve():
    from cvxpy.reductions.solvers.qp_solvers.qp_solver import QpSolver
    import cvxpy.settings as s

    d = styles.system()
    A_par = cp.Parameter((3, 3), value=d["A"], name="A")
    x0 = cp.Parameter(3, value=d["x0"], name="x0")
    x, u = cp.Variable((3, styles.N), name="x"), cp.Variable((2, styles.N - 1), name="u")
    cost = (cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["Qf_half"] @ x[:, -1])
            + cp.sum_squares(d["R_half"] @ u))
    prob = cp.Problem(cp.Minimize(cost), [x[:, 0] == x0, x[:, 1:] == A_par @ x[:, :-1]
                                          + d["B"] @ u, cp.abs(u) <= d["u_max"][:, None]])
    prob.solve(solver="TINYMPC", **TIGHT)
    first, chain, _ = prob.get_problem_data("TINYMPC")
    A_par.value = 0.97 * d["A"]
    data, _ = chain.solver.apply(first[s.PARAM_PROB])
    ref, _ = QpSolver.apply(chain.solver, first[s.PARAM_PROB])
    assert data[s.A] is not first[s.A]
    assert abs(data[s.A] - ref[s.A]).max() == 0.0
    assert abs(data[s.A] - first[s.A]).max() > 1e-3
    prob.solve(solver="TINYMPC", **TIGHT)
    tiny = _snapshot(prob)
    prob.solve(solver="CLARABEL")
    _assert_agree(prob, tiny)


# ---------------------------------------------------------------- not MPC-structured
def _not_mpc_problems():
    rng = np.random.default_rng(0)
    x = cp.Variable(4)
    lp = cp.Problem(cp.Minimize(np.ones(4) @ x), [x >= 0, cp.sum(x) == 1, x[0] <= 0.5])
    F = rng.standard_normal((6, 3))
    Sigma = F @ F.T + 0.1 * np.eye(6)
    w = cp.Variable(6)
    portfolio = cp.Problem(cp.Minimize(cp.quad_form(w, Sigma) - rng.random(6) @ w),
                           [cp.sum(w) == 1, w >= 0])
    prob, _ = styles.cols_vectorized(styles.system())
    xv = prob.variables()[0]
    coupled = cp.Problem(prob.objective,
                         prob.constraints + [xv[0, 1] + xv[0, 4] <= 1.0])
    return {"lp": lp, "portfolio": portfolio, "coupled_stages": coupled}


@pytest.mark.parametrize("name", ["lp", "portfolio", "coupled_stages"])
def test_not_mpc_structured_is_a_clear_solver_error(name):
    prob = _not_mpc_problems()[name]
    with pytest.raises(SolverError, match="not MPC-structured") as info:
        prob.solve(solver="TINYMPC")
    assert isinstance(info.value.__cause__, tinympc.NotMPCStructuredError)
    assert str(info.value).startswith("TINYMPC: not MPC-structured (")


# ------------------------------------------------ CVXPY's own solver_test_helpers
def _helper_cases():
    from cvxpy.tests import solver_test_helpers as sth
    return {name: getattr(sth, name) for name in
            ("lp_0", "lp_1", "lp_2", "lp_3", "lp_4", "lp_5", "lp_6", "lp_7", "qp_0",
             "lp_bound_attr", "qp_bound_attr")}


@pytest.mark.parametrize("case", list(_helper_cases()))
def test_cvxpy_solver_test_helpers_solved_or_clear_error(case):
    helper = _helper_cases()[case]()
    try:
        helper.solve("TINYMPC", **TIGHT)
    except SolverError as exc:
        assert isinstance(exc.__cause__, tinympc.NotMPCStructuredError), repr(exc)
        return
    # Solved: it must be the right answer (status, objective, values, duals).
    assert helper.prob.status in ("optimal", "infeasible", "unbounded")
    if helper.expect_val is not None:
        helper.verify_objective(4)
    helper.verify_primal_values(4)
    helper.verify_dual_values(4)


def test_cvxpy_qp_parameter_update_solved_or_clear_error():
    from cvxpy.tests.solver_test_helpers import StandardTestQPs
    try:
        StandardTestQPs.test_qp_parameter_update("TINYMPC", **TIGHT)
    except SolverError as exc:
        assert isinstance(exc.__cause__, tinympc.NotMPCStructuredError), repr(exc)


# ---------------------------------------------------------------------- compare
def test_compare_table(capsys):
    prob, _ = styles.stacked_matrix_form(styles.system())
    rows = tinympc.compare(prob, options={"TINYMPC": TIGHT, "OSQP": OSQP_TIGHT})
    out = capsys.readouterr().out
    assert [r.solver for r in rows] == ["TINYMPC", "OSQP", "CLARABEL"]
    assert rows.reference == "CLARABEL"
    for header in ("status", "objective", "max viol", "distance", "solve [ms]", "total [ms]",
                   "iters"):
        assert header in out
    t, o, c = rows
    assert t.status == o.status == c.status == "optimal"
    assert c.distance == 0.0 and t.distance < 1e-4 and o.distance < 1e-4
    assert t.objective == pytest.approx(c.objective, rel=1e-6)
    assert t.max_violation < 1e-6 and t.iterations > 0 and 0 < t.solve_time <= t.total_time
    for r in (t, o):
        for v in prob.variables():
            np.testing.assert_allclose(r.values[v.id], c.values[v.id], atol=1e-4)


def test_compare_leaves_the_problem_as_the_user_had_it():
    prob, _ = styles.stacked_matrix_form(styles.system())
    prob.solve(solver="TINYMPC", **TIGHT)
    entry = prob._solver_cache["TINYMPC"]
    setups, x0 = entry.setups, entry.structure.x0.copy()
    values = [v.value.copy() for v in prob.variables()]
    duals = [np.array(c.dual_value, dtype=float) for c in prob.constraints]
    status, value, iters = prob.status, prob.value, prob.solver_stats.num_iters
    rows = tinympc.compare(prob, solvers=("CLARABEL", "TINYMPC", "OSQP"), verbose=False)
    assert rows.reference == "CLARABEL" and rows.row("TINYMPC").status == "optimal"
    assert prob.solver_stats.solver_name == "TINYMPC"       # not OSQP, the last of the table
    assert (prob.status, prob.value, prob.solver_stats.num_iters) == (status, value, iters)
    for v, old in zip(prob.variables(), values):
        np.testing.assert_array_equal(v.value, old)
    for c, old in zip(prob.constraints, duals):
        np.testing.assert_array_equal(c.dual_value, old)
    assert prob._solver_cache["TINYMPC"] is entry and entry.setups == setups
    np.testing.assert_array_equal(entry.structure.x0, x0)
    # a problem never solved stays unsolved
    fresh, _ = styles.cols_vectorized(styles.system())
    tinympc.compare(fresh, solvers=("CLARABEL",), verbose=False)
    assert fresh.status is None and all(v.value is None for v in fresh.variables())


def test_compare_reports_errors_as_rows():
    lp = _not_mpc_problems()["lp"]
    rows = tinympc.compare(lp, verbose=False)
    t = rows.row("TINYMPC")
    assert t.status == "error" and "not MPC-structured" in t.error
    assert rows.row("CLARABEL").status == "optimal"
    assert "TINYMPC: SolverError" in rows.table()


def test_new_matrices_redo_the_setup():
    d = styles.system()
    A_par = cp.Parameter((3, 3), value=d["A"], name="A")
    x0 = cp.Parameter(3, value=d["x0"])
    x, u = cp.Variable((3, styles.N)), cp.Variable((2, styles.N - 1))
    cost = (cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["Qf_half"] @ x[:, -1])
            + cp.sum_squares(d["R_half"] @ u))
    prob = cp.Problem(cp.Minimize(cost), [x[:, 0] == x0, x[:, 1:] == A_par @ x[:, :-1] + d["B"] @ u,
                                          cp.abs(u) <= d["u_max"][:, None]])
    prob.solve(solver="TINYMPC", **TIGHT)
    assert prob.solver_stats.extra_stats["setups"] == 1
    A_par.value = 0.98 * d["A"]
    prob.solve(solver="TINYMPC", **TIGHT)
    extra = prob.solver_stats.extra_stats
    assert extra["setup_reused"] is False and extra["setups"] == 2
    np.testing.assert_allclose(extra["problem"].A, 0.98 * d["A"], atol=1e-12)
    tiny = _snapshot(prob)
    prob.solve(solver="CLARABEL")
    _assert_agree(prob, tiny)


def test_maximize_and_constant_offset():
    prob, _ = styles.cols_vectorized(styles.system())
    flipped = cp.Problem(cp.Maximize(3.0 - prob.objective.expr), prob.constraints)
    flipped.solve(solver="CLARABEL")
    ref = _snapshot(flipped)
    flipped.solve(solver="TINYMPC", **TIGHT)
    assert flipped.status == "optimal"
    _assert_agree(flipped, ref)


# ------------------------------------------------------- messages in CVXPY's terms
def test_a_variable_in_no_stage_is_named_as_cvxpy_names_it():
    d = styles.system()
    prob, _ = styles.cols_vectorized(d)
    w = cp.Variable(2, name="w")
    prob = cp.Problem(prob.objective + cp.Minimize(cp.sum_squares(w)),
                      prob.constraints + [w >= -1, w <= 3])
    with pytest.raises(SolverError) as info:
        prob.solve(solver="TINYMPC")
    message = str(info.value)
    assert message.startswith("TINYMPC: not MPC-structured (unassigned-variable): variables w[0], "
                              "w[1] belong to no stage")
    cause = info.value.__cause__
    assert isinstance(cause, tinympc.NotMPCStructuredError)
    assert cause.rule == "unassigned-variable" and str(cause) in message
    assert len(cause.variables) == 2


def _assert_polished_as_clarabel(prob, u, u_bound):
    """TINYMPC at CVXPY's defaults: optimal, polished, equal to Clarabel (tight) to 1e-7 in
    the value, the variables and the duals, on a problem whose input box |u| <= u_bound is
    active at the optimum."""
    prob.solve(solver="CLARABEL", **CLARABEL_TIGHT)
    ref = _snapshot(prob)
    assert np.max(np.abs(u.value)) > u_bound - 1e-7          # the input box is active
    prob.solve(solver="TINYMPC")
    assert prob.status == "optimal" and prob.solver_stats.extra_stats["polished"]
    _assert_agree(prob, ref, tol=1e-7)


def _double_integrators(axes, b_column):
    dt = 0.1
    A = np.kron(np.eye(axes), np.array([[1.0, dt], [0.0, 1.0]]))
    return A, np.kron(np.eye(axes), np.array(b_column, dtype=float).reshape(2, 1) * dt)


@pytest.mark.parametrize("b_column", [[0.0, 1.0], [0.05, 1.0]])
@pytest.mark.parametrize("cost", ["waypoint", "partial_tracking"])
def test_double_integrator_with_a_cost_on_some_states_is_solved(cost, b_column):
    """A B with one nonzero per column (B = [0; dt]) classes the inputs as auxiliary
    candidates; with them excluded the terminal states' rows looked like definitions and
    were substituted: a waypoint cost on one stage (``sum_squares(X[:, 5] - r)``) or tracking
    part of the state of two decoupled axes was refused (irregular-stages, "24 dynamics rows,
    expected 34" for 4 states). Now solved, as Clarabel."""
    N = 12
    if cost == "waypoint":
        A, B = _double_integrators(1, b_column)
        X, U = cp.Variable((2, N), name="X"), cp.Variable((1, N - 1), name="U")
        x0 = np.array([1.0, 0.0])
        objective = (cp.sum_squares(X) + cp.sum_squares(U)
                     + 10 * cp.sum_squares(X[:, 5] - np.array([0.5, 0.0])))
    else:
        A, B = _double_integrators(2, b_column)
        X, U = cp.Variable((4, N), name="X"), cp.Variable((2, N - 1), name="U")
        x0 = np.array([1.0, 0.0, -1.0, 0.5])
        ref = cp.Parameter(N, value=np.linspace(1, 0, N))
        objective = (cp.sum_squares(X[0, :] - ref) + cp.sum_squares(U)
                     + 0.1 * cp.sum_squares(X))
    prob = cp.Problem(cp.Minimize(objective),
                      [X[:, 0] == x0, X[:, 1:] == A @ X[:, :-1] + B @ U, cp.abs(U) <= 0.3])
    _assert_polished_as_clarabel(prob, U, 0.3)


def test_partial_tracking_beside_a_constant_state_is_solved():
    """``square(x[0, k] - r)`` (CVXPY's copies t_k = x_0,k - r) on an integrator chain whose
    third state has the row x_k+1,3 = x_k,3 (B = [I; 0]): the copies' rows and that state's
    terminal row share a pattern, and substituting them all broke the chain (irregular-
    stages); each dynamics-like substitution is now also left out alone."""
    n, m, N = 3, 2, 3
    A, B = np.eye(n) + 0.1 * np.eye(n, k=1), np.vstack([np.eye(2), np.zeros((1, 2))])
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == np.array([0.5, 0.0, -0.5])]
    cons += [x[:, k + 1] == A @ x[:, k] + B @ u[:, k] for k in range(N - 1)]
    cons += [cp.abs(u) <= 0.05]
    prob = cp.Problem(cp.Minimize(sum(cp.square(x[0, k] - 0.3) for k in range(N))
                                  + cp.sum_squares(u)), cons)
    _assert_polished_as_clarabel(prob, u, 0.05)


@pytest.mark.parametrize("layout", ["cols_vectorized", "rows_layout"])
def test_an_input_rate_cost_is_cost_coupling_naming_the_inputs(layout):
    """An input-rate penalty (``sum_squares(diff(u))``) couples u_k with u_k+1: the rule is
    cost-coupling, with CVXPY's names of the two inputs, as through qpsolvers (P given
    directly). Before: the last t = u_N-1 - u_N-2 of CVXPY's auxiliaries was left (its u_N-1
    is only in the terminal dynamics rows) and the message was irregular-stages ("16
    dynamics rows, expected 10") for a system of 4 states."""
    prob, _ = styles.STYLES[layout](styles.system())
    u = [v for v in prob.variables() if v.name() == "u"][0]
    axis = 1 if layout == "cols_vectorized" else 0
    rated = cp.Problem(prob.objective + cp.Minimize(10 * cp.sum_squares(cp.diff(u, axis=axis))),
                       prob.constraints)
    with pytest.raises(SolverError) as info:
        rated.solve(solver="TINYMPC")
    cause = info.value.__cause__
    assert isinstance(cause, tinympc.NotMPCStructuredError) and cause.rule == "cost-coupling"
    first, second = ("u[0, 0], u[0, 1]" if axis == 1 else "u[0, 0], u[1, 0]"), "(u_1 with u_2)"
    assert f"P couples two stages: variables {first} {second}" in str(info.value)
    # the problem without the rate term is solved as before
    prob.solve(solver="TINYMPC")
    assert prob.status == "optimal"


@pytest.mark.parametrize("coupling", ["states", "input rate"])
def test_a_cost_coupling_with_a_one_nonzero_B_column_is_named_so(coupling):
    """With B = [0; dt] (one nonzero per column) a reduction read the chain but left the last
    input over, and that reading's unassigned-variable ("u[0, 6] ... in no dynamics row")
    was reported instead of the cost coupling the other readings found."""
    n, m, N = 2, 1, 8
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == np.array([1.0, 0.5])]
    cons += [x[:, k + 1] == A @ x[:, k] + B @ u[:, k] for k in range(N - 1)]
    cons += [cp.abs(u) <= 1]
    extra = (cp.sum_squares(x[:, 3] - x[:, 4]) if coupling == "states"
             else cp.sum_squares(cp.diff(u, axis=1)))
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u) + extra), cons)
    with pytest.raises(SolverError) as info:
        prob.solve(solver="TINYMPC")
    named = ("x[0, 3], x[0, 4] (x_4 with x_5)" if coupling == "states"
             else "u[0, 0], u[0, 1] (u_1 with u_2)")
    assert f"(cost-coupling): P couples two stages: variables {named}" in str(info.value)


def test_a_halfspace_across_two_stages_is_constraint_coupling_naming_the_states():
    """A row of two stages' states is constraint-coupling, named by CVXPY's variables (the
    row number was CVXPY's own G's, which the user never sees)."""
    prob, _ = styles.STYLES["rows_layout"](styles.system())
    x = [v for v in prob.variables() if v.name() == "x"][0]
    coupled = cp.Problem(prob.objective, prob.constraints + [x[2, 0] + x[3, 0] <= 1.0])
    with pytest.raises(SolverError) as info:
        coupled.solve(solver="TINYMPC")
    cause = info.value.__cause__
    assert isinstance(cause, tinympc.NotMPCStructuredError)
    assert cause.rule == "constraint-coupling"
    assert ("an inequality row couples variables x[2, 0], x[3, 0] (x_3 with x_4): halfspaces "
            "must touch one stage's states or one stage's inputs") in str(info.value)


def test_a_separate_variable_with_its_own_auxiliaries_is_named():
    """``sum_squares(z - 1)`` of a variable of no stage: CVXPY's t = z - 1 rows were read into
    the chain (irregular-stages, "30 dynamics rows, expected 48" for 3 states); now the rule
    is unassigned-variable naming z (and CVXPY's t)."""
    prob, _ = styles.cols_vectorized(styles.system())
    z = cp.Variable(2, name="zextra")
    prob = cp.Problem(prob.objective + cp.Minimize(cp.sum_squares(z - 1)), prob.constraints)
    with pytest.raises(SolverError) as info:
        prob.solve(solver="TINYMPC")
    cause = info.value.__cause__
    assert isinstance(cause, tinympc.NotMPCStructuredError)
    assert cause.rule == "unassigned-variable"
    assert "zextra[0], zextra[1]" in str(info.value)
    assert "belong to no stage: they are coupled to no state or input" in str(info.value)


@pytest.mark.parametrize("cost", ["sum_squares_Mx", "sum_squares_x_minus_r", "quad_form"])
def test_no_dynamics_is_the_same_rule_as_through_qpsolvers(cost):
    qpsolvers = pytest.importorskip("qpsolvers")
    M = np.arange(16.0).reshape(4, 4) + np.eye(4)
    x = cp.Variable(4, name="x")
    objective = {"sum_squares_Mx": cp.sum_squares(M @ x),
                 "sum_squares_x_minus_r": cp.sum_squares(x - 1),
                 "quad_form": cp.quad_form(x, M.T @ M)}[cost]
    prob = cp.Problem(cp.Minimize(objective), [x >= 1])
    with pytest.raises(SolverError) as info:
        prob.solve(solver="TINYMPC")
    assert info.value.__cause__.rule == "no-dynamics"
    assert "so there are no dynamics to recover" in str(info.value)
    # the same QP handed to qpsolvers directly (no auxiliary rows)
    with pytest.raises(tinympc.NotMPCStructuredError) as direct:
        qpsolvers.solve_qp(2 * M.T @ M, np.zeros(4), lb=np.ones(4), solver="tinympc")
    assert direct.value.rule == "no-dynamics"



CLARABEL_TIGHT = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-10,
                      max_iter=400)


@pytest.mark.parametrize("style", list(styles.STYLES))
def test_style_at_default_settings_is_polished_and_exact(style):
    """Issue 10: at CVXPY's default options the polished answer agrees with Clarabel (at
    1e-12) to 1e-7 in the objective, the variables and the duals."""
    prob, _ = styles.STYLES[style](styles.system())
    prob.solve(solver="CLARABEL", **CLARABEL_TIGHT)
    assert prob.status == "optimal"
    ref = _snapshot(prob)
    prob.solve(solver="TINYMPC")
    assert prob.status == "optimal"
    assert prob.solver_stats.extra_stats["polished"]
    _assert_agree(prob, ref, tol=1e-7)
