"""The verdicts of the summary rows and the rules that give them (ours against the paper's).

:data:`RULES` states every rule in words (the report lists them); each ``verdict_*`` function
applies one. :data:`GUARANTEES` says what each check's verdict means in the robust tables.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from studies.report.fields import NOT_RECORDED, as_number

__all__ = [
    "GUARANTEES",
    "RULES",
    "VERDICTS",
    "verdict_binomial",
    "verdict_claim",
    "verdict_close",
    "verdict_mean_rate",
    "verdict_relative",
    "verdict_time",
    "verdict_zero",
    "wilson",
]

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
    m, s, n = as_number(mean), as_number(std), as_number(runs)
    if m is None:
        return NOT_RECORDED
    d = 0.5
    if s is not None and n is not None and n >= 1:
        d = max(d, 2.0 * s / math.sqrt(n))
    if abs(m - paper) <= d:
        return "reproduced"
    return "better" if m < paper else "worse"


def verdict_binomial(percent: Any, n: Any, paper_percent: float) -> str:
    p, N = as_number(percent), as_number(n)
    if p is None or N is None or N <= 0:
        return NOT_RECORDED
    lo, hi = wilson(round(p / 100.0 * N), N)
    target = paper_percent / 100.0
    if lo <= target <= hi:
        return "reproduced"
    return "better" if hi < target else "worse"


def verdict_zero(count: Any) -> str:
    c = as_number(count)
    if c is None:
        return NOT_RECORDED
    return "reproduced" if c == 0 else "worse"


def verdict_claim(holds: Any) -> str:
    if not isinstance(holds, bool):
        return NOT_RECORDED
    return "reproduced" if holds else "worse"


def verdict_relative(ours: Any, paper: float, rel: float = 0.01) -> str:
    x = as_number(ours)
    if x is None:
        return NOT_RECORDED
    if abs(x - paper) <= rel * abs(paper):
        return "reproduced"
    return "better" if x > paper else "worse"


def verdict_time(ours: Any, paper: float) -> str:
    x = as_number(ours)
    if x is None:
        return NOT_RECORDED
    if paper / 2 <= x <= 2 * paper:
        return "reproduced"
    return "better" if x < paper / 2 else "worse"


def verdict_close(ours: Sequence[Any], paper: Sequence[float], ranges: Sequence[float]) -> str:
    xs = [as_number(v) for v in ours]
    if not xs or any(x is None for x in xs) or len(xs) != len(paper):
        return NOT_RECORDED
    ok = all(abs(x - p) <= 0.01 * r for x, p, r in zip(xs, paper, ranges, strict=True))  # type: ignore[operator]
    return "reproduced" if ok else "differs"
