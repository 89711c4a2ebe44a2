"""Robust online stability (paper Sec. 6.2): the worst-case check under disturbance.

An agent trained offline on the **RCIS** ``R_r`` (by default run 1 of
``<out>/robust/offline-training/<preset>``, made by ``plantsim study offline-training --set-file
results/sets/rcis.json --out results/robust``) runs online under the Safety Supervisor on the
plant's FMU (the paper's CSTR by default; any registered plant with ``--plant``, see below)
while a disturbance acts (the CSTR: on ``(c_Af, T_f)``). One *arm* per pair (check, disturbance):

* checks: ``sound`` (beyond the paper: the linearization remainder bounded soundly),
  ``closed-form`` (the paper's linearized worst case, in closed form), ``milp`` (the paper's
  MILP in Pyomo + HiGHS, same number), ``nominal`` (the paper's necessity experiment:
  ``x̂'(w = 0) ∈ R_r``); the ``milp`` arm runs ``milp_episodes`` episodes (milliseconds of
  HiGHS per check: 2×10⁶ checks would take hours), the others ``episodes`` — the sound check
  included, since its C transcription costs ~10 µs per check;
* disturbances (:data:`DISTURBANCE_NOTES`): ``uniform`` (``w_k`` uniform in ``W`` each step,
  paper Sec. 6.2; the same seeded sequence in every arm), ``adversarial`` (each step the ``w``
  the closed-form check's *linearization* calls worst for the applied input, in every arm) and
  ``worst`` (beyond the paper: each step the ``w`` in ``W`` that minimizes the next state's
  margin to ``R_r`` under the plant's own FMU for the applied input — W's corners, a grid and a
  pattern search, :class:`~plantsim.disturbance.WorstCaseDisturbance` with ``worst``'s
  settings — the plant's worst case, which the linearized checks can misjudge near ``R_r``'s
  boundary). The ``milp`` arm runs ``uniform`` and ``worst`` (its adversarial ``w`` is the
  closed form's).

Each arm starts from the same offline agent and the same initial states in ``R_r``, learns
online, and counts the episodes that leave ``R_r`` from the plant's trajectories; each arm also
records its input movement and settling (``movement``, :mod:`controllers.movement`). The cost of
each check is the timing study's (:mod:`studies.timing`). Outputs in
``<out>/online-robust/<preset>/``: ``results.json``, ``arms.csv``, ``exits.png``,
``state_trajectories.png`` / ``input_trajectories.png`` (two episodes of the offline agent from
the same starts and disturbance draws under each check), ``config.json``, ``arms/<arm>/``
(resumable state and episode rows).

**Any controller** (``controller``, :mod:`controllers.proposers`): instead of the saved agent,
the economic MPC (``mpc``, nominal, on ``R_r``), the LQR backup controller (``lqr``) or a user's
``module:attr`` proposes the inputs in every arm (a fresh one per arm). One that cannot learn
runs with retraining off (``max_itr = 0``), recorded as ``learns: false``; the offline table then
holds its row only, and the results go to ``<out>/online-robust/<preset>/<controller>/``.

**Any plant.** ``plant`` (``--plant NAME --fmu PATH --param NAME=VALUE --binding FILE``) picks
the plant; a plant other than the paper's CSTR reads its sets, agents and results under
``results/plants/<label>/`` and a set file of another plant is refused before any work. Every
check then runs on that plant (:func:`controllers.safety.make_check`):

* the paper's CSTR (any parameters, e.g. ``--param UA=40000``) keeps its fast paths — the
  sound check in C (``controllers/_robust_fast.c``, on
  :class:`~controllers.safety.CSTRSensitivityModel` with the plant's parameters),
  :class:`~controllers.safety.HybridLinearizer` on request, the hand-written CasADi model for
  the LQR backup — so the paper CSTR's numbers are unchanged;
* any other plant takes the generic paths: closed form and MILP on
  :class:`~controllers.safety.FMULinearizer` (central differences of a second FMU instance) or
  :class:`~controllers.safety.CasadiLinearizer`, the nominal check on a second FMU instance, the
  sound check's numpy backend on the definition's
  :class:`~plantsim.plants.base.DerivedSensitivityModel` (interval bounds of the first and
  second derivatives from its CasADi expression graph; boxes widened per failing dimension,
  ``widen="failed"``), and the LQR backup of
  :func:`controllers.lqr.default_lqr_config` on the definition's CasADi model. The numpy sound
  check costs milliseconds per check where the CSTR's C code costs microseconds.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from controllers.evaluation import EvalConfig, failure_rate, prepare_test_states
from controllers.movement import rows_summary
from controllers.online import load_saved_agent, run_online
from controllers.plant_models import backup_lqr, model_plant
from controllers.proposers import (
    batch_policy,
    check_controller,
    controller_identity,
    controller_label,
    learns,
    make_controller,
    supervisor_settings,
)
from controllers.safety import (
    LINEARIZERS,
    SafetyCheck,
    available_checks,
    check_entry,
    make_check,
    resolve_linearizer,
    scaled_margin,
)
from controllers.supervisor import SafetySupervisor, SupervisorConfig
from plantsim.config import ConfigError, to_dict
from plantsim.disturbance import (
    AdversarialDisturbance,
    UniformDisturbance,
    WorstCaseConfig,
    WorstCaseDisturbance,
)
from plantsim.env_config import EnvConfig
from plantsim.io import seal, write_csv_atomic, write_json_atomic
from plantsim.plant_config import PlantConfig, ResolvedPlant, resolve_plant
from plantsim.set_files import file_digest, load_certified_set, load_safe_set
from studies.common import (
    check_episode_steps,
    check_study_basics,
    load_preset,
)
from studies.paper import paper_values
from studies.study import RunStage, Study

__all__ = ["OnlineRobust", "DISTURBANCE_NOTES", "PAPER", "OnlineRobustConfig", "main"]

STUDY = "online-robust"
DISTURBANCES = ("uniform", "adversarial", "worst")
DISTURBANCE_NOTES = {
    "uniform": "w_k uniform in W each step (paper Sec. 6.2), the same seeded draws in every arm",
    "adversarial": (
        "each step the w the closed-form check's linearization calls worst for the applied input "
        "(the linearized worst case, the same adversary in every arm; not the plant's)"
    ),
    "worst": (
        "each step the w in W that minimizes the margin of the plant FMU's next state to R_r for "
        "the applied input (W's corners, a grid and a pattern search; the plant's worst case)"
    ),
}
"""What each disturbance is (written into ``results.json``)."""
SLOW_CHECKS = ("milp",)
"""Checks of milliseconds per call: their arms run ``milp_episodes`` episodes (measured: the
persistent MILP 3-5 ms per check, mostly HiGHS itself, against ~60 µs for the closed form and
~10 µs for the sound check in C; 2×10⁶ MILPs would take hours). The MILP computes the closed
form's number (tested to 1e-6 on 10,000 cases with identical decisions), so the closed-form arm
stands for it at full scale."""
PAPER = paper_values({
    "offline_failure_percent_rcis_agent": "robust.rcis_agent_failure",
    "offline_failure_percent_without_rcis_agent": "robust.without_rcis_failure",
    "episodes": "online.episodes",
    "left_R_r_milp_percent": "robust.milp_left",
    "left_R_r_nominal_percent": "robust.nominal_left",
    "seconds_per_milp": "timing.milp",
    "seconds_per_update": "timing.update",
    "sampling_time_seconds": "timing.dt",
})  # fmt: skip
"""Paper Sec. 6.1-6.3 (Pyomo + Gurobi on an i7-10700), from :data:`studies.paper.PAPER`; the
MILP's exits as a percentage of the episodes."""
PAPER["left_R_r_milp_percent"] = 100.0 * PAPER["left_R_r_milp_percent"] / PAPER["episodes"]


@dataclass(frozen=True)
class OnlineRobustConfig:
    """The online-robust study; presets in ``studies/presets/online_robust/``."""

    preset: str = "default"
    """Name of the result folder ``<out>/online-robust/<preset>``."""
    episodes: int = 1_000
    """Online episodes per arm (paper: 10,000)."""
    milp_episodes: int = 20
    """Online episodes of the ``milp`` arm (milliseconds per check, see ``SLOW_CHECKS``); the
    others, the sound check's included, run ``episodes``."""
    episode_steps: int = 200
    """Steps per episode (paper: 200)."""
    seed: int = 1
    """Seed of the initial states (uniform in R_r), the same in every arm."""
    disturbance_seed: int = 7
    """Seed of the uniform disturbance sequences (episode ``e`` uses ``[seed, e]``)."""
    checks: tuple[str, ...] = ("sound", "closed-form", "milp", "nominal")
    """Checks to run (each with every disturbance; ``milp`` without ``adversarial``)."""
    disturbances: tuple[str, ...] = ("uniform", "adversarial", "worst")
    """Disturbances to run (:data:`DISTURBANCE_NOTES`)."""
    worst: WorstCaseConfig = field(default_factory=WorstCaseConfig)
    """The search of the ``worst`` disturbance (part of the ``worst`` arms' identity only)."""
    linearizer: str = "auto"
    """The linearization of the closed form, the MILP and the ``adversarial`` disturbance
    (:data:`~controllers.safety.LINEARIZERS`, :func:`~controllers.safety.make_check`; part of
    those arms' identity only)."""
    controller: str = "agent"
    """What proposes the inputs under the supervisor (:mod:`controllers.proposers`): ``agent``
    (the saved agent of ``agent``, learning online), ``mpc`` (the economic MPC on the RCIS),
    ``lqr`` (the saturated LQR backup controller) or ``module:attr`` (a user's
    ``factory(plant: ResolvedPlant) -> Controller``, a module or a ``.py`` file). One without
    ``online_update`` runs with retraining off (``max_itr = 0``), and the offline table then has
    the controller's row only. Results of a controller other than ``agent`` go to
    ``<out>/online-robust/<preset>/<controller>/``."""
    agent: str = ""
    """A saved RCIS-trained agent; empty: run 1 of ``<out>/robust/offline-training/<preset>``."""
    without_agent: str = ""
    """The offline table's agent trained *without* any set (paper Sec. 6.1: "the RL agent
    without RCIS had the same failure rate as the RL agent without CIS", i.e. Sec. 5.4's setup:
    initial states, reward and reset all on the box ``X``); empty: run 1 of
    ``<out>/robust/without-rcis/offline-training/<preset>``, trained here by the offline-training
    study (``EnvConfig.without_cis``, the preset's PPO settings and seed) if it is missing.
    Not part of the arms' identity: it changes no episode."""
    cis_file: str = "results/sets/cis.json"
    """The nominal CIS: the test of the paper's 34.30% (Sec. 5.4: initial states in the CIS R,
    a failure leaves R), on which the offline table also tests the agent without RCIS; empty:
    skip that row. Not part of the arms' identity."""
    set_file: str = "results/sets/rcis.json"
    """The RCIS set file (with its backup table)."""
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    """Algorithm 2 and its online update."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """Reward and reset rules of the online updates (the offline env's, on R_r)."""
    evaluation: EvalConfig = field(default_factory=EvalConfig)
    """The nominal failure-rate test of the offline agent on test states in R_r."""
    chunk: int = 250
    """Episodes between two saved states of an arm."""
    out: str = "results"
    """Results root."""
    plant: PlantConfig = field(default_factory=PlantConfig)
    """The plant (the paper's CSTR by default); the sets and agents must be this plant's."""

    def __post_init__(self) -> None:
        check_study_basics(self.preset, 1, self.seed, 0)
        for name in ("episodes", "milp_episodes", "episode_steps", "chunk"):
            if getattr(self, name) < 1:
                raise ConfigError(
                    f"OnlineRobustConfig.{name} must be >= 1, got {getattr(self, name)}"
                )
        for name, given, valid in (
            ("checks", self.checks, available_checks()),
            ("disturbances", self.disturbances, DISTURBANCES),
        ):
            bad = [g for g in given if g not in valid]
            if bad or not given:
                raise ConfigError(
                    f"OnlineRobustConfig.{name} = {list(given)} is not valid; choose from: "
                    f"{', '.join(valid)}"
                )
        if self.linearizer not in LINEARIZERS:
            raise ConfigError(
                f"OnlineRobustConfig.linearizer = {self.linearizer!r} is not valid; choose one "
                f"of: {', '.join(LINEARIZERS)}"
            )
        check_controller(self.controller, "OnlineRobustConfig.controller")
        check_episode_steps(study=self.episode_steps, env=self.env, evaluation=self.evaluation)

    @property
    def folder(self) -> Path:
        """Where this study's results go (a controller other than the agent: a sub-folder)."""
        label = controller_label(self.controller)
        base = Path(self.out) / STUDY / self.preset
        return base if label is None else base / label

    @property
    def without_agent_folder(self) -> Path:
        """The agent trained without any set (see ``without_agent``)."""
        if self.without_agent:
            return Path(self.without_agent)
        return (
            Path(self.out) / "robust" / "without-rcis" / "offline-training" / self.preset
            / "runs" / "run-01-agent"
        )  # fmt: skip

    @property
    def agent_folder(self) -> Path:
        """The RCIS-trained offline agent."""
        if self.agent:
            return Path(self.agent)
        return (
            Path(self.out) / "robust" / "offline-training" / self.preset / "runs" / "run-01-agent"
        )


def _study_check(name: str, region: Any, linearizer: str, rp: ResolvedPlant) -> SafetyCheck:
    """The check ``name`` for ``rp``, on the study's ``linearizer`` where the check takes one."""
    takes = "linearizer" in check_entry(name).options
    return make_check(name, region, plant=rp, **({"linearizer": linearizer} if takes else {}))


def _load_rcis(path: str, plant: ResolvedPlant | None = None) -> Any:
    return load_certified_set(path, robust=True, plant=plant)


def _arms(cfg: OnlineRobustConfig) -> list[tuple[str, str]]:
    arms = []
    for c in cfg.checks:
        for d in cfg.disturbances:
            if c == "milp" and d == "adversarial":
                continue  # the adversary is the closed form's worst w: the MILP's is the same
            arms.append((c, d))
    return arms


_NOT_IN_ARM_KEY = (
    "without_agent", "cis_file", "checks", "disturbances", "worst", "linearizer", "controller",
)  # fmt: skip
"""Config fields left out of every arm's resume key: those that change no arm's episodes (the
offline table's second agent, which arms run — so that adding or reordering checks or
disturbances keeps the arms already run), ``worst``, which only the ``worst`` arms' keys hold,
``linearizer``, which only the arms that use it hold (:func:`_arm_key`), and ``controller``,
keyed apart (:func:`~controllers.proposers.controller_identity`, for one other than the agent)."""


def _arm_key_config(cfg: OnlineRobustConfig) -> dict[str, Any]:
    d = to_dict(cfg)
    for name in _NOT_IN_ARM_KEY:
        d.pop(name)
    return d


def _arm_key(
    cfg: OnlineRobustConfig, check: str, disturbance: str, linearizer: str
) -> dict[str, Any]:
    """The config part of an arm's resume key: the worst-case search and the linearization
    only where they act (the concrete linearizer, so ``auto`` and its meaning agree)."""
    key: dict[str, Any] = {"config": _arm_key_config(cfg)}
    if disturbance == "worst":
        key["worst"] = to_dict(cfg.worst)
    if check in ("closed-form", "milp") or disturbance == "adversarial":
        key["linearizer"] = linearizer
    return key


def _without_agent(cfg: OnlineRobustConfig) -> Path:
    """The agent trained without any set: given, saved, or trained now (offline-training study,
    resumable) with the preset's PPO settings on ``EnvConfig.without_cis`` and R_r's test states."""
    folder = cfg.without_agent_folder
    if (folder / "agent.json").exists():
        return folder
    if cfg.without_agent:
        raise ConfigError(f"no saved agent in {folder.resolve()} (without_agent)")
    from dataclasses import replace

    from studies import offline_training

    train = load_preset(offline_training.OfflineTrainingConfig, "offline_training", cfg.preset)
    train = replace(
        train, runs=1, set_file=cfg.set_file, env=EnvConfig.without_cis(),
        out=str(Path(cfg.out) / "robust" / "without-rcis"), plant=cfg.plant,
    )  # fmt: skip
    print(
        f"training the agent without RCIS ({cfg.preset} preset) for the offline table",
        file=sys.stderr,
    )
    offline_training.main(train)
    return folder


def main(config: OnlineRobustConfig | None = None) -> Path:
    """Run (or resume) every arm; returns the results folder."""
    cfg = config or OnlineRobustConfig()
    t_start = time.perf_counter()
    rp = resolve_plant(cfg.plant)
    spec = rp.spec
    rcis = _load_rcis(cfg.set_file, rp)  # fail fast: the RCIS of this plant, before any work
    by_name = cfg.controller != "agent"
    if by_name:
        offline = make_controller(cfg.controller, rp, rcis)
    elif not (cfg.agent_folder / "agent.json").exists():
        plant_opt = "" if cfg.plant.is_default else f" --plant {cfg.plant.name}"
        raise ConfigError(
            f"no saved agent in {cfg.agent_folder.resolve()}; train one with `plantsim study "
            f"offline-training --preset {cfg.preset} --runs 1 --set-file {cfg.set_file} "
            f"--out {Path(cfg.out) / 'robust'}{plant_opt}` or give --agent PATH"
        )
    else:
        offline = load_saved_agent(cfg.agent_folder, spec)
    learning = learns(offline)
    sup_cfg = supervisor_settings(cfg.supervisor, learning)
    folder = cfg.folder
    folder.mkdir(parents=True, exist_ok=True)
    write_json_atomic(folder / "config.json", to_dict(cfg))
    Rr = rcis.polytope
    test_path, test_digest = prepare_test_states(folder, Rr, cfg.evaluation, spec)
    x_test = np.loadtxt(test_path, delimiter=",", skiprows=1, ndmin=2)
    test_plant = rp.batch(min(cfg.evaluation.batch, len(x_test)))
    f_off = failure_rate(batch_policy(offline), test_plant, Rr, x_test, cfg.episode_steps)
    if by_name:  # the controller's row only: the table compares agents trained with and without
        offline_table = {
            "test": _offline_test(cfg, f_off),
            "rcis_agent": {
                "agent": f"controller {cfg.controller}",
                "trained_on": "not trained (a controller given by name)",
                "failure_percent": 100 * f_off.rate,
                "paper_percent": None,
            },
            "without_rcis_agent": None,
        }
    else:
        offline_table = _offline_table(cfg, f_off, rp, folder, test_plant, x_test, Rr)
    x0_all = np.asarray(Rr.sample(np.random.default_rng(cfg.seed), cfg.episodes), np.float64)
    W = spec.W
    lin = resolve_linearizer(cfg.linearizer, rp)
    adversary = AdversarialDisturbance(make_check("closed-form", Rr, linearizer=lin, plant=rp), W)

    def disturbance(kind: str) -> tuple[Any, Any]:
        """(``e -> (disturbance, rng)``, the disturbance): the same draws in every arm."""
        if kind == "worst":  # one per arm: its own model instances and timing
            dist: Any = WorstCaseDisturbance(
                rp.batch, W, partial(scaled_margin, Rr, spec), cfg.worst
            )
        else:
            dist = UniformDisturbance(W) if kind == "uniform" else adversary

        def of(e: int) -> tuple[Any, np.random.Generator]:
            return dist, np.random.default_rng([cfg.disturbance_seed, e])

        return of, dist

    lqr = backup_lqr(rp)
    arms: dict[str, Any] = {}
    checks: dict[str, SafetyCheck] = {}
    search: dict[str, Any] | None = None  # what the worst-case search is, if an arm ran it
    for c, d in _arms(cfg):
        name = f"{c}-{d}"
        check = checks.setdefault(c, _study_check(c, Rr, lin, rp))
        n = cfg.milp_episodes if c in SLOW_CHECKS else cfg.episodes
        t0 = time.perf_counter()
        episodes_of, dist = disturbance(d)
        if d == "worst":
            search = dist.describe()

        def make(agent: Any, check: SafetyCheck = check) -> SafetySupervisor:
            return SafetySupervisor(
                check, agent, rcis, sup_cfg, backup_controller=lqr, env_config=cfg.env
            )

        if by_name:  # every arm starts from a fresh controller, as from the same offline agent
            proposer = make_controller(cfg.controller, rp, rcis)
            who = controller_identity(cfg.controller)
        else:
            proposer, who = None, {"agent": offline.parameters_digest()}
        _, rows, stats = run_online(
            folder / "arms" / name,
            {**_arm_key(cfg, c, d, lin), "arm": name, **who},
            None if by_name else cfg.agent_folder,
            make,
            x0_all[:n],
            Rr,
            episode_steps=cfg.episode_steps,
            chunk=min(cfg.chunk, n),
            disturbance=episodes_of,
            desc=name,
            plant=rp,
            controller=proposer,
        )
        left = sum(int(r["left_R"]) for r in rows)
        arms[name] = {
            "check": c,
            "disturbance": d,
            "episodes": n,
            "episodes_left_R_r": left,
            "left_percent": 100.0 * left / n,
            "steps_outside_R_r": int(sum(r["steps_outside_R"] for r in rows)),
            **stats,
            # the worst-case search's own cost per step (this invocation's steps; None if none)
            "disturbance_seconds_per_step": (
                dist.seconds / dist.calls if d == "worst" and dist.calls else None
            ),
            "wall_seconds": time.perf_counter() - t0,
            "movement": rows_summary(rows, spec),
        }
    _figures(cfg, rcis, offline, x_test[:2], lqr, rp)
    _write(
        folder, cfg, arms, f_off, offline_table, test_digest, t_start, rp, checks, search,
        learning,
    )  # fmt: skip
    return folder


def _offline_test(cfg: OnlineRobustConfig, f_off: Any) -> str:
    """What the offline failure rates are measured on."""
    return (
        f"{f_off.n_episodes} initial states uniform in R_r (seed {cfg.evaluation.seed}), "
        f"{cfg.episode_steps} steps of the nominal plant FMU; a failure is an episode that "
        "leaves R_r"
    )


def _offline_table(
    cfg: OnlineRobustConfig, f_off: Any, rp: ResolvedPlant, folder: Path, test_plant: Any,
    x_test: Any, Rr: Any,
) -> dict[str, Any]:  # fmt: skip
    """The offline failure table: the RCIS agent's rate ``f_off`` beside the agent trained
    without any set (on R_r's test states and, with ``cis_file``, on the CIS's)."""
    from controllers.ppo import CISPPO

    spec = rp.spec
    without_folder = _without_agent(cfg)
    without = CISPPO.load(without_folder, spec)
    f_without = failure_rate(without.act_batch, test_plant, Rr, x_test, cfg.episode_steps)
    on_cis = None
    if cfg.cis_file:  # the paper's 34.30% test: states in the CIS R, a failure leaves R
        R_cis, _ = load_safe_set(cfg.cis_file, spec, None if cfg.plant.is_default else rp)
        (folder / "cis-test").mkdir(exist_ok=True)
        cis_path, _ = prepare_test_states(folder / "cis-test", R_cis, cfg.evaluation, spec)
        x_cis = np.loadtxt(cis_path, delimiter=",", skiprows=1, ndmin=2)
        on_cis = failure_rate(without.act_batch, test_plant, R_cis, x_cis, cfg.episode_steps)
    paper = cfg.plant.is_default  # the paper's numbers are the CSTR's: none beside another's
    return {
        "test": _offline_test(cfg, f_off),
        "rcis_agent": {
            "agent": str(cfg.agent_folder),
            "trained_on": "R_r: initial states, reward set and state reset",
            "failure_percent": 100 * f_off.rate,
            "paper_percent": PAPER["offline_failure_percent_rcis_agent"] if paper else None,
        },
        "without_rcis_agent": {
            "agent": str(without_folder),
            "trained_on": "the box X: initial states, reward set and state reset (no set)",
            "failure_percent": 100 * f_without.rate,
            "paper_percent": PAPER["offline_failure_percent_without_rcis_agent"] if paper else None,
            "failure_percent_on_cis_test": None if on_cis is None else 100 * on_cis.rate,
            "cis_test": None
            if on_cis is None
            else (
                f"{on_cis.n_episodes} initial states uniform in the CIS of {cfg.cis_file} "
                f"(seed {cfg.evaluation.seed}); a failure leaves the CIS (the test of the "
                "paper's 34.30%, Sec. 5.4)"
            ),
        },
    }


def _figures(
    cfg: OnlineRobustConfig, rcis: Any, agent: Any, x0: Any, lqr: Any, rp: ResolvedPlant
) -> None:
    """Two episodes of the offline agent under uniform w from the same starts and the same
    disturbance draws, once per check (``max_itr = 0``: the agent itself plus the backup)."""
    from dataclasses import replace

    from controllers.closed_loop import run_closed_loop
    from studies.plots import plot_compared_inputs, plot_compared_states

    plant, W = model_plant(rp), rp.spec.W
    runs: dict[str, list[Any]] = {}
    for c in [c for c in cfg.checks if c != "milp"]:
        sup = SafetySupervisor(
            _study_check(c, rcis.polytope, cfg.linearizer, rp), agent, rcis,
            replace(cfg.supervisor, max_itr=0),
            backup_controller=lqr, env_config=cfg.env,
        )  # fmt: skip
        runs[f"{c} check"] = [
            run_closed_loop(plant, agent, x, cfg.episode_steps, supervisor=sup,
                            disturbance=UniformDisturbance(W),
                            rng=np.random.default_rng([cfg.disturbance_seed, 10_000 + j]))
            for j, x in enumerate(x0)
        ]  # fmt: skip
    tag = f"offline RCIS agent under uniform w, per check ({cfg.preset})"
    plot_compared_states(
        runs, rcis.polytope, cfg.folder / "state_trajectories.png", "RCIS $R_r$",
        "State trajectories, " + tag,
    )  # fmt: skip
    plot_compared_inputs(runs, cfg.folder / "input_trajectories.png", "Input trajectories, " + tag)


def _write(
    folder: Path,
    cfg: OnlineRobustConfig,
    arms: dict[str, Any],
    f_off: Any,
    offline_table: dict[str, Any],
    test_digest: str,
    t_start: float,
    rp: ResolvedPlant,
    checks: dict[str, SafetyCheck],
    worst_search: dict[str, Any] | None,
    learning: bool,
) -> None:
    cols = ["arm", "check", "disturbance", "episodes", "episodes_left_R_r", "left_percent",
            "steps_outside_R_r", "unsafe_proposals", "resolved_by_retraining",
            "backup_controller", "backup_table", "updates", "mean_seconds_safe_step",
            "disturbance_seconds_per_step", "wall_seconds"]  # fmt: skip
    write_csv_atomic(
        folder / "arms.csv", cols, [[k] + [a[c] for c in cols[1:]] for k, a in arms.items()]
    )
    results = {
        "study": STUDY,
        "plant": rp.provenance(),
        "config": to_dict(cfg),
        "set_file": cfg.set_file,
        "set_sha256": file_digest(cfg.set_file),
        "controller": cfg.controller,
        "learns": learning,
        "agent": None if cfg.controller != "agent" else str(cfg.agent_folder),
        "test_states_sha256": test_digest,
        "offline_failure_percent": 100 * f_off.rate,
        "n_test": f_off.n_episodes,
        "offline_failure_table": offline_table,
        "episodes_note": (
            f"every arm runs {cfg.episodes} episodes except the MILP's ({cfg.milp_episodes}): "
            "each MILP costs milliseconds of HiGHS (bench_robust.py), 2e6 of them hours; the "
            "MILP computes the closed form's number (tested to 1e-6 on 10,000 cases, identical "
            "decisions), so the closed-form arms stand for it at full scale"
        ),
        "wall_seconds_note": "per arm and total: this invocation only (resumed arms count ~0)",
        "arms": arms,
        "disturbances": {d: DISTURBANCE_NOTES[d] for d in cfg.disturbances},
        "worst_case_search": worst_search,
        "checks": {c: _describe(chk) for c, chk in checks.items()},
        "paper": PAPER,
        "wall_seconds_total": time.perf_counter() - t_start,
    }
    write_json_atomic(folder / "results.json", seal(results))
    _plot(folder, arms, cfg)
    paper = cfg.plant.is_default
    W = rp.spec.W
    w_text = (
        f"|w| <= {W.hi.tolist()}"
        if np.all(W.lo == -W.hi)
        else f"w in {W.lo.tolist()}..{W.hi.tolist()}"
    )
    print(f"\nRobust online stability ({cfg.preset}; plant {rp.name}; W = {w_text})")
    print(f"offline failure rates on {offline_table['test']}:")
    print(f"  {'agent':<34}{'ours':>8}" + (f"{'paper':>8}" if paper else ""))

    def pp(v: Any) -> str:
        return f"{v:>7.2f}%" if paper and v is not None else ""

    if cfg.controller != "agent" or not learning:
        learn = "learns online" if learning else "does not learn: retraining off (max_itr = 0)"
        print(f"controller {cfg.controller}   ({learn})")
    first = "trained with the RCIS" if cfg.controller == "agent" else f"controller {cfg.controller}"
    for key, name in (
        ("rcis_agent", first),
        ("without_rcis_agent", "trained without RCIS (box X)"),
    ):
        row = offline_table[key]
        if row is not None:
            print(f"  {name:<34}{row['failure_percent']:>7.2f}%{pp(row['paper_percent'])}")
    w = offline_table["without_rcis_agent"]
    if w is not None and w["failure_percent_on_cis_test"] is not None:
        print(
            f"  {'  the same, on the CIS test':<34}{w['failure_percent_on_cis_test']:>7.2f}%"
            f"{pp(w['paper_percent'])}  ({w['cis_test']})"
        )
    print(
        f"{'check':<13}{'disturbance':<13}{'episodes':>9}{'left R_r':>9}{'steps out':>10}"
        f"{'unsafe':>8}{'updates':>8}{'µs/safe':>9}{'µs/w':>8}"
    )
    for a in arms.values():
        dw = a.get("disturbance_seconds_per_step")
        print(
            f"{a['check']:<13}{a['disturbance']:<13}{a['episodes']:>9}"
            f"{a['episodes_left_R_r']:>9}{a['steps_outside_R_r']:>10}{a['unsafe_proposals']:>8}"
            f"{a['updates']:>8}{1e6 * a['mean_seconds_safe_step']:>9.1f}"
            + (f"{1e6 * dw:>8.0f}" if dw is not None else f"{'':>8}")
        )
    for d in dict.fromkeys(a["disturbance"] for a in arms.values()):
        print(f"  {d}: {DISTURBANCE_NOTES[d]}")
    if paper:
        print("paper: MILP 0 of 10,000 left R_r; nominal check 0.28%")
    print(f"results: {cfg.folder}", file=sys.stderr)


def _describe(check: Any) -> dict[str, Any]:
    """What ran as a check (kind, backend or linearizer), without its region (the set file)."""
    d = dict(check.describe())
    d.pop("region", None)
    return d


def _plot(folder: Path, arms: dict[str, Any], cfg: OnlineRobustConfig) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from plantsim.io import save_figure_atomic

    names = list(arms)
    vals = [arms[k]["left_percent"] for k in names]
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    colors = ["C3" if arms[k]["check"] == "nominal" else "C0" for k in names]
    ax.bar(range(len(names)), vals, color=colors)
    for i, k in enumerate(names):
        a = arms[k]
        ax.annotate(f"{a['episodes_left_R_r']}/{a['episodes']}", (i, vals[i]), ha="center",
                    xytext=(0, 3), textcoords="offset points", fontsize=8)  # fmt: skip
    ax.set_xticks(range(len(names)), names, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("episodes leaving $R_r$ (%)")
    if "nominal-uniform" in names and cfg.plant.is_default:  # the paper's necessity experiment
        i = names.index("nominal-uniform")
        from studies.plots import PAPER_MARK

        ax.plot(i, PAPER["left_R_r_nominal_percent"], **PAPER_MARK,
                label="paper, nominal check (0.28%)")  # fmt: skip
        ax.legend(fontsize=8, loc="upper left")
    ax.set_title(
        f"Episodes leaving $R_r$ per check and disturbance (paper Sec. 6.2; {cfg.preset})",
        fontsize=10,
    )
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    save_figure_atomic(fig, folder / "exits.png", dpi=150)
    plt.close(fig)


class OnlineRobust(Study):
    """The online-robust study on the command line: plantsim study online-robust."""

    name = STUDY
    help = "worst-case vs nominal checks under disturbance: exits from R_r (Sec. 6.2)"
    order = 4
    config = OnlineRobustConfig
    presets = "online_robust"
    title = "Online under disturbance (Sec. 6.2)"
    needs = ("sets", "robust-agent")  # the agent without RCIS it trains itself
    set_file = "rcis"
    report = "studies.report.sections:ONLINE_ROBUST"

    def run(self, config: OnlineRobustConfig) -> Path:
        return main(config)

    @classmethod
    def stages(cls, preset: str, root: Path, *, moved: bool) -> tuple[RunStage, ...]:
        """The RCIS agent first (``robust-agent``: run 1 of offline-training on the RCIS,
        under ``<root>/robust``, where :attr:`OnlineRobustConfig.agent_folder` looks), then
        its own stage."""
        rcis, out = str(root / "sets" / "rcis.json"), str(root / "robust")
        argv = ("study", "offline-training", "--preset", preset, "--runs", "1",
                "--set-file", rcis, "--out", out)  # fmt: skip
        agent = RunStage(
            "robust-agent",
            argv,
            takes_workers=True,  # offline-training runs a sweep
            folder=root / "robust" / "offline-training" / preset,
            study="offline-training",
            title="RCIS-trained agent (Sec. 6.1, Fig. 8)",
        )
        return (agent, cls.run_stage(preset, root, moved=moved))
