"""CIS-enhanced SAC and TD3 (tiny sizes, real FMU): trained on the CIS env, saved and loaded
without pickle, trained by the offline-training study (``--algo``) and supervised online."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.offpolicy import CISOffPolicy
from controllers.online import load_saved_agent
from controllers.ppo_config import PPOConfig
from controllers.proposers import learns
from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import cstr_batch
from plantsim.invariance import CISConfig, CSTREnclosureModel, compute_invariant_set
from plantsim.io import read_json
from studies import cli
from studies.offline_training import OfflineTrainingConfig

TINY = PPOConfig(episodes=20, n_envs=2, seed=3, episode_steps=20, batch_size=32)


def _agent(algo: str) -> CISOffPolicy:
    venv = CISVecEnv(cstr_batch(2), CSTR_SPEC.X, EnvConfig(episode_steps=20))
    return CISOffPolicy(algo, venv, CSTR_SPEC, TINY)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_trains_reproducibly_saves_and_loads(algo: str, tmp_path: Path) -> None:
    a = _agent(algo)
    before = a.parameters_digest()
    scores = a.train(20)  # 400 steps: past SB3's learning_starts (100), so it learned
    assert len(scores) == 20 == a.episodes_done and a.parameters_digest() != before
    b = _agent(algo)
    b.train(20)
    assert b.parameters_digest() == a.parameters_digest()  # the seed decides everything
    a.save(tmp_path / algo)
    meta = read_json(tmp_path / algo / "agent.json")
    assert meta["algo"] == algo and meta["episodes_done"] == 20
    loaded = load_saved_agent(tmp_path / algo, CSTR_SPEC)
    assert isinstance(loaded, CISOffPolicy) and loaded.algo == algo
    assert loaded.parameters_digest() == a.parameters_digest()
    x = np.array([[0.5, 350.0], [0.3, 345.0]])
    np.testing.assert_array_equal(loaded.act_batch(x), a.act_batch(x))
    u = loaded.act(x[0])
    assert u.shape == (1,) and CSTR_SPEC.U.contains(u)
    assert not learns(loaded)  # no online update: supervised with retraining off


def test_batched_is_ppo_only_and_bad_algos_are_named(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="trainer 'sb3' only"):
        from_dict(OfflineTrainingConfig, {"algo": "sac"})
    with pytest.raises(ConfigError, match="choose one of: ppo, sac, td3"):
        from_dict(OfflineTrainingConfig, {"algo": "ddpg", "trainer": "sb3"})
    assert from_dict(OfflineTrainingConfig, {"algo": "td3", "trainer": "sb3"}).folder == Path(
        "results/offline-training/default/td3"
    )
    assert OfflineTrainingConfig().folder == Path("results/offline-training/default")


def test_sac_from_the_offline_study_runs_online_without_retraining(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cis = compute_invariant_set(CSTREnclosureModel(), CISConfig(n_cells=(32, 32), n_inputs=(13,)))
    set_file = cis.save(tmp_path / "cis.json")
    steps = ["--evaluation.n-states", "10", "--evaluation.batch", "10"]
    steps += ["--evaluation.episode-steps", "20", "--env.episode-steps", "20"]
    code = cli.main(
        ["study", "offline-training", "--preset", "quick", "--algo", "sac", "--trainer", "sb3",
         "--runs", "1", "--workers", "1", "--ppo.episodes", "20", "--ppo.n-envs", "2",
         "--ppo.episode-steps", "20", "--ppo.batch-size", "32", *steps,
         "--set-file", str(set_file), "--out", str(tmp_path)]
    )  # fmt: skip
    assert code == 0
    folder = tmp_path / "offline-training" / "quick" / "sac"
    res = read_json(folder / "results.json")
    assert res["algo"] == "sac" and len(res["failure_rate_percent"]["per_run"]) == 1
    agent = folder / "runs" / "run-01-agent"
    assert read_json(agent / "agent.json")["algo"] == "sac"
    capsys.readouterr()
    code = cli.main(
        ["study", "online-stability", "--preset", "quick", "--agent", str(agent),
         "--episodes", "2", "--episode-steps", "20", "--chunk", "1", *steps,
         "--set-file", str(set_file), "--out", str(tmp_path)]
    )  # fmt: skip
    assert code == 0
    assert "does not learn" in capsys.readouterr().out
    on = read_json(tmp_path / "online-stability" / "quick" / "results.json")
    assert on["controller"] == "agent" and on["learns"] is False
    assert on["online"]["episodes_left_R"] == 0 and on["online"]["updates"] == 0


def test_sampling_efficiency_gives_the_with_without_cis_table_for_td3(tmp_path: Path) -> None:
    from plantsim.io import write_json_atomic
    from studies import sampling_efficiency
    from studies.sampling_efficiency import SamplingEfficiencyConfig
    from tests.standins import band_polytope

    set_file = tmp_path / "band.json"
    write_json_atomic(
        set_file, {"plant": "cstr", "label": "test fixture", "polytope": band_polytope().to_dict()}
    )
    cfg = from_dict(
        SamplingEfficiencyConfig,
        {"preset": "custom-tiny", "runs": 1, "checkpoints": [10, 20], "algo": "td3",
         "trainer": "sb3", "workers": 1,
         "ppo": {"episodes": 20, "n_envs": 2, "episode_steps": 20, "batch_size": 32},
         "env": {"episode_steps": 20},
         "evaluation": {"n_states": 10, "batch": 10, "seed": 1, "episode_steps": 20},
         "set_file": str(set_file), "out": str(tmp_path)},
    )  # fmt: skip
    folder = sampling_efficiency.main(cfg)
    assert folder == tmp_path / "sampling-efficiency" / "custom-tiny" / "td3"
    res = read_json(folder / "results.json")
    assert res["algo"] == "td3" and [t["episodes"] for t in res["table"]] == [10, 20]
    for mode in ("with-cis", "without-cis"):
        agent = folder / "runs" / mode / "run-01-agent"
        assert read_json(agent / "agent.json")["algo"] == "td3"
    with pytest.raises(ConfigError, match="trainer 'sb3' only"):
        from_dict(SamplingEfficiencyConfig, {"algo": "sac"})
