"""A study's set files, read for a plant: the CIS polytope with the file's digest
(:func:`load_safe_set`), or the certified CIS / RCIS with its backup table
(:func:`load_certified_set`); each refused, naming the difference, when it was made for another
plant, parameters or kind."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, Any

from plantsim.config import ConfigError
from plantsim.plant_config import ResolvedPlant, check_set_for, resolve_plant
from plantsim.spec import PlantSpec

if TYPE_CHECKING:
    from plantsim.sets import Polytope

__all__ = ["file_digest", "load_certified_set", "load_safe_set"]


def file_digest(path: str | Path) -> str:
    """SHA-256 (hex) of a file's bytes, as the studies record their input files."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_safe_set(
    path: str | Path, spec: PlantSpec, plant: ResolvedPlant | None = None
) -> tuple[Polytope, str]:
    """The CIS polytope stored in ``path`` and the file's SHA-256; checks it is for ``spec``
    and, with ``plant``, that it was computed for that plant's parameters (CIS or RCIS).

    Accepts a set file of :mod:`plantsim.invariance` (read and checked by its ``load_set``, which
    also verifies the file's checksums) or the minimal form
    ``{"plant": name, "polytope": {"A": ..., "b": ...}, "label": ...}`` (test fixtures).

    Raises:
        ConfigError: the file is missing, unreadable, or for another plant.
    """
    from plantsim.io import CorruptFileError, MissingFileError, read_json, resolve_input
    from plantsim.sets import Polytope

    try:
        p = resolve_input(path, what="set file")
    except MissingFileError as e:
        raise ConfigError(
            f"{e}; compute the CIS first (plantsim sets compute) or set set_file"
        ) from None
    try:
        data = read_json(p)
    except CorruptFileError as e:
        raise ConfigError(str(e)) from e
    digest = file_digest(p)
    if isinstance(data, dict) and "polytope" in data and "plant" in data:
        name = data["plant"]
        poly = Polytope.from_dict(data["polytope"])
    else:
        from plantsim.invariance import load_set

        try:
            loaded = load_set(p, expected_spec=spec)
            if plant is not None:
                check_set_for(loaded, plant, robust=None, path=str(p))
        except (CorruptFileError, FileNotFoundError, ValueError) as e:  # incl. SetMismatchError
            raise ConfigError(f"set file {p} cannot be used for plant {spec.name!r}: {e}") from e
        name, poly = loaded.spec.name, loaded.polytope
    if name != spec.name:
        raise ConfigError(f"set file {p} is for plant {name!r}, not {spec.name!r}")
    if poly.dim != spec.n_x:
        raise ConfigError(f"set file {p} has dimension {poly.dim}, plant has {spec.n_x} states")
    return poly, digest


def load_certified_set(path: str, *, robust: bool, plant: ResolvedPlant | None = None) -> Any:
    """The CIS (``robust=False``) or RCIS set file with its backup table, for ``plant`` (the
    paper's CSTR by default): computed for its spec and parameters.

    Raises:
        ConfigError: the file is missing (with the command that makes it), corrupt, for another
            plant or parameters (the message names the difference), or the wrong kind (an RCIS
            where the CIS is expected, or the reverse).
    """
    from plantsim.invariance import load_invariant_set
    from plantsim.io import CorruptFileError, MissingFileError, resolve_input

    plant = plant or resolve_plant()
    kind, cmd = (
        ("RCIS", "plantsim sets compute --robust") if robust else ("CIS", "plantsim sets compute")
    )
    if not plant.config.is_default:  # the options that name this plant, as the user gave them
        cmd += " " + plant.config.command_options()
    try:
        p = resolve_input(path, what="set file")
    except MissingFileError as e:
        raise ConfigError(f"{e}; compute it with `{cmd}`") from None
    try:
        inv = load_invariant_set(p)
        check_set_for(inv, plant, robust=robust, path=str(p))
        return inv
    except (CorruptFileError, ValueError) as e:
        raise ConfigError(
            f"set file {p} cannot be used as the {kind} of {plant.name!r}: {e}"
        ) from e
