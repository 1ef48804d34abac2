"""Registration of tinympc with CVXPY and qpsolvers, without importing either package.

CVXPY and qpsolvers have no plugin mechanism, so tinympc adds itself to their solver tables
in place. Importing them costs most of a second, so nothing here ever does:
:func:`when_imported` runs a registration at once if the package is already imported,
otherwise a finder on ``sys.meta_path`` waits for the package's import, lets it finish,
registers, and removes itself. Nothing happens when the package is not installed.

This is a top-level module of the distribution (not part of the ``tinympc`` package) so that
``tinympc-autoregister.pth``, which the installation puts into site-packages, can call
:func:`at_start` at every interpreter start without importing tinympc: it only places the
two finders (a few microseconds). ``import cvxpy`` or ``import qpsolvers`` then imports
tinympc, which registers, so ``solver="TINYMPC"`` works without ``import tinympc``.
Set the environment variable ``TINYMPC_AUTOREGISTER=0`` to switch that off.
"""

import os
import sys

#: The packages tinympc registers with; ``tinympc.INTEGRATIONS`` maps each to its registration.
PACKAGES = ("cvxpy", "qpsolvers")


def _call_quietly(name, register):
    try:
        register()
    except Exception as exc:  # never break the user's import of the other package
        import warnings
        warnings.warn(f"tinympc: could not register with {name}: {exc!r}", RuntimeWarning,
                      stacklevel=3)


class _ImportHook:
    """Meta-path finder that calls ``register`` once ``import <name>`` has completed.

    It finds the package's spec through the other finders and wraps only that spec's
    loader's ``exec_module`` (the loader object is private to this import), so the
    package is imported exactly as without the hook.
    """

    def __init__(self, name, register):
        self.name = name
        self.register = register

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.name:
            return None
        spec = None
        for finder in list(sys.meta_path):
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(fullname, path, target)
            if spec is not None:
                break
        remove_hook(self.name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_register(module):
            exec_module(module)
            _call_quietly(self.name, self.register)

        spec.loader.exec_module = exec_and_register
        return spec


def remove_hook(name):
    """Remove the pending hook for package ``name`` (if any)."""
    sys.meta_path[:] = [f for f in sys.meta_path
                        if not (isinstance(f, _ImportHook) and f.name == name)]


def has_hook(name):
    return any(isinstance(f, _ImportHook) and f.name == name for f in sys.meta_path)


def when_imported(name, register):
    """Call ``register()`` now if package ``name`` is imported, else right after its import.

    Returns
    -------
    str
        ``"registered"``, ``"deferred"`` or ``"unavailable"`` (not installed).
    """
    if name in sys.modules:
        _call_quietly(name, register)
        return "registered"
    if has_hook(name):
        return "deferred"
    import importlib.util
    if importlib.util.find_spec(name) is None:
        return "unavailable"
    sys.meta_path.insert(0, _ImportHook(name, register))
    return "deferred"


def _register_tinympc(name):
    """What the interpreter-start hook runs after ``import <name>``: import tinympc, whose
    ``__init__`` registers with every imported package; if tinympc was imported already
    (its own hook then deferred to this one), run its registration for ``name``."""
    def register():
        tinympc = sys.modules.get("tinympc")
        if tinympc is None:
            import tinympc  # noqa: F401  (registers)
            return
        integrations = getattr(tinympc, "INTEGRATIONS", None)
        if integrations is not None:       # None: tinympc is being imported; it registers
            integrations[name]()
    return register


def at_start():
    """Called by ``tinympc-autoregister.pth`` at interpreter start: wait for CVXPY and
    qpsolvers without looking for them (no file system access) and without importing
    tinympc. ``TINYMPC_AUTOREGISTER=0`` switches it off."""
    if os.environ.get("TINYMPC_AUTOREGISTER", "1").strip() in ("0", "false", "no", "off"):
        return
    for name in PACKAGES:
        if name not in sys.modules and not has_hook(name):
            sys.meta_path.insert(0, _ImportHook(name, _register_tinympc(name)))
