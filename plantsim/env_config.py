"""The settings of the training environments, :class:`EnvConfig`, importable without them.

A study config nests an :class:`EnvConfig`; this module needs neither gymnasium nor
stable-baselines3 (nor torch), which only the environments themselves (:mod:`plantsim.envs`)
import. What each option means is described there.

Example:
    >>> cfg = EnvConfig.without_cis()
    >>> (cfg.initial_states, cfg.reward_set, cfg.state_reset)
    ('box', 'box', 'box')
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from plantsim.errors import ConfigError

__all__ = ["EnvConfig"]

_SET_CHOICES = ("safe", "box")
_RESET_CHOICES = ("safe", "box", "none")


@dataclass(frozen=True)
class EnvConfig:
    """Settings of :class:`~plantsim.envs.CISEnv` / :class:`~plantsim.envs.CISVecEnv`; defaults: the
    paper's with-CIS setup.

    Example:
        >>> try:
        ...     EnvConfig(reward_set="cis")
        ... except ConfigError as e:
        ...     print(e)
        EnvConfig.reward_set = 'cis' is not valid; choose one of: safe, box
    """

    episode_steps: int = 200
    """Steps per episode (paper Sec. 5.2); an episode ends by truncation after this many."""
    r1: float = 10_000.0
    """Constant reward inside the reward set (paper eq. 28), used when no ``StageReward`` given."""
    r2: float = -1_000.0
    """Reward when the prediction leaves the reward set (paper eq. 28)."""
    initial_states: str = "safe"
    """Where ``x̂_0`` is sampled uniformly: ``"safe"`` (S, paper Sec. 3.1) or ``"box"`` (X)."""
    reward_set: str = "safe"
    """The set whose membership of ``x̂'`` earns ``r1``: ``"safe"`` (S) or ``"box"`` (X)."""
    state_reset: str = "safe"
    """Reset ``x̂' := x̂`` when ``x̂'`` leaves ``"safe"`` (S) or ``"box"`` (X); ``"none"``: no
    reset, the episode *terminates* when ``x̂'`` leaves X (its last observation is clipped to the
    observation space; ``info["x"]`` keeps the true state)."""

    def __post_init__(self) -> None:
        if self.episode_steps < 1:
            raise ConfigError(f"EnvConfig.episode_steps must be >= 1, got {self.episode_steps}")
        if not self.r1 > self.r2:
            raise ConfigError(
                f"EnvConfig needs r1 > r2 (paper Sec. 3.1), got r1 = {self.r1}, r2 = {self.r2}"
            )
        for name, choices in (
            ("initial_states", _SET_CHOICES),
            ("reward_set", _SET_CHOICES),
            ("state_reset", _RESET_CHOICES),
        ):
            v = getattr(self, name)
            if v not in choices:
                raise ConfigError(
                    f"EnvConfig.{name} = {v!r} is not valid; choose one of: {', '.join(choices)}"
                )

    @classmethod
    def without_cis(cls, **kw: Any) -> EnvConfig:
        """RL without CIS (paper Sec. 5.4): sampling, reward and reset all on the box X."""
        return cls(**{"initial_states": "box", "reward_set": "box", "state_reset": "box", **kw})

    @property
    def max_score(self) -> float:
        """Highest possible episode score with the constant ``r1`` (``200 × 10,000 = 2e6``)."""
        return self.episode_steps * self.r1
