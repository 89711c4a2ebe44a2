"""Fixed points on the cell graph (pipeline steps 3 and 4): the sound inner cell set of the
maximal (R)CIS, an outer approximation, and :func:`compute_cells`, which runs both."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plantsim.invariance.enclosures import Enclosures, successor_enclosures
from plantsim.invariance.grid import Grid
from plantsim.invariance.models import EnclosureModel
from plantsim.invariance.settings import CISConfig
from plantsim.spec import Box

__all__ = [
    "CellSets",
    "compute_cells",
    "inner_fixed_point",
    "outer_fixed_point",
    "prefix_sum",
    "rect_count",
]


def prefix_sum(mask: NDArray[np.bool_]) -> NDArray[np.int64]:
    """n-D summed-area table with a zero border: ``S[i+1, j+1] = sum(mask[:i+1, :j+1])``."""
    S = np.zeros(tuple(s + 1 for s in mask.shape), dtype=np.int64)
    acc = mask.astype(np.int64)
    for ax in range(mask.ndim):
        acc = np.cumsum(acc, axis=ax)
    S[tuple(slice(1, None) for _ in mask.shape)] = acc
    return S


def rect_count(S: NDArray[np.int64], lo: NDArray[np.int64], hi: NDArray[np.int64]) -> Any:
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
        S = prefix_sum(~keep.reshape(g.shape))
        ids = np.flatnonzero(keep)
        cnt = rect_count(S, lo[ids], hi[ids])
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
        S = prefix_sum(keep.reshape(g.shape))
        ids = np.flatnonzero(keep)
        still = np.ones(ids.size, dtype=bool)
        for enc, (lo, hi, _, meets_x) in zip(encs, rects, strict=True):
            cnt = rect_count(S, lo[ids], hi[ids])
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
