"""Solver settings, with OSQP's option names accepted where they mean the same."""

import math

import numpy as np

from .errors import SettingsError

# OSQP (and CVXPY's OSQP interface) name -> our name, from the one OSQP-options table.
# eps_abs / eps_rel set both the primal and the dual tolerance, as in OSQP.
from .options import ALIASES  # noqa: E402
from .scaling import MODES as SCALING_MODES  # noqa: E402


def _rho_scaling(given, value):
    if isinstance(value, str):
        if value not in ("none", "auto"):
            raise SettingsError(given, f"must be 'none', 'auto' or a pair (s_x, s_u) of positive "
                                       f"numbers, got {value!r}")
        return value
    try:
        sx, su = (float(v) for v in value)
    except (TypeError, ValueError):
        raise SettingsError(given, f"must be 'none', 'auto' or a pair (s_x, s_u) of positive "
                                   f"numbers, got {value!r}") from None
    if not (sx > 0 and su > 0 and math.isfinite(sx) and math.isfinite(su)):
        raise SettingsError(given, f"the scales must be finite and positive, got {value!r}")
    return (sx, su)


#: Integer settings for which 0 is meaningful (off).
_NON_NEGATIVE_INTS = ("polish_stable",)
#: The largest integer setting: the C core's settings are C ints.
_INT_MAX = 2**31 - 1


def _check_rho_values(given, rho, ladder):
    """Every cached rho (``rho`` times a multiplier of ``ladder``) must be a positive finite
    float (``rho * 1000`` of 1e306 overflowed to inf, its cache to NaN)."""
    for f in ladder:
        value = rho * f
        if not 0.0 < value < math.inf:
            raise SettingsError(given, f"gives the cached rho {rho!r} * {f!r} = {value!r}: every "
                                       "rho times a rho_ladder multiplier must be positive and "
                                       "finite")


class Settings:
    """Settings of the ADMM solver.

    Parameters
    ----------
    rho : float
        Initial ADMM penalty (an algorithm parameter: it never changes the cost).
    abs_pri_tol, abs_dua_tol, rel_pri_tol, rel_dua_tol : float
        Termination tolerances on the primal and dual residuals (infinity norms), per
        block (the states x_2..x_{N-1}, the terminal state x_N, the inputs), each against
        its own scale: ``r_pri <= abs_pri_tol + rel_pri_tol * max(|x|, |z|)`` (``|u|, |w|``
        for the inputs) and ``r_dua <= abs_dua_tol + rel_dua_tol * max(|lambda|, |grad cost|)``
        (lambda = rho y or rho g, grad cost = Q x + q, Qf x_N + q_N or R u + r, as OSQP's
        ``max(|Px|, |A'y|, |q|)``). OSQP's ``eps_abs`` and ``eps_rel`` set the absolute and
        relative pair at once.
    max_iter : int
        Iteration limit.
    check_termination : int
        Check residuals (termination, infeasibility, rho adaptation) every this many
        iterations.
    time_limit : float
        Wall-clock limit of one solve in seconds (0 = none).
    adaptive_rho : bool
        Switch between the cached rho values of ``rho_ladder`` on OSQP's
        residual-ratio rule.
    rho_ladder : sequence of float
        Multipliers of ``rho`` whose caches are precomputed at setup. Must contain 1.
    rho_scaling : "none", "auto" or (s_x, s_u)
        The penalties of the states' and the inputs' copies are ``rho * s_x`` and
        ``rho * s_u`` (the ladder scales both). ``"none"`` (default): ``s_x = s_u = 1``, one
        rho, as the official TinyMPC. ``"auto"``: from the problem, by equilibrating the
        constraint rows of the condensed QP (:func:`tinympc.cache.penalty_scales`): for
        problems whose states and inputs live on very different scales (a small B) a single
        rho makes ADMM crawl on active state constraints (docs/algorithm.md, "Penalty per
        side").
    scaling : "none" or "cost"
        The units ADMM iterates in (:mod:`tinympc.scaling`). ``"none"`` (default): the
        problem as stated. ``"cost"``: states and inputs scaled by the square roots of the
        diagonals of Q and R, so that one rho suits every component; for problems whose
        weights differ by orders of magnitude between components and which have active
        state constraints (the obstacle experiment's hardest steps: 1272-7197 -> 30-122
        iterations). Results are in the stated units; generated code and ``solve_batch``
        take ``"none"`` only.
    adaptive_rho_tolerance : float
        Switch only when the ideal rho differs from the current one by this factor.
    adaptive_rho_interval : int
        Consider a switch every this many iterations (at a termination check).
    warm_start : bool
        Start each solve from the previous one (shifted by one stage if ``shift_warm_start``).
    shift_warm_start : bool
        Shift the previous solution by one stage (receding horizon) when warm starting.
    eps_primal_infeasible : float
        Tolerance of the primal-infeasibility certificate (OSQP's ``eps_prim_inf``).
    check_infeasibility : bool
        Look for a primal-infeasibility certificate.
    infeasibility_check_interval : int
        Look for it at the termination checks of every this many iterations (the
        certificate costs about one Riccati pass).
    polishing : bool
        Polish the ADMM result (:mod:`tinympc.polish`): solve the stated QP exactly on
        the active set the iterate suggests and return it only if its KKT conditions
        hold to ``polish_tol``; otherwise continue ADMM at a tighter tolerance and try
        again while iterations remain. OSQP's ``polish`` is accepted.
    polish_refine_iter : int
        Most refinement steps (Riccati passes) of one polish; it stops as soon as the
        point and multipliers stop moving (two to four steps on most problems).
    polish_tol : float
        Relative tolerance of the polish's KKT verification (primal feasibility,
        stationarity, multiplier signs).
    polish_stable : int
        Also polish before ADMM meets the tolerance, once the active set its iterate
        suggests has stayed the same over this many termination checks (0: only at
        convergence). On the benchmark's quadrotor loop 2 cuts the median iterations from
        6 to 2 and the p99 from 120 to 6, with every step still polished.
    engine : str
        ``"c"`` (compiled core, when available) or ``"numpy"`` (the reference engine).
    verbose : bool
        Print a line per termination check.
    """

    _defaults = dict(
        rho=1.0,
        abs_pri_tol=1e-3,
        abs_dua_tol=1e-3,
        rel_pri_tol=1e-3,
        rel_dua_tol=1e-3,
        max_iter=500,
        check_termination=1,
        time_limit=0.0,
        adaptive_rho=True,
        rho_ladder=(0.001, 0.01, 0.1, 1.0, 10.0, 100.0, 1000.0),
        rho_scaling="none",
        scaling="none",
        adaptive_rho_tolerance=5.0,
        adaptive_rho_interval=10,
        warm_start=True,
        shift_warm_start=True,
        eps_primal_infeasible=1e-4,
        check_infeasibility=True,
        infeasibility_check_interval=10,
        polishing=True,
        polish_refine_iter=100,
        polish_tol=1e-9,
        polish_stable=2,
        engine="auto",
        verbose=False,
    )

    def __init__(self, **kwargs):
        object.__setattr__(self, "version", 0)
        for key, value in self._defaults.items():
            object.__setattr__(self, key, value)
        self.update(**kwargs)

    def update(self, **kwargs):
        """Change settings in place; unknown names raise :class:`SettingsError`."""
        for key, value in kwargs.items():
            if key == "eps_abs":
                self._set("abs_pri_tol", value, given=key)
                self._set("abs_dua_tol", value, given=key)
            elif key == "eps_rel":
                self._set("rel_pri_tol", value, given=key)
                self._set("rel_dua_tol", value, given=key)
            else:
                self._set(ALIASES.get(key, key), value, given=key)
        return self

    def __setattr__(self, key, value):
        self._set(key, value)

    def _set(self, key, value, given=None):
        given = given or key
        if key not in self._defaults:
            raise SettingsError(given, f"unknown setting; known: {', '.join(sorted(self._defaults))}"
                                       ", eps_abs, eps_rel, warm_starting, eps_prim_inf, polish")
        default = self._defaults[key]
        if isinstance(default, bool):
            if not isinstance(value, (bool, np.bool_)):
                raise SettingsError(given, f"must be True or False, got {value!r}")
            value = bool(value)
        elif isinstance(default, int):
            least = 0 if key in _NON_NEGATIVE_INTS else 1
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
                    or not least <= value <= _INT_MAX:
                kind = "a non-negative" if least == 0 else "a positive"
                raise SettingsError(given, f"must be {kind} integer of at most {_INT_MAX} (the C "
                                           f"core's int), got {value!r}")
            value = int(value)
        elif isinstance(default, float):
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise SettingsError(given, f"must be a number, got {value!r}") from None
            positive = key in ("rho", "adaptive_rho_tolerance", "polish_tol")
            if math.isnan(value) or math.isinf(value) or value < 0 or (positive and value == 0):
                rule = "finite and positive" if positive else "finite and non-negative"
                raise SettingsError(given, f"must be {rule}, got {value!r}")
            if key == "adaptive_rho_tolerance" and value < 1:
                raise SettingsError(given, f"must be at least 1, got {value!r}")
            if key == "rho":
                _check_rho_values(given, value, self.rho_ladder)
        elif key == "rho_ladder":
            try:
                value = tuple(sorted(float(v) for v in value))
            except (TypeError, ValueError):
                raise SettingsError(given, f"must be a sequence of numbers, got {value!r}") from None
            if not value or any(not (v > 0 and math.isfinite(v)) for v in value):
                raise SettingsError(given, "must be non-empty, with positive finite multipliers")
            if 1.0 not in value:
                raise SettingsError(given, "must contain 1.0 (the multiplier of rho itself)")
            _check_rho_values(given, self.rho, value)
        elif key == "rho_scaling":
            value = _rho_scaling(given, value)
        elif key == "scaling":
            if value not in SCALING_MODES:
                raise SettingsError(given, f"must be one of {', '.join(map(repr, SCALING_MODES))}"
                                           f", got {value!r}")
        elif key == "engine":
            if value not in ("auto", "c", "numpy"):
                raise SettingsError(given, f"must be 'auto', 'c' or 'numpy', got {value!r}")
        object.__setattr__(self, key, value)
        object.__setattr__(self, "version", self.version + 1)   # for caches of derived data

    @property
    def rho_values(self):
        """The cached rho values (ascending)."""
        return tuple(self.rho * f for f in self.rho_ladder)

    def as_dict(self):
        return {key: getattr(self, key) for key in self._defaults}

    def copy(self):
        """An independent copy: ``Settings(**self.as_dict())`` (its ``version`` too), without
        checking the values again (every value was normalized by :meth:`_set`)."""
        new = object.__new__(Settings)
        new.__dict__.update(self.as_dict())
        object.__setattr__(new, "version", len(self._defaults))
        return new

    def __repr__(self):
        return "Settings(" + ", ".join(f"{k}={v!r}" for k, v in self.as_dict().items()) + ")"
