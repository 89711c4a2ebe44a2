"""The controller-side interfaces: a feedback law ``act(x) -> u`` and a supervisor ``certify``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Certified", "Controller", "Supervisor"]


@runtime_checkable
class Controller(Protocol):
    """A state-feedback controller. ``act`` maps a state ``(n_x,)`` to an input ``(n_u,)`` in U."""

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """The input to apply at state ``x``."""
        ...


@dataclass(frozen=True)
class Certified:
    """What a supervisor decided about one proposed input.

    Attributes:
        u_applied: the input to apply, shape ``(n_u,)``.
        intervened: True when ``u_applied`` is not the proposed input.
        reason: why (empty when the proposal was accepted as it was).
        record: the supervisor's full decision record, if it keeps one (e.g. a
            :class:`controllers.supervisor.Decision`); the runner stores it per step.
    """

    u_applied: NDArray[np.float64]
    intervened: bool
    reason: str = ""
    record: Any = None


@runtime_checkable
class Supervisor(Protocol):
    """Sits between a controller and the plant: ``certify(x, u) -> Certified``.

    A supervisor never falls back silently: every intervention comes back with its reason, and the
    closed-loop runner records it beside the proposed and applied inputs.
    """

    def certify(self, x: ArrayLike, u: ArrayLike) -> Certified:
        """Accept ``u`` at state ``x`` or replace it by a safe input."""
        ...
