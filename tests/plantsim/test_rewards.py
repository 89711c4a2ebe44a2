"""Control objectives as r1 (paper Sec. 3.3, 6.4): formulas, factory, CasADi forms, min r1 > r2."""

from __future__ import annotations

import itertools
import math

import casadi as ca
import numpy as np
import pytest

from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.rewards import (
    OBJECTIVES,
    CSTREconomic,
    Economic,
    EconomicZone,
    ObjectiveConfig,
    ObjectiveError,
    PolytopeZone,
    Regular,
    SetPoint,
    check_objective,
    make_objective,
    objective_parameters,
    paper_zone_penalty,
    suggest_r2,
)
from plantsim.sets import Polytope
from plantsim.spec import Box
from plantsim.transitions import StageReward, TransitionRules
from tests.standins import band_polytope

X = CSTR_SPEC.X
RNG = np.random.default_rng(0)
PTS = X.sample(RNG, 200)
U = CSTR_SPEC.U.sample(RNG, 200)
X_S = [0.4129, 355.0]


def _all_objectives() -> list:
    return [
        make_objective("regular"),
        make_objective("set-point", x_s=X_S),
        make_objective("set-point", x_s=X_S, p=1, q=1, weight=10.0),
        make_objective("set-point", x_s=X_S, p=math.inf, q=3),
        make_objective("economic"),
        make_objective("zone", low=[0.3, 348.0], high=[0.5, 352.0]),
        make_objective("zone", low=[None, 348.0], high=[None, 352.0], p=1, q=1),
        make_objective("economic-zone"),
    ]


# ---------------------------------------------------------------------------------------------
# the paper's formulas and the x' convention


def test_paper_economic_and_zone_formulas() -> None:
    T = np.array([345.0, 347.0, 348.0, 350.0, 352.0, 353.5, 355.0])
    c = np.linspace(0.2, 0.9, len(T))
    xn = np.stack([c, T], axis=1)
    u = np.full((len(T), 1), 300.0)
    l_e = 100.0 * (1.0 - c) * 100.0  # paper: 100 (1 - c_A) V, V = 100 L
    l_z = np.where(T < 348.0, -300.0 * (348.0 - T) ** 2, 0.0)
    l_z = np.where(T > 352.0, -300.0 * (352.0 - T) ** 2, l_z)
    np.testing.assert_allclose(make_objective("economic")(xn, u, xn), l_e, rtol=0, atol=1e-9)
    np.testing.assert_allclose(paper_zone_penalty()(xn, u, xn), l_z, rtol=0, atol=1e-9)
    ez = make_objective("economic-zone")
    np.testing.assert_allclose(ez(xn, u, xn), l_e + l_z, rtol=0, atol=1e-9)
    assert isinstance(ez, EconomicZone) and ez.l_z == paper_zone_penalty()
    assert make_objective("regular")(xn, u, xn).tolist() == [10_000.0] * len(T)
    for obj in _all_objectives():
        assert isinstance(obj, StageReward)


def test_r1_scores_the_next_state_not_the_current_one() -> None:
    # r1(x_k, u_k, x_{k+1}) = l(x_{k+1}, u_k): changing x changes nothing
    other = PTS[::-1].copy()
    for obj in _all_objectives():
        np.testing.assert_array_equal(obj(PTS, U, PTS), obj(other, U, PTS))
    eco = make_objective("economic")
    assert not np.array_equal(eco(PTS, U, PTS), eco(PTS, U, other))


def test_set_point_distances_are_in_fractions_of_the_range_of_x() -> None:
    sp = make_objective("set-point", x_s=X_S)
    assert sp.scale == tuple(X.width)
    xn = np.array([X_S, [X_S[0] + 0.1, X_S[1]], [X_S[0], X_S[1] - 1.0]])
    # 0.1 mol/L is 10% of c_A's range, 1 K is 10% of T's: the same penalty
    np.testing.assert_allclose(sp(xn, U[:3], xn), [0.0, -0.01, -0.01], atol=1e-15)
    phys = make_objective("set-point", x_s=X_S, scale=[1.0, 1.0], p=1, q=1)
    np.testing.assert_allclose(phys(xn, U[:3], xn), [0.0, -0.1, -1.0], atol=1e-12)
    d = (PTS - np.array(X_S)) / X.width
    for p, q in [(1, 1), (2, 2), (2, 1), (3, 0.5), (math.inf, 2)]:
        o = make_objective("set-point", x_s=X_S, p=p, q=q, weight=7.0)
        np.testing.assert_allclose(o(PTS, U, PTS), -7.0 * np.linalg.norm(d, ord=p, axis=1) ** q)


@pytest.mark.parametrize("p", [1.0, 2.0, math.inf])
def test_box_zone_distance_is_the_minimum_over_the_zone(p: float) -> None:
    zone = make_objective("zone", low=[0.3, 348.0], high=[0.5, 352.0], p=p, q=1)
    # brute force: the minimum over a fine grid of the zone (boundary included)
    g = np.stack(
        np.meshgrid(np.linspace(0.3, 0.5, 201), np.linspace(348.0, 352.0, 201)), -1
    ).reshape(-1, 2)
    xn = PTS[:40]
    brute = np.array(
        [np.min(np.linalg.norm((x - g) / X.width, ord=p, axis=1)) for x in xn]
    )  # fmt: skip
    np.testing.assert_allclose(-zone(xn, U[:40], xn), brute, atol=2e-3)
    inside = np.array([[0.4, 350.0], [0.3, 352.0]])
    assert zone(inside, U[:2], inside).tolist() == [0.0, 0.0]


def test_polytope_zone_matches_the_box_zone_and_brute_force() -> None:
    box = make_objective("zone", low=[0.3, 348.0], high=[0.5, 352.0])
    poly = make_objective("zone", polytope=Polytope.from_box(Box((0.3, 348.0), (0.5, 352.0))))
    assert isinstance(poly, PolytopeZone)
    np.testing.assert_allclose(poly(PTS, U, PTS), box(PTS, U, PTS), rtol=1e-9, atol=1e-12)
    # a triangle: against the minimum over a fine grid of it (spacing 1e-3 of each range)
    tri = Polytope([[-1.0, 0.0], [0.0, -1.0], [10.0, 1.0]], [-0.3, -346.0, 359.0])
    pz = make_objective("zone", polytope=tri.to_dict(), q=1, weight=2.0)
    g = np.stack(np.meshgrid(np.linspace(0.3, 1.3, 1001), np.linspace(346, 356, 1001)), -1)
    S = g.reshape(-1, 2)
    S = S[tri.contains(S, tol=1e-9)]
    xn = PTS[:30]
    out = ~tri.contains(xn)
    brute = np.array([np.min(np.linalg.norm((x - S) / X.width, axis=1)) for x in xn[out]])
    assert out.sum() >= 10
    np.testing.assert_allclose(-pz(xn, U[:30], xn)[out] / 2.0, brute, atol=1e-3)
    assert np.all(pz(xn[~out], U[:30][~out], xn[~out]) == 0.0)
    assert np.all(pz(S[:50], U[:50], S[:50]) == 0.0)


# ---------------------------------------------------------------------------------------------
# CasADi forms (the MPC's stage reward) agree with the numpy ones


def test_symbolic_forms_agree_with_numpy() -> None:
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    xn = ca.SX.sym("xn", 2)
    for obj in _all_objectives():
        f = ca.Function("r1", [x, u, xn], [obj.symbolic(x, u, xn)])
        sym = np.array([float(f(PTS[i], U[i], PTS[i + 1])) for i in range(50)])
        np.testing.assert_allclose(sym, obj(PTS[:50], U[:50], PTS[1:51]), rtol=1e-12, atol=1e-9)
    with pytest.raises(ObjectiveError, match="no CasADi form"):
        make_objective("zone", polytope=band_polytope().to_dict()).symbolic(x, u, xn)


def test_a_custom_economic_function_any_callable() -> None:
    def l_e(x, u):  # product revenue minus a coolant cost (uses u)
        return 100.0 * (1.0 - x[:, 0]) * 100.0 - 2.0 * (315.0 - u[:, 0])

    eco = make_objective("economic", l_e=l_e)
    assert isinstance(eco, Economic) and not eco.vertex_minimum
    np.testing.assert_allclose(eco(PTS, U, PTS), l_e(PTS, U))
    # numpy-style code runs on CasADi rows too, so the MPC can use it
    x, u, xn = ca.SX.sym("x", 2), ca.SX.sym("u", 1), ca.SX.sym("xn", 2)
    f = ca.Function("r1", [x, u, xn], [eco.symbolic(x, u, xn)])
    assert float(f(PTS[0], U[0], PTS[1])) == pytest.approx(float(l_e(PTS[1:2], U[:1])[0]))
    # the check samples U: the minimum sits at u = 285 K (highest coolant cost)
    c = check_objective(eco, band_polytope(), CSTR_SPEC, -1000.0)
    assert not c.exact and c.argmin_u.tolist() == [285.0]
    assert c.min_r1 == pytest.approx(1000.0 - 60.0)  # at c_A = 0.9, u = 285
    with pytest.raises(ObjectiveError, match="shape"):
        make_objective("economic", l_e=lambda x, u: np.zeros(3))(PTS, U, PTS)


# ---------------------------------------------------------------------------------------------
# factory and configs


def test_factory_errors_name_the_bad_value_and_the_valid_ones() -> None:
    with pytest.raises(ObjectiveError, match="valid objectives: regular, set-point, economic"):
        make_objective("setpoint")
    with pytest.raises(ObjectiveError, match=r"'wieght' for objective 'economic'.*weight, volume"):
        make_objective("economic", wieght=3.0)
    with pytest.raises(ObjectiveError, match="needs parameter 'x_s'"):
        make_objective("set-point")
    with pytest.raises(ObjectiveError, match="needs 2 entries"):
        make_objective("set-point", x_s=[0.4])
    with pytest.raises(ObjectiveError, match="not a norm"):
        make_objective("set-point", x_s=X_S, p=0.5)
    with pytest.raises(ObjectiveError, match="weight = -1.0"):
        make_objective("zone", low=[0, 348], high=[1, 352], weight=-1.0)
    with pytest.raises(ObjectiveError, match="empty: low 0.6 > high 0.5"):
        make_objective("zone", low=[0.6, 348], high=[0.5, 352])
    with pytest.raises(ObjectiveError, match="must be finite"):
        make_objective("set-point", x_s=[0.4, math.nan])
    with pytest.raises(ObjectiveError, match="not both"):
        make_objective("economic", l_e=CSTREconomic(), weight=50.0)
    with pytest.raises(ObjectiveError, match="p = 2 only"):
        make_objective("zone", polytope=band_polytope().to_dict(), p=1)
    with pytest.raises(ObjectiveError, match="needs the zone"):
        make_objective("zone")
    assert isinstance(ObjectiveError("x"), ConfigError)
    assert set(objective_parameters("economic-zone")) >= {"zone_low", "zone_weight", "weight"}


def test_to_dict_rebuilds_every_objective_and_configs_load_from_json() -> None:
    for obj in _all_objectives() + [make_objective("zone", polytope=band_polytope().to_dict())]:
        d = obj.to_dict()
        again = make_objective(d["name"], **d["params"])
        np.testing.assert_array_equal(again(PTS, U, PTS), obj(PTS, U, PTS))
    cfg = from_dict(ObjectiveConfig, {"name": "economic-zone", "params": {"zone_weight": 100}})
    assert cfg.build().l_z.weight == 100.0
    assert ObjectiveConfig().build() == Regular()
    with pytest.raises(ConfigError, match="unknown setting 'nmae'"):
        from_dict(ObjectiveConfig, {"nmae": "economic"})
    with pytest.raises(ObjectiveError, match="unknown parameter 'zone_lo'"):
        from_dict(ObjectiveConfig, {"name": "economic-zone", "params": {"zone_lo": [0, 1]}})
    assert set(OBJECTIVES) == {"regular", "set-point", "economic", "zone", "economic-zone"}


def test_dataclasses_validate_directly_too() -> None:
    with pytest.raises(ObjectiveError, match="scale"):
        SetPoint((0.4, 350.0), (0.0, 1.0))
    with pytest.raises(ObjectiveError, match="volume"):
        CSTREconomic(volume=0.0)
    with pytest.raises(ObjectiveError, match="2-D"):
        PolytopeZone(Polytope.from_box(Box((0.0,), (1.0,))), (1.0, 1.0))
    with pytest.raises(ObjectiveError, match="callable"):
        Economic(l_e=3.0)  # type: ignore[arg-type]


# ---------------------------------------------------------------------------------------------
# min r1 > r2 over R (paper Sec. 3.3)


def test_vertex_minimum_is_exact_and_matches_dense_sampling() -> None:
    R = band_polytope()
    V = R.vertices()
    for obj in _all_objectives():
        c = check_objective(obj, R, CSTR_SPEC, -1e9)
        assert c.exact
        u = np.full((len(V), 1), 300.0)
        assert c.min_r1 == pytest.approx(float(np.min(obj(V, u, V))), abs=1e-9)
        S = R.sample(np.random.default_rng(3), 50_000)
        assert float(np.min(obj(S, U[:1].repeat(len(S), 0), S))) >= c.min_r1 - 1e-9


def test_economic_zone_breaks_r1_gt_r2_on_a_set_reaching_345_K() -> None:
    R = band_polytope()  # corner (0.90, 345): l_e = 1,000, l_z = -2,700
    ez = make_objective("economic-zone")
    with pytest.raises(ObjectiveError, match=r"x' = \[0.9, 345.0\].*fails by 700 "):
        check_objective(ez, R, CSTR_SPEC, -1000.0)
    c = check_objective(ez, R, CSTR_SPEC, -1000.0, raise_on_failure=False)
    assert c.min_r1 == pytest.approx(-1700.0) and c.slack == pytest.approx(-700.0) and not c.ok
    assert suggest_r2(ez, R, CSTR_SPEC) == -2200.0  # -1,700 - 500, to a multiple of 100
    assert check_objective(ez, R, CSTR_SPEC, -2200.0).slack == pytest.approx(500.0)
    # objectives that meet it keep the paper's r2
    for name in ("regular", "economic"):
        obj = make_objective(name)
        assert check_objective(obj, R, CSTR_SPEC, -1000.0).ok
        assert suggest_r2(obj, R, CSTR_SPEC) == -1000.0
    # a set whose corner makes l_e + l_z exactly r2: min r1 > r2 is strict
    sq = Polytope.from_box(Box((0.2, 345.0), (0.83, 350.0)))
    c = check_objective(ez, sq, CSTR_SPEC, -1000.0, raise_on_failure=False)
    assert c.min_r1 == pytest.approx(-1000.0) and c.exact
    with pytest.raises(ObjectiveError):
        check_objective(ez, sq, CSTR_SPEC, -1000.0 + 1e-6)
    with pytest.raises(ObjectiveError, match="3-D but plant .cstr. has 2 states"):
        check_objective(ez, Polytope.from_box(Box((0,) * 3, (1,) * 3)),
                        CSTR_SPEC, -1000.0)  # fmt: skip


def test_objectives_plug_into_the_transition_rules_as_r1() -> None:
    R = band_polytope()
    eco = make_objective("economic-zone")
    rules = TransitionRules(CSTR_SPEC, R, EnvConfig(r2=-2200.0), eco)
    x = R.sample(np.random.default_rng(2), 64)
    x_pred = np.concatenate([x[:32], x[32:] + [0.0, 20.0]])  # the second half leaves R
    u = np.full((64, 1), 300.0)
    reward, *_ = rules.apply(x, u, x_pred)
    np.testing.assert_allclose(reward[:32], eco(x[:32], u[:32], x_pred[:32]))
    assert np.all(reward[32:] == -2200.0)
    assert all(a <= b for a, b in itertools.pairwise([-2200.0, *sorted(reward[:32])]))
