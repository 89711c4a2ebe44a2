"""The regular cell grid over ``X`` and the grid of inputs over ``U`` (pipeline step 1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import ConfigError
from plantsim.spec import Box, SpecError

__all__ = ["Grid", "check_grid_counts", "input_grid", "input_halfwidth"]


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


def check_grid_counts(spec: Any, n_cells: Any, n_inputs: Any) -> None:
    """That a set computation's grid has one cell count per state and one input count per input
    of ``spec`` (a :class:`~plantsim.spec.PlantSpec`).

    Raises:
        ConfigError: a count is missing or extra; the message names the setting, the plant's
            states or inputs and the command-line option that sets it.
    """
    for setting, counts, names in (
        ("n_cells", tuple(n_cells), spec.state_names),
        ("n_inputs", tuple(n_inputs), spec.input_names),
    ):
        if len(counts) != len(names):
            flag = "--cis." + setting.replace("_", "-")
            example = ",".join([str(counts[0] if counts else 64)] * len(names))
            raise ConfigError(
                f"cis.{setting} = {counts} has {len(counts)} count(s), but plant {spec.name!r} "
                f"has {len(names)} ({', '.join(names)}): give one count each, e.g. "
                f"`{flag} {example}`"
            )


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
