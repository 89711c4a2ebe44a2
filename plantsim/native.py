"""The toolkit's optional C extensions: load each one if built, say once what its absence costs.

Three small extensions speed up hot loops; every one has a pure path (FMPy, numpy, torch) that
gives the same results, so an install whose compiler could not build one still works
(``pyproject.toml`` marks them ``optional``):

=========================  ================================================================
extension                  without it
=========================  ================================================================
``plantsim._fmi_fast``     each FMU step makes its three FMI calls through FMPy's ctypes
``controllers._robust_fast``  the CSTR's robust checks (sound check, closed form) run in numpy
``controllers._mlp_fast``  ``BatchedPPO``'s networks run in batched torch products
=========================  ================================================================

:func:`optional` imports one (``None`` when it is missing), :func:`note_fallback` prints one line
on stderr the first time a missing one is needed, and :func:`status` says which are built (and
the vector-instruction path of the network kernels), for the results' provenance.

``PLANTSIM_NATIVE_DISABLE`` (a comma-separated list of extension names, or ``all``) hides
extensions as if they had not been built: the tests run the pure paths that way.
"""

from __future__ import annotations

import importlib
import os
import platform
import sys
from types import ModuleType
from typing import Any

__all__ = ["EXTENSIONS", "DISABLE_ENV", "cpu_model", "note_fallback", "optional", "status"]

DISABLE_ENV = "PLANTSIM_NATIVE_DISABLE"

EXTENSIONS: dict[str, str] = {
    "plantsim._fmi_fast": "each FMU step makes its FMI calls through FMPy's ctypes instead "
    "(measured on a 2-core AMD EPYC: FMUPlant.step ~2x, FMUPlantBatch.step ~4.5x and "
    "FMUPlantBatch.reset ~12x slower per instance)",
    "controllers._robust_fast": "the CSTR's robust checks run in numpy instead "
    "(tens of times slower per check)",
    "controllers._mlp_fast": "BatchedPPO's networks run in batched torch products instead "
    "(on CPUs where the C kernels are the faster path, training is slower)",
}
"""Every optional extension and what its pure path costs (the line :func:`note_fallback` prints)."""

_loaded: dict[str, ModuleType | None] = {}
_noted: set[str] = set()


def _disabled(name: str) -> bool:
    hidden = {s.strip() for s in os.environ.get(DISABLE_ENV, "").split(",") if s.strip()}
    return "all" in hidden or name in hidden


def optional(name: str) -> ModuleType | None:
    """The built extension ``name`` (one of :data:`EXTENSIONS`), or ``None`` if it is missing.

    Raises:
        KeyError: ``name`` is not one of the toolkit's extensions.
    """
    if name not in EXTENSIONS:
        raise KeyError(f"unknown extension {name!r}; the toolkit's are: {', '.join(EXTENSIONS)}")
    if name not in _loaded:
        module: ModuleType | None = None
        if not _disabled(name):
            try:
                module = importlib.import_module(name)
            except ImportError:
                module = None
        _loaded[name] = module
    return _loaded[name]


def note_fallback(name: str) -> None:
    """Print one line on stderr, once per process, that ``name`` is missing and what it costs."""
    if name in _noted or optional(name) is not None:
        return
    _noted.add(name)
    why = "hidden by " + DISABLE_ENV if _disabled(name) else "not built"
    print(f"plantsim: the C extension {name} is {why}: {EXTENSIONS[name]}", file=sys.stderr)


def cpu_model() -> str:
    """The CPU's model name as the OS reports it (``/proc/cpuinfo`` on Linux), else the
    platform's processor string, else the machine type."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.lower().startswith(("model name", "hardware")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def status() -> dict[str, Any]:
    """The CPU, which extensions are built, and the network kernels' instruction-set paths this
    CPU runs (fastest first: the one ``BatchedPPO`` uses unless told otherwise).

    Example:
        >>> sorted(status()["extensions"]) == sorted(EXTENSIONS)
        True
    """
    out: dict[str, Any] = {
        "cpu": cpu_model(),
        "machine": platform.machine(),
        "extensions": {n: ("built" if optional(n) is not None else "missing") for n in EXTENSIONS},
    }
    mlp = optional("controllers._mlp_fast")
    if mlp is not None and hasattr(mlp, "paths"):
        out["mlp_paths"] = list(mlp.paths())
    return out
