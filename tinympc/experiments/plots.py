"""Plots of the Crazyflie experiments (matplotlib, written to PNG files)."""

import contextlib
import os

import numpy as np

from ..models import crazyflie as cf

COLORS = {"TinyMPC": "tab:blue", "OSQP": "tab:orange", "LQR + clipping": "tab:red",
          "PID (firmware)": "tab:green", "Mellinger (firmware)": "tab:purple",
          "TinyMPC, motor lag in model": "tab:cyan", "TinyMPC hover LTI": "tab:blue",
          "TinyMPC LTV": "tab:green"}
STYLES = {"TinyMPC": "-", "OSQP": "--", "LQR + clipping": ":", "PID (firmware)": "-.",
          "Mellinger (firmware)": "-", "TinyMPC, motor lag in model": "--",
          "TinyMPC hover LTI": "--", "TinyMPC LTV": "-"}
MOTOR_COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:purple"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _style(name):
    return dict(color=COLORS.get(name, "k"), linestyle=STYLES.get(name, "-"), lw=1.6)


def _inputs(ax, res, title):
    t = res.times[:-1]
    for i in range(4):
        ax.plot(t, res.commands[:, i], color=MOTOR_COLORS[i], lw=1.0, label=f"motor {i + 1}")
    ax.axhline(1.0, color="k", lw=1.2, ls="--", label="limits")
    ax.axhline(0.0, color="k", lw=1.2, ls="--")
    ax.axhline(cf.hover_input()[0], color="0.5", lw=0.8, ls=":", label="hover")
    ax.set_ylim(-0.08, 1.08)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("motor command [0..1]")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8, ncol=3)


def _position_error(ax, results, title):
    """Each result's distance from its position reference over time, in cm."""
    for res in results:
        err = np.linalg.norm(res.positions - res.references[:, 0:3], axis=1)
        ax.plot(res.times, 100 * err, label=res.name, **_style(res.name))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("position error [cm]")
    ax.set_title(title)
    ax.legend(fontsize=8)


def _iterations(ax, results):
    for res in results:
        if res.name == "LQR + clipping":
            continue
        ax.plot(res.times[:-1], res.iterations, label=res.name, **_style(res.name))
    ax.set_yscale("log")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("iterations per step")
    ax.set_title("solver iterations (log scale)")
    ax.legend(fontsize=8)


#: Resolution of the PNG files (dots per inch of a 12 x 8.5 inch figure).
DPI = 110
#: Colours of a palette PNG (0: full-colour RGBA PNG).
PALETTE_COLORS = 0


@contextlib.contextmanager
def doc_style(dpi=75, colors=96):
    """Within the block, write small PNGs for the docs: ``dpi`` and a palette of ``colors``."""
    global DPI, PALETTE_COLORS
    saved = DPI, PALETTE_COLORS
    DPI, PALETTE_COLORS = dpi, colors
    try:
        yield
    finally:
        DPI, PALETTE_COLORS = saved


def _save(fig, out, name):
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, name)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    if PALETTE_COLORS:
        from PIL import Image          # a dependency of matplotlib
        with Image.open(path) as im:
            small = im.convert("RGB").quantize(colors=PALETTE_COLORS)
        small.save(path, optimize=True)
    return path


def plot_tracking(results, title, out, name):
    """Top view vs the reference, position error, TinyMPC's motor commands, iterations."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ax = axes[0, 0]
    ref = results[0].references
    ax.plot(ref[:, 0], ref[:, 1], color="k", lw=3, alpha=0.25, label="reference")
    for res in results:
        ax.plot(res.positions[:, 0], res.positions[:, 1], label=res.name, **_style(res.name))
    ax.plot(*results[0].positions[0, :2], "ko", ms=5, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("trajectory, top view")
    ax.legend(fontsize=8)
    _position_error(axes[0, 1], results, "tracking error")
    mpc = next((r for r in results if r.name == "TinyMPC"), results[0])
    _inputs(axes[1, 0], mpc, f"{mpc.name} motor commands")
    _iterations(axes[1, 1], results)
    fig.suptitle(title, fontsize=13)
    return _save(fig, out, name)


def plot_recovery(results, title, out, name):
    """Position error, tilt, TinyMPC's and LQR's motor commands."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    ax = axes[0, 0]
    for res in results:
        err = np.linalg.norm(res.positions - res.references[:, 0:3], axis=1)
        ax.plot(res.times, 100 * err, label=res.name, **_style(res.name))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance from hover point [cm]")
    ax.set_title("position error")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    for res in results:
        tilt = [np.degrees(cf.tilt_angle(q)) for q in res.states[:, 3:7]]
        ax.plot(res.times, tilt, label=res.name, **_style(res.name))
    ax.set_xlabel("time [s]")
    ax.set_ylabel("tilt from level [deg]")
    ax.set_title("attitude")
    ax.legend(fontsize=8)
    mpc = next((r for r in results if r.name == "TinyMPC"), results[0])
    lqr = next((r for r in results if r.name == "LQR + clipping"), None)
    horizon = min(len(mpc.times), int(round(1.0 / mpc.dt)) + 1)
    short = _trim(mpc, horizon)
    _inputs(axes[1, 0], short, f"{mpc.name} motor commands (first second)")
    if lqr is not None:
        _inputs(axes[1, 1], _trim(lqr, horizon), "LQR + clipping motor commands (first second)")
    else:
        _iterations(axes[1, 1], results)
    fig.suptitle(title, fontsize=13)
    return _save(fig, out, name)


def _trim(res, k):
    from dataclasses import replace
    return replace(res, times=res.times[:k], states=res.states[:k], commands=res.commands[:k - 1])


def plot_obstacle(res, ball, safe_distance, plane_x, title, out, name):
    """Side view with the ball's path, clearance and plane distance, motor commands, iterations."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    centers = ball.center(res.times)
    dist = np.linalg.norm(res.positions - centers, axis=1)
    k_min = int(np.argmin(dist))
    ax = axes[0, 0]
    ax.plot(centers[:, 1], centers[:, 2], color="0.6", lw=2, label="ball centre path")
    cx, cy, cz = centers[k_min]
    dx = res.positions[k_min, 0] - cx
    ax.plot([cy], [cz], "x", color="0.3", ms=8,
            label=f"ball centre at closest approach (t = {res.times[k_min]:.2f} s), "
                  f"{abs(dx) * 100:.0f} cm behind the drone")
    r_cut = np.sqrt(max(safe_distance**2 - dx**2, 0.0))
    ax.add_patch(plt.Circle((cy, cz), r_cut, fill=False, color="tab:red", ls="--",
                            label="safety sphere cut by the drone's plane x = x_drone"))
    ax.plot(res.positions[:, 1], res.positions[:, 2], color="tab:blue", lw=1.8, label="drone")
    ax.plot(res.positions[k_min, 1], res.positions[k_min, 2], "o", color="tab:blue", ms=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("y [m]")
    ax.set_ylabel("z [m]")
    ax.set_title("side view (y-z), drone path and ball")
    ax.legend(fontsize=8, loc="upper right")
    ax = axes[0, 1]
    ax.plot(res.times, 100 * (dist - safe_distance), color="tab:blue", label="clearance: distance - safety distance")
    ax.plot(res.times, 100 * (plane_x - res.positions[:, 0]), color="tab:green",
            label=f"distance to plane x = {plane_x:g} (allowed side > 0)")
    ax.axhline(0.0, color="k", lw=1.0, ls="--", label="constraint boundary")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("[cm]")
    ax.set_title("constraint margins (negative = violated)")
    ax.legend(fontsize=8)
    _inputs(axes[1, 0], res, "TinyMPC motor commands")
    _iterations(axes[1, 1], [res])
    fig.suptitle(title, fontsize=13)
    return _save(fig, out, name)


def _precip_commands(ax, res):
    """Pre-clip motor commands of one flight against the limits 0 and 1 (the paper's Fig. 4)."""
    t = res.times[:len(res.commands)]
    for i in range(4):
        ax.plot(t, res.commands[:, i], color=MOTOR_COLORS[i], lw=0.8, label=f"M{i + 1}")
    ax.axhline(1.0, color="k", lw=1.2, ls="--", label="limits")
    ax.axhline(0.0, color="k", lw=1.2, ls="--")
    lo = min(-0.1, float(np.min(res.commands, initial=0.0)) - 0.05)
    hi = max(1.1, float(np.max(res.commands, initial=1.0)) + 0.05)
    ax.set_ylim(max(lo, -2.0), min(hi, 3.0))
    crash = res.extra.get("crash")
    title = res.name + ("" if crash is None else f" (crash at {crash[0]:.2f} s)")
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("time [s]")


def plot_flights(results, title, out, name, top_view=True):
    """The baselines' flights: path (top view x-y, or side view y-z), position error, and
    each controller's motor commands before clipping against the limits [0, 1]."""
    plt = _plt()
    n = len(results)
    fig = plt.figure(figsize=(max(12, 3.2 * n), 8.5))
    grid = fig.add_gridspec(2, 2 * n)
    ax = fig.add_subplot(grid[0, :n])
    i, j = (0, 1) if top_view else (1, 2)
    ref = results[0].references
    ax.plot(ref[:, i], ref[:, j], color="k", lw=3, alpha=0.25, label="reference")
    for res in results:
        ax.plot(res.positions[:, i], res.positions[:, j], label=res.name, **_style(res.name))
        if res.extra.get("crash") is not None:
            ax.plot(*res.positions[-1, [i, j]], "x", color=COLORS.get(res.name, "k"), ms=9)
    ax.plot(*results[0].positions[0, [i, j]], "ko", ms=5, label="start")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("xyz"[i] + " [m]")
    ax.set_ylabel("xyz"[j] + " [m]")
    ax.set_title("trajectory, " + ("top view" if top_view else "side view") + " (x: crash)")
    ax.legend(fontsize=8)
    _position_error(fig.add_subplot(grid[0, n:]), results, "distance from the reference")
    for k, res in enumerate(results):
        ax = fig.add_subplot(grid[1, 2 * k:2 * k + 2])
        _precip_commands(ax, res)
        if k == 0:
            ax.set_ylabel("motor command before clipping")
            ax.legend(fontsize=7, ncol=3, loc="upper right")
    fig.suptitle(title, fontsize=12)
    return _save(fig, out, name)
