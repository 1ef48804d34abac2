"""Call a generated solver from Python (through ctypes).

``tinympc.codegen.load(folder)`` builds the generated project as a shared library
with the host compiler (``make shared``: the same sources and warning flags as the
host program) and returns a :class:`GeneratedSolver` with the interface of
``tinympc_solver.h``. It runs the generated code, in its own precision (float or
double), so it is a way to check a generated project against the Python solver
before flashing it.
"""

import ctypes
import os
import re

import numpy as np

from ..errors import DataError
from ..solution import MAX_ITER_REACHED, PRIMAL_INFEASIBLE, SOLVED, TIME_LIMIT_REACHED
from . import mcu

_STATUS = {1: SOLVED, 2: MAX_ITER_REACHED, 3: TIME_LIMIT_REACHED, 4: PRIMAL_INFEASIBLE}
TINY_OK = 0
TINY_ERROR_EMPTY_SET = -1
TINYMPC_ERROR_DATA = -2


def _defines(folder):
    path = os.path.join(folder, "tinympc_data.h")
    if not os.path.exists(path):
        raise DataError("folder", f"{folder!r} holds no generated project (no tinympc_data.h)")
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    return {k: int(v) for k, v in re.findall(r"#define (TINYMPC_\w+) (-?\d+)\b", text)}


class GeneratedSolver:
    """A generated solver loaded from its shared library.

    Parameters
    ----------
    folder : str
        A project written by :func:`tinympc.codegen.codegen`.
    build_dir : str
        Build folder (relative to ``folder``).
    """

    def __init__(self, folder, build_dir="build"):
        folder = os.fspath(folder)
        d = _defines(folder)
        self.n, self.m, self.N = d["TINYMPC_NX"], d["TINYMPC_NU"], d["TINYMPC_N"]
        self.px, self.pu = d["TINYMPC_PX"], d["TINYMPC_PU"]
        self.use_float = bool(d["TINYMPC_USE_FLOAT"])
        self.constant_sets = bool(d["TINYMPC_CONSTANT_SETS"])
        self.dtype = np.float32 if self.use_float else np.float64
        self._ctype = ctypes.c_float if self.use_float else ctypes.c_double
        msg = mcu.missing_tools_message("host")
        if msg:
            raise RuntimeError(f"building the shared library {msg}")
        args = ["make", "-C", folder, "shared", f"BUILD={build_dir}"]
        import subprocess
        proc = subprocess.run(args, capture_output=True, text=True)
        if proc.returncode != 0:
            raise mcu.BuildError(f"{' '.join(args)} failed:\n{proc.stdout}\n{proc.stderr}")
        self.library = os.path.join(folder, build_dir, "host", "libtinympc.so")
        lib = self._lib = _load_copy(self.library)
        ptr = ctypes.POINTER(self._ctype)
        for name in ("tinympc_set_x0",):
            getattr(lib, name).argtypes = [ptr]
        for name in ("tinympc_set_x_ref", "tinympc_set_u_ref"):
            getattr(lib, name).argtypes = [ptr, ctypes.c_int]
        names = []
        if not self.constant_sets:
            names += ["tinympc_set_x_bounds", "tinympc_set_u_bounds"]
            if self.px:
                names.append("tinympc_set_x_halfspaces")
            if self.pu:
                names.append("tinympc_set_u_halfspaces")
        for name in names:
            getattr(lib, name).argtypes = [ptr, ptr, ctypes.c_int]
        for name in ("tinympc_u0", "tinympc_x", "tinympc_u"):
            getattr(lib, name).restype = ptr
        lib.tinympc_rho.restype = self._ctype

    def _arr(self, name, value, shapes):
        arr = np.asarray(value, dtype=np.float64)
        for stagewise, shape in enumerate(shapes):
            if arr.shape == shape:
                break
        else:
            raise DataError(name, f"has shape {arr.shape}, expected one of {shapes}")
        buf = np.ascontiguousarray(arr, dtype=self.dtype)
        return buf, stagewise

    def _call(self, fn, name, *bufs_and_flag):
        ptrs = [b.ctypes.data_as(ctypes.POINTER(self._ctype)) for b in bufs_and_flag[:-1]]
        ret = fn(*ptrs, bufs_and_flag[-1])
        if ret == TINYMPC_ERROR_DATA:
            raise DataError(name, "refused by the generated solver (NaN, inverted bounds or "
                                  "a halfspace that misses its box)")
        return ret

    def set_x0(self, x0):
        """``tinympc_set_x0``."""
        buf, _ = self._arr("x0", x0, [(self.n,)])
        if self._lib.tinympc_set_x0(buf.ctypes.data_as(ctypes.POINTER(self._ctype))) != TINY_OK:
            raise DataError("x0", "must be finite")

    def set_x_ref(self, x_ref):
        """``tinympc_set_x_ref``: (n,) or (N, n)."""
        buf, sw = self._arr("x_ref", x_ref, [(self.n,), (self.N, self.n)])
        self._call(self._lib.tinympc_set_x_ref, "x_ref", buf, sw)

    def set_u_ref(self, u_ref):
        """``tinympc_set_u_ref``: (m,) or (N-1, m)."""
        buf, sw = self._arr("u_ref", u_ref, [(self.m,), (self.N - 1, self.m)])
        self._call(self._lib.tinympc_set_u_ref, "u_ref", buf, sw)

    def _bounds(self, which, lo, hi):
        if self.constant_sets:
            raise DataError(f"{which}_min", "the project was generated with constant_sets=True")
        dim, stages = (self.n, self.N) if which == "x" else (self.m, self.N - 1)
        shapes = [(dim,), (stages, dim)]
        lo_b, sw1 = self._arr(f"{which}_min", np.broadcast_to(lo, (dim,)) if np.ndim(lo) == 0
                              else lo, shapes)
        hi_b, sw2 = self._arr(f"{which}_max", np.broadcast_to(hi, (dim,)) if np.ndim(hi) == 0
                              else hi, shapes)
        if sw1 != sw2:
            lo_b, hi_b = (np.ascontiguousarray(np.broadcast_to(a, (stages, dim)), dtype=self.dtype)
                          for a in (lo_b, hi_b))
            sw1 = 1
        fn = getattr(self._lib, f"tinympc_set_{which}_bounds")
        self._call(fn, f"{which}_min", lo_b, hi_b, sw1)

    def set_x_bounds(self, x_min, x_max):
        """``tinympc_set_x_bounds``: scalars, (n,) or (N, n)."""
        self._bounds("x", x_min, x_max)

    def set_u_bounds(self, u_min, u_max):
        """``tinympc_set_u_bounds``: scalars, (m,) or (N-1, m)."""
        self._bounds("u", u_min, u_max)

    def _halfspaces(self, which, G, h):
        p = self.px if which == "x" else self.pu
        if self.constant_sets or p == 0:
            raise DataError(f"{which}_halfspaces", "the project has no halfspace setter "
                                                   "(constant_sets=True or no halfspaces)")
        dim, stages = (self.n, self.N) if which == "x" else (self.m, self.N - 1)
        Gb, sw = self._arr(f"{which}_halfspaces", G, [(p, dim), (stages, p, dim)])
        hb, sw2 = self._arr(f"{which}_halfspaces", h, [(p,), (stages, p)])
        if sw != sw2:
            raise DataError(f"{which}_halfspaces", "G and h must both be per stage or not")
        self._call(getattr(self._lib, f"tinympc_set_{which}_halfspaces"),
                   f"{which}_halfspaces", Gb, hb, sw)

    def set_x_halfspaces(self, G, h):
        """``tinympc_set_x_halfspaces``: G (p, n) and h (p,), or per stage."""
        self._halfspaces("x", G, h)

    def set_u_halfspaces(self, G, h):
        """``tinympc_set_u_halfspaces``."""
        self._halfspaces("u", G, h)

    def solve(self, x0=None):
        """Solve (from ``x0`` if given); returns ``(status, iterations, u0)``."""
        if x0 is not None:
            self.set_x0(x0)
        ret = self._lib.tinympc_solve()
        if ret == TINY_ERROR_EMPTY_SET:
            raise FloatingPointError("empty constraint set met during projection")
        return self.status, self.iterations, self.u0

    def reset(self):
        """``tinympc_reset``: cold start at the initial rho."""
        self._lib.tinympc_reset()

    def _view(self, fn, shape):
        count = int(np.prod(shape))
        return np.ctypeslib.as_array(fn(), shape=(count,)).astype(np.float64).reshape(shape)

    @property
    def u0(self):
        return self._view(self._lib.tinympc_u0, (self.m,))

    @property
    def x(self):
        return self._view(self._lib.tinympc_x, (self.N, self.n))

    @property
    def u(self):
        return self._view(self._lib.tinympc_u, (self.N - 1, self.m))

    @property
    def status(self):
        return _STATUS.get(self._lib.tinympc_status(), "unknown")

    @property
    def iterations(self):
        return int(self._lib.tinympc_iterations())

    @property
    def rho(self):
        return float(self._lib.tinympc_rho())


_PRIVATE_DIR = []


def private_copy(library):
    """A private copy of the shared library ``library``, kept until the process exits. The
    dynamic loader keeps a library by its path and by its file's inode: a project generated
    again into the same folder and loaded in the same process ran the first build (its old
    data, even its old precision), and so did a copy deleted once loaded, whose inode the
    next copy could reuse."""
    import atexit
    import shutil
    import tempfile
    if not _PRIVATE_DIR:
        _PRIVATE_DIR.append(tempfile.mkdtemp(prefix="tinympc_libs_"))
        atexit.register(shutil.rmtree, _PRIVATE_DIR[0], True)
    sub = tempfile.mkdtemp(dir=_PRIVATE_DIR[0])
    copy = os.path.join(sub, os.path.basename(library))
    shutil.copyfile(library, copy)
    return copy


def _load_copy(library):
    """``ctypes.CDLL`` of a :func:`private_copy` of ``library``."""
    return ctypes.CDLL(private_copy(library))


def load(folder, build_dir="build"):
    """Build a generated project as a shared library and load it: :class:`GeneratedSolver`."""
    return GeneratedSolver(folder, build_dir=build_dir)
