"""``plantsim report``: build the report from a results root and write ``report.md`` and
``report.html`` (atomically); its command line.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from plantsim.errors import MissingFileError
from plantsim.io import write_text_atomic
from studies import stages
from studies.common import PRESETS
from studies.report.builder import build_report
from studies.report.document import Report
from studies.report.render import render_html, render_markdown
from studies.stages import DEFAULT_RESULTS

__all__ = ["add_cli", "main", "write_report"]


def write_report(rep: Report, out: str | Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` to ``out`` (atomically); returns both paths."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = write_text_atomic(out_dir / "report.md", render_markdown(rep.blocks, out_dir))
    page = render_html(rep.blocks, f"plantsim report — {rep.preset}")
    htm = write_text_atomic(out_dir / "report.html", page)
    return md, htm


def main(
    preset: str = "quick",
    results: str | Path = DEFAULT_RESULTS,
    report_dir: str | Path | None = None,
) -> Path:
    """Build the report of ``preset`` from the results root ``results`` and write it to
    ``report_dir`` (default ``<results>/report/<preset>``); problems go to stderr too; returns
    the folder written.

    Raises:
        MissingFileError: ``results`` is not a folder.
    """
    if not Path(results).is_dir():
        raise MissingFileError(
            f"no results folder {Path(results).resolve()}: give the results root the studies "
            "wrote below with --out DIR"
        )
    rep = build_report(results, preset)
    for p in rep.problems:
        print(f"report: {p.replace('`', '')}", file=sys.stderr)
    out_dir = Path(report_dir) if report_dir else stages.report_dir(results, preset)
    md, htm = write_report(rep, out_dir)
    counts = ", ".join(f"{v} {n}" for v, n in rep.verdict_counts().items() if n)
    print(f"report ({preset}): {len(rep.rows)} results — {counts}")
    if rep.missing:
        print(f"not run: {', '.join(rep.missing)} (commands in the report)")
    print(f"report: {htm} and {md.name}")
    return out_dir


def add_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``report`` on the top-level subparsers."""
    p = subparsers.add_parser(
        "report", help="one report of every study's results (tables, figures)"
    )
    p.add_argument(
        "--preset", choices=PRESETS, default="quick", help="which preset (default quick)"
    )
    p.add_argument(
        "--out",
        "--results",
        dest="out",
        metavar="DIR",
        default=DEFAULT_RESULTS,
        help="results root the studies wrote below (default results)",
    )
    p.add_argument(
        "--report-dir",
        metavar="DIR",
        help="where report.md and report.html go (default <out>/report/<preset>)",
    )

    def handler(args: argparse.Namespace) -> int:
        main(args.preset, args.out, args.report_dir)
        return 0

    p.set_defaults(func=handler)
    return p
