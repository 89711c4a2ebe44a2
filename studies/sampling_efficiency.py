"""Sampling efficiency (paper Sec. 5.4, Table 3): failure rate with vs without CIS per dataset size.

For each of ``runs`` seeds, one agent is trained *with* the CIS (initial states, reward and state
reset on R) and one *without* (all three on the box X, paper Sec. 5.4), each up to the largest
dataset size; both are tested on the same test initial states in R at every size in
``checkpoints`` (paper: 10k, 20k, 30k, 40k, 50k episodes). With a constant learning rate, training
k episodes is exactly the first k episodes of a longer run (``tests/controllers/test_ppo.py``
proves it bit for bit), so a checkpoint is an agent trained on k episodes — one run per seed and
mode instead of one per size. The runs train with ``trainer`` (``"batched"``: ``seeds_per_task``
seeds of one mode together per process; ``"sb3"``: one process per run), as in
:mod:`studies.offline_training`. A batched task keeps its whole training state at every checkpoint
(``runs/.partial/``), so a killed run resumes from its last checkpoint and ends as if never
stopped (``tests/controllers/test_training.py``); where the preset's time goes is in
``docs/results.md``.

``algo`` trains both modes with SAC or TD3 instead of PPO (:mod:`controllers.offpolicy`, the
``sb3`` trainer): the same with/without-CIS table for that algorithm, in
``<out>/sampling-efficiency/<preset>/<algo>/``.

Outputs in ``<out>/sampling-efficiency/<preset>/``: ``results.json`` (config, seeds, every
per-run failure rate, the table), ``failure_rates.csv`` (per run, mode and size),
``table_3.csv`` (mean ± std per size), ``failure_vs_episodes.png``, ``test_states.csv``, ``runs/``
(task files: ``<mode>/run-XX.json`` for ``sb3``, ``<mode>/runs-01-10.json`` per group for
``batched`` with per-run copies ``per-run/<mode>/run-XX.json``; agents ``<mode>/run-XX-agent/``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from controllers.evaluation import EvalConfig, prepare_test_states
from controllers.ppo_config import PPOConfig
from controllers.training import (
    ALGOS,
    TRAINERS,
    check_algo,
    check_trainer,
    plan_run,
    plant_args,
    run_trainings,
)
from plantsim.config import ConfigError, to_dict
from plantsim.env_config import EnvConfig
from plantsim.io import seal, write_csv_atomic, write_json_atomic
from plantsim.plant_config import PlantConfig, resolve_plant
from plantsim.set_files import load_safe_set
from studies.common import check_episode_steps, check_study_basics, sample_std
from studies.paper import PAPER
from studies.study import Study

__all__ = ["SamplingEfficiency", "PAPER_TABLE_3", "SamplingEfficiencyConfig", "main"]

STUDY = "sampling-efficiency"
MODES = ("with-cis", "without-cis")
# Paper Table 3: failure rate (%) by training episodes, RL with CIS / without CIS.
PAPER_TABLE_3 = PAPER["table3"].value


@dataclass(frozen=True)
class SamplingEfficiencyConfig:
    """The sampling-efficiency study; presets in ``studies/presets/sampling_efficiency/``."""

    preset: str = "default"
    """Name of the result folder ``<out>/sampling-efficiency/<preset>``."""
    runs: int = 20
    """Seeds; each trains one agent with and one without the CIS."""
    seed: int = 0
    """Run ``i`` of either mode uses seed ``seed + i`` (paired comparison)."""
    checkpoints: tuple[int, ...] = (10_000, 20_000, 30_000, 40_000, 50_000)
    """Dataset sizes (episodes) at which both agents are tested (paper Table 3)."""
    algo: str = field(default="ppo", metadata={"choices": ALGOS})
    """The RL algorithm of both modes, SB3's own class on the same environment: ``ppo`` (the
    paper's), ``sac`` or ``td3`` (:mod:`controllers.offpolicy`; ``trainer = "sb3"`` only, the
    hyperparameters of ``ppo`` they share; no paper numbers beside them). Results of an algorithm
    other than PPO go to ``<out>/sampling-efficiency/<preset>/<algo>/``."""
    ppo: PPOConfig = field(default_factory=lambda: PPOConfig(episodes=50_000))
    """PPO hyperparameters; ``episodes`` must equal the last checkpoint."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """The with-CIS env; the without-CIS one is ``EnvConfig.without_cis`` with the same rewards
    and episode length."""
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    """The failure-rate test (same states for both modes)."""
    set_file: str = "results/sets/cis.json"
    """The CIS (a set file for this plant)."""
    out: str = "results"
    """Results root."""
    workers: int = 0
    """Parallel training processes; 0 = one per core."""
    trainer: str = field(default="batched", metadata={"choices": TRAINERS})
    """``"batched"``: ``seeds_per_task`` seeds of one mode trained together in one process
    (BatchedPPO); ``"sb3"``: one process per run (CISPPO). The same algorithm (see
    ``docs/results.md``)."""
    seeds_per_task: int = 10
    """With the batched trainer: seeds per sweep task (one process, one BatchedPPO)."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    """The plant (the paper's CSTR by default); the set file must have been computed for it."""

    def __post_init__(self) -> None:
        check_study_basics(self.preset, self.runs, self.seed, self.workers)
        check_trainer(self.trainer, self.seeds_per_task)
        check_algo(self.algo, self.trainer)
        c = self.checkpoints
        if not c or any(k < 1 for k in c) or list(c) != sorted(set(c)):
            raise ConfigError(f"checkpoints must be increasing positive episode counts, got {c}")
        if any(k % self.ppo.n_envs for k in c):
            raise ConfigError(
                f"checkpoints {c} must be multiples of ppo.n_envs = {self.ppo.n_envs}"
            )
        if self.ppo.episodes != c[-1]:
            raise ConfigError(
                f"ppo.episodes = {self.ppo.episodes} must equal the last checkpoint {c[-1]}"
            )
        check_episode_steps(ppo=self.ppo, env=self.env, evaluation=self.evaluation)
        if (self.env.initial_states, self.env.reward_set, self.env.state_reset) != (
            "safe",
            "safe",
            "safe",
        ):
            raise ConfigError("env must be the with-CIS setup (all options 'safe')")

    @property
    def folder(self) -> Path:
        """Where this study's results go (an algorithm other than PPO: a sub-folder)."""
        base = Path(self.out) / STUDY / self.preset
        return base if self.algo == "ppo" else base / self.algo

    def env_for(self, mode: str) -> EnvConfig:
        """The training env of ``mode`` (``"with-cis"`` or ``"without-cis"``)."""
        if mode == "with-cis":
            return self.env
        return EnvConfig.without_cis(
            episode_steps=self.env.episode_steps, r1=self.env.r1, r2=self.env.r2
        )


def main(config: SamplingEfficiencyConfig | None = None) -> Path:
    """Run (or resume) the study and write its table and figure; returns the results folder."""
    cfg = config or SamplingEfficiencyConfig()
    plant = resolve_plant(cfg.plant)
    # fail fast, before any training: the set must be this plant's
    R, set_digest = load_safe_set(cfg.set_file, plant.spec, plant)
    folder = cfg.folder
    folder.mkdir(parents=True, exist_ok=True)
    test_path, test_digest = prepare_test_states(folder, R, cfg.evaluation, plant.spec)
    seeds = [cfg.seed + i for i in range(cfg.runs)]
    plans = []
    for i, s in enumerate(seeds):
        for mode in MODES:
            key = f"{mode}/run-{i + 1:02d}"
            args = {
                "ppo": to_dict(replace(cfg.ppo, seed=s)),
                "env": to_dict(cfg.env_for(mode)),
                "evaluation": to_dict(cfg.evaluation),
                "cis": mode == "with-cis",
                "set_file": str(cfg.set_file),
                "set_digest": set_digest,
                "test_states": str(test_path),
                "test_digest": test_digest,
                "checkpoints": list(cfg.checkpoints),
                "agent_dir": str(folder / "runs" / f"{key}-agent"),
                **plant_args(cfg.plant),
                **({} if cfg.algo == "ppo" else {"algo": cfg.algo}),
            }
            plans.append(plan_run(f"{mode}/", i + 1, s, args))
    done = run_trainings(plans, folder, cfg.trainer, cfg.seeds_per_task, cfg.workers, STUDY)

    # rate[mode][run][checkpoint] in percent
    rate = {
        mode: np.array(
            [
                [100.0 * c["failure_rate"] for c in done[f"{mode}/run-{i + 1:02d}"]["checkpoints"]]
                for i in range(cfg.runs)
            ]
        )
        for mode in MODES
    }
    rows, table = [], []
    for j, k in enumerate(cfg.checkpoints):
        for mode in MODES:
            for i, s in enumerate(seeds):
                rows.append([k, mode, i + 1, s, float(rate[mode][i, j])])
        w, wo = rate["with-cis"][:, j], rate["without-cis"][:, j]
        table.append(
            {
                "episodes": k,
                "with_cis_mean": float(w.mean()),
                "with_cis_std": float(sample_std(w)),
                "without_cis_mean": float(wo.mean()),
                "without_cis_std": float(sample_std(wo)),
                "with_cis_lower": bool(w.mean() < wo.mean()),
                "runs_with_cis_lower": int(np.sum(w < wo)),
            }
        )
    write_csv_atomic(
        folder / "failure_rates.csv",
        ["episodes", "mode", "run", "seed", "failure_rate_percent"],
        rows,
    )
    write_csv_atomic(
        folder / "table_3.csv",
        list(table[0]),
        [list(t.values()) for t in table],
    )
    results = {
        "study": STUDY,
        "config": to_dict(cfg),
        "plant": plant.provenance(),
        "seeds": seeds,
        "set_file": cfg.set_file,
        "set_sha256": set_digest,
        "test_states": test_path.name,
        "test_states_sha256": test_digest,
        "algo": cfg.algo,
        "trainer": cfg.trainer,
        "seeds_per_task": cfg.seeds_per_task,
        "table": table,
        "per_run_percent": {m: rate[m].tolist() for m in MODES},
        "with_cis_lower_at_every_size": all(t["with_cis_lower"] for t in table),
        "paper": {
            "table_3_percent": {
                str(k): {"with_cis": v[0], "without_cis": v[1]} for k, v in PAPER_TABLE_3.items()
            },
            "runs": 20,
        },
        "steps_per_second_per_run": {
            m: [done[f"{m}/run-{i + 1:02d}"]["steps_per_second"] for i in range(cfg.runs)]
            for m in MODES
        },
        "seconds_train_per_run": {
            m: [done[f"{m}/run-{i + 1:02d}"]["seconds_train"] for i in range(cfg.runs)]
            for m in MODES
        },
    }
    write_json_atomic(folder / "results.json", seal(results))
    _plot(folder / "failure_vs_episodes.png", cfg, rate)
    _print_table(results, cfg)
    return folder


def _plot(path: Path, cfg: SamplingEfficiencyConfig, rate: dict[str, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from plantsim.io import save_figure_atomic

    ks = np.asarray(cfg.checkpoints)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for mode, color, label in (
        ("with-cis", "C0", "with CIS"),
        ("without-cis", "C3", "without CIS"),
    ):
        r = rate[mode]
        ax.errorbar(
            ks,
            r.mean(axis=0),
            yerr=r.std(axis=0),
            color=color,
            marker="o",
            capsize=4,
            lw=1.5,
            label=f"{label} (mean ± std, {cfg.runs} runs)",
        )
        for i, row in enumerate(r):
            ax.plot(
                ks,
                row,
                color=color,
                alpha=0.2,
                lw=0.8,
                label="single runs" if i == 0 and mode == "with-cis" else None,
            )
    pk = np.array(list(PAPER_TABLE_3))
    pv = np.array(list(PAPER_TABLE_3.values()))
    if ks.max() >= pk.min() and cfg.algo == "ppo":  # the paper's numbers are PPO's
        ax.plot(pk, pv[:, 0], "s--", color="C0", mfc="none", label="paper, with CIS")
        ax.plot(pk, pv[:, 1], "s--", color="C3", mfc="none", label="paper, without CIS")
    ax.set_xlabel("training episodes (dataset size)")
    ax.set_ylabel("failure rate (%) on test states in R")
    algo = "" if cfg.algo == "ppo" else f"{cfg.algo.upper()}, "
    ax.set_title(f"Sampling efficiency ({algo}{cfg.preset} preset; paper Table 3)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="center right")
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=150)
    plt.close(fig)


def _print_table(results: dict[str, Any], cfg: SamplingEfficiencyConfig) -> None:
    print(
        f"\nSampling efficiency ({cfg.preset}: {cfg.runs} runs per mode; "
        f"{cfg.evaluation.n_states} test states in R) — failure rate %"
    )
    print(
        f"{'episodes':>9} {'with CIS':>15} {'without CIS':>15}   paper row (episodes: with/without)"
    )
    paper = list(PAPER_TABLE_3.items()) if cfg.algo == "ppo" else []  # the paper's are PPO's
    for j, t in enumerate(results["table"]):
        pr = ""
        if j < len(paper):
            pr = f"{paper[j][0]:>6}: {paper[j][1][0]:5.2f} / {paper[j][1][1]:5.2f}"
        print(
            f"{t['episodes']:>9} {t['with_cis_mean']:>7.2f} ± {t['with_cis_std']:<5.2f}"
            f" {t['without_cis_mean']:>7.2f} ± {t['without_cis_std']:<5.2f}   {pr}"
        )
    print(f"with CIS lower at every size: {results['with_cis_lower_at_every_size']}")
    print(f"results: {cfg.folder}", file=sys.stderr)


class SamplingEfficiency(Study):
    """The sampling-efficiency study: ``plantsim study sampling-efficiency``."""

    name = STUDY
    help = "failure rate with vs without the CIS at growing dataset sizes (Table 3)"
    order = 2
    config = SamplingEfficiencyConfig
    presets = "sampling_efficiency"
    sweep = True
    title = "Sampling efficiency (Table 3)"
    set_file = "cis"
    report = "studies.report.sections:SAMPLING_EFFICIENCY"

    def run(self, config: SamplingEfficiencyConfig) -> Path:
        return main(config)
