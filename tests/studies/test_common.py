"""The plumbing every study shares lives in ``studies.common``: set files, test states, config
checks and the offline studies' command line. The old import paths (``studies.offline_training``,
``studies.online_stability``) give the same objects."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.env_config import EnvConfig
from plantsim.io import write_json_atomic
from studies import common
from studies.common import (
    array_digest,
    check_episode_steps,
    check_preset,
    check_study_basics,
    file_digest,
    load_certified_set,
    load_safe_set,
    prepare_test_states,
)
from studies.evaluation import EvalConfig, load_test_states
from tests.standins import band_polytope


def _fixture_set(path: Path, plant: str = "cstr") -> Path:
    write_json_atomic(
        path, {"plant": plant, "label": "test fixture", "polytope": band_polytope().to_dict()}
    )
    return path


def test_load_safe_set_reads_a_fixture_file_and_names_what_is_wrong(tmp_path: Path) -> None:
    path = _fixture_set(tmp_path / "band.json")
    poly, digest = load_safe_set(path, CSTR_SPEC)
    assert poly == band_polytope()
    assert digest == file_digest(path) == hashlib.sha256(path.read_bytes()).hexdigest()
    with pytest.raises(ConfigError, match="for plant 'tank', not 'cstr'"):
        load_safe_set(_fixture_set(tmp_path / "tank.json", "tank"), CSTR_SPEC)
    with pytest.raises(ConfigError, match=r"does not exist.*plantsim sets compute"):
        load_safe_set(tmp_path / "missing.json", CSTR_SPEC)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match="bad.json"):
        load_safe_set(tmp_path / "bad.json", CSTR_SPEC)
    square = {"A": [[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]], "b": [1.0, 0.0]}
    (tmp_path / "3d.json").write_text(json.dumps({"plant": "cstr", "polytope": square}))
    with pytest.raises(ConfigError, match="dimension 3, plant has 2 states"):
        load_safe_set(tmp_path / "3d.json", CSTR_SPEC)


def test_invariance_set_file_is_read_and_checked(tmp_path: Path) -> None:
    from plantsim.invariance import CISConfig, CSTREnclosureModel, compute_invariant_set

    # a coarse but certified CIS computed by plantsim.invariance (small grid: a few seconds)
    cis = compute_invariant_set(CSTREnclosureModel(), CISConfig(n_cells=(24, 24), n_inputs=(9,)))
    path = cis.save(tmp_path / "cis.json")
    poly, digest = load_safe_set(path, CSTR_SPEC)
    assert poly == cis.polytope and len(digest) == 64
    with pytest.raises(ConfigError, match="cannot be used for plant 'tank'"):
        load_safe_set(path, replace(CSTR_SPEC, name="tank"))
    assert load_certified_set(str(path), robust=False).polytope == cis.polytope
    with pytest.raises(ConfigError, match="cannot be used as the RCIS of 'cstr'"):
        load_certified_set(str(path), robust=True)
    with pytest.raises(ConfigError, match="plantsim sets compute --robust"):
        load_certified_set(str(tmp_path / "missing.json"), robust=True)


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


def test_config_checks() -> None:
    check_preset("quick")
    with pytest.raises(ConfigError, match="unknown preset 'huge'; choose one of: quick, default"):
        check_preset("huge")
    with pytest.raises(ConfigError, match="unknown preset 'custom-x'"):
        check_preset("custom-x")  # a preset file must be one of the presets
    check_preset("custom-x", custom=True)
    with pytest.raises(ConfigError, match=r"preset 'huge' is not valid.*starting with 'custom'"):
        check_study_basics("huge", 1, 0, 0)
    with pytest.raises(ConfigError, match="need runs >= 1"):
        check_study_basics("quick", 0, 0, 0)
    check_episode_steps(ppo=200, env=EnvConfig(), evaluation=EvalConfig())
    with pytest.raises(
        ConfigError, match="episode_steps must agree: study 100, env 200, evaluation 200"
    ):
        check_episode_steps(study=100, env=EnvConfig(), evaluation=EvalConfig())


def test_a_config_file_that_leaves_settings_out_gets_them_from_the_commands_preset(
    tmp_path: Path,
) -> None:
    """``{}`` is the CLI's default preset (quick), not the dataclass defaults; a partial file
    keeps the rest of its preset, nested settings included."""
    import argparse

    from studies.offline_training import OfflineTrainingConfig

    quick = common.load_preset(OfflineTrainingConfig, "offline_training", "quick")
    paper = common.load_preset(OfflineTrainingConfig, "offline_training", "paper")
    assert quick.runs != OfflineTrainingConfig().runs  # the trap: the defaults are not quick

    def base(data: dict, preset: str = "quick") -> OfflineTrainingConfig:
        f = tmp_path / "c.json"
        f.write_text(json.dumps(data), encoding="utf-8")
        args = argparse.Namespace(config=str(f), preset=preset)
        return common.base_config(OfflineTrainingConfig, "offline_training", args)

    assert base({}) == quick
    assert base({}, "paper") == paper
    assert base({"preset": "paper"}) == paper  # the preset the file names
    part = base({"ppo": {"episodes": 500}})
    assert part.ppo.episodes == 500 and part.ppo.learning_rate == quick.ppo.learning_rate
    assert part.runs == quick.runs


def test_the_studies_spread_is_the_sample_standard_deviation() -> None:
    # the probe's case: 33.45 ± 1.85 was the population value; the sample one is 2.62
    assert round(float(common.sample_std([31.6, 35.3])), 2) == 2.62
    assert float(common.sample_std([4.0])) == 0.0
    np.testing.assert_allclose(
        common.sample_std([[1.0, 10.0], [3.0, 14.0]], axis=0), [np.sqrt(2.0), np.sqrt(8.0)]
    )
