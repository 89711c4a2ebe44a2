"""Training runs as sweep tasks: one PPO run (or a group of seeds trained together) with
failure-rate tests at checkpoints, and the resumable sweep over a study's runs.

A run is planned as a :class:`RunPlan` (:func:`plan_run`); :func:`run_trainings` turns the plans
into :mod:`plantsim.sweep` tasks (:func:`sweep_tasks`: one per run with the ``"sb3"`` trainer,
:func:`train_and_evaluate`; one per group of ``seeds_per_task`` seeds with ``"batched"``,
:func:`train_and_evaluate_group`), refuses before any work what the machine cannot hold side by
side (:func:`check_task_memory`) and runs or resumes them. A task reads its configs, set file
and test states (:func:`load_inputs`), checked against the digests planned with it, and trains
on :func:`task_plant`. The tasks are registered under the names their result files hold
(``"studies.offline_training:train_and_evaluate"`` and ``..._group``), so the sweep folders the
studies write resume here.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from controllers.evaluation import EvalConfig, array_digest, failure_rate, load_test_states
from controllers.ppo_config import PPOConfig, check_memory
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.env_config import EnvConfig
from plantsim.io import CorruptFileError, read_json, seal, write_json_atomic
from plantsim.plant_config import PlantConfig, ResolvedPlant, resolve_plant
from plantsim.set_files import load_safe_set
from plantsim.sets import Polytope
from plantsim.spec import PlantSpec
from plantsim.sweep import (
    Backend,
    Task,
    load_task_state,
    make_backend,
    run_sweep,
    save_task_state,
    sweep_task,
)
from plantsim.transitions import SafeSet

if TYPE_CHECKING:
    pass

__all__ = [
    "ALGOS",
    "RUNNING_WINDOW",
    "TRAINERS",
    "RunPlan",
    "TrainingInputs",
    "check_algo",
    "check_task_memory",
    "check_trainer",
    "load_inputs",
    "plan_run",
    "plant_args",
    "resume_group",
    "run_trainings",
    "running_mean",
    "sweep_tasks",
    "task_plant",
    "train_and_evaluate",
    "train_and_evaluate_group",
]

TRAINERS = ("batched", "sb3")
"""``"batched"``: :class:`~controllers.batched.BatchedPPO`, seeds trained together;
``"sb3"``: :class:`~controllers.ppo.CISPPO`, one process per run."""
RUNNING_WINDOW = 100  # paper Sec. 5.2: running average over the past 100 episodes
ALGOS = ("ppo", "sac", "td3")
"""The training algorithms: SB3's PPO (:class:`~controllers.ppo.CISPPO`), SAC and TD3
(:class:`~controllers.offpolicy.CISOffPolicy`), all on the same CIS environment."""


def check_algo(algo: str, trainer: str) -> None:
    """The algorithm settings of a training study config.

    Raises:
        ConfigError: ``algo`` is not one of :data:`ALGOS`, or is not PPO with the batched
            trainer (which is PPO's).
    """
    if algo not in ALGOS:
        raise ConfigError(f"algo {algo!r} is not valid; choose one of: {', '.join(ALGOS)}")
    if algo != "ppo" and trainer == "batched":
        raise ConfigError(
            f"algo {algo!r} trains with trainer 'sb3' only (the batched trainer is PPO's); "
            "give --trainer sb3"
        )


def check_trainer(trainer: str, seeds_per_task: int) -> None:
    """The trainer settings every training study config shares.

    Raises:
        ConfigError: ``trainer`` is not one of :data:`TRAINERS`, or ``seeds_per_task < 1``.
    """
    if trainer not in TRAINERS:
        raise ConfigError(f"trainer {trainer!r} is not valid; choose one of: {', '.join(TRAINERS)}")
    if isinstance(seeds_per_task, bool) or not isinstance(seeds_per_task, int):
        raise ConfigError(f"seeds_per_task must be an integer, got {seeds_per_task!r}")
    if seeds_per_task < 1:
        raise ConfigError(f"seeds_per_task must be >= 1, got {seeds_per_task}")


# -- one run --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TrainingInputs:
    """What a training task reads, checked against the digests planned by the study."""

    ppo: PPOConfig
    env: EnvConfig
    ev: EvalConfig
    R: Polytope
    """The CIS: the failure test's region (and the training set S with ``cis``)."""
    S: SafeSet
    """The training env's set: R with the CIS, else the box X."""
    x0: NDArray[np.float64]
    """The test initial states ``(n_states, n_x)``."""
    plant: ResolvedPlant
    """The plant (FMU instances, spec) this task trains and tests on."""


def load_inputs(args: dict[str, Any]) -> TrainingInputs:
    """Configs, set and test states of a task; fails if a file changed since planning.

    Raises:
        ConfigError: the set file changed (or cannot be used).
        CorruptFileError: the test-state file changed.
    """
    ppo = from_dict(PPOConfig, args["ppo"])
    env = from_dict(EnvConfig, args["env"])
    ev = from_dict(EvalConfig, args["evaluation"])
    plant = task_plant(args)
    R, digest = load_safe_set(args["set_file"], plant.spec, plant)
    if digest != args["set_digest"]:
        raise ConfigError(f"set file {args['set_file']} changed since the sweep was planned")
    x0 = load_test_states(args["test_states"], plant.spec.n_x)
    if array_digest(x0) != args["test_digest"]:
        raise CorruptFileError(f"{args['test_states']} changed since the sweep was planned")
    S: SafeSet = R if args["cis"] else plant.spec.X
    return TrainingInputs(ppo, env, ev, R, S, x0, plant)


def task_plant(args: dict[str, Any]) -> ResolvedPlant:
    """The plant a sweep task runs on: ``args["plant"]`` (a PlantConfig dict), else the CSTR.

    Studies put ``plant`` into a task's arguments only for a plant other than the default, so
    the run keys (and cached results) of the paper's CSTR runs do not depend on a plant config.
    """
    return resolve_plant(args.get("plant"))


def plant_args(plant: PlantConfig) -> dict[str, Any]:
    """``{"plant": ...}`` to merge into a task's arguments, or ``{}`` for the default plant."""
    return {} if plant.is_default else {"plant": to_dict(plant)}


def _checkpoint(episodes: int, res: Any, digest: str) -> dict[str, Any]:
    return {
        "episodes": episodes,
        "failure_rate": res.rate,
        "n_failed": res.n_failed,
        "policy_digest": digest,
    }


@sweep_task("studies.offline_training:train_and_evaluate")  # the stable name in result files
def train_and_evaluate(args: dict[str, Any], progress: Callable[[int], None]) -> dict[str, Any]:
    """One training run with failure-rate tests at checkpoints (a :mod:`plantsim.sweep` task).

    ``args``: ``ppo``, ``env``, ``evaluation`` (config dicts), ``cis`` (bool: S = the CIS, or X),
    ``set_file`` + ``set_digest``, ``test_states`` + ``test_digest``, ``checkpoints`` (increasing
    episode counts; the last equals ``ppo.episodes``), ``agent_dir`` (where the final agent is
    saved, or None), optionally ``algo`` (:data:`ALGOS`; absent: PPO). Training k episodes and
    continuing is exactly training at once (constant learning rate; tested), so every checkpoint
    is "an agent trained for k episodes".

    Returns:
        ``scores`` (unscaled, per episode), ``checkpoints`` (per checkpoint: ``episodes``,
        ``failure_rate`` (fraction), ``n_failed``, ``policy_digest``), ``seconds_train`` and
        ``seconds_eval`` (wall time, s), ``steps_per_second`` (training env-steps per second).
    """
    from plantsim.envs import CISVecEnv

    inp = load_inputs(args)
    ppo, ev, x0, plant = inp.ppo, inp.ev, inp.x0, inp.plant
    venv = CISVecEnv(plant.batch(ppo.n_envs), inp.S, inp.env)
    algo = args.get("algo", "ppo")
    agent: Any
    if algo == "ppo":
        from controllers.ppo import CISPPO

        agent = CISPPO(venv, plant.spec, ppo)
    else:
        from controllers.offpolicy import CISOffPolicy

        agent = CISOffPolicy(algo, venv, plant.spec, ppo)
    test_plant = plant.batch(min(ev.batch, len(x0)))
    checkpoints, t_train, t_eval = [], 0.0, 0.0
    for k in args["checkpoints"]:
        t0 = time.perf_counter()
        agent.train(k - agent.episodes_done, on_episodes=progress)
        t1 = time.perf_counter()
        res = failure_rate(agent.act_batch, test_plant, inp.R, x0, ev.episode_steps)
        t_eval += time.perf_counter() - t1
        t_train += t1 - t0
        checkpoints.append(_checkpoint(k, res, agent.parameters_digest()))
    if args.get("agent_dir"):
        agent.save(args["agent_dir"])
    return {
        "scores": agent.episode_scores,
        "checkpoints": checkpoints,
        "seconds_train": t_train,
        "seconds_eval": t_eval,
        "steps_per_second": ppo.episode_steps * agent.episodes_done / max(t_train, 1e-9),
    }


@sweep_task("studies.offline_training:train_and_evaluate_group")
def train_and_evaluate_group(
    args: dict[str, Any], progress: Callable[[int], None]
) -> dict[str, Any]:
    """Several seeds' runs trained together by one :class:`~controllers.batched.BatchedPPO`.

    ``args`` as :func:`train_and_evaluate`'s (``ppo.seed`` is ignored) plus ``seeds`` (one per
    run) and ``agent_dirs`` (per seed, where its final agent is saved, or None) instead of
    ``agent_dir``. All seeds train on one :class:`~plantsim.envs.CISVecEnv` over one
    ``FMUPlantBatch`` of ``len(seeds) · ppo.n_envs`` instances; at every checkpoint each agent is
    exported (:meth:`BatchedPPO.agent`, an ordinary CISPPO) and tested as
    :func:`train_and_evaluate` tests its agent. Seed ``s``'s run is SB3's PPO for ``s`` (to
    float32 rounding; see :mod:`controllers.batched`) whatever the other seeds are.

    Returns:
        ``{"runs": [...]}``, per seed in order a dict as :func:`train_and_evaluate` returns, plus
        ``seed`` and ``seeds_trained_together`` (this task's seeds). ``seconds_train`` is the
        group's training wall time (shared by its runs), ``steps_per_second`` the run's own
        env-steps per second of it (the process trained ``len(seeds)`` times as many).

    Raises:
        ConfigError: ``seeds`` is empty or ``agent_dirs`` has another length.
    """
    from controllers.batched import BatchedPPO
    from plantsim.envs import CISVecEnv

    seeds, agent_dirs = list(args["seeds"]), list(args["agent_dirs"])
    if not seeds or len(agent_dirs) != len(seeds):
        raise ConfigError(
            f"a group needs seeds and one agent_dirs entry per seed, got {len(seeds)} seeds and "
            f"{len(agent_dirs)} agent_dirs"
        )
    inp = load_inputs(args)
    ppo, ev, x0, n, plant = inp.ppo, inp.ev, inp.x0, len(seeds), inp.plant
    venv = CISVecEnv(plant.batch(n * ppo.n_envs), inp.S, inp.env)
    trainer = BatchedPPO(venv, plant.spec, ppo, seeds)
    test_plant = plant.batch(min(ev.batch, len(x0)))
    checkpoints: list[list[dict[str, Any]]] = [[] for _ in seeds]
    t_eval, t_train = [0.0] * n, 0.0
    # an interrupted run of this task: continue from its checkpoint, exactly where it stopped
    # (tested, bit for bit); a state that fails a check is refused (named) and the task starts over
    saved = load_task_state(lambda state: resume_group(state, trainer, n))
    if saved is not None:
        checkpoints, t_eval, t_train = saved
        progress(trainer.episodes_done * n)
    for k in args["checkpoints"]:
        if k <= trainer.episodes_done:  # tested before the interruption
            continue
        t0 = time.perf_counter()
        trainer.train(k - trainer.episodes_done, on_episodes=progress)
        t_train += time.perf_counter() - t0
        for j in range(n):
            t1 = time.perf_counter()
            agent = trainer.agent(j)
            res = failure_rate(agent.act_batch, test_plant, inp.R, x0, ev.episode_steps)
            t_eval[j] += time.perf_counter() - t1
            checkpoints[j].append(_checkpoint(k, res, agent.parameters_digest()))
        if k != args["checkpoints"][-1]:
            state = {"checkpoints": checkpoints, "t_eval": t_eval, "t_train": t_train}
            save_task_state({**state, "trainer": trainer.snapshot()})
    for j, folder in enumerate(agent_dirs):
        if folder:
            trainer.agent(j).save(folder)
    steps = ppo.episode_steps * trainer.episodes_done
    return {
        "runs": [
            {
                "scores": trainer.episode_scores[j],
                "checkpoints": checkpoints[j],
                "seconds_train": t_train,
                "seconds_eval": t_eval[j],
                "steps_per_second": steps / max(t_train, 1e-9),
                "seed": int(s),
                "seeds_trained_together": [int(x) for x in seeds],
                "mlp": trainer.mlp,
                "mlp_path": trainer.mlp_path,
            }
            for j, s in enumerate(seeds)
        ]
    }


def resume_group(
    state: Any, trainer: Any, n: int
) -> tuple[list[list[dict[str, Any]]], list[float], float]:
    """Check a saved state of :func:`train_and_evaluate_group` and restore ``trainer`` from it.

    Everything is checked before the trainer changes (:meth:`BatchedPPO.restore` checks its own
    part first, too), so a refused state leaves a fresh trainer.

    Returns:
        The checkpoints so far (per seed), each seed's test time and the training time.

    Raises:
        ConfigError: the state is not of the form :func:`train_and_evaluate_group` saves (the
            message names the entry).
    """
    if not isinstance(state, dict) or set(state) != {"checkpoints", "t_eval", "t_train", "trainer"}:
        keys = sorted(state) if isinstance(state, dict) else type(state).__name__
        raise ConfigError(
            f"a group task's state holds checkpoints, t_eval, t_train and trainer, got {keys}"
        )
    checkpoints, t_eval, t_train = state["checkpoints"], state["t_eval"], state["t_train"]
    fields = {"episodes": int, "failure_rate": float, "n_failed": int, "policy_digest": str}

    def is_checkpoint(c: Any) -> bool:
        return (
            isinstance(c, dict)
            and set(c) == set(fields)
            and all(isinstance(c[k], t) and not isinstance(c[k], bool) for k, t in fields.items())
        )

    if (
        not isinstance(checkpoints, list)
        or len(checkpoints) != n
        or not all(isinstance(c, list) and all(map(is_checkpoint, c)) for c in checkpoints)
    ):
        raise ConfigError(
            f"a group task's checkpoints must be {n} lists of "
            "{episodes, failure_rate, n_failed, policy_digest}"
        )
    if (
        not isinstance(t_eval, list)
        or len(t_eval) != n
        or not all(isinstance(t, float) for t in [*t_eval, t_train])
    ):
        raise ConfigError(f"a group task's t_eval must be {n} floats and t_train a float")
    trainer.restore(state["trainer"])
    return checkpoints, t_eval, t_train


# -- the sweep over runs --------------------------------------------------------------------------
@dataclass(frozen=True)
class RunPlan:
    """One training run of a study, as :func:`train_and_evaluate` would perform it."""

    key: str
    """The run's name, e.g. ``"run-03"`` or ``"with-cis/run-03"`` (``<group>run-<number>``)."""
    group: str
    """Key prefix shared by runs that may train together (``""`` or ``"with-cis/"``)."""
    number: int
    """Run number (1-based) within its group."""
    seed: int
    """The run's seed."""
    args: dict[str, Any]
    """:func:`train_and_evaluate`'s arguments (``ppo.seed`` = ``seed``, ``agent_dir``)."""


def plan_run(group: str, number: int, seed: int, args: dict[str, Any]) -> RunPlan:
    """A :class:`RunPlan` named ``<group>run-<number:02d>``."""
    return RunPlan(f"{group}run-{number:02d}", group, number, seed, args)


def sweep_tasks(
    plans: Sequence[RunPlan], trainer: str, seeds_per_task: int
) -> tuple[list[Task], dict[str, tuple[str, int]]]:
    """The sweep's tasks and, per run key, (task key, index of the run in the task's result)."""
    fn = "studies.offline_training:train_and_evaluate"  # stable names: file digests use them
    if trainer == "sb3":  # one task per run, with the run's key and arguments
        tasks = [
            Task(p.key, fn, p.args, from_dict(PPOConfig, p.args["ppo"]).episodes) for p in plans
        ]
        return tasks, {p.key: (p.key, -1) for p in plans}
    tasks, where = [], {}
    by_group: dict[str, list[RunPlan]] = {}
    for p in plans:
        by_group.setdefault(p.group, []).append(p)
    chunks = [
        runs[i : i + seeds_per_task]
        for runs in by_group.values()
        for i in range(0, len(runs), seeds_per_task)
    ]
    # interleave the groups (with-cis 1-10, without-cis 1-10, with-cis 11-20, ...) as sb3 does
    chunks.sort(key=lambda c: (c[0].number, list(by_group).index(c[0].group)))
    for chunk in chunks:
        first = chunk[0]
        shared = {k: v for k, v in first.args.items() if k != "agent_dir"}
        shared["ppo"] = {**first.args["ppo"], "seed": first.seed}
        for p in chunk[1:]:
            mine = {k: v for k, v in p.args.items() if k != "agent_dir"}
            if {**mine, "ppo": {**mine["ppo"], "seed": first.seed}} != shared:
                raise ConfigError(f"runs {first.key} and {p.key} differ beyond seed and agent_dir")
        key = f"{first.group}runs-{first.number:02d}-{chunk[-1].number:02d}"
        args = {
            **shared,
            "seeds": [p.seed for p in chunk],
            "agent_dirs": [p.args.get("agent_dir") for p in chunk],
        }
        units = from_dict(PPOConfig, shared["ppo"]).episodes * len(chunk)
        tasks.append(Task(key, f"{fn}_group", args, units))
        where.update({p.key: (key, j) for j, p in enumerate(chunk)})
    return tasks, where


def check_task_memory(tasks: Sequence[Task], workers: int) -> None:
    """Refuse, before any work, tasks that the machine cannot hold side by side: the largest
    task's :meth:`~controllers.ppo_config.PPOConfig.memory_estimate` times the processes running at
    once (:func:`controllers.ppo_config.check_memory`)."""
    if not tasks:
        return
    side_by_side = min(len(tasks), workers or os.cpu_count() or 1)
    need = max(
        from_dict(PPOConfig, t.args["ppo"]).memory_estimate(len(t.args.get("seeds", [0])))
        for t in tasks
    )
    check_memory(
        need * side_by_side, f"{side_by_side} training task(s) side by side, the largest of "
        f"{max(len(t.args.get('seeds', [0])) for t in tasks)} agent(s)"
    )  # fmt: skip


def run_trainings(
    plans: Sequence[RunPlan],
    folder: Path,
    trainer: str,
    seeds_per_task: int,
    workers: int,
    desc: str,
) -> dict[str, dict[str, Any]]:
    """Run (or resume) the training runs of a study through :func:`plantsim.sweep.run_sweep`.

    ``trainer="sb3"``: one task per run (:func:`train_and_evaluate`), its file
    ``runs/<run key>.json``. ``trainer="batched"``: consecutive runs of a group, up to
    ``seeds_per_task`` of them, form one task (:func:`train_and_evaluate_group`) named
    ``<group>runs-<first>-<last>``, whose file ``runs/<task key>.json`` is what a rerun resumes;
    each run's result is also copied (atomically, with its task's digest and its own
    ``content_sha256``, :func:`plantsim.sweep.seal`) to ``runs/per-run/<run key>.json``.

    Args:
        plans: the runs, in order.
        folder: the study folder (the sweep's ``out``).
        trainer: one of :data:`TRAINERS`.
        seeds_per_task: runs per task with the batched trainer.
        workers: parallel processes; 0 = one per core.
        desc: label of the progress bar.

    Returns:
        Per run key, in ``plans``' order, the run's result (as :func:`train_and_evaluate`
        returns; with the batched trainer also ``seed`` and ``seeds_trained_together``).
    """
    check_trainer(trainer, seeds_per_task)
    tasks, where = sweep_tasks(plans, trainer, seeds_per_task)
    check_task_memory(tasks, workers)
    sweep = run_sweep(tasks, folder, _backend(workers), desc=desc)

    def run_result(p: RunPlan) -> dict[str, Any]:
        task_key, j = where[p.key]
        res = sweep.results[task_key]
        return res if j < 0 else res["runs"][j]

    # A reused task file vouches for its runs' saved agents only if they are still the agents it
    # describes (the other trainer, or a hand copy, may have written the same folders since).
    stale = sorted(
        {
            where[p.key][0]
            for p in plans
            if where[p.key][0] in sweep.skipped
            and not _agent_matches(p.args.get("agent_dir"), run_result(p), task_plant(p.args).spec)
        }
    )
    if stale:
        for key in stale:
            print(
                f"sweep: redoing {key}: a saved agent is not the one its result describes",
                file=sys.stderr,
            )
            (folder / "runs" / f"{key}.json").unlink()
        sweep = run_sweep(tasks, folder, _backend(workers), desc=desc)
    if trainer == "sb3":
        return {p.key: sweep.results[p.key] for p in plans}
    digests = {t.key: t.digest for t in tasks}
    out = {}
    for p in plans:
        task_key, j = where[p.key]
        result = run_result(p)
        if result.get("seed") != p.seed:
            raise CorruptFileError(
                f"task {task_key}'s run {j} has seed {result.get('seed')}, expected {p.seed}"
            )
        copy = seal(  # records its own content hash, as the task files do
            {
                "key": p.key,
                "seed": p.seed,
                "trainer": trainer,
                "task": task_key,
                "task_digest": digests[task_key],
                "agent_dir": p.args.get("agent_dir"),
                "result": result,
            }
        )
        _write_if_changed(folder / "runs" / "per-run" / f"{p.key}.json", copy)
        out[p.key] = result
    return out


def _agent_matches(agent_dir: str | None, result: dict[str, Any], spec: PlantSpec) -> bool:
    """Whether ``agent_dir`` (if any) holds the agent of ``result``'s last checkpoint."""
    if not agent_dir:
        return True
    from controllers.ppo import CISPPO

    try:
        agent = CISPPO.load(agent_dir, spec)
    except (CorruptFileError, ConfigError):
        return False
    return agent.parameters_digest() == result["checkpoints"][-1]["policy_digest"]


def _write_if_changed(path: Path, obj: dict[str, Any]) -> None:
    """Write ``obj`` as JSON atomically unless ``path`` already holds exactly it."""
    try:
        if read_json(path) == obj:
            return
    except (FileNotFoundError, ValueError):  # CorruptFileError, or not even UTF-8 text
        pass
    write_json_atomic(path, obj)


def running_mean(scores: Sequence[float], window: int = RUNNING_WINDOW) -> NDArray[np.float64]:
    """Mean of the last ``window`` scores at each episode (fewer at the start), paper Fig. 4."""
    s = np.asarray(scores, dtype=np.float64)
    c = np.concatenate([[0.0], np.cumsum(s)])
    i = np.arange(1, len(s) + 1)
    lo = np.maximum(0, i - window)
    return (c[i] - c[lo]) / (i - lo)


def _backend(workers: int) -> Backend:
    return make_backend(workers)  # local processes, or Ray (--backend ray)
