"""Safety checks: does input ``u`` at state ``x`` keep the next state in the safe set ``R``?

This is the "Model" block of the Safety Supervisor (paper Fig. 1, Sec. 3.2): a *pure*, batch-first
function of ``(x, u)`` that predicts the next state with a **model** — never with the plant
instance the loop drives — and tests the prediction against ``R``. Algorithm 2
(:mod:`controllers.supervisor`) only sees the :class:`SafetyCheck` protocol, so the robust checks
(worst case over a disturbance box, paper Sec. 4.2) slot in beside :class:`NominalCheck`.

Conventions shared by every check:

* ``x`` is ``(n, n_x)``, ``u`` is ``(n, n_u)`` (physical units); a single ``(n_x,)`` / ``(n_u,)``
  pair is a batch of one. NaN, inf or a wrong shape is a :class:`~plantsim.spec.SpecError`.
* The **margin** of a point ``z`` to ``R = {A z <= b}`` is ``min_i (b_i - A_i z) / ‖A_i D‖`` with
  ``D = diag(width of X)``: the signed distance to the nearest facet in state coordinates scaled
  to the ranges of ``X`` (so mol/L and K compare), positive inside, negative outside.
* A check says **safe** iff the margin of its prediction (the worst one, for robust checks) is
  at least its ``tolerance``. The tolerance is what makes "``x̂' ∈ R`` ⇒ ``x' ∈ R``" hold on the
  plant although model and plant are different objects (paper Sec. 3.2 assumes they agree):

  - :class:`FMUModel` (a second instance of the plant's own FMU) reproduces the plant bit for bit
    for the same ``(x, u, w)`` — the FMU's integrator starts every step the same way whatever the
    history (tested) — so its tolerance only guards round-off: ``1e-9``;
  - :class:`CasadiPredictor` (CVODES) agrees with the FMU to about ``1e-6`` of each state's range
    over ``X × U × W`` (tested against a Radau reference in ``tests/plantsim``), so its tolerance
    is ten times that: ``1e-5``.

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

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.plant import Plant
from plantsim.sets import Polytope
from plantsim.spec import PlantSpec, SpecError

__all__ = [
    "CasadiPredictor",
    "FMUModel",
    "NominalCheck",
    "OneStepModel",
    "SafetyCheck",
    "Verdict",
    "as_batch",
    "scaled_margin",
]


@dataclass(frozen=True)
class Verdict:
    """What a safety check says about ``n`` proposed ``(x, u)`` pairs.

    Attributes:
        safe: per pair, whether the input is accepted, shape ``(n,)``.
        x_pred: the predicted next state ``x̂'`` (robust checks: at the worst disturbance),
            shape ``(n, n_x)``.
        margin: scaled signed distance of ``x_pred`` to the boundary of ``R`` (see module
            docstring; robust checks: the worst case), shape ``(n,)``. Safe iff
            ``margin >= tolerance``.
        w_worst: the disturbance behind ``x_pred``, shape ``(n, n_w)``; zeros for nominal checks.
    """

    safe: NDArray[np.bool_]
    x_pred: NDArray[np.float64]
    margin: NDArray[np.float64]
    w_worst: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.safe)


@runtime_checkable
class SafetyCheck(Protocol):
    """``check(x, u) -> Verdict``: pure and batch-first; never steps the plant instance."""

    spec: PlantSpec
    region: Polytope
    """The set ``R`` the check keeps the next state in."""
    tolerance: float
    """Required margin (scaled units, see module docstring)."""

    def check(self, x: ArrayLike, u: ArrayLike) -> Verdict:
        """The verdict on every row of ``(x, u)``."""
        ...

    def describe(self) -> dict[str, Any]:
        """A JSON-ready identity (kind, tolerance, model) written beside results."""
        ...


@runtime_checkable
class OneStepModel(Protocol):
    """A model of the plant's one-step map ``x' = f(x, u, w)`` over one sampling period."""

    spec: PlantSpec
    tolerance: float
    """Bound on the scaled disagreement with the plant (see module docstring)."""

    def predict(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64] | None = None
    ) -> NDArray[np.float64]:
        """Next states ``(n, n_x)`` for rows of ``x`` ``(n, n_x)``, ``u`` ``(n, n_u)``, ``w``."""
        ...

    def describe(self) -> dict[str, Any]:
        """A JSON-ready identity of the model."""
        ...


_F64 = np.dtype(np.float64)
_ND = np.ndarray
_new_object = object.__new__


def _verdict(
    safe: NDArray[np.bool_],
    x_pred: NDArray[np.float64],
    margin: NDArray[np.float64],
    w_worst: NDArray[np.float64],
) -> Verdict:
    """``Verdict(...)`` without the frozen dataclass's per-field ``object.__setattr__`` (a µs of
    the supervisor's safe step): the same fields, the same immutable object."""
    v = _new_object(Verdict)
    v.__dict__.update(safe=safe, x_pred=x_pred, margin=margin, w_worst=w_worst)
    return v


def as_batch(
    spec: PlantSpec, x: ArrayLike, u: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``(x, u)`` as float64 batches ``(n, n_x)``, ``(n, n_u)``; a clear error for bad input.

    Views where the input already is float64 (``x[None]`` for one state), as ``np.asarray``.
    """
    # one float64 pair (the supervisor's step): the same views as below without the general
    # path's calls; a sum of finite numbers is finite unless it overflows, and then (as for any
    # NaN or inf) the exact test below decides
    if (
        type(x) is _ND
        and type(u) is _ND
        and x.dtype is _F64
        and u.dtype is _F64
        and x.shape == (len(spec.state_names),)
        and u.shape == (len(spec.input_names),)
        and math.isfinite(sum(x.tolist()) + sum(u.tolist()))
    ):
        return x[None], u[None]
    xa = np.asarray(x, dtype=np.float64)
    ua = np.asarray(u, dtype=np.float64)
    if xa.ndim == 1:
        xa = xa[None]
    if ua.ndim == 1:
        ua = ua[None]
    if xa.ndim != 2 or xa.shape[1] != spec.n_x:
        raise SpecError(
            f"states must have shape ({spec.n_x},) or (n, {spec.n_x}) "
            f"{spec.state_names}, got {np.shape(x)}"
        )
    if ua.ndim != 2 or ua.shape[1] != spec.n_u or len(ua) != len(xa):
        raise SpecError(
            f"inputs must have shape ({len(xa)}, {spec.n_u}) {spec.input_names} to match "
            f"{len(xa)} states, got {np.shape(u)}"
        )
    if not (np.all(np.isfinite(xa)) and np.all(np.isfinite(ua))):
        raise SpecError(
            f"states and inputs must be finite, got x = {xa.tolist()}, u = {ua.tolist()}"
        )
    return xa, ua


_minimum_reduce = np.minimum.reduce


class _ScaledFacets:
    """``R``'s facets in the scaled coordinates of the module docstring, precomputed."""

    def __init__(self, region: Polytope, spec: PlantSpec) -> None:
        if region.dim != spec.n_x:
            raise SpecError(
                f"the safe set has dimension {region.dim}, plant {spec.name!r} "
                f"has {spec.n_x} states"
            )
        scale = 1.0 / np.linalg.norm(region.A * spec.X.width, axis=1)
        self.A = region.A * scale[:, None]
        self.b = region.b * scale
        self._AT = self.A.T  # the view ``A.T`` makes (same strides, same products)

    def margin(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        # ``np.min(..., axis=-1)`` is this reduction behind a Python wrapper
        return _minimum_reduce(self.b - z @ self._AT, axis=-1)


def scaled_margin(region: Polytope, spec: PlantSpec, z: ArrayLike) -> NDArray[np.float64]:
    """Scaled signed distance of points ``z`` ``(n, n_x)`` to the boundary of ``region``.

    Example:
        >>> from plantsim.cstr import CSTR_SPEC
        >>> R = Polytope.from_box(CSTR_SPEC.X)
        >>> scaled_margin(R, CSTR_SPEC, [[0.5, 350.0], [0.5, 356.0]]).round(3).tolist()
        [0.5, -0.1]
    """
    return _ScaledFacets(region, spec).margin(np.atleast_2d(np.asarray(z, dtype=np.float64)))


class FMUModel:
    """A second FMU instance used as the model: ``predict`` resets it to each ``x`` and steps it.

    Args:
        model_plant: an FMU plant instance *reserved for prediction* — never the instance the
            closed loop drives (the supervisor must not move the real plant).

    Same FMU and parameters as the plant ⇒ the same bits for the same ``(x, u, w)``; the cost is
    one reset and one step per row (a few µs), about 100× cheaper than a CVODES step.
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
            # reset to x (the FMU's steps do not depend on the history; tested) at half the cost.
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
