"""Safety Supervisor (paper Algorithm 2): agents chosen to be unsafe never leave R on the FMU.

Every exit count here is computed from the plant's trajectory with the polytope itself,
independently of the supervisor's own bookkeeping.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from controllers.lqr import LQRController
from controllers.ppo import CISPPO, PPOConfig
from controllers.safety import CasadiPredictor, FMUModel, NominalCheck, scaled_margin
from controllers.supervisor import SafetySupervisor, SupervisorConfig
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.envs import CISVecEnv, EnvConfig
from plantsim.fmu_plant import cstr_batch, cstr_plant
from plantsim.invariance import CISConfig, CSTREnclosureModel, InvariantSet, compute_invariant_set
from plantsim.model import cstr_model
from plantsim.spec import SpecError
from studies.runner import run_closed_loop

U_LO, U_HI = CSTR_SPEC.U.lo, CSTR_SPEC.U.hi


@pytest.fixture(scope="module")
def cis() -> InvariantSet:
    # a coarse but certified CIS with its backup table (seconds to compute)
    return compute_invariant_set(CSTREnclosureModel(), CISConfig(n_cells=(32, 32), n_inputs=(13,)))


@pytest.fixture(scope="module")
def check(cis: InvariantSet) -> NominalCheck:
    return NominalCheck(FMUModel(cstr_plant()), cis.polytope)


def boundary_states(cis: InvariantSet, n_edge: int = 6) -> np.ndarray:
    """The vertices of R and points along its edges, moved 1e-9 of X inside (so they are in R)."""
    V = cis.polytope.vertices()
    c = V.mean(axis=0)
    pts = [V]
    for i in range(len(V)):
        a, b = V[i], V[(i + 1) % len(V)]
        t = np.linspace(0, 1, n_edge + 2)[1:-1, None]
        pts.append(a + t * (b - a))
    P = np.vstack(pts)
    P = P + 1e-9 * (c - P)
    assert np.all(cis.polytope.contains(P))
    return P


class ConstantAgent:
    """Always proposes the same input; updates change nothing (an agent that never learns)."""

    def __init__(self, u: float) -> None:
        self.u = np.array([u])
        self.updates = 0

    def act(self, x):
        return self.u.copy()

    def sample(self, x, n, rng):
        return np.tile(self.u, (n, 1))

    def online_update(self, x, u, r, x_next, **kw):
        self.updates += 1
        return {}


class RandomAgent(ConstantAgent):
    """Uniformly random T_c in U at every call."""

    def __init__(self, seed: int) -> None:
        super().__init__(300.0)
        self.rng = np.random.default_rng(seed)

    def act(self, x):
        return self.rng.uniform(U_LO, U_HI)

    def sample(self, x, n, rng):
        return rng.uniform(U_LO, U_HI, size=(n, 1))


class BecomesSafeAgent(ConstantAgent):
    """Proposes an unsafe input until it has been updated ``k`` times, then a given safe one."""

    def __init__(self, unsafe: float, safe: np.ndarray, k: int) -> None:
        super().__init__(unsafe)
        self.safe, self.k = safe, k

    def act(self, x):
        return self.safe.copy() if self.updates >= self.k else self.u.copy()


def exits(cis: InvariantSet, traj) -> int:
    return int((~cis.polytope.contains(traj.x)).sum())


@pytest.mark.parametrize("agent_kind", ["low", "high", "random"])
def test_unsafe_agents_never_leave_R(cis, check, agent_kind) -> None:
    agent = {"low": ConstantAgent(285.0), "high": ConstantAgent(315.0), "random": RandomAgent(3)}[
        agent_kind
    ]
    sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=2))
    plant = cstr_plant()
    starts = boundary_states(cis)
    total_exits, interventions = 0, 0
    for x0 in starts:
        traj = run_closed_loop(plant, agent, x0, 40, supervisor=sup)
        total_exits += exits(cis, traj)
        interventions += int(traj.intervened.sum())
        assert len(traj.decisions) == 40
    assert len(starts) >= 30
    assert total_exits == 0
    assert interventions > 0  # the agents were unsafe somewhere: the test is not vacuous
    # and without the supervisor the same agents do leave R from the same states
    free = sum(exits(cis, run_closed_loop(plant, agent, x0, 40)) > 0 for x0 in starts)
    assert free > 0


def test_agent_trained_without_cis_stays_in_R_and_is_updated(cis, check) -> None:
    cfg = PPOConfig(episodes=50, n_envs=10, seed=5)
    agent = CISPPO(CISVecEnv(cstr_batch(10), CSTR_SPEC.X, EnvConfig.without_cis()), CSTR_SPEC, cfg)
    agent.train(50)
    sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=3, seed=1))
    plant = cstr_plant()
    rng = np.random.default_rng(0)
    x0s = np.vstack([boundary_states(cis, 2), cis.polytope.sample(rng, 10)])
    total = 0
    for x0 in x0s:
        traj = run_closed_loop(plant, agent, x0, 30, supervisor=sup)
        total += exits(cis, traj)
    assert total == 0
    assert sup.stats.unsafe_proposals > 0 and sup.stats.updates > 0


def test_max_itr_zero_uses_only_the_backup(cis, check) -> None:
    agent = ConstantAgent(315.0)
    lqr = LQRController(cstr_model())
    sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=0), backup_controller=lqr)
    plant = cstr_plant()
    sources = set()
    for x0 in boundary_states(cis, 2):
        traj = run_closed_loop(plant, agent, x0, 30, supervisor=sup)
        assert exits(cis, traj) == 0
        sources |= {d.source for d in traj.decisions}
        assert all(d.updates == 0 for d in traj.decisions)
    assert agent.updates == 0
    assert sources <= {"agent", "backup_controller", "backup_table"}
    assert "backup_table" in sources or "backup_controller" in sources
    # without a backup controller, only the certified table
    sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=0))
    traj = run_closed_loop(plant, agent, boundary_states(cis)[0], 30, supervisor=sup)
    assert {d.source for d in traj.decisions} <= {"agent", "backup_table"}
    assert exits(cis, traj) == 0


@pytest.mark.parametrize("k", [1, 3])
def test_stub_that_becomes_safe_after_k_updates_records_k(cis, check, k) -> None:
    x = boundary_states(cis)[0]
    safe_u = cis.backup_input(x)
    unsafe = next(u for u in (285.0, 315.0) if not check.check(x, [u]).safe[0])
    agent = BecomesSafeAgent(unsafe, safe_u, k)
    d = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=5)).decide(x)
    assert (d.source, d.updates, d.tries, d.reason) == ("retrained", k, k + 1, "retrained")
    assert np.array_equal(d.u_applied, safe_u) and d.u_proposed[0] == unsafe
    assert agent.updates == k
    # with max_itr < k the backup is taken after exactly max_itr updates
    agent = BecomesSafeAgent(unsafe, safe_u, k)
    d = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=k - 1)).decide(x)
    assert d.source == "backup_table" and d.updates == k - 1 == agent.updates


class SpyPlant:
    """Counts the calls made on the plant instance the loop drives."""

    def __init__(self, plant) -> None:
        self.p, self.spec, self.calls = plant, plant.spec, {"reset": 0, "step": 0}

    def reset(self, x0):
        self.calls["reset"] += 1
        return self.p.reset(x0)

    def step(self, u, w=None):
        self.calls["step"] += 1
        return self.p.step(u, w)


def test_check_never_touches_the_plant_instance(cis, check) -> None:
    spy = SpyPlant(cstr_plant())
    agent = RandomAgent(0)
    sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=2))
    traj = run_closed_loop(spy, agent, boundary_states(cis)[3], 25, supervisor=sup)
    assert spy.calls == {"reset": 1, "step": 25}
    assert sum(d.tries for d in traj.decisions) > 25  # many checks were made, none on the plant


def test_same_seed_same_numbers(cis, check, tmp_path) -> None:
    cfg = PPOConfig(episodes=20, n_envs=10, seed=2)
    CISPPO(CISVecEnv(cstr_batch(10), cis.polytope), CSTR_SPEC, cfg).save(tmp_path / "a")

    def run() -> tuple:
        agent = CISPPO.load(tmp_path / "a", CSTR_SPEC)
        sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=3, seed=4))
        plant = cstr_plant()
        out = []
        for x0 in boundary_states(cis, 1)[:6]:
            tr = run_closed_loop(plant, agent, x0, 20, supervisor=sup)
            out.append((tr.x.copy(), [(d.source, d.updates) for d in tr.decisions]))
        return out, agent.parameters_digest(), sup.stats.updates

    a, b = run(), run()
    assert a[1] == b[1] and a[2] == b[2]
    for (xa, da), (xb, db) in zip(a[0], b[0], strict=True):
        assert np.array_equal(xa, xb) and da == db


def test_casadi_model_tolerance_covers_model_plant_disagreement(cis) -> None:
    # "x̂' in R (shrunk by the tolerance) => x' in R" on the plant, for the CasADi model
    ca_check = NominalCheck(CasadiPredictor(cstr_model()), cis.polytope)
    fmu = FMUModel(cstr_plant())
    rng = np.random.default_rng(7)
    x = cis.polytope.sample(rng, 300)
    u = rng.uniform(U_LO, U_HI, size=(300, 1))
    v = ca_check.check(x, u)
    x_plant = fmu.predict(x, u)
    gap = np.abs(scaled_margin(cis.polytope, CSTR_SPEC, x_plant) - v.margin)
    assert gap.max() < ca_check.tolerance / 5
    assert v.safe.any() and (~v.safe).any()
    assert np.all(cis.polytope.contains(x_plant[v.safe]))


def test_outside_R_is_recorded_and_warned_once(cis, check) -> None:
    lqr = LQRController(cstr_model())
    agent = ConstantAgent(300.0)
    sup = SafetySupervisor(check, agent, cis, backup_controller=lqr)
    outside = np.array([0.05, 350.0])
    assert not cis.polytope.contains(outside)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        d1, d2 = sup.decide(outside), sup.decide(outside)
    assert len([x for x in w if "outside R" in str(x.message)]) == 1
    assert d1.reason == d2.reason == "outside_set" and d1.source == "outside"
    assert np.allclose(d1.u_applied, lqr.act(outside))
    no_backup = SafetySupervisor(check, agent, cis)
    with pytest.warns(RuntimeWarning):
        d = no_backup.decide(outside)
    assert d.reason == "outside_set_agent" and np.array_equal(d.u_applied, agent.u)


def test_bad_input_and_settings_are_errors(cis, check) -> None:
    sup = SafetySupervisor(check, ConstantAgent(300.0), cis)
    with pytest.raises(SpecError, match="finite"):
        sup.decide([np.nan, 350.0])
    with pytest.raises(SpecError, match="shape"):
        sup.decide([0.5, 350.0, 1.0])
    with pytest.raises(SpecError, match="input"):
        sup.decide([0.5, 350.0], [300.0, 1.0])
    with pytest.raises(SpecError, match="shape"):
        check.check([[0.5, 350.0]], [[300.0], [301.0]])
    with pytest.raises(ConfigError, match="max_itr"):
        SupervisorConfig(max_itr=-1)
    with pytest.raises(ConfigError, match="learning_rate"):
        SupervisorConfig(learning_rate=0.0)
    with pytest.raises(ConfigError, match="n_tuples"):
        SupervisorConfig(n_tuples=0)


def test_fast_actor_matches_torch_and_sampling_is_seeded(cis) -> None:
    cfg = PPOConfig(episodes=20, n_envs=10, seed=9)
    agent = CISPPO(CISVecEnv(cstr_batch(10), cis.polytope), CSTR_SPEC, cfg)
    agent.train(20)
    x = cis.polytope.sample(np.random.default_rng(0), 200)
    fast = np.stack([agent.act(xi) for xi in x])
    assert np.max(np.abs(fast - agent.act_batch(x))) < 1e-4  # K; float32 round-off of torch
    s1 = agent.sample(x[0], 10, np.random.default_rng(1))
    s2 = agent.sample(x[0], 10, np.random.default_rng(1))
    assert np.array_equal(s1, s2) and s1.shape == (10, 1) and np.ptp(s1) > 0
    assert np.all((s1 >= U_LO) & (s1 <= U_HI))
    # an online update changes the acting policy (the fast actor's snapshot is refreshed)
    before = agent.act(x[0])
    u = agent.sample(x[0], 10, np.random.default_rng(2))
    r = np.where(u[:, 0] > before[0], 10_000.0, -1_000.0)
    agent.online_update(np.tile(x[0], (10, 1)), u, r, np.tile(x[0], (10, 1)),
                        learning_rate=1e-2, n_epochs=5)  # fmt: skip
    assert not np.array_equal(agent.act(x[0]), before)


def test_fmu_model_stepping_on_equals_a_fresh_reset(cis) -> None:
    model, fresh = FMUModel(cstr_plant()), cstr_plant()
    rng = np.random.default_rng(3)
    x = cis.polytope.sample(rng, 1)[0]
    for _ in range(30):  # a trajectory: each prediction starts where the last one ended
        u = rng.uniform(U_LO, U_HI)
        pred = model.predict(x[None], u[None])[0]
        fresh.reset(x)
        assert np.array_equal(pred, fresh.step(u))
        x = pred


def test_anchor_memories_reservoir_is_uniform_and_recent_keeps_the_last() -> None:
    from controllers.supervisor import _Memory

    res, rec = _Memory(256, 1, 1, "reservoir", [0, 1]), _Memory(256, 1, 1, "recent", [0, 2])
    for i in range(20_000):
        res.add(np.array([float(i)]), np.array([0.0]))
        rec.add(np.array([float(i)]), np.array([0.0]))
    kept = res.items()[0][:, 0]
    assert len(kept) == 256 and len(np.unique(kept)) == 256
    # a uniform sample of 0..19999: mean 10,000 with std 5,774 / sqrt(256) = 361
    assert abs(kept.mean() - 10_000) < 4 * 361
    assert np.mean(kept < 10_000) == pytest.approx(0.5, abs=0.15)
    assert sorted(rec.items()[0][:, 0]) == list(range(20_000 - 256, 20_000))
    clone = _Memory(256, 1, 1, "reservoir", [9, 9])
    clone.set_state(res.state())
    for m in (res, clone):
        m.add(np.array([-1.0]), np.array([0.0]))
    assert np.array_equal(res.items()[0], clone.items()[0])


def test_backup_inputs_become_lessons(cis, check) -> None:
    agent = ConstantAgent(315.0)
    sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=0))
    x = next(x for x in boundary_states(cis) if not check.check(x, [315.0]).safe[0])
    d = sup.decide(x)
    ax, au = sup._anchors()
    assert d.source == "backup_table"
    assert np.array_equal(ax[-1], x) and np.array_equal(au[-1], d.u_applied)
    off = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=0, lesson_size=0))
    off.decide(x)
    assert off._anchors() == (None, None)
