/*
 * controllers._mlp_fast: the forward and backward passes of BatchedPPO's stacked MLPs in C.
 *
 * BatchedPPO's StackedMLP (controllers/batched/mlp.py) holds the policy and value MLPs of S
 * agents as 2S independent nets, layer k of all of them one float32 array (2S, in_k, out_k), and runs PPO's
 * minibatch update on all of them at once. With torch, each layer is one batched product plus
 * separate elementwise passes (bias, tanh, tanh's derivative, bias sums) over arrays of
 * 2S x B x H floats, each pass a trip through memory. The kernels (controllers/_mlp_kernels.h) do
 * each net in one sweep of register tiles with the bias, tanh or tanh' applied before a tile is
 * stored.
 *
 * Portable build, per-CPU speed: the package is built at the compiler's default target (no
 * -march flag), and the kernels are compiled once per instruction-set path, each for its own
 * target (controllers/_mlp_generic.c, _mlp_avx2.c, _mlp_avx512.c). Which paths this CPU can run
 * is asked at run time (cpuid through __builtin_cpu_supports, which also checks that the OS saves
 * the wide registers); paths() lists them fastest first and a plan is made on one of them. The
 * generic path is always built and always runs. Results are bit for bit the same for the same
 * binary and path; between paths they differ by rounding.
 *
 * This file is the Python glue: the plan (every buffer's address, made once per stack and batch
 * size, see controllers/_mlp_plan.h), forward(plan), backward(plan), paths(), path_of(plan).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <string.h>

#include "_mlp_plan.h"

typedef struct {
    const char *name;
    int (*runs)(void);
    mlp_net_fn forward_net, backward_net;
} Path;

#ifdef MLP_X86
static int runs_avx512(void) {
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx2") &&
           __builtin_cpu_supports("fma");
}
static int runs_avx2(void) {
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
}
#endif
static int runs_always(void) { return 1; }

/* fastest first */
static const Path PATHS[] = {
#ifdef MLP_X86
    {"avx512", runs_avx512, mlp_forward_net_avx512, mlp_backward_net_avx512},
    {"avx2", runs_avx2, mlp_forward_net_avx2, mlp_backward_net_avx2},
#endif
    {"generic", runs_always, mlp_forward_net_generic, mlp_backward_net_generic},
};

static const Path *best_path(void) {
    for (size_t i = 0; i < sizeof(PATHS) / sizeof(PATHS[0]); i++)
        if (PATHS[i].runs()) return &PATHS[i];
    return &PATHS[sizeof(PATHS) / sizeof(PATHS[0]) - 1];
}

/* "name, name, ...": the paths this CPU runs (only_running) or every path built */
static void path_names(char *buf, size_t size, int only_running) {
    buf[0] = '\0';
    for (size_t i = 0; i < sizeof(PATHS) / sizeof(PATHS[0]); i++)
        if (!only_running || PATHS[i].runs()) {
            if (buf[0]) strncat(buf, ", ", size - strlen(buf) - 1);
            strncat(buf, PATHS[i].name, size - strlen(buf) - 1);
        }
}

static const Path *find_path(PyObject *name) {
    const char *s = PyUnicode_AsUTF8(name);
    if (!s) return NULL;
    char names[128];
    for (size_t i = 0; i < sizeof(PATHS) / sizeof(PATHS[0]); i++)
        if (!strcmp(PATHS[i].name, s)) {
            if (PATHS[i].runs()) return &PATHS[i];
            path_names(names, sizeof names, 1);
            PyErr_Format(PyExc_ValueError,
                         "the C kernels' path '%s' needs instructions this CPU does not report; "
                         "it runs: %s",
                         s, names);
            return NULL;
        }
    path_names(names, sizeof names, 0);
    PyErr_Format(PyExc_ValueError, "unknown C kernels' path '%s'; built: %s", s, names);
    return NULL;
}

static const char *CAPSULE = "controllers.MLPPlan";

static void plan_free(PyObject *capsule) {
    MlpPlan *p = (MlpPlan *)PyCapsule_GetPointer(capsule, CAPSULE);
    if (p) {
        PyMem_Free(p->WT);
        PyMem_Free(p);
    }
}

/* make(sizes, n_u, nets, B, addresses, path=None) -> plan, on the named path (default: the best
 * one this CPU runs). sizes = (n_0, n_1, ..., n_L); addresses (ints)
 * in this order: x, W_0..W_{L-1}, b_0..b_{L-1}, Wh, bh, h_0..h_{L-1}, out, gT,
 * gW_0..gW_{L-1}, gb_0..gb_{L-1}, gWh, gbh, g_0..g_{L-1}. The caller keeps the buffers alive
 * and sized as the layout above says (controllers/batched/mlp.py does, and checks). */
static PyObject *make(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs < 5 || nargs > 6 || !PyTuple_Check(args[0]) || !PyTuple_Check(args[4]) ||
        (nargs == 6 && args[5] != Py_None && !PyUnicode_Check(args[5]))) {
        PyErr_SetString(PyExc_TypeError,
                        "make(sizes: tuple, n_u, nets, B, addresses: tuple, path: str | None)");
        return NULL;
    }
    const Path *path = nargs == 6 && args[5] != Py_None ? find_path(args[5]) : best_path();
    if (!path) return NULL;
    Py_ssize_t ns = PyTuple_GET_SIZE(args[0]);
    if (ns < 2 || ns > MAXL + 1) {
        PyErr_Format(PyExc_ValueError, "sizes needs 2..%d entries (input, hidden...), got %zd",
                     MAXL + 1, ns);
        return NULL;
    }
    MlpPlan *p = (MlpPlan *)PyMem_Calloc(1, sizeof(MlpPlan));
    if (!p) return PyErr_NoMemory();
    p->L = (int)ns - 1;
    int maxw = 0;
    for (Py_ssize_t i = 0; i < ns; i++) {
        long v = PyLong_AsLong(PyTuple_GET_ITEM(args[0], i));
        if (v < 1 || v > 1 << 20 || (i > 0 && v % MLP_WIDTH)) {
            if (!PyErr_Occurred())
                PyErr_Format(PyExc_ValueError,
                             "size %zd is %ld: sizes must be positive, hidden ones multiples "
                             "of %d",
                             i, v, MLP_WIDTH);
            PyMem_Free(p);
            return NULL;
        }
        p->n[i] = (int)v;
    }
    for (int k = 0; k < p->L; k++)
        if (p->n[k] * p->n[k + 1] > maxw) maxw = p->n[k] * p->n[k + 1];
    p->n_u = (int)PyLong_AsLong(args[1]);
    p->nets = (int)PyLong_AsLong(args[2]);
    p->B = (int)PyLong_AsLong(args[3]);
    if (PyErr_Occurred() || p->n_u < 1 || p->nets < 1 || p->B < 1) {
        if (!PyErr_Occurred())
            PyErr_Format(PyExc_ValueError, "n_u, nets and B must be positive, got %d, %d, %d",
                         p->n_u, p->nets, p->B);
        PyMem_Free(p);
        return NULL;
    }
    const int L = p->L;
    float **slots[4 * MAXL + 8];
    int m = 0;
    slots[m++] = &p->x;
    for (int k = 0; k < L; k++) slots[m++] = &p->W[k];
    for (int k = 0; k < L; k++) slots[m++] = &p->b[k];
    slots[m++] = &p->Wh;
    slots[m++] = &p->bh;
    for (int k = 0; k < L; k++) slots[m++] = &p->h[k];
    slots[m++] = &p->out;
    slots[m++] = &p->gT;
    for (int k = 0; k < L; k++) slots[m++] = &p->gW[k];
    for (int k = 0; k < L; k++) slots[m++] = &p->gb[k];
    slots[m++] = &p->gWh;
    slots[m++] = &p->gbh;
    for (int k = 0; k < L; k++) slots[m++] = &p->g[k];
    if (PyTuple_GET_SIZE(args[4]) != m) {
        PyErr_Format(PyExc_ValueError, "need %d addresses for %d layers, got %zd", m, L,
                     PyTuple_GET_SIZE(args[4]));
        PyMem_Free(p);
        return NULL;
    }
    for (int i = 0; i < m; i++) {
        void *a = PyLong_AsVoidPtr(PyTuple_GET_ITEM(args[4], i));
        if (!a) {
            if (!PyErr_Occurred()) PyErr_Format(PyExc_ValueError, "address %d is NULL", i);
            PyMem_Free(p);
            return NULL;
        }
        *slots[i] = (float *)a;
    }
    p->path = path->name;
    p->forward_net = path->forward_net;
    p->backward_net = path->backward_net;
    p->WT = (float *)PyMem_Malloc((size_t)maxw * sizeof(float));
    if (!p->WT) {
        PyMem_Free(p);
        return PyErr_NoMemory();
    }
    PyObject *cap = PyCapsule_New(p, CAPSULE, plan_free);
    if (!cap) {
        PyMem_Free(p->WT);
        PyMem_Free(p);
    }
    return cap;
}

static MlpPlan *get_plan(PyObject *o) { return (MlpPlan *)PyCapsule_GetPointer(o, CAPSULE); }

static PyObject *py_forward(PyObject *self, PyObject *plan) {
    (void)self;
    MlpPlan *p = get_plan(plan);
    if (!p) return NULL;
    for (int s = 0; s < p->nets; s++) p->forward_net(p, s);
    Py_RETURN_NONE;
}

static PyObject *py_backward(PyObject *self, PyObject *plan) {
    (void)self;
    MlpPlan *p = get_plan(plan);
    if (!p) return NULL;
    for (int s = 0; s < p->nets; s++) p->backward_net(p, s);
    Py_RETURN_NONE;
}

static PyObject *py_paths(PyObject *self, PyObject *unused) {
    (void)self;
    (void)unused;
    const size_t n_paths = sizeof(PATHS) / sizeof(PATHS[0]);
    Py_ssize_t n = 0;
    for (size_t i = 0; i < n_paths; i++) n += PATHS[i].runs() ? 1 : 0;
    PyObject *out = PyTuple_New(n);
    if (!out) return NULL;
    for (size_t i = 0, k = 0; i < n_paths; i++)
        if (PATHS[i].runs()) {
            PyObject *name = PyUnicode_FromString(PATHS[i].name);
            if (!name) {
                Py_DECREF(out);
                return NULL;
            }
            PyTuple_SET_ITEM(out, (Py_ssize_t)k++, name);
        }
    return out;
}

static PyObject *py_path_of(PyObject *self, PyObject *plan) {
    (void)self;
    MlpPlan *p = get_plan(plan);
    return p ? PyUnicode_FromString(p->path) : NULL;
}

static PyMethodDef methods[] = {
    {"make", (PyCFunction)(void (*)(void))make, METH_FASTCALL,
     "make(sizes, n_u, nets, B, addresses, path=None) -> plan (path: one of paths(); None: "
     "the first)"},
    {"paths", py_paths, METH_NOARGS,
     "paths() -> the instruction-set paths this CPU runs, fastest first (generic is always last)"},
    {"path_of", py_path_of, METH_O, "path_of(plan) -> the path a plan runs on"},
    {"forward", py_forward, METH_O, "forward(plan): hidden activations and head outputs"},
    {"backward", py_backward, METH_O, "backward(plan): every parameter's gradient from gT"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_mlp_fast",
    "BatchedPPO's stacked MLPs, forward and backward, in C (see controllers/batched/mlp.py).\n\n"
    "One copy of the kernels (controllers/_mlp_kernels.h) is compiled per instruction-set path;\n"
    "paths() lists those this CPU runs, fastest first; make() picks the first by default.", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__mlp_fast(void) { return PyModule_Create(&module); }
