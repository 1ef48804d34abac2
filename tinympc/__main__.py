"""Command line: ``python -m tinympc demo``, ``bench`` and ``experiments``."""

import argparse
import sys

from .demos import DEFAULT_OUT

DESCRIPTION = ("The command line of tinympc: 'demo' runs a demo MPC problem, 'bench' "
               "benchmarks TinyMPC against OSQP (on this machine, or with --mcu on an emulated "
               "Cortex-M4F; --batch: many solves at once).")


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m tinympc", description=DESCRIPTION)
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run a demo MPC problem and print the results")
    demo.add_argument("name", nargs="?", default=None, help="which demo (see --list)")
    demo.add_argument("--list", action="store_true", help="list the demos")
    demo.add_argument("--out", default=DEFAULT_OUT,
                      help=f"folder for plot files (default {DEFAULT_OUT})")
    sub.add_parser("bench", help="benchmark against OSQP (--mcu: the generated C code on an "
                                 "emulated Cortex-M4F; --batch: solve_batch on threads and "
                                 "Dask; bench --help lists the options)",
                   add_help=False)
    sub.add_parser("experiments", help="run the Crazyflie experiments of docs/experiments.md "
                                       "(--doc FILE writes their tables into FILE)",
                   add_help=False)
    args, rest = parser.parse_known_args(argv)
    if args.command == "demo":
        from .demos import run_demo
        return run_demo(args.name, list_only=args.list, out=args.out)
    if args.command == "bench":
        from .bench import main as bench_main
        return bench_main(rest)
    if args.command == "experiments":
        from .experiments.document import main as experiments_main
        return experiments_main(rest)
    return 2


if __name__ == "__main__":
    sys.exit(main())
