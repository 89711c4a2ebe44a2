/*
 * plantsim._fmi_fast: one Python call per FMU step instead of three ctypes calls.
 *
 * FMPy loads the FMU's shared library and instantiates it; this module only receives the
 * addresses of the already-resolved fmi2SetReal / fmi2DoStep / fmi2GetReal functions, the
 * component pointers and the (ctypes-owned) buffers, and makes the three FMI calls from C.
 * It allocates nothing per step, holds no FMU state and never outlives the Python objects that
 * own the memory it points to (the caller keeps them alive).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stddef.h>

typedef int (*set_real_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get_real_t)(void *, const unsigned int *, size_t, double *);
typedef int (*do_step_t)(void *, double, double, int);

typedef struct {
    set_real_t set_real;
    do_step_t do_step;
    get_real_t get_real;
    void **components;          /* n components */
    const unsigned int *vr_in;  /* n_in value references */
    size_t n_in;
    const unsigned int *vr_out; /* n_out value references */
    size_t n_out;
    const double *in;           /* n * n_in inputs, instance-major */
    double *out;                /* n * n_out outputs, instance-major */
    const long long *steps;     /* n step counters (time = steps[i] * dt) */
    int *status;                /* n statuses written by step_all */
    Py_ssize_t n;
    double dt;
} Stepper;

static void stepper_free(PyObject *capsule) {
    Stepper *s = (Stepper *)PyCapsule_GetPointer(capsule, "plantsim.Stepper");
    PyMem_Free(s);
}

static void *as_ptr(PyObject *o) { return PyLong_AsVoidPtr(o); }

/* make(set_real, do_step, get_real, components, vr_in, n_in, vr_out, n_out, in, out, steps,
 *      status, n, dt) -> capsule; every pointer argument is an integer address. */
static PyObject *make(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 14) {
        PyErr_SetString(PyExc_TypeError, "make() takes 14 arguments");
        return NULL;
    }
    Stepper *s = (Stepper *)PyMem_Calloc(1, sizeof(Stepper));
    if (!s) return PyErr_NoMemory();
    s->set_real = (set_real_t)as_ptr(args[0]);
    s->do_step = (do_step_t)as_ptr(args[1]);
    s->get_real = (get_real_t)as_ptr(args[2]);
    s->components = (void **)as_ptr(args[3]);
    s->vr_in = (const unsigned int *)as_ptr(args[4]);
    s->n_in = (size_t)PyLong_AsSize_t(args[5]);
    s->vr_out = (const unsigned int *)as_ptr(args[6]);
    s->n_out = (size_t)PyLong_AsSize_t(args[7]);
    s->in = (const double *)as_ptr(args[8]);
    s->out = (double *)as_ptr(args[9]);
    s->steps = (const long long *)as_ptr(args[10]);
    s->status = (int *)as_ptr(args[11]);
    s->n = PyLong_AsSsize_t(args[12]);
    s->dt = PyFloat_AsDouble(args[13]);
    if (PyErr_Occurred()) {
        PyMem_Free(s);
        return NULL;
    }
    if (!s->set_real || !s->do_step || !s->get_real || !s->components || s->n < 1) {
        PyMem_Free(s);
        PyErr_SetString(PyExc_ValueError, "make(): null function, component or n < 1");
        return NULL;
    }
    return PyCapsule_New(s, "plantsim.Stepper", stepper_free);
}

/* One instance: setReal, doStep, getReal; returns the first non-OK (> fmi2Warning) status
 * shifted by the call (10 + status for setReal, 20 + for doStep, 30 + for getReal), else 0. */
static int step_one(const Stepper *s, Py_ssize_t i) {
    void *c = s->components[i];
    int st = s->set_real(c, s->vr_in, s->n_in, s->in + (size_t)i * s->n_in);
    if (st > 1) return 10 + st;
    st = s->do_step(c, (double)s->steps[i] * s->dt, s->dt, 1);
    if (st > 1) return 20 + st;
    st = s->get_real(c, s->vr_out, s->n_out, s->out + (size_t)i * s->n_out);
    if (st > 1) return 30 + st;
    return 0;
}

/* step(capsule, i) -> code of instance i (see step_one). */
static PyObject *step(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "step() takes 2 arguments");
        return NULL;
    }
    const Stepper *s = (const Stepper *)PyCapsule_GetPointer(args[0], "plantsim.Stepper");
    if (!s) return NULL;
    Py_ssize_t i = PyLong_AsSsize_t(args[1]);
    if (i < 0 || i >= s->n) {
        if (!PyErr_Occurred()) PyErr_SetString(PyExc_IndexError, "instance index out of range");
        return NULL;
    }
    return PyLong_FromLong(step_one(s, i));
}

/* step_all(capsule) -> number of failed instances; status[i] holds each code. Every instance
 * steps, whatever happens to the others. */
static PyObject *step_all(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "step_all() takes 1 argument");
        return NULL;
    }
    const Stepper *s = (const Stepper *)PyCapsule_GetPointer(args[0], "plantsim.Stepper");
    if (!s) return NULL;
    long failed = 0;
    for (Py_ssize_t i = 0; i < s->n; i++) {
        s->status[i] = step_one(s, i);
        failed += s->status[i] != 0;
    }
    return PyLong_FromLong(failed);
}

static PyMethodDef methods[] = {
    {"make", (PyCFunction)(void (*)(void))make, METH_FASTCALL, "Bind FMI functions and buffers."},
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, "Step one instance."},
    {"step_all", (PyCFunction)(void (*)(void))step_all, METH_FASTCALL, "Step every instance."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fmi_fast",
    "Make the three FMI calls of one co-simulation step from C (see fmu_plant.py).", -1, methods,
};

PyMODINIT_FUNC PyInit__fmi_fast(void) { return PyModule_Create(&module); }
