"""Where every number came from: the plant, the FMU and its SHA-256, the parameters, the set files
with their recorded hashes checked against the files on disk, test states, configs and digests.
A recorded hash that differs from the file now is added to the report's problems.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from plantsim.io import read_json
from studies.report.context import Context
from studies.report.document import Block, Code, Para, Table
from studies.report.fields import NOT_RECORDED, NR, dig, fmt_digest, fmt_fraction, fmt_named
from studies.report.loading import file_sha256

__all__ = [
    "digests_objectives",
    "digests_online_robust",
    "digests_online_stability",
    "provenance",
]


def provenance(ctx: Context, digests: Sequence[Sequence[str]] = ()) -> list[Block]:
    """The provenance section: plant, FMU, parameters, sets, each study's inputs and config,
    then the ``digests`` rows (study, what, value) the studies' sections give."""
    from plantsim.cstr import CSTR_SPEC

    blocks: list[Block] = []
    s = CSTR_SPEC
    blocks.append(Para(
        f"Plant `{s.name}`: states {fmt_named(s.state_names, s.state_units)}"
        f"; input {fmt_named(s.input_names, s.input_units)}"
        f"; X = [{s.X.lo.tolist()}, {s.X.hi.tolist()}], U = [{s.U.lo.tolist()}, "
        f"{s.U.hi.tolist()}], |w| ≤ {s.W.hi.tolist()} on "
        f"({', '.join(s.disturbance_names)}); sampling time {s.dt:g} min (from the code's "
        "`CSTR_SPEC`)."))  # fmt: skip
    blocks.extend(_fmu(ctx))
    sets_d = ctx.data("sets")
    params = _parameters(ctx)
    if params:
        prow = [[k, f"{v:g}" if isinstance(v, float) else str(v)]
                for k, v in params[1].items()]  # fmt: skip
        blocks.append(Table(["parameter", "value"], prow, params[0]))
    rows = []
    for name in ("cis", "rcis"):
        st = dig(sets_d, "sets", name)
        path = ctx.root / "sets" / f"{name}.json"
        rows.append([
            name.upper(), f"`{path}`", str(dig(st, "status")),
            fmt_digest(dig(st, "config_hash")),
            fmt_fraction(dig(st, "stats", "inner_fraction_of_X")),
            fmt_fraction(dig(st, "stats", "polytope_fraction_of_inner"))
            + (f" (**warning**: {st['warning']})" if isinstance(dig(st, "warning"), str) else ""),
            f"`{(file_sha256(path) or 'file missing')[:16]}…`",
        ])  # fmt: skip
    blocks.append(Table(["set", "file", "status", "config hash", "cells (of X)",
                         "polytope (of cells)", "SHA-256 now"], rows,
                        f"Invariant sets (preset {dig(sets_d, 'preset')})."))  # fmt: skip
    # every study: set file, recorded hash vs now, test states, config
    rows = []
    for key, lo in ctx.L.items():
        if key == "sets" or not lo.ok:
            continue
        d = lo.data
        set_file = dig(d, "set_file")
        rec = dig(d, "set_sha256")
        now = file_sha256(Path(str(set_file))) if set_file else None
        if not rec:
            check = "not recorded"
        elif now is None:
            check = "set file missing now"
        else:
            check = "matches the file now" if now == rec else "**differs** from the file now"
        rows.append([
            lo.source.title, f"`{lo.path}`", f"`{set_file}`" if set_file else NOT_RECORDED,
            f"`{str(rec)[:16]}…`" if rec else NOT_RECORDED, check,
            f"`{str(dig(d, 'test_states_sha256'))[:16]}…`"
            if dig(d, "test_states_sha256") else NOT_RECORDED,
        ])  # fmt: skip
        if rec and now is not None and now != rec:
            ctx.problems.append(
                f"{lo.source.title}: its set file `{set_file}` has changed since the study "
                "ran (SHA-256 differs); its numbers belong to the earlier set"
            )
    if rows:
        blocks.append(Table(["study", "results", "set file", "set SHA-256 (recorded)",
                             "check", "test states SHA-256"], rows,
                            "What every study read (hashes shortened to 16 hex "
                            "digits)."))  # fmt: skip
    for key, lo in ctx.L.items():
        if lo.ok and isinstance(lo.data.get("config"), dict):
            blocks.append(Code(json.dumps(lo.data["config"], indent=1),
                               f"config of {lo.source.title} ({lo.path})"))  # fmt: skip
        elif lo.ok and key == "sets":
            cfg = _sets_config(ctx)
            if cfg is not None:
                blocks.append(Code(json.dumps(cfg, indent=1), f"config of the sets "
                                   f"({ctx.root / 'sets' / 'config.json'})"))  # fmt: skip
    if digests:
        rows = [list(r) for r in digests]
        blocks.append(Table(["study", "what", "value"], rows, "Agent and policy digests."))
    return blocks


def _sets_config(ctx: Context) -> dict[str, Any] | None:
    """The sets' ``config.json`` under the results root (``None`` if unreadable)."""
    try:
        cfg = read_json(ctx.root / "sets" / "config.json")
    except (OSError, ValueError):
        return None
    return cfg if isinstance(cfg, dict) else None


def _parameters(ctx: Context) -> tuple[str, dict[str, Any]] | None:
    """The plant parameters as every result records them (``plant.parameters``): one table
    when all agree, else the first with a problem naming the studies that differ."""
    seen: dict[str, tuple[str, dict[str, Any]]] = {}
    for lo in ctx.L.values():
        par = dig(lo.data, "plant", "parameters") if lo.ok else NR
        if isinstance(par, dict) and par:
            seen.setdefault(json.dumps(par, sort_keys=True), (lo.source.title, par))
    if not seen:
        cfg = _sets_config(ctx)  # results written before the plant provenance
        if cfg is not None and isinstance(cfg.get("params"), dict):
            return (f"Plant parameters as recorded in "
                    f"`{ctx.root / 'sets' / 'config.json'}`.", cfg["params"])  # fmt: skip
        return None
    groups = list(seen.values())
    if len(groups) > 1:
        ctx.problems.append(
            "the results were made with different plant parameters: "
            + "; ".join(f"{t}: {p}" for t, p in groups)
        )
    studies = [lo.source.title for lo in ctx.L.values()
               if lo.ok and dig(lo.data, "plant", "parameters") == groups[0][1]]  # fmt: skip
    return (f"Plant parameters (paper Table 1 for the CSTR) as recorded in the results of: "
            f"{', '.join(studies)}.", groups[0][1])  # fmt: skip


def _fmu(ctx: Context) -> list[Block]:
    """The FMU every study names, its recorded SHA-256 and the file's now (or, if none is
    recorded, the configured FMU's hash computed now, said so)."""
    found: list[tuple[str, str, Any]] = []  # (study, path, recorded sha)

    def walk(obj: Any, study: str) -> None:
        if isinstance(obj, dict):
            path = obj.get("fmu") if isinstance(obj.get("fmu"), str) else obj.get("fmu_path")
            if isinstance(path, str):
                found.append((study, path, obj.get("fmu_sha256", NR)))
            for v in obj.values():
                walk(v, study)
        elif isinstance(obj, list):
            for v in obj:
                walk(v, study)

    for lo in ctx.L.values():
        if lo.ok:
            walk(lo.data, lo.source.title)
    rows = []
    by_fmu: dict[str, tuple[list[str], list[str]]] = {}  # path -> (studies, recorded shas)
    for study, path, rec in found:
        if not path:  # an empty path field: the plant's own build, named elsewhere
            continue
        names, shas = by_fmu.setdefault(path, ([], []))
        if study not in names:
            names.append(study)
        if rec and str(rec) not in shas:
            shas.append(str(rec))
    for path, (names, shas) in by_fmu.items():
        now = file_sha256(Path(path))
        if len(shas) > 1:
            ctx.problems.append(f"the results record {len(shas)} different SHA-256 for "
                                f"the FMU `{path}`: {', '.join(shas)}")  # fmt: skip
        rows.append([", ".join(names), f"`{path}`",
                     ", ".join(f"`{r}`" for r in shas) if shas else NOT_RECORDED,
                     f"`{now}`" if now else "file missing now"])  # fmt: skip
    blocks: list[Block] = []
    if rows:
        blocks.append(Table(["studies", "FMU (recorded path)", "SHA-256 recorded",
                             "SHA-256 of the file now (computed by the report)"], rows,
                            "The FMU each study named."))  # fmt: skip
    if not rows or all(not shas for _, shas in by_fmu.values()):
        try:
            from plantsim.fmu_plant import cstr_fmu_path

            path = cstr_fmu_path()
            blocks.append(Para(
                f"FMU the configuration names (`cstr_fmu_path()`): `{path}`, SHA-256 "
                f"`{file_sha256(path)}` — computed now by the report: the studies do not "
                "record the FMU's hash, so this is the file on disk today, not necessarily "
                "the one the runs used (the build is byte-reproducible from "
                "`fmu/cstr/cstr.c`)."))  # fmt: skip
        except FileNotFoundError as e:
            blocks.append(Para(f"FMU: {e}", "missing"))
    return blocks


def digests_online_stability(ctx: Context) -> list[list[str]]:
    """The agent digests the online-stability study records (offline and retrained)."""
    d = ctx.data("online-stability")
    title = ctx.L["online-stability"].source.title
    keys = ("agent", "agent_digest_offline", "agent_digest_retrained")
    return [[title, k, f"`{dig(d, k)}`"] for k in keys if d is not None and dig(d, k)]


def digests_online_robust(ctx: Context) -> list[list[str]]:
    """The agent the online-robust study records."""
    d = ctx.data("online-robust")
    if d is None or not dig(d, "agent"):
        return []
    return [[ctx.L["online-robust"].source.title, "agent", f"`{dig(d, 'agent')}`"]]


def digests_objectives(ctx: Context) -> list[list[str]]:
    """The policy digest of each agent the objectives study trains."""
    rows = []
    ctrl = dig(ctx.data("objectives"), "controllers")
    for name, c in ctrl.items() if isinstance(ctrl, dict) else []:
        pd = dig(c, "training", "policy_digest")
        if pd:
            rows.append([ctx.L["objectives"].source.title, f"{name} policy", f"`{pd}`"])
    return rows
