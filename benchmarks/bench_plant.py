"""Per-step cost of the CSTR plant paths, each against a baseline measured in the same run.

    python benchmarks/bench_plant.py [--quick] [--rounds R]

Workload: episodes of 200 steps from seeded random (x0, Tc) in X x U. Paths measured (µs per
sampling step, median over interleaved rounds):
- floor: the three bare FMI calls (fmi2SetReal, fmi2DoStep, fmi2GetReal) through ctypes on
  preallocated buffers — what no Python wrapper can beat;
- FMUPlant.step: our fast path (the floor plus numpy in/out and status checks);
- FMPy plain API: FMU2Slave.setReal / doStep / getReal with Python lists;
- simulate_fmu: FMPy's one-call simulation, per output step;
- CasadiModel.step: the controllers' model (CVODES), per call;
- FMUPlantBatch.step (n instances) per instance, against n separate FMUPlant.step calls;
- the FMU generated from the plant definition ``get_plant("cstr")`` (plantsim/fmu_codegen.py:
  CasADi C code + the generic wrapper fmu/generic/plant_fmu.c): its floor and FMUPlant.step
  beside the hand-written FMU's (``$PLANTSIM_CSTR_GENERATED_FMU``, else
  build/fmu/CSTR_generated.fmu, else built into a temporary folder first).

Targets (issue 2): FMUPlant.step <= 2x the floor; simulate_fmu >= 10x slower than FMUPlant.step.
Target (issue 7): the generated FMU's FMUPlant.step <= 1.2x the hand-written one's.
It prints; it asserts nothing (timings on shared machines are noisy: compare the ratios).
"""

from __future__ import annotations

import argparse
import ctypes
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from fmpy import simulate_fmu
from fmpy.fmi2 import fmi2True

from plantsim.cstr import CSTR_SPEC
from plantsim.fmu_batch import FMUPlantBatch
from plantsim.fmu_plant import FMUPlant, cstr_batch, cstr_fmu_path, cstr_plant
from plantsim.model import cstr_model

EPISODE = 200  # steps per episode (paper Sec. 5.2)


def per_step(fn: Callable[[], None], n: int) -> float:
    """Run ``fn()`` (which does ``n`` steps) and return µs per step."""
    t0 = time.perf_counter()
    fn()
    return (time.perf_counter() - t0) / n * 1e6


def generated_cstr_fmu(tmp: str) -> Path:
    """The CSTR FMU generated from its plant definition (built into ``tmp`` if not found)."""
    env = os.environ.get("PLANTSIM_CSTR_GENERATED_FMU")
    root = Path(__file__).resolve().parent.parent
    path = Path(env) if env else root / "build" / "fmu" / "CSTR_generated.fmu"
    if path.is_file():
        return path
    out = Path(tmp) / "CSTR_generated.fmu"
    # fmu/build.py is a script, not a package module: run it as `make fmu` does
    subprocess.run(
        [sys.executable, str(root / "fmu" / "build.py"), "--plant", "cstr", "--out", str(out)],
        check=True,
    )
    return out


def bare_calls(plant: FMUPlant, x0s: np.ndarray, tcs: np.ndarray) -> Callable[[], None]:
    """The floor workload: three bare FMI calls per step through ctypes on ``plant``'s FMU."""
    inst = plant._inst
    comp, sr, ds, gr = inst.c_component, inst.set_real, inst.do_step, inst.get_real
    vr_in, n_in, in_buf = plant._vr_in, plant._n_in, plant._in_buf
    vr_x, n_x, x_buf = plant._vr_x, plant._n_x, plant._x_buf
    in_view = plant._in
    dt = plant.spec.dt
    dt_c, t_c, true_c = ctypes.c_double(dt), ctypes.c_double(0.0), ctypes.c_int(fmi2True)

    def run() -> None:
        for x0, tc in zip(x0s, tcs, strict=True):
            plant.reset(x0)
            in_view[0] = tc
            for i in range(EPISODE):
                sr(comp, vr_in, n_in, in_buf)
                t_c.value = i * dt
                ds(comp, t_c, dt_c, true_c)
                gr(comp, vr_x, n_x, x_buf)

    return run


def fast_steps(plant: FMUPlant, x0s: np.ndarray, tcs: np.ndarray) -> Callable[[], None]:
    """The fast-path workload: FMUPlant.step over the episodes."""

    def run() -> None:
        step = plant.step
        for x0, tc in zip(x0s, tcs, strict=True):
            plant.reset(x0)
            u = [tc]
            for _ in range(EPISODE):
                step(u)

    return run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes (a smoke run)")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (median)")
    args = ap.parse_args(argv)
    n_ep = 10 if args.quick else 100
    rounds = args.rounds or (3 if args.quick else 5)
    # The workload: episodes of 200 steps from seeded random (x0, Tc) in X x U, the same for
    # every path — what RL training asks of the plant (some episodes ignite, most do not).
    rng = np.random.default_rng(0)
    x0s = CSTR_SPEC.X.sample(rng, n_ep)
    tcs = CSTR_SPEC.U.sample(rng, n_ep)[:, 0]
    steps = n_ep * EPISODE

    plant = cstr_plant()
    inst = plant._inst  # the same pre-bound functions the fast path uses
    vr_in, vr_x, dt = plant._vr_in, plant._vr_x, plant.spec.dt
    floor = bare_calls(plant, x0s, tcs)
    fast = fast_steps(plant, x0s, tcs)

    slave = inst.slave
    vrs_in = list(vr_in)
    vrs_x = list(vr_x)
    nominal = plant.disturbance_nominal.tolist()

    def fmpy_plain() -> None:
        for x0, tc in zip(x0s, tcs, strict=True):
            plant.reset(x0)
            for i in range(EPISODE):
                slave.setReal(vrs_in, [tc, *nominal])
                slave.doStep(currentCommunicationPoint=i * dt, communicationStepSize=dt)
                slave.getReal(vrs_x)

    path = str(cstr_fmu_path())

    def sim_fmu() -> None:
        for x0, tc in zip(x0s, tcs, strict=True):
            simulate_fmu(
                path,
                stop_time=EPISODE * dt,
                output_interval=dt,
                start_values={"cA": x0[0], "T": x0[1], "Tc": tc},
            )

    model = cstr_model()
    n_cas = max(2, n_ep // 20)

    def casadi_step() -> None:
        for x0, tc in zip(x0s[:n_cas], tcs[:n_cas], strict=True):
            x, u = x0.copy(), np.array([tc])
            for _ in range(EPISODE):
                x = model.step(x, u)
                if not CSTR_SPEC.X.contains(x, tol=200.0):
                    break

    batch = cstr_batch(n_ep)
    U_b = tcs[:, None]
    singles = [cstr_plant() for _ in range(n_ep)]

    def batch_step() -> None:
        batch.reset(x0s)
        for _ in range(EPISODE):
            batch.step(U_b)

    def singles_step() -> None:
        for p, x0 in zip(singles, x0s, strict=True):
            p.reset(x0)
        for _ in range(EPISODE):
            for p, tc in zip(singles, tcs, strict=True):
                p.step([tc])

    gen_tmp = tempfile.TemporaryDirectory()
    gen_plant = FMUPlant(generated_cstr_fmu(gen_tmp.name), CSTR_SPEC)
    hand_plant = cstr_plant()  # a second hand-written instance, set up like gen_plant
    gen_batch = FMUPlantBatch(gen_plant.path, n_ep, CSTR_SPEC)

    def gen_batch_step() -> None:  # FMI calls from C: mostly the FMU's own doStep cost
        gen_batch.reset(x0s)
        for _ in range(EPISODE):
            gen_batch.step(U_b)

    cases: dict[str, tuple[Callable[[], None], int]] = {
        "floor (3 bare FMI calls)": (floor, steps),
        "FMUPlant.step (fast path)": (fast, steps),
        "FMPy setReal/doStep/getReal": (fmpy_plain, steps),
        "simulate_fmu (per step)": (sim_fmu, steps),
        "CasadiModel.step (CVODES)": (casadi_step, n_cas * EPISODE),
        f"FMUPlantBatch n={n_ep} (per instance)": (batch_step, steps),
        f"{n_ep} x FMUPlant.step (per instance)": (singles_step, steps),
        "floor, hand-written FMU": (bare_calls(hand_plant, x0s, tcs), steps),
        "floor, generated FMU": (bare_calls(gen_plant, x0s, tcs), steps),
        "FMUPlant.step, hand-written FMU": (fast_steps(hand_plant, x0s, tcs), steps),
        "FMUPlant.step, generated FMU": (fast_steps(gen_plant, x0s, tcs), steps),
        f"FMUPlantBatch n={n_ep}, generated FMU": (gen_batch_step, steps),
    }
    samples: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):  # interleave the cases so background load hits all alike
        for name, (fn, k) in cases.items():
            samples[name].append(per_step(fn, k))
    med = {name: statistics.median(v) for name, v in samples.items()}

    print(f"CSTR plant paths, µs per step (median of {rounds} interleaved rounds)")
    width = max(map(len, med))
    for name, v in med.items():
        print(f"  {name:<{width}}  {v:10.2f}")
    fl, fp = med["floor (3 bare FMI calls)"], med["FMUPlant.step (fast path)"]
    print("ratios")
    print(f"  FMUPlant.step / floor             = {fp / fl:6.2f}   (target <= 2)")
    print(f"  FMPy plain API / FMUPlant.step    = {med['FMPy setReal/doStep/getReal'] / fp:6.2f}")
    print(
        f"  simulate_fmu / FMUPlant.step      = {med['simulate_fmu (per step)'] / fp:6.2f}"
        "   (target >= 10)"
    )
    print(f"  CasadiModel.step / FMUPlant.step  = {med['CasadiModel.step (CVODES)'] / fp:6.2f}")
    bt = med[f"FMUPlantBatch n={n_ep} (per instance)"]
    st = med[f"{n_ep} x FMUPlant.step (per instance)"]
    print(f"  {n_ep} singles / batch (per instance)  = {st / bt:6.2f}")
    gf, hf = med["FMUPlant.step, generated FMU"], med["FMUPlant.step, hand-written FMU"]
    gb, hb = med["floor, generated FMU"], med["floor, hand-written FMU"]
    print(f"  generated / hand-written FMUPlant.step = {gf / hf:6.2f}   (target <= 1.2)")
    print(f"  generated / hand-written floor         = {gb / hb:6.2f}")
    gbt = med[f"FMUPlantBatch n={n_ep}, generated FMU"]
    print(f"  generated / hand-written batch step    = {gbt / bt:6.2f}   (mostly doStep itself)")
    gen_tmp.cleanup()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
