"""Rocket landing with second-order cones: the official TinyMPC example, solved exactly.

The model is the official example's (``rocket_landing_constraints.py`` of tinympc-python,
20 Hz): a point mass of 10 kg with thrust ``u`` (N) in 3-D, gravity in the affine term
``f``, states ``(p, v)``, horizon N = 10, ``Q = 101 I``, ``R = 2 I``, the box of the
example, a thrust cone ``||(u_x, u_y)|| <= 0.25 u_z`` and a glide-slope cone
``||(p_x, p_y)|| <= 0.5 p_z``. The reference descends linearly from the initial state to the
origin over 100 steps, as the example's.

Two configurations (:data:`CONFIGS`):

- ``"official"``: the example's data as they are: the input reference ``u_ref_z = 10`` N,
  far below the hover thrust 98.1 N, and lateral thrust ``>= -10`` N. The short horizon
  (0.5 s) cannot stop the lateral drift in time: after about 18 steps no input keeps the
  state box (``p_y <= 5``), Clarabel agrees, and the status says so
  (``primal_infeasible``).
- ``"feasible"``: ``u_ref_z`` = the hover thrust, the lateral thrust box symmetric
  (``+-105`` N, as its upper bound) and N = 20: every step is solvable and solved.

Both use ``rho_scaling="auto"`` (docs/algorithm.md, "Penalty per side"): B is 1e-4..5e-3,
so one rho makes ADMM crawl once the position box is active.

Every step's first input is compared with Clarabel's (tight tolerances) on the same SOCP.
"""

import time
import warnings

import numpy as np

DT = 0.05
MASS = 10.0
GRAVITY = 9.81
HOVER_THRUST = MASS * GRAVITY
N = 10
STEPS = 100          # the reference's length (the example's NTOTAL)
X_INIT = np.array([4.0, 2.0, 20.0, -3.0, 2.0, -4.5])
THRUST_CONE = 0.25   # ||(u_x, u_y)|| <= 0.25 u_z
GLIDE_CONE = 0.5     # ||(p_x, p_y)|| <= 0.5 p_z
CONFIGS = {
    "official": dict(u_ref_z=10.0, u_min=(-10.0, -10.0, -10.0), horizon=N),
    "feasible": dict(u_ref_z=HOVER_THRUST, u_min=(-105.0, -105.0, 0.0), horizon=20),
}


def dynamics():
    """``A, B, f`` of the example (x_{k+1} = A x_k + B u_k + f)."""
    A = np.eye(6)
    A[:3, 3:] = DT * np.eye(3)
    B = np.vstack([0.5 * DT * DT / MASS * np.eye(3), DT / MASS * np.eye(3)])
    f = np.array([0.0, 0.0, -0.5 * GRAVITY * DT * DT, 0.0, 0.0, -GRAVITY * DT])
    return A, B, f


def problem(u_ref_z=HOVER_THRUST, horizon=N, u_min=(-10.0, -10.0, -10.0),
            thrust_cone=THRUST_CONE):
    """The example's MPC problem with thrust and glide-slope cones (:class:`MPCProblem`);
    ``thrust_cone``: the thrust cone's coefficient (the example's 0.25 by default)."""
    from ..problem import MPCProblem

    A, B, f = dynamics()
    Q = 101.0 * np.eye(6)
    u_ref = np.zeros((horizon - 1, 3))
    u_ref[:, 2] = u_ref_z
    return MPCProblem(A, B, Q, 2.0 * np.eye(3), horizon, Qf=Q, f=f,
                      x_min=[-5, -5, -0.5, -10, -10, -20], x_max=[5, 5, 100, 10, 10, 20],
                      u_min=list(u_min), u_max=[105, 105, 105], u_ref=u_ref,
                      u_cones=[([0, 1, 2], thrust_cone)], x_cones=[([0, 1, 2], GLIDE_CONE)])


def reference_trajectory(step, horizon=N):
    """The example's state reference at ``step``: linear from X_INIT to 0 over STEPS."""
    i = np.arange(horizon)[:, None] + step
    return X_INIT * (1.0 - i / (STEPS - 1))


class ClarabelReference:
    """The same SOCP in CVXPY (parameters x0, x_ref), solved by Clarabel at 1e-12."""

    def __init__(self, prob):
        import cvxpy as cp

        n, m, K = prob.n, prob.m, prob.N
        self.x0 = cp.Parameter(n)
        self.xr = cp.Parameter((K, n))
        x, u = cp.Variable((K, n)), cp.Variable((K - 1, m))
        ur = prob.u_ref
        cost = 0.5 * cp.quad_form(x[K - 1] - self.xr[K - 1], prob.Qf)
        cons = [x[0] == self.x0]
        for k in range(K - 1):
            cost += (0.5 * cp.quad_form(x[k] - self.xr[k], prob.Q)
                     + 0.5 * cp.quad_form(u[k] - ur[k], prob.R))
            cons += [x[k + 1] == prob.A @ x[k] + prob.B @ u[k] + prob.f,
                     u[k] >= prob.u_sets.lower[k], u[k] <= prob.u_sets.upper[k],
                     cp.norm(u[k, :2]) <= prob.u_cones.coef[k, 0] * u[k, 2]]
            if k > 0:
                cons += [x[k] >= prob.x_sets.lower[k], x[k] <= prob.x_sets.upper[k],
                         cp.norm(x[k, :2]) <= prob.x_cones.coef[k, 0] * x[k, 2]]
        cons += [x[K - 1] >= prob.x_sets.lower[K - 1], x[K - 1] <= prob.x_sets.upper[K - 1],
                 cp.norm(x[K - 1, :2]) <= prob.x_cones.coef[K - 1, 0] * x[K - 1, 2]]
        self.u = u
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def __call__(self, x0, x_ref):
        self.x0.value, self.xr.value = x0, x_ref
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                self.problem.solve(solver="CLARABEL", tol_gap_abs=1e-12, tol_gap_rel=1e-12,
                                   tol_feas=1e-12)
            except Exception:   # noqa: BLE001 - a failed reference is reported, not raised
                return None, "error"
        status = self.problem.status
        return (self.u.value[0] if status.startswith("optimal") else None), status


def landing(config="feasible", steps=STEPS - N, reference=True, **settings):
    """Closed loop of the example: returns a dict of per-step arrays and a summary row.

    ``settings`` go to :class:`TinyMPC` (default: the example's ``max_iter=100`` is lifted
    to 2000, the tolerances are 1e-6, so the first inputs can be compared with Clarabel's,
    and ``rho_scaling="auto"``; the status of each step is reported as it is).
    """
    from ..solver import TinyMPC

    if config not in CONFIGS:
        raise ValueError(f"config must be one of {sorted(CONFIGS)}, got {config!r}")
    horizon = CONFIGS[config]["horizon"]
    prob = problem(**CONFIGS[config])
    opts = dict(max_iter=2000, eps_abs=1e-6, eps_rel=1e-6, rho_scaling="auto")
    opts.update(settings)
    solver = TinyMPC(prob, **opts)
    ref = ClarabelReference(prob) if reference else None
    x = X_INIT * 1.1          # the example starts 10 % off its reference
    A, B, f = dynamics()
    rec = dict(x=[x.copy()], u=[], status=[], iterations=[], time=[], error=[], ref_status=[])
    for step in range(steps):
        x_ref = reference_trajectory(step, horizon)
        solver.update(x_ref=x_ref)
        t = time.perf_counter()
        sol = solver.solve(x)
        rec["time"].append(time.perf_counter() - t)
        u = sol.u[0]
        rec["status"].append(sol.status)
        rec["iterations"].append(sol.iterations)
        rec["u"].append(u.copy())
        if ref is not None:
            u_ref, status = ref(x, x_ref)
            rec["ref_status"].append(status)
            rec["error"].append(float(np.max(np.abs(u - u_ref))) if u_ref is not None
                                else np.nan)
        x = A @ x + B @ u + f
        rec["x"].append(x.copy())
    for key in ("x", "u", "iterations", "time", "error"):
        rec[key] = np.array(rec[key])
    rec["thrust_margin"] = THRUST_CONE * rec["u"][:, 2] - np.linalg.norm(rec["u"][:, :2], axis=1)
    rec["glide_margin"] = GLIDE_CONE * rec["x"][:, 2] - np.linalg.norm(rec["x"][:, :2], axis=1)
    rec["summary"] = summary(config, rec)
    return rec


def summary(config, rec):
    """One table row: statuses, iterations, solve time, agreement with Clarabel, margins."""
    status = np.array(rec["status"])
    first_bad = next((i for i, s in enumerate(status) if s != "solved"), None)
    err = rec["error"][np.isfinite(rec["error"])] if len(rec["error"]) else np.array([])
    both = [i for i, s in enumerate(status) if s == "solved"
            and rec["ref_status"] and rec["ref_status"][i].startswith("optimal")]
    return {
        "configuration": config,
        "steps": len(status),
        "solved": int(np.sum(status == "solved")),
        "first step not solved": "-" if first_bad is None else f"{first_bad} ({status[first_bad]})",
        "iterations median / max": f"{np.median(rec['iterations']):.0f} / {rec['iterations'].max()}",
        "solve time median [ms]": f"{1e3 * np.median(rec['time']):.2f}",
        "u0 error vs Clarabel (max, solved steps)": (
            f"{np.max(rec['error'][both]):.1e}" if both else "-"),
        "min thrust-cone margin [N]": f"{rec['thrust_margin'].min():.3g}",
        "min glide-cone margin [m]": f"{rec['glide_margin'].min():.3g}",
        "final position [m]": np.array2string(rec["x"][-1, :3], precision=2),
    }


COLUMNS = ("configuration", "steps", "solved", "first step not solved",
           "iterations median / max", "solve time median [ms]",
           "u0 error vs Clarabel (max, solved steps)", "min thrust-cone margin [N]",
           "min glide-cone margin [m]", "final position [m]")


def format_summary(rows):
    """The summary rows as a text table: one line per metric, one column per configuration."""
    names = [str(r["configuration"]) for r in rows]
    width = max(len(c) for c in COLUMNS)
    cols = [max(len(n), *(len(str(r[c])) for c in COLUMNS)) for n, r in zip(names, rows)]
    lines = [" " * width + "  " + "  ".join(n.rjust(w) for n, w in zip(names, cols))]
    for c in COLUMNS[1:]:
        lines.append(c.ljust(width) + "  " + "  ".join(str(r[c]).rjust(w)
                                                       for r, w in zip(rows, cols)))
    return "\n".join(lines)


def plot(records, path):
    """Trajectory, thrust and the two cones' margins over time, one column per record."""
    from .plots import _plt

    plt = _plt()
    fig, axes = plt.subplots(3, len(records), figsize=(6 * len(records), 10), squeeze=False)
    for col, (name, rec) in enumerate(records.items()):
        t = np.arange(len(rec["x"])) * DT
        ax = axes[0, col]
        for i, lab in enumerate("xyz"):
            ax.plot(t, rec["x"][:, i], label=f"p_{lab}")
        ax.axhline(-0.5, color="k", ls="--", lw=1, label="ground bound p_z >= -0.5")
        bad = [i for i, s in enumerate(rec["status"]) if s != "solved"]
        if bad:
            ax.axvline(bad[0] * DT, color="tab:red", lw=1, label=f"first {rec['status'][bad[0]]}")
        ax.set_title(f"{name}: position")
        ax.set_xlabel("time [s]")
        ax.legend(fontsize=8)
        ax = axes[1, col]
        for i, lab in enumerate("xyz"):
            ax.plot(t[:-1], rec["u"][:, i], label=f"u_{lab}")
        ax.axhline(HOVER_THRUST, color="0.5", ls=":", label="hover thrust")
        ax.set_title("thrust [N]")
        ax.set_xlabel("time [s]")
        ax.legend(fontsize=8)
        ax = axes[2, col]
        ax.plot(t[:-1], rec["thrust_margin"], label="thrust cone: 0.25 u_z - ||u_xy||")
        ax.plot(t, rec["glide_margin"], label="glide cone: 0.5 p_z - ||p_xy||")
        ax.axhline(0.0, color="k", lw=1)
        ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_title("cone margins (>= 0: inside)")
        ax.set_xlabel("time [s]")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
