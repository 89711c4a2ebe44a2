"""Atomic result files: a reader never sees a half-written file, an interrupted run loses nothing.

Every writer goes to a temporary file in the target folder, flushes it to disk and renames it over
the target (``os.replace`` is atomic on POSIX). :func:`read_json` turns a truncated or corrupt file
into :class:`CorruptFileError`, so callers redo that piece of work instead of reading garbage.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from plantsim.errors import CorruptFileError, MissingFileError

__all__ = [
    "CONTENT_FIELD",
    "check_sealed",
    "content_sha256",
    "seal",
    "PROJECT_ROOT",
    "CorruptFileError",
    "MissingFileError",
    "resolve_input",
    "read_json",
    "write_bytes_atomic",
    "write_csv_atomic",
    "write_json_atomic",
    "write_text_atomic",
    "save_figure_atomic",
]


_UMASK = os.umask(0)
os.umask(_UMASK)


def _project_root() -> Path | None:
    root = Path(__file__).resolve().parent.parent
    return root if (root / "pyproject.toml").is_file() else None


PROJECT_ROOT: Path | None = _project_root()
"""The checkout this package runs from (the folder of its ``pyproject.toml``), None if the package
is installed elsewhere. Relative input paths fall back to it (see :func:`resolve_input`)."""


def resolve_input(
    path: str | os.PathLike[str], *, base: str | os.PathLike[str] | None = None, what: str = "file"
) -> Path:
    """The absolute path of an input file named ``path``.

    An absolute ``path`` is taken as it is. A relative one is tried, in this order, against
    ``base`` (e.g. the folder of the config file that names it), the current folder, and
    :data:`PROJECT_ROOT` — so the documented ``results/sets/cis.json`` works from any folder, a
    notebook's included. The first that exists wins.

    Args:
        path: the file as given by the user.
        base: a folder to try first (None: none).
        what: what the file is, for the error message (``"set file"``).

    Raises:
        MissingFileError: no candidate exists; the message lists the absolute paths tried.
    """
    p = Path(path).expanduser()
    if p.is_absolute():
        candidates = [p]
    else:
        folders = [Path(base)] if base is not None else []
        folders.append(Path.cwd())
        if PROJECT_ROOT is not None:
            folders.append(PROJECT_ROOT)
        candidates = []
        for folder in folders:
            c = (folder / p).absolute()
            if c not in candidates:
                candidates.append(c)
    for c in candidates:
        if c.exists():
            return c
    tried = ", ".join(str(c) for c in candidates)
    raise MissingFileError(f"{what} {str(path)!r} does not exist (tried {tried})")


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, fsync, rename)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # mkstemp makes 0600; results are meant to be shared
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return target


def write_text_atomic(path: str | os.PathLike[str], text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_json_atomic(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON (keys in insertion order, no NaN) atomically."""
    return write_text_atomic(path, json.dumps(obj, indent=2, allow_nan=False) + "\n")


def write_csv_atomic(
    path: str | os.PathLike[str], header: Sequence[str], rows: Iterable[Sequence[Any]]
) -> Path:
    """Write a CSV with a header row atomically; floats keep full precision (``repr``)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([repr(float(v)) if isinstance(v, float) else v for v in row])
    return write_text_atomic(path, buf.getvalue())


def save_figure_atomic(fig: Any, path: str | os.PathLike[str], **savefig_kwargs: Any) -> Path:
    """Save a matplotlib figure atomically (the format follows the file suffix)."""
    target = Path(path)
    buf = io.BytesIO()
    fig.savefig(buf, format=target.suffix.lstrip(".") or "png", **savefig_kwargs)
    return write_bytes_atomic(target, buf.getvalue())


def read_json(path: str | os.PathLike[str]) -> Any:
    """Read a JSON file; a missing file raises FileNotFoundError, a corrupt one CorruptFileError."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except UnicodeDecodeError as e:  # a binary file (e.g. a planted pickle) is not JSON either
        raise CorruptFileError(f"{p} is not a UTF-8 text file ({e}); delete it or rerun") from e
    except json.JSONDecodeError as e:
        raise CorruptFileError(f"{p} is not valid JSON ({e}); delete it or rerun to redo it") from e


CONTENT_FIELD = "content_sha256"
"""The field of a sealed record holding the SHA-256 of the rest of it (:func:`content_sha256`)."""


def content_sha256(record: dict[str, Any]) -> str:
    """SHA-256 of the canonical JSON (sorted keys, no spaces, no NaN) of ``record`` without its
    ``content_sha256`` field: what a result file stores to show it was not edited since.

    The same number after a JSON round trip (floats are written exactly). A check against
    accidents and hand edits, not a signature: whoever edits a file on purpose can recompute it.
    """
    rest = {k: v for k, v in record.items() if k != CONTENT_FIELD}
    text = json.dumps(rest, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def seal(record: dict[str, Any]) -> dict[str, Any]:
    """``record`` with its :func:`content_sha256` as its last field (what is written)."""
    rest = {k: v for k, v in record.items() if k != CONTENT_FIELD}
    return {**rest, CONTENT_FIELD: content_sha256(rest)}


def check_sealed(path: str | os.PathLike[str], data: Any) -> dict[str, Any]:
    """``data`` (read from ``path``) if it is a record whose ``content_sha256`` matches it.

    Raises:
        CorruptFileError: it is not a record, has no content hash or another one (edited).
    """
    if not isinstance(data, dict) or not isinstance(data.get(CONTENT_FIELD), str):
        raise CorruptFileError(f"{path} has no {CONTENT_FIELD} (not written by this version)")
    if data[CONTENT_FIELD] != content_sha256(data):
        raise CorruptFileError(f"{path} was edited: its content does not match its {CONTENT_FIELD}")
    return data
