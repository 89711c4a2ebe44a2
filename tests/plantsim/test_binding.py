"""Bring your own FMU: a PythonFMU build of the Van de Vusse reactor, bound by a binding JSON.

The PythonFMU FMU (``fmu/pythonfmu/``) has other variable names than the spec, states that are
outputs with ``initial="calculated"`` (set through parameters ``cA0``, ``cB0``), an absolute feed
input and a model description that fails FMPy's validation. Driven through
``resolve_plant(PlantConfig(..., binding=...))`` it must agree with our generated
``van_de_vusse.fmu`` on the same inputs, single and batched, and the quirks must surface as
warnings, the impossible as clear errors.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import re
import sys
import warnings
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from plantsim.binding import (
    BindingError,
    DisturbanceBinding,
    FMUBinding,
    FMUBindingWarning,
    load_binding,
    validation_problems,
)
from plantsim.config import ConfigError
from plantsim.fmu_batch import FMUPlantBatch
from plantsim.fmu_plant import FMUError, FMUPlant
from plantsim.plant_config import PlantConfig, resolve_plant
from plantsim.plants import VAN_DE_VUSSE, get_plant

ROOT = Path(__file__).resolve().parents[2]
BINDING = ROOT / "fmu" / "pythonfmu" / "binding.json"
SPEC = VAN_DE_VUSSE.spec
# measured: 300 random steps from 3 initial states, max |difference| 2.0e-11 mol/L (both FMUs
# integrate with adaptive Dormand-Prince 5(4) at rtol = atol = 1e-10); the bound leaves 50x room
AGREE = 1e-9


def _load(name: str, path: Path) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("byo_fmu")


@pytest.fixture(scope="module")
def py_fmu(fmu_dir: Path) -> Path:
    """The PythonFMU export, built here with ``pythonfmu build`` (about a second)."""
    build = _load("_plantsim_pythonfmu_build", ROOT / "fmu" / "pythonfmu" / "build.py")
    return build.build(fmu_dir / "van_de_vusse_pythonfmu.fmu")


@pytest.fixture(scope="module")
def gen_fmu(fmu_dir: Path) -> Path:
    """Our own generated Van de Vusse FMU (plantsim.fmu_build)."""
    from plantsim.fmu_build import build_plant_fmu

    return build_plant_fmu(get_plant("van_de_vusse"), fmu_dir / "van_de_vusse.fmu")


def _quiet(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FMUBindingWarning)
        return fn(*args, **kwargs)


def _resolved(py_fmu: Path, **kw):
    return resolve_plant(
        PlantConfig(name="van_de_vusse", fmu=str(py_fmu), binding=str(BINDING), **kw)
    )


def _inputs(n_steps: int, seed: int, n: int | None = None):
    rng = np.random.default_rng(seed)
    shape = (n_steps, 1) if n is None else (n_steps, n, 1)
    u = rng.uniform(SPEC.U.lo[0], SPEC.U.hi[0], size=shape)
    w = rng.uniform(SPEC.W.lo[0], SPEC.W.hi[0], size=shape)
    return u, w


# ---- the FMU itself


def test_slave_constants_and_binding_values_equal_the_definition(py_fmu: Path) -> None:
    slave = _load("_plantsim_vdv_slave", ROOT / "fmu" / "pythonfmu" / "van_de_vusse_pythonfmu.py")
    p = VAN_DE_VUSSE.p
    assert (slave.K_AB, slave.K_BC, slave.K_AAD, slave.CA_FEED) == (p.k1, p.k2, p.k3, p.cAf)
    b = FMUBinding.load(BINDING)
    for ours, theirs in b.parameter_names.items():
        assert b.parameters[theirs] == getattr(p, ours)  # exact: full-precision JSON


def test_slave_integrator_is_accurate() -> None:
    """One 0.1-min step of the pure-Python Dormand-Prince against scipy's DOP853 at 1e-13."""
    from scipy.integrate import solve_ivp

    slave = _load("_plantsim_vdv_slave", ROOT / "fmu" / "pythonfmu" / "van_de_vusse_pythonfmu.py")
    p = VAN_DE_VUSSE.p
    worst = 0.0
    for x0, D, cAf in (([3.0, 1.2], 0.5, 9.5), ([6.0, 1.3], 3.0, 10.5), ([4.5, 1.25], 1.3, 10)):

        def f(x, D=D, cAf=cAf):
            return [
                D * (cAf - x[0]) - p.k1 * x[0] - p.k3 * x[0] ** 2,
                -D * x[1] + p.k1 * x[0] - p.k2 * x[1],
            ]

        got = slave.dormand_prince(f, list(x0), 0.1, 1e-10, 1e-10)
        ref = solve_ivp(lambda t, x, f=f: f(x), (0, 0.1), x0, "DOP853", rtol=1e-13, atol=1e-13)
        worst = max(worst, float(np.abs(np.array(got) - ref.y[:, -1]).max()))
    assert worst < 1e-9, worst


def test_pythonfmu_build_has_the_foreign_quirks(py_fmu: Path) -> None:
    problems = validation_problems(py_fmu)
    assert any("InitialUnknowns" in m for m in problems), problems
    from fmpy import read_model_description

    md = {v.name: v for v in read_model_description(str(py_fmu), validate=False).modelVariables}
    assert md["cA"].initial == "calculated" and md["cA"].start is None
    assert "D" not in md and md["cA_feed"].start == "10"  # PythonFMU writes starts as text


# ---- agreement with our own FMU


def test_resolved_pythonfmu_agrees_with_generated_fmu(py_fmu: Path, gen_fmu: Path) -> None:
    theirs = _quiet(_resolved, py_fmu)
    ours = resolve_plant(PlantConfig(name="van_de_vusse", fmu=str(gen_fmu)))
    # the model is the same plant: same parameters, same hash, so the same set files fit
    assert theirs.parameters == ours.parameters
    assert theirs.definition.model_hash() == ours.definition.model_hash()
    assert theirs.disturbance_nominal == [10.0] and ours.disturbance_nominal == [0.0]
    a, b = _quiet(theirs.plant), ours.plant()
    assert a.state.tolist() == b.state.tolist() == [4.5, 1.25]  # cA0, cB0 start values
    worst = 0.0
    for seed, x0 in enumerate(([3.5, 1.22], [5.8, 1.29], [3.0, 1.2])):
        assert a.reset(x0).tolist() == x0
        b.reset(x0)
        u, w = _inputs(100, seed)
        for k in range(len(u)):
            worst = max(worst, float(np.abs(a.step(u[k], w[k]) - b.step(u[k], w[k])).max()))
        # the trajectory went somewhere: agreement is not two plants standing still
        assert np.abs(a.state - np.asarray(x0)).max() > 0.05
    assert worst < AGREE, worst


def test_resolved_pythonfmu_batch_agrees_with_generated_batch(py_fmu: Path, gen_fmu: Path) -> None:
    theirs = _quiet(_resolved, py_fmu)
    ours = resolve_plant(PlantConfig(name="van_de_vusse", fmu=str(gen_fmu)))
    a, b = _quiet(theirs.batch, 4), ours.batch(4)
    assert isinstance(a, FMUPlantBatch) and a._reset_stepper is not a._stepper
    x0 = np.array([[3.2, 1.21], [4.0, 1.24], [5.0, 1.27], [5.9, 1.3]])
    np.testing.assert_array_equal(a.reset(x0), x0)  # C batched reset through cA0, cB0
    b.reset(x0)
    u, w = _inputs(60, 7, n=4)
    worst = 0.0
    for k in range(len(u)):
        if k == 30:  # reset some instances in the middle (repeated index: its last row wins)
            rows = np.array([[3.1, 1.2], [5.5, 1.28], [3.3, 1.22]])
            got = a.reset(rows, index=[2, 0, 2])
            np.testing.assert_array_equal(got, b.reset(rows, index=[2, 0, 2]))
            np.testing.assert_array_equal(a.states[[0, 2]], [[5.5, 1.28], [3.3, 1.22]])
        worst = max(worst, float(np.abs(a.step(u[k], w[k]) - b.step(u[k], w[k])).max()))
    assert worst < AGREE, worst
    np.testing.assert_array_equal(a.t, b.t)


def test_absolute_nominal_and_parameter_override(py_fmu: Path, gen_fmu: Path) -> None:
    """A binding nominal of 10.5 with w = 0 is our FMU with w = +0.5; --param k1=0.9 reaches the
    foreign FMU as k_AB and the model alike."""
    data = json.loads(BINDING.read_text())
    data["disturbances"]["cAf"]["nominal"] = 10.5
    theirs = _quiet(
        resolve_plant,
        PlantConfig(name="van_de_vusse", fmu=str(py_fmu), binding=data, parameters={"k1": 0.9}),
    )
    assert theirs.fmu_overrides == {"k_AB": 0.9}
    assert theirs.parameters["k1"] == 0.9 and theirs.parameters["cAf"] == 10.5
    assert theirs.parameter_sources["cAf"] == "binding nominal (cA_feed)"
    ours = resolve_plant(PlantConfig(name="van_de_vusse", fmu=str(gen_fmu), parameters={"k1": 0.9}))
    a, b = _quiet(theirs.plant, x0=[4.0, 1.25]), ours.plant(x0=[4.0, 1.25])
    assert a.binding_applied["parameters_written"]["k_AB"] == 0.9
    worst = 0.0
    for _ in range(50):
        worst = max(worst, float(np.abs(a.step([1.2]) - b.step([1.2], [0.5])).max()))
    assert worst < AGREE, worst
    assert abs(a.state[0] - ours.plant(x0=[4.0, 1.25]).step([1.2])[0]) > 1e-3  # w mattered


def test_save_restore_is_exact(py_fmu: Path) -> None:
    """PythonFMU 0.7.0 saves the registered variables (built with --handle-state); the slave's
    integrator keeps no other state, so a restored plant repeats its steps bit for bit."""
    plant = _quiet(_resolved(py_fmu).plant, x0=[3.4, 1.23])
    plant.step([2.0])
    snap = plant.save()
    u, w = _inputs(20, 3)
    first = [plant.step(u[k], w[k]) for k in range(20)]
    plant.restore(snap)
    assert plant.t == pytest.approx(0.1)
    again = [plant.step(u[k], w[k]) for k in range(20)]
    np.testing.assert_array_equal(first, again)


def test_provenance_records_the_binding(py_fmu: Path) -> None:
    rp = _quiet(_resolved, py_fmu)
    prov = rp.provenance()
    b = FMUBinding.load(BINDING)
    assert prov["binding"]["source"] == str(BINDING)
    assert prov["binding"]["sha256"] == b.sha256()
    assert prov["binding"]["initial_parameters"] == {"cA": "cA0", "cB": "cB0"}
    assert prov["parameter_sources"]["k2"] == "binding (k_BC)"
    json.dumps(prov)
    plant = _quiet(rp.plant)
    applied = plant.binding_applied
    assert applied["inputs"] == {"D": "dilution_rate"}
    assert applied["disturbances"]["cAf"]["nominal"] == 10.0
    assert any("InitialUnknowns" in m for m in applied["warnings"])
    # without a binding: no binding key (older result files keep comparing equal)
    assert "binding" not in resolve_plant(PlantConfig()).provenance()
    assert resolve_plant(PlantConfig()).plant().binding_applied is None


# ---- warnings and errors


def test_quirks_are_warnings(py_fmu: Path) -> None:
    with pytest.warns(FMUBindingWarning) as record:
        FMUPlant(py_fmu, SPEC, binding=BINDING)
    text = [str(r.message) for r in record]
    assert any("InitialUnknowns" in t and "Expected {cA, cB}" in t for t in text), text
    assert any("initial='calculated'" in t and "'cA0'" in t for t in text), text
    assert any("initial='calculated'" in t and "'cB0'" in t for t in text), text


def test_our_own_fmu_with_a_binding_raises_no_warning(gen_fmu: Path) -> None:
    deviation = {"disturbances": {"cAf": {"variable": "cAf", "mode": "deviation"}}}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        a = FMUPlant(gen_fmu, SPEC, binding=deviation, x0=[4.0, 1.25])
    b = FMUPlant(gen_fmu, SPEC, x0=[4.0, 1.25])
    for _ in range(5):
        np.testing.assert_array_equal(a.step([1.0], [0.3]), b.step([1.0], [0.3]))
    assert a.binding_applied["disturbances"]["cAf"]["mode"] == "deviation"


def test_missing_variable_is_an_error_listing_the_fmu_variables(py_fmu: Path) -> None:
    data = json.loads(BINDING.read_text())
    data["inputs"] = {"D": "dilution"}
    with pytest.raises(FMUError, match=r"no Real variable 'dilution'.*dilution_rate \(input\)"):
        _quiet(FMUPlant, py_fmu, SPEC, binding=data)
    data = json.loads(BINDING.read_text())
    data["parameters"]["k_XY"] = 1.0
    with pytest.raises(FMUError, match=r"'k_XY'.*k_AB \(parameter\)"):
        _quiet(FMUPlant, py_fmu, SPEC, binding=data)


def test_unsettable_state_without_route_is_an_error_saying_how(py_fmu: Path) -> None:
    route = r'"initial_state": "parameters".*its parameters are: cA0, cB0'
    binding = {"inputs": {"D": "dilution_rate"}, "disturbances": {"cAf": "cA_feed"}}
    with pytest.raises(FMUError, match=route):
        _quiet(FMUPlant, py_fmu, SPEC, binding=binding)
    with pytest.raises(FMUError, match=route):
        _quiet(FMUPlantBatch, py_fmu, 2, SPEC, binding=binding)
    with pytest.raises(FMUError, match="initial='exact'.*binding"):
        FMUPlant(py_fmu, SPEC)  # no binding at all


def test_wrong_initial_parameters_are_caught_by_the_read_back(py_fmu: Path) -> None:
    data = json.loads(BINDING.read_text())
    data["initial_parameters"] = {"cA": "cB0", "cB": "cA0"}  # swapped
    with pytest.raises(FMUError, match=r"not the x0.*cB0 = 3\.5 -> cA = 1\.22"):
        _quiet(FMUPlant, py_fmu, SPEC, binding=data, x0=[3.5, 1.22])
    # x0 = (2, 2) reads the same either way round: the swap shows on the next reset (outside
    # X, which this test of the binding does not care about)
    batch = _quiet(FMUPlantBatch, py_fmu, 3, SPEC, binding=data, x0=[2.0, 2.0], allow_outside=True)
    with pytest.raises(FMUError, match="not the x0"):
        batch.reset(np.array([[3.5, 1.22]]), index=[1])
    assert batch._broken.tolist() == [False, True, False]
    with pytest.raises(FMUError, match=r"instances \[1\]"):
        batch.step(np.ones((3, 1)))


def test_binding_is_strict(tmp_path: Path) -> None:
    with pytest.raises(BindingError, match="unknown binding key 'state'.*valid keys: states"):
        FMUBinding.from_dict({"state": {}})
    with pytest.raises(BindingError, match="initial_state 'param'.*'start', 'parameters'"):
        FMUBinding.from_dict({"initial_state": "param"})
    with pytest.raises(BindingError, match="needs initial_parameters"):
        FMUBinding(initial_state="parameters")
    with pytest.raises(BindingError, match="initial_state is 'start'"):
        FMUBinding(initial_parameters={"cA": "cA0"})
    with pytest.raises(BindingError, match="deviation input has no nominal"):
        FMUBinding.from_dict({"disturbances": {"cAf": {"mode": "deviation", "nominal": 1}}})
    with pytest.raises(BindingError, match="mode 'relative' is not one of absolute, deviation"):
        DisturbanceBinding("cAf", "relative")
    with pytest.raises(BindingError, match="unknown key 'nom'.*variable, mode, nominal"):
        FMUBinding.from_dict({"disturbances": {"cAf": {"nom": 1}}})
    with pytest.raises(BindingError, match="parameters.k1 = inf is not finite"):
        FMUBinding(parameters={"k1": float("inf")})
    with pytest.raises(BindingError, match="parameters.k1 must be a number"):
        FMUBinding(parameters={"k1": "1"})
    with pytest.raises(BindingError, match="set the initial state"):
        FMUBinding(
            initial_state="parameters",
            initial_parameters={"cA": "cA0", "cB": "cB0"},
            parameters={"cA0": 1.0},
        )
    with pytest.raises(BindingError, match="'cC', which is not in plant 'van_de_vusse'.*cA, cB"):
        FMUBinding(states={"cC": "x"}).check_spec(SPEC)
    with pytest.raises(BindingError, match="no FMU parameter for state.*cB"):
        FMUBinding(initial_state="parameters", initial_parameters={"cA": "a0"}).check_spec(SPEC)
    with pytest.raises(BindingError, match="input 'D' both to FMU variable 'cA'"):
        FMUBinding(inputs={"D": "cA"}).check_spec(SPEC)
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(BindingError, match="bad.json is not valid JSON"):
        load_binding(bad)
    with pytest.raises(FileNotFoundError, match="missing.json does not exist"):
        load_binding(tmp_path / "missing.json")
    b = FMUBinding.load(BINDING)  # round trip
    assert FMUBinding.from_dict(b.to_dict()) == b and hash(FMUBinding.from_dict(b.to_dict()))


def test_plant_config_binding_field_and_command_line(py_fmu: Path) -> None:
    with pytest.raises(ConfigError, match="plant binding: unknown binding key 'inputz'"):
        PlantConfig(name="van_de_vusse", binding={"inputz": {}})
    with pytest.raises(ConfigError, match="binding JSON path or a mapping"):
        PlantConfig(name="van_de_vusse", binding=3)  # type: ignore[arg-type]
    cfg = PlantConfig(name="van_de_vusse", fmu=str(py_fmu), binding="fmu/pythonfmu/binding.json")
    assert cfg.label.endswith("van_de_vusse_pythonfmu.fmu-binding")
    from plantsim.config import from_dict, to_dict

    assert from_dict(PlantConfig, to_dict(cfg)) == cfg
    inline = from_dict(PlantConfig, {**to_dict(cfg), "binding": json.loads(BINDING.read_text())})
    assert _quiet(resolve_plant, inline).provenance()["binding"]["source"] == "inline"

    from studies.common import add_plant_args, plant_from_args

    ap = argparse.ArgumentParser()
    add_plant_args(ap)
    args = ap.parse_args(
        ["--plant", "van_de_vusse", "--fmu", str(py_fmu), "--binding", str(BINDING)]
    )
    got = plant_from_args(args)
    assert (got.name, got.fmu, got.binding) == ("van_de_vusse", str(py_fmu), str(BINDING))
    assert plant_from_args(ap.parse_args([])).binding == ""


def test_docs_byo_example_runs(py_fmu: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """docs/plants.md's binding example gives what it says (tests/test_readme.py runs it too)."""
    text = (ROOT / "docs" / "plants.md").read_text(encoding="utf-8")
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "binding=" in b]
    assert len(blocks) == 1, "docs/plants.md has one Python example with a binding"
    code = blocks[0].replace('"build/fmu/van_de_vusse_pythonfmu.fmu"', repr(str(py_fmu)))
    assert repr(str(py_fmu)) in code
    scope: dict[str, object] = {"__name__": "readme_byo"}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FMUBindingWarning)
        exec(compile(code, "docs/plants.md", "exec"), scope)
    assert capsys.readouterr().out.strip() == "binding (k_AB) {'D': 'dilution_rate'}"
    assert scope["x"].shape == (2,)  # type: ignore[attr-defined]
