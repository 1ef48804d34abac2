"""CVXPY to C (tinympc.cvxpy_plugin.generate_code): the generated registered solve against
the standard prob.solve(solver="TINYMPC") path and Clarabel, statuses and errors."""

import importlib
import os
import sys

import numpy as np
import pytest

cp = pytest.importorskip("cvxpy")

import tinympc  # noqa: E402,F401
from cvxpy.error import DPPError  # noqa: E402
from tinympc import DataError, NotMPCStructuredError  # noqa: E402
from tinympc.cvxpy_plugin import generate_code  # noqa: E402

N, n, m = 10, 4, 2
BOX = 0.5
CLARABEL_TIGHT = dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
TIGHT = dict(eps_abs=1e-8, eps_rel=1e-8)      # the generated solver's and the standard path's


def _model(scale=1.0):
    """A lightly unstable system; ``scale`` the units of the first state (bad scaling)."""
    rng = np.random.default_rng(3)
    A = np.eye(n) + 0.1 * np.diag(np.ones(n - 1), 1) + 0.02 * rng.standard_normal((n, n))
    B = 0.1 * rng.standard_normal((n, m)) + 0.1 * np.eye(n, m)
    S = np.diag([scale] + [1.0] * (n - 1))
    return S @ A @ np.linalg.inv(S), S @ B, S


def mpc_problem(scale=1.0):
    """x0, references, an input bound and a halfspace right-hand side as Parameters, a
    constant state box: ``(prob, params dict, x, u, constraints)``."""
    A, B, S = _model(scale)
    x0 = cp.Parameter(n, name="x0", value=np.zeros(n))
    xref = cp.Parameter((n, N), name="xref", value=np.zeros((n, N)))
    umax = cp.Parameter(name="umax", value=0.5)
    h = cp.Parameter(name="h", value=1.0)
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    W = np.diag(1.0 / np.diag(S))
    cost = cp.sum_squares(W @ (x - xref)) + 0.1 * cp.sum_squares(u)
    cons = [x[:, 0] == x0, x[:, 1:] == A @ x[:, :-1] + B @ u,
            u <= umax, -umax <= u, x[1:, :] <= BOX, x[0, 2:] / S[0, 0] + x[1, 2:] <= h]
    prob = cp.Problem(cp.Minimize(cost), cons)
    return prob, dict(x0=x0, xref=xref, umax=umax, h=h), x, u, cons


def _import_solve(folder):
    parent, name = os.path.split(folder)
    sys.path.insert(0, parent)
    try:
        return importlib.import_module(f"{name}.tinympc_solver").tinympc_solve
    finally:
        sys.path.remove(parent)


@pytest.fixture(scope="module", params=[1.0, 1e3], ids=["unit", "scaled"])
def generated(request, tmp_path_factory):
    """One generated project per problem, shared by the tests of the module."""
    prob, params, x, u, cons = mpc_problem(request.param)
    folder = str(tmp_path_factory.mktemp("gen") / f"mpc_gen_{int(request.param)}")
    prob.solve(solver="CLARABEL")                   # a solution that generation must keep

    def state():
        return (prob.status, prob.value, u.value.copy(), cons[1].dual_value.copy())
    before = state()
    generate_code(prob, folder, solver_opts=TIGHT)
    after = state()
    solve = _import_solve(folder)
    prob.register_solve("TINYMPC_GEN", solve)
    return dict(prob=prob, params=params, x=x, u=u, cons=cons, folder=folder,
                scale=request.param, solve=solve, kept=(before, after))


def test_generation_keeps_the_problems_solution(generated):
    (status, value, u, dual), (status2, value2, u2, dual2) = generated["kept"]
    assert status == status2 == "optimal" and value2 == value
    assert np.array_equal(u2, u) and np.array_equal(dual2, dual)


def _values(g, x0, ref_amp, umax, h, seed):
    rng = np.random.default_rng(seed)
    p = g["params"]
    p["x0"].value = np.asarray(x0, dtype=float) * np.r_[g["scale"], np.ones(n - 1)]
    p["xref"].value = ref_amp * rng.standard_normal((n, N)) * np.c_[[g["scale"]] + [1] * (n - 1)]
    p["umax"].value = umax
    p["h"].value = h


def _result(g):
    prob = g["prob"]
    return dict(status=prob.status, value=prob.value,
                x=None if g["x"].value is None else g["x"].value.copy(),
                u=None if g["u"].value is None else g["u"].value.copy(),
                duals=[None if c.dual_value is None else np.array(c.dual_value, copy=True)
                       for c in g["cons"]])


def _scaled_close(a, b, scale, tol):
    return np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b))) <= tol


def _sequence(count=6):
    """Parameter values (x0, reference amplitude, umax, h), one per MPC step (the second is
    infeasible: the sequence goes on from it)."""
    rng = np.random.default_rng(0)
    return [(rng.uniform(-0.5, 0.5, n), 0.6, rng.uniform(0.2, 0.6), rng.uniform(-0.1, 0.2))
            for _ in range(count)]


SEQUENCE = _sequence()


def test_sequence_equals_standard_path_and_clarabel(generated):
    g = generated
    prob = g["prob"]
    active = dict(u=0, x=0, h=0)
    statuses = []
    for i, (x0, amp, umax, h) in enumerate(SEQUENCE):
        _values(g, x0, amp, umax, h, seed=i)
        value = prob.solve(method="TINYMPC_GEN")
        gen = _result(g)
        prob.solve(solver="TINYMPC", **TIGHT)
        std = _result(g)
        prob.solve(solver="CLARABEL", **CLARABEL_TIGHT)
        ref = _result(g)
        assert gen["status"] == std["status"]
        # badly scaled, the core finds no infeasibility certificate within max_iter
        assert ref["status"] == gen["status"] or (g["scale"] > 1 and gen["status"] == "user_limit")
        assert value == gen["value"]
        statuses.append(gen["status"])
        if gen["status"] != "optimal":
            assert value == (np.inf if gen["status"] == "infeasible" else None)
            assert gen["u"] is None
            continue
        assert gen["value"] == pytest.approx(std["value"], rel=1e-9, abs=1e-9)
        assert gen["value"] == pytest.approx(ref["value"], rel=1e-7, abs=1e-7)
        for key in ("x", "u"):
            assert _scaled_close(gen[key], std[key], g["scale"], 1e-8)
            assert _scaled_close(gen[key], ref[key], g["scale"], 1e-5)
        for d_gen, d_std, d_ref in zip(gen["duals"], std["duals"], ref["duals"]):
            assert _scaled_close(d_gen, d_std, g["scale"], 1e-7)
            assert _scaled_close(d_gen, d_ref, g["scale"], 1e-5)
        active["u"] += int(np.sum(np.isclose(np.abs(gen["u"]), umax, atol=1e-7)))
        active["x"] += int(np.sum(np.isclose(gen["x"][1:], BOX, atol=1e-7)))
        hs = gen["x"][0, 2:] / g["scale"] + gen["x"][1, 2:]
        active["h"] += int(np.sum(np.isclose(hs, h, atol=1e-7)))
    assert statuses[1] == ("infeasible" if g["scale"] == 1 else "user_limit")
    assert statuses[:1] + statuses[2:] == ["optimal"] * 5
    assert min(active.values()) > 0       # input box, state box and halfspace all active


def test_warm_start_off_gives_the_same_solution(generated):
    g = generated
    prob = g["prob"]
    _values(g, *SEQUENCE[2], seed=2)
    prob.solve(method="TINYMPC_GEN")
    warm = _result(g)
    prob.solve(method="TINYMPC_GEN", warm_start=False)
    cold = _result(g)
    assert cold["status"] == warm["status"] == "optimal"
    assert _scaled_close(cold["u"], warm["u"], g["scale"], 1e-8)


def _check_infeasible(g, certificate=False):
    """Infeasible for Clarabel; for TinyMPC as for the standard path (``certificate``: an
    ADMM certificate, which the badly scaled problem does not reach within max_iter)."""
    prob = g["prob"]
    prob.solve(method="TINYMPC_GEN", warm_start=False)     # both from a cold start
    gen = _result(g)
    prob.solve(solver="TINYMPC", warm_start=False, **TIGHT)
    std = _result(g)
    prob.solve(solver="CLARABEL")
    assert prob.status == "infeasible"
    assert gen["status"] == std["status"]
    if certificate and g["scale"] > 1:
        assert gen["status"] == "user_limit" and gen["value"] is None
    else:
        assert gen["status"] == "infeasible" and gen["value"] == np.inf
    assert gen["x"] is None and gen["u"] is None
    assert all(d is None for d in gen["duals"])


def test_infeasible_x0(generated):
    # x0 outside the state box x[1:] <= BOX (rows of the QP on x_1 = x0, the stage-1 set)
    _values(generated, (0.0, 3.0, 0.0, 0.0), 0.1, 0.5, 1.0, seed=5)
    _check_infeasible(generated)


def test_crossed_bounds_are_infeasible(generated):
    # -umax <= u <= umax with umax < 0: the C setter refuses, the status says why
    _values(generated, *SEQUENCE[0][:2], -0.1, 0.6, seed=0)
    _check_infeasible(generated)


def test_recovers_after_infeasible(generated):
    _values(generated, *SEQUENCE[2], seed=2)
    prob = generated["prob"]
    prob.solve(method="TINYMPC_GEN", warm_start=False)
    gen = _result(generated)
    prob.solve(solver="CLARABEL", **CLARABEL_TIGHT)
    assert gen["status"] == "optimal"
    assert _scaled_close(gen["u"], generated["u"].value, generated["scale"], 1e-5)


def test_generated_folder(generated):
    folder = generated["folder"]
    for name in ("tinympc_solver.py", "__init__.py", "c/tinympc_params.c",
                 "c/tinympc_params.h", "c/tinympc_data.c", "c/Makefile"):
        assert os.path.exists(os.path.join(folder, name)), name
    with open(os.path.join(folder, "c", "tinympc_params.h")) as fh:
        header = fh.read()
    # x0 (4) + xref (40) + umax + h, each where CVXPY's parameter vector has it
    assert "#define TINYMPC_NUM_PARAMS 46" in header
    starts = {}
    for name in ("x0", "xref", "umax", "h"):
        line = next(ln for ln in header.splitlines() if f"TINYMPC_PARAM_{name} " in ln)
        starts[name] = int(line.split()[2])
    sizes = dict(x0=4, xref=40, umax=1, h=1)
    order = sorted(starts, key=starts.get)
    assert starts[order[0]] == 0
    for a, b in zip(order, order[1:]):
        assert starts[b] == starts[a] + sizes[a]         # contiguous, in CVXPY's order
    assert "xref: 40 entries, column-major, shape (4, 10)" in header


def test_solve_errors(generated):
    prob = generated["prob"]
    with pytest.raises(DataError, match="eps_abs.*fixed at generation"):
        prob.solve(method="TINYMPC_GEN", eps_abs=1e-3)
    x0 = generated["params"]["x0"]
    old = x0.value
    x0.value = np.r_[np.inf, old[1:]]
    with pytest.raises(DataError, match=r"x0\[0\] is not finite"):
        prob.solve(method="TINYMPC_GEN")
    x0.value = old
    other, *_ = mpc_problem()
    with pytest.raises(DataError, match="not the problem generate_code was given|no Parameter"):
        generated["solve"](cp.Problem(cp.Minimize(cp.sum_squares(cp.Variable(2, name="x")))))
    del other


# ------------------------------------------------------------------ errors
def _simple(extra=(), dyn_param=None, a_param=None):
    x0 = cp.Parameter(n, name="x0", value=np.ones(n))
    A, B, _ = _model()
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    Ax = (a_param if a_param is not None else A) @ x[:, :-1]
    f = 0 if dyn_param is None else dyn_param
    cons = [x[:, 0] == x0, x[:, 1:] == Ax + B @ u + f, u <= 1, -1 <= u] + list(extra(x, u)
                                                                           if extra else [])
    return cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)), cons)


def test_parameter_in_dynamics_matrix_is_named(tmp_path):
    Ap = cp.Parameter((n, n), name="A_model", value=np.eye(n))
    with pytest.raises(NotMPCStructuredError, match="A_model enters a constraint matrix") as e:
        generate_code(_simple(a_param=Ap), str(tmp_path / "g"))
    assert e.value.rule == "parameter-in-matrix"


def test_scaling_is_refused_with_the_parameter_map(tmp_path):
    with pytest.raises(tinympc.SettingsError, match="^scaling: generated code for CVXPY's "
                                                    "parameter map runs the problem as stated"):
        generate_code(_simple(), str(tmp_path / "g"), solver_opts={"scaling": "cost"})


def test_parameter_in_dynamics_offset_is_named(tmp_path):
    fp = cp.Parameter((n, 1), name="drift", value=np.zeros((n, 1)))
    with pytest.raises(NotMPCStructuredError, match="drift enters the dynamics' offset") as e:
        generate_code(_simple(dyn_param=fp), str(tmp_path / "g"))
    assert e.value.rule == "parameter-in-dynamics"


def test_parameter_in_weight_is_named(tmp_path):
    w = cp.Parameter(nonneg=True, name="weight", value=2.0)
    x0 = cp.Parameter(n, name="x0", value=np.ones(n))
    A, B, _ = _model()
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + w * cp.sum_squares(u)),
                      [x[:, 0] == x0, x[:, 1:] == A @ x[:, :-1] + B @ u])
    with pytest.raises(NotMPCStructuredError, match="weight enters the objective's quadratic"):
        generate_code(prob, str(tmp_path / "g"))


def test_not_dpp(tmp_path):
    a = cp.Parameter(name="a", value=1.0)
    b = cp.Parameter(name="b", value=1.0)
    prob = _simple(extra=lambda x, u: [a * b * u[0, 0] <= 1])
    with pytest.raises(DPPError, match="not DPP"):
        generate_code(prob, str(tmp_path / "g"))


def test_no_mpc_structure_names_the_rule(tmp_path):
    prob = _simple(extra=lambda x, u: [cp.sum(u) <= 1])      # couples every stage
    with pytest.raises(NotMPCStructuredError) as e:
        generate_code(prob, str(tmp_path / "g"))
    assert e.value.rule == "constraint-coupling"
    assert "u[0, 0], u[0, 1] (u_1 with u_2)" in str(e.value)   # its names, the stages


@pytest.mark.parametrize("value", [0.5, 1.0, 2.0])
def test_competing_bounds_are_refused(tmp_path, value):
    """A Parameter bound competing with the constant u <= 1: refused at any value. At 1.0 and
    2.0 (where the constant is the tighter, and three random checking points stayed above
    1) it was generated, and a solve at umax = 0.3 returned u = 1 as `optimal`."""
    umax = cp.Parameter(name="umax", value=value)
    prob = _simple(extra=lambda x, u: [u <= umax, -umax <= u])   # and the constant |u| <= 1
    with pytest.raises(NotMPCStructuredError, match="umax") as e:
        generate_code(prob, str(tmp_path / "g"))
    assert e.value.rule == "not-affine"
    # only the competing Parameter is named (x0, which sets no bound, was named too)
    assert "of the Parameter(s) umax: a bound set by a Parameter competes" in str(e.value)


def test_not_dpp_for_the_qp_path(tmp_path):
    ref = cp.Parameter(n, name="ref", value=np.zeros(n))
    prob = _simple(extra=lambda x, u: [])
    prob = cp.Problem(prob.objective + cp.Minimize(cp.quad_form(prob.variables()[0][:, 3] - ref,
                                                                np.eye(n))), prob.constraints)
    with pytest.raises(DPPError, match="ref was replaced by its value"):
        generate_code(prob, str(tmp_path / "g"))


def test_parameter_without_value(tmp_path):
    p = cp.Parameter(n, name="x_start")
    A, B, _ = _model()
    x, u = cp.Variable((n, N), name="x"), cp.Variable((m, N - 1), name="u")
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)),
                      [x[:, 0] == p, x[:, 1:] == A @ x[:, :-1] + B @ u])
    with pytest.raises(DataError, match="x_start.*has no value"):
        generate_code(prob, str(tmp_path / "g"))


def test_generated_project_builds_with_the_makefile(generated):
    import shutil
    import subprocess
    if shutil.which("make") is None or shutil.which("cc") is None:
        pytest.skip("no host make/cc")
    c_dir = os.path.join(generated["folder"], "c")
    targets = ["host"] + (["cm4"] if shutil.which("arm-none-eabi-gcc") else [])
    for target in targets:       # the Cortex-M4F build: tinympc_set_params on the MCU
        proc = subprocess.run(["make", "-C", c_dir, target, "BUILD=build_test"],
                              capture_output=True, text=True)
        assert proc.returncode == 0, proc.stderr    # -Wall -Wextra -Werror -pedantic
    assert os.path.exists(os.path.join(c_dir, "build_test", "host", "main"))


def test_second_problem_and_float32_in_one_process(generated, tmp_path):
    """Another generated problem (single precision, as for a microcontroller) loads beside
    the fixture's; each solves its own problem."""
    if generated["scale"] != 1.0:
        pytest.skip("once")
    prob2, params2, x2, u2, cons2 = mpc_problem()
    folder = str(tmp_path / "mpc_gen_float")
    generate_code(prob2, folder, use_float=True)
    from tinympc.cvxpy_plugin.codegen import load
    solve2 = load(folder)
    g2 = dict(prob=prob2, params=params2, x=x2, u=u2, cons=cons2, scale=1.0)
    for step in (0, 2, 3):
        _values(g2, *SEQUENCE[step], seed=step)
        _values(generated, *SEQUENCE[step], seed=step)
        v2 = solve2(prob2)
        u_float = u2.value.copy()
        generated["prob"].solve(method="TINYMPC_GEN")
        u_double = generated["u"].value.copy()
        prob2.solve(solver="TINYMPC")
        assert prob2.status == "optimal" and np.isfinite(v2)
        # float32, unpolished: ADMM's tolerance (1e-5) and float rounding
        assert np.max(np.abs(u_float - u2.value)) <= 1e-3
        assert np.max(np.abs(u_double - u2.value)) <= 1e-3  # the same problem and values
        assert np.all(np.abs(u_float) <= params2["umax"].value * (1 + 1e-6))


def test_a_generated_solve_refuses_another_problem_and_a_regeneration_loads_anew(tmp_path):
    """CVXPY's register_solve names are shared by every Problem: registering two generated
    problems under one name made the first solve with the second's C data, `optimal`, u 0.79
    off. A problem of the same Variables and constraints but other constants is refused.
    Generating again into the same folder in the same process ran the first build (the
    extension was kept by its path); it builds once (no rebuild loop) and loads anew."""
    from tinympc.cvxpy_plugin.codegen import load
    folder = str(tmp_path / "again")
    loose, tight = _simple(), _simple(extra=lambda x, u: [cp.abs(u) <= 0.3])
    loose_x = cp.Problem(cp.Minimize(10 * cp.sum_squares(loose.variables()[0])
                                     + cp.sum_squares(loose.variables()[1])), loose.constraints)
    generate_code(loose, folder)
    first = load(folder)
    first(loose)
    with pytest.raises(tinympc.DataError, match=r"^problem: is not the problem generate_code "
                                                r"was given \(its constants differ"):
        first(loose_x)                       # the same Variables and constraints, other Q
    generate_code(tight, folder)
    value = load(folder)(tight)
    tight.solve(solver="CLARABEL")
    assert value == pytest.approx(tight.value, rel=1e-6)
    assert np.max(np.abs(tight.variables()[1].value)) <= 0.3 + 1e-9


_MCU_MAIN = """/* test program: one MPC step from a parameter vector, as an MCU program would do it */
#include <string.h>

#include "platform.h"
#include "tinympc_params.h"

static const tiny_float params[TINYMPC_NUM_PARAMS] = { @PARAMS@ };

int main(void)
{
    int i;
    platform_init();
    if (tinympc_set_params(params) != TINY_OK || tinympc_solve() != TINY_OK) {
        platform_puts("ERROR\\n");
        return 1;
    }
    platform_puts("STATUS ");
    platform_put_i32(tinympc_status());
    platform_puts("\\nU");
    for (i = 0; i < TINYMPC_NU * (TINYMPC_N - 1); ++i) {
        uint32_t bits;
        memcpy(&bits, &tinympc_u()[i], sizeof bits);
        platform_puts(" ");
        platform_put_hex32(bits);
    }
    platform_puts("\\nDONE\\n");
    return 0;
}
"""


def test_parameter_map_on_the_emulated_cortex_m4(tmp_path):
    """The float32 project of a problem with Parameters on QEMU's Cortex-M4F: the parameter
    vector filled from tinympc_params.h's TINYMPC_PARAM_<name>, one tinympc_set_params and
    tinympc_solve, the inputs against the generated Python module (same C, host) and the
    standard path."""
    from tinympc.codegen import mcu
    from tinympc.cvxpy_plugin.codegen import load

    if mcu.missing_tools("cm4", "qemu"):
        pytest.skip(mcu.missing_tools_message("cm4", "qemu"))
    prob, params, x, u, cons = mpc_problem()
    g = dict(prob=prob, params=params, x=x, u=u, cons=cons, scale=1.0)
    _values(g, *SEQUENCE[3], seed=3)
    folder = str(tmp_path / "mcu_gen")
    generate_code(prob, folder, use_float=True)
    c_dir = os.path.join(folder, "c")
    with open(os.path.join(c_dir, "tinympc_params.h")) as fh:
        header = fh.read()
    total = int(next(ln.split()[2] for ln in header.splitlines()
                     if ln.startswith("#define TINYMPC_NUM_PARAMS")))
    p = np.full(total, np.nan)
    for name, param in params.items():
        start = int(next(ln.split()[2] for ln in header.splitlines()
                         if ln.startswith(f"#define TINYMPC_PARAM_{name} ")))
        flat = np.ravel(np.asarray(param.value, dtype=float), order="F")
        p[start:start + flat.size] = flat
    assert np.isfinite(p).all()                     # the header places every entry
    main = _MCU_MAIN.replace("@PARAMS@", ", ".join(f"{float(np.float32(v))!r}f" for v in p))
    with open(os.path.join(c_dir, "main_params.c"), "w") as fh:
        fh.write(main)
    lines = mcu.run(mcu.build(c_dir, "cm4", main="main_params.c", build_dir="build_mcu"),
                    "cm4")
    assert mcu.parse_records(lines, "STATUS") == [["1"]]          # TINY_SOLVED
    u_mcu = np.array([mcu.hex_to_float(w) for w in mcu.parse_records(lines, "U")[0]])
    u_mcu = u_mcu.reshape(N - 1, m).T                              # (m, N-1) as u.value
    load(folder)(prob)
    assert prob.status == "optimal"
    assert np.max(np.abs(u_mcu - u.value)) <= 1e-4                 # float32 on both sides
    prob.solve(solver="TINYMPC")
    assert np.max(np.abs(u_mcu - u.value)) <= 1e-3                 # and the double solve
    assert np.all(np.abs(u_mcu) <= params["umax"].value * (1 + 1e-6))


def test_a_parameter_bound_on_every_state_including_x1(tmp_path):
    """x <= xmax 1' over the whole state matrix (x_1 included, checked against x0): the map
    is read where the bounds are consistent; the generated solve equals the standard path,
    also where x0 leaves the stage-1 box (infeasible)."""
    nn, mm, NN = 2, 1, 6
    Ad, Bd = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.005], [0.1]])
    x0 = cp.Parameter(nn, name="x0", value=np.array([0.5, 0.0]))
    xmax = cp.Parameter((nn, 1), name="xmax", value=np.ones((nn, 1)))
    x, u = cp.Variable((nn, NN), name="x"), cp.Variable((mm, NN - 1), name="u")
    ones = np.ones((1, NN))
    cons = [x[:, 0] == x0, x[:, 1:] == Ad @ x[:, :-1] + Bd @ u, cp.abs(u) <= 1,
            x <= xmax @ ones, -xmax @ ones <= x]
    prob = cp.Problem(cp.Minimize(cp.sum_squares(x) + cp.sum_squares(u)), cons)
    folder = str(tmp_path / "x1bound")
    generate_code(prob, folder, solver_opts=TIGHT)
    prob.register_solve("TINYMPC_GEN", _import_solve(folder))
    for x0v, xm in (([0.5, 0.0], [1.0, 1.0]), ([0.9, -0.3], [1.0, 0.4]),
                    ([1.5, 0.0], [1.0, 1.0]), ([-0.2, 0.1], [0.3, 0.5])):
        x0.value, xmax.value = np.array(x0v), np.array(xm)[:, None]
        prob.solve(solver="TINYMPC", **TIGHT)
        status, value, xs = prob.status, prob.value, None if x.value is None else x.value.copy()
        prob.solve(method="TINYMPC_GEN")
        assert prob.status == status, (x0v, xm)
        if status == "optimal":
            assert prob.value == pytest.approx(value, rel=1e-9, abs=1e-9)
            np.testing.assert_allclose(x.value, xs, atol=1e-8)
            assert np.all(np.abs(x.value) <= np.array(xm)[:, None] + 1e-8)
        else:
            assert status == "infeasible"
