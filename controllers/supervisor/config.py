"""What a :class:`~controllers.supervisor.SafetySupervisor` is built from: its settings
(:class:`SupervisorConfig`) and what it needs of its agent (:class:`OnlineAgent`) and its
certified backup (:class:`BackupSource`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import ConfigError

_INT_FIELDS = {
    "max_itr": (0, "online updates at one state before the backup; 0: the backup at once"),
    "n_tuples": (1, "tuples per online update"),
    "n_epochs": (1, "gradient steps per online update"),
    "anchor_size": (0, "safe steps kept as anchors; 0: none"),
    "lesson_size": (0, "corrections kept as anchors; 0: none"),
    "seed": (0, "seed of the tuple generator"),
}


@runtime_checkable
class OnlineAgent(Protocol):
    """What Algorithm 2 needs of an agent: act, sample its stochastic policy, be updated."""

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """Deterministic input ``(n_u,)`` at state ``x`` ``(n_x,)``."""
        ...

    def sample(self, x: ArrayLike, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """``n`` inputs ``(n, n_u)`` from the stochastic policy at one state ``x``."""
        ...

    def online_update(
        self,
        x: ArrayLike,
        u: ArrayLike,
        r: ArrayLike,
        x_next: ArrayLike,
        *,
        learning_rate: float,
        n_epochs: int,
        anchor_x: ArrayLike | None = None,
        anchor_u: ArrayLike | None = None,
        anchor_weight: float = 0.0,
    ) -> dict[str, float]:
        """One policy update from tuples ``(x, u, r, x̂')`` (paper Alg. 2, "Update RL policy")."""
        ...


class BackupSource(Protocol):
    """A certified backup: ``backup_input(x)`` for any ``x`` in ``R`` (e.g. an InvariantSet)."""

    def backup_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """A certified safe input for ``x``."""
        ...


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of :class:`SafetySupervisor` (Algorithm 2 and its online update).

    The update's settings are the supervisor's own, not the offline PPO preset's: the offline
    learning rate (1e-4) moves the policy too little per update to resolve an unsafe state, and
    plain PPO updates at single states were measured to make the agent worse elsewhere (the
    anchor term, see :meth:`controllers.ppo.CISPPO.online_update`).

    The integer settings must be integers (``int`` or a NumPy integer, not ``bool``; stored as
    ``int``): ``max_itr = inf`` or ``1.5`` is a :class:`~plantsim.config.ConfigError`, here as in
    :func:`~plantsim.config.from_dict`.
    """

    max_itr: int = 10
    """Online updates allowed at one state before the backup (paper ``maxItr``; 0: backup at
    once). Finite: the guarantee holds for any finite value (:mod:`controllers.supervisor`)."""
    n_tuples: int = 10
    """Tuples per update, drawn from the stochastic policy at ``x_k`` (paper Sec. 6.3: 10)."""
    learning_rate: float = 1e-3
    """Adam step size of each online update."""
    n_epochs: int = 10
    """Gradient steps per online update (full batch)."""
    anchor_weight: float = 1.0
    """Weight of the anchor term (0: the paper's plain PPO update)."""
    anchor_size: int = 256
    """How many states with a checked-safe agent action serve as anchors: a uniform sample
    (reservoir) over every such step so far, so the anchors cover where the loop has been."""
    anchor_sampling: str = "reservoir"
    """``"reservoir"`` (uniform over all safe steps so far) or ``"recent"`` (the last ones)."""
    lesson_size: int = 512
    """How many corrections are kept as anchors too: at a state where the agent was unsafe, the
    input finally applied (retrained, backup controller or certified table) — so the agent learns
    the backup's safe action instead of being rescued at the same place again (beyond the
    paper; 0 turns it off)."""
    use_backup_controller: bool = True
    """After ``max_itr``: try the backup controller (if given) before the backup table."""
    seed: int = 0
    """Seed of the generator that draws the tuples' inputs."""

    def __post_init__(self) -> None:
        if self.anchor_sampling not in ("reservoir", "recent"):
            raise ConfigError(
                f"SupervisorConfig.anchor_sampling = {self.anchor_sampling!r} is not valid; "
                "choose one of: reservoir, recent"
            )
        for name, (least, what) in _INT_FIELDS.items():
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < least:
                raise ConfigError(
                    f"SupervisorConfig.{name} must be a finite integer >= {least} ({what}), "
                    f"got {v!r}"
                )
            object.__setattr__(self, name, int(v))
        for name, positive in (("learning_rate", True), ("anchor_weight", False)):
            v = getattr(self, name)
            real = (int, float, np.integer, np.floating)
            ok = isinstance(v, real) and not isinstance(v, (bool, np.bool_))
            if not (ok and math.isfinite(v) and (v > 0 if positive else v >= 0)):
                raise ConfigError(
                    f"SupervisorConfig.{name} must be a finite number {'>' if positive else '>='}"
                    f" 0, got {v!r}"
                )
        if not isinstance(self.use_backup_controller, (bool, np.bool_)):
            raise ConfigError(
                "SupervisorConfig.use_backup_controller must be true or false, got "
                f"{self.use_backup_controller!r}"
            )
