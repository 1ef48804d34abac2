"""Helpers for the standalone C driver (tests/c/driver.c): dump a solver's problem, read results."""

import os
import shutil
import subprocess

import numpy as np

from tinympc import _core
from tinympc.engine import c_engine

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CSRC = os.path.join(ROOT, "tinympc", "csrc")
DRIVER = os.path.join(ROOT, "tests", "c", "driver.c")
WS_FIELDS = c_engine._WS_FIELDS


def compiler():
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def build(out, flags=()):
    """Compile the driver with the core; returns (ok, compiler output)."""
    cc = compiler()
    cmd = [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", *flags, "-I", CSRC,
           DRIVER, os.path.join(CSRC, "tinympc_core.c"), "-lm", "-o", out]
    res = subprocess.run(cmd, capture_output=True, text=True)
    return res.returncode == 0, res.stderr


def dump(solver, x0, path):
    """Write the solver's problem, caches, settings and a ready workspace (x0 set) to ``path``."""
    prob, st, ws = solver.problem, solver.settings, solver.workspace
    ws.x0[...] = x0
    xs, us = prob.x_sets, prob.u_sets
    px, pu = xs.num_halfspaces, us.num_halfspaces
    pol = solver.polisher if st.polishing else None
    # the settings, the model and the sets by name, in the order of the core's X-macro lists
    settings = c_engine.core_settings(st, pol)
    model = c_engine._model_arrays(prob)
    x_sets = c_engine._sets_arrays("x", xs, prob.N, prob.n, px)
    u_sets = c_engine._sets_arrays("u", us, prob.N - 1, prob.m, pu)
    parts = [[prob.n, prob.m, prob.N, px, pu, len(solver.caches)],
             [settings[name] for name in c_engine.CORE_SETTINGS]]
    parts += [model[name] for name in _core.model_fields()]
    parts += [sets[name] for sets in (x_sets, u_sets) for name in _core.sets_fields()]
    for c in solver.caches:
        parts += [[c.rho, c.k_conv]] + [getattr(c, name) for name in c_engine.CACHE_FIELDS]
    parts += [getattr(ws, name) for name in WS_FIELDS]
    parts += [[ws.rho_index], [int(st.polishing)]]
    data = np.concatenate([np.ravel(np.asarray(p, dtype=np.float64)) for p in parts])
    data.astype("<f8").tofile(path)


def read_result(solver, path):
    """(rc, status, iterations, r_pri, r_dua, rho_index, switches, polished) and the
    workspace arrays."""
    raw = np.fromfile(path, dtype="<f8")
    head, pos = raw[:8], 8
    arrays = {}
    for name in WS_FIELDS:
        shape = getattr(solver.workspace, name).shape
        size = int(np.prod(shape))
        arrays[name] = raw[pos:pos + size].reshape(shape)
        pos += size
    assert pos == raw.size
    return head, arrays
