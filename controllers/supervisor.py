"""The Safety Supervisor: paper Algorithm 2 with online retraining and a certified backup.

At each state ``x_k`` of the online loop (paper Sec. 3.2, Fig. 1):

1. the agent proposes ``u = π(x_k)`` (its deterministic action);
2. a :class:`~controllers.safety.SafetyCheck` predicts ``x̂'`` with the **model** and tests it
   against ``R`` (nominal, or worst case over ``W`` for the robust checks);
3. safe: ``u`` is applied. Unsafe and fewer than ``max_itr`` updates made: the agent is updated
   with ``n_tuples`` tuples gathered at ``x_k`` — inputs drawn from its stochastic policy there,
   each scored by the offline environment's own reward and state-reset code
   (:class:`~plantsim.envs.TransitionRules`: ``r1`` if ``x̂' ∈ R`` else ``r2``; ``x̂' := x_k``
   when it leaves ``R``) — and asked again;
4. after ``max_itr`` updates: the backup controller's input if its own prediction is safe, else
   the set's **certified backup table** (:class:`~plantsim.invariance.BackupTable`).

Guarantee. The backup table holds, for every grid cell that meets ``R``, an input whose successor
box — an enclosure of ``f(x, u, w)`` over the whole cell (and all ``w ∈ W`` for an RCIS) — lies in
``R`` (see :mod:`plantsim.invariance` for the enclosure's one assumption). Every input the
supervisor applies at ``x_k ∈ R`` is therefore either checked (``x̂' ∈ R`` with the check's
tolerance covering model–plant disagreement) or certified, so ``x_{k+1} ∈ R`` for **any finite**
``max_itr``, including 0 — stronger than the paper's Theorem 1, which needs ``max_itr = ∞``.
Outside ``R`` nothing is promised: the supervisor records ``outside_set``, warns once, and uses
the backup controller (or, without one, the agent's proposal).

Beyond the paper, the online update carries an **anchor** (see
:meth:`controllers.ppo.CISPPO.online_update`): the policy's mean is held near known-safe actions —
a uniform (reservoir) sample of the agent's own checked-safe steps, plus the *lessons*: at every
state where the agent was unsafe, the input finally applied (retrained, backup controller or
certified table). Plain PPO updates at single states were measured to make the agent worse
elsewhere (the network is global); the anchor keeps them local and lets the agent learn the
backup's action instead of being rescued at the same place again.

Every step yields a :class:`Decision` — source of the applied input, tries, updates, ``x̂'``,
margin, a reason code and text, the time spent — which the closed-loop runner stores; nothing
falls back silently.

The supervisor never imports the PPO module: an agent is anything with ``act``, ``sample`` and
``online_update`` (:class:`OnlineAgent`).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.base import Certified, Controller
from controllers.safety import SafetyCheck
from plantsim.config import ConfigError
from plantsim.envs import EnvConfig, StageReward, TransitionRules
from plantsim.spec import SpecError

__all__ = [
    "BackupSource",
    "Decision",
    "OnlineAgent",
    "SafetySupervisor",
    "SupervisorConfig",
    "SupervisorStats",
    "SOURCES",
    "REASONS",
    "decision_columns",
]

SOURCES = ("agent", "retrained", "backup_controller", "backup_table", "outside")
"""Where an applied input came from: the agent's first proposal, the agent after online
updates at this state, the backup controller, the certified backup table, or (outside ``R``)
whatever the fallback gave."""

REASONS = {
    "safe": "the agent's action keeps the predicted state in R",
    "retrained": "the agent's action became safe after online updates at this state",
    "max_itr_controller": "no safe action after max_itr updates; the backup controller's is safe",
    "max_itr_table": "no safe action after max_itr updates; certified input of the backup table",
    "outside_set": "the state is outside R: nothing is guaranteed; backup controller used",
    "outside_set_agent": "the state is outside R: nothing is guaranteed; no backup controller, "
    "the agent's action applied",
}
"""Reason codes of a :class:`Decision` and their texts."""


@runtime_checkable
class OnlineAgent(Protocol):
    """What Algorithm 2 needs of an agent: act, sample its stochastic policy, be updated."""

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """Deterministic input ``(n_u,)`` at state ``x`` ``(n_x,)``."""
        ...

    def sample(self, x: ArrayLike, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        """``n`` inputs ``(n, n_u)`` from the stochastic policy at one state ``x``."""
        ...

    def online_update(
        self,
        x: ArrayLike,
        u: ArrayLike,
        r: ArrayLike,
        x_next: ArrayLike,
        *,
        learning_rate: float,
        n_epochs: int,
        anchor_x: ArrayLike | None = None,
        anchor_u: ArrayLike | None = None,
        anchor_weight: float = 0.0,
    ) -> dict[str, float]:
        """One policy update from tuples ``(x, u, r, x̂')`` (paper Alg. 2, "Update RL policy")."""
        ...


class BackupSource(Protocol):
    """A certified backup: ``backup_input(x)`` for any ``x`` in ``R`` (e.g. an InvariantSet)."""

    def backup_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """A certified safe input for ``x``."""
        ...


@dataclass(frozen=True)
class SupervisorConfig:
    """Settings of :class:`SafetySupervisor` (Algorithm 2 and its online update).

    The update's settings are the supervisor's own, not the offline PPO preset's: the offline
    learning rate (1e-4) moves the policy too little per update to resolve an unsafe state, and
    plain PPO updates at single states were measured to make the agent worse elsewhere (the
    anchor term, see :meth:`controllers.ppo.CISPPO.online_update`).
    """

    max_itr: int = 10
    """Online updates allowed at one state before the backup (paper ``maxItr``; 0: backup at
    once)."""
    n_tuples: int = 10
    """Tuples per update, drawn from the stochastic policy at ``x_k`` (paper Sec. 6.3: 10)."""
    learning_rate: float = 1e-3
    """Adam step size of each online update."""
    n_epochs: int = 10
    """Gradient steps per online update (full batch)."""
    anchor_weight: float = 1.0
    """Weight of the anchor term (0: the paper's plain PPO update)."""
    anchor_size: int = 256
    """How many states with a checked-safe agent action serve as anchors: a uniform sample
    (reservoir) over every such step so far, so the anchors cover where the loop has been."""
    anchor_sampling: str = "reservoir"
    """``"reservoir"`` (uniform over all safe steps so far) or ``"recent"`` (the last ones)."""
    lesson_size: int = 512
    """How many corrections are kept as anchors too: at a state where the agent was unsafe, the
    input finally applied (retrained, backup controller or certified table) — so the agent learns
    the backup's safe action instead of being rescued at the same place again (beyond the
    paper; 0 turns it off)."""
    use_backup_controller: bool = True
    """After ``max_itr``: try the backup controller (if given) before the backup table."""
    seed: int = 0
    """Seed of the generator that draws the tuples' inputs."""

    def __post_init__(self) -> None:
        if self.anchor_sampling not in ("reservoir", "recent"):
            raise ConfigError(
                f"SupervisorConfig.anchor_sampling = {self.anchor_sampling!r} is not valid; "
                "choose one of: reservoir, recent"
            )
        for name in ("max_itr", "anchor_size", "lesson_size", "seed"):
            if getattr(self, name) < 0:
                raise ConfigError(
                    f"SupervisorConfig.{name} must be >= 0, got {getattr(self, name)}"
                )
        for name in ("n_tuples", "n_epochs"):
            if getattr(self, name) < 1:
                raise ConfigError(
                    f"SupervisorConfig.{name} must be >= 1, got {getattr(self, name)}"
                )
        if not (self.learning_rate > 0 and np.isfinite(self.learning_rate)):
            raise ConfigError(
                f"SupervisorConfig.learning_rate must be > 0, got {self.learning_rate}"
            )
        if not (self.anchor_weight >= 0 and np.isfinite(self.anchor_weight)):
            raise ConfigError(
                f"SupervisorConfig.anchor_weight must be >= 0, got {self.anchor_weight}"
            )


@dataclass(frozen=True)
class Decision:
    """What the supervisor did at one step (stored by the runner, one per step).

    Attributes:
        u_proposed: the agent's first proposal ``(n_u,)``.
        u_applied: the input applied ``(n_u,)``.
        source: one of :data:`SOURCES`.
        tries: proposals checked (1 + updates for the agent; 0 outside R).
        updates: online updates made at this state.
        x_pred: the check's prediction for the applied input ``(n_x,)`` (NaN where none was made).
        margin: its scaled margin to the boundary of R (NaN where none was made).
        reason: a key of :data:`REASONS`.
        seconds: wall time of the decision (s).
    """

    u_proposed: NDArray[np.float64]
    u_applied: NDArray[np.float64]
    source: str
    tries: int
    updates: int
    x_pred: NDArray[np.float64]
    margin: float
    reason: str
    seconds: float

    @property
    def text(self) -> str:
        """The reason in words."""
        return REASONS[self.reason]

    @property
    def intervened(self) -> bool:
        """True when the applied input is not the agent's first proposal."""
        return self.source != "agent"


@dataclass
class SupervisorStats:
    """Counters since construction (or :meth:`SafetySupervisor.reset_stats`)."""

    steps: int = 0
    unsafe_proposals: int = 0
    """Steps whose first proposal was unsafe."""
    resolved_by_retraining: int = 0
    updates: int = 0
    backup_controller: int = 0
    backup_table: int = 0
    outside: int = 0
    seconds_safe: float = 0.0
    """Total time of steps whose first proposal was safe."""
    seconds_retraining: float = 0.0
    """Total time of steps that needed updates or the backup."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready counters plus derived shares."""
        d = dict(self.__dict__)
        d["resolved_share"] = self.resolved_by_retraining / max(self.unsafe_proposals, 1)
        d["mean_seconds_safe_step"] = self.seconds_safe / max(self.steps - self.unsafe_proposals, 1)
        d["mean_seconds_unsafe_step"] = self.seconds_retraining / max(self.unsafe_proposals, 1)
        return d


class SafetySupervisor:
    """Paper Algorithm 2 between an agent and the plant.

    Args:
        check: the safety check (its ``region`` is ``R``).
        agent: the agent to supervise and update online.
        backup: the certified backup (an :class:`~plantsim.invariance.InvariantSet` or its
            :class:`~plantsim.invariance.BackupTable`) for ``R``.
        config: Algorithm 2 and update settings.
        backup_controller: optional stabilizing controller (e.g. the LQR) tried before the table.
        env_config: the offline environment's reward and reset settings (paper eq. 28 default).
        reward_in: the offline environment's ``r1`` (an objective), if not the constant.

    Example:
        sup = SafetySupervisor(NominalCheck(FMUModel(cstr_plant()), cis.polytope), agent, cis)
        traj = run_closed_loop(plant, agent, x0, 200, supervisor=sup)
    """

    def __init__(
        self,
        check: SafetyCheck,
        agent: OnlineAgent,
        backup: BackupSource,
        config: SupervisorConfig | None = None,
        *,
        backup_controller: Controller | None = None,
        env_config: EnvConfig | None = None,
        reward_in: StageReward | None = None,
    ) -> None:
        self.check = check
        self.agent = agent
        self.backup = backup
        self.config = config or SupervisorConfig()
        self.backup_controller = backup_controller
        self.spec = check.spec
        self.region = check.region
        self.rules = TransitionRules(self.spec, self.region, env_config or EnvConfig(), reward_in)
        self.stats = SupervisorStats()
        self._rng = np.random.default_rng(self.config.seed)
        nx, nu, cfg = self.spec.n_x, self.spec.n_u, self.config
        self._safe = _Memory(cfg.anchor_size, nx, nu, cfg.anchor_sampling, [cfg.seed, 1])
        self._lessons = _Memory(cfg.lesson_size, nx, nu, "recent", [cfg.seed, 2])
        self._warned_outside = False
        self._nan_x = np.full(nx, np.nan)
        self._A, self._b = self.region.A, self.region.b

    # -- lifecycle ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the episode-level state (the outside-R warning); the agent keeps what it
        learned, the anchors stay (they are knowledge, not episode state)."""
        self._warned_outside = False

    def reset_stats(self) -> None:
        """Zero the counters."""
        self.stats = SupervisorStats()

    def rng_state(self) -> dict[str, Any]:
        """The tuple generator's state plus the anchors (to resume a run exactly)."""
        return {
            "rng": self._rng.bit_generator.state,
            "safe": self._safe.state(),
            "lessons": self._lessons.state(),
        }

    def set_rng_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`rng_state` returned."""
        self._rng.bit_generator.state = state["rng"]
        self._safe.set_state(state["safe"])
        self._lessons.set_state(state["lessons"])

    # -- the runner-facing adapter ----------------------------------------------------------------
    def certify(self, x: ArrayLike, u: ArrayLike) -> Certified:
        """Algorithm 2 at ``x`` starting from the proposal ``u``; the :class:`Decision` rides
        along as ``Certified.record``."""
        d = self.decide(x, u)
        return Certified(d.u_applied, d.intervened, d.reason if d.intervened else "", d)

    # -- Algorithm 2 ------------------------------------------------------------------------------
    def decide(self, x: ArrayLike, u: ArrayLike | None = None) -> Decision:
        """Choose the input at state ``x`` (Algorithm 2); ``u`` is the agent's proposal (asked
        for if None).

        Raises:
            SpecError: ``x`` or ``u`` has the wrong shape or is not finite.
        """
        t0 = time.perf_counter()
        spec, cfg = self.spec, self.config
        xa = np.asarray(x, dtype=np.float64)
        if xa.shape != (spec.n_x,) or not np.all(np.isfinite(xa)):
            raise SpecError(
                f"state must be finite with shape ({spec.n_x},) {spec.state_names}, got {xa!r}"
            )
        u0 = self.agent.act(xa) if u is None else np.asarray(u, dtype=np.float64)
        if u0.shape != (spec.n_u,) or not np.all(np.isfinite(u0)):
            raise SpecError(
                f"input must be finite with shape ({spec.n_u},) {spec.input_names}, got {u0!r}"
            )
        st = self.stats
        st.steps += 1
        if np.any(self._A @ xa > self._b):  # x outside R (the polytope's own test, inlined)
            return self._outside(xa, u0, t0)
        v = self.check.check(xa, u0)
        if v.safe[0]:
            self._safe.add(xa, u0)
            dt = time.perf_counter() - t0
            st.seconds_safe += dt
            return Decision(u0, u0, "agent", 1, 0, v.x_pred[0], float(v.margin[0]), "safe", dt)
        st.unsafe_proposals += 1
        u_k, updates = u0, 0
        while updates < cfg.max_itr:
            self._update_at(xa)
            updates += 1
            u_k = np.asarray(self.agent.act(xa), dtype=np.float64)
            if not np.all(np.isfinite(u_k)):
                continue  # a broken proposal is unsafe by definition
            v = self.check.check(xa, u_k)
            if v.safe[0]:
                st.updates += updates
                st.resolved_by_retraining += 1
                self._lessons.add(xa, u_k)
                dt = time.perf_counter() - t0
                st.seconds_retraining += dt
                return Decision(
                    u0, u_k, "retrained", 1 + updates, updates, v.x_pred[0],
                    float(v.margin[0]), "retrained", dt,
                )  # fmt: skip
        st.updates += updates
        d = self._backup(xa, u0, updates, t0)
        st.seconds_retraining += d.seconds
        return d

    # -- pieces ---------------------------------------------------------------------------------
    def _update_at(self, x: NDArray[np.float64]) -> None:
        """One online update with ``n_tuples`` tuples at ``x`` (paper Alg. 2, state reset)."""
        cfg = self.config
        n = cfg.n_tuples
        xs = np.broadcast_to(x, (n, self.spec.n_x))
        us = self.agent.sample(x, n, self._rng)
        v = self.check.check(xs, us)
        # the offline env's reward and reset (paper eq. 28, Sec. 3.1), on the check's prediction
        reward, x_next, *_ = self.rules.apply(np.array(xs), us, v.x_pred)
        # a robust check may call a nominally-inside prediction unsafe: score by the verdict
        reward = np.where(v.safe, reward, self.rules.cfg.r2)
        x_next = np.where(v.safe[:, None], x_next, xs)
        ax, au = self._anchors()
        self.agent.online_update(
            xs,
            us,
            reward,
            x_next,
            learning_rate=cfg.learning_rate,
            n_epochs=cfg.n_epochs,
            anchor_x=ax,
            anchor_u=au,
            anchor_weight=cfg.anchor_weight,
        )

    def _anchors(self) -> tuple[NDArray[np.float64] | None, NDArray[np.float64] | None]:
        """The anchor states and inputs: sampled safe steps plus the kept corrections."""
        xs, us = self._safe.items()
        xl, ul = self._lessons.items()
        if len(xs) + len(xl) == 0:
            return None, None
        return np.vstack([xs, xl]), np.vstack([us, ul])

    def _backup(
        self, x: NDArray[np.float64], u0: NDArray[np.float64], updates: int, t0: float
    ) -> Decision:
        st, tries = self.stats, 1 + updates
        if self.config.use_backup_controller and self.backup_controller is not None:
            ub = np.asarray(self.backup_controller.act(x), dtype=np.float64)
            v = self.check.check(x, ub)
            if v.safe[0]:
                st.backup_controller += 1
                self._lessons.add(x, ub)
                return Decision(
                    u0, ub, "backup_controller", tries, updates, v.x_pred[0],
                    float(v.margin[0]), "max_itr_controller", time.perf_counter() - t0,
                )  # fmt: skip
        ub = np.asarray(self.backup.backup_input(x), dtype=np.float64).reshape(self.spec.n_u)
        v = self.check.check(x, ub)  # for the record only: the table's input is certified
        st.backup_table += 1
        self._lessons.add(x, ub)
        return Decision(
            u0, ub, "backup_table", tries, updates, v.x_pred[0], float(v.margin[0]),
            "max_itr_table", time.perf_counter() - t0,
        )  # fmt: skip

    def _outside(self, x: NDArray[np.float64], u0: NDArray[np.float64], t0: float) -> Decision:
        self.stats.outside += 1
        if not self._warned_outside:
            warnings.warn(
                f"state {x.tolist()} is outside R: the Safety Supervisor guarantees nothing "
                "there (recorded as 'outside_set')",
                RuntimeWarning,
                stacklevel=3,
            )
            self._warned_outside = True
        if self.backup_controller is not None:
            ub = np.asarray(self.backup_controller.act(x), dtype=np.float64)
            reason = "outside_set"
        else:
            ub, reason = u0, "outside_set_agent"
        return Decision(
            u0, ub, "outside", 0, 0, self._nan_x, float("nan"), reason, time.perf_counter() - t0
        )


class _Memory:
    """A fixed-size buffer of ``(x, u)`` pairs: a uniform reservoir sample of everything added
    (Vitter's algorithm R, own generator) or the most recent ones."""

    def __init__(self, size: int, n_x: int, n_u: int, mode: str, seed: list[int]) -> None:
        self.size, self.mode = size, mode
        self.x = np.zeros((size, n_x))
        self.u = np.zeros((size, n_u))
        self.seen = 0
        self._rng = np.random.default_rng(seed)

    def add(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> None:
        if self.size == 0:
            return
        if self.seen < self.size:
            i = self.seen
        elif self.mode == "recent":
            i = self.seen % self.size
        else:
            i = int(self._rng.integers(0, self.seen + 1))
        self.seen += 1
        if i < self.size:
            self.x[i] = x
            self.u[i] = u

    def items(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = min(self.seen, self.size)
        return self.x[:n], self.u[:n]

    def state(self) -> dict[str, Any]:
        return {
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "seen": self.seen,
            "rng": self._rng.bit_generator.state,
        }

    def set_state(self, d: dict[str, Any]) -> None:
        self.x = np.asarray(d["x"], dtype=np.float64).reshape(self.x.shape)
        self.u = np.asarray(d["u"], dtype=np.float64).reshape(self.u.shape)
        self.seen = int(d["seen"])
        self._rng.bit_generator.state = d["rng"]


def decision_columns(decisions: list[Decision]) -> dict[str, Any]:
    """Decisions as columns (arrays) for CSV/NPZ output and counting."""
    return {
        "source": [d.source for d in decisions],
        "tries": np.array([d.tries for d in decisions], dtype=np.int64),
        "updates": np.array([d.updates for d in decisions], dtype=np.int64),
        "margin": np.array([d.margin for d in decisions]),
        "reason": [d.reason for d in decisions],
        "seconds": np.array([d.seconds for d in decisions]),
    }
