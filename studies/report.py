"""``plantsim report``: every paper result beside ours, from the studies' ``results.json`` files.

    plantsim report [--preset quick|default|paper] [--results DIR] [--out DIR]

Reads (never recomputes) what the studies wrote under ``<results>/`` and writes
``<out>/report.md`` and ``<out>/report.html`` (default ``<results>/report/<preset>/``). The HTML is
one self-contained file: the figures are embedded as base64 PNG, the style is inline CSS, there is
no script; it opens offline in any browser.

What the report holds:

* a summary table of every number the paper reports — the paper's value, ours, the preset and
  runs behind ours and a verdict (``reproduced``, ``better``, ``worse``, ``differs``, ``not run``,
  ``not in this preset``, ``not recorded``) by a rule stated per row and listed in the report
  (:data:`RULES`);
* each paper table beside ours (Tables 2, 3, 4; the online and robust counts; the timing);
* each figure, captioned with the paper figure it corresponds to (:data:`FIGURES`);
* where every number came from: plant, FMU path and SHA-256, parameters, set files and their
  hashes (checked against the files now on disk), test states and each study's config;
* for every study that has not been run, the exact command that runs it.

The paper's numbers live in one place, :data:`PAPER` (each with its table, figure or section).
The figure numbers are those of the paper's LaTeX source, in the order of its figure floats:
1 flow diagram, 2 gridworld, 3 CIS, 4 training score, 5 online states, 6 online inputs, 7 CIS
and RCIS, 8 robust training score, 9 economic vs economic-zone states.

Robustness: a missing ``results.json`` is "not run" with its command; an unreadable or corrupt
one is named in the report and on stderr and treated as not run; a field an older schema did not
write shows "not recorded". Both files are written atomically (:mod:`plantsim.io`).
"""

from __future__ import annotations

import argparse
import base64
import hashlib
import html
import json
import math
import re
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plantsim.io import CorruptFileError, check_sealed, read_json, write_text_atomic
from studies.common import PRESETS, check_preset
from studies.paper import PAPER
from studies.run_all import DEFAULT_RESULTS, stage_commands

__all__ = [
    "FIGURES",
    "PAPER",
    "RULES",
    "Report",
    "add_cli",
    "build_report",
    "default_out",
    "load_results",
    "main",
]


@dataclass(frozen=True)
class PaperFigure:
    """A figure of the paper and the PNG of ours that corresponds to it."""

    number: int
    label: str
    caption: str
    study: str
    """Key of the study that draws ours (see :data:`STUDIES`)."""
    file: str
    """File name in that study's folder."""
    ours: str
    """What our figure shows."""


FIGURES: tuple[PaperFigure, ...] = (
    PaperFigure(3, "fig:representation_of_cis", "The physical constraints and the maximum CIS of "
                "the CSTR.", "sets", "sets.png",
                "CIS cells, certified polytope, outer approximation and the economic optimum "
                "(left panel); with the RCIS (right panel, paper Fig. 7)."),
    PaperFigure(4, "fig:train_reward", "Average training score of proposed RL design",
                "offline-training", "training_score.png",
                "running mean (100 episodes) of the training score, mean ± std over the runs, "
                "and the maximum score 2×10⁶."),
    PaperFigure(5, "fig:compare_episode_state_deter", "Two state trajectories of RL agents "
                "during online implementation.", "online-stability", "state_trajectories.png",
                "the offline and the retrained agent from the same two states (those where the "
                "offline agent fails first), markers at k = 0..9 and 200."),
    PaperFigure(6, "fig:compare_episode_input_deter", "Two input trajectories of RL agents "
                "during online implementation.", "online-stability", "input_trajectories.png",
                "the applied input T_c of the same episodes."),
    PaperFigure(7, "fig:representation_of_rcis", "The physical constraints and the maximum CIS "
                "and RCIS of the CSTR.", "sets", "sets.png",
                "the same figure as for Fig. 3: its right panel."),
    PaperFigure(8, "fig:train_reward_stoc", "Average training score of proposed robust RL design",
                "robust-agent", "training_score.png",
                "training score of the RCIS-trained agent (run 1)."),
    PaperFigure(9, "fig:compare_eco_ecozone_state", "State trajectories of RL agents during "
                "online implementation. Blue dot: economic reward; orange cross: economic zone "
                "tracking", "objectives", "fig9_states.png",
                "the economic and economic-zone agents from one initial state, the zone "
                "348-352 K and the economic optimum over R_r."),
)  # fmt: skip
"""The paper's result figures (numbers as in its LaTeX source) and ours."""

EXTRA_FIGURES: tuple[tuple[str, str, str], ...] = (
    ("sampling-efficiency", "failure_vs_episodes.png",
     "Paper Table 3 as a figure (the paper has none): failure rate vs training episodes, with and "
     "without CIS, every run and the paper's values."),
    ("online-robust", "exits.png",
     "Sec. 6.2 (no paper figure): episodes that left R_r per check and disturbance."),
    ("online-robust", "state_trajectories.png",
     "Sec. 6.2 (no paper figure): state trajectories under each check."),
    ("online-robust", "input_trajectories.png",
     "Sec. 6.2 (no paper figure): input trajectories under each check."),
    ("timing", "timing.png",
     "Sec. 6.3 (no paper figure): cost of one check and one update per check kind, against the "
     "paper's MILP times and the 6 s sampling time."),
    ("objectives", "le_per_episode.png",
     "Table 4 per episode (no paper figure): L_e of every controller in each paired episode."),
    ("objectives", "inputs.png", "Sec. 6.4 (no paper figure): inputs of the Fig. 9 episodes."),
)  # fmt: skip
"""Figures beyond the paper's, shown after them."""


# =================================================================================================
# Where each study writes
# =================================================================================================
@dataclass(frozen=True)
class StudySource:
    key: str
    title: str
    folder: Callable[[Path, str], Path]
    results_name: str = "results.json"
    study_name: str | None = None
    """The ``study`` field expected in the file (``None``: not checked)."""


STUDIES: tuple[StudySource, ...] = (
    StudySource("sets", "Invariant sets (CIS, RCIS)", lambda r, p: r / "sets", "summary.json"),
    StudySource("offline-training", "Offline training (Table 2, Fig. 4)",
                lambda r, p: r / "offline-training" / p, study_name="offline-training"),
    StudySource("sampling-efficiency", "Sampling efficiency (Table 3)",
                lambda r, p: r / "sampling-efficiency" / p, study_name="sampling-efficiency"),
    StudySource("online-stability", "Online stability (Sec. 5.5, Figs. 5-6)",
                lambda r, p: r / "online-stability" / p, study_name="online-stability"),
    StudySource("robust-agent", "RCIS-trained agent (Sec. 6.1, Fig. 8)",
                lambda r, p: r / "robust" / "offline-training" / p, study_name="offline-training"),
    StudySource("online-robust", "Online under disturbance (Sec. 6.2)",
                lambda r, p: r / "online-robust" / p, study_name="online-robust"),
    StudySource("timing", "Time usage (Sec. 6.3)", lambda r, p: r / "timing" / p,
                study_name="timing"),
    StudySource("objectives", "Control objectives (Table 4, Fig. 9)",
                lambda r, p: r / "objectives" / p, study_name="objectives"),
)  # fmt: skip
STUDIES_BY_KEY = {s.key: s for s in STUDIES}


@dataclass
class Loaded:
    """One study's results file: ``status`` is ``ok``, ``missing`` or ``corrupt``."""

    source: StudySource
    path: Path
    status: str
    data: dict[str, Any] = field(default_factory=dict)
    error: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def folder(self) -> Path:
        return self.path.parent


def load_results(results: str | Path, preset: str) -> dict[str, Loaded]:
    """Every study's results file under ``results`` for ``preset``; never raises for a bad file."""
    root = Path(results)
    out: dict[str, Loaded] = {}
    for s in STUDIES:
        path = s.folder(root, preset) / s.results_name
        if not path.exists():
            out[s.key] = Loaded(s, path, "missing")
            continue
        try:
            data = check_sealed(path, read_json(path))  # edited or unsealed: not shown
        except (CorruptFileError, OSError, UnicodeDecodeError) as e:
            out[s.key] = Loaded(s, path, "corrupt", error=f"{type(e).__name__}: {e}")
            continue
        if not isinstance(data, dict):
            err = f"expected a JSON object, found {type(data).__name__}"
            out[s.key] = Loaded(s, path, "corrupt", error=err)
            continue
        if s.study_name is not None and data.get("study", s.study_name) != s.study_name:
            err = f"written by study {data.get('study')!r}, expected {s.study_name!r}"
            out[s.key] = Loaded(s, path, "corrupt", error=err)
            continue
        out[s.key] = Loaded(s, path, "ok", data=data)
    return out


# =================================================================================================
# Reading fields defensively
# =================================================================================================
class _NotRecorded:
    """A field the results file does not have (an older schema, or a study that did not run)."""

    def __repr__(self) -> str:
        return "not recorded"

    def __bool__(self) -> bool:
        return False


NR = _NotRecorded()
NOT_RECORDED = "not recorded"


def dig(data: Any, *keys: Any) -> Any:
    """``data[k0][k1]...``, or :data:`NR` if any step is missing or of the wrong type."""
    cur = data
    for k in keys:
        if isinstance(cur, dict):
            if k in cur:
                cur = cur[k]
            elif str(k) in cur:
                cur = cur[str(k)]
            else:
                return NR
        elif isinstance(cur, list) and isinstance(k, int) and -len(cur) <= k < len(cur):
            cur = cur[k]
        else:
            return NR
    return cur


def _num(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def fmt(v: Any, digits: int = 2, unit: str = "") -> str:
    """A number for a table: fixed ``digits``, thousands separators, ``not recorded`` for NR."""
    x = _num(v)
    if x is None:
        return NOT_RECORDED if v is NR or v is None else str(v)
    text = f"{x:,.0f}" if digits == 0 else f"{x:,.{digits}f}"
    return f"{text} {unit}".rstrip() if unit and unit != "%" else text + ("%" if unit else "")


def fmt_pm(mean: Any, std: Any, digits: int = 2, unit: str = "") -> str:
    """``mean ± std`` (``mean`` alone if the std is not recorded; "not recorded" without mean)."""
    if _num(mean) is None:
        return NOT_RECORDED
    text = fmt(mean, digits, unit)
    return text + (f" ± {fmt(std, digits)}" if _num(std) is not None else "")


def fmt_time(seconds: Any) -> str:
    x = _num(seconds)
    if x is None:
        return NOT_RECORDED
    if x >= 1.0:
        return f"{x:.2f} s"
    if x >= 1e-3:
        return f"{1e3 * x:.2f} ms"
    return f"{1e6 * x:.1f} µs"


# =================================================================================================
# Verdicts
# =================================================================================================
VERDICTS = (
    "reproduced", "better", "worse", "differs", "not run", "not in this preset", "not recorded",
)  # fmt: skip
"""Row verdicts: ``not run`` (the study has no results), ``not in this preset`` (it ran, at a
preset that does not cover the row: a size or an arm it leaves out)."""

RULES: dict[str, str] = {
    "mean-rate": "failure rate, mean over runs (lower is better): with d = 2·std/√runs (at "
    "least 0.5 percentage points), reproduced if |ours − paper| ≤ d, better if ours < paper − d, "
    "worse if ours > paper + d.",
    "binomial": "a rate k/N of one agent or arm (lower is better): reproduced if the paper's "
    "value lies in the 95% Wilson interval of ours, better if the interval lies below it, worse "
    "if above.",
    "zero": "a count the paper reports as 0 (episodes leaving the set): reproduced if ours is 0 "
    "too, else worse.",
    "claim": "a statement of the paper (an ordering, 'in every episode'): reproduced if it holds "
    "for ours, else worse.",
    "relative": "economic performance L_e (higher is better): reproduced if within 1% of the "
    "paper's value, better if higher, worse if lower.",
    "time": "computing time (lower is better; other hardware and solver): reproduced if within "
    "a factor 2 of the paper's, better if less than half, worse if more than twice.",
    "close": "a point without a better direction (the economic steady state): reproduced if "
    "every coordinate is within 1% of its range (X for states, U for the input), else differs.",
}
"""The verdict rules; every summary row names one."""


GUARANTEES = {
    "sound": "a guarantee (every w in W, the exact model)",
    "closed-form": "the paper's linearized method, not a guarantee",
    "milp": "the paper's linearized method, not a guarantee",
    "nominal": "w = 0 only, not a guarantee",
}
"""What each check's verdict means (the report's robust tables)."""


def wilson(k: float, n: float, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a proportion ``k / n`` (both as fractions of 1)."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def verdict_mean_rate(mean: Any, std: Any, runs: Any, paper: float) -> str:
    m, s, n = _num(mean), _num(std), _num(runs)
    if m is None:
        return NOT_RECORDED
    d = 0.5
    if s is not None and n is not None and n >= 1:
        d = max(d, 2.0 * s / math.sqrt(n))
    if abs(m - paper) <= d:
        return "reproduced"
    return "better" if m < paper else "worse"


def verdict_binomial(percent: Any, n: Any, paper_percent: float) -> str:
    p, N = _num(percent), _num(n)
    if p is None or N is None or N <= 0:
        return NOT_RECORDED
    lo, hi = wilson(round(p / 100.0 * N), N)
    target = paper_percent / 100.0
    if lo <= target <= hi:
        return "reproduced"
    return "better" if hi < target else "worse"


def verdict_zero(count: Any) -> str:
    c = _num(count)
    if c is None:
        return NOT_RECORDED
    return "reproduced" if c == 0 else "worse"


def verdict_claim(holds: Any) -> str:
    if not isinstance(holds, bool):
        return NOT_RECORDED
    return "reproduced" if holds else "worse"


def verdict_relative(ours: Any, paper: float, rel: float = 0.01) -> str:
    x = _num(ours)
    if x is None:
        return NOT_RECORDED
    if abs(x - paper) <= rel * abs(paper):
        return "reproduced"
    return "better" if x > paper else "worse"


def verdict_time(ours: Any, paper: float) -> str:
    x = _num(ours)
    if x is None:
        return NOT_RECORDED
    if paper / 2 <= x <= 2 * paper:
        return "reproduced"
    return "better" if x < paper / 2 else "worse"


def verdict_close(ours: Sequence[Any], paper: Sequence[float], ranges: Sequence[float]) -> str:
    xs = [_num(v) for v in ours]
    if not xs or any(x is None for x in xs) or len(xs) != len(paper):
        return NOT_RECORDED
    ok = all(abs(x - p) <= 0.01 * r for x, p, r in zip(xs, paper, ranges, strict=True))  # type: ignore[operator]
    return "reproduced" if ok else "differs"


# =================================================================================================
# Document model: one list of blocks, rendered to Markdown and to HTML
# =================================================================================================
@dataclass
class Heading:
    level: int
    text: str
    anchor: str = ""


@dataclass
class Para:
    text: str
    cls: str = ""


@dataclass
class Bullets:
    items: list[str]


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]]
    caption: str = ""
    verdict_col: int | None = None


@dataclass
class Figure:
    path: Path
    caption: str


@dataclass
class Code:
    text: str
    summary: str = ""
    """If set, the block is collapsed under this summary (``<details>``)."""


Block = Heading | Para | Bullets | Table | Figure | Code


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")


def _md_inline(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def render_markdown(blocks: Sequence[Block], out_dir: Path) -> str:
    """The report as GitHub-flavoured Markdown; figures link to the PNGs (relative paths)."""
    lines: list[str] = []
    for b in blocks:
        if isinstance(b, Heading):
            lines += ["#" * b.level + " " + b.text, ""]
        elif isinstance(b, Para):
            lines += [b.text, ""]
        elif isinstance(b, Bullets):
            lines += [f"- {item}" for item in b.items] + [""]
        elif isinstance(b, Table):
            if b.caption:
                lines += [f"*{b.caption}*", ""]
            lines.append("| " + " | ".join(_md_inline(h) for h in b.header) + " |")
            lines.append("| " + " | ".join("---" for _ in b.header) + " |")
            for r in b.rows:
                lines.append("| " + " | ".join(_md_inline(c) for c in r) + " |")
            lines.append("")
        elif isinstance(b, Figure):
            if b.path.is_file():
                rel = _relpath(b.path, out_dir)
                lines += [f"![{_md_inline(b.caption)}]({rel})", "", f"*{b.caption}*", ""]
            else:
                lines += [f"*{b.caption}* — figure file missing: `{b.path}`", ""]
        elif isinstance(b, Code):
            body = ["```", b.text.rstrip("\n"), "```"]
            if b.summary:
                lines += ["<details>", f"<summary>{html.escape(b.summary)}</summary>", ""]
                lines += body + ["", "</details>", ""]
            else:
                lines += body + [""]
    return "\n".join(lines).rstrip() + "\n"


def _relpath(path: Path, start: Path) -> str:
    import os

    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


def _html_inline(text: str) -> str:
    out = html.escape(text)
    out = re.sub(r"`([^`]+)`", r"<code>\1</code>", out)
    out = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", out)
    return re.sub(r"\*([^*\s][^*]*)\*", r"<em>\1</em>", out)


_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; line-height: 1.45;
       max-width: 1100px; margin: 2em auto; padding: 0 1.2em; color: #1b1b1b; background: #fff; }
h1 { border-bottom: 2px solid #1f5fa8; padding-bottom: .2em; }
h2 { border-bottom: 1px solid #ccc; padding-bottom: .15em; margin-top: 2em; }
table { border-collapse: collapse; margin: .6em 0 1.2em; font-size: 0.92em; }
th, td { border: 1px solid #c8c8c8; padding: .3em .55em; text-align: left; vertical-align: top; }
th { background: #eef2f7; }
tr:nth-child(even) td { background: #fafafa; }
caption { caption-side: top; text-align: left; font-style: italic; padding-bottom: .3em; }
code, pre { font-family: Consolas, "Liberation Mono", monospace; font-size: .9em; }
code { background: #f3f3f3; padding: 0 .2em; border-radius: 3px; }
pre { background: #f6f8fa; border: 1px solid #ddd; padding: .7em; overflow-x: auto; }
figure { margin: 1.2em 0 2em; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-style: italic; color: #333; margin-top: .3em; }
details { margin: .4em 0 .8em; }
summary { cursor: pointer; color: #1f5fa8; }
.v { font-weight: 600; white-space: nowrap; padding: 0 .35em; border-radius: 3px; }
.v-reproduced { background: #dff3e3; color: #13612a; }
.v-better { background: #dde9f8; color: #17467f; }
.v-worse { background: #fbe0e0; color: #8a1c1c; }
.v-differs { background: #fcefd6; color: #7a4c00; }
.v-not-run, .v-not-recorded { background: #ececec; color: #555; }
.problem { background: #fff4e5; border-left: 4px solid #e08a00; padding: .5em .8em; }
.missing { color: #8a1c1c; }
"""


def render_html(blocks: Sequence[Block], title: str) -> str:
    """The report as one self-contained HTML page (figures embedded, inline CSS, no script)."""
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{html.escape(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
    ]
    for b in blocks:
        if isinstance(b, Heading):
            anchor = b.anchor or _slug(b.text)
            parts.append(f'<h{b.level} id="{anchor}">{_html_inline(b.text)}</h{b.level}>')
        elif isinstance(b, Para):
            cls = f' class="{b.cls}"' if b.cls else ""
            parts.append(f"<p{cls}>{_html_inline(b.text)}</p>")
        elif isinstance(b, Bullets):
            items = "".join(f"<li>{_html_inline(i)}</li>" for i in b.items)
            parts.append(f"<ul>{items}</ul>")
        elif isinstance(b, Table):
            rows = ["<table>"]
            if b.caption:
                rows.append(f"<caption>{_html_inline(b.caption)}</caption>")
            rows.append("<tr>" + "".join(f"<th>{_html_inline(h)}</th>" for h in b.header) + "</tr>")
            for r in b.rows:
                cells = []
                for j, c in enumerate(r):
                    if j == b.verdict_col:
                        cells.append(
                            f'<td><span class="v v-{_slug(c)}">{html.escape(c)}</span></td>'
                        )
                    else:
                        cells.append(f"<td>{_html_inline(c)}</td>")
                rows.append("<tr>" + "".join(cells) + "</tr>")
            rows.append("</table>")
            parts.append("\n".join(rows))
        elif isinstance(b, Figure):
            cap = _html_inline(b.caption)
            data = _png_data(b.path)
            if data is None:
                parts.append(
                    f'<figure><p class="missing">figure file missing or not a PNG: '
                    f"<code>{html.escape(str(b.path))}</code></p><figcaption>{cap}</figcaption>"
                    "</figure>"
                )
            else:
                parts.append(
                    f'<figure><img alt="{html.escape(b.caption)}" '
                    f'src="data:image/png;base64,{data}"><figcaption>{cap}</figcaption></figure>'
                )
        elif isinstance(b, Code):
            pre = f"<pre>{html.escape(b.text)}</pre>"
            if b.summary:
                pre = f"<details><summary>{html.escape(b.summary)}</summary>{pre}</details>"
            parts.append(pre)
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_data(path: Path) -> str | None:
    try:
        raw = path.read_bytes()
    except OSError:
        return None
    if not raw.startswith(_PNG_MAGIC):
        return None
    return base64.b64encode(raw).decode("ascii")


# =================================================================================================
# Building the report
# =================================================================================================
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
        counts = dict.fromkeys(VERDICTS, 0)
        for r in self.rows:
            counts[r.verdict] = counts.get(r.verdict, 0) + 1
        return counts


def _sha256(path: Path) -> str | None:
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return None


def _n(v: Any) -> str:
    x = _num(v)
    return NOT_RECORDED if x is None else f"{x:,.0f}"


def _named(names: Sequence[str], units: Sequence[str]) -> str:
    return ", ".join(f"{n} ({u})" for n, u in zip(names, units, strict=True))


def _short(digest: Any) -> str:
    return f"`{str(digest)[:16]}…`" if isinstance(digest, str) and digest else NOT_RECORDED


def _percent(fraction: Any) -> str:
    x = _num(fraction)
    return NOT_RECORDED if x is None else f"{100 * x:.1f}%"


def _runs(v: Any) -> str:
    return f"{_n(v)} run" + ("" if _num(v) == 1 else "s")


def _preset(d: Any, default: str) -> str:
    p = dig(d, "config", "preset")
    return f"{p if isinstance(p, str) else default} preset"


class _Builder:
    def __init__(self, results: Path, preset: str, loaded: dict[str, Loaded]) -> None:
        self.root = results
        self.preset = preset
        self.L = loaded
        self.rows: list[Row] = []
        self.problems: list[str] = []
        self.commands = {
            k: "plantsim " + " ".join(v) for k, v in stage_commands(preset, results).items()
        }
        for lo in loaded.values():
            if lo.status == "corrupt":
                self.problems.append(
                    f"`{lo.path}` could not be read ({lo.error}); its study is treated as not "
                    f"run — rerun `{self.commands[lo.source.key]}`"
                )

    # -- helpers --------------------------------------------------------------------------------
    def data(self, key: str) -> dict[str, Any] | None:
        lo = self.L[key]
        return lo.data if lo.ok else None

    def add(self, key: str, row: Row) -> None:
        """Add a summary row; a study that did not run makes it 'not run'."""
        if self.data(key) is None:
            row.ours, row.verdict, row.behind = "–", "not run", f"`{self.commands[key]}`"
        self.rows.append(row)

    def behind_offline(self, d: dict[str, Any] | None, *, test: bool = True) -> str:
        if d is None:
            return ""
        cfg = dig(d, "config")
        runs = dig(cfg, "runs")
        episodes = dig(cfg, "ppo", "episodes")
        states = dig(cfg, "evaluation", "n_states")
        text = f"{_preset(d, self.preset)}: {_runs(runs)} × {_n(episodes)} episodes"
        return text + (f"; {_n(states)} test states" if test else "")

    # -- summary rows ---------------------------------------------------------------------------
    def rows_offline(self) -> None:
        d = self.data("offline-training")
        fr = dig(d, "failure_rate_percent")
        behind = self.behind_offline(d)
        n = len(dig(fr, "per_run") or []) or dig(d, "config", "runs")
        ep = dig(d, "config", "ppo", "episodes")
        note = "" if _num(ep) in (None, 10_000.0) else f"ours after {_n(ep)} episodes, not 10,000"
        for key, name in (("mean", "mean"), ("best", "best run"), ("worst", "worst run")):
            p = PAPER[f"table2.{key}"]
            if key == "mean":
                verdict = verdict_mean_rate(dig(fr, "mean"), dig(fr, "std"), n, p.value)
                rule = "mean-rate"
            else:
                verdict = verdict_binomial(dig(fr, key), dig(d, "config", "evaluation",
                                                           "n_states"), p.value)  # fmt: skip
                rule = "binomial"
            ours = fmt_pm(dig(fr, key), dig(fr, "std") if key == "mean" else NR, 2, "%")
            self.add("offline-training", Row(p.where, f"offline failure rate with CIS, {name}",
                                             fmt(p.value, 2, "%"), ours, behind, verdict, rule,
                                             note))  # fmt: skip

    def rows_sampling(self) -> None:
        d = self.data("sampling-efficiency")
        table = dig(d, "table")
        paper = PAPER["table3"].value
        behind = self.behind_offline(d)
        runs = dig(d, "config", "runs")
        for i, (size, (p_with, p_without)) in enumerate(paper.items()):
            row = dig(table, i) if isinstance(table, list) else NR
            ep = dig(row, "episodes")
            label = f"{size:,}" if _num(ep) in (None, float(size)) else f"{_n(ep)} (paper {size:,})"
            for mode, p in (("with_cis", p_with), ("without_cis", p_without)):
                mean, std = dig(row, f"{mode}_mean"), dig(row, f"{mode}_std")
                ours = fmt_pm(mean, std, 2, "%")
                what = "with CIS" if mode == "with_cis" else "without CIS"
                verdict = verdict_mean_rate(mean, std, runs, p)
                if d is not None and row is NR:
                    ours, verdict = "not in this preset", "not in this preset"
                self.add("sampling-efficiency", Row(
                    "Table 3", f"failure rate {what}, {label} episodes", fmt(p, 2, "%"), ours,
                    behind, verdict, "mean-rate"))  # fmt: skip
        holds = dig(d, "with_cis_lower_at_every_size")
        self.add("sampling-efficiency", Row(
            "Table 3, Sec. 5.4", "with CIS lower than without at every size", "yes",
            {True: "yes", False: "no"}.get(holds, NOT_RECORDED) if isinstance(holds, bool)
            else NOT_RECORDED, behind, verdict_claim(holds), "claim"))  # fmt: skip
        p = PAPER["robust.without_rcis_failure"]
        row0 = dig(table, 0) if isinstance(table, list) else NR
        mean, std = dig(row0, "without_cis_mean"), dig(row0, "without_cis_std")
        self.add("sampling-efficiency", Row(
            p.where, f"failure rate without (R)CIS, {_n(dig(row0, 'episodes'))} episodes",
            fmt(p.value, 2, "%"),
            fmt_pm(mean, std, 2, "%"), behind,
            verdict_mean_rate(mean, std, runs, p.value), "mean-rate",
            "the paper: training without RCIS is training without CIS; ours is the same run as "
            "Table 3's first row"))  # fmt: skip

    def rows_online(self) -> None:
        d = self.data("online-stability")
        on = dig(d, "online")
        fr = dig(d, "failure_rate_percent")
        n_test = dig(fr, "n_test")
        episodes = dig(on, "episodes")
        behind = (
            f"{_preset(d, self.preset)}: {_n(episodes)} online episodes × "
            f"{_n(dig(d, 'config', 'episode_steps'))} steps; {_n(n_test)} test states"
            if d is not None
            else ""
        )
        p = PAPER["online.left_R"]
        self.add("online-stability", Row(
            p.where, "online episodes that left the CIS (with supervisor)",
            f"0 of {PAPER['online.episodes'].value:,}",
            f"{_n(dig(on, 'episodes_left_R'))} of {_n(episodes)}", behind,
            verdict_zero(dig(on, "episodes_left_R")), "zero"))  # fmt: skip
        for key, name in (("offline", "offline_failure"), ("retrained", "retrained_failure")):
            p = PAPER[f"online.{name}"]
            self.add("online-stability", Row(
                p.where, f"failure rate of run 1, {key} (no supervisor)", fmt(p.value, 2, "%"),
                fmt(dig(fr, key), 2, "%"), behind,
                verdict_binomial(dig(fr, key), n_test, p.value), "binomial"))  # fmt: skip

    def rows_robust(self) -> None:
        d = self.data("robust-agent")
        fr = dig(d, "failure_rate_percent")
        p = PAPER["robust.rcis_agent_failure"]
        self.add("robust-agent", Row(
            p.where, "failure rate of the RCIS-trained agent (run 1, on R_r)",
            fmt(p.value, 2, "%"), fmt(dig(fr, "mean"), 2, "%"), self.behind_offline(d),
            verdict_binomial(dig(fr, "mean"), dig(d, "config", "evaluation", "n_states"),
                             p.value), "binomial"))  # fmt: skip
        d = self.data("online-robust")
        arms = dig(d, "arms")

        def arm_row(arm: str, quantity: str, paper: str, verdict_of: Callable[[Any], str],
                    rule: str, note: str = "") -> None:  # fmt: skip
            a = dig(arms, arm)
            left, eps = dig(a, "episodes_left_R_r"), dig(a, "episodes")
            check, _, dist = arm.partition("-uniform")[0], None, "uniform"
            cfg = dig(d, "config")
            in_preset = not isinstance(cfg, dict) or (
                check in (dig(cfg, "checks") or ()) and dist in (dig(cfg, "disturbances") or ())
            )
            missing = "arm not run" if in_preset else "not in this preset"
            ours = f"{_n(left)} of {_n(eps)}" if a is not NR else missing
            behind = f"{_preset(d, self.preset)}: {_n(eps)} episodes" if d else ""
            verdict = (
                verdict_of(a) if a is not NR else ("not run" if in_preset else "not in this preset")
            )
            self.add("online-robust", Row("Sec. 6.2", quantity, paper, ours, behind, verdict,
                                          rule, note))  # fmt: skip

        arm_row("milp-uniform", "episodes that left R_r, MILP check, uniform w",
                f"0 of {PAPER['online.episodes'].value:,}",
                lambda a: verdict_zero(dig(a, "episodes_left_R_r")), "zero")  # fmt: skip
        arm_row("closed-form-uniform", "episodes that left R_r, closed-form worst case "
                "(the MILP's value in closed form), uniform w",
                f"0 of {PAPER['online.episodes'].value:,} (MILP)",
                lambda a: verdict_zero(dig(a, "episodes_left_R_r")), "zero",
                "the closed form equals the MILP's optimum (see the timing study), so it runs "
                "the paper's 10,000 episodes")  # fmt: skip

        def nominal_rate(a: Any) -> str:
            left, eps = _num(dig(a, "episodes_left_R_r")), _num(dig(a, "episodes"))
            if left is None or eps is None or eps <= 0:
                return NOT_RECORDED
            return verdict_binomial(100.0 * left / eps, eps, PAPER["robust.nominal_left"].value)

        arm_row("nominal-uniform", "episodes that left R_r, nominal-only check, uniform w",
                "0.28% (28 of 10,000)", nominal_rate, "binomial",
                "how often a nominal check fails depends on the agent's margin to the set "
                "boundary; the claim that it is not enough is the next row")  # fmt: skip

        def some_left(a: Any) -> str:
            left = _num(dig(a, "episodes_left_R_r"))
            return NOT_RECORDED if left is None else verdict_claim(left > 0)

        arm_row("nominal-uniform", "a nominal-only check is not enough (some episode leaves R_r)",
                "yes", some_left, "claim")  # fmt: skip

    def rows_timing(self) -> None:
        d = self.data("timing")
        checks = dig(d, "checks")
        behind = (
            f"{_preset(d, self.preset)}: {_n(dig(d, 'config', 'samples'))} "
            f"checks, {_n(dig(d, 'config', 'updates'))} updates; "
            f"{_n(dig(d, 'machine', 'cores'))} cores"
            if d is not None
            else ""
        )
        for key, what, part in (("timing.milp", "one MILP check (median)", "check"),
                                ("timing.update", "one online update of 10 tuples, MILP "
                                 "(median)", "update")):  # fmt: skip
            p = PAPER[key]
            v = dig(checks, "milp", part, "median")
            self.add("timing", Row(p.where, what, fmt_time(p.value), fmt_time(v), behind,
                                   verdict_time(v, p.value), "time",
                                   "Pyomo + HiGHS (persistent) here, Pyomo + Gurobi in the "
                                   "paper; other CPU"))  # fmt: skip
        worst = [_num(dig(checks, k, "update", "max")) for k in (checks or {})]
        worst_f = [w for w in worst if w is not None]
        holds: Any = max(worst_f) < PAPER["timing.dt"].value if worst_f else NR
        self.add("timing", Row("Sec. 6.3", "every update fits in the 6 s sampling time",
                               "yes (2 s per update)",
                               ("yes" if holds else "no") + f" (slowest {fmt_time(max(worst_f))})"
                               if worst_f else NOT_RECORDED,
                               behind, verdict_claim(holds), "claim"))  # fmt: skip

    def rows_objectives(self) -> None:
        d = self.data("objectives")
        ctrl = dig(d, "controllers")
        eps = dig(ctrl, "regular", "episodes")
        behind = (
            f"{_preset(d, self.preset)}: {_n(eps)} episodes × "
            f"{_n(dig(d, 'config', 'episode_steps'))} steps; agents trained "
            f"{_n(dig(d, 'config', 'ppo', 'episodes'))} episodes"
            if d is not None
            else ""
        )
        for name, p in PAPER["table4"].value.items():
            v = dig(ctrl, name, "L_e_mean")
            ours = fmt_pm(v, dig(ctrl, name, "L_e_std"), 0)
            self.add("objectives", Row("Table 4", f"mean L_e, {name} agent", fmt(p, 0), ours,
                                       behind, verdict_relative(v, p), "relative"))  # fmt: skip
        means = [_num(dig(ctrl, k, "L_e_mean")) for k in ("regular", "economic", "economic-zone")]
        order: Any = (means[0] < means[1] < means[2]) if None not in means else NR  # type: ignore[operator]
        self.add("objectives", Row("Table 4", "ordering regular < economic < economic-zone",
                                   "yes", {True: "yes", False: "no"}.get(order, NOT_RECORDED),
                                   behind, verdict_claim(order), "claim"))  # fmt: skip
        for name in ("economic", "economic-zone"):
            beat, n = dig(ctrl, name, "episodes_beating_regular"), dig(ctrl, name, "episodes")
            holds: Any = (_num(beat) == _num(n)) if _num(beat) is not None else NR
            self.add("objectives", Row(
                "Sec. 6.4", f"{name} agent beats regular in every paired episode",
                "yes (500 of 500)", f"{_n(beat)} of {_n(n)}", behind, verdict_claim(holds),
                "claim"))  # fmt: skip
        left = [_num(dig(ctrl, k, "episodes_left_R_r")) for k in ("regular", "economic",
                                                                   "economic-zone")]  # fmt: skip
        total: Any = sum(x for x in left if x is not None) if None not in left else NR
        check = dig(d, "config", "check")
        how = (
            "under the sound check: a guarantee"
            if check == "sound"
            else f"under the {check} check: the paper's linearized method, not a guarantee"
            if check is not None
            else ""
        )
        self.add("objectives", Row("Sec. 6.4", "episodes of the three agents that left R_r",
                                   "0 (all 500 inside)", _n(total), behind, verdict_zero(total),
                                   "zero", how))  # fmt: skip
        fig9 = dig(d, "fig9")
        for name, p in PAPER["fig9"].value.items():
            v = dig(fig9, f"{name} agent", "L_e")
            self.add("objectives", Row(
                "Sec. 6.4, Fig. 9", f"L_e of the {name} agent from the Fig. 9 state", fmt(p, 0),
                fmt(v, 0), behind, verdict_relative(v, p), "relative",
                "one episode from one initial state; ours starts from our own state"))  # fmt: skip

    def rows_steady_state(self) -> None:
        d = self.data("sets")
        p = PAPER["steady_state"].value
        from plantsim.cstr import CSTR_SPEC

        ranges = [*CSTR_SPEC.X.width.tolist(), *CSTR_SPEC.U.width.tolist()]
        for name in ("cis", "rcis"):
            ss = dig(d, "steady_state", name)
            x, u = dig(ss, "x"), dig(ss, "u")
            vals = [dig(x, 0), dig(x, 1), dig(u, 0)]
            ours = (
                f"x_s = [{fmt(vals[0], 4)}, {fmt(vals[1], 2)}], u_s = {fmt(vals[2], 2)}"
                if ss is not NR
                else NOT_RECORDED
            )
            self.add("sets", Row(
                "Sec. 6.4, eq. (ss_opt)", f"economic optimum over the {name.upper()} polytope",
                f"x_s = [{p['x'][0]}, {p['x'][1]}], u_s = {p['u'][0]}", ours,
                f"sets preset {dig(d, 'preset')}" if d else "",
                verdict_close(vals, [*p["x"], *p["u"]], ranges), "close",
                "the paper states the optimum over its CIS constraint; ours is over our "
                "certified polytope"))  # fmt: skip

    # -- paper tables beside ours ------------------------------------------------------------------
    def table2(self) -> list[Block]:
        d = self.data("offline-training")
        per = dig(d, "failure_rate_percent", "per_run")
        per = per if isinstance(per, list) else []
        seeds = dig(d, "seeds")
        paper = PAPER["table2.runs"].value
        rows = []
        for i in range(max(len(paper), len(per))):
            rows.append([
                str(i + 1),
                fmt(paper[i], 2) if i < len(paper) else "",
                fmt(per[i], 2) if i < len(per) else ("–" if d is None else "not run"),
                str(dig(seeds, i)) if i < len(per) and dig(seeds, i) is not NR else "",
            ])  # fmt: skip
        fr = dig(d, "failure_rate_percent")
        for key in ("mean", "best", "worst"):
            rows.append([key, fmt(PAPER[f"table2.{key}"].value, 2), fmt(dig(fr, key), 2)
                         if d else "–", ""])  # fmt: skip
        cap = (f"Paper Table 2 (20 runs × 10,000 episodes, 10,000 test states) beside ours "
               f"({self.behind_offline(d) or 'not run'}); failure rate %.")  # fmt: skip
        return [Table(["run", "paper %", "ours %", "our seed"], rows, cap)]

    def table3(self) -> list[Block]:
        d = self.data("sampling-efficiency")
        table = dig(d, "table")
        table = table if isinstance(table, list) else []
        rows = []
        paper = list(PAPER["table3"].value.items())
        for i in range(max(len(paper), len(table))):
            r = table[i] if i < len(table) else NR
            p = paper[i] if i < len(paper) else None
            lower = dig(r, "runs_with_cis_lower")
            rows.append([
                f"{p[0]:,}" if p else "",
                fmt(p[1][0], 2) if p else "",
                fmt(p[1][1], 2) if p else "",
                _n(dig(r, "episodes")) if r is not NR else "–",
                fmt_pm(dig(r, "with_cis_mean"), dig(r, "with_cis_std")) if r is not NR else "–",
                fmt_pm(dig(r, "without_cis_mean"), dig(r, "without_cis_std"))
                if r is not NR else "–",
                (f"{_n(lower)} of {_n(dig(d, 'config', 'runs'))}" if r is not NR else "–"),
            ])  # fmt: skip
        cap = (f"Paper Table 3 beside ours ({self.behind_offline(d) or 'not run'}); failure "
               "rate %, ours mean ± std over the runs.")  # fmt: skip
        return [Table(["paper episodes", "paper with CIS", "paper without CIS", "our episodes",
                       "ours with CIS", "ours without CIS", "runs with CIS lower"],
                      rows, cap)]  # fmt: skip

    def table_online(self) -> list[Block]:
        d = self.data("online-stability")
        on, fr = dig(d, "online"), dig(d, "failure_rate_percent")
        P = PAPER
        rows = [
            ["online episodes", f"{P['online.episodes'].value:,}", _n(dig(on, "episodes"))],
            ["episodes that left R", "0", _n(dig(on, "episodes_left_R"))],
            ["of which hard starts (first; the offline agent alone fails there)", "0 (uniform)",
             _n(dig(on, "hard_starts", "found"))],
            ["steps", "2,000,000", _n(dig(on, "steps"))],
            ["unsafe proposals", "not reported", _n(dig(on, "unsafe_proposals"))],
            ["resolved by retraining", "not reported", _n(dig(on, "resolved_by_retraining"))],
            ["backup controller / backup table", "not reported",
             f"{_n(dig(on, 'backup_controller'))} / {_n(dig(on, 'backup_table'))}"],
            ["failure rate before online training", fmt(P["online.offline_failure"].value, 2, "%"),
             fmt(dig(fr, "offline"), 2, "%")],
            ["failure rate after online training",
             fmt(P["online.retrained_failure"].value, 2, "%"), fmt(dig(fr, "retrained"), 2, "%")],
            ["test states", "10,000", _n(dig(fr, "n_test"))],
            ["time per safe step", "not reported", fmt_time(dig(on, "mean_seconds_safe_step"))],
            ["time per retraining step", "not reported",
             "none (no unsafe proposal)" if _num(dig(on, "unsafe_proposals")) == 0
             else fmt_time(dig(on, "mean_seconds_unsafe_step"))],
        ]  # fmt: skip
        if d is None:
            rows = [[r[0], r[1], "–"] for r in rows]
        return [Table(["Sec. 5.5 (CIS, nominal plant)", "paper", "ours"], rows,
                      "Online stability: counts of the online run and the agent "
                      "before/after.")]  # fmt: skip

    def table_robust(self) -> list[Block]:
        d = self.data("online-robust")
        arms = dig(d, "arms")
        paper_left = {"milp-uniform": "0 of 10,000", "nominal-uniform": "28 of 10,000 (0.28%)"}
        rows = []
        for name, a in arms.items() if isinstance(arms, dict) else []:
            rows.append([
                str(dig(a, "check")), GUARANTEES.get(str(dig(a, "check")), "–"),
                str(dig(a, "disturbance")), _n(dig(a, "episodes")),
                _n(dig(a, "episodes_left_R_r")), paper_left.get(name, "–"),
                _n(dig(a, "unsafe_proposals")), _n(dig(a, "resolved_by_retraining")),
                f"{_n(dig(a, 'backup_controller'))} / {_n(dig(a, 'backup_table'))}",
                fmt_time(dig(a, "mean_seconds_safe_step")),
            ])  # fmt: skip
        if not rows:
            rows = [["–"] * 10]
        rd = self.data("robust-agent")
        cap = (
            "Online under disturbance (Sec. 6.2): one arm per (check, disturbance), all from the "
            "same RCIS agent (offline failure rate "
            f"{fmt(dig(rd, 'failure_rate_percent', 'mean'), 2, '%')}"
            f" on R_r; paper {fmt(PAPER['robust.rcis_agent_failure'].value, 2, '%')}) and the same "
            "initial states and disturbance draws."
        )
        return [Table(["check", "what it is", "disturbance", "episodes", "left R_r",
                       "paper left R_r",
                       "unsafe proposals", "resolved by retraining", "backup ctrl / table",
                       "time per safe step"], rows, cap)]  # fmt: skip

    def table_timing(self) -> list[Block]:
        d = self.data("timing")
        checks = dig(d, "checks")
        paper = {"milp": (PAPER["timing.milp"].value, PAPER["timing.update"].value)}
        rows = []
        for name, c in checks.items() if isinstance(checks, dict) else []:
            p = paper.get(name)
            rows.append([
                name, fmt_time(dig(c, "check", "median")), fmt_time(dig(c, "check", "p95")),
                fmt_time(dig(c, "update", "median")), fmt_time(dig(c, "update", "max")),
                f"{fmt_time(p[0])} / {fmt_time(p[1])}" if p else "–",
                f"{_n(dig(c, 'accepted'))} / {_n(dig(c, 'accepted_where_sound_rejects'))}",
            ])  # fmt: skip
        if not rows:
            rows = [["–"] * 7]
        diff = dig(checks, "milp", "max_abs_margin_diff_vs_closed_form")
        cap = (
            "Time usage (Sec. 6.3): per check and per online update of 10 tuples; the paper's "
            "sampling time is 6 s. MILP vs closed form: largest margin difference "
            f"{fmt(diff, 1) if _num(diff) is None else f'{_num(diff):.1e}'}, decisions that "
            f"differ {_n(dig(checks, 'milp', 'decisions_differ'))}."
        )
        cap += (
            f" Last column: of the {_n(dig(d, 'config', 'samples'))} timed (x, u), those each "
            "check accepts / of them, those the sound check rejects (the linearized checks' "
            "optimistic decisions, as measured)."
        )
        return [Table(["check", "check median", "check p95", "update median", "update max",
                       "paper check / update", "accepted / sound rejects"], rows,
                      cap)]  # fmt: skip

    def table4(self) -> list[Block]:
        d = self.data("objectives")
        ctrl = dig(d, "controllers")
        rows = []
        paper = PAPER["table4"].value
        for name, c in ctrl.items() if isinstance(ctrl, dict) else []:
            settled = dig(c, "settled_mean")
            rows.append([
                name, fmt(paper[name], 0) if name in paper else "– (beyond the paper)",
                fmt_pm(dig(c, "L_e_mean"), dig(c, "L_e_std"), 0),
                f"{_n(dig(c, 'episodes_left_R_r'))} of {_n(dig(c, 'episodes'))}",
                _n(dig(c, "episodes_beating_regular")) if name != "regular" else "–",
                fmt(dig(c, "steps_outside_zone_mean"), 1),
                f"{fmt(dig(settled, 0), 3)}, {fmt(dig(settled, 1), 1)}",
            ])  # fmt: skip
        if not rows:
            rows = [["–"] * 7]
        cap = ("Paper Table 4 (mean L_e over 500 online episodes) beside ours; the economic MPC "
               "rows are beyond the paper.")  # fmt: skip
        return [Table(["controller", "paper mean L_e", "ours mean L_e ± std", "left R_r",
                       "episodes beating regular", "mean steps outside zone",
                       "settles at (c_A, T)"], rows, cap)]  # fmt: skip

    # -- figures --------------------------------------------------------------------------------
    def figures(self) -> list[Block]:
        out: list[Block] = []
        for f in FIGURES:
            lo = self.L[f.study]
            cap = f"Paper Fig. {f.number} (“{f.caption}”) — ours: {f.ours}"
            path = lo.folder / f.file
            if not path.is_file():
                out.append(Para(f"**Fig. {f.number}** (“{f.caption}”): not drawn — run "
                                f"`{self.commands[f.study]}`.", "missing"))  # fmt: skip
                continue
            if f.number == 7:  # the same PNG as Fig. 3: not embedded twice
                out.append(Para(f"**Fig. {f.number}** (“{f.caption}”): the right panel of the "
                                "figure above (Fig. 3)."))  # fmt: skip
                continue
            out.append(Figure(path, cap))
        out.append(Heading(3, "Figures beyond the paper's"))
        for study, name, cap in EXTRA_FIGURES:
            path = self.L[study].folder / name
            if path.is_file():
                out.append(Figure(path, cap))
        return out

    # -- provenance -----------------------------------------------------------------------------
    def provenance(self) -> list[Block]:
        from plantsim.cstr import CSTR_SPEC

        blocks: list[Block] = []
        s = CSTR_SPEC
        blocks.append(Para(
            f"Plant `{s.name}`: states {_named(s.state_names, s.state_units)}"
            f"; input {_named(s.input_names, s.input_units)}"
            f"; X = [{s.X.lo.tolist()}, {s.X.hi.tolist()}], U = [{s.U.lo.tolist()}, "
            f"{s.U.hi.tolist()}], |w| ≤ {s.W.hi.tolist()} on "
            f"({', '.join(s.disturbance_names)}); sampling time {s.dt:g} min (from the code's "
            "`CSTR_SPEC`)."))  # fmt: skip
        blocks.extend(self._fmu())
        sets_d = self.data("sets")
        params = self._parameters()
        if params:
            prow = [[k, f"{v:g}" if isinstance(v, float) else str(v)]
                    for k, v in params[1].items()]  # fmt: skip
            blocks.append(Table(["parameter", "value"], prow, params[0]))
        rows = []
        for name in ("cis", "rcis"):
            st = dig(sets_d, "sets", name)
            path = self.root / "sets" / f"{name}.json"
            rows.append([
                name.upper(), f"`{path}`", str(dig(st, "status")),
                _short(dig(st, "config_hash")),
                _percent(dig(st, "stats", "inner_fraction_of_X")),
                _percent(dig(st, "stats", "polytope_fraction_of_inner")),
                f"`{(_sha256(path) or 'file missing')[:16]}…`",
            ])  # fmt: skip
        blocks.append(Table(["set", "file", "status", "config hash", "cells (of X)",
                             "polytope (of cells)", "SHA-256 now"], rows,
                            f"Invariant sets (preset {dig(sets_d, 'preset')})."))  # fmt: skip
        # every study: set file, recorded hash vs now, test states, config
        rows = []
        for key, lo in self.L.items():
            if key == "sets" or not lo.ok:
                continue
            d = lo.data
            set_file = dig(d, "set_file")
            rec = dig(d, "set_sha256")
            now = _sha256(Path(str(set_file))) if set_file else None
            if not rec:
                check = "not recorded"
            elif now is None:
                check = "set file missing now"
            else:
                check = "matches the file now" if now == rec else "**differs** from the file now"
            rows.append([
                lo.source.title, f"`{lo.path}`", f"`{set_file}`" if set_file else NOT_RECORDED,
                f"`{str(rec)[:16]}…`" if rec else NOT_RECORDED, check,
                f"`{str(dig(d, 'test_states_sha256'))[:16]}…`"
                if dig(d, "test_states_sha256") else NOT_RECORDED,
            ])  # fmt: skip
            if rec and now is not None and now != rec:
                self.problems.append(
                    f"{lo.source.title}: its set file `{set_file}` has changed since the study "
                    "ran (SHA-256 differs); its numbers belong to the earlier set"
                )
        if rows:
            blocks.append(Table(["study", "results", "set file", "set SHA-256 (recorded)",
                                 "check", "test states SHA-256"], rows,
                                "What every study read (hashes shortened to 16 hex "
                                "digits)."))  # fmt: skip
        for key, lo in self.L.items():
            if lo.ok and isinstance(lo.data.get("config"), dict):
                blocks.append(Code(json.dumps(lo.data["config"], indent=1),
                                   f"config of {lo.source.title} ({lo.path})"))  # fmt: skip
            elif lo.ok and key == "sets":
                cfg = self._sets_config()
                if cfg is not None:
                    blocks.append(Code(json.dumps(cfg, indent=1), f"config of the sets "
                                       f"({self.root / 'sets' / 'config.json'})"))  # fmt: skip
        extra = self._digests()
        if extra:
            blocks.append(Table(["study", "what", "value"], extra, "Agent and policy digests."))
        return blocks

    def _sets_config(self) -> dict[str, Any] | None:
        try:
            cfg = read_json(self.root / "sets" / "config.json")
        except (OSError, ValueError):
            return None
        return cfg if isinstance(cfg, dict) else None

    def _parameters(self) -> tuple[str, dict[str, Any]] | None:
        """The plant parameters as every result records them (``plant.parameters``): one table
        when all agree, else the first with a problem naming the studies that differ."""
        seen: dict[str, tuple[str, dict[str, Any]]] = {}
        for lo in self.L.values():
            par = dig(lo.data, "plant", "parameters") if lo.ok else NR
            if isinstance(par, dict) and par:
                seen.setdefault(json.dumps(par, sort_keys=True), (lo.source.title, par))
        if not seen:
            cfg = self._sets_config()  # results written before the plant provenance
            if cfg is not None and isinstance(cfg.get("params"), dict):
                return (f"Plant parameters as recorded in "
                        f"`{self.root / 'sets' / 'config.json'}`.", cfg["params"])  # fmt: skip
            return None
        groups = list(seen.values())
        if len(groups) > 1:
            self.problems.append(
                "the results were made with different plant parameters: "
                + "; ".join(f"{t}: {p}" for t, p in groups)
            )
        studies = [lo.source.title for lo in self.L.values()
                   if lo.ok and dig(lo.data, "plant", "parameters") == groups[0][1]]  # fmt: skip
        return (f"Plant parameters (paper Table 1 for the CSTR) as recorded in the results of: "
                f"{', '.join(studies)}.", groups[0][1])  # fmt: skip

    def _fmu(self) -> list[Block]:
        found: list[tuple[str, str, Any]] = []  # (study, path, recorded sha)

        def walk(obj: Any, study: str) -> None:
            if isinstance(obj, dict):
                path = obj.get("fmu") if isinstance(obj.get("fmu"), str) else obj.get("fmu_path")
                if isinstance(path, str):
                    found.append((study, path, obj.get("fmu_sha256", NR)))
                for v in obj.values():
                    walk(v, study)
            elif isinstance(obj, list):
                for v in obj:
                    walk(v, study)

        for lo in self.L.values():
            if lo.ok:
                walk(lo.data, lo.source.title)
        rows = []
        by_fmu: dict[str, tuple[list[str], list[str]]] = {}  # path -> (studies, recorded shas)
        for study, path, rec in found:
            if not path:  # an empty path field: the plant's own build, named elsewhere
                continue
            names, shas = by_fmu.setdefault(path, ([], []))
            if study not in names:
                names.append(study)
            if rec and str(rec) not in shas:
                shas.append(str(rec))
        for path, (names, shas) in by_fmu.items():
            now = _sha256(Path(path))
            if len(shas) > 1:
                self.problems.append(f"the results record {len(shas)} different SHA-256 for "
                                     f"the FMU `{path}`: {', '.join(shas)}")  # fmt: skip
            rows.append([", ".join(names), f"`{path}`",
                         ", ".join(f"`{r}`" for r in shas) if shas else NOT_RECORDED,
                         f"`{now}`" if now else "file missing now"])  # fmt: skip
        blocks: list[Block] = []
        if rows:
            blocks.append(Table(["studies", "FMU (recorded path)", "SHA-256 recorded",
                                 "SHA-256 of the file now (computed by the report)"], rows,
                                "The FMU each study named."))  # fmt: skip
        if not rows or all(not shas for _, shas in by_fmu.values()):
            try:
                from plantsim.fmu_plant import cstr_fmu_path

                path = cstr_fmu_path()
                blocks.append(Para(
                    f"FMU the configuration names (`cstr_fmu_path()`): `{path}`, SHA-256 "
                    f"`{_sha256(path)}` — computed now by the report: the studies do not "
                    "record the FMU's hash, so this is the file on disk today, not necessarily "
                    "the one the runs used (the build is byte-reproducible from "
                    "`fmu/cstr/cstr.c`)."))  # fmt: skip
            except FileNotFoundError as e:
                blocks.append(Para(f"FMU: {e}", "missing"))
        return blocks

    def _digests(self) -> list[list[str]]:
        rows = []
        d = self.data("online-stability")
        for k in ("agent", "agent_digest_offline", "agent_digest_retrained"):
            if d is not None and dig(d, k):
                rows.append([self.L["online-stability"].source.title, k, f"`{dig(d, k)}`"])
        d = self.data("online-robust")
        if d is not None and dig(d, "agent"):
            rows.append([self.L["online-robust"].source.title, "agent", f"`{dig(d, 'agent')}`"])
        ctrl = dig(self.data("objectives"), "controllers")
        for name, c in ctrl.items() if isinstance(ctrl, dict) else []:
            pd = dig(c, "training", "policy_digest")
            if pd:
                rows.append([self.L["objectives"].source.title, f"{name} policy", f"`{pd}`"])
        return rows


def default_out(results: str | Path, preset: str) -> Path:
    """Where ``plantsim report`` writes by default: ``<results>/report/<preset>``."""
    return Path(results) / "report" / preset


def build_report(results: str | Path, preset: str) -> Report:
    """Read every study's results for ``preset`` under ``results`` and build the report."""
    check_preset(preset)
    root = Path(results)
    loaded = load_results(root, preset)
    b = _Builder(root, preset, loaded)
    b.rows_offline()
    b.rows_sampling()
    b.rows_online()
    b.rows_robust()
    b.rows_timing()
    b.rows_objectives()
    b.rows_steady_state()
    tables = {
        "Table 2 — offline training": b.table2(),
        "Table 3 — sampling efficiency": b.table3(),
        "Sec. 5.5 — online stability counts": b.table_online(),
        "Sec. 6.1–6.2 — online under disturbance (robust counts)": b.table_robust(),
        "Sec. 6.3 — time usage": b.table_timing(),
        "Table 4 — control objectives": b.table4(),
    }
    figures = b.figures()
    provenance = b.provenance()  # may add problems (changed set files)
    missing = {k: b.commands[k] for k, lo in loaded.items() if not lo.ok}
    rep = Report(preset, root, [], b.rows, b.problems, missing)
    counts = rep.verdict_counts()

    blocks: list[Block] = [
        Heading(1, f"plantsim report — preset `{preset}`"),
        Para(
            f"Every result of the paper (*Control invariant set enhanced safe reinforcement "
            f"learning*, Bo et al.) beside ours, read from the studies' result files under "
            f"`{root}` (nothing is recomputed). Regenerate with `plantsim report --preset "
            f"{preset}`; run what is missing with `plantsim run-all --preset {preset}`."
        ),
        Para("Verdicts: " + ", ".join(f"**{v}** {n}" for v, n in counts.items() if n) + "."),
    ]
    if b.problems:
        blocks.append(Heading(2, "Problems found"))
        blocks.extend(Para(p, "problem") for p in b.problems)
    blocks.append(Heading(2, "Summary: the paper's results and ours"))
    blocks.append(Para(
        "One row per number or claim of the paper. *Behind ours* names the preset and the runs "
        "behind our value; at the `quick` and `default` presets the studies are smaller than the "
        "paper's (fewer runs, episodes and test states), so their verdicts compare unlike sizes."
    ))  # fmt: skip
    blocks.append(Table(
        ["paper", "quantity", "paper value", "ours", "behind ours", "verdict", "rule", "note"],
        [[r.ref, r.quantity, r.paper, r.ours, r.behind, r.verdict, r.rule, r.note]
         for r in b.rows], verdict_col=5))  # fmt: skip
    blocks.append(Heading(3, "Verdict rules"))
    blocks.append(Table(["rule", "definition"], [[k, v] for k, v in RULES.items()]))
    blocks.append(Para(
        "`not run`: the study's results file is missing or unreadable (its command is given); "
        "`not in this preset`: the study ran, at a preset that leaves the row out (a training "
        "size, a check or a disturbance); `not recorded`: the file exists but does not hold the "
        "field (written by an older schema)."
    ))  # fmt: skip
    blocks.append(Heading(3, "Why ours can differ"))
    blocks.append(Bullets([
        "Offline failure rates: PPO sees the paper's rewards (10,000 / −1,000) through a running "
        "reward normalization (raw rewards of that size do not train); the plant is our FMU with "
        "an adaptive Dormand–Prince step, and the CIS is our certified polytope, not the "
        "paper's set. Our agents fail less often than the paper's.",
        "Online retraining: the supervisor's update adds an anchor to known-safe actions beyond "
        "the paper's plain PPO update, and a certified backup table makes the loop stay in R "
        "for any max_itr.",
        "Robust arms: the MILP (Pyomo + HiGHS) costs about a millisecond per call, so at the "
        "paper preset it runs 100 episodes (its number is in results.json: milp_episodes); the "
        "closed-form worst case equals the MILP's optimum and runs the paper's 10,000, and so "
        "does the sound check (beyond the paper; in C, microseconds per call).",
        "Timing: other hardware and solver (HiGHS here, Gurobi in the paper).",
        "Objectives: L_e is summed over the 200 steps of each episode with our agents and "
        "initial states; the paper's agents, states and disturbance draws are not published.",
    ]))  # fmt: skip
    if missing:
        blocks.append(Heading(2, "Studies not run"))
        blocks.append(Table(
            ["study", "results file", "status", "command that produces it"],
            [[loaded[k].source.title, f"`{loaded[k].path}`", loaded[k].status, f"`{cmd}`"]
             for k, cmd in missing.items()]))  # fmt: skip
    blocks.append(Heading(2, "The paper's tables beside ours"))
    for title, tbl in tables.items():
        blocks.append(Heading(3, title))
        blocks.extend(tbl)
    blocks.append(Heading(2, "Figures"))
    blocks.append(Para(
        "Figure numbers follow the paper's LaTeX source (1 flow diagram, 2 gridworld, 3 CIS, 4 "
        "training score, 5–6 online states and inputs, 7 CIS and RCIS, 8 robust training score, "
        "9 economic vs economic-zone states). One style in every figure (`studies/plots.py`): "
        "with CIS blue, without CIS red; offline agent orange, retrained agent blue; the CIS "
        "blue and the RCIS orange-brown; supervisor interventions red ×; the paper's values "
        "beside ours as markers; the state plane with c_A horizontal and T vertical, as in the "
        "paper's Figs. 3 and 7. A figure drawn before this style was introduced keeps the look "
        "it was drawn with until its study runs again."
    ))  # fmt: skip
    blocks.extend(figures)
    blocks.append(Heading(2, "How each number was made"))
    blocks.extend(provenance)
    rep.blocks = blocks
    return rep


def write_report(rep: Report, out: str | Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` to ``out`` (atomically); returns both paths."""
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    md = write_text_atomic(out_dir / "report.md", render_markdown(rep.blocks, out_dir))
    page = render_html(rep.blocks, f"plantsim report — {rep.preset}")
    htm = write_text_atomic(out_dir / "report.html", page)
    return md, htm


def main(
    preset: str = "quick", results: str | Path = DEFAULT_RESULTS, out: str | Path | None = None
) -> Path:
    """Build and write the report; problems go to stderr too; returns the output folder."""
    rep = build_report(results, preset)
    for p in rep.problems:
        print(f"report: {p.replace('`', '')}", file=sys.stderr)
    out_dir = Path(out) if out else default_out(results, preset)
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
    p.add_argument("--results", default=DEFAULT_RESULTS, help="results root (default results)")
    p.add_argument("--out", help="output folder (default <results>/report/<preset>)")

    def handler(args: argparse.Namespace) -> int:
        main(args.preset, args.results, args.out)
        return 0

    p.set_defaults(func=handler)
    return p
