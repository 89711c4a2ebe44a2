"""A killed batched training task continues from its last checkpoint, as if never stopped.

The safe set is a TEST FIXTURE (``tests.standins.band_polytope``), not the paper's CIS.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import torch as th

from controllers.ppo import PPOConfig
from plantsim.config import to_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.io import write_json_atomic
from studies.common import load_safe_set, prepare_test_states
from studies.evaluation import EvalConfig
from studies.sweep import Job, Task, execute
from tests.standins import band_polytope


@pytest.fixture(autouse=True)
def _one_torch_thread():
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)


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
