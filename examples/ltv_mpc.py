"""A small LTV MPC: a cart whose input gain and damping change along the horizon.

The plant is known ahead (a scheduled change of the drive's gain and of the friction), so
the MPC problem takes one A_k, B_k per transition (LTV). In the receding horizon the window
of data moves with time: ``solver.update(A=..., B=...)`` before each solve (the shift of the
warm start moves the iterates, not the data). Prints the closed loop and checks each step
against the same QP solved by Clarabel (if installed, through qpsolvers).

    python examples/ltv_mpc.py
"""

import numpy as np

import tinympc

dt, N, T = 0.1, 20, 40


def cart(t):
    """(A, B) of the cart at time step t: drive gain and damping vary over time."""
    gain = 1.0 + 0.5 * np.sin(0.15 * t)
    damping = 0.1 + 0.4 * (t > 20)
    A = np.array([[1.0, dt], [0.0, 1.0 - damping * dt]])
    B = np.array([[0.5 * dt**2], [dt]]) * gain
    return A, B


def window(t):
    """Per-transition A_k, B_k of the horizon starting at step t."""
    A, B = zip(*(cart(t + k) for k in range(N - 1)))
    return np.array(A), np.array(B)


def main():
    A, B = window(0)
    problem = tinympc.MPCProblem(A, B, Q=np.diag([10.0, 1.0]), R=np.eye(1), N=N,
                                 Qf=np.diag([100.0, 10.0]), u_min=-1.0, u_max=1.0,
                                 x_min=[-np.inf, -1.0], x_max=[np.inf, 1.0], x_ref=[1.0, 0.0])
    solver = tinympc.TinyMPC(problem, eps_abs=1e-6, eps_rel=1e-6)
    x = np.array([-2.0, 0.0])
    worst = 0.0
    for t in range(T):
        if t:
            solver.update(A=window(t)[0], B=window(t)[1])
        sol = solver.solve(x)
        worst = max(worst, _against_clarabel(solver.problem, x, sol))
        if t % 5 == 0:
            print(f"t={t:2d}  x={np.array2string(x, precision=3):>16}  u0={sol.u[0, 0]:+.3f}  "
                  f"iters={sol.iterations:3d}  {sol.status}, polished={sol.polished}")
        At, Bt = cart(t)
        x = At @ x + Bt @ sol.u[0]
    print(f"final x = {np.array2string(x, precision=4)}; cache {solver.cache_bytes} bytes "
          f"({len(solver.caches)} rho values x {N - 1} stages)")
    if worst >= 0:
        print(f"largest |u - u_Clarabel| over the loop: {worst:.1e}")


def _against_clarabel(problem, x0, sol):
    try:
        import qpsolvers
    except ImportError:
        return -1.0
    qp = tinympc.to_qp(problem, x0)
    ref = qpsolvers.solve_problem(qpsolvers.Problem(qp.P, qp.q, None, None, qp.A, qp.b, qp.lb,
                                                    qp.ub), solver="clarabel", tol_gap_abs=1e-12,
                                  tol_gap_rel=1e-12, tol_feas=1e-12)
    _, u = qp.split(ref.x)
    return float(np.max(np.abs(u - sol.u)))


if __name__ == "__main__":
    main()
