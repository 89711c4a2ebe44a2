"""What a plant definition gives the robust and economic studies: the sound check's second-
derivative bounds (derived from the expression graph), its economic stage cost and zone, and the
economic steady state without a closed form."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from controllers.safety import CSTRSensitivityModel, SoundCheck
from plantsim.cstr import CSTR_SPEC
from plantsim.economics import cstr_economic_steady_state, plant_economic_steady_state
from plantsim.plants import CSTR, VAN_DE_VUSSE, PlantError
from plantsim.plants.base import EconomicCost, ZoneSpec
from plantsim.rewards import ObjectiveError, check_objective, make_objective
from plantsim.sets import Polytope

VDV = VAN_DE_VUSSE


def _boxes(spec, rng: np.random.Generator, n: int, frac: float):  # noqa: ANN001, ANN202
    """``n`` random boxes of ``frac`` of X's widths inside X, a point input each, W."""
    width = frac * spec.X.width
    lo = spec.X.lo + rng.uniform(0, 1, (n, spec.n_x)) * (spec.X.width - width)
    u = spec.U.sample(rng, n)
    return (
        lo,
        lo + width,
        u,
        np.broadcast_to(spec.W.lo, (n, spec.n_w)),
        np.broadcast_to(spec.W.hi, (n, spec.n_w)),
    )


def _pointwise_second(defn, x, u, w):  # noqa: ANN001, ANN202
    """(E, Hx, Hw) of the definition at points (shapes (n, n_x, n_w), (n, n_x, n_x, n_x), ...)."""
    n, n_x, n_w = len(x), defn.spec.n_x, defn.spec.n_w
    E = defn.disturbance_jacobian_function()
    H = defn.second_derivative_function()
    e = np.stack([E(x[i], u[i], w[i]).full() for i in range(n)])
    hx, hw = zip(*(H(x[i], u[i], w[i]) for i in range(n)), strict=True)
    Hx = np.stack([h.full() for h in hx]).reshape(n, n_x, n_x, n_x)
    Hw = np.stack([h.full() for h in hw]).reshape(n, n_x, n_x, n_w)
    return e, Hx, Hw


@pytest.mark.parametrize("defn", [VDV, CSTR], ids=lambda d: d.name)
def test_derived_second_derivative_bounds_contain_sampled_ones(defn) -> None:  # noqa: ANN001
    rng = np.random.default_rng(11)
    spec = defn.spec
    model = defn.sensitivity_model()
    x_lo, x_hi, u, w_lo, w_hi = _boxes(spec, rng, 25, 0.2)
    Hx, Hw = model.jacobian_variation(x_lo, x_hi, u, w_lo, w_hi)
    spread = model.disturbance_jacobian_spread(x_lo, x_hi, u, w_lo, w_hi)
    assert Hx.shape == (25, spec.n_x, spec.n_x, spec.n_x) and Hw.shape[-1] == spec.n_w
    assert np.all(np.isfinite(Hx)) and np.all(np.isfinite(spread))
    for b in range(25):
        m = 200
        x = x_lo[b] + rng.uniform(0, 1, (m, spec.n_x)) * (x_hi[b] - x_lo[b])
        w = w_lo[b] + rng.uniform(0, 1, (m, spec.n_w)) * (w_hi[b] - w_lo[b])
        ub = np.broadcast_to(u[b], (m, spec.n_u))
        e, hx, hw = _pointwise_second(defn, x, ub, w)
        assert np.all(np.abs(hx) <= Hx[b] * (1 + 1e-12) + 1e-300), f"box {b}"
        assert np.all(np.abs(hw) <= Hw[b] * (1 + 1e-12) + 1e-300), f"box {b}"
        assert np.all(e.max(axis=0) - e.min(axis=0) <= spread[b] * (1 + 1e-12) + 1e-15)
    # the pointwise second derivatives are those of the Jacobian (central differences)
    x = spec.X.sample(rng, 20)
    u0, w0 = spec.U.sample(rng, 20), np.zeros((20, spec.n_w))
    _, hx, _ = _pointwise_second(defn, x, u0, w0)
    for k in range(spec.n_x):
        h = 1e-6 * spec.X.width[k]
        step = np.zeros(spec.n_x)
        step[k] = h
        jp, _ = model.point_jacobians(x + step, u0, w0)
        jm, _ = model.point_jacobians(x - step, u0, w0)
        fd = (jp - jm) / (2 * h)
        np.testing.assert_allclose(fd, hx[..., k], rtol=1e-5, atol=1e-7 * np.abs(hx).max())


def test_derived_cstr_bounds_contain_the_closed_form_ones() -> None:
    """The CSTR's closed forms are exact suprema: the derived interval bounds contain them."""
    rng = np.random.default_rng(12)
    boxes = _boxes(CSTR_SPEC, rng, 400, 0.05)
    d_hx, d_hw = CSTR.sensitivity_model().jacobian_variation(*boxes)
    h_hx, h_hw = CSTRSensitivityModel().jacobian_variation(*boxes)
    assert np.all(d_hx >= h_hx * (1 - 1e-12))
    assert np.all(h_hw == 0.0) and np.all(d_hw == 0.0)  # ∂f/∂x does not depend on w
    # ∂f/∂w = diag(q/V): a constant, no spread
    assert np.all(CSTR.sensitivity_model().disturbance_jacobian_spread(*boxes) == 0.0)
    # and they are not loose: within 10% on cell-sized boxes (the dependency effect)
    nz = h_hx > 0
    assert np.all(d_hx[nz] <= 1.10 * h_hx[nz])


@pytest.mark.parametrize("widen", ["all", "failed"])
def test_derived_sound_check_encloses_the_true_one_step_map(widen: str) -> None:
    """Van de Vusse on the numpy sound check: |f(x, u, w) - (x_c + S_c w)| <= rho for sampled w
    (the model's ODE at tight tolerances), with either widening of the a-priori boxes."""
    rng = np.random.default_rng(13)
    spec = VDV.spec
    model = VDV.sensitivity_model()
    check = SoundCheck(Polytope.from_box(spec.X), model, widen=widen, backend="numpy")
    assert check.backend == "numpy"
    x, u = spec.X.sample(rng, 40), spec.U.sample(rng, 40)
    enc = check.enclosure(x, u)
    assert enc.valid.mean() > 0.9
    model = VDV.casadi_model(reltol=1e-12, abstol=1e-12)
    ws = np.concatenate([spec.W.vertices(), spec.W.sample(rng, 6), np.zeros((1, spec.n_w))])
    for w in ws:
        f = model.step_batch(x, u, np.broadcast_to(w, (40, spec.n_w)))
        err = np.abs(f - (enc.x_c + (enc.S_c @ w)))
        assert np.all(err[enc.valid] <= enc.rho[enc.valid] + 1e-10)
    assert np.all(enc.rho[enc.valid] < 1e-3 * spec.X.width)


def test_widening_only_the_failed_dimensions_accepts_van_de_vusse_near_its_steady_state() -> None:
    """c_B feels the feed disturbance only through c_A: widening every dimension of a failing
    Picard box lets c_A's box grow as fast as c_B's, which then stays behind (the state of an
    LQR run near its steady state, D = 1.787 1/min); widening only the failed ones converges."""
    R = Polytope.from_box(VDV.spec.X)
    x, u = np.array([[5.1483615, 1.24487993]]), np.array([[1.78718935]])
    every = SoundCheck(R, VDV.sensitivity_model(), widen="all").enclosure(x, u)
    failed = SoundCheck(R, VDV.sensitivity_model(), widen="failed").enclosure(x, u)
    assert not every.valid[0] and failed.valid[0]
    assert np.all(failed.rho[0] < 1e-4 * VDV.spec.X.width)
    with pytest.raises(Exception, match="widen='all'"):
        SoundCheck(Polytope.from_box(CSTR_SPEC.X), widen="failed", backend="c")
    assert SoundCheck(Polytope.from_box(CSTR_SPEC.X), widen="failed").backend == "numpy"


def test_cstr_numpy_sound_check_on_derived_bounds_is_never_bolder_than_the_c_one() -> None:
    rng = np.random.default_rng(14)
    R = Polytope.from_box(CSTR_SPEC.X)
    c_check = SoundCheck(R)
    d_check = SoundCheck(R, CSTR.sensitivity_model(), backend="numpy")
    assert c_check.backend == "c" and d_check.backend == "numpy"
    x = np.column_stack([rng.uniform(0.3, 0.7, 30), rng.uniform(346.0, 354.0, 30)])
    u = CSTR_SPEC.U.sample(rng, 30)
    mc, md = c_check.check(x, u).margin, d_check.check(x, u).margin
    ok = np.isfinite(mc)
    assert ok.sum() >= 20
    assert np.all(md[ok] <= mc[ok] + 1e-9)  # looser bounds, larger remainder
    near = ok & (mc > -0.2)  # near R (far outside, where inputs run away, the gap grows)
    assert near.sum() >= 20 and np.all(mc[near] - md[near] < 5e-5)  # but not by much


# ---------------------------------------------------------------------------------------------
# economic cost and zone
# ---------------------------------------------------------------------------------------------
def test_economic_cost_of_each_plant_numpy_and_casadi_agree() -> None:
    import casadi as ca

    rng = np.random.default_rng(15)
    for defn in (CSTR, VDV):
        x, u = defn.spec.X.sample(rng, 30), defn.spec.U.sample(rng, 30)
        le = defn.economic_function()
        v = le(x, u)
        xs, us = ca.SX.sym("x", defn.spec.n_x), ca.SX.sym("u", defn.spec.n_u)
        f = ca.Function("f", [xs, us], [le.symbolic(xs, us)])
        np.testing.assert_allclose([float(f(a, b)) for a, b in zip(x, u, strict=True)], v,
                                   rtol=1e-14)  # fmt: skip
        xm, um = ca.MX.sym("x", defn.spec.n_x), ca.MX.sym("u", defn.spec.n_u)
        g = ca.Function("g", [xm, um], [le.symbolic(xm, um)])
        assert float(g(x[0], u[0])) == pytest.approx(v[0], rel=1e-14)
    x, u = VDV.spec.X.sample(rng, 5), VDV.spec.U.sample(rng, 5)
    np.testing.assert_array_equal(VDV.economic_numpy(x, u), 1000.0 * u[:, 0] * x[:, 1])


def test_objectives_take_the_plants_economic_cost_and_zone() -> None:
    rng = np.random.default_rng(16)
    x, u = CSTR_SPEC.X.sample(rng, 50), CSTR_SPEC.U.sample(rng, 50)
    # the CSTR's definition gives the paper's objectives, bit for bit
    for name in ("economic", "economic-zone"):
        a, b = make_objective(name), make_objective(name, plant=CSTR)
        np.testing.assert_array_equal(a(x, u, x), b(x, u, x))
        assert b.vertex_minimum
    # Van de Vusse: its production rate, its zone, an exact check (bilinear: vertex minimum)
    xv, uv = VDV.spec.X.sample(rng, 50), VDV.spec.U.sample(rng, 50)
    eco = make_objective("economic", plant=VDV)
    np.testing.assert_array_equal(eco(xv, uv, xv), 1000.0 * uv[:, 0] * xv[:, 1])
    c = check_objective(eco, Polytope.from_box(VDV.spec.X), VDV.spec, r2=-1000.0)
    assert c.exact and c.min_r1 == pytest.approx(1000.0 * 0.5 * 1.2)
    ez = make_objective("economic-zone", plant=VDV)
    assert ez.l_z.low == (-np.inf, 1.24) and ez.l_z.weight == 2.0e5
    below = np.array([[4.0, 1.20]])
    assert ez(below, np.array([[1.0]]), below)[0] == pytest.approx(1000 * 1.2 - 2e5 * 0.04**2)
    zone = make_objective("zone", plant=VDV)
    assert zone.low == (-np.inf, 1.24)
    # the paper CSTR's l_e parameters do not apply to another plant
    with pytest.raises(ObjectiveError, match="paper CSTR's"):
        make_objective("economic", plant=VDV, volume=50.0)
    # a plant without an economic cost or a zone: named, with what it lacks
    bare = replace(VDV, name="vdv_bare", economic=None, zone=None)
    with pytest.raises(ObjectiveError, match="plant 'vdv_bare' has none"):
        make_objective("economic", plant=bare)
    with pytest.raises(ObjectiveError, match="plant 'vdv_bare' has no zone"):
        make_objective("zone", plant=bare)
    with pytest.raises(ObjectiveError, match="plant 'vdv_bare' has no zone"):
        make_objective("economic-zone", plant=bare, l_e=lambda x, u: x[:, 1])
    with pytest.raises(PlantError, match="no economic stage cost"):
        bare.economic_function()


def test_bad_economic_cost_and_zone_are_refused_at_definition() -> None:
    with pytest.raises(PlantError, match="one scalar"):
        replace(VDV, economic=EconomicCost(fn=lambda x, u, p, m: [x[0], x[1]]))
    with pytest.raises(PlantError, match="2 states"):
        replace(VDV, zone=ZoneSpec(low=(None,), high=(1.0,)))
    with pytest.raises(PlantError, match="empty zone"):
        ZoneSpec(low=(2.0, None), high=(1.0, None))


# ---------------------------------------------------------------------------------------------
# economic steady state without a closed form
# ---------------------------------------------------------------------------------------------
def test_generic_economic_steady_state_finds_the_cstr_optimum_and_van_de_vusses() -> None:
    R = Polytope.from_box(CSTR_SPEC.X)
    ref = cstr_economic_steady_state(R)
    gen = plant_economic_steady_state(CSTR, R)
    np.testing.assert_allclose(gen.x, ref.x, rtol=1e-7)
    np.testing.assert_allclose(gen.u, ref.u, rtol=1e-7)
    # Van de Vusse over a box: brute force along its closed-form steady states
    k1, k2, k3, cAf = (VDV.p.k1, VDV.p.k2, VDV.p.k3, VDV.p.cAf)
    box = Polytope.from_box(VDV.spec.X)
    ss = plant_economic_steady_state(VDV, box)
    D = np.linspace(VDV.spec.U.lo[0], VDV.spec.U.hi[0], 200_001)
    cA = (-(D + k1) + np.sqrt((D + k1) ** 2 + 4 * k3 * D * cAf)) / (2 * k3)
    cB = k1 * cA / (D + k2)
    inside = box.contains(np.column_stack([cA, cB]))
    best = np.argmax(np.where(inside, 1000 * D * cB, -np.inf))
    grid_best = 1000 * D[best] * cB[best]  # the grid's best: at most a grid step below
    assert grid_best - 1e-9 <= ss.objective <= grid_best * (1 + 1e-5)
    assert ss.x[1] == pytest.approx(VDV.spec.X.lo[1], abs=1e-9)  # on the c_B >= 1.2 facet
    assert ss.residual < 1e-9
    with pytest.raises(Exception, match="no economic stage cost"):
        plant_economic_steady_state(replace(VDV, name="vdv_bare", economic=None), box)
