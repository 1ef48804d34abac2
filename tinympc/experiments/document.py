"""``python -m tinympc experiments``: run the experiments of docs/experiments.md, print
their tables and, with ``--doc FILE``, write them into FILE.

Each section's result block sits between its own marker lines,
``<!-- experiments <key> begin -->`` and ``<!-- experiments <key> end -->`` (the keys are
those of :data:`SECTIONS`), and is replaced by :func:`tinympc.bench.report.update_doc`,
the function behind ``bench --doc``; the PNG plots are written to ``--out`` (default: the
``img`` folder next to the document; with ``--doc`` small palette PNGs,
:func:`tinympc.experiments.plots.doc_style`) and linked from the blocks. Every number in a block
is computed here from the closed loops and the returned solutions
(:func:`tinympc.experiments.quadrotor.solution_checks`).
"""

import argparse
import contextlib
import datetime
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from ..bench import report
from ..models import crazyflie as cf
from . import baselines as bl
from . import crazyflie as ex
from . import plots
from . import quadrotor as qx

TRACKING_DOC = ["controller", "rmse_m", "rmse_after_1s_m", "max_err_m", "max_tilt_deg",
                "u_violation", "saturated_pct", "iters_mean", "iters_max", "solve_ms_mean",
                "max_du_vs_osqp", "not_solved", "steps", "polished", "at_budget",
                "mpc_u_violation"]
RECOVERY_DOC = ["controller", "max_err_m", "min_height_m", "final_err_m", "u_violation",
                "saturated_pct", "iters_mean", "iters_max", "solve_ms_mean", "not_solved",
                "steps", "polished", "at_budget", "mpc_u_violation"]
OBSTACLE_DOC = ["controller", "min_clearance_m", "penetration_m", "plane_violation_m",
                "final_err_m", "iters_mean", "iters_max", "solve_ms_mean", "not_solved",
                "infeasible", "steps", "polished", "at_budget", "at_budget_polished",
                "mpc_u_violation", "mpc_sphere_violation", "mpc_plane_violation",
                "stage2_infeasible", "stage2_least_violation"]
SETTINGS_DOC = ["controller", "rmse_m", "iters_mean", "iters_max", "solve_ms_mean",
                "max_du_vs_osqp", "not_solved", "polished", "mpc_u_violation"]

#: Budgets of the obstacle experiment's two runs (the first is the experiment's own).
OBSTACLE_BUDGETS = (100, 1000)


def markers(key):
    return f"<!-- experiments {key} begin -->", f"<!-- experiments {key} end -->"


def _engine_name():
    from ..solver import TinyMPC
    return TinyMPC(cf.hover_problem(0.002, 15))._engine.__name__.rsplit(".", 1)[-1]


def _first_and_warm(res):
    it = res.iterations
    warm = it[1:] if len(it) > 1 else it
    return (f"first (cold) step {it[0]} iterations; the warm-started steps after it: median "
            f"{np.median(warm):g}, max {np.max(warm)}")


def _saturation(res):
    sat = np.flatnonzero(np.any((res.applied > 1.0 - 1e-3) | (res.applied < 1e-3), axis=1))
    if not len(sat):
        return "no motor at a limit"
    return (f"a motor at a limit on {len(sat)} steps, the last one at "
            f"t = {1e3 * res.times[sat[-1]]:.0f} ms")


def figure_eight(speed, out, duration=None):
    rows, results, files = ex.figure_eight(speed, duration=duration, out=out)
    res = results[0]
    ref = qx.FigureEight.with_peak_speed(ex.SPEEDS[speed])
    ref_tilt = np.degrees(np.arctan(np.max(np.linalg.norm(
        ref.derivatives(np.linspace(0, ref.period, 4001))[2], axis=1)) / cf.DEFAULT_PARAMETERS.gravity))
    text = [f"{speed.capitalize()} ({ex.SPEEDS[speed]:g} m/s peak, one period = "
            f"{ref.period:.2f} s, {len(res.iterations)} steps; the reference itself needs up to "
            f"{ref_tilt:.0f} deg of tilt):", "",
            qx.markdown_table(rows, TRACKING_DOC),
            f"TinyMPC: {_first_and_warm(res)}; {_saturation(res)}."]
    label = {"fast": "fast figure eight", "slow": "slow figure eight"}[speed]
    return "\n".join(text), {label: f for f in files}, rows, results


def engines_check(fast_results):
    """The fast figure eight's TinyMPC loop again with the NumPy engine."""
    rows, results, _ = ex.figure_eight("fast", controllers=("tinympc",), engine="numpy",
                                       check_osqp=False)
    c, py = fast_results[0], results[0]
    diff = float(np.max(np.abs(c.states - py.states)))
    same_iters = int(np.sum(c.iterations == py.iterations))
    return (f"NumPy engine, fast figure eight (TinyMPC only): solve mean "
            f"{rows[0]['solve_ms_mean']:.3f} ms per step; closed-loop states within "
            f"{diff:.1e} of the compiled core's, the same iteration count on {same_iters} of "
            f"{len(c.iterations)} steps, {rows[0]['polished']} steps polished.")


def recovery(out):
    rows, results, files = ex.attitude_recovery(90.0, duration=2.0, out=out)
    text = [qx.markdown_table(rows, RECOVERY_DOC),
            f"TinyMPC: {_first_and_warm(results[0])}; max position error "
            f"{100 * rows[0]['max_err_m']:.1f} cm."]
    return "\n".join(text), {"attitude recovery": f for f in files}, rows


def _worst_of(checks, row):
    """Largest violation of halfspace ``row`` by the returned solutions of ``checks``."""
    return max([0.0] + [float(c["x_row_violation"][row]) for c in checks])


def _worst(res, row, polished):
    """Largest violation of halfspace ``row`` by the (un)polished returned solutions."""
    return _worst_of([c for c in res.extra["checks"] if c["polished"] == polished], row)


def _count(items):
    return ", ".join(f"{items.count(s)} {s}" for s in sorted(set(items)))


def obstacle(out):
    rows, texts, files = [], [], {}
    for budget in OBSTACLE_BUDGETS:
        got, results, f = ex.obstacle_avoidance(
            out=out if budget == OBSTACLE_BUDGETS[0] else None,
            settings=dict(ex.OBSTACLE_SETTINGS, max_iter=budget))
        row, res = got[0], results[0]
        row["controller"] = f"TinyMPC, max_iter {budget}"
        rows.append(row)
        if f:
            files["obstacle avoidance"] = f[0]
        hover = np.asarray(ex.OBSTACLE["hover"])
        k = int(np.argmin(res.extra["distance"]))
        statuses = {s: res.statuses.count(s) for s in sorted(set(res.statuses))}
        unpolished = _count([c["status"] for c in res.extra["checks"] if not c["polished"]])
        forced = np.any(res.extra["stage2_least_violation"] > 0, axis=1)
        on_forced = _count([s for s, f in zip(res.statuses, forced) if f])
        rest = [c for c, f in zip(res.extra["checks"], forced) if not f]
        texts.append(
            f"- max_iter {budget}: closest approach {res.extra['distance'][k]:.4f} m at "
            f"t = {res.times[k]:.2f} s (safety distance {res.extra['safe_distance']:.2f} m); "
            f"rise up to {100 * np.max(res.positions[:, 2] - hover[2]):.1f} cm, sideways up "
            f"to {100 * np.max(np.abs(res.positions[:, 1] - hover[1])):.1f} cm; statuses "
            + ", ".join(f"{n} {s}" for s, n in statuses.items())
            + f"; worst MPC sphere / plane violation by the polished solutions "
            f"{_worst(res, 0, True):.1e} / {_worst(res, 1, True):.1e} m, by the "
            f"{row['steps'] - row['polished']} unpolished ones ({unpolished or 'none'}) "
            f"{_worst(res, 0, False):.1e} / {_worst(res, 1, False):.1e} m; statuses on the "
            f"{int(np.sum(forced))} steps infeasible at stage 2: {on_forced or 'none'}; worst MPC "
            f"sphere / plane violation on the other {len(rest)} steps "
            f"{_worst_of(rest, 0):.1e} / {_worst_of(rest, 1):.1e} m.")
    return "\n".join([qx.markdown_table(rows, OBSTACLE_DOC), *texts]), files, rows


def settings_check():
    """The fast figure eight's TinyMPC with the dual tolerance and polishing varied."""
    variants = [("experiment settings", {}),
                ("rel_dua_tol 1e-4", dict(rel_dua_tol=1e-4)),
                ("polishing off", dict(polishing=False)),
                ("polishing off, rel_dua_tol 1e-4", dict(polishing=False, rel_dua_tol=1e-4))]
    rows = []
    for label, change in variants:
        got, _, _ = ex.figure_eight("fast", controllers=("tinympc",),
                                    settings=dict(ex.TINYMPC_SETTINGS, **change))
        got[0]["controller"] = f"TinyMPC, {label}"
        rows.append(got[0])
    return qx.markdown_table(rows, SETTINGS_DOC), rows


# ------------------------------------------------- against the firmware's controllers
BASELINE_DOC = ["controller", "crash", "max_err_m", "rmse_m", "u_violation", "outside_pct",
                "saturated_pct", "iters_mean", "iters_max", "iters_max_warm", "solve_ms_mean",
                "not_solved", "steps", "polished", "mpc_u_violation"]
BASELINE_OBSTACLE_DOC = ["controller", "crash", "min_clearance_m", "penetration_m",
                         "plane_violation_m", "max_err_m", "u_violation", "outside_pct",
                         "iters_mean", "iters_max", "not_solved", "steps", "polished",
                         "at_budget", "stage2_infeasible"]
#: Seeds of the recovery's repeat (the noise; the plant is the same).
RECOVERY_SEEDS = (0, 1, 2, 3, 4)
#: Seeds of the figure eight's iteration count.
FIGURE_EIGHT_SEEDS = (0, 1, 2)


def plant_table():
    """The harder plant's conditions, from :data:`tinympc.models.plant.HARDER`."""
    from ..models.plant import HARDER
    c = HARDER
    rows = [("motor time constant (first order)", f"{1e3 * c.motor_time_constant:g} ms"),
            ("command delay", f"{1e3 * c.delay:g} ms"),
            ("estimate updates (motion capture)", f"{c.mocap_rate:g} Hz; between them position "
             "predicted with the estimated velocity, attitude integrated with the gyro"),
            ("noise (std): position, velocity, attitude, gyro",
             f"{1e3 * c.position_noise:g} mm, {1e2 * c.velocity_noise:g} cm/s, "
             f"{np.degrees(c.attitude_noise):g} deg, {c.gyro_noise:g} rad/s"),
            ("plant mass, inertia vs the controllers' model",
             f"{100 * c.mass_error:+g} %, {100 * c.inertia_error:+g} %"),
            ("integration", f"RK4 steps of at most {1e3 * c.max_step:g} ms, motors exact")]
    return "| condition | value |\n|---|---|\n" + "".join(f"| {a} | {b} |\n" for a, b in rows)


def _crash_lines(rows):
    crashed = [f"{r['controller']} at {r['crash']}" for r in rows if r["crash"] != "no"]
    return "crashed: " + ("; ".join(crashed) if crashed else "none") + "."


def _row(rows, name):
    return next(r for r in rows if r["controller"] == name)


def baselines_figure_eight(out):
    rows, results, files = bl.figure_eight("fast", out=out)
    mpc = _row(rows, "TinyMPC")
    lines = ["| seed | " + " | ".join(f"{n}: iters max after 1st, steps > 7" for n in
                                       ("TinyMPC", "TinyMPC, motor lag in model")) + " |",
             "|---|---|---|"]
    for seed in FIGURE_EIGHT_SEEDS:
        got = results if seed == 0 else bl.figure_eight(
            "fast", controllers=("tinympc", "tinympc-motors"), seed=seed)[1]
        cells = []
        for name in ("TinyMPC", "TinyMPC, motor lag in model"):
            it = next(r for r in got if r.name == name).iterations[1:]
            cells.append(f"{int(np.max(it))}, {int(np.sum(it > 7))}")
        lines.append(f"| {seed} | " + " | ".join(cells) + " |")
    text = [f"Fast figure eight (1.5 m/s peak), one period ({len(results[0].iterations)} steps "
            "at 500 Hz), from hover at rest at its centre; seed 0:", "",
            qx.markdown_table(rows, BASELINE_DOC),
            f"TinyMPC: {_first_and_warm(results[0])}; {_crash_lines(rows)}", "",
            "Iterations per step after the first (the issue's target: at most 7) with the noise "
            f"seeds {', '.join(map(str, FIGURE_EIGHT_SEEDS))}:", "", "\n".join(lines) + "\n"]
    return "\n".join(text), {"baselines, fast figure eight": f for f in files}, rows


def baselines_recovery(out):
    rows, results, files = bl.attitude_recovery(90.0, duration=2.0, out=out)
    kinds = ("tinympc", "tinympc-motors", "lqr", "pid", "mellinger", "brescianini")
    repeat = {}
    for seed in RECOVERY_SEEDS:
        got, _, _ = bl.attitude_recovery(90.0, duration=2.0, controllers=kinds, seed=seed)
        for r in got:
            repeat.setdefault(r["controller"], []).append(r)
    lines = ["| controller | crashes | max err median [m] | max err worst [m] | max u viol worst |",
             "|---|---|---|---|---|"]
    for name, got in repeat.items():
        errs = [r["max_err_m"] for r in got]
        lines.append(f"| {name} | {sum(r['crashed_bool'] for r in got)} of {len(got)} | "
                     f"{np.median(errs):.4f} | {np.max(errs):.4f} | "
                     f"{max(r['u_violation'] for r in got):.1e} |")
    text = ["Recovery from a 90 deg roll error at the hover point (1 m), 2 s at 500 Hz; seed 0:",
            "", qx.markdown_table(rows, BASELINE_DOC),
            f"TinyMPC: {_first_and_warm(results[0])}; {_crash_lines(rows)}", "",
            f"The same with the noise seeds {', '.join(map(str, RECOVERY_SEEDS))} (crashes are "
            "counted, the errors are up to the crash):", "", "\n".join(lines) + "\n"]
    return "\n".join(text), {"baselines, attitude recovery": f for f in files}, rows


def baselines_obstacle(out):
    from dataclasses import replace
    from ..models.plant import HARDER, NOMINAL
    rows, _, files = bl.obstacle(out=out)
    text = ["Swinging ball and the plane x <= 0, 2.2 s; TinyMPC at 100 Hz with its budget of "
            f"{ex.OBSTACLE_SETTINGS['max_iter']} iterations, the firmware's controllers at "
            "500 Hz holding the hover point; seed 0:", "",
            qx.markdown_table(rows, BASELINE_OBSTACLE_DOC), _crash_lines(rows), "",
            "TinyMPC alone, each effect of the harder plant and the iteration budget varied "
            "(last rows: with the motor lag in its model):",
            ""]
    variants = [("nominal plant (the model, exact state)", NOMINAL),
                ("harder plant", HARDER),
                ("harder plant without motor lag", replace(HARDER, motor_time_constant=0.0)),
                ("harder plant with a 15 ms motor lag", replace(HARDER, motor_time_constant=0.015)),
                ("harder plant without delay", replace(HARDER, delay=0.0)),
                ("harder plant, exact state", replace(HARDER, mocap_rate=None)),
                ("harder plant without mass/inertia error",
                 replace(HARDER, mass_error=0.0, inertia_error=0.0))]
    variants = [(label, c, "tinympc") for label, c in variants]
    variants.append(("harder plant, TinyMPC with the motor lag in its model", HARDER,
                     "tinympc-motors"))
    ablation = []
    for label, conditions, kind in variants:
        for budget in (ex.OBSTACLE_SETTINGS["max_iter"], 1000):
            got, _, _ = bl.obstacle(controllers=(kind,), conditions=conditions,
                                    settings=dict(ex.OBSTACLE_SETTINGS, max_iter=budget))
            got[0]["controller"] = f"{label}, max_iter {budget}"
            ablation.append(got[0])
    text.append(qx.markdown_table(ablation, BASELINE_OBSTACLE_DOC))
    names = {f: "baselines, obstacle, " + ("TinyMPC" if f.endswith("tinympc.png") else
                                           "TinyMPC with the motor lag in its model")
             for f in files}
    return "\n".join(text), {v: k for k, v in names.items()}, rows + ablation


def demo_times():
    """Wall time of ``python -m tinympc demo NAME`` for every demo (a new process each)."""
    from ..demos import DEMOS, DEFAULT
    lines = ["| command | wall time [s] |", "|---|---|"]
    times = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in DEMOS:
            cmd = [sys.executable, "-m", "tinympc", "demo"] + ([] if name == DEFAULT else [name])
            start = time.perf_counter()
            subprocess.run(cmd + ["--out", tmp], check=True, stdout=subprocess.DEVNULL)
            times[name] = time.perf_counter() - start
            lines.append(f"| `python -m tinympc demo{'' if name == DEFAULT else ' ' + name}` | "
                         f"{times[name]:.1f} |")
    return "\n".join(lines) + "\n", times


def _load():
    try:
        return " ".join(f"{v:.2f}" for v in os.getloadavg())
    except OSError:
        return "unknown"


def ltv(out):
    """The LTV MPC against the hover-LTI MPC on the figure eight (:mod:`.ltv`)."""
    from . import ltv as lx

    text, files = [], {}
    for speed in lx.DEMO_SPEEDS:
        rows, results, fs = lx.figure_eight_ltv(speed, start="reference", out=out)
        ref = qx.FigureEight.with_peak_speed(speed)
        text += [f"{speed:g} m/s peak, one period ({ref.period:.2f} s, "
                 f"{len(results[0].iterations)} steps), starting on the reference:", "",
                 qx.markdown_table(rows, lx.LTV_COLUMNS), ""]
        files.update({f"figure eight LTV {speed:g} m/s": f for f in fs})
    return "\n".join(text), files


def run(doc=None, out=None, demos=True, log=print, only=None):
    """Run every section (or the keys in ``only``); returns ``{key: (markdown, files)}`` and
    writes ``doc`` if given."""
    if out is None:
        out = os.path.join(os.path.dirname(os.path.abspath(doc)), "img") if doc else \
            "tinympc_demo_output"
    with plots.doc_style() if doc else contextlib.nullcontext():
        if only:
            return _run_only(doc, out, only, log)
        return _run(doc, out, demos, log)


#: Sections run only on request (``--only``), with the function that makes their block.
EXTRA_SECTIONS = {"ltv": ltv}


def _run_only(doc, out, keys, log):
    blocks = {}
    for key in keys:
        if key not in EXTRA_SECTIONS:
            raise ValueError(f"--only: unknown section {key!r} (choose from "
                             f"{', '.join(EXTRA_SECTIONS)})")
        start, load_start = time.perf_counter(), _load()
        log(f"{key} ...")
        md, files = EXTRA_SECTIONS[key](out)
        md = (f"Run {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC: `python -m "
              f"tinympc experiments --only {key}{' --doc ' + doc if doc else ''}`, "
              f"{time.perf_counter() - start:.0f} s; engine `{_engine_name()}`; load average "
              f"{load_start} at the start, {_load()} at the end.\n\n" + md)
        blocks[key] = (md, files)
        log(f"\n[{key}]\n{md}")
        if doc:
            begin, end = markers(key)
            report.update_doc(doc, md, files, begin=begin, end=end)
    return blocks


def _run(doc, out, demos, log):
    start, load_start = time.perf_counter(), _load()
    blocks = {}
    log("figure eight, slow ...")
    md, files, _, _ = figure_eight("slow", out)
    blocks["figure-eight-slow"] = (md, files)
    log("figure eight, fast ...")
    md, files, _, fast = figure_eight("fast", out)
    log("figure eight, fast, NumPy engine ...")
    md += "\n\n" + engines_check(fast) + "\n"
    blocks["figure-eight-fast"] = (md, files)
    log("attitude recovery ...")
    md, files, _ = recovery(out)
    blocks["attitude-recovery"] = (md, files)
    log("obstacle ...")
    md, files, _ = obstacle(out)
    blocks["obstacle"] = (md, files)
    log("baselines: plant ...")
    blocks["baselines-plant"] = (plant_table(), {})
    log("baselines: figure eight ...")
    md, files, _ = baselines_figure_eight(out)
    blocks["baselines-figure-eight"] = (md, files)
    log("baselines: attitude recovery ...")
    md, files, _ = baselines_recovery(out)
    blocks["baselines-recovery"] = (md, files)
    log("baselines: obstacle ...")
    md, files, _ = baselines_obstacle(out)
    blocks["baselines-obstacle"] = (md, files)
    log("settings ...")
    md, _ = settings_check()
    blocks["settings"] = (md, {})
    if demos:
        log("demo wall times ...")
        md, _ = demo_times()
        blocks["demo-times"] = (md, {})
    elapsed = time.perf_counter() - start
    info = (f"Run {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M} UTC: "
            f"`python -m tinympc experiments{' --doc ' + doc if doc else ''}`, {elapsed:.0f} s; "
            f"TinyMPC engine `{_engine_name()}` (the figure-eight NumPy check excepted); "
            f"{os.cpu_count()} logical cores; load average (1, 5, 15 min) {load_start} at the "
            f"start, {_load()} at the end.\n")
    blocks = {"run": (info, {}), **blocks}
    for key, (md, files) in blocks.items():
        log(f"\n[{key}]\n{md}")
        if doc:
            begin, end = markers(key)
            report.update_doc(doc, md, files, begin=begin, end=end)
    return blocks


SECTIONS = ("run", "figure-eight-slow", "figure-eight-fast", "attitude-recovery", "obstacle",
            "baselines-plant", "baselines-figure-eight", "baselines-recovery",
            "baselines-obstacle", "settings", "demo-times")


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m tinympc experiments",
                                description="Run the Crazyflie experiments of "
                                            "docs/experiments.md and print their tables.")
    p.add_argument("--doc", default=None,
                   help="write the result blocks into this markdown file, each between its "
                        "lines '<!-- experiments KEY begin -->' and '<!-- experiments KEY end "
                        "-->' (e.g. docs/experiments.md)")
    p.add_argument("--out", default=None,
                   help="folder for the PNG plots (default: img/ next to --doc, else "
                        "tinympc_demo_output, git-ignored)")
    p.add_argument("--no-demo-times", dest="demos", action="store_false",
                   help="skip timing the demos")
    p.add_argument("--only", default=None,
                   help="comma-separated sections run on request instead of the others: "
                        + ", ".join(EXTRA_SECTIONS) + " (e.g. --only ltv --doc docs/ltv.md)")
    args = p.parse_args(argv)
    only = [k.strip() for k in args.only.split(",") if k.strip()] if args.only else None
    if only and any(k not in EXTRA_SECTIONS for k in only):
        p.error(f"--only: choose from {', '.join(EXTRA_SECTIONS)}")
    run(args.doc, args.out, args.demos, only=only)
    return 0
