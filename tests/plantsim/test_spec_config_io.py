"""Spec boxes and checks, strict configs, atomic files."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from plantsim.config import ConfigError, from_dict, replace_checked, to_dict
from plantsim.cstr import CSTR_SPEC, cstr_jacobian, cstr_rhs
from plantsim.io import CorruptFileError, read_json, write_json_atomic
from plantsim.spec import Box, SpecError


def test_box_contains_sample_vertices() -> None:
    box = CSTR_SPEC.X
    assert box.contains([0.5, 350.0]) is True
    assert box.contains(np.array([[0.5, 350.0], [0.5, 356.0]])).tolist() == [True, False]
    pts = box.sample(np.random.default_rng(0), 100)
    assert box.contains(pts).all()
    assert box.vertices().shape == (4, 2)
    with pytest.raises(SpecError, match="empty"):
        Box((1.0,), (0.0,))
    with pytest.raises(SpecError, match="finite"):
        Box((0.0,), (float("inf"),))


def test_spec_checks_name_the_bad_value() -> None:
    with pytest.raises(SpecError, match=r"input Tc = 320.0 is outside its range \[285.0, 315.0\]"):
        CSTR_SPEC.check_input([320.0])
    with pytest.raises(SpecError, match="state cA = nan is not finite"):
        CSTR_SPEC.check_state([np.nan, 350.0])
    with pytest.raises(SpecError, match=r"shape \(2,\)"):
        CSTR_SPEC.check_disturbance([0.0])
    assert CSTR_SPEC.check_disturbance(None).tolist() == [0.0, 0.0]


def test_numpy_jacobian_matches_finite_differences() -> None:
    x = np.array([0.6, 352.0])
    u = np.array([300.0])
    J, Ju, Jw = cstr_jacobian(x)
    h = np.array([1e-7, 1e-5])
    fd = np.stack(
        [
            (cstr_rhs(x + np.eye(2)[i] * h[i], u) - cstr_rhs(x - np.eye(2)[i] * h[i], u))
            / (2 * h[i])
            for i in range(2)
        ],
        axis=1,
    )
    np.testing.assert_allclose(J, fd, rtol=1e-5)
    np.testing.assert_allclose(
        Ju[:, 0], (cstr_rhs(x, u + 1e-3) - cstr_rhs(x, u - 1e-3)) / 2e-3, rtol=1e-6
    )
    np.testing.assert_allclose(Jw.diagonal(), [1.0, 1.0])


@dataclass(frozen=True)
class Inner:
    gain: float = 1.0


@dataclass(frozen=True)
class Outer:
    steps: int = 3
    names: tuple[str, ...] = ("a",)
    inner: Inner = field(default_factory=Inner)


def test_config_round_trip_and_errors() -> None:
    cfg = Outer(steps=5, names=("x", "y"), inner=Inner(2.5))
    assert from_dict(Outer, to_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="unknown setting 'gian' for Outer.inner"):
        from_dict(Outer, {"inner": {"gian": 1}})
    with pytest.raises(ConfigError, match="Outer.steps must be an integer"):
        from_dict(Outer, {"steps": "five"})
    with pytest.raises(ConfigError, match="must be a number"):
        from_dict(Inner, {"gain": True})
    assert replace_checked(cfg, steps=9).steps == 9
    with pytest.raises(ConfigError, match="unknown setting 'stesp'"):
        replace_checked(cfg, stesp=9)


def test_atomic_json_and_corrupt_detection(tmp_path: Path) -> None:
    p = write_json_atomic(tmp_path / "a" / "r.json", {"x": [1, 2]})
    assert read_json(p) == {"x": [1, 2]}
    assert oct(p.stat().st_mode & 0o777) != oct(0o600)
    assert [f.name for f in p.parent.iterdir()] == ["r.json"]  # no temp file left behind
    p.write_text('{"x": [1, 2')  # truncated
    with pytest.raises(CorruptFileError, match="not valid JSON"):
        read_json(p)
    with pytest.raises(ValueError):
        write_json_atomic(tmp_path / "nan.json", {"x": float("nan")})
    assert not (tmp_path / "nan.json").exists()
    assert not any(n.startswith(".nan.json") for n in os.listdir(tmp_path))


def test_config_floats_are_finite_and_seeds_in_range() -> None:
    """A value no library can take is refused when the config is built, naming the field."""
    from controllers.ppo_config import PPOConfig
    from plantsim.config import MAX_SEED
    from studies.offline_training import OfflineTrainingConfig

    for bad in (float("inf"), float("-inf"), float("nan"), 10**400):
        with pytest.raises(ConfigError, match=r"PPOConfig.learning_rate must be a finite number"):
            from_dict(PPOConfig, {"learning_rate": bad})
    with pytest.raises(ConfigError, match=r"PPOConfig.seed must be a seed in 0 .. 2,147,483,647"):
        from_dict(PPOConfig, {"seed": 2**70})
    with pytest.raises(ConfigError, match=r"got -1"):
        from_dict(PPOConfig, {"seed": -1})
    nested = r"OfflineTrainingConfig.evaluation.seed must be a seed"
    with pytest.raises(ConfigError, match=nested):
        from_dict(OfflineTrainingConfig, {"evaluation": {"seed": MAX_SEED + 1}})
    assert from_dict(PPOConfig, {"seed": MAX_SEED, "learning_rate": 1}).learning_rate == 1.0


def test_a_binary_file_is_a_corrupt_json_file(tmp_path: Path) -> None:
    f = tmp_path / "r.json"
    f.write_bytes(b"\x80\x04\x95 not text")  # a pickle's first bytes
    with pytest.raises(CorruptFileError, match="is not a UTF-8 text file"):
        read_json(f)
