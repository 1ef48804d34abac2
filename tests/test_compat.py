"""Code written for the official tinympc Python API runs unchanged."""

import os

import numpy as np
import pytest

import tinympc
from problems import clarabel_reference, rel_err

# The official wrapper's cartpole example data.
A = np.array([[1.0, 0.01, 0.0, 0.0],
              [0.0, 1.0, 0.039, 0.0],
              [0.0, 0.0, 1.002, 0.01],
              [0.0, 0.0, 0.458, 1.002]])
B = np.array([[0.0], [0.02], [0.0], [0.067]])
Q = np.diag([10.0, 1, 10, 1])
R = np.diag([1.0])
N = 20


def test_official_style_one_solve(engine):
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, rho=1, max_iter=10, engine=engine)
    x0 = np.array([0.5, 0, 0, 0])
    prob.set_x0(x0)
    solution = prob.solve()
    assert solution["states_all"].shape == (N, 4)
    assert solution["controls_all"].shape == (N - 1, 1)
    assert solution["controls"].shape == (1,)
    np.testing.assert_array_equal(solution["controls"], solution["controls_all"][0])
    np.testing.assert_array_equal(solution["states_all"][0], x0)


def test_official_style_mpc_with_bounds_and_reference(engine):
    """Bounds and references in the official orientation (dim, stages) solve the stated QP."""
    prob = tinympc.TinyMPC()
    u_max = np.full((1, N - 1), 0.5)
    prob.setup(A, B, Q, R, N, rho=1.0, u_min=-u_max, u_max=u_max, abs_pri_tol=1e-9,
               abs_dua_tol=1e-9, max_iter=20000, check_termination=1, en_state_bound=False,
               engine=engine)
    prob.set_x_ref(np.array([0.2, 0.0, 0.0, 0.0]))
    prob.set_u_ref(np.zeros((1, N - 1)))
    x0 = np.array([0.5, 0, 0.1, 0])
    prob.set_x0(x0)
    solution = prob.solve()
    assert solution.status == "solved"
    # Same problem, native API: terminal cost Qf=None (the LQR cost-to-go of A, B, Q, R).
    native = tinympc.MPCProblem(A, B, Q, R, N, u_min=-0.5, u_max=0.5, x_ref=[0.2, 0, 0, 0])
    _, x_ref, u_ref, _, _ = clarabel_reference(native, x0)
    assert rel_err(solution["controls_all"], u_ref) < 1e-4
    assert np.max(np.abs(solution["controls_all"])) > 0.49  # the bound is active


def test_official_set_bound_and_linear_constraints(engine):
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, abs_pri_tol=1e-8, abs_dua_tol=1e-8, max_iter=20000, engine=engine)
    prob.set_bound_constraints(u_min=np.array([-0.3]), u_max=np.array([0.3]))
    prob.set_linear_constraints(Alin_x=np.array([[1.0, 0.0, 0.0, 0.0]]), blin_x=np.array([0.45]))
    x0 = np.array([0.4, 0.3, 0.0, 0.0])
    prob.set_x0(x0)
    sol = prob.solve()
    assert sol.status == "solved"
    assert np.max(sol["states_all"][1:, 0]) <= 0.45 + 1e-6
    assert np.max(np.abs(sol["controls_all"])) <= 0.3 + 1e-6
    ref_problem = tinympc.MPCProblem(A, B, Q, R, N, u_min=-0.3, u_max=0.3,
                                     x_halfspaces=(np.array([[1.0, 0, 0, 0]]), [0.45]))
    _, _, u_ref, _, _ = clarabel_reference(ref_problem, x0)
    assert rel_err(sol["controls_all"], u_ref) < 1e-4


def test_official_orientation_errors():
    prob = tinympc.TinyMPC()
    with pytest.raises(tinympc.DataError, match="^x_min: .*official tinympc orientation"):
        prob.setup(A, B, Q, R, N, x_min=np.zeros((N, 4)))
    with pytest.raises(tinympc.DataError,
                       match=r"^u_max: has shape \(3,\), expected \(1,\) or \(1, \d+\) \(official"):
        prob.setup(A, B, Q, R, N, u_max=np.ones(3))
    with pytest.raises(tinympc.DataError, match="^problem: the solver has no problem yet"):
        prob.set_x0(np.zeros(4))


# ---------------------------------------------------------------- the whole official API
def _official(horizon=N, **kw):
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, horizon, **kw)
    return prob


TIGHT = dict(abs_pri_tol=1e-9, abs_dua_tol=1e-9, max_iter=20000)


def test_solve_returns_the_official_dict(engine):
    prob = _official(rho=1, max_iter=10, engine=engine)
    prob.set_x0(np.array([0.5, 0, 0, 0]))
    sol = prob.solve()
    assert type(sol) is tinympc.compat.OfficialSolution and isinstance(sol, dict)
    assert sorted(sol) == ["controls", "controls_all", "states_all"]
    np.testing.assert_array_equal(sol.get("controls"), sol["controls_all"][0])
    assert sol.get("missing") is None
    assert sol.status in tinympc.solution.STATUSES          # the native attributes read through
    assert sol.native.u is sol["controls_all"]
    # A solver built from an MPCProblem keeps returning the native Solution.
    native = tinympc.TinyMPC(tinympc.MPCProblem(A, B, Q, R, N), engine=engine)
    assert type(native.solve(np.zeros(4))) is tinympc.Solution


def test_x0_defaults_to_zero_as_in_the_official_workspace():
    prob = _official(u_min=np.array([-0.5]), u_max=np.array([0.5]), **TIGHT)
    prob.set_x_ref(np.array([0.3, 0, 0, 0]))
    sol = prob.solve()                        # no set_x0: the official x starts at zero
    np.testing.assert_array_equal(sol["states_all"][0], np.zeros(4))
    assert sol.status == "solved" and abs(sol["controls"][0]) > 0.1
    assert (prob.nx, prob.nu, prob.N) == (4, 1, N)


@pytest.mark.parametrize("shape", ["flat", "column"])
def test_fdyn_is_the_affine_term(engine, shape):
    f = np.array([0.0, 0.01, 0.0, -0.02])
    fdyn = f if shape == "flat" else f.reshape(4, 1)
    prob = _official(rho=1.0, fdyn=fdyn, u_min=np.array([-0.4]), u_max=np.array([0.4]),
                     engine=engine, **TIGHT)
    x0 = np.array([0.2, 0.0, 0.1, 0.0])
    prob.set_x0(x0)
    sol = prob.solve()
    assert sol.status == "solved"
    x = sol["states_all"]
    np.testing.assert_allclose(x[1:], x[:-1] @ A.T + sol["controls_all"] @ B.T + f, atol=1e-12)
    native = tinympc.MPCProblem(A, B, Q, R, N, f=f, u_min=-0.4, u_max=0.4)
    _, x_ref, u_ref, _, _ = clarabel_reference(native, x0)
    assert rel_err(sol["controls_all"], u_ref) < 1e-6
    assert np.max(np.abs(sol["controls_all"])) > 0.39                     # a bound is active
    with pytest.raises(tinympc.DataError, match=r"^fdyn: has shape \(3,\), expected \(4,\)"):
        _official(fdyn=np.zeros(3))
    with pytest.raises(tinympc.DataError, match=r"^fdyn: contains NaN or inf"):   # not "f"
        _official(fdyn=[np.nan, 0.0, 0.0, 0.0])


def test_every_official_setting_name_is_accepted_with_0_1_flags():
    every = dict(abs_pri_tol=1e-6, abs_dua_tol=1e-5, max_iter=321, check_termination=2,
                 en_state_bound=1, en_input_bound=1, en_state_soc=0, en_input_soc=0,
                 en_state_linear=0, en_input_linear=0, adaptive_rho=1, adaptive_rho_min=0.5,
                 adaptive_rho_max=20.0, adaptive_rho_enable_clipping=1)
    assert set(every) == set(tinympc.compat.OFFICIAL_SETTINGS)
    prob = _official(rho=2.0, **every)
    st = prob.settings
    assert (st.abs_pri_tol, st.abs_dua_tol, st.max_iter, st.check_termination) == \
        (1e-6, 1e-5, 321, 2)
    assert (st.rel_pri_tol, st.rel_dua_tol) == (0.0, 0.0)      # the official has absolute only
    assert st.adaptive_rho is True
    assert all(0.5 <= v <= 20.0 for v in st.rho_values) and 2.0 in st.rho_values
    prob.update_settings(**every)                              # and again, after setup
    prob.update_settings(adaptive_rho=0, max_iter=50)
    assert prob.settings.adaptive_rho is False and prob.settings.max_iter == 50
    prob.update_settings(adaptive_rho_enable_clipping=0)      # no clipping: the whole ladder
    assert prob.settings.rho_ladder == tinympc.Settings().rho_ladder
    # Official default max_iter and tolerances when none are given.
    d = _official().settings
    assert (d.max_iter, d.abs_pri_tol, d.abs_dua_tol) == (1000, 1e-3, 1e-3)


def test_adaptive_rho_1_clips_the_ladder_to_the_official_interval():
    prob = _official(rho=5.0, adaptive_rho=1)       # official defaults: rho in [1, 100]
    assert prob.settings.rho_values == (5.0, 50.0)
    prob = _official(rho=5.0)                       # not asked for: this package's ladder
    assert min(prob.settings.rho_values) < 1.0


@pytest.mark.parametrize("name", ["adaptive_rho", "en_input_bound", "en_state_soc",
                                  "adaptive_rho_enable_clipping"])
def test_official_flags_refuse_other_values(name):
    with pytest.raises(tinympc.SettingsError,
                       match=f"^{name}: must be 0, 1, True or False \\(an official tinympc flag\\), "
                             "got 2"):
        _official(**{name: 2})
    prob = _official()
    with pytest.raises(tinympc.SettingsError, match=f"^{name}: must be 0, 1"):
        prob.update_settings(**{name: "yes"})


def test_official_settings_refused_with_the_reason():
    with pytest.raises(tinympc.SettingsError, match="^adaptive_rho_min: must be a finite "
                                                    "positive number, got -1"):
        _official(adaptive_rho_min=-1)
    with pytest.raises(tinympc.SettingsError, match=r"^adaptive_rho_min: exceeds "
                                                    r"adaptive_rho_max \(50 > 10\)"):
        _official(adaptive_rho_min=50, adaptive_rho_max=10)
    native = tinympc.TinyMPC(tinympc.MPCProblem(A, B, Q, R, N, u_min=-1, u_max=1))
    with pytest.raises(tinympc.SettingsError,
                       match="^en_input_bound: is an official tinympc setting that switches the "
                             "constraints given through setup.*built from an MPCProblem"):
        native.update_settings(en_input_bound=0)
    native.update_settings(adaptive_rho=0)                     # a flag as 0/1 natively too
    assert native.settings.adaptive_rho is False
    with pytest.raises(tinympc.SettingsError, match="^no_such_setting: unknown setting"):
        _official(no_such_setting=1)


def test_enable_flags_switch_the_constraint_families(engine):
    x0 = np.array([0.5, 0.0, 0.0, 0.0])
    prob = _official(u_min=np.array([-0.2]), u_max=np.array([0.2]), engine=engine, **TIGHT)
    prob.set_x0(x0)
    bounded = prob.solve()["controls_all"].copy()
    assert np.max(np.abs(bounded)) <= 0.2 + 1e-12
    prob.update_settings(en_input_bound=0)
    free = prob.solve()
    free_ref = clarabel_reference(tinympc.MPCProblem(A, B, Q, R, N), x0)[2]
    assert rel_err(free["controls_all"], free_ref) < 1e-6
    assert np.max(np.abs(free["controls_all"])) > 0.3          # the bound is gone
    prob.update_settings(en_input_bound=1)                     # and back, with its data
    np.testing.assert_allclose(prob.solve()["controls_all"], bounded, atol=1e-8)
    # Linear constraints: set_linear_constraints enables them, en_state_linear switches.
    prob.set_linear_constraints(np.array([[1.0, 0, 0, 0]]), np.array([[0.45]]),
                                np.zeros((0, 1)), np.zeros(0))
    x0 = np.array([0.4, 0.1, 0.0, 0.0])
    prob.set_x0(x0)
    sol = prob.solve()
    assert sol.status == "solved" and sol["states_all"][1:, 0].max() <= 0.45 + 1e-8
    lin_ref = clarabel_reference(tinympc.MPCProblem(A, B, Q, R, N, u_min=-0.2, u_max=0.2,
                                                    x_halfspaces=([[1.0, 0, 0, 0]], [0.45])),
                                 x0)[2]
    assert rel_err(sol["controls_all"], lin_ref) < 1e-6
    prob.update_settings(en_state_linear=False)
    assert prob.problem.x_sets.num_halfspaces == 0
    prob.update_settings(en_state_linear=True, en_state_soc=1, en_input_soc=0)
    assert prob.problem.x_sets.num_halfspaces == 1


def test_official_setup_bounds_are_enabled_whatever_the_flags_say():
    """As in the official wrapper: setup applies the settings, then set_bound_constraints."""
    prob = _official(u_min=np.array([-0.2]), u_max=np.array([0.2]), en_input_bound=0)
    assert np.all(prob.problem.u_sets.upper == 0.2)


def test_set_bound_constraints_replaces_all_four(engine):
    prob = _official(x_min=np.full(4, -5.0), x_max=np.full(4, 5.0), engine=engine)
    prob.set_bound_constraints(None, None, np.array([-0.3]), np.array([0.3]))
    assert np.all(np.isinf(prob.problem.x_sets.upper)) and np.all(prob.problem.u_sets.upper == 0.3)
    with pytest.raises(tinympc.DataError, match="^problem: set_bound_constraints is the official API's"):
        tinympc.TinyMPC(tinympc.MPCProblem(A, B, Q, R, N)).set_bound_constraints(None, None,
                                                                                  -1, 1)


def test_cones_are_constraint_sets():
    cones = dict(Acu=[], qcu=[], cu=[], Acx=[0], qcx=[3], cx=[0.5])
    prob = _official(cone_constraints=cones)
    assert prob.problem.x_cones.num_cones == 1 and prob.problem.u_cones.num_cones == 0
    assert prob.problem.x_cones.indices[0].tolist() == [0, 1, 2]
    assert prob.problem.x_cones.coef[0, 0] == 0.5
    with pytest.raises(tinympc.DataError, match="^cone_constraints: unknown key 'qxc': the "
                                                "keys are Acu, qcu, cu, Acx, qcx, cx"):
        _official(cone_constraints=dict(Acx=[0], qxc=[3], cx=[0.5]))    # a typo, not no cone
    prob = _official()
    prob.set_cone_constraints(**cones)
    assert prob.problem.x_cones.num_cones == 1
    prob.update_settings(en_state_soc=0)          # the official flag switches the family off
    assert prob.problem.x_cones.num_cones == 0
    prob.update_settings(en_state_soc=1)
    assert prob.problem.x_cones.num_cones == 1
    # The official arguments are checked first, in the official names; a refused change
    # leaves the cones as they were.
    with pytest.raises(tinympc.DataError, match="^qcx: Acx, qcx and cx must have one entry "
                                                "per cone, got 1, 2 and 1"):
        prob.set_cone_constraints([], [], [], [0], [3, 2], [0.5])
    with pytest.raises(tinympc.DataError, match=r"^qcu: cone 0: entries 0..1 \(size 2, at "
                                                r"least 2\) must lie in 0..0"):
        prob.set_cone_constraints([0], [2], [1.0], [], [], [])
    with pytest.raises(tinympc.DataError, match="^cx: cone 0: the coefficient must be finite "
                                                "and positive, got -1.0"):
        prob.set_cone_constraints([], [], [], [1], [3], [-1.0])
    assert prob.problem.x_cones.num_cones == 1
    with pytest.raises(tinympc.DataError, match=r"^beq_x: has 2 entries, expected 1"):
        prob.set_equality_constraints(np.eye(4)[:1], np.zeros(2))
    prob.set_cone_constraints([], [], [], [], [], [])          # no cone: both families off
    assert prob.problem.x_cones.num_cones == 0
    prob.set_x0(np.array([0.5, 0, 0, 0]))
    assert prob.solve()["controls"].shape == (1,)


@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_equality_constraints_hold_exactly_at_the_stated_optimum(engine):
    """set_equality_constraints: the cart's velocity pinned to 0.1 at x_2..x_N and u's
    combination with it; the answer is Clarabel's on the stated problem and meets the
    equalities to the polish's tolerance; the inequalities set before are kept."""
    # (each equality is a pair of opposite rows; the polish holds the pair as one equality
    # row with a sign-free multiplier: polished at iteration 3; guessed as two rows it
    # flickered between them and polished at iteration 2673)
    prob = _official(engine=engine, abs_pri_tol=1e-6, abs_dua_tol=1e-6, max_iter=20000)
    prob.set_linear_constraints(np.array([[0.0, 0.0, 1.0, 0.0]]), np.array([0.2]), None, None)
    Aeq = np.array([[0.0, 1.0, 0.0, 0.0]])
    prob.set_equality_constraints(Aeq, np.array([0.1]))
    x0 = np.array([0.5, 0.1, 0.1, 0.0])
    prob.set_x0(x0)
    sol = prob.solve()
    ref = tinympc.MPCProblem(A, B, Q, R, N, x_halfspaces=(
        np.array([[0.0, 0.0, 1.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, -1.0, 0.0, 0.0]]),
        np.array([0.2, 0.1, -0.1])))
    status, _, u_ref, _, _ = clarabel_reference(ref, x0)
    assert status == "solved" and sol.status == "solved" and sol.polished
    assert sol.native.iterations <= 10
    assert np.max(np.abs(sol["controls_all"] - u_ref)) <= 1e-6
    assert np.max(np.abs(sol["states_all"][1:] @ Aeq.T - 0.1)) <= 1e-9
    assert prob.problem.x_sets.num_halfspaces == 3      # the inequality and the pair
    with pytest.raises(tinympc.DataError, match=r"^beq_u: has 2 entries, expected 1"):
        prob.set_equality_constraints(Aeq, np.array([0.1]), np.eye(1), np.zeros(2))
    assert prob.problem.x_sets.num_halfspaces == 3      # a refused change changes nothing


def _official_iteration(A, B, Q, R, rho):
    """compute_cache_terms as the official wrapper computes it (fixed-point iteration)."""
    Qr, Rr = Q + rho * np.eye(A.shape[0]), R + rho * np.eye(B.shape[1])
    K, P = np.zeros((B.shape[1], A.shape[0])), Q.copy()
    for _ in range(5000):
        K_prev = K
        K = np.linalg.solve(Rr + B.T @ P @ B, B.T @ P @ A)
        P = Qr + A.T @ P @ (A - B @ K)
        if np.linalg.norm(K - K_prev) < 1e-13:
            break
    return K, P, np.linalg.inv(Rr + B.T @ P @ B), (A - B @ K).T


def test_compute_cache_terms_has_the_official_meaning_and_relates_to_our_caches():
    prob = _official(rho=2.5)
    terms = prob.compute_cache_terms()
    assert [t.shape for t in terms] == [(1, 4), (4, 4), (1, 1), (4, 4)]
    for ours, official in zip(terms, _official_iteration(A, B, Q, R, 2.5)):
        assert rel_err(ours, official) < 1e-9
    # Our exact finite-horizon cache of the same rho equals K_inf before its convergence
    # stage: on a system whose recursion converges within the horizon (the cart-pole's,
    # at 100 Hz, needs over a thousand stages).
    A2, B2 = np.array([[1.0, 1.0], [0.0, 1.0]]), np.array([[0.5], [1.0]])
    prob = tinympc.TinyMPC()
    prob.setup(A2, B2, np.eye(2), np.eye(1), 60, rho=2.5)
    Kinf, Pinf, Quu_inv, _ = prob.compute_cache_terms()
    cache = prob.caches[prob.settings.rho_ladder.index(1.0)]
    assert cache.rho == 2.5 and cache.k_conv > 0
    assert rel_err(cache.K[0], Kinf) < 1e-8 and rel_err(cache.C1[0], Quu_inv) < 1e-8
    assert rel_err(cache.P_inf, Pinf) < 1e-8
    assert rel_err(cache.K[-1], Kinf) > 1e-3      # near the horizon end: the exact stage gains


def test_sensitivities_are_the_exact_derivatives_in_rho():
    prob = _official(rho=2.0)
    derivs = prob.compute_sensitivity_autograd()
    h = 1e-5
    plus = tinympc.compat.lqr_cache_terms(A, B, Q, R, 2.0 + h)
    minus = tinympc.compat.lqr_cache_terms(A, B, Q, R, 2.0 - h)
    for d, p, m in zip(derivs, plus, minus):
        assert rel_err(d, (p - m) / (2 * h)) < 1e-6
    prob.set_sensitivity_matrices(*derivs)
    assert sorted(prob.sensitivity) == ["dC1", "dC2", "dK", "dP"]
    with pytest.raises(tinympc.DataError, match=r"^dK: has shape \(4, 1\), expected \(1, 4\)"):
        prob.set_sensitivity_matrices(derivs[0].T, *derivs[1:])


def test_codegen_with_sensitivity_writes_the_codegen_project(tmp_path):
    prob = _official(rho=5.0, max_iter=100, u_min=np.array([-2.0]), u_max=np.array([2.0]),
                     adaptive_rho=1)
    dK, dP, dC1, dC2 = prob.compute_sensitivity_autograd()
    a = prob.codegen_with_sensitivity(str(tmp_path / "a"), dK, dP, dC1, dC2, verbose=0)
    b = prob.codegen(str(tmp_path / "b"))
    for name in ("tinympc_data.c", "tinympc_data.h", "setup.py", "tinympcgen_api.py"):
        with open(os.path.join(a, name)) as fa, open(os.path.join(b, name)) as fb:
            assert fa.read() == fb.read(), name
    with pytest.raises(tinympc.DataError, match=r"^dP: has shape \(3, 3\)"):
        prob.codegen_with_sensitivity(str(tmp_path / "c"), dK, np.eye(3), dC1, dC2)


def test_refused_changes_leave_the_solver_unchanged():
    prob = _official(u_min=np.array([-0.2]), u_max=np.array([0.2]), max_iter=77)
    before = prob.problem.u_sets.upper.copy()
    with pytest.raises(tinympc.DataError, match="^u_min: exceeds u_max"):
        prob.set_bound_constraints(None, None, np.array([0.5]), np.array([-0.5]))
    np.testing.assert_array_equal(prob.problem.u_sets.upper, before)
    with pytest.raises(tinympc.SettingsError, match="^max_iter: must be a positive integer"):
        prob.update_settings(en_input_bound=0, adaptive_rho_max=3.0, max_iter=-1)
    np.testing.assert_array_equal(prob.problem.u_sets.upper, before)    # still bounded
    assert prob.settings.max_iter == 77
    assert prob.settings.rho_ladder == tinympc.Settings().rho_ladder    # no clip applied
    prob.update_settings(en_input_bound=0)          # the kept data: switched off, then on
    assert np.all(np.isinf(prob.problem.u_sets.upper))
    prob.update_settings(en_input_bound=1)
    np.testing.assert_array_equal(prob.problem.u_sets.upper, before)
