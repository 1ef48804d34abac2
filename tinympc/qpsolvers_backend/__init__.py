"""qpsolvers backend: ``qpsolvers.solve_qp(..., solver="tinympc")``.

qpsolvers has no plugin mechanism, so :func:`register` (called by ``import tinympc`` when
qpsolvers is installed) adds TinyMPC to its solver tables in place, as qpsolvers does for
its own backends: ``solve_function["tinympc"]``, ``available_solvers``, ``dense_solvers`` and
``sparse_solvers`` (TinyMPC takes both), and ``qpsolvers.tinympc_solve_qp``.
"""

SOLVER_NAME = "tinympc"

#: Names of this package imported on first use (they need scipy.sparse, which ``import
#: tinympc`` does not load), by module.
_LAZY = {"StructureCache": "structure_cache", "thread_cache": "structure_cache",
         "tinympc_solve_problem": "tinympc_", "tinympc_solve_qp": "tinympc_"}


def __getattr__(name):
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def register():
    """Register TinyMPC in qpsolvers' solver tables (idempotent). Raises ImportError without qpsolvers."""
    import qpsolvers
    from qpsolvers import solvers

    from .tinympc_ import tinympc_solve_problem, tinympc_solve_qp

    solvers.solve_function[SOLVER_NAME] = tinympc_solve_problem
    for table in (solvers.available_solvers, solvers.dense_solvers, solvers.sparse_solvers):
        if SOLVER_NAME not in table:
            table.append(SOLVER_NAME)
    solvers.tinympc_solve_qp = tinympc_solve_qp
    solvers.tinympc_solve_problem = tinympc_solve_problem
    qpsolvers.tinympc_solve_qp = tinympc_solve_qp


__all__ = ["register", "tinympc_solve_problem", "tinympc_solve_qp", "SOLVER_NAME",
           "StructureCache", "thread_cache"]
