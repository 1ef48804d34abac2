"""Constraint sets: one abstraction for state and input constraints.

A :class:`StageSets` holds, for each of ``K`` stages, the convex set

    S_k = { v in R^d : lower_k <= v <= upper_k,  G_k v <= h_k }

(a box intersected with ``p`` halfspaces; rows with ``h = +inf`` are unused,
which lets the number of active halfspaces vary between stages). The same
class serves the states (``K = N``) and the inputs (``K = N - 1``). Each set
knows its exact Euclidean projection, its constraint violation and an upper
bound on its support function (used by the infeasibility certificate).

The halfspace rows are held with unit norm (``G_i / ||G_i||``, ``h_i / ||G_i||``; the
rows as given in ``halfspaces``, their norms in ``row_norm``): a row's violation is then
its distance, in the units of the vector, whatever the scale the row was given in (a row
given as ``1e-10 (u_0 + u_1) <= 1e-10 h`` is met to the same tolerance as ``u_0 + u_1 <=
h``), in the engines, the stop tests and the polish's verification alike. Its
multipliers are those of the unit row; the stated row's are ``nu / row_norm``
(:meth:`StageSets.stated_multipliers`).

Projection onto a box intersected with halfspaces
-------------------------------------------------
The projection solves min 1/2 ||z - v||^2 s.t. lower <= z <= upper, G z <= h.
Its dual in the multipliers ``nu >= 0`` of the halfspaces is a concave,
piecewise-quadratic problem with primal recovery ``z(nu) = clip(v - G' nu)``.
For one halfspace the dual is one-dimensional: the function
``psi(t) = a' clip(s - t a)`` is non-increasing and piecewise linear, so the
multiplier is found exactly by walking its breakpoints. For several
halfspaces we run exact coordinate ascent on the dual (Hildreth's method with
the box kept in the inner problem), one exact one-dimensional solve per row,
in row order, each sweep followed by a Newton step on the dual for the current
active pattern (a small Cholesky solve) with an exact line search along it, so
the ascent is monotone and the projection is exact once the active pattern is
identified. It stops as soon as the optimality conditions hold to
``PROJECTION_KKT_TOL`` (relative), at the latest after ``PROJECTION_MAX_SWEEPS``
sweeps. The C core implements the same steps in the same order.
"""

import math

import numpy as np

from ._validate import as_stagewise
from .errors import DataError

PROJECTION_MAX_SWEEPS = 100
PROJECTION_KKT_TOL = 1e-10
NEWTON_RIDGE = 1e-12


def _clip(v, lo, hi):
    return np.minimum(np.maximum(v, lo), hi)


def halfspace_multiplier(s, a, b, lo, hi):
    """Smallest ``t >= 0`` with ``a' clip(s - t a, lo, hi) <= b``.

    Returns ``inf`` when no such ``t`` exists (the box misses the halfspace).
    """
    psi0 = float(a @ _clip(s, lo, hi))
    if psi0 <= b:
        return 0.0
    nz = a != 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (s[nz] - hi[nz]) / a[nz]
        t2 = (s[nz] - lo[nz]) / a[nz]
    bps = np.concatenate([t1, t2])
    bps = np.unique(bps[np.isfinite(bps) & (bps > 0.0)])
    t_prev, psi_prev = 0.0, psi0
    for t in bps:
        psi = float(a @ _clip(s - t * a, lo, hi))
        if psi <= b:
            # psi is linear on [t_prev, t]: interpolate exactly.
            return t_prev + (psi_prev - b) * (t - t_prev) / (psi_prev - psi)
        t_prev, psi_prev = t, psi
    # Past the last breakpoint psi is linear with the slope of the coordinates that never clip.
    free = ((a > 0) & (lo == -np.inf)) | ((a < 0) & (hi == np.inf))
    slope = float(np.sum(a[free] ** 2))
    if slope > 0.0:
        return t_prev + (psi_prev - b) / slope
    return np.inf


def _kkt_holds(v, lo, hi, G, h, nu, rows):
    """Optimality of ``z = clip(v - G' nu)`` with ``nu >= 0`` for the projection.

    ``z = clip(v - G' nu)`` already puts ``v - G' nu - z`` in the box's normal cone;
    feasibility of the rows and complementarity complete the conditions.
    """
    z = np.clip(v - G.T @ nu, lo, hi)
    # each row's gap as a distance (over |g_i|), against the point's and the rows' own
    # distances: a row of norm 3e-3 beside rows of 1e3 had been missed by 1e-8 raw
    norms = np.linalg.norm(G[rows], axis=1)
    tol = PROJECTION_KKT_TOL * max(1.0, float(np.max(np.abs(v))),
                                   float(np.max(np.abs(h[rows]) / norms)))
    gap = (G[rows] @ z - h[rows]) / norms
    return bool(np.all(gap <= tol) and np.all(np.abs(gap[nu[rows] > 0.0]) <= tol))


def _newton_step(v, lo, hi, G, h, nu, rows):
    """One dual ascent step along the active-set Newton direction, with exact line search.

    At ``nu`` the free coordinates ``F`` (strictly inside the box at ``v - G' nu``; the
    others fixed at their clipped value ``z_B``) and the rows
    ``S = {i : nu_i + (G z - h)_i > 0}`` define the Newton target
    ``G_SF G_SF' nu_S = G_SF v_F + G_SB z_B - h_S`` (other rows 0). The dual is
    maximized exactly along ``delta = target - nu`` while ``nu + t delta >= 0``: its
    derivative ``a' clip(s - t a) - h' delta`` with ``a = G' delta`` is the same
    piecewise-linear function as in :func:`halfspace_multiplier`. The system gets a
    ridge of ``NEWTON_RIDGE`` times its trace (more active rows than free coordinates
    make it singular); a direction that does not ascend gives a zero step.
    """
    rows = np.asarray(rows)
    s = v - G.T @ nu
    z = np.clip(s, lo, hi)
    S = rows[nu[rows] + (G[rows] @ z - h[rows]) > 0.0]
    if S.size == 0:
        return nu
    free = (s > lo) & (s < hi)
    GS = G[S]
    GF = GS[:, free]
    M = GF @ GF.T
    # A tiny ridge keeps the system definite when more rows are active than free
    # coordinates (degenerate corners); the line search below keeps the step exact.
    M[np.diag_indices_from(M)] += NEWTON_RIDGE * max(1.0, float(np.trace(M)))
    try:
        L = np.linalg.cholesky(M)
    except np.linalg.LinAlgError:
        return nu
    rhs = GF @ v[free] + GS[:, ~free] @ z[~free] - h[S]
    delta = -nu.copy()
    delta[S] = np.linalg.solve(L.T, np.linalg.solve(L, rhs)) - nu[S]
    shrink = delta < 0.0
    t_max = float(np.min(nu[shrink] / -delta[shrink])) if np.any(shrink) else np.inf
    a = G.T @ delta
    t = min(halfspace_multiplier(s, a, float(h[rows] @ delta[rows]), lo, hi), t_max)
    if not np.isfinite(t):
        return nu
    return np.maximum(nu + t * delta, 0.0)


def project_box_halfspaces(v, lo, hi, G, h, nu=None):
    """Project ``v`` onto ``{lo <= z <= hi, G z <= h}``.

    Returns ``(z, nu)`` with the halfspace multipliers ``nu >= 0`` such that
    ``v - z - G' nu`` lies in the normal cone of the box at ``z``.

    Each sweep updates the rows in order by an exact one-dimensional maximization
    of the dual (:func:`halfspace_multiplier`); with several rows a sweep is followed
    by an exactly line-searched active-set Newton step (:func:`_newton_step`). The
    projection ends as soon as its optimality conditions hold to
    ``PROJECTION_KKT_TOL`` (relative), at the latest after ``PROJECTION_MAX_SWEEPS``.
    """
    p = G.shape[0]
    rows = [i for i in range(p) if np.isfinite(h[i])]
    nu = np.zeros(p)
    z = _clip(v, lo, hi)
    if not rows or np.all(G[rows] @ z <= h[rows]):
        return z, nu
    for _ in range(PROJECTION_MAX_SWEEPS):
        for i in rows:
            s = v - G.T @ nu + nu[i] * G[i]
            t = halfspace_multiplier(s, G[i], h[i], lo, hi)
            if not np.isfinite(t):
                raise FloatingPointError("empty constraint set met during projection")
            nu[i] = t
        if len(rows) == 1 or _kkt_holds(v, lo, hi, G, h, nu, rows):
            break
        nu = _newton_step(v, lo, hi, G, h, nu, rows)
        if _kkt_holds(v, lo, hi, G, h, nu, rows):
            break
    return _clip(v - G.T @ nu, lo, hi), nu


def _point_tol(h, used, z):
    """The slack a point ``z`` (stages, d) of a set is allowed on its used rows (the
    projection's own tolerance is 1e-10, relative)."""
    scale = np.maximum(np.max(np.where(used, np.abs(h), 0.0), axis=-1, keepdims=True),
                       np.max(np.abs(z), axis=-1, keepdims=True))
    return 1e-9 * np.maximum(1.0, scale)


def _project_stages(lower, upper, G, h, V):
    """The projections of ``V[k]`` onto the stages' sets (K, d): the C core's
    (``tiny_project``) when it is built, else :func:`project_box_halfspaces`; NaN rows where
    the projection finds a set empty."""
    Z = np.empty_like(V)
    try:
        from ._core import project_stages
    except ImportError:
        for k in range(len(V)):
            try:
                Z[k] = project_box_halfspaces(V[k], lower[k], upper[k], G[k], h[k])[0]
            except FloatingPointError:
                Z[k] = np.nan
        return Z
    K, p, d = G.shape
    project_stages((K, d, p), *map(np.ascontiguousarray, (lower, upper, G, h, V)), Z)
    return Z


def _has_common_point(lo, hi, G, h):
    """Whether ``{lo <= z <= hi, G z <= h}`` has a point: an LP (SciPy's HiGHS) decides, for
    a set whose projection found none (rows that cannot hold together)."""
    from scipy.optimize import linprog

    res = linprog(np.zeros(len(lo)), A_ub=G, b_ub=h, bounds=np.column_stack([lo, hi]),
                  method="highs")
    return res.status != 2          # 2: infeasible


def _compared(a, op, b):
    """``"a op b"`` with the digits that tell ``a`` from ``b`` (6 significant, more where
    those print alike: ``1.00000001 > 1``, not ``1 > 1``)."""
    for digits in (6, 9, 12, 17):
        left, right = f"{a:.{digits}g}", f"{b:.{digits}g}"
        if left != right:
            break
    return f"{left} {op} {right}"


def box_support(c, lo, hi):
    """Support function of the box ``[lo, hi]`` at ``c`` (may be +inf): a float, or over the
    last axis of stacked ``c`` (broadcast against ``lo``, ``hi``) an array."""
    with np.errstate(invalid="ignore"):     # 0 * inf in the branch np.where drops
        out = np.sum(np.where(c > 0, c * hi, np.where(c < 0, c * lo, 0.0)), axis=-1)
    return float(out) if np.ndim(out) == 0 else out


class StageSets:
    """Per-stage sets ``{lower <= v <= upper, G v <= h}`` for ``stages`` stages of dimension ``dim``.

    Parameters
    ----------
    name : str
        ``"x"`` or ``"u"``: prefixes argument names in error messages
        (``x_min``, ``u_halfspaces``, ...).
    stages, dim : int
        Number of stages and dimension of each stage's vector.
    lower, upper : None, scalar, (dim,) or (stages, dim)
        Bounds; ``-inf`` / ``+inf`` mean none.
    halfspaces : None or tuple (G, h)
        ``G`` of shape (p, dim) or (stages, p, dim), ``h`` of shape (p,) or (stages, p);
        a row with ``h = +inf`` is unused.
    changed : None or str
        ``"upper"`` when only the upper bounds are new (an update): a crossing of the bounds
        is then blamed on ``{name}_max``, otherwise on ``{name}_min``.

    Error messages name stages as the documentation does: ``x_1 .. x_N``, ``u_1 .. u_{N-1}``.

    Attributes
    ----------
    lower, upper : (stages, dim)
    G, h : (stages, p, dim), (stages, p)
        The halfspace rows with unit norm (what the engines use).
    halfspaces : tuple (G, h)
        The rows as given (tiled per stage); ``row_norm`` (stages, p) their norms.
    """

    def __init__(self, name, stages, dim, lower=None, upper=None, halfspaces=None, changed=None):
        self.name = name
        self.stages = stages
        self.dim = dim
        self.lower = as_stagewise(f"{name}_min", lower, stages, dim, -np.inf, allow_inf=True)
        self.upper = as_stagewise(f"{name}_max", upper, stages, dim, np.inf, allow_inf=True)
        if np.any(self.lower == np.inf):
            raise DataError(f"{name}_min", "contains +inf")
        if np.any(self.upper == -np.inf):
            raise DataError(f"{name}_max", "contains -inf")
        bad = np.argwhere(self.lower > self.upper)
        if bad.size:
            k, j = bad[0]
            lo, hi = self.lower[k, j], self.upper[k, j]
            where = f"at {name}_{k + 1}, component {j}"
            if changed == "upper":
                raise DataError(f"{name}_max", f"is below {name}_min {where} ({hi:g} < {lo:g})")
            raise DataError(f"{name}_min", f"exceeds {name}_max {where} ({lo:g} > {hi:g})")
        self.G, self.h = self._halfspaces(halfspaces)
        self._check_nonempty()
        self._unconstrained = None

    def _halfspaces(self, halfspaces):
        arg = f"{self.name}_halfspaces"
        K, d = self.stages, self.dim
        if halfspaces is None:
            self.halfspaces = (np.zeros((K, 0, d)), np.zeros((K, 0)))
            self.row_norm = np.ones((K, 0))
            return self.halfspaces
        try:
            G, h = halfspaces
            G = np.array(G, dtype=np.float64)
            h = np.array(h, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise DataError(arg, f"must be a pair (G, h) of float arrays ({exc})") from None
        # shapes are checked as passed (the message shows what the caller gave), then tiled
        if not ((G.ndim == 2 and G.shape[1] == d) or (G.ndim == 3 and G.shape[0] == K
                                                      and G.shape[2] == d)):
            raise DataError(arg, f"G has shape {G.shape}, expected (p, {d}) or ({K}, p, {d})")
        p = G.shape[-2]
        if h.shape not in ((p,), (K, p)):
            raise DataError(arg, f"h has shape {h.shape}, expected ({p},) or ({K}, {p})")
        if G.ndim == 2:
            G = np.tile(G, (K, 1, 1))
        if h.ndim == 1:
            h = np.tile(h, (K, 1))
        if not np.all(np.isfinite(G)):
            raise DataError(arg, "G contains NaN or inf")
        if np.any(np.isnan(h)) or np.any(h == -np.inf):
            raise DataError(arg, "h contains NaN or -inf")
        with np.errstate(over="ignore"):      # a norm beyond the floats' range is refused below
            norms = np.linalg.norm(G, axis=2)
        if np.any((norms == 0.0) & np.isfinite(h)):
            k, i = np.argwhere((norms == 0.0) & np.isfinite(h))[0]
            raise DataError(arg, f"row {i} of G at {self.name}_{k + 1} is zero")
        if not np.all(np.isfinite(norms)):
            k, i = np.argwhere(~np.isfinite(norms))[0]
            raise DataError(arg, f"row {i} of G at {self.name}_{k + 1} has a norm beyond "
                                 f"the floats' range")
        # unit rows: every violation of a row is then its distance (see the module docstring)
        self.halfspaces = (G, h)
        self.row_norm = np.where(norms > 0.0, norms, 1.0)
        return (np.ascontiguousarray(G / self.row_norm[:, :, None]),
                np.ascontiguousarray(h / self.row_norm))

    def _check_nonempty(self):
        """Each stage's set must have a point: each used halfspace row must meet the box
        (exact, row by row), and the rows of a stage that uses two or more must meet it
        together (shown by a point of the set, else decided by an exact LP:
        :func:`_has_common_point`)."""
        K, p = self.h.shape
        used = np.isfinite(self.h)
        if p == 0 or not used.any():
            return
        arg, n = f"{self.name}_halfspaces", self.name
        lowest = -box_support(-self.G, self.lower[:, None, :], self.upper[:, None, :])
        bad = np.argwhere(used & (lowest > self.h + 1e-12 * np.maximum(1.0, np.abs(self.h))))
        if bad.size:
            k, i = bad[0]
            raise DataError(arg, f"row {i} at {n}_{k + 1} does not meet the box "
                                 f"{n}_min <= {n} <= {n}_max")
        multi = np.flatnonzero(used.sum(axis=1) >= 2)
        if not len(multi):
            return
        def missing(ks, z):      # the stages ks whose point z (one a stage) misses a row
            with np.errstate(invalid="ignore"):
                gap = np.where(used[ks], np.einsum("kpd,kd->kp", self.G[ks], z) - self.h[ks],
                               -np.inf)
                return ks[~np.all(gap <= _point_tol(self.h[ks], used[ks], z), axis=1)]

        # the box point nearest the origin shows most stages' sets nonempty, all at once
        ks = missing(multi, np.clip(0.0, self.lower[multi], self.upper[multi]))
        if not len(ks):
            return
        # the others: the projection of that point, exact when the set has a point
        z = _project_stages(self.lower[ks], self.upper[ks], self.G[ks], self.h[ks],
                            np.clip(0.0, self.lower[ks], self.upper[ks]))
        for k in missing(ks, z):      # none found (NaN where the projection met no point)
            rows = used[k]
            if not _has_common_point(self.lower[k], self.upper[k], self.G[k][rows],
                                     self.h[k][rows]):
                rows = ", ".join(map(str, np.flatnonzero(rows)))
                raise DataError(arg, f"rows {rows} at {n}_{k + 1} have no point in common "
                                     f"within the box {n}_min <= {n} <= {n}_max (the set of "
                                     f"{n}_{k + 1} is empty)")

    @property
    def num_halfspaces(self):
        return self.G.shape[1]

    def stated_multipliers(self, nu):
        """The multipliers ``nu`` (stages, p) of the unit rows as those of the rows as given."""
        return nu / self.row_norm if self.num_halfspaces else nu

    def is_unconstrained(self, k):
        """Whether stage ``k`` has no finite bound and no used halfspace."""
        if self._unconstrained is None:
            self._unconstrained = (~np.any(np.isfinite(self.lower), axis=1)
                                   & ~np.any(np.isfinite(self.upper), axis=1)
                                   & ~np.any(np.isfinite(self.h), axis=1))
        return bool(self._unconstrained[k])

    def project(self, k, v):
        """Projection of ``v`` onto stage ``k``'s set: returns ``(z, nu)``."""
        if self.G.shape[1] == 0:
            return _clip(v, self.lower[k], self.upper[k]), np.zeros(0)
        return project_box_halfspaces(v, self.lower[k], self.upper[k], self.G[k], self.h[k])

    def violation(self, k, v):
        """Largest constraint violation of ``v`` at stage ``k`` (0 when inside)."""
        if self.is_unconstrained(k):
            return 0.0
        viol = max(0.0, float(np.max(self.lower[k] - v, initial=0.0)),
                   float(np.max(v - self.upper[k], initial=0.0)))
        if self.G.shape[1]:
            rows = np.isfinite(self.h[k])
            if np.any(rows):
                viol = max(viol, float(np.max(self.G[k][rows] @ v - self.h[k][rows])))
        return viol

    def worst_violation(self, k, v):
        """``(amount, description)`` of the most violated constraint of stage ``k`` by ``v``,
        in the user's terms (``"x_max[2] at x_1: 1.5 > 1"``); ``(0.0, None)`` when inside."""
        n = self.name
        stage = f"{n}_{k + 1}"
        found = (0.0, None)
        for j in range(self.dim):
            if self.lower[k, j] - v[j] > found[0]:
                found = (float(self.lower[k, j] - v[j]),
                         f"{n}_min[{j}] at {stage}: " + _compared(v[j], "<", self.lower[k, j]))
            if v[j] - self.upper[k, j] > found[0]:
                found = (float(v[j] - self.upper[k, j]),
                         f"{n}_max[{j}] at {stage}: " + _compared(v[j], ">", self.upper[k, j]))
        for i in range(self.num_halfspaces):
            if np.isfinite(self.h[k, i]):
                g = float(self.G[k, i] @ v)
                if g - self.h[k, i] > found[0]:      # a distance; shown as the row was given
                    G, h = self.halfspaces
                    found = (g - float(self.h[k, i]), f"{n}_halfspaces row {i} at {stage}: "
                                                      + _compared(float(G[k, i] @ v), ">",
                                                                  h[k, i]))
        return found

    def support_bound(self, k, c, nu, tol):
        """Upper bound on the support function of stage ``k``'s set at ``c``.

        For any ``nu >= 0`` (zero on unused rows),
        ``sigma(c) <= sigma_box(c - G' nu) + h' nu``. Components of ``c - G' nu`` that
        point along an infinite bound must vanish; those within ``tol`` are taken as
        zero (the approximate orthogonality OSQP's certificate also accepts), a larger
        one makes the bound ``+inf``.
        """
        rc = c - self.G[k].T @ nu if self.G.shape[1] else c.copy()
        unbounded = ((rc > 0) & (self.upper[k] == np.inf)) | ((rc < 0) & (self.lower[k] == -np.inf))
        if np.any(np.abs(rc[unbounded]) > tol):
            return np.inf
        rc[unbounded] = 0.0
        value = box_support(rc, self.lower[k], self.upper[k])
        used = nu > 0
        return value + float(self.h[k][used] @ nu[used])


# ---------------------------------------------------------------------------- cones
def project_cone(y, t, c):
    """Euclidean projection of ``(y, t)`` onto ``{(y, t) : ||y|| <= c t}`` (``c > 0``).

    Returns ``(y_proj, t_proj)``. Inside: unchanged; in the polar cone
    ``{c ||y|| <= -t}``: the apex 0; otherwise onto the boundary ray through ``y``:
    ``alpha (c y / ||y||, 1)`` with ``alpha = (c ||y|| + t) / (1 + c^2)``.
    """
    s = float(np.sqrt(y @ y))
    if s <= c * t:
        return y, t
    if c * s <= -t:
        return np.zeros_like(y), 0.0
    alpha = (c * s + t) / (1.0 + c * c)
    return (alpha * c / s) * y, alpha


#: The finite cone coefficients accepted: the projection and the certificate use c^2 and
#: 1 + c^2 (1e160 overflowed: the C engine returned a point off the optimum as solved).
CONE_COEF_RANGE = (1e-150, 1e150)


class ConeSets:
    """Per-stage second-order cones on selected components, one consensus copy.

    Cone ``j`` is ``{v : ||v[I_j]|| <= c_jk v[a_j]}``: ``indices_j = I_j + [a_j]`` lists
    the components, the last one the axis; the coefficient ``c_jk > 0`` may vary by
    stage, ``c_jk = inf`` leaves the cone out at stage ``k``. The cones of one
    :class:`ConeSets` must use disjoint components, so the set is a product of cones
    (components in no cone are free) and its projection is exact and separable.

    The interface is :class:`StageSets`' (``project``, ``violation``,
    ``worst_violation``, ``support_bound``, ``is_unconstrained``): the engines iterate
    on a second consensus copy of the states (inputs) for it, see docs/algorithm.md.

    Parameters
    ----------
    name : str
        ``"x"`` or ``"u"``: error messages name ``x_cones`` / ``u_cones`` and stages
        ``x_1 .. x_N``, ``u_1 .. u_{N-1}``.
    stages, dim : int
    cones : sequence of ``(indices, c)``
        ``indices``: at least two distinct component indices, the last the axis;
        ``c``: a positive scalar or an array of shape (stages,) (``inf``: no cone there).
    """

    def __init__(self, name, stages, dim, cones=()):
        self.name = name
        self.stages = stages
        self.dim = dim
        arg = f"{name}_cones"
        self.indices = []
        coefs = []
        used = {}
        try:
            items = list(cones)
        except TypeError:
            raise DataError(arg, f"must be a sequence of (indices, c) pairs, got "
                                 f"{type(cones).__name__}") from None
        for j, cone in enumerate(items):
            try:
                idx, c = cone
            except (TypeError, ValueError):
                raise DataError(arg, f"cone {j} must be a pair (indices, c), got {cone!r}") \
                    from None
            idx = np.array(idx)
            if idx.ndim != 1 or idx.size < 2 or not np.issubdtype(idx.dtype, np.integer):
                raise DataError(arg, f"cone {j}: indices must be at least two integers "
                                     f"(the last the axis), got {cone[0]!r}")
            if np.any(idx < 0) or np.any(idx >= dim):
                raise DataError(arg, f"cone {j}: indices must lie in 0..{dim - 1}, got "
                                     f"{idx.tolist()}")
            for i in idx.tolist():
                if i in used:
                    raise DataError(arg, f"cone {j} uses component {i}, which cone "
                                         f"{used[i]} uses already (cones must be disjoint)")
                used[i] = j
            cvec = as_stagewise(f"{arg}[{j}] coefficient", np.reshape(c, (-1, 1))
                                if np.ndim(c) == 1 else c, stages, 1, 0.0, allow_inf=True)[:, 0]
            if np.any(~(cvec > 0.0)):
                raise DataError(arg, f"cone {j}: the coefficient c must be positive "
                                     f"(inf: no cone at that stage), got {c!r}")
            finite = cvec[np.isfinite(cvec)]
            if np.any(finite > CONE_COEF_RANGE[1]) or np.any(finite < CONE_COEF_RANGE[0]):
                raise DataError(arg, f"cone {j}: a finite coefficient c must lie in "
                                     f"[{CONE_COEF_RANGE[0]:g}, {CONE_COEF_RANGE[1]:g}] (the "
                                     f"projection squares it; inf: no cone at that stage), "
                                     f"got {c!r}")
            self.indices.append(idx.astype(np.intc))
            coefs.append(cvec)
        self.coef = (np.ascontiguousarray(np.stack(coefs, axis=1)) if coefs
                     else np.zeros((stages, 0)))

    @property
    def num_cones(self):
        return len(self.indices)

    def __bool__(self):
        """Whether there are cones (then ADMM keeps a consensus copy for them)."""
        return self.num_cones > 0

    def is_unconstrained(self, k):
        return not np.any(np.isfinite(self.coef[k]))

    def project(self, k, v):
        """Projection of ``v`` onto stage ``k``'s cones: returns ``(z, nu)`` (``nu`` empty)."""
        return self.project_within(k, v, 0.0), np.zeros(0)

    def check_meets_box(self, sets):
        """Each stage's cones must meet the box of ``sets`` (a :class:`StageSets` of the same
        side): exact, as the box and the disjoint cones are separable; cone j meets it where
        the box's point nearest its axis, ``||clip(0, lo_I, hi_I)||``, is at most ``c`` times
        the box's largest axis value. Raises :class:`DataError` naming the first stage that
        misses (its set is empty, whatever its halfspaces)."""
        name = self.name
        for j, (idx, c) in enumerate(zip(self.indices, self.coef.T)):
            radius = np.linalg.norm(np.clip(0.0, sets.lower[:, idx[:-1]], sets.upper[:, idx[:-1]]),
                                    axis=1)
            top = sets.upper[:, idx[-1]]
            with np.errstate(invalid="ignore"):
                bad = np.flatnonzero(np.isfinite(c) & ~(radius <= c * top
                                                        + 1e-12 * np.maximum(1.0, radius)))
            if len(bad):
                k, a = int(bad[0]), int(idx[-1])
                raise DataError(f"{name}_cones",
                                f"cone {j} at {name}_{k + 1} does not meet the box {name}_min <= "
                                f"{name} <= {name}_max: the box's point nearest its axis has "
                                f"||.|| = {radius[k]:.6g} > {c[k]:.6g} * {name}_max[{a}] = "
                                f"{c[k] * top[k]:.6g} (the set of {name}_{k + 1} is empty)")

    def project_within(self, k, v, depth):
        """Projection of ``v`` onto the points of stage ``k``'s cones at distance >= ``depth``
        from their boundary: each cone's apex moved up its axis by ``depth sqrt(1 + c^2) /
        c`` (``project_within`` of the cone kind in C). An output outside the cones is
        anchored by it (``numpy_engine._interior_anchor``)."""
        z = np.array(v, dtype=np.float64)
        for idx, c in zip(self.indices, self.coef[k]):
            if np.isfinite(c):
                t0 = depth * math.sqrt(1.0 + c * c) / c
                y, t = project_cone(z[idx[:-1]], float(z[idx[-1]]) - t0, float(c))
                z[idx[:-1]] = y
                z[idx[-1]] = t + t0
        return z

    def anchor(self, k, v):
        """A point of stage ``k``'s cones made from ``v``: on each cone's axis ray (its
        other components zeroed, its axis ``max(v_a, 0)``), the free components kept. An
        output outside the cones is shrunk toward it (``numpy_engine.output_slack``)."""
        z = np.array(v, dtype=np.float64)
        for idx, c in zip(self.indices, self.coef[k]):
            if np.isfinite(c):
                z[idx[:-1]] = 0.0
                z[idx[-1]] = max(float(z[idx[-1]]), 0.0)
        return z

    def widest(self, k, v, upper):
        """``v`` with each cone's axis at its box's upper bound ``upper`` (dim,) where that is
        finite: a cone is widest at its largest axis (``cones_widest`` in C). Tried as the
        output's anchor when a cone is narrow beside its box (``||(u_0, u_1)|| <= 0.01 u_2``
        with u_0 >= 0.5: alternating projections crawl there and the output had been left
        outside the cone by 0.5)."""
        z = np.array(v, dtype=np.float64)
        for idx, c in zip(self.indices, self.coef[k]):
            if np.isfinite(c) and np.isfinite(upper[idx[-1]]):
                z[idx[-1]] = upper[idx[-1]]
        return z

    def _gaps(self, k, v):
        for j, (idx, c) in enumerate(zip(self.indices, self.coef[k])):
            if np.isfinite(c):
                s = float(np.linalg.norm(v[idx[:-1]]))
                yield j, s, float(c), float(v[idx[-1]]), s - c * float(v[idx[-1]])

    def violation(self, k, v):
        """Largest ``||v[I_j]|| - c_j v[a_j]`` at stage ``k`` (0 when inside)."""
        viol = 0.0
        for idx, c in zip(self.indices, self.coef[k].tolist()):
            if math.isfinite(c):
                w = v[idx]
                viol = max(viol, math.sqrt(float(w[:-1] @ w[:-1])) - c * float(w[-1]))
        return viol

    def worst_violation(self, k, v):
        """``(amount, description)`` of the most violated cone, like :class:`StageSets`'."""
        found = (0.0, None)
        for j, s, c, t, gap in self._gaps(k, v):
            if gap > found[0]:
                found = (gap, f"{self.name}_cones[{j}] at {self.name}_{k + 1}: "
                              f"||.|| = {s:.6g} > {c:.6g} * {t:.6g}")
        return found

    def support_bound(self, k, d, nu, tol):
        """Support function of stage ``k``'s set at ``d``: 0 when ``d`` is within ``tol`` of
        the polar set (zero on free components, ``c ||d_I|| <= -d_a`` on each cone: at
        distance ``(c ||d_I|| + d_a) / sqrt(1 + c^2)`` from it outside), ``+inf`` otherwise."""
        free = np.ones(self.dim, dtype=bool)
        for idx, c in zip(self.indices, self.coef[k]):
            if np.isfinite(c):
                free[idx] = False
                if (c * float(np.linalg.norm(d[idx[:-1]])) + float(d[idx[-1]])
                        > tol * math.sqrt(1.0 + c * c)):
                    return np.inf
        return 0.0 if not np.any(np.abs(d[free]) > tol) else np.inf
