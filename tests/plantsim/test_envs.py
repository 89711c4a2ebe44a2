"""Tests of plantsim.envs: gymnasium API, the paper's CIS options, and VecEnv == N single envs."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv

from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.envs import CISEnv, CISVecEnv, StepInfos
from plantsim.sets import Polytope
from plantsim.spec import Box
from plantsim.transitions import scale_action, scale_state, unscale_action
from tests.standins import LinearBatch, LinearPlant, band_polytope


def test_check_env_with_and_without_cis() -> None:
    check_env(CISEnv(LinearPlant(), band_polytope()), skip_render_check=True)
    check_env(CISEnv(LinearPlant(), CSTR_SPEC.X, EnvConfig.without_cis()), skip_render_check=True)
    check_env(
        CISEnv(LinearPlant(), band_polytope(), EnvConfig(state_reset="none")),
        skip_render_check=True,
    )


def test_scaling_round_trip() -> None:
    X, U = CSTR_SPEC.X, CSTR_SPEC.U
    np.testing.assert_allclose(scale_state([[0.0, 345.0], [1.0, 355.0]], X), [[-1, -1], [1, 1]])
    u = np.array([[285.0], [290.0], [315.0]])
    np.testing.assert_allclose(unscale_action(scale_action(u, U), U), u, atol=1e-4)
    np.testing.assert_array_equal(unscale_action([[5.0]], U), [[315.0]])  # clipped


def _rollout(env: CISEnv, seed: int, actions: np.ndarray) -> list[tuple]:
    obs, _ = env.reset(seed=seed)
    out = [tuple(obs)]
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        out.append((tuple(obs), r, term, trunc, tuple(info["x_pred"])))
        if term or trunc:
            obs, _ = env.reset()
            out.append(tuple(obs))
    return out


def test_same_seed_same_rollout() -> None:
    acts = np.random.default_rng(1).uniform(-1, 1, size=(450, 1)).astype(np.float32)
    a = _rollout(CISEnv(LinearPlant(), band_polytope()), 7, acts)
    b = _rollout(CISEnv(LinearPlant(), band_polytope()), 7, acts)
    c = _rollout(CISEnv(LinearPlant(), band_polytope()), 8, acts)
    assert a == b
    assert a != c


def test_initial_states_follow_the_option() -> None:
    S = band_polytope()
    env = CISEnv(LinearPlant(), S, EnvConfig(episode_steps=1))
    x0 = [env.reset(seed=s)[1]["x"] for s in range(200)]
    assert S.contains(np.array(x0)).all()
    env = CISEnv(LinearPlant(), S, EnvConfig(episode_steps=1, initial_states="box"))
    x0 = np.array([env.reset(seed=s)[1]["x"] for s in range(200)])
    assert not S.contains(x0).all() and CSTR_SPEC.X.contains(x0).all()


def test_reward_and_state_reset_paper_eq_28() -> None:
    S = band_polytope()
    env = CISEnv(LinearPlant(), S)
    x0 = np.array([0.55, 352.0])
    env.reset(seed=0, options={"x0": x0})
    # T_c = 315 heats the reactor; the prediction leaves the band within a few steps
    rewards, resets = [], []
    prev = x0
    for _ in range(20):
        _, r, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
        rewards.append(r)
        resets.append(info["state_reset"])
        assert not term
        if info["left_set"]:
            assert r == -1_000.0 and info["state_reset"]
            assert not S.contains(info["x_pred"])
            np.testing.assert_array_equal(info["x"], prev)  # state reset: x̂' := x̂
        else:
            assert r == 10_000.0
        prev = info["x"]
    assert 10_000.0 in rewards and -1_000.0 in rewards and any(resets)


def test_without_cis_uses_the_box_everywhere() -> None:
    # a state inside X but outside the band: with CIS it is penalized and reset, without it is not
    x0 = np.array([0.95, 350.0])
    with_cis = CISEnv(LinearPlant(), band_polytope())
    without = CISEnv(LinearPlant(), CSTR_SPEC.X, EnvConfig.without_cis())
    a = np.array([0.0], dtype=np.float32)
    for env, expected in ((with_cis, -1_000.0), (without, 10_000.0)):
        env.reset(seed=0, options={"x0": x0})
        _, r, *_ = env.step(a)
        assert r == expected


def test_pluggable_r1() -> None:
    def r1(x, u, x_next):  # e.g. a set-point objective
        return -np.abs(x_next[:, 1] - 350.0)

    env = CISEnv(LinearPlant(), band_polytope(), reward_in=r1)
    env.reset(seed=0, options={"x0": [0.6, 350.0]})
    _, r, *_, info = env.step(np.array([0.0], dtype=np.float32))
    assert r == pytest.approx(-abs(info["x_pred"][1] - 350.0))


def test_truncation_after_200_steps() -> None:
    env = CISEnv(LinearPlant(), band_polytope())
    env.reset(seed=3)
    for k in range(200):
        _, _, term, trunc, _ = env.step(env.action_space.sample())
        assert not term
        assert trunc == (k == 199)


def test_no_reset_terminates_when_x_is_left() -> None:
    env = CISEnv(LinearPlant(), band_polytope(), EnvConfig(state_reset="none"))
    env.reset(seed=0, options={"x0": [0.5, 354.0]})
    for _ in range(50):
        obs, _, term, trunc, info = env.step(np.array([1.0], dtype=np.float32))
        assert env.observation_space.contains(obs)
        if term:
            assert not CSTR_SPEC.X.contains(info["x"])
            break
    assert term


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"episode_steps": 0}, "episode_steps"),
        ({"r1": -5_000.0}, "r1 > r2"),
        ({"reward_set": "cis"}, "reward_set"),
    ],
)
def test_bad_config(kw: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        EnvConfig(**kw)


def test_bad_set_fails_fast() -> None:
    with pytest.raises(ConfigError, match="dimension"):
        CISEnv(LinearPlant(), Box((0.0,), (1.0,)))
    with pytest.raises(ConfigError, match="not inside"):
        CISEnv(LinearPlant(), Polytope.from_box(Box((0.0, 340.0), (1.0, 355.0))))


def _compare_vec_with_dummy(make_single, batch, safe_set, cfg, seed=11, steps=450) -> None:
    n = batch.n
    dummy = DummyVecEnv([lambda: make_single() for _ in range(n)])
    fast = CISVecEnv(batch, safe_set, cfg)
    dummy.seed(seed)
    fast.seed(seed)
    np.testing.assert_array_equal(dummy.reset(), fast.reset())
    rng = np.random.default_rng(0)
    for _ in range(steps):
        a = rng.uniform(-1.2, 1.2, size=(n, 1)).astype(np.float32)
        o1, r1, d1, i1 = dummy.step(a)
        o2, r2, d2, i2 = fast.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for a_, b_ in zip(i1, i2, strict=True):
            np.testing.assert_array_equal(a_["x_pred"], b_["x_pred"])
            assert a_["left_set"] == b_["left_set"] and a_["state_reset"] == b_["state_reset"]
            assert ("terminal_observation" in a_) == ("terminal_observation" in b_)
            if "terminal_observation" in a_:
                np.testing.assert_array_equal(
                    a_["terminal_observation"], b_["terminal_observation"]
                )
                assert a_["TimeLimit.truncated"] == b_["TimeLimit.truncated"]
    assert len(fast.episode_scores) == n * (steps // cfg.episode_steps)


@pytest.mark.parametrize("cis", [True, False])
def test_vec_env_equals_single_envs(cis: bool) -> None:
    S = band_polytope() if cis else CSTR_SPEC.X
    cfg = EnvConfig() if cis else EnvConfig.without_cis()
    _compare_vec_with_dummy(lambda: CISEnv(LinearPlant(), S, cfg), LinearBatch(4), S, cfg)


def test_vec_env_sb3_semantics() -> None:
    cfg = EnvConfig(episode_steps=5)
    env = CISVecEnv(LinearBatch(3), band_polytope(), cfg)
    env.seed(0)
    env.reset()
    for _ in range(5):
        obs, rew, done, infos = env.step(np.zeros((3, 1), dtype=np.float32))
    assert done.all() and all(i["TimeLimit.truncated"] for i in infos)
    assert all(i["episode"]["l"] == 5 for i in infos)
    assert [i["episode"]["r"] for i in infos] == env.episode_scores
    # the returned observation is already the next episode's first one
    assert not np.array_equal(obs, np.stack([i["terminal_observation"] for i in infos]))


def test_vec_env_equals_single_envs_on_the_fmu() -> None:
    from plantsim.fmu_plant import cstr_batch, cstr_plant

    S = band_polytope()
    cfg = EnvConfig(episode_steps=50)
    _compare_vec_with_dummy(lambda: CISEnv(cstr_plant(), S, cfg), cstr_batch(3), S, cfg, steps=120)
    check_env(CISEnv(cstr_plant(), S), skip_render_check=True)


def test_step_infos_are_built_when_read_and_behave_as_a_list() -> None:
    env = CISVecEnv(LinearBatch(4), band_polytope(), EnvConfig(episode_steps=3))
    env.seed(0)
    env.reset()
    for _ in range(3):
        obs, _, done, infos = env.step(np.full((4, 1), 0.9, dtype=np.float32))
    assert isinstance(infos, StepInfos) and len(infos) == 4 and done.all()
    # nothing but the finished instances' entries (read by the env itself) has been built
    built = [d is not None for d in infos._dicts]
    assert built == [True] * 4  # all four finished at step 3
    _, _, done, infos = env.step(np.full((4, 1), 0.9, dtype=np.float32))
    assert not done.any() and all(d is None for d in infos._dicts)
    first = infos[0]
    assert infos._dicts[0] is first and all(d is None for d in infos._dicts[1:])
    assert set(first) == {"x", "x_pred", "u", "left_set", "state_reset"}
    assert infos[0] is first and infos[-4] is first  # the same dict: changes are kept
    first["mine"] = 1
    assert infos[0]["mine"] == 1
    assert [i["u"].tolist() for i in infos] == [i["u"].tolist() for i in infos[:]]
    assert infos[1:3] == [infos[1], infos[2]] and len(list(infos)) == 4
    for bad in (4, -5):
        with pytest.raises(IndexError, match=f"info index {bad} out of range for 4"):
            infos[bad]
