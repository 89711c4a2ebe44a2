"""Fitting a certified polytope to the inner cells (pipeline step 5, 2-D state spaces):
greedy weighted set-cover cuts until :func:`~plantsim.invariance.certify` holds, then facets
pushed back out by bisection."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from plantsim.invariance.certificate import Certificate, certify
from plantsim.invariance.fixed_point import CellSets
from plantsim.invariance.settings import FitConfig
from plantsim.sets import EmptySetError, Polytope, PolytopeError

__all__ = ["FitResult", "fit_polytope"]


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
    n_directions: int = 0
    """Facet directions of the polytope."""
    attempts: tuple[tuple[int, float], ...] = ()
    """Adaptive fit: ``(directions, share of the cells kept)`` per count tried (0 if none was
    certified); empty for a fixed count."""
    note: str = ""
    """Adaptive fit: why ``min_retention`` was not reached (empty if it was)."""

    @property
    def fraction(self) -> float:
        """Area of the polytope over the area of the inner cell set."""
        return self.area / self.cell_area if self.cell_area > 0 else 0.0


def _kind(cells: CellSets) -> str:
    return "robust control invariant" if cells.robust else "control invariant"


def _shrank(cells: CellSets, n_dir: int) -> str:
    return (
        f"the polytope with {n_dir} facet directions shrank to nothing before it could be "
        f"certified: no certified {_kind(cells)} polytope with {n_dir} directions at this "
        "resolution"
    )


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

    With ``config.adaptive`` the fit is repeated with ``n_directions``, twice as many, and so on
    up to ``max_directions``, and stops at the first polytope that keeps ``min_retention`` of
    the inner cells' area. If none does, the polytope that keeps the most is returned with a
    :attr:`FitResult.note` that says so.

    Args:
        cells: the cell computation (its enclosures decide the certificate).
        config: fit settings.
        contained_in: an extra polytope the result must lie in (e.g. the CIS for the RCIS).
        progress: show a tqdm progress bar.

    Raises:
        EmptySetError: the inner cell set is empty, or no certified polytope remains (with
            every count of directions tried).
        PolytopeError: the state space is not 2-D (the fit is implemented for 2-D).
    """
    config = config or FitConfig()
    if cells.grid.box.dim != 2:
        raise PolytopeError(
            f"fit_polytope is implemented for 2-D state spaces, got {cells.grid.box.dim}-D"
        )
    if cells.is_empty:
        what = "robust CIS" if cells.robust else "CIS"
        raise EmptySetError(
            "the inner cell set is empty: no cell of X has an input that keeps it inside "
            f"(the {what} is empty at this resolution, or X/U/W admit none)"
        )
    if not config.adaptive:
        try:
            return _fit_fixed(cells, config, config.n_directions, contained_in, progress)
        except EmptySetError as e:
            raise EmptySetError(
                f"{e}; with fit.adaptive = true the fit tries more facet directions"
            ) from None
    counts = [config.n_directions]
    while 2 * counts[-1] <= config.max_directions:
        counts.append(2 * counts[-1])
    attempts: list[tuple[int, float]] = []
    best: FitResult | None = None
    t0 = time.perf_counter()
    for n_dir in counts:
        try:
            res = _fit_fixed(cells, config, n_dir, contained_in, progress)
        except EmptySetError:
            attempts.append((n_dir, 0.0))
            continue
        attempts.append((n_dir, res.fraction))
        if best is None or res.fraction > best.fraction:
            best = res
        if res.fraction >= config.min_retention:
            break
    tried = ", ".join(f"{n}: {100 * f:.1f}%" for n, f in attempts)
    advice = (
        "a convex polytope cannot reach it from these cells; use a finer grid (cis.n_cells), "
        "more facet directions (fit.max_directions), or a lower fit.min_retention"
    )
    if best is None:
        raise EmptySetError(
            f"no certified {_kind(cells)} polytope with {counts[0]} to {counts[-1]} facet "
            f"directions (each fit shrank to nothing or ran out of cut rounds; fit.min_retention = "
            f"{100 * config.min_retention:.0f}%): {advice}"
        )
    best.attempts = tuple(attempts)
    best.seconds = time.perf_counter() - t0
    if best.fraction < config.min_retention:
        best.note = (
            f"the certified {_kind(cells)} polytope keeps {100 * best.fraction:.1f}% of the "
            f"cells at best ({best.n_directions} directions; tried {tried}), short of "
            f"fit.min_retention = {100 * config.min_retention:.0f}%: {advice}"
        )
    return best


def _fit_fixed(
    cells: CellSets,
    config: FitConfig,
    n_dir: int,
    contained_in: Polytope | None,
    progress: bool,
) -> FitResult:
    """:func:`fit_polytope` with ``n_dir`` facet directions."""
    t0 = time.perf_counter()
    grid, enc = cells.grid, cells.enclosures
    lo, wd = grid.box.lo, grid.box.width
    ang = 2 * np.pi * np.arange(n_dir) / n_dir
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
        from plantsim.progress import progress as progress_bar

        bar = progress_bar(desc="fit polytope (certify rounds)", leave=False)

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
                raise EmptySetError(_shrank(cells, n_dir))
            rounds += 1
            if rounds > config.max_iterations:
                raise EmptySetError(
                    f"no certified polytope after {config.max_iterations} cut rounds "
                    f"({c.failing.size} cells still fail)"
                )
            V, _ = polygon(btv)
            if len(V) < 3:
                raise EmptySetError(_shrank(cells, n_dir))
            fc = (grid.centres(c.failing) - lo) / wd
            need = fc @ D.T - np.abs(D) @ hws - eps  # offset per direction that cuts the cell off
            btv = _cover_cuts(V, D, btv, need)
            c = check(btv)
        return btv, c, rounds

    start = bt.copy()  # the support of the inner cells: facets never go beyond it

    def regrow(btv: NDArray[np.float64]) -> NDArray[np.float64]:
        """Push each active facet back out by bisection while the certificate holds."""
        _, active = polygon(btv)
        for k in np.flatnonzero(active[:n_dir]):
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
        for k in np.flatnonzero(active[:n_dir]):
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
        n_directions=n_dir,
    )
