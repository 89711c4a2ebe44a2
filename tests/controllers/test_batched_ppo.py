"""Tests of controllers.batched: SB3's PPO to rounding, seeds independent, SB3 exports."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import RolloutBuffer
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from controllers.batched import BatchedPPO, Rollout, compute_gae, resolve_mlp
from controllers.batched import mlp as mlp_mod
from controllers.batched.mlp import StackedMLP
from controllers.batched.optim import FlatAdam, ppo_loss_grads
from controllers.ppo import CISPPO, RewardNormalizer
from controllers.ppo_config import PPOConfig
from controllers.reward_scale import ReturnScale
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.envs import CISVecEnv
from plantsim.spec import Box, PlantSpec
from plantsim.transitions import scale_state
from tests.standins import LinearBatch, band_polytope

TINY = PPOConfig(episodes=8, episode_steps=20, n_envs=2, batch_size=20, n_epochs=2, seed=3)
ENV = EnvConfig(episode_steps=20)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Torch on one thread, as in the sweep workers: SB3's initial weights (CISPPO's here) depend
    on the thread count they are built with; BatchedPPO always builds on one."""
    before = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(before)


def test_initial_weights_do_not_depend_on_the_callers_thread_count() -> None:
    th.set_num_threads(2)
    first = _trainer([3, 4])
    th.set_num_threads(1)
    assert [first.parameters_digest(j) for j in range(2)] == [
        _trainer([s]).parameters_digest(0) for s in (3, 4)
    ]
    assert th.get_num_threads() == 1  # the caller's setting is left as it was


def _venv(n: int, fmu: bool = False) -> CISVecEnv:
    if fmu:
        from plantsim.fmu_plant import cstr_batch

        return CISVecEnv(cstr_batch(n), band_polytope(), ENV)
    return CISVecEnv(LinearBatch(n), band_polytope(), ENV)


def _trainer(
    seeds: list[int], cfg: PPOConfig = TINY, fmu: bool = False, mlp: str = "auto"
) -> BatchedPPO:
    return BatchedPPO(_venv(len(seeds) * cfg.n_envs, fmu), CSTR_SPEC, cfg, seeds, mlp=mlp)


needs_c = pytest.mark.skipif(
    mlp_mod._mlp_fast is None, reason="controllers._mlp_fast is not built (pip install -e .)"
)
MLPS = [pytest.param("c", marks=needs_c), "torch"]
# every instruction-set path of the C kernels this CPU runs (the generic one always)
C_PATHS = list(mlp_mod._mlp_fast.paths()) if mlp_mod._mlp_fast is not None else []


def _max_diff(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> float:
    assert set(a) == set(b)
    return max(float((a[k] - b[k]).abs().max()) for k in a)


class _Idle(gym.Env):
    """An env that only has spaces (for trainers fed rollouts directly)."""

    def __init__(self, n_x: int, n_u: int) -> None:
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (n_x,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (n_u,), np.float32)


def _idle_venv(spec: PlantSpec, n: int) -> VecEnv:
    return DummyVecEnv([lambda: _Idle(spec.n_x, spec.n_u) for _ in range(n)])


SPEC_2U = PlantSpec(  # three states, two inputs: exercises the n_u > 1 paths
    name="three-two",
    state_names=("a", "b", "c"),
    state_units=("-", "-", "-"),
    input_names=("u1", "u2"),
    input_units=("-", "-"),
    disturbance_names=("w",),
    disturbance_units=("-",),
    X=Box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    U=Box((0.0, 0.0), (1.0, 1.0)),
    W=Box((0.0,), (0.0,)),
    dt=1.0,
)


def _sb3_buffer(model: PPO, n_steps: int, n_envs: int, seed: int) -> RolloutBuffer:
    """A full SB3 rollout buffer of synthetic transitions, filled by SB3's own policy and GAE."""
    rng = np.random.default_rng(seed)
    buf = RolloutBuffer(
        n_steps,
        model.observation_space,
        model.action_space,
        device="cpu",
        gamma=model.gamma,
        gae_lambda=model.gae_lambda,
        n_envs=n_envs,
    )
    n_x = model.observation_space.shape[0]
    for t in range(n_steps):
        obs = rng.uniform(-1, 1, (n_envs, n_x)).astype(np.float32)
        with th.no_grad():
            actions, values, log_probs = model.policy(th.as_tensor(obs))
        rewards = rng.normal(0.0, 3.0, n_envs).astype(np.float32)
        starts = (rng.random(n_envs) < 0.1) | (t == 0)
        buf.add(obs, actions.numpy(), rewards, starts.astype(np.float32), values, log_probs)
    last = th.as_tensor(rng.uniform(-1, 1, (n_envs, n_x)).astype(np.float32))
    with th.no_grad():
        last_values = model.policy.predict_values(last)
    buf.compute_returns_and_advantage(last_values=last_values, dones=rng.random(n_envs) < 0.2)
    return buf


# -- one update equals SB3's ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("spec", "cfg"),
    [
        (CSTR_SPEC, TINY),  # two minibatches, two epochs, the paper's lr
        # a truncated last minibatch (40 = 15 + 15 + 10), entropy bonus, clipping active
        (CSTR_SPEC, replace(TINY, batch_size=15, n_epochs=6, learning_rate=3e-3, ent_coef=0.01)),
        (SPEC_2U, replace(TINY, batch_size=15, n_epochs=3, net_arch=(16, 8))),
        # a last minibatch of one sample (40 = 3 x 13 + 1): no advantage normalization
        (CSTR_SPEC, replace(TINY, batch_size=13, n_epochs=2, net_arch=(8,))),
    ],
)
def test_one_update_from_the_same_data_gives_sb3s_weights(spec: PlantSpec, cfg: PPOConfig) -> None:
    sb3 = CISPPO(None, spec, cfg)
    model = sb3.model
    model.set_logger(configure(None, []))
    buf = _sb3_buffer(model, cfg.episode_steps, cfg.n_envs, seed=11)
    trainer = BatchedPPO(_idle_venv(spec, cfg.n_envs), spec, cfg, [cfg.seed])
    trainer.set_policy_state(0, model.policy.state_dict())  # the same initial weights
    assert _max_diff(trainer.policy_state(0), model.policy.state_dict()) == 0.0
    rollout = Rollout.from_buffers([buf])  # copies, before SB3's get() flattens the buffer
    # the same minibatch order: SB3 shuffles with numpy's global generator
    np.random.seed(2024)  # noqa: NPY002
    trainer.permutation_streams[0].set_state(np.random.get_state())  # noqa: NPY002
    model.rollout_buffer = buf
    model.train()
    trainer.update(rollout)
    if cfg.learning_rate > 1e-3:  # the case meant to clip did clip
        assert model.logger.name_to_value["train/clip_fraction"] > 0
    assert _max_diff(trainer.policy_state(0), model.policy.state_dict()) <= 1e-5
    # and the optimizer state SB3 would continue from
    ours = trainer.agent(0).model.policy
    for (name, p), q in zip(model.policy.named_parameters(), ours.parameters(), strict=True):
        a, b = model.policy.optimizer.state[p], ours.optimizer.state[q]
        assert float(a["step"]) == float(b["step"]), name
        for key in ("exp_avg", "exp_avg_sq"):
            # sums in another order differ by rounding of the *terms*: an entry that cancels to
            # near zero keeps an error of about eps times the tensor's scale, not of itself
            scale = float(a[key].abs().max())
            np.testing.assert_allclose(b[key], a[key], rtol=1e-4, atol=1e-6 * scale, err_msg=name)


def test_gae_is_sb3s_bit_for_bit() -> None:
    model = CISPPO(None, CSTR_SPEC, TINY).model
    buf = _sb3_buffer(model, 20, 3, seed=5)
    dones = np.array([True, False, False])
    last = np.array([0.3, -1.2, 2.0], np.float32)
    buf.compute_returns_and_advantage(last_values=th.as_tensor(last), dones=dones)
    adv, ret = compute_gae(
        buf.rewards, buf.values, buf.episode_starts, last, dones, model.gamma, model.gae_lambda
    )
    assert np.array_equal(adv, buf.advantages) and np.array_equal(ret, buf.returns)


class _Rewards(VecEnv):
    """Replays given rewards and dones (to drive RewardNormalizer)."""

    def __init__(self, rewards: np.ndarray, dones: np.ndarray) -> None:
        space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        super().__init__(rewards.shape[1], space, space)
        self.r, self.d, self.k = rewards, dones, 0

    def reset(self) -> Any:
        return np.zeros((self.num_envs, 1), np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        pass

    def step_wait(self) -> Any:
        k, self.k = self.k, self.k + 1
        obs = np.zeros((self.num_envs, 1), np.float32)
        return obs, self.r[k], self.d[k], [{} for _ in range(self.num_envs)]

    def close(self) -> None:
        pass

    def get_attr(self, *a: Any, **k: Any) -> Any:
        return [None] * self.num_envs

    def set_attr(self, *a: Any, **k: Any) -> Any:
        raise NotImplementedError

    def env_method(self, *a: Any, **k: Any) -> Any:
        raise NotImplementedError

    def env_is_wrapped(self, *a: Any, **k: Any) -> Any:
        return [False] * self.num_envs


def test_reward_scaling_is_reward_normalizers_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    S, n, T = 3, 10, 60
    rewards = np.where(rng.random((T, S, n)) < 0.8, 10_000.0, -1_000.0).astype(np.float32)
    dones = np.zeros((T, S, n), bool)
    dones[19::20] = True
    dones[7, 1, 3] = True
    ours = ReturnScale(S, n, 0.99)
    theirs = [RewardNormalizer(_Rewards(rewards[:, j], dones[:, j]), 0.99) for j in range(S)]
    for w in theirs:
        w.reset()
    for t in range(T):
        got = ours(rewards[t], dones[t])
        for j, w in enumerate(theirs):
            _, want, _, _ = w.step(np.zeros((n, 1), np.float32))
            assert got.dtype == want.dtype and np.array_equal(got[j], want), (t, j)
    for j, w in enumerate(theirs):
        assert (ours.mean[j], ours.var[j], ours.count[j]) == (
            w.scale.mean[0],
            w.scale.var[0],
            w.scale.count[0],
        )


def test_loss_gradients_are_autograds_of_sb3s_loss() -> None:
    g = th.Generator().manual_seed(0)
    S, B, n_u = 3, 40, 2
    cfg = replace(TINY, ent_coef=0.01)
    mean = th.randn(S, B, n_u, generator=g)
    values = th.randn(S, B, generator=g)
    log_std = 0.3 * th.randn(S, 1, n_u, generator=g)
    actions = mean + th.randn(S, B, n_u, generator=g)
    adv = th.randn(S, B, generator=g)
    returns = th.randn(S, B, generator=g)
    std = th.ones_like(mean) * log_std.exp()
    lp = -((actions - mean) ** 2) / (2 * std**2) - std.log() - math.log(math.sqrt(2 * math.pi))
    # ratios: exactly 1 (ties of the two surrogate terms), inside and outside the clip range
    shift = th.tensor([0.0, 0.05, -0.05, 0.5, -0.5])[th.arange(B) % 5]
    old = lp.sum(-1).detach() + shift

    m, v, s = (t.clone().requires_grad_(True) for t in (mean, values, log_std))
    std = th.ones_like(m) * s.exp()
    log_prob = (
        -((actions - m) ** 2) / (2 * std**2) - std.log() - math.log(math.sqrt(2 * math.pi))
    ).sum(-1)
    a = (adv - adv.mean(1, keepdim=True)) / (adv.std(1, keepdim=True) + 1e-8)
    ratio = th.exp(log_prob - old)
    pg = -th.min(a * ratio, a * th.clamp(ratio, 0.8, 1.2)).mean(1)
    ent = -(0.5 + 0.5 * math.log(2 * math.pi) + th.log(std)).sum(-1).mean(1)
    loss = pg + cfg.ent_coef * ent + cfg.vf_coef * ((returns - v) ** 2).mean(1)
    want = th.autograd.grad(loss.sum(), (m, v, s))
    got = ppo_loss_grads(mean, values, log_std, actions, old, adv, returns, cfg)
    for w, x in zip(want, got, strict=True):
        assert w.shape == x.shape
        assert th.allclose(x, w, rtol=1e-5, atol=1e-7), float((x - w).abs().max())


def test_adam_is_torchs_bit_for_bit() -> None:
    g = th.Generator().manual_seed(1)
    p = th.randn(300, generator=g)
    q = p.clone().requires_grad_(True)
    opt = th.optim.Adam([q], lr=1e-3, eps=1e-5)
    grad = th.zeros(300)
    ours = FlatAdam(p, grad, 1e-3)
    for _ in range(5):
        grad.copy_(th.randn(300, generator=g))
        q.grad = grad.clone()
        opt.step()
        ours.step()
        assert th.equal(p, q.detach())
    assert th.equal(ours.exp_avg_sq, opt.state[q]["exp_avg_sq"])


# -- training --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "env",
    [ENV, EnvConfig(episode_steps=20, state_reset="none")],  # truncations; also terminations
)
def test_training_tracks_cisppo_from_the_same_seed(env: EnvConfig) -> None:
    # same initial weights, noise, minibatch order, env seeds, reward scale and truncation
    # bootstrap as SB3's: after four updates the weights agree to rounding, the scores exactly
    cfg = replace(TINY, episodes=8)
    sb3 = CISPPO(CISVecEnv(LinearBatch(2), band_polytope(), env), CSTR_SPEC, cfg)
    trainer = BatchedPPO(CISVecEnv(LinearBatch(2), band_polytope(), env), CSTR_SPEC, cfg, [3])
    assert _max_diff(trainer.policy_state(0), sb3.model.policy.state_dict()) == 0.0
    scores = trainer.train(8)[0]
    assert scores == sb3.train(8)
    if env.state_reset == "none":  # the case meant to terminate did: more, shorter episodes
        assert len(scores) > 8
    assert _max_diff(trainer.policy_state(0), sb3.model.policy.state_dict()) <= 1e-6


@pytest.mark.parametrize("mlp", MLPS)
@pytest.mark.parametrize("fmu", [False, True])
def test_seeds_trained_together_equal_the_seeds_trained_apart(fmu: bool, mlp: str) -> None:
    together = _trainer([3, 4, 9], fmu=fmu, mlp=mlp)
    assert together.mlp == mlp
    scores = together.train(8)
    for j, s in enumerate([3, 4, 9]):
        alone = _trainer([s], fmu=fmu, mlp=mlp)
        assert alone.train(8)[0] == scores[j]
        assert alone.parameters_digest(0) == together.parameters_digest(j)  # bit for bit
        a, b = alone.agent(0), together.agent(j)
        assert a.reward_scale() == b.reward_scale()
    assert len({together.parameters_digest(j) for j in range(3)}) == 3


def test_a_k_episode_checkpoint_equals_a_k_episode_run() -> None:
    long, short = _trainer([5, 6]), _trainer([5, 6])
    long.train(4)
    at_4 = [long.parameters_digest(j) for j in range(2)]
    long.agent(1)  # exporting does not disturb training
    long.train(4)
    short.train(4)
    assert [short.parameters_digest(j) for j in range(2)] == at_4
    once = _trainer([5, 6])
    once.train(8)
    assert [once.parameters_digest(j) for j in range(2)] == [
        long.parameters_digest(j) for j in range(2)
    ]
    assert once.episode_scores == long.episode_scores
    assert once.episodes_done == long.episodes_done == 8


def test_global_random_state_is_left_alone() -> None:
    th.manual_seed(123)
    np.random.seed(123)  # noqa: NPY002
    before = th.get_rng_state(), np.random.get_state()[1].copy()  # noqa: NPY002
    trainer = _trainer([0, 1])
    trainer.train(2)
    trainer.agent(0)
    assert th.equal(th.get_rng_state(), before[0])
    assert np.array_equal(np.random.get_state()[1], before[1])  # noqa: NPY002


def test_progress_reports_every_finished_episode() -> None:
    trainer = _trainer([0, 1])
    seen: list[int] = []
    scores = trainer.train(4, on_episodes=seen.append)
    assert sum(seen) == 8 and [len(s) for s in scores] == [4, 4]


# -- export ----------------------------------------------------------------------------------------
def test_trained_agents_save_as_sb3_zips_that_load_and_act_identically(tmp_path: Path) -> None:
    trainer = _trainer([7, 8])
    trainer.train(4)
    x = np.array([[0.5, 350.0], [0.3, 352.0], [0.8, 346.5]])
    obs = scale_state(x, CSTR_SPEC.X)
    ours = trainer.act_batch(x)
    for j in range(2):
        agent = trainer.agent(j)
        assert agent.parameters_digest() == trainer.parameters_digest(j)
        assert agent.episode_scores == trainer.episode_scores[j]
        folder = agent.save(tmp_path / f"agent-{j}")
        plain = PPO.load(folder / "policy.zip", device="cpu")
        loaded = CISPPO.load(folder, CSTR_SPEC)
        assert loaded.parameters_digest() == trainer.parameters_digest(j)
        assert loaded.episodes_done == 4 and loaded.reward_scale() == agent.reward_scale()
        u = agent.act_batch(x)
        assert np.array_equal(loaded.act_batch(x), u)
        a_plain, _ = plain.predict(obs, deterministic=True)
        with th.no_grad():
            a_ours = loaded.model.policy._predict(th.as_tensor(obs), deterministic=True)
        assert np.array_equal(a_plain, a_ours.numpy())
        np.testing.assert_allclose(ours[j], u, rtol=0, atol=1e-4)  # K; float32 rounding only
        # the Adam state travels in the zip: the loaded agent retrains from where it stopped
        state = loaded.model.policy.optimizer.state
        assert len(state) == len(list(loaded.model.policy.parameters()))
        loaded.update(x, u, [10_000.0] * 3, x)


def test_set_policy_state_round_trips() -> None:
    trainer = _trainer([0, 1])
    other = CISPPO(None, CSTR_SPEC, replace(TINY, seed=42)).model.policy.state_dict()
    trainer.set_policy_state(1, other)
    assert _max_diff(trainer.policy_state(1), other) == 0.0
    assert trainer.parameters_digest(0) != trainer.parameters_digest(1)


# -- errors ----------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("seeds", "n", "match"),
    [
        ([], 0, "at least one seed"),
        ([0, -1], 4, r"non-negative integers, got -1"),
        ([0, True], 4, "non-negative integers, got True"),
        ([0, 1.5], 4, "non-negative integers, got 1.5"),
        ([0, 1], 3, r"3 instances but 2 seeds x PPOConfig.n_envs = 2 need 4"),
    ],
)
def test_bad_seeds_or_env_size(seeds: list[Any], n: int, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        BatchedPPO(_venv(max(n, 1)), CSTR_SPEC, TINY, seeds)


def test_bad_arguments_name_the_value() -> None:
    trainer = _trainer([0, 1])
    with pytest.raises(ConfigError, match="multiple of n_envs = 2, got 3"):
        trainer.train(3)
    with pytest.raises(ConfigError, match="got -2"):
        trainer.train(-2)
    with pytest.raises(IndexError, match=r"agent index 2 is out of range 0..1"):
        trainer.agent(2)
    with pytest.raises(ValueError, match="do not match the network"):
        trainer.set_policy_state(0, {"log_std": th.zeros(1)})
    bad = trainer.policy_state(0)
    bad["log_std"] = th.zeros(3)
    with pytest.raises(ValueError, match=r"log_std has shape \(3,\), expected \(1,\)"):
        trainer.set_policy_state(0, bad)
    with pytest.raises(ConfigError, match="do not fit plant 'three-two'"):
        BatchedPPO(_venv(2), SPEC_2U, TINY, [0])
    with pytest.raises(ConfigError, match="without RewardNormalizer"):
        BatchedPPO(RewardNormalizer(_venv(2), 0.99), CSTR_SPEC, TINY, [0])
    empty = RolloutBuffer(4, _Idle(2, 1).observation_space, _Idle(2, 1).action_space, "cpu")
    with pytest.raises(ValueError, match="must be full"):
        Rollout.from_buffers([empty])
    wrong = Rollout.empty(20, 3, 2, 2, 1)
    with pytest.raises(ValueError, match=r"expected \(T, 2, n_envs, 2\) for 2 agents"):
        trainer.update(wrong)


# -- agents with different rewards in one trainer -------------------------------------------------
def _reward_venv(n: int, r1: float) -> CISVecEnv:
    from plantsim.transitions import ConstantReward

    return CISVecEnv(LinearBatch(n), band_polytope(), ENV, reward_in=ConstantReward(r1))


def test_concatenated_envs_train_each_agent_as_alone() -> None:
    from controllers.batched import ConcatVecEnv

    n, r1s = TINY.n_envs, (10_000.0, 3_000.0, 500.0)  # three objectives, one seed (paired)
    env = ConcatVecEnv([_reward_venv(n, r) for r in r1s])
    together = BatchedPPO(env, CSTR_SPEC, TINY, [3, 3, 3])
    scores = together.train(8)
    for j, r in enumerate(r1s):
        alone = BatchedPPO(_reward_venv(n, r), CSTR_SPEC, TINY, [3])
        assert alone.train(8)[0] == scores[j]
        assert alone.parameters_digest(0) == together.parameters_digest(j)  # bit for bit
    # the rewards differ, so the agents do, although seed and initial states are the same
    assert len({together.parameters_digest(j) for j in range(3)}) == 3
    assert len({tuple(s) for s in scores}) == 3


def test_concatenated_envs_need_equal_spaces() -> None:
    from controllers.batched import ConcatVecEnv

    with pytest.raises(ConfigError, match="at least one"):
        ConcatVecEnv([])
    other = _idle_venv(SPEC_2U, 2)
    with pytest.raises(ConfigError, match="same spaces"):
        ConcatVecEnv([_reward_venv(2, 1.0), other])


# -- snapshots ------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmu", [False, True])
def test_a_restored_snapshot_continues_the_run_exactly(fmu: bool) -> None:
    import pickle

    whole = _trainer([5, 6], fmu=fmu)
    whole.train(8)
    first = _trainer([5, 6], fmu=fmu)
    first.train(4)
    snap = pickle.loads(pickle.dumps(first.snapshot()))  # as written to and read from disk
    resumed = _trainer([5, 6], fmu=fmu)
    resumed.restore(snap)
    assert resumed.episodes_done == 4
    resumed.train(4)
    assert [resumed.parameters_digest(j) for j in range(2)] == [
        whole.parameters_digest(j) for j in range(2)
    ]
    assert resumed.episode_scores == whole.episode_scores
    a, b = resumed.agent(1), whole.agent(1)
    assert a.reward_scale() == b.reward_scale()


def test_snapshots_of_concatenated_envs_and_their_errors() -> None:
    from controllers.batched import ConcatVecEnv

    def make() -> BatchedPPO:
        env = ConcatVecEnv([_reward_venv(2, 10_000.0), _reward_venv(2, 500.0)])
        return BatchedPPO(env, CSTR_SPEC, TINY, [3, 3])

    whole, first = make(), make()
    whole.train(6)
    first.train(2)
    resumed = make()
    resumed.restore(first.snapshot())
    resumed.train(4)
    assert [resumed.parameters_digest(j) for j in range(2)] == [
        whole.parameters_digest(j) for j in range(2)
    ]
    with pytest.raises(ConfigError, match="fresh trainer"):
        whole.restore(first.snapshot())
    with pytest.raises(ConfigError, match="seeds"):
        _trainer([1, 2]).restore(first.snapshot())
    ending = BatchedPPO(  # episodes that terminate early: instances end rollouts mid-episode
        CISVecEnv(LinearBatch(4), band_polytope(), replace(ENV, state_reset="none")),
        CSTR_SPEC,
        TINY,
        [3, 4],
    )
    ending.train(4)
    with pytest.raises(ConfigError, match="start of an episode"):
        ending.snapshot()


# -- the C kernels of the stacked MLPs -----------------------------------------------------------
@needs_c
@pytest.mark.parametrize(
    ("S", "B", "hidden", "n_u"),
    [
        (1, 500, (64, 64), 1),  # the paper's nets, a full minibatch
        (3, 7, (16, 32), 1),  # fewer rows than a tile; a 2-vector column block
        (2, 13, (48,), 1),  # one hidden layer, 3 vectors, 3 remainder rows
        (2, 10, (64, 64, 64), 1),  # three hidden layers (the rollout's batch size)
        (2, 9, (80, 64), 2),  # a 64 + 16 column split, two inputs (value head rows 1: zero)
    ],
)
@pytest.mark.parametrize("path", C_PATHS)
def test_c_kernels_equal_the_torch_stack_to_rounding(
    S: int, B: int, hidden: tuple[int, ...], n_u: int, path: str
) -> None:
    nets = {}
    for mlp in ("torch", "c"):
        net = StackedMLP(S, 2, hidden, n_u, mlp, path if mlp == "c" else None)
        th.manual_seed(0)
        net.flat.normal_(0.0, 0.3)  # weights large enough that tanh saturates somewhere
        nets[mlp] = net
    g = th.Generator().manual_seed(1)
    obs = th.randn(S, B, 2, generator=g) * 2.0
    g_mean, g_values = th.randn(S, B, n_u, generator=g), th.randn(S, B, generator=g)
    g_log_std = th.randn(S, 1, n_u, generator=g)
    out = {}
    for mlp, net in nets.items():
        mean, values = net.forward(obs)
        out[mlp] = (mean.clone(), values.clone(), [h.clone() for h in net._last.h])
        net.backward(g_mean, g_values, g_log_std)
    (m_t, v_t, h_t), (m_c, v_c, h_c) = out["torch"], out["c"]
    assert (m_c - m_t).abs().max() <= 2e-6 and (v_c - v_t).abs().max() <= 2e-6
    assert all((a - b).abs().max() <= 2e-6 for a, b in zip(h_c, h_t, strict=True))
    for gc, gt in zip(nets["c"].grads(), nets["torch"].grads(), strict=True):
        scale = float(gt.abs().max())
        assert float((gc - gt).abs().max()) <= 2e-6 * scale
    # a one-off batch size (cache=False) gets its own plan, same numbers
    again = nets["c"].forward(obs, cache=False)[0]
    assert th.equal(again, m_c)
    assert mlp_mod._mlp_fast.path_of(nets["c"]._last.plan) == path


@needs_c
@pytest.mark.parametrize("path", C_PATHS)
def test_each_c_path_trains_seeds_together_as_apart(
    path: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    # bit for bit holds within one path (one binary, one instruction set)
    monkeypatch.setenv(mlp_mod.MLP_PATH_ENV, path)
    together = _trainer([3, 4], mlp="c")
    assert together.mlp_path == path
    scores = together.train(4)
    alone = _trainer([4], mlp="c")
    assert alone.train(4)[0] == scores[1]
    assert alone.parameters_digest(0) == together.parameters_digest(1)


@needs_c
def test_c_paths_are_chosen_from_the_cpu(monkeypatch: pytest.MonkeyPatch) -> None:
    paths = mlp_mod._mlp_fast.paths()
    assert paths[-1] == "generic" and set(paths) <= {"avx512", "avx2", "generic"}
    monkeypatch.delenv(mlp_mod.MLP_PATH_ENV, raising=False)
    assert mlp_mod.default_mlp_path() == paths[0]  # the fastest this CPU runs
    # auto takes the C kernels only on a path known to beat torch
    want = "c" if paths[0] in mlp_mod.C_FASTER_THAN_TORCH else "torch"
    assert resolve_mlp("auto", (64, 64)) == want
    monkeypatch.setenv(mlp_mod.MLP_PATH_ENV, "generic")
    assert mlp_mod.default_mlp_path() == "generic"
    assert resolve_mlp("auto", (64, 64)) == "torch"  # generic is slower than torch
    assert resolve_mlp("c", (64, 64)) == "c"  # asked for explicitly, it runs
    monkeypatch.setenv(mlp_mod.MLP_PATH_ENV, "sse9")
    with pytest.raises(ConfigError, match="PLANTSIM_MLP_PATH='sse9' is not a path"):
        mlp_mod.default_mlp_path()
    with pytest.raises(ValueError, match="unknown C kernels' path 'sse9'; built: "):
        StackedMLP(1, 2, (16,), 1, "c", "sse9").forward(th.zeros(1, 3, 2))
    for missing in {"avx512", "avx2"} - set(paths):  # built, but this CPU cannot run it
        with pytest.raises(ValueError, match=f"path '{missing}' needs instructions this CPU"):
            StackedMLP(1, 2, (16,), 1, "c", missing).forward(th.zeros(1, 3, 2))


@needs_c
def test_c_and_torch_backends_train_alike() -> None:
    # same seeds and data stream: the scores equal, the weights to rounding after four updates
    c, t = _trainer([3, 4], mlp="c"), _trainer([3, 4], mlp="torch")
    assert c.train(8) == t.train(8)
    for j in range(2):
        assert _max_diff(c.policy_state(j), t.policy_state(j)) <= 1e-6


def test_mlp_backend_choice() -> None:
    assert resolve_mlp("torch", (64, 64)) == "torch"
    assert resolve_mlp("auto", (16, 8)) == "torch"  # 8 is not a multiple of 16
    if mlp_mod._mlp_fast is not None:
        assert resolve_mlp("c", (32,)) == "c"
    with pytest.raises(ConfigError, match="net_arch \\(16, 8\\) has a hidden size"):
        resolve_mlp("c", (16, 8))
    with pytest.raises(ConfigError, match="mlp must be one of auto, c, torch, got 'gpu'"):
        resolve_mlp("gpu", (64, 64))
