"""Tests of controllers.ppo: determinism, chunked == one-shot training, save/load, online update."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch as th
from stable_baselines3.common.vec_env import DummyVecEnv

from controllers.base import Controller
from controllers.ppo import CISPPO, _NumpyActor
from controllers.ppo_config import PPOConfig
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.envs import CISEnv, CISVecEnv
from plantsim.io import CorruptFileError
from plantsim.spec import PlantSpec, SpecError
from plantsim.transitions import scale_action, scale_state
from tests.standins import LinearBatch, LinearPlant, band_polytope

U_LO, U_HI = CSTR_SPEC.U.lo, CSTR_SPEC.U.hi
TINY = PPOConfig(episodes=8, episode_steps=20, n_envs=2, batch_size=20, n_epochs=2, seed=3)
ENV = EnvConfig(episode_steps=20)


def _agent(cfg: PPOConfig = TINY) -> CISPPO:
    return CISPPO(CISVecEnv(LinearBatch(cfg.n_envs), band_polytope(), ENV), CSTR_SPEC, cfg)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"episodes": -10}, "episodes must be >= 1"),
        ({"episodes": 15}, "multiple of n_envs"),
        ({"learning_rate": 0.0}, "learning_rate > 0"),
    ],
)
def test_bad_config(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        replace(PPOConfig(), **kw)


def test_paper_preset() -> None:
    cfg = PPOConfig()
    assert (cfg.episodes, cfg.episode_steps, cfg.n_envs) == (10_000, 200, 10)
    assert (cfg.learning_rate, cfg.gamma) == (1e-4, 0.99)
    assert cfg.steps_per_update == 2_000 and cfg.total_steps == 2_000_000


def test_same_seed_same_agent_and_scores() -> None:
    a, b = _agent(), _agent()
    sa, sb = a.train(8), b.train(8)
    assert sa == sb and len(sa) == 8
    assert a.parameters_digest() == b.parameters_digest()
    c = _agent(replace(TINY, seed=4))
    c.train(8)
    assert c.parameters_digest() != a.parameters_digest()


def test_chunked_training_is_the_first_episodes_of_a_longer_run() -> None:
    # the sampling-efficiency study evaluates checkpoints of one run: prove that is exact
    long, short = _agent(), _agent()
    long.train(4)
    at_4 = long.parameters_digest()
    long.train(4)
    short.train(4)
    assert short.parameters_digest() == at_4
    once = _agent()
    once.train(8)
    assert once.parameters_digest() == long.parameters_digest()
    assert once.episode_scores == long.episode_scores


def test_fast_vec_env_trains_like_dummy_vec_env() -> None:
    S = band_polytope()
    dummy = DummyVecEnv([lambda: CISEnv(LinearPlant(), S, ENV) for _ in range(2)])
    from stable_baselines3.common.vec_env import VecMonitor

    slow = CISPPO(VecMonitor(dummy), CSTR_SPEC, TINY)
    fast = _agent()
    assert slow.train(8) == fast.train(8)
    assert slow.parameters_digest() == fast.parameters_digest()


def test_reward_normalizer_is_sb3_vec_normalize_bit_for_bit() -> None:
    from stable_baselines3.common.vec_env import VecNormalize

    sb3 = VecNormalize(
        CISVecEnv(LinearBatch(2), band_polytope(), ENV), norm_obs=False, gamma=TINY.gamma
    )
    ref = CISPPO(sb3, CSTR_SPEC, replace(TINY, normalize_reward=False))
    ours = _agent()
    assert ref.train(8) == ours.train(8)
    assert ref.parameters_digest() == ours.parameters_digest()
    assert float(sb3.ret_rms.var) == float(ours._venv.scale.var[0])


def test_controller_adapter_and_save_load(tmp_path: Path) -> None:
    agent = _agent()
    agent.train(4)
    ctrl = agent.as_controller()
    assert isinstance(ctrl, Controller)
    u = ctrl.act([0.5, 350.0])
    assert u.shape == (1,) and CSTR_SPEC.U.contains(u)
    X = band_polytope().sample(np.random.default_rng(0), 50)
    agent.save(tmp_path / "agent")
    back = CISPPO.load(tmp_path / "agent", CSTR_SPEC)
    np.testing.assert_array_equal(back.act_batch(X), agent.act_batch(X))
    assert back.reward_scale() == pytest.approx(agent.reward_scale())
    assert back.episodes_done == 4


def test_load_rejects_corrupt_and_foreign(tmp_path: Path) -> None:
    agent = _agent()
    agent.save(tmp_path / "a")
    other = PlantSpec(**{**CSTR_SPEC.__dict__, "name": "other"})
    with pytest.raises(ConfigError, match="trained for plant 'cstr'"):
        CISPPO.load(tmp_path / "a", other)
    (tmp_path / "a" / "policy.zip").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(CorruptFileError):
        CISPPO.load(tmp_path / "a", CSTR_SPEC)
    (tmp_path / "a" / "agent.json").write_text('{"config": ')
    with pytest.raises(CorruptFileError):
        CISPPO.load(tmp_path / "a", CSTR_SPEC)


def test_online_update_from_a_handful_of_tuples() -> None:
    # Safety-Supervisor style: at one state an unsafe input is penalized (r2) a few times; with
    # the state reset the tuples continue from x itself
    agent = _agent()
    agent.train(4)
    x = np.array([[0.6, 352.0]] * 4)
    mode_before = agent.act_batch(x[:1])
    u_bad = mode_before + 5.0
    pol = agent.model.policy
    obs = th.as_tensor(scale_state(x[:1], CSTR_SPEC.X))
    act = th.as_tensor(scale_action(u_bad, CSTR_SPEC.U))
    with th.no_grad():
        before = pol.evaluate_actions(obs, act)[1].item()
    stats = agent.update(x, np.repeat(u_bad, 4, axis=0), np.full(4, -1_000.0), x, n_epochs=50)
    with th.no_grad():
        after = pol.evaluate_actions(obs, act)[1].item()
    assert "train/policy_gradient_loss" in stats
    assert after < before  # the penalized input became less likely
    assert agent.act_batch(x[:1])[0, 0] < mode_before[0, 0]  # the mode moved away from it
    # and an agent without a training env (e.g. loaded) can be updated the same way
    CISPPO(None, CSTR_SPEC, TINY).update(x, np.repeat(u_bad, 4, axis=0), np.full(4, -1e3), x)


def _states(n: int, seed: int) -> np.ndarray:
    """States across X and far beyond it (tanh saturated, inputs clipped)."""
    rng = np.random.default_rng(seed)
    return CSTR_SPEC.X.lo + CSTR_SPEC.X.width * rng.uniform(-3.0, 4.0, (n, CSTR_SPEC.n_x))


def test_fast_act_equals_its_numpy_reference_bit_for_bit() -> None:
    # act (Python floats, struct's float32 rounding, np.dot, in-place bias and tanh) against the
    # plain numpy arrays of act_reference, on many states
    agent = _agent()
    agent.train(4)
    with th.no_grad():  # SB3 starts the mean near 0: make it reach the clip somewhere
        agent.model.policy.action_net.weight.mul_(100.0)
    actor = agent._actor()
    X = _states(20_000, 0)
    fast = np.stack([agent.act(x) for x in X])
    ref = np.stack([actor.act_reference(x) for x in X])
    assert fast.tobytes() == ref.tobytes()
    assert 0.0 < np.mean((fast == U_LO) | (fast == U_HI)) < 1.0  # clipped and not clipped
    inside = band_polytope().sample(np.random.default_rng(1), 500)
    torch_u = agent.act_batch(inside)  # float32 torch: equal to float32 round-off
    assert np.max(np.abs(np.stack([agent.act(x) for x in inside]) - torch_u)) < 1e-3
    # an observation beyond float32's range is inf in both (numpy's cast, as SB3's)
    with np.errstate(over="ignore"):
        for x in ([1e300, 350.0], [0.5, -1e300]):
            a, b = agent.act(np.array(x)), actor.act_reference(np.array(x))
            assert a.tobytes() == b.tobytes() and np.isfinite(a).all()
        assert np.isnan(agent.act(np.array([np.nan, 350.0]))).all()
    assert agent.act([0.5, 350.0]).tobytes() == agent.act(np.array([0.5, 350.0])).tobytes()
    with pytest.raises(SpecError, match=r"shape \(2,\)"):
        agent.act([0.5, 350.0, 1.0])
    assert agent._actor() is actor  # nothing changed: the same snapshot


def test_fast_act_follows_every_change_of_the_policy_parameters() -> None:
    # the snapshot is retaken whenever a parameter changes — by an update, by load_state_dict
    # or in place from outside — and the next action is the slow path's on the new weights
    agent, other = _agent(), _agent(replace(TINY, seed=4))
    X = _states(40, 2)

    def fast() -> np.ndarray:
        return np.stack([agent.act(x) for x in X])

    def slow() -> np.ndarray:  # a snapshot of the policy as it is now
        actor = _NumpyActor(agent.model.policy, CSTR_SPEC)
        return np.stack([actor.act_reference(x) for x in X])

    first = fast()
    assert first.tobytes() == slow().tobytes()
    x0 = np.tile(X[0], (10, 1))
    u = agent.sample(X[0], 10, np.random.default_rng(2))
    r = np.where(u[:, 0] > first[0, 0], 10_000.0, -1_000.0)
    agent.online_update(x0, u, r, x0, learning_rate=1e-2, n_epochs=5)  # the supervisor's
    updated = fast()
    assert not np.array_equal(updated, first) and updated.tobytes() == slow().tobytes()
    agent.update(x0, u, r, x0, n_epochs=2)
    assert fast().tobytes() == slow().tobytes()
    agent.model.policy.load_state_dict(other.model.policy.state_dict())
    loaded = fast()
    assert loaded.tobytes() == np.stack([other.act(x) for x in X]).tobytes() == slow().tobytes()
    with th.no_grad():
        agent.model.policy.mlp_extractor.policy_net[0].weight.mul_(1.5)
    moved = fast()
    assert not np.array_equal(moved, loaded) and moved.tobytes() == slow().tobytes()
    s0 = agent.sample(X[0], 5, np.random.default_rng(0))
    with th.no_grad():
        agent.model.policy.log_std.add_(1.0)  # the std only: the mode stays, the draws move
    assert fast().tobytes() == moved.tobytes()
    assert not np.array_equal(agent.sample(X[0], 5, np.random.default_rng(0)), s0)
    agent.train(2)
    assert fast().tobytes() == slow().tobytes()
    agent.model.policy = other.model.policy  # another policy object altogether
    assert fast().tobytes() == np.stack([other.act(x) for x in X]).tobytes()


def test_env_size_mismatch_fails_fast() -> None:
    with pytest.raises(ConfigError, match="n_envs"):
        CISPPO(CISVecEnv(LinearBatch(3), band_polytope(), ENV), CSTR_SPEC, TINY)


def test_initial_weights_depend_on_the_seed_only_not_on_torch_threads() -> None:
    # SB3's orthogonal init gives other bits on 2 threads than on 1; CISPPO builds on one thread
    import torch as th

    from controllers.ppo import CISPPO
    from controllers.ppo_config import PPOConfig
    from plantsim.cstr import CSTR_SPEC

    before = th.get_num_threads()
    try:
        digests = []
        for n in (1, 2):
            th.set_num_threads(n)
            digests.append(CISPPO(None, CSTR_SPEC, PPOConfig(seed=5)).parameters_digest())
            assert th.get_num_threads() == n  # the caller's setting is left as it was
    finally:
        th.set_num_threads(before)
    assert digests[0] == digests[1]


def test_sizes_the_machine_cannot_hold_are_refused_before_any_work(monkeypatch) -> None:
    from controllers import ppo_config
    from plantsim.config import ConfigError, from_dict

    with pytest.raises(ConfigError, match=r"batch_size = 1000000000 must be <= n_envs \* "):
        from_dict(PPOConfig, {"batch_size": 10**9})
    with pytest.raises(ConfigError, match=r"needs at least [\d,.]+ GiB of memory, more than"):
        from_dict(PPOConfig, {"episodes": 10**9, "n_envs": 10**9})
    cfg = PPOConfig()
    assert cfg.memory_estimate(10) == 10 * cfg.memory_estimate() > 10 * cfg.n_envs * 48 * 1024
    # the study's tasks side by side, against what is free now
    from controllers.training import check_task_memory
    from plantsim.sweep import Task

    tasks = [
        Task(f"t{i}", "f", {"ppo": {"seed": 0}, "seeds": list(range(10))}, 1) for i in range(3)
    ]
    monkeypatch.setattr(ppo_config, "available_memory", lambda: 2.5 * cfg.memory_estimate(10))
    check_task_memory(tasks, workers=2)  # 2 tasks of 10 agents fit in 2.5 tasks' worth
    with pytest.raises(ConfigError, match=r"3 training task\(s\) side by side, the largest of 10"):
        check_task_memory(tasks, workers=3)
    monkeypatch.setattr(ppo_config, "available_memory", lambda: None)  # unknown: not refused
    check_task_memory(tasks, workers=3)
