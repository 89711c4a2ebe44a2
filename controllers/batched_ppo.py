"""Many seeds of SB3's PPO trained at once in one process: one batched network, one update.

:class:`BatchedPPO` trains ``S`` independent PPO agents — one per seed, each with its own
weights, Adam state, reward normalizer, minibatch order, exploration noise and env instances —
as one set of *stacked* tensors: the weights of layer ``l`` of all agents are one tensor
``(2S, in, out)`` (policy and value nets) and every layer is one ``torch.baddbmm`` for all agents,
in the rollout (one forward pass per step for all ``S · n_envs`` environments) and in the update
(one forward, one backward and one Adam step per minibatch for all agents). Nothing couples the
agents: the loss minimized is ``Σ_j L_j(θ_j)``, whose gradient w.r.t. ``θ_j`` is ``∇L_j``;
gradients are clipped per agent; Adam is elementwise. So agent ``j`` trained with others equals
agent ``j`` trained alone (tested, bit for bit).

Speed (one core; ``benchmarks/bench_batched_ppo.py``): the update is bound by the ``64 × 64``
products (about 0.5 MFLOP per sample for 10 epochs, i.e. ~6 µs at this CPU's ~85 GFLOP/s), so
nothing else may cost much: the MLP's backward is written out (``∂/∂W_k = h_{k-1}ᵀ g_k``,
``∂/∂h_{k-1} = g_k W_kᵀ``, ``tanh' = 1 - h²``) into preallocated buffers — no autograd graph and
no fresh multi-MB tensors, whose page faults cost as much as the arithmetic here; the gradient of
the PPO loss w.r.t. the network outputs is written out too (:func:`_ppo_grads`, tested against
autograd of SB3's loss), and Adam runs on one flat tensor (:class:`_Adam`, torch's arithmetic).
The networks' forward and backward run in C where that is faster (``mlp="auto"``, the default;
:mod:`controllers._mlp_fast`, for hidden sizes that are multiples of 16): each net in one sweep
of register tiles with the bias, tanh or tanh' applied before a tile is stored, instead of a
batched torch product plus separate passes over multi-MB arrays. The kernels are compiled once
per vector-instruction path (``avx512``, ``avx2``, ``generic``) and the CPU picks the path at run
time (:func:`default_mlp_path`); ``"auto"`` takes them only on the paths of
:data:`C_FASTER_THAN_TORCH` (measured against torch in ``benchmarks/bench_batched_ppo.py``, figures
in ``docs/performance.md``). ``mlp="torch"`` keeps the batched torch products.

The algorithm is stable-baselines3's PPO (version 2.x, ``PPO.train`` and
``OnPolicyAlgorithm.collect_rollouts``) with :class:`controllers.ppo.CISPPO`'s preset, step by
step:

* **policy** (SB3 ``ActorCriticPolicy``, ``MlpPolicy``): separate tanh MLPs for the policy and
  the value function (hidden sizes ``PPOConfig.net_arch``), linear heads, a diagonal Gaussian
  ``N(μ(o), diag σ²)`` with a state-independent ``log σ`` (initialized 0). Initial weights are
  SB3's own: each agent's are those ``CISPPO`` builds for its seed (orthogonal, gains √2 on the
  hidden layers, 0.01 on the action head, 1 on the value head; biases 0), and the agent's
  torch and numpy random streams continue from where SB3's construction leaves them — so agent
  ``j`` draws the same exploration noise and the same minibatch order as
  ``CISPPO(seed=seeds[j])``;
* **rollout**: ``a = μ + σ ε``, ``ε ~ N(0, I)``; the env gets ``clip(a, -1, 1)``, the buffer the
  unclipped ``a`` and ``log π(a|o) = Σ_i [-(a_i - μ_i)² / (2σ_i²) - log σ_i - log √(2π)]``;
* **reward scale**: the arithmetic of :class:`controllers.ppo.RewardNormalizer` (SB3
  ``VecNormalize(norm_obs=False)``): ``R ← γR + r``, running variance of ``R`` (parallel update),
  ``r̃ = clip(r / √(Var R + 1e-8), ±10)``, ``R ← 0`` at episode ends;
* **truncation**: a time-limit end bootstraps, ``r̃ ← r̃ + γ V(o_terminal)`` (SB3 issue #633); a
  termination does not;
* **GAE** (Schulman et al. 2016, eq. 16; SB3 ``RolloutBuffer.compute_returns_and_advantage``):
  ``δ_t = r̃_t + γ V(o_{t+1}) (1 - d_{t+1}) - V(o_t)``, ``Â_t = δ_t + γλ (1 - d_{t+1}) Â_{t+1}``,
  return target ``R̂_t = Â_t + V(o_t)`` (see :func:`compute_gae`);
* **update** (SB3 ``PPO.train``): ``n_epochs`` passes, each over a fresh
  ``np.random.permutation`` of the ``n_steps · n_envs`` samples cut into minibatches of
  ``batch_size``; per minibatch, advantages normalized ``(Â - mean) / (std + 1e-8)`` (unbiased
  std; skipped for a minibatch of one), ratio ``ρ = exp(log π_θ - log π_old)``, loss (Schulman et
  al. 2017, eqs. 7 and 9, as SB3 writes it)
  ``L = -mean(min(ρÂ, clip(ρ, 1 - ε, 1 + ε) Â)) + c_ent · (-mean(H[π_θ])) + c_vf · mean((R̂ -
  V_θ)²)``; the agent's gradient scaled by ``min(1, max_grad_norm / (‖g‖₂ + 1e-6))`` with ``‖g‖₂``
  over all its parameters (``torch.nn.utils.clip_grad_norm_``); then one Adam step (torch
  ``Adam``, betas (0.9, 0.999), eps 1e-5 as SB3 sets it, constant learning rate).

Agreement with SB3 is to float32 rounding, not bit for bit: ``tanh`` is the C kernels' rational
approximation (within 2.8e-7; with ``mlp="torch"`` numpy's SIMD kernel, within 1 ulp of
torch's), the products are batched and the loss gradient is summed in another order. Tested:
one update from the same weights, data and minibatch order gives SB3's weights to <= 1e-5
(measured: <= 1e-7), and training from the same seed tracks ``CISPPO`` (same episode scores,
weights within 1e-6 after four updates).

Every trained agent exports as an ordinary :class:`~controllers.ppo.CISPPO` (:meth:`agent`:
SB3 policy with these weights and Adam state, reward statistics, episode count), so it saves as
an SB3 PPO zip that loads with ``stable_baselines3.PPO.load`` and with ``CISPPO.load``, and
everything downstream (evaluation, supervisor, online updates) is unchanged.

Example (not run as a doctest; ``S`` is the CIS polytope):
    trainer = BatchedPPO(CISVecEnv(cstr_batch(3 * 10), S), CSTR_SPEC, PPOConfig(), [0, 1, 2])
    trainer.train(1000)                  # every agent: 1,000 episodes
    trainer.agent(1).save("run-02")      # policy.zip + agent.json, as CISPPO.save
"""

from __future__ import annotations

import hashlib
import math
import os
import random
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch as th
from numpy.typing import ArrayLike, NDArray
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize

from controllers.ppo import CISPPO, PPOConfig, RewardNormalizer
from plantsim import native
from plantsim.config import ConfigError
from plantsim.envs import _InitialStates, scale_state, unscale_action
from plantsim.spec import PlantSpec

# the stacked MLPs' forward and backward in C (controllers/_mlp_fast.c), built by pip (optional)
_mlp_fast = native.optional("controllers._mlp_fast")

MLP_BACKENDS = ("auto", "c", "torch")
"""How :class:`BatchedPPO` runs its networks: ``"c"`` the C kernels (hidden sizes multiples of
16), ``"torch"`` batched torch products, ``"auto"`` the C kernels where their instruction-set path
is one of :data:`C_FASTER_THAN_TORCH` (and the sizes fit), else torch."""

C_FASTER_THAN_TORCH = frozenset({"avx512", "avx2"})
"""The C kernels' paths (``_mlp_fast.paths()``) on which they train faster than the batched torch
products, by ``benchmarks/bench_batched_ppo.py`` (C and torch in the same run, on a CPU of each
kind; the figures are in ``docs/performance.md``). ``"generic"`` (SSE2 / NEON, 4-float vectors)
is not: on such a CPU ``mlp="auto"`` trains with torch."""

MLP_PATH_ENV = "PLANTSIM_MLP_PATH"
"""Environment variable naming the C kernels' path to use (one of ``_mlp_fast.paths()``) instead
of the fastest this CPU runs: how the tests and the benchmark run every path a CPU has."""

__all__ = [
    "C_FASTER_THAN_TORCH",
    "MLP_BACKENDS",
    "MLP_PATH_ENV",
    "BatchedPPO",
    "default_mlp_path",
    "ConcatVecEnv",
    "Rollout",
    "compute_gae",
    "resolve_mlp",
]

_LOG_SQRT_2PI = math.log(math.sqrt(2 * math.pi))  # as torch.distributions.Normal.log_prob


# -- rollout data ---------------------------------------------------------------------------------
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


class _RewardScales:
    """:class:`~controllers.ppo.RewardNormalizer` for ``S`` agents at once (same arithmetic).

    Each agent keeps its own running mean/variance/count of the discounted return of its
    ``n`` instances; row ``j`` of every array is agent ``j``'s ``RewardNormalizer``.
    """

    def __init__(self, S: int, n: int, gamma: float) -> None:
        self.gamma = gamma
        self.returns = np.zeros((S, n))
        self.mean = np.zeros(S)
        self.var = np.ones(S)
        self.count = np.full(S, 1e-4)  # RunningMeanStd(epsilon=1e-4)

    def __call__(self, rewards: NDArray[np.float32], dones: NDArray[np.bool_]) -> NDArray[Any]:
        """Scaled float32 rewards ``(S, n)`` for raw env rewards ``(S, n)``; resets at ``dones``."""
        self.returns = self.returns * self.gamma + rewards
        arr, n = self.returns, self.returns.shape[1]
        batch_mean = np.add.reduce(arr, axis=1) / n
        x = arr - batch_mean[:, None]
        batch_var = np.add.reduce(x * x, axis=1) / n
        delta = batch_mean - self.mean
        tot = self.count + n
        self.mean = self.mean + delta * n / tot
        m_2 = self.var * self.count + batch_var * n + np.square(delta) * self.count * n / tot
        self.var = m_2 / tot
        self.count = n + self.count
        eps, clip = RewardNormalizer.epsilon, RewardNormalizer.clip_reward
        scaled = np.clip(rewards / np.sqrt(self.var + eps)[:, None], -clip, clip)
        self.returns[dones] = 0
        return scaled.astype(np.float32)


@contextmanager
def _global_rng_kept() -> Iterator[None]:
    """Restore torch's, numpy's and Python's global generators on exit (SB3 reseeds them)."""
    state = th.get_rng_state(), np.random.get_state(), random.getstate()  # noqa: NPY002
    try:
        yield
    finally:
        th.set_rng_state(state[0])
        np.random.set_state(state[1])  # noqa: NPY002
        random.setstate(state[2])


@contextmanager
def _one_torch_thread() -> Iterator[None]:
    """Run the block with torch on one thread; the previous thread count is restored."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    try:
        yield
    finally:
        th.set_num_threads(before)


def _base_env(venv: VecEnv) -> VecEnv:
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


# -- snapshot entries: plain data in, checked on the way back -------------------------------------
_SNAPSHOT_FORMAT = 2
"""Format of :meth:`BatchedPPO.snapshot`: 2 holds plain data and numpy arrays only (1 held torch
tensors, random-state tuples and sampler objects, which only pickle could store)."""
_SCALES = ("returns", "mean", "var", "count")
"""The reward-scale arrays of :class:`_RewardScales` a snapshot holds."""
_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")
"""numpy bit generators an initial-state sampler's stream may be restored as."""


def _entry(d: Any, key: Any, kind: type, where: str = "") -> Any:
    """``d[key]``, which must be a ``kind`` (an ``int`` is never a ``bool`` here)."""
    try:
        value = d[key]
    except (KeyError, IndexError, TypeError):
        raise ConfigError(f"snapshot entry {where}[{key!r}] is missing") from None
    if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
        raise ConfigError(
            f"snapshot entry {where}[{key!r}] must be a {kind.__name__}, got {type(value).__name__}"
        )
    return value


def _like(d: Any, key: Any, ref: NDArray[Any], where: str = "") -> NDArray[Any]:
    """A writable copy of the array ``d[key]``, which must have ``ref``'s shape and dtype."""
    a = _entry(d, key, np.ndarray, where)
    if a.shape != ref.shape or a.dtype != ref.dtype:
        raise ConfigError(
            f"snapshot entry {where}[{key!r}] must be an array of shape {ref.shape} and dtype "
            f"{ref.dtype}, got {a.shape} {a.dtype}"
        )
    return np.array(a, copy=True)


def _listed(d: Any, key: Any, n: int, where: str = "") -> list[Any]:
    """``d[key]``, which must be a list of ``n`` entries."""
    value = _entry(d, key, list, where)
    if len(value) != n:
        raise ConfigError(
            f"snapshot entry {where}[{key!r}] must have {n} entries, got {len(value)}"
        )
    return value


def _count(d: Any, key: str, where: str = "") -> int:
    """``d[key]``, which must be an integer >= 0."""
    value = _entry(d, key, int, where)
    if value < 0:
        raise ConfigError(f"snapshot entry {where}[{key!r}] must be >= 0, got {value}")
    return int(value)


def _number(d: Any, key: str, where: str = "") -> float:
    """``d[key]``, which must be a float (or an integer)."""
    value = d.get(key) if isinstance(d, dict) else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"snapshot entry {where}[{key!r}] must be a number, got {value!r}")
    return float(value)


def _floats(values: Any, where: str) -> list[float]:
    """``values``, which must be a list of numbers, as floats."""
    if not isinstance(values, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) for v in values
    ):
        raise ConfigError(f"snapshot entry {where} must be a list of numbers")
    return [float(v) for v in values]


def _legacy_rng_state(r: np.random.RandomState) -> dict[str, Any]:
    """The state of a legacy ``RandomState`` (SB3's minibatch order) as plain data."""
    name, key, pos, has_gauss, cached = r.get_state(legacy=True)
    return {
        "bit_generator": str(name),
        "key": np.asarray(key, dtype=np.uint32).copy(),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached_gaussian": float(cached),
    }


def _legacy_rng_from(d: Any, where: str) -> np.random.RandomState:
    """A ``RandomState`` in the state :func:`_legacy_rng_state` described (checked)."""
    if not isinstance(d, dict) or d.get("bit_generator") != "MT19937":
        raise ConfigError(f"snapshot entry {where} must be an MT19937 state")
    key = _like(d, "key", np.zeros(624, np.uint32), where)
    pos = _count(d, "pos", where)
    has_gauss = _count(d, "has_gauss", where)
    cached = _number(d, "cached_gaussian", where)
    if pos > 624 or has_gauss > 1:
        raise ConfigError(f"snapshot entry {where} has pos {pos} / has_gauss {has_gauss}")
    r = np.random.RandomState()  # noqa: NPY002  # SB3 shuffles with the legacy API
    r.set_state(("MT19937", key, pos, has_gauss, cached))
    return r


def _sampler_state(s: _InitialStates | None) -> dict[str, Any] | None:
    """An env instance's initial-state sampler as plain data (its region is the env's own)."""
    if s is None:
        return None
    return {"rng": s._rng.bit_generator.state, "block": s._block.copy(), "i": int(s._i)}


def _sampler_from(d: Any, region: Any, where: str) -> _InitialStates | None:
    """The sampler :func:`_sampler_state` described, drawing from ``region`` (checked)."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ConfigError(f"snapshot entry {where} must be a sampler state or None")
    rng = d.get("rng")
    if not isinstance(rng, dict) or rng.get("bit_generator") not in _BIT_GENERATORS:
        names = ", ".join(_BIT_GENERATORS)
        raise ConfigError(f"snapshot entry {where}['rng'] must be the state of one of {names}")
    bit_generator = getattr(np.random, rng["bit_generator"])()
    try:
        bit_generator.state = rng
    except (TypeError, ValueError, KeyError, OverflowError) as e:
        raise ConfigError(f"snapshot entry {where}['rng'] is not a valid state: {e}") from None
    block = _entry(d, "block", np.ndarray, where)
    if block.ndim != 2 or block.dtype != np.float64:
        raise ConfigError(f"snapshot entry {where}['block'] must be a 2-d float64 array")
    i = _count(d, "i", where)
    if i > len(block):
        raise ConfigError(f"snapshot entry {where}['i'] = {i} is past its block of {len(block)}")
    s = _InitialStates(region, np.random.Generator(bit_generator))
    s._block, s._i = np.array(block, copy=True), i
    return s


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
    agents with *different* objectives train together in one :class:`BatchedPPO` (agent ``j`` on
    part ``j``, each part ``n_envs`` instances).

    Each part steps exactly as it would alone: actions are split, the parts' observations,
    rewards, dones and infos are concatenated, and the seeds set on this env (``_seeds``, as
    :class:`BatchedPPO` sets them) are handed to the parts at :meth:`reset`. So an agent trained
    on part ``j`` here equals the agent trained alone on that part (tested, bit for bit).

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


# -- the stacked networks -------------------------------------------------------------------------
@dataclass
class _Buffers:
    """Activations and their gradients for one batch size ``B`` (reused from call to call)."""

    x: th.Tensor
    """The observations, once per net ``(2S, B, n_x)``."""
    h: list[th.Tensor]
    """Hidden activations ``tanh(b_k + h_{k-1} W_k)`` ``(2S, B, H_k)``."""
    g: list[th.Tensor]
    """Gradients w.r.t. the hidden pre-activations ``(2S, B, H_k)``."""
    out: th.Tensor
    """Head outputs ``(2S, n_u, B)``: rows ``:S`` action means, ``S:`` values (in row 0)."""
    g_out: th.Tensor
    """Gradient w.r.t. ``out`` (rows ``1:`` of the value heads stay 0)."""
    plan: Any = None
    """The C kernels' plan over these buffers and the stack's parameters (``mlp="c"``)."""


class _Stack:
    """The policy and value MLPs of ``S`` agents as stacked tensors, with a written-out backward.

    Layer ``k`` of all ``2S`` nets is one ``(2S, in, out)`` tensor ``W[k]`` (rows ``0…S-1`` the
    agents' policy nets, ``S…2S-1`` their value nets) and one bias ``(2S, 1, out)``, so each layer
    is one ``baddbmm`` over ``2S >= 2`` matrices (torch rounds a product of a single matrix
    differently, so ``S = 1`` would not equal a row of ``S > 1``). The heads are stacked alike:
    row ``j`` of ``Wh`` the action head of agent ``j``, row ``S + j`` its value head (output in
    row 0; for ``n_u > 1`` the other rows are zero and, their gradient being zero, stay zero),
    stored ``(2S, n_u, H)`` (SB3's ``(out, in)``): with a single output a head is a
    matrix-vector product, which this orientation makes several times faster. ``log_std`` is
    ``(S, 1, n_u)``.

    All parameters are views of one flat tensor :attr:`flat` (and their gradients views of
    :attr:`flat_grad`), so Adam makes one elementwise pass per step instead of one per tensor —
    the same arithmetic per element.
    """

    def __init__(
        self,
        S: int,
        n_x: int,
        hidden: Sequence[int],
        n_u: int,
        mlp: str = "torch",
        path: str | None = None,
    ) -> None:
        self.S, self.n_x, self.n_u = S, n_x, n_u
        self.hidden = tuple(hidden)
        self.mlp = mlp
        """``"c"``: forward and backward in :mod:`controllers._mlp_fast`; ``"torch"``."""
        self.path = (path or default_mlp_path()) if mlp == "c" else None
        """The C kernels' instruction-set path (``mlp="c"``), else ``None``."""
        sizes = [n_x, *hidden]
        L = len(hidden)
        shapes = [(2 * S, sizes[k], sizes[k + 1]) for k in range(L)]
        shapes += [(2 * S, 1, sizes[k + 1]) for k in range(L)]
        shapes += [(2 * S, n_u, sizes[-1]), (2 * S, n_u, 1), (S, 1, n_u)]
        self._spans, offset = [], 0
        for shape in shapes:
            self._spans.append((offset, shape))
            offset += math.prod(shape)
        self.flat = th.zeros(offset)
        """Every parameter of every agent, flat."""
        self.flat_grad = th.zeros(offset)
        """Their gradients, laid out as :attr:`flat`."""
        views, grads = self.split(self.flat), self.split(self.flat_grad)
        self.W, self.b = views[:L], views[L : 2 * L]
        self.Wh, self.bh, self.log_std = views[2 * L :]
        self.gW, self.gb = grads[:L], grads[L : 2 * L]
        self.gWh, self.gbh, self.glog_std = grads[2 * L :]
        self._buffers: dict[int, _Buffers] = {}
        self._last: _Buffers | None = None

    def split(self, flat: th.Tensor) -> list[th.Tensor]:
        """Views of a flat tensor laid out as :attr:`flat` (parameters, gradients, Adam state):
        ``[W_0…, b_0…, Wh, bh, log_std]``, each ``(k·S, …)`` with the agent inside axis 0."""
        return [flat[o : o + math.prod(shape)].view(shape) for o, shape in self._spans]

    def params(self) -> list[th.Tensor]:
        """The parameter views, in :meth:`split` order."""
        return self.split(self.flat)

    def grads(self) -> list[th.Tensor]:
        """The gradient views, in :meth:`split` order."""
        return self.split(self.flat_grad)

    def _new_buffers(self, B: int) -> _Buffers:
        S2 = 2 * self.S
        h = [th.empty(S2, B, W.shape[2]) for W in self.W]
        buf = _Buffers(
            th.empty(S2, B, self.n_x),
            h,
            [th.empty_like(x) for x in h],
            th.empty(S2, self.n_u, B),
            th.zeros(S2, self.n_u, B),
        )
        if self.mlp == "c":
            # the plan holds raw addresses: these buffers live as long as it (in buf), and the
            # parameters and gradients as long as this stack (views of flat and flat_grad)
            order = [buf.x, *self.W, *self.b, self.Wh, self.bh, *buf.h, buf.out, buf.g_out]
            order += [*self.gW, *self.gb, self.gWh, self.gbh, *buf.g]
            assert all(t.is_contiguous() and t.dtype == th.float32 for t in order)
            buf.plan = _mlp_fast.make(
                (self.n_x, *self.hidden),
                self.n_u,
                S2,
                B,
                tuple(t.data_ptr() for t in order),
                self.path,
            )
        return buf

    def forward(self, obs: th.Tensor, cache: bool = True) -> tuple[th.Tensor, th.Tensor]:
        """Action means ``(S, B, n_u)`` and values ``(S, B)`` for observations ``(S, B, n_x)``.

        ``h_k = tanh(b_k + h_{k-1} W_k)`` for both nets of every agent, then the linear heads
        (SB3 ``MlpExtractor``, ``action_net``, ``value_net``). ``tanh`` is numpy's, in place.
        The results are views of buffers that the next call with the same ``B`` overwrites;
        ``cache=False`` uses fresh buffers (for one-off batch sizes).
        """
        S, B = self.S, obs.shape[1]
        buf = self._buffers.get(B) if cache else None
        if buf is None:
            buf = self._new_buffers(B)
            if cache:
                self._buffers[B] = buf
        buf.x[:S] = obs
        buf.x[S:] = obs
        self._last = buf
        if buf.plan is not None:
            _mlp_fast.forward(buf.plan)
            return buf.out[:S].transpose(1, 2), buf.out[S:, 0]
        h = buf.x
        for W, b, out in zip(self.W, self.b, buf.h, strict=True):
            th.baddbmm(b, h, W, out=out)
            np.tanh(out.numpy(), out=out.numpy())
            h = out
        th.baddbmm(self.bh, self.Wh, h.transpose(1, 2), out=buf.out)
        return buf.out[:S].transpose(1, 2), buf.out[S:, 0]

    def backward(self, g_mean: th.Tensor, g_values: th.Tensor, g_log_std: th.Tensor) -> None:
        """Write every parameter's ``.grad`` from the loss gradients at the last ``forward``.

        Args:
            g_mean: ``∂L/∂μ`` ``(S, B, n_u)``.
            g_values: ``∂L/∂V`` ``(S, B)``.
            g_log_std: ``∂L/∂ log σ`` ``(S, 1, n_u)``.
        """
        buf, S = self._last, self.S
        assert buf is not None, "backward needs a forward first"
        gT = buf.g_out  # (2S, n_u, B)
        gT[:S] = g_mean.transpose(1, 2)
        gT[S:, 0] = g_values  # the value head's other rows stay 0
        self.glog_std.copy_(g_log_std)
        if buf.plan is not None:
            _mlp_fast.backward(buf.plan)
            return
        ins = [buf.x, *buf.h]
        th.bmm(gT, ins[-1], out=self.gWh)
        th.sum(gT, dim=2, keepdim=True, out=self.gbh)
        g = gT.transpose(1, 2)  # ∂L/∂out (2S, B, n_u)
        W_next = self.Wh.transpose(1, 2)  # (2S, H, n_u) as the (in, out) layers
        for k in reversed(range(len(self.W))):
            g_k = buf.g[k]
            if k == len(self.W) - 1 and self.n_u == 1:  # an outer product: elementwise
                th.mul(g, self.Wh, out=g_k)
            else:
                th.bmm(g, W_next.transpose(1, 2), out=g_k)  # ∂L/∂h_k
            th.ops.aten.tanh_backward.grad_input(g_k, buf.h[k], grad_input=g_k)  # · (1 - h_k²)
            th.bmm(ins[k].transpose(1, 2), g_k, out=self.gW[k])
            th.sum(g_k, dim=1, keepdim=True, out=self.gb[k])
            g, W_next = g_k, self.W[k]


def _ppo_grads(
    mean: th.Tensor,
    values: th.Tensor,
    log_std: th.Tensor,
    actions: th.Tensor,
    old_log_prob: th.Tensor,
    advantages: th.Tensor,
    returns: th.Tensor,
    cfg: PPOConfig,
) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """Gradients of SB3's PPO loss of one minibatch w.r.t. ``μ``, ``V`` and ``log σ``, per agent.

    The loss is SB3's ``PPO.train`` (PPO paper eqs. 7 and 9, SB3's signs), with torch's
    ``Normal`` in the same order of operations for the forward quantities that decide branches
    (log likelihood, ratio, clipping):
    ``L = -mean(min(ρÂ, clip(ρ, 1 - ε, 1 + ε)Â)) - c_ent mean(H) + c_vf mean((R̂ - V)²)``,
    ``ρ = exp(log π - log π_old)``, ``Â`` normalized per minibatch (unless ``B = 1``). Its
    gradient, as torch's autograd forms it (``min`` gives the smaller branch the gradient and
    splits it in half on a tie, ``w₁``/``w₂`` ∈ {0, ½, 1}; ``clamp`` passes it on
    ``[1 - ε, 1 + ε]``): ``∂L/∂ρ = -Â (w₁ + w₂ 1[ρ ∈ [1-ε, 1+ε]]) / B``, ``∂L/∂log π = ρ ∂L/∂ρ``,
    ``∂L/∂μ = ∂L/∂log π (a - μ)/σ²``, ``∂L/∂log σ = Σ_B ∂L/∂log π ((a - μ)²/σ² - 1) - c_ent``,
    ``∂L/∂V = -2 c_vf (R̂ - V)/B``. (Tested against autograd of SB3's loss.)

    Args:
        mean: action means ``(S, B, n_u)``.
        values: ``V(o)`` ``(S, B)``.
        log_std: ``(S, 1, n_u)``.
        actions: ``(S, B, n_u)``.
        old_log_prob: ``log π_old(a|o)`` ``(S, B)``.
        advantages: ``Â`` ``(S, B)`` (before normalization).
        returns: ``R̂`` ``(S, B)``.
        cfg: clip range and loss weights.

    Returns:
        ``(∂L/∂μ, ∂L/∂V, ∂L/∂log σ)`` of the shapes of ``mean``, ``values``, ``log_std``.
    """
    B, clip = mean.shape[1], cfg.clip_range
    std = log_std.exp()  # SB3: ones_like(mean) * log_std.exp() (the same numbers)
    var = std**2
    d = actions - mean
    log_prob = (-(d**2) / (2 * var) - std.log() - _LOG_SQRT_2PI).sum(-1)
    adv = advantages
    if B > 1:  # SB3: normalization makes no sense for a minibatch of one
        adv = (adv - adv.mean(1, keepdim=True)) / (adv.std(1, keepdim=True) + 1e-8)
    ratio = th.exp(log_prob - old_log_prob)
    # Which branch of min(ρÂ, clip(ρ)Â) passes the gradient (w₁ + w₂ 1[inside] above): inside
    # [1-ε, 1+ε] clamp returns ρ itself, the two terms tie and the halves add up to 1; outside,
    # only the unclipped term can pass it, when it is the smaller one.
    inside = (ratio >= 1 - clip) & (ratio <= 1 + clip)
    active = inside | (adv * ratio < adv * th.clamp(ratio, 1 - clip, 1 + clip))
    g_log_prob = ((-1.0 / B) * adv * active * ratio)[..., None]
    z = d / var
    g_mean = g_log_prob * z
    g_log_std = (g_log_prob * (d * z - 1)).sum(1, keepdim=True) - cfg.ent_coef
    g_values = (-2.0 * cfg.vf_coef / B) * (returns - values)
    return g_mean, g_values, g_log_std


class _Adam:
    """torch's ``Adam`` step on one tensor — the single-tensor CPU path SB3's optimizer takes.

    ``m ← β₁m + (1-β₁)g`` (``lerp``), ``v ← β₂v + (1-β₂)g²``,
    ``θ ← θ - (lr / (1-β₁ᵗ)) m / (√v / √(1-β₂ᵗ) + eps)`` — torch's operations in torch's order
    (``torch.optim.adam._single_tensor_adam``, tested bit for bit), without the optimizer's
    per-call bookkeeping. Elementwise, so one flat tensor of ``S`` agents is ``S`` optimizers.
    """

    def __init__(self, param: th.Tensor, grad: th.Tensor, lr: float, eps: float = 1e-5) -> None:
        self.param, self.grad, self.lr, self.eps = param, grad, lr, eps
        self.beta1, self.beta2 = 0.9, 0.999  # torch's (and SB3's) defaults
        self.steps = 0
        self.exp_avg = th.zeros_like(param)
        self.exp_avg_sq = th.zeros_like(param)
        self._denom = th.empty_like(param)

    def step(self) -> None:
        """One step from the current ``grad``."""
        b1, b2, g = self.beta1, self.beta2, self.grad
        self.steps += 1
        self.exp_avg.lerp_(g, 1 - b1)
        self.exp_avg_sq.mul_(b2).addcmul_(g, g, value=1 - b2)
        step = float(self.steps)
        step_size = self.lr / (1 - b1**step)
        bias_correction2_sqrt = (1 - b2**step) ** 0.5
        th.sqrt(self.exp_avg_sq, out=self._denom)
        self._denom.div_(bias_correction2_sqrt).add_(self.eps)
        self.param.addcdiv_(self.exp_avg, self._denom, value=-step_size)


# -- the trainer ----------------------------------------------------------------------------------
class BatchedPPO:
    """``S`` independent SB3-PPO agents (one per seed) trained together (see module docstring).

    Args:
        venv: ``S · n_envs`` training environments in one SB3 ``VecEnv`` (a
            :class:`~plantsim.envs.CISVecEnv` over one ``FMUPlantBatch`` is the fast choice):
            instances ``j·n_envs … (j+1)·n_envs - 1`` belong to agent ``j`` and are seeded
            ``seeds[j] + i`` — CISPPO's env seeding for that seed — at the first :meth:`train`.
            Its rewards are the unscaled ones; finished episodes must report SB3's
            ``info["terminal_observation"]``, ``info["TimeLimit.truncated"]`` and
            ``info["episode"]["r"]``.
        spec: the plant spec (for exporting agents that act in physical units).
        config: hyperparameters shared by all agents; ``config.seed`` is ignored (``seeds``).
        seeds: one seed per agent (non-negative integers).
        mlp: the networks' backend, one of :data:`MLP_BACKENDS` (see :func:`resolve_mlp`).
        mlp_path: with the C kernels, their instruction-set path (one of those the CPU runs);
            ``None``: :func:`default_mlp_path`.

    Raises:
        ConfigError: no seeds, a negative or non-integer seed, a ``venv`` of the wrong size
            or spaces, or an ``mlp``/``mlp_path`` that cannot run here.
    """

    def __init__(
        self,
        venv: VecEnv,
        spec: PlantSpec,
        config: PPOConfig,
        seeds: Sequence[int],
        mlp: str = "auto",
        mlp_path: str | None = None,
    ) -> None:
        self.spec, self.config = spec, config
        self.mlp = resolve_mlp(mlp, config.net_arch)
        """The networks' backend in use, ``"c"`` or ``"torch"`` (see :data:`MLP_BACKENDS`)."""
        if mlp_path is not None and _mlp_fast is not None and mlp_path not in _mlp_fast.paths():
            runs = ", ".join(_mlp_fast.paths())
            raise ConfigError(
                f"mlp_path must be one of the paths this CPU runs ({runs}), got {mlp_path!r}"
            )
        self.mlp_path = (mlp_path or default_mlp_path()) if self.mlp == "c" else None
        """The C kernels' instruction-set path with ``mlp="c"`` (``mlp_path``, else
        :func:`default_mlp_path`), else ``None``."""
        self.seeds = [_check_seed(s) for s in seeds]
        if not self.seeds:
            raise ConfigError("BatchedPPO needs at least one seed, got none")
        S, n = len(self.seeds), config.n_envs
        if venv.num_envs != S * n:
            raise ConfigError(
                f"the env has {venv.num_envs} instances but {S} seeds x PPOConfig.n_envs = {n} "
                f"need {S * n}"
            )
        obs_shape, act_shape = venv.observation_space.shape, venv.action_space.shape
        if obs_shape != (spec.n_x,) or act_shape != (spec.n_u,):
            raise ConfigError(
                f"the env's observation/action shapes {obs_shape}/{act_shape} do not fit plant "
                f"{spec.name!r} with n_x = {spec.n_x}, n_u = {spec.n_u}"
            )
        wrapped = venv
        while isinstance(wrapped, VecEnvWrapper):
            if isinstance(wrapped, RewardNormalizer | VecNormalize):
                raise ConfigError(
                    f"pass the env without {type(wrapped).__name__}: BatchedPPO scales each "
                    "agent's rewards itself (PPOConfig.normalize_reward)"
                )
            wrapped = wrapped.venv
        self.venv = venv
        self._act_low = np.asarray(venv.action_space.low, np.float32)
        self._act_high = np.asarray(venv.action_space.high, np.float32)
        self.episode_scores: list[list[float]] = [[] for _ in range(S)]
        """Per agent: the unscaled score of every finished training episode, in order."""
        self.seconds_rollout = 0.0
        """Wall time spent collecting rollouts (env steps, forward passes, GAE), seconds."""
        self.seconds_update = 0.0
        """Wall time spent in PPO updates, seconds."""
        self._episodes_done = 0
        self._n_updates = 0
        self._started = False
        self._last_obs: NDArray[np.float32] = np.zeros((S, n, spec.n_x), np.float32)
        self._last_starts = np.ones((S, n), dtype=bool)
        self._scales = _RewardScales(S, n, config.gamma)
        self._rollout = Rollout.empty(config.episode_steps, S, n, spec.n_x, spec.n_u)
        self._init_from_sb3()

    # -- set-up: SB3's initial weights and random streams, per seed --------------------------------
    def _init_from_sb3(self) -> None:
        S, hidden = len(self.seeds), list(self.config.net_arch)
        states, self._gens, self._perm_rngs = [], [], []
        # SB3's orthogonal initialization (a QR factorization) rounds differently on several
        # torch threads; built on one, as the sweep workers build and every trainer trains, the
        # first trainer of a process equals the later ones bit for bit
        with _global_rng_kept(), _one_torch_thread():
            for s in self.seeds:
                sb3 = CISPPO(None, self.spec, replace(self.config, seed=s))
                states.append(sb3.model.policy.state_dict())
                # the generators as SB3 leaves them after building the policy (CISPPO keeps them)
                torch_state, numpy_state, _ = sb3._rng
                g = th.Generator()
                g.set_state(torch_state)
                r = np.random.RandomState()  # noqa: NPY002  # SB3 shuffles with the legacy API
                r.set_state(numpy_state)
                self._gens.append(g)
                self._perm_rngs.append(r)
        self._net = _Stack(S, self.spec.n_x, hidden, self.spec.n_u, self.mlp, self.mlp_path)
        for j, sd in enumerate(states):
            self.set_policy_state(j, sd)
        # torch's Adam as SB3 builds it (eps 1e-5); elementwise, so one flat tensor = S optimizers
        self._opt = _Adam(self._net.flat, self._net.flat_grad, self.config.learning_rate)

    def _layout(self, j: int) -> Iterator[tuple[str, int, tuple[Any, ...]]]:
        """(SB3 parameter name, position ``i`` in :meth:`_Stack.split`, index of agent ``j``).

        ``split(flat)[i][index]`` is the parameter in this module's orientation (hidden weights
        ``(in, out)``, their biases ``(1, out)``, heads ``(out, in)`` and ``(out, 1)``);
        :meth:`_to_sb3` turns it into SB3's (``(out, in)``, ``(out,)``).
        """
        S, L, v = len(self.seeds), len(self.config.net_arch), (slice(0, 1), slice(None))
        yield "log_std", 2 * L + 2, (j,)
        for k in range(L):
            for name, row in (("policy_net", j), ("value_net", S + j)):
                yield f"mlp_extractor.{name}.{2 * k}.weight", k, (row,)
                yield f"mlp_extractor.{name}.{2 * k}.bias", L + k, (row,)
        yield "action_net.weight", 2 * L, (j,)
        yield "action_net.bias", 2 * L + 1, (j,)
        yield "value_net.weight", 2 * L, (S + j, *v)
        yield "value_net.bias", 2 * L + 1, (S + j, *v)

    @staticmethod
    def _transposed(name: str) -> bool:
        return name.startswith("mlp_extractor") and name.endswith("weight")

    @classmethod
    def _to_sb3(cls, name: str, part: th.Tensor) -> th.Tensor:
        if cls._transposed(name):
            return part.T
        return part if name.endswith("weight") else part.reshape(-1)

    def set_policy_state(self, j: int, state: dict[str, th.Tensor]) -> None:
        """Set agent ``j``'s weights from an SB3 ``ActorCriticPolicy`` ``state_dict``.

        Only the weights: the Adam state, reward statistics and random streams stay as they are.

        Raises:
            IndexError: ``j`` is not an agent index.
            ValueError: the state dict's names or shapes are not this network's.
        """
        j = self._check_agent(j)
        expected = {name for name, _, _ in self._layout(j)}
        if set(state) != expected:
            raise ValueError(
                f"state dict names {sorted(set(state) ^ expected)} do not match the network "
                f"(net_arch {self.config.net_arch}, n_x {self.spec.n_x}, n_u {self.spec.n_u})"
            )
        params = self._net.params()
        with th.no_grad():
            for name, i, index in self._layout(j):
                part = params[i][index]
                src = th.as_tensor(state[name], dtype=th.float32)
                want = tuple(self._to_sb3(name, part).shape)
                if tuple(src.shape) != want:
                    raise ValueError(f"{name} has shape {tuple(src.shape)}, expected {want}")
                part.copy_(src.T if self._transposed(name) else src.reshape(part.shape))

    def policy_state(self, j: int) -> dict[str, th.Tensor]:
        """Agent ``j``'s weights as an SB3 ``ActorCriticPolicy`` ``state_dict`` (copies).

        Raises:
            IndexError: ``j`` is not an agent index.
        """
        j = self._check_agent(j)
        params = self._net.params()
        with th.no_grad():
            return {
                name: self._to_sb3(name, params[i][index]).contiguous().clone()
                for name, i, index in self._layout(j)
            }

    # -- snapshots: resuming a long run -----------------------------------------------------------
    def snapshot(self) -> dict[str, Any]:
        """Everything needed to continue training exactly as if never stopped, as plain data.

        Taken between :meth:`train` calls; ``restore(snapshot)`` on a fresh trainer (same env
        type and size, config and seeds) followed by ``train(m)`` equals ``train(m)`` here (tested,
        bit for bit). Holds the weights, Adam moments, reward statistics, random streams, episode
        scores and the env's state: its initial-state samplers and current states. The env must be
        a :class:`~plantsim.envs.CISVecEnv` or a :class:`ConcatVecEnv` of them, every instance at
        the start of an episode (the case after every rollout when episodes last ``n_steps``
        steps and do not terminate early, as in all the studies).

        The snapshot is a tree of dicts, lists, strings, numbers, booleans, None and numpy arrays
        of numbers or booleans only (torch tensors and random states as arrays), so it can be
        stored as JSON plus arrays (:func:`plantsim.sweep.save_task_state`): nothing in it needs
        pickle to be read back.

        Raises:
            ConfigError: the env is of another type, or an episode is under way.
        """
        parts = self._env_parts()
        if self._started and any(np.any(p._k != 0) for p in parts):
            raise ConfigError(
                "snapshot needs every env instance at the start of an episode (episodes that "
                "last one rollout and never terminate early); some are mid-episode"
            )
        opt, sc = self._opt, self._scales
        return {
            "format": _SNAPSHOT_FORMAT,
            "seeds": [int(s) for s in self.seeds],
            "config": repr(self.config),
            "flat": self._net.flat.detach().numpy().copy(),
            "adam": {
                "steps": int(opt.steps),
                "exp_avg": opt.exp_avg.detach().numpy().copy(),
                "exp_avg_sq": opt.exp_avg_sq.detach().numpy().copy(),
            },
            "scales": {k: getattr(sc, k).copy() for k in _SCALES},
            "gens": [g.get_state().numpy().copy() for g in self._gens],
            "perm": [_legacy_rng_state(r) for r in self._perm_rngs],
            "counts": {
                "episodes_done": int(self._episodes_done),
                "n_updates": int(self._n_updates),
                "started": bool(self._started),
            },
            "seconds": {
                "rollout": float(self.seconds_rollout),
                "update": float(self.seconds_update),
            },
            "scores": [[float(v) for v in x] for x in self.episode_scores],
            "last": {"obs": self._last_obs.copy(), "starts": self._last_starts.copy()},
            "env": [
                {
                    "samplers": [_sampler_state(s) for s in p._samplers],
                    "x": p._x.copy(),
                    "episode_scores": [float(v) for v in p.episode_scores],
                    "seeds": [None if s is None else int(s) for s in p._seeds],
                }
                for p in parts
            ],
        }

    def restore(self, snap: dict[str, Any]) -> None:
        """Continue from :meth:`snapshot` ``snap`` (this trainer must not have trained yet).

        Every entry is checked — its type, and every array's shape and dtype against this
        trainer's own — before anything is changed: a snapshot that fails a check leaves the
        trainer as it was.

        Raises:
            ConfigError: ``snap`` is from other seeds or another config, of another form (an
                entry missing, of another type, an array of another shape or dtype: the message
                names the entry), or this trainer trained.
        """
        if self._started or self._episodes_done:
            raise ConfigError("restore needs a fresh trainer; this one has trained already")
        if not isinstance(snap, dict) or snap.get("format") != _SNAPSHOT_FORMAT:
            got = snap.get("format") if isinstance(snap, dict) else type(snap).__name__
            raise ConfigError(f"snapshot format {got!r} is not {_SNAPSHOT_FORMAT}")
        if snap.get("seeds") != [int(s) for s in self.seeds]:
            raise ConfigError(
                f"snapshot is of seeds {snap.get('seeds')}, this trainer has {self.seeds}"
            )
        if snap.get("config") != repr(self.config):
            raise ConfigError("snapshot was taken with another PPOConfig")
        parts = self._env_parts()
        envs = _entry(snap, "env", list)
        if len(parts) != len(envs) or any(
            not isinstance(e, dict) or len(p._x) != len(_entry(e, "x", np.ndarray))
            for p, e in zip(parts, envs, strict=False)
        ):
            raise ConfigError("snapshot was taken on an env of other parts or sizes")
        S = len(self.seeds)
        opt, sc = self._opt, self._scales
        flat = _like(snap, "flat", self._net.flat.numpy())
        adam = _entry(snap, "adam", dict)
        steps = _count(adam, "steps", "adam")
        m = _like(adam, "exp_avg", opt.exp_avg.numpy(), "adam")
        v = _like(adam, "exp_avg_sq", opt.exp_avg_sq.numpy(), "adam")
        scales = _entry(snap, "scales", dict)
        sc_new = {k: _like(scales, k, getattr(sc, k), "scales") for k in _SCALES}
        gens = _listed(snap, "gens", S)
        gen_states = [
            _like(gens, i, g.get_state().numpy(), "gens") for i, g in enumerate(self._gens)
        ]
        perms = [_legacy_rng_from(p, f"perm[{i}]") for i, p in enumerate(_listed(snap, "perm", S))]
        counts = _entry(snap, "counts", dict)
        episodes_done = _count(counts, "episodes_done", "counts")
        n_updates = _count(counts, "n_updates", "counts")
        started = _entry(counts, "started", bool, "counts")
        seconds = _entry(snap, "seconds", dict)
        t_rollout = _number(seconds, "rollout", "seconds")
        t_update = _number(seconds, "update", "seconds")
        scores = [_floats(s, f"scores[{j}]") for j, s in enumerate(_listed(snap, "scores", S))]
        last = _entry(snap, "last", dict)
        obs = _like(last, "obs", self._last_obs, "last")
        starts = _like(last, "starts", self._last_starts, "last")
        env_new = []
        for i, (p, e) in enumerate(zip(parts, envs, strict=True)):
            where = f"env[{i}]"
            samplers = _listed(e, "samplers", len(p._x), where)
            seeds = _listed(e, "seeds", len(p._x), where)
            if not all(
                s is None or (isinstance(s, int) and not isinstance(s, bool)) for s in seeds
            ):
                raise ConfigError(f"snapshot entry {where}['seeds'] must hold integers or None")
            env_new.append(
                (
                    [
                        _sampler_from(s, p._rules.init_region, f"{where}['samplers'][{k}]")
                        for k, s in enumerate(samplers)
                    ],
                    _like(e, "x", p._x, where),
                    _floats(_entry(e, "episode_scores", list, where), f"{where}['episode_scores']"),
                    list(seeds),
                )
            )
        # every entry checked: apply
        self._net.flat.copy_(th.from_numpy(flat))
        self._opt.steps = steps
        self._opt.exp_avg.copy_(th.from_numpy(m))
        self._opt.exp_avg_sq.copy_(th.from_numpy(v))
        for k, a in sc_new.items():
            setattr(sc, k, a)
        for g, st in zip(self._gens, gen_states, strict=True):
            g.set_state(th.from_numpy(st))
        self._perm_rngs = perms
        self._episodes_done, self._n_updates, self._started = episodes_done, n_updates, started
        self.seconds_rollout, self.seconds_update = t_rollout, t_update
        self.episode_scores = scores
        self._last_obs, self._last_starts = obs, starts
        for p, (samplers_new, x, env_scores, seeds_new) in zip(parts, env_new, strict=True):
            p._samplers = samplers_new
            p._seeds = seeds_new
            p.plant.reset(x)  # as the env's own reset after an episode
            p._x = x
            p._k[:] = 0
            p._score[:] = 0.0
            p.episode_scores = env_scores

    def _env_parts(self) -> list[Any]:
        from plantsim.envs import CISVecEnv

        base = _base_env(self.venv)
        parts = base.parts if isinstance(base, ConcatVecEnv) else [base]
        if not all(isinstance(p, CISVecEnv) for p in parts):
            raise ConfigError(
                "snapshots need the env to be a CISVecEnv or a ConcatVecEnv of CISVecEnvs, got "
                f"{type(base).__name__}"
            )
        return parts

    # -- properties --------------------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        """Number of agents ``S``."""
        return len(self.seeds)

    @property
    def episodes_done(self) -> int:
        """Training episodes so far, per agent."""
        return self._episodes_done

    @property
    def noise_streams(self) -> list[th.Generator]:
        """Per agent, the torch generator of its exploration noise ``ε`` (SB3 draws it from
        torch's global generator; here it continues that stream as SB3 left it for the seed)."""
        return self._gens

    @property
    def permutation_streams(self) -> list[np.random.RandomState]:
        """Per agent, the numpy generator of its minibatch order (SB3 calls the global
        ``np.random.permutation``; here each agent continues that stream for its seed)."""
        return self._perm_rngs

    def _check_agent(self, j: int) -> int:
        if not (isinstance(j, int | np.integer) and 0 <= j < len(self.seeds)):
            raise IndexError(f"agent index {j!r} is out of range 0..{len(self.seeds) - 1}")
        return int(j)

    # -- the network ----------------------------------------------------------------------------
    def act_batch(self, x: ArrayLike) -> NDArray[np.float64]:
        """Deterministic inputs of every agent ``(S, k, n_u)`` for states ``x`` ``(k, n_x)``.

        Physical units, as :meth:`CISPPO.act_batch` (agreeing with it to float32 rounding).
        """
        xa = np.asarray(x, dtype=np.float64).reshape(-1, self.spec.n_x)
        obs = th.from_numpy(scale_state(xa, self.spec.X))
        with th.no_grad():
            mean, _ = self._net.forward(obs.expand(len(self.seeds), -1, -1), cache=False)
        a = mean.numpy().reshape(-1, self.spec.n_u)
        return unscale_action(a, self.spec.U).reshape(len(self.seeds), len(xa), self.spec.n_u)

    # -- training ----------------------------------------------------------------------------------
    def train(
        self, episodes: int, on_episodes: Callable[[int], None] | None = None
    ) -> list[list[float]]:
        """Train every agent ``episodes`` more episodes (a multiple of ``n_envs``).

        Consecutive calls continue one run exactly (no env reset, same random streams), so with
        the constant learning rate ``train(k); train(m)`` equals ``train(k + m)``.

        Args:
            episodes: episodes to add per agent.
            on_episodes: called with the number of newly finished episodes, summed over agents.

        Returns:
            Per agent, the unscaled scores of the episodes finished in this call.

        Raises:
            ConfigError: ``episodes`` is negative or not a multiple of ``n_envs``.
        """
        n = self.config.n_envs
        if isinstance(episodes, bool) or not isinstance(episodes, int | np.integer):
            raise ConfigError(f"episodes must be an integer, got {episodes!r}")
        if episodes < 0 or episodes % n:
            raise ConfigError(
                f"episodes must be a non-negative multiple of n_envs = {n}, got {episodes}"
            )
        start = [len(s) for s in self.episode_scores]
        th.set_num_threads(1)
        if episodes and not self._started:
            self._reset_env()
        for _ in range(int(episodes) // n):
            t0 = time.perf_counter()
            self._collect(on_episodes)
            t1 = time.perf_counter()
            self.update(self._rollout)
            self.seconds_rollout += t1 - t0
            self.seconds_update += time.perf_counter() - t1
        self._episodes_done += int(episodes)
        return [s[k:] for s, k in zip(self.episode_scores, start, strict=True)]

    def _reset_env(self) -> None:
        S, n = len(self.seeds), self.config.n_envs
        base = _base_env(self.venv)
        # VecEnv.seed only offers consecutive seeds; agent j's instances get seeds[j] + i, which
        # SB3's DummyVecEnv and plantsim's CISVecEnv read from _seeds at the next reset.
        base._seeds = [s + i for s in self.seeds for i in range(n)]
        obs = np.asarray(self.venv.reset(), dtype=np.float32)
        self._last_obs = obs.reshape(S, n, self.spec.n_x)
        self._last_starts = np.ones((S, n), dtype=bool)
        self._started = True

    def _collect(self, on_episodes: Callable[[int], None] | None) -> None:
        """One rollout of ``n_steps`` per instance into ``self._rollout``, with GAE."""
        S, n, T = len(self.seeds), self.config.n_envs, self.config.episode_steps
        n_x, n_u, gamma = self.spec.n_x, self.spec.n_u, self.config.gamma
        ro = self._rollout
        eps = th.empty(S, n, n_u)
        dones = np.zeros((S, n), dtype=bool)
        for t in range(T):
            obs_np = self._last_obs
            with th.no_grad():
                mean, values = self._net.forward(th.from_numpy(obs_np))
                ro.values[t] = values.numpy()  # (a view of the net's buffers: copy it now)
                for j, g in enumerate(self._gens):  # each agent's own noise stream
                    eps[j].normal_(generator=g)
                std = self._net.log_std.exp()  # SB3: ones_like(mean) * exp (the same numbers)
                actions = mean + eps * std
                log_prob = (
                    -((actions - mean) ** 2) / (2 * std**2) - std.log() - _LOG_SQRT_2PI
                ).sum(-1)
            a = actions.numpy()
            clipped = np.minimum(np.maximum(a, self._act_low), self._act_high)  # = np.clip
            new_obs, raw, done_flat, infos = self.venv.step(clipped.reshape(S * n, n_u))
            dones = np.asarray(done_flat, dtype=bool).reshape(S, n)
            raw32 = np.asarray(raw, dtype=np.float32).reshape(S, n)
            if self.config.normalize_reward:
                rewards = self._scales(raw32, dones)
            else:
                rewards = raw32.copy()
            new_obs = np.asarray(new_obs, dtype=np.float32).reshape(S, n, n_x)
            if dones.any():
                self._end_episodes(dones, infos, new_obs, rewards, on_episodes)
            ro.observations[t] = obs_np
            ro.actions[t] = a
            ro.rewards[t] = rewards
            ro.episode_starts[t] = self._last_starts
            ro.log_probs[t] = log_prob.numpy()
            self._last_obs = new_obs
            self._last_starts = dones
        with th.no_grad():
            last_values = self._net.forward(th.from_numpy(self._last_obs))[1].numpy().copy()
        ro.advantages[:], ro.returns[:] = compute_gae(
            ro.rewards,
            ro.values,
            ro.episode_starts,
            last_values,
            dones,
            gamma,
            self.config.gae_lambda,
        )

    def _end_episodes(
        self,
        dones: NDArray[np.bool_],
        infos: Sequence[dict[str, Any]],
        new_obs: NDArray[np.float32],
        rewards: NDArray[np.float32],
        on_episodes: Callable[[int], None] | None,
    ) -> None:
        """Scores of finished episodes; SB3's bootstrap ``r̃ += γ V(o_T)`` on truncation."""
        n = self.config.n_envs
        terminal = new_obs.copy()
        truncated = np.zeros_like(dones)
        finished = 0
        for i in np.flatnonzero(dones.reshape(-1)).tolist():
            info = infos[i]
            j, k = divmod(i, n)
            term_obs = info.get("terminal_observation")
            if term_obs is not None and info.get("TimeLimit.truncated", False):
                truncated[j, k] = True
                terminal[j, k] = term_obs
            ep = info.get("episode")
            if ep is not None:
                self.episode_scores[j].append(float(ep["r"]))
                finished += 1
        if truncated.any():
            with th.no_grad():
                boot = (self._net.forward(th.from_numpy(terminal))[1] * self.config.gamma).numpy()
            rewards[truncated] += boot[truncated]
        if finished and on_episodes is not None:
            on_episodes(finished)

    def update(self, rollout: Rollout) -> None:
        """One PPO update of every agent from ``rollout`` (SB3 ``PPO.train``, batched).

        ``rollout`` must hold advantages and returns (:func:`compute_gae`, as :meth:`train`
        computes them). Each agent draws its own minibatch order (``permutation`` of its numpy
        stream, per epoch) and is updated only from its own data.

        Raises:
            ValueError: the rollout's shapes do not fit this trainer.
        """
        cfg = self.config
        S, n_x, n_u = len(self.seeds), self.spec.n_x, self.spec.n_u
        T, S_r, n = rollout.values.shape
        if S_r != S or rollout.observations.shape != (T, S, n, n_x):
            raise ValueError(
                f"rollout has observations {rollout.observations.shape}, expected "
                f"(T, {S}, n_envs, {n_x}) for {S} agents"
            )
        if rollout.actions.shape != (T, S, n, n_u):
            raise ValueError(
                f"rollout has actions {rollout.actions.shape}, expected {(T, S, n, n_u)}"
            )
        N = T * n

        def flat(a: NDArray[np.float32], *tail: int) -> NDArray[np.float32]:
            # SB3's swap_and_flatten per agent: sample index = instance * T + step
            order = (1, 2, 0, *range(3, a.ndim))
            return np.ascontiguousarray(a.transpose(order), dtype=np.float32).reshape(S, N, *tail)

        # one table, one gather per minibatch: o, a, log π_old, Â, R̂ per sample (old values are
        # only for SB3's value clipping, which PPOConfig does not use)
        data = np.concatenate(
            [
                flat(rollout.observations, n_x),
                flat(rollout.actions, n_u),
                *(
                    flat(a)[..., None]
                    for a in (rollout.log_probs, rollout.advantages, rollout.returns)
                ),
            ],
            axis=2,
        ).reshape(S * N, -1)
        k = n_x + n_u
        offsets = (np.arange(S) * N)[:, None]
        net = self._net
        for _ in range(cfg.n_epochs):
            perm = np.stack([r.permutation(N) for r in self._perm_rngs]) + offsets
            for start in range(0, N, cfg.batch_size):
                rows = perm[:, start : start + cfg.batch_size]
                mb = th.from_numpy(np.take(data, rows.reshape(-1), axis=0)).view(*rows.shape, -1)
                mean, values = net.forward(mb[..., :n_x])
                g_mean, g_values, g_log_std = _ppo_grads(
                    mean,
                    values,
                    net.log_std,
                    mb[..., n_x:k],
                    mb[..., k].contiguous(),
                    mb[..., k + 1].contiguous(),
                    mb[..., k + 2].contiguous(),
                    cfg,
                )
                net.backward(g_mean, g_values, g_log_std)  # ∇ of Σ_j L_j: agent j gets ∇L_j
                self._clip_grad_norms()
                self._opt.step()
            self._n_updates += 1

    def _clip_grad_norms(self) -> None:
        """``torch.nn.utils.clip_grad_norm_`` per agent (its norm over all its parameters)."""
        S, grads = len(self.seeds), self._net.grads()
        norms = [th.linalg.vector_norm(g.view(g.shape[0] // S, S, -1), dim=-1) for g in grads]
        # (S, n_params) rows, each reduced contiguously: the same order for any S
        total = th.linalg.vector_norm(th.cat(norms, dim=0).T.contiguous(), dim=1)
        coef = th.clamp(self.config.max_grad_norm / (total + 1e-6), max=1.0)
        for g in grads:
            g.view(g.shape[0] // S, S, -1).mul_(coef[None, :, None])

    # -- export ------------------------------------------------------------------------------------
    def agent(self, j: int) -> CISPPO:
        """Agent ``j`` as an ordinary :class:`CISPPO` (no training env), ready to act and save.

        Its SB3 policy holds agent ``j``'s weights and Adam state, its reward statistics and
        episode count are agent ``j``'s, so ``agent(j).save(folder)`` writes the ``policy.zip``
        (an SB3 PPO zip: ``stable_baselines3.PPO.load`` reads it) and ``agent.json`` that
        :meth:`CISPPO.load` reads.
        """
        j = self._check_agent(j)
        cfg = replace(self.config, seed=self.seeds[j])
        with _global_rng_kept():
            out = CISPPO(None, self.spec, cfg)
        policy = out.model.policy
        policy.load_state_dict(self.policy_state(j), strict=True)
        opt = self._opt
        if opt.steps:  # agent j's Adam state, in torch's format and SB3's layout
            moments = {
                "exp_avg": self._net.split(opt.exp_avg),
                "exp_avg_sq": self._net.split(opt.exp_avg_sq),
            }
            parts = {name: (i, index) for name, i, index in self._layout(j)}
            for name, p in policy.named_parameters():
                i, index = parts[name]
                policy.optimizer.state[p] = {
                    "step": th.tensor(float(opt.steps), dtype=th.float32),
                    **{
                        key: self._to_sb3(name, m[i][index]).contiguous().clone()
                        for key, m in moments.items()
                    },
                }
        out._ret_rms.mean = np.float64(self._scales.mean[j])
        out._ret_rms.var = np.float64(self._scales.var[j])
        out._ret_rms.count = float(self._scales.count[j])
        out._episodes_done = self._episodes_done
        out.episode_scores = list(self.episode_scores[j])
        out._rng = (self._gens[j].get_state(), self._perm_rngs[j].get_state(), random.getstate())
        out.model.num_timesteps = self._episodes_done * self.config.episode_steps
        out.model._n_updates = self._n_updates
        return out

    def parameters_digest(self, j: int) -> str:
        """SHA-256 of agent ``j``'s weights; equals :meth:`CISPPO.parameters_digest` of
        :meth:`agent` ``(j)``."""
        h = hashlib.sha256()
        for name, p in sorted(self.policy_state(j).items()):
            h.update(name.encode())
            h.update(p.numpy().tobytes())
        return h.hexdigest()


def default_mlp_path() -> str | None:
    """The C kernels' instruction-set path in this process: :data:`MLP_PATH_ENV` if set, else
    the fastest this CPU runs (``_mlp_fast.paths()[0]``); ``None`` without the extension.

    Raises:
        ConfigError: :data:`MLP_PATH_ENV` names a path this CPU does not run.
    """
    if _mlp_fast is None:
        return None
    paths = _mlp_fast.paths()
    forced = os.environ.get(MLP_PATH_ENV, "").strip()
    if not forced:
        return paths[0]
    if forced not in paths:
        raise ConfigError(
            f"{MLP_PATH_ENV}={forced!r} is not a path of the C kernels this CPU runs; "
            f"it runs: {', '.join(paths)}"
        )
    return forced


def resolve_mlp(mlp: str, net_arch: Sequence[int]) -> str:
    """The backend ``mlp`` (one of :data:`MLP_BACKENDS`) means for hidden sizes ``net_arch``.

    ``"auto"`` is ``"c"`` only where the extension is built, the hidden sizes are multiples of
    16 and the kernels' path (:func:`default_mlp_path`) is one of :data:`C_FASTER_THAN_TORCH`; else
    ``"torch"`` (and, without the extension, one line on stderr says so).

    Raises:
        ConfigError: an unknown name, or ``"c"`` where it cannot run (the extension is not
            built, or a hidden size is not a multiple of 16).
    """
    if mlp not in MLP_BACKENDS:
        raise ConfigError(f"mlp must be one of {', '.join(MLP_BACKENDS)}, got {mlp!r}")
    fits = all(h % 16 == 0 for h in net_arch)
    if mlp == "c" and (_mlp_fast is None or not fits):
        why = (
            "the extension controllers._mlp_fast is not built (pip install -e .)"
            if _mlp_fast is None
            else f"net_arch {tuple(net_arch)} has a hidden size that is not a multiple of 16"
        )
        raise ConfigError(f"mlp='c' cannot run: {why}")
    if mlp == "auto":
        if _mlp_fast is None:
            native.note_fallback("controllers._mlp_fast")
            return "torch"
        return "c" if fits and default_mlp_path() in C_FASTER_THAN_TORCH else "torch"
    return mlp


def _check_seed(s: Any) -> int:
    if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
        raise ConfigError(f"seeds must be non-negative integers, got {s!r}")
    return int(s)
