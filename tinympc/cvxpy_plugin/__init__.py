"""CVXPY integration: ``prob.solve(solver="TINYMPC")`` for MPC-structured problems.

CVXPY has no plugin mechanism, so TinyMPC is registered in CVXPY's solver tables
(``cvxpy.reductions.solvers.defines``: ``SOLVER_MAP_QP``, ``QP_SOLVERS``,
``INSTALLED_SOLVERS``; for problems with second-order cones ``SOLVER_MAP_CONIC``,
``CONIC_SOLVERS``, ``INSTALLED_CONIC_SOLVERS``) in place. ``import tinympc`` calls
:func:`autoregister`, which never imports CVXPY itself (importing CVXPY takes most of a
second):

- if CVXPY is already imported, TINYMPC is registered at once;
- otherwise, if CVXPY is installed, a finder on ``sys.meta_path`` waits for
  ``import cvxpy`` and registers TINYMPC right after CVXPY has finished
  initialising (then removes itself);
- if CVXPY is not installed, nothing happens.

The solver class itself lives in :mod:`tinympc.cvxpy_plugin.solver` (it imports
CVXPY); ``tinympc.cvxpy_plugin.TINYMPC`` loads it on first access, so
``prob.solve(solver=tinympc.cvxpy_plugin.TINYMPC())`` works too.
"""

import sys

from _tinympc_hook import when_imported

SOLVER_NAME = "TINYMPC"

__all__ = ["TINYMPC", "TINYMPCConic", "SOLVER_NAME", "register", "autoregister",
           "is_registered", "compare", "generate_code"]


def register():
    """Register TINYMPC in CVXPY's solver tables (imports CVXPY); idempotent.

    Returns
    -------
    bool
        True when TINYMPC is registered after the call; False while
        :mod:`tinympc.cvxpy_plugin.solver` is being imported (it registers at its end).
    """
    from cvxpy.reductions.solvers import defines

    loading = sys.modules.get(f"{__name__}.solver")
    if loading is not None and not hasattr(loading, "TINYMPCConic"):
        # .solver's own import of CVXPY ran the hook before .solver had its classes (the
        # user imported tinympc.cvxpy_plugin.solver, or TINYMPC from here, before CVXPY):
        # .solver calls register() once it has them
        return False
    from .solver import TINYMPC, TINYMPCConic

    if not isinstance(defines.SOLVER_MAP_QP.get(SOLVER_NAME), TINYMPC):
        defines.SOLVER_MAP_QP[SOLVER_NAME] = TINYMPC()
    if SOLVER_NAME not in defines.QP_SOLVERS:
        defines.QP_SOLVERS.append(SOLVER_NAME)
    # problems with second-order cones: CVXPY's conic table (it takes the QP interface
    # whenever that one can solve the problem)
    if not isinstance(defines.SOLVER_MAP_CONIC.get(SOLVER_NAME), TINYMPCConic):
        defines.SOLVER_MAP_CONIC[SOLVER_NAME] = TINYMPCConic()
    if SOLVER_NAME not in defines.CONIC_SOLVERS:
        defines.CONIC_SOLVERS.append(SOLVER_NAME)
    if SOLVER_NAME not in defines.INSTALLED_CONIC_SOLVERS:
        defines.INSTALLED_CONIC_SOLVERS.append(SOLVER_NAME)
    if SOLVER_NAME not in defines.INSTALLED_SOLVERS:
        defines.INSTALLED_SOLVERS.append(SOLVER_NAME)
    return True


def is_registered():
    """True when CVXPY is imported and TINYMPC is in its QP solver table."""
    defines = sys.modules.get("cvxpy.reductions.solvers.defines")
    return defines is not None and SOLVER_NAME in getattr(defines, "SOLVER_MAP_QP", {})


def autoregister():
    """Register TINYMPC with CVXPY now or at ``import cvxpy``, without importing CVXPY.

    Returns
    -------
    str
        ``"registered"`` (CVXPY was already imported), ``"deferred"`` (registration
        happens when CVXPY is imported) or ``"unavailable"`` (CVXPY is not installed).
    """
    return when_imported("cvxpy", register)


def compare(prob, solvers=None, **kwargs):
    """Solve one CVXPY problem with several solvers; see :func:`tinympc.cvxpy_plugin.compare.compare`."""
    from .compare import compare as _compare
    return _compare(prob, solvers=solvers, **kwargs)


def generate_code(prob, code_dir="tinympc_code", **kwargs):
    """C code and a registered solve for a DPP MPC problem, cvxpygen-style; see
    :func:`tinympc.cvxpy_plugin.codegen.generate_code`."""
    from .codegen import generate_code as _generate
    return _generate(prob, code_dir, **kwargs)


def __getattr__(name):
    if name in ("TINYMPC", "TINYMPCConic"):
        from . import solver
        return getattr(solver, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
