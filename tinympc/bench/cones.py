"""Benchmark of second-order cone problems against the conic peers.

``python -m tinympc bench --cones [--quick] [--states K] [--doc docs/cones.md]``

Two families: the official rocket-landing model (:mod:`tinympc.experiments.rocket`,
"feasible" configuration: thrust cone, glide-slope cone, box, gravity in the affine term,
N = 20), whose cones are inactive at these optima, and the same with a thrust cone of
coefficient :data:`ACTIVE_THRUST_CONE` (0.05), active on the first stages; each from ``K``
feasible initial states drawn around the example's start (draws outside the stage-1 set or
that the reference finds infeasible are skipped, at most 10 K draws). Each solver solves the same SOCP from
each state, cold:

- TinyMPC natively (C core, ``rho_scaling="auto"``) at its default tolerances (1e-3), at
  1e-6 and at 1e-8;
- Clarabel (default tolerances) and SCS (eps 1e-6) through CVXPY with Parameters, timed by
  their own ``solve_time`` (CVXPY's canonicalization excluded, so the peers get their
  best case);
- the reference: Clarabel at 1e-14 with a small static regularisation (1e-12).

It reports per solver the median and p99 solve time, the first input's error against the
reference (median, p99), the statuses, and the time ratio to TinyMPC at matched accuracy
(the TinyMPC row whose p99 error is at most the peer's). Times come from a shared machine:
compare the ratios within one run.
"""

import time
import warnings

import numpy as np

from . import report

#: The thrust cone's coefficient of the family with an active cone (the example's: 0.25).
ACTIVE_THRUST_CONE = 0.05

#: Marker lines of the table in a document (``--doc``).
DOC_BEGIN = "<!-- bench cones results begin -->"
DOC_END = "<!-- bench cones results end -->"


def initial_states(K, seed=0):
    """``K`` initial states around the rocket example's start (positions +-1 m, velocities
    +-0.5 m/s), inside the glide cone and the box."""
    from ..experiments import rocket

    rng = np.random.default_rng(seed)
    x0 = rocket.X_INIT * 1.1 + rng.uniform(-1, 1, size=(K, 6)) * [1, 1, 1, 0.5, 0.5, 0.5]
    return x0


class _CvxpyPeer:
    """The rocket's SOCP in CVXPY with x0 as a Parameter; one solver and its options."""

    def __init__(self, prob, solver, **options):
        from ..experiments.rocket import ClarabelReference

        self.ref = ClarabelReference(prob)
        self.solver, self.options = solver, options

    def __call__(self, x0, x_ref):
        import cvxpy as cp

        self.ref.x0.value, self.ref.xr.value = x0, x_ref
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                self.ref.problem.solve(solver=self.solver, **self.options)
            except cp.error.SolverError:
                return None, "error", np.nan
        stats = self.ref.problem.solver_stats
        u = self.ref.u.value
        return (u[0] if u is not None else None), self.ref.problem.status, stats.solve_time


def measure(K, seed=0, thrust_cone=None):
    """Rows of the table (one per solver) for ``K`` initial states (``thrust_cone``: the
    thrust cone's coefficient, default the example's)."""
    from .. import TinyMPC
    from ..experiments import rocket

    cfg = rocket.CONFIGS["feasible"]
    prob = rocket.problem(**cfg, thrust_cone=thrust_cone or rocket.THRUST_CONE)
    x_ref = rocket.reference_trajectory(0, cfg["horizon"])
    prob.set_references(x_ref=x_ref)
    # Clarabel as tightly as it goes (at 1e-12 and its default regularisation its inputs
    # are 1e-10..3e-10 off the tighter point's on the active-cone family)
    reference = _CvxpyPeer(prob, "CLARABEL", tol_gap_abs=1e-14, tol_gap_rel=1e-14,
                           tol_feas=1e-14, tol_ktratio=1e-10,
                           static_regularization_constant=1e-12, max_iter=1000)
    # feasible initial states only (the reference optimal): K of them
    X0, refs = [], []
    for x0 in initial_states(10 * K, seed):
        if prob.state_violation(0, x0)[0] > 0:   # x_1 = x0 must meet the stage-1 set
            continue
        ref = reference(x0, x_ref)
        if ref[0] is not None and ref[1] == "optimal":
            X0.append(x0)
            refs.append(ref)
        if len(X0) == K:
            break
    solvers = {
        "TinyMPC (eps 1e-3)": dict(eps_abs=1e-3, eps_rel=1e-3),
        "TinyMPC (eps 1e-6)": dict(eps_abs=1e-6, eps_rel=1e-6, max_iter=5000),
        "TinyMPC (eps 1e-8)": dict(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000),
    }
    rows = []
    for name, opts in solvers.items():
        solver = TinyMPC(prob, rho_scaling="auto", warm_start=False, **opts)
        solver.solve(X0[0])                      # warm the caches and code paths
        times, errs, statuses = [], [], []
        for x0, (u_ref, st, _) in zip(X0, refs):
            t = time.perf_counter()
            sol = solver.solve(x0)
            times.append(time.perf_counter() - t)
            statuses.append(sol.status)
            if u_ref is not None:
                errs.append(float(np.max(np.abs(sol.u[0] - u_ref))))
        rows.append(_row(name, times, errs, statuses, "solved"))
    for name, solver, options in (("Clarabel (default)", "CLARABEL", {}),
                                  ("SCS (eps 1e-6)", "SCS", dict(eps_abs=1e-6, eps_rel=1e-6))):
        peer = _CvxpyPeer(prob, solver, **options)
        peer(X0[0], x_ref)
        times, errs, statuses = [], [], []
        for x0, (u_ref, _, _) in zip(X0, refs):
            u, st, t = peer(x0, x_ref)
            times.append(t)
            statuses.append(st)
            if u is not None and u_ref is not None:
                errs.append(float(np.max(np.abs(u - u_ref))))
        rows.append(_row(name, times, errs, statuses, "optimal"))
    return rows


def _row(name, times, errs, statuses, ok):
    t = np.array(times) * 1e6
    e = np.array(errs) if errs else np.array([np.nan])
    return dict(solver=name, median_us=float(np.median(t)), p99_us=float(np.percentile(t, 99)),
                err_median=float(np.median(e)), err_p99=float(np.percentile(e, 99)),
                ok=sum(s == ok for s in statuses), count=len(statuses))


def format_table(rows):
    head = ("| solver | solved | time median [us] | time p99 [us] | u0 error median | "
            "u0 error p99 |")
    lines = [head, "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['solver']} | {r['ok']}/{r['count']} | {r['median_us']:.0f} | "
                     f"{r['p99_us']:.0f} | {r['err_median']:.1e} | {r['err_p99']:.1e} |")
    return "\n".join(lines)


def targets(rows):
    """The issue's target: median >= 10x faster than Clarabel at matched accuracy."""
    tiny = [r for r in rows if r["solver"].startswith("TinyMPC")]
    out = []
    for peer in (r for r in rows if not r["solver"].startswith("TinyMPC")):
        matched = [r for r in tiny if r["err_p99"] <= max(peer["err_p99"], 1e-9)]
        if not matched:
            out.append(f"- vs {peer['solver']}: no TinyMPC row as accurate (its p99 error "
                       f"{peer['err_p99']:.1e})")
            continue
        best = min(matched, key=lambda r: r["median_us"])
        ratio = peer["median_us"] / best["median_us"]
        out.append(f"- vs {peer['solver']} (p99 error {peer['err_p99']:.1e}): {best['solver']} "
                   f"is {ratio:.2f}x faster at the median (target >= 10x: "
                   f"{'met' if ratio >= 10 else 'missed'})")
    return out


def main(argv=None):
    p = report.sub_parser("python -m tinympc bench --cones", __doc__, "--cones", DOC_BEGIN, DOC_END,
                          "docs/cones.md")
    p.add_argument("--quick", action="store_true", help="10 initial states")
    p.add_argument("--states", type=int, default=None, help="initial states (default 100)")
    p.add_argument("--seed", type=int, default=0)
    options = p.parse_args(argv)
    K = options.states or (10 if options.quick else 100)
    if K < 1:
        p.error("--states: must be at least 1")
    lines = []
    for title, cone in (("The official rocket (thrust cone 0.25: the cones inactive at the "
                         "optima)", None),
                        (f"Thrust cone {ACTIVE_THRUST_CONE} (active on the first stages)",
                         ACTIVE_THRUST_CONE)):
        rows = measure(K, options.seed, cone)
        lines += [f"**{title}**", "", format_table(rows), "", *targets(rows), ""]
    lines = lines[:-1]
    print("\n".join(lines))
    if options.doc:
        head = (f"Written by `python -m tinympc bench --cones --doc` ({K} initial states of "
                f"the rocket, N = 20, cold solves; peers timed by their own solve_time).\n\n")
        report.update_doc(options.doc, head + "\n".join(lines), {}, begin=DOC_BEGIN,
                          end=DOC_END)
    return 0
