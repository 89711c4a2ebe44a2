"""The input movement beside each study's counts in the report: only lines added, "not recorded"
for a results file without it."""

from __future__ import annotations

import json
from pathlib import Path

from studies import report as rp
from tests.studies.test_report import _tree, _write


def _digest(du: float, share: float) -> dict:
    return {
        "episodes": 4,
        "mean_abs_du_per_step": {"Tc": du},
        "max_abs_du_per_step": {"Tc": 30.0},
        "share_of_steps_at_U_bound": {"Tc": share},
        "tail_peak_to_peak_mean": {"cA": 0.012, "T": 4.5},
        "input_units": {"Tc": "K"},
        "state_units": {"cA": "mol/L", "T": "K"},
    }


def _edit(root: Path, study: str, change) -> None:
    f = root / study / "quick" / "results.json"
    data = json.loads(f.read_text(encoding="utf-8"))
    change(data)
    _write(f, data)


def test_movement_rows_are_added_lines_only(tmp_path: Path) -> None:
    root = _tree(tmp_path / "results")
    before = (rp.main("quick", root, tmp_path / "a") / "report.md").read_text(encoding="utf-8")
    for line in (
        "| mean |Δu| per step, supervised online episodes | not reported | not recorded |",
        "| steps at a bound of U, offline agent, figure runs | not reported | not recorded |",
        "| mean |Δu| per step, offline agent alone, test episodes that stay in R | not reported "
        "| not recorded |",
    ):
        assert line.replace("|Δu|", "\\|Δu\\|") in before
    assert "| regular | not recorded | not recorded | not recorded | not recorded |" in before
    assert "| nominal-uniform | not recorded | not recorded |" in before

    def online(d: dict) -> None:
        d["movement"] = {"online": _digest(27.93, 0.9), "figure_offline": _digest(28.1, 0.95),
                         "figure_retrained": _digest(3.25, 0.05),
                         "test_offline": _digest(26.5, 0.85)}  # fmt: skip

    def robust(d: dict) -> None:
        for a in d["arms"].values():
            a["movement"] = _digest(12.5, 0.4)

    def objectives(d: dict) -> None:
        for c in d["controllers"].values():
            c["movement"] = _digest(1.75, 0.0)

    _edit(root, "online-stability", online)
    _edit(root, "online-robust", robust)
    _edit(root, "objectives", objectives)
    after = (rp.main("quick", root, tmp_path / "b") / "report.md").read_text(encoding="utf-8")
    old, new = before.splitlines(), after.splitlines()
    changed = [o for o in old if "Δu" in o or "bound of U" in o or "not recorded | not" in o]
    it = iter(new)  # every other line of the first report is in the second, in order
    assert all(any(n == o for n in it) for o in old if o not in changed)
    du = "| mean \\|Δu\\| per step"
    assert f"{du}, supervised online episodes | not reported | Tc 27.93 K |" in new
    assert "| steps at a bound of U, retrained agent, figure runs | not reported | Tc 5.0% |" in new
    assert (
        f"{du}, offline agent alone, test episodes that stay in R | not reported | Tc 26.50 K |"
        in new
    )
    assert (
        f"{du}, retrained agent alone, test episodes that stay in R | not reported | not recorded |"
        in new
    )
    assert "| regular | Tc 1.75 K | Tc 30.00 K | Tc 0.0% | cA 0.012 mol/L, T 4.500 K |" in new
    tail = "cA 0.012 mol/L, T 4.500 K |"
    assert f"| milp-uniform | Tc 12.50 K | Tc 30.00 K | Tc 40.0% | {tail}" in new
    assert len(new) == len(old)  # the same lines, their values filled in
