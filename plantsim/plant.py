"""The ``Plant`` interface: what "really happens" in the closed loop.

A plant holds a state ``x`` and advances it by one sampling period ``dt`` under an input ``u`` and a
disturbance ``w``. Plants that can snapshot their internal state (FMUs that support
``fmi2GetFMUstate``) also offer :meth:`Plant.save` / :meth:`Plant.restore`, which a supervisor
uses for look-ahead on the plant itself.

A plant refuses what it cannot honour: a reset outside ``X``, an input outside ``U`` or a
disturbance outside ``W`` raises :class:`OutsideBoxError` naming the value, the bound and the
index (a value on a bound up to rounding, :data:`BOUND_TOL` of the box's width, is inside),
unless the plant was made with ``allow_outside=True`` or the call passes it — for studies of what
happens outside (a model instance predicting from any state, a run that leaves ``X``).
Non-numeric, non-finite and misshaped values are a :class:`~plantsim.spec.SpecError` always.
:func:`check_vector` and :func:`check_inside` are those checks, shared by the implementations.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import OutsideBoxError
from plantsim.spec import Box, PlantSpec, SpecError

__all__ = [
    "BOUND_TOL",
    "BatchPlant",
    "OutsideBoxError",
    "Plant",
    "check_inside",
    "check_vector",
]

BOUND_TOL = 1e-9
"""How far past a bound a value may lie and still count as on it (rounding), as a fraction of
the box's width in that coordinate (the same fraction of the bound's magnitude for a flat one)."""


def check_vector(
    v: Any, shape: tuple[int, ...], names: Sequence[str], what: str
) -> NDArray[np.float64]:
    """``v`` as a float64 array of ``shape`` (a ``(n,)`` vector or a ``(k, n)`` batch), finite.

    A scalar is taken for a one-element vector. Raises :class:`~plantsim.spec.SpecError` naming
    the non-numeric value, the wrong shape, or the non-finite entry (its name and, in a batch,
    its row, as ``instance i``).
    """
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise SpecError(
            f"{what} must be numbers for {tuple(names)}, got {v!r} ({type(v).__name__}): {e}"
        ) from None
    if len(shape) == 1 and a.ndim == 0:
        a = a.reshape(1)
    if a.shape != shape:
        rows = f" for {shape[0]} instances" if len(shape) == 2 else ""
        raise SpecError(
            f"{what} must have shape {shape} for {tuple(names)}{rows}, got shape {a.shape}"
        )
    if not np.all(np.isfinite(a)):
        pos = np.argwhere(~np.isfinite(a))[0]
        j = int(pos[-1])
        where = f"instance {int(pos[0])}: " if a.ndim == 2 else ""
        raise SpecError(f"{where}{what} {names[j]} = {float(a[tuple(pos)])} is not finite")
    return a


def _slack(box: Box) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    tol = BOUND_TOL * np.where(box.width > 0.0, box.width, np.maximum(np.abs(box.hi), 1.0))
    return box.lo - tol, box.hi + tol


def check_inside(
    a: NDArray[np.float64],
    box: Box,
    box_name: str,
    names: Sequence[str],
    what: str,
    instances: Sequence[int] | NDArray[np.int64] | None = None,
) -> None:
    """Raise :class:`OutsideBoxError` unless every row of ``a`` (``(n,)`` or ``(k, n)``, finite)
    lies in ``box`` up to :data:`BOUND_TOL`; the message names the value, the bound, the index
    and (in a batch) the instance: ``instances[row]``, or the row itself without them."""
    lo, hi = _slack(box)
    bad = (a < lo) | (a > hi)
    if not bad.any():
        return
    pos = np.argwhere(bad)[0]
    j = int(pos[-1])
    val = float(a[tuple(pos)])
    side, bound = (
        ("below its lower", box.low[j]) if val < lo[j] else ("above its upper", box.high[j])
    )
    if a.ndim == 2:
        row = int(pos[0])
        where = f"instance {int(instances[row]) if instances is not None else row}: "
    else:
        where = ""
    raise OutsideBoxError(
        f"{where}{what} {names[j]} = {val!r} (index {j}) is {side} bound {bound!r} in "
        f"{box_name} = [{box.low[j]!r}, {box.high[j]!r}] by {abs(val - bound):.3g}; the plant "
        "refuses it (pass allow_outside=True to the plant or to the call to study what "
        "happens outside)"
    )


@runtime_checkable
class Plant(Protocol):
    """One plant instance: ``reset(x0)``, then ``step(u, w) -> x`` once per sampling period."""

    spec: PlantSpec

    @property
    def state(self) -> NDArray[np.float64]:
        """Current state, shape ``(n_x,)`` (a copy)."""
        ...

    @property
    def t(self) -> float:
        """Current time (min) since the last reset."""
        ...

    def reset(self, x0: ArrayLike, *, allow_outside: bool | None = None) -> NDArray[np.float64]:
        """Set the state to ``x0`` at ``t = 0`` and return it; ``x0`` outside ``X`` is refused
        unless ``allow_outside`` (None: the plant's own setting)."""
        ...

    def step(
        self, u: ArrayLike, w: ArrayLike | None = None, *, allow_outside: bool | None = None
    ) -> NDArray[np.float64]:
        """Apply ``u`` (and disturbance ``w``, zero if None) for ``dt``; return the next state.
        ``u`` outside ``U`` or ``w`` outside ``W`` is refused unless ``allow_outside``."""
        ...

    def save(self) -> Any:
        """An opaque snapshot of the full internal state (for look-ahead)."""
        ...

    def restore(self, snapshot: Any) -> None:
        """Return to a snapshot taken by :meth:`save` on this instance."""
        ...


@runtime_checkable
class BatchPlant(Protocol):
    """``n`` independent plant instances stepped together; arrays are batch-first ``(n, ...)``."""

    spec: PlantSpec
    n: int

    @property
    def states(self) -> NDArray[np.float64]:
        """Current states, shape ``(n, n_x)`` (a copy)."""
        ...

    def reset(
        self, x0: ArrayLike, index: ArrayLike | None = None, *, allow_outside: bool | None = None
    ) -> NDArray[np.float64]:
        """Reset all instances (``x0`` of shape ``(n, n_x)``) or those in ``index``; as
        :meth:`Plant.reset` for states outside ``X``."""
        ...

    def step(
        self, u: ArrayLike, w: ArrayLike | None = None, *, allow_outside: bool | None = None
    ) -> NDArray[np.float64]:
        """Step every instance: ``u`` of shape ``(n, n_u)``, ``w`` of shape ``(n, n_w)``; as
        :meth:`Plant.step` for values outside ``U`` or ``W``."""
        ...
