"""Building the report: every section from the loaded results, in the report's order, with the
text that introduces them.
"""

from __future__ import annotations

from pathlib import Path

from studies.common import check_preset
from studies.paper import PAPER
from studies.report import summary, tables
from studies.report.context import Context
from studies.report.document import Block, Bullets, Heading, Para, Report, Table
from studies.report.figures import figure_blocks
from studies.report.loading import load_results
from studies.report.provenance import provenance
from studies.report.verdicts import RULES

__all__ = ["build_report"]


def build_report(results: str | Path, preset: str) -> Report:
    """Read every study's results for ``preset`` under ``results`` and build the report."""
    check_preset(preset)
    root = Path(results)
    loaded = load_results(root, preset)
    b = Context(root, preset, loaded)
    summary.rows_offline(b)
    summary.rows_sampling(b)
    summary.rows_online(b)
    summary.rows_robust(b)
    summary.rows_timing(b)
    summary.rows_objectives(b)
    summary.rows_steady_state(b)
    paper_tables = {
        "Table 2 — offline training": tables.table2(b),
        "Table 3 — sampling efficiency": tables.table3(b),
        "Sec. 5.5 — online stability counts": tables.table_online(b),
        "Sec. 6.1–6.2 — online under disturbance (robust counts)": tables.table_robust(b),
        "Sec. 6.3 — time usage": tables.table_timing(b),
        "Table 4 — control objectives": tables.table4(b),
    }
    figures = figure_blocks(b)
    sources = provenance(b)  # may add problems (changed set files)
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
        "closed-form worst case equals the MILP's optimum and runs the paper's "
        f"{PAPER['online.episodes'].value:,}, and so "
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
    for title, tbl in paper_tables.items():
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
    blocks.extend(sources)
    rep.blocks = blocks
    return rep
