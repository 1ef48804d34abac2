/*
 * _coremodule.c -- tinympc._core: the CPython binding of the C core.
 *
 * A Core object holds buffer views (PEP 3118) of the problem's arrays, the
 * packed Riccati caches and the Workspace's arrays, all owned by Python, and
 * the tiny_data / tiny_workspace structs pointing into them.  Core.solve()
 * runs one whole tiny_solve() on them, without copying.
 *
 * Validation happens in Python (tinympc/engine/c_engine.py); this file only
 * checks what the buffer protocol must (format, contiguity, sizes), so that
 * a wrong call is an exception, never a memory error.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

#ifdef _WIN32
#include <windows.h>
#else
#include <time.h>
#endif

#include "tinympc_core.h"

#ifdef TINY_USE_FLOAT
#error "the Python binding works on float64 arrays: build it without TINY_USE_FLOAT"
#endif

/* Buffers held by a Core: model (8), x sets (4), u sets (4), caches (3), workspace and
 * polish arrays (TINY_WORKSPACE_ARRAYS, TINY_POLISH_ARRAYS of tinympc_core.h). */
#define ONE_FIELD(name, count) +1
#define NUM_MODEL (0 TINY_MODEL_ARRAYS(ONE_FIELD))
#define NUM_SETS (0 TINY_SETS_ARRAYS(ONE_FIELD))
#define NUM_CACHE (0 TINY_CACHE_ARRAYS(ONE_FIELD))
#define WS_ONE(name, count) +1
#define NUM_WS (0 TINY_WORKSPACE_ARRAYS(WS_ONE))
#define POLISH_ONE(name, type, count) +1
#define NUM_POLISH (0 TINY_POLISH_ARRAYS(POLISH_ONE))
#define NUM_CONES 3   /* index, offset, coef (tiny_cones) */
#define NUM_BUFFERS (NUM_MODEL + 2 * NUM_SETS + 2 * NUM_CONES + NUM_CACHE + NUM_WS + NUM_POLISH)

typedef struct {
    PyObject_HEAD
    Py_buffer views[NUM_BUFFERS];
    int num_views;
    tiny_data data;
    tiny_cache *caches;
    tiny_float *scratch;   /* TINY_SCRATCH_SIZE numbers, allocated here (not a Workspace array) */
    tiny_workspace ws;
    tiny_polish_workspace pw;
    int polish_bound;
    int px, pu;
} CoreObject;

static double monotonic_seconds(void *ctx)
{
    (void)ctx;
#ifdef _WIN32
    {
        LARGE_INTEGER f, c;
        QueryPerformanceFrequency(&f);
        QueryPerformanceCounter(&c);
        return (double)c.QuadPart / (double)f.QuadPart;
    }
#else
    {
        struct timespec ts;
        clock_gettime(CLOCK_MONOTONIC, &ts);
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
    }
#endif
}

/* The verbose line of numpy_engine.solve, printed to sys.stdout. */
static void log_line(void *ctx, int it, double pri, double eps_pri, double dua, double eps_dua,
                     double rho)
{
    (void)ctx;
    PySys_WriteStdout("iter %5d  r_pri %.3e (%.1e)  r_dua %.3e (%.1e)  rho %.3g\n", it, pri,
                      eps_pri, dua, eps_dua, rho);
}

/* The buffer kinds the binding takes: 'd' float64 (tiny_float), 'i' int32 (C int), 'B'
 * uint8 (tiny_mask); their item sizes and NumPy names. */
static Py_ssize_t kind_size(char kind)
{
    return kind == 'd' ? (Py_ssize_t)sizeof(double)
                       : kind == 'i' ? (Py_ssize_t)sizeof(int) : (Py_ssize_t)sizeof(tiny_mask);
}

static const char *kind_name(char kind)
{
    return kind == 'd' ? "float64" : kind == 'i' ? "int32" : "uint8";
}

/* Take a C-contiguous view of obj with exactly `count` items of kind `code` (kind_size). */
static void *take_typed(CoreObject *self, PyObject *obj, Py_ssize_t count, int writable,
                        const char *what, char code)
{
    Py_buffer *view = &self->views[self->num_views];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    const char *type = kind_name(code);
    const Py_ssize_t size = kind_size(code);
    const char *fmt;
    if (PyObject_GetBuffer(obj, view, flags) != 0) {
        PyErr_Format(PyExc_ValueError, "%s: need a C-contiguous%s %s array", what,
                     writable ? " writable" : "", type);
        return NULL;
    }
    self->num_views++;
    fmt = view->format;
    if (fmt != NULL && (fmt[0] == '<' || fmt[0] == '=')) ++fmt;
    if (view->itemsize != size || fmt == NULL || fmt[0] != code || fmt[1] != '\0') {
        PyErr_Format(PyExc_ValueError, "%s: need %s data", what, type);
        return NULL;
    }
    if (view->len != count * size) {
        PyErr_Format(PyExc_ValueError, "%s: has %zd numbers, expected %zd", what,
                     view->len / size, count);
        return NULL;
    }
    return view->buf;
}

/* Take a float64 C-contiguous view of obj with exactly `count` numbers. */
static double *take(CoreObject *self, PyObject *obj, Py_ssize_t count, int writable,
                    const char *what)
{
    return (double *)take_typed(self, obj, count, writable, what, 'd');
}

/* The cones of one side from None or (index, offset, coef) (tinympc.sets.ConeSets):
 * num_cones = len(offset) - 1. */
static int take_cones(CoreObject *self, PyObject *obj, tiny_cones *cones, int stages, int dim,
                      const char *what)
{
    PyObject *it[NUM_CONES];
    Py_ssize_t nc, total, j;
    cones->stages = stages;
    cones->dim = dim;
    cones->num_cones = 0;
    cones->index = cones->offset = NULL;
    cones->coef = NULL;
    if (obj == Py_None) return 0;
    if (!PyTuple_Check(obj) || PyTuple_GET_SIZE(obj) != NUM_CONES) {
        PyErr_Format(PyExc_TypeError, "%s: need None or a tuple (index, offset, coef)", what);
        return -1;
    }
    for (j = 0; j < NUM_CONES; ++j) it[j] = PyTuple_GET_ITEM(obj, j);
    nc = PyObject_Length(it[1]) - 1;
    if (nc < 1) {
        PyErr_Format(PyExc_ValueError, "%s: offset needs at least 2 entries", what);
        return -1;
    }
    if (!(cones->offset = take_typed(self, it[1], nc + 1, 0, "offset", 'i')))
        return -1;
    total = cones->offset[nc];
    if (!(cones->index = take_typed(self, it[0], total, 0, "index", 'i')))
        return -1;
    if (!(cones->coef = take(self, it[2], (Py_ssize_t)stages * nc, 0, "coef"))) return -1;
    for (j = 0; j < nc; ++j) {
        if (cones->offset[j + 1] - cones->offset[j] < 2) {
            PyErr_Format(PyExc_ValueError, "%s: cone %zd has fewer than 2 components", what, j);
            return -1;
        }
    }
    for (j = 0; j < total; ++j) {
        if (cones->index[j] < 0 || cones->index[j] >= dim) {
            PyErr_Format(PyExc_ValueError, "%s: component index out of range", what);
            return -1;
        }
    }
    cones->num_cones = (int)nc;
    return 0;
}

static void release_all(CoreObject *self)
{
    int i;
    for (i = 0; i < self->num_views; ++i) PyBuffer_Release(&self->views[i]);
    self->num_views = 0;
    PyMem_Free(self->caches);
    self->caches = NULL;
    PyMem_Free(self->scratch);
    self->scratch = NULL;
    self->polish_bound = 0;
}

static void Core_dealloc(CoreObject *self)
{
    release_all(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int fetch_seq(PyObject *seq, Py_ssize_t len, PyObject **items, const char *what)
{
    Py_ssize_t i;
    if (!PyTuple_Check(seq) || PyTuple_GET_SIZE(seq) != len) {
        PyErr_Format(PyExc_TypeError, "%s: need a tuple of %zd items", what, len);
        return -1;
    }
    for (i = 0; i < len; ++i) items[i] = PyTuple_GET_ITEM(seq, i);
    return 0;
}

/* The array of a dict by its C name, as take() (a missing name is a KeyError naming it). */
static const double *take_named(CoreObject *self, PyObject *dict, const char *name,
                                Py_ssize_t count, const char *what)
{
    PyObject *obj = PyDict_GetItemString(dict, name);   /* borrowed */
    if (obj == NULL) {
        PyErr_Format(PyExc_KeyError, "%s: missing %s", what, name);
        return NULL;
    }
    return take(self, obj, count, 0, name);
}

#define TAKE_MODEL(name, count) \
    if (!(self->data.model.name = take_named(self, model, #name, (Py_ssize_t)(count), "model"))) \
        goto fail;
#define TAKE_SETS(name, count) \
    if (!(sets->name = take_named(self, dict, #name, (Py_ssize_t)(count), what))) return -1;
#define FIELD_NAME(name, count) #name,

static int take_sets(CoreObject *self, PyObject *dict, tiny_sets *sets, int stages, int dim,
                     int p, const char *what)
{
    if (!PyDict_Check(dict)) {
        PyErr_Format(PyExc_TypeError, "%s: need a dict of arrays", what);
        return -1;
    }
    sets->stages = stages;
    sets->dim = dim;
    sets->num_halfspaces = p;
    TINY_SETS_ARRAYS(TAKE_SETS)
    return 0;
}

/* The entries of a list: names, or (name, count) pairs when counts is not NULL
 * (model_fields, sets_fields, settings_fields; workspace_layout, polish_layout). */
static PyObject *layout_tuple(const char *const *names, const Py_ssize_t *counts,
                              Py_ssize_t len)
{
    PyObject *out = PyTuple_New(len);
    Py_ssize_t i;
    if (out == NULL) return NULL;
    for (i = 0; i < len; ++i) {
        PyObject *item = counts ? Py_BuildValue("(sn)", names[i], counts[i])
                                : PyUnicode_FromString(names[i]);
        if (item == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, i, item);
    }
    return out;
}

static PyObject *model_fields(PyObject *mod, PyObject *noargs)
{
    static const char *names[] = {TINY_MODEL_ARRAYS(FIELD_NAME)};
    (void)mod;
    (void)noargs;
    return layout_tuple(names, NULL, (Py_ssize_t)(sizeof(names) / sizeof(names[0])));
}

/* cache_layout(n, m) -> ((name, numbers per entry), ...) of TINY_CACHE_ARRAYS. */
static PyObject *cache_layout(PyObject *mod, PyObject *args)
{
    static const char *names[] = {TINY_CACHE_ARRAYS(FIELD_NAME)};
    int n, m;
    (void)mod;
    if (!PyArg_ParseTuple(args, "ii", &n, &m)) return NULL;
    {
#define CACHE_COUNT(name, count) (Py_ssize_t)(count),
        const Py_ssize_t counts[NUM_CACHE] = {TINY_CACHE_ARRAYS(CACHE_COUNT)};
#undef CACHE_COUNT
        return layout_tuple(names, counts, NUM_CACHE);
    }
}

static PyObject *sets_fields(PyObject *mod, PyObject *noargs)
{
    static const char *names[] = {TINY_SETS_ARRAYS(FIELD_NAME)};
    (void)mod;
    (void)noargs;
    return layout_tuple(names, NULL, (Py_ssize_t)(sizeof(names) / sizeof(names[0])));
}

#define WS_NAME(name, count) #name,
#define WS_COUNT(name, count) (Py_ssize_t)(count),
#define WS_PTR(name, count) &w->name,
static const char *ws_names[NUM_WS] = {TINY_WORKSPACE_ARRAYS(WS_NAME)};

/* workspace_layout(n, m, N, px, pu, x_cones=0, u_cones=0) -> ((name, count), ...):
 * TINY_WORKSPACE_ARRAYS, the order Core() takes the workspace arrays in (x_cones, u_cones:
 * whether that side has cones, so the cones' copy). */
static PyObject *workspace_layout(PyObject *mod, PyObject *args)
{
    int n, m, N, px, pu, kx = 0, ku = 0;
    (void)mod;
    if (!PyArg_ParseTuple(args, "iiiii|pp", &n, &m, &N, &px, &pu, &kx, &ku)) return NULL;
    kx = kx ? N : 0;
    ku = ku ? N - 1 : 0;
    {
        const Py_ssize_t counts[NUM_WS] = {TINY_WORKSPACE_ARRAYS(WS_COUNT)};
        return layout_tuple(ws_names, counts, NUM_WS);
    }
}

/* The entries of the model's per-stage arrays (tiny_model.S) from the size of model["A"]:
 * 1 (n*n numbers) or N - 1 ((N-1)*n*n); -1 with an exception otherwise. */
static int model_stages(PyObject *model, int n, int N)
{
    PyObject *A = PyDict_GetItemString(model, "A");   /* borrowed */
    Py_buffer view;
    Py_ssize_t len;
    if (A == NULL) {
        PyErr_SetString(PyExc_KeyError, "model: missing A");
        return -1;
    }
    if (PyObject_GetBuffer(A, &view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) != 0) return -1;
    len = view.itemsize > 0 ? view.len / view.itemsize : 0;
    PyBuffer_Release(&view);
    if (len == (Py_ssize_t)n * n) return 1;
    if (len == (Py_ssize_t)(N - 1) * n * n) return N - 1;
    PyErr_Format(PyExc_ValueError, "A: has %zd numbers, expected %zd (time-invariant) or "
                 "%zd (one per transition)", len, (Py_ssize_t)n * n, (Py_ssize_t)(N - 1) * n * n);
    return -1;
}

/* Core(dims, model, x_sets, u_sets, cache_rho, cache_k_conv, cache_arrays, workspace,
 * cones=None, input_rho_ratio=1): model, x_sets, u_sets dicts of arrays by the C names
 * (TINY_MODEL_ARRAYS, TINY_SETS_ARRAYS), the workspace a tuple in the order of
 * TINY_WORKSPACE_ARRAYS, cones None or (x_cones, u_cones), each None or (index, offset,
 * coef) (take_cones); input_rho_ratio as tiny_data's. */
static int Core_init(CoreObject *self, PyObject *args, PyObject *kwds)
{
    int n, m, N, px, pu, S, kx, ku;
    PyObject *model, *xsets, *usets, *rhos, *kconvs, *carrays, *wsarrays, *cones = Py_None;
    double ratio = 1.0;
    PyObject *it[NUM_WS];
    Py_ssize_t nc, i, total;
    tiny_float **wsp[NUM_WS];
    Py_ssize_t wslen[NUM_WS];
    const double *packed[NUM_CACHE];
    (void)kwds;
    release_all(self);
    if (!PyArg_ParseTuple(args, "(iiiii)OOOOOOO|Od", &n, &m, &N, &px, &pu, &model, &xsets,
                          &usets, &rhos, &kconvs, &carrays, &wsarrays, &cones, &ratio))
        return -1;
    if (!(ratio > 0) || !isfinite(ratio)) {
        PyErr_SetString(PyExc_ValueError, "input_rho_ratio: must be finite and positive");
        return -1;
    }
    if (n < 1 || m < 1 || N < 2 || px < 0 || pu < 0) {
        PyErr_SetString(PyExc_ValueError, "bad dimensions");
        return -1;
    }
    self->px = px;
    self->pu = pu;
    self->data.model.n = n;
    self->data.model.m = m;
    self->data.model.N = N;
    if (!PyDict_Check(model)) {
        PyErr_SetString(PyExc_TypeError, "model: need a dict of arrays");
        goto fail;
    }
    /* S, the entries of the per-stage arrays (1 or N - 1), follows from the size of A */
    if ((S = model_stages(model, n, N)) < 0) goto fail;
    self->data.model.S = S;
    TINY_MODEL_ARRAYS(TAKE_MODEL)
    if (take_sets(self, xsets, &self->data.x_sets, N, n, px, "x_sets") != 0) goto fail;
    if (take_sets(self, usets, &self->data.u_sets, N - 1, m, pu, "u_sets") != 0) goto fail;
    if (cones != Py_None && (!PyTuple_Check(cones) || PyTuple_GET_SIZE(cones) != 2)) {
        PyErr_SetString(PyExc_TypeError, "cones: need None or a pair (x_cones, u_cones)");
        goto fail;
    }
    if (take_cones(self, cones == Py_None ? Py_None : PyTuple_GET_ITEM(cones, 0),
                   &self->data.x_cones, N, n, "x_cones") != 0
        || take_cones(self, cones == Py_None ? Py_None : PyTuple_GET_ITEM(cones, 1),
                      &self->data.u_cones, N - 1, m, "u_cones") != 0)
        goto fail;
    kx = self->data.x_cones.num_cones ? N : 0;
    ku = self->data.u_cones.num_cones ? N - 1 : 0;

    /* the ladder: rho and k_conv per cache, each TINY_CACHE_ARRAYS array of all caches
     * packed */
    if (!PyTuple_Check(rhos) || !PyTuple_Check(kconvs)
        || PyTuple_GET_SIZE(rhos) != PyTuple_GET_SIZE(kconvs) || PyTuple_GET_SIZE(rhos) < 1) {
        PyErr_SetString(PyExc_TypeError, "cache_rho and cache_k_conv: tuples of equal length");
        goto fail;
    }
    nc = PyTuple_GET_SIZE(rhos);
    self->caches = PyMem_Calloc((size_t)nc, sizeof(tiny_cache));
    if (!self->caches) {
        PyErr_NoMemory();
        goto fail;
    }
    total = 0;
    for (i = 0; i < nc; ++i) {
        tiny_cache *c = &self->caches[i];
        long kc = PyLong_AsLong(PyTuple_GET_ITEM(kconvs, i));
        c->rho = PyFloat_AsDouble(PyTuple_GET_ITEM(rhos, i));
        if (PyErr_Occurred()) goto fail;
        if (kc < 0 || kc > N - 2) {
            PyErr_SetString(PyExc_ValueError, "k_conv out of range");
            goto fail;
        }
        c->k_conv = (int)kc;
        c->length = N - 1 - c->k_conv;
        total += c->length;
    }
    if (fetch_seq(carrays, NUM_CACHE, it, "cache_arrays") != 0) goto fail;
    {
        int j = 0;
#define TAKE_CACHE(name, count) \
        if (!(packed[j] = take(self, it[j], total * (count), 0, #name))) goto fail; \
        ++j;
        TINY_CACHE_ARRAYS(TAKE_CACHE)
#undef TAKE_CACHE
    }
    total = 0;
    for (i = 0; i < nc; ++i) {
        tiny_cache *c = &self->caches[i];
        int j = 0;
#define POINT_CACHE(name, count) c->name = packed[j++] + total * (count);
        TINY_CACHE_ARRAYS(POINT_CACHE)
#undef POINT_CACHE
        total += c->length;
    }
    self->data.caches = self->caches;
    self->data.num_caches = (int)nc;
    self->data.input_rho_ratio = ratio;

    /* the workspace arrays, in the order of TINY_WORKSPACE_ARRAYS */
    {
        tiny_workspace *w = &self->ws;
        tiny_float **ptrs[NUM_WS] = {TINY_WORKSPACE_ARRAYS(WS_PTR)};
        const Py_ssize_t lens[NUM_WS] = {TINY_WORKSPACE_ARRAYS(WS_COUNT)};
        for (i = 0; i < NUM_WS; ++i) {
            wsp[i] = ptrs[i];
            wslen[i] = lens[i];
        }
    }
    if (fetch_seq(wsarrays, NUM_WS, it, "workspace") != 0) goto fail;
    for (i = 0; i < NUM_WS; ++i) {
        if (!(*wsp[i] = take(self, it[i], wslen[i], 1, ws_names[i]))) goto fail;
    }
    self->scratch = PyMem_Calloc((size_t)TINY_SCRATCH_SIZE(n, m, px, pu), sizeof(tiny_float));
    if (!self->scratch) {
        PyErr_NoMemory();
        goto fail;
    }
    self->ws.scratch = self->scratch;
    self->ws.rho_index = 0;
    self->ws.polish = NULL;
    return 0;
fail:
    release_all(self);
    return -1;
}

/* One numeric setting from the dict, by its C name (TINY_SETTINGS_NUMBERS). */
static int setting_double(PyObject *dict, const char *name, double *out)
{
    PyObject *v = PyDict_GetItemString(dict, name);   /* borrowed */
    if (v == NULL) {
        PyErr_Format(PyExc_KeyError, "settings: missing %s", name);
        return -1;
    }
    *out = PyFloat_AsDouble(v);
    return PyErr_Occurred() ? -1 : 0;
}

static int setting_int(PyObject *dict, const char *name, int *out)
{
    double v;
    if (setting_double(dict, name, &v) != 0) return -1;
    *out = (int)v;
    return 0;
}

#define SETTING_READ_tiny_float(name) setting_double(dict, #name, &st->name)
#define SETTING_READ_double(name) setting_double(dict, #name, &st->name)
#define SETTING_READ_int(name) setting_int(dict, #name, &st->name)
#define SETTING_READ(name, type) if (SETTING_READ_##type(name) != 0) return -1;
#define SETTING_NAME(name, type) #name,

/* settings_fields() -> the names Core.solve takes (TINY_SETTINGS_NUMBERS). */
static PyObject *settings_fields(PyObject *mod, PyObject *noargs)
{
    static const char *names[] = {TINY_SETTINGS_NUMBERS(SETTING_NAME)};
    (void)mod;
    (void)noargs;
    return layout_tuple(names, NULL, (Py_ssize_t)(sizeof(names) / sizeof(names[0])));
}

/* The tiny_settings of a dict with every name of TINY_SETTINGS_NUMBERS, checked against
 * the Core (rho_index on the ladder), with the clock and, when verbose, the log line. */
static int read_settings(const CoreObject *self, PyObject *dict, int rho_index, int verbose,
                         tiny_settings *st)
{
    TINY_SETTINGS_NUMBERS(SETTING_READ)
    if (rho_index < 0 || rho_index >= self->data.num_caches || st->max_iter < 1
        || st->check_termination < 1 || st->adaptive_rho_interval < 1) {
        PyErr_SetString(PyExc_ValueError, "settings out of range");
        return -1;
    }
    st->clock = monotonic_seconds;
    st->clock_ctx = NULL;
    st->log = verbose ? log_line : NULL;
    st->log_ctx = NULL;
    return 0;
}

/* solve(rho_index, settings, verbose, polish): settings a dict with every name of
 * TINY_SETTINGS_NUMBERS; polish: whether to polish (the arrays must be bound). */
static PyObject *Core_solve(CoreObject *self, PyObject *args)
{
    tiny_settings st;
    tiny_info info;
    int rho_index, verbose, rc, polish;
    PyObject *dict;
    if (self->caches == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "iO!pp", &rho_index, &PyDict_Type, &dict, &verbose, &polish))
        return NULL;
    if (read_settings(self, dict, rho_index, verbose, &st) != 0) return NULL;
    if (polish && !self->polish_bound) {
        PyErr_SetString(PyExc_RuntimeError, "polish arrays are not bound");
        return NULL;
    }
    self->ws.polish = polish ? &self->pw : NULL;
    self->ws.rho_index = rho_index;
    if (verbose) {
        rc = tiny_solve(&self->data, &st, &self->ws, &info);
    } else {
        Py_BEGIN_ALLOW_THREADS
        rc = tiny_solve(&self->data, &st, &self->ws, &info);
        Py_END_ALLOW_THREADS
    }
    return Py_BuildValue("iiiddiiiiii", rc, info.status, info.iterations, info.primal_residual,
                         info.dual_residual, self->ws.rho_index, info.rho_switches,
                         info.polished, info.polish_attempts, info.factorizations,
                         info.x0_feasible);
}

static PyObject *Core_x0_violation(CoreObject *self, PyObject *noargs)
{
    (void)noargs;
    if (self->caches == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised");
        return NULL;
    }
    return PyFloat_FromDouble((double)tiny_x0_violation(&self->data, &self->ws));
}

static PyObject *Core_shift(CoreObject *self, PyObject *noargs)
{
    (void)noargs;
    if (self->caches == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised");
        return NULL;
    }
    tiny_shift(&self->data, &self->ws);
    Py_RETURN_NONE;
}

static PyObject *Core_reset(CoreObject *self, PyObject *noargs)
{
    (void)noargs;
    if (self->caches == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised");
        return NULL;
    }
    tiny_reset(&self->data, &self->ws);
    Py_RETURN_NONE;
}

static int batch_view(PyObject *obj, Py_buffer *view, Py_ssize_t count, char kind, int writable,
                      const char *what);

/* The copy `copy` of side `side` (tiny_sides) and its stage k, or NULL with an error set. */
static const tiny_copy *copy_at(CoreObject *self, tiny_side sides[2], int side, int copy, int k)
{
    if (self->caches == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised");
        return NULL;
    }
    if (side != 0 && side != 1) {
        PyErr_SetString(PyExc_ValueError, "side must be 0 (states) or 1 (inputs)");
        return NULL;
    }
    tiny_sides(&self->data, &self->ws, sides);
    if (copy < 0 || copy >= sides[side].count) {
        PyErr_Format(PyExc_ValueError, "copy must be in 0..%d", sides[side].count - 1);
        return NULL;
    }
    if (k < 0 || k >= sides[side].copy[copy].stages) {
        PyErr_SetString(PyExc_ValueError, "stage out of range");
        return NULL;
    }
    return &sides[side].copy[copy];
}

/* copies() -> ((kind names of the states' copies), (of the inputs')): tiny_sides. */
static PyObject *Core_copies(CoreObject *self, PyObject *noargs)
{
    tiny_side sides[2];
    PyObject *out;
    int s, c;
    (void)noargs;
    if (self->caches == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised");
        return NULL;
    }
    tiny_sides(&self->data, &self->ws, sides);
    if (!(out = PyTuple_New(2))) return NULL;
    for (s = 0; s < 2; ++s) {
        PyObject *names = PyTuple_New(sides[s].count);
        if (!names) {
            Py_DECREF(out);
            return NULL;
        }
        for (c = 0; c < sides[s].count; ++c) {
            PyObject *name = PyUnicode_FromString(sides[s].copy[c].kind->name);
            if (!name) {
                Py_DECREF(names);
                Py_DECREF(out);
                return NULL;
            }
            PyTuple_SET_ITEM(names, c, name);
        }
        PyTuple_SET_ITEM(out, s, names);
    }
    return out;
}

/* project(side, copy, k, v, z, nu) -> rc: the kind's projection of v onto stage k of that
 * copy's set; z (dim) and nu (its multipliers) are written. */
static PyObject *Core_project(CoreObject *self, PyObject *args)
{
    int side, copy, k, rc = 1;
    PyObject *vo, *zo, *nuo;
    Py_buffer bv, bz, bnu;
    tiny_side sides[2];
    const tiny_copy *cc;
    if (!PyArg_ParseTuple(args, "iiiOOO", &side, &copy, &k, &vo, &zo, &nuo)) return NULL;
    if (!(cc = copy_at(self, sides, side, copy, k))) return NULL;
    if (batch_view(vo, &bv, cc->dim, 'd', 0, "v") != 0) return NULL;
    if (batch_view(zo, &bz, cc->dim, 'd', 1, "z") == 0) {
        if (batch_view(nuo, &bnu, cc->mult, 'd', 1, "nu") == 0) {
            rc = cc->kind->project(cc->set, k, (const double *)bv.buf, (double *)bz.buf,
                                   (double *)bnu.buf, self->ws.scratch);
            PyBuffer_Release(&bnu);
        }
        PyBuffer_Release(&bz);
    }
    PyBuffer_Release(&bv);
    if (rc == 1) return NULL;
    return PyLong_FromLong(rc);
}

/* violation(side, copy, k, v) -> float: the kind's violation of stage k at v. */
static PyObject *Core_violation(CoreObject *self, PyObject *args)
{
    int side, copy, k;
    PyObject *vo;
    Py_buffer bv;
    tiny_side sides[2];
    const tiny_copy *cc;
    double out;
    if (!PyArg_ParseTuple(args, "iiiO", &side, &copy, &k, &vo)) return NULL;
    if (!(cc = copy_at(self, sides, side, copy, k))) return NULL;
    if (batch_view(vo, &bv, cc->dim, 'd', 0, "v") != 0) return NULL;
    out = cc->kind->violation(cc->set, k, (const double *)bv.buf);
    PyBuffer_Release(&bv);
    return PyFloat_FromDouble(out);
}

/* support_bound(side, copy, k, d, nu_step, tol) -> float: the kind's support bound. */
static PyObject *Core_support_bound(CoreObject *self, PyObject *args)
{
    int side, copy, k;
    PyObject *dobj, *nuo;
    Py_buffer bd, bnu;
    double tol, out;
    tiny_side sides[2];
    const tiny_copy *cc;
    if (!PyArg_ParseTuple(args, "iiiOOd", &side, &copy, &k, &dobj, &nuo, &tol)) return NULL;
    if (!(cc = copy_at(self, sides, side, copy, k))) return NULL;
    if (batch_view(dobj, &bd, cc->dim, 'd', 0, "d") != 0) return NULL;
    if (batch_view(nuo, &bnu, cc->mult, 'd', 0, "nu_step") != 0) {
        PyBuffer_Release(&bd);
        return NULL;
    }
    out = cc->kind->support_bound(cc->set, k, (const double *)bd.buf, (const double *)bnu.buf,
                                  tol, self->ws.scratch);
    PyBuffer_Release(&bd);
    PyBuffer_Release(&bnu);
    return PyFloat_FromDouble(out);
}

#define POLISH_NAME(name, type, count) #name,
#define POLISH_TYPE(name, type, count) #type,
#define POLISH_COUNT(name, type, count) (Py_ssize_t)(count),
static const char *polish_names[NUM_POLISH] = {TINY_POLISH_ARRAYS(POLISH_NAME)};
static const char *polish_types[NUM_POLISH] = {TINY_POLISH_ARRAYS(POLISH_TYPE)};

/* The counts of TINY_POLISH_ARRAYS for the dimensions (n, m, N, px, pu). */
static void polish_counts(int n, int m, int N, int px, int pu, Py_ssize_t out[NUM_POLISH])
{
    const Py_ssize_t counts[NUM_POLISH] = {TINY_POLISH_ARRAYS(POLISH_COUNT)};
    int i;
    for (i = 0; i < NUM_POLISH; ++i) out[i] = counts[i];
}

/* polish_layout(n, m, N, px, pu) -> ((name, count, C type), ...): TINY_POLISH_ARRAYS, the
 * one description of the polishing arrays (tinympc.workspace.PolishArrays allocates from
 * it; the type is "tiny_float" or "tiny_mask"). */
static PyObject *polish_layout(PyObject *mod, PyObject *args)
{
    int n, m, N, px, pu, i;
    Py_ssize_t counts[NUM_POLISH];
    PyObject *out;
    (void)mod;
    if (!PyArg_ParseTuple(args, "iiiii", &n, &m, &N, &px, &pu)) return NULL;
    polish_counts(n, m, N, px, pu, counts);
    if (!(out = PyTuple_New(NUM_POLISH))) return NULL;
    for (i = 0; i < NUM_POLISH; ++i) {
        PyObject *item = Py_BuildValue("(sns)", polish_names[i], counts[i], polish_types[i]);
        if (item == NULL) {
            Py_DECREF(out);
            return NULL;
        }
        PyTuple_SET_ITEM(out, i, item);
    }
    return out;
}

/* Bind polishing array `name` of `count` items of `size` bytes (tiny_float or tiny_mask)
 * from obj into *out; P may be None (NULL). */
static int take_polish(CoreObject *self, PyObject *obj, Py_ssize_t count, const char *name,
                       size_t size, void **out)
{
    if (obj == Py_None && strcmp(name, "P") == 0) {
        *out = NULL;
        return 0;
    }
    *out = take_typed(self, obj, count, 1, name, size == sizeof(tiny_mask) ? 'B' : 'd');
    return *out != NULL ? 0 : -1;
}

/* bind_polish(arrays): the polishing arrays in the order of TINY_POLISH_ARRAYS, bound for
 * the Core's lifetime (an array of 0 numbers may be None: P, see tinympc_core.h); the
 * factorisation starts invalid. */
static PyObject *Core_bind_polish(CoreObject *self, PyObject *args)
{
    PyObject *arrays, *it[NUM_POLISH];
    tiny_polish_workspace *pw = &self->pw;
    const int n = self->data.model.n, m = self->data.model.m, N = self->data.model.N;
    Py_ssize_t lens[NUM_POLISH];
    void *slot;
    int i = 0;
    if (self->caches == NULL || self->polish_bound) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised, or polish already bound");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "O", &arrays)) return NULL;
    if (fetch_seq(arrays, NUM_POLISH, it, "polish arrays") != 0) return NULL;
    polish_counts(n, m, N, self->px, self->pu, lens);
#define POLISH_TAKE(name, type, count) \
    if (take_polish(self, it[i], lens[i], #name, sizeof(type), &slot) != 0) return NULL; \
    pw->name = (type *)slot; \
    ++i;
    TINY_POLISH_ARRAYS(POLISH_TAKE)
#undef POLISH_TAKE
    tiny_polish_bind_masks(pw, n, m, N, self->px, self->pu);
    self->polish_bound = 1;
    Py_RETURN_NONE;
}

/* polish(rho, (sigma, delta, tol, refine_iter, repairs), guess)
 * -> (verified, factorizations, primal, dual, sign_violation, grad_scale, primal_relative,
 *     dual_relative, sign_relative) */
static PyObject *Core_polish(CoreObject *self, PyObject *args)
{
    tiny_polish_settings st;
    tiny_polish_info info;
    double rho;
    int guess;
    if (!self->polish_bound) {
        PyErr_SetString(PyExc_RuntimeError, "polish arrays are not bound");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "d(dddii)p", &rho, &st.sigma, &st.delta, &st.tol,
                          &st.refine_iter, &st.repairs, &guess))
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    tiny_polish(&self->data, &self->ws, rho, &self->pw, &st, guess, &info);
    Py_END_ALLOW_THREADS
    return Py_BuildValue("iiddddddd", info.verified, info.factorizations,
                         info.primal_residual, info.dual_residual, info.sign_violation,
                         info.grad_scale, info.primal_relative, info.dual_relative,
                         info.sign_relative);
}

/* ---- batches: many solves in one call, the GIL released (tinympc/batch.py) ---------- */

/* A C-contiguous buffer of exactly `count` items of kind `kind` (kind_size). */
static int batch_view(PyObject *obj, Py_buffer *view, Py_ssize_t count, char kind, int writable,
                      const char *what)
{
    const Py_ssize_t size = kind_size(kind);
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    const char *f;
    if (PyObject_GetBuffer(obj, view, flags) != 0) {
        PyErr_Format(PyExc_ValueError, "%s: need a C-contiguous%s array", what,
                     writable ? " writable" : "");
        return -1;
    }
    f = view->format ? view->format : "";
    if (*f == '<' || *f == '=' || *f == '@') ++f;
    if (view->itemsize != size || f[0] != kind || f[1] != '\0' || view->len != count * size) {
        PyErr_Format(PyExc_ValueError, "%s: need %zd %s numbers", what, count,
                     kind_name(kind));
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* The arrays a warm-started closed loop keeps per state between solves (the ones
 * tiny_shift moves and the next tiny_solve reads). */
#define BATCH_WARM_ARRAYS(X) \
    X(z, (N) * (n)) X(w, ((N) - 1) * (m)) X(y, (N) * (n)) X(g, ((N) - 1) * (m)) \
    X(nu_x, (N) * (px)) X(nu_u, ((N) - 1) * (pu)) \
    X(zc, (kx) * (n)) X(yc, (kx) * (n)) X(wc, (ku) * (m)) X(gc, (ku) * (m))
#define WARM_ONE(name, count) +1
#define NUM_WARM (0 BATCH_WARM_ARRAYS(WARM_ONE))
#define WARM_COUNT(name, count) (Py_ssize_t)(count),
#define WARM_PTR(name, count) &self->ws.name,
#define BATCH_INTS 7   /* per state: rc, status, iterations, rho_index, switches, polished,
                          polish_attempts */
#define BATCH_REALS 2  /* per state: primal_residual, dual_residual */

/* Copy `count` numbers between the workspace and row i of a per-state array. */
static void copy_row(tiny_float *dst, const tiny_float *src, Py_ssize_t count)
{
    if (count > 0) memcpy(dst, src, (size_t)count * sizeof(tiny_float));
}

typedef struct {
    Py_ssize_t count;                  /* states */
    const double *x0, *q, *r;
    double *x, *u, *reals;
    int *ints;
    double *warm[NUM_WARM];            /* per-state warm arrays (NULL: cold starts) */
    int *warm_ints;                    /* per state: rho_index, has_solution */
    tiny_mask *verified;               /* per state: the polish's last verified set (NULL:
                                          without polishing) */
    int home, polish, shift;
} batch_job;

/* The loop of solve_batch, without the GIL: state i starts as a fresh solver does (cold:
 * tiny_reset, rho at home) or from its own warm arrays, then one tiny_solve. The polish
 * keeps its factorisation from state to state, as a solver does from solve to solve: a
 * factorisation is a function of the active masks and the data only (a partial refactor
 * recomputes the stages whose masks changed, from the kept stages computed on the same
 * masks), so reusing it changes no bit of any result. The last verified set (which does
 * change results: a guess equal to it is polished at once) is per state: forgotten by a
 * cold start, kept with a closed loop's warm arrays. */
static void run_batch(CoreObject *self, const tiny_settings *st, const batch_job *job)
{
    const int n = self->data.model.n, m = self->data.model.m, N = self->data.model.N;
    const int px = self->px, pu = self->pu;
    const int kx = self->data.x_cones.num_cones ? N : 0, ku = self->data.u_cones.num_cones ? N - 1 : 0;
    const Py_ssize_t lx = (Py_ssize_t)N * n, lu = (Py_ssize_t)(N - 1) * m;
    const Py_ssize_t wlen[NUM_WARM] = {BATCH_WARM_ARRAYS(WARM_COUNT)};
    tiny_float **wptr[NUM_WARM] = {BATCH_WARM_ARRAYS(WARM_PTR)};
    const Py_ssize_t vlen = self->polish_bound ? self->pw.active_len + 1 : 0;
    Py_ssize_t i;
    int j;
    for (i = 0; i < job->count; ++i) {
        tiny_info info;
        int rc, *out = job->ints + i * BATCH_INTS;
        self->ws.polish = job->polish ? &self->pw : NULL;
        if (job->warm_ints) {
            for (j = 0; j < NUM_WARM; ++j) copy_row(*wptr[j], job->warm[j] + i * wlen[j], wlen[j]);
            if (job->verified) memcpy(self->pw.verified, job->verified + i * vlen, (size_t)vlen);
            self->ws.rho_index = job->warm_ints[2 * i];
            if (job->shift && job->warm_ints[2 * i + 1]) tiny_shift(&self->data, &self->ws);
        } else {
            tiny_reset(&self->data, &self->ws);   /* also forgets the last verified set */
            self->ws.rho_index = job->home;
        }
        copy_row(self->ws.x0, job->x0 + i * n, n);
        if (job->q) {
            copy_row(self->ws.q, job->q + i * lx, lx);
            copy_row(self->ws.r, job->r + i * lu, lu);
        }
        rc = tiny_solve(&self->data, st, &self->ws, &info);
        copy_row(job->x + i * lx, self->ws.x, lx);
        copy_row(job->u + i * lu, self->ws.u, lu);
        out[0] = rc;
        out[1] = info.status;
        out[2] = info.iterations;
        out[3] = self->ws.rho_index;
        out[4] = info.rho_switches;
        out[5] = info.polished;
        out[6] = info.polish_attempts;
        job->reals[2 * i] = info.primal_residual;
        job->reals[2 * i + 1] = info.dual_residual;
        if (job->warm_ints) {
            const int cold = info.status == TINY_PRIMAL_INFEASIBLE;
            if (cold) {      /* the next solve starts cold, as TinyMPC.solve's does */
                tiny_reset(&self->data, &self->ws);
                self->ws.rho_index = job->home;
            }
            for (j = 0; j < NUM_WARM; ++j) copy_row(job->warm[j] + i * wlen[j], *wptr[j], wlen[j]);
            if (job->verified) memcpy(job->verified + i * vlen, self->pw.verified, (size_t)vlen);
            job->warm_ints[2 * i] = self->ws.rho_index;
            job->warm_ints[2 * i + 1] = !cold;
        }
    }
}

/* solve_batch(rho_index, settings, polish, shift, X0, q, r, warm, x, u, ints,
 * reals): one tiny_solve per row of X0 (k, n), the GIL released for the whole loop
 * (tiny_solve checks each x0: an infeasible one's status is primal infeasible); q, r
 * (k, N, n), (k, N-1, m) per-state linear costs or None (the bound ones); warm None
 * (cold starts at rho_index) or a tuple of the per-state arrays of BATCH_WARM_ARRAYS, an
 * int32 (k, 2) of rho_index, has_solution and, with polish, a (k, active_len + 1) of the
 * polish's last verified sets (tiny_polish_workspace.verified; None without polish) (read
 * and written; shift: tiny_shift a state that has a solution). Outputs: x (k, N, n), u (k, N-1, m), ints (k, 7) int32 (rc,
 * status, iterations, rho_index, rho_switches, polished, polish_attempts), reals (k, 2)
 * (primal, dual residual). The verbose log is off. */
static PyObject *Core_solve_batch(CoreObject *self, PyObject *args)
{
    static const char *warm_names[NUM_WARM + 1] = {BATCH_WARM_ARRAYS(FIELD_NAME) "warm state"};
    tiny_settings st;
    batch_job job;
    int rho_index, polish, shift, nviews = 0, ok = 0, j;
    PyObject *dict, *x0o, *qo, *ro, *warmo, *xo, *uo, *into, *realo;
    Py_buffer views[7 + NUM_WARM + 2];   /* X0, q, r, x, u, ints, reals, the warm arrays, warm
                                          * state, warm verified sets */
    Py_ssize_t k, lx, lu;
    if (self->caches == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "Core is not initialised");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "iO!ppOOOOOOOO", &rho_index, &PyDict_Type, &dict, &polish,
                          &shift, &x0o, &qo, &ro, &warmo, &xo, &uo, &into, &realo))
        return NULL;
    if (read_settings(self, dict, rho_index, 0, &st) != 0) return NULL;
    if (polish && !self->polish_bound) {
        PyErr_SetString(PyExc_RuntimeError, "polish arrays are not bound");
        return NULL;
    }
    {
        const int n = self->data.model.n, m = self->data.model.m, N = self->data.model.N;
        const int px = self->px, pu = self->pu;
        const int kx = self->data.x_cones.num_cones ? N : 0;
        const int ku = self->data.u_cones.num_cones ? N - 1 : 0;
        const Py_ssize_t wlen[NUM_WARM] = {BATCH_WARM_ARRAYS(WARM_COUNT)};
        k = PyObject_Length(x0o);   /* rows; X0 must then hold k * n numbers */
        if (k < 0) return NULL;
        lx = (Py_ssize_t)N * n;
        lu = (Py_ssize_t)(N - 1) * m;
        memset(&job, 0, sizeof(job));
        job.count = k;
        job.home = rho_index;
        job.polish = polish;
        job.shift = shift;
#define VIEW(obj, cnt, kind, wr, what, dst) \
        if (batch_view(obj, &views[nviews], cnt, kind, wr, what) != 0) goto done; \
        dst = views[nviews++].buf;
        VIEW(x0o, k * n, 'd', 0, "X0", job.x0)
        if ((qo == Py_None) != (ro == Py_None)) {
            PyErr_SetString(PyExc_TypeError, "q and r: both arrays or both None");
            goto done;
        }
        if (qo != Py_None) {
            VIEW(qo, k * lx, 'd', 0, "q", job.q)
            VIEW(ro, k * lu, 'd', 0, "r", job.r)
        }
        VIEW(xo, k * lx, 'd', 1, "x", job.x)
        VIEW(uo, k * lu, 'd', 1, "u", job.u)
        VIEW(into, k * BATCH_INTS, 'i', 1, "ints", job.ints)
        VIEW(realo, k * BATCH_REALS, 'd', 1, "reals", job.reals)
        if (warmo != Py_None) {
            PyObject *items[NUM_WARM + 2];
            if (fetch_seq(warmo, NUM_WARM + 2, items, "warm") != 0) goto done;
            for (j = 0; j < NUM_WARM; ++j) {
                VIEW(items[j], k * wlen[j], 'd', 1, warm_names[j], job.warm[j])
            }
            VIEW(items[NUM_WARM], 2 * k, 'i', 1, warm_names[NUM_WARM], job.warm_ints)
            if (polish) {
                VIEW(items[NUM_WARM + 1], k * (self->pw.active_len + 1), 'B', 1,
                     "warm verified set", job.verified)
            }
            for (j = 0; j < k; ++j) {
                if (job.warm_ints[2 * j] < 0 || job.warm_ints[2 * j] >= self->data.num_caches) {
                    PyErr_SetString(PyExc_ValueError, "warm state: rho_index out of range");
                    goto done;
                }
            }
        }
#undef VIEW
    }
    Py_BEGIN_ALLOW_THREADS
    run_batch(self, &st, &job);
    Py_END_ALLOW_THREADS
    ok = 1;
done:
    for (j = 0; j < nviews; ++j) PyBuffer_Release(&views[j]);
    if (!ok) return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef Core_methods[] = {
    {"bind_polish", (PyCFunction)Core_bind_polish, METH_VARARGS,
     "bind_polish(arrays): bind the polishing arrays (tinympc.workspace.PolishArrays)."},
    {"polish", (PyCFunction)Core_polish, METH_VARARGS,
     "polish(rho, (sigma, delta, tol, refine_iter, repairs), guess) -> (verified, "
     "factorizations, primal, dual, sign_violation, grad_scale, primal_relative, "
     "dual_relative, sign_relative): tiny_polish."},
    {"solve", (PyCFunction)Core_solve, METH_VARARGS,
     "solve(rho_index, settings, verbose, polish) -> (rc, status, iterations, r_pri, r_dua, "
     "rho_index, switches, polished, polish_attempts, factorizations, x0_feasible)\n\nRun "
     "tiny_solve on "
     "the bound arrays; settings: a dict with the names of settings_fields()."},
    {"solve_batch", (PyCFunction)Core_solve_batch, METH_VARARGS,
     "solve_batch(rho_index, settings, polish, shift, X0, q, r, warm, x, u, ints, "
     "reals): one tiny_solve per initial state, the GIL released (tinympc/batch.py)."},
    {"shift", (PyCFunction)Core_shift, METH_NOARGS, "tiny_shift on the bound workspace."},
    {"x0_violation", (PyCFunction)Core_x0_violation, METH_NOARGS,
     "x0_violation() -> float: tiny_x0_violation of the bound x0 (<= 0: inside)."},
    {"reset", (PyCFunction)Core_reset, METH_NOARGS, "tiny_reset on the bound workspace."},
    {"copies", (PyCFunction)Core_copies, METH_NOARGS,
     "copies() -> ((kinds of the states' copies), (of the inputs')): tiny_sides."},
    {"project", (PyCFunction)Core_project, METH_VARARGS,
     "project(side, copy, k, v, z, nu) -> rc: the copy's kind's projection at stage k "
     "(side: 0 states, 1 inputs)."},
    {"violation", (PyCFunction)Core_violation, METH_VARARGS,
     "violation(side, copy, k, v) -> float: the copy's kind's violation at stage k."},
    {"support_bound", (PyCFunction)Core_support_bound, METH_VARARGS,
     "support_bound(side, copy, k, d, nu_step, tol) -> float: the copy's kind's support "
     "bound at stage k."},
    {NULL, NULL, 0, NULL}};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "tinympc._core.Core",
    .tp_basicsize = sizeof(CoreObject),
    .tp_dealloc = (destructor)Core_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Core(dims, model, x_sets, u_sets, cache_rho, cache_k_conv, cache_arrays, "
              "workspace)\n\nBinding of the C core to Python-owned float64 arrays "
              "(see tinympc/engine/c_engine.py).",
    .tp_methods = Core_methods,
    .tp_init = (initproc)Core_init,
    .tp_new = PyType_GenericNew,
};

/* riccati_caches((n, m, N), model, rhos_x, rhos_u, tol, K, C1, Pf, P) -> (k_conv, ...): the
 * Riccati caches of every rho pair (tiny_riccati_cache), written into K (len(rhos)*(N-1), m,
 * n), C1 (len(rhos)*(N-1), m, m), Pf (len(rhos)*(N-1), n), P (len(rhos), n, n: P_last), one
 * rho after the other, each at
 * its stages' places (stages k_conv..N-2); model a dict by the C names as for Core().  The
 * views are held by a Core struct on the stack only for this call. */
static PyObject *riccati_caches(PyObject *mod, PyObject *args)
{
    int n, m, N, S, ok = 1;
    double tol;
    PyObject *model, *rhos_x, *rhos_u, *Ko, *C1o, *Pfo, *Po, *kconv = NULL, *result = NULL;
    CoreObject tmp, *self = &tmp;
    double *K, *C1, *Pf, *Pl, *scratch = NULL;
    Py_ssize_t nc, i, L;
    (void)mod;
    memset(&tmp, 0, sizeof(tmp));
    if (!PyArg_ParseTuple(args, "(iii)OOOdOOOO", &n, &m, &N, &model, &rhos_x, &rhos_u, &tol,
                          &Ko, &C1o, &Pfo, &Po))
        return NULL;
    if (n < 1 || m < 1 || N < 2 || !PyDict_Check(model) || !PyTuple_Check(rhos_x)
        || !PyTuple_Check(rhos_u) || PyTuple_GET_SIZE(rhos_x) != PyTuple_GET_SIZE(rhos_u)) {
        PyErr_SetString(PyExc_ValueError, "riccati_caches: bad dimensions, model or rhos");
        return NULL;
    }
    self->data.model.n = n;
    self->data.model.m = m;
    self->data.model.N = N;
    if ((S = model_stages(model, n, N)) < 0) goto fail;
    self->data.model.S = S;
    TINY_MODEL_ARRAYS(TAKE_MODEL)
    nc = PyTuple_GET_SIZE(rhos_x);
    L = N - 1;
    if (!(K = take(self, Ko, nc * L * m * n, 1, "K"))) goto fail;
    if (!(C1 = take(self, C1o, nc * L * m * m, 1, "C1"))) goto fail;
    if (!(Pf = take(self, Pfo, nc * L * n, 1, "Pf"))) goto fail;
    if (!(Pl = take(self, Po, nc * n * n, 1, "P"))) goto fail;
    scratch = PyMem_Calloc((size_t)TINY_RICCATI_SCRATCH(n, m), sizeof(double));
    if (!scratch || !(kconv = PyTuple_New(nc))) {
        if (!scratch) PyErr_NoMemory();
        goto fail;
    }
    for (i = 0; i < nc && ok; ++i) {
        const double rx = PyFloat_AsDouble(PyTuple_GET_ITEM(rhos_x, i));
        const double ru = PyFloat_AsDouble(PyTuple_GET_ITEM(rhos_u, i));
        PyObject *kc;
        if (PyErr_Occurred()) goto fail;
        Py_BEGIN_ALLOW_THREADS
        ok = tiny_riccati_cache(&self->data.model, rx, ru, tol, K + i * L * m * n,
                                C1 + i * L * m * m, Pf + i * L * n, Pl + i * n * n, scratch);
        Py_END_ALLOW_THREADS
        if (!ok) break;
        if (!(kc = PyLong_FromLong(ok - 1))) goto fail;
        PyTuple_SET_ITEM(kconv, i, kc);
    }
    if (!ok) {
        PyErr_SetString(PyExc_ValueError, "R_k + rho I + B_k'P B_k is not positive definite");
        goto fail;
    }
    result = kconv;
    kconv = NULL;
fail:
    Py_XDECREF(kconv);
    PyMem_Free(scratch);
    release_all(self);
    return result;
}

/* project_stages((K, d, p), lower, upper, G, h, v, z) -> None: z[k] = the projection
 * (tiny_project) of v[k] onto stage k of the sets {lower <= z <= upper, G z <= h} (arrays as
 * in TINY_SETS_ARRAYS), for every stage; a stage whose set the projection finds empty gets
 * NaN in z[k] (tinympc.sets.StageSets._check_nonempty). */
static PyObject *project_stages(PyObject *mod, PyObject *args)
{
    int K, d, p, k, i, taken;
    PyObject *obj[6];
    Py_buffer b[6];
    Py_ssize_t count[6];
    tiny_sets sets;
    double *scratch = NULL, *nu, *z;
    PyObject *result = NULL;
    (void)mod;
    if (!PyArg_ParseTuple(args, "(iii)OOOOOO", &K, &d, &p, &obj[0], &obj[1], &obj[2], &obj[3],
                          &obj[4], &obj[5]))
        return NULL;
    if (K < 0 || d < 1 || p < 0) {
        PyErr_SetString(PyExc_ValueError, "project_stages: bad dimensions");
        return NULL;
    }
    count[0] = count[1] = count[4] = count[5] = (Py_ssize_t)K * d;
    count[2] = (Py_ssize_t)K * p * d;
    count[3] = (Py_ssize_t)K * p;
    for (taken = 0; taken < 6; ++taken) {
        static const char *what[6] = {"lower", "upper", "G", "h", "v", "z"};
        if (batch_view(obj[taken], &b[taken], count[taken], 'd', taken == 5, what[taken]) != 0)
            goto fail;
    }
    /* the projection's scratch, then its multipliers */
    scratch = PyMem_Calloc((size_t)TINY_PROJECT_SCRATCH(d, p) + (size_t)p + 1, sizeof(double));
    if (!scratch) {
        PyErr_NoMemory();
        goto fail;
    }
    nu = scratch + TINY_PROJECT_SCRATCH(d, p);
    z = (double *)b[5].buf;
    sets.stages = K;
    sets.dim = d;
    sets.num_halfspaces = p;
    sets.lower = (const double *)b[0].buf;
    sets.upper = (const double *)b[1].buf;
    sets.G = (const double *)b[2].buf;
    sets.h = (const double *)b[3].buf;
    for (k = 0; k < K; ++k)
        if (tiny_project(&sets, k, (const double *)b[4].buf + (long)k * d, z + (long)k * d, nu,
                         scratch) != TINY_OK)
            for (i = 0; i < d; ++i) z[(long)k * d + i] = NAN;
    Py_INCREF(Py_None);
    result = Py_None;
fail:
    PyMem_Free(scratch);
    while (taken-- > 0) PyBuffer_Release(&b[taken]);
    return result;
}

/* warm_fields() -> the names of BATCH_WARM_ARRAYS (tinympc.batch.WARM_FIELDS). */
static PyObject *warm_fields(PyObject *mod, PyObject *noargs)
{
    static const char *names[] = {BATCH_WARM_ARRAYS(FIELD_NAME)};
    (void)mod;
    (void)noargs;
    return layout_tuple(names, NULL, (Py_ssize_t)(sizeof(names) / sizeof(names[0])));
}

static PyMethodDef module_methods[] = {
    {"warm_fields", warm_fields, METH_NOARGS,
     "warm_fields() -> the per-state arrays solve_batch keeps for a warm start, in its order "
     "(BATCH_WARM_ARRAYS)."},
    {"model_fields", model_fields, METH_NOARGS,
     "model_fields() -> the model arrays Core() takes by name (TINY_MODEL_ARRAYS)."},
    {"cache_layout", cache_layout, METH_VARARGS,
     "cache_layout(n, m) -> ((name, numbers per stage entry), ...): the arrays of a Riccati "
     "cache Core() takes, in this order (TINY_CACHE_ARRAYS)."},
    {"sets_fields", sets_fields, METH_NOARGS,
     "sets_fields() -> the constraint-set arrays Core() takes by name (TINY_SETS_ARRAYS)."},
    {"settings_fields", settings_fields, METH_NOARGS,
     "settings_fields() -> the setting names Core.solve takes (TINY_SETTINGS_NUMBERS of "
     "tinympc_core.h)."},
    {"workspace_layout", workspace_layout, METH_VARARGS,
     "workspace_layout(n, m, N, px, pu, x_cones=False, u_cones=False) -> ((name, count), "
     "...): the workspace arrays in "
     "the order Core() takes them (TINY_WORKSPACE_ARRAYS of tinympc_core.h)."},
    {"project_stages", project_stages, METH_VARARGS,
     "project_stages((K, d, p), lower, upper, G, h, v, z) -> None: z[k] = the projection of "
     "v[k] onto stage k's box and halfspaces (tiny_project); NaN where it finds the set empty."},
    {"riccati_caches", riccati_caches, METH_VARARGS,
     "riccati_caches((n, m, N), model, rhos_x, rhos_u, tol, K, C1, Pf, P) -> (k_conv, ...): the "
     "Riccati caches of every rho pair (tiny_riccati_cache of tinympc_core.h) into K, C1, Pf."},
    {"polish_layout", polish_layout, METH_VARARGS,
     "polish_layout(n, m, N, px, pu) -> ((name, count, C type), ...): the "
     "polishing arrays (TINY_POLISH_ARRAYS of tinympc_core.h; tiny_float or tiny_mask)."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef coremodule = {
    PyModuleDef_HEAD_INIT, "tinympc._core",
    "The compiled C99 core of tinympc (tinympc/csrc/tinympc_core.c).", -1, module_methods,
    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__core(void)
{
    PyObject *mod;
    if (PyType_Ready(&CoreType) < 0) return NULL;
    mod = PyModule_Create(&coremodule);
    if (mod == NULL) return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(mod, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(&CoreType);
        Py_DECREF(mod);
        return NULL;
    }
    if (PyModule_AddIntConstant(mod, "SOLVED", TINY_SOLVED) < 0 ||
        PyModule_AddIntConstant(mod, "MAX_ITER_REACHED", TINY_MAX_ITER_REACHED) < 0 ||
        PyModule_AddIntConstant(mod, "TIME_LIMIT_REACHED", TINY_TIME_LIMIT_REACHED) < 0 ||
        PyModule_AddIntConstant(mod, "PRIMAL_INFEASIBLE", TINY_PRIMAL_INFEASIBLE) < 0 ||
        PyModule_AddIntConstant(mod, "ERROR_EMPTY_SET", TINY_ERROR_EMPTY_SET) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
