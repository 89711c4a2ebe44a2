"""The C extensions are portable: they build warning-free at a baseline target with every
compiler found here, and the equality tests pass on that build too.

The package itself is built at the compiler's default target (``pyproject.toml`` has no
machine-specific flag). Here the same three extensions (their definitions read from
``pyproject.toml`` by setuptools, so nothing is listed twice) are built again into a temporary
folder with ``-Wall -Wextra -Werror`` and, on x86-64, ``-march=x86-64-v2`` (SSE4.2: no AVX2, no
AVX-512), then the tests that compare each fast path with its reference run against that build:
the C kernels against the torch products on every path the CPU runs, the FMI fast path against
plain FMPy and the Radau reference, the robust C checks against numpy. So a CPU without AVX-512
or AVX2 is covered on every change, whatever CPU the tests run on. With clang installed the build
is repeated with clang; with an aarch64 cross compiler the kernels are also compiled for aarch64
(compiled, not run).
"""

from __future__ import annotations

import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
FLAGS = "-Wall -Wextra -Werror" + (" -march=x86-64-v2" if platform.machine() == "x86_64" else "")
EQUALITY_TESTS = [
    "tests/controllers/test_batched_ppo.py::test_c_kernels_equal_the_torch_stack_to_rounding",
    "tests/controllers/test_batched_ppo.py::test_each_c_path_trains_seeds_together_as_apart",
    "tests/controllers/test_batched_ppo.py::test_c_paths_are_chosen_from_the_cpu",
    "tests/controllers/safety/test_worst_case.py::test_c_sound_check_equals_the_numpy_reference",
    "tests/controllers/safety/test_worst_case.py::test_c_closed_form_equals_the_numpy_reference",
    "tests/plantsim/test_fmu_plant.py",
]
COMPILERS = [pytest.param("gcc", id="gcc")] + [
    pytest.param(
        "clang",
        id="clang",
        marks=pytest.mark.skipif(shutil.which("clang") is None, reason="clang is not installed"),
    )
]


def _build(cc: str, out: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "CC": cc, "LDSHARED": f"{cc} -shared", "CFLAGS": FLAGS}
    return subprocess.run(
        [sys.executable, "-c", "from setuptools import setup; setup()", "build_ext",
         "--build-lib", str(out / "lib"), "--build-temp", str(out / "tmp")],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=600,
    )  # fmt: skip


@pytest.mark.slow
@pytest.mark.parametrize("cc", COMPILERS)
def test_baseline_target_build_is_warning_free_and_passes_the_equality_tests(
    cc: str, tmp_path: Path
) -> None:
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} is not installed")
    built = _build(cc, tmp_path)
    assert built.returncode == 0, built.stdout + built.stderr
    lib = tmp_path / "lib"
    for name in ("plantsim/_fmi_fast", "controllers/_robust_fast", "controllers/_mlp_fast"):
        # the extensions are optional: a compile error or warning (-Werror) only skips one
        assert list(lib.glob(f"{name}.*")), (
            f"{name} did not build with {cc} {FLAGS}:\n" + (built.stdout + built.stderr)[-4000:]
        )
    env = {**os.environ, "PLANTSIM_NATIVE_BUILD": str(lib)}
    env.pop("PLANTSIM_MLP_PATH", None)
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         "-p", "tests.native_build_plugin", *EQUALITY_TESTS],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=900,
    )  # fmt: skip
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-6000:]
    for name in ("plantsim._fmi_fast", "controllers._robust_fast", "controllers._mlp_fast"):
        assert f"native_build_plugin: {name} from {lib}" in out  # that build was under test
    assert " passed" in out and "failed" not in out


@pytest.mark.skipif(
    shutil.which("aarch64-linux-gnu-gcc") is None, reason="no aarch64 cross compiler installed"
)
def test_kernels_compile_warning_free_for_aarch64(tmp_path: Path) -> None:
    for src in ("_mlp_generic.c", "_mlp_avx2.c", "_mlp_avx512.c"):
        run = subprocess.run(
            ["aarch64-linux-gnu-gcc", "-O3", "-Wall", "-Wextra", "-Werror", "-c",
             str(ROOT / "controllers" / src), "-o", str(tmp_path / (src + ".o"))],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert run.returncode == 0, run.stderr


def test_the_package_build_has_no_machine_specific_flag() -> None:
    text = (ROOT / "pyproject.toml").read_text()
    for flag in ("-march", "-mtune", "-mcpu", "-mavx", "-msse"):
        assert flag not in text, f"pyproject.toml has {flag}: builds must run on any CPU"
