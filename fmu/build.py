"""Build the FMUs (FMI 2.0 Co-Simulation) from C source, reproducibly: the command line.

Usage::

    python fmu/build.py [--out build/fmu/CSTR.fmu] [--cc gcc]
    python fmu/build.py --plant cstr --out build/fmu/CSTR_generated.fmu

The first builds the hand-written CSTR (``fmu/cstr/cstr.c``). With ``--plant NAME`` it builds the
FMU generated from the plant ``plantsim.plants.get_plant(NAME)`` (a registered name or a route:
``path/to/my_plant.py``, ``package.module:NAME``) instead — what ``plantsim`` commands also do on
demand (:func:`plantsim.fmu_build.plant_fmu`). Both use the compile and zip functions of
:mod:`plantsim.fmu_build` and the same integrator (``fmu/common/dopri54.h``); the archive is
byte-reproducible (running the build twice gives the same bytes; a test checks it).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))  # the plantsim package of this checkout

from plantsim.errors import CodegenError, PlantError  # noqa: E402
from plantsim.fmu_build import (  # noqa: E402
    compile_library,
    default_cc,
    platform_folder,
    write_archive,
)

SOURCE_DIR = HERE / "cstr"
COMMON_DIR = HERE / "common"
MODEL_IDENTIFIER = "CSTR"
DEFAULT_OUT = HERE.parent / "build" / "fmu" / f"{MODEL_IDENTIFIER}.fmu"


def build(out: Path = DEFAULT_OUT, cc: str = "gcc") -> Path:
    """Compile and package the hand-written CSTR FMU at ``out``; return its path."""
    plat, ext = platform_folder()
    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / f"{MODEL_IDENTIFIER}{ext}"
        compile_library(cc, [SOURCE_DIR / "cstr.c"], lib, prefix_dir=SOURCE_DIR)
        entries = {
            "modelDescription.xml": (SOURCE_DIR / "modelDescription.xml").read_bytes(),
            f"binaries/{plat}/{MODEL_IDENTIFIER}{ext}": lib.read_bytes(),
            "sources/cstr.c": (SOURCE_DIR / "cstr.c").read_bytes(),
            "sources/dopri54.h": (COMMON_DIR / "dopri54.h").read_bytes(),
        }
    write_archive(entries, out)
    return out


def build_plant(plant: str, out: Path | None = None, cc: str | None = None) -> Path:
    """Generate, compile and package the FMU of plant ``plant`` (a name or route)."""
    from plantsim.fmu_build import build_plant_fmu
    from plantsim.fmu_codegen import model_identifier_for
    from plantsim.plants import get_plant

    definition = get_plant(plant)
    target = out or HERE.parent / "build" / "fmu" / f"{model_identifier_for(definition.name)}.fmu"
    return build_plant_fmu(definition, target, cc=cc)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out", type=Path, default=None, help=f"output .fmu path (default {DEFAULT_OUT})"
    )
    parser.add_argument("--cc", default=None, help="C compiler (default: $CC, else cc)")
    parser.add_argument(
        "--plant",
        default=None,
        help="build the FMU generated from this plant (a registered name such as cstr, or a "
        "route: path/to/my_plant.py, package.module:NAME) instead of the hand-written CSTR",
    )
    args = parser.parse_args(argv)
    try:
        if args.plant is None:
            path = build(args.out or DEFAULT_OUT, args.cc or default_cc())
        else:
            path = build_plant(args.plant, args.out, args.cc)
    except (CodegenError, PlantError) as e:
        raise SystemExit(f"fmu/build.py: {e}") from None
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    print(f"built {path} (sha256 {digest}...)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
