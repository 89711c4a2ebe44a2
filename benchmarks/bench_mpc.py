"""Time per step of the economic MPC (controllers/mpc.py) for N = 10, 20, 40, beside the RL agent's.

    python benchmarks/bench_mpc.py [--quick] [--set-file results/sets/cis.json] [--shooting]
                                   [--rcis-file results/sets/rcis.json] [--agent DIR]

Workload: closed-loop episodes on the CSTR FMU from the corners of the CIS polytope (pulled 5%
towards its centre) and random states in it, ``steps`` steps each, with the paper's economic
objective; only ``EconomicMPC.act`` is timed (IPOPT solve, CVODES verification of the first
input, bookkeeping), not the plant. Without ``--set-file`` a small certified CIS is computed first
(64×64 cells, about 2 s; its economic optimum is the paper's ``x_s = [0.4129, 355.0]``).

Per horizon it prints: the median and 95th percentile of ms per act, the first (cold-started)
act of each episode separately, IPOPT iterations (median warm / cold), how many acts fell back
(shifted plan, backup), the mean L_e per episode (Σ 100 (1 - c_A) V, paper Sec. 6.4) and the
mean distance of the final state from the economic optimum over the set (scaled). With
``--shooting`` it also times the multiple-shooting transcription (CVODES inside IPOPT; ~40x
slower, so over fewer steps).

**Agent beside MPC** (issue: "the MPC's time per step beside the RL agent's, in one run"): on the
robust CIS R_r (``--rcis-file``, or a small RCIS computed first), the same initial states and the
same seeded uniform disturbance draws, it runs (a) the economic MPC (N = 10, states in R_r) alone
and (b) the RL agent under the Safety Supervisor with the closed-form worst-case check — the
paper's online robust setup. Per step it times what each controller costs the loop: MPC = one
``act``; agent = the policy's ``act`` plus the supervisor's ``certify`` (the worst-case check, and
the online updates and fallbacks where a proposal is unsafe). It prints the median and p95 of
both, the median over safe steps only (policy + one check), and the ratio MPC / agent. With
``--agent`` it loads a trained agent (e.g. ``results/objectives/paper/runs/agent-economic``);
without, it uses an untrained agent with the paper's network — the same cost per safe step, but
more unsafe proposals, hence more updates (counted in the output).

It prints; it asserts nothing (timings on shared machines are noisy).
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

from controllers.closed_loop import run_closed_loop
from controllers.mpc import EconomicMPC, MPCConfig
from plantsim.economics import cstr_economic_steady_state
from plantsim.fmu_plant import cstr_plant
from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    FitConfig,
    compute_invariant_set,
    load_invariant_set,
)
from plantsim.model import cstr_model


def starts(R: Any, n_random: int, seed: int = 0) -> np.ndarray:
    """Corners of ``R`` pulled 5% towards its Chebyshev centre, plus uniform random states."""
    c, _ = R.chebyshev_center()
    corners = c + 0.95 * (R.vertices() - c)
    return np.vstack([corners, R.sample(np.random.default_rng(seed), n_random)])


def run(mpc: EconomicMPC, x0s: np.ndarray, steps: int, x_s: np.ndarray) -> dict[str, Any]:
    plant = cstr_plant()
    le, dist = [], []
    for x0 in x0s:
        mpc.reset()
        tr = run_closed_loop(plant, mpc, x0, steps)
        le.append(float(np.sum(100.0 * (1.0 - tr.x[1:, 0]) * 100.0)))
        dist.append(float(np.max(np.abs(tr.x[-1] - x_s) / plant.spec.X.width)))
    recs = mpc.records
    warm = np.array([r.act_time for r in recs if r.warm]) * 1e3
    cold = np.array([r.act_time for r in recs if not r.warm]) * 1e3
    every = np.array([r.act_time for r in recs]) * 1e3
    return {
        "acts": len(recs),
        "median": float(np.median(every)),
        "p95": float(np.percentile(every, 95)),
        "warm_median": float(np.median(warm)) if len(warm) else float("nan"),
        "cold_median": float(np.median(cold)) if len(cold) else float("nan"),
        "it_warm": float(np.median([r.iterations for r in recs if r.warm] or [np.nan])),
        "it_cold": float(np.median([r.iterations for r in recs if not r.warm] or [np.nan])),
        "fallbacks": sum(r.source != "mpc" for r in recs),
        "L_e": float(np.mean(le)),
        "dist": float(np.mean(dist)),
    }


class _TimedPolicy:
    """The agent as the loop's controller, recording the wall time of every ``act``."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent
        self.times: list[float] = []

    def act(self, x: Any) -> Any:
        t0 = time.perf_counter()
        u = self.agent.act(x)
        self.times.append(time.perf_counter() - t0)
        return u


def agent_beside_mpc(rcis: Any, agent: Any, x0s: np.ndarray, steps: int) -> dict[str, Any]:
    """Per-step cost of MPC alone and of agent + supervisor on the same episodes and w draws."""
    from controllers.lqr import LQRController
    from controllers.safety import make_check
    from controllers.supervisor import SafetySupervisor
    from plantsim.cstr import CSTR_SPEC
    from plantsim.disturbance import UniformDisturbance
    from plantsim.plant_config import resolve_plant

    Rr = rcis.polytope
    model = cstr_model()
    plant = cstr_plant()
    dist = UniformDisturbance(CSTR_SPEC.W)
    mpc = EconomicMPC(model, Rr, MPCConfig(horizon=10), backup=rcis)
    for e, x0 in enumerate(x0s):
        mpc.reset()
        run_closed_loop(plant, mpc, x0, steps, disturbance=dist, rng=np.random.default_rng([7, e]))
    t_mpc = np.array([r.act_time for r in mpc.records])
    sup = SafetySupervisor(
        make_check("closed-form", Rr, plant=resolve_plant()),
        agent,
        rcis,
        backup_controller=LQRController(model),
    )
    policy = _TimedPolicy(agent)
    total, safe, updates = [], [], 0
    for e, x0 in enumerate(x0s):
        n0 = len(policy.times)
        tr = run_closed_loop(
            plant, policy, x0, steps, supervisor=sup, disturbance=dist,
            rng=np.random.default_rng([7, e]),
        )  # fmt: skip
        for t_act, d in zip(policy.times[n0:], tr.decisions, strict=True):
            total.append(t_act + d.seconds)
            updates += d.updates
            if d.source == "agent" and d.updates == 0:
                safe.append(t_act + d.seconds)
    t_agent, t_safe = np.array(total), np.array(safe)
    return {
        "mpc_median": float(np.median(t_mpc)),
        "mpc_p95": float(np.percentile(t_mpc, 95)),
        "agent_median": float(np.median(t_agent)),
        "agent_p95": float(np.percentile(t_agent, 95)),
        "agent_mean": float(np.mean(t_agent)),
        "safe_median": float(np.median(t_safe)) if len(t_safe) else float("nan"),
        "steps": len(t_agent),
        "safe_steps": len(t_safe),
        "updates": updates,
    }


def _rcis_and_agent(args: argparse.Namespace) -> tuple[Any, Any, str]:
    from controllers.ppo import CISPPO
    from controllers.ppo_config import PPOConfig
    from plantsim.cstr import CSTR_SPEC

    if args.rcis_file:
        rcis, where = load_invariant_set(args.rcis_file), args.rcis_file
    else:
        t0 = time.perf_counter()
        cfg = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
        rcis = compute_invariant_set(
            CSTREnclosureModel(), cfg, FitConfig(n_directions=16), robust=True
        )
        where = f"computed 64x64 RCIS ({time.perf_counter() - t0:.1f} s)"
    if args.agent:
        return rcis, CISPPO.load(args.agent, CSTR_SPEC), f"{where}; agent {args.agent}"
    return rcis, CISPPO(None, CSTR_SPEC, PPOConfig()), f"{where}; untrained agent (paper network)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes and steps (a smoke run)")
    ap.add_argument(
        "--set-file", default=None, help="a CIS/RCIS file (default: compute a small CIS)"
    )
    ap.add_argument("--shooting", action="store_true", help="also time multiple shooting")
    ap.add_argument("--rcis-file", default=None, help="RCIS for agent vs MPC (default: compute)")
    ap.add_argument("--agent", default=None, help="a saved CISPPO folder (default: untrained)")
    args = ap.parse_args(argv)
    if args.set_file:
        R = load_invariant_set(args.set_file).polytope
        where = args.set_file
    else:
        t0 = time.perf_counter()
        cfg = CISConfig(n_cells=(64, 64), n_inputs=(31,), substeps=4, outer=False)
        R = compute_invariant_set(CSTREnclosureModel(), cfg, FitConfig(n_directions=16)).polytope
        where = f"computed 64x64 CIS ({time.perf_counter() - t0:.1f} s)"
    x_s = cstr_economic_steady_state(R).x
    n_random, steps = (1, 20) if args.quick else (4, 50)
    x0s = starts(R, n_random)
    model = cstr_model()
    print(f"economic MPC, set: {where}; {len(x0s)} episodes x {steps} steps; x_s = {x_s.round(4)}")
    header = (
        f"  {'transcription':<13} {'N':>3} {'ms/act':>7} {'p95':>6} {'warm':>6} {'cold':>6} "
        f"{'it w/c':>7} {'fallb':>5} {'L_e/episode':>11} {'|x_K - x_s|':>11}"
    )
    print(header)
    cases = [("collocation", n, steps) for n in (10, 20, 40)]
    if args.shooting:
        cases += [("shooting", n, 5 if args.quick else 10) for n in (10, 20)]
    for transcription, N, k in cases:
        mpc = EconomicMPC(model, R, MPCConfig(horizon=N, transcription=transcription))
        r = run(mpc, x0s[: 2 if transcription == "shooting" else None], k, x_s)
        print(
            f"  {transcription:<13} {N:>3} {r['median']:>7.1f} {r['p95']:>6.1f} "
            f"{r['warm_median']:>6.1f} {r['cold_median']:>6.1f} "
            f"{r['it_warm']:>3.0f}/{r['it_cold']:<3.0f} {r['fallbacks']:>5d} {r['L_e']:>11.0f} "
            f"{r['dist']:>11.1e}"
        )
    print("  (ms per act: median over all acts; warm/cold: warm-started acts / first acts)")

    rcis, agent, where = _rcis_and_agent(args)
    x0r = starts(rcis.polytope, n_random)
    r = agent_beside_mpc(rcis, agent, x0r, steps)
    print(f"\nagent + supervisor (closed-form check) vs economic MPC (N = 10) on R_r: {where}")
    print(f"  {len(x0r)} episodes x {steps} steps, the same seeded uniform w for both")
    print(f"  {'controller':<30} {'median ms':>9} {'p95 ms':>7}")
    print(
        f"  {'economic MPC, one act':<30} {r['mpc_median'] * 1e3:>9.3f} {r['mpc_p95'] * 1e3:>7.3f}"
    )
    print(
        f"  {'agent act + certify, all':<30} {r['agent_median'] * 1e3:>9.3f} "
        f"{r['agent_p95'] * 1e3:>7.3f}   (mean {r['agent_mean'] * 1e3:.3f} ms; "
        f"{r['updates']} online updates)"
    )
    print(
        f"  {'agent act + certify, safe':<30} {r['safe_median'] * 1e3:>9.3f} {'':>7}   "
        f"({r['safe_steps']} of {r['steps']} steps)"
    )
    print(
        f"  ratio MPC / agent: {r['mpc_median'] / r['agent_median']:.1f}x (median), "
        f"{r['mpc_p95'] / r['agent_p95']:.1f}x (p95)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
