"""A run's sealed result record: made by :func:`execute`, checked and read by :func:`read_result`.

The record holds the task's key, function name, arguments relative to the sweep folder and their
digest, the wall time and the result; the driver writes it atomically with its own
``content_sha256`` (:func:`~plantsim.io.seal`) to ``<out>/runs/<key>.json``. A file that is
truncated, corrupt, edited, of an older format or of other arguments is a
:class:`~plantsim.io.CorruptFileError`, never a result.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from plantsim.io import CorruptFileError, check_sealed, read_json
from plantsim.sweep.tasks import _CURRENT, Job, Task, _digest, _resolve

_FORMAT = 3
"""Result-file format: 3 stores the arguments relative to the sweep folder and the record's own
``content_sha256``. Files of formats 1 and 2 (no content hash) are redone, never read."""


def execute(job: Job, progress: Callable[[int], None]) -> dict[str, Any]:
    """Run one job; returns its result record (what :func:`run_sweep` writes to ``job.path``)."""
    t0 = time.perf_counter()
    token = _CURRENT.set(job)
    try:
        result = _resolve(job)(job.task.args, progress)
    finally:
        _CURRENT.reset(token)
    return {
        "format": _FORMAT,
        "key": job.task.key,
        "digest": job.digest,
        "fn": job.task.fn,
        "args": job.stored_args,
        "seconds": time.perf_counter() - t0,
        "result": result,
    }


def read_result(path: Path, task: Task, folder: str | os.PathLike[str] | None = None) -> Any:
    """The result stored for ``task`` at ``path`` (a file of the sweep ``folder``, by default
    the folder holding ``runs/``).

    Raises:
        FileNotFoundError: no file.
        CorruptFileError: the file is truncated, corrupt, incomplete, of an older format (no
            content hash), edited (its content does not match its ``content_sha256``, or its
            arguments their digest) or belongs to another task or arguments.
    """
    try:
        data = read_json(path)
    except UnicodeDecodeError as e:  # binary (a pickle, say): not a result file
        raise CorruptFileError(f"{path} is not valid JSON (not UTF-8 text: {e})") from None
    fmt = data.get("format") if isinstance(data, dict) else None
    if fmt in (1, 2) and "result" in data:
        raise CorruptFileError(
            f"{path} is a result file of format {fmt}, without a content hash (older versions)"
        )
    if fmt != _FORMAT or "result" not in data:
        raise CorruptFileError(f"{path} is not a complete result file")
    check_sealed(path, data)
    if folder is None:
        folder = _sweep_folder(Path(path), task.key)
    want = task.digest_in(folder)
    if data.get("key") != task.key or data.get("digest") != want:
        raise CorruptFileError(f"{path} was made by a different task (key or arguments changed)")
    if _digest(str(data.get("fn")), data.get("args") or {}) != want:
        raise CorruptFileError(f"{path} was edited: its arguments do not match its digest")
    return data["result"]


def _sweep_folder(path: Path, key: str) -> Path:
    # <folder>/runs/<key>.json
    return path.parents[len(Path(key).parts)]
