"""The structures the qpsolvers backend keeps between calls (the next MPC step is warm).

qpsolvers calls a backend as a plain function, with no handle to keep a solver in. The
backend therefore keeps detected structures (:class:`~tinympc.structure.MPCStructure`, each
with its warm-started :class:`~tinympc.TinyMPC`) in a :class:`StructureCache`:

- **explicit**: pass ``structure_cache=StructureCache(...)`` to ``solve_qp`` /
  ``solve_problem``, or ``structure_cache=None`` to detect on every call; by default each
  thread has its own (:func:`thread_cache`);
- **bounded**: at most ``maxsize`` structures, the least recently used dropped first;
- **thread-safe, one user at a time**: a structure is taken *out* of the cache for the
  duration of a solve (:meth:`StructureCache.use`) and put back afterwards, so two callers
  solving at the same time never share a solver; the second one detects its own.

Entries are keyed by :func:`tinympc.structure.fingerprint` (the one fingerprint of the
package, also used by the CVXPY plugin): same ``P``, ``G``, ``A`` and the same pattern of
finite ``h``, ``lb``, ``ub``. The structure put back last also remembers the bytes of the
matrices' arrays and of ``q``, ``h``, ``lb``, ``ub`` it was used with: a call that gives the
same bytes again (the usual MPC step: only ``b`` moved) finds it with one comparison, without
computing the fingerprint, and moves x0 without comparing the vectors again
(:meth:`~tinympc.structure.MPCStructure.update_b`).
"""

import collections
import threading

from ..structure import detect, fingerprint
from ..structure.qpdata import given_arrays

__all__ = ["StructureCache", "thread_cache", "DEFAULT_MAXSIZE"]

DEFAULT_MAXSIZE = 32


class StructureCache:
    """A bounded, thread-safe pool of detected structures keyed by their fingerprint.

    Parameters
    ----------
    maxsize : int
        The most structures kept (idle ones; those in use are not counted).

    Attributes
    ----------
    hits, misses : int
        Calls that reused a cached structure / detected a new one.
    """

    def __init__(self, maxsize=DEFAULT_MAXSIZE):
        if isinstance(maxsize, bool) or not isinstance(maxsize, int) or maxsize < 0:
            raise ValueError(f"maxsize must be a non-negative integer, got {maxsize!r}")
        self.maxsize = maxsize
        self.hits = 0
        self.misses = 0
        self._lock = threading.Lock()
        # frozen key -> (the same key, [MPCStructure, ...]), least recently used first
        self._idle = collections.OrderedDict()
        self._count = 0
        # (static, bytes of the arrays, frozen key) of the structure put back last
        self._recent = None

    def __len__(self):
        with self._lock:
            return self._count

    def clear(self):
        """Forget every idle structure (and its solver); counters restart at 0."""
        with self._lock:
            self._idle.clear()
            self._count = 0
            self._recent = None
            self.hits = self.misses = 0

    def use(self, P, q, G=None, h=None, A=None, b=None, lb=None, ub=None, verbose=False):
        """The structure of this QP, for the caller alone until the ``with`` block ends.

        A cached structure with the same fingerprint is taken out and updated with the new
        vectors; otherwise the QP is detected anew. On leaving the block the structure is
        put back (under the cache's own frozen key, never the look-up's probe), unless the
        block (or the update) raised: then it is dropped. (The structure is found or
        detected when ``use`` is called.)
        """
        given = given_arrays(P, G, A, h, lb, ub, q)
        try:
            raw = None if given is None else b"".join(given[1])
        except (TypeError, ValueError, BufferError):    # an array without a plain buffer
            given = raw = None
        key, st = self._take_recent(given, raw)
        if st is None:
            probe = fingerprint(P, G, A, h, lb, ub, copy=False)    # copies nothing
            key, st = self._take(probe)
            if st is None:
                key = probe.frozen()     # kept: the caller may change its arrays afterwards
                st = detect(P, q, G, h, A, b, lb, ub, verbose=verbose)
                return _InUse(self, key, st, given, raw)
            st.update(q, h, b, lb, ub)
        else:
            st.update_b(q, h, b, lb, ub)       # q, h, lb, ub: the bytes of its last call
        return _InUse(self, key, st, given, raw)

    def _take_recent(self, given, raw):
        """``(frozen key, structure)`` of the structure put back last when the arrays given
        are, bit for bit, those it was used with; else ``(None, None)``."""
        with self._lock:
            recent = self._recent
            if given is None or recent is None or recent[0] != given[0] or recent[1] != raw:
                return None, None
            entry = self._idle.get(recent[2])     # found by identity: no comparison
            if not entry or entry[1][-1].updates != recent[3]:    # updated by someone else
                return None, None
            key, idle = entry
            st = idle.pop()
            if not idle:
                del self._idle[key]
            self._count -= 1
            self.hits += 1
            self._recent = None
            return key, st

    def _take(self, probe):
        """``(frozen key, structure)`` of an idle structure matching ``probe``, or
        ``(None, None)``."""
        with self._lock:
            entry = self._idle.get(probe)        # the one comparison of the arrays
            if not entry:
                self.misses += 1
                return None, None
            key, idle = entry
            st = idle.pop()
            if not idle:
                del self._idle[key]               # found by identity: no comparison
            self._count -= 1
            self.hits += 1
            return key, st

    def _put(self, key, st, recent=None):
        with self._lock:
            self._idle.setdefault(key, (key, []))[1].append(st)
            self._idle.move_to_end(key)
            self._count += 1
            self._recent = None if recent is None else recent + (key, st.updates)
            while self._count > self.maxsize:
                oldest, idle = next(iter(self._idle.values()))
                idle.pop(0)
                if not idle:
                    del self._idle[oldest]
                self._count -= 1

    def __repr__(self):
        return (f"StructureCache(maxsize={self.maxsize}, size={len(self)}, hits={self.hits}, "
                f"misses={self.misses})")


class _InUse:
    """The ``with`` block of :meth:`StructureCache.use`: the structure, put back on a normal
    exit (with the bytes of the arrays it was used with), dropped on an exception."""

    __slots__ = ("cache", "key", "structure", "recent")

    def __init__(self, cache, key, structure, given, raw):
        self.cache, self.key, self.structure = cache, key, structure
        self.recent = None if given is None else (given[0], raw)

    def __enter__(self):
        return self.structure

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.cache._put(self.key, self.structure, self.recent)
        return False


_local = threading.local()


def thread_cache():
    """The calling thread's default :class:`StructureCache` (created on first use)."""
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = StructureCache()
    return cache
