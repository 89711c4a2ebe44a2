"""Tests of studies.sets_study: results, reuse by hash, recompute on corruption, the CLI."""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from plantsim.config import ConfigError, from_dict
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.invariance import SetMismatchError
from plantsim.plant_config import PlantConfig
from studies.sets_study import SetsStudyConfig, add_cli, load_preset, load_set, main


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[SetsStudyConfig, Path]:
    out = tmp_path_factory.mktemp("sets")
    # smaller than the quick preset: this test is about files, reuse and recomputation
    cfg = from_dict(
        SetsStudyConfig,
        {
            "preset": "custom-test",
            "cis": {"n_cells": [48, 48], "n_inputs": [21], "substeps": 3},
            "fit": {"n_directions": 16, "regrow_steps": 0},
            "robust": True,
            "out": str(out),
        },
    )
    return cfg, main(cfg)


def test_outputs(quick_run: tuple[SetsStudyConfig, Path]) -> None:
    cfg, out = quick_run
    for name in ("cis.json", "cis.npz", "rcis.json", "rcis.npz", "sets.png", "config.json"):
        assert (out / name).exists(), name
    summary = json.loads((out / "summary.json").read_text())
    assert {s["status"] for s in summary["sets"].values()} == {"computed"}
    assert summary["rcis_inside_cis"] is True
    ss = summary["steady_state"]["cis"]
    assert abs(ss["x"][0] - 0.41) <= 0.01 and abs(ss["x"][1] - 354.98) <= 0.1
    assert json.loads((out / "config.json").read_text())["preset"] == "custom-test"
    cis = load_set(out / "cis.json", CSTR_SPEC, CSTRParameters())
    rcis = load_set(out / "rcis.json", CSTR_SPEC, CSTRParameters(), robust=True)
    assert rcis.robust and not cis.robust
    assert np.all(cis.polytope.contains(rcis.polytope.vertices(), tol=1e-9))


def test_reuse_and_recompute(quick_run: tuple[SetsStudyConfig, Path]) -> None:
    cfg, out = quick_run
    cfg = dataclasses.replace(cfg, figure=False)
    main(cfg)
    summary = json.loads((out / "summary.json").read_text())
    assert [s["status"] for s in summary["sets"].values()] == ["reused", "reused"]
    # a corrupt file is recomputed, never reused
    (out / "rcis.npz").write_bytes(b"garbage")
    main(cfg)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sets"]["cis"]["status"] == "reused"
    assert summary["sets"]["rcis"]["status"] == "computed"
    assert "CorruptFileError" in summary["sets"]["rcis"]["recompute_reason"]
    # a set for other parameters in the folder is recomputed, and loading it strictly fails
    other = dataclasses.replace(cfg, plant=PlantConfig(parameters={"UA": 4.9e4}), robust=False)
    main(other)
    summary = json.loads((out / "summary.json").read_text())
    assert "SetMismatchError" in summary["sets"]["cis"]["recompute_reason"]
    with pytest.raises(SetMismatchError):
        load_set(out / "cis.json", CSTR_SPEC, CSTRParameters())


def test_cli_registration() -> None:
    parser = argparse.ArgumentParser(prog="plantsim")
    add_cli(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sets", "compute", "--robust", "--preset", "quick", "--out", "x"])
    assert args.preset == "quick" and callable(args.func)
    from studies.flags import overrides

    assert overrides(args, args.flag_names) == {"robust": True, "out": "x"}
    args = parser.parse_args(["sets", "compute", "--cis.n-cells", "40,40", "--no-figure"])
    assert overrides(args, args.flag_names) == {"cis": {"n_cells": [40, 40]}, "figure": False}
    with pytest.raises(SystemExit):
        parser.parse_args(["sets", "compute", "--preset", "huge"])


def test_presets_and_config_errors() -> None:
    for name in ("quick", "default", "paper"):
        assert load_preset(name).preset == name
    with pytest.raises(ConfigError, match="unknown preset"):
        load_preset("huge")
    with pytest.raises(ConfigError):
        SetsStudyConfig(preset="nope")


def test_low_retention_is_a_warning(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # four axis-aligned facets keep little of the CSTR's slanted band of cells
    parser = argparse.ArgumentParser(prog="plantsim")
    add_cli(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["sets", "compute", "--preset", "quick", "--cis.n-cells", "32,32", "--cis.n-inputs",
         "21", "--cis.substeps", "3", "--no-cis.outer", "--fit.n-directions", "4",
         "--fit.regrow-steps", "0", "--no-figure", "--out", str(tmp_path)]
    )  # fmt: skip
    assert args.func(args) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    cis = summary["sets"]["cis"]
    assert cis["stats"]["polytope_fraction_of_inner"] < 0.5
    assert summary["warnings"] == [cis["warning"]]
    assert cis["warning"].startswith("CIS: the certified polytope keeps only")
    assert "below 50%" in cis["warning"] and "--fit.adaptive" in cis["warning"]
    assert f"warning: {cis['warning']}" in capsys.readouterr().out.splitlines()


def test_plants_without_fit_settings_get_the_adaptive_fit() -> None:
    from studies.sets_study import plant_set_settings

    quick = load_preset("quick")
    cstr = plant_set_settings(quick, PlantConfig())["fit"]
    assert cstr == quick.fit and not cstr.adaptive  # the CSTR keeps the preset's 32 directions
    vdv = plant_set_settings(quick, PlantConfig(name="van_de_vusse"))["fit"]
    assert vdv.n_directions == 4 and not vdv.adaptive
    from plantsim.plants import CSTR, register_plant, unregister_plant

    register_plant(dataclasses.replace(CSTR, name="cstr_plain", set_settings={}))
    try:
        plain = plant_set_settings(quick, PlantConfig(name="cstr_plain"))["fit"]
    finally:
        unregister_plant("cstr_plain")
    assert plain == dataclasses.replace(quick.fit, adaptive=True)


def test_the_warning_of_an_adaptive_fit_short_of_its_target() -> None:
    from studies.sets_study import _retention_warning

    assert _retention_warning("cis", {"polytope_fraction_of_inner": 0.8, "fit_note": ""}) == ""
    assert _retention_warning("rcis", {"polytope_fraction_of_inner": 0.8}) == ""
    note = "the certified ... short of fit.min_retention = 90%: ..."
    assert (
        _retention_warning("rcis", {"polytope_fraction_of_inner": 0.8, "fit_note": note})
        == f"RCIS: {note}"
    )
    low = _retention_warning("rcis", {"polytope_fraction_of_inner": 0.018, "fit_note": note})
    assert low == f"RCIS: the certified polytope keeps only 1.8% of the cells (below 50%); {note}"
