"""A plant is one file: its defaults on the definition, built-ins found by module, the routes to a
user's plant, the FMU built on demand, parameter ranges and the FMU check against the plant."""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from controllers.lqr import LQRConfig, default_lqr_config
from plantsim.config import ConfigError
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.errors import FMUMismatchError, PlantError
from plantsim.fmu_build import plant_fmu
from plantsim.invariance import CSTREnclosureModel
from plantsim.plant_config import PlantConfig, resolve_plant
from plantsim.plants import (
    _BUILTIN,
    CSTR,
    VAN_DE_VUSSE,
    PlantDefaults,
    available_plants,
    get_plant,
    unregister_plant,
)
from plantsim.plants.routes import builtin_definitions
from studies.demo import default_initial_states

PLANT_FILE = """
from plantsim.plants import Parameter, PlantDefinition
from plantsim.spec import Box, PlantSpec


def rhs(x, u, w, p, m):
    return [(u[0] + w[0] - p.k * m.sqrt(x[0])) / p.A]


def _defn(name):
    return PlantDefinition(
        name=name,
        spec=PlantSpec(
            name=name, state_names=("h",), state_units=("m",), input_names=("q",),
            input_units=("m3/min",), disturbance_names=("q_in",), disturbance_units=("m3/min",),
            X=Box((0.5,), (2.0,)), U=Box((0.0,), (1.0,)), W=Box((-0.05,), (0.05,)), dt=0.5,
        ),
        parameters=(Parameter("A", 2.0, "m2", low=0.0, low_open=True),
                    Parameter("k", 0.5, "m2.5/min", low=0.0, low_open=True)),
        rhs=rhs,
    )
"""


def test_builtins_are_the_modules_definitions() -> None:
    assert {d.name for d in builtin_definitions()} == set(_BUILTIN) == {"cstr", "van_de_vusse"}
    assert _BUILTIN["cstr"] is CSTR and _BUILTIN["van_de_vusse"] is VAN_DE_VUSSE


def test_the_cstr_defaults_are_todays_numbers() -> None:
    assert default_lqr_config(CSTR_SPEC) == LQRConfig() == default_lqr_config(CSTR)
    assert LQRConfig() == LQRConfig((0.05, 1.0), (5.0,), (("T", 350.0),))
    assert default_initial_states(CSTR_SPEC) == (
        (0.30, 354.0), (0.45, 346.0), (0.65, 351.0), (0.25, 349.0), (0.70, 345.5),
    )  # fmt: skip
    rp = resolve_plant(PlantConfig(parameters={"UA": 40_000.0}))
    model = rp.enclosure_model()
    assert isinstance(model, CSTREnclosureModel)
    assert model.params == CSTRParameters(UA=40_000.0)
    assert rp.fmu_path.name == "CSTR.fmu"  # the hand-written FMU stays the CSTR's


def test_a_plant_without_defaults_gets_generic_ones() -> None:
    cfg = default_lqr_config(VAN_DE_VUSSE)
    spec = VAN_DE_VUSSE.spec
    assert cfg.state_scale == tuple(float(v) for v in 0.1 * spec.X.width)
    assert cfg.operating_point == (("D", 1.75),)
    assert len(default_initial_states(VAN_DE_VUSSE)) == 5
    with pytest.raises(PlantError, match="lqr_state_scale needs 2 values"):
        replace(VAN_DE_VUSSE, defaults=PlantDefaults(lqr_state_scale=(1.0,)))


def test_parameter_ranges() -> None:
    ua = next(p for p in CSTR.parameters if p.name == "UA")
    assert ua.range_text() == "UA > 0"
    assert ua.to_dict()["range"] == "UA > 0"
    with pytest.raises(PlantError, match=r"UA = 0 is outside its physical range UA > 0"):
        CSTR.with_parameters(UA=0.0)
    caf = next(p for p in CSTR.parameters if p.name == "cAf")
    assert caf.range_text() == "cAf >= 0" and caf.range_problem(0.0) == ""
    with pytest.raises(ConfigError, match=r"k1 = -1 is outside its physical range k1 >= 0"):
        resolve_plant(PlantConfig(name="van_de_vusse", parameters={"k1": -1.0}))


def test_file_and_module_routes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    one = tmp_path / "one_tank.py"
    one.write_text(PLANT_FILE + 'TANK = _defn("route_tank")\n')
    two = tmp_path / "two_defs.py"
    two.write_text(PLANT_FILE + 'A = _defn("route_a")\nB = _defn("route_b")\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        defn = get_plant(str(one))
        assert defn.name == "route_tank" and get_plant("route_tank") is defn
        assert get_plant(str(one)) is defn  # loaded once
        with pytest.raises(PlantError, match=r"several plant definitions \(A, B\); pick one"):
            get_plant(str(two))
        assert get_plant(f"{two}:B").name == "route_b"
        assert get_plant("two_defs:A").name == "route_a"  # package.module:NAME
        with pytest.raises(PlantError, match="defines no PlantDefinition named 'C'"):
            get_plant("two_defs:C")
        with pytest.raises(PlantError, match="does not exist"):
            get_plant(str(tmp_path / "missing.py"))
        # a relative file route is stored absolute, so every process loads the same file
        monkeypatch.chdir(tmp_path)
        assert PlantConfig(name="one_tank.py").name == str(one)
        assert PlantConfig(name="one_tank.py").label == "route_tank"
    finally:
        for name in ("route_tank", "route_a", "route_b"):
            if name in available_plants():
                unregister_plant(name)


def test_the_fmu_is_built_when_missing_or_older_than_its_definition(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "ondemand_tank.py"
    src.write_text(PLANT_FILE + 'TANK = _defn("ondemand_tank")\n')
    monkeypatch.setenv("PLANTSIM_FMU_DIR", str(tmp_path / "fmu"))
    try:
        defn = get_plant(str(src))
        path = plant_fmu(defn)
        assert path == tmp_path / "fmu" / "ondemand_tank.fmu" and path.is_file()
        assert "building the FMU of plant 'ondemand_tank'" in capsys.readouterr().err
        built = path.stat().st_mtime_ns
        assert plant_fmu(defn) == path and path.stat().st_mtime_ns == built  # up to date
        assert capsys.readouterr().err == ""
        later = time.time() + 5
        os.utime(src, (later, later))  # the definition was edited after the build
        plant_fmu(defn)
        assert "building the FMU" in capsys.readouterr().err
        rp = resolve_plant(PlantConfig(name=str(src)))
        x = rp.plant([1.0]).step([0.5])
        assert np.allclose(x, [1.0], atol=1e-9)  # q = k sqrt(h) at h = 1: steady
    finally:
        unregister_plant("ondemand_tank")


def _wrong_cstr_rhs(x, u, w, p, m):  # type: ignore[no-untyped-def]
    d_ca, d_t = CSTR.rhs(x, u, w, p, m)
    return d_ca, d_t + 0.01 * (u[0] - x[1])  # a little more cooling than the FMU has


def test_an_fmu_whose_steps_disagree_is_refused() -> None:
    from plantsim.plants import register_plant

    wrong = replace(CSTR, name="cstr_wrong", rhs=_wrong_cstr_rhs, defaults=PlantDefaults())
    register_plant(wrong)
    try:
        fmu = os.environ["PLANTSIM_CSTR_FMU"]
        with pytest.raises(FMUMismatchError, match=r"does not play plant 'cstr_wrong': one step"):
            resolve_plant(PlantConfig(name="cstr_wrong", fmu=fmu))
    finally:
        unregister_plant("cstr_wrong")


def test_another_plants_fmu_is_refused() -> None:
    fmu = os.environ["PLANTSIM_CSTR_FMU"]
    with pytest.raises(FMUMismatchError) as e:
        resolve_plant(PlantConfig(name="van_de_vusse", fmu=fmu))
    assert str(e.value) == (
        f"{fmu} does not play plant 'van_de_vusse': state cB is not an FMU variable; "
        "input D is not an FMU variable"
    )


def test_a_parameter_in_another_unit_is_refused() -> None:
    from plantsim.plants import Parameter, register_plant

    params = tuple(
        Parameter("UA", p.value, "J/(s K)", p.doc) if p.name == "UA" else p for p in CSTR.parameters
    )
    other = replace(CSTR, name="cstr_seconds", parameters=params, defaults=PlantDefaults())
    register_plant(other)
    try:
        fmu = os.environ["PLANTSIM_CSTR_FMU"]
        with pytest.raises(
            FMUMismatchError, match=r"parameter UA \(UA\) is in 'J/\(min.K\)', the plant's in"
        ):
            resolve_plant(PlantConfig(name="cstr_seconds", fmu=fmu, parameters={"UA": 4e4}))
    finally:
        unregister_plant("cstr_seconds")
