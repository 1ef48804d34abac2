"""The detector's map from a QP's vectors to the MPC data, as one sparse affine map.

:meth:`MPCStructure.update` re-reads ``q, h, b, lb, ub`` on every call (index maps, the
tightest source of every bound, x_1's rows folded into the costs and halfspaces). For a
family of QPs whose vectors are affine functions of a parameter vector ``p`` (CVXPY's DPP
problems: :mod:`tinympc.cvxpy_plugin.codegen`), the MPC data is then an affine function of
``p`` too, as long as every bound keeps the source it has (a bound that is the tighter of
two sources is piecewise affine). :func:`linearize` reads that map off once, column by
column, from the detector's own per-call map (:meth:`MPCStructure.stage_vectors`), and
checks it at random parameter values: ``MPC data = offset + M p`` with ``M`` sparse, the
map generated C code applies (``tinympc_set_params``) without Python.

The MPC data is one vector, the :data:`BLOCKS` one after the other (each row-major,
stage-major as in the C core): ``x0`` (n), ``q`` (N, n), ``r`` (N-1, m), ``x_min``,
``x_max`` (N, n), ``u_min``, ``u_max`` (N-1, m), ``x_h`` (N, p_x), ``u_h`` (N-1, p_u) and
``f`` (N-1, n).
"""

import numpy as np
import scipy.sparse as sp

from ..errors import DataError, NotMPCStructuredError

BLOCKS = ("x0", "q", "r", "x_min", "x_max", "u_min", "u_max", "x_h", "u_h", "f")

#: Relative size below which a difference of two evaluations is rounding, not a slope.
ROUNDING = 1e-13
#: Relative agreement required between the map and the detector at the checking points.
AGREEMENT = 1e-8


def layout(N, n, m, px, pu):
    """``{block: slice}`` of the MPC data vector."""
    sizes = dict(x0=n, q=N * n, r=(N - 1) * m, x_min=N * n, x_max=N * n, u_min=(N - 1) * m,
                 u_max=(N - 1) * m, x_h=N * px, u_h=(N - 1) * pu, f=(N - 1) * n)
    out, start = {}, 0
    for name in BLOCKS:
        out[name] = slice(start, start + sizes[name])
        start += sizes[name]
    return out


def flatten(data, x0):
    """The MPC data vector of ``(data, x0)`` (:meth:`MPCStructure.stage_vectors`)."""
    parts = dict(x0=x0, q=data["q"], r=data["r"], x_min=data["x_min"], x_max=data["x_max"],
                 u_min=data["u_min"], u_max=data["u_max"], x_h=data["x_halfspaces"][1],
                 u_h=data["u_halfspaces"][1], f=data["f"])
    return np.concatenate([np.ravel(np.asarray(parts[k], dtype=np.float64)) for k in BLOCKS])


class AffineMap:
    """``data = offset + M @ p`` on the MPC data vector (:func:`layout`).

    ``M`` is CSR (rows: data entries, columns: parameter entries); ``offset`` holds the
    constant part, ``+-inf`` for an entry that is always unbounded (its row of ``M`` is
    empty). ``parameters``: ``(name, first column, size, shape)`` of each parameter, for
    the generated header (set by the caller that knows them)."""

    def __init__(self, M, offset, blocks, parameters=()):
        self.M = sp.csr_array(M)
        self.offset = np.asarray(offset, dtype=np.float64)
        self.blocks = blocks
        self.parameters = tuple(parameters)

    def __call__(self, p):
        return self.offset + self.M @ np.asarray(p, dtype=np.float64)

    def live(self, name):
        """True when block ``name`` depends on the parameters."""
        rows = self.blocks[name]
        return bool(np.any(np.diff(self.M.indptr)[rows] > 0))

    def columns_of(self, name):
        """Parameter entries that block ``name`` depends on."""
        sub = self.M[self.blocks[name]]
        return np.unique(sub.indices)


def _slopes(base, probe):
    """The column of one unit step (``None`` where it is not a slope: an entry infinite at
    one point only)."""
    inf_b, inf_p = ~np.isfinite(base), ~np.isfinite(probe)
    if np.any(inf_b != inf_p) or np.any(base[inf_b] != probe[inf_b]):
        return None
    d = np.where(inf_b, 0.0, probe - np.where(inf_b, 0.0, base))
    scale = np.maximum(1.0, np.maximum(np.abs(np.where(inf_b, 0, base)),
                                       np.abs(np.where(inf_b, 0, probe))))
    d[np.abs(d) <= ROUNDING * scale] = 0.0
    return d


#: Scalings of the Parameters' values at which :func:`linearize` checks its map.
CHECK_SCALES = (0.5, 0.1, 0.01, -1.0, 2.0, 10.0)


def _misses(want, got):
    """Where the map's data ``got`` misses the detector's ``want``."""
    with np.errstate(invalid="ignore"):
        return ~(((~np.isfinite(want)) & (want == got))
                 | (np.abs(want - got) <= AGREEMENT * np.maximum(1.0, np.abs(want))))


def _culprits(evaluate, amap, p0, p, consistent):
    """The parameter entries that alone, moved from ``p0`` to ``p``, make the map miss the
    detector: the Parameters to name (the map's row at the miss depends on those that set
    the bound at ``p0``, not on the one that takes over: x0 was named for a bound xb)."""
    found = []
    for j in np.flatnonzero(p != p0).tolist():
        q = p0.copy()
        q[j] = p[j]
        if consistent is not None and not consistent(q):
            continue
        try:
            want = evaluate(q)
        except (DataError, NotMPCStructuredError):
            continue
        if np.any(_misses(want, amap(q))):
            found.append(j)
    return found


def linearize(evaluate, p0, name_of, blocks, seed=0, checks=3, consistent=None):
    """The affine map ``p -> evaluate(p)`` (an MPC data vector) around ``p0``.

    Parameters
    ----------
    evaluate : callable
        ``p -> `` MPC data vector (:func:`flatten` of the detector's data for the QP
        vectors of ``p``).
    p0 : ndarray
        The parameter values at which the map is read (finite).
    name_of : callable
        ``j -> `` the user's name of parameter entry ``j`` (for the errors).
    blocks : dict
        :func:`layout` of the data vector.
    checks : int
        Random points (``p0 + (1 + |p0|) * N(0, 1)``) at which the map must reproduce the
        detector, after the points ``s * p0`` for ``s`` in :data:`CHECK_SCALES` (a bound
        Parameter of 2 competing with a constant bound of 1 switches source only below 1,
        which three random points had missed).
    consistent : callable, optional
        ``p -> `` whether the data at ``p`` are consistent (bounds that can hold): a checking
        point where they are not is skipped (the problem is infeasible there, and the stage-1
        box of crossed bounds on x_1 is kept valid by a clip, not by the map).

    Raises
    ------
    NotMPCStructuredError
        ``not-affine`` when a parameter entry moves an entry between finite and infinite,
        or when the map misses the detector at a checking point (a bound that is the
        tighter of two sources, one of them moved by a parameter).
    """
    p0 = np.asarray(p0, dtype=np.float64)
    base = evaluate(p0)
    cols = []
    for j in range(p0.size):
        p = p0.copy()
        p[j] += 1.0
        d = _slopes(base, evaluate(p))
        if d is None:
            raise NotMPCStructuredError(
                "not-affine", f"the Parameter {name_of(j)} makes an entry of the MPC data "
                              "switch between finite and infinite: its data must stay finite")
        cols.append(sp.csc_array(d[:, None]))
    M = (sp.hstack(cols, format="csr") if cols else sp.csr_array((base.size, 0)))
    M.eliminate_zeros()
    finite = np.isfinite(base)
    offset = np.where(finite, base - np.where(finite, M @ p0, 0.0), base)
    amap = AffineMap(M, offset, blocks)
    rng = np.random.default_rng(seed)
    points = [s * p0 for s in CHECK_SCALES if np.any(p0)]
    points += [p0 + (1.0 + np.abs(p0)) * rng.standard_normal(p0.size) for _ in range(checks)]
    for p in points:
        if consistent is not None and not consistent(p):
            continue
        try:
            want = evaluate(p)
        except (DataError, NotMPCStructuredError):
            continue     # e.g. a crossed box at a random point: no data to compare with
        bad = _misses(want, amap(p))
        if np.any(bad):
            row = int(np.flatnonzero(bad)[0])
            names = sorted({name_of(j) for j in _culprits(evaluate, amap, p0, p, consistent)}
                           or {name_of(int(j)) for j in M[[row]].indices}
                           or {name_of(j) for j in range(p0.size)})
            raise NotMPCStructuredError(
                "not-affine", f"the MPC data is not an affine function of the Parameter(s) "
                              f"{', '.join(names[:3])}: a bound set by a Parameter competes "
                              "with another bound on the same variable (the tighter of the "
                              "two is taken), so it cannot be generated as one map")
    evaluate(p0)         # leave the structure at the parameter values it was read at
    return amap
