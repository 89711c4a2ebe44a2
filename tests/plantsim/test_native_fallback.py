"""Without the C extensions (``PLANTSIM_NATIVE_DISABLE=all``) the toolkit imports and computes
the same numbers: the FMU plants' states bit for bit, the robust checks' decisions (margins to
1e-9), and it says once which extension it misses (plantsim/native.py).

The same scenario runs in two fresh interpreters, one with the extensions and one with all of
them hidden; the test compares what they wrote. The extensions' own pure paths are thereby tested
against the C code they replace, on the CSTR FMU the session built (``PLANTSIM_CSTR_FMU``).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from plantsim import native

ROOT = Path(__file__).resolve().parents[2]
NOTE = "plantsim: the C extension "

# Run as a script: ``python -c SCENARIO OUT`` writes OUT.npz (arrays) and OUT.json (strings).
SCENARIO = textwrap.dedent(
    '''
    import json, sys
    import numpy as np

    import controllers, plantsim, studies, studies.cli  # (a) the packages import
    from controllers.safety import (
        AffinePrediction, ClosedFormCheck, FMULinearizer, SoundCheck,
    )
    from plantsim import native
    from plantsim.cstr import CSTR_SPEC
    from plantsim.fmi import STEPPER
    from plantsim.fmu_plant import FMUError, cstr_batch, cstr_plant
    from plantsim.sets import Polytope
    from plantsim.spec import Box
    from fmpy.fmi2 import fmi2Integer, fmi2Real, fmi2ValueReference

    out = sys.argv[1]
    arrays, strings = {}, {"errors": [], "status": native.status()["extensions"]}
    rng = np.random.default_rng(20250)
    U, W = CSTR_SPEC.U.sample(rng, 300), CSTR_SPEC.W.sample(rng, 300)

    def error(f, *args):
        try:
            f(*args)
        except FMUError as e:
            strings["errors"].append(str(e))
        else:
            raise AssertionError(f"{f} did not fail")

    def starve(owner, inst, x):
        """Re-initialize a just reset instance by hand at x with max_steps = 2 (an Integer
        parameter): an igniting step then fails in fmi2DoStep."""
        inst.call("fmi2Reset")
        inst.call("fmi2SetInteger", (fmi2ValueReference * 1)(0), 1, (fmi2Integer * 1)(2))
        inst.call("fmi2SetReal", owner._vr_x, owner._n_x, (fmi2Real * 2)(*x))
        inst.call("fmi2SetupExperiment", 0, 0.0, 0.0, 0, 0.0)
        inst.call("fmi2EnterInitializationMode")
        inst.call("fmi2ExitInitializationMode")

    # (b) one plant: steps with and without w, save / reset / restore, a refused input, a failed
    # integration (fmi2DoStep), each followed by what the plant does next
    plant = cstr_plant(x0=[0.5, 350.0], allow_outside=True)  # refusals left to the FMU
    xs, ts = [], []
    for k in range(300):
        if k == 100:
            snap = plant.save()
        if k == 150:
            plant.reset([0.6, 352.0])
        if k == 200:
            plant.restore(snap)
        if k == 220:
            error(plant.step, [400.0])  # fmi2SetReal refuses: no reset needed
        if k == 261:  # then a step without w
            plant.reset([0.9, 354.9])
            starve(plant, plant._inst, [0.9, 354.9])
            error(plant.step, [315.0], [0.05, 1.0])
            error(plant.step, [300.0])  # undefined until reset or restore
            plant.restore(snap)  # then w = 0 again, as after any step with w
        xs.append(plant.step(U[k], W[k] if k % 3 else None))
        ts.append(plant.t)
    arrays["plant"], arrays["plant_t"] = np.array(xs), np.array(ts)

    # (b) a batch: partial resets, a refused input, a refused state, a failed integration
    n = 5
    batch = cstr_batch(n, allow_outside=True)
    X0 = np.column_stack([np.linspace(0.3, 0.7, n), np.linspace(347.0, 353.0, n)])
    batch.reset(X0)
    xs, ts = [], []
    for k in range(300):
        u = np.clip(U[k] + np.arange(n)[:, None] - 2.0, 285.0, 315.0)  # a different u each
        if k == 60:
            batch.reset(X0[[4, 0]], index=[1, 3])
        if k == 120:
            bad = u.copy()
            bad[2, 0] = 400.0
            error(batch.step, bad)
            xs.append(batch.states)  # the others stepped
            batch.reset(X0[[2]], index=[2])
        if k == 180:
            error(batch.reset, np.array([[0.55, 350.0], [-0.5, 350.0], [0.4, 351.0]]), [0, 4, 1])
            xs.append(batch.states)  # 0 reset, 4 needs a reset, 1 untouched
            error(batch.step, u)
            batch.reset(X0[[4]], index=[4])
        if k == 240:
            batch.reset(np.array([[0.9, 354.9]]), index=[3])
            starve(batch, batch._insts[3], [0.9, 354.9])
            u[3, 0] = 315.0
            error(batch.step, u)
            xs.append(batch.states)
            batch.reset(X0[[3]], index=[3])
        xs.append(batch.step(u, np.tile(W[k], (n, 1)) if k % 2 else None))
        ts.append(batch.t)
    arrays["batch"], arrays["batch_t"] = np.array(xs), np.array(ts)

    # the stepper's own argument guards (C, or its Python transcription)
    far, x = np.array([7], dtype=np.int64), np.array([[0.5, 350.0]])
    guards = []
    for args in ((batch._stepper, far.ctypes.data, 1, x.ctypes.data),
                 (batch._stepper, far.ctypes.data, -1, x.ctypes.data),
                 (plant._make_stepper([plant._inst], plant._in_buf, plant._x_buf, plant._clock),
                  far.ctypes.data, 1, x.ctypes.data)):
        try:
            STEPPER.reset_some(*args)
        except (IndexError, ValueError, RuntimeError) as e:
            guards.append(f"{type(e).__name__}: {e}")
    strings["guards"] = guards

    # (d) the robust checks: a polytope with a slanted facet, states in it, in X and far out
    box = Box((0.2, 347.0), (0.8, 353.0))
    P = Polytope.from_box(box)
    region = Polytope(np.vstack([P.A, [[1.0, 0.1]]]), np.append(P.b, 35.65))
    k = 12
    X = np.vstack([region.sample(rng, k), CSTR_SPEC.X.sample(rng, k),
                   np.column_stack([rng.uniform(-0.5, 1.5, k), rng.uniform(300.0, 480.0, k)])])
    Uc = CSTR_SPEC.U.sample(rng, len(X))
    sound = SoundCheck(region)
    strings["sound_backend"] = sound.backend
    rows = [sound.check(X[i], Uc[i]) for i in range(len(X))]  # one row at a time, as numpy's
    arrays["sound_margin"] = np.array([r.margin[0] for r in rows])
    arrays["sound_safe"] = np.array([r.safe[0] for r in rows])
    arrays["sound_w"] = np.array([r.w_worst[0] for r in rows])
    arrays["sound_nan"] = np.array([np.isnan(r.x_pred[0]) for r in rows])
    closed = ClosedFormCheck(FMULinearizer(cstr_plant()), region)
    strings["closed_c"] = closed._c is not None
    Xc = np.clip(X, CSTR_SPEC.X.lo, CSTR_SPEC.X.hi)
    pred = closed.linearizer.linearize(Xc, Uc)
    arrays["x_nom"], arrays["S"] = pred.x_nom, pred.S
    v = closed.worst_case(pred)
    one = [closed.worst_case(AffinePrediction(pred.x_nom[i:i + 1], pred.S[i:i + 1]))
           for i in range(0, len(X), 5)]
    arrays["closed_margin"], arrays["closed_safe"] = v.margin, v.safe
    arrays["closed_w"], arrays["closed_x_pred"] = v.w_worst, v.x_pred
    arrays["closed_one_margin"] = np.array([o.margin[0] for o in one])
    arrays["closed_one_w"] = np.array([o.w_worst[0] for o in one])

    np.savez(out + ".npz", **arrays)
    with open(out + ".json", "w") as f:
        json.dump(strings, f)
    '''
)


def _run(tmp: Path, label: str, disable: str | None) -> tuple[subprocess.Popen, Path]:
    env = dict(os.environ)
    env.pop(native.DISABLE_ENV, None)
    if disable is not None:
        env[native.DISABLE_ENV] = disable
    out = tmp / label
    proc = subprocess.Popen(
        [sys.executable, "-c", SCENARIO, str(out)],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, out


def _results(proc: subprocess.Popen, out: Path) -> tuple[dict, dict, list[str]]:
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr
    with np.load(str(out) + ".npz") as data:
        arrays = {k: data[k] for k in data.files}
    strings = json.loads(Path(str(out) + ".json").read_text())
    return arrays, strings, [line for line in stderr.splitlines() if line.startswith(NOTE)]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[dict, dict, list[str]]]:
    """The scenario with the extensions ("c") and with all of them hidden ("pure"), in parallel."""
    if native.optional("plantsim._fmi_fast") is None or (
        native.optional("controllers._robust_fast") is None
    ):
        pytest.skip("the C extensions are not built (or hidden): nothing to compare against")
    tmp = tmp_path_factory.mktemp("native")
    started = {"c": _run(tmp, "c", None), "pure": _run(tmp, "pure", "all")}
    return {label: _results(*p) for label, p in started.items()}


def test_without_the_extensions_the_package_imports_and_says_so_once(runs) -> None:
    _, strings, notes = runs["pure"]
    assert set(strings["status"].values()) == {"missing"}
    # one line per missing extension that was needed, however many plants and checks were built
    fmi = [line for line in notes if "plantsim._fmi_fast" in line]
    assert len(fmi) == 1 and "hidden by PLANTSIM_NATIVE_DISABLE" in fmi[0]
    assert native.EXTENSIONS["plantsim._fmi_fast"] in fmi[0]
    assert len([line for line in notes if "controllers._robust_fast" in line]) == 1
    assert strings["sound_backend"] == "numpy" and strings["closed_c"] is False
    _, strings_c, notes_c = runs["c"]
    assert notes_c == [] and strings_c["sound_backend"] == "c" and strings_c["closed_c"] is True


@pytest.mark.parametrize("key", ["plant", "plant_t", "batch", "batch_t", "x_nom", "S"])
def test_the_pure_fmu_path_steps_to_the_same_bits(runs, key: str) -> None:
    c, pure = runs["c"][0][key], runs["pure"][0][key]
    assert c.shape == pure.shape and c.dtype == pure.dtype
    assert c.tobytes() == pure.tobytes()  # bit for bit (== would let -0.0 pass for 0.0)


def test_the_pure_fmu_path_fails_as_the_c_path(runs) -> None:
    c, pure = runs["c"][1], runs["pure"][1]
    assert pure["errors"] == c["errors"] and len(c["errors"]) == 7
    assert c["errors"][1].startswith("fmi2DoStep returned Error") and "max_steps" in c["errors"][1]
    assert c["errors"][3].startswith("instance 2: fmi2SetReal returned Error")
    assert c["errors"][6].startswith("instance 3: fmi2DoStep returned Error")
    assert "max_steps" in c["errors"][6]
    assert (
        pure["guards"]
        == c["guards"]
        == [
            "IndexError: reset_some(): instance index 7 out of range",
            "ValueError: reset_some(): k < 0 or null index / x0",
            "RuntimeError: reset_some(): call bind_reset first",
        ]
    )


def test_the_robust_checks_decide_the_same_in_numpy(runs) -> None:
    c, pure = runs["c"][0], runs["pure"][0]
    for check in ("sound", "closed"):
        np.testing.assert_array_equal(pure[f"{check}_safe"], c[f"{check}_safe"])
        np.testing.assert_array_equal(pure[f"{check}_w"], c[f"{check}_w"])
        finite = np.isfinite(c[f"{check}_margin"])
        np.testing.assert_array_equal(np.isfinite(pure[f"{check}_margin"]), finite)
        np.testing.assert_allclose(pure[f"{check}_margin"], c[f"{check}_margin"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(pure["sound_nan"], c["sound_nan"])
    np.testing.assert_allclose(pure["closed_x_pred"], c["closed_x_pred"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(pure["closed_one_margin"], c["closed_one_margin"], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(pure["closed_one_w"], c["closed_one_w"])
    # both kinds of decision and rejected enclosures were exercised
    assert 0 < c["sound_safe"].sum() < len(c["sound_safe"]) and np.isinf(c["sound_margin"]).any()
    assert 0 < c["closed_safe"].sum() < len(c["closed_safe"])


def test_optional_refuses_an_unknown_extension_naming_the_valid_ones() -> None:
    with pytest.raises(KeyError) as e:
        native.optional("plantsim._fmi_fastest")
    assert "plantsim._fmi_fastest" in str(e.value)
    for name in native.EXTENSIONS:
        assert name in str(e.value)


def test_disable_names_extensions_one_by_one_or_all(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(native.DISABLE_ENV, " plantsim._fmi_fast ,controllers._mlp_fast")
    assert native._disabled("plantsim._fmi_fast") and native._disabled("controllers._mlp_fast")
    assert not native._disabled("controllers._robust_fast")
    monkeypatch.setenv(native.DISABLE_ENV, "all")
    assert all(native._disabled(name) for name in native.EXTENSIONS)
    monkeypatch.delenv(native.DISABLE_ENV)
    assert not any(native._disabled(name) for name in native.EXTENSIONS)
