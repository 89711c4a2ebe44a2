"""``plantsim report`` and ``plantsim run-all``: built from small synthetic results trees.

The results files follow the schemas the studies write (the fields the report reads); nothing is
trained or simulated here, and run-all's stages are stand-ins that record their calls.
"""

from __future__ import annotations

import html
import json
import struct
import zlib
from dataclasses import dataclass
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

from plantsim.io import seal
from studies import report as rp
from studies.paper import PAPER
from studies.report import document, fields, loading, render, sections, verdicts
from studies.run_all import Stage, build_stages, run_all
from studies.stages import STAGE_NAMES, stage_commands
from studies.study import Study


# -- a synthetic results tree ---------------------------------------------------------------------
def _png(path: Path) -> None:
    """A valid 1×1 PNG (no matplotlib needed)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    raw = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", 1, 1, 8, 2, 0, 0, 0))
    raw += chunk(b"IDAT", zlib.compress(b"\x00\xff\x00\x00")) + chunk(b"IEND", b"")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(raw)


def _write(path: Path, obj: Any) -> None:
    """A results file as the studies write it: ``results.json`` / ``summary.json`` sealed with
    their content hash (:func:`plantsim.io.seal`), other files as given."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.name in ("results.json", "summary.json"):
        obj = seal(obj)
    path.write_text(json.dumps(obj), encoding="utf-8")


def _tree(root: Path, preset: str = "quick") -> Path:
    """Every study's results (the schema's fields the report reads) and every figure."""
    cis, rcis = root / "sets" / "cis.json", root / "sets" / "rcis.json"
    for f in (cis, rcis):
        _write(f, {"plant": "cstr", "polytope": {"A": [[1.0, 0.0]], "b": [1.0]}})
    sha = {f.name: __import__("hashlib").sha256(f.read_bytes()).hexdigest() for f in (cis, rcis)}
    ss = {"x": [0.4129, 355.0], "u": [298.68]}
    stats = {"inner_fraction_of_X": 0.469, "polytope_fraction_of_inner": 0.914}
    _write(root / "sets" / "summary.json", {
        "preset": "default",
        "sets": {"cis": {"file": str(cis), "config_hash": "ab" * 32, "status": "reused",
                         "stats": stats},
                 "rcis": {"file": str(rcis), "config_hash": "cd" * 32, "status": "reused",
                          "stats": stats}},
        "steady_state": {"cis": ss, "rcis": ss},
    })  # fmt: skip
    _write(root / "sets" / "config.json", {"preset": "default", "params": {"q": 100.0}})
    _png(root / "sets" / "sets.png")
    ppo = {"episodes": 1000}
    ev = {"n_states": 1000}
    off = root / "offline-training" / preset
    _write(off / "results.json", {
        "study": "offline-training",
        "config": {"preset": preset, "runs": 2, "ppo": ppo, "evaluation": ev},
        "seeds": [0, 1], "set_file": str(cis), "set_sha256": sha["cis.json"],
        "test_states_sha256": "ee" * 32,
        "failure_rate_percent": {"per_run": [0.5, 1.5], "mean": 1.0, "std": 0.5, "best": 0.5,
                                 "worst": 1.5},
    })  # fmt: skip
    _png(off / "training_score.png")
    se = root / "sampling-efficiency" / preset
    table = [
        {"episodes": e, "with_cis_mean": 1.0, "with_cis_std": 0.2, "without_cis_mean": 20.0,
         "without_cis_std": 1.0, "with_cis_lower": True, "runs_with_cis_lower": 2}
        for e in (1000, 1500, 2000, 2500, 3000)
    ]  # fmt: skip
    _write(se / "results.json", {
        "study": "sampling-efficiency",
        "config": {"preset": preset, "runs": 2, "ppo": {"episodes": 2000}, "evaluation": ev},
        "set_file": str(cis), "set_sha256": sha["cis.json"], "table": table,
        "with_cis_lower_at_every_size": True,
    })  # fmt: skip
    _png(se / "failure_vs_episodes.png")
    on = root / "online-stability" / preset
    _write(on / "results.json", {
        "study": "online-stability",
        "config": {"preset": preset, "episode_steps": 200},
        "set_file": str(cis), "set_sha256": sha["cis.json"],
        "supervisor_check": {"model": {"kind": "fmu", "fmu": str(root / "CSTR.fmu")}},
        "online": {"episodes": 100, "episodes_left_R": 0, "steps": 20000, "unsafe_proposals": 3},
        "failure_rate_percent": {"offline": 2.0, "retrained": 0.0, "n_test": 1000},
    })  # fmt: skip
    (root / "CSTR.fmu").write_bytes(b"not really an FMU")
    for name in ("state_trajectories.png", "input_trajectories.png"):
        _png(on / name)
    ra = root / "robust" / "offline-training" / preset
    _write(ra / "results.json", {
        "study": "offline-training",
        "config": {"preset": preset, "runs": 1, "ppo": ppo, "evaluation": ev},
        "set_file": str(rcis), "set_sha256": sha["rcis.json"],
        "failure_rate_percent": {"per_run": [0.3], "mean": 0.3, "std": 0.0, "best": 0.3,
                                 "worst": 0.3},
    })  # fmt: skip
    _png(ra / "training_score.png")
    orb = root / "online-robust" / preset

    def arm(check: str, dist: str, eps: int, left: int) -> dict[str, Any]:
        return {"check": check, "disturbance": dist, "episodes": eps, "episodes_left_R_r": left,
                "unsafe_proposals": 1, "resolved_by_retraining": 1}  # fmt: skip

    _write(orb / "results.json", {
        "study": "online-robust", "config": {"preset": preset},
        "set_file": str(rcis), "set_sha256": sha["rcis.json"],
        "arms": {"closed-form-uniform": arm("closed-form", "uniform", 20, 0),
                 "nominal-uniform": arm("nominal", "uniform", 20, 1),
                 "milp-uniform": arm("milp", "uniform", 2, 0)},
    })  # fmt: skip
    _png(orb / "exits.png")
    tm = root / "timing" / preset
    stat = {"median": 0.004, "p95": 0.008, "max": 0.009, "n": 40}
    _write(tm / "results.json", {
        "study": "timing", "config": {"preset": preset, "samples": 40, "updates": 10},
        "set_file": str(rcis), "set_sha256": sha["rcis.json"],
        "checks": {"milp": {"check": stat, "update": {**stat, "median": 0.03, "max": 0.07},
                            "max_abs_margin_diff_vs_closed_form": 1e-15, "decisions_differ": 0}},
        "machine": {"cores": 2},
    })  # fmt: skip
    _png(tm / "timing.png")
    ob = root / "objectives" / preset

    def ctrl(le: float, beat: int | None) -> dict[str, Any]:
        c = {"episodes": 10, "episodes_left_R_r": 0, "L_e_mean": le, "L_e_std": 100.0,
             "settled_mean": [0.5, 350.0], "training": {"policy_digest": "ff" * 32}}  # fmt: skip
        return c if beat is None else {**c, "episodes_beating_regular": beat}

    _write(ob / "results.json", {
        "study": "objectives",
        "config": {"preset": preset, "episode_steps": 200, "ppo": {"episodes": 200}},
        "set_file": str(rcis), "set_sha256": sha["rcis.json"],
        "controllers": {"regular": ctrl(960_000.0, None), "economic": ctrl(990_000.0, 10),
                        "economic-zone": ctrl(997_000.0, 10)},
        "fig9": {"economic agent": {"L_e": 998_000.0}, "economic-zone agent": {"L_e": 1.2e6}},
    })  # fmt: skip
    _png(ob / "fig9_states.png")
    return root


class _Checker(HTMLParser):
    """Collects tags and checks that every opened non-void tag is closed in order."""

    VOID = {"meta", "img", "br", "hr", "link", "input"}

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.tags: list[str] = []
        self.images: list[str] = []
        self.errors: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append(tag)
        if tag == "img":
            self.images.append(dict(attrs).get("src") or "")
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag: str) -> None:
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"</{tag}> closes {self.stack[-1:] or 'nothing'}")
        else:
            self.stack.pop()


def _row(rep: rp.Report, quantity: str) -> document.Row:
    found = [r for r in rep.rows if quantity in r.quantity]
    assert found, f"no summary row with {quantity!r}"
    return found[0]


# -- the report -----------------------------------------------------------------------------------
def test_report_has_every_section_table_and_figure(tmp_path: Path) -> None:
    root = _tree(tmp_path / "results")
    out = rp.main("quick", root, tmp_path / "out")
    md = (out / "report.md").read_text(encoding="utf-8")
    page = html.unescape((out / "report.html").read_text(encoding="utf-8"))
    for heading in ("Summary: the paper's results and ours", "Verdict rules", "Table 2",
                    "Table 3", "Sec. 5.5", "Sec. 6.1–6.2", "Sec. 6.3", "Table 4", "Figures",
                    "How each number was made"):  # fmt: skip
        assert heading in md and heading in page, heading
    for f in rp.FIGURES:
        assert f"Fig. {f.number}" in md
    assert "Studies not run" not in md and "Problems found" not in md
    rep = rp.build_report(root, "quick")
    counts = rep.verdict_counts()
    assert counts["not run"] == 0 and counts["not recorded"] == 0
    assert sum(counts.values()) == len(rep.rows) >= 30
    # the rules give what the numbers say
    assert _row(rep, "offline failure rate with CIS, mean").verdict == "better"  # 1.0 vs 8.42
    assert _row(rep, "online episodes that left the CIS").verdict == "reproduced"
    assert _row(rep, "nominal-only check is not enough").verdict == "reproduced"
    assert _row(rep, "mean L_e, economic-zone agent").verdict == "reproduced"  # 997,000
    assert _row(rep, "mean L_e, regular agent").verdict == "reproduced"  # 960,000: within 1%
    assert _row(rep, "one MILP check").verdict == "better"  # 4 ms vs 200 ms
    assert _row(rep, "economic optimum over the CIS").verdict == "reproduced"
    assert _row(rep, "Fig. 9 state").verdict == "reproduced"
    assert _row(rep, "economic-zone agent from the Fig. 9").verdict == "better"  # 1.2e6
    # provenance: set hashes checked against the files, the FMU hashed now and said so
    assert md.count("matches the file now") == 7
    assert "computed now by the report" in md
    assert "the studies do not record the FMU's hash" in md
    assert json.dumps({"preset": "quick", "runs": 2, "ppo": {"episodes": 1000},
                       "evaluation": {"n_states": 1000}}, indent=1) in md  # fmt: skip


def test_html_is_self_contained_and_well_formed(tmp_path: Path) -> None:
    root = _tree(tmp_path / "results")
    out = rp.main("quick", root, tmp_path / "out")
    page = (out / "report.html").read_text(encoding="utf-8")
    chk = _Checker()
    chk.feed(page)
    assert not chk.errors and chk.stack == [], (chk.errors, chk.stack)
    assert "script" not in chk.tags and "link" not in chk.tags
    assert "<style>" in page
    # every figure is embedded (Fig. 7 shares Fig. 3's PNG) plus the extra ones that exist
    n_paper = len({(f.study, f.file) for f in rp.FIGURES})
    folders = {s.key: s.folder for s in loading.study_sources(root, "quick")}
    extra = [f for sec in (sections.SAMPLING_EFFICIENCY, sections.ONLINE_ROBUST, sections.TIMING,
                           sections.OBJECTIVES) for f in sec.figures]  # fmt: skip
    n_extra = sum((folders[s] / n).is_file() for s, n, _ in extra)
    assert len(chk.images) == n_paper + n_extra
    assert all(src.startswith("data:image/png;base64,iVBORw0KGgo") for src in chk.images)
    # the Markdown links the same PNGs by relative path
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "](../results/sets/sets.png)" in md
    assert 'class="v v-better"' in page and 'class="v v-reproduced"' in page


def test_missing_study_is_not_run_with_its_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    root = _tree(tmp_path / "results")
    (root / "timing" / "quick" / "results.json").unlink()
    rep = rp.build_report(root, "quick")
    rcis = root / "sets" / "rcis.json"
    cmd = f"plantsim study timing --preset quick --set-file {rcis} --out {root}"
    assert rep.missing == {"timing": cmd}
    row = _row(rep, "one MILP check")
    assert row.verdict == "not run" and cmd in row.behind
    md = render.render_markdown(rep.blocks, tmp_path)
    assert "## Studies not run" in md and f"`{cmd}`" in md
    (tmp_path / "out").mkdir()
    # the default root gives the exact commands of `make demo`
    monkeypatch.chdir(tmp_path / "out")  # an empty ./results
    rep = rp.build_report("results", "paper")
    assert rep.missing["timing"] == "plantsim study timing --preset paper"
    assert set(rep.verdict_counts()) >= {"not run"}
    assert rep.verdict_counts()["not run"] == len(rep.rows)


def test_corrupt_results_file_is_named_not_a_crash(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    root = _tree(tmp_path / "results")
    bad = root / "online-robust" / "quick" / "results.json"
    bad.write_text('{"study": "online-robust", "arms": {', encoding="utf-8")  # truncated
    wrong = root / "timing" / "quick" / "results.json"
    wrong.write_text("[1, 2, 3]", encoding="utf-8")  # valid JSON, not a results object
    out = rp.main("quick", root, tmp_path / "out")
    err = capsys.readouterr().err
    assert str(bad) in err and str(wrong) in err
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "## Problems found" in md and str(bad) in md and str(wrong) in md
    rep = rp.build_report(root, "quick")
    assert _row(rep, "MILP check, uniform").verdict == "not run"
    assert rep.missing.keys() == {"online-robust", "timing"}
    assert _row(rep, "offline failure rate with CIS, mean").verdict == "better"  # others stand


def test_field_of_an_older_schema_shows_not_recorded(tmp_path: Path) -> None:
    root = _tree(tmp_path / "results")
    f = root / "sampling-efficiency" / "quick" / "results.json"
    data = json.loads(f.read_text(encoding="utf-8"))
    del data["with_cis_lower_at_every_size"]
    del data["table"][0]["without_cis_std"]
    data["table"][1].pop("with_cis_mean")
    _write(f, data)
    rep = rp.build_report(root, "quick")
    row = _row(rep, "with CIS lower than without at every size")
    assert row.ours == "not recorded" and row.verdict == "not recorded"
    assert _row(rep, "failure rate with CIS, 1,500").ours == "not recorded"
    assert _row(rep, "failure rate without CIS, 1,000").ours == "20.00%"  # std missing: no ±
    assert rep.verdict_counts()["not recorded"] == 2


def test_changed_set_file_is_a_problem(tmp_path: Path) -> None:
    root = _tree(tmp_path / "results")
    (root / "sets" / "rcis.json").write_text('{"plant": "cstr", "changed": true}')
    rep = rp.build_report(root, "quick")
    assert sum("has changed since the study ran" in p for p in rep.problems) == 4


def test_verdict_rules_at_their_boundaries() -> None:
    # mean-rate: d = max(0.5, 2 std / sqrt(n))
    assert verdicts.verdict_mean_rate(8.9, 0.1, 20, 8.42) == "reproduced"  # within 0.5
    assert verdicts.verdict_mean_rate(8.93, 0.1, 20, 8.42) == "worse"
    assert verdicts.verdict_mean_rate(5.0, 5.0, 4, 8.42) == "reproduced"  # d = 5 >= 3.42
    assert verdicts.verdict_mean_rate(4.0, 2.0, 4, 8.42) == "better"  # d = 2 < 4.42
    # binomial: 0 of 10,000 has a Wilson interval reaching 0.038%: the paper's 0.02% is inside
    lo, hi = verdicts.wilson(0, 10_000)
    assert lo == 0.0 and 3.7e-4 < hi < 3.9e-4
    assert verdicts.verdict_binomial(0.0, 10_000, 0.02) == "reproduced"
    assert verdicts.verdict_binomial(0.0, 10_000, 0.05) == "better"
    assert verdicts.verdict_binomial(1.46, 10_000, 7.91) == "better"
    assert verdicts.verdict_binomial(9.0, 10_000, 7.91) == "worse"
    assert verdicts.verdict_zero(0) == "reproduced" and verdicts.verdict_zero(3) == "worse"
    assert verdicts.verdict_claim(True) == "reproduced" and verdicts.verdict_claim(False) == "worse"
    assert verdicts.verdict_claim(fields.NR) == "not recorded"
    assert verdicts.verdict_relative(973_789, 964_148) == "reproduced"  # +1.0%
    assert verdicts.verdict_relative(973_790, 964_148) == "better"
    assert verdicts.verdict_relative(954_000, 964_148) == "worse"
    assert (
        verdicts.verdict_time(0.1, 0.2) == "reproduced"
        and verdicts.verdict_time(0.099, 0.2) == "better"
    )
    assert verdicts.verdict_time(0.41, 0.2) == "worse"
    assert verdicts.verdict_close([0.4129, 355.0, 298.68], [0.41, 354.98, 298.68], [1, 10, 30]) == (
        "reproduced"
    )
    assert verdicts.verdict_close([0.43, 355.0, 298.68], [0.41, 354.98, 298.68], [1, 10, 30]) == (
        "differs"
    )
    assert verdicts.verdict_mean_rate(fields.NR, 1.0, 20, 8.42) == "not recorded"
    assert verdicts.verdict_binomial(fields.NR, 10_000, 8.42) == "not recorded"
    assert verdicts.verdict_binomial(1.0, fields.NR, 8.42) == "not recorded"


def test_dig_reads_defensively() -> None:
    d = {"a": {"b": [1, {"c": 2}], "10000": 5}}
    assert fields.dig(d, "a", "b", 1, "c") == 2
    assert fields.dig(d, "a", 10000) == 5  # JSON keys are strings
    assert fields.dig(d, "a", "b", 5) is fields.NR and fields.dig(d, "x", "y") is fields.NR
    assert fields.dig(None, "a") is fields.NR and fields.dig(d, "a", "b", "c") is fields.NR
    assert fields.fmt(fields.NR) == "not recorded" and fields.fmt(1234.5, 0) == "1,234"


def test_paper_values_agree_with_the_study_modules() -> None:
    """The studies keep copies of the paper's numbers for their printouts: they must agree."""
    from studies import (
        objectives,
        offline_training,
        online_robust,
        online_stability,
        sampling_efficiency,
        sets_study,
        timing,
    )

    P = PAPER
    assert tuple(offline_training.PAPER_TABLE_2) == P["table2.runs"].value
    assert round(sum(P["table2.runs"].value) / 20, 2) == P["table2.mean"].value
    assert min(P["table2.runs"].value) == P["table2.best"].value
    assert max(P["table2.runs"].value) == P["table2.worst"].value
    table3 = {int(k): tuple(v) for k, v in sampling_efficiency.PAPER_TABLE_3.items()}
    assert table3 == P["table3"].value
    assert online_stability.PAPER["offline_failure_percent"] == P["online.offline_failure"].value
    assert (
        online_stability.PAPER["retrained_failure_percent"] == P["online.retrained_failure"].value
    )
    assert online_robust.PAPER["left_R_r_nominal_percent"] == P["robust.nominal_left"].value
    assert online_robust.PAPER["offline_failure_percent_rcis_agent"] == (
        P["robust.rcis_agent_failure"].value
    )
    assert timing.PAPER["seconds_per_milp"] == P["timing.milp"].value
    assert timing.PAPER["seconds_per_update"] == P["timing.update"].value
    assert objectives.PAPER_TABLE_4 == P["table4"].value
    assert objectives.PAPER_FIG_9 == P["fig9"].value
    assert tuple(sets_study.PAPER_STEADY_STATE["x"]) == P["steady_state"].value["x"]


def test_report_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from studies import cli

    root = _tree(tmp_path / "results")
    out = tmp_path / "rep"
    args = ["report", "--preset", "quick", "--out", str(root), "--report-dir", str(out)]
    assert cli.main(args) == 0
    assert (out / "report.md").is_file() and (out / "report.html").is_file()
    assert "report.html" in capsys.readouterr().out
    # --results names the same option as --out; without --report-dir: <out>/report/<preset>
    assert cli.main(["report", "--results", str(root)]) == 0
    assert (root / "report" / "quick" / "report.md").is_file()
    capsys.readouterr()
    # a results root that does not exist: one line, naming it
    missing = tmp_path / "no-such-results"
    assert cli.main(["report", "--out", str(missing)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(missing) in err[0] and "plantsim report: error" in err[0]
    assert not missing.exists()
    with pytest.raises(SystemExit):
        cli.main(["report", "--preset", "huge"])
    assert "invalid choice: 'huge'" in capsys.readouterr().err
    with pytest.raises(ValueError, match="unknown preset 'huge'"):
        rp.build_report(root, "huge")


# -- run-all ---------------------------------------------------------------------------------------
def _fake_stages(calls: list[str], done: set[str], fail: str = "") -> list[Stage]:
    def make(name: str) -> Stage:
        def run() -> None:
            calls.append(name)
            if name == fail:
                raise RuntimeError(f"{name} broke")

        return Stage(name, ("x", name), run, lambda: "results exist" if name in done else None)

    return [make(n) for n in STAGE_NAMES]


def test_run_all_runs_stages_in_order_and_skips_finished_ones() -> None:
    calls: list[str] = []
    lines: list[str] = []
    out = run_all(_fake_stages(calls, {"offline-training", "timing"}), echo=lines.append)
    assert calls == [n for n in STAGE_NAMES if n not in ("offline-training", "timing")]
    assert [o.status for o in out] == ["skipped" if n in ("offline-training", "timing")
                                       else "ran" for n in STAGE_NAMES]  # fmt: skip
    assert len(lines) == len(STAGE_NAMES)
    assert "skipped" in lines[1] and "results exist" in lines[1] and " s " in lines[0]
    calls.clear()
    run_all(_fake_stages(calls, {"timing"}), force=True, echo=lines.append)
    assert calls == list(STAGE_NAMES)


def test_run_all_stops_at_the_failed_stage() -> None:
    calls: list[str] = []
    lines: list[str] = []
    with pytest.raises(RuntimeError, match="online-stability broke"):
        run_all(_fake_stages(calls, set(), fail="online-stability"), echo=lines.append)
    assert calls == list(STAGE_NAMES[: STAGE_NAMES.index("online-stability") + 1])
    assert "FAILED" in lines[-1]


def test_stage_commands_are_make_demos_in_dependency_order(tmp_path: Path) -> None:
    cmds = stage_commands("quick")
    assert list(cmds) == list(STAGE_NAMES)
    assert [" ".join(v) for v in cmds.values()] == [
        "sets compute --robust",
        "study offline-training --preset quick",
        "study sampling-efficiency --preset quick",
        "study online-stability --preset quick",
        "study offline-training --preset quick --runs 1 --set-file results/sets/rcis.json "
        "--out results/robust",
        "study online-robust --preset quick",
        "study timing --preset quick",
        "study objectives --preset quick",
        "report --preset quick",
    ]
    moved = stage_commands("paper", tmp_path)
    assert moved["online-robust"][-4:] == ["--set-file", str(tmp_path / "sets" / "rcis.json"),
                                           "--out", str(tmp_path)]  # fmt: skip
    assert moved["sets"] == ["sets", "compute", "--robust", "--out", str(tmp_path / "sets")]
    assert moved["report"] == ["report", "--preset", "paper", "--out", str(tmp_path)]
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        stage_commands("fast")


def test_a_stage_is_finished_when_its_results_record_the_same_config(tmp_path: Path) -> None:
    from plantsim.config import to_dict
    from studies import cli, timing

    stages = {s.name: s for s in build_stages("quick", tmp_path)}
    assert [s.name for s in build_stages("quick", tmp_path)] == list(STAGE_NAMES)
    stage = stages["timing"]
    assert stage.finished() is None  # nothing there
    args = cli.build_parser().parse_args(list(stage.argv))
    cfg = timing.Timing.config_from_args(args)
    path = Path(cfg.folder) / "results.json"
    assert path == tmp_path / "timing" / "quick" / "results.json"
    _write(path, {"study": "timing", "config": to_dict(cfg)})
    assert "results for this config exist" in (stage.finished() or "")
    _write(path, {"study": "timing", "config": {**to_dict(cfg), "samples": 1}})
    assert stage.finished() is None  # another config: run it (the study resumes what it can)
    path.write_text("{", encoding="utf-8")
    assert stage.finished() is None  # corrupt: run it
    assert stages["sets"].finished() is None and stages["report"].finished() is None


@dataclass(frozen=True)
class _TallyConfig:
    preset: str = "quick"
    """Preset name."""
    out: str = "results"
    """Results root."""


class _Tally(Study):
    """A plugin study without a report section (registered in the test that uses it)."""

    name = "tally"
    help = "a study beyond the paper's"
    title = "Tally (beyond the paper)"
    config = _TallyConfig
    presets = {"quick": {}, "default": {}, "paper": {}}

    def run(self, config: _TallyConfig) -> Path:
        return self.folder(config)


def test_a_registered_study_without_a_section_gets_the_generic_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from studies import study

    root = _tree(tmp_path / "results")
    plain = rp.build_report(root, "quick")
    monkeypatch.setattr(study, "_REGISTERED", dict(study._REGISTERED))
    study.register_study(_Tally)
    rep = rp.build_report(root, "quick")
    assert rep.missing["tally"] == f"plantsim study tally --preset quick --out {root}"
    md = render.render_markdown(rep.blocks, tmp_path)
    assert "## Other studies" in md and "### Tally (beyond the paper)" in md
    assert "not written yet — run `plantsim study tally --preset quick" in md
    assert [r.quantity for r in rep.rows] == [r.quantity for r in plain.rows]  # no rows of its own
    _write(root / "tally" / "quick" / "results.json", {"study": "tally", "config": {"steps": 3}})
    rep = rp.build_report(root, "quick")
    md = render.render_markdown(rep.blocks, tmp_path)
    assert "tally" not in rep.missing and "sealed (its content hash matches)" in md
    assert '"steps": 3' in md
    (root / "tally" / "quick" / "results.json").write_text('{"study": "tally"}', "utf-8")
    rep = rp.build_report(root, "quick")  # not sealed: named, treated as not run
    md = render.render_markdown(rep.blocks, tmp_path)
    assert "tally" in rep.missing and any("results.json" in p for p in rep.problems)
    assert "could not be read" in md


def test_report_says_what_the_files_say(tmp_path: Path) -> None:
    """Parameters and FMUs from each result's plant provenance, one row per FMU, 'not in this
    preset' apart from 'not run', and no retraining time without a retraining step."""
    root = _tree(tmp_path / "results")
    fmu = str(root / "CSTR.fmu")
    plant = {"name": "cstr", "fmu": fmu, "fmu_sha256": "12" * 32,
             "parameters": {"q": 100.0, "UA": 40_000.0}}  # fmt: skip
    for study in ("online-stability", "timing", "objectives"):
        f = root / study / "quick" / "results.json"
        data = json.loads(f.read_text(encoding="utf-8"))
        data["plant"] = plant
        if study == "online-stability":
            data["online"]["unsafe_proposals"] = 0
        _write(f, data)
    f = root / "online-robust" / "quick" / "results.json"
    data = json.loads(f.read_text(encoding="utf-8"))
    data["config"]["checks"], data["config"]["disturbances"] = (
        ["closed-form", "nominal"],
        ["uniform"],
    )
    del data["arms"]["milp-uniform"], data["arms"]["closed-form-uniform"]
    _write(f, data)
    out = rp.main("quick", root, tmp_path / "out")
    md = (out / "report.md").read_text(encoding="utf-8")
    assert "not recorded in the results" not in md and "code's defaults" not in md
    assert "| UA | 40000 |" in md and "as recorded in the results of: " in md
    fmu_rows = [line for line in md.splitlines() if f"`{fmu}`" in line and "12121212" in line]
    assert len(fmu_rows) == 1 and "Online stability" in fmu_rows[0] and "Time" in fmu_rows[0]
    rep = rp.build_report(root, "quick")
    assert _row(rep, "MILP check, uniform w").verdict == "not in this preset"
    assert _row(rep, "closed-form worst case").ours == "arm not run"
    assert _row(rep, "closed-form worst case").verdict == "not run"
    assert "none (no unsafe proposal)" in md
    # results made with other parameters are named as a problem
    f = root / "timing" / "quick" / "results.json"
    data = json.loads(f.read_text(encoding="utf-8"))
    data["plant"] = {**plant, "parameters": {"q": 100.0, "UA": 50_000.0}}
    _write(f, data)
    rep = rp.build_report(root, "quick")
    assert any("different plant parameters" in p and "50000" in p for p in rep.problems)


def test_an_edited_results_file_is_not_shown(tmp_path: Path) -> None:
    """The probe's edit: a better number typed into a results file is not reported."""
    root = _tree(tmp_path / "results")
    f = root / "offline-training" / "quick" / "results.json"
    data = json.loads(f.read_text(encoding="utf-8"))
    data["failure_rate_percent"]["best"] = 0.0  # edited by hand, not resealed
    f.write_text(json.dumps(data), encoding="utf-8")
    loaded = rp.load_results(root, "quick")["offline-training"]
    assert loaded.status == "corrupt" and "was edited" in loaded.error
    rep = rp.build_report(root, "quick")
    assert _row(rep, "offline failure rate with CIS, mean").verdict == "not run"
    assert any(str(f) in p and "was edited" in p for p in rep.problems)
    del data["content_sha256"]  # an unsealed file (an older version's) is not shown either
    f.write_text(json.dumps(data), encoding="utf-8")
    assert "has no content_sha256" in rp.load_results(root, "quick")["offline-training"].error
