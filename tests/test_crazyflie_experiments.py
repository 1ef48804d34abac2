"""Short versions of the Crazyflie experiments: stability, limits, obstacle, OSQP agreement."""

import numpy as np
import pytest

import tinympc
from tinympc.experiments import crazyflie as ex
from tinympc.experiments import quadrotor as qx
from tinympc.models import crazyflie as cf

# Tight settings for the agreement test: both solvers well below the 1e-3 asked for.
# (rho ladder: see ex.RHO_LADDER, the default one cycles on this problem)
TIGHT = dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000, rho_ladder=ex.RHO_LADDER)


def test_figure_eight_reference_has_the_papers_fast_numbers():
    ref = qx.FigureEight.with_peak_speed(1.5)
    t = np.linspace(0, ref.period, 2001)
    pos, vel, acc, _ = ref.derivatives(t)
    assert np.isclose(np.max(np.linalg.norm(vel, axis=1)), 1.5, rtol=1e-4)
    tilt = np.degrees(np.arctan(np.max(np.linalg.norm(acc, axis=1)) / 9.81))
    assert 15 < tilt < 22                      # "about 20 deg" at the fast speed
    # the attitude feedforward is what the hover model needs for that acceleration
    A, B = cf.hover_linearization_continuous()
    xr = ref.state_reference(t[:50])
    assert np.allclose((A @ xr.T).T[:, 6:8], acc[:50, 0:2], atol=1e-12)
    # finite-difference check of the derivatives
    h = 1e-6
    p1, _, _, _ = ref.derivatives(t[:5] + h)
    p0, _, _, _ = ref.derivatives(t[:5] - h)
    assert np.allclose((p1 - p0) / (2 * h), vel[:5], atol=1e-6)


def test_tinympc_input_agrees_with_osqp_on_the_same_qp_with_active_limits(engine):
    """One step from rest against the full-speed reference saturates two motors."""
    ref = qx.FigureEight.with_peak_speed(1.5)
    x_ref = ref.state_reference(0.002 * np.arange(15))
    x0 = cf.to_error_state(cf.hover_state(ref.center))
    mpc = qx.TinyMPCController(cf.hover_problem(0.002, 15), engine=engine, **TIGHT)
    osqp = qx.OSQPController(cf.hover_problem(0.002, 15), eps_abs=1e-9, eps_rel=1e-9,
                             max_iter=200000)
    du, info = mpc(x0, x_ref)
    du_ref, info_ref = osqp(x0, x_ref)
    lo, hi = cf.delta_input_limits()
    assert info.status == "solved" and info_ref.status == "solved"
    assert np.any(np.isclose(du_ref, lo, atol=1e-6)) and np.any(np.isclose(du_ref, hi, atol=1e-6))
    assert np.max(np.abs(du - du_ref)) < 1e-4


def test_fast_figure_eight_closed_loop_short(engine):
    rows, results, _ = ex.figure_eight("fast", duration=0.06, controllers=("tinympc", "lqr"),
                                       engine=engine,
                                       settings=dict(ex.TINYMPC_SETTINGS, rel_dua_tol=1e-7,
                                                     abs_dua_tol=1e-5))
    mpc, lqr = rows
    res = results[0]
    # limits hold: the commands respect 0..1 up to ADMM's primal tolerance
    assert mpc["u_violation"] < 2e-3
    assert np.all(res.applied >= 0) and np.all(res.applied <= 1)
    assert mpc["saturated_pct"] > 10           # the catch-up saturates the motors
    assert mpc["max_du_vs_osqp"] < 1e-3        # the same MPC as OSQP's, step by step
    assert mpc["not_solved"] == 0
    # the solver's own account, from the returned solutions
    steps = len(res.iterations)
    assert mpc["steps"] == steps
    for key in ("polished", "at_budget", "at_budget_polished", "infeasible"):
        assert isinstance(mpc[key], int) and 0 <= mpc[key] <= steps
    assert mpc["at_budget"] == int(np.sum(res.iterations >= ex.TINYMPC_SETTINGS["max_iter"]))
    assert mpc["mpc_u_violation"] <= 1e-9      # every returned u inside the input box
    assert "polished" not in lqr and "mpc_u_violation" not in lqr
    # closing in on the reference, like LQR
    err = np.linalg.norm(res.positions - res.references[:, 0:3], axis=1)
    assert err[-1] < err[0] + 0.1 and mpc["max_tilt_deg"] < 60
    assert abs(mpc["rmse_m"] - lqr["rmse_m"]) < 0.01


def test_attitude_recovery_short(engine):
    rows, results, _ = ex.attitude_recovery(90.0, duration=0.36, controllers=("tinympc",),
                                            engine=engine)
    row, res = rows[0], results[0]
    tilt = np.degrees([cf.tilt_angle(q) for q in res.states[:, 3:7]])
    assert tilt[0] == pytest.approx(90.0)
    assert tilt[-1] < 15.0                      # nearly level again after 0.36 s
    assert row["max_err_m"] < 0.25 and row["min_height_m"] > 0.9
    assert row["u_violation"] < 3e-3 and row["not_solved"] == 0
    assert row["steps"] == len(res.iterations) == 180
    assert row["polished"] == row["steps"] and row["at_budget"] == 0
    assert row["mpc_u_violation"] <= 1e-9


def test_obstacle_halfspaces_geometry():
    centers = np.array([[0.0, 0.0, 1.0], [0.0, 0.1, 1.0], [0.0, 0.2, 1.0]])
    predicted = np.array([[0.0, -0.5, 1.0], [0.0, -0.5, 1.0], [0.0, 0.2, 1.5]])
    G, h = qx.obstacle_halfspaces(predicted, centers, 0.15, plane_x=0.0)
    assert G.shape == (3, 2, 12) and h.shape == (3, 2)
    assert np.all(np.isinf(h[0]))               # stage 1 is data
    # knot 1: tangent plane y <= 0.1 - 0.15
    assert np.allclose(G[1, 0, :3], [0, 1, 0]) and np.isclose(h[1, 0], -0.05)
    # knot 2: drone above the ball: z >= 1.15
    assert np.allclose(G[2, 0, :3], [0, 0, -1]) and np.isclose(h[2, 0], -1.15)
    # every point of the halfspace is outside the sphere
    rng = np.random.default_rng(0)
    for k in (1, 2):
        pts = centers[k] + rng.normal(size=(200, 3))
        inside = pts @ G[k, 0, :3] <= h[k, 0]
        assert np.all(np.linalg.norm(pts[inside] - centers[k], axis=1) >= 0.15 - 1e-12)
    assert np.allclose(G[1:, 1, :3], [1, 0, 0]) and np.all(h[1:, 1] == 0.0)


def test_obstacle_avoidance_short(engine):
    """The ball starts 0.26 m from the drone moving towards it at 0.8 m/s."""
    rows, results, _ = ex.obstacle_avoidance(duration=0.4, engine=engine,
                                             geometry=dict(phase=-np.pi / 6))
    row, res = rows[0], results[0]
    dist = res.extra["distance"]
    assert dist[0] < 0.3 and np.min(dist) < 0.25      # it did come close
    # never penetrated beyond 5 mm of the 0.15 m safety distance, never through the plane
    assert row["penetration_m"] < 5e-3
    assert row["plane_violation_m"] < 5e-3
    assert row["u_violation"] < 3e-3
    # every returned input inside the MPC input box, on every step
    checks = res.extra["checks"]
    assert len(checks) == row["steps"] == len(res.iterations)
    assert max(c["u_violation"] for c in checks) <= 1e-9 and row["mpc_u_violation"] <= 1e-9
    # the counts agree with the per-step records and the statuses
    budget = ex.OBSTACLE_SETTINGS["max_iter"]
    assert row["polished"] == sum(c["polished"] for c in checks)
    assert 0 < row["polished"] <= row["steps"]
    assert row["at_budget"] == int(np.sum(res.iterations >= budget))
    assert row["at_budget_polished"] <= row["at_budget"]
    assert all(c["status"] == "solved" for c in checks if c["polished"])
    assert row["not_solved"] == sum(s != "solved" for s in res.statuses)
    # a polished solution meets its MPC problem's sphere and plane rows (issue 10's 1e-6)
    for c in checks:
        if c["polished"]:
            assert c["x_row_violation"].shape == (2,)
            assert np.all(c["x_row_violation"] <= 1e-6)
    assert row["mpc_sphere_violation"] == pytest.approx(
        max(0.0, max(float(c["x_row_violation"][0]) for c in checks)))
    assert row["mpc_plane_violation"] >= 0.0


def test_solution_checks_measure_known_violations():
    """solution_checks on a hand-made solution: stage 1 ignored, each row and the box found."""
    from types import SimpleNamespace
    N = 4
    prob = cf.hover_problem(0.01, N)
    centers = np.tile([0.0, 0.0, 1.0], (N, 1))
    predicted = np.tile([0.0, -0.5, 1.0], (N, 1))
    G, h = qx.obstacle_halfspaces(predicted, centers, 0.15, plane_x=0.0)   # y <= -0.15, x <= 0
    prob.set_constraints(x_halfspaces=(G, h))
    x = np.zeros((N, cf.NX))
    x[:, 1] = -0.2                      # 5 cm clear of the sphere row
    x[0, 0] = 5.0                       # stage 1 (x0, data) far past the plane: not counted
    x[2, 0] = 0.03                      # 3 cm past the plane at stage 3
    x[3, 1] = -0.14                     # 1 cm inside the sphere's halfspace at stage 4
    lo, hi = cf.delta_input_limits()
    u = np.tile((lo + hi) / 2, (N - 1, 1))
    u[1, 2] = hi[2] + 0.25              # one input 0.25 above its bound
    sol = SimpleNamespace(x=x, u=u, polished=False, iterations=7, status="max_iter_reached")
    c = qx.solution_checks(sol, prob, max_iter=7)
    assert c["at_budget"] and not c["polished"] and c["status"] == "max_iter_reached"
    assert c["u_violation"] == pytest.approx(0.25)
    assert c["x_row_violation"] == pytest.approx([0.01, 0.03])
    assert c["x_violation"] == pytest.approx(0.03)
    m = qx.solver_metrics([c, dict(c, polished=True, at_budget=False)], row_names=("sphere",
                                                                                  "plane"))
    assert (m["steps"], m["polished"], m["at_budget"], m["at_budget_polished"]) == (2, 1, 1, 0)
    assert m["mpc_sphere_violation"] == pytest.approx(0.01)
    assert m["mpc_plane_violation"] == pytest.approx(0.03)
    x[:, 0], x[3, 1] = -0.1, -0.2       # now everything is met
    sol.u = np.tile((lo + hi) / 2, (N - 1, 1))
    c = qx.solution_checks(sol, prob, max_iter=8)
    assert c["u_violation"] == 0.0 and c["x_violation"] == 0.0 and not c["at_budget"]
    assert np.all(c["x_row_violation"] < 0)


def test_format_table_and_demo_list(capsys):
    text = qx.format_table([{"controller": "TinyMPC", "rmse_m": 0.01234, "iters_max": 7},
                            {"controller": "OSQP", "rmse_m": 0.5}], ["controller", "rmse_m",
                                                                     "iters_max"])
    lines = text.splitlines()
    assert lines[0].split() == ["controller", "RMSE", "[m]", "iters", "max"]
    assert "0.0123" in lines[2] and lines[2].rstrip().endswith("7")
    assert lines[3].rstrip().endswith("-")
    from tinympc.__main__ import main
    assert main(["demo", "--list"]) == 0
    out = capsys.readouterr().out
    for name in ("figure-eight", "figure-eight-slow", "attitude-recovery", "obstacle",
                 "double-integrator"):
        assert name in out
    assert "(default)" in out.splitlines()[0]


def test_markdown_table_formats_and_escapes():
    rows = [{"controller": "TinyMPC", "max_du_vs_osqp": 1.8e-8, "polished": 3, "steps": 4,
             "mpc_u_violation": 0.0},
            {"controller": "LQR + clipping"}]
    text = qx.markdown_table(rows, ["controller", "max_du_vs_osqp", "polished", "steps",
                                    "mpc_u_violation"])
    lines = text.splitlines()
    assert lines[0] == "| controller | max \\|u-u_OSQP\\| | polished | steps | MPC u viol |"
    assert lines[2] == "| TinyMPC | 1.8e-08 | 3 | 4 | 0 |"
    assert lines[3] == "| LQR + clipping | - | - | - | - |"


def test_stage2_least_violation_is_the_best_vertex_of_the_input_box():
    """A linear function over the box is least at a vertex: compare with all 16 of them."""
    import itertools
    N = 4
    prob = cf.hover_problem(0.01, N)
    G = np.zeros((N, 3, cf.NX))
    h = np.full((N, 3), np.inf)
    G[:, 0, 0] = 1.0                    # x <= -0.01: out of reach in one step from rest
    G[:, 1, 2] = -1.0                   # z >= -1: met anyway
    G[:, 2, 5] = 1.0                    # an unused row (h = inf)
    h[1:, 0], h[1:, 1] = -0.01, 1.0
    prob.set_constraints(x_halfspaces=(G, h))
    rng = np.random.default_rng(3)
    x0 = 0.01 * rng.normal(size=cf.NX)
    least = ex.stage2_least_violation(prob, x0)
    lo, hi = prob.u_sets.lower[0], prob.u_sets.upper[0]
    best = np.full(2, np.inf)
    for corner in itertools.product(*zip(lo, hi)):
        x2 = prob.A @ x0 + prob.B @ np.array(corner) + prob.f
        best = np.minimum(best, G[1, :2] @ x2 - h[1, :2])
    assert least[:2] == pytest.approx(best, abs=1e-15)
    assert least[0] > 0 > least[1] and least[2] == -np.inf
