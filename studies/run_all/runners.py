"""How ``plantsim run-all`` runs a stage as its own process: :class:`SubprocessRunner` (each
stage's output to its log or to the terminal, a failure named with its log's last lines, every
stage ended on Ctrl-C) and the stage process itself (``python -m studies.run_all ARGV``, which
ends when run-all dies).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO

from studies.run_all.scheduler import Stage, stage_argv

__all__ = ["StageFailed", "SubprocessRunner", "stage_main"]

_PARENT_ENV = "PLANTSIM_RUN_ALL_PARENT"
"""The run-all process id, given to each stage process so that it ends when run-all dies."""


class StageFailed(RuntimeError):
    """A stage's process ended with a non-zero status; ``tail`` holds the last lines of its log
    (empty when its output went to the terminal)."""

    def __init__(self, message: str, tail: Sequence[str] = ()) -> None:
        super().__init__(message)
        self.tail = tuple(tail)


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


def stage_main(argv: Sequence[str]) -> int:
    """A stage process (``python -m studies.run_all ARGV``): ``plantsim ARGV``."""
    parent = os.environ.get(_PARENT_ENV, "")
    if parent.isdigit():
        from plantsim.sweep import die_with_parent

        die_with_parent(int(parent))
    from studies import cli

    return cli.main(list(argv))
