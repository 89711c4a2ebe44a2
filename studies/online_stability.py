"""Online stability (paper Sec. 5.5, Figs. 5-6): the Safety Supervisor online, and a better agent.

One offline agent (by default run 1 of the offline-training study of the same preset) runs
``episodes`` episodes of ``episode_steps`` steps, one after another, on the CSTR **FMU** under
the :class:`~controllers.supervisor.SafetySupervisor` (Algorithm 2), learning online as in the
paper. The model inside the supervisor's check is a *second* FMU instance (or the CasADi model,
``model = "casadi"``); the backup is the CIS set file's certified table, with the LQR as backup
controller. Then the offline and the retrained agent are tested **without** supervisor on the
same seeded test states as the offline study (:mod:`studies.evaluation`).

**Hard starts** (``hard_start_share``, the quick preset's 10%): the first episodes start where
the offline agent alone fails, so a short run shows Algorithm 2's retraining at work (unsafe
proposals resolved by online updates); the paper's setting, and the other presets', is 0.

Reported (``results.json``, every number): episodes that left R — counted from the plant's
trajectories with the polytope, independently of the supervisor's bookkeeping (must be 0);
interventions, unsafe proposals, updates, backup uses, the share of unsafe proposals resolved by
retraining; offline vs retrained failure rates beside the paper's 7.91% → 0.02%; per-step time
of safe steps and of retraining steps; wall time. Files: ``episodes.csv`` (one row per online
episode), ``figure_episodes.csv``, ``state_trajectories.png`` (Fig. 5), ``input_trajectories.png``
(Fig. 6), ``retrained-agent/``, ``test_states.csv``, ``config.json``.

Resumable: the online run is cut into chunks of ``chunk`` episodes; after each, the agent, the
supervisor's generator and anchors, and the chunk's episode rows are saved atomically
(``state/``). A rerun continues after the last complete chunk and gives the same numbers as an
uninterrupted run (tested).
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controllers.lqr import LQRController
from controllers.ppo import CISPPO
from controllers.safety import CasadiPredictor, FMUModel, NominalCheck, OneStepModel
from controllers.supervisor import SafetySupervisor, SupervisorConfig, SupervisorStats
from plantsim.config import ConfigError, from_dict, to_dict
from plantsim.env_config import EnvConfig
from plantsim.io import (
    CorruptFileError,
    check_sealed,
    read_json,
    seal,
    write_csv_atomic,
    write_json_atomic,
)
from plantsim.plant_config import PlantConfig, ResolvedPlant, resolve_plant
from plantsim.spec import PlantSpec
from studies.common import (
    PRESETS,
    add_config_arg,
    add_plant_args,
    array_digest,
    base_config,
    check_episode_steps,
    check_study_basics,
    file_digest,
    load_certified_set,
    plant_changes,
    prepare_test_states,
)
from studies.evaluation import EvalConfig, failure_rate
from studies.runner import Trajectory, run_closed_loop

__all__ = ["OnlineStabilityConfig", "PAPER", "add_cli", "main", "run_online"]

STUDY = "online-stability"
PAPER = {
    "episodes": 10_000,
    "episodes_left_R": 0,
    "offline_failure_percent": 7.91,
    "retrained_failure_percent": 0.02,
}
"""Paper Sec. 5.5: 10,000 online episodes, none left R; run 1 offline 7.91% -> retrained 0.02%."""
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
    agent: str = ""
    """A saved agent folder; empty: run 1 of ``<out>/offline-training/<agent_preset>``."""
    agent_preset: str = ""
    """Offline-training preset whose run 1 is the default agent; empty: this study's preset."""
    set_file: str = "results/sets/cis.json"
    """The CIS set file (with its backup table)."""
    model: str = "fmu"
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
        check_episode_steps(study=self.episode_steps, env=self.env, evaluation=self.evaluation)

    @property
    def folder(self) -> Path:
        """Where this study's results go."""
        return Path(self.out) / STUDY / self.preset

    @property
    def agent_folder(self) -> Path:
        """The offline agent to start from."""
        if self.agent:
            return Path(self.agent)
        preset = self.agent_preset or self.preset
        return Path(self.out) / "offline-training" / preset / "runs" / "run-01-agent"


def _load_cis(path: str, plant: ResolvedPlant | None = None) -> Any:
    return load_certified_set(path, robust=False, plant=plant)


def _load_agent(cfg: OnlineStabilityConfig, spec: PlantSpec) -> CISPPO:
    folder = cfg.agent_folder
    if not (folder / "agent.json").exists():
        preset = cfg.agent_preset or cfg.preset
        raise ConfigError(
            f"no saved agent in {folder.resolve()}; train one with `plantsim study "
            f"offline-training --preset {preset} --runs 1` or give --agent PATH"
        )
    return CISPPO.load(folder, spec)


def _model(kind: str, plant: ResolvedPlant) -> OneStepModel:
    if kind == "fmu":
        return FMUModel(plant.plant())  # its own instance: never the loop's plant
    return CasadiPredictor(plant.model())


def _supervisor(
    cfg: OnlineStabilityConfig,
    cis: Any,
    agent: Any,
    sup_cfg: SupervisorConfig,
    plant: ResolvedPlant | None = None,
) -> Any:
    from controllers.lqr import default_lqr_config

    plant = plant or resolve_plant(cfg.plant)
    check = NominalCheck(_model(cfg.model, plant), cis.polytope)
    lqr = LQRController(plant.model(), default_lqr_config(plant.spec))
    return SafetySupervisor(check, agent, cis, sup_cfg, backup_controller=lqr, env_config=cfg.env)


def _episode_row(e: int, traj: Trajectory, R: Any) -> dict[str, Any]:
    # the independent count: the plant's states against the polytope itself
    outside = ~np.asarray(R.contains(traj.x), dtype=bool)
    src = [d.source for d in traj.decisions]
    return {
        "episode": e,
        **{f"{n}0": float(v) for n, v in zip(traj.spec.state_names, traj.x[0], strict=True)},
        "left_R": int(outside.any()),
        "steps_outside_R": int(outside.sum()),
        "interventions": int(traj.intervened.sum()),
        "unsafe_proposals": sum(d.source not in ("agent", "outside") for d in traj.decisions),
        "updates": int(sum(d.updates for d in traj.decisions)),
        "retrained": src.count("retrained"),
        "backup_controller": src.count("backup_controller"),
        "backup_table": src.count("backup_table"),
        "outside": src.count("outside"),
        "seconds": float(sum(d.seconds for d in traj.decisions)),
    }


def _row_keys(spec: PlantSpec) -> list[str]:
    """The columns of ``episodes.csv`` (CSTR: ``episode cA0 T0 left_R ...``)."""
    return [
        "episode",
        *(f"{n}0" for n in spec.state_names),
        *"left_R steps_outside_R interventions unsafe_proposals updates retrained "
        "backup_controller backup_table outside seconds".split(),
    ]


def run_online(
    state: Path,
    key: dict[str, Any],
    agent_folder: Path,
    make_supervisor: Callable[[CISPPO], SafetySupervisor],
    x0: NDArray[np.float64],
    region: Any,
    *,
    episode_steps: int,
    chunk: int,
    disturbance: Callable[[int], tuple[Any, np.random.Generator | None]] | None = None,
    desc: str = STUDY,
    row_extra: Callable[[Trajectory], dict[str, Any]] | None = None,
    plant: ResolvedPlant | None = None,
) -> tuple[CISPPO, list[dict[str, Any]], dict[str, Any]]:
    """Online episodes (one per row of ``x0``) in resumable chunks, one agent learning throughout.

    Args:
        state: folder of the saved chunks (agent, supervisor generator and anchors, rows).
        key: JSON-ready identity of the run; saved chunks of another key are not reused.
        agent_folder: the saved agent to start from.
        make_supervisor: builds the supervisor around an agent.
        x0: initial states ``(episodes, n_x)``.
        region: the set whose exits are counted (independently of the supervisor).
        episode_steps: steps per episode.
        chunk: episodes between two saved states.
        disturbance: ``e -> (disturbance, rng)`` for episode ``e`` (``None``: nominal).
        desc: progress-bar label.
        row_extra: more columns of an episode's row, computed from its trajectory.
        plant: the plant the episodes run on (the paper's CSTR if None).

    Returns:
        The final agent, one row per episode and the supervisor's counters.
    """
    from plantsim.progress import progress

    plant = plant or resolve_plant()
    spec = plant.spec
    state.mkdir(parents=True, exist_ok=True)
    episodes = len(x0)
    n_chunks = -(-episodes // chunk)
    key = {**key, "x0": array_digest(x0), "episode_steps": episode_steps, "chunk": chunk}
    key_hash = hashlib.sha256(repr(sorted(key.items())).encode()).hexdigest()
    rows: list[dict[str, Any]] = []
    stats = SupervisorStats()
    done, sup_state = 0, None
    docs: list[dict[str, Any]] = []
    for c in range(n_chunks):  # the complete chunks of this exact run, in order
        f = state / f"chunk-{c:04d}.json"
        if not f.exists():
            break
        try:
            doc = check_sealed(f, read_json(f))  # an edited or unsealed chunk is redone
        except CorruptFileError as e:
            print(f"{desc}: redoing from chunk {c}: {e}", file=sys.stderr)
            break
        if doc.get("key") != key_hash:
            break
        docs.append(doc)
    # resume after the last of them whose agent was kept (only the latest agents are)
    for c in range(len(docs) - 1, -1, -1):
        agent_dir = state / f"agent-{c:04d}"
        if (agent_dir / "agent.json").exists():
            for doc in docs[: c + 1]:
                rows.extend(doc["rows"])
            stats = SupervisorStats(**docs[c]["stats"])
            sup_state = (agent_dir, docs[c]["supervisor_state"])
            done = c + 1
            break
    if sup_state is not None:
        agent = CISPPO.load(sup_state[0], spec)
        print(f"resuming {desc} after {done * chunk} episodes", file=sys.stderr)
    else:
        agent = CISPPO.load(agent_folder, spec)
    sup = make_supervisor(agent)
    if sup_state is not None:
        sup.set_rng_state(sup_state[1])
    sup.stats = stats
    loop_plant = plant.plant()
    bar = progress(total=episodes, initial=len(rows), desc=desc, unit="ep", mininterval=1.0)
    for c in range(done, n_chunks):
        chunk_rows = []
        for e in range(c * chunk, min((c + 1) * chunk, episodes)):
            sup.reset()
            dist, rng = disturbance(e) if disturbance is not None else (None, None)
            traj = run_closed_loop(
                loop_plant, agent, x0[e], episode_steps, supervisor=sup, disturbance=dist, rng=rng
            )
            row = _episode_row(e, traj, region)
            if row_extra is not None:
                row.update(row_extra(traj))
            chunk_rows.append(row)
            bar.update(1)
        agent.save(state / f"agent-{c:04d}")
        write_json_atomic(
            state / f"chunk-{c:04d}.json",
            seal(
                {
                    "key": key_hash,
                    "rows": chunk_rows,
                    "stats": dict(sup.stats.__dict__),
                    "supervisor_state": sup.rng_state(),
                }
            ),
        )
        if c >= 1:  # keep the two latest agents only
            shutil.rmtree(state / f"agent-{c - 1:04d}", ignore_errors=True)
        rows.extend(chunk_rows)
    bar.close()
    return agent, rows, sup.stats.to_dict()


def _figure_runs(
    cfg: OnlineStabilityConfig,
    cis: Any,
    agents: dict[str, CISPPO],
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
    cfg: OnlineStabilityConfig, agent: CISPPO, plant: Any, R: Any, x0: NDArray[np.float64]
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """``x0`` with its first ``round(share * episodes)`` rows replaced by states from which the
    offline agent alone fails (:attr:`OnlineStabilityConfig.hard_start_share`), and what was
    found."""
    want = round(cfg.hard_start_share * cfg.episodes)
    info: dict[str, Any] = {"share": cfg.hard_start_share, "wanted": want, "found": 0}
    if want == 0:
        return x0, info
    rng = np.random.default_rng([cfg.seed, HARD_START_STREAM])
    cand = np.asarray(R.sample(rng, cfg.hard_start_candidates), dtype=np.float64)
    res = failure_rate(agent.act_batch, plant, R, cand, cfg.episode_steps)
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
    offline = _load_agent(cfg, rp.spec)
    folder = cfg.folder
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "config.json", to_dict(cfg))
    R = cis.polytope
    test_path, test_digest = prepare_test_states(folder, R, cfg.evaluation, rp.spec)
    x_test = np.loadtxt(test_path, delimiter=",", skiprows=1, ndmin=2)
    test_plant = rp.batch(min(cfg.evaluation.batch, len(x_test)))
    f_off = failure_rate(offline.act_batch, test_plant, R, x_test, cfg.episode_steps)
    x0 = np.asarray(R.sample(np.random.default_rng(cfg.seed), cfg.episodes), dtype=np.float64)
    x0, hard = _hard_starts(cfg, offline, test_plant, R, x0)
    t0 = time.perf_counter()
    retrained, rows, stats = run_online(
        folder / "state",
        {"config": to_dict(cfg), "agent": offline.parameters_digest()},
        cfg.agent_folder,
        lambda agent: _supervisor(cfg, cis, agent, cfg.supervisor, rp),
        x0,
        R,
        episode_steps=cfg.episode_steps,
        chunk=cfg.chunk,
        plant=rp,
    )
    t_online = time.perf_counter() - t0
    retrained.save(folder / "retrained-agent")
    f_re = failure_rate(retrained.act_batch, test_plant, R, x_test, cfg.episode_steps)

    keys = _row_keys(rp.spec)
    write_csv_atomic(folder / "episodes.csv", keys, [[r[k] for k in keys] for r in rows])
    failing = np.flatnonzero(f_off.failed)
    pick = list(failing[: cfg.figure_episodes])
    pick += [i for i in range(len(x_test)) if i not in pick][: cfg.figure_episodes - len(pick)]
    fig_x0 = x_test[pick]
    runs = _figure_runs(cfg, cis, {"offline": offline, "retrained": retrained}, fig_x0, rp)
    _write_figure_csv(folder / "figure_episodes.csv", runs, rp.spec)
    _plot(folder, runs, cis, cfg)

    n_left = sum(r["left_R"] for r in rows)
    results = {
        "study": STUDY,
        "config": to_dict(cfg),
        "plant": rp.provenance(),
        "set_file": cfg.set_file,
        "set_sha256": file_digest(cfg.set_file),
        "agent": str(cfg.agent_folder),
        "agent_digest_offline": offline.parameters_digest(),
        "agent_digest_retrained": retrained.parameters_digest(),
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
            "retrained": 100 * f_re.rate,
            "n_test": f_off.n_episodes,
            "n_failed_offline": f_off.n_failed,
            "n_failed_retrained": f_re.n_failed,
        },
        "figure_test_state_indices": [int(i) for i in pick],
        "paper": PAPER,
        "wall_seconds_total": time.perf_counter() - t_start,
    }
    write_json_atomic(folder / "results.json", seal(results))
    _print(results, cfg)
    return folder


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

    labels = {"offline": "offline agent", "retrained": "retrained agent"}
    runs = {labels[k]: v for k, v in runs.items()}
    tag = f"offline vs retrained agent (paper Fig. %d; {cfg.preset} preset)"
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
    print(
        f"failure rate offline      {fr['offline']:>7.2f}%   (paper 7.91%)\n"
        f"failure rate retrained    {fr['retrained']:>7.2f}%   (paper 0.02%)"
    )
    print(
        f"per step: safe {1e6 * on['mean_seconds_safe_step']:.1f} µs, "
        f"unsafe {1e3 * on['mean_seconds_unsafe_step']:.1f} ms; "
        f"online wall {on['wall_seconds']:.0f} s"
    )
    print(f"results: {cfg.folder}", file=sys.stderr)


def config_from_args(args: argparse.Namespace) -> OnlineStabilityConfig:
    """The preset named on the command line, with the overrides given there."""
    cfg = base_config(OnlineStabilityConfig, "online_stability", args)
    changes: dict[str, Any] = {}
    for name in ("agent", "set_file", "out", "episodes", "model"):
        v = getattr(args, name)
        if v is not None:
            changes[name] = v
    changes.update(plant_changes(args, cfg))
    return from_dict(OnlineStabilityConfig, {**to_dict(cfg), **changes}) if changes else cfg


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``online-stability`` on a ``study`` sub-command's subparsers."""
    p = subparsers.add_parser(
        STUDY, help="Safety Supervisor online: exits from R, retraining, Figs. 5-6"
    )
    p.add_argument("--preset", choices=PRESETS, default="quick", help="study size (default quick)")
    add_config_arg(p)
    p.add_argument("--agent", help="saved agent folder (default: run 1 of offline-training)")
    p.add_argument("--set-file", help="CIS set file (default results/sets/cis.json)")
    p.add_argument("--out", help="results root (default results)")
    p.add_argument("--episodes", type=int, help="override the preset's number of episodes")
    add_plant_args(p)
    p.add_argument("--model", choices=_MODELS, help="the supervisor's model (default fmu)")

    def handler(args: argparse.Namespace) -> int:
        main(config_from_args(args))
        return 0

    p.set_defaults(func=handler)
    return p
