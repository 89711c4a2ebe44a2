"""Rollout storage of ``S`` agents and its GAE: SB3's ``RolloutBuffer`` layout with an agent axis.

:class:`Rollout` holds one rollout of every agent (float32, as SB3); :func:`compute_gae` fills its
advantages and returns with SB3's arithmetic in SB3's order, for any batch shape.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.buffers import RolloutBuffer

__all__ = ["Rollout", "compute_gae"]


@dataclass
class Rollout:
    """One rollout of ``S`` agents in SB3's ``RolloutBuffer`` layout, with an agent axis.

    Shapes: ``T = n_steps`` (the episode length), ``S`` agents, ``n = n_envs`` instances each;
    all float32 as in SB3. Index ``[t, j, i]`` is step ``t`` of instance ``i`` of agent ``j``.
    """

    observations: NDArray[np.float32]
    """Observations ``o_t`` ``(T, S, n, n_x)``."""
    actions: NDArray[np.float32]
    """Sampled (unclipped) actions ``a_t`` ``(T, S, n, n_u)``."""
    rewards: NDArray[np.float32]
    """Scaled rewards ``r̃_t`` incl. the truncation bootstrap ``(T, S, n)``."""
    episode_starts: NDArray[np.float32]
    """1 where ``o_t`` is the first observation of an episode ``(T, S, n)``."""
    values: NDArray[np.float32]
    """``V_old(o_t)`` ``(T, S, n)``."""
    log_probs: NDArray[np.float32]
    """``log π_old(a_t | o_t)`` ``(T, S, n)``."""
    advantages: NDArray[np.float32]
    """GAE advantages ``Â_t`` ``(T, S, n)`` (filled by :func:`compute_gae`)."""
    returns: NDArray[np.float32]
    """Value targets ``R̂_t = Â_t + V_old(o_t)`` ``(T, S, n)``."""

    @classmethod
    def empty(cls, T: int, S: int, n: int, n_x: int, n_u: int) -> Rollout:
        """A zeroed rollout of the given sizes."""

        def z(*shape: int) -> NDArray[np.float32]:
            return np.zeros(shape, dtype=np.float32)

        return cls(z(T, S, n, n_x), z(T, S, n, n_u), *(z(T, S, n) for _ in range(6)))

    @classmethod
    def from_buffers(cls, buffers: Sequence[RolloutBuffer]) -> Rollout:
        """Stack SB3 rollout buffers (one per agent, full, advantages computed, before ``get``).

        Raises:
            ValueError: a buffer is not full, already flattened by ``get``, or of other sizes.
        """
        if not buffers:
            raise ValueError("from_buffers needs at least one RolloutBuffer")
        for k, b in enumerate(buffers):
            if not b.full or b.generator_ready:
                raise ValueError(
                    f"buffer {k} must be full and not yet flattened by get() "
                    f"(full={b.full}, generator_ready={b.generator_ready})"
                )
        shapes = {(b.buffer_size, b.n_envs) for b in buffers}
        if len(shapes) != 1:
            raise ValueError(f"buffers differ in (n_steps, n_envs): {sorted(shapes)}")

        def st(name: str) -> NDArray[np.float32]:
            return np.stack([np.asarray(getattr(b, name), np.float32) for b in buffers], axis=1)

        return cls(
            st("observations"),
            st("actions"),
            st("rewards"),
            st("episode_starts"),
            st("values"),
            st("log_probs"),
            st("advantages"),
            st("returns"),
        )


def compute_gae(
    rewards: NDArray[np.float32],
    values: NDArray[np.float32],
    episode_starts: NDArray[np.float32],
    last_values: NDArray[np.float32],
    dones: NDArray[np.bool_],
    gamma: float,
    gae_lambda: float,
) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """GAE(λ) advantages and TD(λ) returns, SB3's arithmetic in SB3's order, any batch shape.

    ``δ_t = r_t + γ V_{t+1} (1 - d_{t+1}) - V_t``; ``Â_t = δ_t + γλ (1 - d_{t+1}) Â_{t+1}``;
    ``R̂_t = Â_t + V_t`` (Schulman et al. 2016, eq. 16; SB3
    ``RolloutBuffer.compute_returns_and_advantage``), where ``d_{t+1}`` is ``episode_starts[t+1]``
    and, after the last step, ``dones``; ``V_T`` is ``last_values``.

    Args:
        rewards: ``(T, ...)`` float32 (scaled, incl. any truncation bootstrap).
        values: ``V(o_t)`` ``(T, ...)`` float32.
        episode_starts: ``(T, ...)`` float32, 1 at the first step of an episode.
        last_values: ``V(o_T)`` of the observation after the last step ``(...)`` float32.
        dones: whether the last step ended an episode ``(...)`` bool.
        gamma: discount factor (per step).
        gae_lambda: GAE λ.

    Returns:
        ``(advantages, returns)``, both ``(T, ...)`` float32.
    """
    T = rewards.shape[0]
    advantages = np.zeros_like(rewards, dtype=np.float32)
    last_gae_lam: Any = 0
    for step in reversed(range(T)):
        if step == T - 1:
            next_non_terminal = 1.0 - dones.astype(np.float32)
            next_values = last_values
        else:
            next_non_terminal = 1.0 - episode_starts[step + 1]
            next_values = values[step + 1]
        delta = rewards[step] + gamma * next_values * next_non_terminal - values[step]
        last_gae_lam = delta + gamma * gae_lambda * next_non_terminal * last_gae_lam
        advantages[step] = last_gae_lam
    return advantages, advantages + values
