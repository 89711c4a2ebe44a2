"""Vector environments for the batched trainer: several SB3 ``VecEnv`` parts stepped as one
(:class:`ConcatVecEnv`), and the env under any SB3 wrappers (:func:`base_env`)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from plantsim.errors import ConfigError

__all__ = ["ConcatVecEnv", "base_env"]


def base_env(venv: VecEnv) -> VecEnv:
    """The VecEnv that ``venv``'s SB3 wrappers (``VecEnvWrapper``) wrap."""
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


class _ChainedInfos(Sequence[dict[str, Any]]):
    """The parts' ``infos`` as one sequence, without reading them (a part's may build its dicts
    only when read: :class:`plantsim.envs.StepInfos`)."""

    def __init__(self, parts: list[Sequence[dict[str, Any]]], bounds: list[int]) -> None:
        self._parts, self._bounds = parts, bounds

    def __len__(self) -> int:
        return self._bounds[-1]

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        k = int(i) + (len(self) if int(i) < 0 else 0)
        if not 0 <= k < len(self):
            raise IndexError(f"info index {i} out of range for {len(self)} instances")
        part = int(np.searchsorted(self._bounds, k, side="right")) - 1
        return self._parts[part][k - self._bounds[part]]

    def __iter__(self) -> Iterator[dict[str, Any]]:
        for p in self._parts:
            yield from p


class ConcatVecEnv(VecEnv):
    """Several VecEnvs with the same spaces as one: the instances of ``parts[0]``, then of
    ``parts[1]``, ... — e.g. one :class:`~plantsim.envs.CISVecEnv` per reward function, so that
    agents with *different* objectives train together in one
    :class:`~controllers.batched.BatchedPPO` (agent ``j`` on part ``j``, each part ``n_envs``
    instances).

    Each part steps exactly as it would alone: actions are split, the parts' observations,
    rewards, dones and infos are concatenated, and the seeds set on this env (``_seeds``, as
    :class:`~controllers.batched.BatchedPPO` sets them) are handed to the parts at
    :meth:`reset`. So an agent trained on part ``j`` here equals the agent trained alone on that
    part (tested, bit for bit).

    Raises:
        ConfigError: no parts, or parts with different observation/action spaces.
    """

    def __init__(self, parts: Sequence[VecEnv]) -> None:
        if not parts:
            raise ConfigError("ConcatVecEnv needs at least one VecEnv, got none")
        obs, act = parts[0].observation_space, parts[0].action_space
        for k, p in enumerate(parts):
            if p.observation_space != obs or p.action_space != act:
                raise ConfigError(
                    f"part {k} has spaces {p.observation_space}/{p.action_space}, part 0 has "
                    f"{obs}/{act}: all parts must have the same spaces"
                )
        self.parts = list(parts)
        self._sizes = [p.num_envs for p in self.parts]
        self._bounds = np.cumsum([0, *self._sizes]).tolist()
        super().__init__(sum(self._sizes), obs, act)
        self._actions: NDArray[Any] = np.zeros((self.num_envs, *act.shape), act.dtype)

    def _slices(self) -> Iterator[tuple[VecEnv, slice]]:
        for p, a, b in zip(self.parts, self._bounds[:-1], self._bounds[1:], strict=True):
            yield p, slice(a, b)

    def reset(self) -> NDArray[Any]:
        for p, sl in self._slices():
            p._seeds = list(self._seeds[sl])
            p._options = list(self._options[sl])
        obs = np.concatenate([np.asarray(p.reset()) for p in self.parts])
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [info for p in self.parts for info in p.reset_infos]
        return obs

    def step_async(self, actions: NDArray[Any]) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> Any:
        out = [p.step(self._actions[sl]) for p, sl in self._slices()]
        obs = np.concatenate([np.asarray(o[0]) for o in out])
        rewards = np.concatenate([np.asarray(o[1]) for o in out])
        dones = np.concatenate([np.asarray(o[2]) for o in out])
        return obs, rewards, dones, _ChainedInfos([o[3] for o in out], self._bounds)

    def close(self) -> None:
        for p in self.parts:
            p.close()

    def _per_part(self, indices: Any) -> Iterator[tuple[VecEnv, list[int]]]:
        idx = list(self._get_indices(indices))
        for p, sl in self._slices():
            mine = [i - sl.start for i in idx if sl.start <= i < sl.stop]
            if mine:
                yield p, mine

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [v for p, mine in self._per_part(indices) for v in p.get_attr(attr_name, mine)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        for p, mine in self._per_part(indices):
            p.set_attr(attr_name, value, mine)

    def env_method(
        self, method_name: str, *method_args: Any, indices: Any = None, **kw: Any
    ) -> list[Any]:
        return [
            v
            for p, mine in self._per_part(indices)
            for v in p.env_method(method_name, *method_args, indices=mine, **kw)
        ]

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [
            v for p, mine in self._per_part(indices) for v in p.env_is_wrapped(wrapper_class, mine)
        ]
