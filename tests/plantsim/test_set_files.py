"""Tests of plantsim.set_files: a study's set files read and checked for a plant."""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import pytest

from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC
from plantsim.io import write_json_atomic
from plantsim.set_files import file_digest, load_certified_set, load_safe_set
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


def test_a_missing_set_names_the_command_with_the_plant_options_given(tmp_path: Path) -> None:
    from plantsim.plant_config import PlantConfig, resolve_plant

    plant = resolve_plant(PlantConfig(parameters={"UA": 40000.0}))
    with pytest.raises(ConfigError) as e:
        load_certified_set(str(tmp_path / "rcis.json"), robust=True, plant=plant)
    assert "compute it with `plantsim sets compute --robust --plant cstr --param UA=40000`" in str(
        e.value
    )
    with pytest.raises(ConfigError, match="compute it with `plantsim sets compute`"):
        load_certified_set(str(tmp_path / "cis.json"), robust=False)
