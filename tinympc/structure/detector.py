"""Structure detection: from a standard-form QP to an :class:`~tinympc.MPCProblem` and back.

The rules (each with the name carried by :class:`~tinympc.NotMPCStructuredError`) are
documented in docs/detection.md. In short: single-variable rows become bounds; the equality
rows must form a chain of identical dynamics blocks (:mod:`tinympc.structure.chain`); the
first state is either fixed by the data (equality rows or ``lb == ub``) or eliminated (the
first block then reads x_2 - B u_1 = A x0 + f and x0 is recovered from it); the cost may only
couple variables of one stage and one kind (states or inputs), anything touching the fixed
x_1 is folded into linear terms; inequality rows must touch one stage's states or inputs.
"""

import numpy as np
import scipy.sparse as sp

from ..errors import DataError, NotMPCStructuredError
from ..problem import MPCProblem
from .chain import TOL, DetectionFailure, _transition, align, failure_naming, peel

# bound sources
_BOX, _GROW, _EROW = 0, 1, 2


NO_DYNAMICS = ("so there are no dynamics to recover (for example a condensed QP, whose states "
               "were eliminated, is not in stage form)")


def _fail(depth, rule, message, variables=None):
    raise DetectionFailure(depth, rule, message, variables)


class _Analysis:
    """Row classification shared by every detection attempt."""

    def __init__(self, qp):
        self.qp = qp
        E = qp.A
        self.E = E
        self.Ec = E.tocsc()
        nnz = np.diff(E.indptr)
        self.multi = nnz >= 2
        self.zero_eq = np.flatnonzero(nnz == 0)
        single = np.flatnonzero(nnz == 1)
        self.single_rows = single
        self.single_var = E.indices[E.indptr[single]]
        self.single_coef = E.data[E.indptr[single]]
        self.single_rows_of_var = {}
        for r, v in zip(single, self.single_var):
            self.single_rows_of_var.setdefault(int(v), []).append(int(r))
        G = qp.G
        gnnz = np.diff(G.indptr)
        self.zero_g = np.flatnonzero(gnnz == 0)
        gs = np.flatnonzero(gnnz == 1)
        self.gsingle_rows = gs
        self.gsingle_var = G.indices[G.indptr[gs]]
        self.gsingle_coef = G.data[G.indptr[gs]]
        self.gmulti = np.flatnonzero(gnnz >= 2)
        # variables fixed by the current data (the fingerprint pins which ones are)
        nv = qp.nv
        self.eq_fixed = np.zeros(nv, dtype=bool)
        self.eq_fixed[self.single_var] = True
        self.box_fixed = np.isfinite(qp.lb) & (qp.lb == qp.ub)
        lo, hi = qp.lb.copy(), qp.ub.copy()
        with np.errstate(divide="ignore", invalid="ignore"):
            val = qp.h[gs] / self.gsingle_coef
        pos = self.gsingle_coef > 0
        np.minimum.at(hi, self.gsingle_var[pos], val[pos])
        np.maximum.at(lo, self.gsingle_var[~pos], val[~pos])
        self.g_fixed = np.isfinite(lo) & (np.abs(hi - lo) <= TOL * np.maximum(1.0, np.abs(lo)))
        self.fixed = self.eq_fixed | self.box_fixed | self.g_fixed
        self.in_multi = np.zeros(nv, dtype=bool)
        if np.any(self.multi):
            self.in_multi[np.unique(E[np.flatnonzero(self.multi)].indices)] = True
        counts = np.zeros(nv, dtype=np.int64)
        mrows = np.flatnonzero(self.multi)
        if len(mrows):
            np.add.at(counts, E[mrows].indices, 1)
        self.multi_count = counts


def _clusters(E, vars_):
    """Groups of ``vars_`` that share a multi-variable equality row."""
    vars_ = list(map(int, vars_))
    if not vars_:
        return []
    index = {v: i for i, v in enumerate(vars_)}
    parent = list(range(len(vars_)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    Ec = E.tocsc()
    rows_seen = {}
    for v in vars_:
        for r in Ec.indices[Ec.indptr[v]:Ec.indptr[v + 1]]:
            if E.indptr[r + 1] - E.indptr[r] < 2:
                continue
            if r in rows_seen:
                a, b = find(index[v]), find(rows_seen[r])
                parent[a] = b
            else:
                rows_seen[r] = index[v]
    groups = {}
    for v in vars_:
        groups.setdefault(find(index[v]), []).append(v)
    return [np.array(sorted(g)) for g in groups.values()]


def _attempts(an):
    """Seeds to try, most plausible first: (direction, seed variables)."""
    seeds = []
    fixed_multi = np.flatnonzero(an.fixed & an.in_multi)
    leaves = np.flatnonzero(an.in_multi & (an.multi_count == 1))
    free_leaves = leaves[~an.fixed[leaves]]
    if len(free_leaves):
        seeds.append(("backward", free_leaves))
    eq_fixed = np.flatnonzero(an.eq_fixed & an.in_multi)
    if len(eq_fixed):
        seeds.append(("forward", eq_fixed))
    if len(fixed_multi):
        seeds.append(("forward", fixed_multi))
        cl = sorted(_clusters(an.E, fixed_multi), key=lambda g: (-len(g), g[0]))
        for g in cl[:6]:
            seeds.append(("forward", g))
    if len(leaves) and len(leaves) != len(free_leaves):
        seeds.append(("backward", leaves))
    # terminal states among single-row variables: group them by the kind of their row (sorted
    # |coefficients|) and their relative coefficient, and try unions of groups (an input that
    # appears in a single row does so at every stage, with the same key)
    if len(free_leaves) > 1:
        E = an.E
        keys = []
        for v in free_leaves:
            rows = an.Ec.indices[an.Ec.indptr[v]:an.Ec.indptr[v + 1]]
            r = int(rows[an.multi[rows]][0])
            vals = np.abs(E.data[E.indptr[r]:E.indptr[r + 1]])
            scale = float(np.max(vals))
            cols = E.indices[E.indptr[r]:E.indptr[r + 1]]
            own = float(vals[cols == v][0]) / scale
            keys.append((tuple(np.round(np.sort(vals) / scale, 9)), round(own, 9)))
        counts = {}
        for k in keys:
            counts[k] = counts.get(k, 0) + 1
        classes = {}
        for v, k in zip(free_leaves, keys):
            classes.setdefault(k, []).append(int(v))
        groups = list(classes.values())
        if 1 < len(groups) <= 6:
            import itertools
            subsets = []
            for size in range(len(groups) - 1, 0, -1):
                for combo in itertools.combinations(range(len(groups)), size):
                    subsets.append(np.array(sorted(v for i in combo for v in groups[i])))
            subsets.sort(key=lambda a: -len(a))
            for sub in subsets:
                seeds.append(("backward", sub))
    # eliminated x_1 with inputs that appear in a single row: start from the inputs of the
    # first block (its rows lack the A part, so they have the fewest nonzeros)
    if len(free_leaves):
        E = an.E
        row_of = {int(v): int(an.Ec.indices[an.Ec.indptr[v]:an.Ec.indptr[v + 1]][
            an.multi[an.Ec.indices[an.Ec.indptr[v]:an.Ec.indptr[v + 1]]]][0]) for v in free_leaves}
        nnz = np.diff(E.indptr)
        sizes = np.array([nnz[row_of[int(v)]] for v in free_leaves])
        smallest = free_leaves[sizes == sizes.min()]
        seeds.append(("inputs", smallest))
        for v in free_leaves[np.argsort(sizes, kind="stable")][:4]:
            seeds.append(("inputs", np.array([v])))
    out, seen = [], set()
    for d, s in seeds:
        key = (d, tuple(map(int, s)))
        if key not in seen:
            seen.add(key)
            out.append((d, np.asarray(s, dtype=np.int64)))
    return out


def _find_chain(an):
    """Try every seed; return the first aligned chain whose initial state is fixed or eliminated."""
    if not np.any(an.multi):
        _fail(1, "no-dynamics", "the QP has no equality rows linking two or more variables, "
                                + NO_DYNAMICS)
    best = None
    for direction, seed in _attempts(an):
        try:
            n = len(seed) if direction != "inputs" else 0
            blocks = peel(an.E, an.Ec, an.multi, an.single_rows_of_var, seed, n)
            if direction == "backward":
                blocks = blocks[::-1]
                orientations = [(blocks, None, seed), (blocks[::-1], seed, None)]
            elif direction == "inputs":
                # the peel started with the inputs u_1 of an eliminated x_1: their block comes first
                orientations = [(blocks, None, None)]
            else:
                orientations = [(blocks, seed, None), (blocks[::-1], None, seed)]
            last = None
            for bl, start, end in orientations:
                try:
                    chain = align(an.E, bl, start=start, end=end)
                except DetectionFailure as exc:
                    # the first orientation is the plausible time order: at equal depth its
                    # failure is reported (its stage numbers run forwards)
                    if last is None or last.rule == "initial-state" or exc.depth > last.depth:
                        last = exc
                    continue
                x1 = chain.states[0]
                if x1 is None or np.all(an.fixed[x1]):
                    return chain
                last = DetectionFailure(3, "initial-state",
                                        "the states at both ends of the horizon are free: the "
                                        "initial state must be fixed (equality rows or lb == ub) "
                                        "or eliminated")
            raise last
        except DetectionFailure as exc:
            if best is None or exc.depth > best.depth:
                best = exc
    if best is None:
        best = DetectionFailure(1, "chain", "no end of the horizon found: no fixed initial state "
                                            "and no terminal state (a variable in exactly one "
                                            "dynamics row)")
    raise best


def _stage_name(kind, k):
    return f"{'x' if kind == 0 else 'u'}_{k + 1}"


class Structure:
    """The MPC structure of one QP family (fixed P, A, G; changing q, h, b, lb, ub).

    Holds every index map needed to turn the QP's vectors into MPC data (per call, without
    re-detection) and an MPC solution back into the QP's variables and duals.
    """

    def __init__(self, qp):
        an = _Analysis(qp)
        self.nv, self.me, self.mi = qp.nv, qp.A.shape[0], qp.G.shape[0]
        chain = _find_chain(an)
        self._build(qp, an, chain)

    # ---------------------------------------------------------------- build
    def _build(self, qp, an, chain):
        K, n, m = chain.K, chain.n, chain.m
        N = K + 1
        self.N, self.n, self.m = N, n, m
        self.A, self.B = chain.A, chain.B
        self.eliminated = chain.states[0] is None
        x_index = np.full((N, n), -1, dtype=np.int64)
        for k in range(N):
            if chain.states[k] is not None:
                x_index[k] = chain.states[k]
        u_index = np.array([chain.inputs[k] for k in range(K)], dtype=np.int64).reshape(K, m)
        self.x_index, self.u_index = x_index, u_index
        nv = qp.nv
        kind = np.full(nv, -1)
        stage = np.full(nv, -1)
        pos = np.full(nv, -1)
        valid = x_index >= 0
        kind[x_index[valid]] = 0
        stage[x_index[valid]] = np.repeat(np.arange(N), n).reshape(N, n)[valid]
        pos[x_index[valid]] = np.tile(np.arange(n), (N, 1))[valid]
        kind[u_index.ravel()] = 1
        stage[u_index.ravel()] = np.repeat(np.arange(K), m)
        pos[u_index.ravel()] = np.tile(np.arange(m), K)
        missing = np.flatnonzero(kind < 0)
        if len(missing):
            raise failure_naming(4, "unassigned-variable", "variables {variables} belong to no "
                                 "stage (they appear in no dynamics row)", missing)
        self.kind, self.stage, self.pos = kind, stage, pos
        self.x1 = None if self.eliminated else x_index[0].copy()
        is_x1 = np.zeros(nv, dtype=bool)
        if self.x1 is not None:
            is_x1[self.x1] = True
        self.is_x1 = is_x1
        group = kind + 2 * stage   # one id per (stage, kind)

        # ---- dynamics rows
        self.blocks = chain.blocks
        self.Dinv = [np.linalg.inv(D) for D in chain.D]
        self.block_rows = np.array(self.blocks, dtype=np.int64)          # (K, n)
        self.Dinv_all = np.array(self.Dinv)                               # (K, n, n)
        self.DinvT_all = np.ascontiguousarray(np.transpose(self.Dinv_all, (0, 2, 1)))
        used_single = set()
        for rows in self.blocks:
            used_single.update(int(r) for r in rows if not an.multi[r])
        self.dyn_single = used_single

        # ---- cost
        P = qp.P.tocoo()
        fold = is_x1[P.row] | is_x1[P.col]
        bad = (~fold) & (group[P.row] != group[P.col])
        if np.any(bad):
            i, j = int(P.row[bad][0]), int(P.col[bad][0])
            a, b = _stage_name(kind[i], stage[i]), _stage_name(kind[j], stage[j])
            what = "two stages" if stage[i] != stage[j] else "states with inputs"
            _fail(4, "cost-coupling", f"P couples {what}: variable {i} ({a}) with variable {j} "
                                      f"({b})")
        Pd = qp.P

        def block(ix):
            return Pd[ix][:, ix].toarray()

        scaleP = max(1.0, float(np.max(np.abs(qp.P.data))) if qp.P.nnz else 1.0)
        tolP = TOL * scaleP
        first_mid = 1
        mids = [block(x_index[k]) for k in range(first_mid, N - 1)]
        Qf = block(x_index[N - 1])
        Q = mids[0] if mids else Qf
        for k, Qk in enumerate(mids):
            if np.max(np.abs(Qk - Q)) > tolP:
                _fail(4, "time-varying-cost", f"the state weight of x_{k + first_mid + 1} "
                                              f"differs from that of x_{first_mid + 1}")
        Rs = [block(u_index[k]) for k in range(K)]
        R = Rs[0]
        for k, Rk in enumerate(Rs):
            if np.max(np.abs(Rk - R)) > tolP:
                _fail(4, "time-varying-cost", f"the input weight of u_{k + 1} differs from "
                                              "that of u_1")
        for name, W in (("Q", Q), ("Qf", Qf), ("R", R)):
            lam = np.linalg.eigvalsh(W)[0] if W.size else 0.0
            if lam < -1e-9 * max(1.0, float(np.max(np.abs(W))) if W.size else 1.0):
                _fail(4, "non-convex", f"the {name} block of P has a negative eigenvalue "
                                       f"({lam:.3g}): the QP is not convex")
        self.Q, self.Qf, self.R = Q, Qf, R
        if self.x1 is not None:
            # q_eff = q + P[:, x1] x0 on the other variables (x_1's own rows do not matter)
            Pf = sp.csr_matrix(Pd[:, self.x1]).tolil()
            Pf[self.x1, :] = 0.0
            self.P_fold = sp.csr_matrix(Pf)
            self.P_fold.eliminate_zeros()
        else:
            self.P_fold = None

        # ---- bounds: sources per variable
        up_var, up_kind, up_idx, up_coef = [np.arange(nv)], [np.full(nv, _BOX)], [np.arange(nv)], [np.ones(nv)]
        lo_var, lo_kind, lo_idx, lo_coef = [np.arange(nv)], [np.full(nv, _BOX)], [np.arange(nv)], [np.ones(nv)]
        gpos = an.gsingle_coef > 0
        up_var.append(an.gsingle_var[gpos]); up_kind.append(np.full(gpos.sum(), _GROW))
        up_idx.append(an.gsingle_rows[gpos]); up_coef.append(an.gsingle_coef[gpos])
        lo_var.append(an.gsingle_var[~gpos]); lo_kind.append(np.full((~gpos).sum(), _GROW))
        lo_idx.append(an.gsingle_rows[~gpos]); lo_coef.append(an.gsingle_coef[~gpos])
        fix_rows = np.array([r for r in an.single_rows if int(r) not in used_single], dtype=np.int64)
        fix_var = an.E.indices[an.E.indptr[fix_rows]] if len(fix_rows) else np.zeros(0, np.int64)
        fix_coef = an.E.data[an.E.indptr[fix_rows]] if len(fix_rows) else np.zeros(0)
        for L in ((up_var, up_kind, up_idx, up_coef), (lo_var, lo_kind, lo_idx, lo_coef)):
            L[0].append(fix_var); L[1].append(np.full(len(fix_rows), _EROW))
            L[2].append(fix_rows); L[3].append(fix_coef)
        self.up = tuple(np.concatenate(a) for a in (up_var, up_kind, up_idx, up_coef))
        self.lo = tuple(np.concatenate(a) for a in (lo_var, lo_kind, lo_idx, lo_coef))

        # ---- inequality rows with two or more variables: halfspaces of one group
        G = qp.G
        self.zero_g = an.zero_g
        self.zero_eq = an.zero_eq
        slots = {}
        hs_rows, hs_kind, hs_stage, hs_slot = [], [], [], []
        hs_coef = []
        fold_rows, fold_x1 = [], []
        for r in an.gmulti:
            cols = G.indices[G.indptr[r]:G.indptr[r + 1]]
            vals = G.data[G.indptr[r]:G.indptr[r + 1]]
            own = ~is_x1[cols]
            groups = np.unique(group[cols[own]])
            if len(groups) > 1:
                a, b = cols[own][0], cols[own][group[cols[own]] != group[cols[own][0]]][0]
                _fail(4, "constraint-coupling",
                      f"inequality row {int(r)} couples {_stage_name(kind[a], stage[a])} with "
                      f"{_stage_name(kind[b], stage[b])}: halfspaces must touch one stage's "
                      "states or one stage's inputs")
            if len(groups) == 0:      # only x_1: a stage-1 state halfspace
                kd, st = 0, 0
                keep = np.ones(len(cols), dtype=bool)
            else:
                g0 = int(groups[0])
                kd, st = g0 % 2, g0 // 2
                keep = own
                if np.any(~own):
                    fold_rows.append(r)
            key = (kd, st)
            slot = slots.get(key, 0)
            slots[key] = slot + 1
            coef = np.zeros(n if kd == 0 else m)
            coef[pos[cols[keep]]] = vals[keep]
            hs_rows.append(r); hs_kind.append(kd); hs_stage.append(st); hs_slot.append(slot)
            hs_coef.append(coef)
        self.p_x = max([s for (kd, st), s in slots.items() if kd == 0], default=0)
        self.p_u = max([s for (kd, st), s in slots.items() if kd == 1], default=0)
        Gx = np.zeros((N, self.p_x, n))
        Gu = np.zeros((K, self.p_u, m))
        for r, kd, st, sl, c in zip(hs_rows, hs_kind, hs_stage, hs_slot, hs_coef):
            (Gx if kd == 0 else Gu)[st, sl] = c
        self.Gx, self.Gu = Gx, Gu
        hs_rows = np.asarray(hs_rows, dtype=np.int64)
        hs_kind = np.asarray(hs_kind, dtype=np.int64)
        self.hs = (hs_rows, hs_kind, np.asarray(hs_stage, dtype=np.int64),
                   np.asarray(hs_slot, dtype=np.int64))
        if fold_rows and self.x1 is not None:
            self.G_fold_rows = np.asarray(fold_rows, dtype=np.int64)
            self.G_fold = sp.csr_matrix(G[self.G_fold_rows][:, self.x1])
        else:
            self.G_fold_rows, self.G_fold = np.zeros(0, dtype=np.int64), None
        self.G = G
        self.E = an.E
        self.P = qp.P
        # x_1 fixing sources (for x0 and for its dual)
        if self.x1 is not None:
            self.x1_eqrow = np.full(n, -1, dtype=np.int64)
            self.x1_eqcoef = np.zeros(n)
            for i, v in enumerate(self.x1):
                rows = [r for r in an.single_rows_of_var.get(int(v), []) if r not in used_single]
                if rows:
                    self.x1_eqrow[i] = rows[0]
                    self.x1_eqcoef[i] = an.E.data[an.E.indptr[rows[0]]]

        # variables bounded by more than lb/ub (rows of G or A with one variable)
        self.has_extra_source = np.zeros(nv, dtype=bool)
        self.has_extra_source[self.up[0][nv:]] = True
        self.has_extra_source[self.lo[0][nv:]] = True
        if self.x1 is not None:
            self.P_x1 = sp.csr_matrix(qp.P[self.x1])
            self.ET_x1 = sp.csr_matrix(an.E.T.tocsr()[self.x1])
            self.GT_x1 = sp.csr_matrix(qp.G.T.tocsr()[self.x1])
        # x0 alone carries a new b when nothing else depends on it
        nonx1_fix = np.setdiff1d(fix_var, self.x1) if self.x1 is not None else fix_var
        self.x0_only = (len(nonx1_fix) == 0 and self.G_fold is None
                        and (self.P_fold is None or self.P_fold.nnz == 0))
        self._last_f = None
        # x_1 components fixed by lb = ub alone: a new x0 arrives through lb and ub
        self.x1_box = (self.x1[(self.x1_eqrow < 0) & an.box_fixed[self.x1]]
                       if self.x1 is not None else np.zeros(0, dtype=np.int64))

    def x0_fast(self, qp):
        """x0 for a new ``b`` when :attr:`x0_only` (None if the fast path does not apply)."""
        if len(self.zero_eq) and np.any(qp.b[self.zero_eq] != 0.0):
            return None                       # 0 = b_r != 0: the full path reports infeasibility
        f, c = self.affine(qp)
        if self._last_f is None or not np.array_equal(f, self._last_f):
            return None
        if self.eliminated:
            x0, *_ = np.linalg.lstsq(self.A, c - f, rcond=None)
            if np.max(np.abs(self.A @ x0 - (c - f))) > 1e-8 * max(1.0, float(np.max(np.abs(c)))):
                return None
            return x0
        lo = hi = None
        if np.any(self.x1_eqrow < 0):
            lo, hi = self.bounds(qp)
        return self.x0_from(qp, lo, hi)

    # --------------------------------------------------------- per-call data
    def _source_values(self, qp, src, box_values):
        var, kd, idx, coef = src
        val = np.empty(len(var))
        nv = self.nv
        val[:nv] = box_values
        extra = slice(nv, None)
        k, i, c = kd[extra], idx[extra], coef[extra]
        if len(k):
            v = np.empty(len(k))
            g = k == _GROW
            v[g] = qp.h[i[g]] / c[g]
            v[~g] = qp.b[i[~g]] / c[~g]
            val[extra] = v
        return val

    def bounds(self, qp):
        """Effective bounds of every variable (the tightest of lb/ub, single-variable rows of G
        and single-variable equality rows that fix a variable)."""
        lo, hi = qp.lb.copy(), qp.ub.copy()
        nv = self.nv
        if len(self.up[0]) > nv:
            vu = self._source_values(qp, self.up, qp.ub)
            np.minimum.at(hi, self.up[0][nv:], vu[nv:])
        if len(self.lo[0]) > nv:
            vl = self._source_values(qp, self.lo, qp.lb)
            np.maximum.at(lo, self.lo[0][nv:], vl[nv:])
        return lo, hi

    def sources(self, qp):
        """Index (into ``self.lo`` / ``self.up``) of the tightest lower and upper source per variable."""
        vu = self._source_values(qp, self.up, qp.ub)
        vl = self._source_values(qp, self.lo, qp.lb)
        var_u, var_l = self.up[0], self.lo[0]
        ou = np.lexsort((vu, var_u))
        hi_src = ou[np.r_[True, var_u[ou][1:] != var_u[ou][:-1]]]
        ol = np.lexsort((-vl, var_l))
        lo_src = ol[np.r_[True, var_l[ol][1:] != var_l[ol][:-1]]]
        return lo_src, hi_src

    def x0_from(self, qp, lo, hi):
        """x0 from the rows x_1 = x0 (or lb = ub); other bounds on x_1 are checked by the solver."""
        eq = self.x1_eqrow >= 0
        x0 = np.empty(self.n)
        x0[eq] = qp.b[self.x1_eqrow[eq]] / self.x1_eqcoef[eq]
        rest = np.flatnonzero(~eq)
        if len(rest):
            a, b = lo[self.x1[rest]], hi[self.x1[rest]]
            box = qp.lb[self.x1[rest]] == qp.ub[self.x1[rest]]
            a = np.where(box, qp.lb[self.x1[rest]], a)
            b = np.where(box, qp.ub[self.x1[rest]], b)
            loose = np.abs(b - a) > TOL * np.maximum(1.0, np.abs(a))
            if np.any(loose):
                i = int(rest[np.flatnonzero(loose)[0]])
                raise NotMPCStructuredError("initial-state", f"variable {int(self.x1[i])} (x_1) "
                                                             "is no longer fixed by the data")
            x0[rest] = 0.5 * (a + b)
        return x0

    def affine(self, qp):
        """f (from the full dynamics blocks) and, for an eliminated x_1, c = A x0 + f."""
        fs = np.einsum("kij,kj->ki", self.Dinv_all, qp.b[self.block_rows])
        first = 1 if self.eliminated else 0
        f = fs[first]
        scale = max(1.0, float(np.max(np.abs(f))))
        dev = np.max(np.abs(fs[first:] - f), axis=1)
        if np.any(dev > 1e-8 * scale):
            k = first + int(np.flatnonzero(dev > 1e-8 * scale)[0])
            raise NotMPCStructuredError(
                "time-varying-affine", f"the affine term of the transition {_transition(k)} "
                                       f"differs from that of {_transition(first)}")
        return f.copy(), (fs[0] if self.eliminated else None)

    def mpc_data(self, qp):
        """MPC data (dict of MPCProblem arguments) and x0 for the QP's current vectors.

        Returns ``(data, x0)``; ``data`` is ``None`` when the bounds are inconsistent (the QP
        is then primal infeasible).
        """
        N, n, m = self.N, self.n, self.m
        lo, hi = self.bounds(qp)
        f, c = self.affine(qp)
        self._last_f = f
        if self.eliminated:
            x0, *_ = np.linalg.lstsq(self.A, c - f, rcond=None)
            if np.max(np.abs(self.A @ x0 - (c - f))) > 1e-8 * max(1.0, float(np.max(np.abs(c)))):
                raise NotMPCStructuredError("initial-state",
                                            "the first dynamics block reads x_2 = B u_1 + c but "
                                            "c - f is not in the range of A: no initial state "
                                            "gives it")
        else:
            x0 = self.x0_from(qp, lo, hi)
        infeasible = False
        # zero rows
        if len(self.zero_eq) and np.any(np.abs(qp.b[self.zero_eq]) > 0):
            infeasible = True
        if len(self.zero_g) and np.any(qp.h[self.zero_g] < 0):
            infeasible = True
        lo_v, hi_v = lo.copy(), hi.copy()
        close = (lo_v > hi_v) & (lo_v - hi_v <= TOL * np.maximum(1.0, np.abs(lo_v)))
        hi_v[close] = lo_v[close]
        if np.any(lo_v > hi_v):
            infeasible = True
        x_min = np.full((N, n), -np.inf)
        x_max = np.full((N, n), np.inf)
        valid = self.x_index >= 0
        x_min[valid] = lo_v[self.x_index[valid]]
        x_max[valid] = hi_v[self.x_index[valid]]
        if self.x1 is not None:
            # x_1 = x0 is data: keep its other bounds (checked against x0), not the fixing
            # (a component fixed by lb = ub alone carries no other bound: x0 is that value)
            x_min[0] = np.where(self.x1_eqrow >= 0, qp.lb[self.x1], -np.inf)
            x_max[0] = np.where(self.x1_eqrow >= 0, qp.ub[self.x1], np.inf)
            x_min[0] = np.minimum(x_min[0], x_max[0])
        u_min = lo_v[self.u_index]
        u_max = hi_v[self.u_index]
        qv = qp.q
        if self.x1 is not None:
            qv = qv + self.P_fold @ x0
        q_x = np.zeros((N, n))
        q_x[valid] = qv[self.x_index[valid]]
        r_u = qv[self.u_index]
        rows, kd, st, sl = self.hs
        hx = np.full((N, self.p_x), np.inf)
        hu = np.full((N - 1, self.p_u), np.inf)
        hv = qp.h.copy()
        if self.G_fold is not None:
            hv[self.G_fold_rows] -= self.G_fold @ x0
        sel = kd == 0
        hx[st[sel], sl[sel]] = hv[rows[sel]]
        hu[st[~sel], sl[~sel]] = hv[rows[~sel]]
        data = dict(f=f, x_min=x_min, x_max=x_max, u_min=u_min, u_max=u_max,
                    x_halfspaces=(self.Gx, hx), u_halfspaces=(self.Gu, hu), q=q_x, r=r_u)
        return (None if infeasible else data), x0

    def make_problem(self, data):
        kw = dict(data)
        if self.p_x == 0:
            kw.pop("x_halfspaces")
        if self.p_u == 0:
            kw.pop("u_halfspaces")
        try:
            return MPCProblem(self.A, self.B, self.Q, self.R, self.N, Qf=self.Qf, **kw)
        except DataError as exc:
            if exc.argument in ("Q", "R", "Qf"):
                raise NotMPCStructuredError("non-convex", str(exc)) from None
            raise

    # ------------------------------------------------------- back to the QP
    def primal(self, x, u):
        v = np.zeros(self.nv)
        valid = self.x_index >= 0
        v[self.x_index[valid]] = x[valid]
        v[self.u_index] = u
        return v

    def duals(self, qp, sol, v):
        """Equality, inequality and box duals in qpsolvers' signs (P v + q + A'y + G'z + z_box = 0)."""
        y = np.zeros(self.me)
        z = np.zeros(self.mi)
        z_box = np.zeros(self.nv)
        # box duals -> their tightest source
        d = np.zeros(self.nv)
        valid = self.x_index >= 0
        if sol.x_box_dual is not None:
            d[self.x_index[valid]] = sol.x_box_dual[valid]
        if sol.u_box_dual is not None:
            d[self.u_index] = sol.u_box_dual
        if self.x1 is not None:
            d[self.x1] = 0.0
        nz = d != 0.0
        plain = nz & ~self.has_extra_source
        z_box[plain] = d[plain]
        if np.any(nz & self.has_extra_source):
            lo_src, hi_src = self.sources(qp)
            d = np.where(self.has_extra_source, d, 0.0)
        else:
            lo_src = hi_src = np.zeros(0, dtype=np.int64)
        for src_all, srcs, sign in ((self.up, hi_src, d > 0), (self.lo, lo_src, d < 0)):
            var, kd, idx, coef = (a[srcs] for a in src_all)
            act = sign[var]
            var, kd, idx, coef = var[act], kd[act], idx[act], coef[act]
            val = d[var]
            box = kd == _BOX
            z_box[var[box]] += val[box]
            g = kd == _GROW
            np.add.at(z, idx[g], val[g] / coef[g])
            e = kd == _EROW
            np.add.at(y, idx[e], val[e] / coef[e])
        rows, kd, st, sl = self.hs
        sel = kd == 0
        if sol.x_halfspace_dual is not None and np.any(sel):
            z[rows[sel]] = sol.x_halfspace_dual[st[sel], sl[sel]]
        if sol.u_halfspace_dual is not None and np.any(~sel):
            z[rows[~sel]] = sol.u_halfspace_dual[st[~sel], sl[~sel]]
        z = np.maximum(z, 0.0)
        mu = sol.dynamics_dual
        y[self.block_rows] = np.einsum("kij,kj->ki", self.DinvT_all, mu[1:])
        if self.x1 is not None:
            # x_1's dual from stationarity of the QP itself (its weight may differ from Q)
            rx = (self.P_x1 @ v + qp.q[self.x1] + self.ET_x1 @ y + self.GT_x1 @ z
                  + z_box[self.x1])
            eq = self.x1_eqrow >= 0
            y[self.x1_eqrow[eq]] -= rx[eq] / self.x1_eqcoef[eq]
            z_box[self.x1[~eq]] -= rx[~eq]
        return y, z, z_box
