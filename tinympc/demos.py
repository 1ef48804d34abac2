"""Demos behind ``python -m tinympc demo``.

The default is the 90 deg attitude recovery of the Crazyflie 2.1 model against the
firmware's controllers on the harder plant (the TinyMPC paper's hardware experiment, in
simulation; the experiment where the difference shows best, docs/experiments.md section
4); ``demo --list`` names the others. Each prints its metrics table and writes its plots
to ``--out``.
"""

import time

import numpy as np

#: Where the demos write their plots (relative to the working directory; git-ignored in
#: the repository, so running the demo there changes no tracked file).
DEFAULT_OUT = "tinympc_demo_output"


def double_integrator(out=None):
    """Drive a 2-D double integrator to the origin under input limits; print the solve."""
    from .problem import MPCProblem
    from .solver import TinyMPC

    dt = 0.1
    A = np.block([[np.eye(2), dt * np.eye(2)], [np.zeros((2, 2)), np.eye(2)]])
    B = np.vstack([0.5 * dt**2 * np.eye(2), dt * np.eye(2)])
    Q = np.diag([10.0, 10.0, 1.0, 1.0])
    R = 0.1 * np.eye(2)
    problem = MPCProblem(A, B, Q, R, N=30, u_min=-1.0, u_max=1.0, x_min=[-5, -5, -1, -1],
                         x_max=[5, 5, 1, 1])
    solver = TinyMPC(problem, eps_abs=1e-4, eps_rel=1e-4)
    x = np.array([4.0, -3.0, 0.0, 0.0])
    print("Double integrator, N=30, |u| <= 1, |v| <= 1: closed loop of 60 steps")
    print(f"{'step':>4} {'position':>18} {'u0':>18} {'iters':>5} {'status':>10}")
    for step in range(60):
        sol = solver.solve(x)
        if step % 6 == 0:
            print(f"{step:4d} {np.array2string(x[:2], precision=3):>18} "
                  f"{np.array2string(sol.u[0], precision=3):>18} {sol.iterations:5d} {sol.status:>10}")
        x = A @ x + B @ sol.u[0]
    print(f"final position {np.array2string(x[:2], precision=4)}")
    return 0


def _report(title, rows, columns, files, start):
    from .experiments.quadrotor import format_table

    print(title)
    print(format_table(rows, columns))
    print(f"\n{time.perf_counter() - start:.1f} s wall time")
    for f in files:
        print(f"plot written to {f}")
    return 0


#: Simulated seconds of the default demo: None = one full period of the fast figure
#: eight (4.15 s, 2073 MPC steps at 500 Hz per controller). Its wall time is measured by
#: ``python -m tinympc experiments --doc docs/experiments.md`` ("Demo wall time" there).
FAST_DEMO_SECONDS = None


def figure_eight_fast(out=DEFAULT_OUT):
    """Crazyflie 2.1 fast figure eight (1.5 m/s): TinyMPC vs LQR+clipping vs OSQP, 500 Hz."""
    from .experiments import crazyflie as ex

    start = time.perf_counter()
    length = "one period" if FAST_DEMO_SECONDS is None else f"{FAST_DEMO_SECONDS:g} s"
    print(f"Crazyflie 2.1 model, fast figure eight (1.5 m/s peak), MPC at 500 Hz, N = 15, "
          f"motor limits 0..1; {length} simulated from hover at rest ...")
    rows, _, files = ex.figure_eight("fast", duration=FAST_DEMO_SECONDS, out=out)
    return _report("", rows, ex.TRACKING_COLUMNS, files, start)


def figure_eight_slow(out=DEFAULT_OUT):
    """Crazyflie 2.1 slow figure eight (0.5 m/s), first 4 s: TinyMPC vs LQR vs OSQP, 500 Hz."""
    from .experiments import crazyflie as ex

    start = time.perf_counter()
    print("Crazyflie 2.1 model, slow figure eight (0.5 m/s peak), MPC at 500 Hz, N = 15 ...")
    rows, _, files = ex.figure_eight("slow", duration=4.0, out=out)
    return _report("", rows, ex.TRACKING_COLUMNS, files, start)


def attitude_recovery(out=DEFAULT_OUT):
    """Crazyflie 2.1 recovery from a 90 deg roll error: TinyMPC vs LQR vs OSQP, N = 15."""
    from .experiments import crazyflie as ex

    start = time.perf_counter()
    print("Crazyflie 2.1 model, recovery from a 90 deg roll error, MPC at 500 Hz, N = 15 ...")
    rows, _, files = ex.attitude_recovery(90.0, duration=1.5, out=out)
    return _report("", rows, ex.RECOVERY_COLUMNS, files, start)


def obstacle(out=DEFAULT_OUT):
    """Crazyflie 2.1 dodging a swinging ball while keeping to x <= 0, 100 Hz, N = 20."""
    from .experiments import crazyflie as ex

    start = time.perf_counter()
    print("Crazyflie 2.1 model, swinging-ball avoidance with the plane x <= 0, MPC at 100 Hz, "
          "N = 20 ...")
    rows, _, files = ex.obstacle_avoidance(out=out)
    return _report("", rows, ex.OBSTACLE_COLUMNS, files, start)


def _baselines(title, run, columns, out):
    start = time.perf_counter()
    print(title + " ...")
    rows, results, files = run(out)
    code = _report("", rows, columns, files, start)
    for res in results:
        crash = res.extra.get("crash")
        if crash is not None:
            print(f"{res.name}: crashed at t = {crash[0]:.2f} s ({crash[1]})")
    return code


_HARDER = ("harder plant: 30 ms motor lag, 4 ms delay, +3 % mass, +5 % inertia, noisy "
           "100 Hz estimates (seed 0)")


def recovery_baselines(out=DEFAULT_OUT):
    """90 deg roll recovery, harder plant: TinyMPC vs the firmware's PID, Mellinger, ..."""
    from .experiments import baselines as bl

    return _baselines("Crazyflie 2.1, recovery from a 90 deg roll error, 2 s; " + _HARDER
                      + "; TinyMPC 500 Hz N = 15 (also with the motor lag in its model), OSQP, "
                        "LQR + clipping, firmware PID, Mellinger and Brescianini",
                      lambda o: bl.attitude_recovery(out=o),
                      bl.FLIGHT_COLUMNS, out)


def figure_eight_baselines(out=DEFAULT_OUT):
    """Fast figure eight (1.5 m/s), harder plant: TinyMPC vs the firmware's controllers."""
    from .experiments import baselines as bl

    return _baselines("Crazyflie 2.1, fast figure eight (1.5 m/s peak), one period; " + _HARDER
                      + "; TinyMPC 500 Hz N = 15 (also with the motor lag in its model), OSQP, "
                        "LQR + clipping, firmware PID, Mellinger and Brescianini",
                      lambda o: bl.figure_eight("fast", out=o),
                      bl.FLIGHT_COLUMNS, out)


def obstacle_baselines(out=DEFAULT_OUT):
    """Swinging ball and plane x <= 0, harder plant: TinyMPC vs the firmware's controllers."""
    from .experiments import baselines as bl

    return _baselines("Crazyflie 2.1, swinging-ball avoidance with the plane x <= 0, 2.2 s; "
                      + _HARDER + "; TinyMPC 100 Hz N = 20 (also with the motor lag in its "
                                  "model), firmware PID, Mellinger, Brescianini (holding the "
                                  "hover point)",
                      lambda o: bl.obstacle(out=o), bl.OBSTACLE_COLUMNS, out)

def figure_eight_ltv(out=DEFAULT_OUT):
    """Crazyflie figure eight at 1.5 and 2.5 m/s: LTV MPC along the reference vs hover LTI."""
    from .experiments import ltv as lx

    start = time.perf_counter()
    print("Crazyflie 2.1 model, figure eight from the reference, MPC at 500 Hz, N = 15: the "
          "hover-LTI MPC against the LTV MPC linearized along the reference (RK4 Jacobians, "
          "solver.update(A=, B=, f=) every step) ...")
    files = []
    for speed in lx.DEMO_SPEEDS:
        rows, _, fs = lx.figure_eight_ltv(speed, start="reference", out=out)
        print(f"\n{speed:g} m/s peak, one period:")
        from .experiments.quadrotor import format_table
        print(format_table(rows, lx.LTV_COLUMNS))
        files += fs
    return _report("", [], None, files, start)


def rocket_landing(out=DEFAULT_OUT):
    """Rocket landing with thrust and glide-slope cones (the official example), exact."""
    import os

    from .experiments import rocket as rk

    start = time.perf_counter()
    print("Rocket landing (the official TinyMPC example's model, 20 Hz): thrust cone "
          "||u_xy|| <= 0.25 u_z, glide slope ||p_xy|| <= 0.5 p_z, box; every first input "
          "checked against Clarabel ...")
    records = {name: rk.landing(name) for name in rk.CONFIGS}
    print(rk.format_summary([rec["summary"] for rec in records.values()]))
    os.makedirs(out, exist_ok=True)
    path = rk.plot(records, os.path.join(out, "rocket_landing.png"))
    print(f"\n{time.perf_counter() - start:.1f} s wall time")
    print(f"plot written to {path}")
    return 0


DEMOS = {
    "attitude-recovery-baselines": recovery_baselines,
    "figure-eight-baselines": figure_eight_baselines,
    "obstacle-baselines": obstacle_baselines,
    "figure-eight": figure_eight_fast,
    "figure-eight-slow": figure_eight_slow,
    "figure-eight-ltv": figure_eight_ltv,
    "attitude-recovery": attitude_recovery,
    "obstacle": obstacle,
    "double-integrator": double_integrator,
    "rocket": rocket_landing,
}
DEFAULT = "attitude-recovery-baselines"


def run_demo(name=None, list_only=False, out=DEFAULT_OUT):
    """Run the demo ``name`` (default :data:`DEFAULT`) writing plots to ``out``, or list them."""
    if list_only:
        for key, fn in DEMOS.items():
            mark = " (default)" if key == DEFAULT else ""
            print(f"{key:20s} {fn.__doc__.strip().splitlines()[0]}{mark}")
        return 0
    name = name or DEFAULT
    if name not in DEMOS:
        print(f"unknown demo {name!r}; choose from: {', '.join(DEMOS)}")
        return 2
    return DEMOS[name](out=out)
