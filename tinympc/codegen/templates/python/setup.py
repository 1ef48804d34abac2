"""Build the generated solver as the Python module ``tinympcgen`` (written by tinympc codegen).

    pip install .                        # or: python setup.py build_ext --inplace
    python -c "import tinympcgen; print(tinympcgen.solve()['controls'])"

It compiles the same C sources as ``make shared`` (the solver, its data, the C core and the
host clock) with the precision chosen at generation (config.mk), plus the binding
tinympcgen.c; the extension module is ``tinympcgen`` and its Python side ``tinympcgen_api``.
"""

import glob
import os
import re

from setuptools import Extension, setup

HERE = os.path.dirname(os.path.abspath(__file__))


def _rel(paths):
    return sorted(os.path.relpath(p, HERE).replace(os.sep, "/") for p in paths)


def _macros():
    with open(os.path.join(HERE, "config.mk"), encoding="utf-8") as fh:
        return [(name, None) for name in re.findall(r"-D(\w+)", fh.read())]


sources = (["tinympcgen.c"]
           + _rel(glob.glob(os.path.join(HERE, "tinympc_*.c")))
           + _rel(glob.glob(os.path.join(HERE, "src", "*.c")))
           + ["platform/platform_common.c", "platform/platform_host.c", "platform/clock_host.c"])

setup(
    name="tinympcgen",
    version="0.1.0",
    description="A tinympc generated MPC solver",
    py_modules=["tinympcgen_api"],
    install_requires=["numpy"],
    ext_modules=[Extension("tinympcgen", sources=sources,
                           include_dirs=[".", "src", "platform"], define_macros=_macros(),
                           libraries=["m"])],
    zip_safe=False,
)
