"""A parallel, resumable sweep of independent runs (training runs of a study).

A sweep is a list of :class:`Task`: a unique ``key``, the function that performs it and JSON-ready
``args``. The function is named by a *stable* name it was registered under with
:func:`sweep_task` (or, for unregistered functions, ``"package.module:function"``), so moving a
registered function to another module changes nothing a sweep has stored (the function is only
ever the one a :class:`Task` built by code names, never one named by a file). Each finished task
leaves one result file ``<out>/runs/<key>.json``, written atomically by the driver, holding the
task's digest next to the result and the SHA-256 of its own content (``content_sha256``, see
:func:`seal`). The digest hashes the function's name and the arguments with every path inside
the sweep folder written relative to it (``$SWEEP/...``), so a results folder that is copied or
moved, and resumed from its new place, is still recognized. :func:`run_sweep`

* skips every task whose result file is complete, unedited and has the same digest — a rerun
  repeats no work;
* redoes a task whose file is truncated, corrupt, incomplete, edited (content or arguments no
  longer match their hashes), of an older format without a content hash, or from other arguments
  (and says so, one line on stderr naming the file); it never reads such a file as a result;
* runs the rest on a :class:`Backend`: :class:`LocalBackend` (default; one process per core,
  torch limited to one thread each), :class:`RayBackend` (a local Ray instance or an existing Ray
  cluster; ``pip install 'plantsim[ray]'``) or :class:`SerialBackend` (this process);
* shows progress over the ``units`` of all runs: a tqdm bar on a terminal, one line per finished
  task (and at most one status line a minute) when stderr is a file or a pipe;
* on Ctrl-C stops the workers at once and ends with one line saying how many tasks finished (their
  files are kept) and which to rerun, exit status 130, no traceback (:class:`SweepInterrupted`).

A killed sweep therefore loses at most the runs in flight — and of those only the work since their
last checkpoint, if they keep their state with :func:`save_task_state` (the batched training tasks
do, at every test checkpoint: as JSON plus one ``.npz``, never a pickle, so a planted file cannot
run code; a malformed one is refused and its task starts over); a killed driver takes its local
worker processes with it (they watch their parent), so no orphaned run keeps a core busy.

Task functions have the signature ``fn(args: dict, progress: Callable[[int], None]) -> dict``
(the result must be JSON-ready); they call ``progress(k)`` when ``k`` more units are done.
"""

from __future__ import annotations

import contextvars
import hashlib
import importlib
import io
import json
import multiprocessing as mp
import os
import queue
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np
from tqdm import tqdm

from plantsim.config import ConfigError
from plantsim.errors import PlantsimError, TaskStateError
from plantsim.io import (
    CorruptFileError,
    check_sealed,
    content_sha256,
    read_json,
    seal,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)

__all__ = [
    "BACKENDS",
    "Backend",
    "LocalBackend",
    "RayBackend",
    "SerialBackend",
    "SweepInterrupted",
    "SweepSummary",
    "Task",
    "TaskStateError",
    "check_sealed",
    "configure_backend",
    "content_sha256",
    "load_task_state",
    "make_backend",
    "run_sweep",
    "save_task_state",
    "seal",
    "sweep_task",
]

_KEY = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*$")
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.:/-]*$")
_FORMAT = 3
"""Result-file format: 3 stores the arguments relative to the sweep folder and the record's own
``content_sha256``. Files of formats 1 and 2 (no content hash) are redone, never read."""
_SWEEP = "$SWEEP"
"""Stands for the sweep folder in the arguments a digest is made of."""
BACKENDS = ("local", "ray")
"""Backends :func:`make_backend` can build (``--backend``)."""

TaskFn = Callable[[dict[str, Any], Callable[[int], None]], dict[str, Any]]
F = TypeVar("F", bound=Callable[..., Any])
T = TypeVar("T")
_REGISTRY: dict[str, Callable[..., Any]] = {}


def sweep_task(name: str) -> Callable[[F], F]:
    """Register a task function under a stable ``name`` (what :attr:`Task.fn` names).

    The name, not the function's module, goes into result files and digests: the function may move
    to another module (keeping its decorator) and every stored run stays valid. Any name of
    ``[A-Za-z0-9_.:/-]`` works; the studies keep their functions' historical
    ``"module:function"`` names, so files written before the registry existed stay valid too.

    Raises:
        ConfigError: ``name`` is malformed or already taken by another function.
    """
    if not isinstance(name, str) or not _NAME.match(name):
        raise ConfigError(
            f"sweep task name {name!r} must be a non-empty string of [A-Za-z0-9_.:/-]"
        )

    def register(fn: F) -> F:
        old = _REGISTRY.get(name)
        if old is not None and _where(old) != _where(fn):
            raise ConfigError(f"sweep task name {name!r} is taken by {_where(old)}")
        _REGISTRY[name] = fn
        return fn

    return register


def _where(fn: Callable[..., Any]) -> str:
    return f"{fn.__module__}:{fn.__qualname__}"


@dataclass(frozen=True)
class Task:
    """One independent run of a sweep."""

    key: str
    """Unique name, a relative path of ``[A-Za-z0-9._-]`` parts (e.g. ``"with-cis/run-03"``)."""
    fn: str
    """The function that performs the run: a name registered with :func:`sweep_task`, or an
    importable ``"package.module:function"``."""
    args: dict[str, Any]
    """JSON-ready arguments of ``fn``."""
    units: int = 1
    """Amount of work, in the units ``fn`` reports progress in (e.g. episodes)."""

    def __post_init__(self) -> None:
        if not isinstance(self.key, str) or not _KEY.match(self.key):
            raise ConfigError(f"task key {self.key!r} must be a relative path of [A-Za-z0-9._-]")
        if not isinstance(self.fn, str) or not _NAME.match(self.fn):
            raise ConfigError(
                f"task fn {self.fn!r} must be a name registered with sweep_task or "
                "'module:function'"
            )

    @property
    def digest(self) -> str:
        """SHA-256 of the function name and the canonical JSON of the arguments as given."""
        return _digest(self.fn, self.args)

    def digest_in(self, folder: str | os.PathLike[str]) -> str:
        """SHA-256 of the function name and the arguments relative to the sweep ``folder``
        (every path string inside it written ``$SWEEP/<relative path>``): what a result file
        is matched by, so a moved results folder still matches."""
        return _digest(self.fn, relative_args(self.args, folder))


def _digest(fn: str, args: Any) -> str:
    text = json.dumps({"fn": fn, "args": args}, sort_keys=True, allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def relative_args(args: Any, folder: str | os.PathLike[str]) -> Any:
    """``args`` with every string that is a path inside ``folder`` (relative to the current
    directory or absolute) replaced by ``"$SWEEP/<path relative to folder>"``; other values
    unchanged."""
    root = Path(folder).resolve()

    def rel(v: Any) -> Any:
        if isinstance(v, dict):
            return {k: rel(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [rel(x) for x in v]
        if isinstance(v, str) and ("/" in v or os.sep in v):
            try:
                p = Path(v).resolve()
            except (OSError, RuntimeError, ValueError):
                return v
            if p == root:
                return _SWEEP
            if p.is_relative_to(root):
                return f"{_SWEEP}/{p.relative_to(root).as_posix()}"
        return v

    return rel(args)


@dataclass(frozen=True)
class Job:
    """A task bound to its result file (what a backend executes)."""

    task: Task
    path: str
    """The result file (written by the driver)."""
    target: str
    """``"module:qualname"`` of the function, where a worker imports it from."""
    digest: str
    """The task's digest relative to the sweep folder (stored in the result file)."""
    stored_args: dict[str, Any]
    """The arguments relative to the sweep folder (stored in the result file)."""
    partial: str = ""
    """Where the task may keep its state between checkpoints: the JSON document
    (``runs/.partial/<key>.state.json``; its ``.npz`` beside it, see :func:`save_task_state`)."""


@dataclass
class SweepSummary:
    """What a sweep did."""

    results: dict[str, Any]
    """Result of every task, by key."""
    ran: list[str] = field(default_factory=list)
    """Keys run by this call."""
    skipped: list[str] = field(default_factory=list)
    """Keys whose complete result file was reused."""
    redone: dict[str, str] = field(default_factory=dict)
    """Keys whose existing file was rejected, with the reason."""


class SweepInterrupted(SystemExit):
    """The sweep was stopped by Ctrl-C (exit status 130). The one-line summary of what finished
    and what to rerun has been printed; finished tasks keep their result files. A
    ``SystemExit``, so the command ends without a traceback."""

    def __init__(self, finished: Sequence[str], left: Sequence[str]) -> None:
        super().__init__(130)
        self.finished, self.left = list(finished), list(left)


def _target(fn: str) -> str:
    registered = _REGISTRY.get(fn)
    if registered is not None:
        return _where(registered)
    if ":" not in fn:
        raise ConfigError(
            f"task fn {fn!r} is not registered with plantsim.sweep.sweep_task (import the module "
            "that defines it first) and is not 'module:function'"
        )
    return fn


def _resolve(job: Job) -> TaskFn:
    fn = _REGISTRY.get(job.task.fn)
    if fn is None:
        mod, _, name = job.target.partition(":")
        module = importlib.import_module(mod)  # registers the function if it is decorated
        fn = _REGISTRY.get(job.task.fn)
        if fn is None:
            fn = module
            for part in name.split("."):
                fn = getattr(fn, part)
    return fn  # type: ignore[return-value]


_CURRENT: contextvars.ContextVar[Job | None] = contextvars.ContextVar("sweep_job", default=None)

# -- task state between checkpoints ---------------------------------------------------------------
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
    """Delete the state document ``doc`` and its arrays (and a legacy pickle of the task)."""
    for p in [doc, *_arrays_files(doc), _legacy_state(doc)]:
        p.unlink(missing_ok=True)


def _legacy_state(doc: Path) -> Path:
    """Where earlier versions pickled the state of the task whose document is ``doc``."""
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


class Backend(Protocol):
    """Where jobs run. ``run`` yields ``(job, record)`` as jobs finish (any order); the record is
    :func:`execute`'s, which the driver writes. A failed run raises (after the runs in flight,
    where the backend can wait for them); Ctrl-C stops every run at once."""

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]: ...


class SerialBackend:
    """Runs jobs one after another in this process (debugging, tests, tiny sweeps)."""

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]:
        for job in jobs:
            yield job, execute(job, progress)


# -- local processes ------------------------------------------------------------------------------
_PROGRESS: Any = None  # the worker's progress queue (set by _init_worker)


def _limit_threads() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # a task without torch is fine
        pass


def die_with_parent(parent: int) -> None:
    """End this process within half a second of the process ``parent`` going away (killed,
    crashed): an orphan reparented to init would otherwise finish its work unseen, then sit idle.
    Sweep workers watch their driver; ``run-all``'s stage processes watch ``run-all``."""

    def watch() -> None:
        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(0.5)

    threading.Thread(target=watch, daemon=True, name="sweep-parent-watch").start()


def _init_worker(q: Any, parent: int) -> None:
    global _PROGRESS
    _PROGRESS = q
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle
    die_with_parent(parent)
    _limit_threads()


def _execute_in_worker(job: Job) -> dict[str, Any]:
    q = _PROGRESS
    return execute(job, lambda k: q.put(k))


class LocalBackend:
    """Runs jobs in parallel local processes (``spawn``), torch limited to one thread each.

    Workers ignore Ctrl-C (the driver stops them) and end when the driver process dies.

    Args:
        workers: number of processes; one per core if None.
    """

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ConfigError(f"workers must be >= 1, got {workers}")
        self.workers = workers or os.cpu_count() or 1

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]:
        if not jobs:
            return
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, len(jobs)),
            mp_context=ctx,
            initializer=_init_worker,
            initargs=(q, os.getpid()),
        )
        pending: dict[Future[dict[str, Any]], Job] = {}
        try:
            pending = {pool.submit(_execute_in_worker, job): job for job in jobs}
            error: BaseException | None = None
            while pending:
                done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                _drain(q, progress)
                for fut in done:
                    job = pending.pop(fut)
                    if fut.cancelled():
                        continue
                    exc = fut.exception()
                    if exc is not None:
                        if error is None:  # runs in flight finish and keep their results;
                            error = exc  # queued ones do not start
                            for other in pending:
                                other.cancel()
                        continue
                    yield job, fut.result()
            _drain(q, progress)
            if error is not None:
                raise error
            pool.shutdown(wait=True)
        except BaseException:
            # Ctrl-C, a closed generator, a failed run: stop every worker now
            for p in list(getattr(pool, "_processes", {}).values()):
                if p.is_alive():
                    p.terminate()
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        finally:
            q.close()
            q.join_thread()


def _drain(q: Any, progress: Callable[[int], None]) -> None:
    while True:
        try:
            progress(q.get_nowait())
        except queue.Empty:
            return


# -- Ray ------------------------------------------------------------------------------------------
def _import_ray() -> Any:
    try:
        import ray
    except ImportError as e:
        raise ConfigError(
            "the ray backend needs Ray: pip install 'plantsim[ray]' (or pip install ray)"
        ) from e
    return ray


class _ProgressSink:
    """A Ray actor adding up the units the tasks report (the driver takes them)."""

    def __init__(self) -> None:
        self.n = 0

    def add(self, k: int) -> None:
        self.n += k

    def take(self) -> int:
        n, self.n = self.n, 0
        return n


def _ray_execute(job: Job, sink: Any) -> dict[str, Any]:
    """One job in a Ray worker: one torch thread; progress sent at most twice a second."""
    _limit_threads()
    state = {"pending": 0, "last": time.monotonic()}

    def progress(k: int) -> None:
        state["pending"] += k
        if time.monotonic() - state["last"] >= 0.5:
            sink.add.remote(state["pending"])
            state["pending"], state["last"] = 0, time.monotonic()

    try:
        return execute(job, progress)
    finally:
        if state["pending"]:
            sink.add.remote(state["pending"])


class RayBackend:
    """Runs each job as one Ray task (one CPU each) on a local Ray instance or a Ray cluster.

    The driver writes the result files (atomically, as with the other backends), so results and
    resumption are the same whatever ran them. The tasks read their inputs and save their agents
    under the paths in their arguments: on a cluster, the results folder (and the set files) must
    be on a filesystem every node mounts at the same path, and every node needs this package
    installed (``pip install 'plantsim[ray]'``).

    Args:
        workers: CPUs of the local Ray instance started when ``address`` is None (one per core if
            None); with ``address``, the cluster's own CPUs are used and ``workers`` is ignored.
        address: an existing cluster's address (``ray.init(address=...)``, e.g. ``"auto"`` on a
            cluster node or ``"ray://head:10001"``); None starts a local instance.
        runtime_env: Ray runtime environment of the tasks; by default the driver's current folder
            is put on the workers' ``PYTHONPATH`` (so modules next to it import as in the driver).
    """

    def __init__(
        self,
        workers: int | None = None,
        address: str | None = None,
        runtime_env: dict[str, Any] | None = None,
    ) -> None:
        if workers is not None and workers < 1:
            raise ConfigError(f"workers must be >= 1, got {workers}")
        if address is not None and (not isinstance(address, str) or not address.strip()):
            raise ConfigError(f"ray address must be a non-empty string, got {address!r}")
        self.workers = workers or os.cpu_count() or 1
        self.address = address
        self.runtime_env = runtime_env

    def _init(self, ray: Any) -> bool:
        """Connect (or start) Ray; True if this call did, so :meth:`run` shuts it down."""
        if ray.is_initialized():
            return False
        env = self.runtime_env
        if env is None:
            path = os.pathsep.join(p for p in (os.getcwd(), os.environ.get("PYTHONPATH")) if p)
            env = {"env_vars": {"PYTHONPATH": path, "OMP_NUM_THREADS": "1"}}
        kwargs: dict[str, Any] = {"runtime_env": env, "include_dashboard": False}
        if self.address is None:
            kwargs["num_cpus"] = self.workers
        ray.init(address=self.address, **kwargs)
        return True

    def run(
        self, jobs: Sequence[Job], progress: Callable[[int], None]
    ) -> Iterator[tuple[Job, dict[str, Any]]]:
        if not jobs:
            return
        ray = _import_ray()
        started = self._init(ray)
        refs: dict[Any, Job] = {}
        try:
            sink = ray.remote(num_cpus=0)(_ProgressSink).remote()
            remote = ray.remote(num_cpus=1, max_retries=0)(_ray_execute)
            refs = {remote.remote(job, sink): job for job in jobs}
            while refs:
                done, _ = ray.wait(list(refs), num_returns=1, timeout=0.5)
                k = ray.get(sink.take.remote())
                if k:
                    progress(k)
                for ref in done:
                    job = refs.pop(ref)
                    try:
                        record = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:  # the run's own error, unwrapped
                        raise e.as_instanceof_cause() from None
                    yield job, record
            k = ray.get(sink.take.remote())
            if k:
                progress(k)
        except BaseException:
            for ref in refs:  # a failed run or Ctrl-C: stop the others
                ray.cancel(ref, force=True)
            raise
        finally:
            if started:
                ray.shutdown()


# -- backend selection ----------------------------------------------------------------------------
_DEFAULT: dict[str, Any] = {"backend": "local", "address": None}


def configure_backend(backend: str = "local", ray_address: str | None = None) -> None:
    """Choose what :func:`make_backend` builds for this process (the ``--backend`` and
    ``--ray-address`` options of the study commands).

    Raises:
        ConfigError: an unknown backend, or an address without ``backend="ray"``.
    """
    if backend not in BACKENDS:
        raise ConfigError(f"backend {backend!r} is not valid; choose one of: {', '.join(BACKENDS)}")
    if ray_address is not None and backend != "ray":
        raise ConfigError(f"a ray address ({ray_address!r}) needs backend 'ray', not {backend!r}")
    _DEFAULT.update(backend=backend, address=ray_address)


def make_backend(workers: int = 0) -> Backend:
    """The configured backend (see :func:`configure_backend`; local by default) with ``workers``
    processes / local Ray CPUs (0 = one per core)."""
    if _DEFAULT["backend"] == "ray":
        return RayBackend(workers or None, address=_DEFAULT["address"])
    return LocalBackend(workers or None)


# -- progress -------------------------------------------------------------------------------------
class _Progress:
    """Progress of a sweep on stderr, readable on a terminal and in a log file alike.

    On a terminal: one tqdm bar over the units of all tasks. Otherwise (output redirected to a
    file or pipe) no carriage-return redraws: one line when a task finishes and at most one
    status line per ``interval`` seconds in between.
    """

    def __init__(
        self,
        total: int,
        initial: int,
        n_tasks: int,
        n_done: int,
        desc: str,
        enabled: bool,
        interval: float = 60.0,
    ) -> None:
        self.total, self.done, self.n_tasks, self.n_done = total, initial, n_tasks, n_done
        self.desc, self.enabled, self.interval = desc, enabled, interval
        self._start_units = initial
        self._t0 = self._last = time.monotonic()
        self._bar: tqdm | None = None
        if enabled and sys.stderr.isatty():
            self._bar = tqdm(
                total=total,
                initial=initial,
                desc=desc,
                unit="ep",
                dynamic_ncols=True,
                file=sys.stderr,
            )
            self._bar.set_postfix_str(f"{n_done}/{n_tasks} runs", refresh=False)
        elif enabled:
            self._line(f"{n_done}/{n_tasks} tasks already done, {n_tasks - n_done} to run")

    def __enter__(self) -> _Progress:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.close()

    def _line(self, text: str) -> None:
        print(f"{self.desc}: {text}", file=sys.stderr, flush=True)

    def _status(self) -> str:
        elapsed = time.monotonic() - self._t0
        pct = 100.0 * self.done / max(self.total, 1)
        rate = (self.done - self._start_units) / max(elapsed, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        eta = _hms(left) if left == left else "?"
        return (
            f"{pct:5.1f}% ({self.done:,}/{self.total:,} units), "
            f"{self.n_done}/{self.n_tasks} tasks done, {_hms(elapsed)} elapsed, ~{eta} left"
        )

    def update(self, k: int) -> None:
        """``k`` more units done."""
        self.done += k
        if self._bar is not None:
            self._bar.update(k)
        elif self.enabled and time.monotonic() - self._last >= self.interval:
            self._last = time.monotonic()
            self._line(self._status())

    def task_done(self, key: str) -> None:
        """Task ``key`` finished (its result file is written)."""
        self.n_done += 1
        if self._bar is not None:
            self._bar.set_postfix_str(f"{self.n_done}/{self.n_tasks} runs", refresh=False)
        elif self.enabled:
            self._last = time.monotonic()
            self._line(f"finished {key}; {self._status()}")


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


# -- the sweep ------------------------------------------------------------------------------------
def run_sweep(
    tasks: Sequence[Task],
    out: str | os.PathLike[str],
    backend: Backend | None = None,
    *,
    show_progress: bool = True,
    desc: str = "sweep",
) -> SweepSummary:
    """Run every task not already finished under ``out/runs``; return all results.

    Args:
        tasks: the runs; keys must be unique.
        out: the sweep folder (results in ``out/runs/<key>.json``).
        backend: where to run; :func:`make_backend` ``()`` (local processes, one per core,
            unless :func:`configure_backend` chose Ray) if None.
        show_progress: show progress on stderr (see :class:`_Progress`).
        desc: label of the progress.

    Raises:
        SweepInterrupted: Ctrl-C; the tasks finished so far keep their files.
        ConfigError: repeated keys, or a task function that is neither registered nor importable.
    """
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise ConfigError(f"task keys must be unique; repeated: {dup}")
    runs = Path(out) / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    for stale in runs.rglob(".*.tmp"):  # left by a writer killed mid-write
        stale.unlink(missing_ok=True)
    summary = SweepSummary(results={})
    todo: list[Job] = []
    for t in tasks:
        path = runs / f"{t.key}.json"
        partial = runs / ".partial" / f"{t.key}.state.json"
        try:
            summary.results[t.key] = read_result(path, t, out)
            summary.skipped.append(t.key)
            _remove_task_state(partial)
            continue
        except FileNotFoundError:
            pass
        except CorruptFileError as e:
            summary.redone[t.key] = str(e)
            print(f"sweep: redoing {t.key}: {e}", file=sys.stderr)
        stored = relative_args(t.args, out)
        todo.append(Job(t, str(path), _target(t.fn), _digest(t.fn, stored), stored, str(partial)))
    total = sum(t.units for t in tasks)
    done_units = sum(t.units for t in tasks if t.key in summary.results)
    try:
        with _Progress(
            total, done_units, len(tasks), len(summary.results), desc, show_progress
        ) as bar:
            for job, record in (backend or make_backend()).run(todo, bar.update):
                write_json_atomic(job.path, seal(record))
                if job.partial:
                    _remove_task_state(Path(job.partial))
                summary.results[job.task.key] = record["result"]
                summary.ran.append(job.task.key)
                bar.task_done(job.task.key)
    except KeyboardInterrupt:
        left = [k for k in keys if k not in summary.results]
        print(
            f"\n{desc}: interrupted; {len(tasks) - len(left)}/{len(tasks)} tasks finished (kept "
            f"in {runs}), {len(left)} not: {_short(left)}. Rerun the same command to run them "
            "(they continue from their last saved checkpoint, if any).",
            file=sys.stderr,
            flush=True,
        )
        raise SweepInterrupted(summary.ran + summary.skipped, left) from None
    summary.results = {k: summary.results[k] for k in keys}
    return summary


def _short(keys: Sequence[str], n: int = 6) -> str:
    return ", ".join(keys[:n]) + (f", ... ({len(keys) - n} more)" if len(keys) > n else "")
