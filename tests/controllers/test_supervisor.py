"""Safety Supervisor (paper Algorithm 2): agents chosen to be unsafe never leave R on the FMU.

Every exit count here is computed from the plant's trajectory with the polytope itself,
independently of the supervisor's own bookkeeping.
"""

from __future__ import annotations

import warnings
from dataclasses import FrozenInstanceError

import numpy as np
import pytest

from controllers.closed_loop import run_closed_loop
from controllers.lqr import LQRController
from controllers.ppo import CISPPO
from controllers.ppo_config import PPOConfig
from controllers.safety import (
    CasadiPredictor,
    FMUModel,
    NominalCheck,
    as_batch,
    scaled_margin,
)
from controllers.supervisor import SafetySupervisor, SupervisorConfig
from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.envs import CISVecEnv
from plantsim.fmu_plant import FMUError, cstr_batch, cstr_plant
from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    InvariantSet,
    OutsideSetError,
    compute_invariant_set,
)
from plantsim.model import cstr_model
from plantsim.spec import SpecError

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
    # the trajectory may leave X: the reference instance must accept such resets as the model's
    model, fresh = FMUModel(cstr_plant()), cstr_plant(allow_outside=True)
    rng = np.random.default_rng(3)
    x = cis.polytope.sample(rng, 1)[0]
    for _ in range(30):  # a trajectory: each prediction starts where the last one ended
        u = rng.uniform(U_LO, U_HI)
        pred = model.predict(x[None], u[None])[0]
        fresh.reset(x)
        assert np.array_equal(pred, fresh.step(u))
        x = pred


def test_one_pair_fast_paths_equal_the_general_ones(cis) -> None:
    # the safe step's shortcuts for one (x, u) — as_batch's views, FMUModel.predict for one row,
    # the margin's reduction, the Verdict built without its __init__ — change no value
    check = NominalCheck(FMUModel(cstr_plant()), cis.polytope)
    fresh, f = cstr_plant(allow_outside=True), check._facets
    rng = np.random.default_rng(5)
    X = cis.polytope.sample(rng, 100)
    U = rng.uniform(U_LO, U_HI, (100, 1))
    for x, u in zip(X, U, strict=True):
        v = check.check(x, u)
        fresh.reset(x)
        assert np.array_equal(v.x_pred, fresh.step(u)[None])
        margin = np.min(f.b - v.x_pred @ f.A.T, axis=-1)  # the margin as first written
        assert v.margin.tobytes() == margin.tobytes()
        assert v.safe.tolist() == [margin[0] >= check.tolerance]
        assert v.w_worst.shape == (1, CSTR_SPEC.n_w) and not v.w_worst.any()
        listed = check.check(x.tolist(), u.tolist())  # the general path
        for name in ("safe", "x_pred", "margin", "w_worst"):
            assert getattr(listed, name).tobytes() == getattr(v, name).tobytes()
        assert v.x_pred.shape == (1, 2) and v.margin.shape == (1,) and v.safe.shape == (1,)
    with pytest.raises(FrozenInstanceError):
        v.safe = np.array([False])
    # the batch path's rows are the same predictions
    assert np.array_equal(check.check(X[:5], U[:5]).x_pred, check.model.predict(X[:5], U[:5]))
    xa, ua = as_batch(CSTR_SPEC, X[0], U[0])
    assert xa.shape == (1, 2) and ua.shape == (1, 1) and np.shares_memory(xa, X[0])
    huge = np.array([1e308, 1e308])  # finite, but its sum overflows: the exact test decides
    assert np.array_equal(as_batch(CSTR_SPEC, huge, U[0])[0], huge[None])
    for bad_x, bad_u in (
        ([np.nan, 350.0], [300.0]),
        ([np.inf, 350.0], [-np.inf]),  # inf - inf: NaN
        ([0.5, 350.0], [np.inf]),
    ):
        with pytest.raises(SpecError, match="finite"):
            check.check(np.array(bad_x), np.array(bad_u))
    with pytest.raises(SpecError, match="shape"):
        check.check(np.array([0.5, 350.0, 1.0]), np.array([300.0]))
    assert as_batch(CSTR_SPEC, X[0].astype(np.float32), U[0])[0].dtype == np.float64


def test_the_safe_step_equals_its_reference_computation(cis) -> None:
    # each safe step of a closed loop, recomputed without any fast path: the agent's action by
    # the numpy reference, the prediction by a fresh FMU reset and step, the margin as written
    # first, the verdict by the tolerance
    agent = CISPPO(None, CSTR_SPEC, PPOConfig(seed=2))
    check = NominalCheck(FMUModel(cstr_plant()), cis.polytope)
    sup = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=0))
    plant, fresh, f = cstr_plant(), cstr_plant(allow_outside=True), check._facets
    counted = {"agent": 0, "other": 0}
    for x0 in cis.polytope.sample(np.random.default_rng(6), 8):
        x = plant.reset(x0)
        for _ in range(15):
            d = sup.decide(x)
            u = agent._actor().act_reference(x)
            assert d.u_proposed.tobytes() == u.tobytes()
            fresh.reset(x)
            pred = fresh.step(u)
            margin = float(np.min(f.b - pred[None] @ f.A.T, axis=-1)[0])
            if d.source == "agent":
                assert d.u_applied.tobytes() == u.tobytes()
                assert d.x_pred.tobytes() == pred.tobytes() and d.margin == margin
                assert margin >= check.tolerance
                counted["agent"] += 1
            else:
                assert margin < check.tolerance
                counted["other"] += 1
            x = plant.step(d.u_applied)
    assert counted["agent"] > 50  # mostly safe steps: the path the shortcuts are for


def test_anchor_memories_reservoir_is_uniform_and_recent_keeps_the_last() -> None:
    from controllers.supervisor.memory import _Memory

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


# -- validation: one way for every input that could reach the plant ------------------------------

# malformed proposals for the CSTR (one input, T_c) and how the Decision must name them
MALFORMED = {
    "nan": (np.array([np.nan]), "not finite"),
    "inf": (np.array([np.inf]), "not finite"),
    "-inf list": ([-np.inf], "not finite"),
    "(1, 1) nan": (np.array([[np.nan]]), "not finite"),
    "outside U high": (np.array([U_HI[0] + 10.0]), "outside U"),
    "outside U by one ulp": (np.nextafter(U_HI, np.inf), "outside U"),
    "(1, 1) outside U": ([[U_LO[0] - 1.0]], "outside U"),
    "two inputs": (np.array([300.0, 300.0]), "wrong shape (2,)"),
    "batch (2, 1)": (np.array([[300.0], [301.0]]), "wrong shape (2, 1)"),
    "empty": (np.zeros(0), "wrong shape (0,)"),
    "float32 wrong shape": (np.zeros((1, 3), np.float32), "wrong shape (1, 3)"),
    "ragged": ([[300.0], 300.0], "not real numbers"),
    "None": (None, "not real numbers"),
    "string": ("300", "not real numbers"),
    "bool": (np.array([True]), "not real numbers"),
    "complex": (np.array([300.0 + 1j]), "not real numbers"),
}


class ScriptedAgent(ConstantAgent):
    """Proposes ``proposals[k]`` after ``k`` updates (the last one from then on)."""

    def __init__(self, proposals: list) -> None:
        super().__init__(300.0)
        self.proposals = proposals

    def act(self, x):
        return self.proposals[min(self.updates, len(self.proposals) - 1)]


class SpyCheck:
    """A check that records every input handed to it (so to the model) and can be made to fail."""

    def __init__(self, inner: NominalCheck, fail_at: int | None = None) -> None:
        self.inner, self.fail_at, self.seen = inner, fail_at, []
        self.spec, self.region, self.tolerance = inner.spec, inner.region, inner.tolerance

    def check(self, x, u):
        if self.fail_at is not None and len(self.seen) >= self.fail_at:
            raise FMUError("fmi2DoStep returned fmi2Error: a stand-in failure of the model")
        self.seen.append(np.array(u, dtype=np.float64))
        return self.inner.check(x, u)

    def describe(self):
        return self.inner.describe()

    def assert_only_valid_inputs(self) -> None:
        for u in self.seen:
            u = u.reshape(-1, 1)
            assert np.all(np.isfinite(u)) and np.all((u >= U_LO) & (u <= U_HI)), u


class FixedController:
    """A stand-in backup controller that returns one given input (any object)."""

    def __init__(self, u) -> None:
        self.u, self.calls = u, 0

    def act(self, x):
        self.calls += 1
        return self.u


@pytest.fixture(scope="module")
def spot(cis, check) -> tuple[np.ndarray, float, np.ndarray]:
    """A state in R, an input in U the check calls unsafe there, and the table's input there
    (which the check calls safe)."""
    x = boundary_states(cis)[0]
    unsafe = next(u for u in (285.0, 315.0) if not check.check(x, [u]).safe[0])
    safe_u = cis.backup_input(x)
    assert check.check(x, safe_u).safe[0]
    return x, unsafe, safe_u


@pytest.mark.parametrize("kind", list(MALFORMED))
def test_a_malformed_first_proposal_is_unsafe_never_applied_nor_modelled(
    cis, check, spot, kind
) -> None:
    bad, why = MALFORMED[kind]
    x, _, safe_u = spot
    for given in (False, True):  # asked of the agent, or handed in as the runner does
        spy = SpyCheck(check)
        agent = ScriptedAgent([bad, safe_u])
        sup = SafetySupervisor(spy, agent, cis, SupervisorConfig(max_itr=3))
        d = sup.decide(x, bad) if given else sup.decide(x)
        assert (d.source, d.updates, d.reason) == ("retrained", 1, "retrained")
        assert d.rejected[0][0] == "agent" and d.rejected[0][1].startswith(why), d.rejected
        assert np.array_equal(d.u_applied, safe_u) and d.u_applied.shape == (1,)
        assert d.u_proposed.shape == (1,)
        spy.assert_only_valid_inputs()
        assert sup.stats.unsafe_proposals == 1 and sup.stats.refused_inputs == 1
        assert why.split(" (")[0] in d.why
    # certify (the runner's adapter) gives the same, as an intervention
    sup = SafetySupervisor(check, ScriptedAgent([safe_u]), cis, SupervisorConfig(max_itr=0))
    c = sup.certify(x, bad)
    assert c.intervened and c.reason == "max_itr_table" and c.u_applied.shape == (1,)


@pytest.mark.parametrize("kind", list(MALFORMED))
def test_a_malformed_proposal_after_updates_is_unsafe_never_applied_nor_modelled(
    cis, check, spot, kind
) -> None:
    bad, why = MALFORMED[kind]
    x, unsafe, safe_u = spot
    spy = SpyCheck(check)
    agent = ScriptedAgent([np.array([unsafe]), bad, bad, safe_u])
    sup = SafetySupervisor(spy, agent, cis, SupervisorConfig(max_itr=5))
    d = sup.decide(x)
    assert (d.source, d.updates, d.tries) == ("retrained", 3, 4)
    assert [w for w, _ in d.rejected] == ["agent", "retrained 1", "retrained 2"]
    assert d.rejected[0][1].startswith("unsafe")
    assert all(y.startswith(why) for _, y in d.rejected[1:])
    assert np.array_equal(d.u_applied, safe_u) and d.u_proposed[0] == unsafe
    spy.assert_only_valid_inputs()
    assert sup.stats.refused_inputs == 2 and sup.stats.resolved_by_retraining == 1
    # never resolved: the table's input after exactly max_itr updates
    agent = ScriptedAgent([np.array([unsafe]), bad])
    spy = SpyCheck(check)
    d = SafetySupervisor(spy, agent, cis, SupervisorConfig(max_itr=2)).decide(x)
    assert (d.source, d.updates, agent.updates) == ("backup_table", 2, 2)
    assert np.array_equal(d.u_applied, cis.backup_input(x)) and d.u_applied.shape == (1,)
    spy.assert_only_valid_inputs()


def test_a_one_by_one_proposal_is_normalized_to_one_input(cis, check, spot) -> None:
    x, unsafe, safe_u = spot
    for shaped in ([[safe_u[0]]], np.array([[safe_u[0]]]), np.float64(safe_u[0]), safe_u[0]):
        d = SafetySupervisor(check, ScriptedAgent([shaped]), cis).decide(x)
        assert d.source == "agent" and d.rejected == ()
        assert d.u_applied.shape == d.u_proposed.shape == (1,)
        assert np.array_equal(d.u_applied, safe_u)
    # and after an update
    agent = ScriptedAgent([np.array([[unsafe]]), np.array([[safe_u[0]]])])
    d = SafetySupervisor(check, agent, cis, SupervisorConfig(max_itr=2)).decide(x)
    assert d.source == "retrained" and d.u_applied.shape == d.u_proposed.shape == (1,)
    assert d.u_proposed[0] == unsafe and d.rejected[0][1].startswith("unsafe")


def test_the_applied_input_is_a_copy_of_what_was_checked(cis, check, spot) -> None:
    x, _, safe_u = spot
    u = safe_u.copy()
    d = SafetySupervisor(check, ConstantAgent(300.0), cis).decide(x, u)
    u[0] = np.nan  # the caller's array changes afterwards: the record does not
    assert np.array_equal(d.u_applied, safe_u) and np.array_equal(d.u_proposed, safe_u)


@pytest.mark.parametrize("kind", ["nan", "outside U high", "outside U by one ulp"])
def test_closed_loop_with_malformed_proposals_never_leaves_R(cis, check, kind) -> None:
    bad = MALFORMED[kind][0]
    agent = ScriptedAgent([bad])  # never learns, never valid
    spy = SpyCheck(check)
    lqr = LQRController(cstr_model())
    sup = SafetySupervisor(spy, agent, cis, SupervisorConfig(max_itr=1), backup_controller=lqr)
    traj = run_closed_loop(cstr_plant(), agent, boundary_states(cis)[5], 15, supervisor=sup)
    assert exits(cis, traj) == 0 and traj.intervened.all()
    assert {d.source for d in traj.decisions} <= {"backup_controller", "backup_table"}
    assert np.all(np.isfinite(traj.u_applied))
    assert np.all((traj.u_applied >= U_LO) & (traj.u_applied <= U_HI))
    spy.assert_only_valid_inputs()
    assert sup.stats.refused_inputs == 2 * 15  # the proposal and the retrained one, every step
    assert all(d.rejected and d.rejected[0][0] == "agent" for d in traj.decisions)


BAD_CONTROLLER = {
    "nan": (np.array([np.nan]), "not finite"),
    "outside U": (np.array([U_HI[0] + 5.0]), "outside U"),
    "wrong shape": (np.array([300.0, 300.0]), "wrong shape"),
    "None": (None, "not real numbers"),
    "checked unsafe": ("unsafe", "unsafe"),  # an input in U that the check refuses
}


@pytest.mark.parametrize("kind", list(BAD_CONTROLLER))
def test_a_refused_backup_controller_input_is_replaced_by_the_table(cis, check, spot, kind) -> None:
    x, unsafe, _ = spot
    u_ctrl, why = BAD_CONTROLLER[kind]
    ctrl = FixedController(np.array([unsafe]) if kind == "checked unsafe" else u_ctrl)
    spy = SpyCheck(check)
    agent = ConstantAgent(unsafe)
    sup = SafetySupervisor(spy, agent, cis, SupervisorConfig(max_itr=1), backup_controller=ctrl)
    d = sup.decide(x)
    assert ctrl.calls == 1
    assert (d.source, d.reason, d.updates) == ("backup_table", "max_itr_table", 1)
    assert np.array_equal(d.u_applied, cis.backup_input(x)) and d.u_applied.shape == (1,)
    assert d.rejected[-1][0] == "backup_controller" and d.rejected[-1][1].startswith(why)
    assert [w for w, _ in d.rejected] == ["agent", "retrained 1", "backup_controller"]
    assert "backup_controller" in d.why
    spy.assert_only_valid_inputs()
    st = sup.stats
    assert (st.backup_table, st.backup_controller, st.steps) == (1, 0, 1)
    assert st.refused_inputs == (0 if kind == "checked unsafe" else 1)
    # the table's input is the lesson learned, not the refused one
    ax, au = sup._anchors()
    assert np.array_equal(au[-1], d.u_applied)


def test_a_valid_safe_backup_controller_input_is_applied(cis, check, spot) -> None:
    x, unsafe, safe_u = spot
    ctrl = FixedController([[safe_u[0]]])  # normalized, like any other input
    sup = SafetySupervisor(check, ConstantAgent(unsafe), cis, SupervisorConfig(max_itr=0),
                           backup_controller=ctrl)  # fmt: skip
    d = sup.decide(x)
    assert (d.source, d.reason) == ("backup_controller", "max_itr_controller")
    assert d.u_applied.shape == (1,) and np.array_equal(d.u_applied, safe_u)
    assert sup.stats.backup_controller == 1


class FixedBackup:
    def __init__(self, u) -> None:
        self.u = u

    def backup_input(self, x):
        if isinstance(self.u, Exception):
            raise self.u
        return self.u


def test_a_refused_table_input_is_an_error_and_not_counted(cis, check, spot) -> None:
    x, unsafe, _ = spot
    for u in (np.array([np.nan]), np.array([400.0]), np.array([300.0, 1.0])):
        spy = SpyCheck(check)
        sup = SafetySupervisor(spy, ConstantAgent(unsafe), FixedBackup(u), SupervisorConfig(1))
        with pytest.raises(SpecError, match="backup table's input"):
            sup.decide(x)
        spy.assert_only_valid_inputs()
        assert sup.stats.to_dict() == SafetySupervisor(check, None, cis).stats.to_dict()


def test_outside_R_inputs_are_validated_too(cis, check) -> None:
    outside = np.array([0.05, 350.0])
    lqr = LQRController(cstr_model())
    nan = np.array([np.nan])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # a refused proposal: the backup controller's input (validated)
        d = SafetySupervisor(check, ScriptedAgent([nan]), cis, backup_controller=lqr).decide(
            outside
        )
        assert (d.source, d.reason) == ("outside", "outside_set")
        assert np.allclose(d.u_applied, lqr.act(outside))
        assert d.rejected[0][0] == "agent" and d.rejected[0][1].startswith("not finite")
        # a refused backup controller input: the agent's proposal
        sup = SafetySupervisor(
            check, ConstantAgent(300.0), cis, backup_controller=FixedController(nan)
        )
        d = sup.decide(outside)
        assert d.reason == "outside_set_agent" and np.array_equal(d.u_applied, [300.0])
        assert d.rejected[0][0] == "backup_controller" and sup.stats.refused_inputs == 1
        # neither: the table's input for the state's cell (a stand-in table here)
        sup = SafetySupervisor(check, ScriptedAgent([nan]), FixedBackup(np.array([301.0])))
        d = sup.decide(outside)
        assert d.reason == "outside_set_table" and np.array_equal(d.u_applied, [301.0])
        assert d.u_proposed.shape == (1,) and np.isnan(d.u_proposed[0])
        # and no table cell there: an error naming everything refused, not counted
        sup = SafetySupervisor(check, ScriptedAgent([nan]), FixedBackup(OutsideSetError("no cell")))
        with pytest.raises(SpecError, match="no valid input.*agent: not finite.*no cell"):
            sup.decide(outside)
        assert sup.stats.steps == sup.stats.outside == 0


def test_update_draws_that_are_not_valid_never_reach_the_model(cis, check, spot) -> None:
    x, unsafe, safe_u = spot

    class BadSampler(ScriptedAgent):
        def sample(self, x, n, rng):
            s = np.full((n, 1), 300.0)
            s[0], s[1], s[2] = np.nan, U_HI[0] + 1.0, -np.inf
            return s

        def online_update(self, x, u, r, x_next, **kw):
            self.got = (np.array(u), np.array(r), np.array(x_next))
            return super().online_update(x, u, r, x_next, **kw)

    spy = SpyCheck(check)
    agent = BadSampler([np.array([unsafe]), safe_u])
    d = SafetySupervisor(spy, agent, cis, SupervisorConfig(max_itr=2)).decide(x)
    assert d.source == "retrained"
    spy.assert_only_valid_inputs()
    u, r, xn = agent.got
    assert len(u) == 8 and np.all(np.isfinite(u))  # the two non-finite draws left out
    assert r[0] == EnvConfig().r2 and np.array_equal(xn[0], x)  # outside U: r2, reset

    class WrongSampler(ScriptedAgent):
        def sample(self, x, n, rng):
            return np.full((n, 2), 300.0)

    sup = SafetySupervisor(check, WrongSampler([np.array([unsafe])]), cis)
    with pytest.raises(SpecError, match="agent.sample"):
        sup.decide(x)
    assert sup.stats.steps == 0


def test_a_step_that_raises_is_not_counted(cis, check, spot) -> None:
    x, unsafe, safe_u = spot
    fresh = SafetySupervisor(check, None, cis).stats.to_dict()
    # the model fails on the first check
    sup = SafetySupervisor(SpyCheck(check, fail_at=0), ConstantAgent(300.0), cis)
    with pytest.raises(FMUError):
        sup.decide(x)
    assert sup.stats.to_dict() == fresh
    # the model fails after two updates: the updates were made, but nothing is counted
    agent = ConstantAgent(unsafe)
    sup = SafetySupervisor(SpyCheck(check, fail_at=4), agent, cis, SupervisorConfig(max_itr=5))
    with pytest.raises(FMUError):
        sup.decide(x)
    assert agent.updates == 2 and sup.stats.to_dict() == fresh

    class Breaks(ConstantAgent):
        def act(self, x):
            if self.updates:
                raise RuntimeError("the agent broke")
            return self.u.copy()

    sup = SafetySupervisor(check, Breaks(unsafe), cis, SupervisorConfig(max_itr=3))
    with pytest.raises(RuntimeError, match="broke"):
        sup.decide(x)
    assert sup.stats.to_dict() == fresh
    # a bad state is an error (it is the caller's, not a proposal), and is not counted either
    with pytest.raises(SpecError, match="state"):
        sup.decide([np.inf, 350.0])
    assert sup.stats.to_dict() == fresh
    # and a good step after all that is counted once
    sup.agent = ConstantAgent(safe_u[0])
    sup.decide(x)
    assert sup.stats.steps == 1 and sup.stats.seconds_safe > 0


@pytest.mark.parametrize(
    "bad", [float("inf"), float("nan"), 1.5, 3.0, True, False, "3", None, -1, np.float64(2.0)]
)
def test_max_itr_must_be_a_finite_non_negative_integer(bad) -> None:
    with pytest.raises(ConfigError, match=r"max_itr must be a finite integer >= 0.*got") as e:
        SupervisorConfig(max_itr=bad)
    assert repr(bad) in str(e.value)
    with pytest.raises(ConfigError, match="max_itr"):  # from a dict, the same
        from_dict(SupervisorConfig, {"max_itr": bad})


def test_integer_settings_accept_numpy_integers_and_store_ints() -> None:
    cfg = SupervisorConfig(max_itr=np.int64(3), n_tuples=np.int32(4))
    assert cfg.max_itr == 3 and type(cfg.max_itr) is int and type(cfg.n_tuples) is int
    assert SupervisorConfig(max_itr=0).max_itr == 0
    for name in ("n_tuples", "n_epochs", "anchor_size", "lesson_size", "seed"):
        with pytest.raises(ConfigError, match=name):
            SupervisorConfig(**{name: 2.5})
    with pytest.raises(ConfigError, match="learning_rate"):
        SupervisorConfig(learning_rate=float("inf"))
    with pytest.raises(ConfigError, match="anchor_weight"):
        SupervisorConfig(anchor_weight="1")
    with pytest.raises(ConfigError, match="use_backup_controller"):
        SupervisorConfig(use_backup_controller=1)


def test_reservoir_draws_in_batches_equal_algorithm_r_with_scalar_draws() -> None:
    from controllers.supervisor.memory import _Memory

    class Reference:  # Vitter's algorithm R, one scalar draw per add (the batches' definition)
        def __init__(self, size, seed):
            self.size, self.seen, self.rng = size, 0, np.random.default_rng(seed)
            self.x = np.zeros((size, 1))

        def add(self, x):
            i = self.seen if self.seen < self.size else int(self.rng.integers(0, self.seen + 1))
            self.seen += 1
            if i < self.size:
                self.x[i] = x

    ref, mem = Reference(64, [5, 1]), _Memory(64, 1, 1, "reservoir", [5, 1])
    for i in range(3_000):
        ref.add(float(i))
        mem.add(np.array([float(i)]), np.array([0.0]))
        if i in (63, 64, 100, 64 + 256, 2_000):  # a save in the middle of a batch resumes exactly
            assert mem.state()["rng"] == ref.rng.bit_generator.state
            resumed = _Memory(64, 1, 1, "reservoir", [0, 0])
            resumed.set_state(mem.state())
            mem = resumed
        assert np.array_equal(mem.items()[0], ref.x[: min(ref.seen, 64)])
    assert mem.state()["rng"] == ref.rng.bit_generator.state
