"""Worst-case safety checks: is ``f(x, u, w) ∈ R`` for **every** disturbance ``w ∈ W``?

The robust "Model" block of the Safety Supervisor (paper Sec. 4.2): instead of the nominal
prediction, the worst disturbance decides. The paper's problem (its eq. ``opt_max``) is

    J* = max_{w ∈ W} max_i (A_i x̂'(w) - b_i),    x̂'(w) = f(x, u, w),

and ``u`` is safe iff ``J* <= 0``. Every check here follows the seam of
:mod:`controllers.safety`: batch-first ``check(x, u) -> Verdict``, with ``margin`` the scaled
signed distance ``min_i (b_i - A_i z) / ‖A_i D‖`` (``D = diag(width of X)``) of the **worst**
predicted state ``z`` — that is ``-J*`` in scaled units — ``x_pred`` that state and ``w_worst``
the disturbance behind it. Safe iff ``margin >= tolerance``.

Three checks:

* :class:`ClosedFormCheck` — the paper's linearization ``x̂'(w) ≈ f(x, u, 0) + S w`` with
  ``S = ∂f/∂w`` at ``(x, u, 0)``. The objective is then a maximum of affine functions of ``w``
  over a box, so its optimum has a closed form: per facet, the sign vector of ``A_i S`` picks the
  vertex; ``J* = max_i (A_i f(x, u, 0) - b_i + |A_i S| w̄)`` for ``W = {|w| <= w̄}``.
  Microseconds (plus the linearization).
* :class:`MILPCheck` — the paper's MILP (eq. ``opt_milp``: ``z``, binaries ``y_i``,
  ``Σ y_i = c - 1``, big-M) on the same linearization, in Pyomo, solved by HiGHS. It computes
  the same number as the closed form (tested) and exists to reproduce the paper and its timing
  study: persistent (model built once, mutable parameters, appsi's persistent HiGHS interface;
  optionally warm-started from the closed form) or ``rebuild=True`` (a new model and solver
  every check, as a straightforward script does).
* :class:`SoundCheck` — beyond the paper. The linearization is not exact, so the two checks
  above can accept an input whose true worst case leaves ``R``. Measured on 3,000 random
  ``(x, u)`` with ``x`` in the RCIS against the plant FMU on a 21 x 21 grid over ``W``: the
  linearized margin exceeded the true worst-case margin by up to 6.0e-4 (scaled; median error
  1e-5, the grid's worst ``w`` always a vertex); for 221 inputs tuned near the boundary to a
  linearized margin of 3e-5, 102 were truly unsafe (the test file rebuilds such cases). The
  sound check bounds the linearization remainder with the set computation's own machinery
  (:mod:`plantsim.invariance`: Picard a-priori enclosures, Metzler growth bound, Dormand–Prince
  centre with its error pad) and subtracts it from the margin; see its docstring for the
  guarantee and its one non-rigorous ingredient.

Where the linearization comes from (a :class:`Linearizer`):

* :class:`HybridLinearizer` — ``f(x, u, 0)`` from one reset and one step of a **second** FMU
  instance (never the loop's plant; the plant's own value bit for bit) and ``S`` from the CSTR's
  variational equation integrated in C (:mod:`controllers._robust_fast`): the fast path.
* :class:`FMULinearizer` — ``f(x, u, 0)`` and central differences of a second FMU instance:
  one reset and five steps per row through FMU snapshots. ``S`` agrees with the CasADi
  variational equation to ~5e-9 (scaled, times ``w̄``) inside the RCIS.
* :class:`CasadiLinearizer` — the CasADi model's one-step map and its variational-equation
  Jacobian ``Ed`` (CVODES at 1e-13), about 100x slower than the hybrid.

The C code (``controllers/_robust_fast.c``, built by pip with the package) is a line-by-line
transcription of the numpy reference for the paper's CSTR — the sound check's enclosure, the
closed form, the DP5 sensitivity — and is tested against it row by row (margins to 1e-12,
identical decisions, rejections and worst ``w``). Other models and shapes use the numpy code.
The extension is optional (:mod:`plantsim.native`): where it was not built the checks run their
numpy code with the same decisions (the first check says so once on stderr), and
:class:`HybridLinearizer`, which has no numpy form, is refused with a :class:`SpecError`.

Measured by ``benchmarks/bench_robust.py`` (10,000 cases, one row at a time as the supervisor
asks; medians, p10 in brackets; the shared 2-core machine at a load average of ~4): the
closed-form check with the hybrid linearization 17.4 µs [16.6] (input checks, FMU reset + step,
C sensitivity and closed form, the verdict; the previous FMU-differences + numpy path 51.6 µs);
the sound check in C 8.4 µs (numpy 4.2 ms); the MILP given ``S`` persistent 2.22 ms [1.04],
of which HiGHS's own ``run()`` 1.90 ms [0.73] and Pyomo's parameter update 0.32 ms;
warm-started from the closed form 1.03 ms; through appsi's ``solve()`` 5.1 ms; rebuilt every
check 9.2 ms (3.8x the cold persistent, 8.6x the warm one); the paper: 0.20 s per MILP
(Gurobi). MILP and closed form agreed to 3.5e-15 on all 10,000 with identical decisions. A cold
solve of this MIP is HiGHS's fixed cost (presolve, clique table, one node, 11-27 simplex
iterations), which the rebuilt MILP pays as well — hence the bounded ratio.

Example:
    >>> from plantsim.cstr import CSTR_SPEC
    >>> from plantsim.fmu_plant import cstr_plant
    >>> from plantsim.sets import Polytope
    >>> check = ClosedFormCheck(FMULinearizer(cstr_plant()), Polytope.from_box(CSTR_SPEC.X))
    >>> v = check.check([0.5, 350.0], [300.0])
    >>> bool(v.safe[0]), v.w_worst.shape
    (True, (1, 2))
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.safety import CasadiPredictor, FMUModel, Verdict, _ScaledFacets, as_batch
from plantsim import native
from plantsim.cstr import CSTRParameters, cstr_jacobian
from plantsim.errors import WorstCaseError
from plantsim.invariance import (
    DP_A,
    DP_B,
    DP_E,
    WIDEN0,
    CISConfig,
    CSTREnclosureModel,
    EnclosureModel,
    growth_bound,
    matvec,
)
from plantsim.invariance.settings import enclosure_constants
from plantsim.plant import Plant
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec, SpecError

# the C transcription of the CSTR's checks (controllers/_robust_fast.c), built by pip if it can
# be (optional: without it every check runs its numpy code; plantsim.native)
_robust_fast = native.optional("controllers._robust_fast")

__all__ = [
    "AffineEnclosure",
    "AffinePrediction",
    "CSTRSensitivityModel",
    "CasadiLinearizer",
    "ClosedFormCheck",
    "FMULinearizer",
    "HybridLinearizer",
    "Linearizer",
    "MILPCheck",
    "ModelLinearizer",
    "SensitivityModel",
    "SoundCheck",
    "WorstCaseError",
    "affine_enclosure",
    "affine_worst_case",
]


# ---------------------------------------------------------------------------------------------
# Linearization in w
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AffinePrediction:
    """The next state affine in the disturbance: ``x̂'(w) = x_nom + S w`` per row.

    Attributes:
        x_nom: ``f(x, u, 0)``, shape ``(n, n_x)`` (state units).
        S: ``∂f/∂w`` at ``(x, u, 0)``, shape ``(n, n_x, n_w)`` (state unit per disturbance unit).
    """

    x_nom: NDArray[np.float64]
    S: NDArray[np.float64]

    def __post_init__(self) -> None:
        if self.x_nom.ndim != 2 or self.S.ndim != 3 or self.S.shape[:2] != self.x_nom.shape:
            raise SpecError(
                f"AffinePrediction needs x_nom (n, n_x) and S (n, n_x, n_w), got "
                f"{self.x_nom.shape} and {self.S.shape}"
            )

    def __len__(self) -> int:
        return len(self.x_nom)

    def at(self, w: NDArray[np.float64]) -> NDArray[np.float64]:
        """``x_nom + S w`` for per-row disturbances ``w`` ``(n, n_w)``."""
        return self.x_nom + (self.S @ w[:, :, None])[:, :, 0]


@runtime_checkable
class Linearizer(Protocol):
    """``linearize(x, u) -> AffinePrediction``: the one-step map and ``∂f/∂w`` at ``w = 0``."""

    spec: PlantSpec
    tolerance: float
    """Scaled disagreement of ``f(x, u, 0)`` with the plant (see :mod:`controllers.safety`)."""

    def linearize(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> AffinePrediction:
        """Rows ``x`` ``(n, n_x)``, ``u`` ``(n, n_u)`` (validated by the caller)."""
        ...

    def describe(self) -> dict[str, Any]:
        """A JSON-ready identity."""
        ...


def _predict_anywhere(model_plant: Any) -> None:
    """A plant reserved for prediction predicts from any state (a check may be asked about a
    state outside ``X``): lift its refusal of resets outside ``X`` where it has one."""
    if isinstance(getattr(type(model_plant), "allow_outside", None), property):
        model_plant.allow_outside = True


class FMULinearizer:
    """``f(x, u, 0)`` from a second FMU instance and ``S`` by central differences on it.

    Per row (~50 µs): reset to ``x``, snapshot, one step at ``w = 0`` and, per disturbance
    ``j``, two steps at ``±h_j e_j`` from the snapshot (``fmi2SetFMUstate``: bit-identical to a
    reset, cheaper); ``S[:, j] = (f(+h_j e_j) - f(-h_j e_j)) / (2 h_j)`` with
    ``h_j = rel_step · max(|W_j|)``.

    The step trades truncation (``O(h²)``, tiny: ``f`` is nearly affine in ``w``) against the
    noise of the FMU's adaptive integrator (rtol 1e-10), which changes its step sequence with
    ``w``: at ``rel_step = 1e-3`` the scaled error of ``S w̄`` against the CasADi variational
    equation was <= 2.2e-9 on 200 random ``(x, u)`` in the RCIS (1e-1: 1e-8; over all of ``X``,
    ignition included, 1e-2 errs by 1e-5 and 1e-3 by 6e-8).

    Args:
        model_plant: an FMU plant instance *reserved for prediction* (never the loop's plant);
            it must support ``save``/``restore``.
        rel_step: difference step as a fraction of the disturbance bound, in ``(0, 1]``.

    Raises:
        SpecError: ``rel_step`` out of range.
    """

    tolerance = FMUModel.tolerance

    def __init__(self, model_plant: Plant, rel_step: float = 1e-3) -> None:
        if not (isinstance(rel_step, (int, float)) and 0.0 < rel_step <= 1.0):
            raise SpecError(f"rel_step must be a number in (0, 1], got {rel_step!r}")
        for name in ("save", "restore", "reset", "step"):
            if not callable(getattr(model_plant, name, None)):
                raise SpecError(
                    f"FMULinearizer needs a plant with {name}(); got {type(model_plant).__name__}"
                )
        self.plant = model_plant
        _predict_anywhere(model_plant)
        self.spec = model_plant.spec
        self.rel_step = float(rel_step)
        W = self.spec.W
        w_abs = np.maximum(np.abs(W.lo), np.abs(W.hi))
        self.h = self.rel_step * np.where(w_abs > 0.0, w_abs, 1.0)
        n_w = self.spec.n_w
        self._plus = [np.where(np.arange(n_w) == j, self.h[j], 0.0) for j in range(n_w)]
        self._minus = [-p for p in self._plus]

    def linearize(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> AffinePrediction:
        n, n_x, n_w = len(x), self.spec.n_x, self.spec.n_w
        x_nom = np.empty((n, n_x))
        S = np.empty((n, n_x, n_w))
        p = self.plant
        step, restore = p.step, p.restore
        for i in range(n):
            p.reset(x[i])
            snap = p.save()
            ui = u[i]
            x_nom[i] = step(ui)
            for j in range(n_w):
                restore(snap)
                a = step(ui, self._plus[j])
                restore(snap)
                b = step(ui, self._minus[j])
                S[i, :, j] = (a - b) / (2.0 * self.h[j])
        return AffinePrediction(x_nom, S)

    def describe(self) -> dict[str, Any]:
        path = getattr(self.plant, "path", None)
        return {
            "kind": "fmu_central_differences",
            "fmu": str(path) if path else None,
            "rel_step": self.rel_step,
            "tolerance": self.tolerance,
        }


class HybridLinearizer:
    """``f(x, u, 0)`` from a second FMU instance, ``S`` from the CSTR's variational equation in C.

    Per row: one reset and one step of the FMU at ``w = 0`` — ``x_nom`` is the plant's own value
    bit for bit, as with :class:`FMULinearizer` — and ``S = ∂f/∂w`` from ``Σ' = J_x Σ + J_w``,
    ``Σ(0) = 0``, integrated with the state by ``substeps`` fixed Dormand–Prince 5 steps of the
    paper's CSTR model (:mod:`controllers._robust_fast`, the sound check's centre code): no
    difference quotients, so none of their step-size noise, at ~1 µs instead of four more FMU
    steps and snapshots. The FMU and the model are the same ODE (the FMU is tested against a
    Radau reference to 1e-6 of each state's range); at the default 10 substeps the scaled error
    of ``S w̄`` against the CasADi variational equation (CVODES at 1e-13) was <= 3e-10 on 1,000
    random ``(x, u)`` in the RCIS, against 5.2e-9 for :class:`FMULinearizer`'s central
    differences (``tests/controllers/test_robust.py`` checks 2e-9).

    Args:
        model_plant: an FMU plant instance *reserved for prediction* (never the loop's plant).
        params: the CSTR parameters of the sensitivity (the paper's by default); they must be
            the FMU's.
        substeps: DP5 steps per sampling period for ``S`` (count, >= 1; the error falls as
            ``substeps⁻⁵``: 8.8e-10 at 8, 1.8e-11 at 16, 3.1e-12 at 24).

    Raises:
        SpecError: the plant is not the CSTR's shape (2 states, 1 input, 2 disturbances), the
            C extension is not built, or ``substeps`` is not a positive integer.
    """

    tolerance = FMUModel.tolerance

    def __init__(
        self, model_plant: Plant, params: CSTRParameters | None = None, substeps: int = 10
    ) -> None:
        if not (isinstance(substeps, int) and substeps >= 1):
            raise SpecError(f"substeps must be a positive integer, got {substeps!r}")
        for name in ("reset", "step"):
            if not callable(getattr(model_plant, name, None)):
                raise SpecError(
                    f"HybridLinearizer needs a plant with {name}(); "
                    f"got {type(model_plant).__name__}"
                )
        self.plant = model_plant
        _predict_anywhere(model_plant)
        self.spec = model_plant.spec
        if not _is_c_cstr(self.spec):
            raise SpecError(
                "HybridLinearizer needs the CSTR's shapes (2 states, 1 input, 2 disturbances) "
                f"and the built extension controllers._robust_fast; got {self.spec.name!r} "
                f"({self.spec.n_x}, {self.spec.n_u}, {self.spec.n_w})"
                + ("" if _robust_fast is not None else ", extension not built")
            )
        self.params = params if params is not None else CSTRParameters()
        self.substeps = substeps
        self._c = _c_model(self.params, self.spec, CISConfig(), np.zeros((1, 2)), np.zeros(1))
        self._scratch = np.empty((1, 2))  # the DP5 centre, unused (x_nom is the FMU's)

    def linearize(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> AffinePrediction:
        n = len(x)
        p = self.plant
        if n == 1:
            p.reset(x[0])
            x_nom = p.step(u[0])[None]
        else:
            x_nom = np.empty((n, 2))
            for i in range(n):
                p.reset(x[i])
                x_nom[i] = p.step(u[i])
        S = np.empty((n, 2, 2))
        scratch = self._scratch if n == 1 else np.empty((n, 2))
        _robust_fast.sensitivity(
            self._c, n, self.substeps, np.ascontiguousarray(x), np.ascontiguousarray(u), scratch, S
        )
        return AffinePrediction(x_nom, S)

    def describe(self) -> dict[str, Any]:
        path = getattr(self.plant, "path", None)
        return {
            "kind": "fmu_step_and_model_sensitivity",
            "fmu": str(path) if path else None,
            "sensitivity": {"model": "cstr", "params": self.params.to_dict(), "method": "dp5"},
            "substeps": self.substeps,
            "tolerance": self.tolerance,
        }


class ModelLinearizer:
    """``f(x, u, 0)`` and ``S = ∂f/∂w`` both from the CSTR model in C: no FMU call.

    Per row: ``substeps`` fixed Dormand–Prince 5 steps of the state and its variational equation
    ``Σ' = J_x Σ + J_w``, ``Σ(0) = 0`` (:mod:`controllers._robust_fast`, the code of
    :class:`HybridLinearizer`'s ``S``, which also gives the centre). The paper's method
    linearizes its model; this is that model, the plant FMU's ODE, integrated by a fixed-step
    method instead of the FMU's adaptive one. The centre's distance to the FMU's step is measured
    by ``tests/controllers/test_robust.py`` on random ``(x, u)`` in the RCIS (it must stay below
    1e-8 in scaled units, a thousandth of the closed form's ``tolerance``), and the closed form's
    cost with it by ``benchmarks/bench_robust.py``.

    Args:
        spec: the plant's spec (the CSTR's shapes: 2 states, 1 input, 2 disturbances).
        params: the CSTR parameters (the paper's by default); they must be the plant's.
        substeps: DP5 steps per sampling period (count, >= 1).

    Raises:
        SpecError: not the CSTR's shapes, the C extension not built, or ``substeps`` not a
            positive integer.
    """

    tolerance = FMUModel.tolerance

    def __init__(
        self, spec: PlantSpec, params: CSTRParameters | None = None, substeps: int = 10
    ) -> None:
        if not (isinstance(substeps, int) and not isinstance(substeps, bool) and substeps >= 1):
            raise SpecError(f"substeps must be a positive integer, got {substeps!r}")
        if not _is_c_cstr(spec):
            raise SpecError(
                "ModelLinearizer needs the CSTR's shapes (2 states, 1 input, 2 disturbances) "
                f"and the built extension controllers._robust_fast; got {spec.name!r} "
                f"({spec.n_x}, {spec.n_u}, {spec.n_w})"
                + ("" if _robust_fast is not None else ", extension not built")
            )
        self.spec = spec
        self.params = params if params is not None else CSTRParameters()
        self.substeps = substeps
        self._c = _c_model(self.params, spec, CISConfig(), np.zeros((1, 2)), np.zeros(1))

    def linearize(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> AffinePrediction:
        n = len(x)
        x_nom, S = np.empty((n, 2)), np.empty((n, 2, 2))
        _robust_fast.sensitivity(
            self._c, n, self.substeps, np.ascontiguousarray(x), np.ascontiguousarray(u), x_nom, S
        )
        return AffinePrediction(x_nom, S)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "model_dp5_state_and_sensitivity",
            "model": {"plant": "cstr", "params": self.params.to_dict(), "method": "dp5"},
            "substeps": self.substeps,
            "tolerance": self.tolerance,
        }


class CasadiLinearizer:
    """``f(x, u, 0)`` and ``S = Ed`` from a :class:`~plantsim.model.CasadiModel`.

    ``Ed`` comes from the model's variational equation (``step_jacobian_function``, CVODES at the
    model's tolerances); rows are evaluated as one mapped CasADi call.

    Args:
        model: the CasADi model (e.g. :func:`plantsim.model.cstr_model`).
    """

    tolerance = CasadiPredictor.tolerance
    _MAX_MAPS = 8

    def __init__(self, model: Any) -> None:
        self.model = model
        self.spec = model.spec
        self._maps: dict[int, Any] = {}

    def linearize(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> AffinePrediction:
        n = len(x)
        x_nom = self.model.step_batch(x, u)  # validates u in U
        F = self._maps.get(n)
        if F is None:
            if len(self._maps) >= self._MAX_MAPS:
                self._maps.pop(next(iter(self._maps)))
            F = self._maps[n] = self.model.step_jacobian_function.map(n)
        n_x, n_w = self.spec.n_x, self.spec.n_w
        try:
            Ed = F(x.T, u.T, np.zeros((n_w, n)))[2].full()  # (n_x, n * n_w), blocks per row
        except RuntimeError as e:
            raise WorstCaseError(f"the variational equation failed for {n} rows: {e}") from e
        S = Ed.reshape(n_x, n, n_w).transpose(1, 0, 2)
        if not np.all(np.isfinite(S)):
            i = int(np.flatnonzero(~np.all(np.isfinite(S), axis=(1, 2)))[0])
            raise WorstCaseError(f"non-finite ∂f/∂w at x = {x[i].tolist()}, u = {u[i].tolist()}")
        return AffinePrediction(np.asarray(x_nom, dtype=np.float64), np.ascontiguousarray(S))

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "casadi_variational",
            "model": repr(self.model),
            "tolerance": self.tolerance,
        }


def _check_inputs(spec: PlantSpec, x: ArrayLike, u: ArrayLike) -> tuple[NDArray, NDArray]:
    xa, ua = as_batch(spec, x, u)
    lo, hi = spec.U.lo, spec.U.hi
    if not ((ua >= lo).all() and (ua <= hi).all()):
        i, j = np.argwhere((ua < lo) | (ua > hi))[0]
        raise SpecError(
            f"input {spec.input_names[j]} = {ua[i, j]} in row {i} is outside U [{lo[j]}, {hi[j]}]"
        )
    return xa, ua


def _check_tolerance(tolerance: float) -> float:
    t = float(tolerance)
    if not (math.isfinite(t) and t >= 0.0):
        raise SpecError(f"tolerance must be finite and >= 0, got {tolerance!r}")
    return t


def _rows(spec: PlantSpec, x: ArrayLike, u: ArrayLike) -> tuple[NDArray, NDArray]:
    """:func:`_check_inputs` with a fast path for the supervisor's one float64 row.

    The same checks (finite state, input in ``U``) on Python floats, ~1 µs instead of ~7 µs;
    anything else (batches, lists, a failing check) goes through :func:`_check_inputs`, which
    validates and reports.
    """
    if (
        type(x) is np.ndarray
        and type(u) is np.ndarray
        and x.dtype is _F64
        and u.dtype is _F64
        and x.shape == (spec.n_x,)
        and u.shape == (spec.n_u,)
    ):
        U = spec.U
        bounds = _U_LISTS.get(id(U))
        if bounds is None or bounds[0] is not U:
            bounds = _U_LISTS[id(U)] = (U, U.lo.tolist(), U.hi.tolist())
        us = u.tolist()
        ok = math.isfinite(sum(x.tolist()))  # a sum is finite only if every term is
        for a, v, b in zip(bounds[1], us, bounds[2], strict=True):
            ok = ok and a <= v <= b
        if ok:
            return x[None], u[None]
    return _check_inputs(spec, x, u)


_F64 = np.dtype(np.float64)


_U_LISTS: dict[int, tuple[Box, list[float], list[float]]] = {}
"""``U``'s bounds as Python lists per box (kept alive beside its id), for :func:`_rows`."""


def _is_c_cstr(spec: PlantSpec) -> bool:
    """Whether the C transcription applies: built, and the CSTR's shapes."""
    return _robust_fast is not None and (spec.n_x, spec.n_u, spec.n_w) == (2, 1, 2)


def _c_applies(model: Any, spec: PlantSpec, widen: str) -> bool:
    """Whether the sound check's C code is this check's (built or not): the paper's CSTR model,
    the CSTR's shapes and the C code's widening."""
    shapes = (spec.n_x, spec.n_u, spec.n_w) == (2, 1, 2)
    return type(model) is CSTRSensitivityModel and shapes and widen == "all"


def _c_model(
    params: CSTRParameters,
    spec: PlantSpec,
    config: CISConfig,
    A: NDArray[np.float64],
    b: NDArray[np.float64],
) -> Any:
    """Pack the constants of :mod:`controllers._robust_fast` (the CSTR, the boxes, the enclosure
    settings, the scaled facets ``A x <= b``), computed with the numpy code's expressions."""
    p = params
    h, *rest = enclosure_constants(spec, config)
    floats = np.concatenate(
        [
            [
                p.k0,
                p.E_R,
                p.q / p.V,
                p.cAf,
                p.Tf,
                p.minus_dH / (p.rho * p.cp),
                p.UA / (p.V * p.rho * p.cp),
                0.5 * p.E_R,
                (0.5 - math.sqrt(3.0) / 6.0) * p.E_R,
            ],
            h,
            [spec.dt],
            *rest,
        ]
    ).astype(np.float64)
    return _robust_fast.make(
        floats, np.ascontiguousarray(A, np.float64), np.ascontiguousarray(b, np.float64)
    )


# ---------------------------------------------------------------------------------------------
# The closed form
# ---------------------------------------------------------------------------------------------
class _AffineWorstCase:
    """The closed form of :func:`affine_worst_case` with its arrays prepared once."""

    def __init__(self, facets: _ScaledFacets, W: Box) -> None:
        self.A, self.b = facets.A, facets.b
        self.w_c, self.w_r = W.center, W.width / 2.0

    def __call__(
        self, pred: AffinePrediction, extra: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        A, w_c, w_r = self.A, self.w_c, self.w_r
        if len(pred) == 1 and extra is None:  # the supervisor's common case, ~4x fewer µs
            G1 = A @ pred.S[0]
            vals1 = A @ pred.x_nom[0] - self.b + G1 @ w_c + np.abs(G1) @ w_r
            k = int(vals1.argmax())
            w1 = w_c + np.where(G1[k] >= 0.0, w_r, -w_r)
            return vals1[k : k + 1], w1[None], np.array([k])
        G = A @ pred.S  # (n, c, n_w)
        vals = pred.x_nom @ A.T - self.b + G @ w_c + np.abs(G) @ w_r
        if extra is not None:
            vals = vals + extra
        i = np.argmax(vals, axis=1)
        rows = np.arange(len(i))
        w = w_c + np.where(G[rows, i] >= 0.0, w_r, -w_r)
        return vals[rows, i], w, i


def affine_worst_case(
    region: Polytope,
    spec: PlantSpec,
    pred: AffinePrediction,
    extra: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
    """Closed-form optimum of paper eq. ``opt_max`` for a prediction affine in ``w`` over a box.

    With ``G = Â S`` and ``g = Â x_nom - b̂`` (the facets of ``R`` scaled to unit ``‖Â_i D‖``,
    see :mod:`controllers.safety`), facet ``i``'s worst case over
    ``W = [w_c - w_r, w_c + w_r]`` is ``g_i + G_i w_c + |G_i| w_r``, reached at
    ``w = w_c + sign(G_i) w_r`` (``+`` for a zero entry); ``J* = max_i`` of it.

    Args:
        region: the safe set ``R``.
        spec: the plant (``X`` scales the facets, ``W`` is the disturbance box).
        pred: ``x_nom`` ``(n, n_x)`` and ``S`` ``(n, n_x, n_w)``.
        extra: optional ``(n, c)`` amounts added to each facet's value (the sound check's
            remainder bound), scaled units.

    Returns:
        ``(J, w_worst, facet)``: ``J*`` per row ``(n,)`` (scaled units; ``margin = -J``), the
        maximizing disturbance ``(n, n_w)`` and the index of the maximizing facet ``(n,)``.

    Example:
        >>> from plantsim.cstr import CSTR_SPEC
        >>> R = Polytope.from_box(CSTR_SPEC.X)  # J* = -(distance to the nearest facet)
        >>> pred = AffinePrediction(np.array([[0.5, 354.0]]), np.array([[[0.0, 0.0], [0.0, 0.1]]]))
        >>> J, w, facet = affine_worst_case(R, CSTR_SPEC, pred)  # T' = 354 + 0.1 w_Tf, |w_Tf| <= 2
        >>> round(float(J[0]), 6), w.tolist()
        (-0.08, [[0.1, 2.0]])
    """
    return _AffineWorstCase(_ScaledFacets(region, spec), spec.W)(pred, extra)


class ClosedFormCheck:
    """The linearized worst case of paper eq. ``opt_max`` in closed form.

    ``J* = max_i (Â_i f(x, u, 0) - b̂_i + |Â_i S| w̄)`` in scaled units (rows ``Â_i`` of unit
    ``‖Â_i D‖``), i.e. ``margin = min_i ((b_i - A_i x̄) / n_i - |A_i S| w̄ / n_i)``; the worst
    ``w`` is the sign vector of ``A_i S`` of the maximizing facet. The same value as the paper's
    MILP (:class:`MILPCheck`) on the same linearization. **Not sound**: the linearization
    remainder is ignored (see :class:`SoundCheck`).

    Args:
        linearizer: source of ``f(x, u, 0)`` and ``S`` (:class:`ModelLinearizer`,
            :class:`HybridLinearizer`, :class:`FMULinearizer`, :class:`CasadiLinearizer`).
        region: the safe set ``R`` (the RCIS polytope).
        tolerance: required scaled margin; the linearizer's ``tolerance`` if None.
    """

    def __init__(self, linearizer: Linearizer, region: Polytope, tolerance: float | None = None):
        self.linearizer = linearizer
        self.spec = linearizer.spec
        self.region = region
        self.tolerance = _check_tolerance(linearizer.tolerance if tolerance is None else tolerance)
        self._facets = _ScaledFacets(region, self.spec)
        self._solve = _AffineWorstCase(self._facets, self.spec.W)
        # the same closed form in C (controllers._robust_fast) for 2 states and 2 disturbances;
        # with the hybrid linearizer, one row is fused: FMU step, then S and J* in one C call
        hybrid = isinstance(linearizer, HybridLinearizer)
        own = isinstance(linearizer, ModelLinearizer)
        self._c = (
            _c_model(
                linearizer.params if hybrid or own else CSTRParameters(),  # type: ignore[attr-defined]
                self.spec,
                CISConfig(),
                self._facets.A,
                self._facets.b,
            )  # fmt: skip
            if _robust_fast is not None and (self.spec.n_x, self.spec.n_w) == (2, 2)
            else None
        )
        if self._c is None and (self.spec.n_x, self.spec.n_w) == (2, 2):
            native.note_fallback("controllers._robust_fast")  # C would have applied: numpy
        self._hybrid = hybrid and self._c is not None
        self._own = own and self._c is not None  # the model's linearization, fused in one call

    def worst_case(self, pred: AffinePrediction) -> Verdict:
        """The verdict for given linearizations (no model evaluation)."""
        c = self._c
        if c is None:
            J, w, _ = self._solve(pred)
        elif len(pred) == 1:  # the supervisor's case: no array work besides the Verdict's
            (x0, x1), (s00, s01, s10, s11) = pred.x_nom[0].tolist(), pred.S[0].ravel().tolist()
            J1, w0, w1, _ = _robust_fast.worst_case1(c, x0, x1, s00, s01, s10, s11)
            m = -J1
            return Verdict(
                np.array([m >= self.tolerance]),
                np.array([[x0 + (s00 * w0 + s01 * w1), x1 + (s10 * w0 + s11 * w1)]]),
                np.array([m]),
                np.array([[w0, w1]]),
            )
        else:
            n = len(pred)
            J, w, facet = np.empty(n), np.empty((n, 2)), np.empty(n, dtype=np.int64)
            _robust_fast.worst_case(
                c, n, np.ascontiguousarray(pred.x_nom), np.ascontiguousarray(pred.S), J, w, facet
            )
        margin = -J
        return Verdict(margin >= self.tolerance, pred.at(w), margin, w)

    def check(self, x: ArrayLike, u: ArrayLike) -> Verdict:
        xa, ua = _rows(self.spec, x, u)
        if self._own and len(xa) == 1:  # linearize + worst_case in one C call, the same numbers
            z = xa[0].tolist()
            J, w0, w1, p0, p1, _, _ = _robust_fast.model1(
                self._c,
                self.linearizer.substeps,
                z[0],
                z[1],
                float(ua[0, 0]),  # type: ignore[attr-defined]
            )
            m = -J
            return Verdict(
                np.array([m >= self.tolerance]), np.array([[p0, p1]]), np.array([m]),
                np.array([[w0, w1]]),
            )  # fmt: skip
        if self._hybrid and len(xa) == 1:  # the same numbers as linearize + worst_case, fused
            lin = self.linearizer
            lin.plant.reset(xa[0])  # type: ignore[attr-defined]
            x0, x1 = lin.plant.step(ua[0]).tolist()  # type: ignore[attr-defined]
            z = xa[0].tolist()
            J, w0, w1, p0, p1 = _robust_fast.hybrid1(
                self._c,
                lin.substeps,
                z[0],
                z[1],
                float(ua[0, 0]),
                x0,
                x1,  # type: ignore[attr-defined]
            )
            m = -J
            return Verdict(
                np.array([m >= self.tolerance]), np.array([[p0, p1]]), np.array([m]),
                np.array([[w0, w1]]),
            )  # fmt: skip
        return self.worst_case(self.linearizer.linearize(xa, ua))

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "worst_case_closed_form",
            "tolerance": self.tolerance,
            "linearizer": self.linearizer.describe(),
            "W": self.spec.W.to_dict(),
            "region": self.region.to_dict(),
        }


# ---------------------------------------------------------------------------------------------
# The paper's MILP in Pyomo + HiGHS
# ---------------------------------------------------------------------------------------------
_HIGHS_OPTIONS: dict[str, Any] = {
    "output_flag": False,
    # The feasibility-jump primal heuristic (on by default in HiGHS 1.15) took 27% of a solve
    # loop under perf; off, a repeated solve of this 13-row MIP went from 4.1 to 0.54 ms.
    "mip_heuristic_run_feasibility_jump": False,
    # These MIPs close at the root node: symmetry detection, restarts and the RINS / RENS /
    # root-reduced-cost heuristics only add fixed cost. Off, 500 interleaved solves took 1.81
    # instead of 1.91 ms CPU at the median (2.06 instead of 2.44 ms mean; same optima).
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
    descriptors redirected), sets every option again and builds a results object — 5.1 vs
    2.2 ms per check at the median on the shared 2-core machine (``bench_robust.py`` prints the
    split; up to 12 vs 2.4 ms under heavier load). ``direct=False`` keeps the wrapper. With
    ``rebuild=True`` every check builds a new model and a new ``SolverFactory("appsi_highs")``
    (the timing baseline of a straightforward script). All use the same HiGHS options.

    The persistent model is warm-started by default (``warm_start=None`` means "unless
    rebuilt"): each solve starts from the closed-form optimum as a MIP start (``w``, ``x̂'``,
    ``y``, ``z``); HiGHS then only proves it optimal, which it still does (a wrong start would be
    improved on, an infeasible one ignored), so the value stays the MILP's own. Measured: 1.03
    instead of 2.22 ms per solve cold (``warm_start=False``; ``bench_robust.py``).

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
        import pyomo.environ as pyo  # import here: Pyomo takes ~1 s to import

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


# ---------------------------------------------------------------------------------------------
# The sound check
# ---------------------------------------------------------------------------------------------
@runtime_checkable
class SensitivityModel(EnclosureModel, Protocol):
    """An :class:`~plantsim.invariance.EnclosureModel` with what the sound check adds.

    Besides ``spec``, ``rhs``, ``jacobian_bounds`` and ``to_dict`` (the set computation's
    model), the sound check integrates the variational equation of the centre trajectory and
    bounds how much ``∂F/∂w`` varies over a box.
    """

    def point_jacobians(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(∂F/∂x, ∂F/∂w)`` at points, shapes ``(n, n_x, n_x)``, ``(n, n_x, n_w)``."""
        ...

    def disturbance_jacobian_spread(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """A bound on ``sup - inf`` of each entry of ``∂F/∂w`` over a box, ``(n, n_x, n_w)``."""
        ...

    def jacobian_variation(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bounds of ``|∂(∂F/∂x)_ij / ∂x_k|`` and ``|∂(∂F/∂x)_ij / ∂w_l|`` over a box, shapes
        ``(n, n_x, n_x, n_x)`` and ``(n, n_x, n_x, n_w)``; ``inf`` where no bound exists."""
        ...


@dataclass(frozen=True)
class CSTRSensitivityModel(CSTREnclosureModel):
    """The paper's CSTR as a :class:`SensitivityModel`.

    The disturbance enters the right-hand side affinely with the constant Jacobian
    ``∂F/∂w = diag(q/V, q/V)`` (paper Sec. 5.1: ``w`` adds to ``c_Af`` and ``T_f``), so its
    spread over any box is exactly zero; point Jacobians are the closed-form
    :func:`plantsim.cstr.cstr_jacobian`.
    """

    params: CSTRParameters = field(default_factory=CSTRParameters)
    constant_disturbance_jacobian: ClassVar[bool] = True

    def point_jacobians(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        J_x, _, J_w = cstr_jacobian(x, self.params)
        return J_x, J_w

    def disturbance_jacobian_spread(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        return np.zeros((x_lo.shape[0], self.spec.n_x, self.spec.n_w))

    def jacobian_variation(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Second derivatives of the CSTR right-hand side, bounded over boxes.

        The only nonlinearity is the rate ``r = k(T) c_A``, ``k = k0 exp(-E_R / T)``: ``r_cc = 0``,
        ``r_cT = k'``, ``r_TT = k'' c_A`` with ``k' = k E_R / T²`` and
        ``k'' = k E_R / T³ (E_R / T - 2)``. On ``0 < T < (1/2 - √3/6) E_R`` (below ~1849 K for
        the paper's ``E_R``) both are positive and increasing (``(ln k'')' > 0`` there reduces to
        ``6 T² - 6 E_R T + E_R² > 0``), so their suprema are at the upper temperature bound;
        other boxes get ``inf``. ``∂F/∂x`` does not depend on ``w``.
        """
        p = self.params
        n = x_lo.shape[0]
        g = p.minus_dH / (p.rho * p.cp)
        Th = x_hi[:, 1]
        c_abs = np.maximum(np.abs(x_lo[:, 0]), np.abs(x_hi[:, 0]))
        ok = (x_lo[:, 1] > 0.0) & (Th < (0.5 - math.sqrt(3.0) / 6.0) * p.E_R)
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            k = p.k0 * np.exp(-p.E_R / Th)
            k1 = k * p.E_R / Th**2
            k2c = k * p.E_R / Th**3 * (p.E_R / Th - 2.0) * c_abs
        Hx = np.zeros((n, 2, 2, 2))
        Hx[:, 0, 0, 1] = k1
        Hx[:, 0, 1, 0] = k1
        Hx[:, 0, 1, 1] = k2c
        Hx[:, 1, 0, 1] = g * k1
        Hx[:, 1, 1, 0] = g * k1
        Hx[:, 1, 1, 1] = g * k2c
        Hx[~ok] = np.inf
        return Hx, np.zeros((n, 2, 2, self.spec.n_w))


@dataclass(frozen=True)
class AffineEnclosure:
    """``f(x, u, w) ∈ x_c + S_c w ± rho`` for all ``w ∈ W``, per row.

    Attributes:
        x_c: DP5 centre ``≈ f(x, u, 0)``, shape ``(n, n_x)``.
        S_c: DP5 sensitivity ``≈ ∂f/∂w`` at ``(x, u, 0)``, shape ``(n, n_x, n_w)``.
        rho: remainder bound (state units), shape ``(n, n_x)``; ``inf`` where rejected.
        valid: the enclosure was accepted, shape ``(n,)``.
    """

    x_c: NDArray[np.float64]
    S_c: NDArray[np.float64]
    rho: NDArray[np.float64]
    valid: NDArray[np.bool_]


WIDENINGS = ("all", "failed")
"""How the a-priori box of a substep grows when its Picard test fails (:func:`affine_enclosure`)."""


def affine_enclosure(
    model: SensitivityModel,
    x: NDArray[np.float64],
    u: NDArray[np.float64],
    config: CISConfig,
    w_box: Box | None = None,
    widen: str = "all",
) -> AffineEnclosure:
    """A sound affine-in-``w`` enclosure of the one-step map from points (see :class:`SoundCheck`).

    Args:
        model: the plant model.
        x: states ``(n, n_x)`` (validated by the caller).
        u: inputs ``(n, n_u)``.
        config: substeps, pads, region margin, Picard tries, Jacobian inflation (the set
            computation's :class:`~plantsim.invariance.CISConfig`; its grid fields are unused).
        w_box: the disturbance box (``model.spec.W`` if None); must contain 0.
        widen: when a row's Picard test fails, ``"all"`` widens every dimension of its box (the
            set computation's rule, and the C code's) and ``"failed"`` only the dimensions whose
            test failed. Both are sound (any box that passes the test encloses the
            trajectories); ``"failed"`` converges where a disturbance reaches a state only
            through the coupling (Van de Vusse's ``c_B``): widening every dimension each try
            lets the disturbed state's box grow as fast as the coupled state's, which then stays
            a step behind through its own Jacobian term, and the pair is rejected.

    Raises:
        SpecError: ``w_box`` does not contain ``w = 0``, or ``widen`` is not valid.
    """
    if widen not in WIDENINGS:
        raise SpecError(f"widen must be one of {', '.join(WIDENINGS)}, got {widen!r}")
    spec = model.spec
    W = spec.W if w_box is None else w_box
    if not np.all((W.lo <= 0.0) & (W.hi >= 0.0)):
        raise SpecError(f"the disturbance box must contain w = 0 (the expansion point), got {W}")
    n, n_x = x.shape
    n_w = spec.n_w
    h = spec.dt / config.substeps
    scale = spec.X.width
    reg_lo = spec.X.lo - config.region_margin * scale
    reg_hi = spec.X.hi + config.region_margin * scale
    pad = config.pad_abs * scale
    infl = config.jacobian_inflation
    w_c, w_r = W.center, W.width / 2.0
    w_abs = np.maximum(np.abs(W.lo), np.abs(W.hi))
    W_lo = np.broadcast_to(W.lo, (n, n_w))
    W_hi = np.broadcast_to(W.hi, (n, n_w))
    zero_w = np.zeros((n, n_w))
    W_c = np.broadcast_to(w_c, (n, n_w))
    idx = np.arange(n_x)

    def bounds(lo: NDArray, hi: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        J = model.jacobian_bounds(lo, hi, u, u, W_lo, W_hi)
        jlo = J.jx_lo - infl * np.abs(J.jx_lo)
        jhi = J.jx_hi + infl * np.abs(J.jx_hi)
        return jlo, jhi, np.maximum(np.abs(jlo), np.abs(jhi)), J.jw_abs * (1.0 + infl)

    def aug_rhs(xs: NDArray, Ss: NDArray) -> tuple[NDArray, NDArray]:
        J_x, J_w = model.point_jacobians(xs, u, zero_w)
        return model.rhs(xs, u, zero_w), J_x @ Ss + J_w

    xc = x.copy()
    Sc = np.zeros((n, n_x, n_w))
    rho = np.zeros((n, n_x))
    ok = np.ones(n, dtype=bool)
    with np.errstate(all="ignore"):
        kx, kS = aug_rhs(xc, Sc)
        for _ in range(config.substeps):
            # (1) every state at t_k: |x(t_k; w) - x_c| <= |S_c| |w|max + rho
            s_k = np.abs(Sc) @ w_abs
            e_lo, e_hi = xc - s_k - rho, xc + s_k + rho
            # (2) a-priori box over the substep (the Picard test of invariance._substep)
            step = h * kx
            b_lo = np.minimum(e_lo, e_lo + step)
            b_hi = np.maximum(e_hi, e_hi + step)
            wid = b_hi - b_lo + 1e-6 * scale
            b_lo, b_hi = b_lo - WIDEN0 * wid, b_hi + WIDEN0 * wid
            accepted = np.zeros(n, dtype=bool)
            for _try in range(config.enclosure_tries):
                jlo, jhi, jabs, jw = bounds(b_lo, b_hi)
                rb = 0.5 * (b_hi - b_lo)
                fc = model.rhs(0.5 * (b_lo + b_hi), u, W_c)
                spread = matvec(jabs, rb) + jw @ w_r
                p_lo = e_lo + h * np.minimum(fc - spread, 0.0)
                p_hi = e_hi + h * np.maximum(fc + spread, 0.0)
                inside = (p_lo >= b_lo) & (p_hi <= b_hi)
                accepted |= np.all(inside, axis=1)
                if accepted.all():
                    break  # the bounds above are those of the final boxes
                nlo, nhi = np.minimum(b_lo, p_lo), np.maximum(b_hi, p_hi)
                wid = nhi - nlo
                keep = accepted[:, None] if widen == "all" else accepted[:, None] | inside
                b_lo = np.where(keep, b_lo, nlo - 0.5 * wid)
                b_hi = np.where(keep, b_hi, nhi + 0.5 * wid)
            else:
                jlo, jhi, jabs, jw = bounds(b_lo, b_hi)
            ok &= accepted & np.all((b_lo >= reg_lo) & (b_hi <= reg_hi), axis=1)
            # (3) bounds over the a-priori box x W: Metzler L, and the variation of J_x
            L = jabs.copy()
            L[:, idx, idx] = jhi[:, idx, idx]
            dJw = model.disturbance_jacobian_spread(b_lo, b_hi, u, W_lo, W_hi)
            Hx, Hw = model.jacobian_variation(b_lo, b_hi, u, W_lo, W_hi)
            # (4) sup over the substep of |Σ(s) w| and of |e(s)| (both obey
            #     |·|' <= |J_x| |·| + |J_w| |w|max from |S_c| |w|max)
            sigma, big1 = growth_bound(jabs, jw @ w_abs, s_k, h, scale)
            # (5) |J̄_x - J_0| <= min(J_hi - J_lo, (Hx |e| + Hw |w|max) / 2), and the remainder
            #     ρ' <= L ρ + |J̄_x - J_0| σ + ΔJ_w |w|max
            var = 0.5 * (Hx @ sigma[:, None, :, None] + Hw @ w_abs[None, None, :, None])[..., 0]
            dJ = np.fmin(jhi - jlo, var)  # fmin: a NaN (inf * 0) falls back to the width
            d = matvec(dJ, sigma) + dJw @ w_abs
            rho_new, big2 = growth_bound(L, d, rho, h, scale)
            # (6) centre and sensitivity: one Dormand-Prince 5(4) step of the augmented system
            ks_x, ks_S = [kx], [kS]
            for i in range(1, 6):
                xi = xc + h * sum(a * k for a, k in zip(DP_A[i], ks_x, strict=False))
                Si = Sc + h * sum(a * k for a, k in zip(DP_A[i], ks_S, strict=False))
                fx, fS = aug_rhs(xi, Si)
                ks_x.append(fx)
                ks_S.append(fS)
            xc = xc + h * sum(bb * k for bb, k in zip(DP_B, ks_x, strict=True))
            Sc = Sc + h * sum(bb * k for bb, k in zip(DP_B, ks_S, strict=True))
            kx, kS = aug_rhs(xc, Sc)
            ks_x.append(kx)
            ks_S.append(kS)
            err_x = h * sum(e * k for e, k in zip(DP_E, ks_x, strict=True) if e != 0.0)
            err_S = h * sum(e * k for e, k in zip(DP_E, ks_S, strict=True) if e != 0.0)
            rho = rho_new + config.pad_factor * (np.abs(err_x) + np.abs(err_S) @ w_abs) + pad
            ok &= ~big1 & ~big2
            ok &= np.all(np.isfinite(rho) & np.isfinite(xc), axis=1)
            ok &= np.all(np.isfinite(Sc), axis=(1, 2))
    rho = np.where(ok[:, None], rho, np.inf)
    return AffineEnclosure(xc, Sc, rho, ok)


class SoundCheck:
    """A worst-case check that is sound for the exact one-step map (under one stated assumption).

    For each row it computes an **affine enclosure** of the one-step map in ``w``:

        |f(x, u, w) - (x_c + S_c w)| <= ρ   for every w ∈ W (elementwise, state units),

    with ``x_c``, ``S_c`` the Dormand–Prince 5(4) solution of the state and its variational
    equation ``Σ' = J_x Σ + J_w`` from ``(x, 0)`` at ``w = 0`` over ``config.substeps`` substeps,
    and ``ρ`` propagated per substep ``[t_k, t_k + h]`` by the set computation's own machinery
    (:mod:`plantsim.invariance`):

    1. ``E_k = x_c ± (|S_c| |w|max + ρ)`` contains every ``x(t_k; w)``; a Picard-tested a-priori
       box ``B_k`` (``E_k + [0, h] F(B_k, u, W) ⊆ B_k``) contains every trajectory over the
       substep — the true ones, the centre (``w = 0``) and those of the affine family
       ``x_c + S_c w`` with disturbance ``w``;
    2. the remainder ``δ(s) = x(s; w) - x_0(s) - Σ(s) w`` of the affine family (``x_0`` the
       centre trajectory, ``Σ`` its sensitivity from ``Σ(0) = S_c``) obeys
       ``δ' = J̄ δ + (J̄ - J_0) Σ w + (J̄_w - J_w0) w`` with mean-value Jacobians ``J̄`` (along
       the segment from ``x_0`` to the family trajectory, inside ``B_k × W``) and
       ``J_0 = J_x(x_0)``. Bounds over ``B_k × W``: the interval Jacobian ``[J_lo, J_hi]``, its
       Metzler bound ``L``, ``σ ≥ |Σ(s) w|`` and ``≥ |x_fam(s) - x_0(s)|`` (both obey
       ``|·|' <= |J_x| |·| + |J_w| |w|max``; a growth bound from ``|S_c| |w|max``), and
       ``|J̄ - J_0| <= min(J_hi - J_lo, (H_x σ + H_w |w|max) / 2)`` with ``H`` the model's
       bounds of the second derivatives (:meth:`SensitivityModel.jacobian_variation`) — the
       second form makes the remainder second order in ``w``, as it truly is. By the comparison
       lemma ``ρ_{k+1} = exp(L h) ρ_k + ∫_0^h exp(L s) ds (|J̄ - J_0| σ + ΔJ_w |w|max)``,
       bounded by :func:`~plantsim.invariance.growth_bound` (Taylor series with its remainder); the
       first term carries the earlier error, for the true trajectories, through the flow;
    3. plus ``pad_factor`` times the DP5(4) error estimate of ``x_c`` and of ``S_c |w|max``, plus
       ``pad_abs`` of the width of ``X`` — the local errors of the centre and sensitivity steps.

    The margin is then ``min_i (b̂_i - Â_i x_c - |Â_i S_c| w̄ - |Â_i| ρ)`` (scaled facets
    ``Â``, symmetric ``W``; general boxes use ``w_c`` and the half-width), and ``x_pred``,
    ``w_worst`` are ``x_c + S_c w`` at the vertex of the worst facet. A row whose Picard test
    fails (``enclosure_tries`` widenings) or whose a-priori box leaves ``X`` widened by
    ``region_margin`` is rejected: ``margin = -inf``, ``safe = False``, and ``x_pred`` is NaN
    where the centre itself left that widened box (a runaway such as ignition).

    Guarantee: if the check says safe, then ``f(x, u, w) ∈ R`` with scaled margin at least
    ``tolerance`` for **every** ``w ∈ W`` — for the exact solution of the model's ODE, under
    the assumption of :mod:`plantsim.invariance`, its one non-rigorous ingredient: that
    ``pad_factor`` (10) times the DP5(4) error estimate bounds the local error of the 5th-order
    step (here of the augmented state + sensitivity system). It also takes the model's bounds
    as given (interval Jacobians, second derivatives, the spread of ``∂F/∂w``: closed forms for
    the CSTR, the second derivatives checked against finite differences in the tests); no
    directed rounding (Jacobian bounds inflated by ``jacobian_inflation``). The default
    ``tolerance`` 1e-5 covers the plant FMU's own integration error — tested within 1e-6 of
    each state's range against Radau at rtol 1e-12, i.e. within
    ``‖A_i D‖_1 / ‖A_i D‖_2 · 1e-6 <= 1.5e-6`` in scaled margin — so the plant's next state
    lies in ``R`` too.

    Tightness and cost, measured on random ``(x, u)`` with ``x`` in the RCIS (default settings,
    6 substeps; 3,000 cases): the sound margin lay below the true worst case (FMU on a
    21 x 21 grid over ``W``) by 4.5e-5 to 9.0e-4, median 1.2e-4 (scaled), while the linearized
    margin erred by up to 6.0e-4 on the optimistic side; ``substeps = 12`` tightens the median
    by ~15% at twice the cost. For the paper's CSTR (:class:`CSTRSensitivityModel`) the check
    runs in C (``backend="auto"``/``"c"``: :mod:`controllers._robust_fast`, the same operations
    in the same order, tested equal row by row): ~9 µs per row one at a time, ~3 µs per row in a
    batch; the numpy reference (``backend="numpy"``, any :class:`SensitivityModel`) costs ~4.5 ms
    for one row (overhead on tiny arrays) and ~18 µs per row in a batch of 10,000. The C code
    takes the Taylor remainder of the growth bound at each row's own norm, the numpy code at the
    batch's largest — for one row the same, otherwise never larger and still a bound, so the
    guarantee above holds for both.

    Args:
        region: the safe set ``R`` (the RCIS polytope).
        model: the plant model; the paper's CSTR (:class:`CSTRSensitivityModel`) if None.
        tolerance: required scaled margin (default 1e-5).
        config: the enclosure settings (``substeps``, ``pad_factor``, ``pad_abs``,
            ``region_margin``, ``enclosure_tries``, ``jacobian_inflation``); the set
            computation's defaults (:class:`~plantsim.invariance.CISConfig`) if None.
        backend: ``"auto"`` (C for the paper's CSTR when the extension is built; for a plant
            definition's ``DerivedSensitivityModel`` the C code generated and compiled at run
            time by :mod:`controllers.sound_codegen` when a compiler works; else numpy, saying
            why once), ``"c"``, ``"generated"`` (errors if they do not apply) or ``"numpy"``.
        widen: how a failing Picard test grows the a-priori box (:func:`affine_enclosure`):
            ``"all"`` (the default, the C code's) or ``"failed"`` (numpy only; for plants whose
            disturbance reaches some states only through the coupling, e.g. Van de Vusse).

    Raises:
        SpecError: a model without the needed methods, ``W`` without ``0``, a bad ``config``
            or ``backend``.
    """

    def __init__(
        self,
        region: Polytope,
        model: SensitivityModel | None = None,
        tolerance: float = 1e-5,
        config: CISConfig | None = None,
        backend: str = "auto",
        widen: str = "all",
    ) -> None:
        model = model if model is not None else CSTRSensitivityModel()
        for name in (
            "rhs",
            "jacobian_bounds",
            "point_jacobians",
            "disturbance_jacobian_spread",
            "jacobian_variation",
        ):
            if not callable(getattr(model, name, None)):
                raise SpecError(
                    f"SoundCheck needs a SensitivityModel with {name}(); got {type(model).__name__}"
                )
        self.model = model
        self.spec = model.spec
        W = self.spec.W
        if not np.all((W.lo <= 0.0) & (W.hi >= 0.0)):
            raise SpecError(f"the disturbance box must contain w = 0, got {W}")
        self.region = region
        self.tolerance = _check_tolerance(tolerance)
        self.config = config if config is not None else CISConfig()
        if not isinstance(self.config, CISConfig):
            raise SpecError(f"config must be a CISConfig, got {type(self.config).__name__}")
        self._facets = _ScaledFacets(region, self.spec)
        self._solve = _AffineWorstCase(self._facets, W)
        self._abs_A = np.abs(self._facets.A)
        if widen not in WIDENINGS:
            raise SpecError(f"widen must be one of {', '.join(WIDENINGS)}, got {widen!r}")
        self.widen = widen
        c_ok = _robust_fast is not None and _c_applies(model, self.spec, widen)
        if backend not in ("auto", "c", "generated", "numpy"):
            raise SpecError(f"backend must be 'auto', 'c', 'generated' or 'numpy', got {backend!r}")
        if backend == "c" and not c_ok:
            raise SpecError(
                "backend 'c' needs the built extension controllers._robust_fast, the CSTR "
                f"model (CSTRSensitivityModel) and widen='all', got {type(model).__name__}, "
                f"widen={widen!r}"
                + ("" if _robust_fast is not None else "; the extension is not built")
            )
        self.backend = "c" if (backend == "c" or (backend == "auto" and c_ok)) else "numpy"
        if backend == "auto" and _robust_fast is None and _c_applies(model, self.spec, widen):
            native.note_fallback("controllers._robust_fast")  # C would have applied: numpy
        self._c = (
            _c_model(model.params, self.spec, self.config, self._facets.A, self._facets.b)
            if self.backend == "c"
            else None
        )
        self._gen = None  # the generated C code (controllers.sound_codegen) for other models
        if backend == "generated" or (backend == "auto" and self.backend == "numpy"):
            from controllers import sound_codegen as sg

            if backend == "generated" and not sg.applies(model):
                raise SpecError(
                    "backend 'generated' needs a plant definition's DerivedSensitivityModel "
                    f"(PlantDefinition.sensitivity_model()), got {type(model).__name__}"
                )
            if sg.applies(model):
                try:
                    gen = sg.compiled(model)  # type: ignore[arg-type]
                except sg.GeneratedCodeError as e:
                    if backend == "generated":
                        raise
                    sg.note_fallback(str(e))
                else:
                    self._gen = sg.SoundKernel(gen, self.config, self._facets.A,
                                               self._facets.b, widen)  # fmt: skip
                    self.backend = "generated"

    def enclosure(self, x: ArrayLike, u: ArrayLike) -> AffineEnclosure:
        """The affine enclosure of every row (see the class docstring)."""
        xa, ua = _check_inputs(self.spec, x, u)
        if self._gen is not None:
            return AffineEnclosure(*self._gen.enclosure(xa, ua))
        if self._c is None:
            return affine_enclosure(self.model, xa, ua, self.config, widen=self.widen)
        xa, ua = np.ascontiguousarray(xa), np.ascontiguousarray(ua)
        n = len(xa)
        x_c, S_c, rho = np.empty((n, 2)), np.empty((n, 2, 2)), np.empty((n, 2))
        valid = np.empty(n, dtype=np.uint8)
        _robust_fast.enclosure(self._c, n, xa, ua, x_c, S_c, rho, valid)
        return AffineEnclosure(x_c, S_c, rho, valid.astype(bool))

    def check(self, x: ArrayLike, u: ArrayLike) -> Verdict:
        if self._c is not None:
            xa, ua = _rows(self.spec, x, u)
            xa, ua = np.ascontiguousarray(xa), np.ascontiguousarray(ua)
            n = len(xa)
            margin, x_pred, w = np.empty(n), np.empty((n, 2)), np.empty((n, 2))
            valid = np.empty(n, dtype=np.uint8)
            _robust_fast.sound(self._c, n, xa, ua, margin, x_pred, w, valid)
            return Verdict(margin >= self.tolerance, x_pred, margin, w)
        if self._gen is not None:
            margin, x_pred, w, _ = self._gen.check(*_rows(self.spec, x, u))
            return Verdict(margin >= self.tolerance, x_pred, margin, w)
        enc = self.enclosure(x, u)
        pred = AffinePrediction(enc.x_c, enc.S_c)
        with np.errstate(invalid="ignore"):
            extra = np.where(enc.valid[:, None], enc.rho @ self._abs_A.T, 0.0)
            J, w, _ = self._solve(pred, extra)
        margin = np.where(enc.valid, -J, -np.inf)
        with np.errstate(invalid="ignore", over="ignore"):  # a runaway's centre: NaN-ed below
            x_pred = pred.at(w)
        lo = self.spec.X.lo - self.config.region_margin * self.spec.X.width
        hi = self.spec.X.hi + self.config.region_margin * self.spec.X.width
        with np.errstate(invalid="ignore"):
            wild = ~enc.valid & ~np.all((x_pred >= lo) & (x_pred <= hi), axis=1)
        x_pred[wild] = np.nan  # the centre itself ran away (e.g. ignition): no prediction
        return Verdict(margin >= self.tolerance, x_pred, margin, w)

    def describe(self) -> dict[str, Any]:
        c = self.config
        return {
            "kind": "worst_case_sound",
            "backend": self.backend,
            **({"generated": self._gen.describe()} if self._gen is not None else {}),
            "widen": self.widen,
            "tolerance": self.tolerance,
            "model": self.model.to_dict(),
            "enclosure": {
                "substeps": c.substeps,
                "pad_factor": c.pad_factor,
                "pad_abs": c.pad_abs,
                "region_margin": c.region_margin,
                "enclosure_tries": c.enclosure_tries,
                "jacobian_inflation": c.jacobian_inflation,
            },
            "W": self.spec.W.to_dict(),
            "region": self.region.to_dict(),
        }
