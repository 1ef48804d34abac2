"""Benchmark of second-order cone problems against the conic peers.

``python -m tinympc bench --cones [--quick] [--states K] [--doc docs/cones.md]``

Three families of the official rocket-landing model (:mod:`tinympc.experiments.rocket`,
"feasible" configuration: thrust cone, glide-slope cone, box, gravity in the affine term,
N = 20):

- the official rocket: ``K`` feasible initial states drawn around the example's start, its
  cones inactive at these optima;
- the same with a thrust cone of coefficient :data:`ACTIVE_THRUST_CONE` (0.05), active on
  the first stages;
- the landing: the states of the feasible closed loop of ``demo rocket``
  (:func:`tinympc.experiments.rocket.landing`, its ``rho_scaling="auto"`` loop), each with
  its step's reference, ``K`` of them evenly spread over the descent (the box and the cones
  near the ground come in here).

Draws outside the stage-1 set or that the reference finds infeasible are skipped (at most
10 K draws). On the landing's later states the reference reports "optimal_inaccurate" (its
1e-14 is out of reach there; it agrees with TinyMPC's verified polish to about 2e-7, closer
than at 1e-12, where it says "optimal"): in that family those states are kept, and its
error columns are floored by the reference. Each solver solves the same SOCP from each state, cold:

- TinyMPC natively (C core) at its default settings with the tolerances 1e-3 (its default),
  1e-6 and 1e-8, and the same with ``rho_scaling="auto"`` (a penalty per side,
  docs/algorithm.md), which the rocket demo uses;
- Clarabel (default tolerances) and SCS (eps 1e-6) through CVXPY with Parameters, timed by
  their own ``solve_time`` (CVXPY's canonicalization excluded, so the peers get their
  best case);
- the reference: Clarabel at 1e-14 with a small static regularisation (1e-12).

It reports per solver the median and p99 solve time, the first input's error against the
reference (median, p99), the statuses, and, for each of TinyMPC's two settings, the time
ratio to each peer at matched accuracy (the row of that setting whose p99 error is at most
the peer's). Times come from a shared machine: compare the ratios within one run.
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


#: TinyMPC's rows: a name per tolerance, and the settings they add to the solver's defaults.
TOLERANCES = {
    "eps 1e-3": dict(eps_abs=1e-3, eps_rel=1e-3),
    "eps 1e-6": dict(eps_abs=1e-6, eps_rel=1e-6, max_iter=5000),
    "eps 1e-8": dict(eps_abs=1e-8, eps_rel=1e-8, max_iter=20000),
}
#: TinyMPC's two settings: its defaults, and a penalty per side (the rocket demo's).
SETTINGS = {"": {}, ", rho_scaling auto": dict(rho_scaling="auto")}

#: Families of :func:`measure`.
FAMILIES = ("official", "active", "landing")


def _tiny_name(tol, setting):
    return f"TinyMPC ({tol}{setting})"


def _reference_solver(prob):
    # Clarabel as tightly as it goes (at 1e-12 and its default regularisation its inputs
    # are 1e-10..3e-10 off the tighter point's on the active-cone family)
    return _CvxpyPeer(prob, "CLARABEL", tol_gap_abs=1e-14, tol_gap_rel=1e-14,
                      tol_feas=1e-14, tol_ktratio=1e-10,
                      static_regularization_constant=1e-12, max_iter=1000)


def cases(family, K, seed=0):
    """``(problem, [(x0, x_ref, reference u_1), ...])`` of a family (see the module doc): at
    most ``K`` states whose reference is optimal (the landing's: or optimal_inaccurate at its
    1e-14)."""
    from ..experiments import rocket

    cfg = rocket.CONFIGS["feasible"]
    cone = ACTIVE_THRUST_CONE if family == "active" else rocket.THRUST_CONE
    prob = rocket.problem(**cfg, thrust_cone=cone)
    if family == "landing":
        loop = rocket.landing("feasible", reference=False)
        steps = len(loop["x"]) - 1
        picks = np.unique(np.linspace(0, steps - 1, min(K, steps)).round().astype(int))
        draws = [(loop["x"][k], rocket.reference_trajectory(k, cfg["horizon"]))
                 for k in picks]
    else:
        x_ref = rocket.reference_trajectory(0, cfg["horizon"])
        draws = ((x0, x_ref) for x0 in initial_states(10 * K, seed))
    reference = _reference_solver(prob)
    out = []
    for x0, x_ref in draws:
        if prob.state_violation(0, x0)[0] > 0:   # x_1 = x0 must meet the stage-1 set
            continue
        u_ref, status, _ = reference(x0, x_ref)
        if u_ref is not None and (status == "optimal" or (
                family == "landing" and status == "optimal_inaccurate")):
            out.append((x0, x_ref, u_ref))
        if len(out) == K:
            break
    return prob, out


def measure(K, seed=0, thrust_cone=None, family=None):
    """Rows of the table (one per solver) for ``K`` states of ``family`` (one of
    :data:`FAMILIES`; by default "official", or "active" when ``thrust_cone`` is
    :data:`ACTIVE_THRUST_CONE`)."""
    from .. import TinyMPC

    if family is None:
        family = "active" if thrust_cone == ACTIVE_THRUST_CONE else "official"
    prob, states = cases(family, K, seed)
    rows = []
    for setting, extra in SETTINGS.items():
        for tol, opts in TOLERANCES.items():
            solver = TinyMPC(prob, warm_start=False, **extra, **opts)
            solver.update(x_ref=states[0][1])
            solver.solve(states[0][0])                # warm the caches and code paths
            times, errs, statuses = [], [], []
            for x0, x_ref, u_ref in states:
                solver.update(x_ref=x_ref)
                t = time.perf_counter()
                sol = solver.solve(x0)
                times.append(time.perf_counter() - t)
                statuses.append(sol.status)
                errs.append(float(np.max(np.abs(sol.u[0] - u_ref))))
            rows.append(_row(_tiny_name(tol, setting), times, errs, statuses, "solved"))
    for name, solver, options in (("Clarabel (default)", "CLARABEL", {}),
                                  ("SCS (eps 1e-6)", "SCS", dict(eps_abs=1e-6, eps_rel=1e-6))):
        peer = _CvxpyPeer(prob, solver, **options)
        peer(states[0][0], states[0][1])
        times, errs, statuses = [], [], []
        for x0, x_ref, u_ref in states:
            u, st, t = peer(x0, x_ref)
            times.append(t)
            statuses.append(st)
            if u is not None:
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
    """The issue's target, for each of TinyMPC's settings: median >= 10x faster than each
    peer at matched accuracy."""
    out = []
    for setting in SETTINGS:
        tiny = [r for r in rows if r["solver"] in {_tiny_name(t, setting) for t in TOLERANCES}]
        label = "at its defaults" if not setting else f"with{setting.lstrip(',')}"
        for peer in (r for r in rows if not r["solver"].startswith("TinyMPC")):
            matched = [r for r in tiny if r["ok"] == r["count"]
                       and r["err_p99"] <= max(peer["err_p99"], 1e-9)]
            if not matched:
                out.append(f"- vs {peer['solver']}, TinyMPC {label}: no row as accurate with "
                           f"every state solved (the peer's p99 error {peer['err_p99']:.1e})")
                continue
            best = min(matched, key=lambda r: r["median_us"])
            ratio = peer["median_us"] / best["median_us"]
            speed = (f"{ratio:.2f}x faster" if ratio >= 1 else f"{1 / ratio:.1f}x slower")
            out.append(f"- vs {peer['solver']} (p99 error {peer['err_p99']:.1e}): "
                       f"{best['solver']} is {speed} at the median (target >= "
                       f"10x faster: {'met' if ratio >= 10 else 'missed'})")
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
    titles = {"official": "The official rocket (thrust cone 0.25: the cones inactive at the "
                          "optima)",
              "active": f"Thrust cone {ACTIVE_THRUST_CONE} (active on the first stages)",
              "landing": "The landing (states of the demo's closed loop, each with its "
                         "step's reference)"}
    for family in FAMILIES:
        rows = measure(K, options.seed, family=family)
        lines += [f"**{titles[family]}**", "", format_table(rows), "", *targets(rows), ""]
    lines = lines[:-1]
    print("\n".join(lines))
    if options.doc:
        head = (f"Written by `python -m tinympc bench --cones --doc` (up to {K} states "
                f"per family of the rocket, N = 20, cold solves; peers timed by their own "
                f"solve_time).\n\n")
        report.update_doc(options.doc, head + "\n".join(lines), {}, begin=DOC_BEGIN,
                          end=DOC_END)
    return 0
