"""Standard-form QP data, validated and normalized, and its structural fingerprint.

    minimize 1/2 v'P v + q'v   s.t.  G v <= h,  A v = b,  lb <= v <= ub

Matrices may be dense or ``scipy.sparse``; vectors may be ``None`` (no constraint).
"""

import numpy as np
import scipy.sparse as sp

from ..errors import DataError


def _matrix(name, M, ncols):
    if M is None:
        return sp.csr_matrix((0, ncols))
    if sp.issparse(M):
        M = sp.csr_matrix(M, dtype=np.float64, copy=True)   # canonicalized below: not the caller's
    else:
        try:
            M = np.asarray(M, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise DataError(name, f"cannot be converted to a float matrix ({exc})") from None
        if M.ndim == 1:
            M = M.reshape(1, -1)
        if M.ndim != 2:
            raise DataError(name, f"must be a matrix, got {M.ndim} dimensions")
        M = sp.csr_matrix(M)
    if M.shape[1] != ncols:
        raise DataError(name, f"has {M.shape[1]} columns, expected {ncols} (the number of variables)")
    if not np.all(np.isfinite(M.data)):
        raise DataError(name, "contains NaN or inf")
    M.sum_duplicates()
    M.eliminate_zeros()
    M.sort_indices()
    return M


def _symmetric_part(P):
    """``(P + P')/2`` of a canonical CSR matrix that the caller owns (:func:`_matrix`'s copy).
    A ``P`` that is symmetric bit for bit (the usual QP) is its own symmetric part exactly
    (``(p + p)/2 = p`` short of overflow): ``P`` itself, without the sparse sum; else a new
    matrix."""
    Pt = P.T.tocsr()
    if (np.array_equal(Pt.indptr, P.indptr) and np.array_equal(Pt.indices, P.indices)
            and np.array_equal(Pt.data, P.data)
            and (not P.nnz or float(np.max(np.abs(P.data))) <= 1e300)):
        return P
    S = sp.csr_matrix(0.5 * (P + Pt))
    S.eliminate_zeros()
    return S


def _vector(name, v, size, default, allow_pos_inf=False, allow_neg_inf=False):
    if v is None:
        return np.full(size, default, dtype=np.float64)
    try:
        v = np.array(v, dtype=np.float64).reshape(-1)     # a copy: the caller may change v
    except (TypeError, ValueError) as exc:
        raise DataError(name, f"cannot be converted to a float vector ({exc})") from None
    if v.shape != (size,):
        raise DataError(name, f"has {v.size} entries, expected {size}")
    if np.isfinite(v).all():
        return v
    if np.isnan(v).any():
        raise DataError(name, "contains NaN")
    if not allow_pos_inf and (v == np.inf).any():
        raise DataError(name, "contains +inf")
    if not allow_neg_inf and (v == -np.inf).any():
        raise DataError(name, "contains -inf")
    return v


class QPData:
    """A validated QP: ``P`` (symmetric CSR), ``G``, ``A`` (CSR) and dense vectors."""

    def __init__(self, P, q, G=None, h=None, A=None, b=None, lb=None, ub=None):
        if P is None:
            raise DataError("P", "is required")
        nv = P.shape[0] if hasattr(P, "shape") and len(P.shape) == 2 else np.asarray(P).shape[0]
        if hasattr(P, "shape") and len(P.shape) == 2 and P.shape[0] != P.shape[1]:
            raise DataError("P", f"must be square, got shape {P.shape}")
        self.nv = nv
        P = _matrix("P", P, nv)
        if P.shape[0] != nv:
            raise DataError("P", f"must be square, got shape {P.shape}")
        self.P = _symmetric_part(P)
        self.G = _matrix("G", G, nv)
        self.A = _matrix("A", A, nv)
        if (G is None) != (h is None):
            raise DataError("h" if h is None else "G", "G and h must be given together")
        if (A is None) != (b is None):
            raise DataError("b" if b is None else "A", "A and b must be given together")
        self.set_vectors(q, h, b, lb, ub)

    def set_vectors(self, q, h, b, lb, ub):
        """Validate and store the vectors (the data that may change between MPC steps)."""
        self.q = _vector("q", q, self.nv, 0.0)
        self.h = _vector("h", h, self.G.shape[0], np.inf, allow_pos_inf=True)
        self.b = _vector("b", b, self.A.shape[0], 0.0)
        self.lb = _vector("lb", lb, self.nv, -np.inf, allow_neg_inf=True)
        self.ub = _vector("ub", ub, self.nv, np.inf, allow_pos_inf=True)
        bad = np.flatnonzero(self.lb > self.ub)
        if bad.size:
            j = bad[0]
            raise DataError("lb", f"exceeds ub at variable {j} ({self.lb[j]:g} > {self.ub[j]:g})")

    def csc(self, name):
        """The matrix ``name`` (``"P"``, ``"G"`` or ``"A"``) in CSC, converted once (the
        matrices of a QPData never change; only its vectors do)."""
        kept = self.__dict__.setdefault("_csc", {})
        if name not in kept:
            kept[name] = getattr(self, name).tocsc()
        return kept[name]

    def store_vectors(self, q, h, b, lb, ub):
        """Store float64 vectors of the right sizes as they are (no checks): for vectors an
        adapter computed itself from validated data (a generated parameter map)."""
        self.q, self.h, self.b, self.lb, self.ub = q, h, b, lb, ub

    def set_b(self, b):
        """Replace only ``b`` (validated)."""
        self.b = _vector("b", b, self.A.shape[0], 0.0)

    def objective(self, v):
        """The QP's own objective 1/2 v'Pv + q'v."""
        return float(0.5 * v @ (self.P @ v) + self.q @ v)


def _matrix_parts(M):
    """What identifies a matrix: its kind, shape and dtypes (small) and its arrays (the
    caller's own, not copied)."""
    if M is None:
        return ("none",), ()
    if sp.issparse(M):
        if M.format not in ("csr", "csc"):
            M = M.tocsr()
        arrays = (M.indptr, M.indices, M.data)
        return (M.format, M.shape, M.indptr.dtype, M.indices.dtype, M.data.dtype), arrays
    M = np.asarray(M, dtype=np.float64)
    return ("dense", M.shape), (M,)


def _vector_parts(h, lb, ub):
    """Which entries of h, lb, ub are finite and which variables have lb == ub."""
    h, lb, ub = (None if v is None else np.asarray(v, dtype=np.float64).reshape(-1)
                 for v in (h, lb, ub))
    parts = [(("none",), ()) if v is None else ((v.size,), (np.isfinite(v),))
             for v in (h, lb, ub)]
    if lb is not None and ub is not None and lb.shape == ub.shape:
        parts.append(((lb.size,), (lb == ub,)))
    return parts


def _bytes(a):
    return a if isinstance(a, bytes) else np.ascontiguousarray(a).tobytes()


class Fingerprint:
    """The structure of a QP, compared exactly (see :func:`fingerprint`).

    Hashable (by kinds, shapes and dtypes: cheap) and equal to another exactly when the
    values and sparsity of ``P``, ``G``, ``A`` (their arrays, bit for bit) and the patterns of
    ``h``, ``lb``, ``ub`` are the same. A *probe* (``copy=False``) refers to the caller's
    arrays, for a look-up that copies nothing; :meth:`frozen` (and ``copy=True``, the
    default) holds copies, so that changing the caller's arrays afterwards does not change
    it: a cache keeps only frozen fingerprints.
    """

    __slots__ = ("_static", "_data", "_hash")

    def __init__(self, P, G, A, h=None, lb=None, ub=None, copy=True):
        parts = [_matrix_parts(P), _matrix_parts(G), _matrix_parts(A)] + _vector_parts(h, lb, ub)
        self._static = tuple(p[0] for p in parts)
        self._hash = hash(self._static)
        self._data = tuple(a for p in parts for a in p[1])
        if copy:
            self._data = tuple(map(_bytes, self._data))

    def frozen(self):
        """This fingerprint holding its own copies of the arrays (as bytes)."""
        out = Fingerprint.__new__(Fingerprint)
        out._static, out._hash = self._static, self._hash
        out._data = tuple(map(_bytes, self._data))
        return out

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        if not isinstance(other, Fingerprint):
            return NotImplemented
        return (self._static == other._static and len(self._data) == len(other._data)
                and all(_bytes(a) == _bytes(b) for a, b in zip(self._data, other._data)))

    def __repr__(self):
        return f"Fingerprint({self._static!r})"


_F64 = np.dtype(np.float64)


def given_arrays(P, G, A, h=None, lb=None, ub=None, q=None):
    """``(static, arrays)``: the types, shapes and dtypes of ``P``, ``G``, ``A`` (CSC/CSR or
    C-contiguous float64 ndarrays) and the shapes of the float64 vectors ``h``, ``lb``,
    ``ub``, ``q``, and their arrays (the caller's own); ``None`` for other inputs. Two calls
    with equal statics and arrays equal bit for bit have equal fingerprints (the vectors'
    finite patterns are then equal too) and the same ``q``, ``h``, ``lb``, ``ub``: the cheap
    check of a repeated call (:class:`~tinympc.qpsolvers_backend.StructureCache`)."""
    static, arrays = [], []
    for M in (P, G, A):
        if M is None:
            static.append(None)
        elif type(M) is np.ndarray:
            if M.dtype is not _F64 or not M.flags.c_contiguous:
                return None
            static.append(M.shape)
            arrays.append(M)
        elif getattr(M, "format", None) in ("csc", "csr") and sp.issparse(M):
            ip, ix, d = M.indptr, M.indices, M.data
            static.append((type(M), M.shape, ip.dtype, ix.dtype, d.dtype))
            arrays += (ip, ix, d)
        else:
            return None
    for v in (h, lb, ub, q):
        if v is None:
            static.append(None)
        elif type(v) is np.ndarray and v.dtype is _F64 and v.ndim == 1:
            static.append(v.shape)
            arrays.append(v)
        else:
            return None
    return tuple(static), arrays


def fingerprint(P, G, A, h=None, lb=None, ub=None, copy=True):
    """The structure of a QP: the values and sparsity of ``P``, ``G``, ``A``, which entries of
    ``h``, ``lb``, ``ub`` are finite and which variables have ``lb == ub``
    (a :class:`Fingerprint`, compared exactly).

    Two QPs with equal fingerprints differ at most in ``q``, ``b`` and the finite values of
    ``h``, ``lb``, ``ub``: the detected structure (and the solver built on it) can be reused.
    ``copy=False`` gives a probe for a look-up (it refers to the arrays passed; freeze it
    with :meth:`Fingerprint.frozen` before keeping it).
    """
    return Fingerprint(P, G, A, h, lb, ub, copy=copy)
