"""``plantsim run-all``: every study of one preset, independent ones side by side, then the report.

    plantsim run-all [--preset quick|default|paper] [--out DIR] [--sets-preset P] [--force]
                     [--jobs N]

``--out DIR`` is the results root every stage reads and writes below (default ``results``; the
alias ``--results`` names the same option).

The stages, their commands and the stages each one reads the outputs of are the table of
:mod:`studies.stages`: the sets, the offline studies, online-stability, the RCIS agent,
online-robust, timing, objectives, then the report; ``timing`` runs alone (see below).

**Side by side** (``--jobs N``; default: the cores this process may run on,
``len(os.sched_getaffinity(0))``). A stage starts as soon as every stage it needs has finished
(or was skipped), up to ``N`` at a time, each as its own ``plantsim`` process; among the stages
that are ready the table's order decides. ``timing`` runs alone — no stage beside it, none started
while it runs — because it measures the wall time of each check and a training next to it would
inflate them. The stages that train through a sweep (offline-training, sampling-efficiency, the
robust agent, objectives) get ``--workers K`` with ``K`` = the cores divided by the number of
stages running at once when the stage starts (at least 1), so ``N`` stages times their sweep
workers do not oversubscribe the machine; the other stages are one process each. ``--jobs 1``
runs the stages one after another in the table's order in this process, as before.

**Output.** With ``--jobs 1`` a stage's own output (progress bars, tables) comes to the terminal
and one line with its wall time follows it. With more jobs, two stages' progress bars would
overwrite each other, so each stage's whole output (stdout and stderr) goes to its log
``<out>/run-all/<preset>/<stage>.log`` (rewritten when the stage starts; follow one with
``tail -f``), and the terminal shows one line when a stage starts (naming its log), one when it
finishes (with its wall time), the last lines of the log of a stage that failed, and every ten
minutes which stages are still running. The last line names the report.

**Resume.** Resuming is the studies' own: each reuses finished runs, chunks and sets. On top of
that a stage whose ``results.json`` already records exactly the configuration the command would
run is not started at all (``skipped``; the sweep's process count ``workers`` is left out of that
comparison: it changes no result), so a rerun after an interruption goes straight to the
unfinished stages. ``--force`` starts every stage anyway (the studies then still reuse what they
can).

**Failure.** As with ``make -j``: once a stage fails no other stage starts; the stages already
running finish (their results are complete and kept, so the rerun skips them), then run-all ends
with exit status 1 and a line naming the failed stage. Ctrl-C reaches every stage process (they
share the terminal) and each stops as its study does on Ctrl-C; run-all waits a few seconds for
them, stops any still running (SIGINT, then SIGTERM, then SIGKILL) and ends with status 130. A
stage process ends itself when run-all dies (it watches its parent), and a study's sweep workers
end with their stage: no process outlives the run.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

from plantsim.config import ConfigError
from studies.common import PRESETS
from studies.stages import DEFAULT_RESULTS, STAGE_NEEDS, report_dir, stage_commands

__all__ = [
    "InProcessRunner",
    "Stage",
    "StageFailed",
    "StageOutcome",
    "StageRunner",
    "SubprocessRunner",
    "add_cli",
    "build_stages",
    "check_jobs",
    "rerun_command",
    "run_all",
    "stage_argv",
    "usable_cores",
]

_EXCLUSIVE = frozenset({"timing"})
"""Stages that run with no other stage beside them (they measure wall times)."""
_TAKES_WORKERS = frozenset(
    {"offline-training", "sampling-efficiency", "robust-agent", "objectives"}
)
"""Stages whose command takes ``--workers K`` (the process count of the study's sweep)."""
_HEARTBEAT = 600.0
"""Seconds between two "still running" lines when stages run side by side."""
_PARENT_ENV = "PLANTSIM_RUN_ALL_PARENT"
"""The run-all process id, given to each stage process so that it ends when run-all dies."""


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
        name: the stage's name (one of :data:`studies.stages.STAGE_NAMES` for the built-in stages).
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


class StageFailed(RuntimeError):
    """A stage's process ended with a non-zero status; ``tail`` holds the last lines of its log
    (empty when its output went to the terminal)."""

    def __init__(self, message: str, tail: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.tail = tuple(tail)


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


class SubprocessRunner:
    """Runs each stage as its own process: ``python -m studies.run_all ARGV`` runs
    ``plantsim ARGV`` (and ends itself if this process goes away).

    Args:
        log_dir: each stage's stdout and stderr go to ``log_dir/<stage>.log``; ``None``: to this
            process's terminal.
        tail: lines of a failed stage's log kept in its :class:`StageFailed`.
        grace: seconds :meth:`stop` gives the stages to end by themselves, after SIGINT and
            after SIGTERM (then SIGKILL).
    """

    def __init__(
        self,
        log_dir: str | Path | None = None,
        *,
        tail: int = 12,
        grace: tuple[float, float, float] = (3.0, 5.0, 5.0),
    ) -> None:
        self.log_dir = None if log_dir is None else Path(log_dir)
        self.tail = tail
        self.grace = grace
        self._procs: dict[str, subprocess.Popen[bytes]] = {}
        self._lock = threading.Lock()
        self._stopping = False

    def command(self, args: Sequence[str]) -> list[str]:
        """The process started for the ``plantsim`` arguments ``args``."""
        return [sys.executable, "-m", "studies.run_all", *args]

    def log(self, stage: Stage) -> Path | None:
        return None if self.log_dir is None else self.log_dir / f"{stage.name}.log"

    def run(self, stage: Stage, workers: int | None) -> None:
        args = stage_argv(stage, workers)
        log = self.log(stage)
        env = {**os.environ, _PARENT_ENV: str(os.getpid())}
        out: IO[bytes] | None = None
        with self._lock:
            if self._stopping:
                raise KeyboardInterrupt
            if log is not None:
                log.parent.mkdir(parents=True, exist_ok=True)
                out = open(log, "wb")  # closed below, after the process
                out.write(f"$ plantsim {' '.join(args)}\n".encode())
                out.flush()
                env["PYTHONUNBUFFERED"] = "1"  # the log follows the stage (tail -f)
            try:
                proc = subprocess.Popen(
                    self.command(args),
                    stdin=subprocess.DEVNULL if out is not None else None,
                    stdout=out,
                    stderr=subprocess.STDOUT if out is not None else None,
                    env=env,
                )
            except BaseException:
                if out is not None:
                    out.close()
                raise
            self._procs[stage.name] = proc
        try:
            code = proc.wait()
        finally:
            with self._lock:
                self._procs.pop(stage.name, None)
            if out is not None:
                out.close()
        if code in (130, -signal.SIGINT) or (self._stopping and code != 0):
            raise KeyboardInterrupt
        if code != 0:
            how = f"exited with status {code}"
            if code < 0:
                try:
                    how = f"was killed by {signal.Signals(-code).name}"
                except ValueError:
                    how = f"was killed by signal {-code}"
            tail = _tail(log, self.tail) if log is not None else []
            last = next((line for line in reversed(tail) if line.strip()), "")
            msg = f"`plantsim {' '.join(args)}` {how}"
            msg += f": {last.strip()}" if last else ""
            msg += f" (its output: {log})" if log is not None else ""
            raise StageFailed(msg, tail)

    def stop(self) -> None:
        """End every stage process still running: wait ``grace[0]`` s for each to end by itself
        (Ctrl-C reached it too), then SIGINT, ``grace[1]`` s, SIGTERM, ``grace[2]`` s, SIGKILL."""
        grace = self.grace
        with self._lock:
            self._stopping = True
            procs = list(self._procs.values())
        for step, wait_s in zip((None, "int", "term", "kill"), [*grace, 5.0], strict=True):
            alive = [p for p in procs if p.poll() is None]
            if not alive:
                return
            for p in alive:
                try:
                    if step == "int":
                        p.send_signal(signal.SIGINT)
                    elif step == "term":
                        p.terminate()
                    elif step == "kill":
                        p.kill()
                except (ProcessLookupError, ValueError):  # gone, or no SIGINT (Windows)
                    pass
            deadline = time.monotonic() + wait_s
            for p in alive:
                try:
                    p.wait(max(0.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    pass


def _tail(path: Path, n: int) -> list[str]:
    """The last ``n`` lines of ``path`` (a progress bar's redraws: its last state only)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - 64_000))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return []
    lines = [line.rsplit("\r", 1)[-1] for line in text.splitlines()]
    return [line for line in lines if line.strip()][-n:]


def _stage_main(argv: Sequence[str]) -> int:
    """A stage process (``python -m studies.run_all ARGV``): ``plantsim ARGV``."""
    parent = os.environ.get(_PARENT_ENV, "")
    if parent.isdigit():
        from plantsim.sweep import die_with_parent

        die_with_parent(int(parent))
    from studies import cli

    return cli.main(list(argv))


def _normalized(obj: Any) -> Any:
    return json.loads(json.dumps(obj))


def _comparable(config: Any) -> Any:
    """A config without ``workers`` (how many processes ran the sweep changes no result)."""
    if isinstance(config, dict):
        return {k: v for k, v in config.items() if k != "workers"}
    return config


def results_match(results_file: Path, config: Any) -> str | None:
    """``"results for this config exist"`` if ``results_file`` is a readable ``results.json``
    whose ``config`` equals ``config`` (a study config dataclass; ``workers`` aside), else
    ``None``."""
    from plantsim.config import to_dict
    from plantsim.io import check_sealed, read_json

    try:
        data = check_sealed(results_file, read_json(results_file))
    except (OSError, ValueError):  # missing, unreadable, corrupt or edited: run the stage
        return None
    if isinstance(data, dict) and _comparable(data.get("config")) == _comparable(
        _normalized(to_dict(config))
    ):
        return f"results for this config exist ({results_file})"
    return None


def _config_of(argv: Sequence[str]) -> tuple[Any, Path] | None:
    """The study config the command ``argv`` would run and its ``results.json`` (studies only)."""
    from studies import cli

    args = cli.build_parser().parse_args(list(argv))
    if args.command != "study":
        return None
    from studies.study import get_study

    study = get_study(args.study)
    cfg = study.config_from_args(args)
    return cfg, study.folder(cfg) / "results.json"


def _cli_stage(name: str, argv: list[str]) -> Stage:
    def run() -> None:
        from studies import cli

        code = cli.main(argv)
        if code == 130:  # the command caught Ctrl-C and said so
            raise KeyboardInterrupt
        if code != 0:
            raise RuntimeError(f"`plantsim {' '.join(argv)}` exited with status {code}")

    def finished() -> str | None:
        try:
            found = _config_of(argv)
        except (SystemExit, ValueError, FileNotFoundError):  # let the stage itself report it
            return None
        return None if found is None else results_match(found[1], found[0])

    return Stage(
        name,
        tuple(argv),
        run,
        finished,
        needs=STAGE_NEEDS.get(name),
        exclusive=name in _EXCLUSIVE,
        takes_workers=name in _TAKES_WORKERS,
    )


def build_stages(
    preset: str, results: str | Path = DEFAULT_RESULTS, *, sets_preset: str = "default"
) -> list[Stage]:
    """The stages of ``plantsim run-all`` for ``preset``, in the order ``--jobs 1`` runs them,
    each with what it needs (:data:`studies.stages.STAGE_NEEDS`).

    The sets and the report always run: the sets stage reuses the set files by hash in about a
    second, and the report is cheap and must reflect every stage before it.
    """
    return [
        _cli_stage(name, argv)
        for name, argv in stage_commands(preset, results, sets_preset=sets_preset).items()
    ]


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


# -- command line ---------------------------------------------------------------------------------
def _jobs_arg(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or value < 1:
        raise argparse.ArgumentTypeError(
            f"expected a whole number >= 1 (stages run at once), got {text!r}; the default is "
            f"the {usable_cores()} cores this process may use, 1 runs the stages one after another"
        )
    return value


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt  # SIGTERM: stop the stages as on Ctrl-C


def rerun_command(args: argparse.Namespace) -> str:
    """The ``plantsim run-all`` command that resumes the run ``args`` describes: the options given
    (``--preset``, and ``--out``, ``--sets-preset``, ``--jobs`` where they differ from their
    defaults), without ``--force``, so that the stages this run finished are skipped."""
    argv = ["plantsim", "run-all", "--preset", args.preset]
    if Path(args.out) != Path(DEFAULT_RESULTS):
        argv += ["--out", str(args.out)]
    if args.sets_preset != "default":
        argv += ["--sets-preset", args.sets_preset]
    if args.jobs is not None:
        argv += ["--jobs", str(args.jobs)]
    return shlex.join(argv)


def _cli(args: argparse.Namespace) -> int:
    jobs = check_jobs(args.jobs if args.jobs is not None else usable_cores())
    stages = build_stages(args.preset, args.out, sets_preset=args.sets_preset)
    rerun = rerun_command(args)
    runner: StageRunner = InProcessRunner()
    if jobs > 1:
        log_dir = Path(args.out) / "run-all" / args.preset
        runner = SubprocessRunner(log_dir)
        print(
            f"run-all: {len(stages)} stages, up to {jobs} at a time on {usable_cores()} cores; "
            f"each stage's output in {log_dir}/<stage>.log"
        )
    previous = signal.signal(signal.SIGTERM, _interrupt)
    t0 = time.perf_counter()
    try:
        run_all(stages, force=args.force, jobs=jobs, runner=runner)
    except KeyboardInterrupt:
        print(f"run-all: interrupted; rerun `{rerun}` to resume", file=sys.stderr)
        return 130
    except Exception as e:
        print(f"run-all: stopped ({e}); fix it and rerun `{rerun}` to resume", file=sys.stderr)
        return 1
    finally:
        signal.signal(signal.SIGTERM, previous)
    out = report_dir(args.out, args.preset)
    print(f"run-all: {len(stages)} stages in {_seconds(time.perf_counter() - t0).strip()}")
    print(f"report: {out / 'report.html'} (and report.md)")
    return 0


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``run-all`` on the top-level subparsers."""
    p = subparsers.add_parser(
        "run-all",
        help="every study of a preset in dependency order, then the report (resumable)",
    )
    p.add_argument("--preset", choices=PRESETS, default="quick", help="study size (default quick)")
    p.add_argument(
        "--out",
        "--results",
        dest="out",
        metavar="DIR",
        default=DEFAULT_RESULTS,
        help="results root every stage reads and writes below (default results)",
    )
    p.add_argument(
        "--sets-preset",
        choices=PRESETS,
        default="default",
        help="grid of the invariant sets (default: default, the sets every preset uses)",
    )
    p.add_argument("--force", action="store_true", help="start every stage, even finished ones")
    p.add_argument(
        "--jobs",
        type=_jobs_arg,
        metavar="N",
        help=f"stages run at once, each its own process with its output in a log (default: the "
        f"cores this process may use, here {usable_cores()}; 1: one after another, output here)",
    )
    p.set_defaults(func=_cli)
    return p


if __name__ == "__main__":  # a stage process of SubprocessRunner
    raise SystemExit(_stage_main(sys.argv[1:]))
