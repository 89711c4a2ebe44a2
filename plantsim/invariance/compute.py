"""The whole pipeline in one call: cells, certified polytope, backup table."""

from __future__ import annotations

import time

from plantsim.config import to_dict
from plantsim.invariance.backup import BackupTable
from plantsim.invariance.files import InvariantSet
from plantsim.invariance.fixed_point import compute_cells
from plantsim.invariance.models import EnclosureModel
from plantsim.invariance.polytope_fit import fit_polytope
from plantsim.invariance.settings import CISConfig, FitConfig
from plantsim.sets import Polytope

__all__ = ["compute_invariant_set"]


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
        EmptySetError: the inner cell set is empty or no certified polytope was found (the
            message says with how many facet directions and what to change).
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
        "fit_directions": res.n_directions,
        "fit_attempts": [list(a) for a in res.attempts],
        "fit_note": res.note,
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
