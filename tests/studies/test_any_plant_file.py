"""A plant in one file outside the package, run from the command line with no Python wrapper.

The file (a two-tank plant written into a temporary folder) is named with ``--plant path.py``;
its FMU is generated on first use, ``demo`` and ``sets compute`` run on it in subprocesses, and
``offline-training`` trains on it in a spawned sweep worker (which loads the file from the route
the config records). Also from the command line: the ``package.module:NAME`` and entry-point
routes, the unknown-plant message, the refusal of another plant's FMU and of a parameter outside
its range.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

TWO_TANK = '''"""Two tanks in series, draining through orifices."""

from plantsim.plants import Parameter, PlantDefaults, PlantDefinition
from plantsim.spec import Box, PlantSpec


def two_tank_rhs(x, u, w, p, m):
    out1 = p.k1 * m.sqrt(x[0])
    return [(u[0] - out1) / p.A1, (out1 + w[0] - p.k2 * m.sqrt(x[1])) / p.A2]


TWO_TANK = PlantDefinition(
    name="{name}",
    spec=PlantSpec(
        name="{name}", state_names=("h1", "h2"), state_units=("m", "m"),
        input_names=("q",), input_units=("m3/min",),
        disturbance_names=("q_in",), disturbance_units=("m3/min",),
        X=Box((0.5, 0.5), (2.0, 2.0)), U=Box((0.0,), (1.0,)), W=Box((-0.02,), (0.02,)), dt=0.5,
    ),
    parameters=(
        Parameter("A1", 2.0, "m2", "cross-section of tank 1", low=0.0, low_open=True),
        Parameter("A2", 2.0, "m2", "cross-section of tank 2", low=0.0, low_open=True),
        Parameter("k1", 0.5, "m2.5/min", "orifice of tank 1", low=0.0, low_open=True),
        Parameter("k2", 0.5, "m2.5/min", "orifice of tank 2", low=0.0, low_open=True),
    ),
    rhs=two_tank_rhs,
    defaults=PlantDefaults(title="two tanks", initial_states=((1.5, 1.5), (0.8, 1.2))),
)
'''
TINY_SETS = {"cis": {"n_cells": [16, 16], "n_inputs": [9], "outer": False}, "figure": False}
TINY_TRAINING = {
    "ppo": {"episodes": 20, "n_envs": 10, "batch_size": 500},
    "evaluation": {"n_states": 50, "batch": 50, "seed": 1},
    "runs": 1,
    "workers": 1,
}


def _env(tmp: Path, extra_path: Path | None = None) -> dict[str, str]:
    env = dict(os.environ)
    paths = [str(ROOT)] + ([str(extra_path)] if extra_path else [])
    env["PYTHONPATH"] = os.pathsep.join(paths + [env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PLANTSIM_FMU_DIR"] = str(tmp / "fmu")
    return env


def _plantsim(args: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "studies.cli", *args],
        cwd=cwd, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


@pytest.fixture(scope="module")
def plant_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("user_plant")
    (d / "two_tank.py").write_text(TWO_TANK.format(name="two_tank"))
    return d


@pytest.fixture(scope="module")
def sets_dir(plant_dir: Path) -> Path:
    """``plantsim sets compute --plant two_tank.py`` at a tiny size (a --config file)."""
    (plant_dir / "tiny_sets.json").write_text(json.dumps(TINY_SETS))
    r = _plantsim(
        ["sets", "compute", "--plant", "two_tank.py", "--config", "tiny_sets.json",
         "--out", "sets"],
        plant_dir, _env(plant_dir),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return plant_dir / "sets"


def test_demo_runs_a_plant_file_and_builds_its_fmu(plant_dir: Path) -> None:
    r = _plantsim(["demo", "--plant", "two_tank.py", "--steps", "5", "--out", "demo"],
                  plant_dir, _env(plant_dir))  # fmt: skip
    assert r.returncode == 0, r.stderr
    fmu = plant_dir / "fmu" / "two_tank.fmu"
    assert f"building the FMU of plant 'two_tank' from its definition at {fmu}" in r.stderr
    results = json.loads((plant_dir / "demo" / "results.json").read_text())
    assert results["plant"]["name"] == "two_tank"
    assert results["plant"]["fmu"] == str(fmu)
    # the route is recorded as an absolute path: any process resolves the same file
    cfg = json.loads((plant_dir / "demo" / "config.json").read_text())
    assert cfg["plant"]["name"] == str(plant_dir / "two_tank.py")
    assert len(results["runs"]) == 2  # the plant's own PlantDefaults.initial_states
    # the FMU is up to date now: a second run does not build it again
    r = _plantsim(["demo", "--plant", "two_tank.py", "--steps", "2", "--out", "demo2"],
                  plant_dir, _env(plant_dir))  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "building the FMU" not in r.stderr


def test_sets_compute_on_a_plant_file(sets_dir: Path) -> None:
    summary = json.loads((sets_dir / "summary.json").read_text())
    assert summary["plant"]["name"] == "two_tank"
    assert summary["sets"]["cis"]["stats"]["inner_fraction_of_X"] > 0.5


def test_a_spawned_sweep_worker_resolves_the_plant_file(plant_dir: Path, sets_dir: Path) -> None:
    (plant_dir / "tiny_training.json").write_text(json.dumps(TINY_TRAINING))
    r = _plantsim(
        ["study", "offline-training", "--config", "tiny_training.json", "--plant", "two_tank.py",
         "--set-file", str(sets_dir / "cis.json"), "--out", "trained", "--workers", "1"],
        plant_dir, _env(plant_dir),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    (results,) = (plant_dir / "trained").rglob("results.json")
    doc = json.loads(results.read_text())
    assert doc["plant"]["name"] == "two_tank"
    assert 0.0 <= doc["failure_rate_percent"]["mean"] <= 100.0


def test_module_and_entry_point_routes(plant_dir: Path, tmp_path: Path) -> None:
    site = tmp_path / "site"
    (site / "my_plants").mkdir(parents=True)
    (site / "my_plants" / "__init__.py").write_text("")
    (site / "my_plants" / "tanks.py").write_text(TWO_TANK.format(name="tank_pair"))
    dist = site / "my_plants-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: my-plants\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[plantsim.plants]\ntank_pair = my_plants.tanks:TWO_TANK\n"
    )
    env = _env(tmp_path, extra_path=site)
    for route in ("my_plants.tanks:TWO_TANK", "tank_pair"):
        r = _plantsim(["demo", "--plant", route, "--steps", "2", "--out", f"demo-{route}"],
                      tmp_path, env)  # fmt: skip
        assert r.returncode == 0, r.stderr
        results = json.loads((tmp_path / f"demo-{route}" / "results.json").read_text())
        assert results["plant"]["name"] == "tank_pair"


def test_unknown_plant_names_the_routes(tmp_path: Path) -> None:
    r = _plantsim(["demo", "--plant", "two_tank", "--out", "x"], tmp_path, _env(tmp_path))
    assert r.returncode == 2
    line = r.stderr.strip().splitlines()[-1]
    assert "unknown plant 'two_tank'; available: cstr, van_de_vusse" in line
    assert "--plant path/to/my_plant.py" in line and "package.module:NAME" in line
    assert "'plantsim.plants' entry point" in line


def test_another_plants_fmu_is_refused_before_computing(tmp_path: Path) -> None:
    cstr_fmu = os.environ["PLANTSIM_CSTR_FMU"]
    r = _plantsim(
        ["sets", "compute", "--plant", "van_de_vusse", "--fmu", cstr_fmu, "--out", "sets"],
        tmp_path, _env(tmp_path),
    )  # fmt: skip
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert f"{cstr_fmu} does not play plant 'van_de_vusse'" in line
    assert "state cB is not an FMU variable" in line and "input D is not an FMU variable" in line
    assert not (tmp_path / "sets" / "cis.json").exists()


@pytest.mark.parametrize("value", ["0", "-5"])
def test_a_parameter_outside_its_range_is_refused_by_name(tmp_path: Path, value: str) -> None:
    r = _plantsim(["sets", "compute", "--param", f"UA={value}", "--out", "sets"],
                  tmp_path, _env(tmp_path))  # fmt: skip
    assert r.returncode == 2
    (line,) = r.stderr.strip().splitlines()
    assert f"UA = {value} is outside its physical range UA > 0 (J/(min K))" in line
    assert not (tmp_path / "sets" / "cis.json").exists()
