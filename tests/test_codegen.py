"""Generated C code: same answers as the Python solver, on the host (double, 1e-9) and on an
emulated Cortex-M4F (float32), for every constraint type, references and the rho ladder."""

import os

import numpy as np
import pytest

import tinympc
from tinympc.bench.mcu import quadrotor_problem, quadrotor_x0
from tinympc.codegen import core_sources, mcu

STATUS = {1: "solved", 2: "max_iter_reached", 3: "time_limit_reached", 4: "primal_infeasible"}


def _need(*targets):
    if not any(p.endswith(".c") for p in core_sources()):
        pytest.skip("the C core sources (tinympc/csrc/*.c) are not in this checkout")
    msg = mcu.missing_tools_message(*targets)
    if msg:
        pytest.skip(msg)


def _records(lines, polished=None):
    """Per step: (status, iterations, x0, u0) decoded from the example program's output;
    with a list ``polished``, each step's tinympc_polished() is appended to it."""
    steps = mcu.parse_records(lines, "STEP")
    xs = mcu.parse_records(lines, "X")
    us = mcu.parse_records(lines, "U")
    assert len(steps) == len(xs) == len(us) > 0
    out = []
    for s, xh, uh in zip(steps, xs, us):
        if polished is not None:
            polished.append(int(s[4]))
        out.append((STATUS[int(s[1])], int(s[2]), np.array([mcu.hex_to_float(h) for h in xh]),
                    np.array([mcu.hex_to_float(h) for h in uh])))
    return out


def _compare_closed_loop(records, reference, atol, same_iterations=True):
    """The reference solver, fed the program's x0 sequence, gives the same u_0 every step.

    ``same_iterations=False`` (float32 against float64): long ADMM runs end at a different
    iteration when a residual sits within float32 rounding of its tolerance."""
    worst = 0.0
    for status, iters, x0, u0 in records:
        sol = reference.solve(x0)
        assert status == sol.status
        assert iters == sol.iterations or not same_iterations
        worst = max(worst, float(np.max(np.abs(u0 - sol.u[0]))))
        np.testing.assert_allclose(u0, sol.u[0], rtol=0, atol=atol)
    return worst


@pytest.fixture(scope="module")
def quadrotor():
    return quadrotor_problem(N=15), quadrotor_x0()


def test_quadrotor_float32_on_emulator(tmp_path, quadrotor):
    _need("cm4", "qemu")
    problem, x0 = quadrotor
    solver = tinympc.TinyMPC(problem)
    # ADMM alone (polish=False; generated code polishes by default, tested below)
    folder = solver.codegen(str(tmp_path / "quad"), use_float=True, x0=x0, steps=8,
                            polish=False)
    elf = mcu.build(folder, "cm4")
    lines = mcu.run(elf, "cm4")
    records = _records(lines)
    assert len(records) == 8 and "DONE" in lines
    # The motor limits are active in the first step (a constrained solve, not just LQR):
    # u_0 is at a bound up to the primal tolerance (abs 1e-3 + rel 1e-3 * max |x, u|).
    u_first = records[0][3]
    assert np.any(np.isclose(u_first, problem.u_sets.lower[0], atol=1e-2)
                  | np.isclose(u_first, problem.u_sets.upper[0], atol=1e-2))
    # float32 on the MCU against float64 in Python: same statuses and iteration counts,
    # u_0 within 2e-5 (float32 eps 6e-8 times the growth over ~40 iterations; |u| < 1).
    reference = tinympc.TinyMPC(quadrotor_problem(N=15), engine="numpy", polishing=False)
    _compare_closed_loop(records, reference, atol=2e-5, same_iterations=False)
    sizes = mcu.size(elf)
    stack = int(mcu.parse_records(lines, "STACK")[0][0])
    assert 0 < stack < 4096
    # No dynamic memory anywhere in the image (newlib's malloc would pull in _sbrk).
    import subprocess
    symbols = subprocess.run(["arm-none-eabi-nm", elf], capture_output=True, text=True,
                             check=True).stdout.split()
    assert "tiny_solve" in symbols and not {"malloc", "_malloc_r", "_sbrk", "free"} & set(symbols)
    # The issue's budgets for this problem: RAM <= 32 kB, flash <= 64 kB.
    assert sizes["static_ram"] + stack <= 32 * 1024
    assert sizes["text"] + sizes["rodata"] <= 64 * 1024


def test_scaled_quadrotor_float32_on_emulator(tmp_path, quadrotor):
    """scaling="cost" in float32 on the Cortex-M4: the Python solver's statuses and u_0 (the
    scaled problem in float64), inputs inside the motor box."""
    _need("cm4", "qemu")
    problem, x0 = quadrotor
    solver = tinympc.TinyMPC(problem, scaling="cost")
    folder = solver.codegen(str(tmp_path / "quad"), use_float=True, x0=x0, steps=8,
                            polish=False)
    records = _records(mcu.run(mcu.build(folder, "cm4"), "cm4"))
    reference = tinympc.TinyMPC(quadrotor_problem(N=15), engine="numpy", polishing=False,
                                scaling="cost")
    _compare_closed_loop(records, reference, atol=2e-5, same_iterations=False)
    # inside the box as float32 holds it (the generated data's bounds)
    lo = problem.u_sets.lower[0].astype(np.float32)
    hi = problem.u_sets.upper[0].astype(np.float32)
    for _, _, _, u0 in records:
        assert np.all(u0 >= lo) and np.all(u0 <= hi)


def test_quadrotor_double_on_host(tmp_path, quadrotor):
    _need("host")
    problem, x0 = quadrotor
    solver = tinympc.TinyMPC(problem)
    folder = solver.codegen(str(tmp_path / "quad"), use_float=False, x0=x0, steps=8)
    lines = mcu.run(mcu.build(folder, "host"), "host")
    # Double precision polishes by default, as the Python solver does: the same statuses,
    # iterations and polished inputs (the NumPy polish against tiny_polish).
    reference = tinympc.TinyMPC(quadrotor_problem(N=15), engine="numpy")
    _compare_closed_loop(_records(lines), reference, atol=1e-9)
    # Without polishing: ADMM's projected inputs, inside the motor box.
    folder = solver.codegen(str(tmp_path / "quad_admm"), use_float=False, x0=x0, steps=8,
                            polish=False)
    records = _records(mcu.run(mcu.build(folder, "host"), "host"))
    reference = tinympc.TinyMPC(quadrotor_problem(N=15), engine="numpy", polishing=False)
    _compare_closed_loop(records, reference, atol=1e-9)
    for _, _, _, u0 in records:
        assert np.all(u0 >= problem.u_sets.lower[0]) and np.all(u0 <= problem.u_sets.upper[0])


def test_scaled_quadrotor_double_on_host(tmp_path, quadrotor):
    """scaling="cost" in generated code (polished, double): the stated problem's optimum, the
    same as the unscaled Python solver's, and inputs inside the motor box."""
    _need("host")
    problem, x0 = quadrotor
    solver = tinympc.TinyMPC(problem, scaling="cost")
    folder = solver.codegen(str(tmp_path / "quad"), use_float=False, x0=x0, steps=8)
    with open(os.path.join(folder, "tinympc_data.h")) as fh:
        assert "#define TINYMPC_SCALED 1" in fh.read()
    records = _records(mcu.run(mcu.build(folder, "host"), "host"))
    scaled = tinympc.TinyMPC(quadrotor_problem(N=15), engine="numpy", scaling="cost")
    _compare_closed_loop(records, scaled, atol=1e-9)
    stated = tinympc.TinyMPC(quadrotor_problem(N=15), engine="numpy")
    lo, hi = problem.u_sets.lower[0], problem.u_sets.upper[0]
    saturated = 0
    for status, _, x, u0 in records:
        sol = stated.solve(x)
        assert status == sol.status == "solved" and sol.polished
        np.testing.assert_allclose(u0, sol.u[0], rtol=0, atol=1e-8)
        assert np.all(u0 >= lo) and np.all(u0 <= hi)
        saturated += bool(np.any(np.isclose(u0, lo) | np.isclose(u0, hi)))
    assert saturated > 0


def _rich_problem():
    """A planar double integrator with every constraint type: state box and halfspaces (one
    row disabled at one stage), input box and a halfspace, references, linear costs, affine f."""
    n, m, N, dt = 4, 2, 12, 0.1
    A = np.eye(n)
    A[0, 2] = A[1, 3] = dt
    B = np.array([[0.5 * dt**2, 0], [0, 0.5 * dt**2], [dt, 0], [0, dt]])
    Gx = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 1.0, -1.0, 0.0]])
    hx = np.tile([1.2, 1.0], (N, 1))
    hx[3, 1] = np.inf
    return tinympc.MPCProblem(
        A, B, np.diag([2.0, 1.0, 1.0, 0.5]), 0.2 * np.eye(m), N=N,
        Qf=5 * np.eye(n), f=np.array([0.0, 0.0, 0.0, -0.002]),
        x_min=-2.0, x_max=np.array([1.0, 2.0, 2.0, 2.0]), u_min=-0.5, u_max=0.6,
        x_halfspaces=(Gx, hx), u_halfspaces=(np.array([[1.0, -1.0]]), np.array([0.7])),
        x_ref=np.array([1.5, 0.0, 0.0, 0.0]), u_ref=np.array([0.1, 0.0]),
        q=0.01 * np.ones(n), r=np.array([0.02, -0.01]))


SETTER_MAIN = r"""
#include <stdio.h>
#include <math.h>
#include "tinympc_solver.h"

static void report(const char *tag)
{
    int ret = tinympc_solve(), i;
    printf("%s %d %d %d", tag, ret, tinympc_status(), tinympc_iterations());
    for (i = 0; i < TINYMPC_NU; ++i) printf(" %a", tinympc_u0()[i]);
    printf("\n");
}

int main(void)
{
    tiny_float x0[TINYMPC_NX] = {0.5, -1.0, 0.5, 0.3};
    tiny_float xr[TINYMPC_NX] = {-0.3, 0.2, 0.1, 0.0};
    tiny_float ur[TINYMPC_NU] = {0.0, 0.05};
    tiny_float ulo[TINYMPC_NU] = {-0.3, -0.4}, uhi[TINYMPC_NU] = {0.4, 0.3};
    tiny_float bad_lo[TINYMPC_NU] = {0.5, -0.4}, bad_hi[TINYMPC_NU] = {0.4, 0.3};
    tiny_float Gx[TINYMPC_PX * TINYMPC_NX] = {1, 1, 0, 0,  0, 1, -1, 0};
    tiny_float hx[TINYMPC_PX] = {0.9, INFINITY};
    tiny_float Gbad[TINYMPC_PX * TINYMPC_NX] = {1, 0, 0, 0,  0, 1, -1, 0};
    tiny_float hbad[TINYMPC_PX] = {-5.0, 1.0};
    tiny_float nan_x0[TINYMPC_NX] = {NAN, 0, 0, 0};
    tinympc_set_x0(x0);
    report("A");
    x0[0] = 0.6;
    tinympc_set_x0(x0);
    report("B");
    printf("E %d %d %d %d\n", tinympc_set_u_bounds(bad_lo, bad_hi, 0),
           tinympc_set_x_halfspaces(Gbad, hbad, 0), tinympc_set_x0(nan_x0),
           tinympc_set_x_ref(nan_x0, 0));
    printf("S %d %d %d %d\n", tinympc_set_x_ref(xr, 0), tinympc_set_u_ref(ur, 0),
           tinympc_set_u_bounds(ulo, uhi, 0), tinympc_set_x_halfspaces(Gx, hx, 0));
    x0[1] = -0.8;
    tinympc_set_x0(x0);
    report("C");
    tinympc_reset();
    report("D");
    x0[0] = 3.0;                                  /* violates x_max: primal infeasible */
    tinympc_set_x0(x0);
    report("F");
    x0[0] = 0.85;                /* inside the stage-1 set, but x_2 cannot meet x_max[0] */
    x0[1] = -0.5;
    x0[2] = 1.52;
    x0[3] = 0.0;
    tinympc_set_x0(x0);
    report("G");
    x0[0] = 0.3;                 /* ... and cannot meet the halfspace x_1 + x_2 <= 0.9 */
    x0[1] = 0.55;
    x0[2] = 0.0;
    x0[3] = 1.0;
    tinympc_set_x0(x0);
    report("H");
    return 0;
}
"""


def _parse_setter(lines):
    out = {}
    for line in lines:
        tag, *fields = line.split()
        out[tag] = fields
    return out


@pytest.mark.parametrize("scaling", ["none", "cost"])
def test_every_constraint_type_and_setter_on_host(tmp_path, scaling):
    """Every setter; with scaling="cost" the generated data are the scaled problem's and the
    setters and outputs in the stated units, iterating as the Python solver does."""
    _need("host")
    problem = _rich_problem()
    # without ADMM's certificate: the infeasible steps are told from the data alone
    settings = dict(eps_abs=1e-7, eps_rel=1e-7, max_iter=3000, check_termination=1,
                    adaptive_rho_interval=5, rho=0.5, scaling=scaling, check_infeasibility=False)
    solver = tinympc.TinyMPC(problem, **settings)
    folder = solver.codegen(str(tmp_path / "rich"), use_float=False, polish=False)
    with open(os.path.join(folder, "setters.c"), "w") as fh:
        fh.write(SETTER_MAIN)
    out = _parse_setter(mcu.run(mcu.build(folder, "host", main="setters.c", build_dir="b"),
                                "host"))

    ref = tinympc.TinyMPC(_rich_problem(), engine="numpy", polishing=False, **settings)
    x0 = np.array([0.5, -1.0, 0.5, 0.3])

    def check(tag, sol):
        ret, status, iters, *u = out[tag]
        assert int(ret) == 0 and STATUS[int(status)] == sol.status
        assert int(iters) == sol.iterations
        np.testing.assert_allclose([float.fromhex(v) for v in u], sol.u[0], rtol=0, atol=1e-9)

    sol = ref.solve(x0)
    assert sol.status == "solved" and sol.rho_switches > 0          # the ladder is used
    check("A", sol)
    x0[0] = 0.6
    check("B", ref.solve(x0))
    # Invalid data: every setter refuses it (TINYMPC_ERROR_DATA) and changes nothing.
    assert out["E"] == ["-2", "-2", "-2", "-2"]
    assert out["S"] == ["0", "0", "0", "0"]
    ref.update(x_ref=np.array([-0.3, 0.2, 0.1, 0.0]), u_ref=np.array([0.0, 0.05]),
               u_min=np.array([-0.3, -0.4]), u_max=np.array([0.4, 0.3]),
               x_halfspaces=(np.array([[1.0, 1, 0, 0], [0, 1, -1, 0]]), np.array([0.9, np.inf])))
    x0[1] = -0.8
    sol = ref.solve(x0)
    active = np.isclose(sol.x[1:] @ np.array([1.0, 1, 0, 0]), 0.9, atol=1e-5)
    assert np.any(active) or np.any(np.isclose(np.abs(sol.u), 0.3, atol=1e-5))
    check("C", sol)
    ref.reset()
    check("D", ref.solve(x0))
    x0[0] = 3.0
    sol = ref.solve(x0)
    assert sol.status == "primal_infeasible"
    check("F", sol)
    # the first transition's check (the core's tiny_x0_violation) in generated code too
    x0 = np.array([0.85, -0.5, 1.52, 0.0])     # x_2 misses x_max[0] by 5e-4
    assert ref.problem.x_sets.violation(0, x0) == 0
    sol = ref.solve(x0)
    assert sol.status == "primal_infeasible" and "x_max[0]" in sol.reason
    check("G", sol)
    x0 = np.array([0.3, 0.55, 0.0, 1.0])
    assert ref.problem.x_sets.violation(0, x0) == 0
    sol = ref.solve(x0)
    assert sol.status == "primal_infeasible" and "x_halfspaces row 0" in sol.reason
    check("H", sol)


def test_constant_sets_and_official_api(tmp_path):
    _need("host")
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    official = tinympc.TinyMPC()
    official.setup(A, B, np.eye(2), 0.1 * np.eye(1), 10, rho=2.0, u_min=-0.5, u_max=0.5,
                   max_iter=200)
    folder = official.codegen(str(tmp_path / "official"))             # official signature
    assert os.path.exists(os.path.join(folder, "tinympc_solver.h"))
    with open(os.path.join(folder, "config.mk")) as fh:
        config = fh.read()
    # float32, and no cones: their code is left out (TINY_HAS_CONES is 0 in the core); no
    # time limit: nor is the clock's (TINY_TIMED is 0)
    assert "-DTINY_USE_FLOAT" in config and "-DTINY_NO_CONES" in config
    assert "-DTINY_NO_TIME_LIMIT" in config
    assert "-DTINY_NO_HALFSPACES" in config          # nor the projection's row steps
    folder = official.codegen(str(tmp_path / "const"), use_float=False, constant_sets=True,
                              polish=False,
                              x0=[1.0, 0.0], steps=5)
    with open(os.path.join(folder, "tinympc_data.c")) as fh:
        assert "const tiny_float tinympc_u_lower" in fh.read()
    records = _records(mcu.run(mcu.build(folder, "host"), "host"))
    ref = tinympc.TinyMPC()
    ref.setup(A, B, np.eye(2), 0.1 * np.eye(1), 10, rho=2.0, u_min=-0.5, u_max=0.5,
              max_iter=200, engine="numpy", polishing=False)
    _compare_closed_loop(records, ref, atol=1e-9)
    assert np.isclose(records[0][3][0], -0.5, atol=1e-3)                       # the bound is active


def test_codegen_argument_errors(tmp_path):
    with pytest.raises(tinympc.DataError, match="problem"):
        tinympc.TinyMPC().codegen(str(tmp_path / "x"))
    solver = tinympc.TinyMPC(tinympc.MPCProblem(np.eye(2), np.ones((2, 1)), np.eye(2),
                                                np.eye(1), N=5, Qf=np.eye(2)))
    with pytest.raises(tinympc.DataError, match="use_float"):
        solver.codegen(str(tmp_path / "x"), use_float="yes")
    with pytest.raises(tinympc.DataError, match="steps"):
        solver.codegen(str(tmp_path / "x"), steps=0)
    with pytest.raises(tinympc.DataError, match="x0"):
        solver.codegen(str(tmp_path / "x"), x0=[1.0, 2.0, 3.0])
    with pytest.raises(tinympc.DataError, match="^polish: must be True, False or None"):
        solver.codegen(str(tmp_path / "x"), polish="yes")
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "notes.txt").write_text("mine")
    if any(p.endswith(".c") for p in core_sources()):
        with pytest.raises(tinympc.DataError, match="folder.*not empty|not empty"):
            solver.codegen(str(busy))
        solver.codegen(str(busy), force=True)
        assert (busy / "notes.txt").read_text() == "mine"
        solver.codegen(str(busy))                       # rewriting its own output is fine


def test_halfspaces_float32_on_emulator(tmp_path):
    _need("cm4", "qemu")
    settings = dict(eps_abs=1e-3, eps_rel=1e-3, max_iter=1000, adaptive_rho_interval=5, rho=0.5)
    solver = tinympc.TinyMPC(_rich_problem(), **settings)
    x0 = np.array([0.5, -1.0, 0.5, 0.3])
    folder = solver.codegen(str(tmp_path / "rich"), use_float=True, x0=x0, steps=5,
                            polish=False)
    records = _records(mcu.run(mcu.build(folder, "cm4"), "cm4"))
    reference = tinympc.TinyMPC(_rich_problem(), engine="numpy", polishing=False, **settings)
    first = reference.solve(records[0][2])
    assert first.status == "solved" and first.rho_switches > 0
    assert np.max(first.x[1:, 0]) > 1.0 - 5e-3                  # x <= 1 is active
    reference.reset()
    # Halfspace projections, rho switches and references in float32 on the MCU: same
    # statuses and iteration counts as float64 Python, u_0 within 2e-5.
    _compare_closed_loop(records, reference, atol=2e-5)


def test_time_limit_is_generated(tmp_path):
    _need("host")
    problem = _rich_problem()
    x0 = np.array([0.5, -1.0, 0.5, 0.3])
    # A time limit far below one solve's duration (~100 iterations at eps 1e-7): the
    # generated solver stops with the time-limit status through the platform clock.
    solver = tinympc.TinyMPC(problem, eps_abs=1e-7, eps_rel=1e-7, max_iter=100000,
                             time_limit=1e-9)
    folder = solver.codegen(str(tmp_path / "tl"), use_float=False, x0=x0, steps=1)
    with open(os.path.join(folder, "tinympc_data.h")) as fh:
        assert "#define TINYMPC_TIME_LIMIT 1" in fh.read()
    with open(os.path.join(folder, "config.mk")) as fh:
        assert "TINY_NO_TIME_LIMIT" not in fh.read()      # the clock's code stays in
    (status, iters, _, _), = _records(mcu.run(mcu.build(folder, "host"), "host"))
    assert status == "time_limit_reached" and 1 <= iters < 100000


def test_a_project_generated_again_loads_its_new_build(tmp_path):
    """The dynamic loader keeps a library by its path: load() maps a copy, so the second
    project generated into the same folder (another bound, then float32) is the one run."""
    _need("host")
    import importlib
    codegen = importlib.import_module("tinympc").codegen    # the attribute, imported on use
    folder = str(tmp_path / "again")
    x0 = np.array([0.5, -1.0, 0.5, 0.3])
    answers = []
    for u_max, use_float in ((1.0, False), (0.2, False), (0.2, True)):
        prob = _rich_problem()
        prob.set_constraints(u_min=-u_max, u_max=u_max)
        solver = tinympc.TinyMPC(prob, eps_abs=1e-6, eps_rel=1e-6)
        gen = codegen.load(solver.codegen(folder, use_float=use_float, force=True))
        status, _, u0 = gen.solve(x0)
        assert gen.use_float == use_float
        np.testing.assert_allclose(u0, solver.solve(x0).u[0], atol=1e-4 if use_float else 1e-9)
        assert np.all(np.abs(u0) <= u_max + 1e-6)
        answers.append(u0)
    assert not np.allclose(answers[0], answers[1])


def test_load_generated_solver_from_python(tmp_path):
    _need("host")
    from tinympc.codegen import load
    settings = dict(eps_abs=1e-3, eps_rel=1e-3, max_iter=1000, adaptive_rho_interval=5, rho=0.5)
    solver = tinympc.TinyMPC(_rich_problem(), **settings)
    gen = load(solver.codegen(str(tmp_path / "rich"), use_float=True, polish=False))
    assert gen.use_float and (gen.n, gen.m, gen.N, gen.px, gen.pu) == (4, 2, 12, 2, 1)
    with open(tmp_path / "rich" / "config.mk") as fh:
        assert "TINY_NO_HALFSPACES" not in fh.read()      # the rows' projection stays in
    ref = tinympc.TinyMPC(_rich_problem(), engine="numpy", polishing=False, **settings)
    x0 = np.array([0.5, -1.0, 0.5, 0.3])
    for step in range(3):
        status, iters, u0 = gen.solve(x0)
        sol = ref.solve(x0)
        assert (status, iters) == (sol.status, sol.iterations)
        np.testing.assert_allclose(u0, sol.u[0], atol=2e-5)
        np.testing.assert_allclose(gen.x, sol.x, atol=1e-4)
        x0 = sol.x[1]
    gen.set_u_bounds(-0.3, 0.4)
    gen.set_x_ref(np.array([0.2, 0.1, 0.0, 0.0]))
    ref.update(u_min=-0.3, u_max=0.4, x_ref=np.array([0.2, 0.1, 0.0, 0.0]))
    status, iters, u0 = gen.solve(x0)
    sol = ref.solve(x0)
    assert (status, iters) == (sol.status, sol.iterations)
    np.testing.assert_allclose(u0, sol.u[0], atol=2e-5)
    # rows given times 1e-8 are the same sets (held with unit norm, as StageSets holds them)
    G, h = (a[0] for a in ref.problem.x_sets.halfspaces)
    gen.set_x_halfspaces(1e-8 * G, 1e-8 * h)
    ref.update(x_halfspaces=(1e-8 * G, 1e-8 * h))
    status, iters, u0 = gen.solve(x0)
    sol = ref.solve(x0)
    assert (status, iters) == (sol.status, sol.iterations)
    np.testing.assert_allclose(u0, sol.u[0], atol=2e-5)
    # ... and met as distances: x_1 = x0 0.5 beyond a row of norm 1.4e-8 is infeasible
    x0 = np.array([0.5, -1.0, 0.5, 0.3])
    Gs, hs = np.tile(G, (12, 1, 1)), np.tile(h, (12, 1))
    hs[0, 0] = x0[0] + x0[1] - 0.5 * np.sqrt(2.0)
    gen.set_x_halfspaces(1e-8 * Gs, 1e-8 * hs)
    ref.update(x_halfspaces=(1e-8 * Gs, 1e-8 * hs))
    assert gen.solve(x0)[0] == ref.solve(x0).status == "primal_infeasible"
    gen.set_x_halfspaces(1e-8 * G, 1e-8 * h)
    with pytest.raises(tinympc.DataError, match="u_min"):
        gen.set_u_bounds(0.5, 0.4)
    with pytest.raises(tinympc.DataError, match="x_halfspaces"):
        gen.set_x_halfspaces(np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]]), np.array([-9.0, 1.0]))
    with pytest.raises(tinympc.DataError, match="x_halfspaces"):   # a norm beyond range
        gen.set_x_halfspaces(np.array([[1e30, 1e30, 0, 0], [0, 1.0, 0, 0]]), np.array([1.0, 1.0]))
    with pytest.raises(tinympc.DataError, match="x0"):
        gen.set_x0([1.0, 2.0])


def test_the_halfspace_setters_keep_every_row(tmp_path):
    """tinympc_set_{x,u}_halfspaces copied row 0's coefficients into every row of a stage
    (each with its own h): given the very rows the project was generated with, the solve
    was `solved` with u0 (3, -1) against (1.667, 0.333), the row 2 u_0 - u_1 <= 3 missed by
    1.8 (and CVXPY-to-C, whose parameters go through the setters, `optimal` 4 off)."""
    _need("host")
    from problems import planar_double_integrator
    from tinympc.codegen import load
    A, B, Q = planar_double_integrator()
    Gx = np.array([[3.0, 4.0, 0, 0], [1e-3, 0, 0, 0], [0, 0, 100.0, 0]])
    hx = np.array([2.0, 0.8e-3, 80.0])
    Gu, hu = np.array([[1.0, 1.0], [2.0, -1.0]]), np.array([2.0, 3.0])
    prob = tinympc.MPCProblem(A, B, Q, 0.1 * np.eye(2), 15, Qf=5 * Q, x_halfspaces=(Gx, hx),
                              u_halfspaces=(Gu, hu), u_min=-3, u_max=3,
                              x_ref=np.array([1.0, 1.0, 0, 0]))
    x0 = np.array([-1.0, -0.5, 0.0, 0.0])
    solver = tinympc.TinyMPC(prob)
    gen = load(solver.codegen(str(tmp_path / "rows"), use_float=False))
    sol = solver.solve(x0)
    assert sol.polished and np.max(sol.u @ Gu.T - hu) > -1e-9       # a row is active
    for setter, rows in ((gen.set_u_halfspaces, (Gu, hu)), (gen.set_x_halfspaces, (Gx, hx)),
                         (gen.set_u_halfspaces, (7.0 * Gu, 7.0 * hu))):
        setter(*rows)
        gen.reset()
        status, iters, u0 = gen.solve(x0)
        assert (status, iters) == (sol.status, sol.iterations)
        np.testing.assert_allclose(u0, sol.u[0], atol=1e-9)


def test_float32_polish_with_kept_factorisation_on_host(tmp_path):
    """polish=True in single precision: the polish workspace keeps the per-stage P_k
    (packed) and leaves out the cones' arrays of a problem without cones; u_0 agrees with
    the float64 polish to float32 accuracy and stays in its box (to the float32 rounding of
    the bounds)."""
    _need("host")
    settings = dict(eps_abs=1e-3, eps_rel=1e-3, max_iter=1000, adaptive_rho_interval=5, rho=0.5)
    solver = tinympc.TinyMPC(_rich_problem(), **settings)
    x0 = np.array([0.5, -1.0, 0.5, 0.3])
    folder = solver.codegen(str(tmp_path / "rich"), use_float=True, x0=x0, steps=8, polish=True)
    with open(os.path.join(folder, "tinympc_data.c")) as fh:
        data = fh.read()
    assert ".P = pw_P" in data and ".polish = &ws_polish" in data
    n, N = solver.problem.n, solver.problem.N
    assert f"static tiny_float pw_P[{N * n * (n + 1) // 2}];" in data
    for name in ("cone_x", "cone_u", "lin_x", "lin_u"):
        assert f".{name} = NULL" in data and f"pw_{name}[" not in data
    records = _records(mcu.run(mcu.build(folder, "host"), "host"))
    reference = tinympc.TinyMPC(_rich_problem(), engine="numpy", **settings)
    problem = reference.problem
    polished = 0
    for status, _, x0r, u0 in records:
        sol = reference.solve(x0r)
        polished += sol.polished
        assert status == sol.status == "solved"
        np.testing.assert_allclose(u0, sol.u[0], rtol=0, atol=5e-5)
        assert np.all(u0 >= problem.u_sets.lower[0] - 1e-6)
        assert np.all(u0 <= problem.u_sets.upper[0] + 1e-6)
    assert polished >= 4


@pytest.mark.parametrize("sigma", ["float", "double"])
def test_quadrotor_float32_polish_verifies_on_host(tmp_path, quadrotor, sigma, monkeypatch):
    """Single-precision polishing (generated code's default) of the 500 Hz quadrotor (motor
    limits active in the first steps), as stated and with scaling="cost": every step verifies and u_0 is the float64
    optimum of the stated problem to float32 accuracy, far closer than float32 ADMM's answer.
    (Before the verification recovered the active inputs' multipliers from stationarity, no
    step with a motor limit active verified: the refined ones carried float32's rounding
    times the penalty.) Also with the double precision penalty (polish.POLISH_SIGMA), ten
    times generated code's."""
    _need("host")
    if sigma == "double":
        from tinympc.codegen import generator
        from tinympc.polish import POLISH_SIGMA
        monkeypatch.setattr(generator, "POLISH_SIGMA_FLOAT", POLISH_SIGMA)
    problem, x0 = quadrotor
    exact = tinympc.TinyMPC(quadrotor_problem(N=15), eps_abs=1e-10, eps_rel=1e-10,
                            max_iter=100000)
    lo, hi = problem.u_sets.lower[0], problem.u_sets.upper[0]
    for scaling in ("none", "cost"):
        solver = tinympc.TinyMPC(problem, scaling=scaling)
        # generated code's default: polishing, in single precision too
        folder = solver.codegen(str(tmp_path / f"quad_{scaling}"), use_float=True, x0=x0,
                                steps=8)
        polished = []
        records = _records(mcu.run(mcu.build(folder, "host"), "host"), polished)
        assert polished == [1] * 8, scaling
        saturated = 0
        for status, _, x, u0 in records:
            sol = exact.solve(x)
            assert status == "solved" and sol.status == "solved"
            np.testing.assert_allclose(u0, sol.u[0], rtol=0, atol=1e-5)
            assert np.all(u0 >= lo.astype(np.float32)) and np.all(u0 <= hi.astype(np.float32))
            saturated += bool(np.any(np.isclose(sol.u[0], lo, atol=1e-9)
                                     | np.isclose(sol.u[0], hi, atol=1e-9)))
        assert saturated >= 3, scaling


def test_keep_factorization_false_leaves_out_the_kept_cost_to_go(tmp_path):
    """codegen(keep_factorization=False): the polish without its kept P (RAM), the same
    answers on the host in double as the default project's; a value that is not a bool is
    refused by name."""
    _need("host")
    settings = dict(eps_abs=1e-3, eps_rel=1e-3, max_iter=1000, adaptive_rho_interval=5, rho=0.5)
    solver = tinympc.TinyMPC(_rich_problem(), **settings)
    x0 = np.array([0.5, -1.0, 0.5, 0.3])
    runs = {}
    for keep in (True, False):
        folder = solver.codegen(str(tmp_path / f"keep_{keep}"), use_float=False, x0=x0,
                                steps=8, polish=True, keep_factorization=keep)
        with open(os.path.join(folder, "tinympc_data.c")) as fh:
            data = fh.read()
        assert (".P = NULL" in data) == (not keep) and ("pw_P[" in data) == keep
        runs[keep] = _records(mcu.run(mcu.build(folder, "host"), "host"))
    assert len(runs[True]) == len(runs[False]) == 8
    for a, b in zip(runs[True], runs[False]):
        assert a[0] == b[0] == "solved"
        np.testing.assert_allclose(a[3], b[3], rtol=0, atol=1e-9)
    with pytest.raises(tinympc.DataError, match="keep_factorization"):
        solver.codegen(str(tmp_path / "bad"), keep_factorization="yes")


def test_generated_workspace_matches_the_cores_layout(tmp_path):
    """The generator's static workspace has every array of TINY_WORKSPACE_ARRAYS
    (tinympc._core.workspace_layout) with its size, and so does the Python Workspace."""
    import re
    _core = pytest.importorskip("tinympc._core")
    problem = _rich_problem()
    solver = tinympc.TinyMPC(problem)
    folder = solver.codegen(str(tmp_path / "ws"), use_float=False, polish=True)
    with open(os.path.join(folder, "tinympc_data.c")) as fh:
        text = fh.read()
    px, pu = problem.x_sets.num_halfspaces, problem.u_sets.num_halfspaces
    layout = _core.workspace_layout(problem.n, problem.m, problem.N, px, pu)
    init = text.split("tiny_workspace tinympc_ws = {", 1)[1].split("};", 1)[0]
    for name, count in layout:
        if count == 0:                          # the cones' copy of a problem without cones
            assert f".{name} = NULL" in init, name
            assert getattr(solver.workspace, name).size == 0, name
            continue
        assert f".{name} = ws_{name}" in init, name
        sized = re.search(rf"tiny_float ws_{name}\[(\d+)\]", text)
        if sized:                               # q and r are written with their values
            assert int(sized.group(1)) == max(1, count), name
        else:
            values = re.search(rf"tiny_float ws_{name}\[\] = \{{([^}}]*)\}}", text)
            assert values and len(values.group(1).split(",")) == count, name
        assert getattr(solver.workspace, name).size == count, name
    assert not (problem.x_cones or problem.u_cones)
    for name, count, ctype in _core.polish_layout(problem.n, problem.m, problem.N, px, pu):
        assert ctype == ("tiny_mask" if name in ("active", "active_prev", "guess", "verified")
                         else "tiny_float"), name
        if name in ("cone_x", "cone_u", "lin_x", "lin_u"):    # only a problem with cones
            assert f".{name} = NULL" in text and f"pw_{name}[" not in text, name
            continue
        assert re.search(rf"static {ctype} pw_{name}\[{max(1, count)}\]", text), name
        assert getattr(solver.workspace.polish, name).size == count, name


def test_generated_settings_set_every_field_the_core_has(tmp_path):
    """The generated tiny_settings initializer names every numeric field of
    TINY_SETTINGS_NUMBERS (tinympc._core.settings_fields), with the values the extension
    passes (tinympc.engine.c_engine.core_settings)."""
    import re
    _core = pytest.importorskip("tinympc._core")
    from tinympc.engine import c_engine
    solver = tinympc.TinyMPC(_rich_problem(), max_iter=77, polish_stable=3, time_limit=0.5)
    folder = solver.codegen(str(tmp_path / "st"), use_float=False)
    with open(os.path.join(folder, "tinympc_data.c")) as fh:
        init = fh.read().split("tiny_settings tinympc_settings_data = {", 1)[1].split("};")[0]
    given = dict(re.findall(r"\.(\w+) = ([^,\n]+)", init))
    expected = c_engine.core_settings(solver.settings, solver.polisher)
    assert set(_core.settings_fields()) <= set(given)
    for name in _core.settings_fields():
        value = given[name].strip()
        assert float(value.rstrip("f").replace("(tiny_float)", "")) == pytest.approx(
            float(expected[name]), rel=1e-15), name


def test_generated_data_names_every_model_and_set_array(tmp_path):
    """tinympc_data's initializer sets every array of TINY_MODEL_ARRAYS and TINY_SETS_ARRAYS
    (tinympc._core.model_fields, sets_fields) that the problem has."""
    _core = pytest.importorskip("tinympc._core")
    folder = tinympc.TinyMPC(_rich_problem()).codegen(str(tmp_path / "d"), use_float=False)
    with open(os.path.join(folder, "tinympc_data.c")) as fh:
        data = fh.read().split("const tiny_data tinympc_data = {", 1)[1].split("};", 1)[0]
    model = data.split(".model = {", 1)[1].split("}", 1)[0]
    for name in _core.model_fields():
        if name not in ("At", "Bt"):             # optional copies (NULL: the core uses A, B)
            assert f".{name} = " in model, name
    for block in ("x_sets", "u_sets"):
        sets = data.split(f".{block} = {{", 1)[1].split("}", 1)[0]
        for name in _core.sets_fields():
            assert f".{name} = " in sets, (block, name)


def test_polish_needs_the_compiled_core(tmp_path, monkeypatch):
    from tinympc.codegen import generator
    solver = tinympc.TinyMPC(_rich_problem())
    monkeypatch.setattr(generator, "_has_core", lambda: False)
    with pytest.raises(tinympc.DataError, match="^polish: generating the polish needs the "
                                                "compiled C core"):
        solver.codegen(str(tmp_path / "p"), use_float=False, polish=True)
    # the default then generates no polish instead of failing
    folder = solver.codegen(str(tmp_path / "d"), use_float=False)
    with open(os.path.join(folder, "tinympc_data.c")) as fh:
        assert ".polish = NULL" in fh.read()


def test_generating_again_removes_a_previous_generations_parameter_map(tmp_path):
    """tinympc_params.c of a CVXPY generate_code project would be compiled into a native
    project generated into the same folder (the Makefile takes every tinympc_*.c)."""
    solver = tinympc.TinyMPC(_rich_problem())
    folder = solver.codegen(str(tmp_path / "p"), use_float=False)
    for name in ("tinympc_params.c", "tinympc_params.h"):
        with open(os.path.join(folder, name), "w") as fh:
            fh.write("/* a previous generation's parameter map */\n")
    solver.codegen(folder, use_float=False)
    assert not any(os.path.exists(os.path.join(folder, name))
                   for name in ("tinympc_params.c", "tinympc_params.h"))
    with pytest.raises(tinympc.DataError, match="^folder: must be a folder's path, got ''"):
        solver.codegen("")
