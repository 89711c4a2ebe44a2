"""Disturbance sequences ``w_k`` for closed-loop runs: ``disturbance(k, x, rng) -> w``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from plantsim.spec import Box

__all__ = ["AdversarialDisturbance", "UniformDisturbance", "ZeroDisturbance"]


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


class AdversarialDisturbance:
    """Each step, the ``w`` in ``W`` that a worst-case safety check says pushes ``x'`` furthest out
    of its set for the input actually applied (the check's ``w_worst``).

    The closed-loop runner calls it with the applied input (``needs_input``). ``check`` is any
    object with ``check(x, u) -> verdict`` whose ``w_worst`` has shape ``(1, n_w)`` — e.g. a
    robust check of :mod:`controllers.robust`; it is the supervisor's *model* of the worst case,
    evaluated again here (the plant still integrates the true nonlinear response to that ``w``).
    """

    needs_input = True

    def __init__(self, check: object, W: Box) -> None:
        self.check = check
        self.W = W

    def __call__(
        self, k: int, x: NDArray[np.float64], rng: np.random.Generator, u: NDArray[np.float64]
    ) -> NDArray:
        """The worst ``w`` ``(n_w,)`` for ``(x, u)``, clipped to ``W``."""
        w = np.asarray(self.check.check(x, u).w_worst, dtype=np.float64)[0]  # type: ignore[attr-defined]
        return np.clip(w, self.W.lo, self.W.hi)
