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

The package's modules: :mod:`~controllers.supervisor.algorithm` (:class:`SafetySupervisor`),
:mod:`~controllers.supervisor.validation` (the input and state validation),
:mod:`~controllers.supervisor.records` (:class:`Decision`, :class:`SupervisorStats`),
:mod:`~controllers.supervisor.config` (:class:`SupervisorConfig`, :class:`OnlineAgent`,
:class:`BackupSource`), :mod:`~controllers.supervisor.memory` (the anchors' buffer).
"""

from controllers.supervisor.algorithm import SafetySupervisor
from controllers.supervisor.config import BackupSource, OnlineAgent, SupervisorConfig
from controllers.supervisor.records import REASONS, SOURCES, Decision, SupervisorStats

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
