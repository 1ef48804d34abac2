/* CPython binding of a tinympc generated solver (tinympc_solver.h): the module tinympcgen.
 *
 * Written by tinympc codegen. This file holds the C functions (named _c_*); at import it
 * runs tinympcgen_api.install(module), which adds the public functions (set_x0, solve,
 * ...) written in Python. Arrays cross as C-contiguous buffers of tiny_float (row-major,
 * stage-major, as in tinympc_solver.h); tinympcgen_api converts the official tinympc
 * orientation and checks shapes, this file checks the byte counts again so that a wrong
 * call is a Python exception, never a write past an array.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include "tinympc_solver.h"
#if TINYMPC_HAS_PARAMS
#include "tinympc_params.h"
#endif

#define NK (TINYMPC_N - 1)

static int get_floats(PyObject *obj, Py_buffer *view, Py_ssize_t count, const char *name)
{
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) {
        return -1;
    }
    if (view->itemsize != (Py_ssize_t)sizeof(tiny_float) || view->format == NULL
        || view->format[0] != (sizeof(tiny_float) == sizeof(float) ? 'f' : 'd')
        || view->format[1] != '\0' || view->len != count * (Py_ssize_t)sizeof(tiny_float)) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd contiguous %s numbers", name, count,
                     sizeof(tiny_float) == sizeof(float) ? "float32" : "float64");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static PyObject *call_result(int ret)
{
    return PyLong_FromLong(ret);
}

static PyObject *py_set_x0(PyObject *self, PyObject *args)
{
    PyObject *obj;
    Py_buffer b;
    int ret;
    (void)self;
    if (!PyArg_ParseTuple(args, "O", &obj) || get_floats(obj, &b, TINYMPC_NX, "x0") != 0) {
        return NULL;
    }
    ret = tinympc_set_x0((const tiny_float *)b.buf);
    PyBuffer_Release(&b);
    return call_result(ret);
}

typedef int (*ref_setter)(const tiny_float *, int);

static PyObject *set_ref(PyObject *args, ref_setter fn, Py_ssize_t dim, Py_ssize_t stages,
                         const char *name)
{
    PyObject *obj;
    Py_buffer b;
    int stagewise, ret;
    if (!PyArg_ParseTuple(args, "Op", &obj, &stagewise)
        || get_floats(obj, &b, stagewise ? dim * stages : dim, name) != 0) {
        return NULL;
    }
    ret = fn((const tiny_float *)b.buf, stagewise);
    PyBuffer_Release(&b);
    return call_result(ret);
}

static PyObject *py_set_x_ref(PyObject *self, PyObject *args)
{
    (void)self;
    return set_ref(args, tinympc_set_x_ref, TINYMPC_NX, TINYMPC_N, "x_ref");
}

static PyObject *py_set_u_ref(PyObject *self, PyObject *args)
{
    (void)self;
    return set_ref(args, tinympc_set_u_ref, TINYMPC_NU, NK, "u_ref");
}

#if !TINYMPC_CONSTANT_SETS
typedef int (*pair_setter)(const tiny_float *, const tiny_float *, int);

static PyObject *set_pair(PyObject *args, pair_setter fn, Py_ssize_t first, Py_ssize_t second,
                          Py_ssize_t stages, const char *name)
{
    PyObject *o1, *o2;
    Py_buffer b1, b2;
    int stagewise, ret;
    if (!PyArg_ParseTuple(args, "OOp", &o1, &o2, &stagewise)
        || get_floats(o1, &b1, stagewise ? first * stages : first, name) != 0) {
        return NULL;
    }
    if (get_floats(o2, &b2, stagewise ? second * stages : second, name) != 0) {
        PyBuffer_Release(&b1);
        return NULL;
    }
    ret = fn((const tiny_float *)b1.buf, (const tiny_float *)b2.buf, stagewise);
    PyBuffer_Release(&b1);
    PyBuffer_Release(&b2);
    return call_result(ret);
}

static PyObject *py_set_x_bounds(PyObject *self, PyObject *args)
{
    (void)self;
    return set_pair(args, tinympc_set_x_bounds, TINYMPC_NX, TINYMPC_NX, TINYMPC_N, "x bounds");
}

static PyObject *py_set_u_bounds(PyObject *self, PyObject *args)
{
    (void)self;
    return set_pair(args, tinympc_set_u_bounds, TINYMPC_NU, TINYMPC_NU, NK, "u bounds");
}

#if TINYMPC_PX > 0
static PyObject *py_set_x_halfspaces(PyObject *self, PyObject *args)
{
    (void)self;
    return set_pair(args, tinympc_set_x_halfspaces, TINYMPC_PX * TINYMPC_NX, TINYMPC_PX,
                    TINYMPC_N, "Alin_x, blin_x");
}
#endif
#if TINYMPC_PU > 0
static PyObject *py_set_u_halfspaces(PyObject *self, PyObject *args)
{
    (void)self;
    return set_pair(args, tinympc_set_u_halfspaces, TINYMPC_PU * TINYMPC_NU, TINYMPC_PU, NK,
                    "Alin_u, blin_u");
}
#endif
#endif

static PyObject *py_solve(PyObject *self, PyObject *noargs)
{
    int ret;
    (void)self;
    (void)noargs;
    Py_BEGIN_ALLOW_THREADS
    ret = tinympc_solve();
    Py_END_ALLOW_THREADS
    return Py_BuildValue("(iii)", ret, tinympc_status(), tinympc_iterations());
}

#if TINYMPC_HAS_PARAMS
static PyObject *py_set_params(PyObject *self, PyObject *args)
{
    PyObject *obj;
    Py_buffer b;
    int ret;
    (void)self;
    if (!PyArg_ParseTuple(args, "O", &obj)
        || get_floats(obj, &b, TINYMPC_NUM_PARAMS, "params") != 0) {
        return NULL;
    }
    ret = tinympc_set_params((const tiny_float *)b.buf);
    PyBuffer_Release(&b);
    return call_result(ret);
}
#endif

static PyObject *floats(const tiny_float *v, Py_ssize_t count)
{
    return PyBytes_FromStringAndSize((const char *)v, count * (Py_ssize_t)sizeof(tiny_float));
}

/* The duals of the last solve: a verified polish's multipliers, or ADMM's scaled duals
 * and the linear cost (tinympc.solution.DualSource computes the estimates from them). */
static PyObject *py_duals(PyObject *self, PyObject *noargs)
{
    const tiny_workspace *ws = &tinympc_ws;
    double rho = (double)tinympc_rho();
    (void)self;
    (void)noargs;
#if TINYMPC_SCALED
    (void)ws;
    (void)rho;
    PyErr_SetString(PyExc_NotImplementedError, "the duals of code generated with scaling are "
                    "in the scaled problem's units: generate with scaling='none' for duals");
    return NULL;
#endif
    if (tinympc_polished() && ws->polish != NULL) {
        const tiny_polish_workspace *pw = ws->polish;
        return Py_BuildValue("{s:i,s:N,s:N,s:N,s:N,s:N}", "polished", 1,
                             "x_box", floats(pw->lam_x, TINYMPC_N * TINYMPC_NX),
                             "u_box", floats(pw->lam_u, NK * TINYMPC_NU),
                             "x_rows", floats(pw->eta_x, TINYMPC_N * TINYMPC_PX),
                             "u_rows", floats(pw->eta_u, NK * TINYMPC_PU),
                             "dynamics", floats(pw->mu, TINYMPC_N * TINYMPC_NX));
    }
    return Py_BuildValue("{s:i,s:d,s:d,s:N,s:N,s:N,s:N,s:N}", "polished", 0, "rho", rho,
                         "rho_u", rho * (double)tinympc_data.input_rho_ratio,
                         "y", floats(ws->y, TINYMPC_N * TINYMPC_NX),
                         "g", floats(ws->g, NK * TINYMPC_NU),
                         "nu_x", floats(ws->nu_x, TINYMPC_N * TINYMPC_PX),
                         "nu_u", floats(ws->nu_u, NK * TINYMPC_PU),
                         "q", floats(ws->q, TINYMPC_N * TINYMPC_NX));
}

static PyObject *py_residuals(PyObject *self, PyObject *noargs)
{
    (void)self;
    (void)noargs;
    return Py_BuildValue("(dd)", (double)tinympc_primal_residual(),
                         (double)tinympc_dual_residual());
}

static PyObject *py_trajectories(PyObject *self, PyObject *noargs)
{
    (void)self;
    (void)noargs;
    return Py_BuildValue("(y#y#)", (const char *)tinympc_x(),
                         (Py_ssize_t)(TINYMPC_N * TINYMPC_NX * sizeof(tiny_float)),
                         (const char *)tinympc_u(),
                         (Py_ssize_t)(NK * TINYMPC_NU * sizeof(tiny_float)));
}

static PyObject *py_reset(PyObject *self, PyObject *noargs)
{
    (void)self;
    (void)noargs;
    tinympc_reset();
    Py_RETURN_NONE;
}

static PyObject *py_rho(PyObject *self, PyObject *noargs)
{
    (void)self;
    (void)noargs;
    return PyFloat_FromDouble((double)tinympc_rho());
}

static PyObject *py_dims(PyObject *self, PyObject *noargs)
{
    (void)self;
    (void)noargs;
    return Py_BuildValue("{s:i,s:i,s:i,s:i,s:i,s:i,s:i}", "nx", TINYMPC_NX, "nu", TINYMPC_NU,
                         "N", TINYMPC_N, "px", TINYMPC_PX, "pu", TINYMPC_PU,
                         "use_float", TINYMPC_USE_FLOAT, "constant_sets", TINYMPC_CONSTANT_SETS);
}

static PyMethodDef methods[] = {
    {"_c_dims", py_dims, METH_NOARGS, "Dimensions and options of the generated solver."},
    {"_c_set_x0", py_set_x0, METH_VARARGS, "tinympc_set_x0(buffer)"},
    {"_c_set_x_ref", py_set_x_ref, METH_VARARGS, "tinympc_set_x_ref(buffer, stagewise)"},
    {"_c_set_u_ref", py_set_u_ref, METH_VARARGS, "tinympc_set_u_ref(buffer, stagewise)"},
#if !TINYMPC_CONSTANT_SETS
    {"_c_set_x_bounds", py_set_x_bounds, METH_VARARGS, "tinympc_set_x_bounds(lo, hi, stagewise)"},
    {"_c_set_u_bounds", py_set_u_bounds, METH_VARARGS, "tinympc_set_u_bounds(lo, hi, stagewise)"},
#if TINYMPC_PX > 0
    {"_c_set_x_halfspaces", py_set_x_halfspaces, METH_VARARGS, "tinympc_set_x_halfspaces"},
#endif
#if TINYMPC_PU > 0
    {"_c_set_u_halfspaces", py_set_u_halfspaces, METH_VARARGS, "tinympc_set_u_halfspaces"},
#endif
#endif
    {"_c_solve", py_solve, METH_NOARGS, "tinympc_solve(): (return code, status, iterations)"},
    {"_c_trajectories", py_trajectories, METH_NOARGS, "(x bytes, u bytes)"},
    {"_c_duals", py_duals, METH_NOARGS, "the duals of the last solve (dict of bytes)"},
    {"_c_residuals", py_residuals, METH_NOARGS, "(primal, dual) residuals of the last solve"},
#if TINYMPC_HAS_PARAMS
    {"_c_set_params", py_set_params, METH_VARARGS, "tinympc_set_params(buffer)"},
#endif
    {"_c_reset", py_reset, METH_NOARGS, "tinympc_reset()"},
    {"_c_rho", py_rho, METH_NOARGS, "tinympc_rho()"},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "tinympcgen", NULL, -1, methods, NULL, NULL, NULL, NULL
};

PyMODINIT_FUNC PyInit_tinympcgen(void)
{
    PyObject *m = PyModule_Create(&module), *api, *ret;
    if (m == NULL) {
        return NULL;
    }
    api = PyImport_ImportModule("tinympcgen_api");
    ret = api == NULL ? NULL : PyObject_CallMethod(api, "install", "O", m);
    Py_XDECREF(api);
    if (ret == NULL) {
        Py_DECREF(m);
        return NULL;
    }
    Py_DECREF(ret);
    return m;
}
