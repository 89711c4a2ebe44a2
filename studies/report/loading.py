"""Where each study writes its results file, and reading those files: sealed, or "corrupt".

:func:`study_sources` names every results file the report reads — the sets' summary, then each
stage of the registered studies (:func:`studies.stages.stages_by_study`: its folder under the
results root for a preset, its file, the ``study`` field expected in it, the study that declares
it and that study's report section); :func:`load_results` reads them all and never raises for a
bad file: a missing one is ``missing``, an unreadable, edited or unsealed one ``corrupt`` with
the reason. :func:`file_sha256` hashes a file named in the results (set files, the FMU) to check
it against the hash recorded.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plantsim.io import CorruptFileError, check_sealed, read_json

__all__ = ["SETS_TITLE", "Loaded", "StudySource", "file_sha256", "load_results", "study_sources"]

SETS_TITLE = "Invariant sets (CIS, RCIS)"
"""The title of the sets' results (``<root>/sets/summary.json``, the first stage's)."""


@dataclass(frozen=True)
class StudySource:
    """One results file: its key (the stage that writes it), its title in the report, its folder
    under the results root for a preset, its file name, the ``study`` field expected in it, the
    study that declares the stage and that study's report section."""

    key: str
    title: str
    folder: Path
    results_name: str = "results.json"
    study_name: str | None = None
    """The ``study`` field expected in the file (``None``: not checked)."""
    owner: str | None = None
    """The registered study whose :meth:`~studies.study.Study.stages` declares the stage
    (``None``: the sets)."""
    section: str | None = None
    """The owner's :attr:`~studies.study.Study.report` (``"module:NAME"``; ``None``: none)."""


def study_sources(results: str | Path, preset: str) -> tuple[StudySource, ...]:
    """Every results file of ``preset`` under ``results``: the sets', then each registered
    study's stages in the registry's order."""
    from studies.stages import stages_by_study
    from studies.study import get_study

    root = Path(results)
    out = [StudySource("sets", SETS_TITLE, root / "sets", "summary.json")]
    for owner, stages in stages_by_study(preset, root).items():
        section = get_study(owner).report
        for st in stages:
            if st.folder is None:
                continue
            out.append(StudySource(st.name, st.title or st.name, st.folder,
                                   study_name=st.study, owner=owner,
                                   section=section))  # fmt: skip
    return tuple(out)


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
    for s in study_sources(root, preset):
        path = s.folder / s.results_name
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
