"""Plants that are FMUs: any FMI 2.0 Co-Simulation FMU, stepped through FMPy on a fast path.

:class:`FMUPlant` drives one instance, :class:`FMUPlantBatch` ``n`` independent instances of
the same FMU. What the plant's ``x``, ``u`` and ``w`` mean is given by a
:class:`~plantsim.spec.PlantSpec` whose names are FMI variable names: states are outputs that
can be set before initialization (``initial="exact"``), inputs and disturbances are FMU inputs,
and the disturbance ``w`` is additive around each disturbance input's nominal value (its start
value unless given). Our CSTR is one such
configuration (:func:`cstr_plant`, :func:`cstr_batch`), not a special case. An FMU with other
names or conventions (states set through parameters, absolute or deviation disturbance inputs)
is driven through a ``binding=`` (:class:`plantsim.binding.FMUBinding`).

Fast path. FMPy loads the library and instantiates it; each ``step`` then makes exactly three FMI
calls (``fmi2SetReal``, ``fmi2DoStep``, ``fmi2GetReal``) on preallocated buffers and checks their
status codes. The three calls are made from C by the small extension :mod:`plantsim._fmi_fast`,
which receives the addresses of the functions FMPy resolved (one Python-level call per step, or
one per batch for :class:`FMUPlantBatch`, instead of three ctypes calls per instance).
:meth:`FMUPlantBatch.reset` makes the six calls of a reset (below) from C as well, one Python
call for all the instances it resets (the training env resets many instances every step); the
rest (validation, error reporting, single-plant reset, snapshots) goes through ctypes. Setting an
arbitrary state uses the standard sequence ``fmi2Reset`` → parameters → states → setup →
initialize, because FMI allows setting states only before initialization completes.

Pure path. The extension is optional (:mod:`plantsim.native`): where it was not built (or is
hidden by ``PLANTSIM_NATIVE_DISABLE``) the same FMI calls, in the same order, on the same buffers,
with the same status checks and errors, are made through ctypes — :meth:`FMUPlant.step` itself,
and for the batch :class:`_PyFMIFast`, a transcription of ``_fmi_fast.c`` with its interface —
so the states are bit for bit those of the C path, only each step costs more. The first plant
built that way says so once on stderr.

Bounds. A reset outside ``X``, an input outside ``U`` or a disturbance outside ``W`` raises
:class:`~plantsim.plant.OutsideBoxError` (the value, the bound, the index) before any FMI call,
unless the plant was made with ``allow_outside=True`` (the attribute can be set later) or the call
passes it; a value on a bound up to rounding (:data:`~plantsim.plant.BOUND_TOL`) is inside.
Non-numeric, non-finite or misshaped values are a :class:`~plantsim.spec.SpecError` always.

Errors. A non-OK status from the FMU raises :class:`FMUError` with the FMU's own log message (e.g.
``fmi2SetReal: Tc = nan is not finite``). After such an error the instance must be ``reset`` before
the next step, because FMI leaves an instance's state undefined after an error.
"""

from __future__ import annotations

import ctypes
import itertools
import os
import shutil
import tempfile
import weakref
import zipfile
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from fmpy import calloc as fmpy_calloc
from fmpy import extract, read_model_description
from fmpy import free as fmpy_free
from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
    fmi2FMUstate,
    fmi2Real,
    fmi2True,
    fmi2ValueReference,
)
from numpy.typing import ArrayLike, NDArray

from plantsim import native
from plantsim.cstr import CSTR_FMU_PARAMETERS, CSTR_SPEC, CSTRParameters
from plantsim.errors import FMUError
from plantsim.plant import _slack, check_inside, check_vector
from plantsim.spec import PlantSpec, SpecError

__all__ = [
    "FMUError",
    "FMUPlant",
    "FMUPlantBatch",
    "FMUSnapshot",
    "cstr_batch",
    "cstr_fmu_path",
    "cstr_parameters",
    "cstr_plant",
]

_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
# the FMI call behind each code // 10 of plantsim._fmi_fast.reset_some (see _fmi_fast.c)
_RESET_CALLS = {
    1: "fmi2SetReal",
    4: "fmi2Reset",
    6: "fmi2SetupExperiment",
    7: "fmi2EnterInitializationMode",
    8: "fmi2ExitInitializationMode",
}
_TRUE = ctypes.c_int(fmi2True)

_fmi_fast = native.optional("plantsim._fmi_fast")
"""The C stepper, or None where it was not built (then :class:`_PyFMIFast` does its work)."""


_VOIDP = ctypes.c_void_p
_ZERO_INT, _ONE_INT, _ZERO_REAL = ctypes.c_int(0), ctypes.c_int(1), fmi2Real(0.0)


def _c_function(address: int) -> Any:
    """The ``int``-returning C function at ``address``, without argtypes: called, as
    :class:`_Instance`'s functions are, with ready-made ctypes objects of the C types of
    ``_fmi_fast.c``'s typedefs (c_void_p, c_size_t, c_double, c_int), so no per-call conversion."""
    f = ctypes.CFUNCTYPE(ctypes.c_int)(address)
    f.argtypes = None
    return f


class _PyStepper:
    """What ``_fmi_fast.make`` returns, in Python: the FMI functions, the components and the
    buffers one stepper works on (from the same integer addresses; see ``_fmi_fast.c``)."""

    def __init__(
        self,
        set_real: int | None,
        do_step: int | None,
        get_real: int | None,
        components: int | None,
        vr_in: int,
        n_in: int,
        vr_out: int,
        n_out: int,
        in_: int,
        out: int,
        steps: int,
        status: int,
        n: int,
        dt: float,
    ) -> None:
        if not (set_real and do_step and get_real and components) or n < 1:
            raise ValueError("make(): null function, component or n < 1")
        self.set_real = _c_function(set_real)
        self.do_step = _c_function(do_step)
        self.get_real = _c_function(get_real)
        self.components = [_VOIDP(c) for c in (_VOIDP * n).from_address(components)]
        self.vr_in, self.n_in = _VOIDP(vr_in), ctypes.c_size_t(n_in)
        self.vr_out, self.n_out = _VOIDP(vr_out), ctypes.c_size_t(n_out)
        size = ctypes.sizeof(fmi2Real)
        self.row_out = n_out * size  # bytes of one output row
        self.in_rows = [_VOIDP(in_ + i * n_in * size) for i in range(n)]
        self.out_rows = [_VOIDP(out + i * self.row_out) for i in range(n)]
        self.steps = (ctypes.c_longlong * n).from_address(steps)
        self.status = (ctypes.c_int * n).from_address(status)
        self.n = int(n)
        self.dt = float(dt)
        self.dt_c = fmi2Real(self.dt)
        self.t_c = fmi2Real(0.0)  # the current step's time, set before each fmi2DoStep
        # bound by bind_reset (None until then)
        self.reset: Any = None
        self.setup_experiment: Any = None
        self.enter_init: Any = None
        self.exit_init: Any = None
        self.vr_par, self.val_par, self.n_par = _VOIDP(0), _VOIDP(0), ctypes.c_size_t(0)

    def step_one(self, i: int) -> int:
        """One instance: setReal, doStep, getReal; the first status above fmi2Warning shifted by
        the call (10 + status for setReal, 20 + for doStep, 30 + for getReal), else 0."""
        c = self.components[i]
        st = self.set_real(c, self.vr_in, self.n_in, self.in_rows[i])
        if st > 1:
            return 10 + st
        t = self.t_c
        t.value = self.steps[i] * self.dt  # (double)steps[i] * dt, as in C
        st = self.do_step(c, t, self.dt_c, _ONE_INT)
        if st > 1:
            return 20 + st
        st = self.get_real(c, self.vr_out, self.n_out, self.out_rows[i])
        if st > 1:
            return 30 + st
        return 0

    def reset_one(self, i: int, x0: int) -> int:
        """Reset instance ``i`` to the ``n_out`` doubles at address ``x0`` (copied into its output
        row first): the codes of ``_fmi_fast.c``'s ``reset_one`` (10 + status for fmi2SetReal,
        40 + fmi2Reset, 60 + fmi2SetupExperiment, 70 + enter, 80 + exit initialization)."""
        c = self.components[i]
        x = self.out_rows[i]
        ctypes.memmove(x, x0, self.row_out)
        st = self.reset(c)
        if st > 1:
            return 40 + st
        if self.n_par.value:
            st = self.set_real(c, self.vr_par, self.n_par, self.val_par)
            if st > 1:
                return 10 + st
        st = self.set_real(c, self.vr_out, self.n_out, x)
        if st > 1:
            return 10 + st
        zero_i, zero_r = _ZERO_INT, _ZERO_REAL  # no tolerance, t = 0, no stop time
        st = self.setup_experiment(c, zero_i, zero_r, zero_r, zero_i, zero_r)
        if st > 1:
            return 60 + st
        st = self.enter_init(c)
        if st > 1:
            return 70 + st
        st = self.exit_init(c)
        if st > 1:
            return 80 + st
        return 0


class _PyFMIFast:
    """:mod:`plantsim._fmi_fast` in Python, for where it is not built: the same five functions
    with the same arguments (integer addresses), FMI calls, return codes and errors, made through
    ctypes one instance at a time."""

    make = _PyStepper

    @staticmethod
    def step(s: _PyStepper, i: int) -> int:
        """The code of stepping instance ``i`` (0 if it succeeded)."""
        if not 0 <= i < s.n:
            raise IndexError("instance index out of range")
        return s.step_one(i)

    @staticmethod
    def step_all(s: _PyStepper) -> int:
        """Step every instance, whatever happens to the others; the number that failed (each
        one's code in the status buffer)."""
        failed = 0
        status = s.status
        for i in range(s.n):
            code = status[i] = s.step_one(i)
            failed += code != 0
        return failed

    @staticmethod
    def bind_reset(
        s: _PyStepper,
        reset: int | None,
        setup_experiment: int | None,
        enter_init: int | None,
        exit_init: int | None,
        vr_par: int,
        val_par: int,
        n_par: int,
    ) -> None:
        """Bind the functions and parameters of :meth:`reset_some` (``vr_par``, ``val_par`` may
        be 0 when ``n_par`` is 0)."""
        if (
            not (reset and setup_experiment and enter_init and exit_init)
            or n_par < 0
            or (n_par and not (vr_par and val_par))
        ):
            raise ValueError("bind_reset(): null function or parameter buffer")
        s.reset = _c_function(reset)
        s.setup_experiment = _c_function(setup_experiment)
        s.enter_init = _c_function(enter_init)
        s.exit_init = _c_function(exit_init)
        s.vr_par, s.val_par, s.n_par = _VOIDP(vr_par), _VOIDP(val_par), ctypes.c_size_t(n_par)

    @staticmethod
    def reset_some(s: _PyStepper, index: int, k: int, x0: int) -> tuple[int, int]:
        """Reset instances ``index[0..k-1]`` (int64 at that address) in order to the rows of
        ``x0`` (k * n_out doubles), stopping at the first failure: ``(position, code)``, or
        ``(-1, 0)`` if all succeed."""
        if s.reset is None:
            raise RuntimeError("reset_some(): call bind_reset first")
        if k < 0 or (k > 0 and not (index and x0)):
            raise ValueError("reset_some(): k < 0 or null index / x0")
        rows = list((ctypes.c_longlong * k).from_address(index)) if k else []
        for i in rows:
            if i < 0 or i >= s.n:
                raise IndexError(f"reset_some(): instance index {i} out of range")
        for p, i in enumerate(rows):
            code = s.reset_one(i, x0 + p * s.row_out)
            if code:
                return p, code
        return -1, 0


_FMI: Any = _fmi_fast if _fmi_fast is not None else _PyFMIFast
"""Who makes the FMI calls of the batch's steps and resets: the C extension or its transcription."""


def cstr_fmu_path() -> Path:
    """Path of the CSTR FMU: ``$PLANTSIM_CSTR_FMU`` if set, else ``<repo>/build/fmu/CSTR.fmu``.

    Raises:
        FileNotFoundError: the FMU has not been built (run ``make fmu``).
    """
    env = os.environ.get("PLANTSIM_CSTR_FMU")
    path = Path(env) if env else Path(__file__).resolve().parent.parent / "build/fmu/CSTR.fmu"
    if not path.is_file():
        raise FileNotFoundError(
            f"CSTR FMU not found at {path}; build it with `make fmu` (or `python fmu/build.py`), "
            "or point PLANTSIM_CSTR_FMU at a built CSTR.fmu"
        )
    return path


def cstr_parameters(p: CSTRParameters) -> dict[str, float]:
    """FMU parameter values for ``p`` (the feed values cAf, Tf are FMU inputs, not parameters)."""
    d = p.to_dict()
    return {name: d[name] for name in CSTR_FMU_PARAMETERS}


@dataclass(frozen=True)
class _Variable:
    name: str
    vr: int
    causality: str
    initial: str | None
    start: float | None
    min: float | None
    max: float | None


def _route_log(env: Any, instance: bytes, status: int, category: bytes, msg: bytes) -> None:
    """The FMI logger of every library: the message goes to the library ``env`` names."""
    lib = _LIBRARIES.get(env or 0)
    if lib is not None:  # a message of a library being freed has nowhere to go
        lib._log(instance, status, msg)


_LIBRARIES: weakref.WeakValueDictionary[int, _FMULibrary] = weakref.WeakValueDictionary()
_LIBRARY_IDS = itertools.count(1)
_LOGGER = fmi2CallbackLoggerTYPE(_route_log)  # module-level: never freed while FMUs may log


def _fmi_version(path: Path) -> str | None:
    """The ``fmiVersion`` attribute of the archive's ``modelDescription.xml``; None if unreadable
    (the full parser then reports what is wrong)."""
    import xml.etree.ElementTree as ET

    try:
        with zipfile.ZipFile(path) as z, z.open("modelDescription.xml") as f:
            for _, root in ET.iterparse(f, events=("start",)):
                version = root.get("fmiVersion")
                return None if version is None else str(version)
    except Exception:  # BadZipFile, KeyError, ParseError, zlib.error, ...
        return None
    return None


class _FMULibrary:
    """One extracted FMU: its model description, unzip folder and the per-instance log."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"FMU file {self.path} does not exist")
        if not self.path.is_file():
            raise FMUError(f"{self.path} is not a file; expected an FMI 2.0 .fmu archive")
        version = _fmi_version(self.path)
        if version is not None and version != "2.0":  # FMPy's parser would fail obscurely
            raise FMUError(f"{self.path} is an FMI {version} FMU; FMUPlant needs FMI 2.0")
        try:
            md = read_model_description(str(self.path), validate=False)
        except (zipfile.BadZipFile, KeyError, OSError, ValueError, SyntaxError) as e:
            raise FMUError(f"{self.path} is not a valid FMU: {type(e).__name__}: {e}") from e
        except Exception as e:  # lxml and FMPy raise several private exception types
            raise FMUError(f"{self.path} is not a valid FMU: {type(e).__name__}: {e}") from e
        if md.fmiVersion != "2.0":
            raise FMUError(f"{self.path} is FMI {md.fmiVersion}; FMUPlant needs FMI 2.0")
        if md.coSimulation is None:
            raise FMUError(f"{self.path} has no Co-Simulation interface; FMUPlant needs one")
        self.md = md
        self.variables: dict[str, _Variable] = {}
        for v in md.modelVariables:
            if v.type != "Real":
                continue
            self.variables[v.name] = _Variable(
                name=v.name,
                vr=int(v.valueReference),
                causality=v.causality,
                initial=v.initial,
                start=None if v.start is None else float(v.start),
                min=None if v.min is None else float(v.min),
                max=None if v.max is None else float(v.max),
            )
        # extract into a folder we own, so a failed extraction (e.g. a corrupt archive member)
        # leaves nothing behind
        unzip_dir = tempfile.mkdtemp(prefix="plantsim-fmu-")
        try:
            self.unzip_dir = extract(str(self.path), unzipdir=unzip_dir)
        except Exception as e:  # zlib.error, BadZipFile (CRC), OSError, FMPy's path checks
            shutil.rmtree(unzip_dir, ignore_errors=True)
            raise FMUError(
                f"{self.path} is not a valid FMU: cannot extract it ({type(e).__name__}: {e})"
            ) from e
        self._finalizer = weakref.finalize(self, shutil.rmtree, self.unzip_dir, True)
        self.messages: dict[str, deque[str]] = {}
        # One callbacks struct for all instances; the C proxy formats the variadic message.
        # FMPy's proxy keeps one logger per process (the last registered), so every library
        # registers the same module-level logger, which finds the library by the
        # componentEnvironment the FMU passes back: messages reach the library whose instance
        # logged them, however many FMUs are loaded or freed.
        self._id = next(_LIBRARY_IDS)
        _LIBRARIES[self._id] = self
        self.callbacks = fmi2CallbackFunctions()
        self.callbacks.logger = _LOGGER
        self.callbacks.componentEnvironment = self._id
        # FMPy's calloc/free carry the right ctypes signatures (a bare libc.calloc would
        # truncate the returned pointer to a C int).
        self.callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(fmpy_calloc)
        self.callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(fmpy_free)
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(ctypes.byref(self.callbacks))

    def _log(self, instance: bytes, status: int, msg: bytes) -> None:
        name = instance.decode("utf-8", "replace") if instance else ""
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        self.messages.setdefault(name, deque(maxlen=20)).append(
            f"[{label}] {msg.decode('utf-8', 'replace')}"
        )

    def variable(self, name: str, role: str, causalities: tuple[str, ...]) -> _Variable:
        """The Real variable ``name``; a clear error if it is missing or has the wrong causality."""
        v = self.variables.get(name)
        if v is None:
            listing = ", ".join(
                f"{n} ({x.causality})" for n, x in self.variables.items() if x.causality != "local"
            )
            raise FMUError(
                f"{self.path.name} has no Real variable {name!r} (wanted as {role}); "
                f"its variables are: {listing}"
            )
        if v.causality not in causalities:
            raise FMUError(
                f"{self.path.name}: variable {name!r} has causality {v.causality!r}, but a {role} "
                f"must have causality {' or '.join(causalities)}"
            )
        return v


class _Instance:
    """One FMU component with pre-bound FMI functions and its own buffers."""

    def __init__(self, lib: _FMULibrary, name: str) -> None:
        self.lib = lib
        self.name = name
        cwd = os.getcwd()  # FMU2Slave changes directory while loading the library
        try:
            self.slave = FMU2Slave(
                guid=lib.md.guid,
                unzipDirectory=lib.unzip_dir,
                modelIdentifier=lib.md.coSimulation.modelIdentifier,
                instanceName=name,
            )
            self.slave.instantiate(callbacks=lib.callbacks)
        except Exception as e:
            raise FMUError(f"cannot instantiate {lib.path}: {self._last_message() or e}") from e
        finally:
            os.chdir(cwd)
        self.component = self.slave.component
        # The fast path calls the same library through function objects without ctypes argtypes:
        # every argument is passed as a ready-made ctypes object (c_void_p, arrays, c_size_t,
        # c_double), which halves the per-call conversion cost of FMPy's typed bindings.
        raw = ctypes.CDLL(self.slave.dll._name)  # the handle FMPy already opened
        self.set_real = raw.fmi2SetReal
        self.get_real = raw.fmi2GetReal
        self.do_step = raw.fmi2DoStep
        for f in (self.set_real, self.get_real, self.do_step):
            f.restype = ctypes.c_int
        self.c_component = ctypes.c_void_p(self.component)
        self.alive = True

    def _last_message(self) -> str:
        msgs = self.lib.messages.get(self.name)
        return msgs[-1] if msgs else ""

    def fail(self, function: str, status: int) -> FMUError:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        msg = self._last_message()
        return FMUError(f"{function} returned {label}" + (f": {msg}" if msg else ""))

    def call(self, function: str, *args: Any) -> None:
        status = getattr(self.slave.dll, function)(self.component, *args)
        if status > 1:
            raise self.fail(function, status)

    def free(self) -> None:
        if self.alive:
            self.alive = False
            try:
                self.slave.freeInstance()
            except Exception:  # noqa: BLE001 - nothing useful to do when freeing fails
                pass


class FMUSnapshot:
    """A saved FMU state (``fmi2GetFMUstate``) of one :class:`FMUPlant`; freed when collected."""

    def __init__(self, plant: FMUPlant, handle: Any, k: int, state: NDArray[np.float64]) -> None:
        self._plant_ref = weakref.ref(plant)
        self.handle = handle
        self.k = k
        self.state = state
        inst = plant._inst
        self._finalizer = weakref.finalize(self, _free_state, inst, handle)


def _free_state(inst: _Instance, handle: Any) -> None:
    if inst.alive:
        inst.slave.dll.fmi2FreeFMUstate(inst.component, ctypes.byref(handle))


class _Common:
    """Shared set-up of FMUPlant and FMUPlantBatch: variable mapping, parameters, nominal inputs."""

    def _setup(
        self,
        path: str | os.PathLike[str],
        spec: PlantSpec,
        parameters: Mapping[str, float] | None,
        disturbance_nominal: ArrayLike | None,
        binding: Any = None,
        allow_outside: bool = False,
    ) -> None:
        if not isinstance(allow_outside, (bool, np.bool_)):
            raise SpecError(f"allow_outside must be True or False, got {allow_outside!r}")
        self.spec = spec
        # one-element list: the fast step closure shares it (see the allow_outside property)
        self._allow = [bool(allow_outside)]
        # bounds with the rounding slack, as lists for the fast step's element comparisons
        self._bounds = {"X": _slack(spec.X), "U": _slack(spec.U), "W": _slack(spec.W)}
        self._u_lo, self._u_hi = (b.tolist() for b in self._bounds["U"])
        self._w_lo, self._w_hi = (b.tolist() for b in self._bounds["W"])
        lib = _FMULibrary(path)
        self._lib = lib
        if _fmi_fast is None:  # the first plant on the pure path says so, once per process
            native.note_fallback("plantsim._fmi_fast")
        # the FMU parameters that take x0 at reset instead of the states (a binding's
        # initial_state "parameters"), and what a binding applied (plantsim.binding)
        self._x0_params: list[_Variable] | None = None
        self.binding_applied: dict[str, Any] | None = None
        if binding is not None:
            from plantsim.binding import bind_fmu, load_binding

            bound = bind_fmu(lib, spec, load_binding(binding), parameters)
            states, inputs, dists = bound.states, bound.inputs, bound.disturbances
            parameters, self._x0_params = bound.parameters, bound.initial_parameters
            default_nominal = bound.nominal
            self.binding_applied = bound.applied
        else:
            states = [lib.variable(n, "state", ("output", "local")) for n in spec.state_names]
            for v in states:
                if v.initial not in ("exact", None) or v.start is None:
                    raise FMUError(
                        f"{lib.path.name}: state {v.name!r} must have initial='exact' and a "
                        "start value so that it can be set before initialization (or give a "
                        "binding= with initial_state 'parameters': plantsim.binding)"
                    )
            inputs = [lib.variable(n, "input", ("input",)) for n in spec.input_names]
            dists = [
                lib.variable(n, "disturbance input", ("input",)) for n in spec.disturbance_names
            ]
            default_nominal = [v.start if v.start is not None else 0.0 for v in dists]
        self._params: list[tuple[int, float]] = []
        for name, value in (parameters or {}).items():
            v = lib.variable(name, "parameter", ("parameter",))
            value = float(value)
            if not np.isfinite(value):
                raise SpecError(f"parameter {name} = {value} is not finite")
            self._params.append((v.vr, value))
        if disturbance_nominal is None:
            nominal = default_nominal
        else:
            nominal = list(np.asarray(disturbance_nominal, dtype=np.float64).reshape(-1))
            if len(nominal) != len(dists):
                raise SpecError(
                    f"disturbance_nominal needs {len(dists)} values for {spec.disturbance_names}"
                )
        self.disturbance_nominal = np.asarray(nominal, dtype=np.float64)
        nx, nu, nw = spec.n_x, spec.n_u, spec.n_w
        self._vr_x = (fmi2ValueReference * nx)(*[v.vr for v in states])
        # what a reset writes x0 into: the states, or the binding's initial-state parameters
        self._x0_vars = states if self._x0_params is None else self._x0_params
        self._vr_x0 = (fmi2ValueReference * nx)(*[v.vr for v in self._x0_vars])
        self._vr_in = (fmi2ValueReference * (nu + nw))(*[v.vr for v in inputs + dists])
        self._n_x = ctypes.c_size_t(nx)
        self._n_in = ctypes.c_size_t(nu + nw)
        self._dt = float(spec.dt)
        self._dt_c = ctypes.c_double(self._dt)
        self._t_c = ctypes.c_double(0.0)
        if self._params:
            self._vr_p = (fmi2ValueReference * len(self._params))(*[vr for vr, _ in self._params])
            self._val_p = (fmi2Real * len(self._params))(*[val for _, val in self._params])

    @property
    def path(self) -> Path:
        """The ``.fmu`` file this plant was built from."""
        return self._lib.path

    @property
    def allow_outside(self) -> bool:
        """Whether resets outside ``X`` and steps outside ``U`` / ``W`` are accepted by default
        (a call's own ``allow_outside`` wins); False unless the plant was made with it."""
        return self._allow[0]

    @allow_outside.setter
    def allow_outside(self, value: bool) -> None:
        if not isinstance(value, (bool, np.bool_)):
            raise SpecError(f"allow_outside must be True or False, got {value!r}")
        self._allow[0] = bool(value)

    def _allowed(self, allow_outside: bool | None) -> bool:
        if allow_outside is None:
            return self._allow[0]
        if not isinstance(allow_outside, (bool, np.bool_)):
            raise SpecError(f"allow_outside must be True, False or None, got {allow_outside!r}")
        return bool(allow_outside)

    def _onto_u(self, u: NDArray[np.float64]) -> NDArray[np.float64]:
        """``u`` (accepted: in ``U`` up to rounding) moved onto ``U``'s bounds where it lies a
        rounding error past them (the FMU's declared range is exact)."""
        U = self.spec.U
        if (u < U.lo).any() or (u > U.hi).any():
            return np.minimum(np.maximum(u, U.lo), U.hi)
        return u

    def _check_values(
        self,
        x: NDArray[np.float64] | None,
        u: NDArray[np.float64] | None,
        w: NDArray[np.float64] | None,
        allow_outside: bool | None,
    ) -> bool:
        """Raise OutsideBoxError for ``x`` outside ``X``, ``u`` outside ``U``, ``w`` outside ``W``
        unless outside values are allowed; returns whether they are."""
        if self._allowed(allow_outside):
            return True
        spec, bounds = self.spec, self._bounds
        for a, name, box, names, what in (
            (x, "X", spec.X, spec.state_names, "state"),
            (u, "U", spec.U, spec.input_names, "input"),
            (w, "W", spec.W, spec.disturbance_names, "disturbance"),
        ):
            if a is None:
                continue
            lo, hi = bounds[name]
            if not ((a >= lo).all() and (a <= hi).all()):
                check_inside(a, box, name, names, what)  # raises, naming the value
        return False

    def _make_stepper(self, insts: list[_Instance], in_buf: Any, out_buf: Any, steps: Any) -> Any:
        """Bind the stepper (plantsim._fmi_fast, or its Python transcription) to these
        instances and buffers.

        The ctypes objects passed here are kept alive by ``self`` for as long as the stepper is.
        """
        addr = ctypes.addressof
        fn = ctypes.cast
        first = insts[0]
        self._comps = (ctypes.c_void_p * len(insts))(*[i.component for i in insts])
        self._status = (ctypes.c_int * len(insts))()
        return _FMI.make(
            fn(first.set_real, ctypes.c_void_p).value,
            fn(first.do_step, ctypes.c_void_p).value,
            fn(first.get_real, ctypes.c_void_p).value,
            addr(self._comps),
            addr(self._vr_in),
            self._n_in.value,
            addr(self._vr_x),
            self._n_x.value,
            addr(in_buf),
            addr(out_buf),
            addr(steps),
            addr(self._status),
            len(insts),
            self._dt,
        )

    def _initialize(self, inst: _Instance, x0_buf: Any) -> None:
        """Reset the instance, apply parameters and the state ``x0_buf``, and initialize it.

        With initial-state parameters (a binding's ``initial_state="parameters"``) ``x0_buf`` is
        written into them instead of the states, and after initialization the states are read
        back into ``x0_buf`` (:meth:`_check_read_back` compares them with the wanted ``x0``).
        """
        inst.call("fmi2Reset")
        if self._params:
            inst.call("fmi2SetReal", self._vr_p, ctypes.c_size_t(len(self._params)), self._val_p)
        inst.call("fmi2SetReal", self._vr_x0, self._n_x, x0_buf)
        inst.call("fmi2SetupExperiment", 0, fmi2Real(0.0), fmi2Real(0.0), 0, fmi2Real(0.0))
        inst.call("fmi2EnterInitializationMode")
        inst.call("fmi2ExitInitializationMode")
        if self._x0_params is not None:
            inst.call("fmi2GetReal", self._vr_x, self._n_x, x0_buf)

    def _check_read_back(self, wanted: NDArray[np.float64], got: NDArray[np.float64]) -> None:
        """Raise :class:`FMUError` unless the states read back after a reset through
        initial-state parameters equal ``x0`` (to 1e-9 relative, 1e-12 absolute)."""
        if not np.allclose(got, wanted, rtol=1e-9, atol=1e-12):
            assert self._x0_params is not None
            pairs = ", ".join(
                f"{v.name} = {w!r} -> {s} = {g!r}"
                for v, s, w, g in zip(
                    self._x0_params, self.spec.state_names, wanted.tolist(), got.tolist(),
                    strict=True,
                )
            )  # fmt: skip
            raise FMUError(
                f"{self._lib.path.name}: after initialization the states are not the x0 written "
                f"into the initial-state parameters ({pairs}); check the binding's "
                "initial_parameters"
            )

    def _default_x0(self) -> list[float]:
        """The default initial state: the states' start values, or those of the initial-state
        parameters; a clear error if there are none."""
        missing = [v.name for v in self._x0_vars if v.start is None]
        if missing:
            raise FMUError(
                f"{self._lib.path.name}: {', '.join(missing)} have no start value, so there is "
                "no default initial state; pass x0"
            )
        return [float(v.start) for v in self._x0_vars]

    def _check_x0(self, x0: ArrayLike) -> NDArray[np.float64]:
        return check_vector(x0, (self.spec.n_x,), self.spec.state_names, "state")


class FMUPlant(_Common):
    """One FMI 2.0 Co-Simulation FMU as a :class:`~plantsim.plant.Plant`.

    Args:
        path: the ``.fmu`` file.
        spec: names (FMI variable names), bounds and ``dt`` (min) of the plant.
        parameters: FMU parameter values applied at every reset, by FMI name.
        disturbance_nominal: nominal values of the disturbance inputs (default: their start values,
            or what ``binding`` says); given, it wins over the binding.
        x0: initial state (default: the states' start values, or those of the binding's
            initial-state parameters).
        binding: how the spec's names map onto the FMU's (an :class:`~plantsim.binding.FMUBinding`,
            its dict form or a JSON path): variable names, the initial-state route, disturbance
            modes, parameters (``parameters`` wins over the binding's). Checked against the FMU
            with :class:`~plantsim.binding.FMUBindingWarning` for quirks; what was applied is in
            :attr:`binding_applied` (None without a binding).
        allow_outside: accept resets outside ``X`` and steps outside ``U`` / ``W`` (for studies
            of what happens outside, and model instances that predict from any state); by
            default they raise :class:`~plantsim.plant.OutsideBoxError`.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        FMUError: not an FMI 2.0 CS FMU, or a name in ``spec``/``parameters``/``binding`` is not
            one of its variables (the message lists them), or a state cannot be set.
        BindingError: ``binding`` is malformed or does not fit ``spec``.

    Example:
        >>> plant = cstr_plant()
        >>> plant.reset([0.5, 350.0]).tolist()
        [0.5, 350.0]
        >>> bool(plant.step([300.0])[1] < 350.0)
        True
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        spec: PlantSpec,
        parameters: Mapping[str, float] | None = None,
        disturbance_nominal: ArrayLike | None = None,
        x0: ArrayLike | None = None,
        *,
        binding: Any = None,
        allow_outside: bool = False,
    ) -> None:
        self._setup(path, spec, parameters, disturbance_nominal, binding, allow_outside)
        nx, nu, nw = spec.n_x, spec.n_u, spec.n_w
        self._inst = _Instance(self._lib, f"{spec.name}#0")
        # the fast path's pre-bound calls (see step)
        self._comp = self._inst.c_component
        self._set_real = self._inst.set_real
        self._do_step = self._inst.do_step
        self._get_real = self._inst.get_real
        self._x_buf = (fmi2Real * nx)()
        self._x = np.frombuffer(self._x_buf, dtype=np.float64)
        self._in_buf = (fmi2Real * (nu + nw))()
        self._in = np.frombuffer(self._in_buf, dtype=np.float64)
        self._nu = nu
        self._nw = nw
        self._nominal_list = self.disturbance_nominal.tolist()
        # steps since reset, and whether an FMU error left the instance undefined: one-element
        # lists, so that the fast step closure shares them
        self._clock = (ctypes.c_longlong * 1)()  # read by the C stepper
        self._broken = [True]
        self._finalizer = weakref.finalize(self, self._inst.free)
        if _fmi_fast is not None:  # else the full step below is the pure path: the same calls
            self.step = self._fast_step()  # type: ignore[method-assign]
        if x0 is None:
            x0 = self._default_x0()
        self.reset(x0)

    @property
    def state(self) -> NDArray[np.float64]:
        """Current state ``(n_x,)`` (a copy)."""
        return self._x.copy()

    @property
    def t(self) -> float:
        """Time since the last reset (min), ``k * dt``."""
        return self._clock[0] * self._dt

    def reset(self, x0: ArrayLike, *, allow_outside: bool | None = None) -> NDArray[np.float64]:
        """Set the state to ``x0`` at ``t = 0`` (fmi2Reset, set, initialize) and return it.

        Args:
            x0: the state, shape ``(n_x,)``.
            allow_outside: accept ``x0`` outside ``X`` (None: the plant's :attr:`allow_outside`).

        Raises:
            OutsideBoxError: ``x0`` is outside ``X`` (nothing was changed).
            SpecError: ``x0`` is not numeric, has the wrong shape or is not finite.
            FMUError: the FMU rejects ``x0`` (e.g. outside the variable's declared range).
        """
        x = self._check_x0(x0)
        self._check_values(x, None, None, allow_outside)
        self._x[:] = x
        self._broken[0] = True
        self._initialize(self._inst, self._x_buf)
        if self._x0_params is not None:
            self._check_read_back(x, self._x)
        self._in[self._nu :] = self.disturbance_nominal
        self._clock[0] = 0
        self._broken[0] = False
        return self._x.copy()

    def step(
        self, u: ArrayLike, w: ArrayLike | None = None, *, allow_outside: bool | None = None
    ) -> NDArray[np.float64]:
        """Apply ``u`` (and additive disturbance ``w``, zero if None) for ``dt``; return the state.

        Args:
            u: the input, shape ``(n_u,)``, in ``U``.
            w: the disturbance, shape ``(n_w,)``, in ``W``; None for zero.
            allow_outside: accept ``u`` outside ``U`` and ``w`` outside ``W`` (None: the plant's
                :attr:`allow_outside`).

        Raises:
            OutsideBoxError: ``u`` or ``w`` is outside its box (nothing was changed).
            SpecError: ``u`` or ``w`` is not numeric, has the wrong shape or is not finite.
            FMUError: the FMU rejects a value (e.g. outside the variable's declared range) or
                fails to step; after a failed step the plant must be reset.
        """
        # This is the hot path of RL training: everything is prepared in __init__ so that a step
        # is three FMI calls, a few element stores into ctypes buffers and one small copy. With
        # the C extension the common case runs in _fast_step (which comes here for anything
        # else); without it this is the pure path, making the C stepper's calls in its order.
        if self._broken[0]:
            raise FMUError("the plant is in an undefined state after an FMU error; call reset()")
        buf = self._in_buf
        nu = self._nu
        spec = self.spec
        try:
            if np.ndim(u) != 1 or (w is not None and np.ndim(w) != 1):  # no scalar, no nesting
                raise SpecError("u and w must be vectors")
            ua = check_vector(u, (nu,), spec.input_names, "input")
            wa = (
                None
                if w is None
                else check_vector(w, (self._nw,), spec.disturbance_names, "disturbance")
            )
        except SpecError as e:
            raise SpecError(
                f"step needs u of shape ({nu},) and w of shape ({self._nw},) or None, got "
                f"u = {u!r}, w = {w!r}: {e}"
            ) from None
        if not self._check_values(None, ua, wa, allow_outside):
            ua = self._onto_u(ua)
        ul = ua.tolist()
        for j in range(nu):
            buf[j] = ul[j]  # element stores: several times cheaper than a numpy slice
        if wa is not None:
            nominal = self._nominal_list
            wl = wa.tolist()
            for j in range(self._nw):
                buf[nu + j] = nominal[j] + wl[j]
        comp = self._comp
        status = self._set_real(comp, self._vr_in, self._n_in, buf)
        if status > 1:
            self._in[nu:] = self.disturbance_nominal
            raise self._inst.fail("fmi2SetReal", status)
        t_c = self._t_c
        t_c.value = self._clock[0] * self._dt
        status = self._do_step(comp, t_c, self._dt_c, _TRUE)
        if w is not None:  # w acts for this step only (as in _fast_step, even if it failed)
            nominal = self._nominal_list
            for j in range(self._nw):
                buf[nu + j] = nominal[j]
        if status > 1:
            self._broken[0] = True
            raise self._inst.fail("fmi2DoStep", status)
        status = self._get_real(comp, self._vr_x, self._n_x, self._x_buf)
        if status > 1:
            self._broken[0] = True
            raise self._inst.fail("fmi2GetReal", status)
        self._clock[0] += 1
        return self._x.copy()

    def _fast_step(self) -> Any:
        """The common case of :meth:`step` as a closure over everything it touches.

        The three FMI calls are made from C by :mod:`plantsim._fmi_fast` (one Python-level call
        instead of three ctypes calls), and the closure reaches its variables faster than
        attributes. Anything unusual — a pending reset, a ``w``, a shape error, a non-OK status —
        goes to the full :meth:`step`, which handles and reports it.
        """
        slow = FMUPlant.step.__get__(self)  # a cycle, which the garbage collector frees
        buf, nu, x, clock, broken = self._in_buf, self._nu, self._x, self._clock, self._broken
        cap = self._make_stepper([self._inst], self._in_buf, self._x_buf, self._clock)
        assert _fmi_fast is not None  # only built with the extension (see __init__)
        c_step, fail = _fmi_fast.step, self._inst.fail
        calls = {2: "fmi2DoStep", 3: "fmi2GetReal"}

        nw, nominal, allow = self._nw, self._nominal_list, self._allow
        # bounds per call: U and W with their rounding slack, or only "finite" when allowed
        big = [float(np.finfo(np.float64).max)]
        inside = (self._u_lo, self._u_hi, self._w_lo, self._w_hi)
        finite = ([-big[0]] * nu, big * nu, [-big[0]] * nw, big * nw)

        def step(
            u: ArrayLike, w: ArrayLike | None = None, *, allow_outside: bool | None = None
        ) -> NDArray[np.float64]:
            if allow_outside is None:
                ulo, uhi, wlo, whi = finite if allow[0] else inside
            elif allow_outside is True:
                ulo, uhi, wlo, whi = finite
            elif allow_outside is False:
                ulo, uhi, wlo, whi = inside
            else:  # the full step names the bad flag
                return slow(u, w, allow_outside=allow_outside)
            # anything unusual (a bad value, shape or type, a pending reset) goes to the full
            # step, which refuses or reports it before touching the FMU
            try:
                if broken[0] or len(u) != nu:  # type: ignore[arg-type]
                    return slow(u, w, allow_outside=allow_outside)
                for j in range(nu):
                    v = u[j]  # type: ignore[index]
                    if not ulo[j] <= v <= uhi[j]:  # False for NaN; TypeError for a str
                        return slow(u, w, allow_outside=allow_outside)
                if w is not None:
                    if len(w) != nw:  # type: ignore[arg-type]
                        return slow(u, w, allow_outside=allow_outside)
                    for j in range(nw):
                        v = w[j]  # type: ignore[index]
                        if not wlo[j] <= v <= whi[j]:
                            return slow(u, w, allow_outside=allow_outside)
                for j in range(nu):
                    buf[j] = u[j]  # type: ignore[index]
            except (TypeError, ValueError):
                return slow(u, w, allow_outside=allow_outside)
            if w is not None:
                try:
                    for j in range(nw):
                        buf[nu + j] = nominal[j] + w[j]  # type: ignore[index]
                except (TypeError, ValueError):
                    for j in range(nw):
                        buf[nu + j] = nominal[j]
                    return slow(u, w, allow_outside=allow_outside)
                code = c_step(cap, 0)
                for j in range(nw):  # w acts for this step only
                    buf[nu + j] = nominal[j]
            else:
                code = c_step(cap, 0)
            if code:
                if code < 20:  # fmi2SetReal refused a value: the full path reports which
                    return slow(u, w, allow_outside=allow_outside)
                broken[0] = True
                raise fail(calls[code // 10], code % 10)
            clock[0] += 1
            return x.copy()

        step.__doc__ = FMUPlant.step.__doc__
        return step

    def save(self) -> FMUSnapshot:
        """Snapshot the full FMU state (``fmi2GetFMUstate``) and the plant's clock."""
        if not self._lib.md.coSimulation.canGetAndSetFMUstate:
            raise FMUError(f"{self._lib.path.name} cannot get and set its FMU state")
        handle = fmi2FMUstate()
        self._inst.call("fmi2GetFMUstate", ctypes.byref(handle))
        return FMUSnapshot(self, handle, self._clock[0], self._x.copy())

    def restore(self, snapshot: FMUSnapshot) -> None:
        """Return to ``snapshot`` (``fmi2SetFMUstate``); it must come from this plant."""
        if not isinstance(snapshot, FMUSnapshot) or snapshot._plant_ref() is not self:
            raise ValueError("restore() needs a snapshot taken by save() on this same plant")
        self._inst.call("fmi2SetFMUstate", snapshot.handle)
        self._clock[0] = snapshot.k
        self._x[:] = snapshot.state
        self._broken[0] = False

    def close(self) -> None:
        """Free the FMU instance now (otherwise it is freed when the plant is collected)."""
        self._finalizer()


class FMUPlantBatch(_Common):
    """``n`` independent instances of one FMU stepped together (a ``BatchPlant``).

    Inputs and outputs travel through one contiguous buffer each, filled and read by numpy in one
    operation; one call then makes the three FMI calls of every instance (from C, or one instance
    at a time through ctypes where :mod:`plantsim._fmi_fast` is not built).

    Args:
        path: the ``.fmu`` file.
        n: number of instances (at least 1).
        spec, parameters, disturbance_nominal, binding: as for :class:`FMUPlant`.
        x0: initial states ``(n, n_x)`` or one ``(n_x,)`` for all (default: start values).
        allow_outside: as for :class:`FMUPlant` (resets outside ``X``, steps outside ``U`` /
            ``W``).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        n: int,
        spec: PlantSpec,
        parameters: Mapping[str, float] | None = None,
        disturbance_nominal: ArrayLike | None = None,
        x0: ArrayLike | None = None,
        *,
        binding: Any = None,
        allow_outside: bool = False,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be a positive number of instances, got {n!r}")
        self._setup(path, spec, parameters, disturbance_nominal, binding, allow_outside)
        self.n = int(n)
        nx, nu, nw = spec.n_x, spec.n_u, spec.n_w
        self._nu = nu
        self._insts = [_Instance(self._lib, f"{spec.name}#{i}") for i in range(self.n)]
        self._finalizer = weakref.finalize(self, _free_all, self._insts)
        self._x_buf = (fmi2Real * (self.n * nx))()
        self._X = np.frombuffer(self._x_buf, dtype=np.float64).reshape(self.n, nx)
        self._in_buf = (fmi2Real * (self.n * (nu + nw)))()
        self._IN = np.frombuffer(self._in_buf, dtype=np.float64).reshape(self.n, nu + nw)
        self._IN_u = self._IN[:, :nu]
        self._k_buf = (ctypes.c_longlong * self.n)()  # step counters, read by the C stepper
        self._k = np.frombuffer(self._k_buf, dtype=np.int64)
        self._stepper = self._make_stepper(self._insts, self._in_buf, self._x_buf, self._k_buf)
        self._bind_reset(self._insts[0])
        self._broken = np.zeros(self.n, dtype=bool)
        if x0 is None:
            x0 = self._default_x0()
        x0a = np.asarray(x0, dtype=np.float64)
        self.reset(np.broadcast_to(x0a, (self.n, nx)) if x0a.ndim == 1 else x0a)

    @property
    def states(self) -> NDArray[np.float64]:
        """Current states ``(n, n_x)`` (a copy)."""
        return self._X.copy()

    @property
    def t(self) -> NDArray[np.float64]:
        """Time of each instance since its last reset (min)."""
        return self._k * self._dt

    def _bind_reset(self, inst: _Instance) -> None:
        """Give the stepper the reset sequence of :meth:`_Common._initialize` (same library, so
        the same function addresses for every instance)."""
        raw = ctypes.CDLL(inst.slave.dll._name)

        def addr(name: str) -> int | None:
            return ctypes.cast(getattr(raw, name), ctypes.c_void_p).value

        n_par = len(self._params)
        self._reset_stepper = self._stepper
        if self._x0_params is not None:
            # x0 goes into the initial-state parameters: a second stepper whose "states" are
            # those parameters, writing into a scratch buffer (the states are read back after)
            nx = self.spec.n_x
            self._x0_scratch = (fmi2Real * (self.n * nx))()
            first = self._insts[0]
            self._reset_stepper = _FMI.make(
                ctypes.cast(first.set_real, ctypes.c_void_p).value,
                ctypes.cast(first.do_step, ctypes.c_void_p).value,
                ctypes.cast(first.get_real, ctypes.c_void_p).value,
                ctypes.addressof(self._comps),
                ctypes.addressof(self._vr_in),
                self._n_in.value,
                ctypes.addressof(self._vr_x0),
                nx,
                ctypes.addressof(self._in_buf),
                ctypes.addressof(self._x0_scratch),
                ctypes.addressof(self._k_buf),
                ctypes.addressof(self._status),
                self.n,
                self._dt,
            )
        _FMI.bind_reset(
            self._reset_stepper,
            addr("fmi2Reset"),
            addr("fmi2SetupExperiment"),
            addr("fmi2EnterInitializationMode"),
            addr("fmi2ExitInitializationMode"),
            ctypes.addressof(self._vr_p) if n_par else 0,
            ctypes.addressof(self._val_p) if n_par else 0,
            n_par,
        )

    def reset(
        self, x0: ArrayLike, index: ArrayLike | None = None, *, allow_outside: bool | None = None
    ) -> NDArray[np.float64]:
        """Reset all instances to ``x0`` ``(n, n_x)``, or those in ``index`` to ``(k, n_x)``.

        Each instance gets ``fmi2Reset`` → parameters → state → setup → initialize, made from C
        for all of them in one call (through ctypes where the extension is not built), in the
        order of ``index`` (a repeated index ends with its last row). The same as resetting them
        one by one, errors included: the instances before a rejected state are reset, the
        rejected one is left needing a reset, the rest are not touched. A finite row outside
        ``X`` is refused before any instance is reset, unless ``allow_outside`` (None: the
        plant's :attr:`allow_outside`).

        Raises:
            OutsideBoxError: a row is outside ``X`` (the message names the instance).
            SpecError: ``x0`` is not numeric or has the wrong shape, or a row is not finite.
            IndexError: an index is out of range.
            FMUError: the FMU rejects a state (e.g. outside the variable's declared range).
        """
        try:
            x0a = np.ascontiguousarray(x0, dtype=np.float64)
        except (TypeError, ValueError) as e:
            raise SpecError(
                f"x0 must be numbers for {self.spec.state_names}, got {x0!r}: {e}"
            ) from None
        idx = np.arange(self.n) if index is None else np.asarray(index, dtype=np.int64).reshape(-1)
        idx = np.ascontiguousarray(idx, dtype=np.int64)
        if x0a.shape != (len(idx), self.spec.n_x):
            raise SpecError(
                f"x0 must have shape ({len(idx)}, {self.spec.n_x}) for {len(idx)} instances, "
                f"got {x0a.shape}"
            )
        if idx.size and (idx.min() < 0 or idx.max() >= self.n):
            raise IndexError(f"instance index out of range 0..{self.n - 1}: {idx.tolist()}")
        finite = np.isfinite(x0a).all(axis=1)
        if not self._allowed(allow_outside):
            lo, hi = self._bounds["X"]
            if not ((x0a >= lo) & (x0a <= hi)).all():  # NaN compares False: look closer
                out = ((x0a < lo) | (x0a > hi)).any(axis=1) & finite
                if out.any():
                    X, names = self.spec.X, self.spec.state_names
                    check_inside(x0a[out], X, "X", names, "state", idx[out])
        k = len(idx) if finite.all() else int(np.argmin(finite))  # rows before the first bad one
        if k:
            pos, code = _FMI.reset_some(self._reset_stepper, idx.ctypes.data, k, x0a.ctypes.data)
            done = idx[:k] if pos < 0 else idx[:pos]
            self._k[done] = 0
            self._broken[done] = False
            if self._x0_params is not None:
                self._read_back(done, x0a)
            if pos >= 0:  # as one by one: it needs a reset, the later ones are as they were
                i = int(idx[pos])
                self._broken[i] = True
                raise self._insts[i].fail(_RESET_CALLS[code // 10], code % 10)
        if k < len(idx):
            self._check_x0(x0a[k])  # raises the SpecError of a one-by-one reset
        return self._X[idx].copy()

    def _read_back(self, done: NDArray[np.int64], x0a: NDArray[np.float64]) -> None:
        """After a reset through initial-state parameters: read the states of the instances
        ``done`` (reset to the first rows of ``x0a``, a repeated one to its last) into their rows
        and check them against ``x0``; a mismatching or failing instance needs a reset."""
        nx = self.spec.n_x
        last = {int(i): p for p, i in enumerate(done.tolist())}
        errors: list[FMUError] = []
        for i, p in last.items():
            inst = self._insts[i]
            status = inst.get_real(
                inst.c_component, self._vr_x, self._n_x, ctypes.byref(self._x_buf, i * nx * 8)
            )
            try:
                if status > 1:
                    raise inst.fail("fmi2GetReal", status)
                self._check_read_back(x0a[p], self._X[i])
            except FMUError as e:
                self._broken[i] = True
                errors.append(e)
        if errors:
            raise errors[0]

    def step(
        self, u: ArrayLike, w: ArrayLike | None = None, *, allow_outside: bool | None = None
    ) -> NDArray[np.float64]:
        """Step all instances: ``u`` ``(n, n_u)``, ``w`` ``(n, n_w)`` or None -> ``(n, n_x)``.

        Raises:
            OutsideBoxError: a row of ``u`` is outside ``U`` or of ``w`` outside ``W``, unless
                ``allow_outside`` (None: the plant's :attr:`allow_outside`); nothing is stepped.
            SpecError: ``u`` or ``w`` is not numeric, misshaped or not finite (nothing stepped).
            FMUError: an instance failed (the others stepped); it needs a reset.
        """
        if self._broken.any():
            bad = np.flatnonzero(self._broken).tolist()
            raise FMUError(f"instances {bad} are undefined after an FMU error; reset them first")
        nu, spec, bounds = self._nu, self.spec, self._bounds
        # the common case in a few array operations; anything else is refused by the full checks
        try:
            ua = np.asarray(u, dtype=np.float64)
            wa = None if w is None else np.asarray(w, dtype=np.float64)
        except (TypeError, ValueError):
            ua, wa = self._full_checks(u, w, allow_outside)
        if ua.shape != (self.n, nu) or (wa is not None and wa.shape != (self.n, spec.n_w)):
            ua, wa = self._full_checks(u, w, allow_outside)
        allowed = self._allowed(allow_outside)
        if allowed:
            if not np.isfinite(ua).all() or (wa is not None and not np.isfinite(wa).all()):
                self._full_checks(u, w, allow_outside)
            self._IN_u[...] = ua
        else:
            lo, hi = bounds["U"]
            ok = ((ua >= lo) & (ua <= hi)).all()  # NaN compares False
            if ok and wa is not None:
                lo, hi = bounds["W"]
                ok = ((wa >= lo) & (wa <= hi)).all()
            if not ok:
                self._full_checks(u, w, allow_outside)
            # on a bound of U up to rounding: onto it (the FMU's declared range is exact)
            np.maximum(ua, spec.U.lo, out=self._IN_u)
            np.minimum(self._IN_u, spec.U.hi, out=self._IN_u)
        if wa is None:
            self._IN[:, nu:] = self.disturbance_nominal
        else:
            np.add(self.disturbance_nominal, wa, out=self._IN[:, nu:])
        failures: list[str] = []
        if _FMI.step_all(self._stepper):  # every instance steps on its own
            names = {1: "fmi2SetReal", 2: "fmi2DoStep", 3: "fmi2GetReal"}
            for i, code in enumerate(self._status):
                if code:  # the failing instance needs a reset; the others went on
                    self._broken[i] = True
                    err = self._insts[i].fail(names[code // 10], code % 10)
                    failures.append(f"instance {i}: {err}")
        self._k[~self._broken] += 1
        if failures:
            raise FMUError("; ".join(failures))
        return self._X.copy()

    def _full_checks(
        self, u: Any, w: Any, allow_outside: bool | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64] | None]:
        """``u`` and ``w`` checked one by one: a SpecError or OutsideBoxError naming the bad
        value and its instance, or the arrays."""
        spec = self.spec
        ua = check_vector(u, (self.n, self._nu), spec.input_names, "input")
        wa = (
            None
            if w is None
            else check_vector(w, (self.n, spec.n_w), spec.disturbance_names, "disturbance")
        )
        self._check_values(None, ua, wa, allow_outside)
        return ua, wa

    def close(self) -> None:
        """Free all instances now."""
        self._finalizer()


def _free_all(insts: list[_Instance]) -> None:
    for inst in insts:
        inst.free()


def _cstr_setup(params: CSTRParameters | None) -> dict[str, Any]:
    """Keyword arguments that make an FMU plant the CSTR, with parameters ``params`` if given.

    Without ``params`` nothing is written into the FMU: it runs on its own start values (an FMU
    built with other parameters keeps them; the toolkit never overwrites them behind the user's
    back). With ``params`` all of them are applied at every reset.
    """
    if params is None:
        return {"spec": CSTR_SPEC, "parameters": None, "disturbance_nominal": None}
    return {
        "spec": CSTR_SPEC,
        "parameters": cstr_parameters(params),
        "disturbance_nominal": [params.cAf, params.Tf],
    }


def cstr_plant(
    params: CSTRParameters | None = None,
    path: str | os.PathLike[str] | None = None,
    x0: ArrayLike | None = None,
    *,
    allow_outside: bool = False,
) -> FMUPlant:
    """The paper's CSTR as an :class:`FMUPlant` (spec :data:`~plantsim.cstr.CSTR_SPEC`)."""
    setup = _cstr_setup(params)
    return FMUPlant(path or cstr_fmu_path(), x0=x0, allow_outside=allow_outside, **setup)


def cstr_batch(
    n: int,
    params: CSTRParameters | None = None,
    path: str | os.PathLike[str] | None = None,
    *,
    allow_outside: bool = False,
) -> FMUPlantBatch:
    """``n`` CSTR instances as an :class:`FMUPlantBatch`."""
    setup = _cstr_setup(params)
    return FMUPlantBatch(path or cstr_fmu_path(), n, allow_outside=allow_outside, **setup)
