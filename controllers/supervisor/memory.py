"""The anchors' buffer of the online update: a fixed number of ``(x, u)`` pairs, a uniform
reservoir sample of all added or the most recent ones, with a resumable generator state.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray


class _Memory:
    """A fixed-size buffer of ``(x, u)`` pairs: a uniform reservoir sample of everything added
    (Vitter's algorithm R, own generator) or the most recent ones.

    The reservoir's draws ``j ~ integers(0, seen + 1)`` are made :data:`_DRAWS` at a time, in one
    call with an array of upper bounds: NumPy consumes the bit generator for such a call exactly
    as for the same scalar calls one after another (tested), so the sample is the one the scalar
    calls give, at a fraction of their cost (a scalar ``integers`` call is most of an ``add``). The
    generator state :meth:`state` reports is the one after the draws *used*, replayed from the
    state before the batch, so a resumed run continues exactly.
    """

    def __init__(self, size: int, n_x: int, n_u: int, mode: str, seed: list[int]) -> None:
        self.size, self.mode = size, mode
        self.x = np.zeros((size, n_x))
        self.u = np.zeros((size, n_u))
        self.seen = 0
        self._rng = np.random.default_rng(seed)
        self._drop_draws()

    def _drop_draws(self) -> None:
        self._draws: list[int] = []  # j for seen = _draws_from, _draws_from + 1, ...
        self._draws_from = 0
        self._before: dict[str, Any] | None = None  # the generator's state before the batch

    def _draw(self) -> None:
        self._before = self._rng.bit_generator.state
        self._draws_from = self.seen
        highs = np.arange(self.seen + 1, self.seen + 1 + _DRAWS, dtype=np.int64)
        self._draws = self._rng.integers(0, highs).tolist()

    def add(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> None:
        size, seen = self.size, self.seen
        if size == 0:
            return
        if seen < size:
            i = seen
        elif self.mode == "recent":
            i = seen % size
        else:
            k = seen - self._draws_from
            if k >= len(self._draws) or k < 0:
                self._draw()
                k = 0
            i = self._draws[k]
        self.seen = seen + 1
        if i < size:
            self.x[i] = x
            self.u[i] = u

    def items(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = min(self.seen, self.size)
        return self.x[:n], self.u[:n]

    def _rng_state(self) -> dict[str, Any]:
        """The generator's state after the draws used so far (not the batch drawn ahead)."""
        if self._before is None:
            return self._rng.bit_generator.state
        used = self.seen - self._draws_from
        replay = np.random.Generator(type(self._rng.bit_generator)())
        replay.bit_generator.state = self._before
        if used > 0:
            replay.integers(0, np.arange(self._draws_from + 1, self.seen + 1, dtype=np.int64))
        return replay.bit_generator.state

    def state(self) -> dict[str, Any]:
        return {
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "seen": self.seen,
            "rng": self._rng_state(),
        }

    def set_state(self, d: dict[str, Any]) -> None:
        self.x = np.asarray(d["x"], dtype=np.float64).reshape(self.x.shape)
        self.u = np.asarray(d["u"], dtype=np.float64).reshape(self.u.shape)
        self.seen = int(d["seen"])
        self._rng.bit_generator.state = d["rng"]
        self._drop_draws()


_DRAWS = 256
"""Reservoir draws made per call (see :class:`_Memory`)."""
