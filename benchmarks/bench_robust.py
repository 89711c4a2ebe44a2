"""Cost of the worst-case safety checks (paper Sec. 6.3, its timing study), ratios in one run.

    python benchmarks/bench_robust.py [--quick] [--cases N] [--set-file F]

Workload: N seeded (x, u) with x in the RCIS polytope R_r and u uniform in U (about half are
safe). The RCIS is ``results/sets/rcis.json`` (``plantsim sets compute --robust``) or, if that
file is missing, a coarse certified RCIS computed in the run (said so in the output).

Measured, per check (one (x, u) at a time, as the supervisor asks; median / p95 / max over the
rows; paths of similar cost interleaved row by row so background load hits them alike):

- linearization alone: f(x, u, 0) and S = ∂f/∂w by the model linearizer (both from the CSTR's
  C model: the DP5 state and variational equation, no FMU call), by the hybrid linearizer (one
  FMU reset + step for f(x, u, 0), S from the C model), by FMU central differences (a second
  FMU instance, five steps) and by the CasADi variational equation;
- worst case alone, given the linearization: closed form in C and in numpy; MILP persistent
  (Pyomo model built once, appsi persistent HiGHS) run directly (warm-started from the closed
  form: the default; and cold) and through appsi's solve() wrapper; MILP rebuilt every
  check (new Pyomo model + SolverFactory); and the time HiGHS itself spent per direct solve;
- whole checks, linearization included: closed form (+ model: the fast path, the studies'
  default; + hybrid; + FMU
  differences with the numpy closed form: the previous implementation, the baseline), MILP,
  and the sound check (its own enclosure, no linearizer) in C and in numpy (the baseline);
- one update = 10 checks (paper: the 10 tuples of an online update, 10 MILPs), as one batch.

Baselines measured in the same run: the rebuilt MILP (what a straightforward Pyomo script does),
the MILP through appsi's solve(), the numpy sound check, the previous closed-form check; and the
paper's numbers: 0.20 s per MILP and about 2 s per update (Pyomo + Gurobi, i7-10700) against a
6 s sampling time. Targets: closed-form check <= 20 µs (linearization included);
persistent MILP <= 2 ms and >= 5x faster than rebuilt. It also prints the agreement of MILP and
closed form over every row both solved, and how often the linearized checks accept what the
sound check rejects. It prints the machine's load average (the 2-core machine is shared: expect
~2x noise on absolute numbers); it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from controllers.safety import (
    AffinePrediction,
    CasadiLinearizer,
    ClosedFormCheck,
    FMULinearizer,
    HybridLinearizer,
    MILPCheck,
    ModelLinearizer,
    SoundCheck,
    affine_worst_case,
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
    return f"{title:<44} {'min':>9} {'p10':>9} {'median':>9} {'p95':>9} {'max':>9}"


def _row(name: str, t: list[float], unit: float = 1e-3) -> str:
    """min and p10 show the path's own cost; the median and above include what the shared
    machine's scheduler adds (a ~1 ms solve preempted for a time slice takes ~10 ms)."""
    a = np.asarray(t) / unit
    u = "ms" if unit == 1e-3 else "µs"
    return (
        f"  {name:<42} {a.min():9.3f} {np.percentile(a, 10):9.3f} {statistics.median(a):9.3f} "
        f"{np.percentile(a, 95):9.3f} {a.max():9.3f}  {u}  (n={len(a)})"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100 cases (a smoke run)")
    ap.add_argument("--cases", type=int, default=None, help="rows (default 10,000; quick 100)")
    ap.add_argument("--set-file", type=Path, default=Path("results/sets/rcis.json"))
    args = ap.parse_args(argv)
    n = args.cases or (100 if args.quick else 10_000)
    if n < 1:
        ap.error(f"--cases must be >= 1, got {n}")
    n_slow = min(n, 40 if args.quick else 200)  # rows for the slow paths (rebuilt MILP, numpy)

    load0 = os.getloadavg()
    region, source = _region(args.set_file)
    X, U = _cases(region, n)
    hyb = HybridLinearizer(cstr_plant())
    fd = FMULinearizer(cstr_plant())
    cas_lin = CasadiLinearizer(cstr_model())
    own = ModelLinearizer(CSTR_SPEC)
    closed = ClosedFormCheck(own, region)  # the fast path: the C model's linearization, fused
    closed_hyb = ClosedFormCheck(hyb, region)  # FMU step + C sensitivity + C closed form
    closed_old = ClosedFormCheck(fd, region)
    closed_old._c = None  # the previous implementation: FMU differences + numpy closed form
    milp = MILPCheck(hyb, region, warm_start=False)  # persistent cold, HiGHS run directly
    warm = MILPCheck(hyb, region)  # the default: persistent, warm-started from the closed form
    via_solve = MILPCheck(hyb, region, direct=False)  # persistent, through appsi's solve()
    rebuilt = MILPCheck(hyb, region, rebuild=True)
    sound = SoundCheck(region)
    sound_np = SoundCheck(region, backend="numpy")
    print(
        f"worst-case checks on {source}: {len(region.b)} facets, {n} cases (x in R_r, u in U); "
        f"load average {load0[0]:.1f} on {os.cpu_count()} cores"
    )

    # warm-up (first calls build CasADi maps, Pyomo's first solve attaches the model)
    for chk in (closed, closed_hyb, closed_old, milp, warm, via_solve, rebuilt, sound, sound_np):
        chk.check(X[0], U[0])
    cas_lin.linearize(X[:1], U[:1])

    preds = hyb.linearize(X, U)
    one = [AffinePrediction(preds.x_nom[i : i + 1], preds.S[i : i + 1]) for i in range(n)]
    keys = ("lin_model", "lin_hyb", "lin_fd", "lin_casadi", "wc_closed", "wc_closed_np",
            "wc_milp", "wc_warm", "wc_solve", "wc_rebuilt", "chk_closed", "chk_closed_hyb",
            "chk_closed_old", "chk_milp", "chk_sound", "chk_sound_np")  # fmt: skip
    t: dict[str, list[float]] = {k: [] for k in keys}
    m_closed = np.empty(n)
    m_milp = np.empty(n)
    m_warm = np.empty(n)
    m_rebuilt = np.full(n, np.nan)
    # Paths of similar cost are interleaved row by row, so that background load hits them alike;
    # the microsecond paths run apart from the solvers, whose allocations would evict their
    # caches between rows (that measures the neighbour, not the path). Each row is one
    # (x, u) as the supervisor passes it: 1-D float64 arrays.
    for i in range(n):
        x, u = X[i], U[i]
        xb, ub = X[i : i + 1], U[i : i + 1]
        t["lin_model"].append(_timed(lambda xb=xb, ub=ub: own.linearize(xb, ub)))
        t["lin_hyb"].append(_timed(lambda xb=xb, ub=ub: hyb.linearize(xb, ub)))
        t["lin_fd"].append(_timed(lambda xb=xb, ub=ub: fd.linearize(xb, ub)))
        t0 = time.perf_counter()
        m_closed[i] = closed.worst_case(one[i]).margin[0]
        t["wc_closed"].append(time.perf_counter() - t0)
        t["wc_closed_np"].append(_timed(lambda i=i: affine_worst_case(region, CSTR_SPEC, one[i])))
        t["chk_closed"].append(_timed(lambda x=x, u=u: closed.check(x, u)))
        t["chk_closed_hyb"].append(_timed(lambda x=x, u=u: closed_hyb.check(x, u)))
        t["chk_closed_old"].append(_timed(lambda x=x, u=u: closed_old.check(x, u)))
        t["chk_sound"].append(_timed(lambda x=x, u=u: sound.check(x, u)))
    t_highs: list[float] = []  # the part of each persistent solve spent inside HiGHS's run()
    # CPU time of the process (all threads) per solve: what the solve costs, without the time
    # the shared machine's scheduler keeps a runnable solve waiting (wall-clock medians of a
    # ~1 ms solve grow ~10x at a load of ~9 on 2 cores)
    cpu: dict[str, list[float]] = {k: [] for k in ("wc_milp", "wc_warm", "wc_rebuilt", "wc_solve")}

    def cpu_timed(key: str, fn: Callable[[], float]) -> float:
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        t[key].append(time.perf_counter() - t0)
        cpu[key].append(time.process_time() - c0)
        return out

    for i in range(n):
        h0 = milp.highs_seconds
        m_milp[i] = cpu_timed("wc_milp", lambda i=i: milp.worst_case(one[i]).margin[0])
        t_highs.append(milp.highs_seconds - h0)
        m_warm[i] = cpu_timed("wc_warm", lambda i=i: warm.worst_case(one[i]).margin[0])
        if i < n_slow:
            m_rebuilt[i] = cpu_timed("wc_rebuilt", lambda i=i: rebuilt.worst_case(one[i]).margin[0])
            cpu_timed("wc_solve", lambda i=i: via_solve.worst_case(one[i]).margin[0])
            x, u = X[i], U[i]
            t["chk_milp"].append(_timed(lambda x=x, u=u: milp.check(x, u)))
    for i in range(n_slow):
        x, u = X[i], U[i]
        xb, ub = X[i : i + 1], U[i : i + 1]
        t["lin_casadi"].append(_timed(lambda xb=xb, ub=ub: cas_lin.linearize(xb, ub)))
        t["chk_sound_np"].append(_timed(lambda x=x, u=u: sound_np.check(x, u)))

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
    load1 = os.getloadavg()

    med = {k: statistics.median(v) for k, v in t.items()}
    print(_header("per check (1 row at a time)"))
    print(_row("linearization: model (C state + sensitivity)", t["lin_model"], 1e-6))
    print(_row("linearization: hybrid (FMU step + C sensitivity)", t["lin_hyb"], 1e-6))
    print(_row("linearization: FMU central differences", t["lin_fd"], 1e-6))
    print(_row("linearization: CasADi variational eq.", t["lin_casadi"], 1e-6))
    print(_row("worst case given S: closed form (C)", t["wc_closed"], 1e-6))
    print(_row("worst case given S: closed form (numpy)", t["wc_closed_np"], 1e-6))
    print(_row("worst case given S: MILP persistent, cold", t["wc_milp"]))
    print(_row("worst case given S: MILP persist., warm (dflt)", t["wc_warm"]))
    print(_row("worst case given S: MILP via appsi solve()", t["wc_solve"]))
    print(_row("worst case given S: MILP rebuilt", t["wc_rebuilt"]))
    print(_row("  of which inside HiGHS run()", t_highs))
    pyomo = np.asarray(t["wc_milp"]) - np.asarray(t_highs)
    print(_row("  the rest (Pyomo update, Python)", list(pyomo)))
    print(_row("check: closed form + model lin. (target)", t["chk_closed"], 1e-6))
    print(_row("check: closed form + hybrid lin.", t["chk_closed_hyb"], 1e-6))
    print(_row("check: closed form + FMU diff., numpy (old)", t["chk_closed_old"], 1e-6))
    print(_row("check: MILP persistent (+ hybrid lin.)", t["chk_milp"]))
    print(_row("check: sound, C (own enclosure)", t["chk_sound"], 1e-6))
    print(_row("check: sound, numpy", t["chk_sound_np"]))
    print(f"  {'check: sound C, batch of ' + str(n) + ' (per row)':<42} {t_batch * 1e6:10.2f} µs")
    print(_header(f"per update ({UPDATE} checks as one batch)"))
    for k, name in (
        ("closed", "closed form"),
        ("milp", "MILP persistent, cold"),
        ("warm", "MILP persistent, warm (default)"),
        ("rebuilt", "MILP rebuilt"),
        ("sound", "sound (C)"),
    ):
        print(_row(name, upd[k]))

    # the rebuilt MILP ran on the first n_slow rows only: compare it on those same rows
    reb = med["wc_rebuilt"]
    same = {k: statistics.median(t[k][:n_slow]) for k in ("wc_milp", "wc_warm")}

    def verdict(ok: bool) -> str:
        return "met" if ok else "MISSED"

    print(f"ratios (same run; MILP ratios over the same {n_slow} rows)")
    r_warm = reb / same["wc_warm"]
    print(
        f"  MILP rebuilt / MILP persistent (warm) = {r_warm:8.1f}   "
        f"(target >= 5: {verdict(r_warm >= 5)}; persistent <= 2 ms: "
        f"{verdict(med['wc_warm'] <= 2e-3)})"
    )
    print(f"  MILP rebuilt / MILP persistent, cold  = {reb / same['wc_milp']:8.1f}")
    print(f"  MILP via solve() / persistent direct  = {med['wc_solve'] / same['wc_milp']:8.1f}")
    print(f"  MILP persistent / closed form         = {med['wc_milp'] / med['wc_closed']:8.0f}")
    r_closed = med["chk_closed_old"] / med["chk_closed"]
    print(f"  closed-form check old / new           = {r_closed:8.1f}")
    print(
        f"  closed form numpy / C (given S)       = {med['wc_closed_np'] / med['wc_closed']:8.1f}"
    )
    r_hyb = med["chk_closed_hyb"] / med["chk_closed"]
    print(f"  closed-form check hybrid / model      = {r_hyb:8.1f}")
    print(f"  linearization hybrid / model          = {med['lin_hyb'] / med['lin_model']:8.1f}")
    print(f"  linearization FMU diff. / hybrid      = {med['lin_fd'] / med['lin_hyb']:8.1f}")
    print(f"  linearization CasADi / hybrid         = {med['lin_casadi'] / med['lin_hyb']:8.1f}")
    print(
        f"  sound check numpy / C                 = {med['chk_sound_np'] / med['chk_sound']:8.0f}"
    )
    print(f"  sound check / closed-form check       = {med['chk_sound'] / med['chk_closed']:8.1f}")
    cmed = {k: statistics.median(v) for k, v in cpu.items()}
    csame = statistics.median(cpu["wc_milp"][:n_slow])
    print("CPU time per MILP (process_time, all threads; medians; the scheduler's waits excluded)")
    for key, name in (
        ("wc_milp", "persistent, cold"),
        ("wc_warm", "persistent, warm"),
        ("wc_solve", "via appsi solve()"),
        ("wc_rebuilt", "rebuilt"),
    ):
        print(f"  MILP {name:<20} {cmed[key] * 1e3:8.3f} ms")
    r_cpu = cmed["wc_rebuilt"] / csame
    print(
        f"  rebuilt / persistent cold = {r_cpu:.1f} (>= 5: {verdict(r_cpu >= 5)}); "
        f"persistent cold <= 2 ms: {verdict(cmed['wc_milp'] <= 2e-3)}; "
        f"via solve() / persistent = {cmed['wc_solve'] / csame:.1f}"
    )
    p10 = {k: float(np.percentile(v, 10)) for k, v in t.items() if v}
    print(
        "  at p10 (the paths' own cost, less the scheduler's): closed-form check "
        f"{p10['chk_closed'] * 1e6:.1f} µs ({verdict(p10['chk_closed'] <= 20e-6)}), "
        "MILP persistent cold "
        f"{p10['wc_milp'] * 1e3:.2f} ms ({verdict(p10['wc_milp'] <= 2e-3)}), rebuilt / persistent "
        f"{np.percentile(t['wc_rebuilt'], 10) / np.percentile(t['wc_milp'][:n_slow], 10):.1f}"
    )
    print("against the targets and the paper (0.20 s per MILP, 2 s per update, 6 s sampling time)")
    c_us = med["chk_closed"] * 1e6
    print(
        f"  closed-form check        {c_us:8.1f} µs   {PAPER_MILP_S / med['chk_closed']:10.0f}x "
        f"faster   (target <= 20 µs incl. linearization: {verdict(c_us <= 20.0)})"
    )
    for key, name in (
        ("wc_warm", "MILP persistent (warm)"),
        ("wc_milp", "MILP persistent, cold"),
        ("wc_solve", "MILP via appsi solve()"),
        ("wc_rebuilt", "MILP rebuilt"),
    ):
        print(
            f"  {name:<24} {med[key] * 1e3:8.2f} ms   {PAPER_MILP_S / med[key]:10.0f}x faster"
            + (f"   (target <= 2 ms: {verdict(med[key] <= 2e-3)})" if key == "wc_warm" else "")
        )
    print(
        f"  sound check (C)          {med['chk_sound'] * 1e6:8.1f} µs   "
        f"{PAPER_MILP_S / med['chk_sound']:10.0f}x faster"
    )
    for k, name in (
        ("warm", "MILP persistent"),
        ("milp", "MILP cold"),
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
    print(f"load average at the end {load1[0]:.1f} (start {load0[0]:.1f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
