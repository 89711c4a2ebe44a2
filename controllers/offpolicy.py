"""CIS-enhanced SAC and TD3: stable-baselines3's off-policy algorithms on the CIS environment.

The CIS enters through the environment only (:mod:`plantsim.envs`: initial states in ``R``,
reward on ``R``, state reset on ``R``), so SB3's ``SAC`` and ``TD3`` train on the same
:class:`~plantsim.envs.CISVecEnv` as :class:`~controllers.ppo.CISPPO`, unchanged. What is shared
with the PPO agent: the hyperparameters both kinds of algorithm have, from the same
:class:`~controllers.ppo_config.PPOConfig` (``episodes``, ``episode_steps``, ``n_envs``,
``learning_rate``, ``gamma``, ``batch_size``, ``net_arch``, ``seed``, ``normalize_reward``; the
PPO-only ones are not used, SB3's defaults for the off-policy-only ones: replay buffer, ``tau``,
one gradient step per environment step after ``learning_starts``), the reward normalization
(:class:`~controllers.ppo.RewardNormalizer`, the one reward scale), the agent's own random streams
and one torch thread, the unscaled episode scores, and the saved form: ``policy.zip`` holds the
parameters only (read back with SB3's ``set_parameters`` into a freshly built model: nothing
pickled is loaded) and ``agent.json`` the settings, the algorithm and the reward statistics.

An off-policy agent acts (``act``, ``act_batch``: the deterministic action) and is not updated
online (it has no ``online_update``): under the Safety Supervisor it runs with retraining off
(:func:`controllers.proposers.learns`).
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
from numpy.typing import ArrayLike, NDArray
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.vec_env import VecEnv

from controllers.ppo import (
    RewardNormalizer,
    SB3Agent,
    _capture_rng,
    one_torch_thread,
)
from controllers.ppo_config import PPOConfig
from controllers.reward_scale import ReturnScale
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.io import CorruptFileError, read_json, write_bytes_atomic, write_json_atomic
from plantsim.spec import PlantSpec, SpecError
from plantsim.transitions import scale_state, unscale_action

__all__ = ["OFF_POLICY", "CISOffPolicy"]

OFF_POLICY: dict[str, Any] = {"sac": SAC, "td3": TD3}
"""The off-policy algorithms by name: SB3's classes."""


class CISOffPolicy(SB3Agent):
    """An SB3 SAC or TD3 agent on a CIS environment, trained in episodes.

    Args:
        algo: ``"sac"`` or ``"td3"`` (:data:`OFF_POLICY`).
        venv: the training environments (``config.n_envs`` instances); None for an agent that
            only acts.
        spec: the plant spec (for scaling states and inputs).
        config: the hyperparameters shared with PPO (module docstring).
    """

    def __init__(
        self, algo: str, venv: VecEnv | None, spec: PlantSpec, config: PPOConfig | None = None
    ) -> None:
        if algo not in OFF_POLICY:
            raise ConfigError(
                f"algo {algo!r} is not an off-policy algorithm; choose one of: "
                f"{', '.join(OFF_POLICY)}"
            )
        self.algo, self.spec = algo, spec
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
        with one_torch_thread():  # the initial weights depend on the thread count
            self.model = self._build(venv is not None)
            if venv is None:
                self._setup_without_env()
        self._own_scale = ReturnScale(1, 1, cfg.gamma)
        self._episodes_done = 0
        self._rng = _capture_rng()  # the agent's own streams (as CISPPO keeps them)

    def _build(self, with_env: bool) -> Any:
        cfg = self.config
        # SAC's "auto" target entropy, -dim(U), given as a number: it is read from the env else
        extra = {"target_entropy": -float(self.spec.n_u)} if self.algo == "sac" else {}
        return OFF_POLICY[self.algo](
            "MlpPolicy",
            self._venv,  # type: ignore[arg-type]  # None for an acting-only agent
            learning_rate=cfg.learning_rate,
            batch_size=cfg.batch_size,
            gamma=cfg.gamma,
            buffer_size=1_000_000 if with_env else 1,  # an acting-only agent stores nothing
            policy_kwargs={"net_arch": list(cfg.net_arch)},
            seed=cfg.seed,
            device="cpu",
            verbose=0,
            _init_setup_model=with_env,
            **extra,
        )

    def act_batch(self, x: ArrayLike) -> NDArray[np.float64]:
        """Deterministic inputs ``u`` ``(n, n_u)`` for states ``x`` ``(n, n_x)``, physical units."""
        obs = scale_state(np.asarray(x, dtype=np.float64).reshape(-1, self.spec.n_x), self.spec.X)
        with th.no_grad():
            a = self.model.policy._predict(th.as_tensor(obs), deterministic=True).numpy()
        return unscale_action(np.clip(a, -1.0, 1.0), self.spec.U)

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """Deterministic input ``u`` ``(n_u,)`` for one state ``x`` ``(n_x,)``.

        Raises:
            SpecError: ``x`` is not of shape ``(n_x,)``.
        """
        xa = np.asarray(x, dtype=np.float64)
        if xa.shape != (self.spec.n_x,):
            raise SpecError(f"a state of shape ({self.spec.n_x},) is expected, got {xa.shape}")
        return self.act_batch(xa[None])[0]

    # -- persistence ------------------------------------------------------------------------------
    def save(self, folder: str | os.PathLike[str]) -> Path:
        """Write ``policy.zip`` (SB3, without env and replay buffer) and ``agent.json`` (algo,
        config, spec, reward statistics), atomically, ``agent.json`` last."""
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        buf = io.BytesIO()
        self.model.save(buf, exclude=["env", "_vec_normalize_env", "replay_buffer"])
        write_bytes_atomic(out / "policy.zip", buf.getvalue())
        write_json_atomic(
            out / "agent.json",
            {
                "algo": self.algo,
                "config": to_dict(self.config),
                "spec": self.spec.to_dict(),
                "episodes_done": self._episodes_done,
                "reward_rms": self.return_scale.stats(),
            },
        )
        return out

    @classmethod
    def load(cls, folder: str | os.PathLike[str], spec: PlantSpec) -> CISOffPolicy:
        """An agent saved by :meth:`save`, ready to act (no training env).

        Raises:
            CorruptFileError: ``agent.json`` or ``policy.zip`` is missing, truncated or corrupt.
            ConfigError: the agent was trained for a different plant or is not SAC or TD3.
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
        agent = cls(meta.get("algo", ""), None, spec, from_dict(PPOConfig, meta["config"]))
        try:
            agent.model.set_parameters(str(src / "policy.zip"), exact_match=True, device="cpu")
        except Exception as e:  # zip/torch errors: the file is not a complete policy
            raise CorruptFileError(f"{src / 'policy.zip'} cannot be read: {e}") from e
        rms = meta["reward_rms"]
        agent._own_scale.set_stats(0, rms["mean"], rms["var"], rms["count"])
        agent._episodes_done = int(meta["episodes_done"])
        return agent
