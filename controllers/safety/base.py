"""The seam every safety check follows: ``check(x, u) -> Verdict``, and the input checks it shares.

A safety check is the "Model" block of the Safety Supervisor (paper Fig. 1, Sec. 3.2): a *pure*,
batch-first function of ``(x, u)`` that predicts the next state with a **model** — never with the
plant instance the loop drives — and tests the prediction against ``R``. Algorithm 2
(:mod:`controllers.supervisor`) only sees the :class:`SafetyCheck` protocol, so the robust checks
(worst case over a disturbance box, paper Sec. 4.2) slot in beside the nominal one.

Conventions shared by every check:

* ``x`` is ``(n, n_x)``, ``u`` is ``(n, n_u)`` (physical units); a single ``(n_x,)`` / ``(n_u,)``
  pair is a batch of one. NaN, inf or a wrong shape is a :class:`~plantsim.spec.SpecError`.
* The **margin** of a point ``z`` to ``R = {A z <= b}`` is ``min_i (b_i - A_i z) / ‖A_i D‖`` with
  ``D = diag(width of X)``: the signed distance to the nearest facet in state coordinates scaled
  to the ranges of ``X`` (so mol/L and K compare), positive inside, negative outside.
* A check says **safe** iff the margin of its prediction (the worst one, for robust checks) is
  at least its ``tolerance``. The tolerance is what makes "``x̂' ∈ R`` ⇒ ``x' ∈ R``" hold on the
  plant although model and plant are different objects (paper Sec. 3.2 assumes they agree);
  each model states its own (:mod:`controllers.safety.nominal`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec, SpecError

__all__ = [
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
    """``Verdict(...)`` without the frozen dataclass's per-field ``object.__setattr__`` (on the
    supervisor's safe step): the same fields, the same immutable object."""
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

    The same checks (finite state, input in ``U``) on Python floats; anything else (batches,
    lists, a failing check) goes through :func:`_check_inputs`, which validates and reports.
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


_U_LISTS: dict[int, tuple[Box, list[float], list[float]]] = {}
"""``U``'s bounds as Python lists per box (kept alive beside its id), for :func:`_rows`."""
