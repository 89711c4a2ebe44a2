"""The paper's figures and ours beside them: which PNG of which study stands for which paper
figure (numbered as in the paper's LaTeX source); the figures beyond the paper's are the studies'
own (:attr:`studies.report.sections.Section.figures`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from studies.report.context import Context
from studies.report.document import Block, Figure, Heading, Para

__all__ = ["FIGURES", "PaperFigure", "figure_blocks"]


@dataclass(frozen=True)
class PaperFigure:
    """A figure of the paper and the PNG of ours that corresponds to it."""

    number: int
    label: str
    caption: str
    study: str
    """Key of the stage that draws ours (see :func:`studies.report.loading.study_sources`)."""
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


def figure_blocks(ctx: Context, extra: Sequence[tuple[str, str, str]] = ()) -> list[Block]:
    """Each paper figure with ours (or where ours is missing, the command that draws it), then
    those of ``extra`` (``(stage, file, caption)``: the studies' figures beyond the paper's) that
    exist."""
    out: list[Block] = []
    for f in FIGURES:
        lo = ctx.L[f.study]
        cap = f"Paper Fig. {f.number} (“{f.caption}”) — ours: {f.ours}"
        path = lo.folder / f.file
        if not path.is_file():
            out.append(Para(f"**Fig. {f.number}** (“{f.caption}”): not drawn — run "
                            f"`{ctx.commands[f.study]}`.", "missing"))  # fmt: skip
            continue
        if f.number == 7:  # the same PNG as Fig. 3: not embedded twice
            out.append(Para(f"**Fig. {f.number}** (“{f.caption}”): the right panel of the "
                            "figure above (Fig. 3)."))  # fmt: skip
            continue
        out.append(Figure(path, cap))
    out.append(Heading(3, "Figures beyond the paper's"))
    for study, name, cap in extra:
        path = ctx.L[study].folder / name
        if path.is_file():
            out.append(Figure(path, cap))
    return out
