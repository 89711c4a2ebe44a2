"""The objectives study trains its agents by one batched trainer: each agent as if trained alone."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest
import torch as th

from controllers.batched import BatchedPPO
from controllers.ppo import CISPPO
from controllers.ppo_config import PPOConfig
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import cstr_batch
from plantsim.invariance import CISConfig, CSTREnclosureModel, FitConfig, compute_invariant_set
from plantsim.io import read_json
from plantsim.rewards import ObjectiveConfig
from studies import objectives
from studies.objectives import ObjectivesConfig

PPO = PPOConfig(episodes=20, n_envs=10, episode_steps=30, batch_size=300, seed=4)


@pytest.fixture(scope="module")
def set_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg_sets = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
    fit = FitConfig(n_directions=16, regrow_steps=1)
    model = CSTREnclosureModel()
    cis = compute_invariant_set(model, cfg_sets, fit)
    rcis = compute_invariant_set(model, cfg_sets, fit, robust=True, contained_in=cis.polytope)
    return rcis.save(tmp_path_factory.mktemp("objt") / "rcis.json")


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """As in the sweep workers (SB3's initial weights depend on the thread count)."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)


def _cfg(set_file: Path, out: Path, **kw) -> ObjectivesConfig:
    data = {
        "preset": "custom-tiny",
        "agents": [{"name": "regular"}, {"name": "economic"}],
        "ppo": to_dict(PPO),
        "episodes": 2,
        "episode_steps": PPO.episode_steps,
        "set_file": str(set_file),
        "out": str(out),
        "workers": 1,
        **kw,
    }
    return from_dict(ObjectivesConfig, data)


def _alone(set_file: Path, cfg: ObjectivesConfig, name: str) -> tuple[BatchedPPO, CISPPO]:
    """The agent of objective ``name`` trained alone: batched (one seed) and by SB3."""
    from plantsim.invariance import load_set

    rcis = load_set(set_file, CSTR_SPEC, robust=True)
    obj = next(a for a in cfg.agents if a.name == name)
    env, _ = objectives._env_for(obj, rcis.polytope, cfg.episode_steps)

    def venv() -> CISVecEnv:
        return CISVecEnv(cstr_batch(PPO.n_envs), rcis.polytope, env, obj.build(CSTR_SPEC))

    batched = BatchedPPO(venv(), CSTR_SPEC, PPO, [PPO.seed])
    batched.train(PPO.episodes)
    sb3 = CISPPO(venv(), CSTR_SPEC, PPO)
    sb3.train(PPO.episodes)
    return batched, sb3


@pytest.mark.slow
def test_the_study_trains_all_agents_in_one_batched_task(set_file: Path, tmp_path: Path) -> None:
    assert ObjectivesConfig().trainer == "batched"  # the default
    cfg = _cfg(set_file, tmp_path, mpc=False)
    folder = objectives.main(cfg)
    runs = folder / "runs"
    assert sorted(p.name for p in runs.glob("*.json")) == ["agents-batched.json"]
    task = read_json(runs / "agents-batched.json")
    assert task["fn"] == "studies.objectives:train_objective_agents"
    trained = {r["name"]: r for r in task["result"]["agents"]}
    assert set(trained) == {"regular", "economic"}
    for name, r in trained.items():
        assert r["trained_together"] == ["regular", "economic"]
        batched, sb3 = _alone(set_file, cfg, name)
        saved = CISPPO.load(runs / f"agent-{name}", CSTR_SPEC)
        # trained with the other objective's agent = trained alone, bit for bit
        assert saved.parameters_digest() == batched.parameters_digest(0) == r["policy_digest"]
        # and SB3's PPO for that objective, to float32 rounding
        sd, ref = saved.model.policy.state_dict(), sb3.model.policy.state_dict()
        assert max(float((sd[k] - ref[k]).abs().max()) for k in sd) <= 1e-5
    res = read_json(folder / "results.json")
    assert (
        res["controllers"]["economic"]["training"]["policy_digest"]
        == trained["economic"]["policy_digest"]
    )
    # a rerun reuses the task
    again = objectives._train_agents(cfg, _envs(cfg, set_file), _digest(set_file), folder)
    assert {k: v["policy_digest"] for k, v in again.items()} == {
        k: v["policy_digest"] for k, v in trained.items()
    }


def _envs(cfg: ObjectivesConfig, set_file: Path) -> dict:
    from plantsim.invariance import load_set

    Rr = load_set(set_file, CSTR_SPEC, robust=True).polytope
    return {a.name: objectives._env_for(a, Rr, cfg.episode_steps) for a in cfg.agents}


def _digest(set_file: Path) -> str:
    import hashlib

    return hashlib.sha256(Path(set_file).read_bytes()).hexdigest()


@pytest.mark.slow
def test_sb3_per_agent_training_stays_a_setting(set_file: Path, tmp_path: Path) -> None:
    cfg = _cfg(set_file, tmp_path, trainer="sb3", agents=[{"name": "economic"}])
    trained = objectives._train_agents(cfg, _envs(cfg, set_file), _digest(set_file), tmp_path)
    assert sorted(p.name for p in (tmp_path / "runs").glob("*.json")) == ["agent-economic.json"]
    _, sb3 = _alone(set_file, cfg, "economic")
    assert trained["economic"]["policy_digest"] == sb3.parameters_digest()  # SB3 itself
    with pytest.raises(ConfigError, match="trainer 'jax' is not valid"):
        replace(cfg, trainer="jax")
    _ = ObjectiveConfig  # the agents' type (constructed from dicts above)
