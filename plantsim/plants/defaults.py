"""What a plant brings besides its physics: :class:`PlantDefaults` (LQR, demo, FMU, set model).

A :class:`~plantsim.plants.base.PlantDefinition` carries one :class:`PlantDefaults` (its
``defaults`` field). Every command that needs a per-plant setting reads it from there, so a plant
is one file: the LQR backup's weights and operating point
(:func:`controllers.lqr.default_lqr_config`), the demo's initial states
(:func:`studies.demo.default_initial_states`), the FMU that plays the plant when none is named
(:mod:`plantsim.plant_config`), the model of its invariant sets and what ``plantsim sets
compute`` reports with them (the economic optimum over each set, the steady-state curve). Left
empty, each has a generic default derived from the spec, or is not reported, as the attribute's
description says.

Callables (``fmu``, ``set_model``, ``economic_optimum``, ``steady_state_curve``) must be
module-level functions: the definition is pickled into worker processes.

Example:
    >>> d = PlantDefaults(lqr_state_scale=(0.05, 1.0), lqr_operating_point=(("T", 350.0),))
    >>> d.lqr_state_scale, d.initial_states
    ((0.05, 1.0), ())
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plantsim.errors import PlantError

__all__ = ["PlantDefaults"]


def _floats(values: Any, what: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise PlantError(f"PlantDefaults.{what} must be numbers, got {values!r}") from None
    if any(not math.isfinite(v) for v in out):
        raise PlantError(f"PlantDefaults.{what} must be finite, got {values!r}")
    return out


@dataclass(frozen=True)
class PlantDefaults:
    """Per-plant defaults of the commands; every field optional.

    Attributes:
        title: how figures name the plant (e.g. ``"CSTR"``); empty: the plant's name.
        lqr_state_scale: the LQR's acceptable deviation per state (Bryson's rule); empty: 10% of
            each width of ``X``.
        lqr_input_scale: the same per input; empty: a sixth of each width of ``U``.
        lqr_operating_point: the steady state the LQR regulates to, as ``n_u`` ``(name, value)``
            pairs of states or inputs; empty: every input at the centre of ``U``.
        initial_states: the demo's initial states (each ``n_x`` values inside ``X``); empty:
            ``X``'s centre and four points 30% of the way towards its corners.
        fmu: ``fmu() -> Path``, the FMU that plays the plant when none is named; None: the FMU
            generated from the definition (``build/fmu/<name>.fmu``, built on demand).
        set_model: ``set_model(definition) -> EnclosureModel``, the model of the plant's
            invariant sets (given the definition with the parameters in use); None: the
            definition's derived :meth:`~plantsim.plants.base.PlantDefinition.enclosure_model`.
        economic_optimum: ``economic_optimum(polytope, definition) -> EconomicSteadyState``
            (:mod:`plantsim.economics`), the economic steady state over a set that
            ``plantsim sets compute`` reports and draws; None: not reported.
        reference_optimum: the published value of that optimum (``{"x": [...], "u": [...]}``)
            the report compares with; empty: none.
        steady_state_curve: ``steady_state_curve(x2, definition) -> x1``, the plant's steady
            states at ``w = 0`` as the first state over values of the second, drawn in the sets
            figure; None: not drawn.
    """

    title: str = ""
    lqr_state_scale: tuple[float, ...] = ()
    lqr_input_scale: tuple[float, ...] = ()
    lqr_operating_point: tuple[tuple[str, float], ...] = ()
    initial_states: tuple[tuple[float, ...], ...] = ()
    fmu: Callable[[], Path] | None = field(default=None, repr=False)
    set_model: Callable[[Any], Any] | None = field(default=None, repr=False)
    economic_optimum: Callable[[Any, Any], Any] | None = field(default=None, repr=False)
    reference_optimum: dict[str, list[float]] = field(default_factory=dict)
    steady_state_curve: Callable[[Any, Any], Any] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "lqr_state_scale", _floats(self.lqr_state_scale, "lqr_state_scale")
        )
        object.__setattr__(
            self, "lqr_input_scale", _floats(self.lqr_input_scale, "lqr_input_scale")
        )
        op = []
        for pair in self.lqr_operating_point:
            try:
                name, value = pair
            except (TypeError, ValueError):
                raise PlantError(
                    f"PlantDefaults.lqr_operating_point takes (name, value) pairs, got {pair!r}"
                ) from None
            op.append((str(name), _floats([value], "lqr_operating_point")[0]))
        object.__setattr__(self, "lqr_operating_point", tuple(op))
        states = tuple(_floats(x, "initial_states") for x in self.initial_states)
        object.__setattr__(self, "initial_states", states)
        for name in ("fmu", "set_model", "economic_optimum", "steady_state_curve"):
            fn = getattr(self, name)
            if fn is not None and not callable(fn):
                raise PlantError(f"PlantDefaults.{name} must be callable, got {fn!r}")

    def check(self, spec: Any) -> None:
        """Raise :class:`PlantError` unless the sizes fit ``spec`` (called by the definition)."""
        where = f"plant {spec.name!r}: PlantDefaults"
        for what, vals, n, names in (
            ("lqr_state_scale", self.lqr_state_scale, spec.n_x, spec.state_names),
            ("lqr_input_scale", self.lqr_input_scale, spec.n_u, spec.input_names),
        ):
            if vals and len(vals) != n:
                raise PlantError(f"{where}.{what} needs {n} values for {names}, got {vals}")
            if any(v <= 0.0 for v in vals):
                raise PlantError(f"{where}.{what} must be positive, got {vals}")
        known = set(spec.state_names) | set(spec.input_names)
        for name, _ in self.lqr_operating_point:
            if name not in known:
                raise PlantError(
                    f"{where}.lqr_operating_point names {name!r}, not a state or input of "
                    f"{sorted(known)}"
                )
        if self.lqr_operating_point and len(self.lqr_operating_point) != spec.n_u:
            raise PlantError(
                f"{where}.lqr_operating_point needs {spec.n_u} pairs, got "
                f"{self.lqr_operating_point}"
            )
        for x in self.initial_states:
            if len(x) != spec.n_x:
                raise PlantError(f"{where}.initial_states: {x} has not {spec.n_x} values")
