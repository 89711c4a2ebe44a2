"""The supervisor's input validation: every input that could reach the plant made an array of
shape ``(n_u,)`` of finite real numbers in ``U``, or refused with why; the state checked likewise.

The rules (what is normalized, what is refused and how it is worded) are those of
:mod:`controllers.supervisor`; :class:`InputValidator` applies them for one plant's
:class:`~plantsim.spec.PlantSpec`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.spec import PlantSpec, SpecError

_F64 = np.dtype(np.float64)


class InputValidator:
    """Validates inputs and states of one plant (its spec's ``n_x``, ``n_u``, ``U`` and names).

    Args:
        spec: the plant's spec.
    """

    def __init__(self, spec: PlantSpec) -> None:
        self.spec = spec
        nx, nu = spec.n_x, spec.n_u
        self._nan_u = np.full(nu, np.nan)
        # the constants, as Python objects (the safe step's fast path)
        self._x_shape, self._u_shape, self._n_u = (nx,), (nu,), nu
        self._u_box = tuple(zip(spec.U.low, spec.U.high, strict=True))

    def validate(self, u: Any) -> tuple[NDArray[np.float64], str]:
        """``u`` as a fresh float64 input ``(n_u,)`` and ``""``, or, when it must be refused
        (:mod:`controllers.supervisor`), ``(n_u,)`` (NaN where it has no such form) and why.
        """
        if type(u) is np.ndarray and u.dtype is _F64 and u.shape == self._u_shape:
            a = u.copy()  # the common case: what the agents return
        else:
            a, why = self._normalize(u)
            if why:
                return a, why
        # lo <= v <= hi is False for NaN too; one input (the common case) without a loop
        if self._n_u == 1:
            lo, hi = self._u_box[0]
            if lo <= a.item() <= hi:
                return a, ""
            return a, self._why_value(a)
        for v, (lo, hi) in zip(a.tolist(), self._u_box, strict=False):  # both n_u long
            if not lo <= v <= hi:
                return a, self._why_value(a)
        return a, ""

    def _normalize(self, u: Any) -> tuple[NDArray[np.float64], str]:
        try:
            raw = np.asarray(u)
        except (TypeError, ValueError) as e:  # e.g. a ragged list
            return self._nan_u.copy(), f"not real numbers ({type(e).__name__}: {e})"
        if raw.dtype.kind not in "iuf":
            return self._nan_u.copy(), f"not real numbers (dtype {raw.dtype}, value {u!r})"
        n = self._n_u
        if raw.size != n or (raw.ndim > 0 and max(raw.shape) != n):
            return self._nan_u.copy(), (
                f"wrong shape {raw.shape}: an input is ({n},) {self.spec.input_names} "
                f"(normalized from any shape with {n} entries along one axis)"
            )
        return raw.astype(np.float64).reshape(n), ""

    def _why_value(self, a: NDArray[np.float64]) -> str:
        spec = self.spec
        parts = [f"{name} = {v!r}" for name, v in zip(spec.input_names, a.tolist(), strict=True)]
        if not np.isfinite(a).all():
            return "not finite: " + ", ".join(parts)
        lo, hi = spec.U.low, spec.U.high
        out = [
            f"{parts[i]} {spec.input_units[i]} not in [{lo[i]}, {hi[i]}]"
            for i, v in enumerate(a.tolist())
            if not lo[i] <= v <= hi[i]
        ]
        return "outside U: " + ", ".join(out)

    def state(self, x: ArrayLike) -> NDArray[np.float64]:
        """``x`` as a float64 state ``(n_x,)`` (the array itself if it is one).

        Raises:
            SpecError: ``x`` has another shape or is not finite.
        """
        # np.asarray returns a float64 array itself: skip the call for it (the runner's case)
        xa = x if type(x) is np.ndarray and x.dtype is _F64 else np.asarray(x, dtype=np.float64)
        # a sum is finite only if every term is (an overflow falls through to the exact test)
        if xa.shape != self._x_shape or not (
            math.isfinite(sum(xa.tolist())) or np.isfinite(xa).all()
        ):
            spec = self.spec
            raise SpecError(
                f"state must be finite with shape ({spec.n_x},) {spec.state_names}, got {xa!r}"
            )
        return xa
