"""The solver workspace: every array an engine reads or writes, owned by Python.

Both engines (NumPy reference and compiled C core) work in place on these
C-contiguous float64 arrays, so switching engines or reading results never
copies data. Rows are stages: ``x[k]`` is x_{k+1} in the paper's 1-based
numbering; row 0 of the state slacks and duals is unused (x_1 = x0 is fixed).
"""

from collections.abc import Mapping

import numpy as np


class Workspace:
    """ADMM iterates and per-solve data.

    Attributes
    ----------
    x0 : (n,)         initial state of the current solve
    q, r : (N, n), (N-1, m)   linear cost of the stated problem (references folded in)
    x, u : (N, n), (N-1, m)   primal iterate (satisfies the dynamics)
    z, w : (N, n), (N-1, m)   slacks: projections onto the state and input sets
    y, g : (N, n), (N-1, m)   scaled duals of x = z and u = w
    nu_x, nu_u : (N, p_x), (N-1, p_u)   scaled halfspace multipliers of the last projection
    nu_x_prev, nu_u_prev : the multipliers of the projection before (infeasibility certificate)
    qt, rt : (N, n), (N-1, m)   linear cost of the primal step, q + rho (y - z) and r + rho (g - w)
    p, d : (N, n), (N-1, m)   linear cost-to-go and feedforward of the Riccati passes
    z_prev, w_prev : previous slacks (for the dual residual)
    zc, yc, zc_prev, wc, gc, wc_prev : the cones' consensus copy (slack, scaled dual, previous
        slack) of the states and of the inputs: shape (N, n), (N-1, m) with cones on that
        side, (0, n), (0, m) without
    rho_index : int   position of the current rho in the cached ladder
    verified_set : ActiveSet or None   the NumPy engine's last verified polish's active set
        (:class:`tinympc.polish.ActiveSet`; the C core keeps its own in
        ``polish.verified``): warm-start state, forgotten by :meth:`reset`
    """

    def __init__(self, problem):
        N, n, m = problem.N, problem.n, problem.m
        px, pu = problem.x_sets.num_halfspaces, problem.u_sets.num_halfspaces
        z = np.zeros
        self.x0 = z(n)
        self.q, self.r = z((N, n)), z((N - 1, m))
        self.x, self.u = z((N, n)), z((N - 1, m))
        self.z, self.w = z((N, n)), z((N - 1, m))
        self.y, self.g = z((N, n)), z((N - 1, m))
        self.nu_x, self.nu_u = z((N, px)), z((N - 1, pu))
        self.nu_x_prev, self.nu_u_prev = z((N, px)), z((N - 1, pu))
        self.qt, self.rt = z((N, n)), z((N - 1, m))
        self.p, self.d = z((N, n)), z((N - 1, m))
        self.z_prev, self.w_prev = z((N, n)), z((N - 1, m))
        self._cone_copies(problem)
        self.rho_index = 0
        self.has_solution = False
        self.verified_set = None   # the NumPy engine's last verified active set
        layout = _polish_layout(problem)
        self.polish = PolishArrays(problem, layout) if layout is not None else None

    def _cone_copies(self, problem):
        N, n, m = problem.N, problem.n, problem.m
        kx = N if problem.x_cones else 0
        ku = N - 1 if problem.u_cones else 0
        self.zc, self.yc, self.zc_prev = (np.zeros((kx, n)) for _ in range(3))
        self.wc, self.gc, self.wc_prev = (np.zeros((ku, m)) for _ in range(3))

    def reset(self):
        """Cold start: zero slacks, duals and multipliers."""
        for arr in (self.x, self.u, self.z, self.w, self.y, self.g, self.nu_x, self.nu_u,
                    self.nu_x_prev, self.nu_u_prev, self.qt, self.rt, self.p, self.d, self.z_prev,
                    self.w_prev, self.zc, self.yc, self.zc_prev, self.wc, self.gc, self.wc_prev):
            arr[...] = 0.0
        self.has_solution = False
        # forget the polish's last verified active set (both engines' records)
        self.verified_set = None
        if self.polish is not None:
            self.polish.verified[-1] = 0

    def shift(self):
        """Receding-horizon warm start: move every stage one step earlier, repeat the last."""
        for arr in (self.z, self.w, self.y, self.g, self.nu_x, self.nu_u, self.zc, self.yc,
                    self.wc, self.gc):
            if len(arr) > 1:
                arr[:-1] = arr[1:]   # NumPy buffers overlapping copies

    def resize_halfspaces(self, problem):
        """Reallocate multipliers when the number of halfspace rows changes, and the cones'
        copies when cones appear or go (a copy that stays keeps its warm start)."""
        N = problem.N
        if (len(self.zc) > 0) != bool(problem.x_cones) or \
                (len(self.wc) > 0) != bool(problem.u_cones):
            self._cone_copies(problem)
        px, pu = problem.x_sets.num_halfspaces, problem.u_sets.num_halfspaces
        if self.nu_x.shape[1] != px:
            self.nu_x, self.nu_x_prev = np.zeros((N, px)), np.zeros((N, px))
        if self.nu_u.shape[1] != pu:
            self.nu_u, self.nu_u_prev = np.zeros((N - 1, pu)), np.zeros((N - 1, pu))
        if self.polish is not None and (self.polish.px, self.polish.pu) != (px, pu):
            self.polish = PolishArrays(problem, _polish_layout(problem))


def _polish_layout(problem):
    """The core's description of its polishing arrays, or ``None`` without the C core."""
    try:
        from . import _core
    except ImportError:
        return None
    return _core.polish_layout(problem.n, problem.m, problem.N, problem.x_sets.num_halfspaces,
                               problem.u_sets.num_halfspaces)


#: The NumPy dtype of each C type of the polishing arrays (``tinympc._core.polish_layout``).
POLISH_DTYPES = {"tiny_float": np.float64, "tiny_mask": np.uint8}

#: The duals among the polishing arrays: the key of each in a polish's ``duals`` and its
#: array (:class:`PolishArrays`, :meth:`PolishArrays.duals_snapshot`).
DUAL_FIELDS = {"x_box": "lam_x", "u_box": "lam_u", "x_rows": "eta_x", "u_rows": "eta_u",
               "dynamics": "mu", "x_cone": "cone_x", "u_cone": "cone_u"}
_DUAL_ARRAYS = frozenset(DUAL_FIELDS.values())


class PolishDuals(Mapping):
    """A polish's duals (keys :data:`DUAL_FIELDS`) from a copy of the polishing arrays' one
    buffer of them, each an array (stages, dim) made on first access; ``x_cone``'s row of
    x_1 is 0 (x_1 = x0 is data)."""

    __slots__ = ("_buf", "_views", "_made")

    def __init__(self, buf, views):
        self._buf, self._views, self._made = buf, views, {}

    def __getitem__(self, key):
        made = self._made.get(key)
        if made is None:
            a, b, shape = self._views[key]
            made = self._made[key] = self._buf[a:b].reshape(shape)
            if key == "x_cone" and len(made):
                made[0] = 0.0
        return made

    def __iter__(self):
        return iter(self._views)

    def __len__(self):
        return len(self._views)


class PolishArrays:
    """The arrays of the compiled polish (``tiny_polish_workspace``), allocated from the
    core's own description of them (``tinympc._core.polish_layout``, the list
    ``TINY_POLISH_ARRAYS`` of tinympc_core.h, whose comment says what each holds).

    ``fields`` is their order across the binding; each is a float64 array (``tiny_float``)
    or, for the masks ``active, active_prev, guess, verified``, a uint8 one (``tiny_mask``,
    :data:`POLISH_DTYPES`). Python reads the stage-shaped views
    ``lam_x, lam_u, eta_x, eta_u, cone_x, cone_u, x, u, mu`` (the polished point and its
    duals) and the masks ``x_upper, x_lower, x_rows, u_upper, u_lower, u_rows`` and the
    cones' states ``x_cones, u_cones`` (at each cone's axis component; views into ``active``).
    """

    def __init__(self, problem, layout):
        N, n, m = problem.N, problem.n, problem.m
        px, pu = problem.x_sets.num_halfspaces, problem.u_sets.num_halfspaces
        self.px, self.pu = px, pu
        self.fields = tuple(entry[0] for entry in layout)
        shapes = dict(lam_x=(N, n), lam_u=(N - 1, m), eta_x=(N, px), eta_u=(N - 1, pu),
                      x=(N, n), u=(N - 1, m), mu=(N, n), cone_x=(N, n), cone_u=(N - 1, m))
        # the duals side by side in one buffer: a solve's snapshot of them is one copy
        counts = {name: count for name, count, _ in layout}
        self._duals = np.zeros(sum(counts[f] for f in DUAL_FIELDS.values()))
        self._dual_views, offset = {}, 0
        for key, name in DUAL_FIELDS.items():
            self._dual_views[key] = (offset, offset + counts[name], shapes[name])
            setattr(self, name, self._duals[offset:offset + counts[name]])
            offset += counts[name]
        for name, count, ctype in layout:
            if name not in _DUAL_ARRAYS:
                setattr(self, name, np.zeros(count, POLISH_DTYPES[ctype]))
        for name, shape in shapes.items():
            setattr(self, name, getattr(self, name).reshape(shape))
        views, offset = [], 0
        for shape in [(N, n), (N, n), (N, px), (N - 1, m), (N - 1, m), (N - 1, pu), (N, n),
                      (N - 1, m)]:
            size = shape[0] * shape[1]
            views.append(self.active[offset:offset + size].reshape(shape))
            offset += size
        (self.x_upper, self.x_lower, self.x_rows, self.u_upper, self.u_lower,
         self.u_rows, self.x_cones, self.u_cones) = views

    def duals_snapshot(self):
        """The duals of the last polish (:class:`PolishDuals`: one copy of their buffer)."""
        return PolishDuals(self._duals.copy(), self._dual_views)
