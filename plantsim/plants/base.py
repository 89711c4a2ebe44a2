"""A plant written once: :class:`PlantDefinition` (spec, parameters, equations, defaults).

A plant is its :class:`~plantsim.spec.PlantSpec` (names, units, boxes, ``dt``), its named
physical constants (:class:`Parameter`) and one right-hand side function

    ``rhs(x, u, w, p, m) -> sequence of n_x expressions``  (``dx/dt`` in state units per min)

where ``x``, ``u``, ``w`` are indexable sequences of scalars (``x[0]`` is the first state: a
numpy array of shape ``(n,)`` for a batch, or a CasADi SX scalar), ``p`` gives the parameter
values by attribute (``p.UA``: floats, or SX symbols for :meth:`PlantDefinition.casadi_function`)
and ``m`` is a math namespace (:data:`~plantsim.plants.equations.NUMPY_MATH` or
:data:`~plantsim.plants.equations.CASADI_MATH`: ``m.exp``, ``m.log``, ``m.sqrt``, ``m.sin``,
``m.cos``, ``m.tan``, ``m.tanh``, ``m.sinh``, ``m.cosh``, ``m.atan``, ``m.power``, ``m.fabs``,
``m.fmin``, ``m.fmax``, ``m.expm1``, ``m.log1p``, ``m.pi``). ``w`` is the additive disturbance as a
deviation (zero = nominal). The function must be traceable by CasADi: no Python branching on
state, input, disturbance *or parameter* values.

Derived from it, built on first use and cached (:mod:`plantsim.plants.derived`):

* :meth:`~PlantDefinition.numpy_rhs` — batched numpy ``(n, n_x)``;
* :meth:`~PlantDefinition.casadi_rhs` — symbolic, for :class:`plantsim.model.CasadiModel`;
  :meth:`~PlantDefinition.casadi_model` builds that model;
* :meth:`~PlantDefinition.casadi_function` — ``rhs(x, u, w, p) -> xdot`` with the parameter
  vector ``p`` in definition order (e.g. to generate C code);
* :meth:`~PlantDefinition.jacobians` — numpy Jacobians ``∂f/∂x, ∂f/∂u, ∂f/∂w``;
* :meth:`~PlantDefinition.enclosure_model` — an :class:`plantsim.invariance.EnclosureModel`
  whose Jacobian bounds are computed automatically by interval evaluation of the Jacobian's SX
  expression graph (:mod:`plantsim.plants.intervals`; guarantees stated there);
* :meth:`~PlantDefinition.sensitivity_model` — the enclosure model plus what the robust sound
  check needs (:class:`~plantsim.plants.derived.DerivedSensitivityModel`): point Jacobians, the
  spread of ``∂f/∂w`` and bounds of the second derivatives ``∂²f/∂x∂x`` and ``∂²f/∂x∂w`` over
  boxes, all by interval evaluation of SX expression graphs
  (:meth:`~PlantDefinition.interval_second_derivatives`);
* :meth:`~PlantDefinition.model_hash` — SHA-256 of name, spec, parameters and the equations.

Optional, for the economic studies: an :class:`EconomicCost` ``l_e(x, u, p, m)`` (the stage
cost the economic objectives maximise and the objectives study reports as ``L_e``; numpy and
CasADi forms from one function, :meth:`~PlantDefinition.economic_function`) and a
:class:`ZoneSpec` (the operating zone of the zone objectives). A plant without them runs every
study except the economic objectives, which then say what is missing.
"""

from __future__ import annotations

import hashlib
import json
import keyword
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import PlantError
from plantsim.plants import derived
from plantsim.plants.defaults import PlantDefaults
from plantsim.plants.derived import (
    DefinitionEconomic,
    DerivedEnclosureModel,
    DerivedSensitivityModel,
)
from plantsim.plants.equations import RHS, ParameterValues
from plantsim.plants.intervals import IntervalFunction
from plantsim.spec import PlantSpec

__all__ = [
    "EconomicCost",
    "Parameter",
    "PlantDefinition",
    "PlantError",
    "ZoneSpec",
]


@dataclass(frozen=True)
class Parameter:
    """A named physical constant of a plant.

    Attributes:
        name: a Python identifier (how ``rhs`` reads it: ``p.<name>``).
        value: its value (finite float).
        unit: its unit (e.g. ``"J/(min K)"``; ``"-"`` if dimensionless).
        doc: what it is.
        low: the smallest physical value (None: unbounded below); with ``low_open`` the value
            must exceed it (``UA > 0``), else it may equal it (``c_Af >= 0``).
        high: the largest physical value (None: unbounded above); ``high_open`` likewise.
        low_open: whether ``low`` itself is excluded.
        high_open: whether ``high`` itself is excluded.

    Raises:
        PlantError: a bad name, a non-finite value, or a value outside the declared range
            (:meth:`range_problem` says which).

    Example:
        >>> Parameter("UA", 5e4, "J/(min K)", low=0.0, low_open=True).range_text()
        'UA > 0'
        >>> Parameter("UA", 5e4, "J/(min K)", low=0.0, low_open=True).range_problem(-5.0)
        'UA = -5 is outside its physical range UA > 0 (J/(min K))'
    """

    name: str
    value: float
    unit: str
    doc: str = ""
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name.isidentifier()):
            raise PlantError(f"parameter name {self.name!r} must be a Python identifier")
        if keyword.iskeyword(self.name) or self.name.startswith("_"):
            raise PlantError(
                f"parameter name {self.name!r} must not be a keyword or start with '_'"
            )
        try:
            v = float(self.value)
        except (TypeError, ValueError) as e:
            raise PlantError(f"parameter {self.name}: value {self.value!r} is not a number") from e
        if not math.isfinite(v):
            raise PlantError(f"parameter {self.name}: value {v} must be finite")
        object.__setattr__(self, "value", v)
        for side in ("low", "high"):
            b = getattr(self, side)
            if b is not None:
                try:
                    object.__setattr__(self, side, float(b))
                except (TypeError, ValueError):
                    raise PlantError(
                        f"parameter {self.name}: {side} {b!r} is not a number"
                    ) from None
        if self.low is not None and self.high is not None and self.low > self.high:
            raise PlantError(f"parameter {self.name}: low {self.low} > high {self.high}")
        problem = self.range_problem(v)
        if problem:
            raise PlantError(problem)

    def range_text(self) -> str:
        """The declared range in words (``"UA > 0"``, ``"0 <= x <= 1"``; ``""``: none)."""
        lo = "" if self.low is None else f"{self.low:g} {'<' if self.low_open else '<='} "
        hi = "" if self.high is None else f" {'<' if self.high_open else '<='} {self.high:g}"
        if not lo and not hi:
            return ""
        if not lo:  # only an upper bound: "x <= 1"
            return f"{self.name}{hi}"
        if not hi:  # only a lower bound, written "x > 0"
            return f"{self.name} {'>' if self.low_open else '>='} {self.low:g}"
        return f"{lo}{self.name}{hi}"

    def range_problem(self, value: float) -> str:
        """Why ``value`` is outside the declared range (one line), or ``""`` if it is inside."""
        v = float(value)
        below = self.low is not None and (v <= self.low if self.low_open else v < self.low)
        above = self.high is not None and (v >= self.high if self.high_open else v > self.high)
        if not (below or above or math.isnan(v)):
            return ""
        return (
            f"{self.name} = {v:g} is outside its physical range {self.range_text()} ({self.unit})"
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (with ``range`` if one is declared)."""
        d: dict[str, Any] = {
            "name": self.name, "value": self.value, "unit": self.unit, "doc": self.doc,
        }  # fmt: skip
        if self.range_text():
            d["range"] = self.range_text()
        return d


@dataclass(frozen=True)
class EconomicCost:
    """A plant's economic stage cost ``l_e(x, u)``: higher is better, score units per step.

    Written once like the right-hand side, ``fn(x, u, p, m) -> one scalar expression`` (``x[0]``
    the first state, ``p.V`` a parameter, ``m`` the math namespace); the numpy and CasADi forms
    come from it (:meth:`PlantDefinition.economic_function`). It scores the state a step
    *produces* with the input that produced it (see :mod:`plantsim.rewards`). Define ``fn``
    at module level: the definition is pickled into worker processes.

    Attributes:
        fn: ``fn(x, u, p, m)``; must be traceable by CasADi (no branching on values).
        unit: what one unit of ``l_e`` is (e.g. ``"score units per step (100 per mol)"``).
        doc: what it measures, in words.
        citation: where it comes from.
        vertex_minimum: True only if ``l_e`` is concave in ``x`` for every ``u`` and concave in
            ``u`` for every ``x`` (e.g. linear, or bilinear such as ``D c_B``): then its minimum
            over a polytope times ``U`` is at a pair of vertices and
            :func:`plantsim.rewards.check_objective` is exact.
    """

    fn: Callable[[Any, Any, Any, Any], Any] = field(repr=False)
    unit: str = "score units per step"
    doc: str = ""
    citation: str = ""
    vertex_minimum: bool = False

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise PlantError(f"EconomicCost.fn must be callable, got {self.fn!r}")


@dataclass(frozen=True)
class ZoneSpec:
    """A plant's operating zone: a box in the states (``None``: unbounded on that side).

    The ``zone`` objective takes its box from here when its config gives none; the
    ``economic-zone`` objective also its weight (``l_z = -weight · dist(x', zone)²`` in the
    states' own units, as the paper's ``-300 (T - 352)²``).

    Attributes:
        low: lower bound per state (state units) or ``None``.
        high: upper bound per state (state units) or ``None``.
        weight: score units per squared state unit of the economic-zone penalty.
        doc: what the zone is for.
    """

    low: tuple[float | None, ...]
    high: tuple[float | None, ...]
    weight: float = 1.0
    doc: str = ""

    def __post_init__(self) -> None:
        lo, hi = tuple(self.low), tuple(self.high)
        if len(lo) != len(hi):
            raise PlantError(f"ZoneSpec: low has {len(lo)} entries, high {len(hi)}")
        for a, b in zip(lo, hi, strict=True):
            if a is not None and b is not None and float(a) > float(b):
                raise PlantError(f"ZoneSpec: empty zone, low {a} > high {b}")
        if not (math.isfinite(self.weight) and self.weight >= 0.0):
            raise PlantError(f"ZoneSpec.weight must be finite and >= 0, got {self.weight}")
        object.__setattr__(self, "low", tuple(None if a is None else float(a) for a in lo))
        object.__setattr__(self, "high", tuple(None if b is None else float(b) for b in hi))

    def contains(self, x: ArrayLike) -> NDArray[np.bool_]:
        """Whether each row of ``x`` ``(n, n_x)`` lies in the zone."""
        xa = np.atleast_2d(np.asarray(x, dtype=np.float64))
        lo = np.array([-np.inf if a is None else a for a in self.low])
        hi = np.array([np.inf if b is None else b for b in self.high])
        return np.all((xa >= lo) & (xa <= hi), axis=1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"low": list(self.low), "high": list(self.high), "weight": self.weight,
                "doc": self.doc}  # fmt: skip


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"))


@dataclass(frozen=True)
class PlantDefinition:
    """A plant ``dx/dt = rhs(x, u, w)`` written once; see the module docstring.

    Attributes:
        name: registry name of the plant (e.g. ``"cstr"``).
        spec: names, units, boxes ``X``, ``U``, ``W`` and the sampling time ``dt`` (min).
        parameters: the physical constants, in definition order (the order of the ``p``
            vector of :meth:`casadi_function`).
        rhs: ``rhs(x, u, w, p, m)``, returning ``dx/dt`` (state units per min).
        citation: where the equations and constants come from.
        doc: a short description.
        set_settings: what the invariant-set computation of this plant needs on top of a preset,
            ``{"cis": {...}, "fit": {...}}`` (fields of ``CISConfig`` / ``FitConfig``); the
            ``plantsim sets compute`` command applies them to its preset (and records them);
            without ``fit`` settings it fits adaptively (``FitConfig.adaptive``).
        economic: the economic stage cost (:class:`EconomicCost`) of the economic objectives
            and of ``L_e``; None: the plant has none (the objectives study then refuses to run).
        zone: the operating zone (:class:`ZoneSpec`) of the zone objectives; None: none.
        defaults: the commands' per-plant defaults
            (:class:`~plantsim.plants.defaults.PlantDefaults`: LQR weights and operating point,
            demo initial states, default FMU, set model).

    Raises:
        PlantError: empty name, duplicate parameter names, or ``rhs`` fails on CasADi symbols
            or returns other than ``n_x`` scalar expressions.
    """

    name: str
    spec: PlantSpec
    parameters: tuple[Parameter, ...]
    rhs: RHS = field(repr=False)
    citation: str = ""
    doc: str = ""
    set_settings: dict[str, dict[str, Any]] = field(default_factory=dict, compare=False)
    economic: EconomicCost | None = field(default=None, compare=False)
    zone: ZoneSpec | None = field(default=None, compare=False)
    defaults: PlantDefaults = field(default_factory=PlantDefaults, compare=False)
    _cache: dict[Any, Any] = field(
        default_factory=dict, init=False, repr=False, compare=False, hash=False
    )

    def __post_init__(self) -> None:
        if not (isinstance(self.name, str) and self.name):
            raise PlantError(f"plant name must be a non-empty string, got {self.name!r}")
        if not isinstance(self.spec, PlantSpec):
            raise PlantError(f"plant {self.name!r}: spec must be a PlantSpec, got {self.spec!r}")
        params = tuple(self.parameters)
        for prm in params:
            if not isinstance(prm, Parameter):
                raise PlantError(f"plant {self.name!r}: {prm!r} is not a Parameter")
        names = [prm.name for prm in params]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise PlantError(f"plant {self.name!r}: duplicate parameter names {dup}")
        object.__setattr__(self, "parameters", params)
        bad = sorted(set(self.set_settings) - {"cis", "fit"})
        if bad:
            raise PlantError(
                f"plant {self.name!r}: set_settings has {bad}; allowed keys are 'cis' and 'fit'"
            )
        if not callable(self.rhs):
            raise PlantError(f"plant {self.name!r}: rhs must be callable, got {self.rhs!r}")
        if self.economic is not None and not isinstance(self.economic, EconomicCost):
            raise PlantError(
                f"plant {self.name!r}: economic must be an EconomicCost, got {self.economic!r}"
            )
        if self.zone is not None:
            if not isinstance(self.zone, ZoneSpec):
                raise PlantError(f"plant {self.name!r}: zone must be a ZoneSpec, got {self.zone!r}")
            if len(self.zone.low) != self.spec.n_x:
                raise PlantError(
                    f"plant {self.name!r}: the zone has {len(self.zone.low)} bounds, the plant "
                    f"{self.spec.n_x} states {self.spec.state_names}"
                )
        if not isinstance(self.defaults, PlantDefaults):
            raise PlantError(
                f"plant {self.name!r}: defaults must be a PlantDefaults, got {self.defaults!r}"
            )
        self.defaults.check(self.spec)
        derived.symbolic(self)  # trace once now: a broken rhs fails at definition, not at first use
        if self.economic is not None:
            derived.economic_symbolic(self)  # likewise a broken economic cost

    def __getstate__(self) -> dict[str, Any]:
        # the cache holds compiled CasADi/interval functions: rebuilt on demand, never pickled
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # ---- parameters
    @property
    def parameter_names(self) -> tuple[str, ...]:
        """Parameter names in definition order."""
        return tuple(prm.name for prm in self.parameters)

    @property
    def parameter_values(self) -> NDArray[np.float64]:
        """Parameter values in definition order, shape ``(n_p,)``."""
        return np.array([prm.value for prm in self.parameters], dtype=np.float64)

    @property
    def p(self) -> ParameterValues:
        """Parameter values by attribute (floats)."""
        return ParameterValues({prm.name: prm.value for prm in self.parameters})

    def with_parameters(self, **overrides: float) -> PlantDefinition:
        """A copy with some parameter values replaced (``defn.with_parameters(UA=4e4)``).

        Raises:
            PlantError: an unknown parameter name (the message lists the valid ones), a
                non-finite value or one outside the parameter's declared range.
        """
        valid = self.parameter_names
        unknown = [k for k in overrides if k not in valid]
        if unknown:
            raise PlantError(
                f"plant {self.name!r} has no parameter {unknown[0]!r}; valid names: "
                f"{', '.join(valid)}"
            )
        params = tuple(
            replace(prm, value=overrides[prm.name]) if prm.name in overrides else prm
            for prm in self.parameters
        )
        return replace(self, parameters=params)

    # ---- derived forms (plantsim.plants.derived): CasADi
    def casadi_rhs(self, x: Any, u: Any, w: Any) -> Any:
        """``dx/dt`` on CasADi symbols (SX or MX) of shapes ``(n_x,1), (n_u,1), (n_w,1)``, with the
        parameter values as constants; shape ``(n_x, 1)``. Plugs into
        ``CasadiModel(spec, defn.casadi_rhs)``."""
        return derived.casadi_rhs(self, x, u, w)

    def casadi_function(self) -> ca.Function:
        """``ca.Function("rhs", [x, u, w, p], [xdot])`` (SX) with ``p`` the parameter vector in
        definition order (:attr:`parameter_names`); input names ``x, u, w, p``, output ``xdot``."""
        return derived.casadi_function(self)

    def jacobian_function(self) -> ca.Function:
        """``ca.Function("rhs_jacobian", [x, u, w], [A, B, E])`` (SX, parameter values as
        constants, dense outputs): ``A = ∂f/∂x``, ``B = ∂f/∂u``, ``E = ∂f/∂w``."""
        return derived.jacobian_function(self)

    def casadi_model(self, **tolerances: Any) -> Any:
        """The plant as a :class:`plantsim.model.CasadiModel` on :attr:`spec` (cached per
        tolerances).

        Args:
            **tolerances: fields of :class:`plantsim.model.IntegratorSettings` (``reltol``,
                ``abstol``, ``max_num_steps``); an unknown name raises ``ConfigError``.
        """
        return derived.casadi_model(self, **tolerances)

    # ---- numpy forms
    def numpy_rhs(
        self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """``dx/dt`` for a batch: ``x`` ``(n, n_x)``, ``u`` ``(n, n_u)`` or ``(n_u,)``, ``w``
        ``(n, n_w)``, ``(n_w,)`` or None (zeros); returns ``(n, n_x)`` (``(n_x,)`` for one
        ``x`` of shape ``(n_x,)``)."""
        return derived.numpy_rhs(self, x, u, w)

    def jacobians(
        self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(∂f/∂x, ∂f/∂u, ∂f/∂w)`` at a batch of points: shapes ``(n, n_x, n_x)``,
        ``(n, n_x, n_u)``, ``(n, n_x, n_w)`` (without the leading ``n`` for one point)."""
        return derived.jacobians(self, x, u, w)

    # ---- invariant sets and the sound check
    def interval_jacobian(self) -> IntervalFunction:
        """The Jacobian function (:meth:`jacobian_function`) compiled for interval evaluation."""
        return derived.interval_jacobian(self)

    def enclosure_model(self) -> DerivedEnclosureModel:
        """The plant as an :class:`plantsim.invariance.EnclosureModel` with automatically derived
        (interval) Jacobian bounds, for :func:`plantsim.invariance.compute_invariant_set`."""
        return derived.enclosure_model(self)

    def disturbance_jacobian_function(self) -> ca.Function:
        """``ca.Function("rhs_dw", [x, u, w], [E])`` (SX, dense): ``E = ∂f/∂w``."""
        return derived.disturbance_jacobian_function(self)

    def second_derivative_function(self) -> ca.Function:
        """``ca.Function("rhs_second", [x, u, w], [Hx, Hw])`` (SX, dense): the derivatives of
        ``A = ∂f/∂x`` — ``Hx[i * n_x + j, k] = ∂A_ij/∂x_k`` (shape ``(n_x², n_x)``) and
        ``Hw[i * n_x + j, l] = ∂A_ij/∂w_l`` (``(n_x², n_w)``)."""
        return derived.second_derivative_function(self)

    def interval_second_derivatives(self) -> IntervalFunction:
        """``∂f/∂w`` and the second derivatives (:meth:`disturbance_jacobian_function`,
        :meth:`second_derivative_function`) as one function ``(x, u, w) -> (E, Hx, Hw)``
        compiled for interval evaluation (:mod:`plantsim.plants.intervals`)."""
        return derived.interval_second_derivatives(self)

    def sensitivity_model(self) -> DerivedSensitivityModel:
        """The plant as the robust sound check's model (a ``SensitivityModel`` of
        :mod:`controllers.safety`): :meth:`enclosure_model` plus point Jacobians, the spread of
        ``∂f/∂w`` and second-derivative bounds, all derived from the equations."""
        return derived.sensitivity_model(self)

    # ---- economics
    def economic_numpy(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """``l_e`` per row of states ``x`` ``(n, n_x)`` and inputs ``u`` ``(n, n_u)`` or
        ``(n_u,)``: shape ``(n,)``.

        Raises:
            PlantError: the plant has no economic cost.
        """
        return derived.economic_numpy(self, x, u)

    def economic_casadi(self, x: Any, u: Any) -> Any:
        """``l_e`` of CasADi column vectors ``x`` ``(n_x, 1)``, ``u`` ``(n_u, 1)`` (SX or MX)."""
        return derived.economic_casadi(self, x, u)

    def economic_function(self) -> DefinitionEconomic:
        """The economic cost as an ``l_e`` of :mod:`plantsim.rewards` (batched numpy call,
        ``symbolic(x, u)``, ``vertex_minimum``).

        Raises:
            PlantError: the plant has no economic cost (the message says how to give one).
        """
        return derived.economic_function(self)

    # ---- identity
    def equations_hash(self) -> str:
        """SHA-256 of the printed SX expression of ``dx/dt`` with *symbolic* parameters: changes
        when an equation is edited, not when a parameter value is (stable for a given CasADi
        version)."""
        h = self._cache.get("equations_hash")
        if h is None:
            h = hashlib.sha256(str(derived.symbolic(self)["xdot_p"]).encode()).hexdigest()
            self._cache["equations_hash"] = h
        return h

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (the ``rhs`` appears as the hash of its equations)."""
        return {
            "name": self.name,
            "spec": self.spec.to_dict(),
            "parameters": [prm.to_dict() for prm in self.parameters],
            "equations_hash": self.equations_hash(),
            "citation": self.citation,
            "doc": self.doc,
        }

    def model_hash(self) -> str:
        """SHA-256 of what the physics depends on: name, spec, parameters (name, value, unit) and
        the equations (:meth:`equations_hash`); not the citation or docs."""
        key = {
            "name": self.name,
            "spec": self.spec.to_dict(),
            "parameters": [[prm.name, prm.value, prm.unit] for prm in self.parameters],
            "equations": self.equations_hash(),
        }
        return hashlib.sha256(_canonical(key).encode()).hexdigest()
