"""A parallel, resumable sweep of independent runs (training runs of a study).

A sweep is a list of :class:`Task`: a unique ``key``, an importable function ``"module:function"``
and JSON-ready ``args``. Each finished task leaves one result file ``<out>/runs/<key>.json``,
written atomically by the process that ran it, holding the task's digest (a hash of function and
arguments) next to the result. :func:`run_sweep`

* skips every task whose result file is complete and has the same digest — a rerun repeats no work;
* redoes a task whose file is truncated, corrupt, incomplete or from other arguments (and says so);
  it never reads such a file as a result;
* runs the rest on a :class:`Backend` — by default :class:`LocalBackend`, one process per core,
  torch limited to one thread each — with one tqdm bar across all runs, counting their ``units``.

A killed sweep therefore loses at most the runs in flight. The backend interface is one method,
``run(jobs, progress)``, so a cluster backend can replace the local one.

Task functions have the signature ``fn(args: dict, progress: Callable[[int], None]) -> dict``
(the result must be JSON-ready); they call ``progress(k)`` when ``k`` more units are done.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import multiprocessing as mp
import os
import queue
import re
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from tqdm import tqdm

from plantsim.config import ConfigError
from plantsim.io import CorruptFileError, read_json, write_json_atomic

__all__ = [
    "Backend",
    "LocalBackend",
    "SerialBackend",
    "SweepSummary",
    "Task",
    "run_sweep",
]

_KEY = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*$")
_FORMAT = 1


@dataclass(frozen=True)
class Task:
    """One independent run of a sweep."""

    key: str
    """Unique name, a relative path of ``[A-Za-z0-9._-]`` parts (e.g. ``"with-cis/run-03"``)."""
    fn: str
    """Importable ``"package.module:function"`` that performs the run."""
    args: dict[str, Any]
    """JSON-ready arguments of ``fn``."""
    units: int = 1
    """Amount of work, in the units ``fn`` reports progress in (e.g. episodes)."""

    def __post_init__(self) -> None:
        if not _KEY.match(self.key):
            raise ConfigError(f"task key {self.key!r} must be a relative path of [A-Za-z0-9._-]")
        if ":" not in self.fn:
            raise ConfigError(f"task fn {self.fn!r} must be 'module:function'")

    @property
    def digest(self) -> str:
        """SHA-256 of the function name and the canonical JSON of the arguments."""
        text = json.dumps({"fn": self.fn, "args": self.args}, sort_keys=True, allow_nan=False)
        return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Job:
    """A task bound to its result file (what a backend executes)."""

    task: Task
    path: str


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


def _resolve(fn: str) -> Callable[[dict[str, Any], Callable[[int], None]], dict[str, Any]]:
    mod, _, name = fn.partition(":")
    return getattr(importlib.import_module(mod), name)  # type: ignore[no-any-return]


def execute(job: Job, progress: Callable[[int], None]) -> dict[str, Any]:
    """Run one job and write its result file atomically; returns the result."""
    t0 = time.perf_counter()
    result = _resolve(job.task.fn)(job.task.args, progress)
    write_json_atomic(
        job.path,
        {
            "format": _FORMAT,
            "key": job.task.key,
            "digest": job.task.digest,
            "fn": job.task.fn,
            "args": job.task.args,
            "seconds": time.perf_counter() - t0,
            "result": result,
        },
    )
    return result


def read_result(path: Path, task: Task) -> Any:
    """The result stored for ``task`` at ``path``.

    Raises:
        FileNotFoundError: no file.
        CorruptFileError: the file is truncated, corrupt, incomplete or belongs to other arguments.
    """
    data = read_json(path)
    if not isinstance(data, dict) or "result" not in data or data.get("format") != _FORMAT:
        raise CorruptFileError(f"{path} is not a complete result file")
    if data.get("key") != task.key or data.get("digest") != task.digest:
        raise CorruptFileError(f"{path} was made by a different task (key or arguments changed)")
    stored = Task(task.key, str(data.get("fn")), data.get("args") or {}, task.units)
    if stored.digest != task.digest:
        raise CorruptFileError(f"{path} was edited: its arguments do not match its digest")
    return data["result"]


class Backend(Protocol):
    """Where jobs run. ``run`` yields ``(job, result)`` as jobs finish (any order)."""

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


def _init_worker() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # a task without torch is fine
        pass


def _execute_in_worker(job: Job, q: Any) -> dict[str, Any]:
    return execute(job, lambda k: q.put(k))


class LocalBackend:
    """Runs jobs in parallel local processes (``spawn``), torch limited to one thread each.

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
        with ctx.Manager() as manager:
            q = manager.Queue()
            with ProcessPoolExecutor(
                max_workers=min(self.workers, len(jobs)), mp_context=ctx, initializer=_init_worker
            ) as pool:
                pending = {pool.submit(_execute_in_worker, job, q): job for job in jobs}
                try:
                    while pending:
                        done, _ = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
                        _drain(q, progress)
                        for fut in done:
                            job = pending.pop(fut)
                            yield job, fut.result()  # a failed run raises here, with its error
                    _drain(q, progress)
                except BaseException:
                    # runs in flight finish and keep their results; queued ones do not start
                    pool.shutdown(wait=True, cancel_futures=True)
                    raise


def _drain(q: Any, progress: Callable[[int], None]) -> None:
    while True:
        try:
            progress(q.get_nowait())
        except queue.Empty:
            return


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
        backend: where to run; :class:`LocalBackend` (one process per core) if None.
        show_progress: draw a tqdm bar (on stderr) over the units of all tasks.
        desc: label of the bar.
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
        try:
            summary.results[t.key] = read_result(path, t)
            summary.skipped.append(t.key)
            continue
        except FileNotFoundError:
            pass
        except CorruptFileError as e:
            summary.redone[t.key] = str(e)
            print(f"sweep: redoing {t.key}: {e}", file=sys.stderr)
        todo.append(Job(t, str(path)))
    total = sum(t.units for t in tasks)
    done_units = sum(t.units for t in tasks if t.key in summary.results)
    with tqdm(
        total=total,
        initial=done_units,
        desc=desc,
        unit="ep",
        disable=not show_progress,
        dynamic_ncols=True,
        file=sys.stderr,
    ) as bar:
        for job, result in (backend or LocalBackend()).run(todo, bar.update):
            summary.results[job.task.key] = result
            summary.ran.append(job.task.key)
            bar.set_postfix_str(f"{len(summary.results)}/{len(tasks)} runs", refresh=False)
    summary.results = {k: summary.results[k] for k in keys}
    return summary
