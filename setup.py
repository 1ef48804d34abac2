"""Build of the compiled C core ``tinympc._core`` (metadata lives in pyproject.toml).

The core (``tinympc/csrc/tinympc_core.c``) is plain C99 and is compiled with
``-std=c99 -O3 -Wall -Wextra -Werror -pedantic``; the CPython binding
(``tinympc/csrc/_coremodule.c``) with the same flags. Environment variables:

``TINYMPC_NATIVE=1``
    add ``-march=native`` (faster on the build machine, not portable).
``TINYMPC_BUILD_C=0``
    skip the extension (the NumPy reference engine is used then).
"""

import os

from setuptools import Extension, setup
from setuptools.command.build_ext import build_ext
from setuptools.command.build_py import build_py

#: Installed into site-packages: at interpreter start it places the finders that register
#: tinympc with CVXPY and qpsolvers when they are imported (``_tinympc_hook.at_start``).
AUTOREGISTER_PTH = "tinympc-autoregister.pth"

GCC_FLAGS = ["-std=c99", "-O3", "-Wall", "-Wextra", "-Werror", "-pedantic"]
MSVC_FLAGS = ["/O2", "/W3"]


class BuildExt(build_ext):
    """Pick the warning and optimisation flags for the compiler at hand."""

    def build_extensions(self):
        if self.compiler.compiler_type == "msvc":
            flags = list(MSVC_FLAGS)
        else:
            flags = list(GCC_FLAGS)
            if os.environ.get("TINYMPC_NATIVE", "0") not in ("", "0"):
                flags.append("-march=native")
        for ext in self.extensions:
            ext.extra_compile_args = flags + list(ext.extra_compile_args or [])
        super().build_extensions()


class BuildPy(build_py):
    """Also put :data:`AUTOREGISTER_PTH` at the top of the installation (site-packages).

    A wheel's root is site-packages; an editable install (which builds nothing into
    ``build_lib``) writes the installation's files straight into its wheel directory,
    ``install.install_lib``.
    """

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            target = self.get_finalized_command("install").install_lib
        else:
            target = self.build_lib
        self.copy_file(AUTOREGISTER_PTH, os.path.join(target, AUTOREGISTER_PTH))


ext_modules = []
if os.environ.get("TINYMPC_BUILD_C", "1") != "0":
    ext_modules.append(Extension(
        "tinympc._core",
        sources=["tinympc/csrc/tinympc_core.c", "tinympc/csrc/_coremodule.c"],
        include_dirs=["tinympc/csrc"],
        depends=["tinympc/csrc/tinympc_core.h"],
    ))

setup(ext_modules=ext_modules, cmdclass={"build_ext": BuildExt, "build_py": BuildPy})
