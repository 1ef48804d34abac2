"""Second-order cone rows of a conic program, read as per-stage cones (``ConeSets``).

A conic program adds to the QP of :func:`tinympc.structure.detect` the rows

    d - C v  in  SOC(dims[0]) x SOC(dims[1]) x ...,   SOC(p) = {(t, y) : ||y|| <= t}

(CVXPY's conic form: ``C``, ``d`` are its ``A``, ``b`` after the Zero and NonNeg rows). Two
steps turn them into the ``x_cones`` / ``u_cones`` of an :class:`~tinympc.MPCProblem`:

1. :class:`Epigraphs` eliminates the epigraph variable a modeling tool puts on a norm
   (CVXPY writes ``norm(y) <= e`` as ``SOC(t, y)`` and ``t <= e``): a zero-cost variable
   that is the whole axis row of one cone (``gamma t``, ``gamma > 0``), appears in exactly
   one inequality row (``beta t + g'v <= h``, ``beta > 0``) and nowhere else is replaced by
   that row's bound, ``gamma (h - g'v) / beta``, exactly.
2. :class:`StageCones` reads every cone, after the chain of stages is known, as
   ``||v_I|| <= c v_a`` on one stage's states or inputs: its axis row a positive multiple
   ``alpha`` of one component ``a``, its other rows each one other component of the same
   stage with the same ``|s|`` (``c = alpha / |s|``), no offsets. Cones with the same
   components at several stages form one ``ConeSets`` cone with per-stage coefficients
   (``inf`` where a stage has none). Whatever does not fit raises
   :class:`~tinympc.NotMPCStructuredError` with the rules of docs/detection.md:
   ``cone-variable``, ``cone-coupling``, ``cone-affine``, ``cone-form``, ``cone-overlap``.

Duals come back in the same convention as the QP's (``P v + q + A'y + G'z + C'w = 0``,
``w`` in the cones): a row with coefficient ``C_rj`` on component ``j`` gets
``w_r = cone_dual_j / C_rj`` from the solution's ``x_cone_dual`` / ``u_cone_dual``.
"""

import numpy as np
import scipy.sparse as sp

from ..errors import DataError, NotMPCStructuredError

#: relative tolerance for "the same |s|" on a cone's rows
SCALE_TOL = 1e-12


class SOCRows:
    """Validated cone rows ``d - C v in SOC(dims)`` of a problem with ``nv`` variables."""

    def __init__(self, C, d, dims, nv):
        self.dims = np.asarray(dims, dtype=np.int64).reshape(-1)
        self.C = sp.csr_matrix(C, dtype=np.float64) if C is not None else sp.csr_matrix((0, nv))
        self.C.sum_duplicates()
        self.C.eliminate_zeros()
        self.C.sort_indices()
        if self.C.shape[1] != nv:
            raise DataError("soc", f"C has {self.C.shape[1]} columns, expected {nv}")
        if np.any(self.dims < 1) or int(self.dims.sum()) != self.C.shape[0]:
            raise DataError("soc", f"cone dimensions {self.dims.tolist()} do not add up to the "
                                   f"{self.C.shape[0]} rows of C")
        if not np.all(np.isfinite(self.C.data)):
            raise DataError("soc", "C contains NaN or inf")
        self.starts = np.concatenate([[0], np.cumsum(self.dims)[:-1]]).astype(np.int64)
        self.set_offsets(d)

    def set_offsets(self, d):
        d = np.zeros(self.C.shape[0]) if d is None else np.asarray(d, dtype=np.float64)
        if d.shape != (self.C.shape[0],) or not np.all(np.isfinite(d)):
            raise DataError("soc", f"d must be {self.C.shape[0]} finite numbers")
        self.d = d.reshape(-1)

    def with_matrix(self, C, d):
        out = SOCRows.__new__(SOCRows)
        out.dims, out.starts, out.C, out.d = self.dims, self.starts, sp.csr_matrix(C), d
        return out

    def cone_of_rows(self):
        return np.repeat(np.arange(len(self.dims)), self.dims)

    def violation(self, v):
        """Largest violation ``||y|| - t`` of any cone at ``v`` (0 when all hold)."""
        s = self.d - self.C @ v
        worst = 0.0
        for a, p in zip(self.starts, self.dims):
            worst = max(worst, float(np.linalg.norm(s[a + 1:a + p]) - s[a]))
        return worst


class Epigraphs:
    """Norm epigraph variables eliminated exactly (see the module docstring, step 1).

    ``keep`` are the variables left, ``keep_rows`` the inequality rows left; the reduced cone
    rows are ``C + M G`` (on ``keep``), ``d + M h``, with ``M[r, i] = gamma / beta`` pairing
    axis row ``r`` with the inequality row ``i`` that bounds its variable.
    """

    def __init__(self, qp, soc):
        nv = qp.nv
        Cc, Gc, Ec, Pc = soc.C.tocsc(), qp.csc("G"), qp.csc("A"), qp.csc("P")
        n_soc, n_g, n_p, n_e = (np.diff(M.indptr) for M in (Cc, Gc, Pc, Ec))
        row_nnz = np.diff(soc.C.indptr)
        axis = np.zeros(soc.C.shape[0], dtype=bool)
        axis[soc.starts] = True
        cand = np.flatnonzero((n_soc == 1) & (n_g == 1) & (n_p == 0) & (n_e == 0)
                              & (qp.q == 0) & ~np.isfinite(qp.lb) & ~np.isfinite(qp.ub))
        r = Cc.indices[Cc.indptr[cand]]
        gamma = -Cc.data[Cc.indptr[cand]]
        i = Gc.indices[Gc.indptr[cand]]
        beta = Gc.data[Gc.indptr[cand]]
        ok = axis[r] & (row_nnz[r] == 1) & (gamma > 0) & (beta > 0)
        # one variable per inequality row (a row bounding two such variables stays)
        ok &= np.bincount(i[ok], minlength=qp.G.shape[0])[i] == 1 if np.any(ok) else ok
        self.vars, self.axis_rows, self.g_rows = cand[ok], r[ok], i[ok]
        self.beta = beta[ok]
        self.M = sp.csr_matrix((gamma[ok] / beta[ok], (r[ok], i[ok])),
                               shape=(soc.C.shape[0], qp.G.shape[0]))
        self.keep = np.setdiff1d(np.arange(nv), self.vars)
        self.keep_rows = np.setdiff1d(np.arange(qp.G.shape[0]), self.g_rows)
        self.C_r = sp.csr_matrix((soc.C + self.M @ qp.G)[:, self.keep])
        self.P_r = sp.csr_matrix(qp.P[self.keep][:, self.keep])
        self.A_r = sp.csr_matrix(qp.A[:, self.keep])
        self.G_r = sp.csr_matrix(qp.G[self.keep_rows][:, self.keep])

    def __len__(self):
        return len(self.vars)

    def vectors(self, qp, soc):
        """The reduced QP's ``(q, h, b, lb, ub)`` and the reduced cone offsets."""
        k, kr = self.keep, self.keep_rows
        cost = np.flatnonzero(qp.q[self.vars] != 0.0)
        if len(cost):
            v = int(self.vars[cost[0]])
            template = ("variable {variable}, eliminated as the bound of a norm, has a linear "
                        "cost now")
            raise NotMPCStructuredError("auxiliary-variable", template.format(variable=v),
                                        np.array([v]), template)
        d = soc.d + self.M @ qp.h
        return (qp.q[k], qp.h[kr], qp.b, qp.lb[k], qp.ub[k]), d

    def reduce(self, qp, soc):
        """The reduced QP (a :class:`QPData`) and its cone rows."""
        from .qpdata import QPData
        (q, h, b, lb, ub), d = self.vectors(qp, soc)
        if not np.all(np.isfinite(d)):
            raise NotMPCStructuredError("cone-affine", "a norm is bounded by an inequality row "
                                                       "with an infinite right-hand side")
        return (QPData(self.P_r, q, self.G_r, h, self.A_r, b, lb, ub),
                soc.with_matrix(self.C_r, d))

    def lift(self, qp, v_r, y, z_r, zb_r, w):
        """Primal and duals of the QP as given from the reduced ones (``w``: cone duals)."""
        v = np.zeros(qp.nv)
        v[self.keep] = v_r
        # the eliminated variable at its bound (t = (h - g'v) / beta): the row is tight
        v[self.vars] = (qp.h[self.g_rows] - qp.G[self.g_rows] @ v) / self.beta
        z = np.zeros(qp.G.shape[0])
        z[self.keep_rows] = z_r
        z += self.M.T @ w
        z_box = np.zeros(qp.nv)
        z_box[self.keep] = zb_r
        return v, y, z, z_box


def _fail(rule, message):
    raise NotMPCStructuredError(rule, message)


_NAMES = {0: "x", 1: "u"}


def _stage_maps(nv, x_index, u_index):
    """Kind (0 state, 1 input, -1 none), stage and position of every variable."""
    N, n = x_index.shape
    K, m = u_index.shape
    kind, stage, pos = (np.full(nv, -1) for _ in range(3))
    valid = x_index >= 0
    kind[x_index[valid]] = 0
    stage[x_index[valid]] = np.repeat(np.arange(N), n).reshape(N, n)[valid]
    pos[x_index[valid]] = np.tile(np.arange(n), (N, 1))[valid]
    kind[u_index.ravel()] = 1
    stage[u_index.ravel()] = np.repeat(np.arange(K), m)
    pos[u_index.ravel()] = np.tile(np.arange(m), K)
    return kind, stage, pos


class StageCones:
    """The cone rows of a QP whose stages are known, as ``x_cones`` / ``u_cones``.

    ``x_index`` (N, n; -1 for a virtual x_1), ``u_index`` (N-1, m): the QP variable of each
    state and input (in the numbering of ``soc.C``'s columns).
    """

    def __init__(self, soc, x_index, u_index):
        self.soc = soc
        C = soc.C
        kind, stage, pos = _stage_maps(C.shape[1], x_index, u_index)
        nnz = np.diff(C.indptr)
        self.used = nnz == 1                       # rows with one variable (others are 0)
        rows = np.flatnonzero(nnz >= 1)
        col = np.full(C.shape[0], -1)
        col[rows] = C.indices[C.indptr[rows]]
        self.row_coef = np.zeros(C.shape[0])
        self.row_coef[rows] = C.data[C.indptr[rows]]
        self.row_var = col
        self.row_kind, self.row_stage, self.row_pos = (np.where(col >= 0, a[col], -1)
                                                       for a in (kind, stage, pos))
        cone = soc.cone_of_rows()
        multi = np.flatnonzero(nnz >= 2)
        if len(multi):
            r, j = int(multi[0]), int(cone[multi[0]])
            _fail("cone-affine", f"cone {j}: row {r - soc.starts[j]} combines {int(nnz[r])} "
                                 "variables (a cone argument must select single states or "
                                 "inputs)")
        found = {}            # (kind, I, a) -> {stage: c}
        for j in range(len(soc.dims)):
            key, s, c = self._read(j)
            per_stage = found.setdefault(key, {})
            if s in per_stage:
                _fail("cone-overlap", f"two cones on the same components of "
                                      f"{_NAMES[key[0]]}_{s + 1}")
            per_stage[s] = c
        stages = {0: x_index.shape[0], 1: u_index.shape[0]}
        self.x_cones, self.u_cones = (self._cone_sets(found, k, stages[k]) for k in (0, 1))
        self.x1_rows = (self.used & (self.row_kind == 0) & (self.row_stage == 0)
                        & bool((x_index[0] >= 0).all()))
        self.check(soc.d)

    def _read(self, j):
        """Cone ``j`` as ``((kind, sorted I, a), stage, c)``, or the rule it breaks."""
        a0, p = int(self.soc.starts[j]), int(self.soc.dims[j])
        rows = np.arange(a0, a0 + p)[self.used[a0:a0 + p]]
        stray = rows[self.row_kind[rows] < 0]
        if len(stray):
            v = int(self.row_var[stray[0]])
            template = (f"cone {j} uses variable {{variable}}, which is no state or input "
                        "of a stage (nor the bound of a norm that can be eliminated: a "
                        "zero-cost variable in one inequality row)")
            raise NotMPCStructuredError("cone-variable", template.format(variable=v),
                                        np.array([v]), template)
        if not self.used[a0] or -self.row_coef[a0] <= 0:
            _fail("cone-form", f"cone {j}: its axis (first) row must be a positive multiple "
                               "of one state or input")
        groups = sorted({(int(self.row_kind[r]), int(self.row_stage[r])) for r in rows})
        if len(groups) > 1:
            (k1, s1), (k2, s2) = groups[:2]
            what = "two stages" if s1 != s2 else "states with inputs"
            _fail("cone-coupling", f"cone {j} couples {what} ({_NAMES[k1]}_{s1 + 1} with "
                                   f"{_NAMES[k2]}_{s2 + 1}): a cone must be on one stage's "
                                   "states or one stage's inputs")
        (k, s), where = groups[0], f"cone {j} on {_NAMES[groups[0][0]]}_{groups[0][1] + 1}"
        comps, axis = self.row_pos[rows[1:]].tolist(), int(self.row_pos[a0])
        if not comps:
            _fail("cone-form", f"{where} has no components besides its axis (a sign "
                               "constraint, not a cone)")
        if len(set(comps)) < len(comps) or axis in comps:
            _fail("cone-form", f"{where} uses a component twice")
        scales = np.abs(self.row_coef[rows[1:]])
        if np.ptp(scales) > SCALE_TOL * scales.max():
            _fail("cone-form", f"{where} scales its components differently (|s| from "
                               f"{scales.min():.6g} to {scales.max():.6g}): only "
                               "||v_I|| <= c v_a fits")
        return (k, tuple(sorted(comps)), axis), s, -self.row_coef[a0] / float(scales.max())

    @staticmethod
    def _cone_sets(found, k, stages):
        """The ``(indices, c)`` of one side's cones (disjoint components, or the rule)."""
        cones, owner = [], {}
        for key in (key for key in found if key[0] == k):
            indices = list(key[1]) + [key[2]]
            for i in indices:
                if i in owner:
                    _fail("cone-overlap", f"two cones on {_NAMES[k]} share component {i} "
                                          f"(cones {owner[i]} and {indices}): ConeSets "
                                          "needs disjoint components")
                owner[i] = indices
            c = np.full(stages, np.inf)
            for s, val in found[key].items():
                c[s] = val
            cones.append((indices, c))
        return cones

    def check(self, d):
        """The cones' offsets must be zero (``cone-affine`` otherwise); stores them."""
        bad = np.flatnonzero(d != 0.0)
        if len(bad):
            j = int(self.soc.cone_of_rows()[bad[0]])
            _fail("cone-affine", f"cone {j} has a constant term ({d[bad[0]]:.6g} in row "
                                 f"{int(bad[0] - self.soc.starts[j])}): only cones on states "
                                 "or inputs themselves, ||v_I|| <= c v_a, fit")
        self.soc.d = d

    def sets(self):
        """``x_cones`` and ``u_cones`` for :class:`~tinympc.MPCProblem`."""
        return dict(x_cones=self.x_cones, u_cones=self.u_cones)

    def duals(self, sol):
        """The cone rows' duals ``w`` (``P v + q + ... + C'w = 0``) from a solution."""
        w = np.zeros(self.soc.C.shape[0])
        for k, dual in ((0, sol.x_cone_dual), (1, sol.u_cone_dual)):
            sel = self.used & (self.row_kind == k) & ~self.x1_rows
            if dual is not None and sel.any():
                w[sel] = dual[self.row_stage[sel], self.row_pos[sel]] / self.row_coef[sel]
        return w
