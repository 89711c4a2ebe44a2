"""The economic steady state inside an invariant set (paper eq. (ss_opt)), by CasADi + IPOPT.

The paper picks the best steady state over its CIS (Sec. 6.5)::

    max_{x_s, u_s}  l_e(x_s) = 100 (1 - c_A) V
    s.t.            f(x_s, u_s, 0) = x_s       (a steady state of the sampled system)
                    A x_s <= b                 (inside the invariant set R)
                    u_s in U

A steady state of the sampled system under a constant input is a steady state of the ODE,
``F(x_s, u_s, 0) = 0``, which is what is imposed here (exactly equivalent, and free of any
integrator). The paper reports ``x_s = [0.41, 354.98]``, ``u_s = 298.68``.

Any plant with an economic stage cost (:class:`~plantsim.plants.base.EconomicCost`, which may
depend on the input as well) gets the same NLP from :func:`plant_economic_steady_state`: the
CSTR's closed-form steady-state curve gives its starts (:func:`cstr_economic_steady_state`);
another plant, which has no closed form, is started from points spread over the set and ``U``.

Example:
    >>> from plantsim.sets import Polytope
    >>> from plantsim.cstr import CSTR_SPEC
    >>> ss = cstr_economic_steady_state(Polytope.from_box(CSTR_SPEC.X))
    >>> ss.x.round(3), ss.u.round(2)
    (array([  0.413, 355.   ]), array([298.68]))
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.errors import SteadyStateError
from plantsim.sets import Polytope
from plantsim.spec import PlantSpec

__all__ = [
    "EconomicSteadyState",
    "SteadyStateError",
    "cstr_economic_objective",
    "cstr_economic_steady_state",
    "cstr_steady_state_curve",
    "economic_steady_state",
    "plant_economic_steady_state",
]


@dataclass(frozen=True)
class EconomicSteadyState:
    """The optimum of paper eq. (ss_opt).

    Attributes:
        x: steady state ``[c_A (mol/L), T (K)]``, shape ``(n_x,)``.
        u: steady input ``[T_c (K)]``, shape ``(n_u,)``.
        objective: ``l_e(x)`` at the optimum (mol: 100 (1 - c_A) V with V in L).
        residual: ``max |F(x, u, 0)|`` (per min).
        max_violation: ``max_i (A_i x - b_i)`` (``<= ~0``).
        starts: number of IPOPT starts tried.
    """

    x: NDArray[np.float64]
    u: NDArray[np.float64]
    objective: float
    residual: float
    max_violation: float
    starts: int


def cstr_economic_objective(params: CSTRParameters | None = None) -> Callable[[Any], Any]:
    """``l_e(x) = 100 (1 - c_A) V`` (paper eq. after (reward_eco_stoc)); works on CasADi symbols."""
    V = (params or CSTRParameters()).V
    return lambda x: 100.0 * (1.0 - x[0]) * V


def cstr_steady_state_curve(
    T: ArrayLike, params: CSTRParameters | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Steady states of the CSTR at ``w = 0`` parameterised by temperature (closed form).

    Returns:
        ``(c_A, T_c)`` for each ``T`` (K): ``c_A = a c_Af / (a + k(T))`` from the mass balance and
        the coolant temperature that closes the energy balance.
    """
    p = params or CSTRParameters()
    Ta = np.asarray(T, dtype=np.float64)
    a = p.q / p.V
    k = p.k0 * np.exp(-p.E_R / Ta)
    cA = a * p.cAf / (a + k)
    g = p.minus_dH / (p.rho * p.cp)
    h = p.UA / (p.V * p.rho * p.cp)
    Tc = Ta - (a * (p.Tf - Ta) + g * k * cA) / h
    return cA, Tc


def economic_steady_state(
    rhs_function: ca.Function,
    objective: Callable[[Any], Any],
    polytope: Polytope,
    spec: PlantSpec,
    guesses: Sequence[ArrayLike],
) -> EconomicSteadyState:
    """Maximise ``objective(x)`` over steady states ``F(x, u, 0) = 0`` with ``A x <= b``, ``u`` in
    ``U`` (and ``x`` in ``X``), from several IPOPT starts; the best feasible optimum wins.

    Args:
        rhs_function: CasADi function ``(x, u, w) -> dx/dt``.
        objective: maps the state symbol ``x`` to the objective to *maximise*.
        polytope: the invariant set ``R``.
        spec: boxes and sizes.
        guesses: starting points ``[x..., u...]``, each of length ``n_x + n_u``.

    Raises:
        SteadyStateError: no start converged to a feasible point.
    """
    return _steady_state_nlp(rhs_function, lambda x, u: objective(x), polytope, spec, guesses)


def _steady_state_nlp(
    rhs_function: ca.Function,
    objective: Callable[[Any, Any], Any],
    polytope: Polytope,
    spec: PlantSpec,
    guesses: Sequence[ArrayLike],
) -> EconomicSteadyState:
    """:func:`economic_steady_state` with an objective of the state and the input."""
    n_x, n_u = spec.n_x, spec.n_u
    z = ca.SX.sym("z", n_x + n_u)
    x, u = z[:n_x], z[n_x:]
    F = rhs_function(x, u, ca.DM.zeros(spec.n_w))
    A = ca.DM(np.asarray(polytope.A))
    g = ca.vertcat(F, ca.mtimes(A, x))
    nlp = {"x": z, "f": -objective(x, u), "g": g}
    opts = {
        "ipopt.print_level": 0,
        "print_time": False,
        "ipopt.tol": 1e-12,
        "ipopt.sb": "yes",
        "ipopt.bound_relax_factor": 0.0,  # Ax <= b and U exactly, not relaxed by 1e-8
    }
    solver = ca.nlpsol("ss_opt", "ipopt", nlp, opts)
    lbg = np.concatenate([np.zeros(n_x), np.full(polytope.n_constraints, -np.inf)])
    ubg = np.concatenate([np.zeros(n_x), polytope.b])
    lbx = np.concatenate([spec.X.lo, spec.U.lo])
    ubx = np.concatenate([spec.X.hi, spec.U.hi])
    best: EconomicSteadyState | None = None
    starts = 0
    for z0 in guesses:
        starts += 1
        sol = solver(x0=np.asarray(z0, dtype=np.float64), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        zs = np.asarray(sol["x"]).ravel()
        xs, us = zs[:n_x], zs[n_x:]
        res = float(np.max(np.abs(np.asarray(rhs_function(xs, us, np.zeros(spec.n_w))))))
        viol = float(polytope.max_violation(xs))
        feasible = (
            np.all(np.isfinite(zs))
            and res <= 1e-7
            and viol <= 1e-8
            and spec.U.contains(us, tol=1e-8)
            and spec.X.contains(xs, tol=1e-8)
        )
        if not feasible:
            continue
        obj = float(objective(xs, us))
        if best is None or obj > best.objective + 1e-12:
            best = EconomicSteadyState(xs, us, obj, res, viol, starts)
    if best is None:
        raise SteadyStateError(
            f"no feasible steady state in the set from {starts} starts: the polytope may contain "
            "no steady state with an admissible input"
        )
    return EconomicSteadyState(
        best.x, best.u, best.objective, best.residual, best.max_violation, starts
    )


def cstr_economic_steady_state(
    polytope: Polytope,
    params: CSTRParameters | None = None,
    spec: PlantSpec = CSTR_SPEC,
    n_starts: int = 12,
) -> EconomicSteadyState:
    """Paper eq. (ss_opt) for the CSTR over ``polytope``, started from steady states on the curve.

    Starts are taken along the closed-form steady-state curve (:func:`cstr_steady_state_curve`)
    over the temperature range of ``X``.
    """
    from plantsim.model import cstr_model

    p = params or CSTRParameters()
    model = cstr_model(p, dt=spec.dt)
    T = np.linspace(spec.X.lo[1], spec.X.hi[1], n_starts)
    cA, Tc = cstr_steady_state_curve(T, p)
    guesses = [
        np.array([c, t, np.clip(tc, spec.U.lo[0], spec.U.hi[0])])
        for c, t, tc in zip(cA, T, Tc, strict=True)
    ]
    return economic_steady_state(
        model.rhs_function, cstr_economic_objective(p), polytope, spec, guesses
    )


def plant_economic_steady_state(
    definition: Any, polytope: Polytope, *, n_starts: int = 24, seed: int = 0
) -> EconomicSteadyState:
    """Paper eq. (ss_opt) for any plant with an economic cost: maximise ``l_e(x_s, u_s)`` over
    steady states ``F(x_s, u_s, 0) = 0`` with ``A x_s <= b`` and ``u_s`` in ``U`` (CasADi +
    IPOPT, the NLP of :func:`economic_steady_state`).

    With no closed form of the steady states to start from, IPOPT is started from the vertices
    of the set and ``n_starts`` seeded points uniform in it, each paired with inputs spread over
    ``U`` (a Latin-hypercube-like stratified draw); the best feasible optimum wins. For the
    CSTR use :func:`cstr_economic_steady_state` (starts on its steady-state curve).

    Args:
        definition: a :class:`~plantsim.plants.base.PlantDefinition` with ``economic`` set.
        polytope: the invariant set ``R``.
        n_starts: interior starting states.
        seed: seed of the starts.

    Raises:
        SteadyStateError: the plant has no economic cost, or no start converged to a feasible
            steady state in the set.
    """
    if getattr(definition, "economic", None) is None:
        raise SteadyStateError(
            f"plant {definition.name!r} has no economic stage cost (PlantDefinition.economic)"
        )
    spec = definition.spec
    rng = np.random.default_rng(seed)
    try:
        V = np.asarray(polytope.vertices(), dtype=np.float64)
    except ValueError:
        V = np.zeros((0, spec.n_x))
    X0 = np.concatenate([V, np.asarray(polytope.sample(rng, n_starts), dtype=np.float64)])
    strata = (np.arange(len(X0))[:, None] + rng.random((len(X0), spec.n_u))) / len(X0)
    for j in range(spec.n_u):
        strata[:, j] = strata[rng.permutation(len(X0)), j]
    U0 = spec.U.lo + strata * spec.U.width
    guesses = [np.concatenate([x, u]) for x, u in zip(X0, U0, strict=True)]

    def objective(x: Any, u: Any) -> Any:
        if isinstance(x, np.ndarray):
            return float(definition.economic_numpy(x[None], u[None])[0])
        return definition.economic_casadi(x, u)

    rhs = definition.casadi_model().rhs_function
    return _steady_state_nlp(rhs, objective, polytope, spec, guesses)
