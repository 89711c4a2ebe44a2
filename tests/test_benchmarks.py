"""Every ``benchmarks/bench_*.py --quick`` (what ``make bench`` runs) exits 0 and prints a ratio.

One test per benchmark file, found by glob, so a new benchmark is covered without editing this
file. Each runs in a subprocess from the repository root with the FMU the session fixture built
(``PLANTSIM_CSTR_FMU``, inherited through the environment). Nothing is asserted about time (the
benchmarks assert nothing either); the check on the output is that it names a ratio against a
baseline measured in the same run and gives its value, e.g. ``FMUPlant.step / floor = 0.73`` or
``ratio ours/naive: whole loop 1.76x`` — the convention every benchmark follows.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS = sorted((ROOT / "benchmarks").glob("bench_*.py"))
TIMEOUT_S = 300  # the slowest --quick (bench_batched_ppo.py) takes ~35 s on 2 cores
# "<what> / <baseline>" (a spaced slash, or one between two words that is not part of a path),
# then "=" or ":", then a decimal value, on one line
RATIO_LINE = re.compile(r"(?:\s/\s|(?<![\w./])\w+/\w+(?![\w./]))[^\n]*?[=:][^\n]*?\d+\.\d+")


def test_benchmarks_are_found() -> None:
    assert len(BENCHMARKS) >= 2, BENCHMARKS


@pytest.mark.slow
@pytest.mark.parametrize("script", BENCHMARKS, ids=lambda p: p.stem)
def test_quick_run_prints_a_ratio(script: Path, tmp_path: Path) -> None:
    env = dict(os.environ)
    assert Path(env["PLANTSIM_CSTR_FMU"]).is_file()  # set by the session fixture (conftest.py)
    # bench_plant.py: the FMU generated from the CSTR definition, fresh from source like the
    # session's FMUs (it builds it itself when this path does not exist yet)
    env["PLANTSIM_CSTR_GENERATED_FMU"] = str(tmp_path / "CSTR_generated.fmu")
    proc = subprocess.run(
        [sys.executable, str(script.relative_to(ROOT)), "--quick"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=TIMEOUT_S,
    )
    log = f"stdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"
    assert proc.returncode == 0, log
    assert RATIO_LINE.search(proc.stdout), f"no ratio line in the output\n{log}"
