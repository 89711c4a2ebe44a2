"""The sweep driver, :func:`run_sweep` (sealed results skipped, the rest run and written), and its
progress.

Results are read and written as :mod:`plantsim.sweep.results` says, run on a backend of
:mod:`plantsim.sweep.backends`; progress goes to stderr (a tqdm bar on a terminal, lines in a
log); Ctrl-C ends with one line and :class:`SweepInterrupted`.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from plantsim.config import ConfigError
from plantsim.io import CorruptFileError, seal, write_json_atomic
from plantsim.sweep.backends import Backend, make_backend
from plantsim.sweep.results import read_result
from plantsim.sweep.state import _remove_task_state
from plantsim.sweep.tasks import Job, Task, _digest, _target, relative_args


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
