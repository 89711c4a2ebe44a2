"""The plumbing every study shares lives in ``studies.common``: presets, config files, config
checks and the offline studies' command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controllers.evaluation import EvalConfig
from plantsim.config import ConfigError
from plantsim.env_config import EnvConfig
from studies import common
from studies.common import check_episode_steps, check_preset, check_study_basics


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
