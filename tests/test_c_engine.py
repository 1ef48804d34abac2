"""The compiled C core against the NumPy reference engine: same iterates, same decisions.

Every comparison runs the same problem with the same settings on both engines
and checks the whole workspace (x, u, z, w, y, g and the halfspace multipliers),
the iteration count, the status, the residuals and the rho switches, to 1e-10.
The problems have active constraints (checked), so projections, the
certificate and the rho ladder are all exercised.
"""

import numpy as np
import pytest

import tinympc
from tinympc import DataError, MPCProblem, TinyMPC
from tinympc.solution import MAX_ITER_REACHED, PRIMAL_INFEASIBLE, SOLVED, TIME_LIMIT_REACHED

_core = pytest.importorskip("tinympc._core", reason="the C core (tinympc._core) is not built")
from tinympc.engine import c_engine  # noqa: E402

TOL = 1e-10
WS_FIELDS = ("x", "u", "z", "w", "y", "g", "nu_x", "nu_u", "nu_x_prev", "nu_u_prev", "qt", "rt",
             "p", "d", "z_prev", "w_prev")


def random_system(rng, n, m, radius=1.05):
    A = rng.standard_normal((n, n))
    A *= radius / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((n, m))
    return A, B


def random_problem(seed, n=5, m=2, N=12, dense=False, halfspaces=None, qf="lqr", refs=False,
                   affine=False, x_box=True, u_box=0.6, radius=1.05, ref_scale=0.5):
    """A random problem; ``halfspaces``: None, or (px, pu) rows per stage."""
    rng = np.random.default_rng(seed)
    A, B = random_system(rng, n, m, radius)
    if dense:
        L = rng.standard_normal((n, n))
        Q = L @ L.T / n + 0.1 * np.eye(n)
        M = rng.standard_normal((m, m))
        R = M @ M.T / m + 0.1 * np.eye(m)
    else:
        Q = np.diag(rng.uniform(0.5, 2.0, n))
        R = np.diag(rng.uniform(0.1, 1.0, m))
    kw = {}
    if qf == "random":
        L = rng.standard_normal((n, n))
        kw["Qf"] = L @ L.T + np.eye(n)
    elif qf == "zero":
        kw["Qf"] = np.zeros((n, n))
    if affine:
        kw["f"] = 0.05 * rng.standard_normal(n)
    if refs:
        kw["x_ref"] = ref_scale * rng.standard_normal((N, n))
        kw["u_ref"] = 0.1 * rng.standard_normal((N - 1, m))
        kw["q"] = 0.1 * rng.standard_normal((N, n))
    if x_box:
        kw["x_min"] = -rng.uniform(1.5, 3.0, n)
        kw["x_max"] = rng.uniform(1.5, 3.0, n)
    if u_box is not None:
        kw["u_min"] = -u_box
        kw["u_max"] = u_box
    if halfspaces is not None:
        px, pu = halfspaces
        if px:
            G = rng.standard_normal((N, px, n))
            G /= np.linalg.norm(G, axis=2, keepdims=True)
            h = rng.uniform(0.5, 1.5, (N, px))
            h[rng.random((N, px)) < 0.2] = np.inf   # some unused rows
            h[0] = np.inf                           # x_1 = x0 is data
            kw["x_halfspaces"] = (G, h)
        if pu:
            G = rng.standard_normal((pu, m))
            G /= np.linalg.norm(G, axis=1, keepdims=True)
            h = rng.uniform(0.2, 0.5, pu)
            kw["u_halfspaces"] = (G, h)
    return MPCProblem(A, B, Q, R, N, **kw)


def start(problem, seed, scale=1.5):
    """A random initial state inside the stage-1 state box."""
    x0 = scale * np.random.default_rng(seed).standard_normal(problem.n)
    return np.clip(x0, 0.9 * problem.x_sets.lower[0], 0.9 * problem.x_sets.upper[0])


def pair(problem_factory, **settings):
    """The same problem on both engines (ADMM's iterates: polishing off unless asked for)."""
    settings.setdefault("polishing", False)
    ref = TinyMPC(problem_factory(), engine="numpy", **settings)
    fast = TinyMPC(problem_factory(), engine="c", **settings)
    assert ref._engine.__name__.endswith("numpy_engine")
    assert fast._engine is c_engine
    return ref, fast


def assert_same(ref, fast, sol_ref, sol_fast):
    assert sol_fast.status == sol_ref.status
    assert sol_fast.iterations == sol_ref.iterations
    assert sol_fast.rho_switches == sol_ref.rho_switches
    assert sol_fast.rho == sol_ref.rho
    assert fast.workspace.rho_index == ref.workspace.rho_index
    for name in ("primal_residual", "dual_residual"):
        a, b = getattr(sol_ref, name), getattr(sol_fast, name)
        if np.isinf(a):
            assert np.isinf(b)
        else:
            assert abs(a - b) <= TOL * max(1.0, abs(a)), name
    for name in WS_FIELDS:
        a, b = getattr(ref.workspace, name), getattr(fast.workspace, name)
        assert a.shape == b.shape, name
        scale = max(1.0, float(np.max(np.abs(a)))) if a.size else 1.0
        err = float(np.max(np.abs(a - b))) if a.size else 0.0
        assert err <= TOL * scale, f"{name}: max difference {err:.3e}"
    np.testing.assert_allclose(sol_fast.u, sol_ref.u, rtol=0, atol=TOL)


def closed_loop(ref, fast, x0, steps, rng, kick=0.0):
    """Solve, apply u0, step the (disturbed) system; compare after every solve."""
    prob = ref.problem
    statuses = []
    x = np.array(x0, dtype=float)
    for _ in range(steps):
        s_ref = ref.solve(x)
        s_fast = fast.solve(x)
        assert_same(ref, fast, s_ref, s_fast)
        statuses.append(s_ref.status)
        x = prob.A @ x + prob.B @ s_ref.u[0] + prob.f + kick * rng.standard_normal(prob.n)
        x = np.clip(x, 0.9 * prob.x_sets.lower[0], 0.9 * prob.x_sets.upper[0])
    return statuses


def active_fraction(sol, problem):
    """Share of inputs at a bound (to check the constraints do bite)."""
    u = sol.u
    at = np.isclose(np.abs(u), problem.u_sets.upper[0, 0], atol=1e-3)
    return float(np.mean(at))


# --------------------------------------------------------------- iterates


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("max_iter", [1, 2, 7, 60])
def test_iterates_after_k_iterations(seed, max_iter):
    """Stopping after k iterations leaves the same workspace in both engines."""
    factory = lambda: random_problem(seed, dense=True, qf="random", refs=True, affine=True)
    ref, fast = pair(factory, max_iter=max_iter, eps_abs=1e-9, eps_rel=0.0)
    x0 = start(ref.problem, seed, 2.0)
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    # seed 2's x_2 cannot meet its bounds from this x0 (Clarabel: infeasible), which the
    # first transition proves; the others stop at max_iter
    assert s_ref.status == s_fast.status == (PRIMAL_INFEASIBLE if seed == 2 else MAX_ITER_REACHED)
    assert s_ref.iterations == max_iter
    assert_same(ref, fast, s_ref, s_fast)


@pytest.mark.parametrize("options", [
    dict(),
    dict(dense=True),
    dict(qf="random", refs=True, affine=True, radius=0.98),
    dict(qf="zero", dense=True, refs=True),
    dict(x_box=False, u_box=0.3),
    dict(n=3, m=1, N=2),
    dict(n=12, m=4, N=20, dense=True, refs=True),
])
def test_closed_loop_box(options):
    factory = lambda: random_problem(11, **options)
    ref, fast = pair(factory, eps_abs=1e-5, eps_rel=1e-5, max_iter=800)
    rng = np.random.default_rng(5)
    x0 = start(ref.problem, 5)
    first_ref = ref.solve(x0)
    first_fast = fast.solve(x0)
    assert_same(ref, fast, first_ref, first_fast)
    assert active_fraction(first_ref, ref.problem) > 0.0, "input box never active"
    statuses = closed_loop(ref, fast, x0, 4, rng, kick=0.5)
    assert SOLVED in statuses


def feasible(problem, x0):
    """Clarabel finds a solution of the stated QP (the test problem is well posed)."""
    qpsolvers = pytest.importorskip("qpsolvers")
    qp = tinympc.to_qp(problem, x0)
    G = qp.G if qp.G is not None and qp.G.shape[0] else None
    with np.errstate(all="ignore"), __import__("warnings").catch_warnings():
        __import__("warnings").simplefilter("ignore")
        sol = qpsolvers.solve_problem(qpsolvers.Problem(
            qp.P, qp.q, G, qp.h if G is not None else None, qp.A, qp.b, qp.lb, qp.ub),
            solver="clarabel")
    return sol.found


HALFSPACE_CASES = [  # (seed, (p_x, p_u), dense Q and random Qf), all feasible from x0
    (5, (1, 0), True), (1, (0, 1), False), (1, (3, 2), False), (1, (4, 3), False),
    (3, (1, 0), True), (3, (0, 1), True), (3, (4, 3), True), (5, (3, 2), True)]


def halfspace_problem(seed, halfspaces, dense, **kw):
    return random_problem(seed, N=8, halfspaces=halfspaces, refs=True, dense=dense,
                          qf="random" if dense else "lqr", radius=0.98, ref_scale=1.5, **kw)


@pytest.mark.parametrize("seed, halfspaces, dense", HALFSPACE_CASES)
def test_closed_loop_halfspaces(seed, halfspaces, dense):
    factory = lambda: halfspace_problem(seed, halfspaces, dense)
    ref, fast = pair(factory, eps_abs=1e-5, eps_rel=1e-5, max_iter=150)
    rng = np.random.default_rng(seed)
    x = start(ref.problem, seed, 1.0)
    assert feasible(ref.problem, x)
    prob, active, statuses = ref.problem, False, []
    for _ in range(3):
        s_ref, s_fast = ref.solve(x), fast.solve(x)
        assert_same(ref, fast, s_ref, s_fast)
        statuses.append(s_ref.status)
        # some halfspace multiplier positive: the projections did real work
        active |= bool(np.any(ref.workspace.nu_x > 0) or np.any(ref.workspace.nu_u > 0))
        x = prob.A @ x + prob.B @ s_ref.u[0] + prob.f + 0.3 * rng.standard_normal(prob.n)
        x = np.clip(x, 0.9 * prob.x_sets.lower[0], 0.9 * prob.x_sets.upper[0])
    assert active
    assert statuses[0] == SOLVED


@pytest.mark.parametrize("rho, ladder", [(0.001, (1.0, 10.0, 100.0, 1e3, 1e4)),
                                         (1e3, (1e-4, 1e-3, 1e-2, 0.1, 1.0))])
def test_adaptive_rho_switches(rho, ladder):
    """A poor initial rho at one end of the ladder: both engines walk it the same way."""
    factory = lambda: random_problem(3, n=6, m=2, N=15, dense=True, refs=True, radius=0.98,
                                     ref_scale=1.5)
    ref, fast = pair(factory, rho=rho, rho_ladder=ladder, adaptive_rho_interval=5,
                     eps_abs=1e-6, eps_rel=1e-6, max_iter=500)
    x0 = start(ref.problem, 3, 2.0)
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.rho_switches >= 1
    assert s_ref.rho != rho
    assert_same(ref, fast, s_ref, s_fast)


@pytest.mark.parametrize("check_termination", [1, 3, 10])
def test_check_termination_interval(check_termination):
    factory = lambda: random_problem(6, halfspaces=(2, 1), radius=0.98, refs=True,
                                     ref_scale=1.5)
    ref, fast = pair(factory, check_termination=check_termination, adaptive_rho_interval=6)
    x0 = start(ref.problem, 4, 1.0)
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.status == SOLVED
    assert_same(ref, fast, s_ref, s_fast)
    assert s_ref.iterations % check_termination == 0


def test_rel_dua_tol_zero_and_no_adaptation():
    factory = lambda: halfspace_problem(3, (4, 3), True)
    ref, fast = pair(factory, rel_dua_tol=0.0, adaptive_rho=False, max_iter=300)
    x0 = start(ref.problem, 3, 1.0)
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.status == SOLVED
    assert_same(ref, fast, s_ref, s_fast)


# ------------------------------------------------------------ infeasibility


def test_primal_infeasible():
    """x_2 must lie in a box that inputs in [-0.1, 0.1] cannot reach from x0."""
    n, m, N = 2, 1, 5
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    factory = lambda: MPCProblem(A, B, np.eye(n), np.eye(m), N, u_min=-0.1, u_max=0.1,
                                 x_min=[-10.0, -1.0], x_max=[10.0, 1.0])
    ref, fast = pair(factory, max_iter=2000)
    x0 = np.array([0.0, 3.0])
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.status == PRIMAL_INFEASIBLE
    assert_same(ref, fast, s_ref, s_fast)


def test_primal_infeasible_with_halfspaces():
    n, m, N = 2, 1, 4
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    G = np.array([[0.0, 1.0], [1.0, 1.0]])
    h = np.array([1.0, 2.0])
    factory = lambda: MPCProblem(A, B, np.eye(n), np.eye(m), N, u_min=-0.1, u_max=0.1,
                                 x_halfspaces=(G, h), u_halfspaces=(np.array([[1.0]]), [0.05]))
    ref, fast = pair(factory, max_iter=2000)
    x0 = np.array([0.0, 3.0])
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.status == PRIMAL_INFEASIBLE
    assert_same(ref, fast, s_ref, s_fast)


def test_infeasible_x0_is_reported_by_both():
    factory = lambda: random_problem(8)
    ref, fast = pair(factory)
    x0 = np.full(5, 10.0)   # outside the x box at stage 1
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.status == PRIMAL_INFEASIBLE
    assert_same(ref, fast, s_ref, s_fast)


def test_empty_set_in_projection_raises_in_both():
    """A halfspace that misses the box by less than the validation tolerance."""
    A, B = np.eye(2), np.eye(2)
    G = np.array([[-1.0, 0.0]])
    h = np.array([-1.0 - 1e-13])          # x_1 >= 1 + 1e-13 with x_1 <= 1
    factory = lambda: MPCProblem(A, B, np.eye(2), np.eye(2), 4, Qf=np.eye(2), x_min=-1.0,
                                 x_max=1.0, x_halfspaces=(G, h))
    for engine in ("numpy", "c"):
        solver = TinyMPC(factory(), engine=engine)
        with pytest.raises(FloatingPointError, match="empty constraint set"):
            solver.solve(np.zeros(2))


# ----------------------------------------------------------- limits


def test_time_limit():
    factory = lambda: random_problem(9, n=8, m=3, N=30)
    ref, fast = pair(factory, time_limit=1e-9, eps_abs=1e-9, eps_rel=0.0,
                     check_termination=5)
    x0 = np.random.default_rng(9).standard_normal(8)
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.status == TIME_LIMIT_REACHED
    assert s_ref.iterations == 1
    assert np.isfinite(s_fast.primal_residual)
    assert_same(ref, fast, s_ref, s_fast)


def test_generous_time_limit_does_not_interfere():
    factory = lambda: random_problem(9)
    ref, fast = pair(factory, time_limit=60.0)
    x0 = np.random.default_rng(9).standard_normal(5)
    s_ref, s_fast = ref.solve(x0), fast.solve(x0)
    assert s_ref.status == SOLVED
    assert_same(ref, fast, s_ref, s_fast)


def test_verbose_prints_the_same_lines(capsys):
    factory = lambda: random_problem(10)
    ref, fast = pair(factory, verbose=True, max_iter=12)
    x0 = np.random.default_rng(10).standard_normal(5)
    ref.solve(x0)
    out_ref = capsys.readouterr().out
    fast.solve(x0)
    out_fast = capsys.readouterr().out
    assert out_ref.count("\n") >= 1
    assert out_fast == out_ref


# ------------------------------------------------------- updates, warm start


def test_updates_between_solves_rebind():
    """New bounds, new (differently many) halfspaces, references and rho: same results."""
    factory = lambda: random_problem(12, N=8, halfspaces=(1, 0))
    ref, fast = pair(factory, eps_abs=1e-5, eps_rel=1e-5, max_iter=150)
    rng = np.random.default_rng(12)
    x0 = rng.standard_normal(5)
    assert_same(ref, fast, ref.solve(x0), fast.solve(x0))
    G = rng.standard_normal((3, 2))
    for s in (ref, fast):
        s.update(u_max=0.3, u_halfspaces=(G, np.full(3, 0.2)))
    assert_same(ref, fast, ref.solve(x0), fast.solve(x0))
    G2 = rng.standard_normal((2, 5))
    for s in (ref, fast):
        s.update(x_ref=0.3 * np.ones(5), x_halfspaces=(G2, np.array([0.5, 0.7])))
    assert fast.workspace.nu_x.shape == (8, 2)
    assert_same(ref, fast, ref.solve(x0), fast.solve(x0))
    for s in (ref, fast):
        s.update_settings(rho=4.0)
    assert_same(ref, fast, ref.solve(x0), fast.solve(x0))
    for s in (ref, fast):
        s.warm_start(u=np.zeros((7, 2)))
    assert_same(ref, fast, ref.solve(x0), fast.solve(x0))
    for s in (ref, fast):
        s.update_settings(warm_start=False)
    assert_same(ref, fast, ref.solve(x0), fast.solve(x0))


def test_switching_engines_on_one_solver():
    """The C core continues exactly where the NumPy engine left the workspace."""
    solver = TinyMPC(random_problem(13, halfspaces=(2, 1)), engine="numpy")
    twin = TinyMPC(random_problem(13, halfspaces=(2, 1)), engine="numpy")
    x0 = np.random.default_rng(13).standard_normal(5)
    solver.solve(x0)
    twin.solve(x0)
    solver.update_settings(engine="c")
    assert solver._engine is c_engine
    assert_same(twin, solver, twin.solve(x0), solver.solve(x0))


def test_shift_and_reset_match_the_workspace():
    solver = TinyMPC(random_problem(14, halfspaces=(2, 2)), engine="c")
    solver.solve(np.random.default_rng(14).standard_normal(5))
    ws = solver.workspace
    expect = {k: getattr(ws, k).copy() for k in WS_FIELDS}
    for k in ("z", "w", "y", "g", "nu_x", "nu_u"):
        expect[k][:-1] = expect[k][1:].copy()
    c_engine.shift(solver.problem, solver.caches, ws)
    for k in WS_FIELDS:
        np.testing.assert_array_equal(getattr(ws, k), expect[k], err_msg=k)
    c_engine.reset(solver.problem, solver.caches, ws)
    for k in WS_FIELDS:
        assert not np.any(getattr(ws, k)), k


@pytest.mark.parametrize("p", [1, 2, 5])
def test_projection_matches_sets(p):
    """tiny_project against StageSets.project on points inside and far outside."""
    rng = np.random.default_rng(p)
    d = 4
    G = rng.standard_normal((p, d))
    h = rng.uniform(0.1, 1.0, p)
    prob = MPCProblem(np.eye(d), np.eye(d), np.eye(d), np.eye(d), 3, Qf=np.eye(d),
                      x_min=-1.0, x_max=[1.0, 1.0, np.inf, 2.0], x_halfspaces=(G, h))
    solver = TinyMPC(prob, engine="c")
    moved = 0
    for scale in (0.1, 1.0, 5.0, 50.0):
        for _ in range(25):
            v = scale * rng.standard_normal(d)
            z_ref, nu_ref = prob.x_sets.project(1, v)
            z, nu = c_engine.project(prob, solver.caches, solver.workspace, "x", 1, v)
            np.testing.assert_allclose(z, z_ref, rtol=0, atol=TOL)
            np.testing.assert_allclose(nu, nu_ref, rtol=0, atol=TOL * max(1.0, np.max(nu_ref)))
            moved += bool(np.any(nu_ref > 0))
    assert moved > 10


def _kinds_problem(x_cones, u_cones, seed=0):
    rng = np.random.default_rng(seed)
    n, m, N = 5, 4, 6
    A, B = random_system(rng, n, m)
    xh = (rng.standard_normal((2, n)), rng.uniform(0.5, 1.0, 2))
    uh = (rng.standard_normal((1, m)), np.array([0.8]))
    return MPCProblem(A, B, np.eye(n), np.eye(m), N, x_min=-2.0, x_max=2.0, u_min=-1.0,
                      u_max=1.0, x_halfspaces=xh, u_halfspaces=uh,
                      x_cones=[([0, 1, 2], 0.7)] if x_cones else None,
                      u_cones=[([0, 1, 3], np.linspace(0.3, 1.5, N - 1))] if u_cones else None)


@pytest.mark.parametrize("x_cones,u_cones", [(False, False), (True, False), (False, True),
                                             (True, True)])
def test_the_cores_copies_are_the_engines(x_cones, u_cones):
    """tiny_sides lists the consensus copies numpy_engine.copies iterates on, kind by kind."""
    from tinympc.engine import numpy_engine

    solver = TinyMPC(_kinds_problem(x_cones, u_cones), engine="c")
    want = tuple(tuple(type(c[0]).__name__ for c in side)
                 for side in numpy_engine.copies(solver.problem, solver.workspace))
    assert want == (("StageSets",) + ("ConeSets",) * x_cones,
                    ("StageSets",) + ("ConeSets",) * u_cones)
    assert c_engine.copies(solver.problem, solver.caches, solver.workspace) == want


def test_every_kind_matches_its_python_class():
    """Each C kind's projection, violation and support bound equal its tinympc.sets class's,
    on both sides, at points inside, near and far outside the sets (cones and halfspaces
    active)."""
    rng = np.random.default_rng(7)
    prob = _kinds_problem(True, True)
    solver = TinyMPC(prob, engine="c")
    ws = solver.workspace
    checked = {"moved": 0, "violated": 0, "finite": 0, "infinite": 0}
    for which, sets in (("x", [prob.x_sets, prob.x_cones]), ("u", [prob.u_sets, prob.u_cones])):
        for copy, s in enumerate(sets):
            mult = getattr(s, "num_halfspaces", 0)
            for k in range(1 if which == "x" else 0, s.stages):
                for scale in (0.05, 1.0, 10.0):
                    v = scale * rng.standard_normal(s.dim)
                    z_ref, nu_ref = s.project(k, v)
                    z, nu = c_engine.project(prob, solver.caches, ws, which, k, v, copy=copy)
                    np.testing.assert_allclose(z, z_ref, rtol=0, atol=TOL * max(1.0, scale))
                    np.testing.assert_allclose(nu, nu_ref, rtol=0,
                                               atol=TOL * max(1.0, np.max(nu_ref, initial=0)))
                    checked["moved"] += bool(np.max(np.abs(z - v)) > 1e-6)
                    viol = c_engine.violation(prob, solver.caches, ws, which, k, v, copy=copy)
                    assert viol == pytest.approx(s.violation(k, v), rel=1e-12, abs=1e-14)
                    checked["violated"] += viol > 0
                    # support bound at a direction and at the outward normal of a projection
                    nu_step = rng.uniform(0.0, 1.0, mult)
                    for d in (rng.standard_normal(s.dim), v - z_ref):
                        got = c_engine.support_bound(prob, solver.caches, ws, which, k, d,
                                                     nu_step, 1e-9, copy=copy)
                        ref = s.support_bound(k, d, nu_step, 1e-9)
                        if np.isinf(ref):
                            assert got == ref
                            checked["infinite"] += 1
                        else:
                            assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)
                            checked["finite"] += 1
    assert min(checked.values()) > 5, checked
    with pytest.raises(DataError, match="^copy: must be in 0..1, got 2"):
        c_engine.violation(prob, solver.caches, ws, "x", 1, np.zeros(5), copy=2)


def test_x0_check_is_the_engines():
    """tiny_x0_violation equals numpy_engine.x0_violation (stage-1 sets of every kind and the
    first transition's rows, bounds and halfspaces) at x0 inside, near and far outside, also
    for time-varying dynamics and inputs unbounded on one side; an infeasible x0 makes the C
    and the NumPy solve primal infeasible and unpolished."""
    from tinympc.engine import numpy_engine

    rng = np.random.default_rng(3)
    base = _kinds_problem(True, False)
    n, m, N = base.n, base.m, base.N
    ltv = MPCProblem(np.array([base.A * (1 + 0.1 * k) for k in range(N - 1)]), base.B,
                     np.eye(n), np.eye(m), N, x_min=-2.0, x_max=2.0, u_min=-1.0,
                     u_max=np.array([1.0, np.inf, 1.0, 2.0]),
                     x_halfspaces=(rng.standard_normal((2, n)), rng.uniform(0.5, 1.0, 2)),
                     x_cones=[([0, 1, 2], 0.7)])
    signs = {"inside": 0, "outside": 0}
    for prob in (_kinds_problem(True, True), ltv):
        solver = TinyMPC(prob, engine="c")
        ws = solver.workspace
        for scale in (0.05, 0.3, 1.0, 3.0):
            for i in range(6):
                ws.x0[...] = scale * rng.standard_normal(prob.n)
                if i % 2:   # inside the state cone on x_1 half of the time
                    ws.x0[2] = 2 * np.linalg.norm(ws.x0[:2])
                want = numpy_engine.x0_violation(prob, ws.x0)
                got = c_engine.x0_violation(prob, solver.caches, ws)
                assert got == pytest.approx(want, rel=1e-12, abs=1e-13)
                signs["inside" if want <= 0 else "outside"] += 1
        x0 = np.full(prob.n, 1.9)
        for engine in ("c", "numpy"):
            sol = TinyMPC(prob, engine=engine).solve(x0)
            assert sol.status == PRIMAL_INFEASIBLE and not sol.polished, engine
            assert sol.reason.startswith(("x0 is outside", "the first transition")), sol.reason
    assert min(signs.values()) >= 5, signs


def test_bad_calls_are_python_errors():
    solver = TinyMPC(random_problem(15), engine="c")
    with pytest.raises(DataError, match="which"):
        c_engine.project(solver.problem, solver.caches, solver.workspace, "q", 0, np.zeros(5))
    with pytest.raises(DataError, match="k"):
        c_engine.project(solver.problem, solver.caches, solver.workspace, "x", 12, np.zeros(5))
    with pytest.raises(DataError, match="v"):
        c_engine.project(solver.problem, solver.caches, solver.workspace, "x", 0, np.zeros(4))
    with pytest.raises(ValueError, match="^A: has 1 numbers, expected 4"):
        _core.Core((2, 1, 3, 0, 0), {name: np.zeros(1) for name in _core.model_fields()}, {},
                   {}, (1.0,), (0,), (), ())
    with pytest.raises(TypeError, match="model: need a dict"):
        _core.Core((2, 1, 3, 0, 0), (), {}, {}, (1.0,), (0,), (), ())


def test_engine_setting_selects_the_core():
    assert TinyMPC(random_problem(16), engine="c")._engine is c_engine
    assert TinyMPC(random_problem(16))._engine is c_engine   # "auto" prefers the core
    assert TinyMPC(random_problem(16), engine="numpy")._engine is not c_engine
    assert tinympc.Settings().engine == "auto"


@pytest.mark.parametrize("options", [
    dict(dense=True, qf="random", refs=True, affine=True),
    dict(halfspaces=(2, 1), refs=True),
    dict(x_box=True, u_box=0.3, n=8, m=3, N=15),
])
def test_polish_agrees_with_the_reference_engine(options):
    """tiny_polish gives the NumPy polish's point, duals and verdict in a kicked closed loop."""
    factory = lambda: random_problem(3, **options)
    ref, fast = pair(factory, polishing=True)
    rng = np.random.default_rng(5)
    x = start(ref.problem, 3, 1.5)
    polished = 0
    for _ in range(15):
        a, b = ref.solve(x), fast.solve(x)
        assert (a.status, a.polished, a.iterations) == (b.status, b.polished, b.iterations)
        polished += a.polished
        np.testing.assert_allclose(b.u, a.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(b.x, a.x, rtol=0, atol=1e-9)
        if a.polished:
            for name in ("dynamics_dual", "x_box_dual", "u_box_dual", "x_halfspace_dual",
                         "u_halfspace_dual"):
                va, vb = getattr(a, name), getattr(b, name)
                np.testing.assert_allclose(vb, va, rtol=0,
                                           atol=1e-8 * max(1.0, float(np.max(np.abs(va),
                                                                               initial=0.0))),
                                           err_msg=name)
        x = ref.problem.A @ x + ref.problem.B @ a.u[0] + ref.problem.f \
            + 0.3 * rng.standard_normal(ref.problem.n)
        x = np.clip(x, 0.9 * ref.problem.x_sets.lower[0], 0.9 * ref.problem.x_sets.upper[0])
    assert polished >= 10


def test_a_polished_solutions_duals_outlive_the_next_solve():
    """A polished Solution's duals are its solve's (one copy of the core's dual arrays, read
    on first access): the next solve of the same solver, which rewrites those arrays, leaves
    them alone; they equal a fresh solver's from the same state, and x_1's cone row is 0."""
    factory = lambda: random_problem(3)
    solver = TinyMPC(factory(), engine="c", polishing=True)
    x = start(solver.problem, 3, 1.5)
    first = solver.solve(x)
    assert first.polished
    names = ("dynamics_dual", "x_box_dual", "u_box_dual", "x_halfspace_dual",
             "u_halfspace_dual", "x_cone_dual", "u_cone_dual")
    second = solver.solve(-x)      # another state: other duals in the core's arrays
    assert second.polished
    fresh = TinyMPC(factory(), engine="c", polishing=True).solve(x)
    moved = False
    for name in names:
        a, b = getattr(first, name), getattr(fresh, name)
        np.testing.assert_array_equal(a, b, err_msg=name)
        moved |= not np.array_equal(a, getattr(second, name))
    assert moved
    assert first.x_box_dual.shape == solver.workspace.polish.lam_x.shape
    assert not np.shares_memory(first.dynamics_dual, solver.workspace.polish.mu)
    assert np.all(first.x_cone_dual[0] == 0)


def test_polish_arrays_come_from_the_cores_one_description():
    """PolishArrays allocates what tinympc._core.polish_layout (TINY_POLISH_ARRAYS) lists;
    an array of another size is refused by the binding with the array's name."""
    from tinympc.workspace import PolishArrays, Workspace
    prob = random_problem(2, n=4, m=3, N=6, halfspaces=(2, 1))
    layout = _core.polish_layout(4, 3, 6, 2, 1)
    ws = Workspace(prob)
    assert ws.polish.fields == tuple(name for name, _, _ in layout)
    for name, count, ctype in layout:
        assert getattr(ws.polish, name).size == count, name
        assert getattr(ws.polish, name).dtype == (np.uint8 if ctype == "tiny_mask"
                                                  else np.float64), name
    assert ws.polish.lam_x.shape == (6, 4) and ws.polish.eta_u.shape == (5, 1)
    # the masks are one byte each (tiny_mask), the rest tiny_float
    types = {name: ctype for name, _, ctype in layout}
    assert {k for k, t in types.items() if t == "tiny_mask"} == {"active", "active_prev",
                                                                "guess", "verified"}
    assert ws.polish.x_upper.dtype == np.uint8 and ws.polish.u_cones.base is ws.polish.active
    bad = PolishArrays(prob, [(k, c + 1 if k == "scratch" else c, t) for k, c, t in layout])
    solver = TinyMPC(prob, engine="c")
    solver.workspace.polish = bad
    count = {k: c for k, c, _ in layout}["scratch"]
    with pytest.raises(ValueError, match=f"^scratch: has {count + 1} numbers, expected {count}"):
        c_engine.bind(solver.problem, solver.caches, solver.workspace)
    # a mask of the wrong type is refused with its name
    wrong = PolishArrays(prob, layout)
    wrong.guess = wrong.guess.astype(np.float64)
    solver = TinyMPC(prob, engine="c")
    solver.workspace.polish = wrong
    with pytest.raises(ValueError, match="^guess: need uint8 data"):
        c_engine.bind(solver.problem, solver.caches, solver.workspace)


def test_caches_cross_by_the_cores_one_description():
    """The packed caches hold the arrays TINY_CACHE_ARRAYS lists (tinympc._core.cache_layout),
    each of the core's size per stage entry; one of another size is refused by its name."""
    prob = random_problem(4, n=4, m=3, N=6)
    solver = TinyMPC(prob, engine="c")
    packed = solver._bound.packed
    layout = _core.cache_layout(4, 3)
    assert c_engine.CACHE_FIELDS == tuple(name for name, _ in layout) == ("K", "C1", "Pf")
    entries = sum(c.length for c in solver.caches)
    for (name, count), array in zip(layout, packed.arrays):
        assert array is getattr(packed, name) and array.size == entries * count, name
        assert all(getattr(c, name).shape[0] == c.length for c in solver.caches)
    b = solver._bound.binding
    arrays = list(packed.arrays)
    arrays[1] = arrays[1][:-1]
    with pytest.raises(ValueError, match="^C1: has"):
        _core.Core((4, 3, 6, 0, 0), b.model, b.xsets, b.usets, packed.rho, packed.k_conv,
                   tuple(arrays), tuple(getattr(solver.workspace, f) for f in c_engine._WS_FIELDS))


def test_the_solver_owns_its_bound_engine():
    """Issue 11 item 3: the solver holds the engine bound to its data; nothing is stored on
    the workspace or the problem; update() rebinds to the new sets."""
    prob = random_problem(7, halfspaces=(2, 1))
    solver = TinyMPC(prob, engine="c")
    bound = solver._bound
    assert isinstance(bound, c_engine.Bound) and bound.ws is solver.workspace
    assert not hasattr(solver.workspace, "_c_binding") and not hasattr(solver, "_c_packed")
    x0 = start(solver.problem, 7)
    solver.solve(x0)
    solver.update(u_max=0.2)
    assert solver._bound is not bound and solver._bound.packed is bound.packed
    assert solver._bound.binding.u_sets is solver.problem.u_sets
    sol = solver.solve(x0)
    assert np.max(sol.u) <= 0.2 + 1e-12
    numpy_solver = TinyMPC(prob, engine="numpy")
    assert numpy_solver._bound.name == "numpy_engine"
    np.testing.assert_allclose(numpy_solver.solve(x0).u, TinyMPC(prob, engine="c").solve(x0).u,
                               rtol=0, atol=1e-9)


def test_model_and_sets_cross_by_the_cores_names():
    """The binding hands the core its model and sets by the names of TINY_MODEL_ARRAYS and
    TINY_SETS_ARRAYS; a missing one is a KeyError naming it."""
    prob = random_problem(3, halfspaces=(1, 1))
    bound = TinyMPC(prob, engine="c")._bound
    b = bound.binding
    assert tuple(b.model) == _core.model_fields()
    assert tuple(b.xsets) == tuple(b.usets) == _core.sets_fields()
    model = dict(b.model)
    del model["Qf"]
    packed = bound.packed
    with pytest.raises(KeyError, match="model: missing Qf"):
        _core.Core((prob.n, prob.m, prob.N, 1, 1), model, b.xsets, b.usets, packed.rho,
                   packed.k_conv, (packed.K, packed.C1, packed.Pf),
                   tuple(getattr(bound.ws, name) for name in c_engine._WS_FIELDS))
