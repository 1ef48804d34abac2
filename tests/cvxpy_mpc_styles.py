"""MPC problems written in CVXPY the ways people write them (shared by the CVXPY tests).

Every builder returns ``(prob, params)``: a ``cp.Problem`` and a dict of its
``cp.Parameter`` objects (always ``"x0"``). All of them have active input and/or
state constraints at the default x0.

Run as a script (``python tests/cvxpy_mpc_styles.py [style]``) to print the QP
that CVXPY hands a QP solver for each style (``P, q, A, b, F, g, lb, ub`` as
``QpSolver.apply`` builds them): which auxiliary variables and rows CVXPY adds,
for the structure detector.
"""

import numpy as np

import cvxpy as cp

N = 6          # knot points: x_1..x_N, u_1..u_{N-1}
n, m = 3, 2


def system(seed=0):
    """A small, open-loop unstable, controllable system with weights and limits."""
    rng = np.random.default_rng(seed)
    A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 1.02]])
    A += 0.01 * rng.standard_normal((n, n))
    B = np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.1]])
    L = rng.standard_normal((n, n))
    Q = np.eye(n) + 0.2 * (L @ L.T)          # dense
    R = np.array([[0.2, 0.05], [0.05, 0.1]])  # dense
    Qf = 4.0 * Q
    return dict(A=A, B=B, Q=Q, R=R, Qf=Qf, Q_half=np.linalg.cholesky(Q).T,
                Qf_half=np.linalg.cholesky(Qf).T, R_half=np.linalg.cholesky(R).T,
                u_max=np.array([1.0, 0.8]), x_max=np.array([1.76, 1.5, 1.5]),
                x0=np.array([1.5, 1.0, -1.0]), f=np.array([0.01, -0.02, 0.0]))


def _x0(d):
    return cp.Parameter(n, value=d["x0"], name="x0")


def cols_list(d):
    """x (n, N), u (m, N-1); per-stage dynamics list; quad_form costs; lo <= u, u <= hi."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0]
    cost = 0
    for k in range(N - 1):
        cons.append(x[:, k + 1] == d["A"] @ x[:, k] + d["B"] @ u[:, k])
        cost += cp.quad_form(x[:, k], d["Q"]) + cp.quad_form(u[:, k], d["R"])
    cost += cp.quad_form(x[:, N - 1], d["Qf"])
    cons += [-d["u_max"][:, None] <= u, u <= d["u_max"][:, None]]
    return cp.Problem(cp.Minimize(0.5 * cost), cons), {"x0": x0}


def cols_vectorized(d):
    """One vectorized dynamics constraint, sum_squares(Q_half @ x) costs, cp.abs(u) <= c."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            cp.abs(u) <= d["u_max"][:, None]]
    cost = (cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["Qf_half"] @ x[:, -1])
            + cp.sum_squares(d["R_half"] @ u))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def rows_layout(d):
    """Transposed layout x (N, n), u (N-1, m); cp.norm(u_k, "inf") <= c per stage."""
    x0 = _x0(d)
    x, u = cp.Variable((N, n), name="x"), cp.Variable((N - 1, m), name="u")
    c = 0.9
    cons = [x[0] == x0, x[1:] == x[:-1] @ d["A"].T + u @ d["B"].T]
    cons += [cp.norm(u[k], "inf") <= c for k in range(N - 1)]
    cost = sum(cp.quad_form(x[k], d["Q"]) for k in range(N - 1)) \
        + cp.quad_form(x[N - 1], d["Qf"]) + sum(cp.quad_form(u[k], d["R"]) for k in range(N - 1))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def stage_variables(d):
    """A list of per-stage Variables; box on states of stages 2..N."""
    x0 = _x0(d)
    xs = [cp.Variable(n, name=f"x{k}") for k in range(N)]
    us = [cp.Variable(m, name=f"u{k}") for k in range(N - 1)]
    cons = [xs[0] == x0]
    cost = cp.quad_form(xs[-1], d["Qf"])
    for k in range(N - 1):
        cons += [xs[k + 1] == d["A"] @ xs[k] + d["B"] @ us[k],
                 cp.abs(us[k]) <= d["u_max"], xs[k + 1] <= d["x_max"], xs[k + 1] >= -d["x_max"]]
        cost += cp.quad_form(xs[k], d["Q"]) + cp.quad_form(us[k], d["R"])
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def stacked_states_first(d):
    """One stacked Variable v = [x_1..x_N, u_1..u_{N-1}] indexed by slices."""
    x0 = _x0(d)
    v = cp.Variable(N * n + (N - 1) * m, name="v")
    X = [v[k * n:(k + 1) * n] for k in range(N)]
    U = [v[N * n + k * m:N * n + (k + 1) * m] for k in range(N - 1)]
    cons = [X[0] == x0]
    cost = cp.quad_form(X[-1], d["Qf"])
    for k in range(N - 1):
        cons += [X[k + 1] == d["A"] @ X[k] + d["B"] @ U[k], U[k] <= d["u_max"],
                 U[k] >= -d["u_max"]]
        cost += cp.quad_form(X[k], d["Q"]) + cp.quad_form(U[k], d["R"])
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def stacked_interleaved(d):
    """One stacked Variable v = [x_1, u_1, x_2, u_2, ..., x_N], dynamics written A x - x+ = -B u."""
    x0 = _x0(d)
    v = cp.Variable(N * n + (N - 1) * m, name="v")
    X = [v[k * (n + m):k * (n + m) + n] for k in range(N)]
    U = [v[k * (n + m) + n:(k + 1) * (n + m)] for k in range(N - 1)]
    cons = [X[0] == x0]
    cost = 0.5 * cp.quad_form(X[-1], d["Qf"])
    for k in range(N - 1):
        cons += [d["A"] @ X[k] - X[k + 1] == -d["B"] @ U[k], cp.abs(U[k]) <= d["u_max"]]
        cost += 0.5 * cp.quad_form(X[k], d["Q"]) + 0.5 * cp.quad_form(U[k], d["R"])
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def tracking_parameter(d):
    """sum_squares(Q_half @ (x - x_ref)) with a Parameter reference (DPP)."""
    x0 = _x0(d)
    x_ref = cp.Parameter((n, N), value=np.tile([[0.5], [0.0], [0.2]], (1, N)), name="x_ref")
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            u <= d["u_max"][:, None], u >= -d["u_max"][:, None]]
    cost = sum(cp.sum_squares(d["Q_half"] @ (x[:, k] - x_ref[:, k])) for k in range(N - 1))
    cost += cp.sum_squares(d["Qf_half"] @ (x[:, -1] - x_ref[:, -1]))
    cost += cp.sum_squares(d["R_half"] @ u)
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0, "x_ref": x_ref}


def bounds_attribute(d):
    """Variable ``bounds=`` for inputs (and the states of all stages, x0 inside them)."""
    x0 = _x0(d)
    um = np.tile(d["u_max"][:, None], (1, N - 1))
    xm = np.tile(d["x_max"][:, None], (1, N))
    x = cp.Variable((n, N), name="x", bounds=[-xm, xm])
    u = cp.Variable((m, N - 1), name="u", bounds=[-um, um])
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u]
    cost = (cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["Qf_half"] @ x[:, -1])
            + cp.sum_squares(d["R_half"] @ u))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def terminal_equality(d):
    """Terminal constraint x[:, -1] == 0 (no terminal weight), inputs boxed."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    u_max = 10.0 * np.ones((m, 1))
    cons = [x[:, 0] == 0.3 * x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            x[:, -1] == 0, u <= u_max, -u_max <= u]
    cost = cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["R_half"] @ u)
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def halfspaces(d):
    """State halfspaces a @ x[:, k] <= b (stages 2..N) and an input halfspace."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    a, b = np.array([1.0, 1.0, 0.0]), 1.2
    c, e = np.array([1.0, 1.0]), -0.6
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u]
    cons += [a @ x[:, k] <= b for k in range(1, N)]
    cons += [c @ u[:, k] <= e for k in range(N - 1)]
    cost = sum(cp.quad_form(x[:, k], d["Q"]) + cp.quad_form(u[:, k], d["R"])
               for k in range(N - 1)) + cp.quad_form(x[:, -1], d["Qf"])
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def affine_dynamics(d):
    """x_{k+1} = A x_k + B u_k + f; box on inputs; Qf from the terminal quad_form."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0]
    cons += [x[:, k + 1] == d["A"] @ x[:, k] + d["B"] @ u[:, k] + d["f"] for k in range(N - 1)]
    cons += [cp.abs(u) <= d["u_max"][:, None]]
    cost = sum(cp.quad_form(x[:, k], d["Q"]) + cp.quad_form(u[:, k], d["R"])
               for k in range(N - 1)) + cp.quad_form(x[:, -1], d["Qf"])
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def input_reference_linear(d):
    """Input reference Parameter and a linear state cost; sums over stages with cp.sum."""
    x0 = _x0(d)
    u_ref = cp.Parameter(m, value=np.array([0.3, -0.2]), name="u_ref")
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    qlin = np.array([0.1, -0.3, 0.2])
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            cp.abs(u) <= d["u_max"][:, None]]
    cost = cp.sum([cp.quad_form(x[:, k], d["Q"]) for k in range(N - 1)])
    cost += cp.quad_form(x[:, -1], d["Qf"])
    cost += cp.sum([cp.sum_squares(d["R_half"] @ (u[:, k] - u_ref)) for k in range(N - 1)])
    cost += cp.sum(qlin @ x[:, 1:])
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0, "u_ref": u_ref}


def state_box_norm_inf(d):
    """State box via cp.norm(x_k, "inf") <= c on stages 2..N and u limits by lo <= u <= hi."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            -d["u_max"][:, None] <= u, u <= d["u_max"][:, None]]
    cons += [cp.norm(x[:, k], "inf") <= 1.76 for k in range(1, N)]
    cost = (cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["Qf_half"] @ x[:, -1])
            + cp.sum_squares(d["R_half"] @ u))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def max_abs_whole_matrix(d):
    """Boxes as one epigraph over the whole trajectory: cp.max(cp.abs(u)) <= c and
    cp.max(cp.abs(x[:, 1:])) <= c (CVXPY: |u_i| <= t_i, t_i <= s, s <= c, a chain)."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            cp.max(cp.abs(u)) <= 1.0, cp.max(cp.abs(x[:, 1:])) <= 1.76]
    cost = (cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["Qf_half"] @ x[:, -1])
            + cp.sum_squares(d["R_half"] @ u))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def max_abs_per_stage(d):
    """Input box per stage as cp.max(cp.abs(u_k)) <= c and a state box as
    cp.norm(x[:, 1:], "inf") <= c over the whole matrix."""
    x0 = _x0(d)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    cons = [x[:, 0] == x0, x[:, 1:] == d["A"] @ x[:, :-1] + d["B"] @ u,
            cp.norm(cp.vec(x[:, 1:], order="F"), "inf") <= 1.76]
    cons += [cp.max(cp.abs(u[:, k])) <= 1.0 for k in range(N - 1)]
    cost = (cp.sum_squares(d["Q_half"] @ x[:, :-1]) + cp.sum_squares(d["Qf_half"] @ x[:, -1])
            + cp.sum_squares(d["R_half"] @ u))
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


def stacked_matrix_form(d):
    """One stacked Variable, the QP in matrix form: quad_form(v, P) + c @ v, E v == b, bounds=."""
    import scipy.sparse as sp
    import tinympc
    problem = tinympc.MPCProblem(d["A"], d["B"], d["Q"], d["R"], N, Qf=d["Qf"], f=d["f"],
                                 u_min=-d["u_max"], u_max=d["u_max"],
                                 x_min=-2.0 * d["x_max"], x_max=2.0 * d["x_max"])
    qp = tinympc.to_qp(problem, d["x0"], order="interleaved")
    x0 = _x0(d)
    v = cp.Variable(qp.P.shape[0], name="v", bounds=[qp.lb, qp.ub])
    b = cp.hstack([x0, qp.b[n:]])
    cons = [qp.A @ v == b]
    cost = 0.5 * cp.quad_form(v, cp.psd_wrap(sp.csc_matrix(qp.P))) + qp.q @ v
    return cp.Problem(cp.Minimize(cost), cons), {"x0": x0}


STYLES = {f.__name__: f for f in (
    stacked_matrix_form,
    cols_list, cols_vectorized, rows_layout, stage_variables, stacked_states_first,
    stacked_interleaved, tracking_parameter, bounds_attribute, terminal_equality, halfspaces,
    affine_dynamics, input_reference_linear, state_box_norm_inf, max_abs_whole_matrix,
    max_abs_per_stage)}


def qp_data(prob):
    """The QP CVXPY hands a bounded-variable QP solver: dict of P, q, A, b, F, g, lb, ub."""
    import cvxpy.settings as s
    from cvxpy.reductions.solvers.qp_solvers.qp_solver import QpSolver

    class _Probe(QpSolver):
        BOUNDED_VARIABLES = True

        def name(self):
            return "PROBE"

        def import_solver(self):
            pass

        def solve_via_data(self, *args, **kwargs):
            raise NotImplementedError

        def invert(self, *args):
            raise NotImplementedError

        def cite(self, data):
            return ""

    data, _, _ = prob.get_problem_data(_Probe())
    return {k: data[key] for k, key in (("P", s.P), ("q", s.Q), ("A", s.A), ("b", s.B),
                                        ("F", s.F), ("g", s.G), ("lb", s.LOWER_BOUNDS),
                                        ("ub", s.UPPER_BOUNDS))}


def _describe(name):
    prob, _ = STYLES[name](system())
    qp = qp_data(prob)
    nv = qp["P"].shape[0]
    user = sum(v.size for v in prob.variables())
    print(f"== {name}: {STYLES[name].__doc__}")
    print(f"   {nv} QP variables ({user} user, {nv - user} auxiliary), {qp['A'].shape[0]} "
          f"equality rows, {qp['F'].shape[0]} inequality rows, "
          f"bounds: {'yes' if qp['lb'] is not None else 'none'}")
    np.set_printoptions(linewidth=200, precision=3, suppress=True)
    if nv <= 60:
        for key in ("P", "A", "F"):
            M = qp[key].toarray()
            print(f"   {key} nonzero pattern (rows x {nv} cols):")
            for row in M:
                print("     " + "".join("." if v == 0 else ("1" if v == 1 else
                                                             ("-" if v == -1 else "*"))
                                       for v in row))
        print("   b", qp["b"], "\n   g", qp["g"])


if __name__ == "__main__":
    import sys
    for style in (sys.argv[1:] or STYLES):
        _describe(style)
