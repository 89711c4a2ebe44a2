"""Each study's part of the report, and the part of a study that names none.

A :class:`Section` holds what one study adds: its summary rows, its paper tables beside ours,
its figures beyond the paper's and its agent digests. A study names its section with
:attr:`studies.study.Study.report` (``"studies.report.sections:OFFLINE_TRAINING"``);
:func:`section_of` imports it. A study without one gets :func:`generic_blocks`: where its results
file is, whether it is sealed, and its config. The sets (the first stage of run-all, no study)
have :data:`SETS`.
"""

from __future__ import annotations

import importlib
import json
from collections.abc import Callable
from dataclasses import dataclass

from plantsim.errors import ConfigError
from studies.paper import PAPER
from studies.report import summary, tables
from studies.report.context import Context
from studies.report.document import Block, Code, Para
from studies.report.provenance import (
    digests_objectives,
    digests_online_robust,
    digests_online_stability,
)

__all__ = [
    "OBJECTIVES",
    "OFFLINE_TRAINING",
    "ONLINE_ROBUST",
    "ONLINE_STABILITY",
    "SAMPLING_EFFICIENCY",
    "SETS",
    "TIMING",
    "Section",
    "generic_blocks",
    "section_of",
]


@dataclass(frozen=True)
class Section:
    """One study's part of the report.

    Attributes:
        rows: adds its summary rows to the context (``None``: none).
        tables: ``(heading, blocks)`` of each paper table beside ours, in order.
        figures: ``(stage, file, caption)`` of each figure beyond the paper's, shown when the
            file exists in that stage's results folder.
        digests: its ``(study, what, value)`` rows of the agent and policy digests.
    """

    rows: Callable[[Context], None] | None = None
    tables: tuple[tuple[str, Callable[[Context], list[Block]]], ...] = ()
    figures: tuple[tuple[str, str, str], ...] = ()
    digests: Callable[[Context], list[list[str]]] | None = None


OFFLINE_TRAINING = Section(summary.rows_offline, (("Table 2 — offline training", tables.table2),))
SAMPLING_EFFICIENCY = Section(
    summary.rows_sampling,
    (("Table 3 — sampling efficiency", tables.table3),),
    (("sampling-efficiency", "failure_vs_episodes.png",
      "Paper Table 3 as a figure (the paper has none): failure rate vs training episodes, with "
      "and without CIS, every run and the paper's values."),),
)  # fmt: skip
ONLINE_STABILITY = Section(
    summary.rows_online,
    (("Sec. 5.5 — online stability counts", tables.table_online),),
    digests=digests_online_stability,
)
ONLINE_ROBUST = Section(
    summary.rows_robust,
    (("Sec. 6.1–6.2 — online under disturbance (robust counts)", tables.table_robust),),
    (("online-robust", "exits.png",
      "Sec. 6.2 (no paper figure): episodes that left R_r per check and disturbance."),
     ("online-robust", "state_trajectories.png",
      "Sec. 6.2 (no paper figure): state trajectories under each check."),
     ("online-robust", "input_trajectories.png",
      "Sec. 6.2 (no paper figure): input trajectories under each check.")),
    digests_online_robust,
)  # fmt: skip
TIMING = Section(
    summary.rows_timing,
    (("Sec. 6.3 — time usage", tables.table_timing),),
    (("timing", "timing.png",
      "Sec. 6.3 (no paper figure): cost of one check and one update per check kind, against the "
      f"paper's MILP times and the {PAPER['timing.dt'].value:g} s sampling time."),),
)  # fmt: skip
OBJECTIVES = Section(
    summary.rows_objectives,
    (("Table 4 — control objectives", tables.table4),),
    (("objectives", "le_per_episode.png",
      "Table 4 per episode (no paper figure): L_e of every controller in each paired episode."),
     ("objectives", "inputs.png", "Sec. 6.4 (no paper figure): inputs of the Fig. 9 episodes.")),
    digests_objectives,
)  # fmt: skip
SETS = Section(summary.rows_steady_state)
"""The sets' part: the economic optimum over each set (after every study's rows)."""


def section_of(ref: str) -> Section:
    """The :class:`Section` that ``ref`` (``"module:NAME"``, a study's
    :attr:`~studies.study.Study.report`) names.

    Raises:
        ConfigError: ``ref`` names no :class:`Section`.
    """
    module, _, attr = ref.partition(":")
    try:
        found = getattr(importlib.import_module(module), attr, None) if attr else None
    except ImportError as e:
        raise ConfigError(f"report section {ref!r}: {e}") from e
    if not isinstance(found, Section):
        raise ConfigError(f"report section {ref!r} is not a studies.report.sections.Section")
    return found


def generic_blocks(ctx: Context, key: str) -> list[Block]:
    """The part of a study without a section: its results file, sealed or not, and its
    config (or the command that writes it)."""
    lo = ctx.L[key]
    if lo.status == "missing":
        return [Para(f"`{lo.path}`: not written yet — run `{ctx.commands[key]}`.", "missing")]
    if lo.status == "corrupt":
        return [Para(f"`{lo.path}`: could not be read ({lo.error}).", "problem")]
    blocks: list[Block] = [Para(f"`{lo.path}`: sealed (its content hash matches).")]
    if isinstance(lo.data.get("config"), dict):
        blocks.append(Code(json.dumps(lo.data["config"], indent=1), f"config ({lo.path})"))
    return blocks
