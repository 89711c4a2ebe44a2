"""The Safety Supervisor: paper Algorithm 2 with online retraining and a certified backup.

At each state ``x_k`` of the online loop (paper Sec. 3.2, Fig. 1):

1. the agent proposes ``u = π(x_k)`` (its deterministic action);
2. the proposal is **validated** (see below), then a :class:`~controllers.safety.SafetyCheck`
   predicts ``x̂'`` with the **model** and tests it against ``R`` (nominal, or worst case over
   ``W`` for the robust checks);
3. safe: ``u`` is applied. Unsafe and fewer than ``max_itr`` updates made: the agent is updated
   with ``n_tuples`` tuples gathered at ``x_k`` — inputs drawn from its stochastic policy there,
   each scored by the offline environment's own reward and state-reset code
   (:class:`~plantsim.transitions.TransitionRules`: ``r1`` if ``x̂' ∈ R`` else ``r2``; ``x̂' := x_k``
   when it leaves ``R``) — and asked again;
4. after ``max_itr`` updates: the backup controller's input if it passes the same validation and
   check, else the set's **certified backup table** (:class:`~plantsim.invariance.BackupTable`).

Validation, one way for every input that could reach the plant — the agent's proposal, the
retrained agent's, the backup controller's and the backup table's. An input is first made an
array of real numbers of shape ``(n_u,)``: any array with exactly ``n_u`` entries along at most
one axis longer than 1 is *normalized* to ``(n_u,)`` (``(1, n_u)``, ``(n_u, 1)``, and for one
input also ``()`` and ``(1, 1)``); anything else — a batch ``(n, n_u)`` with ``n > 1``, an empty
or a reshaped array such as ``(2, 2)`` for four inputs, a ragged list, ``None``, booleans,
complex numbers, strings — is refused as ``"wrong shape (...)"`` or ``"not real numbers
(...)"``. A normalized input that is not finite (``"not finite"``) or lies outside the box ``U``
(``"outside U"``, bounds inclusive, as the FMU's declared range) is refused too. A refused input is
**unsafe**: it is never passed to the model and never applied, and it is recorded (who proposed
it and why) in :attr:`Decision.rejected`; the supervisor goes on as for an unsafe prediction
(update, ask again, backup). The input applied, and the proposal recorded, always has shape
``(n_u,)`` (a proposal that could not be normalized is recorded as NaN). A refused table input
cannot be replaced (the table is the last resort): it raises a :class:`~plantsim.spec.SpecError`
naming the table as not fitting the plant. The inputs the update draws from the policy are
validated the same way: refused rows never reach the model and are scored as unsafe (a
non-finite row is left out of the update).

Guarantee. The backup table holds, for every grid cell that meets ``R``, an input whose successor
box — an enclosure of ``f(x, u, w)`` over the whole cell (and all ``w ∈ W`` for an RCIS) — lies in
``R`` (see :mod:`plantsim.invariance` for the enclosure's one assumption). Every input the
supervisor applies at ``x_k ∈ R`` is therefore either checked (``x̂' ∈ R`` with the check's
tolerance covering model–plant disagreement) or certified, so ``x_{k+1} ∈ R`` for **any finite**
``max_itr``, including 0 — stronger than the paper's Theorem 1, which needs ``max_itr = ∞``
(:class:`SupervisorConfig` refuses an infinite one: an agent that never learns would never be
left). Outside ``R`` nothing is promised: the supervisor records ``outside_set``, warns once, and
uses the backup controller's input, or without a valid one the agent's proposal, or without a
valid one either the table's input for the state's grid cell (certified for the whole cell) —
each validated as above, none checked with the model (the check's verdict means nothing there).

Beyond the paper, the online update carries an **anchor** (see
:meth:`controllers.ppo.CISPPO.online_update`): the policy's mean is held near known-safe actions —
a uniform (reservoir) sample of the agent's own checked-safe steps, plus the *lessons*: at every
state where the agent was unsafe, the input finally applied (retrained, backup controller or
certified table). Plain PPO updates at single states were measured to make the agent worse
elsewhere (the network is global); the anchor keeps them local and lets the agent learn the
backup's action instead of being rescued at the same place again.

Every step yields a :class:`Decision` — source of the applied input, tries, updates, ``x̂'``,
margin, a reason code and text, every input refused on the way and why, the time spent — which
the closed-loop runner stores; nothing falls back silently. A step that raises (a bad state, a
failing model, a refused table input) changes no counter of :class:`SupervisorStats`.

The supervisor never imports the PPO module: an agent is anything with ``act``, ``sample`` and
``online_update`` (:class:`OnlineAgent`).
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.base import Certified, Controller
from controllers.safety import SafetyCheck, Verdict
from plantsim.config import ConfigError
from plantsim.env_config import EnvConfig
from plantsim.spec import SpecError
from plantsim.transitions import StageReward, TransitionRules

__all__ = [
    "BackupSource",
    "Decision",
    "OnlineAgent",
    "SafetySupervisor",
    "SupervisorConfig",
    "SupervisorStats",
    "SOURCES",
    "REASONS",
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
    "outside_set_agent": "the state is outside R: nothing is guaranteed; no backup controller "
    "(or its input was refused), the agent's action applied",
    "outside_set_table": "the state is outside R: nothing is guaranteed; the backup controller's "
    "and the agent's inputs were refused (or absent), the backup table's input for the state's "
    "grid cell applied",
}
"""Reason codes of a :class:`Decision` and their texts."""

_INT_FIELDS = {
    "max_itr": (0, "online updates at one state before the backup; 0: the backup at once"),
    "n_tuples": (1, "tuples per online update"),
    "n_epochs": (1, "gradient steps per online update"),
    "anchor_size": (0, "safe steps kept as anchors; 0: none"),
    "lesson_size": (0, "corrections kept as anchors; 0: none"),
    "seed": (0, "seed of the tuple generator"),
}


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

    The integer settings must be integers (``int`` or a NumPy integer, not ``bool``; stored as
    ``int``): ``max_itr = inf`` or ``1.5`` is a :class:`~plantsim.config.ConfigError`, here as in
    :func:`~plantsim.config.from_dict`.
    """

    max_itr: int = 10
    """Online updates allowed at one state before the backup (paper ``maxItr``; 0: backup at
    once). Finite: the guarantee holds for any finite value (module docstring)."""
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
        for name, (least, what) in _INT_FIELDS.items():
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)) or v < least:
                raise ConfigError(
                    f"SupervisorConfig.{name} must be a finite integer >= {least} ({what}), "
                    f"got {v!r}"
                )
            object.__setattr__(self, name, int(v))
        for name, positive in (("learning_rate", True), ("anchor_weight", False)):
            v = getattr(self, name)
            real = (int, float, np.integer, np.floating)
            ok = isinstance(v, real) and not isinstance(v, (bool, np.bool_))
            if not (ok and math.isfinite(v) and (v > 0 if positive else v >= 0)):
                raise ConfigError(
                    f"SupervisorConfig.{name} must be a finite number {'>' if positive else '>='}"
                    f" 0, got {v!r}"
                )
        if not isinstance(self.use_backup_controller, (bool, np.bool_)):
            raise ConfigError(
                "SupervisorConfig.use_backup_controller must be true or false, got "
                f"{self.use_backup_controller!r}"
            )


@dataclass(frozen=True)
class Decision:
    """What the supervisor did at one step (stored by the runner, one per step).

    Attributes:
        u_proposed: the agent's first proposal ``(n_u,)`` (normalized; NaN where it could not
            be made an input of that shape).
        u_applied: the input applied ``(n_u,)``.
        source: one of :data:`SOURCES`.
        tries: proposals checked (1 + updates for the agent; 0 outside R).
        updates: online updates made at this state.
        x_pred: the check's prediction for the applied input ``(n_x,)`` (NaN where none was made).
        margin: its scaled margin to the boundary of R (NaN where none was made).
        reason: a key of :data:`REASONS`.
        seconds: wall time of the decision (s).
        rejected: every input refused at this step, in order, as ``(who, why)``: ``who`` is
            ``"agent"``, ``"retrained k"`` (the proposal after ``k`` updates) or
            ``"backup_controller"``; ``why`` starts with ``"not real numbers"``, ``"wrong
            shape"``, ``"not finite"``, ``"outside U"`` (refused without the model) or
            ``"unsafe"`` (the check's prediction), followed by the details.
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
    rejected: tuple[tuple[str, str], ...] = ()

    @property
    def text(self) -> str:
        """The reason in words."""
        return REASONS[self.reason]

    @property
    def why(self) -> str:
        """The reason in words and every refused input with why."""
        if not self.rejected:
            return self.text
        return f"{self.text}; refused: " + "; ".join(f"{w}: {y}" for w, y in self.rejected)

    @property
    def intervened(self) -> bool:
        """True when the applied input is not the agent's first proposal."""
        return self.source != "agent"


_new_object = object.__new__
_F64 = np.dtype(np.float64)


def _decision(
    u_proposed: NDArray[np.float64],
    u_applied: NDArray[np.float64],
    source: str,
    tries: int,
    updates: int,
    x_pred: NDArray[np.float64],
    margin: float,
    reason: str,
    seconds: float,
    rejected: tuple[tuple[str, str], ...] = (),
) -> Decision:
    """``Decision(...)`` without the frozen dataclass's per-field ``object.__setattr__`` (a few µs
    of the safe step): the same fields, the same immutable object."""
    d = _new_object(Decision)
    d.__dict__.update(
        u_proposed=u_proposed, u_applied=u_applied, source=source, tries=tries, updates=updates,
        x_pred=x_pred, margin=margin, reason=reason, seconds=seconds, rejected=rejected,
    )  # fmt: skip
    return d


@dataclass
class SupervisorStats:
    """Counters since construction (or :meth:`SafetySupervisor.reset_stats`); a step that raises
    changes none of them."""

    steps: int = 0
    unsafe_proposals: int = 0
    """Steps whose first proposal was unsafe (refused, or predicted to leave R)."""
    resolved_by_retraining: int = 0
    updates: int = 0
    backup_controller: int = 0
    backup_table: int = 0
    outside: int = 0
    seconds_safe: float = 0.0
    """Total time of steps whose first proposal was safe."""
    seconds_retraining: float = 0.0
    """Total time of steps that needed updates or the backup."""
    refused_inputs: int = 0
    """Inputs refused without the model (not real numbers, wrong shape, not finite, outside U):
    proposals, retrained proposals and backup-controller inputs."""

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
        self._nan_u = np.full(nu, np.nan)
        self._A, self._b = self.region.A, self.region.b
        self._b_list = self._b.tolist()
        # the validation's constants, as Python objects (the safe step's fast path)
        self._x_shape, self._u_shape, self._n_u = (nx,), (nu,), nu
        self._u_box = tuple(zip(self.spec.U.low, self.spec.U.high, strict=True))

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
        d = self._decide(x, u, False)  # here u is the proposal, even None (refused)
        return Certified(d.u_applied, d.intervened, d.reason if d.intervened else "", d)

    # -- validation -------------------------------------------------------------------------------
    def validate_input(self, u: Any) -> tuple[NDArray[np.float64], str]:
        """``u`` as a fresh float64 input ``(n_u,)`` and ``""``, or, when it must be refused
        (module docstring), ``(n_u,)`` (NaN where it has no such form) and why.

        Example (the CSTR, ``U = [285, 315]`` K)::

            sup.validate_input([[300.0]])  # (array([300.]), "")
            sup.validate_input([400.0])    # (array([400.]), "outside U: T_c = 400.0 K not in
                                           #  [285.0, 315.0]")
        """
        if type(u) is np.ndarray and u.dtype is _F64 and u.shape == self._u_shape:
            a = u.copy()  # the common case: what the agents return
        else:
            a, why = self._normalize(u)
            if why:
                return a, why
        # lo <= v <= hi is False for NaN too; one input (the common case) without a loop
        if self._n_u == 1:
            lo, hi = self._u_box[0]
            if lo <= a.item() <= hi:
                return a, ""
            return a, self._why_value(a)
        for v, (lo, hi) in zip(a.tolist(), self._u_box, strict=False):  # both n_u long
            if not lo <= v <= hi:
                return a, self._why_value(a)
        return a, ""

    def _normalize(self, u: Any) -> tuple[NDArray[np.float64], str]:
        try:
            raw = np.asarray(u)
        except (TypeError, ValueError) as e:  # e.g. a ragged list
            return self._nan_u.copy(), f"not real numbers ({type(e).__name__}: {e})"
        if raw.dtype.kind not in "iuf":
            return self._nan_u.copy(), f"not real numbers (dtype {raw.dtype}, value {u!r})"
        n = self._n_u
        if raw.size != n or (raw.ndim > 0 and max(raw.shape) != n):
            return self._nan_u.copy(), (
                f"wrong shape {raw.shape}: an input is ({n},) {self.spec.input_names} "
                f"(normalized from any shape with {n} entries along one axis)"
            )
        return raw.astype(np.float64).reshape(n), ""

    def _why_value(self, a: NDArray[np.float64]) -> str:
        spec = self.spec
        parts = [f"{name} = {v!r}" for name, v in zip(spec.input_names, a.tolist(), strict=True)]
        if not np.isfinite(a).all():
            return "not finite: " + ", ".join(parts)
        lo, hi = spec.U.low, spec.U.high
        out = [
            f"{parts[i]} {spec.input_units[i]} not in [{lo[i]}, {hi[i]}]"
            for i, v in enumerate(a.tolist())
            if not lo[i] <= v <= hi[i]
        ]
        return "outside U: " + ", ".join(out)

    def _why_unsafe(self, v: Verdict) -> str:
        return (
            f"unsafe: the predicted next state {v.x_pred[0].tolist()} has margin "
            f"{float(v.margin[0]):.6g} to the boundary of R, below the check's tolerance "
            f"{self.check.tolerance:g}"
        )

    def _state(self, x: ArrayLike) -> NDArray[np.float64]:
        # np.asarray returns a float64 array itself: skip the call for it (the runner's case)
        xa = x if type(x) is np.ndarray and x.dtype is _F64 else np.asarray(x, dtype=np.float64)
        # a sum is finite only if every term is (an overflow falls through to the exact test)
        if xa.shape != self._x_shape or not (
            math.isfinite(sum(xa.tolist())) or np.isfinite(xa).all()
        ):
            spec = self.spec
            raise SpecError(
                f"state must be finite with shape ({spec.n_x},) {spec.state_names}, got {xa!r}"
            )
        return xa

    # -- Algorithm 2 ------------------------------------------------------------------------------
    def decide(self, x: ArrayLike, u: ArrayLike | None = None) -> Decision:
        """Choose the input at state ``x`` (Algorithm 2); ``u`` is the agent's proposal (asked
        for if None). A proposal that is not a valid input is unsafe (module docstring).

        Raises:
            SpecError: ``x`` has the wrong shape or is not finite; the backup table's input is
                refused; ``agent.sample`` returned the wrong shape; outside ``R``, no input
                passed the validation.
        """
        return self._decide(x, u, u is None)

    def _decide(self, x: ArrayLike, u: Any, ask: bool) -> Decision:
        t0 = time.perf_counter()
        xa = self._state(x)
        u0, why = self.validate_input(self.agent.act(xa) if ask else u)
        # x outside R? The polytope's own test ``A x > b``, inlined: ``A.dot`` gives the same
        # bits as ``A @ x`` at a third of the cost, the comparison is made on Python floats.
        for ax, bi in zip(self._A.dot(xa).tolist(), self._b_list, strict=False):
            if ax > bi:
                return self._outside(xa, u0, why, t0)
        if not why:
            v = self.check.check(xa, u0)
            if v.safe[0]:
                self._safe.add(xa, u0)
                dt = time.perf_counter() - t0
                st = self.stats
                st.steps += 1
                st.seconds_safe += dt
                return _decision(u0, u0, "agent", 1, 0, v.x_pred[0], float(v.margin[0]), "safe", dt)
            rejected = [("agent", self._why_unsafe(v))]
            refused = 0
        else:
            rejected, refused = [("agent", why)], 1
        return self._retrain(xa, u0, rejected, refused, t0)

    # -- pieces ---------------------------------------------------------------------------------
    def _retrain(
        self,
        x: NDArray[np.float64],
        u0: NDArray[np.float64],
        rejected: list[tuple[str, str]],
        refused: int,
        t0: float,
    ) -> Decision:
        """The unsafe branch: updates, proposals, the backup; the counters once it is decided."""
        updates = 0
        while updates < self.config.max_itr:
            self._update_at(x)
            updates += 1
            u_k, why = self.validate_input(self.agent.act(x))
            if not why:
                v = self.check.check(x, u_k)
                if v.safe[0]:
                    self._lessons.add(x, u_k)
                    d = _decision(
                        u0, u_k, "retrained", 1 + updates, updates, v.x_pred[0],
                        float(v.margin[0]), "retrained", time.perf_counter() - t0,
                        tuple(rejected),
                    )  # fmt: skip
                    self._count_unsafe(d, refused)
                    self.stats.resolved_by_retraining += 1
                    return d
                why = self._why_unsafe(v)
            else:
                refused += 1
            rejected.append((f"retrained {updates}", why))
        d, refused = self._backup(x, u0, updates, rejected, refused, t0)
        self._count_unsafe(d, refused)
        if d.source == "backup_controller":
            self.stats.backup_controller += 1
        else:
            self.stats.backup_table += 1
        return d

    def _count_unsafe(self, d: Decision, refused: int) -> None:
        st = self.stats
        st.steps += 1
        st.unsafe_proposals += 1
        st.updates += d.updates
        st.refused_inputs += refused
        st.seconds_retraining += d.seconds

    def _update_at(self, x: NDArray[np.float64]) -> None:
        """One online update with ``n_tuples`` tuples at ``x`` (paper Alg. 2, state reset).

        Drawn inputs that are not finite or lie outside ``U`` never reach the model: they score
        ``r2`` with the state reset ``x̂' := x``, and the non-finite ones are left out of the
        update (they would make its loss NaN). A draw of the wrong shape is a SpecError.
        """
        cfg = self.config
        n, nu = cfg.n_tuples, self.spec.n_u
        xs = np.broadcast_to(x, (n, self.spec.n_x))
        us = np.asarray(self.agent.sample(x, n, self._rng), dtype=np.float64)
        if us.shape != (n, nu):
            raise SpecError(
                f"agent.sample(x, {n}, rng) must return inputs of shape ({n}, {nu}), got {us.shape}"
            )
        U = self.spec.U
        ok = np.all((us >= U.lo) & (us <= U.hi), axis=1)  # False for NaN too
        if ok.all():
            v = self.check.check(xs, us)
            # the offline env's reward and reset (paper eq. 28, Sec. 3.1), on the prediction
            reward, x_next, *_ = self.rules.apply(np.array(xs), us, v.x_pred)
            # a robust check may call a nominally-inside prediction unsafe: score by the verdict
            reward = np.where(v.safe, reward, self.rules.cfg.r2)
            x_next = np.where(v.safe[:, None], x_next, xs)
        else:
            reward = np.full(n, float(self.rules.cfg.r2))
            x_next = np.array(xs)
            if ok.any():
                v = self.check.check(xs[ok], us[ok])
                r_ok, xn_ok, *_ = self.rules.apply(np.array(xs[ok]), us[ok], v.x_pred)
                reward[ok] = np.where(v.safe, r_ok, self.rules.cfg.r2)
                x_next[ok] = np.where(v.safe[:, None], xn_ok, xs[ok])
            keep = np.isfinite(us).all(axis=1)
            if not keep.any():
                return  # nothing to learn from (the iteration still counts toward max_itr)
            xs, us, reward, x_next = xs[keep], us[keep], reward[keep], x_next[keep]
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
        self,
        x: NDArray[np.float64],
        u0: NDArray[np.float64],
        updates: int,
        rejected: list[tuple[str, str]],
        refused: int,
        t0: float,
    ) -> tuple[Decision, int]:
        """After ``max_itr``: the backup controller's input if valid and checked safe, else the
        table's (validated, then applied whatever the check says: it is certified)."""
        tries = 1 + updates
        if self.config.use_backup_controller and self.backup_controller is not None:
            ub, why = self.validate_input(self.backup_controller.act(x))
            if not why:
                v = self.check.check(x, ub)
                if v.safe[0]:
                    self._lessons.add(x, ub)
                    return _decision(
                        u0, ub, "backup_controller", tries, updates, v.x_pred[0],
                        float(v.margin[0]), "max_itr_controller", time.perf_counter() - t0,
                        tuple(rejected),
                    ), refused  # fmt: skip
                why = self._why_unsafe(v)
            else:
                refused += 1
            rejected.append(("backup_controller", why))
        ub = self._table_input(x)
        v = self.check.check(x, ub)  # for the record only: the table's input is certified
        self._lessons.add(x, ub)
        return _decision(
            u0, ub, "backup_table", tries, updates, v.x_pred[0], float(v.margin[0]),
            "max_itr_table", time.perf_counter() - t0, tuple(rejected),
        ), refused  # fmt: skip

    def _table_input(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        ub, why = self.validate_input(self.backup.backup_input(x))
        if why:
            raise SpecError(
                f"the backup table's input for the state {x.tolist()} is refused ({why}): the "
                "table does not fit this plant's inputs"
            )
        return ub

    def _outside(
        self, x: NDArray[np.float64], u0: NDArray[np.float64], why0: str, t0: float
    ) -> Decision:
        if not self._warned_outside:
            warnings.warn(
                f"state {x.tolist()} is outside R: the Safety Supervisor guarantees nothing "
                "there (recorded as 'outside_set')",
                RuntimeWarning,
                stacklevel=4,  # the caller of decide or certify
            )
            self._warned_outside = True
        rejected = [("agent", why0)] if why0 else []
        ub: NDArray[np.float64] | None = None
        if self.backup_controller is not None:
            ub, why = self.validate_input(self.backup_controller.act(x))
            reason = "outside_set"
            if why:
                rejected.append(("backup_controller", why))
                ub = None
        if ub is None and not why0:
            ub, reason = u0, "outside_set_agent"
        elif ub is None:
            try:
                ub = self._table_input(x)
            except SpecError as e:  # e.g. OutsideSetError: x is in no cell of the table
                refused = "; ".join(f"{w}: {y}" for w, y in rejected)
                raise SpecError(
                    f"no valid input at the state {x.tolist()} outside R: {refused}; and the "
                    f"backup table has none there ({e})"
                ) from e
            reason = "outside_set_table"
        st = self.stats
        st.steps += 1
        st.outside += 1
        st.refused_inputs += len(rejected)
        return _decision(
            u0, ub, "outside", 0, 0, self._nan_x, float("nan"), reason,
            time.perf_counter() - t0, tuple(rejected),
        )  # fmt: skip


class _Memory:
    """A fixed-size buffer of ``(x, u)`` pairs: a uniform reservoir sample of everything added
    (Vitter's algorithm R, own generator) or the most recent ones.

    The reservoir's draws ``j ~ integers(0, seen + 1)`` are made :data:`_DRAWS` at a time, in one
    call with an array of upper bounds: NumPy consumes the bit generator for such a call exactly
    as for the same scalar calls one after another (tested), so the sample is the one the scalar
    calls give, at a fraction of their cost (a scalar ``integers`` call is most of an ``add``). The
    generator state :meth:`state` reports is the one after the draws *used*, replayed from the
    state before the batch, so a resumed run continues exactly.
    """

    def __init__(self, size: int, n_x: int, n_u: int, mode: str, seed: list[int]) -> None:
        self.size, self.mode = size, mode
        self.x = np.zeros((size, n_x))
        self.u = np.zeros((size, n_u))
        self.seen = 0
        self._rng = np.random.default_rng(seed)
        self._drop_draws()

    def _drop_draws(self) -> None:
        self._draws: list[int] = []  # j for seen = _draws_from, _draws_from + 1, ...
        self._draws_from = 0
        self._before: dict[str, Any] | None = None  # the generator's state before the batch

    def _draw(self) -> None:
        self._before = self._rng.bit_generator.state
        self._draws_from = self.seen
        highs = np.arange(self.seen + 1, self.seen + 1 + _DRAWS, dtype=np.int64)
        self._draws = self._rng.integers(0, highs).tolist()

    def add(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> None:
        size, seen = self.size, self.seen
        if size == 0:
            return
        if seen < size:
            i = seen
        elif self.mode == "recent":
            i = seen % size
        else:
            k = seen - self._draws_from
            if k >= len(self._draws) or k < 0:
                self._draw()
                k = 0
            i = self._draws[k]
        self.seen = seen + 1
        if i < size:
            self.x[i] = x
            self.u[i] = u

    def items(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        n = min(self.seen, self.size)
        return self.x[:n], self.u[:n]

    def _rng_state(self) -> dict[str, Any]:
        """The generator's state after the draws used so far (not the batch drawn ahead)."""
        if self._before is None:
            return self._rng.bit_generator.state
        used = self.seen - self._draws_from
        replay = np.random.Generator(type(self._rng.bit_generator)())
        replay.bit_generator.state = self._before
        if used > 0:
            replay.integers(0, np.arange(self._draws_from + 1, self.seen + 1, dtype=np.int64))
        return replay.bit_generator.state

    def state(self) -> dict[str, Any]:
        return {
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "seen": self.seen,
            "rng": self._rng_state(),
        }

    def set_state(self, d: dict[str, Any]) -> None:
        self.x = np.asarray(d["x"], dtype=np.float64).reshape(self.x.shape)
        self.u = np.asarray(d["u"], dtype=np.float64).reshape(self.u.shape)
        self.seen = int(d["seen"])
        self._rng.bit_generator.state = d["rng"]
        self._drop_draws()


_DRAWS = 256
"""Reservoir draws made per call (see :class:`_Memory`)."""
