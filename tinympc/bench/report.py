"""Benchmark output: progress on stderr, the markdown table, PNG plots of the sweeps, JSON."""

import json
import math
import re
import sys
import time

import numpy as np

SOLVER_STYLE = {"tinympc": dict(color="tab:blue", marker="o"),
                "osqp": dict(color="tab:orange", marker="s"),
                "osqp-polished": dict(color="tab:brown", marker="D"),
                "daqp": dict(color="tab:green", marker="^"),
                "piqp": dict(color="tab:red", marker="v"),
                "proxqp": dict(color="tab:purple", marker="P")}
#: Solvers whose times the ratio columns and the issue-10 targets compare TinyMPC with.
RATIO_PEERS = ("osqp", "daqp", "piqp", "proxqp")
FAMILY_LABEL = {"n": "state dimension n (m = 4, N = 10)",
                "m": "input dimension m (n = 10, N = 10)",
                "N": "horizon N (n = 10, m = 4)"}


class Progress:
    """Progress display on a stream (stderr by default).

    A path calls ``begin(path, total)``, then ``item(text)`` while working on a problem
    (overwrites the line on a terminal), ``done(summary)`` when a problem is finished
    (one permanent line) and ``end()``. ``note(text)`` prints a message line.
    """

    def __init__(self, stream=None, enabled=True):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._path, self._total, self._count, self._start = "", 0, 0, time.perf_counter()

    def _write(self, text, transient=False):
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r\033[K" + text + ("" if transient else "\n"))
        elif not transient:
            self.stream.write(text + "\n")
        self.stream.flush()

    def _prefix(self):
        elapsed = time.perf_counter() - self._start
        return f"[{self._path} {self._count + 1}/{self._total} {elapsed:6.1f}s]"

    def begin(self, path, total):
        self._path, self._total, self._count = path, total, 0
        self._write(f"[{path}] {total} problems")

    def item(self, text):
        self._write(f"{self._prefix()} {text}", transient=True)

    def done(self, summary):
        self._write(f"{self._prefix()} {summary}")
        self._count += 1

    def end(self):
        self._write(f"[{self._path}] done in {time.perf_counter() - self._start:.1f}s")

    def note(self, text):
        self._write(text)

    def __call__(self, text):
        """A path may also call the display with a status text (shown like :meth:`item`)."""
        self._write(f"[{self._path or 'bench'}] {text}", transient=True)


def plain_text(doc):
    """A docstring as command-line help: reST literals (````x````) and roles
    (``:func:`x```) become plain ``x``."""
    return re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", doc).replace("``", "")


def ratios(rows):
    """``{(path, problem): tinympc median / osqp median}`` for the pairs present in ``rows``."""
    by = {}
    for r in rows:
        by.setdefault((r["path"], r["problem"]), {})[r["solver"]] = r
    out = {}
    for key, pair in by.items():
        if "tinympc" in pair and "osqp" in pair and pair["osqp"]["time_median"] > 0:
            out[key] = pair["tinympc"]["time_median"] / pair["osqp"]["time_median"]
    return out


def peer_ratios(rows):
    """``{(path, problem, solver): (median ratio, p99 ratio)}``: TinyMPC's time divided by
    each peer's (:data:`RATIO_PEERS`) in the same path and problem."""
    tiny = {(r["path"], r["problem"]): r for r in rows if r["solver"] == "tinympc"}
    out = {}
    for r in rows:
        t = tiny.get((r["path"], r["problem"]))
        if t is None or r["solver"] not in RATIO_PEERS:
            continue
        out[(r["path"], r["problem"], r["solver"])] = tuple(
            t[k] / r[k] if r[k] > 0 else math.nan for k in ("time_median", "time_p99"))
    return out


def solver_label(row):
    """``tinympc (c_engine)`` for TinyMPC's rows, the solver's name otherwise."""
    return f"tinympc ({row['engine']})" if row["solver"] == "tinympc" else row["solver"]


def _us(seconds):
    return "nan" if not math.isfinite(seconds) else f"{seconds * 1e6:.1f}"


def _us2(seconds):
    return "nan" if not math.isfinite(seconds) else f"{seconds * 1e6:.2f}"


def _sci(x):
    return "nan" if not math.isfinite(x) else f"{x:.1e}"


TABLE_COLUMNS = ("path", "problem", "n", "m", "N", "solver", "median [us]", "p99 [us]",
                 "max [us]", "own median [us]", "iters med/max", "us/iter", "own us/iter",
                 "fit us/iter", "fit us/call", "max-iter hits", "not solved",
                 "u0 err med", "u0 err p99", "u0 err max", "active",
                 "TinyMPC/solver med", "TinyMPC/solver p99")


def markdown_table(rows):
    """The result table in markdown (one line per path, problem and solver); the ratio
    columns (TinyMPC's median and p99 time over this row's) are on the peers' lines."""
    rat = peer_ratios(rows)
    lines = ["| " + " | ".join(TABLE_COLUMNS) + " |",
             "|" + "|".join("---" if i < 2 or c == "solver" else "---:"
                            for i, c in enumerate(TABLE_COLUMNS)) + "|"]
    for r in rows:
        ratio = rat.get((r["path"], r["problem"], r["solver"]))
        cells = [r["path"], r["problem"], str(r["n"]), str(r["m"]), str(r["N"]), r["solver"],
                 _us(r["time_median"]), _us(r["time_p99"]), _us(r["time_max"]),
                 _us(r["own_time_median"]), f"{r['iter_median']:g}/{r['iter_max']}",
                 f"{r['time_per_iter'] * 1e6:.2f}", f"{r['own_time_per_iter'] * 1e6:.2f}",
                 _us2(r["fit_time_per_iter"]), _us(r["fit_time_per_call"]),
                 str(r["max_iter_hits"]), str(r["unsolved"]),
                 _sci(r["u0_err_median"]), _sci(r["u0_err_p99"]), _sci(r["u0_err_max"]),
                 f"{100 * r['active_share']:.0f}%",
                 *(("", "") if ratio is None else (f"{v:.3g}" for v in ratio))]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


EXTRA_COLUMNS = (("first_call_time", "first call [ms]", 1e3),
                 ("detection_time", "detection [ms]", 1e3),
                 ("engine_time_median", "engine median [us]", 1e6),
                 ("adapter_time_median", "adapter median [us]", 1e6))


def extras_markdown(rows):
    """Table of the front-end paths' extra keys (first call, detection, engine/adapter time).

    One line per row that has at least one of the keys of :data:`EXTRA_COLUMNS` (the
    qpsolvers and CVXPY paths); an empty string when no row has any.
    """
    have = [r for r in rows if any(k in r for k, _, _ in EXTRA_COLUMNS)]
    if not have:
        return ""
    rat = ratios(rows)
    head = ["path", "problem", "solver", "median [us]"] + [c for _, c, _ in EXTRA_COLUMNS] \
        + ["setups", "TinyMPC/OSQP"]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join("---" if i < 3 else "---:" for i in range(len(head))) + "|"]
    for r in have:
        cells = [r["path"], r["problem"], r["solver"], _us(r["time_median"])]
        for key, _, scale in EXTRA_COLUMNS:
            v = r.get(key)
            cells.append("" if v is None or not math.isfinite(v) else f"{v * scale:.1f}")
        cells.append("" if r.get("setups") is None else str(r["setups"]))
        ratio = rat.get((r["path"], r["problem"])) if r["solver"] == "tinympc" else None
        cells.append("" if ratio is None else f"{ratio:.3g}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def targets_markdown(rows, path="native"):
    """The issue's targets, checked on this run's rows (a list of markdown bullets).

    Median speed-up >= 20x on the quadrotor and >= 10x across the sweeps; per-iteration
    time <= 2.5 us on the quadrotor; TinyMPC's p99 <= OSQP's median and zero max-iter hits
    on the quadrotor; TinyMPC's first-input error no worse than OSQP's.
    """
    pairs = {}
    for r in rows:
        if r["path"] == path:
            pairs.setdefault(r["problem"], {})[r["solver"]] = r
    pairs = {k: v for k, v in pairs.items() if "tinympc" in v and "osqp" in v}
    if not pairs:
        return ""
    mark = {True: "met", False: "**missed**"}
    lines = []
    quad = pairs.get("quadrotor")
    if quad:
        t, o = quad["tinympc"], quad["osqp"]
        speed = o["time_median"] / t["time_median"]
        lines.append(f"- quadrotor median speed-up OSQP/TinyMPC = {speed:.2f}x (target >= 20x): "
                     f"{mark[speed >= 20]}")
        lines.append(f"- quadrotor TinyMPC time per iteration = {t['time_per_iter'] * 1e6:.2f} us "
                     f"(own {t['own_time_per_iter'] * 1e6:.2f} us; marginal cost of an "
                     f"iteration from the fit {t['fit_time_per_iter'] * 1e6:.2f} us, fixed cost "
                     f"of a call {t['fit_time_per_call'] * 1e6:.1f} us; target <= 2.5 us): "
                     f"{mark[t['time_per_iter'] <= 2.5e-6]}")
        lines.append(f"- quadrotor TinyMPC p99 = {t['time_p99'] * 1e6:.1f} us vs OSQP median "
                     f"{o['time_median'] * 1e6:.1f} us (target p99 <= OSQP median): "
                     f"{mark[t['time_p99'] <= o['time_median']]}")
        lines.append(f"- quadrotor TinyMPC max-iter hits = {t['max_iter_hits']} of {t['steps']} "
                     f"(target 0): {mark[t['max_iter_hits'] == 0]}")
    sweep = [v for v in pairs.values() if v["tinympc"]["family"] in ("n", "m", "N")]
    if sweep:
        speeds = [v["osqp"]["time_median"] / v["tinympc"]["time_median"] for v in sweep]
        worst = min(range(len(sweep)), key=lambda i: speeds[i])
        lines.append(f"- sweeps: median speed-up from {min(speeds):.2f}x "
                     f"({sweep[worst]['tinympc']['problem']}) to {max(speeds):.2f}x "
                     f"(target >= 10x everywhere): {mark[min(speeds) >= 10]}")
    worse = [k for k, v in pairs.items()
             if v["tinympc"]["u0_err_max"] > v["osqp"]["u0_err_max"]]
    lines.append(f"- first-input error (max over the loop) no worse than OSQP's: "
                 f"{mark[not worse]}" + (f" (worse on {len(worse)} of {len(pairs)}: "
                                        f"{', '.join(worse)})" if worse else ""))
    return "\n".join(lines) + "\n"


FAMILY_NAME = {"n": "n sweep", "m": "m sweep", "N": "N sweep", "quadrotor": "quadrotor"}
#: Issue 10's targets: TinyMPC's first-input error p99, median and p99 time against DAQP's,
#: median speed-up over OSQP (unpolished) on the quadrotor.
ERR_TARGET, DAQP_MEDIAN_TARGET, OSQP_SPEEDUP_TARGET = 1e-7, 0.25, 20.0


def _worst(items):
    """The (problem, value) of ``items`` (problem -> value) with the largest value."""
    name = max(items, key=lambda k: items[k])
    return name, items[name]


def targets_issue10_markdown(rows, path="native", polished=True):
    """Issue 10's targets per family, checked on this run's rows (markdown bullets).

    Per family: TinyMPC's u0 error p99 <= 1e-7 and no step not solved; median <= 0.25x
    DAQP's and p99 <= DAQP's p99 (the worst problem of the family is shown); on the
    quadrotor, median >= 20x faster than OSQP (unpolished). ``polished=False`` (a
    ``--no-polish`` run) is said in the header, the targets being for the polished default.
    """
    by = {}
    for r in rows:
        if r["path"] == path:
            by.setdefault(r["family"], {}).setdefault(r["problem"], {})[r["solver"]] = r
    mark = {True: "met", False: "**missed**"}
    lines = [] if polished else ["- (this run is `--no-polish`; the targets are for the "
                                 "polished default)"]
    for fam in [f for f in FAMILY_NAME if f in by]:
        probs = {k: v for k, v in by[fam].items() if "tinympc" in v}
        if not probs:
            continue
        name = FAMILY_NAME[fam]
        worst, err = _worst({k: v["tinympc"]["u0_err_p99"] for k, v in probs.items()})
        unsolved = sum(v["tinympc"]["unsolved"] for v in probs.values())
        steps = sum(v["tinympc"]["steps"] for v in probs.values())
        lines.append(f"- {name}: TinyMPC u0 error p99 = {err:.1e} (worst: {worst}; target "
                     f"<= {ERR_TARGET:g}), steps not solved = {unsolved} of {steps} (target 0): "
                     f"{mark[err <= ERR_TARGET and unsolved == 0]}")
        daqp = {k: v for k, v in probs.items() if "daqp" in v}
        if daqp:
            wm, med = _worst({k: v["tinympc"]["time_median"] / v["daqp"]["time_median"]
                              for k, v in daqp.items()})
            wp, p99 = _worst({k: v["tinympc"]["time_p99"] / v["daqp"]["time_p99"]
                              for k, v in daqp.items()})
            lines.append(f"- {name}: TinyMPC/DAQP median = {med:.3g} (worst: {wm}, "
                         f"{probs[wm]['tinympc']['time_median'] * 1e6:.1f} vs "
                         f"{probs[wm]['daqp']['time_median'] * 1e6:.1f} us; target <= "
                         f"{DAQP_MEDIAN_TARGET:g}), p99 = {p99:.3g} (worst: {wp}, "
                         f"{probs[wp]['tinympc']['time_p99'] * 1e6:.1f} vs "
                         f"{probs[wp]['daqp']['time_p99'] * 1e6:.1f} us; target <= 1): "
                         f"{mark[med <= DAQP_MEDIAN_TARGET and p99 <= 1]}")
        else:
            lines.append(f"- {name}: DAQP not in this run (TinyMPC/DAQP not checked)")
        quad = probs.get("quadrotor")
        if quad and "osqp" in quad:
            speed = quad["osqp"]["time_median"] / quad["tinympc"]["time_median"]
            lines.append(f"- quadrotor: median speed-up OSQP (unpolished)/TinyMPC = {speed:.2f}x "
                         f"(target >= {OSQP_SPEEDUP_TARGET:g}x): "
                         f"{mark[speed >= OSQP_SPEEDUP_TARGET]}")
    return "\n".join(lines) + "\n" if lines else ""


def machine_markdown(info, engines, load_start=None):
    load = f"- Load average (1, 5, 15 min) at the end: {info.get('load_average', 'unknown')}"
    if load_start:
        load = f"- Load average (1, 5, 15 min) at the start: {load_start}; at the end: " \
               f"{info.get('load_average', 'unknown')}"
    lines = [f"- CPU: {info['cpu']} ({info['cores']} logical cores)",
             f"- Python {info['python']}, numpy {info['numpy']}, scipy {info['scipy']}, "
             f"osqp {info['osqp']}, clarabel {info['clarabel']}, daqp {info.get('daqp', '?')}, "
             f"piqp {info.get('piqp', '?')}, proxsuite {info.get('proxsuite', '?')}",
             f"- TinyMPC engine: {', '.join(sorted(engines)) or 'n/a'}",
             f"- OPENBLAS_CORETYPE={info['OPENBLAS_CORETYPE']}, "
             f"OPENBLAS_L2_SIZE={info['OPENBLAS_L2_SIZE']}",
             load,
             f"- Platform: {info['platform']}"]
    seconds = info.get("import_time")
    if seconds is not None:
        from .common import IMPORT_TIME_TARGET
        met = "met" if seconds <= IMPORT_TIME_TARGET else "**missed**"
        lines.append(f"- `import tinympc`: {seconds:.3f} s (the fastest of 5 fresh "
                     f"interpreters; target <= {IMPORT_TIME_TARGET:g} s: {met})")
    return "\n".join(lines) + "\n"


def plot_sweeps(rows, filename, path="native"):
    """Median (marker, solid) and p99 (dashed) solve time vs n, m, N for both solvers."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = [f for f in ("n", "m", "N") if any(r["family"] == f and r["path"] == path
                                                  for r in rows)]
    if not families:
        return None
    fig, axes = plt.subplots(1, len(families), figsize=(5.0 * len(families), 4.2), squeeze=False)
    for ax, fam in zip(axes[0], families):
        for solver, style in SOLVER_STYLE.items():
            sel = sorted((r for r in rows if r["family"] == fam and r["solver"] == solver
                          and r["path"] == path), key=lambda r: r["sweep_value"])
            if not sel:
                continue
            xs = [r["sweep_value"] for r in sel]
            label = solver_label(sel[0])
            ax.plot(xs, [r["time_median"] * 1e6 for r in sel], "-", label=f"{label} median",
                    **style)
            ax.plot(xs, [r["time_p99"] * 1e6 for r in sel], "--", color=style["color"],
                    alpha=0.6, label=f"{label} p99")
        ax.set_yscale("log")
        ax.set_xlabel(FAMILY_LABEL[fam])
        ax.set_ylabel("solve time per MPC step [us]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Closed-loop MPC solve time per step (solid: median, dashed: p99)")
    fig.tight_layout()
    fig.savefig(filename, dpi=120)
    plt.close(fig)
    return filename


def plot_per_iteration(rows, filename, path="native"):
    """Time per iteration (total time / total iterations) vs n, m, N (log scale)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = [f for f in ("n", "m", "N") if any(r["family"] == f and r["path"] == path
                                                  for r in rows)]
    if not families:
        return None
    fig, axes = plt.subplots(1, len(families), figsize=(5.0 * len(families), 4.2), squeeze=False)
    for ax, fam in zip(axes[0], families):
        for solver, style in SOLVER_STYLE.items():
            sel = sorted((r for r in rows if r["family"] == fam and r["solver"] == solver
                          and r["path"] == path), key=lambda r: r["sweep_value"])
            if sel:
                label = solver_label(sel[0])
                ax.plot([r["sweep_value"] for r in sel], [r["time_per_iter"] * 1e6 for r in sel],
                        "-", label=label, **style)
        ax.set_yscale("log")
        ax.set_xlabel(FAMILY_LABEL[fam])
        ax.set_ylabel("time per iteration [us]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Time per iteration (total solve time / total iterations over the closed loop)")
    fig.tight_layout()
    fig.savefig(filename, dpi=120)
    plt.close(fig)
    return filename


def plot_closed_loop(rows, filename, path="native", problem="quadrotor"):
    """Solve time and iterations of every step of one problem's closed loop."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sel = [r for r in rows if r["path"] == path and r["problem"] == problem and r["step_times"]]
    if not sel:
        return None
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9.0, 6.0), sharex=True)
    for r in sel:
        style = SOLVER_STYLE.get(r["solver"], {})
        label = solver_label(r)
        steps = np.arange(len(r["step_times"]))
        ax1.plot(steps, np.asarray(r["step_times"]) * 1e6, "-", lw=0.9,
                 color=style.get("color"), label=label)
        ax2.plot(steps, r["step_iters"], "-", lw=0.9, color=style.get("color"), label=label)
    ax1.set_yscale("log")
    ax1.set_ylabel("solve time [us]")
    ax2.set_ylabel("iterations")
    ax2.set_xlabel("MPC step (50 Hz)" if problem == "quadrotor" else "MPC step")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    r0 = sel[0]
    fig.suptitle(f"{problem} closed loop (n={r0['n']}, m={r0['m']}, N={r0['N']}): every step; "
                 "spikes are the kicks")
    fig.tight_layout()
    fig.savefig(filename, dpi=120)
    plt.close(fig)
    return filename


#: Errors below this are drawn at it on the log scale of :func:`plot_accuracy`.
ERR_FLOOR = 1e-14


def plot_accuracy(rows, filename, path="native"):
    """First-input error (p99, log) against median time (log), one panel per family and
    one marker set per solver (a point per problem)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    families = [f for f in FAMILY_NAME if any(r["family"] == f and r["path"] == path
                                              for r in rows)]
    if not families:
        return None
    fig, axes = plt.subplots(1, len(families), figsize=(4.6 * len(families), 4.2),
                             squeeze=False)
    for ax, fam in zip(axes[0], families):
        for solver, style in SOLVER_STYLE.items():
            sel = [r for r in rows if r["family"] == fam and r["solver"] == solver
                   and r["path"] == path]
            if sel:
                ax.scatter([r["time_median"] * 1e6 for r in sel],
                           [max(r["u0_err_p99"], ERR_FLOOR) for r in sel],
                           label=solver_label(sel[0]), color=style["color"],
                           marker=style["marker"], alpha=0.8)
        ax.axhline(ERR_TARGET, color="gray", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("median time per MPC step [us]")
        ax.set_ylabel("first-input error, p99 over the loop")
        ax.set_title(FAMILY_NAME[fam], fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"Accuracy vs time (one point per problem; dotted: {ERR_TARGET:g}; errors "
                 f"below {ERR_FLOOR:g} drawn at {ERR_FLOOR:g})", fontsize=10)
    fig.tight_layout()
    fig.savefig(filename, dpi=120)
    plt.close(fig)
    return filename


def write_json(rows, info, filename, other_rows=None):
    def clean(v):
        if isinstance(v, (np.floating, float)):
            return None if not math.isfinite(float(v)) else float(v)
        if isinstance(v, np.integer):
            return int(v)
        return v

    with open(filename, "w") as fh:
        data = {"machine": info, "rows": [{k: clean(v) for k, v in r.items()} for r in rows]}
        if other_rows:
            data["other_rows"] = [{k: clean(v) for k, v in r.items()} for r in other_rows]
        json.dump(data, fh, default=str)
    return filename


DOC_BEGIN = "<!-- bench results begin -->"
DOC_END = "<!-- bench results end -->"


def update_doc(doc, results_markdown, files, begin=DOC_BEGIN, end=DOC_END):
    """Replace the block between the marker lines ``begin`` and ``end`` in ``doc``.

    The block gets ``results_markdown`` (headings demoted one level) and links to the
    plots in ``files``, relative to the document. A document without the markers gets
    the block appended. The markers default to :data:`DOC_BEGIN` and :data:`DOC_END`
    (``bench --doc``); other markers let one document hold several blocks
    (``python -m tinympc experiments --doc``).
    """
    import os
    import re
    body = re.sub(r"^(#+) ", lambda mt: "#" + mt.group(1) + " ", results_markdown, flags=re.M)
    here = os.path.dirname(os.path.abspath(doc))
    plots = [f"![{key}]({os.path.relpath(os.path.abspath(f), here)})"
             for key, f in files.items() if str(f).endswith(".png")]
    block = "\n".join([begin, "", body.rstrip(), "", *(plots + [""] if plots else []), end])
    text = open(doc).read() if os.path.exists(doc) else ""
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        tail = rest.split(end, 1)[1]
        text = head + block + tail
    else:
        text = text + ("\n" if text and not text.endswith("\n") else "") + block + "\n"
    with open(doc, "w") as fh:
        fh.write(text)
    return doc


def sub_parser(prog, module_doc, flag, begin, end, example_doc):
    """The argument parser of a benchmark of its own (``bench --mcu``, ``--batch``, ...): its
    module's docstring as the description, its ``flag`` accepted and hidden (the dispatch of
    ``python -m tinympc bench`` passes it on; ``None``: a module run by itself) and
    ``--doc``, which writes the table between the lines ``begin`` and ``end``."""
    import argparse

    p = argparse.ArgumentParser(prog=prog, description=plain_text(module_doc),
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    if flag:
        p.add_argument(flag, action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--doc", default=None,
                   help=f"also write the table into this markdown file, between the lines "
                        f"'{begin}' and '{end}' (e.g. {example_doc})")
    return p
