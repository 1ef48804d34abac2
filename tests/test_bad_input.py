"""Every bad input raises a ValueError subclass whose message names the argument."""

import numpy as np
import pytest

import tinympc

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.0], [0.1]])
Q = np.eye(2)
R = np.eye(1)


def make(**kw):
    args = dict(A=A, B=B, Q=Q, R=R, N=10)
    args.update(kw)
    return tinympc.MPCProblem(**args)


@pytest.mark.parametrize("kw,argument,text", [
    (dict(A=np.ones((2, 3))), "A", "square"),
    (dict(A=[[1.0, np.nan], [0, 1]]), "A", "NaN"),
    (dict(A=A + 0.5j * np.eye(2)), "A", "must be real, got complex values"),
    (dict(u_max=[0.5 + 1j]), "u_max", "must be real"),
    (dict(B=np.ones((3, 1))), "B", "shape"),
    (dict(B=None), "B", "is required"),
    (dict(Q=np.eye(3)), "Q", "shape"),
    (dict(Q=np.array([[1.0, 2.0], [0.0, 1.0]])), "Q", "symmetric"),
    (dict(Q=np.diag([1.0, -1.0])), "Q", "positive semidefinite"),
    (dict(Q=[[1.0, np.inf], [np.inf, 1.0]]), "Q", "NaN or inf"),
    (dict(R=-np.eye(1)), "R", "positive semidefinite"),
    (dict(Qf=np.diag([1.0, -2.0])), "Qf", "positive semidefinite"),
    (dict(R=np.zeros((1, 1))), "R", "positive definite when Qf=None"),
    (dict(A=np.diag([1.2, 0.5]), B=np.array([[0.0], [1.0]])), "A", "not stabilizable"),
    (dict(N=1), "N", "at least 2"),
    (dict(N=2.5), "N", "integer"),
    (dict(f=[1.0]), "f", "shape"),
    (dict(x_min=[0.0, 0.0], x_max=[1.0, -1.0]), "x_min", "exceeds x_max"),
    (dict(u_min=np.ones((3, 1))), "u_min", "shape"),
    (dict(u_max=[np.nan]), "u_max", "NaN"),
    (dict(x_min=[np.inf, 0.0]), "x_min", "+inf"),
    (dict(x_halfspaces=(np.ones((1, 3)), [1.0])), "x_halfspaces", "shape"),
    (dict(x_halfspaces=(np.zeros((1, 2)), [1.0])), "x_halfspaces", "is zero"),
    (dict(x_halfspaces=(np.ones((1, 2)), [np.nan])), "x_halfspaces", "NaN"),
    (dict(x_halfspaces=(np.ones((1, 2)), [-5.0]), x_min=-1.0, x_max=1.0), "x_halfspaces",
     "does not meet the box"),
    # rows that each meet the box but not together: a slab x_1 + x_2 in [0.5, 0.4]
    (dict(x_halfspaces=(np.array([[-1.0, -1.0], [1.0, 1.0]]), [-0.5, 0.4])), "x_halfspaces",
     "rows 0, 1 at x_1 have no point in common"),
    # three rows, no two of them parallel, empty inside the box (x_1 >= 0.5, x_2 >= 0.5,
    # x_1 + x_2 <= 0.8); each pair has a point
    (dict(u_halfspaces=(np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 1.0]]), [-0.5, -0.5, 0.8]),
          B=np.array([[0.0, 0.0], [0.1, 0.1]]), R=np.eye(2)), "u_halfspaces",
     "rows 0, 1, 2 at u_1 have no point in common"),
    (dict(u_halfspaces=np.ones(3)), "u_halfspaces", "pair"),
    (dict(x_ref=np.ones((4, 2))), "x_ref", "shape"),
    (dict(u_ref=[np.inf]), "u_ref", "inf"),
])
def test_problem_data_errors(kw, argument, text):
    with pytest.raises(tinympc.DataError) as info:
        make(**kw)
    assert isinstance(info.value, ValueError)
    assert info.value.argument == argument
    assert str(info.value).startswith(f"{argument}: ")
    assert text in str(info.value)


def test_an_empty_stage_set_is_named_where_it_is():
    # only stage x_6's rows contradict each other; the other stages' rows are unused
    h = np.full((10, 2), np.inf)
    h[5] = [-0.5, 0.4]
    with pytest.raises(tinympc.DataError, match="^x_halfspaces: rows 0, 1 at x_6 have no point"):
        make(x_halfspaces=(np.array([[-1.0, -1.0], [1.0, 1.0]]), h))
    h[5] = [-0.5, 0.6]                      # a slab of width 0.1: solved, and on its edge
    sol = tinympc.TinyMPC(make(x_halfspaces=(np.array([[-1.0, -1.0], [1.0, 1.0]]), h),
                               Q=10 * np.eye(2))).solve([2.0, 1.0])
    assert sol.status == "solved" and sol.polished
    assert abs(sol.x[5].sum() - 0.6) < 1e-9
    # and through update(): the solver keeps its problem
    solver = tinympc.TinyMPC(make(x_halfspaces=(np.array([[-1.0, -1.0], [1.0, 1.0]]), h)))
    h[5] = [-0.5, 0.4]
    with pytest.raises(tinympc.DataError, match="at x_6 have no point in common"):
        solver.update(x_halfspaces=(np.array([[-1.0, -1.0], [1.0, 1.0]]), h))
    assert solver.solve([2.0, 1.0]).status == "solved"


def test_explicit_Qf_allows_R_zero_and_unstabilizable_pairs():
    # R = 0 is allowed: the ADMM step only needs R + rho I to be definite.
    prob = make(R=np.zeros((1, 1)), Qf=np.eye(2), u_min=-1, u_max=1)
    sol = tinympc.TinyMPC(prob).solve([0.5, 0.0])
    assert sol.status == "solved"


def _per_stage(value, k, entry):
    out = [np.array(value, dtype=float) for _ in range(9)]   # N = 10: 9 transitions
    out[k] = entry
    return out


@pytest.mark.parametrize("kw, message", [
    # ragged lists (a raw NumPy "inhomogeneous shape" ValueError before)
    (dict(A=_per_stage(A, 4, np.eye(3))),
     r"^A: transition x_5 -> x_6 has shape \(3, 3\), the first one \(2, 2\)"),
    (dict(B=_per_stage(B, 8, np.ones((2, 2)))),
     r"^B: transition x_9 -> x_10 has shape \(2, 2\), the first one \(2, 1\)"),
    (dict(f=_per_stage([0.0, 0.0], 2, [0.0])),
     r"^f: transition x_3 -> x_4 has shape \(1,\), the first one \(2,\)"),
    # a NaN at one stage: the stage is named
    (dict(A=np.stack(_per_stage(A, 3, [[1.0, np.nan], [0.0, 1.0]]))),
     r"^A: contains NaN or inf \(at transition x_4 -> x_5\)$"),
    (dict(R=np.stack(_per_stage(R, 1, [[np.inf]]))), r"^R: contains NaN or inf \(at input u_2\)$"),
    (dict(x_max=np.where(np.arange(20).reshape(10, 2) == 9, np.nan, 5.0)),
     r"^x_max: contains NaN \(at stage 5, component 1\)$"),
    (dict(u_max=[np.nan]), r"^u_max: contains NaN \(at component 0\)$"),
])
def test_per_stage_data_errors_name_the_stage(kw, message):
    with pytest.raises(tinympc.DataError, match=message):
        make(**kw)


@pytest.mark.parametrize("scale", [1e-30, 1e-13, 1e30, 1e100])
def test_the_lqr_cost_to_go_scales_with_the_weights(scale):
    """Qf=None is the DARE's solution, which scales with Q and R: at 1e30 it came back
    indefinite (then a raw LinAlgError in TinyMPC), at 1e-13 R was refused as not positive
    definite (an absolute threshold)."""
    base = make(u_min=-1.0, u_max=1.0)
    scaled = make(Q=scale * Q, R=scale * R, u_min=-1.0, u_max=1.0)
    np.testing.assert_allclose(scaled.Qf / scale, base.Qf, rtol=1e-12, atol=0)
    x0 = [1.0, 0.5]
    # rho with the weights, relative tolerances only (eps_abs 1e-3 would accept any point
    # at weights of 1e-13)
    sol = tinympc.TinyMPC(scaled, rho=0.1 * scale, eps_abs=0.0, eps_rel=1e-9).solve(x0)
    assert sol.status == "solved" and sol.polished
    np.testing.assert_allclose(sol.u, tinympc.TinyMPC(base).solve(x0).u, rtol=0, atol=1e-9)


@pytest.mark.parametrize("x0,text", [
    ([1.0], "shape"),
    ([1.0, np.nan], "NaN"),
    ("ab", "cannot be converted"),
    ([1.0 + 3j, 0.0], "must be real"),
])
def test_x0_errors(x0, text):
    solver = tinympc.TinyMPC(make())
    with pytest.raises(tinympc.DataError, match=f"^x0: .*{text}"):
        solver.solve(x0)


def test_solve_without_x0_names_x0():
    solver = tinympc.TinyMPC(make())
    with pytest.raises(tinympc.DataError, match="^x0: no initial state"):
        solver.solve()


@pytest.mark.parametrize("kw,argument", [
    (dict(rho=0.0), "rho"),
    (dict(rho=-1.0), "rho"),
    (dict(rho="big"), "rho"),
    (dict(max_iter=0), "max_iter"),
    (dict(max_iter=2.5), "max_iter"),
    (dict(eps_abs=np.nan), "eps_abs"),
    (dict(eps_rel=-1), "eps_rel"),
    (dict(adaptive_rho="yes"), "adaptive_rho"),
    (dict(rho_ladder=(0.1, 10.0)), "rho_ladder"),
    (dict(rho_ladder=(1.0, -1.0)), "rho_ladder"),
    (dict(engine="gpu"), "engine"),
    (dict(not_a_setting=1), "not_a_setting"),
    (dict(time_limit=np.inf), "time_limit"),
])
def test_settings_errors(kw, argument):
    with pytest.raises(tinympc.SettingsError) as info:
        tinympc.TinyMPC(make(), **kw)
    assert isinstance(info.value, ValueError)
    assert str(info.value).startswith(f"{argument}: ")


def test_update_errors_leave_the_solver_usable():
    solver = tinympc.TinyMPC(make(u_min=-1, u_max=1))
    with pytest.raises(tinympc.DataError, match="^u_min: exceeds u_max"):
        solver.update(u_min=2.0)
    with pytest.raises(tinympc.DataError, match="^x_ref: "):
        solver.update(x_ref=np.ones(5))
    sol = solver.solve([0.5, 0.0])
    assert sol.status == "solved"
    assert np.max(np.abs(sol.u)) <= 1.0 + 1e-3


def test_update_of_an_upper_bound_below_the_lower_one_blames_the_upper_bound():
    solver = tinympc.TinyMPC(make(u_min=-1, u_max=1, x_min=-5, x_max=5))
    with pytest.raises(tinympc.DataError) as info:
        solver.update(u_max=-2)
    assert info.value.argument == "u_max"
    assert str(info.value) == "u_max: is below u_min at u_1, component 0 (-2 < -1)"
    with pytest.raises(tinympc.DataError,
                       match=r"^x_max: is below x_min at x_1, component 0 \(-6 < -5\)$"):
        solver.update(x_max=-6)
    with pytest.raises(tinympc.DataError,                 # a new lower bound: blamed as before
                       match=r"^u_min: exceeds u_max at u_1, component 0 \(2 > 1\)$"):
        solver.update(u_min=2)
    assert solver.solve([0.5, 0.0]).status == "solved"


def test_stages_are_counted_from_1_as_in_the_docs():
    x_min = np.full((10, 2), -1.0)
    x_min[3, 1] = 2.0                                    # x_4
    with pytest.raises(tinympc.DataError,
                       match=r"^x_min: exceeds x_max at x_4, component 1 \(2 > 1\)$"):
        make(x_min=x_min, x_max=1.0)
    G = np.ones((10, 1, 2))
    G[6] = 0.0                                           # x_7
    with pytest.raises(tinympc.DataError, match="^x_halfspaces: row 0 of G at x_7 is zero$"):
        make(x_halfspaces=(G, np.ones((10, 1))))
    h = np.full((9, 1), 5.0)
    h[0] = -5.0                                          # u_1
    with pytest.raises(tinympc.DataError, match="^u_halfspaces: row 0 at u_1 does not meet"):
        make(u_min=-1, u_max=1, u_halfspaces=(np.ones((1, 1)), h))


@pytest.mark.parametrize("G,h,text", [
    (np.ones((1, 5)), [1.0], "G has shape (1, 5), expected (p, 2) or (10, p, 2)"),
    (np.ones((10, 1, 5)), np.ones((10, 1)), "G has shape (10, 1, 5), expected"),
    (np.ones((3, 1, 2)), np.ones((3, 1)), "G has shape (3, 1, 2), expected"),
    (np.ones((1, 2)), np.ones(3), "h has shape (3,), expected (1,) or (10, 1)"),
    (np.ones((1, 2)), np.ones((4, 1)), "h has shape (4, 1), expected (1,) or (10, 1)"),
])
def test_halfspaces_of_the_wrong_shape_report_the_shape_passed(G, h, text):
    with pytest.raises(tinympc.DataError) as info:
        make(x_halfspaces=(G, h))
    assert str(info.value).startswith(f"x_halfspaces: {text}")


def test_problem_argument_type():
    with pytest.raises(tinympc.DataError, match="^problem: must be an MPCProblem"):
        tinympc.TinyMPC({"A": A})


def test_rho_zero_and_negative_get_the_same_rule():
    messages = []
    for value in (0.0, -1.0):
        with pytest.raises(tinympc.SettingsError) as info:
            tinympc.Settings(rho=value)
        assert info.value.argument == "rho"
        messages.append(str(info.value).replace(repr(value), "V"))
    assert messages[0] == messages[1] == "rho: must be finite and positive, got V"


@pytest.mark.parametrize("scaling", ["none", "cost"])
@pytest.mark.parametrize("bad", [dict(u_max=-5.0), dict(x_ref=np.ones(5)),
                                 dict(u_halfspaces=(np.ones((2, 1)), [-1.0, -1.0]))])
def test_a_refused_update_changes_nothing(scaling, bad):
    """update(A=..., <a bad argument>) raises and leaves the model, sets, references and
    caches as they were: the next solve is the one before the call, bit for bit."""
    prob = make(u_min=-0.4, u_max=0.4, x_min=-5.0, x_max=5.0)
    solver = tinympc.TinyMPC(prob, scaling=scaling)
    fresh = tinympc.TinyMPC(prob, scaling=scaling)
    x0 = np.array([1.0, 0.5])
    solver.solve(x0), fresh.solve(x0)
    with pytest.raises(tinympc.DataError):
        solver.update(A=1.1 * A, Q=2 * Q, **bad)
    assert np.array_equal(solver.problem.A, A) and np.array_equal(solver.problem.Q, Q)
    a, b = solver.solve(x0), fresh.solve(x0)
    assert a.status == b.status and np.array_equal(a.u, b.u) and np.array_equal(a.x, b.x)
    # and the update as meant, afterwards, takes
    solver.update(A=1.1 * A)
    assert np.array_equal(solver.problem.A, 1.1 * A)
    sol = solver.solve(x0)
    np.testing.assert_allclose(sol.x[1:], sol.x[:-1] @ (1.1 * A).T + sol.u @ B.T, atol=1e-12)


@pytest.mark.parametrize("growth,settings", [(1e6, {}), (1e6, {"engine": "numpy"}),
                                             (1e20, {"rho_scaling": "auto"}),
                                             (1e40, {"rho_scaling": "auto"})])
def test_caches_that_floating_point_cannot_hold_are_a_data_error(growth, settings):
    """A model growing by 1e6 per step over 12 stages: the cost-to-go of the Riccati caches
    leaves the floats' range or accuracy. Raw LinAlgError, ZeroDivisionError or 'array must
    not contain infs or NaNs' from the cache's Cholesky came out of the constructor; now a
    DataError naming A, the horizon and the model's growth."""
    rng = np.random.default_rng(0)
    A = (np.eye(4) + 0.1 * rng.standard_normal((4, 4))) * growth
    prob = tinympc.MPCProblem(A, rng.standard_normal((4, 2)), np.eye(4), np.eye(2), 12,
                              Qf=np.eye(4), u_min=-1.0, u_max=1.0)
    with pytest.raises(tinympc.DataError, match=r"^A: the Riccati recursion .* N = 12 stages"):
        tinympc.TinyMPC(prob, **settings)
    assert tinympc.TinyMPC(tinympc.MPCProblem(A / growth, prob.B, np.eye(4), np.eye(2), 12,
                                              Qf=np.eye(4), u_min=-1.0, u_max=1.0),
                           **settings).solve(np.ones(4)).status == "solved"


def test_a_halfspace_row_whose_norm_overflows_is_refused_by_name():
    """Rows are held with unit norm: a row of entries 1e200 (finite, its norm not) would
    become 0/inf; refused where it is, in the argument's name."""
    G = np.array([[1e200, 1e200]])
    with pytest.raises(tinympc.DataError, match=r"^u_halfspaces: row 0 of G at u_1 has a "
                                                r"norm beyond the floats' range"):
        tinympc.MPCProblem(np.eye(2), np.eye(2), np.eye(2), np.eye(2), 5,
                           u_halfspaces=(G, np.array([1.0])))
