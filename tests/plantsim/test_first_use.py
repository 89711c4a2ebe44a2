"""What a newcomer hit on first use, each fixed: an InvariantSet is a SafeSet (and prints in one
line), relative set paths are found from any folder and a missing one names the absolute paths
tried, nonsensical settings and states are errors naming the value, a corrupt or FMI 1.0 FMU is a
clear error that leaves no extracted folder behind, and a mis-shaped input is a shape error."""

from __future__ import annotations

import os
import re
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

import plantsim.io
from controllers.ppo_config import PPOConfig
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.envs import CISEnv, CISVecEnv
from plantsim.fmu_plant import FMUError, FMUPlant, cstr_batch, cstr_fmu_path, cstr_plant
from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    InvariantSet,
    compute_invariant_set,
    load_set,
)
from plantsim.io import MissingFileError, resolve_input
from plantsim.spec import SpecError
from plantsim.transitions import SafeSet


@pytest.fixture(scope="module")
def cis() -> InvariantSet:
    # a coarse but certified CIS (seconds)
    return compute_invariant_set(
        CSTREnclosureModel(), CISConfig(n_cells=(32, 32), n_inputs=(13,), outer=False)
    )


# -- an InvariantSet is a SafeSet ------------------------------------------------------------
def test_invariant_set_is_a_safe_set(cis: InvariantSet) -> None:
    assert isinstance(cis, SafeSet)
    pts = cis.sample(np.random.default_rng(0), 50)
    assert pts.shape == (50, 2) and cis.contains(pts).all()
    np.testing.assert_array_equal(pts, cis.polytope.sample(np.random.default_rng(0), 50))
    env = CISVecEnv(cstr_batch(2), cis)  # failed before: "cannot sample the safe set ..." + 4 kB
    obs = env.reset()
    assert obs.shape == (2, 2)
    assert cis.contains(np.stack([info["x"] for info in env.reset_infos])).all()


def test_invariant_set_repr_is_one_short_line(cis: InvariantSet) -> None:
    text = repr(cis)
    assert "\n" not in text and len(text) < 200, text
    assert text.startswith("InvariantSet(CIS of 'cstr'") and "32x32 cells" in text


def test_a_non_set_is_named_by_type_not_dumped() -> None:
    class Huge:
        def __repr__(self) -> str:
            return "x" * 10_000

        def contains(self, x: object, tol: float = 0.0) -> bool:
            return True

    with pytest.raises(ConfigError) as e:
        CISVecEnv(cstr_batch(2), Huge())  # type: ignore[arg-type]
    msg = str(e.value)
    assert len(msg) < 400, len(msg)
    assert "a Huge" in msg and "sample(rng, n)" in msg and "xxxxxxxxxx" not in msg


# -- relative paths ----------------------------------------------------------------------------
def test_resolve_input_tries_base_then_cwd_then_project(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    project, cwd, base = tmp_path / "project", tmp_path / "cwd", tmp_path / "base"
    for folder in (project, cwd, base):
        (folder / "results").mkdir(parents=True)
    monkeypatch.setattr(plantsim.io, "PROJECT_ROOT", project)
    monkeypatch.chdir(cwd)
    rel = "results/f.json"
    (project / rel).write_text("p")
    assert resolve_input(rel) == project / rel  # only in the project
    (cwd / rel).write_text("c")
    assert resolve_input(rel) == cwd / rel  # the current folder first
    (base / rel).write_text("b")
    assert resolve_input(rel, base=base) == base / rel  # the config file's folder first
    assert resolve_input(project / rel) == project / rel  # absolute: as it is


def test_missing_file_names_the_absolute_paths_tried(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(plantsim.io, "PROJECT_ROOT", tmp_path / "project")
    monkeypatch.chdir(tmp_path)
    with pytest.raises(MissingFileError) as e:
        load_set("results/sets/nothing.json")
    msg = str(e.value)
    assert str(tmp_path / "results/sets/nothing.json") in msg
    assert str(tmp_path / "project/results/sets/nothing.json") in msg
    assert isinstance(e.value, FileNotFoundError)


def test_load_set_finds_a_relative_path_from_another_folder(
    cis: InvariantSet, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    project = tmp_path / "project"
    cis.save(project / "results/sets/cis.json")
    elsewhere = tmp_path / "notebooks"
    elsewhere.mkdir()
    monkeypatch.setattr(plantsim.io, "PROJECT_ROOT", project)
    monkeypatch.chdir(elsewhere)
    loaded = load_set("results/sets/cis.json")  # failed before: FileNotFoundError
    np.testing.assert_array_equal(loaded.polytope.A, cis.polytope.A)
    # a missing .npz names itself and the set file it belongs to
    (project / "results/sets/cis.npz").unlink()
    with pytest.raises(MissingFileError, match=r"cis\.npz .*set file .*cis\.json"):
        load_set("results/sets/cis.json")


# -- nonsensical settings ----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("clip_range", 0.0),
        ("clip_range", -0.2),
        ("clip_range", float("nan")),
        ("ent_coef", -0.01),
        ("vf_coef", -1.0),
        ("max_grad_norm", 0.0),
        ("max_grad_norm", -1.0),
        ("net_arch", ()),
        ("net_arch", (64, 0)),
        ("net_arch", (0,)),
    ],
)
def test_ppo_config_rejects_nonsense(field: str, value: object) -> None:
    with pytest.raises(
        ConfigError, match=rf"PPOConfig\.{field} must .* got {re.escape(str(value))}"
    ):
        PPOConfig(**{field: value})  # type: ignore[arg-type]


def test_ppo_config_defaults_and_sensible_values_pass() -> None:
    PPOConfig()
    PPOConfig(clip_range=0.1, ent_coef=0.0, max_grad_norm=10.0, net_arch=(32,))


def test_env_reset_outside_x_names_the_value(cis: InvariantSet) -> None:
    env = CISEnv(cstr_plant(), cis)
    with pytest.raises(SpecError, match=r"state T = 360\.0 is outside its range \[345\.0, 355"):
        env.reset(seed=0, options={"x0": [0.5, 360.0]})
    obs, info = env.reset(seed=0, options={"x0": [0.5, 350.0]})  # inside X: fine
    assert info["x"].tolist() == [0.5, 350.0]


# -- FMU files ---------------------------------------------------------------------------------
def _rewrite(src: Path, out: Path, edit: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(src) as zi, zipfile.ZipFile(out, "w") as zo:
        for item in zi.infolist():
            data = edit.get(item.filename, zi.read(item.filename))
            zo.writestr(item, data)
    return out


@pytest.fixture
def private_tmp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A temp folder of our own as the default of ``tempfile`` (to see what is left behind)."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def test_corrupt_fmu_is_a_clear_error_and_leaves_no_folder(
    tmp_path: Path, private_tmp: Path
) -> None:
    data = bytearray(cstr_fmu_path().read_bytes())
    with zipfile.ZipFile(cstr_fmu_path()) as z:
        binary = next(i for i in z.infolist() if i.filename.endswith(".so"))
    start = binary.header_offset + 30 + len(binary.filename) + len(binary.extra)
    for i in range(start + 100, start + 300):  # flip bytes inside the compressed library
        data[i] ^= 0xFF
    bad = tmp_path / "flipped.fmu"
    bad.write_bytes(bytes(data))
    with pytest.raises(FMUError, match=r"flipped\.fmu is not a valid FMU"):
        FMUPlant(bad, CSTR_SPEC)
    assert os.listdir(private_tmp) == []  # failed before: a half-extracted tmpXXXX folder
    truncated = tmp_path / "truncated.fmu"
    truncated.write_bytes(bytes(data[: len(data) // 2]))
    with pytest.raises(FMUError, match=r"truncated\.fmu is not a valid FMU"):
        FMUPlant(truncated, CSTR_SPEC)
    assert os.listdir(private_tmp) == []


def test_fmi1_model_description_is_named(tmp_path: Path, private_tmp: Path) -> None:
    src = cstr_fmu_path()
    with zipfile.ZipFile(src) as z:
        md = z.read("modelDescription.xml")
    assert b'fmiVersion="2.0"' in md
    fmu = _rewrite(
        src,
        tmp_path / "fmi1.fmu",
        {"modelDescription.xml": md.replace(b'fmiVersion="2.0"', b'fmiVersion="1.0"')},
    )
    # failed before: "is not a valid FMU: TypeError: int() argument must be ..."
    with pytest.raises(FMUError, match=r"fmi1\.fmu is an FMI 1\.0 FMU; FMUPlant needs FMI 2\.0"):
        FMUPlant(fmu, CSTR_SPEC)
    assert os.listdir(private_tmp) == []


def test_a_working_fmu_cleans_up_after_itself(private_tmp: Path) -> None:
    plant = FMUPlant(cstr_fmu_path(), CSTR_SPEC)
    assert len(os.listdir(private_tmp)) == 1  # its extracted folder
    plant.close()
    del plant
    import gc

    gc.collect()
    assert os.listdir(private_tmp) == []


@pytest.mark.parametrize("u", [300.0, [[300.0]], [300.0, 301.0], "a", None])
def test_step_with_a_mis_shaped_input_is_a_shape_error(u: object) -> None:
    plant = cstr_plant()
    with pytest.raises(SpecError, match=r"step needs u of shape \(1,\)"):
        plant.step(u)  # type: ignore[arg-type]
    # the plant is still usable afterwards
    assert plant.step([300.0]).shape == (2,)


def test_step_with_a_mis_shaped_disturbance_is_a_shape_error() -> None:
    plant = cstr_plant()
    x = plant.state
    with pytest.raises(SpecError, match=r"w of shape \(2,\)"):
        plant.step([300.0], 0.1)  # type: ignore[arg-type]
    with pytest.raises(SpecError, match=r"w of shape \(2,\)"):
        plant.step([300.0], [[0.1], [0.0]])  # type: ignore[arg-type]
    # a rejected w did not stick: the next step runs at the nominal disturbance
    ref = cstr_plant()
    ref.reset(x)
    np.testing.assert_array_equal(plant.step([300.0]), ref.step([300.0]))


def test_plant_reset_outside_its_declared_range_names_the_value() -> None:
    # outside X is allowed for the plant itself (a real run can leave X, and the supervisor's
    # model instance is reset wherever the plant is); a physically impossible state is not
    plant = cstr_plant(allow_outside=True)  # outside X only when asked for (plantsim.plant)
    assert plant.reset([0.5, 356.0]).tolist() == [0.5, 356.0]
    with pytest.raises(FMUError, match=r"cA = -1 is outside its declared range \[0, 100\]"):
        plant.reset([-1.0, 350.0])
    batch = cstr_batch(2, allow_outside=True)
    with pytest.raises(FMUError, match=r"T = 5000 is outside its declared range \[1, 2000\]"):
        batch.reset([[0.5, 350.0], [0.5, 5000.0]])
