"""A plant written once: :class:`PlantDefinition` and everything derived from its equations.

A plant is its :class:`~plantsim.spec.PlantSpec` (names, units, boxes, ``dt``), its named
physical constants (:class:`Parameter`) and one right-hand side function

    ``rhs(x, u, w, p, m) -> sequence of n_x expressions``  (``dx/dt`` in state units per min)

where ``x``, ``u``, ``w`` are indexable sequences of scalars (``x[0]`` is the first state: a
numpy array of shape ``(n,)`` for a batch, or a CasADi SX scalar), ``p`` gives the parameter
values by attribute (``p.UA``: floats, or SX symbols for :meth:`PlantDefinition.casadi_function`)
and ``m`` is a math namespace (:data:`NUMPY_MATH` or :data:`CASADI_MATH`: ``m.exp``, ``m.log``,
``m.sqrt``, ``m.sin``, ``m.cos``, ``m.tan``, ``m.tanh``, ``m.sinh``, ``m.cosh``, ``m.atan``,
``m.power``, ``m.fabs``, ``m.fmin``, ``m.fmax``, ``m.expm1``, ``m.log1p``, ``m.pi``). ``w`` is the
additive disturbance as a deviation (zero = nominal). The function must be traceable by CasADi:
no Python branching on state, input, disturbance *or parameter* values.

Derived from it, built on first use and cached:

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
  check needs (:class:`DerivedSensitivityModel`): point Jacobians, the spread of ``∂f/∂w`` and
  bounds of the second derivatives ``∂²f/∂x∂x`` and ``∂²f/∂x∂w`` over boxes, all by interval
  evaluation of SX expression graphs (:meth:`~PlantDefinition.interval_second_derivatives`);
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
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import PlantError
from plantsim.plants.intervals import IntervalFunction
from plantsim.spec import PlantSpec, SpecError

__all__ = [
    "CASADI_MATH",
    "NUMPY_MATH",
    "DefinitionEconomic",
    "DerivedEnclosureModel",
    "DerivedSensitivityModel",
    "EconomicCost",
    "Parameter",
    "ParameterValues",
    "PlantDefinition",
    "PlantError",
    "RHS",
    "ZoneSpec",
]

RHS = Callable[[Any, Any, Any, Any, Any], Sequence[Any]]
"""``rhs(x, u, w, p, m) -> sequence of n_x expressions`` (see the module docstring)."""


_MATH_NAMES = (
    "exp",
    "log",
    "sqrt",
    "sin",
    "cos",
    "tan",
    "tanh",
    "sinh",
    "cosh",
    "atan",
    "power",
    "fabs",
    "fmin",
    "fmax",
    "expm1",
    "log1p",
)

NUMPY_MATH = SimpleNamespace(
    **{n: getattr(np, "arctan" if n == "atan" else n) for n in _MATH_NAMES}, pi=math.pi
)
"""The math namespace ``m`` for numpy evaluation."""

CASADI_MATH = SimpleNamespace(**{n: getattr(ca, n) for n in _MATH_NAMES}, pi=math.pi)
"""The math namespace ``m`` for CasADi (SX) evaluation; same names as :data:`NUMPY_MATH`."""


@dataclass(frozen=True)
class Parameter:
    """A named physical constant of a plant.

    Attributes:
        name: a Python identifier (how ``rhs`` reads it: ``p.<name>``).
        value: its value (finite float).
        unit: its unit (e.g. ``"J/(min K)"``; ``"-"`` if dimensionless).
        doc: what it is.
    """

    name: str
    value: float
    unit: str
    doc: str = ""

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

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"name": self.name, "value": self.value, "unit": self.unit, "doc": self.doc}


class ParameterValues:
    """Parameter values by attribute (``p.UA``); an unknown name raises ``AttributeError``
    listing the valid ones."""

    def __init__(self, values: Mapping[str, Any]) -> None:
        self.__dict__.update(values)
        object.__setattr__(self, "_names", tuple(values))

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__"):
            raise AttributeError(name)
        raise AttributeError(
            f"unknown parameter {name!r}; this plant has: {', '.join(self.__dict__['_names'])}"
        )

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("parameter values are read-only")

    def __repr__(self) -> str:
        inner = ", ".join(f"{k}={self.__dict__[k]!r}" for k in self.__dict__["_names"])
        return f"ParameterValues({inner})"


@dataclass(frozen=True)
class EconomicCost:
    """A plant's economic stage cost ``l_e(x, u)``: higher is better, score units per step.

    Written once like the right-hand side, ``fn(x, u, p, m) -> one scalar expression`` (``x[0]``
    the first state, ``p.V`` a parameter, ``m`` the math namespace); the numpy and CasADi forms
    come from it (:meth:`PlantDefinition.economic_function`). It scores the state a step
    *produces* with the input that produced it (see :mod:`plantsim.objectives`). Define ``fn``
    at module level: the definition is pickled into worker processes.

    Attributes:
        fn: ``fn(x, u, p, m)``; must be traceable by CasADi (no branching on values).
        unit: what one unit of ``l_e`` is (e.g. ``"score units per step (100 per mol)"``).
        doc: what it measures, in words.
        citation: where it comes from.
        vertex_minimum: True only if ``l_e`` is concave in ``x`` for every ``u`` and concave in
            ``u`` for every ``x`` (e.g. linear, or bilinear such as ``D c_B``): then its minimum
            over a polytope times ``U`` is at a pair of vertices and
            :func:`plantsim.objectives.check_objective` is exact.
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
            ``plantsim sets compute`` command applies them to its preset (and records them).
        economic: the economic stage cost (:class:`EconomicCost`) of the economic objectives
            and of ``L_e``; None: the plant has none (the objectives study then refuses to run).
        zone: the operating zone (:class:`ZoneSpec`) of the zone objectives; None: none.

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
        self._symbolic()  # trace once now: a broken rhs fails at definition, not at first use
        if self.economic is not None:
            self._economic_symbolic()  # likewise a broken economic cost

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
            PlantError: an unknown parameter name (the message lists the valid ones) or a
                non-finite value.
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

    # ---- symbolic forms
    def _symbolic(self) -> dict[str, Any]:
        """SX symbols and expressions: ``xdot_p`` with symbolic parameters, ``xdot`` with the
        parameter values substituted as constants (smaller graphs for evaluation)."""
        hit = self._cache.get("symbolic")
        if hit is not None:
            return hit
        spec = self.spec
        x = ca.SX.sym("x", spec.n_x)
        u = ca.SX.sym("u", spec.n_u)
        w = ca.SX.sym("w", spec.n_w)
        psyms = [ca.SX.sym(prm.name) for prm in self.parameters]
        pvec = ca.vertcat(*psyms) if psyms else ca.SX(0, 1)
        xdot_p = self._trace(
            x, u, w, ParameterValues(dict(zip(self.parameter_names, psyms, strict=True)))
        )
        xdot = self._trace(x, u, w, self.p)
        out = {"x": x, "u": u, "w": w, "p": pvec, "xdot_p": xdot_p, "xdot": xdot}
        self._cache["symbolic"] = out
        return out

    def _trace(self, x: Any, u: Any, w: Any, p: ParameterValues) -> Any:
        n_x = self.spec.n_x
        try:
            res = self.rhs(x, u, w, p, CASADI_MATH)
            items = list(res) if not isinstance(res, (ca.SX, ca.MX, ca.DM)) else None
            if items is None:  # a column returned as one SX
                items = [res[i] for i in range(res.numel())]
            exprs = [ca.SX(e) for e in items]
        except (AttributeError, TypeError, RuntimeError, NotImplementedError) as e:
            raise PlantError(
                f"plant {self.name!r}: rhs(x, u, w, p, m) failed on CasADi symbols (it must not "
                f"branch on values and may only use m.{', m.'.join(_MATH_NAMES)}): {e}"
            ) from e
        if len(exprs) != n_x or any(e.shape != (1, 1) for e in exprs):
            shapes = [e.shape for e in exprs]
            raise PlantError(
                f"plant {self.name!r}: rhs must return {n_x} scalar expressions (one per state "
                f"{self.spec.state_names}), got {len(exprs)} of shapes {shapes}"
            )
        return ca.vertcat(*exprs)

    def casadi_rhs(self, x: Any, u: Any, w: Any) -> Any:
        """``dx/dt`` on CasADi symbols (SX or MX) of shapes ``(n_x,1), (n_u,1), (n_w,1)``, with the
        parameter values as constants; shape ``(n_x, 1)``. Plugs into
        ``CasadiModel(spec, defn.casadi_rhs)``."""
        f = self._cache.get("casadi_rhs_fn")
        if f is None:
            s = self._symbolic()
            f = ca.Function("rhs", [s["x"], s["u"], s["w"]], [s["xdot"]])
            self._cache["casadi_rhs_fn"] = f
        if isinstance(x, ca.SX) and isinstance(u, ca.SX) and isinstance(w, ca.SX):
            return self._trace(x, u, w, self.p)
        return f(x, u, w)

    def casadi_function(self) -> ca.Function:
        """``ca.Function("rhs", [x, u, w, p], [xdot])`` (SX) with ``p`` the parameter vector in
        definition order (:attr:`parameter_names`); input names ``x, u, w, p``, output ``xdot``."""
        f = self._cache.get("casadi_function")
        if f is None:
            s = self._symbolic()
            f = ca.Function(
                "rhs",
                [s["x"], s["u"], s["w"], s["p"]],
                [s["xdot_p"]],
                ["x", "u", "w", "p"],
                ["xdot"],
            )
            self._cache["casadi_function"] = f
        return f

    def jacobian_function(self) -> ca.Function:
        """``ca.Function("rhs_jacobian", [x, u, w], [A, B, E])`` (SX, parameter values as
        constants, dense outputs): ``A = ∂f/∂x``, ``B = ∂f/∂u``, ``E = ∂f/∂w``."""
        f = self._cache.get("jacobian_function")
        if f is None:
            s = self._symbolic()
            x, u, w, xdot = s["x"], s["u"], s["w"], s["xdot"]
            f = ca.Function(
                "rhs_jacobian",
                [x, u, w],
                [ca.densify(ca.jacobian(xdot, v)) for v in (x, u, w)],
                ["x", "u", "w"],
                ["A", "B", "E"],
            )
            self._cache["jacobian_function"] = f
        return f

    def casadi_model(self, **tolerances: Any) -> Any:
        """The plant as a :class:`plantsim.model.CasadiModel` on :attr:`spec` (cached per
        tolerances).

        Args:
            **tolerances: fields of :class:`plantsim.model.IntegratorSettings` (``reltol``,
                ``abstol``, ``max_num_steps``); an unknown name raises ``ConfigError``.
        """
        from plantsim.config import from_dict
        from plantsim.model import CasadiModel, IntegratorSettings

        key = ("casadi_model", tuple(sorted(tolerances.items())))
        m = self._cache.get(key)
        if m is None:
            settings = from_dict(IntegratorSettings, dict(tolerances))
            m = CasadiModel(self.spec, self.casadi_rhs, settings=settings)
            self._cache[key] = m
        return m

    # ---- numpy forms
    def _batch(
        self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], bool]:
        spec = self.spec
        xa = np.asarray(x, dtype=np.float64)
        single = xa.ndim == 1
        xa = np.atleast_2d(xa)
        if xa.ndim != 2 or xa.shape[1] != spec.n_x:
            raise SpecError(
                f"{self.name}: x must have shape (n, {spec.n_x}) or ({spec.n_x},) for "
                f"{spec.state_names}, got {np.shape(x)}"
            )
        n = xa.shape[0]

        def other(v: ArrayLike | None, k: int, names: tuple[str, ...], what: str) -> Any:
            if v is None:
                return np.zeros((n, k))
            a = np.asarray(v, dtype=np.float64)
            if a.shape not in ((k,), (n, k)) or (single and a.ndim == 2 and n != 1):
                raise SpecError(
                    f"{self.name}: {what} must have shape ({n}, {k}) or ({k},) for {names}, "
                    f"got {a.shape}"
                )
            return np.broadcast_to(a, (n, k))

        ua = other(u, spec.n_u, spec.input_names, "u")
        wa = other(w, spec.n_w, spec.disturbance_names, "w")
        return xa, ua, wa, single

    def numpy_rhs(
        self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """``dx/dt`` for a batch: ``x`` ``(n, n_x)``, ``u`` ``(n, n_u)`` or ``(n_u,)``, ``w``
        ``(n, n_w)``, ``(n_w,)`` or None (zeros); returns ``(n, n_x)`` (``(n_x,)`` for one
        ``x`` of shape ``(n_x,)``)."""
        xa, ua, wa, single = self._batch(x, u, w)
        cols = self.rhs(xa.T, ua.T, wa.T, self._cached_p(), NUMPY_MATH)
        out = np.empty(xa.shape)
        if len(cols) != xa.shape[1]:
            raise PlantError(
                f"plant {self.name!r}: numpy rhs returned {len(cols)} expressions, "
                f"expected {xa.shape[1]}"
            )
        for i, c in enumerate(cols):
            out[:, i] = c
        return out[0] if single else out

    def _cached_p(self) -> ParameterValues:
        p = self._cache.get("p")
        if p is None:
            p = self.p
            self._cache["p"] = p
        return p

    def jacobians(
        self, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """``(∂f/∂x, ∂f/∂u, ∂f/∂w)`` at a batch of points: shapes ``(n, n_x, n_x)``,
        ``(n, n_x, n_u)``, ``(n, n_x, n_w)`` (without the leading ``n`` for one point)."""
        xa, ua, wa, single = self._batch(x, u, w)
        n = xa.shape[0]
        res = self.jacobian_function()(xa.T, np.ascontiguousarray(ua.T), np.ascontiguousarray(wa.T))
        out = []
        for r in res:
            a = r.full()  # (n_x, n * k): the blocks of the points side by side
            k = a.shape[1] // n
            out.append(a.reshape(a.shape[0], n, k).transpose(1, 0, 2).copy())
        if single:
            return out[0][0], out[1][0], out[2][0]
        return out[0], out[1], out[2]

    # ---- invariant sets
    def interval_jacobian(self) -> IntervalFunction:
        """The Jacobian function (:meth:`jacobian_function`) compiled for interval evaluation."""
        f = self._cache.get("interval_jacobian")
        if f is None:
            f = IntervalFunction(self.jacobian_function())
            self._cache["interval_jacobian"] = f
        return f

    def enclosure_model(self) -> DerivedEnclosureModel:
        """The plant as an :class:`plantsim.invariance.EnclosureModel` with automatically derived
        (interval) Jacobian bounds, for :func:`plantsim.invariance.compute_invariant_set`."""
        m = self._cache.get("enclosure_model")
        if m is None:
            m = DerivedEnclosureModel(self)
            self._cache["enclosure_model"] = m
        return m

    def disturbance_jacobian_function(self) -> ca.Function:
        """``ca.Function("rhs_dw", [x, u, w], [E])`` (SX, dense): ``E = ∂f/∂w``."""
        f = self._cache.get("disturbance_jacobian_function")
        if f is None:
            s = self._symbolic()
            f = ca.Function(
                "rhs_dw", [s["x"], s["u"], s["w"]], [ca.densify(ca.jacobian(s["xdot"], s["w"]))],
                ["x", "u", "w"], ["E"],
            )  # fmt: skip
            self._cache["disturbance_jacobian_function"] = f
        return f

    def second_derivative_function(self) -> ca.Function:
        """``ca.Function("rhs_second", [x, u, w], [Hx, Hw])`` (SX, dense): the derivatives of
        ``A = ∂f/∂x`` — ``Hx[i * n_x + j, k] = ∂A_ij/∂x_k`` (shape ``(n_x², n_x)``) and
        ``Hw[i * n_x + j, l] = ∂A_ij/∂w_l`` (``(n_x², n_w)``)."""
        f = self._cache.get("second_derivative_function")
        if f is None:
            s = self._symbolic()
            x, u, w, xdot = s["x"], s["u"], s["w"], s["xdot"]
            A = ca.jacobian(xdot, x)
            n_x = self.spec.n_x
            entries = ca.vertcat(*[A[i, j] for i in range(n_x) for j in range(n_x)])
            f = ca.Function(
                "rhs_second", [x, u, w],
                [ca.densify(ca.jacobian(entries, x)), ca.densify(ca.jacobian(entries, w))],
                ["x", "u", "w"], ["Hx", "Hw"],
            )  # fmt: skip
            self._cache["second_derivative_function"] = f
        return f

    def interval_second_derivatives(self) -> IntervalFunction:
        """``∂f/∂w`` and the second derivatives (:meth:`disturbance_jacobian_function`,
        :meth:`second_derivative_function`) as one function ``(x, u, w) -> (E, Hx, Hw)``
        compiled for interval evaluation (:mod:`plantsim.plants.intervals`)."""
        f = self._cache.get("interval_second_derivatives")
        if f is None:
            s = self._symbolic()
            x, u, w = s["x"], s["u"], s["w"]
            E = self.disturbance_jacobian_function()(x, u, w)
            Hx, Hw = self.second_derivative_function()(x, u, w)
            g = ca.Function("rhs_dw_second", [x, u, w], [E, Hx, Hw], ["x", "u", "w"],
                            ["E", "Hx", "Hw"])  # fmt: skip
            f = IntervalFunction(g)
            self._cache["interval_second_derivatives"] = f
        return f

    def sensitivity_model(self) -> DerivedSensitivityModel:
        """The plant as the robust sound check's model (a ``SensitivityModel`` of
        :mod:`controllers.safety`): :meth:`enclosure_model` plus point Jacobians, the spread of
        ``∂f/∂w`` and second-derivative bounds, all derived from the equations."""
        m = self._cache.get("sensitivity_model")
        if m is None:
            m = DerivedSensitivityModel(self)
            self._cache["sensitivity_model"] = m
        return m

    # ---- economics
    def _economic_symbolic(self) -> Any:
        hit = self._cache.get("economic_symbolic")
        if hit is not None:
            return hit
        s = self._symbolic()
        expr = self._trace_economic(s["x"], s["u"])
        fun = ca.Function("economic", [s["x"], s["u"]], [expr], ["x", "u"], ["l_e"])
        self._cache["economic_symbolic"] = fun
        return fun

    def _trace_economic(self, x: Any, u: Any) -> Any:
        if self.economic is None:
            raise PlantError(f"plant {self.name!r} has no economic stage cost")
        try:
            e = self.economic.fn(x, u, self.p, CASADI_MATH)
            if isinstance(e, (list, tuple)):
                raise PlantError(
                    f"plant {self.name!r}: the economic cost must return one scalar expression, "
                    f"got a sequence of {len(e)}"
                )
            if isinstance(e, (int, float)):
                e = (ca.SX if isinstance(x, ca.SX) else ca.MX)(float(e))
            out = ca.SX(e) if isinstance(x, ca.SX) else e
        except (AttributeError, TypeError, RuntimeError, NotImplementedError) as err:
            raise PlantError(
                f"plant {self.name!r}: the economic cost fn(x, u, p, m) failed on CasADi symbols "
                f"(it must not branch on values): {err}"
            ) from err
        if not hasattr(out, "shape") or tuple(out.shape) != (1, 1):
            raise PlantError(
                f"plant {self.name!r}: the economic cost must return one scalar expression, got "
                f"{out!r}"
            )
        return out

    def economic_numpy(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        """``l_e`` per row of states ``x`` ``(n, n_x)`` and inputs ``u`` ``(n, n_u)`` or
        ``(n_u,)``: shape ``(n,)``.

        Raises:
            PlantError: the plant has no economic cost.
        """
        if self.economic is None:
            raise PlantError(f"plant {self.name!r} has no economic stage cost")
        xa, ua, _, _ = self._batch(np.atleast_2d(np.asarray(x, dtype=np.float64)), u, None)
        out = self.economic.fn(xa.T, ua.T, self._cached_p(), NUMPY_MATH)
        return np.broadcast_to(np.asarray(out, dtype=np.float64), (xa.shape[0],)).copy()

    def economic_casadi(self, x: Any, u: Any) -> Any:
        """``l_e`` of CasADi column vectors ``x`` ``(n_x, 1)``, ``u`` ``(n_u, 1)`` (SX or MX)."""
        if isinstance(x, ca.SX) and isinstance(u, ca.SX):
            return self._trace_economic(x, u)
        return self._economic_symbolic()(x, u)

    def economic_function(self) -> DefinitionEconomic:
        """The economic cost as an ``l_e`` of :mod:`plantsim.objectives` (batched numpy call,
        ``symbolic(x, u)``, ``vertex_minimum``).

        Raises:
            PlantError: the plant has no economic cost (the message says how to give one).
        """
        if self.economic is None:
            raise PlantError(
                f"plant {self.name!r} has no economic stage cost: give its PlantDefinition an "
                "economic=EconomicCost(fn=...) (plantsim.plants.base)"
            )
        return DefinitionEconomic(self)

    # ---- identity
    def equations_hash(self) -> str:
        """SHA-256 of the printed SX expression of ``dx/dt`` with *symbolic* parameters: changes
        when an equation is edited, not when a parameter value is (stable for a given CasADi
        version)."""
        h = self._cache.get("equations_hash")
        if h is None:
            h = hashlib.sha256(str(self._symbolic()["xdot_p"]).encode()).hexdigest()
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


@dataclass(frozen=True, eq=False)
class DerivedEnclosureModel:
    """A :class:`PlantDefinition` as an :class:`plantsim.invariance.EnclosureModel`.

    ``jacobian_bounds`` evaluates the SX graph of ``(∂f/∂x, ∂f/∂u, ∂f/∂w)`` in interval
    arithmetic over each box (:class:`~plantsim.plants.intervals.IntervalFunction`): sound with
    outward rounding, ``[-inf, inf]`` where the Jacobian is undefined somewhere in the box (the
    pair is then rejected). Bounds can be looser than exact ranges where a variable occurs
    several times in one entry.

    Attributes:
        definition: the plant.
        spec: ``definition.spec``.
    """

    definition: PlantDefinition
    spec: PlantSpec = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "spec", self.definition.spec)
        object.__setattr__(self, "_ifun", self.definition.interval_jacobian())

    def __reduce__(self) -> tuple[Any, ...]:
        return (DerivedEnclosureModel, (self.definition,))

    def rhs(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``F(x, u, w)`` for batches of shapes ``(n, n_x)``, ``(n, n_u)``, ``(n, n_w)``."""
        return self.definition.numpy_rhs(x, u, w)

    def jacobian_bounds(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u_lo: NDArray[np.float64],
        u_hi: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> Any:
        """Interval bounds of the Jacobians over the boxes (batches of shape ``(n, ·)``), as a
        :class:`plantsim.invariance.JacobianBounds`."""
        from plantsim.invariance import JacobianBounds

        (jxl, jxh), (jul, juh), (jwl, jwh) = self._ifun([x_lo, u_lo, w_lo], [x_hi, u_hi, w_hi])
        ju = np.maximum(np.abs(jul), np.abs(juh))
        jw = np.maximum(np.abs(jwl), np.abs(jwh))
        return JacobianBounds(jxl, jxh, ju, jw)

    def to_dict(self) -> dict[str, Any]:
        """Identity for set hashes: plant name, parameter values, equations, and that the
        Jacobian bounds are the derived interval ones (so such sets never pass for sets computed
        with hand-derived bounds)."""
        d = self.definition
        return {
            "model": d.name,
            "params": {prm.name: prm.value for prm in d.parameters},
            "equations_hash": d.equations_hash(),
            "jacobian_bounds": "interval",
        }


@dataclass(frozen=True, eq=False)
class DerivedSensitivityModel(DerivedEnclosureModel):
    """A :class:`PlantDefinition` as the ``SensitivityModel`` of the robust sound check
    (:class:`controllers.safety.SoundCheck`), every bound derived from the equations.

    On top of :class:`DerivedEnclosureModel` (``rhs``, interval ``jacobian_bounds``):

    * ``point_jacobians`` — ``(∂f/∂x, ∂f/∂w)`` at points (the CasADi Jacobian function);
    * ``disturbance_jacobian_spread`` — ``hi - lo`` of the interval enclosure of ``∂f/∂w`` over a
      box: at least ``sup - inf`` of every entry (0 where ``∂f/∂w`` is a constant);
    * ``jacobian_variation`` — ``max(|lo|, |hi|)`` of the interval enclosures of ``∂²f/∂x∂x``
      and ``∂²f/∂x∂w`` over a box: bounds of ``|∂(∂f/∂x)_ij/∂x_k|`` and ``|∂(∂f/∂x)_ij/∂w_l|``;
      ``inf`` where an expression is undefined somewhere in the box.

    The intervals are the natural interval extensions of the SX graphs with outward rounding
    (:mod:`plantsim.plants.intervals`: sound, possibly wider than the exact ranges). The paper's
    CSTR keeps its closed forms and its C code (:class:`controllers.safety.CSTRSensitivityModel`);
    tests check these derived bounds contain sampled second derivatives, and the CSTR's closed
    forms.
    """

    constant_disturbance_jacobian = False

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "_iso", self.definition.interval_second_derivatives())
        object.__setattr__(self, "_jac", self.definition.jacobian_function())

    def __reduce__(self) -> tuple[Any, ...]:
        return (DerivedSensitivityModel, (self.definition,))

    def point_jacobians(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(∂f/∂x, ∂f/∂w)`` at rows ``x`` ``(n, n_x)``, ``u``, ``w``: shapes
        ``(n, n_x, n_x)``, ``(n, n_x, n_w)``."""
        # the sound check's inner loop: the CasADi Jacobian directly (rows validated by the
        # check), the blocks of the n points side by side in its outputs
        n = x.shape[0]
        A, _, E = self._jac(x.T, np.ascontiguousarray(u.T), np.ascontiguousarray(w.T))  # type: ignore[attr-defined]
        a, e = A.full(), E.full()
        n_x, n_w = self.spec.n_x, self.spec.n_w
        return (
            a.reshape(n_x, n, n_x).transpose(1, 0, 2),
            e.reshape(n_x, n, n_w).transpose(1, 0, 2),
        )

    def rhs(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``F(x, u, w)`` for batches of shapes ``(n, n_x)``, ``(n, n_u)``, ``(n, n_w)`` (the
        numpy form without input validation: the sound check's inner loop)."""
        d = self.definition
        cols = d.rhs(x.T, u.T, w.T, d._cached_p(), NUMPY_MATH)
        out = np.empty(x.shape)
        for i, c in enumerate(cols):
            out[:, i] = c
        return out

    def _second(
        self, x_lo: NDArray[np.float64], x_hi: NDArray[np.float64], u: NDArray[np.float64],
        w_lo: NDArray[np.float64], w_hi: NDArray[np.float64],
    ) -> list[tuple[NDArray[np.float64], NDArray[np.float64]]]:  # fmt: skip
        n = x_lo.shape[0]
        ub = np.broadcast_to(np.asarray(u, dtype=np.float64), (n, self.spec.n_u))
        wl = np.broadcast_to(np.asarray(w_lo, dtype=np.float64), (n, self.spec.n_w))
        wh = np.broadcast_to(np.asarray(w_hi, dtype=np.float64), (n, self.spec.n_w))
        return self._iso([x_lo, ub, wl], [x_hi, ub, wh])  # type: ignore[attr-defined]

    def disturbance_jacobian_spread(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> NDArray[np.float64]:
        """A bound on ``sup - inf`` of each entry of ``∂f/∂w`` over the boxes, ``(n, n_x, n_w)``
        (``inf`` where undefined)."""
        (elo, ehi), _, _ = self._second(x_lo, x_hi, u, w_lo, w_hi)
        with np.errstate(invalid="ignore"):
            d = ehi - elo
        return np.where(np.isnan(d), np.inf, d)

    def jacobian_variation(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Bounds of ``|∂(∂f/∂x)_ij / ∂x_k|`` and ``|∂(∂f/∂x)_ij / ∂w_l|`` over the boxes,
        shapes ``(n, n_x, n_x, n_x)`` and ``(n, n_x, n_x, n_w)``; ``inf`` where undefined."""
        n, n_x, n_w = x_lo.shape[0], self.spec.n_x, self.spec.n_w
        _, (hxl, hxh), (hwl, hwh) = self._second(x_lo, x_hi, u, w_lo, w_hi)
        Hx = np.maximum(np.abs(hxl), np.abs(hxh)).reshape(n, n_x, n_x, n_x)
        Hw = np.maximum(np.abs(hwl), np.abs(hwh)).reshape(n, n_x, n_x, n_w)
        return np.where(np.isnan(Hx), np.inf, Hx), np.where(np.isnan(Hw), np.inf, Hw)

    def to_dict(self) -> dict[str, Any]:
        """The enclosure model's identity, with the derived second derivatives named."""
        return {**super().to_dict(), "second_derivative_bounds": "interval"}


@dataclass(frozen=True, eq=False)
class DefinitionEconomic:
    """A definition's :class:`EconomicCost` as the ``l_e`` of :mod:`plantsim.objectives`.

    ``l_e(x (n, n_x), u (n, n_u)) -> (n,)`` (numpy) and ``symbolic(x, u)`` (CasADi columns).

    Attributes:
        definition: the plant (its parameter values are the ones used).
    """

    definition: PlantDefinition

    @property
    def vertex_minimum(self) -> bool:
        """Whether ``min l_e`` over a polytope times ``U`` is at vertices (the cost says so)."""
        econ = self.definition.economic
        return bool(econ is not None and econ.vertex_minimum)

    def __call__(self, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
        return self.definition.economic_numpy(x, u)

    def symbolic(self, x: Any, u: Any) -> Any:
        """``l_e`` of CasADi column vectors."""
        return self.definition.economic_casadi(x, u)

    def __repr__(self) -> str:
        econ = self.definition.economic
        return f"DefinitionEconomic({self.definition.name!r}: {econ.doc if econ else 'none'})"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready identity: plant, what the cost is, its unit and parameters."""
        econ = self.definition.economic
        return {
            "plant": self.definition.name,
            "doc": econ.doc if econ else "",
            "unit": econ.unit if econ else "",
            "params": {prm.name: prm.value for prm in self.definition.parameters},
        }
