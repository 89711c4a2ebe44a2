"""A set file is trusted because its certificate is re-run on load, not because of its hashes.

An edit whose hashes are recomputed the way the writer computes them (``file_hash`` over the
JSON, ``sha256`` of the ``.npz``) passes every integrity check; the re-run certificate must
refuse it and name the facet or the cell that fails.
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from plantsim.cstr import CSTR_SPEC
from plantsim.invariance import (
    CISConfig,
    CSTREnclosureModel,
    FitConfig,
    compute_invariant_set,
    load_invariant_set,
    load_set,
)
from plantsim.invariance.files import _hashable
from plantsim.invariance.verify import (
    SetCertificateError,
    _canonical,
    clear_cache,
    verify_invariant_set,
)
from plantsim.io import CorruptFileError

CFG = CISConfig(n_cells=(48, 48), n_inputs=(13,), substeps=4, outer=False)
FIT = FitConfig(n_directions=16, regrow_steps=1)


@pytest.fixture(scope="module")
def saved(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    model = CSTREnclosureModel()
    cis = compute_invariant_set(model, CFG, FIT)
    rcis = compute_invariant_set(model, CFG, FIT, robust=True, contained_in=cis.polytope)
    folder = tmp_path_factory.mktemp("sets")
    return {"cis": cis.save(folder / "cis.json"), "rcis": rcis.save(folder / "rcis.json")}


def _copy(src: Path, dst: Path) -> dict[str, Any]:
    """Copy a set (JSON and .npz) to ``dst``; return the JSON document."""
    doc = json.loads(src.read_text())
    dst.with_suffix(".npz").write_bytes(src.with_suffix(".npz").read_bytes())
    doc["arrays"]["file"] = dst.with_suffix(".npz").name
    return doc


def _write(doc: dict[str, Any], path: Path) -> Path:
    """Write ``doc`` with its file_hash recomputed the way InvariantSet.save does."""
    doc["file_hash"] = hashlib.sha256(_canonical(_hashable(doc)).encode()).hexdigest()
    path.write_text(json.dumps(doc))
    return path


def _active_facet(path: Path) -> int:
    """A facet of the stored polytope that is not redundant (an edit of it changes the set)."""
    P = load_invariant_set(path, verify=False).polytope
    kept = P.remove_redundant()
    rows = [tuple(r) for r in kept.A.tolist()]
    # a facet other than X's own (whose growth would leave X, a different failure)
    for k, row in enumerate(P.A.tolist()):
        if tuple(row) in rows and np.count_nonzero(row) == 2:
            return k
    raise AssertionError("no oblique active facet")


@pytest.mark.parametrize("kind", ["cis", "rcis"])
def test_the_untouched_file_loads_and_is_verified(saved: dict[str, Path], kind: str) -> None:
    clear_cache()
    s = load_invariant_set(saved[kind])
    v = s.verification
    assert v is not None and not v.cached
    assert v.cells == s.backup.cells.size > 0
    assert v.worst_margin <= 0.0
    again = load_invariant_set(saved[kind])  # the same content: the process's cache
    assert again.verification is not None and again.verification.cached
    assert load_invariant_set(saved[kind], verify=False).verification is None


@pytest.mark.parametrize("kind", ["cis", "rcis"])
def test_an_edited_b_with_a_recomputed_hash_is_refused_naming_the_facet(
    saved: dict[str, Path], kind: str, tmp_path: Path
) -> None:
    k = _active_facet(saved[kind])
    doc = _copy(saved[kind], tmp_path / "edited.json")
    doc["polytope"]["b"][k] += 0.05
    path = _write(doc, tmp_path / "edited.json")
    s = load_invariant_set(path, verify=False)  # every hash and checksum agrees
    with pytest.raises(SetCertificateError, match=rf"facet {k} of R .* fails: \d+ cells meet R"):
        verify_invariant_set(s)
    with pytest.raises(CorruptFileError, match=rf"edited.json: facet {k} of R"):
        load_set(path, CSTR_SPEC)


def test_every_b_grown_is_refused_and_a_facet_past_x_is_named(
    saved: dict[str, Path], tmp_path: Path
) -> None:
    doc = _copy(saved["cis"], tmp_path / "all.json")
    doc["polytope"]["b"] = [b + 0.05 for b in doc["polytope"]["b"]]
    with pytest.raises(SetCertificateError, match=r"facet \d+ of R .* fails: R is not inside X"):
        load_invariant_set(_write(doc, tmp_path / "all.json"))


def test_a_shrunk_facet_leaves_table_cells_outside_and_is_refused(
    saved: dict[str, Path], tmp_path: Path
) -> None:
    k = _active_facet(saved["cis"])
    doc = _copy(saved["cis"], tmp_path / "shrunk.json")
    doc["polytope"]["b"][k] -= 0.05
    with pytest.raises(SetCertificateError, match=rf"facet {k} of R .* cells of the backup table"):
        load_invariant_set(_write(doc, tmp_path / "shrunk.json"))


@pytest.mark.parametrize("kind", ["cis", "rcis"])
def test_an_edited_backup_input_is_refused_naming_the_cell(
    saved: dict[str, Path], kind: str, tmp_path: Path
) -> None:
    s = load_invariant_set(saved[kind])
    counts = np.bincount(s.backup.best, minlength=s.backup.inputs.shape[0])
    i = int(np.argmax(counts))  # the input most cells use
    lo, hi = CSTR_SPEC.U.low[0], CSTR_SPEC.U.high[0]
    value = lo if s.backup.inputs[i, 0] > 0.5 * (lo + hi) else hi  # the other end of U
    doc = _copy(saved[kind], tmp_path / "input.json")
    doc["inputs"][i] = [value]
    with pytest.raises(
        SetCertificateError,
        match=rf"cell \d+ \(index \(\d+, \d+\), x in .*\) fails: under its table input {i}, "
        rf"u = \[{value}\], its successors leave R through facet \d+ by [0-9.e+-]+",
    ):
        load_invariant_set(_write(doc, tmp_path / "input.json"))
    doc["inputs"][i] = [hi + 1.0]  # outside U
    with pytest.raises(
        SetCertificateError, match=rf"table input {i}, u = \[{hi + 1.0}\], is not in U"
    ):
        load_invariant_set(_write(doc, tmp_path / "input.json"))


def test_an_edited_table_row_in_the_npz_is_refused_naming_the_cell(
    saved: dict[str, Path], tmp_path: Path
) -> None:
    src = saved["cis"]
    s = load_invariant_set(src)
    with np.load(io.BytesIO(src.with_suffix(".npz").read_bytes())) as z:
        arrays = {k: z[k] for k in z.files}
    n_in = s.backup.inputs.shape[0]
    # the cell whose best input is furthest from the other end of U gets that end instead
    u_best = s.backup.inputs[s.backup.best, 0]
    row = int(np.argmax(u_best))
    safe = np.unpackbits(arrays["backup_safe"], axis=1, count=n_in).astype(bool)
    safe[row, 0] = True  # also flagged certified, so only the re-run enclosure can tell
    arrays["backup_safe"] = np.packbits(safe, axis=1)
    arrays["backup_best"] = arrays["backup_best"].copy()
    arrays["backup_best"][row] = 0
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    data = buf.getvalue()
    path = tmp_path / "row.json"
    path.with_suffix(".npz").write_bytes(data)
    doc = json.loads(src.read_text())
    doc["arrays"] = {"file": "row.npz", "sha256": hashlib.sha256(data).hexdigest()}
    cell = int(s.backup.cells[row])
    with pytest.raises(
        SetCertificateError, match=rf"cell {cell} \(index .*\) fails: under its table input 0"
    ):
        load_invariant_set(_write(doc, path))


def test_a_set_without_cell_settings_cannot_be_reverified(
    saved: dict[str, Path], tmp_path: Path
) -> None:
    doc = _copy(saved["cis"], tmp_path / "meta.json")
    del doc["metadata"]["cis_config"]
    with pytest.raises(SetCertificateError, match="no valid cis_config"):
        load_invariant_set(_write(doc, tmp_path / "meta.json"))


def test_a_verification_is_cached_by_content_not_by_path(
    saved: dict[str, Path], tmp_path: Path
) -> None:
    clear_cache()
    load_invariant_set(saved["cis"])
    path = tmp_path / saved["cis"].name  # other folder, the same names and bytes
    doc = _copy(saved["cis"], path)
    same = load_invariant_set(_write(doc, path))
    assert same.verification is not None and same.verification.cached
    k = _active_facet(saved["cis"])
    doc["polytope"]["b"][k] += 0.05
    _write(doc, path)  # the same path, other content
    with pytest.raises(SetCertificateError):
        load_invariant_set(path)
