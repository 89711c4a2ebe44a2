"""Cost of the worst-case safety checks (paper Sec. 6.3, its timing study), ratios in one run.

    python benchmarks/bench_robust.py [--quick] [--cases N] [--set-file F]

Workload: N seeded (x, u) with x in the RCIS polytope R_r and u uniform in U (about half are
safe). The RCIS is ``results/sets/rcis.json`` (``plantsim sets compute --robust``) or, if that
file is missing, a coarse certified RCIS computed in the run (said so in the output).

Measured, per check (one (x, u) at a time, as the supervisor asks; median / p95 / max over the
rows; paths of similar cost interleaved row by row so background load hits them alike):

- linearization alone: f(x, u, 0) and S = ∂f/∂w by FMU central differences (a second FMU
  instance) vs the CasADi variational equation;
- worst case alone, given the linearization: closed form, MILP persistent (Pyomo model built
  once, appsi persistent HiGHS; cold, and warm-started from the closed form), MILP rebuilt every
  check (new Pyomo model + SolverFactory);
- whole checks (linearization included) and the sound check (its own enclosure, no linearizer);
- one update = 10 checks (paper: the 10 tuples of an online update, 10 MILPs), as one batch.

Baseline: the rebuilt MILP (what a straightforward Pyomo script does), and the paper's numbers:
0.20 s per MILP and about 2 s per update (Pyomo + Gurobi, i7-10700) against a 6 s sampling time.
Issue 9 targets: closed form <= 20 µs; persistent MILP <= 2 ms and >= 5x faster than rebuilt.
It also prints the agreement of MILP and closed form over every row both solved, and how often the
linearized checks accept what the sound check rejects. It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from controllers.robust import (
    AffinePrediction,
    CasadiLinearizer,
    ClosedFormCheck,
    FMULinearizer,
    MILPCheck,
    SoundCheck,
)
from plantsim.cstr import CSTR_SPEC
from plantsim.fmu_plant import cstr_plant
from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    FitConfig,
    compute_invariant_set,
    load_set,
)
from plantsim.model import cstr_model
from plantsim.sets import Polytope

PAPER_MILP_S = 0.20
PAPER_UPDATE_S = 2.0
SAMPLING_S = 6.0
UPDATE = 10  # tuples (checks) per online update, paper Sec. 6.3


def _region(set_file: Path) -> tuple[Polytope, str]:
    if set_file.exists():
        return load_set(set_file, robust=True).polytope, str(set_file)
    cfg = CISConfig(n_cells=(64, 64), n_inputs=(21,), substeps=4, outer=False)
    rcis = compute_invariant_set(
        CSTREnclosureModel(), cfg, FitConfig(n_directions=16, regrow_steps=1), robust=True
    )
    return rcis.polytope, f"coarse RCIS computed in this run ({set_file} not found)"


def _cases(region: Polytope, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    xs = np.empty((0, 2))
    while len(xs) < n:
        x = CSTR_SPEC.X.sample(rng, 4 * n)
        xs = np.vstack([xs, x[region.contains(x)]])
    return xs[:n], CSTR_SPEC.U.sample(rng, n)


def _timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def _header(title: str) -> str:
    return f"{title:<44} {'median':>10} {'p95':>10} {'max':>10}"


def _row(name: str, t: list[float], unit: float = 1e-3) -> str:
    a = np.asarray(t) / unit
    u = "ms" if unit == 1e-3 else "µs"
    return (
        f"  {name:<42} {statistics.median(a):10.3f} {np.percentile(a, 95):10.3f} "
        f"{a.max():10.3f}  {u}  (n={len(a)})"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 cases (a smoke run)")
    ap.add_argument("--cases", type=int, default=None, help="rows (default 10,000; quick 100)")
    ap.add_argument("--set-file", type=Path, default=Path("results/sets/rcis.json"))
    args = ap.parse_args(argv)
    n = args.cases or (100 if args.quick else 10_000)
    n_slow = min(n, 40 if args.quick else 200)  # rows for the slow paths (rebuilt MILP, CasADi)

    region, source = _region(args.set_file)
    X, U = _cases(region, n)
    fmu_lin = FMULinearizer(cstr_plant())
    cas_lin = CasadiLinearizer(cstr_model())
    closed = ClosedFormCheck(fmu_lin, region)
    milp = MILPCheck(fmu_lin, region)
    warm = MILPCheck(fmu_lin, region, warm_start=True)
    rebuilt = MILPCheck(fmu_lin, region, rebuild=True)
    sound = SoundCheck(region)
    print(f"worst-case checks on {source}: {len(region.b)} facets, {n} cases (x in R_r, u in U)")

    # warm-up (first calls build CasADi maps, Pyomo's first solve attaches the model)
    closed.check(X[0], U[0])
    milp.check(X[0], U[0])
    warm.check(X[0], U[0])
    rebuilt.check(X[0], U[0])
    sound.check(X[0], U[0])
    cas_lin.linearize(X[:1], U[:1])

    preds = fmu_lin.linearize(X, U)
    one = [AffinePrediction(preds.x_nom[i : i + 1], preds.S[i : i + 1]) for i in range(n)]
    t: dict[str, list[float]] = {
        k: []
        for k in (
            "lin_fmu",
            "lin_casadi",
            "wc_closed",
            "wc_milp",
            "wc_warm",
            "wc_rebuilt",
            "chk_closed",
            "chk_milp",
            "chk_sound",
        )
    }
    m_closed = np.empty(n)
    m_milp = np.empty(n)
    m_warm = np.empty(n)
    m_rebuilt = np.full(n, np.nan)
    # Paths of similar cost are interleaved row by row, so that background load hits them alike;
    # the microsecond paths run apart from the solvers, whose allocations would evict their
    # caches between rows (that measures the neighbour, not the path).
    for i in range(n):
        x, u = X[i : i + 1], U[i : i + 1]
        t["lin_fmu"].append(_timed(lambda x=x, u=u: fmu_lin.linearize(x, u)))
        t0 = time.perf_counter()
        m_closed[i] = closed.worst_case(one[i]).margin[0]
        t["wc_closed"].append(time.perf_counter() - t0)
        t["chk_closed"].append(_timed(lambda x=x, u=u: closed.check(x, u)))
    for i in range(n):
        t0 = time.perf_counter()
        m_milp[i] = milp.worst_case(one[i]).margin[0]
        t["wc_milp"].append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        m_warm[i] = warm.worst_case(one[i]).margin[0]
        t["wc_warm"].append(time.perf_counter() - t0)
        if i < n_slow:
            t0 = time.perf_counter()
            m_rebuilt[i] = rebuilt.worst_case(one[i]).margin[0]
            t["wc_rebuilt"].append(time.perf_counter() - t0)
            x, u = X[i : i + 1], U[i : i + 1]
            t["chk_milp"].append(_timed(lambda x=x, u=u: milp.check(x, u)))
    for i in range(n_slow):
        x, u = X[i : i + 1], U[i : i + 1]
        t["lin_casadi"].append(_timed(lambda x=x, u=u: cas_lin.linearize(x, u)))
        t["chk_sound"].append(_timed(lambda x=x, u=u: sound.check(x, u)))

    # one update = 10 checks, as one batch per check kind
    n_up = max(1, min(n, 1000 if not args.quick else 50) // UPDATE)
    upd: dict[str, list[float]] = {k: [] for k in ("closed", "milp", "warm", "rebuilt", "sound")}
    for k in range(n_up):
        xs, us = X[k * UPDATE : (k + 1) * UPDATE], U[k * UPDATE : (k + 1) * UPDATE]
        upd["closed"].append(_timed(lambda xs=xs, us=us: closed.check(xs, us)))
        upd["milp"].append(_timed(lambda xs=xs, us=us: milp.check(xs, us)))
        upd["warm"].append(_timed(lambda xs=xs, us=us: warm.check(xs, us)))
        upd["sound"].append(_timed(lambda xs=xs, us=us: sound.check(xs, us)))
        if k < max(1, n_up // 5):
            upd["rebuilt"].append(_timed(lambda xs=xs, us=us: rebuilt.check(xs, us)))
    t_batch = _timed(lambda: sound.check(X, U)) / n
    v_sound = sound.check(X, U)

    med = {k: statistics.median(v) for k, v in t.items()}
    print(_header("per check (1 row at a time)"))
    print(_row("linearization: FMU central differences", t["lin_fmu"], 1e-6))
    print(_row("linearization: CasADi variational eq.", t["lin_casadi"], 1e-6))
    print(_row("worst case given S: closed form", t["wc_closed"], 1e-6))
    print(_row("worst case given S: MILP persistent", t["wc_milp"]))
    print(_row("worst case given S: MILP persistent, warm", t["wc_warm"]))
    print(_row("worst case given S: MILP rebuilt", t["wc_rebuilt"]))
    print(_row("check: closed form (+ FMU linearization)", t["chk_closed"], 1e-6))
    print(_row("check: MILP persistent (+ FMU linearization)", t["chk_milp"]))
    print(_row("check: sound (own enclosure)", t["chk_sound"]))
    print(f"  {'check: sound, batch of ' + str(n) + ' (per row)':<42} {t_batch * 1e6:10.1f} µs")
    print(_header(f"per update ({UPDATE} checks as one batch)"))
    for k, name in (
        ("closed", "closed form"),
        ("milp", "MILP persistent"),
        ("warm", "MILP persistent, warm"),
        ("rebuilt", "MILP rebuilt"),
        ("sound", "sound"),
    ):
        print(_row(name, upd[k]))

    # the rebuilt MILP ran on the first n_slow rows only: compare it on those same rows
    reb = med["wc_rebuilt"]
    same = {k: statistics.median(t[k][:n_slow]) for k in ("wc_milp", "wc_warm")}
    print(f"ratios (same run; MILP ratios over the same {n_slow} rows)")
    print(f"  MILP rebuilt / MILP persistent        = {reb / same['wc_milp']:8.1f}   (target >= 5)")
    print(f"  MILP rebuilt / MILP persistent, warm  = {reb / same['wc_warm']:8.1f}")
    print(f"  MILP persistent / closed form         = {med['wc_milp'] / med['wc_closed']:8.0f}")
    print(f"  linearization CasADi / FMU            = {med['lin_casadi'] / med['lin_fmu']:8.1f}")
    print(f"  sound check / closed-form check       = {med['chk_sound'] / med['chk_closed']:8.1f}")
    print("against the paper (0.20 s per MILP, 2 s per update, 6 s sampling time)")
    print(
        f"  closed form (worst case) {med['wc_closed'] * 1e6:8.1f} µs   "
        f"{PAPER_MILP_S / med['wc_closed']:10.0f}x faster   (target <= 20 µs, 10,000x)"
    )
    for key, name in (
        ("wc_milp", "MILP persistent"),
        ("wc_warm", "MILP persistent, warm"),
        ("wc_rebuilt", "MILP rebuilt"),
    ):
        print(
            f"  {name:<24} {med[key] * 1e3:8.2f} ms   {PAPER_MILP_S / med[key]:10.0f}x faster"
            + ("   (target <= 2 ms, 100x)" if key == "wc_milp" else "")
        )
    print(
        f"  sound check              {med['chk_sound'] * 1e3:8.2f} ms   "
        f"{PAPER_MILP_S / med['chk_sound']:10.0f}x faster"
    )
    for k, name in (
        ("milp", "MILP persistent"),
        ("warm", "MILP warm"),
        ("rebuilt", "MILP rebuilt"),
        ("sound", "sound"),
    ):
        m = statistics.median(upd[k])
        print(
            f"  update, {name:<16} {m * 1e3:8.2f} ms   {PAPER_UPDATE_S / m:10.0f}x faster, "
            f"{m / SAMPLING_S * 100:.3f}% of the sampling time"
        )

    both = ~np.isnan(m_rebuilt)
    print("agreement (margins in scaled units; J* = -margin)")
    print(
        f"  MILP persistent vs closed form over {n} rows: max |diff| "
        f"{np.max(np.abs(m_milp - m_closed)):.2e}, decisions differing "
        f"{int(np.sum((m_milp >= closed.tolerance) != (m_closed >= closed.tolerance)))}"
    )
    print(
        f"  MILP warm-started vs closed form over {n} rows: max |diff| "
        f"{np.max(np.abs(m_warm - m_closed)):.2e}"
    )
    print(
        f"  MILP rebuilt vs closed form over {int(both.sum())} rows: max |diff| "
        f"{np.max(np.abs(m_rebuilt[both] - m_closed[both])):.2e}"
    )
    lin_safe = m_closed >= closed.tolerance
    gap = m_closed - v_sound.margin
    print(
        f"  linearized checks accept {int(lin_safe.sum())} of {n}; the sound check accepts "
        f"{int(v_sound.safe.sum())}; accepted by the linearized, rejected by the sound: "
        f"{int(np.sum(lin_safe & ~v_sound.safe))} ({np.mean(lin_safe & ~v_sound.safe):.2%})"
    )
    print(
        f"  sound margin below the linearized one by median {np.median(gap):.1e}, "
        f"p95 {np.percentile(gap, 95):.1e}, max {gap.max():.1e}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
