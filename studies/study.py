"""The study registry: one :class:`Study` subclass per study, and the command line derived from
its config.

A study is one module and its presets. The module defines the config dataclass, ``main(config)
-> Path`` and a subclass of :class:`Study` that names them::

    class Timing(Study):
        name = "timing"
        help = "cost of each safety check and update (Sec. 6.3)"
        config = TimingConfig
        presets = "timing"   # <module's folder>/presets/timing/{quick,default,paper}.json

        def run(self, config: TimingConfig) -> Path:
            return main(config)

That is all: ``plantsim study timing`` exists, with ``--preset``, ``--config FILE``, the plant
options (``--plant``, ``--fmu``, ``--param``, ``--binding``; when the config has a ``plant``
setting), ``--wait`` and one flag per setting of ``TimingConfig`` (:mod:`studies.flags`: the
field's docstring is its help).

**Where studies are found.** The built-in ones: every module of the ``studies`` package whose
source defines a ``Study`` subclass (read with :mod:`ast`, so listing the studies imports none
of them: ``name`` and ``help`` must be string literals in the class body, or names of
module-level string constants). Others: the
``plantsim.studies`` entry-point group of an installed package (``name = "module:Class"``) and
:func:`register_study` (from Python, before :func:`studies.cli.main`). A study module is
imported only when its command runs; keep its top-level imports light (heavy libraries inside
``run``), so that ``--help`` and config errors answer at once.

**Its stages of** ``plantsim run-all`` **and its part of the report.** A study is also one stage
of ``plantsim run-all`` (:meth:`Study.stages`): by default ``plantsim study <name> --preset P``
(with ``--out R`` and, if :attr:`Study.set_file` names one, ``--set-file R/sets/<set>.json``
when the results root ``R`` is not ``results``), after the stages of :attr:`Study.needs`,
alone when :attr:`Study.exclusive`, with ``--workers K`` when it runs a sweep; a study that
needs another stage first (online-robust: its RCIS agent) returns it from ``stages`` too.
:attr:`Study.title` heads its results in the report and :attr:`Study.report` names its
section there (``"module:NAME"``, a :class:`studies.report.sections.Section`; without one the
report shows its results file and config). These are plain class attributes, read by importing
the study's module (light, as above).
"""

from __future__ import annotations

import argparse
import ast
import functools
import importlib
import importlib.metadata
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from plantsim.config import from_dict, to_dict
from plantsim.errors import ConfigError

__all__ = [
    "ENTRY_POINT_GROUP",
    "RunStage",
    "Study",
    "StudyEntry",
    "get_study",
    "register_study",
    "study_entries",
]

ENTRY_POINT_GROUP = "plantsim.studies"
"""The entry-point group an installed package lists its studies in (``name = "module:Class"``)."""


@dataclass(frozen=True)
class RunStage:
    """One stage of ``plantsim run-all``: its ``plantsim`` command and how it is scheduled.

    Attributes:
        name: the stage's name (its log, its line, what other stages name in ``needs``).
        argv: its ``plantsim`` arguments (without the leading ``plantsim``).
        needs: the stages whose outputs it reads (each one listed before it).
        exclusive: it runs with no other stage beside it (it measures wall times).
        takes_workers: its command takes ``--workers K`` (the process count of its sweep).
        folder: where its results file lands (``None``: a stage that is not a study's).
        study: the study whose command it runs (the ``study`` field of its results).
        title: the heading of its results in the report.
    """

    name: str
    argv: tuple[str, ...]
    needs: tuple[str, ...] = ("sets",)
    exclusive: bool = False
    takes_workers: bool = False
    folder: Path | None = None
    study: str | None = None
    title: str = ""


class Study:
    """A study: its command name, help line, config dataclass, presets and ``run``.

    Subclasses set the class attributes and implement :meth:`run`; the rest (the command line,
    the config a command runs) is derived here.
    """

    name: ClassVar[str]
    """The command: ``plantsim study <name>``; also ``<out>/<name>/<preset>``, its results."""
    help: ClassVar[str]
    """One line for ``plantsim study --help``."""
    config: ClassVar[type]
    """The config dataclass (frozen, a docstring per field)."""
    presets: ClassVar[str | Mapping[str, Mapping[str, Any]]]
    """The presets: a folder name (``presets/<presets>/<preset>.json`` beside the module) or
    the presets themselves (``{"quick": {...}, "default": {...}, "paper": {...}}``)."""
    default_preset: ClassVar[str] = "quick"
    """The preset a command runs without ``--preset``."""
    sweep: ClassVar[bool] = False
    """Whether the study runs a sweep (then it takes ``--backend`` and ``--ray-address``)."""
    order: ClassVar[int] = 100
    """Where ``plantsim study --help`` lists it (the paper's studies 1-6, then by name)."""
    flag_help: ClassVar[Mapping[str, str]] = {}
    """Text appended to a top-level setting's help (e.g. which default a plant moves)."""
    title: ClassVar[str | None] = None
    """The heading of its results in the report (default: :attr:`name`)."""
    needs: ClassVar[tuple[str, ...]] = ("sets",)
    """The ``plantsim run-all`` stages its stage reads the outputs of (``sets``: the invariant
    sets, always the first stage)."""
    exclusive: ClassVar[bool] = False
    """Whether ``plantsim run-all`` runs its stage with no other stage beside it (a study that
    measures wall times)."""
    set_file: ClassVar[str | None] = None
    """The set file its config's ``set_file`` reads (``"cis"`` or ``"rcis"``): ``plantsim
    run-all`` passes ``--set-file <root>/sets/<set_file>.json`` when the results root moves."""
    report: ClassVar[str | None] = None
    """Its section of ``plantsim report``: ``"module:NAME"`` of a
    :class:`studies.report.sections.Section` (``None``: the generic section, its results file
    and config)."""

    def run(self, config: Any) -> Path:
        """Run the study on ``config``; returns its results folder."""
        raise NotImplementedError(f"{type(self).__name__}.run")

    # -- derived -----------------------------------------------------------------------------
    @classmethod
    def folder(cls, config: Any) -> Path:
        """Where a run of ``config`` writes: ``<config.out>/<name>/<config.preset>``."""
        return Path(config.out) / cls.name / config.preset

    @classmethod
    def stages(cls, preset: str, root: Path, *, moved: bool) -> tuple[RunStage, ...]:
        """Its stages of ``plantsim run-all --preset <preset>`` under the results root ``root``
        (``moved``: ``root`` is not the default ``results``, so the commands name it), in the
        order they run: by default the one stage :meth:`run_stage`. A study that needs a stage
        of its own first returns it before its own; one that is no stage returns none."""
        return (cls.run_stage(preset, root, moved=moved),)

    @classmethod
    def run_stage(cls, preset: str, root: Path, *, moved: bool) -> RunStage:
        """The stage ``plantsim study <name> --preset <preset>``, with ``--set-file`` (if
        :attr:`set_file`) and ``--out`` naming ``root`` when ``moved``; it needs :attr:`needs`,
        runs alone if :attr:`exclusive` and takes ``--workers`` if it runs a sweep."""
        argv = ["study", cls.name, "--preset", preset]
        if moved and cls.set_file is not None:
            argv += ["--set-file", str(root / "sets" / f"{cls.set_file}.json")]
        if moved:
            argv += ["--out", str(root)]
        return RunStage(
            cls.name,
            tuple(argv),
            needs=tuple(cls.needs),
            exclusive=cls.exclusive,
            takes_workers=cls.sweep,
            folder=root / cls.name / preset,
            study=cls.name,
            title=cls.title or cls.name,
        )

    @classmethod
    def preset_source(cls) -> Path | Mapping[str, Mapping[str, Any]]:
        """Where this study's presets are: their folder, or :attr:`presets` itself."""
        import sys

        if not isinstance(cls.presets, str):
            return cls.presets
        module = sys.modules[cls.__module__]
        return Path(module.__file__).resolve().parent / "presets" / cls.presets  # type: ignore

    @classmethod
    def add_cli(cls, subparsers: Any) -> argparse.ArgumentParser:
        """Register ``name`` on ``subparsers`` with the options derived from :attr:`config`."""
        from studies.common import PRESETS, add_backend_arguments, add_config_arg, add_plant_args
        from studies.flags import add_config_flags

        p = subparsers.add_parser(cls.name, help=cls.help, description=cls.help)
        p.add_argument(
            "--preset",
            choices=PRESETS,
            default=None,
            help=f"study size (default {cls.default_preset})",
        )
        add_config_arg(p)
        if cls.sweep:
            add_backend_arguments(p)
        if _has_plant(cls.config):
            add_plant_args(p)
        names = add_config_flags(
            p,
            cls.config,
            skip=("preset", "plant"),
            help_suffix=cls.flag_help,
            title="settings (default: the preset's)",
        )
        p.set_defaults(func=_Handler(cls), folder_of=_FolderOf(cls), flag_names=names)
        return p

    @classmethod
    def config_from_args(cls, args: argparse.Namespace) -> Any:
        """The config the command line names: its ``--preset`` (or ``--config FILE``) with the
        given settings and plant options applied, checked."""
        from studies.common import base_config, merged, plant_changes
        from studies.flags import overrides

        if getattr(args, "preset", None) is None:
            args.preset = None if getattr(args, "config", None) else cls.default_preset
        cfg = base_config(cls.config, cls.preset_source(), args)
        given = overrides(args, getattr(args, "flag_names", {}))
        if _has_plant(cls.config):
            given.update(plant_changes(args, cfg, given))
        return from_dict(cls.config, merged(to_dict(cfg), given)) if given else cfg


def _has_plant(config: type) -> bool:
    """Whether a config has the ``plant`` setting (then the command takes the plant options)."""
    import dataclasses

    return any(f.name == "plant" for f in dataclasses.fields(config))


@dataclass(frozen=True)
class _FolderOf:
    """The results folder of the command's config (which the command holds the lock of)."""

    study: type[Study]

    def __call__(self, args: argparse.Namespace) -> Path:
        return self.study.folder(self.study.config_from_args(args))


@dataclass(frozen=True)
class _Handler:
    """Run the study the command line names: its config, the sweep backend, ``run``."""

    study: type[Study]

    def __call__(self, args: argparse.Namespace) -> int:
        cfg = self.study.config_from_args(args)
        if self.study.sweep:
            from plantsim.sweep import configure_backend

            configure_backend(args.backend, args.ray_address)
        self.study().run(cfg)
        return 0


@dataclass(frozen=True)
class StudyEntry:
    """A study as listed before its module is imported."""

    name: str
    help: str
    target: str
    """``module:Class``."""
    order: int = 100
    """:attr:`Study.order`."""

    def load(self) -> type[Study]:
        """Import the module and return the :class:`Study` subclass."""
        module, _, attr = self.target.partition(":")
        cls = getattr(importlib.import_module(module), attr, None)
        if not (isinstance(cls, type) and issubclass(cls, Study)):
            raise ConfigError(f"study {self.name!r}: {self.target} is not a Study subclass")
        if cls.name != self.name:
            raise ConfigError(
                f"study {self.name!r}: {self.target} calls itself {cls.name!r}; the names "
                "must agree"
            )
        return cls


_REGISTERED: dict[str, StudyEntry] = {}


def register_study(cls: type[Study]) -> type[Study]:
    """Add a :class:`Study` subclass to the registry (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Study)):
        raise ConfigError(f"register_study needs a Study subclass, got {cls!r}")
    target = f"{cls.__module__}:{cls.__qualname__}"
    _REGISTERED[cls.name] = StudyEntry(cls.name, cls.help, target, cls.order)
    return cls


@functools.cache
def _builtin() -> tuple[StudyEntry, ...]:
    """The studies defined in the modules of the ``studies`` package, read with :mod:`ast`."""
    folder = Path(__file__).resolve().parent
    found: list[StudyEntry] = []
    for path in sorted(folder.glob("*.py")):
        text = path.read_text(encoding="utf-8")
        if "(Study):" not in text:
            continue
        tree = ast.parse(text)
        constants = {
            s.targets[0].id: s.value.value
            for s in tree.body
            if isinstance(s, ast.Assign)
            and len(s.targets) == 1
            and isinstance(s.targets[0], ast.Name)
            and isinstance(s.value, ast.Constant)
        }
        for node in tree.body:
            if not isinstance(node, ast.ClassDef):
                continue
            if not any(isinstance(b, ast.Name) and b.id == "Study" for b in node.bases):
                continue
            attrs = {
                s.targets[0].id: (
                    s.value.value if isinstance(s.value, ast.Constant) else constants[s.value.id]
                )
                for s in node.body
                if isinstance(s, ast.Assign)
                and len(s.targets) == 1
                and isinstance(s.targets[0], ast.Name)
                and (
                    isinstance(s.value, ast.Constant)
                    or (isinstance(s.value, ast.Name) and s.value.id in constants)
                )
            }
            if isinstance(attrs.get("name"), str) and isinstance(attrs.get("help"), str):
                target = f"studies.{path.stem}:{node.name}"
                order = attrs.get("order", Study.order)
                found.append(StudyEntry(attrs["name"], attrs["help"], target, int(order)))
    return tuple(found)


def _plugins() -> tuple[StudyEntry, ...]:
    """The studies of installed packages' ``plantsim.studies`` entry points."""
    out = []
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        cls = ep.load()
        if not (isinstance(cls, type) and issubclass(cls, Study)):
            raise ConfigError(f"entry point {ep.name} = {ep.value} is not a Study subclass")
        out.append(StudyEntry(ep.name, cls.help, ep.value, cls.order))
    return tuple(out)


def study_entries() -> dict[str, StudyEntry]:
    """Every study, by name, in :attr:`Study.order`: the built-in ones, the plugins' and the
    registered ones (a later one of the same name wins)."""
    entries: dict[str, StudyEntry] = {}
    for e in (*_builtin(), *_plugins(), *_REGISTERED.values()):
        entries[e.name] = e
    return dict(sorted(entries.items(), key=lambda kv: (kv[1].order, kv[0])))


def get_study(name: str) -> type[Study]:
    """The study ``name``, imported.

    Raises:
        ConfigError: no study has that name (the message lists them and how to add one).
    """
    entries = study_entries()
    if name not in entries:
        raise ConfigError(
            f"unknown study {name!r}; available: {', '.join(entries)} (a new study is a module "
            f"with a Study subclass, listed in the {ENTRY_POINT_GROUP!r} entry points or "
            "registered with studies.study.register_study)"
        )
    return entries[name].load()
