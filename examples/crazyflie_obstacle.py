"""Dynamic obstacle avoidance with the Crazyflie 2.1 model (TinyMPC paper, Sec. V).

A ball on a swinging stick passes through the hover point; at every MPC step it is
re-linearized into one halfspace per knot point, plus the plane x <= 0. MPC at 100 Hz,
N = 20. Writes obstacle_avoidance.png and prints the metrics table.

    python examples/crazyflie_obstacle.py [--out DIR] [--duration S] [--engine auto|c|numpy]
"""

import argparse
import time

from tinympc.experiments import crazyflie as ex
from tinympc.experiments.quadrotor import format_table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="tinympc_demo_output")
    ap.add_argument("--duration", type=float, default=2.2)
    ap.add_argument("--engine", default="auto")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    rows, _, files = ex.obstacle_avoidance(duration=args.duration, engine=args.engine,
                                           out=args.out)
    print(f"\nSwinging-ball avoidance with the plane x <= 0, 100 Hz, N = 20 "
          f"({time.perf_counter() - start:.1f} s wall)")
    print(format_table(rows, ex.OBSTACLE_COLUMNS))
    print("plot:", *files)


if __name__ == "__main__":
    main()
