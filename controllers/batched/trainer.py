"""The batched trainer :class:`BatchedPPO`: ``S`` seeds of SB3's PPO trained at once, one
rollout and one update for all, and each trained agent exported as an ordinary ``CISPPO``.

:class:`BatchedPPO` trains ``S`` independent PPO agents — one per seed, each with its own
weights, Adam state, reward scale, minibatch order, exploration noise and env instances — as one
set of stacked tensors (:class:`~controllers.batched.mlp.StackedMLP`), in the rollout (one
forward pass per step for all ``S · n_envs`` environments) and in the update (one forward, one
backward and one Adam step per minibatch for all agents). Nothing couples the agents (see
:mod:`controllers.batched.optim`), so agent ``j`` trained with others equals agent ``j`` trained
alone (tested, bit for bit).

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
* **reward scale** (:class:`~controllers.reward_scale.ReturnScale`, the arithmetic of
  :class:`controllers.ppo.RewardNormalizer` and SB3 ``VecNormalize(norm_obs=False)``):
  ``R ← γR + r``, running variance of ``R`` (parallel update),
  ``r̃ = clip(r / √(Var R + 1e-8), ±10)``, ``R ← 0`` at episode ends;
* **truncation**: a time-limit end bootstraps, ``r̃ ← r̃ + γ V(o_terminal)`` (SB3 issue #633); a
  termination does not;
* **GAE** (Schulman et al. 2016, eq. 16; SB3 ``RolloutBuffer.compute_returns_and_advantage``):
  ``δ_t = r̃_t + γ V(o_{t+1}) (1 - d_{t+1}) - V(o_t)``, ``Â_t = δ_t + γλ (1 - d_{t+1}) Â_{t+1}``,
  return target ``R̂_t = Â_t + V(o_t)`` (see :func:`~controllers.batched.buffer.compute_gae`);
* **update** (SB3 ``PPO.train``): ``n_epochs`` passes, each over a fresh
  ``np.random.permutation`` of the ``n_steps · n_envs`` samples cut into minibatches of
  ``batch_size``; per minibatch, advantages normalized ``(Â - mean) / (std + 1e-8)`` (unbiased
  std; skipped for a minibatch of one), ratio ``ρ = exp(log π_θ - log π_old)``, loss (Schulman et
  al. 2017, eqs. 7 and 9, as SB3 writes it)
  ``L = -mean(min(ρÂ, clip(ρ, 1 - ε, 1 + ε) Â)) + c_ent · (-mean(H[π_θ])) + c_vf · mean((R̂ -
  V_θ)²)``; the agent's gradient scaled by ``min(1, max_grad_norm / (‖g‖₂ + 1e-6))`` with ``‖g‖₂``
  over all its parameters (``torch.nn.utils.clip_grad_norm_``); then one Adam step (torch
  ``Adam``, betas (0.9, 0.999), eps 1e-5 as SB3 sets it, constant learning rate). The loss
  gradient w.r.t. the network outputs is written out
  (:func:`~controllers.batched.optim.ppo_loss_grads`, tested against autograd of SB3's loss) and
  Adam runs on one flat tensor (:class:`~controllers.batched.optim.FlatAdam`, torch's arithmetic).

Agreement with SB3 is to float32 rounding, not bit for bit: ``tanh`` is the C kernels' rational
approximation (within 2.8e-7; with ``mlp="torch"`` numpy's SIMD kernel, within 1 ulp of
torch's), the products are batched and the loss gradient is summed in another order. Tested:
one update from the same weights, data and minibatch order gives SB3's weights to <= 1e-5,
and training from the same seed tracks ``CISPPO`` (same episode scores, weights within 1e-6
after four updates).

Every trained agent exports as an ordinary :class:`~controllers.ppo.CISPPO` (:meth:`agent`:
SB3 policy with these weights and Adam state, reward statistics, episode count), so it saves as
an SB3 PPO zip that loads with ``stable_baselines3.PPO.load`` and with ``CISPPO.load``, and
everything downstream (evaluation, supervisor, online updates) takes it as any ``CISPPO``.
"""

from __future__ import annotations

import random
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
import torch as th
from numpy.typing import ArrayLike, NDArray
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecNormalize

from controllers.batched.buffer import Rollout, compute_gae
from controllers.batched.mlp import StackedMLP, resolve_mlp, resolve_mlp_path
from controllers.batched.optim import LOG_SQRT_2PI, FlatAdam, clip_grad_norms, ppo_loss_grads
from controllers.batched.snapshot import restore_snapshot, take_snapshot
from controllers.batched.vec_env import base_env
from controllers.ppo import (
    CISPPO,
    RewardNormalizer,
    global_rng_kept,
    one_torch_thread,
    state_digest,
)
from controllers.ppo_config import PPOConfig
from controllers.reward_scale import ReturnScale
from plantsim.errors import ConfigError
from plantsim.spec import PlantSpec
from plantsim.transitions import scale_state, unscale_action

__all__ = ["BatchedPPO"]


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
        mlp: the networks' backend, one of :data:`~controllers.batched.mlp.MLP_BACKENDS` (see
            :func:`~controllers.batched.mlp.resolve_mlp`).
        mlp_path: with the C kernels, their instruction-set path (one of those the CPU runs);
            ``None``: :func:`~controllers.batched.mlp.default_mlp_path`.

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
        """The networks' backend in use, ``"c"`` or ``"torch"`` (see
        :data:`~controllers.batched.mlp.MLP_BACKENDS`)."""
        self.mlp_path = resolve_mlp_path(self.mlp, mlp_path)
        """The C kernels' instruction-set path with ``mlp="c"`` (``mlp_path``, else
        :func:`~controllers.batched.mlp.default_mlp_path`), else ``None``."""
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
        self._scales = ReturnScale(S, n, config.gamma)
        self._rollout = Rollout.empty(config.episode_steps, S, n, spec.n_x, spec.n_u)
        self._init_from_sb3()

    # -- set-up: SB3's initial weights and random streams, per seed --------------------------------
    def _init_from_sb3(self) -> None:
        S, hidden = len(self.seeds), list(self.config.net_arch)
        states, self._gens, self._perm_rngs = [], [], []
        # SB3's orthogonal initialization (a QR factorization) rounds differently on several
        # torch threads; built on one, as the sweep workers build and every trainer trains, the
        # first trainer of a process equals the later ones bit for bit
        with global_rng_kept(), one_torch_thread():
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
        self._net = StackedMLP(S, self.spec.n_x, hidden, self.spec.n_u, self.mlp, self.mlp_path)
        for j, sd in enumerate(states):
            self.set_policy_state(j, sd)
        # torch's Adam as SB3 builds it (eps 1e-5); elementwise, so one flat tensor = S optimizers
        self._opt = FlatAdam(self._net.flat, self._net.flat_grad, self.config.learning_rate)

    def _layout(self, j: int) -> Iterator[tuple[str, int, tuple[Any, ...]]]:
        """(SB3 parameter name, position ``i`` in :meth:`StackedMLP.split`, index of agent ``j``).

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
        a :class:`~plantsim.envs.CISVecEnv` or a :class:`~controllers.batched.ConcatVecEnv` of
        them, every instance at the start of an episode (the case after every rollout when
        episodes last ``n_steps`` steps and do not terminate early, as in all the studies).

        The snapshot is a tree of dicts, lists, strings, numbers, booleans, None and numpy arrays
        of numbers or booleans only (torch tensors and random states as arrays), so it can be
        stored as JSON plus arrays (:func:`plantsim.sweep.save_task_state`): nothing in it needs
        pickle to be read back.

        Raises:
            ConfigError: the env is of another type, or an episode is under way.
        """
        return take_snapshot(self)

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
        restore_snapshot(self, snap)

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
        base = base_env(self.venv)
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
                log_density = -((actions - mean) ** 2) / (2 * std**2) - std.log() - LOG_SQRT_2PI
                log_prob = log_density.sum(-1)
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
                g_mean, g_values, g_log_std = ppo_loss_grads(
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
                clip_grad_norms(net.grads(), S, cfg.max_grad_norm)
                self._opt.step()
            self._n_updates += 1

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
        with global_rng_kept():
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
        out._own_scale.set_stats(0, **self._scales.stats(j))
        out._episodes_done = self._episodes_done
        out.episode_scores = list(self.episode_scores[j])
        out._rng = (self._gens[j].get_state(), self._perm_rngs[j].get_state(), random.getstate())
        out.model.num_timesteps = self._episodes_done * self.config.episode_steps
        out.model._n_updates = self._n_updates
        return out

    def parameters_digest(self, j: int) -> str:
        """SHA-256 of agent ``j``'s weights; equals :meth:`CISPPO.parameters_digest` of
        :meth:`agent` ``(j)``."""
        return state_digest(self.policy_state(j))


def _check_seed(s: Any) -> int:
    if isinstance(s, bool) or not isinstance(s, int | np.integer) or s < 0:
        raise ConfigError(f"seeds must be non-negative integers, got {s!r}")
    return int(s)
