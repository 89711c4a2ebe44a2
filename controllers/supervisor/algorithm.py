"""Paper Algorithm 2: :class:`SafetySupervisor`, between an agent and the plant (see
:mod:`controllers.supervisor` for what it does and guarantees).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.base import Certified, Controller
from controllers.safety import SafetyCheck, Verdict
from controllers.supervisor.config import BackupSource, OnlineAgent, SupervisorConfig
from controllers.supervisor.memory import _Memory
from controllers.supervisor.records import Decision, SupervisorStats, _decision
from controllers.supervisor.validation import InputValidator
from plantsim.env_config import EnvConfig
from plantsim.spec import SpecError
from plantsim.transitions import StageReward, TransitionRules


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
        self._b_list = self._b.tolist()
        self._inputs = InputValidator(self.spec)
        # bound once: the safe step calls them directly
        self._validate, self._state = self._inputs.validate, self._inputs.state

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
        (:mod:`controllers.supervisor`), ``(n_u,)`` (NaN where it has no such form) and why.

        Example (the CSTR, ``U = [285, 315]`` K)::

            sup.validate_input([[300.0]])  # (array([300.]), "")
            sup.validate_input([400.0])    # (array([400.]), "outside U: T_c = 400.0 K not in
                                           #  [285.0, 315.0]")
        """
        return self._validate(u)

    def _why_unsafe(self, v: Verdict) -> str:
        return (
            f"unsafe: the predicted next state {v.x_pred[0].tolist()} has margin "
            f"{float(v.margin[0]):.6g} to the boundary of R, below the check's tolerance "
            f"{self.check.tolerance:g}"
        )

    # -- Algorithm 2 ------------------------------------------------------------------------------
    def decide(self, x: ArrayLike, u: ArrayLike | None = None) -> Decision:
        """Choose the input at state ``x`` (Algorithm 2); ``u`` is the agent's proposal (asked
        for if None). A proposal that is not a valid input is unsafe
        (:mod:`controllers.supervisor`).

        Raises:
            SpecError: ``x`` has the wrong shape or is not finite; the backup table's input is
                refused; ``agent.sample`` returned the wrong shape; outside ``R``, no input
                passed the validation.
        """
        return self._decide(x, u, u is None)

    def _decide(self, x: ArrayLike, u: Any, ask: bool) -> Decision:
        t0 = time.perf_counter()
        xa = self._state(x)
        u0, why = self._validate(self.agent.act(xa) if ask else u)
        # x outside R? The polytope's own test ``A x > b``, inlined: ``A.dot`` gives the same
        # bits as ``A @ x`` with less overhead, the comparison is made on Python floats.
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
            u_k, why = self._validate(self.agent.act(x))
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
            ub, why = self._validate(self.backup_controller.act(x))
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
        ub, why = self._validate(self.backup.backup_input(x))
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
            ub, why = self._validate(self.backup_controller.act(x))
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
