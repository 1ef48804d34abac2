"""Scaling of the variables (``Settings.scaling``): ADMM runs on ``x^ = s_x x``, ``u^ = s_u u``.

ADMM's penalty is one rho on every state and every input. When the cost weighs the
components very differently (the quadrotor: 400 on a position, 0.25 on an angular rate),
one rho is far too small for some and far too large for others, and ADMM crawls on active
state constraints: on the obstacle experiment's hardest steps 1272 to 7197 iterations
(docs/algorithm.md, "Scaling"). In the variables ``x^ = S x``, ``u^ = T u`` with

    ``"cost"``:  s_x = sqrt(diag Q),  s_u = sqrt(diag R)    (unit weights' diagonal)

the same steps take 30 to 122. The scaled problem is the stated one written in other units,
so its optimum is the stated optimum; every result is returned in the user's units:

- the model ``A^ = S A S^-1``, ``B^ = S B T^-1``, ``f^ = S f``; the weights
  ``Q^ = S^-1 Q S^-1`` (``Qf``, ``R`` alike) and linear terms ``q^ = S^-1 q``; references
  ``S x_ref``; boxes ``S x_min``; halfspaces ``G S^-1 x^ <= h`` (the same rows: the same
  multipliers);
- the solution ``x = S^-1 x^``, ``u = T^-1 u^`` (then clipped to the stated input box, which
  ``u^`` meets in the scaled box exactly: only round-off is clipped); the multipliers of the
  boxes and of the dynamics ``S`` times the scaled ones; the objective is unchanged;
- ``primal_residual`` and ``dual_residual`` are the scaled problem's (ADMM's), in its units.

Cones need one scale on each cone's components for ``||v_I|| <= c v_axis`` to stay a cone:
the components of a cone keep scale 1. Per-stage (time-varying) weights use the mean over the
stages of their diagonals. A zero weight keeps scale 1.
"""

import numpy as np

from .problem import MPCProblem

#: The values of ``Settings.scaling``.
MODES = ("none", "cost")


def _diagonal_scale(W):
    """sqrt of the diagonal of W (its mean over the stages when W is per stage); 1 where 0."""
    d = np.diagonal(W, axis1=-2, axis2=-1)
    if d.ndim == 2:
        d = d.mean(axis=0)
    return np.where(d > 0, np.sqrt(np.maximum(d, 0.0)), 1.0)


def _cone_components(cones):
    """Every component of a :class:`~tinympc.sets.ConeSets`' cones (axes included)."""
    if not cones.num_cones:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.asarray(i, dtype=np.int64) for i in cones.indices])


def _cone_argument(cones):
    """The ``x_cones=`` / ``u_cones=`` argument that gives ``cones`` again."""
    return [(idx, cones.coef[:, j]) for j, idx in enumerate(cones.indices)]


class Scaling:
    """``x^ = s_x x``, ``u^ = s_u u`` and the maps of a problem's data and results."""

    def __init__(self, s_x, s_u):
        self.s_x = np.asarray(s_x, dtype=np.float64)
        self.s_u = np.asarray(s_u, dtype=np.float64)

    @classmethod
    def of(cls, problem, mode):
        """The scaling ``mode`` gives ``problem`` (``None`` for ``"none"``)."""
        if mode == "none":
            return None
        s_x, s_u = _diagonal_scale(problem.Q), _diagonal_scale(problem.R)
        for s, cones in ((s_x, problem.x_cones), (s_u, problem.u_cones)):
            s[_cone_components(cones)] = 1.0
        return cls(s_x, s_u)

    # ------------------------------------------------------------ the data
    def model(self, A=None, B=None, f=None, Q=None, R=None, Qf=None):
        """The scaled model arguments (each as given: one matrix or one per stage)."""
        sx, su = self.s_x, self.s_u
        out = {}
        if A is not None:
            out["A"] = sx[:, None] * np.asarray(A, dtype=np.float64) / sx
        if B is not None:
            out["B"] = sx[:, None] * np.asarray(B, dtype=np.float64) / su
        if f is not None:
            out["f"] = np.asarray(f, dtype=np.float64) * sx
        for key, W, s in (("Q", Q, sx), ("Qf", Qf, sx), ("R", R, su)):
            if W is not None:
                out[key] = np.asarray(W, dtype=np.float64) / s[:, None] / s
        return out

    def sets(self, x_min=None, x_max=None, u_min=None, u_max=None, x_halfspaces=None,
             u_halfspaces=None, x_cones=None, u_cones=None):
        """The scaled constraint arguments (boxes times the scale, halfspace rows over it;
        the cones' components are unscaled)."""
        out = {}
        for key, value, s in (("x_min", x_min, self.s_x), ("x_max", x_max, self.s_x),
                              ("u_min", u_min, self.s_u), ("u_max", u_max, self.s_u)):
            if value is not None:
                out[key] = np.asarray(value, dtype=np.float64) * s
        for key, value, s in (("x_halfspaces", x_halfspaces, self.s_x),
                              ("u_halfspaces", u_halfspaces, self.s_u)):
            if value is not None:
                G, h = value
                out[key] = (np.asarray(G, dtype=np.float64) / s, h)
        for key, value in (("x_cones", x_cones), ("u_cones", u_cones)):
            if value is not None:
                out[key] = value
        return out

    def stated_sets(self, problem, given):
        """The scaled arguments of the sets that ``given`` (``set_constraints``' arguments,
        in its order) changed, read from ``problem`` after the change (validated)."""
        x_min, x_max, u_min, u_max, x_hs, u_hs, x_cones, u_cones = given
        xs, us = problem.x_sets, problem.u_sets
        x_box, u_box = x_min is not None or x_max is not None, u_min is not None or u_max is not None
        return self.sets(
            x_min=xs.lower if x_box else None, x_max=xs.upper if x_box else None,
            u_min=us.lower if u_box else None, u_max=us.upper if u_box else None,
            x_halfspaces=xs.halfspaces if x_hs is not None else None,
            u_halfspaces=us.halfspaces if u_hs is not None else None,
            x_cones=_cone_argument(problem.x_cones) if x_cones is not None else None,
            u_cones=_cone_argument(problem.u_cones) if u_cones is not None else None)

    def references(self, x_ref=None, u_ref=None, q=None, r=None):
        out = {}
        for key, value, s, times in (("x_ref", x_ref, self.s_x, True),
                                     ("u_ref", u_ref, self.s_u, True),
                                     ("q", q, self.s_x, False), ("r", r, self.s_u, False)):
            if value is not None:
                v = np.asarray(value, dtype=np.float64)
                out[key] = v * s if times else v / s
        return out

    def problem(self, p):
        """The scaled :class:`MPCProblem` of ``p`` (a new one)."""
        xs, us = p.x_sets, p.u_sets
        # an LQR-derived Qf stays derived: the scaled system's is the scaled one, S^-1 P S^-1
        args = self.model(A=p.A, B=p.B, f=p.f, Q=p.Q, R=p.R,
                          Qf=None if p.Qf_is_lqr else p.Qf)
        args.update(self.sets(x_min=xs.lower, x_max=xs.upper, u_min=us.lower, u_max=us.upper,
                              x_halfspaces=xs.halfspaces, u_halfspaces=us.halfspaces))
        args.update(self.references(x_ref=p.x_ref, u_ref=p.u_ref, q=p.q, r=p.r))
        cones = {key: _cone_argument(c) for key, c in (("x_cones", p.x_cones),
                                                      ("u_cones", p.u_cones)) if c.num_cones}
        return MPCProblem(N=p.N, **args, **cones)

    def check_cones(self, problem, x_cones=None, u_cones=None):
        """Cones given to ``update`` (``None``: unchanged) must be on unscaled components
        (their scale is 1); checked before anything changes."""
        from .errors import SettingsError
        from .sets import ConeSets
        for side, given, s, stages, dim in (("x", x_cones, self.s_x, problem.N, problem.n),
                                            ("u", u_cones, self.s_u, problem.N - 1, problem.m)):
            if given is None:
                continue
            cones = ConeSets(side, stages, dim, given)
            if np.any(s[_cone_components(cones)] != 1.0):
                raise SettingsError("scaling", f"{side}_cones on components the scaling chose "
                                               "(a cone needs one scale on its components); set "
                                               "scaling='none' for this problem")

    # --------------------------------------------------------- the results
    def to_scaled(self, x=None, u=None):
        return (None if x is None else np.asarray(x, dtype=np.float64) * self.s_x,
                None if u is None else np.asarray(u, dtype=np.float64) * self.s_u)

    def duals(self, d):
        """Multipliers of the scaled problem in the stated problem's terms (a new dict with
        the keys of ``d``: those of :attr:`Solution._DUALS`)."""
        out = dict(d)
        for key, s in (("dynamics_dual", self.s_x), ("x_box_dual", self.s_x),
                       ("u_box_dual", self.s_u), ("x_cone_dual", self.s_x),
                       ("u_cone_dual", self.s_u)):
            if out.get(key) is not None:
                out[key] = out[key] * s
        return out


class ScaledDuals:
    """A :class:`~tinympc.solution.DualSource` of the scaled problem seen in the stated
    problem's terms (the duals are computed on first access, as without scaling)."""

    __slots__ = ("source", "scaling")

    def __init__(self, source, scaling):
        self.source, self.scaling = source, scaling

    def duals(self, x):
        return self.scaling.duals(self.source.duals(x * self.scaling.s_x))
