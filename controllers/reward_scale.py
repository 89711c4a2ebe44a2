"""Reward scaling by the running spread of the discounted return, for one agent or many.

The arithmetic of SB3's ``VecNormalize(norm_obs=False, norm_reward=True)``, in SB3's order: each
agent keeps the discounted return ``R ← γR + r`` of each of its instances (reset at episode
ends), the running mean, variance and count of ``R`` over its instances (SB3's
``RunningMeanStd`` parallel update, started at count ``1e-4``), and scales rewards to
``r̃ = clip(r / √(Var R + 1e-8), ±10)``. :class:`ReturnScale` holds ``S`` agents as rows; one
agent (:class:`controllers.ppo.RewardNormalizer`, ``CISPPO``'s online updates) is ``S = 1``,
the batched trainer (:class:`controllers.batched.BatchedPPO`) ``S`` seeds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["ReturnScale"]


class ReturnScale:
    """The reward scale of ``S`` agents of ``n`` instances each; row ``j`` is agent ``j``.

    Args:
        S: agents.
        n: instances per agent.
        gamma: discount factor of the return.
    """

    epsilon = 1e-8
    """Added to the variance before its square root."""
    clip_reward = 10.0
    """Scaled rewards are clipped to ``±clip_reward``."""

    def __init__(self, S: int, n: int, gamma: float) -> None:
        self.gamma = gamma
        self.returns = np.zeros((S, n))
        """Discounted return of every instance so far in its episode ``(S, n)``."""
        self.mean = np.zeros(S)
        """Running mean of the return, per agent ``(S,)``."""
        self.var = np.ones(S)
        """Running variance of the return, per agent ``(S,)``."""
        self.count = np.full(S, 1e-4)
        """Samples behind the running statistics, per agent (SB3's ``epsilon`` to start)."""

    def __call__(self, rewards: NDArray[Any], dones: NDArray[np.bool_]) -> NDArray[np.float32]:
        """Scaled float32 rewards ``(S, n)`` for raw rewards ``(S, n)``; resets at ``dones``."""
        self.returns = self.returns * self.gamma + rewards
        arr, n = self.returns, self.returns.shape[1]
        # RunningMeanStd.update without np.mean/np.var's dispatch overhead (same operations)
        batch_mean = np.add.reduce(arr, axis=1) / n
        x = arr - batch_mean[:, None]
        batch_var = np.add.reduce(x * x, axis=1) / n
        delta = batch_mean - self.mean
        tot = self.count + n
        self.mean = self.mean + delta * n / tot
        m_2 = self.var * self.count + batch_var * n + np.square(delta) * self.count * n / tot
        self.var = m_2 / tot
        self.count = n + self.count
        clip = self.clip_reward
        scaled = np.clip(rewards / np.sqrt(self.var + self.epsilon)[:, None], -clip, clip)
        self.returns[dones] = 0
        return scaled.astype(np.float32)

    def factor(self, j: int = 0) -> float:
        """The factor agent ``j``'s rewards are multiplied by now, ``1 / √(Var R + 1e-8)``."""
        return float(1.0 / np.sqrt(self.var[j] + self.epsilon))

    def stats(self, j: int = 0) -> dict[str, float]:
        """Agent ``j``'s running ``mean``, ``var`` and ``count`` (the state a saved agent keeps)."""
        return {
            "mean": float(self.mean[j]),
            "var": float(self.var[j]),
            "count": float(self.count[j]),
        }

    def set_stats(self, j: int, mean: float, var: float, count: float) -> None:
        """Set agent ``j``'s running statistics (as :meth:`stats` gives them)."""
        self.mean[j], self.var[j], self.count[j] = mean, var, count
