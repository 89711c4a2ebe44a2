"""FMUs generated from a plant definition (plantsim.fmu_codegen + fmu/generic/plant_fmu.c).

The generated CSTR must behave as the hand-written one (fmu/cstr/cstr.c): same numbers to 1e-9 of
X's widths on the Radau reference rows, both within 1e-6 of Radau, save/restore, parameters from
the FMU's start values, overrides, bad-value rejection and a model description FMPy accepts.
Each generated FMU is built once per session (about a second each).
"""

from __future__ import annotations

import importlib.util
import sys
import zipfile
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from plantsim import fmu_codegen
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.fmu_batch import FMUPlantBatch
from plantsim.fmu_build import build_plant_fmu
from plantsim.fmu_plant import FMUError, FMUPlant, cstr_batch, cstr_plant
from plantsim.plants import get_plant
from plantsim.spec import Box, PlantSpec, SpecError

ROOT = Path(__file__).resolve().parents[2]
SCALE = CSTR_SPEC.X.width  # cA 0..1 mol/L, T 345..355 K


def _load(name: str, path: Path) -> ModuleType:
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


@pytest.fixture(scope="module")
def codegen() -> ModuleType:
    return fmu_codegen


@pytest.fixture(scope="module")
def gen_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("generated_fmu")


@pytest.fixture(scope="module")
def cstr_gen(codegen: ModuleType, gen_dir: Path) -> Path:
    """The CSTR FMU generated from plantsim.plants.get_plant("cstr"), built once."""
    return build_plant_fmu(get_plant("cstr"), gen_dir / "CSTR_generated.fmu")


@pytest.fixture(scope="module")
def vdv_gen(codegen: ModuleType, gen_dir: Path) -> Path:
    return build_plant_fmu(get_plant("van_de_vusse"), gen_dir / "van_de_vusse.fmu")


def test_generated_cstr_equals_hand_written_on_radau_rows(
    cstr_gen: Path, radau_reference: dict
) -> None:
    ref = radau_reference
    n = len(ref["x"])
    assert n >= 2000
    hand = cstr_plant()
    gen = FMUPlant(cstr_gen, CSTR_SPEC)  # parameters: the FMU's start values
    assert gen.disturbance_nominal.tolist() == [0.0, 0.0]  # disturbance inputs are deviations
    x_hand, x_gen = np.empty((n, 2)), np.empty((n, 2))
    for i, (x, u, w) in enumerate(zip(ref["x"], ref["u"], ref["w"], strict=True)):
        hand.reset(x)
        gen.reset(x)
        x_hand[i] = hand.step(u, w)
        x_gen[i] = gen.step(u, w)
    diff = (np.abs(x_gen - x_hand) / SCALE).max()
    assert diff <= 1e-9, f"generated vs hand-written: max scaled difference {diff:.3g}"
    for name, got in (("hand-written", x_hand), ("generated", x_gen)):
        err = (np.abs(got - ref["x_next"]) / SCALE).max()
        assert err <= 1e-6, f"{name} FMU vs Radau: max scaled error {err:.3g}"
    assert ref["x_next"][:, 1].max() > 380.0  # the rows include ignition


def test_generated_batch_episodes_equal_hand_written(cstr_gen: Path) -> None:
    """20 instances x 200 steps with random inputs and disturbances (FMUPlantBatch paths)."""
    rng = np.random.default_rng(3)
    x0 = CSTR_SPEC.X.sample(rng, 20)
    hand, gen = cstr_batch(20), FMUPlantBatch(cstr_gen, 20, CSTR_SPEC)
    hand.reset(x0)
    gen.reset(x0)
    worst = 0.0
    for _ in range(200):
        u, w = CSTR_SPEC.U.sample(rng, 20), CSTR_SPEC.W.sample(rng, 20)
        worst = max(worst, float((np.abs(gen.step(u, w) - hand.step(u, w)) / SCALE).max()))
    assert worst <= 1e-9, f"max scaled difference {worst:.3g}"


def test_save_restore(cstr_gen: Path) -> None:
    plant = FMUPlant(cstr_gen, CSTR_SPEC, x0=[0.5, 350.0])
    for _ in range(5):
        plant.step([300.0])
    snap = plant.save()
    ahead = [plant.step([310.0], [0.05, 1.0]) for _ in range(10)]
    assert not np.array_equal(ahead[-1], snap.state)
    plant.restore(snap)
    assert plant.state.tolist() == snap.state.tolist()
    assert plant.t == pytest.approx(0.5)
    again = [plant.step([310.0], [0.05, 1.0]) for _ in range(10)]
    assert all(np.array_equal(a, b) for a, b in zip(ahead, again, strict=True))


def test_serialized_state_round_trip_and_foreign_state_refused(cstr_gen: Path) -> None:
    """fmi2SerializeFMUstate / DeSerialize through FMPy; a state of another FMU is refused."""
    plant = FMUPlant(cstr_gen, CSTR_SPEC, x0=[0.5, 350.0])
    plant.step([300.0])
    slave = plant._inst.slave
    blob = slave.serializeFMUstate(slave.getFMUstate())
    after_one = plant.step([300.0])
    slave.setFMUstate(slave.deSerializeFMUstate(blob))
    vr = [0, 1]
    assert slave.getReal(vr) != after_one.tolist()
    hand = cstr_plant()
    hand_slave = hand._inst.slave
    foreign = hand_slave.serializeFMUstate(hand_slave.getFMUstate())
    with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
        slave.deSerializeFMUstate(foreign)
    assert "not a serialized cstr state" in plant._inst._last_message()


def test_parameter_override_changes_the_trajectory(cstr_gen: Path) -> None:
    x0, u = [0.5, 350.0], [300.0]
    base = FMUPlant(cstr_gen, CSTR_SPEC, x0=x0)
    weak = FMUPlant(cstr_gen, CSTR_SPEC, parameters={"UA": 40000.0}, x0=x0)
    hand = cstr_plant(CSTRParameters(UA=40000.0), x0=x0)
    xb = np.array([base.step(u) for _ in range(20)])
    xw = np.array([weak.step(u) for _ in range(20)])
    xh = np.array([hand.step(u) for _ in range(20)])
    assert np.abs(xw - xb)[:, 1].max() > 0.1  # less cooling: a visibly different T
    assert (np.abs(xw - xh) / SCALE).max() <= 1e-9  # and the hand-written FMU agrees
    weak.reset(x0)  # the override is applied at every reset
    assert np.array_equal(weak.step(u), xw[0])


def test_nominal_feed_parameters_are_exposed_under_their_own_name(cstr_gen: Path) -> None:
    """cAf/Tf are both parameters (nominal) and disturbance inputs (deviation): the parameters
    become cAf_nominal/Tf_nominal, and a deviation w equals the same change of the nominal."""
    x0 = [0.5, 350.0]
    shifted = FMUPlant(cstr_gen, CSTR_SPEC, parameters={"Tf_nominal": 351.0}, x0=x0)
    nominal = FMUPlant(cstr_gen, CSTR_SPEC, x0=x0)
    a = shifted.step([300.0])
    b = nominal.step([300.0], [0.0, 1.0])
    assert (np.abs(a - b) / SCALE).max() <= 1e-12
    assert not np.allclose(a, FMUPlant(cstr_gen, CSTR_SPEC, x0=x0).step([300.0]), atol=1e-9)


def test_model_description_contract(cstr_gen: Path) -> None:
    md = read_model_description(str(cstr_gen))
    by_name = {v.name: v for v in md.modelVariables}
    for name in CSTR_SPEC.state_names:
        assert (by_name[name].causality, by_name[name].initial) == ("output", "exact")
    assert by_name["Tc"].causality == "input"
    tc = by_name["Tc"]
    assert (float(tc.min), float(tc.max)) == CSTR_SPEC.U.low + CSTR_SPEC.U.high
    for name in CSTR_SPEC.disturbance_names:
        assert by_name[name].causality == "input" and float(by_name[name].start) == 0.0
    for prm in get_plant("cstr").parameters:
        v = by_name.get(prm.name + "_nominal") or by_name[prm.name]
        assert v.causality == "parameter" and v.variability == "fixed"
        assert float(v.start) == prm.value and v.unit == prm.unit
    assert {"rtol", "atol", "max_steps"} <= set(by_name)
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert float(md.defaultExperiment.stepSize) == CSTR_SPEC.dt


def test_fmpy_validate_finds_no_problem(cstr_gen: Path, vdv_gen: Path) -> None:
    assert validate_fmu(str(cstr_gen)) == []
    assert validate_fmu(str(vdv_gen)) == []


def test_archive_is_byte_reproducible_and_ships_its_sources(
    codegen: ModuleType, cstr_gen: Path, tmp_path: Path
) -> None:
    again = build_plant_fmu(get_plant("cstr"), tmp_path / "again.fmu")
    assert again.read_bytes() == cstr_gen.read_bytes()
    with zipfile.ZipFile(cstr_gen) as zf:
        names = zf.namelist()
        assert names == sorted(names)
        assert all(i.date_time == (1980, 1, 1, 0, 0, 0) for i in zf.infolist())
    expected = {"plant_fmu.c", "plant_rhs.c", "plant_rhs.h", "plant_model.h", "dopri54.h"}
    assert {n.removeprefix("sources/") for n in names if n.startswith("sources/")} == expected


def test_guid_follows_the_model_hash(codegen: ModuleType) -> None:
    cstr = get_plant("cstr")
    a = codegen.generate(cstr)
    b = codegen.generate(cstr.with_parameters(UA=40000.0))
    assert a.guid != b.guid
    assert a.guid == codegen.guid_from_hash(cstr.model_hash())
    assert b'start="40000.0"' in b.model_description
    assert a.sources["plant_rhs.c"] == b.sources["plant_rhs.c"]  # p is an input, not a constant


def test_bad_values_are_rejected_with_the_variable_named(cstr_gen: Path) -> None:
    # the FMU's own checks (past the plant's refusal of inputs outside U)
    plant = FMUPlant(cstr_gen, CSTR_SPEC, x0=[0.5, 350.0], allow_outside=True)
    with pytest.raises(FMUError, match=r"Tc = 320 is outside its declared range \[285, 315\]"):
        plant.step([320.0])
    plant.reset([0.5, 350.0])
    with pytest.raises(SpecError, match="cAf = nan is not finite"):  # refused before the FMU
        plant.step([300.0], [np.nan, 0.0])
    vr_ua = plant._lib.variables["UA"].vr
    with pytest.raises(Exception, match="fmi2SetReal"):  # the FMU itself refuses it
        plant._inst.slave.setReal([vr_ua], [np.inf])
    assert "UA = inf is not finite" in plant._inst._last_message()
    with pytest.raises(FMUError, match="has no Real variable 'cAf_nom'"):
        FMUPlant(cstr_gen, CSTR_SPEC, parameters={"cAf_nom": 1.0})


def test_van_de_vusse_fmu_matches_its_casadi_model(vdv_gen: Path) -> None:
    """A second plant through the same wrapper: 1 input, 1 disturbance, 4 parameters."""
    vdv = get_plant("van_de_vusse")
    spec = vdv.spec
    rng = np.random.default_rng(7)
    x, u, w = spec.X.sample(rng, 50), spec.U.sample(rng, 50), spec.W.sample(rng, 50)
    batch = FMUPlantBatch(vdv_gen, 50, spec)
    batch.reset(x)
    got = batch.step(u, w)
    want = vdv.casadi_model().step_batch(x, u, w)
    err = (np.abs(got - want) / spec.X.width).max()
    assert err <= 1e-6, f"max scaled difference to CVODES {err:.3g}"
    assert np.abs(got - x).max() > 1e-3  # it moved


def test_fmpy_rebuilds_the_shipped_sources(cstr_gen: Path, tmp_path: Path) -> None:
    """FMPy's own (cmake) build makes a working binary from sources/ and the SourceFiles list."""
    from fmpy import extract, simulate_fmu
    from fmpy.build import build_platform_binary

    unzipped = Path(extract(str(cstr_gen), str(tmp_path / "src")))
    for lib in (unzipped / "binaries").rglob("*.so"):
        lib.unlink()
    build_platform_binary(str(unzipped))
    res = simulate_fmu(
        str(unzipped),
        stop_time=0.3,
        output_interval=0.1,
        start_values={"cA": 0.6, "T": 349.0, "Tc": 305.0},
    )
    plant = FMUPlant(cstr_gen, CSTR_SPEC, x0=[0.6, 349.0])
    ours = np.array([plant.step([305.0]) for _ in range(3)])
    np.testing.assert_allclose(np.stack([res["cA"][1:], res["T"][1:]], 1), ours, rtol=1e-9)


class _Defn:
    """A minimal definition (the attributes codegen reads) for the error cases."""

    def __init__(self, spec: PlantSpec, params: list[tuple[str, float]], f: Any = None) -> None:
        self.name = spec.name
        self.spec = spec
        self.parameters = tuple(
            SimpleNamespace(name=n, value=v, unit="1", doc=n) for n, v in params
        )
        self._f = f

    def casadi_function(self) -> Any:
        import casadi as ca

        if self._f is not None:
            return self._f
        x, u = ca.SX.sym("x", self.spec.n_x), ca.SX.sym("u", self.spec.n_u)
        w, p = ca.SX.sym("w", self.spec.n_w), ca.SX.sym("p", len(self.parameters))
        return ca.Function("rhs", [x, u, w, p], [-x + u[0]])

    def model_hash(self) -> str:
        return "0"


def _spec(**kw: Any) -> PlantSpec:
    base = dict(
        name="toy",
        state_names=("x1",),
        state_units=("1",),
        input_names=("u1",),
        input_units=("1",),
        disturbance_names=("d1",),
        disturbance_units=("1",),
        X=Box((0.0,), (1.0,)),
        U=Box((0.0,), (1.0,)),
        W=Box((-0.1,), (0.1,)),
        dt=0.1,
    )
    base.update(kw)
    return PlantSpec(**base)


def test_codegen_errors_name_the_problem(codegen: ModuleType) -> None:
    import casadi as ca

    err = codegen.CodegenError
    codegen.generate(_Defn(_spec(), [("k", 1.0)]))  # the baseline is fine
    with pytest.raises(err, match="'rtol' is reserved"):
        codegen.generate(_Defn(_spec(state_names=("rtol",)), []))
    with pytest.raises(err, match="state name 'x 1' is not allowed"):
        codegen.generate(_Defn(_spec(state_names=("x 1",)), []))
    with pytest.raises(err, match="two FMU variables would be named 'x1'"):
        codegen.generate(_Defn(_spec(input_names=("x1",)), []))
    with pytest.raises(err, match="parameter k = nan is not finite"):
        codegen.generate(_Defn(_spec(), [("k", float("nan"))]))
    a, b, c, d = (ca.SX.sym(n, 2) for n in "abcd")
    bad = ca.Function("rhs", [a, b, c, d], [a])
    with pytest.raises(err, match=r"sizes \(x, u, w, p\) -> xdot are \[2, 2, 2, 2\] -> 2"):
        codegen.generate(_Defn(_spec(), [], bad))
    with pytest.raises(err, match="not a C identifier"):
        codegen.generate(_Defn(_spec(), []), model_identifier="1abc")


def test_three_states_and_no_parameters(codegen: ModuleType, tmp_path: Path) -> None:
    """The wrapper is not tied to two states or to having parameters."""
    from plantsim.plants.base import PlantDefinition

    spec = _spec(
        state_names=("x1", "x2", "x3"),
        state_units=("1",) * 3,
        X=Box((0.0,) * 3, (1.0,) * 3),
    )
    toy = PlantDefinition(
        name="toy3",
        spec=spec,
        parameters=(),
        rhs=lambda x, u, w, p, m: (-x[0] + u[0] + w[0], x[0] - x[1], m.sin(x[1]) - x[2]),
    )
    path = build_plant_fmu(toy, tmp_path / "toy3.fmu")
    assert validate_fmu(str(path)) == []
    plant = FMUPlant(path, spec, x0=[0.2, 0.3, 0.4])
    got = plant.step([0.5], [0.05])
    want = toy.casadi_model().step([0.2, 0.3, 0.4], [0.5], [0.05])
    assert np.abs(got - want).max() <= 1e-9
    assert np.abs(got - [0.2, 0.3, 0.4]).max() > 1e-3
