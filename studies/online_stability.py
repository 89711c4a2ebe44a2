"""Online stability (paper Sec. 5.5, Figs. 5-6): the Safety Supervisor online, and a better agent.

One offline agent (by default run 1 of the offline-training study of the same preset) runs
``episodes`` episodes of ``episode_steps`` steps, one after another, on the CSTR **FMU** under
the :class:`~controllers.supervisor.SafetySupervisor` (Algorithm 2), learning online as in the
paper. The model inside the supervisor's check is a *second* FMU instance (or the CasADi model,
``model = "casadi"``); the backup is the CIS set file's certified table, with the LQR as backup
controller. Then the offline and the retrained agent are tested **without** supervisor on the
same seeded test states as the offline study (:mod:`controllers.evaluation`).

**Hard starts** (``hard_start_share``, the quick preset's 10%): the first episodes start where
the offline agent alone fails, so a short run shows Algorithm 2's retraining at work (unsafe
proposals resolved by online updates); the paper's setting, and the other presets', is 0.

Reported (``results.json``, every number): episodes that left R — counted from the plant's
trajectories with the polytope, independently of the supervisor's bookkeeping (must be 0);
interventions, unsafe proposals, updates, backup uses, the share of unsafe proposals resolved by
retraining; offline vs retrained failure rates beside the paper's 7.91% → 0.02%; per-step time
of safe steps and of retraining steps; wall time; the input movement and settling
(:mod:`controllers.movement`) of the supervised online episodes, of the figures' runs and of the
offline (and retrained) agent alone on the test states that it keeps in R (``movement``).
Files: ``episodes.csv`` (one row per online episode), ``figure_episodes.csv``,
``state_trajectories.png`` (Fig. 5), ``input_trajectories.png`` (Fig. 6), ``retrained-agent/``,
``test_states.csv``, ``config.json``.

**Any controller** (``controller``, :mod:`controllers.proposers`): instead of the saved agent,
the economic MPC (``mpc``), the LQR backup controller (``lqr``) or a user's ``module:attr``
proposes the inputs. One that cannot learn runs with retraining off (``max_itr = 0``: a rejected
proposal goes straight to the backup), recorded as ``learns: false`` (no retrained agent, no
retrained failure rate); its results go to ``<out>/online-stability/<preset>/<controller>/``.

Resumable (:func:`controllers.online.run_online`): the online run is cut into chunks of
``chunk`` episodes; after each, the agent, the supervisor's generator and anchors, and the
chunk's episode rows are saved atomically (``state/``). A rerun continues after the last complete
chunk and gives the same numbers as an uninterrupted run (tested).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from controllers.closed_loop import Trajectory, run_closed_loop
from controllers.evaluation import EvalConfig, failure_rate, prepare_test_states
from controllers.movement import movement_of, policy_movement, rows_summary
from controllers.online import load_agent, nominal_supervisor, row_keys, run_online
from controllers.proposers import (
    batch_policy,
    check_controller,
    controller_identity,
    controller_label,
    learns,
    make_controller,
    supervisor_settings,
)
from controllers.supervisor import SafetySupervisor, SupervisorConfig
from plantsim.config import ConfigError, to_dict
from plantsim.env_config import EnvConfig
from plantsim.io import seal, write_csv_atomic, write_json_atomic
from plantsim.plant_config import PlantConfig, ResolvedPlant, resolve_plant
from plantsim.set_files import file_digest, load_certified_set
from plantsim.spec import PlantSpec
from studies.common import (
    check_episode_steps,
    check_study_basics,
)
from studies.paper import paper_values
from studies.study import Study

if TYPE_CHECKING:
    from controllers.ppo import CISPPO

__all__ = ["OnlineStability", "PAPER", "OnlineStabilityConfig", "main"]

STUDY = "online-stability"
PAPER = paper_values({
    "episodes": "online.episodes",
    "episodes_left_R": "online.left_R",
    "offline_failure_percent": "online.offline_failure",
    "retrained_failure_percent": "online.retrained_failure",
})  # fmt: skip
"""Paper Sec. 5.5 (from :data:`studies.paper.PAPER`): the online episodes, those that left R, run
1's failure rate offline and retrained."""
_MODELS = ("fmu", "casadi")


@dataclass(frozen=True)
class OnlineStabilityConfig:
    """The online-stability study; presets in ``studies/presets/online_stability/``."""

    preset: str = "default"
    """Name of the result folder ``<out>/online-stability/<preset>``."""
    episodes: int = 1_000
    """Online episodes, run one after another with one learning agent (paper: 10,000)."""
    episode_steps: int = 200
    """Steps per episode (paper: 200)."""
    seed: int = 1
    """Seed of the online episodes' initial states (uniform in R)."""
    hard_start_share: float = 0.0
    """Share of the online episodes (in [0, 1]) that start, first, from states where the
    offline agent alone fails (leaves R on the nominal plant without supervisor), found among
    ``hard_start_candidates`` seeded states uniform in R (a stream of its own, never the test
    states): Algorithm 2's retraining then runs early and visibly. ``0`` (the paper's setting):
    every episode starts uniform in R. Fewer hard states found than asked: all of them, the rest
    uniform (reported)."""
    hard_start_candidates: int = 2_000
    """Candidate states searched for hard starts (one unsupervised episode each, in a batch)."""
    controller: str = "agent"
    """What proposes the inputs under the supervisor (:mod:`controllers.proposers`): ``agent``
    (the saved agent of ``agent``, learning online), ``mpc`` (the economic MPC on the CIS),
    ``lqr`` (the saturated LQR backup controller) or ``module:attr`` (a user's
    ``factory(plant: ResolvedPlant) -> Controller``, a module or a ``.py`` file). One without
    ``online_update`` runs with retraining off (``max_itr = 0``). Results of a controller other
    than ``agent`` go to ``<out>/online-stability/<preset>/<controller>/``."""
    agent: str = ""
    """A saved agent folder; empty: run 1 of ``<out>/offline-training/<agent_preset>``."""
    agent_preset: str = ""
    """Offline-training preset whose run 1 is the default agent; empty: this study's preset."""
    set_file: str = "results/sets/cis.json"
    """The CIS set file (with its backup table)."""
    model: str = field(default="fmu", metadata={"choices": _MODELS})
    """The supervisor's model: ``"fmu"`` (a second instance of the plant's FMU) or
    ``"casadi"`` (CVODES); see :mod:`controllers.safety` for their tolerances."""
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    """Algorithm 2 and its online update."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """Reward and reset rules of the online updates: the offline training env's."""
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    """The failure-rate test of the offline and retrained agents (the offline study's states)."""
    chunk: int = 250
    """Episodes between two saved states (resume granularity)."""
    figure_episodes: int = 2
    """How many test states are shown in Figs. 5-6 (those where the offline agent fails first)."""
    out: str = "results"
    """Results root."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    """The plant (the paper's CSTR by default); the CIS and the agent must be this plant's."""

    def __post_init__(self) -> None:
        check_study_basics(self.preset, 1, self.seed, 0)
        for name in ("episodes", "episode_steps", "chunk", "figure_episodes",
                     "hard_start_candidates"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ConfigError(
                    f"OnlineStabilityConfig.{name} must be >= 1, got {getattr(self, name)}"
                )
        if not 0.0 <= self.hard_start_share <= 1.0:  # NaN fails too
            raise ConfigError(
                "OnlineStabilityConfig.hard_start_share must be a number in [0, 1], got "
                f"{self.hard_start_share!r}"
            )
        if self.model not in _MODELS:
            raise ConfigError(
                f"OnlineStabilityConfig.model = {self.model!r} is not valid; "
                f"choose one of: {', '.join(_MODELS)}"
            )
        check_controller(self.controller, "OnlineStabilityConfig.controller")
        check_episode_steps(study=self.episode_steps, env=self.env, evaluation=self.evaluation)

    @property
    def folder(self) -> Path:
        """Where this study's results go (a controller other than the agent: a sub-folder)."""
        label = controller_label(self.controller)
        base = Path(self.out) / STUDY / self.preset
        return base if label is None else base / label

    @property
    def agent_folder(self) -> Path:
        """The offline agent to start from."""
        if self.agent:
            return Path(self.agent)
        preset = self.agent_preset or self.preset
        return Path(self.out) / "offline-training" / preset / "runs" / "run-01-agent"


def _load_cis(path: str, plant: ResolvedPlant | None = None) -> Any:
    return load_certified_set(path, robust=False, plant=plant)


def _key_config(cfg: OnlineStabilityConfig) -> dict[str, Any]:
    """The config in the online run's resume key; the controller is keyed apart
    (:func:`~controllers.proposers.controller_identity`, for a controller other than the agent)."""
    d = to_dict(cfg)
    d.pop("controller")
    return d


def _load_agent(cfg: OnlineStabilityConfig, spec: PlantSpec) -> CISPPO:
    preset = cfg.agent_preset or cfg.preset
    return load_agent(
        cfg.agent_folder,
        spec,
        f"train one with `plantsim study offline-training --preset {preset} --runs 1` or give "
        "--agent PATH",
    )


def _supervisor(
    cfg: OnlineStabilityConfig, cis: Any, agent: Any, sup_cfg: SupervisorConfig, plant: Any
) -> SafetySupervisor:
    return nominal_supervisor(cis, agent, sup_cfg, plant, model=cfg.model, env_config=cfg.env)


def _figure_runs(
    cfg: OnlineStabilityConfig,
    cis: Any,
    agents: dict[str, Any],
    x0: NDArray[np.float64],
    rp: ResolvedPlant,
) -> dict[str, list[Trajectory]]:
    """Figs. 5-6: each agent from the same states under a supervisor that does not learn
    (``max_itr = 0``), so the figure shows the agent itself plus where the backup stepped in."""
    from dataclasses import replace

    plant = rp.plant()
    out: dict[str, list[Trajectory]] = {}
    for name, agent in agents.items():
        sup = _supervisor(cfg, cis, agent, replace(cfg.supervisor, max_itr=0), rp)
        out[name] = [
            run_closed_loop(plant, agent, x, cfg.episode_steps, supervisor=sup) for x in x0
        ]
    return out


HARD_START_STREAM = 0x4A52
"""Second word of the hard-start candidates' seed ``[seed, HARD_START_STREAM]``: a stream of its
own, so the uniform starts are the same draws with and without hard starts."""


def _hard_starts(
    cfg: OnlineStabilityConfig, policy: Any, plant: Any, R: Any, x0: NDArray[np.float64]
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """``x0`` with its first ``round(share * episodes)`` rows replaced by states from which the
    offline agent (batched ``policy``) alone fails
    (:attr:`OnlineStabilityConfig.hard_start_share`), and what was found."""
    want = round(cfg.hard_start_share * cfg.episodes)
    info: dict[str, Any] = {"share": cfg.hard_start_share, "wanted": want, "found": 0}
    if want == 0:
        return x0, info
    rng = np.random.default_rng([cfg.seed, HARD_START_STREAM])
    cand = np.asarray(R.sample(rng, cfg.hard_start_candidates), dtype=np.float64)
    res = failure_rate(policy, plant, R, cand, cfg.episode_steps)
    hard = cand[np.flatnonzero(res.failed)[:want]]
    info.update(found=len(hard), candidates=len(cand), candidates_failed=res.n_failed)
    if len(hard) < want:
        print(
            f"online-stability: the offline agent fails from {len(hard)} of {len(cand)} "
            f"candidate states; {len(hard)} hard starts instead of {want}",
            file=sys.stderr,
        )
    return np.concatenate([hard, x0[len(hard) :]]), info


def main(config: OnlineStabilityConfig | None = None) -> Path:
    """Run (or resume) the study and write its results; returns the results folder."""
    cfg = config or OnlineStabilityConfig()
    t_start = time.perf_counter()
    rp = resolve_plant(cfg.plant)
    cis = _load_cis(cfg.set_file, rp)  # fail fast, before any work
    by_name = cfg.controller != "agent"
    offline = make_controller(cfg.controller, rp, cis) if by_name else _load_agent(cfg, rp.spec)
    learning = learns(offline)
    sup_cfg = supervisor_settings(cfg.supervisor, learning)
    policy = batch_policy(offline)
    folder = cfg.folder
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "config.json", to_dict(cfg))
    R = cis.polytope
    test_path, test_digest = prepare_test_states(folder, R, cfg.evaluation, rp.spec)
    x_test = np.loadtxt(test_path, delimiter=",", skiprows=1, ndmin=2)
    test_plant = rp.batch(min(cfg.evaluation.batch, len(x_test)))
    f_off = failure_rate(policy, test_plant, R, x_test, cfg.episode_steps)
    x0 = np.asarray(R.sample(np.random.default_rng(cfg.seed), cfg.episodes), dtype=np.float64)
    x0, hard = _hard_starts(cfg, policy, test_plant, R, x0)
    if by_name:
        key = {"config": _key_config(cfg), **controller_identity(cfg.controller)}
    else:
        key = {"config": _key_config(cfg), "agent": offline.parameters_digest()}
    t0 = time.perf_counter()
    retrained, rows, stats = run_online(
        folder / "state",
        key,
        None if by_name else cfg.agent_folder,
        lambda agent: _supervisor(cfg, cis, agent, sup_cfg, rp),
        x0,
        R,
        episode_steps=cfg.episode_steps,
        chunk=cfg.chunk,
        desc=STUDY,
        plant=rp,
        # a controller that learns starts afresh, so `offline` stays the one before learning
        controller=(make_controller(cfg.controller, rp, cis) if learning else offline)
        if by_name
        else None,
    )
    t_online = time.perf_counter() - t0
    f_re = None
    if learning:
        if callable(getattr(retrained, "save", None)):
            retrained.save(folder / "retrained-agent")
        f_re = failure_rate(batch_policy(retrained), test_plant, R, x_test, cfg.episode_steps)

    keys = row_keys(rp.spec)
    write_csv_atomic(folder / "episodes.csv", keys, [[r[k] for k in keys] for r in rows])
    failing = np.flatnonzero(f_off.failed)
    pick = list(failing[: cfg.figure_episodes])
    pick += [i for i in range(len(x_test)) if i not in pick][: cfg.figure_episodes - len(pick)]
    fig_x0 = x_test[pick]
    shown = {"offline": offline, "retrained": retrained} if learning else {"offline": offline}
    runs = _figure_runs(cfg, cis, shown, fig_x0, rp)
    _write_figure_csv(folder / "figure_episodes.csv", runs, rp.spec)
    _plot(folder, runs, cis, cfg)
    tested = {"offline": policy, **({"retrained": batch_policy(retrained)} if learning else {})}
    test_movement = {
        f"test_{name}": _test_movement(pol, test_plant, R, x_test, cfg.episode_steps, rp.spec)
        for name, pol in tested.items()
    }

    n_left = sum(r["left_R"] for r in rows)
    results = {
        "study": STUDY,
        "config": to_dict(cfg),
        "plant": rp.provenance(),
        "set_file": cfg.set_file,
        "set_sha256": file_digest(cfg.set_file),
        "controller": cfg.controller,
        "learns": learning,
        "agent": None if by_name else str(cfg.agent_folder),
        "agent_digest_offline": _digest(offline),
        "agent_digest_retrained": _digest(retrained) if learning else None,
        "test_states": test_path.name,
        "test_states_sha256": test_digest,
        "supervisor_check": _supervisor(cfg, cis, offline, cfg.supervisor, rp).check.describe(),
        "online": {
            "episodes": cfg.episodes,
            "episodes_left_R": int(n_left),
            "steps_outside_R": int(sum(r["steps_outside_R"] for r in rows)),
            "interventions": int(sum(r["interventions"] for r in rows)),
            **stats,
            "wall_seconds": t_online,
            "hard_starts": hard,
        },
        "failure_rate_percent": {
            "offline": 100 * f_off.rate,
            "retrained": None if f_re is None else 100 * f_re.rate,
            "n_test": f_off.n_episodes,
            "n_failed_offline": f_off.n_failed,
            "n_failed_retrained": None if f_re is None else f_re.n_failed,
        },
        "figure_test_state_indices": [int(i) for i in pick],
        "movement": {
            "online": rows_summary(rows, rp.spec),
            **test_movement,
            **{
                f"figure_{name}": movement_of(trajs).summary(rp.spec)
                if cfg.episode_steps >= 2
                else None
                for name, trajs in runs.items()
            },
        },
        "paper": PAPER,
        "wall_seconds_total": time.perf_counter() - t_start,
    }
    write_json_atomic(folder / "results.json", seal(results))
    _print(results, cfg)
    return folder


def _test_movement(
    policy: Any, plant: Any, R: Any, x_test: NDArray[np.float64], steps: int, spec: PlantSpec
) -> dict[str, Any] | None:
    """The movement of a policy alone on the test states, over the episodes that stay in R
    (:func:`controllers.movement.policy_movement`); None if none does."""
    m, kept = policy_movement(policy, plant, R, x_test, steps)
    if m is None:
        return None
    return {**m.summary(spec), "of_test_episodes": len(x_test), "measured": "stayed in R"}


def _digest(agent: Any) -> str | None:
    """The agent's parameters digest (None for a controller without one)."""
    fn = getattr(agent, "parameters_digest", None)
    return fn() if callable(fn) else None


def _write_figure_csv(path: Path, runs: dict[str, list[Trajectory]], spec: PlantSpec) -> None:
    rows = []
    for name, trajs in runs.items():
        for j, tr in enumerate(trajs):
            for k in range(tr.steps + 1):
                last = k == tr.steps
                d = None if last else tr.decisions[k]
                rows.append(
                    [
                        name,
                        j,
                        k,
                        *map(float, tr.x[k]),
                        *(
                            [float("nan")] * spec.n_u
                            if last
                            else [float(v) for v in tr.u_applied[k]]
                        ),
                        "" if d is None else d.source,
                    ]
                )
    header = ["agent", "episode", "k", *spec.state_names, *spec.input_names, "source"]
    write_csv_atomic(path, header, rows)


def _plot(
    folder: Path, runs: dict[str, list[Trajectory]], cis: Any, cfg: OnlineStabilityConfig
) -> None:
    from studies.plots import plot_compared_inputs, plot_compared_states

    if cfg.controller == "agent":
        labels = {"offline": "offline agent", "retrained": "retrained agent"}
        tag = f"offline vs retrained agent (paper Fig. %d; {cfg.preset} preset)"
    else:
        labels = {"offline": f"controller {cfg.controller}", "retrained": "retrained"}
        tag = f"controller {cfg.controller} (cf. paper Fig. %d; {cfg.preset} preset)"
    runs = {labels[k]: v for k, v in runs.items()}
    plot_compared_states(
        runs, cis.polytope, folder / "state_trajectories.png", "CIS R",
        "State trajectories, " + tag % 5,
    )  # fmt: skip
    plot_compared_inputs(runs, folder / "input_trajectories.png", "Input trajectories, " + tag % 6)


def _print(results: dict[str, Any], cfg: OnlineStabilityConfig) -> None:
    on, fr = results["online"], results["failure_rate_percent"]
    print(
        f"\nOnline stability ({cfg.preset}: {on['episodes']} episodes x {cfg.episode_steps} steps)"
    )
    if results["controller"] != "agent" or not results["learns"]:
        learn = (
            "learns online" if results["learns"] else "does not learn: retraining off (max_itr = 0)"
        )
        print(f"controller {results['controller']}   ({learn})")
    print(f"episodes that left R      {on['episodes_left_R']:>8}   (paper: 0 of 10,000)")
    hard = on.get("hard_starts") or {}
    if hard.get("wanted"):
        print(
            f"  hard starts             {hard['found']:>8}   (first; the offline agent alone "
            f"fails from them: {hard['candidates_failed']} of {hard['candidates']} candidates)"
        )
    print(f"unsafe proposals          {on['unsafe_proposals']:>8}")
    print(
        f"  resolved by retraining  {on['resolved_by_retraining']:>8}   "
        f"({on['resolved_share']:.1%})"
    )
    print(f"  backup controller       {on['backup_controller']:>8}")
    print(f"  backup table            {on['backup_table']:>8}")
    print(f"online updates            {on['updates']:>8}")
    print(f"failure rate offline      {fr['offline']:>7.2f}%   (paper 7.91%)")
    if fr["retrained"] is None:
        print("failure rate retrained         n/a   (the controller does not learn)")
    else:
        print(f"failure rate retrained    {fr['retrained']:>7.2f}%   (paper 0.02%)")
    print(
        f"per step: safe {1e6 * on['mean_seconds_safe_step']:.1f} µs, "
        f"unsafe {1e3 * on['mean_seconds_unsafe_step']:.1f} ms; "
        f"online wall {on['wall_seconds']:.0f} s"
    )
    print(f"results: {cfg.folder}", file=sys.stderr)


class OnlineStability(Study):
    """The online-stability study: ``plantsim study online-stability``."""

    name = STUDY
    help = "Safety Supervisor online: exits from R, retraining, Figs. 5-6"
    order = 3
    config = OnlineStabilityConfig
    presets = "online_stability"
    title = "Online stability (Sec. 5.5, Figs. 5-6)"
    needs = ("sets", "offline-training")  # its run 1 is the agent
    set_file = "cis"
    report = "studies.report.sections:ONLINE_STABILITY"

    def run(self, config: OnlineStabilityConfig) -> Path:
        return main(config)
