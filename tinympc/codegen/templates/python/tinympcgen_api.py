"""The Python side of the module ``tinympcgen``, a tinympc generated solver (tinympc codegen).

``import tinympcgen`` loads the compiled module (tinympcgen.c, the C functions ``_c_*``),
which calls :func:`install`: the functions below become ``tinympcgen``'s. The official
tinympc "test generated code" workflow::

    import tinympcgen
    tinympcgen.set_x_ref(x_ref)        # (nx,), (nx, 1) or (nx, N)
    tinympcgen.set_x0(x0)              # (nx,)
    solution = tinympcgen.solve()      # {"states_all", "controls_all", "controls"}

Arrays use the official orientation: a stage-wise argument is (dim,) / (dim, 1) for all
stages or (dim, stages); ``states_all`` is (N, nx), ``controls_all`` (N-1, nu) and
``controls`` (nu,). The solver runs the generated C in its own precision (float32 or
float64, as generated); results are float64 arrays. ``status()``, ``iterations()``,
``rho()`` and ``reset()`` give the rest of tinympc_solver.h.
"""

import numpy as np

_STATUS = {1: "solved", 2: "max_iter_reached", 3: "time_limit_reached", 4: "primal_infeasible"}
_last = {"status": None, "iterations": 0}
_c = None          # the compiled module, set by install()
nx = nu = N = 0
dtype = np.float64
_DIMS = {}

PUBLIC = ("set_x0", "set_x_ref", "set_u_ref", "set_bound_constraints", "set_linear_constraints",
          "solve", "status", "iterations", "rho", "reset")


def install(module):
    """Bind to the compiled ``module`` and give it the public functions and constants."""
    global _c, nx, nu, N, dtype, _DIMS
    _c = module
    _DIMS = module._c_dims()
    nx, nu, N = _DIMS["nx"], _DIMS["nu"], _DIMS["N"]
    dtype = np.float32 if _DIMS["use_float"] else np.float64
    for name in PUBLIC:
        setattr(module, name, globals()[name])
    module.nx, module.nu, module.N, module.dtype = nx, nu, N, dtype
    module.use_float = bool(_DIMS["use_float"])
    module.__doc__ = __doc__


def _stagewise(name, value, dim, stages, fill=None):
    """Official orientation -> (C-contiguous tiny_float buffer, stagewise flag)."""
    if value is None:
        value = np.full(dim, fill)
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape == (dim, 1):
        arr = arr[:, 0]
    if arr.shape == (dim,):
        return np.ascontiguousarray(arr, dtype=dtype), False
    if arr.shape == (dim, stages):
        return np.ascontiguousarray(arr.T, dtype=dtype), True
    raise ValueError(f"{name}: has shape {arr.shape}, expected ({dim},) or ({dim}, {stages})")


def _check(name, ret, what="must be finite"):
    if ret != 0:
        raise ValueError(f"{name}: refused by the generated solver ({what})")


def set_x0(x0):
    """Initial state x_1, (nx,)."""
    arr = np.asarray(x0, dtype=np.float64)
    if arr.shape != (nx,):
        raise ValueError(f"x0: has shape {arr.shape}, expected ({nx},)")
    _check("x0", _c._c_set_x0(np.ascontiguousarray(arr, dtype=dtype)))


def set_x_ref(x_ref):
    """State reference, (nx,) or (nx, N)."""
    _check("x_ref", _c._c_set_x_ref(*_stagewise("x_ref", x_ref, nx, N)))


def set_u_ref(u_ref):
    """Input reference, (nu,) or (nu, N-1)."""
    _check("u_ref", _c._c_set_u_ref(*_stagewise("u_ref", u_ref, nu, N - 1)))


def _need(name):
    if not hasattr(_c, "_c_" + name):
        raise RuntimeError(f"this solver was generated without {name} (constant_sets=True or "
                           "no halfspace rows)")
    return getattr(_c, "_c_" + name)


_BOUNDS_REFUSED = "NaN, +-inf on the wrong side, or a lower bound above its upper bound"


def _pair(lo_name, lo, hi_name, hi, dim, stages):
    """The buffers of a pair of bounds and their stagewise flag, checked as the generated
    setter checks them (so that a refused call applies none of its bounds)."""
    lo_buf, lo_sw = _stagewise(lo_name, lo, dim, stages, -np.inf)
    hi_buf, hi_sw = _stagewise(hi_name, hi, dim, stages, np.inf)
    if lo_sw != hi_sw:       # one per stage, the other for all stages: tile the latter
        lo_buf, hi_buf = (np.ascontiguousarray(np.broadcast_to(b, (stages, dim)))
                          for b in (lo_buf, hi_buf))
        lo_sw = True
    if (np.isnan(lo_buf).any() or np.isnan(hi_buf).any() or (lo_buf == np.inf).any()
            or (hi_buf == -np.inf).any() or (lo_buf > hi_buf).any()):
        raise ValueError(f"{lo_name}: refused by the generated solver ({_BOUNDS_REFUSED})")
    return lo_buf, hi_buf, lo_sw


def set_bound_constraints(x_min=None, x_max=None, u_min=None, u_max=None):
    """Bounds as in the official ``TinyMPC.set_bound_constraints``: (dim,) or (dim, stages),
    ``None`` unbounded; all four are replaced (none of them when one is refused)."""
    set_x, set_u = _need("set_x_bounds"), _need("set_u_bounds")
    x = _pair("x_min", x_min, "x_max", x_max, nx, N)
    u = _pair("u_min", u_min, "u_max", u_max, nu, N - 1)
    _check("x_min", set_x(*x), _BOUNDS_REFUSED)
    _check("u_min", set_u(*u), _BOUNDS_REFUSED)


def set_linear_constraints(Alin_x=None, blin_x=None, Alin_u=None, blin_u=None):
    """Halfspaces ``Alin_x x_k <= blin_x`` (and for u) at every stage, as in the official
    ``TinyMPC.set_linear_constraints``; the number of rows is the generated one."""
    for name, A, b, dim, p in (("Alin_x", Alin_x, blin_x, nx, _DIMS["px"]),
                               ("Alin_u", Alin_u, blin_u, nu, _DIMS["pu"])):
        if A is None and b is None:
            continue
        setter = _need("set_" + name[-1] + "_halfspaces")
        A = np.asarray(A, dtype=np.float64)
        b = np.ravel(np.asarray(b, dtype=np.float64))
        if A.shape != (p, dim) or b.shape != (p,):
            raise ValueError(f"{name}: expected ({p}, {dim}) and ({p},) (the generated rows), "
                             f"got {A.shape} and {b.shape}")
        _check(name, setter(np.ascontiguousarray(A, dtype=dtype),
                            np.ascontiguousarray(b, dtype=dtype), False),
               "NaN, or a halfspace that misses its box")


def solve():
    """Solve from the current x0: the official dict ``states_all``, ``controls_all``, ``controls``."""
    ret, status, iterations = _c._c_solve()
    _last["status"], _last["iterations"] = _STATUS.get(status, status), iterations
    if ret != 0:
        raise RuntimeError(f"tinympc_solve returned {ret} (a constraint set is empty)")
    xb, ub = _c._c_trajectories()
    x = np.frombuffer(xb, dtype=dtype).reshape(N, nx).astype(np.float64)
    u = np.frombuffer(ub, dtype=dtype).reshape(N - 1, nu).astype(np.float64)
    return {"states_all": x, "controls_all": u, "controls": u[0].copy()}


def status():
    """Status of the last solve: "solved", "max_iter_reached", ... (None before any)."""
    return _last["status"]


def iterations():
    """ADMM iterations of the last solve."""
    return _last["iterations"]


def rho():
    """The rho in use (from the generated ladder)."""
    return _c._c_rho()


def reset():
    """Forget the previous solution: the next solve starts cold."""
    _c._c_reset()
