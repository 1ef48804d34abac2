"""Auxiliary variables added by modeling tools, eliminated exactly before detection.

Two reductions, each an exact transformation of the QP whose solution and duals are lifted
back (see docs/detection.md, rule ``auxiliary-variable``):

* :class:`Substitution` - a variable ``t`` that appears in exactly one equality row
  ``a_t t + a'v = b_r`` (with exactly one other variable, or with others that all appear in
  equality rows free of such variables) is *defined* by it: ``t = (b_r - a'v) / a_t`` is substituted
  into the cost, the inequality rows and its own bounds (which become inequality rows). This
  covers ``t == x_k - r`` with the cost on ``t`` (CVXPY's canonicalization of
  ``sum_squares``) and zero-cost outputs ``y = C x_k`` with bounds.
* :class:`FourierMotzkin` - a zero-cost variable ``t`` that appears in no equality row and
  is bounded on one side by a single row or bound (``-t <= u_i <= t, t <= 1``) is eliminated
  by pairing that bound with each bound on the other side: the number of rows does not grow.

Every transformation is linear in the QP's vectors, so a new ``b``/``h``/``lb``/``ub``/``q``
is carried through without redoing it.

The candidates of :class:`Substitution` are not all auxiliaries: an input whose column of B
has a single nonzero appears in one equality row too (its dynamics row). :func:`reductions`
lists the reductions to try, restricted by what detection learned (the variables it could
assign to no stage) or by classes of candidates; the caller keeps the first one detection
reads.
"""

import itertools

import numpy as np
import scipy.sparse as sp

from ..errors import NotMPCStructuredError
from .chain import gather
from .qpdata import QPData


def _rows_with(M_csc, j):
    return M_csc.indices[M_csc.indptr[j]:M_csc.indptr[j + 1]]


def _allowed(nv, only):
    """Mask of the variables that may be eliminated (all when ``only`` is None)."""
    mask = np.ones(nv, dtype=bool)
    if only is not None:
        mask[:] = False
        mask[np.asarray(only, dtype=np.int64)] = True
    return mask


def _submatrix(M, rows, pos):
    """``M[rows][:, cols]`` of a canonical CSR ``M`` for the sorted columns ``cols`` that
    ``pos`` numbers (``pos[cols] = 0, 1, ...``, -1 elsewhere): a canonical CSR, read off
    ``M``'s arrays."""
    cols, vals, owner = gather(M, rows)
    new = pos[cols]
    kept = new >= 0
    indptr = np.zeros(len(rows) + 1, dtype=np.int64)
    np.cumsum(np.bincount(owner[kept], minlength=len(rows)), out=indptr[1:])
    return sp.csr_matrix((vals[kept], new[kept], indptr),
                         shape=(len(rows), int(np.count_nonzero(pos >= 0))))


def _single_rows(Ec, cols):
    """The one row of each column of ``cols`` (columns with exactly one entry) and the
    entry's value."""
    at = Ec.indptr[cols]
    return Ec.indices[at], Ec.data[at]


def _defined(qp, allowed):
    """The equality-defined auxiliaries among the ``allowed`` variables: ``(variables, their
    defining rows, their coefficients in them)``.

    A candidate appears in a single equality row, with at least one other variable. A row
    with exactly one candidate defines it, when the candidate is a copy of one variable
    (``t = c w + d``: CVXPY's sum_squares/quad_form argument) or a combination of variables
    that all appear in equality rows free of candidates (this keeps the terminal states
    x_N, defined by the last dynamics rows, out of it).
    """
    E, Ec = qp.A, qp.csc("A")
    nv, me = qp.nv, E.shape[0]
    rnnz = np.diff(E.indptr)
    single = np.flatnonzero((np.diff(Ec.indptr) == 1) & allowed)
    rows, vals = _single_rows(Ec, single)
    is_cand = rnnz[rows] >= 2
    cand, rows, vals = single[is_cand], rows[is_cand], vals[is_cand]
    cands_in_row = np.bincount(rows, minlength=me)
    clean_rows = cands_in_row == 0
    in_clean = np.zeros(nv, dtype=bool)
    if np.any(clean_rows):
        in_clean[gather(E, np.flatnonzero(clean_rows))[0]] = True
    entry_row = np.repeat(np.arange(me), rnnz)
    # entries of each row outside the clean rows' variables (the candidate itself is one)
    unclean_in_row = np.bincount(entry_row, weights=~in_clean[E.indices], minlength=me)
    ok = (cands_in_row[rows] == 1) & ((rnnz[rows] == 2) | (unclean_in_row[rows] == 1))
    # A row of three or more entries like an accepted one (the same key) defines its one
    # candidate too: the last t = u_N-1 - u_N-2 of CVXPY's input-rate cost, whose u_N-1 is
    # only in the terminal dynamics rows (unclean, as x_N's rows are, which are unlike them)
    pending = np.flatnonzero((cands_in_row[rows] == 1) & ~ok & (rnnz[rows] >= 3))
    if len(pending) and np.any(ok & (rnnz[rows] >= 3)):
        keys = _row_keys(E, rows, vals)
        accepted = {keys[i] for i in np.flatnonzero(ok)}
        ok[[i for i in pending.tolist() if keys[i] in accepted]] = True
    return cand[ok].tolist(), rows[ok].tolist(), vals[ok].tolist()


def _row_keys(E, rows, vals):
    """A key per row of ``rows``: its number of entries and their magnitudes relative to
    ``vals`` (one per row: a candidate's coefficient in its defining row, or the row's
    largest entry, :func:`_row_patterns`), sorted and rounded. Rows of one time-invariant
    pattern (the inputs' copies in a dynamics row, ``x_k - r``, ``y_k = C x_k``) share a
    key."""
    rnnz = np.diff(E.indptr)[rows]
    _, values, owner = gather(E, rows)
    d = np.abs(values / vals[owner])
    d = np.round(d[np.lexsort((d, owner))], 9).tolist()
    ends = np.cumsum(rnnz).tolist()
    return [(size, tuple(d[end - size:end])) for size, end in zip(rnnz.tolist(), ends)]


class Substitution:
    """Substitute equality-defined auxiliary variables out of the QP.

    ``only`` (optional) restricts the candidates to these variables; ``exclude`` (optional)
    removes these from them (they are known to be stage variables).
    """

    def __init__(self, qp, only=None, exclude=None):
        E = qp.A
        nv, me = qp.nv, E.shape[0]
        # ``only`` and ``exclude`` say which variables are known not to be auxiliaries (stage
        # variables): they are not candidates, and their rows do not block others
        allowed = _allowed(nv, only)
        if exclude is not None:
            allowed[np.asarray(exclude, dtype=np.int64)] = False
        elim, def_row, coef = _defined(qp, allowed)
        self.elim = np.array(elim, dtype=np.int64)
        self.found = len(elim) > 0
        if not self.found:
            return
        self.def_row = np.array(def_row, dtype=np.int64)
        self.coef = np.array(coef)
        keep = np.setdiff1d(np.arange(nv), self.elim)
        self.keep, self.nv = keep, nv
        pos = np.full(nv, -1)
        pos[keep] = np.arange(len(keep))
        # v = T v_r + S b, S b = b[def_row] / coef at the eliminated variables (_offsets)
        col, val, row = gather(E, self.def_row)     # row i: the definition of elim[i]
        other = col != self.elim[row]
        t, c = self.elim[row[other]], col[other]
        vals = -val[other] / self.coef[row[other]]
        self.T = sp.csr_matrix((np.concatenate([np.ones(len(keep)), vals]),
                                (np.concatenate([keep, t]),
                                 np.concatenate([np.arange(len(keep)), pos[c]]))),
                               shape=(nv, len(keep)))
        self.keep_eq = np.setdiff1d(np.arange(me), self.def_row)
        self.b_source = self.keep_eq      # the reduced QP's b is b[b_source]
        self.ub_rows = self.elim[np.isfinite(qp.ub[self.elim])]
        self.lb_rows = self.elim[np.isfinite(qp.lb[self.elim])]
        self.mi = qp.G.shape[0]
        self._TT = sp.csr_matrix(self.T.T)
        # T'PT as two CSR products (T'P with its indices sorted, then by T): every entry is
        # the same sum in the same order as in the product of the CSC T.T (terms by
        # ascending index), without converting P, T and the result
        TtP = self._TT @ qp.P
        TtP.sort_indices()
        self.P_r = sp.csr_matrix(TtP @ self.T)
        self.A_r = _submatrix(E, self.keep_eq, pos)
        Gb = [qp.G @ self.T]
        if len(self.ub_rows):
            Gb.append(self.T[self.ub_rows])
        if len(self.lb_rows):
            Gb.append(-self.T[self.lb_rows])
        self.G_r = sp.csr_matrix(sp.vstack(Gb)) if Gb else sp.csr_matrix((0, len(keep)))
        # for the re-solves (the matrices stay): S b is nonzero only at the eliminated
        # variables, so only the columns (and rows) of P and G at them are needed
        self._P_cols, self._G_cols = (sp.csr_matrix(M[:, self.elim]) for M in (qp.P, qp.G))
        self._P_rows = sp.csr_matrix(qp.P[self.elim])
        self._GT_cols = sp.csr_matrix(self._G_cols.T)

    def _offsets(self, b):
        """``S b`` at the eliminated variables (zero elsewhere)."""
        return b[self.def_row] / self.coef

    def vectors(self, qp):
        s_e = self._offsets(qp.b)
        q_r = self._TT @ (qp.q + self._P_cols @ s_e)
        s = np.zeros(self.nv)
        s[self.elim] = s_e
        h_r = np.concatenate([qp.h - self._G_cols @ s_e, qp.ub[self.ub_rows] - s[self.ub_rows],
                              -qp.lb[self.lb_rows] + s[self.lb_rows]])
        return q_r, h_r, qp.b[self.keep_eq], qp.lb[self.keep], qp.ub[self.keep]

    def reduce(self, qp):
        q, h, b, lb, ub = self.vectors(qp)
        return QPData(self.P_r, q, self.G_r, h, self.A_r, b, lb, ub)

    def lift(self, qp, v_r, y_r, z_r, zb_r):
        v = self.T @ v_r
        v[self.elim] += self._offsets(qp.b)
        z = z_r[:self.mi].copy()
        z_box = np.zeros(self.nv)
        z_box[self.keep] = zb_r
        k = self.mi
        z_box[self.ub_rows] += z_r[k:k + len(self.ub_rows)]
        k += len(self.ub_rows)
        z_box[self.lb_rows] -= z_r[k:k + len(self.lb_rows)]
        y = np.zeros(qp.A.shape[0])
        y[self.keep_eq] = y_r
        # stationarity in t: (P v + q)_t + a_t y_r + (G'z)_t + z_box_t = 0
        g = self._P_rows @ v + qp.q[self.elim] + self._GT_cols @ z + z_box[self.elim]
        y[self.def_row] = -g / self.coef
        return v, y, z, z_box


def _epigraph_plans(qp, Gc, cand):
    """The candidates (zero-cost, in no equality row) bounded on one side by a single row
    or bound: ``(variables, plans)``, a plan ``(t, side, single source, other sources)``
    with sources ``("g", row, a) | ("ub", t, +1) | ("lb", t, -1)``."""
    G = qp.G
    active_row = np.isfinite(qp.h)
    # a row may carry only one eliminated variable: a candidate sharing a row with one
    # taken before waits for the next round (a chain t_i <= s <= 1: CVXPY's max(abs(u)))
    taken = np.zeros(G.shape[0], dtype=bool)
    elim, plans = [], []
    for t in np.flatnonzero(cand):
        all_rows = _rows_with(Gc, t)
        if np.any(taken[all_rows]):
            continue
        rows = all_rows[active_row[all_rows]]
        a = np.array([G[r, t] for r in rows])
        up = [("g", int(r), float(x)) for r, x in zip(rows, a) if x > 0]
        lo = [("g", int(r), float(x)) for r, x in zip(rows, a) if x < 0]
        if np.isfinite(qp.ub[t]):
            up.append(("ub", int(t), 1.0))
        if np.isfinite(qp.lb[t]):
            lo.append(("lb", int(t), -1.0))
        if len(up) <= 1:
            plans.append((int(t), "up", up, lo))
        elif len(lo) <= 1:
            plans.append((int(t), "lo", lo, up))
        else:
            continue
        taken[all_rows] = True
        elim.append(int(t))
    return elim, plans


class FourierMotzkin:
    """Eliminate zero-cost variables bounded by a single row on one side (epigraph variables).

    ``only`` (optional) restricts the candidates to these variables.
    """

    def __init__(self, qp, only=None):
        G, Gc = qp.G, qp.csc("G")
        nv, mi = qp.nv, G.shape[0]
        Pc = qp.csc("P")
        in_eq = np.zeros(nv, dtype=bool)
        if qp.A.nnz:
            in_eq[np.unique(qp.A.indices)] = True
        pnnz = np.diff(Pc.indptr)
        cand = ((~in_eq) & (pnnz == 0) & (qp.q == 0.0) & (np.diff(Gc.indptr) > 0)
                & _allowed(nv, only))
        self.mi, self.nv = mi, nv
        self.b_source = None              # the reduced QP's b is b itself
        elim, plans = _epigraph_plans(qp, Gc, cand)
        self.found = len(elim) > 0
        if not self.found:
            return
        self.elim = np.array(elim, dtype=np.int64)
        self.plans = plans
        keep = np.setdiff1d(np.arange(nv), self.elim)
        self.keep = keep
        touched = np.zeros(mi, dtype=bool)
        for t in self.elim:
            touched[_rows_with(Gc, t)] = True
        self.keep_rows = np.flatnonzero(~touched)
        Gk = G[:, keep]
        new_rows, self.pairs = [], []     # pairs: (single source, other source) per new row
        for t, side, single, others in plans:
            if not single:
                continue
            s = single[0]
            for o in others:
                row = sp.csr_matrix((1, len(keep)))
                for src in (s, o):
                    if src[0] == "g":
                        row = row + Gk[src[1]] / abs(src[2])
                new_rows.append(row)
                self.pairs.append((s, o))
        blocks = [Gk[self.keep_rows]] + new_rows
        self.G_r = sp.csr_matrix(sp.vstack(blocks)) if blocks else sp.csr_matrix((0, len(keep)))
        self.P_r = sp.csr_matrix(qp.P[keep][:, keep])
        self.A_r = sp.csr_matrix(qp.A[:, keep])

    def _prepare(self, qp):
        """Index arrays for the per-call vectors and the lift (built once)."""
        kinds = {"g": 0, "ub": 1, "lb": 2}

        def arrays(srcs):
            k = np.array([kinds[x[0]] for x in srcs], dtype=np.int64)
            i = np.array([x[1] for x in srcs], dtype=np.int64)
            a = np.array([abs(x[2]) for x in srcs])
            return k, i, a

        self._ps = arrays([p[0] for p in self.pairs])
        self._po = arrays([p[1] for p in self.pairs])
        # plan id of each new row; single sources and their bound rows
        plan_of_row, singles, single_plans = [], [], []
        for j, (t, side, single, others) in enumerate(self.plans):
            if single:
                singles.append(single[0])
                single_plans.append(j)
                plan_of_row += [len(singles) - 1] * len(others)
        self._row_single = np.array(plan_of_row, dtype=np.int64)
        self._single = arrays(singles)
        self._single_t = np.array([self.plans[j][0] for j in single_plans], dtype=np.int64)
        self._single_sign = np.array([self.plans[j][2][0][2] for j in single_plans])
        g = self._single[0] == 0
        Gs = qp.G[self._single[1][g]].tolil() if np.any(g) else sp.lil_matrix((0, self.nv))
        if np.any(g):
            Gs[:, self._single_t[g]] = 0.0
        self._Gs = sp.csr_matrix(Gs)
        self._free_plans = [p for p in self.plans if not p[2]]

    @staticmethod
    def _values(qp, arrs):
        """Right-hand side of each source scaled to |coefficient of t| = 1."""
        k, i, a = arrs
        out = np.empty(len(k))
        g, u, l_ = k == 0, k == 1, k == 2
        out[g] = qp.h[i[g]] / a[g]
        out[u] = qp.ub[i[u]]
        out[l_] = -qp.lb[i[l_]]
        return out

    def vectors(self, qp):
        if not hasattr(self, "_ps"):
            self._prepare(qp)
        bad = self.elim[qp.q[self.elim] != 0.0]
        if len(bad):
            raise NotMPCStructuredError("auxiliary-variable",
                                        f"variable {int(bad[0])} was eliminated as a zero-cost "
                                        "epigraph variable but now has a linear cost")
        h_new = self._values(qp, self._ps) + self._values(qp, self._po)
        h_r = np.concatenate([qp.h[self.keep_rows], h_new])
        return qp.q[self.keep], h_r, qp.b, qp.lb[self.keep], qp.ub[self.keep]

    def reduce(self, qp):
        q, h, b, lb, ub = self.vectors(qp)
        return QPData(self.P_r, q, self.G_r, h, self.A_r, b, lb, ub)

    def _bound(self, qp, v, src):
        """Value of the bound on t given by ``src`` at the other variables ``v``."""
        kind, idx, a = src
        if kind == "ub":
            return qp.ub[idx]
        if kind == "lb":
            return qp.lb[idx]
        row = qp.G[idx]
        rest = float(sum(val * v[c] for c, val in zip(row.indices, row.data)
                         if c not in set(self.elim.tolist())))
        return (qp.h[idx] - rest) / a

    def lift(self, qp, v_r, y_r, z_r, zb_r):
        if not hasattr(self, "_ps"):
            self._prepare(qp)
        v = np.zeros(self.nv)
        v[self.keep] = v_r
        z = np.zeros(self.mi)
        nk = len(self.keep_rows)
        z[self.keep_rows] = z_r[:nk]
        zeta = z_r[nk:]
        z_box = np.zeros(self.nv)
        z_box[self.keep] = zb_r
        # t at its single bound: (h - G_rest v) / a for rows, ub / lb for bounds
        kind, idx, a = self._single
        val = np.empty(len(kind))
        g = kind == 0
        val[g] = (qp.h[idx[g]] - self._Gs @ v) / self._single_sign[g]
        val[kind == 1] = qp.ub[idx[kind == 1]]
        val[kind == 2] = qp.lb[idx[kind == 2]]
        v[self._single_t] = val
        # duals: each combined row's dual goes to both of its sources
        self._scatter(z, z_box, self._po, zeta)
        total = np.zeros(len(kind))
        np.add.at(total, self._row_single, zeta)
        self._scatter(z, z_box, self._single, total)
        for t, side, single, others in self._free_plans:
            vals = [self._bound(qp, v, o) for o in others]
            v[t] = (max(vals) if side == "up" else min(vals)) if vals else 0.0
        return v, y_r.copy(), z, z_box

    @staticmethod
    def _scatter(z, z_box, arrs, dual):
        """Dual of combined rows to a source (scaled to |coefficient of t| = 1)."""
        k, i, a = arrs
        g, u, l_ = k == 0, k == 1, k == 2
        np.add.at(z, i[g], dual[g] / a[g])
        np.add.at(z_box, i[u], dual[u])
        np.add.at(z_box, i[l_], -dual[l_])


#: Rounds of :class:`FourierMotzkin` (each eliminates one layer of a chain of epigraph
#: variables, e.g. ``|u_i| <= t_i <= s <= 1``).
_MAX_FM_ROUNDS = 4


class Reduction:
    """The auxiliary-variable reductions that apply to a QP, chained.

    Parameters
    ----------
    qp : QPData
    only : array of int, optional
        The only variables that may be eliminated (QP numbering). Detection on the QP as
        given passes the variables it could assign to no stage: the others are states and
        inputs.
    not_substituted : array of int, optional
        Variables :class:`Substitution` must not take (they stay, as stage variables).

    Notes
    -----
    An input whose column of B has a single nonzero appears in one equality row, its
    dynamics row, exactly as an equality-defined auxiliary does; substituting it out
    consumes that row and breaks the chain of dynamics blocks. Structure alone cannot tell
    the two apart, so the caller tries several reductions (see :func:`reductions`) and keeps
    the first reduced QP that detection reads; each one is an exact transformation, so
    whichever is accepted gives the QP's own solution.
    """

    def __init__(self, qp, only=None, not_substituted=None):
        self.steps = []
        self._qps = []          # the QP after each step (matrices fixed, vectors updated)
        cur = qp
        remaining = None if only is None else np.asarray(only, dtype=np.int64)
        steps = [(Substitution, {"exclude": not_substituted})]
        steps += [(FourierMotzkin, {})] * _MAX_FM_ROUNDS
        for cls, kw in steps:
            step = cls(cur, only=remaining, **kw)
            if not step.found and cls is FourierMotzkin:
                break
            if step.found:
                self.steps.append(step)
                cur = step.reduce(cur)
                self._qps.append(cur)
                if remaining is not None:
                    # the allowed variables that are left, in the reduced QP's numbering
                    pos = np.full(step.nv, -1)
                    pos[step.keep] = np.arange(len(step.keep))
                    remaining = pos[remaining]
                    remaining = remaining[remaining >= 0]
        self.found = bool(self.steps)
        self.reduced = cur
        self._chain = None
        self.keep = np.arange(qp.nv)
        for step in self.steps:
            self.keep = self.keep[step.keep]

    def update(self, qp, store=True):
        """Reduced QP vectors for the original QP's current vectors (chained).

        Returns the reduced QP with them (``store``), or only the reduced vectors ``(q, h,
        b, lb, ub)`` without storing them there (the caller compares them with the ones it
        holds: a new x0 alone needs no new stage data)."""
        cur, chain = qp, [qp]
        last = len(self.steps) - 1
        for i, (step, nxt) in enumerate(zip(self.steps, self._qps)):
            vectors = step.vectors(cur)
            if i == last and not store:
                chain.append(nxt)
                self._chain = chain
                return vectors
            nxt.set_vectors(*vectors)
            chain.append(nxt)
            cur = nxt
        self._chain = chain
        return self.reduced

    def source_rows(self, rows):
        """The rows of the original QP's ``b`` that the reduced QP's rows ``rows`` of ``b``
        are: every step takes ``b`` as it is or a subset of its rows (``b_source``), and no
        other reduced vector depends on those rows."""
        rows = np.asarray(rows, dtype=np.int64)
        for step in self.steps[::-1]:
            if step.b_source is not None:
                rows = step.b_source[rows]
        return rows

    def carried_b(self, b):
        """The ``b`` of each reduced QP (new arrays, the last one the reduced QP's) for a new
        ``b`` of the original QP that differs from the last one only in rows that pass to the
        reduced QPs as they are (:meth:`source_rows`), so that their other vectors stay."""
        out = []
        for step in self.steps:
            if step.b_source is not None:
                b = b[step.b_source]
            out.append(b)
        return out

    def store_b(self, qp, b, carried):
        """Store the new ``b`` of the original ``qp`` and the reduced QPs' ``carried`` ones
        (:meth:`carried_b`)."""
        qp.b = b
        for nxt, b_r in zip(self._qps, carried):
            nxt.b = b_r
        self._chain = [qp] + self._qps

    def chain_vectors(self):
        """The vectors of every reduced QP of the chain, one after the other (q, h, b, lb, ub
        of each): what :meth:`update` computed last (:meth:`store_chain` takes them back)."""
        return np.concatenate([np.concatenate([r.q, r.h, r.b, r.lb, r.ub]) for r in self._qps])

    def store_chain(self, qp, flat):
        """Take the reduced QPs' vectors ``flat`` (:meth:`chain_vectors`' layout) as they are,
        for the original ``qp``'s vectors (a map of them computed once: the generated
        module's solve)."""
        pos = 0
        for r in self._qps:
            sizes = (r.nv, r.G.shape[0], r.A.shape[0], r.nv, r.nv)
            parts = []
            for size in sizes:
                parts.append(flat[pos:pos + size])
                pos += size
            r.store_vectors(*parts)
        self._chain = [qp] + self._qps

    def lift(self, qp, v, y, z, z_box):
        if self._chain is None:
            self.update(qp)
        chain = self._chain
        for step, before in zip(self.steps[::-1], chain[-2::-1]):
            v, y, z, z_box = step.lift(before, v, y, z, z_box)
        return v, y, z, z_box


def _candidate_classes(qp):
    """Equality-defined candidates of :class:`Substitution`, grouped by their defining row.

    Two candidates are in one class when their rows, scaled to a unit coefficient on the
    candidate, have the same number of entries and the same sorted magnitudes: the inputs in
    a single dynamics row of time-invariant dynamics form one class, the copies ``x_k - r``
    another, the outputs ``y_k = C x_k`` a third.
    """
    # the candidates Substitution(qp) would substitute
    substituted = set(_defined(qp, _allowed(qp.nv, None))[0])
    if not substituted:
        return {}
    E, Ec = qp.A, qp.csc("A")
    rnnz = np.diff(E.indptr)
    # every candidate (also those Substitution's rules leave: an input at the last stage),
    # keyed by its row's |entries| / |its coefficient|, sorted and rounded (all rows at once)
    single = np.flatnonzero(np.diff(Ec.indptr) == 1)
    rows, vals = _single_rows(Ec, single)
    linking = rnnz[rows] >= 2
    single, rows, vals = single[linking], rows[linking], vals[linking]
    classes, used = {}, set()
    for j, key in zip(single.tolist(), _row_keys(E, rows, vals)):
        classes.setdefault(key, []).append(j)
        if j in substituted:
            used.add(key)
    # the classes Substitution(qp) substitutes something of
    return {k: v for k, v in classes.items() if k in used}


_MAX_CLASSES = 4
#: Most dynamics-like substitutions tried one at a time (:func:`reductions`).
_MAX_LIKE = 8


def reductions(qp, unassigned=None):
    """The auxiliary-variable reductions to try on ``qp``, most likely first (lazily).

    Parameters
    ----------
    qp : QPData
    unassigned : array of int, optional
        The variables that detection on the QP as given could assign to no stage (when it
        read the whole chain of dynamics rows): then they are tried alone first.

    Yields
    ------
    Reduction
        Each distinct reduction that eliminates something: restricted to ``unassigned``
        when given; then with every class of equality-defined candidates substituted (see
        :func:`_candidate_classes`), then with fewer classes, down to none (epigraph
        variables only). With more than a few classes only the copies of one variable are
        tried between all and none.
    """
    seen = set()

    def new(red):
        key = (tuple(red.keep.tolist()), tuple(type(s).__name__ for s in red.steps))
        if not red.found or key in seen:
            return False
        seen.add(key)
        return True

    if unassigned is not None:
        red = Reduction(qp, only=unassigned)
        if new(red):
            yield red
    else:
        # every class substituted: the first of the subsets below, needing no classes (the
        # broadest reduction, CVXPY's QPs' case, is found without them)
        red = Reduction(qp)
        if new(red):
            yield red
    classes = _candidate_classes(qp)
    keys = sorted(classes)
    if len(keys) <= _MAX_CLASSES:
        subsets = [c for size in range(len(keys), -1, -1)
                   for c in itertools.combinations(keys, size)]
    else:
        subsets = [tuple(keys), tuple(k for k in keys if k[0] == 2), ()]
    patterns = []
    for i, subset in enumerate(subsets):
        excluded = [t for k in keys if k not in subset for t in classes[k]]
        red = Reduction(qp, not_substituted=excluded or None)
        if i > 0 or unassigned is not None:   # else: every class, the reduction tried first
            if new(red):
                yield red
        if not patterns:
            patterns.append(_row_patterns(qp.A))
        like = _dynamics_like(qp, red, patterns[0])
        # without all of them, then (a copy x_k - r shares the pattern of a constant state's
        # row x_N,i = x_N-1,i) without each alone, when they are few
        for drop in [like] + ([[j] for j in like] if 1 < len(like) <= _MAX_LIKE else []):
            red = Reduction(qp, not_substituted=excluded + drop)
            if new(red):
                yield red


def _row_patterns(E):
    """:func:`_row_keys` of every row of ``E`` relative to its largest entry (time-invariant
    dynamics rows of one state share it)."""
    rows = np.arange(E.shape[0])
    top = np.zeros(E.shape[0])
    np.maximum.at(top, np.repeat(rows, np.diff(E.indptr)), np.abs(E.data))
    return _row_keys(E, rows, np.where(top > 0, top, 1.0))


def _dynamics_like(qp, red, patterns):
    """The variables ``red`` substitutes whose defining row is like a dynamics row that
    defines nothing (the same pattern, :func:`_row_patterns`): terminal states x_N, whose
    rows look like definitions once the inputs in them are known to be stage variables (a B
    with one nonzero per column, whose inputs are classed as candidates and excluded)."""
    sub = red.steps[0] if red.steps and isinstance(red.steps[0], Substitution) else None
    if sub is None:
        return []
    linking = np.diff(qp.A.indptr) >= 2
    linking[sub.def_row] = False
    free = {patterns[r] for r in np.flatnonzero(linking).tolist()}
    return [int(j) for j, r in zip(sub.elim.tolist(), sub.def_row.tolist())
            if patterns[r] in free]
