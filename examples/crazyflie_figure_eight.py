"""Figure-eight tracking with the Crazyflie 2.1 model: slow and fast (TinyMPC paper, Sec. V).

MPC at 500 Hz, N = 15, motor limits 0..1; TinyMPC against LQR with input clipping and
against the same MPC solved by OSQP. Writes figure_eight_slow.png and
figure_eight_fast.png and prints a metrics table per speed.

    python examples/crazyflie_figure_eight.py [--out DIR] [--speed slow|fast|both]
        [--duration SECONDS] [--engine auto|c|numpy]
"""

import argparse
import time

from tinympc.experiments import crazyflie as ex
from tinympc.experiments.quadrotor import format_table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="tinympc_demo_output")
    ap.add_argument("--speed", default="both", choices=["slow", "fast", "both"])
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated seconds (default: one period of the figure eight)")
    ap.add_argument("--engine", default="auto")
    args = ap.parse_args(argv)
    for speed in (["slow", "fast"] if args.speed == "both" else [args.speed]):
        start = time.perf_counter()
        rows, _, files = ex.figure_eight(speed, duration=args.duration, engine=args.engine,
                                         out=args.out)
        print(f"\nFigure eight, {speed} ({ex.SPEEDS[speed]} m/s peak), 500 Hz, N = 15 "
              f"({time.perf_counter() - start:.1f} s wall)")
        print(format_table(rows, ex.TRACKING_COLUMNS))
        print("plot:", *files)


if __name__ == "__main__":
    main()
