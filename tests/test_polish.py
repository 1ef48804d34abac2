"""Polishing (tinympc.polish): exact answers, rejected wrong guesses, inputs inside their sets.

Issue 10: a polished solution is the stated QP's optimum (checked against Clarabel at
1e-12), a wrong active-set guess never passes the KKT verification, returned inputs
satisfy the input constraints whatever the status, badly scaled problems get honest
statuses, the factorisation is reused between identical solves.
"""

import numpy as np
import pytest

import tinympc
from tinympc.polish import ActiveSet
from problems import (clarabel_reference, feasible_x0, planar_double_integrator, random_problem,
                      random_psd, random_system, rel_err, stage2_row_problem)

EXACT = 1e-8          # polished vs Clarabel at 1e-12 (x, u and duals)
INSIDE = 1e-9         # returned inputs vs their constraints

def family_problem(family, seed, n=6, m=3, N=12):
    """A random problem of one family, with the family's constraints active at the optimum.

    Input box |u| <= 0.3 always; ``state_box``, ``affine`` and ``refs`` add |x| <= 0.8;
    ``state_halfspaces`` and ``refs`` add two state halfspaces g'x <= 0.5 (unit g);
    ``input_halfspaces`` one input halfspace g'u <= 0.15; ``affine`` an affine term f;
    ``refs`` state and input references.
    """
    rng = np.random.default_rng(seed)
    A, B = random_system(rng, n, m)
    Q, R, Qf = random_psd(rng, n), random_psd(rng, m), 5.0 * random_psd(rng, n)
    kw = dict(u_min=-0.3, u_max=0.3)
    if family in ("state_box", "affine", "refs"):
        kw.update(x_min=-0.8, x_max=0.8)
    if family in ("state_halfspaces", "refs"):
        G = rng.standard_normal((2, n))
        G /= np.linalg.norm(G, axis=1, keepdims=True)
        kw["x_halfspaces"] = (G, np.full(2, 0.5))
    if family == "input_halfspaces":
        G = rng.standard_normal((1, m))
        G /= np.linalg.norm(G, axis=1, keepdims=True)
        kw["u_halfspaces"] = (G, np.full(1, 0.15))
    if family == "affine":
        kw["f"] = 0.02 * rng.standard_normal(n)
    if family == "refs":
        kw["x_ref"] = 0.3 * rng.standard_normal((N, n))
        kw["u_ref"] = 0.1 * rng.standard_normal(m)
    prob = tinympc.MPCProblem(A, B, Q, R, N, Qf=Qf, **kw)
    return prob, feasible_x0(rng, prob, 1.0)


def reference(prob, x0):
    """Clarabel at 1e-12: (x, u, duals in Solution's layout)."""
    status, x, u, _, ref = clarabel_reference(prob, x0, tol=1e-12)
    assert status == "solved"
    qp = tinympc.to_qp(prob, x0)
    N = prob.N
    px, pu = prob.x_sets.num_halfspaces, prob.u_sets.num_halfspaces
    z_box = np.asarray(ref.z_box)
    # Halfspace rows of to_qp: states stage by stage, then inputs (all h finite here).
    z = np.asarray(ref.z) if ref.z is not None else np.zeros(0)
    duals = dict(dynamics_dual=np.asarray(ref.y).reshape(N, prob.n),
                 x_box_dual=z_box[qp.x_index], u_box_dual=z_box[qp.u_index],
                 x_halfspace_dual=z[:N * px].reshape(N, px),
                 u_halfspace_dual=z[N * px:].reshape(N - 1, pu))
    return x, u, duals


def dual_errors(sol, duals):
    """Largest dual differences relative to max(1, |dynamics duals|); stage-1 state duals
    are left out (zero on our side, folded into the x0 row by Clarabel)."""
    scale = max(1.0, float(np.max(np.abs(duals["dynamics_dual"]))))
    err = {}
    for name, ref in duals.items():
        ours = getattr(sol, name)
        if name in ("x_box_dual", "x_halfspace_dual"):
            ours, ref = ours[1:], ref[1:]
        assert ours.shape == ref.shape, name
        err[name] = float(np.max(np.abs(ours - ref), initial=0.0)) / scale
    return err


# --------------------------------------------------- 1. polished == Clarabel

CASES = [(family, seed) for family, seeds in (
    ("input_box", (0, 1)), ("state_box", (1, 7)), ("state_halfspaces", (22, 34)),
    ("input_halfspaces", (5, 7)), ("affine", (7, 35)), ("refs", (1, 13))) for seed in seeds]


@pytest.mark.parametrize("family,seed", CASES)
def test_polished_equals_clarabel(engine, family, seed):
    prob, x0 = family_problem(family, seed)
    x_ref, u_ref, duals = reference(prob, x0)
    # The family's constraints are really active at the optimum (multiplier > 1e-6).
    active = {"input_box": duals["u_box_dual"], "state_box": duals["x_box_dual"][1:],
              "affine": duals["x_box_dual"][1:],
              "state_halfspaces": duals["x_halfspace_dual"][1:],
              "refs": duals["x_halfspace_dual"][1:],
              "input_halfspaces": duals["u_halfspace_dual"]}[family]
    assert np.max(np.abs(active)) > 1e-6
    sol = tinympc.TinyMPC(prob, engine=engine).solve(x0)
    assert sol.status == "solved"
    assert sol.polished
    assert rel_err(sol.x, x_ref) < EXACT
    assert rel_err(sol.u, u_ref) < EXACT
    err = dual_errors(sol, duals)
    assert max(err.values()) < EXACT, err


def test_polished_with_unused_halfspace_rows(engine):
    """Stages without a halfspace row hold a zero row (G = 0, h = inf): the polish's penalty
    of such a row is 0, not sigma / 0 (whose NaN made every NumPy polish of this layout
    fail, and, with the inputs' recovered multipliers, once passed as verified)."""
    prob = stage2_row_problem()
    x0 = np.array([-1.0, 0.45])           # x_2,2 = 0.45 + 0.1 u_1 <= 0.5 holds u_1 at 0.5
    status, x_ref, u_ref, _, ref = clarabel_reference(prob, x0, tol=1e-12)
    row_dual = float(np.asarray(ref.z)[0])          # to_qp keeps the one finite row
    assert status == "solved" and row_dual > 1e-6
    sol = tinympc.TinyMPC(prob, engine=engine).solve(x0)
    assert sol.status == "solved" and sol.polished
    assert np.all(np.isfinite(sol.x)) and np.all(np.isfinite(sol.u))
    assert rel_err(sol.u, u_ref) < EXACT and rel_err(sol.x, x_ref) < EXACT
    assert abs(sol.x_halfspace_dual[1, 0] - row_dual) < EXACT * max(1.0, row_dual)


def test_polished_with_a_state_bound_active_on_consecutive_stages(engine):
    """x_4..x_6 of one component held at |x| = 0.8 (a state_box family member, seed 38)."""
    prob, x0 = family_problem("state_box", 38)
    x_ref, u_ref, duals = reference(prob, x0)
    held = np.argwhere(np.abs(duals["x_box_dual"][1:]) > 1e-6)
    assert len(held) >= 3 and len(set(held[:, 1])) == 1
    sol = tinympc.TinyMPC(prob, engine=engine).solve(x0)
    assert sol.status == "solved"
    assert sol.polished
    assert rel_err(sol.u, u_ref) < EXACT
    assert rel_err(sol.x, x_ref) < EXACT


@pytest.mark.parametrize("row_scale", [1.0, 3.0, 10.0])
def test_polish_does_not_depend_on_halfspace_row_scaling(engine, row_scale):
    """The set {u: c g'u <= c h} is the same for every c > 0, and so is the optimum."""
    base, x0 = family_problem("input_halfspaces", 5)
    G, h = (a[0] for a in base.u_sets.halfspaces)
    prob = tinympc.MPCProblem(base.A, base.B, base.Q, base.R, base.N, Qf=base.Qf,
                              u_min=-0.3, u_max=0.3, u_halfspaces=(row_scale * G, row_scale * h))
    x_ref, u_ref, duals = reference(prob, x0)
    assert np.max(duals["u_halfspace_dual"]) > 1e-6
    sol = tinympc.TinyMPC(prob, engine=engine).solve(x0)
    assert sol.status == "solved"
    assert sol.polished
    assert rel_err(sol.u, u_ref) < EXACT
    err = dual_errors(sol, duals)
    assert max(err.values()) < EXACT, err


@pytest.mark.parametrize("family", ["input_halfspaces", "state_halfspaces"])
@pytest.mark.parametrize("row_scale", [1e-10, 1e10])
def test_halfspace_rows_of_any_norm_are_met_as_distances(engine, family, row_scale):
    """Rows given times 1e-10 (or 1e10) are the same sets: every test of a row is of its
    distance (the rows are held with unit norm), so the optimum, the status and the
    polish are the unit rows' and the duals are theirs over the scale. Measured in the
    rows' own units, rows of 1e-10 were met to within the primal tolerance by any point:
    solved and polished with u 0.9 off the optimum, a row missed by 0.6."""
    base, x0 = family_problem(family, 34 if family == "state_halfspaces" else 5)
    side = "x" if family == "state_halfspaces" else "u"
    G, h = getattr(base, f"{side}_sets").halfspaces
    def scaled(s):
        sets = dict(x_min=base.x_sets.lower, x_max=base.x_sets.upper, u_min=base.u_sets.lower,
                    u_max=base.u_sets.upper, x_halfspaces=base.x_sets.halfspaces,
                    u_halfspaces=base.u_sets.halfspaces)
        sets[f"{side}_halfspaces"] = (s * G, s * h)
        return tinympc.MPCProblem(base.A, base.B, base.Q, base.R, base.N, Qf=base.Qf, **sets)
    x_ref, u_ref, duals = reference(scaled(1.0), x0)
    assert np.max(duals[f"{side}_halfspace_dual"]) > 1e-6        # the rows are active
    sol = tinympc.TinyMPC(scaled(row_scale), engine=engine).solve(x0)
    assert sol.status == "solved" and sol.polished
    assert rel_err(sol.u, u_ref) < EXACT and rel_err(sol.x, x_ref) < EXACT
    ours = getattr(sol, f"{side}_halfspace_dual") * row_scale
    ref = duals[f"{side}_halfspace_dual"]
    if side == "x":
        ours, ref = ours[1:], ref[1:]
    assert np.max(np.abs(ours - ref)) < EXACT * max(1.0, np.max(np.abs(ref)))


def _mixed_units_case(seed):
    """A small problem with a state box, in units where states span 1e-5..1e4 and inputs
    1e-5..1e5 (x' = S x, u' = T u of a well-scaled one): ``(problem, x0, S, T, reference u
    in the well-scaled units)``."""
    rng = np.random.default_rng(seed)
    n, m, N = 4, 2, 12
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    Q, R = np.diag(10 ** rng.uniform(-1, 1, n)), np.diag(10 ** rng.uniform(-1, 1, m))
    Qf = np.diag(10 ** rng.uniform(0, 1, n))
    x0, umax = rng.uniform(-3, 3, n), rng.uniform(0.2, 1.0, m)
    x_max = np.full((N, n), np.inf)
    j = rng.integers(n)
    x_max[:, j] = abs(x0[j]) + rng.uniform(0.05, 0.5)
    x_min = -x_max
    x_min[:, j] = np.minimum(x_min[:, j], x0[j] - 1.0)
    x_max[-1], x_min[-1] = np.minimum(x_max[-1], 1.0), np.maximum(x_min[-1], -1.0)
    x_ref = rng.uniform(-4, 4, n)
    for _ in range(8):        # loosened until feasible: the terminal box, then the inputs'
        base = tinympc.MPCProblem(A, B, Q, R, N, Qf=Qf, x_min=x_min, x_max=x_max,
                                  u_min=-umax, u_max=umax, x_ref=x_ref)
        status, _, u_ref, _, _ = clarabel_reference(base, x0, tol=1e-12)
        if status == "solved":
            break
        x_max[-1], x_min[-1], umax = x_max[-1] * 2, x_min[-1] * 2, umax * 1.3
    assert status == "solved"
    units = np.random.default_rng(1000 + seed)
    sx, su = 10 ** units.uniform(-5, 5, n), 10 ** units.uniform(-5, 5, m)
    S, Si, Ti = np.diag(sx), np.diag(1 / sx), np.diag(1 / su)
    prob = tinympc.MPCProblem(S @ A @ Si, S @ B @ Ti, Si @ Q @ Si, Ti @ R @ Ti, N,
                              Qf=Si @ Qf @ Si, x_min=x_min * sx, x_max=x_max * sx,
                              u_min=-umax * su, u_max=umax * su, x_ref=x_ref * sx)
    return prob, x0 * sx, sx, su, u_ref


@pytest.mark.parametrize("seed,settings", [(1, {}), (27, {"rho_scaling": "auto"})])
def test_a_polish_in_mixed_units_is_verified_per_entry(engine, seed, settings):
    """States in units of 1e-5 beside states of 1e4, inputs of 1e4: one primal scale per
    side let a state miss its bound by 30% of the bound (seed 1), one gradient scale let an
    input whose stationarity terms are 1e-3 pass with a residual of 1e-3 beside state
    gradients of 1e6 (seed 27): both polished, u 1.8 and 0.22 of the box off the optimum.
    Each box entry and each input's stationarity are now held to their own size: such a
    point is not polished; with scaling="cost" (unit weights) the optimum is."""
    prob, x0, sx, su, u_ref = _mixed_units_case(seed)
    umax = prob.u_sets.upper[0] / su
    sol = tinympc.TinyMPC(prob, engine=engine, max_iter=4000, **settings).solve(x0)
    err = np.max(np.abs(sol.u / su - u_ref)) / np.max(umax)
    lo, hi = prob.x_sets.lower[1:], prob.x_sets.upper[1:]
    with np.errstate(invalid="ignore"):
        viol = np.nanmax(np.maximum(sol.x[1:] - hi, lo - sol.x[1:]) / np.abs(hi))
    assert not sol.polished or (err < 1e-6 and viol < 1e-8), (sol.status, err, viol)
    scaled = tinympc.TinyMPC(prob, engine=engine, scaling="cost").solve(x0)
    assert scaled.status == "solved" and scaled.polished
    assert np.max(np.abs(scaled.u / su - u_ref)) / np.max(umax) < 1e-8


@pytest.mark.parametrize("row", [[2.0, -1.0], [0.0, -1.0]])
def test_an_input_row_held_at_many_stages_polishes_with_recovered_multipliers(engine, row):
    """One input row active at 11 stages (no box): the refined row multipliers carried sigma
    times the rounding of the row's residual (the refinement's multiplier step stalled at
    6.5e-7), the verified active set failed stationarity by 5e-7..1.3e-6 against 5e-8 and
    no step polished (`solved` unpolished after 240 iterations; the axis row polished).
    The verification now recovers the input rows' multipliers from the inputs'
    stationarity, as the box's: polished, equal to Clarabel, in both engines alike."""
    A, B, Q = planar_double_integrator()
    prob = tinympc.MPCProblem(A, B, Q, 0.1 * np.eye(2), 15, Qf=5 * Q,
                              u_halfspaces=(np.array([row]), np.array([3.0])))
    x0 = np.array([-2.0, 1.5, 0.0, 0.0])
    x_ref, u_ref, duals = reference(prob, x0)
    assert np.sum(duals["u_halfspace_dual"] > 1e-6) >= (10 if row[0] else 5)   # held rows
    sol = tinympc.TinyMPC(prob, engine=engine, eps_abs=1e-6, eps_rel=1e-6).solve(x0)
    assert sol.status == "solved" and sol.polished and sol.iterations <= 20
    assert rel_err(sol.u, u_ref) < EXACT and rel_err(sol.x, x_ref) < EXACT
    err = dual_errors(sol, duals)
    assert max(err.values()) < EXACT, err


def held_position_problem(N=15, dt=0.1):
    """A double integrator (position, velocity; |u| <= 1) whose position reference 1 lies
    beyond the halfspace x <= 0.5 of every stage: the optimum holds the position at 0.5 over
    consecutive stages, where the rows' map from the inputs is weak (0.5 dt^2 = 0.005)."""
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[0.5 * dt * dt], [dt]])
    G = np.tile(np.array([[[1.0, 0.0]]]), (N, 1, 1))
    return tinympc.MPCProblem(A, B, np.diag([10.0, 1.0]), np.array([[0.1]]), N, u_min=-1.0,
                              u_max=1.0, x_halfspaces=(G, np.full((N, 1), 0.5)),
                              x_ref=np.tile([1.0, 0.0], (N, 1)))


def _held_position_active_set(prob, x0):
    """Clarabel's optimum from x0 and its active set (the held rows, the inputs at 1)."""
    x_ref, u_ref, _ = reference(prob, x0)
    rows = x_ref[:, :1] >= 0.5 - 1e-8
    rows[0] = False
    none = np.zeros((prob.N, 2), bool)
    act = ActiveSet(none, none, rows, u_ref >= 1 - 1e-8, u_ref <= -1 + 1e-8,
                    np.zeros((prob.N - 1, 0), bool))
    return act, x_ref, u_ref


def test_stalled_refinement_is_continued_at_a_larger_penalty(engine, monkeypatch):
    """On the optimal active set of the held position (rows held at stages 2-7, 9, 10, 15)
    the refinement at POLISH_SIGMA stalls above the tolerance (it contracts by about
    1 / (1 + sigma 0.005^2) per step); continued once at POLISH_ESCALATE times the penalty it
    verifies, at Clarabel's optimum. Without the escalation it fails, only by the rows'
    residual (signs and stationarity hold)."""
    from tinympc import polish
    from tinympc.engine import c_engine

    prob = held_position_problem()
    x0 = np.array([0.49999, 0.0003])
    act, x_ref, u_ref = _held_position_active_set(prob, x0)
    assert act.x_rows[:, 0].tolist() == [0, 1, 1, 1, 1, 1, 1, 0, 1, 1, 0, 0, 0, 0, 1]
    # the workspace holds ADMM's iterate after 10 iterations (its multipliers start the
    # refinement)
    solver = tinympc.TinyMPC(prob, engine=engine, polishing=False, max_iter=10)
    sol = solver.solve(x0)
    st, ws, pol = solver.settings, solver.workspace, solver.polisher
    if engine == "c":
        res = c_engine.polish(solver.problem, solver.caches, ws, pol, sol.rho, st, repairs=0,
                              act=act)
    else:
        res = pol.solve_on(act, ws, sol.rho, st.polish_tol, st.polish_refine_iter)
    assert res.verified
    assert rel_err(res.u, u_ref) < EXACT and rel_err(res.x, x_ref) < EXACT
    if engine == "numpy":
        monkeypatch.setattr(polish, "_near", lambda result, tol: False)
        pol.model_changed()
        stalled = pol.solve_on(act, ws, sol.rho, st.polish_tol, st.polish_refine_iter)
        assert not stalled.verified
        assert stalled.primal_residual > st.polish_tol
        assert stalled.sign_violation == 0.0
        assert stalled.dual_residual <= st.polish_tol * stalled.grad_scale


def test_refinement_on_a_wrongly_held_state_row_ends_at_its_sign(monkeypatch):
    """The held position's optimal set with the rows of stages 12-14 held too, where the
    optimum leaves the bound: on that wrong guess the method of multipliers does not
    converge, and the refinement ends at its POLISH_SIGN_EVERY-th step (not after
    polish_refine_iter) because a held row's multiplier has the wrong sign beyond
    POLISH_WRONG_SIGN of the scale; the verification fails it by that sign. The C core ends
    at the same step: the same point (after polish_refine_iter steps it is another one).
    On the optimal set (test above) the refinement runs on, with no sign violation."""
    pytest.importorskip("tinympc._core")
    from tinympc import polish
    from tinympc.engine import c_engine, numpy_engine

    prob = held_position_problem()
    x0 = np.array([0.49999, 0.0003])
    act, _, _ = _held_position_active_set(prob, x0)
    rows = act.x_rows.copy()
    assert not rows[11:14].any()
    rows[11:14] = True
    wrong = ActiveSet(act.x_upper, act.x_lower, rows, act.u_upper, act.u_lower, act.u_rows)
    passes, backward = [], numpy_engine.backward_pass

    def counting(*args, **kwargs):
        passes.append(1)
        return backward(*args, **kwargs)

    monkeypatch.setattr(numpy_engine, "backward_pass", counting)
    results = {}
    for engine in ("numpy", "c"):
        solver = tinympc.TinyMPC(prob, engine=engine, polishing=False, max_iter=10)
        sol = solver.solve(x0)
        st, ws, pol = solver.settings, solver.workspace, solver.polisher
        assert st.polish_refine_iter > polish.POLISH_SIGN_EVERY
        if engine == "c":
            res = c_engine.polish(solver.problem, solver.caches, ws, pol, sol.rho, st,
                                  repairs=0, act=wrong)
        else:
            passes.clear()
            res = pol.solve_on(wrong, ws, sol.rho, st.polish_tol, st.polish_refine_iter)
            assert len(passes) == polish.POLISH_SIGN_EVERY
        assert not res.verified
        assert res.sign_violation > polish.POLISH_WRONG_SIGN * res.grad_scale
        assert res.duals["x_rows"][11:14, 0].min() < 0.0
        results[engine] = res
    np.testing.assert_allclose(results["c"].u, results["numpy"].u, rtol=0, atol=1e-9)
    monkeypatch.setattr(polish, "POLISH_SIGN_EVERY", 10 ** 9)
    solver = tinympc.TinyMPC(prob, engine="numpy", polishing=False, max_iter=10)
    sol = solver.solve(x0)
    st = solver.settings
    longer = solver.polisher.solve_on(wrong, solver.workspace, sol.rho, st.polish_tol,
                                      st.polish_refine_iter)
    assert not longer.verified
    assert np.abs(longer.u - results["c"].u).max() > 1e-3


def test_held_position_closed_loop_never_stops_at_max_iter():
    """The held position's warm-started closed loop (40 steps from rest, C core; the NumPy
    engine takes the same steps, test above, at 30 s for this loop): every step is a
    verified polish (before the refinement was continued at a larger penalty, 5 of them
    stopped at max_iter = 500 unpolished)."""
    pytest.importorskip("tinympc._core")
    prob = held_position_problem()
    solver = tinympc.TinyMPC(prob, engine="c")
    x = np.zeros(2)
    statuses = []
    for _ in range(40):
        sol = solver.solve(x)
        statuses.append((sol.status, sol.polished))
        assert np.all(np.abs(sol.u) <= 1.0 + INSIDE)
        x = prob.A @ x + prob.B @ sol.u[0]
    assert statuses == [("solved", True)] * 40


# ------------------------------------- 2. a wrong active-set guess is rejected

def _correct_active_set(engine):
    """An ADMM iterate, its verified polish (repairs=0) and the Clarabel reference."""
    prob, x0 = family_problem("input_box", 0)
    # polish_stable=0: the workspace then holds ADMM's iterate at its tolerance
    solver = tinympc.TinyMPC(prob, engine=engine, polish_stable=0)
    sol = solver.solve(x0)
    assert sol.polished
    st = solver.settings
    good = solver.polisher.polish(solver.workspace, sol.rho, st.polish_tol,
                                  st.polish_refine_iter, repairs=0)
    assert good.verified
    x_ref, u_ref, _ = reference(prob, x0)
    assert rel_err(good.u, u_ref) < EXACT
    return prob, solver, sol.rho, good, x_ref, u_ref


def _with_u_upper(act, k, i, value):
    uu = act.u_upper.copy()
    uu[k, i] = value
    return ActiveSet(act.x_upper.copy(), act.x_lower.copy(), act.x_rows.copy(), uu,
                     act.u_lower.copy(), act.u_rows.copy())


def _dropped(good):
    """The correct active set without its active upper input bound of largest multiplier."""
    act, lam = good.active, good.duals["u_box"]
    upper_only = act.u_upper & ~act.u_lower
    assert upper_only.any()
    k, i = np.unravel_index(np.argmax(np.where(upper_only, lam, -np.inf)), lam.shape)
    assert lam[k, i] > 1e-2   # strictly active: dropping it must move the optimum
    return (k, i), _with_u_upper(act, k, i, False)


def test_wrong_guess_dropping_an_active_bound_violates_it(engine):
    prob, solver, rho, good, _, _ = _correct_active_set(engine)
    (k, i), act = _dropped(good)
    tol, refine = solver.settings.polish_tol, solver.settings.polish_refine_iter
    res = solver.polisher.polish(solver.workspace, rho, tol, refine, repairs=0, act=act)
    assert not res.verified
    assert res.primal_residual > tol
    assert res.u[k, i] > prob.u_sets.upper[k, i] + tol


def test_wrong_guess_dropping_an_active_bound_is_repaired(engine):
    _, solver, rho, good, x_ref, u_ref = _correct_active_set(engine)
    _, act = _dropped(good)
    st = solver.settings
    res = solver.polisher.polish(solver.workspace, rho, st.polish_tol, st.polish_refine_iter,
                                 act=act)
    assert res.verified
    assert rel_err(res.u, u_ref) < EXACT
    assert rel_err(res.x, x_ref) < EXACT


def test_wrong_guess_adding_an_inactive_bound_is_rejected_and_repaired(engine):
    prob, solver, rho, good, x_ref, u_ref = _correct_active_set(engine)
    act = good.active
    # The free input component nearest its upper bound, forced onto it.
    gap = np.where(act.u_upper | act.u_lower, np.inf, prob.u_sets.upper - good.u)
    k, i = np.unravel_index(np.argmin(gap), gap.shape)
    assert 1e-6 < gap[k, i] < np.inf
    wrong = _with_u_upper(act, k, i, True)
    st = solver.settings
    res = solver.polisher.polish(solver.workspace, rho, st.polish_tol, st.polish_refine_iter,
                                 repairs=0, act=wrong)
    assert not res.verified
    assert res.sign_violation > 0.0
    assert res.duals["u_box"][k, i] < 0.0      # pushed up to the bound: wrong sign
    fixed = solver.polisher.polish(solver.workspace, rho, st.polish_tol, st.polish_refine_iter,
                                   act=wrong)
    assert fixed.verified
    assert rel_err(fixed.u, u_ref) < EXACT
    assert rel_err(fixed.x, x_ref) < EXACT


def _solved_alike(solvers, x, step):
    """Solve ``x`` with the C core and the NumPy engine (``solvers``: engine -> solver): both
    polished, with the same iterations and inputs (to 1e-9); returns the C core's Solution."""
    sols = {e: s.solve(x) for e, s in solvers.items()}
    sol = sols["c"]
    assert sol.status == "solved" and sol.polished, step
    assert sols["numpy"].polished and sols["numpy"].iterations == sol.iterations, step
    np.testing.assert_allclose(sols["numpy"].u, sol.u, rtol=0, atol=1e-9)
    return sol


@pytest.mark.parametrize("seed", [3, 5])
def test_warm_steps_are_polished_before_any_iteration(seed):
    """In a kicked closed loop (the benchmark's problem kind), a warm step whose guess from
    the shifted warm start is the last verified set (or that set one stage earlier) is
    answered by its polish with no ADMM iteration: the same point as a cold solver's (to
    1e-9), no worse than Clarabel's at 1e-12; after one the ADMM iterate is that solution in
    ADMM's variables; steps whose guess differs (the active set changes after a kick) run
    ADMM as before; the C core and the NumPy engine take the same path at every step."""
    pytest.importorskip("tinympc._core")
    from tinympc.bench import problems as bench_problems
    bp = bench_problems.random_problem(6, 3, 10, steps=40, seed=seed)
    prob = bp.make_problem()
    solvers = {e: tinympc.TinyMPC(prob, engine=e) for e in ("c", "numpy")}
    x, warm, admm = bp.x_init + bp.disturbances[0], 0, 0
    for step in range(40):
        sol = _solved_alike(solvers, x, step)
        cold = tinympc.TinyMPC(prob, engine="c").solve(x)
        np.testing.assert_allclose(sol.u, cold.u, rtol=0, atol=1e-9)
        np.testing.assert_allclose(sol.x, cold.x, rtol=0, atol=1e-9)
        status, _, u_ref, objective, _ = clarabel_reference(prob, x, tol=1e-12)
        assert status == "solved"
        assert prob.objective(sol.x, sol.u) <= objective + 1e-10 * max(1.0, abs(objective))
        assert np.max(np.abs(sol.u - u_ref)) < 1e-6, step
        if sol.iterations == 0:
            warm += 1
            for s in solvers.values():
                ws = s.workspace
                np.testing.assert_allclose(ws.z[1:], sol.x[1:], rtol=0, atol=1e-12)
                np.testing.assert_allclose(ws.w, sol.u, rtol=0, atol=1e-12)
                rho_u = s.caches[ws.rho_index].rho_u
                np.testing.assert_allclose(ws.g * rho_u, sol.u_box_dual, rtol=0, atol=1e-9)
        elif step > 0:
            admm += 1
        x = prob.A @ x + prob.B @ sol.u[0] + (bp.disturbances[step + 1] if step < 39 else 0)
    assert warm >= 20 and admm >= 1, (warm, admm)


def _saturating_loop(engine, Qf_scale=1.0, steps=4):
    """The benchmark's quadrotor kicked into its motor limits (its first steps: the held
    limits move one stage earlier per step); per step the solution, the polisher's new
    factorisations and Clarabel's inputs at 1e-12."""
    from tinympc.bench import problems as bench_problems
    bp = bench_problems.quadrotor_problem(steps=steps + 1)
    prob = bp.make_problem()
    if Qf_scale != 1.0:
        prob = tinympc.MPCProblem(**dict(bp.data, Qf=Qf_scale * prob.Qf))
    solver = tinympc.TinyMPC(prob, engine=engine, eps_abs=1e-3, eps_rel=1e-3)
    x, out = bp.x_init + bp.disturbances[0], []
    for t in range(steps):
        before = solver.polisher.factorizations
        sol = solver.solve(x)
        status, _, u_ref, _, _ = clarabel_reference(prob, x, tol=1e-12)
        assert status == "solved"
        out.append((sol, solver.polisher.factorizations - before, u_ref))
        x = prob.A @ x + prob.B @ sol.u[0] + prob.f + bp.disturbances[t + 1]
    return out


def test_held_limits_moving_a_stage_earlier_are_polished_on_the_moved_factorisation():
    """When the held motor limits move one stage earlier with the warm start (Qf the LQR
    cost-to-go, so the free tail of the polish's recursion repeats itself), the warm step
    takes that moved set at once and the C core moves its kept factorisation with it: no
    ADMM iteration, no factorisation, the exact optimum; the NumPy engine takes the same
    path (it refactors)."""
    pytest.importorskip("tinympc._core")
    c, py = _saturating_loop("c"), _saturating_loop("numpy")
    assert c[0][0].iterations > 0                   # the kick: ADMM finds the set
    held = [np.count_nonzero(np.abs(sol.u_box_dual) > 0) for sol, _, _ in c]
    assert held[1] > 0 and held[1] < held[0]        # still saturated, fewer held stages
    for (sol, factored, u_ref), (sol_py, _, _) in zip(c[1:], py[1:]):
        assert sol.status == "solved" and sol.polished
        assert sol.iterations == 0 and factored == 0
        assert sol_py.iterations == 0 and sol_py.polished
        assert np.max(np.abs(sol.u - u_ref)) < 1e-8
        np.testing.assert_allclose(sol_py.u, sol.u, rtol=0, atol=1e-9)


def test_a_tail_that_does_not_repeat_refactors_the_moved_set():
    """With a Qf that is not the LQR cost-to-go the recursion's tail changes from stage to
    stage: moving the kept factorisation would not be the moved set's, so the warm step
    refactors it, with the same exact answers."""
    pytest.importorskip("tinympc._core")
    for sol, factored, u_ref in _saturating_loop("c", Qf_scale=3.0)[1:]:
        assert sol.status == "solved" and sol.polished
        if sol.iterations == 0 and np.any(np.abs(sol.u_box_dual) > 0):
            assert factored >= 1
        assert np.max(np.abs(sol.u - u_ref)) < 1e-8


def test_warm_steps_with_a_limit_held_to_the_horizons_end():
    """The emulated Cortex-M4's quadrotor (500 Hz, N = 15) kicked into its motor limits: one
    motor's limit is held to the horizon's end while another's saturation shortens by a
    stage per step. The moved set then differs from the verified one only in the horizon's
    first half, so the warm step takes it at once (refactoring those stages); a step whose
    moved set holds a limit the new plan leaves fails only by that multiplier's sign and is
    answered by one repair in the warm step. No ADMM iteration on those steps, the exact
    optimum, and the NumPy engine takes the same path."""
    pytest.importorskip("tinympc._core")
    from tinympc.bench import mcu
    bp = mcu.benchmark_problems(families=("quadrotor",), steps=15)[0][1]
    prob = bp.make_problem()
    x, kicks = mcu.closed_loop(bp)
    solvers = {e: tinympc.TinyMPC(prob, engine=e, eps_abs=1e-3, eps_rel=1e-3)
               for e in ("c", "numpy")}
    held_before, to_the_end, repaired = None, 0, 0
    for t in range(14):
        sol = _solved_alike(solvers, x, t)
        status, _, u_ref, _, _ = clarabel_reference(prob, x, tol=1e-12)
        assert status == "solved"
        assert np.max(np.abs(sol.u - u_ref)) < 1e-8, t
        held = sol.u_box_dual != 0
        if t > 0:
            assert sol.iterations == 0, t
            moved = np.vstack([held_before[1:], held_before[-1:]])
            same = bool((held == moved).all())
            to_the_end += same and bool(held_before[-1].any())
            repaired += not same
        held_before = held
        x = prob.A @ x + prob.B @ sol.u[0] + prob.f + kicks[t]
    assert to_the_end >= 5 and repaired >= 1, (to_the_end, repaired)


def test_free_states_are_left_out_and_a_new_state_box_is_held(engine):
    """States with no finite bound, no halfspace and no cone give the polish nothing to
    hold (the C core leaves that side out of the guess, the multipliers and the checks):
    the same exact answers as a state box too loose to be active. A state box that
    ``update`` adds to the same solver is then held again by the next polish."""
    prob, x0 = family_problem("input_box", 1)      # its states grow past |x0| unbounded
    loose = tinympc.MPCProblem(prob.A, prob.B, prob.Q, prob.R, prob.N, Qf=prob.Qf,
                               u_min=-0.3, u_max=0.3, x_min=-1e6, x_max=1e6)
    free, bounded = (tinympc.TinyMPC(p, engine=engine) for p in (prob, loose))
    sol, sol_loose = free.solve(x0), bounded.solve(x0)
    _, u_ref, _ = reference(prob, x0)
    assert sol.status == "solved" and sol.polished and sol_loose.polished
    assert np.max(np.abs(sol.u - u_ref)) < 1e-8
    assert np.max(np.abs(sol.u_box_dual)) > 0                 # input limits held
    np.testing.assert_allclose(sol.u, sol_loose.u, rtol=0, atol=1e-10)
    np.testing.assert_allclose(sol.dynamics_dual, sol_loose.dynamics_dual, rtol=0, atol=1e-9)
    # a state box that x0 meets and the free solution leaves, on the same (warm) solver
    cap = 0.5 * (float(np.max(np.abs(x0))) + float(np.max(np.abs(sol.x[1:]))))
    free.update(x_min=-cap, x_max=cap)
    boxed = tinympc.MPCProblem(prob.A, prob.B, prob.Q, prob.R, prob.N, Qf=prob.Qf,
                               u_min=-0.3, u_max=0.3, x_min=-cap, x_max=cap)
    sol = free.solve(x0)
    x_ref, u_ref, duals = reference(boxed, x0)
    assert sol.status == "solved" and sol.polished
    assert np.max(np.abs(sol.x[1:])) <= cap + 1e-9
    assert np.max(np.abs(sol.x_box_dual[1:])) > 0             # the new box is held
    assert np.max(np.abs(sol.u - u_ref)) < 1e-7
    assert max(dual_errors(sol, duals).values()) < 1e-6

# ---------------------------- 3. returned inputs are inside their constraints

LOOP_SYSTEMS = [(1, 6, 3), (2, 12, 4)]   # seed, n, m


@pytest.mark.parametrize("max_iter", [1, 2, 5, None])
@pytest.mark.parametrize("seed,n,m", LOOP_SYSTEMS)
def test_inputs_inside_their_sets_in_a_kicked_closed_loop(engine, seed, n, m, max_iter):
    rng = np.random.default_rng(seed)
    A, B = random_system(rng, n, m)
    g = rng.standard_normal(m)
    g /= np.linalg.norm(g)
    h = 0.8
    prob = tinympc.MPCProblem(A, B, 10.0 * np.eye(n), np.eye(m), 20, u_min=-1.0, u_max=1.0,
                              u_halfspaces=(g[None, :], np.array([h])))
    kw = {} if max_iter is None else dict(max_iter=max_iter)
    solver = tinympc.TinyMPC(prob, engine=engine, **kw)
    x = 3.0 * rng.standard_normal(n)
    at_box = at_plane = False
    unpolished = 0
    for step in range(25):
        if step % 10 == 5:
            x = x + 3.0 * rng.standard_normal(n)   # kick
        sol = solver.solve(x)
        u = sol.u
        assert np.all(np.isfinite(u))
        assert np.max(np.abs(u)) <= 1.0 + INSIDE, (step, sol.status, sol.polished)
        assert np.max(u @ g) <= h + INSIDE, (step, sol.status, sol.polished)
        at_box |= bool(np.max(np.abs(u)) >= 1.0 - 1e-6)
        at_plane |= bool(np.max(u @ g) >= h - 1e-6)
        if not sol.polished:
            unpolished += 1
            # Unpolished: x is the rollout of the returned inputs from x0.
            assert np.max(np.abs(sol.x[0] - x)) <= 1e-10
            dyn = sol.x[1:] - sol.x[:-1] @ A.T - u @ B.T - prob.f
            assert np.max(np.abs(dyn)) <= 1e-10 * max(1.0, float(np.max(np.abs(sol.x))))
        x = A @ x + B @ u[0]
    assert at_box and at_plane     # the constraints were really pressed
    if max_iter == 1:
        assert unpolished > 0


# ------------------------------------------- 4. badly scaled: honest statuses

def badly_scaled_problem(seed, u_bound, n=6, m=3, N=15):
    """Qf entries ~1e4, states ~1e3 (x0 ~ 5e2, |x| <= 1e3), R ~ 1e-2."""
    rng = np.random.default_rng(seed)
    A, B = random_system(rng, n, m)
    Qf = 1e4 * random_psd(rng, n)
    R = 1e-2 * random_psd(rng, m)
    prob = tinympc.MPCProblem(A, B, np.eye(n), R, N, Qf=Qf, u_min=-u_bound, u_max=u_bound,
                              x_min=-1e3, x_max=1e3)
    return prob, 5e2 * rng.uniform(-1.0, 1.0, n)


@pytest.mark.parametrize("u_bound", [50.0, 1e3])
def test_badly_scaled_problems_get_honest_statuses(engine, u_bound):
    solved, wrong = 0, []
    for seed in range(8):
        prob, x0 = badly_scaled_problem(seed, u_bound)
        _, u_ref, _ = reference(prob, x0)
        sol = tinympc.TinyMPC(prob, engine=engine).solve(x0)
        assert np.max(np.abs(sol.u)) <= u_bound * (1.0 + INSIDE)
        if sol.status != "solved":
            continue
        solved += 1
        # u[0] relative to max(1, |u_ref[0]|): 1e-6 for "solved", 1e-8 when polished.
        err = rel_err(sol.u[0], u_ref[0])
        if err > (EXACT if sol.polished else 1e-6):
            wrong.append(dict(seed=seed, polished=sol.polished, iterations=sol.iterations,
                              u0_error=err, dual_residual=sol.dual_residual))
    assert solved > 0
    assert not wrong, wrong


def test_the_verification_holds_each_side_to_its_own_scale(engine):
    """An unstable model (x grows as 2.5^k to 3.6e7) with input rows |u| <= 1e-4 inside a box
    of 1e-3: with one scale max(1, |x|, |u|) a polish that held the box instead (u = 1e-3,
    the rows missed by 9e-4) passed as `solved` and polished (objective 6.617562e18 against
    the optimum's 6.617570e18). Each side against its own scale rejects it; the input is
    within its rows on every status."""
    G, h = np.array([[1.0], [-1.0]]), np.array([1e-4, 1e-4])
    prob = tinympc.MPCProblem(np.array([[2.5]]), np.array([[1e-3]]), np.eye(1),
                              1e-6 * np.eye(1), 20, Qf=1e4 * np.eye(1), u_min=-1e-3,
                              u_max=1e-3, u_halfspaces=(G, h))
    sol = tinympc.TinyMPC(prob, engine=engine).solve(np.array([-1.0]))
    assert np.max(sol.u @ G.T - h) <= 1e-9
    assert np.all(sol.u > 0)                       # pushing x toward 0, as hard as allowed
    if sol.polished:
        np.testing.assert_allclose(sol.u, 1e-4, rtol=1e-8)


@pytest.mark.parametrize("units", [1.0, 1e-6])
def test_a_polish_is_verified_in_the_problems_own_units(engine, units):
    """The same problem in units 1e6 times smaller (x0, bounds, f and eps_abs scaled): its
    optimum is ``units`` times the unit-scale one. The sides' primal scales were floored at
    1, an absolute test below it: an active input bound missed by 6e-16 (6e-4 of the inputs'
    5e-7) passed, and the polished u was 3e-5 (relative) off the optimum, its bound's dual
    0. The floor is now min(1, the side's largest finite bound) (polish.side_floor)."""
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    Qf, f = np.diag([5.0, 2.0]), np.array([0.0, 0.01])
    x0 = np.array([1.0, 0.5])
    def stated(t):
        return tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 10, Qf=Qf, f=t * f, u_min=-0.5 * t,
                                  u_max=0.5 * t, x_min=t * np.array([-5.0, -0.4]),
                                  x_max=t * np.array([5.0, 5.0]))
    _, _, u_ref, _, _ = clarabel_reference(stated(1.0), x0)
    assert np.sum(np.isclose(np.abs(u_ref), 0.5, atol=1e-7)) >= 3        # the bound is active
    sol = tinympc.TinyMPC(stated(units), engine=engine, eps_abs=1e-9 * units,
                          eps_rel=1e-9).solve(units * x0)
    assert sol.status == "solved" and sol.polished
    np.testing.assert_allclose(sol.u / units, u_ref, rtol=0, atol=1e-7)
    unit = tinympc.TinyMPC(stated(1.0), engine=engine, eps_abs=1e-9, eps_rel=1e-9).solve(x0)
    np.testing.assert_allclose(sol.u_box_dual / units, unit.u_box_dual, rtol=1e-6, atol=1e-9)


def test_unpolished_solved_means_the_returned_states_meet_the_tolerance(engine):
    """The returned states are x0 rolled out with the returned input slack w; a large B
    (~1e3) carries |w - u| into them: with ADMM's primal residual 2e-3 the returned x missed
    a state halfspace by 0.76 (its h 0.233) and was `solved` (polishing=False). Now solved
    only when the returned states meet the states' tolerance (else on to max_iter)."""
    inf = np.inf
    A = np.array([[0.3960678085201424, -0.1557343463880202],
                  [0.10816417093518194, -0.518798662671536]])
    B = np.array([[588.1571597308488, -231.51385412052332],
                  [-1088.8017803441528, -870.5321629584338]])
    Q = np.array([[18.7844966346397, 34.846024468455944], [34.846024468455944, 64.70007880898002]])
    R = np.array([[13441.360097392777, 11777.420733874253],
                  [11777.420733874253, 25785.573506829194]])
    x0 = np.array([0.777193403201598, -0.9864067504677932])
    G_u = np.array([[0.6501633710500637, -1.0483973241214897], [1.805298951625271, -0.9637000859603415]])
    G_x, h_x = np.array([[-2.013137919567087, -1.4512147161980509]]), np.array([0.23310951838656893])
    prob = tinympc.MPCProblem(
        A, B, Q, R, 2, Qf=1e4 * np.eye(2), u_min=[-0.00288784143593041, -0.00051378915982657],
        u_max=[0.00218512062264621, 0.00048003880723943],
        x_min=np.array([[-inf, -inf], [-2.0839710042289705, -3.2393368154360465]]),
        x_max=np.array([[inf, inf], [0.6946570014096568, 1.0797789384786822]]),
        u_halfspaces=(G_u, np.array([0.00062448594244504, 0.00044344164372145])),
        x_halfspaces=(G_x, h_x), x_ref=[-0.7477734537975855, 1.1755306285118237])
    for settings in (dict(polishing=False), dict(polishing=False, max_iter=20000)):
        sol = tinympc.TinyMPC(prob, engine=engine, **settings).solve(x0)
        np.testing.assert_allclose(sol.x, prob.rollout(x0, sol.u), rtol=0, atol=1e-12)
        violation = max(float(np.max(G_x @ sol.x[1] - h_x)),
                        float(np.max(sol.x[1] - prob.x_sets.upper[1])),
                        float(np.max(prob.x_sets.lower[1] - sol.x[1])))
        if sol.status == "solved":
            assert violation <= 1e-3 + 1e-3 * np.max(np.abs(sol.x[1])), settings
        else:
            assert sol.status == "max_iter_reached"
    polished = tinympc.TinyMPC(prob, engine=engine).solve(x0)
    assert polished.status == "solved" and polished.polished
    assert float(np.max(G_x @ polished.x[1] - h_x)) <= 1e-12


def test_a_failed_factorisation_is_a_failed_polish_in_both_engines():
    """A stage matrix of the polish indefinite by rounding (a zero weight, a dense R of
    ~1e-7, B ~1e3, scaled by the weights): the NumPy engine raised LinAlgError from its
    Cholesky where the C core's polish fails and ADMM goes on. Both now give the same
    status, iterations and inputs."""
    A = np.array([[-0.9559625879941527, 0.3446151369493271],
                  [-0.01309623934428129, -0.1930866731733692]])
    B = np.array([[828.7287347451957, 605.0415082402833], [592.3310342684312, 2040.902297495088]])
    Q = np.diag([0.0, 5376.754558258574])
    R = np.array([[1.6683816399544247e-07, 2.1417036229692823e-07],
                  [2.1417036229692823e-07, 1.1994488753173350e-06]])
    prob = tinympc.MPCProblem(A, B, Q, R, 5, Qf=Q, u_min=[-1.3617379066833555, -0.2881991404339955],
                              u_max=[0.9098157575718039, 0.38322612089600394],
                              x_ref=[-0.0059933177915593, -0.00892095871272898])
    x0 = np.array([0.00690727170506812, 0.00884960857699594])
    pytest.importorskip("tinympc._core")
    sols = [tinympc.TinyMPC(prob, engine=e, scaling="cost", rho_scaling="auto").solve(x0)
            for e in ("numpy", "c")]
    assert sols[0].status == sols[1].status and sols[0].iterations == sols[1].iterations
    np.testing.assert_allclose(sols[0].u, sols[1].u, atol=1e-9)


# ------------------------------------------------- 5. factorisation reuse

def test_factorisation_is_reused_and_invalidated_by_update(engine):
    prob, x0 = family_problem("input_box", 0)
    # polish_stable=0: one polish per solve, at ADMM's tolerance (early polishes of
    # intermediate guesses would factor those too)
    solver = tinympc.TinyMPC(prob, engine=engine, polish_stable=0)
    before = solver.polisher.factorizations
    first = solver.solve(x0)
    after_first = solver.polisher.factorizations
    second = solver.solve(x0)
    after_second = solver.polisher.factorizations
    assert first.polished and second.polished
    assert after_second - before <= 1
    assert after_second == after_first          # same active set: nothing refactored
    assert rel_err(second.u, first.u) < 1e-12
    assert np.array_equal(np.abs(second.u_box_dual) > 0, np.abs(first.u_box_dual) > 0)
    # A new input box invalidates the kept factorisation; the answer follows the new data.
    solver.update(u_max=0.25)
    third = solver.solve(x0)
    assert solver.polisher.factorizations > after_second
    assert third.polished
    x_ref, u_ref, _ = reference(solver.problem, x0)     # the solver's (updated) copy
    assert np.max(u_ref) == pytest.approx(0.25)
    assert rel_err(third.u, u_ref) < EXACT
    assert rel_err(third.x, x_ref) < EXACT


# ------------------------------------------------------------- 6. settings

def test_polish_false_turns_polishing_off(engine):
    prob, x0 = family_problem("input_box", 0)
    on = tinympc.TinyMPC(prob, engine=engine).solve(x0)
    assert on.polished
    solver = tinympc.TinyMPC(prob, engine=engine, polish=False)
    assert solver.settings.polishing is False
    off = solver.solve(x0)
    assert off.status == "solved"
    assert not off.polished
    assert np.max(np.abs(off.u)) <= 0.3 + INSIDE
    assert tinympc.TinyMPC(prob, engine=engine, polishing=False).solve(x0).polished is False


@pytest.mark.parametrize("value", [0.0, 0, -1e-9])
def test_nonpositive_polish_tol_raises(value):
    prob, _ = family_problem("input_box", 0)
    with pytest.raises(tinympc.SettingsError, match="^polish_tol"):
        tinympc.TinyMPC(prob, polish_tol=value)
    with pytest.raises(tinympc.SettingsError, match="^polish_tol"):
        tinympc.Settings(polish_tol=value)
    solver = tinympc.TinyMPC(prob)
    with pytest.raises(tinympc.SettingsError, match="^polish_tol"):
        solver.update_settings(polish_tol=value)
    assert solver.settings.polish_tol == 1e-9


# ------------------------------------------------------- 7. infeasibility

def test_polishing_keeps_the_infeasible_status(engine):
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    outside = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 10, x_min=-1.0, x_max=1.0)
    wall = tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), 20, u_min=-1.0, u_max=1.0,
                              x_min=[-np.inf, -np.inf], x_max=[1.0, np.inf])
    for prob, x0 in ((outside, [1.5, 0.0]), (wall, [0.0, 3.0])):
        sols = [tinympc.TinyMPC(prob, engine=engine, polishing=p, max_iter=5000).solve(x0)
                for p in (True, False)]
        for sol in sols:
            assert sol.status == "primal_infeasible"
            assert not sol.polished


def test_early_polish_gives_the_same_answers_in_fewer_iterations(engine):
    """polish_stable=2 polishes once the guessed active set holds for two checks: the same
    exact answers as polishing only at ADMM's tolerance, in fewer iterations."""
    prob, x0 = family_problem("state_box", 3)
    late = tinympc.TinyMPC(prob, engine=engine, polish_stable=0)
    early = tinympc.TinyMPC(prob, engine=engine, polish_stable=2)
    rng = np.random.default_rng(1)
    x, its_late, its_early = x0, 0, 0
    for _ in range(12):
        a, b = late.solve(x), early.solve(x)
        assert a.polished and b.polished
        assert rel_err(b.u, a.u) < 1e-9 and rel_err(b.x, a.x) < 1e-9
        its_late += a.iterations
        its_early += b.iterations
        x = prob.A @ x + prob.B @ a.u[0] + 0.2 * rng.standard_normal(prob.n)
        x = np.clip(x, -0.7, 0.7)
    assert its_early < its_late


def test_c_polish_rejects_and_repairs_a_forced_wrong_guess():
    """tiny_polish (through c_engine.polish with a forced active set) rejects a guess that
    drops an active bound (it is violated) and one that holds an inactive bound (wrong
    sign); with repairs it returns the NumPy polish's optimum."""
    pytest.importorskip("tinympc._core")
    from tinympc.engine import c_engine
    prob, solver, rho, good, x_ref, u_ref = _correct_active_set("c")
    st, ws, pol = solver.settings, solver.workspace, solver.polisher
    (k, i), dropped = _dropped(good)
    res = c_engine.polish(solver.problem, solver.caches, ws, pol, rho, st, repairs=0,
                          act=dropped)
    assert not res.verified and res.primal_residual > st.polish_tol
    assert res.u[k, i] > prob.u_sets.upper[k, i] + st.polish_tol
    fixed = c_engine.polish(solver.problem, solver.caches, ws, pol, rho, st, act=dropped)
    assert fixed.verified
    assert rel_err(fixed.u, u_ref) < EXACT and rel_err(fixed.x, x_ref) < EXACT
    act = good.active
    gap = np.where(act.u_upper | act.u_lower, np.inf, prob.u_sets.upper - good.u)
    k, i = np.unravel_index(np.argmin(gap), gap.shape)
    wrong = _with_u_upper(act, k, i, True)
    res = c_engine.polish(solver.problem, solver.caches, ws, pol, rho, st, repairs=0, act=wrong)
    assert not res.verified and res.sign_violation > 0.0
    assert res.duals["u_box"][k, i] < 0.0
    same = c_engine.polish(solver.problem, solver.caches, ws, pol, rho, st, repairs=0,
                           act=good.active)
    assert same.verified
    np.testing.assert_allclose(same.u, good.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(same.duals["u_box"], good.duals["u_box"], rtol=0, atol=1e-9)


@pytest.mark.parametrize("value", [-1, 1.5, True])
def test_polish_stable_must_be_a_non_negative_integer(value):
    with pytest.raises(tinympc.SettingsError) as info:
        tinympc.Settings(polish_stable=value)
    assert info.value.argument == "polish_stable"
    assert str(info.value).startswith("polish_stable: must be a non-negative integer")
    assert tinympc.Settings(polish_stable=0).polish_stable == 0


# ------------------------------------------------------- equalities as twin rows
def test_twin_rows_are_found_in_any_order():
    from tinympc.polish import equality_rows, twin_rows
    from tinympc.sets import StageSets

    G = np.array([[1.0, 2.0], [0.0, 1.0], [-1.0, -2.0], [0.0, -1.0], [1.0, 0.0]])
    h = np.array([0.5, 1.0, -0.5, 2.0, np.inf])   # rows 0/2 a pair; 1/3 not (h differs)
    sets = StageSets("x", 3, 2, halfspaces=(G, h))
    twin = twin_rows(sets)
    assert twin.tolist() == [[2, -1, 0, -1, -1]] * 3
    equal, second = equality_rows(sets)
    assert equal[0].tolist() == [True, False, False, False, False]
    assert second[0].tolist() == [False, False, True, False, False]


@pytest.mark.parametrize("engine", ["numpy", "c"])
@pytest.mark.parametrize("p0", [1.0, -1.0])
def test_equality_pair_is_one_sign_free_row(engine, p0):
    """x_k[1] = 0.3 as the pair x[1] <= 0.3, -x[1] <= -0.3: the polish holds it as one
    equality with a multiplier of either sign (from p0 = 1 the optimum presses the velocity
    down against x[1] >= 0.3, from p0 = -1 up against x[1] <= 0.3) and returns the pair's
    multipliers in the rows' convention (>= 0, on the row pressed against); the optimum is
    Clarabel's."""
    if engine == "c":
        pytest.importorskip("tinympc._core")
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    G = np.array([[0.0, 1.0], [0.0, -1.0]])
    prob = tinympc.MPCProblem(A, B, np.eye(2), 0.1 * np.eye(1), 15, u_min=-5.0, u_max=5.0,
                              x_halfspaces=(G, np.array([0.3, -0.3])))
    x0 = np.array([p0, 0.3])               # x_1 = x0 meets the stage-1 equality too
    sol = tinympc.TinyMPC(prob, engine=engine, eps_abs=1e-6, eps_rel=1e-6,
                          max_iter=20000).solve(x0)
    assert sol.status == "solved" and sol.polished
    assert sol.iterations <= 10            # (as two rows the guess flickered between them)
    assert np.max(np.abs(sol.x[1:, 1] - 0.3)) <= 1e-9
    status, xr, ur, obj, _ = clarabel_reference(prob, x0)
    assert status == "solved" and np.max(np.abs(sol.u - ur)) <= 1e-6
    d = sol.x_halfspace_dual[1:]
    assert np.all(d >= 0.0) and np.all(np.minimum(d[:, 0], d[:, 1]) == 0.0)
    pressed = 1 if p0 > 0 else 0
    assert d[:, pressed].sum() > 1.0 and np.all(d[:, 1 - pressed] == 0.0)


def test_guess_holds_the_first_row_of_a_pair_and_never_its_twin():
    """From p0 = 1 ADMM's multiplier sits on the twin row (-x[1] <= -0.3); the guess holds
    the pair's first row instead (at every stage but x_1), and the polish starts it from the
    pair's folded multiplier nu_0 - nu_1 (negative here)."""
    from tinympc.polish import _pair_multipliers, guess_active_set

    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    G = np.array([[0.0, 1.0], [0.0, -1.0]])
    prob = tinympc.MPCProblem(A, B, np.eye(2), 0.1 * np.eye(1), 15, u_min=-5.0, u_max=5.0,
                              x_halfspaces=(G, np.array([0.3, -0.3])))
    s = tinympc.TinyMPC(prob, engine="numpy", polishing=False, max_iter=200)
    s.solve(np.array([1.0, 0.3]))
    ws = s.workspace
    assert np.all(ws.nu_x[1:, 1] > 0.0)            # ADMM's multiplier: on the twin row
    act = guess_active_set(s.problem, ws, s.caches[ws.rho_index].rho)
    assert act.x_rows[1:, 0].all() and not act.x_rows[:, 1].any() and not act.x_rows[0].any()
    folded = _pair_multipliers(s.problem.x_sets, ws.nu_x)
    assert np.allclose(folded[1:, 0], ws.nu_x[1:, 0] - ws.nu_x[1:, 1])
    assert np.all(folded[1:, 0] < 0.0)


@pytest.mark.parametrize("engine", ["c", "numpy"])
def test_the_last_verified_set_is_polished_at_once_and_reset_forgets_it(engine):
    """With a last verified polish (warm-start state) a solve is polished before any ADMM
    iteration, from the warm start's guess; reset() forgets it, so a reset solver solves
    as a fresh one does."""
    if engine == "c":
        pytest.importorskip("tinympc._core")
    rng = np.random.default_rng(15)
    prob = random_problem(rng, 4, 2, 8, halfspaces=2, refs=True, u_bound=0.3)
    x0 = (0.5 * rng.standard_normal((40, 4)))[5]
    solver = tinympc.TinyMPC(prob, engine=engine, shift_warm_start=False)
    first = solver.solve(x0)
    assert first.polished and first.iterations > 1
    assert np.sum(np.isclose(np.abs(first.u), 0.3)) >= 5          # the input box is active
    again = solver.solve(x0)
    assert again.polished and again.iterations == 0
    assert np.max(np.abs(again.u - first.u)) <= 1e-12
    solver.reset()
    after = solver.solve(x0)
    fresh = tinympc.TinyMPC(prob, engine=engine, shift_warm_start=False).solve(x0)
    assert after.iterations == fresh.iterations == first.iterations
    assert np.array_equal(after.u, fresh.u)


# ------------------------------------ input box alone: one refinement step, exactly
def _input_box_case():
    """The input_box family's problem (seed 0), its optimum and its active set (inputs at
    their bounds only), and a solver whose workspace holds ADMM's iterate after 10
    iterations."""
    prob, x0 = family_problem("input_box", 0)
    x_ref, u_ref, duals = reference(prob, x0)
    none_x = np.zeros((prob.N, prob.n), bool)
    act = ActiveSet(none_x, none_x, np.zeros((prob.N, 0), bool), u_ref >= 0.3 - 1e-8,
                    u_ref <= -0.3 + 1e-8, np.zeros((prob.N - 1, 0), bool))
    assert act.u_upper.any() and act.u_lower.any()
    return prob, x0, act, x_ref, u_ref, duals


def _solve_on(engine, solver, act, rho, refine_iter):
    from tinympc.engine import c_engine

    st, ws, pol = solver.settings, solver.workspace, solver.polisher
    if engine == "c":
        st = st.copy()
        st.update(polish_refine_iter=refine_iter)
        return c_engine.polish(solver.problem, solver.caches, ws, pol, rho, st, repairs=0,
                               act=act)
    return pol.solve_on(act, ws, rho, st.polish_tol, refine_iter)


def test_polish_delta_is_zero_only_where_R_is_positive_definite():
    from tinympc.polish import POLISH_DELTA, polish_delta

    assert polish_delta(np.diag([1.0, 2.0]), 10.0) == 0.0
    assert polish_delta(np.stack([np.eye(2), np.diag([1.0, 0.0])]), 10.0) == POLISH_DELTA * 10
    assert polish_delta(np.diag([1e-12, 1.0]), 10.0) == POLISH_DELTA * 10
    prob, _ = family_problem("input_box", 0)
    assert tinympc.TinyMPC(prob).polisher.delta == 0.0


def test_input_box_polish_is_exact_after_one_refinement_step(engine):
    """With input box components alone held (and R positive definite: no proximal term),
    one refinement step gives Clarabel's optimum and its duals: the box's penalty is
    POLISH_BOX_GAIN times sigma. At sigma itself one step left the box residual of the
    ADMM multipliers' error over sigma, which the verification rejects."""
    from tinympc import polish

    prob, x0, act, x_ref, u_ref, duals = _input_box_case()
    solver = tinympc.TinyMPC(prob, engine=engine, polishing=False, max_iter=10)
    sol = solver.solve(x0)
    res = _solve_on(engine, solver, act, sol.rho, refine_iter=1)
    assert res.verified
    assert rel_err(res.u, u_ref) < EXACT and rel_err(res.x, x_ref) < EXACT
    assert np.all(np.abs(res.u) <= 0.3)
    if engine == "numpy":
        # the duals of the polished solution (the verification's recovered multipliers)
        full = tinympc.TinyMPC(prob, engine=engine).solve(x0)
        assert full.polished and max(dual_errors(full, duals).values()) < EXACT
        polish.POLISH_BOX_GAIN, gain = 1.0, polish.POLISH_BOX_GAIN
        try:
            solver.polisher.model_changed()
            assert not _solve_on(engine, solver, act, sol.rho, refine_iter=1).verified
        finally:
            polish.POLISH_BOX_GAIN = gain


def test_input_box_refinement_goes_on_while_its_residual_is_large(engine):
    """ADMM multipliers far from the optimal ones (the input box's, 1e9 times too large)
    leave a box residual after one step above POLISH_ONE_STEP times the tolerance, inside
    the box: that point passes the verification (its multipliers are recovered) but is not
    the optimum. The refinement continues (as it did on a badly scaled state in
    tests/test_cvxpy_codegen.py) and reaches Clarabel's optimum."""
    prob, x0, act, x_ref, u_ref, _ = _input_box_case()
    solver = tinympc.TinyMPC(prob, engine=engine, polishing=False, max_iter=10)
    sol = solver.solve(x0)
    ws = solver.workspace
    ws.g[...] = np.where(act.u_upper, 1e9, np.where(act.u_lower, -1e9, ws.g))
    one = _solve_on(engine, solver, act, sol.rho, refine_iter=1)
    assert rel_err(one.u, u_ref) > 100 * EXACT
    res = _solve_on(engine, solver, act, sol.rho, solver.settings.polish_refine_iter)
    assert res.verified
    assert rel_err(res.u, u_ref) < EXACT and rel_err(res.x, x_ref) < EXACT
