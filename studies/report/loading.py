"""Where each study writes its results file, and reading those files: sealed, or "corrupt".

:data:`STUDIES` names every study the report reads (its folder under the results root for a
preset, its file and the ``study`` field expected in it); :func:`load_results` reads them all and
never raises for a bad file: a missing one is ``missing``, an unreadable, edited or unsealed one
``corrupt`` with the reason. :func:`file_sha256` hashes a file named in the results (set files,
the FMU) to check it against the hash recorded.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plantsim.io import CorruptFileError, check_sealed, read_json

__all__ = ["STUDIES", "STUDIES_BY_KEY", "Loaded", "StudySource", "file_sha256", "load_results"]


@dataclass(frozen=True)
class StudySource:
    """One study's results file: its key, its title in the report, its folder under the results
    root for a preset, its file name and the ``study`` field expected in it."""

    key: str
    title: str
    folder: Callable[[Path, str], Path]
    results_name: str = "results.json"
    study_name: str | None = None
    """The ``study`` field expected in the file (``None``: not checked)."""


STUDIES: tuple[StudySource, ...] = (
    StudySource("sets", "Invariant sets (CIS, RCIS)", lambda r, p: r / "sets", "summary.json"),
    StudySource("offline-training", "Offline training (Table 2, Fig. 4)",
                lambda r, p: r / "offline-training" / p, study_name="offline-training"),
    StudySource("sampling-efficiency", "Sampling efficiency (Table 3)",
                lambda r, p: r / "sampling-efficiency" / p, study_name="sampling-efficiency"),
    StudySource("online-stability", "Online stability (Sec. 5.5, Figs. 5-6)",
                lambda r, p: r / "online-stability" / p, study_name="online-stability"),
    StudySource("robust-agent", "RCIS-trained agent (Sec. 6.1, Fig. 8)",
                lambda r, p: r / "robust" / "offline-training" / p, study_name="offline-training"),
    StudySource("online-robust", "Online under disturbance (Sec. 6.2)",
                lambda r, p: r / "online-robust" / p, study_name="online-robust"),
    StudySource("timing", "Time usage (Sec. 6.3)", lambda r, p: r / "timing" / p,
                study_name="timing"),
    StudySource("objectives", "Control objectives (Table 4, Fig. 9)",
                lambda r, p: r / "objectives" / p, study_name="objectives"),
)  # fmt: skip
STUDIES_BY_KEY = {s.key: s for s in STUDIES}


@dataclass
class Loaded:
    """One study's results file: ``status`` is ``ok``, ``missing`` or ``corrupt``."""

    source: StudySource
    path: Path
    status: str
    data: dict[str, Any] = field(default_factory=dict)
    error: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def folder(self) -> Path:
        return self.path.parent


def load_results(results: str | Path, preset: str) -> dict[str, Loaded]:
    """Every study's results file under ``results`` for ``preset``; never raises for a bad file."""
    root = Path(results)
    out: dict[str, Loaded] = {}
    for s in STUDIES:
        path = s.folder(root, preset) / s.results_name
        if not path.exists():
            out[s.key] = Loaded(s, path, "missing")
            continue
        try:
            data = check_sealed(path, read_json(path))  # edited or unsealed: not shown
        except (CorruptFileError, OSError, UnicodeDecodeError) as e:
            out[s.key] = Loaded(s, path, "corrupt", error=f"{type(e).__name__}: {e}")
            continue
        if not isinstance(data, dict):
            err = f"expected a JSON object, found {type(data).__name__}"
            out[s.key] = Loaded(s, path, "corrupt", error=err)
            continue
        if s.study_name is not None and data.get("study", s.study_name) != s.study_name:
            err = f"written by study {data.get('study')!r}, expected {s.study_name!r}"
            out[s.key] = Loaded(s, path, "corrupt", error=err)
            continue
        out[s.key] = Loaded(s, path, "ok", data=data)
    return out


def file_sha256(path: Path) -> str | None:
    """The SHA-256 of the file at ``path`` now (``None`` if it cannot be read)."""
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None
