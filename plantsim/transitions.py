"""The paper's transition rules on batches — reward, state reset, initial states — and the safe
set's protocol, shared by the training environments (:mod:`plantsim.envs`) and the Safety
Supervisor's online updates (:mod:`controllers.supervisor`).

Light to import: gymnasium is imported when a :class:`TransitionRules` is built (for its
observation and action spaces).

Scaling (a documented contract shared with :mod:`controllers.ppo` and the evaluation):

* observation ``o = 2 (x - X.low) / (X.high - X.low) - 1`` (float32): ``o ∈ [-1, 1]`` exactly when
  ``x ∈ X``; see :func:`scale_state`;
* action ``a ∈ [-1, 1]`` maps linearly onto ``U``: ``u = U.low + (a + 1) / 2 (U.high - U.low)``,
  after clipping ``a`` to ``[-1, 1]``; see :func:`unscale_action`.

Example:
    >>> from plantsim.spec import Box
    >>> unscale_action([-1.0, 0.0, 1.0], Box((285.0,), (315.0,))).ravel()
    array([285., 300., 315.])
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import ConfigError
from plantsim.env_config import EnvConfig
from plantsim.spec import Box, PlantSpec

__all__ = [
    "ConstantReward",
    "InitialStates",
    "SafeSet",
    "StageReward",
    "TransitionRules",
    "scale_action",
    "scale_state",
    "unscale_action",
]

# Initial states are drawn from the set in blocks of this many per instance (one set.sample call,
# e.g. one bounding-box LP of a Polytope, per block instead of per episode). Single and vector
# envs draw the same blocks from the same generator, so they see the same initial states.
_SAMPLE_BLOCK = 64


@runtime_checkable
class SafeSet(Protocol):
    """What an environment needs of a safe set (a :class:`~plantsim.sets.Polytope` or a ``Box``)."""

    def contains(self, x: ArrayLike, tol: float = 0.0) -> Any:
        """Bool per point for a batch ``(n, n_x)``."""
        ...

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """``n`` points uniform in the set, shape ``(n, n_x)``."""
        ...


@runtime_checkable
class StageReward(Protocol):
    """``r1`` of paper eq. (9): the reward of a step whose prediction stays in the reward set.

    Called batch-first: ``x`` and ``x_next`` of shape ``(n, n_x)``, ``u`` of shape ``(n, n_u)``
    (unscaled, physical units); returns shape ``(n,)``.
    """

    def __call__(
        self, x: NDArray[np.float64], u: NDArray[np.float64], x_next: NDArray[np.float64]
    ) -> NDArray[np.float64]: ...


@dataclass(frozen=True)
class ConstantReward:
    """The constant ``r1`` of paper eq. (28)."""

    value: float = 10_000.0
    """Reward per step while the prediction stays in the reward set (score units per step)."""

    def __call__(
        self, x: NDArray[np.float64], u: NDArray[np.float64], x_next: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        return np.full(len(x), self.value)


def scale_state(x: ArrayLike, X: Box) -> NDArray[np.float32]:
    """Observation of state ``x``: ``X`` maps affinely onto ``[-1, 1]^n_x`` (float32)."""
    xa = np.asarray(x, dtype=np.float64)
    return (2.0 * (xa - X.lo) / X.width - 1.0).astype(np.float32)


def unscale_action(a: ArrayLike, U: Box) -> NDArray[np.float64]:
    """Input ``u`` (float64, ``(n, n_u)``) for actions ``a`` in ``[-1, 1]`` (clipped first)."""
    aa = np.clip(np.asarray(a, dtype=np.float64), -1.0, 1.0).reshape(-1, U.dim)
    return U.lo + 0.5 * (aa + 1.0) * U.width


def scale_action(u: ArrayLike, U: Box) -> NDArray[np.float32]:
    """Inverse of :func:`unscale_action` on ``U``: the action in ``[-1, 1]`` that gives ``u``."""
    ua = np.asarray(u, dtype=np.float64).reshape(-1, U.dim)
    return (2.0 * (ua - U.lo) / U.width - 1.0).astype(np.float32)


class InitialStates:
    """Initial states drawn from ``region`` with ``rng`` in blocks (see ``_SAMPLE_BLOCK``)."""

    def __init__(self, region: SafeSet | Box, rng: np.random.Generator) -> None:
        self._region, self._rng = region, rng
        self._block: NDArray[np.float64] = np.empty((0, 0))
        self._i = 0

    def next(self) -> NDArray[np.float64]:
        if self._i >= len(self._block):
            self._block = np.asarray(self._region.sample(self._rng, _SAMPLE_BLOCK), np.float64)
            self._i = 0
        x0 = self._block[self._i].copy()
        self._i += 1
        return x0


class TransitionRules:
    """The paper's reward and state-reset rules on batches: the one copy of them.

    Shared by both environments and by the Safety Supervisor's online retraining
    (:mod:`controllers.supervisor`), so offline training and online updates score a transition
    with the same code (paper Sec. 3.1-3.2).

    Args:
        spec: the plant spec (its box ``X``).
        safe_set: the set S.
        config: which set each rule uses, ``r2`` and the episode length.
        reward_in: ``r1`` as a batched function; ``ConstantReward(config.r1)`` if None.
    """

    def __init__(
        self,
        spec: PlantSpec,
        safe_set: SafeSet,
        config: EnvConfig,
        reward_in: StageReward | None,
    ) -> None:
        self.spec, self.S, self.cfg = spec, safe_set, config
        self.X = spec.X
        self.reward_in: StageReward = reward_in or ConstantReward(config.r1)
        pick = {"safe": safe_set, "box": spec.X}
        self.init_region = pick[config.initial_states]
        self.reward_region = pick[config.reward_set]
        self.reset_region = pick.get(config.state_reset)
        self._check_set()
        import gymnasium as gym  # the spaces only

        self.observation_space = gym.spaces.Box(-1.0, 1.0, (spec.n_x,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (spec.n_u,), np.float32)

    def _check_set(self) -> None:
        # Fail fast on a set of the wrong dimension or one that reaches outside X (paper: R ⊆ X).
        what = f"the safe set (a {type(self.S).__name__})"  # never its repr: it can be kBs
        if not isinstance(self.S, SafeSet):  # runtime_checkable: has contains and sample
            raise ConfigError(
                f"{what} is not a SafeSet: it needs contains(x, tol) and sample(rng, n); pass a "
                "Polytope, a Box or an InvariantSet (e.g. load_set(...) or its .polytope)"
            )
        try:
            pts = np.asarray(self.S.sample(np.random.default_rng(0), 256), dtype=np.float64)
        except Exception as e:  # any failure to sample is a configuration problem
            raise ConfigError(f"cannot sample {what}: {type(e).__name__}: {e}") from e
        if pts.ndim != 2 or pts.shape[1] != self.spec.n_x:
            raise ConfigError(
                f"the safe set has dimension {pts.shape[-1]}, but plant {self.spec.name!r} "
                f"has {self.spec.n_x} states {self.spec.state_names}"
            )
        if not np.all(self.X.contains(pts, tol=1e-9)):
            raise ConfigError(
                f"the safe set is not inside the state box X = {self.X.to_dict()} of plant "
                f"{self.spec.name!r}"
            )

    def apply(
        self, x: NDArray[np.float64], u: NDArray[np.float64], x_pred: NDArray[np.float64]
    ) -> tuple[
        NDArray[np.float64],
        NDArray[np.float64],
        NDArray[np.bool_],
        NDArray[np.bool_],
        NDArray[np.bool_],
    ]:
        """Batch rule: returns ``(reward, x_next, left_set, state_reset, terminated)``."""
        inside: dict[int, NDArray[np.bool_]] = {}  # one membership test per distinct set

        def contains(region: Any) -> NDArray[np.bool_]:
            key = id(region)
            if key not in inside:
                inside[key] = np.asarray(region.contains(x_pred), dtype=bool)
            return inside[key]

        # paper eq. (9)/(28): r1 if x̂' in the reward set, else r2
        reward = np.where(contains(self.reward_region), self.reward_in(x, u, x_pred), self.cfg.r2)
        left = ~contains(self.S)
        if self.reset_region is None:
            reset = np.zeros(len(x), dtype=bool)
            terminated = ~contains(self.X)
            x_next = x_pred
        else:
            # state reset, paper Sec. 3.1: x̂' := x̂ when x̂' leaves the reset set
            reset = ~contains(self.reset_region)
            terminated = np.zeros(len(x), dtype=bool)
            x_next = np.where(reset[:, None], x, x_pred)
        return reward.astype(np.float64), x_next, left, reset, terminated

    def obs(self, x: NDArray[np.float64]) -> NDArray[np.float32]:
        # Clipping only matters for state_reset="none" (a terminal state outside X).
        return np.clip(scale_state(x, self.X), -1.0, 1.0)
