"""FMUPlant / FMUPlantBatch on the real CSTR FMU: accuracy, state handling, batches, bad input."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fmpy import simulate_fmu

from plantsim import native
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.fmu_batch import FMUPlantBatch
from plantsim.fmu_plant import (
    FMUError,
    FMUPlant,
    cstr_batch,
    cstr_fmu_path,
    cstr_parameters,
    cstr_plant,
)
from plantsim.plant import BOUND_TOL, BatchPlant, OutsideBoxError, Plant
from plantsim.spec import SpecError

SCALE = np.array([1.0, 10.0])  # state ranges of X: cA 0..1 mol/L, T 345..355 K


def test_protocols() -> None:
    assert isinstance(cstr_plant(), Plant)
    assert isinstance(cstr_batch(2), BatchPlant)


def test_one_step_matches_radau_reference_everywhere(radau_reference: dict) -> None:
    """Issue target: within 1e-6 of Radau (rtol 1e-12), relative to each state's range."""
    ref = radau_reference
    assert len(ref["x"]) >= 2000
    batch = cstr_batch(len(ref["x"]))
    batch.reset(ref["x"])
    got = batch.step(ref["u"], ref["w"])
    err = np.abs(got - ref["x_next"]) / SCALE
    assert err.max() <= 1e-6, f"max scaled error {err.max():.3g} at row {err.max(1).argmax()}"
    # The file contains ignition: one step from inside X to far above 355 K.
    assert ref["x_next"][:, 1].max() > 380.0


def test_single_plant_equals_batch_bitwise(radau_reference: dict) -> None:
    ref = radau_reference
    rows = slice(0, 50)
    batch = cstr_batch(50)
    batch.reset(ref["x"][rows])
    b = batch.step(ref["u"][rows], ref["w"][rows])
    plant = cstr_plant()
    for i, (x, u, w) in enumerate(zip(ref["x"][rows], ref["u"][rows], ref["w"][rows], strict=True)):
        plant.reset(x)
        assert np.array_equal(plant.step(u, w), b[i])


def test_same_input_same_bits_whatever_the_history() -> None:
    plant = cstr_plant()
    plant.reset([0.5, 350.0])
    first = plant.step([305.0])
    plant.reset([0.9, 346.0])
    for _ in range(7):
        plant.step([290.0])
    plant.reset([0.5, 350.0])
    assert np.array_equal(plant.step([305.0]), first)


def test_reset_sets_state_and_clock() -> None:
    plant = cstr_plant()
    plant.reset([0.7, 348.0])
    for _ in range(3):
        plant.step([300.0])
    assert plant.t == pytest.approx(0.3)
    x = plant.reset([0.25, 352.5])
    assert x.tolist() == [0.25, 352.5] == plant.state.tolist()
    assert plant.t == 0.0


def test_save_restore_round_trips_exactly() -> None:
    plant = cstr_plant(x0=[0.6, 349.0])
    plant.step([301.0])
    snap = plant.save()
    t_saved, x_saved = plant.t, plant.state
    path_a = [plant.step([u]) for u in (290.0, 310.0, 315.0)]
    plant.restore(snap)
    assert plant.t == t_saved and np.array_equal(plant.state, x_saved)
    path_b = [plant.step([u]) for u in (290.0, 310.0, 315.0)]
    assert all(np.array_equal(a, b) for a, b in zip(path_a, path_b, strict=True))
    # A snapshot survives many restores, and another plant's snapshot is refused.
    plant.restore(snap)
    plant.restore(snap)
    with pytest.raises(ValueError, match="same plant"):
        cstr_plant().restore(snap)


def test_instances_are_independent() -> None:
    a, b = cstr_plant(x0=[0.5, 350.0]), cstr_plant(x0=[0.5, 350.0])
    alone = cstr_plant(x0=[0.5, 350.0])
    solo = [alone.step([300.0]) for _ in range(5)]
    inter = []
    for _ in range(5):
        b.step([315.0])  # interleaved work on another instance must not leak into a
        inter.append(a.step([300.0]))
    assert all(np.array_equal(p, q) for p, q in zip(solo, inter, strict=True))
    assert not np.array_equal(a.state, b.state)


def test_batch_partial_reset_and_shapes() -> None:
    batch = cstr_batch(3)
    batch.reset(np.array([[0.5, 350.0], [0.6, 349.0], [0.4, 351.0]]))
    batch.step(np.full((3, 1), 300.0))
    keep = batch.states[[0, 2]]
    batch.reset(np.array([[0.9, 346.0]]), index=[1])
    s = batch.states
    assert s[1].tolist() == [0.9, 346.0]
    assert np.array_equal(s[[0, 2]], keep)
    assert batch.t.tolist() == pytest.approx([0.1, 0.0, 0.1])
    with pytest.raises(SpecError, match=r"shape \(2, 2\)"):
        batch.reset(np.zeros((3, 2)), index=[0, 1])


def _histories(n: int) -> tuple[np.ndarray, np.ndarray]:
    """States in X and inputs in U (igniting ones included) for ``n`` instances."""
    rng = np.random.default_rng(7)
    x = np.column_stack([rng.uniform(0.05, 0.95, n), rng.uniform(345.5, 354.5, n)])
    u = rng.uniform(285.0, 315.0, (n, 1))
    return x, u


@pytest.mark.parametrize("params", [CSTRParameters(), CSTRParameters(UA=1.0e5), None])
def test_batch_reset_equals_resetting_each_instance(params: CSTRParameters | None) -> None:
    """The C reset of many instances gives what FMUPlant.reset (ctypes, one instance) gives."""
    n = 6
    # the histories leave X: these plants are made for states outside it
    if params is None:  # no parameters at all: the FMU's own defaults, nothing re-applied
        batch = FMUPlantBatch(cstr_fmu_path(), n, CSTR_SPEC, allow_outside=True)
        single = FMUPlant(cstr_fmu_path(), CSTR_SPEC, allow_outside=True)
    else:
        batch = cstr_batch(n, params, allow_outside=True)
        single = cstr_plant(params, allow_outside=True)
    x, u = _histories(n)
    batch.reset(x)
    for _ in range(3):  # some history, which a reset must wipe out
        batch.step(u)
    idx = [4, 1, 5, 1]  # any order; a repeated index ends with its last row
    rows = _histories(8)[0][:4]
    got = batch.reset(rows, index=idx)
    assert np.array_equal(got, rows[[0, 3, 2, 3]][[0, 1, 2, 1]])
    start = batch.states
    assert np.array_equal(start[[4, 1, 5]], rows[[0, 3, 2]])
    assert batch.t.tolist() == pytest.approx([0.3, 0.0, 0.3, 0.3, 0.0, 0.0])
    steps = [batch.step(u) for _ in range(4)]
    for i in (4, 1, 5):
        single.reset(start[i])
        for k in range(4):
            assert np.array_equal(single.step(u[i]), steps[k][i]), (i, k)  # bit for bit
    # a full reset (index None) is the same path
    batch.reset(start)
    assert np.array_equal(batch.step(u), steps[0])


def test_batch_reset_rejects_bad_states_as_resetting_one_by_one() -> None:
    batch = cstr_batch(4)
    batch.reset(np.array([[0.5, 350.0], [0.6, 349.0], [0.4, 351.0], [0.7, 348.0]]))
    batch.step(np.full((4, 1), 300.0))
    before = batch.states
    # a non-finite row: the rows before it are reset, it and the rest are not touched
    with pytest.raises(SpecError, match="state T = nan is not finite") as e:
        batch.reset(np.array([[0.55, 350.0], [0.5, float("nan")], [0.6, 349.0]]), index=[0, 1, 2])
    with pytest.raises(SpecError) as want:
        cstr_plant().reset([0.5, float("nan")])
    assert str(e.value) == str(want.value)
    assert batch.states[0].tolist() == [0.55, 350.0]
    assert np.array_equal(batch.states[1:], before[1:])
    assert batch.t.tolist() == pytest.approx([0.0, 0.1, 0.1, 0.1])
    batch.step(np.full((4, 1), 300.0))  # nothing was left broken
    before = batch.states
    # a state outside X: refused before any instance is reset, naming the instance
    bad = np.array([[0.65, 348.0], [-0.5, 350.0], [0.6, 349.0]])
    with pytest.raises(OutsideBoxError, match=r"instance 1: state cA = -0.5 \(index 0\)"):
        batch.reset(bad, index=[3, 1, 2])
    assert np.array_equal(batch.states, before)
    # allowed outside, a state the FMU rejects: the same FMUError; that instance must be reset
    with pytest.raises(FMUError) as e:
        batch.reset(bad, index=[3, 1, 2], allow_outside=True)
    with pytest.raises(FMUError) as want:
        cstr_plant().reset([-0.5, 350.0], allow_outside=True)
    assert str(e.value) == str(want.value)
    assert "cA = -0.5 is outside its declared range" in str(e.value)
    assert batch.states[3].tolist() == [0.65, 348.0]
    assert np.array_equal(batch.states[[0, 2]], before[[0, 2]])
    assert batch.t.tolist() == pytest.approx([0.1, 0.2, 0.2, 0.0])
    with pytest.raises(FMUError, match=r"instances \[1\] are undefined after an FMU error"):
        batch.step(np.full((4, 1), 300.0))
    batch.reset(np.array([[0.5, 350.0]]), index=[1])
    assert np.isfinite(batch.step(np.full((4, 1), 300.0))).all()
    with pytest.raises(IndexError, match=r"out of range 0..3: \[4\]"):
        batch.reset(np.array([[0.5, 350.0]]), index=[4])
    with pytest.raises(SpecError, match=r"shape \(1, 2\) for 1 instances, got \(2,\)"):
        batch.reset(np.array([0.5, 350.0]), index=[0])
    assert batch.reset(np.zeros((0, 2)), index=[]).shape == (0, 2)


@pytest.mark.skipif(
    native.optional("plantsim._fmi_fast") is None,
    reason="plantsim._fmi_fast is not built (or hidden by PLANTSIM_NATIVE_DISABLE)",
)
def test_c_reset_guards_its_arguments() -> None:
    from plantsim import _fmi_fast

    batch = cstr_batch(2)
    x = np.array([[0.5, 350.0]])
    far = np.array([7], dtype=np.int64)
    with pytest.raises(IndexError, match="instance index 7 out of range"):
        _fmi_fast.reset_some(batch._stepper, far.ctypes.data, 1, x.ctypes.data)
    with pytest.raises(TypeError, match="takes 4 arguments"):
        _fmi_fast.reset_some(batch._stepper)
    with pytest.raises(ValueError, match="k < 0"):
        _fmi_fast.reset_some(batch._stepper, far.ctypes.data, -1, x.ctypes.data)
    plant = cstr_plant()  # a stepper of FMUPlant's kind: no reset bound to it
    unbound = plant._make_stepper([plant._inst], plant._in_buf, plant._x_buf, plant._clock)
    with pytest.raises(RuntimeError, match="bind_reset first"):
        _fmi_fast.reset_some(unbound, far.ctypes.data, 1, x.ctypes.data)


def test_disturbance_acts_on_feed_inputs() -> None:
    plant = cstr_plant(x0=[0.5, 350.0])
    nominal = plant.step([300.0])
    plant.reset([0.5, 350.0])
    hot = plant.step([300.0], [0.0, 2.0])
    assert hot[1] > nominal[1]
    # w is not sticky: the next step without w is nominal again.
    plant.reset([0.5, 350.0])
    plant.step([300.0], [0.1, 2.0])
    after = plant.step([300.0])
    plant.reset([0.5, 350.0])
    plant.step([300.0], [0.1, 2.0])
    plant.restore(plant.save())
    assert np.array_equal(plant.step([300.0]), after)


def test_parameters_reach_the_fmu() -> None:
    cold = cstr_plant(CSTRParameters(UA=1.0e5), x0=[0.5, 350.0])
    base = cstr_plant(x0=[0.5, 350.0])
    # Twice the heat transfer with a cold jacket cools faster.
    assert cold.step([290.0])[1] < base.step([290.0])[1]
    # and survive a reset (fmi2Reset restores defaults; the plant re-applies them)
    cold.reset([0.5, 350.0])
    base.reset([0.5, 350.0])
    assert cold.step([290.0])[1] < base.step([290.0])[1]


def test_simulate_fmu_agrees_with_fast_path() -> None:
    res = simulate_fmu(
        str(cstr_fmu_path()),
        stop_time=0.5,
        output_interval=0.1,
        start_values={"cA": 0.6, "T": 349.0, "Tc": 305.0},
    )
    plant = cstr_plant(x0=[0.6, 349.0])
    ours = np.array([plant.step([305.0]) for _ in range(5)])
    theirs = np.stack([res["cA"][1:], res["T"][1:]], axis=1)
    np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-12)


@pytest.mark.parametrize(
    ("u", "error", "message"),
    [
        ([float("nan")], SpecError, "input Tc = nan is not finite"),
        ([float("inf")], SpecError, "input Tc = inf is not finite"),
        (["hot"], SpecError, r"input must be numbers for \('Tc',\), got \['hot'\]"),
        ([[300.0]], SpecError, r"step needs u of shape \(1,\).*u and w must be vectors"),
        ([400.0], OutsideBoxError, r"input Tc = 400.0 \(index 0\) is above its upper bound 315.0"),
    ],
)
def test_bad_input_is_refused_before_the_fmu(u: list[Any], error: type, message: str) -> None:
    plant = cstr_plant(x0=[0.5, 350.0])
    with pytest.raises(error, match=message):
        plant.step(u)
    assert np.isfinite(plant.step([300.0])).all()  # nothing was broken


def test_input_outside_u_when_allowed_reaches_the_fmu_which_refuses_it() -> None:
    plant = cstr_plant(x0=[0.5, 350.0])
    with pytest.raises(FMUError, match=r"Tc = 400 is outside its declared range \[285, 315\]"):
        plant.step([400.0], allow_outside=True)
    plant.reset([0.5, 350.0])
    assert np.isfinite(plant.step([300.0])).all()


def test_bad_disturbance_and_state() -> None:
    plant = cstr_plant()
    with pytest.raises(SpecError, match="disturbance cAf = nan is not finite"):
        plant.step([300.0], [float("nan"), 0.0])
    with pytest.raises(SpecError, match="state T = nan is not finite"):
        plant.reset([0.5, float("nan")])
    with pytest.raises(SpecError, match=r"state must be numbers for \('cA', 'T'\), got \['a', 1\]"):
        plant.reset(["a", 1])
    with pytest.raises(OutsideBoxError, match=r"state cA = -0.5 \(index 0\) is below its lower"):
        plant.reset([-0.5, 350.0])
    assert np.isfinite(plant.step([300.0])).all()  # a refused reset changes nothing
    with pytest.raises(FMUError, match=r"cA = -0.5 is outside"):
        plant.reset([-0.5, 350.0], allow_outside=True)
    with pytest.raises(FMUError, match="call reset"):
        plant.step([300.0])
    with pytest.raises(SpecError, match=r"shape \(2,\)"):
        plant.reset([0.5, 350.0, 1.0])


def test_batch_error_names_the_instance() -> None:
    batch = cstr_batch(3)
    u = np.array([[300.0], [float("nan")], [300.0]])
    with pytest.raises(SpecError, match=r"instance 1: input Tc = nan is not finite"):
        batch.step(u)  # refused before any instance steps
    assert batch.t.tolist() == pytest.approx([0.0, 0.0, 0.0])
    u = np.array([[300.0], [400.0], [300.0]])
    with pytest.raises(OutsideBoxError, match=r"instance 1: input Tc = 400.0 \(index 0\)"):
        batch.step(u)
    with pytest.raises(FMUError, match=r"instance 1: .*Tc = 400 is outside its declared range"):
        batch.step(u, allow_outside=True)
    # the other instances went on stepping; the failing one waits for its reset
    assert batch.t.tolist() == pytest.approx([0.1, 0.0, 0.1])
    with pytest.raises(FMUError, match=r"instances \[1\]"):
        batch.step(np.full((3, 1), 300.0))
    batch.reset(np.array([[0.5, 350.0]]), index=[1])
    batch.step(np.full((3, 1), 300.0))
    assert batch.t.tolist() == pytest.approx([0.2, 0.1, 0.2])


def test_error_messages_reach_their_plant_with_other_fmus_loaded() -> None:
    # FMPy's logger proxy holds one logger per process: a plant made later, or freed, must not
    # take the messages of an earlier one (or leave it a dangling logger)
    first = cstr_batch(2, allow_outside=True)  # outside values reach the FMU, which refuses
    later = cstr_plant()
    with pytest.raises(FMUError, match=r"instance 1: .*Tc = 400 is outside its declared range"):
        first.step(np.array([[300.0], [400.0]]))
    with pytest.raises(FMUError, match=r"cA = -0.5 is outside its declared range"):
        first.reset(np.array([[-0.5, 350.0]]), index=[0])
    del later
    import gc

    gc.collect()
    with pytest.raises(FMUError, match=r"T = 0.5 is outside its declared range"):
        cstr_plant(allow_outside=True).reset([0.5, 0.5])
    with pytest.raises(FMUError, match=r"cA = 200 is outside its declared range"):
        first.reset(np.array([[200.0, 350.0]]), index=[1])


def test_missing_and_corrupt_fmu(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        FMUPlant(tmp_path / "nope.fmu", CSTR_SPEC)
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"this is not a zip archive")
    with pytest.raises(FMUError, match="not a valid FMU"):
        FMUPlant(bad, CSTR_SPEC)
    truncated = tmp_path / "truncated.fmu"
    truncated.write_bytes(cstr_fmu_path().read_bytes()[:2000])
    with pytest.raises(FMUError, match="not a valid FMU"):
        FMUPlant(truncated, CSTR_SPEC)


def test_missing_default_fmu_says_how_to_build(monkeypatch: pytest.MonkeyPatch, tmp_path: Path):
    monkeypatch.setenv("PLANTSIM_CSTR_FMU", str(tmp_path / "missing.fmu"))
    with pytest.raises(FileNotFoundError, match="make fmu"):
        cstr_fmu_path()


def test_wrong_variable_names_list_the_real_ones() -> None:
    spec = dataclasses.replace(CSTR_SPEC, state_names=("cA", "Temp"))
    with pytest.raises(FMUError, match=r"no Real variable 'Temp'.*T \(output\)"):
        FMUPlant(cstr_fmu_path(), spec)
    spec = dataclasses.replace(CSTR_SPEC, input_names=("q",))
    with pytest.raises(FMUError, match="causality 'parameter'.*must have causality input"):
        FMUPlant(cstr_fmu_path(), spec)
    with pytest.raises(FMUError, match="no Real variable 'UAx'"):
        FMUPlant(cstr_fmu_path(), CSTR_SPEC, parameters={"UAx": 1.0})
    with pytest.raises(ValueError, match="positive number of instances"):
        FMUPlantBatch(cstr_fmu_path(), 0, CSTR_SPEC)


def test_bad_parameter_rejected_by_the_fmu() -> None:
    params = cstr_parameters(CSTRParameters())
    params["V"] = -1.0
    with pytest.raises(FMUError, match=r"V = -1 is outside"):
        FMUPlant(cstr_fmu_path(), CSTR_SPEC, parameters=params)


def test_setting_a_state_after_initialization_is_refused_by_the_fmu() -> None:
    """The FMI rule that shapes reset(): states are settable only before initialization."""
    plant = cstr_plant()
    inst = plant._inst
    with pytest.raises(FMUError, match="before initialization"):
        inst.call("fmi2SetReal", plant._vr_x, plant._n_x, plant._x_buf)


def test_too_few_integrator_steps_is_an_error_not_garbage() -> None:
    from fmpy.fmi2 import fmi2Integer, fmi2Real, fmi2ValueReference

    plant = cstr_plant()
    inst = plant._inst
    inst.call("fmi2Reset")
    inst.call("fmi2SetInteger", (fmi2ValueReference * 1)(0), 1, (fmi2Integer * 1)(2))
    # an igniting start (cA 0.9, T 354.9, Tc 315) needs far more than two steps
    vrs = (fmi2ValueReference * 3)(0, 1, 2)
    inst.call("fmi2SetReal", vrs, 3, (fmi2Real * 3)(0.9, 354.9, 315.0))
    inst.call("fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
    inst.call("fmi2EnterInitializationMode")
    inst.call("fmi2ExitInitializationMode")
    with pytest.raises(FMUError, match="max_steps reached"):
        inst.call("fmi2DoStep", 0.0, 0.1, 1)


def test_fmu_equals_casadi_model_and_shares_its_steady_state(radau_reference: dict) -> None:
    """Plant and model agree: the FMU, the CasADi one-step map and Radau are one system."""
    from plantsim.model import cstr_model

    model = cstr_model()
    ref = radau_reference
    rows = slice(0, 300)
    batch = cstr_batch(300)
    batch.reset(ref["x"][rows])
    fmu = batch.step(ref["u"][rows], ref["w"][rows])
    cas = model.step_batch(ref["x"][rows], ref["u"][rows], ref["w"][rows])
    assert (np.abs(fmu - cas) / SCALE).max() <= 2e-6
    # The paper's economic steady state (Sec. 6.4): the model's root is a fixed point of the FMU.
    x_s, u_s = model.steady_state({"T": 354.98})
    assert x_s[0] == pytest.approx(0.4132, abs=1e-4) and u_s[0] == pytest.approx(298.68, abs=0.01)
    plant = cstr_plant(x0=x_s)
    np.testing.assert_allclose(plant.step(u_s), x_s, atol=1e-8)


def test_any_mapping_of_the_fmu_variables_works() -> None:
    """The CSTR is one configuration: here the same FMU with only T_f as disturbance input."""
    from plantsim.spec import Box

    spec = dataclasses.replace(
        CSTR_SPEC, disturbance_names=("Tf",), disturbance_units=("K",), W=Box((-2.0,), (2.0,))
    )
    plant = FMUPlant(cstr_fmu_path(), spec, x0=[0.5, 350.0])
    assert plant.disturbance_nominal.tolist() == [350.0]  # the FMU's start value
    hot = plant.step([300.0], [2.0])
    ref = cstr_plant(x0=[0.5, 350.0]).step([300.0], [0.0, 2.0])
    assert np.array_equal(hot, ref)


def test_a_failed_step_on_the_fast_path_is_reported_and_needs_reset() -> None:
    from fmpy.fmi2 import fmi2Integer, fmi2ValueReference

    plant = cstr_plant(x0=[0.9, 354.9])
    inst = plant._inst
    inst.call("fmi2Reset")  # re-initialize by hand with max_steps = 2 (an Integer parameter)
    inst.call("fmi2SetInteger", (fmi2ValueReference * 1)(0), 1, (fmi2Integer * 1)(2))
    inst.call("fmi2SetReal", plant._vr_x, plant._n_x, plant._x_buf)
    inst.call("fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
    inst.call("fmi2EnterInitializationMode")
    inst.call("fmi2ExitInitializationMode")
    with pytest.raises(FMUError, match="fmi2DoStep returned Error.*max_steps reached"):
        plant.step([315.0])
    with pytest.raises(FMUError, match="call reset"):
        plant.step([315.0])
    plant.reset([0.5, 350.0])  # reset restores the defaults, max_steps included
    assert np.isfinite(plant.step([315.0])).all()


def test_fast_and_full_step_paths_agree() -> None:
    fast = cstr_plant(x0=[0.6, 351.0])
    full = cstr_plant(x0=[0.6, 351.0])
    for u, w in (([300.0], None), ([310.0], [0.05, -1.0]), ([290.0], None)):
        assert np.array_equal(fast.step(u, w), FMUPlant.step(full, u, w))
    assert fast.t == full.t


def test_serialized_fmu_state_round_trips() -> None:
    """fmi2SerializeFMUstate / fmi2DeSerializeFMUstate through FMPy's own bindings."""
    plant = cstr_plant(x0=[0.7, 347.0])
    plant.step([305.0])
    slave = plant._inst.slave
    blob = slave.serializeFMUstate(slave.getFMUstate())
    after = plant.step([310.0])
    state = slave.deSerializeFMUstate(blob)
    slave.setFMUstate(state)
    plant._clock[0] = 1  # the plant's own clock is not part of the FMU state
    assert np.array_equal(plant.step([310.0]), after)
    from fmpy.fmi1 import FMICallException

    with pytest.raises(FMICallException, match="fmi2DeSerializeFMUstate"):
        slave.deSerializeFMUstate(bytes(blob[:-3]))  # a truncated blob is refused


def test_outside_values_are_refused_unless_allowed_by_the_plant_or_the_call() -> None:
    plant = cstr_plant(x0=[0.5, 350.0])
    with pytest.raises(
        OutsideBoxError, match=r"state T = 356.0 \(index 1\) is above its upper bound 355.0 in X"
    ):
        plant.reset([0.5, 356.0])
    with pytest.raises(
        OutsideBoxError,
        match=r"disturbance Tf = -2.5 \(index 1\) is below its lower bound -2.0 in W",
    ):
        plant.step([300.0], [0.0, -2.5])
    assert plant.t == 0.0  # nothing stepped
    assert plant.reset([0.5, 356.0], allow_outside=True).tolist() == [0.5, 356.0]
    outside = plant.step([300.0], [0.0, -2.5], allow_outside=True)
    plant.allow_outside = True  # the plant's own setting: the same numbers
    plant.reset([0.5, 356.0])
    assert np.array_equal(plant.step([300.0], [0.0, -2.5]), outside)
    with pytest.raises(OutsideBoxError):  # a call can be strict on a lenient plant
        plant.step([300.0], [0.0, -2.5], allow_outside=False)
    with pytest.raises(SpecError, match="allow_outside must be True or False, got 'yes'"):
        plant.allow_outside = "yes"  # type: ignore[assignment]
    lenient = cstr_batch(2, allow_outside=True)
    x0 = np.array([[0.5, 350.0], [1.2, 340.0]])
    assert np.array_equal(lenient.reset(x0), x0)
    strict = cstr_batch(2)
    with pytest.raises(OutsideBoxError, match=r"instance 1: state cA = 1.2 \(index 0\)"):
        strict.reset(x0)
    assert np.array_equal(strict.reset(x0, allow_outside=True), x0)
    w = np.array([[0.0, 0.0], [0.0, 3.0]])
    with pytest.raises(OutsideBoxError, match=r"instance 1: disturbance Tf = 3.0 \(index 1\)"):
        strict.step(np.full((2, 1), 300.0), w)
    assert np.array_equal(
        strict.step(np.full((2, 1), 300.0), w, allow_outside=True),
        lenient.step(np.full((2, 1), 300.0), w),
    )
    with pytest.raises(
        SpecError, match=r"input must have shape \(2, 1\) for \('Tc',\) for 2 instances"
    ):
        strict.step(np.full((3, 1), 300.0))
    with pytest.raises(SpecError, match=r"input must be numbers"):
        strict.step([["hot"], ["cold"]])


def test_values_on_a_bound_up_to_rounding_are_inside() -> None:
    X, U, W = CSTR_SPEC.X, CSTR_SPEC.U, CSTR_SPEC.W
    eps = 0.1 * BOUND_TOL
    plant = cstr_plant()
    on_x = [X.high[0] * (1 + eps), X.low[1] - eps * X.width[1]]
    assert plant.reset(on_x).tolist() == on_x  # the state is taken as given
    just_above = U.high[0] + eps * U.width[0]
    ref = cstr_plant(x0=on_x, allow_outside=True)
    # an input a rounding error above U goes to the FMU on U's bound (its declared range is exact)
    assert np.array_equal(plant.step([just_above], [W.high[0] + 1e-12, W.low[1]]),
                          ref.step([U.high[0]], [W.high[0] + 1e-12, W.low[1]]))  # fmt: skip
    batch = cstr_batch(2)
    batch.reset(np.array([on_x, on_x]))
    assert np.isfinite(batch.step(np.full((2, 1), U.low[0] - eps * U.width[0]))).all()
    with pytest.raises(OutsideBoxError):
        plant.step([U.high[0] + 10 * BOUND_TOL * U.width[0]])
