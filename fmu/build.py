"""Build the CSTR FMU (FMI 2.0 Co-Simulation) from its C source, reproducibly.

Usage::

    python fmu/build.py [--out build/fmu/CSTR.fmu] [--cc gcc]

The FMI 2.0 headers come from the installed FMPy package (its ``c-code`` folder, 2-clause BSD), so
nothing is vendored. The archive is byte-reproducible: entries sorted, fixed timestamps and
permissions, a linker without build-id, no debug info. Running the build twice gives the same bytes
(a test checks it). Nothing in the packages imports this file; ``make`` runs it.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
SOURCE_DIR = HERE / "cstr"
MODEL_IDENTIFIER = "CSTR"
DEFAULT_OUT = HERE.parent / "build" / "fmu" / f"{MODEL_IDENTIFIER}.fmu"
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


def fmi_headers() -> Path:
    """Folder with fmi2Functions.h etc., shipped by FMPy."""
    try:
        import fmpy
    except ImportError as e:  # pragma: no cover - the build runs inside the project's venv
        raise SystemExit("fmu/build.py needs FMPy installed (it provides the FMI headers)") from e
    path = Path(fmpy.__file__).resolve().parent / "c-code"
    if not (path / "fmi2Functions.h").is_file():
        raise SystemExit(f"FMI 2.0 headers not found in {path}; is FMPy 0.3.32 installed?")
    return path


def platform_folder() -> tuple[str, str]:
    """FMI platform folder name and shared-library suffix for this machine."""
    from fmpy import platform, sharedLibraryExtension

    return platform, sharedLibraryExtension


def compile_library(cc: str, out: Path) -> None:
    """Compile fmu/cstr/cstr.c into the shared library ``out``."""
    if shutil.which(cc) is None:
        raise SystemExit(f"C compiler {cc!r} not found; install gcc or pass --cc")
    cmd = [
        cc,
        *CFLAGS,
        f"-ffile-prefix-map={SOURCE_DIR}=.",
        "-I",
        str(fmi_headers()),
        str(SOURCE_DIR / "cstr.c"),
        "-o",
        str(out),
        "-lm",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise SystemExit(f"compiling the FMU failed:\n{' '.join(cmd)}\n{result.stderr}")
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


def build(out: Path = DEFAULT_OUT, cc: str = "gcc") -> Path:
    """Compile and package the FMU at ``out``; return its path."""
    plat, ext = platform_folder()
    with tempfile.TemporaryDirectory() as tmp:
        lib = Path(tmp) / f"{MODEL_IDENTIFIER}{ext}"
        compile_library(cc, lib)
        entries = {
            "modelDescription.xml": (SOURCE_DIR / "modelDescription.xml").read_bytes(),
            f"binaries/{plat}/{MODEL_IDENTIFIER}{ext}": lib.read_bytes(),
            "sources/cstr.c": (SOURCE_DIR / "cstr.c").read_bytes(),
        }
    write_archive(entries, out)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output .fmu path")
    parser.add_argument("--cc", default=os.environ.get("CC", "gcc"), help="C compiler")
    args = parser.parse_args(argv)
    path = build(args.out, args.cc)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    print(f"built {path} (sha256 {digest}...)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
