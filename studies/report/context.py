"""What every section of the report reads and adds to: the loaded results, the summary rows, the
problems found and the command that produces each study's results.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from studies.report.document import Row
from studies.report.fields import dig, fmt_count, fmt_runs
from studies.report.loading import Loaded
from studies.stages import stage_commands

__all__ = ["Context", "preset_of"]


def preset_of(d: Any, default: str) -> str:
    """``"<preset> preset"``: the preset a results file records, else ``default``."""
    p = dig(d, "config", "preset")
    return f"{p if isinstance(p, str) else default} preset"


class Context:
    """The loaded results of one preset under ``results`` and what the sections add: the summary
    :attr:`rows` and the :attr:`problems` found; :attr:`commands` holds the ``plantsim`` command
    of every stage (what a study that has not run is told to run)."""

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

    def data(self, key: str) -> dict[str, Any] | None:
        """The results of study ``key`` (``None`` if it is missing or corrupt)."""
        lo = self.L[key]
        return lo.data if lo.ok else None

    def add(self, key: str, row: Row) -> None:
        """Add a summary row; a study that did not run makes it 'not run'."""
        if self.data(key) is None:
            row.ours, row.verdict, row.behind = "–", "not run", f"`{self.commands[key]}`"
        self.rows.append(row)

    def behind_offline(self, d: dict[str, Any] | None, *, test: bool = True) -> str:
        """What stands behind an offline study's numbers: preset, runs, episodes, test states."""
        if d is None:
            return ""
        cfg = dig(d, "config")
        runs = dig(cfg, "runs")
        episodes = dig(cfg, "ppo", "episodes")
        states = dig(cfg, "evaluation", "n_states")
        text = f"{preset_of(d, self.preset)}: {fmt_runs(runs)} × {fmt_count(episodes)} episodes"
        return text + (f"; {fmt_count(states)} test states" if test else "")
