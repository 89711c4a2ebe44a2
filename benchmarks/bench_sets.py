"""Benchmark of the invariant-set computation (prints; asserts nothing about time).

    python benchmarks/bench_sets.py [--quick] [--robust]

Measures, in one run on this machine:

* the CIS (and with ``--robust`` the RCIS) at the default resolution (200 x 200 cells, 61 inputs):
  inner enclosures + fixed point, outer approximation, polytope fit, total;
* how the inner computation scales with the grid size (cells x inputs), in pairs per second and
  as a ratio to the smallest grid measured in the same run (the baseline).
"""

from __future__ import annotations

import argparse
import time

from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    FitConfig,
    compute_cells,
    fit_polytope,
)

SCALING = ((50, 50, 16), (100, 100, 31), (141, 141, 43), (200, 200, 61))


def _inner_time(model: CSTREnclosureModel, n: int, m: int, n_u: int, robust: bool) -> float:
    cfg = CISConfig(n_cells=(n, m), n_inputs=(n_u,), outer=False)
    t0 = time.perf_counter()
    compute_cells(model, cfg, robust=robust)
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the scaling up to 100 x 100")
    parser.add_argument("--robust", action="store_true", help="also the RCIS at default size")
    args = parser.parse_args(argv)
    model = CSTREnclosureModel()

    print("== scaling of the inner computation (enclosures + fixed point), CIS ==")
    rows = SCALING[:2] if args.quick else SCALING
    base = None
    print(f"{'cells':>12} {'inputs':>6} {'pairs':>10} {'time (s)':>9} {'pairs/s':>10} {'ratio':>6}")
    for n, m, n_u in rows:
        t = _inner_time(model, n, m, n_u, robust=False)
        pairs = n * m * n_u
        rate = pairs / t
        base = base or rate
        print(f"{n:>5} x {m:<5} {n_u:>6} {pairs:>10} {t:>9.2f} {rate:>10.0f} {rate / base:>6.2f}")
    (n0, m0, _), (n, m, _) = rows[0], rows[-1]
    print(f"ratio pairs/s {n} x {m} / {n0} x {m0} (baseline) = {rate / base:.2f}")
    if args.quick:
        return

    kinds = [False, True] if args.robust else [False]
    for robust in kinds:
        label = "RCIS" if robust else "CIS"
        cfg = CISConfig()
        t0 = time.perf_counter()
        cells = compute_cells(model, cfg, robust=robust)
        t1 = time.perf_counter()
        fit = fit_polytope(cells, FitConfig())
        t2 = time.perf_counter()
        st = cells.stats
        print(f"\n== {label} at the default resolution (200 x 200 cells, 61 inputs) ==")
        print(
            f"inner: {st['inner_seconds']:.1f} s ({st['pairs'] / st['inner_seconds']:.0f} pairs/s)"
        )
        print(f"outer: {st.get('outer_seconds', 0.0):.1f} s")
        print(f"fit:   {t2 - t1:.1f} s ({fit.iterations} cut rounds)")
        print(f"total: {t2 - t0:.1f} s")
        print(
            f"cells {100 * cells.inner_fraction:.1f}% of X "
            f"(outer {100 * (cells.outer_fraction or 0.0):.1f}%), "
            f"polytope {100 * fit.fraction:.1f}% of the cells"
        )


if __name__ == "__main__":
    main()
