"""Safe-step overhead of the Safety Supervisor, against a naive supervisor measured in the same run.

    python benchmarks/bench_supervisor.py [--quick] [--rounds R] [--baseline REV|DIR|FILE]

A *safe step* is the supervisor's work when the agent's first proposal is safe (the common case
online): the policy's deterministic action plus one safety check. Paths (µs per step, median
over interleaved rounds, one core):

- ours: ``SafetySupervisor.decide(x)`` — the numpy actor (``CISPPO.act``) and
  ``NominalCheck`` with an :class:`~controllers.safety.FMUModel` (a second FMU instance: reset +
  step) and the scaled-margin test;
- pieces: ``CISPPO.act`` alone, the check alone;
- naive: SB3's ``model.predict(obs, deterministic=True)`` plus ``CasadiModel.step`` (CVODES) and
  ``Polytope.contains`` — what one would write first;
- baseline (with ``--baseline``): another version of the safe step's three modules —
  ``controllers/supervisor/algorithm.py`` (``controllers/supervisor.py`` before the package; the
  package's other modules are today's), ``controllers/safety/nominal.py`` and
  ``controllers/ppo.py`` — on the same workload, with its own agent, check and plant, interleaved
  with ours: a before/after in one run (``base act`` and ``base check`` are its pieces).
  ``--baseline HEAD`` takes them from a git revision (``git show``, read only), a directory takes
  those of the three it holds, a ``.py`` file is the supervisor's module alone; a module not given
  is today's. Both start from the same agent, so their decisions must agree step for step
  (printed).

Besides the mean per counted step (the target's measure) it prints the median of the single steps,
which a busy machine's preemptions move much less, and the load average before and after (the
machine may be shared: compare the same-run ratios, not numbers of different runs).

Target: ours <= 50 µs per safe step. Workload: short closed-loop episodes (20 steps) on
the FMU from starts where a freshly initialized PPO agent's action is safe, inside a band-shaped
CIS polytope (a fixed stand-in for the computed one); only the supervisor's (or the naive
path's) time is counted, not the plant's steps. Online the next state is the bits the model
instance already holds, so the check steps on without a reset (see ``FMUModel``).
It prints; it asserts nothing (timings on shared machines are noisy: compare the ratios).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path
from types import ModuleType

import numpy as np

from controllers.ppo import CISPPO
from controllers.safety import FMUModel, NominalCheck
from controllers.supervisor import SafetySupervisor
from plantsim.cstr import CSTR_SPEC
from plantsim.fmu_plant import cstr_plant
from plantsim.model import cstr_model
from plantsim.sets import Polytope
from plantsim.transitions import scale_state


def band() -> Polytope:
    """A band across X shaped like the CSTR's CIS (c_A between two lines in T)."""
    A = [[1.0, 0.0345], [-1.0, -0.0278], [0.0, 1.0], [0.0, -1.0]]
    b = [0.9 + 0.0345 * 345.0, -(0.39 + 0.0278 * 345.0), 355.0, -345.0]
    return Polytope(A, b)


class _Backup:
    def backup_input(self, x):
        return np.array([300.0])


_MODULES = {
    "nominal": ("safety/nominal.py", "safety.py"),
    "ppo": ("ppo.py",),
    "supervisor": ("supervisor/algorithm.py", "supervisor.py"),
}
"""The safe step's modules, by their paths in ``controllers/`` (in import order; the module of a
revision before the ``controllers/safety/`` or ``controllers/supervisor/`` package second), as
``--baseline`` swaps them."""


def _load_module(name: str, path: Path) -> ModuleType:
    """A module from a file, under its own name (beside ``controllers.<name>``)."""
    spec = importlib.util.spec_from_file_location(f"_baseline_{name}", path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"--baseline: {path} is not a Python file")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up
    spec.loader.exec_module(mod)
    return mod


def _baseline_modules(src: str, tmp: Path) -> dict[str, ModuleType]:
    """The baseline's versions of :data:`_MODULES` (see the module docstring); today's module
    for one ``src`` does not hold."""
    from unittest import mock

    import controllers.ppo
    import controllers.safety.nominal
    import controllers.supervisor

    today = {
        "nominal": controllers.safety.nominal,
        "ppo": controllers.ppo,
        "supervisor": controllers.supervisor,
    }
    path = Path(src)
    files: dict[str, Path] = {}
    if path.is_file():
        files["supervisor"] = path
    elif path.is_dir():
        for n, paths in _MODULES.items():
            held = [path / Path(f).name for f in paths if (path / Path(f).name).is_file()]
            if held:
                files[n] = held[0]
        if not files:
            names = [Path(f).name for paths in _MODULES.values() for f in paths]
            raise SystemExit(f"--baseline {src}: the folder holds none of {names}")
    else:  # a git revision
        root = Path(__file__).resolve().parent.parent
        for n, paths in _MODULES.items():
            for f in paths:
                shown = subprocess.run(
                    ["git", "show", f"{src}:controllers/{f}"],
                    cwd=root,
                    capture_output=True,
                    text=True,
                )
                if shown.returncode == 0:
                    break
            if shown.returncode != 0:
                raise SystemExit(
                    f"--baseline {src}: not a file, a folder or a git revision holding "
                    f"controllers/{paths[0]} ({shown.stderr.strip()})"
                )
            files[n] = tmp / f"{n}.py"
            files[n].write_text(shown.stdout)
    # the baseline's check module registers nothing: ours stays the registered "nominal"; an
    # older revision imports the transition rules' names from plantsim.envs, where they were
    import plantsim.envs
    import plantsim.transitions

    moved = {
        n: getattr(plantsim.transitions, n)
        for n in plantsim.transitions.__all__
        if not hasattr(plantsim.envs, n)
    }
    with (
        mock.patch("controllers.safety.registry.register_check"),
        mock.patch.multiple(plantsim.envs, create=True, **moved),
    ):
        return {n: _load_module(n, files[n]) if n in files else today[n] for n in _MODULES}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer steps (a smoke run)")
    ap.add_argument("--rounds", type=int, default=None, help="interleaved rounds (median)")
    ap.add_argument(
        "--baseline",
        default=None,
        metavar="REV|DIR|FILE",
        help="another version of supervisor/algorithm.py, safety/nominal.py and ppo.py to time "
        "beside ours: a git revision (e.g. HEAD), a folder holding them, or the supervisor's "
        "module alone",
    )
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", RuntimeWarning)  # states leaving the stand-in band
    load_before = os.getloadavg()
    base: dict[str, ModuleType] | None = None
    if args.baseline is not None:  # first: a bad --baseline fails before any work
        with tempfile.TemporaryDirectory() as tmp:
            base = _baseline_modules(args.baseline, Path(tmp))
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
    if base is not None:
        # the same workload from the same start: its own agent (the updates at unsafe steps
        # change it), check (its model instance's state) and plant
        b_agent = base["ppo"].CISPPO(None, CSTR_SPEC)
        b_safety = base["nominal"]
        b_check = b_safety.NominalCheck(b_safety.FMUModel(cstr_plant(allow_outside=True)), R)
        b_sup = base["supervisor"].SafetySupervisor(b_check, b_agent, _Backup())
        b_plant = cstr_plant()
        paths["baseline"] = lambda: supervised(b_sup, "baseline", b_plant)
        # its pieces, on its own objects (as ours: the supervisor's agent and check)
        paths["base act"] = lambda: loop(lambda x: (b_agent.act(x), True), "base act")

        def base_check_only() -> float:
            u = np.array([300.0])

            def f(x):
                b_check.check(x, u)
                return u, True

            return loop(f, "base check")

        paths["base check"] = base_check_only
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
    print(f"naive / ours = {med['naive'] / med['ours']:.1f}x")
    one = {k: statistics.median(v) for k, v in single.items()}
    rest = one["ours"] - one["act only"] - one["check only"]
    print(f"ours - act - check = {rest:.1f} µs (single-step medians: the supervisor's own work")
    print("  plus what running it between act and check costs them, e.g. in the caches)")
    if args.baseline is not None:
        same = trace["ours"] == trace["baseline"]
        print(f"baseline ({args.baseline}) / ours, same run:")
        for b, o in (("baseline", "ours"), ("base act", "act only"), ("base check", "check only")):
            print(
                f"  {b:<10} / {o:<10} = {med[b] / med[o]:.2f}x (mean), "
                f"{one[b] / one[o]:.2f}x (single-step median)"
            )
        print(f"  same decisions at every step: {'yes' if same else 'NO'}")
    target = 50.0
    print(
        f"TARGET: ours <= {target:.0f} µs per safe step (mean): {med['ours']:.1f} µs "
        f"-> {'met' if med['ours'] <= target else 'NOT met'}"
    )
    load_after = os.getloadavg()
    print(
        "load average (1, 5, 15 min): before "
        + ", ".join(f"{v:.2f}" for v in load_before)
        + "; after "
        + ", ".join(f"{v:.2f}" for v in load_after)
        + f" ({os.cpu_count()} cores)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
