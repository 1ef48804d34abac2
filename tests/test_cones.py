"""Second-order cones as a constraint set (tinympc.sets.ConeSets): the projection, the
problem's cone arguments, and solves of both engines against Clarabel on the stated SOCP."""

import warnings

import numpy as np
import pytest

import tinympc
from tinympc.errors import DataError
from tinympc.problem import stage_matrix, stage_vector
from tinympc.sets import ConeSets, project_cone

cp = pytest.importorskip("cvxpy")

ENGINES = ["numpy", "c"]
TIGHT = dict(abs_pri_tol=1e-9, abs_dua_tol=1e-9, rel_pri_tol=0.0, rel_dua_tol=0.0,
             max_iter=50000)


def _engine(name):
    if name == "c":
        pytest.importorskip("tinympc._core")
    return name


# ------------------------------------------------------------------ projection
@pytest.mark.parametrize("c", [0.25, 1.0, 3.0])
def test_cone_projection_is_the_euclidean_projection(c):
    """KKT of the projection: z in K, v - z in the polar cone, z'(v - z) = 0, for points
    inside, in the polar cone and in between; and the distance agrees with Clarabel."""
    rng = np.random.default_rng(1)
    for _ in range(60):
        v = rng.normal(size=4) * rng.choice([0.1, 1.0, 10.0])
        y, t = project_cone(v[:3], float(v[3]), c)
        z = np.append(y, t)
        d = v - z
        assert np.linalg.norm(z[:3]) <= c * z[3] + 1e-12 * max(1.0, abs(v).max())
        assert c * np.linalg.norm(d[:3]) <= -d[3] + 1e-12 * max(1.0, abs(v).max())
        assert abs(z @ d) <= 1e-12 * max(1.0, v @ v)
    v = np.array([1.0, -2.0, 0.5, 0.3])
    zv = cp.Variable(4)
    cp.Problem(cp.Minimize(cp.sum_squares(zv - v)), [cp.norm(zv[:3]) <= c * zv[3]]).solve(
        solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    y, t = project_cone(v[:3], float(v[3]), c)
    assert np.allclose(np.append(y, t), zv.value, atol=1e-7)


@pytest.mark.parametrize("c", [0.2, 1.0, 5.0])
def test_projection_within_a_depth_is_onto_the_points_that_deep_inside(c):
    """ConeSets.project_within(k, v, depth): the Euclidean projection onto the points of the
    cone at distance >= depth from its boundary (Clarabel on ||z_I|| <= c z_a - depth
    sqrt(1 + c^2)); depth 0 is the projection itself, bit for bit."""
    cones = ConeSets("u", 2, 4, [([0, 1, 2], c)])
    rng = np.random.default_rng(4)
    zv = cp.Variable(4)
    for _ in range(8):
        v, depth = 3 * rng.normal(size=4), float(rng.choice([1e-3, 0.1, 0.7]))
        z = cones.project_within(0, v, depth)
        boundary_distance = (c * z[2] - np.linalg.norm(z[:2])) / np.hypot(1.0, c)
        assert boundary_distance >= depth - 1e-12 and z[3] == v[3]
        cp.Problem(cp.Minimize(cp.sum_squares(zv - v)),
                   [cp.norm(zv[:2]) <= c * zv[2] - depth * np.hypot(1.0, c)]).solve(
            solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
        assert np.allclose(z, zv.value, atol=1e-7)
        assert np.array_equal(cones.project_within(0, v, 0.0), cones.project(0, v)[0])
        y, t = project_cone(v[:2], float(v[2]), c)
        assert np.array_equal(cones.project(0, v)[0], np.array([y[0], y[1], t, v[3]]))


def test_cone_sets_project_selected_components_and_leave_the_rest():
    cones = ConeSets("u", 2, 5, [([3, 0, 1], 0.5)])
    v = np.array([2.0, 0.0, 7.0, 1.0, -4.0])
    z, nu = cones.project(0, v)
    assert nu.size == 0
    assert z[2] == 7.0 and z[4] == -4.0          # components in no cone are free
    y, t = project_cone(v[[3, 0]], v[1], 0.5)
    assert np.allclose(z[[3, 0]], y) and np.isclose(z[1], t)
    assert cones.violation(0, z) <= 1e-15
    assert np.isclose(cones.violation(0, v), np.hypot(1.0, 2.0) - 0.0)
    amount, text = cones.worst_violation(1, v)
    assert amount > 0 and text.startswith("u_cones[0] at u_2:")


@pytest.mark.parametrize("cones, message", [
    ([([0, 1], 0.5), ([1, 2], 1.0)], "cone 1 uses component 1, which cone 0 uses already"),
    ([([0, 7], 0.5)], "indices must lie in 0..2"),
    ([([0], 0.5)], "at least two integers"),
    ([([0, 1], -1.0)], "coefficient c must be positive"),
    # c^2 overflows beyond 1.3e154: the C engine returned u = 0, off the optimum, as solved
    ([([0, 1, 2], 1e160)], "cone 0: a finite coefficient c must lie in [1e-150, 1e+150]"),
    ([([0, 1, 2], 1e-160)], "cone 0: a finite coefficient c must lie in [1e-150, 1e+150]"),
    ([([0, 1], [1.0, 2.0])], "has shape (2, 1), expected (1,) or (4, 1)"),
    ([[0, 1, 2]], "must be a pair (indices, c)"),
    (3, "must be a sequence of (indices, c) pairs"),
])
def test_bad_cones_are_refused_in_the_users_terms(cones, message):
    with pytest.raises(DataError) as err:
        tinympc.MPCProblem(np.eye(3), np.eye(3), np.eye(3), np.eye(3), N=5, u_cones=cones)
    assert "u_cones" in str(err.value) and message in str(err.value)


# ------------------------------------------------------------------ solves
def rocket(N=20, **kw):
    """A small landing problem: thrust cone on u, glide-slope cone on the position."""
    dt = 0.1
    A = np.eye(6)
    A[:3, 3:] = dt * np.eye(3)
    B = np.vstack([0.5 * dt * dt * np.eye(3), dt * np.eye(3)])
    f = np.zeros(6)
    f[2], f[5] = -0.5 * 9.81 * dt * dt, -9.81 * dt
    Q = np.diag([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])
    args = dict(Qf=10 * Q, f=f, u_min=[-10, -10, 0], u_max=[10, 10, 15],
                u_cones=[([0, 1, 2], 0.25)], x_cones=[([0, 1, 2], 0.5)])
    args.update(kw)
    return tinympc.MPCProblem(A, B, Q, 0.1 * np.eye(3), N, **args)


def reference(prob, x0):
    """The stated SOCP, solved by Clarabel as tightly as it goes. At its usual 1e-12 gap the
    inputs are only determined to sqrt(2 gap / lambda_min(R)) ~ 1e-5 here; at 1e-14 with a
    smaller regularisation it reaches ~1e-8 (and may call that "optimal_inaccurate")."""
    N, n, m = prob.N, prob.n, prob.m
    x, u = cp.Variable((N, n)), cp.Variable((N - 1, m))
    q, r, const = prob.linear_terms()
    cost = 0.5 * cp.quad_form(x[N - 1], prob.Qf) + q[N - 1] @ x[N - 1]
    cons = [x[0] == x0]
    for k in range(N - 1):
        cost += (0.5 * cp.quad_form(x[k], stage_matrix(prob.Q, k)) + q[k] @ x[k]
                 + 0.5 * cp.quad_form(u[k], stage_matrix(prob.R, k)) + r[k] @ u[k])
        cons.append(x[k + 1] == stage_matrix(prob.A, k) @ x[k] + stage_matrix(prob.B, k) @ u[k]
                    + stage_vector(prob.f, k))
    cone_cons = {}
    for V, sets, cones, first in ((x, prob.x_sets, prob.x_cones, 1),
                                  (u, prob.u_sets, prob.u_cones, 0)):
        for k in range(first, sets.stages):
            for j in np.flatnonzero(np.isfinite(sets.lower[k])):
                cons.append(V[k, j] >= sets.lower[k, j])
            for j in np.flatnonzero(np.isfinite(sets.upper[k])):
                cons.append(V[k, j] <= sets.upper[k, j])
            for j, (idx, c) in enumerate(zip(cones.indices, cones.coef[k])):
                if np.isfinite(c):
                    cons.append(cp.norm(V[k][list(idx[:-1])]) <= c * V[k, int(idx[-1])])
                    cone_cons[cones.name, k, j] = cons[-1]
    P = cp.Problem(cp.Minimize(cost), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        P.solve(solver="CLARABEL", tol_gap_abs=1e-14, tol_gap_rel=1e-14, tol_feas=1e-14,
                tol_ktratio=1e-10, static_regularization_constant=1e-12, max_iter=1000)
    status = "optimal" if P.status == "optimal_inaccurate" else P.status
    reference.cone_multipliers = {key: float(c.dual_value) for key, c in cone_cons.items()}
    return status, x.value, u.value, P.value + const


X0 = np.array([1.0, 0.5, 5.0, -0.5, 0.3, -1.0])


@pytest.mark.parametrize("engine", ENGINES)
def test_active_cones_agree_with_clarabel(engine):
    prob = rocket()
    status, xr, ur, obj = reference(prob, X0)
    assert status == "optimal"
    # both cones are active somewhere at the optimum (else this tests nothing)
    assert prob.u_cones.violation(0, ur[0]) > -1e-6
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), **TIGHT).solve(X0)
    # polished on the active cones (Newton steps on their surface)
    assert sol.status == "solved" and sol.polished
    assert np.abs(sol.u - ur).max() <= 1e-6
    assert np.abs(sol.x - xr).max() <= 1e-6
    assert abs(sol.objective - obj) <= 1e-6 * max(1.0, abs(obj))
    # the returned inputs hold the box exactly and the cone to rounding
    assert np.all(sol.u >= prob.u_sets.lower) and np.all(sol.u <= prob.u_sets.upper)
    assert max(prob.u_cones.violation(k, sol.u[k]) for k in range(prob.N - 1)) <= 1e-12 * 15


@pytest.mark.parametrize("engine", ENGINES)
def test_cone_duals_are_the_cone_multipliers(engine):
    """On cone j's components the dual is eta (y / ||y||, -c): eta against Clarabel's
    multiplier of ||y|| <= c t, and the direction along the active boundary."""
    prob = rocket()
    reference(prob, X0)
    eta_ref = reference.cone_multipliers
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), **TIGHT).solve(X0)
    scale = max(eta_ref.values())
    for (side, k, j), eta_k in eta_ref.items():
        cones = prob.u_cones if side == "u" else prob.x_cones
        dual = (sol.u_cone_dual if side == "u" else sol.x_cone_dual)[k]
        idx, c = cones.indices[j], cones.coef[k, j]
        eta = -dual[idx[-1]] / c
        assert abs(eta - eta_k) <= 1e-6 * scale, (side, k)
        y = (sol.u if side == "u" else sol.x)[k][idx[:-1]]
        if eta_k > 1e-3 * scale and np.linalg.norm(y) > 1e-6:   # on the boundary, not the apex
            assert np.allclose(dual[idx[:-1]], eta * y / np.linalg.norm(y), atol=1e-6 * scale)
    assert np.all(sol.x_cone_dual[0] == 0.0)


@pytest.mark.parametrize("engine", ENGINES)
def test_inactive_cones_are_polished_to_the_optimum(engine):
    """A thrust cone the box implies (||u_xy|| <= sqrt(2) <= 5 * 0.5): inactive at the optimum,
    so the polish solves on the boxes' active set, checks the cone and returns the optimum."""
    prob = rocket(u_cones=[([0, 1, 2], 5.0)], x_cones=None, u_min=[-1, -1, 0.5],
                  u_max=[1, 1, 15])
    status, xr, ur, obj = reference(prob, X0)
    sol = tinympc.TinyMPC(prob, engine=_engine(engine)).solve(X0)
    assert sol.status == "solved" and sol.polished
    assert np.abs(sol.u - ur).max() <= 1e-6
    assert abs(sol.objective - obj) <= 1e-7 * max(1.0, abs(obj))


@pytest.mark.parametrize("engine", ENGINES)
def test_engines_agree_iterate_by_iterate(engine):
    prob = rocket()
    a = tinympc.TinyMPC(prob, engine="numpy", max_iter=40, polishing=False).solve(X0)
    b = tinympc.TinyMPC(prob, engine=_engine(engine), max_iter=40, polishing=False).solve(X0)
    assert a.iterations == b.iterations == 40
    assert np.allclose(a.u, b.u, atol=1e-10) and np.allclose(a.x, b.x, atol=1e-10)
    assert a.status == b.status


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("max_iter", [1, 3, 10])
def test_returned_inputs_meet_box_and_cone_at_any_budget(engine, max_iter):
    prob = rocket()
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), max_iter=max_iter).solve(X0)
    assert np.all(sol.u >= prob.u_sets.lower) and np.all(sol.u <= prob.u_sets.upper)
    assert max(prob.u_cones.violation(k, sol.u[k]) for k in range(prob.N - 1)) <= 1e-9


@pytest.mark.parametrize("case", ["halfspaces", "thin box", "no anchor holds"])
def test_returned_inputs_meet_cones_where_alternating_projections_do_not(case):
    """A cone with input halfspaces whose intersection is small (|u_0| <= 1.64 u_1 and
    three rows through small offsets), and a box that meets a wide cone in a thin region:
    50 alternating projections leave the cone violated by up to 0.68 and 4e-3 at small
    budgets; the output is then shrunk toward an anchor in both sets. Both engines give the
    same inputs."""
    rng = np.random.default_rng({"halfspaces": 0, "thin box": 9, "no anchor holds": 3}[case])
    worst, engines_apart = 0.0, 0.0
    for trial in range(25):
        if case == "halfspaces":
            n, m, N = 3, 2, 11
            G = np.array([[0.39284, 0.77852], [1.76076, 0.95298], [-0.19015, -0.40045]])
            h = np.array([0.18366, 0.21263, 0.07352])
            A, B = np.eye(n) + 0.2 * rng.normal(size=(n, n)), rng.normal(size=(n, m))
            prob = tinympc.MPCProblem(A, B, np.eye(n), np.eye(m), N, Qf=10 * np.eye(n),
                                      u_halfspaces=(G, h), u_cones=[([0, 1], 1.63649)])
            x0 = 2 * rng.normal(size=n)
        elif case == "no anchor holds":
            # a cone on three of four inputs with two random halfspaces: neither the cone's
            # axis point nor its projection onto the halfspaces is in both sets on 8% of
            # these; before the interior anchor the output was left outside the cone by up
            # to 0.29 (numpy_engine._interior_anchor)
            n, m, N = 5, 4, 10
            A, B = np.eye(n) + 0.1 * rng.normal(size=(n, n)), 0.3 * rng.normal(size=(n, m))
            G, h = rng.normal(size=(2, m)), rng.uniform(0.05, 1.0, 2)   # u = 0 in both
            prob = tinympc.MPCProblem(A, B, np.eye(n), 0.1 * np.eye(m), N,
                                      x_ref=5 * rng.normal(size=n), u_ref=3 * rng.normal(size=m),
                                      u_halfspaces=(G, h),
                                      u_cones=[([0, 1, 2], float(rng.choice([0.2, 1.0, 5.0])))])
            x0 = rng.normal(size=n)
        else:
            n, m, N = int(rng.integers(2, 6)), int(rng.integers(3, 6)), int(rng.integers(3, 15))
            A, B = np.eye(n) + 0.2 * rng.normal(size=(n, n)), rng.normal(size=(n, m))
            c = float(rng.uniform(0.1, 3.0))
            prob = tinympc.MPCProblem(A, B, np.eye(n), 0.1 * np.eye(m), N, Qf=np.eye(n),
                                      u_min=-rng.uniform(0.1, 1, m), u_max=rng.uniform(0.1, 1, m),
                                      u_cones=[(list(range(m)), c)])
            x0 = 3 * rng.normal(size=n)
        for max_iter in (1, 2, 5, 50):
            sols = [tinympc.TinyMPC(prob, engine=_engine(e), max_iter=max_iter).solve(x0)
                    for e in ENGINES]
            for sol in sols:
                worst = max(worst, max(max(prob.u_sets.violation(k, sol.u[k]),
                                           prob.u_cones.violation(k, sol.u[k]))
                                       for k in range(N - 1)))
            engines_apart = max(engines_apart, np.abs(sols[0].u - sols[-1].u).max())
    assert worst <= 1e-9
    assert engines_apart <= 1e-9


def test_cone_and_box_that_do_not_meet_are_refused():
    """||u_xy|| <= u_z needs u_z >= 0; the box asks u_z <= -1: no input exists. As for
    halfspaces that miss the box, the problem is refused where it is stated (before: a
    `primal_infeasible` status after the certificate's iterations)."""
    with pytest.raises(DataError, match=r"^u_cones: cone 0 at u_1 does not meet the box .* "
                                        r"\|\|\.\|\| = 0 > 0\.25 \* u_max\[2\] = -0\.25"):
        rocket(u_min=[-10, -10, -5], u_max=[10, 10, -1], x_cones=None)


@pytest.mark.parametrize("engine", ENGINES)
def test_cone_and_halfspaces_that_do_not_meet_are_certified_infeasible(engine):
    """The same as a halfspace u_z <= -1: no input exists, the certificate says so."""
    prob = rocket(x_cones=None, u_min=[-10, -10, -5],
                  u_halfspaces=(np.array([[0.0, 0.0, 1.0]]), np.array([-1.0])))
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), max_iter=5000).solve(X0)
    assert sol.status == "primal_infeasible"


@pytest.mark.parametrize("engine", ENGINES)
def test_x0_outside_the_state_cone_names_the_cone(engine):
    prob = rocket()
    x0 = np.array([3.0, 0.0, 1.0, 0.0, 0.0, 0.0])   # ||(3, 0)|| > 0.5 * 1
    sol = tinympc.TinyMPC(prob, engine=_engine(engine)).solve(x0)
    assert sol.status == "primal_infeasible"
    assert "x_cones[0] at x_1" in sol.reason


@pytest.mark.parametrize("engine", ENGINES)
def test_warm_start_shift_and_update_of_cones(engine):
    prob = rocket()
    s = tinympc.TinyMPC(prob, engine=_engine(engine), **TIGHT)
    first = s.solve(X0)
    x1 = first.x[1]
    status, xr, ur, obj = reference(prob, x1)
    wc = s.workspace.wc.copy()
    s.update_settings(max_iter=1)
    s.solve(x1)                             # the shift moves the cones' copy too
    assert np.allclose(s.workspace.wc_prev[:-1], wc[1:]) and np.allclose(
        s.workspace.wc_prev[-1], wc[-1])
    s.update_settings(max_iter=TIGHT["max_iter"])
    s.solve(first.x[0])
    again = s.solve(x1)                     # shifted warm start
    assert again.status == "solved" and np.abs(again.u - ur).max() <= 1e-6
    # a wider thrust cone: new coefficient, same copies (caches kept)
    caches = s.caches
    s.update(u_cones=[([0, 1, 2], 0.5)])
    assert s.caches is caches
    status, xr, ur, obj = reference(s.problem, X0)
    assert np.abs(s.solve(X0).u - ur).max() <= 1e-6
    # no cones: one copy less, the caches are rebuilt, the QP's optimum is found
    s.update(u_cones=(), x_cones=())
    assert s.caches is not caches and len(s.workspace.wc) == 0
    status, xr, ur, obj = reference(s.problem, X0)
    sol = s.solve(X0)
    assert sol.polished and np.abs(sol.u - ur).max() <= 1e-7


@pytest.mark.parametrize("engine", ENGINES)
def test_cones_with_time_varying_dynamics(engine):
    """Thrust and glide cones on an LTV problem (the mass burns: B_k grows along the
    horizon): the same consensus copies over per-stage caches, against Clarabel."""
    base = rocket()
    N = base.N
    scale = np.linspace(1.0, 1.3, N - 1)[:, None, None]
    prob = tinympc.MPCProblem(base.A, base.B[None] * scale, base.Q, base.R, N, Qf=base.Qf,
                              f=base.f, u_min=[-10, -10, 0], u_max=[10, 10, 15],
                              u_cones=[([0, 1, 2], 0.25)], x_cones=[([0, 1, 2], 0.5)])
    assert prob.time_varying
    status, xr, ur, obj = reference(prob, X0)
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), **TIGHT).solve(X0)
    assert sol.status == "solved"
    assert np.abs(sol.u - ur).max() <= 1e-6 and np.abs(sol.x - xr).max() <= 1e-6
    assert abs(sol.objective - obj) <= 1e-6 * max(1.0, abs(obj))


def test_per_stage_coefficients_and_stages_without_a_cone():
    c = np.full(19, 0.25)
    c[10:] = np.inf          # no thrust cone from u_11 on
    prob = rocket(u_cones=[([0, 1, 2], c)], x_cones=None)
    status, xr, ur, obj = reference(prob, X0)
    sol = tinympc.TinyMPC(prob, **TIGHT).solve(X0)
    assert np.abs(sol.u - ur).max() <= 1e-6


def test_generated_code_solves_cones_like_the_extension_on_host(tmp_path):
    """Generated C (double) with the rocket's cones: the closed loop of the example program
    gives, step by step, the Python solver's statuses, iterations and first inputs."""
    from test_codegen import _compare_closed_loop, _need, _records
    from tinympc.codegen import mcu
    _need("host")
    prob = rocket(N=12)
    folder = tinympc.TinyMPC(prob).codegen(str(tmp_path / "rocket"), use_float=False, x0=X0,
                                           steps=6)
    with open(folder + "/tinympc_data.c") as fh:
        text = fh.read()
    assert "u_cone_index" in text and "x_cone_coef" in text
    with open(folder + "/config.mk") as fh:
        assert "TINY_NO_CONES" not in fh.read()      # the cones' code stays in
    records = _records(mcu.run(mcu.build(folder, "host"), "host"))
    assert len(records) == 6
    _compare_closed_loop(records, tinympc.TinyMPC(rocket(N=12), engine="numpy"), atol=1e-9)
    for _, _, _, u0 in records:
        assert prob.u_cones.violation(0, u0) <= 1e-9 and np.all(u0 <= prob.u_sets.upper[0])


def test_generated_code_solves_cones_in_float32_on_the_emulator(tmp_path):
    from test_codegen import _compare_closed_loop, _need, _records
    from tinympc.codegen import mcu
    _need("cm4", "qemu")
    folder = tinympc.TinyMPC(rocket(N=12)).codegen(str(tmp_path / "rocket32"), use_float=True,
                                                   x0=X0, steps=4, polish=False)
    records = _records(mcu.run(mcu.build(folder, "cm4"), "cm4"))
    reference = tinympc.TinyMPC(rocket(N=12), engine="numpy", polishing=False)
    # float32 against float64 over ~130 iterations: measured 8e-6 (inputs of size ~6)
    _compare_closed_loop(records, reference, atol=5e-5, same_iterations=False)


# ------------------------------------------------------- empty sets and certificates
def _wide_cone_system():
    rng = np.random.default_rng(0)
    n, m = 4, 3
    return (np.eye(n) + 0.1 * rng.standard_normal((n, n)), 0.5 * rng.standard_normal((n, m)),
            np.eye(n), np.eye(m), np.array([0.3, -0.2, 1.0, 0.5]))


def test_a_cone_that_misses_the_box_is_refused_and_an_update_to_one_is_atomic():
    """u_0 >= 1 needs ||(u_0, u_1)|| >= 1, but the cone holds it below 100 u_2 <= 0.9: the
    set of every stage is empty (before: `solved` at the default tolerances with u_0 outside
    the cone, at 1e-3 from it in distance, 10% in the cone's own terms)."""
    A, B, Q, R, x0 = _wide_cone_system()
    cone = [([0, 1, 2], 100.0)]
    with pytest.raises(DataError, match=r"^u_cones: cone 0 at u_1 does not meet the box u_min "
                                        r"<= u <= u_max: the box's point nearest its axis has "
                                        r"\|\|\.\|\| = 1 > 100 \* u_max\[2\] = 0\.9 "):
        tinympc.MPCProblem(A, B, Q, R, 8, u_cones=cone, u_min=[1, -5, -5], u_max=[5, 5, 0.009])
    prob = tinympc.MPCProblem(A, B, Q, R, 8, u_cones=cone, u_min=[1, -5, -5],
                              u_max=[5, 5, 0.011])
    solver = tinympc.TinyMPC(prob)
    before = solver.solve(x0).u.copy()
    with pytest.raises(DataError, match="^u_cones: cone 0 at u_1 does not meet the box"):
        solver.update(u_max=[5, 5, 0.009])
    assert prob.u_sets.upper[0, 2] == 0.011 and solver.problem.u_sets.upper[0, 2] == 0.011
    with pytest.raises(DataError, match="^u_cones: cone 0 at u_1 does not meet the box"):
        prob.set_constraints(u_max=[5, 5, 5], u_cones=[([0, 1, 2], 0.1)])   # 1 > 0.1 * 5
    assert prob.u_cones.coef[0, 0] == 100.0 and prob.u_sets.upper[0, 2] == 0.011
    np.testing.assert_array_equal(tinympc.TinyMPC(prob).solve(x0).u, before)


def test_a_cvxpy_cone_that_misses_the_box_is_infeasible():
    A, B, _, _, x0 = _wide_cone_system()
    N, c = 8, 100.0
    top = cp.Parameter(nonneg=True, value=0.9 / c)
    x, u = cp.Variable((N, 4)), cp.Variable((N - 1, 3))
    cons = [x[0] == x0] + [x[k + 1] == A @ x[k] + B @ u[k] for k in range(N - 1)]
    cons += [u[:, 0] >= 1, u[:, 0] <= 5, cp.abs(u[:, 1]) <= 5, u[:, 2] <= top, u[:, 2] >= -5]
    cons += [cp.norm(u[k, :2]) <= c * u[k, 2] for k in range(N - 1)]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)), cons)
    for value, status in ((0.9 / c, "infeasible"), (2.0 / c, "optimal"),
                          (0.9 / c, "infeasible")):
        top.value = value
        prob.solve(solver="CLARABEL")
        assert prob.status == status
        prob.solve(solver="TINYMPC")
        assert prob.status == status


@pytest.mark.parametrize("c", [10.0, 100.0])
def test_infeasibility_with_a_wide_cone_is_certified(c):
    """Halfspaces u_0 >= 100 and u_2 <= 90 / c against the cone ||(u_0, u_1)|| <= c u_2: the
    certificate's direction is tested against the polar cone by its distance (c ||d_I|| +
    d_a <= tol sqrt(1 + c^2)); with the tolerance on c ||d_I|| + d_a itself, c = 100 was never
    certified (20000 iterations, max_iter_reached)."""
    A, B, Q, R, x0 = _wide_cone_system()
    G, h = np.array([[-1.0, 0, 0], [0, 0, 1.0]]), np.array([-100.0, 90.0 / c])
    prob = tinympc.MPCProblem(A, B, Q, R, 8, u_cones=[([0, 1, 2], c)], u_halfspaces=(G, h))
    sol = tinympc.TinyMPC(prob, engine=_engine("c"), max_iter=20000).solve(x0)
    assert sol.status == "primal_infeasible"
    assert np.all(G @ sol.u.T <= h[:, None] + 1e-9)          # the output still in the rows
    # the polar-cone test at a direction just outside it (within tol in distance)
    cones = prob.u_cones
    d = np.array([1.0, 0.0, -c]) / np.hypot(1.0, c)           # on the polar cone's surface
    normal = np.array([c, 0.0, 1.0]) / np.hypot(1.0, c)       # its outward unit normal there
    assert cones.support_bound(0, d + 0.5e-9 * normal, np.zeros(0), 1e-9) == 0.0
    assert cones.support_bound(0, d + 2e-9 * normal, np.zeros(0), 1e-9) == np.inf


@pytest.mark.parametrize("max_iter", [1, 5, 500])
@pytest.mark.parametrize("polishing", [True, False])
def test_an_input_cone_narrow_beside_its_box_holds_the_returned_input(engine, max_iter,
                                                                       polishing):
    """||(u_0, u_1)|| <= 0.01 u_2 with u_0 >= 0.5 in its box: the sets meet only where
    u_2 >= 50. Alternating projections crawl between so narrow a cone and the box, the
    interior anchor was not found and the output was left outside the cone by 0.5 on
    every status (a new user's measurement); the anchor is now also tried with the cone
    at its widest within the box (its axis at its upper bound)."""
    rng = np.random.default_rng(0)
    n, m, N = 4, 3, 8
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    lo, hi = np.array([0.5, -1.0, 0.0]), np.array([1.0, 1.0, 100.0])
    prob = tinympc.MPCProblem(A, B, np.eye(n), 0.3 * np.eye(m), N, Qf=np.eye(n), u_min=lo,
                              u_max=hi, u_ref=rng.normal(size=(N - 1, m)) * 10,
                              u_cones=[([0, 1, 2], 0.01)])
    sol = tinympc.TinyMPC(prob, engine=engine, max_iter=max_iter,
                          polishing=polishing).solve(rng.normal(size=n))
    cone = np.linalg.norm(sol.u[:, :2], axis=1) - 0.01 * sol.u[:, 2]
    assert np.max(cone) <= 1e-12 * np.max(np.abs(sol.u))
    assert np.all(sol.u >= lo) and np.all(sol.u <= hi)
