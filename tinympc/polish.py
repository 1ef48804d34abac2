"""Polishing: the exact optimum of the stated QP from the ADMM iterate's active set.

ADMM stops at a loose tolerance; near the optimum its slacks and duals already tell
which constraints hold with equality. Polishing (OSQP's name and idea, Stellato et
al. 2020, "solution polishing") turns that guess into the exact solution:

1. **Guess** the active set from the slacks ``z, w`` and the unscaled duals
   (OSQP's rule): a box component is at its upper bound when ``upper - w < lam``
   (``lam`` the box part of the dual, positive at an upper bound), at its lower
   bound when ``w - lower < -lam``; a halfspace row is active when ``h - g'w < eta``
   (``eta >= 0`` its multiplier). Components with ``lower == upper`` are always
   active.
2. **Solve** the equality-constrained LQR on that active set exactly, keeping the
   stage structure: the proximal method of multipliers (the regularised reduced KKT
   system with iterative refinement of OSQP's polish, written per stage), whose every
   step is one Riccati backward/forward pass with the stage-varying weights
   ``Q + delta I + sigma C_k' C_k`` and ``R + delta I + sigma D_k' D_k`` (``C_k``,
   ``D_k``: the active rows of stage k). One factorisation per active set; it is kept
   and reused while the active set stays the same (from one MPC step to the next; the
   C core's ``tiny_polish`` also refactors only the stages up to the last change).
3. **Verify** the stated problem's KKT conditions at the result, to ``polish_tol``
   relative to their scales: every constraint (box, halfspace) primal feasible, the
   dynamics exact (by construction: the forward pass), stationarity in the inputs
   with the dynamics duals from the stationarity recursion in the states, and the
   multiplier signs of the active rows. Only a verified polish is returned.
4. **Repair** a guess that fails (up to :data:`POLISH_REPAIRS` times): rows whose
   multiplier has the wrong sign leave the set, violated constraints join it.

The engines call this at ADMM's termination checks (``numpy_engine.solve``, and
``tiny_solve`` in C, which implements the same steps): when ADMM meets its tolerances,
and earlier once the guessed active set has held for ``polish_stable`` checks.

A wrong guess cannot pass step 3: a constraint left out is violated (or, if it is
not, the point is optimal for the stated problem anyway), a constraint wrongly held
active gets a multiplier of the wrong sign.
"""

import numpy as np

from .cache import riccati_recursion
from .problem import stage_matrix, stage_products

# Regularisation of the reduced KKT system, relative to the cost's scale (the largest
# diagonal entry of Q, R, Qf, at least 1): the penalty sigma on the active rows (on the
# normalised rows for halfspaces) and the proximal weight delta. A larger sigma converges
# in fewer steps but puts rounding errors of sigma * 1e-16 into the multipliers (at 1e7
# they stall at 1e-8; at 1e4 an input halfspace's multiplier stalled at a stationarity
# residual of 1.2e-8, above polish_tol); at 1e3 a state bound held on consecutive stages
# needs 25 refinement steps (polish_refine_iter), at 1e4 ten; an LTV state bound with a
# multiplier of 190 needed 25 < steps <= 100 (with 25 the verification, once it checked
# complementarity, failed and ADMM ran 2444 iterations instead of 7). A smaller delta converges
# faster where the reduced Hessian is small (with delta = 1e-9 every benchmark family's median polish
# is as fast or faster than with 1e-5, equally accurate; with 1e-5 a problem with R ~ 1e-2
# and Qf ~ 1e4 never verified).
POLISH_SIGMA = 1e3
POLISH_DELTA = 1e-9
# Repairs of a guess that fails the verification (primal-dual active-set steps): with 3,
# 298 of the 300 quadrotor steps of the benchmark verify, with 6 all of them.
POLISH_REPAIRS = 6


class ActiveSet:
    """Active rows of every stage, with the rows' data (a guess of the optimal active set).

    ``x_upper, x_lower`` (N, n) and ``u_upper, u_lower`` (N-1, m): box components held
    at a bound (both true where ``lower == upper``); ``x_rows`` (N, px) and
    ``u_rows`` (N-1, pu): halfspace rows held with equality. Stage 0 of the states
    (x_1 = x0) is never active.
    """

    __slots__ = ("x_upper", "x_lower", "x_rows", "u_upper", "u_lower", "u_rows", "key")

    def __init__(self, x_upper, x_lower, x_rows, u_upper, u_lower, u_rows):
        self.x_upper, self.x_lower, self.x_rows = x_upper, x_lower, x_rows
        self.u_upper, self.u_lower, self.u_rows = u_upper, u_lower, u_rows
        self.key = b"".join(np.packbits(a).tobytes() for a in
                            (x_upper, x_lower, x_rows, u_upper, u_lower, u_rows))

    def count(self):
        return int(sum(np.count_nonzero(a) for a in (self.x_upper | self.x_lower, self.x_rows,
                                                      self.u_upper | self.u_lower, self.u_rows)))


def _guess_block(sets, slack, dual, nu, rho, first):
    """Active masks of one block (states or inputs) by OSQP's rule (see the module doc)."""
    eta = rho * nu
    lam_box = rho * dual
    if sets.num_halfspaces:
        lam_box = lam_box - np.einsum("kpd,kp->kd", sets.G, eta)
    with np.errstate(invalid="ignore"):
        upper = (sets.upper - slack) < lam_box
        lower = (slack - sets.lower) < -lam_box
    fixed = sets.lower == sets.upper
    upper |= fixed
    lower |= fixed
    if sets.num_halfspaces:
        gap = sets.h - np.einsum("kpd,kd->kp", sets.G, slack)
        with np.errstate(invalid="ignore"):
            rows = np.isfinite(sets.h) & (gap < eta)
    else:
        rows = np.zeros((sets.stages, 0), dtype=bool)
    upper[:first] = lower[:first] = False
    rows[:first] = False
    return upper, lower, rows


def guess_active_set(prob, ws, rho, rho_u=None):
    """The active set suggested by the ADMM slacks and duals in ``ws`` at penalty ``rho``
    (``rho_u`` on the inputs, default ``rho``)."""
    xu, xl, xr = _guess_block(prob.x_sets, ws.z, ws.y, ws.nu_x, rho, 1)
    uu, ul, ur = _guess_block(prob.u_sets, ws.w, ws.g, ws.nu_u, rho if rho_u is None else rho_u,
                              0)
    return ActiveSet(xu, xl, xr, uu, ul, ur)


def row_penalties(sets, sigma):
    """The penalty of each halfspace row, ``sigma / |g|^2``: the penalty of the normalised row,
    so that scaling a row (the same set) changes nothing."""
    if not sets.num_halfspaces:
        return np.zeros((sets.stages, 0))
    return sigma / np.einsum("kpd,kpd->kp", sets.G, sets.G)


def _stage_weights(W, sets, k, upper, lower, rows, sigma, delta, srow):
    """``W + delta I + sigma`` on the active box components ``+ G_a' diag(srow_a) G_a``."""
    M = W + delta * np.eye(W.shape[0])
    M[np.diag_indices_from(M)] += sigma * (upper[k] | lower[k])
    if rows.shape[1] and rows[k].any():
        G = sets.G[k][rows[k]]
        M += (G.T * srow[k][rows[k]]) @ G
    return M


class _Passes:
    """The arrays the Riccati passes of :mod:`tinympc.engine.numpy_engine` work on."""

    def __init__(self, N, n, m, x0):
        self.x0 = x0
        self.x, self.u = np.zeros((N, n)), np.zeros((N - 1, m))
        self.qt, self.rt = np.zeros((N, n)), np.zeros((N - 1, m))
        self.p, self.d = np.zeros((N, n)), np.zeros((N - 1, m))


def _bound_values(sets, upper, lower):
    """Values of the active box components (upper where held at the upper bound)."""
    return np.where(upper, sets.upper, np.where(lower, sets.lower, 0.0))


class Polisher:
    """Polishing for one solver: keeps the factorisation of the last active set.

    Parameters
    ----------
    prob : MPCProblem
        The problem (its constraint sets are read at each call: ``update`` replaces them,
        which invalidates the kept factorisation).
    """

    def __init__(self, prob):
        self.prob = prob
        self.repairs = POLISH_REPAIRS
        self.factorizations = 0   # how many factorisations were computed (reuse statistic)
        self.model_changed()

    def model_changed(self, weights=True):
        """The problem's model (A, B, f, Q, R, Qf) was replaced: the kept factorisation is
        stale; with ``weights`` (Q, R or Qf changed) also the regularisation's scale."""
        prob = self.prob
        if weights:
            scale = max(1.0, *(float(np.max(np.abs(np.diagonal(W, axis1=-2, axis2=-1))))
                                for W in (prob.Q, prob.R, prob.Qf)))
            self.delta = POLISH_DELTA * scale
            self.sigma = POLISH_SIGMA * scale
        self._key = None
        self._cache = None

    # --------------------------------------------------------------- factorisation
    def _factor(self, act):
        prob = self.prob
        # The sets themselves (held, so compared by identity: update() replaces them).
        key = (act.key, prob.x_sets, prob.u_sets)
        if self._key is not None and key[0] == self._key[0] and key[1] is self._key[1] \
                and key[2] is self._key[2]:
            return self._cache
        xs, us, s, dl = prob.x_sets, prob.u_sets, self.sigma, self.delta
        sx, su = row_penalties(xs, s), row_penalties(us, s)
        N = prob.N
        P_N = _stage_weights(prob.Qf, xs, N - 1, act.x_upper, act.x_lower, act.x_rows, s, dl, sx)
        cache = riccati_recursion(
            prob.A, prob.B, prob.f, N, P_N,
            lambda k: _stage_weights(stage_matrix(prob.Q, k), xs, k, act.x_upper, act.x_lower, act.x_rows, s, dl,
                                     sx),
            lambda k: _stage_weights(stage_matrix(prob.R, k), us, k, act.u_upper, act.u_lower, act.u_rows, s, dl,
                                     su),
            rho=0.0, converge_tol=None)
        self._key, self._cache = key, cache
        self.factorizations += 1
        return cache

    # ------------------------------------------------------------------ the polish
    def polish(self, ws, rho, tol, refine_iter, repairs=POLISH_REPAIRS, act=None, rho_u=None):
        """Polish the ADMM iterate in ``ws``; returns a :class:`PolishResult`.

        A guess that fails the verification is repaired up to ``repairs`` times (the
        primal-dual active-set step: rows whose multiplier has the wrong sign leave the
        set, constraints the point violates join it) and solved again. ``act``
        overrides the guessed active set (tests force wrong guesses with it).
        """
        if act is None:
            act = guess_active_set(self.prob, ws, rho, rho_u)
        result = self.solve_on(act, ws, rho, tol, refine_iter, rho_u)
        for _ in range(repairs):
            if result.verified:
                break
            act = repair_active_set(self.prob, result, tol)
            if act is None:
                break
            result = self.solve_on(act, ws, rho, tol, refine_iter, rho_u)
        return result

    def solve_on(self, act, ws, rho, tol, refine_iter, rho_u=None):
        """The equality-constrained problem on the active set ``act``, then its verification.

        Starts from the ADMM slacks and the ADMM multipliers of the active rows in ``ws``.
        """
        from .engine import numpy_engine as ne

        prob = self.prob
        cache = self._factor(act)
        xs, us = prob.x_sets, prob.u_sets
        N, n, m = prob.N, prob.n, prob.m
        s, dl = self.sigma, self.delta
        ex, eu = _bound_values(xs, act.x_upper, act.x_lower), _bound_values(us, act.u_upper,
                                                                            act.u_lower)
        bx, bu = act.x_upper | act.x_lower, act.u_upper | act.u_lower
        px = ws.z.copy()
        pu = ws.w.copy()
        lam_x = np.where(bx, rho * (ws.y - (np.einsum("kpn,kp->kn", xs.G, ws.nu_x)
                                            if xs.num_halfspaces else 0.0)), 0.0)
        rho_u = rho if rho_u is None else rho_u
        lam_u = np.where(bu, rho_u * (ws.g - (np.einsum("kpm,kp->km", us.G, ws.nu_u)
                                            if us.num_halfspaces else 0.0)), 0.0)
        eta_x = np.where(act.x_rows, rho * ws.nu_x, 0.0)
        eta_u = np.where(act.u_rows, rho_u * ws.nu_u, 0.0)
        hx = np.where(act.x_rows, xs.h, 0.0)
        hu = np.where(act.u_rows, us.h, 0.0)
        sx, su = row_penalties(xs, s), row_penalties(us, s)
        work = _Passes(N, n, m, ws.x0)
        for _ in range(refine_iter):
            # Linear cost of the regularised step: q + C'(lam - sigma e) - delta v_prev.
            lin_x = ws.q + lam_x - s * np.where(bx, ex, 0.0) - dl * px
            lin_u = ws.r + lam_u - s * np.where(bu, eu, 0.0) - dl * pu
            if xs.num_halfspaces:
                lin_x = lin_x + np.einsum("kpn,kp->kn", xs.G, eta_x - sx * hx)
            if us.num_halfspaces:
                lin_u = lin_u + np.einsum("kpm,kp->km", us.G, eta_u - su * hu)
            work.qt[...] = lin_x
            work.rt[...] = lin_u
            ne.backward_pass(prob, cache, work)
            ne.forward_pass(prob, cache, work)
            # Multiplier step lam += sigma (C v - e).
            rx = np.where(bx, work.x - ex, 0.0)
            ru = np.where(bu, work.u - eu, 0.0)
            lam_x += s * rx
            lam_u += s * ru
            step = max(_amax(rx), _amax(ru))
            if xs.num_halfspaces:
                gx = np.where(act.x_rows, np.einsum("kpn,kn->kp", xs.G, work.x) - hx, 0.0)
                eta_x += sx * gx
                step = max(step, _amax(gx))
            if us.num_halfspaces:
                gu = np.where(act.u_rows, np.einsum("kpm,km->kp", us.G, work.u) - hu, 0.0)
                eta_u += su * gu
                step = max(step, _amax(gu))
            moved = max(_amax(work.x - px), _amax(work.u - pu))
            px[...] = work.x
            pu[...] = work.u
            if max(moved, step) <= 1e-2 * tol * max(1.0, _amax(px), _amax(pu)):
                break
        duals = dict(x_box=lam_x, u_box=lam_u, x_rows=eta_x, u_rows=eta_u)
        result = verify(prob, ws.q, ws.r, px, pu, act, duals, tol)
        if result.verified:
            # The active box rows hold to the AL's residual (~1e-13): put the inputs
            # exactly inside their box and roll the states out again. (Only now: before
            # the verification a clip would hide a violated bound behind a stationarity
            # residual, which no repair can act on.)
            np.clip(pu, us.lower, us.upper, out=pu)
            result.x = prob.rollout(ws.x0, pu)
        return result


def repair_active_set(prob, result, tol):
    """One primal-dual active-set step from a failed polish (``None`` if nothing changes).

    Rows whose multiplier has the wrong sign (beyond ``tol`` of the gradient scale) leave
    the set; box components and halfspace rows the point violates (beyond ``tol``) join it.
    """
    act, d = result.active, result.duals
    gtol = tol * result.grad_scale
    ptol = tol * max(1.0, _amax(result.x), _amax(result.u))
    blocks = []
    for sets, V, lam, eta, upper, lower, rows, first in (
            (prob.x_sets, result.x, d["x_box"], d["x_rows"], act.x_upper, act.x_lower,
             act.x_rows, 1),
            (prob.u_sets, result.u, d["u_box"], d["u_rows"], act.u_upper, act.u_lower,
             act.u_rows, 0)):
        fixed = sets.lower == sets.upper
        with np.errstate(invalid="ignore"):
            up = (upper & (fixed | (lam >= -gtol))) | (V > sets.upper + ptol)
            lo = (lower & (fixed | (lam <= gtol))) | (V < sets.lower - ptol)
            if sets.num_halfspaces:
                gap = np.einsum("kpd,kd->kp", sets.G, V) - sets.h
                rw = (rows & (eta >= -gtol)) | (np.isfinite(sets.h) & (gap > ptol))
            else:
                rw = rows
        up[:first] = lo[:first] = False
        if sets.num_halfspaces:
            rw[:first] = False
        blocks.append((up, lo, rw))
    new = ActiveSet(*blocks[0], *blocks[1])
    return None if new.key == act.key else new


class PolishResult:
    """Outcome of one polish: the point, its duals, the KKT residuals and the verdict."""

    __slots__ = ("verified", "x", "u", "duals", "primal_residual", "dual_residual",
                 "sign_violation", "active", "grad_scale")

    def __init__(self, verified, x, u, duals, primal_residual, dual_residual, sign_violation,
                 active, grad_scale):
        self.grad_scale = grad_scale
        self.verified = verified
        self.x, self.u, self.duals = x, u, duals
        self.primal_residual = primal_residual
        self.dual_residual = dual_residual
        self.sign_violation = sign_violation
        self.active = active

    def __repr__(self):
        active = "" if self.active is None else f", active={self.active.count()}"
        return (f"PolishResult(verified={self.verified}, primal_residual="
                f"{self.primal_residual:.2e}, dual_residual={self.dual_residual:.2e}, "
                f"sign_violation={self.sign_violation:.2e}{active})")


def _amax(a):
    return float(np.max(np.abs(a))) if a.size else 0.0


def _violation(sets, V, first):
    """Largest violation of the box and the used halfspace rows over stages ``first..``."""
    V = V[first:]
    with np.errstate(invalid="ignore"):
        viol = max(0.0, float(np.max(sets.lower[first:] - V, initial=0.0)),
                   float(np.max(V - sets.upper[first:], initial=0.0)))
        if sets.num_halfspaces:
            h = sets.h[first:]
            gap = np.einsum("kpd,kd->kp", sets.G[first:], V) - h
            gap = np.where(np.isfinite(h), gap, 0.0)
            viol = max(viol, float(np.max(gap, initial=0.0)))
    return viol


def cone_violation(prob, x, u):
    """Largest cone violation of ``x`` (stages 2..N) and ``u``: a polish solves on the boxes'
    and halfspaces' active set with every cone inactive, so it verifies only a point strictly
    feasible for the cones (see :func:`cones_active`)."""
    viol = 0.0
    for cones, V, first in ((prob.x_cones, x, 1), (prob.u_cones, u, 0)):
        if cones:
            viol = max(viol, *(cones.violation(k, V[k]) for k in range(first, len(V))))
    return viol


def cones_active(ws):
    """Whether ADMM's cone copies carry a multiplier (a cone is active): a polish is not
    attempted then (the polish is linear: an active curved boundary is left to ADMM)."""
    return bool(np.any(ws.yc[1:]) or np.any(ws.gc))


def kkt_residuals(prob, q, r, x, u, duals):
    """KKT residuals of ``(x, u)`` with multipliers ``duals`` for the stated problem.

    ``duals``: ``x_box`` (N, n), ``u_box`` (N-1, m) (positive at an upper bound),
    ``x_rows`` (N, px), ``u_rows`` (N-1, pu) (>= 0). Returns ``(primal, dual, mu,
    grad_scale)``: the largest constraint violation and dynamics residual, the
    largest stationarity residual in the inputs (the states' stationarity defines the
    dynamics duals ``mu``, returned in :attr:`Solution.dynamics_dual`'s convention),
    and the scale of the cost gradient.
    """
    A, B, N = prob.A, prob.B, prob.N
    xs, us = prob.x_sets, prob.u_sets
    primal = max(_violation(xs, x, 1), _violation(us, u, 0), cone_violation(prob, x, u))
    dyn = x[1:] - stage_products(A, x[:-1]) - stage_products(B, u) - prob.f
    primal = max(primal, _amax(dyn))
    grad_x = np.empty_like(x)
    grad_x[:-1] = stage_products(prob.Q, x[:-1]) + q[:-1]
    grad_x[-1] = prob.Qf @ x[-1] + q[-1]
    grad_u = stage_products(prob.R, u) + r
    cx = duals["x_box"].copy()
    cu = duals["u_box"].copy()
    if xs.num_halfspaces:
        cx += np.einsum("kpn,kp->kn", xs.G, duals["x_rows"])
    if us.num_halfspaces:
        cu += np.einsum("kpm,kp->km", us.G, duals["u_rows"])
    cx[0] = 0.0
    # Stationarity in x_k: grad_k + c_k + mu_k - A' mu_{k+1} = 0 (mu_N = -(grad_N + c_N)).
    mu = np.empty_like(x)
    mu[-1] = -(grad_x[-1] + cx[-1])
    for k in range(N - 2, -1, -1):
        mu[k] = stage_matrix(A, k).T @ mu[k + 1] - grad_x[k] - cx[k]
    # Stationarity in u_k: grad_u_k + c_u_k - B_k' mu_{k+1} = 0.
    res_u = grad_u + cu - stage_products(B, mu[1:], transpose=True)
    scale = max(1.0, _amax(grad_x[1:]), _amax(grad_u), _amax(cx), _amax(cu))
    return primal, _amax(res_u), mu, scale


def active_residual(prob, x, u, act):
    """Largest distance of the active constraints from equality: ``|v - bound|`` on the active
    box components, ``|g'v - h|`` on the active halfspace rows. With a multiplier on it, a
    constraint the point does not meet with equality breaks complementarity (a point inside
    a bound that carries a multiplier is not the optimum), so the verification bounds this
    as it bounds a violation."""
    res = 0.0
    for sets, V, upper, lower, rows in ((prob.x_sets, x, act.x_upper, act.x_lower, act.x_rows),
                                        (prob.u_sets, u, act.u_upper, act.u_lower, act.u_rows)):
        if upper.any():
            res = max(res, _amax((V - sets.upper)[upper]))
        held_low = lower & ~upper
        if held_low.any():
            res = max(res, _amax((V - sets.lower)[held_low]))
        if sets.num_halfspaces and rows.any():
            gap = np.einsum("kpd,kd->kp", sets.G, V) - np.where(rows, sets.h, 0.0)
            res = max(res, _amax(gap[rows]))
    return res


def verify(prob, q, r, x, u, act, duals, tol):
    """Check the KKT conditions of the stated problem at a polished point (see module doc):
    feasibility, the active constraints held with equality (complementarity), stationarity
    and the multipliers' signs."""
    primal, dual, mu, gscale = kkt_residuals(prob, q, r, x, u, duals)
    primal = max(primal, active_residual(prob, x, u, act))
    pscale = max(1.0, _amax(x), _amax(u))
    xs, us = prob.x_sets, prob.u_sets
    # Signs: box duals >= 0 at an upper bound, <= 0 at a lower one (free where lower == upper),
    # halfspace multipliers >= 0.
    sign = 0.0
    for lam, upper, lower in ((duals["x_box"], act.x_upper, act.x_lower),
                              (duals["u_box"], act.u_upper, act.u_lower)):
        only_up, only_lo = upper & ~lower, lower & ~upper
        sign = max(sign, float(np.max(-lam[only_up], initial=0.0)),
                   float(np.max(lam[only_lo], initial=0.0)))
    for eta in (duals["x_rows"], duals["u_rows"]):
        sign = max(sign, float(np.max(-eta, initial=0.0)))
    verified = bool(primal <= tol * pscale and dual <= tol * gscale and sign <= tol * gscale)
    full = dict(duals)
    full["dynamics"] = mu
    if xs.num_halfspaces == 0:
        full["x_rows"] = np.zeros((prob.N, 0))
    if us.num_halfspaces == 0:
        full["u_rows"] = np.zeros((prob.N - 1, 0))
    return PolishResult(verified, x, u, full, primal, dual, sign, act, gscale)
