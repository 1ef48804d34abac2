"""Registration with CVXPY and qpsolvers without ``import tinympc``: the installation's
``tinympc-autoregister.pth`` runs ``_tinympc_hook.at_start`` at interpreter start."""

import os
import site
import subprocess
import sys
import textwrap

import pytest

import _tinympc_hook

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PTH = "tinympc-autoregister.pth"


def _installed_pth():
    dirs = list(site.getsitepackages()) + [site.getusersitepackages()]
    return next((os.path.join(d, PTH) for d in dirs if os.path.isfile(os.path.join(d, PTH))),
                None)


needs_install = pytest.mark.skipif(_installed_pth() is None,
                                   reason=f"{PTH} is not installed (pip install -e . puts it "
                                          "into site-packages)")


def _run(code, **env):
    environ = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    environ.pop("TINYMPC_AUTOREGISTER", None)
    environ.update(env)
    res = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, env=environ, cwd=ROOT, timeout=180)
    assert res.returncode == 0, res.stderr
    return res.stdout.strip().split("\n")


def test_installed_pth_calls_the_hook_unless_switched_off():
    with open(os.path.join(ROOT, PTH)) as f:
        line = f.read().strip()
    assert line.startswith("import ") and "_tinympc_hook" in line and "at_start" in line


@needs_install
def test_interpreter_start_imports_neither_tinympc_nor_the_packages():
    out = _run("""
        import sys
        print("tinympc" in sys.modules, "cvxpy" in sys.modules, "qpsolvers" in sys.modules)
        print(sorted(f.name for f in sys.meta_path if type(f).__name__ == "_ImportHook"))
    """)
    assert out == ["False False False", "['cvxpy', 'qpsolvers']"]


@needs_install
def test_cvxpy_solves_with_tinympc_without_import_tinympc():
    out = _run("""
        import numpy as np, cvxpy as cp
        print("TINYMPC" in cp.installed_solvers(), cp.installed_solvers().count("TINYMPC"))
        A, B, N = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]), 10
        x, u = cp.Variable((2, N)), cp.Variable((1, N - 1))
        cons = [x[:, 0] == np.array([1.0, 0.0]), cp.abs(u) <= 0.5]
        cons += [x[:, k + 1] == A @ x[:, k] + B @ u[:, k] for k in range(N - 1)]
        prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)), cons)
        prob.solve(solver="TINYMPC")
        ref = prob.value
        print(prob.status, type(prob.solver_stats.extra_stats["solution"]).__module__)
        prob.solve(solver="CLARABEL")
        print(abs(ref - prob.value) < 1e-6 * max(1.0, abs(prob.value)))
    """)
    assert out == ["True 1", "optimal tinympc.solution", "True"]


@needs_install
def test_qpsolvers_lists_tinympc_without_import_tinympc():
    out = _run("""
        import sys, qpsolvers
        print("tinympc" in qpsolvers.available_solvers, "tinympc" in sys.modules)
        import tinympc
        print(qpsolvers.available_solvers.count("tinympc"))
    """)
    assert out == ["True True", "1"]


@needs_install
def test_import_tinympc_first_then_both_packages_register_once():
    out = _run("""
        import tinympc, qpsolvers, cvxpy as cp
        print(qpsolvers.available_solvers.count("tinympc"), cp.installed_solvers().count("TINYMPC"))
        print([type(f).__name__ for f in __import__("sys").meta_path].count("_ImportHook"))
    """)
    assert out == ["1 1", "0"]


@pytest.mark.parametrize("first", ["from tinympc.cvxpy_plugin import TINYMPC",
                                   "from tinympc.cvxpy_plugin.solver import CVXPY_OSQP_DEFAULTS"])
@pytest.mark.parametrize("autoregister", ["1", "0"])
def test_the_plugin_imported_before_cvxpy_registers_once_cvxpy_is_there(first, autoregister):
    """The plugin's solver module imports CVXPY itself: the hook's registration then ran
    before the module had its classes ('cannot import name TINYMPC from partially
    initialized module', a RuntimeWarning, and solver="TINYMPC" not installed)."""
    out = _run(f"""
        import warnings
        warnings.simplefilter("error")
        {first}
        import cvxpy as cp
        print(cp.installed_solvers().count("TINYMPC"))
    """, TINYMPC_AUTOREGISTER=autoregister)
    assert out == ["1"]


@needs_install
def test_switched_off_by_the_environment():
    out = _run("""
        import sys, cvxpy as cp, qpsolvers
        print("TINYMPC" in cp.installed_solvers(), "tinympc" in qpsolvers.available_solvers,
              "tinympc" in sys.modules)
    """, TINYMPC_AUTOREGISTER="0")
    assert out == ["False False False"]


def test_a_failing_registration_warns_and_does_not_break_the_import(monkeypatch):
    calls = []

    def broken():
        calls.append(1)
        raise RuntimeError("boom")

    monkeypatch.setattr(sys, "meta_path", list(sys.meta_path))
    with pytest.warns(RuntimeWarning, match="could not register with json: RuntimeError"):
        assert _tinympc_hook.when_imported("json", broken) == "registered"
    assert calls == [1]


def test_import_tinympc_loads_no_scipy_until_a_part_needs_it():
    """``import tinympc`` leaves scipy unloaded (issue 14: the import stays short); the
    structure detector, the QP form and the qpsolvers backend import it on first use."""
    out = _run("""
        import sys
        import tinympc
        print("scipy" in sys.modules, "tinympc.structure" in sys.modules)
        import numpy as np
        prob = tinympc.MPCProblem(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]),
                                  np.eye(2), np.eye(1), 5)
        qp = tinympc.to_qp(prob, np.array([0.5, -0.2]))
        st = tinympc.structure.detect(qp.P, qp.q, A=qp.A, b=qp.b, lb=qp.lb, ub=qp.ub)
        print("scipy.sparse" in sys.modules, type(st).__name__, st.N, st.n, st.m)
        print(tinympc.qpsolvers_backend.thread_cache().__class__.__name__)
    """, TINYMPC_AUTOREGISTER="0")
    assert out == ["False False", "True MPCStructure 5 2 1", "StructureCache"]
