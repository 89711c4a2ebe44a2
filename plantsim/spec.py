"""Plant specification: names, units, bounds and sampling time, shared by plant and model.

A :class:`PlantSpec` is the one source of truth that the FMU plant, the CasADi model, the invariant
sets and the environments agree on. Arrays follow one convention everywhere: float64, batch-first,
``x`` of shape ``(n_x,)`` or ``(n, n_x)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import SpecError

__all__ = ["Box", "PlantSpec", "SpecError"]


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``{x : low <= x <= high}``.

    Attributes:
        low: lower bound per coordinate.
        high: upper bound per coordinate; ``high[i] >= low[i]``.

    Example:
        >>> Box((0.0, 345.0), (1.0, 355.0)).contains([0.5, 350.0])
        True
    """

    low: tuple[float, ...]
    high: tuple[float, ...]

    def __post_init__(self) -> None:
        low = tuple(float(v) for v in self.low)
        high = tuple(float(v) for v in self.high)
        if len(low) != len(high) or not low:
            raise SpecError(f"Box bounds must have the same non-zero length, got {low} and {high}")
        for i, (lo, hi) in enumerate(zip(low, high, strict=True)):
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise SpecError(f"Box bound {i} must be finite, got [{lo}, {hi}]")
            if hi < lo:
                raise SpecError(f"Box bound {i} is empty: low {lo} > high {hi}")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    @property
    def dim(self) -> int:
        """Number of coordinates."""
        return len(self.low)

    @property
    def lo(self) -> NDArray[np.float64]:
        """Lower bounds as an array of shape ``(dim,)``."""
        return np.asarray(self.low, dtype=np.float64)

    @property
    def hi(self) -> NDArray[np.float64]:
        """Upper bounds as an array of shape ``(dim,)``."""
        return np.asarray(self.high, dtype=np.float64)

    @property
    def center(self) -> NDArray[np.float64]:
        """Centre of the box."""
        return 0.5 * (self.lo + self.hi)

    @property
    def width(self) -> NDArray[np.float64]:
        """Edge lengths ``high - low``."""
        return self.hi - self.lo

    def contains(self, x: ArrayLike, tol: float = 0.0) -> Any:
        """Whether ``x`` (shape ``(dim,)`` or ``(n, dim)``) lies in the box, widened by ``tol``.

        Returns a bool for one point and a bool array of shape ``(n,)`` for a batch.
        """
        xa = np.asarray(x, dtype=np.float64)
        inside = np.all((xa >= self.lo - tol) & (xa <= self.hi + tol), axis=-1)
        return bool(inside) if xa.ndim == 1 else inside

    def clip(self, x: ArrayLike) -> NDArray[np.float64]:
        """Project ``x`` onto the box (elementwise saturation)."""
        return np.clip(np.asarray(x, dtype=np.float64), self.lo, self.hi)

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """``n`` points drawn uniformly from the box, shape ``(n, dim)``."""
        return rng.uniform(self.lo, self.hi, size=(n, self.dim))

    def vertices(self) -> NDArray[np.float64]:
        """All ``2**dim`` corners, shape ``(2**dim, dim)``."""
        grids = np.meshgrid(*[(lo, hi) for lo, hi in zip(self.low, self.high, strict=True)])
        return np.stack([g.ravel() for g in grids], axis=1)

    def to_dict(self) -> dict[str, list[float]]:
        """JSON-ready form."""
        return {"low": list(self.low), "high": list(self.high)}

    @classmethod
    def symmetric(cls, bound: ArrayLike) -> Box:
        """The box ``|w| <= bound``."""
        b = np.asarray(bound, dtype=np.float64)
        return cls(tuple(-b), tuple(b))


@dataclass(frozen=True)
class PlantSpec:
    """Names, units, constraint boxes and sampling time of a plant with ``x' = f(x, u, w)``.

    Attributes:
        name: short identifier of the plant (used in result files and set hashes).
        state_names: names of the states ``x``; at the FMU boundary these are FMI variable names.
        state_units: unit of each state.
        input_names: names of the manipulated inputs ``u``.
        input_units: unit of each input.
        disturbance_names: names of the plant inputs that the additive disturbance ``w`` acts on.
        disturbance_units: unit of each disturbance.
        X: state constraint box.
        U: input constraint box.
        W: disturbance bound (``w`` in ``W``); nominal operation is ``w = 0``.
        dt: sampling time (min).
    """

    name: str
    state_names: tuple[str, ...]
    state_units: tuple[str, ...]
    input_names: tuple[str, ...]
    input_units: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    disturbance_units: tuple[str, ...]
    X: Box
    U: Box
    W: Box
    dt: float

    def __post_init__(self) -> None:
        pairs = [
            ("state", self.state_names, self.state_units, self.X),
            ("input", self.input_names, self.input_units, self.U),
            ("disturbance", self.disturbance_names, self.disturbance_units, self.W),
        ]
        for what, names, units, box in pairs:
            if len(names) != len(units) or len(names) != box.dim:
                raise SpecError(
                    f"{what}: {len(names)} names, {len(units)} units and a {box.dim}-D box "
                    "must agree in number"
                )
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise SpecError(f"dt must be a positive finite time (min), got {self.dt}")

    @property
    def n_x(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def n_u(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def n_w(self) -> int:
        """Number of disturbances."""
        return len(self.disturbance_names)

    def check_state(self, x: ArrayLike, *, in_box: bool = False) -> NDArray[np.float64]:
        """Return ``x`` as float64 of shape ``(n_x,)``, or raise :class:`SpecError` naming why.

        Args:
            x: the state.
            in_box: also require ``x`` in ``X``.
        """
        return self._check(x, self.n_x, self.state_names, self.X if in_box else None, "state")

    def check_input(self, u: ArrayLike, *, in_box: bool = True) -> NDArray[np.float64]:
        """Return ``u`` as float64 of shape ``(n_u,)``; by default it must lie in ``U``."""
        return self._check(u, self.n_u, self.input_names, self.U if in_box else None, "input")

    def check_disturbance(self, w: ArrayLike | None) -> NDArray[np.float64]:
        """Return ``w`` (zeros if ``None``) as float64 of shape ``(n_w,)``; finite, any size."""
        if w is None:
            return np.zeros(self.n_w)
        return self._check(w, self.n_w, self.disturbance_names, None, "disturbance")

    @staticmethod
    def _check(
        v: ArrayLike, n: int, names: tuple[str, ...], box: Box | None, what: str
    ) -> NDArray[np.float64]:
        a = np.atleast_1d(np.asarray(v, dtype=np.float64))
        if a.shape != (n,):
            raise SpecError(f"{what} must have shape ({n},) for {names}, got shape {a.shape}")
        for i, name in enumerate(names):
            if not math.isfinite(a[i]):
                raise SpecError(f"{what} {name} = {a[i]} is not finite")
            if box is not None and not (box.low[i] <= a[i] <= box.high[i]):
                raise SpecError(
                    f"{what} {name} = {a[i]} is outside its range [{box.low[i]}, {box.high[i]}]"
                )
        return a

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (for result files and set hashes)."""
        return {
            "name": self.name,
            "state_names": list(self.state_names),
            "state_units": list(self.state_units),
            "input_names": list(self.input_names),
            "input_units": list(self.input_units),
            "disturbance_names": list(self.disturbance_names),
            "disturbance_units": list(self.disturbance_units),
            "X": self.X.to_dict(),
            "U": self.U.to_dict(),
            "W": self.W.to_dict(),
            "dt": self.dt,
        }
