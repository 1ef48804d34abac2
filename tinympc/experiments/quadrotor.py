"""Closed-loop simulation of the Crazyflie: references, controllers, the loop, metrics.

The plant is the nonlinear model of :mod:`tinympc.models.crazyflie` (13-state,
quaternion attitude, RK4), the motors saturate at [0, 1]. Controllers work on the
12-state error model ``[p, phi, v, w]`` and return the motor-command deviation
``du = u - u_hover``:

- :class:`TinyMPCController`: the linear MPC of :func:`~tinympc.models.crazyflie.hover_problem`
  solved by :class:`tinympc.TinyMPC` (warm-started, one solve per step);
- :class:`OSQPController`: the *same* QP (built by :func:`tinympc.to_qp`) solved by
  OSQP, with its linear cost and the ``x_1 = x0`` rows updated every step;
- :class:`LQRController`: infinite-horizon LQR on the same (A, B, Q, R) with the
  command clipped to the motor limits (a stand-in for the firmware's reactive
  controllers).
"""

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from ..models import crazyflie as cf
from ..qp import to_qp
from ..solver import TinyMPC


# ------------------------------------------------------------------ references
class FigureEight:
    """Horizontal figure eight (Lissajous 1:2) at constant height, with its derivatives.

    ``p(t) = c + (a sin(w t), b sin(2 w t), 0)`` with ``w = 2 pi / period``. The peak
    speed is ``w sqrt(a^2 + 4 b^2)``, reached at the centre crossing.
    """

    def __init__(self, period, a=0.7, b=0.35, center=(0.0, 0.0, 1.0)):
        self.period = float(period)
        self.a, self.b = float(a), float(b)
        self.center = np.asarray(center, dtype=float)
        self.omega = 2 * np.pi / self.period

    @classmethod
    def with_peak_speed(cls, speed, a=0.7, b=0.35, center=(0.0, 0.0, 1.0)):
        """The figure eight whose peak speed is ``speed`` (m/s)."""
        omega = speed / np.hypot(a, 2 * b)
        return cls(2 * np.pi / omega, a, b, center)

    @property
    def peak_speed(self):
        return self.omega * np.hypot(self.a, 2 * self.b)

    def derivatives(self, t):
        """Position, velocity, acceleration and jerk at times ``t`` (each (len(t), 3))."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        w, a, b = self.omega, self.a, self.b
        s1, c1 = np.sin(w * t), np.cos(w * t)
        s2, c2 = np.sin(2 * w * t), np.cos(2 * w * t)
        z = np.zeros_like(t)
        pos = np.column_stack([a * s1, b * s2, z]) + self.center
        vel = np.column_stack([a * w * c1, 2 * b * w * c2, z])
        acc = np.column_stack([-a * w**2 * s1, -4 * b * w**2 * s2, z])
        jerk = np.column_stack([-a * w**3 * c1, -8 * b * w**3 * c2, z])
        return pos, vel, acc, jerk

    def state_reference(self, t, params=None):
        """12-state references ``[p, phi, v, w]`` (len(t), 12) with attitude feedforward.

        The hover model's ``dv = 2 g (phi_y, -phi_x, 0)`` gives the attitude that
        produces the reference acceleration, ``phi = (-a_y, a_x, 0) / (2 g)``, and
        ``w = 2 dphi/dt = (-j_y, j_x, 0) / g``.
        """
        g = (cf.DEFAULT_PARAMETERS if params is None else params).gravity
        pos, vel, acc, jerk = self.derivatives(t)
        phi = np.column_stack([-acc[:, 1], acc[:, 0], np.zeros(len(pos))]) / (2 * g)
        om = np.column_stack([-jerk[:, 1], jerk[:, 0], np.zeros(len(pos))]) / g
        return np.hstack([pos, phi, vel, om])


class HoverReference:
    """Hold a fixed position (12-state reference: position, everything else zero)."""

    def __init__(self, position=(0.0, 0.0, 1.0)):
        self.position = np.asarray(position, dtype=float)

    def state_reference(self, t, params=None):
        t = np.atleast_1d(t)
        ref = np.zeros((len(t), cf.NX))
        ref[:, 0:3] = self.position
        return ref


# ----------------------------------------------------------------- controllers
@dataclass
class StepInfo:
    """What a controller reports for one step."""
    iterations: int = 0
    solve_time: float = 0.0
    status: str = "solved"


class LQRController:
    """Infinite-horizon LQR ``du = -K (x - x_ref)`` clipped to the motor limits."""

    name = "LQR + clipping"

    def __init__(self, problem):
        self.problem = problem
        P = scipy.linalg.solve_discrete_are(problem.A, problem.B, problem.Q, problem.R)
        B = problem.B
        self.K = np.linalg.solve(problem.R + B.T @ P @ B, B.T @ P @ problem.A)
        self.lo, self.hi = problem.u_sets.lower[0], problem.u_sets.upper[0]

    def __call__(self, x, x_ref):
        start = time.perf_counter()
        du = -self.K @ (x - x_ref[0])
        self.demand = du          # the unclipped command, before saturation
        return np.clip(du, self.lo, self.hi), StepInfo(solve_time=time.perf_counter() - start)


def solution_checks(sol, problem, max_iter):
    """What one returned :class:`~tinympc.Solution` does with its MPC problem's constraints.

    ``problem`` is the problem as it was at the solve (its constraint sets are replaced,
    never mutated, by ``update``). Returns a dict: ``polished`` (bool), ``at_budget``
    (the solve used all ``max_iter`` iterations), ``status``, ``u_violation`` (largest
    violation of the input sets by ``sol.u``, every stage), ``x_violation`` (of the state
    sets by the predicted states ``sol.x[1:]``; stage 1 is ``x0``, data) and
    ``x_row_violation`` (p,): per halfspace row, the largest ``G_k,i x_k - h_k,i`` over
    the stages k >= 2 where the row is used (``-inf`` where it never is; may be negative).
    """
    us, xs = problem.u_sets, problem.x_sets
    u_viol = max((us.violation(k, sol.u[k]) for k in range(us.stages)), default=0.0)
    x_viol = max((xs.violation(k, sol.x[k]) for k in range(1, xs.stages)), default=0.0)
    G, h = (a[1:] for a in xs.halfspaces)          # the rows as stated
    rows = np.full(G.shape[1], -np.inf)
    if G.shape[1]:
        slack = np.einsum("kpn,kn->kp", G, sol.x[1:]) - h
        slack[~np.isfinite(h)] = -np.inf
        rows = np.max(slack, axis=0)
    return dict(polished=bool(sol.polished), at_budget=bool(sol.iterations >= max_iter),
                status=sol.status, u_violation=float(u_viol), x_violation=float(x_viol),
                x_row_violation=rows)


def solver_metrics(checks, row_names=()):
    """Metrics of a closed loop's :func:`solution_checks` (one per step).

    ``steps``, ``polished`` and ``at_budget`` (counts), ``at_budget_polished`` (steps
    that used the whole budget and were then polished), ``infeasible`` (status
    ``primal_infeasible``), ``mpc_u_violation`` and ``mpc_x_violation`` (the largest
    over the steps), and for each ``name`` of ``row_names`` (the halfspace rows in
    order) ``mpc_<name>_violation`` (largest violation of that row, 0 when met).
    """
    out = dict(steps=len(checks),
               polished=int(sum(c["polished"] for c in checks)),
               at_budget=int(sum(c["at_budget"] for c in checks)),
               at_budget_polished=int(sum(c["at_budget"] and c["polished"] for c in checks)),
               infeasible=int(sum(c["status"] == "primal_infeasible" for c in checks)),
               mpc_u_violation=max((c["u_violation"] for c in checks), default=0.0),
               mpc_x_violation=max((c["x_violation"] for c in checks), default=0.0))
    for i, name in enumerate(row_names):
        worst = max((float(c["x_row_violation"][i]) for c in checks), default=0.0)
        out[f"mpc_{name}_violation"] = max(0.0, worst)
    return out


class TinyMPCController:
    """The hover MPC solved by :class:`tinympc.TinyMPC`; ``x_ref`` is set every step.

    ``checks`` collects :func:`solution_checks` of every returned solution.
    """

    name = "TinyMPC"

    def __init__(self, problem, **settings):
        self.problem = problem
        self.solver = TinyMPC(problem, **settings)
        self.last = None
        self.checks = []

    def __call__(self, x, x_ref):
        self.solver.update(x_ref=x_ref)
        sol = self.solver.solve(x)
        self.last = sol
        self.checks.append(solution_checks(sol, self.solver.problem,
                                           self.solver.settings.max_iter))
        return sol.u[0].copy(), StepInfo(sol.iterations, sol.solve_time, sol.status)


class OSQPController:
    """The same MPC QP solved by OSQP (data from :func:`tinympc.to_qp`).

    The constraint matrix ``[E; G; I]`` (dynamics, halfspaces, bounds) is built once;
    every step updates the linear cost (the references) and the ``x_1 = x0`` rows,
    and OSQP warm-starts from its previous solution. Changing the halfspaces is
    supported through :meth:`set_halfspaces` (a new OSQP setup).
    """

    name = "OSQP"

    def __init__(self, problem, eps_abs=1e-4, eps_rel=1e-4, max_iter=4000, **osqp_settings):
        self.problem = problem
        self.settings = dict(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, verbose=False,
                             polish=False, warm_start=True, **osqp_settings)
        self._setup(np.zeros(problem.n))

    def _setup(self, x0):
        import osqp

        qp = to_qp(self.problem, x0)
        self.qp = qp
        nv = qp.P.shape[0]
        finite = np.isfinite(qp.lb) | np.isfinite(qp.ub)
        self.bound_rows = np.flatnonzero(finite)
        Ib = sp.eye(nv, format="csc")[self.bound_rows]
        self.A = sp.vstack([qp.A, qp.G, Ib], format="csc")
        self.l = np.concatenate([qp.b, np.full(qp.G.shape[0], -np.inf), qp.lb[self.bound_rows]])
        self.u = np.concatenate([qp.b, qp.h, qp.ub[self.bound_rows]])
        self.n_eq = qp.A.shape[0]
        self.osqp = osqp.OSQP()
        self.osqp.setup(P=sp.triu(qp.P, format="csc"), q=qp.q, A=self.A, l=self.l, u=self.u,
                        **self.settings)

    def __call__(self, x, x_ref):
        prob = self.problem
        prob.set_references(x_ref=x_ref)
        q_eff, r_eff, _ = prob.linear_terms()
        c = np.empty(self.qp.q.shape)
        c[self.qp.x_index] = q_eff
        c[self.qp.u_index] = r_eff
        n = prob.n
        self.l[:n] = x
        self.u[:n] = x
        self.osqp.update(q=c, l=self.l, u=self.u)
        res = self.osqp.solve()
        self.last = res
        status = "solved" if res.info.status_val in (1, 2) else res.info.status
        if res.x is None or not np.all(np.isfinite(res.x)):
            return np.zeros(prob.m), StepInfo(res.info.iter, res.info.run_time, status)
        _, u = self.qp.split(res.x)
        return u[0].copy(), StepInfo(res.info.iter, res.info.run_time, status)


# -------------------------------------------------------------- closed loop
@dataclass
class ClosedLoopResult:
    """Log of one closed-loop run (``K`` control steps).

    ``states`` (K+1, 13) full plant states, ``errors`` (K+1, 12) their 12-state form,
    ``references`` (K+1, 12), ``commands`` (K, 4) the controller's motor commands
    before saturation, ``applied`` (K, 4) after it, and per-step solver statistics.
    """
    name: str
    dt: float
    times: np.ndarray
    states: np.ndarray
    errors: np.ndarray
    references: np.ndarray
    commands: np.ndarray
    applied: np.ndarray
    iterations: np.ndarray
    solve_times: np.ndarray
    statuses: list
    extra: dict = field(default_factory=dict)

    @property
    def positions(self):
        return self.states[:, 0:3]


def simulate(controller, x0, reference, duration, dt, params=None, substeps=1,
             horizon=None, on_step=None):
    """Run ``controller`` on the nonlinear Crazyflie for ``duration`` s at period ``dt``.

    Parameters
    ----------
    controller : callable ``(x12, x_ref (H, 12)) -> (du, StepInfo)``
    x0 : (13,) initial full state.
    reference : object with ``state_reference(times) -> (len, 12)``.
    horizon : int, optional
        Number of reference points handed to the controller (default: its problem's N).
    on_step : callable ``(k, t, x12, controller)``, optional
        Called before each control step (e.g. to update constraints).
    """
    uh = cf.hover_input(params)
    lo, hi = cf.input_limits()
    H = horizon or controller.problem.N
    steps = int(round(duration / dt))
    times = np.arange(steps + 1) * dt
    states = np.zeros((steps + 1, 13))
    errors = np.zeros((steps + 1, cf.NX))
    refs = reference.state_reference(times, params)
    commands = np.zeros((steps, 4))
    applied = np.zeros((steps, 4))
    iters = np.zeros(steps, dtype=int)
    stimes = np.zeros(steps)
    statuses = []
    x = np.array(x0, dtype=float)
    states[0] = x
    errors[0] = cf.to_error_state(x)
    for k in range(steps):
        t = times[k]
        e = errors[k]
        if on_step is not None:
            on_step(k, t, e, controller)
        x_ref = reference.state_reference(t + dt * np.arange(H), params)
        du, info = controller(e, x_ref)
        commands[k] = uh + du
        applied[k] = np.clip(commands[k], lo, hi)
        iters[k], stimes[k] = info.iterations, info.solve_time
        statuses.append(info.status)
        x = cf.rk4_step(x, applied[k], dt, params, substeps)
        states[k + 1] = x
        errors[k + 1] = cf.to_error_state(x)
        if not np.all(np.isfinite(x)) or np.linalg.norm(x[0:3]) > 1e3:
            raise FloatingPointError(f"{getattr(controller, 'name', 'controller')}: the "
                                     f"simulation diverged at t = {t:.3f} s")
    return ClosedLoopResult(getattr(controller, "name", "controller"), dt, times, states, errors,
                            refs, commands, applied, iters, stimes, statuses)


# ------------------------------------------------------------------ metrics
def input_violation(commands):
    """Largest excess of the motor commands over [0, 1] (0 when within)."""
    return float(max(0.0, np.max(commands - 1.0), np.max(-commands)))


def saturation_fraction(commands, tol=1e-3):
    """Fraction of steps where some motor command is at (within ``tol``) or beyond 0 or 1."""
    return float(np.mean(np.any((commands > 1.0 - tol) | (commands < tol), axis=1)))


def tracking_metrics(res, skip=0.0):
    """Tracking RMSE and max error (m) from time ``skip`` on, plus input and solver statistics."""
    k0 = int(round(skip / res.dt))
    err = np.linalg.norm(res.positions[k0:] - res.references[k0:, 0:3], axis=1)
    tilt = np.array([cf.tilt_angle(q) for q in res.states[:, 3:7]])
    return {
        "controller": res.name,
        "rmse_m": float(np.sqrt(np.mean(err**2))),
        "max_err_m": float(np.max(err)),
        "max_tilt_deg": float(np.degrees(np.max(tilt))),
        "max_speed_mps": float(np.max(np.linalg.norm(res.states[:, 7:10], axis=1))),
        "u_violation": input_violation(res.commands),
        "saturated_pct": 100.0 * saturation_fraction(res.applied),
        "iters_mean": float(np.mean(res.iterations)),
        "iters_max": int(np.max(res.iterations)),
        "solve_ms_mean": 1e3 * float(np.mean(res.solve_times)),
        "solve_ms_max": 1e3 * float(np.max(res.solve_times)),
        "not_solved": int(sum(s != "solved" for s in res.statuses)),
    }


COLUMNS = {
    "controller": ("controller", "{:<28s}"),
    "crash": ("crash", "{:>26s}"),
    "rmse_m": ("RMSE [m]", "{:>9.4f}"),
    "rmse_after_1s_m": ("RMSE t>1s [m]", "{:>13.4f}"),
    "max_err_m": ("max err [m]", "{:>11.4f}"),
    "max_tilt_deg": ("max tilt [deg]", "{:>14.1f}"),
    "max_speed_mps": ("max speed [m/s]", "{:>15.2f}"),
    "u_violation": ("max u viol", "{:>10.1e}"),
    "saturated_pct": ("sat. steps [%]", "{:>14.1f}"),
    "outside_pct": ("steps u outside [%]", "{:>19.1f}"),
    "iters_mean": ("iters mean", "{:>10.1f}"),
    "iters_max": ("iters max", "{:>9d}"),
    "iters_max_warm": ("iters max after 1st", "{:>19d}"),
    "solve_ms_mean": ("solve mean [ms]", "{:>15.3f}"),
    "solve_ms_max": ("solve max [ms]", "{:>14.3f}"),
    "update_ms_mean": ("update mean [ms]", "{:>16.3f}"),
    "not_solved": ("not solved", "{:>10d}"),
    "max_du_vs_osqp": ("max |u-u_OSQP|", "{:>14.1e}"),
    "min_clearance_m": ("min clearance [m]", "{:>17.4f}"),
    "penetration_m": ("penetration [m]", "{:>15.4f}"),
    "plane_violation_m": ("plane viol [m]", "{:>14.4f}"),
    "final_err_m": ("final err [m]", "{:>13.4f}"),
    "min_height_m": ("min height [m]", "{:>14.3f}"),
    "steps": ("steps", "{:>5d}"),
    "polished": ("polished", "{:>8d}"),
    "at_budget": ("at budget", "{:>9d}"),
    "at_budget_polished": ("at budget, polished", "{:>19d}"),
    "infeasible": ("infeasible", "{:>10d}"),
    "mpc_u_violation": ("MPC u viol", "{:>10.1e}"),
    "mpc_x_violation": ("MPC x viol", "{:>10.1e}"),
    "mpc_sphere_violation": ("MPC sphere viol", "{:>15.1e}"),
    "mpc_plane_violation": ("MPC plane viol", "{:>14.1e}"),
    "stage2_infeasible": ("infeasible at stage 2", "{:>21d}"),
    "stage2_least_violation": ("least stage-2 viol", "{:>18.1e}"),
}


def format_table(rows, columns=None):
    """Fixed-width text table of metric dictionaries (one row per controller)."""
    if not rows:
        return ""
    keys = columns or [k for k in COLUMNS if k in rows[0]]
    head = []
    for k in keys:
        title, fmt = COLUMNS[k]
        width = len(fmt.format(0 if "d}" in fmt else ("" if "s}" in fmt else 0.0)))
        width = max(width, len(title))
        head.append(title.ljust(width) if k == "controller" else title.rjust(width))
    lines = [" ".join(head), "-" * len(" ".join(head))]
    for row in rows:
        cells = []
        for k in keys:
            v = row.get(k)
            fmt = COLUMNS[k][1]
            width = len(head[len(cells)])
            if v is None:
                cells.append(("crashed" if "crashed" in row else "-").rjust(width))
            else:
                text = fmt.format(v)
                cells.append(text.ljust(width) if k == "controller" else text.rjust(width))
        lines.append(" ".join(cells))
    return "\n".join(lines)


def markdown_table(rows, columns):
    """The rows as a markdown table with the titles and number formats of :data:`COLUMNS`.

    Missing values are ``-``; a zero in an exponent format is written ``0``.
    """
    lines = ["| " + " | ".join(COLUMNS[k][0].replace("|", "\\|") for k in columns) + " |",
             "|" + "|".join("---" for _ in columns) + "|"]
    for row in rows:
        cells = []
        for k in columns:
            v = row.get(k)
            fmt = COLUMNS[k][1]
            if v is None:
                cells.append("crashed" if "crashed" in row else "-")
            elif "e}" in fmt and v == 0:
                cells.append("0")
            else:
                cells.append(fmt.format(v).strip())
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------ obstacles
class SwingingBall:
    """A ball on the end of a stick swinging as a pendulum (the paper's swinging stick).

    Centre ``pivot + length (sin th, 0, -cos th)`` in the x-z plane (or the y-z plane
    with ``plane="yz"``), ``th(t) = amplitude sin(2 pi t / period + phase)``.
    """

    def __init__(self, pivot=(0.3, 0.0, 2.0), length=1.0, amplitude=np.radians(45), period=2.0,
                 phase=0.0, radius=0.1, plane="xz"):
        self.pivot = np.asarray(pivot, dtype=float)
        self.length, self.amplitude, self.period = float(length), float(amplitude), float(period)
        self.phase, self.radius, self.plane = float(phase), float(radius), plane

    def _axis(self):
        return np.array([1.0, 0.0, 0.0]) if self.plane == "xz" else np.array([0.0, 1.0, 0.0])

    def center(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        th = self.amplitude * np.sin(2 * np.pi * t / self.period + self.phase)
        return (self.pivot + self.length * (np.sin(th)[:, None] * self._axis()
                                            - np.cos(th)[:, None] * np.array([0.0, 0.0, 1.0])))

    def velocity(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=float))
        w = 2 * np.pi / self.period
        th = self.amplitude * np.sin(w * t + self.phase)
        dth = self.amplitude * w * np.cos(w * t + self.phase)
        return self.length * dth[:, None] * (np.cos(th)[:, None] * self._axis()
                                             + np.sin(th)[:, None] * np.array([0.0, 0.0, 1.0]))


def obstacle_halfspaces(predicted_positions, centers, safe_distance, plane_x=0.0):
    """Per-knot halfspaces ``G (N, 2, 12)``, ``h (N, 2)`` for one sphere and the plane ``x <= plane_x``.

    Row 0 at knot k keeps the position on the far side of the sphere's tangent
    plane facing the predicted position ``p_k``: with ``a_k = (p_k - c_k) / |p_k - c_k|``,
    ``a_k' p >= a_k' c_k + safe_distance``, written ``-a_k' p <= -(...)``. This is the
    convex (inner) approximation of ``|p - c_k| >= safe_distance`` re-linearized each
    step. Row 1 is the plane ``x <= plane_x``. Stage 1 (``x_1 = x0``, data) is disabled
    (``h = +inf``).
    """
    N = len(centers)
    G = np.zeros((N, 2, cf.NX))
    h = np.zeros((N, 2))
    d = predicted_positions - centers
    norms = np.linalg.norm(d, axis=1)
    fallback = np.array([0.0, 0.0, -1.0])
    a = np.where(norms[:, None] > 1e-9, d / np.maximum(norms, 1e-12)[:, None], fallback)
    G[:, 0, 0:3] = -a
    h[:, 0] = -(np.einsum("ki,ki->k", a, centers) + safe_distance)
    G[:, 1, 0] = 1.0
    h[:, 1] = plane_x
    h[0] = np.inf
    return G, h
