"""Settings of the cell computation (:class:`CISConfig`) and of the polytope fit
(:class:`FitConfig`); both are part of a set's configuration hash."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from plantsim.config import ConfigError

if TYPE_CHECKING:
    from numpy.typing import NDArray

    from plantsim.spec import PlantSpec

__all__ = ["CISConfig", "FitConfig", "enclosure_constants"]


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
    """Facet directions, evenly spaced in angle in coordinates scaled by the width of ``X``
    (a multiple of 4); with ``adaptive``, the first count tried."""
    adaptive: bool = False
    """Choose the number of directions: start at ``n_directions`` and double it until the
    certified polytope keeps ``min_retention`` of the inner cells' area or ``max_directions`` is
    reached; if it is not reached the fit says so (the best polytope is kept, or an error if none
    was certified). ``plantsim sets compute`` turns it on for a plant without its own fit
    settings (``PlantDefinition.set_settings``)."""
    min_retention: float = 0.5
    """With ``adaptive``: the share of the inner cells' area the polytope must keep (0-1)."""
    max_directions: int = 256
    """With ``adaptive``: the largest number of directions tried (count)."""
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
        if not (math.isfinite(self.min_retention) and 0.0 <= self.min_retention <= 1.0):
            raise ConfigError(
                f"FitConfig.min_retention must be in [0, 1], got {self.min_retention}"
            )
        if self.adaptive and self.max_directions < self.n_directions:
            raise ConfigError(
                f"FitConfig.max_directions ({self.max_directions}) must be >= n_directions "
                f"({self.n_directions}) for an adaptive fit"
            )
        if self.max_iterations < 1 or self.regrow_steps < 0 or self.recut_passes < 0:
            raise ConfigError(
                "FitConfig.max_iterations must be >= 1, regrow_steps and recut_passes >= 0"
            )


def enclosure_constants(spec: PlantSpec, config: CISConfig) -> list[NDArray]:
    """The boxes and settings of a one-step enclosure in the order the C enclosures take them
    (``controllers/_robust_fast.c``, ``controllers/_sound_generic.h``): the substep ``h``, the
    scale (X's width), the region ``X`` widened by ``region_margin``, the absolute pad, ``W``'s
    centre, half-width and largest magnitude, its bounds, then ``pad_factor``,
    ``jacobian_inflation``, ``substeps`` and ``enclosure_tries`` — computed with the numpy
    reference's own expressions, so the C and numpy codes see the same numbers."""
    import numpy as np

    X, W = spec.X, spec.W
    scale = X.width
    return [
        np.array([spec.dt / config.substeps]),
        scale,
        X.lo - config.region_margin * scale,
        X.hi + config.region_margin * scale,
        config.pad_abs * scale,
        W.center,
        W.width / 2.0,
        np.maximum(np.abs(W.lo), np.abs(W.hi)),
        W.lo,
        W.hi,
        np.array(
            [config.pad_factor, config.jacobian_inflation, config.substeps, config.enclosure_tries],
            dtype=np.float64,
        ),
    ]
