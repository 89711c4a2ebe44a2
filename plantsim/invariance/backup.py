"""The backup table (pipeline step 6): certified safe inputs for every cell that meets ``R``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.errors import OutsideSetError
from plantsim.invariance.certificate import Certificate
from plantsim.invariance.enclosures import Enclosures
from plantsim.invariance.grid import Grid
from plantsim.sets import PolytopeError
from plantsim.spec import SpecError

__all__ = ["BackupTable", "OutsideSetError"]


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
            raise OutsideSetError(
                f"state {bad.tolist()} is not in a cell of the backup table (it is outside R): "
                "a certified input exists only for states in R"
            )
        return pos

    def backup_input(self, x: ArrayLike) -> NDArray[np.float64]:
        """A certified safe input for ``x`` in ``R``: shape ``(n_u,)`` for one state, ``(n, n_u)``
        for a batch.

        Raises:
            OutsideSetError: a state is outside ``R`` (not in a cell of the table).
            SpecError: a state is not finite or has the wrong number of coordinates.
        """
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
