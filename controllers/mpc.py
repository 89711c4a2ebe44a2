"""Economic MPC over the invariant set: the baseline a process-control engineer would reach for.

At every sampling instant, from the measured state ``x``, solve (CasADi + IPOPT)::

    max_{u_0..u_{N-1}}  Σ_{k=0}^{N-1} r1(x_k, u_k, x_{k+1})        (= Σ_{k=1}^{N} l_e(x_k))
    s.t.                x_0 = x,   x_{k+1} = f(x_k, u_k, 0)          (the nominal model)
                        u_k ∈ U,   x_{k+1} ∈ R  for k = 0..N-1      (x_N ∈ R: terminal set R)

and apply ``u_0`` (receding horizon). ``r1`` is a :mod:`plantsim.rewards` objective — the
paper's economic ``l_e = 100 (1 - c_A) V`` by default, or ``economic-zone`` (``l_e + l_z``) — on
the same convention as the RL reward: a step is scored by the state it produces. ``R`` is the CIS
(or RCIS) polytope ``A x <= b``, tightened by ``margin`` (see below).

**Why the CIS as the state constraint and terminal set gives recursive feasibility.** ``R`` is
control invariant for the model: every ``x ∈ R`` has a ``u ∈ U`` with ``f(x, u, 0) ∈ R``. Hence

1. the problem is feasible from *every* ``x ∈ R`` (choose each ``u_k`` by invariance, ``N``
   times) — no terminal-set design beyond ``R`` is needed;
2. after applying ``u_0`` the nominal next state is ``x_1 ∈ R``; the shifted plan
   ``(u_1, .., u_{N-1}, u_N)``, with ``u_N`` given by invariance at ``x_N ∈ R``, is feasible
   there, so the loop stays in ``R`` and the problem stays feasible for all time.

This is exact for the nominal model with ``margin = 0``. What it does not cover, and how it is
handled: the plant differs from the model (FMU vs CVODES: ~1e-6 of each state's range) and IPOPT
meets constraints to its tolerance, so predicted states keep a scaled margin ``margin`` (default
``1e-5``, the tolerance of :class:`controllers.safety.CasadiPredictor`; the margin convention of
:func:`controllers.safety.scaled_margin`) — the tightened set is not itself proven invariant;
collocation approximates ``f`` (degree 4 Radau: ~1e-8 of the range, measured); and disturbances
``w ≠ 0`` are not modelled (nominal MPC: with an RCIS as ``R``, the *nominal* prediction stays in
``R_r``, the disturbed plant may not). Every input is checked: with ``verify`` the first input is
re-predicted by the CVODES one-step map and rejected if that prediction leaves ``R``.

**Nominal or tightened for W.** The default is *nominal* (``margin = 1e-5``). The economic optimum
lies on the boundary of ``R`` (``T = 355 K``), so under ``|w| <= [0.1, 2.0]`` the nominal MPC
leaves ``R_r`` in most steps once there (measured on the default-preset RCIS: 8 of 8 episodes of
200 steps, 822 of 1,600 steps outside, by up to 0.041 scaled). :func:`disturbance_margin` gives a
*tightened for W* margin — the largest one-step effect of a worst-case ``w`` on the scaled margin,
from the linearization ``Ed`` over samples of ``R × U`` (0.052 there) — with which the same
episodes stayed in ``R_r`` (0 of 1,600 steps outside) at 4% less ``L_e`` (1.116e6 against
1.166e6 per episode). That is a heuristic
(linearized, sampled, and the tightened set is not proven invariant), not a guarantee: for one,
run the MPC under the robust Safety Supervisor.

**Failures are never silent.** When IPOPT does not converge (or the verification fails), ``act``
falls back, in order, to the previous plan's next input (the shifted plan of point 2, re-verified
from the actual state) and then to ``backup`` (e.g. the set's certified backup table, or a
:class:`~controllers.base.Controller`); without a usable fallback it raises :class:`MPCError`.
Every call leaves an :class:`MPCStep` record (source, IPOPT status, iterations, times, reason).

**Transcription.** ``"collocation"`` (default): direct collocation, Radau IIA of degree 4 on the
CasADi right-hand side (SX, exact Hessian). ``"shooting"``: multiple shooting through
``CasadiModel.step_function`` (CVODES inside IPOPT, limited-memory Hessian) — the exact one-step
map, at a far higher cost per ``act`` (``benchmarks/bench_mpc.py`` times both). Both warm-start
from the previous solution and its multipliers, shifted by one step.

Economic MPC without a terminal cost does not guarantee convergence to the economic steady state
(that needs e.g. dissipativity); on the CSTR it converges to the optimum over ``R``
(``plantsim.economics``) from the states tested.

Example:
    >>> from plantsim.model import cstr_model
    >>> from plantsim.sets import Polytope
    >>> from plantsim.cstr import CSTR_SPEC
    >>> mpc = EconomicMPC(cstr_model(), Polytope.from_box(CSTR_SPEC.X), MPCConfig(horizon=5))
    >>> u = mpc.act([0.5, 350.0])
    >>> mpc.last.source, bool(CSTR_SPEC.U.contains(u))
    ('mpc', True)
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import ConfigError, to_dict
from plantsim.errors import MPCError
from plantsim.model import CasadiModel, ModelError
from plantsim.rewards import ObjectiveConfig
from plantsim.sets import Polytope
from plantsim.spec import SpecError

__all__ = ["EconomicMPC", "MPCConfig", "MPCError", "MPCPlan", "MPCStep", "disturbance_margin"]

_TRANSCRIPTIONS = ("collocation", "shooting")
_ACCEPTED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
# Loose bounds on every scaled state variable (collocation points included): 5 widths of X
# around it. They only keep IPOPT's trial points away from absurd values (exp(-E/(R T)) at
# T <= 0); the constraints that matter are A x <= b.
_STATE_BOX = (-5.0, 6.0)


def _economic() -> ObjectiveConfig:
    return ObjectiveConfig("economic")


@dataclass(frozen=True)
class MPCConfig:
    """Settings of :class:`EconomicMPC`.

    Attributes:
        horizon: prediction horizon ``N`` in sampling periods (``N dt``: 20 × 0.1 min = 2 min).
        objective: the stage reward ``r1`` maximised (a :class:`plantsim.rewards` objective by
            name): ``economic`` (paper's ``l_e``) or ``economic-zone`` (``l_e + l_z``); any
            objective with a CasADi form works.
        transcription: ``"collocation"`` (Radau on the right-hand side) or ``"shooting"``
            (CVODES one-step map).
        collocation_degree: Radau collocation points per element.
        collocation_elements: collocation elements per sampling period.
        margin: scaled margin every predicted state keeps to the boundary of ``R`` (fraction of
            each state's range in X; see :func:`controllers.safety.scaled_margin`).
        tol: IPOPT's convergence tolerance.
        max_iter: IPOPT iterations per solve.
        max_wall_time: IPOPT wall-clock limit per solve (s).
        verify: re-predict the first input with the CVODES one-step map and reject it if that
            prediction leaves ``R``.
        warm_distance: the shifted previous solution is used as the initial guess only when the
            measured state is within this scaled distance (∞-norm, fractions of X's ranges) of
            its prediction; otherwise (a new episode, a large disturbance) a cold start.
    """

    horizon: int = 20
    objective: ObjectiveConfig = field(default_factory=_economic)
    transcription: str = "collocation"
    collocation_degree: int = 4
    collocation_elements: int = 1
    margin: float = 1e-5
    tol: float = 1e-8
    max_iter: int = 200
    max_wall_time: float = 10.0
    verify: bool = True
    warm_distance: float = 0.05

    def __post_init__(self) -> None:
        for name in ("horizon", "collocation_degree", "collocation_elements", "max_iter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ConfigError(f"MPCConfig.{name} must be an integer >= 1, got {v!r}")
        if self.transcription not in _TRANSCRIPTIONS:
            raise ConfigError(
                f"MPCConfig.transcription = {self.transcription!r} is not valid; choose one of: "
                f"{', '.join(_TRANSCRIPTIONS)}"
            )
        if not (math.isfinite(self.margin) and self.margin >= 0.0):
            raise ConfigError(f"MPCConfig.margin must be finite and >= 0, got {self.margin}")
        for name in ("tol", "max_wall_time", "warm_distance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"MPCConfig.{name} must be positive and finite, got {v}")
        if not isinstance(self.objective, ObjectiveConfig):
            raise ConfigError(
                f"MPCConfig.objective must be an ObjectiveConfig, got {self.objective}"
            )


@dataclass(frozen=True)
class MPCPlan:
    """One solve of the MPC problem from state ``x0``.

    Attributes:
        x0: the measured state, shape ``(n_x,)``.
        x: predicted states ``x_0..x_N``, shape ``(N+1, n_x)`` (``x[0] = x0``).
        u: planned inputs ``u_0..u_{N-1}``, shape ``(N, n_u)`` (inside U).
        objective: predicted ``Σ r1`` over the horizon (score units).
        status: IPOPT's return status.
        success: the status is an accepted one (solved, or solved to acceptable level).
        iterations: IPOPT iterations.
        solve_time: wall-clock time of the IPOPT call (s).
        warm: the solve was warm-started from the previous solution.
    """

    x0: NDArray[np.float64]
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    objective: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    warm: bool


@dataclass(frozen=True)
class MPCStep:
    """What one :meth:`EconomicMPC.act` call did.

    Attributes:
        k: index of the call since construction (or :meth:`EconomicMPC.reset` with ``records``).
        x: the measured state, shape ``(n_x,)``.
        u: the input returned, shape ``(n_u,)``.
        source: ``"mpc"`` (the solution's first input), ``"shifted"`` (the previous plan's next
            input) or ``"backup"``.
        status: IPOPT's return status of this call's solve.
        iterations: IPOPT iterations.
        solve_time: wall-clock time of the IPOPT call (s).
        act_time: wall-clock time of the whole call (s): solve, verification, fallback.
        objective: predicted ``Σ r1`` of this call's plan (NaN when it failed).
        warm: the solve was warm-started.
        reason: why a fallback was used ("" for ``"mpc"``).
    """

    k: int
    x: NDArray[np.float64]
    u: NDArray[np.float64]
    source: str
    status: str
    iterations: int
    solve_time: float
    act_time: float
    objective: float
    warm: bool
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "k": self.k,
            "x": self.x.tolist(),
            "u": self.u.tolist(),
            "source": self.source,
            "status": self.status,
            "iterations": self.iterations,
            "solve_time": self.solve_time,
            "act_time": self.act_time,
            "objective": self.objective,
            "warm": self.warm,
            "reason": self.reason,
        }


def disturbance_margin(
    model: CasadiModel, region: Polytope, *, n_samples: int = 64, seed: int = 0
) -> float:
    """The worst one-step effect of a disturbance ``w ∈ W`` on the scaled margin to ``R``.

    ``max_{(x, u), i} Σ_j |Â_i Ed(x, u)|_j max(|W.low_j|, |W.high_j|)``, with ``Ed = ∂F/∂w`` the
    one-step map's disturbance Jacobian (CVODES variational equation) and ``Â_i = A_i / ‖A_i D‖``
    the rows of ``R`` in the margin convention of :func:`controllers.safety.scaled_margin`, over
    the vertices of ``R`` and ``n_samples`` uniform samples, each with a uniform input (and the
    vertices of ``U`` at the vertices of ``R``). Use it as :attr:`MPCConfig.margin` for an MPC
    *tightened for W*; linearized and sampled, so a heuristic, not a bound (module docstring).

    Example:
        >>> from plantsim.model import cstr_model
        >>> from plantsim.spec import Box
        >>> R = Polytope.from_box(Box((0.4, 348.0), (0.6, 352.0)))
        >>> round(disturbance_margin(cstr_model(), R, n_samples=4), 2)  # 0.6 K of the 10 K of T
        0.06
    """
    spec = model.spec
    rng = np.random.default_rng(seed)
    An = region.A / np.linalg.norm(region.A * spec.X.width, axis=1)[:, None]
    w_abs = np.maximum(np.abs(spec.W.lo), np.abs(spec.W.hi))
    V = region.vertices()
    xs = [V.repeat(len(spec.U.vertices()), axis=0), region.sample(rng, n_samples)]
    us = [np.tile(spec.U.vertices(), (len(V), 1)), spec.U.sample(rng, n_samples)]
    worst = 0.0
    for x, u in zip(np.concatenate(xs), np.concatenate(us), strict=True):
        _, _, Ed = model.jacobians(x, u)
        worst = max(worst, float(np.max(np.abs(An @ Ed) @ w_abs)))
    return worst


def _radau(degree: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Collocation times ``tau`` (0 and the Radau points) and the derivative matrix ``C``:
    ``C[r, j]`` is the derivative at ``tau_j`` of the Lagrange polynomial of ``tau_r``."""
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    C = np.zeros((degree + 1, degree + 1))
    for r in range(degree + 1):
        poly = np.poly1d([1.0])
        for s in range(degree + 1):
            if s != r:
                poly *= np.poly1d([1.0, -tau[s]]) / (tau[r] - tau[s])
        dpoly = np.polyder(poly)
        C[r] = [dpoly(t) for t in tau]
    return tau, C


class EconomicMPC:
    """Economic MPC with the invariant set as state constraint and terminal set (module docstring).

    Args:
        model: the controllers' model (its spec, ``dt`` and CasADi functions).
        region: the set ``R`` (CIS or RCIS polytope) every predicted state must stay in.
        config: settings; the defaults are the paper's economic objective, ``N = 20``.
        objective: a stage reward with a ``symbolic(x, u, x_next)`` method, overriding
            ``config.objective`` (e.g. an economic objective with a custom ``l_e``).
        backup: the last fallback: anything with ``backup_input(x)`` (an
            :class:`~plantsim.invariance.InvariantSet` or its backup table: certified) or with
            ``act(x)`` (a controller: not certified); None: raise :class:`MPCError` instead.

    Attributes:
        records: one :class:`MPCStep` per :meth:`act` call.

    Raises:
        ConfigError: ``region`` has the wrong dimension, or the objective has no CasADi form.
    """

    def __init__(
        self,
        model: CasadiModel,
        region: Polytope,
        config: MPCConfig | None = None,
        *,
        objective: Any = None,
        backup: Any = None,
    ) -> None:
        self.model = model
        self.spec = spec = model.spec
        self.region = region
        self.config = cfg = config or MPCConfig()
        if region.dim != spec.n_x:
            raise ConfigError(
                f"the region is {region.dim}-D but plant {spec.name!r} has {spec.n_x} states"
            )
        self.objective = objective if objective is not None else cfg.objective.build(spec)
        if backup is not None and not (hasattr(backup, "backup_input") or hasattr(backup, "act")):
            raise ConfigError(f"backup {backup!r} has neither backup_input(x) nor act(x)")
        self.backup = backup
        self.records: list[MPCStep] = []
        self._x_lo, self._x_w = spec.X.lo, spec.X.width
        self._u_lo, self._u_w = spec.U.lo, spec.U.width
        # R in scaled coordinates z = (x - lo) / width, rows normalised: margin(z) = b - A z
        AW = region.A * self._x_w
        nrm = np.linalg.norm(AW, axis=1)
        self._A = AW / nrm[:, None]
        self._b = (region.b - region.A @ self._x_lo) / nrm
        self._obj_scale = self._objective_scale()
        self._build()
        # last accepted solution (scaled variables, multipliers of bounds and constraints) and
        # the last solve's, which act() accepts or not
        self._warm: tuple[NDArray[np.float64], ...] | None = None
        self._last_w: tuple[NDArray[np.float64], ...] | None = None
        self._plan: MPCPlan | None = None  # last successful plan
        self._since = 0  # act() calls since that plan was made

    # ------------------------------------------------------------------ problem
    def _objective_scale(self) -> float:
        """The NLP minimises ``-Σ r1 / (N s)`` with ``s = max |r1| / 100`` over the vertices of
        ``R``: a per-step objective of size ~100, on which IPOPT needs fewer iterations than at
        size ~1 and the limited-memory Hessian of the shooting transcription converges where at
        size ~1 it can hit the time limit."""
        V = self.region.vertices()
        if len(V) == 0:
            raise ConfigError("the region R is empty")
        u = np.tile(self.spec.U.center, (len(V), 1))
        r = np.asarray(self.objective(V, u, V), dtype=np.float64)
        return float(max(1.0, np.max(np.abs(r))) / 100.0)

    def _build(self) -> None:
        cfg, spec = self.config, self.spec
        n_x, n_u, N = spec.n_x, spec.n_u, cfg.horizon
        colloc = cfg.transcription == "collocation"
        S = ca.SX if colloc else ca.MX
        d, m = cfg.collocation_degree, cfg.collocation_elements
        n_c = m * d * n_x if colloc else 0
        self._block = n_u + n_c + n_x  # per interval: u_k, collocation states, x_{k+1}
        w = S.sym("w", N * self._block)
        p = S.sym("x0", n_x)
        lo, wid = ca.DM(self._x_lo), ca.DM(self._x_w)
        ulo, uw = ca.DM(self._u_lo), ca.DM(self._u_w)
        zero_w = ca.DM.zeros(spec.n_w)
        A, b = ca.DM(self._A), self._b
        if colloc:
            _, C = _radau(d)
            h = self.model.dt / m
        g: list[Any] = []
        lbg: list[NDArray[np.float64]] = []
        ubg: list[NDArray[np.float64]] = []
        J = 0
        x_k = p
        lbw = np.empty(N * self._block)
        ubw = np.empty(N * self._block)
        for k in range(N):
            o = k * self._block
            zu = w[o : o + n_u]
            zc = w[o + n_u : o + n_u + n_c]
            zx = w[o + n_u + n_c : o + self._block]
            u_k = ulo + uw * zu
            x_next = lo + wid * zx
            lbw[o : o + n_u], ubw[o : o + n_u] = 0.0, 1.0
            lbw[o + n_u : o + self._block] = _STATE_BOX[0]
            ubw[o + n_u : o + self._block] = _STATE_BOX[1]
            if colloc:
                start = x_k
                for e in range(m):
                    pts = [start] + [
                        lo + wid * zc[(e * d + j) * n_x : (e * d + j + 1) * n_x] for j in range(d)
                    ]
                    for j in range(1, d + 1):
                        slope = sum(C[r, j] * pts[r] for r in range(d + 1))
                        f = self.model.rhs_function(pts[j], u_k, zero_w)
                        g.append((h * f - slope) / wid)
                    start = pts[d]  # Radau: the last point is the end of the element
                end = start
                lbg.append(np.zeros(m * d * n_x))
                ubg.append(np.zeros(m * d * n_x))
            else:
                end = self.model.step_function(x_k, u_k, zero_w)
            g.append((end - x_next) / wid)
            lbg.append(np.zeros(n_x))
            ubg.append(np.zeros(n_x))
            g.append(ca.mtimes(A, zx))  # scaled margin of x_{k+1} >= margin
            lbg.append(np.full(len(b), -np.inf))
            ubg.append(b - cfg.margin)
            J = J - self.objective.symbolic(x_k, u_k, x_next)
            x_k = x_next
        nlp = {"x": w, "p": p, "f": J / (N * self._obj_scale), "g": ca.vertcat(*g)}
        opts: dict[str, Any] = {
            "print_time": False,
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "ipopt.tol": cfg.tol,
            "ipopt.max_iter": cfg.max_iter,
            "ipopt.max_wall_time": cfg.max_wall_time,
            "ipopt.bound_relax_factor": 0.0,  # U and A x <= b - margin exactly, not relaxed
        }
        if not colloc:
            opts["ipopt.hessian_approximation"] = "limited-memory"
        # Warm starts also pass the shifted multipliers and start the barrier near convergence,
        # so IPOPT needs fewer iterations. Cold starts keep IPOPT's defaults.
        warm_opts = {
            **opts,
            "ipopt.warm_start_init_point": "yes",
            "ipopt.warm_start_bound_push": 1e-9,
            "ipopt.warm_start_mult_bound_push": 1e-9,
            "ipopt.mu_init": 1e-6,
        }
        try:
            self._solver_cold = ca.nlpsol("economic_mpc", "ipopt", nlp, opts)
            self._solver_warm = ca.nlpsol("economic_mpc_warm", "ipopt", nlp, warm_opts)
        except RuntimeError as e:
            raise ConfigError(f"cannot build the MPC problem: {e}") from e
        self._lbw, self._ubw = lbw, ubw
        self._lbg, self._ubg = np.concatenate(lbg), np.concatenate(ubg)
        self._n_c = n_c

    # ------------------------------------------------------------------ initial guesses
    def _cold(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        """Every predicted state at ``x``, every input at the centre of U."""
        zx = (x - self._x_lo) / self._x_w
        n_rep = self._n_c // self.spec.n_x + 1
        block = np.concatenate([np.full(self.spec.n_u, 0.5), np.tile(zx, n_rep)])
        return np.tile(block, self.config.horizon)

    def _guess(self, x: NDArray[np.float64]) -> tuple[dict[str, NDArray[np.float64]], bool]:
        """Initial guess: the last accepted solution and its multipliers shifted to now, if the
        state is where that plan predicted; else a cold start (:meth:`_cold`)."""
        plan, N, s = self._plan, self.config.horizon, self._since
        if self._warm is None or plan is None or s >= N:
            return {"x0": self._cold(x)}, False
        dist = np.max(np.abs(x - plan.x[s]) / self._x_w)
        if not dist <= self.config.warm_distance:
            return {"x0": self._cold(x)}, False

        def shift(a: NDArray[np.float64]) -> NDArray[np.float64]:
            # variables and constraints are both ordered interval by interval
            b = a.reshape(N, -1)
            return np.concatenate([b[s:], np.repeat(b[-1:], s, axis=0)]).ravel()

        w, lam_x, lam_g = self._warm
        return {"x0": shift(w), "lam_x0": shift(lam_x), "lam_g0": shift(lam_g)}, True

    # ------------------------------------------------------------------ solving
    def solve(self, x: ArrayLike) -> MPCPlan:
        """Solve the MPC problem from state ``x``; never falls back, never raises on failure.

        Warm-started from the last plan :meth:`act` accepted (shifted to now) when ``x`` is near
        its prediction; only :meth:`act` accepts plans, so repeated ``solve`` calls start from
        the same guess.

        Returns:
            The plan; check ``success`` (a failed solve is returned, not raised).
        """
        xa = self.spec.check_state(x)
        guess, warm = self._guess(xa)
        solver = self._solver_warm if warm else self._solver_cold
        t0 = time.perf_counter()
        try:
            sol = solver(p=xa, lbx=self._lbw, ubx=self._ubw, lbg=self._lbg, ubg=self._ubg, **guess)
            stats = solver.stats()
            status, iters = str(stats.get("return_status", "unknown")), int(stats["iter_count"])
            wopt = np.asarray(sol["x"]).ravel()
            lam = (np.asarray(sol["lam_x"]).ravel(), np.asarray(sol["lam_g"]).ravel())
            J = -float(sol["f"]) * self.config.horizon * self._obj_scale
        except RuntimeError as e:  # an evaluation error inside IPOPT (e.g. CVODES)
            status, iters, wopt, J = f"error: {e}", 0, guess["x0"], math.nan
            lam = (np.zeros_like(wopt), np.zeros_like(self._lbg))
        solve_time = time.perf_counter() - t0
        N, n_u, n_x = self.config.horizon, self.spec.n_u, self.spec.n_x
        blocks = wopt.reshape(N, self._block)
        u = self._u_lo + self._u_w * blocks[:, :n_u]
        xs = self._x_lo + self._x_w * blocks[:, self._block - n_x :]
        ok = status in _ACCEPTED and bool(np.all(np.isfinite(wopt)))
        self._last_w = (wopt, *lam) if ok else None
        return MPCPlan(
            x0=xa,
            x=np.vstack([xa, xs]),
            u=np.clip(u, self.spec.U.lo, self.spec.U.hi),
            objective=J if ok else math.nan,
            status=status,
            success=ok,
            iterations=iters,
            solve_time=solve_time,
            warm=warm,
        )

    def _verified(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> tuple[bool, str]:
        """Does the CVODES one-step map from ``x`` under ``u`` stay in ``R``?"""
        try:
            x1 = self.model.step(x, u)
        except (ModelError, SpecError) as e:
            return False, f"the model step failed: {e}"
        m = float(np.min(self._b - self._A @ ((x1 - self._x_lo) / self._x_w)))
        if m >= 0.0:
            return True, ""
        return False, f"the model predicts x' = {x1.tolist()} outside R (scaled margin {m:.3g})"

    def act(self, x: ArrayLike) -> NDArray[np.float64]:
        """The input to apply at state ``x`` (shape ``(n_x,)``); see the module docstring.

        Raises:
            MPCError: IPOPT failed and neither the shifted plan nor ``backup`` gave an input.
            SpecError: ``x`` has the wrong shape or is not finite.
        """
        t0 = time.perf_counter()
        xa = self.spec.check_state(x)
        plan = self.solve(xa)
        reason = ""
        if plan.success:
            ok, why = self._verified(xa, plan.u[0]) if self.config.verify else (True, "")
            if ok:
                self._plan, self._warm, self._since = plan, self._last_w, 1
                return self._record(xa, plan.u[0], "mpc", plan, t0)
            reason = f"solution rejected: {why}"
        else:
            reason = f"IPOPT: {plan.status} after {plan.iterations} iterations"
        # fallback 1: the previous plan's next input (the shifted plan), re-verified from here
        prev = self._plan
        if prev is not None and self._since < self.config.horizon:
            u = prev.u[self._since]
            ok, why = self._verified(xa, u)
            if ok:
                self._since += 1
                return self._record(xa, u, "shifted", plan, t0, reason)
            reason += f"; shifted plan rejected: {why}"
        self._plan, self._warm = None, None
        # fallback 2: the backup
        if self.backup is None:
            self._record(xa, np.full(self.spec.n_u, np.nan), "none", plan, t0, reason)
            raise MPCError(f"no input at x = {xa.tolist()}: {reason}; and no backup was given")
        try:
            if hasattr(self.backup, "backup_input"):
                u = np.asarray(self.backup.backup_input(xa), dtype=np.float64).reshape(-1)
            else:
                u = np.asarray(self.backup.act(xa), dtype=np.float64).reshape(-1)
        except (SpecError, ValueError) as e:
            reason += f"; the backup failed: {e}"
            self._record(xa, np.full(self.spec.n_u, np.nan), "none", plan, t0, reason)
            raise MPCError(f"no input at x = {xa.tolist()}: {reason}") from e
        return self._record(xa, u, "backup", plan, t0, reason)

    def _record(
        self,
        x: NDArray[np.float64],
        u: NDArray[np.float64],
        source: str,
        plan: MPCPlan,
        t0: float,
        reason: str = "",
    ) -> NDArray[np.float64]:
        u = np.asarray(u, dtype=np.float64).copy()
        self.records.append(
            MPCStep(
                k=len(self.records),
                x=x.copy(),
                u=u.copy(),
                source=source,
                status=plan.status,
                iterations=plan.iterations,
                solve_time=plan.solve_time,
                act_time=time.perf_counter() - t0,
                objective=plan.objective,
                warm=plan.warm,
                reason=reason,
            )
        )
        return u

    # ------------------------------------------------------------------ bookkeeping
    @property
    def last(self) -> MPCStep:
        """The record of the last :meth:`act` call."""
        if not self.records:
            raise MPCError("act() has not been called yet")
        return self.records[-1]

    def reset(self, *, records: bool = False) -> None:
        """Forget the warm start and the plan (a new episode); ``records=True`` also clears the
        records."""
        self._warm, self._plan, self._since = None, None, 0
        if records:
            self.records.clear()

    def stats(self) -> dict[str, Any]:
        """JSON-ready counts per source and IPOPT status, and act/solve times (ms)."""
        recs = self.records
        out: dict[str, Any] = {"acts": len(recs)}
        for src in ("mpc", "shifted", "backup", "none"):
            out[src] = sum(r.source == src for r in recs)
        statuses: dict[str, int] = {}
        for r in recs:
            statuses[r.status] = statuses.get(r.status, 0) + 1
        out["status"] = statuses
        for name in ("act_time", "solve_time"):
            t = np.array([getattr(r, name) for r in recs]) * 1e3
            out[f"{name}_ms"] = (
                {
                    "median": float(np.median(t)),
                    "p95": float(np.percentile(t, 95)),
                    "max": float(t.max()),
                }
                if len(t)
                else {}
            )
        it = [r.iterations for r in recs]
        out["iterations"] = {"median": float(np.median(it)), "max": max(it)} if it else {}
        return out

    def describe(self) -> dict[str, Any]:
        """A JSON-ready identity: config, objective, R and the model."""
        obj = getattr(self.objective, "to_dict", None)
        return {
            "kind": "economic-mpc",
            "config": to_dict(self.config),
            "objective": obj() if callable(obj) else repr(self.objective),
            "region": self.region.to_dict(),
            "model": repr(self.model),
            "backup": None if self.backup is None else type(self.backup).__name__,
        }
