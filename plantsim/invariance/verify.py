"""Re-running a set file's certificate on load, so that a set is trusted because it is checked.

A set file's hashes only say that the file is the one its writer wrote; anyone who edits it can
recompute them. :func:`verify_invariant_set` therefore re-runs, from what the file holds, the
certificate the computation produced (:func:`~plantsim.invariance.certify`):

1. ``R ⊆ X`` (one LP per facet of ``X``) and ``R`` not empty;
2. the cells of the grid that may meet ``R`` (each facet tested alone, the tolerance of the fit)
   are exactly the cells of the backup table;
3. every table input is finite and in ``U``, each cell's chosen input (``best``) one of its
   certified ones;
4. for every such cell, the enclosure of its one-step image under its table input — recomputed
   from the stored cell and input with the stored cell settings (``metadata["cis_config"]``) and
   the set model, for all of ``W`` for an RCIS — lies in ``R``.

Together these prove what the certificate proves: every ``x`` in ``R`` has an input in ``U`` (the
table's) with ``f(x, u, w)`` in ``R`` (for every ``w`` in ``W`` for an RCIS). The file does not hold
the enclosures of all the grid inputs, only the table; the certified inputs other than each
cell's chosen one (``safe``) are not re-verified, and :meth:`BackupTable.backup_input` uses only
the chosen one. A failure raises :class:`SetCertificateError` naming the facet or the cell that
fails with its index and margin.

Verifications are remembered per process, keyed by the SHA-256 of the file's full content (the
JSON document and the ``.npz`` bytes) and the model; nothing about them is written to disk.
"""

from __future__ import annotations

import hashlib
import json
import threading
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from plantsim.config import ConfigError, from_dict
from plantsim.errors import SetCertificateError
from plantsim.invariance.certificate import _meeting_cells
from plantsim.invariance.enclosures import pair_enclosures
from plantsim.invariance.grid import Grid
from plantsim.invariance.models import EnclosureModel
from plantsim.invariance.settings import CISConfig
from plantsim.sets import Polytope
from plantsim.spec import PlantSpec

if TYPE_CHECKING:
    from plantsim.invariance.files import InvariantSet

__all__ = ["SetCertificateError", "Verification", "set_model", "verify_invariant_set"]

INPUT_TOL = 1e-12
"""Rounding allowed when testing a table input against ``U``, as a fraction of ``U``'s width."""


@dataclass(frozen=True)
class Verification:
    """Outcome of a successful :func:`verify_invariant_set`.

    Attributes:
        cells: cells checked (those meeting ``R``, all in the backup table).
        worst_margin: the largest margin of a cell's successor box to the boundary of ``R``
            (a normalised distance, ``<= 0``).
        worst_cell: the flat id of the cell with that margin (-1 without cells).
        seconds: wall time of the verification (s); that of the first one when cached.
        cached: whether the result came from this process's cache.
    """

    cells: int
    worst_margin: float
    worst_cell: int
    seconds: float
    cached: bool = False


_CACHE: dict[str, Verification] = {}
_LOCK = threading.Lock()


def _canonical(obj: Any) -> str:
    """Canonical JSON of ``obj`` (sorted keys, no spaces, no NaN): what the set hashes hash."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def content_key(doc: dict[str, Any], npz_bytes: bytes, model: dict[str, Any]) -> str:
    """SHA-256 of a set file's parsed JSON document, its ``.npz`` bytes and the model identity."""
    h = hashlib.sha256()
    for part in (_canonical(doc).encode(), npz_bytes, _canonical(model).encode()):
        h.update(hashlib.sha256(part).digest())
    return h.hexdigest()


def clear_cache() -> None:
    """Forget the verifications made in this process (the next load re-runs them)."""
    with _LOCK:
        _CACHE.clear()


@dataclass(frozen=True)
class _SpecView:
    """A model evaluated with another spec object (equal boxes and ``dt``: the file's)."""

    inner: Any
    spec: PlantSpec

    def rhs(self, x: Any, u: Any, w: Any) -> Any:
        return self.inner.rhs(x, u, w)

    def jacobian_bounds(self, *args: Any) -> Any:
        return self.inner.jacobian_bounds(*args)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.inner.to_dict())


def set_model(model: dict[str, Any], spec: PlantSpec) -> EnclosureModel:
    """The set model named by a set file's ``model`` identity, for its ``spec``.

    ``{"model": "cstr", "params": ...}`` is the hand-derived CSTR model; any other name is looked
    up in the plant registry with the stored parameter values, and must give the same identity
    (equations hash included).

    Raises:
        SetCertificateError: the model cannot be rebuilt (unknown plant, other equations).
    """
    from plantsim.cstr import CSTRParameters
    from plantsim.invariance.models import CSTREnclosureModel

    name = model.get("model") if isinstance(model, dict) else None
    params = model.get("params") if isinstance(model, dict) else None
    if not isinstance(params, dict):
        raise SetCertificateError(f"the set's model identity {model!r} has no parameter mapping")
    try:
        if name == "cstr" and set(model) == {"model", "params"}:
            built: Any = CSTREnclosureModel(CSTRParameters(**params), spec)
        else:
            from plantsim.plants import get_plant

            built = get_plant(str(name)).with_parameters(**params).enclosure_model()
    except (TypeError, ValueError) as e:
        raise SetCertificateError(
            f"cannot rebuild the set model {name!r} to re-verify the set: {e}"
        ) from e
    if built.to_dict() != model:
        raise SetCertificateError(
            f"the set model {name!r} rebuilt from the registry is not the one the set was "
            f"computed with ({built.to_dict()!r} != {model!r}); pass the model to re-verify it"
        )
    if built.spec.to_dict() != spec.to_dict():
        built = _SpecView(built, spec)
    return built


def _cell_text(grid: Grid, cell: int) -> str:
    idx = tuple(int(i) for i in grid.multi_index([cell])[0])
    lo = grid.box.lo + np.asarray(idx) * grid.cell_width
    hi = lo + grid.cell_width
    box = ", ".join(f"[{a:.6g}, {b:.6g}]" for a, b in zip(lo, hi, strict=True))
    return f"cell {cell} (index {idx}, x in {box})"


def _check_inside_x(P: Polytope, X: Any, tol: float) -> None:
    """``R`` non-empty and inside ``X``; else name the facet of ``R`` that leaves ``X``."""
    from scipy.optimize import linprog

    n = P.dim
    Pn = P.normalized()
    for j in range(n):
        for sign, bound in ((1.0, X.hi[j]), (-1.0, -X.lo[j])):
            c = np.zeros(n)
            c[j] = -sign
            res = linprog(c, A_ub=P.A, b_ub=P.b, bounds=[(None, None)] * n)
            if res.status == 2:
                raise SetCertificateError("the polytope R is empty: there is nothing to certify")
            side = "upper" if sign > 0 else "lower"
            if res.status == 3:
                raise SetCertificateError(
                    f"R is unbounded along coordinate {j}: it is not inside X ({side} bound "
                    f"{sign * bound})"
                )
            if res.status != 0:
                raise SetCertificateError(f"the LP for R's extent failed: {res.message}")
            ext = float(-res.fun)
            if ext > bound + tol:
                x = np.asarray(res.x)
                # of the facets active at that vertex, the one facing the bound most
                gap = np.abs(Pn.A @ x - Pn.b)
                active = gap <= gap.min() + 1e-9 * max(1.0, float(np.max(np.abs(Pn.b))))
                k = int(np.argmax(np.where(active, sign * Pn.A[:, j], -np.inf)))
                raise SetCertificateError(
                    f"facet {k} of R (A_{k} x <= b_{k}) fails: R is not inside X, it reaches "
                    f"{sign * ext:.9g} along coordinate {j}, beyond X's {side} bound "
                    f"{sign * bound:.9g} by {ext - bound:.3g} (at the vertex {x.tolist()})"
                )


def verify_invariant_set(
    inv: InvariantSet, model: EnclosureModel | None = None, *, key: str | None = None
) -> Verification:
    """Re-run the certificate of ``inv`` from what its file holds (see the module docstring).

    Args:
        inv: the loaded set.
        model: the set model (default: rebuilt from ``inv.model`` by :func:`set_model`); its
            identity must be ``inv.model``.
        key: the content key of the file (:func:`content_key`); given, a verification of the
            same key made earlier in this process is returned instead of re-run.

    Raises:
        SetCertificateError: the certificate fails; the message names the facet or the cell, its
            index and margin.
    """
    if key is not None:
        with _LOCK:
            hit = _CACHE.get(key)
        if hit is not None:
            return replace(hit, cached=True)
    t0 = time.perf_counter()
    spec = inv.spec
    if model is None:
        model = set_model(inv.model, spec)
    elif model.to_dict() != inv.model:
        raise SetCertificateError(
            f"the model given to verify the set ({model.to_dict()!r}) is not the set's own "
            f"({inv.model!r})"
        )
    elif model.spec.to_dict() != spec.to_dict():
        model = _SpecView(model, spec)
    meta = inv.metadata if isinstance(inv.metadata, dict) else {}
    try:
        config = from_dict(CISConfig, dict(meta["cis_config"]), "cis_config")
        meet_tol = float(dict(meta.get("fit_config") or {}).get("meet_tol", 1e-9))
    except (KeyError, TypeError, ValueError, ConfigError) as e:
        raise SetCertificateError(
            f"the set's metadata has no valid cis_config (the cell settings needed to recompute "
            f"the enclosures): {type(e).__name__}: {e}"
        ) from e
    grid, backup = inv.grid, inv.backup
    if grid != Grid(spec.X, tuple(config.n_cells)):
        raise SetCertificateError(
            f"the set's grid {grid.to_dict()} is not the grid of X with its cis_config.n_cells "
            f"{config.n_cells}"
        )
    tol = meet_tol * float(np.min(grid.box.width))
    P = inv.polytope
    if P.dim != spec.n_x:
        raise SetCertificateError(f"R is {P.dim}-D but the plant has {spec.n_x} states")
    _check_inside_x(P, spec.X, tol)
    # ---- the table's shape and inputs
    inputs, cells, best, safe = backup.inputs, backup.cells, backup.best, backup.safe
    n_in = inputs.shape[0] if inputs.ndim == 2 else 0
    if inputs.ndim != 2 or inputs.shape[1] != spec.n_u or n_in == 0:
        raise SetCertificateError(
            f"the table's inputs must have shape (n_in, {spec.n_u}), got {inputs.shape}"
        )
    if cells.ndim != 1 or best.shape != cells.shape or safe.shape != (cells.size, n_in):
        raise SetCertificateError(
            f"the backup table's arrays do not fit: cells {cells.shape}, best {best.shape}, "
            f"safe {safe.shape} for {n_in} inputs"
        )
    if cells.size and (np.any(np.diff(cells) <= 0) or cells[0] < 0 or cells[-1] >= grid.n_cells):
        raise SetCertificateError(
            f"the backup table's cells must be sorted, distinct ids in 0..{grid.n_cells - 1}"
        )
    bad = np.flatnonzero((best < 0) | (best >= n_in))
    if bad.size:
        i = int(bad[0])
        raise SetCertificateError(
            f"{_cell_text(grid, int(cells[i]))} fails: its table input index {int(best[i])} is "
            f"not one of the {n_in} inputs"
        )
    U = spec.U
    utol = INPUT_TOL * U.width
    with np.errstate(invalid="ignore"):
        out_u = ~np.all(np.isfinite(inputs) & (inputs >= U.lo - utol) & (inputs <= U.hi + utol), 1)
    used = np.zeros(n_in, dtype=bool)
    used[best] = True
    for i in np.flatnonzero(out_u & used):
        row = int(np.flatnonzero(best == i)[0])
        raise SetCertificateError(
            f"{_cell_text(grid, int(cells[row]))} fails: its table input {int(i)}, "
            f"u = {inputs[i].tolist()}, is not in U = [{U.lo.tolist()}, {U.hi.tolist()}]"
        )
    unsafe = np.flatnonzero(~safe[np.arange(cells.size), best])
    if unsafe.size:
        i = int(unsafe[0])
        raise SetCertificateError(
            f"{_cell_text(grid, int(cells[i]))} fails: its chosen input {int(best[i])} is not "
            "one of its certified inputs"
        )
    # ---- the cells that meet R are exactly the table's
    Pn = P.normalized()
    meeting = _meeting_cells(P, grid, tol)
    hw = grid.cell_width / 2.0

    def facet_tests(ids: NDArray[np.int64]) -> NDArray[np.float64]:
        """``A_k c - |A_k| hw - b_k`` per cell and facet (``<= tol``: may meet, facet alone)."""
        c = grid.centres(ids)
        return c @ Pn.A.T - hw @ np.abs(Pn.A).T - Pn.b

    def blame(t: NDArray[np.float64]) -> tuple[int, int]:
        """The facet nearest to most of these cells, and the row of its nearest cell."""
        near = np.argmax(t, axis=1)
        k = int(np.argmax(np.bincount(near, minlength=t.shape[1])))
        rows = np.flatnonzero(near == k)
        return k, int(rows[np.argmax(t[rows, k])])

    missing = np.setdiff1d(meeting, cells, assume_unique=True)
    if missing.size:
        # blame the facet that lets cells furthest past the table's own reach along its normal
        t = facet_tests(missing)
        reach = facet_tests(cells).max(axis=0) if cells.size else np.full(t.shape[1], -np.inf)
        past = t - reach
        k = int(np.argmax(past.max(axis=0)))
        worst = int(np.argmax(past[:, k]))
        cell = int(missing[worst])
        z, r, valid = pair_enclosures(
            model, config, np.full(n_in, cell), inputs, w_box=spec.W if inv.robust else None
        )
        m = np.where(valid, (z @ Pn.A.T + r @ np.abs(Pn.A).T - Pn.b).max(axis=1), np.inf)
        j = int(np.argmin(m))
        fate = (
            f"none of the {n_in} inputs has an accepted enclosure"
            if not np.isfinite(m[j])
            else f"its best input u = {inputs[j].tolist()} keeps it in R with margin {m[j]:.3g}"
            if m[j] <= 0.0
            else f"even its best input u = {inputs[j].tolist()} leaves R by {m[j]:.3g}"
        )
        raise SetCertificateError(
            f"facet {k} of R (A_{k} x <= b_{k}) fails: {missing.size} cells meet R but have no "
            f"input in the backup table: b_{k} lies {past[worst, k]:.3g} beyond the table's cells "
            f"along facet {k}'s normal (normalised distance); e.g. {_cell_text(grid, cell)} meets "
            f"R at facet {k} and {fate}"
        )
    extra = np.setdiff1d(cells, meeting, assume_unique=True)
    if extra.size:
        t = facet_tests(extra)
        k, worst = blame(t)
        cell = int(extra[worst])
        raise SetCertificateError(
            f"facet {k} of R (A_{k} x <= b_{k}) fails: {extra.size} cells of the backup table do "
            f"not meet R, e.g. {_cell_text(grid, cell)} lies beyond facet {k} by "
            f"{t[worst, k]:.3g} "
            "(normalised): the table is not this polytope's"
        )
    # ---- every cell's table input keeps its successors in R
    if cells.size == 0:
        v = Verification(0, -np.inf, -1, time.perf_counter() - t0)
    else:
        u = inputs[best]
        z, r, valid = pair_enclosures(model, config, cells, u, w_box=spec.W if inv.robust else None)
        M = z @ Pn.A.T + r @ np.abs(Pn.A).T - Pn.b
        worst_m = np.where(valid, M.max(axis=1), np.inf)
        fail = np.flatnonzero(~(worst_m <= 0.0))
        if fail.size:
            i = int(fail[np.argmax(worst_m[fail])])
            what = (
                "its enclosure was rejected (the Picard test failed or the tube left the region)"
                if not valid[i]
                else f"its successors leave R through facet {int(np.argmax(M[i]))} by "
                f"{worst_m[i]:.3g} (normalised distance, must be <= 0)"
            )
            raise SetCertificateError(
                f"{_cell_text(grid, int(cells[i]))} fails: under its table input "
                f"{int(best[i])}, u = {u[i].tolist()}, {what}; {fail.size} of {cells.size} "
                "cells fail"
            )
        i = int(np.argmax(worst_m))
        v = Verification(int(cells.size), float(worst_m[i]), int(cells[i]), 0.0)
        v = replace(v, seconds=time.perf_counter() - t0)
    if key is not None:
        with _LOCK:
            _CACHE[key] = v
    return v
