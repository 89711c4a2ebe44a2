"""End-to-end tests of the offline-training and sampling-efficiency studies (tiny, real FMU).

The safe set here is a TEST FIXTURE (``tests.standins.band_polytope``), not the paper's CIS.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path

import pytest

from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.io import read_json, write_json_atomic
from studies import offline_training, sampling_efficiency
from studies.offline_training import OfflineTrainingConfig, load_preset, load_safe_set
from studies.sampling_efficiency import SamplingEfficiencyConfig
from tests.standins import band_polytope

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


def _sampling(set_file: Path, out: Path) -> SamplingEfficiencyConfig:
    data = {
        "preset": "custom-tiny",
        "runs": 1,
        "checkpoints": [20, 40],
        "ppo": {**TINY_PPO, "episodes": 40},
        "evaluation": TINY_EVAL,
        "set_file": str(set_file),
        "out": str(out),
        "workers": 2,
    }
    return from_dict(SamplingEfficiencyConfig, data)


@pytest.mark.slow
def test_offline_training_end_to_end_and_resume(set_file: Path, tmp_path: Path, capsys) -> None:
    folder = offline_training.main(_offline(set_file, tmp_path / "a"))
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
    assert len(res["failure_rate_percent"]["per_run"]) == 2
    assert res["config"]["ppo"]["episodes"] == 20
    assert "paper (10k ep.)" in capsys.readouterr().out
    # rerun: nothing is trained again, same numbers
    mtimes = {p: p.stat().st_mtime_ns for p in (folder / "runs").glob("*.json")}
    again = read_json(offline_training.main(_offline(set_file, tmp_path / "a")) / "results.json")
    assert again["failure_rate_percent"] == res["failure_rate_percent"]
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    # a corrupt run file is detected and that run redone, with the same numbers
    (folder / "runs" / "run-02.json").write_text('{"format": 1, "resu')
    redone = read_json(offline_training.main(_offline(set_file, tmp_path / "a")) / "results.json")
    assert redone["failure_rate_percent"] == res["failure_rate_percent"]
    assert (folder / "runs" / "run-01.json").stat().st_mtime_ns == mtimes[
        folder / "runs" / "run-01.json"
    ]


@pytest.mark.slow
def test_same_seed_same_failure_rate_and_checkpoints_are_exact(set_file: Path, tmp_path: Path):
    # offline run 1 (seed 0, 20 episodes) vs the with-CIS checkpoint at 20 episodes of a 40-episode
    # sampling-efficiency run with the same seed: the same agent, bit for bit
    off = read_json(
        offline_training.main(_offline(set_file, tmp_path / "o", runs=1)) / "runs" / "run-01.json"
    )
    se_folder = sampling_efficiency.main(_sampling(set_file, tmp_path / "s"))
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


def test_bad_configs_fail_before_training(set_file: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        load_preset(OfflineTrainingConfig, "offline_training", "huge")
    with pytest.raises(ConfigError, match="unknown setting 'episdoes'"):
        from_dict(OfflineTrainingConfig, {"ppo": {"episdoes": 10}})
    with pytest.raises(ConfigError, match="episodes must be >= 1"):
        _offline(set_file, tmp_path, ppo={"episodes": -10})
    with pytest.raises(ConfigError, match="last checkpoint"):
        from_dict(SamplingEfficiencyConfig, {"checkpoints": [10, 20], "ppo": {"episodes": 30}})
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
    assert args.preset == "quick"
    cfg = offline_training.config_from_args(
        SamplingEfficiencyConfig,
        "sampling_efficiency",
        argparse.Namespace(preset="paper", set_file="s.json", out="o", workers=None, runs=3),
    )
    assert (cfg.runs, cfg.set_file, cfg.out, cfg.preset) == (3, "s.json", "o", "paper")
    with pytest.raises(SystemExit):
        parser.parse_args(["study", "offline-training", "--preset", "huge"])


def test_invariance_set_file_is_read_and_checked(tmp_path: Path) -> None:
    from plantsim.invariance import CISConfig, CSTREnclosureModel, compute_invariant_set

    # a coarse but certified CIS computed by plantsim.invariance (small grid: a few seconds)
    cis = compute_invariant_set(CSTREnclosureModel(), CISConfig(n_cells=(24, 24), n_inputs=(9,)))
    path = cis.save(tmp_path / "cis.json")
    poly, digest = load_safe_set(path, CSTR_SPEC)
    assert poly == cis.polytope and len(digest) == 64
    with pytest.raises(ConfigError, match="cannot be used for plant 'tank'"):
        load_safe_set(path, replace(CSTR_SPEC, name="tank"))


def test_running_mean_of_the_last_100_episodes() -> None:
    from studies.offline_training import running_mean

    assert running_mean([1.0, 2.0, 3.0], window=2).tolist() == [1.0, 1.5, 2.5]
    s = [float(i) for i in range(250)]
    r = running_mean(s)
    assert r[99] == pytest.approx(49.5) and r[249] == pytest.approx(sum(s[150:]) / 100)
