"""Linearizations in the disturbance, ``x̂'(w) ≈ f(x, u, 0) + S w``, and which one a plant takes.

The closed-form check and the MILP (paper Sec. 4.2) decide on the next state affine in ``w``
with ``S = ∂f/∂w`` at ``(x, u, 0)`` (an :class:`AffinePrediction`); a :class:`Linearizer` gives it:

* :class:`ModelLinearizer` — ``f(x, u, 0)`` and ``S`` both from the CSTR's model in C
  (:mod:`controllers._robust_fast`), no FMU call: the studies' default for the CSTR.
* :class:`HybridLinearizer` — ``f(x, u, 0)`` from one reset and one step of a **second** FMU
  instance (never the loop's plant; the plant's own value bit for bit) and ``S`` from the CSTR's
  variational equation integrated in C.
* :class:`FMULinearizer` — ``f(x, u, 0)`` and central differences of a second FMU instance: one
  reset and five steps per row through FMU snapshots; any plant.
* :class:`CasadiLinearizer` — the CasADi model's one-step map and its variational-equation
  Jacobian ``Ed`` (CVODES); any plant.

:func:`resolve_linearizer` turns a name of :data:`LINEARIZERS` (``"auto"`` included) into the
concrete choice for a plant, :func:`make_linearizer` builds it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from controllers.plant_models import controller_model, cstr_parameters, is_cstr, model_plant
from controllers.safety._cstr_native import _c_model, _is_c_cstr, _robust_fast, c_built
from controllers.safety.nominal import CasadiPredictor, FMUModel
from plantsim.cstr import CSTRParameters
from plantsim.errors import ConfigError, WorstCaseError
from plantsim.invariance import CISConfig
from plantsim.plant import Plant
from plantsim.spec import PlantSpec, SpecError

if TYPE_CHECKING:
    from plantsim.plant_config import ResolvedPlant

__all__ = [
    "LINEARIZERS",
    "AffinePrediction",
    "CasadiLinearizer",
    "FMULinearizer",
    "HybridLinearizer",
    "Linearizer",
    "ModelLinearizer",
    "make_linearizer",
    "resolve_linearizer",
]

LINEARIZERS = ("auto", "model", "fmu", "hybrid", "casadi")
"""The closed form's and the MILP's linearizations (:func:`resolve_linearizer`)."""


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

    Per row: reset to ``x``, snapshot, one step at ``w = 0`` and, per disturbance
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
    difference quotients, so none of their step-size noise, and no further FMU steps and
    snapshots. The FMU and the model are the same ODE (the FMU is tested against a
    Radau reference to 1e-6 of each state's range); at the default 10 substeps the scaled error
    of ``S w̄`` against the CasADi variational equation (CVODES at 1e-13) was <= 3e-10 on 1,000
    random ``(x, u)`` in the RCIS, against 5.2e-9 for :class:`FMULinearizer`'s central
    differences (``tests/controllers/safety/test_worst_case.py`` checks 2e-9).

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
    by ``tests/controllers/safety/test_worst_case.py`` on random ``(x, u)`` in the RCIS (it must
    stay below 1e-8 in scaled units, a thousandth of the closed form's ``tolerance``), and the
    closed form's cost with it by ``benchmarks/bench_robust.py``.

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


def resolve_linearizer(linearizer: str, plant: ResolvedPlant) -> str:
    """``"auto"`` made concrete: the CSTR's C model (``"model"``) for the CSTR on its own FMU,
    the FMU's step with the C sensitivity (``"hybrid"``) for the CSTR on a given FMU or binding
    (the prediction is then that FMU's), else the FMU's central differences (``"fmu"``); other
    names are returned as given (validated).

    Raises:
        ConfigError: an unknown name, or ``"model"``/``"hybrid"`` for a plant other than the
            CSTR or without the built C extension.
    """
    if linearizer not in LINEARIZERS:
        raise ConfigError(
            f"unknown linearizer {linearizer!r}; choose one of: {', '.join(LINEARIZERS)}"
        )
    c_ok = is_cstr(plant) and c_built()
    if linearizer == "auto":
        if not c_ok:
            return "fmu"
        own_fmu = not (plant.config.fmu or plant.config.binding)
        return "model" if own_fmu else "hybrid"  # a user's CSTR FMU: its own step as x_nom
    if linearizer in ("model", "hybrid") and not c_ok:
        why = (
            "the C extension controllers._robust_fast is not built"
            if is_cstr(plant)
            else f"plant {plant.name!r} has none"
        )
        raise ConfigError(
            f"the {linearizer} linearizer is the paper CSTR's fast path (its C model): {why}; "
            "use 'fmu' or 'casadi'"
        )
    return linearizer


def make_linearizer(linearizer: str, plant: ResolvedPlant) -> Linearizer:
    """The linearizer ``linearizer`` (:data:`LINEARIZERS`, :func:`resolve_linearizer`) for
    ``plant``, on its own model instances (never the loop's plant): ``"model"`` (state and
    sensitivity from the CSTR's C model, no FMU call), ``"fmu"`` (central differences of the FMU;
    any plant), ``"hybrid"`` (FMU step + the C sensitivity: the CSTR only) or ``"casadi"`` (the
    CasADi model's variational equation; any plant).

    Raises:
        ConfigError: see :func:`resolve_linearizer`.
    """
    linearizer = resolve_linearizer(linearizer, plant)
    if linearizer == "model":
        return ModelLinearizer(plant.spec, cstr_parameters(plant))
    if linearizer == "hybrid":
        return HybridLinearizer(model_plant(plant), cstr_parameters(plant))
    if linearizer == "casadi":
        return CasadiLinearizer(controller_model(plant))
    return FMULinearizer(model_plant(plant))
