"""Tests of plantsim.plant_config: the plant a command runs on, its parameters and provenance."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from plantsim.config import ConfigError
from plantsim.fmu_build import build_plant_fmu
from plantsim.invariance import CISConfig, FitConfig, SetMismatchError, compute_invariant_set
from plantsim.plant_config import PlantConfig, check_set_for, file_sha256, resolve_plant
from plantsim.plants import get_plant

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def fmus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A CSTR FMU built with UA = 40,000 (a user's "new plant") and our Van de Vusse FMU."""
    d = tmp_path_factory.mktemp("plant_config")
    return {
        "ua40": build_plant_fmu(get_plant("cstr").with_parameters(UA=40_000.0), d / "UA40.fmu"),
        "vdv": build_plant_fmu(get_plant("van_de_vusse"), d / "vdv.fmu"),
    }


def _run(rp, steps: int = 20) -> np.ndarray:  # type: ignore[no-untyped-def]
    plant = rp.plant([0.5, 350.0])
    return np.array([plant.step([300.0]) for _ in range(steps)])


def test_a_foreign_fmus_parameters_are_used_not_overwritten(fmus: dict[str, Path]) -> None:
    nominal = resolve_plant()
    ua40 = resolve_plant(PlantConfig(fmu=str(fmus["ua40"])))
    # the model takes the FMU's start values; nothing is written into the FMU
    assert ua40.parameters["UA"] == 40_000.0 and ua40.fmu_overrides == {}
    assert ua40.parameter_sources["UA"].startswith("fmu start value")
    x_nom, x_40 = _run(nominal), _run(ua40)
    assert np.max(np.abs(x_nom - x_40)) > 0.1  # a different plant gives other states
    # ... and model and plant agree for it
    model = ua40.model()
    x = np.array([0.5, 350.0])
    for k in range(5):
        x = model.step(x, [300.0])
        assert np.allclose(x, x_40[k], rtol=0, atol=1e-5)


def test_override_is_applied_to_fmu_and_model_alike() -> None:
    rp = resolve_plant(PlantConfig(parameters={"UA": 40_000.0, "Tf": 351.0}))
    assert rp.fmu_overrides == {"UA": 40_000.0}  # cAf/Tf are inputs of the hand-written FMU
    assert rp.disturbance_nominal == [1.0, 351.0]
    x_plant = rp.plant([0.5, 350.0]).step([300.0])
    x_model = rp.model().step([0.5, 350.0], [300.0])
    assert np.allclose(x_plant, x_model, rtol=0, atol=1e-6)
    assert not np.allclose(x_plant, resolve_plant().plant([0.5, 350.0]).step([300.0]))


def test_provenance_names_plant_fmu_parameters_and_hash(fmus: dict[str, Path]) -> None:
    rp = resolve_plant(PlantConfig(fmu=str(fmus["ua40"])))
    prov = rp.provenance()
    assert prov["name"] == "cstr" and prov["fmu"] == str(fmus["ua40"])
    assert prov["fmu_sha256"] == file_sha256(fmus["ua40"])
    assert prov["parameters"]["UA"] == 40_000.0
    assert prov["model_hash"] != resolve_plant().provenance()["model_hash"]
    assert prov["set_model"]["params"]["UA"] == 40_000.0


def test_provenance_records_the_library_versions_and_the_c_extensions() -> None:
    import json
    import platform
    from importlib import metadata

    from plantsim import native
    from plantsim.plant_config import LIBRARIES, software_provenance

    sw = resolve_plant().provenance()["software"]
    assert sw == software_provenance() and json.loads(json.dumps(sw)) == sw  # JSON-ready
    versions = sw["versions"]
    assert versions["python"] == platform.python_version()
    for name in ("numpy", "torch", "stable-baselines3", "gymnasium", "fmpy", "casadi", "pyomo",
                 "highspy"):  # fmt: skip
        assert name in LIBRARIES and versions[name] == metadata.version(name)
    assert sw["native"] == native.status()
    assert set(sw["native"]["extensions"]) == set(native.EXTENSIONS)


def test_a_library_that_is_not_installed_is_recorded_as_none(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from importlib import metadata

    from plantsim import plant_config

    real = metadata.version

    def version(name: str) -> str:
        if name == "highspy":
            raise metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(metadata, "version", version)
    versions = plant_config.software_provenance()["versions"]
    assert versions["highspy"] is None and versions["numpy"] == real("numpy")


def test_a_set_for_other_parameters_or_kind_is_refused_with_the_difference_named(
    fmus: dict[str, Path],
) -> None:
    nominal = resolve_plant()
    cfg = CISConfig(n_cells=(24, 24), n_inputs=(11,), substeps=3, outer=False)
    cis = compute_invariant_set(nominal.enclosure_model(), cfg, FitConfig(n_directions=8))
    check_set_for(cis, nominal, robust=False)  # fits
    ua40 = resolve_plant(PlantConfig(fmu=str(fmus["ua40"])))
    with pytest.raises(SetMismatchError, match=r"UA: 50000.0 in the set file, 40000.0"):
        check_set_for(cis, ua40, robust=False)
    with pytest.raises(SetMismatchError, match="it is a CIS, but an RCIS is expected"):
        check_set_for(cis, nominal, robust=True)
    vdv = resolve_plant(PlantConfig(name="van_de_vusse", fmu=str(fmus["vdv"])))
    with pytest.raises(SetMismatchError, match="spec"):
        check_set_for(cis, vdv, robust=False)


def test_second_plant_resolves_with_its_own_fmu(fmus: dict[str, Path]) -> None:
    rp = resolve_plant({"name": "van_de_vusse", "fmu": str(fmus["vdv"])})
    defn = get_plant("van_de_vusse")
    assert rp.spec == defn.spec
    # our generated FMUs keep a nominal parameter "<name>_nominal" beside the deviation input
    assert rp.parameters["cAf"] == defn.p.cAf
    assert rp.disturbance_nominal == [0.0]
    x0, u = defn.spec.X.center, defn.spec.U.center
    assert np.allclose(rp.plant(x0).step(u), rp.model().step(x0, u), rtol=0, atol=1e-6)
    other = resolve_plant(
        PlantConfig(name="van_de_vusse", fmu=str(fmus["vdv"]), parameters={"cAf": 9.0})
    )
    assert other.fmu_overrides == {"cAf_nominal": 9.0}
    assert np.allclose(other.plant(x0).step(u), other.model().step(x0, u), rtol=0, atol=1e-6)
    assert not np.allclose(other.plant(x0).step(u), rp.plant(x0).step(u))


def test_bad_configs_are_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="has no parameter UAx; its parameters are: q, V"):
        resolve_plant(PlantConfig(parameters={"UAx": 1.0}))
    with pytest.raises(ConfigError, match="not finite"):
        PlantConfig(parameters={"UA": float("nan")})
    with pytest.raises(ConfigError, match="is not a number"):
        PlantConfig(parameters={"UA": "big"})  # type: ignore[dict-item]
    missing = tmp_path / "nope.fmu"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        resolve_plant(PlantConfig(fmu=str(missing)))
    with pytest.raises(ValueError, match="van_de_vusse"):  # the registry lists what exists
        resolve_plant(PlantConfig(name="reactor9"))


def test_labels_and_results_roots() -> None:
    assert PlantConfig().is_default and PlantConfig().results_root() == Path("results")
    ua = PlantConfig(parameters={"UA": 40_000.0})
    assert ua.label == "cstr-UA40000"
    assert ua.results_root() == Path("results/plants/cstr-UA40000")
