"""Reference engine: the ADMM iteration of TinyMPC (paper, Algorithm 1) in NumPy.

One function per algorithm step, named after the paper:
:func:`update_linear_cost`, :func:`backward_pass`, :func:`forward_pass`,
:func:`update_slacks`, :func:`update_duals`, then the residuals, the
termination test, the primal-infeasibility certificate and the rho switch.
"""

import math
import time

import numpy as np

from ..problem import stage_matrix, stage_products, stage_vector
from ..sets import StageSets
from ..solution import MAX_ITER_REACHED, PRIMAL_INFEASIBLE, SOLVED, TIME_LIMIT_REACHED


def copies(prob, ws):
    """The consensus copies ADMM keeps: ``(state copies, input copies)``, each a list of
    ``(sets, slack, scaled dual, previous slack)``. The first copy of each side belongs to the
    boxes and halfspaces (:class:`~tinympc.sets.StageSets`, projected exactly together); the
    cones (:class:`~tinympc.sets.ConeSets`), where present, have a copy of their own, so the
    primal step's weight is ``rho`` per copy (:attr:`MPCProblem.penalty_copies`)."""
    xc = [(prob.x_sets, ws.z, ws.y, ws.z_prev)]
    uc = [(prob.u_sets, ws.w, ws.g, ws.w_prev)]
    if len(ws.zc):
        xc.append((prob.x_cones, ws.zc, ws.yc, ws.zc_prev))
    if len(ws.wc):
        uc.append((prob.u_cones, ws.wc, ws.gc, ws.wc_prev))
    return xc, uc


def update_linear_cost(prob, ws, rho, rho_u=None):
    """Linear cost of the primal step: q~ = q + rho sum_c (y_c - z_c), r~ = r + rho_u sum_c
    (g_c - w_c) over the consensus copies (one without cones: q + rho (y - z)); ``rho_u``, the
    inputs' penalty, defaults to ``rho``."""
    xc, uc = copies(prob, ws)
    rho_u = rho if rho_u is None else rho_u
    for out, lin, side, rho in ((ws.qt, ws.q, xc, rho), (ws.rt, ws.r, uc, rho_u)):
        np.subtract(side[0][2], side[0][1], out=out)
        for _, slack, dual, _ in side[1:]:
            out += dual
            out -= slack
        out *= rho
        out += lin


def backward_pass(prob, cache, ws):
    """Riccati backward pass for the feedforward d_k and the linear cost-to-go p_k."""
    A, B, N = prob.A, prob.B, prob.N
    ws.p[N - 1] = ws.qt[N - 1]
    for k in range(N - 2, -1, -1):
        j = cache.index(k)
        ph = ws.p[k + 1] + cache.Pf[j]
        t = stage_matrix(B, k).T @ ph + ws.rt[k]
        ws.d[k] = cache.C1[j] @ t
        if k > 0:
            ws.p[k] = ws.qt[k] + stage_matrix(A, k).T @ ph - cache.K[j].T @ t


def forward_pass(prob, cache, ws):
    """Roll out u_k = -K_k x_k - d_k, x_{k+1} = A_k x_k + B_k u_k + f_k from x_1 = x0."""
    A, B, f = prob.A, prob.B, prob.f
    ws.x[0] = ws.x0
    for k in range(prob.N - 1):
        j = cache.index(k)
        ws.u[k] = -(cache.K[j] @ ws.x[k]) - ws.d[k]
        ws.x[k + 1] = (stage_matrix(A, k) @ ws.x[k] + stage_matrix(B, k) @ ws.u[k]
                       + stage_vector(f, k))


def _project_all(sets, first, V, Z, NU):
    if isinstance(sets, StageSets) and sets.num_halfspaces == 0:
        np.clip(V[first:], sets.lower[first:], sets.upper[first:], out=Z[first:])
        return
    for k in range(first, sets.stages):
        Z[k], nu = sets.project(k, V[k])
        if NU is not None:
            NU[k] = nu


def update_slacks(prob, ws):
    """z_c = proj_{X_c}(x + y_c) (stages 2..N), w_c = proj_{U_c}(u + g_c), for every copy c."""
    ws.nu_x_prev[...] = ws.nu_x
    ws.nu_u_prev[...] = ws.nu_u
    xc, uc = copies(prob, ws)
    for c, (sets, slack, dual, prev) in enumerate(xc):
        prev[...] = slack
        _project_all(sets, 1, ws.x + dual, slack, ws.nu_x if c == 0 else None)
        slack[0] = ws.x[0]
    for c, (sets, slack, dual, prev) in enumerate(uc):
        prev[...] = slack
        _project_all(sets, 0, ws.u + dual, slack, ws.nu_u if c == 0 else None)


def output_slack(prob, ws):
    """The output of a solve: u = w (inside the input sets), x rolled out from x0 with it.

    With input cones, ``w`` is in the boxes and halfspaces but only the cones' copy ``wc``
    is in the cones: alternating projections from ``w`` (cones, then boxes and halfspaces,
    at most :data:`OUTPUT_PROJECTIONS` rounds) make the output meet the cones too; where
    they have not, the output is the farthest point toward it from an anchor in both sets
    (:func:`_toward_anchor`). The boxes and halfspaces hold exactly.
    """
    u = ws.w.copy()
    # w is the projection of u + g, exact to its KKT test relative to |u + g|, which grows
    # with the duals (an infeasible problem: input rows missed by 6e-5): where w misses its
    # set beyond rounding it is projected again, from itself
    sets = prob.u_sets
    if sets.num_halfspaces:
        for k in range(prob.N - 1):
            if sets.violation(k, u[k]) > OUTPUT_SET_TOL * max(1.0, float(np.max(np.abs(u[k])))):
                u[k] = sets.project(k, u[k])[0]
    if len(ws.wc):
        _intersect_cones(prob.u_sets, prob.u_cones, u)
    ws.u[...] = u
    ws.x[...] = prob.rollout(ws.x0, u)


#: Rounds of alternating projections that put the output inside both the cones and the boxes.
OUTPUT_PROJECTIONS = 50
#: Relative tolerance (to max(1, |u|)) within which the output input is taken to be in its
#: sets: the cones' check, and the re-projection of input rows the slack misses.
OUTPUT_SET_TOL = 1e-12
#: Halvings of the segment from the anchor (:func:`_toward_anchor`).
OUTPUT_BISECTIONS = 60
#: Depths of the interior anchor's rounds, relative to max(1, |u|) (:func:`_interior_anchor`).
OUTPUT_DEPTHS = (0.3, 0.1, 1e-2, 1e-3, 1e-4, 1e-6)


def _within(violation, v):
    return violation <= OUTPUT_SET_TOL * max(1.0, float(np.max(np.abs(v))))


def _intersect_cones(sets, cones, u):
    for k in range(len(u)):
        for _ in range(OUTPUT_PROJECTIONS):
            if _within(cones.violation(k, u[k]), u[k]):
                break
            u[k] = sets.project(k, cones.project(k, u[k])[0])[0]
        else:
            if not _within(cones.violation(k, u[k]), u[k]):
                u[k] = _toward_anchor(sets, cones, k, u[k])


def _toward_anchor(sets, cones, k, u):
    """``u`` (in stage ``k``'s boxes and halfspaces, not its cones) moved to the farthest
    point toward it, from an anchor in both, that the cones hold (a bisection; the segment
    stays in the boxes and halfspaces, as both ends are). The anchor is the cones' own
    (:meth:`~tinympc.sets.ConeSets.anchor`) when the boxes and halfspaces hold it, else its
    projection onto them when the cones still hold that, or with the cones at their widest
    within the box (:meth:`~tinympc.sets.ConeSets.widest`) when both hold that, else
    :func:`_interior_anchor`'s point; without one, ``u`` is kept (its cone violation is
    what the alternating projections left)."""
    a = cones.anchor(k, u)
    if not _within(sets.violation(k, a), a):
        a = sets.project(k, a)[0]
        if not _within(cones.violation(k, a), a):
            # the cones at their widest within the box (a cone narrow beside its box)
            w = cones.widest(k, a, sets.upper[k])
            if _within(sets.violation(k, w), w) and _within(cones.violation(k, w), w):
                a = w
            else:
                a = _interior_anchor(sets, cones, k, u)
                if a is None:
                    return u
    lo, hi = 0.0, 1.0
    for _ in range(OUTPUT_BISECTIONS):
        t = 0.5 * (lo + hi)
        point = a + t * (u - a)
        if _within(cones.violation(k, point), point):
            lo = t
        else:
            hi = t
    return a + lo * (u - a)


def _interior_anchor(sets, cones, k, u):
    """A point of both sets found from ``u`` (in the boxes and halfspaces) by alternating
    projections onto the points of the cones at a depth inside them
    (:meth:`~tinympc.sets.ConeSets.project_within`) and onto the boxes and halfspaces:
    within that depth of the shrunk cones, the boxes' point is in the cones. Depths
    :data:`OUTPUT_DEPTHS` (relative to ``max(1, |u|)``), :data:`OUTPUT_PROJECTIONS` rounds
    each; ``None`` when none is found (``interior_anchor`` in C)."""
    scale = max(1.0, float(np.max(np.abs(u))))
    v = u
    for depth in OUTPUT_DEPTHS:
        for _ in range(OUTPUT_PROJECTIONS):
            v = sets.project(k, cones.project_within(k, v, depth * scale))[0]
            if _within(cones.violation(k, v), v):
                return v
    return None


def update_duals(prob, ws):
    """Scaled dual update y_c += x - z_c, g_c += u - w_c for every copy c."""
    xc, uc = copies(prob, ws)
    for _, slack, dual, _ in xc:
        dual[1:] += ws.x[1:] - slack[1:]
    for _, slack, dual, _ in uc:
        dual += ws.u - slack


def output_states_hold(prob, ws, st, pscale_b):
    """Whether the output's states (x0 rolled out with the input slack ``w``, as
    :func:`output_slack` returns them) meet the states' sets to the stated primal tolerance
    of their block (x_2..x_{N-1}, x_N; ``pscale_b`` the blocks' primal scales): ADMM's
    residuals are its iterate's, and the rollout of ``w`` carries ``|w - u|`` through the
    dynamics (``output_states_hold`` in C)."""
    x = prob.rollout(ws.x0, ws.w)
    kinds = [c[0] for c in copies(prob, ws)[0]]
    for k in range(1, prob.N):
        tol = st.abs_pri_tol + st.rel_pri_tol * pscale_b[1 if k == prob.N - 1 else 0]
        if any(sets.violation(k, x[k]) > tol for sets in kinds):
            return False
    return True


def _amax(*arrays):
    return max((float(np.max(np.abs(a))) if a.size else 0.0) for a in arrays)


#: The residual blocks: the states x_2..x_{N-1}, the terminal state x_N, the inputs. Each
#: must meet the tolerance relative to its own scale (a large terminal gradient cannot
#: swallow the inputs' residual).
BLOCKS = 3


def _state_blocks(arr):
    return arr[1:-1], arr[-1:]


def residuals(prob, ws, rho, rho_u=None):
    """Primal and dual residuals and the cheap part of their relative scales (infinity norms).

    Returns ``(pri, dua, pri_scale, dua_scale, blocks)``: overall ``r_pri = max |x - z_c|,
    |u - w_c|`` over the copies (states from stage 2), ``r_dua = rho max |sum_c (z_c -
    z_c_prev)|, |sum_c (w_c - w_c_prev)|`` (the primal step's stationarity error), primal
    scale ``max(|x|, |z_c|, |u|, |w_c|)``, dual scale ``rho max |y_c|, |g_c|`` (the dual
    estimate), and ``blocks``: the same four per block (:data:`BLOCKS`) as lists. The full
    dual scale also includes the cost gradient, see :func:`gradient_scales`; it is only
    computed when the decision needs it. The inputs' block uses their penalty ``rho_u``
    (default ``rho``).
    """
    xc, uc = copies(prob, ws)
    rho_u = rho if rho_u is None else rho_u
    sides = []
    for v, side, split, r in ((ws.x, xc, _state_blocks, rho), (ws.u, uc, lambda a: (a,), rho_u)):
        step = sum(slack - prev for _, slack, _, prev in side)
        for b, vb in enumerate(split(v)):
            sides.append((vb, [split(c[1])[b] for c in side], split(step)[b],
                          [split(c[2])[b] for c in side], r))
    pri_b, dua_b, pscale_b, dscale_b = [], [], [], []
    for v, slacks, step, duals, rho in sides:
        pri_b.append(_amax(*(v - z for z in slacks)))
        dua_b.append(rho * _amax(step))
        pscale_b.append(_amax(v, *slacks))
        dscale_b.append(rho * _amax(*duals))
    return (max(pri_b), max(dua_b), max(pscale_b), max(dscale_b),
            [pri_b, dua_b, pscale_b, dscale_b])


def gradient_scales(prob, ws):
    """``max |Q x_k + q_k|`` (x_2..x_{N-1}), ``|Qf x_N + q_N|``, ``max |R u_k + r_k|``."""
    Q = prob.Q if prob.Q.ndim == 2 else prob.Q[1:]
    grad_x = stage_products(Q, ws.x[1:-1]) + ws.q[1:-1]
    grad_N = prob.Qf @ ws.x[-1] + ws.q[-1]
    grad_u = stage_products(prob.R, ws.u) + ws.r
    return [_amax(grad_x), _amax(grad_N), _amax(grad_u)]


def gradient_scale(prob, ws):
    """``max |Q x_k + q_k|, |Qf x_N + q_N|, |R u_k + r_k|`` (stages 2..N for the states)."""
    return max(gradient_scales(prob, ws))


def _blocks_pass(res, scale, abs_tol, rel_tol, t=1.0):
    return all(r <= t * (abs_tol + rel_tol * s) for r, s in zip(res, scale))


def primal_infeasibility_certificate(prob, ws, rho, eps, rho_u=None):
    """OSQP-style certificate from the dual steps ``delta_c = rho (x - z_c, u - w_c)``.

    ADMM's dual steps converge to the gaps between the dynamics' affine set D and the
    constraint sets of the copies. They prove D and the sets' intersection disjoint when
    (1) their sum is orthogonal to D's directions, i.e. ``sum_c delta_c = E' mu`` for the
    dynamics matrix E (checked by a backward recursion for mu and the residual on the
    input components), and (2) the sum of the sets' support functions at their delta_c
    stays below ``inf_{v in D} delta' v = mu' b`` (b: x0 and f).
    """
    xc, uc = copies(prob, ws)
    rho_u = rho if rho_u is None else rho_u
    dxs = [rho * (ws.x - slack) for _, slack, _, _ in xc]
    dus = [rho_u * (ws.u - slack) for _, slack, _, _ in uc]
    for dx in dxs:
        dx[0] = 0.0
    dx, du = sum(dxs), sum(dus)
    norm = _amax(*dxs, *dus)
    if norm <= 1e-30:
        return False
    A, B, f, N = prob.A, prob.B, prob.f, prob.N
    mu = dx[N - 1].copy()
    orth = 0.0
    support = 0.0
    b_mu = 0.0
    xs, us = prob.x_sets, prob.u_sets
    nu_x_d = np.maximum(ws.nu_x - ws.nu_x_prev, 0.0) * rho if xs.num_halfspaces else None
    nu_u_d = np.maximum(ws.nu_u - ws.nu_u_prev, 0.0) * rho_u if us.num_halfspaces else None
    empty = np.zeros(0)
    for k in range(N - 1, 0, -1):
        # here mu = mu_{k+1} in the 1-based numbering of the certificate (row k of E)
        support += xs.support_bound(k, dxs[0][k], nu_x_d[k] if nu_x_d is not None else empty,
                                    eps * norm)
        support += sum(c[0].support_bound(k, d[k], empty, eps * norm)
                       for c, d in zip(xc[1:], dxs[1:]))
        if not math.isfinite(support):
            return False
        b_mu += float(mu @ stage_vector(f, k - 1))
        # the inputs' step made exactly -B' mu (the box's copy takes the difference): the
        # support is then bounded at a delta exactly in E's row space, and a leftover
        # within eps |delta| cannot pass for a certificate at the box's width times it
        leftover = du[k - 1] + stage_matrix(B, k - 1).T @ mu
        orth = max(orth, float(np.max(np.abs(leftover))))
        support += us.support_bound(k - 1, dus[0][k - 1] - leftover,
                                    nu_u_d[k - 1] if nu_u_d is not None else empty, eps * norm)
        support += sum(c[0].support_bound(k - 1, d[k - 1], empty, eps * norm)
                       for c, d in zip(uc[1:], dus[1:]))
        if not math.isfinite(support):
            return False
        At_mu = stage_matrix(A, k - 1).T @ mu
        mu = dx[k - 1] + At_mu if k > 1 else At_mu
    b_mu += float(mu @ ws.x0)
    return orth <= eps * norm and support - b_mu < -eps * norm


def switch_rho(ws, old_rho, new_rho):
    """Rescale the scaled duals so that the unscaled ones, rho y, are unchanged."""
    s = old_rho / new_rho
    for arr in (ws.y, ws.g, ws.nu_x, ws.nu_u, ws.nu_x_prev, ws.nu_u_prev, ws.yc, ws.gc):
        arr *= s


def choose_rho(rho_values, index, pri, dua, pri_scale, dua_scale, tolerance):
    """OSQP's rule, rho * sqrt((r_pri / scale_pri) / (r_dua / scale_dua)), on the ladder.

    When the ideal value differs from the current rho by more than ``tolerance``,
    move **one rung** of the ladder towards it (jumps across the ladder made the
    iteration cycle between far-apart values on hard problems). A zero residual is
    the rule's limit: ``r_pri = 0`` asks for a smaller rho, ``r_dua = 0`` for a
    larger one; both zero: no switch. ``rho_values`` is ascending.
    """
    if pri <= 0.0 and dua <= 0.0:
        return index
    rho = rho_values[index]
    if pri <= 0.0:
        ideal = 0.0
    elif dua <= 0.0:
        ideal = math.inf
    else:
        ideal = rho * math.sqrt((pri / max(pri_scale, 1e-30)) / (dua / max(dua_scale, 1e-30)))
    if ideal > tolerance * rho:
        return min(index + 1, len(rho_values) - 1)
    if ideal < rho / tolerance:
        return max(index - 1, 0)
    return index


def is_verified_set(prob, act, verified):
    """Whether the guess ``act`` is the last verified set or, on a time-invariant problem
    without cones, that set moved one stage earlier as the warm start was
    (``polish_guess_is_verified`` in C): in a closed loop the held input limits of a
    saturation move one stage earlier per step. When the verified set holds nothing at its
    last stages (:meth:`~tinympc.polish.ActiveSet.tail_free`) the C core's kept
    factorisation moves with it (``polish_shift_stage``); otherwise the moved set is tried
    only if it differs from the verified one before stage N/2 (a wrong guess then costs the
    C core at most half a factorisation)."""
    if act.key == verified.key:
        return True
    if (prob.time_varying or prob.x_cones or prob.u_cones
            or act.key != verified.moved_earlier().key):
        return False
    return verified.tail_free() or 2 * act.latest_differing_stage(verified) < prob.N


def _polish_warm_step(prob, cache, settings, ws, polisher):
    """The polish of a warm step (``polish_warm_step`` in the C core): a last verified set
    exists, so ``ws`` holds the previous solve's iterate, shifted; when the guess from it
    is that set (:func:`is_verified_set`), it is polished before any ADMM iteration. A guess
    that fails only by its multipliers' signs (the point feasible) gets one repair
    (:func:`~tinympc.polish.repair_active_set`: it releases them); any other failure is
    left to ADMM. Verified, it is the answer and the ADMM iterate becomes that solution
    (:func:`polish_into_iterate`). Returns ``(attempts, result)``: ``result`` is ``None``
    unless verified (ADMM then runs as without it)."""
    from ..polish import guess_active_set, repair_active_set
    act = guess_active_set(prob, ws, cache.rho, cache.rho_u)
    if not is_verified_set(prob, act, ws.verified_set):
        return 0, None
    tol = settings.polish_tol
    result = polisher.polish(ws, cache.rho, tol, settings.polish_refine_iter, 0, act=act,
                             rho_u=cache.rho_u)
    if (not result.verified and polisher.repairs > 0
            and result.primal_relative <= tol):
        repaired = repair_active_set(prob, result, tol)
        if repaired is not None:
            result = polisher.solve_on(repaired, ws, cache.rho, tol,
                                       settings.polish_refine_iter, cache.rho_u)
    if not result.verified:
        return 1, None
    ws.verified_set = result.active
    polish_into_iterate(prob, ws, result, cache.rho, cache.rho_u)
    return 1, result


def polish_into_iterate(prob, ws, result, rho, rho_u):
    """A verified polish in ADMM's variables, the fixed point of the box-and-halfspace copy
    (``polish_into_iterate`` in C): slacks = the point, scaled duals = (lam + G'eta) / rho,
    scaled halfspace multipliers eta / rho; states from stage 2 (x_1 = x0 is data)."""
    d = result.duals
    for sets, V, lam, eta, r, slack, dual, nu, first in (
            (prob.x_sets, result.x, d["x_box"], d["x_rows"], rho, ws.z, ws.y, ws.nu_x, 1),
            (prob.u_sets, result.u, d["u_box"], d["u_rows"], rho_u, ws.w, ws.g, ws.nu_u, 0)):
        total = lam + np.einsum("kpd,kp->kd", sets.G, eta) if sets.num_halfspaces else lam
        slack[first:] = V[first:]
        dual[first:] = total[first:] / r
        if sets.num_halfspaces:
            nu[first:] = eta[first:] / r


class _PolishAtChecks:
    """The polish attempts of a solve (``polish_at_check`` in the C core).

    At each termination check the active set is guessed; a polish is tried when ADMM
    has converged or the guess has been unchanged for ``polish_stable`` checks, once
    per guess, or at once when the guess is the last verified set (``ws.verified_set``,
    with ``polish_stable`` > 0). Before ADMM's convergence a guess holding a cone is tried in its
    cones-inactive form (its boxes and halfspaces, no cone held), without repairs and with
    at most :data:`~tinympc.polish.POLISH_EARLY_REFINE` refinement steps; that form is
    guessed at every :data:`~tinympc.polish.POLISH_CONE_FREE_EVERY`-th such check only (its
    stability counted over those).
    """

    def __init__(self, prob, polisher, settings):
        self.prob, self.polisher, self.settings = prob, polisher, settings
        self.key = None
        self.stable = 0
        self.tried = 0    # 1: polished with repairs, 2: without (the cones-inactive form)
        self.held = 0     # checks whose guess held a cone before ADMM's convergence
        self.attempts = 0

    def __call__(self, ws, rho, converged, rho_u=None):
        from ..polish import (POLISH_CONE_FREE_EVERY, POLISH_EARLY_REFINE, ActiveSet,
                              guess_active_set)

        st = self.settings
        act = guess_active_set(self.prob, ws, rho, rho_u)
        # The cones' copies carry multipliers long after the cones have left the optimal
        # active set, while an early held cone is rarely right (each wrong one costs Newton
        # steps and repairs): before convergence, the cones-inactive form of the guess.
        cone_free = not converged and bool(act.x_cones.any() or act.u_cones.any())
        if cone_free:
            self.held += 1
            if st.polish_stable <= 0 or self.held % POLISH_CONE_FREE_EVERY:
                return None
            act = ActiveSet(act.x_upper, act.x_lower, act.x_rows, act.u_upper, act.u_lower,
                            act.u_rows, np.zeros_like(act.x_cones), np.zeros_like(act.u_cones))
        if act.key == self.key:
            self.stable += 1
        else:
            self.key, self.stable, self.tried = act.key, 0, 0
        # A guess equal to the last verified set (warm-start state; in a closed loop the
        # active set rarely changes from one step to the next) is tried at once.
        kept = (st.polish_stable > 0 and not cone_free and ws.verified_set is not None
                and act.key == ws.verified_set.key)
        if self.tried == 1 or (self.tried and cone_free) or not (
                converged or kept or (st.polish_stable > 0 and self.stable >= st.polish_stable)):
            return None
        self.tried = 2 if cone_free else 1
        self.attempts += 1
        refine, repairs = st.polish_refine_iter, self.polisher.repairs
        if cone_free:
            refine, repairs = min(refine, POLISH_EARLY_REFINE), 0
        result = self.polisher.polish(ws, rho, st.polish_tol, refine, repairs, act=act,
                                      rho_u=rho_u)
        if not result.verified:
            return None
        ws.verified_set = result.active
        return result


def first_transition_least(prob, x0):
    """Per stage-2 state row, the least ``g'x_2 - h`` any input in the stage-1 box reaches:
    ``2 n + p`` entries (the upper bounds, the lower bounds, the halfspace rows), ``-inf``
    for an infinite row. A positive entry proves the problem infeasible by at least that."""
    rows, GA, c = _first_transition_rows(prob)
    least = np.full(2 * prob.n + prob.x_sets.num_halfspaces, -np.inf)
    least[rows] = GA @ x0 + c
    return least


def _first_transition_rows(prob):
    """The finite stage-2 rows ``g'x_2 <= h`` (numbered: the upper bounds, the lower bounds,
    the halfspace rows) as ``least = GA x0 + c`` over u_1's box; kept on the problem while
    its model and sets are the same objects (``update`` replaces them, never mutates)."""
    key = tuple(map(id, (prob.A, prob.B, prob.f, prob.x_sets, prob.u_sets)))
    kept = getattr(prob, "_first_transition", None)
    if kept is not None and kept[0] == key:
        return kept[1]
    A, B, f = stage_matrix(prob.A, 0), stage_matrix(prob.B, 0), stage_vector(prob.f, 0)
    lo, hi = prob.u_sets.lower[0], prob.u_sets.upper[0]
    xs, n = prob.x_sets, prob.n
    G = np.vstack([np.eye(n), -np.eye(n), xs.G[1]])
    h = np.concatenate([xs.upper[1], -xs.lower[1], xs.h[1]])
    rows = np.flatnonzero(np.isfinite(h))
    G, h = G[rows], h[rows]
    C = G @ B
    with np.errstate(invalid="ignore"):
        best = np.where(C > 0, C * lo, np.where(C < 0, C * hi, 0.0))
    data = (rows, G @ A, G @ f + np.sum(best, axis=1) - h)
    object.__setattr__(prob, "_first_transition", (key, data))
    return data


def x0_violation(prob, x0):
    """How far ``x0`` leaves the problem infeasible as far as stage 1's data tell
    (``tiny_x0_violation``): the largest of x_1 = x0's violation of the stage-1 state sets
    (x_1 is data, not iterated on) and of :func:`first_transition_least` (no input in the
    stage-1 box brings x_2 into a stage-2 state row); <= 0 inside. A solve whose x0 is
    beyond the primal tolerance is primal infeasible and not polished."""
    return max(prob.x_sets.violation(0, x0), prob.x_cones.violation(0, x0),
               float(np.max(first_transition_least(prob, x0))))


def solve(prob, caches, settings, ws, polisher=None):
    """Run ADMM (and polishing, with a ``polisher``) until termination.

    Returns a dict of run statistics; ``polished`` is the verified
    :class:`~tinympc.polish.PolishResult` or ``None``. A polish is tried when ADMM meets
    the tolerances (and earlier, see ``polish_stable``); a verified one ends the solve.
    A failed one at convergence continues ADMM at a tenth of the tolerances (six times
    at most, and for at most ``it + 50`` more iterations than the first convergence took,
    ending with the first iterate there that meets the stated tolerances); at
    ``max_iter`` the status is that of the last iterate against the stated tolerances.
    """
    rho_values = [c.rho for c in caches]
    start = time.perf_counter()
    status = MAX_ITER_REACHED
    pri = dua = math.inf
    switches = 0
    it = 0
    tighten = 1.0
    retry_until = None
    x0_feasible = x0_violation(prob, ws.x0) <= (settings.abs_pri_tol + settings.rel_pri_tol
                                                * float(np.max(np.abs(ws.x0))))
    polishing = polisher is not None and settings.polishing and x0_feasible
    at_check = _PolishAtChecks(prob, polisher, settings) if polishing else None
    polished = None
    attempts = 0
    if (polishing and settings.polish_stable > 0 and ws.verified_set is not None
            and not prob.x_cones and not prob.u_cones):
        # A warm step is polished before any iteration; not with cones, whose early
        # guesses are rarely right (_PolishAtChecks).
        attempts, polished = _polish_warm_step(prob, caches[ws.rho_index], settings, ws,
                                               polisher)
        if polished is not None:
            status = SOLVED
    next_adapt = settings.adaptive_rho_interval
    for it in range(1, settings.max_iter + 1) if polished is None else ():
        cache = caches[ws.rho_index]
        rho, rho_u = cache.rho, cache.rho_u
        update_linear_cost(prob, ws, rho, rho_u)
        backward_pass(prob, cache, ws)
        forward_pass(prob, cache, ws)
        update_slacks(prob, ws)
        update_duals(prob, ws)
        if it % settings.check_termination == 0 or it == settings.max_iter:
            pri, dua, pri_scale, dua_scale, (pri_b, dua_b, pscale_b, dscale_b) = \
                residuals(prob, ws, rho, rho_u)
            st = settings
            eps_pri = st.abs_pri_tol + st.rel_pri_tol * pri_scale
            eps_dua = st.abs_dua_tol + st.rel_dua_tol * dua_scale
            adapt = (st.adaptive_rho and len(caches) > 1
                     and it >= next_adapt)
            pri_ok = _blocks_pass(pri_b, pscale_b, st.abs_pri_tol, st.rel_pri_tol)
            full_scale = False
            if (pri_ok and st.rel_dua_tol > 0
                    and not _blocks_pass(dua_b, dscale_b, st.abs_dua_tol, st.rel_dua_tol)) \
                    or adapt:
                # The dual scales' cost-gradient parts are needed: compute them now.
                dscale_b = [max(a, b) for a, b in zip(dscale_b, gradient_scales(prob, ws))]
                dua_scale = max(dua_scale, *dscale_b)
                eps_dua = st.abs_dua_tol + st.rel_dua_tol * dua_scale
                full_scale = True
            if st.verbose:
                print(f"iter {it:5d}  r_pri {pri:.3e} ({eps_pri:.1e})  "
                      f"r_dua {dua:.3e} ({eps_dua:.1e})  rho {rho:.3g}")
            converged = (_blocks_pass(pri_b, pscale_b, st.abs_pri_tol, st.rel_pri_tol, tighten)
                         and _blocks_pass(dua_b, dscale_b, st.abs_dua_tol, st.rel_dua_tol,
                                          tighten))
            if polishing:
                polished = at_check(ws, rho, converged, rho_u)
                if polished is not None:
                    status = SOLVED
                    if not prob.x_cones and not prob.u_cones:
                        # the next step's warm start (and guess) from the exact solution
                        polish_into_iterate(prob, ws, polished, rho, rho_u)
                    break
            if converged:
                # Without polishing, or after a polish failed: a tenth of the tolerances,
                # six times at most (then the iterate is as good as ADMM gets it).
                if not polishing or tighten < 2e-6:
                    # solved when the states returned meet the tolerance too; else on
                    if output_states_hold(prob, ws, st, pscale_b):
                        status = SOLVED
                        break
                else:
                    tighten *= 0.1
                    # And at most as many iterations again (at least 50) as the first
                    # convergence took: a problem infeasible below the tolerance never
                    # polishes.
                    if retry_until is None:
                        retry_until = 2 * it + 50
            if retry_until is not None and it >= retry_until and pri_ok and _blocks_pass(
                    dua_b, dscale_b, st.abs_dua_tol, st.rel_dua_tol) and output_states_hold(
                    prob, ws, st, pscale_b):
                status = SOLVED
                break
            if (settings.check_infeasibility and it % settings.infeasibility_check_interval == 0
                    and primal_infeasibility_certificate(
                        prob, ws, rho, settings.eps_primal_infeasible, rho_u)):
                status = PRIMAL_INFEASIBLE
                break
            if adapt and full_scale:
                new_index = choose_rho(rho_values, ws.rho_index, pri, dua, pri_scale, dua_scale,
                                       settings.adaptive_rho_tolerance)
                if new_index != ws.rho_index:
                    switch_rho(ws, rho, rho_values[new_index])
                    ws.rho_index = new_index
                    switches += 1
                next_adapt = it + settings.adaptive_rho_interval * (1 << min(switches, 20))
            if it == settings.max_iter and pri_ok and _blocks_pass(
                    dua_b, dscale_b, st.abs_dua_tol, st.rel_dua_tol) and output_states_hold(
                    prob, ws, st, pscale_b):
                status = SOLVED   # the last iterate meets the stated tolerances
        if settings.time_limit > 0 and time.perf_counter() - start >= settings.time_limit:
            if it % settings.check_termination != 0:
                pri, dua, _, _, _ = residuals(prob, ws, rho, rho_u)
            status = TIME_LIMIT_REACHED
            break
    if polished is not None:
        ws.x[...] = polished.x
        ws.u[...] = polished.u
        pri, dua = polished.primal_residual, polished.dual_residual
    else:
        output_slack(prob, ws)
    return dict(status=status if x0_feasible else PRIMAL_INFEASIBLE, iterations=it,
                primal_residual=pri, dual_residual=dua, rho=caches[ws.rho_index].rho,
                rho_switches=switches, polished=polished,
                polish_attempts=attempts + (at_check.attempts if at_check else 0),
                x0_feasible=x0_feasible)


class Bound:
    """The reference engine bound to one solver's problem, caches and workspace (the engine
    protocol of :func:`tinympc.engine.c_engine.bind`)."""

    name = "numpy_engine"

    def __init__(self, prob, caches, ws):
        self.prob, self.caches, self.ws = prob, caches, ws

    def solve(self, settings, polisher=None):
        return solve(self.prob, self.caches, settings, self.ws, polisher)

    def shift(self):
        """Receding-horizon shift of the warm start (:meth:`Workspace.shift`)."""
        self.ws.shift()


def bind(prob, caches, ws, previous=None):
    """Bind the engine to ``prob``, ``caches`` and ``ws`` (``previous`` is not needed)."""
    return Bound(prob, caches, ws)
