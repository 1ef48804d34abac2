"""Helpers for the standalone C driver (tests/c/driver.c): dump a solver's problem, read results."""

import os
import shutil
import subprocess

import numpy as np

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
    parts = [[prob.n, prob.m, prob.N, xs.num_halfspaces, us.num_halfspaces, len(solver.caches),
              st.abs_pri_tol, st.abs_dua_tol, st.rel_pri_tol, st.rel_dua_tol, st.max_iter,
              st.check_termination, st.adaptive_rho, st.adaptive_rho_interval,
              st.adaptive_rho_tolerance,
              st.infeasibility_check_interval if st.check_infeasibility else 0,
              st.eps_primal_infeasible,
              st.time_limit],
             prob.A, prob.B, prob.f, prob.Q, prob.Qf, prob.R,
             xs.lower, xs.upper, xs.G, xs.h, us.lower, us.upper, us.G, us.h]
    for c in solver.caches:
        parts += [[c.rho, c.k_conv], c.K, c.C1, c.Pf]
    parts += [getattr(ws, name) for name in WS_FIELDS]
    parts += [[ws.rho_index]]
    pol = solver.polisher
    parts += [[int(st.polishing), pol.sigma, pol.delta, st.polish_tol, st.polish_refine_iter,
               pol.repairs, st.polish_stable]]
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
