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

Each study module registers its own sub-command (its ``add_cli(subparsers)``); unknown arguments
are an error naming them. Sub-commands are registered **lazily**: the tables :data:`COMMANDS` and
:data:`STUDIES` hold each command's name, module and help line, and a module (with its torch,
SB3, CasADi imports) is imported only when its command is parsed. So ``plantsim --help`` and
``plantsim study --help`` import no study module, and ``plantsim study timing ...`` imports only
``studies.timing``. A new command is one row in a table plus ``add_cli`` in its module; the test
``tests/studies/test_cli.py`` checks every row's help line against what its ``add_cli``
registers.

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
from collections.abc import Sequence
from typing import Any

from plantsim import __version__
from plantsim.errors import PlantsimError

__all__ = ["COMMANDS", "STUDIES", "build_parser", "main"]

COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("sets", "studies.sets_study", "invariant sets: CIS / RCIS of a plant"),
    (
        "run-all",
        "studies.run_all",
        "every study of a preset in dependency order, then the report (resumable)",
    ),
    ("report", "studies.report", "one report of every study's results (tables, figures)"),
)
"""Top-level commands besides ``demo``: ``(name, module, help)``; ``module.add_cli(subparsers)``
registers ``name``. A row whose module does not exist (yet) is left out."""

STUDIES: tuple[tuple[str, str, str], ...] = (
    (
        "offline-training",
        "studies.offline_training",
        "train PPO with the CIS; training curves (Fig. 4) and failure rates (Table 2)",
    ),
    (
        "sampling-efficiency",
        "studies.sampling_efficiency",
        "failure rate with vs without the CIS at growing dataset sizes (Table 3)",
    ),
    (
        "online-stability",
        "studies.online_stability",
        "Safety Supervisor online: exits from R, retraining, Figs. 5-6",
    ),
    (
        "online-robust",
        "studies.online_robust",
        "worst-case vs nominal checks under disturbance: exits from R_r (Sec. 6.2)",
    ),
    ("timing", "studies.timing", "cost of each safety check and update (Sec. 6.3)"),
    (
        "objectives",
        "studies.objectives",
        "economic / zone objectives, Table 4, Fig. 9, economic MPC baseline",
    ),
)
"""Sub-commands of ``plantsim study``: ``(name, module, help)``."""


class _LazySubParsers(argparse._SubParsersAction):  # type: ignore[type-arg]
    """Sub-parsers whose commands are registered by importing their module only when chosen.

    :meth:`add_lazy` lists a command (name and help line, shown by ``--help``) with a placeholder
    parser; when the command is parsed the placeholder is replaced by what the module's
    ``add_cli(self)`` registers, and parsing goes on as usual.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._lazy: dict[str, str] = {}

    def add_lazy(self, name: str, module: str, help: str) -> None:
        """List ``name`` (with ``help``); ``module.add_cli(subparsers)`` registers it when used."""
        self.add_parser(name, help=help, add_help=False)
        self._lazy[name] = module

    def load(self, name: str) -> None:
        """Import the module of a lazy command and let it register the real parser."""
        module = self._lazy.pop(name, None)
        if module is None:
            return
        # drop the placeholder (parser and help line), keep the help line's position
        del self._name_parser_map[name]
        pos = next(i for i, a in enumerate(self._choices_actions) if a.dest == name)
        del self._choices_actions[pos]
        importlib.import_module(module).add_cli(self)
        if name not in self._name_parser_map:
            raise RuntimeError(f"{module}.add_cli did not register the command {name!r}")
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
    """The sub-parsers of ``plantsim study``: every study command also gets ``--wait`` and a
    ``config_of`` default (its module's ``config_from_args``, unless its parser set one), which
    :func:`main` uses to hold the study folder's lock while the command runs
    (:mod:`studies.lock`)."""

    def load(self, name: str) -> None:
        module = self._lazy.get(name)
        super().load(name)
        if module is None:  # not lazy, or loaded already
            return
        parser = self._name_parser_map[name]
        parser.add_argument(
            "--wait",
            action="store_true",
            help="if another run is using this study's results folder, wait for it to finish "
            "(default: stop with an error naming it)",
        )
        if parser.get_default("config_of") is None:
            config_of = getattr(importlib.import_module(module), "config_from_args", None)
            if config_of is None:
                raise RuntimeError(f"{module} has no config_from_args(args) for its lock")
            parser.set_defaults(config_of=config_of)


def _demo(args: argparse.Namespace) -> int:
    from plantsim.config import replace_checked
    from studies.common import config_from_file, plant_from_args
    from studies.demo import DemoConfig, main

    cfg = config_from_file(DemoConfig, args.config) if args.config else DemoConfig()
    plant = plant_from_args(args, cfg.plant)
    changes: dict[str, object] = {"plant": plant}
    if plant.name != cfg.plant.name:
        changes["initial_states"] = ()  # the other plant's defaults
        changes["lqr"] = None
    if args.out:
        changes["out_dir"] = args.out
    elif not plant.is_default and not args.config:
        changes["out_dir"] = str(plant.results_root() / "demo")
    if args.steps is not None:
        changes["steps"] = args.steps
    main(replace_checked(cfg, **changes))
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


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
    from studies.common import add_plant_args

    demo = sub.add_parser("demo", help="saturated LQR on a plant's FMU from a few initial states")
    demo.add_argument("--out", help="results folder (default results/demo)")
    demo.add_argument("--steps", type=_positive_int, help="sampling periods per run (default 50)")
    demo.add_argument("--config", help="rerun from the config.json a demo wrote")
    add_plant_args(demo)
    demo.set_defaults(func=_demo)

    for name, module, help in COMMANDS[:1]:  # sets, then study, then the rest
        sub.add_lazy(name, module, help)
    study = sub.add_parser("study", help="the paper's studies (tables, figures, results.json)")
    study.register("action", "study_parsers", _StudyParsers)
    studies = study.add_subparsers(
        dest="study", metavar="STUDY", required=True, action="study_parsers"
    )
    for name, module, help in STUDIES:
        studies.add_lazy(name, module, help)
    for name, module, help in COMMANDS[1:]:
        if _exists(module):
            sub.add_lazy(name, module, help)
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
