"""Compiled engine: the whole ADMM solve in one call of the C99 core.

The core (``tinympc/csrc/tinympc_core.c``, API in ``tinympc_core.h``) implements
the steps of :mod:`tinympc.engine.numpy_engine` in the same order and gives the
same iterates. This module binds it, through :mod:`tinympc._core`, to arrays
Python owns: the problem's matrices and constraint sets, the Riccati caches of
the rho ladder packed into three contiguous arrays (:class:`PackedCaches`), and
the :class:`~tinympc.workspace.Workspace`'s own arrays. A solve copies nothing:
Python validates, the core iterates in place, Python reads the workspace.

The binding (a ``tinympc._core.Core``) belongs to a :class:`Bound`, which the
solver owns (:func:`bind`) and replaces when the problem's constraint sets, the
caches or the workspace's multiplier arrays are replaced.
"""

import numpy as np

from .. import _core
from ..errors import DataError
from ..polish import PolishResult
from ..solution import MAX_ITER_REACHED, PRIMAL_INFEASIBLE, SOLVED, TIME_LIMIT_REACHED

_STATUS = {
    _core.SOLVED: SOLVED,
    _core.MAX_ITER_REACHED: MAX_ITER_REACHED,
    _core.TIME_LIMIT_REACHED: TIME_LIMIT_REACHED,
    _core.PRIMAL_INFEASIBLE: PRIMAL_INFEASIBLE,
}

# Workspace arrays in the order tinympc._core.Core expects them: the core's own list
# (TINY_WORKSPACE_ARRAYS of tinympc_core.h).
_WS_FIELDS = tuple(name for name, _ in _core.workspace_layout(1, 1, 2, 0, 0))


def _f64(name, arr, shape):
    """``arr`` as a C-contiguous float64 array of ``shape`` (a copy only if it is not one)."""
    out = np.ascontiguousarray(arr, dtype=np.float64)
    if out.shape != tuple(shape):
        raise DataError(name, f"has shape {out.shape}, expected {tuple(shape)}")
    return out


#: The arrays of a Riccati cache, in the core's order (TINY_CACHE_ARRAYS of tinympc_core.h),
#: each an attribute of :class:`~tinympc.cache.RhoCache`.
CACHE_FIELDS = tuple(name for name, _ in _core.cache_layout(1, 1))


def cache_entry_shapes(n, m):
    """``{name: shape of one stage's entry}`` of :data:`CACHE_FIELDS` (the core's counts)."""
    shapes = dict(K=(m, n), C1=(m, m), Pf=(n,))
    for name, count in _core.cache_layout(n, m):
        if name not in shapes or int(np.prod(shapes[name])) != count:
            raise RuntimeError(f"tinympc._core's cache array {name} ({count} numbers per "
                               "entry) does not match tinympc.cache.RhoCache")
    return {name: shapes[name] for name in CACHE_FIELDS}


class PackedCaches:
    """The ladder's Riccati caches in the C core's layout.

    For each name of :data:`CACHE_FIELDS` (``K`` (sum L_i, m, n), ``C1`` (sum L_i, m, m),
    ``Pf`` (sum L_i, n)) an attribute with the caches' entries one rho after the other
    (ascending rho), each in stage order as in :class:`~tinympc.cache.RhoCache`; ``arrays``
    in that order; ``rho`` and ``k_conv`` per cache.
    """

    def __init__(self, caches, n, m, N):
        self.caches = caches
        self.rho = tuple(float(c.rho) for c in caches)
        self.k_conv = tuple(int(c.k_conv) for c in caches)
        entry = cache_entry_shapes(n, m)
        for c in caches:
            L = N - 1 - c.k_conv
            if not (0 <= c.k_conv <= N - 2) or any(
                    getattr(c, name).shape != (L,) + entry[name] for name in CACHE_FIELDS):
                raise DataError("caches", f"cache of rho={c.rho:g} does not match the problem")
        self.arrays = tuple(
            np.ascontiguousarray(np.concatenate([getattr(c, name) for c in caches]),
                                 dtype=np.float64) for name in CACHE_FIELDS)
        for name, array in zip(CACHE_FIELDS, self.arrays):
            setattr(self, name, array)

    @property
    def nbytes(self):
        return sum(a.nbytes for a in self.arrays)


def _model_arrays(prob):
    """The problem's model by the core's names (TINY_MODEL_ARRAYS): A, B, f, Q, R with one
    entry or one per stage (:meth:`MPCProblem.model_arrays`), Qf, and A', B' of each stage
    (tiny_model.At, Bt: the forward pass in axpy form)."""
    n, m = prob.n, prob.m
    arrays = prob.model_arrays()
    # Kept on a solver's read-only copy while its arrays are the same objects (an update
    # replaces them): the cache build and the binding of one update share it.
    key = (tuple(map(id, arrays.values())), id(prob.Qf))
    kept = getattr(prob, "_core_model", None)
    if kept is not None and kept[0] == key:
        return kept[1]
    S = () if not prob.time_varying else (prob.N - 1,)
    shapes = dict(A=(n, n), B=(n, m), f=(n,), Q=(n, n), R=(m, m))
    model = {name: _f64(name, arrays[name], S + shape) for name, shape in shapes.items()}
    model["Qf"] = _f64("Qf", prob.Qf, (n, n))
    model["At"] = np.ascontiguousarray(np.swapaxes(model["A"], -1, -2))
    model["Bt"] = np.ascontiguousarray(np.swapaxes(model["B"], -1, -2))
    model = {name: model[name] for name in _core.model_fields()}
    if not (prob.Qf.flags.writeable or any(a.flags.writeable for a in arrays.values())):
        prob._core_model = (key, model, (arrays, prob.Qf))
    return model


def _sets_arrays(name, sets, stages, dim, p):
    """A StageSets' arrays by the core's names (TINY_SETS_ARRAYS)."""
    return dict(lower=_f64(f"{name}_min", sets.lower, (stages, dim)),
                upper=_f64(f"{name}_max", sets.upper, (stages, dim)),
                G=_f64(f"{name}_halfspaces", sets.G, (stages, p, dim)),
                h=_f64(f"{name}_halfspaces", sets.h, (stages, p)))


def _cones_arrays(cones):
    """A ConeSets' arrays in the core's layout (tiny_cones): ``(index, offset, coef)`` as C
    ints, C ints and float64, or ``None`` without cones."""
    if not cones.num_cones:
        return None
    offset = np.concatenate([[0], np.cumsum([len(i) for i in cones.indices])]).astype(np.intc)
    return (np.ascontiguousarray(np.concatenate(cones.indices), dtype=np.intc), offset,
            np.ascontiguousarray(cones.coef, dtype=np.float64))


class _Binding:
    """A ``tinympc._core.Core`` and the Python objects it points into."""

    def __init__(self, prob, packed, ws):
        n, m, N = prob.n, prob.m, prob.N
        xs, us = prob.x_sets, prob.u_sets
        px, pu = xs.num_halfspaces, us.num_halfspaces
        self.prob, self.packed, self.x_sets, self.u_sets = prob, packed, xs, us
        self.nu_x, self.nu_u = ws.nu_x, ws.nu_u
        # Problem data by the core's names (TINY_MODEL_ARRAYS, TINY_SETS_ARRAYS): already
        # validated float64 arrays, copied only if not contiguous.
        # Time-varying: every per-stage array holds N-1 entries (tiny_model.S).
        self.model = _model_arrays(prob)
        self.xsets = _sets_arrays("x", xs, N, n, px)
        self.usets = _sets_arrays("u", us, N - 1, m, pu)
        # Workspace arrays: the Workspace's own, never copies.
        arrays = []
        for name in _WS_FIELDS:
            arr = getattr(ws, name)
            if not (isinstance(arr, np.ndarray) and arr.dtype == np.float64
                    and arr.flags.c_contiguous and arr.flags.writeable):
                raise DataError(name, "workspace arrays must be writable C-contiguous float64")
            arrays.append(arr)
        self.x_cones, self.u_cones = prob.x_cones, prob.u_cones
        self.cones = (_cones_arrays(prob.x_cones), _cones_arrays(prob.u_cones))
        self.core = _core.Core((n, m, N, px, pu), self.model, self.xsets, self.usets,
                               packed.rho, packed.k_conv, packed.arrays,
                               tuple(arrays), self.cones,
                               packed.caches[0].rho_u / packed.caches[0].rho)
        self.polish = ws.polish
        self.core.bind_polish(tuple(getattr(ws.polish, name) for name in ws.polish.fields))

    def matches(self, prob, caches, ws):
        return (self.prob is prob and self.packed.caches is caches
                and self.x_sets is prob.x_sets and self.u_sets is prob.u_sets
                and self.x_cones is prob.x_cones and self.u_cones is prob.u_cones
                and self.nu_x is ws.nu_x and self.nu_u is ws.nu_u and self.polish is ws.polish)


class Bound:
    """The C core bound to one solver's problem, caches and workspace (the engine protocol:
    :func:`bind` makes one, the solver owns it; nothing is stored on the data it points
    into). It keeps the packed caches and the core's state (the polish's kept
    factorisation) from one solve to the next."""

    name = "c_engine"

    def __init__(self, prob, caches, ws, previous=None):
        packed = getattr(previous, "packed", None)
        if packed is None or packed.caches is not caches:
            packed = PackedCaches(caches, prob.n, prob.m, prob.N)
        self.prob, self.caches, self.ws, self.packed = prob, caches, ws, packed
        self.binding = _Binding(prob, packed, ws)

    def solve(self, settings, polisher=None):
        return _solve(self.binding, self.caches, settings, self.ws, polisher)

    def shift(self):
        """Receding-horizon shift of the warm start, done by the core (``tiny_shift``)."""
        self.binding.core.shift()


def bind(prob, caches, ws, previous=None):
    """Bind the core to ``prob``, ``caches`` and ``ws``; ``previous`` (the solver's former
    :class:`Bound`) lends its packed caches when they are still the same."""
    return Bound(prob, caches, ws, previous)


def _binding(prob, caches, ws):
    """A binding for a one-off call of the module functions below (tests, tools)."""
    return _Binding(prob, PackedCaches(caches, prob.n, prob.m, prob.N), ws)


def shift(prob, caches, ws):
    """Receding-horizon shift of the warm start done by the core (``tiny_shift``)."""
    _binding(prob, caches, ws).core.shift()


def reset(prob, caches, ws):
    """Cold start done by the core (``tiny_reset``); ``rho_index`` is untouched."""
    _binding(prob, caches, ws).core.reset()


def copies(prob, caches, ws):
    """The core's consensus copies (``tiny_sides``): the kind names (the classes of
    :mod:`tinympc.sets`) of the states' and of the inputs' copies, in the order of
    :func:`tinympc.engine.numpy_engine.copies`."""
    return _binding(prob, caches, ws).core.copies()


def _copy_call(prob, which, k, copy):
    if which not in ("x", "u"):
        raise DataError("which", f"must be 'x' or 'u', got {which!r}")
    side = 0 if which == "x" else 1
    sets = [prob.x_sets, prob.u_sets][side]
    if not 0 <= k < sets.stages:
        raise DataError("k", f"must be a stage in 0..{sets.stages - 1}, got {k}")
    present = [sets] + [c for c in ([prob.x_cones, prob.u_cones][side],) if c]
    if not 0 <= copy < len(present):
        raise DataError("copy", f"must be in 0..{len(present) - 1}, got {copy}")
    return side, present[copy]


def project(prob, caches, ws, which, k, v, copy=0):
    """Projection of ``v`` onto stage ``k`` of the state (``"x"``) or input (``"u"``) sets by the core.

    ``copy`` selects the consensus copy (:func:`copies`; 0: the boxes and halfspaces).
    Returns ``(z, nu)`` like the set's ``project`` (:meth:`tinympc.sets.StageSets.project`);
    raises ``FloatingPointError`` when a halfspace misses the box.
    """
    side, sets = _copy_call(prob, which, k, copy)
    v = _f64("v", v, (sets.dim,))
    z = np.empty(sets.dim)
    nu = np.zeros(getattr(sets, "num_halfspaces", 0))
    rc = _binding(prob, caches, ws).core.project(side, copy, int(k), v, z, nu)
    if rc == _core.ERROR_EMPTY_SET:
        raise FloatingPointError("empty constraint set met during projection")
    return z, nu


def violation(prob, caches, ws, which, k, v, copy=0):
    """The core's violation of stage ``k`` of a copy's set at ``v`` (the set's ``violation``)."""
    side, sets = _copy_call(prob, which, k, copy)
    return _binding(prob, caches, ws).core.violation(side, copy, int(k),
                                                     _f64("v", v, (sets.dim,)))


def x0_violation(prob, caches, ws):
    """The core's ``tiny_x0_violation`` of ``ws.x0`` (:func:`numpy_engine.x0_violation`)."""
    return _binding(prob, caches, ws).core.x0_violation()


def support_bound(prob, caches, ws, which, k, d, nu_step, tol, copy=0):
    """The core's support bound of stage ``k`` of a copy's set at ``d`` (the set's
    ``support_bound``, ``nu_step`` the multipliers' step)."""
    side, sets = _copy_call(prob, which, k, copy)
    nu_step = _f64("nu_step", nu_step, (getattr(sets, "num_halfspaces", 0),))
    return _binding(prob, caches, ws).core.support_bound(
        side, copy, int(k), _f64("d", d, (sets.dim,)), nu_step, float(tol))


def _polish_result(ws, verified, primal, dual, sign, gscale, relative, dual_rel=None,
                   sign_rel=None, point=True):
    """A :class:`~tinympc.polish.PolishResult` from the core's polish arrays (copies).

    ``point=False`` leaves out x and u (a solve has already put them in ``ws.x, ws.u``)."""
    pa = ws.polish
    x, u = (pa.x.copy(), pa.u.copy()) if point else (None, None)
    return PolishResult(bool(verified), x, u, pa.duals_snapshot(), primal, dual, sign, None,
                        gscale, relative, dual_rel, sign_rel)


def polish(prob, caches, ws, polisher, rho, settings, repairs=None, act=None):
    """Polish the ADMM iterate in ``ws`` in the C core (``tiny_polish``, the steps of
    :meth:`tinympc.polish.Polisher.polish`); returns a :class:`~tinympc.polish.PolishResult`.

    ``act`` (a :class:`~tinympc.polish.ActiveSet`) replaces the guess, ``repairs`` the
    polisher's number of repairs (tests force wrong guesses through both).
    """
    core = _binding(prob, caches, ws).core
    pa = ws.polish
    if act is not None:
        for name in ("x_upper", "x_lower", "x_rows", "u_upper", "u_lower", "u_rows"):
            getattr(pa, name)[...] = getattr(act, name)
        for cones, states, masks in ((prob.x_cones, act.x_cones, pa.x_cones),
                                     (prob.u_cones, act.u_cones, pa.u_cones)):
            masks[...] = 0.0      # a cone's state sits at its axis component
            for j, idx in enumerate(cones.indices):
                masks[:, idx[-1]] = states[:, j]
    verified, factored, primal, dual, sign, gscale, relative, dual_rel, sign_rel = core.polish(
        rho, (polisher.sigma, polisher.delta, settings.polish_tol, settings.polish_refine_iter,
              polisher.repairs if repairs is None else repairs), act is None)
    polisher.factorizations += factored
    return _polish_result(ws, verified, primal, dual, sign, gscale, relative, dual_rel,
                          sign_rel)


#: The settings the core takes, by name (TINY_SETTINGS_NUMBERS of tinympc_core.h).
CORE_SETTINGS = _core.settings_fields()

# The core's settings from a Settings (and a Polisher's sigma, delta, repairs): names that
# differ between the two sides, and the infeasibility interval that is 0 when off.
_FROM_SETTINGS = {
    "check_infeasibility": lambda st, pol: (st.infeasibility_check_interval
                                            if st.check_infeasibility else 0),
    "polish_sigma": lambda st, pol: pol.sigma if pol is not None else 0.0,
    "polish_delta": lambda st, pol: pol.delta if pol is not None else 0.0,
    "polish_repairs": lambda st, pol: pol.repairs if pol is not None else 0,
}


def core_settings(settings, polisher=None):
    """The dict of :data:`CORE_SETTINGS` for ``settings`` (kept while the settings and the
    polisher's constants are unchanged)."""
    key = (settings.version, None if polisher is None
           else (polisher.sigma, polisher.delta, polisher.repairs))
    cached = getattr(settings, "_core_settings", None)
    if cached is not None and cached[0] == key:
        return cached[1]
    out = {name: (_FROM_SETTINGS[name](settings, polisher) if name in _FROM_SETTINGS
                  else getattr(settings, name)) for name in CORE_SETTINGS}
    object.__setattr__(settings, "_core_settings", (key, out))
    return out


def solve(prob, caches, settings, ws, polisher=None):
    """Run ADMM (and polishing, with a ``polisher``) in the C core until termination, on a
    one-off binding (a solver uses its :class:`Bound`). Returns the dict of
    :func:`numpy_engine.solve`."""
    return _solve(_binding(prob, caches, ws), caches, settings, ws, polisher)


def _solve(b, caches, settings, ws, polisher):
    if not 0 <= ws.rho_index < len(caches):
        raise DataError("rho_index", f"must be in 0..{len(caches) - 1}, got {ws.rho_index}")
    st = settings
    on = polisher is not None and st.polishing
    rc, status, it, pri, dua, ws.rho_index, switches, polished, attempts, factored, feasible = \
        b.core.solve(ws.rho_index, core_settings(st, polisher), st.verbose, on)
    if rc == _core.ERROR_EMPTY_SET:
        raise FloatingPointError("empty constraint set met during projection")
    status = _STATUS[status]
    result = None
    if polished:
        polisher.factorizations += factored
        # (the core's solve reports no relative residual: verified, it is within polish_tol)
        result = _polish_result(ws, True, pri, dua, 0.0, 1.0, None, point=False)
    elif on:
        polisher.factorizations += factored
    return dict(status=status, iterations=it, primal_residual=pri, dual_residual=dua,
                rho=caches[ws.rho_index].rho, rho_switches=switches, polished=result,
                polish_attempts=attempts, x0_feasible=bool(feasible))
