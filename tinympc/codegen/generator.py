"""Write a self-contained C99 project for one :class:`tinympc.TinyMPC` solver.

The project holds the C core the Python extension compiles (copied from the
package's ``tinympc/csrc``), a generated data file with every array of the
solver (problem data, constraint sets, the Riccati cache of each rho of the
ladder, settings, a statically sized workspace), a small public interface
(``tinympc_solver.h``), an example closed-loop ``main.c``, the platform layer
for a host build and a bare-metal Cortex-M4F build (``platform/``) and a
Makefile. There is no dynamic allocation; the generated code needs only a C99
compiler and ``<math.h>``.
"""

import os
import shutil

import numpy as np
import scipy.sparse as sp

from ..errors import DataError
from ..polish import POLISH_SIGMA_FLOAT
from . import mcu

MARKER = ".tinympc_codegen"
_PKG_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CSRC_DIR = os.path.join(_PKG_DIR, "csrc")


def core_sources():
    """The core's C sources and headers (not the Python extension's glue)."""
    if not os.path.isdir(CSRC_DIR):
        return []
    out = []
    for name in sorted(os.listdir(CSRC_DIR)):
        path = os.path.join(CSRC_DIR, name)
        if not name.endswith((".c", ".h")) or not os.path.isfile(path):
            continue
        with open(path, encoding="utf-8") as fh:
            if "Python.h" in fh.read():
                continue
        out.append(path)
    return out


class _Writer:
    """Formats numbers and arrays as C initialisers for float or double."""

    def __init__(self, use_float):
        self.use_float = use_float

    def lit(self, v):
        v = float(v)
        if np.isnan(v):
            raise DataError("problem", "contains NaN")
        if np.isinf(v):
            return "INFINITY" if v > 0 else "-INFINITY"
        if self.use_float:
            s = repr(float(np.float32(v)))
            return s + "f"
        return repr(v)

    def array(self, name, values, const=True, per_line=6):
        values = np.ravel(np.asarray(values, dtype=np.float64))
        if values.size == 0:
            raise ValueError("empty arrays are not emitted")
        items = [self.lit(v) for v in values]
        lines = [", ".join(items[i:i + per_line]) for i in range(0, len(items), per_line)]
        qual = "const " if const else ""
        body = ",\n    ".join(lines)
        return f"{qual}tiny_float {name}[{values.size}] = {{\n    {body}\n}};\n"


def _config_mk(prob, use_float, time_limit):
    """The core's compile-time options: its number type, the cones' code left out
    (``TINY_NO_CONES``) for a problem without cones (1.4 kB of flash on the Cortex-M4), the
    projection's halfspace steps (``TINY_NO_HALFSPACES``) for one without halfspace rows,
    and the clock's (``TINY_NO_TIME_LIMIT``) when generated without a time limit (its double
    arithmetic: 1.3 kB there)."""
    rows = prob.x_sets.num_halfspaces or prob.u_sets.num_halfspaces
    defines = (["-DTINY_USE_FLOAT"] if use_float else []) + \
        ([] if prob.x_cones or prob.u_cones else ["-DTINY_NO_CONES"]) + \
        ([] if rows else ["-DTINY_NO_HALFSPACES"]) + \
        ([] if time_limit else ["-DTINY_NO_TIME_LIMIT"])
    return ("# Written by tinympc codegen: the core's number type, the kinds of sets it "
            "needs and whether it is timed.\nDEFINES = " + " ".join(defines) + "\n")


def _int_array(name, values):
    values = [int(v) for v in np.ravel(values)]
    return f"static const int {name}[{len(values)}] = {{ {', '.join(map(str, values))} }};\n"


def _cones_source(w, cones, side):
    """The C arrays of a side's cones (tiny_cones) and its initialiser, or ``{0}`` without."""
    if not cones:
        return [], "{ 0 }"
    from ..engine.c_engine import _cones_arrays
    index, offset, coef = _cones_arrays(cones)
    out = [_int_array(f"{side}_cone_index", index), _int_array(f"{side}_cone_offset", offset),
           "static " + w.array(f"{side}_cone_coef", coef)]
    init = (f"{{ .stages = {cones.stages}, .dim = {cones.dim}, .num_cones = {cones.num_cones}, "
            f".index = {side}_cone_index,\n                 .offset = {side}_cone_offset, "
            f".coef = {side}_cone_coef }}")
    return out, init


def _int(name, value, minimum):
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise DataError(name, f"must be an integer, got {type(value).__name__}")
    if value < minimum:
        raise DataError(name, f"must be at least {minimum}, got {value}")
    return int(value)


def _prepare_folder(folder, force):
    if not isinstance(folder, (str, os.PathLike)):
        raise DataError("folder", f"must be a path, got {type(folder).__name__}")
    folder = os.fspath(folder)
    if not folder:
        raise DataError("folder", "must be a folder's path, got ''")
    if os.path.exists(folder) and not os.path.isdir(folder):
        raise DataError("folder", f"{folder!r} exists and is not a folder")
    if os.path.isdir(folder) and os.listdir(folder) and not force \
            and not os.path.exists(os.path.join(folder, MARKER)):
        raise DataError("folder", f"{folder!r} is not empty and was not written by codegen; "
                                  "pass force=True to write into it anyway")
    os.makedirs(folder, exist_ok=True)
    return folder


def generate(solver, folder, use_float=True, x0=None, steps=20, constant_sets=False,
             force=False, verbose=False, polish=None, param_map=None, keep_factorization=True):
    """Write the C project of ``solver`` into ``folder``; see :meth:`tinympc.TinyMPC.codegen`.

    ``param_map`` (a :class:`tinympc.structure.datamap.AffineMap`) adds
    ``tinympc_set_params`` (tinympc_params.h): the solver's data as an affine function of a
    parameter vector (:func:`tinympc.cvxpy_plugin.generate_code`)."""
    solver._require_setup()
    if solver._scaling is not None and (solver.problem.time_varying or param_map is not None):
        from ..errors import SettingsError
        what = ("a time-varying problem (tinympc_set_linearization takes the stated model)"
                if solver.problem.time_varying else "CVXPY's parameter map")
        raise SettingsError("scaling", f"generated code for {what} runs the problem as "
                                       f"stated: set scaling='none', got "
                                       f"{solver.settings.scaling!r}")
    if solver.problem.time_varying and solver.problem.Qf_is_lqr:
        raise DataError("Qf", "a time-varying problem made with Qf=None (the LQR cost-to-go of "
                              "its last stage, which update(A=..., B=...) recomputes) cannot be "
                              "generated: tinympc_set_linearization keeps the generated Qf, so "
                              "a new linearization would pair another Qf's caches with it; give "
                              "the problem its Qf explicitly (e.g. Qf=problem.Qf)")
    if param_map is not None and constant_sets:
        raise DataError("constant_sets", "a parameter map writes the sets: generate it with "
                                         "constant_sets=False")
    if polish is not None and not isinstance(polish, (bool, np.bool_)):
        raise DataError("polish", f"must be True, False or None, got {polish!r}")
    if polish is None:
        polish = bool(solver.settings.polishing) and _has_core()
    if polish and not _has_core():
        raise DataError("polish", "generating the polish needs the compiled C core "
                                  "(tinympc._core): it describes the polishing arrays")
    if not isinstance(use_float, (bool, np.bool_)):
        raise DataError("use_float", f"must be True or False, got {use_float!r}")
    if not isinstance(keep_factorization, (bool, np.bool_)):
        raise DataError("keep_factorization",
                        f"must be True or False, got {keep_factorization!r}")
    if not isinstance(constant_sets, (bool, np.bool_)):
        raise DataError("constant_sets", f"must be True or False, got {constant_sets!r}")
    steps = _int("steps", steps, 1)
    prob = solver.problem
    x0 = np.zeros(prob.n) if x0 is None else prob.check_x0(x0)   # the stated units
    sources = core_sources()
    if not any(p.endswith(".c") for p in sources):
        raise DataError("solver", f"the C core sources are missing from {CSRC_DIR}: this "
                                  "installation of tinympc cannot generate code")
    folder = _prepare_folder(folder, force)
    w = _Writer(bool(use_float))

    src_dir = os.path.join(folder, "src")
    os.makedirs(src_dir, exist_ok=True)
    for path in sources:
        shutil.copy(path, os.path.join(src_dir, os.path.basename(path)))
    mcu.copy_platform(folder)
    tdir = mcu.templates_dir()
    for name in ("tinympc_solver.h", "tinympc_solver.c"):
        shutil.copy(os.path.join(tdir, name), os.path.join(folder, name))
    # setup.py, pyproject.toml, tinympcgen.c, tinympcgen_api.py: `pip install <folder>` (or
    # `python setup.py build_ext --inplace` in it) gives `import tinympcgen`.
    shutil.copytree(os.path.join(tdir, "python"), folder, dirs_exist_ok=True)
    with open(os.path.join(tdir, "main.c"), encoding="utf-8") as fh:
        main = fh.read()
    main = main.replace("@STEPS@", str(steps)).replace("@X0@", ", ".join(w.lit(v) for v in x0))
    files = {"main.c": main,
             "tinympc_data.h": _data_header(solver, w, constant_sets, param_map is not None),
             "tinympc_data.c": _data_source(solver, w, constant_sets, bool(polish),
                                            bool(keep_factorization)),
             "config.mk": _config_mk(solver._p, use_float, _flags(solver)["time_limit"]),
             **_params_files(solver, w, param_map),
             MARKER: "written by tinympc.codegen; safe to overwrite\n"}
    for name in _OPTIONAL_FILES - set(files):      # a previous generation's, not this one's
        path = os.path.join(folder, name)
        if os.path.exists(path):
            os.remove(path)
    for name, text in files.items():
        with open(os.path.join(folder, name), "w", encoding="utf-8") as fh:
            fh.write(text)
    if verbose:
        print(f"tinympc codegen: wrote {folder} (n={prob.n}, m={prob.m}, N={prob.N}, "
              f"{'float' if use_float else 'double'}, {len(solver.caches)} cached rho)")
    return folder


def _has_core():
    try:
        from .. import _core  # noqa: F401
    except ImportError:
        return False
    return True


def _flags(solver):
    prob, st = solver._p, solver.settings
    return dict(px=prob.x_sets.num_halfspaces, pu=prob.u_sets.num_halfspaces,
                has_linear=bool(np.any(prob.q != 0.0) or np.any(prob.r != 0.0)),
                time_limit=st.time_limit > 0)


def _data_header(solver, w, constant_sets, has_params=False):
    # the data are those of the problem the engine runs (solver._p): the stated one, or with
    # Settings.scaling the scaled one (tinympc_scale_x, tinympc_scale_u map the units)
    prob, st = solver._p, solver.settings
    fl = _flags(solver)
    c = "const " if constant_sets else ""
    lines = [
        "/* Generated by tinympc codegen: dimensions, settings and the solver's data. */",
        "#ifndef TINYMPC_DATA_H", "#define TINYMPC_DATA_H", "",
        '#include "tinympc_core.h"', "",
        f"#define TINYMPC_NX {prob.n}",
        f"#define TINYMPC_NU {prob.m}",
        f"#define TINYMPC_N {prob.N}            /* knot points: x_1..x_N, u_1..u_(N-1) */",
        f"#define TINYMPC_PX {fl['px']}           /* halfspace rows per state stage */",
        f"#define TINYMPC_PU {fl['pu']}           /* halfspace rows per input stage */",
        f"#define TINYMPC_NUM_RHO {len(solver.caches)}",
        f"#define TINYMPC_RHO_HOME {solver._rho_home}     /* ladder index of the initial rho */",
        f"#define TINYMPC_USE_FLOAT {int(w.use_float)}",
        f"#define TINYMPC_CONSTANT_SETS {int(constant_sets)}",
        f"#define TINYMPC_HAS_LINEAR_COST {int(fl['has_linear'])}",
        f"#define TINYMPC_TIME_LIMIT {int(fl['time_limit'])}",
        f"#define TINYMPC_WARM_START {int(st.warm_start)}",
        f"#define TINYMPC_SHIFT_WARM_START {int(st.shift_warm_start)}",
        f"#define TINYMPC_TIME_VARYING {int(prob.time_varying)}  /* A_k, B_k, f_k, caches per stage */",
        f"#define TINYMPC_HAS_PARAMS {int(has_params)}    /* tinympc_set_params (tinympc_params.h) */",
        f"#define TINYMPC_SCALED {int(solver._scaling is not None)}        /* x^ = S x, u^ = T u "
        "(Settings.scaling) */",
        "/* Slack of the 'halfspace meets the box' check of the setters. */",
        f"#define TINYMPC_SET_TOL ((tiny_float){'1e-6' if w.use_float else '1e-12'})",
        "/* The longest halfspace row (max(n, m)): the setters' check works on a unit copy. */",
        f"#define TINYMPC_ROW_MAX {max(prob.n, prob.m)}",
        "",
        "#if TINYMPC_USE_FLOAT && !defined(TINY_USE_FLOAT)",
        '#error "generated for float: compile every file with -DTINY_USE_FLOAT (see config.mk)"',
        "#endif",
        "#if !TINYMPC_USE_FLOAT && defined(TINY_USE_FLOAT)",
        '#error "generated for double: compile without -DTINY_USE_FLOAT"',
        "#endif", "",
        "extern const tiny_data tinympc_data;",
        "extern tiny_workspace tinympc_ws;",
        "extern tiny_settings tinympc_settings_data;",
        f"extern {c}tiny_float tinympc_x_lower[], tinympc_x_upper[];",
        f"extern {c}tiny_float tinympc_u_lower[], tinympc_u_upper[];",
    ]
    if fl["px"]:
        lines.append(f"extern {c}tiny_float tinympc_x_G[], tinympc_x_h[];")
    if fl["pu"]:
        lines.append(f"extern {c}tiny_float tinympc_u_G[], tinympc_u_h[];")
    if fl["has_linear"]:
        lines.append("extern const tiny_float tinympc_q_lin[], tinympc_r_lin[];")
    if solver._scaling is not None:
        lines.append("extern const tiny_float tinympc_scale_x[], tinympc_scale_u[], "
                     "tinympc_unscale_x[], tinympc_unscale_u[];")
        lines.append(f"extern {c}tiny_float tinympc_u_stated_lower[], tinympc_u_stated_upper[];")
    if prob.time_varying:
        lines += ["/* The per-stage dynamics and the caches of every rho "
                  "(tinympc_set_linearization). */",
                  "extern tiny_float tinympc_model_A[], tinympc_model_B[], tinympc_model_f[];",
                  "extern tiny_float tinympc_cache_K[], tinympc_cache_C1[], tinympc_cache_Pf[];"]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def _data_source(solver, w, constant_sets, polish, keep_factorization=True):
    prob, st, ws, pol = solver._p, solver.settings, solver.workspace, solver.polisher
    fl = _flags(solver)
    n, m, N = prob.n, prob.m, prob.N
    px, pu = fl["px"], fl["pu"]
    mutable = not constant_sets
    out = ["/* Generated by tinympc codegen: the solver's data (see tinympc_data.h). */",
           "#include <math.h>", "#include <stddef.h>", "",
           '#include "tinympc_solver.h"', "",
           f"/* Problem: {prob!r}; {'float' if w.use_float else 'double'}. */", ""]
    # Time-varying: A, B, f, Q, R hold one entry per stage (tiny_model.S = N-1); A, B, f and
    # the caches are then in RAM for tinympc_set_linearization.
    model = dict(prob.model_arrays(), Qf=prob.Qf)
    tv = prob.time_varying
    for name in ("A", "B", "f", "Q", "Qf", "R"):
        if tv and name in ("A", "B", "f"):
            out.append(w.array(f"tinympc_model_{name}", model[name], const=False))
        else:
            out.append("static " + w.array(f"model_{name}", model[name]))
    dyn = {name: f"tinympc_model_{name}" if tv else f"model_{name}" for name in ("A", "B", "f")}
    xs, us = prob.x_sets, prob.u_sets
    out.append("/* Constraint sets (tinympc/sets.py); updated by the tinympc_set_* functions. */")
    out.append(w.array("tinympc_x_lower", xs.lower, const=not mutable))
    out.append(w.array("tinympc_x_upper", xs.upper, const=not mutable))
    out.append(w.array("tinympc_u_lower", us.lower, const=not mutable))
    out.append(w.array("tinympc_u_upper", us.upper, const=not mutable))
    if px:
        out.append(w.array("tinympc_x_G", xs.G, const=not mutable))
        out.append(w.array("tinympc_x_h", xs.h, const=not mutable))
    if pu:
        out.append(w.array("tinympc_u_G", us.G, const=not mutable))
        out.append(w.array("tinympc_u_h", us.h, const=not mutable))
    cone_inits = []
    for cones, side in ((prob.x_cones, "x"), (prob.u_cones, "u")):
        arrays, init = _cones_source(w, cones, side)
        if arrays:
            out.append(f"/* Second-order cones on {side} (tinympc/sets.py ConeSets). */")
        out.extend(arrays)
        cone_inits.append(init)
    sc = solver._scaling
    if sc is not None:
        out.append("/* Settings.scaling (tinympc/scaling.py): the data above and below are the "
                   "problem in\n * x^ = S x, u^ = T u; S, T and their inverses. */")
        for name, v in (("scale_x", sc.s_x), ("scale_u", sc.s_u), ("unscale_x", 1.0 / sc.s_x),
                        ("unscale_u", 1.0 / sc.s_u)):
            out.append(w.array(f"tinympc_{name}", v))
        out.append("/* The stated input box, which the output is clipped to. */")
        for name, v in (("lower", solver.problem.u_sets.lower),
                        ("upper", solver.problem.u_sets.upper)):
            out.append(w.array(f"tinympc_u_stated_{name}", v, const=not mutable))
    if fl["has_linear"]:
        out.append("/* The stated linear cost q_k, r_k (references are folded in on top). */")
        out.append(w.array("tinympc_q_lin", prob.q))
        out.append(w.array("tinympc_r_lin", prob.r))
    out.append("/* Riccati caches (tinympc/cache.py), one per rho of the ladder: the exact\n"
               " * finite-horizon tail, entry j at stage k_conv + j. */")
    from ..engine.c_engine import CACHE_FIELDS      # TINY_CACHE_ARRAYS, in the core's order

    cache_inits = []
    if tv:
        # Every stage of every rho (k_conv = 0), one rho after the other.
        for name in CACHE_FIELDS:
            out.append(w.array(f"tinympc_cache_{name}",
                               np.concatenate([getattr(c, name) for c in solver.caches]),
                               const=False))
    for i, cache in enumerate(solver.caches):
        ptrs = []
        for name in CACHE_FIELDS:
            if tv:
                entry = getattr(cache, name)[0].size
                ptrs.append(f".{name} = tinympc_cache_{name} + {i * (N - 1) * entry}")
            else:
                out.append("static " + w.array(f"cache{i}_{name}", getattr(cache, name)))
                ptrs.append(f".{name} = cache{i}_{name}")
        cache_inits.append(f"    {{ .rho = {w.lit(cache.rho)}, .k_conv = {cache.k_conv}, "
                           f".length = {cache.length},\n      {', '.join(ptrs)} }}")
    out.append(f"static const tiny_cache caches[{len(solver.caches)}] = {{\n"
               + ",\n".join(cache_inits) + "\n};\n")
    out.append(f"""const tiny_data tinympc_data = {{
    .model = {{ .n = {n}, .m = {m}, .N = {N}, .S = {N - 1 if prob.time_varying else 1},
               .A = {dyn['A']}, .B = {dyn['B']}, .f = {dyn['f']},
               .Q = model_Q, .Qf = model_Qf, .R = model_R }},
    .x_sets = {{ .stages = {N}, .dim = {n}, .num_halfspaces = {px},
                .lower = tinympc_x_lower, .upper = tinympc_x_upper,
                .G = {'tinympc_x_G' if px else 'NULL'}, .h = {'tinympc_x_h' if px else 'NULL'} }},
    .u_sets = {{ .stages = {N - 1}, .dim = {m}, .num_halfspaces = {pu},
                .lower = tinympc_u_lower, .upper = tinympc_u_upper,
                .G = {'tinympc_u_G' if pu else 'NULL'}, .h = {'tinympc_u_h' if pu else 'NULL'} }},
    .x_cones = {cone_inits[0]},
    .u_cones = {cone_inits[1]},
    .caches = caches,
    .num_caches = {len(solver.caches)},
    .input_rho_ratio = {w.lit(solver.caches[0].rho_u / solver.caches[0].rho)}
}};
""")
    out.append("/* Settings (tinympc/settings.py). */")
    clock = "tinympc_clock" if fl["time_limit"] else "NULL"
    # The core's check_infeasibility is the interval (0: off), as the extension passes it.
    infeas = int(getattr(st, "infeasibility_check_interval", 1)) if st.check_infeasibility else 0
    out.append(f"""tiny_settings tinympc_settings_data = {{
    .abs_pri_tol = {w.lit(st.abs_pri_tol)}, .abs_dua_tol = {w.lit(st.abs_dua_tol)},
    .rel_pri_tol = {w.lit(st.rel_pri_tol)}, .rel_dua_tol = {w.lit(st.rel_dua_tol)},
    .max_iter = {st.max_iter}, .check_termination = {st.check_termination},
    .adaptive_rho = {int(st.adaptive_rho)}, .adaptive_rho_interval = {st.adaptive_rho_interval},
    .adaptive_rho_tolerance = {w.lit(st.adaptive_rho_tolerance)},
    .check_infeasibility = {infeas},
    .eps_primal_infeasible = {w.lit(st.eps_primal_infeasible)},
    .time_limit = {repr(float(st.time_limit))}, .clock = {clock}, .clock_ctx = NULL,
    .log = NULL, .log_ctx = NULL,
    .polish_sigma = {w.lit(polish_sigma(pol, w.use_float))}, .polish_delta = {w.lit(pol.delta)},
    .polish_tol = {w.lit(polish_tol(st, w.use_float))},
    .polish_refine_iter = {st.polish_refine_iter}, .polish_repairs = {pol.repairs},
    .polish_stable = {st.polish_stable}
}};
""")
    out.append("/* Workspace (tinympc/workspace.py), statically allocated. The linear cost\n"
               " * q, r starts with the references given to the Python solver. */")
    out.append(w.array("ws_q", ws.q, const=False))
    out.append(w.array("ws_r", ws.r, const=False))
    from .. import _core

    # the arrays and their sizes from the core's own list (TINY_WORKSPACE_ARRAYS): q and r
    # hold data, the others are statically allocated; an empty one (the cones' copy of a
    # problem without cones, the multipliers of no halfspaces) is NULL
    sizes = dict(_core.workspace_layout(n, m, N, px, pu, bool(prob.x_cones), bool(prob.u_cones)))
    for name, size in sizes.items():
        if size and name not in ("q", "r"):
            out.append(f"static tiny_float ws_{name}[{size}];")
    out.append(f"static tiny_float ws_scratch[TINY_SCRATCH_SIZE({n}, {m}, {px}, {pu})];")
    inits = [f".{k} = ws_{k}" if size else f".{k} = NULL" for k, size in sizes.items()]
    fields = ",\n    ".join(", ".join(inits[i:i + 5]) for i in range(0, len(inits), 5))
    pw = "NULL"
    if polish:
        out.append(_polish_workspace(prob, px, pu, keep_factorization))
        pw = "&ws_polish"
    out.append(f"\ntiny_workspace tinympc_ws = {{\n    {fields},\n"
               f"    .scratch = ws_scratch, .rho_index = TINYMPC_RHO_HOME, .polish = {pw}\n}};\n")
    return "\n".join(out)


#: float32 cannot verify a KKT point to the double default of polish_tol (1e-9): its
#: rounding alone is ~1e-7 relative, times the penalty in the multipliers.
POLISH_TOL_FLOAT = 1e-4


def polish_sigma(polisher, use_float):
    """The polish's penalty generated code uses: the solver's in double, relative to the
    same cost scale :data:`tinympc.polish.POLISH_SIGMA_FLOAT` in single precision (whose
    rounding the penalty multiplies into the multipliers)."""
    return polisher.scale * POLISH_SIGMA_FLOAT if use_float else polisher.sigma


def polish_tol(settings, use_float):
    """The verification tolerance generated code uses: ``polish_tol``, at least
    :data:`POLISH_TOL_FLOAT` in single precision."""
    return max(settings.polish_tol, POLISH_TOL_FLOAT) if use_float else settings.polish_tol


#: The polishing arrays only a problem with cones uses (NULL in generated code without any:
#: config.mk builds it with -DTINY_NO_CONES).
_CONE_POLISH_ARRAYS = ("cone_x", "cone_u", "lin_x", "lin_u")


def _polish_workspace(prob, px, pu, keep_factorization=True):
    """Static arrays of the polish and their struct, from the core's own description of
    them (``tinympc._core.polish_layout``: ``TINY_POLISH_ARRAYS`` of tinympc_core.h).

    ``keep_factorization``: keep the cost-to-go P of every stage (packed, N n(n+1)/2
    numbers), in single precision too, so that a changed active set refactors only the
    stages up to the last change and one moved a stage earlier moves the factorisation;
    ``False`` (``.P = NULL``): every change refactors all stages. Without cones the cones'
    arrays are left out (:data:`_CONE_POLISH_ARRAYS`). The mask views are set by
    ``tiny_polish_bind_masks`` at the first solve."""
    from .. import _core

    layout = _core.polish_layout(prob.n, prob.m, prob.N, px, pu)
    cones = bool(prob.x_cones or prob.u_cones)
    out = ["/* Polishing arrays (TINY_POLISH_ARRAYS of tinympc_core.h). */"]
    fields = []
    for name, count, ctype in layout:
        left_out = (name in _CONE_POLISH_ARRAYS and not cones) or \
            (name == "P" and not keep_factorization)
        if left_out:
            fields.append(f".{name} = NULL")
            continue
        out.append(f"static {ctype} pw_{name}[{max(1, count)}];")
        fields.append(f".{name} = pw_{name}")
    rows = ",\n    ".join(", ".join(fields[i:i + 6]) for i in range(0, len(fields), 6))
    out.append(f"static tiny_polish_workspace ws_polish = {{\n    {rows},\n"
               f"    .active_len = 0, .factor_valid = 0\n}};")
    return "\n".join(out)


#: The setters ``tinympc_set_params`` calls, per group of blocks of the MPC data
#: (:data:`tinympc.structure.datamap.BLOCKS`), in this order (bounds before the halfspaces
#: they are checked against).
_PARAM_WRITES = (
    (("x0",), "ret = tinympc_set_x0(OUT(x0));"),
    (("q",), "copy_into(tinympc_ws.q, OUT(q), TINYMPC_N * TINYMPC_NX);"),
    (("r",), "copy_into(tinympc_ws.r, OUT(r), (TINYMPC_N - 1) * TINYMPC_NU);"),
    (("x_min", "x_max"), "ret = tinympc_set_x_bounds(OUT(x_min), OUT(x_max), 1);"),
    (("u_min", "u_max"), "ret = tinympc_set_u_bounds(OUT(u_min), OUT(u_max), 1);"),
    (("x_h",), "ret = tinympc_set_x_halfspaces(tinympc_x_G, OUT(x_h), 1);"),
    (("u_h",), "ret = tinympc_set_u_halfspaces(tinympc_u_G, OUT(u_h), 1);"),
)


def _c_name(name):
    """A C identifier of a parameter's name."""
    out = "".join(c if c.isalnum() or c == "_" else "_" for c in str(name))
    return out if out and not out[0].isdigit() else "_" + out


#: Files only some generations write (the Makefile and setup.py compile every
#: tinympc_*.c of the folder): removed when the folder is generated again without them.
_OPTIONAL_FILES = frozenset({"tinympc_params.h", "tinympc_params.c"})


def _params_files(solver, w, amap):
    """tinympc_params.h and .c: ``tinympc_set_params(p)`` computes the live blocks of the
    MPC data as ``offset + M p`` (M in CSR) and hands them to the setters."""
    if amap is None:
        return {}
    if amap.live("f"):
        raise DataError("param_map", "the dynamics' offset f cannot depend on the parameters")
    groups = [(names, code) for names, code in _PARAM_WRITES
              if any(amap.live(k) for k in names)]
    rows = np.concatenate([np.arange(amap.blocks[k].start, amap.blocks[k].stop)
                           for names, _ in groups for k in names] or [np.zeros(0, int)])
    # the halfspace right-hand sides of the unit rows the core holds (StageSets.row_norm):
    # the setters are handed the unit rows tinympc_x_G, tinympc_u_G with them
    unit = np.ones(amap.M.shape[0])
    for k, sets in (("x_h", solver.problem.x_sets), ("u_h", solver.problem.u_sets)):
        unit[amap.blocks[k]] = 1.0 / sets.row_norm.ravel()
    sub = (sp.diags(unit[rows]) @ amap.M[rows]).tocsr() if len(rows) else amap.M[:0]
    offset = amap.offset[rows] * unit[rows]
    starts, pos = {}, 0
    for names, _ in groups:
        for k in names:
            starts[k] = pos
            pos += amap.blocks[k].stop - amap.blocks[k].start
    num = amap.M.shape[1]
    layout = [f"#define TINYMPC_PARAM_{_c_name(name)} {col}  /* {name}: {size} entries, "
              f"column-major, shape {tuple(shape)} */"
              for name, col, size, shape in getattr(amap, "parameters", ())]
    header = "\n".join([
        "/* Generated by tinympc codegen: the solver's data as an affine function of a",
        " * parameter vector (tinympc.cvxpy_plugin.generate_code; docs/codegen.md). */",
        "#ifndef TINYMPC_PARAMS_H", "#define TINYMPC_PARAMS_H", "",
        '#include "tinympc_solver.h"', "",
        f"#define TINYMPC_NUM_PARAMS {num}",
        "/* Where each parameter starts in the vector (the generator's names). */",
        *layout, "",
        "/* x0, linear costs, bounds and halfspace right-hand sides of the parameters p",
        " * (TINYMPC_NUM_PARAMS numbers, in the order of the generator's parameter vector):",
        " * offset + M p, checked by the setters of tinympc_solver.h. Returns TINY_OK, or",
        " * TINYMPC_ERROR_DATA (a NaN or infinite parameter, crossed bounds: the solver's",
        " * data may then be partly updated, the next solve is infeasible or refused). */",
        "int tinympc_set_params(const tiny_float *params);", "", "#endif", ""])
    ptr = np.asarray(sub.indptr, dtype=np.int64)
    src = ["/* Generated by tinympc codegen: tinympc_set_params (see tinympc_params.h). */",
           "#include <math.h>", "", '#include "tinympc_params.h"', "",
           f"#define NUM_OUT {max(1, len(rows))}",
           _int_array("map_ptr", ptr),
           _int_array("map_col", sub.indices if sub.nnz else [0]),
           "static " + w.array("map_val", sub.data if sub.nnz else [0.0]),
           "static " + w.array("map_offset", offset if len(rows) else [0.0]),
           "static tiny_float out[NUM_OUT];", "",
           "#define OUT(block) (out + OUT_##block)"]
    src += [f"#define OUT_{k} {v}" for k, v in starts.items()]
    src += ["", "static void copy_into(tiny_float *dst, const tiny_float *src, int count)",
            "{", "    int i;", "    for (i = 0; i < count; ++i) {", "        dst[i] = src[i];",
            "    }", "}", "",
            "int tinympc_set_params(const tiny_float *params)", "{",
            "    int i, k, ret = TINY_OK;",
            "    for (i = 0; i < TINYMPC_NUM_PARAMS; ++i) {",
            "        if (!isfinite(params[i])) {", "            return TINYMPC_ERROR_DATA;",
            "        }", "    }",
            f"    for (i = 0; i < {len(rows)}; ++i) {{",
            "        tiny_float s = map_offset[i];",
            "        for (k = map_ptr[i]; k < map_ptr[i + 1]; ++k) {",
            "            s += map_val[k] * params[map_col[k]];", "        }",
            "        out[i] = s;", "    }"]
    for names, code in groups:
        src.append(f"    {code}")
        if code.startswith("ret"):
            src += ["    if (ret != TINY_OK) {", "        return ret;", "    }"]
    src += ["    (void)copy_into;", "    return ret;", "}", ""]
    return {"tinympc_params.h": header, "tinympc_params.c": "\n".join(src)}
