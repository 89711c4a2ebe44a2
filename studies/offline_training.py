"""Offline CIS-enhanced PPO training (paper Sec. 5.2-5.3): curves (Fig. 4), failures (Table 2).

``runs`` independent agents are trained with the CIS (initial states in R, reward on R, state reset
on R) on the CSTR FMU, each for ``ppo.episodes`` episodes, in parallel processes through
:mod:`plantsim.sweep` (resumable). Each agent is then tested on the same seeded test initial states
in R (:mod:`controllers.evaluation`).

Two trainers (``trainer``), the same algorithm: ``"batched"`` (default) trains ``seeds_per_task``
seeds together in one process with :class:`controllers.batched.BatchedPPO` (one sweep task
per group of seeds, :func:`controllers.training.train_and_evaluate_group`); ``"sb3"`` trains each
seed alone with :class:`controllers.ppo.CISPPO` (one task per run,
:func:`controllers.training.train_and_evaluate`). Outputs in
``<out>/offline-training/<preset>/``:

* ``results.json`` — config, seeds, set and test-state digests, every run's failure rate and the
  curve summary (every number of the table and figure);
* ``training_curves.csv`` — per episode: mean and std across runs of the running mean of the last
  100 episode scores (unscaled, paper eq. 28);
* ``failure_rates.csv`` — Table 2; ``test_states.csv`` — the test initial states;
* ``training_score.png`` — Fig. 4 (Fig. 8 with the RCIS); ``runs/`` — the sweep's task files
  (``run-XX.json`` for ``sb3``; ``runs-01-10.json`` per group for ``batched``, with per-run
  copies in ``runs/per-run/run-XX.json``) and the saved agents ``runs/run-XX-agent/``.

**SAC and TD3** (``algo``): SB3's off-policy algorithms trained with the same three CIS options
(initial states, reward set, state reset: env options) on the same environment
(:class:`controllers.offpolicy.CISOffPolicy`, ``trainer = "sb3"``), their results in
``<out>/offline-training/<preset>/<algo>/``; their saved agents load in the online studies
(``--agent``), which run them with retraining off (they have no online update).

The training runs and their sweep are :mod:`controllers.training`'s; the offline studies'
command line is :mod:`studies.common`'s.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controllers.evaluation import EvalConfig, prepare_test_states
from controllers.ppo_config import PPOConfig
from controllers.training import (
    ALGOS,
    RUNNING_WINDOW,
    TRAINERS,
    check_algo,
    check_trainer,
    plan_run,
    plant_args,
    run_trainings,
    running_mean,
)
from plantsim.config import to_dict
from plantsim.env_config import EnvConfig
from plantsim.io import seal, write_csv_atomic, write_json_atomic
from plantsim.plant_config import PlantConfig, resolve_plant
from plantsim.set_files import load_safe_set
from studies.common import check_episode_steps, check_study_basics, sample_std
from studies.paper import PAPER
from studies.study import Study

__all__ = ["OfflineTraining", "PAPER_TABLE_2", "OfflineTrainingConfig", "main"]

STUDY = "offline-training"
# Paper Table 2: failure rate (%) of the 20 with-CIS runs after 10,000 episodes (mean 8.42).
PAPER_TABLE_2 = PAPER["table2.runs"].value


@dataclass(frozen=True)
class OfflineTrainingConfig:
    """The offline-training study; presets in ``studies/presets/offline_training/``."""

    preset: str = "default"
    """Name of the result folder ``<out>/offline-training/<preset>``."""
    runs: int = 20
    """Independent training runs (paper: 20)."""
    seed: int = 0
    """Run ``i`` uses seed ``seed + i`` (torch, SB3 and the env instances)."""
    algo: str = field(default="ppo", metadata={"choices": ALGOS})
    """The RL algorithm, SB3's own class on the same CIS environment: ``ppo`` (the paper's),
    ``sac`` or ``td3`` (:mod:`controllers.offpolicy`; with ``trainer = "sb3"`` only, and with
    the hyperparameters of ``ppo`` they share). Results of an algorithm other than PPO go to
    ``<out>/offline-training/<preset>/<algo>/``."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO hyperparameters (``ppo.seed`` is ignored: the run seed replaces it); SAC and TD3 take
    the ones they share (:mod:`controllers.offpolicy`)."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """Training env; the with-CIS setup (paper Sec. 5.2)."""
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    """The failure-rate test (paper Sec. 5.3)."""
    set_file: str = "results/sets/cis.json"
    """The CIS (a set file for this plant), used as S in training and as R in the test."""
    out: str = "results"
    """Results root."""
    workers: int = 0
    """Parallel training processes; 0 = one per core."""
    trainer: str = field(default="batched", metadata={"choices": TRAINERS})
    """``"batched"``: ``seeds_per_task`` seeds trained together in one process (BatchedPPO);
    ``"sb3"``: one process per run (CISPPO). The same algorithm (see docs/results.md)."""
    seeds_per_task: int = 10
    """With the batched trainer: seeds per sweep task (one process, one BatchedPPO)."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    """The plant trained and tested on (the paper's CSTR by default); the set file must have been
    computed for it."""

    def __post_init__(self) -> None:
        check_study_basics(self.preset, self.runs, self.seed, self.workers)
        check_trainer(self.trainer, self.seeds_per_task)
        check_algo(self.algo, self.trainer)
        check_episode_steps(ppo=self.ppo, env=self.env, evaluation=self.evaluation)

    @property
    def folder(self) -> Path:
        """Where this study's results go (an algorithm other than PPO: a sub-folder)."""
        base = Path(self.out) / STUDY / self.preset
        return base if self.algo == "ppo" else base / self.algo


# -- the study ------------------------------------------------------------------------------------
def main(config: OfflineTrainingConfig | None = None) -> Path:
    """Run (or resume) the study and write its tables and figure; returns the results folder."""
    cfg = config or OfflineTrainingConfig()
    plant = resolve_plant(cfg.plant)
    # fail fast, before any training: the set must be this plant's
    R, set_digest = load_safe_set(cfg.set_file, plant.spec, plant)
    folder = cfg.folder
    folder.mkdir(parents=True, exist_ok=True)
    test_path, test_digest = prepare_test_states(folder, R, cfg.evaluation, plant.spec)
    seeds = [cfg.seed + i for i in range(cfg.runs)]
    plans = [
        plan_run(
            "",
            i + 1,
            s,
            {
                "ppo": to_dict(replace(cfg.ppo, seed=s)),
                "env": to_dict(cfg.env),
                "evaluation": to_dict(cfg.evaluation),
                "cis": True,
                "set_file": str(cfg.set_file),
                "set_digest": set_digest,
                "test_states": str(test_path),
                "test_digest": test_digest,
                "checkpoints": [cfg.ppo.episodes],
                "agent_dir": str(folder / "runs" / f"run-{i + 1:02d}-agent"),
                **plant_args(cfg.plant),
                **({} if cfg.algo == "ppo" else {"algo": cfg.algo}),
            },
        )
        for i, s in enumerate(seeds)
    ]
    done = run_trainings(plans, folder, cfg.trainer, cfg.seeds_per_task, cfg.workers, STUDY)
    runs = [done[p.key] for p in plans]

    rates = [100.0 * r["checkpoints"][-1]["failure_rate"] for r in runs]
    curves = np.stack([running_mean(r["scores"]) for r in runs])
    mean, std = curves.mean(axis=0), curves.std(axis=0)
    episodes = np.arange(1, curves.shape[1] + 1)
    write_csv_atomic(
        folder / "training_curves.csv",
        ["episode", "mean_running_score", "std_running_score"],
        zip(episodes.tolist(), mean.tolist(), std.tolist(), strict=True),
    )
    write_csv_atomic(
        folder / "failure_rates.csv",
        ["run", "seed", "failure_rate_percent", "n_failed", "n_test"],
        [
            [i + 1, s, rate, r["checkpoints"][-1]["n_failed"], cfg.evaluation.n_states]
            for i, (s, rate, r) in enumerate(zip(seeds, rates, runs, strict=True))
        ],
    )
    marks = sorted({min(len(mean), m) for m in (100, 500, 1000, 2000, 5000, 10000)})
    results = {
        "study": STUDY,
        "config": to_dict(cfg),
        "plant": plant.provenance(),
        "seeds": seeds,
        "set_file": cfg.set_file,
        "set_sha256": set_digest,
        "test_states": test_path.name,
        "test_states_sha256": test_digest,
        "max_score": cfg.env.max_score,
        "failure_rate_percent": {
            "per_run": rates,
            "mean": float(np.mean(rates)),
            "std": float(sample_std(rates)),
            "best": float(np.min(rates)),
            "worst": float(np.max(rates)),
        },
        "running_score": {
            str(m): {"mean": float(mean[m - 1]), "std": float(std[m - 1])} for m in marks
        },
        "algo": cfg.algo,
        "trainer": cfg.trainer,
        "seeds_per_task": cfg.seeds_per_task,
        "steps_per_second_per_run": [r["steps_per_second"] for r in runs],
        "seconds_train_per_run": [r["seconds_train"] for r in runs],
        "paper": {
            "table_2_percent": list(PAPER_TABLE_2),
            "mean": float(np.mean(PAPER_TABLE_2)),
            "episodes": 10_000,
        },
    }
    write_json_atomic(folder / "results.json", seal(results))
    _plot_curves(folder / "training_score.png", episodes, mean, std, cfg)
    _print_table(results, cfg)
    return folder


def _plot_curves(
    path: Path,
    ep: NDArray[np.int64],
    mean: NDArray[np.float64],
    std: NDArray[np.float64],
    cfg: OfflineTrainingConfig,
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from plantsim.io import save_figure_atomic
    from studies.plots import COLORS, paper_title, training_figure

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    # the band is clipped at the maximum score: no episode can score above it
    upper = np.minimum(mean + std, cfg.env.max_score)
    blue = COLORS["with_cis"]
    if cfg.runs > 1:
        ax.fill_between(
            ep, mean - std, upper, color=blue, alpha=0.25, lw=0, label="±1 std across runs"
        )
    ax.plot(
        ep, mean, color=blue, lw=1.5, label=f"mean of {cfg.runs} runs" if cfg.runs > 1 else "run 1"
    )
    top = f"{cfg.env.episode_steps} × {cfg.env.r1:,.0f} = {cfg.env.max_score:,.0f}"
    ax.axhline(cfg.env.max_score, color=COLORS["max_score"], lw=1.5, label=f"maximum score {top}")
    ax.set_xlabel("episode")
    ax.set_ylabel(f"score (running mean of last {RUNNING_WINDOW} episodes)")
    number, set_name = training_figure(cfg.set_file)  # Fig. 4 with the CIS, Fig. 8 with the RCIS
    ax.set_title(paper_title(f"Training score with {set_name}", fig=number, preset=cfg.preset))
    ax.set_xlim(1, ep[-1])
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=150)
    plt.close(fig)


def _print_table(results: dict[str, Any], cfg: OfflineTrainingConfig) -> None:
    fr = results["failure_rate_percent"]
    print(
        f"\nOffline training with CIS ({cfg.preset}: {cfg.runs} runs x {cfg.ppo.episodes} "
        f"episodes; {cfg.evaluation.n_states} test states)"
    )
    # the paper's Table 2 is the CSTR's: beside another plant's numbers it would mislead
    paper_col = cfg.plant.is_default
    print(f"{'run':>4} {'failure %':>10} {'paper (10k ep.)' if paper_col else '':>16}")
    for i, r in enumerate(fr["per_run"]):
        paper = f"{PAPER_TABLE_2[i]:.2f}" if paper_col and i < len(PAPER_TABLE_2) else ""
        print(f"{i + 1:>4} {r:>10.2f} {paper:>16}")
    p = np.asarray(results["paper"]["table_2_percent"])
    for name, ours, theirs in (
        ("mean", fr["mean"], p.mean()),
        ("best", fr["best"], p.min()),
        ("worst", fr["worst"], p.max()),
    ):
        print(f"{name:<5}{ours:>9.2f} " + (f"{theirs:>16.2f}" if paper_col else ""))
    last = results["running_score"][max(results["running_score"], key=int)]
    print(f"final running score {last['mean']:.4g} ± {last['std']:.3g} of {cfg.env.max_score:.0e}")
    print(f"results: {cfg.folder}", file=sys.stderr)


class OfflineTraining(Study):
    """The offline-training study: ``plantsim study offline-training``."""

    name = STUDY
    help = "train PPO with the CIS; training curves (Fig. 4) and failure rates (Table 2)"
    order = 1
    config = OfflineTrainingConfig
    presets = "offline_training"
    sweep = True
    title = "Offline training (Table 2, Fig. 4)"
    set_file = "cis"
    report = "studies.report.sections:OFFLINE_TRAINING"

    def run(self, config: OfflineTrainingConfig) -> Path:
        return main(config)
