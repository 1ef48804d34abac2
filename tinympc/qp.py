"""The stated MPC problem as a standard-form QP, for reference solvers and comparisons.

    minimize 1/2 v' P v + c' v   s.t.  G v <= h,  E v = b,  lb <= v <= ub

with ``v = [x_1, ..., x_N, u_1, ..., u_{N-1}]`` (or interleaved
``[x_1, u_1, x_2, ..., u_{N-1}, x_N]`` with ``order="interleaved"``). The QP's
objective equals :meth:`MPCProblem.objective` minus the constant of the references.
"""

from __future__ import annotations     # the annotations name scipy.sparse, imported on use

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .problem import stage_matrix, stage_vector

if TYPE_CHECKING:
    import scipy.sparse as sp


@dataclass
class StandardQP:
    P: sp.csc_matrix
    q: np.ndarray
    G: sp.csc_matrix
    h: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    x_index: np.ndarray   # (N, n) positions of the states in v
    u_index: np.ndarray   # (N-1, m) positions of the inputs in v
    constant: float

    def split(self, v):
        """Split a QP solution ``v`` into ``(x (N, n), u (N-1, m))``."""
        v = np.asarray(v)
        return v[self.x_index], v[self.u_index]


def to_qp(problem, x0, order="states_first"):
    """Build the standard-form QP of ``problem`` from the initial state ``x0``.

    The dynamics rows are ``x_1 = x0`` and ``x_{k+1} - A x_k - B u_k = f``, in this
    order (so that their duals line up with :attr:`Solution.dynamics_dual`);
    halfspace rows follow stage by stage, states first. Bounds go to ``lb``/``ub``;
    the stage-1 state bounds are kept (x0 must satisfy them).
    """
    import scipy.sparse as sp     # on use: scipy.sparse is half of `import tinympc`
    p = problem
    N, n, m = p.N, p.n, p.m
    x0 = p.check_x0(x0)
    nv = N * n + (N - 1) * m
    if order == "states_first":
        x_index = np.arange(N * n).reshape(N, n)
        u_index = N * n + np.arange((N - 1) * m).reshape(N - 1, m)
    elif order == "interleaved":
        base = np.arange(N) * (n + m)
        x_index = base[:, None] + np.arange(n)
        u_index = base[:-1, None] + n + np.arange(m)
    else:
        raise ValueError(f"order: must be 'states_first' or 'interleaved', got {order!r}")
    q_eff, r_eff, const = p.linear_terms()
    P = sp.lil_matrix((nv, nv))
    c = np.zeros(nv)
    for k in range(N):
        W = p.Qf if k == N - 1 else stage_matrix(p.Q, k)
        ix = x_index[k]
        P[np.ix_(ix, ix)] = W
        c[ix] = q_eff[k]
    for k in range(N - 1):
        iu = u_index[k]
        P[np.ix_(iu, iu)] = stage_matrix(p.R, k)
        c[iu] = r_eff[k]
    E = sp.lil_matrix((N * n, nv))
    b = np.zeros(N * n)
    E[np.ix_(range(n), x_index[0])] = np.eye(n)
    b[:n] = x0
    for k in range(N - 1):
        rows = range((k + 1) * n, (k + 2) * n)
        E[np.ix_(rows, x_index[k + 1])] = np.eye(n)
        E[np.ix_(rows, x_index[k])] = -stage_matrix(p.A, k)
        E[np.ix_(rows, u_index[k])] = -stage_matrix(p.B, k)
        b[(k + 1) * n:(k + 2) * n] = stage_vector(p.f, k)
    G_rows, h_vals = [], []
    for sets, index in ((p.x_sets, x_index), (p.u_sets, u_index)):
        Gs, hs = sets.halfspaces                  # the rows as stated
        for k in range(sets.stages):
            for i in range(sets.num_halfspaces):
                if np.isfinite(hs[k, i]):
                    row = np.zeros(nv)
                    row[index[k]] = Gs[k, i]
                    G_rows.append(row)
                    h_vals.append(hs[k, i])
    G = sp.csc_matrix(np.array(G_rows)) if G_rows else sp.csc_matrix((0, nv))
    lb = np.full(nv, -np.inf)
    ub = np.full(nv, np.inf)
    lb[x_index] = p.x_sets.lower
    ub[x_index] = p.x_sets.upper
    lb[u_index] = p.u_sets.lower
    ub[u_index] = p.u_sets.upper
    return StandardQP(P=sp.csc_matrix(P), q=c, G=G, h=np.array(h_vals), A=sp.csc_matrix(E), b=b,
                      lb=lb, ub=ub, x_index=x_index, u_index=u_index, constant=const)
