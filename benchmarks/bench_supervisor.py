"""Safe-step overhead of the Safety Supervisor, against a naive supervisor measured in the same run.

    python benchmarks/bench_supervisor.py [--quick] [--rounds R] [--baseline FILE]

A *safe step* is the supervisor's work when the agent's first proposal is safe (the common case
online): the policy's deterministic action plus one safety check. Paths (µs per step, median
over interleaved rounds, one core):

- ours: ``SafetySupervisor.decide(x)`` — the numpy actor (``CISPPO.act``) and
  ``NominalCheck`` with an :class:`~controllers.safety.FMUModel` (a second FMU instance: reset +
  step) and the scaled-margin test;
- pieces: ``CISPPO.act`` alone, the check alone;
- naive: SB3's ``model.predict(obs, deterministic=True)`` plus ``CasadiModel.step`` (CVODES) and
  ``Polytope.contains`` — what one would write first;
- baseline (with ``--baseline FILE``): another version of ``controllers/supervisor.py`` (e.g.
  ``git show HEAD:controllers/supervisor.py > /tmp/sup_head.py``) on the same workload, with its
  own agent, check and plant, interleaved with ours: a before/after in one run. Both start from
  the same agent, so their decisions must agree step for step (printed).

Besides the mean per counted step (the target's measure) it prints the median of the single steps,
which a busy machine's preemptions move much less.

Target (issue 8): ours <= 50 µs per safe step. Workload: short closed-loop episodes (20 steps) on
the FMU from starts where a freshly initialized PPO agent's action is safe, inside a band-shaped
CIS polytope (a fixed stand-in for the computed one); only the supervisor's (or the naive
path's) time is counted, not the plant's steps. Online the next state is the bits the model
instance already holds, so the check steps on without a reset (see ``FMUModel``).
It prints; it asserts nothing (timings on shared machines are noisy: compare the ratios).
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import sys
import time
import warnings
from pathlib import Path
from types import ModuleType

import numpy as np

from controllers.ppo import CISPPO
from controllers.safety import FMUModel, NominalCheck
from controllers.supervisor import SafetySupervisor
from plantsim.cstr import CSTR_SPEC
from plantsim.envs import scale_state
from plantsim.fmu_plant import cstr_plant
from plantsim.model import cstr_model
from plantsim.sets import Polytope


def band() -> Polytope:
    """A band across X shaped like the CSTR's CIS (c_A between two lines in T)."""
    A = [[1.0, 0.0345], [-1.0, -0.0278], [0.0, 1.0], [0.0, -1.0]]
    b = [0.9 + 0.0345 * 345.0, -(0.39 + 0.0278 * 345.0), 355.0, -345.0]
    return Polytope(A, b)


class _Backup:
    def backup_input(self, x):
        return np.array([300.0])


def _load_supervisor(path: Path) -> ModuleType:
    """A supervisor module from a file, under its own name (beside ``controllers.supervisor``)."""
    spec = importlib.util.spec_from_file_location("_baseline_supervisor", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--baseline {path}: not a Python file")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (median)")
    ap.add_argument(
        "--baseline", type=Path, default=None, help="another supervisor.py to time beside ours"
    )
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)  # states leaving the stand-in band
    n = 300 if args.quick else 3000
    rounds = args.rounds or (3 if args.quick else 5)
    R = band()
    agent = CISPPO(None, CSTR_SPEC)
    check = NominalCheck(FMUModel(cstr_plant()), R)
    sup = SafetySupervisor(check, agent, _Backup())
    rng = np.random.default_rng(0)
    xs = R.sample(rng, 4 * n)
    safe = check.check(xs, np.stack([agent.act(x) for x in xs])).safe
    xs = xs[safe][:n]  # only safe steps: the overhead measured is that of the common case
    n = len(xs)
    casadi = cstr_model()
    sb3 = agent.model

    plant = cstr_plant()  # the loop's plant: its steps are not timed
    steps = 20  # steps per short closed-loop episode from each start

    single: dict[str, list[float]] = {}  # per path: the single counted steps of all rounds (µs)
    trace: dict[str, list[tuple[str, bytes]]] = {"ours": [], "baseline": []}

    def loop(decide, name: str, the_plant=plant, record=None) -> float:
        """Closed-loop episodes; µs per counted step spent in ``decide`` (which returns the input
        and whether the step counts: for ours, only safe steps — retraining steps are another
        workload, reported by the online-stability study)."""
        spent, counted = 0.0, 0
        one = single.setdefault(name, [])
        for x0 in xs[: max(1, n // steps)]:
            x = the_plant.reset(x0)
            for _ in range(steps):
                t0 = time.perf_counter()
                u, count = decide(x)
                dt = time.perf_counter() - t0
                if count:
                    spent, counted = spent + dt, counted + 1
                    one.append(dt * 1e6)
                if record is not None:
                    record()  # untimed
                x = the_plant.step(u)
        return spent / max(counted, 1) * 1e6

    def supervised(s, name: str, the_plant=plant) -> float:
        last = []

        def decide(x):
            d = s.decide(x)
            last.append(d)
            return d.u_applied, d.source == "agent"

        def record() -> None:
            d = last.pop()
            trace[name].append((d.source, d.u_applied.tobytes()))

        return loop(decide, name, the_plant, record)

    def ours() -> float:
        return supervised(sup, "ours")

    def act_only() -> float:
        return loop(lambda x: (agent.act(x), True), "act only")

    def check_only() -> float:
        u = np.array([300.0])

        def f(x):
            check.check(x, u)
            return u, True

        return loop(f, "check only")

    def naive_decide(x):
        a, _ = sb3.predict(scale_state(x, CSTR_SPEC.X), deterministic=True)
        u = CSTR_SPEC.U.lo + 0.5 * (np.clip(a, -1, 1) + 1) * CSTR_SPEC.U.width
        R.contains(casadi.step(x, u))
        return u, True

    def naive() -> float:
        return loop(naive_decide, "naive")

    paths = {"ours": ours, "act only": act_only, "check only": check_only, "naive": naive}
    if args.baseline is not None:
        # the same workload from the same start: its own agent (the updates at unsafe steps
        # change it), check (its model instance's state) and plant
        base = _load_supervisor(args.baseline)
        b_agent = CISPPO(None, CSTR_SPEC)
        b_sup = base.SafetySupervisor(NominalCheck(FMUModel(cstr_plant()), R), b_agent, _Backup())
        b_plant = cstr_plant()
        paths["baseline"] = lambda: supervised(b_sup, "baseline", b_plant)
    times: dict[str, list[float]] = {k: [] for k in paths}
    n_steps = max(1, n // steps) * steps
    for r in range(rounds):
        order = list(paths.items())
        for name, fn in order if r % 2 == 0 else order[::-1]:  # no path always first
            times[name].append(fn())
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"supervisor time per step, {n_steps} closed-loop steps x {rounds} rounds (median µs)")
    print(f"  {'path':<11} {'mean/step':>11} {'single-step median':>20}")
    for name, v in med.items():
        print(f"  {name:<11} {v:8.1f} µs {statistics.median(single[name]):14.1f} µs")
    print(f"naive / ours = {med['naive'] / med['ours']:.1f}x   (target: ours <= 50 µs)")
    one = {k: statistics.median(v) for k, v in single.items()}
    rest = one["ours"] - one["act only"] - one["check only"]
    print(f"ours - act - check = {rest:.1f} µs (single-step medians: the supervisor's own work")
    print("  plus what running it between act and check costs them, e.g. in the caches)")
    if args.baseline is not None:
        same = trace["ours"] == trace["baseline"]
        print(
            f"baseline / ours = {med['baseline'] / med['ours']:.2f}x (mean), "
            f"{one['baseline'] / one['ours']:.2f}x "
            f"(single-step median); same decisions at every step: {'yes' if same else 'NO'}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
