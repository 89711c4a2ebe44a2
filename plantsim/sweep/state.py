"""A running task's state between checkpoints, kept as data: JSON plus one ``.npz``, never a pickle.

:func:`save_task_state` (in a task, at its checkpoints) writes the state of the running task;
:func:`load_task_state` (in a rerun of the same task and arguments) reads it back, checked for
form, task and integrity, or refuses it with one line on stderr so the task starts over. Nothing
read from a results folder can run code.
"""

from __future__ import annotations

import hashlib
import io
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from plantsim.errors import PlantsimError, TaskStateError
from plantsim.io import write_bytes_atomic, write_text_atomic
from plantsim.sweep.tasks import _CURRENT, Job

T = TypeVar("T")

_STATE_FORMAT = 1
"""Format of a saved task state: a JSON document (``<key>.state.json``) holding the structure and
naming one ``.npz`` beside it (by its SHA-256) that holds the arrays."""
_ARRAY = "__array__"
"""The key of a document entry standing for an array of the ``.npz``: ``{"__array__": "a3"}``."""
_ARRAY_KINDS = frozenset("biuf")
"""Array dtypes a state may hold: booleans, integers, floats (never objects, strings, records)."""
_STATE_ERRORS = (PlantsimError, ValueError, TypeError, KeyError, IndexError, AttributeError)
"""What a malformed state raises in a task's check (it is refused, never a crash)."""


def _encode_state(value: Any, arrays: dict[str, np.ndarray], where: str = "state") -> Any:
    """``value`` as a JSON-ready tree; every array moved to ``arrays`` (tuples become lists)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in _ARRAY_KINDS:
            raise TypeError(f"{where}: arrays of dtype {value.dtype} cannot be saved as task state")
        name = f"a{len(arrays)}"
        arrays[name] = np.ascontiguousarray(value)
        return {_ARRAY: name}
    if isinstance(value, np.generic):
        value = value.item()
    if value is None or isinstance(value, bool | int | float | str):
        return value
    if isinstance(value, list | tuple):
        return [_encode_state(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str) or k == _ARRAY:
                raise TypeError(f"{where}: key {k!r} is not allowed in a task state")
            out[k] = _encode_state(v, arrays, f"{where}[{k!r}]")
        return out
    raise TypeError(
        f"{where}: a {type(value).__name__} cannot be saved as task state (allowed: dict, list, "
        "tuple, str, int, float, bool, None, numpy arrays of numbers or booleans)"
    )


def _decode_state(value: Any, arrays: dict[str, np.ndarray], where: str = "state") -> Any:
    """The tree :func:`_encode_state` made, its array references replaced by the arrays."""
    if isinstance(value, list):
        return [_decode_state(v, arrays, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        if _ARRAY in value:
            name = value[_ARRAY]
            if len(value) != 1 or not isinstance(name, str) or name not in arrays:
                raise TaskStateError(f"{where} names no array of the state's .npz: {value!r}")
            return arrays[name]
        return {k: _decode_state(v, arrays, f"{where}[{k!r}]") for k, v in value.items()}
    return value


def _arrays_name(doc: Path, sha: str) -> str:
    """The ``.npz`` beside the state document ``doc`` for arrays of SHA-256 ``sha``."""
    return f"{doc.stem}.{sha[:16]}.npz"


def _arrays_files(doc: Path) -> list[Path]:
    """Every ``.npz`` of the state document ``doc`` (of any content)."""
    pattern = re.compile(rf"^{re.escape(doc.stem)}\.[0-9a-f]{{16}}\.npz$")
    if not doc.parent.is_dir():
        return []
    return [p for p in doc.parent.iterdir() if pattern.match(p.name)]


def _remove_task_state(doc: Path) -> None:
    """Delete the state document ``doc``, its arrays and the task's pickle beside it, if any."""
    for p in [doc, *_arrays_files(doc), _legacy_state(doc)]:
        p.unlink(missing_ok=True)


def _legacy_state(doc: Path) -> Path:
    """The ``.pkl`` beside ``doc``: a pickled state of the same task, deleted with it."""
    name = doc.name.removesuffix(".state.json")
    return doc.with_name(f"{name}.pkl")


def save_task_state(state: Any) -> bool:
    """Keep ``state`` for the running task, so a rerun after a kill can continue.

    For long tasks: call it at checkpoints; :func:`load_task_state` in a rerun of the *same* task
    (same digest) gets the last state back. ``state`` is a tree of dicts (string keys), lists,
    tuples (read back as lists), strings, numbers, booleans, None and numpy arrays of numbers or
    booleans; it is written as data that cannot run code when read: the tree as JSON
    (``runs/.partial/<key>.state.json``, on the shared filesystem for Ray) naming, by its SHA-256,
    one ``.npz`` beside it with the arrays. The arrays go first, the document last (each
    atomically), so a kill at any moment leaves the previous state or the new one. Both are
    deleted once the task's result is written. Returns False (and keeps nothing) outside a sweep
    task.

    Raises:
        TypeError: ``state`` holds another type (the message names where).
    """
    job = _CURRENT.get()
    if job is None or not job.partial:
        return False
    arrays: dict[str, np.ndarray] = {}
    tree = _encode_state(state, arrays)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    sha = hashlib.sha256(data).hexdigest()
    doc = Path(job.partial)
    name = _arrays_name(doc, sha)
    write_bytes_atomic(doc.with_name(name), data)
    record = {
        "format": _STATE_FORMAT,
        "key": job.task.key,
        "digest": job.digest,
        "arrays": {"file": name, "sha256": sha},
        "state": tree,
    }
    write_text_atomic(doc, json.dumps(record, allow_nan=True) + "\n")
    for old in _arrays_files(doc):
        if old.name != name:
            old.unlink(missing_ok=True)
    return True


def _read_task_state(doc: Path, job: Job) -> Any:
    """The state stored at ``doc`` for ``job``, checked for form, task and integrity.

    Raises:
        FileNotFoundError: no state document.
        TaskStateError: anything else is wrong with it (the message says what).
    """
    text = doc.read_bytes()
    try:
        record = json.loads(text)
    except (UnicodeDecodeError, ValueError) as e:
        raise TaskStateError(f"not a JSON state document ({e})") from None
    if not isinstance(record, dict) or record.get("format") != _STATE_FORMAT:
        raise TaskStateError(f"not a task state of format {_STATE_FORMAT}")
    if record.get("key") != job.task.key or record.get("digest") != job.digest:
        raise TaskStateError("saved by another task or for other arguments")
    ref = record.get("arrays")
    if not isinstance(ref, dict) or not isinstance(ref.get("sha256"), str):
        raise TaskStateError("names no arrays file")
    sha = ref["sha256"]
    if not re.fullmatch(r"[0-9a-f]{64}", sha) or ref.get("file") != _arrays_name(doc, sha):
        raise TaskStateError(f"names an arrays file of another form: {ref.get('file')!r}")
    npz = doc.with_name(ref["file"])
    try:
        data = npz.read_bytes()
    except FileNotFoundError:
        raise TaskStateError(f"its arrays file {npz} is missing") from None
    if hashlib.sha256(data).hexdigest() != sha:
        raise TaskStateError(f"its arrays file {npz} does not match its SHA-256")
    arrays: dict[str, np.ndarray] = {}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            for name in z.files:
                arrays[name] = z[name]
    except Exception as e:  # noqa: BLE001 - zip/npy errors, object arrays: not our arrays
        raise TaskStateError(f"its arrays file {npz} cannot be read without pickle: {e}") from None
    for name, a in arrays.items():
        if a.dtype.kind not in _ARRAY_KINDS:
            raise TaskStateError(f"array {name!r} of {npz} has dtype {a.dtype}")
    return _decode_state(record.get("state"), arrays)


def load_task_state(check: Callable[[Any], T] | None = None) -> Any | None:
    """The state the running task saved in an earlier, interrupted run (same task and
    arguments), or None: none saved, outside a sweep, or refused.

    A state is refused — one line on stderr names its file and why, and the task starts over —
    when its document or arrays are malformed, truncated, edited, of another task or arguments,
    or when ``check(state)`` raises (a toolkit error, ``ValueError``, ``TypeError``,
    ``KeyError``, ``IndexError`` or ``AttributeError``). ``check`` validates the state's types and
    shapes (and may apply it); its return value is what this returns. Nothing read runs code: no
    pickle is ever loaded (a ``.pkl`` of an older version is reported and ignored).
    """
    job = _CURRENT.get()
    if job is None or not job.partial:
        return None
    doc = Path(job.partial)
    legacy = _legacy_state(doc)
    if legacy != doc and legacy.exists():
        print(
            f"sweep: ignoring {legacy}: a pickled task state (older versions) is never loaded",
            file=sys.stderr,
        )
    try:
        state = _read_task_state(doc, job)
    except FileNotFoundError:
        return None
    except _STATE_ERRORS as e:
        return _refuse_state(doc, job, e)
    if check is None:
        return state
    try:
        return check(state)
    except _STATE_ERRORS as e:
        return _refuse_state(doc, job, e)


def _refuse_state(doc: Path, job: Job, why: BaseException) -> None:
    print(
        f"sweep: ignoring the saved state {doc} of {job.task.key} (it starts over): {why}",
        file=sys.stderr,
    )
