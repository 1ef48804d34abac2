"""tinympc: the TinyMPC ADMM solver for convex MPC, solving exactly the stated QP.

Nguyen, Schoedel, Alavilli, Plancher, Manchester, "TinyMPC: Model-Predictive
Control on Resource-Constrained Microcontrollers", ICRA 2024.

Layout: problem data (:mod:`tinympc.problem`, :mod:`tinympc.sets`) -> caches
(:mod:`tinympc.cache`) -> engine (:mod:`tinympc.engine`) -> solution
(:mod:`tinympc.solution`), driven by :class:`tinympc.TinyMPC`.
"""

from .errors import DataError, NotMPCStructuredError, SettingsError
from .problem import MPCProblem
from .qp import to_qp
from .settings import Settings
from .solution import Solution
from .solver import TinyMPC
from .batch import BatchResult, SimulationResult, simulate_batch, solve_batch
import _tinympc_hook

from . import cvxpy_plugin, qpsolvers_backend
from .cvxpy_plugin import compare

__version__ = "0.1.0"

#: CVXPY and qpsolvers have no plugin mechanism: TinyMPC is added to their solver tables
#: now if they are imported, else right after their import (never importing them here).
#: Installed, tinympc also does this without being imported (``_tinympc_hook.at_start``).
INTEGRATIONS = {"cvxpy": cvxpy_plugin.register, "qpsolvers": qpsolvers_backend.register}
for _name, _register in INTEGRATIONS.items():
    _tinympc_hook.when_imported(_name, _register)
del _name, _register


def __getattr__(name):
    """``tinympc.structure`` (structure detection: QP -> MPCProblem; it needs scipy.sparse,
    about half of the time of ``import tinympc``) and ``tinympc.codegen`` (code generation),
    imported on first use."""
    if name in ("structure", "codegen"):
        import importlib
        return importlib.import_module(f".{name}", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["MPCProblem", "Settings", "Solution", "TinyMPC", "DataError", "SettingsError",
           "NotMPCStructuredError", "to_qp", "compare", "solve_batch", "simulate_batch",
           "BatchResult", "SimulationResult", "__version__"]
