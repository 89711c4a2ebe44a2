"""What is derived from a :class:`~plantsim.plants.base.PlantDefinition`'s equations.

The definition's ``rhs`` (and its economic cost) is traced once into a CasADi SX expression
graph (:func:`symbolic`); everything else comes from that graph or from ``rhs`` itself, built on
first use and cached in the definition: the numpy and CasADi forms, the Jacobians, the
:class:`plantsim.model.CasadiModel`, the interval functions of :mod:`plantsim.plants.intervals`,
and the models the rest of the toolkit takes — :class:`DerivedEnclosureModel` (invariant sets),
:class:`DerivedSensitivityModel` (the robust sound check) and :class:`DefinitionEconomic` (the
economic ``l_e`` of :mod:`plantsim.rewards`). :class:`~plantsim.plants.base.PlantDefinition`'s
methods of the same names call these functions and document them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, TypeVar

import casadi as ca
import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import PlantError
from plantsim.plants.equations import CASADI_MATH, MATH_NAMES, NUMPY_MATH, ParameterValues
from plantsim.plants.intervals import IntervalFunction
from plantsim.spec import PlantSpec, SpecError

if TYPE_CHECKING:
    from plantsim.plants.base import PlantDefinition

__all__ = [
    "DefinitionEconomic",
    "DerivedEnclosureModel",
    "DerivedSensitivityModel",
    "symbolic",
]

_T = TypeVar("_T")


def _cached(d: PlantDefinition, key: Any, build: Callable[[], _T]) -> _T:
    """``d``'s cached value under ``key``, built (and cached) on first use."""
    hit = d._cache.get(key)
    if hit is None:
        hit = build()
        d._cache[key] = hit
    return hit


# ---- the traced equations
def symbolic(d: PlantDefinition) -> dict[str, Any]:
    """SX symbols and expressions: ``xdot_p`` with symbolic parameters, ``xdot`` with the
    parameter values substituted as constants (smaller graphs for evaluation)."""

    def build() -> dict[str, Any]:
        spec = d.spec
        x = ca.SX.sym("x", spec.n_x)
        u = ca.SX.sym("u", spec.n_u)
        w = ca.SX.sym("w", spec.n_w)
        psyms = [ca.SX.sym(prm.name) for prm in d.parameters]
        pvec = ca.vertcat(*psyms) if psyms else ca.SX(0, 1)
        xdot_p = trace(
            d, x, u, w, ParameterValues(dict(zip(d.parameter_names, psyms, strict=True)))
        )
        xdot = trace(d, x, u, w, d.p)
        return {"x": x, "u": u, "w": w, "p": pvec, "xdot_p": xdot_p, "xdot": xdot}

    return _cached(d, "symbolic", build)


def trace(d: PlantDefinition, x: Any, u: Any, w: Any, p: ParameterValues) -> Any:
    """``d.rhs`` on SX symbols as one ``(n_x, 1)`` SX column.

    Raises:
        PlantError: ``rhs`` fails on CasADi symbols or returns other than ``n_x`` scalars.
    """
    n_x = d.spec.n_x
    try:
        res = d.rhs(x, u, w, p, CASADI_MATH)
        items = list(res) if not isinstance(res, (ca.SX, ca.MX, ca.DM)) else None
        if items is None:  # a column returned as one SX
            items = [res[i] for i in range(res.numel())]
        exprs = [ca.SX(e) for e in items]
    except (AttributeError, TypeError, RuntimeError, NotImplementedError) as e:
        raise PlantError(
            f"plant {d.name!r}: rhs(x, u, w, p, m) failed on CasADi symbols (it must not "
            f"branch on values and may only use m.{', m.'.join(MATH_NAMES)}): {e}"
        ) from e
    if len(exprs) != n_x or any(e.shape != (1, 1) for e in exprs):
        shapes = [e.shape for e in exprs]
        raise PlantError(
            f"plant {d.name!r}: rhs must return {n_x} scalar expressions (one per state "
            f"{d.spec.state_names}), got {len(exprs)} of shapes {shapes}"
        )
    return ca.vertcat(*exprs)


# ---- CasADi forms
def casadi_rhs(d: PlantDefinition, x: Any, u: Any, w: Any) -> Any:
    """``dx/dt`` on CasADi symbols (SX traced directly, else through the cached function)."""

    def build() -> ca.Function:
        s = symbolic(d)
        return ca.Function("rhs", [s["x"], s["u"], s["w"]], [s["xdot"]])

    f = _cached(d, "casadi_rhs_fn", build)
    if isinstance(x, ca.SX) and isinstance(u, ca.SX) and isinstance(w, ca.SX):
        return trace(d, x, u, w, d.p)
    return f(x, u, w)


def casadi_function(d: PlantDefinition) -> ca.Function:
    """``rhs(x, u, w, p) -> xdot`` with symbolic parameters."""

    def build() -> ca.Function:
        s = symbolic(d)
        return ca.Function(
            "rhs", [s["x"], s["u"], s["w"], s["p"]], [s["xdot_p"]], ["x", "u", "w", "p"], ["xdot"]
        )

    return _cached(d, "casadi_function", build)


def jacobian_function(d: PlantDefinition) -> ca.Function:
    """``(x, u, w) -> (A, B, E)``, the dense Jacobians of ``xdot``."""

    def build() -> ca.Function:
        s = symbolic(d)
        x, u, w, xdot = s["x"], s["u"], s["w"], s["xdot"]
        return ca.Function(
            "rhs_jacobian",
            [x, u, w],
            [ca.densify(ca.jacobian(xdot, v)) for v in (x, u, w)],
            ["x", "u", "w"],
            ["A", "B", "E"],
        )

    return _cached(d, "jacobian_function", build)


def casadi_model(d: PlantDefinition, **tolerances: Any) -> Any:
    """The :class:`plantsim.model.CasadiModel` of ``d`` (cached per tolerances)."""
    from plantsim.config import from_dict
    from plantsim.model import CasadiModel, IntegratorSettings

    def build() -> Any:
        settings = from_dict(IntegratorSettings, dict(tolerances))
        return CasadiModel(d.spec, d.casadi_rhs, settings=settings)

    return _cached(d, ("casadi_model", tuple(sorted(tolerances.items()))), build)


# ---- numpy forms
def batch(
    d: PlantDefinition, x: ArrayLike, u: ArrayLike, w: ArrayLike | None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], bool]:
    """``x`` as ``(n, n_x)``, ``u`` and ``w`` (zeros if None) broadcast to ``n`` rows, and
    whether ``x`` was one state.

    Raises:
        SpecError: a shape does not fit ``d.spec``.
    """
    spec = d.spec
    xa = np.asarray(x, dtype=np.float64)
    single = xa.ndim == 1
    xa = np.atleast_2d(xa)
    if xa.ndim != 2 or xa.shape[1] != spec.n_x:
        raise SpecError(
            f"{d.name}: x must have shape (n, {spec.n_x}) or ({spec.n_x},) for "
            f"{spec.state_names}, got {np.shape(x)}"
        )
    n = xa.shape[0]

    def other(v: ArrayLike | None, k: int, names: tuple[str, ...], what: str) -> Any:
        if v is None:
            return np.zeros((n, k))
        a = np.asarray(v, dtype=np.float64)
        if a.shape not in ((k,), (n, k)) or (single and a.ndim == 2 and n != 1):
            raise SpecError(
                f"{d.name}: {what} must have shape ({n}, {k}) or ({k},) for {names}, got {a.shape}"
            )
        return np.broadcast_to(a, (n, k))

    ua = other(u, spec.n_u, spec.input_names, "u")
    wa = other(w, spec.n_w, spec.disturbance_names, "w")
    return xa, ua, wa, single


def cached_p(d: PlantDefinition) -> ParameterValues:
    """``d.p``, built once."""
    return _cached(d, "p", lambda: d.p)


def numpy_rhs(
    d: PlantDefinition, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None
) -> NDArray[np.float64]:
    """``dx/dt`` for a batch (``(n_x,)`` for one state)."""
    xa, ua, wa, single = batch(d, x, u, w)
    cols = d.rhs(xa.T, ua.T, wa.T, cached_p(d), NUMPY_MATH)
    out = np.empty(xa.shape)
    if len(cols) != xa.shape[1]:
        raise PlantError(
            f"plant {d.name!r}: numpy rhs returned {len(cols)} expressions, expected {xa.shape[1]}"
        )
    for i, c in enumerate(cols):
        out[:, i] = c
    return out[0] if single else out


def jacobians(
    d: PlantDefinition, x: ArrayLike, u: ArrayLike, w: ArrayLike | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """``(∂f/∂x, ∂f/∂u, ∂f/∂w)`` at a batch of points (one point: without the leading ``n``)."""
    xa, ua, wa, single = batch(d, x, u, w)
    n = xa.shape[0]
    res = d.jacobian_function()(xa.T, np.ascontiguousarray(ua.T), np.ascontiguousarray(wa.T))
    out = []
    for r in res:
        a = r.full()  # (n_x, n * k): the blocks of the points side by side
        k = a.shape[1] // n
        out.append(a.reshape(a.shape[0], n, k).transpose(1, 0, 2).copy())
    if single:
        return out[0][0], out[1][0], out[2][0]
    return out[0], out[1], out[2]


# ---- invariant sets and the sound check
def interval_jacobian(d: PlantDefinition) -> IntervalFunction:
    """The Jacobian function compiled for interval evaluation."""
    return _cached(d, "interval_jacobian", lambda: IntervalFunction(d.jacobian_function()))


def enclosure_model(d: PlantDefinition) -> DerivedEnclosureModel:
    """``d`` as an enclosure model (cached)."""
    return _cached(d, "enclosure_model", lambda: DerivedEnclosureModel(d))


def disturbance_jacobian_function(d: PlantDefinition) -> ca.Function:
    """``(x, u, w) -> E = ∂f/∂w`` (dense)."""

    def build() -> ca.Function:
        s = symbolic(d)
        return ca.Function(
            "rhs_dw", [s["x"], s["u"], s["w"]], [ca.densify(ca.jacobian(s["xdot"], s["w"]))],
            ["x", "u", "w"], ["E"],
        )  # fmt: skip

    return _cached(d, "disturbance_jacobian_function", build)


def second_derivative_function(d: PlantDefinition) -> ca.Function:
    """``(x, u, w) -> (Hx, Hw)``, the derivatives of ``A = ∂f/∂x`` by ``x`` and ``w``."""

    def build() -> ca.Function:
        s = symbolic(d)
        x, u, w, xdot = s["x"], s["u"], s["w"], s["xdot"]
        A = ca.jacobian(xdot, x)
        n_x = d.spec.n_x
        entries = ca.vertcat(*[A[i, j] for i in range(n_x) for j in range(n_x)])
        return ca.Function(
            "rhs_second", [x, u, w],
            [ca.densify(ca.jacobian(entries, x)), ca.densify(ca.jacobian(entries, w))],
            ["x", "u", "w"], ["Hx", "Hw"],
        )  # fmt: skip

    return _cached(d, "second_derivative_function", build)


def interval_second_derivatives(d: PlantDefinition) -> IntervalFunction:
    """``(x, u, w) -> (E, Hx, Hw)`` compiled for interval evaluation."""

    def build() -> IntervalFunction:
        s = symbolic(d)
        x, u, w = s["x"], s["u"], s["w"]
        E = d.disturbance_jacobian_function()(x, u, w)
        Hx, Hw = d.second_derivative_function()(x, u, w)
        g = ca.Function("rhs_dw_second", [x, u, w], [E, Hx, Hw], ["x", "u", "w"],
                        ["E", "Hx", "Hw"])  # fmt: skip
        return IntervalFunction(g)

    return _cached(d, "interval_second_derivatives", build)


def sensitivity_model(d: PlantDefinition) -> DerivedSensitivityModel:
    """``d`` as the sound check's sensitivity model (cached)."""
    return _cached(d, "sensitivity_model", lambda: DerivedSensitivityModel(d))


# ---- economics
def economic_symbolic(d: PlantDefinition) -> Any:
    """``ca.Function("economic", [x, u], [l_e])`` of ``d``'s economic cost (cached)."""

    def build() -> ca.Function:
        s = symbolic(d)
        expr = trace_economic(d, s["x"], s["u"])
        return ca.Function("economic", [s["x"], s["u"]], [expr], ["x", "u"], ["l_e"])

    return _cached(d, "economic_symbolic", build)


def trace_economic(d: PlantDefinition, x: Any, u: Any) -> Any:
    """``d``'s economic cost on CasADi symbols, one ``(1, 1)`` expression.

    Raises:
        PlantError: no economic cost, or it fails on CasADi symbols or is not one scalar.
    """
    if d.economic is None:
        raise PlantError(f"plant {d.name!r} has no economic stage cost")
    try:
        e = d.economic.fn(x, u, d.p, CASADI_MATH)
        if isinstance(e, (list, tuple)):
            raise PlantError(
                f"plant {d.name!r}: the economic cost must return one scalar expression, "
                f"got a sequence of {len(e)}"
            )
        if isinstance(e, (int, float)):
            e = (ca.SX if isinstance(x, ca.SX) else ca.MX)(float(e))
        out = ca.SX(e) if isinstance(x, ca.SX) else e
    except (AttributeError, TypeError, RuntimeError, NotImplementedError) as err:
        raise PlantError(
            f"plant {d.name!r}: the economic cost fn(x, u, p, m) failed on CasADi symbols "
            f"(it must not branch on values): {err}"
        ) from err
    if not hasattr(out, "shape") or tuple(out.shape) != (1, 1):
        raise PlantError(
            f"plant {d.name!r}: the economic cost must return one scalar expression, got {out!r}"
        )
    return out


def economic_numpy(d: PlantDefinition, x: ArrayLike, u: ArrayLike) -> NDArray[np.float64]:
    """``l_e`` per row of ``x`` and ``u``, shape ``(n,)``."""
    if d.economic is None:
        raise PlantError(f"plant {d.name!r} has no economic stage cost")
    xa, ua, _, _ = batch(d, np.atleast_2d(np.asarray(x, dtype=np.float64)), u, None)
    out = d.economic.fn(xa.T, ua.T, cached_p(d), NUMPY_MATH)
    return np.broadcast_to(np.asarray(out, dtype=np.float64), (xa.shape[0],)).copy()


def economic_casadi(d: PlantDefinition, x: Any, u: Any) -> Any:
    """``l_e`` of CasADi column vectors (SX traced directly, else through the function)."""
    if isinstance(x, ca.SX) and isinstance(u, ca.SX):
        return trace_economic(d, x, u)
    return economic_symbolic(d)(x, u)


def economic_function(d: PlantDefinition) -> DefinitionEconomic:
    """``d``'s economic cost as an ``l_e``.

    Raises:
        PlantError: the plant has no economic cost (the message says how to give one).
    """
    if d.economic is None:
        raise PlantError(
            f"plant {d.name!r} has no economic stage cost: give its PlantDefinition an "
            "economic=EconomicCost(fn=...) (plantsim.plants.base)"
        )
    return DefinitionEconomic(d)


@dataclass(frozen=True, eq=False)
class DerivedEnclosureModel:
    """A :class:`~plantsim.plants.base.PlantDefinition` as an
    :class:`plantsim.invariance.EnclosureModel`.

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
        from plantsim.invariance.models import JacobianBounds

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
    """A :class:`~plantsim.plants.base.PlantDefinition` as the ``SensitivityModel`` of the robust
    sound check (:class:`controllers.safety.SoundCheck`), every bound derived from the equations.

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
        cols = d.rhs(x.T, u.T, w.T, cached_p(d), NUMPY_MATH)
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
    """A definition's :class:`~plantsim.plants.base.EconomicCost` as the ``l_e`` of
    :mod:`plantsim.rewards`.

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
