"""Reading a field of a results file defensively, and writing a value for a table.

:func:`dig` walks a nested results file and gives :data:`NR` ("not recorded") for any step that
is missing or of the wrong type, so a file of an older schema shows "not recorded" where it lacks
a field; the ``fmt_*`` functions write a value (or :data:`NR`) as a table cell.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

__all__ = [
    "NOT_RECORDED",
    "NR",
    "as_number",
    "dig",
    "fmt",
    "fmt_count",
    "fmt_digest",
    "fmt_fraction",
    "fmt_named",
    "fmt_pm",
    "fmt_runs",
    "fmt_time",
]


class _NotRecorded:
    """A field the results file does not have (an older schema, or a study that did not run)."""

    def __repr__(self) -> str:
        return "not recorded"

    def __bool__(self) -> bool:
        return False


NR = _NotRecorded()
NOT_RECORDED = "not recorded"


def dig(data: Any, *keys: Any) -> Any:
    """``data[k0][k1]...``, or :data:`NR` if any step is missing or of the wrong type."""
    cur = data
    for k in keys:
        if isinstance(cur, dict):
            if k in cur:
                cur = cur[k]
            elif str(k) in cur:
                cur = cur[str(k)]
            else:
                return NR
        elif isinstance(cur, list) and isinstance(k, int) and -len(cur) <= k < len(cur):
            cur = cur[k]
        else:
            return NR
    return cur


def as_number(v: Any) -> float | None:
    """``v`` as a float if it is a finite number (not a bool), else ``None``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        return None
    return float(v)


def fmt(v: Any, digits: int = 2, unit: str = "") -> str:
    """A number for a table: fixed ``digits``, thousands separators, ``not recorded`` for NR."""
    x = as_number(v)
    if x is None:
        return NOT_RECORDED if v is NR or v is None else str(v)
    text = f"{x:,.0f}" if digits == 0 else f"{x:,.{digits}f}"
    return f"{text} {unit}".rstrip() if unit and unit != "%" else text + ("%" if unit else "")


def fmt_pm(mean: Any, std: Any, digits: int = 2, unit: str = "") -> str:
    """``mean ± std`` (``mean`` alone if the std is not recorded; "not recorded" without mean)."""
    if as_number(mean) is None:
        return NOT_RECORDED
    text = fmt(mean, digits, unit)
    return text + (f" ± {fmt(std, digits)}" if as_number(std) is not None else "")


def fmt_time(seconds: Any) -> str:
    """A duration in s, ms or µs (``not recorded`` if not a number)."""
    x = as_number(seconds)
    if x is None:
        return NOT_RECORDED
    if x >= 1.0:
        return f"{x:.2f} s"
    if x >= 1e-3:
        return f"{1e3 * x:.2f} ms"
    return f"{1e6 * x:.1f} µs"


def fmt_count(v: Any) -> str:
    """A count with thousands separators (``not recorded`` if not a number)."""
    x = as_number(v)
    return NOT_RECORDED if x is None else f"{x:,.0f}"


def fmt_named(names: Sequence[str], units: Sequence[str]) -> str:
    """``name (unit), ...``."""
    return ", ".join(f"{n} ({u})" for n, u in zip(names, units, strict=True))


def fmt_digest(digest: Any) -> str:
    """A hex digest shortened to its first 16 digits, as code."""
    return f"`{str(digest)[:16]}…`" if isinstance(digest, str) and digest else NOT_RECORDED


def fmt_fraction(fraction: Any) -> str:
    """A fraction of 1 as a percentage with one decimal."""
    x = as_number(fraction)
    return NOT_RECORDED if x is None else f"{100 * x:.1f}%"


def fmt_runs(v: Any) -> str:
    """``N run`` or ``N runs``."""
    return f"{fmt_count(v)} run" + ("" if as_number(v) == 1 else "s")
