"""``n`` independent instances of one FMU stepped together: :class:`FMUPlantBatch`.

What ``x``, ``u`` and ``w`` mean, the bounds, the errors and the pure path are those of
:mod:`plantsim.fmu_plant` (:class:`~plantsim.fmu_plant.FMUPlant` is one instance); here the
instances' inputs and outputs travel through one contiguous buffer each, and one call of
:data:`plantsim.fmi.STEPPER` makes the FMI calls of a step, or of a reset, of all of them.
"""

from __future__ import annotations

import ctypes
import os
import weakref
from collections.abc import Mapping
from typing import Any

import numpy as np
from fmpy.fmi2 import fmi2Real
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import FMUError
from plantsim.fmi import RESET_CALLS, STEPPER, FMUInstance
from plantsim.fmu_base import FMUPlantBase
from plantsim.plant import check_inside, check_vector
from plantsim.spec import PlantSpec, SpecError

__all__ = ["FMUPlantBatch"]


class FMUPlantBatch(FMUPlantBase):
    """``n`` independent instances of one FMU stepped together (a ``BatchPlant``).

    Inputs and outputs travel through one contiguous buffer each, filled and read by numpy in one
    operation; one call then makes the three FMI calls of every instance (from C, or one instance
    at a time through ctypes where :mod:`plantsim._fmi_fast` is not built).

    Args:
        path: the ``.fmu`` file.
        n: number of instances (at least 1).
        spec, parameters, disturbance_nominal, binding: as for
            :class:`~plantsim.fmu_plant.FMUPlant`.
        x0: initial states ``(n, n_x)`` or one ``(n_x,)`` for all (default: start values).
        allow_outside: as for :class:`~plantsim.fmu_plant.FMUPlant` (resets outside ``X``, steps
            outside ``U`` / ``W``).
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
        self._insts = [FMUInstance(self._lib, f"{spec.name}#{i}") for i in range(self.n)]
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

    def _bind_reset(self, inst: FMUInstance) -> None:
        """Give the stepper the reset sequence of :meth:`FMUPlantBase._initialize` (same library, so
        the same function addresses for every instance)."""
        addr = inst.address
        n_par = len(self._params)
        self._reset_stepper = self._stepper
        if self._x0_params is not None:
            # x0 goes into the initial-state parameters: a second stepper whose "states" are
            # those parameters, writing into a scratch buffer (the states are read back after)
            nx = self.spec.n_x
            self._x0_scratch = (fmi2Real * (self.n * nx))()
            first = self._insts[0]
            self._reset_stepper = STEPPER.make(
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
        STEPPER.bind_reset(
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
            pos, code = STEPPER.reset_some(self._reset_stepper, idx.ctypes.data, k, x0a.ctypes.data)
            done = idx[:k] if pos < 0 else idx[:pos]
            self._k[done] = 0
            self._broken[done] = False
            if self._x0_params is not None:
                self._read_back(done, x0a)
            if pos >= 0:  # as one by one: it needs a reset, the later ones are as they were
                i = int(idx[pos])
                self._broken[i] = True
                raise self._insts[i].fail(RESET_CALLS[code // 10], code % 10)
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
        if STEPPER.step_all(self._stepper):  # every instance steps on its own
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


def _free_all(insts: list[FMUInstance]) -> None:
    for inst in insts:
        inst.free()
