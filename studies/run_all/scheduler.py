"""The scheduler of ``plantsim run-all``: which stage starts when, up to ``jobs`` at a time.

A :class:`Stage` is a name, its command, how to run it and whether it is already finished, the
stages it needs, whether it runs alone and whether it takes ``--workers``; :func:`run_all` starts
each as soon as the stages it needs are done (or skipped), one after another with ``jobs=1``,
and a :class:`StageRunner` runs it (:class:`InProcessRunner` here, the stage processes in
:mod:`studies.run_all.runners`).
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from plantsim.config import ConfigError

__all__ = [
    "InProcessRunner",
    "Stage",
    "StageOutcome",
    "StageRunner",
    "check_jobs",
    "run_all",
    "stage_argv",
    "usable_cores",
]

_HEARTBEAT = 600.0
"""Seconds between two "still running" lines when stages run side by side."""


def usable_cores() -> int:
    """The cores this process may run on (its CPU affinity; ``os.cpu_count()`` where the platform
    has no affinity), at least 1: the default of ``--jobs``."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # not Linux
        return os.cpu_count() or 1


def check_jobs(jobs: Any) -> int:
    """``jobs`` if it is a valid number of stages to run at once (a whole number >= 1).

    Raises:
        ConfigError: naming the value and what is allowed.
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ConfigError(
            f"jobs (stages run at once) must be a whole number >= 1, got {jobs!r}; the default is "
            f"the {usable_cores()} cores this process may use, 1 runs the stages one after another"
        )
    return jobs


@dataclass(frozen=True)
class Stage:
    """One step of :func:`run_all`.

    Attributes:
        name: the stage's name (one of :data:`studies.stages.STAGE_NAMES` for the stage table's).
        argv: its ``plantsim`` command line, for the printed line, for :class:`SubprocessRunner`
            and for rerunning by hand.
        run: runs the stage in this process (returns when its results are written; raises on
            failure); what :class:`InProcessRunner` calls.
        finished: ``None`` if the stage has to run, else why it need not (e.g. "results for
            this config exist"); never raises.
        needs: the stages whose outputs it reads, each listed before it; ``None``: every stage
            listed before it (so stages without ``needs`` run one after another).
        exclusive: it runs with no other stage beside it (``timing``: it measures wall times).
        takes_workers: its command takes ``--workers K`` (the process count of its sweep).
    """

    name: str
    argv: tuple[str, ...]
    run: Callable[[], Any]
    finished: Callable[[], str | None]
    needs: tuple[str, ...] | None = None
    exclusive: bool = False
    takes_workers: bool = False


@dataclass(frozen=True)
class StageOutcome:
    """What happened to one stage: ``status`` is ``"ran"``, ``"skipped"``, ``"failed"`` or
    ``"interrupted"``."""

    name: str
    status: str
    seconds: float
    detail: str = ""


def stage_argv(stage: Stage, workers: int | None) -> list[str]:
    """The ``plantsim`` arguments ``stage`` runs with: its own, and ``--workers K`` if it takes
    workers and ``workers`` is given."""
    argv = list(stage.argv)
    if workers is not None and stage.takes_workers:
        argv += ["--workers", str(workers)]
    return argv


class StageRunner(Protocol):
    """How :func:`run_all` runs one stage (in a thread of its own when ``jobs > 1``)."""

    def run(self, stage: Stage, workers: int | None) -> None:
        """Run ``stage`` to its end; raise on failure (``KeyboardInterrupt`` if it was
        interrupted). ``workers``: the sweep processes it may use (``None``: its own default)."""
        ...

    def log(self, stage: Stage) -> Path | None:
        """Where ``stage``'s output goes (``None``: this process's stdout and stderr)."""
        ...

    def stop(self) -> None:
        """End every stage still running (on Ctrl-C); returns when they have ended."""
        ...


class InProcessRunner:
    """Calls each stage's own :attr:`Stage.run` in this process (``--jobs 1``, and tests)."""

    def run(self, stage: Stage, workers: int | None) -> None:
        stage.run()

    def log(self, stage: Stage) -> Path | None:
        return None

    def stop(self) -> None:
        pass


def _needs(stages: Sequence[Stage]) -> dict[str, tuple[str, ...]]:
    """Each stage's needs (``None`` made explicit); each must be a stage listed before it."""
    needs: dict[str, tuple[str, ...]] = {}
    for stage in stages:
        if stage.name in needs:
            raise ConfigError(f"stage {stage.name!r} is listed twice")
        if stage.needs is None:
            needs[stage.name] = tuple(needs)
            continue
        bad = [n for n in stage.needs if n not in needs]
        if bad:
            raise ConfigError(
                f"stage {stage.name!r} needs {', '.join(map(repr, bad))}, which is not a stage "
                f"listed before it; stages before it: {', '.join(needs) or 'none'}"
            )
        needs[stage.name] = tuple(stage.needs)
    return needs


def run_all(
    stages: Sequence[Stage],
    *,
    force: bool = False,
    echo: Callable[[str], None] = print,
    jobs: int = 1,
    runner: StageRunner | None = None,
    cores: int | None = None,
) -> list[StageOutcome]:
    """Run ``stages``, a stage once every stage it needs is done, up to ``jobs`` at a time.

    A finished stage (``stage.finished()``) is skipped unless ``force``; a skipped stage counts
    as done for those that need it. ``runner`` runs each stage (default
    :class:`InProcessRunner`: ``stage.run()``, in a thread per stage when ``jobs > 1``).
    With ``jobs == 1`` the stages run in their order, one line each (``echo``) with status and
    wall time, as before; with more, a line also says when each starts. A stage that takes
    workers gets ``cores`` (default :func:`usable_cores`) divided by the stages running at once
    when it starts (with ``jobs == 1``: its own default).

    Stops at the first stage that fails: nothing more starts, the stages running finish (their
    lines are printed), then the first failure's exception propagates. On Ctrl-C the runner
    stops the stages running, and ``KeyboardInterrupt`` propagates. Rerunning resumes: finished
    stages are skipped, studies reuse their partial work.

    Returns:
        One outcome per stage, in the order of ``stages``.

    Raises:
        ConfigError: ``jobs`` is not a whole number >= 1, a stage name repeats, or a stage
            needs one not listed before it.
    """
    check_jobs(jobs)
    needs = _needs(stages)
    return _Scheduler(stages, needs, force, echo, jobs, runner or InProcessRunner(), cores).run()


@dataclass
class _Running:
    stage: Stage
    t0: float
    argv: list[str]


@dataclass
class _Scheduler:
    stages: Sequence[Stage]
    needs: dict[str, tuple[str, ...]]
    force: bool
    echo: Callable[[str], None]
    jobs: int
    runner: StageRunner
    cores: int | None
    outcomes: dict[str, StageOutcome] = field(default_factory=dict)
    checked: set[str] = field(default_factory=set)
    """Stages whose ``finished()`` has been asked (once each)."""

    def __post_init__(self) -> None:
        self.index = {s.name: i for i, s in enumerate(self.stages, 1)}
        self.width = max((len(s.name) for s in self.stages), default=0)
        self.parallel = self.jobs > 1
        self.n_cores = self.cores or usable_cores()

    # -- lines ----------------------------------------------------------------------------------
    def head(self, stage: Stage) -> str:
        return f"[{self.index[stage.name]}/{len(self.stages)}] {stage.name:<{self.width}}"

    def ended(
        self,
        stage: Stage,
        t0: float,
        error: BaseException | None,
        argv: Sequence[str] | None = None,
    ) -> StageOutcome:
        """Record and print how ``stage`` (started at ``t0`` with ``argv``) ended."""
        dt = time.perf_counter() - t0
        cmd = f"plantsim {' '.join(stage.argv if argv is None else argv)}"
        if error is None:
            out = StageOutcome(stage.name, "ran", dt)
            self.echo(f"{self.head(stage)}  done   {_seconds(dt)}  ({cmd})")
        elif isinstance(error, KeyboardInterrupt):
            out = StageOutcome(stage.name, "interrupted", dt)
            self.echo(f"{self.head(stage)}  interrupted {_seconds(dt)}  ({cmd})")
        else:
            out = StageOutcome(stage.name, "failed", dt, str(error))
            self.echo(f"{self.head(stage)}  FAILED {_seconds(dt)}  ({cmd}: {error})")
            for line in getattr(error, "tail", ()):
                self.echo(f"    | {line}")
        self.outcomes[stage.name] = out
        return out

    def skip(self, stage: Stage) -> bool:
        """Whether ``stage`` need not run (then recorded and printed as skipped)."""
        why = None if self.force else stage.finished()
        if why is None:
            return False
        self.outcomes[stage.name] = StageOutcome(stage.name, "skipped", 0.0, why)
        self.echo(f"{self.head(stage)}  skipped   0.0 s  ({why})")
        return True

    def result(self) -> list[StageOutcome]:
        return [self.outcomes[s.name] for s in self.stages if s.name in self.outcomes]

    # -- one after another ----------------------------------------------------------------------
    def run(self) -> list[StageOutcome]:
        return self.run_parallel() if self.parallel else self.run_serial()

    def run_serial(self) -> list[StageOutcome]:
        for stage in self.stages:
            if self.skip(stage):
                continue
            t0 = time.perf_counter()
            try:
                self.runner.run(stage, None)
            except BaseException as e:
                if isinstance(e, KeyboardInterrupt):
                    self.runner.stop()
                self.ended(stage, t0, e)
                raise
            self.ended(stage, t0, None)
        return self.result()

    # -- side by side ---------------------------------------------------------------------------
    def ready(self, waiting: list[Stage]) -> list[Stage]:
        done = {n for n, o in self.outcomes.items() if o.status in ("ran", "skipped")}
        return [s for s in waiting if all(n in done for n in self.needs[s.name])]

    def start(
        self, pool: ThreadPoolExecutor, waiting: list[Stage], running: dict[Future[None], _Running]
    ) -> None:
        """Start what is ready, as far as ``jobs`` and the exclusive stages allow."""
        while True:  # a stage is checked for results once, when it becomes ready
            ready = self.ready(waiting)
            fresh = [s for s in ready if s.name not in self.checked]
            self.checked.update(s.name for s in fresh)
            skipped = [s for s in fresh if self.skip(s)]
            for s in skipped:
                waiting.remove(s)
            if not skipped:
                break
        if any(r.stage.exclusive for r in running.values()):
            return
        chosen: list[Stage] = []
        for stage in ready:
            if len(running) + len(chosen) >= self.jobs:
                break
            if stage.exclusive:
                if not running and not chosen:
                    chosen.append(stage)
                    break
                continue
            chosen.append(stage)
        at_once = len(running) + len(chosen)
        share = max(1, self.n_cores // max(1, at_once))
        workers = None if share >= (os.cpu_count() or 1) else share
        for stage in chosen:
            waiting.remove(stage)
            log = self.runner.log(stage)
            argv = stage_argv(stage, workers)
            where = f"; output in {log}" if log is not None else ""
            self.echo(f"{self.head(stage)}  {'started':<16}  (plantsim {' '.join(argv)}{where})")
            fut = pool.submit(self.runner.run, stage, workers)
            running[fut] = _Running(stage, time.perf_counter(), argv)

    def run_parallel(self) -> list[StageOutcome]:
        waiting = list(self.stages)
        running: dict[Future[None], _Running] = {}
        failure: BaseException | None = None
        last_beat = time.monotonic()
        pool = ThreadPoolExecutor(max_workers=self.jobs, thread_name_prefix="run-all")
        try:
            while True:
                if failure is None:
                    self.start(pool, waiting, running)
                if not running:
                    break
                finished, _ = wait(running, timeout=1.0, return_when=FIRST_COMPLETED)
                for fut in sorted(finished, key=lambda f: self.index[running[f].stage.name]):
                    r = running.pop(fut)
                    error = fut.exception()
                    self.ended(r.stage, r.t0, error, r.argv)
                    if error is not None and failure is None:
                        failure = error
                        if running:
                            names = ", ".join(x.stage.name for x in running.values())
                            self.echo(
                                f"run-all: {r.stage.name} failed; no stage starts any more, "
                                f"waiting for the running ones to finish: {names}"
                            )
                if running and time.monotonic() - last_beat >= _HEARTBEAT:
                    last_beat = time.monotonic()
                    now = time.perf_counter()
                    self.echo(
                        "run-all: still running: "
                        + ", ".join(
                            f"{x.stage.name} ({_seconds(now - x.t0).strip()})"
                            for x in running.values()
                        )
                    )
        except KeyboardInterrupt:
            self.runner.stop()
            for fut, r in list(running.items()):
                try:
                    fut.result()
                except BaseException as e:
                    self.ended(r.stage, r.t0, e, r.argv)
                else:
                    self.ended(r.stage, r.t0, None, r.argv)
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        if failure is not None:
            raise failure
        return self.result()


def _seconds(s: float) -> str:
    return f"{s:7.1f} s" if s < 600 else f"{s / 60:5.1f} min"
