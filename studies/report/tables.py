"""The paper's tables beside ours: Tables 2, 3 and 4, the online and robust counts, the timing
(each function gives the blocks of one table), and the input movement of each controller beside
them (:mod:`controllers.movement`'s digest in a study's results; "not recorded" in a results
file without it).
"""

from __future__ import annotations

from studies.paper import PAPER
from studies.report.context import Context
from studies.report.document import Block, Table
from studies.report.fields import (
    NOT_RECORDED,
    NR,
    as_number,
    dig,
    fmt,
    fmt_count,
    fmt_fraction,
    fmt_pm,
    fmt_time,
)
from studies.report.verdicts import GUARANTEES

__all__ = [
    "movement_table",
    "table2",
    "table3",
    "table4",
    "table_online",
    "table_robust",
    "table_timing",
]


def _per_name(m: object, key: str, units: str, digits: int, *, share: bool = False) -> str:
    """``name value unit, ...`` of a movement digest's ``key`` (a fraction as a percentage with
    ``share``); ``not recorded`` without the digest or the key."""
    values = dig(m, key)
    if not isinstance(values, dict) or not values:
        return NOT_RECORDED
    unit_of = dig(m, units)
    parts = []
    for name, v in values.items():
        unit = str(dig(unit_of, name)) if isinstance(unit_of, dict) and name in unit_of else ""
        parts.append(f"{name} {fmt_fraction(v) if share else fmt(v, digits, unit)}")
    return ", ".join(parts)


def _movement_cells(m: object) -> list[str]:
    """Mean and largest ``|Δu|`` per step, the steps at a bound of U, the last quarter's
    peak-to-peak of each state."""
    return [
        _per_name(m, "mean_abs_du_per_step", "input_units", 2),
        _per_name(m, "max_abs_du_per_step", "input_units", 2),
        _per_name(m, "share_of_steps_at_U_bound", "input_units", 1, share=True),
        _per_name(m, "tail_peak_to_peak_mean", "state_units", 3),
    ]


def movement_table(entries: list[tuple[str, object]], first: str, caption: str) -> Table:
    """One row per ``(name, movement digest)``: the input movement and settling beside a
    study's counts; column ``first`` names the controller or arm."""
    rows = [[name, *_movement_cells(m)] for name, m in entries] or [["–"] * 5]
    return Table([first, "mean |Δu| per step", "largest |Δu| per step", "steps at a bound of U",
                  "state peak to peak, last quarter"], rows, caption)  # fmt: skip


def table2(ctx: Context) -> list[Block]:
    """Paper Table 2 beside ours: every run's failure rate, then mean, best and worst."""
    d = ctx.data("offline-training")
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
    cap = (f"Paper Table 2 ({len(paper)} runs × {PAPER['table2.episodes'].value:,} episodes, "
           f"{PAPER['table2.n_test'].value:,} test states) beside ours "
           f"({ctx.behind_offline(d) or 'not run'}); failure rate %.")  # fmt: skip
    return [Table(["run", "paper %", "ours %", "our seed"], rows, cap)]


def table3(ctx: Context) -> list[Block]:
    """Paper Table 3 beside ours: failure rate with and without CIS per training size."""
    d = ctx.data("sampling-efficiency")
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
            fmt_count(dig(r, "episodes")) if r is not NR else "–",
            fmt_pm(dig(r, "with_cis_mean"), dig(r, "with_cis_std")) if r is not NR else "–",
            fmt_pm(dig(r, "without_cis_mean"), dig(r, "without_cis_std"))
            if r is not NR else "–",
            (f"{fmt_count(lower)} of {fmt_count(dig(d, 'config', 'runs'))}"
             if r is not NR else "–"),
        ])  # fmt: skip
    cap = (f"Paper Table 3 beside ours ({ctx.behind_offline(d) or 'not run'}); failure "
           "rate %, ours mean ± std over the runs.")  # fmt: skip
    return [Table(["paper episodes", "paper with CIS", "paper without CIS", "our episodes",
                   "ours with CIS", "ours without CIS", "runs with CIS lower"],
                  rows, cap)]  # fmt: skip


def table_online(ctx: Context) -> list[Block]:
    """Sec. 5.5's counts of the online run and the agent before and after retraining."""
    d = ctx.data("online-stability")
    on, fr = dig(d, "online"), dig(d, "failure_rate_percent")
    P = PAPER
    rows = [
        ["online episodes", f"{P['online.episodes'].value:,}", fmt_count(dig(on, "episodes"))],
        ["episodes that left R", str(P["online.left_R"].value),
         fmt_count(dig(on, "episodes_left_R"))],
        ["of which hard starts (first; the offline agent alone fails there)", "0 (uniform)",
         fmt_count(dig(on, "hard_starts", "found"))],
        ["steps", "2,000,000", fmt_count(dig(on, "steps"))],
        ["unsafe proposals", "not reported", fmt_count(dig(on, "unsafe_proposals"))],
        ["resolved by retraining", "not reported", fmt_count(dig(on, "resolved_by_retraining"))],
        ["backup controller / backup table", "not reported",
         f"{fmt_count(dig(on, 'backup_controller'))} / {fmt_count(dig(on, 'backup_table'))}"],
        ["failure rate before online training", fmt(P["online.offline_failure"].value, 2, "%"),
         fmt(dig(fr, "offline"), 2, "%")],
        ["failure rate after online training",
         fmt(P["online.retrained_failure"].value, 2, "%"), fmt(dig(fr, "retrained"), 2, "%")],
        ["test states", f"{P['table2.n_test'].value:,}", fmt_count(dig(fr, "n_test"))],
        ["time per safe step", "not reported", fmt_time(dig(on, "mean_seconds_safe_step"))],
        ["time per retraining step", "not reported",
         "none (no unsafe proposal)" if as_number(dig(on, "unsafe_proposals")) == 0
         else fmt_time(dig(on, "mean_seconds_unsafe_step"))],
    ]  # fmt: skip
    mv = dig(d, "movement")
    for what, key in (
        ("supervised online episodes", "online"),
        ("offline agent alone, test episodes that stay in R", "test_offline"),
        ("retrained agent alone, test episodes that stay in R", "test_retrained"),
        ("offline agent, figure runs", "figure_offline"),
        ("retrained agent, figure runs", "figure_retrained"),
    ):
        if key.endswith("_retrained") and dig(d, "learns") is False:
            continue
        m = dig(mv, key)
        rows += [
            [f"mean |Δu| per step, {what}", "not reported",
             _per_name(m, "mean_abs_du_per_step", "input_units", 2)],
            [f"steps at a bound of U, {what}", "not reported",
             _per_name(m, "share_of_steps_at_U_bound", "input_units", 1, share=True)],
        ]  # fmt: skip
    if d is None:
        rows = [[r[0], r[1], "–"] for r in rows]
    return [Table(["Sec. 5.5 (CIS, nominal plant)", "paper", "ours"], rows,
                  "Online stability: counts of the online run and the agent "
                  "before/after.")]  # fmt: skip


def table_robust(ctx: Context) -> list[Block]:
    """Sec. 6.2: one row per robust arm (check, disturbance) with its exits and counts."""
    d = ctx.data("online-robust")
    arms = dig(d, "arms")
    n_paper = PAPER["online.episodes"].value
    nominal = PAPER["robust.nominal_left"].value
    paper_left = {
        "milp-uniform": f"{PAPER['robust.milp_left'].value} of {n_paper:,}",
        "nominal-uniform": f"{round(nominal / 100 * n_paper)} of {n_paper:,} ({nominal:.2f}%)",
    }
    rows = []
    for name, a in arms.items() if isinstance(arms, dict) else []:
        rows.append([
            str(dig(a, "check")), GUARANTEES.get(str(dig(a, "check")), "–"),
            str(dig(a, "disturbance")), fmt_count(dig(a, "episodes")),
            fmt_count(dig(a, "episodes_left_R_r")), paper_left.get(name, "–"),
            fmt_count(dig(a, "unsafe_proposals")), fmt_count(dig(a, "resolved_by_retraining")),
            f"{fmt_count(dig(a, 'backup_controller'))} / {fmt_count(dig(a, 'backup_table'))}",
            fmt_time(dig(a, "mean_seconds_safe_step")),
        ])  # fmt: skip
    if not rows:
        rows = [["–"] * 10]
    rd = ctx.data("robust-agent")
    cap = (
        "Online under disturbance (Sec. 6.2): one arm per (check, disturbance), all from the "
        "same RCIS agent (offline failure rate "
        f"{fmt(dig(rd, 'failure_rate_percent', 'mean'), 2, '%')}"
        f" on R_r; paper {fmt(PAPER['robust.rcis_agent_failure'].value, 2, '%')}) and the same "
        "initial states and disturbance draws."
    )
    entries = [(name, dig(a, "movement")) for name, a in
               (arms.items() if isinstance(arms, dict) else [])]  # fmt: skip
    return [Table(["check", "what it is", "disturbance", "episodes", "left R_r",
                   "paper left R_r",
                   "unsafe proposals", "resolved by retraining", "backup ctrl / table",
                   "time per safe step"], rows, cap),
            movement_table(entries, "arm", "Input movement and settling per arm (not in the "
                           "paper): the applied inputs' step-to-step change (U's units), the "
                           "share of steps at a bound of U, the states' peak to peak in the "
                           "last quarter of an episode (mean over episodes).")]  # fmt: skip


def table_timing(ctx: Context) -> list[Block]:
    """Sec. 6.3: the time of one check and one update per check kind."""
    d = ctx.data("timing")
    checks = dig(d, "checks")
    paper = {"milp": (PAPER["timing.milp"].value, PAPER["timing.update"].value)}
    rows = []
    for name, c in checks.items() if isinstance(checks, dict) else []:
        p = paper.get(name)
        rows.append([
            name, fmt_time(dig(c, "check", "median")), fmt_time(dig(c, "check", "p95")),
            fmt_time(dig(c, "update", "median")), fmt_time(dig(c, "update", "max")),
            f"{fmt_time(p[0])} / {fmt_time(p[1])}" if p else "–",
            f"{fmt_count(dig(c, 'accepted'))} / "
            f"{fmt_count(dig(c, 'accepted_where_sound_rejects'))}",
        ])  # fmt: skip
    if not rows:
        rows = [["–"] * 7]
    diff = dig(checks, "milp", "max_abs_margin_diff_vs_closed_form")
    cap = (
        "Time usage (Sec. 6.3): per check and per online update of 10 tuples; the paper's "
        f"sampling time is {PAPER['timing.dt'].value:g} s. MILP vs closed form: largest margin "
        "difference "
        f"{fmt(diff, 1) if as_number(diff) is None else f'{as_number(diff):.1e}'}, decisions that "
        f"differ {fmt_count(dig(checks, 'milp', 'decisions_differ'))}."
    )
    cap += (
        f" Last column: of the {fmt_count(dig(d, 'config', 'samples'))} timed (x, u), those each "
        "check accepts / of them, those the sound check rejects (the linearized checks' "
        "optimistic decisions, as measured)."
    )
    return [Table(["check", "check median", "check p95", "update median", "update max",
                   "paper check / update", "accepted / sound rejects"], rows,
                  cap)]  # fmt: skip


def table4(ctx: Context) -> list[Block]:
    """Paper Table 4 beside ours: L_e per controller, exits and zone statistics."""
    d = ctx.data("objectives")
    ctrl = dig(d, "controllers")
    rows = []
    paper = PAPER["table4"].value
    for name, c in ctrl.items() if isinstance(ctrl, dict) else []:
        settled = dig(c, "settled_mean")
        rows.append([
            name, fmt(paper[name], 0) if name in paper else "– (beyond the paper)",
            fmt_pm(dig(c, "L_e_mean"), dig(c, "L_e_std"), 0),
            f"{fmt_count(dig(c, 'episodes_left_R_r'))} of {fmt_count(dig(c, 'episodes'))}",
            fmt_count(dig(c, "episodes_beating_regular")) if name != "regular" else "–",
            fmt(dig(c, "steps_outside_zone_mean"), 1),
            f"{fmt(dig(settled, 0), 3)}, {fmt(dig(settled, 1), 1)}",
        ])  # fmt: skip
    if not rows:
        rows = [["–"] * 7]
    cap = (f"Paper Table 4 (mean L_e over {PAPER['objectives.episodes'].value:,} online "
           "episodes) beside ours; the economic MPC "
           "rows are beyond the paper.")  # fmt: skip
    entries = [(name, dig(c, "movement")) for name, c in
               (ctrl.items() if isinstance(ctrl, dict) else [])]  # fmt: skip
    return [Table(["controller", "paper mean L_e", "ours mean L_e ± std", "left R_r",
                   "episodes beating regular", "mean steps outside zone",
                   "settles at (c_A, T)"], rows, cap),
            movement_table(entries, "controller", "Input movement and settling per controller "
                           "(not in the paper), on the same episodes as L_e: the applied "
                           "inputs' step-to-step change (U's units), the share of steps at a "
                           "bound of U, the states' peak to peak in the last quarter of an "
                           "episode (mean over episodes).")]  # fmt: skip
