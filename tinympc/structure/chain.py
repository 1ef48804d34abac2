"""The stage graph of an MPC problem written as a QP: stages from the equality rows.

The equality rows and the QP's variables form a bipartite graph; detection reads the
stages off it (docs/detection.md, *How*):

1. *Peel* (:func:`peel`, structure only): breadth-first layers from a seed at one end of
   the horizon. The equality rows touching the current state layer are the next block of
   dynamics rows; its new variables that appear in rows not yet used are the next layer.
   The layers are the breadth-first distances from the seed, found in one compiled search
   (``scipy.sparse.csgraph``); the layer-by-layer loop only completes short blocks.
2. *Stage layers* (:func:`stage_layers`, structure only): a variable in the rows of two
   consecutive blocks is a state shared by them, a variable in one block only is an input
   (or, at the ends, x_1 or x_N); every variable in at most two consecutive blocks.
3. *Per-stage reading* (:func:`read_chain`, numbers): every block's rows, normalized by
   the inverse of their coefficients on the states they define, read
   ``x_{k+1} = A_k x_k + B_k u_k + f_k`` (all blocks at once). The numbering of each
   stage's states and inputs is then aligned with its neighbour's (kept when the blocks
   already agree, an assignment otherwise), so that equal blocks read as equal; the run of
   blocks around the reference that already agree is read all at once. Nothing
   here requires equal blocks: :class:`Chain` holds every ``A_k``, ``B_k``, and
   :func:`time_variation` says where they differ.
"""

import numpy as np
import scipy.sparse as sp

TOL = 1e-9


class DetectionFailure(Exception):
    """Internal: a rule failed. ``depth`` ranks how far detection got (the deepest is reported)."""

    def __init__(self, depth, rule, message, variables=None, template=None):
        super().__init__(message)
        self.depth = depth
        self.rule = rule
        self.message = message
        # the QP variables the message is about (for ``unassigned-variable``: every variable
        # that belongs to no stage) and the message with ``{variables}`` in their place
        self.variables = variables
        self.template = template


def failure_naming(depth, rule, template, variables):
    """A :class:`DetectionFailure` whose message names ``variables`` (QP numbering) where
    ``template`` says ``{variables}`` (the list) or ``{variable}`` (the first); adapters can
    name them in their own terms."""
    variables = np.atleast_1d(np.asarray(variables, dtype=np.int64))
    return DetectionFailure(depth, rule, fill_in(template, variables), variables, template)


def fill_in(template, variables, shown=5):
    """``template`` naming QP variables by index: ``{variable}`` -> ``12``, ``{variables}`` ->
    ``[12, 13, ...]``."""
    idx = [int(v) for v in variables]
    listed = str(idx[:shown])[:-1] + (", ...]" if len(idx) > shown else "]")
    return template.format(variables=listed, variable=idx[0])


def gather(M, lines):
    """The entries of rows (CSR) or columns (CSC) ``lines`` of ``M``: ``(indices, values,
    owner)``, ``owner`` the position in ``lines`` of each entry (vectorized slicing)."""
    lines = np.asarray(lines, dtype=np.int64)
    starts = M.indptr[lines]
    lens = M.indptr[lines + 1] - starts
    owner = np.repeat(np.arange(len(lines)), lens)
    idx = np.arange(int(lens.sum())) + np.repeat(starts - (np.cumsum(lens) - lens), lens)
    return M.indices[idx], M.data[idx], owner


def members(values, of, size):
    """Mask over ``values`` (indices below ``size``): which are in ``of`` (one scatter, as
    ``np.isin`` without its sort; ``a[~members(a, b, size)]`` is ``np.setdiff1d(a, b)`` for
    a sorted ``a`` without repeats)."""
    mask = np.zeros(size, dtype=bool)
    mask[of] = True
    return mask[values]


def _vars_of_rows(E, rows):
    return np.unique(gather(E, rows)[0])


def _rows_of_vars(Ec, cols):
    return np.unique(gather(Ec, cols)[0])


def _layer_distances(E, Ec, multi, seed):
    """Breadth-first distances in the graph of variables and equality rows with two or more
    variables (a variable next to the rows it appears in), from the variables ``seed``: rows
    at odd distances, variables at even ones, ``inf`` where not reached; ``(rows, vars)``.
    One compiled search (``scipy.sparse.csgraph``) instead of a loop over the layers."""
    from scipy.sparse import csgraph

    me, nv = E.shape
    keep_c = multi[Ec.indices]                          # a variable's multi rows
    col_nnz = np.diff(np.r_[0, np.cumsum(keep_c)][Ec.indptr])
    row_nnz = np.where(multi, np.diff(E.indptr), 0)
    keep_r = np.repeat(multi, np.diff(E.indptr))
    indptr = np.r_[0, np.cumsum(np.concatenate([col_nnz, row_nnz]))]
    indices = np.concatenate([Ec.indices[keep_c] + nv, E.indices[keep_r]])
    graph = sp.csr_matrix((np.ones(len(indices)), indices, indptr), shape=(nv + me, nv + me))
    dist = csgraph.dijkstra(graph, indices=np.asarray(seed, dtype=np.int64), unweighted=True,
                            min_only=True)
    return dist[nv:], dist[:nv]


def peel(E, Ec, multi, single_rows_of_var, seed, n):
    """Row blocks of the chain, in peel order, starting from the state layer ``seed``
    (:func:`peel_layers`, read off the breadth-first distances from ``seed``: block j are the
    rows at distance 2j+1, :func:`_layer_distances`).

    When a block has fewer than ``n`` rows (the layer-by-layer peel completes it with
    single-variable rows) or rows are not reached (it raises), :func:`peel_layers` itself;
    the result is the same either way."""
    seed = np.asarray(seed, dtype=np.int64)
    if len(seed) == 0:
        return peel_layers(E, Ec, multi, single_rows_of_var, seed, n)
    dist = _layer_distances(E, Ec, multi, seed)[0]
    reached = np.flatnonzero(np.isfinite(dist))
    if len(np.flatnonzero(multi)) != len(reached):
        return peel_layers(E, Ec, multi, single_rows_of_var, seed, n)     # it raises
    layer = (dist[reached].astype(np.int64) - 1) // 2
    order = np.lexsort((reached, layer))
    counts = np.bincount(layer, minlength=int(layer.max()) + 1 if len(layer) else 0)
    if len(counts) and counts.min() < n:
        return peel_layers(E, Ec, multi, single_rows_of_var, seed, n)
    return np.split(reached[order], np.cumsum(counts)[:-1])


def peel_layers(E, Ec, multi, single_rows_of_var, seed, n):
    """Row blocks of the chain, in peel order, starting from the state layer ``seed``, one
    layer at a time.

    ``multi`` marks equality rows with two or more variables; single-variable rows are used
    only to complete a block that has fewer than ``n`` rows (an eliminated initial state whose
    dynamics rows reduce to ``x_2,i = c_i``). Returns a list of row-index arrays, or raises
    :class:`DetectionFailure`.
    """
    nv = E.shape[1]
    used = ~multi
    single_used = set()
    with_single = np.zeros(nv, dtype=bool)
    with_single[list(single_rows_of_var)] = True
    # how many multi-variable rows not yet used each variable appears in
    open_rows = np.bincount(gather(E, np.flatnonzero(multi))[0], minlength=nv)
    assigned = np.zeros(nv, dtype=bool)
    cur = np.asarray(seed, dtype=np.int64)
    assigned[cur] = True
    blocks = []
    touched_rows = np.zeros(len(multi), dtype=bool)
    touched_vars = np.zeros(nv, dtype=bool)
    while len(cur):
        touched_rows[:] = False
        touched_rows[gather(Ec, cur)[0]] = True
        rows = np.flatnonzero(touched_rows & ~used)
        if len(rows) == 0:
            break
        if len(rows) < n:
            rows = np.concatenate([rows, _single_rows(cur, single_rows_of_var, single_used)])
        used[rows] = True
        cols = gather(E, rows)[0]
        open_rows -= np.bincount(cols[np.repeat(multi[rows], np.diff(E.indptr)[rows])],
                                 minlength=nv)
        touched_vars[:] = False
        touched_vars[cols] = True
        W = np.flatnonzero(touched_vars & ~assigned)
        assigned[W] = True
        later = open_rows[W] > 0
        for i in np.flatnonzero(with_single[W]):
            later[i] |= any(r not in single_used for r in single_rows_of_var[int(W[i])])
        blocks.append(np.sort(rows))
        cur = W[later]
    left = np.flatnonzero(multi & ~used)
    if len(left):
        raise DetectionFailure(1, "chain", f"equality rows {_short(left)} are not reached from the "
                                           "state layer at the end of the horizon: they do not "
                                           "form a chain of stages")
    return blocks


def _single_rows(layer, single_rows_of_var, single_used):
    """One unused single-variable equality row per variable of ``layer`` that has one."""
    extra = []
    for v in layer:
        for r in single_rows_of_var.get(int(v), ()):
            if r not in single_used:
                extra.append(r)
                single_used.add(r)
                break
    return np.asarray(extra, dtype=np.int64)


def _short(idx, k=5):
    idx = list(map(int, idx))
    return str(idx[:k])[:-1] + (", ...]" if len(idx) > k else "]")


def _transition(k):
    """Block k of the chain (0-based) in the user's terms: the transition x_{k+1} -> x_{k+2}."""
    return f"x_{k + 1} -> x_{k + 2}"


def _assign(cost):
    """Assignment minimizing ``cost``: ``perm`` with column j matched to row ``perm[j]``.

    When every column's cheapest row is a different row, that is the assignment (the sum of
    the column minima bounds every other one); otherwise the Hungarian method."""
    best = np.argmin(cost, axis=0)
    if len(np.unique(best)) == len(best):
        return best
    from scipy.optimize import linear_sum_assignment   # imported when first needed

    r, c = linear_sum_assignment(cost)
    perm = np.empty(len(c), dtype=np.int64)
    perm[c] = r
    return perm


# ------------------------------------------------------------------ stage layers

def _split(values, groups, count):
    """``values`` (sorted by ``groups``) split into ``count`` groups 0..count-1."""
    bounds = np.searchsorted(groups, np.arange(count + 1))
    return [values[bounds[k]:bounds[k + 1]] for k in range(count)]


def _memberships(E, blocks):
    """(block, variable) pairs of the chain, sorted by block then variable."""
    nv = E.shape[1]
    cols, _, owner = gather(E, np.concatenate(blocks))
    blk = np.repeat(np.arange(len(blocks)), [len(b) for b in blocks])[owner]
    key = np.unique(blk * nv + cols)
    return key // nv, key % nv


def _check_consecutive(blk, var):
    """Every variable appears in the rows of at most two consecutive blocks."""
    order = np.lexsort((blk, var))
    v, b = var[order], blk[order]
    start = np.r_[True, v[1:] != v[:-1]]
    first = b[np.maximum.accumulate(np.where(start, np.arange(len(v)), 0))]
    bad = np.flatnonzero(~start & (b != first + 1))
    if len(bad):
        j = bad[np.lexsort((v[bad], b[bad]))[0]]
        raise failure_naming(2, "stage-coupling",
                             "variable {variable} appears in the dynamics rows of "
                             f"{_transition(int(first[j]))} and {_transition(int(b[j]))}, "
                             "which are not consecutive", v[j])


class Layers:
    """The stages of a chain of row blocks (structure only).

    ``V[k]`` the variables of block k; ``S[k]`` the states of stage k (sorted; ``None``
    where the blocks do not tell: x_1, and x_N without a terminal seed); ``U[k]`` the
    inputs of block k (``None`` likewise); ``X[k]`` the variables of block k alone.
    """

    def __init__(self, E, blocks, start, end, fixed=None, leaf=None):
        K = len(blocks)
        if K < 2:
            raise DetectionFailure(2, "too-few-stages",
                                   f"{K} block of dynamics rows found; at least 2 (N >= 3 "
                                   "knot points) are needed to tell states from inputs")
        blk, var = _memberships(E, blocks)
        _check_consecutive(blk, var)
        count = np.bincount(var, minlength=E.shape[1])[var]
        self.K, self.nv = K, E.shape[1]
        self.V = _split(var, blk, K)
        # a shared variable's lower block: its first appearance in (block, variable) order
        low = np.zeros(len(var), dtype=bool)
        idx = np.flatnonzero(count == 2)
        low[idx[np.unique(var[idx], return_index=True)[1]]] = True
        self.I = _split(var[low], blk[low], K - 1)
        self.X = _split(var[count == 1], blk[count == 1], K)
        self.n = len(self.I[0])
        self._check_regular(blocks)
        self.S = [None] + list(self.I) + [None]
        start, end = self._ends_from_data(start, end, fixed, leaf)
        for k, given in ((0, start), (K, end)):
            if given is not None:
                self.S[k] = np.sort(np.asarray(given, dtype=np.int64))
                if len(self.S[k]) != self.n:
                    raise DetectionFailure(2, "irregular-stages", f"stage {k + 1} has "
                                           f"{len(self.S[k])} states, stage 2 has {self.n}")
        self.U = self._inputs()

    def _ends_from_data(self, start, end, fixed, leaf):
        """An end not seeded: x_1 are the first block's own variables that the data fix, x_N
        the last block's own variables in no other row, when there are n of them (else the
        end block is split by its neighbour's dynamics, see :class:`_Reader`)."""
        X, n = self.X, self.n
        if start is None and fixed is not None and np.count_nonzero(fixed[X[0]]) == n:
            start = X[0][fixed[X[0]]]
        if end is None and leaf is not None:
            own = leaf[X[-1]] & ~fixed[X[-1]]
            # a leaf the data fix (x_N,1 = 0) may be a terminal state too: then the free
            # leaves (x_N,2 and an input in a single row, B = [0; 1]) do not tell x_N
            if np.count_nonzero(own) == n and not np.any(leaf[X[-1]] & fixed[X[-1]]):
                end = X[-1][own]
        return start, end

    def _check_regular(self, blocks):
        for k, Ik in enumerate(self.I):
            if len(Ik) != self.n:
                raise DetectionFailure(2, "irregular-stages",
                                       f"stage {k + 2} has {len(Ik)} states shared by its two "
                                       f"blocks of dynamics rows, stage 2 has {self.n}")
        for k, rows in enumerate(blocks):
            if len(rows) != self.n:
                raise DetectionFailure(2, "irregular-stages",
                                       f"the transition {_transition(k)} has {len(rows)} "
                                       f"dynamics rows, expected {self.n} (one per state)")

    def _inputs(self):
        K, S, X, nv = self.K, self.S, self.X, self.nv
        U = [X[k] if 0 < k < K - 1 else None for k in range(K)]
        for k, s, rule, what in ((0, S[0], "initial-state", "initial"),
                                 (K - 1, S[K], "chain", "terminal")):
            if s is None:
                continue
            if not np.all(members(s, X[k], nv)):
                where = "first" if k == 0 else "last"
                raise DetectionFailure(2, rule, f"the {what} state does not appear in the "
                                                f"{where} block of dynamics rows")
            U[k] = X[k][~members(X[k], s, nv)]          # X[k] is sorted
        ms = {len(u) for u in U if u is not None}
        if len(ms) > 1:
            raise DetectionFailure(2, "irregular-stages", "the number of inputs differs "
                                                          f"between stages ({sorted(ms)})")
        self.m = ms.pop() if ms else None
        return U


def stage_layers(E, blocks, start=None, end=None, fixed=None, leaf=None):
    """The :class:`Layers` of the row blocks ``blocks`` (time order); ``fixed`` and ``leaf``
    (masks over the variables: fixed by the data, in a single equality row) tell the ends
    that are not seeded."""
    return Layers(E, blocks, start, end, fixed, leaf)


# -------------------------------------------------------------- per-stage reading

class _LocalRows:
    """The chain's rows as dense blocks ``L[k]`` (n, w) on the variables ``V[k]`` of block k,
    and ``M[k]``, the same normalized (``D_k^{-1} L[k]``, rows in the order of the sorted
    states they define)."""

    def __init__(self, E, blocks, V):
        K, n, nv = len(blocks), len(blocks[0]), E.shape[1]
        self.nv = nv
        self.keys = np.concatenate([k * nv + V[k] for k in range(K)])     # sorted
        self.off = np.cumsum([0] + [len(v) for v in V])
        cols, vals, owner = gather(E, np.concatenate(blocks))
        blk = owner // n
        self.L = np.zeros((K, n, max(len(v) for v in V)))
        self.L[blk, owner % n, self.loc(blk, cols)] = vals
        self.M = np.full_like(self.L, np.nan)     # normalized rows (:func:`_normalize`)

    def loc(self, k, variables):
        """Columns of ``variables`` in the local block(s) ``k`` (broadcast)."""
        return np.searchsorted(self.keys, np.asarray(k) * self.nv + variables) - self.off[k]

    def columns(self, k, M, variables):
        """``M[:, variables]`` for the local rows ``M`` of block k."""
        return M[:, self.loc(k, variables)]


def _singular(k):
    return DetectionFailure(2, "dynamics-rows", f"the dynamics rows of {_transition(k)} do not "
                                                f"determine x_{k + 2} (singular coefficient "
                                                "matrix)")


def _normalize(rows, ks, S):
    """Rows of blocks ``ks`` divided by their coefficients on the (sorted) states ``S[k+1]``
    they define, all at once: ``M[k]`` (rows in the order of ``S[k+1]``)."""
    if not len(ks):
        return
    ks = np.asarray(ks, dtype=np.int64)
    nxt = np.array([S[k + 1] for k in ks])
    cols = rows.loc(ks[:, None], nxt)
    L = rows.L[ks]
    D = np.take_along_axis(L, cols[:, None, :], axis=2)
    mono = _monomial(D)
    if mono is not None and np.all(np.abs(np.frexp(mono[1])[0]) == 0.5):
        # one nonzero +-2^j per row and column (the usual x_{k+1} - A x_k - B u_k): its
        # condition number and the solve, exactly as LAPACK computes them
        r, d = mono
        a = np.abs(d)
        bad = np.flatnonzero(np.max(a, axis=1) / np.min(a, axis=1) > 1e12)
        if len(bad):
            raise _singular(int(ks[bad[0]]))
        rows.M[ks] = np.take_along_axis(L, r[:, :, None], axis=1) / d[:, :, None]
        return
    bad = np.flatnonzero(np.linalg.cond(D) > 1e12)
    if len(bad):
        raise _singular(int(ks[bad[0]]))
    rows.M[ks] = np.linalg.solve(D, L)


def _monomial(D):
    """``(rows, values)`` when every matrix of the stack ``D`` (K, n, n) has exactly one
    nonzero in each row and each column (a scaled permutation), all of them normal numbers
    (no subnormal, whose reciprocal overflows): ``rows[k, j]`` the row of column j's nonzero,
    ``values[k, j]`` its value; else ``None``."""
    nz = D != 0
    if not ((np.count_nonzero(nz, axis=1) == 1).all() and (np.count_nonzero(nz, axis=2) == 1).all()):
        return None
    r = np.argmax(nz, axis=1)
    values = np.take_along_axis(D, r[:, None, :], axis=1)[:, 0, :]
    if not np.all(np.abs(values) >= np.finfo(np.float64).tiny):
        return None
    return r, values


def _inverse(D):
    """``np.linalg.inv`` of the stack ``D`` (K, n, n); a scaled permutation is inverted
    directly (LAPACK's result for it, bit for bit: the reciprocals, transposed)."""
    mono = _monomial(D)
    if mono is None:
        return np.linalg.inv(D)
    r, d = mono
    K, n = r.shape
    inv = np.zeros_like(D)
    inv[np.arange(K)[:, None], np.arange(n)[None, :], r] = 1.0 / d
    return inv


def _sorted_rows(X, columns=False):
    """Each row (or column) of ``X`` sorted: a signature independent of the numbering."""
    if X is None:
        return None
    return np.sort(X.T if columns else X, axis=1)


def _unequal(a, b, tol):
    """(len(a), len(b)) mask: row i of ``a`` differs from row j of ``b`` (False if one is None)."""
    if a is None or b is None:
        return 0.0
    if a.shape[1] != b.shape[1]:
        return 1.0
    return np.any(np.abs(a[:, None, :] - b[None, :, :]) > tol, axis=2).astype(float)


def _rank_perm(order, variables):
    """The order of ``variables`` that ranks them as ``order`` (a neighbour stage's) ranks
    its own: ``variables[perm][i]`` has the rank in ``variables`` that ``order[i]`` has in
    ``order`` (by QP variable number)."""
    ranks = np.argsort(np.argsort(order))
    return np.argsort(variables)[ranks]


class _Reader:
    """Reads ``A_k``, ``B_k`` block by block, aligning each stage's numbering with its
    neighbour's (the reference block ``k0`` is in the middle of the horizon).

    Blocks that agree with their neighbour up to a permutation are aligned by their values.
    Where they do not (time-varying data), ``by_rank`` aligns the numberings by the QP's
    variable order instead (a modeling tool's ``u[:, k]`` keeps one order at every stage, so
    per-stage cones and bounds on a component stay on it)."""

    def __init__(self, E, blocks, lay, by_rank=False):
        self.by_rank = by_rank
        self.lay, self.K, self.n, self.m = lay, lay.K, lay.n, lay.m
        self.rows = _LocalRows(E, blocks, lay.V)
        self.S = list(lay.S)
        self.U = list(lay.U)
        self.order_S = [None] * (self.K + 1)
        self.order_U = [None] * self.K
        m = self.m or 0
        self.A = np.full((self.K, self.n, self.n), np.nan)
        self.B = np.zeros((self.K, self.n, m))

    # ---- reading one block in a given numbering
    def M(self, k):
        """Block k's normalized rows in the order of ``order_S[k+1]``."""
        perm = np.searchsorted(self.S[k + 1], self.order_S[k + 1])
        return self.rows.M[k][perm]

    def part(self, k, M, variables):
        return -self.rows.columns(k, M, variables)

    # ---- the reference block: which state of stage k0+1 continues which of stage k0
    def reference(self, k0):
        S, U, V, n = self.S, self.U, self.lay.V, self.n
        M0 = self.rows.M[k0]
        A0, B0 = self.part(k0, M0, S[k0]), self.part(k0, M0, U[k0])
        tol = TOL * max(1.0, float(np.max(np.abs(M0))))
        Ap = Bp = An = None
        if k0 >= 1 and S[k0 - 1] is not None:
            Ap = self.part(k0 - 1, self.rows.M[k0 - 1], S[k0 - 1])
            Bp = self.part(k0 - 1, self.rows.M[k0 - 1], U[k0 - 1])
        elif k0 == 1:       # an eliminated initial state: block 0 has inputs only
            others = np.setdiff1d(V[0], S[1])
            if len(others) == (self.m or 0):
                Bp = self.part(0, self.rows.M[0], others)
        if k0 + 1 < self.K and S[k0 + 2] is not None:
            An = self.part(k0 + 1, self.rows.M[k0 + 1], S[k0 + 1])
        mismatch = (_unequal(_sorted_rows(A0), _sorted_rows(Ap), tol)
                    + _unequal(_sorted_rows(B0), _sorted_rows(Bp), tol)
                    + _unequal(_sorted_rows(An, columns=True), _sorted_rows(A0, columns=True),
                               tol))
        mismatch = mismatch * np.ones((n, n))
        amax = max(float(np.max(np.abs(A0))), 1e-300)
        perm = (np.arange(n) if self.by_rank and np.any(mismatch)
                else _assign(1e3 * mismatch - np.abs(A0) / amax))
        self.order_S[k0] = S[k0]
        self.order_S[k0 + 1] = S[k0 + 1][perm]
        self.order_U[k0] = U[k0]
        self.A[k0], self.B[k0] = A0[perm], B0[perm]
        scale = max(1.0, float(np.max(np.abs(A0))),
                    float(np.max(np.abs(B0))) if B0.size else 1.0)
        self.tol = TOL * scale

    # ---- the blocks that already agree, all at once
    def agreeing_run(self, k0):
        """Read, all at once, the blocks around ``k0`` that :meth:`forward` and
        :meth:`backward` would read with the identity alignment (the reference kept every
        state of stage k0+1 in place, and every block's A and B, in the sorted numbering of
        its stages, equal its neighbour's towards k0 within ``tol``, as their ``_same``
        checks); returns ``(lo, hi)``, the first and last block read (k0 itself when none
        is). The blocks outside are left to :meth:`forward` / :meth:`backward`: the result
        is the block-by-block one."""
        S, U, K = self.S, self.U, self.K
        if not np.array_equal(self.order_S[k0 + 1], S[k0 + 1]):
            return k0, k0
        known = np.array([S[k] is not None and S[k + 1] is not None and U[k] is not None
                          for k in range(K)])
        lo = hi = k0
        ks = np.flatnonzero(known)
        if len(ks) < 2:
            return k0, k0
        n, m, rows = self.n, self.m or 0, self.rows
        states = np.array([S[k] for k in ks], dtype=np.int64).reshape(len(ks), n)
        M = rows.M[ks]
        A = -np.take_along_axis(M, rows.loc(ks[:, None], states)[:, None, :], axis=2)
        if m:
            inputs = np.array([U[k] for k in ks], dtype=np.int64).reshape(len(ks), m)
            B = -np.take_along_axis(M, rows.loc(ks[:, None], inputs)[:, None, :], axis=2)
        else:
            B = np.zeros((len(ks), n, 0))
        at = {int(k): i for i, k in enumerate(ks)}
        tol = self.tol
        # A, B of neighbours i, i+1 in ks (consecutive blocks only) agree
        step = ((np.max(np.abs(A[1:] - A[:-1]), axis=(1, 2)) <= tol)
                & (np.max(np.abs(B[1:] - B[:-1]), axis=(1, 2), initial=0.0) <= tol)
                & (np.diff(ks) == 1))
        while hi + 1 < K and (hi + 1) in at and step[at[hi + 1] - 1]:
            hi += 1
        while lo - 1 >= 0 and (lo - 1) in at and step[at[lo - 1]]:
            lo -= 1
        for k in range(lo, hi + 1):
            if k == k0:
                continue
            i = at[k]
            self.order_S[k + 1 if k > k0 else k] = S[k + 1 if k > k0 else k]
            self.order_U[k] = U[k]
            self.A[k], self.B[k] = A[i], B[i]
        return lo, hi

    # ---- alignment with the neighbour (identity when the blocks already agree)
    def _same(self, X, Y):
        return X.shape == Y.shape and bool(np.all(np.abs(X - Y) <= self.tol))

    def align_inputs(self, k, Bk, inputs, ref, neighbour=None):
        """Order of ``inputs`` (columns of Bk) matching the columns of ``ref`` (the inputs
        ``neighbour``'s)."""
        if not Bk.size or self._same(Bk, ref):
            self.order_U[k], self.B[k] = inputs, Bk
            return
        cost = np.max(np.abs(Bk[:, :, None] - ref[:, None, :]), axis=0)
        perm = _assign(cost)
        if self.by_rank and neighbour is not None and not self._matched(cost, perm):
            perm = _rank_perm(neighbour, inputs)
        self.order_U[k], self.B[k] = inputs[perm], Bk[:, perm]

    def _matched(self, cost, perm):
        """Whether the assignment ``perm`` of ``cost`` pairs every column with an equal one."""
        return bool(np.all(cost[perm, np.arange(cost.shape[1])] <= self.tol))

    def forward(self, k):
        """Block k > k0: its rows (the states of stage k+1) matched to block k-1's."""
        if self.S[k + 1] is None:
            self.split_last(k)
        Araw = self.part(k, self.rows.M[k], self.order_S[k])
        Braw = self.part(k, self.rows.M[k], self.U[k])
        Aref, Bref = self.A[k - 1], self.B[k - 1]
        if self._same(Araw, Aref) and self._same(np.sort(Braw, 1), np.sort(Bref, 1)):
            perm = np.arange(self.n)
        else:
            cost = np.max(np.abs(Araw[:, None, :] - Aref[None, :, :]), axis=2)
            if Bref.size:
                cost = cost + np.max(np.abs(np.sort(Braw, 1)[:, None, :]
                                            - np.sort(Bref, 1)[None, :, :]), axis=2)
            perm = _assign(cost)
            if self.by_rank and not self._matched(cost, perm):
                perm = _rank_perm(self.order_S[k], self.S[k + 1])
        self.order_S[k + 1] = self.S[k + 1][perm]
        self.A[k] = Araw[perm]
        self.align_inputs(k, Braw[perm], self.U[k], Bref, self.order_U[k - 1])

    def split_last(self, k):
        """The last block without a terminal seed: its new variables split into x_N and
        u_{N-1} by the coefficients the neighbour's A, B predict (D = -C A^{-1})."""
        A, B, n, m = self.A[k - 1], self.B[k - 1], self.n, self.m or 0
        if np.linalg.cond(A) > 1e10:
            raise DetectionFailure(3, "terminal-split",
                                   "cannot tell terminal states from inputs in the last block "
                                   "(A is singular); give the initial state as fixed variables")
        L = self.rows.L[k]
        D = -self.rows.columns(k, L, self.order_S[k]) @ np.linalg.inv(A)
        T = np.hstack([D, -D @ B])
        cand = self.lay.X[k]
        if len(cand) != n + m:
            raise DetectionFailure(3, "irregular-stages",
                                   f"the last block has {len(cand)} new variables, "
                                   f"expected {n} states and {m} inputs")
        cols = self.rows.columns(k, L, cand)
        target = cand[_assign(np.max(np.abs(cols[:, :, None] - T[:, None, :]), axis=0))]
        self.S[k + 1], self.U[k] = np.sort(target[:n]), np.sort(target[n:])
        _normalize(self.rows, [k], self.S)

    def backward(self, k):
        """Block k < k0: the states of stage k matched to the columns of block k+1's A."""
        M = self.M(k)
        Aref, Bref = self.A[k + 1], self.B[k + 1]
        if self.S[k] is None:
            self.split_first(M, Aref, Bref)
        else:
            Ak = self.part(k, M, self.S[k])
            if self._same(Ak, Aref):
                self.order_S[k] = self.S[k]
            else:
                cost = np.max(np.abs(Ak[:, :, None] - Aref[:, None, :]), axis=0)
                perm = _assign(cost)
                if self.by_rank and not self._matched(cost, perm):
                    perm = _rank_perm(self.order_S[k + 1], self.S[k])
                self.order_S[k] = self.S[k][perm]
        if self.order_S[k] is not None:
            self.A[k] = self.part(k, M, self.order_S[k])
        self.align_inputs(k, self.part(k, M, self.U[k]), self.U[k], Bref, self.order_U[k + 1])

    def split_first(self, M, A, B):
        """Block 0 without a fixed x_1: inputs only (x_1 eliminated), or x_1 and u_1 split by
        the neighbour's A, B."""
        n, m = self.n, self.m or 0
        others = np.setdiff1d(self.lay.V[0], self.order_S[1])
        if len(others) == m:
            self.U[0] = others             # eliminated initial state
            return
        if len(others) != n + m:
            raise DetectionFailure(3, "initial-state",
                                   f"the first block of dynamics rows has {len(others)} "
                                   f"variables besides the states it defines; expected {m} "
                                   f"inputs (initial state eliminated) or {n} states and {m} "
                                   "inputs")
        cols = self.part(0, M, others)
        T = np.hstack([A, B])
        target = others[_assign(np.max(np.abs(cols[:, :, None] - T[:, None, :]), axis=0))]
        self.order_S[0], self.U[0] = target[:n], np.sort(target[n:])


class Chain:
    """The stages read off a chain of row blocks (per stage; nothing assumes time invariance).

    ``K`` blocks (N = K + 1 knot points); ``states[k]`` the QP variables of x_{k+1} in the
    detected numbering (``None`` for an eliminated x_1); ``inputs[k]`` those of u_{k+1};
    ``blocks[k]`` the equality rows of the transition x_{k+1} -> x_{k+2}; ``A`` (K, n, n) and
    ``B`` (K, n, m) every stage's dynamics (``A[0]`` NaN for an eliminated x_1); ``Dinv``
    (K, n, n) the inverse of each block's coefficients on the states it defines
    (``f_k = Dinv_k b_rows``); ``k0`` the reference block; ``tol`` the tolerance of equality
    of blocks.
    """

    def __init__(self, reader, blocks, k0):
        self.K, self.n, self.m = reader.K, reader.n, reader.m or 0
        self.states, self.inputs = reader.order_S, reader.order_U
        self.blocks = [np.asarray(b) for b in blocks]
        self.A, self.B, self.k0, self.tol = reader.A, reader.B, k0, reader.tol
        rows = reader.rows
        ks = np.arange(self.K)
        nxt = np.array(self.states[1:])
        D = np.take_along_axis(rows.L, rows.loc(ks[:, None], nxt)[:, None, :], axis=2)
        self.Dinv = _inverse(D)
        self.variation = time_variation(self)


def _reference_block(lay):
    known = [s is not None for s in lay.S]
    cand = [k for k in range(lay.K) if known[k] and known[k + 1] and lay.U[k] is not None]
    if not cand:
        raise DetectionFailure(2, "too-few-stages", "no block of dynamics rows with known "
                                                    "states on both sides")
    mid = (lay.K - 1) / 2.0
    return min(cand, key=lambda k: (abs(k - mid), k))


def read_chain(E, blocks, start=None, end=None, fixed=None, leaf=None):
    """Read the chain ``blocks`` (time order) stage by stage; returns a :class:`Chain`.

    Time-varying blocks are read twice: aligned by their values and by the QP's variable
    order (:class:`_Reader`); the second reading is kept unless it makes more transitions'
    A or more transitions' B differ from the reference block (a problem time-varying in one
    transition keeps the others' numbering)."""
    chain = _read(E, blocks, start, end, fixed, leaf, by_rank=False)
    if chain.variation is None:
        return chain
    try:
        ranked = _read(E, blocks, start, end, fixed, leaf, by_rank=True)
    except DetectionFailure:
        return chain
    (a, b), (a0, b0) = _varying_transitions(ranked), _varying_transitions(chain)
    return ranked if a <= a0 and b <= b0 else chain


def _read(E, blocks, start, end, fixed, leaf, by_rank):
    lay = stage_layers(E, blocks, start, end, fixed, leaf)
    k0 = _reference_block(lay)
    rd = _Reader(E, blocks, lay, by_rank)
    _normalize(rd.rows, [k for k in range(lay.K) if lay.S[k + 1] is not None], lay.S)
    rd.reference(k0)
    lo, hi = rd.agreeing_run(k0)
    for k in range(hi + 1, lay.K):
        rd.forward(k)
    for k in range(lo - 1, -1, -1):
        rd.backward(k)
    return Chain(rd, blocks, k0)


def _transition_errors(chain):
    """Per transition, the largest difference of A_k and of B_k from the reference block's."""
    dA = np.abs(chain.A - chain.A[chain.k0])
    errA = np.max(np.where(np.isnan(dA), 0.0, dA), axis=(1, 2))
    errB = (np.max(np.abs(chain.B - chain.B[chain.k0]), axis=(1, 2)) if chain.B.size
            else np.zeros(chain.K))
    return errA, errB


def _varying_transitions(chain):
    """How many transitions' A and how many transitions' B differ from the reference's."""
    errA, errB = _transition_errors(chain)
    return int(np.count_nonzero(errA > chain.tol)), int(np.count_nonzero(errB > chain.tol))


def time_variation(chain):
    """Where the stages' dynamics differ from the reference block's: ``None`` when every
    block agrees, else ``(k, what, difference)`` for the first transition that does not."""
    errA, errB = _transition_errors(chain)
    bad = np.flatnonzero((errA > chain.tol) | (errB > chain.tol))
    if not len(bad):
        return None
    k = int(bad[0])
    return k, "A" if errA[k] > chain.tol else "B", float(max(errA[k], errB[k]))
