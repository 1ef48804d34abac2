"""What TinyMPC does with each OSQP option name: one policy for the adapters.

A call site written for OSQP (``qpsolvers.solve_qp(..., solver="tinympc", **osqp_settings)``,
``prob.solve(solver="TINYMPC", **osqp_settings)``) gets the same treatment of each name
(natively, :class:`tinympc.Settings` takes the accepted and mapped names, :data:`ALIASES`):

=========  ==================================================================================
accepted   the same name and meaning in :class:`tinympc.Settings`
mapped     a different :class:`tinympc.Settings` name (or two) with the same meaning
ignored    no TinyMPC counterpart; dropped with a ``UserWarning`` naming it
refused    :class:`tinympc.SettingsError` with the reason, unless given the value TinyMPC's
           behaviour already matches (then dropped silently)
=========  ==================================================================================

Any other name is handed to :class:`tinympc.Settings` as it is: a native setting is
accepted, an unknown name raises :class:`tinympc.SettingsError`.

The defaults are the entry point's, not OSQP's: :class:`tinympc.Settings` (native and
qpsolvers) and :data:`tinympc.cvxpy_plugin.solver.CVXPY_OSQP_DEFAULTS` (CVXPY).
"""

import warnings
from dataclasses import dataclass

from .errors import SettingsError

__all__ = ["ACCEPTED", "MAPPED", "IGNORED", "REFUSED", "OsqpOption", "OSQP_OPTIONS", "ALIASES",
           "settings_from_osqp"]

ACCEPTED, MAPPED, IGNORED, REFUSED = "accepted", "mapped", "ignored", "refused"


@dataclass(frozen=True)
class OsqpOption:
    """One OSQP option name and what TinyMPC does with it (see the module documentation)."""

    name: str
    kind: str
    targets: tuple = ()      # MAPPED: the Settings names it sets
    reason: str = ""         # IGNORED, REFUSED: why
    allowed: tuple = ()      # REFUSED: values that ask for what TinyMPC does anyway
    native: type = None      # a value of this type is TinyMPC's own setting of the same name


_NO_LINEAR_SYSTEM = "TinyMPC's linear algebra is a Riccati recursion fixed by the structure"
_NO_SCALING = "TinyMPC solves the problem as stated, unscaled"
_OSQP_SCALING = ("OSQP's Ruiz iterations; TinyMPC's own scaling= takes 'none' (default) or "
                 "'cost' (tinympc.scaling)")
_TABLE = (
    # the same name and meaning
    OsqpOption("rho", ACCEPTED),
    OsqpOption("max_iter", ACCEPTED),
    OsqpOption("time_limit", ACCEPTED),
    OsqpOption("verbose", ACCEPTED),
    OsqpOption("check_termination", ACCEPTED),
    OsqpOption("adaptive_rho", ACCEPTED),
    OsqpOption("adaptive_rho_interval", ACCEPTED),
    OsqpOption("adaptive_rho_tolerance", ACCEPTED),
    OsqpOption("warm_start", ACCEPTED),                       # OSQP < 1 and CVXPY
    OsqpOption("polishing", ACCEPTED),
    OsqpOption("polish_refine_iter", ACCEPTED),
    # another name
    OsqpOption("eps_abs", MAPPED, ("abs_pri_tol", "abs_dua_tol")),
    OsqpOption("eps_rel", MAPPED, ("rel_pri_tol", "rel_dua_tol")),
    OsqpOption("eps_prim_inf", MAPPED, ("eps_primal_infeasible",)),
    OsqpOption("warm_starting", MAPPED, ("warm_start",)),    # OSQP >= 1
    OsqpOption("polish", MAPPED, ("polishing",)),             # OSQP < 1
    # no counterpart
    OsqpOption("sigma", IGNORED, reason=_NO_LINEAR_SYSTEM),
    OsqpOption("alpha", IGNORED, reason="TinyMPC's ADMM has no relaxation"),
    OsqpOption("delta", IGNORED, reason="polishing regularisation of OSQP's KKT system"),
    OsqpOption("linsys_solver", IGNORED, reason=_NO_LINEAR_SYSTEM),
    OsqpOption("scaling", IGNORED, reason=_OSQP_SCALING, native=str),
    OsqpOption("scaled_termination", IGNORED, reason=_NO_SCALING),
    OsqpOption("eps_dual_inf", IGNORED, reason="TinyMPC has no dual-infeasibility certificate"),
    OsqpOption("adaptive_rho_fraction", IGNORED,
               reason="rho adapts on adaptive_rho_interval, not on setup time"),
    OsqpOption("rho_is_vec", IGNORED, reason="TinyMPC has one rho"),
    OsqpOption("check_dualgap", IGNORED, reason="termination is on the residuals"),
    OsqpOption("allocate_solution", IGNORED, reason="a solution is always returned"),
    OsqpOption("profiler_level", IGNORED, reason="no profiler"),
    OsqpOption("device", IGNORED, reason="TinyMPC runs on the CPU"),
    *(OsqpOption(name, IGNORED, reason=_NO_LINEAR_SYSTEM)
      for name in ("cg_max_iter", "cg_tol_reduction", "cg_tol_fraction", "cg_precond")),
    # cannot be honoured
    OsqpOption("raise_error", REFUSED, allowed=(False,),
               reason="TinyMPC never raises on an unsolved problem: read the solution's status"),
)

#: OSQP option name -> :class:`OsqpOption`.
OSQP_OPTIONS = {option.name: option for option in _TABLE}

#: OSQP name -> the one :class:`tinympc.Settings` name it maps to (``eps_abs`` and
#: ``eps_rel``, which set two, are expanded by :class:`tinympc.Settings` itself).
ALIASES = {o.name: o.targets[0] for o in _TABLE if o.kind == MAPPED and len(o.targets) == 1}


def _is_allowed(value, allowed):
    return any(value is a or (type(value) is type(a) and value == a) for a in allowed)


def settings_from_osqp(options, who="tinympc", stacklevel=3):
    """The :class:`tinympc.Settings` keywords of ``options`` (OSQP or TinyMPC names).

    Ignored names are dropped with one ``UserWarning`` (``who`` names the entry point in
    it); everything else but refused names is returned unchanged, for
    :class:`tinympc.Settings` to check.

    Raises
    ------
    SettingsError
        For a refused option given a value TinyMPC cannot honour.
    """
    settings, ignored = {}, []
    for key, value in options.items():
        option = OSQP_OPTIONS.get(key)
        kind = option.kind if option is not None else ACCEPTED
        if option is not None and option.native is not None and isinstance(value, option.native):
            kind = ACCEPTED
        if kind == IGNORED:
            ignored.append(key)
        elif kind == REFUSED:
            if not _is_allowed(value, option.allowed):
                raise SettingsError(key, f"{option.reason} (only {option.allowed[0]!r} is "
                                         f"accepted, got {value!r})")
        else:
            settings[key] = value
    if ignored:
        reasons = "; ".join(f"{k}: {OSQP_OPTIONS[k].reason}" for k in sorted(ignored))
        warnings.warn(f"{who} ignores the OSQP option(s) {', '.join(sorted(ignored))} "
                      f"(no TinyMPC counterpart; {reasons})", UserWarning,
                      stacklevel=stacklevel)
    return settings
