"""Code generation: a standalone C99 project for a :class:`tinympc.TinyMPC` solver.

``solver.codegen(folder)`` (:func:`codegen`) writes the C core the Python
extension runs, the solver's data as C arrays, a small interface and a Makefile
with a host target and a bare-metal Cortex-M4F target; :mod:`tinympc.codegen.mcu`
builds such projects and runs them on QEMU's emulated Cortex-M4F; :func:`load`
calls a generated solver from Python (shared library through ctypes). See
``docs/codegen.md``.
"""

from .generator import core_sources, generate
from .pyload import GeneratedSolver, load


def codegen(solver, folder, use_float=True, x0=None, steps=20, constant_sets=False,
            force=False, verbose=False, polish=None, keep_factorization=True):
    """Write a self-contained C99 project for ``solver`` into ``folder``.

    Parameters
    ----------
    solver : tinympc.TinyMPC
        A set-up solver: its problem, settings, rho ladder (one Riccati cache per
        rho) and current references are generated.
    folder : str or os.PathLike
        Output folder; created if needed. A non-empty folder that was not written
        by codegen is refused unless ``force``.
    use_float : bool
        ``True``: single precision (``-DTINY_USE_FLOAT``, for FPUs such as the
        Cortex-M4F's); ``False``: double.
    x0 : (n,) array_like, optional
        Initial state of the example closed loop in ``main.c`` (default zeros).
    steps : int
        Steps of the example closed loop.
    constant_sets : bool
        Put the constraint sets in ``const`` arrays (flash) and leave out the
        setters for bounds and halfspaces; default ``False`` (RAM, updatable).
    force : bool
        Write into a non-empty folder that codegen did not write.
    verbose : bool
        Print a line about what was written.
    polish : bool, optional
        Generate polishing (the solver's ``polishing`` settings, ``tiny_polish`` of the
        core, static polish arrays). ``None`` (default): as the solver's ``polishing``
        setting (on by default), in double and in single precision; single precision
        verifies with ``polish_tol`` at least ``POLISH_TOL_FLOAT`` and the penalty
        ``tinympc.polish.POLISH_SIGMA_FLOAT``.
        ``False``: ADMM alone (``tinympc_u0()`` is then ADMM's projected input); the RAM
        and instructions of both on the emulated Cortex-M4 are in docs/codegen.md.
    keep_factorization : bool
        With polishing: keep the polish's cost-to-go of every stage (``N n(n+1)/2``
        numbers of RAM, 4.6 kB for the quadrotor at N = 15 in float32), so that a changed
        active set refactors only the stages up to the change and a set moved one stage
        earlier (a closed loop's saturation) moves the factorisation instead; default
        ``True``. ``False`` saves that RAM; every change then refactors all stages.

    Returns
    -------
    str
        The folder.
    """
    return generate(solver, folder, use_float=use_float, x0=x0, steps=steps,
                    constant_sets=constant_sets, force=force, verbose=verbose, polish=polish,
                    keep_factorization=keep_factorization)


__all__ = ["codegen", "core_sources", "load", "GeneratedSolver"]
