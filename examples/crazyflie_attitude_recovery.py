"""Recovery of the Crazyflie 2.1 model from a 90 deg attitude error (TinyMPC paper, Sec. V).

MPC at 500 Hz, N = 15; TinyMPC against LQR with input clipping and OSQP. Writes
attitude_recovery_90deg.png and prints the metrics table.

    python examples/crazyflie_attitude_recovery.py [--out DIR] [--angle DEG] [--duration S]
"""

import argparse
import time

from tinympc.experiments import crazyflie as ex
from tinympc.experiments.quadrotor import format_table


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="tinympc_demo_output")
    ap.add_argument("--angle", type=float, default=90.0)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--engine", default="auto")
    args = ap.parse_args(argv)
    start = time.perf_counter()
    rows, _, files = ex.attitude_recovery(args.angle, duration=args.duration, engine=args.engine,
                                          out=args.out)
    print(f"\nRecovery from a {args.angle:g} deg roll error, 500 Hz, N = 15 "
          f"({time.perf_counter() - start:.1f} s wall)")
    print(format_table(rows, ex.RECOVERY_COLUMNS))
    print("plot:", *files)


if __name__ == "__main__":
    main()
