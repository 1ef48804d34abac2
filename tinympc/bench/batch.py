"""Batch benchmark: many solves of one problem (:func:`tinympc.solve_batch`).

``python -m tinympc bench --batch [--states K] [--doc docs/batch.md]`` solves the benchmark's
quadrotor (:func:`tinympc.bench.problems.quadrotor_problem`: n = 12, m = 4, N = 20, motor
input box) from K initial states, cold started, in four ways, and reports the time per
solve of each:

- ``loop``: a Python loop of ``TinyMPC.solve`` on one core (``warm_start=False``, so each
  solve starts cold, as a batch's do);
- ``batch w=1`` and ``w=2``: ``solve_batch(workers=1)`` and ``workers=2`` (threads);
- ``dask``: ``solve_batch(client=...)`` on a ``LocalCluster`` of 2 worker processes (one
  thread each) started here, and its overhead per chunk:
  ``(workers * wall time - sum of the chunks' solve times) / chunks``.

Two sets of initial states: ``near hover`` (small deviations: the input box is rarely
active, the solve is cheap and the Python call's cost matters) and ``kicked`` (deviations
that saturate the motors: the polish's factorisations dominate a solve). Every way's
results are checked identical (bit for bit) to the loop's. Times: each way's minimum over
``--repeat`` runs; ``wall time`` of the whole call, setup included.
"""

import os
import sys
import time
from types import SimpleNamespace

import numpy as np

from . import common, problems, report

DOC_BEGIN = "<!-- batch bench begin -->"
DOC_END = "<!-- batch bench end -->"
#: Initial-state sets: name -> standard deviation of every state component.
STATE_SETS = (("near hover", 0.05), ("kicked", 0.5))


def _problem():
    import tinympc
    bp = problems.quadrotor_problem(steps=10)
    return tinympc.MPCProblem(**bp.data), bp.data["u_max"]


def _loop(problem, X0):
    """The Python loop of cold-started solves, as a result like solve_batch's."""
    import tinympc
    start = time.perf_counter()
    solver = tinympc.TinyMPC(problem, warm_start=False)
    sols = [solver.solve(x0) for x0 in X0]
    return SimpleNamespace(wall_time=time.perf_counter() - start, u=np.array([s.u for s in sols]),
                           iterations=np.array([s.iterations for s in sols]))


def _fastest(ways, repeat):
    """Each way's fastest of ``repeat`` runs, the ways taking turns in every round (so that
    a change of the machine's load hits them alike); ``cpu_time``: this process's CPU
    seconds over the run (every thread's)."""
    best = {}
    for _ in range(repeat):
        for key, fn in ways.items():
            cpu = time.process_time()
            res = fn()
            res.cpu_time = time.process_time() - cpu
            if key not in best or res.wall_time < best[key].wall_time:
                best[key] = res
    return best


def _dask_client(workers):
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        return None, None
    cluster = LocalCluster(n_workers=workers, processes=True, threads_per_worker=1,
                           host="127.0.0.1", dashboard_address=None, silence_logs=50)
    return Client(cluster), cluster


def run(options):
    """Rows of the table: one per state set."""
    import tinympc
    problem, u_max = _problem()
    rng = np.random.default_rng(options.seed)
    client, cluster = _dask_client(2) if options.dask else (None, None)
    rows = []
    try:
        if client is not None:   # the workers import tinympc once, before timing
            tinympc.solve_batch(problem, np.zeros((4, problem.n)), client=client)
        for name, scale in STATE_SETS:
            X0 = scale * rng.standard_normal((options.states, problem.n))
            ways = {"loop": lambda: _loop(problem, X0)}
            for w in options.workers:
                ways[f"w{w}"] = lambda w=w: tinympc.solve_batch(problem, X0, workers=w)
            if client is not None:
                ways["dask"] = lambda: tinympc.solve_batch(problem, X0, client=client)
            best = _fastest(ways, options.repeat)
            loop = best["loop"]
            row = dict(states=name, K=len(X0), iterations=float(np.mean(loop.iterations)),
                       active=float(np.mean(np.any(np.isclose(loop.u[:, 0], u_max)
                                                   | np.isclose(loop.u[:, 0], -u_max), axis=1))),
                       identical=all(np.array_equal(r.u, loop.u) for r in best.values()))
            for key, res in best.items():
                row[key] = res.wall_time / len(X0)
                row[key + "_cpu"] = res.cpu_time / len(X0)
            if "dask" in best:
                res = best["dask"]
                row["dask_chunks"] = len(res.chunk_times)
                row["dask_overhead"] = ((res.workers * res.wall_time - sum(res.chunk_times))
                                        / len(res.chunk_times))
            rows.append(row)
            if not options.quiet:
                print(f"[batch] {name}: done", flush=True)
    finally:
        if client is not None:
            client.close()
            cluster.close()
    return rows


def _us(seconds):
    return f"{seconds * 1e6:.1f}"


def format_table(rows, workers):
    """Times per solve in µs, wall (CPU of this process, every thread) and ratios."""
    head = ["initial states", "K", "iterations (mean)", "box active at u_1",
            "loop µs/solve (CPU)"]
    head += [f"batch w={w} µs/solve (CPU) ÷ loop" for w in workers]
    head.append(f"speedup w={workers[-1]} / w={workers[0]}")
    dask = any("dask" in r for r in rows)
    if dask:
        head += ["dask 2 procs µs/solve", "dask overhead / chunk"]
    head.append("identical to the loop")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["states"], str(r["K"]), f"{r['iterations']:.1f}", f"{r['active']:.0%}",
                 f"{_us(r['loop'])} ({_us(r['loop_cpu'])})"]
        cells += [f"{_us(r[f'w{w}'])} ({_us(r[f'w{w}_cpu'])}) ÷ {r[f'w{w}'] / r['loop']:.2f}"
                  for w in workers]
        cells.append(f"{r[f'w{workers[0]}'] / r[f'w{workers[-1]}']:.2f}x")
        if dask:
            cells += ([_us(r["dask"]), f"{r['dask_overhead'] * 1e3:.1f} ms "
                                       f"({r['dask_chunks']} chunks)"] if "dask" in r
                      else ["n/a", "n/a"])
        cells.append("yes" if r["identical"] else "NO")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def targets(rows, workers, cores):
    """The targets of issue 15, met or missed, per state set."""
    out = []
    for r in rows:
        ratio = r[f"w{workers[0]}"] / r["loop"]
        cpu = r[f"w{workers[0]}_cpu"] / r["loop_cpu"]
        speed = r[f"w{workers[0]}"] / r[f"w{workers[-1]}"]
        goal = 0.8 * min(cores, workers[-1])
        out.append(f"- {r['states']}: batch (w={workers[0]}) / loop = {ratio:.2f} wall time, "
                   f"{cpu:.2f} CPU time (target <= 0.5: "
                   f"{'met' if max(ratio, cpu) <= 0.5 else 'missed'}); "
                   f"threads w={workers[-1]} speedup "
                   f"{speed:.2f}x (target >= {goal:.1f}x: {'met' if speed >= goal else 'missed'}; "
                   f"CPU time w={workers[-1]} / w={workers[0]} = "
                   f"{r[f'w{workers[-1]}_cpu'] / r[f'w{workers[0]}_cpu']:.2f}: the work the "
                   f"threads add)")
    return "\n".join(out) + "\n"


def parse_args(argv=None):
    p = report.sub_parser("python -m tinympc bench --batch", __doc__, "--batch", DOC_BEGIN, DOC_END,
                          "docs/batch.md")
    p.add_argument("--states", type=int, default=None,
                   help="initial states per set (default 10000, 1000 with --quick)")
    p.add_argument("--quick", action="store_true", help="1000 states, one run")
    p.add_argument("--workers", default="1,2", help="thread counts to time (default 1,2)")
    p.add_argument("--no-dask", dest="dask", action="store_false",
                   help="skip the Dask LocalCluster (also skipped without dask.distributed)")
    p.add_argument("--repeat", type=int, default=None,
                   help="runs of each way, the fastest kept (default 3, 1 with --quick)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    options = p.parse_args(argv)
    if options.states is None:
        options.states = 1000 if options.quick else 10000
    if options.repeat is None:
        options.repeat = 1 if options.quick else 3
    try:
        options.workers = tuple(int(s) for s in options.workers.split(",") if s.strip())
    except ValueError:
        p.error(f"--workers: comma-separated positive integers, got {options.workers!r}")
    if not options.workers or min(options.workers) < 1:
        p.error(f"--workers: comma-separated positive integers, got {options.workers!r}")
    if options.states < 1 or options.repeat < 1:
        p.error("--states and --repeat: must be at least 1")
    return options


def main(argv=None):
    """``python -m tinympc bench --batch``: print the table (and write it into ``--doc``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    options = parse_args(argv)
    command = " ".join(["python -m tinympc bench --batch"] + [a for a in argv if a != "--batch"])
    start = time.perf_counter()
    try:
        load_start = " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        load_start = None
    rows = run(options)
    table = format_table(rows, options.workers)
    info = common.machine_info()
    text = "\n".join([
        report.machine_markdown(info, {"c_engine"}, load_start),
        f"Run: `{command}`, {time.perf_counter() - start:.0f} s; quadrotor n = 12, m = 4, "
        f"N = 20; times per "
        f"solve = wall time of the call / K, the fastest of {options.repeat} run(s).", "",
        table, "", "Targets (issue 15):", "", targets(rows, options.workers, info["cores"])])
    print(text)
    if options.doc:
        report.update_doc(options.doc, text, {}, begin=DOC_BEGIN, end=DOC_END)
        print(f"doc: {options.doc}")
    return 0 if all(r["identical"] for r in rows) else 1
