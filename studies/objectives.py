"""Control objectives (paper Sec. 3.3, 6.4, Table 4, Fig. 9) and an economic MPC baseline.

Agents are trained offline on the RCIS ``R_r`` (initial states, reward, reset: the robust offline
setup) with ``r1`` replaced by an objective of :mod:`plantsim.rewards` — by default the
paper's three: ``regular`` (eq. 28's constant), ``economic`` (``l_e = 100 (1 - c_A) V``) and
``economic-zone`` (``l_e + l_z``, zone 348-352 K). Each then runs online under the robust Safety
Supervisor (by default the sound worst-case check, the one whose "stays in R_r" is a guarantee;
``check = "closed-form"`` is the paper's linearized method, the MILP's decisions — tested —, which
can rate an input safe that a true worst-case w pushes out of R_r) from
the same ``episodes`` initial states in ``R_r`` with the same uniform disturbance sequences
(paired), learning online with its own objective. The economic MPC
(:class:`controllers.mpc.EconomicMPC`) runs on the same episodes, alone (nominal constraints, as
an engineer would first write it) and under the same supervisor (``max_itr = 0``).

Per episode ``L_e = Σ_{k=1}^{200} 100 (1 - c_A,k) V`` (paper Sec. 6.4). Reported in
``results.json``: episodes leaving ``R_r`` per controller (paper: 0), mean/std of ``L_e`` beside
Table 4, the paired comparison (in how many episodes each agent beats ``regular``), steps outside
the zone, the steady-state neighbourhood each settles in (mean of the last 50 states) against the
economic optimum over ``R_r``, time per step (median, p95), the input movement and settling
(``movement``, :mod:`controllers.movement`: mean and largest ``|Δu|`` per step, the share of
steps at a bound of U, each state's peak-to-peak in an episode's last quarter). The ``r2`` of
each objective is checked over ``R_r`` (``min r1 > r2``, paper Sec. 3.3) and, where the paper's
``-1,000`` leaves less than 500 of slack, lowered as :func:`plantsim.rewards.suggest_r2` says —
recorded.
Figures: ``fig9_states.png`` (economic vs economic-zone from one state, zone band, optimum),
``inputs.png``, ``le_per_episode.png``. CSVs: ``episodes.csv``, ``trajectories_fig9.csv``.

**Any plant.** ``plant`` (``--plant``, ``--fmu``, ``--param``, ``--binding``) runs the study on
another plant, with its results under ``results/plants/<label>/`` and its own RCIS (a set of
another plant is refused). What is the plant's: the economic stage cost ``l_e`` — of the
economic objectives, of the MPC and of the reported ``L_e`` — is its definition's
:class:`~plantsim.plants.base.EconomicCost` (the CSTR's ``100 (1 - c_A) V``; Van de Vusse's
production rate of B, ``1000 D c_B``), the zone of ``zone`` / ``economic-zone`` (unless the
objective's config gives one) its :class:`~plantsim.plants.base.ZoneSpec`, the economic optimum
over ``R_r`` the NLP of :func:`plantsim.economics.plant_economic_steady_state` (the CSTR keeps
its closed-form starts). A plant without an economic cost is refused before any training, with
the plant and what it lacks named. The supervisor's check, the LQR backup and the models are
the plant's (:func:`controllers.safety.make_check`; the CSTR keeps its fast paths and its
numbers).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from controllers.closed_loop import Trajectory, run_closed_loop
from controllers.movement import episode_columns, rows_summary
from controllers.online import episode_row, run_online
from controllers.plant_models import backup_lqr, controller_model, is_cstr, model_plant
from controllers.ppo_config import PPOConfig
from controllers.safety import make_check
from controllers.supervisor import SafetySupervisor, SupervisorConfig
from controllers.training import TRAINERS, check_trainer, plant_args, task_plant
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.cstr import CSTR_SPEC
from plantsim.disturbance import UniformDisturbance
from plantsim.env_config import EnvConfig
from plantsim.io import seal, write_csv_atomic, write_json_atomic
from plantsim.plant_config import PlantConfig, ResolvedPlant, resolve_plant
from plantsim.rewards import ObjectiveConfig, check_objective, suggest_r2
from plantsim.set_files import file_digest
from plantsim.sweep import Task, make_backend, run_sweep, sweep_task
from studies.common import (
    check_episode_steps,
    check_study_basics,
    sample_std,
)
from studies.online_robust import _load_rcis
from studies.paper import PAPER
from studies.study import Study

if TYPE_CHECKING:
    from controllers.ppo import CISPPO

__all__ = [
    "Objectives",
    "ObjectivesConfig",
    "PAPER_TABLE_4",
    "main",
    "train_objective_agent",
    "train_objective_agents",
]

STUDY = "objectives"
PAPER_TABLE_4 = PAPER["table4"].value
"""Paper Table 4: mean L_e over 500 online episodes (RCIS agents, MILP supervisor)."""
PAPER_FIG_9 = PAPER["fig9"].value
"""Paper Sec. 6.4: L_e of the two agents of Fig. 9 from one initial state."""
ZONE_K = (348.0, 352.0)
"""The paper's temperature zone (K): the CSTR's :class:`~plantsim.plants.base.ZoneSpec`."""
_R2_SLACK = 500.0


def _default_agents() -> tuple[ObjectiveConfig, ...]:
    return (
        ObjectiveConfig("regular"),
        ObjectiveConfig("economic"),
        ObjectiveConfig("economic-zone"),
    )


@dataclass(frozen=True)
class ObjectivesConfig:
    """The objectives study; presets in ``studies/presets/objectives/``."""

    preset: str = "default"
    """Name of the result folder ``<out>/objectives/<preset>``."""
    agents: tuple[ObjectiveConfig, ...] = field(default_factory=_default_agents)
    """One agent per objective (names must differ); ``set-point`` and ``zone`` work too."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """Offline training of every agent (paper: 10,000 episodes); one seed for all (paired)."""
    episodes: int = 500
    """Online episodes per controller (paper: 500)."""
    episode_steps: int = 200
    """Steps per episode (paper: 200)."""
    seed: int = 1
    """Seed of the online initial states (uniform in R_r)."""
    disturbance_seed: int = 7
    """Seed of the uniform disturbance sequences (episode ``e`` uses ``[seed, e]``)."""
    check: str = "sound"
    """The supervisor's worst-case check (see :mod:`studies.online_robust`): ``"sound"`` (the
    guarantee), or the paper's linearized ``"closed-form"`` / ``"milp"`` (not a guarantee)."""
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    """Algorithm 2 and its online update."""
    mpc: bool = True
    """Also run the economic MPC on the same episodes (alone and under the supervisor)."""
    mpc_horizon: int = 10
    """MPC horizon (sampling periods); 10, 20 and 40 gave the same plans here (bench_mpc.py)."""
    set_file: str = "results/sets/rcis.json"
    """The RCIS set file."""
    chunk: int = 100
    """Online episodes between two saved states."""
    out: str = "results"
    """Results root."""
    workers: int = 0
    """Parallel training processes; 0 = one per core."""
    trainer: str = field(default="batched", metadata={"choices": TRAINERS})
    """``"batched"``: all agents trained together in one process (one BatchedPPO, agent ``j`` on
    its own objective's env; :func:`train_objective_agents`); ``"sb3"``: one process per agent
    (CISPPO; :func:`train_objective_agent`). The same algorithm (see docs/results.md)."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    """The plant (the paper's CSTR by default): it must have an economic stage cost
    (``PlantDefinition.economic``); the RCIS must be this plant's."""

    def __post_init__(self) -> None:
        check_study_basics(self.preset, 1, self.seed, self.workers)
        check_trainer(self.trainer, 1)
        names = [a.name for a in self.agents]
        if not names or len(set(names)) != len(names):
            raise ConfigError(f"ObjectivesConfig.agents must be distinct objectives, got {names}")
        for name in ("episodes", "episode_steps", "chunk", "mpc_horizon"):
            if getattr(self, name) < 1:
                raise ConfigError(
                    f"ObjectivesConfig.{name} must be >= 1, got {getattr(self, name)}"
                )
        check_episode_steps(study=self.episode_steps, ppo=self.ppo)

    @property
    def folder(self) -> Path:
        """Where this study's results go."""
        return Path(self.out) / STUDY / self.preset


def _le(traj: Trajectory, rp: ResolvedPlant | None = None) -> float:
    """Paper Sec. 6.4: ``L_e = Σ_{k=1}^{K} l_e(x_k, u_{k-1})`` over the episode, with the plant's
    economic cost (the CSTR's ``100 (1 - c_A,k) V``)."""
    defn = (rp or resolve_plant()).definition
    return float(np.sum(defn.economic_numpy(traj.x[1:], traj.u_applied)))


def _settled_keys(rp: ResolvedPlant) -> list[str]:
    """The columns of the settled state (CSTR: ``cA_settled``, ``T_settled``)."""
    return [f"{n}_settled" for n in rp.spec.state_names]


def _row_extra_for(rp: ResolvedPlant) -> Any:
    """Per episode: ``L_e``, steps outside the plant's zone (None without one), the mean of the
    last 50 states."""
    zone = rp.definition.zone
    keys = _settled_keys(rp)

    def extra(traj: Trajectory) -> dict[str, Any]:
        tail = traj.x[-50:]
        outside = None if zone is None else int(np.sum(~zone.contains(traj.x[1:])))
        return {
            "L_e": _le(traj, rp),
            "steps_outside_zone": outside,
            **{k: float(tail[:, i].mean()) for i, k in enumerate(keys)},
        }

    return extra


def require_economics(rp: ResolvedPlant) -> None:
    """Refuse a plant without an economic stage cost, before any work.

    Raises:
        ConfigError: naming the plant and what it lacks.
    """
    if rp.definition.economic is None:
        raise ConfigError(
            f"the objectives study needs the plant's economic stage cost, and plant "
            f"{rp.name!r} has none (PlantDefinition.economic is None): it is the L_e every "
            "controller is scored by, the economic objectives' r1 and the MPC's objective. "
            "Give the definition economic=EconomicCost(fn=...) (plantsim.plants.base; the "
            "CSTR's and Van de Vusse's are examples)"
        )


def _env_for(
    obj: ObjectiveConfig, Rr: Any, episode_steps: int, rp: ResolvedPlant | None = None
) -> tuple[EnvConfig, dict]:
    """The objective's env on R_r, with ``r2`` lowered only where ``min r1 > r2`` is tight."""
    spec, defn = _spec_defn(rp)
    r1 = obj.build(spec, plant=defn)
    base = EnvConfig(episode_steps=episode_steps)
    chk = check_objective(r1, Rr, spec, base.r2, raise_on_failure=False)
    slack = float(chk.min_r1 - base.r2)
    r2 = base.r2
    if slack < _R2_SLACK:
        r2 = float(suggest_r2(r1, Rr, spec, r2=base.r2, margin=_R2_SLACK))
    # EnvConfig's own check compares its constant r1 with r2: keep it above the new r2
    env = replace(base, r2=r2, r1=max(base.r1, r2 + 1.0))
    return env, {"min_r1": float(chk.min_r1), "paper_r2": base.r2, "r2": r2, "slack": slack}


def _spec_defn(rp: ResolvedPlant | None) -> tuple[Any, Any]:
    """The spec and the definition objectives are built for (the paper's CSTR if None)."""
    rp = rp or resolve_plant()
    return rp.spec, rp.definition


def _batch(rp: ResolvedPlant, n: int) -> Any:
    """``n`` FMU instances of the plant (the CSTR's own constructor for the paper's CSTR)."""
    if rp.config.is_default:
        from plantsim.fmu_plant import cstr_batch

        return cstr_batch(n)
    return rp.batch(n)


def _load_rcis_checked(args: dict[str, Any]) -> Any:
    from plantsim.invariance import load_set

    if "plant" in args:  # another plant than the paper's CSTR: refused unless it is its RCIS
        rcis = task_plant(args).load_set(args["set_file"], robust=True)
    else:
        rcis = load_set(args["set_file"], CSTR_SPEC, robust=True)
    if file_digest(args["set_file"]) != args["set_digest"]:
        raise ConfigError(f"set file {args['set_file']} changed since the sweep was planned")
    return rcis


@sweep_task("studies.objectives:train_objective_agents")
def train_objective_agents(args: dict[str, Any], progress: Any) -> dict[str, Any]:
    """All agents of the study trained together by one BatchedPPO (a :mod:`plantsim.sweep` task).

    ``args``: ``ppo`` (one seed for all: paired), ``agents`` (per agent ``objective``, ``env``,
    ``agent_dir``), ``set_file`` + ``set_digest``. Agent ``j`` trains on its own
    :class:`~plantsim.envs.CISVecEnv` (its objective as ``r1``, its ``env``) — the envs side by
    side in one :class:`~controllers.batched.ConcatVecEnv` — so it equals the agent trained
    alone on that env (bit for bit; ``tests/studies/test_objectives_training.py``), i.e. SB3's PPO
    for that objective to float32 rounding.

    Returns:
        ``{"agents": [...]}``, per agent as :func:`train_objective_agent` returns, plus ``name``
        and ``trained_together`` (the objectives of this task); ``seconds_train`` is shared.
    """
    from controllers.batched import BatchedPPO, ConcatVecEnv
    from plantsim.envs import CISVecEnv

    ppo = from_dict(PPOConfig, args["ppo"])
    agents = list(args["agents"])
    if not agents:
        raise ConfigError("train_objective_agents needs at least one agent, got none")
    rp = task_plant(args)
    rcis = _load_rcis_checked(args)
    objs = [from_dict(ObjectiveConfig, a["objective"]) for a in agents]
    parts = [
        CISVecEnv(
            _batch(rp, ppo.n_envs),
            rcis.polytope,
            from_dict(EnvConfig, a["env"]),
            reward_in=obj.build(rp.spec, plant=rp.definition),
        )
        for a, obj in zip(agents, objs, strict=True)
    ]
    trainer = BatchedPPO(ConcatVecEnv(parts), rp.spec, ppo, [ppo.seed] * len(agents))
    t0 = time.perf_counter()
    trainer.train(ppo.episodes, on_episodes=progress)
    seconds = time.perf_counter() - t0
    out = []
    for j, a in enumerate(agents):
        agent = trainer.agent(j)
        agent.save(a["agent_dir"])
        out.append(
            {
                "name": objs[j].name,
                "seconds_train": seconds,
                "final_mean_score_100": float(np.mean(trainer.episode_scores[j][-100:])),
                "policy_digest": agent.parameters_digest(),
                "trained_together": [o.name for o in objs],
            }
        )
    return {"agents": out}


@sweep_task("studies.objectives:train_objective_agent")  # the stable name in result files
def train_objective_agent(args: dict[str, Any], progress: Any) -> dict[str, Any]:
    """One agent with one objective on R_r (a :mod:`plantsim.sweep` task)."""
    from controllers.ppo import CISPPO
    from plantsim.envs import CISVecEnv

    ppo = from_dict(PPOConfig, args["ppo"])
    env = from_dict(EnvConfig, args["env"])
    obj = from_dict(ObjectiveConfig, args["objective"])
    rp = task_plant(args)
    rcis = _load_rcis_checked(args)
    r1 = obj.build(rp.spec, plant=rp.definition)
    venv = CISVecEnv(_batch(rp, ppo.n_envs), rcis.polytope, env, reward_in=r1)
    agent = CISPPO(venv, rp.spec, ppo)
    t0 = time.perf_counter()
    agent.train(ppo.episodes, on_episodes=progress)
    agent.save(args["agent_dir"])
    scores = np.asarray(agent.episode_scores)
    return {
        "seconds_train": time.perf_counter() - t0,
        "final_mean_score_100": float(scores[-100:].mean()),
        "policy_digest": agent.parameters_digest(),
    }


def _train_agents(
    cfg: ObjectivesConfig, envs: dict[str, Any], digest: str, folder: Path
) -> dict[str, dict[str, Any]]:
    """Train (or reuse) every agent through the sweep; per objective name, its training result.

    ``trainer="batched"``: one task ``agents-batched`` (:func:`train_objective_agents`);
    ``"sb3"``: one task ``agent-<name>`` per agent (:func:`train_objective_agent`). Either way
    agent ``<name>`` is saved in ``runs/agent-<name>``.
    """
    per_agent = {
        a.name: {
            "objective": to_dict(a),
            "env": to_dict(envs[a.name][0]),
            "agent_dir": str(folder / "runs" / f"agent-{a.name}"),
        }
        for a in cfg.agents
    }
    shared = {
        "ppo": to_dict(cfg.ppo), "set_file": str(cfg.set_file), "set_digest": digest,
        **plant_args(cfg.plant),
    }  # fmt: skip
    if cfg.trainer == "batched":
        task = Task(
            "agents-batched",
            "studies.objectives:train_objective_agents",
            {**shared, "agents": list(per_agent.values())},
            units=cfg.ppo.episodes * len(cfg.agents),
        )
        sweep = run_sweep([task], folder, make_backend(cfg.workers), desc=f"{STUDY} training")
        return {r["name"]: r for r in sweep.results[task.key]["agents"]}
    tasks = [
        Task(
            key=f"agent-{name}",
            fn="studies.objectives:train_objective_agent",
            args={
                "ppo": shared["ppo"],
                "env": a["env"],
                "objective": a["objective"],
                "set_file": shared["set_file"],
                "set_digest": digest,
                "agent_dir": a["agent_dir"],
                **plant_args(cfg.plant),
            },
            units=cfg.ppo.episodes,
        )
        for name, a in per_agent.items()
    ]
    sweep = run_sweep(tasks, folder, make_backend(cfg.workers), desc=f"{STUDY} training")
    return {name: sweep.results[f"agent-{name}"] for name in per_agent}


class _Fixed:
    """A controller as an agent that never learns (the supervisor's ``max_itr = 0`` path)."""

    def __init__(self, controller: Any) -> None:
        self.c = controller

    def act(self, x: Any) -> Any:
        return self.c.act(x)

    def sample(self, x: Any, n: int, rng: Any) -> Any:
        raise RuntimeError("a fixed controller has no stochastic policy (use max_itr = 0)")

    def online_update(self, *a: Any, **k: Any) -> dict[str, float]:
        raise RuntimeError("a fixed controller is not updated (use max_itr = 0)")


def _key_config(cfg: ObjectivesConfig) -> dict[str, Any]:
    """The config in the online runs' resume keys."""
    return to_dict(cfg)


def _economic_optimum(rp: ResolvedPlant, Rr: Any) -> Any:
    """The economic steady state over ``R_r`` (paper eq. ss_opt): the CSTR's from its closed-form
    curve, any other plant's from the generic NLP."""
    from plantsim import economics

    if rp.config.is_default:
        return economics.cstr_economic_steady_state(Rr)
    if is_cstr(rp):
        from plantsim.cstr import CSTRParameters

        return economics.cstr_economic_steady_state(Rr, CSTRParameters(**rp.parameters), rp.spec)
    return economics.plant_economic_steady_state(rp.definition, Rr)


def main(config: ObjectivesConfig | None = None) -> Path:
    """Train (or reuse) the agents, run every controller online, write tables and figures."""
    from controllers.ppo import CISPPO

    cfg = config or ObjectivesConfig()
    t_start = time.perf_counter()
    rp = resolve_plant(cfg.plant)
    require_economics(rp)  # before anything: the study is about the plant's economics
    spec = rp.spec
    rcis = _load_rcis(cfg.set_file, rp)
    Rr = rcis.polytope
    # every objective built (and checked over R_r) before any training: a zone objective for a
    # plant without a zone fails here
    envs = {a.name: _env_for(a, Rr, cfg.episode_steps, rp) for a in cfg.agents}
    folder = cfg.folder
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "config.json", to_dict(cfg))
    digest = file_digest(cfg.set_file)
    trained = _train_agents(cfg, envs, digest, folder)
    x0 = np.asarray(Rr.sample(np.random.default_rng(cfg.seed), cfg.episodes), dtype=np.float64)
    W = spec.W

    def dist(e: int) -> tuple[Any, np.random.Generator]:
        return UniformDisturbance(W), np.random.default_rng([cfg.disturbance_seed, e])

    model = controller_model(rp)
    lqr = backup_lqr(rp)
    check = make_check(cfg.check, Rr, plant=rp)
    row_extra = _row_extra_for(rp)
    controllers: dict[str, Any] = {}
    for a in cfg.agents:
        env, r2 = envs[a.name]
        agent_dir = folder / "runs" / f"agent-{a.name}"
        offline = CISPPO.load(agent_dir, spec)
        r1 = a.build(spec, plant=rp.definition)

        def make(
            agent: CISPPO, env: EnvConfig = env, r1: Any = r1
        ) -> SafetySupervisor:  # fmt: skip
            return SafetySupervisor(
                check, agent, rcis, cfg.supervisor, backup_controller=lqr, env_config=env,
                reward_in=r1,
            )  # fmt: skip

        t0 = time.perf_counter()
        _, rows, stats = run_online(
            folder / "online" / a.name,
            {"config": _key_config(cfg), "agent": offline.parameters_digest(),
             "objective": a.name},
            agent_dir, make, x0, Rr, episode_steps=cfg.episode_steps, chunk=cfg.chunk,
            disturbance=dist, desc=f"online {a.name}", row_extra=row_extra, plant=rp,
        )  # fmt: skip
        controllers[a.name] = {
            "kind": "rl",
            "r2": r2,
            "training": trained[a.name],
            "rows": rows,
            "stats": stats,
            "wall_seconds": time.perf_counter() - t0,
        }
    if cfg.mpc:
        controllers.update(_run_mpc(cfg, rcis, x0, dist, lqr, check, model, rp))
    opt = _economic_optimum(rp, Rr)
    _write(folder, cfg, controllers, opt, x0, dist, rcis, t_start, rp)
    return folder


def _run_mpc(
    cfg: ObjectivesConfig, rcis: Any, x0: Any, dist: Any, lqr: Any, check: Any, model: Any,
    rp: ResolvedPlant | None = None,
) -> dict[str, Any]:  # fmt: skip
    """The economic MPC on the same episodes: alone, and under the supervisor (no learning)."""
    from controllers.mpc import EconomicMPC, MPCConfig
    from plantsim.progress import progress
    from plantsim.rewards import make_objective

    rp = rp or resolve_plant()
    # the paper's l_e for the paper's CSTR (as before); any other plant's its own
    objective = None if rp.config.is_default else make_objective("economic", plant=rp.definition)
    row_extra = _row_extra_for(rp)
    out: dict[str, Any] = {}
    plant = model_plant(rp)
    for name, supervised in (("mpc", False), ("mpc+supervisor", True)):
        mpc = EconomicMPC(model, rcis.polytope, MPCConfig(horizon=cfg.mpc_horizon), backup=rcis,
                          objective=objective)  # fmt: skip
        sup = None
        if supervised:
            sup = SafetySupervisor(
                check, _Fixed(mpc), rcis, replace(cfg.supervisor, max_itr=0),
                backup_controller=lqr,
            )  # fmt: skip
        rows, times = [], []
        t0 = time.perf_counter()
        for e in progress(range(len(x0)), desc=name, unit="ep", mininterval=1.0):
            mpc.reset()
            d, rng = dist(e)
            n0 = len(mpc.records)
            traj = run_closed_loop(plant, mpc, x0[e], cfg.episode_steps, supervisor=sup,
                                   disturbance=d, rng=rng)  # fmt: skip
            row = episode_row(e, traj, rcis.polytope) if sup else _plain_row(e, traj, rcis)
            row.update(row_extra(traj))
            rows.append(row)
            times.extend(r.act_time for r in mpc.records[n0:])
        out[name] = {
            "kind": "mpc",
            "rows": rows,
            "stats": mpc.stats(),
            "seconds_per_step": {
                "median": float(np.median(times)),
                "p95": float(np.percentile(times, 95)),
            },
            "wall_seconds": time.perf_counter() - t0,
        }
    return out


def _plain_row(e: int, traj: Trajectory, rcis: Any) -> dict[str, Any]:
    outside = ~np.asarray(rcis.polytope.contains(traj.x), dtype=bool)
    return {
        "episode": e,
        "left_R": int(outside.any()),
        "steps_outside_R": int(outside.sum()),
        **episode_columns(traj),
    }


def _write(
    folder: Path,
    cfg: ObjectivesConfig,
    controllers: dict[str, Any],
    opt: Any,
    x0: Any,
    dist: Any,
    rcis: Any,
    t_start: float,
    rp: ResolvedPlant | None = None,
) -> None:
    rp = rp or resolve_plant()
    paper = rp.config.is_default  # the paper's numbers are the CSTR's: none beside another's
    skeys = _settled_keys(rp)
    table: dict[str, Any] = {}
    le = {k: np.array([r["L_e"] for r in c["rows"]]) for k, c in controllers.items()}
    for k, c in controllers.items():
        rows = c["rows"]
        settled = np.array([[r[sk] for sk in skeys] for r in rows])
        zone_steps = [r["steps_outside_zone"] for r in rows]
        entry = {
            "episodes": len(rows),
            "episodes_left_R_r": int(sum(int(r["left_R"]) for r in rows)),
            "L_e_mean": float(le[k].mean()),
            "L_e_std": float(sample_std(le[k])),
            "steps_outside_zone_mean": (None if None in zone_steps else float(np.mean(zone_steps))),
            "settled_mean": settled.mean(axis=0).tolist(),
            "settled_std": sample_std(settled, axis=0).tolist(),
            "paper_L_e_mean": PAPER_TABLE_4.get(k) if paper else None,
            "wall_seconds": c["wall_seconds"],
            "movement": rows_summary(rows, rp.spec),
        }
        if "regular" in le and k != "regular":
            entry["episodes_beating_regular"] = int(np.sum(le[k] > le["regular"]))
        if c["kind"] == "rl":
            entry.update({"r2": c["r2"], "supervisor": c["stats"], "training": c["training"]})
            entry["seconds_per_step"] = {"mean_safe": c["stats"]["mean_seconds_safe_step"]}
        else:
            entry.update({"mpc": c["stats"], "seconds_per_step": c["seconds_per_step"]})
        table[k] = entry
    cols = ["controller", "episode", "left_R", "L_e", "steps_outside_zone", *skeys]
    write_csv_atomic(
        folder / "episodes.csv",
        cols,
        [[k] + [("" if r[c] is None else r[c]) for c in cols[1:]]
         for k, c_ in controllers.items() for r in c_["rows"]],
    )  # fmt: skip
    fig9 = _fig9(folder, cfg, controllers, x0, dist, rcis, opt, rp)
    econ = rp.definition.economic
    zone = rp.definition.zone
    results = {
        "study": STUDY,
        "plant": rp.provenance(),
        "config": to_dict(cfg),
        "economic_cost": {"doc": econ.doc, "unit": econ.unit, "citation": econ.citation}
        if econ is not None
        else None,
        "zone": None if zone is None else zone.to_dict(),
        "set_file": cfg.set_file,
        "set_sha256": file_digest(cfg.set_file),
        "economic_optimum_over_R_r": {"x": opt.x.tolist(), "u": opt.u.tolist()},
        "controllers": table,
        "fig9": fig9,
        "paper": {
            "table_4": PAPER_TABLE_4,
            "fig_9": PAPER_FIG_9,
            "x_s": [0.41, 354.98],
            "u_s": 298.68,
        },  # fmt: skip
        "wall_seconds_total": time.perf_counter() - t_start,
    }
    write_json_atomic(folder / "results.json", seal(results))
    _plot_le(folder, le, cfg, paper)
    print(
        f"\nControl objectives ({cfg.preset}: plant {rp.name}, {cfg.episodes} episodes, uniform w,"
        f" {cfg.check})"
    )
    if econ is not None and not paper:
        print(f"L_e per episode: the sum over its steps of {econ.doc}")
    print(
        f"{'controller':<16}{'left R_r':>9}{'mean L_e':>12}{'std':>9}"
        + (f"{'paper':>10}" if paper else "") + f"{'> regular':>10}"
    )  # fmt: skip
    for k, t in table.items():
        col = ""
        if paper:
            col = f"{t['paper_L_e_mean']:,}" if t["paper_L_e_mean"] else ""
            col = f"{col:>10}"
        beat = t.get("episodes_beating_regular", "")
        print(
            f"{k:<16}{t['episodes_left_R_r']:>9}{t['L_e_mean']:>12,.0f}{t['L_e_std']:>9,.0f}"
            f"{col}{beat!s:>10}"
        )
    u_text = ", ".join(f"{v:.2f}" for v in opt.u) if len(opt.u) > 1 else f"{opt.u[0]:.2f}"
    print(f"economic optimum over R_r: x = {np.round(opt.x, 4).tolist()}, u = {u_text}")
    print(f"results: {cfg.folder}", file=sys.stderr)


def _fig9(
    folder: Path, cfg: ObjectivesConfig, controllers: dict[str, Any], x0: Any, dist: Any,
    rcis: Any, opt: Any, rp: ResolvedPlant | None = None,
) -> dict[str, Any]:  # fmt: skip
    """Paper Fig. 9: the economic and economic-zone agents (as trained online) from one state."""
    from controllers.ppo import CISPPO
    from studies.plots import plot_compared_inputs, plot_compared_states

    rp = rp or resolve_plant()
    spec = rp.spec
    names = [k for k in ("economic", "economic-zone") if k in controllers] or [
        k for k, c in controllers.items() if c["kind"] == "rl"
    ][:2]
    plant, check = model_plant(rp), make_check(cfg.check, rcis.polytope, plant=rp)
    lqr = backup_lqr(rp)
    runs: dict[str, list[Trajectory]] = {}
    for k in names:
        state = folder / "online" / k
        agent_dirs = sorted(state.glob("agent-*"))
        agent = CISPPO.load(agent_dirs[-1], spec)  # the agent after its online episodes
        sup = SafetySupervisor(check, agent, rcis, replace(cfg.supervisor, max_itr=0),
                               backup_controller=lqr)  # fmt: skip
        d, rng = dist(0)
        runs[f"{k} agent"] = [run_closed_loop(plant, agent, x0[0], cfg.episode_steps,
                                              supervisor=sup, disturbance=d, rng=rng)]  # fmt: skip
    title = f"Economic vs economic-zone agent from one state (paper Fig. 9; {cfg.preset})"
    plot_compared_states(
        runs, rcis.polytope, folder / "fig9_states.png", "RCIS $R_r$", title,
        T_band=ZONE_K if is_cstr(rp) else None,  # the band is drawn on T (K): the CSTR's zone
        point=(opt.x, "economic optimum over $R_r$"),
    )  # fmt: skip
    plot_compared_inputs(runs, folder / "inputs.png", title.replace("from one state", "inputs"))
    rows = [[k, j, *map(float, tr.x[j]), *map(float, tr.u_applied[min(j, tr.steps - 1)])]
            for k, trs in runs.items() for tr in trs for j in range(tr.steps + 1)]  # fmt: skip
    write_csv_atomic(
        folder / "trajectories_fig9.csv",
        ["controller", "k", *spec.state_names, *spec.input_names], rows,
    )  # fmt: skip
    return {k: {"L_e": _le(trs[0], rp), "x0": x0[0].tolist()} for k, trs in runs.items()}


def _plot_le(folder: Path, le: dict[str, Any], cfg: ObjectivesConfig, paper: bool = True) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from plantsim.io import save_figure_atomic
    from studies.plots import PAPER_MARK

    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    names = list(le)
    ax.boxplot([le[k] for k in names], whis=(5, 95), flierprops={"ms": 2})
    ax.set_xticks(range(1, len(names) + 1), names, rotation=15, fontsize=8)
    for i, k in enumerate(names, start=1):
        if paper and k in PAPER_TABLE_4:
            ax.plot(i, PAPER_TABLE_4[k], **PAPER_MARK,
                    label="paper Table 4 mean" if i == 1 else None)  # fmt: skip
        ax.plot(i, le[k].mean(), "o", color="C0", ms=5, label="our mean" if i == 1 else None)
    ax.set_ylabel("$L_e$ per episode")
    ax.set_title(f"Economic performance per controller (paper Table 4; {cfg.preset})", fontsize=10)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure_atomic(fig, folder / "le_per_episode.png", dpi=150)
    plt.close(fig)


class Objectives(Study):
    """The objectives study on the command line: plantsim study objectives."""

    name = STUDY
    help = "economic / zone objectives, Table 4, Fig. 9, economic MPC baseline"
    order = 6
    config = ObjectivesConfig
    presets = "objectives"
    sweep = True
    title = "Control objectives (Table 4, Fig. 9)"
    set_file = "rcis"  # it trains its own agents
    report = "studies.report.sections:OBJECTIVES"

    def run(self, config: ObjectivesConfig) -> Path:
        return main(config)
