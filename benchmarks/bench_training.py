"""Whole-training-loop speed: our fast path vs a naive baseline, same PPO and gradient work.

Both train SB3 PPO with the paper's hyperparameters (:class:`controllers.ppo.PPOConfig`: 10
episodes of 200 steps per update, lr 1e-4, γ 0.99, minibatch 500, 10 epochs, reward
normalization) on the with-CIS CSTR task, on one core (torch threads = 1):

* **ours**: :class:`plantsim.envs.CISVecEnv` over :func:`plantsim.fmu_plant.cstr_batch` (all
  instances stepped in one call through pre-bound FMI functions);
* **naive**: a plain gymnasium env per instance that steps the FMU through FMPy's list-based
  ``setReal`` / ``doStep`` / ``getReal`` (and resets with FMPy's ``reset`` + ``setReal`` +
  initialization calls), in SB3's ``DummyVecEnv`` with ``VecMonitor``.

Reports env-steps/s of the whole loop, the split rollout (collecting 2,000 steps) vs update
(PPO's gradient epochs), the ratio, and the projected time of one paper-scale run (2,000,000
steps). It asserts nothing about time.

    PYTHONPATH=. python benchmarks/bench_training.py [--episodes 400] [--set-file FILE]

The safe set is ``--set-file``, else ``results/sets/cis.json`` if it exists, else a stand-in band
polytope (the speed depends on the set only through how often the state is reset).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch as th
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

from controllers.ppo import CISPPO, unchecked_distributions
from controllers.ppo_config import PPOConfig
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.env_config import EnvConfig
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import cstr_batch, cstr_fmu_path, cstr_parameters
from plantsim.sets import Polytope
from plantsim.transitions import SafeSet, scale_state, unscale_action


class NaiveFMUEnv(gym.Env):
    """The with-CIS task on one FMU stepped through FMPy's plain list-based calls."""

    def __init__(self, fmu_dir: str, md: Any, S: SafeSet, cfg: EnvConfig) -> None:
        self.S, self.cfg = S, cfg
        vr = {v.name: v.valueReference for v in md.modelVariables}
        self.vr_x = [vr[n] for n in CSTR_SPEC.state_names]
        self.vr_in = [vr[n] for n in CSTR_SPEC.input_names + CSTR_SPEC.disturbance_names]
        params = cstr_parameters(CSTRParameters())
        self.vr_p, self.val_p = [vr[n] for n in params], list(params.values())
        p = CSTRParameters()
        self.nominal = [p.cAf, p.Tf]
        self.fmu = FMU2Slave(
            guid=md.guid,
            unzipDirectory=fmu_dir,
            modelIdentifier=md.coSimulation.modelIdentifier,
            instanceName="naive",
        )
        self.fmu.instantiate()
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.x = np.zeros(2)
        self.k = 0

    def _set_state(self, x: np.ndarray) -> None:
        f = self.fmu
        f.reset()
        f.setReal(self.vr_p, self.val_p)
        f.setReal(self.vr_x, [float(x[0]), float(x[1])])
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        self.t = 0.0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.x = self.S.sample(self.np_random, 1)[0]
        self._set_state(self.x)
        self.k = 0
        return scale_state(self.x, CSTR_SPEC.X), {}

    def step(self, action):
        u = float(unscale_action(action, CSTR_SPEC.U)[0, 0])
        self.fmu.setReal(self.vr_in, [u, *self.nominal])
        self.fmu.doStep(currentCommunicationPoint=self.t, communicationStepSize=CSTR_SPEC.dt)
        self.t += CSTR_SPEC.dt
        x_pred = np.array(self.fmu.getReal(self.vr_x))
        inside = bool(self.S.contains(x_pred))
        r = self.cfg.r1 if inside else self.cfg.r2
        if inside:
            self.x = x_pred
        else:  # state reset, paper Sec. 3.1
            self._set_state(self.x)
        self.k += 1
        trunc = self.k >= self.cfg.episode_steps
        return scale_state(self.x, CSTR_SPEC.X), r, False, trunc, {}


class _Split(BaseCallback):
    """Wall time spent collecting rollouts (the rest of ``learn`` is the update)."""

    def __init__(self) -> None:
        super().__init__()
        self.rollout = 0.0
        self._t = 0.0

    def _on_rollout_start(self) -> None:
        self._t = time.perf_counter()

    def _on_rollout_end(self) -> None:
        self.rollout += time.perf_counter() - self._t

    def _on_step(self) -> bool:
        return True


def _time(agent: CISPPO, episodes: int, first: bool) -> dict[str, float]:
    split = _Split()
    m = agent.model
    t0 = time.perf_counter()
    with unchecked_distributions():  # as CISPPO.train does, for both variants
        m.learn(
            total_timesteps=episodes * agent.config.episode_steps,
            callback=split,
            reset_num_timesteps=first,
        )
    total = time.perf_counter() - t0
    return {"seconds": total, "rollout_s": split.rollout, "update_s": total - split.rollout}


def _interleaved(
    agents: dict[str, CISPPO], episodes: int, rounds: int
) -> dict[str, dict[str, float]]:
    """Train each agent ``episodes`` in ``rounds`` alternating chunks; sum the times.

    Alternating keeps a change of machine load (shared cores) from favouring one variant.
    """
    chunk = max(agents["ours"].config.n_envs, episodes // rounds)
    chunk -= chunk % agents["ours"].config.n_envs
    out = {name: {"seconds": 0.0, "rollout_s": 0.0, "update_s": 0.0} for name in agents}
    done = 0
    while done < episodes:
        for name, agent in agents.items():
            r = _time(agent, chunk, first=done == 0)
            for k, v in r.items():
                out[name][k] += v
        done += chunk
    for r in out.values():
        r["steps"] = done * agents["ours"].config.episode_steps
        r["steps_per_s"] = r["steps"] / r["seconds"]
    return out


DEFAULT_SET = Path("results/sets/cis.json")


def _safe_set(path: str | None) -> tuple[SafeSet, str]:
    """The CIS from ``path`` (or results/sets/cis.json if it exists), else a stand-in band."""
    from plantsim.set_files import load_safe_set

    if path is None and DEFAULT_SET.exists():
        path = str(DEFAULT_SET)
    if path is not None:
        return load_safe_set(path, CSTR_SPEC)[0], path
    # NOT the CIS: a band of the CIS's shape (c_A in [0.39, 0.90] at 345 K down to
    # [0.15, 0.52] at 355 K on a 200x200 grid), the same as tests/standins.py. The speed
    # depends on the set only through how often the state is reset.
    lo, hi = (0.15 - 0.39) / 10.0, (0.52 - 0.90) / 10.0
    A = [[-1.0, lo], [1.0, -hi], [0.0, 1.0], [0.0, -1.0]]
    b = [-0.39 + lo * 345.0, 0.90 - hi * 345.0, 355.0, -345.0]
    return Polytope(A, b), "stand-in band polytope (no set file found)"


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=400, help="episodes per variant (default 400)")
    ap.add_argument("--quick", action="store_true", help="100 episodes each (make bench-quick)")
    ap.add_argument(
        "--set-file", help="CIS set file (default results/sets/cis.json, else a stand-in band)"
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.episodes = 100
    th.set_num_threads(1)
    S, set_name = _safe_set(args.set_file)
    cfg = PPOConfig(episodes=args.episodes, seed=0)
    env_cfg = EnvConfig()

    fast = CISPPO(CISVecEnv(cstr_batch(cfg.n_envs), S, env_cfg), CSTR_SPEC, cfg)
    md = read_model_description(str(cstr_fmu_path()))
    fmu_dir = extract(str(cstr_fmu_path()))
    naive_env = VecMonitor(
        DummyVecEnv([lambda: NaiveFMUEnv(fmu_dir, md, S, env_cfg) for _ in range(cfg.n_envs)])
    )
    naive = CISPPO(naive_env, CSTR_SPEC, cfg)
    # warm-up (imports, first allocations) outside the timings
    _time(CISPPO(CISVecEnv(cstr_batch(cfg.n_envs), S, env_cfg), CSTR_SPEC, cfg), cfg.n_envs, True)

    res = _interleaved({"naive": naive, "ours": fast}, args.episodes, rounds=4)
    print(f"\nWhole training loop, paper hyperparameters, {args.episodes} episodes each, 1 thread")
    print(f"safe set: {set_name}")
    print(f"{'':8}{'steps/s':>10}{'total s':>10}{'rollout s':>11}{'update s':>10}{'2M steps':>11}")
    for name, r in res.items():
        print(
            f"{name:8}{r['steps_per_s']:>10.0f}{r['seconds']:>10.1f}{r['rollout_s']:>11.1f}"
            f"{r['update_s']:>10.1f}{2e6 / r['steps_per_s'] / 60:>9.1f} min"
        )
    o, n = res["ours"], res["naive"]
    print(
        f"ratio ours/naive: whole loop {o['steps_per_s'] / n['steps_per_s']:.2f}x, "
        f"rollout {n['rollout_s'] / o['rollout_s']:.2f}x, "
        f"update {n['update_s'] / o['update_s']:.2f}x"
    )
    print(
        f"projected paper-scale run (2,000,000 steps), ours: {2e6 / o['steps_per_s'] / 60:.1f} "
        "min on one core (target <= 5 min)"
    )
    return res


if __name__ == "__main__":
    main()
