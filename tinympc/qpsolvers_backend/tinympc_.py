"""Solver interface for TinyMPC in qpsolvers' conventions.

TinyMPC is the ADMM solver for convex model-predictive control of Nguyen, Schoedel,
Alavilli, Plancher and Manchester, "TinyMPC: Model-Predictive Control on
Resource-Constrained Microcontrollers", ICRA 2024. Its primal step is a Riccati
recursion with cached gains, so it only applies to QPs with the structure of an MPC
problem: linear time-invariant dynamics, a stage-wise cost and stage-wise box and
halfspace constraints. This interface recovers that structure from the QP
(:func:`tinympc.structure.detect`, whatever the order of variables and rows) and raises
:class:`tinympc.NotMPCStructuredError` when it is not there.

**Warm-start:** repeated calls with the same ``P``, ``G``, ``A`` (new ``q``, ``h``, ``b``,
``lb``, ``ub``: the next MPC step) reuse the detected structure and the solver, warm-started
from the previous solution shifted by one stage. The structures are kept in a
:class:`~tinympc.qpsolvers_backend.StructureCache` (``structure_cache=``; by default one per
thread), which never hands one solver to two callers at once.
"""

from __future__ import annotations   # csc_matrix below names a type only

import time
import warnings
from typing import TYPE_CHECKING, Optional, Union

import numpy as np

from ..options import settings_from_osqp
from ..structure import detect
from .structure_cache import thread_cache

if TYPE_CHECKING:
    from scipy.sparse import csc_matrix

_THREAD_CACHE = object()    # the default of ``structure_cache``: the calling thread's cache

def _settings(kwargs, verbose):
    settings = settings_from_osqp(kwargs, who="tinympc", stacklevel=4)
    if verbose:
        settings["verbose"] = True
    return settings


def tinympc_solve_problem(problem, initvals: Optional[np.ndarray] = None, verbose: bool = False,
                          structure_cache=_THREAD_CACHE, **kwargs):
    """Solve a quadratic program with the structure of an MPC problem using TinyMPC.

    Parameters
    ----------
    problem : qpsolvers.Problem
        Quadratic program to solve.
    initvals :
        Warm-start guess for the primal solution (otherwise the previous solution of the
        same structure, shifted by one stage, is used).
    verbose :
        Print a line per termination check.
    structure_cache : StructureCache or None
        Where the detected structure (and its warm-started solver) is kept for the next call
        with the same matrices; by default the calling thread's
        (:func:`tinympc.qpsolvers_backend.thread_cache`); ``None`` detects anew every call.

    Returns
    -------
    qpsolvers.Solution
        ``x``, ``y``, ``z``, ``z_box`` in qpsolvers' sign conventions, ``obj`` the QP's own
        objective, ``found`` when TinyMPC reached its tolerances (all ``None`` when the QP is
        primal infeasible, as qpsolvers has it for no solution); ``extras`` holds
        ``status``, ``iterations``, ``primal_residual`` and ``dual_residual`` (TinyMPC's
        ADMM residuals), ``rho``, ``detection_time`` and ``structure``.

    Raises
    ------
    tinympc.NotMPCStructuredError
        If the QP is not MPC-structured; the message names the rule that failed.
    tinympc.SettingsError
        For an unknown setting, an invalid value or a refused OSQP option.

    Notes
    -----
    Keyword arguments are TinyMPC settings (:class:`tinympc.Settings`) or OSQP's names, as
    the table of :mod:`tinympc.options` says (accepted, mapped, ignored with a warning, or
    refused), the same for every entry point.

    References
    ----------
    Nguyen, Schoedel, Alavilli, Plancher, Manchester, "TinyMPC: Model-Predictive Control on
    Resource-Constrained Microcontrollers", IEEE ICRA 2024.
    """
    build_start = time.perf_counter()
    P, q, G, h, A, b, lb, ub = problem.unpack()
    settings = _settings(kwargs, verbose)
    if structure_cache is _THREAD_CACHE:
        structure_cache = thread_cache()
    if structure_cache is None:
        structure = detect(P, q, G, h, A, b, lb, ub, verbose=verbose)
        solve_start = time.perf_counter()
        result = structure.solve(initvals=initvals, **settings)
        solve_end = time.perf_counter()
    else:
        with structure_cache.use(P, q, G, h, A, b, lb, ub, verbose=verbose) as structure:
            solve_start = time.perf_counter()
            result = structure.solve(initvals=initvals, **settings)
            solve_end = time.perf_counter()

    sol = result.solution
    extras = {
        "status": result.status,
        "iterations": result.iterations,
        "primal_residual": getattr(sol, "primal_residual", np.inf),
        "dual_residual": getattr(sol, "dual_residual", np.inf),
        "rho": getattr(sol, "rho", None),
        "detection_time": structure.detection_time,
        "structure": structure,
        "tinympc_solution": sol,
    }
    if not result.found:
        warnings.warn(f"TinyMPC exited with status '{result.status}'")
    cls = _solution_class()
    solution = cls.__new__(cls)           # Solution(problem)'s fields, set directly
    if result.x is None or result.status == "primal_infeasible":
        # no solution (qpsolvers' convention, whatever proved it: the data or ADMM's
        # certificate); TinyMPC's own output stays in extras["tinympc_solution"]
        solution.__dict__.update(problem=problem, extras=extras, found=result.found, x=None,
                                 obj=None, y=None, z=None, z_box=None)
    else:                                 # obj, y, z, z_box: computed on first access
        solution.__dict__.update(problem=problem, extras=extras, found=result.found,
                                 x=result.x, _result=(result, A is not None, G is not None,
                                                      lb is not None or ub is not None))
    solution.build_time = solve_start - build_start
    solution.solve_time = solve_end - solve_start
    return solution


def _lazy_field(name):
    """A field of qpsolvers' Solution read from the detector's :class:`QPResult` on first
    access (its duals and objective are computed then); assigning it sets it."""
    def get(self):
        values = self.__dict__
        if name not in values:
            result, has_A, has_G, has_box = values.pop("_result")
            for key, value in (("obj", result.obj),
                               ("y", result.y if has_A else np.empty((0,))),
                               ("z", result.z if has_G else np.empty((0,))),
                               ("z_box", result.z_box if has_box else np.empty((0,)))):
                values.setdefault(key, value)       # a field assigned since stays
        return values[name]

    def set_(self, value):
        self.__dict__[name] = value
    return property(get, set_)


_SOLUTION_CLASS = []


def _solution_class():
    """qpsolvers' :class:`~qpsolvers.Solution` with ``obj``, ``y``, ``z``, ``z_box`` computed
    on first access (an MPC loop reading only ``x`` does not pay for them); made on first use
    (qpsolvers is imported then), also reachable as ``TinyMPCSolution`` of this module."""
    if not _SOLUTION_CLASS:
        from qpsolvers import Solution

        def __getstate__(self):
            for name in ("obj", "y", "z", "z_box"):
                getattr(self, name)
            return dict(self.__dict__)

        cls = type("TinyMPCSolution", (Solution,), {
            "__doc__": _solution_class.__doc__, "__module__": __name__,
            "__getstate__": __getstate__, "__init__": Solution.__init__,
            **{name: _lazy_field(name) for name in ("obj", "y", "z", "z_box")}})
        _SOLUTION_CLASS.append(cls)
    return _SOLUTION_CLASS[0]


def __getattr__(name):          # TinyMPCSolution, made on first use (for pickle)
    if name == "TinyMPCSolution":
        return _solution_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def tinympc_solve_qp(P: Union[np.ndarray, csc_matrix], q: np.ndarray,
                     G: Optional[Union[np.ndarray, csc_matrix]] = None,
                     h: Optional[np.ndarray] = None,
                     A: Optional[Union[np.ndarray, csc_matrix]] = None,
                     b: Optional[np.ndarray] = None, lb: Optional[np.ndarray] = None,
                     ub: Optional[np.ndarray] = None, initvals: Optional[np.ndarray] = None,
                     verbose: bool = False, **kwargs) -> Optional[np.ndarray]:
    r"""Solve an MPC-structured quadratic program using TinyMPC.

    The quadratic program is

    .. math::

        \min_x \tfrac12 x^T P x + q^T x \quad \text{s.t.} \quad G x \le h,\ A x = b,\
        lb \le x \le ub

    and must have the structure of an MPC problem (see :func:`tinympc_solve_problem`).

    Returns
    -------
    :
        Solution to the QP, if found, otherwise ``None``.
    """
    from qpsolvers import Problem

    problem = Problem(P, q, G, h, A, b, lb, ub)
    solution = tinympc_solve_problem(problem, initvals, verbose, **kwargs)
    return solution.x if solution.found else None


__all__ = ["tinympc_solve_problem", "tinympc_solve_qp"]
