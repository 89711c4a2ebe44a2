"""The ``r1`` rewards: control objectives as the pluggable ``r1`` (paper Sec. 3.3 and Sec. 6.4).

The reward of paper eq. (9) is ``r = r1`` when the prediction ``x̂'`` stays in the reward set
``R`` and ``r = r2`` otherwise. Here ``r1`` carries the control objective; every objective is a
frozen dataclass implementing :class:`plantsim.transitions.StageReward` (batch-first, physical
units):

- ``regular``: ``r1 = 10,000`` (paper eq. 28) — :class:`Regular`;
- ``set-point``: ``r1 = -w ‖(x' - x_s) / s‖_p^q`` (Sec. 3.3) — :class:`SetPoint`;
- ``economic``: ``r1 = l_e(x', u)``, by default ``100 (1 - c_A') V`` (eq. reward_eco_stoc) —
  :class:`Economic`;
- ``zone``: ``r1 = -w min_{x_z ∈ X_z} ‖(x' - x_z) / s‖_p^q`` (Sec. 3.3), ``X_z`` a box
  (:class:`Zone`) or a 2-D polygon (:class:`PolytopeZone`);
- ``economic-zone``: ``r1 = l_e(x', u) + l_z(x')`` with the paper's ``l_z`` (eqs.
  reward_ecozone_stoc, reward_zone_stoc) — :class:`EconomicZone`.

All values are in score units per step (the paper's reward units).

**Which state r1 evaluates.** Every objective here scores the state the step *produces*,
``x' = x̂_{k+1}``, together with the input ``u_k`` that produced it: ``r1(x_k, u_k, x_{k+1}) =
l(x_{k+1}, u_k)``. The paper writes ``l_e(x)`` without an index; we take ``x_{k+1}`` because

* it is the state whose membership of ``R`` decides between ``r1`` and ``r2`` (one state, one
  verdict: a step is never rewarded for where it started while being judged by where it ends);
* ``l(x_k)`` does not depend on the action ``u_k`` at all, so it would carry no credit for it;
* summed over an episode it is exactly the paper's metric ``L_e = Σ_{k=1}^{200} l_e(x_k)``
  (Sec. 6.4, k from 1: the states after the inputs), and the economic MPC
  (:mod:`controllers.mpc`) maximises the same sum over its horizon.

**Scaled or physical distances.** The states have different units (mol/L and K), so a physical
Euclidean distance counts 1 K like 1 mol/L — 10% of the temperature range like 100% of the
concentration range. Set-point and zone distances are therefore taken, by default, in *fractions
of each state's range in X*: ``d_i = (x_i - x_s,i) / s_i`` with ``s = X.high - X.low``; ``scale``
overrides ``s`` (``scale = (1, 1)`` gives physical units). The paper's zone penalty ``l_z`` is
defined in K (its weight 300 is per K²), so :class:`EconomicZone` uses ``s = 1`` by default.

**The paper's requirement** ``min r1 > r2`` over ``R`` (Sec. 3.3) is checked by
:func:`check_objective`, which raises :class:`ObjectiveError` saying by how much it fails;
:func:`suggest_r2` proposes an ``r2`` for an objective that breaks it. Every objective built in
here is concave in ``x'`` and independent of ``x`` (and, for the default ``l_e``, of ``u``), so
its minimum over a polytope is attained at a vertex (the maximum of a convex function over a
polytope is at a vertex): the check is then exact (:attr:`Regular.vertex_minimum`).

**Selecting by name.** :func:`make_objective` (or :class:`ObjectiveConfig`, for study configs)
builds an objective from a name and JSON-ready parameters; unknown names and parameters are errors
listing the valid ones. Each objective also has ``symbolic(x, u, x_next)``, the same ``r1`` on
CasADi symbols (column vectors), used by :mod:`controllers.mpc`.

Example:
    >>> import numpy as np
    >>> eco = make_objective("economic")
    >>> float(eco(np.zeros((1, 2)), np.full((1, 1), 300.0), np.array([[0.4, 350.0]]))[0])
    6000.0
    >>> ez = make_objective("economic-zone")
    >>> float(ez(np.zeros((1, 2)), np.full((1, 1), 300.0), np.array([[0.4, 354.0]]))[0])
    4800.0
    >>> try:
    ...     make_objective("eco")
    ... except ObjectiveError as e:
    ...     print(e)
    unknown objective 'eco'; valid objectives: regular, set-point, economic, zone, economic-zone
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.cstr import CSTR_SPEC
from plantsim.errors import ObjectiveError
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec

__all__ = [
    "DEFAULT_R2_MARGIN",
    "OBJECTIVES",
    "CSTREconomic",
    "Economic",
    "EconomicZone",
    "ObjectiveCheck",
    "ObjectiveConfig",
    "ObjectiveError",
    "PolytopeZone",
    "Regular",
    "SetPoint",
    "Zone",
    "check_objective",
    "make_objective",
    "objective_parameters",
    "paper_zone_penalty",
    "suggest_r2",
]

DEFAULT_R2_MARGIN = 500.0
"""Default gap ``min r1 - r2`` that :func:`suggest_r2` keeps (score units per step)."""

OBJECTIVES = ("regular", "set-point", "economic", "zone", "economic-zone")
"""Names accepted by :func:`make_objective`."""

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


# --------------------------------------------------------------------------------------------
# the factory


def _economic_function(
    owner: str, l_e: Any, weight: float | None, volume: float | None, c_ref: float | None,
    plant: Any = None,
) -> Any:  # fmt: skip
    """The ``l_e`` of an economic objective: ``l_e`` if given; else, for a ``plant`` (a
    :class:`~plantsim.plants.base.PlantDefinition`), the plant's own economic cost; else the
    paper's :class:`CSTREconomic` (with ``weight``, ``volume``, ``c_ref`` if given — the paper's
    parameters, so for the CSTR only)."""
    pairs = (("weight", weight), ("volume", volume), ("c_ref", c_ref))
    given = {k: v for k, v in pairs if v is not None}
    if l_e is not None:
        if given:
            raise ObjectiveError(
                f"objective {owner!r}: give either l_e or the paper's parameters "
                f"(weight, volume, c_ref), not both; got l_e and {sorted(given)}"
            )
        return l_e
    if plant is not None and not given:
        if plant.economic is None:
            raise ObjectiveError(
                f"objective {owner!r} needs an economic stage cost, and plant {plant.name!r} has "
                "none: give its PlantDefinition an economic=EconomicCost(fn=...) "
                "(plantsim.plants.base), or give the objective an l_e (Python only)"
            )
        return plant.economic_function()
    if plant is not None and plant.name != "cstr":
        raise ObjectiveError(
            f"objective {owner!r}: {sorted(given)} are parameters of the paper CSTR's "
            f"l_e = weight (c_ref - c_A) V; plant {plant.name!r} has its own economic cost "
            "(PlantDefinition.economic): leave them out, or give an l_e (Python only)"
        )
    d = CSTREconomic()
    return CSTREconomic(
        weight=d.weight if weight is None else float(weight),
        volume=d.volume if volume is None else float(volume),
        c_ref=d.c_ref if c_ref is None else float(c_ref),
    )


def _build_regular(spec: PlantSpec, plant: Any, *, value: float = 10_000.0) -> Regular:
    return Regular(float(value))


def _build_set_point(
    spec: PlantSpec,
    plant: Any,
    *,
    x_s: Sequence[float],
    p: float = 2.0,
    q: float = 2.0,
    weight: float = 1.0,
    scale: Sequence[float] | None = None,
) -> SetPoint:
    xs = _floats("set-point x_s", x_s, spec.n_x)
    sc = tuple(spec.X.width) if scale is None else _floats("set-point scale", scale, spec.n_x)
    return SetPoint(xs, sc, float(p), float(q), float(weight))


def _build_economic(
    spec: PlantSpec,
    plant: Any,
    *,
    weight: float | None = None,
    volume: float | None = None,
    c_ref: float | None = None,
    l_e: EconomicFunction | None = None,
) -> Economic:
    return Economic(_economic_function("economic", l_e, weight, volume, c_ref, plant))


def _zone_from_params(
    spec: PlantSpec,
    plant: Any,
    owner: str,
    low: Any,
    high: Any,
    polytope: Any,
    p: float,
    q: float,
    weight: float,
    scale: Any,
    default_scale: tuple[float, ...],
) -> Zone | PolytopeZone:
    sc = default_scale if scale is None else _floats(f"{owner} scale", scale, spec.n_x)
    if polytope is not None:
        if low is not None or high is not None:
            raise ObjectiveError(f"{owner}: give either low/high (a box) or polytope, not both")
        if p != 2.0:
            raise ObjectiveError(f"{owner}: a polytope zone supports p = 2 only, got p = {p}")
        P = polytope if isinstance(polytope, Polytope) else Polytope.from_dict(dict(polytope))
        if P.dim != spec.n_x:
            raise ObjectiveError(
                f"{owner}: the zone polytope is {P.dim}-D but the plant has {spec.n_x} states"
            )
        return PolytopeZone(P, sc, float(q), float(weight))  # type: ignore[arg-type]
    if low is None and high is None and plant is not None and plant.zone is not None:
        low, high = plant.zone.low, plant.zone.high  # the plant's own zone
    if low is None or high is None:
        where = (
            f"; plant {plant.name!r} has no zone (PlantDefinition.zone)"
            if plant is not None
            else ""
        )
        raise ObjectiveError(
            f"{owner} needs the zone: low and high (a box; null = unbounded) or polytope{where}"
        )
    lo = _floats(f"{owner} low", low, spec.n_x, open_value=-math.inf)
    hi = _floats(f"{owner} high", high, spec.n_x, open_value=math.inf)
    return Zone(lo, hi, sc, float(p), float(q), float(weight))


def _build_zone(
    spec: PlantSpec,
    plant: Any,
    *,
    low: Sequence[float | None] | None = None,
    high: Sequence[float | None] | None = None,
    polytope: Any = None,
    p: float = 2.0,
    q: float = 2.0,
    weight: float = 1.0,
    scale: Sequence[float] | None = None,
) -> Zone | PolytopeZone:
    return _zone_from_params(
        spec, plant, "zone", low, high, polytope, p, q, weight, scale, tuple(spec.X.width)
    )


def _build_economic_zone(
    spec: PlantSpec,
    plant: Any,
    *,
    weight: float | None = None,
    volume: float | None = None,
    c_ref: float | None = None,
    l_e: EconomicFunction | None = None,
    zone_low: Sequence[float | None] | None = None,
    zone_high: Sequence[float | None] | None = None,
    zone_polytope: Any = None,
    zone_p: float = 2.0,
    zone_q: float = 2.0,
    zone_weight: float | None = None,
    zone_scale: Sequence[float] | None = None,
) -> EconomicZone:
    no_zone = zone_polytope is None and zone_low is None and zone_high is None
    if plant is None:
        if no_zone:
            zone_low, zone_high = (None, 348.0), (None, 352.0)  # the paper's band on T (K)
        if zone_weight is None:
            zone_weight = 300.0  # the paper's, per K²
    elif zone_weight is None:
        if plant.zone is None:
            raise ObjectiveError(
                f"economic-zone needs the zone penalty's weight (zone_weight), and plant "
                f"{plant.name!r} has no zone (PlantDefinition.zone) to take it from"
            )
        zone_weight = plant.zone.weight
    l_z = _zone_from_params(
        spec,
        plant,
        "economic-zone",
        zone_low,
        zone_high,
        zone_polytope,
        zone_p,
        zone_q,
        zone_weight,
        zone_scale,
        (1.0,) * spec.n_x,  # the paper's l_z is in K
    )
    return EconomicZone(_economic_function("economic-zone", l_e, weight, volume, c_ref, plant), l_z)


_BUILDERS: dict[str, Callable[..., Any]] = {
    "regular": _build_regular,
    "set-point": _build_set_point,
    "economic": _build_economic,
    "zone": _build_zone,
    "economic-zone": _build_economic_zone,
}


def objective_parameters(name: str) -> dict[str, Any]:
    """The parameters of objective ``name`` and their defaults (``inspect.Parameter.empty``:
    required)."""
    if name not in _BUILDERS:
        raise ObjectiveError(
            f"unknown objective {name!r}; valid objectives: {', '.join(OBJECTIVES)}"
        )
    sig = inspect.signature(_BUILDERS[name])
    return {k: p.default for k, p in sig.parameters.items() if p.kind is p.KEYWORD_ONLY}


def make_objective(
    name: str, *, spec: PlantSpec | None = None, plant: Any = None, **params: Any
) -> Any:
    """Build the objective ``name`` with ``params`` (JSON-ready values, physical units).

    ``plant`` (a :class:`~plantsim.plants.base.PlantDefinition`, with its parameter values)
    supplies the defaults that are a plant's: the economic ``l_e`` (its
    :class:`~plantsim.plants.base.EconomicCost`), the zone of ``zone`` and ``economic-zone`` and
    the latter's weight (its :class:`~plantsim.plants.base.ZoneSpec`); ``spec`` is then the
    plant's. Without ``plant`` the defaults are the paper's CSTR's, as listed below.

    Parameters per name (defaults: the paper's, for the CSTR):

    - ``regular``: ``value`` (10,000).
    - ``set-point``: ``x_s`` (required), ``p`` (2), ``q`` (2), ``weight`` (1), ``scale``
      (``None``: the width of X).
    - ``economic``: ``weight`` (100 per mol), ``volume`` (100 L), ``c_ref`` (1 mol/L) of the
      paper's ``l_e`` (the CSTR's only); or ``l_e``, any callable (Python only); with a
      ``plant`` and none of them, the plant's economic cost.
    - ``zone``: ``low`` and ``high`` (a box, ``None`` entries unbounded) or ``polytope``
      (``{"A", "b"}``, 2-D, ``p = 2``) — with a ``plant`` and neither, the plant's zone;
      ``p``, ``q``, ``weight`` (1), ``scale`` (width of X).
    - ``economic-zone``: the ``economic`` parameters and ``zone_low`` (``[None, 348]``),
      ``zone_high`` (``[None, 352]``), ``zone_polytope``, ``zone_p`` (2), ``zone_q`` (2),
      ``zone_weight`` (300 per K²), ``zone_scale`` (``None``: 1, physical units); with a
      ``plant``, the zone and its weight default to the plant's zone.

    Raises:
        ObjectiveError: an unknown name or parameter (the message lists the valid ones), a
            missing required parameter, or a bad value; an economic objective for a plant
            without an economic cost, or a zone objective for a plant without a zone (both
            named in the message).
    """
    if spec is None:
        spec = plant.spec if plant is not None else CSTR_SPEC
    valid = objective_parameters(name)
    unknown = [k for k in params if k not in valid]
    if unknown:
        raise ObjectiveError(
            f"unknown parameter {unknown[0]!r} for objective {name!r}; valid parameters: "
            f"{', '.join(valid) or '(none)'}"
        )
    missing = [k for k, d in valid.items() if d is inspect.Parameter.empty and k not in params]
    if missing:
        raise ObjectiveError(
            f"objective {name!r} needs parameter {missing[0]!r}; parameters: {', '.join(valid)}"
        )
    try:
        return _BUILDERS[name](spec, plant, **params)
    except ObjectiveError:
        raise
    except (TypeError, ValueError) as e:
        raise ObjectiveError(f"objective {name!r} with {params!r}: {e}") from e


@dataclass(frozen=True)
class ObjectiveConfig:
    """An objective by name and parameters, for study configs (``from_dict`` ready).

    Example:
        >>> from plantsim.config import from_dict
        >>> cfg = from_dict(ObjectiveConfig, {"name": "economic-zone", "params": {}})
        >>> cfg.build().name
        'economic-zone'

    Attributes:
        name: one of :data:`OBJECTIVES`.
        params: the objective's parameters (see :func:`make_objective`).
    """

    name: str = "regular"
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.params, dict):
            raise ObjectiveError(f"ObjectiveConfig.params must be a mapping, got {self.params!r}")
        # fail at construction: unknown names/parameters, bad values (checked on the paper's
        # CSTR, whose zone stands in for the plant's when a zone objective gives none)
        from plantsim.plants.cstr import CSTR

        self.build(plant=CSTR)

    def build(self, spec: PlantSpec | None = None, plant: Any = None) -> Any:
        """The objective (see :func:`make_objective`; ``plant`` supplies the plant's economic
        cost and zone)."""
        return make_objective(self.name, spec=spec, plant=plant, **self.params)


# --------------------------------------------------------------------------------------------
# min r1 > r2 over the reward set


@dataclass(frozen=True)
class ObjectiveCheck:
    """The minimum (and maximum) of ``r1`` over the reward set, and its slack against ``r2``.

    Attributes:
        min_r1: smallest ``r1`` found over ``x' ∈ R``, ``u ∈ U`` (score units per step).
        max_r1: largest ``r1`` found.
        argmin_x_next: the ``x'`` of ``min_r1``, shape ``(n_x,)``.
        argmin_u: the ``u`` of ``min_r1``, shape ``(n_u,)``.
        r2: the reward outside ``R``.
        slack: ``min_r1 - r2``; the paper requires it ``> 0``.
        exact: ``min_r1`` is the exact minimum (objective with a vertex minimum); otherwise the
            minimum over the sampled points, an upper bound on the true one.
        n_points: number of ``(x, u, x')`` evaluated.
    """

    min_r1: float
    max_r1: float
    argmin_x_next: NDArray[np.float64]
    argmin_u: NDArray[np.float64]
    r2: float
    slack: float
    exact: bool
    n_points: int

    @property
    def ok(self) -> bool:
        """``min r1 > r2``."""
        return self.slack > 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            "min_r1": self.min_r1,
            "max_r1": self.max_r1,
            "argmin_x_next": self.argmin_x_next.tolist(),
            "argmin_u": self.argmin_u.tolist(),
            "r2": self.r2,
            "slack": self.slack,
            "exact": self.exact,
            "n_points": self.n_points,
        }


def _region_points(region: Polytope, rng: np.random.Generator, n: int) -> Array:
    """Vertices, points along the edges (2-D polytopes) and ``n`` uniform samples of ``region``."""
    V = np.asarray(region.vertices(), dtype=np.float64)
    if len(V) == 0:
        raise ObjectiveError(f"the reward set {region!r} is empty")
    parts = [V]
    if V.shape[1] == 2 and len(V) > 2:
        t = np.linspace(0.0, 1.0, 33)[1:-1, None, None]
        W = np.roll(V, -1, axis=0)
        parts.append((V[None] + t * (W - V)[None]).reshape(-1, 2))
    parts.append(np.asarray(region.sample(rng, n), dtype=np.float64))
    return np.concatenate(parts)


def check_objective(
    objective: Any,
    region: Polytope | Box,
    spec: PlantSpec,
    r2: float,
    *,
    n_samples: int = 4096,
    seed: int = 0,
    raise_on_failure: bool = True,
) -> ObjectiveCheck:
    """Check the paper's requirement ``min r1 > r2`` over the reward set ``R`` (Sec. 3.3).

    ``r1`` is evaluated on ``x'`` = the vertices of ``R``, points along its edges (2-D) and
    ``n_samples`` uniform samples, each with every vertex of ``U`` and one uniform input, and with
    ``x`` a shuffled copy of the ``x'`` (the objectives here ignore ``x``). For an objective with
    a vertex minimum (:attr:`Regular.vertex_minimum` etc.) the minimum over the vertices is the
    exact one; for others the sampled minimum is an upper bound on it.

    Args:
        objective: a :class:`~plantsim.transitions.StageReward` (e.g. from :func:`make_objective`).
        region: the reward set ``R`` (the CIS/RCIS polytope, or the box X).
        spec: the plant (its input box U and sizes).
        r2: the reward outside ``R`` (paper: -1,000).
        n_samples: uniform samples of ``R``.
        seed: seed of the samples.
        raise_on_failure: raise :class:`ObjectiveError` when ``min r1 <= r2`` (else only report).

    Raises:
        ObjectiveError: ``min r1 <= r2`` (the message gives the shortfall, the worst state and a
            suggested ``r2``), or ``r1`` is not finite somewhere in ``R``.

    Example:
        >>> R = Polytope.from_box(CSTR_SPEC.X)
        >>> c = check_objective(make_objective("economic"), R, CSTR_SPEC, r2=-1000.0)
        >>> c.min_r1, c.exact
        (0.0, True)
    """
    if not math.isfinite(r2):
        raise ObjectiveError(f"r2 must be finite, got {r2}")
    if region.dim != spec.n_x:
        raise ObjectiveError(
            f"the reward set is {region.dim}-D but plant {spec.name!r} has {spec.n_x} states"
        )
    rng = np.random.default_rng(seed)
    P = _region_points(
        Polytope.from_box(region) if isinstance(region, Box) else region, rng, n_samples
    )
    Uv = spec.U.vertices()
    blocks_u = [np.repeat(v[None], len(P), axis=0) for v in Uv]
    blocks_u.append(spec.U.sample(rng, len(P)))
    x_next = np.concatenate([P] * len(blocks_u))
    u = np.concatenate(blocks_u)
    x = x_next[rng.permutation(len(x_next))]
    r1 = np.asarray(objective(x, u, x_next), dtype=np.float64)
    if r1.shape != (len(x_next),):
        raise ObjectiveError(f"{objective!r} returned shape {r1.shape}, not ({len(x_next)},)")
    bad = ~np.isfinite(r1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ObjectiveError(
            f"{objective!r} is not finite at x' = {x_next[i].tolist()}, u = {u[i].tolist()}"
        )
    i = int(np.argmin(r1))
    res = ObjectiveCheck(
        min_r1=float(r1[i]),
        max_r1=float(r1.max()),
        argmin_x_next=x_next[i].copy(),
        argmin_u=u[i].copy(),
        r2=float(r2),
        slack=float(r1[i] - r2),
        exact=bool(getattr(objective, "vertex_minimum", False)),
        n_points=len(r1),
    )
    if raise_on_failure and not res.ok:
        name = getattr(objective, "name", type(objective).__name__)
        raise ObjectiveError(
            f"objective {name!r} breaks min r1 > r2 over the reward set (paper Sec. 3.3): "
            f"min r1 = {res.min_r1:.6g} at x' = {np.round(res.argmin_x_next, 6).tolist()}, "
            f"u = {np.round(res.argmin_u, 6).tolist()}, but r2 = {r2:.6g}: it fails by "
            f"{-res.slack:.6g} (score units per step). Use r2 < {res.min_r1:.6g}, e.g. "
            f"r2 = {_suggest(res.min_r1, r2, DEFAULT_R2_MARGIN):.6g} (suggest_r2, margin "
            f"{DEFAULT_R2_MARGIN:g})"
        )
    return res


def _suggest(min_r1: float, r2: float, margin: float) -> float:
    if min_r1 - r2 >= margin:
        return r2
    return math.floor((min_r1 - margin) / 100.0) * 100.0


def suggest_r2(
    objective: Any,
    region: Polytope | Box,
    spec: PlantSpec,
    *,
    r2: float = -1_000.0,
    margin: float = DEFAULT_R2_MARGIN,
    **check_kw: Any,
) -> float:
    """An ``r2`` that keeps ``min r1 - r2 >= margin`` over ``R``.

    The paper's ``r2`` is kept when it already sits at least ``margin`` below ``min r1``;
    otherwise ``r2 := min r1 - margin``, rounded down to a multiple of 100. The default margin,
    500 score units per step (half the paper's penalty ``|r2| = 1,000``), keeps the worst step
    inside ``R`` clearly better than leaving it; ``min r1 > r2`` alone allows a gap of ~0
    (the paper's economic-zone objective over the default-preset RCIS: a slack of 0.001 at its
    corner ``c_A = 0.83 mol/L``, ``T = 345 K``).

    Example:
        >>> R = Polytope.from_box(CSTR_SPEC.X)  # T down to 345 K: l_z = -2,700 at c_A = 1
        >>> suggest_r2(make_objective("economic-zone"), R, CSTR_SPEC)
        -3200.0
    """
    if not (math.isfinite(margin) and margin >= 0.0):
        raise ObjectiveError(f"margin must be finite and >= 0, got {margin}")
    c = check_objective(objective, region, spec, r2, raise_on_failure=False, **check_kw)
    return _suggest(c.min_r1, r2, margin)
