"""Benchmark of the derived interval Jacobian bounds (prints; asserts nothing about time).

    python benchmarks/bench_intervals.py [--quick] [--boxes N] [--repeats K] [--cis PRESET]
                                         [--robust]

Measures, in one run on this machine:

* the cost per box of ``jacobian_bounds`` of the CSTR: the derived interval bounds
  (``plantsim.plants.CSTR.enclosure_model()``, interval evaluation of the Jacobian's SX graph)
  against the hand-derived ones (``plantsim.invariance.CSTREnclosureModel``, the baseline), on
  batches of ``N`` boxes (default 8192, the chunk size of the set computation), best of ``K``
  repeats (default 30; 10 with ``--quick``, the ``make bench-quick`` size); and the same for the
  Van de Vusse reactor (no hand-derived baseline: absolute cost);
* with ``--cis PRESET`` (``quick``, ``default`` or ``paper`` of ``studies/presets/sets``): the
  inner cells of the CIS (with ``--robust`` also the RCIS) computed with both bounds on that grid,
  the fraction of the hand-derived cells the derived bounds keep, the cells only the derived
  bounds keep, and the wall times with their ratio.
"""

from __future__ import annotations

import argparse
import json
import time
from importlib import resources
from typing import Any

import numpy as np

from plantsim.invariance import CISConfig, CSTREnclosureModel, compute_cells
from plantsim.plants import CSTR, VAN_DE_VUSSE


def _best(fn: Any, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _boxes(spec: Any, n: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    x_lo = spec.X.sample(rng, n)
    x_hi = x_lo + rng.uniform(0.0, 0.05, (n, spec.n_x)) * spec.X.width
    u = spec.U.sample(rng, n)
    w_lo = np.broadcast_to(spec.W.lo, (n, spec.n_w))
    w_hi = np.broadcast_to(spec.W.hi, (n, spec.n_w))
    return x_lo, x_hi, u, u, w_lo, w_hi


def bench_boxes(n: int, repeats: int) -> None:
    rng = np.random.default_rng(0)
    print(f"== jacobian_bounds, batches of {n} boxes, best of {repeats} ==")
    print(f"{'model':<34} {'per batch (ms)':>14} {'per box (ns)':>13} {'ratio':>6}")
    boxes = _boxes(CSTR.spec, n, rng)
    hand = CSTREnclosureModel()
    derived = CSTR.enclosure_model()
    derived.jacobian_bounds(*boxes)  # compile and warm up
    t_hand = _best(lambda: hand.jacobian_bounds(*boxes), repeats)
    t_der = _best(lambda: derived.jacobian_bounds(*boxes), repeats)
    row = "{:<34} {:>14.3f} {:>13.1f} {:>6.2f}"
    print(row.format("CSTR hand-derived (baseline)", 1e3 * t_hand, 1e9 * t_hand / n, 1.0))
    print(
        f"{'CSTR derived (interval SX graph)':<34} {1e3 * t_der:>14.3f} {1e9 * t_der / n:>13.1f} "
        f"{t_der / t_hand:>6.2f}"
    )
    vdv = VAN_DE_VUSSE.enclosure_model()
    vboxes = _boxes(VAN_DE_VUSSE.spec, n, rng)
    vdv.jacobian_bounds(*vboxes)
    t_v = _best(lambda: vdv.jacobian_bounds(*vboxes), repeats)
    print(
        f"{'Van de Vusse derived':<34} {1e3 * t_v:>14.3f} {1e9 * t_v / n:>13.1f} "
        f"{t_v / t_hand:>6.2f}"
    )
    print(f"ratio CSTR derived / hand-derived (baseline) = {t_der / t_hand:.2f}")
    print(
        f"(instructions: CSTR {derived.definition.interval_jacobian().n_instructions}, "
        f"Van de Vusse {vdv.definition.interval_jacobian().n_instructions})"
    )


def _preset(name: str) -> CISConfig:
    text = resources.files("studies").joinpath("presets", "sets", f"{name}.json").read_text()
    cis = json.loads(text)["cis"]
    return CISConfig(
        n_cells=tuple(cis["n_cells"]),
        n_inputs=tuple(cis["n_inputs"]),
        substeps=cis.get("substeps", CISConfig().substeps),
        outer=False,
    )


def bench_cis(preset: str, robust: bool) -> None:
    cfg = _preset(preset)
    for rob in [False, True] if robust else [False]:
        label = "RCIS" if rob else "CIS"
        print(
            f"\n== {label} inner cells, preset {preset}: {cfg.n_cells[0]} x {cfg.n_cells[1]} "
            f"cells, {cfg.n_inputs[0]} inputs, {cfg.substeps} substeps =="
        )
        t0 = time.perf_counter()
        hand = compute_cells(CSTREnclosureModel(), cfg, robust=rob, progress=True).inner
        t1 = time.perf_counter()
        der = compute_cells(CSTR.enclosure_model(), cfg, robust=rob, progress=True).inner
        t2 = time.perf_counter()
        kept = float((hand & der).sum() / max(hand.sum(), 1))
        for name, cells, t in (("hand-derived", hand, t1 - t0), ("derived", der, t2 - t1)):
            share = 100 * cells.mean()
            print(f"{name + ' bounds:':<21} {cells.sum()} cells ({share:.2f}% of X), {t:.1f} s")
        print(
            f"derived keeps {100 * kept:.2f}% of the hand-derived cells; "
            f"{int((der & ~hand).sum())} cells only with derived bounds; "
            f"time ratio {(t2 - t1) / (t1 - t0):.2f}"
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boxes", type=int, default=8192, help="boxes per batch")
    parser.add_argument("--quick", action="store_true", help="10 repeats (make bench-quick)")
    parser.add_argument(
        "--repeats", type=int, default=None, help="repeats, best is reported (default 30)"
    )
    parser.add_argument(
        "--cis", choices=("quick", "default", "paper"), help="also compare CIS cells"
    )
    parser.add_argument("--robust", action="store_true", help="with --cis: also the RCIS")
    args = parser.parse_args(argv)
    bench_boxes(args.boxes, args.repeats or (10 if args.quick else 30))
    if args.cis:
        bench_cis(args.cis, args.robust)


if __name__ == "__main__":
    main()
