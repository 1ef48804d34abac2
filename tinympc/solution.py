"""The result of a solve."""

import numpy as np

SOLVED = "solved"
MAX_ITER_REACHED = "max_iter_reached"
TIME_LIMIT_REACHED = "time_limit_reached"
PRIMAL_INFEASIBLE = "primal_infeasible"
STATUSES = (SOLVED, MAX_ITER_REACHED, TIME_LIMIT_REACHED, PRIMAL_INFEASIBLE)


class PolishedDuals:
    """The duals of a verified polish (the engine's dict: ``dynamics``, ``x_box``, ``u_box``,
    ``x_rows``, ``u_rows``, optional ``x_cone``, ``u_cone``) in the Solution's names, the
    halfspace multipliers those of ``problem``'s rows as given, on first access."""

    __slots__ = ("given", "x_sets", "u_sets")

    def __init__(self, problem, given):
        self.given = given
        self.x_sets, self.u_sets = problem.x_sets, problem.u_sets

    def duals(self, x):
        d = self.given
        x_cone, u_cone = d.get("x_cone"), d.get("u_cone")
        return dict(dynamics_dual=d["dynamics"], x_box_dual=d["x_box"], u_box_dual=d["u_box"],
                    x_halfspace_dual=self.x_sets.stated_multipliers(d["x_rows"]),
                    u_halfspace_dual=self.u_sets.stated_multipliers(d["u_rows"]),
                    x_cone_dual=np.zeros_like(d["x_box"]) if x_cone is None else x_cone,
                    u_cone_dual=np.zeros_like(d["u_box"]) if u_cone is None else u_cone)


class DualSource:
    """What a Solution needs to compute its dual estimates on first access.

    A snapshot of the solve's scaled duals and multipliers (copies) and of the
    problem data they refer to (the constraint sets are replaced, never mutated,
    by ``update``, so holding them is safe).
    """

    __slots__ = ("A", "Q", "Qf", "q", "x_sets", "u_sets", "rho", "rho_u", "y", "g", "nu_x",
                 "nu_u", "yc",
                 "gc")

    def __init__(self, problem, workspace, rho, rho_u=None):
        self.A, self.Q, self.Qf = problem.A, problem.Q, problem.Qf
        self.x_sets, self.u_sets = problem.x_sets, problem.u_sets
        self.q = workspace.q.copy()
        self.rho = rho
        self.rho_u = rho if rho_u is None else rho_u
        self.y, self.g = workspace.y.copy(), workspace.g.copy()
        self.nu_x, self.nu_u = workspace.nu_x.copy(), workspace.nu_u.copy()
        N, n, m = problem.N, problem.n, problem.m
        # the cones' copies (zero without cones)
        self.yc = workspace.yc.copy() if len(workspace.yc) else np.zeros((N, n))
        self.gc = workspace.gc.copy() if len(workspace.gc) else np.zeros((N - 1, m))

    def duals(self, x):
        """Dual estimates from the ADMM duals, the projection multipliers and stationarity."""
        rho = self.rho
        lam_x = rho * self.y
        lam_x[0] = 0.0
        rho_u = self.rho_u
        lam_u = rho_u * self.g
        hx = rho * self.nu_x
        hx[0] = 0.0
        hu = rho_u * self.nu_u
        x_box = lam_x - np.einsum("kpn,kp->kn", self.x_sets.G, hx)
        u_box = lam_u - np.einsum("kpm,kp->km", self.u_sets.G, hu)
        x_cone = rho * self.yc
        x_cone[0] = 0.0
        u_cone = rho_u * self.gc
        lam_x = lam_x + x_cone
        # Stationarity in x: Q x_k + q_k + lam_k + mu_k - A' mu_{k+1} = 0 (Qf at k = N; Q_k,
        # A_k per stage when time-varying).
        N = x.shape[0]
        from .problem import stage_matrix, stage_products

        grad = self.q + lam_x
        grad[:-1] += stage_products(self.Q, x[:-1])
        grad[-1] += self.Qf @ x[-1]
        mu = np.empty_like(x)
        mu[-1] = -grad[-1]
        for k in range(N - 2, -1, -1):
            mu[k] = stage_matrix(self.A, k).T @ mu[k + 1] - grad[k]
        return dict(dynamics_dual=mu, x_box_dual=x_box, u_box_dual=u_box,
                    x_halfspace_dual=self.x_sets.stated_multipliers(hx),
                    u_halfspace_dual=self.u_sets.stated_multipliers(hu), x_cone_dual=x_cone,
                    u_cone_dual=u_cone)


class Solution:
    """Solution of one MPC solve.

    Attributes
    ----------
    status : str
        ``solved``, ``max_iter_reached``, ``time_limit_reached`` or ``primal_infeasible``.
    x, u : ndarray
        ``x`` (N, n) and ``u`` (N-1, m). Polished (``polished`` true): the exact optimum
        of the stated problem on the verified active set, feasible and stationary to
        ``polish_tol``. Otherwise ``u`` is ADMM's input slack (the projection onto the
        input sets, so always inside them, whatever the status) and ``x`` the states
        it produces from x0 (exactly on the dynamics; ``solved`` unpolished: inside the
        state sets to the states' primal tolerance, ``eps_abs + eps_rel * scale`` of their
        block; ``primal_residual`` is ADMM's iterate's, not this point's).
    polished : bool
        Whether the solution is a verified polish (:mod:`tinympc.polish`).
    reason : str
        Why the solve ended, in the user's terms (for an x0 outside the stage-1 set: which
        bound or halfspace row, by how much).
    iterations, primal_residual, dual_residual, rho, rho_switches, solve_time
        Run statistics (``rho``: the value in use at the end; ``solve_time`` in seconds,
        measured around the engine call, the polish and the warm start). Polished, the
        residuals are those of the KKT verification (largest constraint violation,
        largest stationarity residual); otherwise ADMM's.
    objective : float
        The stated cost at ``(x, u)`` (references' constants included).

    Duals (polished: the exact multipliers of the verified KKT point; otherwise
    estimates computed on first access; signs as in qpsolvers, stationarity reads
    ``grad cost + E' dynamics_dual + box and halfspace terms = 0``):

    - ``dynamics_dual`` (N, n): row 0 for ``x_1 = x0``, row k for
      ``x_{k+1} - A x_k - B u_k = f``;
    - ``x_box_dual`` (N, n), ``u_box_dual`` (N-1, m): positive where an upper
      bound is active, negative where a lower bound is;
    - ``x_halfspace_dual`` (N, p_x), ``u_halfspace_dual`` (N-1, p_u): >= 0;
    - ``x_cone_dual`` (N, n), ``u_cone_dual`` (N-1, m): the cones' term of the stationarity,
      per component (on cone j's components a vector ``eta (y / ||y||, -c_j)``, ``eta >= 0``,
      at an active cone off its apex, a vector ``s`` with ``c_j ||s_I|| <= -s_axis`` at its
      apex; zero elsewhere).

    The stage-1 state duals are zero (x_1 is fixed by x0).

    A Solution also answers the official tinympc API's keys: ``sol["states_all"]``,
    ``sol["controls_all"]``, ``sol["controls"]``.
    """

    _DUALS = ("dynamics_dual", "x_box_dual", "u_box_dual", "x_halfspace_dual", "u_halfspace_dual",
              "x_cone_dual", "u_cone_dual")
    _OFFICIAL_KEYS = ("states_all", "controls_all", "controls")

    def __init__(self, status, x, u, iterations, primal_residual, dual_residual, rho,
                 solve_time, rho_switches=0, cost=None, dual_source=None, objective=None,
                 polished=False, reason=None):
        self.status = status
        self.x = x
        self.u = u
        self.iterations = iterations
        self.primal_residual = primal_residual
        self.dual_residual = dual_residual
        self.rho = rho
        self.solve_time = solve_time
        self.rho_switches = rho_switches
        self._cost = cost
        self._objective = objective
        self.polished = polished
        self.reason = reason
        self._dual_source = dual_source
        self._duals = None

    @property
    def objective(self):
        if self._objective is None:
            self._objective = self._cost(self.x, self.u)
        return self._objective

    def _dual(self, name):
        if self._duals is None:
            self._duals = self._dual_source.duals(self.x)
        return self._duals[name]

    dynamics_dual = property(lambda self: self._dual("dynamics_dual"))
    x_box_dual = property(lambda self: self._dual("x_box_dual"))
    u_box_dual = property(lambda self: self._dual("u_box_dual"))
    x_halfspace_dual = property(lambda self: self._dual("x_halfspace_dual"))
    u_halfspace_dual = property(lambda self: self._dual("u_halfspace_dual"))
    x_cone_dual = property(lambda self: self._dual("x_cone_dual"))
    u_cone_dual = property(lambda self: self._dual("u_cone_dual"))

    @property
    def solved(self):
        return self.status == SOLVED

    @property
    def u0(self):
        """The first input, the one an MPC controller applies."""
        return self.u[0]

    def __repr__(self):
        return (f"Solution(status={self.status!r}, iterations={self.iterations}, "
                f"objective={self.objective:.6g}, primal_residual={self.primal_residual:.3g}, "
                f"dual_residual={self.dual_residual:.3g}, rho={self.rho:g})")

    # The official tinympc API returns a dict; a Solution answers the same keys.
    def __getitem__(self, key):
        if key == "states_all":
            return self.x
        if key == "controls_all":
            return self.u
        if key == "controls":
            return self.u[0]
        raise KeyError(key)

    def keys(self):
        return self._OFFICIAL_KEYS

    def __contains__(self, key):
        return key in self._OFFICIAL_KEYS
