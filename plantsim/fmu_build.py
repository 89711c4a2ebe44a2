"""Compiling and packaging FMUs, and the one rule that builds a plant's own FMU on demand.

* :func:`compile_library` and :func:`write_archive`: the C compile (system ``cc`` by default,
  ``$CC`` if set) and the byte-reproducible zip every FMU of the project is made with (entries
  sorted, fixed timestamps and permissions, a linker without build-id, no debug info), shared
  with the hand-written CSTR's build (``fmu/build.py``);
* :func:`build_plant_fmu`: generate (:mod:`plantsim.fmu_codegen`), compile and package a
  definition's FMU;
* :func:`plant_fmu`: the FMU of a registered plant that has no FMU of its own
  (``PlantDefaults.fmu`` empty): ``$PLANTSIM_FMU_DIR/<name>.fmu``, else
  ``build/fmu/<name>.fmu``; when that file is missing or older than the file that defines the
  plant (or than the generator), it is generated from the definition, saying so in one line on
  stderr. A new plant therefore needs no build step of its own.

The FMI 2.0 headers come from the installed FMPy package (its ``c-code`` folder, 2-clause BSD).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any

from plantsim.errors import CodegenError

__all__ = [
    "CFLAGS",
    "ZIP_TIME",
    "build_plant_fmu",
    "compile_library",
    "default_cc",
    "fmi_headers",
    "fmu_folder",
    "plant_fmu",
    "platform_folder",
    "write_archive",
]

_REPO = Path(__file__).resolve().parent.parent
CFLAGS = [
    "-std=c99",
    "-O2",
    "-fPIC",
    "-shared",
    "-fvisibility=hidden",
    "-Wall",
    "-Wextra",
    "-Wl,--build-id=none",
]
ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def default_cc() -> str:
    """The C compiler: ``$CC`` if set, else the system ``cc``."""
    return os.environ.get("CC") or "cc"


def fmi_headers() -> Path:
    """Folder with fmi2Functions.h etc., shipped by FMPy.

    Raises:
        CodegenError: FMPy's headers are not found.
    """
    import fmpy

    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise CodegenError(f"FMI 2.0 headers not found in {path}; is FMPy 0.3.32 installed?")
    return path


def platform_folder() -> tuple[str, str]:
    """FMI platform folder name and shared-library suffix for this machine."""
    from fmpy import platform, sharedLibraryExtension

    return platform, sharedLibraryExtension


def compile_library(
    cc: str,
    sources: list[Path],
    out: Path,
    prefix_dir: Path,
    extra_flags: list[str] | None = None,
) -> None:
    """Compile C ``sources`` into the shared library ``out``.

    Includes resolve in each source's own folder, then ``fmu/common`` (the shared integrator),
    then FMPy's FMI headers; ``prefix_dir`` is mapped to ``.`` so that no absolute build path
    reaches the binary.

    Raises:
        CodegenError: the compiler is not found or the compile failed (with its messages).
    """
    from plantsim.fmu_codegen import COMMON_DIR

    if shutil.which(cc) is None:
        raise CodegenError(f"C compiler {cc!r} not found; install gcc or set CC")
    cmd = [
        cc,
        *CFLAGS,
        *(extra_flags or []),
        f"-ffile-prefix-map={prefix_dir}=.",
        f"-ffile-prefix-map={COMMON_DIR}=.",
        "-I",
        str(COMMON_DIR),
        "-I",
        str(fmi_headers()),
        *[str(s) for s in sources],
        "-o",
        str(out),
        "-lm",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise CodegenError(f"compiling the FMU failed:\n{' '.join(cmd)}\n{result.stderr}")
    if result.stderr.strip():
        print(result.stderr, file=sys.stderr)


def write_archive(entries: dict[str, bytes], out: Path) -> None:
    """Write a zip with sorted entries and fixed metadata, atomically."""
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    try:
        with zipfile.ZipFile(tmp, "w") as zf:
            for name in sorted(entries):
                info = zipfile.ZipInfo(name, date_time=ZIP_TIME)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                info.create_system = 3  # unix, whatever the host
                zf.writestr(info, entries[name], compresslevel=9)
        os.replace(tmp, out)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def build_plant_fmu(
    definition: Any,
    out: Path,
    cc: str | None = None,
    model_identifier: str | None = None,
) -> Path:
    """Generate, compile and package ``definition``'s FMU at ``out`` (atomically); return it.

    The archive holds ``modelDescription.xml``, ``binaries/<platform>/<id>.so`` and every source
    in ``sources/`` (FMPy's ``build_platform_binary`` rebuilds the binary from them). The same
    definition, compiler and CasADi version give the same bytes.

    Raises:
        CodegenError: the definition cannot be generated (:func:`plantsim.fmu_codegen.generate`)
            or compiled.
    """
    from plantsim.fmu_codegen import RHS_NAME, generate

    model = generate(definition, model_identifier)
    plat, ext = platform_folder()
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "sources"
        src.mkdir()
        for name, data in model.sources.items():
            (src / name).write_bytes(data)
        lib = Path(tmp) / f"{model.model_identifier}{ext}"
        compile_library(
            cc or default_cc(),
            [src / "plant_fmu.c", src / f"{RHS_NAME}.c"],
            lib,
            prefix_dir=src,
            extra_flags=["-Wno-unused-parameter"],  # CasADi's generated signature
        )
        entries = {
            "modelDescription.xml": model.model_description,
            f"binaries/{plat}/{model.model_identifier}{ext}": lib.read_bytes(),
            **{f"sources/{name}": data for name, data in model.sources.items()},
        }
    write_archive(entries, Path(out))
    return Path(out)


def fmu_folder() -> Path:
    """Where plants' own FMUs live: ``$PLANTSIM_FMU_DIR`` if set, else ``build/fmu``."""
    return Path(os.environ.get("PLANTSIM_FMU_DIR") or _REPO / "build" / "fmu")


def _inputs_of(definition: Any) -> list[Path]:
    """The files a generated FMU depends on: the definition's own file and the generator."""
    from plantsim.fmu_codegen import COMMON_DIR, GENERIC_DIR
    from plantsim.plants.routes import source_file

    files = [Path(__file__), Path(__file__).with_name("fmu_codegen.py")]
    files += [GENERIC_DIR / "plant_fmu.c", COMMON_DIR / "dopri54.h"]
    own = source_file(definition)
    if own is not None:
        files.append(own)
    return [f for f in files if f.is_file()]


def plant_fmu(definition: Any) -> Path:
    """The FMU generated from ``definition`` (see the module docstring), built now if it is
    missing or older than what it is generated from.

    Raises:
        CodegenError: the definition cannot be generated or compiled (no C compiler, ...).
    """
    path = fmu_folder() / f"{definition.name}.fmu"
    if path.is_file():
        built = path.stat().st_mtime
        if all(f.stat().st_mtime <= built for f in _inputs_of(definition)):
            return path
    print(
        f"plantsim: building the FMU of plant {definition.name!r} from its definition at {path}",
        file=sys.stderr,
        flush=True,
    )
    try:
        return build_plant_fmu(definition, path)
    except CodegenError as e:
        raise CodegenError(
            f"cannot build the FMU of plant {definition.name!r} at {path}: {e}"
        ) from e
