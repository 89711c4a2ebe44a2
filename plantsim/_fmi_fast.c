/*
 * plantsim._fmi_fast: one Python call per FMU step instead of three ctypes calls.
 *
 * FMPy loads the FMU's shared library and instantiates it; this module only receives the
 * addresses of the already-resolved fmi2SetReal / fmi2DoStep / fmi2GetReal functions, the
 * component pointers and the (ctypes-owned) buffers, and makes the three FMI calls from C.
 * Optionally (bind_reset) it also makes the six calls of a reset to a given state
 * (fmi2Reset, parameters, states, fmi2SetupExperiment, enter/exit initialization) for a list of
 * instances in one Python call (reset_some).
 * It allocates nothing per step, holds no FMU state and never outlives the Python objects that
 * own the memory it points to (the caller keeps them alive).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stddef.h>
#include <string.h>

typedef int (*set_real_t)(void *, const unsigned int *, size_t, const double *);
typedef int (*get_real_t)(void *, const unsigned int *, size_t, double *);
typedef int (*do_step_t)(void *, double, double, int);
typedef int (*component_fn_t)(void *); /* fmi2Reset, fmi2Enter/ExitInitializationMode */
typedef int (*setup_experiment_t)(void *, int, double, double, int, double);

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
    /* bound by bind_reset (NULL until then): the reset sequence of FMUPlantBatch._initialize */
    component_fn_t reset;
    setup_experiment_t setup_experiment;
    component_fn_t enter_init;
    component_fn_t exit_init;
    const unsigned int *vr_par; /* n_par parameter value references, applied at every reset */
    const double *val_par;      /* their values */
    size_t n_par;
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

/* bind_reset(capsule, reset, setup_experiment, enter_init, exit_init, vr_par, val_par, n_par)
 * -> None: the functions and parameters reset_some needs (integer addresses; vr_par and val_par
 * may be 0 when n_par is 0). */
static PyObject *bind_reset(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "bind_reset() takes 8 arguments");
        return NULL;
    }
    Stepper *s = (Stepper *)PyCapsule_GetPointer(args[0], "plantsim.Stepper");
    if (!s) return NULL;
    component_fn_t reset = (component_fn_t)as_ptr(args[1]);
    setup_experiment_t setup = (setup_experiment_t)as_ptr(args[2]);
    component_fn_t enter = (component_fn_t)as_ptr(args[3]);
    component_fn_t exit_ = (component_fn_t)as_ptr(args[4]);
    const unsigned int *vr_par = (const unsigned int *)as_ptr(args[5]);
    const double *val_par = (const double *)as_ptr(args[6]);
    size_t n_par = (size_t)PyLong_AsSize_t(args[7]);
    if (PyErr_Occurred()) return NULL;
    if (!reset || !setup || !enter || !exit_ || (n_par && (!vr_par || !val_par))) {
        PyErr_SetString(PyExc_ValueError, "bind_reset(): null function or parameter buffer");
        return NULL;
    }
    s->reset = reset;
    s->setup_experiment = setup;
    s->enter_init = enter;
    s->exit_init = exit_;
    s->vr_par = vr_par;
    s->val_par = val_par;
    s->n_par = n_par;
    Py_RETURN_NONE;
}

/* Reset instance i to the state x0 (n_out values): copy x0 into its output row, then
 * fmi2Reset, parameters, states (from that row), fmi2SetupExperiment(no tolerance, t = 0, no
 * stop time), enter and exit initialization. Returns 0, or the first non-OK (> fmi2Warning)
 * status shifted by the call: 10 + status for fmi2SetReal (parameters or states), 40 + for
 * fmi2Reset, 60 + for fmi2SetupExperiment, 70 + for fmi2EnterInitializationMode, 80 + for
 * fmi2ExitInitializationMode. */
static int reset_one(const Stepper *s, Py_ssize_t i, const double *x0) {
    void *c = s->components[i];
    double *x = s->out + (size_t)i * s->n_out;
    memcpy(x, x0, s->n_out * sizeof(double));
    int st = s->reset(c);
    if (st > 1) return 40 + st;
    if (s->n_par) {
        st = s->set_real(c, s->vr_par, s->n_par, s->val_par);
        if (st > 1) return 10 + st;
    }
    st = s->set_real(c, s->vr_out, s->n_out, x);
    if (st > 1) return 10 + st;
    st = s->setup_experiment(c, 0, 0.0, 0.0, 0, 0.0);
    if (st > 1) return 60 + st;
    st = s->enter_init(c);
    if (st > 1) return 70 + st;
    st = s->exit_init(c);
    if (st > 1) return 80 + st;
    return 0;
}

/* reset_some(capsule, index, k, x0) -> (position, code): reset instances index[0..k-1]
 * (int64 addresses) in that order to the rows of x0 (k * n_out doubles, row-major), stopping at
 * the first failure: (p, code of reset_one) for the failing position p, (-1, 0) if all succeed. */
static PyObject *reset_some(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
    (void)self;
    if (nargs != 4) {
        PyErr_SetString(PyExc_TypeError, "reset_some() takes 4 arguments");
        return NULL;
    }
    const Stepper *s = (const Stepper *)PyCapsule_GetPointer(args[0], "plantsim.Stepper");
    if (!s) return NULL;
    if (!s->reset) {
        PyErr_SetString(PyExc_RuntimeError, "reset_some(): call bind_reset first");
        return NULL;
    }
    const long long *index = (const long long *)as_ptr(args[1]);
    Py_ssize_t k = PyLong_AsSsize_t(args[2]);
    const double *x0 = (const double *)as_ptr(args[3]);
    if (PyErr_Occurred()) return NULL;
    if (k < 0 || (k > 0 && (!index || !x0))) {
        PyErr_SetString(PyExc_ValueError, "reset_some(): k < 0 or null index / x0");
        return NULL;
    }
    for (Py_ssize_t p = 0; p < k; p++) {
        if (index[p] < 0 || index[p] >= s->n) {
            PyErr_Format(PyExc_IndexError, "reset_some(): instance index %lld out of range",
                         index[p]);
            return NULL;
        }
    }
    for (Py_ssize_t p = 0; p < k; p++) {
        int code = reset_one(s, (Py_ssize_t)index[p], x0 + (size_t)p * s->n_out);
        if (code) return Py_BuildValue("(ni)", p, code);
    }
    return Py_BuildValue("(ni)", (Py_ssize_t)-1, 0);
}

static PyMethodDef methods[] = {
    {"make", (PyCFunction)(void (*)(void))make, METH_FASTCALL, "Bind FMI functions and buffers."},
    {"step", (PyCFunction)(void (*)(void))step, METH_FASTCALL, "Step one instance."},
    {"step_all", (PyCFunction)(void (*)(void))step_all, METH_FASTCALL, "Step every instance."},
    {"bind_reset", (PyCFunction)(void (*)(void))bind_reset, METH_FASTCALL,
     "Bind the FMI functions and parameters of a reset."},
    {"reset_some", (PyCFunction)(void (*)(void))reset_some, METH_FASTCALL,
     "Reset the given instances to given states."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_fmi_fast",
    "Make the FMI calls of co-simulation steps and resets from C (see fmu_plant.py).", -1,
    methods, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__fmi_fast(void) { return PyModule_Create(&module); }
