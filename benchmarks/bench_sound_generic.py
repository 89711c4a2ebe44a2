"""Cost of the sound check for any plant: generated C against the numpy reference, in one run.

    python benchmarks/bench_sound_generic.py [--quick] [--cases N]

Workload: N seeded (x, u) uniform in X x U of each plant, the region ``X`` itself as a polytope,
the default enclosure settings (``CISConfig()``), and the widening the studies use (Van de Vusse
``"failed"``, the CSTR ``"all"``). Plants: the Van de Vusse reactor and the CSTR's *definition*
(``get_plant("cstr").sensitivity_model()``, derived interval bounds; not the hand-written CSTR
model), both as :class:`controllers.safety.SoundCheck` with ``backend="numpy"`` (the baseline)
and ``backend="generated"`` (:mod:`controllers.sound_codegen`); for reference the hand-written
CSTR C code (``_robust_fast``) on the CSTR's own model.

Measured, per check one row at a time as the supervisor asks (``check(x (n_x,), u (n_u,))``,
input checks and the verdict included; median and p95 over the rows, the paths interleaved row
by row so background load hits them alike): the time per check of each path, the ratio numpy /
generated, the largest margin difference between the two (all rows), the compile time of the
generated code, and the target line "generated <= 100 µs: met/MISSED" (the worst plant's
median). It prints the machine's load average (the 2-core machine is shared: expect ~2x noise on
absolute numbers); it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

import numpy as np

from controllers import sound_codegen as sg
from controllers.safety import CSTRSensitivityModel, SoundCheck
from plantsim import native
from plantsim.invariance import CISConfig
from plantsim.plants import get_plant
from plantsim.sets import Polytope

TARGET_US = 100.0
PLANTS = (("van_de_vusse", "failed"), ("cstr", "all"))


def _p95(v: list[float]) -> float:
    return float(np.percentile(v, 95))


def _time_rows(checks: dict[str, Any], X: np.ndarray, U: np.ndarray, slow: dict[str, int]) -> Any:
    """Per-row seconds of each check, interleaved; a check in ``slow`` runs on its first rows."""
    times: dict[str, list[float]] = {k: [] for k in checks}
    margins: dict[str, list[float]] = {k: [] for k in checks}
    for i in range(len(X)):
        x, u = X[i], U[i]
        for name, check in checks.items():
            if i >= slow.get(name, len(X)):
                continue
            t0 = time.perf_counter()
            v = check.check(x, u)
            times[name].append(time.perf_counter() - t0)
            margins[name].append(float(v.margin[0]))
    return times, margins


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="300 cases, numpy on 20 (a smoke run)")
    ap.add_argument("--cases", type=int, default=None, help="rows (default 5,000; quick 300)")
    args = ap.parse_args(argv)
    n = args.cases or (300 if args.quick else 5_000)
    if n < 1:
        ap.error(f"--cases must be >= 1, got {n}")
    n_slow = min(n, 20 if args.quick else 300)  # rows for the numpy reference (~7 ms each)
    load0 = os.getloadavg()
    print(
        f"sound check, one row at a time: {n} cases per plant ((x, u) uniform in X x U), numpy "
        f"on the first {n_slow}; load average {load0[0]:.1f} on {os.cpu_count()} cores"
    )
    cfg = CISConfig()
    rng = np.random.default_rng(2024)
    row = "{:<44} {:>12} {:>12}"
    print(row.format("path", "median (µs)", "p95 (µs)"))
    worst_gen = 0.0
    ratios = []
    for name, widen in PLANTS:
        model = get_plant(name).sensitivity_model()
        spec = model.spec
        R = Polytope.from_box(spec.X)
        t0 = time.perf_counter()
        sg.compiled(model)
        t_compile = time.perf_counter() - t0
        checks: dict[str, Any] = {
            "generated": SoundCheck(R, model, config=cfg, widen=widen, backend="generated"),
            "numpy": SoundCheck(R, model, config=cfg, widen=widen, backend="numpy"),
        }
        if name == "cstr" and native.optional("controllers._robust_fast") is not None:
            checks["hand-written C (CSTR model)"] = SoundCheck(
                R, CSTRSensitivityModel(), config=cfg, backend="c"
            )
        X, U = spec.X.sample(rng, n), spec.U.sample(rng, n)
        for check in checks.values():  # warm up
            check.check(X[0], U[0])
        times, margins = _time_rows(checks, X, U, {"numpy": n_slow})
        print(f"-- {name} (derived model, widen={widen!r}; generated code compiled in "
              f"{t_compile:.2f} s) --")  # fmt: skip
        med = {k: 1e6 * statistics.median(v) for k, v in times.items()}
        for k, v in times.items():
            print(row.format(f"{name}: {k}", f"{med[k]:.1f}", f"{1e6 * _p95(v):.1f}"))
        g, p = np.array(margins["generated"][:n_slow]), np.array(margins["numpy"])
        fin = np.isfinite(p)
        diff = float(np.max(np.abs(g[fin] - p[fin]))) if fin.any() else 0.0
        same_reject = bool(np.array_equal(np.isfinite(g), fin))
        ratio = med["numpy"] / med["generated"]
        ratios.append(ratio)
        worst_gen = max(worst_gen, med["generated"])
        print(f"{name}: numpy / generated = {ratio:.1f}x (median per check)")
        print(f"{name}: max |margin generated - numpy| = {diff:.2e} over {int(fin.sum())} "
              f"accepted rows; same rejections: {same_reject}")  # fmt: skip
        if "hand-written C (CSTR model)" in med:
            print(
                f"{name}: generated / hand-written C = "
                f"{med['generated'] / med['hand-written C (CSTR model)']:.2f}"
            )
    verdict = "met" if worst_gen <= TARGET_US else "MISSED"
    print(f"target: generated <= {TARGET_US:.0f} µs: {verdict} (worst plant {worst_gen:.1f} µs)")
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
