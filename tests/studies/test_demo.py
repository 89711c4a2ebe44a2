"""The demo study end to end (tiny config) and the plantsim CLI around it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plantsim.config import ConfigError, from_dict
from studies.cli import main as cli_main
from studies.demo import DemoConfig, main


def test_demo_writes_config_results_and_figures(tmp_path: Path) -> None:
    cfg = DemoConfig(initial_states=((0.3, 354.0), (0.7, 345.5)), steps=30, out=str(tmp_path))
    out = main(cfg)
    assert out == tmp_path
    for name in (
        "config.json",
        "results.json",
        "trajectories.csv",
        "trajectories.npz",
        "state_space.png",
        "time_series.png",
    ):
        assert (out / name).stat().st_size > 0, name
    # the stored config rebuilds the same config (a reader can rerun it)
    stored = json.loads((out / "config.json").read_text())
    assert from_dict(DemoConfig, stored) == cfg
    results = json.loads((out / "results.json").read_text())
    assert results["all_stayed_in_X"] is True
    assert len(results["runs"]) == 2
    np.testing.assert_allclose(
        results["runs"][0]["x_final"], results["controller"]["x_s"], atol=1e-3
    )
    assert (out / "state_space.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the input movement, recomputed from the saved trajectories
    saved = np.load(out / "trajectories.npz")
    du = [np.abs(np.diff(saved[f"u_applied_{i}"][:, 0])) for i in range(2)]
    m = results["movement"]
    ((name, mean),) = m["mean_abs_du_per_step"].items()
    assert m["episodes"] == 2 and np.isclose(mean, np.mean([d.mean() for d in du]))
    assert m["max_abs_du_per_step"][name] == max(d.max() for d in du)
    assert 0.0 <= m["share_of_steps_at_U_bound"][name] <= 1.0


def test_demo_rejects_bad_config() -> None:
    with pytest.raises(ConfigError, match=r"\(1.5, 350.0\) is outside X"):
        DemoConfig(initial_states=((1.5, 350.0),))
    with pytest.raises(ConfigError, match="unknown setting 'step'"):
        from_dict(DemoConfig, {"step": 3})


def test_cli_demo(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["demo", "--out", str(tmp_path), "--steps", "5"]) == 0
    assert "results written to" in capsys.readouterr().out
    assert json.loads((tmp_path / "config.json").read_text())["steps"] == 5


def test_cli_rejects_bad_arguments(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["demo", "--steps", "-3"]) == 2
    assert capsys.readouterr().err.strip() == (
        "plantsim demo: error: DemoConfig.steps must be at least 1, got -3"
    )
    with pytest.raises(SystemExit) as e:
        cli_main(["demo", "--steps", "three"])
    assert e.value.code == 2
    assert "--steps: expected an integer, got 'three'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["no-such-command"])
    assert "invalid choice: 'no-such-command'" in capsys.readouterr().err


def test_console_script_help() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "studies.cli", "--help"], capture_output=True, text=True, check=True
    )
    assert "demo" in result.stdout


def test_demo_on_a_second_plant_names_it(tmp_path: Path) -> None:
    from plantsim.plant_config import PlantConfig

    cfg = DemoConfig(plant=PlantConfig(name="van_de_vusse"), steps=40, out=str(tmp_path))
    main(cfg)
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["plant"]["name"] == "van_de_vusse"
    assert results["plant"]["fmu"].endswith("van_de_vusse.fmu")
    assert len(results["plant"]["fmu_sha256"]) == 64
    # the default starts are X's centre and four points towards its corners
    assert len(results["runs"]) == 5
    x_s = np.asarray(results["controller"]["x_s"])
    np.testing.assert_allclose(results["runs"][0]["x_final"], x_s, rtol=0, atol=1e-2)
    assert from_dict(DemoConfig, json.loads((tmp_path / "config.json").read_text())) == cfg


def test_cli_demo_plant_options_and_config_rerun(tmp_path: Path) -> None:
    out = tmp_path / "ua"
    assert cli_main(["demo", "--param", "UA=40000", "--steps", "5", "--out", str(out)]) == 0
    first = json.loads((out / "results.json").read_text())
    assert first["plant"]["parameters"]["UA"] == 40000.0
    assert first["plant"]["fmu_overrides"] == {"UA": 40000.0}
    again = tmp_path / "again"
    assert cli_main(["demo", "--config", str(out / "config.json"), "--out", str(again)]) == 0
    second = json.loads((again / "results.json").read_text())
    assert second["runs"] == first["runs"]
    with pytest.raises(SystemExit):
        cli_main(["demo", "--param", "UA"])  # not NAME=VALUE


ONE_STATE_PLANT = """
from plantsim.plants import Parameter, PlantDefinition
from plantsim.spec import Box, PlantSpec

TANK = PlantDefinition(
    name="one_tank",
    spec=PlantSpec(
        name="one_tank", state_names=("h",), state_units=("m",),
        input_names=("q",), input_units=("m3/min",),
        disturbance_names=("q_in",), disturbance_units=("m3/min",),
        X=Box((0.5,), (2.0,)), U=Box((0.0,), (1.0,)), W=Box((-0.05,), (0.05,)), dt=0.5,
    ),
    parameters=(Parameter("A", 2.0, "m2", "cross-section", low=0.0, low_open=True),
                Parameter("k", 0.5, "m2.5/min", "orifice coefficient", low=0.0, low_open=True)),
    rhs=lambda x, u, w, p, m: [(u[0] + w[0] - p.k * m.sqrt(x[0])) / p.A],
)
"""


def test_demo_on_a_one_state_plant_from_its_file(tmp_path: Path) -> None:
    """A one-state plant of the user's, by file: the time series, no state-plane figure."""
    (tmp_path / "one_tank.py").write_text(ONE_STATE_PLANT, encoding="utf-8")
    env = {**os.environ, "PLANTSIM_FMU_DIR": str(tmp_path / "fmu")}
    done = subprocess.run(
        [sys.executable, "-m", "studies.cli", "demo", "--plant", str(tmp_path / "one_tank.py"),
         "--steps", "5", "--out", str(tmp_path / "demo")],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "demo" / "time_series.png").read_bytes()[:4] == b"\x89PNG"
    assert not (tmp_path / "demo" / "state_space.png").exists()
    assert (
        json.loads((tmp_path / "demo" / "results.json").read_text())["plant"]["name"] == "one_tank"
    )
