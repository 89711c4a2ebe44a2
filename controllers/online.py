"""The supervised online loop: an agent learning under the Safety Supervisor, episode after
episode, in resumable chunks.

:func:`run_online` runs one episode per initial state through
:func:`controllers.closed_loop.run_closed_loop` under a supervisor built around the agent, saving
the agent, the supervisor's generator and counters and the episodes' rows (:func:`episode_row`)
after every chunk, sealed; a rerun of the same run continues after the last complete chunk with
the same numbers. :func:`nominal_supervisor` builds Algorithm 2 on a CIS with the nominal check
(a second FMU instance or the CasADi model, :func:`supervisor_model`) and the LQR as backup
controller; :func:`load_agent` reads the offline agent a run starts from. Instead of a saved
agent, a run may supervise any controller (:mod:`controllers.proposers`).
"""

from __future__ import annotations

import hashlib
import shutil
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from controllers.closed_loop import Trajectory, run_closed_loop
from controllers.evaluation import array_digest
from controllers.lqr import LQRController, default_lqr_config
from controllers.movement import episode_columns
from controllers.safety import CasadiPredictor, FMUModel, NominalCheck, OneStepModel
from controllers.supervisor import SafetySupervisor, SupervisorConfig, SupervisorStats
from plantsim.config import ConfigError
from plantsim.env_config import EnvConfig
from plantsim.io import CorruptFileError, check_sealed, read_json, seal, write_json_atomic
from plantsim.plant_config import ResolvedPlant, resolve_plant
from plantsim.spec import PlantSpec

__all__ = [
    "episode_row",
    "load_agent",
    "load_saved_agent",
    "nominal_supervisor",
    "row_keys",
    "run_online",
    "supervisor_model",
]


def load_agent(folder: Path, spec: PlantSpec, hint: str) -> Any:
    """The agent saved in ``folder`` for ``spec`` (:func:`load_saved_agent`).

    Raises:
        ConfigError: ``folder`` holds no saved agent; the message names it and adds ``hint``
            (how to make one).
    """
    if not (folder / "agent.json").exists():
        raise ConfigError(f"no saved agent in {folder.resolve()}; {hint}")
    return load_saved_agent(folder, spec)


def load_saved_agent(folder: Path, spec: PlantSpec) -> Any:
    """The agent saved in ``folder``: a :class:`~controllers.ppo.CISPPO`, or the
    :class:`~controllers.offpolicy.CISOffPolicy` its ``agent.json`` names (``algo``: ``sac`` or
    ``td3``); its files are checked by the agent's own ``load``."""
    try:
        algo = read_json(folder / "agent.json").get("algo", "ppo")
    except (FileNotFoundError, CorruptFileError):
        algo = "ppo"  # CISPPO.load names what is missing or corrupt
    if algo == "ppo":
        from controllers.ppo import CISPPO

        return CISPPO.load(folder, spec)
    from controllers.offpolicy import CISOffPolicy

    return CISOffPolicy.load(folder, spec)


def supervisor_model(kind: str, plant: ResolvedPlant) -> OneStepModel:
    """The model inside the supervisor's check: ``"fmu"``, a second instance of the plant's FMU
    (never the loop's own); otherwise (``"casadi"``) the CasADi model (CVODES)."""
    if kind == "fmu":
        return FMUModel(plant.plant())  # its own instance: never the loop's plant
    return CasadiPredictor(plant.model())


def nominal_supervisor(
    cis: Any,
    agent: Any,
    config: SupervisorConfig,
    plant: ResolvedPlant,
    *,
    model: str,
    env_config: EnvConfig,
) -> SafetySupervisor:
    """Algorithm 2 around ``agent`` on the certified set ``cis`` (its polytope and backup table):
    the nominal check with :func:`supervisor_model` ``(model, plant)``, the plant's default LQR
    as backup controller, and ``env_config``'s reward and reset rules for the online updates."""
    check = NominalCheck(supervisor_model(model, plant), cis.polytope)
    lqr = LQRController(plant.model(), default_lqr_config(plant.spec))
    return SafetySupervisor(check, agent, cis, config, backup_controller=lqr, env_config=env_config)


def episode_row(e: int, traj: Trajectory, R: Any) -> dict[str, Any]:
    """One supervised episode ``e`` as a row of :func:`row_keys` columns: its initial state,
    whether and how long it was outside ``R`` (counted from the plant's states against ``R``
    itself, independently of the supervisor's bookkeeping), the supervisor's interventions,
    unsafe proposals, online updates and where each applied input came from, its time, and its
    input movement and settling (:func:`controllers.movement.episode_columns`; not in
    :func:`row_keys`)."""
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
        **episode_columns(traj),
    }


def row_keys(spec: PlantSpec) -> list[str]:
    """The columns of :func:`episode_row` (an ``episodes.csv``; CSTR: ``episode cA0 T0 left_R
    ...``)."""
    return [
        "episode",
        *(f"{n}0" for n in spec.state_names),
        *"left_R steps_outside_R interventions unsafe_proposals updates retrained "
        "backup_controller backup_table outside seconds".split(),
    ]


def run_online(
    state: Path,
    key: dict[str, Any],
    agent_folder: Path | None,
    make_supervisor: Callable[[Any], SafetySupervisor],
    x0: NDArray[np.float64],
    region: Any,
    *,
    episode_steps: int,
    chunk: int,
    disturbance: Callable[[int], tuple[Any, np.random.Generator | None]] | None = None,
    desc: str = "online",
    row_extra: Callable[[Trajectory], dict[str, Any]] | None = None,
    plant: ResolvedPlant | None = None,
    controller: Any = None,
) -> tuple[Any, list[dict[str, Any]], dict[str, Any]]:
    """Online episodes (one per row of ``x0``) in resumable chunks, one agent learning throughout.

    Args:
        state: folder of the saved chunks (agent, supervisor generator and anchors, rows).
        key: JSON-ready identity of the run; saved chunks of another key are not reused.
        agent_folder: the saved agent to start from (None with ``controller``).
        make_supervisor: builds the supervisor around an agent.
        x0: initial states ``(episodes, n_x)``.
        region: the set whose exits are counted (independently of the supervisor).
        episode_steps: steps per episode.
        chunk: episodes between two saved states.
        disturbance: ``e -> (disturbance, rng)`` for episode ``e`` (``None``: nominal).
        desc: progress-bar label.
        row_extra: more columns of an episode's row, computed from its trajectory.
        plant: the plant the episodes run on (the paper's CSTR if None).
        controller: instead of a saved agent, the controller to supervise (e.g. of
            :func:`controllers.proposers.make_controller`): it is not saved with the chunks, its
            ``reset()`` (if it has one) is called before every episode, and a run of one that
            learns (:func:`controllers.proposers.learns`) starts over instead of resuming.

    Returns:
        The final agent (or ``controller``), one row per episode and the supervisor's counters.
    """
    from controllers.proposers import learns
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
    saved = controller is None  # a saved agent is saved again with every chunk
    resumable = saved or not learns(controller)  # a learning controller's state is not saved
    for c in range(n_chunks if resumable else 0):  # the complete chunks of this run, in order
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
        if not saved or (agent_dir / "agent.json").exists():
            for doc in docs[: c + 1]:
                rows.extend(doc["rows"])
            stats = SupervisorStats(**docs[c]["stats"])
            sup_state = (agent_dir, docs[c]["supervisor_state"])
            done = c + 1
            break
    if not saved:
        agent = controller
    elif sup_state is not None:
        agent = load_saved_agent(sup_state[0], spec)
    else:
        assert agent_folder is not None, "run_online needs agent_folder or controller"
        agent = load_saved_agent(agent_folder, spec)
    if sup_state is not None:
        print(f"resuming {desc} after {done * chunk} episodes", file=sys.stderr)
    reset = getattr(agent, "reset", None) if not saved else None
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
            if callable(reset):
                reset()
            dist, rng = disturbance(e) if disturbance is not None else (None, None)
            traj = run_closed_loop(
                loop_plant, agent, x0[e], episode_steps, supervisor=sup, disturbance=dist, rng=rng
            )
            row = episode_row(e, traj, region)
            if row_extra is not None:
                row.update(row_extra(traj))
            chunk_rows.append(row)
            bar.update(1)
        if saved:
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
        if saved and c >= 1:  # keep the two latest agents only
            shutil.rmtree(state / f"agent-{c - 1:04d}", ignore_errors=True)
        rows.extend(chunk_rows)
    bar.close()
    return agent, rows, sup.stats.to_dict()
