"""Tests of controllers.training: the training tasks (a group of seeds equals its runs trained
alone; a killed group task continues from its last checkpoint, as if never stopped) and the
running mean.

The safe set is a TEST FIXTURE (``tests.standins.band_polytope``), not the paper's CIS.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch as th

from controllers import training
from controllers.evaluation import EvalConfig, prepare_test_states
from controllers.ppo import CISPPO
from controllers.ppo_config import PPOConfig
from controllers.training import running_mean, train_and_evaluate, train_and_evaluate_group
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.io import write_json_atomic
from plantsim.set_files import load_safe_set
from plantsim.sweep import Job, Task, execute
from tests.standins import LinearBatch, band_polytope

TINY_PPO = {"episodes": 20, "n_envs": 10, "batch_size": 500}
TINY_EVAL = {"n_states": 200, "batch": 200, "seed": 1}


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)


@pytest.fixture(scope="module")
def set_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("sets") / "band.json"
    write_json_atomic(
        p, {"plant": "cstr", "label": "test fixture", "polytope": band_polytope().to_dict()}
    )
    return p


def _args(set_file: Path, folder: Path, cis: bool = True) -> dict:
    ppo = PPOConfig(**{**TINY_PPO, "episodes": 30})
    ev = from_dict(EvalConfig, TINY_EVAL)
    R, set_digest = load_safe_set(set_file, CSTR_SPEC)
    test_path, test_digest = prepare_test_states(folder, R, ev)
    return {
        "ppo": to_dict(ppo),
        "env": to_dict(EnvConfig() if cis else EnvConfig.without_cis()),
        "evaluation": to_dict(ev),
        "cis": cis,
        "set_file": str(set_file),
        "set_digest": set_digest,
        "test_states": str(test_path),
        "test_digest": test_digest,
        "checkpoints": [10, 30],
    }


@pytest.mark.parametrize("cis", [True, False])
def test_group_task_equals_single_run_tasks_to_rounding_on_a_linear_plant(
    set_file: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cis: bool
) -> None:
    # The task functions themselves, in this process, on a plant that does not amplify rounding
    # (tests.standins.LinearBatch instead of the FMU): a group of seeds trained by BatchedPPO
    # gives every run's scores and failure rates exactly, and its weights to float32 rounding
    # (measured: <= 3e-7 after three updates; bound 1e-6), as train_and_evaluate gives them with
    # CISPPO. (Policy digests differ: not bit for bit.)
    class LinearPlant:  # what a task asks of its plant (controllers.training.task_plant)
        spec = CSTR_SPEC

        def batch(self, n: int) -> LinearBatch:
            return LinearBatch(n)

    monkeypatch.setattr(training, "task_plant", lambda args: LinearPlant())
    args = _args(set_file, tmp_path, cis)
    seeds = [4, 7]
    group = train_and_evaluate_group(
        {**args, "seeds": seeds, "agent_dirs": [str(tmp_path / f"g{s}") for s in seeds]},
        lambda k: None,
    )["runs"]
    rates = set()
    for s, g in zip(seeds, group, strict=True):
        ppo = {**args["ppo"], "seed": s}
        one = train_and_evaluate(
            {**args, "ppo": ppo, "agent_dir": str(tmp_path / f"a{s}")}, lambda k: None
        )
        assert (g["seed"], g["seeds_trained_together"]) == (s, seeds)
        assert g["scores"] == one["scores"]
        for cg, co in zip(g["checkpoints"], one["checkpoints"], strict=True):
            assert (cg["episodes"], cg["failure_rate"], cg["n_failed"]) == (
                co["episodes"],
                co["failure_rate"],
                co["n_failed"],
            )
            rates.add(cg["failure_rate"])
        pa = CISPPO.load(tmp_path / f"a{s}", CSTR_SPEC).model.policy.state_dict()
        pg = CISPPO.load(tmp_path / f"g{s}", CSTR_SPEC).model.policy.state_dict()
        assert max(float(th.max(th.abs(pa[k] - pg[k]))) for k in pa) <= 1e-6
    assert 0 < min(rates) and max(rates) < 1  # informative: measured 1-3% failures


def test_group_task_rejects_mismatched_agent_dirs(set_file: Path, tmp_path: Path) -> None:
    args = {**_args(set_file, tmp_path), "seeds": [0, 1], "agent_dirs": [None]}
    with pytest.raises(ConfigError, match="2 seeds and 1 agent_dirs"):
        train_and_evaluate_group(args, lambda k: None)


class _Killed(Exception):
    """Stands for a kill between two checkpoints."""


def _task(tmp_path: Path) -> Task:
    set_file = tmp_path / "band.json"
    write_json_atomic(set_file, {"plant": "cstr", "polytope": band_polytope().to_dict()})
    R, set_digest = load_safe_set(set_file, CSTR_SPEC)
    ev = EvalConfig(n_states=100, batch=100, seed=1)
    test_path, test_digest = prepare_test_states(tmp_path, R, ev)
    args = {
        "ppo": to_dict(PPOConfig(episodes=30, n_envs=10, batch_size=500, seed=0)),
        "env": to_dict(EnvConfig()),
        "evaluation": to_dict(ev),
        "cis": True,
        "set_file": str(set_file),
        "set_digest": set_digest,
        "test_states": str(test_path),
        "test_digest": test_digest,
        "checkpoints": [10, 20, 30],
        "seeds": [0, 1],
        "agent_dirs": [None, None],
    }
    return Task("runs-01-02", "studies.offline_training:train_and_evaluate_group", args, 60)


def _job(task: Task, partial: Path) -> Job:
    out = str(partial.with_suffix(".json"))
    return Job(task, out, task.fn, task.digest, task.args, str(partial))


@pytest.mark.slow
def test_a_killed_group_task_resumes_from_its_last_checkpoint(tmp_path: Path) -> None:
    task = _task(tmp_path)
    whole = execute(_job(task, tmp_path / "whole.pkl"), lambda k: None)["result"]

    seen: list[int] = []

    def killed_after_20_episodes(k: int) -> None:  # 2 seeds x 10 instances per rollout
        seen.append(k)
        if sum(seen) > 2 * 20:  # inside the third rollout's report: checkpoint 20 is saved
            raise _Killed

    partial = tmp_path / "killed.pkl"
    with pytest.raises(_Killed):
        execute(_job(task, partial), killed_after_20_episodes)
    assert partial.exists()
    units: list[int] = []
    resumed = execute(_job(task, partial), units.append)["result"]
    assert units[0] == 2 * 20 and sum(units) == 2 * 30  # the first 20 episodes reported at once
    for r, w in zip(resumed["runs"], whole["runs"], strict=True):
        assert r["scores"] == w["scores"]  # every episode, bit for bit
        assert r["checkpoints"] == w["checkpoints"]  # failure rates and policy digests
    # a state saved for other arguments is not used
    other = Task(task.key, task.fn, {**task.args, "seeds": [0, 2]}, task.units)
    fresh: list[int] = []
    execute(_job(other, partial), fresh.append)
    assert fresh[0] == 2 * 10  # from episode 0


def test_running_mean_of_the_last_100_episodes() -> None:
    assert running_mean([1.0, 2.0, 3.0], window=2).tolist() == [1.0, 1.5, 2.5]
    s = [float(i) for i in range(250)]
    r = running_mean(s)
    assert r[99] == pytest.approx(49.5) and r[249] == pytest.approx(sum(s[150:]) / 100)
