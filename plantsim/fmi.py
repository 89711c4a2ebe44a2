"""The FMI 2.0 Co-Simulation layer under the FMU plants: load an FMU, instantiate it, call it.

In the spirit of FMPy's ``fmi2.py``, one level above it: :class:`FMULibrary` is one extracted
FMU (its model description, its Real variables by name, the log of each of its instances);
:class:`FMUInstance` one component of it, with ``fmi2SetReal``, ``fmi2DoStep`` and ``fmi2GetReal``
pre-bound for the fast path, any other FMI call by name (:meth:`FMUInstance.call`, a non-OK status
raising :class:`~plantsim.errors.FMUError` with the FMU's own log message) and the save / restore
of its FMU state. What a plant's ``x``, ``u`` and ``w`` mean is not known here
(:mod:`plantsim.fmu_plant`).

Fast path. The FMI calls of steps and resets of many instances are made from C by the small
extension :mod:`plantsim._fmi_fast`, which receives the addresses of the functions FMPy resolved
(one Python-level call per step, or one per batch, instead of three ctypes calls per instance).
:data:`STEPPER` is that extension, or where it was not built (or is hidden by
``PLANTSIM_NATIVE_DISABLE``, :mod:`plantsim.native`) :class:`_PyFMIFast`, a transcription of
``_fmi_fast.c`` with its interface: the same FMI calls, in the same order, on the same buffers,
with the same status codes, made through ctypes one instance at a time.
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
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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
)

from plantsim import native
from plantsim.errors import FMUError

__all__ = [
    "RESET_CALLS",
    "STEPPER",
    "FMUInstance",
    "FMULibrary",
    "FMUVariable",
    "fmi_fast",
]

_STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
RESET_CALLS = {
    1: "fmi2SetReal",
    4: "fmi2Reset",
    6: "fmi2SetupExperiment",
    7: "fmi2EnterInitializationMode",
    8: "fmi2ExitInitializationMode",
}
"""The FMI call behind each code ``// 10`` of a failed reset (``STEPPER.reset_some``)."""

fmi_fast = native.optional("plantsim._fmi_fast")
"""The C stepper, or None where it was not built (then :class:`_PyFMIFast` does its work)."""


_VOIDP = ctypes.c_void_p
_ZERO_INT, _ONE_INT, _ZERO_REAL = ctypes.c_int(0), ctypes.c_int(1), fmi2Real(0.0)


def _c_function(address: int) -> Any:
    """The ``int``-returning C function at ``address``, without argtypes: called, as
    :class:`FMUInstance`'s functions are, with ready-made ctypes objects of the C types of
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


STEPPER: Any = fmi_fast if fmi_fast is not None else _PyFMIFast
"""Who makes the FMI calls of batched steps and resets: the C extension or its transcription."""


@dataclass(frozen=True)
class FMUVariable:
    """One Real variable of an FMU's model description (value reference, causality, initial,
    start and declared range)."""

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


_LIBRARIES: weakref.WeakValueDictionary[int, FMULibrary] = weakref.WeakValueDictionary()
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


class FMULibrary:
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
        self.variables: dict[str, FMUVariable] = {}
        for v in md.modelVariables:
            if v.type != "Real":
                continue
            self.variables[v.name] = FMUVariable(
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

    def variable(self, name: str, role: str, causalities: tuple[str, ...]) -> FMUVariable:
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


class FMUInstance:
    """One FMU component (``name``, instantiated from ``lib``) with pre-bound FMI functions.

    Raises:
        FMUError: the FMU cannot be instantiated (the FMU's own log message if it gave one).
    """

    def __init__(self, lib: FMULibrary, name: str) -> None:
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
        # c_double), without the per-call conversion of FMPy's typed bindings.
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
        """The error of FMI call ``function`` returning ``status``, with the instance's last log
        message."""
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        msg = self._last_message()
        return FMUError(f"{function} returned {label}" + (f": {msg}" if msg else ""))

    def call(self, function: str, *args: Any) -> None:
        """Call FMI function ``function`` on this component through FMPy's typed binding.

        Raises:
            FMUError: the status is above ``fmi2Warning``.
        """
        status = getattr(self.slave.dll, function)(self.component, *args)
        if status > 1:
            raise self.fail(function, status)

    def address(self, function: str) -> int | None:
        """The address of FMI function ``function`` in this instance's library."""
        raw = ctypes.CDLL(self.slave.dll._name)
        return ctypes.cast(getattr(raw, function), ctypes.c_void_p).value

    def get_state(self) -> Any:
        """Save the component's full FMU state (``fmi2GetFMUstate``); its handle, to pass to
        :meth:`set_state` and :meth:`free_state`.

        Raises:
            FMUError: the FMU cannot get and set its state, or the call fails.
        """
        if not self.lib.md.coSimulation.canGetAndSetFMUstate:
            raise FMUError(f"{self.lib.path.name} cannot get and set its FMU state")
        handle = fmi2FMUstate()
        self.call("fmi2GetFMUstate", ctypes.byref(handle))
        return handle

    def set_state(self, handle: Any) -> None:
        """Return the component to a state saved by :meth:`get_state` (``fmi2SetFMUstate``)."""
        self.call("fmi2SetFMUstate", handle)

    def free_state(self, handle: Any) -> None:
        """Free a state saved by :meth:`get_state` (nothing once the component is freed)."""
        if self.alive:
            self.slave.dll.fmi2FreeFMUstate(self.component, ctypes.byref(handle))

    def free(self) -> None:
        """Free the component (once; later calls do nothing)."""
        if self.alive:
            self.alive = False
            try:
                self.slave.freeInstance()
            except Exception:  # noqa: BLE001 - nothing useful to do when freeing fails
                pass
