"""Training environments for CIS-enhanced RL (paper Sec. 3.1): one gymnasium env and a fast VecEnv.

Both environments wrap a plant (here: the *model* used for offline training, ``w = 0``) together
with a safe set ``S`` (the CIS polytope ``R``, or any object with ``contains(x)`` and
``sample(rng, n)``) and implement the paper's three ways of using the CIS, each a separate option of
:class:`~plantsim.env_config.EnvConfig` (:mod:`plantsim.env_config`, light to import):

* **initial-state sampling** (``initial_states``): ``x̂_0`` uniform in ``S`` or in the box ``X``;
* **reward** (``reward_set``): ``r = r1(x̂, u, x̂')`` if ``x̂' ∈`` the reward set, else ``r2``
  (paper eq. 28: ``r1 = 10,000``, ``r2 = -1,000``). ``r1`` is a pluggable :class:`StageReward`,
  so the later objectives (set-point, economic, zone) replace the constant;
* **state reset** (``state_reset``): when ``x̂'`` leaves the reset set, the state returns to ``x̂``
  and the episode goes on.

"RL without CIS" (paper Sec. 5.4) is :meth:`EnvConfig.without_cis
<plantsim.env_config.EnvConfig.without_cis>`: all three use ``X``.

The rules themselves (reward, reset, initial states, the scaling of observations and actions)
are :class:`~plantsim.transitions.TransitionRules`, shared with the Safety Supervisor.

Episodes last ``episode_steps`` (200) steps and end by *truncation*. ``info`` carries the unscaled
state ``x`` (after any reset), the prediction ``x_pred`` (= ``x̂'`` before any reset), the input
``u``, ``left_set`` (``x̂' ∉ S``) and ``state_reset`` (the reset was applied).

:class:`CISVecEnv` steps ``n`` instances of a :class:`~plantsim.plant.BatchPlant` at once and
gives exactly the transitions of ``n`` :class:`CISEnv` with seeds ``seed, seed + 1, ...`` (the
convention of stable-baselines3's ``DummyVecEnv``), tested in ``tests/plantsim/test_envs.py``.

Example:
    >>> from plantsim.env_config import EnvConfig
    >>> cfg = EnvConfig.without_cis()
    >>> (cfg.initial_states, cfg.reward_set, cfg.state_reset)
    ('box', 'box', 'box')
"""

from __future__ import annotations

import operator
from collections.abc import Iterator, Sequence
from typing import Any, overload

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from numpy.typing import NDArray
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from plantsim.env_config import EnvConfig
from plantsim.plant import BatchPlant, Plant
from plantsim.transitions import (
    InitialStates,
    SafeSet,
    StageReward,
    TransitionRules,
    unscale_action,
)

__all__ = ["CISEnv", "CISVecEnv", "StepInfos"]


class CISEnv(gym.Env[NDArray[np.float32], NDArray[np.float32]]):
    """One plant as a gymnasium environment with the paper's CIS options (see module docstring).

    Args:
        plant: the plant (offline: the model with ``w = 0``); stepped with ``w = None``.
        safe_set: the set S (the CIS polytope, or ``spec.X`` for RL without CIS).
        config: options; the paper's with-CIS setup by default.
        reward_in: ``r1`` as a function; ``ConstantReward(config.r1)`` if None.

    ``reset(options={"x0": x0})`` starts from a given state instead of a sampled one.
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        plant: Plant,
        safe_set: SafeSet,
        config: EnvConfig | None = None,
        reward_in: StageReward | None = None,
    ) -> None:
        super().__init__()
        self.plant = plant
        self.config = config or EnvConfig()
        self._rules = TransitionRules(plant.spec, safe_set, self.config, reward_in)
        self.observation_space = self._rules.observation_space
        self.action_space = self._rules.action_space
        self._sampler: InitialStates | None = None
        self._x = np.zeros(plant.spec.n_x)
        self._k = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.float32], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None or self._sampler is None:
            self._sampler = InitialStates(self._rules.init_region, self.np_random)
        if options and "x0" in options:  # an episode starts in X (SpecError naming the value)
            x0 = self.plant.spec.check_state(options["x0"], in_box=True)
        else:
            x0 = self._sampler.next()
        self._x = np.asarray(self.plant.reset(x0), dtype=np.float64).copy()
        self._k = 0
        return self._rules.obs(self._x[None])[0], {"x": self._x.copy()}

    def step(
        self, action: NDArray[np.float32]
    ) -> tuple[NDArray[np.float32], float, bool, bool, dict[str, Any]]:
        u = unscale_action(action, self.plant.spec.U)
        x_pred = np.asarray(self.plant.step(u[0]), dtype=np.float64).reshape(1, -1)
        reward, x_next, left, reset, term = self._rules.apply(self._x[None], u, x_pred)
        if reset[0]:
            self.plant.reset(x_next[0])
        self._x = x_next[0].copy()
        self._k += 1
        info = {
            "x": self._x.copy(),
            "x_pred": x_pred[0].copy(),
            "u": u[0].copy(),
            "left_set": bool(left[0]),
            "state_reset": bool(reset[0]),
        }
        truncated = self._k >= self.config.episode_steps and not term[0]
        return self._rules.obs(x_next)[0], float(reward[0]), bool(term[0]), truncated, info


class StepInfos(Sequence[dict[str, Any]]):
    """The ``infos`` of one :class:`CISVecEnv` step: a sequence of ``n`` dicts, each built when
    it is first read.

    Entry ``i`` is ``{"x", "x_pred", "u", "left_set", "state_reset"}`` of instance ``i`` (see the
    module docstring), plus SB3's episode keys for finished instances. A trainer that reads only
    the finished instances' entries (:class:`controllers.batched.BatchedPPO`) then does not
    pay for building ``n`` dicts per step — a third of the env's Python time at ``n = 100``.
    Reading an entry twice gives the same dict, so changes to it are kept, as in a list. The
    arrays are the step's own (never changed afterwards), so a late read sees the step's values.
    """

    __slots__ = ("_dicts", "_left", "_reset", "_u", "_x", "_x_pred")

    def __init__(
        self,
        x: NDArray[np.float64],
        x_pred: NDArray[np.float64],
        u: NDArray[np.float64],
        left: NDArray[np.bool_],
        reset: NDArray[np.bool_],
    ) -> None:
        self._x, self._x_pred, self._u, self._left, self._reset = x, x_pred, u, left, reset
        self._dicts: list[dict[str, Any] | None] = [None] * len(x)

    def __len__(self) -> int:
        return len(self._dicts)

    @overload
    def __getitem__(self, i: int) -> dict[str, Any]: ...

    @overload
    def __getitem__(self, i: slice) -> list[dict[str, Any]]: ...

    def __getitem__(self, i: int | slice) -> dict[str, Any] | list[dict[str, Any]]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self._dicts)))]
        k = operator.index(i)
        n = len(self._dicts)
        if not -n <= k < n:
            raise IndexError(f"info index {i} out of range for {n} instances")
        k %= n
        d = self._dicts[k]
        if d is None:
            d = self._dicts[k] = {
                "x": self._x[k],
                "x_pred": self._x_pred[k],
                "u": self._u[k],
                "left_set": bool(self._left[k]),
                "state_reset": bool(self._reset[k]),
            }
        return d

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for k in range(len(self._dicts)):
            yield self[k]

    def __eq__(self, other: object) -> bool:
        if isinstance(other, (StepInfos, list, tuple)):
            return len(self) == len(other) and all(a == b for a, b in zip(self, other, strict=True))
        return NotImplemented

    __hash__ = None  # type: ignore[assignment]  # mutable, like a list

    def __repr__(self) -> str:
        return repr(list(self))


class CISVecEnv(VecEnv):
    """``n`` instances of a :class:`~plantsim.plant.BatchPlant` as one stable-baselines3 ``VecEnv``.

    Same transitions as ``DummyVecEnv([CISEnv(...)] * n)`` seeded ``seed + i`` (tested), but one
    batched plant call per step. SB3 semantics: a finished episode resets automatically, its last
    observation is ``info["terminal_observation"]`` and ``info["TimeLimit.truncated"]`` says it was
    cut by the time limit; ``info["episode"] = {"r": score, "l": steps}`` carries the *unscaled*
    episode score (read by SB3's logger and by :attr:`episode_scores`).

    Args:
        plant: ``n`` plant instances stepped together.
        safe_set: the set S.
        config: options; the paper's with-CIS setup by default.
        reward_in: ``r1`` as a batched function; ``ConstantReward(config.r1)`` if None.
    """

    render_mode = None  # SB3 asks every VecEnv; nothing is rendered

    def __init__(
        self,
        plant: BatchPlant,
        safe_set: SafeSet,
        config: EnvConfig | None = None,
        reward_in: StageReward | None = None,
    ) -> None:
        self.plant = plant
        self.config = config or EnvConfig()
        self._rules = TransitionRules(plant.spec, safe_set, self.config, reward_in)
        super().__init__(plant.n, self._rules.observation_space, self._rules.action_space)
        n, n_x = plant.n, plant.spec.n_x
        self._samplers: list[InitialStates | None] = [None] * n
        self._x = np.zeros((n, n_x))
        self._k = np.zeros(n, dtype=np.int64)
        self._score = np.zeros(n)
        self._actions: NDArray[np.float64] = np.zeros((n, plant.spec.n_u))
        self.episode_scores: list[float] = []
        """Unscaled score of every finished episode, in the order they finished."""

    # -- episode bookkeeping ------------------------------------------------------------------
    def _draw(self, idx: NDArray[np.intp]) -> NDArray[np.float64]:
        out = np.empty((len(idx), self.plant.spec.n_x))
        for j, i in enumerate(idx):
            sampler = self._samplers[i]
            assert sampler is not None
            out[j] = sampler.next()
        return out

    def reset(self) -> NDArray[np.float32]:
        for i in range(self.num_envs):
            if self._seeds[i] is not None or self._samplers[i] is None:
                rng, _ = seeding.np_random(self._seeds[i])
                self._samplers[i] = InitialStates(self._rules.init_region, rng)
        self._reset_seeds()
        self._reset_options()
        idx = np.arange(self.num_envs)
        self._x = np.asarray(self.plant.reset(self._draw(idx)), dtype=np.float64).copy()
        self._k[:] = 0
        self._score[:] = 0.0
        self.reset_infos = [{"x": self._x[i].copy()} for i in range(self.num_envs)]
        return self._rules.obs(self._x)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64)

    def step_wait(self) -> VecEnvStepReturn:
        u = unscale_action(self._actions, self.plant.spec.U)
        x_pred = np.array(self.plant.step(u), dtype=np.float64)  # a copy: infos keep rows of it
        reward, x_next, left, reset, term = self._rules.apply(self._x, u, x_pred)
        if reset.any():
            idx = np.flatnonzero(reset)
            self.plant.reset(x_next[idx], index=idx)
        self._x = x_next
        self._k += 1
        self._score += reward
        trunc = (self._k >= self.config.episode_steps) & ~term
        done = term | trunc
        obs = self._rules.obs(x_next)
        infos = StepInfos(x_next, x_pred, u, left, reset)
        if done.any():
            idx = np.flatnonzero(done)
            for i in idx:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(trunc[i])
                infos[i]["episode"] = {"r": float(self._score[i]), "l": int(self._k[i]), "t": 0.0}
                self.episode_scores.append(float(self._score[i]))
            x0 = self._draw(idx)
            self.plant.reset(x0, index=idx)
            self._x = self._x.copy()
            self._x[idx] = x0
            self._k[idx] = 0
            self._score[idx] = 0.0
            obs[idx] = self._rules.obs(x0)
        return obs, reward.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    # -- the VecEnv attribute API: this env has no sub-environments --------------------------
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError(f"CISVecEnv has no per-instance attribute {attr_name!r} to set")

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **kw: Any
    ) -> list[Any]:
        raise AttributeError(f"CISVecEnv has no per-instance method {method_name!r}")

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
