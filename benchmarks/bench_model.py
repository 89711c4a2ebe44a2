"""Per-step cost of the CasADi model and the Radau reference, against a numpy RK4 baseline.

Prints microseconds per step and the ratio to a baseline measured in the same run: plain numpy RK4
with 10 substeps over ``dt`` on :func:`plantsim.cstr.cstr_rhs`, one point per call. All methods step
the same points, drawn uniformly from ``X x U x W``; the cost of the adaptive integrators depends on
the point (ignition cases take more steps), so each timing is a mean over those points, and the
median over repeats is reported. For context it also prints each method's worst error against
``radau_step`` on the same points (RK4 is cheap but not accurate enough near ignition).

Usage::

    python benchmarks/bench_model.py [--quick] [--seed 0]

Nothing is asserted about time.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from plantsim.cstr import CSTR_SPEC, cstr_rhs
from plantsim.model import cstr_model
from plantsim.reference import radau_step, sample_xuw

Array = NDArray[np.float64]


def rk4_step(x: Array, u: Array, w: Array, dt: float = CSTR_SPEC.dt, substeps: int = 10) -> Array:
    """The baseline: classical RK4 with ``substeps`` equal substeps over ``dt`` (min)."""
    h = dt / substeps
    for _ in range(substeps):
        k1 = cstr_rhs(x, u, w)
        k2 = cstr_rhs(x + 0.5 * h * k1, u, w)
        k3 = cstr_rhs(x + 0.5 * h * k2, u, w)
        k4 = cstr_rhs(x + h * k3, u, w)
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x


def time_per_point(
    fn: Callable[[], object], n_points: int, repeats: int
) -> tuple[float, list[float]]:
    """Median over ``repeats`` of (wall time of ``fn()``) / ``n_points``, in µs; and all repeats."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) / n_points * 1e6)
    return statistics.median(times), times


def main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer points and repeats")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sampled points")
    args = ap.parse_args(argv)
    n_points, repeats, n_batch = (10, 3, 1000) if args.quick else (50, 5, 1000)

    rng = np.random.default_rng(args.seed)
    X, U, W = sample_xuw(rng, n_points)
    Xb, Ub, Wb = sample_xuw(rng, n_batch)
    model = cstr_model()
    pts = list(zip(X, U, W, strict=True))

    # warm up (map construction, first calls) outside the timings
    model.step(X[0], U[0], W[0])
    model.step_batch(Xb, Ub, Wb)

    results: dict[str, float] = {}
    results["numpy RK4, 10 substeps (baseline)"], _ = time_per_point(
        lambda: [rk4_step(x, u, w) for x, u, w in pts], n_points, repeats
    )
    results["CasadiModel.step"], _ = time_per_point(
        lambda: [model.step(x, u, w) for x, u, w in pts], n_points, repeats
    )
    results["CasadiModel.step_function (raw call)"], _ = time_per_point(
        lambda: [model.step_function(x, u, w) for x, u, w in pts], n_points, repeats
    )
    results[f"CasadiModel.step_batch, n={n_batch}, per point"], _ = time_per_point(
        lambda: model.step_batch(Xb, Ub, Wb), n_batch, max(1, repeats // 2)
    )
    results["CasadiModel.jacobians (Ad, Bd, Ed)"], _ = time_per_point(
        lambda: [model.jacobians(x, u, w) for x, u, w in pts], n_points, repeats
    )
    results["radau_step (rtol 1e-12)"], _ = time_per_point(
        lambda: [radau_step(x, u, w) for x, u, w in pts], n_points, max(1, repeats // 2)
    )

    ref = np.array([radau_step(x, u, w) for x, u, w in pts])
    err_rk4 = np.abs(np.array([rk4_step(x, u, w) for x, u, w in pts]) - ref).max(axis=0)
    err_model = np.abs(model.step_batch(X, U, W) - ref).max(axis=0)

    base = results["numpy RK4, 10 substeps (baseline)"]
    print(f"points: {n_points} uniform over X x U x W (seed {args.seed}), {repeats} repeats")
    print(f"{'method':<44} {'µs/step':>10} {'x baseline':>11}")
    for name, us in results.items():
        print(f"{name:<44} {us:>10.1f} {us / base:>11.2f}")
    ratio = results["CasadiModel.step"] / base
    print(f"ratio CasadiModel.step / numpy RK4 (baseline) = {ratio:.2f}")
    print("max |error| vs radau_step on these points:")
    print(f"  numpy RK4:   cA {err_rk4[0]:.2e} mol/L, T {err_rk4[1]:.2e} K")
    print(f"  CasadiModel: cA {err_model[0]:.2e} mol/L, T {err_model[1]:.2e} K")


if __name__ == "__main__":
    main()
