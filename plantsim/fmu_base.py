"""What :class:`~plantsim.fmu_plant.FMUPlant` and :class:`~plantsim.fmu_plant.FMUPlantBatch` share:
a :class:`~plantsim.spec.PlantSpec` mapped onto one FMU.

:class:`FMUPlantBase` loads the FMU (:class:`plantsim.fmi.FMULibrary`) and maps the spec's states,
inputs and disturbances onto its variables, by name or through a binding
(:mod:`plantsim.binding`); it holds the FMU parameters written at every reset, the nominal values
of the disturbance inputs, the value-reference arrays of the FMI calls, the boxes with their
rounding slack (:data:`~plantsim.plant.BOUND_TOL`) and the ``allow_outside`` flag, and makes the
reset sequence (``fmi2Reset`` -> parameters -> state -> setup -> initialize) and the stepper of
:data:`plantsim.fmi.STEPPER` for the plants' buffers.
"""

from __future__ import annotations

import ctypes
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi2 import fmi2Real, fmi2ValueReference
from numpy.typing import ArrayLike, NDArray

from plantsim import native
from plantsim.binding import bind_fmu, load_binding
from plantsim.errors import FMUError
from plantsim.fmi import STEPPER, FMUInstance, FMULibrary, FMUVariable, fmi_fast
from plantsim.plant import _slack, check_inside, check_vector
from plantsim.spec import PlantSpec, SpecError

__all__ = ["FMUPlantBase"]


class FMUPlantBase:
    """Shared set-up of FMUPlant and FMUPlantBatch: variable mapping, parameters, nominal inputs
    (see the module docstring); the plants call :meth:`_setup` first."""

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
        lib = FMULibrary(path)
        self._lib = lib
        if fmi_fast is None:  # the first plant on the pure path says so, once per process
            native.note_fallback("plantsim._fmi_fast")
        # the FMU parameters that take x0 at reset instead of the states (a binding's
        # initial_state "parameters"), and what a binding applied (plantsim.binding)
        self._x0_params: list[FMUVariable] | None = None
        self.binding_applied: dict[str, Any] | None = None
        if binding is not None:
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

    def _make_stepper(self, insts: list[FMUInstance], in_buf: Any, out_buf: Any, steps: Any) -> Any:
        """Bind the stepper (plantsim._fmi_fast, or its Python transcription) to these
        instances and buffers.

        The ctypes objects passed here are kept alive by ``self`` for as long as the stepper is.
        """
        addr = ctypes.addressof
        fn = ctypes.cast
        first = insts[0]
        self._comps = (ctypes.c_void_p * len(insts))(*[i.component for i in insts])
        self._status = (ctypes.c_int * len(insts))()
        return STEPPER.make(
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

    def _initialize(self, inst: FMUInstance, x0_buf: Any) -> None:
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
