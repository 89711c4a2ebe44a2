"""The PPO hyperparameters (:class:`PPOConfig`, the paper's preset) and the memory check that
refuses sizes this machine cannot hold; light to import (numpy only, no torch or SB3), so study
configs that nest a ``PPOConfig`` load without the learning stack."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plantsim.errors import ConfigError

__all__ = [
    "BUFFER_BYTES_PER_STEP",
    "FMU_INSTANCE_BYTES",
    "PPOConfig",
    "available_memory",
    "check_memory",
]


FMU_INSTANCE_BYTES = 48 * 1024
"""Memory one more CSTR FMU instance in a batch takes, as the memory check counts it."""
BUFFER_BYTES_PER_STEP = 64
"""Rollout-buffer bytes per environment step (observation, action, reward, value, log-prob,
advantage, return, episode start), at least."""


def available_memory() -> int | None:
    """Bytes of memory available to new work (``MemAvailable`` of ``/proc/meminfo``), or None
    where that is not known."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_memory(needed: int, what: str) -> None:
    """Refuse ``what`` when it needs more than the memory available now, with both numbers.

    Raises:
        ConfigError: ``needed`` bytes exceed :func:`available_memory`.
    """
    free = available_memory()
    if free is not None and needed > free:
        raise ConfigError(
            f"{what} needs at least {needed / 2**30:,.1f} GiB of memory, more than the "
            f"{free / 2**30:,.1f} GiB available on this machine: make n_envs (or the number of "
            "runs trained together) smaller"
        )


@dataclass(frozen=True)
class PPOConfig:
    """PPO hyperparameters; the defaults are the paper's (Sec. 5.2) plus documented choices.

    Episodes and updates are counted in episodes of ``episode_steps`` steps; one update follows
    every ``n_envs`` episodes, which run side by side (``n_steps = episode_steps``).
    """

    episodes: int = 10_000
    """Training episodes (paper: 10,000; the sampling-efficiency study goes to 50,000)."""
    episode_steps: int = 200
    """Steps per episode (paper: 200); must equal the env's ``episode_steps``."""
    n_envs: int = 10
    """Episodes per update (paper: "batch size of 10 episodes"), run as parallel instances."""
    learning_rate: float = 1e-4
    """Adam step size, constant (paper: 1e-4). Constant, so training k episodes is exactly the
    first k episodes of a longer run (the sampling-efficiency study's checkpoints rely on it)."""
    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    batch_size: int = 500
    """Minibatch size (not in the paper). 500 = 4 minibatches per 2,000-step update: measured here
    to learn (after 2,000 episodes, 5 seeds: 2.1% failures with CIS vs 35.7% without) at a fraction
    of the cost of SB3's default 64 (31 minibatches per update)."""
    n_epochs: int = 10
    """Passes over each update's data (SB3 default; not in the paper)."""
    gae_lambda: float = 0.95
    """GAE parameter (SB3 default; not in the paper)."""
    clip_range: float = 0.2
    """PPO clip parameter (SB3 default and the PPO paper's; not in the paper)."""
    ent_coef: float = 0.0
    """Entropy bonus (SB3 default)."""
    vf_coef: float = 0.5
    """Value-loss weight (SB3 default)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip (SB3 default)."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layers of the separate policy and value MLPs (SB3 default, tanh)."""
    normalize_reward: bool = True
    """Scale rewards by the running std of the discounted return (why: :mod:`controllers.ppo`;
    the arithmetic: :mod:`controllers.reward_scale`)."""
    seed: int = 0
    """Seed of torch, numpy's global generator (SB3 minibatch shuffling) and the env instances."""

    def __post_init__(self) -> None:
        positive = ("episodes", "episode_steps", "n_envs", "batch_size", "n_epochs")
        for name in positive:
            v = getattr(self, name)
            if v < 1:
                raise ConfigError(f"PPOConfig.{name} must be >= 1, got {v}")
        if self.episodes % self.n_envs:
            raise ConfigError(
                f"PPOConfig.episodes = {self.episodes} must be a multiple of "
                f"n_envs = {self.n_envs} "
                "(one update per n_envs episodes)"
            )
        if not (self.learning_rate > 0 and 0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise ConfigError(
                f"PPOConfig needs learning_rate > 0, 0 < gamma <= 1, 0 <= gae_lambda <= 1; got "
                f"{self.learning_rate}, {self.gamma}, {self.gae_lambda}"
            )
        if self.seed < 0:
            raise ConfigError(f"PPOConfig.seed must be >= 0, got {self.seed}")
        # written so that NaN fails too
        if not self.clip_range > 0:
            raise ConfigError(f"PPOConfig.clip_range must be > 0, got {self.clip_range}")
        if not self.max_grad_norm > 0:
            raise ConfigError(f"PPOConfig.max_grad_norm must be > 0, got {self.max_grad_norm}")
        for name in ("ent_coef", "vf_coef"):
            v = getattr(self, name)
            if not (v >= 0 and np.isfinite(v)):
                raise ConfigError(f"PPOConfig.{name} must be a finite number >= 0, got {v}")
        arch = tuple(self.net_arch)
        if not arch or any(isinstance(n, bool) or int(n) != n or n < 1 for n in arch):
            raise ConfigError(
                f"PPOConfig.net_arch must be one or more positive layer widths, got {self.net_arch}"
            )
        if self.batch_size > self.steps_per_update:
            raise ConfigError(
                f"PPOConfig.batch_size = {self.batch_size} must be <= n_envs * episode_steps = "
                f"{self.steps_per_update} (the steps of one update: a larger minibatch is that "
                f"whole update); set batch_size <= {self.steps_per_update}"
            )
        check_memory(self.memory_estimate(), "one PPO agent (PPOConfig)")

    def memory_estimate(self, seeds: int = 1) -> int:
        """Bytes that training ``seeds`` agents of this config together holds at least: per
        environment one FMU instance (:data:`FMU_INSTANCE_BYTES`) and its share of the rollout
        buffer (:data:`BUFFER_BYTES_PER_STEP` per step), and the networks with their Adam
        moments (float32). A floor, not a forecast: it exists to refuse sizes no machine here
        can hold before any of it is allocated."""
        widths = (8, *(int(n) for n in self.net_arch), 8)  # 8: generous state / action widths
        params = 2 * sum(a * b + b for a, b in zip(widths[:-1], widths[1:], strict=True))
        per_env = FMU_INSTANCE_BYTES + self.episode_steps * BUFFER_BYTES_PER_STEP
        return seeds * (self.n_envs * per_env + 4 * 4 * params)

    @property
    def steps_per_update(self) -> int:
        """Environment steps between two updates (``n_envs * episode_steps``; paper: 2,000)."""
        return self.n_envs * self.episode_steps

    @property
    def total_steps(self) -> int:
        """Environment steps of the whole training (paper: 2,000,000)."""
        return self.episodes * self.episode_steps
