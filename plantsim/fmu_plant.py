"""Plants that are FMUs: any FMI 2.0 Co-Simulation FMU, stepped through FMPy on a fast path.

:class:`FMUPlant` drives one instance, :class:`~plantsim.fmu_batch.FMUPlantBatch` ``n``
independent instances of the same FMU (:mod:`plantsim.fmu_batch`). What the plant's ``x``, ``u``
and ``w`` mean is given by a :class:`~plantsim.spec.PlantSpec` whose names are FMI variable names:
states are outputs that can be set before initialization (``initial="exact"``), inputs and
disturbances are FMU inputs, and the disturbance ``w`` is additive around each disturbance input's
nominal value (its start value unless given). Our CSTR is one such configuration
(:func:`cstr_plant`, :func:`cstr_batch`), not a special case. An FMU with other names or
conventions (states set through parameters, absolute or deviation disturbance inputs) is driven
through a ``binding=`` (:class:`plantsim.binding.FMUBinding`).

Fast path. The FMI layer (:mod:`plantsim.fmi`) loads the library and instantiates it; each
``step`` then makes exactly three FMI calls (``fmi2SetReal``, ``fmi2DoStep``, ``fmi2GetReal``) on
preallocated buffers and checks their status codes, from C (:mod:`plantsim._fmi_fast`: one
Python-level call per step, or one per batch). The batch's ``reset`` makes the six calls of a reset
(below) from C as well, one Python call for all the instances it resets (the training env resets
many instances every step); the rest (validation, error reporting, single-plant reset, snapshots)
goes through ctypes. Setting an arbitrary state uses the standard sequence ``fmi2Reset`` →
parameters → states → setup → initialize, because FMI allows setting states only before
initialization completes.

Pure path. Where the extension was not built (or is hidden by ``PLANTSIM_NATIVE_DISABLE``) the
same FMI calls, in the same order, on the same buffers, with the same status checks and errors,
are made through ctypes — :meth:`FMUPlant.step` itself, and for the batch the transcription of
``_fmi_fast.c`` in :mod:`plantsim.fmi` — so the states are bit for bit those of the C path, only
each step costs more. The first plant built that way says so once on stderr.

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
import os
import weakref
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from fmpy.fmi2 import fmi2Real, fmi2True
from numpy.typing import ArrayLike, NDArray

from plantsim.cstr import CSTR_FMU_PARAMETERS, CSTR_SPEC, CSTRParameters
from plantsim.errors import FMUError
from plantsim.fmi import FMUInstance, fmi_fast
from plantsim.fmu_base import FMUPlantBase
from plantsim.fmu_batch import FMUPlantBatch
from plantsim.plant import check_vector
from plantsim.spec import PlantSpec, SpecError

__all__ = [
    "FMUError",
    "FMUPlant",
    "FMUSnapshot",
    "cstr_batch",
    "cstr_fmu_path",
    "cstr_parameters",
    "cstr_plant",
]

_TRUE = ctypes.c_int(fmi2True)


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


class FMUSnapshot:
    """A saved FMU state (``fmi2GetFMUstate``) of one :class:`FMUPlant`; freed when collected."""

    def __init__(self, plant: FMUPlant, handle: Any, k: int, state: NDArray[np.float64]) -> None:
        self._plant_ref = weakref.ref(plant)
        self.handle = handle
        self.k = k
        self.state = state
        self._finalizer = weakref.finalize(self, plant._inst.free_state, handle)


class FMUPlant(FMUPlantBase):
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
        self._inst = FMUInstance(self._lib, f"{spec.name}#0")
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
        if fmi_fast is not None:  # else the full step below is the pure path: the same calls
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
        assert fmi_fast is not None  # only built with the extension (see __init__)
        c_step, fail = fmi_fast.step, self._inst.fail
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
        handle = self._inst.get_state()
        return FMUSnapshot(self, handle, self._clock[0], self._x.copy())

    def restore(self, snapshot: FMUSnapshot) -> None:
        """Return to ``snapshot`` (``fmi2SetFMUstate``); it must come from this plant."""
        if not isinstance(snapshot, FMUSnapshot) or snapshot._plant_ref() is not self:
            raise ValueError("restore() needs a snapshot taken by save() on this same plant")
        self._inst.set_state(snapshot.handle)
        self._clock[0] = snapshot.k
        self._x[:] = snapshot.state
        self._broken[0] = False

    def close(self) -> None:
        """Free the FMU instance now (otherwise it is freed when the plant is collected)."""
        self._finalizer()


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
    """``n`` CSTR instances as an :class:`~plantsim.fmu_batch.FMUPlantBatch`."""
    setup = _cstr_setup(params)
    return FMUPlantBatch(path or cstr_fmu_path(), n, allow_outside=allow_outside, **setup)
