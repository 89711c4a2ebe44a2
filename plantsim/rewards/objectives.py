"""The ``r1`` objective classes: each control objective's numpy and CasADi forms.

Every objective is a frozen dataclass implementing :class:`plantsim.transitions.StageReward`
(batch-first, physical units) that scores the state a step produces, ``x'``, with the input
that produced it; ``symbolic`` gives the same ``r1`` on CasADi column vectors. The package
docstring of :mod:`plantsim.rewards` describes the objectives and their conventions.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import ObjectiveError
from plantsim.sets import Polytope

__all__ = [
    "CSTREconomic",
    "Economic",
    "EconomicFunction",
    "EconomicZone",
    "PolytopeZone",
    "Regular",
    "SetPoint",
    "Zone",
    "paper_zone_penalty",
]

Array = NDArray[np.float64]


# --------------------------------------------------------------------------------------------
# helpers


def _floats(
    name: str, v: Any, n: int | None = None, *, open_value: float | None = None
) -> tuple[float, ...]:
    """``v`` as a tuple of finite floats; with ``open_value``, ``None`` and that infinity are
    accepted too (an unbounded side of a zone) and ``None`` becomes ``open_value``."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        v = (v,)
    try:
        vals = list(v)
    except TypeError:
        raise ObjectiveError(f"{name} must be a list of numbers, got {v!r}") from None
    out = []
    for i, e in enumerate(vals):
        if e is None and open_value is not None:
            out.append(open_value)
            continue
        if isinstance(e, bool) or not isinstance(e, (int, float, np.floating, np.integer)):
            raise ObjectiveError(f"{name}[{i}] must be a number, got {e!r}")
        f = float(e)
        if not (math.isfinite(f) or (open_value is not None and f == open_value)):
            raise ObjectiveError(f"{name}[{i}] must be finite, got {e!r}")
        out.append(f)
    if n is not None and len(out) != n:
        raise ObjectiveError(f"{name} needs {n} entries (one per state), got {len(out)}: {v!r}")
    if not out:
        raise ObjectiveError(f"{name} must not be empty")
    return tuple(out)


def _check_norm(owner: str, p: float, q: float, weight: float) -> None:
    if not (p >= 1.0):  # also rejects NaN
        raise ObjectiveError(f"{owner}.p = {p} is not a norm; choose p >= 1 (or inf)")
    if not (math.isfinite(q) and q > 0.0):
        raise ObjectiveError(f"{owner}.q = {q} must be a positive finite exponent")
    if not (math.isfinite(weight) and weight >= 0.0):
        raise ObjectiveError(f"{owner}.weight = {weight} must be finite and >= 0")


def _check_scale(owner: str, scale: tuple[float, ...]) -> None:
    bad = [s for s in scale if not (math.isfinite(s) and s > 0.0)]
    if bad:
        raise ObjectiveError(f"{owner}.scale must be positive and finite, got {scale}")


def _norm_q(d: Array, p: float, q: float) -> Array:
    """``‖d‖_p^q`` per row of ``d`` ``(n, k)``."""
    a = np.abs(d)
    if math.isinf(p):
        return np.max(a, axis=1) ** q
    if p == q:
        return np.sum(a**p, axis=1)
    return np.sum(a**p, axis=1) ** (q / p)


def _norm_q_sym(d: list[Any], p: float, q: float) -> Any:
    """``‖d‖_p^q`` of CasADi scalars ``d``; ``p == q`` avoids the root (smooth for ``p = 2``)."""
    if not d:
        return 0.0
    if p == q == 2.0:
        return sum(e**2 for e in d)
    a = [ca.fabs(e) for e in d]
    if math.isinf(p):
        m = a[0]
        for e in a[1:]:
            m = ca.fmax(m, e)
        return m**q
    if p == q:
        return sum(e**p for e in a)
    return sum(e**p for e in a) ** (q / p)


def _batch(what: str, a: ArrayLike, n_cols: int) -> Array:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != n_cols:
        raise ObjectiveError(f"{what} must have shape (n, {n_cols}), got {arr.shape}")
    return arr


# --------------------------------------------------------------------------------------------
# the objectives


@dataclass(frozen=True)
class Regular:
    """The paper's constant ``r1`` (eq. 28): keep the state in ``R``, nothing else.

    Attributes:
        value: reward per step inside the reward set (score units per step).
    """

    value: float = 10_000.0

    name = "regular"
    vertex_minimum = True
    """True: ``min r1`` over a polytope is attained at a vertex (the check is exact)."""

    def __post_init__(self) -> None:
        if not math.isfinite(self.value):
            raise ObjectiveError(f"Regular.value must be finite, got {self.value}")

    def __call__(self, x: Array, u: Array, x_next: Array) -> Array:
        return np.full(len(x_next), self.value)

    def symbolic(self, x: Any, u: Any, x_next: Any) -> Any:
        """``r1`` on CasADi column vectors (a constant)."""
        return ca.SX(self.value) if isinstance(x_next, ca.SX) else ca.MX(self.value)

    def to_dict(self) -> dict[str, Any]:
        """``{"name", "params"}``: rebuilds the objective through :func:`make_objective`."""
        return {"name": self.name, "params": {"value": self.value}}


@dataclass(frozen=True)
class SetPoint:
    """Set-point tracking (paper Sec. 3.3): ``r1 = -weight ‖(x' - x_s) / scale‖_p^q``.

    Attributes:
        x_s: the set point, in the states' units (CSTR: ``[c_A (mol/L), T (K)]``).
        scale: per-state scale (state units); distances are in units of it. The factory's default
            is the width of X, so ``d`` is a fraction of each state's range (see module docstring).
        p: the norm, ``p >= 1`` or ``inf``.
        q: the exponent, ``q > 0``.
        weight: score units per unit of ``‖d‖_p^q`` (``>= 0``); 1 is the paper's formula.
    """

    x_s: tuple[float, ...]
    scale: tuple[float, ...]
    p: float = 2.0
    q: float = 2.0
    weight: float = 1.0

    name = "set-point"
    vertex_minimum = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_s", _floats("SetPoint.x_s", self.x_s))
        object.__setattr__(self, "scale", _floats("SetPoint.scale", self.scale, len(self.x_s)))
        _check_scale("SetPoint", self.scale)
        _check_norm("SetPoint", self.p, self.q, self.weight)

    def __call__(self, x: Array, u: Array, x_next: Array) -> Array:
        xn = _batch("x_next", x_next, len(self.x_s))
        d = (xn - np.asarray(self.x_s)) / np.asarray(self.scale)
        return -self.weight * _norm_q(d, self.p, self.q)

    def symbolic(self, x: Any, u: Any, x_next: Any) -> Any:
        """``r1`` on CasADi column vectors."""
        d = [(x_next[i] - self.x_s[i]) / self.scale[i] for i in range(len(self.x_s))]
        return -self.weight * _norm_q_sym(d, self.p, self.q)

    def to_dict(self) -> dict[str, Any]:
        """``{"name", "params"}``: rebuilds the objective through :func:`make_objective`."""
        params = {"x_s": list(self.x_s), "scale": list(self.scale), "p": self.p, "q": self.q}
        return {"name": self.name, "params": {**params, "weight": self.weight}}


@dataclass(frozen=True)
class CSTREconomic:
    """The paper's economic performance of the CSTR: ``l_e = weight (c_ref - c_A) V`` (Sec. 6.4).

    With the defaults this is ``100 (1 - c_A) V``, ``V = 100 L``: 100 score units per mol of the
    reactant A converted in the reactor volume (``c_ref = 1 mol/L`` is the nominal feed
    concentration). Linear in ``c_A``, independent of ``T`` and of the input.

    Attributes:
        weight: score units per mol.
        volume: reactor volume ``V`` (L).
        c_ref: reference concentration (mol/L).
        index: position of ``c_A`` in the state vector.
    """

    weight: float = 100.0
    volume: float = 100.0
    c_ref: float = 1.0
    index: int = 0

    def __post_init__(self) -> None:
        for k in ("weight", "volume", "c_ref"):
            v = getattr(self, k)
            if not math.isfinite(v):
                raise ObjectiveError(f"CSTREconomic.{k} must be finite, got {v}")
        if self.volume <= 0.0:
            raise ObjectiveError(f"CSTREconomic.volume must be > 0 (L), got {self.volume}")
        if self.index < 0:
            raise ObjectiveError(f"CSTREconomic.index must be >= 0, got {self.index}")

    def __call__(self, x: Array, u: Array) -> Array:
        """``l_e`` per row of states ``x`` ``(n, n_x)`` (inputs unused)."""
        return self.weight * (self.c_ref - np.asarray(x)[:, self.index]) * self.volume

    def symbolic(self, x: Any, u: Any) -> Any:
        """``l_e`` of a CasADi column state."""
        return self.weight * (self.c_ref - x[self.index]) * self.volume


EconomicFunction = Callable[[Array, Array], Array]
"""``l_e(x, u) -> (n,)`` on batches ``x (n, n_x)``, ``u (n, n_u)``; higher is better (score units
per step). For the MPC it needs a ``symbolic(x, u)`` method or must work on CasADi rows."""


def _symbolic_le(l_e: Any, x: Any, u: Any) -> Any:
    """``l_e`` on CasADi column vectors: its ``symbolic`` method, else the batched call on rows."""
    sym = getattr(l_e, "symbolic", None)
    if callable(sym):
        return sym(x, u)
    try:
        out = l_e(x.T, u.T)
    except Exception as e:  # any failure means the callable is numpy-only
        raise ObjectiveError(
            f"the economic function {l_e!r} does not work on CasADi symbols ({e}); give it a "
            "symbolic(x, u) method returning the same value for column vectors"
        ) from e
    if not isinstance(out, (ca.SX, ca.MX, ca.DM)) or out.numel() != 1:
        raise ObjectiveError(
            f"the economic function {l_e!r} returned {out!r} on CasADi symbols, not a scalar; "
            "give it a symbolic(x, u) method"
        )
    return out


@dataclass(frozen=True)
class Economic:
    """Economic maximisation (paper Sec. 3.3, eq. reward_eco_stoc): ``r1 = l_e(x', u)``.

    Attributes:
        l_e: any callable ``(x (n, n_x), u (n, n_u)) -> (n,)`` (score units per step, higher is
            better); the paper's ``100 (1 - c_A) V`` (:class:`CSTREconomic`) by default.
    """

    l_e: EconomicFunction = field(default_factory=CSTREconomic)

    name = "economic"

    def __post_init__(self) -> None:
        if not callable(self.l_e):
            raise ObjectiveError(f"Economic.l_e must be callable, got {self.l_e!r}")

    @property
    def vertex_minimum(self) -> bool:
        """Exact vertex minimum for the paper's linear ``l_e`` and for an ``l_e`` that says so
        (a plant's :class:`~plantsim.plants.base.EconomicCost` with ``vertex_minimum``); any
        other is sampled."""
        return _le_vertex_minimum(self.l_e)

    def __call__(self, x: Array, u: Array, x_next: Array) -> Array:
        out = np.asarray(self.l_e(x_next, u), dtype=np.float64)
        if out.shape != (len(x_next),):
            raise ObjectiveError(
                f"l_e {self.l_e!r} returned shape {out.shape} for {len(x_next)} states; "
                f"it must return ({len(x_next)},)"
            )
        return out

    def symbolic(self, x: Any, u: Any, x_next: Any) -> Any:
        """``r1`` on CasADi column vectors."""
        return _symbolic_le(self.l_e, x_next, u)

    def to_dict(self) -> dict[str, Any]:
        """``{"name", "params"}``; a custom ``l_e`` is written as its ``repr`` (not rebuildable)."""
        return {"name": self.name, "params": _le_params(self.l_e)}


def _le_vertex_minimum(l_e: Any) -> bool:
    return isinstance(l_e, CSTREconomic) or bool(getattr(l_e, "vertex_minimum", False))


def _le_params(l_e: Any) -> dict[str, Any]:
    if isinstance(l_e, CSTREconomic):
        return {"weight": l_e.weight, "volume": l_e.volume, "c_ref": l_e.c_ref}
    return {"l_e": repr(l_e)}


@dataclass(frozen=True)
class Zone:
    """Zone tracking on a box (paper Sec. 3.3): ``r1 = -w min_{x_z ∈ X_z} ‖(x' - x_z) / s‖_p^q``.

    ``X_z = {low <= x <= high}``; a bound of ``±inf`` leaves that state free. The nearest point of
    a box is the clipped state for every ``p``-norm (the norm is monotone in each coordinate), so
    ``r1`` is exact and cheap: 0 inside the zone, minus the weighted distance outside.

    Attributes:
        low: lower corner of the zone (state units; ``-inf``: unbounded).
        high: upper corner (state units; ``inf``: unbounded).
        scale: per-state scale (state units); see :class:`SetPoint`.
        p: the norm, ``p >= 1`` or ``inf``.
        q: the exponent, ``q > 0``.
        weight: score units per unit of ``‖d‖_p^q`` (``>= 0``).
    """

    low: tuple[float, ...]
    high: tuple[float, ...]
    scale: tuple[float, ...]
    p: float = 2.0
    q: float = 2.0
    weight: float = 1.0

    name = "zone"
    vertex_minimum = True

    def __post_init__(self) -> None:
        lo = _floats("Zone.low", self.low, open_value=-math.inf)
        hi = _floats("Zone.high", self.high, len(lo), open_value=math.inf)
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if a > b:
                raise ObjectiveError(f"Zone bound {i} is empty: low {a} > high {b}")
        object.__setattr__(self, "low", lo)
        object.__setattr__(self, "high", hi)
        object.__setattr__(self, "scale", _floats("Zone.scale", self.scale, len(lo)))
        _check_scale("Zone", self.scale)
        _check_norm("Zone", self.p, self.q, self.weight)

    def distance_q(self, x_next: Array) -> Array:
        """``min_{x_z ∈ X_z} ‖(x' - x_z) / s‖_p^q`` per row of ``x_next`` ``(n, n_x)``."""
        xn = _batch("x_next", x_next, len(self.low))
        d = (xn - np.clip(xn, self.low, self.high)) / np.asarray(self.scale)
        return _norm_q(d, self.p, self.q)

    def __call__(self, x: Array, u: Array, x_next: Array) -> Array:
        return -self.weight * self.distance_q(x_next)

    def symbolic(self, x: Any, u: Any, x_next: Any) -> Any:
        """``r1`` on CasADi column vectors (``fmax`` terms: C¹ for ``q = p = 2``)."""
        d = []
        for i, (a, b) in enumerate(zip(self.low, self.high, strict=True)):
            e = 0.0
            if math.isfinite(a):
                e = e + ca.fmax(a - x_next[i], 0.0)
            if math.isfinite(b):
                e = e + ca.fmax(x_next[i] - b, 0.0)
            if not isinstance(e, float):
                d.append(e / self.scale[i])
        return -self.weight * _norm_q_sym(d, self.p, self.q)

    def to_dict(self) -> dict[str, Any]:
        """``{"name", "params"}``; unbounded sides are written as ``None``."""

        def js(t: tuple[float, ...]) -> list[float | None]:
            return [None if math.isinf(v) else v for v in t]

        params = {"low": js(self.low), "high": js(self.high), "scale": list(self.scale)}
        return {
            "name": self.name,
            "params": {**params, "p": self.p, "q": self.q, "weight": self.weight},
        }


@dataclass(frozen=True, eq=False)
class PolytopeZone:
    """Zone tracking on a 2-D polygon ``X_z = {A x <= b}``, Euclidean (``p = 2``) distance.

    ``r1 = -weight dist(x' / s, X_z / s)^q``: 0 inside, else the distance to the nearest edge, in
    the scaled coordinates ``x / s`` (exact; a few numpy operations per edge). Only 2-D and
    ``p = 2`` (where the projection onto a polygon is the nearest of its edges); it has no
    CasADi form (use a box :class:`Zone` in the MPC).

    Attributes:
        zone: the polygon ``X_z`` (state units), bounded and non-empty.
        scale: per-state scale (state units).
        q: the exponent, ``q > 0``.
        weight: score units per unit of ``dist^q`` (``>= 0``).
    """

    zone: Polytope
    scale: tuple[float, float]
    q: float = 2.0
    weight: float = 1.0

    name = "zone"
    vertex_minimum = True

    def __post_init__(self) -> None:
        if not isinstance(self.zone, Polytope) or self.zone.dim != 2:
            raise ObjectiveError(
                f"PolytopeZone needs a 2-D Polytope (the polygon zone is 2-D only), got "
                f"{self.zone!r}; use a box Zone in other dimensions"
            )
        object.__setattr__(self, "scale", _floats("PolytopeZone.scale", self.scale, 2))
        _check_scale("PolytopeZone", self.scale)
        _check_norm("PolytopeZone", 2.0, self.q, self.weight)
        try:
            V = self.zone.vertices()
        except ValueError as e:
            raise ObjectiveError(f"PolytopeZone: the zone polygon is not bounded: {e}") from e
        if len(V) < 1:
            raise ObjectiveError("PolytopeZone: the zone polygon is empty")
        object.__setattr__(self, "_V", V / np.asarray(self.scale))

    def distance_q(self, x_next: Array) -> Array:
        """``dist(x' / s, X_z / s)^q`` per row of ``x_next`` ``(n, 2)``."""
        xn = _batch("x_next", x_next, 2)
        z = xn / np.asarray(self.scale)
        V: Array = self._V  # type: ignore[attr-defined]
        P0, P1 = V, np.roll(V, -1, axis=0)  # edges (a single vertex: a degenerate edge)
        E = P1 - P0
        L2 = np.maximum(np.sum(E**2, axis=1), 1e-300)
        t = np.clip(np.einsum("nke,ke->nk", z[:, None, :] - P0[None], E) / L2, 0.0, 1.0)
        near = P0[None] + t[..., None] * E[None]
        dist = np.sqrt(np.min(np.sum((z[:, None, :] - near) ** 2, axis=2), axis=1))
        inside = self.zone.contains(xn)
        return np.where(inside, 0.0, dist) ** self.q

    def __call__(self, x: Array, u: Array, x_next: Array) -> Array:
        return -self.weight * self.distance_q(x_next)

    def symbolic(self, x: Any, u: Any, x_next: Any) -> Any:
        """Not available: the polygon distance has no smooth CasADi form here."""
        raise ObjectiveError(
            "PolytopeZone has no CasADi form; use a box Zone (or economic-zone) in the MPC"
        )

    def to_dict(self) -> dict[str, Any]:
        """``{"name", "params"}``: rebuilds the objective through :func:`make_objective`."""
        params = {"polytope": self.zone.to_dict(), "scale": list(self.scale), "q": self.q}
        return {"name": self.name, "params": {**params, "weight": self.weight}}


def paper_zone_penalty() -> Zone:
    """The paper's ``l_z`` (eq. reward_zone_stoc): ``-300 (348 - T)²`` below 348 K, 0 on
    ``[348, 352]`` K, ``-300 (T - 352)²`` above — a :class:`Zone` on ``T`` alone, in K."""
    return Zone(
        low=(-math.inf, 348.0), high=(math.inf, 352.0), scale=(1.0, 1.0), p=2.0, q=2.0, weight=300.0
    )


@dataclass(frozen=True)
class EconomicZone:
    """Economic zone tracking (paper eq. reward_ecozone_stoc): ``r1 = l_e(x', u) + l_z(x')``.

    Attributes:
        l_e: the economic function (see :class:`Economic`); the paper's by default.
        l_z: the zone penalty, a :class:`Zone` (or :class:`PolytopeZone`); the paper's
            ``-300 dist(T, [348, 352] K)²`` by default (:func:`paper_zone_penalty`).
    """

    l_e: EconomicFunction = field(default_factory=CSTREconomic)
    l_z: Zone | PolytopeZone = field(default_factory=paper_zone_penalty)

    name = "economic-zone"

    def __post_init__(self) -> None:
        if not callable(self.l_e):
            raise ObjectiveError(f"EconomicZone.l_e must be callable, got {self.l_e!r}")
        if not isinstance(self.l_z, (Zone, PolytopeZone)):
            raise ObjectiveError(f"EconomicZone.l_z must be a Zone, got {self.l_z!r}")

    @property
    def vertex_minimum(self) -> bool:
        """An ``l_e`` with a vertex minimum plus a concave zone penalty (``q >= 1``, independent
        of ``u``): still concave in ``x'`` for each ``u`` and in ``u`` for each ``x'``."""
        return _le_vertex_minimum(self.l_e) and self.l_z.q >= 1.0

    def __call__(self, x: Array, u: Array, x_next: Array) -> Array:
        return Economic(self.l_e)(x, u, x_next) + self.l_z(x, u, x_next)

    def symbolic(self, x: Any, u: Any, x_next: Any) -> Any:
        """``r1`` on CasADi column vectors."""
        return _symbolic_le(self.l_e, x_next, u) + self.l_z.symbolic(x, u, x_next)

    def to_dict(self) -> dict[str, Any]:
        """``{"name", "params"}`` (zone parameters prefixed ``zone_``)."""
        zp = self.l_z.to_dict()["params"]
        return {
            "name": self.name,
            "params": {**_le_params(self.l_e), **{f"zone_{k}": v for k, v in zp.items()}},
        }
