"""The task registry and what a sweep runs: :class:`Task`, :class:`Job`, their digest.

A task function is named by the *stable* string it was registered under with :func:`sweep_task`
(or, unregistered, ``"package.module:function"``); that name and the arguments, every path inside
the sweep folder written relative to it (:func:`relative_args`), make a task's digest. A
:class:`Job` binds a task to its result file and to ``target``, the ``"module:qualname"`` a worker
process imports to find the function (importing it registers the name in that process too).
"""

from __future__ import annotations

import contextvars
import hashlib
import importlib
import json
import os
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from plantsim.config import ConfigError

_KEY = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*(/[A-Za-z0-9][A-Za-z0-9._-]*)*$")
_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.:/-]*$")
_SWEEP = "$SWEEP"
"""Stands for the sweep folder in the arguments a digest is made of."""

TaskFn = Callable[[dict[str, Any], Callable[[int], None]], dict[str, Any]]
F = TypeVar("F", bound=Callable[..., Any])
_REGISTRY: dict[str, Callable[..., Any]] = {}


def sweep_task(name: str) -> Callable[[F], F]:
    """Register a task function under a stable ``name`` (what :attr:`Task.fn` names).

    The name, not the function's module, goes into result files and digests: the function may move
    to another module (keeping its decorator) and every stored run stays valid. Any name of
    ``[A-Za-z0-9_.:/-]`` works; the studies name their functions ``"module:function"``.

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
