"""Shared fixtures (tests and doctests): the CSTR FMU is built fresh from source per session."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent

# A shell starts a background job with SIGINT ignored, and an ignored SIGINT is inherited by every
# process it starts: then Ctrl-C can neither interrupt run-all or a sweep in-process nor stop the
# processes they start, and the tests of exactly that fail for a reason that is not the code's.
# Give the test session (and, through it, its subprocesses) Python's usual SIGINT handling.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture(scope="session", autouse=True)
def cstr_fmu(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Build fmu/cstr into a temporary folder and point PLANTSIM_CSTR_FMU at it; point
    PLANTSIM_FMU_DIR at that folder too, where the other plants' FMUs are generated from their
    definitions on first use (plantsim.fmu_build.plant_fmu)."""
    out = tmp_path_factory.mktemp("fmu") / "CSTR.fmu"
    subprocess.run(
        [sys.executable, str(ROOT / "fmu" / "build.py"), "--out", str(out)],
        check=True,
        capture_output=True,
        text=True,
    )
    saved = {k: os.environ.get(k) for k in ("PLANTSIM_CSTR_FMU", "PLANTSIM_FMU_DIR")}
    os.environ["PLANTSIM_CSTR_FMU"] = str(out)
    os.environ["PLANTSIM_FMU_DIR"] = str(out.parent)
    yield out
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(scope="session")
def radau_reference() -> dict[str, object]:
    """tests/data/radau_reference.csv as arrays x, u, w, x_next (see its .json for the command)."""
    import numpy as np

    data = np.loadtxt(ROOT / "tests" / "data" / "radau_reference.csv", delimiter=",", skiprows=1)
    return {"x": data[:, 0:2], "u": data[:, 2:3], "w": data[:, 3:5], "x_next": data[:, 5:7]}
