"""The :class:`InvariantSet` container, its hashes and its files (JSON + checksummed ``.npz``).

:func:`model_hash` (spec, model, robustness) decides whether a file belongs to a plant;
:func:`config_hash` adds the computation settings. Loading checks the file's own hash, the
``.npz`` checksum and, if asked, the plant it was computed for, and then re-runs the set's
certificate from what the file holds (:mod:`plantsim.invariance.verify`): the hashes show only
that a file is what its writer wrote, and anyone can recompute them.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from plantsim.config import to_dict
from plantsim.cstr import CSTR_SPEC, CSTRParameters
from plantsim.errors import SetMismatchError
from plantsim.invariance.backup import BackupTable
from plantsim.invariance.certificate import Certificate, certify
from plantsim.invariance.enclosures import Enclosures
from plantsim.invariance.grid import Grid
from plantsim.invariance.models import CSTREnclosureModel, EnclosureModel
from plantsim.invariance.settings import CISConfig, FitConfig
from plantsim.invariance.verify import (
    Verification,
    _canonical,
    content_key,
    verify_invariant_set,
)
from plantsim.io import (
    CorruptFileError,
    MissingFileError,
    read_json,
    resolve_input,
    write_bytes_atomic,
    write_json_atomic,
)
from plantsim.sets import Polytope
from plantsim.spec import Box, PlantSpec

__all__ = [
    "FORMAT_VERSION",
    "InvariantSet",
    "SetMismatchError",
    "config_hash",
    "load_invariant_set",
    "load_set",
    "model_hash",
]

FORMAT_VERSION = 1
"""Version of the set file format and of the algorithm; part of every hash."""


def model_hash(spec: PlantSpec, model: dict[str, Any], robust: bool) -> str:
    """SHA-256 of what a set depends on physically: spec (boxes, ``dt``, ``W``), model, robust."""
    key = {"format": FORMAT_VERSION, "spec": spec.to_dict(), "model": model, "robust": robust}
    return hashlib.sha256(_canonical(key).encode()).hexdigest()


def config_hash(mhash: str, cis: CISConfig, fit: FitConfig, extra: dict[str, Any]) -> str:
    """SHA-256 of the model hash plus the computation settings (decides reuse in a study). The
    adaptive fit's settings count only when ``fit.adaptive`` is on (a fixed fit ignores them)."""
    fit_key = to_dict(fit)
    if not fit.adaptive:
        for name in ("adaptive", "min_retention", "max_directions"):
            del fit_key[name]
    key = {"model_hash": mhash, "cis": to_dict(cis), "fit": fit_key, "extra": extra}
    return hashlib.sha256(_canonical(key).encode()).hexdigest()


@dataclass(repr=False)
class InvariantSet:
    """A certified (robust) control invariant polytope with its cells and backup table.

    A :class:`~plantsim.transitions.SafeSet` itself (``contains``, ``sample``): pass it to an
    environment or a supervisor as it is. Its ``repr`` is one line (the arrays are not printed).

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
        verification: the re-run certificate of a loaded set (None for a computed one or a set
            loaded with ``verify=False``).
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
    verification: Verification | None = None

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

    def sample(self, rng: np.random.Generator, n: int) -> NDArray[np.float64]:
        """``n`` states uniform in ``R``, shape ``(n, n_x)`` (see :meth:`Polytope.sample`)."""
        return self.polytope.sample(rng, n)

    def __repr__(self) -> str:
        shape = "x".join(str(s) for s in self.grid.shape)
        return (
            f"InvariantSet({'RCIS' if self.robust else 'CIS'} of {self.spec.name!r}: "
            f"{self.polytope!r}, {shape} cells, {self.backup.cells.size} in the backup table)"
        )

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
    verify: bool = True,
    model: EnclosureModel | None = None,
) -> InvariantSet:
    """Load a set written by :meth:`InvariantSet.save` and check it.

    A relative ``path`` is looked for in the current folder, then in the project (see
    :func:`plantsim.io.resolve_input`). After the hashes and the expected plant, the set's
    certificate is re-run (:func:`~plantsim.invariance.verify.verify_invariant_set`: ``R`` in
    ``X``, the table covers the cells meeting ``R``, each cell's table input in ``U`` with its
    recomputed successor enclosure in ``R``), once per process for the same content.

    Args:
        path: the set's JSON file.
        expected_spec, expected_model, robust: what the set must have been computed for.
        verify: re-run the certificate (``False`` only for tools that inspect a file, never for
            a set that is used).
        model: the set model to re-verify with (default: rebuilt from the file's model identity).

    Raises:
        MissingFileError: the JSON or its ``.npz`` is missing (a ``FileNotFoundError``; the
            message names the absolute paths tried).
        CorruptFileError: unparsable, truncated, or edited (hash or checksum mismatch).
        SetMismatchError: the set is for another spec/model/robustness than expected.
        SetCertificateError: the re-run certificate fails (a ``CorruptFileError``; the message
            names the facet or the cell, its index and margin).
    """
    path = resolve_input(path, what="set file")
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
        if not npz_path.is_file():
            raise MissingFileError(
                f"{npz_path} (the cells and backup table of set file {path}) does not exist; "
                "recompute the set with `plantsim sets compute`"
            )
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
    inv = InvariantSet(
        polytope=polytope,
        backup=backup,
        inner=arrays["inner"].astype(bool),
        outer=None if outer is None else outer.astype(bool),
        robust=is_robust,
        spec=spec,
        model=doc["model"],
        metadata=doc["metadata"],
    )
    if verify:
        ident = model.to_dict() if model is not None else doc["model"]
        try:
            inv.verification = verify_invariant_set(inv, model, key=content_key(doc, data, ident))
        except CorruptFileError as e:
            raise type(e)(f"{path}: {e}") from e
    return inv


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
