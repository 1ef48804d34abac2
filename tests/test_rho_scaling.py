"""Penalty per side (Settings.rho_scaling): rho * s_x on the states' copies, rho * s_u on
the inputs'. The answer is the stated optimum whatever the scales; with "auto" ADMM
converges on a badly scaled problem where one rho crawls."""

import numpy as np
import pytest

import tinympc
from tinympc.cache import penalty_scales
from tinympc.errors import SettingsError
from tinympc.experiments import rocket

from problems import clarabel_reference

ENGINES = ["numpy", "c"]


def _engine(name):
    if name == "c":
        pytest.importorskip("tinympc._core")
    return name


def landing_step():
    """Step 19 of the rocket's closed loop with a symmetric lateral thrust box: the
    position box p_y <= 5 and the cones are active, B is 1e-4..5e-3."""
    prob = rocket.problem(rocket.HOVER_THRUST)
    prob.set_constraints(u_min=[-105, -105, 0])
    prob.set_references(x_ref=rocket.reference_trajectory(19))
    return prob, np.array([1.35, 4.21, 17.35, -3.1, 2.01, -4.8])


def test_auto_scales_follow_the_units():
    """Changing the inputs' unit (u -> u / a: B a, R a^2) scales s_u by a^2 and leaves s_x;
    on the rocket the states' rows are 1e4 times weaker than the inputs'."""
    prob, _ = landing_step()
    sx, su = penalty_scales(prob)
    assert sx / su > 1e3
    a = 10.0
    scaled = tinympc.MPCProblem(prob.A, prob.B * a, prob.Q, prob.R * a * a, prob.N, Qf=prob.Qf,
                                f=prob.f)
    sx2, su2 = penalty_scales(scaled)
    assert np.isclose(sx2, sx, rtol=1e-9) and np.isclose(su2, su * a * a, rtol=1e-9)
    assert penalty_scales(prob, "none") == (1.0, 1.0)
    assert penalty_scales(prob, (2.0, 3.0)) == (2.0, 3.0)


@pytest.mark.parametrize("engine", ENGINES)
def test_auto_converges_where_one_rho_crawls(engine):
    prob, x0 = landing_step()
    ref = rocket.ClarabelReference(prob)
    u_ref, status = ref(x0, prob.x_ref)
    assert status.startswith("optimal")
    tol = dict(eps_abs=1e-6, eps_rel=1e-6, max_iter=2000, polishing=False)   # ADMM alone
    one = tinympc.TinyMPC(prob, engine=_engine(engine), **tol).solve(x0)
    auto = tinympc.TinyMPC(prob, engine=_engine(engine), rho_scaling="auto", **tol).solve(x0)
    assert one.status == "max_iter_reached"           # measured: still 0.45 off at 5000
    assert auto.status == "solved" and auto.iterations < 1000
    assert np.max(np.abs(auto.u[0] - u_ref)) <= 1e-6 * 105 * 2


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("scaling", ["auto", (50.0, 0.02)])
def test_scaled_penalties_solve_the_stated_problem(engine, scaling):
    """The input box and a state halfspace active: the polished answer is Clarabel's, and
    both engines run the same iterates."""
    rng = np.random.default_rng(3)
    n, m, N = 4, 2, 12
    A = np.eye(n) + 0.1 * rng.normal(size=(n, n))
    B = 0.05 * rng.normal(size=(n, m))
    prob = tinympc.MPCProblem(A, B, np.eye(n), 0.01 * np.eye(m), N, u_min=-1, u_max=1,
                              x_min=-0.6, x_max=0.6,
                              x_halfspaces=(np.array([[1.0, 1.0, 0.0, 0.0]]), [0.8]))
    x0 = np.array([0.5, 0.25, -0.3, 0.2])
    status, _, u_ref, _, _ = clarabel_reference(prob, x0)
    assert status == "solved"
    sol = tinympc.TinyMPC(prob, engine=_engine(engine), rho_scaling=scaling).solve(x0)
    assert sol.status == "solved" and sol.polished
    assert np.max(np.abs(sol.u - u_ref)) <= 1e-7
    a = tinympc.TinyMPC(prob, engine="numpy", rho_scaling=scaling, max_iter=30,
                        polishing=False).solve(x0)
    b = tinympc.TinyMPC(prob, engine=_engine(engine), rho_scaling=scaling, max_iter=30,
                        polishing=False).solve(x0)
    assert a.iterations == b.iterations and np.allclose(a.u, b.u, atol=1e-10)


def test_the_penalties_are_in_the_caches():
    prob, _ = landing_step()
    s = tinympc.TinyMPC(prob, rho_scaling=(100.0, 0.5))
    home = s.caches[s.settings.rho_ladder.index(1.0)]
    assert home.rho == 100.0 and home.rho_u == 0.5
    assert s.rho == 100.0
    s.update_settings(rho_scaling="none")
    home = s.caches[s.settings.rho_ladder.index(1.0)]
    assert home.rho == home.rho_u == 1.0


@pytest.mark.parametrize("value, message", [
    ("big", "must be 'none', 'auto' or a pair"),
    ((1.0,), "must be 'none', 'auto' or a pair"),
    ((1.0, -2.0), "the scales must be finite and positive"),
    ((1.0, float("inf")), "the scales must be finite and positive"),
])
def test_bad_rho_scaling_is_refused(value, message):
    with pytest.raises(SettingsError, match="rho_scaling") as err:
        tinympc.Settings(rho_scaling=value)
    assert message in str(err.value)


def test_generated_code_uses_both_penalties(tmp_path):
    """The generated project carries the inputs' penalty ratio: on the host (double) it runs
    the Python solver's iterations and first inputs with rho_scaling="auto"."""
    from test_codegen import _compare_closed_loop, _need, _records
    from tinympc.codegen import mcu
    _need("host")
    prob, x0 = landing_step()
    settings = dict(rho_scaling="auto", max_iter=2000, eps_abs=1e-6, eps_rel=1e-6)
    folder = tinympc.TinyMPC(prob, **settings).codegen(str(tmp_path / "r"), use_float=False,
                                                       x0=x0, steps=3)
    with open(folder + "/tinympc_data.c") as fh:
        assert ".input_rho_ratio = 6.47" in fh.read()
    records = _records(mcu.run(mcu.build(folder, "host"), "host"))
    _compare_closed_loop(records, tinympc.TinyMPC(prob, engine="numpy", **settings), atol=1e-8)
