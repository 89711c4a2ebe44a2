"""CIS-enhanced PPO: a thin layer over stable-baselines3 PPO (paper Sec. 3.1, 5.2).

The CIS enters through the environment only (:mod:`plantsim.envs`: initial states, reward, state
reset); the algorithm is SB3's PPO unchanged, as the paper stresses. This module trains with the
paper's hyperparameters (the preset :class:`~controllers.ppo_config.PPOConfig`), saves and loads,
adapts the policy to the :class:`~controllers.base.Controller` protocol, and offers
:meth:`CISPPO.update` — one PPO update from a handful of ``(x, u, r, x̂')`` tuples, which is what
the Safety Supervisor's online retraining needs (paper Sec. 3.2) — so the same policy object is
trained offline and updated online.

Reward scale (a documented part of the preset). The paper's rewards are ``10,000 / -1,000``
(eq. 28). SB3 PPO fed those raw values learned nothing in 1,000 episodes (measured: a flat
training score, a near-constant policy T_c ≈ 300 K, 100% test failures; with normalization 16.9%;
a likely reason, not verified: returns of order 1e6 give a value loss of order 1e12, and the
global gradient-norm clip then shrinks the policy's share of the gradient to almost nothing), the
same run with return-based reward normalization learned. So the agent sees
``r / sqrt(Var[discounted return] + 1e-8)`` — the arithmetic of SB3's
``VecNormalize(norm_obs=False, norm_reward=True)`` (:mod:`controllers.reward_scale`, applied in
training by the leaner :class:`RewardNormalizer`); running statistics, saved with the agent as
JSON. The reward *definition* stays the paper's and the training curves report the unscaled
episode score. Observations are not normalized: the env already maps X onto ``[-1, 1]``, so the
policy is a fixed function of the state (no running statistics needed to act).
"""

from __future__ import annotations

import hashlib
import io
import operator
import os
import random
import struct
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from numpy.typing import ArrayLike, NDArray
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from controllers.ppo_config import PPOConfig
from controllers.reward_scale import ReturnScale
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.io import CorruptFileError, read_json, write_bytes_atomic, write_json_atomic
from plantsim.spec import PlantSpec, SpecError
from plantsim.transitions import scale_action, scale_state, unscale_action

__all__ = ["CISPPO", "PPOController", "RewardNormalizer", "SB3Agent", "unchecked_distributions"]


class RewardNormalizer(VecEnvWrapper):
    """SB3 ``VecNormalize(norm_obs=False, norm_reward=True)``, bit for bit, for one agent.

    Scales the env's rewards with a :class:`~controllers.reward_scale.ReturnScale` of one agent
    (the running variance of the discounted return, SB3's arithmetic in SB3's order; tested:
    identical trained weights), without VecNormalize's per-step deep copies of observations it
    does not normalize.
    """

    def __init__(self, venv: VecEnv, gamma: float) -> None:
        super().__init__(venv)
        self.gamma = gamma
        self.scale = ReturnScale(1, self.num_envs, gamma)
        """The running return statistics (row 0)."""

    def reset(self) -> Any:
        self.scale.returns = np.zeros((1, self.num_envs))
        return self.venv.reset()

    def step_wait(self) -> Any:
        obs, rewards, dones, infos = self.venv.step_wait()
        scaled = self.scale(np.asarray(rewards)[None], np.asarray(dones)[None])[0]
        return obs, scaled, dones, infos


class _EpisodeScores(BaseCallback):
    """Collects the unscaled score of every finished episode from ``info["episode"]``."""

    def __init__(self, sink: list[float], on_episodes: Callable[[int], None] | None) -> None:
        super().__init__()
        self.sink, self.on_episodes = sink, on_episodes

    def _on_step(self) -> bool:
        new = 0
        for info in self.locals["infos"]:
            ep = info.get("episode")
            if ep is not None:
                self.sink.append(float(ep["r"]))
                new += 1
        if new and self.on_episodes is not None:
            self.on_episodes(new)
        return True


class SB3Agent:
    """What the CIS agents on SB3's algorithms share (:class:`CISPPO`, and
    :class:`~controllers.offpolicy.CISOffPolicy` for SAC and TD3): the SB3 model built without an
    env, training in episodes on its own random streams, the reward scale, the parameter digest.

    A subclass sets ``model``, ``spec``, ``config`` (a :class:`PPOConfig`), ``_venv``,
    ``_own_scale``, ``_rng``, ``_episodes_done`` and ``episode_scores`` in its ``__init__``.
    """

    model: Any
    spec: PlantSpec
    config: PPOConfig
    episode_scores: list[float]

    def _setup_without_env(self) -> None:
        import gymnasium as gym

        m = self.model
        m.observation_space = gym.spaces.Box(-1.0, 1.0, (self.spec.n_x,), np.float32)
        m.action_space = gym.spaces.Box(-1.0, 1.0, (self.spec.n_u,), np.float32)
        m.n_envs = 1
        m._setup_model()

    # -- training -------------------------------------------------------------------------------
    @property
    def episodes_done(self) -> int:
        """Training episodes so far."""
        return self._episodes_done

    def train(self, episodes: int, on_episodes: Callable[[int], None] | None = None) -> list[float]:
        """Train ``episodes`` more episodes (a multiple of ``n_envs``); returns their scores.

        Consecutive calls continue one run exactly (no env reset, same random streams).

        Args:
            episodes: how many episodes to add.
            on_episodes: called with the number of newly finished episodes (progress display).
        """
        if self._venv is None:
            raise RuntimeError("this agent has no training environment (loaded for acting only)")
        if episodes < 0 or episodes % self.config.n_envs:
            raise ConfigError(
                f"episodes must be a non-negative multiple of n_envs = {self.config.n_envs}, "
                f"got {episodes}"
            )
        if episodes == 0:
            return []
        start = len(self.episode_scores)
        th.set_num_threads(1)
        outside = _capture_rng()
        _restore_rng(self._rng)
        try:
            with unchecked_distributions():
                self.model.learn(
                    total_timesteps=episodes * self.config.episode_steps,
                    callback=_EpisodeScores(self.episode_scores, on_episodes),
                    reset_num_timesteps=self._episodes_done == 0,
                )
        finally:
            self._rng = _capture_rng()
            _restore_rng(outside)
        self._episodes_done += episodes
        self._trained()
        return self.episode_scores[start:]

    # -- acting ---------------------------------------------------------------------------------
    def _trained(self) -> None:
        """Called after each :meth:`train` (a subclass drops what the update made stale)."""

    @property
    def return_scale(self) -> ReturnScale:
        """The reward-scale statistics (row 0): the training env's, or the agent's own without
        one (loaded, or exported by :class:`~controllers.batched.BatchedPPO`)."""
        if isinstance(self._venv, RewardNormalizer):
            return self._venv.scale
        return self._own_scale

    def parameters_digest(self) -> str:
        """A hash of the policy's parameters (to check that two runs are bit-identical)."""
        return state_digest(self.model.policy.state_dict())


def state_digest(state: Mapping[str, th.Tensor]) -> str:
    """SHA-256 of a ``state_dict``: every name and its tensor's bytes, in name order."""
    h = hashlib.sha256()
    for name, p in sorted(state.items()):
        h.update(name.encode())
        h.update(p.detach().cpu().numpy().tobytes())
    return h.hexdigest()


@contextmanager
def unchecked_distributions() -> Iterator[None]:
    """Turn off torch.distributions' argument checks while inside (restored after).

    The checks only raise on invalid parameters and never change a value; skipping them makes
    each policy forward pass cheaper, in rollouts and updates alike.
    """
    old = th.distributions.Distribution._validate_args
    th.distributions.Distribution.set_default_validate_args(False)
    try:
        yield
    finally:
        th.distributions.Distribution.set_default_validate_args(old)


# SB3 itself uses numpy's legacy global generator (minibatch shuffling), hence the noqa below.
def _capture_rng() -> tuple[Any, Any, Any]:
    return th.get_rng_state(), np.random.get_state(), random.getstate()  # noqa: NPY002


def _restore_rng(state: tuple[Any, Any, Any]) -> None:
    th.set_rng_state(state[0])
    np.random.set_state(state[1])  # noqa: NPY002
    random.setstate(state[2])


@contextmanager
def global_rng_kept() -> Iterator[None]:
    """Restore torch's, numpy's and Python's global generators on exit (SB3 reseeds them)."""
    state = _capture_rng()
    try:
        yield
    finally:
        _restore_rng(state)


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """Run the block with torch on one thread; the previous thread count is restored."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    try:
        yield
    finally:
        th.set_num_threads(before)


_VERSION = operator.attrgetter("_version")
"""A torch tensor's version counter (bumped by every in-place change)."""
_array, _dot, _add, _tanh = np.array, np.dot, np.add, np.tanh
_F64 = np.dtype(np.float64)


class CISPPO(SB3Agent):
    """An SB3 PPO agent on a CIS environment, trained in episodes.

    Args:
        venv: the training environments (``CISVecEnv`` or a ``DummyVecEnv`` of ``CISEnv``) with
            ``config.n_envs`` instances; None for an agent that only acts or updates online.
        spec: the plant spec (for scaling states and inputs).
        config: hyperparameters.

    Example (training in chunks is the same as training at once, for a constant learning rate):
        agent = CISPPO(CISVecEnv(cstr_batch(10), cis), CSTR_SPEC, PPOConfig(episodes=1000))
        agent.train(500); agent.train(500)   # == agent.train(1000)
    """

    def __init__(self, venv: VecEnv | None, spec: PlantSpec, config: PPOConfig | None = None):
        self.spec = spec
        self.config = cfg = config or PPOConfig()
        self.episode_scores: list[float] = []
        """Unscaled score of every training episode so far, in order."""
        self._venv: VecEnv | None = None
        if venv is not None:
            if venv.num_envs != cfg.n_envs:
                raise ConfigError(
                    f"the env has {venv.num_envs} instances but PPOConfig.n_envs = {cfg.n_envs}"
                )
            self._venv = RewardNormalizer(venv, cfg.gamma) if cfg.normalize_reward else venv
            venv.seed(cfg.seed)
        # SB3's initial weights depend on torch's thread count (orthogonal init): built on one
        # thread, as every training step runs, so an agent's seed alone decides its weights
        with one_torch_thread():
            self.model = self._build_ppo(venv, cfg)
            if venv is None:
                self._setup_without_env()
        self._own_scale = ReturnScale(1, 1, cfg.gamma)
        """Reward-scale statistics for online updates without a training env (see load)."""
        self._episodes_done = 0
        self._np_actor: _NumpyActor | None = None
        # SB3 draws from the global torch/numpy generators; each agent keeps its own streams, so
        # agents built or trained in any interleaving in one process give the same numbers.
        self._rng = _capture_rng()

    def _build_ppo(self, venv: VecEnv | None, cfg: PPOConfig) -> PPO:
        return PPO(
            "MlpPolicy",
            self._venv,  # type: ignore[arg-type]  # None is fine for an acting-only agent
            learning_rate=cfg.learning_rate,
            n_steps=cfg.episode_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_range,
            ent_coef=cfg.ent_coef,
            vf_coef=cfg.vf_coef,
            max_grad_norm=cfg.max_grad_norm,
            policy_kwargs={"net_arch": list(cfg.net_arch)},
            seed=cfg.seed,
            device="cpu",
            verbose=0,
            _init_setup_model=venv is not None,
        )

    # -- acting ---------------------------------------------------------------------------------
    def _trained(self) -> None:
        self._np_actor = None

    def act_batch(self, x: ArrayLike) -> NDArray[np.float64]:
        """Deterministic inputs ``u`` ``(n, n_u)`` for states ``x`` ``(n, n_x)``, physical units."""
        obs = scale_state(np.asarray(x, dtype=np.float64).reshape(-1, self.spec.n_x), self.spec.X)
        with th.no_grad():
            a = self.model.policy._predict(th.as_tensor(obs), deterministic=True).numpy()
        return unscale_action(a, self.spec.U)

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """Deterministic input ``u`` ``(n_u,)`` for one state ``x`` ``(n_x,)`` — the fast path.

        The policy mean evaluated in numpy (float64) from a snapshot of the actor's weights, taken
        again whenever one of the actor's torch parameters changed (:meth:`train`,
        :meth:`update`, :meth:`online_update`, a ``load_state_dict``: torch's version counters,
        see ``_NumpyActor``); it agrees with :meth:`act_batch` (torch, float32) to float32
        round-off (tested) at a fraction of the cost of a torch call for one state
        (``benchmarks/bench_supervisor.py``).

        Raises:
            SpecError: ``x`` is not of shape ``(n_x,)``.
        """
        actor = self._np_actor  # _actor() inlined (this is the supervisor's every step)
        if (
            actor is None
            or actor.policy is not self.model.policy
            or tuple(map(_VERSION, actor._params)) != actor._versions
        ):
            actor = self._actor()
        return actor.act(x)

    def sample(self, x: ArrayLike, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """``n`` inputs ``(n, n_u)`` drawn from the stochastic policy at one state ``x``.

        ``a ~ N(μ(x), diag(exp(log_std))²)`` with ``rng`` (not torch's generator, so a supervisor's
        draws are reproducible on their own), then mapped onto ``U`` as in training (clipped).
        """
        actor = self._actor()
        mu = actor.mean(scale_state(x, self.spec.X))
        a = mu + actor.std * rng.standard_normal((int(n), self.spec.n_u))
        return unscale_action(a, self.spec.U)

    def _actor(self) -> _NumpyActor:
        """The numpy actor, a new snapshot whenever the policy's parameters changed."""
        actor, policy = self._np_actor, self.model.policy
        if actor is None or actor.stale(policy):
            actor = self._np_actor = _NumpyActor(policy, self.spec)
        return actor

    def as_controller(self) -> PPOController:
        """This policy as a :class:`~controllers.base.Controller` (deterministic action)."""
        return PPOController(self)

    # -- online update (Safety Supervisor, paper Sec. 3.2) ----------------------------------------
    def reward_scale(self) -> float:
        """The factor the agent's rewards are multiplied by (1 without reward normalization)."""
        if not self.config.normalize_reward:
            return 1.0
        return self.return_scale.factor()

    def update(
        self,
        x: ArrayLike,
        u: ArrayLike,
        r: ArrayLike,
        x_next: ArrayLike,
        *,
        n_epochs: int | None = None,
    ) -> dict[str, float]:
        """One PPO update from ``k`` one-step tuples ``(x, u, r, x̂')`` (paper Sec. 3.2).

        Each tuple is its own one-step segment: its advantage is ``r + γ V(x_next) - V(x)`` (the
        reward scaled as in training), then SB3's PPO loss is applied for ``n_epochs`` passes —
        the unchanged PPO objective, as the paper stresses. Advantages are *not* normalized here:
        a handful of tuples, possibly all alike (the same ``x`` retried), would normalize to zero.

        Args:
            x: states ``(k, n_x)``.
            u: inputs ``(k, n_u)`` in physical units.
            r: unscaled rewards ``(k,)`` (paper eq. 28).
            x_next: the state each tuple continues from ``(k, n_x)``: ``x̂'``, or ``x`` itself
                when the paper's state reset applies (``x̂' ∉ R``), as in the training env.
            n_epochs: passes over the tuples (``config.n_epochs`` if None).

        Returns:
            SB3's training statistics of this update (losses, approx. KL).
        """
        spec = self.spec
        xa = np.asarray(x, dtype=np.float64).reshape(-1, spec.n_x)
        k = len(xa)
        obs = scale_state(xa, spec.X)
        act = scale_action(u, spec.U)
        rew = np.asarray(r, dtype=np.float64).reshape(k) * self.reward_scale()
        obs_next = scale_state(np.asarray(x_next, dtype=np.float64).reshape(k, spec.n_x), spec.X)
        m = self.model
        buf = RolloutBuffer(
            1,
            m.observation_space,
            m.action_space,
            device="cpu",
            gamma=m.gamma,
            gae_lambda=m.gae_lambda,
            n_envs=k,
        )
        with th.no_grad():
            values, log_prob, _ = m.policy.evaluate_actions(th.as_tensor(obs), th.as_tensor(act))
            last_values = m.policy.predict_values(th.as_tensor(obs_next))
        buf.add(obs, act, rew.astype(np.float32), np.ones(k, dtype=np.float32), values, log_prob)
        buf.compute_returns_and_advantage(last_values=last_values, dones=np.zeros(k))
        saved = (m.rollout_buffer, m.n_epochs, m.normalize_advantage)
        if getattr(m, "_logger", None) is None:
            m.set_logger(configure(None, []))
        outside = _capture_rng()
        _restore_rng(self._rng)
        try:
            m.rollout_buffer, m.n_epochs = buf, n_epochs or self.config.n_epochs
            m.normalize_advantage = False
            with unchecked_distributions():
                m.train()
        finally:
            m.rollout_buffer, m.n_epochs, m.normalize_advantage = saved
            self._rng = _capture_rng()
            _restore_rng(outside)
            self._np_actor = None
        return {k_: float(v) for k_, v in m.logger.name_to_value.items() if k_.startswith("train/")}

    def online_update(
        self,
        x: ArrayLike,
        u: ArrayLike,
        r: ArrayLike,
        x_next: ArrayLike,
        *,
        learning_rate: float,
        n_epochs: int,
        anchor_x: ArrayLike | None = None,
        anchor_u: ArrayLike | None = None,
        anchor_weight: float = 0.0,
    ) -> dict[str, float]:
        """One online update from ``k`` tuples ``(x, u, r, x̂')`` — the Safety Supervisor's
        retraining step (paper Sec. 3.2, Alg. 2), written on SB3's public policy API.

        The loss is SB3's PPO loss on one-step segments — clipped surrogate with
        ``A = r̃ + γ V(x_next) - V(x)`` (``r̃`` the reward scaled as in training), plus
        ``vf_coef`` times the value loss against ``r̃ + γ V(x_next)`` — and, when
        ``anchor_weight > 0``, an anchor term beyond the paper:
        ``anchor_weight · mean ‖μ(x_a) - a_a‖²`` over anchor states ``x_a`` with their
        known-safe actions ``a_a`` (in ``[-1, 1]`` action units). The anchor is what keeps an update
        at one state from moving the policy everywhere else: the network is global, and plain PPO
        updates at single states were measured to make the agent worse overall.

        Advantages are normalized over the ``k`` tuples when they differ (safe and unsafe samples
        at one state then get advantages of opposite sign); when all are alike (every sample
        unsafe) the raw advantage is used, which lowers the probability of all of them.

        Each call builds its own Adam optimizer (SB3's settings, ``eps = 1e-5``): no optimizer state
        carries from one online update to the next, so a saved agent continues exactly.

        Args:
            x, u, r, x_next: the tuples, as in :meth:`update` (physical units, unscaled rewards).
            learning_rate: Adam step size of this update.
            n_epochs: full-batch gradient steps.
            anchor_x: anchor states ``(m, n_x)``; anchor_u: their safe inputs ``(m, n_u)``.
            anchor_weight: weight of the anchor term (0: the plain PPO loss).

        Returns:
            ``policy_loss``, ``value_loss``, ``anchor_loss``, ``approx_kl`` of the last epoch and
            ``rolled_back`` (1.0 when the update made a parameter non-finite and was undone).
        """
        spec, m = self.spec, self.model
        xa = np.asarray(x, dtype=np.float64).reshape(-1, spec.n_x)
        k = len(xa)
        obs = th.as_tensor(scale_state(xa, spec.X))
        act = th.as_tensor(scale_action(u, spec.U))
        # scaled and clipped as RewardNormalizer does in training
        scaled = np.asarray(r, dtype=np.float64).reshape(k) * self.reward_scale()
        clip_r = ReturnScale.clip_reward
        rew = th.as_tensor(np.clip(scaled, -clip_r, clip_r).astype(np.float32))
        obs_next = th.as_tensor(
            scale_state(np.asarray(x_next, dtype=np.float64).reshape(k, spec.n_x), spec.X)
        )
        policy = m.policy
        gamma, clip = float(m.gamma), float(self.config.clip_range)
        use_anchor = anchor_weight > 0 and anchor_x is not None and len(anchor_x) > 0
        if use_anchor:
            ax = th.as_tensor(scale_state(np.asarray(anchor_x, np.float64), spec.X))
            au = th.as_tensor(scale_action(anchor_u, spec.U))
        th.set_num_threads(1)
        with unchecked_distributions():
            with th.no_grad():
                v_old, logp_old, _ = policy.evaluate_actions(obs, act)
                target = rew + gamma * policy.predict_values(obs_next).flatten()
                adv = target - v_old.flatten()
                if k > 1 and float(adv.std()) > 1e-8:
                    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
            opt = th.optim.Adam(policy.parameters(), lr=float(learning_rate), eps=1e-5)
            stats: dict[str, float] = {"rolled_back": 0.0}
            before = {n: p.detach().clone() for n, p in policy.state_dict().items()}
            for _ in range(int(n_epochs)):
                values, logp, _ = policy.evaluate_actions(obs, act)
                ratio = th.exp(logp - logp_old)
                pg = -th.min(adv * ratio, adv * th.clamp(ratio, 1 - clip, 1 + clip)).mean()
                vloss = th.nn.functional.mse_loss(target, values.flatten())
                loss = pg + self.config.vf_coef * vloss
                aloss = th.zeros(())
                if use_anchor:
                    mu = policy.get_distribution(ax).distribution.mean
                    aloss = ((mu - au) ** 2).sum(dim=1).mean()
                    loss = loss + anchor_weight * aloss
                opt.zero_grad()
                loss.backward()
                th.nn.utils.clip_grad_norm_(policy.parameters(), self.config.max_grad_norm)
                opt.step()
                with th.no_grad():
                    lr_ = logp - logp_old
                    stats = {
                        "policy_loss": float(pg),
                        "value_loss": float(vloss),
                        "anchor_loss": float(aloss),
                        "approx_kl": float(((th.exp(lr_) - 1) - lr_).mean()),
                        "rolled_back": 0.0,
                    }
            if not all(bool(th.isfinite(p).all()) for p in policy.parameters()):
                # a diverged update is undone, never kept: the policy stays what it was
                policy.load_state_dict(before)
                stats["rolled_back"] = 1.0
        self._np_actor = None
        return stats

    # -- persistence ------------------------------------------------------------------------------
    def save(self, folder: str | os.PathLike[str]) -> Path:
        """Write ``policy.zip`` (SB3) and ``agent.json`` (config, spec, reward statistics).

        Both atomically; ``agent.json`` is written last, so its presence marks a complete save.
        The zip is built in memory and each file is written through its own unique temp file,
        so concurrent saves to one folder (threads or processes) cannot trip over each other.
        """
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        self.model.save(buf, exclude=["env", "_vec_normalize_env"])
        write_bytes_atomic(out / "policy.zip", buf.getvalue())
        write_json_atomic(
            out / "agent.json",
            {
                "config": to_dict(self.config),
                "spec": self.spec.to_dict(),
                "episodes_done": self._episodes_done,
                "reward_rms": self.return_scale.stats(),
            },
        )
        return out

    @classmethod
    def load(cls, folder: str | os.PathLike[str], spec: PlantSpec) -> CISPPO:
        """An agent saved by :meth:`save`, ready to act and to :meth:`update` (no training env).

        Raises:
            CorruptFileError: ``agent.json`` or ``policy.zip`` is missing, truncated or corrupt.
            ConfigError: the agent was trained for a different plant.
        """
        src = Path(folder)
        try:
            meta = read_json(src / "agent.json")
        except FileNotFoundError as e:
            raise CorruptFileError(f"{src} holds no complete saved agent (agent.json)") from e
        if meta.get("spec", {}).get("name") != spec.name:
            raise ConfigError(
                f"the agent in {src} was trained for plant {meta.get('spec', {}).get('name')!r}, "
                f"not {spec.name!r}"
            )
        agent = cls(None, spec, from_dict(PPOConfig, meta["config"]))
        try:
            agent.model.set_parameters(str(src / "policy.zip"), exact_match=True, device="cpu")
        except Exception as e:  # zip/torch errors: the file is not a complete policy
            raise CorruptFileError(f"{src / 'policy.zip'} cannot be read: {e}") from e
        rms = meta["reward_rms"]
        agent._own_scale.set_stats(0, rms["mean"], rms["var"], rms["count"])
        agent._episodes_done = int(meta["episodes_done"])
        return agent


class _NumpyActor:
    """The deterministic policy ``μ(o)`` of an SB3 ``MlpPolicy`` (tanh MLP, then ``action_net``)
    evaluated with numpy from a snapshot of its weights, and the state-independent std.

    The snapshot knows the torch parameters it was taken from and their version counters (torch
    bumps a tensor's counter on every in-place change: optimizer steps, ``load_state_dict``,
    ``copy_``, ``add_`` under ``no_grad``); :meth:`stale` says when any of them changed, so the
    agent takes a new one before acting (writes through ``param.data`` bypass the counter, as
    they bypass autograd, and are not seen).
    """

    def __init__(self, policy: Any, spec: PlantSpec) -> None:
        layers = [mod for mod in policy.mlp_extractor.policy_net if isinstance(mod, th.nn.Linear)]
        acts = [mod for mod in policy.mlp_extractor.policy_net if not isinstance(mod, th.nn.Linear)]
        if not all(isinstance(a, th.nn.Tanh) for a in acts) or len(acts) != len(layers):
            raise TypeError("the fast actor expects a tanh MLP policy (SB3 MlpPolicy default)")
        layers.append(policy.action_net)
        self.policy = policy
        self._params = tuple(
            [t for lay in layers for t in (lay.weight, lay.bias)] + [policy.log_std]
        )
        self._versions = tuple(map(_VERSION, self._params))
        self._W = [lay.weight.detach().numpy().astype(np.float64).T.copy() for lay in layers]
        self._b = [lay.bias.detach().numpy().astype(np.float64).copy() for lay in layers]
        self.std = np.exp(policy.log_std.detach().numpy().astype(np.float64))
        # one-state fast path: o = 2 (x - lo) / width - 1 and u = lo + (clip(a) + 1) / 2 width
        X, U = spec.X, spec.U
        self._o_scale, self._o_shift = 2.0 / X.width, -2.0 * X.lo / X.width - 1.0
        self._u_lo, self._u_half = U.lo, 0.5 * U.width
        self._n_x = spec.n_x
        self._x_shape = (spec.n_x,)
        # the same constants as Python floats, and the layers as (W, b) pairs: see act
        self._scale_shift = tuple(zip(self._o_scale.tolist(), self._o_shift.tolist(), strict=True))
        self._f32 = struct.Struct(f"{spec.n_x}f")
        self._hidden = tuple(zip(self._W[:-1], self._b[:-1], strict=True))
        self._W_out = self._W[-1]
        self._out = tuple(
            zip(self._b[-1].tolist(), self._u_lo.tolist(), self._u_half.tolist(), strict=True)
        )

    def stale(self, policy: Any) -> bool:
        """True when ``policy`` is not the snapshot's or one of its actor parameters changed."""
        return policy is not self.policy or tuple(map(_VERSION, self._params)) != self._versions

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """The deterministic input (physical units) at one state ``x`` ``(n_x,)``.

        The arithmetic is that of :meth:`act_reference`, operation for operation, so the bits are
        the same (tested on many states): the elementwise steps on a handful of numbers are made
        on Python floats (IEEE doubles, rounded as numpy rounds), the observation is rounded to
        float32 by ``struct`` (C's cast, as numpy's), the layers are numpy's ``dot`` (the BLAS
        matrix-vector product ``@`` calls) with the bias and tanh written in place.
        """
        h = x if type(x) is np.ndarray and x.dtype is _F64 else np.asarray(x, dtype=np.float64)
        if h.shape != self._x_shape:
            raise SpecError(f"a state of shape ({self._n_x},) is expected, got {h.shape}")
        # the observation is float32 in SB3; rounding it the same way keeps act == act_batch
        o = [v * s + c for v, (s, c) in zip(h.tolist(), self._scale_shift, strict=True)]
        f32 = self._f32
        try:
            h = _array(f32.unpack(f32.pack(*o)))
        except OverflowError:  # beyond float32's range: numpy's cast gives inf, as SB3's does
            h = _array(o).astype(np.float32).astype(np.float64)
        for W, b in self._hidden:
            h = _dot(h, W)
            _add(h, b, out=h)
            _tanh(h, out=h)
        return _array(
            [
                lo + (min(max(v + b, -1.0), 1.0) + 1.0) * half
                for v, (b, lo, half) in zip(_dot(h, self._W_out).tolist(), self._out, strict=True)
            ]
        )

    def act_reference(self, x: ArrayLike) -> NDArray[np.float64]:
        """:meth:`act` written plainly in numpy arrays: the reference the fast path is tested
        against (bit for bit)."""
        h = np.asarray(x, dtype=np.float64)
        if h.shape != self._x_shape:
            raise SpecError(f"a state of shape ({self._n_x},) is expected, got {h.shape}")
        h = (h * self._o_scale + self._o_shift).astype(np.float32).astype(np.float64)
        last = len(self._W) - 1
        for i in range(len(self._W)):
            h = h @ self._W[i] + self._b[i]
            if i < last:
                h = np.tanh(h)
        a = np.minimum(np.maximum(h, -1.0), 1.0)
        return self._u_lo + (a + 1.0) * self._u_half

    def mean(self, obs: ArrayLike) -> NDArray[np.float64]:
        h = np.asarray(obs, dtype=np.float64).reshape(-1, self._W[0].shape[0])
        last = len(self._W) - 1
        for i, (W, b) in enumerate(zip(self._W, self._b, strict=True)):
            h = h @ W + b
            if i < last:
                h = np.tanh(h)
        return h


class PPOController:
    """A trained :class:`CISPPO` policy as a ``Controller``: ``act(x) -> u`` (deterministic)."""

    def __init__(self, agent: CISPPO) -> None:
        self.agent = agent

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """Input ``u`` ``(n_u,)`` in ``U`` for state ``x`` ``(n_x,)``."""
        return self.agent.act(x)
