"""The paper's linearized worst case (eq. ``opt_max``) in closed form: :class:`ClosedFormCheck`.

The worst disturbance decides: with ``x̂'(w) ≈ f(x, u, 0) + S w`` (a linearization,
:mod:`controllers.safety.linearizers`) the objective

    J* = max_{w ∈ W} max_i (A_i x̂'(w) - b_i)

is a maximum of affine functions of ``w`` over a box, so its optimum has a closed form: per facet,
the sign vector of ``A_i S`` picks the vertex; ``J* = max_i (A_i f(x, u, 0) - b_i + |A_i S| w̄)``
for ``W = {|w| <= w̄}``, and ``u`` is safe iff ``-J*`` (the margin, in the scaled units of
:mod:`controllers.safety.base`) is at least the tolerance. For the CSTR's shapes the closed form
runs in C (:mod:`controllers._robust_fast`), fused with the C model's or the FMU's prediction for
one row.

Registered as ``"closed-form"`` with the option ``linearizer`` (:data:`~controllers.safety.
linearizers.LINEARIZERS`); its timing rows: the default linearization, and for the CSTR the
hybrid one and FMU central differences, for another plant the CasADi variational equation.

Example:
    >>> from plantsim.cstr import CSTR_SPEC
    >>> from plantsim.fmu_plant import cstr_plant
    >>> from controllers.safety import FMULinearizer
    >>> check = ClosedFormCheck(FMULinearizer(cstr_plant()), Polytope.from_box(CSTR_SPEC.X))
    >>> v = check.check([0.5, 350.0], [300.0])
    >>> bool(v.safe[0]), v.w_worst.shape
    (True, (1, 2))
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from controllers.safety._cstr_native import _c_model, _robust_fast
from controllers.safety.base import Verdict, _check_tolerance, _rows, _ScaledFacets
from controllers.safety.linearizers import (
    AffinePrediction,
    HybridLinearizer,
    Linearizer,
    ModelLinearizer,
    make_linearizer,
)
from controllers.safety.registry import TimingVariant, register_check
from plantsim import native
from plantsim.cstr import CSTRParameters
from plantsim.invariance import CISConfig
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec

if TYPE_CHECKING:
    from plantsim.plant_config import ResolvedPlant

__all__ = ["ClosedFormCheck", "affine_worst_case"]


class _AffineWorstCase:
    """The closed form of :func:`affine_worst_case` with its arrays prepared once."""

    def __init__(self, facets: _ScaledFacets, W: Box) -> None:
        self.A, self.b = facets.A, facets.b
        self.w_c, self.w_r = W.center, W.width / 2.0

    def __call__(
        self, pred: AffinePrediction, extra: NDArray[np.float64] | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64]]:
        A, w_c, w_r = self.A, self.w_c, self.w_r
        if len(pred) == 1 and extra is None:  # the supervisor's common case: one row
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
    MILP (:class:`~controllers.safety.milp.MILPCheck`) on the same linearization. **Not sound**:
    the linearization remainder is ignored (see :class:`~controllers.safety.sound.SoundCheck`).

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


def _closed_form(
    plant: ResolvedPlant, region: Polytope, linearizer: str = "auto"
) -> ClosedFormCheck:
    """The closed form on ``plant``'s linearization ``linearizer`` (``"auto"``: see
    :func:`~controllers.safety.linearizers.resolve_linearizer`)."""
    return ClosedFormCheck(make_linearizer(linearizer, plant), region)


register_check(
    "closed-form",
    _closed_form,
    options=("linearizer",),
    timing=(
        TimingVariant("closed-form"),
        TimingVariant("closed-form-hybrid", {"linearizer": "hybrid"}, cstr=True),
        TimingVariant("closed-form-casadi", {"linearizer": "casadi"}, cstr=False),
        TimingVariant("closed-form-fmu", {"linearizer": "fmu"}, cstr=True),
    ),
)
