"""LTV MPC on the Crazyflie 2.1 model: the figure eight linearized along the reference.

The hover-LTI MPC against an LTV MPC whose A_k, B_k, f_k are the RK4 step's Jacobians at the
reference (tinympc/experiments/ltv.py); every 500 Hz step passes the horizon window's data
to ``solver.update(A=..., B=..., f=..., x_ref=..., u_ref=...)`` and solves. Prints the
tracking table and writes figure_eight_ltv_*.png.

    python examples/crazyflie_ltv_figure_eight.py [--out DIR] [--speed M_PER_S ...]
        [--start reference|rest] [--duration SECONDS] [--engine auto|c|numpy]
"""

import argparse
import time

from tinympc.experiments import ltv as lx
from tinympc.experiments.quadrotor import format_table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="tinympc_demo_output")
    ap.add_argument("--speed", type=float, nargs="+", default=list(lx.DEMO_SPEEDS),
                    help="peak speeds in m/s (default: 1.5 2.5)")
    ap.add_argument("--start", default="reference", choices=["reference", "rest"])
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds (default: one period of the figure eight)")
    ap.add_argument("--engine", default="auto")
    args = ap.parse_args(argv)
    for speed in args.speed:
        start = time.perf_counter()
        rows, _, files = lx.figure_eight_ltv(speed, duration=args.duration, engine=args.engine,
                                             out=args.out, start=args.start)
        print(f"\nFigure eight, {speed:g} m/s peak, from {args.start}, 500 Hz, N = 15 "
              f"({time.perf_counter() - start:.1f} s wall)")
        print(format_table(rows, lx.LTV_COLUMNS))
        print("plot:", *files)


if __name__ == "__main__":
    main()
