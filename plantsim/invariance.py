"""Control invariant sets (CIS) and robust CIS (RCIS) by the graph algorithm, with a certificate.

This module computes, for a plant ``dx/dt = F(x, u, w)`` sampled with a zero-order hold over
``dt`` (the one-step map ``x' = f(x, u, w)`` of paper eq. (1)), a *sound* inner approximation of
the maximal (robust) control invariant set inside the state box ``X`` (paper Defs. 1 and 2), an
outer approximation of it, a convex polytope ``R = {x : A x <= b}`` (paper eq. (polytope)) that is
itself certified control invariant, and a backup table of certified safe inputs for every part
of ``R``. It follows the graph-based algorithm of Decardi-Nelson & Liu (Comput. Chem. Eng. 145
(2021) 107177), which the paper uses (Sec. 5.1, Sec. 6).

Pipeline:

1. **Grid.** ``X`` is cut into ``n_cells`` closed boxes (cells); each input coordinate of ``U`` is
   discretised into ``n_inputs`` values (grid points including both bounds).
2. **Successor enclosure** (:func:`successor_enclosures`). For every (cell, input) pair a box that
   contains ``f(x, u, w)`` for *all* ``x`` in the cell and all ``w`` in ``W`` (robust case) or
   ``w = 0`` (nominal case). It is the centre trajectory ``z(t)`` (cell centre, ``w`` at the centre
   of ``W``) plus a radius ``r(t)`` from a componentwise growth bound, over ``substeps`` equal
   substeps of length ``h = dt / substeps``:

   * *A-priori enclosure.* For the current box ``E = [z - r, z + r]`` a box ``B`` is accepted only
     if the Picard test ``E + [0, h] F(B) ⊆ B`` holds, with ``F(B)`` enclosed by the mean-value form
     ``F(c_B, u, w_c) ± (|J_x|(B) r_B + |J_u|(B) r_u + |J_w|(B) r_w)``. Then every trajectory that
     starts in ``E`` stays in ``B`` over the substep (Picard–Lindelöf). A pair whose test fails
     after ``enclosure_tries`` widenings, or whose tube leaves the bounded region (``X`` widened
     by ``region_margin`` of its width on each side), is **rejected** (treated as unsafe). This is
     what makes the stiff ignition of the CSTR harmless: such pairs are discarded, never integrated
     with a diverging scheme.
   * *Growth bound.* With ``L`` the Metzler bound of ``J_x`` over ``B`` (``L_ii = sup J_ii``,
     ``L_ij = sup |J_ij|``) and ``d = |J_u|(B) r_u + |J_w|(B) r_w``, the deviation of any trajectory
     from the true trajectory through the centre satisfies ``|e(t)| <= ρ(t)`` with
     ``ρ' = L ρ + d`` (comparison lemma; valid because ``B`` is convex and contains both). The new
     radius is ``exp(L h) r + ∫_0^h exp(L s) ds d``, computed as the exponential of the augmented
     Metzler matrix ``[[L, d], [0, 0]] h`` by a Taylor series (with its truncation remainder added
     elementwise; scaling and squaring where the norm exceeds 1) in coordinates scaled by the
     width of ``X``. ``sup`` over ``B`` comes from the model's interval Jacobian (exact ranges
     for the CSTR), so the bound holds for every point of the cell, not just sampled corners.
   * *Centre trajectory.* ``z`` is advanced by one Dormand–Prince 5(4) step per substep. Its local
     error is **estimated** by the embedded 4th-order pair and added to the radius, inflated by
     ``pad_factor`` (default 10), plus ``pad_abs`` times the width of ``X`` per substep. This is the
     one non-rigorous ingredient: we *assume* ``pad_factor`` times the DP5(4) estimate bounds the
     local error of the 5th-order solution (in the asymptotic regime the estimate is of the
     4th-order solution, which is far less accurate). For the CSTR with ``h = dt / 6`` the
     estimates along steps that end in ``X`` are ~1e-9 K (median) and at most ~2e-6 K per
     substep, four orders below the cell half-width of 0.025 K. The tests check whole
     enclosures against an independent Radau reference on random points (cell corners included),
     inputs and disturbances (vertices of ``W`` included).
   * *Round-off.* No directed rounding. Jacobian bounds are inflated by the relative factor
     ``jacobian_inflation`` (1e-9) and the Taylor remainder bound is added; float64 round-off in the
     centre is orders of magnitude below ``pad_abs``.

   Guarantee (under the DP5 pad assumption and exact Jacobian bounds from the model): for every
   ``x`` in the cell and every ``w`` in ``W``, the exact ``f(x, u, w)`` lies in the successor box.
3. **Fixed point** (:func:`inner_fixed_point`). Start with all cells; repeatedly remove every cell
   that has no input whose successor box lies in ``X`` and meets no removed cell (the count of
   removed cells in the box's index rectangle is read from an n-D prefix sum). The greatest fixed
   point ``C`` is a (robust) CIS: every ``x`` in ``∪C`` has a grid input that keeps ``f(x, u, w)``
   in ``∪C`` for all ``w`` — an *inner* approximation of the maximal (R)CIS.
4. **Outer approximation** (:func:`outer_fixed_point`). Successor boxes over cell × input
   *interval* (the input grid's spacing) for fixed disturbances (``w = 0``; the vertices of ``W`` in
   the robust case, since a RCIS is control invariant under every constant ``w``); a cell is
   removed when, for some such ``w``, no input interval's box meets a remaining cell. Every point
   of the maximal (R)CIS — with the continuous ``U`` — stays in the outer cell set. Pairs whose
   enclosure was rejected count as "may meet" (conservative for the outer set); the outer pass
   tracks tubes in a much larger region (``outer_region_margin``) and retries rejected pairs with
   ``refine`` times more substeps, yet the runaway (ignition) corner at high ``c_A`` and ``T``
   stays unresolved, so the outer set is loose there.
5. **Certified polytope** (:func:`fit_polytope`, :func:`certify`). A polytope with fixed facet
   directions is started at the support of the inner cells and cut (greedy weighted set cover:
   the facet shift excluding the most failing cells per unit of lost area first) until
   :func:`certify` holds, then facets are pushed back out by bisection while it still holds. The
   certificate: every cell that meets ``R`` has a
   grid input whose successor box lies inside ``R``. Then ``R`` is (robust) control invariant by
   itself, whatever the cells are. ``R ⊆ X`` holds because the facets of ``X`` are kept.
6. **Backup table** (:class:`BackupTable`): per cell that meets ``R``, the certified inputs and the
   one with the largest margin to the boundary of ``R``.

The model is generic (:class:`EnclosureModel`: a batched right-hand side and interval bounds of
its Jacobians over a box); :class:`CSTREnclosureModel` is the paper's CSTR.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import ConfigError, to_dict
from plantsim.cstr import CSTR_SPEC, CSTRParameters, cstr_rhs
from plantsim.io import CorruptFileError, read_json, write_bytes_atomic, write_json_atomic
from plantsim.sets import EmptySetError, Polytope, PolytopeError
from plantsim.spec import Box, PlantSpec, SpecError

__all__ = [
    "BackupTable",
    "CISConfig",
    "CSTREnclosureModel",
    "CellSets",
    "Certificate",
    "EnclosureModel",
    "Enclosures",
    "FitConfig",
    "Grid",
    "InvariantSet",
    "JacobianBounds",
    "ModelEvaluationError",
    "SetMismatchError",
    "certify",
    "compute_cells",
    "compute_invariant_set",
    "fit_polytope",
    "inner_fixed_point",
    "load_invariant_set",
    "load_set",
    "model_hash",
    "outer_fixed_point",
    "successor_enclosures",
]

FORMAT_VERSION = 1
"""Version of the set file format and of the algorithm; part of every hash."""


class ModelEvaluationError(RuntimeError):
    """The model returned non-finite values where it must be defined (inside the state box)."""


class SetMismatchError(ValueError):
    """A set file belongs to another plant, parameter set, sampling time, disturbance or config."""


# ---------------------------------------------------------------------------------------------
# Model description
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class JacobianBounds:
    """Elementwise bounds of the Jacobians of ``F`` over a batch of boxes.

    Attributes:
        jx_lo: lower bound of ``∂F/∂x``, shape ``(n, n_x, n_x)``.
        jx_hi: upper bound of ``∂F/∂x``, shape ``(n, n_x, n_x)``.
        ju_abs: bound of ``|∂F/∂u|``, shape ``(n, n_x, n_u)``.
        jw_abs: bound of ``|∂F/∂w|``, shape ``(n, n_x, n_w)``.
    """

    jx_lo: NDArray[np.float64]
    jx_hi: NDArray[np.float64]
    ju_abs: NDArray[np.float64]
    jw_abs: NDArray[np.float64]


class EnclosureModel(Protocol):
    """What the set computation needs from a plant model ``dx/dt = F(x, u, w)``.

    Attributes:
        spec: boxes ``X``, ``U``, ``W`` and the sampling time ``dt`` (min).
    """

    spec: PlantSpec

    def rhs(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        """``F(x, u, w)`` for batches of shapes ``(n, n_x)``, ``(n, n_u)``, ``(n, n_w)``."""
        ...

    def jacobian_bounds(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u_lo: NDArray[np.float64],
        u_hi: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> JacobianBounds:
        """Sound bounds of the Jacobians over ``[x_lo, x_hi] x [u_lo, u_hi] x [w_lo, w_hi]``
        (batches of shape ``(n, ·)``). Entries may be ``inf``/NaN where no bound exists; the pair
        is then rejected."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready identity of the model (name and parameters) for set hashes."""
        ...


@dataclass(frozen=True)
class CSTREnclosureModel:
    """The paper's CSTR (Sec. 5.1) as an :class:`EnclosureModel`, with exact interval Jacobians.

    The Jacobian entries are monotone in ``T`` for ``0 < T < E_R / 2`` (``k(T)`` and ``dk/dT``
    increase) and bilinear in ``c_A``, so their ranges over a box are exact up to round-off; boxes
    outside that temperature range get infinite bounds (the pair is rejected).

    Attributes:
        params: physical constants (paper Table 1).
        spec: the plant specification (boxes, ``dt``).
    """

    params: CSTRParameters = field(default_factory=CSTRParameters)
    spec: PlantSpec = CSTR_SPEC

    def rhs(
        self, x: NDArray[np.float64], u: NDArray[np.float64], w: NDArray[np.float64]
    ) -> NDArray[np.float64]:
        return cstr_rhs(x, u, w, self.params)

    def jacobian_bounds(
        self,
        x_lo: NDArray[np.float64],
        x_hi: NDArray[np.float64],
        u_lo: NDArray[np.float64],
        u_hi: NDArray[np.float64],
        w_lo: NDArray[np.float64],
        w_hi: NDArray[np.float64],
    ) -> JacobianBounds:
        p = self.params
        n = x_lo.shape[0]
        a = p.q / p.V
        g = p.minus_dH / (p.rho * p.cp)
        hc = p.UA / (p.V * p.rho * p.cp)
        cl, ch = x_lo[:, 0], x_hi[:, 0]
        Tl, Th = x_lo[:, 1], x_hi[:, 1]
        bad = ~((Tl > 0.0) & (Th < 0.5 * p.E_R))
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            kl = p.k0 * np.exp(-p.E_R / Tl)
            kh = p.k0 * np.exp(-p.E_R / Th)
            dl = kl * p.E_R / Tl**2
            dh = kh * p.E_R / Th**2
            # dk/dT * c_A over [dl, dh] x [cl, ch]: extremes at the corners (bilinear)
            prods = np.stack([dl * cl, dl * ch, dh * cl, dh * ch])
            pl, ph = prods.min(axis=0), prods.max(axis=0)
        lo = np.empty((n, 2, 2))
        hi = np.empty((n, 2, 2))
        lo[:, 0, 0], hi[:, 0, 0] = -a - kh, -a - kl
        lo[:, 0, 1], hi[:, 0, 1] = -ph, -pl
        lo[:, 1, 0], hi[:, 1, 0] = g * kl, g * kh
        lo[:, 1, 1], hi[:, 1, 1] = -a - hc + g * pl, -a - hc + g * ph
        lo[bad] = -np.inf
        hi[bad] = np.inf
        ju = np.zeros((n, 2, 1))
        ju[:, 1, 0] = hc
        jw = np.zeros((n, 2, 2))
        jw[:, 0, 0] = a
        jw[:, 1, 1] = a
        return JacobianBounds(lo, hi, ju, jw)

    def to_dict(self) -> dict[str, Any]:
        return {"model": "cstr", "params": self.params.to_dict()}


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CISConfig:
    """Resolution and margins of the cell computation (defaults: the paper's CSTR in ~a minute)."""

    n_cells: tuple[int, ...] = (200, 200)
    """Cells per state coordinate (count); the grid covers ``X`` exactly."""
    n_inputs: tuple[int, ...] = (61,)
    """Grid points per input coordinate (count), including both bounds of ``U``."""
    substeps: int = 6
    """Substeps per sampling period ``dt`` for the centre step and the growth bound (count)."""
    pad_factor: float = 10.0
    """Multiplier on the DP5(4) error estimate of the centre trajectory (dimensionless)."""
    pad_abs: float = 1e-9
    """Extra radius per substep, as a fraction of the width of ``X`` per coordinate (-)."""
    region_margin: float = 3.0
    """Tubes must stay in ``X`` widened by this fraction of its width per side, else the pair is
    rejected (-)."""
    outer_region_margin: float = 20.0
    """The same bound for the outer pass, where tracking wild excursions to their end proves
    cells unsafe instead of keeping them (-)."""
    refine: tuple[int, ...] = (8,)
    """Outer pass only: retry rejected pairs with ``substeps`` times each of these factors (stiff
    excursions such as ignition, which would otherwise keep cells in the outer set)."""
    enclosure_tries: int = 4
    """Widenings tried for the Picard test of one substep before the pair is rejected (count)."""
    jacobian_inflation: float = 1e-9
    """Relative inflation of the model's Jacobian bounds to cover round-off (dimensionless)."""
    outer: bool = True
    """Also compute the outer approximation (costs one more enclosure pass per outer ``w``)."""
    chunk: int = 8192
    """Pairs processed at once (count); bounds memory, ~2 kB per pair."""

    def __post_init__(self) -> None:
        if any(n < 1 for n in self.n_cells) or not self.n_cells:
            raise ConfigError(f"CISConfig.n_cells must be positive counts, got {self.n_cells}")
        if any(n < 1 for n in self.n_inputs) or not self.n_inputs:
            raise ConfigError(f"CISConfig.n_inputs must be positive counts, got {self.n_inputs}")
        if any(f < 2 for f in self.refine):
            raise ConfigError(f"CISConfig.refine factors must be >= 2, got {self.refine}")
        if self.substeps < 1 or self.enclosure_tries < 1 or self.chunk < 1:
            raise ConfigError("CISConfig.substeps, enclosure_tries and chunk must be >= 1")
        for name in (
            "pad_factor",
            "pad_abs",
            "region_margin",
            "outer_region_margin",
            "jacobian_inflation",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"CISConfig.{name} must be a finite number >= 0, got {v}")
        if self.pad_factor < 1.0:
            raise ConfigError(f"CISConfig.pad_factor must be >= 1, got {self.pad_factor}")


@dataclass(frozen=True)
class FitConfig:
    """How the certified polytope is fitted (2-D state spaces)."""

    n_directions: int = 64
    """Facet directions, evenly spaced in angle in coordinates scaled by the width of ``X``."""
    max_iterations: int = 400
    """Greedy cut / certify rounds before giving up (count)."""
    regrow_steps: int = 3
    """Bisection steps per facet when pushing facets back out after certification (count)."""
    recut_passes: int = 0
    """Passes that release each active facet and cut again, kept if the area grows (count)."""
    meet_tol: float = 1e-9
    """Tolerance, as a fraction of the width of ``X``, when deciding which cells meet ``R``."""

    def __post_init__(self) -> None:
        if self.n_directions < 4 or self.n_directions % 4:
            raise ConfigError(
                f"FitConfig.n_directions must be a multiple of 4 (so the axes are facets), "
                f"got {self.n_directions}"
            )
        if self.max_iterations < 1 or self.regrow_steps < 0 or self.recut_passes < 0:
            raise ConfigError(
                "FitConfig.max_iterations must be >= 1, regrow_steps and recut_passes >= 0"
            )


# ---------------------------------------------------------------------------------------------
# Grid
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Grid:
    """A regular grid of closed cells over a box.

    Attributes:
        box: the gridded box (``X``).
        shape: cells per coordinate.
    """

    box: Box
    shape: tuple[int, ...]

    def __post_init__(self) -> None:
        if len(self.shape) != self.box.dim:
            raise SpecError(f"grid shape {self.shape} does not match the {self.box.dim}-D box")
        if np.any(self.box.width <= 0.0):
            raise SpecError(
                f"cannot grid a degenerate box (zero width in some coordinate): {self.box}"
            )

    @property
    def n_cells(self) -> int:
        """Total number of cells."""
        return int(np.prod(self.shape))

    @property
    def cell_width(self) -> NDArray[np.float64]:
        """Edge lengths of one cell, shape ``(n_x,)``."""
        return self.box.width / np.asarray(self.shape, dtype=np.float64)

    @property
    def cell_volume(self) -> float:
        """Volume (area) of one cell."""
        return float(np.prod(self.cell_width))

    def multi_index(self, flat: ArrayLike) -> NDArray[np.int64]:
        """Multi-indices of flat cell ids, shape ``(n, n_x)`` (C order)."""
        return np.stack(np.unravel_index(np.asarray(flat), self.shape), axis=-1).astype(np.int64)

    def centres(self, flat: ArrayLike | None = None) -> NDArray[np.float64]:
        """Cell centres, shape ``(n, n_x)``; all cells in C order if ``flat`` is None."""
        ids = np.arange(self.n_cells) if flat is None else np.asarray(flat)
        return self.box.lo + (self.multi_index(ids) + 0.5) * self.cell_width

    def locate(self, x: ArrayLike) -> NDArray[np.int64]:
        """Flat id of a cell containing each point (shape ``(n,)``), -1 outside the box.

        Points on the upper bound of the box go to the last cell.
        """
        xa = np.atleast_2d(np.asarray(x, dtype=np.float64))
        inside = self.box.contains(xa)
        idx = np.floor((xa - self.box.lo) / self.cell_width).astype(np.int64)
        idx = np.clip(idx, 0, np.asarray(self.shape) - 1)
        flat = np.ravel_multi_index(tuple(idx.T), self.shape)
        return np.where(inside, flat, -1)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {"box": self.box.to_dict(), "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Grid:
        """Inverse of :meth:`to_dict`."""
        return cls(Box(tuple(d["box"]["low"]), tuple(d["box"]["high"])), tuple(d["shape"]))


def input_grid(U: Box, n_inputs: tuple[int, ...]) -> NDArray[np.float64]:
    """All grid inputs (product of per-coordinate ``linspace``), shape ``(n_in, n_u)``."""
    if len(n_inputs) != U.dim:
        raise ConfigError(f"n_inputs {n_inputs} must have one count per input ({U.dim})")
    axes = [
        np.linspace(lo, hi, n) if n > 1 else np.array([0.5 * (lo + hi)])
        for lo, hi, n in zip(U.low, U.high, n_inputs, strict=True)
    ]
    mesh = np.meshgrid(*axes, indexing="ij")
    return np.stack([m.ravel() for m in mesh], axis=1)


def input_halfwidth(U: Box, n_inputs: tuple[int, ...]) -> NDArray[np.float64]:
    """Half the spacing of the input grid per coordinate (half of ``U``'s width for one point)."""
    n = np.asarray(n_inputs, dtype=np.float64)
    return np.where(n > 1, U.width / np.maximum(n - 1.0, 1.0), U.width) / 2.0


# ---------------------------------------------------------------------------------------------
# Successor enclosures
# ---------------------------------------------------------------------------------------------
_DP_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
_DP_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
]
_DP_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
_DP_E = np.array(
    [71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40]
)  # 5th-order minus embedded 4th-order weights (last entry: the FSAL stage)

_TAYLOR_ORDER = 10
_MAX_SQUARINGS = 14
_WIDEN0 = 0.3


@dataclass
class Enclosures:
    """Successor boxes ``[z - r, z + r]`` of every (cell, input) pair.

    Attributes:
        grid: the cell grid.
        inputs: grid inputs, shape ``(n_in, n_u)``.
        z: box centres, shape ``(n_cells, n_in, n_x)`` (NaN where rejected).
        r: box radii, shape ``(n_cells, n_in, n_x)`` (NaN where rejected).
        valid: the enclosure of the pair was accepted, shape ``(n_cells, n_in)``.
        w_box: the disturbances covered.
        u_halfwidth: input interval half-width covered around each grid input (0: points).
        seconds: wall time of the computation (s).
    """

    grid: Grid
    inputs: NDArray[np.float64]
    z: NDArray[np.float64]
    r: NDArray[np.float64]
    valid: NDArray[np.bool_]
    w_box: Box
    u_halfwidth: NDArray[np.float64]
    seconds: float

    @property
    def lo(self) -> NDArray[np.float64]:
        """Lower corners of the successor boxes."""
        return self.z - self.r

    @property
    def hi(self) -> NDArray[np.float64]:
        """Upper corners of the successor boxes."""
        return self.z + self.r


def _matvec(M: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Batched ``M @ v`` for tiny matrices (explicit loops beat einsum/matmul here)."""
    n = v.shape[1]
    out = np.empty_like(v)
    for i in range(n):
        acc = M[:, i, 0] * v[:, 0]
        for j in range(1, n):
            acc = acc + M[:, i, j] * v[:, j]
        out[:, i] = acc
    return out


def _matmul(A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:
    """Batched ``A @ B`` for tiny square matrices."""
    n = A.shape[1]
    out = np.empty_like(A)
    for i in range(n):
        for j in range(n):
            acc = A[:, i, 0] * B[:, 0, j]
            for k in range(1, n):
                acc = acc + A[:, i, k] * B[:, k, j]
            out[:, i, j] = acc
    return out


def _growth(
    L: NDArray[np.float64], d: NDArray[np.float64], r: NDArray[np.float64], h: float, scale: Any
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Upper bound of ``exp(L h) r + ∫_0^h exp(L s) ds d`` for Metzler ``L`` (batched).

    Uses the augmented matrix ``M = [[L, d], [0, 0]] h`` in coordinates scaled by ``scale``
    (``exp(M) [r; 1]`` is the wanted bound) and a Taylor series of order ``_TAYLOR_ORDER``. Where
    the scaled ∞-norm ``ρ`` is at most 1 the series is applied to ``v = [r; 1]`` directly;
    elsewhere (stiff excursions) ``exp(M / 2^s)`` is bounded entrywise and squared ``s`` times,
    ``2^s >= ρ``. Either way the truncation remainder bound ``ρ^(K+1) / (K+1)! / (1 - ρ / (K+2))``
    (times ``‖v‖_∞`` for the vector form) is added to every entry. ``exp(M) ≥ 0`` for a Metzler
    ``M``, so entrywise upper bounds stay upper bounds under products. Returns the new radius and
    a mask of pairs with ``ρ > 2^_MAX_SQUARINGS`` (rejected).
    """
    n = r.shape[1]
    K = _TAYLOR_ORDER
    Ls = L * (scale[None, None, :] / scale[None, :, None]) * h  # D^-1 L D h
    ds = d / scale[None, :] * h
    vs = r / scale[None, :]
    rho = (np.abs(Ls).sum(axis=2) + np.abs(ds)).max(axis=1)  # ∞-norm of the augmented matrix
    too_big = ~(rho <= 2.0**_MAX_SQUARINGS)
    sq = np.where(rho > 1.0, np.ceil(np.log2(np.maximum(rho, 1.0))), 0.0).astype(np.int64)
    out = np.full_like(vs, np.nan)

    def rem_of(rh: float) -> float:
        return rh ** (K + 1) / math.factorial(K + 1) / (1.0 - rh / (K + 2))

    easy = np.flatnonzero(~too_big & (sq == 0))
    if easy.size:
        Le, de, ve = Ls[easy], ds[easy], vs[easy]
        total, term = ve.copy(), ve
        aug = np.ones(easy.size)  # the augmented component of M^k v: 1 for k = 0, then 0
        for k in range(1, K + 1):
            term = (_matvec(Le, term) + de * aug[:, None]) / k
            aug = np.zeros_like(aug)
            total = total + term
        norm_v = np.maximum(np.abs(ve).max(axis=1), 1.0)
        out[easy] = total + rem_of(float(rho[easy].max())) * norm_v[:, None]
    for s_val in np.unique(sq[~too_big & (sq > 0)]):
        idx = np.flatnonzero(~too_big & (sq == s_val))
        m = 2.0 ** int(s_val)
        M = np.zeros((idx.size, n + 1, n + 1))
        M[:, :n, :n] = Ls[idx] / m
        M[:, :n, n] = ds[idx] / m
        eye = np.broadcast_to(np.eye(n + 1), M.shape)
        E, term = eye.copy(), eye.copy()
        for k in range(1, K + 1):
            term = _matmul(term, M) / k
            E = E + term
        E = E + rem_of(float(rho[idx].max()) / m)
        for _ in range(int(s_val)):
            E = _matmul(E, E) * (1.0 + 1e-12)
        v = np.concatenate([vs[idx], np.ones((idx.size, 1))], axis=1)
        out[idx] = _matvec(E, v)[:, :n]
    return out * scale[None, :], too_big


def successor_enclosures(
    model: EnclosureModel,
    config: CISConfig,
    *,
    w_box: Box | None = None,
    u_interval: bool = False,
    progress: bool = False,
    desc: str = "enclosures",
) -> Enclosures:
    """Successor boxes of all (cell, input) pairs of the grid of ``model.spec.X``.

    See the module docstring for what is guaranteed and under which assumption.

    Args:
        model: the plant model.
        config: grid, input grid and margins.
        w_box: disturbances to cover (for all ``w`` in it); ``{0}`` if None.
        u_interval: cover the whole input interval around each grid input (outer approximation)
            instead of the grid input alone.
        progress: show a tqdm progress bar.
        desc: label of the progress bar.

    Raises:
        ModelEvaluationError: the model's right-hand side is not finite at a cell centre.
    """
    spec = model.spec
    grid = Grid(spec.X, tuple(config.n_cells))
    inputs = input_grid(spec.U, tuple(config.n_inputs))
    n_x, n_u, n_w = spec.n_x, spec.n_u, spec.n_w
    if w_box is None:
        w_box = Box(tuple([0.0] * n_w), tuple([0.0] * n_w))
    if w_box.dim != n_w:
        raise SpecError(f"w_box must be {n_w}-D, got {w_box.dim}-D")
    w_c = w_box.center
    w_r = w_box.width / 2.0
    u_r = input_halfwidth(spec.U, tuple(config.n_inputs)) if u_interval else np.zeros(n_u)
    n_in = inputs.shape[0]
    n_pairs = grid.n_cells * n_in
    scale = spec.X.width
    margin = config.outer_region_margin if u_interval else config.region_margin
    reg_lo = spec.X.lo - margin * scale
    reg_hi = spec.X.hi + margin * scale
    pad = config.pad_abs * scale
    infl = config.jacobian_inflation

    Z = np.full((n_pairs, n_x), np.nan)
    R = np.full((n_pairs, n_x), np.nan)
    t0 = time.perf_counter()

    def rhs(x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        return model.rhs(x, u, np.broadcast_to(w_c, (x.shape[0], n_w)))

    def jb(lo: NDArray[np.float64], hi: NDArray[np.float64], u: NDArray[np.float64]) -> Any:
        n = lo.shape[0]
        J = model.jacobian_bounds(
            lo,
            hi,
            u - u_r,
            u + u_r,
            np.broadcast_to(w_box.lo, (n, n_w)),
            np.broadcast_to(w_box.hi, (n, n_w)),
        )
        with np.errstate(invalid="ignore"):
            jlo = J.jx_lo - infl * np.abs(J.jx_lo)
            jhi = J.jx_hi + infl * np.abs(J.jx_hi)
            jabs = np.maximum(np.abs(jlo), np.abs(jhi))
            ju = J.ju_abs * (1.0 + infl)
            jw = J.jw_abs * (1.0 + infl)
        return jlo, jhi, jabs, ju, jw

    def forcing(ju: NDArray[np.float64], jw: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.einsum("pij,j->pi", ju, u_r) + np.einsum("pij,j->pi", jw, w_r)

    def run(pids: NDArray[np.int64], substeps: int, label: str) -> None:
        hk = spec.dt / substeps
        starts = range(0, pids.size, config.chunk)
        if progress:
            from tqdm.auto import tqdm

            starts = tqdm(starts, desc=label, unit="chunk", leave=False)
        for start in starts:
            pid = pids[start : start + config.chunk]
            cell = pid // n_in
            u = inputs[pid % n_in]
            z = grid.centres(cell)
            r = np.broadcast_to(grid.cell_width / 2.0 * (1.0 + 1e-12), z.shape).copy()
            f0 = rhs(z, u)
            if not np.all(np.isfinite(f0)):
                bad = int(np.flatnonzero(~np.all(np.isfinite(f0), axis=1))[0])
                raise ModelEvaluationError(
                    f"the model's right-hand side is not finite at x = {z[bad].tolist()}, "
                    f"u = {u[bad].tolist()}, w = {w_c.tolist()} (inside X): fix the model"
                )
            alive = np.arange(pid.size)  # local indices of pairs still tracked
            for _ in range(substeps):
                if alive.size == 0:
                    break
                with np.errstate(all="ignore"):
                    ok, z, r, f0 = _substep(
                        z, r, f0, u[alive], hk, rhs, jb, forcing, config, pad, scale
                    )
                    ok &= np.all((z - r >= reg_lo) & (z + r <= reg_hi), axis=1)
                alive = alive[ok]
                z, r, f0 = z[ok], r[ok], f0[ok]
            if alive.size:
                good = np.all(np.isfinite(z) & np.isfinite(r), axis=1)
                Z[pid[alive[good]]] = z[good]
                R[pid[alive[good]]] = r[good]

    run(np.arange(n_pairs), config.substeps, desc)
    for factor in config.refine if u_interval else ():
        # retry rejected pairs with shorter substeps (stiff excursions, e.g. ignition)
        bad = np.flatnonzero(~np.all(np.isfinite(Z) & np.isfinite(R), axis=1))
        if bad.size:
            run(bad, config.substeps * factor, f"{desc} x{factor}")
    valid = np.all(np.isfinite(Z) & np.isfinite(R), axis=1)
    return Enclosures(
        grid=grid,
        inputs=inputs,
        z=Z.reshape(grid.n_cells, n_in, n_x),
        r=R.reshape(grid.n_cells, n_in, n_x),
        valid=valid.reshape(grid.n_cells, n_in),
        w_box=w_box,
        u_halfwidth=u_r,
        seconds=time.perf_counter() - t0,
    )


def _substep(
    z: NDArray[np.float64],
    r: NDArray[np.float64],
    f0: NDArray[np.float64],
    u: NDArray[np.float64],
    h: float,
    rhs: Callable[..., NDArray[np.float64]],
    jb: Callable[..., Any],
    forcing: Callable[..., NDArray[np.float64]],
    config: CISConfig,
    pad: NDArray[np.float64],
    scale: NDArray[np.float64],
) -> tuple[NDArray[np.bool_], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One substep for a batch: a-priori enclosure, growth bound, DP5 centre step."""
    n = z.shape[0]
    e_lo, e_hi = z - r, z + r
    step = h * f0
    b_lo = np.minimum(e_lo, e_lo + step)
    b_hi = np.maximum(e_hi, e_hi + step)
    wid = b_hi - b_lo + 1e-6 * scale
    b_lo, b_hi = b_lo - _WIDEN0 * wid, b_hi + _WIDEN0 * wid
    accepted = np.zeros(n, dtype=bool)
    p_lo = np.full_like(z, np.nan)
    p_hi = np.full_like(z, np.nan)
    todo = np.arange(n)
    for _ in range(config.enclosure_tries):
        if todo.size == 0:
            break
        blo, bhi = b_lo[todo], b_hi[todo]
        c = 0.5 * (blo + bhi)
        rb = 0.5 * (bhi - blo)
        _, _, jabs, ju, jw = jb(blo, bhi, u[todo])
        spread = _matvec(jabs, rb) + forcing(ju, jw)
        fc = rhs(c, u[todo])
        flo, fhi = fc - spread, fc + spread
        plo = e_lo[todo] + h * np.minimum(flo, 0.0)
        phi = e_hi[todo] + h * np.maximum(fhi, 0.0)
        inside = np.all((plo >= blo) & (phi <= bhi), axis=1)  # False for NaN
        acc = todo[inside]
        accepted[acc] = True
        p_lo[acc], p_hi[acc] = plo[inside], phi[inside]
        # widen the others: hull with the Picard image, then 50 % more
        rest = ~inside
        nlo = np.minimum(blo[rest], plo[rest])
        nhi = np.maximum(bhi[rest], phi[rest])
        wid = nhi - nlo
        todo = todo[rest]
        b_lo[todo], b_hi[todo] = nlo - 0.5 * wid, nhi + 0.5 * wid
    # growth bound over the accepted enclosure
    jlo, jhi, jabs, ju, jw = jb(p_lo, p_hi, u)
    L = jabs.copy()
    idx = np.arange(z.shape[1])
    L[:, idx, idx] = jhi[:, idx, idx]
    d = forcing(ju, jw)
    r_new, too_big = _growth(L, d, r, h, scale)
    # centre: one Dormand-Prince 5(4) step, FSAL
    ks = [f0]
    for i in range(1, 6):
        zi = z + h * sum(a * k for a, k in zip(_DP_A[i], ks, strict=False))
        ks.append(rhs(zi, u))
    z_new = z + h * sum(b * k for b, k in zip(_DP_B, ks, strict=True))
    f_new = rhs(z_new, u)
    ks.append(f_new)
    err = h * sum(e * k for e, k in zip(_DP_E, ks, strict=True) if e != 0.0)
    r_new = r_new + config.pad_factor * np.abs(err) + pad
    ok = accepted & ~too_big
    ok &= np.all(np.isfinite(z_new) & np.isfinite(r_new) & np.isfinite(f_new), axis=1)
    return ok, z_new, r_new, f_new


# ---------------------------------------------------------------------------------------------
# Fixed points on the cell graph
# ---------------------------------------------------------------------------------------------
def _prefix_sum(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """n-D summed-area table with a zero border: ``S[i+1, j+1] = sum(mask[:i+1, :j+1])``."""
    S = np.zeros(tuple(s + 1 for s in mask.shape), dtype=np.int64)
    acc = mask.astype(np.int64)
    for ax in range(mask.ndim):
        acc = np.cumsum(acc, axis=ax)
    S[tuple(slice(1, None) for _ in mask.shape)] = acc
    return S


def _rect_count(S: NDArray[np.int64], lo: NDArray[np.int64], hi: NDArray[np.int64]) -> Any:
    """Count of marked cells in the inclusive index rectangles ``[lo, hi]`` (batched, n-D)."""
    n = lo.shape[-1]
    total = np.zeros(lo.shape[:-1], dtype=np.int64)
    for corner in range(2**n):
        idx = []
        sign = 1
        for ax in range(n):
            if corner >> ax & 1:
                idx.append(hi[..., ax] + 1)
            else:
                idx.append(lo[..., ax])
                sign = -sign
        total += sign * S[tuple(idx)]
    return total


def _index_rectangles(
    enc: Enclosures,
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_], NDArray[np.bool_]]:
    """Cell-index rectangles covering each successor box (widened by a hair for round-off).

    Returns ``(lo, hi, in_x, meets_x)``: clipped inclusive index bounds, whether the box lies in
    ``X`` and whether it meets ``X`` (both False where the enclosure was rejected).
    """
    g = enc.grid
    w = g.cell_width
    shape = np.asarray(g.shape)
    with np.errstate(invalid="ignore"):
        flo = (enc.lo - g.box.lo) / w
        fhi = (enc.hi - g.box.lo) / w
        in_x = enc.valid & np.all((enc.lo >= g.box.lo) & (enc.hi <= g.box.hi), axis=-1)
        meets_x = enc.valid & np.all((enc.hi >= g.box.lo) & (enc.lo <= g.box.hi), axis=-1)
        lo = np.floor(np.nan_to_num(flo) - 1e-9).astype(np.int64)
        hi = np.floor(np.nan_to_num(fhi) + 1e-9).astype(np.int64)
    lo = np.clip(lo, 0, shape - 1)
    hi = np.clip(hi, 0, shape - 1)
    return lo, hi, in_x, meets_x


def inner_fixed_point(
    enc: Enclosures, *, start: NDArray[np.bool_] | None = None, inflate: int = 0
) -> tuple[NDArray[np.bool_], NDArray[np.bool_], int]:
    """Greatest set of cells in which every cell has an input whose successor box stays inside.

    Args:
        enc: successor enclosures (for all ``w`` in ``W`` in the robust case).
        start: cells to start from (all if None); the result is a subset.
        inflate: also require ``inflate`` cells of clearance around each successor box from the
            removed cells (a set with a margin, used to start the polytope fit; 0 for the CIS).

    Returns:
        ``(cells, safe, iterations)``: the kept cells (bool, grid shape), the safe (cell, input)
        pairs for the kept cells (bool, ``(n_cells, n_in)``), and the number of sweeps.
    """
    g = enc.grid
    lo, hi, in_x, _ = _index_rectangles(enc)
    if inflate:
        shape = np.asarray(g.shape)
        lo = np.clip(lo - inflate, 0, shape - 1)
        hi = np.clip(hi + inflate, 0, shape - 1)
    keep = np.ones(g.n_cells, dtype=bool) if start is None else start.ravel().copy()
    keep &= in_x.any(axis=1)
    it = 0
    while True:
        it += 1
        S = _prefix_sum(~keep.reshape(g.shape))
        ids = np.flatnonzero(keep)
        cnt = _rect_count(S, lo[ids], hi[ids])
        ok = in_x[ids] & (cnt == 0)
        still = ok.any(axis=1)
        if still.all():
            safe = np.zeros(in_x.shape, dtype=bool)
            safe[ids] = ok
            return keep.reshape(g.shape), safe, it
        keep[ids[~still]] = False


def outer_fixed_point(encs: list[Enclosures]) -> tuple[NDArray[np.bool_], int]:
    """Cells not proven to miss the maximal (R)CIS (an outer approximation).

    Args:
        encs: enclosures over input *intervals*, one per fixed disturbance; a cell is removed when
            for one of them no input interval's successor box meets a remaining cell.

    Returns:
        ``(cells, iterations)``.
    """
    g = encs[0].grid
    rects = [_index_rectangles(e) for e in encs]
    keep = np.ones(g.n_cells, dtype=bool)
    it = 0
    while True:
        it += 1
        S = _prefix_sum(keep.reshape(g.shape))
        ids = np.flatnonzero(keep)
        still = np.ones(ids.size, dtype=bool)
        for enc, (lo, hi, _, meets_x) in zip(encs, rects, strict=True):
            cnt = _rect_count(S, lo[ids], hi[ids])
            possible = ~enc.valid[ids] | (meets_x[ids] & (cnt > 0))
            still &= possible.any(axis=1)
        if still.all():
            return keep.reshape(g.shape), it
        keep[ids[~still]] = False


@dataclass
class CellSets:
    """Result of the cell computation.

    Attributes:
        grid: the cell grid over ``X``.
        inputs: the grid inputs, shape ``(n_in, n_u)``.
        inner: cells of the sound inner approximation (bool, grid shape).
        outer: cells of the outer approximation (bool, grid shape), or None if not computed.
        enclosures: the successor enclosures used for ``inner`` (kept for the certificate).
        robust: whether the enclosures cover all of ``W``.
        stats: iteration counts and timings (s).
    """

    grid: Grid
    inputs: NDArray[np.float64]
    inner: NDArray[np.bool_]
    outer: NDArray[np.bool_] | None
    enclosures: Enclosures
    robust: bool
    stats: dict[str, Any]

    @property
    def is_empty(self) -> bool:
        """True if no cell is kept."""
        return not bool(self.inner.any())

    @property
    def inner_fraction(self) -> float:
        """Fraction of ``X`` covered by the inner cells."""
        return float(self.inner.mean())

    @property
    def outer_fraction(self) -> float | None:
        """Fraction of ``X`` covered by the outer cells (None if not computed)."""
        return None if self.outer is None else float(self.outer.mean())


def compute_cells(
    model: EnclosureModel,
    config: CISConfig | None = None,
    *,
    robust: bool = False,
    progress: bool = False,
) -> CellSets:
    """Inner (and outer) cell approximations of the maximal CIS, or RCIS with ``robust=True``.

    The nominal case uses ``w = 0``; the robust case covers every ``w`` in ``model.spec.W``.
    """
    config = config or CISConfig()
    spec = model.spec
    label = "RCIS" if robust else "CIS"
    t0 = time.perf_counter()
    enc = successor_enclosures(
        model, config, w_box=spec.W if robust else None, progress=progress, desc=f"{label} inner"
    )
    inner, _, it_in = inner_fixed_point(enc)
    t1 = time.perf_counter()
    stats: dict[str, Any] = {
        "pairs": int(enc.valid.size),
        "pairs_accepted": int(enc.valid.sum()),
        "inner_iterations": it_in,
        "inner_seconds": t1 - t0,
    }
    outer = None
    if config.outer:
        if robust:
            ws = spec.W.vertices()
        else:
            ws = np.zeros((1, spec.n_w))
        encs = [
            successor_enclosures(
                model,
                config,
                w_box=Box(tuple(w), tuple(w)),
                u_interval=True,
                progress=progress,
                desc=f"{label} outer {k + 1}/{len(ws)}",
            )
            for k, w in enumerate(ws)
        ]
        outer, it_out = outer_fixed_point(encs)
        del encs
        stats["outer_iterations"] = it_out
        stats["outer_seconds"] = time.perf_counter() - t1
    return CellSets(
        grid=enc.grid,
        inputs=enc.inputs,
        inner=inner,
        outer=outer,
        enclosures=enc,
        robust=robust,
        stats=stats,
    )


# ---------------------------------------------------------------------------------------------
# Certificate of a polytope
# ---------------------------------------------------------------------------------------------
@dataclass
class Certificate:
    """Outcome of :func:`certify`.

    Attributes:
        holds: ``R ⊆ X`` and every cell meeting ``R`` has a certified input: ``R`` is (robust)
            control invariant.
        cells: flat ids of the cells that (may) meet ``R``, sorted, shape ``(k,)``.
        safe: certified inputs per such cell, bool ``(k, n_in)``.
        margin: ``max_i (A_i x - b_i)`` over each successor box, rows of ``A`` normalised
            (a distance; ``<= 0`` inside), shape ``(k, n_in)``; ``inf`` where rejected.
        failing: flat ids of the cells without a certified input.
        inside_x: whether ``R ⊆ X``.
    """

    holds: bool
    cells: NDArray[np.int64]
    safe: NDArray[np.bool_]
    margin: NDArray[np.float64]
    failing: NDArray[np.int64]
    inside_x: bool

    @property
    def n_cells(self) -> int:
        """Number of cells checked."""
        return int(self.cells.size)


def _meeting_cells(polytope: Polytope, grid: Grid, tol: float) -> NDArray[np.int64]:
    """Flat ids of cells that may meet the polytope (a superset: each facet is tested alone)."""
    P = polytope.normalized()
    c = grid.centres()
    hw = grid.cell_width / 2.0
    ok = np.ones(grid.n_cells, dtype=bool)
    for a, b in zip(P.A, P.b, strict=True):
        ok &= c @ a - np.abs(a) @ hw <= b + tol
    return np.flatnonzero(ok)


def certify(polytope: Polytope, enc: Enclosures, *, meet_tol: float = 1e-9) -> Certificate:
    """Check that ``polytope`` is (robust) control invariant using the successor enclosures.

    Every cell of ``enc.grid`` whose box may meet the polytope (each facet tested separately — a
    superset of the cells that meet it, hence conservative) must have a grid input whose
    successor box lies inside the polytope (all corners satisfy ``A x <= b``). Together with
    ``R ⊆ X`` this proves: for every ``x`` in ``R`` there is a grid input ``u`` with ``f(x, u, w)``
    in ``R`` for every ``w`` the enclosures cover (all of ``W`` for robust enclosures). An empty
    polytope is trivially invariant (the certificate holds with no cells);
    :func:`fit_polytope` refuses to return one.

    Args:
        polytope: the candidate ``R``.
        enc: successor enclosures over the same state box.
        meet_tol: tolerance for "may meet", as a fraction of the smallest width of ``X``.
    """
    if polytope.dim != enc.grid.box.dim:
        raise PolytopeError(f"polytope is {polytope.dim}-D but the grid is {enc.grid.box.dim}-D")
    grid = enc.grid
    tol = meet_tol * float(np.min(grid.box.width))
    try:
        bb = polytope.bounding_box()
        inside_x = bool(np.all(bb.lo >= grid.box.lo - tol) and np.all(bb.hi <= grid.box.hi + tol))
    except EmptySetError:
        e = np.empty(0, dtype=np.int64)
        n_in = enc.inputs.shape[0]
        return Certificate(True, e, np.zeros((0, n_in), bool), np.zeros((0, n_in)), e, True)
    cells = _meeting_cells(polytope, grid, tol)
    P = polytope.normalized()
    z, r, valid = enc.z[cells], enc.r[cells], enc.valid[cells]
    margin = np.full(valid.shape, -np.inf)
    with np.errstate(invalid="ignore"):
        for a, b in zip(P.A, P.b, strict=True):
            margin = np.maximum(margin, z @ a + r @ np.abs(a) - b)
    margin = np.where(valid, margin, np.inf)
    safe = margin <= 0.0
    failing = cells[~safe.any(axis=1)]
    return Certificate(
        holds=inside_x and failing.size == 0,
        cells=cells,
        safe=safe,
        margin=margin,
        failing=failing,
        inside_x=inside_x,
    )


# ---------------------------------------------------------------------------------------------
# Fitting a certified polytope (2-D)
# ---------------------------------------------------------------------------------------------
def _clipped_areas(V: NDArray[np.float64], a: NDArray[np.float64], t: NDArray[np.float64]) -> Any:
    """Areas of the convex CCW polygon ``V`` cut by ``a . x <= t_j``, for each offset ``t_j``."""
    if len(V) < 3:
        return np.zeros(t.shape)
    p = V[:, None, :]
    q = np.roll(V, -1, axis=0)[:, None, :]
    sp = (V @ a)[:, None] - t[None, :]
    sq = np.roll(sp, -1, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = np.where(sp != sq, sp / (sp - sq), 0.0)
    inter = p + (q - p) * lam[..., None]

    def cross(u: Any, v: Any) -> Any:
        return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]

    in_p, in_q = sp <= 0, sq <= 0
    contrib = np.where(in_p & in_q, cross(p, q), 0.0)
    exit_ = in_p & ~in_q
    enter = ~in_p & in_q
    contrib = (
        contrib + np.where(exit_, cross(p, inter), 0.0) + np.where(enter, cross(inter, q), 0.0)
    )
    ex_pt = (inter * exit_[..., None]).sum(axis=0)
    en_pt = (inter * enter[..., None]).sum(axis=0)
    close = np.where(exit_.any(axis=0) & enter.any(axis=0), cross(ex_pt, en_pt), 0.0)
    return 0.5 * np.abs(contrib.sum(axis=0) + close)


def _clip_polygon(V: NDArray[np.float64], a: NDArray[np.float64], t: float) -> Any:
    """The convex polygon ``V`` (CCW) cut by ``a . x <= t`` (Sutherland-Hodgman, one plane)."""
    out = []
    n = len(V)
    for i in range(n):
        p, q = V[i], V[(i + 1) % n]
        sp, sq = float(p @ a - t), float(q @ a - t)
        if sp <= 0:
            out.append(p)
        if (sp < 0 < sq) or (sq < 0 < sp):
            out.append(p + (q - p) * (sp / (sp - sq)))
    return np.array(out).reshape(-1, 2)


def _cover_cuts(
    V: NDArray[np.float64],
    D: NDArray[np.float64],
    bt: NDArray[np.float64],
    need: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Cut off every failing cell (``need[f, k]``: offset of facet ``k`` that excludes cell ``f``)
    by greedy weighted set cover: repeatedly apply the single facet shift with the most newly
    excluded cells per unit of lost area, on the polygon ``V`` cut so far."""
    bt = bt.copy()
    unc = np.ones(need.shape[0], dtype=bool)
    while unc.any() and len(V) >= 3:
        full = float(_clipped_areas(V, D[0], np.array([np.inf]))[0])
        best = (-1.0, 0, 0.0)
        for k in range(D.shape[0]):
            t = np.minimum(need[unc, k], bt[k])
            loss = np.maximum(full - _clipped_areas(V, D[k], t), 0.0)
            order = np.argsort(-t, kind="stable")
            count = np.empty(t.size)
            count[order] = np.arange(1, t.size + 1)
            # ties: every cell with the same offset is covered together
            ts = t[order]
            last = np.searchsorted(-ts, -ts, side="right")
            count[order] = last
            ratio = count / (loss + 1e-12 * max(full, 1e-300))
            j = int(np.argmax(ratio))
            if ratio[j] > best[0]:
                best = (float(ratio[j]), k, float(t[j]))
        _, k, tk = best
        bt[k] = min(bt[k], tk)
        V = _clip_polygon(V, D[k], tk)
        unc &= ~(need[:, k] >= tk)
    return bt


@dataclass
class FitResult:
    """Outcome of :func:`fit_polytope`."""

    polytope: Polytope
    certificate: Certificate
    iterations: int
    area: float
    cell_area: float
    seconds: float

    @property
    def fraction(self) -> float:
        """Area of the polytope over the area of the inner cell set."""
        return self.area / self.cell_area if self.cell_area > 0 else 0.0


def fit_polytope(
    cells: CellSets,
    config: FitConfig | None = None,
    *,
    contained_in: Polytope | None = None,
    progress: bool = False,
) -> FitResult:
    """Fit a polytope to the inner cells and cut it until :func:`certify` holds.

    Facets have ``n_directions`` fixed normals (evenly spaced angles in coordinates scaled by the
    width of ``X``; the axes among them), started at the support of the inner cells. In each
    round every failing cell is cut off by the facet whose shift loses the least area, then
    certified again; the offsets only decrease, so the loop ends certified or empty. Afterwards
    each facet is pushed back out by bisection while the certificate still holds.

    Args:
        cells: the cell computation (its enclosures decide the certificate).
        config: fit settings.
        contained_in: an extra polytope the result must lie in (e.g. the CIS for the RCIS).
        progress: show a tqdm progress bar.

    Raises:
        EmptySetError: the inner cell set is empty, or no certified polytope remains.
        PolytopeError: the state space is not 2-D (the fit is implemented for 2-D).
    """
    config = config or FitConfig()
    t0 = time.perf_counter()
    grid, enc = cells.grid, cells.enclosures
    if grid.box.dim != 2:
        raise PolytopeError(
            f"fit_polytope is implemented for 2-D state spaces, got {grid.box.dim}-D"
        )
    if cells.is_empty:
        raise EmptySetError(
            "the inner cell set is empty: no cell of X has an input that keeps it inside "
            "(the (robust) CIS is empty at this resolution, or X/U/W admit none)"
        )
    lo, wd = grid.box.lo, grid.box.width
    ang = 2 * np.pi * np.arange(config.n_directions) / config.n_directions
    D = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    D[np.abs(D) < 1e-15] = 0.0
    ids = np.flatnonzero(cells.inner.ravel())
    cs = (grid.centres(ids) - lo) / wd  # scaled centres of inner cells
    hws = grid.cell_width / 2.0 / wd
    bt = np.max(cs @ D.T + np.abs(D) @ hws, axis=0)  # support of the inner cells
    eps = 1e-7
    extra_A = contained_in.A * wd[None, :] if contained_in is not None else np.empty((0, 2))
    extra_b = contained_in.b - contained_in.A @ lo if contained_in is not None else np.empty(0)

    A_all = np.vstack([D, extra_A])
    unit_square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])

    def polygon(btv: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """Vertices (scaled, CCW) and the mask of rows that carry an edge (the others are
        redundant), by clipping the unit square (= X) with every row — no LP."""
        b_all = np.concatenate([btv, extra_b])
        V = unit_square
        for a, bk in zip(A_all, b_all, strict=True):
            V = _clip_polygon(V, a, float(bk))
            if len(V) == 0:
                break
        if len(V) < 3:
            return V, np.zeros(len(b_all), dtype=bool)
        on = np.abs(V @ A_all.T - b_all[None, :]) <= 1e-9
        return V, on.sum(axis=0) >= 2

    def area_of(btv: NDArray[np.float64]) -> float:
        V, _ = polygon(btv)
        return float(_clipped_areas(V, D[0], np.array([np.inf]))[0]) if len(V) >= 3 else 0.0

    def unscaled(btv: NDArray[np.float64], *, reduce: bool = True) -> Polytope:
        A = A_all / wd[None, :]
        b = np.concatenate([btv, extra_b]) + A @ lo
        if reduce:
            _, active = polygon(btv)
            if active.any():  # fewer rows: a faster certificate (the set is the same)
                A, b = A[active], b[active]
        return Polytope(A, b)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(desc="fit polytope (certify rounds)", leave=False)

    def check(btv: NDArray[np.float64]) -> Certificate:
        if bar is not None:
            bar.update(1)
        return certify(unscaled(btv), enc, meet_tol=config.meet_tol)

    def cut(btv: NDArray[np.float64]) -> tuple[NDArray[np.float64], Certificate, int]:
        """Cut failing cells off until the certificate holds (offsets only decrease)."""
        btv = btv.copy()
        rounds = 0
        c = check(btv)
        while not c.holds or c.n_cells == 0:
            if c.n_cells == 0:
                raise EmptySetError(
                    "the polytope shrank to nothing before it could be certified: no certified "
                    "(robust) control invariant polytope at this resolution"
                )
            rounds += 1
            if rounds > config.max_iterations:
                raise EmptySetError(
                    f"no certified polytope after {config.max_iterations} cut rounds "
                    f"({c.failing.size} cells still fail)"
                )
            V, _ = polygon(btv)
            if len(V) < 3:
                raise EmptySetError("the polytope shrank to nothing before it could be certified")
            fc = (grid.centres(c.failing) - lo) / wd
            need = fc @ D.T - np.abs(D) @ hws - eps  # offset per direction that cuts the cell off
            btv = _cover_cuts(V, D, btv, need)
            c = check(btv)
        return btv, c, rounds

    start = bt.copy()  # the support of the inner cells: facets never go beyond it

    def regrow(btv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Push each active facet back out by bisection while the certificate holds."""
        _, active = polygon(btv)
        for k in np.flatnonzero(active[: config.n_directions]):
            lo_k, hi_k = btv[k], start[k]
            if hi_k - lo_k <= 1e-6:
                continue
            for _ in range(config.regrow_steps):
                mid = 0.5 * (lo_k + hi_k)
                trial = btv.copy()
                trial[k] = mid
                if check(trial).holds:
                    lo_k, btv = mid, trial
                else:
                    hi_k = mid
        return btv

    bt, cert, it = cut(bt)
    bt = regrow(bt)
    area = area_of(bt)
    for _ in range(config.recut_passes):
        # release one active facet to the support of the cells and cut again: the cover may now
        # choose other facets; keep the result if it is larger
        improved = False
        _, active = polygon(bt)
        for k in np.flatnonzero(active[: config.n_directions]):
            trial = bt.copy()
            trial[k] = start[k]
            try:
                tb, _, rounds = cut(trial)
            except EmptySetError:
                continue
            it += rounds
            tb = regrow(tb)
            ta = area_of(tb)
            if ta > area * (1.0 + 1e-6):
                bt, area, improved = tb, ta, True
        if not improved:
            break
    if bar is not None:
        bar.close()
    poly = unscaled(bt, reduce=False).remove_redundant()  # LP-exact reduction for the result
    cert = certify(poly, enc, meet_tol=config.meet_tol)
    if not cert.holds:  # dropping redundant rows cannot change the set; guard anyway
        raise PolytopeError("internal error: the reduced polytope lost its certificate")
    return FitResult(
        polytope=poly,
        certificate=cert,
        iterations=it,
        area=poly.area(),
        cell_area=float(cells.inner.sum()) * grid.cell_volume,
        seconds=time.perf_counter() - t0,
    )


# ---------------------------------------------------------------------------------------------
# Backup table
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BackupTable:
    """Certified safe inputs for every cell that meets ``R`` (paper Sec. 3.2, the backup of the
    Safety Supervisor once ``maxItr`` is reached).

    Attributes:
        grid: the cell grid.
        inputs: grid inputs, shape ``(n_in, n_u)``.
        cells: flat ids of the cells covered, sorted, shape ``(k,)``.
        safe: certified inputs per cell, bool ``(k, n_in)``; every row has at least one.
        best: per cell, the index of the certified input with the largest margin to the boundary
            of ``R``, shape ``(k,)``.
    """

    grid: Grid
    inputs: NDArray[np.float64]
    cells: NDArray[np.int64]
    safe: NDArray[np.bool_]
    best: NDArray[np.int64]

    @classmethod
    def from_certificate(cls, cert: Certificate, enc: Enclosures) -> BackupTable:
        """The table of a certificate that holds."""
        if not cert.holds:
            raise PolytopeError(
                f"cannot build a backup table from a failed certificate "
                f"({cert.failing.size} cells without a certified input)"
            )
        margin = np.where(cert.safe, cert.margin, np.inf)
        best = np.argmin(margin, axis=1).astype(np.int64)
        return cls(enc.grid, enc.inputs, cert.cells.astype(np.int64), cert.safe.copy(), best)

    def _rows(self, x: ArrayLike) -> NDArray[np.int64]:
        xa = np.atleast_2d(np.asarray(x, dtype=np.float64))
        if xa.shape[1] != self.grid.box.dim or not np.all(np.isfinite(xa)):
            raise SpecError(f"states must be finite with {self.grid.box.dim} coordinates")
        flat = self.grid.locate(xa)
        pos = np.searchsorted(self.cells, flat)
        pos = np.clip(pos, 0, self.cells.size - 1)
        found = (flat >= 0) & (self.cells[pos] == flat)
        if not np.all(found):
            bad = xa[int(np.flatnonzero(~found)[0])]
            raise SpecError(
                f"state {bad.tolist()} is not in a cell of the backup table (it is outside R)"
            )
        return pos

    def backup_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """A certified safe input for ``x`` in ``R``: shape ``(n_u,)`` for one state, ``(n, n_u)``
        for a batch. Raises :class:`SpecError` for a state outside the table."""
        xa = np.asarray(x, dtype=np.float64)
        u = self.inputs[self.best[self._rows(xa)]]
        return u[0] if xa.ndim == 1 else u

    def safe_inputs(self, x: ArrayLike) -> NDArray[np.float64]:
        """All certified inputs for one state ``x`` in ``R``, shape ``(k, n_u)``, best first."""
        row = int(self._rows(np.asarray(x, dtype=np.float64).reshape(1, -1))[0])
        idx = np.flatnonzero(self.safe[row])
        idx = np.concatenate([[self.best[row]], idx[idx != self.best[row]]])
        return self.inputs[idx]

    @property
    def median_safe_inputs(self) -> float:
        """Median number of certified inputs per cell."""
        return float(np.median(self.safe.sum(axis=1))) if self.cells.size else 0.0


# ---------------------------------------------------------------------------------------------
# The invariant set container, hashing and persistence
# ---------------------------------------------------------------------------------------------
def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def model_hash(spec: PlantSpec, model: dict[str, Any], robust: bool) -> str:
    """SHA-256 of what a set depends on physically: spec (boxes, ``dt``, ``W``), model, robust."""
    key = {"format": FORMAT_VERSION, "spec": spec.to_dict(), "model": model, "robust": robust}
    return hashlib.sha256(_canonical(key).encode()).hexdigest()


def config_hash(mhash: str, cis: CISConfig, fit: FitConfig, extra: dict[str, Any]) -> str:
    """SHA-256 of the model hash plus the computation settings (decides reuse in a study)."""
    key = {"model_hash": mhash, "cis": to_dict(cis), "fit": to_dict(fit), "extra": extra}
    return hashlib.sha256(_canonical(key).encode()).hexdigest()


@dataclass
class InvariantSet:
    """A certified (robust) control invariant polytope with its cells and backup table.

    Attributes:
        polytope: ``R = {x : A x <= b}``, certified control invariant (robust: for all ``w`` in
            ``W``).
        backup: certified safe inputs for every cell meeting ``R``.
        inner: the sound inner cell set (bool, grid shape).
        outer: the outer cell approximation (bool, grid shape) or None.
        robust: whether this is an RCIS.
        spec: the plant specification the set was computed for.
        model: identity of the model (name and parameters).
        metadata: settings, statistics and timings (JSON-ready).
        enclosures: the successor enclosures (in memory only; None after loading).
    """

    polytope: Polytope
    backup: BackupTable
    inner: NDArray[np.bool_]
    outer: NDArray[np.bool_] | None
    robust: bool
    spec: PlantSpec
    model: dict[str, Any]
    metadata: dict[str, Any]
    enclosures: Enclosures | None = None

    @property
    def grid(self) -> Grid:
        """The cell grid."""
        return self.backup.grid

    @property
    def model_hash(self) -> str:
        """Hash of spec, model and robustness (see :func:`model_hash`)."""
        return model_hash(self.spec, self.model, self.robust)

    def contains(self, x: ArrayLike, tol: float = 0.0) -> Any:
        """Whether ``x`` lies in ``R`` (bool or bool array)."""
        return self.polytope.contains(x, tol)

    def backup_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """A certified safe input for ``x`` in ``R`` (see :meth:`BackupTable.backup_input`)."""
        return self.backup.backup_input(x)

    def certify(self, enc: Enclosures | None = None) -> Certificate:
        """Re-run the certificate (needs enclosures: the stored ones or a recomputed set)."""
        enc = enc or self.enclosures
        if enc is None:
            raise ValueError("no enclosures in memory: recompute them with successor_enclosures")
        return certify(self.polytope, enc)

    # ---- persistence
    def save(self, path: str | Path) -> Path:
        """Write ``path`` (JSON: A, b, grid, inputs, spec, model, W, dt, metadata, hashes) and the
        sibling ``<stem>.npz`` (cells, backup table) it names and checksums. Both are atomic."""
        path = Path(path)
        npz_path = path.with_suffix(".npz")
        buf = io.BytesIO()
        arrays = {
            "inner": self.inner,
            "outer": self.outer if self.outer is not None else np.zeros((0,), bool),
            "backup_cells": self.backup.cells,
            "backup_safe": np.packbits(self.backup.safe, axis=1),
            "backup_best": self.backup.best,
        }
        np.savez_compressed(buf, **arrays)
        data = buf.getvalue()
        write_bytes_atomic(npz_path, data)
        doc = {
            "format": FORMAT_VERSION,
            "kind": "RCIS" if self.robust else "CIS",
            "robust": self.robust,
            "polytope": self.polytope.to_dict(),
            "grid": self.grid.to_dict(),
            "inputs": self.backup.inputs.tolist(),
            "spec": self.spec.to_dict(),
            "model": self.model,
            "dt": self.spec.dt,
            "W": self.spec.W.to_dict(),
            "metadata": self.metadata,
            "arrays": {"file": npz_path.name, "sha256": hashlib.sha256(data).hexdigest()},
            "model_hash": self.model_hash,
        }
        doc["file_hash"] = hashlib.sha256(_canonical(_hashable(doc)).encode()).hexdigest()
        write_json_atomic(path, doc)
        return path


def _hashable(doc: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in doc.items() if k != "file_hash"}


def _spec_from_dict(d: dict[str, Any]) -> PlantSpec:
    def box(b: dict[str, Any]) -> Box:
        return Box(tuple(b["low"]), tuple(b["high"]))

    return PlantSpec(
        name=d["name"],
        state_names=tuple(d["state_names"]),
        state_units=tuple(d["state_units"]),
        input_names=tuple(d["input_names"]),
        input_units=tuple(d["input_units"]),
        disturbance_names=tuple(d["disturbance_names"]),
        disturbance_units=tuple(d["disturbance_units"]),
        X=box(d["X"]),
        U=box(d["U"]),
        W=box(d["W"]),
        dt=float(d["dt"]),
    )


def load_invariant_set(
    path: str | Path,
    *,
    expected_spec: PlantSpec | None = None,
    expected_model: dict[str, Any] | None = None,
    robust: bool | None = None,
) -> InvariantSet:
    """Load a set written by :meth:`InvariantSet.save` and check it.

    Raises:
        FileNotFoundError: the JSON or its ``.npz`` is missing.
        CorruptFileError: unparsable, truncated, or edited (hash or checksum mismatch).
        SetMismatchError: the set is for another spec/model/robustness than expected.
    """
    path = Path(path)
    doc = read_json(path)
    try:
        if doc.get("format") != FORMAT_VERSION:
            raise CorruptFileError(
                f"{path}: set file format {doc.get('format')!r}, expected {FORMAT_VERSION}"
            )
        stored = doc["file_hash"]
        if hashlib.sha256(_canonical(_hashable(doc)).encode()).hexdigest() != stored:
            raise CorruptFileError(f"{path}: content does not match its file_hash (edited?)")
        spec = _spec_from_dict(doc["spec"])
        is_robust = bool(doc["robust"])
        if model_hash(spec, doc["model"], is_robust) != doc["model_hash"]:
            raise CorruptFileError(f"{path}: model_hash does not match the stored spec/model")
        npz_path = path.with_name(doc["arrays"]["file"])
        data = npz_path.read_bytes()
        if hashlib.sha256(data).hexdigest() != doc["arrays"]["sha256"]:
            raise CorruptFileError(f"{npz_path}: checksum mismatch (truncated or from another run)")
        with np.load(io.BytesIO(data)) as z:
            arrays = {k: z[k] for k in z.files}
        grid = Grid.from_dict(doc["grid"])
        inputs = np.asarray(doc["inputs"], dtype=np.float64)
        polytope = Polytope.from_dict(doc["polytope"])
    except FileNotFoundError:
        raise
    except CorruptFileError:
        raise
    except (AttributeError, KeyError, TypeError, ValueError, OSError) as e:
        raise CorruptFileError(f"{path}: not a valid set file ({type(e).__name__}: {e})") from e
    if expected_spec is not None or expected_model is not None or robust is not None:
        want_spec = expected_spec or spec
        want_model = expected_model if expected_model is not None else doc["model"]
        want_robust = is_robust if robust is None else robust
        if model_hash(want_spec, want_model, want_robust) != doc["model_hash"]:
            diffs = []
            if want_spec.to_dict() != spec.to_dict():
                diffs.append("plant spec (boxes, dt, W)")
            if _canonical(want_model) != _canonical(doc["model"]):
                diffs.append("model parameters")
            if want_robust != is_robust:
                diffs.append(f"robust ({is_robust} in the file, {want_robust} expected)")
            raise SetMismatchError(
                f"{path} was computed for another configuration (differs in: "
                f"{', '.join(diffs) or 'format'}); recompute it with `plantsim sets compute`"
            )
    n_in = inputs.shape[0]
    safe = np.unpackbits(arrays["backup_safe"], axis=1, count=n_in).astype(bool)
    backup = BackupTable(
        grid, inputs, arrays["backup_cells"].astype(np.int64), safe, arrays["backup_best"]
    )
    outer = arrays["outer"] if arrays["outer"].size else None
    return InvariantSet(
        polytope=polytope,
        backup=backup,
        inner=arrays["inner"].astype(bool),
        outer=None if outer is None else outer.astype(bool),
        robust=is_robust,
        spec=spec,
        model=doc["model"],
        metadata=doc["metadata"],
    )


def compute_invariant_set(
    model: EnclosureModel,
    config: CISConfig | None = None,
    fit: FitConfig | None = None,
    *,
    robust: bool = False,
    contained_in: Polytope | None = None,
    progress: bool = False,
) -> InvariantSet:
    """Cells, certified polytope and backup table of the (robust) CIS of ``model``.

    Raises:
        EmptySetError: the inner cell set is empty or no certified polytope was found.
    """
    config = config or CISConfig()
    fit = fit or FitConfig()
    t0 = time.perf_counter()
    cells = compute_cells(model, config, robust=robust, progress=progress)
    res = fit_polytope(cells, fit, contained_in=contained_in, progress=progress)
    backup = BackupTable.from_certificate(res.certificate, cells.enclosures)
    stats = {
        **cells.stats,
        "fit_iterations": res.iterations,
        "fit_seconds": res.seconds,
        "total_seconds": time.perf_counter() - t0,
        "inner_fraction_of_X": cells.inner_fraction,
        "outer_fraction_of_X": cells.outer_fraction,
        "polytope_area": res.area,
        "inner_cell_area": res.cell_area,
        "polytope_fraction_of_inner": res.fraction,
        "certified_cells": res.certificate.n_cells,
        "median_safe_inputs": backup.median_safe_inputs,
    }
    metadata = {
        "cis_config": to_dict(config),
        "fit_config": to_dict(fit),
        "stats": stats,
        "contained_in": contained_in.to_dict() if contained_in is not None else None,
    }
    return InvariantSet(
        polytope=res.polytope,
        backup=backup,
        inner=cells.inner,
        outer=cells.outer,
        robust=robust,
        spec=model.spec,
        model=model.to_dict(),
        metadata=metadata,
        enclosures=cells.enclosures,
    )


def load_set(
    path: str | Path,
    expected_spec: PlantSpec | None = None,
    expected_params: CSTRParameters | dict[str, Any] | None = None,
    *,
    robust: bool | None = None,
) -> InvariantSet:
    """Load a set file and, if given, check it is for ``expected_spec`` / ``expected_params``.

    ``expected_params`` is a :class:`CSTRParameters` (the CSTR model) or a model identity dict
    (``EnclosureModel.to_dict()``). A corrupt or partial file raises
    :class:`~plantsim.io.CorruptFileError`, a set for another plant/config
    :class:`SetMismatchError`.

    Example:
        >>> # R = load_set("results/sets/cis.json", CSTR_SPEC, CSTRParameters()).polytope
    """
    if isinstance(expected_params, CSTRParameters):
        spec = expected_spec or CSTR_SPEC
        expected_model: dict[str, Any] | None = CSTREnclosureModel(expected_params, spec).to_dict()
    else:
        expected_model = expected_params
    return load_invariant_set(
        path, expected_spec=expected_spec, expected_model=expected_model, robust=robust
    )
