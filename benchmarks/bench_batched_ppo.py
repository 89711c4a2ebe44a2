"""Training speed per core: S seeds in one BatchedPPO against CISPPO (SB3 PPO, one run at a time).

Both train the paper's hyperparameters (:class:`controllers.ppo.PPOConfig`: 10 episodes of 200
steps per update, lr 1e-4, γ 0.99, minibatch 500, 10 epochs, reward normalization) on the
with-CIS CSTR task over the FMU (:class:`plantsim.envs.CISVecEnv` over
:func:`plantsim.fmu_plant.cstr_batch`), each from episode 0, in one process on one thread (torch
threads = 1), so steps/s is steps/s *per core*:

* **CISPPO**: today's loop — SB3's ``PPO.learn`` on a 10-instance ``CISVecEnv``;
* **batched S**: :class:`controllers.batched.BatchedPPO` with ``S`` seeds on one
  ``CISVecEnv`` of ``10 S`` instances, for S = 1, 5, 10, 20, each with its networks in batched
  torch products (``mlp="torch"``) and in the C kernels (``mlp="c"``,
  :mod:`controllers._mlp_fast`) on every instruction-set path this CPU runs (``avx512``,
  ``avx2``, ``generic``), so each path's gain over torch is a ratio measured in the same run.

The header names the CPU, the paths it runs and what ``mlp="auto"`` (the default trainer) picks
on it; the closing lines give the default trainer's ratio to CISPPO and each path's ratio to the
torch products. ``--paths`` limits the C paths measured.

Every variant trains the same number of episodes per seed (so all are measured at the same stage
of training: the state-reset rate, which sets the env's cost, falls as agents learn), in
alternating chunks (a change of load on shared cores hits all variants alike). Reported: env-steps
per second (all seeds together), its split into rollout and update, and the ratio to CISPPO
measured in the same run. It asserts nothing about time.

    python benchmarks/bench_batched_ppo.py [--episodes 200] [--quick] [--seeds 1 5 10 20]
        [--paths avx2 generic] [--set-file F]

``--quick`` trains 20 episodes per seed at S = 1 and 10 only (the smoke-test size). The safe
set is ``--set-file``, else ``results/sets/cis.json`` if it exists, else a stand-in band
polytope (see ``benchmarks/bench_training.py``).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path
from typing import Any

import torch as th
from stable_baselines3.common.callbacks import BaseCallback

from controllers.batched import BatchedPPO, default_mlp_path, resolve_mlp
from controllers.batched.mlp import _mlp_fast
from controllers.ppo import CISPPO, unchecked_distributions
from controllers.ppo_config import PPOConfig
from plantsim import native
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import cstr_batch
from plantsim.sets import Polytope
from plantsim.transitions import SafeSet

SEEDS_PER_TRAINER = (1, 5, 10, 20)  # 10: the studies' default seeds_per_task
DEFAULT_SET = Path("results/sets/cis.json")


class _Split(BaseCallback):
    """Wall time SB3's ``learn`` spends collecting rollouts (the rest is the update)."""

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


class _SB3Run:
    """CISPPO, timed as benchmarks/bench_training.py times it (``learn`` split at rollouts)."""

    def __init__(self, S: SafeSet, cfg: PPOConfig) -> None:
        self.agent = CISPPO(CISVecEnv(cstr_batch(cfg.n_envs), S, EnvConfig()), CSTR_SPEC, cfg)
        self.steps, self.seconds, self.rollout = 0, 0.0, 0.0

    def run(self, episodes: int) -> None:
        split = _Split()
        t0 = time.perf_counter()
        with unchecked_distributions():  # as CISPPO.train does
            self.agent.model.learn(
                total_timesteps=episodes * self.agent.config.episode_steps,
                callback=split,
                reset_num_timesteps=self.steps == 0,
            )
        self.seconds += time.perf_counter() - t0
        self.rollout += split.rollout
        self.steps += episodes * self.agent.config.episode_steps


class _BatchedRun:
    def __init__(
        self, S: SafeSet, cfg: PPOConfig, n_seeds: int, mlp: str = "auto", path: str | None = None
    ) -> None:
        venv = CISVecEnv(cstr_batch(n_seeds * cfg.n_envs), S, EnvConfig())
        seeds = list(range(n_seeds))
        self.trainer = BatchedPPO(venv, CSTR_SPEC, cfg, seeds, mlp=mlp, mlp_path=path)
        self.steps = 0

    def run(self, episodes: int) -> None:
        self.trainer.train(episodes)
        self.steps += episodes * self.trainer.config.episode_steps * self.trainer.n_agents

    @property
    def seconds(self) -> float:
        return self.trainer.seconds_rollout + self.trainer.seconds_update

    @property
    def rollout(self) -> float:
        return self.trainer.seconds_rollout


def _safe_set(path: str | None) -> tuple[SafeSet, str]:
    """The CIS from ``path`` (or results/sets/cis.json if it exists), else a stand-in band."""
    from plantsim.set_files import load_safe_set

    if path is None and DEFAULT_SET.exists():
        path = str(DEFAULT_SET)
    if path is not None:
        return load_safe_set(path, CSTR_SPEC)[0], path
    # NOT the CIS: the band of bench_training.py / tests/standins.py; the speed depends on the
    # set only through how often the state is reset
    lo, hi = (0.15 - 0.39) / 10.0, (0.52 - 0.90) / 10.0
    A = [[-1.0, lo], [1.0, -hi], [0.0, 1.0], [0.0, -1.0]]
    b = [-0.39 + lo * 345.0, 0.90 - hi * 345.0, 355.0, -345.0]
    return Polytope(A, b), "stand-in band polytope (no set file found)"


def main(argv: list[str] | None = None) -> dict[str, dict[str, float]]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=200, help="episodes per seed (default 200)")
    ap.add_argument("--quick", action="store_true", help="40 episodes per seed (make bench-quick)")
    ap.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=list(SEEDS_PER_TRAINER),
        help="seeds per batched trainer (default 1 5 10 20)",
    )
    ap.add_argument(
        "--paths",
        nargs="+",
        help="the C kernels' paths to measure (default: every one this CPU runs)",
    )
    ap.add_argument(
        "--set-file", help="CIS set file (default results/sets/cis.json, else a stand-in band)"
    )
    args = ap.parse_args(argv)
    if any(k < 1 for k in args.seeds):
        ap.error(f"--seeds must be positive, got {args.seeds}")
    paths = list(_mlp_fast.paths()) if _mlp_fast is not None else []
    if args.paths is not None:
        bad = [p for p in args.paths if p not in paths]
        if bad:
            ap.error(f"--paths {' '.join(bad)}: this CPU runs {', '.join(paths) or 'none'}")
        paths = args.paths
    if args.quick:
        episodes, args.seeds = 20, [1, 10]
    else:
        episodes = args.episodes
    cfg = PPOConfig(episodes=max(episodes, 10), seed=0)
    if episodes < cfg.n_envs or episodes % cfg.n_envs:
        ap.error(f"--episodes must be a positive multiple of n_envs = {cfg.n_envs}, got {episodes}")
    th.set_num_threads(1)
    S, set_name = _safe_set(args.set_file)

    # warm-up (imports, first allocations) outside the timings, on throwaway trainers
    _SB3Run(S, cfg).run(cfg.n_envs)
    _BatchedRun(S, cfg, 2).run(cfg.n_envs)

    runs: dict[str, Any] = {"CISPPO": _SB3Run(S, cfg)}
    variants = ["torch", *(f"c-{p}" for p in paths)]
    auto = resolve_mlp("auto", cfg.net_arch)
    default = f"c-{default_mlp_path()}" if auto == "c" else "torch"
    for k in args.seeds:
        for v in variants:  # batched torch products and each C path, side by side
            mlp, path = ("torch", None) if v == "torch" else ("c", v[2:])
            runs[f"batched S={k} {v}"] = _BatchedRun(S, cfg, k, mlp, path)
    chunk = cfg.n_envs * max(1, episodes // cfg.n_envs // 4)
    done = 0
    t_start = time.perf_counter()
    while done < episodes:
        k = min(chunk, episodes - done)
        for run in runs.values():
            run.run(k)
        done += k
    wall = time.perf_counter() - t_start

    base = runs["CISPPO"].steps / runs["CISPPO"].seconds
    res: dict[str, dict[str, float]] = {}
    print(f"\nPPO training per core: {episodes} episodes per seed, paper hyperparameters, 1 thread")
    print(f"CPU: {native.cpu_model()} ({platform.machine()}, {os.cpu_count()} cores)")
    print(
        f"C kernels' paths this CPU runs: {', '.join(paths) or 'none (extension not built)'}; "
        f"the default trainer (mlp='auto') uses: {default}"
    )
    print(f"safe set: {set_name}")
    print(
        f"{'':24}{'seeds':>6}{'env-steps':>11}{'steps/s':>10}{'rollout s':>11}{'update s':>10}"
        f"{'us/step':>9}{'vs CISPPO':>11}"
    )
    for name, run in runs.items():
        sps = run.steps / run.seconds
        seeds = run.trainer.n_agents if isinstance(run, _BatchedRun) else 1
        res[name] = {
            "seeds": seeds,
            "steps": run.steps,
            "seconds": run.seconds,
            "rollout_s": run.rollout,
            "update_s": run.seconds - run.rollout,
            "steps_per_s": sps,
            "ratio": sps / base,
        }
        print(
            f"{name:24}{seeds:>6}{run.steps:>11}{sps:>10.0f}{run.rollout:>11.2f}"
            f"{run.seconds - run.rollout:>10.2f}{1e6 / sps:>9.1f}{sps / base:>10.2f}x"
        )
    top = max(args.seeds)
    best = f"batched S={top} {default}"
    print(
        f"ratio default trainer ({best}) / CISPPO per core: {res[best]['ratio']:.2f}x "
        f"(target at S=20: >= 6x); wall {wall:.0f} s"
    )
    for k in args.seeds:
        t = res[f"batched S={k} torch"]
        for v in variants[1:]:
            c = res[f"batched S={k} {v}"]
            print(
                f"S={k}: C kernels ({v[2:]}) / torch products "
                f"{c['steps_per_s'] / t['steps_per_s']:.2f}x "
                f"(update {t['update_s'] / c['update_s']:.2f}x, "
                f"rollout {t['rollout_s'] / c['rollout_s']:.2f}x)"
            )
    return res


if __name__ == "__main__":
    main()
