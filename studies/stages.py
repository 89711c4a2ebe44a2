"""The stages of a full run of the studies: each stage's ``plantsim`` command, the stages whose
outputs it reads, and where their results land under one results root.

The table is derived from the study registry (:func:`studies.study.study_entries`, in its
order): between the two fixed stages — ``sets`` first, ``report`` last — come the stages each
study declares (:meth:`studies.study.Study.stages`). For the paper's studies:

=====================  ========================================  =============================
stage                  command                                   needs
=====================  ========================================  =============================
sets                   ``plantsim sets compute --robust`` (the   --
                       ``default`` grid, as ``make demo``)
offline-training       ``plantsim study offline-training         sets (``cis.json``)
                       --preset P``
sampling-efficiency    ``plantsim study sampling-efficiency      sets (``cis.json``)
                       --preset P``
online-stability       ``plantsim study online-stability         sets, offline-training (its
                       --preset P``                              run 1 is the agent)
robust-agent           ``plantsim study offline-training         sets (``rcis.json``)
                       --preset P --runs 1 --set-file
                       results/sets/rcis.json --out
                       results/robust``
online-robust          ``plantsim study online-robust            sets (both), robust-agent (its
                       --preset P``                              run 1; the agent without RCIS
                                                                 it trains itself)
timing                 ``plantsim study timing --preset P``      sets (``rcis.json``)
objectives             ``plantsim study objectives --preset P``  sets (``rcis.json``; trains
                                                                 its own agents)
report                 ``plantsim report --preset P``            every stage above
=====================  ========================================  =============================

A study added to the registry (a module of ``studies/``, an entry point, ``register_study``) is
a stage of its own, after those, unless its ``stages`` returns none.

The results layout under a root ``R`` (default ``results``): the sets in ``R/sets``, each study in
``R/<study>/<preset>``, the RCIS agent in ``R/robust/offline-training/<preset>``, the report in
:func:`report_dir` ``R/report/<preset>``. :mod:`studies.run_all` runs these stages and
:mod:`studies.report` reads their results and names their commands for the studies that have
not run; this module imports neither. :data:`STAGE_NAMES` and :data:`STAGE_NEEDS` are read from
the registry when they are used, so a study registered later is in them.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from studies.common import check_preset
from studies.study import RunStage, study_entries

__all__ = [
    "DEFAULT_RESULTS",
    "STAGE_NAMES",
    "STAGE_NEEDS",
    "report_dir",
    "stage_commands",
    "stage_table",
    "stages_by_study",
    "study_stages",
]

DEFAULT_RESULTS = "results"
"""The results root of every command when none is given."""

STAGE_NAMES: tuple[str, ...]
"""The stages, in the order ``plantsim run-all --jobs 1`` runs them (of the registry now)."""
STAGE_NEEDS: Mapping[str, tuple[str, ...]]
"""The stages whose outputs each stage reads (of the registry now; see the module's table)."""


def __getattr__(name: str) -> Any:
    """:data:`STAGE_NAMES` and :data:`STAGE_NEEDS`, from the registry as it is now."""
    if name == "STAGE_NAMES":
        return tuple(s.name for s in stage_table("quick"))
    if name == "STAGE_NEEDS":
        return {s.name: s.needs for s in stage_table("quick")}
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def report_dir(results: str | Path, preset: str) -> Path:
    """Where ``plantsim report`` writes when no ``--report-dir`` is given:
    ``<results>/report/<preset>``."""
    return Path(results) / "report" / preset


def stages_by_study(
    preset: str, results: str | Path = DEFAULT_RESULTS
) -> dict[str, tuple[RunStage, ...]]:
    """Every registered study's stages (:meth:`studies.study.Study.stages`), by study name, in
    the registry's order; imports each study's module (they are light).

    Raises:
        ConfigError: two stages have the same name, or one is called ``sets`` or ``report``.
    """
    from plantsim.errors import ConfigError

    check_preset(preset)
    root = Path(results)
    moved = root != Path(DEFAULT_RESULTS)
    out: dict[str, tuple[RunStage, ...]] = {}
    seen = {"sets": "run-all", "report": "run-all"}
    for entry in study_entries().values():
        stages = tuple(entry.load().stages(preset, root, moved=moved))
        for stage in stages:
            if stage.name in seen:
                raise ConfigError(
                    f"study {entry.name!r} declares the stage {stage.name!r}, which "
                    f"{seen[stage.name]} has already; a stage name is used once"
                )
            seen[stage.name] = f"study {entry.name!r}"
        out[entry.name] = stages
    return out


def study_stages(preset: str, results: str | Path = DEFAULT_RESULTS) -> tuple[RunStage, ...]:
    """The stages of :func:`stages_by_study`, one after another."""
    return tuple(s for stages in stages_by_study(preset, results).values() for s in stages)


def stage_table(
    preset: str, results: str | Path = DEFAULT_RESULTS, *, sets_preset: str = "default"
) -> tuple[RunStage, ...]:
    """Every stage of ``plantsim run-all``, in order: ``sets``, the studies' stages
    (:func:`study_stages`), ``report`` (which needs every other stage).

    With ``results == "results"`` the commands are exactly those of ``make demo`` (for
    ``preset="quick"``); another root adds ``--out`` and ``--set-file`` so that every stage reads
    and writes below it.
    """
    check_preset(preset)
    check_preset(sets_preset)
    studies = study_stages(preset, results)
    root = Path(results)
    moved = root != Path(DEFAULT_RESULTS)
    sets = ["sets", "compute", "--robust"]
    if sets_preset != "default":
        sets += ["--preset", sets_preset]
    if moved:
        sets += ["--out", str(root / "sets")]
    report = ["report", "--preset", preset] + (["--out", str(root)] if moved else [])
    first = RunStage("sets", tuple(sets), needs=(), folder=root / "sets")
    last = RunStage("report", tuple(report), needs=("sets", *(s.name for s in studies)))
    return (first, *studies, last)


def stage_commands(
    preset: str, results: str | Path = DEFAULT_RESULTS, *, sets_preset: str = "default"
) -> dict[str, list[str]]:
    """The ``plantsim`` arguments of every stage of :func:`stage_table` (without the leading
    ``plantsim``), by name, in order."""
    return {s.name: list(s.argv) for s in stage_table(preset, results, sets_preset=sets_preset)}
