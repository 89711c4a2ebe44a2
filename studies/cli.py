"""The ``plantsim`` command line.

    plantsim demo [--out DIR] [--steps N]
    plantsim sets compute [--robust] [--preset quick|default|paper] [--out DIR]
    plantsim study offline-training [--preset quick|default|paper] [...]
    plantsim study sampling-efficiency [--preset quick|default|paper] [...]
    plantsim study online-stability [--preset quick|default|paper] [--agent PATH] [...]
    plantsim study online-robust [--preset quick|default|paper] [--agent PATH] [...]
    plantsim study timing [--preset quick|default|paper]
    plantsim study objectives [--preset quick|default|paper] [--no-mpc]
    plantsim run-all [--preset quick|default|paper] [...]
    plantsim report [...]
    plantsim --help

The studies come from the study registry (:mod:`studies.study`): each ``plantsim study <name>``
is a :class:`~studies.study.Study` subclass, and its options are derived from its config
dataclass (:mod:`studies.flags`). The other commands (``sets``, ``run-all``, ``report``) are the
rows of :data:`COMMANDS`, each registered by its module's ``add_cli(subparsers)``. Unknown
arguments are an error naming them. Sub-commands are registered **lazily**: a module is imported
only when its command is parsed, so ``plantsim --help`` and ``plantsim study --help`` import no
study module, and ``plantsim study timing ...`` imports only ``studies.timing`` (whose heavy
libraries are imported when it runs).

A study command holds its results folder's lock while it runs (:mod:`studies.lock`): a second
run on the same folder ends at once with one line naming the process that holds it (exit status
2), or waits for it with ``--wait``.

Errors the toolkit raises on purpose (:class:`~plantsim.errors.PlantsimError`: bad settings,
missing or corrupt files, a failed FMU, ...) and missing files end the command with one line
``plantsim <command>: error: <message>`` on stderr and exit status 2. Another ``ValueError`` or
``RuntimeError`` (a library's message) gets the same one line with its type name; anything else is
a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from plantsim import __version__
from plantsim.errors import PlantsimError
from studies.study import StudyEntry, study_entries

__all__ = ["COMMANDS", "build_parser", "main"]

COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("demo", "studies.demo", "saturated LQR on a plant's FMU from a few initial states"),
    ("sets", "studies.sets_study", "invariant sets: CIS / RCIS of a plant"),
    (
        "run-all",
        "studies.run_all",
        "every study of a preset in dependency order, then the report (resumable)",
    ),
    ("report", "studies.report", "one report of every study's results (tables, figures)"),
)
"""The top-level commands besides ``study``: ``(name, module, help)``;
``module.add_cli(subparsers)`` registers ``name``. A row whose module does not exist is left
out."""


class _LazySubParsers(argparse._SubParsersAction):  # type: ignore[type-arg]
    """Sub-parsers whose commands are registered by importing their module only when chosen.

    :meth:`add_lazy` lists a command (name and help line, shown by ``--help``) with a placeholder
    parser; when the command is parsed the placeholder is replaced by what the module's
    ``add_cli(self)`` registers, and parsing goes on as usual.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._lazy: dict[str, Callable[[Any], Any]] = {}

    def add_lazy(self, name: str, register: Callable[[Any], Any], help: str) -> None:
        """List ``name`` (with ``help``); ``register(subparsers)`` registers it when used."""
        self.add_parser(name, help=help, add_help=False)
        self._lazy[name] = register

    def load(self, name: str) -> None:
        """Import the module of a lazy command and let it register the real parser."""
        register = self._lazy.pop(name, None)
        if register is None:
            return
        # drop the placeholder (parser and help line), keep the help line's position
        del self._name_parser_map[name]
        pos = next(i for i, a in enumerate(self._choices_actions) if a.dest == name)
        del self._choices_actions[pos]
        register(self)
        if name not in self._name_parser_map:
            raise RuntimeError(f"{register} did not register the command {name!r}")
        new = next(i for i, a in enumerate(self._choices_actions) if a.dest == name)
        self._choices_actions.insert(pos, self._choices_actions.pop(new))

    def load_all(self) -> None:
        """Register every lazy command now (imports every module)."""
        for name in list(self._lazy):
            self.load(name)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        if values and values[0] in self._lazy:
            self.load(values[0])
        super().__call__(parser, namespace, values, option_string)


class _StudyParsers(_LazySubParsers):
    """The sub-parsers of ``plantsim study``: every study command also gets ``--wait``; its
    ``folder_of`` (:meth:`studies.study.Study.folder` of its config) lets :func:`main` hold the
    study folder's lock while the command runs (:mod:`studies.lock`)."""

    def load(self, name: str) -> None:
        lazy = name in self._lazy
        super().load(name)
        if not lazy:
            return
        self._name_parser_map[name].add_argument(
            "--wait",
            action="store_true",
            help="if another run is using this study's results folder, wait for it to finish "
            "(default: stop with an error naming it)",
        )


@dataclass(frozen=True)
class _Module:
    """Register a command by importing ``module`` and calling its ``add_cli(subparsers)``."""

    module: str

    def __call__(self, subparsers: Any) -> Any:
        return importlib.import_module(self.module).add_cli(subparsers)


@dataclass(frozen=True)
class _Study:
    """Register a study's command: import it from the registry, ``Study.add_cli(subparsers)``."""

    entry: StudyEntry

    def __call__(self, subparsers: Any) -> Any:
        return self.entry.load().add_cli(subparsers)


def _exists(module: str) -> bool:
    """Whether ``module`` can be imported (found on the path; nothing is imported)."""
    return importlib.util.find_spec(module) is not None


def build_parser(*, lazy: bool = True) -> argparse.ArgumentParser:
    """The argument parser with every sub-command.

    Args:
        lazy: register the study commands when they are parsed (the default, so ``--help`` is
            fast); False imports every study module now and registers them all.
    """
    parser = argparse.ArgumentParser(
        prog="plantsim",
        description="Safe RL for process control: CSTR FMU, invariant sets, CIS-enhanced PPO.",
    )
    parser.register("action", "lazy_parsers", _LazySubParsers)
    parser.add_argument("--version", action="version", version=f"plantsim {__version__}")
    sub = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, action="lazy_parsers"
    )
    for name, module, help in COMMANDS[:2]:  # demo, sets, then study, then the rest
        sub.add_lazy(name, _Module(module), help)
    study = sub.add_parser("study", help="the paper's studies (tables, figures, results.json)")
    study.register("action", "study_parsers", _StudyParsers)
    studies = study.add_subparsers(
        dest="study", metavar="STUDY", required=True, action="study_parsers"
    )
    for entry in study_entries().values():
        studies.add_lazy(entry.name, _Study(entry), entry.help)
    for name, module, help in COMMANDS[2:]:
        if _exists(module):
            sub.add_lazy(name, _Module(module), help)
    if not lazy:
        sub.load_all()
        studies.load_all()
    return parser


def _command(args: argparse.Namespace) -> str:
    """``sets``, ``study timing``, ...: the command as typed, for error messages."""
    parts = [str(getattr(args, "command", "") or "")]
    if getattr(args, "study", None):
        parts.append(str(args.study))
    return " ".join(p for p in parts if p)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``plantsim`` console command.

    Returns the exit status: 0 on success, 2 for a toolkit error (one line on stderr), 130 when
    interrupted.
    """
    from studies.lock import command_lock

    parser = build_parser()
    args = parser.parse_args(argv)
    where = f"plantsim {_command(args)}"
    try:
        with command_lock(args, argv):  # a study holds its results folder while it runs
            return int(args.func(args))
    except PlantsimError as e:
        print(f"{where}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:  # a missing or unreadable file: the message names it
        print(f"{where}: error: {e}", file=sys.stderr)
        return 2
    except (ValueError, RuntimeError) as e:  # raised by a library with a message for the user
        print(f"{where}: error ({type(e).__name__}): {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{where}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
