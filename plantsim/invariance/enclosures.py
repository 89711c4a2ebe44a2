"""Successor enclosures of every (cell, input) pair (pipeline step 2).

A box that contains ``f(x, u, w)`` for every ``x`` in the cell (and every ``w`` in the covered
disturbance box): a Dormand–Prince 5(4) centre trajectory plus a radius from the Metzler growth
bound (:func:`growth_bound`) over Picard a-priori enclosures. What is guaranteed, and under which
assumption, is stated in the :mod:`plantsim.invariance` docstring. The Dormand–Prince
coefficients and the small batched linear algebra are public because the sound robust check
(``controllers/safety/sound.py``) reuses them.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plantsim.invariance.grid import Grid, check_grid_counts, input_grid, input_halfwidth
from plantsim.invariance.models import EnclosureModel, ModelEvaluationError
from plantsim.invariance.settings import CISConfig
from plantsim.spec import Box, SpecError

__all__ = [
    "DP_A",
    "DP_B",
    "DP_C",
    "DP_E",
    "MAX_SQUARINGS",
    "TAYLOR_ORDER",
    "WIDEN0",
    "Enclosures",
    "growth_bound",
    "matmul",
    "matvec",
    "pair_enclosures",
    "successor_enclosures",
]

# Dormand-Prince 5(4): nodes, stage weights, 5th-order weights, error weights.
DP_C = np.array([0.0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1.0])
DP_A = [
    [],
    [1 / 5],
    [3 / 40, 9 / 40],
    [44 / 45, -56 / 15, 32 / 9],
    [19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729],
    [9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656],
]
DP_B = np.array([35 / 384, 0.0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84])
DP_E = np.array(
    [71 / 57600, 0.0, -71 / 16695, 71 / 1920, -17253 / 339200, 22 / 525, -1 / 40]
)  # 5th-order minus embedded 4th-order weights (last entry: the FSAL stage)

TAYLOR_ORDER = 10
"""Order of the Taylor series of the growth bound's matrix exponential."""
MAX_SQUARINGS = 14
"""Pairs whose scaled growth matrix has norm above ``2**MAX_SQUARINGS`` are rejected."""
WIDEN0 = 0.3
"""First widening of the a-priori box around the Euler hull of a substep (fraction of width)."""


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


def matvec(M: NDArray[np.float64], v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Batched ``M @ v`` for tiny matrices (explicit loops beat einsum/matmul here)."""
    n = v.shape[1]
    out = np.empty_like(v)
    for i in range(n):
        acc = M[:, i, 0] * v[:, 0]
        for j in range(1, n):
            acc = acc + M[:, i, j] * v[:, j]
        out[:, i] = acc
    return out


def matmul(A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:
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


def growth_bound(
    L: NDArray[np.float64], d: NDArray[np.float64], r: NDArray[np.float64], h: float, scale: Any
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Upper bound of ``exp(L h) r + ∫_0^h exp(L s) ds d`` for Metzler ``L`` (batched).

    Uses the augmented matrix ``M = [[L, d], [0, 0]] h`` in coordinates scaled by ``scale``
    (``exp(M) [r; 1]`` is the wanted bound) and a Taylor series of order ``TAYLOR_ORDER``. Where
    the scaled ∞-norm ``ρ`` is at most 1 the series is applied to ``v = [r; 1]`` directly;
    elsewhere (stiff excursions) ``exp(M / 2^s)`` is bounded entrywise and squared ``s`` times,
    ``2^s >= ρ``. Either way the truncation remainder bound ``ρ^(K+1) / (K+1)! / (1 - ρ / (K+2))``
    (times ``‖v‖_∞`` for the vector form) is added to every entry. ``exp(M) ≥ 0`` for a Metzler
    ``M``, so entrywise upper bounds stay upper bounds under products. Returns the new radius and
    a mask of pairs with ``ρ > 2^MAX_SQUARINGS`` (rejected).
    """
    n = r.shape[1]
    K = TAYLOR_ORDER
    Ls = L * (scale[None, None, :] / scale[None, :, None]) * h  # D^-1 L D h
    ds = d / scale[None, :] * h
    vs = r / scale[None, :]
    rho = (np.abs(Ls).sum(axis=2) + np.abs(ds)).max(axis=1)  # ∞-norm of the augmented matrix
    too_big = ~(rho <= 2.0**MAX_SQUARINGS)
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
            term = (matvec(Le, term) + de * aug[:, None]) / k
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
            term = matmul(term, M) / k
            E = E + term
        E = E + rem_of(float(rho[idx].max()) / m)
        for _ in range(int(s_val)):
            E = matmul(E, E) * (1.0 + 1e-12)
        v = np.concatenate([vs[idx], np.ones((idx.size, 1))], axis=1)
        out[idx] = matvec(E, v)[:, :n]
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

    See the :mod:`plantsim.invariance` docstring for what is guaranteed and under which assumption.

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
    check_grid_counts(spec, config.n_cells, config.n_inputs)
    grid = Grid(spec.X, tuple(config.n_cells))
    inputs = input_grid(spec.U, tuple(config.n_inputs))
    n_x = spec.n_x
    tracker = _Tracker(model, config, grid, w_box, u_interval)
    n_in = inputs.shape[0]
    n_pairs = grid.n_cells * n_in
    Z = np.full((n_pairs, n_x), np.nan)
    R = np.full((n_pairs, n_x), np.nan)
    t0 = time.perf_counter()

    def run(pids: NDArray[np.int64], substeps: int, label: str) -> None:
        starts = range(0, pids.size, config.chunk)
        if progress:
            from plantsim.progress import progress as progress_bar

            starts = progress_bar(starts, desc=label, unit="chunk", leave=False)
        for start in starts:
            pid = pids[start : start + config.chunk]
            z, r = tracker.track(pid // n_in, inputs[pid % n_in], substeps)
            Z[pid], R[pid] = z, r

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
        w_box=tracker.w_box,
        u_halfwidth=tracker.u_r,
        seconds=time.perf_counter() - t0,
    )


def pair_enclosures(
    model: EnclosureModel,
    config: CISConfig,
    cells: NDArray[np.int64],
    u: NDArray[np.float64],
    *,
    w_box: Box | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Successor boxes of chosen (cell, input) pairs: the inner pass of
    :func:`successor_enclosures` for these pairs only (same substeps, pads and rejections).

    A pair's box is as sound as the full pass's; it can differ from it by round-off only in the
    Taylor remainder, which is bounded per chunk (the largest norm among the chunk's pairs).

    Args:
        model: the plant model.
        config: grid and margins (``n_inputs`` is not used: the inputs are given).
        cells: flat cell ids of the grid of ``model.spec.X`` with ``config.n_cells``, ``(k,)``.
        u: one input per pair, shape ``(k, n_u)``.
        w_box: disturbances to cover; ``{0}`` if None.

    Returns:
        ``(z, r, valid)``: centres and radii ``(k, n_x)`` (NaN where rejected) and the mask of
        accepted pairs ``(k,)``.

    Raises:
        ModelEvaluationError: the model's right-hand side is not finite at a cell centre.
    """
    spec = model.spec
    grid = Grid(spec.X, tuple(config.n_cells))
    tracker = _Tracker(model, config, grid, w_box, False)
    cells = np.asarray(cells, dtype=np.int64).reshape(-1)
    u = np.asarray(u, dtype=np.float64).reshape(cells.size, spec.n_u)
    Z = np.full((cells.size, spec.n_x), np.nan)
    R = np.full((cells.size, spec.n_x), np.nan)
    for start in range(0, cells.size, config.chunk):
        sl = slice(start, start + config.chunk)
        Z[sl], R[sl] = tracker.track(cells[sl], u[sl], config.substeps)
    valid = np.all(np.isfinite(Z) & np.isfinite(R), axis=1)
    return Z, R, valid


class _Tracker:
    """The enclosure of one chunk of pairs over ``dt`` (what the passes share)."""

    def __init__(
        self,
        model: EnclosureModel,
        config: CISConfig,
        grid: Grid,
        w_box: Box | None,
        u_interval: bool,
    ) -> None:
        spec = model.spec
        n_u, n_w = spec.n_u, spec.n_w
        if w_box is None:
            w_box = Box(tuple([0.0] * n_w), tuple([0.0] * n_w))
        if w_box.dim != n_w:
            raise SpecError(f"w_box must be {n_w}-D, got {w_box.dim}-D")
        self.model, self.config, self.grid, self.spec = model, config, grid, spec
        self.w_box = w_box
        self.w_c = w_box.center
        self.w_r = w_box.width / 2.0
        self.u_r = input_halfwidth(spec.U, tuple(config.n_inputs)) if u_interval else np.zeros(n_u)
        self.scale = spec.X.width
        margin = config.outer_region_margin if u_interval else config.region_margin
        self.reg_lo = spec.X.lo - margin * self.scale
        self.reg_hi = spec.X.hi + margin * self.scale
        self.pad = config.pad_abs * self.scale

    def rhs(self, x: NDArray[np.float64], u: NDArray[np.float64]) -> NDArray[np.float64]:
        return self.model.rhs(x, u, np.broadcast_to(self.w_c, (x.shape[0], self.spec.n_w)))

    def jb(self, lo: NDArray[np.float64], hi: NDArray[np.float64], u: NDArray[np.float64]) -> Any:
        n, n_w, u_r, infl = lo.shape[0], self.spec.n_w, self.u_r, self.config.jacobian_inflation
        J = self.model.jacobian_bounds(
            lo,
            hi,
            u - u_r,
            u + u_r,
            np.broadcast_to(self.w_box.lo, (n, n_w)),
            np.broadcast_to(self.w_box.hi, (n, n_w)),
        )
        with np.errstate(invalid="ignore"):
            jlo = J.jx_lo - infl * np.abs(J.jx_lo)
            jhi = J.jx_hi + infl * np.abs(J.jx_hi)
            jabs = np.maximum(np.abs(jlo), np.abs(jhi))
            ju = J.ju_abs * (1.0 + infl)
            jw = J.jw_abs * (1.0 + infl)
        return jlo, jhi, jabs, ju, jw

    def forcing(self, ju: NDArray[np.float64], jw: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.einsum("pij,j->pi", ju, self.u_r) + np.einsum("pij,j->pi", jw, self.w_r)

    def track(
        self, cell: NDArray[np.int64], u: NDArray[np.float64], substeps: int
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(z, r)`` after ``dt`` for the pairs ``(cell[i], u[i])``; NaN rows where rejected."""
        grid, config = self.grid, self.config
        hk = self.spec.dt / substeps
        Z = np.full((cell.size, self.spec.n_x), np.nan)
        R = np.full((cell.size, self.spec.n_x), np.nan)
        z = grid.centres(cell)
        r = np.broadcast_to(grid.cell_width / 2.0 * (1.0 + 1e-12), z.shape).copy()
        f0 = self.rhs(z, u)
        if not np.all(np.isfinite(f0)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(f0), axis=1))[0])
            raise ModelEvaluationError(
                f"the model's right-hand side is not finite at x = {z[bad].tolist()}, "
                f"u = {u[bad].tolist()}, w = {self.w_c.tolist()} (inside X): fix the model"
            )
        alive = np.arange(cell.size)  # local indices of pairs still tracked
        for _ in range(substeps):
            if alive.size == 0:
                break
            with np.errstate(all="ignore"):
                ok, z, r, f0 = _substep(
                    z, r, f0, u[alive], hk, self.rhs, self.jb, self.forcing, config, self.pad,
                    self.scale,
                )  # fmt: skip
                ok &= np.all((z - r >= self.reg_lo) & (z + r <= self.reg_hi), axis=1)
            alive = alive[ok]
            z, r, f0 = z[ok], r[ok], f0[ok]
        if alive.size:
            good = np.all(np.isfinite(z) & np.isfinite(r), axis=1)
            Z[alive[good]] = z[good]
            R[alive[good]] = r[good]
        return Z, R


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
    b_lo, b_hi = b_lo - WIDEN0 * wid, b_hi + WIDEN0 * wid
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
        spread = matvec(jabs, rb) + forcing(ju, jw)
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
    r_new, too_big = growth_bound(L, d, r, h, scale)
    # centre: one Dormand-Prince 5(4) step, FSAL
    ks = [f0]
    for i in range(1, 6):
        zi = z + h * sum(a * k for a, k in zip(DP_A[i], ks, strict=False))
        ks.append(rhs(zi, u))
    z_new = z + h * sum(b * k for b, k in zip(DP_B, ks, strict=True))
    f_new = rhs(z_new, u)
    ks.append(f_new)
    err = h * sum(e * k for e, k in zip(DP_E, ks, strict=True) if e != 0.0)
    r_new = r_new + config.pad_factor * np.abs(err) + pad
    ok = accepted & ~too_big
    ok &= np.all(np.isfinite(z_new) & np.isfinite(r_new) & np.isfinite(f_new), axis=1)
    return ok, z_new, r_new, f_new
