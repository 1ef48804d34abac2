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
   Active second-order cones are held on their surface by Newton (SQP) steps, each one
   such solve with the cones linearised at the last point (:class:`ConeTerms`), or at
   their apex as ``v = 0`` on their components.
3. **Verify** the stated problem's KKT conditions at the result, to ``polish_tol``
   relative to their scales: every constraint (box, halfspace, cone) primal feasible, the
   dynamics exact (by construction: the forward pass), stationarity in the inputs
   with the dynamics duals from the stationarity recursion in the states (the cones' terms
   ``eta grad f`` included), the active constraints held with equality, and the
   multiplier signs of the active rows and cones. Only a verified polish is returned.
4. **Repair** a guess that fails (up to :data:`POLISH_REPAIRS` times): rows whose
   multiplier has the wrong sign leave the set, violated constraints join it.

The engines call this at ADMM's termination checks (``numpy_engine.solve``, and
``tiny_solve`` in C, which implements the same steps): when ADMM meets its tolerances,
and earlier once the guessed active set has held for ``polish_stable`` checks.

A wrong guess cannot pass step 3: a constraint left out is violated (or, if it is
not, the point is optimal for the stated problem anyway), a constraint wrongly held
active gets a multiplier of the wrong sign.
"""

import math

import numpy as np

#: Least scale of the stationarity test (the cost gradient's terms; C: gscale's start in
#: polish_verify). 1: the test is absolute for gradients below 1. (1e-30, relative, was
#: tried: the obstacle experiment's polished steps fell from 204 to 137 of 220, its small
#: gradients not met to 1e-9 relative by the refinement.)
GRAD_SCALE_FLOOR = 1.0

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
# The penalty of the active input box components, relative to sigma. Their multipliers are
# recovered from stationarity by the verification (kkt_residuals' `recover`), so the
# rounding that a large penalty puts into them does no harm, and the first refinement step
# holds the components to ~1e-9 of the ADMM multipliers' error instead of ~1e-3. Where
# they are all the active set holds and delta is 0 (polish_delta: R positive definite), a
# step is the solution up to its box residual, the ADMM multipliers' error over the box
# penalty, and the refinement stops once that residual is below POLISH_ONE_STEP times the
# tolerance (relative to the point's size): the next step would move the point by the
# residual times the sensitivity of the free part to the held inputs, measured up to 1e4
# on the quadrotor. On the quadrotor's closed loop (200 steps, motor limits only) the first
# step's residual is at most 3e-14 relative, and the refinement takes 1 step per polish
# instead of 3.7 (2 with the gain but without this exit), with the same factorisations,
# statuses and first inputs. Where the ADMM multipliers are far off (a badly scaled state,
# tests/test_cvxpy_codegen.py) the residual after one step was 5e-10 relative, which the
# verification's tolerance would have let through 2e-7 from the optimum: the refinement
# goes on there. Single precision keeps sigma on the input box (TINY_POLISH_BOX_GAIN of
# tinympc_core.c is 1 there: not measured on the Cortex-M4).
POLISH_BOX_GAIN = 1e9
POLISH_ONE_STEP = 1e-5
# A cost-to-go of the polish's recursion within this of the one after it (relative, as the
# caches' RICCATI_TOL) is replaced by that one (TINY_POLISH_SNAP_TOL in C, which does so where
# it keeps every P): a converged free tail then repeats itself exactly, so that the C core
# can move its kept factorisation one stage earlier with the active set of a closed loop
# (polish_shift_stage) and get the numbers a refactorisation would.
POLISH_SNAP_TOL = 1e-12
# The penalty in single precision (generated code with use_float). float32's rounding of the
# point, ~6e-8 relative, reaches the refined multipliers times sigma. The active input box
# components' multipliers are recovered from stationarity by the verification
# (kkt_residuals' `recover`), which removes that for them; the state bounds' and halfspace
# rows' are not. Measured on the tests' problem with state bounds and halfspaces (host
# build, 8 closed-loop steps, every one verified at each value): 24, 21, 22 ADMM iterations
# before the verified polish at the steps with active state rows at POLISH_SIGMA, 5, 4, 5 at
# 100. The 500 Hz quadrotor (motor limits only) verified all 40 steps of bench --mcu's loop
# at 1e3 and 100 on the emulated Cortex-M4, at 1e3, 100 and 30 on the host (u_0 within
# 8e-7 of the float64 optimum); without the recovery no step with an active motor limit
# verified at 1e3 or 100.
POLISH_SIGMA_FLOAT = 100.0
# Repairs of a guess that fails the verification (primal-dual active-set steps): with 3,
# 298 of the 300 quadrotor steps of the benchmark verify, with 6 all of them.
POLISH_REPAIRS = 6
# A refinement that stalls (refine_iter steps without meeting its stop test) on a guess that
# fails the verification only by its active rows' residual (signs and stationarity hold, the
# primal residual within POLISH_NEAR times the tolerance) is continued once on a
# factorisation with POLISH_ESCALATE times the penalty: the method of multipliers contracts
# by about 1 / (1 + sigma s^2) per step, s the smallest singular value of the active rows'
# map from the inputs, tiny when consecutive stages hold a state row of a weakly actuated
# state. Measured on a double integrator (dt 0.1, N = 15) whose position is held at a
# halfspace x <= 0.5 with its reference beyond it: on the optimal active set, 100 refinement
# steps left a residual of 4.8e-9 at POLISH_SIGMA (not verified at 1e-9), 1.2e-10 in 20
# steps at 10 times, 6e-16 at 100 times; the closed loop stopped 5 of 40 steps at max_iter
# (500) without it, none with it. Not in single precision (C: TINY_POLISH_ESCALATE), whose
# rounding the larger penalty would carry into the multipliers.
POLISH_ESCALATE = 100.0
POLISH_NEAR = 1e4
# The verification's test of each input's stationarity (and its box multiplier's sign)
# against its own terms (kkt_residuals' u_scale), beside the test against the gradient's
# scale: to POLISH_ENTRY_FACTOR times polish_tol. A wrong active set leaves such an entry
# off by O(1) of its terms (1.0 in units where its terms are 1e-3 beside state gradients of
# 1e6, u 0.22 of its box off); a right one by the refinement's accuracy, polish_tol of the
# gradient's scale (1.5e-8 beside a scale of 48 on an entry whose terms are below 1, which
# a factor of 1 refused: CVXPY's halfspace style no longer polished).
POLISH_ENTRY_FACTOR = 1e3
# The least pivot^2 of a stage's multiplier recovery (kkt_residuals: its columns are unit
# vectors, dependent to rounding below it); TINY_RECOVER_PIVOT in C (1e-4 in float32).
RECOVER_PIVOT = 1e-8
# Before ADMM's convergence a guess holding a cone is tried in its cones-inactive form
# (numpy_engine._PolishAtChecks, polish_at_check in C): with at most POLISH_EARLY_REFINE
# refinement steps and no repairs (a right guess refines in two to four steps, a wrong one
# would take all of refine_iter before failing), guessed at every POLISH_CONE_FREE_EVERY-th
# such check only (at every check the guess made the rocket's solves 15% slower).
POLISH_EARLY_REFINE = 10
POLISH_CONE_FREE_EVERY = 4
# Every POLISH_SIGN_EVERY refinement steps that have not met the stop test, the refined
# multipliers of the held state box components, halfspace rows and cones (those the
# verification checks as they are) are looked at: one with the wrong sign beyond
# POLISH_WRONG_SIGN times their scale (max(1, |q|, |r|, the held rows' and cones'
# multipliers)) ends the refinement, and the verification fails it by that sign (the repair
# drops the row). On a wrong guess the method of multipliers does not converge, and such a
# multiplier stays at the wrong sign (about 1.0 of the scale from the first steps on, on
# bench --cones's landing); on the right one the refined multipliers kept the right sign at
# every 3rd, 5th and 10th step in every refinement of bench --cones (both settings), the
# held position's closed loop and four of the benchmark's closed loops that took that long
# (ratio 0.0, NumPy engine; docs/algorithm.md, "A wrong guess's refinement ends at its
# sign").
POLISH_SIGN_EVERY = 5
POLISH_WRONG_SIGN = 0.1


# ----------------------------------------------------------------------------- cones
# An active cone ||v_I|| <= c v_a (cone j of a block at stage k) is held in one of two ways:
# on its surface (CONE_SURFACE), where f(v) = ||v_I|| - c v_a is smooth: its linearisation at
# a point v_bar, the row grad f(v_bar)' v = 0 (f is 1-homogeneous, so the row has no constant
# term), is held like an active halfspace row, and the Lagrangian's curvature
# mu (I - n n') / ||v_bar_I|| on the I-block (n = v_bar_I / ||v_bar_I||, mu the multiplier)
# joins the stage weights; re-linearised at each new point (Newton / SQP steps, one Riccati
# factorisation each) until the cone holds with equality to round-off. At the apex (both
# ||v_I|| and v_a ~ 0, CONE_APEX), f is not differentiable: the cone's components are held
# at 0 (equality rows with a free multiplier vector s, verified to lie in the normal cone
# there, c ||s_I|| <= -s_a).
CONE_INACTIVE, CONE_SURFACE, CONE_APEX = 0, 1, 2
# Apex guess: the cone copy within this distance (relative to the slacks' scale) of 0.
CONE_APEX_TOL = 1e-7
# Newton (SQP) steps on the active cones' surface: each is one factorisation and one
# refinement; quadratic convergence reaches round-off in 3-5 from ADMM's point.
POLISH_NEWTON = 12
# Refinement steps of one Newton step (at most; polish_refine_iter when smaller). The
# multipliers carry over to the next Newton step, which goes on refining them on its own
# linearisation, so a refinement need not converge on a linearisation about to be replaced.
# Measured on bench --cones's landing (90 cold solves, rho_scaling "auto", eps 1e-3): with
# polish_refine_iter (100) per Newton step, 224 of 545 refinements with a cone held ran all
# 100 steps (83% of the refinement steps, which were 66% of tiny_solve's instructions); at
# 30, 39% fewer instructions; at 20, 45% fewer (1.93G -> 1.06G, callgrind), ADMM iterations
# 96 -> 84 a solve, every solve polished, the same first inputs (p50 error 1.1e-8).
POLISH_NEWTON_REFINE = 20


def _cone_parts(cones, j):
    idx = cones.indices[j]
    return idx[:-1], int(idx[-1])


def _guess_cones(cones, slack, dual, rho, first, scale):
    """Cone states (stages, cones) from the cones' copy (``slack`` on the cone, ``rho dual``
    its multiplier): active where the multiplier exceeds the slack's distance to the surface
    (OSQP's rule, as for the rows), at the apex where the slack is ~0."""
    state = np.zeros((cones.stages, cones.num_cones), dtype=np.int8)
    for j in range(cones.num_cones):
        I, a = _cone_parts(cones, j)
        c = cones.coef[:, j]
        s = np.linalg.norm(slack[:, I], axis=1)
        gap = (c * slack[:, a] - s) / np.sqrt(1.0 + c * c)
        lam = rho * np.linalg.norm(dual[:, cones.indices[j]], axis=1)
        with np.errstate(invalid="ignore"):
            active = np.isfinite(c) & (gap < lam) & (lam > 0.0)
        apex = active & (np.linalg.norm(slack[:, cones.indices[j]], axis=1)
                         <= CONE_APEX_TOL * scale)
        state[active, j] = CONE_SURFACE
        state[apex, j] = CONE_APEX
    state[:first] = CONE_INACTIVE
    return state


class ConeTerms:
    """The active cones of one block (states or inputs) in a polish: their linearisation,
    multipliers and KKT terms (see the comment above :data:`CONE_SURFACE`).

    ``eta`` (stages, cones): the multipliers of the surface cones (>= 0 at the optimum);
    ``lam`` (stages, dim): the apex cones' multiplier vectors; ``rows`` (stages, cones, dim):
    the linearised rows grad f(v_bar); ``curv`` (stages, dim, dim): the curvature weights.
    """

    def __init__(self, cones, state, dim, sigma):
        self.cones, self.state, self.sigma = cones, state, sigma
        stages = state.shape[0]
        self.surface = state == CONE_SURFACE
        self.apex = np.zeros((stages, dim), dtype=bool)
        self.held = np.zeros((stages, dim), dtype=bool)   # the held cones' components
        for j in range(cones.num_cones):
            self.apex[np.ix_(state[:, j] == CONE_APEX, cones.indices[j])] = True
            self.held[np.ix_(state[:, j] != CONE_INACTIVE, cones.indices[j])] = True
        self.any = bool(state.any())
        self.eta = np.zeros(state.shape)
        self.lam = np.zeros((stages, dim))
        self.rows = np.zeros((stages, cones.num_cones, dim))
        self.curv = np.zeros((stages, dim, dim))
        self.srow = np.zeros(state.shape)

    def start(self, slack, dual, rho, fallback):
        """Linearise at the cones' copy ``slack`` (``fallback`` where its I-part is 0), with
        ADMM's multipliers (``rho dual``) projected on the rows."""
        point = np.where(self.apex, 0.0, slack)
        for j in range(self.cones.num_cones):
            I, _ = _cone_parts(self.cones, j)
            flat = np.linalg.norm(point[:, I], axis=1) == 0.0
            point[np.ix_(flat, I)] = fallback[np.ix_(flat, I)]
        self.linearize(point, np.zeros(self.eta.shape))
        lam = rho * dual
        self.eta = np.where(self.surface, np.einsum("kjd,kd->kj", self.rows, lam)
                            / np.maximum(np.einsum("kjd,kjd->kj", self.rows, self.rows), 1e-300),
                            0.0)
        self.lam = np.where(self.apex, lam, 0.0)
        self.linearize(point, self.eta)
        return point

    def gradients(self, V):
        """grad f at ``V`` on the surface cones (rows, zero elsewhere) and ``||V_I||``."""
        rows = np.zeros_like(self.rows)
        norms = np.ones(self.eta.shape)
        for j in range(self.cones.num_cones):
            I, a = _cone_parts(self.cones, j)
            on = self.surface[:, j]
            if not on.any():
                continue
            s = np.linalg.norm(V[on][:, I], axis=1)
            s_safe = np.where(s > 0.0, s, 1.0)
            n = V[on][:, I] / s_safe[:, None]
            n[s == 0.0, 0] = 1.0
            rows[np.ix_(on, [j], I)] = n[:, None, :]
            rows[on, j, a] = -self.cones.coef[on, j]
            norms[on, j] = s_safe
        return rows, norms

    def linearize(self, V, eta):
        """Rows and curvature at the point ``V`` with multipliers ``eta`` (clipped at 0: the
        curvature of a wrongly active cone is left out, its sign is checked after)."""
        self.rows, norms = self.gradients(V)
        self.srow = np.where(self.surface, self.sigma / np.maximum(
            np.einsum("kjd,kjd->kj", self.rows, self.rows), 1e-300), 0.0)
        self.curv[...] = 0.0
        w = np.maximum(eta, 0.0) / norms
        for j in range(self.cones.num_cones):
            I, _ = _cone_parts(self.cones, j)
            on = self.surface[:, j] & (w[:, j] > 0.0)
            if not on.any():
                continue
            n = self.rows[on, j][:, I]
            block = w[on, j][:, None, None] * (np.eye(len(I)) - n[:, :, None] * n[:, None, :])
            self.curv[np.ix_(on, I, I)] += block

    def weight(self, k):
        """The stage-k addition to the weights: curvature, the rows' penalty, the apex's."""
        M = self.curv[k] + (self.rows[k].T * self.srow[k]) @ self.rows[k]
        M[np.diag_indices_from(M)] += self.sigma * self.apex[k]
        return M

    def linear(self):
        """The linear term of the regularised step (the rows' right-hand sides are 0)."""
        return np.einsum("kjd,kj->kd", self.rows, self.eta) + self.lam

    def step(self, V):
        """Multiplier step at ``V``; returns the largest residual of the held rows."""
        r = np.where(self.surface, np.einsum("kjd,kd->kj", self.rows, V), 0.0)
        self.eta += self.srow * r
        ra = np.where(self.apex, V, 0.0)
        self.lam += self.sigma * ra
        return max(_amax(r), _amax(ra))

    def residual(self, V):
        """Complementarity: the largest |f(V)| of the surface cones and |V| on the apex ones."""
        res = _amax(np.where(self.apex, V, 0.0))
        for j in range(self.cones.num_cones):
            I, a = _cone_parts(self.cones, j)
            on = self.surface[:, j]
            if on.any():
                f = np.linalg.norm(V[on][:, I], axis=1) - self.cones.coef[on, j] * V[on, a]
                res = max(res, _amax(f))
        return res

    def term(self, V):
        """The cones' stationarity term at ``V``: eta grad f(V) + the apex vectors (the
        convention of :attr:`Solution.x_cone_dual`)."""
        rows, _ = self.gradients(V)
        return np.einsum("kjd,kj->kd", rows, self.eta) + self.lam

    def sign_violation(self):
        """Largest violation of the multipliers' conditions: eta >= 0 on the surface,
        c ||s_I|| <= -s_a at the apex."""
        sign = float(np.max(-self.eta[self.surface], initial=0.0))
        for j in range(self.cones.num_cones):
            on = self.state[:, j] == CONE_APEX
            if on.any():
                I, a = _cone_parts(self.cones, j)
                s = self.lam[on]
                sign = max(sign, float(np.max(self.cones.coef[on, j]
                                              * np.linalg.norm(s[:, I], axis=1) + s[:, a],
                                              initial=0.0)))
        return sign

    def repaired(self, V, ptol, gtol, first):
        """The cone states after one active-set step: a surface cone with eta < 0 or an apex
        one outside its normal cone leaves, an inactive cone ``V`` violates joins."""
        state = self.state.copy()
        state[self.surface & (self.eta < -gtol)] = CONE_INACTIVE
        for j in range(self.cones.num_cones):
            I, a = _cone_parts(self.cones, j)
            c = self.cones.coef[:, j]
            on = state[:, j] == CONE_APEX
            if on.any():
                s = self.lam[on]
                bad = c[on] * np.linalg.norm(s[:, I], axis=1) + s[:, a] > gtol
                state[np.flatnonzero(on)[bad], j] = CONE_INACTIVE
            with np.errstate(invalid="ignore"):
                viol = np.isfinite(c) & (np.linalg.norm(V[:, I], axis=1) - c * V[:, a] > ptol)
            state[viol & (self.state[:, j] == CONE_INACTIVE), j] = CONE_SURFACE
        state[:first] = CONE_INACTIVE
        return state


class ActiveSet:
    """Active rows of every stage, with the rows' data (a guess of the optimal active set).

    ``x_upper, x_lower`` (N, n) and ``u_upper, u_lower`` (N-1, m): box components held
    at a bound (both true where ``lower == upper``); ``x_rows`` (N, px) and
    ``u_rows`` (N-1, pu): halfspace rows held with equality; ``x_cones`` (N, cones of x)
    and ``u_cones`` (N-1, cones of u): each cone's state, :data:`CONE_INACTIVE`,
    :data:`CONE_SURFACE` or :data:`CONE_APEX` (default: all inactive). Stage 0 of the
    states (x_1 = x0) is never active.
    """

    __slots__ = ("x_upper", "x_lower", "x_rows", "u_upper", "u_lower", "u_rows", "x_cones",
                 "u_cones", "key")

    def __init__(self, x_upper, x_lower, x_rows, u_upper, u_lower, u_rows, x_cones=None,
                 u_cones=None):
        self.x_upper, self.x_lower, self.x_rows = x_upper, x_lower, x_rows
        self.u_upper, self.u_lower, self.u_rows = u_upper, u_lower, u_rows
        self.x_cones = (np.zeros((len(x_upper), 0), dtype=np.int8) if x_cones is None
                        else np.asarray(x_cones, dtype=np.int8))
        self.u_cones = (np.zeros((len(u_upper), 0), dtype=np.int8) if u_cones is None
                        else np.asarray(u_cones, dtype=np.int8))
        self.key = b"".join([np.packbits(a).tobytes() for a in
                             (x_upper, x_lower, x_rows, u_upper, u_lower, u_rows)]
                            + [self.x_cones.tobytes(), self.u_cones.tobytes()])

    def moved_earlier(self):
        """The set one stage earlier, as the warm start moves (``tiny_shift``: the last stage
        repeated): stage k holds stage k+1's masks."""
        def moved(a):
            return np.concatenate([a[1:], a[-1:]]) if len(a) else a
        return ActiveSet(*(moved(a) for a in (self.x_upper, self.x_lower, self.x_rows,
                                              self.u_upper, self.u_lower, self.u_rows,
                                              self.x_cones, self.u_cones)))

    def tail_free(self):
        """Whether nothing is held at the states' last two stages and the inputs' last one."""
        return not any(a[-k:].any() for a, k in ((self.x_upper, 2), (self.x_lower, 2),
                                                 (self.x_rows, 2), (self.u_upper, 1),
                                                 (self.u_lower, 1), (self.u_rows, 1)))

    def latest_differing_stage(self, other):
        """The latest stage at which this set and ``other`` differ in a box or halfspace row
        (-1: nowhere; ``latest_differing_stage`` in C)."""
        latest = -1
        for a, b in ((self.x_upper, other.x_upper), (self.x_lower, other.x_lower),
                     (self.x_rows, other.x_rows), (self.u_upper, other.u_upper),
                     (self.u_lower, other.u_lower), (self.u_rows, other.u_rows)):
            stages = np.flatnonzero((a != b).any(axis=1)) if a.size else ()
            if len(stages):
                latest = max(latest, int(stages[-1]))
        return latest

    def count(self):
        return int(sum(np.count_nonzero(a) for a in (self.x_upper | self.x_lower, self.x_rows,
                                                      self.u_upper | self.u_lower, self.u_rows,
                                                      self.x_cones, self.u_cones)))


def twin_rows(sets):
    """Each halfspace row's twin, (stages, p) indices (-1: none): the rows ``g'v <= h`` and
    ``-g'v <= -h`` of an equality ``g'v = h`` stated as a pair (as
    :meth:`tinympc.compat.TinyMPC.set_equality_constraints` does). The polish holds the first
    row of a pair always, with a multiplier of either sign, and never its twin (the pair is
    one equality: guessing it as two rows made the guess flicker between them).

    Cached on the sets (replaced, never mutated, by ``update``)."""
    twin = sets.__dict__.get("_polish_twins")
    if twin is not None:
        return twin
    p = sets.num_halfspaces
    twin = np.full((sets.stages, p), -1, dtype=np.intp)
    for k in range(sets.stages):
        G, h = sets.G[k], sets.h[k]
        for i in range(p):
            if twin[k, i] >= 0 or not np.isfinite(h[i]):
                continue
            for j in np.flatnonzero((h == -h[i]) & (twin[k] < 0))[:]:
                if j > i and np.array_equal(G[j], -G[i]):
                    twin[k, i], twin[k, j] = j, i
                    break
    sets.__dict__["_polish_twins"] = twin
    return twin


def equality_rows(sets):
    """``(equal, twin_of)`` masks (stages, p): the first rows of twin pairs (held, sign-free)
    and their twins (never held); see :func:`twin_rows`."""
    twin = twin_rows(sets)
    index = np.arange(sets.num_halfspaces)
    return twin > index, (twin >= 0) & (twin < index)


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
        equal, twin = equality_rows(sets)
        rows = (rows | equal) & ~twin
    else:
        rows = np.zeros((sets.stages, 0), dtype=bool)
    upper[:first] = lower[:first] = False
    rows[:first] = False
    return upper, lower, rows


def guess_active_set(prob, ws, rho, rho_u=None):
    """The active set suggested by the ADMM slacks and duals in ``ws`` at penalty ``rho``
    (``rho_u`` on the inputs, default ``rho``)."""
    rho_u = rho if rho_u is None else rho_u
    xu, xl, xr = _guess_block(prob.x_sets, ws.z, ws.y, ws.nu_x, rho, 1)
    uu, ul, ur = _guess_block(prob.u_sets, ws.w, ws.g, ws.nu_u, rho_u, 0)
    scale = point_scale(ws.z, ws.w)
    xc = (_guess_cones(prob.x_cones, ws.zc, ws.yc, rho, 1, scale) if prob.x_cones else None)
    uc = (_guess_cones(prob.u_cones, ws.wc, ws.gc, rho_u, 0, scale) if prob.u_cones else None)
    return ActiveSet(xu, xl, xr, uu, ul, ur, xc, uc)


def polish_delta(R, scale):
    """The proximal weight ``delta`` of the polish for the input weights ``R`` (one or per
    stage) and the cost's ``scale``: 0 when every ``R_k`` has its smallest eigenvalue at
    least :data:`POLISH_DELTA` times the scale (then every regularised step's input block is
    positive definite without it, and a step on input box components alone is the solution
    up to its box residual: :meth:`Polisher._refine`), else ``POLISH_DELTA * scale``."""
    from ._validate import smallest_eigenvalues

    r_min = float(np.min(smallest_eigenvalues(0.5 * (R + np.swapaxes(R, -1, -2)))))
    return 0.0 if r_min >= POLISH_DELTA * scale else POLISH_DELTA * scale


def row_penalties(sets, sigma):
    """The penalty of each halfspace row, ``sigma / |g|^2``: the penalty of the normalised row,
    so that scaling a row (the same set) changes nothing. A zero row (a stage's unused row:
    G = 0, h = inf) gets 0, not inf (whose products with the masks' zeros were NaN: no polish
    of such a problem verified in the NumPy engine)."""
    if not sets.num_halfspaces:
        return np.zeros((sets.stages, 0))
    gg = np.einsum("kpd,kpd->kp", sets.G, sets.G)
    return np.divide(sigma, gg, out=np.zeros_like(gg), where=gg > 0)


def _stage_weights(W, sets, k, upper, lower, rows, box_sigma, delta, srow):
    """``W + delta I + box_sigma`` on the active box components ``+ G_a' diag(srow_a) G_a``."""
    M = W + delta * np.eye(W.shape[0])
    M[np.diag_indices_from(M)] += box_sigma * (upper[k] | lower[k])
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
            # the weights' own scale (1 when they are all zero): a floor of 1 let the
            # penalties swamp weights of 1e-13, whose polish then never converged
            scale = max(float(np.max(np.abs(np.diagonal(W, axis1=-2, axis2=-1))))
                        for W in (prob.Q, prob.R, prob.Qf)) or 1.0
            self.scale = scale
            # the proximal weight only where R is singular or nearly (polish_delta)
            self.delta = polish_delta(prob.R, scale)
            self.sigma = POLISH_SIGMA * scale
        self._key = None
        self._cache = None

    # --------------------------------------------------------------- factorisation
    def _factor(self, act, cx=None, cu=None, sigma=None):
        """The Riccati factorisation on the active set ``act``; with active cones also their
        terms ``cx, cu`` (:class:`ConeTerms`, linearised at the current point: never kept);
        ``sigma``: another penalty than the polisher's (never kept either, and the kept one
        is forgotten, as the C core's)."""
        prob = self.prob
        # The sets themselves (held, so compared by identity: update() replaces them).
        key = (act.key, prob.x_sets, prob.u_sets)
        curved = cx is not None and (cx.any or cu.any)
        if not curved and sigma is None and self._key is not None and key[0] == self._key[0] \
                and key[1] is self._key[1] and key[2] is self._key[2]:
            return self._cache
        xs, us, dl = prob.x_sets, prob.u_sets, self.delta
        s = self.sigma if sigma is None else sigma
        sx, su = row_penalties(xs, s), row_penalties(us, s)
        N = prob.N

        def weights(W, sets, k, upper, lower, rows, box, srow, cones):
            M = _stage_weights(W, sets, k, upper, lower, rows, box, dl, srow)
            return M + cones.weight(k) if curved and cones.any else M

        P_N = weights(prob.Qf, xs, N - 1, act.x_upper, act.x_lower, act.x_rows, s, sx, cx)
        cache = riccati_recursion(
            prob.A, prob.B, prob.f, N, P_N,
            lambda k: weights(stage_matrix(prob.Q, k), xs, k, act.x_upper, act.x_lower,
                              act.x_rows, s, sx, cx),
            lambda k: weights(stage_matrix(prob.R, k), us, k, act.u_upper, act.u_lower,
                              act.u_rows, s * POLISH_BOX_GAIN, su, cu),
            rho=0.0, converge_tol=None, snap_tol=POLISH_SNAP_TOL)
        self._key, self._cache = (None, cache) if curved or sigma is not None else (key, cache)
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
        With active cones, Newton steps: each re-linearises the cones at the last point
        (:class:`ConeTerms`) and solves the resulting equality-constrained LQR, until the
        cones hold with equality to round-off (at most :data:`POLISH_NEWTON` steps). A
        factorisation that fails (a stage's matrix indefinite by rounding in scaled units)
        is a failed polish, as in C (``polish_factor``), not an exception.
        """
        try:
            return self._solve_on(act, ws, rho, tol, refine_iter, rho_u)
        except np.linalg.LinAlgError:
            inf = math.inf
            nothing = dict(x_box=np.zeros_like(ws.z), u_box=np.zeros_like(ws.w),
                           x_rows=np.zeros((self.prob.N, self.prob.x_sets.num_halfspaces)),
                           u_rows=np.zeros((self.prob.N - 1, self.prob.u_sets.num_halfspaces)))
            result = PolishResult(False, ws.z.copy(), ws.w.copy(), nothing, inf, inf, inf, act,
                                  1.0, inf, inf, inf)
            result.cone_terms = (ConeTerms(self.prob.x_cones, act.x_cones, self.prob.n,
                                           self.sigma),
                                 ConeTerms(self.prob.u_cones, act.u_cones, self.prob.m,
                                           self.sigma))
            return result

    def _solve_on(self, act, ws, rho, tol, refine_iter, rho_u=None):
        prob = self.prob
        us = prob.u_sets
        rho_u = rho if rho_u is None else rho_u
        st = _RefineState(prob, act, ws, rho, rho_u, self.sigma)
        cx = ConeTerms(prob.x_cones, act.x_cones, prob.n, self.sigma)
        cu = ConeTerms(prob.u_cones, act.u_cones, prob.m, self.sigma)
        curved = cx.any or cu.any
        if curved:
            # the Newton steps start from ADMM's slacks, on the held cones from their copy
            point = cx.start(ws.zc if len(ws.zc) else ws.z, ws.yc if len(ws.yc) else ws.y,
                             rho, ws.z)
            st.x_lin[cx.held] = point[cx.held]
            point = cu.start(ws.wc if len(ws.wc) else ws.w, ws.gc if len(ws.gc) else ws.g,
                             rho_u, ws.w)
            st.u_lin[cu.held] = point[cu.held]
        for _ in range(POLISH_NEWTON if curved else 1):
            cache = self._factor(act, cx, cu)
            converged = self._refine(st, cache, act, cx, cu,
                                     min(refine_iter, POLISH_NEWTON_REFINE) if curved
                                     else refine_iter, tol)
            if not curved:
                break
            # A cone held with a multiplier of the wrong sign is not active at the optimum:
            # the verification fails and the repair drops it (Newton steps on a wrong
            # active set do not converge: the surface held as an equality is not convex).
            if max(cx.sign_violation(), cu.sign_violation()) > tol * max(
                    1.0, _amax(ws.q), _amax(ws.r), _amax(cx.eta), _amax(cu.eta)):
                break
            conv = side_relative(self.prob, st.px, st.pu,
                                 max(_amax(st.px - st.x_lin), cx.residual(st.px)),
                                 max(_amax(st.pu - st.u_lin), cu.residual(st.pu)))
            cx.linearize(st.px, cx.eta)
            cu.linearize(st.pu, cu.eta)
            st.x_lin[...] = st.px
            st.u_lin[...] = st.pu
            if conv <= 1e-2 * tol:
                break
        duals = dict(x_box=st.lam_x, u_box=st.lam_u, x_rows=st.eta_x, u_rows=st.eta_u,
                     x_cone=cx.term(st.px), u_cone=cu.term(st.pu))
        px, pu = st.px, st.pu
        result = verify(prob, ws.q, ws.r, px, pu, act, duals, tol, (cx, cu))
        if not result.verified and not curved and not converged and _near(result, tol):
            # a stalled refinement: once more with POLISH_ESCALATE times the penalty
            sigma = self.sigma * POLISH_ESCALATE
            st.use_penalty(prob, sigma)
            self._refine(st, self._factor(act, sigma=sigma), act, cx, cu, refine_iter, tol)
            result = verify(prob, ws.q, ws.r, px, pu, act, duals, tol, (cx, cu))
        if result.verified:
            # The active box rows hold to the AL's residual (~1e-13): put the inputs
            # exactly inside their box and roll the states out again. (Only now: before
            # the verification a clip would hide a violated bound behind a stationarity
            # residual, which no repair can act on.)
            # Active cones hold to the Newton steps' residual (~1e-11): project onto them
            # as well (the output's alternating projections, numpy_engine.output_slack).
            np.clip(pu, us.lower, us.upper, out=pu)
            if prob.u_cones:
                _into_box_and_cones(us, prob.u_cones, pu)
            result.x = prob.rollout(ws.x0, pu)
        result.cone_terms = (cx, cu)
        return result

    def _refine(self, st, cache, act, cx, cu, refine_iter, tol):
        """Iterative refinement (the proximal method of multipliers, penalty ``st.sigma``,
        ``st.sigma * POLISH_BOX_GAIN`` on the input box) on one factorisation; returns
        whether it met its stop test within ``refine_iter`` steps. Without the proximal term
        (``delta = 0``) and with input box components alone active (:func:`_only_input_box`)
        a step is the solution up to its box residual (the ADMM multipliers' error over the
        box penalty): it stops as soon as that residual is below :data:`POLISH_ONE_STEP`
        times the tolerance."""
        from .engine import numpy_engine as ne

        prob = self.prob
        xs, us = prob.x_sets, prob.u_sets
        s, dl = st.sigma, self.delta
        s_box = s * POLISH_BOX_GAIN
        one_step = dl == 0 and _only_input_box(act, cx.any or cu.any)
        px, pu = st.px, st.pu
        work = st.work
        for it in range(refine_iter):
            # Linear cost of the regularised step: q + C'(lam - sigma e) - delta v_prev.
            lin_x = st.q + st.lam_x - s * np.where(st.bx, st.ex, 0.0) - dl * px
            lin_u = st.r + st.lam_u - s_box * np.where(st.bu, st.eu, 0.0) - dl * pu
            if xs.num_halfspaces:
                lin_x = lin_x + np.einsum("kpn,kp->kn", xs.G, st.eta_x - st.sx * st.hx)
            if us.num_halfspaces:
                lin_u = lin_u + np.einsum("kpm,kp->km", us.G, st.eta_u - st.su * st.hu)
            if cx.any:
                lin_x = lin_x + cx.linear()
            if cu.any:
                lin_u = lin_u + cu.linear()
            work.qt[...] = lin_x
            work.rt[...] = lin_u
            ne.backward_pass(prob, cache, work)
            ne.forward_pass(prob, cache, work)
            # Multiplier step lam += sigma (C v - e).
            rx = np.where(st.bx, work.x - st.ex, 0.0)
            ru = np.where(st.bu, work.u - st.eu, 0.0)
            st.lam_x += s * rx
            st.lam_u += s_box * ru
            step_x, step_u = _amax(rx), _amax(ru)
            if xs.num_halfspaces:
                gx = np.where(act.x_rows, np.einsum("kpn,kn->kp", xs.G, work.x) - st.hx, 0.0)
                st.eta_x += st.sx * gx
                step_x = max(step_x, _amax(gx))
            if us.num_halfspaces:
                gu = np.where(act.u_rows, np.einsum("kpm,km->kp", us.G, work.u) - st.hu, 0.0)
                st.eta_u += st.su * gu
                step_u = max(step_u, _amax(gu))
            if cx.any:
                step_x = max(step_x, cx.step(work.x))
            if cu.any:
                step_u = max(step_u, cu.step(work.u))
            moved_x, moved_u = _amax(work.x - px), _amax(work.u - pu)
            px[...] = work.x
            pu[...] = work.u
            if side_relative(prob, px, pu, max(moved_x, step_x),
                             max(moved_u, step_u)) <= 1e-2 * tol \
                    or (one_step and side_relative(prob, px, pu, step_x, step_u)
                        <= POLISH_ONE_STEP * tol):
                return True
            if (it + 1) % POLISH_SIGN_EVERY == 0 and _wrong_sign(prob, act, st, cx, cu):
                return False
        return False


def _wrong_sign(prob, act, st, cx, cu):
    """Whether a refined multiplier of a held state box component, halfspace row or cone has
    the wrong sign beyond :data:`POLISH_WRONG_SIGN` times the scale (a refinement on a wrong
    guess: :meth:`Polisher._refine`; ``polish_wrong_sign`` in C)."""
    sign = held_sign_violation(prob, act, st.lam_x, st.eta_x, st.eta_u, (cx, cu))
    if sign == 0.0:
        return False
    scale = max(1.0, _amax(st.q), _amax(st.r), _amax(st.lam_x), _amax(st.eta_x),
                _amax(st.eta_u), _amax(cx.eta), _amax(cu.eta))
    return sign > POLISH_WRONG_SIGN * scale


def _only_input_box(act, curved):
    """Whether the active set ``act`` holds input box components only: no state component,
    no halfspace row, no cone held (``curved``)."""
    return not (curved or act.x_upper.any() or act.x_lower.any() or act.x_rows.any()
                or act.u_rows.any())


def _pair_multipliers(sets, nu):
    """ADMM's row multipliers with a twin pair's folded onto its first row (nu_i - nu_twin:
    the pair's G' nu is g (nu_i - nu_twin))."""
    if not sets.num_halfspaces:
        return nu
    twin = twin_rows(sets)
    equal, _ = equality_rows(sets)
    return np.where(equal, nu - np.take_along_axis(nu, np.maximum(twin, 0), axis=1), nu)


class _RefineState:
    """The point and multipliers of a polish in progress (from ADMM's in ``ws``) and the
    active rows' data."""

    def __init__(self, prob, act, ws, rho, rho_u, sigma):
        xs, us = prob.x_sets, prob.u_sets
        N, n, m = prob.N, prob.n, prob.m
        self.q, self.r = ws.q, ws.r
        self.ex = _bound_values(xs, act.x_upper, act.x_lower)
        self.eu = _bound_values(us, act.u_upper, act.u_lower)
        self.bx, self.bu = act.x_upper | act.x_lower, act.u_upper | act.u_lower
        self.px, self.pu = ws.z.copy(), ws.w.copy()
        self.x_lin, self.u_lin = ws.z.copy(), ws.w.copy()
        self.lam_x = np.where(self.bx, rho * (ws.y - (np.einsum("kpn,kp->kn", xs.G, ws.nu_x)
                                                      if xs.num_halfspaces else 0.0)), 0.0)
        self.lam_u = np.where(self.bu, rho_u * (ws.g - (np.einsum("kpm,kp->km", us.G, ws.nu_u)
                                                        if us.num_halfspaces else 0.0)), 0.0)
        self.eta_x = np.where(act.x_rows, rho * _pair_multipliers(xs, ws.nu_x), 0.0)
        self.eta_u = np.where(act.u_rows, rho_u * _pair_multipliers(us, ws.nu_u), 0.0)
        self.hx = np.where(act.x_rows, xs.h, 0.0)
        self.hu = np.where(act.u_rows, us.h, 0.0)
        self.use_penalty(prob, sigma)
        self.work = _Passes(N, n, m, ws.x0)

    def use_penalty(self, prob, sigma):
        """Refine with the penalty ``sigma`` (and its rows' penalties, :func:`row_penalties`)."""
        self.sigma = sigma
        self.sx, self.su = row_penalties(prob.x_sets, sigma), row_penalties(prob.u_sets, sigma)


def _near(result, tol):
    """Whether a polish failed its verification only by its active rows' residual: signs
    and stationarity hold, the primal residual within :data:`POLISH_NEAR` times the
    tolerance (:data:`POLISH_ESCALATE`)."""
    g = tol * result.grad_scale
    return bool(result.sign_violation <= g and result.dual_residual <= g
                and max(result.dual_relative, result.sign_relative) <= POLISH_ENTRY_FACTOR * tol
                and result.primal_relative <= POLISH_NEAR * tol)


def _into_box_and_cones(sets, cones, u):
    """Alternating projections of the polished inputs onto the cones and the box (the box
    exactly, the cones to 1e-12 of the input's size; ``into_box_and_cones`` in C)."""
    from .engine.numpy_engine import OUTPUT_SET_TOL, OUTPUT_PROJECTIONS

    for k in range(len(u)):
        for _ in range(OUTPUT_PROJECTIONS):
            if cones.violation(k, u[k]) <= OUTPUT_SET_TOL * max(1.0, _amax(u[k])):
                break
            u[k] = np.clip(cones.project(k, u[k])[0], sets.lower[k], sets.upper[k])


def repair_active_set(prob, result, tol):
    """One primal-dual active-set step from a failed polish (``None`` if nothing changes).

    Rows whose multiplier has the wrong sign (beyond ``tol`` of the gradient scale) leave
    the set; box components and halfspace rows the point violates (beyond ``tol`` of the
    verification's scales, :func:`_violation`) join it. Cones likewise
    (:meth:`ConeTerms.repaired`).
    """
    act, d = result.active, result.duals
    gtol = tol * result.grad_scale
    ptols = [tol * side_scale(V, sets) for V, sets in ((result.x, prob.x_sets),
                                                       (result.u, prob.u_sets))]  # as verify
    blocks = []
    for sets, V, lam, eta, upper, lower, rows, first, ptol in (
            (prob.x_sets, result.x, d["x_box"], d["x_rows"], act.x_upper, act.x_lower,
             act.x_rows, 1, ptols[0]),
            (prob.u_sets, result.u, d["u_box"], d["u_rows"], act.u_upper, act.u_lower,
             act.u_rows, 0, ptols[1])):
        fixed = sets.lower == sets.upper
        etol = tol * entry_scale(sets, V)      # a box entry's, as verify
        with np.errstate(invalid="ignore"):
            up = (upper & (fixed | (lam >= -gtol))) | (V - sets.upper > etol)
            lo = (lower & (fixed | (lam <= gtol))) | (sets.lower - V > etol)
            if sets.num_halfspaces:
                gap = np.einsum("kpd,kd->kp", sets.G, V) - sets.h
                equal, twin = equality_rows(sets)
                rw = (rows & ((eta >= -gtol) | equal)) | (np.isfinite(sets.h) & (gap > ptol))
                rw = (rw | equal) & ~twin
            else:
                rw = rows
        up[:first] = lo[:first] = False
        if sets.num_halfspaces:
            rw[:first] = False
        blocks.append((up, lo, rw))
    cx, cu = result.cone_terms
    new = ActiveSet(*blocks[0], *blocks[1], cx.repaired(result.x, ptols[0], gtol, 1),
                    cu.repaired(result.u, ptols[1], gtol, 0))
    return None if new.key == act.key else new


class PolishResult:
    """Outcome of one polish: the point, its duals, the KKT residuals and the verdict."""

    __slots__ = ("verified", "x", "u", "duals", "primal_residual", "dual_residual",
                 "sign_violation", "active", "grad_scale", "cone_terms", "primal_relative",
                 "dual_relative", "sign_relative")

    def __init__(self, verified, x, u, duals, primal_residual, dual_residual, sign_violation,
                 active, grad_scale, primal_relative, dual_relative, sign_relative):
        self.grad_scale = grad_scale
        # the inputs' stationarity residual and their box multipliers' wrong signs, each
        # entry against its equation's own terms (verify: to POLISH_ENTRY_FACTOR * tol)
        self.dual_relative, self.sign_relative = dual_relative, sign_relative
        self.verified = verified
        self.x, self.u, self.duals = x, u, duals
        self.primal_residual = primal_residual
        # the states' and the inputs' primal residuals, each relative to its side's
        # max(1, |entry|), the larger: what the verification holds to tol
        self.primal_relative = primal_relative
        self.dual_residual = dual_residual
        self.sign_violation = sign_violation
        self.active = active
        self.cone_terms = None   # the (x, u) ConeTerms of the solve (for the repair)

    def __repr__(self):
        active = "" if self.active is None else f", active={self.active.count()}"
        return (f"PolishResult(verified={self.verified}, primal_residual="
                f"{self.primal_residual:.2e}, dual_residual={self.dual_residual:.2e}, "
                f"sign_violation={self.sign_violation:.2e}{active})")


def _amax(a):
    return float(np.max(np.abs(a))) if a.size else 0.0


def point_scale(x, u):
    """max(1, the largest |entry| of a point ``x``, ``u``): the scale of the cones' guess
    (:func:`guess_active_set`)."""
    return max(1.0, _amax(x), _amax(u))


def side_relative(prob, x, u, ax, au):
    """``max(ax / side_scale(x), au / side_scale(u))``: a states' and an inputs' amount each
    against its side's scale (the refinement's and the Newton steps' convergence;
    ``side_relative`` in C)."""
    return max(ax / side_scale(x, prob.x_sets), au / side_scale(u, prob.u_sets))


def side_floor(sets):
    """The least scale of a side's primal residuals: min(1, its largest finite |bound|), 1
    without one (``pw->side_floor`` in C, set by ``tiny_polish_twins``). Bounds below 1 say
    the side's units are small: a floor of 1 made the test absolute there (a problem in
    units of 1e-6 was polished 3e-5, relative, off its optimum, an active input bound of
    5e-7 missed by 6e-16)."""
    found = sets.__dict__.get("_side_floor")
    if found is None:
        b = np.abs(np.concatenate((sets.lower.ravel(), sets.upper.ravel())))
        b = b[np.isfinite(b)]
        found = min(1.0, float(b.max())) if b.size and b.max() > 0 else 1.0
        sets.__dict__["_side_floor"] = found
    return found


def entry_scale(sets, V):
    """max(:func:`side_floor`, ``|v|``) entry by entry: a box entry's own size, the scale of
    its violation and of its held residual in the verification and the repairs (``entry_scale``
    in C)."""
    return np.maximum(side_floor(sets), np.abs(V))


def side_scale(V, sets):
    """max(:func:`side_floor`, the largest |entry| of one side's ``V``): the scale of that
    side's primal residuals in the verification and the repairs. One scale for both sides
    let states of 3.6e7 (an unstable model) swallow an input row of 1e-4 missed by 9e-4."""
    return max(side_floor(sets), _amax(V))


def _violation(sets, V, first, side):
    """``(absolute, relative)``: the largest violation of the box and the used halfspace rows
    over stages ``first..``, and the largest relative one: a box entry's against its own
    size, max(:func:`side_floor`, ``|v|``), a row's against the side's scale ``side``
    (:func:`side_scale`). One scale per side let a state in units of 1e-5 beside states of
    1e4 miss its bound by 30% of the bound, polished."""
    V = V[first:]
    with np.errstate(invalid="ignore"):
        box = np.maximum(sets.lower[first:] - V, V - sets.upper[first:])
        viol = max(0.0, float(np.max(box, initial=0.0)))
        rel = max(0.0, float(np.max(box / entry_scale(sets, V), initial=0.0)))
        if sets.num_halfspaces:
            h = sets.h[first:]
            gap = np.einsum("kpd,kd->kp", sets.G[first:], V) - h
            gap = float(np.max(np.where(np.isfinite(h), gap, 0.0), initial=0.0))
            viol, rel = max(viol, gap), max(rel, gap / side)
    return viol, rel


def cone_violation(prob, x, u):
    """Largest cone violation of ``x`` (stages 2..N) and ``u``."""
    return max(_cone_violation(prob.x_cones, x, 1), _cone_violation(prob.u_cones, u, 0))


def _cone_violation(cones, V, first):
    if not cones:
        return 0.0
    return max(0.0, *(cones.violation(k, V[k]) for k in range(first, len(V))))


def _recover_stage(sets, k, res, cu, duals, held, rows):
    """The multipliers of stage ``k``'s held input components (``held``, (m,)) and active
    input rows (``rows``, (p,)) that zero the inputs' stationarity residual ``res`` (m,)
    in the least-squares sense, written into ``duals``; ``res`` and ``cu`` updated in place
    (``recover_stage`` in C, the same columns in the same order). The rows' refined
    multipliers carry sigma times the rounding of their residual (6.5e-7 where the
    verification needs 5e-8 on one input row held at 11 stages); the recovered ones do
    not. Returns False (nothing changed) without an active row or when its columns are
    dependent."""
    if not rows.any():
        return False
    m = len(res)
    hj, rl = np.flatnonzero(held), np.flatnonzero(rows)
    M = np.concatenate([np.eye(m)[:, hj], sets.G[k][rl].T], axis=1)        # (m, q)
    try:
        L = np.linalg.cholesky(M.T @ M)
    except np.linalg.LinAlgError:
        return False
    if not np.all(np.diag(L) ** 2 > RECOVER_PIVOT):
        return False
    d = np.linalg.solve(L.T, np.linalg.solve(L, M.T @ res))
    duals["u_box"][k, hj] -= d[:len(hj)]
    duals["u_rows"][k, rl] -= d[len(hj):]
    step = M @ d
    res -= step
    cu[k] -= step
    return True


def kkt_residuals(prob, q, r, x, u, duals, recover=None, rows=None):
    """KKT residuals of ``(x, u)`` with multipliers ``duals`` for the stated problem.

    ``recover``: an (N-1, m) boolean mask of input box components held at a bound whose
    multipliers are taken as the ones that zero their stationarity residual (written into
    ``duals["u_box"]``): one multiplier per component, so they exist exactly; a refined
    multiplier carries the point's rounding times the penalty (float32 generated code:
    6e-8 times POLISH_SIGMA relative, far above its tolerance), the recovered one does not.
    Their signs are then checked as any others (:func:`verify`). ``rows``: an (N-1, p_u)
    mask of active input rows, whose multipliers are recovered with the held components'
    at the stages they are active (:func:`_recover_stage`, written into ``duals["u_rows"]``).

    ``duals``: ``x_box`` (N, n), ``u_box`` (N-1, m) (positive at an upper bound),
    ``x_rows`` (N, px), ``u_rows`` (N-1, pu) (>= 0), optionally ``x_cone`` (N, n),
    ``u_cone`` (N-1, m) (the cones' stationarity terms, :meth:`ConeTerms.term`). Returns ``(primal,
    relative, dual, dual_relative, mu, grad_scale, u_scale)``: ``primal = (states, inputs,
    dynamics)``, the largest constraint violation of each side and the dynamics residual,
    ``relative`` the states' and the inputs' relative ones (:func:`_violation`); the largest
    stationarity residual in the inputs (the states' stationarity defines the dynamics duals
    ``mu``, returned in :attr:`Solution.dynamics_dual`'s convention) and the largest one
    relative to its own equation's terms, ``u_scale`` (N-1, m): max(GRAD_SCALE_FLOOR,
    ``colsum|R| max|u_k| + |r|``, ``|c_u|``, ``colsum|B| max|mu_{k+1}|``) per entry, a
    bound on the terms before they cancel (one scale for all let an input in
    units of 1e4, its terms 1e-3, be polished with a residual of 1e-3 beside state
    gradients of 1e6); the scale of the cost gradient, at least GRAD_SCALE_FLOOR.
    """
    A, B, N = prob.A, prob.B, prob.N
    xs, us = prob.x_sets, prob.u_sets
    dyn = x[1:] - stage_products(A, x[:-1]) - stage_products(B, u) - prob.f
    sx, su = side_scale(x, xs), side_scale(u, us)
    (vx, rx), (vu, ru) = _violation(xs, x, 1, sx), _violation(us, u, 0, su)
    cvx, cvu = _cone_violation(prob.x_cones, x, 1), _cone_violation(prob.u_cones, u, 0)
    primal = (max(vx, cvx), max(vu, cvu), _amax(dyn))
    relative = (max(rx, cvx / sx), max(ru, cvu / su))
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
    if "x_cone" in duals:
        cx += duals["x_cone"]
        cu += duals["u_cone"]
    cx[0] = 0.0
    # Stationarity in x_k: grad_k + c_k + mu_k - A' mu_{k+1} = 0 (mu_N = -(grad_N + c_N)).
    mu = np.empty_like(x)
    mu[-1] = -(grad_x[-1] + cx[-1])
    for k in range(N - 2, -1, -1):
        mu[k] = stage_matrix(A, k).T @ mu[k + 1] - grad_x[k] - cx[k]
    # Stationarity in u_k: grad_u_k + c_u_k - B_k' mu_{k+1} = 0.
    bmu = stage_products(B, mu[1:], transpose=True)
    res_u = grad_u + cu - bmu
    if recover is not None and recover.any() or rows is not None and rows.any():
        held = np.zeros(u.shape, dtype=bool) if recover is None else recover
        done = np.zeros(len(u), dtype=bool)
        if rows is not None and rows.any():
            for k in np.flatnonzero(rows.any(axis=1)):
                done[k] = _recover_stage(us, k, res_u[k], cu, duals, held[k], rows[k])
        box = held & ~done[:, None]
        duals["u_box"][box] -= res_u[box]
        cu[box] -= res_u[box]
        res_u[box] = 0.0
    scale = max(GRAD_SCALE_FLOOR, _amax(grad_x[1:]), _amax(grad_u), _amax(cx), _amax(cu))
    # a bound on the terms' sizes before they cancel (a product M' v rounds as |M|' |v|,
    # at most |M|'s column sums times max |v|)
    colsum = lambda M: np.abs(M).sum(axis=-2)
    ru = colsum(prob.R) * np.max(np.abs(u), axis=1, keepdims=True)
    bmu_size = colsum(B) * np.max(np.abs(mu[1:]), axis=1, keepdims=True)
    u_scale = np.maximum(np.maximum(GRAD_SCALE_FLOOR, ru + np.abs(r)),
                         np.maximum(np.abs(cu), bmu_size))
    return primal, relative, _amax(res_u), _amax(res_u / u_scale), mu, scale, u_scale


def active_residual(sets, V, upper, lower, rows, side):
    """``(absolute, relative)``: the largest distance of one side's active constraints from
    equality, ``|v - bound|`` on the active box components (relative: against
    max(:func:`side_floor`, ``|v|``)), ``|g'v - h|`` on the active halfspace rows (against
    the side's scale ``side``). With a multiplier on it, a constraint the point does not
    meet with equality breaks complementarity (a point inside a bound that carries a
    multiplier is not the optimum), so the verification bounds this as it bounds a
    violation."""
    held_low = lower & ~upper
    gap = np.where(upper, V - sets.upper, 0.0) + np.where(held_low, V - sets.lower, 0.0)
    gap = np.abs(gap)
    res = _amax(gap)
    rel = _amax(gap / entry_scale(sets, V))
    if sets.num_halfspaces and rows.any():
        g = _amax((np.einsum("kpd,kd->kp", sets.G, V) - np.where(rows, sets.h, 0.0))[rows])
        res, rel = max(res, g), max(rel, g / side)
    return res, rel


def split_pair_multipliers(sets, eta):
    """A twin pair's sign-free multiplier on its first row as the two rows' multipliers
    (>= 0): a negative one goes to the twin."""
    twin = twin_rows(sets)
    equal, _ = equality_rows(sets)
    out = np.where(equal, np.maximum(eta, 0.0), eta)
    k, i = np.nonzero(equal & (eta < 0.0))
    out[k, twin[k, i]] = -eta[k, i]
    return out


def _box_sign(lam, upper, lower):
    """The largest wrong sign of box multipliers ``lam``: >= 0 at an upper bound, <= 0 at a
    lower one (free where both are held: lower == upper)."""
    return max(float(np.max(-lam[upper & ~lower], initial=0.0)),
               float(np.max(lam[lower & ~upper], initial=0.0)))


def held_sign_violation(prob, act, lam_x, eta_x, eta_u, cones=None):
    """The largest wrong sign of the multipliers of the held state box components
    (:func:`_box_sign`), halfspace rows (>= 0; a twin pair's is sign-free) and cones
    (``cones``: the (x, u) :class:`ConeTerms`): the verification's, without the input box
    (whose multipliers it recovers first), and the refinement's wrong-guess test
    (:func:`_wrong_sign`)."""
    sign = _box_sign(lam_x, act.x_upper, act.x_lower)
    for eta, sets in ((eta_x, prob.x_sets), (eta_u, prob.u_sets)):
        if sets.num_halfspaces:
            free = equality_rows(sets)[0]
            sign = max(sign, float(np.max(-eta[~free], initial=0.0)))
    if cones is not None:
        sign = max(sign, cones[0].sign_violation(), cones[1].sign_violation())
    return sign


def verify(prob, q, r, x, u, act, duals, tol, cones=None):
    """Check the KKT conditions of the stated problem at a polished point (see module doc):
    feasibility, the active constraints held with equality (complementarity), stationarity
    and the multipliers' signs; ``cones``: the (x, u) :class:`ConeTerms` of active cones
    (their equality and multipliers' conditions too)."""
    duals = dict(duals, u_box=duals["u_box"].copy(), u_rows=duals["u_rows"].copy())
    xs, us = prob.x_sets, prob.u_sets
    (px, pu, dyn), (rx, ru), dual, dual_rel, mu, gscale, u_scale = kkt_residuals(
        prob, q, r, x, u, duals, recover=act.u_upper | act.u_lower,
        rows=act.u_rows if us.num_halfspaces else None)
    # each side against its own scale (side_scale), its box entries against their own size
    # (_violation), the dynamics against the larger side's scale
    sx, su = side_scale(x, xs), side_scale(u, us)
    held = []
    for V, sets, upper, lower, rows, side, j in (
            (x, xs, act.x_upper, act.x_lower, act.x_rows, sx, 0),
            (u, us, act.u_upper, act.u_lower, act.u_rows, su, 1)):
        res, rel = active_residual(sets, V, upper, lower, rows, side)
        c = 0.0 if cones is None else cones[j].residual(V)
        held.append((max(res, c), max(rel, c / side)))
    (hx, hrx), (hu, hru) = held
    px, pu, rx, ru = max(px, hx), max(pu, hu), max(rx, hrx), max(ru, hru)
    primal = max(px, pu, dyn)
    relative = max(rx, ru, dyn / max(sx, su))
    sign = max(held_sign_violation(prob, act, duals["x_box"], duals["x_rows"],
                                   duals["u_rows"], cones),
               _box_sign(duals["u_box"], act.u_upper, act.u_lower))
    # the input box's signs against their stationarity's own terms too
    sign_u = _box_sign(duals["u_box"] / u_scale, act.u_upper, act.u_lower)
    finite = bool(np.isfinite(x).all() and np.isfinite(u).all())
    verified = bool(finite and relative <= tol and dual <= tol * gscale
                    and sign <= tol * gscale
                    and max(dual_rel, sign_u) <= POLISH_ENTRY_FACTOR * tol)
    full = dict(duals)
    full["dynamics"] = mu
    if verified:
        # a pair's multiplier in the rows' convention (>= 0): on the row that holds it
        for key, sets in (("x_rows", xs), ("u_rows", us)):
            if sets.num_halfspaces:
                full[key] = split_pair_multipliers(sets, full[key])
    if xs.num_halfspaces == 0:
        full["x_rows"] = np.zeros((prob.N, 0))
    if us.num_halfspaces == 0:
        full["u_rows"] = np.zeros((prob.N - 1, 0))
    full.setdefault("x_cone", np.zeros_like(x))
    full.setdefault("u_cone", np.zeros_like(u))
    full["x_cone"][0] = 0.0
    return PolishResult(verified, x, u, full, primal, dual, sign, act, gscale, relative,
                        dual_rel, sign_u)
