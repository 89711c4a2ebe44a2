"""``plantsim report``: every paper result beside ours, from the studies' ``results.json`` files.

    plantsim report [--preset quick|default|paper] [--out DIR] [--report-dir DIR]

Reads (never recomputes) what the studies wrote under the results root ``--out`` (default
``results``; alias ``--results``) and writes ``report.md`` and ``report.html`` to ``--report-dir``
(default ``<out>/report/<preset>/``); a results root that does not exist is an error. The HTML is
one self-contained file: the figures are embedded as base64 PNG, the style is inline CSS, there is
no script; it opens offline in any browser.

What the report holds:

* a summary table of every number the paper reports — the paper's value, ours, the preset and
  runs behind ours and a verdict (``reproduced``, ``better``, ``worse``, ``differs``, ``not run``,
  ``not in this preset``, ``not recorded``) by a rule stated per row and listed in the report
  (:data:`~studies.report.verdicts.RULES`);
* each paper table beside ours (Tables 2, 3, 4; the online and robust counts; the timing);
* each figure, captioned with the paper figure it corresponds to
  (:data:`~studies.report.figures.FIGURES`);
* where every number came from: plant, FMU path and SHA-256, parameters, set files and their
  hashes (checked against the files now on disk), test states and each study's config;
* for every study that has not been run, the exact command that runs it.

The paper's numbers live in one place, :data:`studies.paper.PAPER` (each with its table, figure
or section). The figure numbers are those of the paper's LaTeX source, in the order of its figure
floats: 1 flow diagram, 2 gridworld, 3 CIS, 4 training score, 5 online states, 6 online inputs,
7 CIS and RCIS, 8 robust training score, 9 economic vs economic-zone states.

Robustness: a missing ``results.json`` is "not run" with its command; an unreadable or corrupt
one is named in the report and on stderr and treated as not run; a field an older schema did not
write shows "not recorded". Both files are written atomically (:mod:`plantsim.io`).

The package, one concern per module: :mod:`~studies.report.loading` (where each study writes, and
reading its sealed results), :mod:`~studies.report.fields` (reading a field defensively,
formatting it), :mod:`~studies.report.verdicts` (the rules), :mod:`~studies.report.document`
(blocks and the built report), :mod:`~studies.report.render` (Markdown and HTML),
:mod:`~studies.report.context` (what the sections share), the sections
(:mod:`~studies.report.summary`, :mod:`~studies.report.tables`, :mod:`~studies.report.figures`,
:mod:`~studies.report.provenance`), :mod:`~studies.report.sections` (each study's part, named by
its :attr:`~studies.study.Study.report`, and the generic part of a study that names none),
:mod:`~studies.report.builder` (their order and text) and :mod:`~studies.report.command`
(writing the files, the command line). The studies and their results files come from the study
registry: a registered study is in the report with its section, or with the generic one.
Importing it is light: no torch, SB3, CasADi or Pyomo (building a report imports the study
modules, which import none of torch, SB3 or gymnasium).
"""

from __future__ import annotations

from studies.report.builder import build_report
from studies.report.command import add_cli, main, write_report
from studies.report.document import Report
from studies.report.figures import FIGURES
from studies.report.loading import load_results
from studies.report.verdicts import RULES

__all__ = [
    "FIGURES",
    "RULES",
    "Report",
    "add_cli",
    "build_report",
    "load_results",
    "main",
    "write_report",
]
