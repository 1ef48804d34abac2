"""The official tinympc (PyPI 0.0.8) examples' API calls, run unchanged.

Each test repeats the calls of one official example (``examples/*.py`` of the official
wrapper; the plotting left out) and checks what they produce.
Generated code: the official "test generated code" workflow imports the generated
project as the module ``tinympcgen``; here it is ``pip install``-ed (or built in place)
from the project that ``codegen`` writes and compared with the Python solver.
"""

import os
import shutil
import subprocess
import sys
import sysconfig
import textwrap

import numpy as np
import pytest

import tinympc
from problems import clarabel_reference, rel_err

# The official cart-pole data (every cart-pole example).
A = np.array([[1.0, 0.01, 0.0, 0.0],
              [0.0, 1.0, 0.039, 0.0],
              [0.0, 0.0, 1.002, 0.01],
              [0.0, 0.0, 0.458, 1.002]])
B = np.array([[0.0],
              [0.02],
              [0.0],
              [0.067]])
Q = np.diag([10.0, 1, 10, 1])
R = np.diag([1.0])
N = 20


def _closed_loop(prob, x0, steps):
    """The official examples' loop: set_x0, solve, apply solution["controls"]."""
    xs = np.zeros((steps, 4))
    us = np.zeros((steps, 1))
    for i in range(steps):
        prob.set_x0(x0)
        solution = prob.solve()
        x0 = A @ x0 + B @ solution["controls"]
        xs[i] = x0
        us[i] = solution["controls"]
    return xs, us


def test_cartpole_example_one_solve():
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, rho=1, max_iter=10)
    x0 = np.array([0.5, 0, 0, 0])
    prob.set_x0(x0)
    solution = prob.solve()
    assert solution["controls"].shape == (1,)
    # Unconstrained: the LQR answer of the stated problem, whatever max_iter.
    ref = clarabel_reference(tinympc.MPCProblem(A, B, Q, R, N), x0)[2]
    assert rel_err(solution["controls_all"], ref) < 1e-6


def test_cartpole_example_mpc():
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, rho=1, max_iter=10)
    xs, us = _closed_loop(prob, np.array([0.5, 0, 0, 0]), 1000 - N)
    assert np.max(np.abs(xs[-1])) < 1e-3            # the cart-pole is brought to rest at 0
    assert np.all(np.isfinite(us))


def test_cartpole_example_mpc_reference_constrained():
    prob = tinympc.TinyMPC()
    u_min = np.array([-0.45])
    u_max = np.array([0.45])
    prob.setup(A, B, Q, R, N, rho=1.0, u_min=u_min, u_max=u_max)
    prob.set_x_ref(np.array([1.0, 0, 0, 0]))
    x0 = np.array([0.5, 0, 0, 0])
    prob.set_x0(x0)
    first = prob.solve()
    ref = clarabel_reference(tinympc.MPCProblem(A, B, Q, R, N, u_min=-0.45, u_max=0.45,
                                                x_ref=[1.0, 0, 0, 0]), x0)[2]
    assert first.polished and rel_err(first["controls_all"], ref) < 1e-6
    assert np.isclose(np.max(first["controls_all"]), 0.45)          # the bound is active
    # The example's loop. The stated problem (terminal cost: the LQR cost-to-go of A, B, Q,
    # R) does not stabilize the cart-pole under |u| <= 0.45: the pole falls after about 100
    # steps (docs/compat.md); every step is still the exact optimum of the stated problem.
    prob.reset()
    xs, us = _closed_loop(prob, x0, 100)
    assert np.max(np.abs(us)) <= 0.45                               # never outside its limits
    for step in (10, 50, 99):
        prob.set_x0(xs[step])
        sol = prob.solve()
        ref = clarabel_reference(tinympc.MPCProblem(A, B, Q, R, N, u_min=-0.45, u_max=0.45,
                                                    x_ref=[1.0, 0, 0, 0]), xs[step],
                                 tol=1e-12)[2]    # a weakly active bound at step 10
        assert sol.polished and rel_err(sol["controls_all"], ref) < 1e-6


def test_cartpole_example_code_generation(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    prob = tinympc.TinyMPC()
    u_min = np.array([-0.5])
    u_max = np.array([0.5])
    prob.setup(A, B, Q, R, N, rho=1, max_iter=10, u_min=u_min, u_max=u_max)
    prob.codegen("out", verbose=1)
    for name in ("tinympc_data.c", "tinympc_solver.h", "setup.py", "pyproject.toml",
                 "tinympcgen_api.py", "tinympcgen.c"):
        assert os.path.exists(os.path.join("out", name)), name
    with open(os.path.join("out", "tinympc_data.h")) as fh:
        header = fh.read()
    assert "#define TINYMPC_NX 4" in header and "#define TINYMPC_N 20 " in header


# The official quadrotor hover example's model (12 states, 4 inputs).
_QUAD_A = np.eye(12)
_QUAD_A[0, 4], _QUAD_A[0, 6], _QUAD_A[0, 10] = 0.024525, 0.05, 0.0002044
_QUAD_A[1, 3], _QUAD_A[1, 7], _QUAD_A[1, 9] = -0.024525, 0.05, -0.0002044
_QUAD_A[2, 8] = 0.05
_QUAD_A[3, 9] = _QUAD_A[4, 10] = _QUAD_A[5, 11] = 0.025
_QUAD_A[6, 4], _QUAD_A[6, 10] = 0.981, 0.0122625
_QUAD_A[7, 3], _QUAD_A[7, 9] = -0.981, -0.0122625
_QUAD_B = np.array([
    -0.0007069, 0.0007773, 0.0007091, -0.0007795,
    0.0007034, 0.0007747, -0.0007042, -0.0007739,
    0.0052554, 0.0052554, 0.0052554, 0.0052554,
    -0.1720966, -0.1895213, 0.1722891, 0.1893288,
    -0.1729419, 0.1901740, 0.1734809, -0.1907131,
    0.0123423, -0.0045148, -0.0174024, 0.0095748,
    -0.0565520, 0.0621869, 0.0567283, -0.0623632,
    0.0562756, 0.0619735, -0.0563386, -0.0619105,
    0.2102143, 0.2102143, 0.2102143, 0.2102143,
    -13.7677303, -15.1617018, 13.7831318, 15.1463003,
    -13.8353509, 15.2139209, 13.8784751, -15.2570451,
    0.9873856, -0.3611820, -1.3921880, 0.7659845]).reshape(12, 4)
_QUAD_Q = np.diag([100.0, 100.0, 100.0, 4.0, 4.0, 400.0, 4.0, 4.0, 4.0, 2.0408163, 2.0408163,
                   4.0])
_QUAD_R = np.diag([4.0, 4.0, 4.0, 4.0])


@pytest.mark.parametrize("enable_adaptive_rho", [False, True])
def test_quadrotor_hover_code_generation(tmp_path, monkeypatch, enable_adaptive_rho):
    """The official example's calls; its adaptive branch computes dK.. with autograd,
    here with ``compute_sensitivity_autograd`` (exact, no autograd needed)."""
    monkeypatch.chdir(tmp_path)
    rho_value = 5.0
    prob = tinympc.TinyMPC()
    u_min = -np.ones(4) * 2.0
    u_max = np.ones(4) * 2.0
    prob.setup(_QUAD_A, _QUAD_B, _QUAD_Q, _QUAD_R, N, rho=rho_value, max_iter=100,
               u_min=u_min, u_max=u_max, adaptive_rho=1 if enable_adaptive_rho else 0)
    assert prob.settings.adaptive_rho is enable_adaptive_rho
    if enable_adaptive_rho:
        Kinf, Pinf, Quu_inv, AmBKt = prob.compute_cache_terms()
        assert Kinf.shape == (4, 12) and AmBKt.shape == (12, 12)
        dK, dP, dC1, dC2 = prob.compute_sensitivity_autograd()
        prob.codegen_with_sensitivity("out", dK, dP, dC1, dC2, verbose=1)
    else:
        prob.codegen("out", verbose=1)
    assert os.path.exists(os.path.join("out", "tinympcgen.c"))
    # The solver the project was generated from hovers from a displaced state.
    x0 = np.zeros(12)
    x0[:3] = [0.1, -0.1, 0.2]
    prob.set_x0(x0)
    sol = prob.solve()
    ref = clarabel_reference(tinympc.MPCProblem(_QUAD_A, _QUAD_B, _QUAD_Q, _QUAD_R, N,
                                                u_min=-2.0, u_max=2.0), x0)[2]
    assert sol.status == "solved" and rel_err(sol["controls_all"], ref) < 1e-6


# ---------------------------------------------------------------- generated Python module
def _need_c_compiler():
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    if shutil.which(cc) is None:
        pytest.skip(f"no C compiler ({cc}) to build the generated module")


_OFFICIAL_TEST_GENERATED_CODE = textwrap.dedent("""
    import sys
    import numpy as np
    import tinympcgen

    A = np.array([[1.0, 0.01, 0.0, 0.0],
                  [0.0, 1.0, 0.039, 0.0],
                  [0.0, 0.0, 1.002, 0.01],
                  [0.0, 0.0, 0.458, 1.002]])
    B = np.array([[0.0  ],
                  [0.02 ],
                  [0.0  ],
                  [0.067]])

    x0 = np.array([0.5, 0, 0, 0])

    tinympcgen.set_x_ref(np.array([np.array([1.0, 0, 0, 0])]*20).T)

    Nsim = int(sys.argv[2])
    xs = np.zeros((Nsim, 4))
    us = np.zeros((Nsim, 1))
    for i in range(Nsim):
        tinympcgen.set_x0(x0) # Set first state in horizon
        solution = tinympcgen.solve()
        x0 = A@x0 + B@solution["controls"] # Simulate forward
        xs[i] = x0
        us[i] = solution["controls"]

    # Then the setters the official module lacks: bounds and the input reference.
    tinympcgen.set_bound_constraints(None, None, np.array([-0.2]), np.array([0.2]))
    tinympcgen.set_u_ref(np.full((1, 19), 0.01))
    tinympcgen.set_x0(np.array([0.3, 0.1, 0.0, 0.0]))
    last = tinympcgen.solve()
    np.savez(sys.argv[1], xs=xs, us=us, x=last["states_all"], u=last["controls_all"],
             keys=sorted(last), status=tinympcgen.status())
""")


def _python_reference(steps):
    """The same workflow with this package's Python solver (official API)."""
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, rho=1, max_iter=10, u_min=np.array([-0.5]),
               u_max=np.array([0.5]))
    prob.set_x_ref(np.array([np.array([1.0, 0, 0, 0])] * 20).T)
    xs, us = _closed_loop(prob, np.array([0.5, 0, 0, 0]), steps)
    prob.set_bound_constraints(None, None, np.array([-0.2]), np.array([0.2]))
    prob.set_u_ref(np.full((1, 19), 0.01))
    prob.set_x0(np.array([0.3, 0.1, 0.0, 0.0]))
    return xs, us, prob.solve()


def _generate(folder):
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, rho=1, max_iter=10, u_min=np.array([-0.5]),
               u_max=np.array([0.5]))
    return prob.codegen(folder, use_float=False)


def _run_workflow(tmp_path, path_entry, steps):
    script = tmp_path / "test_generated_code.py"
    script.write_text(_OFFICIAL_TEST_GENERATED_CODE)
    out = tmp_path / "result.npz"
    env = dict(os.environ, PYTHONPATH=str(path_entry))
    proc = subprocess.run([sys.executable, str(script), str(out), str(steps)],
                          cwd=str(tmp_path), env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return np.load(out)


def _compare(got, steps):
    xs, us, last = _python_reference(steps)
    np.testing.assert_allclose(got["xs"], xs, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got["us"], us, rtol=0, atol=1e-9)
    assert list(got["keys"]) == ["controls", "controls_all", "states_all"]
    assert str(got["status"]) == last.status == "solved"
    np.testing.assert_allclose(got["u"], last["controls_all"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(got["x"], last["states_all"], rtol=0, atol=1e-9)
    assert np.isclose(np.max(np.abs(got["u"])), 0.2)                # the new bound is active


def test_generated_module_pip_install(tmp_path):
    """``pip install`` of the generated folder, then the official workflow, vs Python (double)."""
    _need_c_compiler()
    folder = _generate(str(tmp_path / "out"))
    target = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "--quiet",
                           "--target", str(target), folder], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    _compare(_run_workflow(tmp_path, target, 300), 300)


def test_generated_module_build_ext_inplace(tmp_path):
    """The official test's build command (``setup.py build_ext --inplace`` in the folder)."""
    _need_c_compiler()
    folder = _generate(str(tmp_path / "out"))
    proc = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
                          cwd=folder, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    # The official test's check: the built module tinympcgen*.so in the folder.
    assert any(f.startswith("tinympcgen") and f.endswith((".so", ".pyd"))
               for f in os.listdir(folder))
    _compare(_run_workflow(tmp_path, folder, 1000), 1000)


_MODULE_CHECKS = textwrap.dedent("""
    import json
    import sys
    import numpy as np
    import tinympcgen

    errors = {}
    for name, call in [("x0", lambda: tinympcgen.set_x0(np.zeros(3))),
                       ("x_ref", lambda: tinympcgen.set_x_ref(np.zeros((4, 7)))),
                       ("u_ref", lambda: tinympcgen.set_u_ref(np.zeros((2, 19)))),
                       ("bounds", lambda: tinympcgen.set_bound_constraints(
                           None, None, np.array([0.5]), np.array([-0.5]))),
                       # valid state bounds with refused input bounds: none applied (the
                       # solve below is the one without state bounds)
                       ("partial", lambda: tinympcgen.set_bound_constraints(
                           np.full(4, 0.39), None, np.array([0.5]), np.array([-0.5]))),
                       ("nan", lambda: tinympcgen.set_x0(np.array([np.nan, 0, 0, 0]))),
                       ("rows", lambda: tinympcgen.set_linear_constraints(
                           np.zeros((2, 4)), np.zeros(2), None, None)),
                       ("raw", lambda: tinympcgen._c_set_x0(b"abc"))]:
        try:
            call()
            errors[name] = None
        except Exception as exc:
            errors[name] = type(exc).__name__ + ": " + str(exc)
    tinympcgen.set_linear_constraints(np.array([[1.0, 0, 0, 0]]), np.array([0.42]), None, None)
    tinympcgen.set_x0(np.array([0.4, 0.1, 0.0, 0.0]))
    sol = tinympcgen.solve()
    json.dump(dict(errors=errors, u=sol["controls_all"].tolist(), x=sol["states_all"].tolist(),
                   status=tinympcgen.status(), dtype=str(tinympcgen.dtype)), open(sys.argv[1], "w"))
""")


def test_generated_module_float32_checks_its_input_and_runs_the_generated_c(tmp_path):
    """Single precision, a halfspace row: wrong input is a Python exception naming the
    argument, and the module returns what the generated C (loaded through ctypes) returns."""
    _need_c_compiler()
    import json

    from tinympc.codegen import mcu
    prob = tinympc.TinyMPC()
    prob.setup(A, B, Q, R, N, rho=1, max_iter=200, u_min=np.array([-0.5]),
               u_max=np.array([0.5]))
    prob.set_linear_constraints(np.array([[1.0, 0, 0, 0]]), np.array([0.45]), None, None)
    folder = prob.codegen(str(tmp_path / "out"))                     # float32, the default
    proc = subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"],
                          cwd=folder, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    script = tmp_path / "checks.py"
    script.write_text(_MODULE_CHECKS)
    out = tmp_path / "checks.json"
    proc = subprocess.run([sys.executable, str(script), str(out)], cwd=str(tmp_path),
                          env=dict(os.environ, PYTHONPATH=folder), capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr
    got = json.loads(out.read_text())
    err = got["errors"]
    assert err["x0"] == "ValueError: x0: has shape (3,), expected (4,)"
    assert err["x_ref"] == "ValueError: x_ref: has shape (4, 7), expected (4,) or (4, 20)"
    assert err["u_ref"] == "ValueError: u_ref: has shape (2, 19), expected (1,) or (1, 19)"
    assert err["bounds"].startswith("ValueError: u_min: refused by the generated solver")
    assert err["partial"].startswith("ValueError: u_min: refused by the generated solver")
    assert err["nan"] == "ValueError: x0: refused by the generated solver (must be finite)"
    assert err["rows"].startswith("ValueError: Alin_x: expected (1, 4) and (1,)")
    assert err["raw"] == "ValueError: x0: expected 4 contiguous float32 numbers"
    assert got["dtype"] == "<class 'numpy.float32'>"
    if mcu.missing_tools_message("host"):
        return
    loaded = tinympc.codegen.load(folder)
    loaded.set_x_halfspaces(np.array([[1.0, 0, 0, 0]]), np.array([0.42]))
    loaded.solve(np.array([0.4, 0.1, 0.0, 0.0]))
    assert got["status"] == loaded.status
    np.testing.assert_allclose(got["u"], loaded.u, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got["x"], loaded.x, rtol=0, atol=1e-6)
    assert np.max(np.abs(got["u"])) <= 0.5                  # inputs inside their bounds


def test_official_readme_usage(tmp_path, monkeypatch):
    """The official README's "Basic MPC workflow" and "Code generation" snippets."""
    monkeypatch.chdir(tmp_path)
    solver = tinympc.TinyMPC()
    solver.setup(A, B, Q, R, N, rho=1.0, verbose=False)
    x0 = np.array([0.5, 0, 0, 0])
    x_ref = np.zeros((A.shape[0], N))
    u_ref = np.zeros((B.shape[1], N - 1))
    solver.set_x0(x0)
    solver.set_x_ref(x_ref)
    solver.set_u_ref(u_ref)
    solution = solver.solve()  # dict
    u0 = solution["controls"]
    assert u0.shape == (1,) and solution["states_all"].T.shape == (4, N)
    solver = tinympc.TinyMPC()
    solver.setup(A, B, Q, R, N, rho=1.0)
    u_min, u_max = -0.5, 0.5
    solver.set_bound_constraints([], [], u_min, u_max)      # [] for "no state bounds"
    assert np.all(np.isinf(solver.problem.x_sets.upper))
    assert np.all(solver.problem.u_sets.upper == 0.5)
    solver.codegen("out")
    assert os.path.exists(os.path.join("out", "tinympcgen.c"))


def test_rocket_landing_example_with_cones():
    """The official rocket_landing_constraints.py calls, unchanged (its
    ``set_cone_constraints(Acx, qcx, cx, Acu, qcu, cu)`` passes the states' arrays in the
    inputs' places, as the official signature is (Acu, qcu, cu, Acx, qcx, cx): both
    solvers then put the 0.5 cone on the thrust and 0.25 on the glide slope)."""
    from test_cones import reference

    A = np.eye(6)
    A[:3, 3:] = 0.05 * np.eye(3)
    B = np.vstack([0.000125 * np.eye(3), 0.005 * np.eye(3)])
    fdyn = np.array([0.0, 0.0, -0.0122625, 0.0, 0.0, -0.4905]).reshape(-1, 1)
    Q = np.diag([101.0] * 6)
    R = np.diag([2.0] * 3)
    x_min = np.array([-5.0, -5.0, -0.5, -10.0, -10.0, -20.0])
    x_max = np.array([5.0, 5.0, 100.0, 10.0, 10.0, 20.0])
    u_min = np.array([-10.0, -10.0, -10.0])
    u_max = np.array([105.0, 105.0, 105.0])
    cx, cu = np.array([0.5]), np.array([0.25])
    Acx, Acu, qcx, qcu = np.array([0]), np.array([0]), np.array([3]), np.array([3])
    solver = tinympc.TinyMPC()
    solver.setup(A, B, Q, R, 10, rho=1.0, fdyn=fdyn, x_min=x_min, x_max=x_max, u_min=u_min,
                 u_max=u_max, max_iter=100, abs_pri_tol=2e-3, verbose=False)
    solver.set_cone_constraints(Acx, qcx, cx, Acu, qcu, cu)
    assert solver.problem.u_cones.coef[0, 0] == 0.5 and solver.problem.x_cones.coef[0, 0] == 0.25
    xinit, xgoal = np.array([4.0, 2.0, 20.0, -3.0, 2.0, -4.5]), np.zeros(6)
    x_ref, u_ref = np.zeros((6, 10)), np.zeros((3, 9))
    u_ref[2, :] = 10.0
    x = xinit * 1.1
    statuses = []
    for k in range(30):
        solver.set_x0(x)
        for i in range(10):
            x_ref[:, i] = xinit + (xgoal - xinit) * (i + k) / 99
        solver.set_x_ref(x_ref)
        solver.set_u_ref(u_ref)
        solution = solver.solve()
        statuses.append(solution.status)
        if k == 0:    # the stated problem's optimum (polished), not a rho-dependent answer
            status, _, u_opt, _ = reference(solver.problem, x)
            assert status == "optimal" and solution.native.polished
            assert np.max(np.abs(solution["controls_all"] - u_opt)) <= 1e-6
        u = solution["controls"]
        assert np.all(u >= u_min) and np.all(u <= u_max)
        assert solver.problem.u_cones.violation(0, u) <= 1e-9
        x = A @ x + B @ u + fdyn.ravel()
    # its u_ref of 10 N (hover: 98.1 N) makes the rocket fall: the status says so
    assert statuses[0] == "solved" and "primal_infeasible" in statuses
