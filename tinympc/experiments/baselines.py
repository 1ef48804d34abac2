"""The paper's three experiments against the firmware's controllers, on the harder plant.

The TinyMPC paper (Sec. V) flies TinyMPC against the Crazyflie firmware's controllers,
which clip their motor commands. Here the same comparison runs in simulation on
:class:`tinympc.models.plant.Plant` (motor lag, delay, mass/inertia mismatch, noisy
100 Hz estimates; :data:`tinympc.models.plant.HARDER`), every controller seeing the same
plant and the same noise (same seed):

- ``tinympc``: the MPC of :mod:`tinympc.experiments.crazyflie` (its setup and settings)
  on the nominal model's hover linearization, fed the state estimate;
- ``tinympc-motors``: the same with the plant's first-order motor lag in its model
  (:class:`tinympc.experiments.crazyflie.MotorAwareController`, 16 states);
- ``osqp``: the same QP solved by OSQP; ``lqr``: LQR with the commands clipped;
- ``pid``, ``mellinger``, ``brescianini``: :mod:`tinympc.experiments.firmware` (mixing
  and capping of the firmware's power distribution).

Every controller's motor command *before* clipping is logged (``commands``), and what
reaches the motors after the firmware's cap (``applied``). A run **crashes** when the
drone hits the ground (z <= 0; the experiments fly at 1 m) or gets more than
:data:`LOST_DISTANCE` from its reference; the metrics are then those up to the crash.

Functions return ``(rows, results, files)`` like :mod:`tinympc.experiments.crazyflie`.
"""

import numpy as np

from ..models import crazyflie as cf
from ..models.plant import HARDER, Plant
from . import crazyflie as ex
from . import firmware as fw
from . import quadrotor as qx

#: Distance from the reference (m) counted as a crash (the flight arena's size).
LOST_DISTANCE = 1.0
#: The controllers of the comparison, in table order.
CONTROLLERS = ("tinympc", "tinympc-motors", "osqp", "lqr", "pid", "mellinger", "brescianini")
#: The motor time constant assumed by ``tinympc-motors`` (TinyMPC with the motor lag in its
#: model): the harder plant's.
MODEL_MOTOR_LAG = HARDER.motor_time_constant


def setpoint(reference, t):
    """The firmware setpoint (position, velocity, acceleration, yaw 0) of ``reference``."""
    if hasattr(reference, "derivatives"):
        pos, vel, acc, _ = reference.derivatives(t)
        return fw.Setpoint(pos[0], vel[0], acc[0])
    return fw.Setpoint(reference.position)


class MPCOnboard:
    """A controller of :mod:`quadrotor` (TinyMPC, OSQP, LQR) on the estimate.

    Its 12-state is the estimate's, its reference the next ``N`` points of the reference,
    its command ``u_hover + du``; the motors get it clipped to [0, 1] (the firmware's
    force mode, then its cap, which leaves commands in [0, 1] unchanged). For LQR +
    clipping the logged command is its demand before clipping.
    """

    def __init__(self, inner, dt):
        self.inner, self.dt = inner, dt
        self.name = inner.name
        self.uh = cf.hover_input()
        self.horizon = inner.problem.N

    def __call__(self, est, t, reference):
        x_ref = reference.state_reference(t + self.dt * np.arange(self.horizon))
        du, info = self.inner(cf.to_error_state(est), x_ref)
        u = self.uh + getattr(self.inner, "demand", du)
        return u, fw.cap(np.clip(u, 0.0, 1.0) * fw.PWM_MAX) / fw.PWM_MAX, info

    def __getattr__(self, name):          # solver, last, checks, problem of the MPC
        return getattr(self.inner, name)


class FirmwareOnboard:
    """A controller of :mod:`firmware` fed the estimate and the reference's setpoint."""

    def __init__(self, inner):
        self.inner = inner
        self.name = inner.name

    def __call__(self, est, t, reference):
        uncapped, capped = self.inner(est, setpoint(reference, t))
        return uncapped, capped, qx.StepInfo()


def make(kind, dt=0.002, N=15, engine="auto", settings=None):
    """The controller ``kind`` (one of :data:`CONTROLLERS`) for the flight loop."""
    if kind == "pid":
        return FirmwareOnboard(fw.CascadedPID(dt))
    if kind == "mellinger":
        return FirmwareOnboard(fw.Mellinger(dt))
    if kind == "brescianini":
        return FirmwareOnboard(fw.Brescianini(dt))
    if kind in ("tinympc", "lqr", "osqp"):
        return MPCOnboard(ex._make(kind, cf.hover_problem(dt, N), engine, settings), dt)
    if kind == "tinympc-motors":
        inner = ex.MotorAwareController(cf.motor_hover_problem(dt, N, MODEL_MOTOR_LAG), dt,
                                        MODEL_MOTOR_LAG, engine=engine,
                                        **(settings or ex.TINYMPC_SETTINGS))
        return MPCOnboard(inner, dt)
    names = ", ".join(CONTROLLERS)
    raise ValueError(f"controllers: unknown controller {kind!r} (choose from {names})")


def _safe_error_state(x):
    try:
        return cf.to_error_state(x)
    except ValueError:                     # exactly upside down: no Rodrigues parameters
        return np.full(cf.NX, np.nan)


def fly(controller, x0, reference, duration, dt, conditions=HARDER, seed=0, on_step=None):
    """Fly ``controller`` on :class:`~tinympc.models.plant.Plant` for ``duration`` s.

    ``controller(estimate (13,), t, reference) -> (command, applied, StepInfo)`` is called
    every ``dt`` s with the plant's estimate; ``on_step(k, t, estimate12, controller)``
    before it. Returns a :class:`~tinympc.experiments.quadrotor.ClosedLoopResult` of the
    *true* states, ending at a crash if there is one; ``extra`` holds ``crash`` (None or
    ``(time, reason)``), ``estimates`` (K+1, 13) and ``motors`` (K+1, 4), the thrust
    fractions the rigid body saw.
    """
    plant = Plant(x0, conditions, seed)
    steps = int(round(duration / dt))
    times = np.arange(steps + 1) * dt
    refs = reference.state_reference(times)
    states, estimates = [plant.x.copy()], []
    motors = [plant.motors.copy()]
    commands, applied, iters, stimes, statuses = [], [], [], [], []
    crash = None
    for k in range(steps):
        t = times[k]
        est = plant.estimate()
        estimates.append(est)
        if on_step is not None:
            on_step(k, t, cf.to_error_state(est), controller)
        u, u_applied, info = controller(est, t, reference)
        commands.append(u)
        applied.append(u_applied)
        iters.append(info.iterations)
        stimes.append(info.solve_time)
        statuses.append(info.status)
        x = plant.step(u_applied, dt)
        states.append(x.copy())
        motors.append(plant.motors.copy())
        crash = _crash(x, refs[k + 1], times[k + 1])
        if crash is not None:
            break
    K = len(commands)
    states = np.array(states)
    res = qx.ClosedLoopResult(controller.name, dt, times[:K + 1], states,
                              np.array([_safe_error_state(x) for x in states]), refs[:K + 1],
                              np.array(commands), np.array(applied),
                              np.array(iters, dtype=int), np.array(stimes), statuses)
    res.extra.update(crash=crash, estimates=np.array(estimates), motors=np.array(motors))
    return res


def _crash(x, ref, t):
    if not np.all(np.isfinite(x)):
        return (t, "diverged")
    if x[2] <= 0.0:
        return (t, "hit the ground")
    if np.linalg.norm(x[0:3] - ref[0:3]) > LOST_DISTANCE:
        return (t, f"lost, {LOST_DISTANCE:g} m off")
    return None


# ------------------------------------------------------------------ metrics
#: A command counts as outside [0, 1] when it is out by more than this (1e-3 of full scale,
#: 66 counts: above the solvers' tolerances, e.g. OSQP's 1e-4).
OUTSIDE_TOLERANCE = 1e-3


def outside_fraction(commands, tol=OUTSIDE_TOLERANCE):
    """Fraction of steps where some motor command lies outside [0, 1] by more than ``tol``."""
    return float(np.mean(np.any((commands > 1.0 + tol) | (commands < -tol), axis=1)))


def flight_metrics(res):
    """The paper's terms: max position error, crash, pre-clip input violations, iterations.

    ``crash``: ``"no"`` or ``"<time> s, <reason>"``; ``max_err_m`` and ``rmse_m`` up to
    the end or the crash; ``u_violation``: the largest excess of a pre-clip command over
    [0, 1]; ``outside_pct``: steps with a pre-clip command outside [0, 1];
    ``iters_max_warm``: the most iterations of a step after the first.
    """
    row = qx.tracking_metrics(res)
    crash = res.extra.get("crash")
    row["crash"] = "no" if crash is None else f"{crash[0]:.2f} s, {crash[1]}"
    row["crashed_bool"] = crash is not None
    row["outside_pct"] = 100.0 * outside_fraction(res.commands)
    row["iters_max_warm"] = int(np.max(res.iterations[1:])) if len(res.iterations) > 1 else 0
    row["min_height_m"] = float(np.min(res.states[:, 2]))
    if not np.any(res.iterations):         # no solver (LQR, the firmware's): no solver columns
        for key in ("iters_mean", "iters_max", "iters_max_warm", "solve_ms_mean",
                    "solve_ms_max", "not_solved"):
            row.pop(key)
    return row


def _run(kinds, x0, reference, duration, conditions, seed, engine, dt, N, settings):
    rows, results = [], []
    for kind in kinds:
        ctrl = make(kind, dt, N, engine, settings)
        res = fly(ctrl, x0, reference, duration, dt, conditions, seed)
        row = flight_metrics(res)
        if kind.startswith("tinympc"):
            row.update(qx.solver_metrics(ctrl.checks))
        rows.append(row)
        results.append(res)
    return rows, results


# -------------------------------------------------------------- experiments
def figure_eight(speed="fast", duration=None, controllers=CONTROLLERS, conditions=HARDER,
                 seed=0, engine="auto", out=None, dt=0.002, N=15, settings=None):
    """The figure eight (fast: 1.5 m/s peak, about 20 deg) from hover at its centre, 500 Hz."""
    peak = ex.SPEEDS[speed] if isinstance(speed, str) else float(speed)
    ref = qx.FigureEight.with_peak_speed(peak)
    duration = ref.period if duration is None else float(duration)
    rows, results = _run(controllers, cf.hover_state(ref.center), ref, duration, conditions,
                         seed, engine, dt, N, settings)
    files = []
    if out:
        files.append(_plots().plot_flights(
            results, f"Figure eight, {peak:g} m/s peak, harder plant: TinyMPC (500 Hz, N = {N}) "
                     "vs the firmware's controllers", out,
            f"baselines_figure_eight_{speed}.png", top_view=True))
    return rows, results, files


def attitude_recovery(angle_deg=90.0, duration=2.0, controllers=CONTROLLERS, conditions=HARDER,
                      seed=0, engine="auto", out=None, dt=0.002, N=15, settings=None):
    """Recovery from a roll error of ``angle_deg`` at the hover point (1 m), 500 Hz."""
    ref = qx.HoverReference((0.0, 0.0, 1.0))
    q = cf.axis_angle_to_quat([1.0, 0.0, 0.0], np.radians(angle_deg))
    x0 = np.concatenate([ref.position, q, np.zeros(6)])
    rows, results = _run(controllers, x0, ref, duration, conditions, seed, engine, dt, N,
                         settings)
    files = []
    if out:
        files.append(_plots().plot_flights(
            results, f"Recovery from a {angle_deg:g} deg roll error, harder plant: TinyMPC "
                     f"(500 Hz, N = {N}) vs the firmware's controllers", out,
            f"baselines_attitude_recovery_{angle_deg:g}deg.png", top_view=False))
    return rows, results, files


def obstacle(duration=2.2, controllers=("tinympc", "tinympc-motors", "pid", "mellinger",
                                        "brescianini"),
             conditions=HARDER,
             seed=0, engine="auto", out=None, settings=None, geometry=None):
    """The swinging ball and the plane x <= 0 (:func:`crazyflie.obstacle_avoidance`).

    TinyMPC at 100 Hz, N = 20, with the per-step halfspaces; the firmware's controllers
    (500 Hz) hold the hover point: they know nothing of the ball or the plane.
    """
    rows, results = [], []
    for kind in controllers:
        if kind in ("tinympc", "tinympc-motors"):
            dt = 0.01
            setup = ex.ObstacleSetup(dt, 20, engine, settings, geometry,
                                     motor_lag=MODEL_MOTOR_LAG if kind != "tinympc" else None)
            ctrl, hook = MPCOnboard(setup.controller, dt), setup.on_step
        else:
            dt = 0.002
            setup = ex.ObstacleSetup(0.01, 20, engine, settings, geometry)
            ctrl, hook = make(kind, dt), None
        res = fly(ctrl, cf.hover_state(setup.hover), qx.HoverReference(setup.hover), duration,
                  dt, conditions, seed, on_step=hook)
        row = flight_metrics(res)
        if kind in ("tinympc", "tinympc-motors"):
            more = setup.metrics(res)
        else:
            more = ex.clearance_metrics(res, setup.ball, setup.safe, setup.plane_x, setup.hover)
        tracking = qx.tracking_metrics(res)
        row.update({k: v for k, v in more.items() if k not in tracking})
        rows.append(row)
        results.append(res)
    files = []
    for kind, res in zip(controllers, results):
        if out and kind.startswith("tinympc"):
            files.append(_plots().plot_obstacle(
                res, setup.ball, setup.safe, setup.plane_x,
                f"Swinging-ball avoidance with the plane x <= 0, harder plant: {res.name}, "
                "100 Hz, N = 20", out, f"baselines_obstacle_{kind}.png"))
    return rows, results, files


def _plots():
    from . import plots
    return plots


#: Table columns (keys of :data:`tinympc.experiments.quadrotor.COLUMNS`).
FLIGHT_COLUMNS = ["controller", "crash", "max_err_m", "rmse_m", "u_violation", "outside_pct",
                  "saturated_pct", "iters_mean", "iters_max", "iters_max_warm",
                  "solve_ms_mean", "not_solved", "polished"]
OBSTACLE_COLUMNS = ["controller", "crash", "min_clearance_m", "penetration_m",
                    "plane_violation_m", "max_err_m", "u_violation", "outside_pct",
                    "iters_mean", "iters_max", "not_solved", "polished", "at_budget"]
