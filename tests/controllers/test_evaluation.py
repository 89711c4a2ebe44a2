"""Tests of controllers.evaluation: failure semantics, chunking, seeded test states, FMU speed."""

from __future__ import annotations

import hashlib
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controllers.evaluation import (
    EvalConfig,
    array_digest,
    draw_test_states,
    failure_rate,
    load_test_states,
    prepare_test_states,
    save_test_states,
)
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.io import CorruptFileError
from tests.standins import LinearBatch, band_polytope, linear_step


def heat(x: np.ndarray) -> np.ndarray:
    return np.full((len(x), 1), 315.0)


def hold(x: np.ndarray) -> np.ndarray:
    # T_c that keeps the linear stand-in's temperature where it is: dT = 0 at T_c = T - 50
    return (x[:, 1:2] - 50.0).clip(285.0, 315.0)


def mixed(x: np.ndarray) -> np.ndarray:
    return np.where(x[:, :1] > 0.5, 315.0, 300.0)


def _reference(policy, x0: np.ndarray, region, steps: int) -> np.ndarray:
    """Plain per-episode loop (no batching, no early stop): the definition of a failure."""
    out = []
    for x in x0:
        s = x[None].copy()
        left = 0
        for k in range(1, steps + 1):
            s = linear_step(s, policy(s), CSTR_SPEC.dt)
            if not region.contains(s[0]):
                left = k
                break
        out.append(left)
    return np.array(out)


def test_failure_definition_and_chunking() -> None:
    R = band_polytope()
    x0 = draw_test_states(R, 53, seed=1)
    ref = _reference(mixed, x0, R, 40)
    assert 0 < (ref > 0).sum() < 53  # the test is not trivial
    for n in (7, 53, 64):  # chunked, exact, padded
        res = failure_rate(mixed, LinearBatch(n), R, x0, episode_steps=40)
        np.testing.assert_array_equal(res.exit_step, ref)
        assert res.n_failed == (ref > 0).sum() and res.rate == pytest.approx(res.n_failed / 53)


def test_all_fail_or_none_fail() -> None:
    R = band_polytope()
    x0 = draw_test_states(R, 20, seed=2)
    assert failure_rate(heat, LinearBatch(8), R, x0).rate == 1.0
    assert failure_rate(hold, LinearBatch(8), R, x0).rate == 0.0


def test_test_states_are_seeded_and_round_trip(tmp_path: Path) -> None:
    R = band_polytope()
    a, b = draw_test_states(R, 100, 5), draw_test_states(R, 100, 5)
    np.testing.assert_array_equal(a, b)
    assert R.contains(a).all()
    assert not np.array_equal(a, draw_test_states(R, 100, 6))
    p = save_test_states(tmp_path / "x0.csv", a, CSTR_SPEC.state_names)
    np.testing.assert_array_equal(load_test_states(p, 2), a)  # exact: floats written as repr
    p.write_text(p.read_text()[:-30])  # truncated mid-row
    with pytest.raises(CorruptFileError):
        load_test_states(p, 2)


def test_bad_eval_config() -> None:
    with pytest.raises(ConfigError, match="n_states"):
        EvalConfig(n_states=0)


def test_ten_thousand_episodes_on_the_fmu_take_seconds() -> None:
    from plantsim.fmu_plant import cstr_batch

    R = band_polytope()
    x0 = draw_test_states(R, 10_000, seed=0)
    plant = cstr_batch(1_000)
    t0 = time.perf_counter()
    res = failure_rate(mixed, plant, R, x0)
    took = time.perf_counter() - t0
    assert res.n_episodes == 10_000
    assert took < 120, took  # generous on a shared 2-core machine; ~10 s when idle


def test_prepare_test_states_saves_seeded_states_in_R_with_the_digest_read_back(
    tmp_path: Path,
) -> None:
    R = band_polytope()
    ev = EvalConfig(n_states=40, seed=3)
    path, digest = prepare_test_states(tmp_path, R, ev)
    assert path == tmp_path / "test_states.csv"
    x0 = load_test_states(path, CSTR_SPEC.n_x)
    assert x0.shape == (40, 2) and bool(np.all(R.contains(x0)))
    assert digest == array_digest(x0)
    (tmp_path / "again").mkdir()
    again, digest2 = prepare_test_states(tmp_path / "again", R, ev)
    assert digest2 == digest and again.read_text() == path.read_text()  # deterministic
    _, other = prepare_test_states(tmp_path, R, replace(ev, seed=4))
    assert other != digest


def test_array_digest_is_of_the_float64_values_in_c_order() -> None:
    a = np.arange(6, dtype=np.float64).reshape(2, 3)
    assert array_digest(a) == hashlib.sha256(a.tobytes()).hexdigest()
    assert array_digest(a.astype(np.float32)) == array_digest(a)  # the values, as float64
    assert array_digest(np.asfortranarray(a)) == array_digest(a)  # not the memory layout
    assert array_digest(a.T) != array_digest(a)
