"""One study per output folder at a time: an exclusive lock on ``<study folder>/.lock``.

:func:`folder_lock` takes ``fcntl.flock`` on the folder's ``.lock`` file and writes who holds it
(pid, command line, start time) into it as JSON. A second process asking for the same folder
gets :class:`FolderLockedError` naming the holder (the ``plantsim`` command prints it as one line
and exits with status 2), or, with ``wait=True`` (``--wait``), says whom it waits for and blocks
until the holder is done. The kernel releases a flock when its process ends however it ends, so
a lock left by a killed study is simply taken over (and the dead holder named once).

``plantsim study ...`` takes the lock of the study's results folder around the whole command
(:func:`command_lock`, called by :func:`studies.cli.main`); a study run from Python can take it
with ``with folder_lock(cfg.folder): main(cfg)``. Within one process the lock is reentrant.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import os
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager, contextmanager, nullcontext
from pathlib import Path
from typing import Any

from plantsim.errors import FolderLockedError

__all__ = ["LOCK_NAME", "FolderLockedError", "command_lock", "folder_lock", "lock_holder"]

LOCK_NAME = ".lock"
"""The lock file's name inside a study folder."""

_HELD: dict[Path, list[int]] = {}
"""Folders this process holds: ``[fd, depth]`` (the lock is reentrant within a process)."""


def lock_holder(path: str | os.PathLike[str]) -> dict[str, Any] | None:
    """What the lock file ``path`` says of its holder (``pid``, ``command``, ``started``), or
    None if it says nothing readable (free, or just being taken)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8") or "null")
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _describe(holder: dict[str, Any] | None) -> str:
    if holder is None:
        return "another process"
    command = holder.get("command")
    text = " ".join(command) if isinstance(command, list) else str(command)
    return f"pid {holder.get('pid')} (`{text}`, started {holder.get('started')})"


def _alive(pid: Any) -> bool:
    if isinstance(pid, bool) or not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, another user's
        return True
    return True


@contextmanager
def folder_lock(
    folder: str | os.PathLike[str],
    *,
    wait: bool = False,
    command: Sequence[str] | None = None,
) -> Iterator[Path]:
    """Hold the exclusive lock of ``folder`` (created if missing) for the ``with`` block.

    Args:
        folder: the study folder; the lock is ``folder/.lock``.
        wait: if another process holds it, wait until it is released (saying so once on stderr)
            instead of failing.
        command: the command line recorded as the holder's (default ``sys.argv``).

    Yields:
        The lock file.

    Raises:
        FolderLockedError: another process holds the lock and ``wait`` is False; the message
            names its pid, command line and start time.
    """
    root = Path(folder).resolve()
    path = root / LOCK_NAME
    held = _HELD.get(root)
    if held is not None:  # this process holds it already
        held[1] += 1
        try:
            yield path
        finally:
            held[1] -= 1
        return
    root.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            who = _describe(lock_holder(path))
            if not wait:
                raise FolderLockedError(
                    f"{root} is in use by {who}: one study per output folder at a time; wait "
                    "for it to finish, rerun with --wait to queue behind it, or choose another "
                    "--out"
                ) from None
            print(f"waiting for {who} to release {root} ...", file=sys.stderr, flush=True)
            fcntl.flock(fd, fcntl.LOCK_EX)
        left = lock_holder(path)  # a holder that ended normally cleared the file
        if left is not None and left.get("pid") != os.getpid() and not _alive(left.get("pid")):
            print(
                f"taking over the lock of {root} from {_describe(left)}, no longer running",
                file=sys.stderr,
            )
        me = {
            "pid": os.getpid(),
            "command": list(sys.argv if command is None else command),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, (json.dumps(me) + "\n").encode(), 0)
        _HELD[root] = [fd, 1]
        try:
            yield path
        finally:
            del _HELD[root]
            os.ftruncate(fd, 0)  # released: the file names no holder
    finally:
        os.close(fd)  # closing releases the flock


def command_lock(
    args: argparse.Namespace, argv: Sequence[str] | None = None
) -> AbstractContextManager[Any]:
    """The lock a ``plantsim`` command takes: its study folder's (:func:`folder_lock`, waiting
    with ``--wait``) if the command is a study — its parser's ``folder_of(args)`` gives the
    folder it writes — and nothing otherwise.

    Args:
        args: the parsed command line.
        argv: the command line recorded as the holder's (without ``plantsim``).
    """
    folder_of = getattr(args, "folder_of", None)
    if folder_of is None:
        return nullcontext()
    command = ["plantsim", *(sys.argv[1:] if argv is None else argv)]
    folder = Path(folder_of(args))
    return folder_lock(folder, wait=bool(getattr(args, "wait", False)), command=command)
