"""The report as a document: a list of blocks (headings, paragraphs, tables, figures, code) and
the built report that holds them with its summary rows and the problems found.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from studies.report.verdicts import VERDICTS

__all__ = ["Block", "Bullets", "Code", "Figure", "Heading", "Para", "Report", "Row", "Table"]


@dataclass
class Heading:
    """A heading of ``level`` 1-6; ``anchor``: its HTML id (default: from the text)."""

    level: int
    text: str
    anchor: str = ""


@dataclass
class Para:
    """A paragraph (inline code, bold, italics in Markdown syntax); ``cls``: its HTML class."""

    text: str
    cls: str = ""


@dataclass
class Bullets:
    """A bulleted list."""

    items: list[str]


@dataclass
class Table:
    """A table of text cells; ``verdict_col``: the column whose cells are verdicts (coloured)."""

    header: list[str]
    rows: list[list[str]]
    caption: str = ""
    verdict_col: int | None = None


@dataclass
class Figure:
    """A PNG file with its caption."""

    path: Path
    caption: str


@dataclass
class Code:
    """A preformatted block (a config)."""

    text: str
    summary: str = ""
    """If set, the block is collapsed under this summary (``<details>``)."""


Block = Heading | Para | Bullets | Table | Figure | Code


@dataclass
class Row:
    """One row of the summary table."""

    ref: str
    quantity: str
    paper: str
    ours: str
    behind: str
    verdict: str
    rule: str
    note: str = ""


@dataclass
class Report:
    """The built report: its blocks, the summary rows and the problems found."""

    preset: str
    results: Path
    blocks: list[Block]
    rows: list[Row]
    problems: list[str]
    missing: dict[str, str]
    """Study key -> the command that produces it."""

    def verdict_counts(self) -> dict[str, int]:
        """How many summary rows have each verdict (every verdict, in :data:`VERDICTS` order)."""
        counts = dict.fromkeys(VERDICTS, 0)
        for r in self.rows:
            counts[r.verdict] = counts.get(r.verdict, 0) + 1
        return counts
