"""Many seeds of SB3's PPO trained at once in one process: one batched network, one update.

:class:`BatchedPPO` (:mod:`controllers.batched.trainer`) trains ``S`` independent agents, each
equal to itself trained alone, on one ``VecEnv`` of ``S · n_envs`` instances (several envs side
by side: :class:`ConcatVecEnv`, :mod:`controllers.batched.vec_env`); the rollout storage and GAE
are in :mod:`controllers.batched.buffer`, the stacked networks (C kernels or torch, ``mlp=``) in
:mod:`controllers.batched.mlp`, the loss gradient, gradient clip and Adam in
:mod:`controllers.batched.optim`, the resumable snapshot in :mod:`controllers.batched.snapshot`.

Example (not run as a doctest; ``S`` is the CIS polytope):
    trainer = BatchedPPO(CISVecEnv(cstr_batch(3 * 10), S), CSTR_SPEC, PPOConfig(), [0, 1, 2])
    trainer.train(1000)                  # every agent: 1,000 episodes
    trainer.agent(1).save("run-02")      # policy.zip + agent.json, as CISPPO.save
"""

from controllers.batched.buffer import Rollout, compute_gae
from controllers.batched.mlp import (
    C_FASTER_THAN_TORCH,
    MLP_BACKENDS,
    MLP_PATH_ENV,
    default_mlp_path,
    resolve_mlp,
)
from controllers.batched.trainer import BatchedPPO
from controllers.batched.vec_env import ConcatVecEnv

__all__ = [
    "C_FASTER_THAN_TORCH",
    "MLP_BACKENDS",
    "MLP_PATH_ENV",
    "BatchedPPO",
    "ConcatVecEnv",
    "Rollout",
    "compute_gae",
    "default_mlp_path",
    "resolve_mlp",
]
