"""The paper's numbers, in one place: each with its unit and where the paper prints it.

The report (:mod:`studies.report`) sets ours beside these; the study modules print and record the
ones they reproduce from here (``PAPER["table2.runs"].value``, or several under the names their
results use with :func:`paper_values`), so a number is typed once. A light module (no numpy,
torch or matplotlib): importing it costs nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from plantsim.plants.cstr import PAPER_OPTIMUM

__all__ = ["PAPER", "PaperValue", "paper_values"]


@dataclass(frozen=True)
class PaperValue:
    """One number (or list of numbers) of the paper and where it is printed."""

    value: Any
    unit: str
    where: str
    """Table, figure or section of the paper."""
    what: str


PAPER: dict[str, PaperValue] = {
    "table2.runs": PaperValue(
        (
            7.91,
            5.79,
            3.41,
            12.48,
            2.25,
            12.01,
            3.76,
            4.21,
            13.37,
            4.39,
            8.14,
            13.90,
            13.88,
            10.78,
            12.92,
            12.85,
            12.94,
            0.02,
            7.44,
            6.04,
        ),
        "%",
        "Table 2",
        "failure rate of each of the 20 offline runs (with CIS, 10,000 episodes)",
    ),  # fmt: skip
    "table2.mean": PaperValue(8.42, "%", "Table 2, Sec. 5.3", "mean failure rate over 20 runs"),
    "table2.best": PaperValue(0.02, "%", "Table 2, Sec. 5.3", "best run (run 18)"),
    "table2.worst": PaperValue(13.90, "%", "Table 2, Sec. 5.3", "worst run (run 12)"),
    "table2.episodes": PaperValue(10_000, "episodes", "Sec. 5.2", "training episodes per run"),
    "table2.n_test": PaperValue(10_000, "states", "Sec. 5.3", "test episodes (initial states)"),
    "table3": PaperValue(
        {
            10_000: (8.42, 34.30),
            20_000: (8.30, 25.84),
            30_000: (6.55, 19.83),
            40_000: (5.52, 16.56),
            50_000: (4.84, 14.58),
        },
        "%",
        "Table 3",
        "failure rate (with CIS, without CIS) per training-set size (episodes)",
    ),  # fmt: skip
    "online.episodes": PaperValue(10_000, "episodes", "Sec. 5.5", "online episodes"),
    "online.left_R": PaperValue(0, "episodes", "Sec. 5.5", "online episodes that left the CIS"),
    "online.offline_failure": PaperValue(
        7.91, "%", "Sec. 5.5", "failure rate of run 1 before online training"
    ),
    "online.retrained_failure": PaperValue(
        0.02, "%", "Sec. 5.5", "failure rate of run 1 after online training"
    ),
    "robust.rcis_agent_failure": PaperValue(
        6.41, "%", "Sec. 6.1", "failure rate of the RCIS-trained agent (10,000 episodes)"
    ),
    "robust.without_rcis_failure": PaperValue(
        34.30, "%", "Sec. 6.1", "failure rate without RCIS (the same as without CIS)"
    ),
    "robust.milp_left": PaperValue(
        0, "episodes", "Sec. 6.2", "episodes (of 10,000) that left R_r with the MILP check"
    ),
    "robust.nominal_left": PaperValue(
        0.28, "%", "Sec. 6.2", "episodes that left R_r with a nominal-only check (28 of 10,000)"
    ),
    "timing.milp": PaperValue(0.20, "s", "Sec. 6.3", "one MILP check (Pyomo + Gurobi, i7-10700)"),
    "timing.update": PaperValue(2.0, "s", "Sec. 6.3", "one online update (10 MILPs)"),
    "timing.dt": PaperValue(6.0, "s", "Sec. 6.3", "sampling time"),
    "table4": PaperValue(
        {"regular": 964_148, "economic": 985_552, "economic-zone": 996_982},
        "",
        "Table 4",
        "mean L_e over 500 online episodes",
    ),  # fmt: skip
    "objectives.episodes": PaperValue(500, "episodes", "Sec. 6.4", "online episodes per agent"),
    "fig9": PaperValue(
        {"economic": 998_595, "economic-zone": 1_006_057},
        "",
        "Sec. 6.4, Fig. 9",
        "L_e of the two agents of Fig. 9 from one initial state",
    ),  # fmt: skip
    "steady_state": PaperValue(
        {k: tuple(v) for k, v in PAPER_OPTIMUM.items()},  # kept with the CSTR's definition
        "mol/L, K; K",
        "Sec. 6.4, eq. (ss_opt)",
        "economic optimum over the set",
    ),  # fmt: skip
}
"""Every number of the paper the report compares with, by key (``"table2.mean"`` ...)."""


def paper_values(names: dict[str, str]) -> dict[str, Any]:
    """The values of :data:`PAPER` under the names a study records them with: ``{name: key}``
    gives ``{name: PAPER[key].value}``, in the order of ``names``.

    >>> paper_values({"episodes": "online.episodes", "left": "online.left_R"})
    {'episodes': 10000, 'left': 0}
    """
    return {name: PAPER[key].value for name, key in names.items()}
