"""A pytest plugin that runs the tests on another build of the C extensions.

``python -m pytest -p tests.native_build_plugin ...`` with ``PLANTSIM_NATIVE_BUILD`` naming a
``build_ext --build-lib`` folder loads the three extensions from there (as ``plantsim._fmi_fast``,
``controllers._robust_fast``, ``controllers._mlp_fast``) before any test imports the package, so
the equality tests check that build instead of the installed one (tests/test_portable_build.py).
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

NAMES = ("plantsim._fmi_fast", "controllers._robust_fast", "controllers._mlp_fast")


def _load(root: Path) -> None:
    for name in NAMES:
        pkg, mod = name.split(".")
        found = sorted((root / pkg).glob(f"{mod}.*.so")) + sorted((root / pkg).glob(f"{mod}.*.pyd"))
        if not found:
            raise RuntimeError(f"{name} is not in the build folder {root}")
        spec = importlib.util.spec_from_file_location(name, found[0])
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[name] = module
        print(f"native_build_plugin: {name} from {found[0]}", file=sys.stderr)


if os.environ.get("PLANTSIM_NATIVE_BUILD"):  # imported without it (doctest collection): no-op
    _load(Path(os.environ["PLANTSIM_NATIVE_BUILD"]))
