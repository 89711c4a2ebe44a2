"""Input movement and settling (controllers/movement.py) against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.movement import (
    BOUND_TOL,
    Movement,
    measure_movement,
    movement_of,
    policy_movement,
)
from plantsim.cstr import CSTR_SPEC
from plantsim.spec import Box

U2 = Box(np.array([0.0, -1.0]), np.array([10.0, 1.0]))


def _batch() -> tuple[np.ndarray, np.ndarray]:
    # 2 episodes, T = 4 steps, 2 inputs, 1 state
    u = np.array(
        [
            [[0.0, 0.0], [10.0, 0.5], [4.0, 1.0], [10.0, 1.0]],
            [[5.0, -1.0], [5.0, -1.0], [6.0, 0.0], [9.0, 0.0]],
        ]
    )
    x = np.array(
        [
            [[0.0], [3.0], [1.0], [2.0], [5.0]],
            [[1.0], [1.0], [1.0], [4.0], [4.0]],
        ]
    )
    return x, u


def test_hand_computed_values() -> None:
    x, u = _batch()
    m = measure_movement(x, u, U2)
    # |Δu| ep 0: input 0: 10, 6, 6 -> mean 22/3, max 10; input 1: .5, .5, 0 -> mean 1/3, max .5
    # ep 1: input 0: 0, 1, 3 -> mean 4/3, max 3; input 1: 0, 1, 0 -> mean 1/3, max 1
    np.testing.assert_allclose(m.du_mean, [[22 / 3, 1 / 3], [4 / 3, 1 / 3]])
    np.testing.assert_allclose(m.du_max, [[10, 0.5], [3, 1]])
    # at a bound: ep 0 input 0: 0, 10, -, 10 -> 3/4; input 1: -, -, 1, 1 -> 2/4
    # ep 1 input 0: none; input 1: -1, -1 -> 2/4
    np.testing.assert_allclose(m.at_bound, [[0.75, 0.5], [0.0, 0.5]])
    # tail: k >= 3*4//4 = 3: ep 0 states 2, 5 -> 3; ep 1 states 4, 4 -> 0
    np.testing.assert_allclose(m.tail_p2p, [[3.0], [0.0]])


def test_bound_tolerance_is_relative_to_the_width() -> None:
    U = Box(np.array([0.0]), np.array([100.0]))
    near = 100.0 * BOUND_TOL * 0.5
    far = 100.0 * BOUND_TOL * 2.0
    u = np.array([[near], [100.0 - near], [far], [100.0 - far]])
    m = measure_movement(np.zeros((5, 1)), u, U)
    assert m.at_bound.tolist() == [[0.5]]


def test_summary_and_rows_round_trip() -> None:
    x = np.zeros((2, 5, 2))
    x[0, 3:, 1] = [350.0, 352.0]
    u = np.array([[[300.0], [320.0], [300.0], [310.0]], [[300.0], [300.0], [301.0], [301.0]]])
    m = measure_movement(x, u, CSTR_SPEC.U)
    s = m.summary(CSTR_SPEC)
    (un,) = CSTR_SPEC.input_names
    cA, T = CSTR_SPEC.state_names
    assert s["episodes"] == 2
    assert s["mean_abs_du_per_step"][un] == pytest.approx((50 / 3 + 1 / 3) / 2)
    assert s["max_abs_du_per_step"][un] == 20.0
    assert s["tail_peak_to_peak_mean"] == {cA: 0.0, T: 1.0}
    rows = [m.columns(CSTR_SPEC, i) for i in range(2)]
    back = Movement.from_rows(rows, CSTR_SPEC)
    assert back is not None and back.summary(CSTR_SPEC) == s
    assert Movement.from_rows([{**rows[0]}, {"episode": 1}], CSTR_SPEC) is None
    assert Movement.from_rows([], CSTR_SPEC) is None


def test_one_episode_and_bad_shapes() -> None:
    x, u = _batch()
    one = measure_movement(x[0], u[0], U2)
    np.testing.assert_allclose(one.du_mean, [[22 / 3, 1 / 3]])
    with pytest.raises(ValueError, match="expected"):
        measure_movement(x[:, :-1], u, U2)
    with pytest.raises(ValueError, match="at least 2"):
        measure_movement(x[:, :2], u[:, :1], U2)


def test_movement_of_trajectories() -> None:
    from controllers.closed_loop import Trajectory

    x, u = _batch()
    spec = CSTR_SPEC
    trajs = [
        Trajectory(
            t=np.arange(5.0),
            x=np.repeat(x[i], 2, axis=1),
            u_proposed=u[i, :, :1] + 300.0,
            u_applied=u[i, :, :1] + 300.0,
            w=np.zeros((4, spec.n_w)),
            intervened=np.zeros(4, dtype=bool),
            spec=spec,
        )
        for i in range(2)
    ]
    m = movement_of(trajs)
    np.testing.assert_allclose(m.du_mean, [[22 / 3], [4 / 3]])
    np.testing.assert_allclose(m.tail_p2p, [[3.0, 3.0], [0.0, 0.0]])


def test_policy_movement_measures_the_episodes_that_stay() -> None:
    from controllers.evaluation import failure_rate
    from plantsim.fmu_plant import cstr_batch

    class Band:
        def contains(self, x: np.ndarray) -> np.ndarray:
            return (x[:, 1] > 346.0) & (x[:, 1] < 355.0)

    def policy(x: np.ndarray) -> np.ndarray:  # bang-bang on T: hops between U's bounds
        return np.where(x[:, 1:2] > 350.0, 285.0, 315.0)

    plant = cstr_batch(3)
    x0 = np.array([[0.5, 350.0], [0.45, 352.0], [0.55, 348.0], [0.4, 354.9]])
    m, kept = policy_movement(policy, plant, Band(), x0, 12)
    res = failure_rate(policy, plant, Band(), x0, 12)
    assert 0 < kept == res.n_episodes - res.n_failed < len(x0)
    assert m is not None and len(m.du_mean) == kept
    assert np.all(m.at_bound == 1.0)  # every input at a bound of U
    # |Δu| is 0 or 30 K per step
    assert np.all((m.du_max == 30.0) | (m.du_max == 0.0))

    class Nowhere:
        def contains(self, x: np.ndarray) -> np.ndarray:
            return np.zeros(len(x), dtype=bool)

    assert policy_movement(policy, plant, Nowhere(), x0, 12) == (None, 0)
