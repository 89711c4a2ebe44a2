"""Building the report: every section from the loaded results, in the report's order, with the
text that introduces them; each study's part is the section its registry entry names
(:attr:`studies.study.Study.report`, in the registry's order), the generic part for a study
that names none.
"""

from __future__ import annotations

from pathlib import Path

from studies.common import check_preset
from studies.paper import PAPER
from studies.report.context import Context
from studies.report.document import Block, Bullets, Heading, Para, Report, Table
from studies.report.figures import figure_blocks
from studies.report.loading import Loaded, load_results
from studies.report.provenance import provenance
from studies.report.sections import SETS, Section, generic_blocks, section_of
from studies.report.verdicts import RULES

__all__ = ["build_report"]


def build_report(results: str | Path, preset: str) -> Report:
    """Read every study's results for ``preset`` under ``results`` and build the report."""
    check_preset(preset)
    root = Path(results)
    loaded = load_results(root, preset)
    b = Context(root, preset, loaded)
    parts = _parts(loaded)
    sections = [sec for sec, _ in parts if sec is not None]
    for sec in (*sections, SETS):
        if sec.rows is not None:
            sec.rows(b)
    paper_tables = {title: blocks(b) for sec in sections for title, blocks in sec.tables}
    generic = [key for sec, keys in parts if sec is None for key in keys]
    figures = figure_blocks(b, [f for sec in sections for f in sec.figures])
    digests = [row for sec in sections if sec.digests is not None for row in sec.digests(b)]
    sources = provenance(b, digests)  # may add problems (changed set files)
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
    if generic:
        blocks.append(Heading(2, "Other studies"))
        blocks.append(Para("The registered studies beyond the paper's: their results files."))
        for key in generic:
            blocks.append(Heading(3, loaded[key].source.title))
            blocks.extend(generic_blocks(b, key))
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


def _parts(loaded: dict[str, Loaded]) -> list[tuple[Section | None, list[str]]]:
    """Each registered study's section (``None``: it names none) and the keys of its stages'
    results, in the registry's order."""
    by_owner: dict[str, tuple[str | None, list[str]]] = {}
    for key, lo in loaded.items():
        if lo.source.owner is not None:
            by_owner.setdefault(lo.source.owner, (lo.source.section, []))[1].append(key)
    return [(section_of(ref) if ref else None, keys) for ref, keys in by_owner.values()]
