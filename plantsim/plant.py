"""The ``Plant`` interface: what "really happens" in the closed loop.

A plant holds a state ``x`` and advances it by one sampling period ``dt`` under an input ``u`` and a
disturbance ``w``. Plants that can snapshot their internal state (FMUs that support
``fmi2GetFMUstate``) also offer :meth:`Plant.save` / :meth:`Plant.restore`, which a supervisor
uses for look-ahead on the plant itself.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.spec import PlantSpec

__all__ = ["Plant", "BatchPlant"]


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

    def reset(self, x0: ArrayLike) -> NDArray[np.float64]:
        """Set the state to ``x0`` at ``t = 0`` and return it."""
        ...

    def step(self, u: ArrayLike, w: ArrayLike | None = None) -> NDArray[np.float64]:
        """Apply ``u`` (and disturbance ``w``, zero if None) for ``dt``; return the next state."""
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

    def reset(self, x0: ArrayLike, index: ArrayLike | None = None) -> NDArray[np.float64]:
        """Reset all instances (``x0`` of shape ``(n, n_x)``) or those in ``index``."""
        ...

    def step(self, u: ArrayLike, w: ArrayLike | None = None) -> NDArray[np.float64]:
        """Step every instance: ``u`` of shape ``(n, n_u)``, ``w`` of shape ``(n, n_w)``."""
        ...
