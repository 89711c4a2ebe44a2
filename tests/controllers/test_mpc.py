"""Economic MPC over a certified CIS, closed loop on the FMU plant (issue 10, part 3)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from controllers.base import Controller
from controllers.closed_loop import Trajectory, run_closed_loop
from controllers.lqr import LQRController
from controllers.mpc import EconomicMPC, MPCConfig, MPCError, disturbance_margin
from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.disturbance import UniformDisturbance
from plantsim.economics import (
    EconomicSteadyState,
    cstr_economic_steady_state,
    cstr_steady_state_curve,
)
from plantsim.economics import economic_steady_state as ss_over
from plantsim.fmu_plant import cstr_plant
from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    FitConfig,
    InvariantSet,
    compute_invariant_set,
)
from plantsim.model import CasadiModel, cstr_model
from plantsim.rewards import ObjectiveConfig, ObjectiveError, make_objective
from plantsim.sets import Polytope
from plantsim.spec import Box

STEPS = 50
W = CSTR_SPEC.X.width


@pytest.fixture(scope="module")
def cis() -> InvariantSet:
    # the test-suite resolution of tests/studies/test_robust_stability.py (about 2 s): certified,
    # with a backup table; its economic optimum is the paper's, x_s = [0.4129, 355.0]
    cfg = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
    return compute_invariant_set(CSTREnclosureModel(), cfg, FitConfig(n_directions=16))


@pytest.fixture(scope="module")
def model() -> CasadiModel:
    return cstr_model()


@pytest.fixture(scope="module")
def optimum(cis: InvariantSet) -> EconomicSteadyState:
    return cstr_economic_steady_state(cis.polytope)


@pytest.fixture(scope="module")
def mpc(model: CasadiModel, cis: InvariantSet) -> EconomicMPC:
    return EconomicMPC(model, cis.polytope, MPCConfig(), backup=cis)


def _starts(R: Polytope, n_random: int = 2) -> np.ndarray:
    """Vertices of R pulled 5% towards its centre (corners of the set), plus random states."""
    c, _ = R.chebyshev_center()
    V = R.vertices()
    corners = c + 0.95 * (V - c)
    return np.vstack([corners, R.sample(np.random.default_rng(7), n_random)])


def _l_e(tr: Trajectory) -> float:
    """The paper's L_e = Σ_{k=1}^{K} 100 (1 - c_A,k) V over the run."""
    return float(np.sum(100.0 * (1.0 - tr.x[1:, 0]) * 100.0))


class _Constant:
    def __init__(self, u: np.ndarray) -> None:
        self.u = np.asarray(u, dtype=np.float64)

    def act(self, x: np.ndarray) -> np.ndarray:
        return self.u


def test_closed_loop_stays_in_R_reaches_the_optimum_and_beats_a_constant_input(
    mpc: EconomicMPC, cis: InvariantSet, optimum: EconomicSteadyState
) -> None:
    R = cis.polytope
    assert isinstance(mpc, Controller)
    np.testing.assert_allclose(optimum.x, [0.4129, 355.0], atol=1e-3)
    plant = cstr_plant()
    starts = _starts(R)
    for x0 in starts:
        mpc.reset()
        tr = run_closed_loop(plant, mpc, x0, STEPS)
        assert np.all(R.contains(tr.x)), (x0, R.max_violation(tr.x).max())
        assert np.all(CSTR_SPEC.U.contains(tr.u))
        # converges to the economic optimum over R (T sits `margin` inside the facet T <= 355)
        assert np.max(np.abs(tr.x[-1] - optimum.x) / W) < 1e-3, (x0, tr.x[-1])
        assert abs(tr.u[-1, 0] - optimum.u[0]) < 0.05
        base = run_closed_loop(plant, _Constant(optimum.u), x0, STEPS)
        assert _l_e(tr) > _l_e(base), (x0, _l_e(tr), _l_e(base))
    recs = mpc.records[-STEPS * len(starts) :]
    assert {r.source for r in recs} == {"mpc"} and all(r.reason == "" for r in recs)
    stats = mpc.stats()
    t = np.array([r.act_time for r in recs]) * 1e3
    print(
        f"\nMPC N=20 collocation: act median {np.median(t):.1f} ms, p95 "
        f"{np.percentile(t, 95):.1f} ms, max {t.max():.1f} ms over {len(t)} acts; "
        f"IPOPT iterations {stats['iterations']}"
    )
    assert np.median(t) < 500.0  # generous: a shared 2-core machine; measured ~5-10 ms
    for doc in (stats, mpc.describe(), recs[0].to_dict()):
        json.dumps(doc)  # JSON-ready


def test_economic_zone_variant_settles_at_the_zone_tradeoff(
    model: CasadiModel, cis: InvariantSet
) -> None:
    R = cis.polytope
    ez = make_objective("economic-zone")
    # the best steady state for l_e + l_z over R (paper eq. ss_opt with the zone objective)
    T = np.linspace(345.0, 355.0, 6)
    cA, Tc = cstr_steady_state_curve(T)
    guesses = [
        np.array([a, b, np.clip(c, 285.0, 315.0)]) for a, b, c in zip(cA, T, Tc, strict=True)
    ]
    best = ss_over(model.rhs_function, lambda x: ez.symbolic(x, None, x), R, CSTR_SPEC, guesses)
    assert 352.0 < best.x[1] < 353.0  # l_z pulls it below the economic optimum at 355 K
    mpc = EconomicMPC(model, R, MPCConfig(objective=ObjectiveConfig("economic-zone")))
    eco = EconomicMPC(model, R, MPCConfig())
    plant = cstr_plant()
    x0 = _starts(R, 0)[0]
    tr = run_closed_loop(plant, mpc, x0, STEPS)
    tr_eco = run_closed_loop(plant, eco, x0, STEPS)
    assert np.all(R.contains(tr.x))
    assert np.max(np.abs(tr.x[-1] - best.x) / W) < 1e-3, (tr.x[-1], best.x)
    # the zone variant stays nearer the zone [348, 352] K, the economic one earns more l_e
    dz = lambda x: np.maximum(x[:, 1] - 352.0, 0) + np.maximum(348.0 - x[:, 1], 0)  # noqa: E731
    assert dz(tr.x).sum() < dz(tr_eco.x).sum()
    assert _l_e(tr) < _l_e(tr_eco)
    # and it maximises its own objective: Σ (l_e + l_z) is higher than the economic MPC's
    r1 = lambda t: float(ez(t.x[:-1], t.u, t.x[1:]).sum())  # noqa: E731
    assert r1(tr) > r1(tr_eco)


def test_nominal_mpc_leaves_R_under_disturbances_and_the_tightened_one_does_not(
    model: CasadiModel, cis: InvariantSet
) -> None:
    # the economic optimum is on the boundary of R (T = 355 K): the nominal MPC sits there, and
    # |w| <= [0.1, 2.0] pushes the plant out; tightening by the one-step effect of w keeps it in
    R = cis.polytope
    margin = disturbance_margin(model, R, n_samples=16)
    assert 0.02 < margin < 0.1
    plant = cstr_plant()
    x0s = R.sample(np.random.default_rng(11), 2)
    out = {}
    for m in (1e-5, margin):
        mpc = EconomicMPC(model, R, MPCConfig(horizon=10, margin=m), backup=cis)
        steps = 0
        for i, x0 in enumerate(x0s):
            d = UniformDisturbance(CSTR_SPEC.W)
            tr = run_closed_loop(plant, mpc, x0, 80, disturbance=d, rng=np.random.default_rng(i))
            steps += int(np.sum(~R.contains(tr.x[1:])))
        out[m] = steps
    assert out[1e-5] > 0 and out[margin] == 0, out


def test_shooting_agrees_with_collocation(model: CasadiModel, cis: InvariantSet) -> None:
    R = cis.polytope
    x0 = _starts(R, 1)[-1]
    plans = [
        EconomicMPC(model, R, MPCConfig(horizon=5, transcription=t)).solve(x0)
        for t in ("collocation", "shooting")
    ]
    assert all(p.success for p in plans), [p.status for p in plans]
    coll, shoot = plans
    np.testing.assert_allclose(coll.u, shoot.u, atol=1e-3)  # K
    assert np.max(np.abs(coll.x - shoot.x) / W) < 1e-6
    # shooting predicts with the CVODES one-step map itself
    x = x0
    for k in range(5):
        x = model.step(x, shoot.u[k])
        assert np.max(np.abs(x - shoot.x[k + 1]) / W) < 1e-7


def test_warm_start_from_the_shifted_solution(mpc: EconomicMPC, cis: InvariantSet) -> None:
    R = cis.polytope
    mpc.reset()
    plant = cstr_plant()
    x0 = _starts(R, 1)[-1]
    run_closed_loop(plant, mpc, x0, 6)
    recs = mpc.records[-6:]
    assert not recs[0].warm and all(r.warm for r in recs[1:])
    assert max(r.iterations for r in recs[1:]) < recs[0].iterations
    # a state far from the prediction (a new episode) starts cold
    mpc.act(_starts(R, 0)[1])
    assert not mpc.last.warm and mpc.last.source == "mpc"


def test_solver_failures_fall_back_and_are_recorded(
    model: CasadiModel, cis: InvariantSet, monkeypatch: pytest.MonkeyPatch
) -> None:
    R = cis.polytope
    mpc = EconomicMPC(model, R, MPCConfig(horizon=10), backup=cis)
    x = _starts(R, 1)[-1]
    u = mpc.act(x)
    plan = mpc._plan
    assert plan is not None

    def broken(**kw):
        raise RuntimeError("simulated evaluation failure")

    # 1) IPOPT errors: the previous plan's next input (re-verified) is applied, and recorded
    monkeypatch.setattr(mpc, "_solver_warm", broken)
    monkeypatch.setattr(mpc, "_solver_cold", broken)
    for k in (1, 2):
        x = model.step(x, u)
        u = mpc.act(x)
        assert mpc.last.source == "shifted" and "simulated evaluation failure" in mpc.last.reason
        np.testing.assert_array_equal(u, plan.u[k])
    # 2) a state where the shifted plan does not apply: the certified backup table
    x_far = _starts(R, 0)[0]
    u = mpc.act(x_far)
    assert mpc.last.source == "backup" and np.array_equal(u, cis.backup_input(x_far))
    monkeypatch.undo()
    # 3) outside R the problem is infeasible and the table has no cell: a clear error
    with pytest.raises(MPCError, match="Infeasible_Problem_Detected.*outside R"):
        mpc.act([0.95, 345.0])
    assert mpc.last.source == "none" and np.all(np.isnan(mpc.last.u))
    # 4) a controller as backup (not certified) and no backup at all
    lqr = EconomicMPC(model, R, MPCConfig(horizon=10), backup=LQRController(model))
    u = lqr.act([0.95, 345.0])
    assert lqr.last.source == "backup" and "Infeasible" in lqr.last.reason
    none = EconomicMPC(model, R, MPCConfig(horizon=10, max_iter=1))
    with pytest.raises(MPCError, match="Maximum_Iterations_Exceeded.*no backup"):
        none.act(x_far)
    assert none.stats()["none"] == 1


def test_bad_settings_are_errors(model: CasadiModel, cis: InvariantSet) -> None:
    with pytest.raises(ConfigError, match="unknown setting 'horizn'"):
        from_dict(MPCConfig, {"horizn": 10})
    with pytest.raises(ConfigError, match="transcription = 'rk4'.*collocation, shooting"):
        MPCConfig(transcription="rk4")
    with pytest.raises(ConfigError, match="horizon must be an integer >= 1"):
        MPCConfig(horizon=0)
    with pytest.raises(ConfigError, match="margin"):
        MPCConfig(margin=-1.0)
    cfg = from_dict(MPCConfig, {"horizon": 5, "objective": {"name": "economic-zone"}})
    assert cfg.objective.name == "economic-zone"
    with pytest.raises(ObjectiveError, match="no CasADi form"):
        zone = make_objective("zone", polytope=cis.polytope.to_dict())
        EconomicMPC(model, cis.polytope, MPCConfig(horizon=3), objective=zone)
    with pytest.raises(ConfigError, match="3-D"):
        EconomicMPC(model, Polytope.from_box(Box((0,) * 3, (1,) * 3)))
    with pytest.raises(ConfigError, match="neither backup_input"):
        EconomicMPC(model, cis.polytope, MPCConfig(horizon=3), backup=object())
    with pytest.raises(MPCError, match="not been called"):
        _ = EconomicMPC(model, cis.polytope, MPCConfig(horizon=3)).last
