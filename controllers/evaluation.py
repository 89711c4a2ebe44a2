"""Failure-rate evaluation of a policy (paper Sec. 5.3): the share of test episodes that leave R.

A fixed, seeded set of test initial states in ``R`` (10,000 at paper scale) is drawn once and saved
with the results, so every agent is judged on the same states. Each test episode runs
``episode_steps`` (200) steps with the policy's deterministic actions applied directly (no
supervisor, no state reset); it *fails* if the state ever leaves ``R``. All episodes run side by
side on a :class:`~plantsim.plant.BatchPlant` (in chunks of its ``n`` instances) with one batched
policy call per step. :func:`prepare_test_states` draws, saves and digests a study's test
states (:func:`array_digest`: what a sweep task checks it read back).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.io import CorruptFileError, write_csv_atomic
from plantsim.plant import BatchPlant
from plantsim.spec import PlantSpec
from plantsim.transitions import SafeSet

__all__ = [
    "EvalConfig",
    "FailureResult",
    "array_digest",
    "draw_test_states",
    "failure_rate",
    "load_test_states",
    "prepare_test_states",
    "save_test_states",
]

Policy = Callable[[NDArray[np.float64]], NDArray[np.float64]]
"""A batched deterministic policy: states ``(n, n_x)`` -> inputs ``(n, n_u)`` (physical units)."""


@dataclass(frozen=True)
class EvalConfig:
    """How agents are tested (paper Sec. 5.3)."""

    n_states: int = 10_000
    """Test episodes, one per initial state (paper: 10,000)."""
    seed: int = 2023
    """Seed of the generator that draws the test initial states (uniform in R)."""
    episode_steps: int = 200
    """Steps per test episode (paper: 200)."""
    batch: int = 1_000
    """Plant instances stepped together (memory/speed trade-off; results do not depend on it)."""

    def __post_init__(self) -> None:
        for name in ("n_states", "episode_steps", "batch"):
            if getattr(self, name) < 1:
                raise ConfigError(f"EvalConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.seed < 0:
            raise ConfigError(f"EvalConfig.seed must be >= 0, got {self.seed}")


@dataclass(frozen=True)
class FailureResult:
    """Outcome of a failure-rate test."""

    failed: NDArray[np.bool_]
    """Per test episode: did the state leave R?, shape ``(n,)``."""
    exit_step: NDArray[np.int64]
    """Per episode: the first step whose state is outside R (1-based), or 0 if it never left."""

    @property
    def n_episodes(self) -> int:
        """Number of test episodes."""
        return len(self.failed)

    @property
    def n_failed(self) -> int:
        """Number of failed episodes."""
        return int(self.failed.sum())

    @property
    def rate(self) -> float:
        """Failure rate as a fraction (paper Table 2 reports it in percent)."""
        return self.n_failed / max(self.n_episodes, 1)


def draw_test_states(region: SafeSet, n: int, seed: int) -> NDArray[np.float64]:
    """``n`` test initial states uniform in ``region``, from ``numpy.random.default_rng(seed)``."""
    return np.asarray(region.sample(np.random.default_rng(seed), n), dtype=np.float64)


def save_test_states(path: str | os.PathLike[str], x0: NDArray[np.float64], names: tuple) -> Path:
    """Write the test initial states as CSV (header: the state names), atomically."""
    return write_csv_atomic(path, list(names), x0.tolist())


def load_test_states(path: str | os.PathLike[str], n_x: int) -> NDArray[np.float64]:
    """Read states written by :func:`save_test_states`; a malformed file raises CorruptFileError."""
    p = Path(path)
    try:
        data = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as e:
        raise CorruptFileError(f"{p} is not a CSV of test states: {e}") from e
    if data.shape[1] != n_x or not np.all(np.isfinite(data)):
        raise CorruptFileError(f"{p} does not hold finite states with {n_x} columns")
    return data


def array_digest(a: NDArray[np.float64]) -> str:
    """SHA-256 (hex) of an array's float64 values in C order (what a sweep task checks it read)."""
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def prepare_test_states(
    folder: Path, R: SafeSet, ev: EvalConfig, spec: PlantSpec = CSTR_SPEC
) -> tuple[Path, str]:
    """Draw (deterministically) and save the test initial states in ``folder/test_states.csv``;
    returns the path and the :func:`array_digest` of what a reader gets back from it."""
    x0 = draw_test_states(R, ev.n_states, ev.seed)
    path = folder / "test_states.csv"
    save_test_states(path, x0, spec.state_names)
    # digest of what a worker will read back (CSV round trip is exact: repr of floats)
    return path, array_digest(load_test_states(path, spec.n_x))


def failure_rate(
    policy: Policy,
    plant: BatchPlant,
    region: SafeSet,
    x0: NDArray[np.float64],
    episode_steps: int = 200,
) -> FailureResult:
    """Run one test episode per row of ``x0`` and record which leave ``region`` (paper Sec. 5.3).

    Args:
        policy: batched deterministic policy (applied directly: no supervisor, no reset).
        plant: ``n`` instances; the episodes run in chunks of ``n``.
        region: the set R the state must stay in.
        x0: initial states ``(N, n_x)``, normally inside ``region``.
        episode_steps: steps per episode.
    """
    x0 = np.asarray(x0, dtype=np.float64)
    N, n = len(x0), plant.n
    failed = np.zeros(N, dtype=bool)
    exit_step = np.zeros(N, dtype=np.int64)
    for start in range(0, N, n):
        rows = np.arange(start, min(start + n, N))
        # pad the last chunk with copies of its first state; padded results are dropped
        init = x0[np.resize(rows, n)]
        plant.reset(init)
        f = np.zeros(n, dtype=bool)
        f[len(rows) :] = True  # padding counts as "done"
        k_exit = np.zeros(n, dtype=np.int64)
        x = init.copy()
        for k in range(1, episode_steps + 1):
            x = plant.step(policy(x))
            out = ~np.asarray(region.contains(x), dtype=bool) & ~f
            if out.any():
                idx = np.flatnonzero(out)
                f[idx] = True
                k_exit[idx] = k
                # a failed episode is over; park it at its start so the plant stays in range
                plant.reset(init[idx], index=idx)
                x = x.copy()
                x[idx] = init[idx]
            if f.all():
                break
        m = len(rows)
        failed[rows] = k_exit[:m] > 0
        exit_step[rows] = k_exit[:m]
    return FailureResult(failed=failed, exit_step=exit_step)
