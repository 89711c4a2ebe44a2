"""Worst-case checks (paper Sec. 4.2): the MILP equals its closed form, and the sound check is
never less conservative than the true worst case while the linearized checks can be fooled.

The safe set is a certified RCIS polytope computed here on a coarse grid (under a second), never
a file under ``results/``. The independent oracle for "the true worst case" is the plant's own
FMU stepped from ``x`` under ``u`` for every ``w`` of a dense 11 x 11 grid over ``W`` (vertices
included); it is not the model any check uses.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from controllers.safety import (
    AffinePrediction,
    CasadiLinearizer,
    ClosedFormCheck,
    CSTRSensitivityModel,
    FMULinearizer,
    HybridLinearizer,
    MILPCheck,
    ModelLinearizer,
    SafetyCheck,
    SoundCheck,
    affine_worst_case,
    scaled_margin,
)
from controllers.safety.base import _ScaledFacets
from plantsim import native
from plantsim.cstr import CSTR_SPEC
from plantsim.fmu_plant import cstr_batch, cstr_plant
from plantsim.invariance import CISConfig, CSTREnclosureModel, FitConfig, compute_invariant_set
from plantsim.model import cstr_model
from plantsim.sets import Polytope
from plantsim.spec import Box, SpecError

needs_c = pytest.mark.skipif(
    native.optional("controllers._robust_fast") is None,
    reason="controllers._robust_fast is not built (or hidden by PLANTSIM_NATIVE_DISABLE)",
)

QUICK = CISConfig(n_cells=(64, 64), n_inputs=(21,), substeps=4, outer=False)
QUICK_FIT = FitConfig(n_directions=16, regrow_steps=1)
W = CSTR_SPEC.W
GRID = np.array([[a, b] for a in np.linspace(-1, 1, 11) for b in np.linspace(-1, 1, 11)]) * W.hi


@pytest.fixture(scope="module")
def region() -> Polytope:
    return compute_invariant_set(CSTREnclosureModel(), QUICK, QUICK_FIT, robust=True).polytope


@pytest.fixture(scope="module")
def lin() -> FMULinearizer:
    return FMULinearizer(cstr_plant())


def _states_in(region: Polytope, rng: np.random.Generator, n: int) -> np.ndarray:
    out = np.empty((0, 2))
    while len(out) < n:
        x = CSTR_SPEC.X.sample(rng, 4 * n)
        out = np.vstack([out, x[region.contains(x)]])
    return out[:n]


@pytest.fixture(scope="module")
def cases(region: Polytope) -> tuple[np.ndarray, np.ndarray]:
    """300 seeded (x in R, u in U): roughly half of them safe."""
    rng = np.random.default_rng(20240)
    return _states_in(region, rng, 300), CSTR_SPEC.U.sample(rng, 300)


@pytest.fixture(scope="module")
def oracle(region: Polytope):
    """True worst scaled margin over the W grid, from the FMU (one instance per grid point)."""
    batch = cstr_batch(len(GRID))

    def true_margin(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        out = np.empty(len(x))
        for i in range(len(x)):
            batch.reset(np.tile(x[i], (len(GRID), 1)))
            x_next = batch.step(np.tile(u[i], (len(GRID), 1)), GRID)
            out[i] = scaled_margin(region, CSTR_SPEC, x_next).min()
        return out

    return true_margin


def _rows(pred: AffinePrediction, k: int) -> tuple[np.ndarray, np.ndarray]:
    return pred.x_nom[:k], pred.S[:k]


# ---------------------------------------------------------------------------------------------
# The seam
# ---------------------------------------------------------------------------------------------
def test_checks_follow_the_seam(region: Polytope, lin: FMULinearizer) -> None:
    checks = [
        ClosedFormCheck(lin, region),
        MILPCheck(lin, region),
        MILPCheck(lin, region, rebuild=True),
        MILPCheck(lin, region, warm_start=True),
        SoundCheck(region),
    ]
    for check in checks:
        assert isinstance(check, SafetyCheck)
        v = check.check([[0.5, 350.0], [0.45, 352.0]], [[300.0], [301.0]])
        assert v.safe.shape == (2,) and v.x_pred.shape == (2, 2) and v.w_worst.shape == (2, 2)
        assert np.all(W.contains(v.w_worst))
        d = check.describe()
        json.dumps(d)  # JSON-ready
        assert d["kind"].startswith("worst_case") and d["W"] == W.to_dict()
    assert checks[0].tolerance == lin.tolerance == 1e-9
    assert checks[4].tolerance == 1e-5


# ---------------------------------------------------------------------------------------------
# MILP == closed form
# ---------------------------------------------------------------------------------------------
def test_milp_equals_the_closed_form_and_decides_identically(
    region: Polytope, lin: FMULinearizer, cases: tuple[np.ndarray, np.ndarray]
) -> None:
    X, U = cases
    pred = lin.linearize(X, U)
    closed = ClosedFormCheck(lin, region).worst_case(pred)
    milp_check = MILPCheck(lin, region)
    milp = milp_check.worst_case(pred)
    assert 50 < closed.safe.sum() < 250  # both decisions are exercised
    np.testing.assert_allclose(milp.margin, closed.margin, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(milp.safe, closed.safe)
    # the MILP's worst w reproduces its J* on the linearization, and lies in W
    assert np.all(W.contains(milp.w_worst, tol=1e-9))
    np.testing.assert_allclose(
        scaled_margin(region, CSTR_SPEC, pred.at(milp.w_worst)), milp.margin, rtol=0, atol=1e-6
    )
    np.testing.assert_allclose(milp.x_pred, pred.at(milp.w_worst), rtol=0, atol=1e-12)
    # the derived big-M is what the proof needs: the spread of all facet values over W (an
    # affine function of w takes its extremes at the vertices)
    facets = _ScaledFacets(region, CSTR_SPEC)
    g = np.stack(
        [pred.at(np.tile(v, (len(X), 1))) @ facets.A.T - facets.b for v in W.vertices()], axis=2
    )
    assert np.all(milp_check.big_m(pred) >= g.max(axis=(1, 2)) - g.min(axis=(1, 2)))
    # a model rebuilt for every check gives the same answers
    head = AffinePrediction(*_rows(pred, 15))
    rebuilt = MILPCheck(lin, region, rebuild=True).worst_case(head)
    np.testing.assert_allclose(rebuilt.margin, closed.margin[:15], rtol=0, atol=1e-6)
    # ... and so does the persistent model solved through appsi's solve() wrapper
    via_solve = MILPCheck(lin, region, direct=False)
    assert via_solve.direct is False and milp_check.direct is True
    np.testing.assert_allclose(
        via_solve.worst_case(head).margin, closed.margin[:15], rtol=0, atol=1e-6
    )
    assert milp_check.highs_seconds > 0.0
    # ... and so does the persistent model started cold (the default warm-starts it)
    assert milp_check.warm_start is True and rebuilt_check_default_is_cold(lin, region)
    cold = MILPCheck(lin, region, warm_start=False).worst_case(AffinePrediction(*_rows(pred, 60)))
    np.testing.assert_allclose(cold.margin, closed.margin[:60], rtol=0, atol=1e-6)


def rebuilt_check_default_is_cold(lin: FMULinearizer, region: Polytope) -> bool:
    return MILPCheck(lin, region, rebuild=True).warm_start is False


def test_closed_form_worst_w_reproduces_its_J_and_beats_every_w(
    region: Polytope, lin: FMULinearizer, cases: tuple[np.ndarray, np.ndarray]
) -> None:
    X, U = cases
    check = ClosedFormCheck(lin, region)
    v = check.check(X, U)
    pred = lin.linearize(X, U)
    np.testing.assert_array_equal(pred.x_nom, lin.linearize(X, U).x_nom)  # deterministic
    # plugged into the linearization, w_worst gives J* (= -margin) ...
    np.testing.assert_allclose(
        scaled_margin(region, CSTR_SPEC, pred.at(v.w_worst)), v.margin, rtol=0, atol=1e-12
    )
    np.testing.assert_allclose(v.x_pred, pred.at(v.w_worst), rtol=0, atol=1e-12)
    # ... it is a vertex of W, and no w of a dense grid does worse on the linearization
    assert np.all(np.isin(np.abs(v.w_worst), W.hi))
    grid = np.stack(
        [scaled_margin(region, CSTR_SPEC, pred.at(np.tile(w, (len(X), 1)))) for w in GRID], axis=1
    )
    np.testing.assert_allclose(grid.min(axis=1), v.margin, rtol=0, atol=1e-12)


def test_fmu_and_casadi_linearizations_agree(lin: FMULinearizer, cases) -> None:
    X, U = cases[0][:20], cases[1][:20]
    a = lin.linearize(X, U)
    b = CasadiLinearizer(cstr_model()).linearize(X, U)
    width = CSTR_SPEC.X.width
    assert np.max(np.abs(a.x_nom - b.x_nom) / width) < 1e-8
    assert np.max(np.abs(a.S - b.S) * W.hi / width[:, None]) < 1e-7
    # f(x, u, 0) is the plant's own value, bit for bit
    plant = cstr_plant()
    for i in range(3):
        plant.reset(X[i])
        np.testing.assert_array_equal(plant.step(U[i]), a.x_nom[i])


# ---------------------------------------------------------------------------------------------
# The sound check
# ---------------------------------------------------------------------------------------------
def test_sound_check_is_never_less_conservative_than_the_true_worst_case(
    region: Polytope, lin: FMULinearizer, cases, oracle
) -> None:
    X, U = cases[0][:80], cases[1][:80]
    sound = SoundCheck(region).check(X, U)
    true = oracle(X, U)
    # the enclosure bounds the exact ODE; the FMU is within 1e-6 of it (scaled, tested elsewhere)
    assert np.all(sound.margin <= true + 2e-6), np.max(sound.margin - true)
    assert np.all(np.isfinite(sound.margin))  # inside the RCIS no enclosure is rejected
    closed = ClosedFormCheck(lin, region).check(X, U)
    assert np.all(sound.margin <= closed.margin + 1e-8)  # the margin ordering
    assert not np.any(sound.safe & ~closed.safe)
    # tight: within 2e-3 of the truth (measured: median 1e-4)
    assert np.max(true - sound.margin) < 2e-3


def test_near_the_boundary_the_linearized_check_accepts_unsafe_inputs_the_sound_one_rejects(
    region: Polytope, lin: FMULinearizer, oracle
) -> None:
    """The hole the sound check closes: with the linearized worst-case margin a hair above 0
    (3e-5), the true worst case over W leaves R for some (x, u); the MILP and the closed form
    accept those inputs, the sound check rejects them."""
    closed = ClosedFormCheck(lin, region)
    rng = np.random.default_rng(7)
    target = 3e-5
    found_x, found_u = [], []
    us = np.linspace(*CSTR_SPEC.U.low, *CSTR_SPEC.U.high, 16)[:, None]
    for x in _states_in(region, rng, 12):
        m = closed.check(np.tile(x, (len(us), 1)), us).margin - target
        for k in np.flatnonzero((m[:-1] > 0) != (m[1:] > 0)):
            a, b, ma = us[k, 0], us[k + 1, 0], m[k]
            for _ in range(40):  # bisection on u for the linearized margin = target
                c = 0.5 * (a + b)
                mc = closed.check(x, [c]).margin[0] - target
                if (mc > 0) == (ma > 0):
                    a, ma = c, mc
                else:
                    b = c
            found_x.append(x)
            found_u.append([a if ma > 0 else b])
    X, U = np.array(found_x), np.array(found_u)
    lin_v = closed.check(X, U)
    assert np.all(lin_v.safe) and np.allclose(lin_v.margin, target, atol=1e-9)
    true = oracle(X, U)
    unsafe = true < -1e-5  # well beyond the FMU's integration error
    assert unsafe.sum() >= 1, "no truly unsafe input found near the boundary"
    milp = MILPCheck(lin, region).check(X[unsafe], U[unsafe])
    assert np.all(milp.safe)  # the paper's MILP accepts them as well
    sound = SoundCheck(region).check(X, U)
    assert not np.any(sound.safe)  # the sound check rejects every one ...
    assert np.all(sound.margin <= true + 2e-6)  # ... and stays below the truth here too


def test_a_runaway_is_rejected_not_predicted() -> None:
    check = SoundCheck(Polytope.from_box(CSTR_SPEC.X))
    v = check.check([[1.0, 370.0], [0.5, 350.0]], [[315.0], [300.0]])
    assert v.margin[0] == -np.inf and not v.safe[0] and np.all(np.isnan(v.x_pred[0]))
    assert v.safe[1] and np.isfinite(v.margin[1])
    enc = check.enclosure([[1.0, 370.0], [0.5, 350.0]], [[315.0], [300.0]])
    assert enc.valid.tolist() == [False, True] and np.all(enc.rho[0] == np.inf)
    assert np.all(enc.rho[1] < 1e-2 * CSTR_SPEC.X.width)


def test_cstr_sensitivity_model_second_derivative_bounds_hold() -> None:
    """|∂J_x/∂x| bounds over boxes contain finite differences of the Jacobian inside them."""
    m = CSTRSensitivityModel()
    rng = np.random.default_rng(3)
    lo = np.column_stack([rng.uniform(0, 1, 50), rng.uniform(340, 380, 50)])
    hi = lo + [0.05, 2.0]
    Hx, Hw = m.jacobian_variation(lo, hi, np.full((50, 1), 300.0), W.lo[None], W.hi[None])
    assert np.all(Hw == 0.0)
    steps = np.array([1e-6, 1e-4])
    z = lo + steps + rng.uniform(0, 1, (50, 2)) * (hi - lo - 2 * steps)  # z ± step inside
    u, w = np.full((50, 1), 300.0), np.zeros((50, 2))
    for k, e in enumerate(np.diag(steps)):
        jp, _ = m.point_jacobians(z + e, u, w)
        jm, _ = m.point_jacobians(z - e, u, w)
        fd = np.abs(jp - jm) / (2 * e[k])
        assert np.all(fd <= Hx[..., k] * (1 + 1e-6) + 1e-9)


# ---------------------------------------------------------------------------------------------
# The C transcriptions (controllers/_robust_fast.c) equal the numpy reference
# ---------------------------------------------------------------------------------------------
def _mixed_cases(region: Polytope, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """States in R, anywhere in X, and far outside X (runaways, rejected enclosures)."""
    rng = np.random.default_rng(seed)
    k = n // 3
    wide = np.column_stack(
        [rng.uniform(-0.5, 1.5, n - 2 * k), rng.uniform(300.0, 480.0, n - 2 * k)]
    )
    X = np.vstack([_states_in(region, rng, k), CSTR_SPEC.X.sample(rng, k), wide])
    return X, CSTR_SPEC.U.sample(rng, n)


@needs_c
def test_c_sound_check_equals_the_numpy_reference(region: Polytope) -> None:
    fast, ref = SoundCheck(region), SoundCheck(region, backend="numpy")
    assert fast.backend == "c" and ref.backend == "numpy"
    X, U = _mixed_cases(region, 120, seed=11)
    enc, v = fast.enclosure(X, U), fast.check(X, U)
    n_rejected = 0
    for i in range(len(X)):  # one row at a time: numpy's Taylor remainder uses the batch's max
        e, r = ref.enclosure(X[i : i + 1], U[i : i + 1]), ref.check(X[i : i + 1], U[i : i + 1])
        assert e.valid[0] == enc.valid[i]
        n_rejected += not e.valid[0]
        if e.valid[0]:
            np.testing.assert_allclose(enc.rho[i], e.rho[0], rtol=1e-9, atol=0)
            np.testing.assert_allclose(enc.x_c[i], e.x_c[0], rtol=1e-12, atol=0)
            np.testing.assert_allclose(enc.S_c[i], e.S_c[0], rtol=1e-9, atol=1e-15)
            assert abs(v.margin[i] - r.margin[0]) < 1e-12
        else:
            assert np.all(enc.rho[i] == np.inf) and v.margin[i] == r.margin[0] == -np.inf
        assert v.safe[i] == r.safe[0]
        np.testing.assert_array_equal(np.isnan(v.x_pred[i]), np.isnan(r.x_pred[0]))
        np.testing.assert_array_equal(v.w_worst[i], r.w_worst[0])
    assert 10 < n_rejected < 80 and 10 < v.safe.sum()  # both kinds of rows are exercised
    # one row through the supervisor's fast path is the batch's row
    one = fast.check(X[0], U[0])
    assert one.margin[0] == v.margin[0] and one.safe.shape == (1,)


@needs_c
def test_c_closed_form_equals_the_numpy_reference(region: Polytope, lin: FMULinearizer) -> None:
    X, U = _mixed_cases(region, 300, seed=12)
    X = np.clip(X, CSTR_SPEC.X.lo, CSTR_SPEC.X.hi)  # the FMU accepts states in X only
    pred = lin.linearize(X, U)
    J, w, _ = affine_worst_case(region, CSTR_SPEC, pred)  # numpy
    check = ClosedFormCheck(lin, region)
    assert check._c is not None
    v = check.worst_case(pred)  # C, batch
    np.testing.assert_allclose(v.margin, -J, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(v.w_worst, w)
    for i in range(0, 300, 7):  # C, one row (no arrays)
        vi = check.worst_case(AffinePrediction(pred.x_nom[i : i + 1], pred.S[i : i + 1]))
        assert abs(vi.margin[0] + J[i]) < 1e-12 and vi.w_worst[0].tolist() == w[i].tolist()
        np.testing.assert_allclose(vi.x_pred[0], pred.at(w)[i], rtol=0, atol=1e-12)


@needs_c
def test_hybrid_linearizer_is_the_plant_step_plus_an_accurate_sensitivity(cases) -> None:
    X, U = cases[0][:40], cases[1][:40]
    hyb = HybridLinearizer(cstr_plant())
    a = hyb.linearize(X, U)
    b = CasadiLinearizer(cstr_model()).linearize(X, U)
    width = CSTR_SPEC.X.width
    # S against the variational equation (CVODES at 1e-13): measured 3e-10 at 10 substeps
    assert np.max(np.abs((a.S - b.S) @ W.hi) / width) < 2e-9
    plant = cstr_plant()
    for i in range(3):  # f(x, u, 0) is the plant's own value, bit for bit
        plant.reset(X[i])
        np.testing.assert_array_equal(plant.step(U[i]), a.x_nom[i])
    one = hyb.linearize(X[:1], U[:1])
    np.testing.assert_array_equal(one.x_nom, a.x_nom[:1])
    np.testing.assert_array_equal(one.S, a.S[:1])
    d = hyb.describe()
    json.dumps(d)
    assert d["substeps"] == 10 and d["tolerance"] == 1e-9


@needs_c
def test_closed_form_fused_one_row_path_equals_linearize_then_solve(
    region: Polytope, cases
) -> None:
    X, U = cases
    check = ClosedFormCheck(HybridLinearizer(cstr_plant()), region)
    assert check._hybrid
    batch = check.worst_case(check.linearizer.linearize(X, U))
    for i in range(0, len(X), 5):
        v = check.check(X[i], U[i])  # the supervisor's call: FMU step + one C call
        assert abs(v.margin[0] - batch.margin[i]) < 1e-12 and v.safe[0] == batch.safe[i]
        np.testing.assert_array_equal(v.w_worst[0], batch.w_worst[i])
        np.testing.assert_allclose(v.x_pred[0], batch.x_pred[i], rtol=0, atol=1e-12)


@needs_c
def test_model_linearizer_is_the_plant_step_to_1e_8_and_its_fused_path_is_the_same(
    region: Polytope, cases
) -> None:
    """The closed form's fast path: state and sensitivity from the C model, no FMU call."""
    X, U = cases
    own = ModelLinearizer(CSTR_SPEC)
    a = own.linearize(X, U)
    hyb = HybridLinearizer(cstr_plant()).linearize(X, U)
    width = CSTR_SPEC.X.width
    # the centre against the plant's own step (a thousandth of the closed form's tolerance)
    assert np.max(np.abs(a.x_nom - hyb.x_nom) / width) < 1e-8
    np.testing.assert_array_equal(a.S, hyb.S)  # the same C sensitivity, bit for bit
    check = ClosedFormCheck(own, region)
    assert check._own and check.tolerance == 1e-9
    batch = check.worst_case(a)
    assert 0 < batch.safe.sum() < len(X)  # both verdicts occur
    for i in range(0, len(X), 3):
        v = check.check(X[i], U[i])  # the supervisor's call: one C call
        assert abs(v.margin[0] - batch.margin[i]) < 1e-12 and v.safe[0] == batch.safe[i]
        np.testing.assert_array_equal(v.w_worst[0], batch.w_worst[i])
        np.testing.assert_allclose(v.x_pred[0], batch.x_pred[i], rtol=0, atol=1e-12)
    d = own.describe()
    json.dumps(d)
    assert d["kind"] == "model_dp5_state_and_sensitivity" and d["substeps"] == 10
    with pytest.raises(SpecError, match="substeps must be a positive integer, got 0"):
        ModelLinearizer(CSTR_SPEC, substeps=0)
    with pytest.raises(SpecError, match="ModelLinearizer needs the CSTR's shapes"):
        one_w = dataclasses.replace(
            CSTR_SPEC, W=Box((-1.0,), (1.0,)), disturbance_names=("cAf",), disturbance_units=("",)
        )
        ModelLinearizer(one_w)


@needs_c
@pytest.mark.slow
def test_milp_and_closed_form_agree_on_10000_cases(region: Polytope) -> None:
    """The issue's criterion: MILP == closed form to 1e-6 with identical decisions, on 10,000
    seeded (x in R, u in U), with the fast closed form (C, one row at a time)."""
    rng = np.random.default_rng(99)
    X, U = _states_in(region, rng, 10_000), CSTR_SPEC.U.sample(rng, 10_000)
    hyb = HybridLinearizer(cstr_plant())
    pred = hyb.linearize(X, U)
    closed = ClosedFormCheck(hyb, region)
    milp = MILPCheck(hyb, region).worst_case(pred)
    m_closed = np.array(
        [
            closed.worst_case(AffinePrediction(pred.x_nom[i : i + 1], pred.S[i : i + 1])).margin[0]
            for i in range(len(X))
        ]
    )
    assert 2_000 < (m_closed >= closed.tolerance).sum() < 8_000
    assert np.max(np.abs(milp.margin - m_closed)) < 1e-6
    np.testing.assert_array_equal(milp.safe, m_closed >= closed.tolerance)


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------
def test_bad_input_is_a_clear_error(region: Polytope, lin: FMULinearizer) -> None:
    checks = [ClosedFormCheck(lin, region), MILPCheck(lin, region), SoundCheck(region)]
    for check in checks:
        with pytest.raises(SpecError, match="states must have shape"):
            check.check([0.5, 350.0, 1.0], [300.0])
        with pytest.raises(SpecError, match="inputs must have shape"):
            check.check([[0.5, 350.0], [0.5, 351.0]], [300.0])
        with pytest.raises(SpecError, match="finite"):
            check.check([np.nan, 350.0], [300.0])
        with pytest.raises(SpecError, match=r"Tc = 320.0 in row 0 is outside U"):
            check.check([0.5, 350.0], [320.0])
    with pytest.raises(SpecError, match="tolerance must be finite and >= 0"):
        ClosedFormCheck(lin, region, tolerance=-1.0)
    with pytest.raises(SpecError, match="tolerance must be finite and >= 0"):
        SoundCheck(region, tolerance=float("nan"))
    with pytest.raises(SpecError, match="dimension 3"):
        ClosedFormCheck(lin, Polytope(np.eye(3), np.ones(3)))
    with pytest.raises(SpecError, match="rel_step must be a number in"):
        FMULinearizer(cstr_plant(), rel_step=0.0)
    with pytest.raises(SpecError, match="time_limit"):
        MILPCheck(lin, region, time_limit=0.0)
    with pytest.raises(SpecError, match="warm_start needs the persistent model"):
        MILPCheck(lin, region, rebuild=True, warm_start=True)
    with pytest.raises(SpecError, match="SensitivityModel with point_jacobians"):
        SoundCheck(region, CSTREnclosureModel())
    with pytest.raises(SpecError, match="config must be a CISConfig"):
        SoundCheck(region, config={"substeps": 6})
    shifted = dataclasses.replace(CSTR_SPEC, W=Box((0.05, 1.0), (0.1, 2.0)))
    with pytest.raises(SpecError, match="must contain w = 0"):
        SoundCheck(region, CSTRSensitivityModel(spec=shifted))
    # the supervisor's fast path (float64 rows) reports like the general one
    for check in checks:
        with pytest.raises(SpecError, match="finite"):
            check.check(np.array([0.5, np.inf]), np.array([300.0]))
        with pytest.raises(SpecError, match=r"Tc = 320.0 in row 0 is outside U"):
            check.check(np.array([0.5, 350.0]), np.array([320.0]))
        with pytest.raises(SpecError, match="finite"):
            check.check(np.array([0.5, 350.0]), np.array([np.nan]))
    with pytest.raises(SpecError, match="backend must be"):
        SoundCheck(region, backend="fortran")

    class OtherModel(CSTRSensitivityModel):  # not the CSTR the C code transcribes
        pass

    with pytest.raises(SpecError, match="backend 'c' needs"):
        SoundCheck(region, OtherModel(), backend="c")
    assert SoundCheck(region, OtherModel()).backend == "numpy"
    with pytest.raises(SpecError, match="substeps must be a positive integer"):
        HybridLinearizer(cstr_plant(), substeps=0)
    with pytest.raises(SpecError, match="AffinePrediction needs"):
        AffinePrediction(np.zeros((2, 2)), np.zeros((3, 2, 2)))
