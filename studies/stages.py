"""The stages of a full run of the paper's studies: each stage's ``plantsim`` command, the stages
whose outputs it reads, and where their results land under one results root.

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

The results layout under a root ``R`` (default ``results``): the sets in ``R/sets``, each study in
``R/<study>/<preset>``, the RCIS agent in ``R/robust/offline-training/<preset>``, the report in
:func:`report_dir` ``R/report/<preset>``. :mod:`studies.run_all` runs these stages and
:mod:`studies.report` names their commands for the studies that have not run; this module
imports neither.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from studies.common import check_preset

__all__ = ["DEFAULT_RESULTS", "STAGE_NAMES", "STAGE_NEEDS", "report_dir", "stage_commands"]

DEFAULT_RESULTS = "results"
"""The results root of every command when none is given."""

STAGE_NAMES = (
    "sets",
    "offline-training",
    "sampling-efficiency",
    "online-stability",
    "robust-agent",
    "online-robust",
    "timing",
    "objectives",
    "report",
)
"""The stages, in the order ``plantsim run-all --jobs 1`` runs them."""

STAGE_NEEDS: Mapping[str, tuple[str, ...]] = {
    "sets": (),
    "offline-training": ("sets",),
    "sampling-efficiency": ("sets",),
    "online-stability": ("sets", "offline-training"),
    "robust-agent": ("sets",),
    "online-robust": ("sets", "robust-agent"),
    "timing": ("sets",),
    "objectives": ("sets",),
    "report": STAGE_NAMES[:-1],
}
"""The stages whose outputs each stage reads (see the module's table)."""


def report_dir(results: str | Path, preset: str) -> Path:
    """Where ``plantsim report`` writes when no ``--report-dir`` is given:
    ``<results>/report/<preset>``."""
    return Path(results) / "report" / preset


def stage_commands(
    preset: str, results: str | Path = DEFAULT_RESULTS, *, sets_preset: str = "default"
) -> dict[str, list[str]]:
    """The ``plantsim`` arguments of every stage (without the leading ``plantsim``), in order.

    With ``results == "results"`` these are exactly the commands of ``make demo`` (for
    ``preset="quick"``); another root adds ``--out`` and ``--set-file`` so that every stage reads
    and writes below it.
    """
    check_preset(preset)
    check_preset(sets_preset)
    root = Path(results)
    moved = root != Path(DEFAULT_RESULTS)
    cis, rcis = str(root / "sets" / "cis.json"), str(root / "sets" / "rcis.json")

    def study(name: str, set_file: str | None = None, out: Path = root) -> list[str]:
        argv = ["study", name, "--preset", preset]
        if moved and set_file is not None:
            argv += ["--set-file", set_file]
        if moved or out != root:
            argv += ["--out", str(out)]
        return argv

    sets = ["sets", "compute", "--robust"]
    if sets_preset != "default":
        sets += ["--preset", sets_preset]
    if moved:
        sets += ["--out", str(root / "sets")]
    robust_agent = ["study", "offline-training", "--preset", preset, "--runs", "1"]
    robust_agent += ["--set-file", rcis, "--out", str(root / "robust")]
    report = ["report", "--preset", preset] + (["--out", str(root)] if moved else [])
    return {
        "sets": sets,
        "offline-training": study("offline-training", cis),
        "sampling-efficiency": study("sampling-efficiency", cis),
        "online-stability": study("online-stability", cis),
        "robust-agent": robust_agent,
        "online-robust": study("online-robust", rcis),
        "timing": study("timing", rcis),
        "objectives": study("objectives", rcis),
        "report": report,
    }
