"""The C core under AddressSanitizer and UndefinedBehaviorSanitizer, via the standalone driver.

tests/c/driver.c is compiled with the core and ``-fsanitize=address,undefined``;
every array it hands to the core is allocated with exactly its size, so any
out-of-bounds access, use of uninitialised scratch or undefined arithmetic of
the core aborts the run. The driver's results must also equal the NumPy
reference engine's (the same problem dumped by :mod:`c_driver`). Skips with a
message when there is no C compiler or it lacks sanitizer support.
"""

import os
import subprocess

import numpy as np
import pytest

pytest.importorskip("tinympc._core", reason="the C core (tinympc._core) is not built")

import c_driver  # noqa: E402
from test_c_engine import halfspace_problem, random_problem, start  # noqa: E402
from tinympc import MPCProblem, TinyMPC  # noqa: E402

SAN = ["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all",
       "-fno-omit-frame-pointer"]


@pytest.fixture(scope="module")
def sanitized_driver(tmp_path_factory):
    if c_driver.compiler() is None:
        pytest.skip("no C compiler (gcc/cc) found: sanitizer run skipped")
    exe = str(tmp_path_factory.mktemp("san") / "driver")
    ok, log = c_driver.build(exe, SAN)
    if not ok:
        pytest.skip(f"the C compiler cannot build with -fsanitize=address,undefined:\n{log}")
    probe = subprocess.run([exe], capture_output=True, text=True)
    if probe.returncode != 2:   # usage error expected; anything else: the runtime is broken
        pytest.skip(f"sanitizer runtime does not work here: {probe.stderr[:500]}")
    return exe


def problems():
    n, m = 2, 1
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.0], [0.1]])
    infeasible = MPCProblem(A, B, np.eye(n), np.eye(m), 4, u_min=-0.1, u_max=0.1,
                            x_min=[-10.0, -1.0], x_max=[10.0, 1.0])
    unbounded = MPCProblem(A, B, np.eye(n), np.eye(m), 5, u_min=-0.2, u_max=0.2,
                           x_halfspaces=(np.array([[0.0, 1.0], [1.0, 1.0]]), [0.3, 2.0]),
                           x_ref=[3.0, 1.0])
    return [
        ("box", random_problem(21, n=12, m=4, N=20, dense=True, refs=True), {}),
        ("halfspaces", halfspace_problem(3, (4, 3), True), {}),
        ("halfspaces_unbounded_box", unbounded, {}),
        ("infeasible", infeasible, dict(max_iter=1000)),
        ("max_iter", random_problem(22, N=2, n=3, m=1), dict(max_iter=3)),
        ("time_limit", random_problem(23), dict(time_limit=1e-9)),
        ("rho_ladder", random_problem(3, n=6, m=2, N=15, dense=True, refs=True, radius=0.98,
                                      ref_scale=1.5),
         dict(rho=0.001, rho_ladder=(1.0, 10.0, 100.0, 1e3, 1e4), adaptive_rho_interval=5)),
    ]


@pytest.mark.parametrize("polishing", [False, True], ids=["admm", "polished"])
@pytest.mark.parametrize("transposes", [False, True], ids=["A,B", "A',B'"])
@pytest.mark.parametrize("name, problem, settings", problems(), ids=lambda v: v
                         if isinstance(v, str) else "")
def test_driver_under_sanitizers(sanitized_driver, tmp_path, name, problem, settings,
                                 transposes, polishing):
    ref = TinyMPC(problem, engine="numpy", polishing=polishing, **settings)
    x0 = {"infeasible": np.array([0.0, 3.0]), "halfspaces_unbounded_box": np.array([0.0, 0.29])
          }.get(name, start(problem, 1, 1.0))
    dump, out = str(tmp_path / "in.bin"), str(tmp_path / "out.bin")
    c_driver.dump(ref, x0, dump)
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=0:abort_on_error=0",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    env.pop("TINY_DRIVER_TRANSPOSES", None)
    if transposes:
        env["TINY_DRIVER_TRANSPOSES"] = "1"
    res = subprocess.run([sanitized_driver, dump, out], capture_output=True, text=True, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "runtime error" not in res.stderr, res.stderr[-3000:]
    head, arrays = c_driver.read_result(ref, out)
    sol = ref.solve(x0)
    rc, status, iterations, pri, dua, rho_index, switches, polished = head
    assert rc == 0
    assert bool(polished) == sol.polished
    if polishing and name not in ("infeasible", "time_limit"):
        assert sol.polished          # tiny_polish ran (and verified) under the sanitizers
    assert int(iterations) == sol.iterations
    assert int(switches) == sol.rho_switches
    assert int(rho_index) == ref.workspace.rho_index
    assert {1: "solved", 2: "max_iter_reached", 3: "time_limit_reached",
            4: "primal_infeasible"}[int(status)] == sol.status
    for key in ("x", "u", "z", "w", "y", "g", "nu_x", "nu_u"):
        # a verified polish leaves its multipliers in the duals (polish_into_iterate), which
        # each engine recovers from stationarity in its own rounding (~1e-8 relative)
        tol = 1e-7 if sol.polished and key in ("y", "g", "nu_x", "nu_u") else 1e-10
        np.testing.assert_allclose(arrays[key], getattr(ref.workspace, key), rtol=0,
                                   atol=tol * max(1.0, float(np.max(np.abs(arrays[key]),
                                                                    initial=0.0))),
                                   err_msg=key)
