"""The Radau reference: self-consistent at tight tolerances; the stored reference file is fresh."""

from __future__ import annotations

import doctest
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import plantsim.reference as reference
from plantsim.cstr import CSTR_SPEC
from plantsim.reference import (
    REFERENCE_COLUMNS,
    ReferenceSolverError,
    corners_xuw,
    radau_step,
    sample_xuw,
    with_corners,
)
from plantsim.spec import SpecError

DATA = Path(__file__).resolve().parents[1] / "data" / "radau_reference.csv"
# Per-state scale for comparisons: the width of X (1 mol/L, 10 K).
SCALE = CSTR_SPEC.X.width

IGNITION = ([1.0, 355.0], [315.0], [0.1, 2.0])  # the hottest corner: T runs away by ~190 K


def load_reference() -> np.ndarray:
    with DATA.open() as f:
        header = f.readline().strip().split(",")
    assert tuple(header) == REFERENCE_COLUMNS
    return np.loadtxt(DATA, delimiter=",", skiprows=1, ndmin=2)


def test_radau_agrees_with_a_tighter_radau():
    X, U, W = sample_xuw(np.random.default_rng(123), 3)
    points = [*zip(X, U, W, strict=True), IGNITION]
    for x, u, w in points:
        a = radau_step(x, u, w, rtol=1e-12, atol=1e-12)
        b = radau_step(x, u, w, rtol=1e-13, atol=1e-13)
        assert np.all(np.abs(a - b) <= 1e-9 * SCALE), (x, u, w, a - b)


def test_ignition_corner_runs_away_within_one_step():
    x_next = radau_step(*IGNITION)
    assert x_next[1] - 355.0 > 100.0  # reactor ignites: the reason the corners are in the file
    assert x_next[0] < 1e-2


def test_radau_validates_inputs():
    with pytest.raises(SpecError, match="state T = nan"):
        radau_step([0.5, np.nan], [300.0])
    with pytest.raises(SpecError, match="shape"):
        radau_step([0.5, 350.0, 1.0], [300.0])


def test_radau_reports_solver_failure(monkeypatch):
    def failing(*args, **kwargs):
        return SimpleNamespace(success=False, message="step size too small", y=np.zeros((2, 1)))

    monkeypatch.setattr(reference, "solve_ivp", failing)
    with pytest.raises(ReferenceSolverError, match="step size too small"):
        radau_step([0.5, 350.0], [300.0])


def test_sampling_covers_the_box_and_its_corners():
    X, U, W = sample_xuw(np.random.default_rng(0), 100)
    assert X.shape == (100, 2) and U.shape == (100, 1) and W.shape == (100, 2)
    assert CSTR_SPEC.X.contains(X).all() and CSTR_SPEC.U.contains(U).all()
    assert CSTR_SPEC.W.contains(W).all()
    Xc, Uc, Wc = corners_xuw()
    Z = np.hstack([Xc, Uc, Wc])
    assert Z.shape == (32, 5) and len(np.unique(Z, axis=0)) == 32
    assert any(np.array_equal(z, np.concatenate(IGNITION)) for z in Z)
    Xa, Ua, Wa = with_corners(X, U, W)
    assert np.array_equal(Xa, np.vstack([X, Xc])) and np.array_equal(Wa[-32:], Wc)
    assert Ua.shape == (132, 1)


def test_reference_file_matches_its_recipe():
    meta = json.loads(DATA.with_suffix(".json").read_text())
    D = load_reference()
    n = meta["n_random"]
    assert D.shape == (n + meta["n_corners"], len(REFERENCE_COLUMNS)) and meta["n_corners"] == 32
    X, U, W = with_corners(*sample_xuw(np.random.default_rng(meta["seed"]), n))
    np.testing.assert_array_equal(D[:, :5], np.hstack([X, U, W]))


def test_reference_file_is_not_stale():
    meta = json.loads(DATA.with_suffix(".json").read_text())
    D = load_reference()
    rows = np.random.default_rng(7).choice(len(D), size=9, replace=False).tolist()
    rows.append(len(D) - 1)  # the last corner: the hottest ignition case
    for i in rows:
        x_next = radau_step(
            D[i, :2], D[i, 2:3], D[i, 3:5], dt=meta["dt_min"], rtol=meta["rtol"], atol=meta["atol"]
        )
        assert np.all(np.abs(x_next - D[i, 5:]) <= 1e-9 * SCALE), (i, x_next - D[i, 5:])


def test_cli_writes_csv_and_recipe(tmp_path):
    out = reference.main(["--n", "2", "--seed", "3", "--rtol", "1e-6", "--atol", "1e-6",
                          "--out", str(tmp_path / "ref.csv")])  # fmt: skip
    D = np.loadtxt(out, delimiter=",", skiprows=1)
    assert D.shape == (34, 7)
    meta = json.loads((tmp_path / "ref.json").read_text())
    assert meta["seed"] == 3 and meta["rtol"] == 1e-6 and "--n 2" in meta["command"]


def test_docstring_examples():
    result = doctest.testmod(reference, raise_on_error=False)
    assert result.failed == 0 and result.attempted > 0
