"""Structure detection: from a standard-form QP to an :class:`~tinympc.MPCProblem` and back.

The rules (each with the name carried by :class:`~tinympc.NotMPCStructuredError`) are
documented in docs/detection.md. The stages are read off the stage graph of the QP
(:mod:`tinympc.structure.chain`): the equality rows give the chain of stages and every
stage's ``A_k``, ``B_k``, ``f_k``; the cost gives every stage's ``Q_k``, ``R_k``, ``q_k``,
``r_k`` (P may only couple variables of one stage and one kind, anything touching the fixed
x_1 is folded into linear terms); inequality rows must touch one stage's states or inputs.
The per-stage data become an :class:`~tinympc.MPCProblem` in one place,
:meth:`Structure.model`: time-invariant arrays where every stage agrees, per-stage arrays
(a time-varying problem) where they differ.
"""

import itertools
from types import SimpleNamespace

import numpy as np
import scipy.sparse as sp

from .._validate import smallest_eigenvalues
from ..errors import DataError, NotMPCStructuredError
from ..problem import MPCProblem
from .chain import TOL, DetectionFailure, failure_naming, gather, members, peel, read_chain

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
        self.Ec = qp.csc("A")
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
        # per variable, its dynamics rows (equality rows with two or more variables)
        self.multi_count = np.bincount(E.indices[np.repeat(self.multi, nnz)],
                                       minlength=nv).astype(np.int64)
        self.in_multi = self.multi_count > 0


def _clusters(E, Ec, vars_):
    """Groups of ``vars_`` that share a multi-variable equality row (``Ec``: ``E`` in CSC)."""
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


def _leaf_keys(an, leaves):
    """The kind of each single-row variable's row (sorted |coefficients|, scaled) and its
    relative coefficient in it."""
    E = an.E
    cols, _, owner = gather(an.Ec, leaves)
    row_of = np.full(len(leaves), -1)
    multi = an.multi[cols]
    row_of[owner[multi]] = cols[multi]
    keys = []
    for v, r in zip(leaves, row_of):
        vals = np.abs(E.data[E.indptr[r]:E.indptr[r + 1]])
        scale = float(np.max(vals))
        own = float(vals[E.indices[E.indptr[r]:E.indptr[r + 1]] == v][0]) / scale
        keys.append((tuple(np.round(np.sort(vals) / scale, 9)), round(own, 9)))
    return keys, row_of


def _leaf_class_seeds(an, free_leaves):
    """Terminal states among single-row variables: unions of classes of them (an input that
    appears in a single row does so at every stage, with the same key)."""
    keys, _ = _leaf_keys(an, free_leaves)
    classes = {}
    for v, k in zip(free_leaves, keys):
        classes.setdefault(k, []).append(int(v))
    groups = list(classes.values())
    if not 1 < len(groups) <= 6:
        return []
    subsets = [np.array(sorted(v for i in combo for v in groups[i]))
               for size in range(len(groups) - 1, 0, -1)
               for combo in itertools.combinations(range(len(groups)), size)]
    subsets.sort(key=lambda a: -len(a))
    return [("backward", sub) for sub in subsets]


def _input_seeds(an, free_leaves):
    """An eliminated x_1 with inputs in a single row: the inputs of the first block (its
    rows lack the A part, so they have the fewest nonzeros)."""
    _, row_of = _leaf_keys(an, free_leaves)
    sizes = np.diff(an.E.indptr)[row_of]
    seeds = [("inputs", free_leaves[sizes == sizes.min()])]
    seeds += [("inputs", np.array([v])) for v in free_leaves[np.argsort(sizes, kind="stable")][:4]]
    return seeds


def _seed_groups(an):
    """Seeds to try, most plausible first, in groups computed only when reached."""
    fixed_multi = np.flatnonzero(an.fixed & an.in_multi)
    leaves = np.flatnonzero(an.in_multi & (an.multi_count == 1))
    free_leaves = _free_leaves(an)
    eq_fixed = np.flatnonzero(an.eq_fixed & an.in_multi)
    yield [("backward", free_leaves)] if len(free_leaves) else []
    yield [("forward", eq_fixed)] if len(eq_fixed) else []
    if len(fixed_multi):
        yield [("forward", fixed_multi)]
        cl = sorted(_clusters(an.E, an.Ec, fixed_multi), key=lambda g: (-len(g), g[0]))
        yield [("forward", g) for g in cl[:6]]
        yield _cluster_unions(cl)
    yield [("backward", leaves)] if len(leaves) and len(leaves) != len(free_leaves) else []
    yield _leaf_class_seeds(an, free_leaves) if len(free_leaves) > 1 else []
    yield _input_seeds(an, free_leaves) if len(free_leaves) else []


_MAX_UNION_CLUSTERS = 8


def _cluster_unions(clusters):
    """Seeds for decoupled subsystems (block-diagonal A and B: two double integrators) whose
    both ends are fixed (``x_N == 0``): each end's fixed variables form one cluster per
    subsystem, so no cluster is a whole x_1. The unions of the clusters before each cut of
    the QP's variable order, then of those after it (a modeling tool numbers x_1 first; any
    reading found is exact)."""
    if not 2 < len(clusters) <= _MAX_UNION_CLUSTERS:
        return []
    order = sorted(clusters, key=lambda g: g[0])
    cuts = range(1, len(order))
    return ([("forward", np.sort(np.concatenate(order[:c]))) for c in cuts]
            + [("forward", np.sort(np.concatenate(order[c:]))) for c in cuts])


def _attempts(an):
    """Seeds to try, most plausible first: (direction, seed variables), each once (lazily)."""
    seen = set()
    for group in _seed_groups(an):
        for d, s in group:
            key = (d, tuple(map(int, s)))
            if key not in seen:
                seen.add(key)
                yield d, np.asarray(s, dtype=np.int64)


def _orientations(direction, blocks, seed):
    """The chains a peel gives: ``(blocks in time order, x_1 seed, x_N seed)``, the
    plausible time order first."""
    if direction == "backward":
        blocks = blocks[::-1]
        return [(blocks, None, seed), (blocks[::-1], seed, None)]
    if direction == "inputs":
        # the peel started with the inputs u_1 of an eliminated x_1: their block comes first
        return [(blocks, None, None)]
    return [(blocks, seed, None), (blocks[::-1], None, seed)]


def _read_seed(an, direction, seed):
    """The chain read from one seed whose x_1 is fixed or eliminated, or raises."""
    n = len(seed) if direction != "inputs" else 0
    blocks = peel(an.E, an.Ec, an.multi, an.single_rows_of_var, seed, n)
    last = None
    for bl, start, end in _orientations(direction, blocks, seed):
        try:
            chain = read_chain(an.E, bl, start=start, end=end, fixed=an.fixed,
                               leaf=an.multi_count == 1)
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
                                "the states at both ends of the horizon are free: the initial "
                                "state must be fixed (equality rows or lb == ub) or eliminated")
    raise last


def _free_leaves(an):
    """Variables in exactly one dynamics row that the data do not fix (terminal states, and
    inputs whose column of B has a single nonzero)."""
    leaves = np.flatnonzero(an.in_multi & (an.multi_count == 1))
    return leaves[~an.fixed[leaves]]


def _same_reading(chain, free_leaves, direction, seed):
    """Whether the seed would only read ``chain`` again: a forward seed that is its x_1, or,
    when its terminal states are all the free leaves (no input among them), a seed drawn
    from them (the seeds that tell single-row inputs from terminal states)."""
    if direction == "forward":
        x1 = chain.states[0]
        return x1 is not None and np.array_equal(np.sort(x1), seed)
    xN = np.sort(chain.states[-1])
    return (len(xN) == len(free_leaves) and np.array_equal(xN, free_leaves)
            and bool(np.all(np.isin(seed, free_leaves))))


def _find_chain(an):
    """The chain of stages: the first seed's reading with time-invariant dynamics, else the
    first reading at all (its per-stage dynamics differ: a time-varying problem), else the
    deepest failure. After a time-varying reading, the seeds that would read it again are
    skipped."""
    if not np.any(an.multi):
        _fail(1, "no-dynamics", "the QP has no equality rows linking two or more variables, "
                                + NO_DYNAMICS)
    best, varying, separable = None, None, None
    for direction, seed in _attempts(an):
        if varying is not None and _same_reading(varying, _free_leaves(an), direction, seed):
            continue
        try:
            chain = _read_seed(an, direction, seed)
        except DetectionFailure as exc:
            if best is None or exc.depth > best.depth:
                best = exc
            continue
        if chain.variation is None:
            return chain
        varying = varying or chain
        if separable is None and _cost_is_stagewise(an.qp.P, chain):
            separable = chain
    if varying is not None:
        # time-varying dynamics do not tell a terminal state from an input of the last block
        # that appears in that row alone (n = 1: x_N and u_{N-1} are all single-row
        # variables there): the reading whose stages the cost does not couple is the MPC one
        return separable or _stagewise_end(an, varying) or varying
    if best is None:
        best = DetectionFailure(1, "chain", "no end of the horizon found: no fixed initial state "
                                            "and no terminal state (a variable in exactly one "
                                            "dynamics row)")
    raise best


_MAX_END_READINGS = 20


def _stagewise_end(an, chain):
    """A reading of the same rows whose terminal states are other single-row variables of the
    last block, chosen so that the cost couples no two stages (``None`` if none does)."""
    last = np.concatenate([chain.states[-1], chain.inputs[-1]]).astype(np.int64)
    last = last[an.multi_count[last] == 1]
    n = chain.n
    for count, combo in enumerate(itertools.combinations(sorted(last.tolist()), n)):
        if count >= _MAX_END_READINGS:
            break
        seed = np.array(combo, dtype=np.int64)
        if np.array_equal(seed, np.sort(chain.states[-1])):
            continue
        try:
            other = _read_seed(an, "backward", seed)
        except DetectionFailure:
            continue
        if _cost_is_stagewise(an.qp.P, other):
            return other
    return None


def _cost_is_stagewise(P, chain):
    """Whether P couples only variables of one stage's states or of one stage's inputs under
    the reading ``chain`` (variables outside it are not judged here)."""
    x_index, u_index = _index_maps(chain)
    block = np.full(P.shape[0], -1, dtype=np.int64)
    K = x_index.shape[0]
    for k in range(K):
        valid = x_index[k] >= 0
        block[x_index[k][valid]] = k
    for k in range(u_index.shape[0]):
        block[u_index[k]] = K + k
    C = P.tocoo()
    bi, bj = block[C.row], block[C.col]
    judged = (bi >= 0) & (bj >= 0) & (C.data != 0)
    return bool(np.all(bi[judged] == bj[judged]))


def _stage_name(kind, k):
    return f"{'x' if kind == 0 else 'u'}_{k + 1}"


def _index_maps(chain):
    """QP variable of each state (N, n) (``-1`` for an eliminated x_1) and input (N-1, m)."""
    x_index = np.full((chain.K + 1, chain.n), -1, dtype=np.int64)
    for k, s in enumerate(chain.states):
        if s is not None:
            x_index[k] = s
    u_index = np.array(chain.inputs, dtype=np.int64).reshape(chain.K, chain.m)
    return x_index, u_index


class _Stages:
    """Stage, kind (0 state, 1 input) and position in it of every QP variable;
    ``group`` is one id per (stage, kind)."""

    def __init__(self, x_index, u_index, nv):
        N, n = x_index.shape
        K, m = u_index.shape
        self.kind, self.stage, self.pos = (np.full(nv, -1) for _ in range(3))
        valid = x_index >= 0
        xs, us = x_index[valid], u_index.ravel()
        self.kind[xs], self.kind[us] = 0, 1
        self.stage[xs] = np.repeat(np.arange(N), n).reshape(N, n)[valid]
        self.stage[us] = np.repeat(np.arange(K), m)
        self.pos[xs] = np.tile(np.arange(n), (N, 1))[valid]
        self.pos[us] = np.tile(np.arange(m), K)
        missing = np.flatnonzero(self.kind < 0)
        if len(missing):
            raise failure_naming(4, "unassigned-variable", "variables {variables} belong to no "
                                 "stage (they appear in no dynamics row)", missing)
        self.group = self.kind + 2 * self.stage
        self.is_x1 = np.zeros(nv, dtype=bool)
        if valid[0].all():
            self.is_x1[x_index[0]] = True

    def name(self, v):
        return _stage_name(self.kind[v], self.stage[v])


def _cost_blocks(P, st, N, n, m):
    """Every stage's state weight ``Q_k`` (N, n, n) and input weight ``R_k`` (N-1, m, m);
    P may couple only variables of one stage and one kind (entries touching x_1 excepted:
    they are folded)."""
    C = P.tocoo()
    i, j, v = C.row, C.col, C.data
    own = ~(st.is_x1[i] | st.is_x1[j])
    bad = np.flatnonzero(own & (st.group[i] != st.group[j]))
    if len(bad):
        a, b = int(i[bad[0]]), int(j[bad[0]])
        what = "two stages" if st.stage[a] != st.stage[b] else "states with inputs"
        # named in the user's terms by the adapters (CVXPY: ``u[0, 0], u[1, 0]``)
        raise failure_naming(4, "cost-coupling", f"P couples {what}: variables {{variables}} "
                             f"({st.name(a)} with {st.name(b)})", [a, b])
    Q, R = np.zeros((N, n, n)), np.zeros((N - 1, m, m))
    for W, kind in ((Q, 0), (R, 1)):
        e = own & (st.kind[i] == kind)
        W[st.stage[i[e]], st.pos[i[e]], st.pos[j[e]]] = v[e]
    return Q, R


def _check_convex(Q, R):
    """Every stage's Q_k (k >= 2; x_1's weight is a constant), Qf and R_k are PSD."""
    for name, W in (("Q", Q[1:-1]), ("Qf", Q[-1:]), ("R", R)):
        if not W.size:
            continue
        lam = smallest_eigenvalues(W)
        scale = np.maximum(1.0, np.max(np.abs(W), axis=(1, 2)))
        bad = np.flatnonzero(lam < -1e-9 * scale)
        if len(bad):
            _fail(4, "non-convex", f"the {name} block of P has a negative eigenvalue "
                                   f"({lam[bad[0]]:.3g}): the QP is not convex")


def _compact(stack, ref, tol):
    """``stack[ref]`` when every entry of ``stack`` (one per stage) agrees with it within
    ``tol``, else ``stack`` itself: the model argument of a time-invariant or a time-varying
    :class:`~tinympc.MPCProblem`."""
    if np.max(np.abs(stack - stack[ref]), initial=0.0) <= tol:
        return stack[ref]
    return stack


def _column_entries(M, cols):
    """The entries of the CSR matrix ``M`` in its columns ``cols`` (distinct): ``(row, j,
    value)`` for an entry of column ``cols[j]`` (one pass over the nonzeros)."""
    pos = np.full(M.shape[1], -1, dtype=np.int64)
    pos[cols] = np.arange(len(cols))
    j = pos[M.indices]
    keep = j >= 0
    rows = np.repeat(np.arange(M.shape[0]), np.diff(M.indptr))[keep]
    return rows, j[keep], M.data[keep]


def _csr(values, rows, cols, shape):
    """A CSR matrix of the entries (no duplicates), in canonical form (sorted indices)."""
    M = sp.csr_matrix((values, (rows, cols)), shape=shape)
    M.sum_duplicates()
    return M


def _fold_matrix(P, x1):
    """``P[:, x_1]`` (``P`` symmetric, CSR) without x_1's own rows: q_eff = q + P_fold x0
    (``None`` without x_1)."""
    if x1 is None:
        return None
    rows, j, v = _column_entries(P, x1)
    others = np.ones(P.shape[0], dtype=bool)
    others[x1] = False
    keep = others[rows]
    return _csr(v[keep], rows[keep], j[keep], (P.shape[0], len(x1)))


def _bound_sources(an, dyn_rows):
    """Every source of an upper and a lower bound: ``(var, kind, idx, coef)`` arrays, the
    nv ``lb``/``ub`` entries first, then single-variable rows of G, then single-variable
    equality rows that are not dynamics rows (they fix a variable)."""
    nv = an.qp.nv
    fix = ~members(an.single_rows, dyn_rows, len(an.multi))
    fix_rows, fix_var, fix_coef = an.single_rows[fix], an.single_var[fix], an.single_coef[fix]
    pos = an.gsingle_coef > 0
    sources = []
    for side in (pos, ~pos):
        sources.append(tuple(np.concatenate(a) for a in (
            (np.arange(nv), an.gsingle_var[side], fix_var),
            (np.full(nv, _BOX), np.full(int(side.sum()), _GROW), np.full(len(fix_rows), _EROW)),
            (np.arange(nv), an.gsingle_rows[side], fix_rows),
            (np.ones(nv), an.gsingle_coef[side], fix_coef))))
    return sources[0], sources[1], fix_var


def _coupled_row(G, r, st):
    cols = G.indices[G.indptr[r]:G.indptr[r + 1]]
    own = cols[~st.is_x1[cols]]
    a, b = own[0], own[st.group[own] != st.group[own[0]]][0]
    # named by the variables (the adapters' terms: CVXPY's names), not by the row: G here
    # may be a reduction's or CVXPY's, numbered unlike the user's
    raise failure_naming(4, "constraint-coupling",
                         f"an inequality row couples variables {{variables}} ({st.name(a)} "
                         f"with {st.name(b)}): halfspaces must touch one stage's states or one "
                         "stage's inputs", [a, b])


class _Halfspaces:
    """Inequality rows with two or more variables as halfspaces of one stage's states or
    inputs (x_1's part folded into h): ``hs = (rows, kind, stage, slot)``, ``Gx`` (N, p_x, n),
    ``Gu`` (N-1, p_u, m), ``fold_rows`` and ``G_fold`` (h -= G_fold x0 on them)."""

    def __init__(self, G, rows, st, N, n, m):
        rows = np.asarray(rows, dtype=np.int64)
        if not len(rows):                  # no halfspace rows (boxes only): what follows gives
            self.p_x = self.p_u = 0
            self.Gx, self.Gu = np.zeros((N, 0, n)), np.zeros((N - 1, 0, m))
            self.hs = (rows, *(np.zeros(0, dtype=np.int64) for _ in range(3)))
            self.fold_rows = rows[:0]
            return
        cols, vals, owner = gather(G, rows)
        own = ~st.is_x1[cols]
        g = np.where(own, st.group[cols], -1)
        gmax = np.full(len(rows), -1)
        np.maximum.at(gmax, owner, g)
        gmin = np.full(len(rows), np.iinfo(np.int64).max)
        np.minimum.at(gmin, owner[own], g[own])
        coupled = np.flatnonzero((gmax >= 0) & (gmin != gmax))
        if len(coupled):
            _coupled_row(G, rows[coupled[0]], st)
        x1_only = gmax < 0                 # a stage-1 state halfspace
        kind, stage = np.where(x1_only, 0, gmax % 2), np.where(x1_only, 0, gmax // 2)
        key = kind * N + stage
        order = np.argsort(key, kind="stable")
        first = np.searchsorted(key[order], key[order])
        slot = np.empty(len(rows), dtype=np.int64)
        slot[order] = np.arange(len(rows)) - first
        self.p_x, self.p_u = (int(slot[kind == k].max()) + 1 if np.any(kind == k) else 0
                              for k in (0, 1))
        self.Gx, self.Gu = np.zeros((N, self.p_x, n)), np.zeros((N - 1, self.p_u, m))
        keep = own | x1_only[owner]
        for W, k in ((self.Gx, 0), (self.Gu, 1)):
            e = keep & (kind[owner] == k)
            W[stage[owner[e]], slot[owner[e]], st.pos[cols[e]]] = vals[e]
        self.hs = (rows, kind, stage, slot)
        folded = np.zeros(len(rows), dtype=bool)
        folded[owner[~own]] = True
        self.fold_rows = rows[folded & ~x1_only]


def byte_runs(keep):
    """The sorted entries ``keep`` of a float64 vector as byte ranges ``(start, stop)`` of its
    buffer (consecutive entries in one range)."""
    keep = np.asarray(keep, dtype=np.int64)
    if not len(keep):
        return ()
    cut = np.flatnonzero(np.diff(keep) != 1) + 1
    starts, stops = keep[np.r_[0, cut]], keep[np.r_[cut - 1, len(keep) - 1]] + 1
    return tuple((8 * int(a), 8 * int(e)) for a, e in zip(starts, stops))


class Structure:
    """The MPC structure of one QP family (fixed P, A, G; changing q, h, b, lb, ub).

    Holds every stage's data read from the matrices (``chain``: ``A_k``, ``B_k``; ``Q_k``,
    ``R_k``) and the index maps that turn the QP's vectors into MPC data (per call, without
    re-detection) and an MPC solution back into the QP's variables and duals.
    """

    def __init__(self, qp):
        an = _Analysis(qp)
        self.nv, self.me, self.mi = qp.nv, qp.A.shape[0], qp.G.shape[0]
        self.chain = chain = _find_chain(an)
        self.N, self.n, self.m = chain.K + 1, chain.n, chain.m
        self.eliminated = chain.states[0] is None
        self.x_index, self.u_index = _index_maps(chain)
        self.x_valid = self.x_index >= 0                  # False for an eliminated x_1
        self.x_vars = self.x_index[self.x_valid]
        st = _Stages(self.x_index, self.u_index, qp.nv)
        self.x1 = None if self.eliminated else self.x_index[0].copy()
        self.block_rows = np.array(chain.blocks, dtype=np.int64)          # (K, n)
        self.DinvT = np.ascontiguousarray(np.transpose(chain.Dinv, (0, 2, 1)))
        self.Q, self.R = _cost_blocks(qp.P, st, self.N, self.n, self.m)
        _check_convex(self.Q, self.R)
        self.tolP = TOL * max(1.0, float(np.max(np.abs(qp.P.data))) if qp.P.nnz else 1.0)
        self.P_fold = _fold_matrix(qp.P, self.x1)
        self.up, self.lo, fix_var = _bound_sources(an, self.block_rows.ravel())
        self.zero_g, self.zero_eq = an.zero_g, an.zero_eq
        hs = _Halfspaces(qp.G, an.gmulti, st, self.N, self.n, self.m)
        self.hs, self.Gx, self.Gu, self.p_x, self.p_u = hs.hs, hs.Gx, hs.Gu, hs.p_x, hs.p_u
        self.G_fold_rows = hs.fold_rows if self.x1 is not None else hs.fold_rows[:0]
        self.G_fold = (sp.csr_matrix(qp.G[self.G_fold_rows][:, self.x1])
                       if len(self.G_fold_rows) else None)
        # variables bounded by more than lb/ub (rows of G or A with one variable)
        self.has_extra_source = np.zeros(qp.nv, dtype=bool)
        self.has_extra_source[self.up[0][qp.nv:]] = True
        self.has_extra_source[self.lo[0][qp.nv:]] = True
        extra = self.has_extra_source.copy()
        if self.x1 is not None:
            extra[self.x1] = False         # x_1's dual comes from the QP's stationarity
        self.extra_vars = np.flatnonzero(extra)
        self._x1_sources(qp, an)
        # x0 alone carries a new b when nothing else depends on it
        nonx1_fix = np.setdiff1d(fix_var, self.x1) if self.x1 is not None else fix_var
        self.x0_only = (len(nonx1_fix) == 0 and self.G_fold is None
                        and (self.P_fold is None or self.P_fold.nnz == 0))
        self.fast_x0 = self._fast_x0_plan()
        self.b_kept_runs = self._b_kept_runs()
        self._A_pinv = self._f1 = None

    def _x1_sources(self, qp, an):
        """What fixes x_1 (for x0 and for its dual): its equality row (``x1_eqrow``, -1 for
        none) or ``lb = ub`` alone (``x1_box``); the map of its dual (``x1_dual_map``, with
        its rows of P, A', G' from :meth:`_x1_kkt`)."""
        self.x1_box = np.zeros(0, dtype=np.int64)
        if self.x1 is None:
            return
        dyn = set(self.block_rows.ravel().tolist())
        self.x1_eqrow = np.full(self.n, -1, dtype=np.int64)
        self.x1_eqcoef = np.zeros(self.n)
        for i, v in enumerate(self.x1):
            rows = [r for r in an.single_rows_of_var.get(int(v), []) if r not in dyn]
            if rows:
                self.x1_eqrow[i] = rows[0]
                self.x1_eqcoef[i] = an.E.data[an.E.indptr[rows[0]]]
        self.x1_box = self.x1[(self.x1_eqrow < 0) & an.box_fixed[self.x1]]
        self.x1_rows = tuple(self._x1_row_sources(src) for src in (self.up, self.lo))
        eq = self.x1_eqrow >= 0
        # the rest is fixed by lb = ub (its dual goes to z_box) or by rows of G
        by_box = an.box_fixed[self.x1] & ~eq
        self.x1_dual_map = (eq, self.x1_eqrow[eq], self.x1_eqcoef[eq], by_box,
                            self.x1[by_box], ~eq & ~by_box, self.x1[~eq & ~by_box])
        self._kkt_matrices = (qp.P, an.E, qp.G)     # for :meth:`_x1_kkt`

    KKT_x1 = None     # x_1's rows of [P A' G'] (:meth:`_x1_kkt`)

    def _x1_kkt(self):
        """x_1's rows of ``[P A' G']`` (``n`` by ``nv + me + mi``): its stationarity gives its
        dual (P is symmetric). Made on the first duals asked for, then kept."""
        if self.KKT_x1 is None:
            parts = [_column_entries(M, self.x1) for M in self._kkt_matrices]
            offsets = np.cumsum([0, self.nv, self.me])
            self.KKT_x1 = _csr(np.concatenate([v for _, _, v in parts]),
                               np.concatenate([j for _, j, _ in parts]),
                               np.concatenate([r + o for (r, _, _), o in zip(parts, offsets)]),
                               (self.n, self.nv + self.me + self.mi))
        return self.KKT_x1

    def _x1_row_sources(self, src):
        """``(source index, x_1 component)`` of the single-variable rows of G bounding x_1
        (its stage-1 set besides lb/ub: checked against x0, as the other bounds)."""
        var, kind = src[0], src[1]
        comp = np.full(self.nv, -1)
        comp[self.x1] = np.arange(self.n)
        k = np.flatnonzero((kind == _GROW) & (comp[var] >= 0))
        return k, comp[var[k]]

    # ------------------------------------------------------- the MPC model
    def stages(self, f):
        """Every stage's model data, in the shapes of a time-varying :class:`MPCProblem`:
        ``A`` (N-1, n, n), ``B`` (N-1, n, m), ``f`` (N-1, n) of the current ``b``
        (:meth:`mpc_data`), ``Q`` (N-1, n, n; x_1's weight is a constant, read as 0), ``R``
        (N-1, m, m), ``Qf``. (An eliminated x_1 has no ``A_1``: NaN here, see :meth:`model`.)"""
        return dict(A=self.chain.A, B=self.chain.B, f=f, Q=self.Q[:-1], R=self.R, Qf=self.Q[-1])

    def model(self, f):
        """The model arguments of :class:`~tinympc.MPCProblem` (A, B, f, Q, R, Qf) from the
        per-stage data: the one place where the stages become the model.

        Each of A, B, f, Q, R is one array when every stage agrees with the reference stage
        to detection's tolerance (then it is the reference stage's, as for a time-invariant
        QP), else one per stage (a time-varying problem). x_1's weight, a constant, is Q_2;
        an eliminated x_1's transition is the virtual one of :meth:`virtual_first` (its
        ``f_1`` is the first row of ``f``).
        """
        st, chain, k0 = self.stages(f), self.chain, self.chain.k0
        if chain.variation is None:        # every block agrees (chain.time_variation)
            A, B = st["A"][k0], st["B"][k0]
        else:
            A = st["A"].copy()
            if self.eliminated:
                A[0] = A[k0]
            A, B = _compact(A, k0, chain.tol), _compact(st["B"], k0, chain.tol)
        Q = _compact(st["Q"][1:], 0, self.tolP)
        if Q.ndim == 3:
            Q = np.concatenate([Q[:1], Q])
        first = 1 if self.eliminated else 0          # f's reference: f_2 for an eliminated x_1
        ftol = 1e-8 * max(1.0, float(np.max(np.abs(f[first]))))
        return dict(A=A, B=B, Q=Q, R=_compact(st["R"], 0, self.tolP), Qf=st["Qf"],
                    f=_compact(f, first, ftol))

    def make_problem(self, data):
        """The :class:`~tinympc.MPCProblem` of the per-call ``data`` (:meth:`mpc_data`)."""
        kw = dict(data)
        if self.p_x == 0:
            kw.pop("x_halfspaces")
        if self.p_u == 0:
            kw.pop("u_halfspaces")
        kw.update(self.model(kw.pop("f")))
        try:
            return MPCProblem(N=self.N, **kw)
        except DataError as exc:
            if exc.argument in ("Q", "R", "Qf"):
                raise NotMPCStructuredError("non-convex", str(exc)) from None
            raise

    # --------------------------------------------------------- the MPC step
    def _fast_x0_plan(self):
        """Which entries of b, lb, ub may change in a call that only moves x0 (``b_keep``,
        ``lb_keep``: those that may not), or ``None`` when x0 moves more than that (a
        folded cost or halfspace, x_1 fixed by rows of G, fixing rows on other variables)."""
        if not self.x0_only:
            return None
        if self.eliminated:
            x0_rows = self.block_rows[0]
        else:
            eq = self.x1_eqrow >= 0
            if np.any(~eq & ~members(self.x1, self.x1_box, self.nv)):
                return None
            x0_rows = self.x1_eqrow[eq]
        b_keep, lb_keep = np.ones(self.me, dtype=bool), np.ones(self.nv, dtype=bool)
        b_keep[x0_rows] = lb_keep[self.x1_box] = False
        return SimpleNamespace(b_keep=np.flatnonzero(b_keep), lb_keep=np.flatnonzero(lb_keep))

    def _b_kept_runs(self):
        """The entries of ``b`` a call that only moves x0 leaves alone (:attr:`fast_x0`'s
        ``b_keep``) as byte ranges ``(start, stop)`` of a float64 ``b``, when x0 comes from
        ``b`` alone (no ``lb = ub`` on x_1); ``None`` otherwise."""
        fast = self.fast_x0
        if fast is None or len(self.x1_box):
            return None
        return byte_runs(fast.b_keep)

    @property
    def x0_b_rows(self):
        """The rows of ``b`` that carry x0 (those :attr:`b_kept_runs` leaves out)."""
        return np.setdiff1d(np.arange(self.me), self.fast_x0.b_keep)

    def x0_of_b(self, b):
        """x0 of a new ``b`` (float64, of the QP's size) that only moves x0 (:attr:`b_kept_runs`
        not ``None``): :meth:`x0_fast` without box values; ``None`` when it is not in the range
        of the first block's A or the rows of x0 in ``b`` are not finite."""
        if self.eliminated:
            if not np.isfinite(b[self.block_rows[0]]).all():
                return None
            return self.x0_fast(b, None)
        x0 = b[self.x1_eqrow] / self.x1_eqcoef          # every component has its row here
        return x0 if np.isfinite(x0).all() else None

    def x0_fast(self, b, box_values):
        """x0 for a new ``b`` (and values of lb = ub on :attr:`x1_box`) that only moves x0
        (:attr:`fast_x0`); ``None`` if it is not in the range of the first block's A."""
        if self.eliminated:
            c = self.chain.Dinv[0] @ b[self.block_rows[0]]
            return self.x0_eliminated(self._f1, c)
        eq = self.x1_eqrow >= 0
        x0 = np.empty(self.n)
        x0[eq] = b[self.x1_eqrow[eq]] / self.x1_eqcoef[eq]
        x0[~eq] = box_values if box_values is not None else 0.0
        return x0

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
        """Index (into ``self.lo`` / ``self.up``) of the tightest lower and upper source per variable.

        For the duals (:meth:`_source_duals`), which never take x_1's sources from its rows
        of ``b`` (x_1's box duals are zero and its own dual comes from the QP's
        stationarity; x_1 fixed by rows of G has no such rows). Kept for the next call while
        ``qp``'s ``h``, ``lb``, ``ub`` are the same arrays (the QP replaces its vectors, never
        changes them in place) and its ``b`` has the same values in the other variables'
        source rows: an MPC step that moves x0 alone."""
        rows = self.__dict__.get("_b_source_rows")
        if rows is None:
            x1 = np.zeros(self.nv, dtype=bool)
            if self.x1 is not None:
                x1[self.x1] = True
            rows = self._b_source_rows = np.unique(np.concatenate([
                src[2][self.nv:][(src[1][self.nv:] == _EROW) & ~x1[src[0][self.nv:]]]
                for src in (self.up, self.lo)])).astype(np.int64)
        b_values = qp.b[rows]
        kept = self.__dict__.get("_sources_kept")
        if (kept is not None and kept[0] is qp.h and kept[1] is qp.lb and kept[2] is qp.ub
                and np.array_equal(kept[3], b_values)):
            return kept[4]
        found = self._sources(qp)
        self._sources_kept = (qp.h, qp.lb, qp.ub, b_values, found)
        return found

    def _sources(self, qp):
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
        """Every block's f_k of the current ``b`` (N-1 of them; N-2 for an eliminated x_1)
        and, for an eliminated x_1, c = A_1 x0 + f_1 (the first block's right-hand side)."""
        fs = np.einsum("kij,kj->ki", self.chain.Dinv, qp.b[self.block_rows])
        return (fs[1:], fs[0]) if self.eliminated else (fs, None)

    def x0_eliminated(self, f1, c):
        """x0 from the first block x_2 = A x0 + B u_1 + f_1 (``c = A x0 + f_1``; the A of the
        reference block); ``None`` if c - f_1 is not in the range of A."""
        A = self.chain.A[self.chain.k0]
        if self._A_pinv is None:
            self._A_pinv = np.linalg.pinv(A)
        x0 = self._A_pinv @ (c - f1)
        if np.max(np.abs(A @ x0 - (c - f1))) > 1e-8 * max(1.0, float(np.max(np.abs(c)))):
            return None
        return x0

    def virtual_first(self, f2, c):
        """An eliminated x_1's transition ``x_2 = A_1 x0 + B_1 u_1 + f_1``, of which the QP
        holds only ``c = A_1 x0 + f_1`` (the first block's right-hand side): ``A_1`` is the
        reference block's A (:meth:`model`), ``f_1 = f_2`` and x0 solves ``A_1 x0 = c - f_2``
        (for time-invariant dynamics, the initial state itself); when ``c - f_2`` is outside
        the range of ``A_1``, x0 is the least-squares solution and ``f_1 = c - A_1 x0``.
        Either way the first block is reproduced exactly, and a new ``c`` in the range moves
        x0 alone. Returns ``(x0, f_1)``."""
        x0 = self.x0_eliminated(f2, c)
        if x0 is not None:
            return x0, f2
        x0 = self._A_pinv @ (c - f2)
        return x0, c - self.chain.A[self.chain.k0] @ x0

    def _x0(self, qp, lo, hi, f, c):
        """x0 and every transition's f (N-1, n) of the current vectors (``f``, ``c``:
        :meth:`affine`)."""
        if not self.eliminated:
            return self.x0_from(qp, lo, hi), f
        x0, f1 = self.virtual_first(f[0], c)
        return x0, np.vstack([f1, f])

    def _stage_bounds(self, qp, lo, hi):
        """Per-stage boxes ``(x_min, x_max, u_min, u_max)`` and whether they are inconsistent."""
        lo, hi = lo.copy(), hi.copy()
        close = (lo > hi) & (lo - hi <= TOL * np.maximum(1.0, np.abs(lo)))
        hi[close] = lo[close]
        x_min = np.full((self.N, self.n), -np.inf)
        x_max = np.full((self.N, self.n), np.inf)
        valid = self.x_index >= 0
        x_min[valid] = lo[self.x_index[valid]]
        x_max[valid] = hi[self.x_index[valid]]
        if self.x1 is not None:
            # x_1 = x0 is data: keep its other bounds (checked against x0), not the fixing
            # (a component fixed by lb = ub alone carries no other bound: x0 is that value)
            x_min[0] = np.where(self.x1_eqrow >= 0, qp.lb[self.x1], -np.inf)
            x_max[0] = np.where(self.x1_eqrow >= 0, qp.ub[self.x1], np.inf)
            # and its single-variable rows of G (a state box written as constraints)
            for (k, comp), src, pick, side in ((self.x1_rows[0], self.up, np.minimum, x_max),
                                               (self.x1_rows[1], self.lo, np.maximum, x_min)):
                if len(k):
                    vals = self._source_values(qp, src, qp.ub if side is x_max else qp.lb)[k]
                    pick.at(side[0], comp, vals)
            # rows scaled by the caller give a bound back to within rounding ((2.5 * -0.46)
            # / 2.5): crossed by that much they are one value, as the other bounds above
            close = (x_min[0] > x_max[0]) & (x_min[0] - x_max[0]
                                              <= TOL * np.maximum(1.0, np.abs(x_min[0])))
            x_max[0][close] = x_min[0][close]
            crossed_x1 = bool(np.any(x_min[0] > x_max[0]))
            x_min[0] = np.minimum(x_min[0], x_max[0])
        else:
            crossed_x1 = False
        return ((x_min, x_max, lo[self.u_index], hi[self.u_index]),
                crossed_x1 or bool(np.any(lo > hi)))

    def _stage_terms(self, qp, x0):
        """Per-stage linear terms ``(q, r)`` and halfspace right-hand sides ``(hx, hu)``, with
        x_1's couplings folded in."""
        qv = qp.q if self.x1 is None else qp.q + self.P_fold @ x0
        q_x = np.zeros((self.N, self.n))
        valid = self.x_index >= 0
        q_x[valid] = qv[self.x_index[valid]]
        rows, kd, st, sl = self.hs
        hx = np.full((self.N, self.p_x), np.inf)
        hu = np.full((self.N - 1, self.p_u), np.inf)
        hv = qp.h.copy()
        if self.G_fold is not None:
            hv[self.G_fold_rows] -= self.G_fold @ x0
        sel = kd == 0
        hx[st[sel], sl[sel]] = hv[rows[sel]]
        hu[st[~sel], sl[~sel]] = hv[rows[~sel]]
        return q_x, qv[self.u_index], hx, hu

    def mpc_data(self, qp, always=False):
        """MPC data (dict of MPCProblem arguments, with ``f`` per stage: (N-1, n)) and x0 for
        the QP's current vectors.

        Returns ``(data, x0)``; ``data`` is ``None`` when the bounds are inconsistent (the QP
        is then primal infeasible), unless ``always``.
        """
        lo, hi = self.bounds(qp)
        x0, f = self._x0(qp, lo, hi, *self.affine(qp))
        self._f1 = f[0]                  # an eliminated x_1's f_1 (:meth:`x0_fast`)
        (x_min, x_max, u_min, u_max), crossed = self._stage_bounds(qp, lo, hi)
        infeasible = (crossed or bool(np.any(qp.b[self.zero_eq] != 0.0))
                      or bool(np.any(qp.h[self.zero_g] < 0)))
        q_x, r_u, hx, hu = self._stage_terms(qp, x0)
        data = dict(f=f, x_min=x_min, x_max=x_max, u_min=u_min, u_max=u_max,
                    x_halfspaces=(self.Gx, hx), u_halfspaces=(self.Gu, hu), q=q_x, r=r_u)
        return (None if infeasible and not always else data), x0

    # ------------------------------------------------------- back to the QP
    def primal(self, x, u):
        v = np.empty(self.nv)
        v[self.x_vars] = x[self.x_valid]
        v[self.u_index] = u
        return v

    def _box_duals(self, sol):
        """TinyMPC's box duals per QP variable (x_1's are 0: its dual comes from the QP)."""
        d = np.zeros(self.nv)
        if sol.x_box_dual is not None:
            d[self.x_vars] = sol.x_box_dual[self.x_valid]
        if sol.u_box_dual is not None:
            d[self.u_index] = sol.u_box_dual
        if self.x1 is not None:
            d[self.x1] = 0.0
        return d

    def _source_duals(self, qp, d, y, z, z_box):
        """Box duals ``d`` of variables bounded by rows too, to their tightest source."""
        lo_src, hi_src = self.sources(qp)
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

    def _halfspace_duals(self, sol, z):
        rows, kd, st, sl = self.hs
        sel = kd == 0
        if sol.x_halfspace_dual is not None and sel.any():
            z[rows[sel]] = sol.x_halfspace_dual[st[sel], sl[sel]]
        if sol.u_halfspace_dual is not None and not sel.all():
            z[rows[~sel]] = sol.u_halfspace_dual[st[~sel], sl[~sel]]

    def duals(self, qp, sol, v):
        """Equality, inequality and box duals in qpsolvers' signs (P v + q + A'y + G'z + z_box = 0)."""
        y, z = np.zeros(self.me), np.zeros(self.mi)
        d = self._box_duals(sol)
        extra = self.has_extra_source
        z_box = np.where(extra, 0.0, d)
        if len(self.extra_vars) and (d[self.extra_vars] != 0.0).any():
            self._source_duals(qp, np.where(extra, d, 0.0), y, z, z_box)
        if len(self.hs[0]):
            self._halfspace_duals(sol, z)
        np.maximum(z, 0.0, out=z)
        y[self.block_rows] = np.matmul(self.DinvT, sol.dynamics_dual[1:, :, None])[:, :, 0]
        if self.x1 is not None:
            # x_1's dual from stationarity of the QP itself (its weight may differ from Q)
            rx = self._x1_kkt() @ np.concatenate([v, y, z]) + qp.q[self.x1] + z_box[self.x1]
            eq, rows, coef, by_box, box_vars, by_g, g_vars = self.x1_dual_map
            y[rows] -= rx[eq] / coef
            z_box[box_vars] -= rx[by_box]
            if len(g_vars):
                # x_1 fixed by rows of G (g v <= h on both sides): the side its dual's sign
                # says, through the tightest source
                dx1 = np.zeros(self.nv)
                dx1[g_vars] = -rx[by_g]
                self._source_duals(qp, dx1, y, z, z_box)
        return y, z, z_box
