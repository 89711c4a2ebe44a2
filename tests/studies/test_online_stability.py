"""End-to-end test of the online-stability study (tiny sizes, real FMU, a real certified CIS)."""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np
import pytest

from controllers.ppo import CISPPO
from controllers.ppo_config import PPOConfig
from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import cstr_batch
from plantsim.invariance import CISConfig, CSTREnclosureModel, compute_invariant_set
from plantsim.io import read_json
from studies import online_stability
from studies.common import load_preset
from studies.online_stability import OnlineStabilityConfig


@pytest.fixture(scope="module")
def setup(tmp_path_factory: pytest.TempPathFactory) -> dict:
    root = tmp_path_factory.mktemp("online")
    cis = compute_invariant_set(CSTREnclosureModel(), CISConfig(n_cells=(32, 32), n_inputs=(13,)))
    set_file = cis.save(root / "cis.json")
    # a deliberately weak agent (trained without the CIS, 40 episodes): it has unsafe actions
    cfg = PPOConfig(episodes=40, n_envs=10, seed=3)
    agent = CISPPO(CISVecEnv(cstr_batch(10), CSTR_SPEC.X, EnvConfig.without_cis()), CSTR_SPEC, cfg)
    agent.train(40)
    agent.save(root / "agent")
    return {"root": root, "set_file": set_file, "agent": root / "agent"}


def _cfg(setup: dict, out: Path, **kw) -> OnlineStabilityConfig:
    data = {
        "preset": "custom-tiny",
        "episodes": 6,
        "episode_steps": 40,
        "env": {"episode_steps": 40},
        "evaluation": {"n_states": 60, "batch": 60, "seed": 1, "episode_steps": 40},
        "chunk": 3,
        "supervisor": {"max_itr": 3, "anchor_size": 32},
        "agent": str(setup["agent"]),
        "set_file": str(setup["set_file"]),
        "out": str(out),
        **kw,
    }
    return from_dict(OnlineStabilityConfig, data)


def test_study_runs_resumes_and_reports(setup: dict, tmp_path: Path) -> None:
    cfg = _cfg(setup, tmp_path / "a")
    folder = online_stability.main(cfg)
    res = read_json(folder / "results.json")
    on = res["online"]
    assert on["episodes"] == 6 and on["episodes_left_R"] == 0 and on["steps_outside_R"] == 0
    assert on["unsafe_proposals"] > 0  # the weak agent needed the supervisor
    assert (
        on["unsafe_proposals"]
        == on["resolved_by_retraining"] + on["backup_controller"] + (on["backup_table"])
    )
    fr = res["failure_rate_percent"]
    assert fr["offline"] > 0 and fr["n_test"] == 60
    for name in ("episodes.csv", "figure_episodes.csv", "config.json", "test_states.csv"):
        assert (folder / name).exists()
    for name in ("state_trajectories.png", "input_trajectories.png"):
        assert (folder / name).stat().st_size > 10_000
    assert (folder / "retrained-agent" / "agent.json").exists()
    rows = np.loadtxt(folder / "episodes.csv", delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape[0] == 6 and rows[:, 3].sum() == 0  # left_R column

    # an interrupted run (only the first chunk survived) resumes to the same numbers
    cfg_b = _cfg(setup, tmp_path / "b")
    folder_b = online_stability.main(cfg_b)
    state = folder_b / "state"
    (state / "chunk-0001.json").unlink()
    shutil.rmtree(state / "agent-0001")
    (folder_b / "results.json").unlink()
    online_stability.main(cfg_b)
    res_b = read_json(folder_b / "results.json")
    assert res_b["agent_digest_retrained"] == res["agent_digest_retrained"]
    assert res_b["online"]["updates"] == on["updates"]
    assert res_b["failure_rate_percent"] == fr
    mv = res["movement"]
    assert mv["online"]["episodes"] == 6 and mv["figure_offline"]["episodes"] == 2
    for name in ("offline", "retrained"):  # alone on the test states: those that stay in R
        kept, m = 60 - fr[f"n_failed_{name}"], mv[f"test_{name}"]
        assert m is None if kept == 0 else (m["episodes"], m["of_test_episodes"]) == (kept, 60)
    assert mv["test_retrained"] is not None
    assert res_b["movement"]["online"] == mv["online"]  # the resumed rows carry it too


def test_hard_starts_come_first_and_are_where_the_agent_alone_fails(
    setup: dict, tmp_path: Path
) -> None:
    cfg = _cfg(setup, tmp_path, hard_start_share=0.5, hard_start_candidates=40)
    folder = online_stability.main(cfg)
    on = read_json(folder / "results.json")["online"]
    hard = on["hard_starts"]
    assert hard["wanted"] == 3 and hard["found"] == 3 and hard["candidates"] == 40
    assert 3 <= hard["candidates_failed"] <= 40
    rows = np.loadtxt(folder / "episodes.csv", delimiter=",", skiprows=1, ndmin=2)
    x0 = rows[:, 1:3]
    # the independent check: the offline agent alone, unsupervised, leaves R from the first 3
    from controllers.evaluation import failure_rate
    from plantsim.invariance import load_invariant_set

    agent = CISPPO.load(setup["agent"], CSTR_SPEC)
    R = load_invariant_set(setup["set_file"]).polytope
    res = failure_rate(agent.act_batch, cstr_batch(6), R, x0, cfg.episode_steps)
    assert res.failed[:3].all()
    # the rest are the uniform starts of a run without hard starts, in order
    plain = np.asarray(R.sample(np.random.default_rng(cfg.seed), cfg.episodes))
    np.testing.assert_array_equal(x0[3:], plain[3:])
    # and Algorithm 2 retrained the agent online on them
    assert on["unsafe_proposals"] >= 1 and on["resolved_by_retraining"] >= 1
    assert on["updates"] >= 1 and rows[:3, 6].sum() >= 1  # unsafe_proposals of the hard starts
    with pytest.raises(ConfigError, match=r"hard_start_share must be a number in \[0, 1\], got 2"):
        _cfg(setup, tmp_path, hard_start_share=2)


def test_missing_agent_and_bad_settings_are_clear_errors(setup: dict, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="offline-training"):
        online_stability.main(_cfg(setup, tmp_path, agent=str(tmp_path / "nope")))
    with pytest.raises(ConfigError, match="sets compute"):
        online_stability.main(_cfg(setup, tmp_path, set_file=str(tmp_path / "none.json")))
    with pytest.raises(ConfigError, match="model"):
        _cfg(setup, tmp_path, model="euler")
    with pytest.raises(ConfigError, match="episode_steps"):
        _cfg(setup, tmp_path, episode_steps=50)


def test_presets_load_and_cli_parses() -> None:
    for preset in ("quick", "default", "paper"):
        cfg = load_preset(OnlineStabilityConfig, "online_stability", preset)
        assert cfg.preset == preset
    assert load_preset(OnlineStabilityConfig, "online_stability", "paper").episodes == 10_000
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    online_stability.OnlineStability.add_cli(sub)
    args = parser.parse_args(["online-stability", "--preset", "paper", "--agent", "x/y"])
    cfg = online_stability.OnlineStability.config_from_args(args)
    assert cfg.agent == "x/y" and cfg.episodes == 10_000


def test_an_edited_chunk_is_redone_not_merged(
    setup: dict, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import json

    cfg = _cfg(setup, tmp_path)
    folder = online_stability.main(cfg)
    first = read_json(folder / "results.json")["online"]
    f = folder / "state" / "chunk-0000.json"
    doc = json.loads(f.read_text(encoding="utf-8"))
    doc["rows"][0]["left_R"] = 1  # an exit the run never had
    f.write_text(json.dumps(doc), encoding="utf-8")
    (folder / "results.json").unlink()
    capsys.readouterr()
    online_stability.main(cfg)
    err = capsys.readouterr().err
    assert "redoing from chunk 0" in err and "was edited" in err
    again = read_json(folder / "results.json")["online"]
    assert again["episodes_left_R"] == 0 == first["episodes_left_R"]
    assert again["updates"] == first["updates"]
    assert "content_sha256" in json.loads(f.read_text(encoding="utf-8"))
