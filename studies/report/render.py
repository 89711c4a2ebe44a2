"""The report's blocks written as GitHub-flavoured Markdown and as one self-contained HTML page
(figures embedded as base64 PNG, inline CSS, no script).
"""

from __future__ import annotations

import base64
import html
import os
import re
from collections.abc import Sequence
from pathlib import Path

from studies.report.document import Block, Bullets, Code, Figure, Heading, Para, Table

__all__ = ["render_html", "render_markdown"]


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
