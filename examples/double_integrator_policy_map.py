"""Region of attraction and explicit policy of MPC on the double integrator, by solve_batch.

The double integrator (position p, velocity v, acceleration input, dt = 0.1 s), N = 20,
|u| <= 1, |p| <= 5 and |v| <= 2 at every stage. One solve per point of a grid over the
(p, v) plane (317 x 317 ~ 10^5 states by default), all at once with
``tinympc.solve_batch``: the status map is the MPC's feasible set (states from which the
car can be stopped before the wall), the first input ``u_1`` on it is the explicit MPC
policy (piecewise affine; the dataset one would train a learned policy on). A few closed
loops (``tinympc.simulate_batch``, the plant with a little drag) are drawn on top.

    python examples/double_integrator_policy_map.py [--grid 317] [--out DIR] [--workers W]
        [--save-dataset]

The plot (and with ``--save-dataset`` the dataset, ``policy_dataset.npz``: X0, u0, status)
goes to ``--out`` (default: a new temporary folder); the time per solve is printed.
"""

import argparse
import os
import tempfile

import numpy as np

import tinympc
from tinympc.models.simple import double_integrator

P_MAX, V_MAX, U_MAX, N, DT = 5.0, 2.0, 1.0, 20, 0.1


def problem():
    A, B = double_integrator(dt=DT)
    return tinympc.MPCProblem(A, B, Q=np.diag([1.0, 0.1]), R=[[0.1]], N=N,
                              x_min=[-P_MAX, -V_MAX], x_max=[P_MAX, V_MAX],
                              u_min=-U_MAX, u_max=U_MAX)


def grid(points):
    p = np.linspace(-1.2 * P_MAX, 1.2 * P_MAX, points)
    v = np.linspace(-1.5 * V_MAX, 1.5 * V_MAX, points)
    P, V = np.meshgrid(p, v)
    return p, v, np.column_stack([P.ravel(), V.ravel()])


def plant(X, U, drag=0.05):
    """The true double integrator, with a little drag on the velocity (all loops at once)."""
    A, B = double_integrator(dt=DT)
    X_next = X @ A.T + U @ B.T
    X_next[:, 1] -= DT * drag * X[:, 1]
    return X_next


def plot(filename, p, v, res, sim):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shape = (len(v), len(p))
    solved = res.solved.reshape(shape)
    u0 = np.where(solved, res.u[:, 0, 0].reshape(shape), np.nan)
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    extent = (p[0], p[-1], v[0], v[-1])
    axes[0].imshow(solved, origin="lower", extent=extent, aspect="auto", cmap="Greens",
                   vmin=0, vmax=1.4)
    axes[0].set_title("feasible set of the MPC (solved: green)")
    im = axes[1].imshow(u0, origin="lower", extent=extent, aspect="auto", cmap="coolwarm",
                        vmin=-U_MAX, vmax=U_MAX)
    axes[1].set_title("explicit policy: u_1(x0)")
    fig.colorbar(im, ax=axes[1], label="u_1")
    for ax in axes:
        ax.add_patch(plt.Rectangle((-P_MAX, -V_MAX), 2 * P_MAX, 2 * V_MAX, fill=False,
                                   ls="--", color="k", lw=1))
        for traj in sim.x:
            ax.plot(traj[:, 0], traj[:, 1], color="k", lw=0.8)
            ax.plot(traj[0, 0], traj[0, 1], "k.", ms=4)
        ax.set_xlabel("position p")
    axes[0].set_ylabel("velocity v")
    fig.tight_layout()
    fig.savefig(filename, dpi=120)
    plt.close(fig)
    return filename


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=317, help="points per axis (default 317)")
    ap.add_argument("--out", default=None, help="folder for the plot (default: a temp folder)")
    ap.add_argument("--workers", type=int, default=None, help="threads (default: all cores)")
    ap.add_argument("--save-dataset", action="store_true",
                    help="also write policy_dataset.npz (X0, u0, status) into --out")
    args = ap.parse_args(argv)
    out = args.out or tempfile.mkdtemp(prefix="tinympc_policy_map_")
    os.makedirs(out, exist_ok=True)
    prob = problem()
    p, v, X0 = grid(args.grid)

    res = tinympc.solve_batch(prob, X0, workers=args.workers)
    kinds, counts = np.unique(res.status, return_counts=True)
    print(f"{len(X0)} states in {res.wall_time:.2f} s: {res.wall_time / len(X0) * 1e6:.1f} µs "
          f"per solve on {res.workers} thread(s)")
    print("  " + ", ".join(f"{k}: {c} (mean {res.iterations[res.status == k].mean():.0f} "
                           f"iterations)" for k, c in zip(kinds, counts))
          + f"; polished {res.polished.mean():.1%} of all")

    rng = np.random.default_rng(0)
    starts = X0[res.solved][rng.choice(int(res.solved.sum()), 12, replace=False)]
    sim = tinympc.simulate_batch(prob, starts, plant, steps=60, workers=args.workers)
    print(f"12 closed loops x 60 steps: solved {np.mean(sim.status == 'solved'):.1%} of the "
          f"steps; |p| <= {np.max(np.abs(sim.x[:, :, 0])):.3f}, "
          f"|v| <= {np.max(np.abs(sim.x[:, :, 1])):.3f}")

    print("plot:", plot(os.path.join(out, "policy_map.png"), p, v, res, sim))
    if args.save_dataset:
        name = os.path.join(out, "policy_dataset.npz")
        np.savez_compressed(name, X0=X0, u0=res.u[:, 0], status=res.status)
        print("dataset:", name)
    return res, sim


if __name__ == "__main__":
    main()
