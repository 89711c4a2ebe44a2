"""The summary rows: one per number or claim of the paper, ours beside it with a verdict, study by
study (each function adds the rows of one study to the :class:`~studies.report.context.Context`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from studies.paper import PAPER
from studies.report.context import Context, preset_of
from studies.report.document import Row
from studies.report.fields import NOT_RECORDED, NR, as_number, dig, fmt, fmt_count, fmt_pm, fmt_time
from studies.report.verdicts import (
    verdict_binomial,
    verdict_claim,
    verdict_close,
    verdict_mean_rate,
    verdict_relative,
    verdict_time,
    verdict_zero,
)

__all__ = [
    "rows_objectives",
    "rows_offline",
    "rows_online",
    "rows_robust",
    "rows_sampling",
    "rows_steady_state",
    "rows_timing",
]


def rows_offline(ctx: Context) -> None:
    """Table 2's mean, best and worst failure rate (with CIS)."""
    d = ctx.data("offline-training")
    fr = dig(d, "failure_rate_percent")
    behind = ctx.behind_offline(d)
    n = len(dig(fr, "per_run") or []) or dig(d, "config", "runs")
    ep = dig(d, "config", "ppo", "episodes")
    paper_ep = PAPER["table2.episodes"].value
    note = (
        ""
        if as_number(ep) in (None, float(paper_ep))
        else f"ours after {fmt_count(ep)} episodes, not {paper_ep:,}"
    )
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
        ctx.add("offline-training", Row(p.where, f"offline failure rate with CIS, {name}",
                                        fmt(p.value, 2, "%"), ours, behind, verdict, rule,
                                        note))  # fmt: skip


def rows_sampling(ctx: Context) -> None:
    """Table 3's failure rates with and without CIS per size, its claim, and Sec. 6.1's rate
    without (R)CIS."""
    d = ctx.data("sampling-efficiency")
    table = dig(d, "table")
    paper = PAPER["table3"].value
    behind = ctx.behind_offline(d)
    runs = dig(d, "config", "runs")
    for i, (size, (p_with, p_without)) in enumerate(paper.items()):
        row = dig(table, i) if isinstance(table, list) else NR
        ep = dig(row, "episodes")
        label = (
            f"{size:,}"
            if as_number(ep) in (None, float(size))
            else f"{fmt_count(ep)} (paper {size:,})"
        )
        for mode, p in (("with_cis", p_with), ("without_cis", p_without)):
            mean, std = dig(row, f"{mode}_mean"), dig(row, f"{mode}_std")
            ours = fmt_pm(mean, std, 2, "%")
            what = "with CIS" if mode == "with_cis" else "without CIS"
            verdict = verdict_mean_rate(mean, std, runs, p)
            if d is not None and row is NR:
                ours, verdict = "not in this preset", "not in this preset"
            ctx.add("sampling-efficiency", Row(
                "Table 3", f"failure rate {what}, {label} episodes", fmt(p, 2, "%"), ours,
                behind, verdict, "mean-rate"))  # fmt: skip
    holds = dig(d, "with_cis_lower_at_every_size")
    ctx.add("sampling-efficiency", Row(
        "Table 3, Sec. 5.4", "with CIS lower than without at every size", "yes",
        {True: "yes", False: "no"}.get(holds, NOT_RECORDED) if isinstance(holds, bool)
        else NOT_RECORDED, behind, verdict_claim(holds), "claim"))  # fmt: skip
    p = PAPER["robust.without_rcis_failure"]
    row0 = dig(table, 0) if isinstance(table, list) else NR
    mean, std = dig(row0, "without_cis_mean"), dig(row0, "without_cis_std")
    ctx.add("sampling-efficiency", Row(
        p.where, f"failure rate without (R)CIS, {fmt_count(dig(row0, 'episodes'))} episodes",
        fmt(p.value, 2, "%"),
        fmt_pm(mean, std, 2, "%"), behind,
        verdict_mean_rate(mean, std, runs, p.value), "mean-rate",
        "the paper: training without RCIS is training without CIS; ours is the same run as "
        "Table 3's first row"))  # fmt: skip


def rows_online(ctx: Context) -> None:
    """Sec. 5.5: online exits from the CIS, run 1's failure rate before and after retraining."""
    d = ctx.data("online-stability")
    on = dig(d, "online")
    fr = dig(d, "failure_rate_percent")
    n_test = dig(fr, "n_test")
    episodes = dig(on, "episodes")
    behind = (
        f"{preset_of(d, ctx.preset)}: {fmt_count(episodes)} online episodes × "
        f"{fmt_count(dig(d, 'config', 'episode_steps'))} steps; {fmt_count(n_test)} test states"
        if d is not None
        else ""
    )
    p = PAPER["online.left_R"]
    ctx.add("online-stability", Row(
        p.where, "online episodes that left the CIS (with supervisor)",
        f"{p.value} of {PAPER['online.episodes'].value:,}",
        f"{fmt_count(dig(on, 'episodes_left_R'))} of {fmt_count(episodes)}", behind,
        verdict_zero(dig(on, "episodes_left_R")), "zero"))  # fmt: skip
    for key, name in (("offline", "offline_failure"), ("retrained", "retrained_failure")):
        p = PAPER[f"online.{name}"]
        ctx.add("online-stability", Row(
            p.where, f"failure rate of run 1, {key} (no supervisor)", fmt(p.value, 2, "%"),
            fmt(dig(fr, key), 2, "%"), behind,
            verdict_binomial(dig(fr, key), n_test, p.value), "binomial"))  # fmt: skip


def rows_robust(ctx: Context) -> None:
    """The RCIS agent's failure rate and the robust arms' exits from R_r (Secs. 6.1-6.2)."""
    n_paper = PAPER["online.episodes"].value
    milp_left = f"{PAPER['robust.milp_left'].value} of {n_paper:,}"
    nominal = PAPER["robust.nominal_left"].value
    nominal_left = f"{nominal:.2f}% ({round(nominal / 100 * n_paper)} of {n_paper:,})"
    d = ctx.data("robust-agent")
    fr = dig(d, "failure_rate_percent")
    p = PAPER["robust.rcis_agent_failure"]
    ctx.add("robust-agent", Row(
        p.where, "failure rate of the RCIS-trained agent (run 1, on R_r)",
        fmt(p.value, 2, "%"), fmt(dig(fr, "mean"), 2, "%"), ctx.behind_offline(d),
        verdict_binomial(dig(fr, "mean"), dig(d, "config", "evaluation", "n_states"),
                         p.value), "binomial"))  # fmt: skip
    d = ctx.data("online-robust")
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
        ours = f"{fmt_count(left)} of {fmt_count(eps)}" if a is not NR else missing
        behind = f"{preset_of(d, ctx.preset)}: {fmt_count(eps)} episodes" if d else ""
        verdict = (
            verdict_of(a) if a is not NR else ("not run" if in_preset else "not in this preset")
        )
        ctx.add("online-robust", Row("Sec. 6.2", quantity, paper, ours, behind, verdict,
                                     rule, note))  # fmt: skip

    arm_row("milp-uniform", "episodes that left R_r, MILP check, uniform w",
            milp_left,
            lambda a: verdict_zero(dig(a, "episodes_left_R_r")), "zero")  # fmt: skip
    arm_row("closed-form-uniform", "episodes that left R_r, closed-form worst case "
            "(the MILP's value in closed form), uniform w",
            f"{milp_left} (MILP)",
            lambda a: verdict_zero(dig(a, "episodes_left_R_r")), "zero",
            "the closed form equals the MILP's optimum (see the timing study), so it runs "
            f"the paper's {n_paper:,} episodes")  # fmt: skip

    def nominal_rate(a: Any) -> str:
        left, eps = as_number(dig(a, "episodes_left_R_r")), as_number(dig(a, "episodes"))
        if left is None or eps is None or eps <= 0:
            return NOT_RECORDED
        return verdict_binomial(100.0 * left / eps, eps, PAPER["robust.nominal_left"].value)

    arm_row("nominal-uniform", "episodes that left R_r, nominal-only check, uniform w",
            nominal_left, nominal_rate, "binomial",
            "how often a nominal check fails depends on the agent's margin to the set "
            "boundary; the claim that it is not enough is the next row")  # fmt: skip

    def some_left(a: Any) -> str:
        left = as_number(dig(a, "episodes_left_R_r"))
        return NOT_RECORDED if left is None else verdict_claim(left > 0)

    arm_row("nominal-uniform", "a nominal-only check is not enough (some episode leaves R_r)",
            "yes", some_left, "claim")  # fmt: skip


def rows_timing(ctx: Context) -> None:
    """Sec. 6.3: the MILP check and update times, and whether every update fits in dt."""
    d = ctx.data("timing")
    checks = dig(d, "checks")
    behind = (
        f"{preset_of(d, ctx.preset)}: {fmt_count(dig(d, 'config', 'samples'))} "
        f"checks, {fmt_count(dig(d, 'config', 'updates'))} updates; "
        f"{fmt_count(dig(d, 'machine', 'cores'))} cores"
        if d is not None
        else ""
    )
    for key, what, part in (("timing.milp", "one MILP check (median)", "check"),
                            ("timing.update", "one online update of 10 tuples, MILP "
                             "(median)", "update")):  # fmt: skip
        p = PAPER[key]
        v = dig(checks, "milp", part, "median")
        ctx.add("timing", Row(p.where, what, fmt_time(p.value), fmt_time(v), behind,
                              verdict_time(v, p.value), "time",
                              "Pyomo + HiGHS (persistent) here, Pyomo + Gurobi in the "
                              "paper; other CPU"))  # fmt: skip
    worst = [as_number(dig(checks, k, "update", "max")) for k in (checks or {})]
    worst_f = [w for w in worst if w is not None]
    holds: Any = max(worst_f) < PAPER["timing.dt"].value if worst_f else NR
    dt, update = PAPER["timing.dt"].value, PAPER["timing.update"].value
    ctx.add("timing", Row("Sec. 6.3", f"every update fits in the {dt:g} s sampling time",
                          f"yes ({update:g} s per update)",
                          ("yes" if holds else "no") + f" (slowest {fmt_time(max(worst_f))})"
                          if worst_f else NOT_RECORDED,
                          behind, verdict_claim(holds), "claim"))  # fmt: skip


def rows_objectives(ctx: Context) -> None:
    """Table 4's L_e per agent, its ordering and claims, exits from R_r and Fig. 9's L_e."""
    n_paper = PAPER["objectives.episodes"].value
    d = ctx.data("objectives")
    ctrl = dig(d, "controllers")
    eps = dig(ctrl, "regular", "episodes")
    behind = (
        f"{preset_of(d, ctx.preset)}: {fmt_count(eps)} episodes × "
        f"{fmt_count(dig(d, 'config', 'episode_steps'))} steps; agents trained "
        f"{fmt_count(dig(d, 'config', 'ppo', 'episodes'))} episodes"
        if d is not None
        else ""
    )
    for name, p in PAPER["table4"].value.items():
        v = dig(ctrl, name, "L_e_mean")
        ours = fmt_pm(v, dig(ctrl, name, "L_e_std"), 0)
        ctx.add("objectives", Row("Table 4", f"mean L_e, {name} agent", fmt(p, 0), ours,
                                  behind, verdict_relative(v, p), "relative"))  # fmt: skip
    means = [as_number(dig(ctrl, k, "L_e_mean")) for k in ("regular", "economic", "economic-zone")]
    order: Any = (means[0] < means[1] < means[2]) if None not in means else NR  # type: ignore[operator]
    ctx.add("objectives", Row("Table 4", "ordering regular < economic < economic-zone",
                              "yes", {True: "yes", False: "no"}.get(order, NOT_RECORDED),
                              behind, verdict_claim(order), "claim"))  # fmt: skip
    for name in ("economic", "economic-zone"):
        beat, n = dig(ctrl, name, "episodes_beating_regular"), dig(ctrl, name, "episodes")
        holds: Any = (as_number(beat) == as_number(n)) if as_number(beat) is not None else NR
        ctx.add("objectives", Row(
            "Sec. 6.4", f"{name} agent beats regular in every paired episode",
            f"yes ({n_paper:,} of {n_paper:,})", f"{fmt_count(beat)} of {fmt_count(n)}", behind,
            verdict_claim(holds), "claim"))  # fmt: skip
    left = [as_number(dig(ctrl, k, "episodes_left_R_r")) for k in ("regular", "economic",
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
    ctx.add("objectives", Row("Sec. 6.4", "episodes of the three agents that left R_r",
                              f"0 (all {n_paper:,} inside)", fmt_count(total), behind,
                              verdict_zero(total), "zero", how))  # fmt: skip
    fig9 = dig(d, "fig9")
    for name, p in PAPER["fig9"].value.items():
        v = dig(fig9, f"{name} agent", "L_e")
        ctx.add("objectives", Row(
            "Sec. 6.4, Fig. 9", f"L_e of the {name} agent from the Fig. 9 state", fmt(p, 0),
            fmt(v, 0), behind, verdict_relative(v, p), "relative",
            "one episode from one initial state; ours starts from our own state"))  # fmt: skip


def rows_steady_state(ctx: Context) -> None:
    """The economic optimum over the CIS and the RCIS polytope (Sec. 6.4, eq. ss_opt)."""
    d = ctx.data("sets")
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
        ctx.add("sets", Row(
            "Sec. 6.4, eq. (ss_opt)", f"economic optimum over the {name.upper()} polytope",
            f"x_s = [{p['x'][0]}, {p['x'][1]}], u_s = {p['u'][0]}", ours,
            f"sets preset {dig(d, 'preset')}" if d else "",
            verdict_close(vals, [*p["x"], *p["u"]], ranges), "close",
            "the paper states the optimum over its CIS constraint; ours is over our "
            "certified polytope"))  # fmt: skip
