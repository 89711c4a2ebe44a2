"""Any plant, end to end at tiny sizes: sets, offline training and the CLI on a second plant
(the Van de Vusse reactor) and on a CSTR whose FMU was built with other parameters."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from plantsim.config import ConfigError, from_dict
from plantsim.invariance import FitConfig
from plantsim.plant_config import PlantConfig
from plantsim.plants import get_plant
from studies import offline_training
from studies.cli import main as cli_main
from tests.standins import tiny_sets

ROOT = Path(__file__).resolve().parents[2]
TINY_PPO = {"episodes": 20, "n_envs": 10, "batch_size": 500}
TINY_EVAL = {"n_states": 50, "batch": 50, "seed": 1}
VDV = PlantConfig(name="van_de_vusse")


def _sets(plant: PlantConfig, out: Path, fit: FitConfig, n: int = 24, n_u: int = 11) -> Path:
    return tiny_sets(plant, out, fit, n, n_u, figure=True)


@pytest.fixture(scope="module")
def vdv_sets(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # axis-aligned facets: see plantsim.plants.van_de_vusse for why slanted ones fail there
    return _sets(VDV, tmp_path_factory.mktemp("vdv") / "sets", FitConfig(n_directions=4))


def _offline(
    plant: PlantConfig, set_file: Path, out: Path
) -> offline_training.OfflineTrainingConfig:
    data = {
        "preset": "custom-tiny",
        "runs": 1,
        "ppo": TINY_PPO,
        "evaluation": TINY_EVAL,
        "set_file": str(set_file),
        "out": str(out),
        "workers": 1,
        "plant": {"name": plant.name, "fmu": plant.fmu, "parameters": plant.parameters},
    }
    return from_dict(offline_training.OfflineTrainingConfig, data)


def test_second_plant_sets_record_the_plant(vdv_sets: Path) -> None:
    summary = json.loads((vdv_sets / "summary.json").read_text())
    assert summary["plant"]["name"] == "van_de_vusse"
    assert summary["sets"]["cis"]["stats"]["inner_fraction_of_X"] > 0.3
    assert summary["steady_state"] == {}  # the economic optimum is the CSTR's
    meta = json.loads((vdv_sets / "cis.json").read_text())["metadata"]
    assert meta["plant"]["name"] == "van_de_vusse"
    assert meta["plant"]["fmu_sha256"] == summary["plant"]["fmu_sha256"]
    assert (vdv_sets / "sets.png").stat().st_size > 0


def test_second_plant_offline_training_runs_and_names_it(vdv_sets: Path, tmp_path: Path) -> None:
    folder = offline_training.main(_offline(VDV, vdv_sets / "cis.json", tmp_path))
    results = json.loads((folder / "results.json").read_text())
    assert results["plant"]["name"] == "van_de_vusse"
    assert results["plant"]["parameters"]["k1"] == get_plant("van_de_vusse").p.k1
    rate = results["failure_rate_percent"]["mean"]
    assert 0.0 <= rate <= 100.0
    # the saved agent is the Van de Vusse one (1 input, 2 states) and is reused on a rerun
    again = offline_training.main(_offline(VDV, vdv_sets / "cis.json", tmp_path))
    assert json.loads((again / "results.json").read_text())["failure_rate_percent"]["mean"] == rate


def test_a_set_of_another_plant_is_refused_before_training(vdv_sets: Path, tmp_path: Path) -> None:
    cstr_sets = _sets(PlantConfig(), tmp_path / "cstr-sets", FitConfig(n_directions=4))
    # the CSTR's set for the Van de Vusse plant: another spec
    with pytest.raises(ConfigError, match="cannot be used for plant 'van_de_vusse'"):
        offline_training.main(_offline(VDV, cstr_sets / "cis.json", tmp_path))
    # the nominal CSTR's set for the UA -20% CSTR: the message names UA
    ua = PlantConfig(parameters={"UA": 40_000.0})
    with pytest.raises(ConfigError, match=r"UA: 50000.0 in the set file, 40000.0"):
        offline_training.main(_offline(ua, cstr_sets / "cis.json", tmp_path))
    assert not (tmp_path / "offline-training").exists()  # nothing was trained


def test_cli_runs_a_second_plant(vdv_sets: Path, tmp_path: Path) -> None:
    out = tmp_path / "results"
    rc = cli_main(
        ["study", "offline-training", "--preset", "quick", "--plant", "van_de_vusse",
         "--set-file", str(vdv_sets / "cis.json"), "--out", str(out), "--runs", "1",
         "--workers", "1", "--trainer", "sb3"]
    )  # fmt: skip
    assert rc == 0 or rc is None
    cfg = json.loads((out / "offline-training" / "quick" / "results.json").read_text())
    assert cfg["config"]["plant"]["name"] == "van_de_vusse"
    assert cfg["plant"]["name"] == "van_de_vusse"


def test_a_user_built_fmu_is_the_plant_by_config_only(tmp_path: Path) -> None:
    from plantsim.fmu_build import build_plant_fmu

    fmu = build_plant_fmu(get_plant("cstr").with_parameters(UA=40_000.0), tmp_path / "UA40.fmu")
    plant = PlantConfig(fmu=str(fmu))
    # less cooling, a smaller CIS (at 64 x 64: 36.8% of X's cells, nominal 42.8%); its polytope
    # needs this finer grid to be certified
    out = _sets(plant, tmp_path / "sets", FitConfig(n_directions=16), n=64, n_u=31)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["plant"]["parameters"]["UA"] == 40_000.0  # read from the FMU, not written
    assert summary["plant"]["fmu_overrides"] == {}
    nominal = _sets(PlantConfig(), tmp_path / "nominal-sets", FitConfig(n_directions=16), 64, 31)
    a = json.loads((out / "cis.json").read_text())["polytope"]
    b = json.loads((nominal / "cis.json").read_text())["polytope"]
    assert a != b  # another plant, another set
    cells = json.loads((out / "summary.json").read_text())["sets"]["cis"]["stats"]
    assert cells["inner_fraction_of_X"] < summary_nominal_fraction(nominal) - 0.03


def summary_nominal_fraction(folder: Path) -> float:
    return json.loads((folder / "summary.json").read_text())["sets"]["cis"]["stats"][
        "inner_fraction_of_X"
    ]


def test_second_plant_online_stability_stays_in_its_cis(vdv_sets: Path, tmp_path: Path) -> None:
    from studies import online_stability

    folder = offline_training.main(_offline(VDV, vdv_sets / "cis.json", tmp_path))
    data = {
        "preset": "custom-tiny",
        "episodes": 4,
        "episode_steps": 30,
        "env": {"episode_steps": 30},
        "evaluation": {"n_states": 20, "batch": 20, "seed": 1, "episode_steps": 30},
        "chunk": 2,
        "supervisor": {"max_itr": 2, "anchor_size": 16},
        "agent": str(folder / "runs" / "run-01-agent"),
        "set_file": str(vdv_sets / "cis.json"),
        "out": str(tmp_path),
        "figure_episodes": 1,
        "plant": {"name": "van_de_vusse"},
    }
    out = online_stability.main(from_dict(online_stability.OnlineStabilityConfig, data))
    res = json.loads((out / "results.json").read_text())
    assert res["plant"]["name"] == "van_de_vusse"
    assert res["online"]["episodes_left_R"] == 0  # Algorithm 2 keeps the loop in the CIS
    header = (out / "episodes.csv").read_text().splitlines()[0]
    assert header.startswith("episode,cA0,cB0,left_R")
    # a missing set names the command that makes it for this plant
    with pytest.raises(ConfigError, match="plantsim sets compute --plant van_de_vusse"):
        online_stability.main(
            from_dict(
                online_stability.OnlineStabilityConfig,
                {**data, "set_file": str(tmp_path / "missing.json")},
            )
        )
    # the CSTR's CIS is refused for it, naming the plant
    cstr = _sets(PlantConfig(), tmp_path / "cstr-sets", FitConfig(n_directions=4))
    with pytest.raises(ConfigError, match="cannot be used as the CIS of 'van_de_vusse'"):
        online_stability.main(
            from_dict(
                online_stability.OnlineStabilityConfig,
                {**data, "set_file": str(cstr / "cis.json")},
            )
        )


def test_config_file_restarts_any_study_from_what_it_recorded(
    vdv_sets: Path, tmp_path: Path
) -> None:
    from studies.cli import build_parser

    cfg = _offline(VDV, vdv_sets / "cis.json", tmp_path)
    folder = offline_training.main(cfg)
    parser = build_parser(lazy=False)
    for name in ("results.json",):
        args = parser.parse_args(["study", "offline-training", "--config", str(folder / name)])
        again = offline_training.OfflineTraining.config_from_args(args)
        assert again == cfg  # the plant, the set file and every setting come back
    # other options still override the stored config
    args = parser.parse_args(
        ["study", "offline-training", "--config", str(folder / "results.json"), "--runs", "3"]
    )
    cfg3 = offline_training.OfflineTraining.config_from_args(args)
    assert cfg3.runs == 3 and cfg3.plant == cfg.plant
    args = parser.parse_args(["study", "online-stability", "--config", str(tmp_path / "no.json")])
    from studies import online_stability

    with pytest.raises(ConfigError, match="no.json does not exist"):
        online_stability.OnlineStability.config_from_args(args)
