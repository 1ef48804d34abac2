"""The TinyMPC paper's three Crazyflie experiments against the firmware's controllers.

On the harder plant (motor lag, delay, mass/inertia mismatch, noisy 100 Hz estimates;
tinympc.models.plant.HARDER): TinyMPC (also with the motor lag in its model), OSQP and
LQR + clipping against the firmware's cascaded PID, Mellinger and Brescianini controllers
(tinympc.experiments.firmware). Prints a table per experiment and writes the plots
(trajectories, pre-clip motor commands against the limits).

    python examples/crazyflie_baselines.py [--out DIR] [--seed N]
        [--experiment figure-eight|recovery|obstacle|all] [--nominal]
"""

import argparse
import time

from tinympc.demos import DEFAULT_OUT
from tinympc.experiments import baselines as bl
from tinympc.experiments.quadrotor import format_table
from tinympc.models.plant import HARDER, NOMINAL

EXPERIMENTS = {
    "figure-eight": (lambda **kw: bl.figure_eight("fast", **kw), bl.FLIGHT_COLUMNS,
                     "fast figure eight (1.5 m/s peak), one period"),
    "recovery": (lambda **kw: bl.attitude_recovery(90.0, **kw), bl.FLIGHT_COLUMNS,
                 "recovery from a 90 deg roll error, 2 s"),
    "obstacle": (bl.obstacle, bl.OBSTACLE_COLUMNS, "swinging ball and the plane x <= 0, 2.2 s"),
}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=DEFAULT_OUT,
                    help=f"folder for the plots (default {DEFAULT_OUT}, git-ignored)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the plant's noise")
    ap.add_argument("--experiment", default="all", choices=["all", *EXPERIMENTS])
    ap.add_argument("--nominal", action="store_true",
                    help="fly the nominal plant (the model, exact state) instead")
    args = ap.parse_args(argv)
    conditions = NOMINAL if args.nominal else HARDER
    names = list(EXPERIMENTS) if args.experiment == "all" else [args.experiment]
    for name in names:
        run, columns, title = EXPERIMENTS[name]
        start = time.perf_counter()
        rows, _, files = run(conditions=conditions, seed=args.seed, out=args.out)
        print(f"\n{title}, {'nominal' if args.nominal else 'harder'} plant, seed {args.seed} "
              f"({time.perf_counter() - start:.1f} s wall)")
        print(format_table(rows, columns))
        print("plot:", *files)


if __name__ == "__main__":
    main()
