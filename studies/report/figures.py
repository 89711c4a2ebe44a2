"""The paper's figures and ours beside them: which PNG of which study stands for which paper
figure (numbered as in the paper's LaTeX source), and the figures beyond the paper's.
"""

from __future__ import annotations

from dataclasses import dataclass

from studies.report.context import Context
from studies.report.document import Block, Figure, Heading, Para

__all__ = ["EXTRA_FIGURES", "FIGURES", "PaperFigure", "figure_blocks"]


@dataclass(frozen=True)
class PaperFigure:
    """A figure of the paper and the PNG of ours that corresponds to it."""

    number: int
    label: str
    caption: str
    study: str
    """Key of the study that draws ours (see :data:`studies.report.loading.STUDIES`)."""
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


def figure_blocks(ctx: Context) -> list[Block]:
    """Each paper figure with ours (or where ours is missing, the command that draws it), then
    the figures beyond the paper's that exist."""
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
    for study, name, cap in EXTRA_FIGURES:
        path = ctx.L[study].folder / name
        if path.is_file():
            out.append(Figure(path, cap))
    return out
