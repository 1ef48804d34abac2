"""One OSQP-options policy (tinympc/options.py) for the native API, qpsolvers and CVXPY."""

import warnings

import numpy as np
import pytest

import tinympc
from tinympc.options import ACCEPTED, ALIASES, IGNORED, MAPPED, OSQP_OPTIONS, REFUSED

qpsolvers = pytest.importorskip("qpsolvers")
cp = pytest.importorskip("cvxpy")
from cvxpy.error import SolverError  # noqa: E402

SETTINGS = set(tinympc.Settings._defaults)
# the polishing settings come with the polishing module of the solver core
needs_polishing = pytest.mark.skipif("polishing" not in SETTINGS,
                                     reason="this build has no polishing setting yet")


def _targets(option):
    return (option.name,) if option.kind == ACCEPTED else option.targets


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=needs_polishing) if "polish" in n else n
    for n, o in OSQP_OPTIONS.items() if o.kind in (ACCEPTED, MAPPED)])
def test_accepted_and_mapped_names_are_settings(name):
    option = OSQP_OPTIONS[name]
    assert option.targets == () if option.kind == ACCEPTED else len(option.targets) >= 1
    assert set(_targets(option)) <= SETTINGS


def test_ignored_and_refused_names_are_no_settings_and_have_a_reason():
    for name, option in OSQP_OPTIONS.items():
        if option.kind in (IGNORED, REFUSED):
            # a name shared with a TinyMPC setting is ignored only for OSQP's kind of value
            assert (name not in SETTINGS or option.native is not None) and option.reason, name
    assert OSQP_OPTIONS["scaling"].native is str and "scaling" in SETTINGS
    assert ALIASES["warm_starting"] == "warm_start" and ALIASES["polish"] == "polishing"
    assert "eps_abs" not in ALIASES            # two targets: Settings expands it itself


# --------------------------------------------------- the same rule from every entry
def _mpc():
    A = np.array([[1.0, 0.1], [0.0, 1.0]])
    B = np.array([[0.005], [0.1]])
    return tinympc.MPCProblem(A, B, np.eye(2), np.eye(1), N=6, u_min=-0.5, u_max=0.5)


X0 = np.array([1.0, 0.0])


def _via_qpsolvers(**opts):
    qp = tinympc.to_qp(_mpc(), X0)
    return qpsolvers.solve_problem(qpsolvers.Problem(qp.P, qp.q, qp.G, qp.h, qp.A, qp.b, qp.lb,
                                                     qp.ub),
                                   solver="tinympc", structure_cache=None, **opts)


def _via_cvxpy(**opts):
    p = _mpc()
    x, u = cp.Variable((p.N, p.n)), cp.Variable((p.N - 1, p.m))
    cons = [x[0] == X0, cp.abs(u) <= 0.5]
    cons += [x[k + 1] == p.A @ x[k] + p.B @ u[k] for k in range(p.N - 1)]
    cost = 0.5 * cp.sum_squares(x[:-1]) + 0.5 * cp.sum_squares(u) + \
        0.5 * cp.quad_form(x[-1], p.Qf)
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver="TINYMPC", **opts)
    return prob


ENTRIES = {"qpsolvers": _via_qpsolvers, "cvxpy": _via_cvxpy}


@pytest.mark.parametrize("entry", sorted(ENTRIES))
def test_an_ignored_option_warns_from_every_entry(entry):
    with pytest.warns(UserWarning, match=r"ignores the OSQP option\(s\) alpha, sigma "
                                         r"\(no TinyMPC counterpart; alpha: .*; sigma: "):
        ENTRIES[entry](sigma=1e-6, alpha=1.6)


@pytest.mark.parametrize("entry", sorted(ENTRIES))
def test_raise_error_is_refused_unless_false_from_every_entry(entry):
    error = tinympc.SettingsError if entry == "qpsolvers" else SolverError
    with pytest.raises(error, match="raise_error: TinyMPC never raises on an unsolved problem"):
        ENTRIES[entry](raise_error=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error")          # accepted silently: it is what TinyMPC does
        ENTRIES[entry](raise_error=False)


@pytest.mark.parametrize("entry", sorted(ENTRIES))
def test_an_unknown_option_is_an_error_from_every_entry(entry):
    error = tinympc.SettingsError if entry == "qpsolvers" else SolverError
    with pytest.raises(error, match="no_such_option: unknown setting"):
        ENTRIES[entry](no_such_option=1)


@pytest.mark.parametrize("entry", sorted(ENTRIES))
@pytest.mark.parametrize("option, value, message", [
    ("max_iter", 2**31, r"max_iter: must be a positive integer of at most 2147483647"),
    ("check_termination", 2**40, r"check_termination: must be a positive integer of at most"),
    ("rho", 1e306, r"rho: gives the cached rho 1e\+306 \* 1000.0 = inf"),
])
def test_a_setting_the_core_cannot_take_is_refused_by_name_from_every_entry(entry, option,
                                                                              value, message):
    """Settings beyond a C int, or a rho whose ladder overflows, were accepted and failed at
    the solve with a bare ValueError("settings out of range") or a NaN cache."""
    error = tinympc.SettingsError if entry == "qpsolvers" else SolverError
    with pytest.raises(error, match=message):
        ENTRIES[entry](**{option: value})


@needs_polishing
@pytest.mark.parametrize("entry", sorted(ENTRIES))
@pytest.mark.parametrize("name", ["polish", "polishing"])
def test_polishing_is_a_setting_from_every_entry(entry, name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ENTRIES[entry](**{name: False})


def test_native_settings_take_the_mapped_names():
    st = tinympc.Settings(warm_starting=False, eps_prim_inf=1e-6, eps_abs=1e-7)
    assert (st.warm_start, st.eps_primal_infeasible, st.abs_pri_tol, st.abs_dua_tol) == \
        (False, 1e-6, 1e-7, 1e-7)
