"""Disturbance sequences ``w_k`` for closed-loop runs: ``disturbance(k, x, rng) -> w``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from plantsim.spec import Box

__all__ = ["UniformDisturbance", "ZeroDisturbance"]


@dataclass(frozen=True)
class UniformDisturbance:
    """``w_k`` drawn uniformly from the box ``W`` at every step (paper Sec. 6.2)."""

    W: Box

    def __call__(self, k: int, x: NDArray[np.float64], rng: np.random.Generator) -> NDArray:
        """A fresh sample of ``W``, shape ``(n_w,)``."""
        return rng.uniform(self.W.lo, self.W.hi)


@dataclass(frozen=True)
class ZeroDisturbance:
    """Nominal operation, ``w_k = 0``."""

    n_w: int

    def __call__(self, k: int, x: NDArray[np.float64], rng: np.random.Generator) -> NDArray:
        """Zeros, shape ``(n_w,)``."""
        return np.zeros(self.n_w)
