"""The disturbances of closed-loop runs; above all the worst-case search over W (real FMU)."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest

from controllers.safety import scaled_margin
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.disturbance import (
    UniformDisturbance,
    WorstCaseConfig,
    WorstCaseDisturbance,
)
from plantsim.fmu_plant import cstr_batch, cstr_plant
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec

# A slanted set in the CSTR's state box (like the RCIS: the facets mix c_A and T), so that the
# worst w depends on both coordinates and on which facet is nearest.
REGION = Polytope(
    [[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 0.08], [-1.0, -0.06]],
    [0.95, -0.05, 354.0, -346.0, 28.75, -21.1],
)


# R_r as `plantsim sets compute --robust` makes it (the default grid: 200 x 200 cells, 61
# inputs, 6 substeps; rcis.json sha256 046c44f1...), its 10 facets; and a state and input near its
# boundary where the closed-form check accepts an input that the plant's worst w takes out of it
# (the LQR backup's input, found by a closed-loop run under the worst w).
RCIS = Polytope(
    [[1.0, 0.0], [0.9238795325112867, 0.038268343236508975],
     [-0.9951847266721969, -0.00980171403295606], [-0.9807852804032304, -0.019509032201612837],
     [-0.9238795325112868, -0.03826834323650897], [-0.881921264348355, -0.04713967368259976],
     [-0.8314696123025455, -0.0555570233019602], [-0.7071067811865477, -0.07071067811865475],
     [0.0, 0.1], [0.0, -0.1]],
    [0.8299999000000001, 13.985418572584857, -3.7363565818272315, -7.1079989803049175,
     -13.573115201052152, -16.619530454106464, -19.505335543799752, -24.68509783122237, 35.5,
     -34.5],
)  # fmt: skip
REPRO_X = np.array([0.6282063913430311, 350.19759780043853])
REPRO_U = np.array([288.0007325518764])


def _margin(z):
    return scaled_margin(REGION, CSTR_SPEC, z)


def _oracle(x, u, w):
    """The next state and its margin from a single FMU instance, one ``w`` at a time."""
    plant = cstr_plant()
    z = np.array([(plant.reset(x), plant.step(u, wi))[1] for wi in np.atleast_2d(w)])
    return z, _margin(z)


def _cases(n: int, seed: int) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    xs = REGION.sample(rng, n)
    us = rng.uniform(CSTR_SPEC.U.lo, CSTR_SPEC.U.hi, size=(n, 1))
    return list(zip(xs, us, strict=True))


def test_the_worst_w_is_at_least_as_bad_as_every_corner_and_sample_of_W() -> None:
    W = CSTR_SPEC.W
    worst = WorstCaseDisturbance(cstr_batch, W, _margin)
    rng = np.random.default_rng(3)
    for x, u in _cases(12, seed=1):
        r = worst.worst(x, u)
        assert W.contains(r.w)
        # the reported next state is the model's at that w (bit for bit: the same FMU); its
        # margin too, up to the rounding of a matrix product over another number of rows
        z, m = _oracle(x, u, r.w)
        assert np.array_equal(z[0], r.x_next) and m[0] == pytest.approx(r.margin, abs=1e-14)
        _, m_corners = _oracle(x, u, W.vertices())
        _, m_sample = _oracle(x, u, W.sample(rng, 100))
        assert r.margin <= m_corners.min() + 1e-14 and r.margin <= m_sample.min() + 1e-14
    assert worst.calls == 12 and worst.seconds > 0


def test_the_search_is_deterministic_and_acts_in_a_closed_loop() -> None:
    from controllers.closed_loop import run_closed_loop

    a = WorstCaseDisturbance(cstr_batch, CSTR_SPEC.W, _margin)
    b = WorstCaseDisturbance(cstr_batch, CSTR_SPEC.W, _margin)
    for x, u in _cases(4, seed=2):
        ra, rb, ra2 = a.worst(x, u), b.worst(x, u), a.worst(x, u)
        assert np.array_equal(ra.w, rb.w) and np.array_equal(ra.w, ra2.w)
        assert ra.margin == rb.margin == ra2.margin
        # rng and k do not matter
        w1 = a(0, x, np.random.default_rng(0), u)
        assert np.array_equal(w1, a(7, x, np.random.default_rng(1), u))
    assert a.needs_input

    class Const:
        def act(self, x):
            return np.array([300.0])

    x0 = REGION.sample(np.random.default_rng(5), 1)[0]
    traj = run_closed_loop(cstr_plant(), Const(), x0, 4, disturbance=a)
    for k in range(4):  # each step's w is the worst one for that step's state and input
        r = a.worst(traj.x[k], traj.u_applied[k])
        assert np.array_equal(traj.w[k], r.w) and np.array_equal(traj.x[k + 1], r.x_next)


def test_the_candidates_are_the_corners_and_the_grid() -> None:
    W = CSTR_SPEC.W
    d = WorstCaseDisturbance(cstr_batch, W, _margin, WorstCaseConfig(grid=3, rounds=0))
    assert np.array_equal(d.candidates[:4], W.vertices())
    assert len(d.candidates) == 9 and len(np.unique(d.candidates, axis=0)) == 9
    assert d.describe()["evaluations_per_step"] == 9
    x, u = _cases(1, seed=4)[0]
    assert d.worst(x, u).evaluations == 9
    # a degenerate coordinate repeats no candidate
    flat = WorstCaseDisturbance(cstr_batch, Box((-0.1, 0.0), (0.1, 0.0)), _margin)
    assert len(flat.candidates) == 5


class _Bowl:
    """A stand-in batch model with 3 disturbances and one state: ``x' = x + u - |w - c|^2``, so
    that the worst ``w`` (the largest ``x'``, margin ``-x'``) is ``c``, off the grid."""

    c = np.array([0.13, -0.41, 0.77])
    spec = PlantSpec(
        name="bowl", state_names=("x",), state_units=("1",), input_names=("u",),
        input_units=("1",), disturbance_names=("a", "b", "c"), disturbance_units=("1",) * 3,
        X=Box((-10.0,), (10.0,)), U=Box((-1.0,), (1.0,)),
        W=Box((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), dt=1.0,
    )  # fmt: skip

    def __init__(self, n: int) -> None:
        self.n = n
        self._x = np.zeros((n, 1))

    @property
    def states(self):
        return self._x.copy()

    def reset(self, x0, index=None):
        self._x = np.array(x0, dtype=np.float64)
        return self._x.copy()

    def step(self, u, w=None):
        self._x = self._x + u - np.sum((np.asarray(w) - self.c) ** 2, axis=1, keepdims=True)
        return self._x.copy()


def test_any_number_of_disturbances_and_the_refinement_improves_on_the_grid() -> None:
    W = _Bowl.spec.W
    d = WorstCaseDisturbance(_Bowl, W, lambda z: -z[:, 0], WorstCaseConfig(grid=5, rounds=8))
    assert len(d.candidates) == 125
    r = d.worst([0.0], [0.0])
    grid_best = -np.max(-np.sum((d.candidates - _Bowl.c) ** 2, axis=1))
    assert r.margin < grid_best  # strictly better than every grid point
    assert np.linalg.norm(r.w - _Bowl.c) < 0.1 and W.contains(r.w)
    assert r.evaluations == 125 + 8 * 2 * 6 * 2


def test_bad_settings_are_refused() -> None:
    for bad in ({"grid": 1}, {"starts": 0}, {"rounds": -1}, {"scales": 0}, {"grid": 2.5}):
        with pytest.raises(ConfigError, match="WorstCaseConfig"):
            WorstCaseConfig(**bad)
    with pytest.raises(ConfigError, match="smaller grid"):
        WorstCaseDisturbance(cstr_batch, Box((0.0,) * 8, (1.0,) * 8), _margin,
                             WorstCaseConfig(grid=5))  # fmt: skip
    with pytest.raises(Exception, match="coordinates"):
        WorstCaseDisturbance(cstr_batch, Box((0.0,) * 3, (1.0,) * 3), _margin)


def test_uniform_disturbance() -> None:
    W = CSTR_SPEC.W
    w = UniformDisturbance(W)(0, np.zeros(2), np.random.default_rng(0))
    assert w.shape == (2,) and W.contains(w)


def test_at_the_repro_case_the_plants_worst_w_leaves_the_rcis_the_closed_form_accepts() -> None:
    """Measured with this FMU: the closed form (= the paper's MILP) rates the input safe at
    +9.881e-5; the plant's worst w, the corner [0.1, 2.0] (the linearization's too), puts the
    next state at -6.544e-6, outside R_r; the sound check refuses the input."""
    from controllers.safety import ClosedFormCheck, FMULinearizer, SoundCheck

    worst = WorstCaseDisturbance(cstr_batch, CSTR_SPEC.W, partial(scaled_margin, RCIS, CSTR_SPEC))
    r = worst.worst(REPRO_X, REPRO_U)
    closed = ClosedFormCheck(FMULinearizer(cstr_plant()), RCIS).check(REPRO_X, REPRO_U)
    assert closed.safe[0] and closed.margin[0] == pytest.approx(9.881e-5, abs=5e-7)
    assert r.margin == pytest.approx(-6.544e-6, abs=5e-8)
    assert r.margin < 0.0 < closed.margin[0] and not RCIS.contains(r.x_next)
    assert np.array_equal(r.w, [0.1, 2.0]) and np.array_equal(closed.w_worst[0], r.w)
    assert not SoundCheck(RCIS).check(REPRO_X, REPRO_U).safe[0]
