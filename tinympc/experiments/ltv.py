"""LTV MPC on the Crazyflie: the figure eight with the model linearized along the reference.

The hover MPC (:func:`tinympc.models.crazyflie.hover_problem`) uses one linearization, at
hover, for every stage. At high speed the reference tilts the quadrotor by tens of degrees
and the hover model's errors grow (the thrust direction, the Rodrigues parameters'
nonlinearity). The LTV MPC here linearizes the 12-state RK4 step along the reference:

    x_{k+1} ~ A_k x_k + B_k du_k + f_k   at (x_ref(t_k), u_ref(t_k)),

with ``A_k, B_k`` the central-difference Jacobians of the RK4 step (in the 12-state
``[p, phi, v, w]`` form of :func:`~tinympc.models.crazyflie.to_error_state`; at every 5th
point, held in between),
``f_k = F(x_ref_k, u_ref_k) - A_k x_ref_k - B_k du_ref_k`` and ``u_ref`` the motor commands
of the reference's thrust (``m |a + g e_z|``, no torque). The linearizations are computed
once on the reference's time grid; at every step the controller passes the window's
``A_k, B_k, f_k`` and references to ``solver.update`` (the shift of an LTV problem is the
user's: the data move with the window) and solves. Same weights, horizon, motor limits,
terminal weight (the hover LQR cost-to-go) and settings as the hover MPC.
"""

import time

import numpy as np

from ..models import crazyflie as cf
from ..problem import MPCProblem
from ..solver import TinyMPC
from . import quadrotor as qx
from .crazyflie import SPEEDS, TINYMPC_SETTINGS, qx_plots


def _step12(e, u, dt, params=None):
    """The RK4 step of the 12-state form: ``F(e, u)``."""
    return cf.to_error_state(cf.rk4_step(cf.from_error_state(e), u, dt, params))


def reference_inputs(reference, times, params=None):
    """Motor commands (len(times), 4) giving the reference's thrust ``m |a + g e_z|``."""
    p = cf._params(params)
    _, _, acc, _ = reference.derivatives(times)
    thrust = p.mass * np.linalg.norm(acc + np.array([0.0, 0.0, p.gravity]), axis=1)
    M = cf.mixer(p)
    wrench = np.column_stack([thrust, np.zeros((len(times), 3))])
    return np.linalg.solve(M, wrench.T).T


def jacobians(e, u, dt, params=None, eps=1e-6):
    """Central-difference Jacobians ``(A, B)`` of the 12-state RK4 step at ``(e, u)``."""
    n, m = len(e), len(u)
    A, B = np.empty((n, n)), np.empty((n, m))
    for i in range(n):
        d = np.zeros(n)
        d[i] = eps
        A[:, i] = (_step12(e + d, u, dt, params) - _step12(e - d, u, dt, params)) / (2 * eps)
    for i in range(m):
        d = np.zeros(m)
        d[i] = eps
        B[:, i] = (_step12(e, u + d, dt, params) - _step12(e, u - d, dt, params)) / (2 * eps)
    return A, B


def linearize_along(reference, times, dt, params=None, every=1):
    """``(A, B, f, du_ref)`` at every time: the RK4 step's Jacobians at the reference point
    (computed at every ``every``-th time and held in between: the reference moves little in a
    few 2 ms periods), the affine term ``f_k`` (exact at every time: the linear model passes
    through the reference step) and the reference input ``du_ref = u_ref - u_hover``."""
    x_ref = reference.state_reference(times, params)
    u_ref = reference_inputs(reference, times, params)
    uh = cf.hover_input(params)
    K, n, m = len(times), cf.NX, cf.NU
    A, B, f = np.empty((K, n, n)), np.empty((K, n, m)), np.empty((K, n))
    for k in range(K):
        if k % every == 0:
            Ak, Bk = jacobians(x_ref[k], u_ref[k], dt, params)
        A[k], B[k] = Ak, Bk
        f[k] = _step12(x_ref[k], u_ref[k], dt, params) - Ak @ x_ref[k] - Bk @ (u_ref[k] - uh)
    return A, B, f, u_ref - uh


class LTVController:
    """TinyMPC on the model linearized along the reference (one window per step)."""

    name = "TinyMPC LTV"

    def __init__(self, A, B, f, du_ref, N, Qf, engine="auto", settings=None):
        self.A, self.B, self.f, self.du_ref, self.N = A, B, f, du_ref, N
        Q, R = cf.hover_cost()
        lo, hi = cf.delta_input_limits()
        w = slice(0, N - 1)
        self.problem = MPCProblem(A[w], B[w], Q, R, N, Qf=Qf, f=f[w], u_min=lo, u_max=hi)
        self.solver = TinyMPC(self.problem, engine=engine, **(settings or TINYMPC_SETTINGS))
        self.k = 0
        self.last = None
        self.checks = []
        self.update_times = []

    def __call__(self, x, x_ref):
        k, N = self.k, self.N
        w = slice(k, k + N - 1)
        start = time.perf_counter()
        self.solver.update(A=self.A[w], B=self.B[w], f=self.f[w], x_ref=x_ref,
                           u_ref=self.du_ref[w])
        self.update_times.append(time.perf_counter() - start)
        sol = self.solver.solve(x)
        self.k += 1
        self.last = sol
        self.checks.append(qx.solution_checks(sol, self.solver.problem,
                                              self.solver.settings.max_iter))
        return sol.u[0].copy(), qx.StepInfo(sol.iterations, sol.solve_time, sol.status)


#: Jacobians at every JACOBIAN_EVERY-th reference point (10 ms at 500 Hz), held in between.
JACOBIAN_EVERY = 5


def figure_eight_ltv(speed="fast", duration=None, engine="auto", out=None, dt=0.002, N=15,
                     every=JACOBIAN_EVERY, start="rest"):
    """The figure eight with the hover-LTI MPC and the LTV MPC (same QP settings).

    Returns ``(rows, results, files)`` as :func:`tinympc.experiments.crazyflie.figure_eight`;
    the LTV row also has ``update_ms_mean`` (the window's ``update``, caches of every rho).
    ``start``: ``"rest"`` (hover at rest at the figure's centre, as the other experiments:
    the reference already moves at its peak speed there) or ``"reference"`` (on the
    reference, moving with it: the tracking alone).
    """
    if start not in ("rest", "reference"):
        raise ValueError(f"start: must be 'rest' or 'reference', got {start!r}")
    peak = SPEEDS.get(speed, speed) if isinstance(speed, str) else float(speed)
    if isinstance(peak, str):
        raise ValueError(f"speed: must be 'slow', 'fast' or a number, got {speed!r}")
    ref = qx.FigureEight.with_peak_speed(peak)
    duration = ref.period if duration is None else float(duration)
    steps = int(round(duration / dt))
    x0 = (cf.hover_state(ref.center) if start == "rest"
          else cf.from_error_state(ref.state_reference(0.0)[0]))
    hover = cf.hover_problem(dt, N)
    A, B, f, du_ref = linearize_along(ref, dt * np.arange(steps + N), dt, every=every)
    controllers = [qx.TinyMPCController(hover, engine=engine, **TINYMPC_SETTINGS),
                   LTVController(A, B, f, du_ref, N, hover.Qf, engine=engine)]
    controllers[0].name = "TinyMPC hover LTI"
    rows, results = [], []
    for ctrl in controllers:
        res = qx.simulate(ctrl, x0, ref, duration, dt)
        row = qx.tracking_metrics(res)
        row["rmse_after_1s_m"] = qx.tracking_metrics(res, skip=min(1.0, duration / 2))["rmse_m"]
        row.update(qx.solver_metrics(ctrl.checks))
        if isinstance(ctrl, LTVController):
            row["update_ms_mean"] = 1e3 * float(np.mean(ctrl.update_times))
        rows.append(row)
        results.append(res)
    files = []
    if out:
        label = speed if isinstance(speed, str) else f"{peak:g}mps"
        files.append(qx_plots().plot_tracking(
            results, f"Figure eight, {peak:g} m/s peak: hover LTI vs LTV MPC, 500 Hz, N = {N}",
            out, f"figure_eight_ltv_{label}.png"))
    return rows, results, files


#: Peak speeds of the demo and of docs/ltv.md (m/s): the fast figure eight, and 2.5 m/s,
#: where the hover model's tracking degrades (its RMSE grows about eightfold).
DEMO_SPEEDS = (1.5, 2.5)

#: The columns of the demo's table.
LTV_COLUMNS = ("controller", "rmse_m", "rmse_after_1s_m", "max_err_m", "max_tilt_deg",
               "iters_mean", "iters_max", "solve_ms_mean", "update_ms_mean", "not_solved",
               "polished", "mpc_u_violation")
