"""Recovering the stage chain of an MPC problem from the equality rows of a QP.

Two steps, see docs/detection.md:

1. *Peel* (structure only): starting from a seed set of state variables at one end of the
   horizon, the equality rows touching the current state layer form the next block of
   dynamics rows; the variables they add and that appear in rows not yet used form the next
   state layer. The result is the sequence of row blocks R_1, ..., R_K in time order.
2. *Align* (numbers): in each block the rows are normalized by the inverse of their
   coefficient matrix on the states they define, giving x_{k+1} - A_k x_k - B_k u_k = f_k.
   The states of consecutive stages are paired at one block (signatures of their rows and
   columns, then an assignment on |A|), and the pairing is propagated along the chain by
   matching rows and columns of A_k and B_k to those of A and B (Hungarian assignment). Every
   block must reproduce A and B to a relative tolerance: the dynamics are time-invariant.
"""

import numpy as np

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


def _vars_of_rows(E, rows):
    if len(rows) == 0:
        return np.zeros(0, dtype=np.int64)
    parts = [E.indices[E.indptr[r]:E.indptr[r + 1]] for r in rows]
    return np.unique(np.concatenate(parts))


def _rows_of_vars(Ec, cols):
    if len(cols) == 0:
        return np.zeros(0, dtype=np.int64)
    parts = [Ec.indices[Ec.indptr[c]:Ec.indptr[c + 1]] for c in cols]
    return np.unique(np.concatenate(parts))


def peel(E, Ec, multi, single_rows_of_var, seed, n):
    """Row blocks of the chain, in peel order, starting from the state layer ``seed``.

    ``multi`` marks equality rows with two or more variables; single-variable rows are used
    only to complete a block that has fewer than ``n`` rows (an eliminated initial state whose
    dynamics rows reduce to ``x_2,i = c_i``). Returns a list of row-index arrays, or raises
    :class:`DetectionFailure`.
    """
    me, nv = E.shape
    used = ~multi.copy()
    single_used = set()
    assigned = np.zeros(nv, dtype=bool)
    cur = np.asarray(seed, dtype=np.int64)
    assigned[cur] = True
    blocks = []
    while len(cur):
        rows = _rows_of_vars(Ec, cur)
        rows = rows[~used[rows]]
        if len(rows) == 0:
            break
        if len(rows) < n:
            extra = []
            for v in cur:
                for r in single_rows_of_var.get(int(v), ()):
                    if r not in single_used:
                        extra.append(r)
                        single_used.add(r)
                        break
            rows = np.concatenate([rows, np.asarray(extra, dtype=np.int64)])
        used[rows] = True
        W = _vars_of_rows(E, rows)
        W = W[~assigned[W]]
        assigned[W] = True
        free_rows = np.flatnonzero(~used)
        later = np.zeros(nv, dtype=bool)
        if len(free_rows):
            later[_vars_of_rows(E, free_rows)] = True
        for v in W:
            if any(r not in single_used for r in single_rows_of_var.get(int(v), ())):
                later[v] = True
        blocks.append(np.sort(rows))
        cur = W[later[W]]
    left = np.flatnonzero(multi & ~used)
    if len(left):
        raise DetectionFailure(1, "chain", f"equality rows {_short(left)} are not reached from the "
                                           "state layer at the end of the horizon: they do not "
                                           "form a chain of stages")
    return blocks


def _short(idx, k=5):
    idx = list(map(int, idx))
    return str(idx[:k])[:-1] + (", ...]" if len(idx) > k else "]")


def _transition(k):
    """Block k of the chain (0-based) in the user's terms: the transition x_{k+1} -> x_{k+2}."""
    return f"x_{k + 1} -> x_{k + 2}"


def _multiset_equal(a, b, scale):
    if a is None or b is None:
        return True
    if a.shape != b.shape:
        return False
    return bool(np.all(np.abs(a - b) <= TOL * scale))


def _assign(cost):
    from scipy.optimize import linear_sum_assignment   # imported on first detection only

    r, c = linear_sum_assignment(cost)
    return r, c


class Chain:
    """Aligned chain: stage-ordered variable indices, A, B and the row blocks.

    Attributes
    ----------
    K : int          number of dynamics blocks (N = K + 1 knot points)
    n, m : int
    states : list of K+1 arrays (n,) of variable indices (``None`` for an eliminated x_1)
    inputs : list of K arrays (m,)
    blocks : list of K arrays of equality-row indices, ordered so that ``D_k = E[rows, states[k+1]]``
    A, B : dynamics
    """


def _dense_rows(E, rows):
    return E[rows].toarray()


def align(E, blocks, start=None, end=None):
    """Align the chain ``blocks`` (time order) and return a :class:`Chain`."""
    K = len(blocks)
    me, nv = E.shape
    if K < 2:
        raise DetectionFailure(2, "too-few-stages", f"{K} block of dynamics rows found; at least 2 "
                                                    "(N >= 3 knot points) are needed to tell "
                                                    "time-invariant dynamics")
    V = [_vars_of_rows(E, rows) for rows in blocks]
    owner_count = np.zeros(nv, dtype=np.int64)
    first_owner = np.full(nv, -1)
    for k, vk in enumerate(V):
        twice = vk[owner_count[vk] > 0]
        if len(twice):
            bad = twice[first_owner[twice] != k - 1]
            if len(bad):
                raise failure_naming(2, "stage-coupling",
                                     "variable {variable} appears in the dynamics rows of "
                                     f"{_transition(int(first_owner[bad[0]]))} and "
                                     f"{_transition(k)}, which are not consecutive", bad[0])
        owner_count[vk] += 1
        first_owner[vk[first_owner[vk] < 0]] = k
    if np.any(owner_count > 2):
        v = int(np.flatnonzero(owner_count > 2)[0])
        raise failure_naming(2, "stage-coupling", "variable {variable} appears in the dynamics "
                                                  "rows of more than two stages", v)
    I = [np.intersect1d(V[k], V[k + 1]) for k in range(K - 1)]
    n = len(I[0])
    for k, Ik in enumerate(I):
        if len(Ik) != n:
            raise DetectionFailure(2, "irregular-stages",
                                   f"stage {k + 2} has {len(Ik)} states shared by its two blocks of "
                                   f"dynamics rows, stage 2 has {n}")
    for k, rows in enumerate(blocks):
        if len(rows) != n:
            raise DetectionFailure(2, "irregular-stages",
                                   f"the transition {_transition(k)} has {len(rows)} dynamics "
                                   f"rows, expected {n} (one per state)")
    S = [None] * (K + 1)
    for k in range(1, K):
        S[k] = I[k - 1]
    if start is not None:
        S[0] = np.sort(np.asarray(start, dtype=np.int64))
    if end is not None:
        S[K] = np.sort(np.asarray(end, dtype=np.int64))
    for k in (0, K):
        if S[k] is not None and len(S[k]) != n:
            raise DetectionFailure(2, "irregular-stages",
                                   f"stage {k + 1} has {len(S[k])} states, stage 2 has {n}")
    X = []
    for k in range(K):
        x = V[k]
        if k > 0:
            x = np.setdiff1d(x, I[k - 1])
        if k < K - 1:
            x = np.setdiff1d(x, I[k])
        X.append(x)
    U = [None] * K
    for k in range(K):
        x = X[k]
        if k == 0 and S[0] is not None:
            if not np.all(np.isin(S[0], x)):
                raise DetectionFailure(2, "initial-state", "the initial state does not appear in "
                                                           "the first block of dynamics rows")
            x = np.setdiff1d(x, S[0])
        if k == K - 1 and S[K] is not None:
            if not np.all(np.isin(S[K], x)):
                raise DetectionFailure(2, "chain", "the terminal state does not appear in the "
                                                   "last block of dynamics rows")
            x = np.setdiff1d(x, S[K])
        if (0 < k < K - 1) or (k == 0 and S[0] is not None) or (k == K - 1 and S[K] is not None):
            U[k] = x
    ms = {len(U[k]) for k in range(K) if U[k] is not None}
    if len(ms) > 1:
        raise DetectionFailure(2, "irregular-stages", "the number of inputs differs between "
                                                      f"stages ({sorted(ms)})")
    m = ms.pop() if ms else None

    rows_local = [_dense_rows(E, rows) for rows in blocks]

    def normalized(k, next_states):
        """Rows of block k divided by D = E[rows, next_states]: returns (M, D)."""
        D = rows_local[k][:, next_states]
        if D.shape[0] != D.shape[1] or np.linalg.cond(D) > 1e12:
            raise DetectionFailure(2, "dynamics-rows",
                                   f"the dynamics rows of {_transition(k)} do not determine "
                                   f"x_{k + 2} (singular coefficient matrix)")
        return np.linalg.solve(D, rows_local[k]), D

    known = [S[k] is not None for k in range(K + 1)]
    cand = [k for k in range(K) if known[k] and known[k + 1] and U[k] is not None]
    if not cand:
        raise DetectionFailure(2, "too-few-stages", "no block of dynamics rows with known states on "
                                                    "both sides")
    mid = (K - 1) / 2.0
    k0 = min(cand, key=lambda k: (abs(k - mid), k))

    order_S = [None] * (K + 1)
    order_U = [None] * K
    Mk = [None] * K
    Dk = [None] * K

    # ---- pairing at block k0: which state of stage k0+1 is which state of stage k0
    M0, _ = normalized(k0, S[k0 + 1])
    A0 = -M0[:, S[k0]]
    B0 = -M0[:, U[k0]]
    scale = max(1.0, float(np.max(np.abs(M0))))
    sig_next = [(np.sort(A0[i]), np.sort(B0[i])) for i in range(n)]
    # signatures of S[k0]: its own defining row (block k0-1) and its column in block k0
    sig_prev_def = [None] * n
    if k0 >= 1 and known[k0 - 1] and U[k0 - 1] is not None:
        Mp, _ = normalized(k0 - 1, S[k0])
        Ap, Bp = -Mp[:, S[k0 - 1]], -Mp[:, U[k0 - 1]]
        sig_prev_def = [(np.sort(Ap[i]), np.sort(Bp[i])) for i in range(n)]
    elif k0 >= 1 and S[k0 - 1] is None and k0 - 1 == 0:
        Mp, _ = normalized(k0 - 1, S[k0])
        others = np.setdiff1d(V[k0 - 1], S[k0])
        if len(others) == (m or 0):  # eliminated initial state: inputs only
            Bp = -Mp[:, others]
            sig_prev_def = [(None, np.sort(Bp[i])) for i in range(n)]
    col_prev = [np.sort(A0[:, j]) for j in range(n)]
    col_next = [None] * n
    if k0 + 1 < K and known[k0 + 2] and U[k0 + 1] is not None:
        Mn, _ = normalized(k0 + 1, S[k0 + 2])
        An = -Mn[:, S[k0 + 1]]
        col_next = [np.sort(An[:, i]) for i in range(n)]
    mismatch = np.zeros((n, n))
    for i in range(n):          # i: variable of S[k0+1] (row of A0)
        for j in range(n):      # j: variable of S[k0]
            bad = 0
            a_prev, b_prev = sig_prev_def[j] if sig_prev_def[j] is not None else (None, None)
            if not _multiset_equal(sig_next[i][0], a_prev, scale):
                bad += 1
            if not _multiset_equal(sig_next[i][1], b_prev, scale):
                bad += 1
            if not _multiset_equal(col_next[i], col_prev[j], scale):
                bad += 1
            mismatch[i, j] = bad
    amax = max(float(np.max(np.abs(A0))), 1e-300)
    cost = 1e3 * mismatch - np.abs(A0) / amax
    r, c = _assign(cost)
    # state numbering: the order of S[k0] by variable index; S[k0+1] follows the pairing
    perm_next = np.empty(n, dtype=np.int64)
    perm_next[c] = r        # state j of S[k0] <-> row r of A0
    order_S[k0] = S[k0]
    order_S[k0 + 1] = S[k0 + 1][perm_next]
    Mk[k0], Dk[k0] = normalized(k0, order_S[k0 + 1])
    order_U[k0] = U[k0]
    A = -Mk[k0][:, order_S[k0]]
    B = -Mk[k0][:, order_U[k0]]
    scale = max(1.0, float(np.max(np.abs(A))), float(np.max(np.abs(B))) if B.size else 1.0)
    tol = TOL * scale

    def check(k, M, prev_states, inputs):
        errA = float(np.max(np.abs(-M[:, prev_states] - A))) if prev_states is not None else 0.0
        errB = float(np.max(np.abs(-M[:, inputs] - B))) if B.size else 0.0
        if errA > tol or errB > tol:
            raise DetectionFailure(3, "time-varying-dynamics",
                                   f"the dynamics of the transition {_transition(k)} differ from "
                                   f"those of {_transition(k0)} (max difference "
                                   f"{max(errA, errB):.3g} in {'A' if errA > tol else 'B'})")
        used = np.concatenate([x for x in (prev_states, inputs) if x is not None] +
                              [Mk_next_states[k]])
        rest = np.setdiff1d(np.arange(M.shape[1]), used)
        if len(rest) and float(np.max(np.abs(M[:, rest]))) > tol:
            raise DetectionFailure(3, "stage-coupling", f"the dynamics rows of {_transition(k)} "
                                                        "touch variables of other stages")

    Mk_next_states = [None] * K
    Mk_next_states[k0] = order_S[k0 + 1]
    check(k0, Mk[k0], order_S[k0], order_U[k0])

    # ---- forward: blocks k0+1 .. K-1
    for k in range(k0 + 1, K):
        prev = order_S[k]
        if S[k + 1] is not None:
            M, _ = normalized(k, S[k + 1])
            Ak = -M[:, prev]
            inputs = U[k]
            Bk = -M[:, inputs]
            cost = np.max(np.abs(Ak[:, None, :] - A[None, :, :]), axis=2)
            if B.size:
                cost = cost + np.max(np.abs(np.sort(Bk, axis=1)[:, None, :]
                                            - np.sort(B, axis=1)[None, :, :]), axis=2)
            r, c = _assign(cost)
            perm = np.empty(n, dtype=np.int64)
            perm[c] = r
            order_S[k + 1] = S[k + 1][perm]
        else:
            # last block, terminal states unknown: D = -E[rows, prev] A^{-1}
            if np.linalg.cond(A) > 1e10:
                raise DetectionFailure(3, "terminal-split",
                                       "cannot tell terminal states from inputs in the last block "
                                       "(A is singular); give the initial state as fixed variables")
            Cs = rows_local[k][:, prev]
            D = -Cs @ np.linalg.inv(A)
            T = np.hstack([D, -D @ B])
            cand_vars = X[k]
            if len(cand_vars) != n + (m or 0):
                raise DetectionFailure(3, "irregular-stages",
                                       f"the last block has {len(cand_vars)} new variables, "
                                       f"expected {n} states and {m} inputs")
            cols = rows_local[k][:, cand_vars]
            cost = np.max(np.abs(cols[:, :, None] - T[:, None, :]), axis=0)
            r, c = _assign(cost)
            target = np.empty(n + m, dtype=np.int64)
            target[c] = cand_vars[r]
            order_S[k + 1] = target[:n]
            U[k] = np.sort(target[n:])
        M, D = normalized(k, order_S[k + 1])
        Bk = -M[:, U[k]]
        if B.size:
            cost = np.max(np.abs(Bk[:, :, None] - B[:, None, :]), axis=0)
            r, c = _assign(cost)
            ou = np.empty(m, dtype=np.int64)
            ou[c] = U[k][r]
            order_U[k] = ou
        else:
            order_U[k] = U[k]
        Mk[k], Dk[k] = M, D
        Mk_next_states[k] = order_S[k + 1]
        check(k, M, prev, order_U[k])

    # ---- backward: blocks k0-1 .. 0
    for k in range(k0 - 1, -1, -1):
        M, D = normalized(k, order_S[k + 1])
        Mk[k], Dk[k] = M, D
        Mk_next_states[k] = order_S[k + 1]
        if S[k] is not None:
            Ak = -M[:, S[k]]
            cost = np.max(np.abs(Ak[:, :, None] - A[:, None, :]), axis=0)
            r, c = _assign(cost)
            os_ = np.empty(n, dtype=np.int64)
            os_[c] = S[k][r]
            order_S[k] = os_
            inputs = U[k]
        else:
            others = np.setdiff1d(V[k], order_S[k + 1])
            if len(others) == m:
                order_S[k] = None      # eliminated initial state
                inputs = others
            elif len(others) == n + m:
                T = np.hstack([A, B])
                cols = -M[:, others]
                cost = np.max(np.abs(cols[:, :, None] - T[:, None, :]), axis=0)
                r, c = _assign(cost)
                target = np.empty(n + m, dtype=np.int64)
                target[c] = others[r]
                order_S[k] = target[:n]
                inputs = np.sort(target[n:])
            else:
                raise DetectionFailure(3, "initial-state",
                                       f"the first block of dynamics rows has {len(others)} "
                                       f"variables besides the states it defines; expected {m} "
                                       f"inputs (initial state eliminated) or {n} states and {m} "
                                       "inputs")
            U[k] = inputs
        Bk = -M[:, inputs]
        if B.size:
            cost = np.max(np.abs(Bk[:, :, None] - B[:, None, :]), axis=0)
            r, c = _assign(cost)
            ou = np.empty(m, dtype=np.int64)
            ou[c] = inputs[r]
            order_U[k] = ou
        else:
            order_U[k] = inputs
        check(k, M, order_S[k], order_U[k])

    chain = Chain()
    chain.K, chain.n, chain.m = K, n, m
    chain.states = order_S
    chain.inputs = order_U
    chain.A, chain.B = A, B
    # Dynamics rows in the order matching D's rows; D_k maps normalized duals back.
    chain.blocks = [np.asarray(rows) for rows in blocks]
    chain.D = Dk
    return chain
