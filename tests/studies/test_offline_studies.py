"""End-to-end tests of the offline-training and sampling-efficiency studies (tiny, real FMU).

The safe set here is a TEST FIXTURE (``tests.standins.band_polytope``), not the paper's CIS.
Both trainers are tested: ``sb3`` (one task per run, today's files) and ``batched`` (groups of
seeds per task, per-run copies).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import pytest
import torch as th

from controllers.ppo import CISPPO, PPOConfig
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.io import read_json, write_json_atomic
from studies import offline_training, sampling_efficiency
from studies.common import config_from_args, load_preset, load_safe_set, prepare_test_states
from studies.evaluation import EvalConfig
from studies.offline_training import (
    OfflineTrainingConfig,
    train_and_evaluate,
    train_and_evaluate_group,
)
from studies.sampling_efficiency import SamplingEfficiencyConfig
from tests.standins import LinearBatch, band_polytope

TINY_PPO = {"episodes": 20, "n_envs": 10, "batch_size": 500}
TINY_EVAL = {"n_states": 200, "batch": 200, "seed": 1}


@pytest.fixture(scope="module")
def set_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    p = tmp_path_factory.mktemp("sets") / "band.json"
    write_json_atomic(
        p, {"plant": "cstr", "label": "test fixture", "polytope": band_polytope().to_dict()}
    )
    return p


def _offline(set_file: Path, out: Path, **kw) -> OfflineTrainingConfig:
    data = {
        "preset": "custom-tiny",
        "runs": 2,
        "ppo": TINY_PPO,
        "evaluation": TINY_EVAL,
        "set_file": str(set_file),
        "out": str(out),
        "workers": 2,
        **kw,
    }
    return from_dict(OfflineTrainingConfig, data)


def _sampling(set_file: Path, out: Path, **kw) -> SamplingEfficiencyConfig:
    data = {
        "preset": "custom-tiny",
        "runs": 1,
        "checkpoints": [20, 40],
        "ppo": {**TINY_PPO, "episodes": 40},
        "evaluation": TINY_EVAL,
        "set_file": str(set_file),
        "out": str(out),
        "workers": 2,
        **kw,
    }
    return from_dict(SamplingEfficiencyConfig, data)


TIMINGS = ("seconds_train", "seconds_eval", "steps_per_second")


def _numbers(run: dict) -> dict:
    """A run's result without its wall times (which differ from run to run)."""
    return {k: v for k, v in run.items() if k not in TIMINGS}


def _mtimes(folder: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*.json")}


@pytest.mark.slow
def test_offline_training_end_to_end_and_resume(set_file: Path, tmp_path: Path, capsys) -> None:
    # the sb3 trainer: one task and one file per run, today's keys and arguments
    folder = offline_training.main(_offline(set_file, tmp_path / "a", trainer="sb3"))
    for name in (
        "results.json",
        "training_curves.csv",
        "failure_rates.csv",
        "test_states.csv",
        "training_score.png",
        "runs/run-01.json",
        "runs/run-02-agent/agent.json",
    ):
        assert (folder / name).exists(), name
    res = read_json(folder / "results.json")
    assert res["seeds"] == [0, 1] and res["max_score"] == 2e6
    assert res["trainer"] == res["config"]["trainer"] == "sb3"
    assert not (folder / "runs" / "per-run").exists()
    assert len(res["failure_rate_percent"]["per_run"]) == 2
    assert res["config"]["ppo"]["episodes"] == 20
    assert "paper (10k ep.)" in capsys.readouterr().out
    # rerun: nothing is trained again, same numbers
    mtimes = {p: p.stat().st_mtime_ns for p in (folder / "runs").glob("*.json")}
    again = read_json(
        offline_training.main(_offline(set_file, tmp_path / "a", trainer="sb3")) / "results.json"
    )
    assert again["failure_rate_percent"] == res["failure_rate_percent"]
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    # a corrupt run file is detected and that run redone, with the same numbers
    (folder / "runs" / "run-02.json").write_text('{"format": 1, "resu')
    redone = read_json(
        offline_training.main(_offline(set_file, tmp_path / "a", trainer="sb3")) / "results.json"
    )
    assert redone["failure_rate_percent"] == res["failure_rate_percent"]
    assert (folder / "runs" / "run-01.json").stat().st_mtime_ns == mtimes[
        folder / "runs" / "run-01.json"
    ]


@pytest.mark.slow
def test_same_seed_same_failure_rate_and_checkpoints_are_exact(set_file: Path, tmp_path: Path):
    # offline run 1 (seed 0, 20 episodes) vs the with-CIS checkpoint at 20 episodes of a 40-episode
    # sampling-efficiency run with the same seed: the same agent, bit for bit
    off_cfg = _offline(set_file, tmp_path / "o", runs=1, trainer="sb3")
    off = read_json(offline_training.main(off_cfg) / "runs" / "run-01.json")
    se_folder = sampling_efficiency.main(_sampling(set_file, tmp_path / "s", trainer="sb3"))
    se = read_json(se_folder / "runs" / "with-cis" / "run-01.json")
    a, b = off["result"]["checkpoints"][0], se["result"]["checkpoints"][0]
    assert a["episodes"] == b["episodes"] == 20
    assert a["policy_digest"] == b["policy_digest"]
    assert a["failure_rate"] == b["failure_rate"]
    assert off["result"]["scores"] == se["result"]["scores"][:20]
    res = read_json(se_folder / "results.json")
    assert [t["episodes"] for t in res["table"]] == [20, 40]
    for name in ("table_3.csv", "failure_rates.csv", "failure_vs_episodes.png"):
        assert (se_folder / name).exists()
    without = read_json(se_folder / "runs" / "without-cis" / "run-01.json")
    assert without["args"]["env"]["initial_states"] == "box"


@pytest.mark.slow
def test_batched_offline_training_groups_per_run_files_and_resume(
    set_file: Path, tmp_path: Path
) -> None:
    # 3 runs in groups of 2: tasks runs-01-02 and runs-03-03, one BatchedPPO each
    folder = offline_training.main(_offline(set_file, tmp_path / "b", runs=3, seeds_per_task=2))
    runs = folder / "runs"
    for name in ("runs-01-02.json", "runs-03-03.json", "run-01-agent/agent.json"):
        assert (runs / name).exists(), name
    assert not (runs / "run-01.json").exists()  # the sb3 trainer's file name is not used
    res = read_json(folder / "results.json")
    assert (res["trainer"], res["seeds_per_task"], res["seeds"]) == ("batched", 2, [0, 1, 2])
    group = read_json(runs / "runs-01-02.json")
    assert group["fn"] == "studies.offline_training:train_and_evaluate_group"
    assert group["args"]["seeds"] == [0, 1] and "agent_dir" not in group["args"]
    per_run = [read_json(runs / "per-run" / f"run-{i:02d}.json") for i in (1, 2, 3)]
    assert [p["result"] for p in per_run[:2]] == group["result"]["runs"]
    assert [p["task"] for p in per_run] == ["runs-01-02", "runs-01-02", "runs-03-03"]
    assert [p["result"]["seeds_trained_together"] for p in per_run] == [[0, 1], [0, 1], [2]]
    rates = [100.0 * p["result"]["checkpoints"][-1]["failure_rate"] for p in per_run]
    assert res["failure_rate_percent"]["per_run"] == rates
    # each run's saved agent is the agent its checkpoint describes
    agent = CISPPO.load(runs / "run-02-agent", CSTR_SPEC)
    assert agent.parameters_digest() == per_run[1]["result"]["checkpoints"][-1]["policy_digest"]
    assert agent.episodes_done == 20 and agent.config.seed == 1

    # a rerun trains nothing; a deleted group file (a run killed before it finished) is redone,
    # bit for bit, and the other group is not touched
    before = _mtimes(runs)
    offline_training.main(_offline(set_file, tmp_path / "b", runs=3, seeds_per_task=2))
    assert _mtimes(runs) == before  # per-run copies too: rewritten only if they changed
    (runs / "runs-01-02.json").unlink()
    (runs / "per-run" / "run-01.json").unlink()
    redone = read_json(
        offline_training.main(_offline(set_file, tmp_path / "b", runs=3, seeds_per_task=2))
        / "results.json"
    )
    assert redone["failure_rate_percent"] == res["failure_rate_percent"]
    again = read_json(runs / "runs-01-02.json")["result"]["runs"]
    assert [_numbers(r) for r in again] == [_numbers(r) for r in group["result"]["runs"]]
    assert _numbers(read_json(runs / "per-run" / "run-01.json")["result"]) == _numbers(
        per_run[0]["result"]
    )
    assert (runs / "runs-03-03.json").stat().st_mtime_ns == before[runs / "runs-03-03.json"]

    # a saved agent that is not the one its result describes (e.g. written by the other trainer
    # into the same folder) makes its task redo; the other task is not touched
    shutil.rmtree(runs / "run-01-agent")
    shutil.copytree(runs / "run-03-agent", runs / "run-01-agent")
    before = _mtimes(runs)
    offline_training.main(_offline(set_file, tmp_path / "b", runs=3, seeds_per_task=2))
    assert (runs / "runs-01-02.json").stat().st_mtime_ns > before[runs / "runs-01-02.json"]
    assert (runs / "runs-03-03.json").stat().st_mtime_ns == before[runs / "runs-03-03.json"]
    restored = CISPPO.load(runs / "run-01-agent", CSTR_SPEC).parameters_digest()
    assert restored == per_run[0]["result"]["checkpoints"][-1]["policy_digest"]

    # how seeds are grouped changes nothing: seeds trained together equal seeds trained apart
    one = offline_training.main(_offline(set_file, tmp_path / "c", runs=3, seeds_per_task=3))
    assert (one / "runs" / "runs-01-03.json").exists()
    for i, p in enumerate(per_run, start=1):
        q = read_json(one / "runs" / "per-run" / f"run-{i:02d}.json")["result"]
        assert q["scores"] == p["result"]["scores"]
        assert q["checkpoints"] == p["result"]["checkpoints"]  # digests and failure rates


@pytest.mark.slow
def test_batched_sampling_efficiency_checkpoints_are_exact(set_file: Path, tmp_path: Path):
    # as the sb3 test above, with the batched trainer: the 20-episode checkpoint of a 40-episode
    # run is the 20-episode offline run of the same seed, bit for bit
    off = offline_training.main(_offline(set_file, tmp_path / "o", runs=1))
    a = read_json(off / "runs" / "per-run" / "run-01.json")["result"]
    se_folder = sampling_efficiency.main(_sampling(set_file, tmp_path / "s"))
    runs = se_folder / "runs"
    b = read_json(runs / "per-run" / "with-cis" / "run-01.json")["result"]
    assert a["checkpoints"][0] == b["checkpoints"][0]
    assert [c["episodes"] for c in b["checkpoints"]] == [20, 40]
    assert a["scores"] == b["scores"][:20]
    res = read_json(se_folder / "results.json")
    assert (res["trainer"], res["seeds_per_task"]) == ("batched", 10)
    assert [t["episodes"] for t in res["table"]] == [20, 40]
    without = read_json(runs / "without-cis" / "runs-01-01.json")
    assert without["args"]["env"]["initial_states"] == "box" and not without["args"]["cis"]
    assert (runs / "per-run" / "without-cis" / "run-01.json").exists()
    assert (runs / "without-cis" / "run-01-agent" / "agent.json").exists()


@pytest.mark.slow
def test_batched_and_sb3_studies_on_the_fmu(set_file: Path, tmp_path: Path) -> None:
    # The two trainers are the same algorithm from the same initial weights, noise and env
    # seeds, but on the FMU they are not the same runs: the batched forward pass differs from
    # SB3's by float32 rounding (1 ulp of the action), the FMU's adaptive step control turns
    # such input differences into state differences up to ~1e-5 of X's range, and states next
    # to R's boundary then fall on the other side of it — the episode scores part within the
    # first rollout (measured at this size: 11 of 20 scores of run 1 differ, weights 4e-4 apart
    # after one update). So per-run policy digests differ; what agrees is statistical. Measured
    # here: mean training score 1.028e6 (batched) vs 1.027e6 (sb3), every failure rate 100%.
    # Exactness up to rounding is shown on a plant without that amplification (next test).
    b = read_json(offline_training.main(_offline(set_file, tmp_path / "b")) / "results.json")
    s = read_json(
        offline_training.main(_offline(set_file, tmp_path / "s", trainer="sb3")) / "results.json"
    )
    assert b["seeds"] == s["seeds"] == [0, 1]
    assert b["failure_rate_percent"]["per_run"] == s["failure_rate_percent"]["per_run"]
    mb, ms = (r["running_score"]["20"]["mean"] for r in (b, s))
    assert abs(mb - ms) <= 0.02 * ms  # measured: 0.1%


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
    class LinearPlant:  # what a task asks of its plant (studies.offline_training.task_plant)
        spec = CSTR_SPEC

        def batch(self, n: int) -> LinearBatch:
            return LinearBatch(n)

    monkeypatch.setattr(offline_training, "task_plant", lambda args: LinearPlant())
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


def test_bad_configs_fail_before_training(set_file: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        load_preset(OfflineTrainingConfig, "offline_training", "huge")
    with pytest.raises(ConfigError, match="unknown setting 'episdoes'"):
        from_dict(OfflineTrainingConfig, {"ppo": {"episdoes": 10}})
    with pytest.raises(ConfigError, match="episodes must be >= 1"):
        _offline(set_file, tmp_path, ppo={"episodes": -10})
    with pytest.raises(ConfigError, match="last checkpoint"):
        from_dict(SamplingEfficiencyConfig, {"checkpoints": [10, 20], "ppo": {"episodes": 30}})
    for cls in (OfflineTrainingConfig, SamplingEfficiencyConfig):
        with pytest.raises(
            ConfigError, match=r"trainer 'ray' is not valid; choose one of: batched, sb3"
        ):
            from_dict(cls, {"trainer": "ray"})
        with pytest.raises(ConfigError, match="seeds_per_task must be >= 1, got 0"):
            from_dict(cls, {"seeds_per_task": 0})
    with pytest.raises(ConfigError, match="seeds_per_task must be an integer"):
        OfflineTrainingConfig(seeds_per_task=2.5)  # type: ignore[arg-type]
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"plant": "tank", "polytope": band_polytope().to_dict()}))
    with pytest.raises(ConfigError, match="for plant 'tank', not 'cstr'"):
        offline_training.main(_offline(other, tmp_path / "x"))
    with pytest.raises(ConfigError, match="does not exist"):
        sampling_efficiency.main(_sampling(tmp_path / "missing.json", tmp_path / "x"))
    assert not (tmp_path / "x").exists()  # nothing was started


def test_presets_load() -> None:
    for preset in ("quick", "default", "paper"):
        off = load_preset(OfflineTrainingConfig, "offline_training", preset)
        se = load_preset(SamplingEfficiencyConfig, "sampling_efficiency", preset)
        assert off.preset == se.preset == preset
    paper = load_preset(SamplingEfficiencyConfig, "sampling_efficiency", "paper")
    assert paper.runs == 20 and paper.checkpoints == (10_000, 20_000, 30_000, 40_000, 50_000)
    assert load_preset(OfflineTrainingConfig, "offline_training", "paper").ppo.episodes == 10_000


def test_add_cli() -> None:
    parser = argparse.ArgumentParser(prog="plantsim")
    study = parser.add_subparsers(dest="command").add_parser("study").add_subparsers(dest="study")
    offline_training.add_cli(study)
    sampling_efficiency.add_cli(study)
    args = parser.parse_args(["study", "offline-training", "--preset", "default", "--workers", "1"])
    assert args.preset == "default" and args.workers == 1 and callable(args.func)
    args = parser.parse_args(["study", "sampling-efficiency"])
    assert args.preset == "quick" and args.trainer is None  # None: the preset's (batched)
    args = parser.parse_args(["study", "sampling-efficiency", "--trainer", "sb3"])
    cfg = config_from_args(SamplingEfficiencyConfig, "sampling_efficiency", args)
    assert (cfg.trainer, cfg.preset) == ("sb3", "quick")
    args = parser.parse_args(["study", "offline-training"])
    cfg = config_from_args(OfflineTrainingConfig, "offline_training", args)
    assert (cfg.trainer, cfg.seeds_per_task) == ("batched", 10)
    with pytest.raises(SystemExit):
        parser.parse_args(["study", "offline-training", "--trainer", "ray"])
    cfg = config_from_args(
        SamplingEfficiencyConfig,
        "sampling_efficiency",
        argparse.Namespace(preset="paper", set_file="s.json", out="o", workers=None, runs=3),
    )
    assert (cfg.runs, cfg.set_file, cfg.out, cfg.preset) == (3, "s.json", "o", "paper")
    with pytest.raises(SystemExit):
        parser.parse_args(["study", "offline-training", "--preset", "huge"])


def test_running_mean_of_the_last_100_episodes() -> None:
    from studies.offline_training import running_mean

    assert running_mean([1.0, 2.0, 3.0], window=2).tolist() == [1.0, 1.5, 2.5]
    s = [float(i) for i in range(250)]
    r = running_mean(s)
    assert r[99] == pytest.approx(49.5) and r[249] == pytest.approx(sum(s[150:]) / 100)
