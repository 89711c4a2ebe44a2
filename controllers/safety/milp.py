"""The paper's MILP (eq. ``opt_milp``) on the linearization in Pyomo, solved by HiGHS: MILPCheck.

It computes the closed form's number (:mod:`controllers.safety.closed_form`; tested) and exists to
reproduce the paper and its timing study: persistent (model built once, mutable parameters,
appsi's persistent HiGHS interface; optionally warm-started from the closed form) or
``rebuild=True`` (a new model and solver every check, as a straightforward script does). Pyomo is
imported when a check is made, not with this module.

Registered as ``"milp"`` with the options ``linearizer``, ``rebuild`` and ``warm_start``; its
timing rows: persistent and warm-started (the default), started cold, rebuilt per check.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.safety.base import Verdict, _check_inputs, _check_tolerance, _ScaledFacets
from controllers.safety.closed_form import _AffineWorstCase
from controllers.safety.linearizers import AffinePrediction, Linearizer, make_linearizer
from controllers.safety.registry import TimingVariant, register_check
from plantsim.errors import WorstCaseError
from plantsim.sets import Polytope
from plantsim.spec import SpecError

if TYPE_CHECKING:
    from plantsim.plant_config import ResolvedPlant

__all__ = ["MILPCheck"]

_HIGHS_OPTIONS: dict[str, Any] = {
    "output_flag": False,
    # The feasibility-jump primal heuristic (on by default in HiGHS 1.15) dominates the cost of
    # a repeated solve of this small MIP, which it does not need.
    "mip_heuristic_run_feasibility_jump": False,
    # These MIPs close at the root node: symmetry detection, restarts and the RINS / RENS /
    # root-reduced-cost heuristics only add fixed cost (off: the same optima).
    "mip_detect_symmetry": False,
    "mip_allow_restart": False,
    "mip_heuristic_run_rins": False,
    "mip_heuristic_run_rens": False,
    "mip_heuristic_run_root_reduced_cost": False,
    # Exact optimality (the default gaps, 1e-4 relative and 1e-6 absolute, would allow a J* that
    # far below the optimum; these MIPs close at the root, so it costs nothing) and tight
    # feasibility: an integrality tolerance of 1e-6 would let a "zero" binary lift its facet's
    # bound by M * 1e-6.
    "mip_rel_gap": 0.0,
    "mip_abs_gap": 0.0,
    "mip_feasibility_tolerance": 1e-9,
    "primal_feasibility_tolerance": 1e-9,
    "dual_feasibility_tolerance": 1e-9,
    "threads": 1,
}


class MILPCheck:
    """The paper's MILP (eq. ``opt_milp``) on the linearization, in Pyomo, solved by HiGHS.

    Per row (scaled facets ``Â_i, b̂_i``, so ``J*`` is ``-margin``)::

        max_{z, y, w, x̂'}  z
        s.t.  z <= Â_i x̂' - b̂_i + M y_i,   i = 1..c          (opt_milp_1)
              Σ_i y_i = c - 1,  y_i ∈ {0, 1}                   (opt_milp_2)
              x̂' = x̄ + S w                                     (opt_milp_4, linearized)
              w ∈ W                                            (opt_milp_5)

    The facet with ``y_i = 0`` is active; for the others ``M`` must make the row slack. With
    ``g_i(w) = Â_i (x̄ + S w) - b̂_i`` ranging over ``[lo_i, hi_i]`` on ``W``
    (``lo_i, hi_i = g_i(w_c) ∓ |Â_i S| w_r``), any ``M >= max_j hi_j - min_i lo_i`` (the range
    of the facet values over ``W`` plus the spread between facets) gives ``g_i(w) + M >= g_j(w)``
    for all ``i, j, w``, so the MILP's optimum is exactly ``max_j max_w g_j(w)``. We set
    ``M = 1.1 (max_j hi_j - min_i lo_i) + 1e-6`` per check (a mutable parameter): tight, which
    keeps the LP relaxation strong and the integrality-tolerance leak (``M`` times 1e-9) tiny.

    Persistent (default): the Pyomo model is built once with mutable parameters ``x̄``, ``S``,
    ``M`` and attached once to appsi's persistent HiGHS interface, which then only pushes the
    changed coefficients and row bounds to HiGHS (``update_config``: parameters only). With
    ``direct=True`` (default) each check then runs HiGHS itself and reads ``z`` and ``w`` from
    its solution by Pyomo's column map, skipping appsi's ``solve()`` wrapper: that wrapper
    captures the solver output on every call (two tee threads started and joined, file
    descriptors redirected), sets every option again and builds a results object
    (``bench_robust.py`` prints the split). ``direct=False`` keeps the wrapper. With
    ``rebuild=True`` every check builds a new model and a new ``SolverFactory("appsi_highs")``
    (the timing baseline of a straightforward script). All use the same HiGHS options.

    The persistent model is warm-started by default (``warm_start=None`` means "unless
    rebuilt"): each solve starts from the closed-form optimum as a MIP start (``w``, ``x̂'``,
    ``y``, ``z``); HiGHS then only proves it optimal, which it still does (a wrong start would be
    improved on, an infeasible one ignored), so the value stays the MILP's own
    (``warm_start=False`` starts cold; ``bench_robust.py`` times both).

    Args:
        linearizer: source of ``f(x, u, 0)`` and ``S``.
        region: the safe set ``R`` (the RCIS polytope).
        tolerance: required scaled margin; the linearizer's ``tolerance`` if None.
        rebuild: rebuild model and solver for every row.
        warm_start: give HiGHS the closed-form optimum as a MIP start (persistent only);
            None: yes unless ``rebuild``.
        direct: run HiGHS directly on the persistent model instead of through appsi's
            ``solve()`` (ignored with ``rebuild``).
        time_limit: HiGHS time limit per solve (s).

    Raises:
        ImportError: Pyomo or highspy are not installed.
    """

    def __init__(
        self,
        linearizer: Linearizer,
        region: Polytope,
        tolerance: float | None = None,
        *,
        rebuild: bool = False,
        warm_start: bool | None = None,
        direct: bool = True,
        time_limit: float = 10.0,
    ) -> None:
        import pyomo.environ as pyo  # import here: Pyomo is slow to import

        if not (math.isfinite(time_limit) and time_limit > 0.0):
            raise SpecError(f"time_limit must be a positive number of seconds, got {time_limit!r}")
        self._pyo = pyo
        self.linearizer = linearizer
        self.spec = linearizer.spec
        self.region = region
        self.tolerance = _check_tolerance(linearizer.tolerance if tolerance is None else tolerance)
        self.rebuild = bool(rebuild)
        self.warm_start = (not self.rebuild) if warm_start is None else bool(warm_start)
        if self.rebuild and self.warm_start:
            raise SpecError("warm_start needs the persistent model (rebuild=False)")
        self.direct = bool(direct) and not self.rebuild
        self.highs_seconds = 0.0
        """Wall time spent inside HiGHS's ``run`` by the direct persistent path (s), cumulative."""
        self.time_limit = float(time_limit)
        self._facets = _ScaledFacets(region, self.spec)
        self._closed = _AffineWorstCase(self._facets, self.spec.W)
        self._options = {**_HIGHS_OPTIONS, "time_limit": self.time_limit}
        n_x, n_w = self.spec.n_x, self.spec.n_w
        self._model = None
        self._solver = None
        if not self.rebuild:
            import highspy

            self._optimal = highspy.HighsModelStatus.kOptimal
            self._model = self._build(np.zeros(n_x), np.zeros((n_x, n_w)), 1.0, mutable=True)
            self._solver = self._persistent_solver(self._model)

    # -- model
    def _build(self, x_nom: NDArray, S: NDArray, M: float, *, mutable: bool) -> Any:
        pyo = self._pyo
        A, b = self._facets.A, self._facets.b
        c, n_x = A.shape
        n_w = self.spec.n_w
        W = self.spec.W
        m = pyo.ConcreteModel(name="opt_milp")
        m.I = pyo.RangeSet(0, c - 1)
        m.K = pyo.RangeSet(0, n_x - 1)
        m.J = pyo.RangeSet(0, n_w - 1)
        m.x_nom = pyo.Param(m.K, mutable=mutable, initialize=lambda _, k: float(x_nom[k]))
        m.S = pyo.Param(m.K, m.J, mutable=mutable, initialize=lambda _, k, j: float(S[k, j]))
        m.M = pyo.Param(mutable=mutable, initialize=float(M))
        m.w = pyo.Var(m.J, bounds=lambda _, j: (float(W.lo[j]), float(W.hi[j])))
        m.x = pyo.Var(m.K)
        m.y = pyo.Var(m.I, domain=pyo.Binary)
        m.z = pyo.Var()
        m.dynamics = pyo.Constraint(
            m.K, rule=lambda m, k: m.x[k] == m.x_nom[k] + sum(m.S[k, j] * m.w[j] for j in m.J)
        )
        m.facet = pyo.Constraint(
            m.I,
            rule=lambda m, i: (
                m.z <= sum(float(A[i, k]) * m.x[k] for k in m.K) - float(b[i]) + m.M * m.y[i]
            ),
        )
        m.one_active = pyo.Constraint(expr=sum(m.y[i] for i in m.I) == c - 1)
        m.objective = pyo.Objective(expr=m.z, sense=pyo.maximize)
        return m

    def _persistent_solver(self, model: Any) -> Any:
        from pyomo.contrib.appsi.solvers import Highs

        opt = Highs()
        if opt.available() != Highs.Availability.FullLicense:
            raise ImportError("HiGHS (highspy) is not available to Pyomo's appsi interface")
        opt.config.load_solution = False
        opt.config.warmstart = self.warm_start
        opt.highs_options = dict(self._options)
        uc = opt.update_config  # the structure never changes: only push parameter values
        for name in (
            "check_for_new_or_removed_constraints",
            "check_for_new_or_removed_vars",
            "check_for_new_or_removed_params",
            "check_for_new_objective",
            "update_constraints",
            "update_vars",
            "update_named_expressions",
            "update_objective",
        ):
            setattr(uc, name, False)
        uc.update_params = True
        opt.set_instance(model)
        if self.direct:  # the options are set once here, not by every solve()
            h = opt._solver_model
            for key, val in {**self._options, "log_to_console": False}.items():
                h.setOptionValue(key, val)
            col = opt._pyomo_var_to_solver_var_map
            self._col_z = col[id(model.z)]
            self._cols_w = [col[id(v)] for v in model.w.values()]
        return opt

    def big_m(self, pred: AffinePrediction) -> NDArray[np.float64]:
        """The big-M of each row (see the class docstring), shape ``(n,)``."""
        W = self.spec.W
        G = self._facets.A @ pred.S
        g_c = pred.x_nom @ self._facets.A.T - self._facets.b + G @ W.center
        spread = np.abs(G) @ (W.width / 2.0)
        return 1.1 * ((g_c + spread).max(axis=1) - (g_c - spread).min(axis=1)) + 1e-6

    # -- solving
    def _solve_persistent(self, x_nom: NDArray, S: NDArray, M: float) -> tuple[float, NDArray]:
        m, opt = self._model, self._solver
        for k in range(len(x_nom)):
            m.x_nom[k].value = float(x_nom[k])
            for j in range(S.shape[1]):
                m.S[k, j].value = float(S[k, j])
        m.M.value = float(M)
        if self.warm_start:
            J, w, facet = self._closed(AffinePrediction(x_nom[None], S[None]))
            for j, v in enumerate(m.w.values()):
                v.set_value(float(w[0, j]), skip_validation=True)
            for k, v in enumerate(x_nom + S @ w[0]):
                m.x[k].set_value(float(v), skip_validation=True)
            for i, v in enumerate(m.y.values()):
                v.set_value(0.0 if i == int(facet[0]) else 1.0, skip_validation=True)
            m.z.set_value(float(J[0]), skip_validation=True)
        if self.direct:
            return self._run_direct()
        try:
            res = opt.solve(m)
        finally:
            # Pyomo's HiGHS interfaces set HandleKeyboardInterrupt = True before every run, and
            # highspy (<= 1.15) subscribes its interrupt callback again each time, so the N-th
            # solve would call back into Python N times per iteration (ERGO-Code/HiGHS#3251).
            # Unsubscribing after each solve keeps it at one.
            opt._solver_model.HandleUserInterrupt = False
        status = res.termination_condition
        if status.name != "optimal":
            raise WorstCaseError(f"HiGHS did not solve the MILP to optimality: {status.name}")
        prim = opt.get_primals([m.z, *m.w.values()])
        return float(prim[m.z]), np.array([prim[v] for v in m.w.values()])

    def _run_direct(self) -> tuple[float, NDArray]:
        """Push the changed parameters with Pyomo's own persistent update, then run HiGHS and read
        the solution from it directly: no per-solve output capture (appsi's ``solve`` starts
        two tee threads and redirects the file descriptors every call), option setting or
        results object."""
        opt = self._solver
        opt.update()
        if self.warm_start:
            opt._warm_start()  # appsi's MIP start from the variables' values
        h = opt._solver_model
        t0 = time.perf_counter()
        h.run()
        self.highs_seconds += time.perf_counter() - t0
        status = h.getModelStatus()
        if status != self._optimal:
            raise WorstCaseError(
                f"HiGHS did not solve the MILP to optimality: {h.modelStatusToString(status)}"
            )
        col = h.getSolution().col_value
        return float(col[self._col_z]), np.array([col[i] for i in self._cols_w])

    def _solve_rebuilt(self, x_nom: NDArray, S: NDArray, M: float) -> tuple[float, NDArray]:
        pyo = self._pyo
        m = self._build(x_nom, S, M, mutable=False)
        solver = pyo.SolverFactory("appsi_highs")
        try:
            res = solver.solve(m, options=dict(self._options))
        except RuntimeError as e:  # raised by appsi when there is no solution to load
            raise WorstCaseError(f"HiGHS found no solution of the MILP: {e}") from None
        status = res.solver.termination_condition
        if str(status) != "optimal":
            raise WorstCaseError(f"HiGHS did not solve the MILP to optimality: {status}")
        return float(pyo.value(m.z)), np.array([pyo.value(v) for v in m.w.values()])

    def worst_case(self, pred: AffinePrediction) -> Verdict:
        """Solve the MILP for every row of given linearizations.

        Raises:
            WorstCaseError: HiGHS did not reach optimality (the row is named).
        """
        n = len(pred)
        J = np.empty(n)
        w = np.empty((n, self.spec.n_w))
        M = self.big_m(pred)
        solve = self._solve_rebuilt if self.rebuild else self._solve_persistent
        for i in range(n):
            try:
                J[i], w[i] = solve(pred.x_nom[i], pred.S[i], M[i])
            except WorstCaseError as e:
                raise WorstCaseError(
                    f"{e} (row {i}: x_nom = {pred.x_nom[i].tolist()}, M = {M[i]:.6g})"
                ) from None
        margin = -J
        return Verdict(margin >= self.tolerance, pred.at(w), margin, w)

    def check(self, x: ArrayLike, u: ArrayLike) -> Verdict:
        xa, ua = _check_inputs(self.spec, x, u)
        return self.worst_case(self.linearizer.linearize(xa, ua))

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "worst_case_milp",
            "solver": "pyomo appsi_highs"
            + (" (rebuilt per check)" if self.rebuild else "")
            + (" (persistent, HiGHS run directly)" if self.direct else ""),
            "warm_start": self.warm_start,
            "direct": self.direct,
            "highs_options": dict(self._options),
            "big_m": "1.1 (max_j hi_j - min_i lo_i) + 1e-6 per check",
            "tolerance": self.tolerance,
            "linearizer": self.linearizer.describe(),
            "W": self.spec.W.to_dict(),
            "region": self.region.to_dict(),
        }


def _milp(
    plant: ResolvedPlant, region: Polytope, linearizer: str = "auto", rebuild: bool = False,
    warm_start: bool | None = None,
) -> MILPCheck:  # fmt: skip
    """The MILP on ``plant``'s linearization ``linearizer`` (``"auto"``: see
    :func:`~controllers.safety.linearizers.resolve_linearizer`)."""
    return MILPCheck(
        make_linearizer(linearizer, plant), region, rebuild=rebuild, warm_start=warm_start
    )


register_check(
    "milp",
    _milp,
    options=("linearizer", "rebuild", "warm_start"),
    timing=(
        TimingVariant("milp"),
        TimingVariant("milp-cold", {"warm_start": False}),
        TimingVariant("milp-rebuilt", {"rebuild": True}),
    ),
)
