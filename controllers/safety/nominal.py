"""The nominal check (paper Sec. 3.2) and its one-step models: ``x̂' = model(x, u, w = 0) ∈ R``.

The models and their tolerances (see :mod:`controllers.safety.base` for the margin):

- :class:`FMUModel` (a second instance of the plant's own FMU) reproduces the plant bit for bit
  for the same ``(x, u, w)`` — the FMU's integrator starts every step the same way whatever the
  history (tested) — so its tolerance only guards round-off: ``1e-9``;
- :class:`CasadiPredictor` (CVODES) agrees with the FMU to about ``1e-6`` of each state's range
  over ``X × U × W`` (tested against a Radau reference in ``tests/plantsim``), so its tolerance
  is ten times that: ``1e-5``.

Registered as ``"nominal"`` (:mod:`controllers.safety.registry`): a second FMU instance of the
plant as the model.

Example:
    >>> from plantsim.cstr import CSTR_SPEC
    >>> from plantsim.fmu_plant import cstr_plant
    >>> from plantsim.sets import Polytope
    >>> check = NominalCheck(FMUModel(cstr_plant()), Polytope.from_box(CSTR_SPEC.X))
    >>> v = check.check([0.5, 350.0], [300.0])
    >>> bool(v.safe[0]), v.x_pred.shape
    (True, (1, 2))
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.plant_models import model_plant
from controllers.safety.base import OneStepModel, Verdict, _ScaledFacets, _verdict, as_batch
from controllers.safety.registry import register_check
from plantsim.plant import Plant
from plantsim.sets import Polytope
from plantsim.spec import SpecError

if TYPE_CHECKING:
    from plantsim.plant_config import ResolvedPlant

__all__ = ["CasadiPredictor", "FMUModel", "NominalCheck"]


class FMUModel:
    """A second FMU instance used as the model: ``predict`` resets it to each ``x`` and steps it.

    Args:
        model_plant: an FMU plant instance *reserved for prediction* — never the instance the
            closed loop drives (the supervisor must not move the real plant).

    Same FMU and parameters as the plant ⇒ the same bits for the same ``(x, u, w)``; the cost is
    one reset and one step per row, far cheaper than a CVODES step.
    """

    tolerance = 1e-9

    def __init__(self, model_plant: Plant) -> None:
        self.plant = model_plant
        # a prediction from any state asked about (one outside X included) is not a plant run
        model_plant.allow_outside = True  # type: ignore[attr-defined]
        self.spec = model_plant.spec
        self._at: bytes | None = None  # the state the instance is in, if known exactly

    def predict(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        out = np.empty_like(x)
        p = self.plant
        if len(x) == 1:  # the supervisor's step: the loop below for one row, fewer calls
            key = x.tobytes()  # C-order bytes: those of the contiguous row below
            if key != self._at:
                self._at = None
                p.reset(np.ascontiguousarray(x[0]))
            self._at = None
            out[0] = p.step(u[0], None if w is None else w[0])
            self._at = out.tobytes()
            return out
        for i in range(len(x)):
            xi = np.ascontiguousarray(x[i])
            # Online, the next x is usually the bits this instance already holds (the plant
            # applied the input last predicted): stepping on is then the same computation as a
            # reset to x (the FMU's steps do not depend on the history; tested), without the reset.
            if self._at is None or xi.tobytes() != self._at:
                self._at = None
                p.reset(xi)
            self._at = None
            out[i] = p.step(u[i], None if w is None else w[i])
            self._at = out[i].tobytes()
        return out

    def describe(self) -> dict[str, Any]:
        path = getattr(self.plant, "path", None)
        return {"kind": "fmu", "fmu": str(path) if path else None, "tolerance": self.tolerance}


class CasadiPredictor:
    """The CasADi model's one-step map (CVODES) as a :class:`OneStepModel`."""

    tolerance = 1e-5

    def __init__(self, model: Any) -> None:
        self.model = model
        self.spec = model.spec

    def predict(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        return np.asarray(self.model.step_batch(x, u, w), dtype=np.float64)

    def describe(self) -> dict[str, Any]:
        return {"kind": "casadi", "model": repr(self.model), "tolerance": self.tolerance}


class NominalCheck:
    """The deterministic check of paper Sec. 3.2: ``x̂' = model(x, u, w = 0) ∈ R``.

    Args:
        model: the one-step model (an :class:`FMUModel` or :class:`CasadiPredictor`).
        region: the safe set ``R`` (the CIS polytope).
        tolerance: required scaled margin; the model's own ``tolerance`` if None.
    """

    def __init__(self, model: OneStepModel, region: Polytope, tolerance: float | None = None):
        self.model = model
        self.spec = model.spec
        self.region = region
        self.tolerance = float(model.tolerance if tolerance is None else tolerance)
        if not (np.isfinite(self.tolerance) and self.tolerance >= 0.0):
            raise SpecError(f"tolerance must be finite and >= 0, got {tolerance!r}")
        self._facets = _ScaledFacets(region, self.spec)
        self._zeros_w = np.zeros((1, self.spec.n_w))

    def check(self, x: ArrayLike, u: ArrayLike) -> Verdict:
        xa, ua = as_batch(self.spec, x, u)
        x_pred = self.model.predict(xa, ua, None)
        margin = self._facets.margin(x_pred)
        w = self._zeros_w if len(xa) == 1 else np.zeros((len(xa), self.spec.n_w))
        return _verdict(margin >= self.tolerance, x_pred, margin, w)

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "nominal",
            "tolerance": self.tolerance,
            "model": self.model.describe(),
            "region": self.region.to_dict(),
        }


def _nominal(plant: ResolvedPlant, region: Polytope) -> NominalCheck:
    """The nominal check on a second FMU instance of ``plant``."""
    return NominalCheck(FMUModel(model_plant(plant)), region)


register_check("nominal", _nominal)
