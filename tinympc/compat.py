"""Compatibility with the official ``tinympc`` Python API (PyPI ``tinympc`` 0.0.8).

Code written for the official wrapper runs unchanged::

    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, rho=1.0, fdyn=f, x_min=..., x_max=..., u_min=..., u_max=...,
               max_iter=100, adaptive_rho=0)
    prob.set_x0(x0)
    prob.set_x_ref(x_ref)          # (nx,) or (nx, N), as in the official API
    solution = prob.solve()        # a dict: "states_all", "controls_all", "controls"
    prob.update_settings(en_input_bound=0, max_iter=50)
    Kinf, Pinf, Quu_inv, AmBKt = prob.compute_cache_terms()
    prob.codegen("out")            # C project; ``pip install ./out`` gives ``import tinympcgen``

Arrays follow the official orientation here: bounds and references are
(dim,) or (dim, stages); ``states_all`` is (N, nx) and ``controls_all`` (N-1, nu).

Every remaining difference from the official solver is listed in ``docs/compat.md``;
the main one: the official solver's terminal cost is the infinite-horizon
cost-to-go of ``(Q + rho I, R + rho I)``, so its solution depends on rho. Ours
solves the stated problem: the terminal weight is the LQR cost-to-go of
``(A, B, Q, R)`` (``Qf=None``), and rho only affects convergence.

The constraints given through this API are kept in their official terms by
:class:`OfficialConstraints`, whose :meth:`~OfficialConstraints.set_arguments` is the
one place that turns them (and the official ``en_*`` flags) into
:class:`~tinympc.problem.MPCProblem` set arguments.
"""

import numpy as np

from ._validate import as_matrix
from .errors import DataError, SettingsError

#: The official ``TinySettings`` fields, every one accepted by ``setup`` and ``update_settings``.
OFFICIAL_SETTINGS = ("abs_pri_tol", "abs_dua_tol", "max_iter", "check_termination",
                     "en_state_bound", "en_input_bound", "en_state_soc", "en_input_soc",
                     "en_state_linear", "en_input_linear", "adaptive_rho", "adaptive_rho_min",
                     "adaptive_rho_max", "adaptive_rho_enable_clipping")

#: Official enable flag -> the constraint family of :class:`OfficialConstraints` it switches.
ENABLE_FLAGS = {"en_state_bound": "x_bounds", "en_input_bound": "u_bounds",
                "en_state_linear": "x_linear", "en_input_linear": "u_linear",
                "en_state_soc": "x_cones", "en_input_soc": "u_cones"}

#: The official defaults where they differ from :class:`tinympc.Settings` (absolute
#: tolerances only, 1000 iterations); the official ``rho`` default is 1.0, as ours.
OFFICIAL_DEFAULTS = dict(abs_pri_tol=1e-3, abs_dua_tol=1e-3, rel_pri_tol=0.0, rel_dua_tol=0.0,
                         max_iter=1000)

# The official adaptive-rho clipping interval (tiny_set_default_settings).
_RHO_CLIP_DEFAULTS = dict(adaptive_rho_min=1.0, adaptive_rho_max=100.0,
                          adaptive_rho_enable_clipping=True)



def official_flag(name, value):
    """An official 0/1 flag (``adaptive_rho=0``, ``en_input_bound=1``) as a bool."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise SettingsError(name, f"must be 0, 1, True or False (an official tinympc flag), "
                              f"got {value!r}")


def _official_stagewise(name, value, dim, stages):
    """Official orientation (dim,), (dim, 1) or (dim, stages) -> ours (dim,) or (stages, dim).

    Scalars are passed through (this package's broadcast).
    """
    if value is None:
        return None
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 2:
        if arr.shape == (dim, 1):
            return arr[:, 0]
        if arr.shape != (dim, stages):
            raise DataError(name, f"has shape {arr.shape}, expected ({dim},) or ({dim}, {stages}) "
                                  "(official tinympc orientation)")
        return arr.T
    if arr.ndim == 1 and arr.shape != (dim,):
        raise DataError(name, f"has shape {arr.shape}, expected ({dim},) or ({dim}, {stages}) "
                              "(official tinympc orientation)")
    return arr


def _fdyn(fdyn, n):
    """The official affine term ``fdyn`` ((nx,) or (nx, 1)) as our ``f`` (n,)."""
    if fdyn is None:
        return None
    f = as_matrix("fdyn", fdyn, np.shape(fdyn))       # real, finite: named as passed
    if f.shape == (n, 1):
        f = f[:, 0]
    if f.shape != (n,):
        raise DataError("fdyn", f"has shape {f.shape}, expected ({n},) or ({n}, 1)")
    return f


def _rows(a_name, A, b_name, b, dim):
    """A checked pair ``(A (p, dim), b (p,))`` of official row constraints, or ``None``."""
    if A is None and b is None:
        return None
    if A is None or b is None:
        raise DataError(a_name, f"needs both {a_name} and {b_name}")
    A = np.asarray(A, dtype=np.float64)
    b = np.ravel(np.asarray(b, dtype=np.float64))     # the official (p, 1) or (p,)
    A = A.reshape(0, dim) if A.size == 0 else A
    if A.ndim != 2 or A.shape[1] != dim:
        raise DataError(a_name, f"has shape {A.shape}, expected (p, {dim})")
    if b.shape != (A.shape[0],):
        raise DataError(b_name, f"has {b.size} entries, expected {A.shape[0]} (the rows of "
                                f"{a_name})")
    return A, b


def _stack_rows(linear, equal, dim):
    """The halfspace rows ``(G, h)`` of the inequalities ``linear`` and the equalities
    ``equal`` (each ``(A, b)`` or ``None``): an equality row is the pair ``a'v <= b``,
    ``-a'v <= -b``."""
    G, h = [np.zeros((0, dim))], [np.zeros(0)]
    if linear is not None:
        G.append(linear[0])
        h.append(linear[1])
    if equal is not None:
        G += [equal[0], -equal[0]]
        h += [equal[1], -equal[1]]
    return np.vstack(G), np.concatenate(h)


def official_cones(a_name, A, q_name, q, c_name, c, dim):
    """Official cone arguments of one family as ``(start, size, coefficient)`` triples.

    ``A`` (start indices), ``q`` (sizes, the last entry of each cone is its axis) and
    ``c`` (coefficients) are equally long; cone j is
    ``||v[A_j : A_j + q_j - 1]|| <= c_j v[A_j + q_j - 1]`` on a vector of length ``dim``.
    """
    A, q, c = (np.ravel(np.asarray([] if v is None else v)) for v in (A, q, c))
    if not (A.size == q.size == c.size):
        raise DataError(q_name, f"{a_name}, {q_name} and {c_name} must have one entry per "
                                f"cone, got {A.size}, {q.size} and {c.size}")
    cones = []
    for j in range(A.size):
        start, size = A[j], q[j]
        if start != int(start) or size != int(size):
            raise DataError(a_name, f"cone {j}: start and size must be integers, got "
                                    f"{start!r} and {size!r}")
        start, size, coef = int(start), int(size), float(c[j])
        if size < 2 or start < 0 or start + size > dim:
            raise DataError(q_name, f"cone {j}: entries {start}..{start + size - 1} (size "
                                    f"{size}, at least 2) must lie in 0..{dim - 1}")
        if not (np.isfinite(coef) and coef > 0):
            raise DataError(c_name, f"cone {j}: the coefficient must be finite and positive, "
                                    f"got {coef!r}")
        cones.append((start, size, coef))
    return cones


class OfficialConstraints:
    """The constraints given through the official API, in its terms.

    Each family (``x_bounds``, ``u_bounds``, ``x_linear``, ``u_linear``, ``x_cones``,
    ``u_cones``) holds its data and an ``enabled`` flag (the official ``en_*`` settings).
    :meth:`set_arguments` converts the enabled families into the full set of
    :meth:`MPCProblem.set_constraints <tinympc.problem.MPCProblem.set_constraints>`
    arguments (a disabled family becomes "no constraint"): adding a constraint kind
    means one ``set_*`` method here and one entry there.
    """

    def __init__(self, n, m, N):
        self.n, self.m, self.N = n, m, N
        self.data = dict(x_bounds=(None, None), u_bounds=(None, None),
                         x_linear=None, u_linear=None, x_cones=None, u_cones=None,
                         x_equal=None, u_equal=None)
        self.enabled = dict.fromkeys(self.data, False)

    def saved(self):
        """A copy of the data and flags, for :meth:`restore` (the values are replaced,
        never mutated)."""
        return dict(self.data), dict(self.enabled)

    def restore(self, saved):
        self.data, self.enabled = dict(saved[0]), dict(saved[1])

    def set_bounds(self, x_min, x_max, u_min, u_max):
        """Official ``set_bound_constraints``: ``None`` (or ``[]``, as in the official README)
        means unbounded, scalars apply to every entry; enables both families."""
        n, m, N = self.n, self.m, self.N
        x_min, x_max, u_min, u_max = (None if v is not None and np.size(v) == 0 else v
                                      for v in (x_min, x_max, u_min, u_max))
        self.data["x_bounds"] = (_official_stagewise("x_min", x_min, n, N),
                                 _official_stagewise("x_max", x_max, n, N))
        self.data["u_bounds"] = (_official_stagewise("u_min", u_min, m, N - 1),
                                 _official_stagewise("u_max", u_max, m, N - 1))
        self.enabled["x_bounds"] = self.enabled["u_bounds"] = True

    def set_linear(self, Alin_x, blin_x, Alin_u, blin_u):
        """Official ``set_linear_constraints``: ``Alin_x x_k <= blin_x`` at every stage.

        A family with no rows (or ``None``) is disabled, as in the official API.
        """
        x = _rows("Alin_x", Alin_x, "blin_x", blin_x, self.n)
        u = _rows("Alin_u", Alin_u, "blin_u", blin_u, self.m)
        for fam, pair in (("x_linear", x), ("u_linear", u)):
            self.data[fam] = pair
            self.enabled[fam] = pair is not None and pair[0].shape[0] > 0

    def set_cones(self, Acu, qcu, cu, Acx, qcx, cx):
        """Official ``set_cone_constraints`` (inputs first, then states, as the official).

        Cone j of a family: ``||v[A_j : A_j + q_j - 1]|| <= c_j v[A_j + q_j - 1]`` (the
        ``q_j`` entries starting at ``A_j``, the last one the axis), at every stage; a
        family is enabled when it has cones, as in the official. They become
        :class:`~tinympc.sets.ConeSets` (exact projection for any coefficient; the
        official's is exact only for c = 1).
        """
        u = official_cones("Acu", Acu, "qcu", qcu, "cu", cu, self.m)
        x = official_cones("Acx", Acx, "qcx", qcx, "cx", cx, self.n)
        for fam, cones in (("u_cones", u), ("x_cones", x)):
            self.data[fam] = [(list(range(start, start + size)), coef)
                              for start, size, coef in cones] or None
            self.enabled[fam] = bool(cones)

    def set_equalities(self, Aeq_x, beq_x, Aeq_u=None, beq_u=None):
        """Official ``set_equality_constraints``: ``Aeq_x x_k = beq_x``, ``Aeq_u u_k = beq_u``
        at every stage (the states from x_2: x_1 = x0 is data).

        Unlike the official wrapper, this does not replace the linear inequalities (the
        official's ``set_linear_constraints`` with the pair overwrites them): equalities are
        a family of their own. Each equality row enters the halfspace set as the pair
        ``a'v <= b``, ``-a'v <= -b``, whose intersection with the box is projected exactly,
        so the answer meets the equality to the polish's tolerance (and ADMM's without it);
        the polish holds each pair as one equality row with a sign-free multiplier
        (:func:`tinympc.polish.twin_rows`).
        """
        x = _rows("Aeq_x", Aeq_x, "beq_x", beq_x, self.n)
        u = _rows("Aeq_u", Aeq_u, "beq_u", beq_u, self.m)
        for fam, pair in (("x_equal", x), ("u_equal", u)):
            self.data[fam] = pair
            self.enabled[fam] = pair is not None and pair[0].shape[0] > 0

    def set_arguments(self):
        """The enabled families as :class:`~tinympc.problem.MPCProblem` set arguments."""
        d, on = self.data, self.enabled
        x_min, x_max = d["x_bounds"] if on["x_bounds"] else (None, None)
        u_min, u_max = d["u_bounds"] if on["u_bounds"] else (None, None)
        x_rows = _stack_rows(d["x_linear"] if on["x_linear"] else None,
                             d["x_equal"] if on["x_equal"] else None, self.n)
        u_rows = _stack_rows(d["u_linear"] if on["u_linear"] else None,
                             d["u_equal"] if on["u_equal"] else None, self.m)
        return dict(x_min=-np.inf if x_min is None else x_min,
                    x_max=np.inf if x_max is None else x_max,
                    u_min=-np.inf if u_min is None else u_min,
                    u_max=np.inf if u_max is None else u_max,
                    x_halfspaces=x_rows, u_halfspaces=u_rows,
                    x_cones=d["x_cones"] if on["x_cones"] and d["x_cones"] else (),
                    u_cones=d["u_cones"] if on["u_cones"] and d["u_cones"] else ())


class OfficialSolution(dict):
    """What the official ``solve()`` returns: a dict with exactly its three keys.

    ``states_all`` (N, nx), ``controls_all`` (N-1, nu) and ``controls`` (nu,), the
    first input. The native :class:`~tinympc.solution.Solution` is ``.native``; its
    attributes (``status``, ``iterations``, duals, ...) are also read through this object.
    """

    def __init__(self, solution):
        super().__init__(states_all=solution.x, controls_all=solution.u,
                         controls=solution.u[0])
        self.native = solution

    def __getattr__(self, name):
        if name == "native":     # not yet set (unpickling): no recursion
            raise AttributeError(name)
        return getattr(self.native, name)


def clipped_ladder(clip, rho):
    """The default rho ladder restricted to ``[adaptive_rho_min, adaptive_rho_max]`` (absolute
    rho values) when ``adaptive_rho_enable_clipping`` is on; the multiplier 1 always stays."""
    from .settings import Settings

    ladder = Settings._defaults["rho_ladder"]
    if not clip["adaptive_rho_enable_clipping"]:
        return ladder
    lo, hi = clip["adaptive_rho_min"], clip["adaptive_rho_max"]
    return tuple(sorted({f for f in ladder if lo <= rho * f <= hi} | {1.0}))


def lqr_cache_terms(A, B, Q, R, rho):
    """The official cache terms: the infinite-horizon LQR of ``(Q + rho I, R + rho I)``.

    Returns ``(Kinf (m, n), Pinf (n, n), Quu_inv (m, m), AmBKt (n, n))`` with ``Pinf``
    the stabilizing solution of the discrete algebraic Riccati equation (the official
    wrapper iterates the recursion to it), ``Quu_inv = (R + rho I + B' Pinf B)^-1``,
    ``Kinf = Quu_inv B' Pinf A`` and ``AmBKt = (A - B Kinf)'``.
    """
    n, m = B.shape
    Qr, Rr = Q + rho * np.eye(n), R + rho * np.eye(m)
    import scipy.linalg     # on use: at the top it adds about 30 ms to `import tinympc`
    P = scipy.linalg.solve_discrete_are(A, B, Qr, Rr)
    P = 0.5 * (P + P.T)
    Quu_inv = np.linalg.inv(Rr + B.T @ P @ B)
    Quu_inv = 0.5 * (Quu_inv + Quu_inv.T)
    K = Quu_inv @ (B.T @ P @ A)
    return K, P, Quu_inv, (A - B @ K).T


def lqr_cache_sensitivity(A, B, Q, R, rho):
    """Exact derivatives ``(dK, dP, dC1, dC2)`` of :func:`lqr_cache_terms` with respect to rho.

    Differentiating the Riccati equation at the optimal gain (the terms in dK vanish):
    ``dP = Acl' dP Acl + I + K'K`` (a Stein equation, ``Acl = A - B K``), then
    ``dC1 = -C1 (I + B' dP B) C1``, ``dK = C1 (B' dP A - (I + B' dP B) K)`` and
    ``dC2 = -(B dK)'``.
    """
    import scipy.linalg
    K, P, C1, AmBKt = lqr_cache_terms(A, B, Q, R, rho)
    n, m = B.shape
    dP = scipy.linalg.solve_discrete_lyapunov(AmBKt, np.eye(n) + K.T @ K)
    dP = 0.5 * (dP + dP.T)
    dH = np.eye(m) + B.T @ dP @ B
    dC1 = -C1 @ dH @ C1
    dK = C1 @ (B.T @ dP @ A - dH @ K)
    return dK, dP, dC1, -(B @ dK).T


class OfficialAPI:
    """Mixin giving :class:`tinympc.TinyMPC` the official wrapper's methods."""

    _official = None   # OfficialConstraints once setup(...) was called
    _rho_clip = _RHO_CLIP_DEFAULTS   # the official adaptive-rho clipping (replaced, never mutated)

    # ----------------------------------------------------------------- setup
    def setup(self, A, B, Q, R, N, rho=1.0, fdyn=None, x_min=None, x_max=None, u_min=None,
              u_max=None, cone_constraints=None, verbose=False, **settings):
        """Official ``setup``: build the problem and the caches.

        ``settings`` takes every official setting name (:data:`OFFICIAL_SETTINGS`; flags as
        0/1 or bools) and this package's own (:class:`tinympc.Settings`). As in the
        official wrapper, bounds given here are enabled whatever ``en_state_bound`` /
        ``en_input_bound`` say (it sets them after the settings).
        """
        from .problem import MPCProblem
        from .settings import Settings

        A = np.asarray(A, dtype=np.float64)
        B = np.asarray(B, dtype=np.float64)
        n = A.shape[0] if A.ndim == 2 else 0
        m = B.shape[1] if B.ndim == 2 else 0
        cons = OfficialConstraints(n, m, N)
        if cone_constraints is not None:
            if not isinstance(cone_constraints, dict):
                raise DataError("cone_constraints", "must be a dict with the keys Acu, qcu, "
                                f"cu, Acx, qcx, cx, got {type(cone_constraints).__name__}")
            keys = ("Acu", "qcu", "cu", "Acx", "qcx", "cx")
            unknown = [k for k in cone_constraints if k not in keys]
            if unknown:
                raise DataError("cone_constraints", f"unknown key {unknown[0]!r}: the keys are "
                                                    + ", ".join(keys))
            cons.set_cones(**{k: cone_constraints.get(k) for k in keys})
        self._rho_clip = _RHO_CLIP_DEFAULTS
        native = self._official_settings(settings, cons, rho=rho)
        if any(v is not None for v in (x_min, x_max, u_min, u_max)):
            cons.set_bounds(x_min, x_max, u_min, u_max)
        problem = MPCProblem(A, B, Q, R, N, f=_fdyn(fdyn, n), **cons.set_arguments())
        st = Settings(rho=rho, verbose=bool(verbose), **{**OFFICIAL_DEFAULTS, **native})
        self._setup(problem, st)
        self._official = cons
        self._sensitivity = None
        self._x0 = np.zeros(problem.n)    # the official workspace starts at x = 0

    def _official_settings(self, kwargs, cons=None, rho=None):
        """Consume the official setting names of ``kwargs``; return this package's settings.

        ``en_*`` flags switch constraint families of the official constraints (only for a
        solver set up with ``setup``); ``adaptive_rho*`` map onto ``adaptive_rho`` and the
        cached rho ladder. Called by ``setup`` (with its new ``cons``) and by
        ``update_settings``, where everything is checked before anything changes.
        """
        kwargs = dict(kwargs)
        flags = {k: official_flag(k, kwargs.pop(k)) for k in ENABLE_FLAGS if k in kwargs}
        target = cons if cons is not None else self._official
        if flags and target is None:
            raise SettingsError(next(iter(flags)),
                                "is an official tinympc setting that switches the constraints "
                                "given through setup(...)/set_*_constraints; this solver was "
                                "built from an MPCProblem: change its constraints with "
                                "update(...)")
        if "adaptive_rho" in kwargs:
            kwargs["adaptive_rho"] = official_flag("adaptive_rho", kwargs["adaptive_rho"])
        clip = self._rho_clip_update(kwargs)
        if clip is not None or (target is not None and kwargs.get("adaptive_rho") is True):
            clip = clip if clip is not None else self._rho_clip
            if rho is None:
                rho = kwargs.get("rho", self.settings.rho)
            kwargs.setdefault("rho_ladder", clipped_ladder(clip, rho))
        if cons is None:
            self.settings.copy().update(**kwargs)   # the rest is valid: now change things
        if clip is not None:
            self._rho_clip = clip
        if flags and target is self._official:
            self._change_official(lambda c: c.enabled.update(
                {ENABLE_FLAGS[k]: on for k, on in flags.items()}))
        elif flags:
            target.enabled.update({ENABLE_FLAGS[k]: on for k, on in flags.items()})
        return kwargs

    def _rho_clip_update(self, kwargs):
        """Pop the ``adaptive_rho_min/max/enable_clipping`` of ``kwargs``: the new clip or None."""
        keys = [k for k in _RHO_CLIP_DEFAULTS if k in kwargs]
        if not keys:
            return None
        clip = dict(self._rho_clip)
        for k in keys:
            v = kwargs.pop(k)
            if k == "adaptive_rho_enable_clipping":
                v = official_flag(k, v)
            elif not (isinstance(v, (int, float, np.number)) and not isinstance(v, bool)
                      and v > 0 and np.isfinite(v)):
                raise SettingsError(k, f"must be a finite positive number, got {v!r}")
            clip[k] = v
        if clip["adaptive_rho_min"] > clip["adaptive_rho_max"]:
            raise SettingsError("adaptive_rho_min", f"exceeds adaptive_rho_max "
                                f"({clip['adaptive_rho_min']:g} > {clip['adaptive_rho_max']:g})")
        return clip

    def _change_official(self, change):
        """Apply ``change`` to the official constraints and the problem, or neither."""
        cons = self._official
        saved = cons.saved()
        change(cons)
        try:
            self.update(**cons.set_arguments())
        except Exception:
            cons.restore(saved)
            raise

    # --------------------------------------------------------------- results
    def _present(self, solution):
        """The official dict after ``setup(...)``; the native Solution otherwise."""
        return solution if self._official is None else OfficialSolution(solution)

    @property
    def nx(self):
        """Number of states (official attribute)."""
        self._require_setup()
        return self.problem.n

    @property
    def nu(self):
        """Number of inputs (official attribute)."""
        self._require_setup()
        return self.problem.m

    @property
    def N(self):
        """Horizon: number of knot points (official attribute)."""
        self._require_setup()
        return self.problem.N

    # ------------------------------------------------------------- setters
    def set_x0(self, x0):
        """Official ``set_x0``: the initial state used by ``solve()``."""
        self._require_setup()
        self._x0 = self.problem.check_x0(x0).copy()

    def set_x_ref(self, x_ref):
        """Official ``set_x_ref``: (nx,) or (nx, N)."""
        self._require_setup()
        self.update(x_ref=_official_stagewise("x_ref", x_ref, self.problem.n, self.problem.N))

    def set_u_ref(self, u_ref):
        """Official ``set_u_ref``: (nu,) or (nu, N-1)."""
        self._require_setup()
        self.update(u_ref=_official_stagewise("u_ref", u_ref, self.problem.m, self.problem.N - 1))

    def _constraints(self, method):
        self._require_setup()
        if self._official is None:
            raise DataError("problem", f"{method} is the official API's setter for a solver "
                                       "set up with setup(...); this solver was built from an "
                                       "MPCProblem: change its constraints with update(...)")
        return self._official

    def set_bound_constraints(self, x_min=None, x_max=None, u_min=None, u_max=None):
        """Official ``set_bound_constraints``: (dim,) or (dim, stages) arrays, ``None`` unbounded.

        As in the official API it replaces all four bounds and enables both families.
        """
        self._constraints("set_bound_constraints")
        self._change_official(lambda c: c.set_bounds(x_min, x_max, u_min, u_max))

    def set_linear_constraints(self, Alin_x=None, blin_x=None, Alin_u=None, blin_u=None):
        """Official ``set_linear_constraints``: ``Alin_x x_k <= blin_x``, ``Alin_u u_k <= blin_u``
        at every stage (exact: the projection onto the box intersected with the halfspaces)."""
        self._constraints("set_linear_constraints")
        self._change_official(lambda c: c.set_linear(Alin_x, blin_x, Alin_u, blin_u))

    def set_cone_constraints(self, Acu, qcu, cu, Acx, qcx, cx):
        """Official ``set_cone_constraints(Acu, qcu, cu, Acx, qcx, cx)``: second-order cones
        on the inputs and the states at every stage (:meth:`OfficialConstraints.set_cones`).
        As in the official, the arguments are taken in this order (the official rocket
        example passes the states' arrays first, so its coefficients swap sides in both)."""
        self._constraints("set_cone_constraints")
        self._change_official(lambda c: c.set_cones(Acu=Acu, qcu=qcu, cu=cu, Acx=Acx, qcx=qcx,
                                                    cx=cx))

    def set_equality_constraints(self, Aeq_x, beq_x, Aeq_u=None, beq_u=None):
        """Official ``set_equality_constraints``: ``Aeq_x x_k = beq_x``, ``Aeq_u u_k = beq_u``
        at every stage (:meth:`OfficialConstraints.set_equalities`)."""
        self._constraints("set_equality_constraints")
        self._change_official(lambda c: c.set_equalities(Aeq_x=Aeq_x, beq_x=beq_x, Aeq_u=Aeq_u,
                                                         beq_u=beq_u))

    # -------------------------------------------------------- cache terms
    def compute_cache_terms(self):
        """Official ``compute_cache_terms``: ``(Kinf, Pinf, Quu_inv, AmBKt)`` for the setup rho.

        Same shapes and meaning as the official's: the infinite-horizon LQR of
        ``(Q + rho I, R + rho I)`` (:func:`lqr_cache_terms`), computed exactly (the
        stabilizing DARE solution). Informational here: the official wrapper loads them
        into its solver, this solver keeps its own caches, which are the exact
        finite-horizon Riccati matrices of every cached rho (:mod:`tinympc.cache`). Their
        stages before the convergence stage ``k_conv`` equal these ``Kinf`` and
        ``Quu_inv`` (to the recursion's tolerance); the stages near the horizon end
        differ, because the ADMM step is started from ``Qf + rho I``, not ``Pinf``.
        """
        self._require_setup()
        p = self.problem
        return lqr_cache_terms(p.A, p.B, p.Q, p.R, self.settings.rho)

    def compute_sensitivity_autograd(self):
        """Official ``compute_sensitivity_autograd``: ``(dK, dP, dC1, dC2)``, d/d rho of
        :meth:`compute_cache_terms`.

        Computed exactly by differentiating the Riccati equation
        (:func:`lqr_cache_sensitivity`), without autograd. This solver does not need them:
        it caches the exact matrices of every rho on its ladder and switches between
        them, instead of the official first-order update ``K + dK (rho' - rho)``.
        """
        self._require_setup()
        p = self.problem
        return lqr_cache_sensitivity(p.A, p.B, p.Q, p.R, self.settings.rho)

    def set_sensitivity_matrices(self, dK, dP, dC1, dC2):
        """Official ``set_sensitivity_matrices``: shapes are checked, the matrices are kept
        (``.sensitivity``) but unused: adaptive rho here switches between exact caches."""
        self._require_setup()
        n, m = self.problem.n, self.problem.m
        mats = {}
        for name, value, shape in (("dK", dK, (m, n)), ("dP", dP, (n, n)),
                                   ("dC1", dC1, (m, m)), ("dC2", dC2, (n, n))):
            arr = np.asarray(value, dtype=np.float64)
            if arr.shape != shape:
                raise DataError(name, f"has shape {arr.shape}, expected {shape}")
            if not np.all(np.isfinite(arr)):
                raise DataError(name, "contains NaN or inf")
            mats[name] = arr
        self._sensitivity = mats

    @property
    def sensitivity(self):
        """The matrices given to ``set_sensitivity_matrices`` (dict) or ``None``."""
        return getattr(self, "_sensitivity", None)

    def codegen_with_sensitivity(self, codegen_folder, dK, dP, dC1, dC2, verbose=False,
                                 **codegen_options):
        """Official ``codegen_with_sensitivity``: the same project as :meth:`codegen`.

        The official solver generates ``dK, dP, dC1, dC2`` to update its single cache to
        first order in rho when adaptive rho is on. This solver needs no sensitivity
        matrices: it caches (and generates) the exact Riccati matrices of every rho on its
        ladder. They are checked for shape and kept (:attr:`sensitivity`), then the
        project is written as by ``codegen(codegen_folder, verbose)`` (``codegen_options``:
        ``use_float``, ``polish``, ...).
        """
        self.set_sensitivity_matrices(dK, dP, dC1, dC2)
        return self.codegen(codegen_folder, verbose=verbose, **codegen_options)
