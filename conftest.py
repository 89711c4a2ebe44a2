"""Shared fixtures (tests and doctests): the CSTR FMU is built fresh from source per session."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent


@pytest.fixture(scope="session", autouse=True)
def cstr_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build fmu/cstr into a temporary folder and point PLANTSIM_CSTR_FMU at it for all tests."""
    out = tmp_path_factory.mktemp("fmu") / "CSTR.fmu"
    subprocess.run(
        [sys.executable, str(ROOT / "fmu" / "build.py"), "--out", str(out)],
        check=True,
        capture_output=True,
        text=True,
    )
    old = os.environ.get("PLANTSIM_CSTR_FMU")
    os.environ["PLANTSIM_CSTR_FMU"] = str(out)
    yield out
    if old is None:
        os.environ.pop("PLANTSIM_CSTR_FMU", None)
    else:
        os.environ["PLANTSIM_CSTR_FMU"] = old


@pytest.fixture(scope="session")
def radau_reference() -> dict[str, object]:
    """tests/data/radau_reference.csv as arrays x, u, w, x_next (see its .json for the command)."""
    import numpy as np

    data = np.loadtxt(ROOT / "tests" / "data" / "radau_reference.csv", delimiter=",", skiprows=1)
    return {"x": data[:, 0:2], "u": data[:, 2:3], "w": data[:, 3:5], "x_next": data[:, 5:7]}
