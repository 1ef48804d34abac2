"""Small validation helpers shared by the problem, the settings and the solver."""

import numpy as np

from .errors import DataError


def float_array(name, value, error=DataError):
    """``value`` as a float64 array; complex values are refused (NumPy would drop their
    imaginary parts with only a warning)."""
    try:
        if np.iscomplexobj(value):
            raise error(name, "must be real, got complex values")
        return np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        if isinstance(exc, error):
            raise
        raise error(name, f"cannot be converted to a float array ({exc})") from None


def dense_array(name, value, label=None, error=DataError):
    """A required ``value`` (scipy.sparse densified: the core works on dense stage blocks) as a
    float64 array; with ``label`` (``k ->`` the name of stage entry k) a ragged list of
    per-stage arrays is refused naming its first odd entry (:func:`shape_of`)."""
    if value is None:
        raise error(name, "is required (got None)")
    if hasattr(value, "toarray") and hasattr(value, "nnz"):
        value = value.toarray()
    if label is not None:
        shape_of(name, value, label, error)
    return float_array(name, value, error)


def as_matrix(name, value, shape, error=DataError):
    """Return ``value`` as a finite float64 array of exactly ``shape``."""
    arr = dense_array(name, value, error=error)
    if arr.shape != tuple(shape):
        raise error(name, f"has shape {arr.shape}, expected {tuple(shape)}")
    if not np.all(np.isfinite(arr)):
        raise error(name, "contains NaN or inf")
    return arr


def as_stagewise(name, value, stages, dim, default, allow_inf, error=DataError):
    """Broadcast a per-stage quantity to shape ``(stages, dim)``.

    ``value`` may be None (``default`` everywhere), a scalar, a vector of length
    ``dim`` (the same at every stage) or an array of shape ``(stages, dim)``.
    """
    if value is None:
        return np.full((stages, dim), default, dtype=np.float64)
    arr = float_array(name, value, error)
    if arr.ndim == 0:
        arr = np.full((stages, dim), float(arr))
    elif arr.shape == (dim,):
        arr = np.tile(arr, (stages, 1))
    elif arr.shape != (stages, dim):
        raise error(name, f"has shape {arr.shape}, expected ({dim},) or ({stages}, {dim})")
    for bad, what in ((np.isnan(arr), "NaN"), (None if allow_inf else ~np.isfinite(arr), "inf")):
        if bad is not None and bad.any():
            k, j = np.argwhere(bad)[0]
            where = (f"component {j}" if np.ndim(value) <= 1 or np.shape(value) == (dim,)
                     else f"stage {k + 1}, component {j}")
            raise error(name, f"contains {what} (at {where})")
    return np.ascontiguousarray(arr)


def shape_of(name, value, label=None, error=DataError):
    """``np.shape(value)``; for a ragged list of arrays (one per stage) an ``error`` naming
    the first entry whose shape differs from the first one's (``label(k)`` names entry k)."""
    try:
        return np.shape(value)
    except ValueError:
        pass
    try:
        shapes = [np.shape(v) for v in value]
    except (TypeError, ValueError):
        raise error(name, "cannot be converted to a float array (ragged nesting)") from None
    k = next((i for i, s in enumerate(shapes) if s != shapes[0]), None)
    if k is None:
        raise error(name, "cannot be converted to a float array (ragged nesting)")
    where = label(k) if label is not None else f"entry {k}"
    raise error(name, f"{where} has shape {shapes[k]}, the first one {shapes[0]}: one array "
                      "of one shape per stage")


def check_symmetric_psd(name, M, strict=False):
    """Raise unless ``M`` is symmetric positive semidefinite (definite if ``strict``)."""
    scale = max(1.0, float(np.max(np.abs(M))) if M.size else 1.0)
    if not np.max(np.abs(M - M.T), initial=0.0) <= 1e-9 * scale:
        raise DataError(name, "must be symmetric")
    lam_min = float(smallest_eigenvalues(0.5 * (M + M.T))) if M.size else 0.0
    if strict and lam_min <= 1e-12 * scale:
        raise DataError(name, f"must be positive definite (smallest eigenvalue {lam_min:.3g})")
    if lam_min < -1e-9 * scale:
        raise DataError(name, f"must be positive semidefinite (smallest eigenvalue {lam_min:.3g})")


def smallest_eigenvalues(W):
    """The smallest eigenvalue of the symmetric matrix ``W`` (n, n), or of each of a stack
    (S, n, n): ``np.linalg.eigvalsh(W)[..., 0]``. A diagonal ``W`` (a usual weight) is read
    off its diagonal, which is exactly what the eigen-decomposition returns for it (within
    the range of magnitudes that LAPACK does not rescale, 1e-145 to 1e145)."""
    d = np.diagonal(W, axis1=-2, axis2=-1)
    if np.count_nonzero(W) == np.count_nonzero(d) and np.isfinite(d).all():
        a = np.abs(d)
        if not d.size or (np.max(a) <= 1e145 and np.all((np.max(a, axis=-1) >= 1e-145)
                                                       | (np.max(a, axis=-1) == 0.0))):
            return d.min(axis=-1)
    return np.linalg.eigvalsh(W)[..., 0]
