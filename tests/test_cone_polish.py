"""Polishing with active second-order cones (tinympc.polish.ConeTerms, the cone_* steps of
tiny_polish in the C core): Newton steps on the active cones' surface, the apex held as v = 0,
the KKT verification with the cones' normals, and the repair of wrong cone guesses; both
engines, against Clarabel on the stated SOCP and against each other."""

import numpy as np
import pytest

import tinympc
from tinympc import polish
from tinympc.polish import CONE_APEX, CONE_INACTIVE, CONE_SURFACE, ActiveSet, Polisher

cp = pytest.importorskip("cvxpy")
from test_cones import X0, reference, rocket  # noqa: E402

TIGHT = dict(eps_abs=1e-6, eps_rel=1e-6, max_iter=20000, rho_scaling="auto")
ENGINES = ["numpy", "c"]


def _engine(name):
    if name == "c":
        pytest.importorskip("tinympc._core")
    return name


def _check_against(prob, sol, x0, tol=1e-6):
    """Clarabel's optimum to ``tol`` in u, x and the objective; and ours no worse than it."""
    status, xr, ur, obj = reference(prob, x0)
    assert status == "optimal"
    scale = max(1.0, np.abs(ur).max())
    assert np.abs(sol.u - ur).max() <= tol * scale
    assert np.abs(sol.x - xr).max() <= tol * max(1.0, np.abs(xr).max())
    assert abs(sol.objective - obj) <= 1e-6 * max(1.0, abs(obj))
    # (no worse than Clarabel's, up to the last projection onto the cones: 1.6e-10 measured
    # on a badly scaled one, where the cost is 3e7 and a 2e-13 move of u_1 changes it by 5e-3)
    assert sol.objective <= obj + 1e-9 * max(1.0, abs(obj))
    # feasible: box exactly, cones to round-off
    assert np.all(sol.u >= prob.u_sets.lower) and np.all(sol.u <= prob.u_sets.upper)
    for cones, V, first in ((prob.u_cones, sol.u, 0), (prob.x_cones, sol.x, 1)):
        for k in range(first, len(V)):
            assert cones.violation(k, V[k]) <= 1e-12 * scale
    return reference.cone_multipliers


def _active_cones(prob, sol, tol=1e-9):
    """(side, stage, cone) of the cones the solution holds with equality (off the apex)."""
    found = []
    for cones, V, first in ((prob.u_cones, sol.u, 0), (prob.x_cones, sol.x, 1)):
        for k in range(first, len(V)):
            for j, (idx, c) in enumerate(zip(cones.indices, cones.coef[k])):
                s = np.linalg.norm(V[k][idx[:-1]])
                if np.isfinite(c) and s > 1e-6 and abs(s - c * V[k][idx[-1]]) <= tol * max(1, s):
                    found.append((cones.name, k, j))
    return found


@pytest.mark.parametrize("engine", ENGINES)
def test_rocket_with_active_cones_is_polished_to_clarabels_optimum_with_exact_duals(engine):
    prob = rocket()
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), **TIGHT).solve(X0)
    assert sol.status == "solved" and sol.polished
    assert sol.primal_residual <= 1e-9 * 15 and sol.dual_residual <= 1e-8
    multipliers = _check_against(prob, sol, X0)
    active = _active_cones(prob, sol)
    assert any(side == "u" for side, _, _ in active)     # the thrust cone is active
    scale = max(multipliers.values())
    for (side, k, j), eta_ref in multipliers.items():
        cones = prob.u_cones if side == "u" else prob.x_cones
        dual = (sol.u_cone_dual if side == "u" else sol.x_cone_dual)[k]
        idx, c = cones.indices[j], cones.coef[k, j]
        assert abs(-dual[idx[-1]] / c - eta_ref) <= 1e-6 * scale, (side, k)
        if (side, k, j) in active:       # eta (n, -c) with n the unit vector of v_I
            v = (sol.u if side == "u" else sol.x)[k][idx[:-1]]
            eta = -dual[idx[-1]] / c
            assert np.allclose(dual[idx[:-1]], eta * v / np.linalg.norm(v), atol=1e-9 * scale)
    assert np.all(sol.x_cone_dual[0] == 0.0)


def _random_problem(seed, badly_scaled=False):
    """The landing problem of test_cones with random weights, per-stage cone coefficients
    and an input reference pulling sideways (so the thrust cone is active); badly scaled:
    the same problem in other units (x = D_x x', u = D_u u', one unit per cone's components)."""
    rng = np.random.default_rng(seed)
    base = rocket()
    N, n, m = base.N, base.n, base.m
    s_x, s_u = np.ones(n), np.ones(m)
    if badly_scaled:
        a, b, v, w, p, r = 10.0 ** rng.uniform(-2, 2, 6)
        s_x, s_u = np.array([a, a, b, v, v, w]), np.array([p, p, r])
    Q = np.diag(rng.uniform(0.5, 2.0, n)) / np.outer(s_x, s_x)
    R = np.diag(rng.uniform(0.05, 0.5, m)) / np.outer(s_u, s_u)
    A = base.A * s_x[None, :] / s_x[:, None]
    B = base.B * s_u[None, :] / s_x[:, None]
    u_ref = np.tile([rng.uniform(3, 6), rng.uniform(-6, -3), 9.81], (N - 1, 1)) / s_u
    cu = rng.uniform(0.15, 0.4, N - 1)
    cx = rng.uniform(0.4, 1.0, N)
    prob = tinympc.MPCProblem(A, B, Q, R, N, Qf=10 * Q, f=base.f / s_x, u_ref=u_ref,
                              u_min=[-10 / s_u[0], -10 / s_u[1], 0.0],
                              u_max=[10 / s_u[0], 10 / s_u[1], 15 / s_u[2]],
                              u_cones=[([0, 1, 2], cu)], x_cones=[([0, 1, 2], cx * s_x[2] / s_x[0])])
    return prob, X0 / s_x


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("badly_scaled", [False, True])
@pytest.mark.parametrize("seed", range(4))
def test_random_problems_with_active_cones_and_boxes(seed, badly_scaled, engine):
    prob, x0 = _random_problem(seed, badly_scaled)
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), **TIGHT).solve(x0)
    assert sol.status == "solved" and sol.polished, sol.reason
    # badly scaled, Clarabel's own point is 3e-6 off ours in u, with an objective 3e-11
    # (relative) above ours: the reference limits the comparison, not the polish
    _check_against(prob, sol, x0, tol=1e-5 if badly_scaled else 1e-6)
    assert _active_cones(prob, sol)


def test_wrongly_held_cone_fails_verification_and_the_repair_drops_it():
    """A cone held active where the optimum is strictly inside it gets a negative
    multiplier: not verified; one repair step drops it and the polish verifies."""
    prob = rocket()
    s = tinympc.TinyMPC(prob, engine="numpy", **TIGHT)
    sol = s.solve(X0)
    assert sol.polished
    inside = [k for k in range(prob.N - 1) if prob.u_cones.violation(k, sol.u[k]) == 0.0
              and 0.25 * sol.u[k, 2] - np.linalg.norm(sol.u[k, :2]) > 1e-3]
    assert inside
    ws = s.workspace
    rho, rho_u = s.caches[ws.rho_index].rho, s.caches[ws.rho_index].rho_u
    p = Polisher(s.problem)
    st = s.settings
    right = p.polish(ws, rho, st.polish_tol, st.polish_refine_iter, rho_u=rho_u)
    assert right.verified and np.abs(right.u - sol.u).max() <= 1e-9 * 15
    act = right.active
    u_state = act.u_cones.copy()
    u_state[inside[0], 0] = CONE_SURFACE
    wrong = ActiveSet(act.x_upper, act.x_lower, act.x_rows, act.u_upper, act.u_lower,
                      act.u_rows, act.x_cones, u_state)
    failed = p.polish(ws, rho, st.polish_tol, st.polish_refine_iter, repairs=0, act=wrong,
                      rho_u=s.caches[ws.rho_index].rho_u)
    assert not failed.verified and failed.sign_violation > 1e-6
    repaired = p.polish(ws, rho, st.polish_tol, st.polish_refine_iter, repairs=3, act=wrong,
                        rho_u=s.caches[ws.rho_index].rho_u)
    assert repaired.verified
    assert repaired.active.u_cones[inside[0], 0] == CONE_INACTIVE
    assert np.abs(repaired.u - sol.u).max() <= 1e-9 * 15


@pytest.mark.parametrize("engine", ENGINES)
def test_cone_at_its_apex_is_held_at_zero_with_a_multiplier_in_the_normal_cone(engine):
    """The input's reference lies in the polar cone (pointing down), so the optimal input is
    the apex u = 0 at every stage: the polish holds the cone's components at 0 and verifies
    that the multiplier s lies in the normal cone there (c ||s_I|| <= -s_axis)."""
    A, B = np.eye(2), np.eye(2, 3)
    N, c = 6, 0.5
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(3), N, u_ref=[0.2, 0.1, -3.0],
                              u_cones=[([0, 1, 2], c)])
    x0 = np.array([0.0, 0.0])
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), **TIGHT).solve(x0)
    assert sol.status == "solved" and sol.polished
    assert np.abs(sol.u).max() <= 1e-12
    s = sol.u_cone_dual
    # stationarity R (u - u_ref) + s = 0 at u = 0: s = u_ref, in the normal cone
    assert np.allclose(s, np.tile([0.2, 0.1, -3.0], (N - 1, 1)), atol=1e-9)
    assert np.all(c * np.linalg.norm(s[:, :2], axis=1) <= -s[:, 2])
    # (Clarabel fails on this SOCP: its optimum is the apex at every stage)


def test_polish_at_apex_with_a_wrong_sign_multiplier_is_not_verified():
    """Holding the apex where the optimum is on the surface: the multiplier vector leaves the
    normal cone, so the verification fails (and the repair releases the cone)."""
    A, B = np.eye(2), np.eye(2, 3)
    N, c = 4, 0.5
    prob = tinympc.MPCProblem(A, B, np.eye(2), np.eye(3), N, u_ref=[2.0, 0.0, 1.0],
                              u_cones=[([0, 1, 2], c)])
    s = tinympc.TinyMPC(prob, engine="numpy", **TIGHT)
    sol = s.solve(np.zeros(2))
    assert sol.polished
    assert np.all(np.linalg.norm(sol.u[:, :2], axis=1) > 0.1)    # on the surface, not apex
    ws = s.workspace
    rho = s.caches[ws.rho_index].rho
    act = polish.guess_active_set(s.problem, ws, rho)
    apex = ActiveSet(act.x_upper, act.x_lower, act.x_rows, act.u_upper, act.u_lower,
                     act.u_rows, act.x_cones, np.full_like(act.u_cones, CONE_APEX))
    p = Polisher(s.problem)
    st = s.settings
    failed = p.polish(ws, rho, st.polish_tol, st.polish_refine_iter, repairs=0, act=apex)
    assert not failed.verified and failed.sign_violation > 1e-3
    fixed = p.polish(ws, rho, st.polish_tol, st.polish_refine_iter, repairs=4, act=apex)
    assert fixed.verified and np.abs(fixed.u - sol.u).max() <= 1e-9


@pytest.mark.parametrize("engine", ["numpy", "c"])
def test_inactive_cones_with_round_off_duals_are_polished(engine):
    """The official rocket's cones are inactive at the optimum, yet their copies keep a
    round-off multiplier ((x + y_c) - fl(x + y_c) ~ 1e-16): the guess (multiplier against
    the distance to the surface) leaves them inactive, so both engines polish (before: the
    solve ended unpolished at ADMM's tolerance)."""
    if engine == "c":
        pytest.importorskip("tinympc._core")
    from tinympc.bench.cones import initial_states
    from tinympc.experiments import rocket as official

    cfg = official.CONFIGS["feasible"]
    prob = official.problem(**cfg)
    x_ref = official.reference_trajectory(0, cfg["horizon"])
    prob.set_references(x_ref=x_ref)
    x0 = initial_states(1)[0]
    unpolished = tinympc.TinyMPC(prob, engine=engine, rho_scaling="auto", polishing=False,
                                 eps_abs=1e-6, eps_rel=1e-6, max_iter=5000).solve(x0)
    assert 0.0 < np.abs(unpolished.u_cone_dual).max() <= 1e-12    # round-off, not zero
    sol = tinympc.TinyMPC(prob, engine=engine, rho_scaling="auto", eps_abs=1e-6,
                          eps_rel=1e-6).solve(x0)
    assert sol.status == "solved" and sol.polished
    assert sol.iterations < unpolished.iterations
    u_ref, status = official.ClarabelReference(prob)(x0, x_ref)
    assert status == "optimal" and np.abs(sol.u[0] - u_ref).max() <= 1e-6 * 100
    other = tinympc.TinyMPC(prob, engine="numpy" if engine == "c" else "c",
                            rho_scaling="auto", eps_abs=1e-6, eps_rel=1e-6).solve(x0) \
        if tinympc_has_core() else sol
    assert np.abs(other.u - sol.u).max() <= 1e-9 * 100


def tinympc_has_core():
    try:
        import tinympc._core  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.parametrize("seed", range(3))
def test_engines_polish_active_cones_alike(seed):
    """The C core's tiny_polish takes the Python engine's steps: same iterations, polished
    points and duals to rounding."""
    pytest.importorskip("tinympc._core")
    prob, x0 = _random_problem(seed)
    a = tinympc.TinyMPC(prob, engine="numpy", **TIGHT).solve(x0)
    b = tinympc.TinyMPC(prob, engine="c", **TIGHT).solve(x0)
    assert a.polished and b.polished and a.iterations == b.iterations
    assert np.abs(a.u - b.u).max() <= 1e-9 and np.abs(a.x - b.x).max() <= 1e-9
    for name in ("u_cone_dual", "x_cone_dual", "u_box_dual", "dynamics_dual"):
        da, db = getattr(a, name), getattr(b, name)
        assert np.abs(da - db).max() <= 1e-7 * max(1.0, np.abs(da).max()), name


def test_c_core_repairs_a_wrongly_held_cone():
    """tiny_polish on a forced guess holding an inactive thrust cone: not verified without
    repairs, verified with (the cone released), at the Python polish's point."""
    pytest.importorskip("tinympc._core")
    from tinympc.engine import c_engine

    prob = rocket()
    s = tinympc.TinyMPC(prob, engine="c", **TIGHT)
    sol = s.solve(X0)
    assert sol.polished
    inside = [k for k in range(prob.N - 1)
              if 0.25 * sol.u[k, 2] - np.linalg.norm(sol.u[k, :2]) > 1e-3]
    ws = s.workspace
    rho, rho_u = s.caches[ws.rho_index].rho, s.caches[ws.rho_index].rho_u
    right = Polisher(s.problem).polish(ws, rho, s.settings.polish_tol,
                                       s.settings.polish_refine_iter, rho_u=rho_u)
    assert right.verified
    act = right.active
    u_state = act.u_cones.copy()
    u_state[inside[0], 0] = CONE_SURFACE
    wrong = ActiveSet(act.x_upper, act.x_lower, act.x_rows, act.u_upper, act.u_lower,
                      act.u_rows, act.x_cones, u_state)
    args = (s.problem, s.caches, ws, s.polisher, rho, s.settings)
    failed = c_engine.polish(*args, repairs=0, act=wrong)
    assert not failed.verified and failed.sign_violation > 1e-6
    fixed = c_engine.polish(*args, repairs=3, act=wrong)
    assert fixed.verified and np.abs(fixed.u - right.u).max() <= 1e-9 * 15
    assert np.abs(fixed.duals["u_cone"] - right.duals["u_cone"]).max() <= 1e-7 * max(
        1.0, np.abs(right.duals["u_cone"]).max())


def test_newton_steps_refine_at_most_polish_newton_refine_steps_each(monkeypatch):
    """With a cone held, each Newton step's refinement takes at most POLISH_NEWTON_REFINE
    steps (its multipliers carry over to the next Newton step), and the polish still lands
    on Clarabel's optimum."""
    prob = rocket()
    limits, refine = [], Polisher._refine

    def recording(self, st, cache, act, cx, cu, refine_iter, tol):
        if cx.any or cu.any:
            limits.append(refine_iter)
        return refine(self, st, cache, act, cx, cu, refine_iter, tol)

    monkeypatch.setattr(Polisher, "_refine", recording)
    sol = tinympc.TinyMPC(prob, engine="numpy", **TIGHT).solve(X0)
    assert sol.status == "solved" and sol.polished
    assert limits and max(limits) == polish.POLISH_NEWTON_REFINE
    assert polish.POLISH_NEWTON_REFINE < tinympc.Settings().polish_refine_iter
    _check_against(prob, sol, X0)
