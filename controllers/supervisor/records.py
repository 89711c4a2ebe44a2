"""What a :class:`~controllers.supervisor.SafetySupervisor` reports: one :class:`Decision` per
step (with its :data:`SOURCES` and :data:`REASONS`) and the :class:`SupervisorStats` counters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

SOURCES = ("agent", "retrained", "backup_controller", "backup_table", "outside")
"""Where an applied input came from: the agent's first proposal, the agent after online
updates at this state, the backup controller, the certified backup table, or (outside ``R``)
whatever the fallback gave."""

REASONS = {
    "safe": "the agent's action keeps the predicted state in R",
    "retrained": "the agent's action became safe after online updates at this state",
    "max_itr_controller": "no safe action after max_itr updates; the backup controller's is safe",
    "max_itr_table": "no safe action after max_itr updates; certified input of the backup table",
    "outside_set": "the state is outside R: nothing is guaranteed; backup controller used",
    "outside_set_agent": "the state is outside R: nothing is guaranteed; no backup controller "
    "(or its input was refused), the agent's action applied",
    "outside_set_table": "the state is outside R: nothing is guaranteed; the backup controller's "
    "and the agent's inputs were refused (or absent), the backup table's input for the state's "
    "grid cell applied",
}
"""Reason codes of a :class:`Decision` and their texts."""


@dataclass(frozen=True)
class Decision:
    """What the supervisor did at one step (stored by the runner, one per step).

    Attributes:
        u_proposed: the agent's first proposal ``(n_u,)`` (normalized; NaN where it could not
            be made an input of that shape).
        u_applied: the input applied ``(n_u,)``.
        source: one of :data:`SOURCES`.
        tries: proposals checked (1 + updates for the agent; 0 outside R).
        updates: online updates made at this state.
        x_pred: the check's prediction for the applied input ``(n_x,)`` (NaN where none was made).
        margin: its scaled margin to the boundary of R (NaN where none was made).
        reason: a key of :data:`REASONS`.
        seconds: wall time of the decision (s).
        rejected: every input refused at this step, in order, as ``(who, why)``: ``who`` is
            ``"agent"``, ``"retrained k"`` (the proposal after ``k`` updates) or
            ``"backup_controller"``; ``why`` starts with ``"not real numbers"``, ``"wrong
            shape"``, ``"not finite"``, ``"outside U"`` (refused without the model) or
            ``"unsafe"`` (the check's prediction), followed by the details.
    """

    u_proposed: NDArray[np.float64]
    u_applied: NDArray[np.float64]
    source: str
    tries: int
    updates: int
    x_pred: NDArray[np.float64]
    margin: float
    reason: str
    seconds: float
    rejected: tuple[tuple[str, str], ...] = ()

    @property
    def text(self) -> str:
        """The reason in words."""
        return REASONS[self.reason]

    @property
    def why(self) -> str:
        """The reason in words and every refused input with why."""
        if not self.rejected:
            return self.text
        return f"{self.text}; refused: " + "; ".join(f"{w}: {y}" for w, y in self.rejected)

    @property
    def intervened(self) -> bool:
        """True when the applied input is not the agent's first proposal."""
        return self.source != "agent"


_new_object = object.__new__


def _decision(
    u_proposed: NDArray[np.float64],
    u_applied: NDArray[np.float64],
    source: str,
    tries: int,
    updates: int,
    x_pred: NDArray[np.float64],
    margin: float,
    reason: str,
    seconds: float,
    rejected: tuple[tuple[str, str], ...] = (),
) -> Decision:
    """``Decision(...)`` without the frozen dataclass's per-field ``object.__setattr__`` (a few µs
    of the safe step): the same fields, the same immutable object."""
    d = _new_object(Decision)
    d.__dict__.update(
        u_proposed=u_proposed, u_applied=u_applied, source=source, tries=tries, updates=updates,
        x_pred=x_pred, margin=margin, reason=reason, seconds=seconds, rejected=rejected,
    )  # fmt: skip
    return d


@dataclass
class SupervisorStats:
    """Counters since construction (or :meth:`SafetySupervisor.reset_stats`); a step that raises
    changes none of them."""

    steps: int = 0
    unsafe_proposals: int = 0
    """Steps whose first proposal was unsafe (refused, or predicted to leave R)."""
    resolved_by_retraining: int = 0
    updates: int = 0
    backup_controller: int = 0
    backup_table: int = 0
    outside: int = 0
    seconds_safe: float = 0.0
    """Total time of steps whose first proposal was safe."""
    seconds_retraining: float = 0.0
    """Total time of steps that needed updates or the backup."""
    refused_inputs: int = 0
    """Inputs refused without the model (not real numbers, wrong shape, not finite, outside U):
    proposals, retrained proposals and backup-controller inputs."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready counters plus derived shares."""
        d = dict(self.__dict__)
        d["resolved_share"] = self.resolved_by_retraining / max(self.unsafe_proposals, 1)
        d["mean_seconds_safe_step"] = self.seconds_safe / max(self.steps - self.unsafe_proposals, 1)
        d["mean_seconds_unsafe_step"] = self.seconds_retraining / max(self.unsafe_proposals, 1)
        return d
