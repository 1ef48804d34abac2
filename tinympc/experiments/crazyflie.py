"""The three Crazyflie experiments of the TinyMPC paper (Sec. V), in simulation.

Each function runs the closed loops, returns ``(metrics rows, results, plot files)``
and is shared by the example scripts (``examples/``), the demo (``python -m tinympc
demo``) and the tests (with shorter durations):

- :func:`figure_eight`: tracking a horizontal figure eight, slow (0.5 m/s peak) or
  fast (1.5 m/s peak, about 20 deg tilt on the reference), MPC at 500 Hz with
  N = 15, from hover at rest at the figure's centre; TinyMPC against LQR with input
  clipping and against the same MPC solved by OSQP.
- :func:`attitude_recovery`: recovering from a 90 deg roll error at hover (N = 15).
- :func:`obstacle_avoidance`: hover while a ball on a swinging stick passes through
  the hover point; the ball is re-linearized into one halfspace per knot point at
  every step, plus the plane ``x <= 0``; MPC at 100 Hz with N = 20.
"""

import numpy as np

from ..models import crazyflie as cf
from . import quadrotor as qx

SPEEDS = {"slow": 0.5, "fast": 1.5}

#: Default TinyMPC settings of the experiments. The relative dual tolerance is tighter
#: than the primal one: the dual scale includes the terminal cost gradient
#: ``|Qf x_N + q_N|``, about 1e4 for the 500 Hz hover model (Qf is the LQR cost-to-go),
#: and without polishing ``rel_dua_tol = 1e-4`` then stops ADMM with inputs far from the
#: exact MPC input (with polishing it loses nothing: the settings table of
#: docs/experiments.md, "Solver settings", measured by ``python -m tinympc experiments``).
#: The rho ladder is the 5-value one
#: (1e-2..1e2), the one the experiments' numbers were measured with; with the first
#: adaptive-rho rule the default 7-value ladder fell into a limit cycle on the first
#: figure-eight step (fixed since: one rung per switch with back-off, docs/algorithm.md).
RHO_LADDER = (0.01, 0.1, 1.0, 10.0, 100.0)
TINYMPC_SETTINGS = dict(eps_abs=1e-4, rel_pri_tol=1e-4, rel_dua_tol=1e-6, max_iter=2000,
                        rho_ladder=RHO_LADDER)


def _make(kind, problem, engine, settings=None):
    if kind == "tinympc":
        return qx.TinyMPCController(problem, engine=engine, **(settings or TINYMPC_SETTINGS))
    if kind == "lqr":
        return qx.LQRController(problem)
    if kind == "osqp":
        return qx.OSQPController(problem, eps_abs=1e-4, eps_rel=1e-4)
    raise ValueError(f"controllers: unknown controller {kind!r} (tinympc, lqr, osqp)")


class _Checked:
    """Wrap a TinyMPC controller: also solve each step's QP with OSQP (tight) and record
    the largest difference of the applied inputs."""

    def __init__(self, inner, problem, eps=1e-8):
        self.inner = inner
        self.name = inner.name
        self.problem = inner.problem
        self.reference = qx.OSQPController(problem, eps_abs=eps, eps_rel=eps, max_iter=100000)
        self.max_difference = 0.0

    def __call__(self, x, x_ref):
        du, info = self.inner(x, x_ref)
        du_ref, _ = self.reference(x, x_ref)
        self.max_difference = max(self.max_difference, float(np.max(np.abs(du - du_ref))))
        return du, info

    @property
    def last(self):
        return self.inner.last

    @property
    def solver(self):
        return self.inner.solver

    @property
    def checks(self):
        return self.inner.checks


class MotorAwareController(qx.TinyMPCController):
    """TinyMPC on :func:`~tinympc.models.crazyflie.motor_hover_problem` (first-order motors
    of time constant ``motor_lag`` in the model, 16 states).

    Called like the 12-state controllers, ``(x12, x_ref (H, 12)) -> (du, StepInfo)``: the
    motor states, which no sensor measures, are the controller's own prediction from its
    past commands (the model's motor filter, exact for commands held over a period);
    :meth:`augment` gives the 16-state, the reference's motor deviations are 0.
    """

    name = "TinyMPC, motor lag in model"

    def __init__(self, problem, dt, motor_lag, **settings):
        super().__init__(problem, **settings)
        self.decay = float(np.exp(-dt / motor_lag))
        self.motors = np.zeros(cf.NU)

    def augment(self, x12):
        return np.concatenate([x12, self.motors])

    def __call__(self, x, x_ref):
        x_ref = np.hstack([x_ref, np.zeros((len(x_ref), cf.NU))])
        du, info = super().__call__(self.augment(x), x_ref)
        self.motors = self.decay * self.motors + (1.0 - self.decay) * du
        return du, info


def figure_eight(speed="fast", duration=None, controllers=("tinympc", "lqr", "osqp"),
                 engine="auto", out=None, check_osqp=True, dt=0.002, N=15, settings=None):
    """Figure-eight tracking at 500 Hz with N = 15 and the motor limits.

    Parameters
    ----------
    speed : ``"slow"``, ``"fast"`` or a peak speed in m/s.
    duration : float, optional
        Simulated time in s (default: one period of the figure eight).
    controllers : sequence of ``"tinympc"``, ``"lqr"``, ``"osqp"``.
    engine : TinyMPC engine (``"auto"``, ``"c"``, ``"numpy"``).
    out : folder for the PNG plot, optional.
    check_osqp : bool
        Also solve every TinyMPC step's QP with OSQP at eps 1e-8 and report the
        largest input difference (``max_du_vs_osqp``).

    Returns
    -------
    rows : list of dict (metrics per controller), results : list of ClosedLoopResult,
    files : list of str.
    """
    peak = SPEEDS.get(speed, speed) if isinstance(speed, str) else float(speed)
    if isinstance(peak, str):
        raise ValueError(f"speed: must be 'slow', 'fast' or a number, got {speed!r}")
    ref = qx.FigureEight.with_peak_speed(peak)
    duration = ref.period if duration is None else float(duration)
    x0 = cf.hover_state(ref.center)
    rows, results = [], []
    for kind in controllers:
        ctrl = _make(kind, cf.hover_problem(dt, N), engine, settings)
        if kind == "tinympc" and check_osqp:
            ctrl = _Checked(ctrl, cf.hover_problem(dt, N))
        res = qx.simulate(ctrl, x0, ref, duration, dt)
        row = qx.tracking_metrics(res)
        row["rmse_after_1s_m"] = qx.tracking_metrics(res, skip=min(1.0, duration / 2))["rmse_m"]
        if isinstance(ctrl, _Checked):
            row["max_du_vs_osqp"] = ctrl.max_difference
        if kind == "tinympc":
            row.update(qx.solver_metrics(ctrl.checks))
        rows.append(row)
        results.append(res)
    files = []
    if out:
        label = speed if isinstance(speed, str) else f"{peak:g}mps"
        files.append(qx_plots().plot_tracking(
            results, f"Figure eight, {label} ({peak:g} m/s peak): 500 Hz, N = {N}, "
                     "start at rest", out, f"figure_eight_{label}.png"))
    return rows, results, files


def attitude_recovery(angle_deg=90.0, duration=2.0, controllers=("tinympc", "lqr", "osqp"),
                      engine="auto", out=None, dt=0.002, N=15, settings=None):
    """Recovery from a roll error of ``angle_deg`` at the hover point (1 m height), N = 15.

    Metrics: the largest distance from the hover point (``max_err_m``), the
    lowest height, the final error and the input statistics.
    """
    ref = qx.HoverReference((0.0, 0.0, 1.0))
    q = cf.axis_angle_to_quat([1.0, 0.0, 0.0], np.radians(angle_deg))
    x0 = np.concatenate([ref.position, q, np.zeros(6)])
    rows, results = [], []
    for kind in controllers:
        ctrl = _make(kind, cf.hover_problem(dt, N), engine, settings)
        try:
            res = qx.simulate(ctrl, x0, ref, duration, dt)
        except FloatingPointError as exc:
            rows.append({"controller": ctrl.name, "crashed": str(exc)})
            continue
        row = qx.tracking_metrics(res)
        row["min_height_m"] = float(np.min(res.states[:, 2]))
        row["final_err_m"] = float(np.linalg.norm(res.positions[-1] - ref.position))
        if kind == "tinympc":
            row.update(qx.solver_metrics(ctrl.checks))
        rows.append(row)
        results.append(res)
    files = []
    if out and results:
        files.append(qx_plots().plot_recovery(
            results, f"Recovery from a {angle_deg:g} deg roll error: 500 Hz, N = {N}", out,
            f"attitude_recovery_{angle_deg:g}deg.png"))
    return rows, results, files


#: Geometry of the obstacle experiment.
OBSTACLE = dict(pivot=(-0.12, 0.0, 2.0), length=1.0, amplitude_deg=30.0, period=4.0,
                radius=0.1, drone_radius=0.05, hover=(-0.05, 0.0, 1.0), plane_x=0.0,
                phase=-np.pi / 2)


#: TinyMPC settings of the obstacle experiment: a budget of 100 iterations per step, and
#: the states and inputs scaled by the square roots of the weights (``scaling="cost"``,
#: :mod:`tinympc.scaling`): with one rho on positions weighted 400 and angular rates
#: weighted 0.25, ADMM crawls on these position halfspaces (the same 220 problems: 27 of the
#: feasible ones end at the budget unscaled, 9 scaled; docs/experiments.md, section 3,
#: compares budgets 100 and 1000). Steps that end at the budget unpolished are counted in
#: ``not_solved`` and their first input (the input slack, inside the box) is applied, as
#: on the drone.
OBSTACLE_SETTINGS = dict(TINYMPC_SETTINGS, max_iter=100, scaling="cost")


def obstacle_avoidance(duration=2.2, engine="auto", out=None, dt=0.01, N=20, settings=None,
                       geometry=None):
    """Avoid a ball on a swinging stick while staying at ``x <= 0``; 100 Hz, N = 20.

    The ball (radius 0.1 m) swings in the y-z plane at x = -0.12 m through the hover
    point (-0.05, 0, 1) m; the drone (radius 0.05 m) must keep its centre 0.15 m from
    the ball's centre. At every step the ball's future centres are predicted from
    its current position and velocity (constant velocity) and each knot point gets
    the halfspace tangent to the safety sphere facing the drone's predicted position
    (the previous MPC solution, shifted): :func:`quadrotor.obstacle_halfspaces`.
    The halfspaces of stage 1 are disabled (``x_1 = x0`` is data).
    """
    setup = ObstacleSetup(dt, N, engine, settings, geometry)
    ctrl, hover = setup.controller, setup.hover
    res = qx.simulate(ctrl, cf.hover_state(hover), qx.HoverReference(hover), duration, dt,
                      substeps=5, on_step=setup.on_step)
    row = setup.metrics(res)
    files = []
    if out:
        files.append(qx_plots().plot_obstacle(
            res, setup.ball, setup.safe, setup.plane_x,
            f"Swinging-ball avoidance with the plane x <= {setup.plane_x:g}: 100 Hz, N = {N}",
            out, "obstacle_avoidance.png"))
    return [row], [res], files


class ObstacleSetup:
    """The obstacle experiment's ball, its MPC controller and per-step halfspace update.

    ``on_step(k, t, x12, controller)`` re-linearizes the ball into the controller's
    halfspaces at every step (the hook of :func:`quadrotor.simulate`); ``metrics(res)``
    gives the experiment's row of a closed loop flown with it.
    """

    def __init__(self, dt, N, engine, settings, geometry, motor_lag=None):
        g = dict(OBSTACLE, **(geometry or {}))
        self.ball = qx.SwingingBall(pivot=g["pivot"], length=g["length"],
                                    amplitude=np.radians(g["amplitude_deg"]),
                                    period=g["period"], phase=g["phase"], radius=g["radius"],
                                    plane="yz")
        self.safe = g["radius"] + g["drone_radius"]
        self.hover = np.asarray(g["hover"], dtype=float)
        self.plane_x = g["plane_x"]
        self.N, self.steps = N, np.arange(N) * dt
        settings = settings or OBSTACLE_SETTINGS
        if motor_lag is None:
            self.n = cf.NX
            prob = cf.hover_problem(dt, N)
            prob.set_constraints(x_halfspaces=self.halfspaces(0.0, self.hover, None))
            self.controller = _make("tinympc", prob, engine, settings)
        else:
            self.n = cf.NX + cf.NU
            prob = cf.motor_hover_problem(dt, N, motor_lag)
            prob.set_constraints(x_halfspaces=self.halfspaces(0.0, self.hover, None))
            self.controller = MotorAwareController(prob, dt, motor_lag, engine=engine,
                                                   **settings)
        self.reachable = []

    def halfspaces(self, t, position, last):
        ball = self.ball
        centers = ball.center(t)[0] + self.steps[:, None] * ball.velocity(t)[0]
        if last is None:
            predicted = np.tile(position, (self.N, 1))
        else:
            xs = last.x[:, 0:3]
            predicted = np.vstack([position, xs[2:], xs[-1:]])
        G, h = qx.obstacle_halfspaces(predicted, centers, self.safe, self.plane_x)
        if self.n > G.shape[2]:                 # the motor states are not constrained
            G = np.concatenate([G, np.zeros(G.shape[:2] + (self.n - G.shape[2],))], axis=2)
        return G, h

    def on_step(self, k, t, e, controller):
        controller.solver.update(x_halfspaces=self.halfspaces(t, e[0:3], controller.last))
        x0 = controller.augment(e) if hasattr(controller, "augment") else e
        self.reachable.append(stage2_least_violation(controller.solver.problem, x0))

    def metrics(self, res):
        """The row of the closed loop ``res`` flown by :attr:`controller`."""
        row = clearance_metrics(res, self.ball, self.safe, self.plane_x, self.hover)
        ctrl = self.controller
        # the MPC problem's own constraints, by every returned solution (row 0: the sphere's
        # tangent halfspace, row 1: the plane; see quadrotor.obstacle_halfspaces)
        row.update(qx.solver_metrics(ctrl.checks, row_names=("sphere", "plane")))
        # steps whose QP is infeasible already at stage 2 (no input in the box meets a row)
        least = np.array(self.reachable)
        row.update(stage2_infeasible=int(np.sum(np.any(least > 0, axis=1))),
                   stage2_least_violation=float(max(0.0, np.max(least))))
        res.extra.update(checks=ctrl.checks, stage2_least_violation=least)
        return row


def clearance_metrics(res, ball, safe, plane_x, hover):
    """Tracking metrics plus the ball's clearance and the plane's violation of a closed loop."""
    dist = np.linalg.norm(res.positions - ball.center(res.times), axis=1)
    row = qx.tracking_metrics(res)
    row.update(min_clearance_m=float(np.min(dist) - safe),
               penetration_m=float(max(0.0, safe - np.min(dist))),
               plane_violation_m=float(max(0.0, np.max(res.positions[:, 0]) - plane_x)),
               final_err_m=float(np.linalg.norm(res.positions[-1] - hover)))
    res.extra.update(ball=ball, safe_distance=safe, distance=dist)
    return row


def stage2_least_violation(problem, x0):
    """Per halfspace row of stage 2, the least violation any input in the box can reach
    (the halfspace rows of :func:`tinympc.engine.numpy_engine.first_transition_least`:
    exact, a linear function over a box). A positive entry means the step's MPC problem is infeasible, by at
    least that much (the solver then says ``primal_infeasible``); ``-inf`` for unused rows.
    """
    from ..engine.numpy_engine import first_transition_least
    return first_transition_least(problem, x0)[2 * problem.n:]


def qx_plots():
    from . import plots
    return plots


#: Columns of the solver's own account, per experiment: steps, verified polishes, steps
#: that used the whole iteration budget, the largest violation of the MPC problem's
#: constraints by the returned solutions (inputs; for the obstacle the predicted states'
#: sphere and plane halfspaces).
SOLVER_COLUMNS = ["not_solved", "steps", "polished", "at_budget", "mpc_u_violation"]
TRACKING_COLUMNS = ["controller", "rmse_m", "rmse_after_1s_m", "max_err_m", "max_tilt_deg",
                    "max_speed_mps", "u_violation", "saturated_pct", "iters_mean", "iters_max",
                    "solve_ms_mean", "max_du_vs_osqp"] + SOLVER_COLUMNS
RECOVERY_COLUMNS = ["controller", "max_err_m", "min_height_m", "final_err_m", "max_tilt_deg",
                    "u_violation", "saturated_pct", "iters_mean", "iters_max",
                    "solve_ms_mean"] + SOLVER_COLUMNS
OBSTACLE_COLUMNS = ["controller", "min_clearance_m", "penetration_m", "plane_violation_m",
                    "final_err_m", "u_violation", "iters_mean", "iters_max", "solve_ms_mean",
                    "not_solved", "infeasible", "steps", "polished", "at_budget",
                    "at_budget_polished", "mpc_u_violation", "mpc_sphere_violation",
                    "mpc_plane_violation", "stage2_infeasible", "stage2_least_violation"]
