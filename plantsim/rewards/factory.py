"""Objectives by name: :func:`make_objective`, its parameters and :class:`ObjectiveConfig`.

:func:`make_objective` builds an objective of :mod:`plantsim.rewards.objectives` from a name and
JSON-ready parameters, taking the plant's economic cost and zone as defaults when given a
:class:`~plantsim.plants.base.PlantDefinition`; unknown names and parameters are errors listing
the valid ones.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from plantsim.cstr import CSTR_SPEC
from plantsim.errors import ObjectiveError
from plantsim.rewards.objectives import (
    CSTREconomic,
    Economic,
    EconomicFunction,
    EconomicZone,
    PolytopeZone,
    Regular,
    SetPoint,
    Zone,
    _floats,
)
from plantsim.sets import Polytope
from plantsim.spec import PlantSpec

__all__ = ["OBJECTIVES", "ObjectiveConfig", "make_objective", "objective_parameters"]

OBJECTIVES = ("regular", "set-point", "economic", "zone", "economic-zone")
"""Names accepted by :func:`make_objective`."""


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
